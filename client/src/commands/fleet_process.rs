//! Starting a `terraspec-fleet` beside the CLI for the demos (`demo --fleet`, `demo --ros2`):
//! the fleet binary's own documented defaults (`--print-default-config`) with a few keys
//! edited. The CLI links no network code; it runs the binary built beside it.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use anyhow::{bail, Context, Result};

/// `terraspec-fleet` beside this executable, or why it cannot be run.
pub fn binary() -> Result<PathBuf> {
    let bin = std::env::current_exe()?.with_file_name("terraspec-fleet");
    if !bin.is_file() {
        bail!("{} is not built: `cargo build --release -p terraspec-fleet` builds it beside terraspec", bin.display());
    }
    Ok(bin)
}

/// Starts `bin` with its defaults edited by `edits` (dotted key path, value), its config,
/// log and report `<dir>/<name>.toml`, `.log` and `report`.
pub fn start(bin: &Path, dir: &Path, name: &str, edits: &[(&str, toml::Value)], report: &Path) -> Result<Child> {
    let defaults = Command::new(bin).arg("--print-default-config").output()?;
    anyhow::ensure!(defaults.status.success(), "{} --print-default-config failed", bin.display());
    let mut table: toml::Table = toml::from_str(std::str::from_utf8(&defaults.stdout)?)?;
    for (path, value) in edits {
        let keys: Vec<&str> = path.split('.').collect();
        let (key, sections) = keys.split_last().expect("split yields at least one key");
        let mut t = &mut table;
        for s in sections {
            t = t.get_mut(*s).and_then(toml::Value::as_table_mut).with_context(|| format!("no [{s}] section"))?;
        }
        t.insert((*key).into(), value.clone());
    }
    let config = dir.join(format!("{name}.toml"));
    std::fs::write(&config, toml::to_string(&table)?)?;
    let log = std::fs::File::create(dir.join(format!("{name}.log")))?;
    Command::new(bin)
        .arg("--config")
        .arg(&config)
        .arg("--report")
        .arg(report)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))
}
