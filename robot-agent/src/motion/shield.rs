//! The safety shield: the one gate between every velocity command (the local planner's, the
//! operator's teleop, anything else) and the legs. It trusts no planner: it plays the command
//! forward over a short horizon with the body's exact box and replaces a command whose sweep
//! would touch a hard cell of the [`ConstraintMap`] by a stop.
//!
//! The rule, the same that the local planner plans with ([`Motion::allowed`]):
//! - where the robot stands clear of every hard cell (the normal case), no pose of the sweep may
//!   touch one;
//! - where the robot stands near or on hard cells already (the map changed under it), no pose
//!   may bring the body into contact with a hard cell it does not overlap now, nor nearer one
//!   that lies beside it now than it stands (it may slide along it or move away), nor its
//!   margin over one it is not near now, and no foot may stand on a hard cell unless a foot has stood
//!   there before ([`FootTrail`]): ground that held a foot is known to hold one. The robot may
//!   move off bad ground, never onto more of it.

use std::collections::{HashSet, VecDeque};

use hardware::{Body, Pose2, VelocityCommand, wrap_angle};
use serde::{Deserialize, Serialize};

use super::constraints::{ConstraintMap, Sweep, Touch, reason};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShieldConfig {
    /// How far ahead a command is played: one control period, the latency of a real base, and
    /// its stopping time.
    pub horizon_s: f64,
    /// The body's box is grown by this on every side (odometry and map registration error).
    pub margin_m: f64,
    /// No body point moves more than this between two checked poses.
    pub step_m: f64,
}

impl Default for ShieldConfig {
    fn default() -> Self {
        Self {
            horizon_s: 0.3,
            margin_m: 0.015,
            step_m: 0.01,
        }
    }
}

impl ShieldConfig {
    pub fn sweep(&self) -> Sweep {
        Sweep {
            margin_m: self.margin_m,
            step_m: self.step_m,
        }
    }
}

/// Why the shield stopped a command.
#[derive(Clone, Debug, PartialEq)]
pub struct Blocked {
    /// After how long (seconds of the horizon) the sweep would touch the cell.
    pub after_s: f64,
    /// The centre of the cell.
    pub at_m: [f64; 2],
    pub reasons: u8,
}

impl std::fmt::Display for Blocked {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "would touch {} at ({:.2}, {:.2}) within {:.2} s",
            reason::describe(self.reasons),
            self.at_m[0],
            self.at_m[1],
            self.after_s
        )
    }
}

/// The world lattice cells the robot's feet have stood on lately (the newest `capacity`).
#[derive(Clone, Debug)]
pub struct FootTrail {
    resolution_m: f64,
    cells: HashSet<[i64; 2]>,
    order: VecDeque<[i64; 2]>,
    capacity: usize,
    last: Option<[[f64; 2]; 4]>,
}

impl FootTrail {
    pub fn new(resolution_m: f64, capacity: usize) -> FootTrail {
        FootTrail {
            resolution_m,
            cells: HashSet::new(),
            order: VecDeque::new(),
            capacity,
            last: None,
        }
    }

    fn cell(&self, p: [f64; 2]) -> [i64; 2] {
        [
            (p[0] / self.resolution_m).floor() as i64,
            (p[1] / self.resolution_m).floor() as i64,
        ]
    }

    fn insert(&mut self, cell: [i64; 2]) {
        if self.cells.insert(cell) {
            self.order.push_back(cell);
            while self.order.len() > self.capacity {
                if let Some(old) = self.order.pop_front() {
                    self.cells.remove(&old);
                }
            }
        }
    }

