//! `GoalMemory`: the cost from every cell to one goal, kept between plans and repaired as the
//! grid changes.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::PreparedGrid;
use super::bucket_queue::BucketQueue;
use super::prepared::FIRST_DIAGONAL;
use crate::grid_map::{CellRect, Index};

/// Lower bounds on the cost from each cell to one goal on one [`PreparedGrid`], exact when
/// built, for [`Planner::plan_remembering`](super::Planner::plan_remembering) to use as its A*
/// heuristic.
///
/// Built by Dijkstra's search backwards from the goal over the whole grid, the bounds are the
/// exact costs, and A* then expands little more than the cells of the path. After the grid's
/// updates ([`PreparedGrid::update`]) they are repaired rather than rebuilt: a move that became
/// dearer leaves every bound a lower bound; one that became cheaper (or allowed) may not, and the
/// bounds above it are lowered by the consistency procedure of Generalized Adaptive A* (Sun,
/// Koenig and Yeoh, 2008), which touches only the cells whose cost to the goal could have
/// dropped.
///
/// Invariant: `cost_to_go[goal] = 0` and `cost_to_go[a] <= cost(a -> b) + cost_to_go[b]` for
/// every allowed move of the grid at revision `revision` (consistent, hence admissible);
/// infinite where the goal cannot be reached.
#[derive(Clone, Debug, Default)]
pub struct GoalMemory {
    grid_id: u64,
    revision: u64,
    goal: Option<Index>,
    cost_to_go: Vec<f64>,
    /// The grid and goal of a plan made without memory, so that the next plan on both builds
    /// it (see `sync`).
    seen: Option<(u64, Index)>,
    /// Scratch for the repair: cells whose bound was lowered, by that bound.
    heap: BinaryHeap<Lowered>,
    /// Scratch for building: the backward search's queue and finished cells.
    queue: BucketQueue,
    done: Vec<bool>,
    builds: u64,
    repaired: u64,
}

/// A cell whose cost to the goal was lowered to `bound` (a min-heap entry).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Lowered {
    bound: f64,
    id: usize,
}

impl Eq for Lowered {}

impl Ord for Lowered {
    fn cmp(&self, other: &Self) -> Ordering {
        other.bound.total_cmp(&self.bound)
    }
}

impl PartialOrd for Lowered {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl GoalMemory {
    pub fn new() -> Self {
        Self::default()
    }

    /// How many times the memory was built (for a new grid, a new goal, or after more updates
    /// than the grid's log holds), and how many costs the grid's updates have lowered since it
    /// was created: for logs and benchmarks.
    pub fn stats(&self) -> (u64, u64) {
        (self.builds, self.repaired)
    }

    /// Forgets the costs (the next plan will not use them).
    pub fn clear(&mut self) {
        self.goal = None;
    }

    pub(super) fn cost_to_go(&self) -> &[f64] {
        &self.cost_to_go
    }

    /// Makes the memory valid for planning to `goal` on `grid` as it is now, and says whether
    /// it is: it follows the grid's updates since the last plan, or is built afresh by a search
    /// backwards from the goal over the whole grid. It is built only for the second plan on the
    /// same grid and goal: a grid replaced at every plan (a planning window that grows as the
    /// robot explores) would pay for a whole-grid search each time, which costs more than a
    /// plain A* search.
    pub(super) fn sync(&mut self, grid: &PreparedGrid, goal: Index) -> bool {
        let cells = grid.width * grid.height;
        let follows = self.goal == Some(goal)
            && self.grid_id == grid.id
            && self.cost_to_go.len() == cells
            && (self.revision == grid.revision
                || grid
                    .changes
                    .front()
                    .is_some_and(|&(first, _)| first <= self.revision + 1));
        if follows {
            let revision = self.revision;
            for &(_, rect) in grid.changes.iter().filter(|&&(r, _)| r > revision) {
                self.repair(grid, goal, rect);
            }
            self.revision = grid.revision;
            return true;
        }
        self.goal = None;
        if self.seen != Some((grid.id, goal)) {
            self.seen = Some((grid.id, goal));
            return false;
        }
        self.grid_id = grid.id;
        self.revision = grid.revision;
        self.goal = Some(goal);
        self.builds += 1;
        self.fill_from_goal(grid, goal);
        true
    }

