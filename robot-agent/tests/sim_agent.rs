//! The agent on simulated frames: perception, the mission machine and the motion layer, driven
//! by the simulator through the hardware traits. The base station is stood in for by the test: it
//! sends a straight path to the goal, heartbeats, and answers probe requests.
#![allow(clippy::unwrap_used)] // Benchmarks and tests: a failed unwrap is a failed run.

use std::path::PathBuf;

use hardware::{LeggedBase, Nanos, ProbeArm};
use protocol::{
    BaseHeartbeat, DecidedBy, Goal, GoalId, PathUpdate, Plan, ProbeDecision, ProbeRequest,
    ProbeResult,
};
use robot_agent::agent::{Agent, AgentConfig, Incoming, Outgoing};
use robot_agent::mission::{Hold, State};
use sim::Simulator;
use sim::scenario::Scenario;
use terrain::semantics::PLANTS;
use terrain::traversability::{TRAVERSABILITY, TRAVERSABILITY_SOURCE};

const DT: Nanos = Nanos::from_millis(50);

fn scenario(name: &str) -> Scenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios")
        .join(format!("{name}.toml"));
    Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

struct Run {
    sim: Simulator,
    agent: Agent,
    path_seq: u64,
    goal: [f64; 2],
    requests: Vec<(ProbeRequest, [f64; 2])>,
    results: Vec<ProbeResult>,
    /// Answer probe requests with this (None: leave them waiting).
    approve: Option<bool>,
    send_paths: bool,
    send_heartbeats: bool,
    /// The odometry after the last step.
    odom: hardware::Odometry,
}

impl Run {
    fn new(name: &str, config: AgentConfig) -> Run {
        let scenario = scenario(name);
        let goal = scenario.robot.goal_m;
        let mut sim = Simulator::new(scenario, None);
        let hw = sim.hardware();
        let agent = Agent::new(
            config,
            hw.limits(),
            hw.geometry(),
            hardware::DepthCamera::mount(hw),
            hw.odometry(),
        )
        .unwrap();
        let mut run = Run {
            sim,
            agent,
            path_seq: 0,
            goal,
            requests: Vec::new(),
            results: Vec::new(),
            approve: Some(true),
            send_paths: true,
            send_heartbeats: true,
            odom: hardware::Odometry::default(),
        };
        run.send(Incoming::Goal(Goal {
            goal_id: GoalId(1),
            x_m: goal[0],
            y_m: goal[1],
            tolerance_m: 0.3,
        }));
        run
    }

    fn now(&mut self) -> Nanos {
        self.sim.time()
    }

    fn now_s(&mut self) -> f64 {
        self.sim.time_s()
    }

    fn send(&mut self, message: Incoming) {
        let now = self.now();
        self.agent.handle(message, now, self.sim.hardware());
    }

    fn straight_path(&mut self) {
        let odom = self.sim.hardware().odometry();
        self.path_seq += 1;
        let length_m = (self.goal[0] - odom.x_m).hypot(self.goal[1] - odom.y_m);
        let update = PathUpdate {
            seq: self.path_seq,
            stamp_s: self.now_s(),
            map_seq: self.agent.map_seq(),
            goal_id: Some(GoalId(1)),
            plan: Plan::Planned {
                waypoints: vec![[odom.x_m, odom.y_m], self.goal],
                cost: length_m,
                length_m,
            },
        };
        self.send(Incoming::Path(update));
    }

    /// Steps until `until` holds or `limit_s` of simulated time pass; returns whether it held.
    fn run_until(&mut self, limit_s: f64, mut until: impl FnMut(&Run) -> bool) -> bool {
        let end = self.now() + Nanos::from_secs_f64(limit_s);
        while self.now() < end {
            if self.send_heartbeats {
                let stamp_s = self.now_s();
                self.send(Incoming::Heartbeat);
                let _ = BaseHeartbeat { seq: 0, stamp_s };
            }
            // A path every 0.25 s, as a base station answering each map would.
            if self.send_paths && (self.path_seq == 0 || self.now().0.is_multiple_of(250_000_000)) {
                self.straight_path();
            }
            if self.sim.step_for(DT).is_some() {
                return until(self);
            }
            let now = self.now();
            self.agent.tick(now, self.sim.hardware());
            self.odom = self.sim.hardware().odometry();
            for out in self.agent.drain_outbox() {
                match out {
                    Outgoing::ProbeRequest(r) => {
                        let odom = self.sim.hardware().odometry();
                        let id = r.probe_id;
                        self.requests.push((r, [odom.x_m, odom.y_m]));
                        if let Some(approved) = self.approve {
                            self.send(Incoming::Decision(ProbeDecision {
                                probe_id: id,
                                approved,
                                decided_by: DecidedBy::Policy,
                            }));
                        }
                    }
                    Outgoing::ProbeResult(r) => self.results.push(r),
                    _ => {}
                }
            }
            if until(self) {
                return true;
            }
        }
        false
    }
}

