//! The robot's body model, once for every layer that needs it: the box the body occupies, where
//! its feet stand, how fast it may walk and turn, and what its arm reaches.
//!
//! The global planner takes its conservative disc ([`Body::planner_disc_radius_m`]); the local
//! planner and the safety shield sweep the exact box ([`Body::box_at`]) along the unicycle motion
//! that the base executes ([`Pose2::advance`]). The simulator builds its own copy from the same
//! scenario dimensions for its ground-truth outcome checks, which never trust this one.

use serde::{Deserialize, Serialize};

use crate::arm::{ArmGeometry, ArmJoints, ReachError};
use crate::base::{BaseLimits, VelocityCommand};
use crate::geometry::RigidTransform;

/// A pose in the plane: position of the body centre (world metres) and heading (0 faces +x,
/// counter-clockwise positive).
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
}

impl Pose2 {
    pub const fn new(x_m: f64, y_m: f64, heading_rad: f64) -> Pose2 {
        Pose2 {
            x_m,
            y_m,
            heading_rad,
        }
    }

    /// The pose after holding `cmd` for `dt_s`: the unicycle with midpoint heading integration,
    /// exactly as the simulated base integrates its commands.
    pub fn advance(self, cmd: VelocityCommand, dt_s: f64) -> Pose2 {
        let dh = cmd.yaw_rate_radps * dt_s;
        let mid = self.heading_rad + dh / 2.0;
        let ds = cmd.forward_mps * dt_s;
        Pose2 {
            x_m: self.x_m + ds * mid.cos(),
            y_m: self.y_m + ds * mid.sin(),
            heading_rad: wrap_angle(self.heading_rad + dh),
        }
    }

    /// A point given in the body frame (x forward, y left), in the world.
    pub fn to_world(self, forward_m: f64, left_m: f64) -> [f64; 2] {
        let (s, c) = self.heading_rad.sin_cos();
        [
            self.x_m + forward_m * c - left_m * s,
            self.y_m + forward_m * s + left_m * c,
        ]
    }

    /// A world point in the body frame: (forward, left).
    pub fn to_body(self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.heading_rad.sin_cos();
        let (dx, dy) = (p[0] - self.x_m, p[1] - self.y_m);
        [dx * c + dy * s, -dx * s + dy * c]
    }

    pub fn distance_to(self, other: Pose2) -> f64 {
        (self.x_m - other.x_m).hypot(self.y_m - other.y_m)
    }
}

/// An angle wrapped into `[-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a < -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

/// An oriented rectangle in the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrientedBox {
    pub centre: [f64; 2],
    /// Unit vector along the length.
    pub axis: [f64; 2],
    pub half_length_m: f64,
    pub half_width_m: f64,
}

impl OrientedBox {
    /// Whether the box overlaps the axis-aligned square of side `side_m` centred at `c` (a grid
    /// cell): the separating-axis test on the box's two axes and the square's two.
    pub fn overlaps_square(&self, c: [f64; 2], side_m: f64) -> bool {
        let h = side_m / 2.0;
        let (dx, dy) = (c[0] - self.centre[0], c[1] - self.centre[1]);
        let [ax, ay] = self.axis;
        // The square's axes (world x and y): the box's extent along each.
        let ex = self.half_length_m * ax.abs() + self.half_width_m * ay.abs();
        let ey = self.half_length_m * ay.abs() + self.half_width_m * ax.abs();
        if dx.abs() > ex + h || dy.abs() > ey + h {
            return false;
        }
        // The box's axes: the square's extent along each.
        let along = dx * ax + dy * ay;
        let across = -dx * ay + dy * ax;
        let sq_along = h * (ax.abs() + ay.abs());
        along.abs() <= self.half_length_m + sq_along && across.abs() <= self.half_width_m + sq_along
    }

