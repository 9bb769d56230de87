//! End to end, with the real processes: `base-station run` (the base station, with a simulated
//! `robot-agent` as its child process, over Zenoh on loopback, scouting off), `base-station
//! serve` with an agent beside it for the operator flow, and a Zenoh router between the two for
//! the field topology. The binaries are the workspace's debug builds (see `tests/src/lib.rs`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use serde_json::{Value, json};
use tests::{Proc, bin, free_port, http, out_dir, read_json, scenario, wait_for};

const RUN_TIMEOUT: Duration = Duration::from_secs(300);

/// `base-station run SCENARIO --result ...` with `args`; the result file.
fn run(dir: &Path, name: &str, tag: &str, args: &[&str]) -> Value {
    let result = dir.join(format!("{tag}.json"));
    let mut command = Command::new(bin("base-station"));
    command
        .arg("run")
        .arg(scenario(name))
        .arg("--result")
        .arg(&result)
        .arg("--work-dir")
        .arg(dir.join(tag))
        .args(args)
        .env("TERRAPROBE_ROBOT_AGENT", bin("robot-agent"));
    let mut proc = Proc::spawn_with(&format!("base-{tag}"), dir, &mut command);
    let status = proc.wait(RUN_TIMEOUT);
    assert!(
        status.success(),
        "base-station run {name} {args:?} failed ({status}); its log ends:\n{}",
        proc.log_tail(30)
    );
    read_json(&result)
}

fn summary(r: &Value) -> String {
    format!(
        "{} {} after {:.1} s ({}), {} probes, {:.1} m walked",
        r["scenario"],
        r["outcome"],
        r["sim_time_s"].as_f64().unwrap_or(0.0),
        r["reason"],
        r["probes"].as_array().map_or(0, Vec::len),
        r["path_length_m"].as_f64().unwrap_or(0.0)
    )
}

/// The contract's fields, with the right types.
fn assert_result_file(r: &Value, name: &str, probing: bool) {
    assert_eq!(r["scenario"], name);
    assert_eq!(r["probing"], probing);
    for key in ["sim_time_s", "wall_time_s", "path_length_m"] {
        assert!(r[key].as_f64().is_some_and(f64::is_finite), "{key} in {r}");
    }
    for key in ["falls", "collisions"] {
        assert!(r[key].as_u64().is_some(), "{key} in {r}");
    }
    for p in r["probes"].as_array().expect("probes is a list") {
        for key in ["x_m", "y_m", "force_n", "collapsibility"] {
            assert!(p[key].as_f64().is_some(), "probe {p} lacks {key}");
        }
    }
    assert!(
        ["reached_goal", "fell", "collided", "no_path", "timeout"]
            .contains(&r["outcome"].as_str().unwrap_or("")),
        "{r}"
    );
}

/// The same run, apart from the wall clock.
fn deterministic_part(r: &Value) -> Value {
    let mut r = r.clone();
    let o = r.as_object_mut().unwrap();
    o.remove("wall_time_s");
    o.remove("speedup");
    // The agent's byte count includes its status messages, whose text (`path_age_s`, a float
    // printed at varying length) depends on when a path arrived over the link, which the load
    // of the machine moves; the simulated run does not (a CI run under load differed here by
    // 0.005 % and nowhere else).
    o.remove("bytes_per_s");
    // Where the run's map was saved (each run has its own folder).
    o.remove("map_file");
    r
}

