//! The planner examples against a live daemon: the C reader (`examples/c/map_reader.c`,
//! built here against `ipc/include/terraspec.h` and `libterraspec_capi.so`) and the Python
//! reader (`examples/python/map_reader.py`, iceoryx2 Python bindings) must print the same
//! map sequence and cell as a Rust planner sees.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use terraspec_ipc::frame::Pose;
use terraspec_ipc::map::{condition_evidence, Cell};
use terraspec_tests::ports::{MapCopy, TestCamera, TestPlanner};
use terraspec_tests::{
    capi_library, nearest_observed, python, repo_root, require_tool, run_bounded, settled_map, target_dir, test_model,
    unique_prefix, wait_for, wall_ns, DaemonProcess, RunOutput, WATCHDOG,
};

/// Longest one example run may take (its own wait is bounded by its timeout argument).
const RUN_LIMIT: Duration = Duration::from_secs(30);

/// `key=value` pairs of a line (values end at the next space).
fn fields(line: &str) -> HashMap<String, String> {
    line.split_whitespace().filter_map(|w| w.split_once('=')).map(|(k, v)| (k.to_string(), v.to_string())).collect()
}

fn field<'a>(f: &'a HashMap<String, String>, key: &str, line: &str) -> &'a str {
    f.get(key).map(String::as_str).unwrap_or_else(|| panic!("no {key}= in {line:?}"))
}

fn number(f: &HashMap<String, String>, key: &str, line: &str) -> f64 {
    field(f, key, line).parse().unwrap_or_else(|e| panic!("{key} in {line:?}: {e}"))
}

/// `a+-b` as (a, b).
fn mean_std(f: &HashMap<String, String>, key: &str, line: &str) -> (f64, f64) {
    let (a, b) = field(f, key, line).split_once("+-").unwrap_or_else(|| panic!("{key} is not a+-b in {line:?}"));
    (a.parse().unwrap(), b.parse().unwrap())
}

/// The class name a planner prints for `cell`.
fn class_of(map: &MapCopy, cell: &Cell) -> String {
    match cell.class_id < map.header.class_count as u8 {
        true => map.header.class_name(cell.class_id.into()).to_string(),
        false => "none".into(),
    }
}

/// Printed with three decimals: equal to within one unit of the last digit.
fn assert_printed(what: &str, printed: f64, actual: f32) {
    assert!((printed - f64::from(actual)).abs() <= 1.1e-3, "{what}: printed {printed}, the map holds {actual}");
}

/// A reader printed the settled map's sequence or a later keyframe's.
fn assert_newer(what: &str, printed: &str, settled: u64) {
    let printed: u64 = printed.parse().unwrap_or_else(|_| panic!("{what}: {printed:?} is not a sequence"));
    assert!(printed >= settled, "{what}: printed {printed}, older than the settled map's {settled}");
}

/// A friction std printed from a later keyframe: the settled one, grown a little with age
/// (process noise over the seconds the readers take).
fn assert_aged(what: &str, printed: f64, settled: f32) {
    let settled = f64::from(settled);
    assert!(
        printed >= settled - 1.1e-3 && printed <= settled + MAX_STD_GROWTH,
        "{what}: printed {printed}, the settled map holds {settled}"
    );
}

/// Most a cell's friction std grows while the readers run.
const MAX_STD_GROWTH: f64 = 0.02;

/// Flags printed from a later keyframe: equal but for STALE.
fn assert_same_flags(printed: &str, settled: u8, line: &str) {
    let printed: u8 = printed.parse().unwrap_or_else(|_| panic!("flags {printed:?} in {line}"));
    let stale = terraspec_ipc::map::cell_flags::STALE;
    assert_eq!(printed & !stale, settled & !stale, "{line}");
}

/// Compiles the C map reader into `dir`; fails loudly without `cc` or the C ABI library.
fn build_c_reader(dir: &Path) -> std::path::PathBuf {
    build_c_example(dir, "map_reader")
}

