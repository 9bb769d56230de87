//! The `base-station` binary.
//!
//! ```text
//! base-station demo [SCENARIO]                 # console + a simulated robot, real time
//! base-station serve [--config FILE]           # console and global map alone, for a real robot
//! base-station run SCENARIO --result OUT.json  # one headless run in lockstep
//! base-station suite DIR --seeds 1..20         # every scenario of DIR over many seeds, judged
//! base-station plan MAP.npz --start X,Y --goal X,Y   # plan on a saved map
//! base-station router                          # a bare Zenoh router
//! ```

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use base_station::config::BaseConfig;
use base_station::hub::Hub;
use base_station::record::Recorder;
use base_station::state::Station;
use base_station::{api, mission, net};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "base-station",
    version,
    about = "terraprobe base station: global map, planning and the operator console"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the system on a simulated scenario (default: the built-in seed simulation): the
    /// console on http://127.0.0.1:8080 and a simulated robot agent as a separate process,
    /// connected over local Zenoh, in real time. Ctrl-C quits.
    Demo(DemoArgs),
    /// Listen to the robots over Zenoh, fuse their maps, plan, and serve the console.
    Serve(ServeArgs),
    /// One headless run of a scenario, both processes over local Zenoh, in lockstep (as fast as
    /// the computation allows, deterministic); writes the result file.
    Run(RunArgs),
    /// Run every scenario (*.toml) of a folder, with and without probing, over the given seeds
    /// (optionally perturbed), judge each run against what the scenario should end as, print a
    /// table and write a JSON summary; fails when a run with probing falls or collides.
    Suite(SuiteArgs),
    /// A Zenoh router alone: robots and base stations on different machines connect to it as
    /// clients (`--zenoh-mode client`) when they cannot reach each other directly.
    Router(RouterArgs),
    /// Plan on a saved global map (global_map.npz) with the base station's planner and cost;
    /// prints the path and its cost as JSON (exit status 2 when no path exists).
    Plan(PlanArgs),
}

#[derive(clap::Args)]
struct PlanArgs {
    /// The saved map (`global_map.npz`, as the base station writes it).
    map: PathBuf,
    /// Start position in world metres, X,Y.
    #[arg(long, value_name = "X,Y", value_parser = parse_xy, allow_hyphen_values = true)]
    start: [f64; 2],
    /// Goal position in world metres, X,Y.
    #[arg(long, value_name = "X,Y", value_parser = parse_xy, allow_hyphen_values = true)]
    goal: [f64; 2],
    /// Footprint inflation radius in metres (default: the planner settings saved with the map,
    /// else the configuration's).
    #[arg(long, value_name = "M")]
    inflation_radius: Option<f64>,
    /// How near the goal the path may end when the footprint cannot take the goal itself
    /// (metres; the scenario format's default).
    #[arg(long, value_name = "M", default_value_t = 0.3)]
    goal_tolerance: f64,
    /// `astar` or `dijkstra` (default: as saved with the map).
    #[arg(long, value_name = "ALGORITHM")]
    algorithm: Option<String>,
    /// A configuration file whose [terrain.planner] and [map] settings replace the saved ones.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write the JSON here instead of printing it.
    #[arg(long, value_name = "OUT.json")]
    out: Option<PathBuf>,
}

/// `--seeds`: one value that stands for many seeds (clap would take a `Vec` for repeated
/// flags).
#[derive(Clone, Debug)]
struct SeedList(Vec<u64>);

fn parse_seed_list(text: &str) -> Result<SeedList, String> {
    base_station::sweep::parse_seeds(text).map(SeedList)
}

fn parse_xy(text: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y] = parts.as_slice() else {
        return Err(format!("expected X,Y in metres, got {text:?}"));
    };
    let number = |v: &str| {
        v.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{v:?} is not a finite number"))
    };
    Ok([number(x)?, number(y)?])
}

#[derive(clap::Args)]
struct RouterArgs {
    /// Endpoints to listen on (repeatable).
    #[arg(long, value_name = "ENDPOINT", default_values_t = ["tcp/0.0.0.0:7447".to_owned()])]
    listen: Vec<String>,
}

