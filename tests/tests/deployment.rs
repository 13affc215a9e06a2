//! The systemd unit's hardening, tested without systemd: the daemon starts inside a mount
//! namespace built from `config/terraspecd.service`'s properties (this test host has no
//! systemd as PID 1, so `systemd-run` cannot apply them). `ProtectSystem=strict` is `/`
//! remounted read-only, `ProtectHome=yes` an empty read-only tmpfs over `/root` and
//! `/home`, `PrivateTmp=yes` a fresh tmpfs on `/tmp`, and the state, cache and runtime
//! directories writable bind mounts, staged under `/run` as the unit's are. A planner
//! outside the namespace, with the unit's `TERRASPEC_IPC_ROOT` seen from the host, reads
//! the daemon's map. The test's folder is under `/tmp`, so it also holds for a checkout
//! that PrivateTmp hides. The unit as it was (`PrivateTmp=no`,
//! iceoryx2 under `/tmp/iceoryx2`) does not start under the same protection.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use terraspec_ipc::transport::IPC_ROOT_ENV;
use terraspec_tests::ports::TestPlanner;
use terraspec_tests::{bin, repo_root, require_tool, test_model, unique_prefix, wait_for, ChildGuard, WATCHDOG};

/// The unit's properties this test emulates; each must be in the shipped unit.
const UNIT_PROPERTIES: [&str; 8] = [
    "ProtectSystem=strict",
    "ProtectHome=yes",
    "PrivateTmp=yes",
    "StateDirectory=terraspec",
    "CacheDirectory=terraspec",
    "RuntimeDirectory=terraspec",
    "Environment=TERRASPEC_CACHE_DIR=/var/cache/terraspec",
    "Environment=TERRASPEC_IPC_ROOT=/run/terraspec/iceoryx2",
];

/// The folders the unit gives the daemon, under a test root instead of `/`.
struct Layout {
    runtime: PathBuf,
    state: PathBuf,
    cache: PathBuf,
}

impl Layout {
    fn new(root: &Path) -> Layout {
        let layout =
            Layout { runtime: root.join("run/terraspec"), state: root.join("state"), cache: root.join("cache") };
        for dir in [&layout.runtime, &layout.state, &layout.cache] {
            std::fs::create_dir_all(dir).unwrap();
        }
        layout
    }
}

/// The ONNX Runtime cache this host already has, so the confined daemon need not fetch it.
fn host_ort_cache() -> Option<PathBuf> {
    let dir = std::env::var_os("TERRASPEC_CACHE_DIR").map(PathBuf::from).or_else(|| {
        let base = std::env::var_os("XDG_CACHE_HOME")
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))?;
        Some(base.join("terraspec"))
    })?;
    dir.is_dir().then_some(dir)
}

/// Where the namespace shows the daemon its files: a tmpfs moved onto `/run`, so the
/// daemon's binary, model, state and cache stay visible whatever `/tmp`, `/root` or
/// `/home` hide, and wherever the checkout lives (under `/tmp` too).
const STAGE: &str = "/run";

/// A shell script that builds the namespace and execs the daemon; `private_tmp` and
/// `old_ipc` choose between the shipped unit and the old one. Every host path the daemon
/// needs is bind-mounted into a staging tmpfs first, while it is still visible, and the
/// staging tmpfs is then moved onto [`STAGE`] before `/`, the homes and `/tmp` are hidden.
fn confine_script(layout: &Layout, stage: &Path, private_tmp: bool, old_ipc: bool, daemon_args: &str) -> String {
    let q = |p: &Path| format!("'{}'", p.display());
    let model_dir = test_model().parent().expect("the model is in a folder").to_path_buf();
    let cache = host_ort_cache().unwrap_or_else(|| layout.cache.clone());
    // `mount -n`: libmount's table lives under /run, which the staging mount replaces.
    let mut s = String::from("set -e\n");
    s += &format!("mount -n -t tmpfs -o mode=0755 tmpfs {}\n", q(stage));
    let binds: [(&Path, &str); 4] = [
        (&layout.runtime, "terraspec"),
        (&layout.state, "terraspec-test/state"),
        (&cache, "terraspec-test/cache"),
        (&model_dir, "terraspec-test/models"),
    ];
    for (host, inside) in binds {
        s += &format!("mkdir -p {0}/{inside}\nmount -n --bind {1} {0}/{inside}\n", q(stage), q(host));
    }
    s += &format!("mkdir -p {0}/terraspec-test/bin\ntouch {0}/terraspec-test/bin/terraspecd\n", q(stage));
    s += &format!("mount -n --bind {} {}/terraspec-test/bin/terraspecd\n", q(&bin("terraspecd")), q(stage));
    s += &format!("mount -n --move {} {STAGE}\n", q(stage));
    // ProtectSystem=strict: everything else read-only; the staged binds stay writable.
    s += "mount -n -o remount,bind,ro /\n";
    s += "for home in /root /home; do [ -d $home ] && mount -n -t tmpfs -o ro,mode=0755 tmpfs $home; done\n";
    if private_tmp {
        s += "mount -n -t tmpfs -o mode=1777 tmpfs /tmp\n";
    }
    s += &format!("cd {STAGE}/terraspec-test/state\n");
    s += &format!("export TERRASPEC_CACHE_DIR={STAGE}/terraspec-test/cache\n");
    if old_ipc {
        s += &format!("unset {IPC_ROOT_ENV}\n");
    } else {
        s += &format!("export {IPC_ROOT_ENV}={STAGE}/terraspec/iceoryx2\n");
    }
    s += &format!("exec {STAGE}/terraspec-test/bin/terraspecd {daemon_args}\n");
    s
}

