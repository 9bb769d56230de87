//! `Planner`: the per-plan half of planning (Dijkstra and A* over a `PreparedGrid`).

use super::bucket_queue::BucketQueue;
use super::memory::GoalMemory;
use super::prepared::{FIRST_DIAGONAL, MOVES, WidthDivider};
use super::{Algorithm, Blocked, CellClass, Path, PlanError, PreparedGrid};
use crate::grid_map::Index;

/// A* buckets are this many times narrower than the cheapest edge (see `Planner::search`).
const A_STAR_BUCKETS_PER_EDGE: f64 = 16.0;

/// How much cheaper, relatively, a route must be for A* to reopen a cell (see `search`). A path
/// of `n` cells may cost up to `n` times this more than the optimum: 1e-10 for 1000 cells.
const REOPEN_TOLERANCE: f64 = 1e-13;

/// Relative rounding below which A* takes a cell's priority as equal to the goal's cost, and
/// leaves the cell (see `search`): a path may cost up to this much, relatively, above the
/// cheapest.
const TIE_TOLERANCE: f64 = 1e-12;

/// A plan with a `GoalMemory` that expands more than this many times its path's cells, plus
/// `STALE_MEMORY_SLACK`, has the next plan build the memory anew (see `plan_remembering`).
const STALE_MEMORY_FACTOR: usize = 20;
const STALE_MEMORY_SLACK: usize = 20_000;

/// The parent of the start cell.
const NO_PARENT: u32 = u32::MAX;

/// Per-cell search state, kept together so that a relaxation touches one cache line.
#[derive(Clone, Copy, Debug, Default)]
struct Node {
    /// The cheapest cost found so far from the start; valid only if `stamp` is of this search.
    cost: f64,
    parent: u32,
    /// `2 * epoch` if the cell was reached in search `epoch`, `2 * epoch + 1` once expanded.
    /// Stamping instead of clearing makes starting a search O(1) rather than O(cells).
    stamp: u32,
}

/// A reusable path planner. It keeps its scratch buffers (per-cell costs and parents, the queue)
/// between calls, so replanning at 5 Hz allocates nothing once the buffers have grown to the
/// largest grid seen. One `Planner` serves grids of any size, one plan at a time.
#[derive(Clone, Debug, Default)]
pub struct Planner {
    nodes: Vec<Node>,
    /// The open cells, by priority (cost so far, plus the heuristic for A*).
    queue: BucketQueue,
    epoch: u32,
}

impl Planner {
    pub fn new() -> Self {
        Self::default()
    }

    /// A planner whose buffers are already sized for grids of up to `cells` cells.
    pub fn with_capacity(cells: usize) -> Self {
        Self {
            nodes: vec![Node::default(); cells],
            queue: BucketQueue::default(),
            epoch: 0,
        }
    }

    /// A cheapest path from `start` to `goal`, with the algorithm of the grid's configuration.
    pub fn plan(
        &mut self,
        grid: &PreparedGrid,
        start: Index,
        goal: Index,
    ) -> Result<Path, PlanError> {
        self.plan_with(grid, start, goal, grid.config.algorithm)
    }

    /// A cheapest path from `start` to `goal`, with the given algorithm.
    ///
    /// A start inside the inflated zone is allowed (the path first backs away from the
    /// obstacle); a goal inside it is not, since the robot could not stand there.
    pub fn plan_with(
        &mut self,
        grid: &PreparedGrid,
        start: Index,
        goal: Index,
        algorithm: Algorithm,
    ) -> Result<Path, PlanError> {
        let (start_id, goal_id) = check_endpoints(grid, start, goal)?;
        let heuristic = Heuristic::new(grid, goal, algorithm, &[]);
        let (open, closed) = self.begin(grid.width * grid.height);
        let expanded = match algorithm {
            Algorithm::Dijkstra => {
                self.search::<false, false>(grid, start_id, goal_id, &heuristic, open, closed)
            }
            Algorithm::AStar => {
                self.search::<true, false>(grid, start_id, goal_id, &heuristic, open, closed)
            }
        };
        if self.nodes[goal_id].stamp >> 1 != self.epoch {
            return Err(PlanError::Unreachable { start, goal });
        }
        Ok(self.path(grid, goal_id, expanded))
    }

