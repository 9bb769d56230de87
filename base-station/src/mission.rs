//! Simulated missions end to end: the base station in this process, a simulated robot agent as a
//! separate process (`robot-agent --sim`), connected over local Zenoh. Behind `base-station demo`
//! (real time, with the console), `run` (one headless run in lockstep, writing the result file of
//! the scenario format) and `suite` (every scenario of a folder, with and without probing).
//!
//! The base station never reads the simulated world: it takes from the scenario file only what an
//! operator would know (the world's extent, for the global map, and the goal, to set it).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use protocol::RobotId;
use serde::{Deserialize, Serialize};
use sim::scenario::Scenario;
use tokio::sync::watch;

use crate::config::{BaseConfig, PolicyMode};
use crate::hub::Hub;
use crate::record::Recorder;
use crate::state::Station;
use crate::{api, net};

/// The robot id of the simulated robot.
pub const ROBOT_ID: &str = "robot-1";
/// The global map extends this far beyond the scenario's world on every side.
pub const WORLD_MARGIN_M: f64 = 3.0;
/// The scenario that `base-station demo` runs when given none: the seed simulation.
pub const BUILT_IN_SCENARIO: &str = include_str!("../../scenarios/seed-simulation.toml");

/// The mission was stopped by Ctrl-C or SIGTERM before its end.
#[derive(Debug, thiserror::Error)]
#[error("interrupted before the run's end")]
pub struct Interrupted;

/// How one simulated mission runs.
#[derive(Clone, Debug)]
pub struct MissionOptions {
    pub scenario: PathBuf,
    pub config: BaseConfig,
    pub auto_approve: bool,
    pub no_probing: bool,
    pub seed: Option<u64>,
    /// Lockstep (deterministic, as fast as the computation allows) or real time.
    pub lockstep: bool,
    /// Simulated seconds per wall second in real time.
    pub realtime_factor: f64,
    /// Serve the console on this address during the run.
    pub console: Option<SocketAddr>,
    /// Listen for Zenoh on this endpoint (default: a free loopback port).
    pub zenoh_listen: Option<String>,
    pub record: Option<PathBuf>,
    /// The `robot-agent` binary.
    pub agent: PathBuf,
    /// Where the agent's log and outcome go.
    pub work_dir: PathBuf,
    /// Keep serving the console after the run ends, until Ctrl-C (the demo).
    pub linger: bool,
    /// Save the global map into the configuration's `persist.dir` at the end.
    pub save_map: bool,
    /// Replaces the approval policy (a sweep's scenario that must be run with probes denied).
    pub approval: Option<PolicyMode>,
    /// More arguments for the simulated agent (a sweep's perturbations: `--rate-scale 0.8`).
    pub agent_args: Vec<String>,
}

/// The result file of `../shared/scenario-format.md`, with extra fields.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunResult {
    pub scenario: String,
    pub outcome: String,
    pub probing: bool,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub path_length_m: f64,
    pub probes: Vec<ProbeEntry>,
    pub falls: u32,
    pub collisions: u32,
    // Extras.
    pub seed: u64,
    pub reason: String,
    pub probes_denied: u32,
    /// Simulated seconds per wall second.
    pub speedup: f64,
    pub maps_published: u64,
    pub map_bytes_sent: u64,
    /// Bytes per simulated second the robot sent (all topics).
    pub bytes_per_s: f64,
    /// The last "no path" the base station reported, if it did.
    pub no_path_reason: Option<String>,
    /// The shortest safe path on the simulator's oracle grid (None: none exists).
    pub oracle_path_length_m: Option<f64>,
    /// The shortest path over ground that is safe and that a probe could show safe (None: a
    /// robot that probes before it steps has no way to the goal).
    #[serde(default)]
    pub oracle_verifiable_path_length_m: Option<f64>,
    /// The robot's last state and reason (for example "stuck: no progress ...").
    #[serde(default)]
    pub robot_state: Option<String>,
    /// Commands the robot's safety shield replaced by a stop, and probe spots no safe pose
    /// reached.
    #[serde(default)]
    pub shield_stops: u64,
    #[serde(default)]
    pub probes_unreachable: u32,
    /// The global map saved at the end (`.npz`), if it was.
    #[serde(default)]
    pub map_file: Option<PathBuf>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ProbeEntry {
    pub x_m: f64,
    pub y_m: f64,
    pub force_n: f64,
    pub collapsibility: f64,
}

