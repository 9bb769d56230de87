//! The agent's core: one `tick` reads the hardware, runs perception on a new frame, advances the
//! probing state machine and the path follower, commands the base, and queues what must be said
//! to the base station. No Zenoh here: messages come in through [`Agent::handle`] and go out
//! through [`Agent::drain_outbox`], so tests drive the whole agent with a simulator and no
//! network.
//!
//! The modes (method.md 5 with our additions):
//!
//! ```text
//! Idle ──path──► Walking ──unprobed region ahead──► ApproachingProbe ──at the border──►
//!   WaitingForApproval ──approved──► Probing ──force read──► Resuming ──► Walking
//!                      └─denied──► (region avoided as impassable) ──► Resuming
//! any ──operator stop / link lost / stale path / no path──► Stopped (or Idle) ──► back when cleared
//! ```
//!
//! Invariant: the robot never steps into an unprobed questionable region (in probing mode): the
//! follower's speed is limited so that it stops at the region's border, and only a verdict
//! (probe, denial or override) opens the region.

use hardware::{
    ArmJoints, BaseLimits, CameraMount, DepthCamera, LeggedBase, Odometry, ProbeArm, ProbeStatus,
    VelocityCommand,
};
use protocol::{
    BoundingBox, DecidedBy, Goal, LocalMap, OperatorOverride, PathUpdate, Plan, ProbeDecision,
    ProbeId, ProbeRequest, ProbeResult, RegionId, RobotMode, RobotPose, RobotStatus, StopCommand,
    Verdict,
};
use serde::{Deserialize, Serialize};
use terrain::collapsibility::evaluate_probe;
use terrain::config::TerrainConfig;
use terrain::grid_map::{GridMap, Position};
use terrain::semantics::SemanticClass;
use tracing::{info, warn};

use crate::follower::{
    Blocker, FollowerConfig, Pose2, away_from_impassable, first_blocker, motion_blocked, pursue,
};
use crate::map_stream::MapStream;
pub use crate::map_stream::wire_map;
use crate::perception::{FrameStats, Perception, PerceptionConfig};
use crate::probing::{ProbingMap, RecordKind, RegionVerdict, choose_probe_spot};
use crate::segmenter::{ColourIndexConfig, ColourIndexSegmenter};

/// How fast the robot steps back when a turn where it stands would touch bad ground.
const BACK_OFF_MPS: f64 = 0.1;
/// Blocked this long (robot seconds) by impassable ground on the path, the robot steps away
/// from it for `STEP_AWAY_S`, at most `MAX_STEPS_AWAY` times in a row.
const STEP_AWAY_AFTER_S: f64 = 2.0;
const STEP_AWAY_S: f64 = 1.5;
const MAX_STEPS_AWAY: u32 = 4;
/// Impassable cells within this of the robot set the direction "away".
const STEP_AWAY_RADIUS_M: f64 = 0.6;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Probe questionable ground before stepping on it. Off: semantic scores are final (the
    /// vision-only baseline).
    pub probing: bool,
    /// Walking speed limit (the base's own limit applies too).
    pub max_speed_mps: f64,
    /// A path older than this never moves the robot.
    pub path_max_age_s: f64,
    /// Without a heartbeat from the base station for this long, the link counts as lost and the
    /// robot stops. The base beats every 0.2 s; 0.8 s (four missed beats) keeps the stop within
    /// 1 s of a crash, whatever the phase of the last beat.
    pub link_timeout_s: f64,
    pub pose_rate_hz: f64,
    pub map_rate_hz: f64,
    /// A whole local map every this many maps; in between, only the window of cells that
    /// changed (see `map_stream`). 1: every map whole.
    pub map_keyframe_every: u64,
    pub status_rate_hz: f64,
    /// The robot stops this far (along the path) before an unprobed region's border.
    pub probe_border_gap_m: f64,
    /// A cell counts as questionable (to be probed before it is stepped on) once its plants or
    /// water evidence reaches this, below the probability at which Algorithm 1 takes the class
    /// as known: ground that is only probably vegetation is probed, not walked into.
    pub questionable_probability: f32,
    /// Probe spots lie at least this far inside a region (its border cells are the least sure).
    pub probe_inset_m: f64,
    /// After a probe, the robot stands this long before walking on (the map catches up).
    pub resume_pause_s: f64,
    pub perception: PerceptionConfig,
    pub follower: FollowerConfig,
    pub segmenter: ColourIndexConfig,
    /// The method's constants; in the configuration file this is the top-level `[terrain]`.
    #[serde(skip)]
    pub terrain: TerrainConfig,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            probing: true,
            max_speed_mps: 0.4,
            path_max_age_s: 1.5,
            link_timeout_s: 0.8,
            pose_rate_hz: 20.0,
            map_rate_hz: 5.0,
            map_keyframe_every: 10,
            status_rate_hz: 2.0,
            probe_border_gap_m: 0.1,
            probe_inset_m: 0.15,
            questionable_probability: 0.5,
            resume_pause_s: 0.5,
            perception: PerceptionConfig::default(),
            follower: FollowerConfig::default(),
            segmenter: ColourIndexConfig::default(),
            terrain: TerrainConfig::default(),
        }
    }
}