#[derive(clap::Args, Clone)]
struct MissionArgs {
    /// The base station's configuration file (as for `serve`); the global map is sized to the
    /// scenario's world.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Approve every probe request at once (default: the configuration's policy, which asks the
    /// operator and denies when no answer comes within its timeout).
    #[arg(long)]
    auto_approve: bool,
    /// Vision only: the robot treats semantic scores as final and never probes (the baseline).
    #[arg(long)]
    no_probing: bool,
    /// Seed for the simulation's random draws (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// The robot-agent binary (default: beside this one, else on PATH; or
    /// TERRAPROBE_ROBOT_AGENT).
    #[arg(long, value_name = "PATH")]
    agent: Option<PathBuf>,
    /// Record the map layers, poses, paths, probes and forces to this Rerun file.
    #[arg(long, value_name = "FILE.rrd")]
    record: Option<PathBuf>,
}

#[derive(clap::Args)]
struct DemoArgs {
    /// The scenario file (default: the built-in seed simulation).
    scenario: Option<PathBuf>,
    #[command(flatten)]
    mission: MissionArgs,
    /// Where the console listens.
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: SocketAddr,
    /// The Zenoh endpoint the base station listens on (a real robot could join it too).
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    zenoh_listen: String,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    realtime_factor: f64,
    /// The console's access token (needed when --bind is not a loopback address).
    #[arg(long)]
    token: Option<String>,
    /// Ask the operator before each probe (approve or deny in the console's probe queue; no
    /// answer within the timeout is a denial). Default for the demo: approve automatically, so
    /// that it runs unattended; the console's policy switch changes it at any time.
    #[arg(long, conflicts_with = "auto_approve")]
    ask: bool,
}

#[derive(clap::Args)]
struct RunArgs {
    /// The scenario file.
    scenario: PathBuf,
    /// Where to write the result (JSON, ../shared/scenario-format.md); default: print it.
    #[arg(long, value_name = "OUT.json")]
    result: Option<PathBuf>,
    #[command(flatten)]
    mission: MissionArgs,
    /// Serve the console during the run (so that an operator can answer probe requests).
    #[arg(long)]
    bind: Option<SocketAddr>,
    /// Where the robot agent's log goes (default: a folder beside the result, or a temporary
    /// one).
    #[arg(long)]
    work_dir: Option<PathBuf>,
}

#[derive(clap::Args)]
struct SuiteArgs {
    /// The folder of scenario files; its `expected.toml`, if any, says what each should end as
    /// (without it, or for a file it does not name: `reached_goal` where the simulator's
    /// verifiable oracle has a path, `no_path` where it has none).
    dir: PathBuf,
    /// Where the results, the logs and summary.json go.
    #[arg(long, default_value = "suite-results")]
    out: PathBuf,
    /// Only with probing (default: each scenario with and without; the runs without probing are
    /// the vision-only baseline and never fail the suite).
    #[arg(long)]
    probing_only: bool,
    /// The seeds to run each scenario with: `7`, `1..20` (inclusive), `1,3,5` (default: each
    /// file's own seed).
    #[arg(long, value_name = "SEEDS", value_parser = parse_seed_list)]
    seeds: Option<SeedList>,
    /// How many runs go at once (each is a base station and an agent process pair).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Fail when any run with probing ends otherwise than expected (not only when one falls or
    /// collides).
    #[arg(long)]
    strict: bool,
    /// Leave out the scenarios the manifest marks `slow = true` (the short sweep CI runs).
    #[arg(long)]
    skip_slow: bool,
    /// Perturbation: scale the agent's pose, map and status rates by this.
    #[arg(long, value_name = "FACTOR", default_value_t = 1.0)]
    rate_scale: f64,
    /// Perturbation: scale the simulated camera's noise by this.
    #[arg(long, value_name = "FACTOR", default_value_t = 1.0)]
    noise_scale: f64,
    /// Perturbation: odometry heading drift in rad per sqrt(m) walked.
    #[arg(long, value_name = "RAD_PER_SQRT_M", default_value_t = 0.0)]
    odometry_drift: f64,
    #[command(flatten)]
    mission: MissionArgs,
}

