//! A soak: one base station and one agent, the robot sent back and forth across seed-lab for
//! `TERRAPROBE_SOAK_S` simulated seconds (default 360; the figures in RELIABILITY.md come from
//! 1800), in lockstep. Memory (VmRSS) and open file counts of both processes are sampled, 40
//! times spread over simulated time, from `/proc` (a test that cannot read them fails); they
//! must stay flat after the warm-up, and the robot must never fall.
//!
//! The long run, with the release binaries:
//! `cargo build --release -p base-station -p robot-agent && TERRAPROBE_SOAK_S=1800
//!  TERRAPROBE_BIN_DIR=$CARGO_TARGET_DIR/release cargo test -p tests --test soak -- --nocapture`

// Tests may unwrap: a panic is the failure report.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use tests::{
    free_port, out_dir, read_json, robot, seed_lab_agent, seed_lab_base_config, serve, set_goal,
    wait_online,
};

/// VmRSS in KiB and the number of open file descriptors of a process.
type Usage = (u64, usize);

/// Mission time, then the base station's and the agent's usage.
type Sample = (f64, Usage, Usage);

/// What `/proc` says of a process; None when it cannot be read (the process is gone, or there
/// is no `/proc`), never a made-up zero.
fn usage(pid: u32) -> Option<Usage> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count();
    Some((rss, fds))
}

/// Samples per run, spread over simulated time (so a faster build takes as many).
const SAMPLES: f64 = 40.0;

#[test]
fn back_and_forth_for_a_long_time_memory_and_files_stay_flat() {
    let soak_s: f64 = std::env::var("TERRAPROBE_SOAK_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(360.0);
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "soak");
    let config = seed_lab_base_config(&dir, 5.0, "");
    let zenoh = format!("tcp/127.0.0.1:{}", free_port());
    let http_port = free_port();
    let base = serve(
        &dir,
        "base",
        &config,
        http_port,
        &["--zenoh-listen", &zenoh],
    );
    let soak_limit = soak_s.to_string();
    let (mut agent, outcome_path) = seed_lab_agent(
        &dir,
        "agent",
        &[
            "--lockstep",
            "--soak",
            "--time-limit",
            &soak_limit,
            "--connect",
            &zenoh,
        ],
    );
    wait_online(http_port);
    let goals = [[9.3, 2.0], [0.8, 2.0]];
    let mut next = 0;
    set_goal(http_port, goals[next]);
    let mut laps = 0;
    let mut samples: Vec<Sample> = Vec::new();
    let sample_every_s = soak_s / SAMPLES;
    let mut next_sample_s = 0.0;
    let started = Instant::now();
    while !agent.exited() {
        assert!(
            started.elapsed() < Duration::from_secs(3600),
            "the soak ran over an hour"
        );
        if let Some(r) = robot(http_port) {
            if r["goal_reached"] == true {
                laps += 1;
                next = 1 - next;
                set_goal(http_port, goals[next]);
            }
            let t = r["time_s"]
                .as_f64()
                .unwrap_or_else(|| panic!("the robot's status has no time_s: {r}"));
            if t >= next_sample_s {
                match (usage(base.pid()), usage(agent.pid())) {
                    (Some(b), Some(a)) => {
                        samples.push((t, b, a));
                        next_sample_s = t + sample_every_s;
                    }
                    // The agent ended its run between the check above and the read.
                    _ if agent.exited() => break,
                    _ => panic!(
                        "cannot read the memory and open files of the base station (pid {}) \
                         or the agent (pid {}) from /proc: the soak measures nothing without",
                        base.pid(),
                        agent.pid()
                    ),
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let status = agent.wait(Duration::from_secs(10));
    assert!(status.success(), "{}", agent.log_tail(30));
    let outcome = read_json(&outcome_path);
    assert_eq!(outcome["falls"], 0, "{outcome}");
    assert_eq!(outcome["collisions"], 0, "{outcome}");
    assert_eq!(outcome["outcome"], "timeout", "{outcome}");
    assert!(laps >= 3, "only {laps} legs in {soak_s} s");
    // After the warm-up (the first third), memory and descriptors stay flat.
    assert!(
        samples.len() as f64 >= SAMPLES * 0.75,
        "{} samples over {soak_s} s simulated",
        samples.len()
    );
    let warm = &samples[samples.len() / 3];
    let last = samples.last().unwrap();
    println!(
        "{soak_s} s simulated in {:.0} s wall, {laps} legs; sim time, base RSS KiB / fds, agent RSS KiB / fds:",
        started.elapsed().as_secs_f64()
    );
    for s in &samples {
        println!(
            "  {:7.1} s  base {:7} KiB {:3} fds  agent {:7} KiB {:3} fds",
            s.0, s.1.0, s.1.1, s.2.0, s.2.1
        );
    }
    for (name, w, l) in [("base", warm.1, last.1), ("agent", warm.2, last.2)] {
        let grown = l.0.saturating_sub(w.0);
        println!(
            "{name}: RSS {} -> {} KiB ({grown} KiB), fds {} -> {}",
            w.0, l.0, w.1, l.1
        );
        assert!(
            grown < (w.0 / 5).max(20 * 1024),
            "{name} memory grew {grown} KiB after the warm-up"
        );
        assert!(l.1 <= w.1 + 4, "{name} open files grew {} -> {}", w.1, l.1);
    }
}
