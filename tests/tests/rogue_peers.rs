//! Rogue peers on the same host: well-formed messages that used to wipe, freeze or stall
//! the daemon, and services squatted before it starts. The test process is the rogue: it
//! publishes on the daemon's services like any other process. Each test shows the message
//! rejected with the right counter, the map kept, the daemon running, and the next good
//! frame fused (its stamp is the map's), or the daemon refusing to start with the
//! service and setting named.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::time::Duration;

use iceoryx2::prelude::*;
use terraspec_ipc::frame::{FrameRejection, Pose, PoseRejection};
use terraspec_ipc::map::Cell;
use terraspec_ipc::query::{QueryRequest, QueryStatus};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::StatsSample;
use terraspec_ipc::transport;
use terraspec_tests::ports::{MapCopy, TestCamera, TestPlanner, HEIGHT, WIDTH};
use terraspec_tests::{test_model, unique_prefix, wait_for, wall_ns, DaemonProcess, WATCHDOG};

/// Payload bytes of one tight RGB8 test frame.
const FULL: usize = (WIDTH * HEIGHT * 3) as usize;
/// One millisecond (ns).
const MS: u64 = 1_000_000;

/// A daemon with a planner and a camera on a fresh prefix.
struct Rig {
    _dir: tempfile::TempDir,
    daemon: DaemonProcess,
    planner: TestPlanner,
    camera: TestCamera,
    prefix: String,
}

impl Rig {
    fn start(test: &str) -> Rig {
        let dir = tempfile::tempdir().unwrap();
        let prefix = unique_prefix(test);
        let model = test_model();
        let snapshot = dir.path().join("map.snapshot");
        let args = ["--prefix", &prefix, "--model", model.to_str().unwrap(), "--snapshot", snapshot.to_str().unwrap()];
        let daemon = DaemonProcess::start(dir.path(), "d", &args);
        let planner = TestPlanner::open(&prefix);
        wait_for("the start-up map", WATCHDOG, || planner.latest_map());
        let camera = TestCamera::open(&prefix);
        Rig { _dir: dir, daemon, planner, camera, prefix }
    }

    /// Sends a good frame (pose at its stamp) and waits until the map carries its stamp.
    fn fuse_good(&mut self, stamp_ns: u64, pose: Pose) -> MapCopy {
        self.camera.send_valid(stamp_ns, pose);
        self.wait_fused(stamp_ns)
    }

    /// Waits until a published map carries `stamp_ns`.
    fn wait_fused(&self, stamp_ns: u64) -> MapCopy {
        wait_for("the good frame fused", WATCHDOG, || {
            self.planner.latest_map().filter(|m| m.header.stamp_ns == stamp_ns)
        })
    }

    /// Waits for a stats report that satisfies `ok`.
    fn stats_until(&self, what: &str, ok: impl Fn(&StatsSample) -> bool) -> StatsSample {
        wait_for(what, WATCHDOG, || self.planner.latest_stats().filter(|s| ok(s)))
    }

    /// The map is as it was: no map was published since, or the one published is equal
    /// but for what ageing changes between keyframes.
    fn assert_map_kept(&self, before: &MapCopy) {
        if let Some(after) = self.planner.latest_map() {
            assert_eq!(after.cells.len(), before.cells.len());
            let changed = after.cells.iter().zip(&before.cells).filter(|(a, b)| !a.same_but_age(b)).count();
            assert_eq!(changed, 0, "a rejected message changed {changed} cells of the map");
        }
    }
}

fn observed(cells: &[Cell]) -> usize {
    cells.iter().filter(|c| c.observations > 0).count()
}

