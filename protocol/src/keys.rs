//! Every Zenoh key expression that terraprobe uses, defined once: a typed builder and a parser
//! that round-trip, so that no call site assembles a key with `format!`.
//!
//! ```text
//! terraprobe/v1/robot/{robot_id}/pose                 RobotPose         json
//! terraprobe/v1/robot/{robot_id}/map/local            LocalMap          binary map format
//! terraprobe/v1/robot/{robot_id}/probe/request        ProbeRequest      json
//! terraprobe/v1/robot/{robot_id}/probe/result         ProbeResult       json
//! terraprobe/v1/robot/{robot_id}/probe/unreachable    ProbeUnreachable  json
//! terraprobe/v1/robot/{robot_id}/status               RobotStatus       json
//! terraprobe/v1/robot/{robot_id}/alive                liveliness token  (no payload)
//! terraprobe/v1/robot/{robot_id}/cmd/path             PathUpdate        json
//! terraprobe/v1/robot/{robot_id}/cmd/goal             Goal              json
//! terraprobe/v1/robot/{robot_id}/cmd/stop             StopCommand       json
//! terraprobe/v1/robot/{robot_id}/cmd/probe-decision   ProbeDecision     json
//! terraprobe/v1/robot/{robot_id}/cmd/override         OperatorOverride  json
//! terraprobe/v1/robot/{robot_id}/cmd/fence            Fence             json
//! terraprobe/v1/base/heartbeat                        BaseHeartbeat     json
//! terraprobe/v1/base/alive                            liveliness token  (no payload)
//! ```
//!
//! `cmd/*` topics travel base -> robot; the others robot -> base. The `v1` chunk is
//! [`crate::PROTOCOL_VERSION`], so that peers of different versions do not even see each other's
//! data.

use std::fmt;

use crate::PROTOCOL_VERSION;
use crate::codec::Encoding;
use crate::ids::{RobotId, RobotIdError};

/// The chunks before every key.
pub const KEY_PREFIX: &str = "terraprobe/v1";

// `KEY_PREFIX` spells the version out, because a `const &str` cannot be formatted at compile
// time; this makes the compiler check that it says the same as `PROTOCOL_VERSION`.
const _: () = assert!(
    PROTOCOL_VERSION == 1,
    "update KEY_PREFIX with PROTOCOL_VERSION"
);

/// Which way a topic's data travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    RobotToBase,
    BaseToRobot,
}

/// A robot-scoped topic: the part of the key after `terraprobe/v1/robot/{robot_id}/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum Topic {
    Pose,
    LocalMap,
    ProbeRequest,
    ProbeResult,
    /// A probe spot that no safe pose lets the arm reach.
    ProbeUnreachable,
    Status,
    /// The robot's liveliness token: present while the robot's session is up.
    Alive,
    Path,
    Goal,
    Stop,
    ProbeDecision,
    Override,
    Fence,
}

impl Topic {
    /// Every topic, in declaration order.
    pub const ALL: [Topic; 13] = [
        Topic::Pose,
        Topic::LocalMap,
        Topic::ProbeRequest,
        Topic::ProbeResult,
        Topic::ProbeUnreachable,
        Topic::Status,
        Topic::Alive,
        Topic::Path,
        Topic::Goal,
        Topic::Stop,
        Topic::ProbeDecision,
        Topic::Override,
        Topic::Fence,
    ];

