//! The mission machine: one typed state, one transition function from (state, event) to (state,
//! actions), the only writer of the state. Timers live in the states that need them; every
//! transition is logged once, with its reason, by [`Mission::handle`] (never a line per tick).
//!
//! ```text
//!            ┌──────────── hold (no base, link lost, operator stop, no path, stale path) ────┐
//!            ▼                                                                              │
//!        Holding ──cleared──► Following ──unprobed ground on the path──► ToProbePose ──────┤
//!            ▲                 ▲  │  │                                      │ arrived       │
//!            │                 │  │  └─no progress for stuck_after_s─► Stuck│               │
//!            │                 │  └─goal reached─► Done                     ▼               │
//!            │              Settling ◄──verdict / denial── Probing ◄─approved─ AwaitingDecision
//!            │                 ▲                                                │ denied
//!            │                 └────────────────────────────────────────────────┘
//! ```
//!
//! The progress monitor spans the active states (following, approaching a probe pose, waiting
//! for a decision, probing, settling): the guidance's remaining length must shrink by
//! `progress_m`, or a probe must complete, within `stuck_after_s`; otherwise the robot holds in
//! `Stuck`, says why, and stays there until something changes (a new goal, an operator's stop
//! and resume, or the base station's path changes). It never oscillates in place.
//!
//! The machine is pure: time comes in with every event, and what must be done goes out as
//! [`Action`]s for the agent to carry out.

use hardware::Nanos;
use protocol::{DecidedBy, RobotMode};
use serde::{Deserialize, Serialize};
use terrain::grid_map::Position;
use terrain::semantics::SemanticClass;
use tracing::{info, warn};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MissionConfig {
    /// No progress toward the goal (and no probe completed) for this long: `Stuck`.
    pub stuck_after_s: f64,
    /// Following, but blocked (no safe motion along the path) without a break for this long:
    /// `Stuck` at once, not after `stuck_after_s`. A robot that stands still because its own
    /// map refuses the base station's path learns nothing by waiting; as `Stuck` it tells the
    /// base station, which closes that stretch of the path and seeks another way (or finds
    /// none: `no_path`). Long enough for the base station to replan round what the local map
    /// just saw (it answers every local map, 5 Hz).
    pub blocked_stuck_after_s: f64,
    /// What counts as progress: the guidance's remaining length shrinks by this.
    pub progress_m: f64,
    /// Going to a probe pose for longer than this: the probe spot counts as unreachable.
    pub approach_timeout_s: f64,
    /// After a probe or a denial, the robot stands this long (the map catches up).
    pub settle_s: f64,
    /// `Stuck` ends when the base station's path length changes by more than this.
    pub path_change_m: f64,
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            stuck_after_s: 60.0,
            blocked_stuck_after_s: 10.0,
            progress_m: 0.3,
            approach_timeout_s: 60.0,
            settle_s: 0.5,
            path_change_m: 1.0,
        }
    }
}

/// Ground to probe: the region (the probing map's id), its class, and the spot the arm touches.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProbeTarget {
    pub region_id: u64,
    pub class: SemanticClass,
    pub spot: Position,
}

/// A probe that has an id (it has been asked for).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Probe {
    pub probe_id: u64,
    pub target: ProbeTarget,
}

/// Why the robot holds still.
#[derive(Clone, Debug, PartialEq)]
pub enum Hold {
    /// No heartbeat from the base station yet.
    NoBase,
    /// The base station fell silent.
    LinkLost {
        silent_s: f64,
    },
    OperatorStop(String),
    /// No goal yet.
    NoGoal,
    WaitingForPath,
    StalePath {
        age_s: f64,
    },
    /// The base station found no path (it keeps replanning as the map changes).
    NoPath(String),
}

impl Hold {
    fn describe(&self) -> String {
        match self {
            Hold::NoBase => "waiting for the base station".into(),
            Hold::LinkLost { silent_s } => {
                format!("link to the base station lost ({silent_s:.1} s without a heartbeat)")
            }
            Hold::OperatorStop(who) => format!("stopped by {who}"),
            Hold::NoGoal => "no goal".into(),
            Hold::WaitingForPath => "waiting for a path".into(),
            Hold::StalePath { age_s } => format!("path is stale ({age_s:.1} s old)"),
            Hold::NoPath(why) => format!("no safe path: {why}; holding while the map changes"),
        }
    }

    /// Holds of the same kind are the same state (a link silent a little longer is no news).
    fn same_kind(&self, other: &Hold) -> bool {
        std::mem::discriminant(self) == std::mem::discriminant(other)
            && match (self, other) {
                (Hold::OperatorStop(a), Hold::OperatorStop(b)) => a == b,
                (Hold::NoPath(a), Hold::NoPath(b)) => a == b,
                _ => true,
            }
    }
}