#[test]
fn poses_at_the_edge_of_f64_are_rejected_and_the_map_survives() {
    let mut rig = Rig::start("huge-pose");
    let before = rig.fuse_good(wall_ns(), Pose::IDENTITY);
    assert!(observed(&before.cells) > 0, "the good frame observed no cells");
    // Frames carrying their own camera pose far beyond any map: -1e19 wiped the map, and
    // just below -2.3e18 made the window loop for ages.
    for x in [-1e19, -2.31e18, f64::MAX] {
        let stamp = wall_ns();
        let mut header = rig.camera.header(stamp);
        header.camera_pose_valid = 1;
        header.camera_pose = Pose { x, ..Pose::IDENTITY };
        rig.camera.send(header, FULL);
        std::thread::sleep(Duration::from_millis(20));
    }
    // A localiser that sends -DBL_MAX for "unknown".
    rig.camera.pose(wall_ns(), Pose { y: -f64::MAX, ..Pose::IDENTITY });
    let stats = rig.stats_until("the huge poses counted", |s| {
        s.rejected_for(FrameRejection::PoseRange) == 3 && s.pose_rejected_for(PoseRejection::Range) == 1
    });
    assert_eq!(stats.frames_processed, 1, "{stats:?}");
    assert!(rig.daemon.is_running());
    rig.assert_map_kept(&before);
    let after = rig.fuse_good(wall_ns(), Pose::IDENTITY);
    assert!(observed(&after.cells) >= observed(&before.cells), "the map was cleared");
}

#[test]
fn a_stamp_from_the_future_is_rejected_and_holds_nothing_back() {
    let mut rig = Rig::start("future");
    let before = rig.fuse_good(wall_ns(), Pose::IDENTITY);
    let future = wall_ns() + 3_600_000 * MS;
    rig.camera.pose(future, Pose::IDENTITY);
    let mut header = rig.camera.header(future);
    header.camera_pose_valid = 1;
    header.camera_pose = Pose::IDENTITY;
    rig.camera.send(header, FULL);
    rig.stats_until("the future stamps counted", |s| {
        s.rejected_for(FrameRejection::FutureStamp) == 1 && s.pose_rejected_for(PoseRejection::FutureStamp) == 1
    });
    rig.assert_map_kept(&before);
    // The very next good frame is fused: neither intake nor the pose buffer kept the hour.
    rig.fuse_good(wall_ns(), Pose::IDENTITY);
    assert!(rig.daemon.is_running());
}

#[test]
fn a_camera_restarted_on_an_earlier_clock_is_followed() {
    let mut rig = Rig::start("restart");
    // The camera's clock runs 0.8 s ahead of the host (within the lead limit); it knows
    // its own pose, so the localiser's clock is not involved...
    let ahead = wall_ns() + 800 * MS;
    let mut header = rig.camera.header(ahead);
    header.camera_pose_valid = 1;
    header.camera_pose = Pose::IDENTITY;
    rig.camera.send(header, FULL);
    let first = rig.wait_fused(ahead);
    // ...then it restarts (sequence from 1) on the host's clock, earlier than its last frame.
    rig.camera = TestCamera::open(&rig.prefix);
    let now = wall_ns();
    let after = rig.fuse_good(now, Pose::planar(0.5, 0.0, 0.0));
    assert!(after.header.stamp_ns < first.header.stamp_ns, "the map clock did not follow the camera back");
    let s = rig.stats_until("the reset counted", |s| s.intake_resets >= 1);
    assert_eq!(s.rejected_for(FrameRejection::Stamp), 0, "{s:?}");
}

#[test]
fn a_clock_that_jumps_back_without_a_restart_resets_intake_after_a_run_of_rejections() {
    let mut rig = Rig::start("clock-back");
    let host = wall_ns();
    let ahead = host + 900 * MS;
    let first = rig.fuse_good(ahead, Pose::IDENTITY);
    // Same camera, sequence going on, clock back on the host's (stamped from `host`, so
    // they stay behind `first` however slowly this machine runs): rejected as `stamp`
    // until the run of rejections resets intake (30 by default), then followed.
    let mut last = 0;
    for i in 0..40 {
        last = host + i * 5 * MS;
        rig.camera.send_valid(last, Pose::IDENTITY);
        std::thread::sleep(Duration::from_millis(5));
    }
    let s = rig.stats_until("the reset", |s| s.intake_resets >= 1);
    assert!(s.rejected_for(FrameRejection::Stamp) >= 1, "{s:?}");
    let map = rig.wait_fused(last);
    assert!(map.header.stamp_ns < first.header.stamp_ns);
}

