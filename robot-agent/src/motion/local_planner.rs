//! The local planner: a Hybrid-A* search in (x, y, heading) over the local map's constraints,
//! with motion primitives that are the base's own velocity commands held for a fixed time
//! (forward, forward arcs, backward, backward arcs, turning in place), the body's box swept
//! along each with the same rule the safety shield applies ([`Motion::allowed`]).
//!
//! Its heuristic is a [`CostField`]: along the base station's path, that path's cost-to-go; for
//! a probe, the way to the ring of poses from which the arm reaches the spot. What it reaches is
//! a [`Target`]: a cost-to-go level (the guidance a few metres ahead), a point (the goal), or any
//! pose from which the arm reaches a probe spot. "Back up, then turn" is a plan like any other:
//! the search finds it when it is the cheapest way out.
//!
//! Nodes keep their exact continuous pose (Hybrid A*); the closed set bins them by
//! `xy_bin_m` and `heading_bins`. The search is bounded by `max_expansions`; when the target is
//! not reached it returns the expanded pose nearest the target in cost-to-go, if that is
//! progress, marked incomplete.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use hardware::{Body, Pose2, VelocityCommand, wrap_angle};
use serde::{Deserialize, Serialize};

use super::constraints::{ConstraintMap, Sweep};
use super::field::CostField;
use super::shield::{FootTrail, Motion};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LocalPlannerConfig {
    /// How far along the guidance (metres of path) the local goal lies.
    pub horizon_m: f64,
    /// The search gives up after expanding this many poses.
    pub max_expansions: usize,
    /// A* weight on the heuristic (1: optimal; more: faster, up to that factor dearer).
    pub heuristic_weight: f64,
    /// The body's box is grown by this when planning: more than the shield's margin, so that
    /// what is planned passes the shield with room to spare.
    pub margin_m: f64,
    /// No body point moves more than this between two checked poses of a primitive.
    pub step_m: f64,
    pub xy_bin_m: f64,
    pub heading_bins: usize,
    /// How long each motion primitive holds its command.
    pub primitive_s: f64,
    /// Walking backward costs this many times walking forward.
    pub reverse_factor: f64,
    /// Turning costs this many metres of walking per radian.
    pub turn_cost_m_per_rad: f64,
    /// Walking where the body could not turn in place (hard ground within its turning circle,
    /// grown by the margin) costs this much more per metre: plans keep turning room beside a
    /// hazard where they can. A legged base cannot step sideways: walked parallel to a straight
    /// bank at less than its turning radius, it can only go on or back, and when the way turns
    /// round there it is pinned (ditch-ford, seed 7, rates 1.2x: it walked south along the bank
    /// to a probe, the way then led north, and it stood beside the water until the time ran out).
    /// Off (0) by default: at 1.0 it ended that stall, but alone it kept the robot off the bank
    /// to scan the ditch with deep probes whose discs closed the ford (5 false `no_path` in 10
    /// seeds; RELIABILITY.md, stop 25).
    pub pinned_factor: f64,
    /// A probe pose reaches its spot with this much reach to spare, at both ends.
    pub arm_margin_m: f64,
    /// ... and this much bearing to spare.
    pub arm_margin_deg: f64,
}

impl Default for LocalPlannerConfig {
    fn default() -> Self {
        Self {
            horizon_m: 3.0,
            max_expansions: 4000,
            heuristic_weight: 1.5,
            margin_m: 0.03,
            step_m: 0.025,
            xy_bin_m: 0.1,
            heading_bins: 32,
            primitive_s: 0.5,
            reverse_factor: 2.0,
            turn_cost_m_per_rad: 0.2,
            pinned_factor: 0.0,
            arm_margin_m: 0.05,
            arm_margin_deg: 10.0,
        }
    }
}

impl LocalPlannerConfig {
    pub fn sweep(&self) -> Sweep {
        Sweep {
            margin_m: self.margin_m,
            step_m: self.step_m,
        }
    }
}

