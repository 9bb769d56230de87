//! The Rerun recording, and the command line's refusals.

// Tests may unwrap: a panic is the failure report.
#![allow(clippy::unwrap_used)]

mod common;

use base_station::config::PolicyMode;
use base_station::fixtures::{local_map, pose, probe_request, probe_result};
use base_station::hub::Hub;
use base_station::record::Recorder;
use base_station::state::Station;
use protocol::{RobotKey, RobotMessage, encode};

fn feed<M: RobotMessage>(hub: &Hub, message: &M) {
    let key = RobotKey::new(&"alpha".parse().unwrap(), M::TOPIC).to_string();
    hub.handle_sample(&key, &encode(message));
}

#[test]
fn a_recording_holds_the_run() {
    let dir = std::env::temp_dir().join(format!("terraprobe-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.rrd");
    let recorder = Recorder::create(&path).unwrap();
    let (hub, _to_robots) = Hub::new(
        Station::new(common::small_config(PolicyMode::Auto)).unwrap(),
        Some(recorder),
    );
    feed(&hub, &pose(1, 1.0, 2.0, 5.0));
    let id = "alpha".parse().unwrap();
    hub.apply(|s| s.set_goal(&id, 8.0, 5.0, 0.3)).unwrap();
    for seq in 0..3 {
        let map = local_map(
            seq,
            1.0 + seq as f64,
            0.05,
            [1.0, 1.0],
            [160, 160],
            &["traversability", "elevation"],
            |_, x, _| (x * 0.1) as f32,
        );
        feed(&hub, &map);
    }
    feed(&hub, &probe_request(1, 1, 4.0, [3.0, 3.0], [4.0, 4.0]));
    feed(&hub, &probe_result(1, 1, 5.0, [3.5, 3.5], 60.0));
    hub.finish();
    drop(hub);
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.starts_with(b"RRF"), "not a Rerun file");
    // The entity paths travel as plain text in the chunks' schemas.
    let contains = |needle: &str| bytes.windows(needle.len()).any(|w| w == needle.as_bytes());
    for entity in [
        "robots/alpha/pose",
        "robots/alpha/path",
        "map/traversability",
        "map/planning",
        "map/elevation",
        "probes/alpha/1/region",
        "probes/alpha/1/force_n",
        "mission_time",
    ] {
        assert!(contains(entity), "{entity} missing from the recording");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn serve_refuses_a_non_loopback_bind_without_a_token_and_has_help() {
    let exe = env!("CARGO_BIN_EXE_base-station");
    let out = std::process::Command::new(exe)
        .args(["serve", "--bind", "0.0.0.0:0"])
        .env_remove("TERRAPROBE_TOKEN")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("without an access token"), "{stderr}");
    for args in [&["--help"][..], &["serve", "--help"][..]] {
        let out = std::process::Command::new(exe).args(args).output().unwrap();
        assert!(out.status.success());
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage"));
    }
    // A bad configuration file names the field.
    let dir = std::env::temp_dir().join(format!("terraprobe-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("base.toml");
    std::fs::write(&config, "[mission]\ntimeout_s = -1\n").unwrap();
    let out = std::process::Command::new(exe)
        .args(["serve", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("mission.timeout_s"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