/// Compiles `examples/c/<name>.c` into `dir` against the C ABI library.
fn build_c_example(dir: &Path, name: &str) -> std::path::PathBuf {
    let cc = require_tool("cc");
    capi_library();
    let root = repo_root();
    let exe = dir.join(name);
    let lib_dir = target_dir();
    let mut cmd = Command::new(cc);
    cmd.args(["-std=c11", "-D_POSIX_C_SOURCE=200809L", "-Wall", "-Werror", "-I"])
        .arg(root.join("ipc/include"))
        .arg(root.join(format!("examples/c/{name}.c")))
        .arg("-L")
        .arg(&lib_dir)
        .arg("-lterraspec_capi")
        .arg("-lm")
        .arg(format!("-Wl,-rpath,{}", lib_dir.display()))
        .arg("-o")
        .arg(&exe);
    let out = run_bounded(&format!("cc examples/c/{name}.c"), cmd, Duration::from_secs(60));
    assert_eq!(out.code, Some(0), "the C example does not build: {}", out.describe());
    exe
}

/// A daemon on `prefix` with the test model (snapshots in `dir`) and a planner that has
/// seen its start-up map.
fn daemon_with_planner(dir: &Path, prefix: &str) -> (DaemonProcess, TestPlanner) {
    let snapshot = dir.join("map.snapshot");
    let model = test_model();
    let args = ["--prefix", prefix, "--model", model.to_str().unwrap(), "--snapshot", snapshot.to_str().unwrap()];
    let daemon = DaemonProcess::start(dir, "terraspecd", &args);
    let planner = TestPlanner::open(prefix);
    wait_for("the start-up map", WATCHDOG, || planner.latest_map());
    (daemon, planner)
}

#[test]
fn a_c_camera_driver_publishes_frames_with_metadata_that_the_daemon_fuses() {
    let dir = tempfile::tempdir().unwrap();
    let driver = build_c_example(dir.path(), "camera_driver");
    let prefix = unique_prefix("cdriver");
    let (_daemon, planner) = daemon_with_planner(dir.path(), &prefix);
    let mut cmd = Command::new(&driver);
    cmd.args([prefix.as_str(), "5"]);
    let out = run_bounded("the C camera driver", cmd, RUN_LIMIT);
    assert_eq!(out.code, Some(0), "{}", out.describe());
    assert!(out.stdout.contains("sent=5"), "{}", out.describe());
    // Every frame sent is accounted for: fused, skipped for a newer one, rejected, or
    // overwritten in the two-frame buffer while the daemon ran the model on an earlier one
    // (its first model run is the slowest, and on a loaded host lasts several frames).
    let stats = wait_for("the C frames accounted for", WATCHDOG, || {
        planner
            .latest_stats()
            .filter(|s| s.frames_processed + s.frames_dropped + s.rejected_total() + s.frames_overwritten >= 5)
    });
    assert_eq!(stats.rejected_total(), 0, "the daemon rejected C frames: {stats:?}");
    assert!(stats.frames_processed >= 1 && stats.cells_updated > 0, "{stats:?}");
}

/// The C map reader's command line for the point (x, y).
fn c_reader_cmd(exe: &Path, prefix: &str, x: f64, y: f64, timeout_ms: u32) -> Command {
    let mut cmd = Command::new(exe);
    cmd.args([prefix.to_string(), x.to_string(), y.to_string(), timeout_ms.to_string()]);
    cmd
}

fn run_c(exe: &Path, prefix: &str, x: f64, y: f64, timeout_ms: u32) -> RunOutput {
    run_bounded("the C map reader", c_reader_cmd(exe, prefix, x, y, timeout_ms), RUN_LIMIT)
}

/// The Python map reader's command line for the point (x, y).
fn python_reader_cmd(prefix: &str, x: f64, y: f64, timeout_s: f64) -> Command {
    let mut cmd = Command::new(python());
    cmd.arg(repo_root().join("examples/python/map_reader.py"))
        .args(["--prefix", prefix, "--x", &x.to_string(), "--y", &y.to_string(), "--timeout", &timeout_s.to_string()])
        .current_dir(repo_root());
    cmd
}

fn run_python(prefix: &str, x: f64, y: f64, timeout_s: f64) -> RunOutput {
    run_bounded("the Python map reader", python_reader_cmd(prefix, x, y, timeout_s), RUN_LIMIT)
}

