//! Soak: the whole system — synthetic camera, daemon, a planner reading every map and a
//! client querying — for a bounded time (2 minutes, or `TERRASPEC_SOAK_MINUTES`). After
//! warm-up, the daemon's own resident memory (anonymous and file pages; the shared-memory
//! pools are sized up front and fill as they cycle) grows < 2 %, file descriptors and shared-memory segments do not
//! grow, every frame is accounted for, and the planner sees strictly increasing sequences.

use std::time::{Duration, Instant};

use terraspec_ipc::query::{QueryRequest, QueryStatus};
use terraspec_tests::ports::TestPlanner;
use terraspec_tests::{
    fd_count, private_rss_kb, rss_kb, shm_entries, test_model, unique_prefix, wait_for, ChildProcess, DaemonProcess,
    WATCHDOG,
};

/// Default soak length in CI.
const DEFAULT_MINUTES: f64 = 2.0;
/// Share of the run spent warming up before the baseline is taken.
const WARM_UP_SHARE: f64 = 0.4;
/// Progress lines (memory, descriptors, segments) are printed this often.
const REPORT_EVERY: Duration = Duration::from_secs(60);

#[test]
fn whole_system_soak_leaks_nothing_and_loses_no_frame_uncounted() {
    let minutes: f64 =
        std::env::var("TERRASPEC_SOAK_MINUTES").ok().and_then(|v| v.parse().ok()).unwrap_or(DEFAULT_MINUTES);
    let total = Duration::from_secs_f64(minutes * 60.0);
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("soak");
    let model = test_model();
    let snapshot = dir.path().join("soak.snapshot").display().to_string();
    let mut daemon = DaemonProcess::start(
        dir.path(),
        "soak",
        &["--prefix", &prefix, "--model", model.to_str().unwrap(), "--snapshot", &snapshot],
    );
    let planner = TestPlanner::open(&prefix);
    wait_for("the start-up map", WATCHDOG, || planner.latest_map());
    let duration = format!("{}s", total.as_secs() + 60);
    let _camera =
        ChildProcess::start("terraspec", &["--prefix", &prefix, "camera", "synthetic", "--duration", &duration]);
    let start = Instant::now();
    let (mut last_sequence, mut maps, mut queries) = (0u64, 0u64, 0u64);
    let mut baseline = None;
    let mut last_report = Instant::now();
    while start.elapsed() < total {
        if let Some(map) = planner.latest_map() {
            assert!(map.header.sequence > last_sequence, "sequence {} after {last_sequence}", map.header.sequence);
            last_sequence = map.header.sequence;
            maps += 1;
        }
        if let Some(resp) = planner.ask(QueryRequest::index(queries as u32 % 1000), Duration::from_secs(5)) {
            assert_eq!(resp.status, QueryStatus::Ok as u32);
            queries += 1;
        }
        if baseline.is_none() && start.elapsed().as_secs_f64() > total.as_secs_f64() * WARM_UP_SHARE {
            baseline = Some((private_rss_kb(daemon.pid()), fd_count(daemon.pid()), shm_entries()));
        }
        if last_report.elapsed() >= REPORT_EVERY {
            last_report = Instant::now();
            let pid = daemon.pid();
            let (rss, private, fds, shm) = (rss_kb(pid), private_rss_kb(pid), fd_count(pid), shm_entries());
            eprintln!(
                "t={:>5}s maps {maps} rss {rss} kB private {private} kB fds {fds} shm {shm}",
                start.elapsed().as_secs()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let (rss0, fd0, shm0) = baseline.expect("warm-up finished");
    let (rss1, fd1, shm1) = (private_rss_kb(daemon.pid()), fd_count(daemon.pid()), shm_entries());
    let stats = planner.latest_stats().expect("stats");
    eprintln!(
        "soak {minutes} min: maps {maps}, queries {queries}, private rss {rss0}->{rss1} kB (total {} kB), fds {fd0}->{fd1}, shm {shm0}->{shm1}, \
         received {} processed {} dropped {} overwritten {} rejected {}",
        rss_kb(daemon.pid()),
        stats.frames_received,
        stats.frames_processed, stats.frames_dropped, stats.frames_overwritten, stats.rejected_total()
    );
    assert!(daemon.is_running(), "{}", daemon.log_text());
    assert!(maps > 10 && queries > 10, "the soak exercised too little: {maps} maps, {queries} queries");
    assert!((rss1 as f64) < rss0 as f64 * 1.02, "resident memory grew {rss0} -> {rss1} kB");
    assert!(fd1 <= fd0, "file descriptors grew {fd0} -> {fd1}");
    assert!(shm1 <= shm0, "shared-memory segments grew {shm0} -> {shm1}");
    assert_eq!(stats.frames_received, stats.frames_processed + stats.frames_dropped + stats.rejected_total());
}
