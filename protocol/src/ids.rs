//! Identifiers: the robot's name (which appears in every robot-scoped key) and the numeric ids
//! that tie a probe request to its decision and result, a region to its override, a goal to its
//! path.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// The longest robot id, in bytes.
pub const ROBOT_ID_MAX_LEN: usize = 32;

/// A robot's name, as it appears in key expressions: `terraprobe/v1/robot/{robot_id}/...`.
///
/// Invariant: matches `[a-z0-9][a-z0-9_-]{0,31}`. The alphabet keeps the id a single, literal
/// key-expression chunk (no `/`, `*`, `$`, `?`, `#`), and lower case keeps `Alpha` and `alpha`
/// from being two robots. The only way to build one is through [`RobotId::new`] (or `FromStr`,
/// or serde), which checks this.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct RobotId(String);

/// Why a string is not a valid [`RobotId`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum RobotIdError {
    #[error("robot id is empty")]
    Empty,
    #[error("robot id is {len} bytes long, at most {ROBOT_ID_MAX_LEN} allowed")]
    TooLong { len: usize },
    #[error("robot id must start with a-z or 0-9, not {found:?}")]
    BadFirst { found: char },
    #[error("robot id may contain only a-z, 0-9, '_' and '-', found {found:?}")]
    BadChar { found: char },
}

impl RobotId {
    /// Checks `id` against `[a-z0-9][a-z0-9_-]{0,31}`.
    pub fn new(id: impl Into<String>) -> Result<Self, RobotIdError> {
        let id = id.into();
        Self::check(&id)?;
        Ok(Self(id))
    }

    fn check(id: &str) -> Result<(), RobotIdError> {
        let mut chars = id.chars();
        let first = chars.next().ok_or(RobotIdError::Empty)?;
        if id.len() > ROBOT_ID_MAX_LEN {
            return Err(RobotIdError::TooLong { len: id.len() });
        }
        if !(first.is_ascii_lowercase() || first.is_ascii_digit()) {
            return Err(RobotIdError::BadFirst { found: first });
        }
        match chars
            .find(|&c| !(c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-'))
        {
            Some(found) => Err(RobotIdError::BadChar { found }),
            None => Ok(()),
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl FromStr for RobotId {
    type Err = RobotIdError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

impl TryFrom<String> for RobotId {
    type Error = RobotIdError;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        Self::new(s)
    }
}

impl From<RobotId> for String {
    fn from(id: RobotId) -> Self {
        id.0
    }
}

impl AsRef<str> for RobotId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

/// Declares a numeric id newtype that serialises as a bare JSON number.
macro_rules! numeric_id {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[serde(transparent)]
        pub struct $name(pub u64);

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "{}", self.0)
            }
        }
    };
}

numeric_id!(
    /// Names one probe, from the robot's request through the base's decision to the result.
    /// Chosen by the robot; unique per robot.
    ProbeId
);
numeric_id!(
    /// Names one questionable region (a connected patch of one semantic class). Chosen by the
    /// robot that found it; the base uses it to attach probe results and operator overrides.
    RegionId
);
numeric_id!(
    /// Names one goal, so that a path and the robot's "goal reached" can say which goal they
    /// are about. Chosen by the base station.
    GoalId
);

#[cfg(test)]
mod tests {
    use super::*;

    fn check(input: &str, expected: Result<(), RobotIdError>) {
        assert_eq!(RobotId::new(input).map(|_| ()), expected, "input {input:?}");
    }

    #[test]
    fn robot_id_rules() {
        check("a", Ok(()));
        check("0", Ok(()));
        check("spot-01_b", Ok(()));
        check(&"a".repeat(32), Ok(()));
        check("", Err(RobotIdError::Empty));
        check(&"a".repeat(33), Err(RobotIdError::TooLong { len: 33 }));
        check("-a", Err(RobotIdError::BadFirst { found: '-' }));
        check("_a", Err(RobotIdError::BadFirst { found: '_' }));
        check("Alpha", Err(RobotIdError::BadFirst { found: 'A' }));
        check("a/b", Err(RobotIdError::BadChar { found: '/' }));
        check("a*", Err(RobotIdError::BadChar { found: '*' }));
        check("aB", Err(RobotIdError::BadChar { found: 'B' }));
        check("ré", Err(RobotIdError::BadChar { found: 'é' }));
    }

    #[test]
    fn robot_id_serde_validates() {
        let id: RobotId = serde_json::from_str("\"spot-1\"").unwrap();
        assert_eq!(id.to_string(), "spot-1");
        assert_eq!(serde_json::to_string(&id).unwrap(), "\"spot-1\"");
        assert!(serde_json::from_str::<RobotId>("\"Spot\"").is_err());
    }
}
