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

pub mod contract_fixtures;
pub mod ports;

/// Longest any test waits for one condition before failing.
pub const WATCHDOG: Duration = Duration::from_secs(60);

/// The host's wall clock (ns since the Unix epoch), the clock test frames are stamped with.
pub use terraspec_ipc::wall_ns;

/// A service prefix no other test or run uses.
pub fn unique_prefix(test: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    format!("tst-{}-{}-{}", test, std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed))
}

/// A loopback TCP port nothing listens on now (for a fleet process's endpoint).
pub fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a loopback port");
    listener.local_addr().expect("its address").port()
}

/// Path of a workspace binary built for this test profile.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is not built: run `cargo build --workspace --bins` (scripts/test does)",
        path.display()
    );
    path
}

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ is in the repo").to_path_buf()
}

/// Folder of the model contract fixtures: those `terraspec-train make-contract-fixtures`
/// exported from a fresh network when `TERRASPEC_FIXTURES` names them (the Python tier of
/// `scripts/test`), else those derived without Python from the committed contract-3 model,
/// `models/terraspec-rsnet-cell.onnx` (model v3; [`contract_fixtures`], written once under
/// `target/contract-fixtures/`).
pub fn fixtures_dir() -> PathBuf {
    let Some(dir) = std::env::var_os("TERRASPEC_FIXTURES").map(PathBuf::from) else {
        // Derived (and the shipped model read and hashed) once per test process.
        static DERIVED: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
        return DERIVED
            .get_or_init(|| {
                let root = repo_root();
                contract_fixtures::derived(
                    &root.join("models/terraspec-rsnet-cell.onnx"),
                    &root.join("tests/fixtures/novelty-reference.json"),
                    &root.join("target/contract-fixtures"),
                )
            })
            .clone();
    };
    assert!(dir.join("valid.onnx").is_file(), "TERRASPEC_FIXTURES={} has no valid.onnx", dir.display());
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

/// A `terraspecd` child process, killed when dropped (printing its log's end if the test
/// is failing).
pub struct DaemonProcess(ChildGuard);

impl DaemonProcess {
    /// Starts `terraspecd` with `args` in `dir` (so a default snapshot path lands there, not
    /// in the repository), logging to `dir/<name>.log`.
    pub fn start(dir: &Path, name: &str, args: &[&str]) -> DaemonProcess {
        let mut cmd = Command::new(bin("terraspecd"));
        cmd.args(args).env("RUST_LOG", "info").current_dir(dir);
        DaemonProcess(ChildGuard::spawn("terraspecd", cmd, &dir.join(format!("{name}.log"))))
    }

    /// The daemon's log so far.
    pub fn log_text(&self) -> String {
        self.0.log_text()
    }

    /// Sends `signal` (e.g. `libc::SIGTERM`).
    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.0.child.id() as i32, signal) };
    }

    /// Waits for the process to exit and returns its exit code (None if killed by a signal).
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let status = wait_for("terraspecd to exit", timeout, || self.0.child.try_wait().expect("try_wait"));
        status.code()
    }

    /// True while the process runs.
    pub fn is_running(&mut self) -> bool {
        self.0.is_running()
    }

    /// Process id.
    pub fn pid(&self) -> u32 {
        self.0.child.id()
    }
}

/// Lines of a child's log a failing test prints.
const LOG_TAIL_LINES: usize = 60;

/// A child process (camera, CLI) whose output is discarded, killed when dropped.
pub struct ChildProcess(ChildGuard);

impl ChildProcess {
    /// Runs workspace binary `name` with `args` from the repository root, output discarded.
    pub fn start(name: &str, args: &[&str]) -> ChildProcess {
        let mut cmd = Command::new(bin(name));
        cmd.args(args).current_dir(repo_root());
        ChildProcess(ChildGuard::start(name, cmd, None))
    }

    /// SIGKILL, as a crash would.
    pub fn kill_9(&mut self) {
        self.0.kill();
    }
}

fn status_kb(pid: u32, field: &str) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("/proc status");
    status
        .lines()
        .find_map(|l| l.strip_prefix(field))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or_else(|| panic!("{field} missing from /proc/{pid}/status"))
}

/// Resident memory of process `pid` (kB), from /proc, shared memory included.
pub fn rss_kb(pid: u32) -> u64 {
    status_kb(pid, "VmRSS:")
}

