//! One module per subcommand; each takes the global options and its own arguments.

pub mod bench;
pub mod camera;
pub mod demo;
pub mod demo_condition;
pub mod demo_fleet;
pub mod demo_learning;
pub mod demo_ros2;
pub mod fleet_process;
pub mod fleet_scores;
pub mod query;
pub mod render;
pub mod spectrum;
pub mod stats;
pub mod watch;

use anyhow::Result;

use crate::cli::{Cli, Command, GlobalArgs};
use crate::connect::Connection;

/// Runs the parsed command line.
pub fn run(cli: &Cli) -> Result<()> {
    match &cli.command {
        Command::Query(args) => query::run(&cli.global, args),
        Command::Watch(args) => watch::run(&cli.global, args),
        Command::Render(args) => render::run(&cli.global, args),
        Command::Spectrum(args) => spectrum::run(&cli.global, args),
        Command::Stats(args) => stats::run(&cli.global, args),
        Command::Camera(args) => camera::run(&cli.global, args),
        Command::Demo(args) => demo::run(&cli.global, args),
        Command::Bench(args) => bench::run(&cli.global, args),
    }
}

/// Opens this process's connection to the daemon named by the global options.
fn connect(global: &GlobalArgs) -> Result<Connection> {
    Connection::open(&global.prefix, global.timeout)
}
