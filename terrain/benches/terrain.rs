//! Benchmarks of the per-frame terrain pipeline and of registration (figures in BENCHMARKS.md).
//!
//! `cargo bench -p terrain --bench terrain`
#![allow(clippy::unwrap_used)] // Benchmarks and tests: a failed unwrap is a failed run.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use terrain::elevation::{ELEVATION, ELEVATION_VARIANCE, ElevationConfig, ElevationMapper};
use terrain::grid_map::{Geometry, GridMap, Index, Position};
use terrain::registration::{LayerFusion, register};
use terrain::semantics::PLANTS;
use terrain::slope::{SlopeConfig, SlopeEstimator};
use terrain::step::StepConfig;
use terrain::traversability::{
    COLLAPSIBILITY, TRAVERSABILITY, TRAVERSABILITY_VARIANCE, TraversabilityConfig,
};

/// A deterministic uniform source (SplitMix64), so every run measures the same data.
struct Rng(u64);
impl Rng {
    fn next_f32(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn ground(x: f64, y: f64) -> f64 {
    0.1 * (x * 1.3).sin() + 0.05 * (y * 2.1).cos() + if (x - 3.0).abs() < 0.3 { 0.25 } else { 0.0 }
}

/// A 640 x 480 cloud in camera scan order, as a depth camera on a robot at the origin would see
/// the ground ahead: rows sweep from 0.5 to 3.9 m ahead, columns across a widening fan.
fn cloud() -> Vec<[f32; 3]> {
    let mut rng = Rng(7);
    let mut points = Vec::with_capacity(640 * 480);
    for row in 0..480 {
        let d = 0.5 + 3.4 * row as f64 / 479.0;
        for col in 0..640 {
            let lateral = (col as f64 / 639.0 - 0.5) * d * 1.8;
            let noise = (rng.next_f32() - 0.5) as f64 * 0.02 * d * d;
            points.push([
                d as f32,
                lateral as f32,
                (ground(d, lateral) + noise) as f32,
            ]);
        }
    }
    points
}

fn local_map() -> GridMap {
    let g = Geometry::centered(0.05, 8.0, 8.0, Position::new(0.0, 0.0)).unwrap();
    GridMap::new(g, &[]).unwrap()
}

fn bench_elevation(c: &mut Criterion) {
    let points = cloud();
    let mut mapper = ElevationMapper::new(ElevationConfig::default());
    let mut map = local_map();
    c.bench_function("elevation/integrate_307200_points_160x160", |b| {
        b.iter(|| {
            mapper.integrate(black_box(&mut map), [0.0, 0.0, 0.45], black_box(&points));
        })
    });
    // The memory floor: reading every point once, and doing nothing else.
    c.bench_function("elevation/read_307200_points_once", |b| {
        b.iter(|| {
            let mut acc = [0.0_f32; 3];
            for p in black_box(&points) {
                acc[0] += p[0];
                acc[1] += p[1];
                acc[2] += p[2];
            }
            black_box(acc)
        })
    });
}

/// A filled 160 x 160 local map: the elevation of the cloud, a plant patch and a probed spot.
fn filled_map() -> GridMap {
    let mut map = local_map();
    let mut mapper = ElevationMapper::new(ElevationConfig::default());
    // Fill every cell, so that the geometry branch runs everywhere.
    let g = *map.geometry();
    let (h, v) = ElevationMapper::layers(&mut map);
    let mut rng = Rng(3);
    for y in 0..g.height {
        for x in 0..g.width {
            let p = g.position_of(Index::new(x, y));
            map.set(
                h,
                Index::new(x, y),
                ground(p.x, p.y) as f32 + 0.01 * rng.next_f32(),
            );
            map.set(v, Index::new(x, y), 1e-4);
        }
    }
    mapper.integrate(&mut map, [0.0, 0.0, 0.45], &cloud()[..1000]);
    let plants = map.ensure_layer(PLANTS);
    let c = map.ensure_layer(COLLAPSIBILITY);
    for y in 40..90 {
        for x in 100..150 {
            map.set(plants, Index::new(x, y), 0.9);
        }
    }
    for y in 60..70 {
        for x in 110..120 {
            map.set(c, Index::new(x, y), 0.8);
        }
    }
    map
}

fn bench_features(c: &mut Criterion) {
    let mut map = filled_map();
    let mut slope = SlopeEstimator::new(SlopeConfig::default());
    let trav = TraversabilityConfig::default();
    c.bench_function("features/slope_roughness_160x160", |b| {
        b.iter(|| slope.update(black_box(&mut map)).unwrap())
    });
    c.bench_function("features/traversability_160x160", |b| {
        b.iter(|| trav.update_map(black_box(&mut map), 0.7).unwrap())
    });
    c.bench_function("features/slope_roughness_traversability_160x160", |b| {
        b.iter(|| {
            slope.update(black_box(&mut map)).unwrap();
            trav.update_map(black_box(&mut map), 0.7).unwrap();
        })
    });
}

fn bench_step(c: &mut Criterion) {
    let step = StepConfig::default();
    let (w, h) = (160, 160);
    let (mut out, mut upper) = (vec![0.0_f32; w * h], vec![0.0_f32; w * h]);
    let canopy = vec![false; w * h];
    // The ramps, bumps and 0.25 m block of the map above, and the worst case: every cell
    // 0.1 m from its neighbours at random (rough rock at the scale of a cell), so that almost
    // every pair's difference exceeds its noise and its level ground is checked.
    let map = filled_map();
    let heights = map.to_row_major(map.layer_id(ELEVATION).unwrap());
    let variances = map.to_row_major(map.layer_id(ELEVATION_VARIANCE).unwrap());
    let mut rng = Rng(11);
    let rough: Vec<f32> = (0..w * h).map(|_| 0.1 * rng.next_f32()).collect();
    let tight = vec![1e-6_f32; w * h];
    c.bench_function("features/step_160x160", |b| {
        b.iter(|| {
            step.compute(
                black_box(&heights),
                &variances,
                &canopy,
                [w, h],
                0.05,
                [&mut out, &mut upper],
            )
        })
    });
    c.bench_function("features/step_160x160_rough", |b| {
        b.iter(|| {
            step.compute(
                black_box(&rough),
                &tight,
                &canopy,
                [w, h],
                0.05,
                [&mut out, &mut upper],
            )
        })
    });
}

fn bench_registration(c: &mut Criterion) {
    let mut local = filled_map();
    SlopeEstimator::new(SlopeConfig::default())
        .update(&mut local)
        .unwrap();
    TraversabilityConfig::default()
        .update_map(&mut local, 0.7)
        .unwrap();
    // The robot has walked: the local buffer wraps, as it does in the field.
    local.move_to(Position::new(50.37, 41.82));
    let gg = Geometry::new(0.05, 2000, 2000, Position::new(0.0, 0.0)).unwrap();
    let mut global = GridMap::new(gg, &[]).unwrap();
    let traversability = LayerFusion {
        layer: TRAVERSABILITY.into(),
        variance_layer: Some(TRAVERSABILITY_VARIANCE.into()),
        variance: 0.05,
        min_variance: 1e-4,
    };
    let all = vec![
        traversability.clone(),
        LayerFusion {
            layer: ELEVATION.into(),
            variance_layer: Some(ELEVATION_VARIANCE.into()),
            variance: 1e-3,
            min_variance: 1e-6,
        },
        LayerFusion {
            layer: PLANTS.into(),
            variance_layer: None,
            variance: 0.05,
            min_variance: 1e-3,
        },
        LayerFusion {
            layer: COLLAPSIBILITY.into(),
            variance_layer: None,
            variance: 1e-4,
            min_variance: 1e-5,
        },
    ];
    register(&mut global, &local, &all, 0.0).unwrap();
    c.bench_function("registration/160x160_into_2000x2000_traversability", |b| {
        b.iter(|| {
            register(
                black_box(&mut global),
                black_box(&local),
                std::slice::from_ref(&traversability),
                0.01,
            )
            .unwrap()
        })
    });
    c.bench_function("registration/160x160_into_2000x2000_four_layers", |b| {
        b.iter(|| register(black_box(&mut global), black_box(&local), &all, 0.01).unwrap())
    });
}

criterion_group!(
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench_elevation, bench_features, bench_step, bench_registration
);
criterion_main!(benches);