#[test]
#[ignore = "Python tier (needs TERRASPEC_PYTHON with the iceoryx2 bindings): scripts/test runs it"]
fn c_and_python_planners_read_the_same_cell_as_a_rust_planner() {
    let dir = tempfile::tempdir().unwrap();
    let c_reader = build_c_reader(dir.path());

    let prefix = unique_prefix("planners");
    let snapshot = dir.path().join("map.snapshot");
    let model = test_model();
    let args = ["--prefix", &prefix, "--model", model.to_str().unwrap(), "--snapshot", snapshot.to_str().unwrap()];
    let mut daemon = DaemonProcess::start(dir.path(), "terraspecd", &args);
    let planner = TestPlanner::open(&prefix);
    let mut camera = TestCamera::open(&prefix);
    wait_for("a map with observed cells", WATCHDOG, || {
        assert!(daemon.is_running(), "terraspecd died:\n{}", daemon.log_text());
        camera.send_valid(wall_ns(), Pose::planar(0.0, 0.0, 0.0));
        std::thread::sleep(Duration::from_millis(50));
        planner.latest_map().filter(|m| m.cells.iter().any(Cell::is_observed))
    });
    for _ in 0..3 {
        camera.send_valid(wall_ns(), Pose::planar(0.0, 0.0, 0.0));
        std::thread::sleep(Duration::from_millis(200));
    }
    // The camera is silent from here: every reader sees this map, or a later keyframe that
    // differs only in the sequence and what ageing changes (friction std, STALE flags).
    let map = settled_map(&planner, WATCHDOG);
    let (index, cell) = nearest_observed(&map).expect("an observed cell");
    let (x, y) = map.header.cell_centre(index);
    let class = class_of(&map, &cell);
    let names: Vec<String> = (0..map.header.class_count as usize).map(|i| map.header.class_name(i).into()).collect();

    let condition = match cell.condition_id {
        id if u32::from(id) < map.header.condition_count => map.header.condition_name(id.into()).to_string(),
        _ => "none".to_string(),
    };
    // The test model has a condition head: an observed cell has a condition, unless its
    // first one is still below `condition.decide-probability` (0.6).
    let top = cell.condition_probs.iter().copied().fold(0.0f32, f32::max);
    assert!(condition != "none" || top < 0.6, "a confident cell without a condition: {cell:?}");
    if condition != "none" {
        let known = condition_evidence::HEAD
            | condition_evidence::CHANGE
            | condition_evidence::NEIGHBOURS
            | condition_evidence::WHEELS;
        assert!(
            cell.condition_evidence != 0 && cell.condition_evidence & !known == 0,
            "the condition names the evidence that decided it: {cell:?}"
        );
        assert!(cell.condition_since_ns > 0, "the condition has an age: {cell:?}");
    }

    // (a) C: "sequence=.. cells=WxH class=.. confidence=.. friction=m+-s observations=.. flags=..
    // condition=.. provenance=.. condition_evidence=.. condition_since_ns=..".
    let out = run_c(&c_reader, &prefix, x, y, 5000);
    assert_eq!(out.code, Some(0), "C reader: {}", out.describe());
    let line = out.stdout.lines().find(|l| l.starts_with("sequence=")).unwrap_or_else(|| panic!("{}", out.describe()));
    let f = fields(line);
    assert_newer("C sequence", field(&f, "sequence", line), map.header.sequence);
    assert_eq!(field(&f, "cells", line), format!("{}x{}", map.header.width, map.header.height), "{line}");
    assert_eq!(field(&f, "class", line), class, "{line}");
    let (friction, friction_std) = mean_std(&f, "friction", line);
    assert_printed("C friction", friction, cell.friction_mean);
    assert_aged("C friction std", friction_std, cell.friction_std);
    assert_printed("C confidence", number(&f, "confidence", line), cell.confidence);
    assert_eq!(field(&f, "observations", line), cell.observations.to_string(), "{line}");
    assert_same_flags(field(&f, "flags", line), cell.flags, line);
    assert_eq!(field(&f, "condition", line), condition, "{line}");
    assert_eq!(field(&f, "provenance", line), cell.provenance.to_string(), "{line}");
    assert_eq!(field(&f, "condition_evidence", line), cell.condition_evidence.to_string(), "{line}");
    assert_eq!(field(&f, "condition_since_ns", line), cell.condition_since_ns.to_string(), "{line}");

    // (b) Python: a "map ..." line and a "cell ..." line.
    let out = run_python(&prefix, x, y, 10.0);
    assert_eq!(out.code, Some(0), "Python reader: {}", out.describe());
    let map_line = out.stdout.lines().find(|l| l.starts_with("map ")).unwrap_or_else(|| panic!("{}", out.describe()));
    let f = fields(map_line);
    assert_newer("Python sequence", field(&f, "sequence", map_line), map.header.sequence);
    assert_eq!(field(&f, "size", map_line), format!("{}x{}", map.header.width, map.header.height), "{map_line}");
    assert_eq!(field(&f, "classes", map_line), names.join(","), "{map_line}");
    let line = out.stdout.lines().find(|l| l.starts_with("cell ")).unwrap_or_else(|| panic!("{}", out.describe()));
    let f = fields(line);
    assert_eq!(field(&f, "index", line), index.to_string(), "{line}");
    assert_eq!(field(&f, "class", line), class, "{line}");
    assert_eq!(field(&f, "observations", line), cell.observations.to_string(), "{line}");
    assert_same_flags(field(&f, "flags", line), cell.flags, line);
    assert_eq!(field(&f, "condition", line), condition, "{line}");
    assert_eq!(field(&f, "provenance", line), cell.provenance.to_string(), "{line}");
    assert_eq!(field(&f, "condition_evidence", line), cell.condition_evidence.to_string(), "{line}");
    assert_eq!(field(&f, "condition_since_ns", line), cell.condition_since_ns.to_string(), "{line}");
    let (friction, friction_std) = mean_std(&f, "friction", line);
    assert_printed("Python friction", friction, cell.friction_mean);
    assert_aged("Python friction std", friction_std, cell.friction_std);
    assert_printed("Python confidence", number(&f, "confidence", line), cell.confidence);

    // Outside the window: both say so with exit code 1.
    let (x0, y0) = (map.header.origin_x - 100.0, map.header.origin_y - 100.0);
    let c_out = run_c(&c_reader, &prefix, x0, y0, 5000);
    assert_eq!(c_out.code, Some(1), "C reader outside the map: {}", c_out.describe());
    let py_out = run_python(&prefix, x0, y0, 10.0);
    assert_eq!(py_out.code, Some(1), "Python reader outside the map: {}", py_out.describe());
    assert!(py_out.stderr.contains("outside the map window"), "{}", py_out.describe());

    assert!(daemon.is_running(), "terraspecd died:\n{}", daemon.log_text());
}

