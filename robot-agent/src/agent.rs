//! The agent's core: one `tick` reads the hardware, runs perception on a new frame, feeds what
//! happened to the mission machine ([`crate::mission`]), lets the motion layer
//! ([`crate::motion`]) plan and drive in the states that move, sends every velocity command
//! through the safety shield, and queues what must be said to the base station. No Zenoh here:
//! messages come in through [`Agent::handle`] and go out through [`Agent::drain_outbox`], so
//! tests drive the whole agent with a simulator and no network.
//!
//! Time is the robot's clock as integer nanoseconds ([`Nanos`]); every schedule and deadline
//! compares integers.
//!
//! Invariant: every command that reaches the legs has passed the shield (`Driver::command`),
//! whose hard constraints include unprobed questionable ground (in probing mode): the robot
//! never sets foot on ground that needs a probe and has none.

use hardware::{
    ArmError, ArmGeometry, BaseLimits, Body, CameraMount, DepthCamera, LeggedBase, Nanos, Odometry,
    Pose2, ProbeArm, ProbeReading, ProbeStatus, Schedule, VelocityCommand,
};
use protocol::{
    BoundingBox, Goal, LocalMap, OperatorOverride, PathUpdate, Plan, ProbeDecision, ProbeId,
    ProbeRequest, ProbeResult, RegionId, RobotPose, RobotStatus, StopCommand, Verdict,
};
use serde::{Deserialize, Serialize};
use terrain::collapsibility::{ProbeVerdict, evaluate_probe};
use terrain::config::TerrainConfig;
use terrain::grid_map::{GridMap, Position};
use terrain::regions::Region;
use terrain::semantics::SemanticClass;
use terrain::traversability::TRAVERSABILITY;
use tracing::{debug, info, warn};

use crate::map_stream::MapStream;
pub use crate::map_stream::wire_map;
use crate::mission::{
    Action, Event, Facts, Hold, Mission, MissionConfig, MotionReport, Probe, ProbeTarget, State,
};
use crate::motion::constraints::{ConstraintConfig, ConstraintMap, Fence, reason};
use crate::motion::field::CostField;
use crate::motion::local_planner::LocalPlannerConfig;
use crate::motion::shield::ShieldConfig;
use crate::motion::{
    Aim, Driver, DriverConfig, PathSample, Planned, first_unprobed_on_path, guidance_seeds,
    probe_seeds, sample_path,
};
use crate::perception::{FrameStats, Perception, PerceptionConfig};
use crate::probing::{
    ProbingConfig, ProbingMap, RecordKind, RegionVerdict, Touch, choose_probe_spot, judge_touch,
};
use crate::segmenter::{ColourIndexConfig, ColourIndexSegmenter};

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
    /// A cell counts as questionable (to be probed before it is stepped on) once its plants or
    /// water evidence reaches this, below the probability at which Algorithm 1 takes the class
    /// as known: ground that is only probably vegetation is probed, not walked into.
    pub questionable_probability: f32,
    /// Probe spots lie at least this far inside a region (its border cells are the least sure).
    pub probe_inset_m: f64,
    /// A probe spot lies about this far along the path past where the path first meets the
    /// region (the arm reaches 0.35 to 0.8 m from the body centre; the body's nose is 0.33 m
    /// ahead of it).
    pub probe_depth_m: f64,
    /// A foothold's probe spot lies this far past the foot along the motion (the verdict then
    /// covers the foot's next `2 * verdict_radius_m` or so).
    pub foothold_ahead_m: f64,
    /// With feet only between touches: how far along a foot's way a foothold's probe is chosen
    /// to open (and how far from the spot the way needs it the probe may go).
    pub foothold_track_m: f64,
    pub probes: ProbingConfig,
    pub mission: MissionConfig,
    pub constraints: ConstraintConfig,
    pub local_planner: LocalPlannerConfig,
    pub shield: ShieldConfig,
    pub driver: DriverConfig,
    pub perception: PerceptionConfig,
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
            questionable_probability: 0.5,
            probe_inset_m: 0.15,
            probe_depth_m: 0.2,
            foothold_ahead_m: 0.15,
            foothold_track_m: 0.3,
            probes: ProbingConfig::default(),
            mission: MissionConfig::default(),
            constraints: ConstraintConfig::default(),
            local_planner: LocalPlannerConfig::default(),
            shield: ShieldConfig::default(),
            driver: DriverConfig::default(),
            perception: PerceptionConfig::default(),
            segmenter: ColourIndexConfig::default(),
            terrain: TerrainConfig::default(),
        }
    }
}

/// A probe may take any spot of its patch within this of the one chosen for it.
const PROBE_SPOT_SPREAD_M: f64 = 0.6;

/// ... and the spots of a foothold's probe, within this of where the foot needs it.
const FOOTHOLD_SPOT_SPREAD_M: f64 = 0.15;

/// Where the robot's way first needs a verdict: the unprobed cell it meets (`contact`), where
/// the verdict is needed most (`near`, a little past it along the way), and whether a foot,
/// not the body, meets it there (a foothold, probed on the foot's track).
#[derive(Clone, Copy, Debug)]
struct Need {
    contact: Position,
    near: Position,
    foothold: bool,
}

/// How many times in a row a plan to a probe pose may end where the arm reaches no spot before
/// the spot is given up (each miss plans again from where the robot stands).
const MAX_ARRIVAL_MISSES: u32 = 3;
/// On the probing planner's relaxed map, unprobed ground costs this much more per metre.
const RELAXED_UNPROBED_COST: f32 = 2.0;
/// How often the motion layer replans without a reason that cannot wait.
const REPLAN_PERIOD: Nanos = Nanos::from_millis(250);
/// The longest wait after searches that found nothing (see `Agent::failed_searches`): a way
/// that opens is found within this, and a robot that stands hemmed in does not spend its
/// processor on the same failing search at every map.
const MAX_FAILED_REPLAN_PERIOD: Nanos = Nanos::from_millis(1000);

/// What the base station says to the robot, decoded and validated.
#[derive(Clone, Debug, PartialEq)]
pub enum Incoming {
    Path(PathUpdate),
    Goal(Goal),
    Stop(StopCommand),
    Decision(ProbeDecision),
    Override(OperatorOverride),
    Fence(protocol::Fence),
    Heartbeat,
}

/// What the robot says to the base station.
#[derive(Clone, Debug, PartialEq)]
pub enum Outgoing {
    Pose(RobotPose),
    Map(LocalMap),
    ProbeRequest(ProbeRequest),
    ProbeResult(ProbeResult),
    ProbeUnreachable(protocol::ProbeUnreachable),
    Status(RobotStatus),
}

/// The hardware as the agent sees it: a camera, a probing arm and a legged base, nothing else.
/// A real robot bundles its three drivers in one struct; the simulator's `SimHardware` is one.
pub trait RobotHardware: DepthCamera + ProbeArm + LeggedBase {}

impl<T: DepthCamera + ProbeArm + LeggedBase> RobotHardware for T {}

struct ActivePath {
    update: PathUpdate,
    received: Nanos,
}

/// Where the spots of a probe target may lie: at least `inset_m` inside the patch, within
/// `spread_m` of the point the way needs, and farther than `separation_m` from every spot tried.
#[derive(Clone, Copy, Debug, PartialEq)]
struct SpotSpread {
    inset_m: f64,
    spread_m: f64,
    separation_m: f64,
}

/// Counters for logs, the status message and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AgentCounters {
    pub frames: u64,
    /// Frames placed at the odometry of their capture, older than the newest.
    pub frames_placed_in_past: u64,
    pub maps_published: u64,
    pub probes_requested: u32,
    pub probes_completed: u32,
    pub probes_denied: u32,
    pub probes_unreachable: u32,
    /// Commands the safety shield replaced by a stop.
    pub shield_stops: u64,
    /// Local plans made.
    pub local_plans: u64,
    /// Commands from the base station acted on (see [`Obeyed`]).
    pub commands_obeyed: u64,
    /// Commands dropped as malformed (the link's count, see [`Agent::set_commands_refused`]).
    pub commands_refused: u64,
}

/// How many of the commands it obeyed the agent keeps on record (the count has them all).
pub const OBEYED_RECORD: usize = 1024;

/// A command from the base station that the robot acted on, as the robot records it: its own
/// account of who drove it, for the status, the outcome file and tests.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "command", rename_all = "snake_case")]
pub enum Obeyed {
    /// A new goal (the same goal again changes nothing and is not recorded).
    Goal {
        stamp_s: f64,
        goal_id: u64,
        x_m: f64,
        y_m: f64,
    },
    /// A stop, with its reason.
    Stop { stamp_s: f64, reason: String },
    /// A resume that ended a stop.
    Resume { stamp_s: f64 },
    /// A decision on the probe the robot was waiting for.
    Decision {
        stamp_s: f64,
        probe_id: u64,
        approved: bool,
    },
    /// An operator's verdict on a region the robot probed.
    Override {
        stamp_s: f64,
        region_id: u64,
        traversable: bool,
    },
    /// A new fence.
    Fence { stamp_s: f64 },
}