fn confined_daemon(dir: &Path, layout: &Layout, private_tmp: bool, old_ipc: bool, prefix: &str) -> ChildGuard {
    let model = test_model();
    let model_name = model.file_name().expect("a model file").to_string_lossy();
    let args = format!(
        "--prefix {prefix} --model '{STAGE}/terraspec-test/models/{model_name}' \
         --snapshot '{STAGE}/terraspec-test/state/map.snapshot'"
    );
    let stage = dir.join(format!("stage-{prefix}"));
    std::fs::create_dir_all(&stage).unwrap();
    let mut cmd = Command::new(require_tool("unshare"));
    cmd.args(["--mount", "--propagation", "private", "sh", "-c"])
        .arg(confine_script(layout, &stage, private_tmp, old_ipc, &args))
        .env("RUST_LOG", "info")
        .stdin(Stdio::null());
    ChildGuard::spawn("terraspecd under the unit's namespace", cmd, &dir.join(format!("{prefix}.log")))
}

#[test]
fn the_hardened_unit_starts_and_serves_planners_and_the_old_one_did_not() {
    let unit = std::fs::read_to_string(repo_root().join("config/terraspecd.service")).unwrap();
    for property in UNIT_PROPERTIES {
        assert!(unit.lines().any(|l| l.trim() == property), "the unit lost `{property}`; update this test with it");
    }
    // Anywhere: under /tmp too, which PrivateTmp hides inside the namespace.
    let dir = tempfile::tempdir().unwrap();
    let layout = Layout::new(dir.path());
    let ipc_root = layout.runtime.join("iceoryx2");

    let prefix = unique_prefix("unit");
    let mut daemon = confined_daemon(dir.path(), &layout, true, false, &prefix);
    // SAFETY (of the test's intent): this binary has one test, so no other thread reads
    // the environment while it changes.
    std::env::set_var(IPC_ROOT_ENV, &ipc_root);
    let planner = TestPlanner::open(&prefix);
    let map = wait_for("the confined daemon's map", WATCHDOG, || {
        assert!(daemon.is_running(), "the daemon under the unit's namespace exited:\n{}", daemon.log_text());
        planner.latest_map()
    });
    assert!(map.header.width > 0 && !map.cells.is_empty());
    let entries = std::fs::read_dir(&ipc_root).map(|d| d.count()).unwrap_or(0);
    assert!(entries > 0, "iceoryx2 wrote nothing under {}", ipc_root.display());
    drop(planner);
    drop(daemon);
    std::env::remove_var(IPC_ROOT_ENV);

    // The unit as it was: iceoryx2 at its default /tmp/iceoryx2 on a read-only /tmp.
    let prefix = unique_prefix("old-unit");
    let mut old = confined_daemon(dir.path(), &layout, false, true, &prefix);
    wait_for("the old unit's daemon to give up", WATCHDOG, || {
        std::thread::sleep(Duration::from_millis(100));
        (!old.is_running()).then_some(())
    });
    let log = old.log_text();
    assert!(log.contains("cannot create iceoryx2 node"), "not the failure the old unit had:\n{log}");
}
