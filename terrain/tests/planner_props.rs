//! Property tests of `terrain::planner` on small random grids, checked against an independent
//! restatement of the planning rules (`Oracle`): a brute-force clearance field, the move rules,
//! a plain BFS for reachability and a plain Dijkstra for the optimum cost.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};
use std::f64::consts::SQRT_2;

use proptest::prelude::*;
use terrain::grid_map::Index;
use terrain::planner::{
    Algorithm, Blocked, Path, PlanError, Planner, PlannerConfig, PreparedGrid, TraversabilityGrid,
};

#[derive(Clone, Debug)]
struct Case {
    width: usize,
    height: usize,
    resolution_m: f64,
    values: Vec<f32>,
    config: PlannerConfig,
    start: Index,
    goal: Index,
    /// Whether to move the start and goal to the nearest usable cells in scan order, so that
    /// most cases plan a path rather than stop at a blocked start or goal.
    snap: bool,
    /// When snapping, whether the start must be free rather than merely passable (an inflated
    /// start tests the escape moves).
    snap_start_free: bool,
}

fn case() -> impl Strategy<Value = Case> {
    let config = (
        0.0..5.0f64,
        prop_oneof![Just(0.05), 0.0..0.3f64],
        prop_oneof![Just(0.9), 0.0..=1.0f64],
        // The footprint radius in cells.
        prop_oneof![
            Just(0.0),
            Just(0.5),
            Just(1.0),
            Just(1.5),
            Just(2.0),
            Just(2.3)
        ],
        // How far the comfort radius lies beyond the footprint's, in cells, and its cost.
        prop_oneof![Just(0.0), 0.0..4.0f64],
        prop_oneof![Just(0.0), Just(1.0), 0.0..3.0f64],
    );
    (
        2usize..=40,
        2usize..=40,
        prop_oneof![Just(0.05), Just(0.3), Just(1.0)],
        0u32..15,
        config,
    )
        .prop_flat_map(|(width, height, resolution_m, obstacle_percent, config)| {
            let cell = (0u32..100, 0.0f32..=1.0).prop_map(move |(kind, value)| {
                if kind < obstacle_percent {
                    value * 0.05
                } else if kind < obstacle_percent + 8 {
                    f32::NAN
                } else {
                    value
                }
            });
            (
                prop::collection::vec(cell, width * height),
                (0..width, 0..height),
                (0..width, 0..height),
                prop::bool::weighted(0.7),
                prop::bool::weighted(0.6),
            )
                .prop_map(move |(values, start, goal, snap, snap_start_free)| {
                    let (k, threshold, unknown, radius_cells, comfort_cells, comfort_cost) = config;
                    Case {
                        width,
                        height,
                        resolution_m,
                        values,
                        config: PlannerConfig {
                            algorithm: Algorithm::Dijkstra,
                            cost_weight_k: k,
                            impassable_threshold: threshold,
                            unknown_score: unknown,
                            inflation_radius_m: radius_cells * resolution_m,
                            narrow_inflation_radius_m: radius_cells * resolution_m,
                            comfort_radius_m: (radius_cells + comfort_cells) * resolution_m,
                            comfort_cost,
                        },
                        start: Index::new(start.0, start.1),
                        goal: Index::new(goal.0, goal.1),
                        snap,
                        snap_start_free,
                    }
                })
        })
}

/// The planning rules restated from the module documentation, by brute force.
struct Oracle<'a> {
    case: &'a Case,
    score: Vec<f64>,
    impassable: Vec<bool>,
    /// Squared distance in cells² to the nearest impassable cell, `None` if there is none.
    clearance_sq: Vec<Option<u64>>,
    inflated: Vec<bool>,
}

impl<'a> Oracle<'a> {
    fn new(case: &'a Case) -> Self {
        let config = &case.config;
        let score: Vec<f64> = case
            .values
            .iter()
            .map(|&t| {
                if t.is_nan() {
                    config.unknown_score
                } else {
                    f64::from(t).clamp(0.0, 1.0)
                }
            })
            .collect();
        let impassable: Vec<bool> = score
            .iter()
            .map(|&s| s <= config.impassable_threshold)
            .collect();
        let obstacles: Vec<(usize, usize)> = (0..score.len())
            .filter(|&id| impassable[id])
            .map(|id| (id % case.width, id / case.width))
            .collect();
        let clearance_sq: Vec<Option<u64>> = (0..score.len())
            .map(|id| {
                let (x, y) = (id % case.width, id / case.width);
                obstacles
                    .iter()
                    .map(|&(ox, oy)| (x.abs_diff(ox).pow(2) + y.abs_diff(oy).pow(2)) as u64)
                    .min()
            })
            .collect();
        // "Within the radius", with the documented relative tolerance of 1e-9.
        let radius_cells = config.inflation_radius_m / case.resolution_m;
        let limit_sq = radius_cells * radius_cells * (1.0 + 1e-9);
        let inflated = (0..score.len())
            .map(|id| !impassable[id] && clearance_sq[id].is_some_and(|sq| sq as f64 <= limit_sq))
            .collect();
        Self {
            case,
            score,
            impassable,
            clearance_sq,
            inflated,
        }
    }

