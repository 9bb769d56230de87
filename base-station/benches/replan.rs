//! Register one 160 x 160 local map (8 x 8 m at 0.05 m) into the 60 x 60 m global map and replan
//! (the base station's work per map message, `Station::on_local_map`); the budget is 20 ms.
//!
//! - `strip`: the robot has mapped a 30 x 10 m strip on its way (typical mid-mission); goal 20 m
//!   ahead.
//! - `full`: the whole 60 x 60 m map is known (the worst case: the planning window is the whole
//!   map); goal 40 m away.
//!
//! The maps are a seeded field of rough patches and impassable blobs, so that the planner has
//! detours to find. Run: `cargo bench -p base-station --bench replan`.

use std::hint::black_box;
use std::time::{Duration, Instant};

use base_station::config::BaseConfig;
use base_station::fixtures::{local_map, pose};
use base_station::state::Station;
use criterion::{Criterion, criterion_group, criterion_main};
use protocol::{LocalMap, RobotId};
use terrain::planner::Algorithm;

const R: f64 = 0.05;

/// Deterministic terrain: T in [0.5, 1], with impassable blobs of about 1 m on a 5 m lattice.
fn terrain_t(x: f64, y: f64) -> f32 {
    let h = ((x * 0.37).sin() * (y * 0.23).cos() * 0.5 + 0.5) as f32;
    let (bx, by) = ((x / 5.0).rem_euclid(1.0), (y / 5.0).rem_euclid(1.0));
    let blob = (bx - 0.5).hypot(by - 0.5) < 0.1
        && (x / 5.0).floor() as i64 % 2 == (y / 5.0).floor() as i64 % 2;
    if blob { 0.0 } else { 0.5 + 0.5 * h }
}

fn map_at(seq: u64, center: [f64; 2]) -> LocalMap {
    let origin = [
        ((center[0] - 4.0) / R).round() * R,
        ((center[1] - 4.0) / R).round() * R,
    ];
    local_map(
        seq,
        seq as f64 * 0.2,
        R,
        origin,
        [160, 160],
        &[
            "traversability",
            "traversability_variance",
            "elevation",
            "elevation_variance",
        ],
        |layer, x, y| match layer {
            "traversability" => terrain_t(x, y),
            "elevation" => (x * 0.01) as f32,
            _ => 0.01,
        },
    )
}

/// A station whose map already holds the given tiles, with the robot at `start` and a goal.
fn station(tiles: &[[f64; 2]], start: [f64; 2], goal: [f64; 2]) -> (Station, RobotId) {
    station_with(Algorithm::Dijkstra, tiles, start, goal)
}

fn station_with(
    algorithm: Algorithm,
    tiles: &[[f64; 2]],
    start: [f64; 2],
    goal: [f64; 2],
) -> (Station, RobotId) {
    let mut config = BaseConfig::default();
    config.terrain.planner.algorithm = algorithm;
    let mut s = Station::new(config).expect("default config");
    let id = RobotId::new("bench").expect("valid id");
    let now = Instant::now();
    s.on_presence(&id, true, now);
    for (k, &c) in tiles.iter().enumerate() {
        s.on_local_map(&id, map_at(k as u64, c), now);
    }
    s.on_pose(&id, pose(1, 1.0, start[0], start[1]), now);
    s.set_goal(&id, goal[0], goal[1], 0.3).expect("goal inside");
    (s, id)
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("register_and_replan");
    group
        .measurement_time(Duration::from_secs(8))
        .sample_size(30);

    // A 30 x 10 m strip along y = 0, from x = -20 to 10, in 8 m tiles every 4 m.
    let strip: Vec<[f64; 2]> = (0..8)
        .flat_map(|i| {
            [
                [-16.0 + 4.0 * i as f64, -1.0],
                [-16.0 + 4.0 * i as f64, 1.0],
            ]
        })
        .collect();
    let (mut s, id) = station(&strip, [-10.0, 0.0], [10.0, 0.5]);
    let mut seq = 1000;
    group.bench_function("strip_30x10m", |b| {
        b.iter(|| {
            seq += 1;
            black_box(s.on_local_map(&id, map_at(seq, [-8.0, 0.0]), Instant::now()))
        })
    });

    let full: Vec<[f64; 2]> = (0..8)
        .flat_map(|i| (0..8).map(move |j| [-26.0 + 7.5 * i as f64, -26.0 + 7.5 * j as f64]))
        .collect();
    let (mut s, id) = station(&full, [-20.0, -20.0], [20.0, 20.0]);
    group.bench_function("full_60x60m", |b| {
        b.iter(|| {
            seq += 1;
            black_box(s.on_local_map(&id, map_at(seq, [-18.0, -18.0]), Instant::now()))
        })
    });
    // The same two with A* (same cost as Dijkstra, fewer cells expanded).
    let (mut s, id) = station_with(Algorithm::AStar, &strip, [-10.0, 0.0], [10.0, 0.5]);
    group.bench_function("strip_30x10m_astar", |b| {
        b.iter(|| {
            seq += 1;
            black_box(s.on_local_map(&id, map_at(seq, [-8.0, 0.0]), Instant::now()))
        })
    });
    let (mut s, id) = station_with(Algorithm::AStar, &full, [-20.0, -20.0], [20.0, 20.0]);
    group.bench_function("full_60x60m_astar", |b| {
        b.iter(|| {
            seq += 1;
            black_box(s.on_local_map(&id, map_at(seq, [-18.0, -18.0]), Instant::now()))
        })
    });
    group.finish();

    // The local map alone (no robot goal): registration only, for the split.
    let (mut s, id) = station(&strip, [-10.0, 0.0], [10.0, 0.5]);
    let none = RobotId::new("mapper").expect("valid id");
    s.on_presence(&none, true, Instant::now());
    let _ = id;
    c.bench_function("register_only_160x160", |b| {
        b.iter(|| {
            seq += 1;
            black_box(s.on_local_map(&none, map_at(seq, [-8.0, 0.0]), Instant::now()))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
