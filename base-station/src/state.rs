//! The base station's pure core: the global map, every robot's mission state, the probe queue,
//! the operator's overrides and log. Driven by plain method calls with the time passed in: the
//! robot's mission clock (its message stamps) for mission logic, so that a simulated run is
//! deterministic, and the wall clock ([`Instant`]) only for presence. No Zenoh, axum or tokio
//! here; every method returns the [`Outputs`] that the adapters deliver.
//!
//! Lockstep contract with the agent: every registered [`LocalMap`] is answered with a
//! [`PathUpdate`] whose `map_seq` is that map's `seq`; every [`ProbeRequest`] is answered with a
//! [`ProbeDecision`] as soon as the policy decides.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use protocol::{
    DecidedBy, Goal, GoalId, LocalMap, OperatorOverride, PathUpdate, Plan, ProbeDecision, ProbeId,
    ProbeRequest, ProbeResult, RegionId, RobotId, RobotMode, RobotPose, RobotStatus, StopCommand,
    Verdict,
};
use serde_json::{Value, json};
use terrain::grid_map::Position;

use crate::config::{BaseConfig, ConfigError, MAX_TIMEOUT_S, PolicyMode};
use crate::global_map::{CellRect, GlobalMap, MapRefused};
use crate::planning::{Impasse, RobotPlanner, changed_under_path};
use crate::saved::{self, SavedRobot};

/// A robot whose last sign of life is older than this shows as offline, even while its
/// liveliness token lingers (a crashed robot's token lives until the transport lease expires).
pub const SILENCE_OFFLINE: Duration = Duration::from_millis(1500);
/// Poses kept per robot for the console's trail.
pub const TRAIL_LEN: usize = 500;
/// Operator log entries kept.
pub const LOG_LEN: usize = 1000;
/// The most probe requests kept; the oldest decided ones go first.
pub const MAX_PROBES: usize = 4096;
/// Half the side of the box overridden around a probe whose request (and so region) is unknown.
const UNKNOWN_REGION_HALF_M: f64 = 0.5;
/// Where a robot that got stuck walking could not pass: a disc of this radius on its path...
pub const IMPASSE_RADIUS_M: f64 = 0.3;
/// ...at least this far along the path from where it stands (about a body length ahead, beyond
/// the ground under its own body), and no nearer to it than the disc's radius plus the
/// planner's footprint, so that the robot's own cell stays plannable.
pub const IMPASSE_AHEAD_M: f64 = 0.8;
/// A robot still stuck this long (its mission time) after a closure gets the next stretch of
/// its path closed.
pub const IMPASSE_REPEAT_S: f64 = 30.0;

/// A message to one robot.
#[derive(Clone, Debug, PartialEq)]
pub enum ToRobot {
    Path(PathUpdate),
    Goal(Goal),
    Stop(StopCommand),
    Decision(ProbeDecision),
    Override(OperatorOverride),
    Fence(protocol::Fence),
}

/// Something the console should hear about. `Robot` and `Map` are rendered when sent, so that
/// the adapter can coalesce them to their rate limits.
#[derive(Clone, Debug, PartialEq)]
pub enum ConsoleEvent {
    Robot(RobotId),
    Map { seq: u64, bbox: CellRect },
    Json(Value),
}

/// What one call produced, for the adapters to deliver.
#[derive(Debug, Default)]
pub struct Outputs {
    pub to_robots: Vec<(RobotId, ToRobot)>,
    pub console: Vec<ConsoleEvent>,
}

impl Outputs {
    fn robot(&mut self, id: &RobotId, message: ToRobot) {
        self.to_robots.push((id.clone(), message));
    }
}

/// An operator request that cannot be done; the API maps each kind to its status.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MissionError {
    /// 404.
    #[error("{0}")]
    NotFound(String),
    /// 409.
    #[error("{0}")]
    Conflict(String),
    /// 422.
    #[error("{0}")]
    Invalid(String),
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Policy {
    pub mode: PolicyMode,
    pub timeout_s: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProbeState {
    Pending,
    Approved,
    Denied,
    TimedOut,
}

impl ProbeState {
    fn name(self) -> &'static str {
        match self {
            ProbeState::Pending => "pending",
            ProbeState::Approved => "approved",
            ProbeState::Denied => "denied",
            ProbeState::TimedOut => "timed_out",
        }
    }
}