    /// Records the feet where they stand now, and every cell each crossed since the last record.
    pub fn record(&mut self, feet: [[f64; 2]; 4]) {
        let from = self.last.unwrap_or(feet);
        for (a, b) in from.iter().zip(&feet) {
            let d = (b[0] - a[0]).hypot(b[1] - a[1]);
            let n = (d / (self.resolution_m / 5.0)).ceil().max(1.0) as usize;
            for k in 0..=n {
                let t = k as f64 / n as f64;
                let c = self.cell([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
                self.insert(c);
            }
        }
        self.last = Some(feet);
    }

    pub fn contains(&self, cell: [i64; 2]) -> bool {
        self.cells.contains(&cell)
    }

    pub fn len(&self) -> usize {
        self.cells.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }
}

/// How a motion checks beyond its own sweep: what it may keep of what it touches at its start
/// (the box near hard cells, the feet on cells no foot may stand on), and how much wider than
/// its sweep it checks new contact.
///
/// The local planner checks its poses coarser than the shield (a body point moves up to half its
/// step between a shield pose and the planner's nearest), so it checks wider: new body contact
/// half the shield's step wider, each foot as a square of half its own step
/// ([`Allowance::for_planner`]). The shield, for its part, takes what the start touches as the
/// planner does ([`Allowance::of_planner`]). Then what the planner allows from a start, the
/// shield passes from it (property-tested): a shield that counted what the start touches with
/// its own narrower box refused a turn the planner had planned beside unprobed water, the robot
/// replanned the same turn, and stood replanning it for ever.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Allowance {
    /// The growth of the box whose hard cells at the start the motion may stay near (0: the
    /// sweep's own, its margin and half its step; the larger counts).
    pub near_m: f64,
    /// Half the side of the square round each foot whose cells count as under the feet at the
    /// start (0: the foot's own cell).
    pub foot_m: f64,
    /// Added to the half step by which the body's box is grown where new contact is checked.
    pub contact_slack_m: f64,
    /// Half the side of the square of cells each foot is checked on (0: the foot's own cell).
    pub foot_reach_m: f64,
    /// A hard cell the body does not overlap at the start but comes within this of (0: the
    /// sweep's half step plus `contact_slack_m`) may stay that near, and no nearer than it was
    /// (less `contact_tol_m`): the robot may slide along, or away from, a hard cell beside it.
    pub near_contact_m: f64,
    /// How much nearer than at the start such a cell may come (a shield behind a planner
    /// that checks it at coarser poses).
    pub contact_tol_m: f64,
}

impl Allowance {
    /// What a planner that plans with `planner` allows at the start, for the shield behind it
    /// whose step is `shield_step_m`.
    pub fn of_planner(planner: Sweep, shield_step_m: f64) -> Allowance {
        Allowance {
            near_m: planner.margin_m + planner.step_m / 2.0,
            foot_m: planner.step_m / 2.0,
            near_contact_m: planner.step_m / 2.0 + (shield_step_m / 2.0).max(0.0),
            // The planner checks such a cell at its own poses only: between two, the body may
            // pass nearer it by up to about half a step.
            contact_tol_m: 0.6 * planner.step_m,
            ..Allowance::default()
        }
    }

    /// The planner's own: [`Allowance::of_planner`], checked wide enough that a shield whose
    /// step is `shield_step_m` passes what it allows.
    pub fn for_planner(planner: Sweep, shield_step_m: f64) -> Allowance {
        Allowance {
            contact_slack_m: (shield_step_m / 2.0).max(0.0),
            foot_reach_m: planner.step_m / 2.0,
            contact_tol_m: 0.0,
            ..Allowance::of_planner(planner, shield_step_m)
        }
    }
}

/// What a motion may touch, given where it starts: the check shared by the shield and the local
/// planner.
pub struct Motion<'a> {
    sweep: Sweep,
    /// Hard cells the box grown by the sweep's margin touches at the start (sorted).
    start_near: Vec<Touch>,
    /// Hard cells the body itself overlaps at the start (sorted).
    start_contact: Vec<Touch>,
    /// The body's box at the start.
    start_box: hardware::OrientedBox,
    near_contact_m: f64,
    contact_tol_m: f64,
    /// The cells under the feet at the start (each foot's square of the allowance).
    start_feet: Vec<[i64; 2]>,
    trail: Option<&'a FootTrail>,
    scratch: Vec<Touch>,
    /// Added to the half step by which the body's box is grown where new contact is checked.
    contact_slack_m: f64,
    /// Half the side of the square of cells each foot is checked on (0: the foot's own cell).
    foot_reach_m: f64,
}