/// What the base station says to the robot, decoded and validated.
#[derive(Clone, Debug, PartialEq)]
pub enum Incoming {
    Path(PathUpdate),
    Goal(Goal),
    Stop(StopCommand),
    Decision(ProbeDecision),
    Override(OperatorOverride),
    Heartbeat,
}

/// What the robot says to the base station.
#[derive(Clone, Debug, PartialEq)]
pub enum Outgoing {
    Pose(RobotPose),
    Map(LocalMap),
    ProbeRequest(ProbeRequest),
    ProbeResult(ProbeResult),
    Status(RobotStatus),
}

/// The hardware as the agent sees it: a camera, a probing arm and a legged base, nothing else.
/// A real robot bundles its three drivers in one struct; the simulator's `SimHardware` is one.
pub trait RobotHardware: DepthCamera + ProbeArm + LeggedBase {}

impl<T: DepthCamera + ProbeArm + LeggedBase> RobotHardware for T {}

#[derive(Clone, Debug, PartialEq)]
pub enum Mode {
    Idle,
    Walking,
    ApproachingProbe { region_id: u64 },
    WaitingForApproval(PendingProbe),
    Probing(PendingProbe),
    Resuming { until_s: f64 },
    Stopped,
}

#[derive(Clone, Debug, PartialEq)]
pub struct PendingProbe {
    /// Approved, and waiting for the base to stand still before the arm moves.
    pub approved: bool,
    pub probe_id: u64,
    pub region_id: u64,
    pub class: SemanticClass,
    pub spot: Position,
    pub joints: ArmJoints,
}

impl Mode {
    fn wire(&self) -> RobotMode {
        match self {
            Mode::Idle => RobotMode::Idle,
            Mode::Walking => RobotMode::Walking,
            Mode::ApproachingProbe { .. } => RobotMode::ApproachingProbe,
            Mode::WaitingForApproval(_) => RobotMode::WaitingForApproval,
            Mode::Probing(_) => RobotMode::Probing,
            Mode::Resuming { .. } => RobotMode::Resuming,
            Mode::Stopped => RobotMode::Stopped,
        }
    }
}

struct ActivePath {
    update: PathUpdate,
    received_s: f64,
}

/// Counters for logs, the status message and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AgentCounters {
    pub frames: u64,
    pub maps_published: u64,
    pub probes_requested: u32,
    pub probes_completed: u32,
    pub probes_denied: u32,
}

pub struct Agent {
    config: AgentConfig,
    perception: Perception,
    probing: ProbingMap,
    limits: BaseLimits,
    mount: CameraMount,
    mode: Mode,
    reason: String,
    path: Option<ActivePath>,
    goal: Option<Goal>,
    goal_reached: bool,
    /// The way out [`Agent::guard_motion`] last took (ahead or back), kept while the turn stays
    /// blocked so that the robot does not rock to and fro.
    escape: Option<VelocityCommand>,
    /// Since when the path ahead has been blocked by impassable ground, and how many steps away
    /// from it the robot has taken in this episode (see [`Agent::step_away`]).
    blocked_since_s: Option<f64>,
    steps_away: u32,
    operator_stop: Option<String>,
    last_heartbeat_s: Option<f64>,
    next_probe_id: u64,
    pose_seq: u64,
    map_seq: u64,
    map_stream: MapStream,
    /// The newest local map seq the base station answered, and how many resyncs followed gaps.
    answered_map_seq: u64,
    resyncs: u64,
    next_pose_s: f64,
    next_map_s: f64,
    next_status_s: f64,
    outbox: Vec<Outgoing>,
    counters: AgentCounters,
    last_frame: Option<FrameStats>,
    last_odometry: Odometry,
}