    /// How far the box would have to grow on every side to overlap the axis-aligned square of
    /// side `side_m` centred at `c` (negative where they overlap): the largest separating-axis
    /// gap, each axis's gap in units of the growth it takes to close it, so that the box grown
    /// by `g` overlaps the square exactly when this is at most `g` (see
    /// [`OrientedBox::overlaps_square`]). It changes by at most as much as the body's points
    /// move.
    pub fn clearance_to_square(&self, c: [f64; 2], side_m: f64) -> f64 {
        let h = side_m / 2.0;
        let (dx, dy) = (c[0] - self.centre[0], c[1] - self.centre[1]);
        let [ax, ay] = self.axis;
        let k = ax.abs() + ay.abs();
        let ex = self.half_length_m * ax.abs() + self.half_width_m * ay.abs();
        let ey = self.half_length_m * ay.abs() + self.half_width_m * ax.abs();
        let along = dx * ax + dy * ay;
        let across = -dx * ay + dy * ax;
        let sq_along = h * k;
        ((dx.abs() - ex - h) / k)
            .max((dy.abs() - ey - h) / k)
            .max(along.abs() - self.half_length_m - sq_along)
            .max(across.abs() - self.half_width_m - sq_along)
    }

    /// The four corners, counter-clockwise from front-left.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let [ax, ay] = self.axis;
        let (l, w) = (self.half_length_m, self.half_width_m);
        let p = |u: f64, v: f64| {
            [
                self.centre[0] + u * ax - v * ay,
                self.centre[1] + u * ay + v * ax,
            ]
        };
        [p(l, w), p(-l, w), p(-l, -w), p(l, -w)]
    }
}

/// The body, its limits and its arm: the one model of the robot that the agent's planners and
/// its shield share.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Body {
    pub limits: BaseLimits,
    pub arm: ArmGeometry,
}

impl Body {
    pub fn new(limits: BaseLimits, arm: ArmGeometry) -> Body {
        Body { limits, arm }
    }

    pub fn half_length_m(&self) -> f64 {
        self.limits.body_length_m / 2.0
    }

    pub fn half_width_m(&self) -> f64 {
        self.limits.body_width_m / 2.0
    }

    /// The radius of the smallest disc about the body centre that holds the body at every
    /// heading (its half-diagonal).
    pub fn circumscribed_radius_m(&self) -> f64 {
        self.half_length_m().hypot(self.half_width_m())
    }

    /// The radius of the largest disc about the body centre inside the body.
    pub fn inscribed_radius_m(&self) -> f64 {
        self.half_length_m().min(self.half_width_m())
    }

    /// The global planner's conservative disc on a grid of `resolution_m`: the body at any
    /// heading, plus half a cell (the planner measures between cell centres).
    pub fn planner_disc_radius_m(&self, resolution_m: f64) -> f64 {
        self.circumscribed_radius_m() + resolution_m / 2.0
    }

    /// The body's box at `pose`, grown by `grow_m` on every side.
    pub fn box_at(&self, pose: Pose2, grow_m: f64) -> OrientedBox {
        let (s, c) = pose.heading_rad.sin_cos();
        OrientedBox {
            centre: [pose.x_m, pose.y_m],
            axis: [c, s],
            half_length_m: self.half_length_m() + grow_m,
            half_width_m: self.half_width_m() + grow_m,
        }
    }

    /// The feet in the world at `pose`: front-left, front-right, rear-left, rear-right (they
    /// stand at the body's corners).
    pub fn feet_at(&self, pose: Pose2) -> [[f64; 2]; 4] {
        let (l, w) = (self.half_length_m(), self.half_width_m());
        [
            pose.to_world(l, w),
            pose.to_world(l, -w),
            pose.to_world(-l, w),
            pose.to_world(-l, -w),
        ]
    }

    /// The command clamped to the base's speed and turn limits.
    pub fn clamp(&self, cmd: VelocityCommand) -> VelocityCommand {
        cmd.clamped(&self.limits)
    }

    /// The joints that put the probe's tip on the ground at world point `target` (height
    /// `ground_z_m`) with the body at `pose` standing `body_height_m` above that ground, if the
    /// arm reaches it.
    pub fn arm_joints_for(
        &self,
        pose: Pose2,
        target: [f64; 2],
        ground_z_m: f64,
        body_z_m: f64,
    ) -> Result<ArmJoints, ReachError> {
        let [f, l] = pose.to_body(target);
        self.arm.joints_for_target([f, l, ground_z_m - body_z_m])
    }

