//! The console in a real headless Chromium, against the real base station and a simulated robot
//! over local Zenoh: the console loads and draws the map, a click on the map sets a goal that
//! reaches the base station, and an approval clicked in the probe queue reaches the robot.
//!
//! The browser half is `web/dev/console_e2e.mjs` (Node.js, the DevTools protocol, no npm
//! packages); this test starts the processes in order, runs it, and checks the other side
//! through the API. Needs Node.js (18 or later; `$NODE` to choose) and Chromium (`$CHROMIUM`,
//! default `/usr/bin/chromium`); `scripts/test.sh` installs both when missing. The screenshots,
//! the driver's summary and every process's log land in `$CARGO_TARGET_TMPDIR/console_browser/`
//! (`/var/tmp/terraprobe-target/tmp/console_browser/`). A run takes about 8 s.
#![allow(clippy::unwrap_used, clippy::expect_used)] // A failure is a failed test.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;
use tests::{Proc, bin, free_port, http, out_dir, read_json, scenario, wait_for};

/// The scenario: its first plant patch lies 1.7 m ahead of the start, so the robot asks to probe
/// about 3 s after it gets a goal (the soonest of `scenarios/`).
const SCENARIO: &str = "seed-lab";
const ROBOT: &str = "robot-1";
/// How far the goal the base station holds may lie from the clicked point (the console rounds
/// the click to a screen pixel, about 0.1 m at the fitted zoom).
const GOAL_TOLERANCE_M: f64 = 0.15;

