//! The daemon end to end: frames and poses in from a test camera, maps, spectra and
//! updates out to a test planner in this (second) process, a query over request-response,
//! and a SIGTERM after which a restarted daemon restores the last published map exactly.

use std::time::Duration;

use terraspec_ipc::frame::Pose;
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

    // Updates carry exactly the cells of the snapshot with the same sequence.
    let mut checked = 0;
    for _ in 0..3 {
        camera.send_valid(wall_ns(), Pose::planar(0.0, 0.0, 0.0));
        std::thread::sleep(Duration::from_millis(300));
    }
    let maps = planner.all_maps();
    while let Some(u) = planner.updates.receive().unwrap() {
        if let Some(m) = maps.iter().find(|m| m.header.sequence == u.user_header().sequence) {
            for upd in u.payload() {
                assert_eq!(m.cells[upd.index as usize], upd.cell, "update disagrees with the snapshot");
                checked += 1;
            }
        }
    }
    assert!(checked > 0, "no update matched a received snapshot");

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
    assert_eq!(&resp.cell, cell);
    assert!(resp.band_count > 0 && resp.spectrum[..resp.band_count as usize].iter().any(|v| *v > 0.0));
    let outside = planner.ask(QueryRequest::world(1e6, 0.0), WATCHDOG).expect("query answered");
    assert_eq!(outside.status, QueryStatus::OutsideMap as u32);

    // SIGTERM: clean exit, then a restart restores the last published map cell for cell.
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
    let differing = restored.cells.iter().zip(&last.cells).filter(|(a, b)| a != b).count();
    assert_eq!(differing, 0, "{differing} cells differ after restore");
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
