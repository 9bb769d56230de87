//! Messages that a robot publishes and the base station (and the operator console) reads.
//!
//! [`LocalMap`] travels this way too; it lives in [`crate::map`] beside its binary format.

use serde::{Deserialize, Serialize};

use crate::ids::{GoalId, ProbeId, RegionId};
use crate::validate::{
    self, MAX_FORCE_SAMPLES, MAX_OUTLINE_VERTICES, MAX_SAMPLE_RATE_HZ, MAX_SPEED_MPS,
    MAX_YAW_RATE_RADPS, Validate, ValidationError,
};

pub use crate::map::LocalMap;

/// The robot's pose in the world frame (z up, heading counter-clockwise from world x) and its
/// body velocity, as estimated by the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotPose {
    /// Increases by one per published pose, so that a reader can spot gaps.
    pub seq: u64,
    pub stamp_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub heading_rad: f64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    /// Speed along the body's forward axis; negative when walking backwards.
    pub forward_speed_mps: f64,
    pub yaw_rate_radps: f64,
}

impl Validate for RobotPose {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::stamp("stamp_s", self.stamp_s)?;
        validate::coord("x_m", self.x_m)?;
        validate::coord("y_m", self.y_m)?;
        validate::coord("z_m", self.z_m)?;
        validate::angle("heading_rad", self.heading_rad)?;
        validate::angle("roll_rad", self.roll_rad)?;
        validate::angle("pitch_rad", self.pitch_rad)?;
        validate::in_range(
            "forward_speed_mps",
            self.forward_speed_mps,
            -MAX_SPEED_MPS,
            MAX_SPEED_MPS,
        )?;
        validate::in_range(
            "yaw_rate_radps",
            self.yaw_rate_radps,
            -MAX_YAW_RATE_RADPS,
            MAX_YAW_RATE_RADPS,
        )
    }
}

/// The semantic class that makes a region questionable, and so worth a probe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum SemanticClass {
    Plants,
    Water,
}

/// An axis-aligned box in the world x-y plane, in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoundingBox {
    pub min_x_m: f64,
    pub min_y_m: f64,
    pub max_x_m: f64,
    pub max_y_m: f64,
}

impl Validate for BoundingBox {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::coord("bbox.min_x_m", self.min_x_m)?;
        validate::coord("bbox.min_y_m", self.min_y_m)?;
        validate::coord("bbox.max_x_m", self.max_x_m)?;
        validate::coord("bbox.max_y_m", self.max_y_m)?;
        if self.min_x_m > self.max_x_m || self.min_y_m > self.max_y_m {
            return Err(ValidationError::invalid("bbox", "min is greater than max"));
        }
        Ok(())
    }
}

/// The robot found a questionable region and wants to probe it at `target`. The base answers
/// with a [`crate::base_to_robot::ProbeDecision`] carrying the same `probe_id`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeRequest {
    pub probe_id: ProbeId,
    pub region_id: RegionId,
    pub class: SemanticClass,
    /// The region's area, which tells the operator how much ground one probe will speak for.
    pub area_m2: f64,
    /// Where the probe will touch the ground, in world metres.
    pub target_x_m: f64,
    pub target_y_m: f64,
    /// The region's extent.
    pub bbox: BoundingBox,
    /// The region's outline, counter-clockwise, in world metres; empty when the robot sends
    /// only the box.
    #[serde(default)]
    pub outline_m: Vec<[f64; 2]>,
    pub stamp_s: f64,
}

impl Validate for ProbeRequest {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::in_range("area_m2", self.area_m2, 0.0, 1.0e12)?;
        validate::coord("target_x_m", self.target_x_m)?;
        validate::coord("target_y_m", self.target_y_m)?;
        self.bbox.validate()?;
        validate::max_len("outline_m", self.outline_m.len(), MAX_OUTLINE_VERTICES)?;
        for (i, &[x, y]) in self.outline_m.iter().enumerate() {
            validate::coord("outline_m", x).map_err(|e| e.at_index(i))?;
            validate::coord("outline_m", y).map_err(|e| e.at_index(i))?;
        }
        validate::stamp("stamp_s", self.stamp_s)
    }
}

/// What a probe (or an operator) says about a region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Verdict {
    /// Walkable, perhaps soft: collapsibility at most the robot's limit.
    Traversable,
    /// Do not step here.
    Impassable,
}