#[test]
fn seed_simulation_reaches_the_goal_with_probing_and_without_falling() {
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "e2e_seed_simulation");
    let r = run(&dir, "seed-simulation", "probing", &["--auto-approve"]);
    assert_result_file(&r, "seed-simulation", true);
    assert_eq!(r["outcome"], "reached_goal", "{}", summary(&r));
    assert_eq!(r["falls"], 0);
    assert_eq!(r["collisions"], 0);
    let probes = r["probes"].as_array().unwrap();
    assert!(
        !probes.is_empty(),
        "the robot never probed: {}",
        summary(&r)
    );
    // It found both kinds of ground: hard soil (C ~ 0) and the soft soil under the plants.
    let c = |p: &Value| p["collapsibility"].as_f64().unwrap();
    assert!(probes.iter().any(|p| c(p) > 0.5), "{}", summary(&r));
    // The walk is a detour around the soft soil and the water, not a wander.
    let (walked, oracle) = (
        r["path_length_m"].as_f64().unwrap(),
        r["oracle_path_length_m"]
            .as_f64()
            .expect("a safe path exists"),
    );
    assert!(
        walked >= oracle * 0.95 && walked <= oracle * 2.0,
        "{walked} m vs oracle {oracle} m"
    );
}

#[test]
fn seed_lab_reaches_the_goal_and_runs_are_deterministic() {
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "e2e_seed_lab");
    let first = run(&dir, "seed-lab", "first", &["--auto-approve"]);
    assert_result_file(&first, "seed-lab", true);
    assert_eq!(first["outcome"], "reached_goal", "{}", summary(&first));
    assert_eq!(first["falls"], 0);
    let second = run(&dir, "seed-lab", "second", &["--auto-approve"]);
    assert_eq!(
        deterministic_part(&first),
        deterministic_part(&second),
        "two runs of one scenario and seed differ"
    );
    // Another seed is another run (the noise differs), and still safe.
    let other = run(
        &dir,
        "seed-lab",
        "seed-7",
        &["--auto-approve", "--seed", "7"],
    );
    assert_eq!(other["seed"], 7);
    assert_ne!(deterministic_part(&other), deterministic_part(&first));
    assert_eq!(other["falls"], 0, "{}", summary(&other));
}

#[test]
fn without_probing_the_robot_falls_in_a_seed_scenario() {
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "e2e_no_probing");
    let lab = run(&dir, "seed-lab", "lab", &["--no-probing"]);
    assert_result_file(&lab, "seed-lab", false);
    assert!(lab["probes"].as_array().unwrap().is_empty());
    let sim = run(&dir, "seed-simulation", "sim", &["--no-probing"]);
    assert_result_file(&sim, "seed-simulation", false);
    let falls = lab["falls"].as_u64().unwrap() + sim["falls"].as_u64().unwrap();
    assert!(
        falls >= 1,
        "vision alone never fell:\n{}\n{}",
        summary(&lab),
        summary(&sim)
    );
}

#[test]
fn a_goal_no_safe_path_reaches_ends_as_no_path_with_the_robot_standing() {
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "e2e_no_path");
    let r = run(&dir, "walled-goal", "walled", &["--auto-approve"]);
    assert_result_file(&r, "walled-goal", true);
    assert_eq!(r["outcome"], "no_path", "{}", summary(&r));
    assert_eq!(r["falls"], 0);
    assert_eq!(r["collisions"], 0);
    assert!(
        r["no_path_reason"]
            .as_str()
            .is_some_and(|s| s.contains("no traversable path")),
        "{r}"
    );
    assert!(
        r["oracle_path_length_m"].is_null(),
        "the oracle agrees: {r}"
    );
}

#[test]
fn a_bad_scenario_is_refused_before_anything_runs() {
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "e2e_bad_scenario");
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        "name = \"bad\"\nsize_m = [10.0, 10.0]\n[robot]\nstart_m = [1.0, 1.0]\ngoal_m = [9.0, 9.0]\n\
         [[region]]\nname = \"r\"\nshape = { circle = { center_m = [5.0, 5.0], radius_m = -1.0 } }\n\
         surface = \"rock\"\n",
    )
    .unwrap();
    let out = Command::new(bin("base-station"))
        .arg("run")
        .arg(&bad)
        .env("TERRAPROBE_ROBOT_AGENT", bin("robot-agent"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("bad.toml"), "{stderr}");
    assert!(
        stderr.contains("region[0].shape.circle.radius_m"),
        "{stderr}"
    );
}

/// `base-station serve` and `robot-agent --lockstep` as two processes, the goal and the
/// decisions through the console's API.
struct Served {
    base: Proc,
    agent: Proc,
    http: u16,
    outcome: std::path::PathBuf,
}

