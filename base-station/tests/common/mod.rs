//! Shared helpers of the integration tests: a base station on real Zenoh sessions over loopback
//! (multicast scouting off, one port per test), a fake robot, and an HTTP helper.

#![allow(dead_code)]

use std::sync::Arc;
use std::time::Duration;

use base_station::config::{BaseConfig, PolicyMode, ZenohConfig};
use base_station::hub::Hub;
use base_station::net;
use base_station::state::Station;
use protocol::{Message, RobotId, RobotKey, RobotMessage, Topic, decode, encode};
use tokio::sync::{mpsc, oneshot};
use zenoh::Session;

/// Every wait in these tests is bounded by this.
pub const WAIT: Duration = Duration::from_secs(10);

/// A free TCP port on loopback (see [`base_station::mission::free_port`]).
pub fn free_port() -> u16 {
    base_station::mission::free_port().expect("a free port on loopback")
}

/// A 10 x 10 m map from (0, 0) (small for debug builds), the given policy.
pub fn small_config(mode: PolicyMode) -> BaseConfig {
    let mut config = BaseConfig::default();
    config.map.origin_m = [0.0, 0.0];
    config.map.size_m = [10.0, 10.0];
    config.map.planning_margin_m = 1.0;
    config.mission.approval = mode;
    config.mission.timeout_s = 5.0;
    config
}

pub struct Base {
    pub hub: Arc<Hub>,
    pub port: u16,
    stop: Option<oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
}

impl Base {
    /// A base station listening for Zenoh on `tcp/127.0.0.1:{port}`.
    pub async fn start(config: BaseConfig) -> Base {
        let port = free_port();
        let zenoh = ZenohConfig {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohConfig::default()
        };
        let session = net::open(&zenoh).await.expect("base session");
        let (hub, to_robots) = Hub::new(Station::new(config).unwrap(), None);
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(net::run(session, hub.clone(), to_robots, async move {
            let _ = stopped.await;
        }));
        Base {
            hub,
            port,
            stop: Some(stop),
            task: Some(task),
        }
    }

    pub async fn shutdown(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(task) = self.task.take() {
            tokio::time::timeout(WAIT, task)
                .await
                .expect("base stops")
                .unwrap()
                .unwrap();
        }
    }
}

/// A fake robot: its own Zenoh session, connected to the base, with a liveliness token and a
/// receiver of every command sent to it (key suffix and payload).
pub struct FakeRobot {
    pub id: RobotId,
    pub session: Session,
    _token: zenoh::liveliness::LivelinessToken,
    commands: mpsc::UnboundedReceiver<(Topic, Vec<u8>)>,
}

impl FakeRobot {
    pub async fn connect(name: &str, base_port: u16) -> FakeRobot {
        let config = ZenohConfig {
            listen: vec![],
            connect: vec![format!("tcp/127.0.0.1:{base_port}")],
            ..ZenohConfig::default()
        };
        let session = net::open(&config).await.expect("robot session");
        let id = RobotId::new(name).unwrap();
        let token = session
            .liveliness()
            .declare_token(RobotKey::new(&id, Topic::Alive).to_string())
            .await
            .unwrap();
        let (tx, commands) = mpsc::unbounded_channel();
        for topic in [
            Topic::Path,
            Topic::Goal,
            Topic::Stop,
            Topic::ProbeDecision,
            Topic::Override,
        ] {
            let tx = tx.clone();
            session
                .declare_subscriber(RobotKey::new(&id, topic).to_string())
                .callback(move |sample| {
                    let _ = tx.send((topic, sample.payload().to_bytes().into_owned()));
                })
                .background()
                .await
                .unwrap();
        }
        FakeRobot {
            id,
            session,
            _token: token,
            commands,
        }
    }

    pub async fn publish<M: RobotMessage>(&self, message: &M) {
        self.publish_raw(M::TOPIC, encode(message)).await;
    }

    pub async fn publish_raw(&self, topic: Topic, bytes: Vec<u8>) {
        self.session
            .put(RobotKey::new(&self.id, topic).to_string(), bytes)
            .await
            .unwrap();
    }

    /// The next command of type `M`, skipping others; panics after [`WAIT`].
    pub async fn next<M: RobotMessage>(&mut self) -> M {
        let deadline = tokio::time::Instant::now() + WAIT;
        loop {
            let (topic, bytes) = tokio::time::timeout_at(deadline, self.commands.recv())
                .await
                .unwrap_or_else(|_| panic!("no {} within {WAIT:?}", M::TYPE_NAME))
                .expect("command channel open");
            if topic == M::TOPIC {
                return decode::<M>(&bytes).expect("the base sends valid messages");
            }
        }
    }

    /// No command of any kind arrives within `d`.
    pub async fn nothing_within(&mut self, d: Duration) -> Option<Topic> {
        tokio::time::timeout(d, self.commands.recv())
            .await
            .ok()
            .flatten()
            .map(|(t, _)| t)
    }
}

/// Waits until `f` holds, polling; panics after [`WAIT`] with `what`.
pub async fn until(what: &str, mut f: impl FnMut() -> bool) {
    let deadline = std::time::Instant::now() + WAIT;
    while !f() {
        assert!(
            std::time::Instant::now() < deadline,
            "timed out waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// A response: status, head (status line and headers, one per line) and body.
#[derive(Debug)]
pub struct Reply {
    pub status: u16,
    pub headers: String,
    pub body: Vec<u8>,
}

impl Reply {
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {:?}", String::from_utf8_lossy(&self.body)))
    }
}

/// One HTTP/1.1 request over a fresh connection, through the tests' HTTP client (`ureq`, on a
/// blocking thread): error statuses are replies too; a failure to connect or a reply not
/// complete within [`WAIT`] panics.
pub async fn http(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> Reply {
    let mut request = ureq::http::Request::builder()
        .method(method)
        .uri(format!("http://{addr}{path}"));
    for (k, v) in headers {
        request = request.header(*k, *v);
    }
    let request = request.body(body.to_vec()).expect("a valid request");
    let what = format!("{method} {path}");
    tokio::task::spawn_blocking(move || {
        let agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .proxy(None)
            .timeout_global(Some(WAIT))
            .build()
            .new_agent();
        let mut response = agent.run(request).unwrap_or_else(|e| panic!("{what}: {e}"));
        let mut head = format!("{:?} {}\r\n", response.version(), response.status());
        for (k, v) in response.headers() {
            head.push_str(&format!(
                "{k}: {}\r\n",
                String::from_utf8_lossy(v.as_bytes())
            ));
        }
        let body = response
            .body_mut()
            .with_config()
            .limit(64 << 20)
            .read_to_vec()
            .unwrap_or_else(|e| panic!("{what}: reading the body: {e}"));
        Reply {
            status: response.status().as_u16(),
            headers: head,
            body,
        }
    })
    .await
    .unwrap_or_else(|e| std::panic::resume_unwind(e.into_panic()))
}

/// `POST path` with a JSON body.
pub async fn post(addr: std::net::SocketAddr, path: &str, body: &str) -> Reply {
    http(
        addr,
        "POST",
        path,
        &[("Content-Type", "application/json")],
        body.as_bytes(),
    )
    .await
}

pub fn message_type<M: Message>() -> &'static str {
    M::TYPE_NAME
}
