//! Running the agent on the simulator: the loop that steps the simulated world, ticks the agent
//! and moves its messages over Zenoh.
//!
//! Two clocks:
//! - **real time** (`lockstep = false`, for `base-station demo` and people watching): simulated
//!   time follows the wall clock (times `realtime_factor`).
//! - **lockstep** (headless runs): simulated time advances as fast as the computation allows, and
//!   deterministically: after publishing local map `N` the loop waits until the base station has
//!   answered with a path for map `N`, and after a probe request until its decision has come. The
//!   robot's inputs then arrive at the same simulated instants in every run, so the same scenario
//!   and seed give the same run.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use hardware::{DepthCamera, LeggedBase};
use protocol::{Plan, RobotId};
use serde::Serialize;
use sim::Simulator;
use sim::outcome::OutcomeKind;
use sim::scenario::Scenario;
use tracing::{info, warn};

use crate::agent::{Agent, AgentConfig, Incoming, Outgoing};
use crate::net::{Link, ZenohSettings};

/// The agent's control period.
pub const CONTROL_DT_S: f64 = 0.05;

#[derive(Clone, Debug)]
pub struct SimRunOptions {
    pub scenario: PathBuf,
    pub seed: Option<u64>,
    pub lockstep: bool,
    /// Simulated seconds per wall second in real-time mode.
    pub realtime_factor: f64,
    /// How long (wall time) lockstep waits for the base station before it counts the link as
    /// lost and lets the robot stand while time goes on.
    pub ack_timeout: Duration,
    /// How long the base station must keep reporting "no path" (simulated time) before the run
    /// ends as `no_path`.
    pub no_path_grace_s: f64,
    /// Where to write the run's outcome (JSON), if anywhere.
    pub outcome_file: Option<PathBuf>,
}

/// One probe as the outcome file reports it.
#[derive(Clone, Debug, Serialize)]
pub struct ProbeSummary {
    pub x_m: f64,
    pub y_m: f64,
    pub force_n: f64,
    pub collapsibility: f64,
}

/// What the agent knows of a finished simulated run (the base station adds its part).
#[derive(Clone, Debug, Serialize)]
pub struct SimOutcome {
    pub scenario: String,
    pub seed: u64,
    pub outcome: String,
    pub reason: String,
    pub probing: bool,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub path_length_m: f64,
    pub probes: Vec<ProbeSummary>,
    pub probes_denied: u32,
    pub falls: u32,
    pub collisions: u32,
    pub frames: u64,
    pub maps_published: u64,
    pub map_bytes_sent: u64,
    pub bytes_sent: u64,
    pub dropped_messages: u64,
}

