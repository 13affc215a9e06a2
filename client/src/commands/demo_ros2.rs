//! `terraspec demo --ros2`: the demo with the map served to ROS 2 by a `terraspec-fleet`
//! whose ROS 2 face alone runs (docs/ros2.md).

use std::path::{Path, PathBuf};
use std::process::Child;

use anyhow::{Context, Result};

/// The running ROS 2 face.
pub struct Ros2Face {
    child: Child,
    report: PathBuf,
}

/// Starts the face for the daemon on `prefix`, listening on `endpoint`, its config, log and
/// report in `dir`.
pub fn start(prefix: &str, endpoint: &str, dir: &Path) -> Result<Ros2Face> {
    let bin = super::fleet_process::binary()?;
    let edits = [
        ("fleet.prefix", prefix.into()),
        ("zenoh.listen", vec![toml::Value::from(endpoint)].into()),
        ("share.enabled", false.into()),
        ("share.report-interval-ms", 1000.into()),
        ("ros2.enabled", true.into()),
    ];
    let report = dir.join("demo-ros2.json");
    let child = super::fleet_process::start(&bin, dir, "demo-ros2", &edits, &report)?;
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
