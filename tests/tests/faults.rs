//! Faults with real processes and real iceoryx2: crashing cameras, planners, query clients
//! and the daemon itself, and damaged snapshot files.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use terraspec_ipc::query::{QueryRequest, QueryStatus};
use terraspec_tests::ports::TestPlanner;
use terraspec_tests::{
    bin, test_model, unique_prefix, wait_for, write_config, ChildGuard, ChildProcess, DaemonProcess, WATCHDOG,
};

fn daemon_args<'a>(prefix: &'a str, model: &'a str, snapshot: &'a str) -> Vec<&'a str> {
    vec!["--prefix", prefix, "--model", model, "--snapshot", snapshot]
}

fn frames_processed(planner: &TestPlanner) -> u64 {
    planner.latest_stats().map_or(0, |s| s.frames_processed)
}

fn wait_frames(planner: &TestPlanner, more_than: u64) -> u64 {
    wait_for(&format!("more than {more_than} frames processed"), WATCHDOG, || {
        let n = frames_processed(planner);
        (n > more_than).then_some(n)
    })
}

fn camera(prefix: &str) -> ChildProcess {
    ChildProcess::start("terraspec", &["--prefix", prefix, "camera", "synthetic", "--duration", "300s", "--fps", "10"])
}

#[test]
fn camera_killed_mid_stream_the_daemon_keeps_serving_and_resumes_with_a_new_camera() {
    let dir = tempfile::tempdir().unwrap();
    let (prefix, model) = (unique_prefix("camkill"), test_model());
    let snapshot = dir.path().join("s").display().to_string();
    let mut daemon = DaemonProcess::start(dir.path(), "d", &daemon_args(&prefix, model.to_str().unwrap(), &snapshot));
    let planner = TestPlanner::open(&prefix);
    let mut cam = camera(&prefix);
    let before_kill = wait_frames(&planner, 5);
    cam.kill_9();
    std::thread::sleep(Duration::from_secs(2));
    assert!(daemon.is_running(), "daemon died with its camera:\n{}", daemon.log_text());
    let map = wait_for("a map after the camera died", WATCHDOG, || planner.latest_map());
    let resp = planner.ask(QueryRequest::index(0), WATCHDOG).expect("query answered without a camera");
    assert_eq!(resp.status, QueryStatus::Ok as u32);
    assert!(map.header.sequence > 0);
    let stalled = frames_processed(&planner).max(before_kill);
    let _cam2 = camera(&prefix);
    wait_frames(&planner, stalled + 5);
    assert!(daemon.is_running());
}

#[test]
fn planner_and_query_client_killed_the_daemon_is_unaffected_and_new_planners_get_the_map_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let (prefix, model) = (unique_prefix("plankill"), test_model());
    let snapshot = dir.path().join("s").display().to_string();
    let mut daemon = DaemonProcess::start(dir.path(), "d", &daemon_args(&prefix, model.to_str().unwrap(), &snapshot));
    let planner = TestPlanner::open(&prefix);
    let _cam = camera(&prefix);
    wait_frames(&planner, 3);
    for round in 0..5u64 {
        let mut watcher = ChildProcess::start("terraspec", &["--prefix", &prefix, "stats", "--watch"]);
        let mut asker = ChildProcess::start("terraspec", &["--prefix", &prefix, "query", "0.5", "0.5"]);
        std::thread::sleep(Duration::from_millis(150 + 40 * round));
        watcher.kill_9();
        asker.kill_9();
    }
    let after = wait_frames(&planner, frames_processed(&planner));
    assert!(daemon.is_running(), "{}", daemon.log_text());
    let late = TestPlanner::open(&prefix);
    let map = wait_for("the latest map for a new planner", WATCHDOG, || late.latest_map());
    assert!(map.header.sequence > 0 && after > 3);
    let resp = late.ask(QueryRequest::world(map.header.robot_x, map.header.robot_y), WATCHDOG).expect("query");
    assert_eq!(resp.status, QueryStatus::Ok as u32);
}