    /// The key chunks after the robot id.
    pub const fn suffix(self) -> &'static str {
        match self {
            Topic::Pose => "pose",
            Topic::LocalMap => "map/local",
            Topic::ProbeRequest => "probe/request",
            Topic::ProbeResult => "probe/result",
            Topic::ProbeUnreachable => "probe/unreachable",
            Topic::Status => "status",
            Topic::Alive => "alive",
            Topic::Path => "cmd/path",
            Topic::Goal => "cmd/goal",
            Topic::Stop => "cmd/stop",
            Topic::ProbeDecision => "cmd/probe-decision",
            Topic::Override => "cmd/override",
            Topic::Fence => "cmd/fence",
        }
    }

    /// The [`crate::codec::Message::TYPE_NAME`] of the payload, or `None` for a liveliness
    /// token, which has no payload.
    pub const fn message_type(self) -> Option<&'static str> {
        match self {
            Topic::Pose => Some("robot_pose"),
            Topic::LocalMap => Some("local_map"),
            Topic::ProbeRequest => Some("probe_request"),
            Topic::ProbeResult => Some("probe_result"),
            Topic::ProbeUnreachable => Some("probe_unreachable"),
            Topic::Status => Some("robot_status"),
            Topic::Alive => None,
            Topic::Path => Some("path_update"),
            Topic::Goal => Some("goal"),
            Topic::Stop => Some("stop_command"),
            Topic::ProbeDecision => Some("probe_decision"),
            Topic::Override => Some("operator_override"),
            Topic::Fence => Some("fence"),
        }
    }

    /// How the payload is encoded, or `None` for a liveliness token.
    pub const fn encoding(self) -> Option<Encoding> {
        match self {
            Topic::Alive => None,
            Topic::LocalMap => Some(Encoding::MapBinary),
            _ => Some(Encoding::Json),
        }
    }

    pub const fn direction(self) -> Direction {
        match self {
            Topic::Path
            | Topic::Goal
            | Topic::Stop
            | Topic::ProbeDecision
            | Topic::Override
            | Topic::Fence => Direction::BaseToRobot,
            _ => Direction::RobotToBase,
        }
    }

    /// This topic for every robot, for subscriptions: `terraprobe/v1/robot/*/pose`.
    pub fn all_robots(self) -> String {
        format!("{KEY_PREFIX}/robot/*/{}", self.suffix())
    }

    fn from_suffix(suffix: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.suffix() == suffix)
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.suffix())
    }
}

/// A base-scoped topic: the part of the key after `terraprobe/v1/base/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum BaseTopic {
    Heartbeat,
    /// The base station's liveliness token.
    Alive,
}

impl BaseTopic {
    pub const ALL: [BaseTopic; 2] = [BaseTopic::Heartbeat, BaseTopic::Alive];

    pub const fn suffix(self) -> &'static str {
        match self {
            BaseTopic::Heartbeat => "heartbeat",
            BaseTopic::Alive => "alive",
        }
    }

    /// See [`Topic::message_type`].
    pub const fn message_type(self) -> Option<&'static str> {
        match self {
            BaseTopic::Heartbeat => Some("base_heartbeat"),
            BaseTopic::Alive => None,
        }
    }

    /// See [`Topic::encoding`].
    pub const fn encoding(self) -> Option<Encoding> {
        match self {
            BaseTopic::Heartbeat => Some(Encoding::Json),
            BaseTopic::Alive => None,
        }
    }

    /// The full key: `terraprobe/v1/base/heartbeat`.
    pub fn key(self) -> String {
        format!("{KEY_PREFIX}/base/{}", self.suffix())
    }

    fn from_suffix(suffix: &str) -> Option<BaseTopic> {
        BaseTopic::ALL.into_iter().find(|t| t.suffix() == suffix)
    }
}

/// Where a message type is published: under a robot, or under the base.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Route {
    Robot(Topic),
    Base(BaseTopic),
}

/// A robot-scoped key; `to_string()` gives `terraprobe/v1/robot/{robot_id}/{topic}`.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RobotKey {
    pub robot_id: RobotId,
    pub topic: Topic,
}

impl RobotKey {
    pub fn new(robot_id: &RobotId, topic: Topic) -> Self {
        Self {
            robot_id: robot_id.clone(),
            topic,
        }
    }

    /// The key expression of every command the base sends `robot_id` (`.../robot/{id}/cmd/*`):
    /// one subscriber on it sees the commands in the order they were sent.
    pub fn commands(robot_id: &RobotId) -> String {
        format!("{KEY_PREFIX}/robot/{robot_id}/cmd/*")
    }