#[derive(clap::Args)]
struct ServeArgs {
    /// The configuration file (TOML: [terrain], [map], [mission], [zenoh], [http]); every field
    /// has a default.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where the console listens. Anything but a loopback address needs --token.
    #[arg(long)]
    bind: Option<SocketAddr>,
    /// The console's access token (also TERRAPROBE_TOKEN).
    #[arg(long)]
    token: Option<String>,
    /// Record the map layers, poses, paths, probes and forces to this Rerun file.
    #[arg(long, value_name = "FILE.rrd")]
    record: Option<PathBuf>,
    /// A Zenoh endpoint to connect to (repeatable), e.g. tcp/192.168.1.20:7447.
    #[arg(long, value_name = "ENDPOINT")]
    zenoh_connect: Vec<String>,
    /// A Zenoh endpoint to listen on (repeatable; replaces the configured ones), e.g.
    /// tcp/0.0.0.0:7447.
    #[arg(long, value_name = "ENDPOINT")]
    zenoh_listen: Vec<String>,
    /// Zenoh mode: peer (default), or client of a router given with --zenoh-connect.
    #[arg(long, value_name = "MODE")]
    zenoh_mode: Option<String>,
    /// Where the global map is saved (global_map.npz, .yaml, .pgm): on demand, every
    /// persist.snapshot_interval_s, and on shutdown (default: the configuration's persist.dir,
    /// terraprobe-maps).
    #[arg(long, value_name = "DIR")]
    map_dir: Option<PathBuf>,
    /// A Zenoh JSON5 configuration file (TLS, user/password, access control:
    /// docs/field-security.md); mode and endpoints given here or in the configuration win.
    #[arg(long, value_name = "FILE.json5")]
    zenoh_config: Option<PathBuf>,
    /// Start with an empty global map even if a saved one is in the map folder (by default it
    /// is loaded, so that a restarted base station carries on where it stopped).
    #[arg(long)]
    fresh_map: bool,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // A suite's many runs would bury its progress bar and table: warnings only, unless asked.
    let default_filter = if matches!(cli.command, Command::Suite(_)) {
        "warn"
    } else {
        "info,zenoh=warn"
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter)),
        )
        .with_writer(std::io::stderr)
        .init();
    // Zenoh needs the multi-thread runtime.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let result = match cli.command {
        Command::Serve(args) => runtime.block_on(serve(args)),
        Command::Demo(args) => runtime.block_on(demo(args)),
        Command::Run(args) => runtime.block_on(run(args)),
        Command::Suite(args) => runtime.block_on(suite(args)),
        Command::Router(args) => runtime.block_on(router(args)),
        Command::Plan(args) => plan(args),
    };
    if let Err(e) = &result {
        eprintln!("base-station: error: {e:#}");
        std::process::exit(1);
    }
    Ok(())
}

fn read_config(path: Option<&std::path::Path>) -> anyhow::Result<BaseConfig> {
    match path {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            BaseConfig::from_toml_str(&text).with_context(|| format!("in {}", path.display()))
        }
        None => Ok(BaseConfig::default()),
    }
}

fn mission_options(
    args: &MissionArgs,
    scenario: PathBuf,
    work_dir: PathBuf,
) -> anyhow::Result<mission::MissionOptions> {
    // Refuse a bad scenario before anything starts.
    mission::load_scenario(&scenario)?;
    let agent = match &args.agent {
        Some(path) => path.clone(),
        None => mission::find_agent()?,
    };
    Ok(mission::MissionOptions {
        scenario,
        config: read_config(args.config.as_deref())?,
        auto_approve: args.auto_approve,
        no_probing: args.no_probing,
        seed: args.seed,
        lockstep: true,
        realtime_factor: 1.0,
        console: None,
        zenoh_listen: None,
        record: args.record.clone(),
        agent,
        work_dir,
        linger: false,
        save_map: true,
        approval: None,
        agent_args: Vec::new(),
    })
}

