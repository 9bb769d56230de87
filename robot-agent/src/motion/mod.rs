//! The robot's motion layer, pure (no I/O, time passed in): the hard constraints over the local
//! map ([`constraints`]), a cost-to-go field ([`field`]) that turns the base station's path into
//! guidance, the local planner ([`local_planner`], Hybrid A* with the body's box swept along
//! every primitive), the plan's execution ([`Driver`]) and the safety shield ([`shield`]), the
//! only gate to the legs.
//!
//! ```text
//! local map + probing + fence ─► ConstraintMap ─┬─► CostField (guidance) ─► LocalPlanner ─► plan
//!                                               │                                         │
//!                                               └──────────► Shield ◄── command ◄── Driver ┘
//! ```

pub mod constraints;
pub mod field;
pub mod local_planner;
pub mod shield;

use hardware::{Body, Pose2, VelocityCommand};
use serde::{Deserialize, Serialize};
use terrain::grid_map::Position;

use constraints::{ConstraintMap, reason};
use field::CostField;
use local_planner::{LocalPlan, LocalPlanner, Target};
use shield::{Blocked, FootTrail, Shield};

/// A point of the base station's path as the local planner sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathSample {
    /// Metres along the path from the point nearest the robot.
    pub s_m: f64,
    pub point: [f64; 2],
    /// Metres of path left to the goal from here.
    pub remaining_m: f64,
}

/// Samples `path` every `step_m` from the point nearest `from` to its end.
pub fn sample_path(path: &[[f64; 2]], from: [f64; 2], step_m: f64) -> Vec<PathSample> {
    let mut out = Vec::new();
    if path.is_empty() {
        return out;
    }
    if path.len() == 1 {
        out.push(PathSample {
            s_m: 0.0,
            point: path[0],
            remaining_m: 0.0,
        });
        return out;
    }
    let Some(best) = protocol::nearest_on_polyline(path, from) else {
        return out;
    };
    let (seg, t, _) = best;
    let seg_len = |i: usize| (path[i + 1][0] - path[i][0]).hypot(path[i + 1][1] - path[i][1]);
    let total: f64 = (seg..path.len() - 1).map(seg_len).sum::<f64>() - t * seg_len(seg);
    let mut s = 0.0;
    let mut i = seg;
    let mut along = t * seg_len(seg);
    loop {
        let len = seg_len(i);
        while along <= len + 1e-9 {
            let u = if len > 0.0 { along / len } else { 0.0 };
            let (a, b) = (path[i], path[i + 1]);
            out.push(PathSample {
                s_m: s,
                point: [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])],
                remaining_m: (total - s).max(0.0),
            });
            along += step_m;
            s += step_m;
        }
        along -= len;
        i += 1;
        if i + 1 >= path.len() {
            break;
        }
    }
    let last = path[path.len() - 1];
    if out
        .last()
        .is_none_or(|p| (p.point[0] - last[0]).hypot(p.point[1] - last[1]) > 1e-6)
    {
        out.push(PathSample {
            s_m: total,
            point: last,
            remaining_m: 0.0,
        });
    }
    out
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriverConfig {
    /// Replan when the robot is this far off the plan's predicted pose.
    pub max_deviation_m: f64,
    pub max_deviation_deg: f64,
    /// A local plan may cost this many times the guidance's own length to the same place (plus
    /// `detour_extra_m`) before the probing planner prefers to probe what blocks the path.
    pub detour_factor: f64,
    pub detour_extra_m: f64,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            max_deviation_m: 0.08,
            max_deviation_deg: 8.0,
            detour_factor: 1.5,
            detour_extra_m: 1.0,
        }
    }
}

/// What the driver is asked to reach.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Aim {
    /// Follow the guidance: reach the cost-to-go `level` (the path's remaining length at a point
    /// a horizon ahead), or the goal itself when it is in view.
    Guidance {
        level: f32,
        goal: Option<([f64; 2], f64)>,
    },
    /// A pose from which the arm reaches `spot`, or one of the other spots given with
    /// [`Driver::set_probe_spots`] (ground that would do as well).
    Probe { spot: [f64; 2] },
}

/// A plan being executed.
#[derive(Clone, Debug)]
struct Active {
    plan: LocalPlan,
    /// Seconds of the plan done.
    done_s: f64,
    aim: Aim,
}

/// What became of a request to plan.
#[derive(Clone, Debug, PartialEq)]
pub enum Planned {
    /// A plan that reaches the aim, of this cost.
    Complete { cost: f32 },
    /// A plan toward the aim that does not reach it (the nearest the search got).
    Partial,
    /// No motion makes progress.
    Nothing,
}

