//! The contract's outcome checks, run on the four feet and the body every tick.
//!
//! Order of precedence when several fire in one tick: collided, fell, reached_goal, no_path,
//! timeout (a robot that ends on its goal but in deep water has fallen).

use serde::Serialize;

use crate::base::BaseState;
use crate::scenario::{RobotSpec, Surface};
use crate::world::World;

/// How a run ended; the names are the contract's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum OutcomeKind {
    ReachedGoal,
    Fell,
    Collided,
    NoPath,
    Timeout,
}

impl OutcomeKind {
    pub fn name(self) -> &'static str {
        match self {
            OutcomeKind::ReachedGoal => "reached_goal",
            OutcomeKind::Fell => "fell",
            OutcomeKind::Collided => "collided",
            OutcomeKind::NoPath => "no_path",
            OutcomeKind::Timeout => "timeout",
        }
    }
}

/// The end of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Outcome {
    pub kind: OutcomeKind,
    pub time_s: f64,
    /// What happened, for people ("front-left foot in water 0.50 m deep").
    pub reason: String,
}

/// The body is a box from `BODY_UNDERSIDE_BELOW_CENTRE_M` below its centre upwards; an obstacle
/// under the footprint that reaches that high touches it (a low one passes between the legs).
pub const BODY_UNDERSIDE_BELOW_CENTRE_M: f64 = 0.1;

const FOOT_NAMES: [&str; 4] = ["front-left", "front-right", "rear-left", "rear-right"];

/// The slope of the ground under the body: the steepest angle of the least-squares plane through
/// the support heights at 5 x 3 points over the footprint. A plane fit, not the feet, because the
/// contract speaks of the ground under the body: four feet on rough rock tilt the body without
/// the ground being steep, and a robot's legs absorb that.
pub fn ground_slope_rad(
    world: &World,
    robot: &RobotSpec,
    x_m: f64,
    y_m: f64,
    heading_rad: f64,
) -> f64 {
    let (sin_h, cos_h) = heading_rad.sin_cos();
    // Normal equations of z = a + b u + c v over a grid symmetric in (u, v): the sums of u and v
    // vanish, so b = sum(u z) / sum(u^2) and c = sum(v z) / sum(v^2).
    let (mut suz, mut suu, mut svz, mut svv) = (0.0, 0.0, 0.0, 0.0);
    for i in 0..5 {
        for j in 0..3 {
            let u = robot.body_length_m * (f64::from(i) / 4.0 - 0.5);
            let v = robot.body_width_m * (f64::from(j) / 2.0 - 0.5);
            let (x, y) = (x_m + u * cos_h - v * sin_h, y_m + u * sin_h + v * cos_h);
            let z = world.column_at(x, y).support_m;
            suz += u * z;
            suu += u * u;
            svz += v * z;
            svv += v * v;
        }
    }
    (suz / suu).hypot(svz / svv).atan()
}