/// One command of a plan, held for `duration_s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    pub cmd: VelocityCommand,
    pub duration_s: f64,
}

/// What the plan must reach.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Target<'a> {
    /// A pose whose cost-to-go is at most this.
    Level(f32),
    /// The body centre within `radius_m` of `point`.
    Near { point: [f64; 2], radius_m: f64 },
    /// A pose from which the arm reaches one of `spots` (with the configured margins): the
    /// ground to probe, any of whose spots will do.
    ArmReach { spots: &'a [[f64; 2]] },
}

/// A plan from `start`: its segments in order.
#[derive(Clone, Debug, PartialEq)]
pub struct LocalPlan {
    pub start: Pose2,
    pub segments: Vec<Segment>,
    pub end: Pose2,
    pub cost: f32,
    /// The end reaches the target; otherwise it is the nearest the search got.
    pub complete: bool,
    pub expansions: usize,
}

impl LocalPlan {
    /// The pose after `t_s` seconds along the plan.
    pub fn pose_at(&self, t_s: f64) -> Pose2 {
        let mut pose = self.start;
        let mut left = t_s.max(0.0);
        for s in &self.segments {
            let dt = left.min(s.duration_s);
            pose = pose.advance(s.cmd, dt);
            left -= dt;
            if left <= 0.0 {
                break;
            }
        }
        pose
    }

    pub fn duration_s(&self) -> f64 {
        self.segments.iter().map(|s| s.duration_s).sum()
    }
}

#[derive(Clone, Copy)]
struct Node {
    pose: Pose2,
    g: f32,
    h: f32,
    parent: u32,
    primitive: u8,
}

#[derive(Clone, Copy, PartialEq)]
struct Open {
    f: f32,
    node: u32,
}

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .f
            .total_cmp(&self.f)
            .then_with(|| other.node.cmp(&self.node))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

const NO_NODE: u32 = u32::MAX;

/// The planner and its scratch buffers (kept between plans: a plan allocates nothing once warm).
pub struct LocalPlanner {
    config: LocalPlannerConfig,
    nodes: Vec<Node>,
    open: Vec<Open>,
    /// Per bin: the generation that wrote it and the best cost to reach it.
    best: Vec<(u32, f32)>,
    generation: u32,
    poses: Vec<Pose2>,
    primitives: Vec<VelocityCommand>,
    /// How the planner checks beyond its sweep (see [`super::shield::Allowance`]): its own
    /// rule alone, or wide enough for the shield behind it.
    allowance: super::shield::Allowance,
    /// What the last search did, plan or none.
    last: Search,
}

/// What one search did: for a robot that finds no plan, how far it looked.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Search {
    /// Poses expanded.
    pub expansions: usize,
    /// Poses reached (expanded or not).
    pub reached: usize,
    /// The cost-to-go at the start, and the least the search reached (infinite: none).
    pub h_start: f32,
    pub h_best: f32,
    /// The last pose the search reached (the end of a dead end, when it found no way on).
    pub last_pose: Option<Pose2>,
}

impl LocalPlanner {
    pub fn new(config: LocalPlannerConfig) -> LocalPlanner {
        LocalPlanner {
            config,
            nodes: Vec::new(),
            open: Vec::new(),
            best: Vec::new(),
            generation: 0,
            poses: Vec::new(),
            primitives: Vec::new(),
            allowance: super::shield::Allowance::default(),
            last: Search::default(),
        }
    }

    /// What the last search did.
    pub fn last_search(&self) -> Search {
        self.last
    }

    /// A planner whose plans a shield of step `shield_step_m` passes (see
    /// [`super::shield::Allowance::for_planner`]).
    pub fn behind_shield(config: LocalPlannerConfig, shield_step_m: f64) -> LocalPlanner {
        LocalPlanner {
            allowance: super::shield::Allowance::for_planner(config.sweep(), shield_step_m),
            ..LocalPlanner::new(config)
        }
    }

