//! A soak: one base station and one agent, the robot sent back and forth along the tests' open
//! route (`tests/fixtures/open-route.toml`: seed-lab's world, nothing on it) for
//! `TERRAPROBE_SOAK_S` simulated seconds (default 360; the figures in RELIABILITY.md come from
//! 1800), in lockstep. Memory (VmRSS) and open file counts of both processes are sampled, 40
//! times spread over simulated time, from `/proc` (a test that cannot read them fails), and the
//! base station's live heap from its health (`heap_bytes`, what its allocator holds allocated).
//! After the warm-up the live heap's floor must stay flat (a leak raises it), open files flat,
//! the resident sets may not double (glibc keeps freed memory in per-thread arenas, which rise to
//! a plateau over tens of minutes: a resident set is no leak detector, so it is a backstop), and
//! the robot must never fall.
//!
//! The long run, with the release binaries:
//! `cargo build --release -p base-station -p robot-agent && TERRAPROBE_SOAK_S=1800
//!  TERRAPROBE_BIN_DIR=$CARGO_TARGET_DIR/release cargo test -p tests --test soak -- --nocapture`

// Tests may unwrap: a panic is the failure report.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use tests::{
    free_port, http, out_dir, read_json, robot, route_agent, seed_lab_base_config, serve, set_goal,
    wait_online,
};

/// VmRSS in KiB and the number of open file descriptors of a process.
type Usage = (u64, usize);

/// Mission time, the base station's and the agent's usage, the base station's live heap (bytes).
type Sample = (f64, Usage, Usage, u64);

/// The base station's live heap, from its health.
fn heap_bytes(http_port: u16) -> Option<u64> {
    let (status, health) = http(http_port, "GET", "/api/v1/health", None).ok()?;
    (status == 200).then(|| health["heap_bytes"].as_u64())?
}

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
    let (mut agent, outcome_path) = route_agent(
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
                        let heap = heap_bytes(http_port).unwrap_or_else(|| {
                            panic!("the base station's health has no heap_bytes")
                        });
                        samples.push((t, b, a, heap));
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
    let third = samples.len() / 3;
    let warm = &samples[third];
    let last = samples.last().unwrap();
    println!(
        "{soak_s} s simulated in {:.0} s wall, {laps} legs; sim time, base RSS KiB / fds / live heap KiB, agent RSS KiB / fds:",
        started.elapsed().as_secs_f64()
    );
    for s in &samples {
        println!(
            "  {:7.1} s  base {:7} KiB {:3} fds {:6} KiB heap  agent {:7} KiB {:3} fds",
            s.0,
            s.1.0,
            s.1.1,
            s.3 / 1024,
            s.2.0,
            s.2.1
        );
    }
    // The floor of the live heap over the middle third against the last third: transient
    // buffers (a map in flight, a snapshot being written) come and go, a leak lifts the floor.
    let floor = |part: &[Sample]| part.iter().map(|s| s.3).min().unwrap();
    let (middle, end) = (
        floor(&samples[third..2 * third]),
        floor(&samples[2 * third..]),
    );
    let grown = end.saturating_sub(middle);
    println!(
        "base live heap floor: {} -> {} KiB ({} KiB)",
        middle / 1024,
        end / 1024,
        grown / 1024
    );
    assert!(
        grown < (middle / 10).max(2 << 20),
        "the base station's live heap grew {} KiB after the warm-up ({} -> {} KiB)",
        grown / 1024,
        middle / 1024,
        end / 1024
    );
    // The agent has no allocator counter: its resident set has stayed flat (RELIABILITY.md), so
    // it keeps the tight bound; the base station's resident set is the backstop described above.
    for (name, w, l, allowed) in [
        ("base", warm.1, last.1, warm.1.0.max(32 * 1024)),
        ("agent", warm.2, last.2, (warm.2.0 / 5).max(20 * 1024)),
    ] {
        let grown = l.0.saturating_sub(w.0);
        println!(
            "{name}: RSS {} -> {} KiB ({grown} KiB), fds {} -> {}",
            w.0, l.0, w.1, l.1
        );
        assert!(
            grown < allowed,
            "{name} resident memory grew {grown} KiB after the warm-up (allowed {allowed})"
        );
        assert!(l.1 <= w.1 + 4, "{name} open files grew {} -> {}", w.1, l.1);
    }
}