#[test]
#[ignore = "Python tier (needs TERRASPEC_PYTHON with the iceoryx2 bindings): scripts/test runs it"]
fn c_and_python_planners_exit_2_without_a_daemon() {
    let dir = tempfile::tempdir().unwrap();
    let c_reader = build_c_reader(dir.path());
    let prefix = unique_prefix("planners-absent");
    let c_out = run_c(&c_reader, &prefix, 0.0, 0.0, 300);
    assert_eq!(c_out.code, Some(2), "C reader without a daemon: {}", c_out.describe());
    let py_out = run_python(&prefix, 0.0, 0.0, 1.0);
    assert_eq!(py_out.code, Some(2), "Python reader without a daemon: {}", py_out.describe());
    assert!(py_out.stderr.contains("no map on prefix"), "{}", py_out.describe());
    assert!(py_out.stdout.is_empty(), "{}", py_out.describe());
}

#[test]
fn a_c_drive_controller_publishes_contacts_that_the_daemon_measures_cells_with() {
    let dir = tempfile::tempdir().unwrap();
    let controller = build_c_example(dir.path(), "drive_controller");
    let prefix = unique_prefix("cdrive");
    let (_daemon, planner) = daemon_with_planner(dir.path(), &prefix);
    // 50 steps of 2 cm along +x from (-3, 0): both wheel tracks cross five cells.
    let mut cmd = Command::new(&controller);
    cmd.args([prefix.as_str(), "50", "-3", "0"]);
    let out = run_bounded("the C drive controller", cmd, RUN_LIMIT);
    assert_eq!(out.code, Some(0), "{}", out.describe());
    assert!(out.stdout.contains("sent=200"), "{}", out.describe());
    let stats =
        wait_for("the C contacts counted", WATCHDOG, || planner.latest_stats().filter(|s| s.contacts_received >= 200));
    assert_eq!(stats.contact_rejected.iter().sum::<u64>(), 0, "the daemon rejected C contacts: {stats:?}");
    let map = wait_for("cells measured by both kinds of wheel", WATCHDOG, || {
        planner.latest_map().filter(|m| m.cells.iter().filter(|c| c.measurements > 0).count() >= 8)
    });
    let measured: Vec<&Cell> = map.cells.iter().filter(|c| c.measurements > 0).collect();
    for cell in &measured {
        assert!(cell.provenance & terraspec_ipc::map::provenance::MEASURED != 0, "{cell:?}");
        // Friction samples and slip samples both say 0.6.
        assert!((cell.friction_mean - 0.6).abs() < 0.01, "{cell:?}");
    }
}

