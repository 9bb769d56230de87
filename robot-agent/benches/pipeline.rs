//! The whole per-frame pipeline on simulated 424 x 240 frames (figures in BENCHMARKS.md):
//! deprojection, segmentation, elevation, semantics, probe verdicts and regions, slope,
//! roughness and traversability; and the encoding of the local map for the wire.
//!
//! `cargo bench -p robot-agent --bench pipeline`
#![allow(clippy::unwrap_used)] // Benchmarks and tests: a failed unwrap is a failed run.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use hardware::{DepthCamera, LeggedBase};
use robot_agent::map_stream::wire_map;
use robot_agent::perception::{Perception, PerceptionConfig};
use robot_agent::probing::ProbingMap;
use robot_agent::segmenter::ColourIndexSegmenter;
use sim::Simulator;
use sim::scenario::Scenario;
use terrain::config::TerrainConfig;
use terrain::grid_map::Position;

fn bench_pipeline(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/seed-simulation.toml");
    let scenario = Scenario::load(&path).unwrap();
    let mut sim = Simulator::new(scenario, None);
    // Walk a little so that the frames see the gate and the plants, then take frames.
    let mut frames = Vec::new();
    for _ in 0..60 {
        sim.hardware().command_velocity(hardware::VelocityCommand {
            forward_mps: 0.4,
            yaw_rate_radps: 0.0,
        });
        sim.step(0.1);
        if let Some(f) = sim.hardware().poll_frame() {
            frames.push((f, sim.hardware().odometry()));
        }
    }
    assert!(frames.len() > 20);
    let mount = sim.hardware().mount();
    let ground_z = 0.0;
    let terrain = TerrainConfig::default();
    let start = frames[0].1;
    let mut perception = Perception::new(
        PerceptionConfig::default(),
        terrain.clone(),
        Box::new(ColourIndexSegmenter::default()),
        Position::new(start.x_m, start.y_m),
    )
    .unwrap();
    let mut probing = ProbingMap::new();
    let mut i = 0;
    c.bench_function("agent/frame_pipeline_424x240", |b| {
        b.iter(|| {
            let (frame, odom) = &frames[i % frames.len()];
            i += 1;
            let stats =
                perception.process(black_box(frame), &odom.world_from_body(), &mount, ground_z);
            probing.update(perception.map_mut(), &terrain, 0.5);
            perception.update_traversability().unwrap();
            black_box(stats)
        })
    });
    let odom = frames.last().unwrap().1;
    let map = wire_map(perception.map(), 1, 10.0, &odom);
    let bytes = protocol::encode(&map);
    println!(
        "local map on the wire: {} layers, {} x {} cells, {} bytes ({:.1} KB/s at 5 Hz)",
        map.layers.len(),
        map.width,
        map.height,
        bytes.len(),
        bytes.len() as f64 * 5.0 / 1000.0
    );
    c.bench_function("agent/encode_local_map_160x160", |b| {
        b.iter(|| protocol::encode(black_box(&map)))
    });
}

criterion_group!(
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench_pipeline
);
criterion_main!(benches);