/// The first outcome that fires for this state, if any (without no_path and timeout, which
/// depend on the run, not the terrain).
pub fn check_terrain(
    world: &World,
    robot: &RobotSpec,
    state: &BaseState,
) -> Option<(OutcomeKind, String)> {
    let (half_l, half_w) = (robot.body_length_m / 2.0, robot.body_width_m / 2.0);
    let (sin_h, cos_h) = state.heading_rad.sin_cos();
    let to_world = |fx: f64, fy: f64| {
        [
            state.x_m + fx * cos_h - fy * sin_h,
            state.y_m + fx * sin_h + fy * cos_h,
        ]
    };

    // Leaving the world: the footprint's corners are the feet, so the feet suffice.
    for (foot, name) in state.feet_m.iter().zip(FOOT_NAMES) {
        if !world.contains(foot[0], foot[1]) {
            return Some((
                OutcomeKind::Collided,
                format!(
                    "{name} foot left the world at ({:.2}, {:.2})",
                    foot[0], foot[1]
                ),
            ));
        }
    }
    for (foot, name) in state.feet_m.iter().zip(FOOT_NAMES) {
        if world.surface_at(foot[0], foot[1]) == Surface::Obstacle {
            return Some((
                OutcomeKind::Collided,
                format!(
                    "{name} foot on an obstacle at ({:.2}, {:.2})",
                    foot[0], foot[1]
                ),
            ));
        }
    }
    // The body: sample its footprint densely (2 cm on the outline, 5 cm inside), only where an
    // obstacle's bounds come near.
    let corners = [
        to_world(half_l, half_w),
        to_world(half_l, -half_w),
        to_world(-half_l, half_w),
        to_world(-half_l, -half_w),
    ];
    let lo = [
        corners.iter().map(|c| c[0]).fold(f64::INFINITY, f64::min),
        corners.iter().map(|c| c[1]).fold(f64::INFINITY, f64::min),
    ];
    let hi = [
        corners
            .iter()
            .map(|c| c[0])
            .fold(f64::NEG_INFINITY, f64::max),
        corners
            .iter()
            .map(|c| c[1])
            .fold(f64::NEG_INFINITY, f64::max),
    ];
    if world.obstacles_near(lo, hi) {
        let underside_m = state.z_m - BODY_UNDERSIDE_BELOW_CENTRE_M;
        let touches = |p: [f64; 2]| {
            let c = world.column_at(p[0], p[1]);
            c.surface == Surface::Obstacle && c.visible_m >= underside_m
        };
        let nl = (robot.body_length_m / 0.02).ceil() as usize;
        let nw = (robot.body_width_m / 0.02).ceil() as usize;
        let mut samples = Vec::with_capacity(2 * (nl + nw) + 64);
        for i in 0..=nl {
            let fx = -half_l + robot.body_length_m * i as f64 / nl as f64;
            samples.push(to_world(fx, half_w));
            samples.push(to_world(fx, -half_w));
        }
        for j in 0..=nw {
            let fy = -half_w + robot.body_width_m * j as f64 / nw as f64;
            samples.push(to_world(half_l, fy));
            samples.push(to_world(-half_l, fy));
        }
        let (il, iw) = (
            (robot.body_length_m / 0.05).ceil() as usize,
            (robot.body_width_m / 0.05).ceil() as usize,
        );
        for i in 1..il {
            for j in 1..iw {
                samples.push(to_world(
                    -half_l + robot.body_length_m * i as f64 / il as f64,
                    -half_w + robot.body_width_m * j as f64 / iw as f64,
                ));
            }
        }
        if let Some(p) = samples.into_iter().find(|p| touches(*p)) {
            return Some((
                OutcomeKind::Collided,
                format!("body touched an obstacle at ({:.2}, {:.2})", p[0], p[1]),
            ));
        }
    }

    for (foot, name) in state.feet_m.iter().zip(FOOT_NAMES) {
        let c = world.column_at(foot[0], foot[1]);
        if c.water_depth_m > robot.max_wade_depth_m {
            return Some((
                OutcomeKind::Fell,
                format!(
                    "{name} foot at ({:.2}, {:.2}) in water {:.2} m deep (wades {:.2} m)",
                    foot[0], foot[1], c.water_depth_m, robot.max_wade_depth_m
                ),
            ));
        }
        if c.stiffness_n_per_m < robot.min_support_stiffness_n_per_m {
            return Some((
                OutcomeKind::Fell,
                format!(
                    "{name} foot at ({:.2}, {:.2}) on support of {:.0} N/m (needs {:.0} N/m)",
                    foot[0], foot[1], c.stiffness_n_per_m, robot.min_support_stiffness_n_per_m
                ),
            ));
        }
    }
    let tilt = ground_slope_rad(world, robot, state.x_m, state.y_m, state.heading_rad);
    if tilt > robot.max_slope_rad {
        return Some((
            OutcomeKind::Fell,
            format!(
                "body on a slope of {:.1} deg (max {:.1})",
                tilt.to_degrees(),
                robot.max_slope_rad.to_degrees()
            ),
        ));
    }
    let to_goal = (state.x_m - robot.goal_m[0]).hypot(state.y_m - robot.goal_m[1]);
    if to_goal <= robot.goal_tolerance_m {
        return Some((
            OutcomeKind::ReachedGoal,
            format!("body centre {to_goal:.2} m from the goal"),
        ));
    }
    None
}