impl Agent {
    pub fn new(
        config: AgentConfig,
        limits: BaseLimits,
        mount: CameraMount,
        start: Odometry,
    ) -> Result<Self, terrain::grid_map::GridMapError> {
        let segmenter = Box::new(ColourIndexSegmenter::new(config.segmenter.clone()));
        let mut perception = Perception::new(
            config.perception.clone(),
            config.terrain.clone(),
            segmenter,
            Position::new(start.x_m, start.y_m),
        )?;
        perception.follow(start.x_m, start.y_m, start.heading_rad);
        let stand_radius = limits.body_length_m.hypot(limits.body_width_m) / 2.0 + 0.3;
        perception.seed_ground(
            start.x_m,
            start.y_m,
            stand_radius,
            start.z_m - limits.body_height_m,
        );
        perception
            .update_traversability()
            .map_err(|e| terrain::grid_map::GridMapError::InvalidGeometry(e.to_string()))?;
        Ok(Self {
            perception,
            probing: ProbingMap::new(),
            limits,
            mount,
            mode: Mode::Idle,
            reason: "waiting for a path".into(),
            path: None,
            goal: None,
            goal_reached: false,
            escape: None,
            blocked_since_s: None,
            steps_away: 0,
            operator_stop: None,
            last_heartbeat_s: None,
            next_probe_id: 1,
            pose_seq: 0,
            map_seq: 0,
            map_stream: MapStream::new(config.map_keyframe_every),
            answered_map_seq: 0,
            resyncs: 0,
            next_pose_s: 0.0,
            next_map_s: 0.0,
            next_status_s: 0.0,
            outbox: Vec::new(),
            counters: AgentCounters::default(),
            last_frame: None,
            last_odometry: start,
            config,
        })
    }

    pub fn mode(&self) -> &Mode {
        &self.mode
    }

    pub fn reason(&self) -> &str {
        &self.reason
    }

    pub fn counters(&self) -> AgentCounters {
        self.counters
    }

    pub fn local_map(&self) -> &GridMap {
        self.perception.map()
    }

    pub fn probing(&self) -> &ProbingMap {
        &self.probing
    }

    pub fn last_frame(&self) -> Option<&FrameStats> {
        self.last_frame.as_ref()
    }

    pub fn goal_reached(&self) -> bool {
        self.goal_reached
    }

    pub fn drain_outbox(&mut self) -> Vec<Outgoing> {
        std::mem::take(&mut self.outbox)
    }

    /// Whether the robot has a goal (from the base station).
    pub fn has_goal(&self) -> bool {
        self.goal.is_some()
    }

    /// How many times a gap in the base station's answers made the next map a keyframe.
    pub fn resyncs(&self) -> u64 {
        self.resyncs
    }

    /// The local map sequence number of the last published map (0: none yet).
    pub fn map_seq(&self) -> u64 {
        self.map_seq
    }

    /// A message from the base station (already decoded and validated), received at `now_s` on
    /// the robot's clock.
    pub fn handle(&mut self, message: Incoming, now_s: f64, arm: &mut dyn RobotHardware) {
        match message {
            Incoming::Heartbeat => {
                if let Some(t) = self.last_heartbeat_s
                    && now_s - t > self.config.link_timeout_s
                {
                    // The link is back after a loss. The base station may have restarted (its
                    // path numbers start again), and the path held is stale anyway: drop it
                    // and wait for the next one.
                    info!(
                        silent_s = now_s - t,
                        "link to the base station back; waiting for a fresh path"
                    );
                    self.path = None;
                }
                self.last_heartbeat_s = Some(now_s);
            }
            Incoming::Path(update) => {
                // Each local map the base station fuses is answered by a path update naming
                // it; a jump in those numbers means maps were lost on the way (or refused), and
                // the next map goes whole.
                if self.answered_map_seq > 0 && update.map_seq > self.answered_map_seq + 1 {
                    info!(
                        after = self.answered_map_seq,
                        answered = update.map_seq,
                        "the base station missed local maps; the next map goes whole"
                    );
                    self.map_stream.resync();
                    self.resyncs += 1;
                }
                self.answered_map_seq = self.answered_map_seq.max(update.map_seq);
                // Reordered or duplicated paths never replace a newer one.
                if let Some(active) = &self.path
                    && update.seq <= active.update.seq
                {
                    return;
                }
                self.path = Some(ActivePath {
                    update,
                    received_s: now_s,
                });
            }
            Incoming::Goal(goal) => {
                // The same goal again (a base station re-sends it when the robot rejoins):
                // nothing changes.
                if self.goal.as_ref() == Some(&goal) {
                    return;
                }
                info!(
                    goal_id = goal.goal_id.0,
                    x = goal.x_m,
                    y = goal.y_m,
                    "new goal"
                );
                self.goal = Some(goal);
                self.goal_reached = false;
            }
            Incoming::Stop(StopCommand { stop, reason }) => {
                if stop {
                    info!(%reason, "operator stop");
                    self.operator_stop = Some(if reason.is_empty() {
                        "operator".into()
                    } else {
                        reason
                    });
                } else if self.operator_stop.take().is_some() {
                    info!("operator resume");
                }
            }
            Incoming::Decision(decision) => self.on_decision(decision, now_s, arm),
            Incoming::Override(o) => {
                let traversable = o.verdict == Verdict::Traversable;
                if self.probing.override_region(o.region_id.0, traversable) {
                    info!(region = o.region_id.0, ?o.verdict, operator = %o.operator, "operator override");
                } else {
                    warn!(
                        region = o.region_id.0,
                        "override for a region this robot never probed: ignored"
                    );
                }
            }
        }
    }