    pub fn allowance(&self) -> super::shield::Allowance {
        self.allowance
    }

    pub fn config(&self) -> &LocalPlannerConfig {
        &self.config
    }

    /// The primitives for `body`: forward straight and arcs of radius 1 m and a quarter of the
    /// turn limit's, backward straight and arcs, turning in place both ways.
    fn primitives(&mut self, body: &Body) -> &[VelocityCommand] {
        let l = &body.limits;
        let (vf, vb, w) = (
            l.max_forward_mps.max(0.0),
            l.max_backward_mps.max(0.0),
            l.max_yaw_rate_radps.max(0.0),
        );
        let c = |forward_mps: f64, yaw_rate_radps: f64| VelocityCommand {
            forward_mps,
            yaw_rate_radps,
        };
        self.primitives.clear();
        self.primitives.extend([
            c(vf, 0.0),
            c(vf, (vf / 1.0).min(w)),
            c(vf, -(vf / 1.0).min(w)),
            c(vf / 2.0, w),
            c(vf / 2.0, -w),
            c(0.0, w),
            c(0.0, -w),
            c(-vb, 0.0),
            c(-vb, w / 2.0),
            c(-vb, -w / 2.0),
        ]);
        self.primitives.retain(|p| *p != VelocityCommand::STOP);
        &self.primitives
    }

    fn bin(&self, map: &ConstraintMap, pose: Pose2) -> Option<usize> {
        let g = map.geometry();
        let o = g.origin();
        let (w, h) = g.extent_m();
        let b = self.config.xy_bin_m.max(g.resolution_m);
        let (nx, ny) = ((w / b).ceil() as usize, (h / b).ceil() as usize);
        let fx = ((pose.x_m - o.x) / b).floor();
        let fy = ((pose.y_m - o.y) / b).floor();
        if fx < 0.0 || fy < 0.0 || fx >= nx as f64 || fy >= ny as f64 {
            return None;
        }
        let nh = self.config.heading_bins.max(1);
        let t = (wrap_angle(pose.heading_rad) + std::f64::consts::PI) / std::f64::consts::TAU;
        let bh = ((t * nh as f64).floor() as usize) % nh;
        Some(((fy as usize) * nx + fx as usize) * nh + bh)
    }

    fn bins(&self, map: &ConstraintMap) -> usize {
        let g = map.geometry();
        let (w, h) = g.extent_m();
        let b = self.config.xy_bin_m.max(g.resolution_m);
        (w / b).ceil() as usize * (h / b).ceil() as usize * self.config.heading_bins.max(1)
    }

    /// The clearance (body centre to the nearest hard cell's centre) the body needs to turn in
    /// place: its turning circle, grown by the planning margin and half a checking step, may
    /// not meet that cell's square.
    pub fn turn_room_m(&self, map: &ConstraintMap, body: &Body) -> f64 {
        let sweep = self.config.sweep();
        body.circumscribed_radius_m()
            + sweep.margin_m
            + sweep.step_m / 2.0
            + map.geometry().resolution_m * std::f64::consts::FRAC_1_SQRT_2
    }

    fn is_target(&self, body: &Body, pose: Pose2, h: f32, target: &Target) -> bool {
        match *target {
            Target::Level(level) => h <= level,
            Target::Near { point, radius_m } => {
                (pose.x_m - point[0]).hypot(pose.y_m - point[1]) <= radius_m
            }
            Target::ArmReach { spots } => spots.iter().any(|&spot| {
                body.arm_reaches(
                    pose,
                    spot,
                    self.config.arm_margin_m,
                    self.config.arm_margin_deg.to_radians(),
                )
            }),
        }
    }

