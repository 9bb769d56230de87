//! The 2-joint probing arm (yaw, pitch) on the front of the torso, its kinematics and driver trait.
//!
//! The kinematics are pure functions of [`ArmGeometry`] so that the agent's arm controller and the
//! simulator agree on them by construction.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Joint angles of the arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmJoints {
    /// Rotation about the body's z axis at the shoulder; 0 = straight ahead, positive to the left.
    pub yaw_rad: f64,
    /// Downward angle of the arm's line below the body's x-y plane; 0 = level, pi/2 = straight down.
    pub pitch_rad: f64,
}

/// The arm's geometry and limits.
///
/// The reach envelope is the contract's: targets on the ground 0.35 to 0.8 m (horizontally) from
/// the body centre, within +-90 degrees of the heading as seen from the body centre. Because the
/// shoulder sits at the front of the torso, a target beside the torso needs a shoulder yaw beyond
/// 90 degrees (the arm swings back over the shoulder), so the yaw joint's own range is wider than
/// the envelope's bearing limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmGeometry {
    /// The shoulder (both joint axes meet there) in the body frame.
    pub shoulder_in_body_m: [f64; 3],
    /// Yaw joint range: `-yaw_limit_rad..=yaw_limit_rad`.
    pub yaw_limit_rad: f64,
    pub pitch_min_rad: f64,
    pub pitch_max_rad: f64,
    /// Horizontal distance range of reachable targets from the body centre.
    pub min_reach_m: f64,
    pub max_reach_m: f64,
    /// Bearing range of reachable targets from the body centre: `-bearing_limit_rad..=bearing_limit_rad`.
    pub bearing_limit_rad: f64,
    /// How far the tip can travel along its line from the shoulder before it gives up.
    pub max_tip_travel_m: f64,
}

impl Default for ArmGeometry {
    fn default() -> Self {
        ArmGeometry {
            shoulder_in_body_m: [0.25, 0.0, 0.1],
            yaw_limit_rad: 150f64.to_radians(),
            pitch_min_rad: 10f64.to_radians(),
            pitch_max_rad: 89.9f64.to_radians(),
            min_reach_m: 0.35,
            max_reach_m: 0.8,
            bearing_limit_rad: std::f64::consts::FRAC_PI_2,
            max_tip_travel_m: 1.5,
        }
    }
}

/// Why a target or a joint command is outside the arm's envelope.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ReachError {
    #[error(
        "target {distance_m:.3} m from the body centre is outside the reach {min_m}..{max_m} m"
    )]
    Distance {
        distance_m: f64,
        min_m: f64,
        max_m: f64,
    },
    #[error("target bearing {bearing_rad:.3} rad is beyond +-{limit_rad:.3} rad of the heading")]
    Bearing { bearing_rad: f64, limit_rad: f64 },
    #[error("yaw {yaw_rad:.3} rad is beyond the joint limit +-{limit_rad:.3} rad")]
    Yaw { yaw_rad: f64, limit_rad: f64 },
    #[error("pitch {pitch_rad:.3} rad is outside the joint range {min_rad:.3}..{max_rad:.3} rad")]
    Pitch {
        pitch_rad: f64,
        min_rad: f64,
        max_rad: f64,
    },
    #[error("target is not a finite point")]
    NotFinite,
}

impl ArmGeometry {
    /// The joints that point the arm's line from the shoulder through `target_in_body` (a point
    /// on the ground, in the body frame), if the target is within the envelope.
    pub fn joints_for_target(&self, target_in_body: [f64; 3]) -> Result<ArmJoints, ReachError> {
        if target_in_body.iter().any(|c| !c.is_finite()) {
            return Err(ReachError::NotFinite);
        }
        let [tx, ty, tz] = target_in_body;
        let distance_m = tx.hypot(ty);
        if distance_m < self.min_reach_m || distance_m > self.max_reach_m {
            return Err(ReachError::Distance {
                distance_m,
                min_m: self.min_reach_m,
                max_m: self.max_reach_m,
            });
        }
        let bearing_rad = ty.atan2(tx);
        if bearing_rad.abs() > self.bearing_limit_rad {
            return Err(ReachError::Bearing {
                bearing_rad,
                limit_rad: self.bearing_limit_rad,
            });
        }
        let [sx, sy, sz] = self.shoulder_in_body_m;
        let (dx, dy) = (tx - sx, ty - sy);
        let joints = ArmJoints {
            yaw_rad: dy.atan2(dx),
            pitch_rad: (sz - tz).atan2(dx.hypot(dy)),
        };
        self.check_joints(joints)?;
        Ok(joints)
    }

    /// Whether the joints are within the joint limits.
    pub fn check_joints(&self, joints: ArmJoints) -> Result<(), ReachError> {
        if !joints.yaw_rad.is_finite() || !joints.pitch_rad.is_finite() {
            return Err(ReachError::NotFinite);
        }
        if joints.yaw_rad.abs() > self.yaw_limit_rad {
            return Err(ReachError::Yaw {
                yaw_rad: joints.yaw_rad,
                limit_rad: self.yaw_limit_rad,
            });
        }
        if joints.pitch_rad < self.pitch_min_rad || joints.pitch_rad > self.pitch_max_rad {
            return Err(ReachError::Pitch {
                pitch_rad: joints.pitch_rad,
                min_rad: self.pitch_min_rad,
                max_rad: self.pitch_max_rad,
            });
        }
        Ok(())
    }