/// The lattice cells a square of half side `half_m` round `p` overlaps (the point's own cell
/// when `half_m` is 0).
fn cells_round(
    g: &terrain::grid_map::Geometry,
    p: [f64; 2],
    half_m: f64,
) -> impl Iterator<Item = [i64; 2]> {
    let res = g.resolution_m;
    let cell = |v: f64| (v / res).floor() as i64;
    let (x0, x1) = (cell(p[0] - half_m), cell(p[0] + half_m));
    let (y0, y1) = (cell(p[1] - half_m), cell(p[1] + half_m));
    (y0..=y1).flat_map(move |y| (x0..=x1).map(move |x| [x, y]))
}

impl<'a> Motion<'a> {
    /// The allowance of a motion that starts at `start`, with the feet's trail so far.
    pub fn from(
        map: &ConstraintMap,
        body: &Body,
        start: Pose2,
        sweep: Sweep,
        trail: Option<&'a FootTrail>,
    ) -> Motion<'a> {
        Motion::allowing(map, body, start, sweep, Allowance::default(), trail)
    }

    /// [`Motion::from`], but keeping what the start touches as `allowance` says (see
    /// [`Allowance`]).
    pub fn allowing(
        map: &ConstraintMap,
        body: &Body,
        start: Pose2,
        sweep: Sweep,
        allowance: Allowance,
        trail: Option<&'a FootTrail>,
    ) -> Motion<'a> {
        let g = map.geometry();
        let mut start_feet: Vec<[i64; 2]> = body
            .feet_at(start)
            .into_iter()
            .flat_map(|f| cells_round(g, f, allowance.foot_m.max(0.0)))
            .collect();
        start_feet.sort_unstable();
        start_feet.dedup();
        let mut m = Motion {
            sweep,
            start_near: Vec::new(),
            start_contact: Vec::new(),
            start_box: body.box_at(start, 0.0),
            near_contact_m: allowance.near_contact_m.max(0.0),
            contact_tol_m: allowance.contact_tol_m.max(0.0),
            start_feet,
            trail,
            scratch: Vec::new(),
            contact_slack_m: allowance.contact_slack_m.max(0.0),
            foot_reach_m: allowance.foot_reach_m.max(0.0),
        };
        let near = body.box_at(
            start,
            allowance.near_m.max(sweep.margin_m + sweep.step_m / 2.0),
        );
        if map.box_touches_hard(&near) {
            map.box_touches(&near, &mut m.start_near);
            m.start_near.sort_unstable();
            m.start_near.dedup();
            map.box_touches(&body.box_at(start, 0.0), &mut m.start_contact);
            m.start_contact.sort_unstable();
            m.start_contact.dedup();
        }
        m
    }

    /// Whether the robot stands clear of every hard cell, with the sweep's margin.
    pub fn starts_clear(&self) -> bool {
        self.start_near.is_empty()
    }

    pub fn sweep(&self) -> Sweep {
        self.sweep
    }

    /// Whether the body may stand at `pose` during this motion; on a refusal, the first cell
    /// that refuses it.
    ///
    /// A pose is allowed when its box, grown by the sweep's margin, touches no hard cell; or,
    /// for a robot that starts near or on hard cells, when the grown box touches none it did
    /// not touch at the start, the box grown by half a step (what the body can reach before the
    /// next pose is checked) touches none the body did not already overlap except those it lay
    /// as near at the start, each no nearer than then ([`Allowance::near_contact_m`]), and no
    /// foot stands on a hard cell where no foot has stood.
    pub fn allowed(&mut self, map: &ConstraintMap, body: &Body, pose: Pose2) -> Result<(), Touch> {
        self.check_pose(map, body, None, pose)
    }

    /// [`Motion::allowed`] for the pose that follows `prev` along the motion: a hard cell that
    /// lay beside the body at the start is also checked between the two (the body between
    /// checked poses may pass nearer it than at either). The shield checks so; the planner,
    /// which checks thousands of poses a plan, at its poses only, and the shield behind it
    /// allows for that ([`Allowance::contact_tol_m`]).
    pub fn allowed_from(
        &mut self,
        map: &ConstraintMap,
        body: &Body,
        prev: Pose2,
        pose: Pose2,
    ) -> Result<(), Touch> {
        self.check_pose(map, body, Some(prev), pose)
    }

    fn check_pose(
        &mut self,
        map: &ConstraintMap,
        body: &Body,
        prev: Option<Pose2>,
        pose: Pose2,
    ) -> Result<(), Touch> {
        let b = self.sweep.box_at(body, pose);
        if map.box_touches_hard(&b) {
            self.allowed_near_hard(map, body, prev, pose, &b)?;
        }
        self.feet_allowed(map, body, pose)
    }

    /// The feet: none may stand on a hard cell, or on ground no probe confirmed, unless a foot
    /// has stood there before (now or on its trail).
    pub fn feet_allowed(&self, map: &ConstraintMap, body: &Body, pose: Pose2) -> Result<(), Touch> {
        let g = map.geometry();
        for foot in body.feet_at(pose) {
            for cell in cells_round(g, foot, self.foot_reach_m) {
                let flags = g
                    .index_of_lattice(cell)
                    .map_or(reason::UNKNOWN, |i| map.flags(i));
                if flags == 0 {
                    continue;
                }
                let trodden = self.start_feet.binary_search(&cell).is_ok()
                    || self.trail.is_some_and(|t| t.contains(cell));
                if !trodden {
                    return Err(Touch {
                        cell,
                        reasons: flags,
                    });
                }
            }
        }
        Ok(())
    }

    /// The box of a robot that starts near or on hard cells: no new contact, no new margin.
    fn allowed_near_hard(
        &mut self,
        map: &ConstraintMap,
        body: &Body,
        prev: Option<Pose2>,
        pose: Pose2,
        b: &hardware::OrientedBox,
    ) -> Result<(), Touch> {
        let off_map = Touch {
            cell: map
                .geometry()
                .lattice_cell(terrain::grid_map::Position::new(pose.x_m, pose.y_m)),
            reasons: reason::UNKNOWN,
        };
        if !map.on_map(b) {
            return Err(off_map);
        }
        self.scratch.clear();
        map.box_touches(b, &mut self.scratch);
        if let Some(t) = self
            .scratch
            .iter()
            .find(|t| self.start_near.binary_search(t).is_err())
        {
            return Err(*t);
        }
        // New contact: a hard cell the body, grown by what it reaches before the next pose,
        // touches here and did not overlap at the start. One that lay as near at the start may
        // stay, no nearer (the robot slides along or away from the hard cell beside it: a check
        // of the grown box against the body's own outline at the start refused every motion,
        // away too, beside a cell that had just turned hard, and hemmed the robot in a ford).
        let grow = self.sweep.step_m / 2.0 + self.contact_slack_m;
        let near = self.near_contact_m.max(grow);
        let body_box = body.box_at(pose, grow);
        let plain = body.box_at(pose, 0.0);
        self.scratch.clear();
        map.box_touches(&body_box, &mut self.scratch);
        let g = map.geometry();
        let res = g.resolution_m;
        let circumscribed = body.circumscribed_radius_m();
        if let Some(t) = self.scratch.iter().find(|t| {
            if self.start_contact.binary_search(t).is_ok() {
                return false;
            }
            let c = g.lattice_centre(t.cell);
            let s0 = self.start_box.clearance_to_square(c, res);
            let floor = s0 - self.contact_tol_m - 1e-9;
            if s0 >= near || plain.clearance_to_square(c, res) < floor {
                return true;
            }
            // Between the checked poses: the clearance changes by at most about as much as
            // the body's points move (a little more for the box's corners as it turns), so
            // poses checked `substep` apart keep it within `dip` of the start's, and off the
            // cell: half the start's clearance, at most 1 mm.
            let Some(prev) = prev else {
                return false;
            };
            let travel = pose.distance_to(prev)
                + wrap_angle(pose.heading_rad - prev.heading_rad).abs() * circumscribed;
            let dip = (s0 / 2.0).min(1e-3);
            let substep = (2.0 * dip / 1.2).max(5e-5);
            let n = (travel / substep).ceil() as usize;
            (1..n).any(|k| {
                let q = interpolate(prev, pose, k as f64 / n as f64);
                body.box_at(q, 0.0).clearance_to_square(c, res) < floor - dip
            })
        }) {
            return Err(*t);
        }
        Ok(())
    }
}