#[test]
fn daemon_killed_a_restart_cleans_up_restores_the_periodic_snapshot_and_planners_reconnect() {
    let dir = tempfile::tempdir().unwrap();
    let (prefix, model) = (unique_prefix("dkill"), test_model());
    let snapshot = dir.path().join("map.snapshot");
    let config = write_config(dir.path(), "[persistence]\ninterval-s = 1\n");
    let mut args = daemon_args(&prefix, model.to_str().unwrap(), snapshot.to_str().unwrap());
    args.extend(["--config", config.to_str().unwrap()]);
    let mut first = DaemonProcess::start(dir.path(), "first", &args);
    let planner = TestPlanner::open(&prefix);
    let mut cam = camera(&prefix);
    wait_for("observed cells", WATCHDOG, || planner.latest_map().filter(|m| m.cells.iter().any(|c| c.is_observed())));
    // `stats --watch` outlives the crash: it says it waits, and prints the new daemon's
    // reports once it is back (2 s: twice the daemon's report interval).
    let watch_log = dir.path().join("watch.log");
    let mut watch = Command::new(bin("terraspec"));
    watch.args(["--prefix", &prefix, "--timeout", "2s", "stats", "--watch", "--json"]);
    let mut watcher = ChildGuard::spawn("stats --watch", watch, &watch_log);
    std::thread::sleep(Duration::from_millis(2500));
    cam.kill_9();
    first.signal(libc::SIGKILL);
    assert_eq!(first.wait_exit(WATCHDOG), None, "killed by a signal");
    assert!(snapshot.is_file(), "no periodic snapshot within 2.5 s at interval 1 s");
    let last_seen = planner.latest_map().map_or(0, |m| m.header.sequence);
    // Longer than the watcher's --timeout, however fast the restart.
    std::thread::sleep(Duration::from_millis(2500));
    let _second = DaemonProcess::start(dir.path(), "second", &args);
    // The planner opened before the crash keeps working: it sees the new daemon's maps.
    let restored = wait_for("a map from the restarted daemon", WATCHDOG, || {
        planner.latest_map().filter(|m| m.header.sequence > 0 && m.cells.iter().any(|c| c.is_observed()))
    });
    assert!(
        restored.header.sequence >= last_seen.saturating_sub(30),
        "restored sequence {} vs {last_seen}",
        restored.header.sequence
    );
    let deadline = std::time::Instant::now() + WATCHDOG;
    while !watcher.log_text().contains("reports again") {
        assert!(std::time::Instant::now() < deadline, "stats --watch lost the daemon:\n{}", watcher.log_text());
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = watcher.log_text();
    assert!(watcher.is_running() && log.contains("waiting for it"), "{log}");
}

fn valid_snapshot(dir: &Path, prefix: &str, model: &str) -> Vec<u8> {
    let path = dir.join("good.snapshot");
    let mut d = DaemonProcess::start(dir, "maker", &daemon_args(prefix, model, path.to_str().unwrap()));
    let planner = TestPlanner::open(prefix);
    wait_for("the maker daemon", WATCHDOG, || planner.latest_map());
    d.signal(libc::SIGTERM);
    assert_eq!(d.wait_exit(WATCHDOG), Some(0));
    std::fs::read(path).expect("snapshot written at SIGTERM")
}

#[test]
fn truncated_corrupted_or_older_snapshots_are_moved_aside_and_the_daemon_starts_fresh() {
    let dir = tempfile::tempdir().unwrap();
    let model = test_model();
    let model = model.to_str().unwrap();
    let good = valid_snapshot(dir.path(), &unique_prefix("snapmk"), model);
    let mut older = good.clone();
    older[8..12].copy_from_slice(&0u32.to_le_bytes());
    let body = older.len() - 4;
    let crc = crc32fast::hash(&older[..body]);
    older[body..].copy_from_slice(&crc.to_le_bytes());
    let mut corrupted = good.clone();
    corrupted[good.len() / 2] ^= 0x5a;
    let cases: [(&str, Vec<u8>, &str); 4] = [
        ("truncated", good[..good.len() / 3].to_vec(), "corrupt"),
        ("corrupted", corrupted, "checksum"),
        ("older", older, "format version 0"),
        ("garbage", b"not a snapshot at all".to_vec(), "bad magic"),
    ];
    for (name, bytes, why) in cases {
        let path = dir.path().join(format!("{name}.snapshot"));
        std::fs::write(&path, &bytes).unwrap();
        let prefix = unique_prefix(name);
        let mut d = DaemonProcess::start(dir.path(), name, &daemon_args(&prefix, model, path.to_str().unwrap()));
        let planner = TestPlanner::open(&prefix);
        let map = wait_for("a fresh map", WATCHDOG, || planner.latest_map());
        assert!(map.cells.iter().all(|c| !c.is_observed()), "{name}: map not fresh");
        assert!(d.is_running());
        let log = d.log_text();
        assert!(log.contains("snapshot not restored") && log.contains(why), "{name}: log does not say why:\n{log}");
        let aside = std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(Result::ok)
            .any(|e| e.file_name().to_string_lossy().starts_with(&format!("{name}.rejected-")));
        assert!(aside, "{name}: the bad file was not moved aside");
    }
}
