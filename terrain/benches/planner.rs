//! Planner benchmarks on a 1000 x 1000 grid (50 x 50 m at 0.05 m), corner to corner, on the
//! maps of `maps.rs`. We compare our Dijkstra and A* with the `pathfinding` crate's on the same graph and the same
//! costs. `pathfinding` needs `Ord` costs, so its edge costs are our `f64` costs in micro-units,
//! rounded up to `u64` (rounding up keeps its A* heuristic, rounded down, admissible).
//!
//! Run: `cargo bench -p terrain --bench planner`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use pathfinding::prelude::{astar, dijkstra};
use terrain::grid_map::Index;

#[path = "support/maps.rs"]
mod maps;
use maps::{RESOLUTION_M, SIDE, Walls, make_map};
use terrain::planner::{
    Algorithm, CellClass, GoalMemory, Planner, PlannerConfig, PreparedGrid, TraversabilityGrid,
};

const MICRO: f64 = 1e6;

/// The same graph as `PreparedGrid`'s, in flat arrays, for `pathfinding`'s successor function.
/// The start is free, so the escape moves of the inflated zone can never be taken and are left
/// out (setup asserts it).
struct FlatGraph {
    free: Vec<bool>,
    /// Per cell, the cost in micro-units of entering it orthogonally and diagonally.
    enter_micro: Vec<[u64; 2]>,
    heuristic_scale_micro: f64,
}

impl FlatGraph {
    fn new(prepared: &PreparedGrid) -> Self {
        let cells = (0..SIDE * SIDE).map(|id| Index::new(id % SIDE, id / SIDE));
        let mut free = Vec::new();
        let mut enter_micro = Vec::new();
        let mut min_factor = f64::INFINITY;
        for cell in cells {
            let class = prepared.class(cell).expect("cell in grid");
            let factor = prepared.step_factor(cell).expect("cell in grid");
            if class != CellClass::Impassable {
                min_factor = min_factor.min(factor);
            }
            free.push(class == CellClass::Free);
            enter_micro.push([
                (RESOLUTION_M * factor * MICRO).ceil() as u64,
                (RESOLUTION_M * std::f64::consts::SQRT_2 * factor * MICRO).ceil() as u64,
            ]);
        }
        Self {
            free,
            enter_micro,
            heuristic_scale_micro: min_factor * RESOLUTION_M * MICRO,
        }
    }

    /// Successors without allocation: a fixed array and a count.
    fn successors(&self, &id: &usize) -> impl Iterator<Item = (usize, u64)> + use<> {
        let (x, y) = ((id % SIDE) as isize, (id / SIDE) as isize);
        let free = |dx: isize, dy: isize| {
            let (nx, ny) = (x + dx, y + dy);
            (0..SIDE as isize).contains(&nx)
                && (0..SIDE as isize).contains(&ny)
                && self.free[ny as usize * SIDE + nx as usize]
        };
        let mut out = [(0usize, 0u64); 8];
        let mut count = 0;
        for (dx, dy) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (-1, 1),
            (1, -1),
            (-1, -1),
        ] {
            let diagonal = dx != 0 && dy != 0;
            if free(dx, dy) && (!diagonal || (free(dx, 0) && free(0, dy))) {
                let next = ((y + dy) * SIDE as isize + x + dx) as usize;
                out[count] = (next, self.enter_micro[next][usize::from(diagonal)]);
                count += 1;
            }
        }
        out.into_iter().take(count)
    }

    fn heuristic(&self, &id: &usize, goal: usize) -> u64 {
        let dx = (id % SIDE).abs_diff(goal % SIDE) as f64;
        let dy = (id / SIDE).abs_diff(goal / SIDE) as f64;
        let octile = dx.max(dy) + (std::f64::consts::SQRT_2 - 1.0) * dx.min(dy);
        (octile * self.heuristic_scale_micro).floor() as u64
    }
}

