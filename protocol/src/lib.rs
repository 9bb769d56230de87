//! The terraprobe wire protocol: what robots and the base station say to each other over Zenoh,
//! on which keys, and in which bytes.
//!
//! Invariant: this crate holds plain data, the key table and the codec, and nothing else: no
//! Zenoh, no async runtime, no I/O. Binaries move its bytes; they never build a key with
//! `format!` nor encode a message any other way than [`codec::encode`].
//!
//! Modules:
//! - [`robot_to_base`]: what a robot publishes (pose, probe requests and results, probe spots
//!   the arm cannot reach, status; its local map lives in [`map`]).
//! - [`base_to_robot`]: what the base station sends (path or "no path", goal, stop, probe
//!   decisions, operator overrides, the fence, heartbeat).
//! - [`map`]: [`map::LocalMap`] and its compact binary format, documented byte by byte.
//! - [`mapfile`]: map files for other tools: numpy `.npz` (every layer) and ROS `map_server`.
//! - [`keys`]: every key expression, with a typed builder and a parser.
//! - [`codec`]: the one `encode` / `decode` pair, and the [`codec::Message`] trait that ties
//!   each type to its key and encoding.
//! - [`validate`]: the [`validate::Validate`] trait and the limits it enforces; `decode` always
//!   validates.
//! - [`ids`]: [`ids::RobotId`] and the numeric ids.
//!
//! The wire format is pinned by the golden files in `protocol/tests/golden/`: a change to them
//! is a protocol change, and a protocol change that old peers cannot read bumps
//! [`PROTOCOL_VERSION`].

pub mod base_to_robot;
pub mod codec;
pub mod ids;
pub mod keys;
pub mod map;
pub mod mapfile;
pub mod robot_to_base;
pub mod validate;

/// The protocol version: the `v` of every JSON envelope, the version field of the binary map
/// format, and the `v1` in every key.
pub const PROTOCOL_VERSION: u16 = 1;

pub use base_to_robot::{
    BaseHeartbeat, DecidedBy, Fence, Goal, OperatorOverride, PathUpdate, Plan, ProbeDecision,
    StopCommand, nearest_on_polyline, point_along,
};
pub use codec::{BaseMessage, DecodeError, Encoding, Message, RobotMessage, decode, encode};
pub use ids::{GoalId, ProbeId, RegionId, RobotId, RobotIdError};
pub use keys::{BaseTopic, KeyError, ParsedKey, RobotKey, Route, Topic, parse_key};
pub use map::{CapturePose, LocalMap, MapLayer, Quantisation};
pub use robot_to_base::{
    BoundingBox, ProbeRequest, ProbeResult, ProbeUnreachable, RobotMode, RobotPose, RobotStatus,
    SemanticClass, Verdict,
};
pub use validate::{Validate, ValidationError};