    fn id(&self, cell: Index) -> usize {
        cell.y * self.case.width + cell.x
    }

    fn free(&self, cell: Index) -> bool {
        let id = self.id(cell);
        !self.impassable[id] && !self.inflated[id]
    }

    fn is_neighbour(a: Index, b: Index) -> bool {
        a != b && a.x.abs_diff(b.x) <= 1 && a.y.abs_diff(b.y) <= 1
    }

    /// Whether the rules allow the move `a -> b` between two 8-neighbours inside the grid.
    fn allowed(&self, a: Index, b: Index) -> bool {
        let diagonal = a.x != b.x && a.y != b.y;
        let beside = [Index::new(b.x, a.y), Index::new(a.x, b.y)];
        let (ia, ib) = (self.id(a), self.id(b));
        if self.impassable[ib] {
            false
        } else if self.inflated[ib] {
            // Escape: no nearer impassable terrain, and no corner cut past an impassable cell.
            self.clearance_sq[ib] >= self.clearance_sq[ia]
                && (!diagonal || beside.iter().all(|&c| !self.impassable[self.id(c)]))
        } else {
            !diagonal || beside.iter().all(|&c| self.free(c))
        }
    }

    fn neighbours(&self, a: Index) -> impl Iterator<Item = Index> + '_ {
        let (w, h) = (self.case.width, self.case.height);
        (-1isize..=1)
            .flat_map(|dy| (-1isize..=1).map(move |dx| (dx, dy)))
            .filter_map(move |(dx, dy)| {
                let x = a.x.checked_add_signed(dx).filter(|&x| x < w)?;
                let y = a.y.checked_add_signed(dy).filter(|&y| y < h)?;
                Some(Index::new(x, y))
            })
            .filter(move |&b| b != a && self.allowed(a, b))
    }

    fn edge_cost(&self, a: Index, b: Index) -> f64 {
        let d = if a.x != b.x && a.y != b.y {
            SQRT_2
        } else {
            1.0
        } * self.case.resolution_m;
        // The comfort cost of `b`'s clearance (none with no impassable cell anywhere).
        let comfort = self.clearance_sq[self.id(b)].map_or(0.0, |sq| {
            self.case
                .config
                .comfort_extra((sq as f64).sqrt() * self.case.resolution_m)
        });
        d * (1.0 + self.case.config.cost_weight_k * (1.0 - self.score[self.id(b)]) + comfort)
    }

    /// The first cell from `from` on, in scan order and wrapping around, that satisfies `usable`;
    /// `from` itself if there is none.
    fn snap(&self, from: Index, usable: impl Fn(usize) -> bool) -> Index {
        let cells = self.score.len();
        (0..cells)
            .map(|offset| (self.id(from) + offset) % cells)
            .find(|&id| usable(id))
            .map_or(from, |id| {
                Index::new(id % self.case.width, id / self.case.width)
            })
    }

    fn reachable_by_bfs(&self, start: Index, goal: Index) -> bool {
        let mut seen = vec![false; self.score.len()];
        let mut queue = VecDeque::from([start]);
        seen[self.id(start)] = true;
        while let Some(a) = queue.pop_front() {
            if a == goal {
                return true;
            }
            for b in self.neighbours(a) {
                if !std::mem::replace(&mut seen[self.id(b)], true) {
                    queue.push_back(b);
                }
            }
        }
        false
    }

    /// The optimum cost by a plain Dijkstra with `f64` costs straight from the scores.
    fn optimum_cost(&self, start: Index, goal: Index) -> Option<f64> {
        let mut best = vec![f64::INFINITY; self.score.len()];
        let mut heap = BinaryHeap::from([Reverse((0u64, self.id(start)))]);
        best[self.id(start)] = 0.0;
        while let Some(Reverse((bits, id))) = heap.pop() {
            let cost = f64::from_bits(bits);
            if cost > best[id] {
                continue;
            }
            let a = Index::new(id % self.case.width, id / self.case.width);
            if a == goal {
                return Some(cost);
            }
            for b in self.neighbours(a) {
                let next = cost + self.edge_cost(a, b);
                if next < best[self.id(b)] {
                    best[self.id(b)] = next;
                    heap.push(Reverse((next.to_bits(), self.id(b))));
                }
            }
        }
        None
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1e-12)
}

fn plan(case: &Case, start: Index, goal: Index, algorithm: Algorithm) -> Result<Path, PlanError> {
    let grid = TraversabilityGrid {
        width: case.width,
        height: case.height,
        resolution_m: case.resolution_m,
        values: &case.values,
    };
    let prepared = PreparedGrid::new(&grid, &case.config).expect("valid case");
    Planner::new().plan_with(&prepared, start, goal, algorithm)
}

