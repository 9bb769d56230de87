//! The local planner on a local map the agent's own perception built (issue 15: one plan
//! <= 5 ms on one core; figures in BENCHMARKS.md): the robot walks toward the seed simulation's
//! plants, the probing map marks them unprobed (hard), and the planner plans 3 m of the base
//! station's straight path ahead, and to a pose from which the arm reaches a spot of the plants.
//! Also the constraint map and the cost-to-go field, which are rebuilt once per map.
//!
//! `cargo bench -p robot-agent --bench local_planner`
#![allow(clippy::unwrap_used)] // Benchmarks and tests: a failed unwrap is a failed run.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use hardware::{Body, DepthCamera, LeggedBase, Pose2, ProbeArm};
use robot_agent::motion::constraints::{ConstraintConfig, ConstraintMap, Fence};
use robot_agent::motion::field::CostField;
use robot_agent::motion::local_planner::{LocalPlanner, LocalPlannerConfig, Target};
use robot_agent::motion::{guidance_seeds, probe_seeds, sample_path};
use robot_agent::perception::{Perception, PerceptionConfig};
use robot_agent::probing::ProbingMap;
use robot_agent::segmenter::ColourIndexSegmenter;
use sim::Simulator;
use sim::scenario::Scenario;
use terrain::config::TerrainConfig;
use terrain::grid_map::Position;

fn bench_local_planner(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/seed-simulation.toml");
    let scenario = Scenario::load(&path).unwrap();
    let goal = scenario.robot.goal_m;
    let mut sim = Simulator::new(scenario, None);
    let terrain = TerrainConfig::default();
    let mount = sim.hardware().mount();
    let start = sim.hardware().odometry();
    let mut perception = Perception::new(
        PerceptionConfig::default(),
        terrain.clone(),
        Box::new(ColourIndexSegmenter::default()),
        Position::new(start.x_m, start.y_m),
    )
    .unwrap();
    let mut probing = ProbingMap::new();
    // Walk 6 s toward the plants, perceiving every frame.
    for _ in 0..60 {
        sim.hardware().command_velocity(hardware::VelocityCommand {
            forward_mps: 0.4,
            yaw_rate_radps: 0.0,
        });
        sim.step(0.1);
        if let Some(frame) = sim.hardware().poll_frame() {
            let odom = sim.hardware().odometry();
            perception.process(&frame, &odom.world_from_body(), &mount, 0.0);
            probing.update(perception.map_mut(), &terrain, 0.5);
            perception.update_traversability().unwrap();
        }
    }
    let odom = sim.hardware().odometry();
    let pose = Pose2 {
        x_m: odom.x_m,
        y_m: odom.y_m,
        heading_rad: odom.heading_rad,
    };
    let body = Body::new(sim.hardware().limits(), sim.hardware().geometry());
    let config = ConstraintConfig::default();
    let fence = Fence::default();
    let constraints = ConstraintMap::build(perception.map(), Some(&probing), &fence, &config);
    println!(
        "local map {} x {} cells, {} hard",
        constraints.geometry().width,
        constraints.geometry().height,
        constraints.hard_cells()
    );
    let planner_config = LocalPlannerConfig::default();
    let res = constraints.geometry().resolution_m;
    let clearance = body.half_width_m() + planner_config.margin_m + res / 2.0
        - res * std::f64::consts::FRAC_1_SQRT_2;
    let g = *constraints.geometry();
    let mut samples = sample_path(&[[pose.x_m, pose.y_m], goal], [pose.x_m, pose.y_m], 0.05);
    if let Some(k) = samples
        .iter()
        .position(|s| !g.is_inside(Position::new(s.point[0], s.point[1])))
    {
        samples.truncate(k);
    }
    let mut seeds = Vec::new();
    guidance_seeds(&constraints, &samples, &mut seeds);
    let mut field = CostField::default();
    field.build(&constraints, &seeds, clearance);
    let here = field.at(pose.x_m, pose.y_m);
    let level = (here - planner_config.horizon_m as f32).max(0.0);
    let mut planner = LocalPlanner::new(planner_config.clone());
    let plan = planner
        .plan(
            &constraints,
            &body,
            pose,
            &field,
            &Target::Level(level),
            None,
        )
        .unwrap();
    println!(
        "guidance plan: complete {}, {} segments, {} expansions, cost {:.2}",
        plan.complete,
        plan.segments.len(),
        plan.expansions,
        plan.cost
    );
    c.bench_function("agent/constraint_map_build", |b| {
        let mut m = constraints.clone();
        b.iter(|| m.rebuild(black_box(perception.map()), Some(&probing), &fence, &config))
    });
    c.bench_function("agent/cost_to_go_field", |b| {
        let mut f = CostField::default();
        b.iter(|| f.build(black_box(&constraints), &seeds, clearance))
    });
    c.bench_function("agent/local_plan_guidance_3m", |b| {
        b.iter(|| {
            planner.plan(
                black_box(&constraints),
                &body,
                pose,
                &field,
                &Target::Level(level),
                None,
            )
        })
    });
    // A probe pose: the spot 1.2 m ahead and 0.4 m to the side, on the plants.
    let spot = pose.to_world(1.2, 0.4);
    let mut probe_field = CostField::default();
    probe_seeds(
        &constraints,
        &body,
        spot,
        planner_config.arm_margin_m,
        &mut seeds,
    );
    probe_field.build(&constraints, &seeds, clearance);
    let spots = [spot];
    let target = Target::ArmReach { spots: &spots };
    if let Some(plan) = planner.plan(&constraints, &body, pose, &probe_field, &target, None) {
        println!(
            "probe-pose plan: complete {}, {} segments, {} expansions",
            plan.complete,
            plan.segments.len(),
            plan.expansions
        );
    }
    c.bench_function("agent/local_plan_probe_pose", |b| {
        b.iter(|| {
            planner.plan(
                black_box(&constraints),
                &body,
                pose,
                &probe_field,
                &target,
                None,
            )
        })
    });
    // The worst case: the robot hemmed in (keep-out walls 1.1 m round it) under the cost-to-go
    // of the open map (as under a field that passes a gap the body's box does not), so the
    // search spends its whole budget and finds no way out.
    let (x, y, d, w) = (pose.x_m, pose.y_m, 1.1, 0.3);
    let rect = |x0: f64, y0: f64, x1: f64, y1: f64| vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]];
    let pocket = Fence {
        keep_in: None,
        keep_out: vec![
            rect(x - d - w, y - d - w, x + d + w, y - d),
            rect(x - d - w, y + d, x + d + w, y + d + w),
            rect(x - d - w, y - d, x - d, y + d),
            rect(x + d, y - d, x + d + w, y + d),
        ],
    };
    let walled = ConstraintMap::build(perception.map(), Some(&probing), &pocket, &config);
    let exhausted = planner.plan(&walled, &body, pose, &field, &Target::Level(level), None);
    println!(
        "hemmed-in plan: {:?}, {} expansions (budget {})",
        exhausted.as_ref().map(|p| p.complete),
        planner.last_search().expansions,
        planner_config.max_expansions
    );
    c.bench_function("agent/local_plan_hemmed_in_whole_budget", |b| {
        b.iter(|| {
            planner.plan(
                black_box(&walled),
                &body,
                pose,
                &field,
                &Target::Level(level),
                None,
            )
        })
    });
}

criterion_group!(
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench_local_planner
);
criterion_main!(benches);
