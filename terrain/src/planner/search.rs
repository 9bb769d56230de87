//! `Planner`: the per-plan half of planning (Dijkstra and A* over a `PreparedGrid`).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use super::prepared::{FIRST_DIAGONAL, MOVES};
use super::{Algorithm, Blocked, CellClass, Path, PlanError, PreparedGrid};
use crate::grid_map::Index;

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

/// A reusable path planner. It keeps its scratch buffers (per-cell costs and parents, the heap)
/// between calls, so replanning at 5 Hz allocates nothing once the buffers have grown to the
/// largest grid seen. One `Planner` serves grids of any size, one plan at a time.
#[derive(Clone, Debug, Default)]
pub struct Planner {
    nodes: Vec<Node>,
    /// Min-heap of packed entries: the priority's `f32` bits (monotonic as a `u32` for positive
    /// floats) in the high half, the cell id in the low half. One `u64` compare per heap step.
    heap: BinaryHeap<Reverse<u64>>,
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
            heap: BinaryHeap::with_capacity(cells.isqrt() * 8),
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
            CellClass::Free => {}
            CellClass::Impassable => {
                return Err(PlanError::GoalBlocked {
                    goal,
                    reason: Blocked::Impassable,
                });
            }
            CellClass::Inflated => {
                return Err(PlanError::GoalBlocked {
                    goal,
                    reason: Blocked::WithinFootprint,
                });
            }
        }

        let heuristic = Heuristic::new(grid, goal, algorithm);
        let (open, closed) = self.begin(width * height);
        let expanded = self.search(grid, start_id, goal_id, &heuristic, open, closed);
        if self.nodes[goal_id].stamp >> 1 != self.epoch {
            return Err(PlanError::Unreachable { start, goal });
        }
        Ok(self.path(grid, goal_id, expanded))
    }

    /// Sizes the buffers for `cells` cells and starts a new epoch; returns its open and closed
    /// stamps.
    fn begin(&mut self, cells: usize) -> (u32, u32) {
        if self.nodes.len() < cells {
            self.nodes.resize(cells, Node::default());
        }
        self.heap.clear();
        if self.epoch >= u32::MAX / 2 - 1 {
            // Once in four billion plans: the stamps would wrap, so clear them for real.
            self.nodes.fill(Node::default());
            self.epoch = 0;
        }
        self.epoch += 1;
        (self.epoch << 1, (self.epoch << 1) | 1)
    }

    /// Runs the search; returns the number of expansions.
    ///
    /// The heap keys are the priorities rounded *down* to `f32`, while costs are kept in `f64`.
    /// Rounding down keeps the result exact: the search stops only once the smallest key is at
    /// least the goal's cost, and then every path still open costs at least as much. Because
    /// rounding can pop two nearly equal cells out of order, a cell whose cost improves after its
    /// expansion is simply reopened (rare; it needs edges shorter than an `f32` ulp of the cost).
    fn search(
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
        let step_m: [f64; 8] = std::array::from_fn(|d| grid.step_length_m(d));
        // Only a start inside the inflated zone can ever reach an inflated cell, so the escape
        // moves need looking at only then.
        let escaping = grid.class_of(start_id) == CellClass::Inflated;

        let nodes = &mut self.nodes;
        let heap = &mut self.heap;
        nodes[start_id] = Node {
            cost: 0.0,
            parent: NO_PARENT,
            stamp: open,
        };
        let (start_x, start_y) = (start_id % width, start_id / width);
        heap.push(Reverse(entry(heuristic.at(start_x, start_y), start_id)));
        let mut goal_cost = if start_id == goal_id {
            0.0
        } else {
            f64::INFINITY
        };
        let mut expanded = 0;

        while let Some(Reverse(top)) = heap.pop() {
            if f64::from(f32::from_bits((top >> 32) as u32)) >= goal_cost {
                break;
            }
            let a = (top & u64::from(u32::MAX)) as usize;
            let node = &mut nodes[a];
            if node.stamp == closed {
                continue;
            }
            node.stamp = closed;
            let cost_a = node.cost;
            expanded += 1;
            let (x, y) = (a % width, a / width);

            let mut relax = |b: usize, d: usize, goal_cost: &mut f64| {
                let cost_b = cost_a + step_m[d] * f64::from(grid.step_factor[b]);
                let node_b = &mut nodes[b];
                if node_b.stamp >> 1 != open >> 1 || cost_b < node_b.cost {
                    *node_b = Node {
                        cost: cost_b,
                        parent: a as u32,
                        stamp: open,
                    };
                    if b == goal_id {
                        *goal_cost = cost_b;
                    }
                    let (dx, dy) = MOVES[d];
                    let h = heuristic.at(x.wrapping_add_signed(dx), y.wrapping_add_signed(dy));
                    heap.push(Reverse(entry(cost_b + h, b)));
                }
            };

            let mut mask = grid.free_moves[a];
            while mask != 0 {
                let d = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                relax(a.wrapping_add_signed(offsets[d]), d, &mut goal_cost);
            }
            if escaping && grid.class_of(a) == CellClass::Inflated {
                for d in 0..MOVES.len() {
                    if let Some(b) = grid.escape_allowed(x, y, a, d) {
                        relax(b, d, &mut goal_cost);
                    }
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

/// A heap entry: the priority rounded down to `f32`, then the cell id.
fn entry(priority: f64, id: usize) -> u64 {
    let mut key = priority as f32;
    if f64::from(key) > priority {
        key = key.next_down();
    }
    // Priorities are >= 0, so the bits of `key` order as the floats do.
    (u64::from(key.to_bits()) << 32) | id as u64
}

/// The octile distance to the goal times the grid's cheapest step factor, or zero for Dijkstra.
struct Heuristic {
    goal_x: usize,
    goal_y: usize,
    orthogonal: f64,
    diagonal: f64,
}

impl Heuristic {
    fn new(grid: &PreparedGrid, goal: Index, algorithm: Algorithm) -> Self {
        let scale = match algorithm {
            Algorithm::Dijkstra => 0.0,
            Algorithm::AStar => grid.min_step_factor,
        };
        Self {
            goal_x: goal.x,
            goal_y: goal.y,
            orthogonal: grid.step_length_m(0) * scale,
            diagonal: grid.step_length_m(FIRST_DIAGONAL) * scale,
        }
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> f64 {
        let dx = x.abs_diff(self.goal_x);
        let dy = y.abs_diff(self.goal_y);
        let (short, long) = if dx < dy { (dx, dy) } else { (dy, dx) };
        self.diagonal * short as f64 + self.orthogonal * (long - short) as f64
    }
}