/// What the agent writes with `--outcome` (robot-agent/src/runner.rs, `SimOutcome`).
#[derive(Deserialize)]
struct AgentOutcome {
    scenario: String,
    seed: u64,
    outcome: String,
    reason: String,
    probing: bool,
    sim_time_s: f64,
    path_length_m: f64,
    probes: Vec<ProbeEntry>,
    probes_denied: u32,
    falls: u32,
    collisions: u32,
    maps_published: u64,
    map_bytes_sent: u64,
    bytes_sent: u64,
    #[serde(default)]
    final_state: Option<String>,
    #[serde(default)]
    shield_stops: u64,
    #[serde(default)]
    probes_unreachable: u32,
}

/// Loads and checks a scenario file (the contract's errors, before anything runs).
pub fn load_scenario(path: &Path) -> anyhow::Result<Scenario> {
    Ok(Scenario::load(path)?)
}

/// The base station's configuration for a scenario: the global map covers the world and a
/// margin (or the mission's surroundings, [`mission_window`]), approvals as asked, the terrain
/// limits capped by the scenario's robot.
pub fn config_for(
    mut config: BaseConfig,
    scenario: &Scenario,
    auto_approve: bool,
) -> anyhow::Result<BaseConfig> {
    let window = mission_window(
        scenario.size_m,
        [scenario.robot.start_m, scenario.robot.goal_m],
        config.map.resolution_m,
    )
    .with_context(|| format!("scenario {}", scenario.name))?;
    if window.cropped {
        tracing::warn!(
            scenario = %scenario.name,
            "the world ({:.0} x {:.0} m) is larger than the global map holds at {} m: it covers \
             the {:.0} x {:.0} m from ({:.0}, {:.0}) around the start and the goal",
            scenario.size_m[0],
            scenario.size_m[1],
            config.map.resolution_m,
            window.size_m[0],
            window.size_m[1],
            window.origin_m[0],
            window.origin_m[1],
        );
    }
    config.map.origin_m = window.origin_m;
    config.map.size_m = window.size_m;
    if auto_approve {
        config.mission.approval = PolicyMode::Auto;
    }
    // The scenario's robot may stand less than the default one: the global map judges probed
    // ground by its limits, as the agent does.
    let body = sim::body_limits(scenario);
    for change in config
        .terrain
        .cap_to_body(body.max_slope_deg, body.min_support_force_n)
    {
        tracing::info!(scenario = %scenario.name, "the robot's body tightens the terrain limits: {change}");
    }
    Ok(config)
}

/// The global map's extent for a scenario run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapWindow {
    pub origin_m: [f64; 2],
    pub size_m: [f64; 2],
    /// Less than the world and its margin.
    pub cropped: bool,
}

