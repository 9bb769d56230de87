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

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use hardware::{DepthCamera, LeggedBase, Nanos, ProbeArm};
use protocol::{Plan, RobotId};
use serde::Serialize;
use sim::Simulator;
use sim::files::write_atomically;
use sim::outcome::OutcomeKind;
use sim::scenario::Scenario;
use tracing::{info, warn};

use crate::agent::{Agent, AgentConfig, Incoming, Outgoing};
use crate::net::{Link, ZenohSettings};

/// The agent's control period.
pub const CONTROL_DT: Nanos = Nanos::from_millis(50);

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
    /// When a "no path" from the base station ends the run.
    pub no_path: NoPathPolicy,
    /// Where to write the run's outcome (JSON), if anywhere.
    pub outcome_file: Option<PathBuf>,
    /// A soak: reaching the scenario's goal does not end the run (the operator sends the robot
    /// to and fro); it ends at the time limit, or at a fall.
    pub soak: bool,
    /// Replaces the scenario's time limit (simulated seconds).
    pub time_limit_s: Option<f64>,
    /// Start the simulated robot here instead of at the scenario's start: `[x_m, y_m,
    /// heading_rad]` (a restarted agent carries on from where its robot stands).
    pub start: Option<[f64; 3]>,
    /// Robustness runs: the simulated hardware and the agent's rates made worse than the
    /// scenario says (see [`Perturbation`]).
    pub perturbation: Perturbation,
}

/// How a robustness run departs from its scenario: publication rates scaled, the camera's
/// noise scaled, odometry that drifts. The default departs in nothing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Perturbation {
    /// The agent's pose, map and status rates times this.
    pub rate_scale: f64,
    /// The camera's depth and colour noise times this.
    pub noise_scale: f64,
    /// Odometry drift: the heading random walk in radians per square root of metre walked,
    /// and a distance scale error of ten times this (std-dev, drawn once per run).
    pub odometry_drift: f64,
}

impl Default for Perturbation {
    fn default() -> Self {
        Perturbation {
            rate_scale: 1.0,
            noise_scale: 1.0,
            odometry_drift: 0.0,
        }
    }
}

impl Perturbation {
    /// Checks the factors (positive rates and noise, non-negative drift).
    pub fn validate(&self) -> Result<()> {
        if !(self.rate_scale.is_finite() && self.rate_scale > 0.0) {
            anyhow::bail!(
                "--rate-scale must be a positive number, got {}",
                self.rate_scale
            );
        }
        if !(self.noise_scale.is_finite() && self.noise_scale >= 0.0) {
            anyhow::bail!(
                "--noise-scale must be a non-negative number, got {}",
                self.noise_scale
            );
        }
        if !(self.odometry_drift.is_finite() && self.odometry_drift >= 0.0) {
            anyhow::bail!(
                "--odometry-drift must be a non-negative number, got {}",
                self.odometry_drift
            );
        }
        Ok(())
    }

    /// Applies the perturbation to the scenario's simulated sensors and the agent's rates.
    pub fn apply(&self, scenario: &mut Scenario, config: &mut AgentConfig) {
        let camera = &mut scenario.sensors.camera;
        camera.depth_noise_per_m *= self.noise_scale;
        camera.color_noise *= self.noise_scale;
        if self.odometry_drift > 0.0 {
            let odometry = &mut scenario.sensors.odometry;
            odometry.heading_drift_rad_per_sqrt_m += self.odometry_drift;
            odometry.scale_error_std += 10.0 * self.odometry_drift;
        }
        config.pose_rate_hz *= self.rate_scale;
        config.map_rate_hz *= self.rate_scale;
        config.status_rate_hz *= self.rate_scale;
    }
}

/// When "no path" ends a simulated run. It ends nothing by itself: the robot holds, and the base
/// station keeps replanning as maps arrive. A run ends `no_path` only when the base station has
/// reported no path for `patience_s` while the robot stands and its own map has not changed for
/// `settle_s` (new ground seen may open a way).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoPathPolicy {
    /// Whether a settled "no path" ends the run at all (not in a demo: the operator may set
    /// another goal).
    pub ends_run: bool,
    pub patience_s: f64,
    pub settle_s: f64,
}