    /// Whether the arm reaches `target` from `pose` with `margin_m` to spare on its reach and
    /// `margin_rad` on its bearing (flat ground, the body at its standing height). Probe poses
    /// are chosen with a margin, so that a stop a few centimetres off the planned pose still
    /// reaches.
    /// Where the arm aims for the ground at world point `spot`, in the body frame: the spot on
    /// the plane the feet stand on (`body_height_m` below the body, parallel to it), which is
    /// how [`Body::arm_reaches`] sees it. On level ground that is the spot at the feet's
    /// height; on a slope the plane rises and falls with the slope, so that a spot up or down
    /// the hill is aimed at where its ground is, not in the air above it or under it.
    pub fn ground_aim_in_body(&self, world_from_body: &RigidTransform, spot: [f64; 2]) -> [f64; 3] {
        let n = world_from_body.transform_vector([0.0, 0.0, 1.0]);
        let c = world_from_body.transform_point([0.0, 0.0, -self.limits.body_height_m]);
        // A body on its side has no ground plane under it: aim at the feet's height.
        let z = if n[2] > 0.1 {
            c[2] - (n[0] * (spot[0] - c[0]) + n[1] * (spot[1] - c[1])) / n[2]
        } else {
            c[2]
        };
        world_from_body
            .inverse()
            .transform_point([spot[0], spot[1], z])
    }

