//! The hub between the adapters: the [`Station`] behind a lock, the decoding of network input,
//! the delivery of [`Outputs`] (robot messages to the Zenoh adapter, console events to every
//! WebSocket), and the console's rate limits.
//!
//! The core runs on whichever task calls in, under one `std::sync::Mutex`: registration and
//! planning take milliseconds and never await, so a blocking lock is the simple, honest choice
//! (callers on the tokio runtime wrap heavy calls in `block_in_place`).

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use protocol::{
    LocalMap, ParsedKey, ProbeRequest, ProbeResult, ProbeUnreachable, RobotId, RobotPose,
    RobotStatus, Topic, decode, parse_key,
};
use tokio::sync::{broadcast, mpsc};

use crate::global_map::CellRect;
use crate::persist::{self, SavedMap};
use crate::record::Recorder;
use crate::state::{ConsoleEvent, Outputs, Station, ToRobot};

/// At most this often per robot the console hears a `robot` message.
pub const ROBOT_EVENT_INTERVAL: Duration = Duration::from_millis(100);
/// At most this often the console hears a `map` message.
pub const MAP_EVENT_INTERVAL: Duration = Duration::from_millis(200);
/// Latency samples kept (map received -> WebSocket message sent).
const LATENCY_SAMPLES: usize = 1000;

/// A console message: its JSON text, and for a `map` message the instant its map arrived (for
/// the latency figure).
#[derive(Clone, Debug)]
pub struct ConsoleMessage {
    pub text: Arc<str>,
    pub map_received: Option<Instant>,
}

#[derive(Default)]
struct Limiter {
    robot_sent: BTreeMap<RobotId, Instant>,
    robot_dirty: BTreeSet<RobotId>,
    map_sent: Option<Instant>,
    /// A coalesced `map` event waiting for its slot: seq, union of boxes, first arrival.
    map_pending: Option<(u64, CellRect, Option<Instant>)>,
}

pub struct Hub {
    station: Mutex<Station>,
    robot_tx: mpsc::UnboundedSender<(RobotId, ToRobot)>,
    console_tx: broadcast::Sender<ConsoleMessage>,
    limiter: Mutex<Limiter>,
    latency_ms: Mutex<VecDeque<f64>>,
    recorder: Option<Mutex<Recorder>>,
    /// Held while saving the map (one save at a time); the `seq` of the last save.
    saved_seq: Mutex<Option<u64>>,
    pub started: Instant,
}

impl Hub {
    /// The hub and the receiver of the messages to robots (for the Zenoh adapter).
    pub fn new(
        station: Station,
        recorder: Option<Recorder>,
    ) -> (Arc<Hub>, mpsc::UnboundedReceiver<(RobotId, ToRobot)>) {
        let (robot_tx, robot_rx) = mpsc::unbounded_channel();
        let (console_tx, _) = broadcast::channel(1024);
        let hub = Hub {
            station: Mutex::new(station),
            robot_tx,
            console_tx,
            limiter: Mutex::new(Limiter::default()),
            latency_ms: Mutex::new(VecDeque::new()),
            recorder: recorder.map(Mutex::new),
            saved_seq: Mutex::new(None),
            started: Instant::now(),
        };
        (Arc::new(hub), robot_rx)
    }

    /// The station, locked. A poisoned lock (a panic elsewhere, a bug) is taken over rather than
    /// propagated: the state is plain data and stays consistent per call.
    pub fn station(&self) -> MutexGuard<'_, Station> {
        self.station.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn subscribe(&self) -> broadcast::Receiver<ConsoleMessage> {
        self.console_tx.subscribe()
    }

    /// Runs `f` on the station and delivers what it produced.
    pub fn apply<R>(&self, f: impl FnOnce(&mut Station) -> Result<Outputs, R>) -> Result<(), R> {
        let now = Instant::now();
        let mut station = self.station();
        let out = f(&mut station)?;
        self.deliver(&station, out, now, None);
        Ok(())
    }