    fn on_decision(&mut self, decision: ProbeDecision, now_s: f64, arm: &mut dyn RobotHardware) {
        let Mode::WaitingForApproval(pending) = &self.mode else {
            warn!(
                probe = decision.probe_id.0,
                "decision for a probe that is not waiting: ignored"
            );
            return;
        };
        if decision.probe_id.0 != pending.probe_id {
            warn!(
                probe = decision.probe_id.0,
                waiting = pending.probe_id,
                "decision for another probe: ignored"
            );
            return;
        }
        let mut pending = pending.clone();
        if decision.approved {
            // The arm moves once the base stands still (see `start_approved_probe`).
            info!(
                probe = pending.probe_id,
                region = pending.region_id,
                "probe approved"
            );
            pending.approved = true;
            self.mode = Mode::WaitingForApproval(pending);
            self.start_approved_probe(now_s, arm);
        } else {
            let by = match decision.decided_by {
                DecidedBy::Operator => "the operator",
                DecidedBy::Timeout => "the approval timeout",
                _ => "the policy",
            };
            info!(
                probe = pending.probe_id,
                region = pending.region_id,
                "probe denied by {by}; the region is avoided"
            );
            self.counters.probes_denied += 1;
            self.deny(&pending, now_s);
        }
    }

    /// Starts an approved probe once the base stands still.
    fn start_approved_probe(&mut self, now_s: f64, arm: &mut dyn RobotHardware) {
        let Mode::WaitingForApproval(pending) = &self.mode else {
            return;
        };
        if !pending.approved || !arm.odometry().is_still() {
            return;
        }
        let pending = pending.clone();
        match arm.start_probe(pending.joints) {
            Ok(()) => {
                info!(
                    probe = pending.probe_id,
                    region = pending.region_id,
                    "probing"
                );
                self.mode = Mode::Probing(pending);
                self.reason = "probing".into();
            }
            Err(e) => {
                warn!(probe = pending.probe_id, error = %e, "the arm refused the probe; the region is avoided");
                self.deny(&pending, now_s);
            }
        }
    }

    /// A region that may not be probed is avoided as if nothing held there.
    fn deny(&mut self, pending: &PendingProbe, now_s: f64) {
        self.probing.record(
            self.perception.map(),
            self.perception.terrain(),
            RegionVerdict {
                probe_id: pending.probe_id,
                region_id: pending.region_id,
                kind: RecordKind::Denied,
                spot: pending.spot,
                collapsibility: 1.0,
            },
        );
        self.refresh_map();
        self.mode = Mode::Resuming {
            until_s: now_s + self.config.resume_pause_s,
        };
        self.reason = "probe denied: avoiding the region".into();
    }

    fn refresh_map(&mut self) {
        let terrain = self.perception.terrain().clone();
        let questionable = self.config.questionable_probability;
        self.probing
            .update(self.perception.map_mut(), &terrain, questionable);
        if let Err(e) = self.perception.update_traversability() {
            warn!(error = %e, "traversability update failed");
        }
    }

    fn ground_z(&self, odom: &Odometry) -> f64 {
        odom.z_m - self.limits.body_height_m
    }

