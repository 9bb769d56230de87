//! Faults with real processes: the base station killed mid-mission (the robot stops within 1 s
//! and holds; a restarted base station reloads its saved map and the robot finishes), and the
//! agent killed (offline within 2 s; restarted where its robot stands, it rejoins and finishes).
//!
//! The robot runs in real time here (not lockstep): a fault is about wall-clock behaviour. A
//! Zenoh session of the test's own watches the robot's poses while the base station is down.
//! The robot walks the tests' open route (`tests/fixtures/open-route.toml`), so that a fault
//! test fails for its fault, not because the autonomy did.

// Tests may unwrap: a panic is the failure report.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::{RobotKey, RobotPose, Topic, decode};
use serde_json::Value;
use tests::{
    Proc, free_port, http, out_dir, read_json, robot, route_agent, seed_lab_base_config, serve,
    set_goal, wait_for, wait_online,
};

/// These tests run the robot in real time: one at a time, so that two of them (four processes)
/// do not starve each other on a small machine and turn timing into luck.
static SERIAL: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Every pose the robot published, with when it arrived.
type Poses = Arc<Mutex<Vec<(Instant, RobotPose)>>>;

/// Watches `robot-1`'s poses through its own Zenoh session (peer, scouting off) connected to
/// `endpoint`. The runtime lives as long as the returned handle.
fn watch_poses(endpoint: &str) -> (Poses, tokio::runtime::Runtime) {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let poses: Poses = Arc::default();
    let sink = poses.clone();
    let endpoint = endpoint.to_owned();
    runtime.spawn(async move {
        let mut config = zenoh::Config::default();
        let set = |config: &mut zenoh::Config, key: &str, value: &str| {
            config.insert_json5(key, value).unwrap();
        };
        set(&mut config, "mode", "\"peer\"");
        set(&mut config, "scouting/multicast/enabled", "false");
        set(&mut config, "listen/endpoints", "[]");
        set(
            &mut config,
            "connect/endpoints",
            &format!("[\"{endpoint}\"]"),
        );
        let session = zenoh::open(config).await.unwrap();
        let key = RobotKey::new(&"robot-1".parse().unwrap(), Topic::Pose).to_string();
        let subscriber = session.declare_subscriber(key).await.unwrap();
        while let Ok(sample) = subscriber.recv_async().await {
            if let Ok(pose) = decode::<RobotPose>(&sample.payload().to_bytes()) {
                sink.lock().unwrap().push((Instant::now(), pose));
            }
        }
    });
    (poses, runtime)
}

fn base_config(dir: &Path) -> std::path::PathBuf {
    seed_lab_base_config(dir, 1.0, "")
}

/// The base station, connecting to the agent at `agent`.
fn start_base(dir: &Path, name: &str, config: &Path, http_port: u16, agent: &str) -> Proc {
    let listen = format!("tcp/127.0.0.1:{}", free_port());
    serve(
        dir,
        name,
        config,
        http_port,
        &["--zenoh-listen", &listen, "--zenoh-connect", agent],
    )
}

fn start_agent(dir: &Path, name: &str, listen: &str, extra: &[&str]) -> Proc {
    let mut args = vec!["--listen", listen, "--realtime-factor", "1.5"];
    args.extend_from_slice(extra);
    route_agent(dir, name, &args).0
}

/// Waits until the robot stands at x >= `x_m` (it is walking the mission).
fn walked_to(port: u16, x_m: f64) -> Value {
    wait_for(
        &format!("the robot past x = {x_m} m"),
        Duration::from_secs(90),
        || robot(port).filter(|r| r["pose"]["x_m"].as_f64().is_some_and(|x| x >= x_m)),
    )
}

fn finished(agent: &mut Proc, outcome: &Path) -> Value {
    let status = agent.wait(Duration::from_secs(180));
    assert!(status.success(), "{}", agent.log_tail(30));
    read_json(outcome)
}

