//! `terraspec-fleet`: shares this robot's own terrain evidence with its fleet over Zenoh and
//! feeds what the other robots learned to the local daemon (`docs/fleet.md`); its ROS 2 face
//! serves the map to ROS 2 and ROS 2 cameras to the daemon (`docs/ros2.md`).

mod bridge;
mod config;
mod fleet_query;
mod ros2;
mod wire;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;

use serde::Serialize;
use zenoh::{Session, Wait};

use crate::bridge::{zenoh_config, Bridge, FleetCounters, POLL};
use crate::config::{FleetConfig, DEFAULT_CONFIG_TOML};
use crate::ros2::face::{Ros2Counters, Ros2Face};

/// terraspec-fleet: one robot's own terrain evidence to its fleet, the fleet's to its daemon.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// The config file (config/terraspec-fleet.toml documents every key); without it, the
    /// embedded defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Check the config file and exit (0: valid; else the key at fault).
    #[arg(long)]
    check_config: bool,
    /// Print the documented default config and exit.
    #[arg(long)]
    print_default_config: bool,
    /// Write the counters as JSON to this file at every report and at exit (atomically).
    #[arg(long)]
    report: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Sub>,
}

/// What to do instead of running the bridge.
#[derive(Debug, clap::Subcommand)]
enum Sub {
    /// Ask every robot of the fleet for its cell at a map point; print the answers merged
    /// (JSON), robots present but silent marked `missing` (exit code 3 when partial).
    Query {
        /// Map-frame x (m).
        #[arg(allow_negative_numbers = true)]
        x: f64,
        /// Map-frame y (m).
        #[arg(allow_negative_numbers = true)]
        y: f64,
        /// How long to wait for the answers (ms).
        #[arg(long, default_value_t = 1000)]
        timeout_ms: u64,
    },
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if args.print_default_config {
        print!("{DEFAULT_CONFIG_TOML}");
        return Ok(());
    }
    let config = match &args.config {
        Some(path) => FleetConfig::load(path).with_context(|| format!("config {}", path.display()))?,
        None => FleetConfig::default_config(),
    };
    if args.check_config {
        println!("config is valid");
        return Ok(());
    }
    if let Some(Sub::Query { x, y, timeout_ms }) = args.command {
        let answer = fleet_query::ask(&config, x, y, Duration::from_millis(timeout_ms))?;
        println!("{}", serde_json::to_string_pretty(&answer)?);
        std::process::exit(if answer.partial { 3 } else { 0 });
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("TERRASPEC_LOG").unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone()).context("installing the signal handlers")?;
    }
    let interval = Duration::from_millis(config.share.report_interval_ms);
    let Some(session) = open_session(&config, &stop)? else { return Ok(()) };
    let mut fleet = match config.share.enabled {
        true => Some(Bridge::start(config.clone(), session.clone()).context("starting the fleet face")?),
        false => None,
    };
    let mut ros2 = match config.ros2.enabled {
        true => Some(Ros2Face::start(&config, &session).context("starting the ROS 2 face")?),
        false => None,
    };
    let mut last_report = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if let Some(f) = &mut fleet {
            f.step();
        }
        if let Some(r) = &mut ros2 {
            // The fleet face waits for the network; alone, the ROS 2 face waits for the map.
            r.step(if fleet.is_some() { Duration::ZERO } else { POLL });
        }
        if last_report.elapsed() >= interval {
            last_report = Instant::now();
            report(fleet.as_ref(), ros2.as_ref(), args.report.as_deref())?;
        }
    }
    report(fleet.as_ref(), ros2.as_ref(), args.report.as_deref())?;
    tracing::info!("terraspec-fleet stopped");
    Ok(())
}

/// Opens the Zenoh session; while it cannot open (a client whose router is not up yet),
/// tries again once a second until it can or a signal stops it (`None`).
fn open_session(config: &FleetConfig, stop: &AtomicBool) -> anyhow::Result<Option<Session>> {
    let z = zenoh_config(config).context("the Zenoh config")?;
    loop {
        match zenoh::open(z.clone()).wait() {
            Ok(session) => return Ok(Some(session)),
            Err(e) if !stop.load(Ordering::Relaxed) => {
                tracing::warn!(error = %e, "the Zenoh session did not open; trying again in 1 s");
                std::thread::sleep(Duration::from_secs(1));
            }
            Err(_) => return Ok(None),
        }
    }
}

/// The report: the fleet face's counters at the top level, the ROS 2 face's under `ros2`.
#[derive(Serialize)]
struct Report<'a> {
    #[serde(flatten)]
    fleet: Option<&'a FleetCounters>,
    ros2: Option<&'a Ros2Counters>,
}

/// Logs the counters and writes them to `path` if given.
fn report(fleet: Option<&Bridge>, ros2: Option<&Ros2Face>, path: Option<&std::path::Path>) -> anyhow::Result<()> {
    if let Some(c) = fleet.map(|b| &b.counters) {
        tracing::info!(
            sent = c.sent_updates,
            received = c.received,
            forwarded_cells = c.forwarded_cells,
            refused = c.refused.values().sum::<u64>(),
            robots = c.robots.len(),
            "fleet report"
        );
    }
    if let Some(c) = ros2.map(|r| &r.counters) {
        tracing::info!(
            grid_maps = c.grid_maps,
            frames = c.frames,
            poses = c.poses,
            refused = c.refused.values().sum::<u64>(),
            "ROS 2 report"
        );
    }
    let Some(path) = path else { return Ok(()) };
    let body = Report { fleet: fleet.map(|b| &b.counters), ros2: ros2.map(|r| &r.counters) };
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_vec_pretty(&body)?).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("replacing {}", path.display()))?;
    Ok(())
}