#[test]
fn a_plant_patch_in_view_becomes_a_region_scored_as_plants() {
    let mut run = Run::new("seed-lab", AgentConfig::default());
    run.send_paths = false;
    // Standing at the start, facing the first patch 1.7 m ahead.
    assert!(!run.run_until(2.0, |_| false));
    assert!(run.agent.counters().frames >= 10);
    let regions = run.agent.probing().regions();
    assert!(!regions.is_empty(), "the plant patch must form a region");
    let (_, region) = regions
        .iter()
        .max_by(|a, b| a.1.area_m2.total_cmp(&b.1.area_m2))
        .unwrap();
    assert_eq!(region.class, terrain::semantics::SemanticClass::Plants);
    assert!(region.area_m2 > 0.5, "{}", region.area_m2);
    assert!(
        region.bbox_min.x > 2.3 && region.bbox_min.x < 2.7,
        "{:?}",
        region.bbox_min
    );
    let map = run.agent.local_map();
    let p = terrain::grid_map::Position::new(2.8, 2.0);
    assert!(map.at_position(PLANTS, p).unwrap() > 0.7);
    assert!((map.at_position(TRAVERSABILITY, p).unwrap() - 0.8).abs() < 1e-6);
    assert_eq!(map.at_position(TRAVERSABILITY_SOURCE, p), Some(1.0));
    // Soil in front of the patch is flat, hard ground: traversable by geometry.
    let soil = terrain::grid_map::Position::new(1.8, 2.0);
    assert!(map.at_position(TRAVERSABILITY, soil).unwrap() > 0.9);
}

#[test]
fn stops_at_the_border_probes_and_walks_over_hard_ground_but_not_soft() {
    let mut run = Run::new("seed-lab", AgentConfig::default());
    // Walk to the first patch: the robot must stop at its border and request a probe.
    assert!(
        run.run_until(30.0, |r| !r.requests.is_empty()),
        "no probe was requested"
    );
    let (request, robot) = run.requests[0].clone();
    let half_length = run.sim.hardware().limits().body_length_m / 2.0;
    let front = robot[0] + half_length;
    assert!(
        front < 2.5,
        "the front feet ({front:.2}) must stay off the patch (x >= 2.5)"
    );
    assert!(
        front > 2.0,
        "the robot stops at the border, not far before it ({front:.2})"
    );
    assert!(request.target_x_m >= 2.45 && request.target_x_m <= 2.55 + 0.8);
    // The probe runs (3 s) and reads hard ground: traversable.
    assert!(
        run.run_until(10.0, |r| !r.results.is_empty()),
        "no probe result"
    );
    let first = run.results[0].clone();
    assert!(
        first.collapsibility < 0.1,
        "hard soil: C = {}",
        first.collapsibility
    );
    assert_eq!(first.verdict, protocol::Verdict::Traversable);
    // It walks over the first patch (a probe speaks for a small disc around its spot, so it
    // probes its way across, every probe reading hard) and stops at the second, soft, patch.
    let soft = |r: &Run| r.results.iter().any(|p| p.target_x_m > 5.0);
    assert!(run.run_until(150.0, soft), "no probe of the soft patch");
    let hard: Vec<_> = run.results.iter().filter(|p| p.target_x_m < 5.0).collect();
    assert!(hard.iter().all(|p| p.collapsibility < 0.1), "{hard:?}");
    let second = run.results.last().unwrap().clone();
    assert!(
        second.collapsibility > 0.8,
        "soft soil: C = {}",
        second.collapsibility
    );
    assert_eq!(second.verdict, protocol::Verdict::Impassable);
    let robot_x = run.sim.hardware().odometry().x_m;
    assert!(robot_x > 4.0, "it crossed the first patch ({robot_x:.2})");
    // The soft patch is now impassable in the local map, and the robot does not walk into it.
    let map = run.agent.local_map();
    let spot = terrain::grid_map::Position::new(second.target_x_m, second.target_y_m);
    assert_eq!(map.at_position(TRAVERSABILITY, spot).unwrap(), 0.0);
    // For the next 5 s no foot stands on the soft patch (x 5.5-7.0, y >= 1.3): the robot
    // stops before it or walks around its south end.
    let body = hardware::Body::new(run.sim.hardware().limits(), run.sim.hardware().geometry());
    let mut worst: Option<[f64; 2]> = None;
    run.run_until(5.0, |r| {
        let o = r.odom;
        let pose = hardware::Pose2 {
            x_m: o.x_m,
            y_m: o.y_m,
            heading_rad: o.heading_rad,
        };
        for f in body.feet_at(pose) {
            if f[0] >= 5.5 && f[0] <= 7.0 && f[1] >= 1.3 {
                worst = Some(f);
            }
        }
        false
    });
    assert!(run.sim.outcome().is_none(), "{:?}", run.sim.outcome());
    assert!(
        worst.is_none(),
        "a foot stood on the soft patch at {worst:?}"
    );
}