impl Default for NoPathPolicy {
    fn default() -> Self {
        NoPathPolicy {
            ends_run: true,
            patience_s: 30.0,
            settle_s: 10.0,
        }
    }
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
    /// Lockstep: wall seconds the robot's side waited for the base station.
    pub lockstep_wait_s: f64,
    /// The mission machine's last state and its reason.
    pub final_state: String,
    /// Commands the safety shield replaced by a stop.
    pub shield_stops: u64,
    /// Probe spots no safe pose reached.
    pub probes_unreachable: u32,
    /// Local plans made.
    pub local_plans: u64,
    /// Every command from the base station the robot acted on (its own record, the last
    /// [`crate::agent::OBEYED_RECORD`]), oldest first.
    pub commands_obeyed: Vec<crate::agent::Obeyed>,
    /// How many commands it obeyed, and how many it dropped as malformed.
    pub commands_obeyed_count: u64,
    pub commands_refused: u64,
}

/// In lockstep, how long (simulated) after local map N its answer is handed to the agent: one
/// map period at the default 5 Hz, a latency a radio link and a planner have anyway.
pub const ACK_LATENCY: Nanos = Nanos::from_millis(200);

/// A message a lockstep run waits for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Marker {
    /// The base station's path for local map N (it answers every map).
    MapAck(u64),
    /// The decision on a probe request.
    Decision(protocol::ProbeId),
}

impl Marker {
    fn matches(self, m: &Incoming) -> bool {
        match (self, m) {
            (Marker::MapAck(seq), Incoming::Path(p)) => p.map_seq >= seq,
            (Marker::Decision(id), Incoming::Decision(d)) => d.probe_id == id,
            _ => false,
        }
    }
}

/// What the base station said, and when the agent gets it.
///
/// In real time every message is handed over as it arrives. In lockstep messages queue in the
/// order the base station sent them (one subscriber, one queue), and are handed over only at
/// sync points, up to and including the message waited for: since the base station answers its
/// inputs in order, the same messages reach the agent at the same simulated instants in every
/// run. The base station's heartbeats come at wall-clock rate, so in lockstep they only show that
/// it is alive; its answers to the maps prove the link to the agent instead.
#[derive(Default)]
struct Inbox {
    pending: VecDeque<Incoming>,
    last_heartbeat: Option<Instant>,
    no_path_since: Option<Nanos>,
    /// The newest local map whose answer has been handed over.
    acked_map: u64,
    /// Wall time spent waiting for the base station at sync points.
    waited: Duration,
}

impl Inbox {
    fn deliver(
        &mut self,
        m: Incoming,
        now: Nanos,
        agent: &mut Agent,
        sim: &mut Simulator,
        lockstep: bool,
    ) {
        if let Incoming::Path(p) = &m {
            self.acked_map = self.acked_map.max(p.map_seq);
            // "No path" ends a run only once there is a goal to have no path to: a robot
            // waiting for its operator's goal waits.
            let none = matches!(p.plan, Plan::NoPath { .. }) && agent.has_goal();
            self.no_path_since = if none {
                self.no_path_since.or(Some(now))
            } else {
                None
            };
        }
        let is_path = matches!(m, Incoming::Path(_));
        agent.handle(m, now, sim.hardware());
        if lockstep && is_path {
            agent.handle(Incoming::Heartbeat, now, sim.hardware());
        }
    }

    fn take(&mut self, link: &mut Link) {
        for m in link.receive() {
            if matches!(m, Incoming::Heartbeat) {
                self.last_heartbeat = Some(Instant::now());
            } else {
                self.pending.push_back(m);
            }
        }
    }

    /// Waits until `marker` has arrived and hands over everything up to it at `now`. Gives up
    /// (handing over what came) when the base station stays silent: a map's answer after
    /// `options.ack_timeout`, a decision once heartbeats have stopped for that long.
    async fn wait_for(
        &mut self,
        marker: Marker,
        now: Nanos,
        link: &mut Link,
        agent: &mut Agent,
        sim: &mut Simulator,
        options: &SimRunOptions,
    ) {
        let started = Instant::now();
        self.wait_inner(marker, now, link, agent, sim, options)
            .await;
        self.waited += started.elapsed();
    }

    async fn wait_inner(
        &mut self,
        marker: Marker,
        now: Nanos,
        link: &mut Link,
        agent: &mut Agent,
        sim: &mut Simulator,
        options: &SimRunOptions,
    ) {
        let started = Instant::now();
        if let Marker::MapAck(seq) = marker
            && self.acked_map >= seq
        {
            // Already handed over, at an earlier sync point (a probe decision's).
            return;
        }
        loop {
            self.take(link);
            if let Some(pos) = self.pending.iter().position(|m| marker.matches(m)) {
                for m in self.pending.drain(..=pos).collect::<Vec<_>>() {
                    self.deliver(m, now, agent, sim, true);
                }
                return;
            }
            let silent = self
                .last_heartbeat
                .map_or(started.elapsed(), |t| t.elapsed().min(started.elapsed()));
            let give_up = match marker {
                Marker::MapAck(_) => started.elapsed() > options.ack_timeout,
                Marker::Decision(_) => silent > options.ack_timeout,
            };
            if give_up {
                warn!(
                    ?marker,
                    "the base station did not answer in time; going on without it"
                );
                for m in self.pending.drain(..).collect::<Vec<_>>() {
                    self.deliver(m, now, agent, sim, true);
                }
                return;
            }
            tokio::time::sleep(Duration::from_micros(200)).await;
        }
    }
}

