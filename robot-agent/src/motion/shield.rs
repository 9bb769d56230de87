//! The safety shield: the one gate between every velocity command (the local planner's, the
//! operator's teleop, anything else) and the legs. It trusts no planner: it plays the command
//! forward over a short horizon with the body's exact box and replaces a command whose sweep
//! would touch a hard cell of the [`ConstraintMap`] by a stop.
//!
//! The rule, the same that the local planner plans with ([`Motion::allowed`]):
//! - where the robot stands clear of every hard cell (the normal case), no pose of the sweep may
//!   touch one;
//! - where the robot stands near or on hard cells already (the map changed under it), no pose
//!   may bring the body into contact with a hard cell it does not overlap now, nor its margin
//!   over one it is not near now, and no foot may stand on a hard cell unless a foot has stood
//!   there before ([`FootTrail`]): ground that held a foot is known to hold one. The robot may
//!   move off bad ground, never onto more of it.

use std::collections::{HashSet, VecDeque};

use hardware::{Body, Pose2, VelocityCommand};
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

/// What a motion may touch, given where it starts: the check shared by the shield and the local
/// planner.
pub struct Motion<'a> {
    sweep: Sweep,
    /// Hard cells the box grown by the sweep's margin touches at the start (sorted).
    start_near: Vec<Touch>,
    /// Hard cells the body itself overlaps at the start (sorted).
    start_contact: Vec<Touch>,
    /// The cells under the feet at the start.
    start_feet: [[i64; 2]; 4],
    trail: Option<&'a FootTrail>,
    scratch: Vec<Touch>,
    /// Added to the half step by which the body's box is grown where new contact is checked.
    contact_slack_m: f64,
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
        Motion::allowing(map, body, start, sweep, 0.0, trail)
    }

    /// [`Motion::from`], but with the cells near the start (which the motion may stay near)
    /// taken with the box grown by `allowance_m` rather than by the sweep's own growth (its
    /// margin and half its step; the larger of the two counts). The shield takes them as the
    /// local planner does: with the planner's growth, wider than its own. A planner that plans from a start near hard cells may keep
    /// the body near every cell its own wider box touched at the start; a shield that counted
    /// only the cells its narrower box touched refused such a plan, as the body came near a
    /// cell it had not been near "at the start" by the shield's count, and the robot stood
    /// replanning the same plan for ever.
    pub fn allowing(
        map: &ConstraintMap,
        body: &Body,
        start: Pose2,
        sweep: Sweep,
        allowance_m: f64,
        trail: Option<&'a FootTrail>,
    ) -> Motion<'a> {
        let g = map.geometry();
        let feet = body
            .feet_at(start)
            .map(|f| g.lattice_cell(terrain::grid_map::Position::new(f[0], f[1])));
        let mut m = Motion {
            sweep,
            start_near: Vec::new(),
            start_contact: Vec::new(),
            start_feet: feet,
            trail,
            scratch: Vec::new(),
            contact_slack_m: 0.0,
        };
        let near = body.box_at(start, allowance_m.max(sweep.margin_m + sweep.step_m / 2.0));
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

    /// This motion, with new body contact near hard cells checked on the box grown by
    /// `slack_m` more than half a step. The planner's poses lie up to half its step from those
    /// the shield checks, and the shield grows the body by half its own step: a planner that
    /// grows by that much more refuses every contact the shield would, and the shield passes
    /// the plans it makes (property-tested).
    pub fn with_contact_slack(mut self, slack_m: f64) -> Motion<'a> {
        self.contact_slack_m = slack_m.max(0.0);
        self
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
    /// next pose is checked) touches none the body did not already overlap, and no foot stands
    /// on a hard cell where no foot has stood.
    pub fn allowed(&mut self, map: &ConstraintMap, body: &Body, pose: Pose2) -> Result<(), Touch> {
        let b = self.sweep.box_at(body, pose);
        if map.box_touches_hard(&b) {
            self.allowed_near_hard(map, body, pose, &b)?;
        }
        self.feet_allowed(map, body, pose)
    }

    /// The feet: none may stand on a hard cell, or on ground no probe confirmed, unless a foot
    /// has stood there before (now or on its trail).
    pub fn feet_allowed(&self, map: &ConstraintMap, body: &Body, pose: Pose2) -> Result<(), Touch> {
        let g = map.geometry();
        for foot in body.feet_at(pose) {
            let cell = g.lattice_cell(terrain::grid_map::Position::new(foot[0], foot[1]));
            let flags = g
                .index_of_lattice(cell)
                .map_or(reason::UNKNOWN, |i| map.flags(i));
            if flags == 0 {
                continue;
            }
            let trodden =
                self.start_feet.contains(&cell) || self.trail.is_some_and(|t| t.contains(cell));
            if !trodden {
                return Err(Touch {
                    cell,
                    reasons: flags,
                });
            }
        }
        Ok(())
    }

    /// The box of a robot that starts near or on hard cells: no new contact, no new margin.
    fn allowed_near_hard(
        &mut self,
        map: &ConstraintMap,
        body: &Body,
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
        let body_box = body.box_at(pose, self.sweep.step_m / 2.0 + self.contact_slack_m);
        self.scratch.clear();
        map.box_touches(&body_box, &mut self.scratch);
        if let Some(t) = self
            .scratch
            .iter()
            .find(|t| self.start_contact.binary_search(t).is_err())
        {
            return Err(*t);
        }
        Ok(())
    }
}

/// The shield (see the module documentation).
pub struct Shield {
    config: ShieldConfig,
    /// The growth of the box whose cells near the start a command may stay near
    /// ([`Motion::allowing`]; 0: the shield's own).
    allowance_m: f64,
    poses: Vec<Pose2>,
    stops: u64,
}

impl Shield {
    pub fn new(config: ShieldConfig) -> Shield {
        Shield {
            allowance_m: 0.0,
            config,
            poses: Vec::new(),
            stops: 0,
        }
    }

    /// The shield behind a planner that plans with `planner`'s sweep: near hard cells, it
    /// allows what that planner's rule allows from the same start (see [`Motion::allowing`]).
    pub fn behind_planner(config: ShieldConfig, planner: Sweep) -> Shield {
        Shield {
            allowance_m: planner.margin_m + planner.step_m / 2.0,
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
        let mut motion = Motion::allowing(map, body, pose, sweep, self.allowance_m, trail);
        self.poses.clear();
        sweep.poses(body, pose, cmd, self.config.horizon_s, &mut self.poses);
        let n = self.poses.len();
        for (k, p) in self.poses.iter().enumerate() {
            if let Err(t) = motion.allowed(map, body, *p) {
                let res = map.geometry().resolution_m;
                return Err(Blocked {
                    after_s: self.config.horizon_s * (k + 1) as f64 / n as f64,
                    at_m: [
                        (t.cell[0] as f64 + 0.5) * res,
                        (t.cell[1] as f64 + 0.5) * res,
                    ],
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
