//! A hostile process floods the daemon's `<prefix>/remote` intake directly (no fleet
//! process in between) with one-cell messages, valid and broken by every reason the daemon
//! judges, while a camera keeps sending frames: every message the daemon takes is counted
//! once (fused or refused by reason), the camera's frames keep being fused, the daemon's own
//! cells stay its own, and none of the flood comes back out as own evidence.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use terraspec_ipc::evidence::{EvidenceCell, EvidenceHeader, EvidenceKind, RemoteRejection};
use terraspec_ipc::frame::Pose;
use terraspec_ipc::map::{provenance, MapHeader};
use terraspec_ipc::ports::{EvidenceReader, EvidenceRoute, EvidenceWriter};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::create_node;
use terraspec_ipc::{encode_name, IPC_VERSION};
use terraspec_tests::ports::{TestCamera, TestPlanner};
use terraspec_tests::{test_model, unique_prefix, wait_for, wall_ns, DaemonProcess, WATCHDOG};

/// How long the flood runs.
const FLOOD: Duration = Duration::from_secs(4);

/// The `i`-th message of the flood, for a daemon whose map is `map`: one in eight is valid,
/// each other is broken for one [`RemoteRejection`] reason.
fn message(i: u64, map: &MapHeader) -> (EvidenceHeader, EvidenceCell) {
    let header = EvidenceHeader {
        kind: EvidenceKind::Update as u32,
        epoch: 1,
        sequence: i + 1,
        resolution: map.resolution,
        class_count: map.class_count,
        condition_count: map.condition_count,
        class_names: map.class_names,
        condition_names: map.condition_names,
        robot: encode_name("rogue"),
        ..EvidenceHeader::default()
    };
    // A row of seven cells from the window's corner, behind the robot and its camera.
    let (gx, gy) = corner(map);
    let mut cell = EvidenceCell {
        gx: gx + (i % 7) as i32,
        gy,
        friction_mean: 0.4,
        friction_std: 0.1,
        evidence: 2.0,
        observed_age_ms: 10,
        class_id: 0,
        condition_id: 0,
        provenance: provenance::SEEN,
        ..EvidenceCell::default()
    };
    cell.class_probs[0] = 1.0;
    cell.condition_probs[0] = 1.0;
    match i % 8 {
        0 => (EvidenceHeader { version: IPC_VERSION + 1, ..header }, cell),
        1 => (EvidenceHeader { trust: f32::NAN, ..header }, cell),
        2 => (EvidenceHeader { class_count: map.class_count + 1, ..header }, cell),
        3 => (EvidenceHeader { resolution: map.resolution * 2.0, ..header }, cell),
        4 => (header, EvidenceCell { friction_mean: f32::INFINITY, ..cell }),
        5 => (header, EvidenceCell { gx: i32::MAX - 5, ..cell }),
        // Older than the message before it.
        6 => (EvidenceHeader { sequence: 1, ..header }, cell),
        _ => (header, cell),
    }
}

/// The world cell at the corner of `map`'s window (its origin).
fn corner(map: &MapHeader) -> (i32, i32) {
    let r = f64::from(map.resolution);
    (((map.origin_x + 0.5 * r) / r).floor() as i32, ((map.origin_y + 0.5 * r) / r).floor() as i32)
}

/// Cells of `map` the daemon saw itself.
fn own_cells(map: &terraspec_tests::ports::MapCopy) -> usize {
    map.cells.iter().filter(|c| c.provenance & provenance::SEEN != 0).count()
}

/// Sends the flood on `prefix`'s remote intake until `stop`; returns how many it sent.
fn flood(prefix: &str, map: &MapHeader, stop: &AtomicBool) -> u64 {
    let node = create_node("remote-flood-rogue").unwrap();
    let writer = EvidenceWriter::open(&node, &ServiceNames::new(prefix), EvidenceRoute::Remote, 1).unwrap();
    let mut sent = 0;
    while !stop.load(Ordering::Relaxed) {
        let (header, cell) = message(sent, map);
        writer.send(header, &[cell]).unwrap();
        sent += 1;
        if sent % 64 == 0 {
            writer.update_connections().unwrap();
        }
    }
    sent
}