    /// One sample from a subscribed robot key: parsed, decoded (which validates), and handed to
    /// the core. A bad one is counted, logged (rate-limited) and dropped without touching state.
    pub fn handle_sample(&self, key: &str, payload: &[u8]) {
        let now = Instant::now();
        let (id, topic) = match parse_key(key) {
            Ok(ParsedKey::Robot(k)) => (k.robot_id, k.topic),
            Ok(ParsedKey::Base(_)) => return,
            Err(e) => return self.bad(key, &e.to_string(), now),
        };
        macro_rules! handle {
            ($ty:ty, $method:ident) => {
                match decode::<$ty>(payload) {
                    Ok(message) => {
                        if let Some(recorder) = &self.recorder {
                            recorder
                                .lock()
                                .unwrap_or_else(|e| e.into_inner())
                                .message(&id, &message);
                        }
                        let mut station = self.station();
                        let out = station.$method(&id, message, now);
                        let received = (topic == Topic::LocalMap).then_some(now);
                        self.deliver(&station, out, now, received);
                        if topic == Topic::LocalMap {
                            if let Some(recorder) = &self.recorder {
                                recorder
                                    .lock()
                                    .unwrap_or_else(|e| e.into_inner())
                                    .map(&id, &station);
                            }
                        }
                    }
                    Err(e) => self.bad(topic.suffix(), &format!("{key}: {e}"), now),
                }
            };
        }
        match topic {
            Topic::Pose => handle!(RobotPose, on_pose),
            Topic::LocalMap => handle!(LocalMap, on_local_map),
            Topic::ProbeRequest => handle!(ProbeRequest, on_probe_request),
            Topic::ProbeResult => handle!(ProbeResult, on_probe_result),
            Topic::ProbeUnreachable => handle!(ProbeUnreachable, on_probe_unreachable),
            Topic::Status => handle!(RobotStatus, on_status),
            // Our own commands and the liveliness key carry nothing for us here.
            _ => {}
        }
    }

    /// A robot's liveliness token appeared or vanished.
    pub fn handle_presence(&self, key: &str, alive: bool) {
        let now = Instant::now();
        match parse_key(key) {
            Ok(ParsedKey::Robot(k)) if k.topic == Topic::Alive => {
                let mut station = self.station();
                let out = station.on_presence(&k.robot_id, alive, now);
                self.deliver(&station, out, now, None);
            }
            Ok(_) => {}
            Err(e) => self.bad("alive", &e.to_string(), now),
        }
    }

    fn bad(&self, topic: &str, error: &str, now: Instant) {
        let log = self.station().on_bad_message(topic, error, now);
        if log {
            tracing::warn!(
                topic,
                "dropped a bad message (further ones for 5 s are only counted): {error}"
            );
        }
    }

    /// Presence by silence, and the rate-limited console events whose slot has come. Call at
    /// about 20 Hz.
    pub fn tick(&self) {
        let now = Instant::now();
        let mut station = self.station();
        let out = station.tick(now);
        self.deliver(&station, out, now, None);
        self.flush(&station, now);
    }

    fn deliver(
        &self,
        station: &Station,
        out: Outputs,
        now: Instant,
        map_received: Option<Instant>,
    ) {
        for message in out.to_robots {
            if let Some(recorder) = &self.recorder {
                recorder
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .command(&message.0, &message.1, station);
            }
            // The receiver lives as long as the Zenoh adapter; without one (API tests) the
            // message has nowhere to go, which is what such a run wants.
            let _ = self.robot_tx.send(message);
        }
        let mut limiter = self.limiter.lock().unwrap_or_else(|e| e.into_inner());
        for event in out.console {
            match event {
                ConsoleEvent::Json(value) => self.send(value.to_string(), None),
                ConsoleEvent::Robot(id) => {
                    limiter.robot_dirty.insert(id);
                }
                ConsoleEvent::Map { seq, bbox } => {
                    let pending = limiter.map_pending.get_or_insert((seq, bbox, map_received));
                    pending.0 = seq;
                    pending.1 = pending.1.union(bbox);
                    if pending.2.is_none() {
                        pending.2 = map_received;
                    }
                }
            }
        }
        drop(limiter);
        self.flush(station, now);
    }