/// The guidance as last built: the path it came from and its samples.
struct Guidance {
    path_seq: u64,
    samples: Vec<PathSample>,
}

pub struct Agent {
    config: AgentConfig,
    perception: Perception,
    probing: ProbingMap,
    body: Body,
    mount: CameraMount,
    mission: Mission,
    driver: Driver,
    constraints: ConstraintMap,
    /// The constraints with unprobed ground walkable, and their guidance field: the probing
    /// planner's "where would the robot go if it held" (see `Agent::relaxed_need`).
    relaxed: ConstraintMap,
    relaxed_field: CostField,
    relaxed_seq: u64,
    /// The fence in force: the base station's, inside the robot's own site bounds.
    fence: Fence,
    /// The base station's fence as received.
    base_fence: Fence,
    /// The robot's own bounds (its configuration, or a simulated world's extent): they hold
    /// whatever the base station sends.
    site_bounds: Option<[[f64; 2]; 2]>,
    field: CostField,
    /// What the field was built for: rebuilt when the constraints or the aim change.
    field_for: Option<FieldKey>,
    constraints_seq: u64,
    seeds: Vec<(usize, f32)>,
    guidance: Option<Guidance>,
    /// When the motion layer may replan next without a reason that cannot wait.
    next_replan: Nanos,
    /// Searches in a row that found no plan: each waits twice as long as the one before for the
    /// next (from the replanning period to `MAX_FAILED_REPLAN_PERIOD`), since a search that
    /// fails costs its whole budget and the robot stands meanwhile.
    failed_searches: u32,
    /// Plans to a probe pose that ended where the arm reached no spot, in a row, and the
    /// lattice cell of the spot they were for (a rebuilt field for the same spot keeps the count).
    arrival_misses: ([i64; 2], u32),
    /// The point of the path the current probe target was chosen for.
    probe_near: Option<Position>,
    /// Where the current probe target's spots may lie (see [`Agent::probe_target`]).
    probe_spread: SpotSpread,
    /// The spots the current probe target may take.
    probe_spots: Vec<Position>,
    path: Option<ActivePath>,
    goal: Option<Goal>,
    operator_stop: Option<String>,
    last_heartbeat: Option<Nanos>,
    last_tick: Option<Nanos>,
    /// The finished probe's reading and verdict, until the mission records it.
    reading: Option<(ProbeReading, ProbeVerdict, Touch)>,
    pose_seq: u64,
    map_seq: u64,
    map_stream: MapStream,
    /// The newest local map seq the base station answered, and how many resyncs followed gaps.
    answered_map_seq: u64,
    resyncs: u64,
    pose_due: Schedule,
    map_due: Schedule,
    status_due: Schedule,
    outbox: Vec<Outgoing>,
    counters: AgentCounters,
    /// The last [`OBEYED_RECORD`] commands obeyed, oldest first.
    obeyed: std::collections::VecDeque<Obeyed>,
    last_frame: Option<FrameStats>,
    last_odometry: Odometry,
    /// When the local map last changed materially (see [`Agent::map_changed_at`]), and the count
    /// of hard cells it was measured against.
    map_changed_at: Nanos,
    hard_reference: usize,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum FieldKey {
    Guidance { path_seq: u64, constraints: u64 },
    Probe { spot: [i64; 2], constraints: u64 },
}

impl Agent {
    pub fn new(
        config: AgentConfig,
        limits: BaseLimits,
        arm: ArmGeometry,
        mount: CameraMount,
        start: Odometry,
    ) -> Result<Self, terrain::grid_map::GridMapError> {
        // The method's limits never exceed what the body stands: ground steeper than it may
        // stand on, or softer than its feet need, is untraversable whatever the configuration.
        let mut config = config;
        for change in config
            .terrain
            .cap_to_body(limits.max_slope_deg, limits.min_support_force_n)
        {
            info!("the robot's body tightens the terrain limits: {change}");
        }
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
        let limits = BaseLimits {
            max_forward_mps: limits.max_forward_mps.min(config.max_speed_mps),
            ..limits
        };
        let body = Body::new(limits, arm);
        let driver = Driver::new(
            body,
            config.driver.clone(),
            config.local_planner.clone(),
            config.shield.clone(),
        );
        let constraints = ConstraintMap::new(*perception.map().geometry());
        config.constraints.max_collapsibility = config.terrain.traversability.max_collapsibility;
        let mut agent = Self {
            perception,
            probing: ProbingMap::with_config(config.probes.clone()),
            body,
            mount,
            mission: Mission::new(config.mission.clone()),
            driver,
            relaxed: constraints.clone(),
            relaxed_field: CostField::default(),
            relaxed_seq: u64::MAX,
            constraints,
            fence: Fence::default(),
            base_fence: Fence::default(),
            site_bounds: None,
            field: CostField::default(),
            field_for: None,
            constraints_seq: 0,
            seeds: Vec::new(),
            guidance: None,
            next_replan: Nanos::ZERO,
            failed_searches: 0,
            arrival_misses: ([i64::MIN; 2], 0),
            probe_near: None,
            probe_spread: SpotSpread {
                inset_m: config.probe_inset_m,
                spread_m: PROBE_SPOT_SPREAD_M,
                separation_m: crate::probing::ProbingConfig::default().verdict_radius_m,
            },
            probe_spots: Vec::new(),
            path: None,
            goal: None,
            operator_stop: None,
            last_heartbeat: None,
            last_tick: None,
            reading: None,
            pose_seq: 0,
            map_seq: 0,
            map_stream: MapStream::new(config.map_keyframe_every),
            answered_map_seq: 0,
            resyncs: 0,
            pose_due: Schedule::every_hz(config.pose_rate_hz),
            map_due: Schedule::every_hz(config.map_rate_hz),
            status_due: Schedule::every_hz(config.status_rate_hz),
            outbox: Vec::new(),
            counters: AgentCounters::default(),
            obeyed: std::collections::VecDeque::new(),
            last_frame: None,
            last_odometry: start,
            map_changed_at: Nanos::ZERO,
            hard_reference: 0,
            config,
        };
        agent.refresh_map();
        Ok(agent)
    }

    pub fn state(&self) -> &State {
        self.mission.state()
    }

    pub fn reason(&self) -> String {
        self.mission.state().reason()
    }

    pub fn counters(&self) -> AgentCounters {
        AgentCounters {
            shield_stops: self.driver.shield_stops(),
            local_plans: self.driver.plans(),
            ..self.counters
        }
    }

    /// The commands the robot obeyed (the last [`OBEYED_RECORD`]), oldest first.
    pub fn obeyed(&self) -> impl Iterator<Item = &Obeyed> {
        self.obeyed.iter()
    }

    /// How many commands the link dropped as malformed since start (it counts them; the agent
    /// reports them in its status).
    pub fn set_commands_refused(&mut self, refused: u64) {
        self.counters.commands_refused = refused;
    }

    fn obey(&mut self, command: Obeyed) {
        self.counters.commands_obeyed += 1;
        if self.obeyed.len() == OBEYED_RECORD {
            self.obeyed.pop_front();
        }
        self.obeyed.push_back(command);
    }

    pub fn body(&self) -> &Body {
        &self.body
    }

    pub fn local_map(&self) -> &GridMap {
        self.perception.map()
    }

    pub fn constraints(&self) -> &ConstraintMap {
        &self.constraints
    }

    pub fn probing(&self) -> &ProbingMap {
        &self.probing
    }

    pub fn last_frame(&self) -> Option<&FrameStats> {
        self.last_frame.as_ref()
    }