    pub fn arm_reaches(
        &self,
        pose: Pose2,
        target: [f64; 2],
        margin_m: f64,
        margin_rad: f64,
    ) -> bool {
        let [f, l] = pose.to_body(target);
        let d = f.hypot(l);
        let a = &self.arm;
        d >= a.min_reach_m + margin_m
            && d <= a.max_reach_m - margin_m
            && l.atan2(f).abs() <= a.bearing_limit_rad - margin_rad
            && a.joints_for_target([f, l, -self.limits.body_height_m])
                .is_ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn body() -> Body {
        Body::new(BaseLimits::default(), ArmGeometry::default())
    }

    #[test]
    fn a_box_grown_by_its_clearance_to_a_square_just_touches_it() {
        // Over a spread of headings and squares round the body: the box grown by a little less
        // than the clearance misses the square, grown by a little more overlaps it.
        let b = body();
        let mut checked = 0;
        for k in 0..40 {
            let pose = Pose2::new(1.0, 2.0, -3.1 + 0.155 * f64::from(k));
            let plain = b.box_at(pose, 0.0);
            for i in 0..30 {
                for j in 0..30 {
                    let c = [0.2 + 0.055 * f64::from(i), 1.2 + 0.055 * f64::from(j)];
                    let s = plain.clearance_to_square(c, 0.05);
                    if s > -0.5 {
                        assert!(
                            b.box_at(pose, (s + 1e-6).max(0.0)).overlaps_square(c, 0.05) || s < 0.0
                        );
                        if s > 1e-6 {
                            assert!(!b.box_at(pose, s - 1e-6).overlaps_square(c, 0.05));
                        }
                        assert_eq!(s <= 0.0, plain.overlaps_square(c, 0.05), "{c:?} {pose:?}");
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 10_000);
    }

    #[test]
    fn the_arm_aims_at_the_ground_plane_under_the_feet() {
        let b = body();
        let h = b.limits.body_height_m;
        // Level: the spot at the feet's height.
        let level = RigidTransform::from_xyz_rpy([2.0, 1.0, 0.5 + h], 0.0, 0.0, 0.3);
        let spot = [2.0 + 0.6 * 0.3f64.cos(), 1.0 + 0.6 * 0.3f64.sin()];
        let a = b.ground_aim_in_body(&level, spot);
        assert!((a[0] - 0.6).abs() < 1e-9 && a[1].abs() < 1e-9 && (a[2] + h).abs() < 1e-9);
        // Facing up a 12 degree slope, across it turned 60 degrees: the aim lies on the
        // plane through the feet, below the body as on level ground, and the arm reaches it
        // wherever the planner's check says it does.
        let pitch = -12f64.to_radians();
        let mut checked = 0;
        for (roll, heading) in [(0.0, 0.0), (0.1, -1.0), (-0.2, 2.0)] {
            let tilted = RigidTransform::from_xyz_rpy([4.0, 3.0, 0.9], roll, pitch, heading);
            let pose = Pose2::new(4.0, 3.0, heading);
            for (f, l) in [(0.5, 0.0), (0.7, 0.2), (0.45, -0.25)] {
                let spot = [
                    4.0 + f * heading.cos() - l * heading.sin(),
                    3.0 + f * heading.sin() + l * heading.cos(),
                ];
                let a = b.ground_aim_in_body(&tilted, spot);
                assert!((a[2] + h).abs() < 1e-9, "{a:?}");
                let w = tilted.transform_point(a);
                assert!((w[0] - spot[0]).abs() < 1e-9 && (w[1] - spot[1]).abs() < 1e-9);
                if b.arm_reaches(pose, spot, 0.05, 10f64.to_radians()) {
                    assert!(
                        b.arm.joints_for_target(a).is_ok(),
                        "{roll} {heading} {f} {l}"
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked >= 6, "{checked}");
    }

    #[test]
    fn radii_and_feet_follow_the_box() {
        let b = body();
        assert!((b.circumscribed_radius_m() - 0.325f64.hypot(0.155)).abs() < 1e-12);
        assert!((b.inscribed_radius_m() - 0.155).abs() < 1e-12);
        let feet = b.feet_at(Pose2::new(1.0, 2.0, std::f64::consts::FRAC_PI_2));
        // Facing +y: front-left is at -x (left of a robot facing north is west).
        assert!((feet[0][0] - (1.0 - 0.155)).abs() < 1e-12);
        assert!((feet[0][1] - (2.0 + 0.325)).abs() < 1e-12);
    }

    #[test]
    fn advancing_matches_arcs_and_turns() {
        let p = Pose2::new(0.0, 0.0, 0.0);
        let straight = p.advance(
            VelocityCommand {
                forward_mps: 0.4,
                yaw_rate_radps: 0.0,
            },
            1.0,
        );
        assert!((straight.x_m - 0.4).abs() < 1e-12 && straight.y_m.abs() < 1e-12);
        let turn = p.advance(
            VelocityCommand {
                forward_mps: 0.0,
                yaw_rate_radps: 0.5,
            },
            1.0,
        );
        assert_eq!((turn.x_m, turn.y_m), (0.0, 0.0));
        assert!((turn.heading_rad - 0.5).abs() < 1e-12);
    }

    #[test]
    fn box_square_overlap_is_exact_at_the_edges() {
        let b = body().box_at(Pose2::new(0.0, 0.0, 0.0), 0.0);
        // A cell of 0.05 m whose near edge is 1 mm beyond the nose does not overlap; 1 mm inside does.
        assert!(!b.overlaps_square([0.325 + 0.026, 0.0], 0.05));
        assert!(b.overlaps_square([0.325 + 0.024, 0.0], 0.05));
        // Rotated 45 degrees: the corner region is cut off diagonally.
        let r = body().box_at(Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_4), 0.0);
        let corner = r.corners()[0];
        assert!(r.overlaps_square(corner, 0.01));
        assert!(!r.overlaps_square([corner[0] + 0.05, corner[1] + 0.05], 0.05));
    }

    #[test]
    fn the_arm_reaches_ahead_but_not_behind() {
        let b = body();
        let p = Pose2::new(0.0, 0.0, 0.0);
        assert!(b.arm_reaches(p, [0.6, 0.0], 0.05, 0.1));
        assert!(!b.arm_reaches(p, [-0.6, 0.0], 0.05, 0.1));
        assert!(!b.arm_reaches(p, [0.78, 0.0], 0.05, 0.1));
        assert!(!b.arm_reaches(p, [0.2, 0.0], 0.05, 0.1));
    }
}
