//! `robot-agent`: the process that runs on the robot.
//!
//! ```text
//! robot-agent --sim scenarios/seed-simulation.toml        # a simulated robot, real time
//! robot-agent --config robot.toml --sim SCENARIO --lockstep --outcome out.json
//! robot-agent calibrate --sim SCENARIO --config robot.toml  # measure F_hard, write it
//! robot-agent print-config > robot.toml                    # every setting, with its default
//! ```

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use hardware::{LeggedBase, ProbeArm, ProbeStatus};
use protocol::RobotId;
use robot_agent::agent::AgentConfig;
use robot_agent::net::ZenohSettings;
use robot_agent::runner::{NoPathPolicy, Perturbation, SimRunOptions, run_sim};
use serde::{Deserialize, Serialize};
use sim::files::write_atomically;
use terrain::collapsibility::evaluate_probe;
use terrain::config::TerrainConfig;
use tracing::info;

#[derive(Parser, Debug)]
#[command(
    name = "robot-agent",
    version,
    about = "terraprobe's robot agent: perception, probing and local maps, streamed over Zenoh",
    long_about = "Runs on the robot (or on a simulated one with --sim). It builds local \
                  traversability maps from the RGB-D camera, probes questionable ground with the \
                  force-sensing arm before stepping on it, follows the base station's path, and \
                  streams everything over Zenoh."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Args, Debug, Clone)]
struct CommonArgs {
    /// Configuration file (TOML); `robot-agent print-config` writes a template.
    #[arg(long, short, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Simulate the robot's hardware in this scenario file instead of driving real hardware.
    #[arg(long, value_name = "SCENARIO.toml")]
    sim: Option<PathBuf>,
    /// Seed for the simulation's random draws (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
}

#[derive(Args, Debug, Clone)]
struct RunArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// The robot's id (overrides the configuration file), as in the Zenoh keys.
    #[arg(long)]
    robot_id: Option<String>,
    /// Vision only: semantic scores are final, nothing is probed (the baseline).
    #[arg(long)]
    no_probing: bool,
    /// Advance simulated time in lockstep with the base station (deterministic, as fast as the
    /// computation allows) instead of with the wall clock.
    #[arg(long)]
    lockstep: bool,
    /// Simulated seconds per wall second when not in lockstep.
    #[arg(long, default_value_t = 1.0)]
    realtime_factor: f64,
    /// Write the run's outcome (JSON) here when the simulated run ends.
    #[arg(long, value_name = "FILE")]
    outcome: Option<PathBuf>,
    /// Zenoh endpoint to connect to (repeatable; overrides the configuration file).
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable; overrides the configuration file).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Zenoh mode: peer, client or router (overrides the configuration file).
    #[arg(long)]
    zenoh_mode: Option<String>,
    /// A Zenoh JSON5 configuration file (TLS, user/password, access control:
    /// docs/field-security.md); overrides the configuration file's zenoh.config_file.
    #[arg(long, value_name = "FILE.json5")]
    zenoh_config: Option<String>,
    /// Simulation only, a soak: reaching the goal does not end the run; it runs to the time
    /// limit while the operator (or a test) sends the robot from goal to goal.
    #[arg(long)]
    soak: bool,
    /// Simulation only: replace the scenario's time limit (simulated seconds).
    #[arg(long, value_name = "SECONDS")]
    time_limit: Option<f64>,
    /// Simulation only: start the robot at X,Y,HEADING (metres, degrees) instead of the
    /// scenario's start, e.g. to restart an agent where its robot stands.
    #[arg(long, value_name = "X,Y,HEADING", allow_hyphen_values = true)]
    start: Option<String>,
    /// Simulation only: the run ends as no_path once the base station has found no path for
    /// this long (simulated seconds) while the robot stands and its map has settled.
    #[arg(long, value_name = "SECONDS", default_value_t = NoPathPolicy::default().patience_s)]
    no_path_patience: f64,
    /// Simulation only: "no path" never ends the run (the robot holds until an operator sets
    /// another goal, or the time limit); what `base-station demo` uses.
    #[arg(long)]
    hold_on_no_path: bool,
    /// Simulation only, robustness runs: scale the pose, map and status rates by this.
    #[arg(long, value_name = "FACTOR", default_value_t = 1.0)]
    rate_scale: f64,
    /// Simulation only, robustness runs: scale the camera's depth and colour noise by this.
    #[arg(long, value_name = "FACTOR", default_value_t = 1.0)]
    noise_scale: f64,
    /// Simulation only, robustness runs: odometry heading drift in rad per sqrt(m) walked (and a
    /// distance scale error of ten times this).
    #[arg(long, value_name = "RAD_PER_SQRT_M", default_value_t = 0.0)]
    odometry_drift: f64,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Probe ground known to be hard at the start pose a few times and write the measured
    /// F_hard into the configuration file.
    Calibrate {
        #[command(flatten)]
        common: CommonArgs,
        /// How many probes to average.
        #[arg(long, default_value_t = 3)]
        probes: usize,
    },
    /// Print every setting with its default value (a configuration template).
    PrintConfig,
    /// Offline: turn a point cloud file (PLY: ASCII or binary little-endian, x y z with optional
    /// red green blue) into the terrain layers (elevation, slope, roughness, semantics,
    /// traversability), written as DIR/terrain.npz (numpy) and PNG previews.
    Analyze(AnalyzeArgs),
}

