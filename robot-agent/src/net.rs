//! The agent's Zenoh link: publishers for what the robot says, subscribers for what the base
//! station says, and the robot's liveliness token. This is the only module that touches Zenoh.
//!
//! Every incoming payload goes through `protocol::decode`, which validates; a message that fails
//! is logged (at most once a second per key), counted and dropped, and the agent never sees it.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use protocol::{
    BaseHeartbeat, BaseTopic, Goal, OperatorOverride, ParsedKey, PathUpdate, ProbeDecision,
    RobotId, RobotKey, StopCommand, Topic, decode, encode, parse_key,
};
use serde::{Deserialize, Serialize};
use tracing::warn;
use zenoh::Session;
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

use crate::agent::{Incoming, Outgoing};

/// How this process joins the Zenoh network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohSettings {
    /// `peer` (default), `client` (through a router) or `router`.
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7448`.
    pub listen: Vec<String>,
    /// Endpoints to connect to: the base station (`tcp/192.168.1.10:7447`) or a router.
    pub connect: Vec<String>,
    /// UDP multicast scouting. Off: robots are reached through explicit endpoints, and parallel
    /// test runs on one machine must not find each other.
    pub multicast_scouting: bool,
    /// A Zenoh JSON5 configuration file (TLS, user/password, access control) applied first;
    /// the fields above override it.
    pub config_file: Option<String>,
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            mode: "peer".into(),
            listen: Vec::new(),
            connect: vec!["tcp/127.0.0.1:7447".into()],
            multicast_scouting: false,
            config_file: None,
        }
    }
}

impl ZenohSettings {
    pub fn to_config(&self) -> Result<zenoh::Config> {
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| anyhow!("{e}"))
                .with_context(|| format!("reading the Zenoh configuration {path}"))?,
            None => zenoh::Config::default(),
        };
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| anyhow!("zenoh configuration {key} = {value}: {e}"))
        };
        if !["peer", "client", "router"].contains(&self.mode.as_str()) {
            anyhow::bail!(
                "zenoh.mode must be \"peer\", \"client\" or \"router\", got {:?}",
                self.mode
            );
        }
        set(&mut config, "mode", json(&self.mode))?;
        set(
            &mut config,
            "scouting/multicast/enabled",
            json(&self.multicast_scouting),
        )?;
        if !self.listen.is_empty() {
            set(&mut config, "listen/endpoints", json(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", json(&self.connect))?;
        }
        Ok(config)
    }
}

/// A JSON5 value for `insert_json5` (plain strings, booleans and lists cannot fail to serialise).
fn json<T: Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

/// Counts of dropped incoming messages, by reason.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DropCounters {
    pub by_key: HashMap<String, u64>,
    pub total: u64,
}

pub struct Link {
    session: Session,
    _alive: LivelinessToken,
    pose: Publisher<'static>,
    map: Publisher<'static>,
    probe_request: Publisher<'static>,
    probe_result: Publisher<'static>,
    status: Publisher<'static>,
    /// Every `cmd/*` key of this robot, on one subscriber: one queue keeps the order in which
    /// the base station sent its commands (lockstep runs depend on it).
    commands: Subscriber<FifoChannelHandler<Sample>>,
    heartbeat: Subscriber<FifoChannelHandler<Sample>>,
    drops: DropCounters,
    last_warning: HashMap<String, Instant>,
    pub bytes_sent: u64,
    pub map_bytes_sent: u64,
}

impl Link {
    pub async fn open(robot_id: &RobotId, settings: &ZenohSettings) -> Result<Link> {
        let session = zenoh::open(settings.to_config()?)
            .await
            .map_err(|e| anyhow!("opening the Zenoh session: {e}"))?;
        let key = |topic: Topic| RobotKey::new(robot_id, topic).to_string();
        let publisher = |topic: Topic, block: bool| {
            let session = session.clone();
            let key = key(topic);
            async move {
                session
                    .declare_publisher(key.clone())
                    .congestion_control(if block {
                        CongestionControl::Block
                    } else {
                        CongestionControl::Drop
                    })
                    .await
                    .map_err(|e| anyhow!("declaring the publisher {key}: {e}"))
            }
        };
        let subscriber = |key: String| {
            let session = session.clone();
            async move {
                session
                    .declare_subscriber(key.clone())
                    .await
                    .map_err(|e| anyhow!("declaring the subscriber {key}: {e}"))
            }
        };
        let (pose, map, probe_request, probe_result, status) = (
            publisher(Topic::Pose, false).await?,
            publisher(Topic::LocalMap, true).await?,
            publisher(Topic::ProbeRequest, true).await?,
            publisher(Topic::ProbeResult, true).await?,
            publisher(Topic::Status, true).await?,
        );
        let commands = subscriber(RobotKey::commands(robot_id)).await?;
        let heartbeat = subscriber(BaseTopic::Heartbeat.key()).await?;
        // The liveliness token last: a base station that sees the robot appear may command it
        // at once, and the subscribers must be declared by then.
        let alive = session
            .liveliness()
            .declare_token(key(Topic::Alive))
            .await
            .map_err(|e| anyhow!("declaring the liveliness token: {e}"))?;
        Ok(Link {
            pose,
            map,
            probe_request,
            probe_result,
            status,
            commands,
            heartbeat,
            _alive: alive,
            session,
            drops: DropCounters::default(),
            last_warning: HashMap::new(),
            bytes_sent: 0,
            map_bytes_sent: 0,
        })
    }

    pub fn drops(&self) -> &DropCounters {
        &self.drops
    }

    /// Publishes what the agent queued.
    pub async fn send(&mut self, outgoing: Vec<Outgoing>) -> Result<()> {
        for message in outgoing {
            let (publisher, bytes) = match &message {
                Outgoing::Pose(m) => (&self.pose, encode(m)),
                Outgoing::Map(m) => (&self.map, encode(m)),
                Outgoing::ProbeRequest(m) => (&self.probe_request, encode(m)),
                Outgoing::ProbeResult(m) => (&self.probe_result, encode(m)),
                Outgoing::Status(m) => (&self.status, encode(m)),
            };
            self.bytes_sent += bytes.len() as u64;
            if matches!(message, Outgoing::Map(_)) {
                self.map_bytes_sent += bytes.len() as u64;
            }
            publisher
                .put(bytes)
                .await
                .map_err(|e| anyhow!("publishing on {}: {e}", publisher.key_expr()))?;
        }
        Ok(())
    }

    /// Everything the base station said since the last call, decoded and validated, in the order
    /// it was sent (a heartbeat, if any arrived, last).
    pub fn receive(&mut self) -> Vec<Incoming> {
        let mut out = Vec::new();
        let mut bad = Vec::new();
        while let Ok(Some(sample)) = self.commands.try_recv() {
            let key = sample.key_expr().as_str();
            let payload = sample.payload().to_bytes();
            match decode_command(key, &payload) {
                Ok(Some(m)) => out.push(m),
                Ok(None) => {}
                Err(e) => bad.push((key.to_owned(), e)),
            }
        }
        let mut heartbeat = false;
        while let Ok(Some(sample)) = self.heartbeat.try_recv() {
            match decode::<BaseHeartbeat>(&sample.payload().to_bytes()) {
                Ok(_) => heartbeat = true,
                Err(e) => bad.push((sample.key_expr().as_str().to_owned(), e.to_string())),
            }
        }
        if heartbeat {
            out.push(Incoming::Heartbeat);
        }
        for (key, error) in bad {
            self.drops.total += 1;
            *self.drops.by_key.entry(key.clone()).or_default() += 1;
            let now = Instant::now();
            let due = self
                .last_warning
                .get(&key)
                .is_none_or(|t| now.duration_since(*t) >= Duration::from_secs(1));
            if due {
                self.last_warning.insert(key.clone(), now);
                warn!(%key, %error, dropped = self.drops.by_key[&key], "dropped a bad message");
            }
        }
        out
    }

    pub async fn close(self) -> Result<()> {
        self.session
            .close()
            .await
            .map_err(|e| anyhow!("closing the Zenoh session: {e}"))
    }
}

/// Decodes one sample of the robot's `cmd/*` keys by its topic. `Ok(None)`: a key of ours that
/// carries nothing for the agent.
fn decode_command(key: &str, payload: &[u8]) -> Result<Option<Incoming>, String> {
    let topic = match parse_key(key).map_err(|e| e.to_string())? {
        ParsedKey::Robot(k) => k.topic,
        ParsedKey::Base(_) => return Ok(None),
    };
    let e = |e: protocol::DecodeError| e.to_string();
    Ok(Some(match topic {
        Topic::Path => Incoming::Path(decode::<PathUpdate>(payload).map_err(e)?),
        Topic::Goal => Incoming::Goal(decode::<Goal>(payload).map_err(e)?),
        Topic::Stop => Incoming::Stop(decode::<StopCommand>(payload).map_err(e)?),
        Topic::ProbeDecision => Incoming::Decision(decode::<ProbeDecision>(payload).map_err(e)?),
        Topic::Override => Incoming::Override(decode::<OperatorOverride>(payload).map_err(e)?),
        other => return Err(format!("{} is not a command topic", other.suffix())),
    }))
}
