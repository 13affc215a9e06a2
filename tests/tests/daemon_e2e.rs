//! The daemon end to end: frames and poses in from a test camera, maps, spectra and
//! updates out to a test planner in this (second) process, a query over request-response,
//! and a SIGTERM after which a restarted daemon restores the last published map exactly.

use std::time::Duration;

use terraspec_ipc::frame::Pose;
use terraspec_ipc::map::{provenance, Cell};
use terraspec_ipc::query::{QueryRequest, QueryStatus};
use terraspec_tests::ports::{MapCopy, TestCamera, TestPlanner};
use terraspec_tests::{test_model, unique_prefix, wait_for, wall_ns, DaemonProcess, WATCHDOG};

fn observed(map: &MapCopy) -> usize {
    map.cells.iter().filter(|c| c.is_observed()).count()
}

#[test]
fn frames_in_maps_out_queries_answered_and_sigterm_restores_the_map() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("e2e");
    let snapshot = dir.path().join("map.snapshot");
    let model = test_model();
    let args = ["--prefix", &prefix, "--model", model.to_str().unwrap(), "--snapshot", snapshot.to_str().unwrap()];
    let mut daemon = DaemonProcess::start(dir.path(), "first", &args);
    let planner = TestPlanner::open(&prefix);
    let first = wait_for("the start-up map", WATCHDOG, || planner.latest_map());
    assert_eq!(first.header.width * first.header.height, first.cells.len() as u32);
    assert_eq!(observed(&first), 0, "a fresh daemon's map has no observations");

    let mut camera = TestCamera::open(&prefix);
    let map = wait_for("a map with observed cells", WATCHDOG, || {
        camera.send_valid(wall_ns(), Pose::planar(0.0, 0.0, 0.0));
        std::thread::sleep(Duration::from_millis(50));
        planner.latest_map().filter(|m| observed(m) > 0)
    });
    assert!(map.header.sequence > first.header.sequence);
    assert!(map.header.class_count > 0 && map.header.band_count > 0);

    // Between keyframes, each frame goes out as an update: three frames, three updates.
    let (_, updates_before) = planner.applied();
    for _ in 0..3 {
        camera.send_valid(wall_ns(), Pose::planar(0.0, 0.0, 0.0));
        std::thread::sleep(Duration::from_millis(300));
    }
    let maps: Vec<_> = planner.latest_map().into_iter().collect();
    let (keyframes, updates_after) = planner.applied();
    assert!(
        updates_after >= updates_before + 3,
        "{} updates for 3 frames ({keyframes} keyframes)",
        updates_after - updates_before
    );

    // Spectra match the band grid and cell count.
    let spectra = wait_for("spectra", WATCHDOG, || planner.spectra.receive().unwrap());
    let h = *spectra.user_header();
    assert_eq!(spectra.payload().len(), (h.band_count * h.cell_count) as usize);
    assert!(h.wavelengths_nm[0] > 300.0 && h.wavelengths_nm[h.band_count as usize - 1] > h.wavelengths_nm[0]);
    drop(spectra);

    // Let the map settle, then query an observed cell by world coordinates.
    std::thread::sleep(Duration::from_millis(500));
    let last = planner.latest_map().or_else(|| maps.last().cloned()).unwrap_or(map);
    let (index, cell) = last.cells.iter().enumerate().find(|(_, c)| c.is_observed()).unwrap();
    let (x, y) = last.header.cell_centre(index);
    let resp = planner.ask(QueryRequest::world(x, y), WATCHDOG).expect("query answered");
    assert_eq!(resp.status, QueryStatus::Ok as u32);
    assert_eq!(resp.index as usize, index);
    assert!(resp.cell.same_but_age(cell), "{:?} vs {cell:?}", resp.cell);
    assert!(resp.band_count > 0 && resp.spectrum[..resp.band_count as usize].iter().any(|v| *v > 0.0));
    let outside = planner.ask(QueryRequest::world(1e6, 0.0), WATCHDOG).expect("query answered");
    assert_eq!(outside.status, QueryStatus::OutsideMap as u32);

    // SIGTERM: clean exit, then a restart restores the last published map cell for cell
    // (but for ageing), each observed cell marked restored until observed again.
    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_exit(WATCHDOG), Some(0), "log:\n{}", daemon.log_text());
    assert!(snapshot.is_file());
    let _second = DaemonProcess::start(dir.path(), "second", &args);
    let late = TestPlanner::open(&prefix);
    let restored = wait_for("the restored map", WATCHDOG, || {
        late.latest_map().filter(|m| m.header.sequence > last.header.sequence)
    });
    assert_eq!(restored.header.origin_x, last.header.origin_x);
    assert_eq!(restored.cells.len(), last.cells.len());
    assert!(restored.header.epoch > last.header.epoch, "a restarted daemon has a new epoch");
    let unmark = |c: &Cell| Cell { provenance: c.provenance & !provenance::RESTORED, ..*c };
    let differing = restored.cells.iter().zip(&last.cells).filter(|(a, b)| !unmark(a).same_but_age(b)).count();
    assert_eq!(differing, 0, "{differing} cells differ after restore");
    let observed: Vec<&Cell> = restored.cells.iter().filter(|c| c.is_observed()).collect();
    assert!(!observed.is_empty() && observed.iter().all(|c| c.provenance == provenance::SEEN | provenance::RESTORED));
}

#[test]
fn sighup_reloads_live_settings_and_refuses_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("hup");
    let config = terraspec_tests::write_config(dir.path(), "[fusion]\ncusum-threshold = 9.0\n");
    let model = test_model();
    let snapshot = dir.path().join("s").display().to_string();
    let args = [
        "--prefix",
        &prefix,
        "--model",
        model.to_str().unwrap(),
        "--snapshot",
        &snapshot,
        "--config",
        config.to_str().unwrap(),
    ];
    let mut daemon = DaemonProcess::start(dir.path(), "hup", &args);
    let planner = TestPlanner::open(&prefix);
    wait_for("the start-up map", WATCHDOG, || planner.latest_map());
    std::fs::write(&config, "[fusion]\ncusum-threshold = 12.5\n[log]\nlevel = \"debug\"\n").unwrap();
    daemon.signal(libc::SIGHUP);
    wait_for("the reload logged", WATCHDOG, || {
        let log = daemon.log_text();
        (log.contains("settings reloaded") && log.contains("fusion.cusum-threshold = 12.5")).then_some(())
    });
    std::fs::write(&config, "[map]\nwidth = 100\n").unwrap();
    daemon.signal(libc::SIGHUP);
    wait_for("the refusal logged", WATCHDOG, || daemon.log_text().contains("reload refused").then_some(()));
    assert!(daemon.is_running());
    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_exit(WATCHDOG), Some(0));
}