/// Runs the agent on a simulated robot until the run's outcome.
pub async fn run_sim(
    robot_id: &RobotId,
    zenoh: &ZenohSettings,
    config: AgentConfig,
    options: &SimRunOptions,
) -> Result<SimOutcome> {
    let scenario = Scenario::load(&options.scenario).map_err(|e| anyhow::anyhow!("{e}"))?;
    let name = scenario.name.clone();
    let probing = config.probing;
    let mut sim = Simulator::new(scenario, options.seed);
    let seed = sim.seed();
    let hw = sim.hardware();
    let mut agent =
        Agent::new(config, hw.limits(), hw.mount(), hw.odometry()).context("creating the agent")?;
    let mut link = Link::open(robot_id, zenoh).await?;
    info!(
        robot = %robot_id,
        scenario = %name,
        seed,
        lockstep = options.lockstep,
        probing,
        "simulated robot up; waiting for the base station"
    );
    let wall_start = Instant::now();
    let mut probes = Vec::new();
    let mut acked_map = 0_u64;
    let mut awaiting_decision = false;
    let mut no_path_since: Option<f64> = None;
    let mut pace_origin = (Instant::now(), sim.time_s());

    // Before the clock starts, the base station must be there (in lockstep, also its goal, so
    // that every run starts from the same inputs).
    let mut seen_base = false;
    let mut seen_goal = false;
    let wait_until = Instant::now() + Duration::from_secs(60);
    while !(seen_base && (seen_goal || !options.lockstep)) {
        for m in link.receive() {
            seen_base |= matches!(m, Incoming::Heartbeat | Incoming::Path(_));
            seen_goal |= matches!(m, Incoming::Goal(_));
            let now = sim.time_s();
            agent.handle(m, now, sim.hardware());
        }
        if Instant::now() > wait_until {
            anyhow::bail!(
                "no base station answered within 60 s (is it running, and reachable at {:?}?)",
                zenoh.connect
            );
        }
        // Say hello (pose, status) so the base station sees the robot.
        let now = sim.time_s();
        agent.tick(now, sim.hardware());
        let out: Vec<Outgoing> = agent
            .drain_outbox()
            .into_iter()
            .filter(|m| !matches!(m, Outgoing::Map(_)))
            .collect();
        link.send(out).await?;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    info!("base station found; starting the clock");

    let outcome = loop {
        let now = sim.time_s();
        for m in link.receive() {
            match &m {
                Incoming::Path(p) => {
                    acked_map = acked_map.max(p.map_seq);
                    let none = matches!(p.plan, Plan::NoPath { .. });
                    no_path_since = if none {
                        no_path_since.or(Some(now))
                    } else {
                        None
                    };
                }
                Incoming::Decision(_) => awaiting_decision = false,
                _ => {}
            }
            let is_path = matches!(m, Incoming::Path(_));
            agent.handle(m, now, sim.hardware());
            if options.lockstep && is_path {
                // In lockstep the base station's heartbeats come at wall-clock rate, which is
                // rare in simulated time; its answers to our maps prove the link instead.
                agent.handle(Incoming::Heartbeat, now, sim.hardware());
            }
        }
        if let Some(since) = no_path_since
            && now - since >= options.no_path_grace_s
            && sim.hardware().odometry().is_still()
        {
            sim.report_no_path();
        }
        if let Some(outcome) = sim.step(CONTROL_DT_S) {
            break outcome.clone();
        }
        let now = sim.time_s();
        agent.tick(now, sim.hardware());
        let out = agent.drain_outbox();
        let map_sent = out.iter().any(|m| matches!(m, Outgoing::Map(_)));
        for m in &out {
            match m {
                Outgoing::ProbeRequest(_) => awaiting_decision = true,
                Outgoing::ProbeResult(r) => probes.push(ProbeSummary {
                    x_m: r.target_x_m,
                    y_m: r.target_y_m,
                    force_n: r.f_ext_n,
                    collapsibility: r.collapsibility,
                }),
                _ => {}
            }
        }
        link.send(out).await?;
        if options.lockstep {
            let deadline = Instant::now() + options.ack_timeout;
            let target = agent.map_seq();
            while (map_sent && acked_map < target) || awaiting_decision {
                if Instant::now() > deadline {
                    warn!(
                        waiting_for_map = target,
                        acked_map, awaiting_decision, "the base station did not answer in time"
                    );
                    awaiting_decision = false;
                    break;
                }
                let mut got = Vec::new();
                for m in link.receive() {
                    match &m {
                        Incoming::Path(p) => acked_map = acked_map.max(p.map_seq),
                        Incoming::Decision(_) => awaiting_decision = false,
                        _ => {}
                    }
                    got.push(m);
                }
                // Hand them over at this instant, exactly as the loop's head would.
                for m in got {
                    if let Incoming::Path(p) = &m {
                        let none = matches!(p.plan, Plan::NoPath { .. });
                        no_path_since = if none {
                            no_path_since.or(Some(now))
                        } else {
                            None
                        };
                    }
                    let is_path = matches!(m, Incoming::Path(_));
                    agent.handle(m, now, sim.hardware());
                    if is_path {
                        agent.handle(Incoming::Heartbeat, now, sim.hardware());
                    }
                }
                tokio::time::sleep(Duration::from_micros(200)).await;
            }
        } else {
            let factor = options.realtime_factor.max(1e-3);
            let due =
                pace_origin.0 + Duration::from_secs_f64(((now - pace_origin.1) / factor).max(0.0));
            let wait = due.saturating_duration_since(Instant::now());
            if wait.is_zero() && Instant::now() > due + Duration::from_millis(500) {
                // Far behind (a debugger, a slow machine): re-anchor rather than sprint.
                pace_origin = (Instant::now(), now);
            }
            tokio::time::sleep(wait).await;
        }
    };

    let counters = agent.counters();
    let truth = sim.ground_truth();
    let result = SimOutcome {
        scenario: name,
        seed,
        outcome: outcome.kind.name().to_owned(),
        reason: outcome.reason.clone(),
        probing,
        sim_time_s: outcome.time_s,
        wall_time_s: wall_start.elapsed().as_secs_f64(),
        path_length_m: truth.distance_walked_m(),
        probes,
        probes_denied: counters.probes_denied,
        falls: u32::from(outcome.kind == OutcomeKind::Fell),
        collisions: u32::from(outcome.kind == OutcomeKind::Collided),
        frames: counters.frames,
        maps_published: counters.maps_published,
        map_bytes_sent: link.map_bytes_sent,
        bytes_sent: link.bytes_sent,
        dropped_messages: link.drops().total,
    };
    info!(
        outcome = %result.outcome,
        reason = %result.reason,
        sim_time_s = format!("{:.1}", result.sim_time_s),
        wall_time_s = format!("{:.1}", result.wall_time_s),
        path_length_m = format!("{:.1}", result.path_length_m),
        probes = result.probes.len(),
        "run over"
    );
    // A last status, so the base station and the console see how it ended.
    let mut status = agent.status(sim.time_s());
    status.mode = protocol::RobotMode::Stopped;
    status.reason = format!("run over: {} ({})", result.outcome, result.reason);
    status.goal_reached = outcome.kind == OutcomeKind::ReachedGoal;
    link.send(vec![Outgoing::Status(status)]).await?;
    if let Some(path) = &options.outcome_file {
        let text = serde_json::to_string_pretty(&result)?;
        write_atomically(path, text.as_bytes())
            .with_context(|| format!("writing the outcome to {}", path.display()))?;
    }
    // Give the last messages a moment to leave before the session closes.
    tokio::time::sleep(Duration::from_millis(100)).await;
    link.close().await?;
    Ok(result)
}

/// Writes `bytes` to `path` through a temporary file and a rename, so a reader never sees half.
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}