    /// Restores the invariant after the moves into and out of `rect` changed: every move
    /// `p -> a` with `a` within one cell of `rect` is checked, and a cell whose bound is above
    /// the move's cost plus its neighbour's bound is lowered to that, which in turn is checked
    /// against its own predecessors, cheapest first (the consistency procedure of Generalized
    /// Adaptive A*). A consistent bound is admissible, so the plans stay exact.
    fn repair(&mut self, grid: &PreparedGrid, goal: Index, rect: CellRect) {
        let around = rect.grown(1, grid.width, grid.height);
        let seeds = (around.y0..around.y1())
            .flat_map(|y| (around.x0..around.x1()).map(move |x| y * grid.width + x));
        self.lower_from(grid, goal, seeds);
    }

    /// The exact cost from every cell to the goal (infinite where the goal cannot be reached):
    /// Dijkstra's search backwards from the goal, along the moves the forward search may make,
    /// in a bucket queue as wide as the cheapest move, which pops cells in exact order of cost
    /// (see `BucketQueue`).
    fn fill_from_goal(&mut self, grid: &PreparedGrid, goal: Index) {
        let (width, height) = (grid.width, grid.height);
        let cells = width * height;
        let step_m: [f64; 8] = std::array::from_fn(|d| grid.step_length_m(d));
        self.cost_to_go.clear();
        self.cost_to_go.resize(cells, f64::INFINITY);
        self.done.clear();
        self.done.resize(cells, false);
        let goal_id = goal.y * width + goal.x;
        self.cost_to_go[goal_id] = 0.0;
        let cheapest = grid.resolution_m * grid.min_step_factor;
        let dearest = step_m[FIRST_DIAGONAL] * grid.max_step_factor;
        self.queue.reset(cheapest, dearest, 0.0);
        self.queue.push(0.0, goal_id as u32);
        let (queue, done, cost_to_go) = (&mut self.queue, &mut self.done, &mut self.cost_to_go);
        while let Some((_, a)) = queue.pop() {
            let a = a as usize;
            if std::mem::replace(&mut done[a], true) {
                continue;
            }
            let (cost_a, entry) = (cost_to_go[a], f64::from(grid.step_factor[a]));
            grid.for_each_move_into(a, |p, d| {
                let through_a = cost_a + step_m[d] * entry;
                if !done[p] && through_a < cost_to_go[p] {
                    cost_to_go[p] = through_a;
                    queue.push(through_a, p as u32);
                }
            });
        }
    }

    /// Checks the moves into each of `seeds`, lowering bounds as needed, and then the moves
    /// into each cell lowered, cheapest first, until no bound is above a move's cost plus its
    /// neighbour's.
    fn lower_from(&mut self, grid: &PreparedGrid, goal: Index, seeds: impl Iterator<Item = usize>) {
        let width = grid.width;
        let step_m: [f64; 8] = std::array::from_fn(|d| grid.step_length_m(d));
        let goal_id = goal.y * width + goal.x;
        let mut cost_to_go = std::mem::take(&mut self.cost_to_go);
        let mut heap = std::mem::take(&mut self.heap);
        heap.clear();
        let mut repaired = 0;
        {
            // Checks every allowed move into `a`; lowers and queues the cells it must.
            let mut check_predecessors =
                |cost_to_go: &mut Vec<f64>, heap: &mut BinaryHeap<Lowered>, a: usize| {
                    let bound_a = cost_to_go[a];
                    if bound_a.is_infinite() {
                        return; // the goal cannot be reached from it
                    }
                    let entry = f64::from(grid.step_factor[a]);
                    grid.for_each_move_into(a, |p, d| {
                        let through_a = step_m[d] * entry + bound_a;
                        if p != goal_id && cost_to_go[p] > through_a {
                            cost_to_go[p] = through_a;
                            repaired += 1;
                            heap.push(Lowered {
                                bound: through_a,
                                id: p,
                            });
                        }
                    });
                };
            for a in seeds {
                check_predecessors(&mut cost_to_go, &mut heap, a);
            }
            while let Some(Lowered { bound, id }) = heap.pop() {
                if bound > cost_to_go[id] {
                    continue; // lowered again since it was queued
                }
                check_predecessors(&mut cost_to_go, &mut heap, id);
            }
        }
        self.cost_to_go = cost_to_go;
        self.heap = heap;
        self.repaired += repaired;
    }
}