async fn demo(args: DemoArgs) -> anyhow::Result<()> {
    let work = std::env::temp_dir().join(format!("terraprobe-demo-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let scenario = match &args.scenario {
        Some(path) => path.clone(),
        None => {
            let path = work.join("seed-simulation.toml");
            std::fs::write(&path, mission::BUILT_IN_SCENARIO)?;
            path
        }
    };
    let mut options = mission_options(&args.mission, scenario.clone(), work.clone())?;
    options.auto_approve = !args.ask;
    options.lockstep = false;
    options.realtime_factor = args.realtime_factor;
    options.console = Some(args.bind);
    options.zenoh_listen = Some(args.zenoh_listen.clone());
    options.linger = true;
    if let Some(token) = args
        .token
        .clone()
        .or_else(|| std::env::var("TERRAPROBE_TOKEN").ok())
    {
        options.config.http.token = Some(token);
    }
    println!(
        "terraprobe demo: scenario {}, probe approvals {}; the robot's log: {}",
        scenario.display(),
        if options.auto_approve {
            "automatic"
        } else {
            "by the operator (approve them in the console's probe queue)"
        },
        work.join("robot-agent.log").display()
    );
    let result = match mission::run_mission(&options).await {
        Ok(result) => result,
        Err(e) if e.downcast_ref::<mission::Interrupted>().is_some() => {
            println!("terraprobe demo: stopped before the run's end; the robot agent is stopped");
            return Ok(());
        }
        Err(e) => return Err(e),
    };
    println!("{}", serde_json::to_string_pretty(&result)?);
    Ok(())
}

async fn run(args: RunArgs) -> anyhow::Result<()> {
    let work_dir = match (&args.work_dir, &args.result) {
        (Some(dir), _) => dir.clone(),
        (None, Some(result)) => result.with_extension("logs"),
        (None, None) => std::env::temp_dir().join(format!("terraprobe-run-{}", std::process::id())),
    };
    let mut options = mission_options(&args.mission, args.scenario.clone(), work_dir.clone())?;
    options.console = args.bind;
    options.config.persist.dir = work_dir.join("map");
    let result = mission::run_mission(&options).await?;
    let text = serde_json::to_string_pretty(&result)?;
    match &args.result {
        Some(path) => {
            sim::files::write_atomically(path, text.as_bytes())
                .with_context(|| format!("writing {}", path.display()))?;
            eprintln!(
                "{}: {} ({}) after {:.1} s simulated in {:.1} s ({:.1}x real time); result in {}",
                result.scenario,
                result.outcome,
                result.reason,
                result.sim_time_s,
                result.wall_time_s,
                result.speedup,
                path.display()
            );
        }
        None => println!("{text}"),
    }
    Ok(())
}

async fn suite(args: SuiteArgs) -> anyhow::Result<()> {
    for (flag, v, min) in [
        ("--rate-scale", args.rate_scale, f64::MIN_POSITIVE),
        ("--noise-scale", args.noise_scale, 0.0),
        ("--odometry-drift", args.odometry_drift, 0.0),
    ] {
        if !(v.is_finite() && v >= min) {
            anyhow::bail!("{flag} must be a non-negative number (rates: positive), got {v}");
        }
    }
    if args.jobs == 0 {
        anyhow::bail!("--jobs must be at least 1");
    }
    let mut agent_args = Vec::new();
    for (flag, v, default) in [
        ("--rate-scale", args.rate_scale, 1.0),
        ("--noise-scale", args.noise_scale, 1.0),
        ("--odometry-drift", args.odometry_drift, 0.0),
    ] {
        if v != default {
            agent_args.extend([flag.to_owned(), v.to_string()]);
        }
    }
    let seeds: Vec<Option<u64>> = match &args.seeds {
        Some(SeedList(seeds)) => seeds.iter().copied().map(Some).collect(),
        None => vec![None],
    };
    let mission_args = args.mission.clone();
    let options = base_station::sweep::SweepOptions {
        dir: args.dir.clone(),
        out: args.out.clone(),
        seeds,
        baseline: !args.probing_only,
        jobs: args.jobs,
        strict: args.strict,
        skip_slow: args.skip_slow,
        mission: std::sync::Arc::new(move |job, work| {
            let mut m = mission_args.clone();
            m.no_probing = !job.probing;
            m.auto_approve = true;
            m.seed = job.seed.or(m.seed);
            let mut options = mission_options(&m, job.file.clone(), work)?;
            options.approval = Some(job.approval);
            options.agent_args = agent_args.clone();
            Ok(options)
        }),
    };
    base_station::sweep::sweep(options).await
}

fn load_config(args: &ServeArgs) -> anyhow::Result<BaseConfig> {
    let mut config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            BaseConfig::from_toml_str(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => BaseConfig::default(),
    };
    if let Some(bind) = args.bind {
        config.http.bind = bind;
    }
    if let Some(dir) = &args.map_dir {
        config.persist.dir = dir.clone();
    }
    if let Some(file) = &args.zenoh_config {
        config.zenoh.config_file = Some(file.clone());
        // With a Zenoh file, the endpoints are the command line's or the file's, never the
        // built-in default listener (plain TCP on 0.0.0.0:7447).
        if args.zenoh_listen.is_empty()
            && config.zenoh.listen == base_station::config::ZenohConfig::default().listen
        {
            config.zenoh.listen.clear();
        }
    }
    if let Some(token) = args
        .token
        .clone()
        .or_else(|| std::env::var("TERRAPROBE_TOKEN").ok())
    {
        config.http.token = Some(token);
    }
    if !args.zenoh_listen.is_empty() {
        config.zenoh.listen = args.zenoh_listen.clone();
    }
    if let Some(mode) = &args.zenoh_mode {
        if !["peer", "client"].contains(&mode.as_str()) {
            anyhow::bail!("--zenoh-mode must be peer or client, got {mode:?}");
        }
        config.zenoh.mode = mode.clone();
        if mode == "client" && args.zenoh_listen.is_empty() {
            // A client does not listen; it reaches everyone through its router.
            config.zenoh.listen.clear();
        }
    }
    config
        .zenoh
        .connect
        .extend(args.zenoh_connect.iter().cloned());
    Ok(config)
}

async fn serve(args: ServeArgs) -> anyhow::Result<()> {
    let config = load_config(&args)?;
    // Refuse a bad bind before opening anything.
    api::check_access(config.http.bind, config.http.token.as_deref())?;
    let recorder = match &args.record {
        Some(path) => Some(
            Recorder::create(path)
                .with_context(|| format!("creating the recording {}", path.display()))?,
        ),
        None => None,
    };
    let (http, zenoh, token) = (
        config.http.bind,
        config.zenoh.clone(),
        config.http.token.clone(),
    );
    let snapshot_interval_s = config.persist.snapshot_interval_s;
    let saved_path = config.persist.dir.join(base_station::persist::NPZ_NAME);
    let mut station = Station::new(config)?;
    let mut loaded_seq = None;
    if !args.fresh_map && saved_path.exists() {
        let file = base_station::persist::load(&saved_path)
            .context("loading the saved global map (pass --fresh-map to start empty)")?;
        let ignored = station.load_map(&file).with_context(|| {
            format!(
                "loading {} (pass --fresh-map to start empty)",
                saved_path.display()
            )
        })?;
        let known = station.map().known_rect();
        tracing::info!(
            seq = station.map().seq(),
            known_cells = known.width * known.height,
            "loaded the global map saved in {} (--fresh-map starts empty)",
            saved_path.display()
        );
        if !ignored.is_empty() {
            tracing::warn!("the saved map's layers {ignored:?} are not fused here; ignored");
        }
        loaded_seq = Some(station.map().seq());
    }
    let (hub, to_robots) = Hub::new(station, recorder);
    if let Some(seq) = loaded_seq {
        hub.mark_saved(seq);
    }
    let session = net::open(&zenoh).await?;
    let listener = tokio::net::TcpListener::bind(http)
        .await
        .with_context(|| format!("binding {http}"))?;
    let snapshots = (snapshot_interval_s > 0.0).then(|| {
        let hub = hub.clone();
        tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_secs_f64(snapshot_interval_s));
            every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            every.tick().await;
            loop {
                every.tick().await;
                let hub = hub.clone();
                match tokio::task::spawn_blocking(move || hub.save_map_if_changed()).await {
                    Ok(Err(e)) => tracing::error!("map snapshot failed: {e:#}"),
                    Err(e) => tracing::error!("map snapshot task: {e}"),
                    Ok(Ok(_)) => {}
                }
            }
        })
    });

    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let stopped = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let net_task = tokio::spawn(net::run(
        session,
        hub.clone(),
        to_robots,
        stopped(stop_rx.clone()),
    ));
    let api_task = tokio::spawn(api::run(listener, hub.clone(), token, stopped(stop_rx)));
    base_station::shutdown_signal().await;
    tracing::info!("shutting down");
    let _ = stop_tx.send(true);
    if let Some(task) = snapshots {
        task.abort();
    }
    let (net_result, api_result) = (net_task.await?, api_task.await?);
    let saver = hub.clone();
    match tokio::task::spawn_blocking(move || saver.save_map()).await? {
        Ok(saved) => println!("global map saved: {}", saved.npz.display()),
        Err(e) => tracing::error!("saving the global map on shutdown: {e:#}"),
    }
    hub.finish();
    net_result.and(api_result)
}