    pub fn goal_reached(&self) -> bool {
        matches!(self.mission.state(), State::Done)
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

    /// When the local map last changed materially: its count of cells the body may not touch
    /// moved by more than 1 % (or 20 cells) since the previous change. A robot that stands
    /// sees the same ground frame after frame; a map that still changes may still open a way.
    pub fn map_changed_at(&self) -> Nanos {
        self.map_changed_at
    }

    /// Where the robot may go at all, as the base station says (the field's boundary, keep-out
    /// zones); the robot's own site bounds hold besides.
    pub fn set_fence(&mut self, fence: Fence) {
        self.base_fence = fence;
        self.apply_fence();
    }

    /// The robot's own bounds (`[min, max]` corners, world metres): the fence's keep-in is
    /// never larger than these, whatever the base station sends. A simulated robot's are its
    /// world's extent, since leaving it ends the run.
    pub fn set_site_bounds(&mut self, bounds: Option<[[f64; 2]; 2]>) {
        self.site_bounds = bounds;
        self.apply_fence();
    }

    fn apply_fence(&mut self) {
        let keep_in = match (self.base_fence.keep_in, self.site_bounds) {
            (Some([a0, a1]), Some([b0, b1])) => Some([
                [a0[0].max(b0[0]), a0[1].max(b0[1])],
                [a1[0].min(b1[0]), a1[1].min(b1[1])],
            ]),
            (a, b) => a.or(b),
        };
        let fence = Fence {
            keep_in,
            keep_out: self.base_fence.keep_out.clone(),
        };
        if self.fence != fence {
            self.fence = fence;
            self.refresh_map();
        }
    }

    /// A message from the base station (already decoded and validated), received at `now` on
    /// the robot's clock.
    pub fn handle(&mut self, message: Incoming, now: Nanos, hw: &mut dyn RobotHardware) {
        match message {
            Incoming::Heartbeat => {
                if let Some(t) = self.last_heartbeat
                    && now - t > Nanos::from_secs_f64(self.config.link_timeout_s)
                {
                    // The link is back after a loss. The base station may have restarted (its
                    // path numbers start again), and the path held is stale anyway: drop it
                    // and wait for the next one.
                    info!(
                        silent_s = (now - t).as_secs_f64(),
                        "link to the base station back; waiting for a fresh path"
                    );
                    self.path = None;
                }
                self.last_heartbeat = Some(now);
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
                    received: now,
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
                self.obey(Obeyed::Goal {
                    stamp_s: now.as_secs_f64(),
                    goal_id: goal.goal_id.0,
                    x_m: goal.x_m,
                    y_m: goal.y_m,
                });
                self.goal = Some(goal);
                self.apply(now, Event::NewGoal, hw);
            }
            Incoming::Stop(StopCommand { stop, reason }) => {
                if stop {
                    info!(%reason, "operator stop");
                    self.obey(Obeyed::Stop {
                        stamp_s: now.as_secs_f64(),
                        reason: reason.clone(),
                    });
                    self.operator_stop = Some(if reason.is_empty() {
                        "operator".into()
                    } else {
                        reason
                    });
                } else if self.operator_stop.take().is_some() {
                    info!("operator resume");
                    self.obey(Obeyed::Resume {
                        stamp_s: now.as_secs_f64(),
                    });
                    self.apply(now, Event::Resumed, hw);
                }
            }
            Incoming::Decision(decision) => {
                // Only a decision on the probe the robot waits for is acted on.
                if matches!(self.mission.state(), State::AwaitingDecision { probe, .. }
                    if probe.probe_id == decision.probe_id.0)
                {
                    self.obey(Obeyed::Decision {
                        stamp_s: now.as_secs_f64(),
                        probe_id: decision.probe_id.0,
                        approved: decision.approved,
                    });
                }
                self.apply(
                    now,
                    Event::Decision {
                        probe_id: decision.probe_id.0,
                        approved: decision.approved,
                        by: decision.decided_by,
                    },
                    hw,
                )
            }
            Incoming::Fence(f) => {
                info!(
                    keep_in = ?f.keep_in,
                    keep_out = f.keep_out.len(),
                    "fence from the base station"
                );
                self.obey(Obeyed::Fence {
                    stamp_s: now.as_secs_f64(),
                });
                self.set_fence(Fence {
                    keep_in: f.keep_in,
                    keep_out: f.keep_out,
                });
            }
            Incoming::Override(o) => {
                let traversable = o.verdict == Verdict::Traversable;
                if self.probing.override_region(o.region_id.0, traversable) {
                    info!(region = o.region_id.0, ?o.verdict, operator = %o.operator, "operator override");
                    self.obey(Obeyed::Override {
                        stamp_s: now.as_secs_f64(),
                        region_id: o.region_id.0,
                        traversable,
                    });
                    self.refresh_map();
                } else {
                    warn!(
                        region = o.region_id.0,
                        "override for a region this robot never probed: ignored"
                    );
                }
            }
        }
    }

    /// Rebuilds the probing layers, traversability and the motion constraints from the map.
    fn refresh_map(&mut self) {
        let terrain = self.perception.terrain().clone();
        let questionable = self.config.questionable_probability;
        self.probing
            .update(self.perception.map_mut(), &terrain, questionable);
        if let Err(e) = self.perception.update_traversability() {
            warn!(error = %e, "traversability update failed");
        }
        if self.config.probing {
            let c_max = self.perception.terrain().traversability.max_collapsibility;
            self.probing
                .apply_soft_prior(self.perception.map_mut(), c_max);
        }
        self.mark_outside_fence();
        self.refresh_constraints();
    }

    /// Ground outside the fence's keep-in is impassable in the local map too, so that the
    /// base station, whose map may reach past the field's edge, plans inside it.
    fn mark_outside_fence(&mut self) {
        let Some([lo, hi]) = self.fence.keep_in else {
            return;
        };
        let map = self.perception.map_mut();
        let Some(t) = map.layer_id(TRAVERSABILITY) else {
            return;
        };
        let g = *map.geometry();
        let first = g.position_of(terrain::grid_map::Index::new(0, 0));
        let last = g.position_of(terrain::grid_map::Index::new(g.width - 1, g.height - 1));
        if first.x >= lo[0] && first.y >= lo[1] && last.x <= hi[0] && last.y <= hi[1] {
            // The whole map lies inside (the common case, away from the field's edges).
            return;
        }
        for y in 0..g.height {
            for x in 0..g.width {
                let index = terrain::grid_map::Index::new(x, y);
                let p = g.position_of(index);
                if p.x < lo[0] || p.y < lo[1] || p.x > hi[0] || p.y > hi[1] {
                    map.set(t, index, 0.0);
                }
            }
        }
    }

    fn refresh_constraints(&mut self) {
        let probing = self.config.probing.then_some(&self.probing);
        self.constraints.rebuild(
            self.perception.map(),
            probing,
            &self.fence,
            &self.config.constraints,
        );
        self.constraints_seq += 1;
    }

    fn ground_z(&self, odom: &Odometry) -> f64 {
        odom.z_m - self.body.limits.body_height_m
    }

    /// Where the arm aims for a probe spot, in the body frame (the spot on the plane the feet
    /// stand on: see [`hardware::Body::ground_aim_in_body`]).
    fn aim_in_body(&self, odom: &Odometry, spot: Position) -> [f64; 3] {
        self.body
            .ground_aim_in_body(&odom.world_from_body(), [spot.x, spot.y])
    }

    /// One control step at `now` (the robot's clock).
    pub fn tick(&mut self, now: Nanos, hw: &mut dyn RobotHardware) {
        let odom = hw.odometry();
        self.last_odometry = odom;
        let pose = Pose2::new(odom.x_m, odom.y_m, odom.heading_rad);
        let dt_s = self
            .last_tick
            .map_or(0.05, |t| (now - t).as_secs_f64())
            .clamp(0.005, 0.2);
        self.last_tick = Some(now);
        self.driver.record_feet(pose);
        if let Some(frame) = hw.poll_frame() {
            // Where the body was when the frame was taken (the newest odometry when the
            // driver keeps none): a frame read a few ticks late, with the body pitching over a
            // step meanwhile, otherwise lands degrees off, metres of map away.
            let at = hw.odometry_at(frame.stamp_s).unwrap_or(odom);
            if at.stamp_s != odom.stamp_s {
                self.counters.frames_placed_in_past += 1;
            }
            let stats = self.perception.process(
                &frame,
                &at.world_from_body(),
                &self.mount,
                self.ground_z(&at),
            );
            self.counters.frames += 1;
            self.last_frame = Some(stats);
            self.refresh_map();
            let hard = self.constraints.hard_cells();
            if hard.abs_diff(self.hard_reference) > (self.hard_reference / 100).max(20) {
                self.hard_reference = hard;
                self.map_changed_at = now;
            }
        }
        self.poll_arm(now, hw);
        let facts = self.facts(now, &odom);
        self.apply(now, Event::Tick(facts), hw);
        let mut command = VelocityCommand::STOP;
        if self.mission.state().moves() {
            let report = self.drive(now, pose, &odom);
            self.apply(now, Event::Motion(report), hw);
            if self.mission.state().moves() {
                command = self.driver.command(pose, &self.constraints, dt_s);
                if let Some(b) = self.driver.last_block() {
                    // Replan at once: the map changed where the plan goes.
                    warn!(%b, "the shield stopped the robot; replanning");
                    self.next_replan = now;
                    self.driver.clear();
                }
            }
        } else if !matches!(self.mission.state(), State::Probing { .. }) {
            self.driver.clear();
        }
        hw.command_velocity(command);
        self.publish(now, &odom);
    }

    /// What the mission machine needs to know this tick.
    fn facts(&self, now: Nanos, odom: &Odometry) -> Facts {
        let hold = self.hold(now);
        let goal_reached = self
            .goal
            .as_ref()
            .is_some_and(|g| (g.x_m - odom.x_m).hypot(g.y_m - odom.y_m) <= g.tolerance_m);
        let path_m = self.path.as_ref().and_then(|p| match &p.update.plan {
            Plan::Planned { length_m, .. } => Some(*length_m),
            _ => None,
        });
        let path_ahead = self.path.as_ref().and_then(|p| match &p.update.plan {
            Plan::Planned { waypoints, .. } => {
                protocol::point_along(waypoints, [odom.x_m, odom.y_m], crate::mission::AHEAD_M)
            }
            _ => None,
        });
        Facts {
            hold,
            goal_reached,
            path_m,
            path_ahead,
            base_still: odom.is_still(),
            position: [odom.x_m, odom.y_m],
        }
    }

    /// Why the robot must not walk now, if it must not.
    fn hold(&self, now: Nanos) -> Option<Hold> {
        if let Some(who) = &self.operator_stop {
            return Some(Hold::OperatorStop(who.clone()));
        }
        match self.last_heartbeat {
            None => return Some(Hold::NoBase),
            Some(t) if now - t > Nanos::from_secs_f64(self.config.link_timeout_s) => {
                return Some(Hold::LinkLost {
                    silent_s: (now - t).as_secs_f64(),
                });
            }
            _ => {}
        }
        if self.goal.is_none() {
            return Some(Hold::NoGoal);
        }
        let Some(active) = &self.path else {
            return Some(Hold::WaitingForPath);
        };
        if let Plan::NoPath { reason } = &active.update.plan {
            return Some(Hold::NoPath(reason.clone()));
        }
        let age = now - active.received;
        if age > Nanos::from_secs_f64(self.config.path_max_age_s) {
            return Some(Hold::StalePath {
                age_s: age.as_secs_f64(),
            });
        }
        None
    }

    /// Feeds an event to the mission machine and carries out what it says.
    fn apply(&mut self, now: Nanos, event: Event, hw: &mut dyn RobotHardware) {
        let actions = self.mission.handle(now, event);
        for action in actions {
            self.act(now, action, hw);
        }
    }

    fn act(&mut self, now: Nanos, action: Action, hw: &mut dyn RobotHardware) {
        match action {
            Action::StatusNow => self.status_due.due_now(now),
            Action::RequestProbe(probe) => self.request_probe(now, probe),
            Action::StartArm(probe) => {
                let odom = hw.odometry();
                let target = self.aim_in_body(&odom, probe.target.spot);
                let started = hw
                    .geometry()
                    .joints_for_target(target)
                    .map_err(ArmError::from)
                    .and_then(|joints| hw.start_probe(joints));
                let event = match started {
                    Ok(()) => {
                        info!(probe = probe.probe_id, "probing");
                        Event::ArmStarted
                    }
                    Err(ArmError::BaseMoving) => Event::ArmRefused {
                        reason: "the base is moving".into(),
                        transient: true,
                    },
                    Err(e) => Event::ArmRefused {
                        reason: e.to_string(),
                        transient: false,
                    },
                };
                self.apply(now, event, hw);
            }
            Action::RecordVerdict(probe) => self.record_verdict(now, probe),
            Action::Deny { probe, why } => {
                info!(probe = probe.probe_id, region = probe.target.region_id, %why, "probe denied");
                self.counters.probes_denied += 1;
                self.record(probe.probe_id, &probe.target, RecordKind::Denied, 1.0);
            }
            Action::ReportUnreachable { target, why } => self.give_up_probe(now, target, why),
        }
    }

    /// Gives up on probing the ground at `target`: noted unreachable (suspect ground, avoided),
    /// counted, and reported to the base station with `why`.
    fn give_up_probe(&mut self, now: Nanos, target: ProbeTarget, why: String) {
        warn!(
            region = target.region_id,
            x = format!("{:.2}", target.spot.x),
            y = format!("{:.2}", target.spot.y),
            %why,
            "probing given up on this ground; it is avoided"
        );
        self.counters.probes_unreachable += 1;
        let region_id = self
            .region_for(&target)
            .map_or(target.region_id, |(id, _)| id);
        self.probing.note_unreachable(target.class, target.spot);
        self.refresh_map();
        self.outbox
            .push(Outgoing::ProbeUnreachable(protocol::ProbeUnreachable {
                region_id: RegionId(region_id),
                class: match target.class {
                    SemanticClass::Plants => protocol::SemanticClass::Plants,
                    SemanticClass::Water => protocol::SemanticClass::Water,
                },
                target_x_m: target.spot.x,
                target_y_m: target.spot.y,
                reason: why,
                stamp_s: now.as_secs_f64(),
            }));
    }

    /// The region a target speaks of now: by its id, else the one at its spot.
    fn region_for(&self, target: &ProbeTarget) -> Option<(u64, Region)> {
        if let Some(r) = self.probing.region(target.region_id) {
            return Some((target.region_id, r.clone()));
        }
        let index = self.perception.map().geometry().index_of(target.spot)?;
        let id = self.probing.region_at(index)?;
        self.probing.region(id).map(|r| (id, r.clone()))
    }

    fn record(&mut self, probe_id: u64, target: &ProbeTarget, kind: RecordKind, c: f64) {
        let odom = self.last_odometry;
        let pose = Pose2::new(odom.x_m, odom.y_m, odom.heading_rad);
        let verdict = RegionVerdict {
            probe_id,
            region_id: target.region_id,
            kind,
            spot: target.spot,
            collapsibility: c,
            from: Some(Position::new(pose.x_m, pose.y_m)),
        };
        let recorded = match self.region_for(target) {
            Some((region_id, _)) => self.probing.record(
                self.perception.map(),
                self.perception.terrain(),
                RegionVerdict {
                    region_id,
                    ..verdict
                },
            ),
            None => false,
        };
        if !recorded {
            warn!(
                region = target.region_id,
                "the probed ground is gone from the map; nothing to record"
            );
        }
        self.refresh_map();
    }

    /// Where the probe's tip stopped, and what that says of its verdict
    /// ([`crate::probing::judge_touch`]): from the arm's reported travel along its line, the
    /// odometry (the robot stands still while it probes), and for water the surface the camera
    /// saw around the aim.
    fn judge_touch(&self, reading: &ProbeReading, target: &ProbeTarget) -> Touch {
        let tip = reading
            .tip_travel_m
            .filter(|t| t.is_finite() && *t > 0.0)
            .map(|travel| {
                let tip = self.body.arm.tip_in_body(reading.joints, travel);
                self.last_odometry.world_from_body().transform_point(tip)
            });
        let map = self.perception.map();
        let surface_z = map.layer_id(terrain::elevation::ELEVATION).and_then(|id| {
            let (sum, n) = map
                .geometry()
                .circle_indices(target.spot, 0.15)
                .filter_map(|i| map.get(id, i))
                .filter(|z| z.is_finite())
                .fold((0.0, 0), |(s, n), z| (s + f64::from(z), n + 1));
            (n > 0).then(|| sum / n as f64)
        });
        judge_touch(
            target.spot,
            target.class,
            tip,
            surface_z,
            self.body.limits.max_wade_depth_m,
        )
    }

    /// Whether a target still speaks of questionable ground (the region is still on the map).
    fn target_alive(&self, target: &ProbeTarget) -> bool {
        self.region_for(target).is_some()
    }

    fn request_probe(&mut self, now: Nanos, probe: Probe) {
        let region = self.region_for(&probe.target);
        let (region_id, area_m2, bbox, outline) = match &region {
            Some((id, r)) => (
                *id,
                r.area_m2,
                BoundingBox {
                    min_x_m: r.bbox_min.x,
                    min_y_m: r.bbox_min.y,
                    max_x_m: r.bbox_max.x,
                    max_y_m: r.bbox_max.y,
                },
                r.outline
                    .iter()
                    .take(protocol::validate::MAX_OUTLINE_VERTICES)
                    .map(|p| [p.x, p.y])
                    .collect(),
            ),
            None => {
                let s = probe.target.spot;
                (
                    probe.target.region_id,
                    0.0,
                    BoundingBox {
                        min_x_m: s.x,
                        min_y_m: s.y,
                        max_x_m: s.x,
                        max_y_m: s.y,
                    },
                    Vec::new(),
                )
            }
        };
        self.counters.probes_requested += 1;
        let class = match probe.target.class {
            SemanticClass::Plants => protocol::SemanticClass::Plants,
            SemanticClass::Water => protocol::SemanticClass::Water,
        };
        info!(
            probe = probe.probe_id,
            region = region_id,
            class = probe.target.class.name(),
            area_m2 = format!("{area_m2:.2}"),
            x = format!("{:.2}", probe.target.spot.x),
            y = format!("{:.2}", probe.target.spot.y),
            "at a pose that reaches unprobed ground: requesting a probe"
        );
        self.outbox.push(Outgoing::ProbeRequest(ProbeRequest {
            probe_id: ProbeId(probe.probe_id),
            region_id: RegionId(region_id),
            class,
            area_m2,
            target_x_m: probe.target.spot.x,
            target_y_m: probe.target.spot.y,
            bbox,
            outline_m: outline,
            stamp_s: now.as_secs_f64(),
        }));
    }

    fn poll_arm(&mut self, now: Nanos, hw: &mut dyn RobotHardware) {
        let State::Probing {
            probe,
            started: Some(_),
        } = *self.mission.state()
        else {
            return;
        };
        match hw.poll() {
            ProbeStatus::Done(reading) => {
                let cfg = &self.perception.terrain().collapsibility;
                match evaluate_probe(&reading.force_samples_n, reading.sample_rate_hz, cfg) {
                    Ok(mut verdict) => {
                        let c_max = self.perception.terrain().traversability.max_collapsibility;
                        let touch = self.judge_touch(&reading, &probe.target);
                        if verdict.collapsibility <= c_max
                            && let Some(why) = &touch.disqualified
                        {
                            warn!(probe = probe.probe_id, "{why}: the ground does not hold");
                            verdict.collapsibility = 1.0;
                        }
                        let event = Event::ArmDone {
                            collapsibility: verdict.collapsibility,
                            traversable: verdict.collapsibility <= c_max,
                        };
                        self.reading = Some((reading, verdict, touch));
                        self.apply(now, event, hw);
                    }
                    Err(e) => {
                        self.apply(now, Event::ArmFailed(format!("no usable force: {e}")), hw)
                    }
                }
            }
            ProbeStatus::Idle => self.apply(
                now,
                Event::ArmFailed("the arm went idle without a reading".into()),
                hw,
            ),
            ProbeStatus::Probing { .. } => {}
        }
    }

    fn record_verdict(&mut self, now: Nanos, probe: Probe) {
        let Some((reading, verdict, touch)) = self.reading.take() else {
            warn!(probe = probe.probe_id, "no reading to record");
            return;
        };
        let c_max = self.perception.terrain().traversability.max_collapsibility;
        let traversable = verdict.collapsibility <= c_max;
        info!(
            probe = probe.probe_id,
            region = probe.target.region_id,
            f_ext_n = format!("{:.1}", verdict.f_ext_n),
            collapsibility = format!("{:.2}", verdict.collapsibility),
            traversable,
            "probe result"
        );
        let region_id = self
            .region_for(&probe.target)
            .map_or(probe.target.region_id, |(id, _)| id);
        // The verdict speaks from the aim, not from where the tip stopped (`judge_touch`'s
        // spot, logged): discs centred on the touch sit up to 0.15 m farther into the patch,
        // and in a seeded sweep of the two ford scenarios (seeds 1-8) they fell as often or
        // more (5 of 16 runs against 4), reaching farther over hidden edges.
        let touched = touch.spot;
        if touched.distance_to(probe.target.spot) > 0.01 {
            debug!(
                probe = probe.probe_id,
                aimed = format!("({:.2}, {:.2})", probe.target.spot.x, probe.target.spot.y),
                touched = format!("({:.2}, {:.2})", touched.x, touched.y),
                "the tip touched off its aim"
            );
        }
        self.record(
            probe.probe_id,
            &probe.target,
            RecordKind::Probed,
            verdict.collapsibility,
        );
        self.counters.probes_completed += 1;
        self.outbox.push(Outgoing::ProbeResult(ProbeResult {
            probe_id: ProbeId(probe.probe_id),
            region_id: RegionId(region_id),
            target_x_m: probe.target.spot.x,
            target_y_m: probe.target.spot.y,
            stamp_s: now.as_secs_f64(),
            sample_rate_hz: reading.sample_rate_hz,
            force_samples_n: reading.force_samples_n,
            f_ext_n: verdict.f_ext_n,
            f_hard_n: verdict.f_hard_n,
            collapsibility: verdict.collapsibility,
            verdict: if traversable {
                Verdict::Traversable
            } else {
                Verdict::Impassable
            },
        }));
    }

    /// The motion layer in a moving state: plans when it must, reports what it found.
    fn drive(&mut self, now: Nanos, pose: Pose2, odom: &Odometry) -> MotionReport {
        match *self.mission.state() {
            State::Following { .. } => self.drive_following(now, pose, odom),
            State::ToProbePose { target, .. } => self.drive_to_probe(now, pose, odom, target),
            _ => MotionReport::Moving,
        }
    }

    /// Whether the active plan must be replaced now.
    fn must_replan(&mut self, now: Nanos, pose: Pose2, aim: &Aim, fresh_field: bool) -> bool {
        if self.driver.plan().is_none() {
            // The last search found nothing: search again after the replanning period (a search
            // that fails costs its whole budget).
            return now >= self.next_replan;
        }
        let same_aim = self.driver.executing(aim);
        if !same_aim || self.driver.off_plan(pose) {
            return true;
        }
        if fresh_field && !self.driver.still_valid(&self.constraints) {
            return true;
        }
        if now < self.next_replan {
            return false;
        }
        // Done: plan again from here. A plan that reaches a level of the guidance (not the goal
        // or a probe pose) is extended before it ends, so that the robot walks on without
        // stopping at each plan's end. A plan that falls short of its aim is walked to its end
        // first: replanning it halfway lets two such plans take turns, and the robot rock.
        let extend = matches!(aim, Aim::Guidance { goal: None, .. })
            && self.driver.complete()
            && self.driver.remaining_s() < 1.0;
        self.driver.finished() || extend
    }

    /// The field's cells are the centres the body can take at some heading: farther from every
    /// hard cell's centre than its half-width with the planner's margin and half a cell, less
    /// the half-diagonal by which a centre can lie off its cell's centre.
    fn field_clearance_m(&self) -> f64 {
        let res = self.constraints.geometry().resolution_m;
        self.body.half_width_m() + self.config.local_planner.margin_m + res / 2.0
            - res * std::f64::consts::FRAC_1_SQRT_2
    }

    fn replan(&mut self, now: Nanos, pose: Pose2, aim: Aim) -> Planned {
        let planned = self
            .driver
            .replan(&self.constraints, &self.field, pose, aim);
        self.failed_searches = if planned == Planned::Nothing {
            self.failed_searches.saturating_add(1)
        } else {
            0
        };
        let wait = REPLAN_PERIOD.0 << self.failed_searches.saturating_sub(1).min(8);
        self.next_replan = now + Nanos(wait.min(MAX_FAILED_REPLAN_PERIOD.0));
        debug!(
            t = format!("{:.2}", now.as_secs_f64()),
            x = format!("{:.2}", pose.x_m),
            y = format!("{:.2}", pose.y_m),
            heading = format!("{:.2}", pose.heading_rad),
            ?aim,
            ?planned,
            h_start = self.field.at(pose.x_m, pose.y_m),
            expansions = self.driver.plan().map_or(0, |p| p.expansions),
            segments = ?self.driver.plan().map(|p| p.segments.iter().map(|s| (s.cmd.forward_mps, s.cmd.yaw_rate_radps, s.duration_s)).collect::<Vec<_>>()),
            "local plan"
        );
        if planned == Planned::Nothing && tracing::enabled!(tracing::Level::DEBUG) {
            let refusals = self.driver.refusals(&self.constraints, pose);
            let search = self.driver.last_search();
            let dead_end = search
                .last_pose
                .filter(|p| *p != pose)
                .map(|p| self.driver.refusals(&self.constraints, p));
            // Around the robot: F a foot (X on a cell that refuses one), t a trodden cell
            // that refuses a foot, : a trodden free cell, b the body over a hard cell.
            let g = *self.constraints.geometry();
            let feet: Vec<[i64; 2]> = self
                .body
                .feet_at(pose)
                .iter()
                .map(|f| g.lattice_cell(Position::new(f[0], f[1])))
                .collect();
            let body_box = self.body.box_at(pose, 0.0);
            let trail = self.driver.trail();
            let around = self
                .constraints
                .picture([pose.x_m, pose.y_m], 1.0, |cell, flags| {
                    let centre = g.lattice_centre(cell);
                    if feet.contains(&cell) {
                        Some(if flags == 0 { 'F' } else { 'X' })
                    } else if trail.contains(cell) {
                        Some(if flags == 0 { ':' } else { 't' })
                    } else if flags & reason::BOX != 0 && body_box.overlaps_square(centre, 0.0) {
                        Some('b')
                    } else {
                        None
                    }
                });
            debug!(
                ?refusals,
                ?search,
                ?dead_end,
                "no plan leaves the pose\n{around}"
            );
        }
        planned
    }

    fn drive_following(&mut self, now: Nanos, pose: Pose2, odom: &Odometry) -> MotionReport {
        let Some(active) = &self.path else {
            return MotionReport::Blocked("no path".into());
        };
        let Plan::Planned { waypoints, .. } = &active.update.plan else {
            return MotionReport::Blocked("no path".into());
        };
        let path_seq = active.update.seq;
        // The guidance: the path sampled from the robot on, inside the local map.
        if self
            .guidance
            .as_ref()
            .is_none_or(|g| g.path_seq != path_seq)
            || self.field_for.is_none()
        {
            let g = *self.constraints.geometry();
            let mut samples = sample_path(waypoints, [pose.x_m, pose.y_m], 0.05);
            if let Some(k) = samples
                .iter()
                .position(|s| !g.is_inside(Position::new(s.point[0], s.point[1])))
            {
                samples.truncate(k);
            }
            self.guidance = Some(Guidance { path_seq, samples });
        }
        let key = FieldKey::Guidance {
            path_seq,
            constraints: self.constraints_seq,
        };
        let fresh_field = self.field_for != Some(key);
        if fresh_field {
            let samples = &self.guidance.as_ref().expect("guidance set above").samples;
            guidance_seeds(&self.constraints, samples, &mut self.seeds);
            let r = self.field_clearance_m();
            self.field.build(&self.constraints, &self.seeds, r);
            self.field_for = Some(key);
        }
        let samples = self
            .guidance
            .as_ref()
            .map(|g| g.samples.clone())
            .unwrap_or_default();
        let samples = &samples;
        let horizon = self.config.local_planner.horizon_m;
        if samples.is_empty() {
            return MotionReport::Blocked("the path leaves the local map".into());
        }
        // The aim: the goal when the guidance says it is near, else `horizon` metres of
        // cost-to-go ahead of where the robot stands. The field routes around what the local
        // map knows, to any part of the path inside the map: a stretch of the path that the
        // local map shows blocked (ground the base station has not seen yet, say) is bypassed
        // to the path beyond it, if there is a way.
        let h_here = self.cost_to_go_here(pose);
        if !h_here.is_finite() {
            return MotionReport::Blocked(self.blocked_reason(samples, horizon));
        }
        let goal = self.goal.as_ref().map(|g| ([g.x_m, g.y_m], g.tolerance_m));
        let aim = match goal {
            Some((point, tolerance))
                if self.field.at(point[0], point[1]).is_finite()
                    && f64::from(h_here) <= horizon * 1.5 =>
            {
                Aim::Guidance {
                    level: 0.0,
                    goal: Some((point, tolerance * 0.6)),
                }
            }
            _ => Aim::Guidance {
                level: (h_here - horizon as f32).max(0.0),
                goal: None,
            },
        };
        let aim = match (self.driver.aim(), aim) {
            // The same aim, nudged by a replanned path, and still well ahead: keep the plan (no
            // dithering).
            (
                Some(Aim::Guidance {
                    level: old,
                    goal: None,
                }),
                Aim::Guidance { level, goal: None },
            ) if (old - level).abs() < 0.5 && old < h_here - 0.5 => Aim::Guidance {
                level: old,
                goal: None,
            },
            (_, aim) => aim,
        };
        let mut planned = None;
        if self.must_replan(now, pose, &aim, fresh_field) {
            planned = Some(self.replan(now, pose, aim));
        }
        if self.config.probing
            && let Some(planned) = &planned
        {
            let progress = match aim {
                Aim::Guidance { level, .. } => f64::from((h_here - level).max(0.0)),
                Aim::Probe { .. } => 0.0,
            };
            let allowance =
                progress * self.config.driver.detour_factor + self.config.driver.detour_extra_m;
            let cheap =
                matches!(planned, Planned::Complete { cost } if f64::from(*cost) <= allowance);
            if !cheap {
                // Where would the robot go if unprobed ground held? It probes where that way
                // first touches such ground (else where the base station's path does).
                let need = self.relaxed_need(pose, samples, horizon).or_else(|| {
                    let radius = self.body.half_width_m() + self.config.local_planner.margin_m;
                    first_unprobed_on_path(&self.constraints, samples, radius, horizon).map(
                        |(at, contact)| {
                            let ahead = samples
                                .iter()
                                .find(|s| s.s_m >= at.s_m + 0.1)
                                .or(samples.last())
                                .map_or(at.point, |s| s.point);
                            let heading = (ahead[1] - at.point[1]).atan2(ahead[0] - at.point[0]);
                            let depth = self.config.probe_depth_m;
                            let near = Position::new(
                                contact.x + depth * heading.cos(),
                                contact.y + depth * heading.sin(),
                            );
                            Need {
                                contact,
                                near,
                                foothold: self.constraints.flags_at(contact.x, contact.y)
                                    & reason::FOOTHOLD
                                    != 0,
                            }
                        },
                    )
                });
                match need.map(|need| (need.contact, self.probe_target(need))) {
                    Some((_, Some(target))) => {
                        self.driver.clear();
                        return MotionReport::NeedProbe(target);
                    }
                    Some((contact, None))
                        if let Some(target) = self.target_from_here(pose, odom, contact) =>
                    {
                        // No spot near the need is left, but the arm reaches unprobed ground
                        // of that patch from where the robot stands: the nearest such spot
                        // widens what the robot may stand on toward the need (standing in a
                        // ford between probed discs, every motion refused, it waited there).
                        self.driver.clear();
                        return MotionReport::NeedProbe(target);
                    }
                    Some((contact, None)) => {
                        // Unprobed ground on the way that no spot left can speak for (each
                        // near it is probed already, or none is reachable): it is given up
                        // on like an unreachable spot, reported, and avoided.
                        let index = self.perception.map().geometry().index_of(contact);
                        let class = index
                            .and_then(|i| self.probing.component_at(i))
                            .map(|(c, _)| c);
                        let again = self.probing.given_up_near(contact);
                        if let Some(class) = class.filter(|_| !again) {
                            let target = ProbeTarget {
                                region_id: index
                                    .and_then(|i| self.probing.region_at(i))
                                    .unwrap_or(0),
                                class,
                                spot: contact,
                            };
                            self.give_up_probe(
                                now,
                                target,
                                "no probe spot is left for this ground: every spot near it \
                                 is probed already or out of reach"
                                    .into(),
                            );
                            self.driver.clear();
                            return MotionReport::Blocked(
                                "unprobed ground that no probe can \
                                 speak for; avoiding it"
                                    .into(),
                            );
                        }
                        debug!(
                            x = format!("{:.2}", contact.x),
                            y = format!("{:.2}", contact.y),
                            given_up_before = again,
                            "no probe can meet the need on the way"
                        );
                    }
                    None => debug!("no unprobed ground on the way"),
                }
            }
        }
        if self.driver.plan().is_none() {
            return MotionReport::Blocked(self.blocked_reason(samples, horizon));
        }
        MotionReport::Moving
    }

    /// The guidance's cost-to-go where the robot stands: at its cell, or (a robot standing
    /// nearer hard ground than the field's cells allow, beside a patch it just probed) the least
    /// of the cells within its inscribed radius.
    fn cost_to_go_here(&self, pose: Pose2) -> f32 {
        let here = self.field.at(pose.x_m, pose.y_m);
        if here.is_finite() {
            return here;
        }
        let g = self.constraints.geometry();
        g.circle_indices(
            Position::new(pose.x_m, pose.y_m),
            self.body.inscribed_radius_m() + g.resolution_m,
        )
        .map(|i| self.field.at_cell(g.linear(i)))
        .fold(f32::INFINITY, f32::min)
    }

    /// Where the robot would go if unprobed questionable ground held: a plan on the relaxed
    /// constraints (that ground walkable, at a price), and the first unprobed cell the body
    /// would touch along it, with where on the way a probe would speak for most of it.
    fn relaxed_need(&mut self, pose: Pose2, samples: &[PathSample], horizon: f64) -> Option<Need> {
        if self.relaxed_seq != self.constraints_seq {
            self.relaxed.rebuild_relaxed(
                self.perception.map(),
                &self.probing,
                &self.fence,
                &self.config.constraints,
                RELAXED_UNPROBED_COST,
            );
            guidance_seeds(&self.relaxed, samples, &mut self.seeds);
            let r = self.field_clearance_m();
            self.relaxed_field.build(&self.relaxed, &self.seeds, r);
            self.relaxed_seq = self.constraints_seq;
        }
        let h = self.relaxed_field.at(pose.x_m, pose.y_m);
        if !h.is_finite() {
            return None;
        }
        let aim = match self.goal.as_ref() {
            Some(g)
                if self.relaxed_field.at(g.x_m, g.y_m).is_finite()
                    && f64::from(h) <= horizon * 1.5 =>
            {
                Aim::Guidance {
                    level: 0.0,
                    goal: Some(([g.x_m, g.y_m], g.tolerance_m * 0.6)),
                }
            }
            _ => Aim::Guidance {
                level: (h - horizon as f32).max(0.0),
                goal: None,
            },
        };
        let plan = self
            .driver
            .plan_on(&self.relaxed, &self.relaxed_field, pose, aim)?;
        let (at, touches) =
            self.driver
                .first_touch(&self.constraints, &plan, self.config.shield.sweep())?;
        let g = self.constraints.geometry();
        let centre = |t: &crate::motion::constraints::Touch| {
            let [x, y] = g.lattice_centre(t.cell);
            Position::new(x, y)
        };
        let here = Position::new(at.x_m, at.y_m);
        // A foot on unprobed ground the body may reach over: the probe goes on the foot's
        // track, just ahead of it, wherever in the patch that is.
        let foothold = touches
            .iter()
            .find(|t| t.reasons & reason::FOOTHOLD != 0)
            .map(centre);
        if let Some(foot) = foothold {
            let depth = self.config.foothold_ahead_m;
            return Some(Need {
                contact: foot,
                near: Position::new(
                    foot.x + depth * at.heading_rad.cos(),
                    foot.y + depth * at.heading_rad.sin(),
                ),
                foothold: true,
            });
        }
        // The unprobed cell touched nearest the body; a touch of the hazard margin alone means
        // the unprobed ground next to it.
        let touched = touches
            .iter()
            .filter(|t| t.reasons & (reason::UNPROBED | reason::FOOTHOLD) != 0)
            .map(centre)
            .min_by(|a, b| a.distance_to(here).total_cmp(&b.distance_to(here)))
            .or_else(|| {
                touches
                    .iter()
                    .filter(|t| t.reasons & reason::NEAR_HAZARD != 0)
                    .flat_map(|t| {
                        g.circle_indices(
                            centre(t),
                            self.config.constraints.hazard_margin_m + g.resolution_m,
                        )
                    })
                    .filter(|&i| self.constraints.flags(i) & reason::UNPROBED != 0)
                    .map(|i| g.position_of(i))
                    .min_by(|a, b| a.distance_to(here).total_cmp(&b.distance_to(here)))
            })?;
        // The spot to aim for: `probe_depth_m` past the touch along the motion there.
        let depth = self.config.probe_depth_m;
        let near = Position::new(
            touched.x + depth * at.heading_rad.cos(),
            touched.y + depth * at.heading_rad.sin(),
        );
        Some(Need {
            contact: touched,
            near,
            foothold: false,
        })
    }

    /// The target for probing the region at `contact` (where the robot's way first meets it):
    /// the region's cell nearest `near` (a little past the contact, on the way), so that the
    /// verdict covers as much of the way as it can.
    fn probe_target(&mut self, need: Need) -> Option<ProbeTarget> {
        let Need {
            contact,
            near,
            foothold,
        } = need;
        let index = self.perception.map().geometry().index_of(contact)?;
        let region_id = self.probing.region_at(index)?;
        // A foothold is probed where the foot will stand, not in the patch's interior, and
        // nearer a spot probed already than another probe would be: the ground it asks for lies
        // just past such a spot's verdict, and a probe half a verdict's radius from it covers
        // ground no verdict covers (at least a verdict's radius away from every spot, a foothold
        // beside two or three held probes had no spot left, and the robot waited beside it).
        let r = self.probing.config().verdict_radius_m;
        let (inset, mut spread, separation) = if foothold {
            (0.0, FOOTHOLD_SPOT_SPREAD_M, r / 2.0)
        } else {
            (self.config.probe_inset_m, PROBE_SPOT_SPREAD_M, r)
        };
        // With feet only between touches, a foothold is probed where a touch that holds would
        // let the foot furthest along its way (a corner of a triangle with touches taken
        // already), that spot and no other.
        let mut near = near;
        if foothold && let Some(best) = self.foothold_spot(index, contact, near, separation) {
            near = best;
            spread = self.perception.map().geometry().resolution_m;
        }
        let spot = self.choose_spot(index, near, inset, separation, &|p| {
            p.distance_to(near) <= spread
        })?;
        self.probe_near = Some(near);
        self.probe_spread = SpotSpread {
            inset_m: inset,
            spread_m: spread,
            separation_m: separation,
        };
        let class = self.probing.region(region_id)?.class;
        Some(ProbeTarget {
            region_id,
            class,
            spot,
        })
    }

    /// With feet only between touches: the spot of the patch at `index` (within
    /// `foothold_track_m` of `near`, at least `separation_m` from every spot tried) whose
    /// touch, if it held, would open the most of the foot's track (from `foot` toward `near`
    /// and `foothold_track_m` on), the one nearest `near` among equals; None when no spot
    /// opens any of it (the first touches of a patch: the spot nearest `near` then).
    fn foothold_spot(
        &self,
        index: terrain::grid_map::Index,
        foot: Position,
        near: Position,
        separation_m: f64,
    ) -> Option<Position> {
        if self.probing.config().between_touches_m <= 0.0 {
            return None;
        }
        let (class, cells) = self.probing.component_at(index)?;
        let map = self.perception.map();
        let res = map.geometry().resolution_m;
        let (dx, dy) = (near.x - foot.x, near.y - foot.y);
        let len = dx.hypot(dy).max(1e-9);
        let track_m = self.config.foothold_track_m;
        let steps = (track_m / res).ceil() as usize;
        let track: Vec<Position> = (0..=steps)
            .map(|k| {
                let t = k as f64 * res;
                Position::new(foot.x + t * dx / len, foot.y + t * dy / len)
            })
            .collect();
        let c_max = self.perception.terrain().traversability.max_collapsibility;
        let exclude = self.excluded_spots();
        let candidates = crate::probing::probe_candidates(
            class,
            &cells,
            map,
            near,
            0.0,
            &exclude,
            separation_m,
            track_m,
        );
        let mut best: Option<(usize, Position)> = None;
        for p in candidates {
            let gain = self.probing.between_gain(class, p, &track, c_max, res);
            if gain > 0 && best.is_none_or(|(g, _)| gain > g) {
                best = Some((gain, p));
            }
        }
        best.map(|(_, p)| p)
    }

    /// A probe spot in the patch around `index`, nearest `near` (see `choose_probe_spot`).
    /// Spots no probe is asked for again: those probed already (the same ground would answer
    /// the same: a need that such a probe did not meet is not met by asking again, so every
    /// spot is probed at most once), and those no safe pose reaches.
    fn excluded_spots(&self) -> Vec<Position> {
        self.probing
            .records()
            .iter()
            .map(|r| r.spot)
            .chain(self.probing.unreachable())
            .collect()
    }

    fn choose_spot(
        &self,
        index: terrain::grid_map::Index,
        near: Position,
        inset_m: f64,
        separation_m: f64,
        reachable: &dyn Fn(Position) -> bool,
    ) -> Option<Position> {
        let (class, cells) = self.probing.component_at(index)?;
        let exclude = self.excluded_spots();
        choose_probe_spot(
            class,
            &cells,
            self.perception.map(),
            near,
            inset_m,
            &exclude,
            separation_m,
            reachable,
        )
    }

    fn blocked_reason(&self, samples: &[PathSample], horizon: f64) -> String {
        let hit = samples
            .iter()
            .take_while(|s| s.s_m <= horizon)
            .find_map(|s| {
                let f = self.constraints.flags_at(s.point[0], s.point[1]);
                (f != 0).then_some((s.point, f))
            });
        match hit {
            Some((p, f)) => format!(
                "blocked: {} on the path at ({:.2}, {:.2}); waiting for a path around it",
                reason::describe(f),
                p[0],
                p[1]
            ),
            None => "blocked: no safe motion toward the path; waiting for a new path".into(),
        }
    }

    fn drive_to_probe(
        &mut self,
        now: Nanos,
        pose: Pose2,
        odom: &Odometry,
        target: ProbeTarget,
    ) -> MotionReport {
        if !self.target_alive(&target) {
            // The region changed under the spot (more of it came into view, or its evidence
            // fell): the path decides anew what to probe.
            self.driver.clear();
            return MotionReport::Gone;
        }
        let spot = [target.spot.x, target.spot.y];
        let aim = Aim::Probe { spot };
        let g = *self.constraints.geometry();
        let key = FieldKey::Probe {
            spot: g.lattice_cell(target.spot),
            constraints: self.constraints_seq,
        };
        let fresh_field = self.field_for != Some(key);
        let near = self.probe_near.unwrap_or(target.spot);
        if fresh_field {
            // The field is rebuilt whenever the constraints change (5 Hz): only a new spot
            // starts the count of misses anew.
            if self.arrival_misses.0 != g.lattice_cell(target.spot) {
                self.arrival_misses = (g.lattice_cell(target.spot), 0);
            }
            // Where to stand is chosen with what to probe: any spot of the patch near the
            // chosen one will do, and the search takes the cheapest pose that reaches one.
            self.probe_spots = self.spot_candidates(&target, near);
            let spots: Vec<[f64; 2]> = self.probe_spots.iter().map(|p| [p.x, p.y]).collect();
            self.driver.set_probe_spots(&spots);
            let margin = self.config.local_planner.arm_margin_m + 0.05;
            self.seeds.clear();
            let mut seeds = Vec::new();
            for s in spots.iter().chain(std::iter::once(&spot)) {
                probe_seeds(&self.constraints, &self.body, *s, margin, &mut seeds);
                self.seeds.extend_from_slice(&seeds);
            }
            let r = self.field_clearance_m();
            self.field.build(&self.constraints, &self.seeds, r);
            self.field_for = Some(key);
        }
        // Arrived: the plan is done and the arm reaches a spot from where the robot stands; the
        // spot nearest to where the way needs the verdict, among those it reaches (the camera has
        // now seen the patch close up: a spot chosen from afar may lie on its rim).
        if self.driver.executing(&aim) && self.driver.complete() && self.driver.finished() {
            let arm = self.body.arm;
            let best = self
                .spot_candidates(&target, near)
                .into_iter()
                .chain(std::iter::once(target.spot))
                .find(|p| self.arm_reaches_from(pose, odom, *p));
            self.driver.clear();
            if let Some(spot) = best {
                self.arrival_misses.1 = 0;
                return MotionReport::Arrived(ProbeTarget { spot, ..target });
            }
            // The plan is done but the arm reaches no spot from where the robot stands (the legs
            // ended off the plan's end, or the body stands tilted and the joints do not reach
            // what reaches in the plane): plan again from here, and give the spot up when that
            // keeps happening, rather than wait there for ever.
            self.arrival_misses.1 += 1;
            if self.arrival_misses.1 >= MAX_ARRIVAL_MISSES {
                self.arrival_misses.1 = 0;
                let why = match arm.joints_for_target(self.aim_in_body(odom, target.spot)) {
                    Err(e) => e.to_string(),
                    Ok(_) => "the spot lies outside the arm's margins".into(),
                };
                return MotionReport::Unreachable(format!(
                    "the arm does not reach the ground within {:.1} m of ({:.2}, {:.2}) from \
                     the poses planned for it ({why})",
                    PROBE_SPOT_SPREAD_M, spot[0], spot[1]
                ));
            }
            self.next_replan = now;
        }
        if self.must_replan(now, pose, &aim, fresh_field) {
            let planned = self.replan(now, pose, aim);
            if !matches!(planned, Planned::Complete { .. }) {
                self.driver.clear();
                // No pose reaches the spot from here (a plan that falls short of every spot is
                // no way to one). A robot hemmed in by ground no probe spoke for (standing in
                // a ford, say, where no foot may move off the probed discs) probes what its arm
                // reaches from where it stands, the spot of the patch nearest the one it wants:
                // each such probe widens the ground it may stand on, and spots probed already
                // are not taken again, so this ends.
                if let Some(spot) = self.spot_reachable_from(
                    pose,
                    odom,
                    target.spot,
                    self.probe_spread.separation_m,
                ) {
                    debug!(
                        x = %format!("{:.2}", spot.x),
                        y = %format!("{:.2}", spot.y),
                        "no pose reaches the spot: probing the nearest ground the arm reaches from here"
                    );
                    return MotionReport::Arrived(ProbeTarget { spot, ..target });
                }
                // Nothing to probe from here either: the robot reports it and avoids that ground.
                return MotionReport::Unreachable(format!(
                    "no safe pose from which the arm reaches the ground within {:.1} m of \
                     ({:.2}, {:.2})",
                    PROBE_SPOT_SPREAD_M, spot[0], spot[1]
                ));
            }
        }
        MotionReport::Moving
    }

    /// Whether the arm reaches `p` on the ground from `pose` (joints and margins).
    fn arm_reaches_from(&self, pose: Pose2, odom: &Odometry, p: Position) -> bool {
        self.body
            .arm
            .joints_for_target(self.aim_in_body(odom, p))
            .is_ok()
            && self.body.arm_reaches(pose, [p.x, p.y], 0.02, 0.05)
    }

    /// A probe of the patch at `contact` from where the robot stands (see
    /// [`Agent::spot_reachable_from`]), with the spot as its own "near".
    fn target_from_here(
        &mut self,
        pose: Pose2,
        odom: &Odometry,
        contact: Position,
    ) -> Option<ProbeTarget> {
        let index = self.perception.map().geometry().index_of(contact)?;
        let region_id = self.probing.region_at(index)?;
        let class = self.probing.region(region_id)?.class;
        let separation = self.probing.config().verdict_radius_m / 2.0;
        let spot = self.spot_reachable_from(pose, odom, contact, separation)?;
        self.probe_near = Some(spot);
        self.probe_spread = SpotSpread {
            inset_m: 0.0,
            spread_m: FOOTHOLD_SPOT_SPREAD_M,
            separation_m: separation,
        };
        Some(ProbeTarget {
            region_id,
            class,
            spot,
        })
    }

    /// The unprobed spot of the patch at `at` that the arm reaches from `pose`, nearest `at`,
    /// at least `separation_m` from every spot tried.
    fn spot_reachable_from(
        &self,
        pose: Pose2,
        odom: &Odometry,
        at: Position,
        separation_m: f64,
    ) -> Option<Position> {
        let g = self.perception.map().geometry();
        let (class, cells) = g.index_of(at).and_then(|i| self.probing.component_at(i))?;
        let exclude = self.excluded_spots();
        let reach = self.body.arm.max_reach_m;
        let here = Position::new(pose.x_m, pose.y_m);
        crate::probing::probe_candidates(
            class,
            &cells,
            self.perception.map(),
            at,
            0.0,
            &exclude,
            separation_m,
            f64::INFINITY,
        )
        .into_iter()
        .filter(|p| p.distance_to(here) <= reach)
        .find(|p| self.arm_reaches_from(pose, odom, *p))
    }

    /// The spots of the target's patch within [`PROBE_SPOT_SPREAD_M`] of `near`, best first
    /// (every other cell each way: a spot a cell off makes no difference to the arm).
    fn spot_candidates(&self, target: &ProbeTarget, near: Position) -> Vec<Position> {
        let g = self.perception.map().geometry();
        let Some((class, cells)) = g
            .index_of(target.spot)
            .and_then(|i| self.probing.component_at(i))
        else {
            return Vec::new();
        };
        let exclude = self.excluded_spots();
        let res = g.resolution_m;
        crate::probing::probe_candidates(
            class,
            &cells,
            self.perception.map(),
            near,
            self.probe_spread.inset_m,
            &exclude,
            self.probe_spread.separation_m,
            self.probe_spread.spread_m,
        )
        .into_iter()
        .filter(|p| {
            let (x, y) = ((p.x / res).floor() as i64, (p.y / res).floor() as i64);
            x.rem_euclid(2) == 0 && y.rem_euclid(2) == 0
        })
        .take(120)
        .collect()
    }

    fn publish(&mut self, now: Nanos, odom: &Odometry) {
        let stamp_s = now.as_secs_f64();
        if self.pose_due.due(now) {
            self.pose_seq += 1;
            self.outbox.push(Outgoing::Pose(RobotPose {
                seq: self.pose_seq,
                stamp_s,
                x_m: odom.x_m,
                y_m: odom.y_m,
                z_m: odom.z_m,
                heading_rad: hardware::wrap_angle(odom.heading_rad),
                roll_rad: odom.roll_rad,
                pitch_rad: odom.pitch_rad,
                forward_speed_mps: odom.forward_speed_mps,
                yaw_rate_radps: odom.yaw_rate_radps,
            }));
        }
        if self.counters.frames > 0 && self.map_due.due(now) {
            self.map_seq += 1;
            self.counters.maps_published += 1;
            self.outbox.push(Outgoing::Map(self.map_stream.next(
                self.perception.map(),
                self.map_seq,
                stamp_s,
                odom,
            )));
        }
        if self.status_due.due(now) {
            self.outbox.push(Outgoing::Status(self.status(now)));
        }
    }

    pub fn status(&self, now: Nanos) -> RobotStatus {
        let state = self.mission.state();
        RobotStatus {
            stamp_s: now.as_secs_f64(),
            mode: state.wire(),
            reason: state.reason(),
            goal_id: self.goal.as_ref().map(|g| g.goal_id),
            goal_reached: self.goal_reached(),
            path_age_s: self.path.as_ref().map(|p| (now - p.received).as_secs_f64()),
            last_path_seq: self.path.as_ref().map(|p| p.update.seq),
            probes_completed: self.counters.probes_completed,
            maps_published: self.counters.maps_published,
            commands_obeyed: self.counters.commands_obeyed,
            commands_refused: self.counters.commands_refused,
        }
    }
}