/// Executes local plans: one command per control tick, slowed where the shield wants it, and
/// every command through the shield.
pub struct Driver {
    pub body: Body,
    pub config: DriverConfig,
    planner: LocalPlanner,
    shield: Shield,
    active: Option<Active>,
    /// Why the last command was stopped by the shield, if it was.
    last_block: Option<Blocked>,
    plans: u64,
    /// Where the feet have stood lately.
    trail: FootTrail,
    /// The spots a probe aim may reach (its own spot first).
    probe_spots: Vec<[f64; 2]>,
}

impl Driver {
    pub fn new(
        body: Body,
        config: DriverConfig,
        planner: local_planner::LocalPlannerConfig,
        shield: shield::ShieldConfig,
    ) -> Driver {
        Driver {
            body,
            config,
            planner: LocalPlanner::behind_shield(planner.clone(), shield.step_m),
            shield: Shield::behind_planner(shield, planner.sweep()),
            active: None,
            last_block: None,
            plans: 0,
            // About 40 m of walking: four feet, a cell every 5 cm.
            trail: FootTrail::new(0.05, 4 * 800),
            probe_spots: Vec::new(),
        }
    }

    /// The spots, besides its own, that a probe aim may reach.
    pub fn set_probe_spots(&mut self, spots: &[[f64; 2]]) {
        self.probe_spots.clear();
        self.probe_spots.extend_from_slice(spots);
    }

    /// Records where the feet stand now (each control tick).
    pub fn record_feet(&mut self, pose: Pose2) {
        self.trail.record(self.body.feet_at(pose));
    }

    pub fn trail(&self) -> &FootTrail {
        &self.trail
    }

    pub fn planner_config(&self) -> &local_planner::LocalPlannerConfig {
        self.planner.config()
    }

    /// What the last search did (see [`local_planner::Search`]).
    pub fn last_search(&self) -> local_planner::Search {
        self.planner.last_search()
    }

    pub fn shield_stops(&self) -> u64 {
        self.shield.stops()
    }

    pub fn plans(&self) -> u64 {
        self.plans
    }

    pub fn last_block(&self) -> Option<&Blocked> {
        self.last_block.as_ref()
    }

    pub fn plan(&self) -> Option<&LocalPlan> {
        self.active.as_ref().map(|a| &a.plan)
    }

    /// The aim of the plan being executed.
    pub fn aim(&self) -> Option<Aim> {
        self.active.as_ref().map(|a| a.aim)
    }

    /// Seconds of the active plan left (0 without one).
    pub fn remaining_s(&self) -> f64 {
        self.active
            .as_ref()
            .map_or(0.0, |a| (a.plan.duration_s() - a.done_s).max(0.0))
    }

    /// Whether a plan is being executed, and it has this aim.
    pub fn executing(&self, aim: &Aim) -> bool {
        self.active.as_ref().is_some_and(|a| &a.aim == aim)
    }

    /// The plan is done (every segment executed).
    pub fn finished(&self) -> bool {
        self.active
            .as_ref()
            .is_none_or(|a| a.done_s >= a.plan.duration_s() - 1e-9)
    }

    /// The active plan reaches its aim.
    pub fn complete(&self) -> bool {
        self.active.as_ref().is_some_and(|a| a.plan.complete)
    }

    pub fn clear(&mut self) {
        self.active = None;
    }

    /// Plans from `pose` toward `aim` and makes the plan active (or clears it).
    pub fn replan(
        &mut self,
        map: &ConstraintMap,
        field: &CostField,
        pose: Pose2,
        aim: Aim,
    ) -> Planned {
        let mut spots = std::mem::take(&mut self.probe_spots);
        let target = match aim {
            Aim::Guidance {
                goal: Some((point, radius_m)),
                ..
            } => Target::Near { point, radius_m },
            Aim::Guidance { level, .. } => Target::Level(level),
            Aim::Probe { spot } => {
                if !spots.contains(&spot) {
                    spots.insert(0, spot);
                }
                Target::ArmReach { spots: &spots }
            }
        };
        self.plans += 1;
        let planned = self
            .planner
            .plan(map, &self.body, pose, field, &target, Some(&self.trail));
        self.probe_spots = spots;
        match planned {
            Some(plan) => {
                let result = if plan.complete {
                    Planned::Complete { cost: plan.cost }
                } else {
                    Planned::Partial
                };
                self.active = Some(Active {
                    plan,
                    done_s: 0.0,
                    aim,
                });
                result
            }
            None => {
                self.active = None;
                Planned::Nothing
            }
        }
    }

