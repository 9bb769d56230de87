//! Shared helpers for the multi-process tests in `tests/tests/`: finding and starting the real
//! binaries (`base-station`, `robot-agent`), free loopback ports, bounded waits, a small HTTP
//! client for the console's API, and reading result files.
//!
//! The binaries are the workspace's own, built before the tests run (`scripts/test.sh` builds
//! them; by hand: `cargo build -p base-station -p robot-agent`). They are looked up in
//! `$TERRAPROBE_BIN_DIR` when set, else next to the test executable's profile folder
//! (`target/debug/`).
#![allow(clippy::unwrap_used, clippy::expect_used)] // Test support: a failure is a failed test.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// A scenario file of the workspace's `scenarios/` folder, by name.
pub fn scenario(name: &str) -> PathBuf {
    let path = workspace().join("scenarios").join(format!("{name}.toml"));
    assert!(path.exists(), "no scenario {}", path.display());
    path
}

/// The path of one of the workspace's binaries.
pub fn bin(name: &str) -> PathBuf {
    let dir = match std::env::var_os("TERRAPROBE_BIN_DIR") {
        Some(dir) => PathBuf::from(dir),
        None => {
            // target/<profile>/deps/<test executable>
            let exe = std::env::current_exe().expect("the test executable's path");
            exe.parent()
                .and_then(Path::parent)
                .expect("the test executable lies in target/<profile>/deps")
                .to_path_buf()
        }
    };
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: build the binaries first (cargo build -p base-station -p robot-agent; \
         scripts/test.sh does), or point TERRAPROBE_BIN_DIR at them",
        path.display()
    );
    path
}

/// A TCP port on 127.0.0.1 for a listener of the test's processes, free when chosen
/// ([`base_station::mission::free_port`]: below the kernel's ephemeral range, never the same
/// twice in one test binary).
pub fn free_port() -> u16 {
    base_station::mission::free_port().expect("a free port on loopback")
}

/// A fresh, empty folder for one test's files (logs, results, screenshots) under `root`
/// (pass `env!("CARGO_TARGET_TMPDIR")` from an integration test).
pub fn out_dir(root: &str, test: &str) -> PathBuf {
    let dir = Path::new(root).join(test);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("creating the test's output folder");
    dir
}

/// A child process that is killed when dropped, with its output in `<dir>/<name>.log`.
pub struct Proc {
    pub name: String,
    pub log: PathBuf,
    child: Option<Child>,
}

impl Proc {
    pub fn spawn(name: &str, dir: &Path, program: &Path, args: &[&str]) -> Proc {
        Self::spawn_with(name, dir, Command::new(program).args(args))
    }

