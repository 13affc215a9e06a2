//! Three robots sharing over Zenoh on loopback, end to end: `terraspec demo --fleet 3` runs
//! three daemons on distinct prefixes, each with its own synthetic robot starting at its own
//! point of one world's loop, each with its own `terraspec-fleet` (peer mode, multicast
//! scouting off, explicit `tcp/127.0.0.1` endpoints), then the same robots alone
//! (`--fleet-alone`, same seed). Each robot's map must hold the cells only another saw, with
//! that robot's class, condition and friction; the others' contacts must lower the friction
//! error on the cells no robot drove; ice one robot's wheels measured must reach, as measured
//! ice, the maps of the robots that never drove it (alone, none does); and nothing may be
//! refused but cells beyond a window.

use std::process::Command;
use std::time::Duration;

use terraspec_tests::{bin, repo_root, run_bounded, unique_prefix};

/// Each run's length: the robots cover most of the loop, the icy zone included.
const DURATION: &str = "45s";
/// Most a run may take, start-up and shut-down included.
const RUN_LIMIT: Duration = Duration::from_secs(240);
// Five 45 s debug runs on the AMD EPYC family 26 (Zen 5), pairs of 100 cells or more: the
// told robot held the teller's class on 0.87-0.98 of the cells only the teller saw, its
// condition on 0.78-0.99, its friction (within 0.02) on 0.70-0.99 (the rest, not traced,
// is likely what the teller changed after its last word arrived, and words a third robot
// sent before the cell left its window). A map that took in nothing would hold no such
// cell; one that garbled the words would agree about as often as classes are right (0.2-0.6).
/// Cells of a pair below which its shares are not judged.
const MIN_PAIR_CELLS: u64 = 100;
/// The least shares of such cells on which the told map holds the teller's class,
/// condition and friction.
const MIN_CLASS_AGREEMENT: f64 = 0.8;
const MIN_CONDITION_AGREEMENT: f64 = 0.7;
const MIN_FRICTION_AGREEMENT: f64 = 0.6;
/// The least (measuring, other) pairs of icy cells a run must give.
const MIN_ICE_CELLS: u64 = 5;
/// The least share of them the other robot must hold as measured ice.
const MIN_ICE_REACHED: f64 = 0.9;
/// The least mean gain in seen-only friction MAE the others' contacts bring.
const MIN_FRICTION_GAIN: f64 = 0.01;

fn demo(dir: &std::path::Path, alone: bool) -> serde_json::Value {
    let root = repo_root();
    let mut cmd = Command::new(bin("terraspec"));
    cmd.args(["--prefix", &unique_prefix("fleet-demo"), "demo", "--fleet", "3", "--headless", "--json"]);
    cmd.args(["--duration", DURATION, "--model"]).arg(root.join("models/terraspec-rsnet-cell.onnx"));
    cmd.arg("--assets").arg(root.join("assets")).current_dir(dir);
    if alone {
        cmd.arg("--fleet-alone");
    }
    let out = run_bounded("terraspec demo --fleet 3", cmd, RUN_LIMIT);
    assert_eq!(out.code, Some(0), "{}", out.describe());
    let summary: serde_json::Value = serde_json::from_str(&out.stdout).expect("one JSON object on stdout");
    eprintln!("{summary}");
    summary
}

fn numbers(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().expect("a JSON array").iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect()
}

#[test]
fn three_robots_learn_what_the_others_saw_and_measured() {
    let dir = tempfile::tempdir().unwrap();
    let fleet = demo(dir.path(), false);
    assert_eq!(fleet["fleet_sharing"], true);
    for (k, cells) in numbers(&fleet["fleet_remote_only_cells"]).iter().enumerate() {
        assert!(*cells >= 20.0, "robot {k} holds {cells} cells only from others: {fleet}");
    }
    let pairs = fleet["fleet_pairs"].as_array().unwrap();
    assert!(pairs.iter().any(|p| p["cells"].as_u64() >= Some(MIN_PAIR_CELLS)), "{fleet}");
    for p in pairs.iter().filter(|p| p["cells"].as_u64() >= Some(MIN_PAIR_CELLS)) {
        assert!(p["told_class_agrees"].as_f64().unwrap() >= MIN_CLASS_AGREEMENT, "{p}: the teller's class lost");
        assert!(p["told_condition_agrees"].as_f64().unwrap() >= MIN_CONDITION_AGREEMENT, "{p}: its condition lost");
        assert!(p["told_friction_agrees"].as_f64().unwrap() >= MIN_FRICTION_AGREEMENT, "{p}: its friction lost");
    }
    assert!(fleet["fleet_icy_measured_cells"].as_u64() >= Some(MIN_ICE_CELLS), "too little measured ice: {fleet}");
    assert!(fleet["fleet_icy_measured_reached"].as_f64().unwrap() >= MIN_ICE_REACHED, "{fleet}");
    assert_eq!(fleet["fleet_refused"], 0, "{fleet}");
    let by_reason = fleet["fleet_daemon_rejected_by_reason"].as_object().unwrap();
    assert!(by_reason.keys().all(|k| k == "out_of_window"), "{by_reason:?}");
    for png in fleet["pngs"].as_array().unwrap() {
        assert!(dir.path().join(png.as_str().unwrap()).is_file(), "{png} missing");
    }

    let alone = demo(dir.path(), true);
    assert_eq!(alone["fleet_sharing"], false);
    assert_eq!(alone["fleet_icy_measured_reached"].as_f64(), Some(0.0), "alone, measured ice from nowhere: {alone}");
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (with, without) =
        (numbers(&fleet["fleet_friction_mae_seen_only"]), numbers(&alone["fleet_friction_mae_seen_only"]));
    assert!(
        mean(&with) <= mean(&without) - MIN_FRICTION_GAIN,
        "seen-only friction MAE {with:?} with the fleet, {without:?} alone"
    );
}