#[test]
fn a_flood_on_the_remote_intake_is_counted_and_leaves_the_own_map_its_own() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("remote-flood");
    let model = test_model();
    let mut daemon = DaemonProcess::start(dir.path(), "d", &["--prefix", &prefix, "--model", model.to_str().unwrap()]);
    let planner = TestPlanner::open(&prefix);
    let start_map = wait_for("the start-up map", WATCHDOG, || planner.latest_map());
    let node = create_node("remote-flood").unwrap();
    let own = EvidenceReader::open(&node, &ServiceNames::new(&prefix), EvidenceRoute::Own).unwrap();
    let mut camera = TestCamera::open(&prefix);
    let before = wait_for("the daemon's own cells", WATCHDOG, || {
        camera.send_valid(wall_ns(), Pose::IDENTITY);
        std::thread::sleep(Duration::from_millis(100));
        planner.latest_map().filter(|m| own_cells(m) > 0)
    });
    let processed_before = wait_for("stats", WATCHDOG, || planner.latest_stats()).frames_processed;

    let stop = Arc::new(AtomicBool::new(false));
    let rogue = {
        let (prefix, header, stop) = (prefix.clone(), start_map.header, stop.clone());
        std::thread::spawn(move || flood(&prefix, &header, &stop))
    };
    let (fx, fy) = corner(&start_map.header);
    let flooded = |gx: i32, gy: i32| gy == fy && (fx..fx + 7).contains(&gx);
    let mut echoes = 0;
    let started = Instant::now();
    while started.elapsed() < FLOOD {
        camera.send_valid(wall_ns(), Pose::IDENTITY);
        std::thread::sleep(Duration::from_millis(100));
        while let Some(sample) = own.receive().unwrap() {
            echoes += sample.payload().iter().filter(|c| flooded(c.gx, c.gy)).count();
        }
    }
    stop.store(true, Ordering::Relaxed);
    let sent = rogue.join().unwrap();
    assert!(sent > 10_000, "the flood sent only {sent} messages in {FLOOD:?}");
    assert!(daemon.is_running(), "the flood took the daemon down");

    // Frames after the flood carry the daemon's final counts out on its own evidence.
    let counted = wait_for("every remote message taken counted once", WATCHDOG, || {
        camera.send_valid(wall_ns(), Pose::IDENTITY);
        std::thread::sleep(Duration::from_millis(100));
        let mut last = None;
        while let Some(sample) = own.receive().unwrap() {
            echoes += sample.payload().iter().filter(|c| flooded(c.gx, c.gy)).count();
            last = Some(*sample.user_header());
        }
        last.filter(|h| h.remote_received > 0 && h.remote_received == h.remote_cells + h.remote_rejected_total())
    });
    eprintln!(
        "flood: {sent} sent, {} taken, {} cells fused, refused {:?}",
        counted.remote_received, counted.remote_cells, counted.remote_rejected
    );
    assert!(counted.remote_received <= sent, "{} taken of {sent} sent", counted.remote_received);
    assert!(counted.remote_cells > 0, "no valid message was fused: {counted:?}");
    for reason in [
        RemoteRejection::Version,
        RemoteRejection::Header,
        RemoteRejection::Model,
        RemoteRejection::Resolution,
        RemoteRejection::Cell,
        RemoteRejection::OutOfWindow,
        RemoteRejection::Stale,
    ] {
        assert!(counted.remote_rejected[reason as usize] > 0, "nothing refused as {reason:?}: {counted:?}");
    }
    assert_eq!(echoes, 0, "the rogue's cells went out as the daemon's own evidence");

    // The camera kept being served, and every cell the daemon saw is still its own.
    let stats = wait_for("stats", WATCHDOG, || planner.latest_stats());
    assert!(stats.frames_processed >= processed_before + 10, "frames stalled under the flood: {stats:?}");
    let after = wait_for("the map after the flood", WATCHDOG, || {
        camera.send_valid(wall_ns(), Pose::IDENTITY);
        std::thread::sleep(Duration::from_millis(100));
        planner.latest_map()
    });
    for (i, _) in before.cells.iter().enumerate().filter(|(_, c)| c.provenance & provenance::SEEN != 0) {
        assert_ne!(after.cells[i].provenance & provenance::SEEN, 0, "own cell {i} lost");
    }
    let remote = after.cells.iter().filter(|c| c.provenance & provenance::REMOTE != 0).count();
    assert!((1..=7).contains(&remote), "{remote} cells carry the rogue's word (its valid cells: 7)");
}