fn check_path(
    oracle: &Oracle,
    path: &Path,
    start: Index,
    goal: Index,
) -> Result<(), TestCaseError> {
    let case = oracle.case;
    prop_assert_eq!(path.cells.first(), Some(&start));
    prop_assert_eq!(path.cells.last(), Some(&goal));
    let mut cost = 0.0;
    let mut length_m = 0.0;
    for pair in path.cells.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        prop_assert!(
            Oracle::is_neighbour(a, b),
            "{a:?} -> {b:?} is not an 8-neighbour move"
        );
        prop_assert!(oracle.allowed(a, b), "{a:?} -> {b:?} breaks the move rules");
        cost += oracle.edge_cost(a, b);
        length_m += if a.x != b.x && a.y != b.y {
            SQRT_2
        } else {
            1.0
        } * case.resolution_m;
    }
    // Never on an impassable cell; inflated cells only as a prefix from the start (the escape),
    // and every other cell farther than the footprint radius from impassable terrain.
    let ids: Vec<usize> = path.cells.iter().map(|&c| oracle.id(c)).collect();
    prop_assert!(ids.iter().all(|&id| !oracle.impassable[id]));
    let escape = ids.iter().take_while(|&&id| oracle.inflated[id]).count();
    prop_assert!(ids[escape..].iter().all(|&id| !oracle.inflated[id]));
    for &id in &ids[escape..] {
        if let Some(sq) = oracle.clearance_sq[id] {
            let clearance_m = (sq as f64).sqrt() * case.resolution_m;
            prop_assert!(clearance_m > case.config.inflation_radius_m);
        }
    }
    prop_assert!(
        close(path.cost, cost),
        "cost {} != sum of edges {}",
        path.cost,
        cost
    );
    prop_assert!(close(path.length_m, length_m) || path.cells.len() == 1);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    #[test]
    fn paths_obey_the_rules_and_are_optimal(case in case()) {
        let oracle = Oracle::new(&case);
        let (start_cell, goal_cell) = if case.snap {
            (
                oracle.snap(case.start, |id| {
                    !oracle.impassable[id] && (!case.snap_start_free || !oracle.inflated[id])
                }),
                oracle.snap(case.goal, |id| !oracle.impassable[id] && !oracle.inflated[id]),
            )
        } else {
            (case.start, case.goal)
        };
        let dijkstra = plan(&case, start_cell, goal_cell, Algorithm::Dijkstra);
        let a_star = plan(&case, start_cell, goal_cell, Algorithm::AStar);
        let start = oracle.id(start_cell);
        let goal = oracle.id(goal_cell);
        match (&dijkstra, &a_star) {
            (Ok(d), Ok(a)) => {
                check_path(&oracle, d, start_cell, goal_cell)?;
                check_path(&oracle, a, start_cell, goal_cell)?;
                prop_assert!(close(d.cost, a.cost), "Dijkstra {} != A* {}", d.cost, a.cost);
                let optimum = oracle.optimum_cost(start_cell, goal_cell);
                prop_assert!(optimum.is_some_and(|o| close(o, d.cost)), "{} vs {:?}", d.cost, optimum);
            }
            (Err(d), Err(a)) => {
                prop_assert_eq!(d, a);
                match *d {
                    PlanError::StartBlocked { .. } => prop_assert!(oracle.impassable[start]),
                    PlanError::GoalBlocked { reason: Blocked::Impassable, .. } => {
                        prop_assert!(!oracle.impassable[start] && oracle.impassable[goal]);
                    }
                    PlanError::GoalBlocked { reason: Blocked::WithinFootprint, .. } => {
                        prop_assert!(!oracle.impassable[start] && oracle.inflated[goal]);
                    }
                    PlanError::Unreachable { .. } => {
                        prop_assert!(!oracle.impassable[start] && oracle.free(goal_cell));
                        let reachable = oracle.reachable_by_bfs(start_cell, goal_cell);
                        prop_assert!(!reachable, "BFS reaches the goal");
                    }
                    ref other => prop_assert!(false, "unexpected error {other}"),
                }
            }
            _ => prop_assert!(false, "Dijkstra {dijkstra:?} but A* {a_star:?}"),
        }
        // Conversely: whenever the start is passable and the goal free and reachable, a path is
        // returned (checked above); so whenever an error is returned, it is one of the above.
        let usable = !oracle.impassable[start] && oracle.free(goal_cell);
        if usable && oracle.reachable_by_bfs(start_cell, goal_cell) {
            prop_assert!(dijkstra.is_ok());
        }
    }

    #[test]
    fn cells_outside_the_grid_are_reported(
        width in 1usize..10, height in 1usize..10, dx in 0usize..5, dy in 0usize..5,
    ) {
        let values = vec![1.0; width * height];
        let grid = TraversabilityGrid { width, height, resolution_m: 0.1, values: &values };
        let prepared = PreparedGrid::new(&grid, &PlannerConfig::default()).unwrap();
        let mut planner = Planner::new();
        let inside = Index::new(0, 0);
        let outside = Index::new(width + dx, dy);
        prop_assert_eq!(
            planner.plan(&prepared, outside, inside),
            Err(PlanError::StartOutside { start: outside, width, height })
        );
        prop_assert_eq!(
            planner.plan(&prepared, inside, outside),
            Err(PlanError::GoalOutside { goal: outside, width, height })
        );
    }
}