    /// Forward kinematics: the unit direction, in the body frame, along which the tip travels
    /// from the shoulder for the given joints.
    pub fn tip_direction_in_body(&self, joints: ArmJoints) -> [f64; 3] {
        let (sy, cy) = joints.yaw_rad.sin_cos();
        let (sp, cp) = joints.pitch_rad.sin_cos();
        [cp * cy, cp * sy, -sp]
    }

    /// Forward kinematics: the tip after travelling `travel_m` from the shoulder (the tip stops
    /// at the first contact; the simulator or the real arm's encoders tell where that is).
    pub fn tip_in_body(&self, joints: ArmJoints, travel_m: f64) -> [f64; 3] {
        let d = self.tip_direction_in_body(joints);
        let s = self.shoulder_in_body_m;
        [
            s[0] + travel_m * d[0],
            s[1] + travel_m * d[1],
            s[2] + travel_m * d[2],
        ]
    }
}

/// One completed probe: the force profile of the whole push.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeReading {
    /// Time of the first sample on the robot's clock.
    pub stamp_s: f64,
    pub sample_rate_hz: f64,
    /// Tip force per sample, newtons, clipped to the sensor range.
    pub force_samples_n: Vec<f32>,
    pub joints: ArmJoints,
    /// How far the tip travelled along its line from the shoulder when it stopped (the arm's
    /// encoders): with [`ArmGeometry::tip_in_body`], the point the probe touched, which lies
    /// past the aimed target where the support is lower than the ground the arm aimed at (the
    /// bottom of a ford under the water's surface) and short of it where it is higher. `None`:
    /// the tip met nothing within its travel, or the arm does not report it.
    #[serde(default)]
    pub tip_travel_m: Option<f64>,
}

impl ProbeReading {
    /// Mean force of the samples in the last `window_s` seconds of the profile.
    pub fn mean_force_over_last_s(&self, window_s: f64) -> Option<f32> {
        let n = ((window_s * self.sample_rate_hz).round() as usize).min(self.force_samples_n.len());
        if n == 0 {
            return None;
        }
        let tail = &self.force_samples_n[self.force_samples_n.len() - n..];
        Some(tail.iter().sum::<f32>() / n as f32)
    }
}

/// What the arm is doing.
#[derive(Debug, Clone, PartialEq)]
pub enum ProbeStatus {
    Idle,
    Probing {
        elapsed_s: f64,
    },
    /// A probe finished; this status is reported once, then the arm is `Idle`.
    Done(ProbeReading),
}

/// Why the arm refused a probe.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ArmError {
    /// The message carries the reach error's own (not as a source, so that a chain prints it
    /// once).
    #[error("joints outside the arm's limits: {0}")]
    OutOfReach(ReachError),
    #[error("the base is moving; command zero velocity and wait until it stands still")]
    BaseMoving,
    #[error("another probe is running")]
    Busy,
}

impl From<ReachError> for ArmError {
    fn from(e: ReachError) -> Self {
        Self::OutOfReach(e)
    }
}

/// A force-sensing probing arm driver.
pub trait ProbeArm {
    fn geometry(&self) -> ArmGeometry;
    /// Starts one probe along the joints' line. Refused (and nothing moves) when the joints are
    /// out of limits, the base is moving, or another probe runs.
    fn start_probe(&mut self, joints: ArmJoints) -> Result<(), ArmError>;
    fn poll(&mut self) -> ProbeStatus;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_ahead_target_has_zero_yaw_and_downward_pitch() {
        let g = ArmGeometry::default();
        let j = g.joints_for_target([0.6, 0.0, -0.4]).unwrap();
        assert!(j.yaw_rad.abs() < 1e-12);
        let expected = (0.5f64).atan2(0.35);
        assert!((j.pitch_rad - expected).abs() < 1e-12);
        // The forward kinematics pass through the target.
        let travel = (0.35f64.powi(2) + 0.5f64.powi(2)).sqrt();
        let tip = g.tip_in_body(j, travel);
        assert!((tip[0] - 0.6).abs() < 1e-9 && tip[1].abs() < 1e-9 && (tip[2] + 0.4).abs() < 1e-9);
    }

    #[test]
    fn envelope_is_the_contracts() {
        let g = ArmGeometry::default();
        assert!(matches!(
            g.joints_for_target([0.3, 0.0, -0.4]),
            Err(ReachError::Distance { .. })
        ));
        assert!(matches!(
            g.joints_for_target([0.9, 0.0, -0.4]),
            Err(ReachError::Distance { .. })
        ));
        assert!(matches!(
            g.joints_for_target([-0.5, 0.1, -0.4]),
            Err(ReachError::Bearing { .. })
        ));
        // Beside the torso, at 90 degrees of bearing: reachable by swinging the arm back.
        let j = g.joints_for_target([0.0, 0.5, -0.4]).unwrap();
        assert!(j.yaw_rad > std::f64::consts::FRAC_PI_2);
        assert!(
            g.check_joints(ArmJoints {
                yaw_rad: 0.0,
                pitch_rad: 0.0
            })
            .is_err()
        );
    }
}
