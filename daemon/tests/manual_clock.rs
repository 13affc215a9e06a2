//! The loop's periodic jobs run on the clock the daemon is given: keyframes, stats,
//! snapshots and STALE ageing, each checked to the millisecond on a manual clock, without
//! sleeping (the daemon is stepped one cycle at a time; the only real waits are its own
//! bounded idle waits for a frame).

use std::sync::Arc;
use std::time::Duration;

use terraspec_ipc::frame::Pose;
use terraspec_ipc::map::cell_flags;
use terraspec_tests::ports::{TestCamera, TestPlanner};
use terraspec_tests::{test_model, unique_prefix, wall_ns};
use terraspecd::{Clock, Config, Daemon, ManualClock, Signals, SinkCounters};

const MS: Duration = Duration::from_millis(1);

fn build(clock: &ManualClock, prefix: &str, snapshot: &std::path::Path) -> Daemon {
    let config = Config::default_config()
        .edit(|raw| {
            raw.service.prefix = prefix.into();
            raw.service.keyframe_interval_ms = 1000;
            raw.service.stats_interval_ms = 1000;
            raw.schedule.stale_after_ms = 3000;
            raw.model.path = test_model().display().to_string();
            raw.inference.provider = "cpu".into();
            raw.persistence.path = snapshot.display().to_string();
            raw.persistence.interval_s = 10;
        })
        .expect("test config");
    Daemon::build(config, None, Signals::detached(), None, Arc::new(clock.clone()), &mut |_| {}).expect("daemon")
}

fn snapshot_sink(daemon: &Daemon) -> SinkCounters {
    daemon.sink_counters().into_iter().find(|(name, _)| *name == "snapshot").expect("a snapshot sink").1
}

/// Steps the clock by `by` and runs one cycle.
fn step(daemon: &mut Daemon, clock: &ManualClock, by: Duration) {
    clock.advance(by);
    daemon.cycle();
}

#[test]
fn keyframes_stats_and_snapshots_come_exactly_at_their_periods() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("clock");
    let planner = TestPlanner::open(&prefix);
    let clock = ManualClock::starting_at(wall_ns());
    let mut daemon = build(&clock, &prefix, &dir.path().join("map.snapshot"));

    daemon.cycle();
    assert_eq!(planner.applied(), (0, 0), "a keyframe before its period");
    step(&mut daemon, &clock, 999 * MS);
    planner.latest_map();
    assert_eq!(planner.applied(), (0, 0), "a keyframe at 999 ms of a 1000 ms period");
    assert!(planner.latest_stats().is_none(), "stats at 999 ms of a 1000 ms period");

    step(&mut daemon, &clock, MS);
    planner.latest_map();
    assert_eq!(planner.applied(), (1, 0), "no keyframe at 1000 ms");
    let stats = planner.latest_stats().expect("stats at 1000 ms");
    assert_eq!(stats.uptime_ns, 1_000_000_000, "uptime is read on the daemon's clock");

    // Nine more periods: one keyframe and one report each, and no snapshot before 10 s.
    for second in 2..=9 {
        step(&mut daemon, &clock, 1000 * MS);
        planner.latest_map();
        assert_eq!(planner.applied().0, second, "keyframes by {second} s");
        assert_eq!(planner.latest_stats().map(|s| s.uptime_ns), Some(second * 1_000_000_000));
    }
    step(&mut daemon, &clock, 999 * MS);
    assert_eq!(snapshot_sink(&daemon).delivered, 0, "a snapshot before 10 s");
    step(&mut daemon, &clock, MS);
    assert_eq!(snapshot_sink(&daemon).delivered, 1, "no snapshot at 10 s");
    step(&mut daemon, &clock, 9_999 * MS);
    assert_eq!(snapshot_sink(&daemon).delivered, 1, "a second snapshot before 20 s");

    // Shutdown waits for the writer: the file is there and whole.
    daemon.shutdown().expect("the final snapshot is written");
    assert_eq!(snapshot_sink(&daemon).delivered, 2);
    let bytes = std::fs::read(dir.path().join("map.snapshot")).expect("snapshot on disk");
    assert!(bytes.starts_with(b"TSPSNAP\0"), "not a snapshot");
}

#[test]
fn observed_cells_turn_stale_once_the_clock_passes_stale_after() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("stale");
    let planner = TestPlanner::open(&prefix);
    let mut camera = TestCamera::open(&prefix);
    let clock = ManualClock::starting_at(wall_ns());
    let mut daemon = build(&clock, &prefix, &dir.path().join("map.snapshot"));

    // The first keyframe, which the frame's update then builds on.
    step(&mut daemon, &clock, 1000 * MS);
    camera.send_valid(clock.wall_ns(), Pose::IDENTITY);
    daemon.cycle();
    let map = planner.latest_map().expect("the frame's update");
    assert_eq!(planner.applied(), (1, 1));
    let observed: Vec<usize> = (0..map.cells.len()).filter(|&i| map.cells[i].is_observed()).collect();
    assert!(!observed.is_empty(), "the frame observed no cell");
    let stale = |cells: &[terraspec_ipc::map::Cell]| {
        observed.iter().filter(|&&i| cells[i].flags & cell_flags::STALE != 0).count()
    };
    assert_eq!(stale(&map.cells), 0);

    // Keyframes 1, 2 and 3 s after the frame: at 3 s a cell is exactly stale-after old.
    for second in 1..=3 {
        step(&mut daemon, &clock, 1000 * MS);
        let keyframe = planner.latest_map().expect("a keyframe each second");
        assert_eq!(stale(&keyframe.cells), 0, "stale at {second} s of a 3 s stale-after");
    }
    step(&mut daemon, &clock, 1000 * MS);
    let keyframe = planner.latest_map().expect("the keyframe 4 s after the frame");
    assert_eq!(stale(&keyframe.cells), observed.len(), "observed cells not stale 4 s after the frame");
}