    /// One control step at `now_s` (the robot's clock).
    pub fn tick(&mut self, now_s: f64, hw: &mut dyn RobotHardware) {
        let odom = hw.odometry();
        self.last_odometry = odom;
        if let Some(frame) = hw.poll_frame() {
            let stats = self.perception.process(
                &frame,
                &odom.world_from_body(),
                &self.mount,
                self.ground_z(&odom),
            );
            self.counters.frames += 1;
            self.last_frame = Some(stats);
            self.refresh_map();
        }
        self.start_approved_probe(now_s, hw);
        self.poll_arm(now_s, hw);
        let command = self.control(now_s, &odom, hw);
        hw.command_velocity(command);
        self.publish(now_s, &odom);
    }

    fn poll_arm(&mut self, now_s: f64, arm: &mut dyn RobotHardware) {
        let Mode::Probing(pending) = &self.mode else {
            return;
        };
        let pending = pending.clone();
        match arm.poll() {
            ProbeStatus::Done(reading) => {
                let cfg = &self.perception.terrain().collapsibility;
                let verdict = match evaluate_probe(
                    &reading.force_samples_n,
                    reading.sample_rate_hz,
                    cfg,
                ) {
                    Ok(v) => v,
                    Err(e) => {
                        warn!(error = %e, "the probe gave no usable force; the region is avoided");
                        self.deny(&pending, now_s);
                        return;
                    }
                };
                let c_max = self.perception.terrain().traversability.max_collapsibility;
                let traversable = verdict.collapsibility <= c_max;
                info!(
                    probe = pending.probe_id,
                    region = pending.region_id,
                    f_ext_n = format!("{:.1}", verdict.f_ext_n),
                    collapsibility = format!("{:.2}", verdict.collapsibility),
                    traversable,
                    "probe result"
                );
                self.probing.record(
                    self.perception.map(),
                    self.perception.terrain(),
                    RegionVerdict {
                        probe_id: pending.probe_id,
                        region_id: pending.region_id,
                        kind: RecordKind::Probed,
                        spot: pending.spot,
                        collapsibility: verdict.collapsibility,
                    },
                );
                self.refresh_map();
                self.counters.probes_completed += 1;
                self.outbox.push(Outgoing::ProbeResult(ProbeResult {
                    probe_id: ProbeId(pending.probe_id),
                    region_id: RegionId(pending.region_id),
                    target_x_m: pending.spot.x,
                    target_y_m: pending.spot.y,
                    stamp_s: now_s,
                    sample_rate_hz: reading.sample_rate_hz,
                    force_samples_n: reading.force_samples_n.clone(),
                    f_ext_n: verdict.f_ext_n,
                    f_hard_n: verdict.f_hard_n,
                    collapsibility: verdict.collapsibility,
                    verdict: if traversable {
                        Verdict::Traversable
                    } else {
                        Verdict::Impassable
                    },
                }));
                self.mode = Mode::Resuming {
                    until_s: now_s + self.config.resume_pause_s,
                };
                self.reason = if traversable {
                    "probe: ground holds, walking on".into()
                } else {
                    "probe: ground collapses, waiting for a path around".into()
                };
            }
            ProbeStatus::Idle => {
                warn!(
                    probe = pending.probe_id,
                    "the arm went idle without a reading; the region is avoided"
                );
                self.deny(&pending, now_s);
            }
            _ => {}
        }
    }

    fn set_mode(&mut self, mode: Mode, reason: &str) {
        if self.mode != mode || self.reason != reason {
            if std::mem::discriminant(&self.mode) != std::mem::discriminant(&mode) {
                info!(from = ?self.mode.wire(), to = ?mode.wire(), %reason, "mode");
                // Tell the base station at once, not at the next status period: an operator
                // deciding a probe must see that the robot waits for it.
                self.next_status_s = f64::NEG_INFINITY;
            }
            self.mode = mode;
            self.reason = reason.to_owned();
        }
    }