    /// Why no primitive leaves `pose` (see [`LocalPlanner::refusals`]), for people: one entry
    /// per refused primitive, "v/w: reasons at (x, y) after d m".
    pub fn refusals(&mut self, map: &ConstraintMap, pose: Pose2) -> Vec<String> {
        self.planner
            .refusals(map, &self.body, pose, Some(&self.trail))
            .into_iter()
            .map(|(cmd, refused)| match refused {
                None => format!(
                    "{:+.2}/{:+.2}: allowed",
                    cmd.forward_mps, cmd.yaw_rate_radps
                ),
                Some((p, t)) => {
                    let [x, y] = map.geometry().lattice_centre(t.cell);
                    format!(
                        "{:+.2}/{:+.2}: {} at ({x:.3}, {y:.3}) after {:.3} m",
                        cmd.forward_mps,
                        cmd.yaw_rate_radps,
                        reason::describe(t.reasons),
                        p.distance_to(pose)
                    )
                }
            })
            .collect()
    }

    /// A plan on another map (the relaxed one of the probing planner), not made active.
    pub fn plan_on(
        &mut self,
        map: &ConstraintMap,
        field: &CostField,
        pose: Pose2,
        aim: Aim,
    ) -> Option<LocalPlan> {
        let target = match aim {
            Aim::Guidance {
                goal: Some((point, radius_m)),
                ..
            } => Target::Near { point, radius_m },
            Aim::Guidance { level, .. } => Target::Level(level),
            Aim::Probe { spot } => Target::Near {
                point: spot,
                radius_m: self.body.arm.max_reach_m,
            },
        };
        self.planner
            .plan(map, &self.body, pose, field, &target, Some(&self.trail))
    }

    /// The first hard cell of `map` that the body, swept along `plan` with the shield's margin,
    /// would touch, with that pose (None: the plan touches none).
    pub fn first_touch(
        &self,
        map: &ConstraintMap,
        plan: &LocalPlan,
        sweep: constraints::Sweep,
    ) -> Option<(Pose2, Vec<constraints::Touch>)> {
        let mut poses = Vec::new();
        let mut pose = plan.start;
        let motion = shield::Motion::from(map, &self.body, plan.start, sweep, Some(&self.trail));
        for seg in &plan.segments {
            poses.clear();
            sweep.poses(&self.body, pose, seg.cmd, seg.duration_s, &mut poses);
            for p in &poses {
                let b = sweep.box_at(&self.body, *p);
                if map.box_touches_hard(&b) {
                    let mut touches = Vec::new();
                    map.box_touches(&b, &mut touches);
                    return Some((*p, touches));
                }
                // A foot on ground no probe confirmed (where the box may reach over it).
                if let Err(touch) = motion.feet_allowed(map, &self.body, *p) {
                    return Some((*p, vec![touch]));
                }
            }
            pose = *poses.last().unwrap_or(&pose);
        }
        None
    }

    /// Whether the rest of the active plan is still allowed on `map` from where the plan says
    /// the robot is.
    pub fn still_valid(&mut self, map: &ConstraintMap) -> bool {
        let Some(active) = &self.active else {
            return false;
        };
        let sweep = self.planner.config().sweep();
        let start = active.plan.pose_at(active.done_s);
        let mut motion = shield::Motion::allowing(
            map,
            &self.body,
            start,
            sweep,
            self.planner.allowance(),
            Some(&self.trail),
        );
        let mut poses = Vec::new();
        let mut t = 0.0;
        for seg in &active.plan.segments {
            let (from, to) = (t, t + seg.duration_s);
            t = to;
            if to <= active.done_s {
                continue;
            }
            let from_pose = active.plan.pose_at(from.max(active.done_s));
            sweep.poses(
                &self.body,
                from_pose,
                seg.cmd,
                to - from.max(active.done_s),
                &mut poses,
            );
        }
        poses
            .iter()
            .all(|p| motion.allowed(map, &self.body, *p).is_ok())
    }

    /// How far the robot is off the plan (metres, radians); None without a plan.
    pub fn deviation(&self, pose: Pose2) -> Option<(f64, f64)> {
        let a = self.active.as_ref()?;
        let expected = a.plan.pose_at(a.done_s);
        Some((
            expected.distance_to(pose),
            hardware::wrap_angle(expected.heading_rad - pose.heading_rad).abs(),
        ))
    }