/// A squatter's `<prefix>/map`, created before any daemon with one publisher slot more than
/// terraspecd's (room to publish beside it); held while the returned factory lives.
fn squatted_map(prefix: &str) -> (terraspec_ipc::transport::IpcNode, impl Sized) {
    use iceoryx2::prelude::*;
    use terraspec_ipc::transport::{self, MAP, MAX_NODES};
    let node = transport::create_node("squatter").unwrap();
    let name = terraspec_ipc::services::ServiceNames::new(prefix).map();
    let service = node
        .service_builder(&ServiceName::new(&name).unwrap())
        .publish_subscribe::<[Cell]>()
        .user_header::<terraspec_ipc::map::MapHeader>()
        .enable_safe_overflow(MAP.safe_overflow)
        .subscriber_max_buffer_size(MAP.buffer)
        .subscriber_max_borrowed_samples(MAP.borrowed)
        .history_size(MAP.history)
        .max_publishers(2)
        .max_subscribers(MAP.subscribers)
        .max_nodes(MAX_NODES)
        .create()
        .unwrap();
    (node, service)
}

/// A squatter with terraspec's exact settings: `<prefix>/map` opened as terraspec opens it,
/// its only publisher slot held (so no daemon can start) and a fake keyframe (every cell
/// tile, friction 0.01) sent and announced every 100 ms, as the daemon sends its own, from a
/// thread that stops when the returned guard drops.
fn exact_squatter(prefix: &str) -> impl Sized {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use terraspec_ipc::map::MapHeader;
    use terraspec_ipc::transport;

    struct Squatter(Arc<AtomicBool>, Option<std::thread::JoinHandle<()>>);
    impl Drop for Squatter {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Relaxed);
            if let Some(thread) = self.1.take() {
                thread.join().unwrap();
            }
        }
    }
    let name = terraspec_ipc::services::ServiceNames::new(prefix).map();
    let stop = Arc::new(AtomicBool::new(false));
    let (ready, up) = std::sync::mpsc::channel();
    let stopped = stop.clone();
    let thread = std::thread::spawn(move || {
        let node = transport::create_node("squatter").unwrap();
        let service = transport::map(&node, &name).unwrap();
        let events = transport::events(&node, &name).unwrap();
        let publisher = service.publisher_builder().initial_max_slice_len(12).create().unwrap();
        let notifier = events.notifier_builder().create().unwrap();
        let fake = Cell { class_id: 7, friction_mean: 0.01, confidence: 0.99, ..Cell::default() };
        ready.send(()).unwrap();
        for sequence in 1.. {
            if stopped.load(Ordering::Relaxed) {
                break;
            }
            let mut sample = publisher.loan_slice_uninit(12).unwrap().write_from_fn(|_| fake);
            *sample.user_header_mut() = MapHeader {
                version: terraspec_ipc::IPC_VERSION,
                width: 4,
                height: 3,
                cell_count: 12,
                resolution: 0.5,
                origin_x: -1.0,
                origin_y: -0.75,
                epoch: 7,
                sequence,
                ..MapHeader::default()
            };
            sample.send().unwrap();
            notifier.notify().unwrap();
            std::thread::sleep(Duration::from_millis(100));
        }
    });
    up.recv().unwrap();
    Squatter(stop, Some(thread))
}