    /// The key on which `robot_id` publishes or receives messages of type `M`.
    pub fn for_message<M: crate::codec::RobotMessage>(robot_id: &RobotId) -> Self {
        Self::new(robot_id, M::TOPIC)
    }
}

impl fmt::Display for RobotKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{KEY_PREFIX}/robot/{}/{}",
            self.robot_id,
            self.topic.suffix()
        )
    }
}

/// What [`parse_key`] found.
///
/// An enum rather than a plain `{ robot_id, topic }`: a subscriber on `terraprobe/v1/**` sees base
/// keys too, and must be able to parse them.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum ParsedKey {
    Robot(RobotKey),
    Base(BaseTopic),
}

impl fmt::Display for ParsedKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParsedKey::Robot(key) => key.fmt(f),
            ParsedKey::Base(topic) => write!(f, "{KEY_PREFIX}/base/{}", topic.suffix()),
        }
    }
}

/// Why a string is not a terraprobe key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum KeyError {
    #[error("key {key:?} does not start with \"terraprobe/\"")]
    NotTerraprobe { key: String },
    #[error("key {key:?} is for protocol version {found:?}, this build speaks \"v1\"")]
    WrongVersion { key: String, found: String },
    #[error("key {key:?} is neither under \"robot/\" nor under \"base/\"")]
    UnknownScope { key: String },
    #[error("key {key:?} has a bad robot id: {source}")]
    BadRobotId { key: String, source: RobotIdError },
    #[error("key {key:?} names no known topic")]
    UnknownTopic { key: String },
}

/// Parses a concrete key (no wildcards) back into its robot id and topic, or base topic.
///
/// Round-trips: `parse_key(&key.to_string()) == Ok(key)` for every key this module builds.
pub fn parse_key(key: &str) -> Result<ParsedKey, KeyError> {
    let owned = || key.to_owned();
    let rest = key
        .strip_prefix("terraprobe/")
        .ok_or_else(|| KeyError::NotTerraprobe { key: owned() })?;
    let (version, rest) = rest.split_once('/').unwrap_or((rest, ""));
    if version != "v1" {
        return Err(KeyError::WrongVersion {
            key: owned(),
            found: version.to_owned(),
        });
    }
    if let Some(rest) = rest.strip_prefix("robot/") {
        let (id, suffix) = rest
            .split_once('/')
            .ok_or_else(|| KeyError::UnknownTopic { key: owned() })?;
        let robot_id = RobotId::new(id).map_err(|source| KeyError::BadRobotId {
            key: owned(),
            source,
        })?;
        let topic =
            Topic::from_suffix(suffix).ok_or_else(|| KeyError::UnknownTopic { key: owned() })?;
        Ok(ParsedKey::Robot(RobotKey { robot_id, topic }))
    } else if let Some(suffix) = rest.strip_prefix("base/") {
        let topic = BaseTopic::from_suffix(suffix)
            .ok_or_else(|| KeyError::UnknownTopic { key: owned() })?;
        Ok(ParsedKey::Base(topic))
    } else {
        Err(KeyError::UnknownScope { key: owned() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suffixes_are_unique() {
        for (i, a) in Topic::ALL.iter().enumerate() {
            for b in &Topic::ALL[i + 1..] {
                assert_ne!(a.suffix(), b.suffix());
            }
        }
    }

    #[test]
    fn key_prefix_matches_version() {
        assert_eq!(KEY_PREFIX, format!("terraprobe/v{PROTOCOL_VERSION}"));
    }

    #[test]
    fn commands_cover_exactly_the_command_topics() {
        let id = RobotId::new("r1").unwrap();
        let prefix = RobotKey::commands(&id).trim_end_matches('*').to_owned();
        for topic in Topic::ALL {
            let key = RobotKey::new(&id, topic).to_string();
            let is_command = matches!(
                topic,
                Topic::Path
                    | Topic::Goal
                    | Topic::Stop
                    | Topic::ProbeDecision
                    | Topic::Override
                    | Topic::Fence
            );
            assert_eq!(key.starts_with(&prefix), is_command, "{key}");
        }
    }
}