    /// A cheapest path from `start` to `goal` by A*, whose heuristic is `memory`'s cost from
    /// each cell to the goal, kept between plans to the same goal on the same grid and repaired
    /// for the grid's updates since ([`PreparedGrid::update`], [`GoalMemory`]).
    ///
    /// The path has the same cost as [`Planner::plan`]'s; only the work differs. With the exact
    /// costs A* expands little more than the path's cells, so a robot that replans to a fixed
    /// goal as it walks and as its map changes around it pays for one whole-grid search (the
    /// second plan on a grid builds the memory; the first is a plain A* search) and then for the
    /// repairs, which touch only the cells whose cost to the goal may have dropped. `memory`
    /// starts afresh by itself on a new grid, a new goal, or one updated more often than the
    /// grid's change log holds, and after a plan that searched far more than its path, or
    /// widely for none (the costs having grown loose where the map got dearer).
    pub fn plan_remembering(
        &mut self,
        grid: &PreparedGrid,
        start: Index,
        goal: Index,
        memory: &mut GoalMemory,
    ) -> Result<Path, PlanError> {
        let (start_id, goal_id) = check_endpoints(grid, start, goal)?;
        if !memory.sync(grid, goal) {
            return self.plan_with(grid, start, goal, Algorithm::AStar);
        }
        let path = match self.plan_with_bounds(grid, start_id, goal_id, memory.cost_to_go()) {
            Ok(path) => path,
            Err(expanded) => {
                // The goal became unreachable through cells the memory still takes as passable.
                // Built anew, it knows (the start's cost is infinite), and such plans cost
                // nothing.
                if expanded > STALE_MEMORY_SLACK {
                    memory.clear();
                }
                return Err(PlanError::Unreachable { start, goal });
            }
        };
        // Costs that rose since the memory was built stay lower bounds, but looser ones: when
        // they make A* search far more than the path, the next plan builds the memory anew.
        if path.expanded > STALE_MEMORY_FACTOR * path.cells.len() + STALE_MEMORY_SLACK {
            memory.clear();
        }
        Ok(path)
    }

    /// A cheapest path by A* whose heuristic is `bounds`: per cell, a lower bound on its cost to
    /// the goal that is consistent (no bound exceeds a move's cost plus the bound where it
    /// leads), infinite exactly where the goal cannot be reached. Used with a `GoalMemory`'s
    /// costs; `Err` carries the expansions of a search that found no path.
    pub(super) fn plan_with_bounds(
        &mut self,
        grid: &PreparedGrid,
        start_id: usize,
        goal_id: usize,
        bounds: &[f64],
    ) -> Result<Path, usize> {
        if bounds[start_id].is_infinite() {
            return Err(0);
        }
        let (open, closed) = self.begin(grid.width * grid.height);
        let goal = Index::new(goal_id % grid.width, goal_id / grid.width);
        let heuristic = Heuristic::new(grid, goal, Algorithm::AStar, bounds);
        let expanded = self.search::<true, true>(grid, start_id, goal_id, &heuristic, open, closed);
        if self.nodes[goal_id].stamp >> 1 != self.epoch {
            return Err(expanded);
        }
        Ok(self.path(grid, goal_id, expanded))
    }

    /// Sizes the buffers for `cells` cells and starts a new epoch; returns its open and closed
    /// stamps.
    fn begin(&mut self, cells: usize) -> (u32, u32) {
        if self.nodes.len() < cells {
            self.nodes.resize(cells, Node::default());
        }
        if self.epoch >= u32::MAX / 2 - 1 {
            // Once in two billion plans: the stamps would wrap, so clear them for real.
            self.nodes.fill(Node::default());
            self.epoch = 0;
        }
        self.epoch += 1;
        (self.epoch << 1, (self.epoch << 1) | 1)
    }