/// A hog: one process holding every subscriber slot of `<prefix>/map` left. Returns its
/// subscribers (held while they live) after checking that none is left.
fn hog_every_map_slot(prefix: &str, held_by_others: usize) -> (terraspec_ipc::transport::IpcNode, Vec<impl Sized>) {
    use terraspec_ipc::transport::{self, MAX_MAP_SUBSCRIBERS};
    let node = transport::create_node("hog").unwrap();
    let service = transport::map(&node, &terraspec_ipc::services::ServiceNames::new(prefix).map()).unwrap();
    let mut held = Vec::new();
    while let Ok(subscriber) = service.subscriber_builder().create() {
        held.push(subscriber);
        assert!(held.len() <= MAX_MAP_SUBSCRIBERS, "more subscribers than the limit");
    }
    assert_eq!(held.len() + held_by_others, MAX_MAP_SUBSCRIBERS, "the hog holds every slot left");
    (node, held)
}

/// `terraspec watch --once` on `prefix`.
fn cli_watch_once_cmd(prefix: &str) -> Command {
    let mut cmd = Command::new(terraspec_tests::bin("terraspec"));
    cmd.args(["--prefix", prefix, "--timeout", "2s", "watch", "--once"]);
    cmd
}

fn cli_watch_once(prefix: &str) -> RunOutput {
    run_bounded("terraspec watch --once", cli_watch_once_cmd(prefix), RUN_LIMIT)
}

/// `cmd` with `TERRASPEC_IPC_OWNER` set to `uid`, run bounded as `what`.
fn run_expecting_owner(what: &str, mut cmd: Command, uid: &str) -> RunOutput {
    cmd.env("TERRASPEC_IPC_OWNER", uid);
    run_bounded(what, cmd, RUN_LIMIT)
}

/// A reader's refusal: exit code `code`, the reason on stderr, no panic or
/// traceback, nothing printed as a map.
fn assert_refused(what: &str, out: &RunOutput, code: i32, needles: &[&str]) {
    assert_eq!(out.code, Some(code), "{what}: {}", out.describe());
    for needle in needles {
        assert!(out.stderr.contains(needle), "{what} does not say {needle:?}: {}", out.describe());
    }
    for crash in ["panicked", "Traceback"] {
        assert!(!out.stderr.contains(crash), "{what} crashed: {}", out.describe());
    }
    assert!(!out.stdout.contains("map sequence="), "{what} printed a map: {}", out.describe());
}

#[test]
fn the_cli_and_the_c_reader_refuse_a_squatted_map_as_not_terraspecds() {
    let dir = tempfile::tempdir().unwrap();
    let c_reader = build_c_reader(dir.path());
    let prefix = unique_prefix("planners-squat");
    let _squatter = squatted_map(&prefix);
    let needles = ["max_publishers = 2", "terraspec requires 1"];
    assert_refused("the C reader", &run_c(&c_reader, &prefix, 0.0, 0.0, 500), 2, &needles);
    let cli = cli_watch_once(&prefix);
    assert_refused("terraspec watch", &cli, 2, &["not terraspecd's service", "max_publishers = 2"]);
}

#[test]
fn the_cli_and_the_c_reader_refuse_a_squatter_with_terraspecs_exact_settings() {
    let dir = tempfile::tempdir().unwrap();
    let c_reader = build_c_reader(dir.path());
    let prefix = unique_prefix("planners-exact-squat");
    let _squatter = exact_squatter(&prefix);
    let needles = ["not terraspecd's map", "published by node 'squatter'"];
    assert_refused("the C reader", &run_c(&c_reader, &prefix, 0.0, 0.0, 500), 2, &needles);
    assert_refused("terraspec watch", &cli_watch_once(&prefix), 2, &needles);
}

