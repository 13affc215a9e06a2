//! `terraspec`: the command-line client of the terraspec terrain-mapping daemon.
//!
//! Exit codes: 0 success, 1 runtime failure, 2 daemon unreachable, wrong prefix or
//! incompatible IPC version (and clap's usage errors).

mod cli;
mod commands;
mod connect;
mod palette;

use std::process::ExitCode;

use clap::Parser;
use tracing_subscriber::EnvFilter;

/// Log filter when `RUST_LOG` is unset: the CLI's stdout and stderr belong to its output, so
/// only warnings and errors are logged.
const DEFAULT_LOG_FILTER: &str = "warn";

fn main() -> ExitCode {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(DEFAULT_LOG_FILTER));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
    let cli = cli::Cli::parse();
    match commands::run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => report(&error),
    }
}

/// Prints `error` on one line; a daemon problem gets its own message and exit code 2.
fn report(error: &anyhow::Error) -> ExitCode {
    if let Some(daemon) = error.chain().find_map(|e| e.downcast_ref::<connect::DaemonError>()) {
        eprintln!("terraspec: {daemon}");
        return ExitCode::from(2);
    }
    eprintln!("terraspec: {error:#}");
    ExitCode::FAILURE
}