/// Resident memory of process `pid` that is its own (kB): anonymous and file pages, not
/// the iceoryx2 shared-memory pools, which are sized up front and fill as they cycle.
pub fn private_rss_kb(pid: u32) -> u64 {
    status_kb(pid, "RssAnon:") + status_kb(pid, "RssFile:")
}

/// Open file descriptors of process `pid`.
pub fn fd_count(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).expect("/proc fd").count()
}

/// iceoryx2's shared-memory segments in /dev/shm. Their names are hashes, so this counts
/// all of them: call it from a test binary that runs alone (cargo runs binaries in turn).
pub fn shm_entries() -> usize {
    std::fs::read_dir("/dev/shm")
        .map(|d| d.filter_map(Result::ok).filter(|e| e.file_name().to_string_lossy().starts_with("iox2_")).count())
        .unwrap_or(0)
}

/// Writes a config file setting `extra` TOML over the defaults; returns its path.
pub fn write_config(dir: &Path, extra: &str) -> PathBuf {
    let path = dir.join("terraspecd.toml");
    std::fs::write(&path, extra).expect("write config");
    path
}

/// Writes the first `rows` rows of the shipped check batch (`models/check-batch.png`, rows
/// of the model's 48-pixel patches) to `dir/check-batch.png` and returns its path: a test of
/// how the provider check decides, not of how fast a provider is, needs no 512 patches.
pub fn small_check_batch(dir: &Path, rows: u32) -> PathBuf {
    let shipped = image::open(repo_root().join("models/check-batch.png")).expect("read models/check-batch.png");
    let height = rows * CHECK_PATCH_PX;
    assert!(height <= shipped.height(), "the shipped check batch has fewer than {rows} rows");
    let path = dir.join("check-batch.png");
    shipped.crop_imm(0, 0, shipped.width(), height).save(&path).expect("write the small check batch");
    path
}

/// Side of one check-batch patch (the shipped model's input).
const CHECK_PATCH_PX: u32 = 48;

// ---- Helpers for the CLI and planner tests (child processes, tools, PNG checks) ----

/// What a child process run by [`run_bounded`] printed, and how it ended.
#[derive(Debug, Clone)]
pub struct RunOutput {
    /// Exit code (`None` when killed by a signal).
    pub code: Option<i32>,
    /// Everything written to stdout.
    pub stdout: String,
    /// Everything written to stderr.
    pub stderr: String,
}

impl RunOutput {
    /// The exit code and both streams, for assertion messages.
    pub fn describe(&self) -> String {
        format!("exit code {:?}\n--- stdout\n{}\n--- stderr\n{}", self.code, self.stdout, self.stderr)
    }
}

/// Runs `cmd` (stdin closed, stdout and stderr captured) and waits for it, killing it and
/// failing the test when it runs longer than `timeout`. A command that cannot be started
/// (a missing tool) fails the test, naming `what`.
pub fn run_bounded(what: &str, mut cmd: Command, timeout: Duration) -> RunOutput {
    use std::io::Read;
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run {what} ({cmd:?}): {e}"));
    let reader = |mut pipe: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            let _ = pipe.read_to_end(&mut bytes);
            String::from_utf8_lossy(&bytes).into_owned()
        })
    };
    let stdout = reader(Box::new(child.stdout.take().expect("piped stdout")));
    let stderr = reader(Box::new(child.stderr.take().expect("piped stderr")));
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            break Some(status);
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let out = RunOutput {
        code: status.and_then(|s| s.code()),
        stdout: stdout.join().unwrap_or_default(),
        stderr: stderr.join().unwrap_or_default(),
    };
    assert!(status.is_some(), "{what} did not finish within {timeout:?} and was killed; {}", out.describe());
    out
}

/// A child process killed (SIGKILL) and reaped when dropped; with a log file, a failing
/// test prints the log's end first, so a CI failure shows what the child did. The one
/// guard behind [`DaemonProcess`] and [`ChildProcess`].
pub struct ChildGuard {
    child: Child,
    /// What it is, for messages.
    pub what: String,
    /// File receiving its stdout and stderr (None: discarded).
    pub log: Option<PathBuf>,
}

impl ChildGuard {
    /// Starts `cmd` with stdin closed and stdout and stderr appended to `log`.
    pub fn spawn(what: &str, cmd: Command, log: &Path) -> ChildGuard {
        ChildGuard::start(what, cmd, Some(log))
    }

