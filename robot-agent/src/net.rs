//! The agent's Zenoh link: publishers for what the robot says, subscribers for what the base
//! station says, and the robot's liveliness token. This is the only module that touches Zenoh.
//!
//! Every incoming payload goes through `protocol::decode`, which validates; a message that fails
//! is logged (at most once a second per key), counted and dropped, and the agent never sees it.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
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
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("reading the Zenoh configuration {path}"))?,
            None => zenoh::Config::default(),
        };
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("zenoh configuration {key} = {value}"))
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
        // The endpoints always come from here, never from the Zenoh file: an empty list means
        // none (Zenoh's own default would listen on tcp/[::]:0, which a TLS-only file refuses).
        set(&mut config, "listen/endpoints", json(&self.listen))?;
        set(&mut config, "connect/endpoints", json(&self.connect))?;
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

/// The publishers, owned by the sender task.
struct Publishers {
    pose: Publisher<'static>,
    map: Publisher<'static>,
    probe_request: Publisher<'static>,
    probe_result: Publisher<'static>,
    probe_unreachable: Publisher<'static>,
    status: Publisher<'static>,
}

/// What the sender task is asked to do, in order.
enum Send {
    Message(Outgoing),
    /// Answered once every message queued before it is published.
    Flush(tokio::sync::oneshot::Sender<()>),
}

/// Bytes published, by the sender task.
#[derive(Default)]
struct SendStats {
    bytes_sent: AtomicU64,
    map_bytes_sent: AtomicU64,
    failures: AtomicU64,
}

pub struct Link {
    session: Session,
    _alive: LivelinessToken,
    /// Messages go out through one task, in the order sent: encoding a map (quantising and
    /// compressing, milliseconds) happens there, beside the robot's loop, not in it.
    queue: tokio::sync::mpsc::UnboundedSender<Send>,
    sender: tokio::task::JoinHandle<()>,
    stats: Arc<SendStats>,
    /// Every `cmd/*` key of this robot, on one subscriber: one queue keeps the order in which
    /// the base station sent its commands (lockstep runs depend on it).
    commands: Subscriber<FifoChannelHandler<Sample>>,
    heartbeat: Subscriber<FifoChannelHandler<Sample>>,
    drops: DropCounters,
    last_warning: HashMap<String, Instant>,
}

impl Link {
    pub async fn open(robot_id: &RobotId, settings: &ZenohSettings) -> Result<Link> {
        let session = zenoh::open(settings.to_config()?)
            .await
            .map_err(anyhow::Error::from_boxed)
            .context("opening the Zenoh session")?;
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
                    .map_err(anyhow::Error::from_boxed)
                    .with_context(|| format!("declaring the publisher {key}"))
            }
        };
        let subscriber = |key: String| {
            let session = session.clone();
            async move {
                session
                    .declare_subscriber(key.clone())
                    .await
                    .map_err(anyhow::Error::from_boxed)
                    .with_context(|| format!("declaring the subscriber {key}"))
            }
        };
        let (pose, map, probe_request, probe_result, probe_unreachable, status) = (
            publisher(Topic::Pose, false).await?,
            publisher(Topic::LocalMap, true).await?,
            publisher(Topic::ProbeRequest, true).await?,
            publisher(Topic::ProbeResult, true).await?,
            publisher(Topic::ProbeUnreachable, true).await?,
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
            .map_err(anyhow::Error::from_boxed)
            .context("declaring the liveliness token")?;
        let publishers = Publishers {
            pose,
            map,
            probe_request,
            probe_result,
            probe_unreachable,
            status,
        };
        let stats = Arc::new(SendStats::default());
        let (queue, rx) = tokio::sync::mpsc::unbounded_channel();
        let sender = tokio::spawn(send_task(publishers, rx, stats.clone()));
        Ok(Link {
            queue,
            sender,
            stats,
            commands,
            heartbeat,
            _alive: alive,
            session,
            drops: DropCounters::default(),
            last_warning: HashMap::new(),
        })
    }

    pub fn drops(&self) -> &DropCounters {
        &self.drops
    }

    /// Queues what the agent produced for publishing, in order.
    pub async fn send(&mut self, outgoing: Vec<Outgoing>) -> Result<()> {
        for message in outgoing {
            self.queue
                .send(Send::Message(message))
                .map_err(|_| anyhow!("the Zenoh sender task has stopped"))?;
        }
        Ok(())
    }

    /// Waits until everything sent so far is published.
    pub async fn flush(&mut self) -> Result<()> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        self.queue
            .send(Send::Flush(tx))
            .map_err(|_| anyhow!("the Zenoh sender task has stopped"))?;
        rx.await
            .map_err(|_| anyhow!("the Zenoh sender task has stopped"))
    }

    /// Bytes published (every topic, and maps alone), and publications that failed.
    pub fn sent(&self) -> (u64, u64, u64) {
        (
            self.stats.bytes_sent.load(Ordering::Relaxed),
            self.stats.map_bytes_sent.load(Ordering::Relaxed),
            self.stats.failures.load(Ordering::Relaxed),
        )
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

    pub async fn close(mut self) -> Result<()> {
        let _ = self.flush().await;
        drop(self.queue);
        let _ = self.sender.await;
        self.session
            .close()
            .await
            .map_err(anyhow::Error::from_boxed)
            .context("closing the Zenoh session")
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
        Topic::Fence => Incoming::Fence(decode::<protocol::Fence>(payload).map_err(e)?),
        other => return Err(format!("{} is not a command topic", other.suffix())),
    }))
}

/// Encodes and publishes the queued messages, one after the other.
async fn send_task(
    publishers: Publishers,
    mut rx: tokio::sync::mpsc::UnboundedReceiver<Send>,
    stats: Arc<SendStats>,
) {
    let mut last_warning: Option<Instant> = None;
    while let Some(item) = rx.recv().await {
        let message = match item {
            Send::Message(m) => m,
            Send::Flush(done) => {
                let _ = done.send(());
                continue;
            }
        };
        let is_map = matches!(message, Outgoing::Map(_));
        let (publisher, bytes) = match &message {
            Outgoing::Pose(m) => (&publishers.pose, encode(m)),
            Outgoing::Map(m) => (&publishers.map, tokio::task::block_in_place(|| encode(m))),
            Outgoing::ProbeRequest(m) => (&publishers.probe_request, encode(m)),
            Outgoing::ProbeResult(m) => (&publishers.probe_result, encode(m)),
            Outgoing::ProbeUnreachable(m) => (&publishers.probe_unreachable, encode(m)),
            Outgoing::Status(m) => (&publishers.status, encode(m)),
        };
        let n = bytes.len() as u64;
        match publisher.put(bytes).await {
            Ok(()) => {
                stats.bytes_sent.fetch_add(n, Ordering::Relaxed);
                if is_map {
                    stats.map_bytes_sent.fetch_add(n, Ordering::Relaxed);
                }
            }
            Err(e) => {
                stats.failures.fetch_add(1, Ordering::Relaxed);
                if last_warning.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
                    last_warning = Some(Instant::now());
                    warn!(key = %publisher.key_expr(), "could not publish: {e}");
                }
            }
        }
    }
}