/// One probe, from request to result.
#[derive(Clone, Debug)]
pub struct ProbeEntry {
    pub robot: RobotId,
    pub probe_id: ProbeId,
    pub region_id: RegionId,
    pub request: Option<ProbeRequest>,
    pub state: ProbeState,
    /// Mission time at which an unanswered request is denied.
    pub deadline_s: Option<f64>,
    /// Wall-clock instant at which an unanswered request is denied: the same timeout, for a
    /// robot whose clock waits for the answer (a lockstep simulation).
    pub deadline_wall: Option<Instant>,
    pub result: Option<ProbeResult>,
    pub override_verdict: Option<Verdict>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct OverrideEntry {
    pub robot: RobotId,
    pub region_id: RegionId,
    pub probe_id: Option<ProbeId>,
    pub verdict: Verdict,
    pub time_s: f64,
    pub operator: String,
    pub cells: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct LogEvent {
    pub time_s: f64,
    pub level: &'static str,
    pub text: String,
}

/// The current plan, as shown.
#[derive(Clone, Debug, PartialEq)]
pub struct PathView {
    pub waypoints: Vec<[f64; 2]>,
    pub cost: f64,
    pub length_m: f64,
    pub seq: u64,
    /// Where the plan started (the robot's pose then) and the global map's `seq` it was made
    /// on: with the goal, what `base-station plan` needs to reproduce it from a saved map.
    pub start: [f64; 2],
    pub map_seq: u64,
}

/// One robot's state.
pub struct Robot {
    pub id: RobotId,
    /// The liveliness token is present.
    pub token: bool,
    pub online: bool,
    pub offline_reason: String,
    pub last_heard: Option<Instant>,
    pub status: Option<RobotStatus>,
    pub pose: Option<RobotPose>,
    pub trail: VecDeque<[f64; 2]>,
    pub goal: Option<Goal>,
    pub path: Option<PathView>,
    pub no_path: Option<String>,
    /// The current path crosses ground that nearby probes found collapsing (no way round it).
    pub through_likely_collapse: bool,
    /// Its path passes where only the narrow footprint fits (see `PlannedPath::narrow`).
    pub narrow_path: bool,
    pub stopped: bool,
    /// The newest mission time heard from this robot.
    pub time_s: f64,
    pub last_map_seq: Option<u64>,
    map_stamps: VecDeque<f64>,
    pub maps_registered: u64,
    pub maps_refused: u64,
    /// Maps older than the last fused one (reordered or repeated), dropped.
    pub maps_stale: u64,
    path_seq: u64,
    path_cells: Vec<usize>,
    planned_at_map_seq: u64,
    planner: RobotPlanner,
    /// When (mission time) the base station last closed where this robot, stuck, could not
    /// pass; `None` once it is not stuck.
    closed_at_s: Option<f64>,
}

impl Robot {
    /// The planner's work kept between plans (see `RobotPlanner::memory_stats`).
    pub fn planner_stats(&self) -> (u64, u64) {
        self.planner.memory_stats()
    }

    fn new(id: RobotId) -> Self {
        Self {
            id,
            token: false,
            online: false,
            offline_reason: "never seen".to_owned(),
            last_heard: None,
            status: None,
            pose: None,
            trail: VecDeque::new(),
            goal: None,
            path: None,
            no_path: None,
            through_likely_collapse: false,
            narrow_path: false,
            stopped: false,
            time_s: 0.0,
            last_map_seq: None,
            map_stamps: VecDeque::new(),
            maps_registered: 0,
            maps_refused: 0,
            maps_stale: 0,
            path_seq: 0,
            path_cells: Vec::new(),
            planned_at_map_seq: 0,
            planner: RobotPlanner::default(),
            closed_at_s: None,
        }
    }

    /// Maps per second over the last few maps, by their stamps.
    pub fn map_rate_hz(&self) -> Option<f64> {
        let (first, last) = (self.map_stamps.front()?, self.map_stamps.back()?);
        let span = last - first;
        (span > 0.0).then(|| (self.map_stamps.len() - 1) as f64 / span)
    }
}

/// Counts of network input that was dropped, by topic, and the latest reason.
#[derive(Clone, Debug, Default)]
pub struct Counters {
    pub bad_messages: BTreeMap<String, u64>,
    pub last_error: Option<String>,
    pub maps_refused: u64,
    /// Probe spots robots gave up on (no safe pose reaches them, or no spot left speaks for them).
    pub probes_unreachable: u64,
    last_warned: BTreeMap<String, Instant>,
}

pub struct Station {
    config: BaseConfig,
    map: GlobalMap,
    robots: BTreeMap<RobotId, Robot>,
    policy: Policy,
    probes: BTreeMap<(RobotId, ProbeId), ProbeEntry>,
    overrides: Vec<OverrideEntry>,
    log: VecDeque<LogEvent>,
    counters: Counters,
    next_goal_id: u64,
    /// The field's boundary, if the operator gave one (`keep_within`).
    bounds: Option<[[f64; 2]; 2]>,
}

/// Why a [`Station`] could not be made from a configuration.
#[derive(Debug, thiserror::Error)]
pub enum StationError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The `[map]` section validates but its grid cannot be laid out.
    #[error("the global map of the [map] section cannot be laid out")]
    Map(#[from] terrain::grid_map::GridMapError),
}

impl Station {
    pub fn new(config: BaseConfig) -> Result<Self, StationError> {
        config.validate()?;
        let fusion = config.map.fusion(&config.terrain);
        let mut map = GlobalMap::new(
            &config.map,
            fusion,
            config.terrain.traversability.max_collapsibility,
        )?;
        map.set_semantic_prior(crate::global_map::SemanticPrior::from_config(
            &config.terrain,
        ));
        Ok(Self {
            policy: Policy {
                mode: config.mission.approval,
                timeout_s: config.mission.timeout_s,
            },
            config,
            map,
            robots: BTreeMap::new(),
            probes: BTreeMap::new(),
            overrides: Vec::new(),
            log: VecDeque::new(),
            counters: Counters::default(),
            next_goal_id: 1,
            bounds: None,
        })
    }

    pub fn map(&self) -> &GlobalMap {
        &self.map
    }

    pub fn config(&self) -> &BaseConfig {
        &self.config
    }

    pub fn robot(&self, id: &RobotId) -> Option<&Robot> {
        self.robots.get(id)
    }

    pub fn robots(&self) -> impl Iterator<Item = &Robot> {
        self.robots.values()
    }

    pub fn policy(&self) -> Policy {
        self.policy
    }

    pub fn probes(&self) -> impl Iterator<Item = &ProbeEntry> {
        self.probes.values()
    }

    pub fn overrides(&self) -> &[OverrideEntry] {
        &self.overrides
    }

    pub fn log(&self) -> impl Iterator<Item = &LogEvent> {
        self.log.iter()
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The mission time: the newest stamp heard from any robot.
    pub fn time_s(&self) -> f64 {
        self.robots.values().map(|r| r.time_s).fold(0.0, f64::max)
    }

    fn event(&mut self, out: &mut Outputs, time_s: f64, level: &'static str, text: String) {
        // Mission time to the millisecond: stamps summed from 0.05 s steps print as
        // 0.25000000000000006 otherwise.
        let time = format_args!("{time_s:.3}");
        match level {
            "warn" | "error" => tracing::warn!(time_s = %time, "{text}"),
            _ => tracing::info!(time_s = %time, "{text}"),
        }
        let event = LogEvent {
            time_s,
            level,
            text,
        };
        out.console.push(ConsoleEvent::Json(event_json(&event)));
        if self.log.len() == LOG_LEN {
            self.log.pop_front();
        }
        self.log.push_back(event);
    }

    fn robot_entry(&mut self, id: &RobotId) -> &mut Robot {
        self.robots
            .entry(id.clone())
            .or_insert_with(|| Robot::new(id.clone()))
    }

    // ----- Presence (wall clock) -----

    /// The robot's liveliness token appeared (`true`) or vanished (`false`).
    pub fn on_presence(&mut self, id: &RobotId, alive: bool, now: Instant) -> Outputs {
        let robot = self.robot_entry(id);
        robot.token = alive;
        if alive {
            robot.last_heard = Some(now);
        }
        let mut out = Outputs::default();
        let reason = if alive {
            ""
        } else {
            "liveliness token gone (session closed)"
        };
        self.update_online(id, now, reason, &mut out);
        out
    }

    /// Marks robots that have gone silent as offline. Call a few times a second.
    pub fn tick(&mut self, now: Instant) -> Outputs {
        let mut out = Outputs::default();
        let ids: Vec<RobotId> = self.robots.keys().cloned().collect();
        for id in ids {
            self.update_online(&id, now, "", &mut out);
        }
        let due: Vec<_> = self
            .probes
            .iter()
            .filter(|(_, e)| {
                e.state == ProbeState::Pending && e.deadline_wall.is_some_and(|d| now >= d)
            })
            .map(|(k, _)| k.clone())
            .collect();
        for key in due {
            self.decide(&key, false, DecidedBy::Timeout, &mut out);
        }
        out
    }

    fn update_online(&mut self, id: &RobotId, now: Instant, why: &str, out: &mut Outputs) {
        let Some(robot) = self.robots.get_mut(id) else {
            return;
        };
        let silent_for = robot.last_heard.map(|t| now.saturating_duration_since(t));
        let fresh = silent_for.is_some_and(|d| d < SILENCE_OFFLINE);
        let online = robot.token && fresh;
        if online == robot.online {
            return;
        }
        robot.online = online;
        robot.offline_reason = if online {
            String::new()
        } else if !why.is_empty() {
            why.to_owned()
        } else if !robot.token {
            "no liveliness token".to_owned()
        } else {
            format!(
                "silent for {:.1} s",
                silent_for.unwrap_or_default().as_secs_f64()
            )
        };
        let time_s = robot.time_s;
        let text = if online {
            format!("robot {id} online")
        } else {
            format!("robot {id} offline: {}", robot.offline_reason)
        };
        out.console.push(ConsoleEvent::Robot(id.clone()));
        if online {
            // A restarted agent numbers its maps from 1 again.
            robot.last_map_seq = None;
            // A robot that rejoins (its agent restarted, or the link came back) gets its
            // mission again: the goal, and the operator's stop if one holds.
            if let Some(goal) = robot.goal.clone() {
                out.robot(id, ToRobot::Goal(goal));
            }
            if let Some(b) = self.bounds {
                out.robot(
                    id,
                    ToRobot::Fence(protocol::Fence {
                        keep_in: Some(b),
                        keep_out: Vec::new(),
                    }),
                );
            }
            if robot.stopped {
                out.robot(
                    id,
                    ToRobot::Stop(StopCommand {
                        stop: true,
                        reason: "operator (re-sent on rejoin)".to_owned(),
                    }),
                );
            }
        }
        self.event(out, time_s, if online { "info" } else { "warn" }, text);
    }

    /// Every message from a robot: it is alive, and its clock has moved.
    fn heard(&mut self, id: &RobotId, stamp_s: f64, now: Instant, out: &mut Outputs) {
        let robot = self.robot_entry(id);
        robot.last_heard = Some(now);
        robot.time_s = robot.time_s.max(stamp_s);
        let time_s = robot.time_s;
        self.update_online(id, now, "", out);
        self.expire_probes(id, time_s, out);
    }

    // ----- Robot messages -----

    pub fn on_pose(&mut self, id: &RobotId, pose: RobotPose, now: Instant) -> Outputs {
        let mut out = Outputs::default();
        self.heard(id, pose.stamp_s, now, &mut out);
        let robot = self.robot_entry(id);
        if robot.trail.len() == TRAIL_LEN {
            robot.trail.pop_front();
        }
        robot.trail.push_back([pose.x_m, pose.y_m]);
        robot.pose = Some(pose);
        out.console.push(ConsoleEvent::Robot(id.clone()));
        out
    }

    pub fn on_status(&mut self, id: &RobotId, status: RobotStatus, now: Instant) -> Outputs {
        let mut out = Outputs::default();
        self.heard(id, status.stamp_s, now, &mut out);
        let robot = self.robot_entry(id);
        let changed = robot.status.as_ref().map(|s| (s.mode, s.reason.clone()))
            != Some((status.mode, status.reason.clone()));
        let (time_s, text) = (
            robot.time_s,
            format!("robot {id}: {:?} {}", status.mode, status.reason),
        );
        let was = robot.status.as_ref().map(|s| s.mode);
        let stuck_walking = status.mode == RobotMode::Stuck && was == Some(RobotMode::Walking);
        // Still stuck on the same way a while after the last closure: the closure missed
        // where the body failed; close the next stretch of the path.
        let still_stuck = status.mode == RobotMode::Stuck
            && was == Some(RobotMode::Stuck)
            && robot
                .closed_at_s
                .is_some_and(|t| robot.time_s - t >= IMPASSE_REPEAT_S);
        if status.mode != RobotMode::Stuck {
            robot.closed_at_s = None;
        }
        robot.status = Some(status);
        out.console.push(ConsoleEvent::Robot(id.clone()));
        if changed {
            self.event(&mut out, time_s, "info", text);
        }
        if stuck_walking || still_stuck {
            self.close_impasse(id, &mut out);
        }
        out
    }

    /// A robot got stuck walking its path: the map shows a way its body did not find (an
    /// obstacle perception smeared across a narrow gate, say). Its planner takes the ground
    /// [`IMPASSE_AHEAD_M`] along the path as impassable for it from now on (until its goal
    /// changes), and replans: another way, or `no_path` where there is none.
    fn close_impasse(&mut self, id: &RobotId, out: &mut Outputs) {
        let clearance_m = IMPASSE_RADIUS_M + self.config.terrain.planner.inflation_radius_m;
        let Some(robot) = self.robots.get_mut(id) else {
            return;
        };
        let (Some(pose), Some(path)) = (&robot.pose, &robot.path) else {
            return;
        };
        let here = [pose.x_m, pose.y_m];
        let step_m = self.map.geometry().resolution_m;
        let mut s = IMPASSE_AHEAD_M;
        // The first point that far along, clear of the robot and outside the places closed
        // before (a repeat closes the next stretch).
        let closed = robot.planner.impasses();
        let centre = loop {
            match protocol::point_along(&path.waypoints, here, s) {
                None => return,
                Some(p)
                    if (p[0] - here[0]).hypot(p[1] - here[1]) > clearance_m
                        && closed.iter().all(|i| {
                            (p[0] - i.centre[0]).hypot(p[1] - i.centre[1]) > i.radius_m
                        }) =>
                {
                    break p;
                }
                Some(_) => s += step_m,
            }
        };
        robot.closed_at_s = Some(robot.time_s);
        robot.planner.close(Impasse {
            centre,
            radius_m: IMPASSE_RADIUS_M,
        });
        let (time_s, reason) = (
            robot.time_s,
            robot
                .status
                .as_ref()
                .map_or("", |s| s.reason.as_str())
                .to_owned(),
        );
        self.event(
            out,
            time_s,
            "warn",
            format!(
                "robot {id} is stuck on its path ({reason}): the planner takes the ground \
                 within {IMPASSE_RADIUS_M} m of ({:.2}, {:.2}) as impassable for it until its \
                 goal changes, and seeks another way",
                centre[0], centre[1]
            ),
        );
        self.replan(id, false, "impasse", out);
    }

    /// Registers a local map and answers it with a [`PathUpdate`] (lockstep contract). A refused
    /// map changes nothing and gets no answer: it was not registered.
    pub fn on_local_map(&mut self, id: &RobotId, map: LocalMap, now: Instant) -> Outputs {
        let mut out = Outputs::default();
        self.heard(id, map.stamp_s, now, &mut out);
        let (seq, stamp_s) = (map.seq, map.stamp_s);
        // Reordered or repeated: an older map than one already fused would undo newer cells.
        if let Some(last) = self.robot_entry(id).last_map_seq
            && seq <= last
        {
            let robot = self.robot_entry(id);
            robot.maps_stale += 1;
            let count = robot.maps_stale;
            *self
                .counters
                .bad_messages
                .entry("map/local (stale)".to_owned())
                .or_default() += 1;
            if count.is_power_of_two() {
                tracing::warn!(robot = %id, seq, last, count, "stale local map dropped");
            }
            return out;
        }
        let started = Instant::now();
        match self.map.register(map) {
            Ok(registered) => {
                let robot = self.robot_entry(id);
                robot.last_map_seq = Some(seq);
                robot.maps_registered += 1;
                if robot.map_stamps.len() == 10 {
                    robot.map_stamps.pop_front();
                }
                robot.map_stamps.push_back(stamp_s);
                tracing::debug!(
                    robot = %id, seq, overlap = registered.stats.overlap_cells,
                    updates = registered.stats.updates, changed = registered.planning_changed,
                    took_ms = started.elapsed().as_secs_f64() * 1e3, "map registered"
                );
                out.console.push(ConsoleEvent::Map {
                    seq: self.map.seq(),
                    bbox: registered.rect,
                });
                self.replan(id, true, "map", &mut out);
                if registered.planning_changed > 0 {
                    self.replan_others(id, &mut out);
                }
            }
            Err(refused) => {
                let robot = self.robot_entry(id);
                robot.maps_refused += 1;
                self.counters.maps_refused += 1;
                self.counters.last_error = Some(format!("map/local from {id}: {refused}"));
                let time_s = self.robot_entry(id).time_s;
                let level = if matches!(refused, MapRefused::Outside) {
                    "info"
                } else {
                    "warn"
                };
                self.event(
                    &mut out,
                    time_s,
                    level,
                    format!("local map {seq} from {id} refused: {refused}"),
                );
            }
        }
        out
    }

    pub fn on_probe_request(
        &mut self,
        id: &RobotId,
        request: ProbeRequest,
        now: Instant,
    ) -> Outputs {
        let mut out = Outputs::default();
        self.heard(id, request.stamp_s, now, &mut out);
        let key = (id.clone(), request.probe_id);
        if let Some(entry) = self.probes.get(&key) {
            // A repeated request: answer again if it was decided, so a lost decision heals.
            if let Some(approved) = match entry.state {
                ProbeState::Pending => None,
                ProbeState::Approved => Some(true),
                ProbeState::Denied | ProbeState::TimedOut => Some(false),
            } {
                let decided_by = match entry.state {
                    ProbeState::TimedOut => DecidedBy::Timeout,
                    _ => DecidedBy::Policy,
                };
                out.robot(
                    id,
                    ToRobot::Decision(ProbeDecision {
                        probe_id: request.probe_id,
                        approved,
                        decided_by,
                    }),
                );
            }
            return out;
        }
        let time_s = self.robot_entry(id).time_s;
        let deadline_s = match self.policy.mode {
            PolicyMode::Auto | PolicyMode::Deny => None,
            PolicyMode::Ask => Some(request.stamp_s + self.policy.timeout_s),
        };
        let text = format!(
            "robot {id} asks to probe region {} ({:?}, {:.2} m2) at ({:.2}, {:.2}) m",
            request.region_id,
            request.class,
            request.area_m2,
            request.target_x_m,
            request.target_y_m
        );
        let entry = ProbeEntry {
            robot: id.clone(),
            probe_id: request.probe_id,
            region_id: request.region_id,
            request: Some(request),
            state: ProbeState::Pending,
            deadline_s,
            deadline_wall: deadline_s.map(|_| now + Duration::from_secs_f64(self.policy.timeout_s)),
            result: None,
            override_verdict: None,
        };
        self.insert_probe(key.clone(), entry);
        self.event(&mut out, time_s, "info", text);
        if self.policy.mode == PolicyMode::Auto {
            self.decide(&key, true, DecidedBy::Policy, &mut out);
        } else if self.policy.mode == PolicyMode::Deny {
            self.decide(&key, false, DecidedBy::Policy, &mut out);
        } else if let Some(entry) = self.probes.get(&key) {
            out.console
                .push(ConsoleEvent::Json(probe_request_json(entry)));
        }
        out
    }
}

impl Station {
    pub fn on_probe_result(&mut self, id: &RobotId, result: ProbeResult, now: Instant) -> Outputs {
        let mut out = Outputs::default();
        self.heard(id, result.stamp_s, now, &mut out);
        let time_s = self.robot_entry(id).time_s;
        let key = (id.clone(), result.probe_id);
        let text = format!(
            "robot {id} probed region {}: F_ext {:.1} N of F_hard {:.1} N, C = {:.2}, {:?}",
            result.region_id,
            result.f_ext_n,
            result.f_hard_n,
            result.collapsibility,
            result.verdict
        );
        let entry = self
            .probes
            .entry(key.clone())
            .or_insert_with(|| ProbeEntry {
                robot: id.clone(),
                probe_id: result.probe_id,
                region_id: result.region_id,
                request: None,
                // A result without a request we saw: the robot probed, so it was approved somewhere.
                state: ProbeState::Approved,
                deadline_s: None,
                deadline_wall: None,
                result: None,
                override_verdict: None,
            });
        entry.result = Some(result);
        out.console
            .push(ConsoleEvent::Json(probe_result_json(entry)));
        self.event(&mut out, time_s, "info", text);
        self.trim_probes();
        out
    }

    /// A robot gave up probing ground its way needs (no safe pose lets the arm reach it, or no
    /// spot left can speak for it); it avoids that ground. The operator hears of it (and may override the region).
    pub fn on_probe_unreachable(
        &mut self,
        id: &RobotId,
        message: protocol::ProbeUnreachable,
        now: Instant,
    ) -> Outputs {
        let mut out = Outputs::default();
        self.heard(id, message.stamp_s, now, &mut out);
        self.counters.probes_unreachable += 1;
        let time_s = self.robot_entry(id).time_s;
        let text = format!(
            "robot {id} cannot probe region {} at ({:.2}, {:.2}) m: {}; it avoids that ground",
            message.region_id, message.target_x_m, message.target_y_m, message.reason
        );
        self.event(&mut out, time_s, "warn", text);
        out
    }

    /// Counts a message that failed to parse or validate. Returns whether to log it: at most
    /// once per topic every 5 s, so that a flood cannot drown the log.
    pub fn on_bad_message(&mut self, topic: &str, error: &str, now: Instant) -> bool {
        let c = &mut self.counters;
        *c.bad_messages.entry(topic.to_owned()).or_default() += 1;
        c.last_error = Some(format!("{topic}: {error}"));
        let due = c
            .last_warned
            .get(topic)
            .is_none_or(|t| now.saturating_duration_since(*t) >= Duration::from_secs(5));
        if due {
            c.last_warned.insert(topic.to_owned(), now);
        }
        due
    }

    // ----- Probes -----

    fn insert_probe(&mut self, key: (RobotId, ProbeId), entry: ProbeEntry) {
        self.probes.insert(key, entry);
        self.trim_probes();
    }

    /// Keeps the probe table bounded: drops the oldest decided entries beyond [`MAX_PROBES`].
    fn trim_probes(&mut self) {
        while self.probes.len() > MAX_PROBES {
            let Some(key) = self
                .probes
                .iter()
                .find(|(_, e)| e.state != ProbeState::Pending)
                .map(|(k, _)| k.clone())
            else {
                break;
            };
            self.probes.remove(&key);
        }
    }

    fn decide(
        &mut self,
        key: &(RobotId, ProbeId),
        approved: bool,
        by: DecidedBy,
        out: &mut Outputs,
    ) {
        let Some(entry) = self.probes.get_mut(key) else {
            return;
        };
        entry.state = match (approved, by) {
            (true, _) => ProbeState::Approved,
            (false, DecidedBy::Timeout) => ProbeState::TimedOut,
            (false, _) => ProbeState::Denied,
        };
        entry.deadline_s = None;
        out.robot(
            &key.0,
            ToRobot::Decision(ProbeDecision {
                probe_id: key.1,
                approved,
                decided_by: by,
            }),
        );
        out.console
            .push(ConsoleEvent::Json(probe_request_json(entry)));
        let who = match by {
            DecidedBy::Operator => "the operator",
            DecidedBy::Policy => "the policy",
            DecidedBy::Timeout => "timeout (no operator answer)",
            _ => "the base",
        };
        let text = format!(
            "probe {} of robot {} {} by {who}",
            key.1,
            key.0,
            if approved { "approved" } else { "denied" }
        );
        let time_s = self.robots.get(&key.0).map_or(0.0, |r| r.time_s);
        let level = if approved { "info" } else { "warn" };
        self.event(out, time_s, level, text);
    }

    /// Denies the robot's pending requests whose deadline its clock has reached.
    fn expire_probes(&mut self, id: &RobotId, time_s: f64, out: &mut Outputs) {
        let due: Vec<_> = self
            .probes
            .range((id.clone(), ProbeId(0))..=(id.clone(), ProbeId(u64::MAX)))
            .filter(|(_, e)| {
                e.state == ProbeState::Pending && e.deadline_s.is_some_and(|d| time_s >= d)
            })
            .map(|(k, _)| k.clone())
            .collect();
        for key in due {
            self.decide(&key, false, DecidedBy::Timeout, out);
        }
    }

    /// The one probe that `probe_id` (and `robot`, when given) names.
    fn find_probe(
        &self,
        robot: Option<&RobotId>,
        probe_id: ProbeId,
    ) -> Result<(RobotId, ProbeId), MissionError> {
        let mut found = self
            .probes
            .keys()
            .filter(|(r, p)| *p == probe_id && robot.is_none_or(|want| want == r));
        match (found.next(), found.next()) {
            (Some(key), None) => Ok(key.clone()),
            (None, _) => Err(MissionError::NotFound(match robot {
                Some(r) => format!("robot {r} has no probe {probe_id}"),
                None => format!("no probe {probe_id}"),
            })),
            (Some(_), Some(_)) => Err(MissionError::Conflict(format!(
                "probe id {probe_id} is used by several robots: name one in \"robot\""
            ))),
        }
    }

    /// The operator approves or denies a pending request.
    pub fn decide_probe(
        &mut self,
        robot: Option<&RobotId>,
        probe_id: ProbeId,
        approved: bool,
    ) -> Result<Outputs, MissionError> {
        let key = self.find_probe(robot, probe_id)?;
        let state = self.probes[&key].state;
        if state != ProbeState::Pending {
            return Err(MissionError::Conflict(format!(
                "probe {probe_id} of robot {} is no longer pending (it is {})",
                key.0,
                state.name()
            )));
        }
        let mut out = Outputs::default();
        self.decide(&key, approved, DecidedBy::Operator, &mut out);
        Ok(out)
    }

    /// The operator's verdict on the region a probe spoke for: it wins over the probe and over
    /// every registration, is logged with its time, sent to the robot, and replanned on.
    pub fn override_probe(
        &mut self,
        robot: Option<&RobotId>,
        probe_id: ProbeId,
        verdict: Verdict,
        operator: &str,
    ) -> Result<Outputs, MissionError> {
        let key = self.find_probe(robot, probe_id)?;
        let entry = &self.probes[&key];
        let (outline, min, max) = match (&entry.request, &entry.result) {
            (Some(req), _) => (
                req.outline_m.clone(),
                Position::new(req.bbox.min_x_m, req.bbox.min_y_m),
                Position::new(req.bbox.max_x_m, req.bbox.max_y_m),
            ),
            (None, Some(res)) => {
                let h = UNKNOWN_REGION_HALF_M;
                (
                    Vec::new(),
                    Position::new(res.target_x_m - h, res.target_y_m - h),
                    Position::new(res.target_x_m + h, res.target_y_m + h),
                )
            }
            (None, None) => {
                return Err(MissionError::NotFound(format!(
                    "probe {probe_id} has no region"
                )));
            }
        };
        let region_id = entry.region_id;
        let value = match verdict {
            Verdict::Traversable => 1.0,
            _ => 0.0,
        };
        let (rect, cells) = self.map.set_override(&outline, min, max, value);
        let time_s = self.robots.get(&key.0).map_or(0.0, |r| r.time_s);
        let record = OverrideEntry {
            robot: key.0.clone(),
            region_id,
            probe_id: Some(probe_id),
            verdict,
            time_s,
            operator: operator.to_owned(),
            cells,
        };
        let mut out = Outputs::default();
        out.robot(
            &key.0,
            ToRobot::Override(OperatorOverride {
                region_id,
                verdict,
                stamp_s: time_s,
                operator: operator.to_owned(),
            }),
        );
        out.console.push(ConsoleEvent::Json(override_json(&record)));
        out.console.push(ConsoleEvent::Map {
            seq: self.map.seq(),
            bbox: rect,
        });
        if let Some(entry) = self.probes.get_mut(&key) {
            entry.override_verdict = Some(verdict);
            if entry.result.is_some() {
                out.console
                    .push(ConsoleEvent::Json(probe_result_json(entry)));
            }
        }
        self.overrides.push(record);
        let text = format!(
            "{operator} overrode region {region_id} of robot {} (probe {probe_id}): {verdict:?}, {cells} cells",
            key.0
        );
        self.event(&mut out, time_s, "warn", text);
        self.replan_all("override", &mut out);
        Ok(out)
    }

    pub fn set_policy(
        &mut self,
        mode: PolicyMode,
        timeout_s: Option<f64>,
    ) -> Result<Outputs, MissionError> {
        let timeout_s = timeout_s.unwrap_or(self.policy.timeout_s);
        if !(timeout_s.is_finite() && (0.0..=MAX_TIMEOUT_S).contains(&timeout_s)) {
            return Err(MissionError::Invalid(format!(
                "timeout_s must be a number of seconds in [0, {MAX_TIMEOUT_S}], got {timeout_s}"
            )));
        }
        self.policy = Policy { mode, timeout_s };
        let mut out = Outputs::default();
        out.console.push(ConsoleEvent::Json(
            json!({"type": "policy", "policy": policy_json(self.policy)}),
        ));
        let time_s = self.time_s();
        self.event(
            &mut out,
            time_s,
            "info",
            format!("approval policy: {mode:?}, timeout {timeout_s} s"),
        );
        // Switching to automatic approves what is waiting (to denying, denies it); new
        // deadlines apply to new requests.
        if mode != PolicyMode::Ask {
            let pending: Vec<_> = self
                .probes
                .iter()
                .filter(|(_, e)| e.state == ProbeState::Pending)
                .map(|(k, _)| k.clone())
                .collect();
            for key in pending {
                self.decide(&key, mode == PolicyMode::Auto, DecidedBy::Policy, &mut out);
            }
        }
        Ok(out)
    }

    /// Marks the global map outside `[min, max]` (the field's boundary, known to the operator)
    /// impassable, so that no path leads off the field: as an operator's override, which no
    /// registration changes.
    pub fn keep_within(&mut self, min: [f64; 2], max: [f64; 2]) {
        self.bounds = Some([min, max]);
        let g = *self.map.geometry();
        let (o, (w, h)) = (g.origin(), g.extent_m());
        let (x0, y0, x1, y1) = (o.x, o.y, o.x + w, o.y + h);
        let strips = [
            ([x0, y0], [x1, min[1]]),
            ([x0, max[1]], [x1, y1]),
            ([x0, y0], [min[0], y1]),
            ([max[0], y0], [x1, y1]),
        ];
        for (a, b) in strips {
            if a[0] < b[0] && a[1] < b[1] {
                // A cell on the boundary may count as outside: the cautious side.
                let (a, b) = (Position::new(a[0], a[1]), Position::new(b[0], b[1]));
                self.map.set_override(&[], a, b, 0.0);
            }
        }
    }

    // ----- Mission commands -----

    fn known_robot(&self, id: &RobotId) -> Result<(), MissionError> {
        if self.robots.contains_key(id) {
            Ok(())
        } else {
            Err(MissionError::NotFound(format!("unknown robot {id:?}")))
        }
    }

    pub fn set_goal(
        &mut self,
        id: &RobotId,
        x_m: f64,
        y_m: f64,
        tolerance_m: f64,
    ) -> Result<Outputs, MissionError> {
        self.known_robot(id)?;
        let g = self.map.geometry();
        if !g.is_inside(Position::new(x_m, y_m)) {
            let (o, (w, h)) = (g.origin(), g.extent_m());
            return Err(MissionError::Invalid(format!(
                "goal ({x_m}, {y_m}) m is outside the global map [{}, {}] x [{}, {}] m",
                o.x,
                o.x + w,
                o.y,
                o.y + h
            )));
        }
        if let Some([lo, hi]) = self.bounds
            && !(x_m >= lo[0] && y_m >= lo[1] && x_m <= hi[0] && y_m <= hi[1])
        {
            return Err(MissionError::Invalid(format!(
                "goal ({x_m}, {y_m}) m is outside the field [{}, {}] x [{}, {}] m; the current \
                 goal stands",
                lo[0], hi[0], lo[1], hi[1]
            )));
        }
        if let Some(why) = self.goal_blocked(x_m, y_m, tolerance_m) {
            return Err(MissionError::Invalid(format!(
                "goal ({x_m:.2}, {y_m:.2}) m: {why}; the current goal stands"
            )));
        }
        let goal = Goal {
            goal_id: GoalId(self.next_goal_id),
            x_m,
            y_m,
            tolerance_m,
        };
        self.next_goal_id += 1;
        let mut out = Outputs::default();
        if let Some(fence) = self.fence() {
            out.robot(id, ToRobot::Fence(fence));
        }
        out.robot(id, ToRobot::Goal(goal.clone()));
        let robot = self.robot_entry(id);
        robot.goal = Some(goal);
        let reopened = robot.planner.reopen();
        let time_s = robot.time_s;
        if reopened {
            self.event(
                &mut out,
                time_s,
                "info",
                format!("robot {id}: a new goal; the places it could not pass are open again"),
            );
        }
        self.event(
            &mut out,
            time_s,
            "info",
            format!("goal of robot {id}: ({x_m:.2}, {y_m:.2}) m"),
        );
        self.replan(id, false, "goal", &mut out);
        Ok(out)
    }

    /// The fence the robots are told: the field's boundary, if the operator gave one.
    pub fn fence(&self) -> Option<protocol::Fence> {
        self.bounds.map(|b| protocol::Fence {
            keep_in: Some(b),
            keep_out: Vec::new(),
        })
    }

    /// Why the planner could never bring the robot's centre to `(x, y)`: impassable ground
    /// there, or within the footprint's radius (ground nothing is known of is not a reason).
    fn goal_blocked(&self, x_m: f64, y_m: f64, tolerance_m: f64) -> Option<String> {
        let planner = &self.config.terrain.planner;
        let g = *self.map.geometry();
        let planning = self.map.planning();
        let threshold = planner.impassable_threshold as f32;
        let at = Position::new(x_m, y_m);
        let radius = planner.inflation_radius_m;
        // The nearest known impassable cell within the footprint's radius of `p`.
        let nearest_to = |p: Position| {
            let mut nearest: Option<f64> = None;
            for index in g.circle_indices(p, radius) {
                let v = planning[g.linear(index)];
                if !v.is_nan() && v <= threshold {
                    let d = g.position_of(index).distance_to(p);
                    nearest = Some(nearest.map_or(d, |n: f64| n.min(d)));
                }
            }
            nearest
        };
        let nearest = nearest_to(at)?;
        // A goal is reached within its tolerance: the planner takes the nearest cell there the
        // footprint can (`planning::takeable_goal`, a cell to spare), so only a goal with no
        // such cell is refused.
        let reach = (tolerance_m - g.resolution_m).max(0.0);
        if reach > 0.0
            && g.circle_indices(at, reach)
                .any(|i| nearest_to(g.position_of(i)).is_none())
        {
            return None;
        }
        Some(nearest).map(|d| {
            if d <= g.resolution_m {
                "the planner holds the ground there impassable".to_owned()
            } else {
                format!(
                    "impassable ground lies {d:.2} m from it, within the robot's footprint \
                     radius ({radius:.2} m), so the robot's centre can never stand there"
                )
            }
        })
    }

    pub fn set_stopped(
        &mut self,
        id: &RobotId,
        stop: bool,
        reason: &str,
    ) -> Result<Outputs, MissionError> {
        self.known_robot(id)?;
        let mut out = Outputs::default();
        out.robot(
            id,
            ToRobot::Stop(StopCommand {
                stop,
                reason: reason.to_owned(),
            }),
        );
        let robot = self.robot_entry(id);
        robot.stopped = stop;
        let time_s = robot.time_s;
        out.console.push(ConsoleEvent::Robot(id.clone()));
        let text = if stop {
            format!("robot {id} stopped: {reason}")
        } else {
            format!("robot {id} resumed")
        };
        self.event(&mut out, time_s, if stop { "warn" } else { "info" }, text);
        if !stop {
            self.replan(id, false, "resume", &mut out);
        }
        Ok(out)
    }

    // ----- Planning -----

    fn replan_all(&mut self, reason: &str, out: &mut Outputs) {
        let ids: Vec<RobotId> = self
            .robots
            .iter()
            .filter(|(_, r)| r.goal.is_some())
            .map(|(k, _)| k.clone())
            .collect();
        for id in ids {
            self.replan(&id, false, reason, out);
        }
    }

    /// After a map from `source` changed the global map: replans the other robots whose path it
    /// changed under, and those that had no path (the change may have opened one).
    fn replan_others(&mut self, source: &RobotId, out: &mut Outputs) {
        let radius = self.inflation_cells();
        let ids: Vec<RobotId> = self
            .robots
            .iter()
            .filter(|(k, r)| *k != source && r.goal.is_some())
            .filter(|(_, r)| {
                r.no_path.is_some()
                    || changed_under_path(&self.map, &r.path_cells, r.planned_at_map_seq, radius)
            })
            .map(|(k, _)| k.clone())
            .collect();
        for id in ids {
            self.replan(&id, false, "map changed under the path", out);
        }
    }

    fn inflation_cells(&self) -> usize {
        (self.config.terrain.planner.inflation_radius_m / self.map.geometry().resolution_m).ceil()
            as usize
            + 1
    }

    /// Plans for one robot and publishes the result. `answer_map`: this answers a local map, so
    /// it is sent even with no goal (as "no path: no goal").
    fn replan(&mut self, id: &RobotId, answer_map: bool, reason: &str, out: &mut Outputs) {
        let radius = self.inflation_cells();
        let planner_config = self.config.terrain.planner;
        let margin_m = self.config.map.planning_margin_m;
        let Some(robot) = self.robots.get_mut(id) else {
            return;
        };
        let under_path = !robot.path_cells.is_empty()
            && changed_under_path(
                &self.map,
                &robot.path_cells,
                robot.planned_at_map_seq,
                radius,
            );
        let Some(goal) = robot.goal.clone() else {
            if answer_map {
                robot.path_seq += 1;
                let update = PathUpdate {
                    seq: robot.path_seq,
                    stamp_s: robot.time_s,
                    map_seq: robot.last_map_seq.unwrap_or(0),
                    goal_id: None,
                    plan: Plan::NoPath {
                        reason: "no goal set".to_owned(),
                    },
                };
                out.robot(id, ToRobot::Path(update));
            }
            return;
        };
        let started = Instant::now();
        let result = match &robot.pose {
            None => Err("no pose received from the robot yet".to_owned()),
            Some(p) => robot.planner.plan(
                &self.map,
                &planner_config,
                margin_m,
                Position::new(p.x_m, p.y_m),
                Position::new(goal.x_m, goal.y_m),
                goal.tolerance_m,
            ),
        };
        let took_ms = started.elapsed().as_secs_f64() * 1e3;
        robot.path_seq += 1;
        robot.planned_at_map_seq = self.map.seq();
        let plan = match result {
            Ok(path) => {
                // Every map brings a replan: debug, not info (RUST_LOG=base_station=debug).
                let (builds, lowered) = robot.planner.memory_stats();
                tracing::debug!(
                    robot = %id, reason, under_path, cost = path.cost, length_m = path.length_m,
                    expanded = path.expanded, window = ?(path.window.width, path.window.height),
                    builds, lowered, took_ms, "replanned"
                );
                robot.path_cells = path.cells;
                if path.through_likely_collapse != robot.through_likely_collapse {
                    robot.through_likely_collapse = path.through_likely_collapse;
                    let (time_s, text) = (
                        robot.time_s,
                        if path.through_likely_collapse {
                            format!(
                                "robot {id}: no way round the ground that nearby probes found \
                                 collapsing; the path crosses it, to be probed where it goes"
                            )
                        } else {
                            format!(
                                "robot {id}: the path keeps off ground that nearby probes found \
                                 collapsing again"
                            )
                        },
                    );
                    self.event(out, time_s, "info", text);
                }
                let Some(robot) = self.robots.get_mut(id) else {
                    return;
                };
                if path.narrow != robot.narrow_path {
                    robot.narrow_path = path.narrow;
                    let (time_s, text) = (
                        robot.time_s,
                        if path.narrow {
                            format!(
                                "robot {id}: no way wide enough to turn in; the path takes a \
                                 narrow one the body fits through lengthwise"
                            )
                        } else {
                            format!("robot {id}: the path is wide enough to turn in again")
                        },
                    );
                    self.event(out, time_s, "info", text);
                }
                let Some(robot) = self.robots.get_mut(id) else {
                    return;
                };
                robot.path = Some(PathView {
                    waypoints: path.waypoints.clone(),
                    cost: path.cost,
                    length_m: path.length_m,
                    seq: robot.path_seq,
                    start: robot.pose.as_ref().map_or([0.0; 2], |p| [p.x_m, p.y_m]),
                    map_seq: robot.planned_at_map_seq,
                });
                let had_no_path = robot.no_path.take();
                if had_no_path.is_some() {
                    let time_s = robot.time_s;
                    self.event(
                        out,
                        time_s,
                        "info",
                        format!("robot {id}: a path exists again"),
                    );
                }
                Plan::Planned {
                    waypoints: path.waypoints,
                    cost: path.cost,
                    length_m: path.length_m,
                }
            }
            Err(why) => {
                let closed = robot.planner.impasses().len();
                let why = if closed == 0 {
                    why
                } else {
                    format!("{why} (with {closed} place(s) closed where the robot could not pass)")
                };
                robot.path = None;
                robot.path_cells.clear();
                let repeated = robot.no_path.as_deref() == Some(why.as_str());
                robot.no_path = Some(why.clone());
                if !repeated {
                    let time_s = robot.time_s;
                    self.event(
                        out,
                        time_s,
                        "error",
                        format!("no path for robot {id}: {why}"),
                    );
                }
                Plan::NoPath { reason: why }
            }
        };
        let Some(robot) = self.robots.get_mut(id) else {
            return;
        };
        let update = PathUpdate {
            seq: robot.path_seq,
            stamp_s: robot.time_s,
            map_seq: robot.last_map_seq.unwrap_or(0),
            goal_id: Some(goal.goal_id),
            plan,
        };
        out.robot(id, ToRobot::Path(update));
        out.console.push(ConsoleEvent::Robot(id.clone()));
    }

    // ----- Console views -----

    pub fn robot_json(&self, robot: &Robot, now: Instant, with_trail: bool) -> Value {
        let r = self.config.terrain.planner.inflation_radius_m;
        let mut v = json!({
            "id": robot.id,
            "online": robot.online,
            "offline_reason": robot.offline_reason,
            "mode": robot.status.as_ref().map(|s| mode_name(s.mode)),
            "reason": robot.status.as_ref().map_or("", |s| s.reason.as_str()),
            "pose": robot.pose.as_ref().map(|p| json!({"x_m": p.x_m, "y_m": p.y_m, "heading_rad": p.heading_rad})),
            "goal": robot.goal.as_ref().map(|g| json!({"x_m": g.x_m, "y_m": g.y_m, "tolerance_m": g.tolerance_m, "goal_id": g.goal_id})),
            "goal_reached": robot.status.as_ref().is_some_and(|s| s.goal_reached && s.goal_id == robot.goal.as_ref().map(|g| g.goal_id)),
            "path": robot.path.as_ref().map(|p| json!({"waypoints": p.waypoints, "cost": p.cost, "length_m": p.length_m, "seq": p.seq})),
            "no_path": robot.no_path,
            "stopped": robot.stopped,
            "time_s": robot.time_s,
            "last_message_age_s": robot.last_heard.map(|t| now.saturating_duration_since(t).as_secs_f64()),
            "map_rate_hz": robot.map_rate_hz(),
            "last_map_seq": robot.last_map_seq,
            "maps_registered": robot.maps_registered,
            "maps_refused": robot.maps_refused,
            "maps_stale": robot.maps_stale,
            "commands_obeyed": robot.status.as_ref().map_or(0, |s| s.commands_obeyed),
            "commands_refused": robot.status.as_ref().map_or(0, |s| s.commands_refused),
            "footprint": {"length_m": 2.0 * r, "width_m": 2.0 * r},
            "impasses": robot.planner.impasses().iter().map(|i| json!({"x_m": i.centre[0], "y_m": i.centre[1], "radius_m": i.radius_m})).collect::<Vec<_>>(),
        });
        if with_trail {
            v["trail"] = json!(robot.trail);
        }
        v
    }

    pub fn map_json(&self) -> Value {
        let g = self.map.geometry();
        let o = g.origin();
        json!({
            "resolution_m": g.resolution_m,
            "origin_x_m": o.x,
            "origin_y_m": o.y,
            "width": g.width,
            "height": g.height,
            "layers": self.map.grid().layer_names().collect::<Vec<_>>(),
            "seq": self.map.seq(),
            "known": self.map.known_rect(),
        })
    }

    /// The global map as a file, with what a reader needs to make sense of it: the mission
    /// time, the planner's settings, and each robot's pose, goal and current path (with the
    /// start and map `seq` it was planned from).
    pub fn map_file(&self) -> protocol::mapfile::MapFile {
        let robots: Vec<SavedRobot> = self.robots.values().map(SavedRobot::of).collect();
        let mut extra = serde_json::Map::new();
        extra.insert("time_s".into(), self.time_s().into());
        extra.insert(
            "planner".into(),
            serde_json::to_value(self.config.terrain.planner).unwrap_or_default(),
        );
        extra.insert(
            "planning_margin_m".into(),
            self.config.map.planning_margin_m.into(),
        );
        extra.insert(
            "max_collapsibility".into(),
            self.config.terrain.traversability.max_collapsibility.into(),
        );
        extra.insert(saved::ROBOTS_KEY.into(), saved::to_value(&robots));
        extra.insert("overrides".into(), Value::from(self.overrides.len()));
        self.map.to_mapfile(extra)
    }

    /// Takes over a saved global map (see [`GlobalMap::load`]) and each robot's mission saved
    /// with it (see [`saved`]); returns the layers ignored. A malformed mission refuses the whole
    /// file, with its field path ([`saved::SavedMapError`]), and leaves the station as it was.
    pub fn load_map(&mut self, file: &protocol::mapfile::MapFile) -> anyhow::Result<Vec<String>> {
        let r = self.config.map.resolution_m;
        if (file.resolution_m - r).abs() > 1e-9 * r {
            anyhow::bail!(
                "the saved map's resolution is {} m, the configuration's map.resolution_m {r} m",
                file.resolution_m
            );
        }
        // The missions: each robot's goal and stop, sent to it when it (re)joins. Read and
        // checked before anything changes, so that a refused file leaves the station as it was.
        let missions = saved::read(&file.extra)?;
        let ignored = self.map.load(file)?;
        for mission in missions {
            let goal_id = GoalId(self.next_goal_id);
            self.next_goal_id += 1;
            let robot = self.robot_entry(&mission.id);
            robot.goal = mission.goal.map(|g| Goal {
                goal_id,
                x_m: g.x_m,
                y_m: g.y_m,
                tolerance_m: g.tolerance_m,
            });
            robot.stopped = mission.stopped;
            if let Some(g) = &robot.goal {
                tracing::info!(robot = %mission.id, x = g.x_m, y = g.y_m, stopped = mission.stopped, "restored the saved goal");
            }
        }
        Ok(ignored)
    }

    pub fn counters_json(&self) -> Value {
        json!({
            "bad_messages": self.counters.bad_messages,
            "maps_refused": self.counters.maps_refused,
            "last_error": self.counters.last_error,
        })
    }

    /// The whole state: the WebSocket's first message and `GET /api/v1/snapshot`.
    pub fn snapshot_json(&self, now: Instant) -> Value {
        let pending: Vec<Value> = self
            .probes
            .values()
            .filter(|e| e.request.is_some())
            .map(probe_request_json)
            .collect();
        let results: Vec<Value> = self
            .probes
            .values()
            .filter(|e| e.result.is_some())
            .map(probe_result_json)
            .collect();
        json!({
            "type": "snapshot",
            "time_s": self.time_s(),
            "policy": policy_json(self.policy),
            "map": self.map_json(),
            "robots": self.robots.values().map(|r| self.robot_json(r, now, true)).collect::<Vec<_>>(),
            "probes": {"pending": pending, "results": results},
            "overrides": self.overrides.iter().map(override_json).collect::<Vec<_>>(),
            "log": self.log.iter().map(event_json).collect::<Vec<_>>(),
            "counters": self.counters_json(),
        })
    }
}

fn mode_name(mode: RobotMode) -> Value {
    serde_json::to_value(mode).unwrap_or(Value::Null)
}

pub fn policy_json(p: Policy) -> Value {
    json!({"mode": p.mode, "timeout_s": p.timeout_s})
}

pub fn event_json(e: &LogEvent) -> Value {
    json!({"type": "event", "time_s": e.time_s, "level": e.level, "text": e.text})
}

pub fn probe_request_json(e: &ProbeEntry) -> Value {
    let req = e.request.as_ref();
    json!({
        "type": "probe_request",
        "robot": e.robot,
        "probe_id": e.probe_id,
        "region_id": e.region_id,
        "class": req.map(|r| r.class),
        "area_m2": req.map(|r| r.area_m2),
        "x_m": req.map(|r| r.target_x_m),
        "y_m": req.map(|r| r.target_y_m),
        "outline": req.map(|r| r.outline_m.clone()),
        "bbox": req.map(|r| r.bbox),
        "stamp_s": req.map(|r| r.stamp_s),
        "state": e.state.name(),
        "deadline_s": e.deadline_s,
    })
}

pub fn probe_result_json(e: &ProbeEntry) -> Value {
    let Some(r) = &e.result else {
        return Value::Null;
    };
    json!({
        "type": "probe_result",
        "robot": e.robot,
        "probe_id": r.probe_id,
        "region_id": r.region_id,
        "x_m": r.target_x_m,
        "y_m": r.target_y_m,
        "stamp_s": r.stamp_s,
        "f_ext_n": r.f_ext_n,
        "f_hard_n": r.f_hard_n,
        "collapsibility": r.collapsibility,
        "verdict": r.verdict,
        "sample_rate_hz": r.sample_rate_hz,
        "force_samples_n": r.force_samples_n,
        "override": e.override_verdict,
    })
}

pub fn override_json(o: &OverrideEntry) -> Value {
    json!({
        "type": "override",
        "robot": o.robot,
        "region_id": o.region_id,
        "probe_id": o.probe_id,
        "verdict": o.verdict,
        "time_s": o.time_s,
        "operator": o.operator,
        "cells": o.cells,
    })
}

#[cfg(test)]
mod tests;