/// The robot follows the path but no safe motion makes progress along it.
#[derive(Clone, Debug, PartialEq)]
pub struct Blocked {
    /// For people (what is in the way).
    pub why: String,
    /// When it became blocked (the reason may change while it stays blocked).
    pub since: Nanos,
}

/// The one state.
#[derive(Clone, Debug, PartialEq)]
pub enum State {
    Holding {
        hold: Hold,
    },
    Following {
        /// Why the robot cannot move on right now, if it cannot (waiting for the base's path
        /// around what the local map shows), and since when.
        blocked: Option<Blocked>,
    },
    ToProbePose {
        target: ProbeTarget,
        since: Nanos,
    },
    AwaitingDecision {
        probe: Probe,
        asked_at: Nanos,
    },
    Probing {
        probe: Probe,
        /// When the arm started (None: waiting for the base to stand still).
        started: Option<Nanos>,
    },
    Settling {
        until: Nanos,
    },
    Stuck {
        reason: String,
        since: Nanos,
        /// The path length when the robot got stuck: a path that differs enough ends it.
        path_m: Option<f64>,
        /// The path's point [`AHEAD_M`] along it then: a path that leaves another way ends it
        /// too (the base station closes where a stuck robot could not pass, and the way round
        /// may be little longer).
        ahead: Option<[f64; 2]>,
    },
    Done,
}

impl State {
    /// The mode the robot reports.
    pub fn wire(&self) -> RobotMode {
        match self {
            State::Holding { hold } => match hold {
                Hold::NoGoal | Hold::WaitingForPath | Hold::NoBase => RobotMode::Idle,
                _ => RobotMode::Stopped,
            },
            State::Following { .. } => RobotMode::Walking,
            State::ToProbePose { .. } => RobotMode::ApproachingProbe,
            State::AwaitingDecision { .. } => RobotMode::WaitingForApproval,
            State::Probing { .. } => RobotMode::Probing,
            State::Settling { .. } => RobotMode::Resuming,
            State::Stuck { .. } => RobotMode::Stuck,
            State::Done => RobotMode::Idle,
        }
    }

    /// Why the robot is in this state, for people.
    pub fn reason(&self) -> String {
        match self {
            State::Holding { hold } => hold.describe(),
            State::Following { blocked: None } => "following the path".into(),
            State::Following { blocked: Some(b) } => b.why.clone(),
            State::ToProbePose { target, .. } => format!(
                "going to a pose from which the arm reaches unprobed {} at ({:.2}, {:.2})",
                target.class.name(),
                target.spot.x,
                target.spot.y
            ),
            State::AwaitingDecision { probe, .. } => {
                format!("waiting for a decision on probe {}", probe.probe_id)
            }
            State::Probing { probe, .. } => format!("probing (probe {})", probe.probe_id),
            State::Settling { .. } => "settling after a probe".into(),
            State::Stuck { reason, .. } => format!("stuck: {reason}"),
            State::Done => "goal reached".into(),
        }
    }

    /// Whether the legs may move in this state (the motion layer decides how).
    pub fn moves(&self) -> bool {
        matches!(self, State::Following { .. } | State::ToProbePose { .. })
    }

    fn active(&self) -> bool {
        !matches!(
            self,
            State::Holding { .. } | State::Stuck { .. } | State::Done
        )
    }
}

/// How far along the base station's path [`Facts::path_ahead`] lies: about where the robot's
/// next body length goes.
pub const AHEAD_M: f64 = 1.0;

/// What the agent observed this tick, in the order it matters.
#[derive(Clone, Debug, PartialEq)]
pub struct Facts {
    /// The first reason to hold, if any (the agent checks link, stop, goal, path).
    pub hold: Option<Hold>,
    pub goal_reached: bool,
    /// The base station's path length from the robot, if it has a fresh one.
    pub path_m: Option<f64>,
    /// That path's point [`AHEAD_M`] along it, if it is that long.
    pub path_ahead: Option<[f64; 2]>,
    pub base_still: bool,
    /// Where the robot stands (odometry, metres): progress needs motion.
    pub position: [f64; 2],
}

/// What the motion layer reports in a moving state.
#[derive(Clone, Debug, PartialEq)]
pub enum MotionReport {
    /// A plan is being executed.
    Moving,
    /// Following: unprobed questionable ground on the path, and no cheap way round it.
    NeedProbe(ProbeTarget),
    /// Following: no motion makes progress (the reason, for people).
    Blocked(String),
    /// To a probe pose: the robot stands where the arm reaches the spot (the target, with the
    /// spot as chosen again from here).
    Arrived(ProbeTarget),
    /// To a probe pose: no safe pose reaches the spot.
    Unreachable(String),
    /// To a probe pose: no questionable ground at the spot any more (the map changed).
    Gone,
}

