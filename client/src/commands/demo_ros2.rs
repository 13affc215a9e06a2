//! `terraspec demo --ros2`: the demo with the map served to ROS 2 by a `terraspec-fleet`
//! whose ROS 2 face alone runs (docs/ros2.md). The CLI links no network code: it starts the
//! fleet binary beside it with that binary's own documented defaults, edited here.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use anyhow::{bail, Context, Result};

/// The running ROS 2 face.
pub struct Ros2Face {
    child: Child,
    report: PathBuf,
}

/// Starts the face for the daemon on `prefix`, listening on `endpoint`, its config, log and
/// report in `dir`.
pub fn start(prefix: &str, endpoint: &str, dir: &Path) -> Result<Ros2Face> {
    let bin = std::env::current_exe()?.with_file_name("terraspec-fleet");
    if !bin.is_file() {
        bail!("{} is not built: `cargo build --release -p terraspec-fleet` builds it beside terraspec", bin.display());
    }
    let defaults = Command::new(&bin).arg("--print-default-config").output()?;
    anyhow::ensure!(defaults.status.success(), "{} --print-default-config failed", bin.display());
    let mut table: toml::Table = toml::from_str(std::str::from_utf8(&defaults.stdout)?)?;
    let mut set = |path: &[&str], value: toml::Value| -> Result<()> {
        let (key, sections) = path.split_last().expect("a key");
        let mut t = &mut table;
        for s in sections {
            t = t.get_mut(*s).and_then(toml::Value::as_table_mut).with_context(|| format!("no [{s}] section"))?;
        }
        t.insert((*key).into(), value);
        Ok(())
    };
    set(&["fleet", "prefix"], prefix.into())?;
    set(&["zenoh", "listen"], vec![toml::Value::from(endpoint)].into())?;
    set(&["share", "enabled"], false.into())?;
    set(&["share", "report-interval-ms"], 1000.into())?;
    set(&["ros2", "enabled"], true.into())?;
    let config = dir.join("demo-ros2.toml");
    std::fs::write(&config, toml::to_string(&table)?)?;
    let report = dir.join("demo-ros2.json");
    let log = std::fs::File::create(dir.join("demo-ros2.log"))?;
    let child = Command::new(&bin)
        .arg("--config")
        .arg(&config)
        .arg("--report")
        .arg(&report)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))?;
    eprintln!("[demo] ROS 2 face on {endpoint}: /terraspec/grid_map, /terraspec/cost (log demo-ros2.log)");
    Ok(Ros2Face { child, report })
}

impl Ros2Face {
    /// Stops the face (SIGTERM, so it writes its last report) and returns that report's
    /// `ros2` counters.
    pub fn finish(mut self) -> Result<serde_json::Value> {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let status = self.child.wait()?;
        anyhow::ensure!(status.success(), "terraspec-fleet exited with {status} (see demo-ros2.log)");
        let text = std::fs::read_to_string(&self.report).with_context(|| format!("{}", self.report.display()))?;
        let report: serde_json::Value = serde_json::from_str(&text)?;
        Ok(report["ros2"].clone())
    }
}
