//! Messages that the base station (on its own or for the operator) sends to a robot.

use serde::{Deserialize, Serialize};

use crate::ids::{GoalId, ProbeId, RegionId};
use crate::robot_to_base::Verdict;
use crate::validate::{
    self, MAX_COORD_M, MAX_KEEP_OUT_ZONES, MAX_OUTLINE_VERTICES, MAX_WAYPOINTS, Validate,
    ValidationError,
};

/// The path that the robot should follow now, or the news that there is none.
///
/// A new `PathUpdate` replaces the previous one entirely.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PathUpdate {
    /// Increases by one per update; a robot ignores an update older than the one it follows.
    pub seq: u64,
    pub stamp_s: f64,
    /// The `seq` of the newest local map that the global map held when the plan was made, so
    /// the robot can tell how stale the plan's view of the ground is.
    pub map_seq: u64,
    /// The goal the plan leads to.
    #[serde(default)]
    pub goal_id: Option<GoalId>,
    pub plan: Plan,
}

/// A plan, or the reason that there is none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
#[non_exhaustive]
pub enum Plan {
    /// Walk through `waypoints` in order.
    Planned {
        /// World `[x, y]` in metres, from near the robot to the goal.
        waypoints: Vec<[f64; 2]>,
        /// The planner's cost of the whole path (dimensionless, comparable between plans).
        cost: f64,
        length_m: f64,
    },
    /// No safe path exists on the current map: the robot must stop where it is rather than keep
    /// following an old path or walk anywhere else.
    NoPath { reason: String },
}

/// The point of the polyline `path` nearest `from`: its segment (from `path[i]` to
/// `path[i + 1]`), the fraction of that segment at which it lies, and its distance from `from`;
/// `None` with fewer than two points.
pub fn nearest_on_polyline(path: &[[f64; 2]], from: [f64; 2]) -> Option<(usize, f64, f64)> {
    let mut best: Option<(usize, f64, f64)> = None;
    for (i, pair) in path.windows(2).enumerate() {
        let (a, b) = (pair[0], pair[1]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 {
            (((from[0] - a[0]) * dx + (from[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d = (a[0] + t * dx - from[0]).hypot(a[1] + t * dy - from[1]);
        if best.is_none_or(|(_, _, bd)| d < bd) {
            best = Some((i, t, d));
        }
    }
    best
}

/// The point `s_m` metres along the polyline `waypoints` from its point nearest `from`; `None`
/// when the polyline ends sooner (or is empty).
pub fn point_along(waypoints: &[[f64; 2]], from: [f64; 2], s_m: f64) -> Option<[f64; 2]> {
    let mut left = s_m.max(0.0);
    if let [only] = waypoints {
        return (left == 0.0).then_some(*only);
    }
    let lerp =
        |a: [f64; 2], b: [f64; 2], u: f64| [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])];
    let (first, u, _) = nearest_on_polyline(waypoints, from)?;
    let seg = |i: usize| {
        (waypoints[i + 1][0] - waypoints[i][0]).hypot(waypoints[i + 1][1] - waypoints[i][1])
    };
    let mut offset = u * seg(first);
    for pair in waypoints.windows(2).skip(first) {
        let (a, b) = (pair[0], pair[1]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if offset + left <= len {
            return Some(lerp(
                a,
                b,
                if len > 0.0 {
                    (offset + left) / len
                } else {
                    0.0
                },
            ));
        }
        left -= len - offset;
        offset = 0.0;
    }
    None
}

impl Validate for PathUpdate {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::stamp("stamp_s", self.stamp_s)?;
        match &self.plan {
            Plan::Planned {
                waypoints,
                cost,
                length_m,
            } => {
                if waypoints.is_empty() {
                    return Err(ValidationError::invalid(
                        "plan.waypoints",
                        "is empty (send no_path instead)",
                    ));
                }
                validate::max_len("plan.waypoints", waypoints.len(), MAX_WAYPOINTS)?;
                for (i, &[x, y]) in waypoints.iter().enumerate() {
                    validate::coord("plan.waypoints", x).map_err(|e| e.at_index(i))?;
                    validate::coord("plan.waypoints", y).map_err(|e| e.at_index(i))?;
                }
                validate::in_range("plan.cost", *cost, 0.0, f64::MAX)?;
                validate::in_range("plan.length_m", *length_m, 0.0, f64::MAX)
            }
            Plan::NoPath { reason } => validate::text("plan.reason", reason),
        }
    }
}

/// Where the operator wants the robot to go.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    pub goal_id: GoalId,
    pub x_m: f64,
    pub y_m: f64,
    /// The goal is reached when the robot's x-y position is within this distance.
    pub tolerance_m: f64,
}

impl Validate for Goal {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::coord("x_m", self.x_m)?;
        validate::coord("y_m", self.y_m)?;
        validate::positive("tolerance_m", self.tolerance_m, MAX_COORD_M)
    }
}

/// Stop the robot where it stands, or let it resume.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StopCommand {
    /// `true`: stop and stay stopped. `false`: resume.
    pub stop: bool,
    #[serde(default)]
    pub reason: String,
}

impl Validate for StopCommand {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::text("reason", &self.reason)
    }
}

