//! `terraspec-bench`: terraspec's benchmarks (see the library's docs).

use std::process::ExitCode;

use clap::Parser;
use terraspec_bench::alloc_count::CountingAllocator;
use terraspec_bench::BenchCli;
use tracing_subscriber::EnvFilter;

/// Counts heap allocations for `pipeline` (one relaxed atomic increment per allocation;
/// `terraspecd` and `terraspec` run on the plain system allocator).
#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn main() -> ExitCode {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("warn"));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
    let cli = BenchCli::parse();
    match terraspec_bench::run(&cli.prefix, &cli.bench) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("terraspec-bench: {error:#}");
            ExitCode::FAILURE
        }
    }
}