/// The outcome of one probe: the measured force profile, the forces that Eq. 5 uses, and the
/// collapsibility and verdict computed from them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeResult {
    pub probe_id: ProbeId,
    pub region_id: RegionId,
    /// Where the probe touched the ground, in world metres.
    pub target_x_m: f64,
    pub target_y_m: f64,
    pub stamp_s: f64,
    /// The rate of `force_samples_n`, normally 100 Hz.
    pub sample_rate_hz: f64,
    /// The force profile over the push, one sample per `1 / sample_rate_hz` seconds.
    pub force_samples_n: Vec<f32>,
    /// The terrain's force: the profile averaged over the final window of the push.
    pub f_ext_n: f64,
    /// The hard-ground reference force for the same push.
    pub f_hard_n: f64,
    /// `clamp((f_hard_n - f_ext_n) / f_hard_n, 0, 1)`: 0 holds like hard ground, 1 holds nothing.
    pub collapsibility: f64,
    pub verdict: Verdict,
}

impl Validate for ProbeResult {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::coord("target_x_m", self.target_x_m)?;
        validate::coord("target_y_m", self.target_y_m)?;
        validate::stamp("stamp_s", self.stamp_s)?;
        validate::positive("sample_rate_hz", self.sample_rate_hz, MAX_SAMPLE_RATE_HZ)?;
        validate::max_len(
            "force_samples_n",
            self.force_samples_n.len(),
            MAX_FORCE_SAMPLES,
        )?;
        for (i, &f) in self.force_samples_n.iter().enumerate() {
            validate::force("force_samples_n", f64::from(f)).map_err(|e| e.at_index(i))?;
        }
        validate::force("f_ext_n", self.f_ext_n)?;
        validate::force("f_hard_n", self.f_hard_n)?;
        if self.f_hard_n <= 0.0 {
            return Err(ValidationError::invalid(
                "f_hard_n",
                "must be positive (collapsibility divides by it)",
            ));
        }
        validate::in_range("collapsibility", self.collapsibility, 0.0, 1.0)
    }
}

/// No safe pose lets the arm reach ground the robot's way needs probed: the robot avoids that
/// ground (as if a probe had found it collapsing) and says so, so that the operator knows why
/// the path bends, and can override the region if the ground is known to be firm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeUnreachable {
    pub region_id: RegionId,
    pub class: SemanticClass,
    /// The spot the arm could not reach, world metres.
    pub target_x_m: f64,
    pub target_y_m: f64,
    /// Why, for people ("no safe pose from which the arm reaches it (3 spots tried)").
    pub reason: String,
    pub stamp_s: f64,
}

impl Validate for ProbeUnreachable {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::coord("target_x_m", self.target_x_m)?;
        validate::coord("target_y_m", self.target_y_m)?;
        validate::text("reason", &self.reason)?;
        validate::stamp("stamp_s", self.stamp_s)
    }
}

/// What the robot is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum RobotMode {
    /// No goal, or the goal is reached.
    Idle,
    /// Following a path.
    Walking,
    /// Walking to a spot from which the arm reaches a probe target.
    ApproachingProbe,
    /// Standing at the border of a questionable region until the base decides on a probe.
    WaitingForApproval,
    /// Standing still with the arm pushing on the ground.
    Probing,
    /// Stowing the arm and taking up the path again after a probe.
    Resuming,
    /// Halted: by an operator's stop, a "no path" answer, a lost link, or a fault (`reason` says).
    Stopped,
    /// Holding: no progress toward the goal for the configured time (`reason` says why); it
    /// stays until the path changes, a new goal comes, or the operator stops and resumes it.
    Stuck,
}

/// The robot's state, for the operator and the base's bookkeeping. Published at a low rate and
/// on every mode change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotStatus {
    pub stamp_s: f64,
    pub mode: RobotMode,
    /// Why the robot is in this mode, for people ("waiting for probe 7", "no safe path").
    #[serde(default)]
    pub reason: String,
    /// The goal that the robot is working on or last reached.
    #[serde(default)]
    pub goal_id: Option<GoalId>,
    /// The robot stands within the tolerance of `goal_id`.
    #[serde(default)]
    pub goal_reached: bool,
    /// Seconds since the robot received the path it follows; `None` when it has none.
    #[serde(default)]
    pub path_age_s: Option<f64>,
    /// The `seq` of the last [`crate::base_to_robot::PathUpdate`] received.
    #[serde(default)]
    pub last_path_seq: Option<u64>,
    /// Probes completed since start.
    #[serde(default)]
    pub probes_completed: u32,
    /// Local maps published since start.
    #[serde(default)]
    pub maps_published: u64,
    /// Commands from the base station the robot obeyed since start: a new goal, a stop, a
    /// resume, a probe decision, an operator override, a fence (paths are not counted).
    #[serde(default)]
    pub commands_obeyed: u64,
    /// Commands the robot refused since start because they failed to decode or validate
    /// (commands the link's access control refuses never reach it).
    #[serde(default)]
    pub commands_refused: u64,
}

impl Validate for RobotStatus {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::stamp("stamp_s", self.stamp_s)?;
        validate::text("reason", &self.reason)?;
        if let Some(age) = self.path_age_s {
            validate::in_range("path_age_s", age, 0.0, f64::MAX)?;
        }
        Ok(())
    }
}