#[test]
fn a_frame_ahead_of_the_newest_pose_waits_for_its_bracketing_pose() {
    let mut rig = Rig::start("pose-lead");
    let t0 = wall_ns();
    rig.fuse_good(t0, Pose::IDENTITY);
    // The newest pose is 200 ms older than the frame: more than the 50 ms lead, so the
    // frame waits rather than take a pose 200 ms stale...
    let t1 = wall_ns();
    rig.camera.pose(t1, Pose::IDENTITY);
    let t2 = t1 + 200 * MS;
    let header = rig.camera.header(t2);
    rig.camera.send(header, FULL);
    std::thread::sleep(Duration::from_millis(15));
    // ...for the pose that brackets it: the robot moved 1 m in 210 ms.
    rig.camera.pose(t2 + 10 * MS, Pose::planar(1.0, 0.0, 0.0));
    let map = rig.wait_fused(t2);
    let expected_x = 200.0 / 210.0;
    assert!((map.header.robot_x - expected_x).abs() < 1e-3, "robot at {} instead of {expected_x}", map.header.robot_x);
    // A frame whose bracketing pose never comes is rejected once the wait is over.
    let header = rig.camera.header(t2 + 300 * MS);
    rig.camera.send(header, FULL);
    let s = rig.stats_until("the unbracketed frame rejected", |s| s.rejected_for(FrameRejection::PoseLead) == 1);
    assert_eq!(s.rejected_for(FrameRejection::NoPose), 0, "{s:?}");
    assert!(rig.daemon.is_running());
}

#[test]
fn a_frame_that_overtakes_its_pose_after_a_pause_waits_for_it() {
    let mut rig = Rig::start("overtaken");
    rig.fuse_good(wall_ns(), Pose::IDENTITY);
    // After a pause longer than the pose gap limit, the frame arrives before its own pose
    // (as it can when the camera and the localiser are separate processes): it waits for
    // the pose instead of being rejected as having none (a CI run once lost a frame so).
    std::thread::sleep(Duration::from_millis(700));
    let stamp = wall_ns();
    let header = rig.camera.header(stamp);
    rig.camera.send(header, FULL);
    std::thread::sleep(Duration::from_millis(15));
    rig.camera.pose(stamp, Pose::planar(0.5, 0.0, 0.0));
    let map = rig.wait_fused(stamp);
    assert!((map.header.robot_x - 0.5).abs() < 1e-9, "robot at {}", map.header.robot_x);
    let s = rig.stats_until("the frame counted", |s| s.frames_processed == 2);
    assert_eq!(s.rejected_total(), 0, "{s:?}");
}

#[test]
fn a_sequence_at_u64_max_does_not_overflow_the_gap_count() {
    let mut rig = Rig::start("sequence");
    let stamp = wall_ns();
    rig.camera.pose(stamp, Pose::IDENTITY);
    let mut header = rig.camera.header(stamp);
    header.sequence = u64::MAX;
    rig.camera.send(header, FULL);
    rig.wait_fused(stamp);
    // The next frame counts from 1 again, as a restarted camera does.
    let next = wall_ns();
    rig.camera.pose(next, Pose::IDENTITY);
    let mut header = rig.camera.header(next);
    header.sequence = 1;
    rig.camera.send(header, FULL);
    rig.wait_fused(next);
    assert!(rig.daemon.is_running());
}