#[test]
fn a_stale_path_or_a_lost_link_stops_the_robot() {
    let mut run = Run::new("open-field", AgentConfig::default());
    assert!(run.run_until(3.0, |r| r.odom.forward_speed_mps > 0.2));
    // Paths stop coming: within the configured age (1.5 s) plus a tick, the robot stands.
    run.send_paths = false;
    let t0 = run.now_s();
    let stale = |r: &Run| {
        matches!(
            r.agent.state(),
            State::Holding {
                hold: Hold::StalePath { .. }
            }
        )
    };
    assert!(run.run_until(3.0, stale), "{:?}", run.agent.state());
    assert!(
        run.now_s() - t0 <= 1.5 + 0.2,
        "stopped after {:.2} s",
        run.now_s() - t0
    );
    run.run_until(0.5, |_| false);
    assert_eq!(run.sim.hardware().odometry().forward_speed_mps, 0.0);
    // Paths again: it walks; then the heartbeats stop: it stops within the link timeout (1 s).
    run.send_paths = true;
    assert!(run.run_until(3.0, |r| r.odom.forward_speed_mps > 0.2));
    run.send_heartbeats = false;
    let t0 = run.now_s();
    let lost = |r: &Run| {
        matches!(
            r.agent.state(),
            State::Holding {
                hold: Hold::LinkLost { .. }
            }
        )
    };
    assert!(run.run_until(3.0, lost), "{:?}", run.agent.state());
    assert!(
        run.now_s() - t0 <= 1.0 + 0.2,
        "stopped after {:.2} s",
        run.now_s() - t0
    );
    run.run_until(0.2, |_| false);
    assert_eq!(run.sim.hardware().odometry().forward_speed_mps, 0.0);
}

#[test]
fn a_denied_probe_makes_the_region_impassable() {
    let mut run = Run::new("seed-lab", AgentConfig::default());
    run.approve = Some(false);
    assert!(run.run_until(30.0, |r| !r.requests.is_empty()));
    run.run_until(1.0, |_| false);
    assert_eq!(run.agent.counters().probes_denied, 1);
    let (request, _) = &run.requests[0];
    let spot = terrain::grid_map::Position::new(request.target_x_m, request.target_y_m);
    let t = run
        .agent
        .local_map()
        .at_position(TRAVERSABILITY, spot)
        .unwrap();
    assert_eq!(t, 0.0);
    run.run_until(3.0, |_| false);
    let front = run.sim.hardware().odometry().x_m + run.sim.hardware().limits().body_length_m / 2.0;
    assert!(front < 2.5, "{front}");
}

#[test]
fn vision_only_walks_into_the_soft_patch() {
    let config = AgentConfig {
        probing: false,
        ..AgentConfig::default()
    };
    let mut run = Run::new("seed-lab", config);
    run.run_until(60.0, |r| r.sim.outcome().is_some());
    assert!(run.requests.is_empty());
    let outcome = run.sim.outcome().expect("the run ends");
    assert_eq!(outcome.kind, sim::outcome::OutcomeKind::Fell, "{outcome:?}");
}