#[test]
fn killing_the_base_station_stops_the_robot_and_a_restart_finishes_the_mission() {
    let _serial = one_at_a_time();
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "faults_base_killed");
    let config = base_config(&dir);
    let agent_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut agent = start_agent(&dir, "agent", &agent_endpoint, &[]);
    let (poses, _watcher) = watch_poses(&agent_endpoint);
    let http_port = free_port();
    let mut base = start_base(&dir, "base", &config, http_port, &agent_endpoint);
    wait_online(http_port);
    set_goal(http_port, [9.3, 2.0]);
    walked_to(http_port, 2.0);
    // Let a snapshot or two be written, and crash the base station while the robot walks (not
    // while it stands): the stop is what is measured. Note the map's seq just before.
    std::thread::sleep(Duration::from_millis(1500));
    wait_for("the robot walking", Duration::from_secs(60), || {
        let log = poses.lock().unwrap();
        log.last()
            .filter(|(t, p)| t.elapsed() < Duration::from_millis(200) && p.forward_speed_mps > 0.1)
            .map(|_| ())
    });
    let (_, snap) = http(http_port, "GET", "/api/v1/snapshot", None).unwrap();
    let seq_at_kill = snap["map"]["seq"].as_u64().unwrap();
    let killed = Instant::now();
    base.kill();

    // The robot stops: its poses report zero speed, within 1 s of the crash (robot time: the
    // last pose stamped before the kill is the reference).
    std::thread::sleep(Duration::from_millis(3000));
    let log = poses.lock().unwrap().clone();
    let before = log
        .iter()
        .rev()
        .find(|(t, _)| *t <= killed)
        .expect("poses before the kill")
        .1
        .clone();
    assert!(
        before.forward_speed_mps > 0.05,
        "walking when killed: {before:?}"
    );
    let (stopped_at, stopped) = log
        .iter()
        .find(|(t, p)| *t > killed && p.forward_speed_mps.abs() < 1e-3)
        .map(|(t, p)| (*t, p.clone()))
        .expect("a standing pose after the kill");
    // "Within 1 s" on the wall clock: when the standing pose arrived, after the kill. (The
    // simulation runs at 1.5x; the agent scales its link timeout to it, see runner.rs.)
    let stop_after_s = stopped_at.duration_since(killed).as_secs_f64();
    println!(
        "robot stopped {stop_after_s:.2} s (wall) after the base station was killed, {:.2} s of robot time after its last pose before the kill",
        stopped.stamp_s - before.stamp_s
    );
    assert!(stop_after_s <= 1.0, "stopped only after {stop_after_s} s");
    // ... and holds: no pose after it moves more than a centimetre.
    let after_stop: Vec<&RobotPose> = log
        .iter()
        .map(|(_, p)| p)
        .filter(|p| p.stamp_s >= stopped.stamp_s)
        .collect();
    assert!(after_stop.len() > 5);
    for p in &after_stop {
        let moved = (p.x_m - stopped.x_m).hypot(p.y_m - stopped.y_m);
        assert!(
            moved < 0.01,
            "moved {moved} m while the base station was down"
        );
    }

    // The restarted base station reloads the saved map and the goal; the robot finishes.
    let _base = start_base(&dir, "base-restarted", &config, http_port, &agent_endpoint);
    let (_, snap) = http(http_port, "GET", "/api/v1/snapshot", None).unwrap();
    let seq_loaded = snap["map"]["seq"].as_u64().unwrap();
    let lost = seq_at_kill.saturating_sub(seq_loaded);
    println!(
        "map seq {seq_at_kill} at the kill, {seq_loaded} reloaded: {lost} map updates lost \
         (snapshots every 1 s)"
    );
    assert!(seq_loaded > 0, "the saved map was not loaded");
    assert!(
        lost <= 10,
        "{lost} updates lost with 1 s snapshots at 5 maps/s"
    );
    // The saved goal is back, the one the operator set before the crash.
    let restored = robot(http_port).expect("the saved robot is back");
    assert_eq!(restored["goal"]["x_m"].as_f64(), Some(9.3), "{restored}");
    assert_eq!(restored["goal"]["y_m"].as_f64(), Some(2.0), "{restored}");
    let outcome = finished(&mut agent, &dir.join("agent-outcome.json"));
    assert_eq!(outcome["outcome"], "reached_goal", "{outcome}");
    assert_eq!(outcome["falls"], 0);
    let waited = killed.elapsed();
    println!("mission finished {waited:?} after the kill");
}