#[derive(Args, Debug)]
struct AnalyzeArgs {
    /// The point cloud (.ply).
    cloud: PathBuf,
    /// The folder for terrain.npz, the previews and summary.json (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The pose of the cloud's frame (the sensor) in the world: X,Y,Z or X,Y,Z,YAW or
    /// X,Y,Z,ROLL,PITCH,YAW (metres, degrees). The elevation variance grows with the distance
    /// from its origin. Default: the cloud is in the world frame, the sensor at its origin.
    #[arg(long, value_name = "POSE", allow_hyphen_values = true)]
    pose: Option<String>,
    /// Cell size in metres.
    #[arg(long, default_value_t = 0.05)]
    resolution: f64,
    /// A robot configuration file: its [terrain] constants and segmenter settings are used.
    #[arg(long, short, value_name = "FILE")]
    config: Option<PathBuf>,
}

/// The configuration file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct FileConfig {
    robot_id: Option<String>,
    zenoh: ZenohSettings,
    agent: AgentConfig,
    terrain: TerrainConfig,
}

impl FileConfig {
    fn load(path: Option<&Path>) -> Result<FileConfig> {
        let Some(path) = path else {
            return Ok(FileConfig::default());
        };
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the configuration {}", path.display()))?;
        let config: FileConfig = toml::from_str(&text)
            .with_context(|| format!("in the configuration {}", path.display()))?;
        config
            .terrain
            .validate()
            .with_context(|| format!("in the configuration {}", path.display()))?;
        Ok(config)
    }
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("robot-agent: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Some(Command::PrintConfig) => {
            let template = FileConfig {
                robot_id: Some("robot-1".into()),
                ..FileConfig::default()
            };
            print!("{}", toml::to_string_pretty(&template)?);
            Ok(())
        }
        Some(Command::Calibrate { common, probes }) => calibrate(&common, probes),
        Some(Command::Analyze(args)) => analyze(&args),
        None => run_agent(cli.run),
    }
}