    pub fn spawn_with(name: &str, dir: &Path, command: &mut Command) -> Proc {
        let log = dir.join(format!("{name}.log"));
        let file = std::fs::File::create(&log).expect("creating a log file");
        let child = command
            .stdin(Stdio::null())
            .stdout(file.try_clone().expect("cloning a file handle"))
            .stderr(file)
            .env(
                "RUST_LOG",
                std::env::var("RUST_LOG").unwrap_or_else(|_| "info,zenoh=warn".into()),
            )
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name} ({command:?}): {e}"));
        Proc {
            name: name.to_owned(),
            log,
            child: Some(child),
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// Waits for the process to exit, at most `timeout`; panics (with its log's tail) if not.
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut().expect("the process was started");
        loop {
            if let Some(status) = child.try_wait().expect("polling a child process") {
                return status;
            }
            if Instant::now() > deadline {
                panic!(
                    "{} did not finish within {timeout:?}; its log ends:\n{}",
                    self.name,
                    self.log_tail(40)
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Whether the process has exited.
    pub fn exited(&mut self) -> bool {
        self.child
            .as_mut()
            .is_none_or(|c| c.try_wait().ok().flatten().is_some())
    }

    /// Sends SIGINT (Ctrl-C) and waits for a clean exit.
    pub fn interrupt(&mut self, timeout: Duration) -> ExitStatus {
        let pid = self.pid();
        let _ = Command::new("kill")
            .args(["-INT", &pid.to_string()])
            .status();
        self.wait(timeout)
    }

    /// SIGKILL, at once.
    pub fn kill(&mut self) {
        if let Some(child) = self.child.as_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// The last `lines` lines of the process's log.
    pub fn log_tail(&self, lines: usize) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let all: Vec<&str> = text.lines().collect();
        all[all.len().saturating_sub(lines)..].join("\n")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Polls `f` every 50 ms until it returns `Some`, at most `timeout`; panics with `what`.
pub fn wait_for<T>(what: &str, timeout: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(
            Instant::now() < deadline,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// One HTTP/1.1 request to `127.0.0.1:port` (a JSON body when given): the status, error
/// statuses included, and the body (JSON when it parses, else a string). Bounded by 10 s.
pub fn http(
    port: u16,
    method: &str,
    path: &str,
    body: Option<&Value>,
) -> std::io::Result<(u16, Value)> {
    let request = ureq::http::Request::builder()
        .method(method)
        .uri(format!("http://127.0.0.1:{port}{path}"))
        .header("content-type", "application/json")
        .body(body.map(Value::to_string).unwrap_or_default())
        .map_err(std::io::Error::other)?;
    let agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .proxy(None)
        .timeout_global(Some(Duration::from_secs(10)))
        .build()
        .new_agent();
    let mut response = agent.run(request).map_err(std::io::Error::other)?;
    let bytes = response
        .body_mut()
        .with_config()
        .limit(64 << 20)
        .read_to_vec()
        .map_err(std::io::Error::other)?;
    let text = String::from_utf8_lossy(&bytes).into_owned();
    let value = serde_json::from_str(&text).unwrap_or(Value::String(text));
    Ok((response.status().as_u16(), value))
}

/// Reads a JSON file.
pub fn read_json(path: &Path) -> Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}

/// A base-station configuration for seed-lab (10 x 4 m from the origin, probes approved
/// automatically, the map saved into `dir/maps`), plus `extra` TOML; returns its path.
pub fn seed_lab_base_config(dir: &Path, snapshot_interval_s: f64, extra: &str) -> PathBuf {
    let path = dir.join("base.toml");
    std::fs::write(
        &path,
        format!(
            "[mission]\napproval = \"auto\"\n\n[map]\norigin_m = [0.0, 0.0]\nsize_m = [10.0, 4.0]\n\n\
             [persist]\ndir = {:?}\nsnapshot_interval_s = {snapshot_interval_s:?}\n{extra}",
            dir.join("maps").display().to_string()
        ),
    )
    .expect("writing base.toml");
    path
}

/// `base-station serve --config CONFIG --bind 127.0.0.1:HTTP_PORT ARGS...`, once its console
/// answers.
pub fn serve(dir: &Path, name: &str, config: &Path, http_port: u16, args: &[&str]) -> Proc {
    let config = config.display().to_string();
    let bind = format!("127.0.0.1:{http_port}");
    let mut all = vec![
        "serve",
        "--config",
        config.as_str(),
        "--bind",
        bind.as_str(),
    ];
    all.extend_from_slice(args);
    let mut base = Proc::spawn(name, dir, &bin("base-station"), &all);
    wait_for("the console's health", Duration::from_secs(30), || {
        assert!(
            !base.exited(),
            "the base station exited; its log ends:\n{}",
            base.log_tail(20)
        );
        http(http_port, "GET", "/api/v1/health", None)
            .ok()
            .filter(|(s, _)| *s == 200)
    });
    base
}

/// `robot-1` as the console's snapshot shows it.
pub fn robot(http_port: u16) -> Option<Value> {
    let (_, snap) = http(http_port, "GET", "/api/v1/snapshot", None).ok()?;
    snap["robots"]
        .as_array()?
        .iter()
        .find(|r| r["id"] == "robot-1")
        .cloned()
}

/// Waits until `robot-1` is online at the base station.
pub fn wait_online(http_port: u16) -> Value {
    wait_for("robot-1 online", Duration::from_secs(60), || {
        robot(http_port).filter(|r| r["online"] == true)
    })
}

/// Sets `robot-1`'s goal through the console's API.
pub fn set_goal(http_port: u16, goal: [f64; 2]) {
    let (status, body) = http(
        http_port,
        "POST",
        "/api/v1/robots/robot-1/goal",
        Some(&serde_json::json!({"x_m": goal[0], "y_m": goal[1], "tolerance_m": 0.3})),
    )
    .expect("posting the goal");
    assert_eq!(status, 200, "{body}");
}

/// `robot-agent --sim scenarios/seed-lab.toml --outcome DIR/NAME-outcome.json ARGS...`; returns
/// the process and the outcome file's path.
pub fn seed_lab_agent(dir: &Path, name: &str, args: &[&str]) -> (Proc, PathBuf) {
    sim_agent(&scenario("seed-lab"), dir, name, args)
}

/// The known-safe route of the fault, security and soak tests: `tests/fixtures/open-route.toml`,
/// seed-lab's world (so [`seed_lab_base_config`] fits it) with nothing but firm, level soil. A
/// test that measures a fault drives the robot here, so that it fails for its fault only, never
/// because the autonomy took a wrong turn over questionable ground.
pub fn route_agent(dir: &Path, name: &str, args: &[&str]) -> (Proc, PathBuf) {
    let route = workspace().join("tests/fixtures/open-route.toml");
    sim_agent(&route, dir, name, args)
}

/// A simulated robot agent on `scenario`, writing its outcome to `<dir>/<name>-outcome.json`.
fn sim_agent(scenario: &Path, dir: &Path, name: &str, args: &[&str]) -> (Proc, PathBuf) {
    let outcome = dir.join(format!("{name}-outcome.json"));
    let (sim, out) = (
        scenario.display().to_string(),
        outcome.display().to_string(),
    );
    let mut all = vec!["--sim", sim.as_str(), "--outcome", out.as_str()];
    all.extend_from_slice(args);
    (Proc::spawn(name, dir, &bin("robot-agent"), &all), outcome)
}