    /// Whether the robot has drifted off the plan far enough to replan.
    pub fn off_plan(&self, pose: Pose2) -> bool {
        self.deviation(pose).is_some_and(|(d, a)| {
            d > self.config.max_deviation_m || a > self.config.max_deviation_deg.to_radians()
        })
    }

    /// The command for the next `dt_s`, through the shield. The plan advances by what was
    /// commanded; a command the shield refuses stops the robot (and the plan waits).
    pub fn command(&mut self, pose: Pose2, map: &ConstraintMap, dt_s: f64) -> VelocityCommand {
        self.last_block = None;
        let Some(active) = &mut self.active else {
            return VelocityCommand::STOP;
        };
        // The segment under way, and what is left of it.
        let mut t = 0.0;
        let mut current = None;
        for seg in &active.plan.segments {
            if active.done_s < t + seg.duration_s - 1e-9 {
                current = Some((*seg, t + seg.duration_s - active.done_s));
                break;
            }
            t += seg.duration_s;
        }
        let Some((seg, left_s)) = current else {
            return VelocityCommand::STOP;
        };
        // Never run past the segment's end within one period: the next segment's command
        // takes over there.
        let mut scale = (left_s / dt_s).min(1.0);
        let mut last = None;
        for _ in 0..4 {
            let cmd = VelocityCommand {
                forward_mps: seg.cmd.forward_mps * scale,
                yaw_rate_radps: seg.cmd.yaw_rate_radps * scale,
            };
            match self
                .shield
                .check(cmd, pose, &self.body, map, Some(&self.trail))
            {
                Ok(()) => {
                    active.done_s += scale * dt_s;
                    return cmd;
                }
                Err(b) => last = Some(b),
            }
            // Slower, so that the shield's horizon ends nearer the planned sweep.
            scale /= 2.0;
        }
        self.shield.count_stop();
        self.last_block = last;
        VelocityCommand::STOP
    }

    /// Any command (teleop, a test) through the shield alone.
    pub fn shielded(
        &mut self,
        cmd: VelocityCommand,
        pose: Pose2,
        map: &ConstraintMap,
    ) -> (VelocityCommand, Option<Blocked>) {
        self.shield
            .filter(cmd, pose, &self.body, map, Some(&self.trail))
    }
}

/// The first unprobed questionable ground that a body walking `samples` (from the robot on, up
/// to `distance_m` along) would touch, or its feet stand on (`reason::FOOTHOLD`): the region's
/// cell nearest the path there, and how far along. The body is taken as a disc of `radius_m`
/// around each sample.
pub fn first_unprobed_on_path(
    map: &ConstraintMap,
    samples: &[PathSample],
    radius_m: f64,
    distance_m: f64,
) -> Option<(PathSample, Position)> {
    let g = map.geometry();
    for s in samples.iter().take_while(|s| s.s_m <= distance_m) {
        let centre = Position::new(s.point[0], s.point[1]);
        let hit = g
            .circle_indices(centre, radius_m)
            .filter(|&i| map.flags(i) & (reason::UNPROBED | reason::FOOTHOLD) != 0)
            .map(|i| g.position_of(i))
            .min_by(|a, b| a.distance_to(centre).total_cmp(&b.distance_to(centre)));
        if let Some(p) = hit {
            return Some((*s, p));
        }
    }
    None
}

/// Seeds for the guidance field: every path sample on a passable cell, at its remaining length.
pub fn guidance_seeds(map: &ConstraintMap, samples: &[PathSample], out: &mut Vec<(usize, f32)>) {
    out.clear();
    let g = map.geometry();
    for s in samples {
        if let Some(i) = g.index_of(Position::new(s.point[0], s.point[1])) {
            out.push((g.linear(i), s.remaining_m as f32));
        }
    }
}

/// Seeds for a probe: every cell whose centre lies at a reach from `spot` that the arm covers
/// with margin, at zero cost.
pub fn probe_seeds(
    map: &ConstraintMap,
    body: &Body,
    spot: [f64; 2],
    margin_m: f64,
    out: &mut Vec<(usize, f32)>,
) {
    out.clear();
    let g = map.geometry();
    let (lo, hi) = (
        body.arm.min_reach_m + margin_m,
        body.arm.max_reach_m - margin_m,
    );
    let centre = Position::new(spot[0], spot[1]);
    for i in g.circle_indices(centre, hi) {
        if g.position_of(i).distance_to(centre) >= lo {
            out.push((g.linear(i), 0.0));
        }
    }
}

#[cfg(test)]
mod tests;