fn analyze(args: &AnalyzeArgs) -> Result<()> {
    use robot_agent::analyze::{AnalyzeOptions, Pose, analyze, parse_ply, preview_rgba};
    let started = std::time::Instant::now();
    let bytes =
        std::fs::read(&args.cloud).with_context(|| format!("reading {}", args.cloud.display()))?;
    let cloud = parse_ply(&bytes).with_context(|| format!("in {}", args.cloud.display()))?;
    let mut options = AnalyzeOptions {
        resolution_m: args.resolution,
        ..AnalyzeOptions::default()
    };
    if let Some(pose) = &args.pose {
        options.pose = Pose::parse(pose).map_err(|e| anyhow::anyhow!("--pose: {e}"))?;
    }
    if args.config.is_some() {
        let file = FileConfig::load(args.config.as_deref())?;
        let gates = (
            options.terrain.elevation.min_range_m,
            options.terrain.elevation.max_range_m,
        );
        options.terrain = file.terrain;
        (
            options.terrain.elevation.min_range_m,
            options.terrain.elevation.max_range_m,
        ) = gates;
        options.colours = file.agent.segmenter;
    }
    let (map, stats) = analyze(&cloud, &options)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let g = *map.geometry();
    let mut extra = serde_json::Map::new();
    extra.insert("source".into(), args.cloud.display().to_string().into());
    extra.insert("stats".into(), serde_json::to_value(&stats)?);
    extra.insert(
        "slope_unit".into(),
        "slope is in radians, roughness in metres".into(),
    );
    let file = protocol::mapfile::MapFile {
        resolution_m: g.resolution_m,
        width: g.width,
        height: g.height,
        origin_x_m: g.origin().x,
        origin_y_m: g.origin().y,
        layers: map
            .layer_names()
            .map(|name| {
                let id = map.layer_id(name).expect("listed");
                (name.to_owned(), map.to_row_major(id))
            })
            .collect(),
        extra,
    };
    let npz = args.out.join("terrain.npz");
    write_atomically(&npz, &file.to_npz()?)
        .with_context(|| format!("writing {}", npz.display()))?;
    let mut previews = Vec::new();
    for layer in ["elevation", "slope", "roughness", "traversability"] {
        let Some(values) = file.layer(layer) else {
            continue;
        };
        let rgba = preview_rgba(layer, values, g.width, g.height);
        let path = args.out.join(format!("{layer}.png"));
        let mut encoded = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut encoded, g.width as u32, g.height as u32);
            encoder.set_color(png::ColorType::Rgba);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header()?;
            writer.write_image_data(&rgba)?;
        }
        write_atomically(&path, &encoded).with_context(|| format!("writing {}", path.display()))?;
        previews.push(path);
    }
    let slope_deg: Vec<f64> = file
        .layer("slope")
        .unwrap_or_default()
        .iter()
        .filter(|v| v.is_finite())
        .map(|v| f64::from(*v).to_degrees())
        .collect();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    };
    let summary = serde_json::json!({
        "cloud": args.cloud,
        "npz": npz,
        "previews": previews,
        "resolution_m": g.resolution_m,
        "origin_m": [g.origin().x, g.origin().y],
        "stats": stats,
        "median_slope_deg": median(slope_deg),
        "took_s": started.elapsed().as_secs_f64(),
    });
    let text = serde_json::to_string_pretty(&summary)?;
    write_atomically(&args.out.join("summary.json"), text.as_bytes())?;
    println!("{text}");
    Ok(())
}

fn run_agent(args: RunArgs) -> Result<()> {
    let file = FileConfig::load(args.common.config.as_deref())?;
    let robot_id = args
        .robot_id
        .or(file.robot_id.clone())
        .unwrap_or_else(|| "robot-1".into());
    let robot_id =
        RobotId::new(robot_id.clone()).with_context(|| format!("robot id {robot_id:?}"))?;
    let mut zenoh = file.zenoh.clone();
    if !args.connect.is_empty() {
        zenoh.connect = args.connect.clone();
    }
    if !args.listen.is_empty() {
        zenoh.listen = args.listen.clone();
    }
    if let Some(mode) = args.zenoh_mode.clone() {
        zenoh.mode = mode;
    }
    if let Some(file) = args.zenoh_config.clone() {
        zenoh.config_file = Some(file);
        // With a Zenoh file, the endpoints are the command line's or the file's, never the
        // built-in default (which would try plain TCP to 127.0.0.1:7447).
        if args.connect.is_empty() && zenoh.connect == ZenohSettings::default().connect {
            zenoh.connect.clear();
        }
    }
    let mut agent = file.agent.clone();
    agent.terrain = file.terrain.clone();
    if args.no_probing {
        agent.probing = false;
    }
    let Some(scenario) = args.common.sim.clone() else {
        bail!(
            "no hardware drivers are built into this binary yet; run a simulated robot with \
             --sim SCENARIO.toml (see scenarios/)"
        );
    };
    let options = SimRunOptions {
        scenario,
        seed: args.common.seed,
        lockstep: args.lockstep,
        realtime_factor: args.realtime_factor,
        ack_timeout: Duration::from_secs(10),
        no_path: {
            if !(args.no_path_patience.is_finite() && args.no_path_patience >= 0.0) {
                bail!(
                    "--no-path-patience must be a non-negative number of seconds, got {}",
                    args.no_path_patience
                );
            }
            NoPathPolicy {
                ends_run: !args.hold_on_no_path,
                patience_s: args.no_path_patience,
                ..NoPathPolicy::default()
            }
        },
        outcome_file: args.outcome.clone(),
        soak: args.soak,
        time_limit_s: args.time_limit,
        start: match &args.start {
            Some(text) => Some(parse_start(text)?),
            None => None,
        },
        perturbation: Perturbation {
            rate_scale: args.rate_scale,
            noise_scale: args.noise_scale,
            odometry_drift: args.odometry_drift,
        },
    };
    options.perturbation.validate()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        tokio::select! {
            result = run_sim(&robot_id, &zenoh, agent, &options) => result.map(|_| ()),
            _ = tokio::signal::ctrl_c() => {
                info!("interrupted; stopping");
                Ok(())
            }
        }
    })
}

