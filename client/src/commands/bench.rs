//! `terraspec bench …`: runs `terraspec-bench …`, the benchmarks' own binary, which is built
//! beside this one. The benchmarks live in their own crate so that the user CLI carries no
//! benchmark kernels and no counting allocator.

use std::path::PathBuf;
use std::process::Command;

use anyhow::{bail, Context, Result};

use crate::cli::{BenchArgs, GlobalArgs};

/// The `terraspec-bench` binary next to this executable.
fn bench_binary() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate the terraspec executable")?;
    let path = exe.with_file_name("terraspec-bench");
    if !path.is_file() {
        bail!("{} is not built: run `cargo build --release -p terraspec-bench`", path.display());
    }
    Ok(path)
}

/// Runs the benchmark with the global prefix, passing its exit status on.
pub fn run(global: &GlobalArgs, args: &BenchArgs) -> Result<()> {
    let binary = bench_binary()?;
    let status = Command::new(&binary)
        .arg("--prefix")
        .arg(&global.prefix)
        .args(&args.args)
        .status()
        .with_context(|| format!("cannot run {}", binary.display()))?;
    if !status.success() {
        bail!("terraspec-bench failed ({status})");
    }
    Ok(())
}