/// The global map's extent for a world of `world_m` and a mission between `points`: the whole
/// world with [`WORLD_MARGIN_M`] around it when that fits
/// [`MAX_MAP_CELLS`](crate::config::MAX_MAP_CELLS) at `resolution_m` (the contract allows worlds
/// of 500 x 500 m, 100 million cells at 0.05 m); else the box of the points grown equally on
/// every side as far as the cells allow (room for detours: 87 m around a 40 m mission, 64 m
/// around one of 180 m), on the world's lattice, clipped to the world and its margin. The resolution stays:
/// the robot's local maps come at it, and a map of another is refused. An error when the points
/// themselves lie too far apart for the cells.
pub fn mission_window(
    world_m: [f64; 2],
    points: [[f64; 2]; 2],
    resolution_m: f64,
) -> anyhow::Result<MapWindow> {
    let cap = crate::config::MAX_MAP_CELLS;
    let res = resolution_m;
    let whole = [
        world_m[0] + 2.0 * WORLD_MARGIN_M,
        world_m[1] + 2.0 * WORLD_MARGIN_M,
    ];
    let cells = |size: [f64; 2]| (size[0] / res).ceil() * (size[1] / res).ceil();
    if cells(whole) <= cap {
        return Ok(MapWindow {
            origin_m: [-WORLD_MARGIN_M; 2],
            size_m: whole,
            cropped: false,
        });
    }
    let lo = [
        points[0][0].min(points[1][0]),
        points[0][1].min(points[1][1]),
    ];
    let hi = [
        points[0][0].max(points[1][0]),
        points[0][1].max(points[1][1]),
    ];
    let (bw, bh) = (hi[0] - lo[0], hi[1] - lo[1]);
    // A cell of room on every side at the least.
    if cells([bw + 4.0 * res, bh + 4.0 * res]) > cap {
        bail!(
            "its start and goal lie {bw:.0} x {bh:.0} m apart; the global map holds at most {:.0} \
             million cells ({:.0} x {:.0} m at the local maps' {res} m), so this mission cannot \
             be mapped: set a nearer goal",
            cap / 1e6,
            cap.sqrt() * res,
            cap.sqrt() * res,
        );
    }
    // (bw + 2g)(bh + 2g) = cap res^2, less a cell each way for rounding.
    let area = cap * res * res;
    let g = ((-(bw + bh) + ((bw + bh).powi(2) - 4.0 * (bw * bh - area)).max(0.0).sqrt()) / 4.0
        - res)
        .max(res);
    // On the lattice of the world's origin, as the local maps' cells are.
    let down = |v: f64| (v / res).floor() * res;
    let up = |v: f64| (v / res).ceil() * res;
    let x0 = down(lo[0] - g).max(-WORLD_MARGIN_M);
    let y0 = down(lo[1] - g).max(-WORLD_MARGIN_M);
    let x1 = up(hi[0] + g).min(world_m[0] + WORLD_MARGIN_M);
    let y1 = up(hi[1] + g).min(world_m[1] + WORLD_MARGIN_M);
    Ok(MapWindow {
        origin_m: [x0, y0],
        size_m: [x1 - x0, y1 - y0],
        cropped: true,
    })
}

/// The `robot-agent` binary: `$TERRAPROBE_ROBOT_AGENT`, else beside this executable, else on
/// the `PATH`.
pub fn find_agent() -> anyhow::Result<PathBuf> {
    if let Some(path) = std::env::var_os("TERRAPROBE_ROBOT_AGENT") {
        return Ok(PathBuf::from(path));
    }
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
    {
        let beside = dir.join("robot-agent");
        if beside.exists() {
            return Ok(beside);
        }
    }
    if let Some(paths) = std::env::var_os("PATH") {
        for dir in std::env::split_paths(&paths) {
            let candidate = dir.join("robot-agent");
            if candidate.exists() {
                return Ok(candidate);
            }
        }
    }
    bail!(
        "cannot find the robot-agent binary (looked beside base-station and on PATH); build it \
         with `cargo build --release -p robot-agent` or set TERRAPROBE_ROBOT_AGENT"
    )
}

/// A TCP port on 127.0.0.1 for a listener of ours, free when chosen: below the kernel's
/// ephemeral range (so no outgoing connection takes it before the listener binds it), never the
/// same twice in one process. Where there is no room below that range, one the kernel picks.
pub fn free_port() -> anyhow::Result<u16> {
    use std::sync::atomic::{AtomicU32, Ordering};
    // The ports handed out so far by this process, counted on from a start that depends on
    // the process id (so that two processes picking at once start far apart).
    static NEXT: AtomicU32 = AtomicU32::new(0);
    // Below the kernel's ephemeral range, which bind(0) and every outgoing connection draw
    // from: a port chosen there can be taken by any connection before our listener binds it.
    let ephemeral_low = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|t| t.split_whitespace().next()?.parse::<u32>().ok())
        .unwrap_or(32768);
    let (low, high) = (10_000u32, ephemeral_low.min(65_536));
    if high > low + 1000 {
        let span = high - low;
        let start = std::process::id().wrapping_mul(7919) % span;
        for _ in 0..span {
            let port = low + (start + NEXT.fetch_add(1, Ordering::Relaxed)) % span;
            if std::net::TcpListener::bind(("127.0.0.1", port as u16)).is_ok() {
                return Ok(port as u16);
            }
        }
    }
    Ok(std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("finding a free port")?
        .port())
}

/// Which oracle grid of the simulator to plan on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Oracle {
    /// Where a foot is safe.
    Safe,
    /// Where a foot is safe and a probe could show it (see
    /// `sim::GroundTruth::foot_is_verifiably_safe`).
    Verifiable,
}

/// The length of the shortest safe path on the simulator's oracle grid, if there is one.
pub fn oracle_path_length(scenario: &Scenario, seed: Option<u64>) -> Option<f64> {
    oracle_path_length_on(scenario, seed, Oracle::Safe)
}