/// A body whose feet need 4000 N/m (stiff-needs.toml) before grass on soil of 3000 N/m: the
/// probe reads it fairly firm (C about 0.4, firm enough for the default body) and the agent
/// holds it impassable, and stands before it on the straight path through it. Before the body's
/// limits reached the agent, it judged the grass by the default C_max 0.5 and fell in it.
#[test]
fn a_body_that_needs_firmer_ground_holds_fairly_firm_grass_impassable() {
    let mut run = Run::new("stiff-needs", AgentConfig::default());
    assert!(
        run.run_until(60.0, |r| !r.results.is_empty()),
        "no probe result"
    );
    let first = run.results[0].clone();
    assert!(
        (0.3..0.5).contains(&first.collapsibility),
        "3000 of 5000 N/m: C = {}",
        first.collapsibility
    );
    assert_eq!(first.verdict, protocol::Verdict::Impassable);
    run.run_until(20.0, |r| r.sim.outcome().is_some());
    assert!(run.sim.outcome().is_none(), "{:?}", run.sim.outcome());
    let front = run.sim.hardware().odometry().x_m + run.sim.hardware().limits().body_length_m / 2.0;
    assert!(
        front < 5.0,
        "the robot stands before the grass, its front at {front:.2}"
    );
}

/// A body that may stand on no slope over 15 degrees (steep-for-robot.toml) before a 20 degree
/// ramp, on the straight path up it: its map holds the ramp untraversable and it does not climb
/// (before, its critical slope was the default 30 degrees and it fell on the ramp).
#[test]
fn a_body_limited_to_gentle_slopes_does_not_climb_a_steeper_ramp() {
    let mut run = Run::new("steep-for-robot", AgentConfig::default());
    run.run_until(40.0, |r| r.sim.outcome().is_some());
    assert!(run.sim.outcome().is_none(), "{:?}", run.sim.outcome());
    // The ramp's foot at x = 5: its cells from 5.1 m on, as far as the camera saw, are
    // untraversable; the robot turns to look for a way round, and never stands on the ramp.
    let t = |x: f64| {
        run.agent
            .local_map()
            .at_position(TRAVERSABILITY, terrain::grid_map::Position::new(x, 3.0))
            .unwrap()
    };
    assert_eq!(t(5.5), 0.0, "the 20 degree ramp at (5.5, 3)");
    assert!(t(4.5) > 0.9, "the flat ground before it: T = {}", t(4.5));
    let x = run.sim.hardware().odometry().x_m;
    assert!(x < 5.0, "the robot's centre at x = {x:.2}, off the ramp");
}

/// A log 0.12 m high across the straight path (low-log.toml): the slope window reads its edge
/// as about 20 degrees, ground a foot may take, but the height step shows it, so the robot's
/// map holds the edge untraversable and it stands before the log (before stop 31 it walked
/// onto it: "front-left foot on an obstacle" after 8 s).
#[test]
fn a_low_log_across_the_way_is_not_stepped_on() {
    let mut run = Run::new("low-log", AgentConfig::default());
    run.run_until(40.0, |r| r.sim.outcome().is_some());
    assert!(run.sim.outcome().is_none(), "{:?}", run.sim.outcome());
    let map = run.agent.local_map();
    let at = |layer: &str, x: f64, y: f64| {
        map.at_position(layer, terrain::grid_map::Position::new(x, y))
            .unwrap()
    };
    // The log's near face is at x = 5.5 (the map blurs it over a cell): on every row before
    // the robot, a cell within 0.1 m of the face reads a step above c3 and T = 0, so no body
    // crosses the face without touching a hard cell.
    for y in [3.5, 3.75, 4.0, 4.25, 4.5] {
        let xs: Vec<f64> = (0..5).map(|k| 5.425 + 0.05 * k as f64).collect();
        let hard = xs
            .iter()
            .filter(|&&x| at(terrain::step::STEP, x, y) > 0.08 && at(TRAVERSABILITY, x, y) == 0.0);
        assert!(
            hard.count() >= 1,
            "no step cell at y = {y}: steps {:?}",
            xs.iter()
                .map(|&x| at(terrain::step::STEP, x, y))
                .collect::<Vec<_>>()
        );
    }
    assert!(
        at(TRAVERSABILITY, 4.5, 4.0) > 0.9,
        "the level ground before it"
    );
    let x = run.sim.hardware().odometry().x_m;
    assert!(x < 5.2, "the robot's centre at x = {x:.2}, before the log");
}