/// What happened.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    Tick(Facts),
    Motion(MotionReport),
    Decision {
        probe_id: u64,
        approved: bool,
        by: DecidedBy,
    },
    /// The arm took the probe.
    ArmStarted,
    /// The arm refused: `transient` (the base was still moving) or for good.
    ArmRefused {
        reason: String,
        transient: bool,
    },
    /// The probe read a force: its collapsibility (Eq. 5) and whether the robot can take it.
    ArmDone {
        collapsibility: f64,
        traversable: bool,
    },
    ArmFailed(String),
    /// A new goal from the base station.
    NewGoal,
    /// The operator resumed after a stop (also ends `Stuck`).
    Resumed,
}

/// What the agent must do.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    /// Send a probe request for `probe` to the base station.
    RequestProbe(Probe),
    /// Start the arm on `probe`.
    StartArm(Probe),
    /// Record the probe's verdict (the agent has the reading).
    RecordVerdict(Probe),
    /// Avoid the probe's region as if nothing held there (denied, or the arm failed).
    Deny { probe: Probe, why: String },
    /// Avoid the target's region and tell the base station no safe pose reaches it.
    ReportUnreachable { target: ProbeTarget, why: String },
    /// Tell the base station the state now, not at the next status period.
    StatusNow,
}

/// The progress monitor's memory.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Progress {
    best_m: f64,
    since: Nanos,
    /// Where the robot stood when it last made progress.
    at: [f64; 2],
    /// The remaining length and the position at the last tick: a length that jumps by more
    /// than the robot walked is a reroute; one that grows as the robot walks is walking away.
    last: Option<(f64, [f64; 2])>,
}

impl Progress {
    fn new(f: &Facts, now: Nanos) -> Progress {
        Progress {
            best_m: f.path_m.unwrap_or(f64::INFINITY),
            since: now,
            at: f.position,
            last: f.path_m.map(|m| (m, f.position)),
        }
    }
}

/// The machine: the state and the monitor that spans the active states.
#[derive(Clone, Debug)]
pub struct Mission {
    config: MissionConfig,
    state: State,
    progress: Option<Progress>,
    next_probe_id: u64,
    transitions: u64,
}

impl Mission {
    pub fn new(config: MissionConfig) -> Mission {
        Mission {
            config,
            state: State::Holding { hold: Hold::NoBase },
            progress: None,
            next_probe_id: 1,
            transitions: 0,
        }
    }

    pub fn state(&self) -> &State {
        &self.state
    }

    pub fn config(&self) -> &MissionConfig {
        &self.config
    }

    /// How many transitions the machine has made (for tests and the status).
    pub fn transitions(&self) -> u64 {
        self.transitions
    }

    /// Applies one event that happened at `now`; returns what the agent must do.
    pub fn handle(&mut self, now: Nanos, event: Event) -> Vec<Action> {
        let (next, mut actions, why) = transition(
            &self.config,
            now,
            &self.state,
            &event,
            &mut self.progress,
            &mut self.next_probe_id,
        );
        if let Some(next) = next {
            if std::mem::discriminant(&next) != std::mem::discriminant(&self.state)
                || next.reason() != self.state.reason()
            {
                info!(
                    from = ?self.state.wire(),
                    to = ?next.wire(),
                    reason = %next.reason(),
                    because = %why,
                    "mission"
                );
                self.transitions += 1;
                actions.push(Action::StatusNow);
            }
            if !next.active() {
                self.progress = None;
            }
            self.state = next;
        }
        actions
    }
}