/// [`oracle_path_length`] on either oracle grid.
pub fn oracle_path_length_on(
    scenario: &Scenario,
    seed: Option<u64>,
    oracle: Oracle,
) -> Option<f64> {
    use terrain::grid_map::Index;
    use terrain::planner::{Planner, PlannerConfig, PreparedGrid, TraversabilityGrid};
    const RES_M: f64 = 0.1;
    let sim = sim::Simulator::with_options(
        scenario.clone(),
        seed,
        sim::SimOptions {
            render_camera: false,
            ..Default::default()
        },
    );
    let truth = sim.ground_truth();
    let (width, height, values) = match oracle {
        Oracle::Safe => truth.oracle_traversability(RES_M),
        Oracle::Verifiable => truth.verifiable_oracle_traversability(RES_M),
    };
    let grid = TraversabilityGrid {
        width,
        height,
        resolution_m: RES_M,
        values: &values,
    };
    // The oracle grid is already eroded by the half-width the robot needs.
    let config = PlannerConfig {
        inflation_radius_m: 0.0,
        ..PlannerConfig::default()
    };
    let prepared = PreparedGrid::new(&grid, &config).ok()?;
    let cell = |p: [f64; 2]| {
        let (x, y) = ((p[0] / RES_M).floor(), (p[1] / RES_M).floor());
        (x >= 0.0 && y >= 0.0 && (x as usize) < width && (y as usize) < height)
            .then(|| Index::new(x as usize, y as usize))
    };
    let (start, goal) = (cell(scenario.robot.start_m)?, cell(scenario.robot.goal_m)?);
    // Reaching the goal is coming within its tolerance: a goal the body cannot take (beside a
    // boulder) is reached at the nearest cell it can, as the base station's planner does (with
    // a cell to spare: these cells are coarser).
    let reach_cells = ((scenario.robot.goal_tolerance_m - RES_M).max(0.0) / RES_M + 1e-6) as i64;
    let goal = crate::planning::takeable_goal(&prepared, goal, reach_cells);
    Planner::new()
        .plan(&prepared, start, goal)
        .ok()
        .map(|p| p.length_m)
}