#[test]
fn console_in_chromium_sets_a_goal_and_approves_a_probe() {
    let t0 = Instant::now();
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "console_browser");
    let node = node();
    let chromium = chromium();
    let scenario = scenario(SCENARIO);
    let goal = scenario_goal(&scenario);

    // The base station: probes wait for the operator (and long enough never to time out here).
    let zenoh_port = free_port();
    let http_port = free_port();
    let config = dir.join("base-station.toml");
    std::fs::write(
        &config,
        format!(
            "[mission]\napproval = \"ask\"\ntimeout_s = 600\n\n\
             [zenoh]\nlisten = [\"tcp/127.0.0.1:{zenoh_port}\"]\n"
        ),
    )
    .unwrap();
    let bind = format!("127.0.0.1:{http_port}");
    let mut base = Proc::spawn(
        "base-station",
        &dir,
        &bin("base-station"),
        &[
            "serve",
            "--config",
            path_str(&config),
            "--bind",
            &bind,
            // Its own map folder: no saved map of another test is loaded.
            "--map-dir",
            path_str(&dir.join("maps")),
        ],
    );
    wait_for(
        "the base station's /api/v1/health",
        Duration::from_secs(20),
        || {
            assert!(
                !base.exited(),
                "the base station exited at start; its log ends:\n{}",
                base.log_tail(30)
            );
            http(http_port, "GET", "/api/v1/health", None)
                .ok()
                .filter(|(status, _)| *status == 200)
        },
    );
    let t_base = t0.elapsed();

    // The browser first: a simulated robot without a goal ends its run within about 2 s of
    // simulated time ("no safe path: no goal set"), so the console must be up and waiting to
    // click as soon as the robot shows up.
    let ready = dir.join("page-ready");
    let mut driver_cmd = Command::new(&node);
    driver_cmd
        .arg(tests::workspace().join("web/dev/console_e2e.mjs"))
        .args(["--url", &format!("http://{bind}/")])
        .args(["--out", path_str(&dir)])
        .args(["--goal", &format!("{},{}", goal.0, goal.1)])
        .args(["--robot", ROBOT])
        .args(["--ready-file", path_str(&ready)])
        .args(["--timeout-s", "90"])
        .env("CHROMIUM", &chromium);
    let mut driver = Proc::spawn_with("console_e2e", &dir, &mut driver_cmd);
    let deadline = Instant::now() + Duration::from_secs(95);
    wait_for(
        "the console to load in Chromium",
        Duration::from_secs(45),
        || {
            if driver.exited() {
                panic!(
                    "the browser driver stopped before the console was ready; its log ends:\n{}",
                    driver.log_tail(30)
                );
            }
            ready.exists().then_some(())
        },
    );
    let t_page = t0.elapsed();

    // The robot, in real time (the approval waits on the operator's click, not on lockstep), at
    // the wall clock's pace: a faster clock would shorten its wait for a goal.
    let connect = format!("tcp/127.0.0.1:{zenoh_port}");
    let robot = Proc::spawn(
        "robot-agent",
        &dir,
        &bin("robot-agent"),
        &[
            "--sim",
            path_str(&scenario),
            "--connect",
            &connect,
            "--robot-id",
            ROBOT,
            "--realtime-factor",
            "1",
        ],
    );

    // The browser does the rest: goal click, map, probe queue, Approve, the result.
    while !driver.exited() {
        if Instant::now() > deadline {
            panic!(
                "the browser driver did not finish within 95 s\n{}",
                logs(&[&driver, &base, &robot])
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let status = driver.wait(Duration::from_secs(1));
    let t_driver = t0.elapsed();
    if !status.success() {
        let hint = if robot_gave_up(&robot) {
            "\nHINT: the simulated robot ended its run (no goal reached it within its 2 s \
             no-path grace) before the console's goal click arrived."
        } else {
            ""
        };
        panic!(
            "the browser part failed ({status}); screenshots and logs in {}{hint}\n{}",
            dir.display(),
            logs(&[&driver, &base, &robot])
        );
    }
    let summary = read_json(&dir.join("console_e2e.json"));
    // The Save map click wrote the map files where the base station keeps them.
    for name in ["global_map.npz", "global_map.yaml", "global_map.pgm"] {
        let path = dir.join("maps").join(name);
        assert!(path.exists(), "Save map wrote no {}", path.display());
    }
    assert!(
        summary["saved_toast"]
            .as_str()
            .is_some_and(|t| t.contains("global_map.npz")),
        "the console did not name the saved files: {summary}"
    );
    // The height step reached the console as a layer of its own, with known cells.
    assert!(
        summary["step_layer"]["known_cells"]
            .as_u64()
            .is_some_and(|n| n > 500),
        "the console drew no height step layer: {summary}"
    );
    let probe_id = summary["probe_id"]
        .as_u64()
        .unwrap_or_else(|| panic!("the driver's summary names no probe: {summary}"));

    // The other side, through the API: the clicked goal is the base station's ...
    let snapshot = snapshot(http_port);
    let robot_json = snapshot["robots"]
        .as_array()
        .and_then(|rs| rs.iter().find(|r| r["id"] == ROBOT))
        .unwrap_or_else(|| panic!("no {ROBOT} in the snapshot: {snapshot}"));
    let held = &robot_json["goal"];
    let (gx, gy) = (
        held["x_m"].as_f64().unwrap_or(f64::NAN),
        held["y_m"].as_f64().unwrap_or(f64::NAN),
    );
    let off = (gx - goal.0).hypot(gy - goal.1);
    assert!(
        off < GOAL_TOLERANCE_M,
        "the base station's goal for {ROBOT} is {held}, {off:.3} m from the clicked {goal:?}\n{}",
        logs(&[&driver, &base, &robot])
    );

    // ... the probe was approved (policy "ask": only the operator approves) ...
    let request = snapshot["probes"]["pending"]
        .as_array()
        .and_then(|ps| {
            ps.iter()
                .find(|p| p["probe_id"] == probe_id && p["robot"] == ROBOT)
        })
        .unwrap_or_else(|| panic!("probe {probe_id} is not in the snapshot: {snapshot}"));
    assert_eq!(
        request["state"],
        "approved",
        "probe {probe_id} should be approved: {request}\n{}",
        logs(&[&driver, &base, &robot])
    );

    // ... and the robot acted on it: it probed and sent its result (it probes only once
    // approved), and says so in its status.
    let result = snapshot["probes"]["results"]
        .as_array()
        .and_then(|rs| {
            rs.iter()
                .find(|r| r["probe_id"] == probe_id && r["robot"] == ROBOT)
        })
        .unwrap_or_else(|| {
            panic!(
                "no result of probe {probe_id} from {ROBOT}: the approval did not reach the \
                 robot\n{}",
                logs(&[&driver, &base, &robot])
            )
        });
    let (asked, probed) = (request["stamp_s"].as_f64(), result["stamp_s"].as_f64());
    assert!(
        matches!((asked, probed), (Some(a), Some(p)) if p >= a),
        "the result of probe {probe_id} is not stamped after its request: {result} / {request}"
    );
    assert!(
        result["f_ext_n"].as_f64().is_some_and(|f| f > 0.0),
        "the robot's result of probe {probe_id} carries no force: {result}"
    );
    assert!(
        robot_json["mode"].is_string() && robot_json["online"] == true,
        "{ROBOT} reports no status or is offline: {robot_json}"
    );

    for shot in ["console-loaded.png", "probe-pending.png", "console.png"] {
        let bytes = std::fs::read(dir.join(shot)).unwrap_or_default();
        assert!(
            bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
            "{shot} in {} is missing or not a screenshot ({} bytes)",
            dir.display(),
            bytes.len()
        );
    }
    eprintln!(
        "console_browser: base up {:.1} s, console loaded {:.1} s, browser part done {:.1} s, \
         total {:.1} s; probe {probe_id} C = {}; goal held ({gx}, {gy}); screenshots in {}",
        t_base.as_secs_f64(),
        t_page.as_secs_f64(),
        t_driver.as_secs_f64(),
        t0.elapsed().as_secs_f64(),
        result["collapsibility"],
        dir.display()
    );
}

/// Node.js: `$NODE` or `node` on the PATH, 18 or later (Debian 12's).
fn node() -> PathBuf {
    let path = std::env::var_os("NODE").map_or_else(|| PathBuf::from("node"), PathBuf::from);
    let out = Command::new(&path).arg("--version").output();
    let version = match out {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).trim().to_owned(),
        other => panic!(
            "Node.js ({}) is needed to drive the browser but could not run ({other:?}); \
             scripts/test.sh installs it (apt-get install nodejs), or set $NODE",
            path.display()
        ),
    };
    let parts: Vec<u32> = version
        .trim_start_matches('v')
        .split('.')
        .map(|p| p.parse().unwrap_or(0))
        .collect();
    assert!(
        parts[0] >= 18,
        "Node.js {version} is too old: the browser driver needs 18 or later"
    );
    path
}

/// Chromium: `$CHROMIUM` or `/usr/bin/chromium` (Debian's package `chromium`).
fn chromium() -> PathBuf {
    let path = std::env::var_os("CHROMIUM")
        .map_or_else(|| PathBuf::from("/usr/bin/chromium"), PathBuf::from);
    assert!(
        path.exists(),
        "no Chromium at {}: scripts/test.sh installs it (apt-get install chromium), or set \
         $CHROMIUM",
        path.display()
    );
    path
}

/// The scenario's `[robot] goal_m = [x, y]`.
fn scenario_goal(path: &Path) -> (f64, f64) {
    let text = std::fs::read_to_string(path).unwrap();
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("goal_m"))
        .unwrap_or_else(|| panic!("no goal_m in {}", path.display()));
    let numbers: Vec<f64> = line
        .split_once('=')
        .map(|(_, v)| v)
        .unwrap_or_default()
        .trim_matches(|c: char| c.is_whitespace() || c == '[' || c == ']')
        .split(',')
        .map(|n| n.trim().parse().expect("a number in goal_m"))
        .collect();
    assert_eq!(numbers.len(), 2, "goal_m in {}: {line}", path.display());
    (numbers[0], numbers[1])
}

fn snapshot(port: u16) -> Value {
    match http(port, "GET", "/api/v1/snapshot", None) {
        Ok((200, v)) => v,
        other => panic!("GET /api/v1/snapshot: {other:?}"),
    }
}

/// Whether the robot's log says its run ended as "no path" (its outcome line).
fn robot_gave_up(robot: &Proc) -> bool {
    std::fs::read_to_string(&robot.log)
        .is_ok_and(|t| t.contains("run over") && t.contains("no_path"))
}

fn path_str(path: &Path) -> &str {
    path.to_str().expect("a UTF-8 path")
}

/// The tails of the processes' logs, for a failure message.
fn logs(procs: &[&Proc]) -> String {
    procs
        .iter()
        .map(|p| {
            format!(
                "---- {} ({}) ----\n{}",
                p.name,
                p.log.display(),
                p.log_tail(25)
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}