/// Runs the agent on a simulated robot until the run's outcome.
pub async fn run_sim(
    robot_id: &RobotId,
    zenoh: &ZenohSettings,
    config: AgentConfig,
    options: &SimRunOptions,
) -> Result<SimOutcome> {
    let mut scenario = Scenario::load(&options.scenario)?;
    if let Some([x, y, heading]) = options.start {
        let [w, h] = scenario.size_m;
        let inside = heading.is_finite() && (0.0..=w).contains(&x) && (0.0..=h).contains(&y);
        if !inside {
            anyhow::bail!(
                "--start ({x}, {y}) m is outside the scenario's world [0, {w}] x [0, {h}] m"
            );
        }
        info!(
            x,
            y,
            heading_rad = heading,
            "starting where the robot stands (--start)"
        );
        scenario.robot.start_m = [x, y];
        scenario.robot.start_heading_rad = heading;
    }
    if let Some(limit) = options.time_limit_s {
        if !(limit.is_finite() && limit > 0.0) {
            anyhow::bail!("--time-limit must be a positive number of seconds, got {limit}");
        }
        scenario.time_limit_s = limit;
    }
    options.perturbation.validate()?;
    let mut config = config;
    if options.perturbation != Perturbation::default() {
        info!(?options.perturbation, "a perturbed run");
        options.perturbation.apply(&mut scenario, &mut config);
    }
    let name = scenario.name.clone();
    let scenario_size = scenario.size_m;
    let probing = config.probing;
    let mut sim = Simulator::with_options(
        scenario,
        options.seed,
        sim::SimOptions {
            ignore_goal: options.soak,
            ..sim::SimOptions::default()
        },
    );
    let seed = sim.seed();
    // The link timeout is about the radio link, which runs on the wall clock; the agent measures
    // it on the robot's clock, which a faster-than-real-time simulation runs faster. Scale it, so
    // that a simulation at 3x does not count a heartbeat 0.2 s (wall) late as a lost link.
    if !options.lockstep && options.realtime_factor > 1.0 {
        config.link_timeout_s *= options.realtime_factor;
        info!(
            link_timeout_s = config.link_timeout_s,
            "link timeout scaled to the simulation's real-time factor (simulated seconds)"
        );
    }
    let hw = sim.hardware();
    let mut agent = Agent::new(
        config,
        hw.limits(),
        hw.geometry(),
        hw.mount(),
        hw.odometry(),
    )
    .context("creating the agent")?;
    // The simulated world ends at its edges (a foot past them ends the run): the robot's own
    // bounds, whatever fence the base station sends.
    agent.set_site_bounds(Some([[0.0, 0.0], scenario_size]));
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
    let mut inbox = Inbox::default();
    let mut pace_origin = (Instant::now(), sim.time());

    // Before the clock starts, the base station must be there (in lockstep, also its goal, so
    // that every run starts from the same inputs).
    // In lockstep the clock starts once the goal and the path the base station planned for it
    // have been handed over; whatever came after them waits for the first sync point.
    let mut seen_base = false;
    let mut seen_goal = false;
    let mut planned = false;
    let wait_until = Instant::now() + Duration::from_secs(60);
    while !(seen_base && (planned || !options.lockstep)) {
        for m in link.receive() {
            if options.lockstep && planned {
                if !matches!(m, Incoming::Heartbeat) {
                    inbox.pending.push_back(m);
                }
                continue;
            }
            seen_base |= matches!(m, Incoming::Heartbeat | Incoming::Path(_));
            planned |= seen_goal && matches!(m, Incoming::Path(_));
            seen_goal |= matches!(m, Incoming::Goal(_));
            let now = sim.time();
            inbox.deliver(m, now, &mut agent, &mut sim, options.lockstep);
        }
        if Instant::now() > wait_until {
            anyhow::bail!(
                "no base station answered within 60 s (is it running, and reachable at {:?}?)",
                zenoh.connect
            );
        }
        // Say hello (pose, status) so the base station sees the robot.
        let now = sim.time();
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

    // Lockstep: the answer to local map N is handed to the agent `ACK_LATENCY` of simulated
    // time after the map was sent, so that the base station plans while the robot's side
    // renders and perceives (both cores work), and the path still arrives at the same
    // simulated instant in every run.
    let mut ack_due: Option<(u64, Nanos)> = None;
    let patience = Nanos::from_secs_f64(options.no_path.patience_s);
    let settle = Nanos::from_secs_f64(options.no_path.settle_s);
    let outcome = loop {
        let now = sim.time();
        if options.lockstep {
            if let Some((seq, due)) = ack_due
                && now >= due
            {
                inbox
                    .wait_for(
                        Marker::MapAck(seq),
                        now,
                        &mut link,
                        &mut agent,
                        &mut sim,
                        options,
                    )
                    .await;
                ack_due = None;
            }
        } else {
            for m in link.receive() {
                inbox.deliver(m, now, &mut agent, &mut sim, false);
            }
        }
        agent.set_commands_refused(link.drops().total);
        if options.no_path.ends_run
            && let Some(since) = inbox.no_path_since
            && now - since >= patience
            && now - agent.map_changed_at() >= settle
            && sim.hardware().odometry().is_still()
        {
            info!(
                no_path_for_s = (now - since).as_secs_f64(),
                map_settled_for_s = (now - agent.map_changed_at()).as_secs_f64(),
                "no path for the patience while the robot stands and its map has settled: the \
                 run ends as no_path"
            );
            sim.report_no_path();
        }
        if let Some(outcome) = sim.step_for(CONTROL_DT) {
            break outcome.clone();
        }
        let now = sim.time();
        agent.tick(now, sim.hardware());
        let out = agent.drain_outbox();
        let map_sent = out.iter().any(|m| matches!(m, Outgoing::Map(_)));
        let mut requested = None;
        for m in &out {
            match m {
                Outgoing::ProbeRequest(r) => requested = Some(r.probe_id),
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
            if map_sent {
                if let Some((seq, _)) = ack_due {
                    // Maps faster than the latency: the older answer first.
                    inbox
                        .wait_for(
                            Marker::MapAck(seq),
                            now,
                            &mut link,
                            &mut agent,
                            &mut sim,
                            options,
                        )
                        .await;
                }
                ack_due = Some((agent.map_seq(), now + ACK_LATENCY));
            }
            if let Some(probe_id) = requested {
                // The robot stands until the decision comes (at once under automatic approval;
                // an operator's answer takes wall time, during which the simulated clock waits).
                inbox
                    .wait_for(
                        Marker::Decision(probe_id),
                        now,
                        &mut link,
                        &mut agent,
                        &mut sim,
                        options,
                    )
                    .await;
            }
        } else {
            let factor = options.realtime_factor.max(1e-3);
            let due = pace_origin.0
                + Duration::from_secs_f64(((now - pace_origin.1).as_secs_f64() / factor).max(0.0));
            let wait = due.saturating_duration_since(Instant::now());
            if wait.is_zero() && Instant::now() > due + Duration::from_millis(500) {
                // Far behind (a debugger, a slow machine): re-anchor rather than sprint.
                pace_origin = (Instant::now(), now);
            }
            tokio::time::sleep(wait).await;
        }
    };

    link.flush().await?;
    let (bytes_sent, map_bytes_sent, _) = link.sent();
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
        map_bytes_sent,
        bytes_sent,
        dropped_messages: link.drops().total,
        lockstep_wait_s: inbox.waited.as_secs_f64(),
        final_state: format!("{:?}: {}", agent.state().wire(), agent.reason()),
        shield_stops: counters.shield_stops,
        probes_unreachable: counters.probes_unreachable,
        local_plans: counters.local_plans,
        commands_obeyed: agent.obeyed().cloned().collect(),
        commands_obeyed_count: counters.commands_obeyed,
        commands_refused: link.drops().total,
    };
    info!(
        outcome = %result.outcome,
        reason = %result.reason,
        sim_time_s = format!("{:.1}", result.sim_time_s),
        wall_time_s = format!("{:.1}", result.wall_time_s),
        path_length_m = format!("{:.1}", result.path_length_m),
        probes = result.probes.len(),
        lockstep_wait_s = format!("{:.1}", result.lockstep_wait_s),
        "run over"
    );
    // A last status, so the base station and the console see how it ended.
    let mut status = agent.status(sim.time());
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
