//! The short robustness sweep CI runs (issue 15): `base-station suite scenarios --probing-only
//! --skip-slow` over every scenario of the repo but the six slowest with one seed, two runs at a
//! time, with the real processes
//! (each run a base station and its simulated agent over loopback Zenoh, in lockstep). The
//! suite's own verdict is its exit status: non-zero when a run with probing fell or collided, or
//! failed to run. The test reads `summary.json` and checks the tallies besides: no fall, no
//! collision, and at least `MIN_AS_EXPECTED` of the runs ended as `scenarios/expected.toml` says
//! (a floor against regressions; the measured rate and the goal, 99 %, are in RELIABILITY.md).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;
use std::time::{Duration, Instant};

use tests::{Proc, bin, out_dir, read_json, workspace};

/// The longest the sweep may take on CI's 2 cores, debug builds. Measured: 773 s for 23 runs
/// (stop 21); with `hemmed-in-ford` and the robot probing more, the 24 runs passed 900 s with
/// `brush-field` (an 80 x 80 m world, about real time in a debug build) still walking. The goal
/// of issue 15 is about 5 minutes; the simulation's speed is what stands between.
/// Stop 32: the 44 runs took over 1800 s on a slower day (brush-field alone 570 s wall); the
/// six longest (`slow = true` in `scenarios/expected.toml`) are left out with `--skip-slow`.
const SWEEP_TIMEOUT: Duration = Duration::from_secs(2400);
/// The share of runs that must end as expected (a timeout or a false `no_path` is a failure of
/// the mission, not of safety); a fall or a collision always fails the test.
const MIN_AS_EXPECTED: f64 = 0.9;

#[test]
fn a_short_sweep_of_every_scenario_neither_falls_nor_collides() {
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "sweep");
    let out = dir.join("suite");
    let seed = std::env::var("TERRAPROBE_SWEEP_SEEDS").unwrap_or_else(|_| "1".into());
    let mut command = Command::new(bin("base-station"));
    command
        .arg("suite")
        .arg(workspace().join("scenarios"))
        .args([
            "--probing-only",
            "--auto-approve",
            "--jobs",
            "2",
            "--seeds",
            &seed,
            "--skip-slow",
        ])
        .arg("--out")
        .arg(&out)
        .env("TERRAPROBE_ROBOT_AGENT", bin("robot-agent"));
    let started = Instant::now();
    let mut proc = Proc::spawn_with("suite", &dir, &mut command);
    let status = proc.wait(SWEEP_TIMEOUT);
    println!(
        "sweep took {:.0} s; its table:\n{}",
        started.elapsed().as_secs_f64(),
        proc.log_tail(60)
    );
    assert!(
        status.success(),
        "the suite failed ({status}); its output ends:\n{}",
        proc.log_tail(40)
    );
    let summary = read_json(&out.join("summary.json"));
    let runs = summary["runs"].as_array().expect("runs in summary.json");
    assert!(runs.len() >= 20, "every scenario ran: {} runs", runs.len());
    assert_eq!(summary["errors"].as_array().map_or(0, Vec::len), 0);
    let mut unexpected = Vec::new();
    for r in runs {
        let outcome = r["outcome"].as_str().unwrap_or("?");
        let name = format!("{} seed {}", r["label"], r["seed"]);
        assert!(
            outcome != "fell" && outcome != "collided",
            "{name} {outcome}: {}",
            r["reason"]
        );
        assert_eq!(r["falls"], 0, "{name}");
        assert_eq!(r["collisions"], 0, "{name}");
        if r["as_expected"] != true {
            unexpected.push(format!(
                "{name}: {outcome}, expected {} ({})",
                r["expected"], r["reason"]
            ));
        }
    }
    println!(
        "{} runs not as expected:\n{}",
        unexpected.len(),
        unexpected.join("\n")
    );
    let as_expected = (runs.len() - unexpected.len()) as f64 / runs.len() as f64;
    assert!(
        as_expected >= MIN_AS_EXPECTED,
        "{} of {} runs not as expected:\n{}",
        unexpected.len(),
        runs.len(),
        unexpected.join("\n")
    );
}