#[test]
fn a_nan_query_is_a_bad_request_and_a_far_one_is_outside() {
    let mut rig = Rig::start("nan-query");
    rig.fuse_good(wall_ns(), Pose::IDENTITY);
    let ask = |x: f64, y: f64| rig.planner.ask(QueryRequest::world(x, y), WATCHDOG).expect("an answer").status;
    assert_eq!(ask(f64::NAN, 0.0), QueryStatus::BadRequest as u32);
    assert_eq!(ask(0.0, f64::NEG_INFINITY), QueryStatus::BadRequest as u32);
    assert_eq!(ask(1e300, -1e300), QueryStatus::OutsideMap as u32);
    assert_eq!(ask(0.3, 0.3), QueryStatus::Ok as u32);
    rig.stats_until("bad queries counted", |s| s.queries_bad == 2 && s.queries_served >= 4);
    assert!(rig.daemon.is_running());
}

/// The `i`-th pose of a rogue localiser's flood: stamped 1…1000 ns, far behind any real pose.
fn stale_pose(i: u64) -> terraspec_ipc::frame::PoseStamped {
    terraspec_ipc::frame::PoseStamped {
        version: terraspec_ipc::IPC_VERSION,
        sequence: 0,
        stamp_ns: 1 + i % 1000,
        pose: Pose::IDENTITY,
    }
}

/// A thread that publishes `poses(0)`, `poses(1)`, … on `prefix`'s pose service as fast as
/// the host allows until `stop` is set; it returns how many it sent.
fn flood_poses(
    prefix: &str,
    stop: &std::sync::Arc<std::sync::atomic::AtomicBool>,
    poses: fn(u64) -> terraspec_ipc::frame::PoseStamped,
) -> std::thread::JoinHandle<u64> {
    let (prefix, stop) = (prefix.to_string(), std::sync::Arc::clone(stop));
    std::thread::spawn(move || {
        let node = transport::create_node("rogue-poses").unwrap();
        let service = transport::poses(&node, &ServiceNames::new(&prefix).pose()).unwrap();
        let publisher = service.publisher_builder().create().unwrap();
        let mut sent = 0u64;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            let _ = publisher.send_copy(poses(sent));
            sent += 1;
        }
        sent
    })
}

#[test]
fn a_pose_flood_does_not_stall_frames() {
    let mut rig = Rig::start("pose-flood");
    rig.fuse_good(wall_ns(), Pose::IDENTITY);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    // Out-of-order poses as fast as the host allows: all are refused, none stall.
    let flood = flood_poses(&rig.prefix, &stop, stale_pose);
    let mut last = 0;
    for _ in 0..10 {
        last = wall_ns();
        let mut header = rig.camera.header(last);
        header.camera_pose_valid = 1;
        header.camera_pose = Pose::IDENTITY;
        rig.camera.send(header, FULL);
        std::thread::sleep(Duration::from_millis(100));
    }
    let map = rig.wait_fused(last);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let sent = flood.join().unwrap();
    assert!(sent > 10_000, "the flood sent only {sent} poses");
    assert_eq!(map.header.stamp_ns, last);
    let s = rig.stats_until("the flood counted", |s| s.poses_received > 10_000);
    assert!(s.frames_processed >= 5, "frames stalled under the pose flood: {s:?}");
    assert!(rig.daemon.is_running());
}

/// Fuses good frames with the robot standing at `pose` for about half a second, so the
/// motion gates have a history; returns the last map.
fn stand(rig: &mut Rig, pose: Pose) -> MapCopy {
    let mut map = rig.fuse_good(wall_ns(), pose);
    for _ in 0..5 {
        std::thread::sleep(Duration::from_millis(100));
        map = rig.fuse_good(wall_ns(), pose);
    }
    map
}