/// Who decided on a probe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum DecidedBy {
    /// A person at the console.
    Operator,
    /// The base station's configured policy (for example "always approve").
    Policy,
    /// No operator answered in time, and the base applied its default.
    Timeout,
}

/// The answer to a [`crate::robot_to_base::ProbeRequest`] with the same `probe_id`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeDecision {
    pub probe_id: ProbeId,
    /// `true`: probe. `false`: do not, and treat the region as impassable.
    pub approved: bool,
    pub decided_by: DecidedBy,
}

impl Validate for ProbeDecision {
    fn validate(&self) -> Result<(), ValidationError> {
        Ok(())
    }
}

/// An operator's verdict on a region, which replaces whatever the probe or vision said.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorOverride {
    pub region_id: RegionId,
    pub verdict: Verdict,
    pub stamp_s: f64,
    /// Who overrode, for the record.
    pub operator: String,
}

impl Validate for OperatorOverride {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::stamp("stamp_s", self.stamp_s)?;
        validate::name("operator", &self.operator)
    }
}

/// Where the robot may go at all: the field's boundary and the operator's keep-out zones. A new
/// `Fence` replaces the previous one; the robot's motion layer treats everything outside
/// `keep_in` and inside any `keep_out` polygon as ground no part of the body may touch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fence {
    /// `[[min_x, min_y], [max_x, max_y]]` of the field in world metres, if it is bounded.
    #[serde(default)]
    pub keep_in: Option<[[f64; 2]; 2]>,
    /// Simple polygons (world metres, at least 3 vertices each) the robot must not enter.
    #[serde(default)]
    pub keep_out: Vec<Vec<[f64; 2]>>,
}

impl Validate for Fence {
    fn validate(&self) -> Result<(), ValidationError> {
        if let Some(corners) = &self.keep_in {
            for (c, corner) in corners.iter().enumerate() {
                for (axis, &v) in corner.iter().enumerate() {
                    validate::coord("keep_in", v).map_err(|e| e.at_index(c).at_index(axis))?;
                }
            }
            // An empty field would leave the robot no ground at all: a sender's bug, not a fence.
            let [min, max] = *corners;
            for (axis, name) in ["x", "y"].into_iter().enumerate() {
                if min[axis] >= max[axis] {
                    return Err(ValidationError::invalid(
                        "keep_in",
                        format!(
                            "min {name} ({}) is not below max {name} ({})",
                            min[axis], max[axis]
                        ),
                    ));
                }
            }
        }
        validate::max_len("keep_out", self.keep_out.len(), MAX_KEEP_OUT_ZONES)?;
        for (p, polygon) in self.keep_out.iter().enumerate() {
            // Fewer than 3 vertices enclose nothing, so such a zone would keep the robot out of
            // nothing while the operator believes it does.
            if polygon.len() < 3 {
                return Err(ValidationError::invalid(
                    "keep_out",
                    format!("has {} vertices, a polygon needs at least 3", polygon.len()),
                )
                .at_index(p));
            }
            validate::max_len("keep_out", polygon.len(), MAX_OUTLINE_VERTICES)
                .map_err(|e| e.at_index(p))?;
            for (v, &[x, y]) in polygon.iter().enumerate() {
                validate::coord("keep_out", x).map_err(|e| e.at_index(p).at_index(v))?;
                validate::coord("keep_out", y).map_err(|e| e.at_index(p).at_index(v))?;
            }
        }
        Ok(())
    }
}

/// Published by the base at a fixed rate, so a robot that stops hearing it knows that the link
/// (and so operator control) is lost, and stops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaseHeartbeat {
    pub seq: u64,
    pub stamp_s: f64,
}

impl Validate for BaseHeartbeat {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::stamp("stamp_s", self.stamp_s)
    }
}

#[cfg(test)]
mod tests {
    use super::point_along;

    #[test]
    fn a_point_along_a_polyline_is_measured_over_its_corners_from_the_nearest_point() {
        let path = [[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]];
        let start = [0.0, 0.0];
        assert_eq!(point_along(&path, start, 0.0), Some([0.0, 0.0]));
        assert_eq!(point_along(&path, start, 0.5), Some([0.5, 0.0]));
        assert_eq!(point_along(&path, start, 2.0), Some([1.0, 1.0]));
        assert_eq!(point_along(&path, start, 3.0), Some([1.0, 2.0]));
        assert_eq!(point_along(&path, start, 3.1), None);
        // From beside the path's middle: measured from the point nearest it.
        assert_eq!(point_along(&path, [0.5, -0.3], 1.0), Some([1.0, 0.5]));
        assert_eq!(point_along(&path, [1.4, 1.0], 0.5), Some([1.0, 1.5]));
        assert_eq!(point_along(&path, [1.4, 1.0], 1.5), None);
        assert_eq!(point_along(&[], start, 0.0), None);
        assert_eq!(point_along(&[[2.0, 2.0]], start, 0.0), Some([2.0, 2.0]));
        assert_eq!(point_along(&[[2.0, 2.0]], start, 0.5), None);
    }
}