fn parse_start(text: &str) -> Result<[f64; 3]> {
    let v: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            anyhow::anyhow!("--start expects X,Y,HEADING (metres, degrees), got {text:?}")
        })?;
    match v.as_slice() {
        [x, y, heading] => Ok([*x, *y, heading.to_radians()]),
        [x, y] => Ok([*x, *y, 0.0]),
        _ => bail!("--start expects X,Y,HEADING (metres, degrees), got {text:?}"),
    }
}

/// Probes the ground in front of the start pose and writes the mean force as `F_hard`.
fn calibrate(common: &CommonArgs, probes: usize) -> Result<()> {
    let Some(path) = &common.sim else {
        bail!("calibrate needs --sim SCENARIO.toml (no hardware drivers are built in yet)");
    };
    if probes == 0 {
        bail!("--probes must be at least 1");
    }
    // Calibration may create the configuration file: a missing one starts from the defaults.
    let existing = common.config.as_deref().filter(|p| p.exists());
    let mut file = FileConfig::load(existing)?;
    let scenario = sim::scenario::Scenario::load(path)?;
    let mut sim = sim::Simulator::with_options(
        scenario,
        common.seed,
        sim::SimOptions {
            render_camera: false,
            ..Default::default()
        },
    );
    let mut forces = Vec::new();
    for k in 0..probes {
        // Spread the probes over +-25 degrees straight ahead, 0.55 m out.
        let angle = if probes == 1 {
            0.0
        } else {
            (-25.0 + 50.0 * k as f64 / (probes - 1) as f64).to_radians()
        };
        let hw = sim.hardware();
        let odom = hw.odometry();
        let ground_z = odom.z_m - hw.limits().body_height_m;
        let target_world = [
            odom.x_m + 0.55 * (odom.heading_rad + angle).cos(),
            odom.y_m + 0.55 * (odom.heading_rad + angle).sin(),
            ground_z,
        ];
        let target = odom
            .world_from_body()
            .inverse()
            .transform_point(target_world);
        let joints = hw
            .geometry()
            .joints_for_target(target)
            .with_context(|| format!("probe {k}"))?;
        hw.start_probe(joints)
            .with_context(|| format!("probe {k}: the arm refused"))?;
        let reading = loop {
            sim.step(0.05);
            if let ProbeStatus::Done(reading) = sim.hardware().poll() {
                break reading;
            }
            if sim.time_s() > 60.0 {
                bail!("probe {k} did not finish");
            }
        };
        let verdict = evaluate_probe(
            &reading.force_samples_n,
            reading.sample_rate_hz,
            &file.terrain.collapsibility,
        )?;
        info!(
            probe = k + 1,
            f_ext_n = format!("{:.1}", verdict.f_ext_n),
            "calibration probe"
        );
        forces.push(verdict.f_ext_n);
    }
    let mean = forces.iter().sum::<f64>() / forces.len() as f64;
    if mean < 10.0 {
        bail!(
            "the probes read {mean:.1} N on average: that is not hard ground; calibrate where \
             the ground is known to be hard"
        );
    }
    let spread = forces.iter().map(|f| (f - mean).abs()).fold(0.0, f64::max);
    println!(
        "F_hard = {mean:.1} N (from {} probes, spread +-{spread:.1} N)",
        forces.len()
    );
    file.terrain.collapsibility.f_hard_n = (mean * 10.0).round() / 10.0;
    let out = common
        .config
        .clone()
        .unwrap_or_else(|| PathBuf::from("robot-agent.toml"));
    write_atomically(&out, toml::to_string_pretty(&file)?.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "wrote terrain.collapsibility.f_hard_n = {mean:.1} to {}",
        out.display()
    );
    Ok(())
}