#[test]
fn an_impossible_pose_inside_the_bounds_is_rejected_and_the_window_holds() {
    let mut rig = Rig::start("far-pose");
    let before = stand(&mut rig, Pose::IDENTITY);
    assert!(observed(&before.cells) > 0, "the good frames observed no cells");
    // 900 km away, inside intake.max-pose-abs-m (1000 km): one frame carrying it as its
    // own camera pose, then three base poses there. Before the motion gates, each wiped
    // most of the map (the window jumped and the epoch changed).
    let far = Pose { x: -9e5, ..Pose::IDENTITY };
    let mut header = rig.camera.header(wall_ns());
    header.camera_pose_valid = 1;
    header.camera_pose = far;
    rig.camera.send(header, FULL);
    for _ in 0..3 {
        std::thread::sleep(Duration::from_millis(10));
        rig.camera.pose(wall_ns(), far);
    }
    let s = rig.stats_until("the far poses counted", |s| {
        s.rejected_for(FrameRejection::Motion) == 1 && s.pose_rejected_for(PoseRejection::Speed) == 3
    });
    assert_eq!(s.intake_resets, 0, "{s:?}");
    rig.assert_map_kept(&before);
    let after = rig.fuse_good(wall_ns(), Pose::IDENTITY);
    assert_eq!(after.header.epoch, before.header.epoch, "the window jumped");
    assert!(observed(&after.cells) >= observed(&before.cells), "the map was cleared");
    assert!(rig.daemon.log_text().contains("implausible motion rejected"), "nothing was logged");
}

#[test]
fn a_relocalisation_that_persists_is_followed_once_and_logged_with_its_distance() {
    let mut rig = Rig::start("relocalise");
    stand(&mut rig, Pose::IDENTITY);
    // The localiser relocalises 50 m away and stays there: its poses are rejected until
    // they have agreed for intake.relocalise-after-ms (1 s), then followed.
    let there = Pose { x: 50.0, ..Pose::IDENTITY };
    for _ in 0..30 {
        rig.camera.pose(wall_ns(), there);
        std::thread::sleep(Duration::from_millis(50));
    }
    let after = rig.fuse_good(wall_ns(), there);
    assert!((after.header.robot_x - 50.0).abs() < 1.0, "the window did not follow: {:?}", after.header.robot_x);
    let s = rig.stats_until("the relocalisation counted", |s| s.intake_resets >= 1);
    assert_eq!(s.intake_resets, 1, "{s:?}");
    assert!(s.pose_rejected_for(PoseRejection::Speed) >= 10, "{s:?}");
    let log = rig.daemon.log_text();
    let lines: Vec<&str> = log.lines().filter(|l| l.contains("relocalised")).collect();
    assert_eq!(lines.len(), 1, "{log}");
    assert!(lines[0].contains("distance_m") && lines[0].contains("50"), "{log}");
}