    /// Runs the search, A* if `A_STAR` else Dijkstra; returns the number of expansions.
    ///
    /// The queue pops cells by buckets as wide as the cheapest edge, and reports each bucket's
    /// lower bound. The search stops once that bound is at least the goal's cost: every path
    /// still open then costs at least as much, so the result is exact. For Dijkstra no cell can
    /// improve another of its own bucket (every edge is at least a bucket wide); for A* one can,
    /// as can rounding at a bucket's edge, and such a cell is simply reopened.
    fn search<const A_STAR: bool, const REMEMBERED: bool>(
        &mut self,
        grid: &PreparedGrid,
        start_id: usize,
        goal_id: usize,
        heuristic: &Heuristic,
        open: u32,
        closed: u32,
    ) -> usize {
        let width = grid.width;
        let offsets = MOVES.map(|(dx, dy)| dy * width as isize + dx);
        let divider = WidthDivider::new(width);
        let step_m: [f64; 8] = std::array::from_fn(|d| grid.step_length_m(d));
        // Only a start inside the inflated zone can ever reach an inflated cell, so the escape
        // moves need looking at only then.
        let escaping = grid.class_of(start_id) == CellClass::Inflated;

        // Every edge costs at least `cheapest_edge`, at most `dearest_edge`; the heuristic changes
        // by at most a diagonal times its scale along an edge.
        let cheapest_edge = grid.resolution_m * grid.min_step_factor;
        let dearest_edge = step_m[FIRST_DIAGONAL] * grid.max_step_factor;
        let heuristic_step = if A_STAR {
            step_m[FIRST_DIAGONAL] * grid.min_step_factor
        } else {
            0.0
        };
        // Slices and copies held locally, so that the inner loop keeps them in registers
        // rather than reloading them through `self` and `grid` after every store.
        let nodes: &mut [Node] = &mut self.nodes[..grid.width * grid.height];
        let step_factor: &[f32] = &grid.step_factor;
        let free_moves: &[u8] = &grid.free_moves;
        let queue = &mut self.queue;
        // A* can improve a cell from its own bucket, and would then expand it twice; narrower
        // buckets make that rare, for the price of more empty buckets to step over.
        let bucket_width = if A_STAR {
            cheapest_edge / A_STAR_BUCKETS_PER_EDGE
        } else {
            cheapest_edge
        };
        // A remembered cost to the goal may rise by up to an edge's cost along an edge (it is
        // consistent both ways), and the queue sends anything beyond its window early, which is
        // safe.
        let window = if REMEMBERED {
            2.0 * dearest_edge + heuristic_step
        } else {
            dearest_edge + heuristic_step
        };
        let (start_x, start_y) = (start_id % width, start_id / width);
        let start_priority = heuristic.at::<REMEMBERED>(start_x, start_y, start_id);
        queue.reset(bucket_width, window, start_priority);
        nodes[start_id] = Node {
            cost: 0.0,
            parent: NO_PARENT,
            stamp: open,
        };
        queue.push(start_priority, start_id as u32);
        let mut goal_cost = if start_id == goal_id {
            0.0
        } else {
            f64::INFINITY
        };
        let mut expanded = 0;

        while let Some((bound, a)) = queue.pop() {
            if bound >= goal_cost {
                break;
            }
            let a = a as usize;
            let node = &mut nodes[a];
            if node.stamp == closed {
                continue;
            }
            // The coordinates cost a division, so Dijkstra computes them only to escape.
            let inflated = escaping && grid.class_of(a) == CellClass::Inflated;
            let (x, y) = if A_STAR || inflated {
                divider.coordinates(a)
            } else {
                (0, 0)
            };
            let cost_a = node.cost;
            // A bucket holds a range of priorities, so the one that holds the goal's cost may
            // hold cells whose own priority is already no better: no path through them can beat
            // the goal's (the heuristic is a lower bound), so they are left. With a remembered
            // cost to the goal, exact, every cell of every cheapest path has the goal's priority
            // but for rounding, and on ground of uniform cost those cells fill a whole
            // parallelogram: hence the tolerance.
            if A_STAR
                && goal_cost < f64::INFINITY
                && cost_a + heuristic.at::<REMEMBERED>(x, y, a) >= goal_cost * (1.0 - TIE_TOLERANCE)
            {
                continue;
            }
            node.stamp = closed;
            expanded += 1;

            // With a remembered cost to the goal every cell of a cheapest path has the same
            // priority, and a bucket holds a range of priorities. So A* then queues the children
            // of a cell together, last the one of lowest priority (among equal ones, the nearest
            // the goal by octile distance): a bucket is emptied last in, first out, so the search
            // follows a cheapest path straight to the goal, and the goal's cost then rules out
            // the rest of the bucket. (With the octile heuristic alone the ordering costs more
            // than it saves.)
            let mut children = [(0.0, 0u32); 2 * MOVES.len()];
            let (mut pending, mut best) = (0, 0);
            let (mut best_priority, mut best_octile) = (f64::INFINITY, f64::INFINITY);

            // A macro rather than a closure, so that the hot relaxation is always inlined.
            macro_rules! relax {
                ($b:expr, $d:expr) => {{
                    let (b, d): (usize, usize) = ($b, $d);
                    let cost_b = cost_a + step_m[d] * f64::from(step_factor[b]);
                    let node_b = &mut nodes[b];
                    // A* takes a cost as better only by more than its rounding: the sums of two
                    // routes of equal cost differ in their last bits, and on a plateau of equal
                    // priorities each such "improvement" would reopen a cell and all it reached.
                    let better = if A_STAR {
                        cost_b < node_b.cost * (1.0 - REOPEN_TOLERANCE)
                    } else {
                        cost_b < node_b.cost
                    };
                    // With a remembered cost to the goal, a cell that cannot reach it is left.
                    let reaches_goal = !REMEMBERED || heuristic.cost_to_go[b] < f64::INFINITY;
                    if (node_b.stamp >> 1 != open >> 1 || better) && reaches_goal {
                        *node_b = Node {
                            cost: cost_b,
                            parent: a as u32,
                            stamp: open,
                        };
                        if b == goal_id {
                            goal_cost = cost_b;
                        }
                        if REMEMBERED {
                            let (dx, dy) = MOVES[d];
                            let (bx, by) = (x.wrapping_add_signed(dx), y.wrapping_add_signed(dy));
                            let octile = heuristic.at::<false>(bx, by, b);
                            let priority = cost_b + heuristic.cost_to_go[b];
                            let tie =
                                (priority - best_priority).abs() <= TIE_TOLERANCE * priority.abs();
                            if (priority < best_priority && !tie) || (tie && octile < best_octile) {
                                (best, best_priority, best_octile) = (pending, priority, octile);
                            }
                            children[pending] = (priority, b as u32);
                            pending += 1;
                        } else if A_STAR {
                            let (dx, dy) = MOVES[d];
                            let (bx, by) = (x.wrapping_add_signed(dx), y.wrapping_add_signed(dy));
                            queue.push(cost_b + heuristic.at::<false>(bx, by, b), b as u32);
                        } else {
                            queue.push(cost_b, b as u32);
                        }
                    }
                }};
            }

            // Each move tested on its own, unrolled: in open ground every test comes out the
            // same, where a loop over the mask's bits mispredicts its exit.
            let mask = free_moves[a];
            macro_rules! relax_if_free {
                ($($d:literal)*) => {$(
                    if mask >> $d & 1 != 0 {
                        relax!(a.wrapping_add_signed(offsets[$d]), $d);
                    }
                )*};
            }
            relax_if_free!(0 1 2 3 4 5 6 7);
            if inflated {
                for d in 0..MOVES.len() {
                    if let Some(b) = grid.escape_allowed(x, y, a, d) {
                        relax!(b, d);
                    }
                }
            }
            if REMEMBERED && pending > 0 {
                children.swap(best, pending - 1);
                for &(priority, b) in &children[..pending] {
                    queue.push(priority, b);
                }
            }
        }
        expanded
    }

