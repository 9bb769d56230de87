//! The `base-station` binary: `base-station serve` runs the operator's process (Zenoh, the
//! global map and planner, the console). Later subcommands (`demo`, `run`, `suite`, `plan`) are
//! added as further variants of [`Command`].

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use base_station::config::BaseConfig;
use base_station::hub::Hub;
use base_station::record::Recorder;
use base_station::state::Station;
use base_station::{api, net};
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
    /// Listen to the robots over Zenoh, fuse their maps, plan, and serve the console.
    Serve(ServeArgs),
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
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .init();
    let cli = Cli::parse();
    // Zenoh needs the multi-thread runtime.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    match cli.command {
        Command::Serve(args) => runtime.block_on(serve(args)),
    }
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
    let station = Station::new(config)?;
    let (hub, to_robots) = Hub::new(station, recorder);
    let session = net::open(&zenoh).await?;
    let listener = tokio::net::TcpListener::bind(http)
        .await
        .with_context(|| format!("binding {http}"))?;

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
    tokio::signal::ctrl_c()
        .await
        .context("waiting for Ctrl-C")?;
    tracing::info!("shutting down");
    let _ = stop_tx.send(true);
    let (net_result, api_result) = (net_task.await?, api_task.await?);
    hub.finish();
    net_result.and(api_result)
}