/// The pose a fraction `t` of the way from `a` to `b` (position and heading, the short way).
fn interpolate(a: Pose2, b: Pose2, t: f64) -> Pose2 {
    Pose2::new(
        a.x_m + t * (b.x_m - a.x_m),
        a.y_m + t * (b.y_m - a.y_m),
        a.heading_rad + t * wrap_angle(b.heading_rad - a.heading_rad),
    )
}

/// The shield (see the module documentation).
pub struct Shield {
    config: ShieldConfig,
    /// What a command may keep of what the robot touches where it stands (see [`Allowance`]).
    allowance: Allowance,
    poses: Vec<Pose2>,
    stops: u64,
}

impl Shield {
    pub fn new(config: ShieldConfig) -> Shield {
        Shield {
            allowance: Allowance::default(),
            config,
            poses: Vec::new(),
            stops: 0,
        }
    }

    /// The shield behind a planner that plans with `planner`'s sweep: near hard cells, it
    /// allows what that planner's rule allows from the same start (see [`Motion::allowing`]).
    pub fn behind_planner(config: ShieldConfig, planner: Sweep) -> Shield {
        Shield {
            allowance: Allowance::of_planner(planner, config.step_m),
            ..Shield::new(config)
        }
    }

    pub fn config(&self) -> &ShieldConfig {
        &self.config
    }