    fn control(
        &mut self,
        now_s: f64,
        odom: &Odometry,
        arm: &mut dyn RobotHardware,
    ) -> VelocityCommand {
        // Standing still while the arm works or an operator decides.
        if matches!(self.mode, Mode::Probing(_) | Mode::WaitingForApproval(_)) {
            if let Some(reason) = self.halt_reason(now_s)
                && matches!(self.mode, Mode::WaitingForApproval(_))
            {
                self.set_mode(Mode::Stopped, &reason);
            }
            return VelocityCommand::STOP;
        }
        if let Some(reason) = self.halt_reason(now_s) {
            let mode = if self.path.is_none() && self.operator_stop.is_none() {
                Mode::Idle
            } else {
                Mode::Stopped
            };
            self.set_mode(mode, &reason);
            return VelocityCommand::STOP;
        }
        if let Mode::Resuming { until_s } = self.mode
            && now_s < until_s
        {
            return VelocityCommand::STOP;
        }
        let Some(active) = &self.path else {
            return VelocityCommand::STOP;
        };
        let Plan::Planned { waypoints, .. } = &active.update.plan else {
            return VelocityCommand::STOP;
        };
        let waypoints = waypoints.clone();
        let robot = Pose2 {
            x_m: odom.x_m,
            y_m: odom.y_m,
            heading_rad: odom.heading_rad,
        };
        if let Some(goal) = &self.goal
            && (goal.x_m - odom.x_m).hypot(goal.y_m - odom.y_m) <= goal.tolerance_m
        {
            if !self.goal_reached {
                info!(goal_id = goal.goal_id.0, "goal reached");
            }
            self.goal_reached = true;
            self.set_mode(Mode::Idle, "goal reached");
            return VelocityCommand::STOP;
        }
        let map = self.perception.map();
        let blocker = first_blocker(
            &waypoints,
            robot,
            map,
            &self.probing,
            &self.limits,
            &self.config.follower,
        )
        .filter(|b| self.config.probing || !matches!(b, Blocker::Region { .. }));
        let free_m = blocker.map_or(f64::INFINITY, |b| b.free_m());
        match blocker {
            Some(Blocker::Region { region_id, free_m }) => {
                if free_m <= self.config.probe_border_gap_m + self.config.follower.stop_margin_m {
                    return self.request_probe(region_id, now_s, odom, arm);
                }
                self.set_mode(
                    Mode::ApproachingProbe { region_id },
                    "approaching questionable ground to probe it",
                );
            }
            Some(Blocker::Impassable { free_m })
                if free_m <= self.config.follower.stop_margin_m + 0.02 =>
            {
                let since = *self.blocked_since_s.get_or_insert(now_s);
                if now_s - since >= STEP_AWAY_AFTER_S
                    && self.steps_away < MAX_STEPS_AWAY
                    && let Some(cmd) = self.step_away(robot)
                {
                    if now_s - since >= STEP_AWAY_AFTER_S + STEP_AWAY_S {
                        self.blocked_since_s = Some(now_s);
                        self.steps_away += 1;
                    }
                    self.set_mode(
                        Mode::Walking,
                        "blocked by impassable ground: stepping away from it, so that the base \
                         station plans from clearer ground",
                    );
                    return cmd;
                }
                self.set_mode(
                    Mode::Walking,
                    "blocked by impassable ground, waiting for a new path",
                );
            }
            _ => {
                self.blocked_since_s = None;
                self.steps_away = 0;
                self.set_mode(Mode::Walking, "following the path");
            }
        }
        let free = if matches!(blocker, Some(Blocker::Region { .. })) {
            free_m - self.config.probe_border_gap_m
        } else {
            free_m
        };
        let cmd = pursue(
            &waypoints,
            robot,
            free,
            &self.limits,
            self.config.max_speed_mps,
            &self.config.follower,
        );
        self.guard_motion(cmd, robot)
    }

    /// A slow step straight ahead or back, whichever leads away from the impassable ground
    /// next to the robot, if it is safe. A robot that walked up to a patch before a probe showed
    /// it soft stands inside the planner's inflation around it: the base's path then leaves
    /// diagonally, and the footprint along it grazes the patch, so the follower waits for a
    /// path that never changes. A step away breaks that.
    fn step_away(&self, robot: Pose2) -> Option<VelocityCommand> {
        let map = self.perception.map();
        let away = away_from_impassable(robot, map, STEP_AWAY_RADIUS_M, &self.config.follower)?;
        let along = away[0] * robot.heading_rad.cos() + away[1] * robot.heading_rad.sin();
        let forward_mps = if along > 0.2 {
            BACK_OFF_MPS.min(self.limits.max_forward_mps)
        } else if along < -0.2 {
            -BACK_OFF_MPS.min(self.limits.max_backward_mps)
        } else {
            return None;
        };
        let cmd = VelocityCommand {
            forward_mps,
            yaw_rate_radps: 0.0,
        };
        let probing = self.config.probing.then_some(&self.probing);
        (!motion_blocked(
            cmd,
            robot,
            map,
            probing,
            &self.limits,
            &self.config.follower,
        ))
        .then_some(cmd)
    }

