//! Shared helpers of the end-to-end tests: unique service prefixes, locating the built
//! binaries and the model fixtures, running `terraspecd` as a child process, bounded waits,
//! and a test camera/planner speaking the IPC contract.
//!
//! The binaries are found next to the test executable's folder (`target/<profile>/`);
//! `scripts/test` builds them first. A missing binary or fixture fails loudly.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

pub mod ports;

/// Longest any test waits for one condition before failing.
pub const WATCHDOG: Duration = Duration::from_secs(60);

/// A service prefix no other test or run uses.
pub fn unique_prefix(test: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    format!("tst-{}-{}-{}", test, std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed))
}

/// Path of a workspace binary built for this test profile.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps");
    let path = dir.join(name);
    assert!(path.is_file(), "{} is not built: run `cargo build --workspace --bins` (scripts/test does)", path.display());
    path
}

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ is in the repo").to_path_buf()
}

/// Folder of the model fixtures made by `terraspec-train make-contract-fixtures`
/// (`TERRASPEC_FIXTURES`, set by `scripts/test`).
pub fn fixtures_dir() -> PathBuf {
    let dir = std::env::var_os("TERRASPEC_FIXTURES")
        .map(PathBuf::from)
        .expect("TERRASPEC_FIXTURES is not set: run the tests through scripts/test, which makes the model fixtures");
    assert!(dir.join("valid.onnx").is_file(), "{} has no valid.onnx", dir.display());
    dir
}

/// The model the end-to-end tests run: the shipped one when committed, else the fixture.
pub fn test_model() -> PathBuf {
    let shipped = repo_root().join("models/terraspec-rsnet-cell.onnx");
    if shipped.is_file() {
        shipped
    } else {
        fixtures_dir().join("valid.onnx")
    }
}

/// Polls `check` until it yields a value or the watchdog fires.
pub fn wait_for<T>(what: &str, timeout: Duration, mut check: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = check() {
            return v;
        }
        assert!(start.elapsed() < timeout, "timed out after {timeout:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A `terraspecd` child process, killed when dropped.
pub struct DaemonProcess {
    child: Child,
    /// File receiving the daemon's stderr.
    pub log: PathBuf,
}

impl DaemonProcess {
    /// Starts `terraspecd` with `args`, logging to `dir/<name>.log`.
    pub fn start(dir: &Path, name: &str, args: &[&str]) -> DaemonProcess {
        let log = dir.join(format!("{name}.log"));
        let file = std::fs::File::create(&log).expect("log file");
        let child = Command::new(bin("terraspecd"))
            .args(args)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(file)
            .spawn()
            .expect("spawn terraspecd");
        DaemonProcess { child, log }
    }

    /// The daemon's log so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Sends `signal` (e.g. `libc::SIGTERM`).
    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, signal) };
    }

    /// Waits for the process to exit and returns its exit code (None if killed by a signal).
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let status = wait_for("terraspecd to exit", timeout, || self.child.try_wait().expect("try_wait"));
        status.code()
    }

    /// True while the process runs.
    pub fn is_running(&mut self) -> bool {
        self.child.try_wait().expect("try_wait").is_none()
    }

    /// Process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for DaemonProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