fn plan(args: PlanArgs) -> anyhow::Result<()> {
    let file = base_station::persist::load(&args.map)?;
    let mut config = read_config(args.config.as_deref())?;
    if args.config.is_none() {
        // The settings the base station planned with, saved beside the layers.
        if let Some(saved) = file.extra.get("planner") {
            config.terrain.planner = serde_json::from_value(saved.clone())
                .context("the planner settings saved in the map")?;
        }
        if let Some(m) = file
            .extra
            .get("planning_margin_m")
            .and_then(serde_json::Value::as_f64)
        {
            config.map.planning_margin_m = m;
        }
        if let Some(c) = file
            .extra
            .get("max_collapsibility")
            .and_then(serde_json::Value::as_f64)
        {
            config.terrain.traversability.max_collapsibility = c;
        }
    }
    // The station's map takes the file's geometry (its own default could be larger than the
    // saved map allows at the file's resolution).
    config.map.resolution_m = file.resolution_m;
    config.map.origin_m = [file.origin_x_m, file.origin_y_m];
    config.map.size_m = [
        file.width as f64 * file.resolution_m,
        file.height as f64 * file.resolution_m,
    ];
    if !(args.goal_tolerance.is_finite() && args.goal_tolerance >= 0.0) {
        anyhow::bail!(
            "--goal-tolerance must be a distance in metres (0 or more), got {}",
            args.goal_tolerance
        );
    }
    if let Some(r) = args.inflation_radius {
        config.terrain.planner.inflation_radius_m = r;
    }
    if let Some(a) = &args.algorithm {
        config.terrain.planner.algorithm = match a.as_str() {
            "astar" | "a_star" | "a*" => terrain::planner::Algorithm::AStar,
            "dijkstra" => terrain::planner::Algorithm::Dijkstra,
            other => anyhow::bail!("--algorithm must be astar or dijkstra, got {other:?}"),
        };
    }
    config
        .terrain
        .planner
        .validate()
        .context("planner settings")?;
    let mut station = Station::new(config.clone())?;
    station.load_map(&file)?;
    let started = std::time::Instant::now();
    let result = base_station::planning::RobotPlanner::default().plan(
        station.map(),
        &config.terrain.planner,
        config.map.planning_margin_m,
        terrain::grid_map::Position::new(args.start[0], args.start[1]),
        terrain::grid_map::Position::new(args.goal[0], args.goal[1]),
        args.goal_tolerance,
    );
    let took_ms = started.elapsed().as_secs_f64() * 1e3;
    let common = serde_json::json!({
        "map": args.map,
        "map_seq": station.map().seq(),
        "start": args.start,
        "goal": args.goal,
        "planner": config.terrain.planner,
        "took_ms": took_ms,
    });
    let (mut body, found) = match &result {
        Ok(path) => (
            serde_json::json!({
                "ok": true,
                "waypoints": path.waypoints,
                "cost": path.cost,
                "length_m": path.length_m,
                "through_likely_collapse": path.through_likely_collapse,
                "narrow": path.narrow,
                "expanded": path.expanded,
                "window": path.window,
            }),
            true,
        ),
        Err(reason) => (serde_json::json!({"ok": false, "no_path": reason}), false),
    };
    if let (Some(b), serde_json::Value::Object(c)) = (body.as_object_mut(), common) {
        b.extend(c);
    }
    let text = serde_json::to_string_pretty(&body)?;
    match &args.out {
        Some(path) => sim::files::write_atomically(path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?,
        None => println!("{text}"),
    }
    if !found {
        eprintln!(
            "base-station plan: no path: {}",
            result.err().unwrap_or_default()
        );
        std::process::exit(2);
    }
    Ok(())
}

async fn router(args: RouterArgs) -> anyhow::Result<()> {
    let config = base_station::config::ZenohConfig {
        mode: "router".to_owned(),
        listen: args.listen.clone(),
        connect: Vec::new(),
        multicast_scouting: false,
        config_file: None,
    };
    let session = net::open(&config).await?;
    println!(
        "zenoh router {} listening on {}; Ctrl-C to stop",
        session.zid(),
        args.listen.join(", ")
    );
    base_station::shutdown_signal().await;
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the session: {e}"))
}
