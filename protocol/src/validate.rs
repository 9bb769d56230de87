//! The [`Validate`] trait, the limits it enforces, and the small checks that every message's
//! `validate` is written with.
//!
//! Validation is what makes a decoded message safe to act on: a robot must not walk towards a NaN
//! waypoint, and a base station must not allocate a map that a hostile peer says is 10^9 cells
//! wide. [`crate::codec::decode`] always validates; senders may call `validate` before sending to
//! find their own bugs early.

use std::borrow::Cow;

/// The sensor range of the probe's force sensor.
pub const FORCE_SENSOR_MAX_N: f64 = 450.0;
/// How far outside `0..=FORCE_SENSOR_MAX_N` a reading may lie and still be accepted: a real
/// sensor reads slightly negative at rest and may overshoot on impact, and such a reading is
/// noise to filter, not a reason to drop the whole probe.
pub const FORCE_SLACK_N: f64 = 50.0;
/// The most force samples in one probe result: two minutes at 100 Hz.
pub const MAX_FORCE_SAMPLES: usize = 12_000;
/// The highest force sample rate accepted.
pub const MAX_SAMPLE_RATE_HZ: f64 = 10_000.0;
/// The most waypoints in one path. A straight 8-connected path across a 4096-cell map has 4096
/// cells, and a winding one a few times that.
pub const MAX_WAYPOINTS: usize = 16_384;
/// The most vertices in a region outline, and in a keep-out polygon.
pub const MAX_OUTLINE_VERTICES: usize = 1_024;
/// The most keep-out polygons in one fence. An operator draws a handful; the bound keeps a hostile
/// fence from making the robot test every cell against millions of vertices.
pub const MAX_KEEP_OUT_ZONES: usize = 64;
/// The longest free text (reasons), in bytes.
pub const MAX_TEXT_LEN: usize = 256;
/// The longest name (operator, layer), in bytes.
pub const MAX_NAME_LEN: usize = 64;
/// The largest absolute coordinate, in metres. Far larger than any site, small enough that
/// `f64` arithmetic on it keeps sub-millimetre precision.
pub const MAX_COORD_M: f64 = 1.0e7;
/// The largest speed magnitude accepted in a pose, in metres per second.
pub const MAX_SPEED_MPS: f64 = 20.0;
/// The largest yaw rate magnitude accepted in a pose, in radians per second.
pub const MAX_YAW_RATE_RADPS: f64 = 20.0;

/// A message that can say whether it is fit to act on.
pub trait Validate {
    /// Checks every number is finite and in its range, every length within its bound.
    fn validate(&self) -> Result<(), ValidationError>;
}

/// Why a message failed validation: which field (a path such as `layers[2].values[17]`) and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ValidationError {
    #[error("{field} is not finite ({value})")]
    NotFinite {
        field: Cow<'static, str>,
        value: f64,
    },
    #[error("{field} = {value} is outside {min}..={max}")]
    OutOfRange {
        field: Cow<'static, str>,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{field} has {len} entries, at most {max} allowed")]
    TooLong {
        field: Cow<'static, str>,
        len: usize,
        max: usize,
    },
    #[error("{field} has {len} entries, expected {expected}")]
    WrongLength {
        field: Cow<'static, str>,
        len: usize,
        expected: usize,
    },
    #[error("{field}: {reason}")]
    Invalid {
        field: Cow<'static, str>,
        reason: Cow<'static, str>,
    },
}

impl ValidationError {
    /// The field the error is about.
    pub fn field(&self) -> &str {
        match self {
            Self::NotFinite { field, .. }
            | Self::OutOfRange { field, .. }
            | Self::TooLong { field, .. }
            | Self::WrongLength { field, .. }
            | Self::Invalid { field, .. } => field,
        }
    }

