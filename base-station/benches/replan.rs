//! Register one 160 x 160 local map (8 x 8 m at 0.05 m) into the 60 x 60 m global map and replan
//! (the base station's work per map message, `Station::on_local_map`); the budget is 20 ms.
//!
//! - `strip`: the robot has mapped a 30 x 10 m strip on its way (typical mid-mission); goal 20 m
//!   ahead.
//! - `full`: the whole 60 x 60 m map is known (the worst case: the planning window is the whole
//!   map); goal 40 m away.
//!
//! In each iteration the robot has walked 0.1 m further along its planned path (0.5 m/s at the
//! 5 Hz map rate, back to its start after 40 maps) and sends the local map around it, whose
//! traversability carries fresh noise of +-0.03 in every cell: what it measures moves the global
//! map both up and down under the whole local map, as a real robot's does. `first_plan_*` is
//! the plan right after a goal is set (nothing learned yet, the window prepared anew).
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

/// Measurement noise in [-0.03, 0.03], a hash of the map's seq and the cell.
fn noise(seq: u64, x: f64, y: f64) -> f32 {
    let (cx, cy) = ((x / R).floor() as i64 as u64, (y / R).floor() as i64 as u64);
    let mut z = seq
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add(cx.wrapping_mul(0xbf58_476d_1ce4_e5b9))
        .wrapping_add(cy.wrapping_mul(0x94d0_49bb_1331_11eb));
    z ^= z >> 31;
    z = z.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z ^= z >> 29;
    ((z >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.06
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
            "traversability" => match terrain_t(x, y) {
                0.0 => 0.0,
                t => (t + noise(seq, x, y)).clamp(0.1, 1.0),
            },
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

/// A bench case: its name, the tiles mapped before, the robot's start and its goal.
type Case<'a> = (&'a str, &'a [[f64; 2]], [f64; 2], [f64; 2]);

/// A robot walking along its path: each call moves it 0.1 m further along the path it was
/// given, sends its pose and then a local map around it, and returns the time of the map alone.
struct Walk {
    station: Station,
    id: RobotId,
    start: [f64; 2],
    at: [f64; 2],
    seq: u64,
}

impl Walk {
    fn new(algorithm: Algorithm, tiles: &[[f64; 2]], start: [f64; 2], goal: [f64; 2]) -> Self {
        let (station, id) = station_with(algorithm, tiles, start, goal);
        Self {
            station,
            id,
            start,
            at: start,
            seq: 1000,
        }
    }

    fn step(&mut self) -> Duration {
        self.seq += 1;
        self.at = if self.seq.is_multiple_of(40) {
            self.start
        } else {
            let path = self.station.robot(&self.id).and_then(|r| r.path.as_ref());
            let next = path.and_then(|p| p.waypoints.get(1)).copied();
            next.map_or(self.at, |[x, y]| {
                let (dx, dy) = (x - self.at[0], y - self.at[1]);
                let d = dx.hypot(dy);
                let s = (0.1 / d).min(1.0);
                [self.at[0] + dx * s, self.at[1] + dy * s]
            })
        };
        let now = Instant::now();
        self.station.on_pose(
            &self.id,
            pose(self.seq, self.seq as f64 * 0.2, self.at[0], self.at[1]),
            now,
        );
        let map = map_at(self.seq, self.at);
        let started = Instant::now();
        black_box(self.station.on_local_map(&self.id, map, now));
        let took = started.elapsed();
        let robot = self.station.robot(&self.id).expect("robot");
        assert!(robot.no_path.is_none(), "no path: {:?}", robot.no_path);
        took
    }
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
    let full: Vec<[f64; 2]> = (0..8)
        .flat_map(|i| (0..8).map(move |j| [-26.0 + 7.5 * i as f64, -26.0 + 7.5 * j as f64]))
        .collect();
    let cases: [Case; 2] = [
        ("strip_30x10m", &strip, [-10.0, 0.0], [10.0, 0.5]),
        ("full_60x60m", &full, [-20.0, -20.0], [20.0, 20.0]),
    ];
    // The first maps after the goal was set, one by one: the second plan builds the costs to
    // the goal, and the global map still moves a lot under the first maps (criterion's figures
    // below are for the steady state, after hundreds).
    for (name, tiles, start, goal) in cases {
        let mut walk = Walk::new(Algorithm::AStar, tiles, start, goal);
        let mut ms: Vec<f64> = (0..30).map(|_| walk.step().as_secs_f64() * 1e3).collect();
        let first = ms[0];
        ms.sort_by(f64::total_cmp);
        eprintln!(
            "{name}_astar, the 30 maps after the goal: the first (builds the costs to the goal) \
             {first:.1} ms, then median {:.1} ms, max of the rest {:.1} ms",
            ms[15],
            ms.iter()
                .copied()
                .filter(|&t| t != first)
                .fold(0.0, f64::max)
        );
    }
    for (name, tiles, start, goal) in cases {
        for (suffix, algorithm) in [("", Algorithm::Dijkstra), ("_astar", Algorithm::AStar)] {
            let mut walk = Walk::new(algorithm, tiles, start, goal);
            group.bench_function(format!("{name}{suffix}"), |b| {
                b.iter_custom(|iters| (0..iters).map(|_| walk.step()).sum())
            });
        }
    }
    group.finish();

    // The plan right after a goal is set: the window prepared anew, nothing learned.
    let mut first = c.benchmark_group("first_plan");
    first
        .measurement_time(Duration::from_secs(8))
        .sample_size(20);
    for (name, tiles, start, goal) in cases {
        let (mut s, id) = station_with(Algorithm::AStar, tiles, start, goal);
        let mut k = 0u32;
        first.bench_function(format!("{name}_astar"), |b| {
            b.iter(|| {
                // Alternating goals 0.5 m apart, so that every plan starts afresh.
                k += 1;
                let y = goal[1] + f64::from(k % 2) * 0.5;
                black_box(s.set_goal(&id, goal[0], y, 0.3).expect("goal inside"))
            })
        });
    }
    first.finish();

    // The local map alone (no robot goal): registration only, for the split.
    let (mut s, _) = station(&strip, [-10.0, 0.0], [10.0, 0.5]);
    let none = RobotId::new("mapper").expect("valid id");
    s.on_presence(&none, true, Instant::now());
    let mut seq = 5000;
    c.bench_function("register_only_160x160", |b| {
        b.iter(|| {
            seq += 1;
            black_box(s.on_local_map(&none, map_at(seq, [-8.0, 0.0]), Instant::now()))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