    /// Starts `cmd` with stdin closed and its output in `log`, or discarded.
    fn start(what: &str, mut cmd: Command, log: Option<&Path>) -> ChildGuard {
        cmd.stdin(Stdio::null());
        match log {
            Some(path) => {
                let file = std::fs::File::create(path).expect("log file");
                cmd.stdout(file.try_clone().expect("log file")).stderr(file)
            }
            None => cmd.stdout(Stdio::null()).stderr(Stdio::null()),
        };
        let child = cmd.spawn().unwrap_or_else(|e| panic!("cannot start {what} ({cmd:?}): {e}"));
        ChildGuard { child, what: what.to_string(), log: log.map(Path::to_path_buf) }
    }

    /// The child's output so far (empty when discarded).
    pub fn log_text(&self) -> String {
        self.log.as_ref().and_then(|p| std::fs::read_to_string(p).ok()).unwrap_or_default()
    }

    /// True while the process runs.
    pub fn is_running(&mut self) -> bool {
        self.child.try_wait().expect("try_wait").is_none()
    }

    /// SIGKILL, as a crash would, and reap it.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        self.kill();
        if let (true, Some(path)) = (std::thread::panicking(), &self.log) {
            let log = std::fs::read_to_string(path).unwrap_or_default();
            let tail: Vec<&str> = log.lines().rev().take(LOG_TAIL_LINES).collect();
            eprintln!("--- last {} lines of {} ({}) ---", tail.len(), self.what, path.display());
            for line in tail.iter().rev() {
                eprintln!("{line}");
            }
        }
    }
}

/// The folder holding the built binaries and libraries (`target/<profile>/`).
pub fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    exe.parent().and_then(Path::parent).expect("target/<profile>/deps").to_path_buf()
}

/// Path of `libterraspec_capi.so`, failing loudly when it is not built.
pub fn capi_library() -> PathBuf {
    let path = target_dir().join("libterraspec_capi.so");
    assert!(path.is_file(), "{} is not built: run `cargo build --workspace --lib` (scripts/test does)", path.display());
    // Programs linked against it need its soname at run time, as an installed copy has.
    // Tests run in parallel: one of them makes the link, the others find it made.
    static LINK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one_at_a_time = LINK.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let soname = target_dir().join(CAPI_SONAME);
    if std::fs::read_link(&soname).is_err() {
        let _ = std::fs::remove_file(&soname);
        match std::os::unix::fs::symlink("libterraspec_capi.so", &soname) {
            Ok(()) => {}
            // Another test process made it between our check and our link.
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && std::fs::read_link(&soname).is_ok() => {}
            Err(e) => panic!("soname link of the C ABI library {}: {e}", soname.display()),
        }
    }
    path
}

/// The C ABI library's soname (`ipc/capi/build.rs`): the IPC contract's major version.
pub const CAPI_SONAME: &str = "libterraspec_capi.so.3";

/// Full path of `tool` on `PATH`; fails the test (never skips) when it is missing.
pub fn require_tool(tool: &str) -> PathBuf {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path).map(|dir| dir.join(tool)).find(|p| p.is_file()).unwrap_or_else(|| {
        panic!("`{tool}` is required by this test but is not on PATH: install it (e.g. apt-get install {tool})")
    })
}

/// The Python interpreter with the iceoryx2 bindings (`TERRASPEC_PYTHON`, set by
/// `scripts/test` to the project's venv); fails the test when unset or missing.
pub fn python() -> PathBuf {
    let python = std::env::var_os("TERRASPEC_PYTHON").map(PathBuf::from).expect(
        "TERRASPEC_PYTHON is not set: run the tests through scripts/test, which points it at the venv python with iceoryx2",
    );
    assert!(python.is_file(), "TERRASPEC_PYTHON={} does not exist", python.display());
    python
}

/// What [`check_png`] read from a PNG file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PngInfo {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Bits per sample.
    pub bit_depth: u8,
    /// PNG colour type (2 = RGB, 6 = RGBA, ...).
    pub colour_type: u8,
    /// Bytes of compressed image data over all IDAT chunks.
    pub idat_bytes: usize,
}