    /// The same error, about entry `i` of the list the field names: `values` becomes `values[i]`.
    pub(crate) fn at_index(mut self, i: usize) -> Self {
        let field = match &mut self {
            Self::NotFinite { field, .. }
            | Self::OutOfRange { field, .. }
            | Self::TooLong { field, .. }
            | Self::WrongLength { field, .. }
            | Self::Invalid { field, .. } => field,
        };
        *field = format!("{field}[{i}]").into();
        self
    }

    pub(crate) fn invalid(
        field: impl Into<Cow<'static, str>>,
        reason: impl Into<Cow<'static, str>>,
    ) -> Self {
        Self::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// `value` is finite and in `min..=max`.
pub(crate) fn in_range(
    field: impl Into<Cow<'static, str>>,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), ValidationError> {
    let field = field.into();
    if !value.is_finite() {
        return Err(ValidationError::NotFinite { field, value });
    }
    if value < min || value > max {
        return Err(ValidationError::OutOfRange {
            field,
            value,
            min,
            max,
        });
    }
    Ok(())
}

/// `value` is finite and strictly positive, and at most `max`.
pub(crate) fn positive(
    field: impl Into<Cow<'static, str>>,
    value: f64,
    max: f64,
) -> Result<(), ValidationError> {
    let field = field.into();
    if value.is_finite() && value <= 0.0 {
        return Err(ValidationError::Invalid {
            field,
            reason: format!("{value} is not positive").into(),
        });
    }
    in_range(field, value, 0.0, max)
}

/// A time stamp: seconds since the run's epoch (simulated time starts at 0, wall time at the
/// Unix epoch), so finite and not negative.
pub(crate) fn stamp(field: &'static str, value: f64) -> Result<(), ValidationError> {
    in_range(field, value, 0.0, f64::MAX)
}

/// A world coordinate, in metres.
pub(crate) fn coord(
    field: impl Into<Cow<'static, str>>,
    value: f64,
) -> Result<(), ValidationError> {
    in_range(field, value, -MAX_COORD_M, MAX_COORD_M)
}

/// An angle, in radians: finite and within two turns either way, which any wrapped or unwrapped
/// heading of a sane sender is.
pub(crate) fn angle(field: &'static str, value: f64) -> Result<(), ValidationError> {
    let two_turns = 4.0 * std::f64::consts::PI;
    in_range(field, value, -two_turns, two_turns)
}

/// A list of at most `max` entries.
pub(crate) fn max_len(field: &'static str, len: usize, max: usize) -> Result<(), ValidationError> {
    if len > max {
        Err(ValidationError::TooLong {
            field: field.into(),
            len,
            max,
        })
    } else {
        Ok(())
    }
}

/// Free text: at most [`MAX_TEXT_LEN`] bytes, no control characters except newline and tab
/// (the text ends up in logs and on the operator's screen).
pub(crate) fn text(field: &'static str, value: &str) -> Result<(), ValidationError> {
    max_len(field, value.len(), MAX_TEXT_LEN)?;
    if value
        .chars()
        .any(|c| c.is_control() && c != '\n' && c != '\t')
    {
        return Err(ValidationError::invalid(
            field,
            "contains a control character",
        ));
    }
    Ok(())
}

/// A name: 1 to [`MAX_NAME_LEN`] bytes, no control characters.
pub(crate) fn name(field: &'static str, value: &str) -> Result<(), ValidationError> {
    if value.is_empty() {
        return Err(ValidationError::invalid(field, "is empty"));
    }
    max_len(field, value.len(), MAX_NAME_LEN)?;
    if value.chars().any(char::is_control) {
        return Err(ValidationError::invalid(
            field,
            "contains a control character",
        ));
    }
    Ok(())
}

/// A force reading, in newtons: within the sensor range, with [`FORCE_SLACK_N`] either side.
pub(crate) fn force(
    field: impl Into<Cow<'static, str>>,
    value: f64,
) -> Result<(), ValidationError> {
    in_range(
        field,
        value,
        -FORCE_SLACK_N,
        FORCE_SENSOR_MAX_N + FORCE_SLACK_N,
    )
}
