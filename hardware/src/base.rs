//! The legged base: velocity commands in, odometry and foot positions out.

use serde::{Deserialize, Serialize};

use crate::geometry::RigidTransform;

/// What the base can do, and its size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BaseLimits {
    pub max_forward_mps: f64,
    /// Walking backwards is allowed up to this speed (a positive number).
    pub max_backward_mps: f64,
    pub max_yaw_rate_radps: f64,
    /// Footprint: the four feet stand at its corners.
    pub body_length_m: f64,
    pub body_width_m: f64,
    /// Height of the body centre above the mean height of the feet when standing.
    pub body_height_m: f64,
    /// The deepest water a foot may stand in: a probe that meets the bottom deeper than this
    /// below the water's surface says the ground does not hold, whatever the force.
    #[serde(default = "default_max_wade_depth_m")]
    pub max_wade_depth_m: f64,
    /// The steepest ground the body may stand on: the agent holds steeper ground untraversable
    /// (its critical slope is never above this).
    #[serde(default = "default_max_slope_deg")]
    pub max_slope_deg: f64,
    /// The force a probe must read at its push for the ground to bear a foot (support stiffness
    /// times the push depth): the agent holds ground more collapsible than `1 - this / F_hard`
    /// untraversable. Default: 2500 N/m at a 0.02 m push.
    #[serde(default = "default_min_support_force_n")]
    pub min_support_force_n: f64,
}

fn default_max_wade_depth_m() -> f64 {
    0.15
}

fn default_max_slope_deg() -> f64 {
    30.0
}

fn default_min_support_force_n() -> f64 {
    50.0
}

impl Default for BaseLimits {
    fn default() -> Self {
        BaseLimits {
            max_forward_mps: 0.4,
            max_backward_mps: 0.2,
            max_yaw_rate_radps: 0.8,
            body_length_m: 0.65,
            body_width_m: 0.31,
            body_height_m: 0.4,
            max_wade_depth_m: default_max_wade_depth_m(),
            max_slope_deg: default_max_slope_deg(),
            min_support_force_n: default_min_support_force_n(),
        }
    }
}

/// A body-frame velocity command.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct VelocityCommand {
    pub forward_mps: f64,
    /// Counter-clockwise positive.
    pub yaw_rate_radps: f64,
}

impl VelocityCommand {
    pub const STOP: VelocityCommand = VelocityCommand {
        forward_mps: 0.0,
        yaw_rate_radps: 0.0,
    };

    /// The command clamped to the limits; a non-finite component becomes 0.
    pub fn clamped(self, limits: &BaseLimits) -> VelocityCommand {
        let finite = |v: f64| if v.is_finite() { v } else { 0.0 };
        VelocityCommand {
            forward_mps: finite(self.forward_mps)
                .clamp(-limits.max_backward_mps, limits.max_forward_mps),
            yaw_rate_radps: finite(self.yaw_rate_radps)
                .clamp(-limits.max_yaw_rate_radps, limits.max_yaw_rate_radps),
        }
    }
}

/// The base's estimate of its pose (world frame) and velocity.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Odometry {
    pub stamp_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    /// Height of the body centre.
    pub z_m: f64,
    /// 0 faces world +x, counter-clockwise positive.
    pub heading_rad: f64,
    /// REP-103: positive raises the left side.
    pub roll_rad: f64,
    /// REP-103: positive lowers the nose.
    pub pitch_rad: f64,
    pub forward_speed_mps: f64,
    pub yaw_rate_radps: f64,
}

impl Odometry {
    /// The body pose as a transform `world_from_body`.
    pub fn world_from_body(&self) -> RigidTransform {
        RigidTransform::from_xyz_rpy(
            [self.x_m, self.y_m, self.z_m],
            self.roll_rad,
            self.pitch_rad,
            self.heading_rad,
        )
    }

    pub fn is_still(&self) -> bool {
        self.forward_speed_mps == 0.0 && self.yaw_rate_radps == 0.0
    }
}

/// A legged base driver.
pub trait LeggedBase {
    fn limits(&self) -> BaseLimits;
    /// Sets the velocity to hold until the next command; clamped to [`BaseLimits`]. While a probe
    /// runs the base stands still and commands are discarded.
    fn command_velocity(&mut self, cmd: VelocityCommand);
    fn odometry(&self) -> Odometry;
    /// The odometry at `stamp_s` (the robot's clock), if the driver still holds it: a camera
    /// frame is placed where the body was when the frame was taken, not where it is when the
    /// frame is read (a body that pitched by a few degrees in between, stepping into a ford,
    /// mapped flat ground metres away 0.4-0.8 m too low). None: the caller takes the newest.
    fn odometry_at(&self, _stamp_s: f64) -> Option<Odometry> {
        None
    }
    /// The feet, in the odometry's world frame, ordered front-left, front-right, rear-left,
    /// rear-right.
    fn feet_in_world(&self) -> [[f64; 3]; 4];
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_are_clamped() {
        let l = BaseLimits::default();
        let c = VelocityCommand {
            forward_mps: 3.0,
            yaw_rate_radps: f64::NAN,
        }
        .clamped(&l);
        assert_eq!(
            c,
            VelocityCommand {
                forward_mps: 0.4,
                yaw_rate_radps: 0.0
            }
        );
        let c = VelocityCommand {
            forward_mps: -3.0,
            yaw_rate_radps: -9.0,
        }
        .clamped(&l);
        assert_eq!(
            c,
            VelocityCommand {
                forward_mps: -0.2,
                yaw_rate_radps: -0.8
            }
        );
    }
}
