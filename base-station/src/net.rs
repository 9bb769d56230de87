//! The Zenoh adapter: subscribes to every robot's stream and liveliness, hands each sample to
//! the [`Hub`], publishes the commands the core produces, the base heartbeat (5 Hz) and the base
//! liveliness token.
//!
//! Every sample goes through one channel to one core task, so the core sees them in arrival
//! order (a pose before the map that followed it) whatever subscriber they came from; the
//! Zenoh callbacks only copy bytes, so they never stall Zenoh's own threads.

use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use protocol::{BaseHeartbeat, BaseTopic, Message, RobotId, RobotKey, Topic, encode};
use tokio::sync::mpsc;
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::config::ZenohConfig;
use crate::hub::Hub;
use crate::state::ToRobot;

/// The base heartbeat's period (5 Hz).
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(200);
/// How often presence by silence and the console's coalesced events are checked.
pub const TICK_PERIOD: Duration = Duration::from_millis(50);

/// The robot topics the base listens to.
pub const SUBSCRIBED: [Topic; 6] = [
    Topic::Pose,
    Topic::LocalMap,
    Topic::ProbeRequest,
    Topic::ProbeResult,
    Topic::ProbeUnreachable,
    Topic::Status,
];

/// The Zenoh configuration: the configured JSON5 file if any, then mode, endpoints, multicast
/// scouting (off unless asked for).
pub fn zenoh_config(config: &ZenohConfig) -> anyhow::Result<zenoh::Config> {
    let mut c = match &config.config_file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(anyhow::Error::from_boxed)
            .with_context(|| format!("reading the Zenoh configuration {}", path.display()))?,
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(anyhow::Error::from_boxed)
            .with_context(|| format!("zenoh config {key} = {value}"))
    };
    set(&mut c, "mode", serde_json::to_string(&config.mode)?)?;
    // The endpoints always come from here (base.toml or the command line), never from a Zenoh
    // file: an empty list means none (Zenoh's own default would listen on tcp/[::]:0).
    set(
        &mut c,
        "listen/endpoints",
        serde_json::to_string(&config.listen)?,
    )?;
    set(
        &mut c,
        "connect/endpoints",
        serde_json::to_string(&config.connect)?,
    )?;
    set(
        &mut c,
        "scouting/multicast/enabled",
        config.multicast_scouting.to_string(),
    )?;
    Ok(c)
}

pub async fn open(config: &ZenohConfig) -> anyhow::Result<Session> {
    let c = zenoh_config(config)?;
    zenoh::open(c)
        .await
        .map_err(anyhow::Error::from_boxed)
        .context("could not open the Zenoh session")
}

enum Input {
    Sample { key: String, payload: Vec<u8> },
    Presence { key: String, alive: bool },
}

/// The key and bytes of a message to a robot.
pub fn encode_command(id: &RobotId, message: &ToRobot) -> (String, Vec<u8>) {
    fn of<M: protocol::RobotMessage>(id: &RobotId, m: &M) -> (String, Vec<u8>) {
        (RobotKey::new(id, M::TOPIC).to_string(), encode(m))
    }
    match message {
        ToRobot::Path(m) => of(id, m),
        ToRobot::Goal(m) => of(id, m),
        ToRobot::Stop(m) => of(id, m),
        ToRobot::Decision(m) => of(id, m),
        ToRobot::Override(m) => of(id, m),
        ToRobot::Fence(m) => of(id, m),
    }
}

/// Runs the adapter on `session` until `shutdown` completes.
pub async fn run(
    session: Session,
    hub: Arc<Hub>,
    mut to_robots: mpsc::UnboundedReceiver<(RobotId, ToRobot)>,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    let z = |e: zenoh::Error| anyhow::Error::from_boxed(e).context("zenoh");
    let (tx, mut rx) = mpsc::unbounded_channel::<Input>();

    let mut subscribers = Vec::new();
    for topic in SUBSCRIBED {
        let tx = tx.clone();
        let subscriber = session
            .declare_subscriber(topic.all_robots())
            .callback(move |sample| {
                let _ = tx.send(Input::Sample {
                    key: sample.key_expr().as_str().to_owned(),
                    payload: sample.payload().to_bytes().into_owned(),
                });
            })
            .await
            .map_err(z)?;
        subscribers.push(subscriber);
    }
    let presence_tx = tx.clone();
    // History: robots that were up before the base started are reported at once.
    let _presence = session
        .liveliness()
        .declare_subscriber(Topic::Alive.all_robots())
        .history(true)
        .callback(move |sample| {
            let _ = presence_tx.send(Input::Presence {
                key: sample.key_expr().as_str().to_owned(),
                alive: sample.kind() == SampleKind::Put,
            });
        })
        .await
        .map_err(z)?;
    let _token = session
        .liveliness()
        .declare_token(BaseTopic::Alive.key())
        .await
        .map_err(z)?;
    tracing::info!(zid = %session.zid(), "zenoh session up, listening to every robot");

    let core_hub = hub.clone();
    let core = tokio::spawn(async move {
        while let Some(input) = rx.recv().await {
            // Registration and planning take milliseconds of CPU: tell tokio this worker is
            // busy, so other tasks move to another thread meanwhile.
            tokio::task::block_in_place(|| match input {
                Input::Sample { key, payload } => core_hub.handle_sample(&key, &payload),
                Input::Presence { key, alive } => core_hub.handle_presence(&key, alive),
            });
        }
    });

    let publisher = session.clone();
    let outgoing = tokio::spawn(async move {
        while let Some((id, message)) = to_robots.recv().await {
            let (key, bytes) = encode_command(&id, &message);
            // A command (a goal, a stop, a decision) must not be dropped under congestion: it
            // waits for room, as the robot's maps do.
            let put = publisher
                .put(&key, bytes)
                .congestion_control(zenoh::qos::CongestionControl::Block);
            if let Err(e) = put.await {
                tracing::warn!(%key, "could not publish: {e}");
            }
        }
    });

    let heartbeat_session = session.clone();
    let heartbeat = tokio::spawn(async move {
        let started = Instant::now();
        let mut interval = tokio::time::interval(HEARTBEAT_PERIOD);
        let key = BaseTopic::Heartbeat.key();
        for seq in 0.. {
            interval.tick().await;
            let beat = BaseHeartbeat {
                seq,
                stamp_s: started.elapsed().as_secs_f64(),
            };
            debug_assert_eq!(BaseHeartbeat::TYPE_NAME, "base_heartbeat");
            if let Err(e) = heartbeat_session.put(&key, encode(&beat)).await {
                tracing::warn!("could not publish the heartbeat: {e}");
            }
        }
    });

    let tick_hub = hub.clone();
    let ticker = tokio::spawn(async move {
        let mut interval = tokio::time::interval(TICK_PERIOD);
        loop {
            interval.tick().await;
            tick_hub.tick();
        }
    });

    shutdown.await;
    for task in [&core, &outgoing, &heartbeat, &ticker] {
        task.abort();
    }
    drop(subscribers);
    session.close().await.map_err(z)?;
    Ok(())
}