    /// For each primitive from `start`, the first pose of its sweep the rule refuses and the
    /// cell that refuses it (None: the primitive is allowed all the way), for a robot that
    /// finds no plan to say why.
    pub fn refusals(
        &mut self,
        map: &ConstraintMap,
        body: &Body,
        start: Pose2,
        trail: Option<&FootTrail>,
    ) -> Vec<(VelocityCommand, Option<(Pose2, super::constraints::Touch)>)> {
        let sweep = self.config.sweep();
        let mut motion = Motion::allowing(map, body, start, sweep, self.allowance, trail);
        self.primitives(body);
        let primitives = std::mem::take(&mut self.primitives);
        let mut out = Vec::with_capacity(primitives.len());
        for &cmd in &primitives {
            self.poses.clear();
            sweep.poses(body, start, cmd, self.config.primitive_s, &mut self.poses);
            let refused = self
                .poses
                .iter()
                .find_map(|p| motion.allowed(map, body, *p).err().map(|t| (*p, t)));
            out.push((cmd, refused));
        }
        self.primitives = primitives;
        out
    }

    /// Plans from `start` toward `target` with `field` as the heuristic.
    pub fn plan(
        &mut self,
        map: &ConstraintMap,
        body: &Body,
        start: Pose2,
        field: &CostField,
        target: &Target,
        trail: Option<&FootTrail>,
    ) -> Option<LocalPlan> {
        let sweep = self.config.sweep();
        let mut motion = Motion::allowing(map, body, start, sweep, self.allowance, trail);
        let bins = self.bins(map);
        if self.best.len() != bins {
            self.best.clear();
            self.best.resize(bins, (0, f32::INFINITY));
            self.generation = 0;
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.best.iter_mut().for_each(|b| *b = (0, f32::INFINITY));
            self.generation = 1;
        }
        let generation = self.generation;
        self.primitives(body);
        let primitives = std::mem::take(&mut self.primitives);
        self.nodes.clear();
        let mut open = BinaryHeap::from(std::mem::take(&mut self.open));
        open.clear();
        let h_start = field.at(start.x_m, start.y_m);
        self.nodes.push(Node {
            pose: start,
            g: 0.0,
            h: h_start,
            parent: NO_NODE,
            primitive: 0,
        });
        if let Some(b) = self.bin(map, start) {
            self.best[b] = (generation, 0.0);
        }
        open.push(Open { f: 0.0, node: 0 });
        if self.is_target(body, start, h_start, target) {
            // There already: nothing to do.
            self.last = Search {
                expansions: 0,
                reached: 1,
                h_start,
                h_best: h_start,
                last_pose: None,
            };
            self.open = open.into_vec();
            return Some(LocalPlan {
                start,
                segments: Vec::new(),
                end: start,
                cost: 0.0,
                complete: true,
                expansions: 0,
            });
        }
        let weight = self.config.heuristic_weight.max(1.0) as f32;
        let duration = self.config.primitive_s;
        let circumscribed = body.circumscribed_radius_m();
        let grow = sweep.margin_m + sweep.step_m / 2.0;
        let res = map.geometry().resolution_m;
        let turn_room = self.turn_room_m(map, body);
        let pinned = self.config.pinned_factor.max(0.0) as f32;
        let mut expansions = 0;
        let mut found = None;
        // The expanded node nearest the target in cost-to-go (the start excluded).
        let mut nearest: Option<(f32, u32)> = None;
        while let Some(Open { node, .. }) = open.pop() {
            let n = self.nodes[node as usize];
            if let Some(b) = self.bin(map, n.pose)
                && self.best[b].0 == generation
                && self.best[b].1 < n.g
            {
                continue;
            }
            if node != 0 && self.is_target(body, n.pose, n.h, target) {
                found = Some(node);
                break;
            }
            if node != 0 && n.h.is_finite() && nearest.is_none_or(|(h, _)| n.h < h) {
                nearest = Some((n.h, node));
            }
            expansions += 1;
            if expansions > self.config.max_expansions {
                break;
            }
            // Nothing hard anywhere near the whole primitive: no pose needs checking.
            let clear = motion.starts_clear() && {
                let reach = primitives
                    .iter()
                    .map(|p| {
                        p.forward_mps.abs() * duration
                            + p.yaw_rate_radps.abs() * duration * circumscribed
                    })
                    .fold(0.0, f64::max);
                map.clearance_at(n.pose.x_m, n.pose.y_m) > circumscribed + grow + reach + 2.0 * res
            };
            for (k, &cmd) in primitives.iter().enumerate() {
                self.poses.clear();
                sweep.poses(body, n.pose, cmd, duration, &mut self.poses);
                let mut factor_sum = 0.0;
                let mut ok = true;
                for p in &self.poses {
                    let f = map.factor_at(p.x_m, p.y_m);
                    let allowed = if clear {
                        f.is_finite() && motion.feet_allowed(map, body, *p).is_ok()
                    } else {
                        motion.allowed(map, body, *p).is_ok()
                    };
                    if !allowed {
                        ok = false;
                        break;
                    }
                    // A centre over hard ground the robot stood on already (it is moving off):
                    // the dearest walkable ground.
                    factor_sum += if f.is_finite() {
                        f
                    } else {
                        1.0 + self.config.reverse_factor as f32 * 2.0
                    };
                    if pinned > 0.0 && !clear && map.clearance_at(p.x_m, p.y_m) < turn_room {
                        factor_sum += pinned;
                    }
                }
                if !ok {
                    continue;
                }
                let end = *self.poses.last().unwrap_or(&n.pose);
                let h = field.at(end.x_m, end.y_m);
                if !h.is_finite() {
                    continue;
                }
                let factor = factor_sum / self.poses.len().max(1) as f32;
                let length = (cmd.forward_mps.abs() * duration) as f32;
                let turn = (cmd.yaw_rate_radps.abs() * duration) as f32;
                let reverse = if cmd.forward_mps < 0.0 {
                    self.config.reverse_factor as f32
                } else {
                    1.0
                };
                let cost =
                    length * factor * reverse + turn * self.config.turn_cost_m_per_rad as f32;
                let g = n.g + cost;
                let Some(b) = self.bin(map, end) else {
                    continue;
                };
                if self.best[b].0 == generation && self.best[b].1 <= g {
                    continue;
                }
                self.best[b] = (generation, g);
                let id = self.nodes.len() as u32;
                self.nodes.push(Node {
                    pose: end,
                    g,
                    h,
                    parent: node,
                    primitive: k as u8,
                });
                open.push(Open {
                    f: g + weight * h,
                    node: id,
                });
            }
        }
        self.open = open.into_vec();
        self.last = Search {
            expansions,
            reached: self.nodes.len(),
            h_start,
            h_best: nearest.map_or(f32::INFINITY, |(h, _)| h),
            last_pose: self.nodes.last().map(|n| n.pose),
        };
        let (end, complete) = match found {
            Some(n) => (n, true),
            None => {
                let (h, n) = nearest?;
                // Only progress is worth walking: a nearer cost-to-go than where the robot stands.
                let progress = !h_start.is_finite() || h < h_start - 0.1;
                if !progress {
                    self.primitives = primitives;
                    return None;
                }
                (n, false)
            }
        };
        let mut segments = Vec::new();
        let mut at = end;
        while at != 0 {
            let n = self.nodes[at as usize];
            segments.push(Segment {
                cmd: primitives[n.primitive as usize],
                duration_s: duration,
            });
            at = n.parent;
        }
        segments.reverse();
        // Consecutive equal commands become one segment.
        let mut merged: Vec<Segment> = Vec::with_capacity(segments.len());
        for s in segments {
            match merged.last_mut() {
                Some(last) if last.cmd == s.cmd => last.duration_s += s.duration_s,
                _ => merged.push(s),
            }
        }
        let node = self.nodes[end as usize];
        self.primitives = primitives;
        Some(LocalPlan {
            start,
            segments: merged,
            end: node.pose,
            cost: node.g,
            complete,
            expansions,
        })
    }
}
