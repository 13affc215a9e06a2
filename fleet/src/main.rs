//! `terraspec-fleet`: shares this robot's own terrain evidence with its fleet over Zenoh and
//! feeds what the other robots learned to the local daemon (`docs/fleet.md`).

mod bridge;
mod config;
mod fleet_query;
mod wire;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;

use crate::bridge::Bridge;
use crate::config::{FleetConfig, DEFAULT_CONFIG_TOML};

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
    let Some(mut bridge) = start(&config, &stop)? else { return Ok(()) };
    let mut last_report = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        bridge.step();
        if last_report.elapsed() >= interval {
            last_report = Instant::now();
            report(&bridge, args.report.as_deref())?;
        }
    }
    report(&bridge, args.report.as_deref())?;
    tracing::info!("terraspec-fleet stopped");
    Ok(())
}

/// Starts the bridge; while the network side cannot open (a client whose router is not up
/// yet), tries again once a second until it can or a signal stops it (`None`).
fn start(config: &FleetConfig, stop: &AtomicBool) -> anyhow::Result<Option<Bridge>> {
    loop {
        match Bridge::start(config.clone()) {
            Ok(bridge) => return Ok(Some(bridge)),
            Err(bridge::StartError::Zenoh(e)) if !stop.load(Ordering::Relaxed) => {
                tracing::warn!(error = %e, "the Zenoh session did not open; trying again in 1 s");
                std::thread::sleep(Duration::from_secs(1));
            }
            Err(bridge::StartError::Zenoh(_)) => return Ok(None),
            Err(e) => return Err(anyhow::Error::new(e).context("starting terraspec-fleet")),
        }
    }
}

/// Logs the counters and writes them to `path` if given.
fn report(bridge: &Bridge, path: Option<&std::path::Path>) -> anyhow::Result<()> {
    let c = &bridge.counters;
    tracing::info!(
        sent = c.sent_updates,
        received = c.received,
        forwarded_cells = c.forwarded_cells,
        refused = c.refused.values().sum::<u64>(),
        robots = c.robots.len(),
        "fleet report"
    );
    let Some(path) = path else { return Ok(()) };
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_vec_pretty(c)?).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("replacing {}", path.display()))?;
    Ok(())
}
