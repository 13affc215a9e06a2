//! Lying frames from a real publisher, and overload: every bad frame is rejected and
//! counted by reason with the map untouched; under a flood the newest frame wins, memory
//! stays bounded and `received = processed + dropped + rejected`.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::time::{Duration, Instant};

use terraspec_ipc::frame::{FrameHeader, FrameRejection, PixelFormat, Pose};
use terraspec_ipc::stats::MAX_FRAME_REJECTIONS;
use terraspec_tests::ports::{TestCamera, TestPlanner, HEIGHT, WIDTH};
use terraspec_tests::{rss_kb, test_model, unique_prefix, wait_for, wall_ns, DaemonProcess, WATCHDOG};

/// Payload bytes of one tight RGB8 test frame.
const FULL: usize = (WIDTH * HEIGHT * 3) as usize;

/// A header change that must be rejected for `reason`, and the payload length to send.
type Lie = (FrameRejection, Box<dyn Fn(&mut FrameHeader) -> usize>);

fn start(dir: &std::path::Path, prefix: &str) -> DaemonProcess {
    let model = test_model();
    let snapshot = dir.join("s").display().to_string();
    DaemonProcess::start(dir, "d", &["--prefix", prefix, "--model", model.to_str().unwrap(), "--snapshot", &snapshot])
}

#[test]
fn lying_headers_are_rejected_by_reason_and_leave_the_map_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("lies");
    let mut daemon = start(dir.path(), &prefix);
    let planner = TestPlanner::open(&prefix);
    let fresh = wait_for("the start-up map", WATCHDOG, || planner.latest_map());
    let mut cam = TestCamera::open(&prefix);
    let mut sent = 0u64;
    // Each lie is sent with a valid pose available, so only the header is at fault.
    let lies: Vec<Lie> = vec![
        (
            FrameRejection::Size,
            Box::new(|h| {
                h.height = HEIGHT + 1;
                FULL
            }),
        ),
        (
            FrameRejection::Dimensions,
            Box::new(|h| {
                h.width = 0;
                FULL
            }),
        ),
        (
            FrameRejection::Dimensions,
            Box::new(|h| {
                h.width = 100_000;
                h.stride = 300_000;
                FULL
            }),
        ),
        (
            FrameRejection::PixelFormat,
            Box::new(|h| {
                h.pixel_format = 99;
                FULL
            }),
        ),
        (
            FrameRejection::Stride,
            Box::new(|h| {
                h.stride = WIDTH * 3 - 1;
                FULL
            }),
        ),
        (
            FrameRejection::Pose,
            Box::new(|h| {
                h.camera_pose_valid = 1;
                h.camera_pose = Pose { x: f64::NAN, ..Pose::IDENTITY };
                FULL
            }),
        ),
        (
            FrameRejection::Version,
            Box::new(|h| {
                h.version = 77;
                FULL
            }),
        ),
        (
            FrameRejection::Size,
            Box::new(|h| {
                h.pixel_format = PixelFormat::Rgba8 as u32;
                h.stride = WIDTH * 4;
                FULL
            }),
        ),
    ];
    let mut expected = [0u64; MAX_FRAME_REJECTIONS];
    for _ in 0..3 {
        for (reason, lie) in &lies {
            let stamp = wall_ns();
            cam.pose(stamp, Pose::IDENTITY);
            let mut header = cam.header(stamp);
            let len = lie(&mut header);
            cam.send(header, len);
            expected[*reason as usize] += 1;
            sent += 1;
            std::thread::sleep(Duration::from_millis(30));
        }
    }
    // A frame further past the last pose than the gap limit (but within the stamp lead
    // over the clock) has no pose to interpolate.
    let mut header = cam.header(wall_ns() + 900_000_000);
    header.camera_pose_valid = 0;
    cam.send(header, FULL);
    expected[FrameRejection::NoPose as usize] += 1;
    sent += 1;
    // The last frame waits up to `intake.pose-wait-ms` for a pose after it is received, so
    // wait until every received frame is decided, not only received (regression: on a slow
    // machine the stats were published while it still waited).
    let stats = wait_for("every bad frame counted", WATCHDOG, || {
        planner.latest_stats().filter(|s| {
            s.frames_received == sent && s.frames_received == s.frames_processed + s.frames_dropped + s.rejected_total()
        })
    });
    assert_eq!(stats.rejected, expected, "rejections by reason");
    assert_eq!(stats.frames_processed, 0);
    assert!(daemon.is_running());
    let after = planner.latest_map().unwrap_or(fresh.clone());
    assert_eq!(after.cells, fresh.cells, "a rejected frame changed the map");
    // The daemon still takes good frames, also after a pause longer than the pose gap limit
    // (regression: a pose at the frame's own stamp was refused when the previous one was old).
    std::thread::sleep(Duration::from_millis(600));
    cam.send_valid(wall_ns(), Pose::IDENTITY);
    wait_for("a good frame after the lies", WATCHDOG, || planner.latest_stats().filter(|s| s.frames_processed == 1));
}

#[test]
fn a_flood_keeps_memory_bounded_processes_the_newest_frame_and_accounts_for_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("flood");
    let daemon = start(dir.path(), &prefix);
    // A planner that subscribes and never reads.
    let _lazy = TestPlanner::open(&prefix);
    let planner = TestPlanner::open(&prefix);
    wait_for("the start-up map", WATCHDOG, || planner.latest_map());
    let mut cam = TestCamera::open(&prefix);
    let flood = |cam: &mut TestCamera, for_: Duration| {
        let start = Instant::now();
        let mut last = 0;
        while start.elapsed() < for_ {
            last = wall_ns();
            cam.send_valid(last, Pose::planar(0.0, 0.0, 0.0));
            // ~100 frames/s: several times what the daemon fuses on two cores.
            std::thread::sleep(Duration::from_millis(10));
        }
        last
    };
    flood(&mut cam, Duration::from_secs(4));
    let warm = rss_kb(daemon.pid());
    let last_stamp = flood(&mut cam, Duration::from_secs(8));
    let end = rss_kb(daemon.pid());
    assert!(end < warm + warm / 10, "resident memory grew from {warm} kB to {end} kB under the flood");
    // The newest frame is the one fused last.
    wait_for("the newest frame fused", WATCHDOG, || planner.latest_map().filter(|m| m.header.stamp_ns == last_stamp));
    let s = wait_for("final stats", WATCHDOG, || {
        std::thread::sleep(Duration::from_millis(1100));
        planner.latest_stats()
    });
    assert!(s.frames_dropped + s.frames_overwritten > 0, "a flood at several times capacity dropped nothing: {s:?}");
    assert_eq!(s.frames_received, s.frames_processed + s.frames_dropped + s.rejected_total(), "{s:?}");
}
