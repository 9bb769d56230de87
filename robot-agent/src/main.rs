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
use robot_agent::runner::{SimRunOptions, run_sim, write_atomically};
use serde::{Deserialize, Serialize};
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
        let config: FileConfig =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        config
            .terrain
            .validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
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
        None => run_agent(cli.run),
    }
}

fn run_agent(args: RunArgs) -> Result<()> {
    let file = FileConfig::load(args.common.config.as_deref())?;
    let robot_id = args
        .robot_id
        .or(file.robot_id.clone())
        .unwrap_or_else(|| "robot-1".into());
    let robot_id = RobotId::new(robot_id.clone())
        .map_err(|e| anyhow::anyhow!("robot id {robot_id:?}: {e}"))?;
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
        no_path_grace_s: 2.0,
        outcome_file: args.outcome.clone(),
    };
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
    let scenario = sim::scenario::Scenario::load(path).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut sim = sim::Simulator::with_options(
        scenario,
        common.seed,
        sim::SimOptions {
            render_camera: false,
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
            .map_err(|e| anyhow::anyhow!("probe {k}: {e}"))?;
        hw.start_probe(joints)
            .map_err(|e| anyhow::anyhow!("probe {k}: the arm refused: {e}"))?;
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