/// Checks that `bytes` are a well-formed PNG: the signature, a 13-byte IHDR first, every
/// chunk's CRC, at least one IDAT and an IEND that ends the file. Does not inflate the data.
pub fn parse_png(bytes: &[u8]) -> Result<PngInfo, String> {
    const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1A, b'\n'];
    if bytes.len() < 8 || bytes[..8] != SIGNATURE {
        return Err("no PNG signature".into());
    }
    let (mut at, mut info, mut ended) = (8usize, None::<PngInfo>, false);
    while at < bytes.len() {
        if ended {
            return Err(format!("{} bytes after IEND", bytes.len() - at));
        }
        let header = bytes.get(at..at + 8).ok_or("truncated chunk header")?;
        let len = u32::from_be_bytes(header[..4].try_into().expect("8 bytes")) as usize;
        let kind = &header[4..8];
        let body = bytes.get(at + 8..at + 8 + len).ok_or("truncated chunk data")?;
        let crc = bytes.get(at + 8 + len..at + 12 + len).ok_or("truncated chunk CRC")?;
        let name = String::from_utf8_lossy(kind).into_owned();
        if crc32fast::hash(&bytes[at + 4..at + 8 + len]) != u32::from_be_bytes(crc.try_into().expect("4 bytes")) {
            return Err(format!("bad CRC in chunk {name}"));
        }
        match (kind, info.as_mut()) {
            (b"IHDR", None) if len == 13 => {
                let be = |i: usize| u32::from_be_bytes(body[i..i + 4].try_into().expect("4 bytes"));
                info = Some(PngInfo {
                    width: be(0),
                    height: be(4),
                    bit_depth: body[8],
                    colour_type: body[9],
                    idat_bytes: 0,
                });
            }
            (_, None) => return Err(format!("first chunk is {name} ({len} bytes), not a 13-byte IHDR")),
            (b"IHDR", Some(_)) => return Err("a second IHDR".into()),
            (b"IDAT", Some(i)) => i.idat_bytes += len,
            (b"IEND", Some(_)) => ended = true,
            _ => {}
        }
        at += 12 + len;
    }
    let info = info.ok_or("no IHDR")?;
    if !ended {
        return Err("no IEND: the file is truncated".into());
    }
    if info.idat_bytes == 0 || info.width == 0 || info.height == 0 {
        return Err(format!("empty image: {info:?}"));
    }
    Ok(info)
}

/// Reads `path` and checks it with [`parse_png`]; fails the test, naming the file, if it is
/// missing or malformed.
pub fn check_png(path: &Path) -> PngInfo {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    parse_png(&bytes).unwrap_or_else(|e| panic!("{} is not a valid PNG: {e}", path.display()))
}

/// The observed cell of `map` nearest to the robot (index and cell): the one that stays in
/// the robot-centred window longest while the robot drives on.
pub fn nearest_observed(map: &ports::MapCopy) -> Option<(usize, terraspec_ipc::map::Cell)> {
    let (rx, ry) = (map.header.robot_x, map.header.robot_y);
    map.cells
        .iter()
        .enumerate()
        .filter(|(_, c)| c.is_observed())
        .map(|(i, c)| {
            let (x, y) = map.header.cell_centre(i);
            ((x - rx).powi(2) + (y - ry).powi(2), i, *c)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, i, c)| (i, c))
}

/// Waits (bounded by `timeout`) until the daemon is idle and returns its final map: two
/// consecutive stats reports with the same `frames_received`. Reports come from the
/// daemon's loop between frames, so two equal ones a report period apart mean no frame was
/// pending or processed in between. Later keyframes differ from it only in what ageing
/// changes (friction std, STALE flags; see `Cell::same_but_age`). Call it after the camera
/// stopped sending.
pub fn settled_map(planner: &ports::TestPlanner, timeout: Duration) -> ports::MapCopy {
    let mut map: Option<ports::MapCopy> = None;
    let mut reports: Vec<(u64, u64)> = Vec::new();
    wait_for("the daemon to go idle with a final map", timeout, || {
        if let Some(m) = planner.latest_map() {
            map = Some(m);
        }
        if let Some(s) = planner.latest_stats() {
            if reports.last().is_none_or(|r| r.0 != s.uptime_ns) {
                reports.push((s.uptime_ns, s.frames_received));
            }
        }
        // Two reports without a new frame: what the map holds now is final, but for the
        // ages, STALE flags and std that each keyframe refreshes.
        let [.., a, b] = reports.as_slice() else { return None };
        map.as_ref().filter(|_| a.1 == b.1).cloned()
    })
}
