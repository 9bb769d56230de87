//! The one codec entry point: [`encode`] and [`decode`], for every [`Message`].
//!
//! Two encodings, chosen per message type (see [`Message::ENCODING`]):
//!
//! - **JSON envelope** for everything that a browser or a Python script reads:
//!   `{"v":1,"type":"robot_pose","body":{...}}`. `v` is [`PROTOCOL_VERSION`], `type` is
//!   [`Message::TYPE_NAME`], `body` is the message's serde form. [`decode`] checks `v` and `type`
//!   before it reads the body, so that a peer of another version, or a message sent to the wrong
//!   key, gets an error that says so. Unknown body fields are ignored (fields added later carry
//!   `#[serde(default)]`). Note that JavaScript reads integers exactly only up to 2^53; our
//!   sequence numbers and ids never get there.
//! - **Binary map format** for [`LocalMap`], documented byte by byte in [`crate::map`].
//!
//! [`decode`] always validates, so a decoded message is safe to act on; a message that is not is
//! an error, never a panic. [`encode`] does not validate (a sender that wants to catch its own
//! bugs calls [`Validate::validate`]); an invalid message encodes to bytes that the receiver
//! rejects.

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::PROTOCOL_VERSION;
use crate::base_to_robot::{
    BaseHeartbeat, Fence, Goal, OperatorOverride, PathUpdate, ProbeDecision, StopCommand,
};
use crate::keys::{BaseTopic, Route, Topic};
use crate::map::{self, LocalMap, MapFormatError};
use crate::robot_to_base::{ProbeRequest, ProbeResult, ProbeUnreachable, RobotPose, RobotStatus};
use crate::validate::{Validate, ValidationError};

/// The largest JSON message accepted, in bytes. The largest legitimate one, a path of
/// [`crate::validate::MAX_WAYPOINTS`] waypoints, is well under 1 MiB.
pub const MAX_JSON_BYTES: usize = 4 << 20;

/// How a message type's payload is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Encoding {
    /// The JSON envelope.
    Json,
    /// The binary map format of [`crate::map`].
    MapBinary,
}

impl Encoding {
    /// A media type for transports that label payloads (Zenoh's encoding field, HTTP).
    pub const fn media_type(self) -> &'static str {
        match self {
            Encoding::Json => "application/json",
            Encoding::MapBinary => "application/vnd.terraprobe.map",
        }
    }
}

mod sealed {
    /// Only this crate implements [`super::Message`], so that every wire format lives here.
    pub trait Sealed {}
}

/// A type that travels on its own key. Each knows where it is published ([`Message::ROUTE`]),
/// what it is called in the envelope, and how it is encoded; all three come from the table in
/// [`crate::keys`], so they cannot disagree with it.
pub trait Message: Validate + Sized + sealed::Sealed {
    const ROUTE: Route;
    /// The envelope's `type`, snake case: `"robot_pose"`.
    const TYPE_NAME: &'static str;
    const ENCODING: Encoding;

    #[doc(hidden)]
    fn encode_unchecked(&self) -> Vec<u8>;
    #[doc(hidden)]
    fn decode_unchecked(bytes: &[u8]) -> Result<Self, DecodeError>;
}

/// A message published under a robot's key.
pub trait RobotMessage: Message {
    const TOPIC: Topic;
}

/// A message published under the base station's key.
pub trait BaseMessage: Message {
    const BASE_TOPIC: BaseTopic;
}

/// Why bytes did not decode into the message asked for.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    #[error("{type_name}: message is {len} bytes, the limit is {max}")]
    TooLarge {
        type_name: &'static str,
        len: usize,
        max: usize,
    },
    #[error("{type_name}: not a valid JSON envelope: {source}")]
    Envelope {
        type_name: &'static str,
        source: serde_json::Error,
    },
    #[error(
        "{type_name}: the sender speaks protocol version {found}, this build speaks {PROTOCOL_VERSION}"
    )]
    Version { type_name: &'static str, found: u64 },
    #[error("expected a {expected:?} message, got {found:?}")]
    WrongType {
        expected: &'static str,
        found: String,
    },
    #[error("{type_name}: body does not fit the type: {source}")]
    Body {
        type_name: &'static str,
        source: serde_json::Error,
    },
    #[error("local_map: {0}")]
    Map(#[from] MapFormatError),
    #[error("{type_name} failed validation: {source}")]
    Invalid {
        type_name: &'static str,
        source: ValidationError,
    },
}

/// Encodes `message` for the wire, in its type's encoding.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    message.encode_unchecked()
}

/// Decodes and validates a message of type `M`.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let message = M::decode_unchecked(bytes)?;
    message.validate().map_err(|source| DecodeError::Invalid {
        type_name: M::TYPE_NAME,
        source,
    })?;
    Ok(message)
}

/// The envelope as written. Field order is wire order, pinned by the golden tests.
#[derive(Serialize)]
struct EnvelopeOut<'a, M> {
    v: u16,
    #[serde(rename = "type")]
    type_name: &'static str,
    body: &'a M,
}