#[test]
fn a_killed_agent_shows_offline_and_a_restarted_one_rejoins_and_finishes() {
    let _serial = one_at_a_time();
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "faults_agent_killed");
    let config = base_config(&dir);
    let agent_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut agent = start_agent(&dir, "agent", &agent_endpoint, &[]);
    let http_port = free_port();
    let _base = start_base(&dir, "base", &config, http_port, &agent_endpoint);
    wait_online(http_port);
    set_goal(http_port, [9.3, 2.0]);
    walked_to(http_port, 2.0);
    let at_kill = robot(http_port).unwrap();
    let killed = Instant::now();
    agent.kill();
    let offline = wait_for("the robot offline", Duration::from_secs(5), || {
        robot(http_port).filter(|r| r["online"] == false)
    });
    let offline_after = killed.elapsed();
    println!(
        "offline {:.2} s after the agent was killed ({})",
        offline_after.as_secs_f64(),
        offline["offline_reason"]
    );
    assert!(offline_after <= Duration::from_secs(2), "{offline_after:?}");

    // Restarted where the robot stands, with the same id: it rejoins, gets its goal again
    // from the base station, and finishes.
    let pose = &at_kill["pose"];
    let start = format!(
        "{},{},{}",
        pose["x_m"].as_f64().unwrap(),
        pose["y_m"].as_f64().unwrap(),
        pose["heading_rad"].as_f64().unwrap().to_degrees()
    );
    let mut again = start_agent(
        &dir,
        "agent-restarted",
        &agent_endpoint,
        &["--start", &start],
    );
    wait_for("the robot online again", Duration::from_secs(60), || {
        robot(http_port).filter(|r| r["online"] == true)
    });
    let outcome = finished(&mut again, &dir.join("agent-restarted-outcome.json"));
    assert_eq!(outcome["outcome"], "reached_goal", "{outcome}");
    assert_eq!(outcome["falls"], 0);
    // The restarted agent got its goal from the base station (its own record of the commands
    // it obeyed), and started where the robot stood.
    let goals: Vec<&Value> = outcome["commands_obeyed"]
        .as_array()
        .expect("commands_obeyed in the outcome")
        .iter()
        .filter(|c| c["command"] == "goal")
        .collect();
    assert_eq!(goals.len(), 1, "the goal was not re-sent: {outcome}");
    assert_eq!(goals[0]["goal_id"], at_kill["goal"]["goal_id"], "{outcome}");
    let rest = 9.3 - pose["x_m"].as_f64().unwrap();
    let walked = outcome["path_length_m"].as_f64().unwrap();
    // From where it stood it walks the rest less the goal's 0.3 m tolerance; from the
    // scenario's start it would walk 8.2 m, more than this bound once it stood past x = 1.3 m
    // (it is killed past 2 m).
    assert!(
        walked < rest + 0.2,
        "walked {walked} m for the {rest} m left: not from where the robot stood"
    );
}

/// Garbage on every key the two processes subscribe to, for a whole mission.
fn garbage() -> Vec<(String, Vec<u8>)> {
    let robot = |topic: Topic| RobotKey::new(&"robot-1".parse().unwrap(), topic).to_string();
    let mut out = Vec::new();
    let telemetry = [
        (Topic::Pose, "robot_pose"),
        (Topic::LocalMap, "local_map"),
        (Topic::ProbeRequest, "probe_request"),
        (Topic::ProbeResult, "probe_result"),
        (Topic::Status, "robot_status"),
        (Topic::Path, "path_update"),
        (Topic::Goal, "goal"),
        (Topic::Stop, "stop_command"),
        (Topic::ProbeDecision, "probe_decision"),
        (Topic::Override, "operator_override"),
    ];
    for (topic, type_name) in telemetry {
        let key = robot(topic);
        out.push((key.clone(), vec![0xff; 97]));
        out.push((key.clone(), b"{\"v\":1,\"type\":".to_vec()));
        // Another protocol version.
        out.push((
            key.clone(),
            format!("{{\"v\":2,\"type\":\"{type_name}\",\"body\":{{}}}}").into_bytes(),
        ));
        // Out of range: NaN spelled as a string where numbers go, and a huge number.
        out.push((
            key.clone(),
            format!(
                "{{\"v\":1,\"type\":\"{type_name}\",\"body\":{{\"seq\":1,\"stamp_s\":\"NaN\",\
                 \"x_m\":1e400}}}}"
            )
            .into_bytes(),
        ));
    }
    // A map header that claims 4096 x 4096 cells of 32 layers over a few bytes.
    let mut huge = b"TPMP".to_vec();
    huge.extend_from_slice(&1u16.to_le_bytes());
    huge.resize(96, 0);
    huge[40..44].copy_from_slice(&4096u32.to_le_bytes());
    huge[44..48].copy_from_slice(&4096u32.to_le_bytes());
    out.push((robot(Topic::LocalMap), huge));
    out.push((
        protocol::BaseTopic::Heartbeat.key().to_string(),
        b"\x00garbage".to_vec(),
    ));
    out
}