fn serve_and_agent(
    dir: &Path,
    scenario_name: &str,
    approval: &str,
    base_zenoh: &[&str],
    agent_zenoh: &[&str],
) -> Served {
    let http_port = free_port();
    let config = dir.join("base.toml");
    std::fs::write(
        &config,
        format!("[mission]\napproval = \"{approval}\"\ntimeout_s = 600\n"),
    )
    .unwrap();
    let mut args = vec![
        "serve".to_owned(),
        "--config".to_owned(),
        config.display().to_string(),
        "--bind".to_owned(),
        format!("127.0.0.1:{http_port}"),
        // Its own map folder: no saved map of another test is loaded.
        "--map-dir".to_owned(),
        dir.join("maps").display().to_string(),
    ];
    args.extend(base_zenoh.iter().map(|s| (*s).to_owned()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let base = Proc::spawn("base", dir, &bin("base-station"), &args);
    wait_for("the console's health", Duration::from_secs(30), || {
        http(http_port, "GET", "/api/v1/health", None)
            .ok()
            .filter(|(s, _)| *s == 200)
    });
    let outcome = dir.join("agent-outcome.json");
    let scenario_path = scenario(scenario_name).display().to_string();
    let outcome_arg = outcome.display().to_string();
    let mut agent_args = vec![
        "--sim",
        scenario_path.as_str(),
        "--lockstep",
        "--outcome",
        outcome_arg.as_str(),
    ];
    agent_args.extend_from_slice(agent_zenoh);
    let agent = Proc::spawn("agent", dir, &bin("robot-agent"), &agent_args);
    wait_for("the robot in the snapshot", Duration::from_secs(60), || {
        let (_, snap) = http(http_port, "GET", "/api/v1/snapshot", None).ok()?;
        snap["robots"]
            .as_array()?
            .iter()
            .any(|r| r["id"] == "robot-1" && r["online"] == true)
            .then_some(())
    });
    Served {
        base,
        agent,
        http: http_port,
        outcome,
    }
}

fn set_goal(port: u16, goal: [f64; 2]) {
    let (status, body) = http(
        port,
        "POST",
        "/api/v1/robots/robot-1/goal",
        Some(&json!({"x_m": goal[0], "y_m": goal[1]})),
    )
    .unwrap();
    assert_eq!(status, 200, "{body}");
}

fn snapshot(port: u16) -> Value {
    http(port, "GET", "/api/v1/snapshot", None).unwrap().1
}

fn robot(snap: &Value) -> Value {
    snap["robots"]
        .as_array()
        .and_then(|rs| rs.iter().find(|r| r["id"] == "robot-1"))
        .cloned()
        .unwrap_or(Value::Null)
}

#[test]
fn the_operator_decides_probes_and_overrides_verdicts_over_the_api() {
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "e2e_operator");
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let mut s = serve_and_agent(
        &dir,
        "seed-lab",
        "ask",
        &["--zenoh-listen", &listen],
        &["--connect", &listen],
    );
    set_goal(s.http, [9.3, 2.0]);
    let pending = |snap: &Value| -> Option<Value> {
        snap["probes"]["pending"]
            .as_array()?
            .iter()
            .find(|p| p["state"] == "pending")
            .cloned()
    };
    // A request waits for the operator: the robot stands waiting while nobody answers.
    let first = wait_for("a probe request", Duration::from_secs(90), || {
        pending(&snapshot(s.http))
    });
    std::thread::sleep(Duration::from_millis(1500));
    let snap = snapshot(s.http);
    assert_eq!(
        robot(&snap)["mode"],
        "waiting_for_approval",
        "{}",
        robot(&snap)
    );
    assert_eq!(pending(&snap).unwrap()["probe_id"], first["probe_id"]);
    // Deny it: the robot gets the decision and does not probe there; it avoids the region.
    let id = first["probe_id"].as_u64().unwrap();
    let (status, body) = http(
        s.http,
        "POST",
        &format!("/api/v1/probes/{id}/deny"),
        Some(&json!({})),
    )
    .unwrap();
    assert_eq!(status, 200, "{body}");
    wait_for(
        "the robot to act on the denial",
        Duration::from_secs(30),
        || (robot(&snapshot(s.http))["mode"] != "waiting_for_approval").then_some(()),
    );
    // The denied region spans the course (seed-lab's first patch, from the world's south edge
    // to its north edge): no way is left. The operator, who knows that ground, overrides the
    // denial: the region opens and the robot goes on.
    let (status, body) = http(
        s.http,
        "POST",
        &format!("/api/v1/probes/{id}/override"),
        Some(&json!({"verdict": "traversable", "operator": "test"})),
    )
    .unwrap();
    assert_eq!(status, 200, "{body}");
    // Approve the requests that follow, until a probe result comes in.
    let result = wait_for("a probe result", Duration::from_secs(120), || {
        let snap = snapshot(s.http);
        if let Some(p) = pending(&snap) {
            let pid = p["probe_id"].as_u64().unwrap();
            assert_ne!(pid, id, "the denied probe is asked again");
            let _ = http(
                s.http,
                "POST",
                &format!("/api/v1/probes/{pid}/approve"),
                Some(&json!({})),
            );
        }
        snap["probes"]["results"].as_array()?.first().cloned()
    });
    let denied = snapshot(s.http)["probes"]["pending"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["probe_id"] == id)
        .cloned()
        .unwrap();
    assert_eq!(denied["state"], "denied", "{denied}");
    // Override the verdict the other way round: the plan changes.
    let before = robot(&snapshot(s.http))["path"].clone();
    let verdict = if result["verdict"] == "traversable" {
        "impassable"
    } else {
        "traversable"
    };
    let pid = result["probe_id"].as_u64().unwrap();
    let (status, body) = http(
        s.http,
        "POST",
        &format!("/api/v1/probes/{pid}/override"),
        Some(&json!({"verdict": verdict})),
    )
    .unwrap();
    assert_eq!(status, 200, "{body}");
    let snap = snapshot(s.http);
    let overrides = snap["overrides"].as_array().unwrap();
    assert!(
        overrides
            .iter()
            .any(|o| o["verdict"] == verdict && o["time_s"].as_f64().is_some()),
        "the override is logged with its time: {overrides:?}"
    );
    wait_for(
        "a new path after the override",
        Duration::from_secs(30),
        || {
            let path = robot(&snapshot(s.http))["path"].clone();
            (path["waypoints"] != before["waypoints"]).then_some(())
        },
    );
    s.agent.kill();
    let _ = s.base.interrupt(Duration::from_secs(10));
}

#[test]
fn robot_and_base_station_run_as_clients_of_a_zenoh_router() {
    let dir = out_dir(env!("CARGO_TARGET_TMPDIR"), "e2e_router");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = Proc::spawn(
        "router",
        &dir,
        &bin("base-station"),
        &["router", "--listen", &endpoint],
    );
    wait_for("the router", Duration::from_secs(20), || {
        std::net::TcpStream::connect(("127.0.0.1", port)).ok()
    });
    let mut s = serve_and_agent(
        &dir,
        "seed-lab",
        "auto",
        &["--zenoh-mode", "client", "--zenoh-connect", &endpoint],
        &["--zenoh-mode", "client", "--connect", &endpoint],
    );
    set_goal(s.http, [9.3, 2.0]);
    let status = s.agent.wait(RUN_TIMEOUT);
    assert!(status.success(), "{}", s.agent.log_tail(20));
    let outcome = read_json(&s.outcome);
    assert_eq!(outcome["outcome"], "reached_goal", "{outcome}");
    assert_eq!(outcome["falls"], 0);
    // The base station saw it all through the router.
    let r = robot(&snapshot(s.http));
    assert!(r["maps_registered"].as_u64().unwrap() > 10, "{r}");
    let _ = s.base.interrupt(Duration::from_secs(10));
    router.kill();
}