    /// Sends the coalesced events whose rate-limit slot has come.
    fn flush(&self, station: &Station, now: Instant) {
        let mut limiter = self.limiter.lock().unwrap_or_else(|e| e.into_inner());
        let due = |last: Option<&Instant>, interval| {
            last.is_none_or(|t| now.duration_since(*t) >= interval)
        };
        let ready: Vec<RobotId> = limiter
            .robot_dirty
            .iter()
            .filter(|id| due(limiter.robot_sent.get(*id), ROBOT_EVENT_INTERVAL))
            .cloned()
            .collect();
        for id in ready {
            limiter.robot_dirty.remove(&id);
            limiter.robot_sent.insert(id.clone(), now);
            if let Some(robot) = station.robot(&id) {
                let message = serde_json::json!({"type": "robot", "robot": station.robot_json(robot, now, false)});
                self.send(message.to_string(), None);
            }
        }
        if due(limiter.map_sent.as_ref(), MAP_EVENT_INTERVAL)
            && let Some((seq, bbox, received)) = limiter.map_pending.take()
        {
            limiter.map_sent = Some(now);
            let message = serde_json::json!({"type": "map", "seq": seq, "bbox": bbox});
            self.send(message.to_string(), received);
        }
    }

    fn send(&self, text: String, map_received: Option<Instant>) {
        // No receiver (no console connected) is not an error.
        let _ = self.console_tx.send(ConsoleMessage {
            text: text.into(),
            map_received,
        });
    }

    /// Called by a WebSocket task after it sent a `map` message.
    pub fn record_latency(&self, received: Instant) {
        let mut samples = self.latency_ms.lock().unwrap_or_else(|e| e.into_inner());
        if samples.len() == LATENCY_SAMPLES {
            samples.pop_front();
        }
        samples.push_back(received.elapsed().as_secs_f64() * 1e3);
    }

    /// Map received -> WebSocket message sent, in ms: count, median, 95th percentile, max.
    pub fn latency_json(&self) -> serde_json::Value {
        let mut samples: Vec<f64> = self
            .latency_ms
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .copied()
            .collect();
        if samples.is_empty() {
            return serde_json::json!({"count": 0});
        }
        samples.sort_by(f64::total_cmp);
        let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
        serde_json::json!({
            "count": samples.len(), "p50_ms": at(0.5), "p95_ms": at(0.95), "max_ms": at(1.0),
        })
    }

    /// Flushes the recording, if any.
    /// Saves the global map into `persist.dir` (see `persist.rs`). The station is locked only
    /// while its layers are copied; encoding and writing happen outside the lock. Blocking: call
    /// it from a blocking thread in async code.
    pub fn save_map(&self) -> anyhow::Result<SavedMap> {
        let mut saved_seq = self.saved_seq.lock().unwrap_or_else(|e| e.into_inner());
        let (file, dir, threshold) = {
            let station = self.station();
            let config = station.config();
            (
                station.map_file(),
                config.persist.dir.clone(),
                config.terrain.planner.impassable_threshold,
            )
        };
        let saved = persist::save(&file, &dir, threshold)?;
        *saved_seq = Some(saved.seq);
        tracing::info!(
            seq = saved.seq,
            bytes = saved.npz_bytes,
            took_ms = saved.took_ms,
            "global map saved to {}",
            saved.npz.display()
        );
        Ok(saved)
    }

    /// Saves the map if it changed since the last save (the periodic snapshot).
    pub fn save_map_if_changed(&self) -> anyhow::Result<Option<SavedMap>> {
        let seq = self.station().map().seq();
        let last = *self.saved_seq.lock().unwrap_or_else(|e| e.into_inner());
        if last == Some(seq) || (last.is_none() && seq == 0) {
            return Ok(None);
        }
        self.save_map().map(Some)
    }

    /// Notes that the map on disk is at `seq` (after loading it).
    pub fn mark_saved(&self, seq: u64) {
        *self.saved_seq.lock().unwrap_or_else(|e| e.into_inner()) = Some(seq);
    }

    pub fn finish(&self) {
        if let Some(recorder) = &self.recorder {
            recorder.lock().unwrap_or_else(|e| e.into_inner()).flush();
        }
    }
}
