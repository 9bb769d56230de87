//! Shared helpers of the integration tests: a base station on real Zenoh sessions over loopback
//! (multicast scouting off, one port per test), a fake robot, and a minimal HTTP client.

#![allow(dead_code)]

use std::sync::Arc;
use std::time::Duration;

use base_station::config::{BaseConfig, PolicyMode, ZenohConfig};
use base_station::hub::Hub;
use base_station::net;
use base_station::state::Station;
use protocol::{Message, RobotId, RobotKey, RobotMessage, Topic, decode, encode};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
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

/// A response: status and body.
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

/// One HTTP/1.1 request over a fresh connection (`Connection: close`), so that the tests need
/// no HTTP client crate.
pub async fn http(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> Reply {
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    let mut request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        request.push_str(&format!("{k}: {v}\r\n"));
    }
    request.push_str("\r\n");
    stream.write_all(request.as_bytes()).await.unwrap();
    // A server may answer (413) before reading the whole body, then close: ignore write errors.
    let _ = stream.write_all(body).await;
    let mut raw = Vec::new();
    tokio::time::timeout(WAIT, stream.read_to_end(&mut raw))
        .await
        .expect("reply in time")
        .unwrap_or_default();
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("a complete reply");
    let head = String::from_utf8_lossy(&raw[..split]).into_owned();
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    let mut body = raw[split + 4..].to_vec();
    if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        body = dechunk(&body);
    }
    Reply {
        status,
        headers: head,
        body,
    }
}

fn dechunk(mut data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(line_end) = data.windows(2).position(|w| w == b"\r\n") {
        let size = usize::from_str_radix(String::from_utf8_lossy(&data[..line_end]).trim(), 16)
            .unwrap_or(0);
        if size == 0 {
            break;
        }
        out.extend_from_slice(&data[line_end + 2..line_end + 2 + size]);
        data = &data[line_end + 2 + size + 2..];
    }
    out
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