    /// The command, or the nearest safe one when playing it forward would sweep the footprint
    /// over impassable ground (a turn next to a soft patch): the same without the turn, else a
    /// slow step straight ahead, else one back (neither into unprobed ground), else standing
    /// still.
    fn guard_motion(&mut self, cmd: VelocityCommand, robot: Pose2) -> VelocityCommand {
        let map = self.perception.map();
        // Vision only, questionable regions are walked like any ground (the baseline).
        let probing = self.config.probing.then_some(&self.probing);
        let (limits, follower) = (&self.limits, &self.config.follower);
        // The follower's own command approaches an unprobed region's border (the probing state
        // machine stops it 0.18 m short, slowing down), so within the short horizon it never
        // reaches the region; a body turned off the path's direction would, and is caught.
        if !motion_blocked(cmd, robot, map, probing, limits, follower) {
            self.escape = None;
            return cmd;
        }
        let safe = |c: VelocityCommand| !motion_blocked(c, robot, map, probing, limits, follower);
        let straight = VelocityCommand {
            yaw_rate_radps: 0.0,
            ..cmd
        };
        let creep = VelocityCommand {
            forward_mps: BACK_OFF_MPS.min(limits.max_forward_mps),
            yaw_rate_radps: 0.0,
        };
        let back = VelocityCommand {
            forward_mps: -BACK_OFF_MPS.min(limits.max_backward_mps),
            yaw_rate_radps: 0.0,
        };
        if self.escape.is_none() && straight.forward_mps > 0.0 && safe(straight) {
            return straight;
        }
        let mut ways = [(creep, "stepping ahead"), (back, "backing off")];
        if self.escape == Some(back) {
            ways.swap(0, 1);
        }
        for (alternative, what) in ways {
            if alternative.forward_mps != 0.0 && safe(alternative) {
                self.escape = Some(alternative);
                self.set_mode(
                    Mode::Walking,
                    &format!("{what}: turning here would touch impassable ground"),
                );
                return alternative;
            }
        }
        let reason = format!(
            "boxed in at ({:.2}, {:.2}) m heading {:.0} deg: every motion would touch bad \
             ground, waiting for a new path",
            robot.x_m,
            robot.y_m,
            robot.heading_rad.to_degrees()
        );
        self.set_mode(Mode::Walking, &reason);
        VelocityCommand::STOP
    }

    /// Why the robot must not walk now, if it must not.
    fn halt_reason(&self, now_s: f64) -> Option<String> {
        if let Some(reason) = &self.operator_stop {
            return Some(format!("stopped by {reason}"));
        }
        match self.last_heartbeat_s {
            None => return Some("waiting for the base station".into()),
            Some(t) if now_s - t > self.config.link_timeout_s => {
                return Some(format!(
                    "link to the base station lost ({:.1} s without a heartbeat)",
                    now_s - t
                ));
            }
            _ => {}
        }
        let Some(active) = &self.path else {
            return Some("waiting for a path".into());
        };
        if let Plan::NoPath { reason } = &active.update.plan {
            return Some(format!("no safe path: {reason}"));
        }
        let age = now_s - active.received_s;
        if age > self.config.path_max_age_s {
            return Some(format!("path is stale ({age:.1} s old)"));
        }
        None
    }