/// The transition function: the next state (None: unchanged), the actions, and why (for the log).
fn transition(
    config: &MissionConfig,
    now: Nanos,
    state: &State,
    event: &Event,
    progress: &mut Option<Progress>,
    next_probe_id: &mut u64,
) -> (Option<State>, Vec<Action>, String) {
    let secs = Nanos::from_secs_f64;
    let none = |why: &str| (None, Vec::new(), why.to_owned());
    match (state, event) {
        // A probe under way finishes whatever else happens: the arm is on the ground and the
        // base stands still.
        (State::Probing { probe, started }, Event::Tick(f)) => {
            if started.is_none() && f.base_still {
                return (None, vec![Action::StartArm(*probe)], "base still".into());
            }
            none("")
        }
        (State::Probing { probe, .. }, Event::ArmStarted) => (
            Some(State::Probing {
                probe: *probe,
                started: Some(now),
            }),
            Vec::new(),
            "the arm started".into(),
        ),
        (
            State::Probing { .. },
            Event::ArmRefused {
                transient: true, ..
            },
        ) => none(""),
        (State::Probing { probe, .. }, Event::ArmRefused { reason, .. })
        | (State::Probing { probe, .. }, Event::ArmFailed(reason)) => deny_and_settle(
            now,
            config,
            *probe,
            format!("the arm failed ({reason}); the region is avoided"),
        ),
        (
            State::Probing { probe, .. },
            Event::ArmDone {
                traversable,
                collapsibility,
            },
        ) => {
            // A verdict is progress: the robot knows more than it did.
            if let Some(p) = progress {
                p.since = now;
            }
            (
                Some(State::Settling {
                    until: now + secs(config.settle_s),
                }),
                vec![Action::RecordVerdict(*probe)],
                format!(
                    "probe {} read C = {collapsibility:.2}: {}",
                    probe.probe_id,
                    if *traversable {
                        "the ground holds"
                    } else {
                        "the ground does not hold"
                    }
                ),
            )
        }

        // Holds come first in every other state (Done stays done).
        (State::Done, Event::NewGoal) => (
            Some(State::Following { blocked: None }),
            Vec::new(),
            "a new goal".into(),
        ),
        (State::Done, _) => none(""),
        (_, Event::Tick(f)) if f.hold.is_some() => {
            let hold = f.hold.clone().unwrap_or(Hold::NoBase);
            let mut actions = Vec::new();
            if let State::AwaitingDecision { probe, .. } = state {
                warn!(
                    probe = probe.probe_id,
                    "holding while a probe request waits; a decision that comes later is ignored"
                );
                let _ = &mut actions;
            }
            match state {
                State::Holding { hold: h } if h.same_kind(&hold) => none(""),
                _ => (
                    Some(State::Holding { hold: hold.clone() }),
                    actions,
                    hold.describe(),
                ),
            }
        }
        (_, Event::Tick(f)) if f.goal_reached && !matches!(state, State::Done) => {
            (Some(State::Done), Vec::new(), "the goal is reached".into())
        }

        (State::Holding { .. }, Event::Tick(f)) => {
            *progress = Some(Progress::new(f, now));
            (
                Some(State::Following { blocked: None }),
                Vec::new(),
                "nothing holds the robot any more".into(),
            )
        }

        (State::Stuck { path_m, ahead, .. }, Event::Tick(f)) => {
            let longer = match (path_m, f.path_m) {
                (Some(a), Some(b)) => (a - b).abs() > config.path_change_m,
                _ => false,
            };
            let elsewhere = match (ahead, f.path_ahead) {
                (Some(a), Some(b)) => (a[0] - b[0]).hypot(a[1] - b[1]) > config.progress_m,
                _ => false,
            };
            let changed = longer || elsewhere;
            if changed {
                *progress = Some(Progress::new(f, now));
                (
                    Some(State::Following { blocked: None }),
                    Vec::new(),
                    "the base station's path changed".into(),
                )
            } else {
                none("")
            }
        }
        (State::Stuck { .. }, Event::Resumed | Event::NewGoal) => (
            Some(State::Following { blocked: None }),
            Vec::new(),
            "resumed".into(),
        ),

        // The progress monitor, in every active state.
        (_, Event::Tick(f)) if state.active() => {
            let p = progress.get_or_insert_with(|| Progress::new(f, now));
            if let Some(m) = f.path_m {
                let moved = (f.position[0] - p.at[0]).hypot(f.position[1] - p.at[1]);
                // How much longer the way got since the last tick than the robot walked: a
                // reroute jumps; walking away from the goal (and back, rocking) does not.
                let jump = p.last.map_or(0.0, |(last_m, last_at)| {
                    m - last_m - (f.position[0] - last_at[0]).hypot(f.position[1] - last_at[1])
                });
                p.last = Some((m, f.position));
                if !p.best_m.is_finite() {
                    (p.best_m, p.since, p.at) = (m, now, f.position);
                } else if m > p.best_m + config.path_change_m && jump > config.progress_m {
                    // The base station rerouted to a longer way (the shorter one closed):
                    // progress counts along the new one, and the clock runs on.
                    p.best_m = m;
                } else if m < p.best_m - config.progress_m {
                    // Shorter: progress if the robot walked it (a path that merely flips
                    // between two ways while the robot stands is none).
                    p.best_m = m;
                    if moved >= config.progress_m {
                        (p.since, p.at) = (now, f.position);
                    }
                }
            }
            let left = || {
                f.path_m
                    .map_or_else(|| "unknown distance".into(), |m| format!("{m:.1} m"))
            };
            let reason = match state {
                State::Following {
                    blocked: Some(Blocked { why, since }),
                } if now - *since >= secs(config.blocked_stuck_after_s) => Some(format!(
                    "blocked for {:.0} s ({}; {} left)",
                    config.blocked_stuck_after_s,
                    why.strip_prefix("blocked: ").unwrap_or(why),
                    left()
                )),
                _ if now - p.since >= secs(config.stuck_after_s) => Some(format!(
                    "no progress toward the goal for {:.0} s ({} left)",
                    config.stuck_after_s,
                    left()
                )),
                _ => None,
            };
            if let Some(reason) = reason {
                return (
                    Some(State::Stuck {
                        reason: reason.clone(),
                        since: now,
                        path_m: f.path_m,
                        ahead: f.path_ahead,
                    }),
                    Vec::new(),
                    reason,
                );
            }
            tick_active(config, now, state)
        }

        (State::Following { blocked }, Event::Motion(report)) => match report {
            MotionReport::Moving if blocked.is_some() => (
                Some(State::Following { blocked: None }),
                Vec::new(),
                "a way on".into(),
            ),
            MotionReport::Blocked(why) if blocked.as_ref().map(|b| b.why.as_str()) != Some(why) => {
                (
                    Some(State::Following {
                        blocked: Some(Blocked {
                            why: why.clone(),
                            // Blocked for another reason is still blocked: the clock runs on.
                            since: blocked.as_ref().map_or(now, |b| b.since),
                        }),
                    }),
                    Vec::new(),
                    why.clone(),
                )
            }
            MotionReport::NeedProbe(target) => (
                Some(State::ToProbePose {
                    target: *target,
                    since: now,
                }),
                Vec::new(),
                format!(
                    "unprobed {} on the path at ({:.2}, {:.2})",
                    target.class.name(),
                    target.spot.x,
                    target.spot.y
                ),
            ),
            _ => none(""),
        },
        (State::ToProbePose { .. }, Event::Motion(MotionReport::Arrived(target))) => {
            let probe = Probe {
                probe_id: *next_probe_id,
                target: *target,
            };
            *next_probe_id += 1;
            (
                Some(State::AwaitingDecision {
                    probe,
                    asked_at: now,
                }),
                vec![Action::RequestProbe(probe)],
                "the arm reaches the spot from here".into(),
            )
        }
        (State::ToProbePose { .. }, Event::Motion(MotionReport::Gone)) => (
            Some(State::Following { blocked: None }),
            Vec::new(),
            "the ground at the probe spot is no longer questionable".into(),
        ),
        (State::ToProbePose { target, .. }, Event::Motion(MotionReport::Unreachable(why))) => (
            Some(State::Following { blocked: None }),
            vec![Action::ReportUnreachable {
                target: *target,
                why: why.clone(),
            }],
            format!("the probe spot is unreachable ({why}); the region is avoided"),
        ),
        (
            State::AwaitingDecision { probe, .. },
            Event::Decision {
                probe_id,
                approved,
                by,
            },
        ) if *probe_id == probe.probe_id => {
            if *approved {
                (
                    Some(State::Probing {
                        probe: *probe,
                        started: None,
                    }),
                    Vec::new(),
                    "approved".into(),
                )
            } else {
                let by = match by {
                    DecidedBy::Operator => "the operator",
                    DecidedBy::Timeout => "the approval timeout",
                    _ => "the policy",
                };
                let why = format!(
                    "probe {} denied by {by}; the region is avoided",
                    probe.probe_id
                );
                deny_and_settle(now, config, *probe, why)
            }
        }
        (_, Event::Decision { probe_id, .. }) => {
            warn!(
                probe = probe_id,
                "a decision for a probe that is not waiting: ignored"
            );
            none("")
        }
        (_, Event::NewGoal) => {
            *progress = None;
            none("")
        }
        _ => none(""),
    }
}

