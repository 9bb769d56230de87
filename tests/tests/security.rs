//! The field link secured as docs/field-security.md says: TLS, user/password authentication,
//! and an access-control list on the robot. With the repository's own `config/zenoh/*.json5`
//! (paths pointed at fresh certificates from `scripts/field-certs.sh`), the real binaries run a
//! mission, while a session without credentials and an authenticated observer try to drive the
//! robot: neither gets a command through; the observer still sees the robot's poses.

// Tests may unwrap: a panic is the failure report.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use protocol::{Goal, GoalId, RobotKey, RobotPose, StopCommand, Topic, decode, encode};
use tests::{
    free_port, out_dir, read_json, route_agent, seed_lab_base_config, serve, set_goal, wait_online,
    workspace,
};

/// A config file of the repository with its certificate paths pointed at `certs`.
fn config(name: &str, certs: &Path, dir: &Path, password: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(workspace().join("config/zenoh").join(name)).unwrap();
    let text = text
        .replace("/etc/terraprobe/field/", &format!("{}/", certs.display()))
        .replace("CHANGE-ME", password);
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// A session of the test's own to the robot's TLS endpoint: `user` None has no credentials.
async fn session(
    endpoint: &str,
    certs: &Path,
    user: Option<(&str, &str)>,
) -> Option<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let mut set = |key: &str, value: String| c.insert_json5(key, &value).unwrap();
    set("mode", "\"peer\"".into());
    set("scouting/multicast/enabled", "false".into());
    set("listen/endpoints", "[]".into());
    set("connect/endpoints", format!("[\"{endpoint}\"]"));
    set(
        "transport/link/tls/root_ca_certificate",
        format!("\"{}\"", certs.join("ca.pem").display()),
    );
    if let Some((user, password)) = user {
        set("transport/auth/usrpwd/user", format!("\"{user}\""));
        set("transport/auth/usrpwd/password", format!("\"{password}\""));
    }
    zenoh::open(c).await.ok()
}