    fn request_probe(
        &mut self,
        region_id: u64,
        now_s: f64,
        odom: &Odometry,
        arm: &mut dyn RobotHardware,
    ) -> VelocityCommand {
        let Some(region) = self.probing.region(region_id).cloned() else {
            return VelocityCommand::STOP;
        };
        let geometry = arm.geometry();
        let world_from_body = odom.world_from_body();
        let ground_z = self.ground_z(odom);
        let Some((spot, joints)) = choose_probe_spot(
            &region,
            self.perception.map(),
            &world_from_body,
            &geometry,
            ground_z,
            self.config.probe_inset_m,
        ) else {
            // Nothing of the region within reach from here: turn towards its nearest cell.
            let nearest = region
                .cells
                .iter()
                .map(|&c| self.perception.map().geometry().position_of(c))
                .min_by(|a, b| {
                    let r = Position::new(odom.x_m, odom.y_m);
                    a.distance_to(r).total_cmp(&b.distance_to(r))
                });
            if let Some(p) = nearest {
                let bearing = (p.y - odom.y_m).atan2(p.x - odom.x_m);
                let error = crate::follower::wrap_angle(bearing - odom.heading_rad);
                if error.abs() > 0.2 {
                    self.set_mode(
                        Mode::ApproachingProbe { region_id },
                        "turning to bring the region within the arm's reach",
                    );
                    return VelocityCommand {
                        forward_mps: 0.0,
                        yaw_rate_radps: (2.0 * error).clamp(
                            -self.limits.max_yaw_rate_radps,
                            self.limits.max_yaw_rate_radps,
                        ),
                    };
                }
            }
            warn!(
                region = region_id,
                "the region is out of the arm's reach; it is avoided"
            );
            let pending = PendingProbe {
                approved: false,
                probe_id: 0,
                region_id,
                class: region.class,
                spot: region.centroid,
                joints: ArmJoints {
                    yaw_rad: 0.0,
                    pitch_rad: 0.0,
                },
            };
            self.deny(&pending, now_s);
            return VelocityCommand::STOP;
        };
        let probe_id = self.next_probe_id;
        self.next_probe_id += 1;
        self.counters.probes_requested += 1;
        let class = match region.class {
            SemanticClass::Plants => protocol::SemanticClass::Plants,
            SemanticClass::Water => protocol::SemanticClass::Water,
        };
        info!(
            probe = probe_id,
            region = region_id,
            class = region.class.name(),
            area_m2 = format!("{:.2}", region.area_m2),
            x = format!("{:.2}", spot.x),
            y = format!("{:.2}", spot.y),
            "stopped at the border of unprobed ground: requesting a probe"
        );
        self.outbox.push(Outgoing::ProbeRequest(ProbeRequest {
            probe_id: ProbeId(probe_id),
            region_id: RegionId(region_id),
            class,
            area_m2: region.area_m2,
            target_x_m: spot.x,
            target_y_m: spot.y,
            bbox: BoundingBox {
                min_x_m: region.bbox_min.x,
                min_y_m: region.bbox_min.y,
                max_x_m: region.bbox_max.x,
                max_y_m: region.bbox_max.y,
            },
            outline_m: region
                .outline
                .iter()
                .take(protocol::validate::MAX_OUTLINE_VERTICES)
                .map(|p| [p.x, p.y])
                .collect(),
            stamp_s: now_s,
        }));
        self.set_mode(
            Mode::WaitingForApproval(PendingProbe {
                approved: false,
                probe_id,
                region_id,
                class: region.class,
                spot,
                joints,
            }),
            "waiting for approval to probe",
        );
        VelocityCommand::STOP
    }

    fn publish(&mut self, now_s: f64, odom: &Odometry) {
        if now_s >= self.next_pose_s {
            self.next_pose_s = now_s + 1.0 / self.config.pose_rate_hz;
            self.pose_seq += 1;
            self.outbox.push(Outgoing::Pose(RobotPose {
                seq: self.pose_seq,
                stamp_s: now_s,
                x_m: odom.x_m,
                y_m: odom.y_m,
                z_m: odom.z_m,
                heading_rad: crate::follower::wrap_angle(odom.heading_rad),
                roll_rad: odom.roll_rad,
                pitch_rad: odom.pitch_rad,
                forward_speed_mps: odom.forward_speed_mps,
                yaw_rate_radps: odom.yaw_rate_radps,
            }));
        }
        if now_s >= self.next_map_s && self.counters.frames > 0 {
            self.next_map_s = now_s + 1.0 / self.config.map_rate_hz;
            self.map_seq += 1;
            self.counters.maps_published += 1;
            self.outbox.push(Outgoing::Map(self.map_stream.next(
                self.perception.map(),
                self.map_seq,
                now_s,
                odom,
            )));
        }
        if now_s >= self.next_status_s {
            self.next_status_s = now_s + 1.0 / self.config.status_rate_hz;
            self.outbox.push(Outgoing::Status(self.status(now_s)));
        }
    }

    pub fn status(&self, now_s: f64) -> RobotStatus {
        RobotStatus {
            stamp_s: now_s,
            mode: self.mode.wire(),
            reason: self.reason.clone(),
            goal_id: self.goal.as_ref().map(|g| g.goal_id),
            goal_reached: self.goal_reached,
            path_age_s: self.path.as_ref().map(|p| (now_s - p.received_s).max(0.0)),
            last_path_seq: self.path.as_ref().map(|p| p.update.seq),
            probes_completed: self.counters.probes_completed,
            maps_published: self.counters.maps_published,
        }
    }
}