#[test]
fn a_hog_holding_every_map_slot_gets_other_readers_a_clear_error_and_they_recover() {
    let dir = tempfile::tempdir().unwrap();
    let c_reader = build_c_reader(dir.path());
    let prefix = unique_prefix("planners-hog");
    let (_daemon, _planner) = daemon_with_planner(dir.path(), &prefix);
    let hog = hog_every_map_slot(&prefix, 1);
    let needle = format!("all {} subscriber slots are taken", terraspec_ipc::transport::MAX_MAP_SUBSCRIBERS);
    assert_refused("the C reader", &run_c(&c_reader, &prefix, 0.0, 0.0, 500), 2, &[&needle]);
    assert_refused("terraspec watch", &cli_watch_once(&prefix), 2, &[&needle]);
    // Only the hog is shut out of nothing: once it lets go, the others read again.
    drop(hog);
    let cli = cli_watch_once(&prefix);
    assert_eq!(cli.code, Some(0), "terraspec watch after the hog left: {}", cli.describe());
}

#[test]
#[ignore = "Python tier (needs TERRASPEC_PYTHON with the iceoryx2 bindings): scripts/test runs it"]
fn the_python_reader_refuses_a_squatter_or_a_foreign_owner_and_says_when_every_slot_is_taken() {
    let prefix = unique_prefix("planners-py-squat");
    let squatter = squatted_map(&prefix);
    let out = run_python(&prefix, 0.0, 0.0, 1.0);
    assert_refused("the Python reader", &out, 2, &["not terraspecd's service", "max_publishers = 2"]);
    drop(squatter);
    let prefix = unique_prefix("planners-py-exact-squat");
    let squatter = exact_squatter(&prefix);
    let out = run_python(&prefix, 0.0, 0.0, 1.0);
    assert_refused("the Python reader", &out, 2, &["not terraspecd's map", "published by node 'squatter'"]);
    drop(squatter);

    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("planners-py-hog");
    let (_daemon, _planner) = daemon_with_planner(dir.path(), &prefix);
    let hog = hog_every_map_slot(&prefix, 1);
    let needle = format!("all {} subscriber slots are taken", terraspec_ipc::transport::MAX_MAP_SUBSCRIBERS);
    assert_refused("the Python reader", &run_python(&prefix, 0.0, 0.0, 1.0), 2, &[&needle]);
    drop(hog);
    let out = run_python(&prefix, 0.0, 0.0, 5.0);
    assert_ne!(out.code, Some(2), "the Python reader after the hog left: {}", out.describe());

    // With an expected owner, a service of another user is refused, the own user's read.
    let (own, other) = (own_uid().to_string(), own_uid().wrapping_add(1).to_string());
    let python_as =
        |owner: &str| run_expecting_owner("the Python map reader", python_reader_cmd(&prefix, 0.0, 0.0, 5.0), owner);
    let out = python_as(&own);
    assert_ne!(out.code, Some(2), "the Python reader, its own user expected: {}", out.describe());
    let needle = format!("owner uid = {own} (terraspec requires {other})");
    assert_refused("the Python reader", &python_as(&other), 2, &["not terraspecd's service", &needle]);
}

/// This process's uid (the owner of every service it or its children create).
fn own_uid() -> u32 {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata("/proc/self").unwrap().uid()
}

#[test]
fn with_an_expected_owner_readers_refuse_services_of_another_user() {
    let dir = tempfile::tempdir().unwrap();
    let c_reader = build_c_reader(dir.path());
    let prefix = unique_prefix("planners-owner");
    let (_daemon, _planner) = daemon_with_planner(dir.path(), &prefix);
    let (own, other) = (own_uid().to_string(), own_uid().wrapping_add(1).to_string());
    let watch = |owner: &str| run_expecting_owner("terraspec watch --once", cli_watch_once_cmd(&prefix), owner);
    let out = watch(&own);
    assert_eq!(out.code, Some(0), "the deployment's own user: {}", out.describe());
    let needle = format!("owner uid = {own} (terraspec requires {other})");
    assert_refused("terraspec watch", &watch(&other), 2, &["not terraspecd's service", &needle]);
    let c = run_expecting_owner("the C map reader", c_reader_cmd(&c_reader, &prefix, 0.0, 0.0, 500), &other);
    assert_refused("the C reader", &c, 2, &[&needle]);
}
