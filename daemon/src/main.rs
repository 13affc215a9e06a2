//! `terraspecd`: the terraspec daemon.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use terraspecd::{Config, ConfigSource, Daemon, HostClock, Overrides, Signals, DEFAULT_CONFIG_TOML};

/// Camera frames in, per-cell terrain map out, over iceoryx2 shared memory.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Config file (TOML); without it the embedded defaults apply.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Validate the config and exit.
    #[arg(long)]
    check_config: bool,
    /// Print the documented default config and exit.
    #[arg(long)]
    print_default_config: bool,
    /// Override `service.prefix`.
    #[arg(long, env = "TERRASPEC_PREFIX")]
    prefix: Option<String>,
    /// Override `model.path`.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Override `persistence.path` (empty disables snapshots).
    #[arg(long)]
    snapshot: Option<String>,
}

fn overrides(args: &Args) -> Overrides {
    Overrides {
        prefix: args.prefix.clone(),
        model: args.model.as_ref().map(|m| m.display().to_string()),
        snapshot: args.snapshot.clone(),
    }
}

fn load_config(args: &Args) -> anyhow::Result<Config> {
    let config = match &args.config {
        Some(path) => Config::load(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?,
        None => Config::default_config(),
    };
    overrides(args).apply(config).map_err(|e| anyhow::anyhow!("command line: {e}"))
}

fn run(args: Args) -> anyhow::Result<()> {
    if args.print_default_config {
        print!("{DEFAULT_CONFIG_TOML}");
        return Ok(());
    }
    let config = load_config(&args)?;
    if args.check_config {
        println!("config OK");
        return Ok(());
    }
    let log = terraspecd::init_logging(&config.log.level, config.log.json);
    let signals = Signals::install()?;
    let mut progress = |line: &str| tracing::info!("{line}");
    let source = args.config.clone().map(|path| ConfigSource { path, overrides: overrides(&args) });
    let clock = std::sync::Arc::new(HostClock::new());
    let mut daemon = Daemon::build(config, source, signals, Some(log), clock, &mut progress)
        .map_err(|e| anyhow::Error::new(e).context("terraspecd cannot start"))?;
    Ok(daemon.run()?)
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("terraspecd: {e:#}");
            ExitCode::FAILURE
        }
    }
}