/// Runs one simulated mission to its end and returns its result.
pub async fn run_mission(options: &MissionOptions) -> anyhow::Result<RunResult> {
    let scenario = load_scenario(&options.scenario)?;
    let mut config = config_for(options.config.clone(), &scenario, options.auto_approve)?;
    if let Some(approval) = options.approval {
        config.mission.approval = approval;
    }
    if let Some(addr) = options.console {
        api::check_access(addr, config.http.token.as_deref())?;
    }
    let robot = RobotId::new(ROBOT_ID)?;
    let endpoint = match &options.zenoh_listen {
        Some(e) => e.clone(),
        None => format!("tcp/127.0.0.1:{}", free_port()?),
    };
    let mut zenoh = config.zenoh.clone();
    zenoh.mode = "peer".into();
    zenoh.listen = vec![endpoint.clone()];
    zenoh.connect.clear();
    zenoh.multicast_scouting = false;
    let (policy, timeout_s) = (config.mission.approval, config.mission.timeout_s);
    let token = config.http.token.clone();
    let recorder = match &options.record {
        Some(path) => Some(
            Recorder::create(path)
                .with_context(|| format!("creating the recording {}", path.display()))?,
        ),
        None => None,
    };
    let mut station = Station::new(config)?;
    // The field's boundary: no path leads off the simulated world.
    station.keep_within([0.0, 0.0], scenario.size_m);
    let (hub, to_robots) = Hub::new(station, recorder);
    let session = net::open(&zenoh).await?;
    let (stop_tx, stop_rx) = watch::channel(false);
    let stopped = |mut rx: watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let net_task = tokio::spawn(net::run(
        session,
        hub.clone(),
        to_robots,
        stopped(stop_rx.clone()),
    ));
    let api_task = match options.console {
        Some(addr) => {
            let listener = tokio::net::TcpListener::bind(addr)
                .await
                .with_context(|| format!("binding the console to {addr}"))?;
            println!("console: http://{addr}/");
            Some(tokio::spawn(api::run(
                listener,
                hub.clone(),
                token,
                stopped(stop_rx.clone()),
            )))
        }
        None => None,
    };
    if policy == PolicyMode::Ask && options.console.is_none() && options.approval.is_none() {
        tracing::warn!(
            timeout_s,
            "probe approvals are set to ask, and no console is served: each probe request will \
             be denied after the timeout (pass --auto-approve, or serve the console with --bind)"
        );
    }

    std::fs::create_dir_all(&options.work_dir)
        .with_context(|| format!("creating {}", options.work_dir.display()))?;
    let outcome_path = options.work_dir.join("agent-outcome.json");
    let _ = std::fs::remove_file(&outcome_path);
    let log_path = options.work_dir.join("robot-agent.log");
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("creating {}", log_path.display()))?;
    let mut command = tokio::process::Command::new(&options.agent);
    command
        .arg("--sim")
        .arg(&options.scenario)
        .args(["--robot-id", ROBOT_ID, "--connect", &endpoint])
        .arg("--outcome")
        .arg(&outcome_path)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .kill_on_drop(true);
    if options.lockstep {
        command.arg("--lockstep");
    } else {
        command
            .arg("--realtime-factor")
            .arg(options.realtime_factor.to_string());
    }
    if options.linger {
        // A demo: "no path" holds the robot until the operator sets another goal; it never
        // ends the run.
        command.arg("--hold-on-no-path");
    }
    if options.no_probing {
        command.arg("--no-probing");
    }
    if let Some(seed) = options.seed {
        command.arg("--seed").arg(seed.to_string());
    }
    command.args(&options.agent_args);
    let wall_start = Instant::now();
    let mut child = command
        .spawn()
        .with_context(|| format!("starting {}", options.agent.display()))?;
    tracing::info!(
        scenario = %scenario.name,
        agent = %options.agent.display(),
        log = %log_path.display(),
        "simulated robot started"
    );

    let result = drive(&hub, &robot, &scenario, &mut child).await;
    let status = match result {
        Ok(status) => status,
        Err(e) => {
            let _ = child.kill().await;
            if e.downcast_ref::<Interrupted>().is_some() {
                // Ctrl-C or SIGTERM before the run's end: the usual way to leave a demo. The
                // map is saved as on any shutdown.
                if options.save_map {
                    let saver = hub.clone();
                    if let Ok(Ok(saved)) =
                        tokio::task::spawn_blocking(move || saver.save_map()).await
                    {
                        println!("global map saved: {}", saved.npz.display());
                    }
                }
                let _ = stop_tx.send(true);
                hub.finish();
                return Err(e);
            }
            let _ = stop_tx.send(true);
            return Err(e.context(format!("the robot agent's log: {}", log_path.display())));
        }
    };
    if !status.success() {
        let _ = stop_tx.send(true);
        bail!(
            "the robot agent failed ({status}); its log ({}) ends:\n{}",
            log_path.display(),
            tail(&log_path, 15)
        );
    }
    let text = std::fs::read_to_string(&outcome_path)
        .with_context(|| format!("reading the agent's outcome {}", outcome_path.display()))?;
    let agent: AgentOutcome = serde_json::from_str(&text)
        .with_context(|| format!("parsing the agent's outcome {}", outcome_path.display()))?;
    let wall_time_s = wall_start.elapsed().as_secs_f64();
    let no_path_reason = hub.station().robot(&robot).and_then(|r| r.no_path.clone());
    let result = RunResult {
        scenario: agent.scenario,
        outcome: agent.outcome,
        probing: agent.probing,
        sim_time_s: agent.sim_time_s,
        wall_time_s,
        path_length_m: agent.path_length_m,
        probes: agent.probes,
        falls: agent.falls,
        collisions: agent.collisions,
        seed: agent.seed,
        reason: agent.reason,
        probes_denied: agent.probes_denied,
        speedup: agent.sim_time_s / wall_time_s.max(1e-9),
        maps_published: agent.maps_published,
        map_bytes_sent: agent.map_bytes_sent,
        bytes_per_s: agent.bytes_sent as f64 / agent.sim_time_s.max(1e-9),
        no_path_reason,
        oracle_path_length_m: oracle_path_length(&scenario, options.seed),
        oracle_verifiable_path_length_m: oracle_path_length_on(
            &scenario,
            options.seed,
            Oracle::Verifiable,
        ),
        robot_state: agent.final_state,
        shield_stops: agent.shield_stops,
        probes_unreachable: agent.probes_unreachable,
        map_file: None,
    };
    let mut result = result;
    if options.linger {
        println!(
            "run over: {} ({}); the console stays up, Ctrl-C to quit",
            result.outcome, result.reason
        );
        crate::shutdown_signal().await;
    }
    if options.save_map {
        let saver = hub.clone();
        match tokio::task::spawn_blocking(move || saver.save_map()).await? {
            Ok(saved) => result.map_file = Some(saved.npz),
            Err(e) => tracing::warn!("saving the global map: {e:#}"),
        }
    }
    let _ = stop_tx.send(true);
    if let Ok(Err(e)) = net_task.await {
        tracing::warn!("zenoh adapter: {e:#}");
    }
    if let Some(task) = api_task
        && let Ok(Err(e)) = task.await
    {
        tracing::warn!("console: {e:#}");
    }
    hub.finish();
    Ok(result)
}