#[test]
fn garbage_on_every_key_is_dropped_counted_and_the_mission_completes() {
    let _serial = one_at_a_time();
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "faults_garbage");
    let base_zenoh = format!("tcp/127.0.0.1:{}", free_port());
    let agent_zenoh = format!("tcp/127.0.0.1:{}", free_port());
    let http_port = free_port();
    let config = base_config(&dir);
    let _base = serve(
        &dir,
        "base",
        &config,
        http_port,
        &["--zenoh-listen", &base_zenoh],
    );
    let (mut agent, outcome_path) = route_agent(
        &dir,
        "agent",
        &[
            "--lockstep",
            "--connect",
            &base_zenoh,
            "--listen",
            &agent_zenoh,
        ],
    );
    wait_online(http_port);
    // A stray program, connected to both, publishes garbage on every key 10 times a second.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stopping = stop.clone();
    let endpoints = format!("[\"{base_zenoh}\", \"{agent_zenoh}\"]");
    let sent = runtime.spawn(async move {
        let mut config = zenoh::Config::default();
        for (key, value) in [
            ("mode", "\"peer\"".to_owned()),
            ("scouting/multicast/enabled", "false".to_owned()),
            ("listen/endpoints", "[]".to_owned()),
            ("connect/endpoints", endpoints),
        ] {
            config.insert_json5(key, &value).unwrap();
        }
        let session = zenoh::open(config).await.unwrap();
        let messages = garbage();
        let mut sent = 0u64;
        while !stopping.load(std::sync::atomic::Ordering::Relaxed) {
            for (key, bytes) in &messages {
                session.put(key.as_str(), bytes.clone()).await.unwrap();
                sent += 1;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        sent
    });
    set_goal(http_port, [9.3, 2.0]);
    // Once the robot has streamed a few maps, an old one is replayed: local map 1, saying that
    // the ground ahead is impassable. The base station must drop it as stale.
    wait_for("a few local maps fused", Duration::from_secs(60), || {
        robot(http_port).filter(|r| r["last_map_seq"].as_u64().is_some_and(|s| s >= 5))
    });
    let replay = protocol::encode(&protocol::LocalMap {
        seq: 1,
        stamp_s: 0.2,
        capture_pose: None,
        resolution_m: 0.05,
        origin_x_m: 3.0,
        origin_y_m: 1.0,
        width: 40,
        height: 40,
        layers: vec![protocol::MapLayer {
            name: "traversability".into(),
            quantisation: protocol::Quantisation::Raw,
            values: vec![0.0; 1600],
        }],
    });
    let map_key = RobotKey::new(&"robot-1".parse().unwrap(), Topic::LocalMap).to_string();
    let replayed = runtime.block_on(async {
        let mut config = zenoh::Config::default();
        for (key, value) in [
            ("mode", "\"peer\"".to_owned()),
            ("scouting/multicast/enabled", "false".to_owned()),
            ("listen/endpoints", "[]".to_owned()),
            ("connect/endpoints", format!("[\"{base_zenoh}\"]")),
        ] {
            config.insert_json5(key, &value).unwrap();
        }
        let session = zenoh::open(config).await.unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        for _ in 0..3 {
            session.put(map_key.as_str(), replay.clone()).await.unwrap();
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        session
    });
    let status = agent.wait(Duration::from_secs(240));
    drop(replayed);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let sent = runtime.block_on(sent).unwrap();
    assert!(status.success(), "{}", agent.log_tail(30));
    let outcome = read_json(&outcome_path);
    assert_eq!(outcome["outcome"], "reached_goal", "{outcome}");
    assert_eq!(outcome["falls"], 0);
    // The replayed map was counted as stale and dropped (the mission reaching its goal over
    // ground it called impassable says so too, but only if the robot happened to need it).
    let stale = robot(http_port).map_or(0, |r| r["maps_stale"].as_u64().unwrap_or(0));
    assert!(
        stale >= 1,
        "the replayed map was not counted stale ({stale})"
    );
    let (_, health) = http(http_port, "GET", "/api/v1/health", None).unwrap();
    let bad = &health["counters"]["bad_messages"];
    println!(
        "{sent} garbage messages sent; agent dropped {}; base counted {bad}",
        outcome["dropped_messages"]
    );
    for topic in [
        "pose",
        "map/local",
        "probe/request",
        "probe/result",
        "status",
    ] {
        assert!(
            bad[topic].as_u64().unwrap_or(0) > 0,
            "{topic} not counted: {bad}"
        );
    }
    assert!(
        outcome["dropped_messages"].as_u64().unwrap() > 0,
        "{outcome}"
    );
}