    fn path(&self, grid: &PreparedGrid, goal_id: usize, expanded: usize) -> Path {
        let width = grid.width;
        let mut cells = Vec::new();
        let mut id = goal_id;
        loop {
            cells.push(Index::new(id % width, id / width));
            match self.nodes[id].parent {
                NO_PARENT => break,
                parent => id = parent as usize,
            }
        }
        cells.reverse();
        let diagonal_m = grid.step_length_m(FIRST_DIAGONAL);
        let length_m = cells
            .windows(2)
            .map(|pair| {
                if pair[0].x != pair[1].x && pair[0].y != pair[1].y {
                    diagonal_m
                } else {
                    grid.resolution_m
                }
            })
            .sum();
        Path {
            cells,
            cost: self.nodes[goal_id].cost,
            length_m,
            expanded,
            resolution_m: grid.resolution_m,
        }
    }
}

/// Checks that a path from `start` to `goal` can exist at all; returns their ids.
fn check_endpoints(
    grid: &PreparedGrid,
    start: Index,
    goal: Index,
) -> Result<(usize, usize), PlanError> {
    let (width, height) = (grid.width, grid.height);
    let start_id = grid.id(start).ok_or(PlanError::StartOutside {
        start,
        width,
        height,
    })?;
    let goal_id = grid.id(goal).ok_or(PlanError::GoalOutside {
        goal,
        width,
        height,
    })?;
    if grid.class_of(start_id) == CellClass::Impassable {
        return Err(PlanError::StartBlocked { start });
    }
    match grid.class_of(goal_id) {
        CellClass::Free => Ok((start_id, goal_id)),
        CellClass::Impassable => Err(PlanError::GoalBlocked {
            goal,
            reason: Blocked::Impassable,
        }),
        CellClass::Inflated => Err(PlanError::GoalBlocked {
            goal,
            reason: Blocked::WithinFootprint,
        }),
    }
}