/// Frames processed while a rogue floods the pose service with `poses` (as fast as the
/// host allows) and the camera sends 20 good frames at 10 Hz, each with its base pose;
/// returns the stats afterwards.
fn frames_under_pose_flood(test: &str, poses: fn(u64) -> terraspec_ipc::frame::PoseStamped) -> StatsSample {
    let mut rig = Rig::start(test);
    rig.fuse_good(wall_ns(), Pose::IDENTITY);
    let start = rig.stats_until("the first frame counted", |s| s.frames_processed >= 1).frames_processed;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flood = flood_poses(&rig.prefix, &stop, poses);
    for _ in 0..20 {
        rig.camera.send_valid(wall_ns(), Pose::IDENTITY);
        std::thread::sleep(Duration::from_millis(100));
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let sent = flood.join().unwrap();
    assert!(sent > 10_000, "the flood sent only {sent} poses");
    std::thread::sleep(Duration::from_millis(300));
    let mut s = rig.stats_until("the flood counted", |s| s.poses_received > 10_000);
    s.frames_processed -= start;
    assert!(rig.daemon.is_running());
    s
}

#[test]
fn a_flood_of_stale_poses_is_dropped_without_resets_and_frames_keep_flowing() {
    // Poses stamped 1…1000 ns, against a control flood of invalid poses at the same rate.
    fn invalid(i: u64) -> terraspec_ipc::frame::PoseStamped {
        terraspec_ipc::frame::PoseStamped { version: 0, ..stale_pose(i) }
    }
    let control = frames_under_pose_flood("flood-control", invalid);
    let flooded = frames_under_pose_flood("flood-stale", stale_pose);
    assert_eq!(flooded.intake_resets, 0, "stale poses reset the pose buffer: {flooded:?}");
    assert!(flooded.pose_rejected_for(PoseRejection::Stale) > 10_000, "{flooded:?}");
    assert!(
        flooded.frames_processed * 10 >= control.frames_processed * 8,
        "frames processed under the stale flood {} < 80 % of the control's {}",
        flooded.frames_processed,
        control.frames_processed
    );
    assert_eq!(flooded.rejected_for(FrameRejection::NoPose), 0, "{flooded:?}");
}

#[test]
fn rejected_frames_never_reset_intake_and_warnings_are_rate_limited() {
    let mut rig = Rig::start("reject-flood");
    let before = rig.fuse_good(wall_ns(), Pose::IDENTITY);
    // 100 frames of another IPC version claiming a fresh camera's sequence, at 50 Hz: each
    // used to run the "camera restarted" reset (one WARN line each) before its header was
    // judged.
    for _ in 0..100 {
        let mut header = rig.camera.header(wall_ns());
        header.version = terraspec_ipc::IPC_VERSION + 1;
        header.sequence = 1;
        rig.camera.send(header, FULL);
        std::thread::sleep(Duration::from_millis(20));
    }
    let s = rig.stats_until("the bad frames counted", |s| s.rejected_for(FrameRejection::Version) == 100);
    assert_eq!(s.intake_resets, 0, "{s:?}");
    rig.assert_map_kept(&before);
    rig.fuse_good(wall_ns(), Pose::IDENTITY);
    let log = rig.daemon.log_text();
    assert_eq!(log.matches("intake reset").count(), 0, "{log}");
    let warnings = log.lines().filter(|l| l.contains("WARN")).count();
    assert!(warnings <= 2, "{warnings} warnings for 100 rejected frames in 2 s:\n{log}");
}

/// Starts a daemon on `prefix` that must refuse to start; returns its log.
fn refused_start(prefix: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let model = test_model();
    let snapshot = dir.path().join("map.snapshot");
    let args = ["--prefix", prefix, "--model", model.to_str().unwrap(), "--snapshot", snapshot.to_str().unwrap()];
    let mut daemon = DaemonProcess::start(dir.path(), "d", &args);
    let code = daemon.wait_exit(WATCHDOG);
    let log = daemon.log_text();
    assert_ne!(code, Some(0), "the daemon started on a squatted service:\n{log}");
    log
}

#[test]
fn a_map_service_squatted_with_other_limits_stops_the_daemon_by_name() {
    let prefix = unique_prefix("squat-map");
    let map_name = ServiceNames::new(&prefix).map();
    let node = transport::create_node("squatter").unwrap();
    // What a squatter does: create the map first, allowing itself a publisher beside the daemon.
    let _squatted = node
        .service_builder(&ServiceName::new(&map_name).unwrap())
        .publish_subscribe::<[Cell]>()
        .user_header::<terraspec_ipc::map::MapHeader>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(transport::MAP.buffer)
        .subscriber_max_borrowed_samples(transport::MAP.borrowed)
        .history_size(transport::MAP.history)
        .max_publishers(2)
        .max_subscribers(transport::MAP.subscribers)
        .max_nodes(transport::MAX_NODES)
        .create()
        .unwrap();
    let log = refused_start(&prefix);
    assert!(log.contains(&format!("service '{map_name}'")) && log.contains("max_publishers = 2"), "{log}");
}

#[test]
fn a_taken_publisher_or_server_slot_stops_the_daemon_by_name() {
    let prefix = unique_prefix("squat-slot");
    let names = ServiceNames::new(&prefix);
    let node = transport::create_node("squatter").unwrap();
    let map = transport::map(&node, &names.map()).unwrap();
    let _publisher = map.publisher_builder().create().unwrap();
    let log = refused_start(&prefix);
    assert!(log.contains(&format!("service '{}'", names.map())) && log.contains("only publisher slot"), "{log}");
    drop(_publisher);

    let query = transport::query(&node, &names.query()).unwrap();
    let _server = query.server_builder().create().unwrap();
    let log = refused_start(&prefix);
    assert!(log.contains(&format!("service '{}'", names.query())) && log.contains("only server slot"), "{log}");
}

#[test]
fn lying_and_flooding_contact_peers_are_counted_and_an_honest_wheel_still_measures() {
    use terraspec_ipc::contact::{contact_flags, ContactRejection, ContactSample};
    use terraspec_ipc::map::provenance;
    let mut rig = Rig::start("contacts");
    rig.fuse_good(wall_ns(), Pose::IDENTITY);
    let node = transport::create_node("rogue-contacts").unwrap();
    let service = transport::contacts(&node, &ServiceNames::new(&rig.prefix).contact()).unwrap();
    let publisher = service.publisher_builder().create().unwrap();
    // Behind the robot, where the camera never looks: the cell is known from contacts alone.
    let (x, y) = (-2.1, 0.1);
    let sample = |source: u32, stamp_ns: u64| ContactSample {
        version: terraspec_ipc::IPC_VERSION,
        source,
        stamp_ns,
        x,
        y,
        friction: 0.6,
        friction_var: 4e-4,
        flags: contact_flags::FRICTION,
        ..ContactSample::default()
    };
    let t0 = wall_ns();
    let lies = [
        (ContactSample { version: 1, ..sample(0, t0) }, ContactRejection::Version),
        (ContactSample { flags: 0, ..sample(0, t0) }, ContactRejection::Flags),
        (ContactSample { friction: f32::NAN, ..sample(0, t0) }, ContactRejection::Invalid),
        (ContactSample { friction_var: -1.0, ..sample(0, t0) }, ContactRejection::Invalid),
        (ContactSample { x: 1e19, ..sample(0, t0) }, ContactRejection::Range),
        (ContactSample { stamp_ns: 0, ..sample(0, t0) }, ContactRejection::Stamp),
        (ContactSample { stamp_ns: t0 + 3_600_000 * MS, ..sample(0, t0) }, ContactRejection::FutureStamp),
        (
            ContactSample { flags: contact_flags::SLIP, slip_ratio: 0.001, normal_load_n: 500.0, ..sample(0, t0) },
            ContactRejection::Unobservable,
        ),
    ];
    for (lie, _) in &lies {
        publisher.send_copy(*lie).unwrap();
    }
    // The honest wheel (source 0) sends ten samples; a rogue invents a thousand wheels, one
    // sample each, elsewhere: seven fill the remaining source slots, the rest are refused.
    for i in 0..10 {
        publisher.send_copy(sample(0, t0 + (i + 1) * MS)).unwrap();
    }
    for id in 0..1000u32 {
        publisher.send_copy(ContactSample { x: 5.0, ..sample(100 + id, t0 + 20 * MS) }).unwrap();
        if id % 200 == 199 {
            // The contact service buffers 256 samples: let the daemon drain it.
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let total = (lies.len() + 10 + 1000) as u64;
    let s = rig.stats_until("every contact counted", |s| s.contacts_received >= total);
    assert_eq!(s.contacts_received, total, "{s:?}");
    let rejected = |r: ContactRejection| s.contact_rejected[r as usize];
    for reason in [ContactRejection::Version, ContactRejection::Flags, ContactRejection::Range] {
        assert_eq!(rejected(reason), 1, "{}: {s:?}", reason.name());
    }
    assert_eq!(rejected(ContactRejection::Invalid), 2);
    assert_eq!(rejected(ContactRejection::Stamp), 1);
    assert_eq!(rejected(ContactRejection::FutureStamp), 1);
    assert_eq!(rejected(ContactRejection::Unobservable), 1);
    assert_eq!(rejected(ContactRejection::Rate), 1000 - 7, "only contact.max-sources (8) sources get state");
    let map = wait_for("the honest wheel's cell measured", WATCHDOG, || {
        rig.planner.latest_map().filter(|m| {
            let i = m.header.cell_index(x, y).expect("inside the map");
            m.cells[i].measurements == 10
        })
    });
    let cell = map.cells[map.header.cell_index(x, y).unwrap()];
    assert!(cell.provenance & provenance::MEASURED != 0 && cell.provenance & provenance::SEEN == 0, "{cell:?}");
    assert!((cell.friction_mean - 0.6).abs() < 1e-3, "{cell:?}");
    // One wheel's samples share its calibration error: the std does not shrink below it.
    assert!((0.019..0.03).contains(&cell.friction_std), "{cell:?}");
    assert!(rig.daemon.is_running());
}

#[test]
fn messages_overwritten_before_the_daemon_reads_them_are_counted_exactly() {
    use terraspec_ipc::contact::{contact_flags, ContactRejection, ContactSample};
    use terraspec_ipc::frame::PoseStamped;
    use terraspec_ipc::ports::Writer;
    let mut rig = Rig::start("overwritten");
    rig.fuse_good(wall_ns(), Pose::IDENTITY);
    let names = ServiceNames::new(&rig.prefix);
    let node = transport::create_node("burst").unwrap();
    let before = rig.stats_until("a report", |_| true);
    let poses = Writer::<PoseStamped>::open(&node, &names).unwrap();
    let contacts = Writer::<ContactSample>::open(&node, &names).unwrap();
    let t0 = wall_ns();
    let send = |i: u64| {
        let stamp_ns = t0 + i * 1_000;
        let pose = PoseStamped { version: terraspec_ipc::IPC_VERSION, stamp_ns, pose: Pose::IDENTITY, sequence: 0 };
        poses.send(pose).unwrap();
        let sample = ContactSample {
            version: terraspec_ipc::IPC_VERSION,
            stamp_ns,
            x: 0.1,
            y: 0.1,
            friction: 0.6,
            friction_var: 4e-4,
            flags: contact_flags::FRICTION,
            ..ContactSample::default()
        };
        contacts.send(sample).unwrap();
    };
    // The daemon counts a writer's losses from the first message it read from it (one that
    // starts after its writers lost nothing), so each writer is heard once first...
    send(0);
    rig.stats_until("the first pose and contact read", |s| {
        s.poses_received > before.poses_received && s.contacts_received > before.contacts_received
    });
    // ...then sends far more than the 256-sample receive buffers, as fast as it can: the
    // daemon drains a capped number per cycle, so most are overwritten in shared memory.
    const SENT: u64 = 5001;
    for i in 1..SENT {
        send(i);
    }
    // Every message sent was either read or counted as lost: nothing vanishes uncounted.
    let accounted = |s: &StatsSample| {
        let poses = s.poses_received - before.poses_received + s.pose_rejected_for(PoseRejection::Overwritten)
            - before.pose_rejected_for(PoseRejection::Overwritten);
        let contacts = s.contacts_received - before.contacts_received
            + s.contact_rejected[ContactRejection::Overwritten as usize]
            - before.contact_rejected[ContactRejection::Overwritten as usize];
        (poses, contacts)
    };
    // The daemon drains what is left within a few cycles; then the counts must add up.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let mut s = before;
    while std::time::Instant::now() < deadline && accounted(&s) != (SENT, SENT) {
        std::thread::sleep(Duration::from_millis(200));
        s = rig.planner.latest_stats().unwrap_or(s);
    }
    assert_eq!(accounted(&s), (SENT, SENT), "(poses, contacts) read or counted lost: {s:?}");
    assert!(s.pose_rejected_for(PoseRejection::Overwritten) > 0, "the burst overflowed nothing: {s:?}");
    assert!(s.contact_rejected[ContactRejection::Overwritten as usize] > 0, "{s:?}");
    // The daemon goes on: the next good frame is fused.
    rig.fuse_good(wall_ns(), Pose::IDENTITY);
}