#[test]
fn only_the_base_station_drives_the_robot_over_the_secured_link() {
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "security");
    let certs = dir.join("certs");
    let made = Command::new(workspace().join("scripts/field-certs.sh"))
        .arg(&certs)
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "field-certs.sh: {}",
        String::from_utf8_lossy(&made.stderr)
    );
    std::fs::write(
        certs.join("credentials.txt"),
        "base:base-secret\nobserver:observer-secret\n",
    )
    .unwrap();
    let robot_json5 = config("robot.json5", &certs, &dir, "unused");
    let base_json5 = config("base.json5", &certs, &dir, "base-secret");
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let robot_config = robot_json5.display().to_string();
    let (mut agent, outcome) = route_agent(
        &dir,
        "agent",
        &[
            "--realtime-factor",
            "2",
            "--zenoh-config",
            &robot_config,
            "--listen",
            &endpoint,
            // The test is about who may drive, not about the mission's end: 60 s are plenty.
            "--time-limit",
            "60",
        ],
    );
    let base_toml = seed_lab_base_config(&dir, 10.0, "");
    let http_port = free_port();
    let _base = serve(
        &dir,
        "base",
        &base_toml,
        http_port,
        &[
            "--zenoh-config",
            &base_json5.display().to_string(),
            "--zenoh-connect",
            &endpoint,
        ],
    );
    wait_online(http_port);

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let robot_id = "robot-1".parse().unwrap();
    let stop_key = RobotKey::new(&robot_id, Topic::Stop).to_string();
    let goal_key = RobotKey::new(&robot_id, Topic::Goal).to_string();
    let stop = encode(&StopCommand {
        stop: true,
        reason: "intruder".into(),
    });
    let hijack = encode(&Goal {
        goal_id: GoalId(999),
        x_m: 0.5,
        y_m: 0.5,
        tolerance_m: 0.3,
    });
    // No credentials: the robot does not even let the session in.
    let anonymous = runtime.block_on(session(&endpoint, &certs, None));
    // An observer with a valid login: it may watch, not drive.
    let observer = runtime
        .block_on(session(
            &endpoint,
            &certs,
            Some(("observer", "observer-secret")),
        ))
        .expect("the observer's session opens");
    // The robot's TLS listener lets the observer in, and not the anonymous session.
    std::thread::sleep(Duration::from_secs(1));
    let peers = |s: &zenoh::Session| runtime.block_on(async { s.info().peers_zid().await.count() });
    assert!(peers(&observer) >= 1, "the observer is not connected");
    if let Some(a) = &anonymous {
        assert_eq!(
            peers(a),
            0,
            "a session without credentials got a link to the robot"
        );
    }
    let seen: Arc<Mutex<Vec<RobotPose>>> = Arc::default();
    let sink = seen.clone();
    let pose_key = RobotKey::new(&robot_id, Topic::Pose).to_string();
    let _poses = runtime.block_on(async {
        observer
            .declare_subscriber(pose_key)
            .callback(move |sample| {
                if let Ok(p) = decode::<RobotPose>(&sample.payload().to_bytes()) {
                    sink.lock().unwrap().push(p);
                }
            })
            .await
            .unwrap()
    });

    set_goal(http_port, [9.3, 2.0]);
    let base_goal_id = tests::robot(http_port).unwrap()["goal"]["goal_id"]
        .as_u64()
        .expect("the base station shows the goal it set");
    // While the robot walks, both try to stop it and to send it elsewhere, ten times a second.
    let mut attempts = 0;
    while !agent.exited() && attempts < 150 {
        runtime.block_on(async {
            for (key, bytes) in [(&stop_key, &stop), (&goal_key, &hijack)] {
                observer.put(key.as_str(), bytes.clone()).await.unwrap();
                if let Some(a) = &anonymous {
                    let _ = a.put(key.as_str(), bytes.clone()).await;
                }
            }
        });
        attempts += 1;
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        attempts >= 20,
        "only {attempts} rounds of forgery before the mission ended: the test tried too little"
    );
    let status = agent.wait(Duration::from_secs(180));
    assert!(status.success(), "{}", agent.log_tail(30));
    let result = read_json(&outcome);
    // The base station's goal moved the robot (towards x = 9.3 m; the forged goal is behind it),
    // and nothing stopped it but the mission itself (on the tests' open route it walks
    // straight to the goal).
    assert_eq!(result["falls"], 0, "{result}");
    assert!(
        result["path_length_m"].as_f64().unwrap() > 1.0,
        "the robot hardly moved: {result}"
    );
    // The robot's own record of every command it acted on: the base station's goal, and
    // nothing else (no stop, no other goal). The forged commands are well formed: had the link
    // let them in, they would be in this record, not among the refused.
    let obeyed = result["commands_obeyed"].as_array().unwrap();
    let goals: Vec<u64> = obeyed
        .iter()
        .filter(|c| c["command"] == "goal")
        .map(|c| c["goal_id"].as_u64().unwrap())
        .collect();
    assert_eq!(
        goals,
        vec![base_goal_id],
        "goals the robot obeyed: {obeyed:?}"
    );
    assert!(
        obeyed.iter().all(|c| c["command"] != "stop"),
        "the robot obeyed a stop: {obeyed:?}"
    );
    assert_eq!(
        result["commands_obeyed_count"].as_u64(),
        Some(obeyed.len() as u64),
        "{result}"
    );
    let watched = seen.lock().unwrap().len();
    println!(
        "{attempts} rounds of forged stops and goals (observer{}); none reached the robot; the \
         observer saw {watched} poses",
        if anonymous.is_some() {
            " and an anonymous session, which got no link"
        } else {
            "; the anonymous session could not open"
        }
    );
    assert!(watched > 10, "the observer saw {watched} poses");
}