/// Asserts that our two searches and `pathfinding`'s two find the same cost, then benchmarks
/// all four.
fn bench_plans(c: &mut Criterion, walls: Walls) {
    let values = make_map(walls);
    let grid = TraversabilityGrid {
        width: SIDE,
        height: SIDE,
        resolution_m: RESOLUTION_M,
        values: &values,
    };
    let prepared = PreparedGrid::new(&grid, &PlannerConfig::default()).expect("valid bench grid");
    let (start, goal) = (Index::new(10, 10), Index::new(989, 989));
    assert_eq!(prepared.class(start), Some(CellClass::Free));
    let (start_id, goal_id) = (start.y * SIDE + start.x, goal.y * SIDE + goal.x);

    let mut planner = Planner::with_capacity(SIDE * SIDE);
    let ours = planner
        .plan_with(&prepared, start, goal, Algorithm::Dijkstra)
        .expect("a path exists");
    let ours_a_star = planner
        .plan_with(&prepared, start, goal, Algorithm::AStar)
        .expect("a path exists");
    assert!((ours.cost - ours_a_star.cost).abs() <= 1e-9 * ours.cost);
    let graph = FlatGraph::new(&prepared);
    let pf_dijkstra = dijkstra(&start_id, |n| graph.successors(n), |&n| n == goal_id);
    let pf_astar = astar(
        &start_id,
        |n| graph.successors(n),
        |n| graph.heuristic(n, goal_id),
        |&n| n == goal_id,
    );
    for (name, found) in [("dijkstra", pf_dijkstra), ("astar", pf_astar)] {
        let (cells, _micro) = found.expect("pathfinding finds a path");
        // Its path re-costed with our f64 costs: at least our optimum, and above it by at most
        // the rounding of both paths' edges (under one micro-unit each).
        let recosted: f64 = cells
            .windows(2)
            .map(|pair| {
                let cell = |id: usize| Index::new(id % SIDE, id / SIDE);
                prepared
                    .edge_cost(cell(pair[0]), cell(pair[1]))
                    .expect("pathfinding's move is one of ours")
            })
            .sum();
        let slack = (cells.len() + ours.cells.len()) as f64 / MICRO;
        assert!(
            recosted >= ours.cost * (1.0 - 1e-12) && recosted <= ours.cost + slack,
            "pathfinding {name}: {recosted} vs ours {}",
            ours.cost
        );
    }
    eprintln!(
        "{walls:?}: cost {:.3}, length {:.2} m over {} cells; expanded by Dijkstra {}, by A* {}",
        ours.cost,
        ours.length_m,
        ours.cells.len(),
        ours.expanded,
        ours_a_star.expanded
    );

    let mut group = c.benchmark_group(format!("plan_{walls:?}_1000x1000"));
    group.bench_function("ours_dijkstra", |b| {
        b.iter(|| planner.plan_with(&prepared, black_box(start), goal, Algorithm::Dijkstra))
    });
    group.bench_function("ours_a_star", |b| {
        b.iter(|| planner.plan_with(&prepared, black_box(start), goal, Algorithm::AStar))
    });
    group.bench_function("pathfinding_dijkstra", |b| {
        b.iter(|| {
            dijkstra(
                black_box(&start_id),
                |n| graph.successors(n),
                |&n| n == goal_id,
            )
        })
    });
    group.bench_function("pathfinding_astar", |b| {
        b.iter(|| {
            astar(
                black_box(&start_id),
                |n| graph.successors(n),
                |n| graph.heuristic(n, goal_id),
                |&n| n == goal_id,
            )
        })
    });
    // Replanning to the same goal as the robot walks, as the base station does: the second plan
    // builds the costs to the goal, later ones use them. The start moves along the path.
    let mut memory = GoalMemory::new();
    for _ in 0..2 {
        planner
            .plan_remembering(&prepared, start, goal, &mut memory)
            .expect("a path exists");
    }
    let walk: Vec<Index> = ours.cells.iter().step_by(4).take(100).copied().collect();
    let mut k = 0;
    let replan = planner
        .plan_remembering(&prepared, walk[1], goal, &mut memory)
        .expect("a path exists");
    let fresh = planner
        .plan_with(&prepared, walk[1], goal, Algorithm::Dijkstra)
        .expect("a path exists");
    assert!((replan.cost - fresh.cost).abs() <= 1e-9 * fresh.cost);
    eprintln!(
        "{walls:?}: a replan from along the path expands {} cells",
        replan.expanded
    );
    // The plan that builds the costs to the goal (one backward Dijkstra over the whole grid,
    // then A* on them): the second on a fresh memory; the first, a plain A*, is not timed.
    group.bench_function("goal_memory_build_and_plan", |b| {
        b.iter_custom(|iters| {
            (0..iters)
                .map(|_| {
                    let mut fresh = GoalMemory::new();
                    let _ = planner.plan_remembering(&prepared, walk[1], goal, &mut fresh);
                    let started = std::time::Instant::now();
                    black_box(planner.plan_remembering(&prepared, walk[1], goal, &mut fresh))
                        .expect("a path exists");
                    started.elapsed()
                })
                .sum()
        })
    });
    group.bench_function("ours_a_star_replan_same_goal", |b| {
        b.iter(|| {
            k = (k + 1) % walk.len();
            planner.plan_remembering(&prepared, black_box(walk[k]), goal, &mut memory)
        })
    });
    group.finish();
}

fn benches(c: &mut Criterion) {
    bench_plans(c, Walls::Detour);
    bench_plans(c, Walls::Maze);

    let values = make_map(Walls::Detour);
    let grid = TraversabilityGrid {
        width: SIDE,
        height: SIDE,
        resolution_m: RESOLUTION_M,
        values: &values,
    };
    let config = PlannerConfig::default();
    let mut group = c.benchmark_group("prepare_1000x1000");
    group.bench_function("score_inflate_masks", |b| {
        b.iter(|| PreparedGrid::new(black_box(&grid), &config))
    });
    // Re-reading a 160 x 160 local map's worth of cells, as each map message brings.
    let mut prepared = PreparedGrid::new(&grid, &config).expect("valid bench grid");
    let rect = terrain::grid_map::CellRect::new(420, 420, 160, 160);
    let patch: Vec<f32> = (0..160 * 160)
        .map(|k| values[(420 + k / 160) * SIDE + 420 + k % 160])
        .collect();
    group.bench_function("update_160x160", |b| {
        b.iter(|| prepared.update(black_box(rect), &patch))
    });
    group.finish();
}

criterion_group! {
    name = planner;
    config = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5));
    targets = benches
}
criterion_main!(planner);