/// The octile distance to the goal times the grid's cheapest step factor (zero for Dijkstra),
/// or a [`GoalMemory`]'s cost to the goal.
pub(super) struct Heuristic<'a> {
    goal_x: usize,
    goal_y: usize,
    orthogonal: f64,
    diagonal: f64,
    /// Per cell, a lower bound on the cost to the goal; read only by `at::<true>`.
    cost_to_go: &'a [f64],
}

impl<'a> Heuristic<'a> {
    pub(super) fn new(
        grid: &PreparedGrid,
        goal: Index,
        algorithm: Algorithm,
        cost_to_go: &'a [f64],
    ) -> Self {
        let scale = match algorithm {
            Algorithm::Dijkstra => 0.0,
            Algorithm::AStar => grid.min_step_factor,
        };
        Self {
            goal_x: goal.x,
            goal_y: goal.y,
            orthogonal: grid.step_length_m(0) * scale,
            diagonal: grid.step_length_m(FIRST_DIAGONAL) * scale,
            cost_to_go,
        }
    }

    /// The heuristic at cell `id`, at `(x, y)`: the cost to the goal if `REMEMBERED`, else the
    /// scaled octile distance.
    #[inline]
    pub(super) fn at<const REMEMBERED: bool>(&self, x: usize, y: usize, id: usize) -> f64 {
        if REMEMBERED {
            return self.cost_to_go[id];
        }
        // Coordinates fit in u32 (`MAX_CELLS`), whose conversion to f64 is one instruction;
        // a usize's takes several.
        let dx = x.abs_diff(self.goal_x) as u32;
        let dy = y.abs_diff(self.goal_y) as u32;
        let (short, long) = (dx.min(dy), dx.max(dy));
        self.diagonal * f64::from(short) + self.orthogonal * f64::from(long - short)
    }
}