    /// How many commands the shield has replaced by a stop.
    pub fn stops(&self) -> u64 {
        self.stops
    }

    /// Counts a stop made on the shield's word elsewhere (a driver that tried slower commands
    /// first).
    pub fn count_stop(&mut self) {
        self.stops += 1;
    }

    /// Checks `cmd` (clamped to the body's limits, as the base clamps it) from `pose`, with the
    /// feet's trail so far.
    pub fn check(
        &mut self,
        cmd: VelocityCommand,
        pose: Pose2,
        body: &Body,
        map: &ConstraintMap,
        trail: Option<&FootTrail>,
    ) -> Result<(), Blocked> {
        let cmd = body.clamp(cmd);
        if cmd == VelocityCommand::STOP {
            return Ok(());
        }
        let sweep = self.config.sweep();
        let mut motion = Motion::allowing(map, body, pose, sweep, self.allowance, trail);
        self.poses.clear();
        sweep.poses(body, pose, cmd, self.config.horizon_s, &mut self.poses);
        let n = self.poses.len();
        let mut prev = pose;
        for (k, p) in self.poses.iter().enumerate() {
            let checked = motion.allowed_from(map, body, prev, *p);
            prev = *p;
            if let Err(t) = checked {
                return Err(Blocked {
                    after_s: self.config.horizon_s * (k + 1) as f64 / n as f64,
                    at_m: map.geometry().lattice_centre(t.cell),
                    reasons: t.reasons,
                });
            }
        }
        Ok(())
    }

    /// The command if it passes, else a stop (counted).
    pub fn filter(
        &mut self,
        cmd: VelocityCommand,
        pose: Pose2,
        body: &Body,
        map: &ConstraintMap,
        trail: Option<&FootTrail>,
    ) -> (VelocityCommand, Option<Blocked>) {
        match self.check(cmd, pose, body, map, trail) {
            Ok(()) => (body.clamp(cmd), None),
            Err(b) => {
                self.stops += 1;
                (VelocityCommand::STOP, Some(b))
            }
        }
    }
}