/// Waits for the robot, sets its goal, and waits for the agent to end its run.
async fn drive(
    hub: &Arc<Hub>,
    robot: &RobotId,
    scenario: &Scenario,
    child: &mut tokio::process::Child,
) -> anyhow::Result<std::process::ExitStatus> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        // Its first pose: the robot's session is up and its subscribers are declared.
        if hub.station().robot(robot).is_some_and(|r| r.pose.is_some()) {
            break;
        }
        if let Some(status) = child.try_wait()? {
            bail!("the robot agent exited ({status}) before it reached the base station");
        }
        if Instant::now() > deadline {
            bail!("the simulated robot did not reach the base station within 60 s");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let [gx, gy] = scenario.robot.goal_m;
    let tolerance = scenario.robot.goal_tolerance_m;
    hub.apply(|s| s.set_goal(robot, gx, gy, tolerance))
        .context("setting the goal")?;
    // The agent ends on its own at the run's outcome (the scenario's time limit bounds it in
    // simulated time); Ctrl-C ends it early.
    tokio::select! {
        status = child.wait() => Ok(status?),
        _ = crate::shutdown_signal() => {
            let _ = child.kill().await;
            Err(Interrupted.into())
        }
    }
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_world_too_large_to_map_whole_is_mapped_around_its_mission() {
        let max = crate::config::MAX_MAP_CELLS;
        let cells = |w: &MapWindow| (w.size_m[0] / 0.05).round() * (w.size_m[1] / 0.05).round();
        // A world that fits: all of it, with the margin.
        let w = mission_window([80.0, 80.0], [[2.0, 2.0], [70.0, 70.0]], 0.05).unwrap();
        assert_eq!(
            w,
            MapWindow {
                origin_m: [-3.0, -3.0],
                size_m: [86.0, 86.0],
                cropped: false
            }
        );
        // 500 x 500 m: a window around start and goal, within the cells, on the lattice.
        let points = [[250.0, 250.0], [290.0, 262.0]];
        let w = mission_window([500.0, 500.0], points, 0.05).unwrap();
        assert!(w.cropped && cells(&w) <= max, "{w:?}");
        for p in points {
            for (k, v) in p.iter().enumerate() {
                let room = (v - w.origin_m[k]).min(w.origin_m[k] + w.size_m[k] - v);
                assert!(room >= 80.0, "{room} m of room along {k}: {w:?}");
            }
        }
        assert!(
            w.size_m[0] > 150.0 && w.size_m[1] > 150.0,
            "as much as fits: {w:?}"
        );
        for v in [w.origin_m[0], w.origin_m[1], w.size_m[0], w.size_m[1]] {
            assert!(
                ((v / 0.05).round() * 0.05 - v).abs() < 1e-9,
                "{v} off the lattice"
            );
        }
        // Start and goal 180 m apart along x: less room, still at 0.05 m, still both inside.
        let points = [[100.0, 250.0], [280.0, 251.0]];
        let w = mission_window([500.0, 500.0], points, 0.05).unwrap();
        assert!(w.cropped && cells(&w) <= max, "{w:?}");
        assert!(
            w.origin_m[0] < 40.0 && w.origin_m[0] + w.size_m[0] > 340.0,
            "{w:?}"
        );
        // At opposite corners: too far apart to map at the local maps' resolution; refused.
        let e = mission_window([500.0, 500.0], [[5.0, 5.0], [495.0, 495.0]], 0.05).unwrap_err();
        assert!(e.to_string().contains("cannot be mapped"), "{e}");
    }
}