/// A probe that will not be taken (denied, or the arm failed): the region is avoided, and the
/// robot settles before it moves on.
fn deny_and_settle(
    now: Nanos,
    config: &MissionConfig,
    probe: Probe,
    why: String,
) -> (Option<State>, Vec<Action>, String) {
    (
        Some(State::Settling {
            until: now + Nanos::from_secs_f64(config.settle_s),
        }),
        vec![Action::Deny {
            probe,
            why: why.clone(),
        }],
        why,
    )
}

/// Timers of the active states, once the monitor has passed.
fn tick_active(
    config: &MissionConfig,
    now: Nanos,
    state: &State,
) -> (Option<State>, Vec<Action>, String) {
    let secs = Nanos::from_secs_f64;
    match state {
        State::ToProbePose { target, since } if now - *since >= secs(config.approach_timeout_s) => {
            let why = format!(
                "no pose reaching it within {:.0} s",
                config.approach_timeout_s
            );
            (
                Some(State::Following { blocked: None }),
                vec![Action::ReportUnreachable {
                    target: *target,
                    why: why.clone(),
                }],
                why,
            )
        }
        State::Settling { until } if now >= *until => (
            Some(State::Following { blocked: None }),
            Vec::new(),
            "settled".into(),
        ),
        _ => (None, Vec::new(), String::new()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn facts() -> Facts {
        Facts {
            hold: None,
            goal_reached: false,
            path_m: Some(10.0),
            path_ahead: Some([1.0, 0.0]),
            base_still: true,
            position: [0.0, 0.0],
        }
    }

    fn target() -> ProbeTarget {
        ProbeTarget {
            region_id: 3,
            class: SemanticClass::Plants,
            spot: Position::new(2.0, 1.0),
        }
    }

    fn at(s: f64) -> Nanos {
        Nanos::from_secs_f64(s)
    }

    fn tick(m: &mut Mission, now_s: f64, f: Facts) -> Vec<Action> {
        m.handle(at(now_s), Event::Tick(f))
    }

    /// The facts with `left` metres of path to go and the robot at (`x`, 0).
    fn on(left: f64, x: f64) -> Facts {
        Facts {
            path_m: Some(left),
            position: [x, 0.0],
            ..facts()
        }
    }

    /// A tick with `left` metres of path to go and the robot at (`x`, 0).
    fn tick_on(m: &mut Mission, now_s: f64, left: f64, x: f64) -> Vec<Action> {
        tick(m, now_s, on(left, x))
    }

    /// Ticks every 50 ms with `facts_at(t)` until the robot is `Stuck`, failing past `limit_s`;
    /// returns the time it got stuck.
    fn tick_until_stuck(
        m: &mut Mission,
        limit_s: f64,
        mut facts_at: impl FnMut(f64) -> Facts,
    ) -> f64 {
        let mut t = 0.0;
        while !matches!(m.state(), State::Stuck { .. }) {
            assert!(t < limit_s, "not stuck at {t} s");
            t += 0.05;
            tick(m, t, facts_at(t));
        }
        t
    }

    #[test]
    fn a_probe_runs_from_need_to_verdict() {
        let mut m = Mission::new(MissionConfig::default());
        tick(&mut m, 0.0, facts());
        assert!(matches!(m.state(), State::Following { .. }));
        m.handle(at(0.5), Event::Motion(MotionReport::NeedProbe(target())));
        assert!(matches!(m.state(), State::ToProbePose { .. }));
        let actions = m.handle(at(0.5), Event::Motion(MotionReport::Arrived(target())));
        let Some(Action::RequestProbe(probe)) = actions.first().cloned() else {
            panic!("{actions:?}");
        };
        assert_eq!(probe.probe_id, 1);
        m.handle(
            at(0.5),
            Event::Decision {
                probe_id: 1,
                approved: true,
                by: DecidedBy::Policy,
            },
        );
        // The arm starts once the base stands still.
        let actions = tick(
            &mut m,
            1.0,
            Facts {
                base_still: false,
                ..facts()
            },
        );
        assert!(actions.is_empty());
        let actions = tick(&mut m, 1.05, facts());
        assert_eq!(actions, vec![Action::StartArm(probe)]);
        m.handle(at(0.5), Event::ArmStarted);
        // Holds do not interrupt a probe.
        let actions = tick(
            &mut m,
            2.0,
            Facts {
                hold: Some(Hold::OperatorStop("operator".into())),
                ..facts()
            },
        );
        assert!(actions.is_empty());
        assert!(matches!(m.state(), State::Probing { .. }));
        let actions = m.handle(
            at(0.5),
            Event::ArmDone {
                collapsibility: 0.9,
                traversable: false,
            },
        );
        assert!(actions.contains(&Action::RecordVerdict(probe)));
        tick(&mut m, 4.0, facts());
        tick(&mut m, 4.6, facts());
        assert!(
            matches!(m.state(), State::Following { .. }),
            "{:?}",
            m.state()
        );
    }

    #[test]
    fn a_denial_avoids_the_region_and_walks_on() {
        let mut m = Mission::new(MissionConfig::default());
        tick(&mut m, 0.0, facts());
        m.handle(at(0.5), Event::Motion(MotionReport::NeedProbe(target())));
        m.handle(at(0.5), Event::Motion(MotionReport::Arrived(target())));
        let actions = m.handle(
            at(0.5),
            Event::Decision {
                probe_id: 1,
                approved: false,
                by: DecidedBy::Operator,
            },
        );
        assert!(
            matches!(actions.first(), Some(Action::Deny { .. })),
            "{actions:?}"
        );
        // A second decision for the same probe is ignored.
        assert!(
            m.handle(
                at(0.5),
                Event::Decision {
                    probe_id: 1,
                    approved: true,
                    by: DecidedBy::Operator,
                }
            )
            .is_empty()
        );
    }

    #[test]
    fn no_progress_ends_in_stuck_and_a_changed_path_ends_it() {
        let config = MissionConfig::default();
        let mut m = Mission::new(config.clone());
        tick(&mut m, 0.0, facts());
        // Blocked and standing: the same remaining length for the whole time.
        m.handle(
            at(0.5),
            Event::Motion(MotionReport::Blocked("boxed in".into())),
        );
        let mut t = 0.0;
        while t < config.stuck_after_s + 1.0 {
            t += 0.05;
            tick(&mut m, t, facts());
        }
        assert!(matches!(m.state(), State::Stuck { .. }), "{:?}", m.state());
        let before = m.transitions();
        // Ticking on changes nothing: no oscillation.
        for k in 0..200 {
            tick(&mut m, t + f64::from(k) * 0.05, facts());
        }
        assert_eq!(m.transitions(), before);
        // The base station found another way: a path 3 m longer.
        tick(
            &mut m,
            t + 20.0,
            Facts {
                path_m: Some(13.0),
                ..facts()
            },
        );
        assert!(matches!(m.state(), State::Following { .. }));
    }

    /// Blocked without a break for `blocked_stuck_after_s`: `Stuck` then, long before
    /// `stuck_after_s`; a motion in between starts the count anew.
    #[test]
    fn a_robot_blocked_for_long_is_stuck_at_once() {
        let config = MissionConfig::default();
        assert!(config.blocked_stuck_after_s < config.stuck_after_s / 2.0);
        let mut m = Mission::new(config.clone());
        tick(&mut m, 0.0, facts());
        let blocked = |m: &mut Mission, t: f64, why: &str| {
            m.handle(at(t), Event::Motion(MotionReport::Blocked(why.into())));
        };
        blocked(&mut m, 1.0, "blocked: a wall");
        let half = 1.0 + config.blocked_stuck_after_s / 2.0;
        // Moving again, then blocked: the count starts at the second block.
        let mut t = 1.0;
        while t < half {
            t += 0.05;
            tick(&mut m, t, facts());
        }
        m.handle(at(t), Event::Motion(MotionReport::Moving));
        let again = t;
        blocked(&mut m, again, "blocked: a wall");
        let mut t = again;
        while !matches!(m.state(), State::Stuck { .. }) {
            assert!(t < again + config.stuck_after_s, "not stuck at {t} s");
            t += 0.05;
            tick(&mut m, t, facts());
        }
        let stuck_at = t;
        assert!(
            (stuck_at - (again + config.blocked_stuck_after_s)).abs() < 0.1,
            "stuck at {stuck_at} s, blocked since {again} s"
        );
        let State::Stuck { reason, .. } = m.state() else {
            unreachable!()
        };
        assert!(reason.contains("a wall"), "{reason}");
    }

    #[test]
    fn a_change_of_reason_does_not_restart_the_blocked_clock() {
        let config = MissionConfig::default();
        let mut m = Mission::new(config.clone());
        tick(&mut m, 0.0, facts());
        let mut t = 0.0;
        let mut k = 0;
        while !matches!(m.state(), State::Stuck { .. }) {
            assert!(t < config.stuck_after_s, "not stuck at {t} s");
            t += 0.05;
            k += 1;
            // A new reason every second (a point on the path that moves as the map refreshes).
            if k % 20 == 1 {
                m.handle(
                    at(t),
                    Event::Motion(MotionReport::Blocked(format!("blocked: at {k}"))),
                );
            }
            tick(&mut m, t, facts());
        }
        assert!(
            (t - config.blocked_stuck_after_s).abs() < 0.2,
            "stuck at {t} s"
        );
    }

    /// The base station closed where the robot could not pass, and the way round it is about
    /// as long: a path that leaves elsewhere ends `Stuck` too; one that wobbles a little does
    /// not.
    #[test]
    fn a_path_that_leaves_another_way_ends_stuck() {
        let config = MissionConfig::default();
        let mut m = Mission::new(config.clone());
        let t = tick_until_stuck(&mut m, config.stuck_after_s + 1.0, |_| facts());
        let wobble = Facts {
            path_m: Some(10.2),
            path_ahead: Some([1.0, 0.1]),
            ..facts()
        };
        tick(&mut m, t + 1.0, wobble);
        assert!(matches!(m.state(), State::Stuck { .. }), "{:?}", m.state());
        let round = Facts {
            path_m: Some(10.4),
            path_ahead: Some([0.8, 0.6]),
            ..facts()
        };
        tick(&mut m, t + 2.0, round);
        assert!(
            matches!(m.state(), State::Following { .. }),
            "{:?}",
            m.state()
        );
    }

    #[test]
    fn progress_keeps_the_robot_going() {
        let config = MissionConfig::default();
        let mut m = Mission::new(config.clone());
        let mut t = 0.0;
        let mut left = 50.0;
        while t < 3.0 * config.stuck_after_s {
            t += 0.05;
            left -= 0.01;
            tick_on(&mut m, t, left, 50.0 - left);
        }
        assert!(matches!(m.state(), State::Following { .. }));
    }

    /// The base station closes the short way and routes the robot a longer one: walking the
    /// longer one is progress, although its remaining length stays above the best seen.
    #[test]
    fn walking_a_longer_reroute_is_progress() {
        let config = MissionConfig::default();
        let mut m = Mission::new(config.clone());
        let (mut t, mut left, mut x) = (0.0, 30.0, 0.0);
        while t < 10.0 {
            (t, left, x) = (t + 0.05, left - 0.02, x + 0.02);
            tick_on(&mut m, t, left, x);
        }
        // Rerouted: 30 m longer; the robot walks it at the same speed for three monitor spans.
        left += 30.0;
        while t < 10.0 + 3.0 * config.stuck_after_s {
            (t, left, x) = (t + 0.05, left - 0.02, x + 0.02);
            tick_on(&mut m, t, left, x);
        }
        assert!(
            matches!(m.state(), State::Following { .. }),
            "{:?}",
            m.state()
        );
    }

    /// A robot that rocks, walking 1.2 m away from the goal and back again (its remaining
    /// length growing and shrinking as it walks), makes no progress: walking away is not a
    /// reroute, so walking back is no new best (gate-08 seed 5 rocked so for 400 s).
    #[test]
    fn rocking_away_from_the_goal_and_back_is_no_progress() {
        let config = MissionConfig::default();
        let mut m = Mission::new(config.clone());
        let t = tick_until_stuck(&mut m, config.stuck_after_s + 5.0, |t| {
            // 0.4 m/s, 1.2 m each way: a 6 s cycle.
            let phase = (t % 6.0) / 3.0;
            let away = 1.2 * if phase < 1.0 { phase } else { 2.0 - phase };
            on(10.0 + away, -away)
        });
        assert!(t >= config.stuck_after_s - 0.1, "stuck at {t} s");
    }

    /// A path that flips between a short and a long way while the robot stands is no progress
    /// (the flips then end `Stuck` again, as any changed path does).
    #[test]
    fn a_path_flipping_between_two_ways_is_no_progress() {
        let config = MissionConfig::default();
        let mut m = Mission::new(config.clone());
        let t = tick_until_stuck(&mut m, config.stuck_after_s + 1.0, |t| {
            let long = (t / 2.0).floor() as i64 % 2 == 0;
            on(if long { 40.0 } else { 20.0 }, 0.0)
        });
        assert!(t >= config.stuck_after_s - 0.1, "stuck at {t} s");
    }

    #[test]
    fn holds_take_the_robot_off_its_task_and_back() {
        let mut m = Mission::new(MissionConfig::default());
        tick(&mut m, 0.0, facts());
        m.handle(at(0.5), Event::Motion(MotionReport::NeedProbe(target())));
        tick(
            &mut m,
            1.0,
            Facts {
                hold: Some(Hold::NoPath("walled in".into())),
                ..facts()
            },
        );
        assert_eq!(m.state().wire(), RobotMode::Stopped);
        // The same hold again is not a transition.
        let before = m.transitions();
        tick(
            &mut m,
            1.1,
            Facts {
                hold: Some(Hold::NoPath("walled in".into())),
                ..facts()
            },
        );
        assert_eq!(m.transitions(), before);
        tick(&mut m, 2.0, facts());
        assert!(matches!(m.state(), State::Following { .. }));
        tick(
            &mut m,
            3.0,
            Facts {
                goal_reached: true,
                ..facts()
            },
        );
        assert_eq!(m.state(), &State::Done);
        m.handle(at(0.5), Event::NewGoal);
        assert!(matches!(m.state(), State::Following { .. }));
    }
}