/// The envelope as read. `v` is read as `u64` so that any version number gets the "wrong
/// version" error rather than an overflow; `body` is kept as a JSON value until `v` and `type`
/// are known to be right.
#[derive(serde::Deserialize)]
struct EnvelopeIn {
    v: u64,
    #[serde(rename = "type")]
    type_name: String,
    body: serde_json::Value,
}

fn encode_json<M: Message + Serialize>(message: &M) -> Vec<u8> {
    let envelope = EnvelopeOut {
        v: PROTOCOL_VERSION,
        type_name: M::TYPE_NAME,
        body: message,
    };
    // Serialising to a Vec fails only for non-string map keys or a failing custom `Serialize`;
    // no message type has either, and the golden tests encode every one.
    serde_json::to_vec(&envelope).expect("message types always serialise to JSON")
}

fn decode_json<M: Message + DeserializeOwned>(bytes: &[u8]) -> Result<M, DecodeError> {
    let type_name = M::TYPE_NAME;
    if bytes.len() > MAX_JSON_BYTES {
        return Err(DecodeError::TooLarge {
            type_name,
            len: bytes.len(),
            max: MAX_JSON_BYTES,
        });
    }
    let envelope: EnvelopeIn = serde_json::from_slice(bytes)
        .map_err(|source| DecodeError::Envelope { type_name, source })?;
    if envelope.v != u64::from(PROTOCOL_VERSION) {
        return Err(DecodeError::Version {
            type_name,
            found: envelope.v,
        });
    }
    if envelope.type_name != type_name {
        return Err(DecodeError::WrongType {
            expected: type_name,
            found: envelope.type_name,
        });
    }
    serde_json::from_value(envelope.body).map_err(|source| DecodeError::Body { type_name, source })
}

/// The envelope name of a route's payload; a compile error for a liveliness token, which has
/// no payload.
const fn type_name_of(route: Route) -> &'static str {
    let name = match route {
        Route::Robot(topic) => topic.message_type(),
        Route::Base(topic) => topic.message_type(),
    };
    match name {
        Some(name) => name,
        None => panic!("a liveliness token carries no message"),
    }
}

const fn encoding_of(route: Route) -> Encoding {
    let encoding = match route {
        Route::Robot(topic) => topic.encoding(),
        Route::Base(topic) => topic.encoding(),
    };
    match encoding {
        Some(encoding) => encoding,
        None => panic!("a liveliness token carries no message"),
    }
}

macro_rules! json_message {
    ($ty:ty, robot $topic:ident) => {
        json_message!(@impl $ty, Route::Robot(Topic::$topic));
        impl RobotMessage for $ty {
            const TOPIC: Topic = Topic::$topic;
        }
    };
    ($ty:ty, base $topic:ident) => {
        json_message!(@impl $ty, Route::Base(BaseTopic::$topic));
        impl BaseMessage for $ty {
            const BASE_TOPIC: BaseTopic = BaseTopic::$topic;
        }
    };
    (@impl $ty:ty, $route:expr) => {
        impl sealed::Sealed for $ty {}
        impl Message for $ty {
            const ROUTE: Route = $route;
            const TYPE_NAME: &'static str = type_name_of($route);
            const ENCODING: Encoding = {
                assert!(matches!(encoding_of($route), Encoding::Json), "topic is not JSON");
                Encoding::Json
            };
            fn encode_unchecked(&self) -> Vec<u8> {
                encode_json(self)
            }
            fn decode_unchecked(bytes: &[u8]) -> Result<Self, DecodeError> {
                decode_json(bytes)
            }
        }
    };
}

json_message!(RobotPose, robot Pose);
json_message!(ProbeRequest, robot ProbeRequest);
json_message!(ProbeResult, robot ProbeResult);
json_message!(ProbeUnreachable, robot ProbeUnreachable);
json_message!(RobotStatus, robot Status);
json_message!(PathUpdate, robot Path);
json_message!(Goal, robot Goal);
json_message!(StopCommand, robot Stop);
json_message!(ProbeDecision, robot ProbeDecision);
json_message!(OperatorOverride, robot Override);
json_message!(Fence, robot Fence);
json_message!(BaseHeartbeat, base Heartbeat);

impl sealed::Sealed for LocalMap {}
impl Message for LocalMap {
    const ROUTE: Route = Route::Robot(Topic::LocalMap);
    const TYPE_NAME: &'static str = type_name_of(Self::ROUTE);
    const ENCODING: Encoding = {
        assert!(
            matches!(encoding_of(Self::ROUTE), Encoding::MapBinary),
            "topic is not binary"
        );
        Encoding::MapBinary
    };
    fn encode_unchecked(&self) -> Vec<u8> {
        map::encode_map(self)
    }
    fn decode_unchecked(bytes: &[u8]) -> Result<Self, DecodeError> {
        map::decode_map(bytes)
    }
}
impl RobotMessage for LocalMap {
    const TOPIC: Topic = Topic::LocalMap;
}
