//! Perception end to end with the shipped model: the synthetic robot drives across several
//! materials, the east half of the world turns wet half-way, and the map is scored against
//! the ground truth by `terraspec demo --json` (the README's main job, headless).

use std::process::Command;

use terraspec_tests::{bin, repo_root, unique_prefix};

// Floors for the shipped (v1) model on the demo world, which is rendered by the `demo`
// family from test-split spectra and never trained on (docs/training.md). A 60 s debug run
// with rain at 30 s (the demo's own timing) measured 0.38 accuracy and 0.151 friction MAE
// (docs/perception.md); a 70 s run with rain at 35 s, which sees more wet cells (the model
// predicts a dry surface's brightness), 0.25 and 0.204. That is what the model transfers
// to an unseen camera, not a bug, and it leaves these floors little to tell a broken warp
// or fusion from a weak model: chance is 1/8 = 0.125. The floors that discriminate are
// against the no-fusion baseline the demo computes in the same run, for the same cells
// (each cell's latest view, unfused): fusion must not lose class accuracy to it and must
// beat its friction, and the map must confirm (almost) no shift while nothing changes.
/// Lowest class accuracy over observed cells accepted.
const MIN_CLASS_ACCURACY: f64 = 0.25;
/// Highest friction MAE over observed cells accepted.
const MAX_FRICTION_MAE: f64 = 0.20;
/// Most observations (median over wet cells) before a wet cell's friction follows the rain.
const MAX_WET_FOLLOW_OBSERVATIONS: f64 = 5.0;
// The demo's wheels publish contacts (σ 0.02, 20 % lost, one wheel +0.03). A 60 s release
// run measured a driven-cell MAE of 0.017 and ±2σ coverage 0.976 over all observed cells
// (docs/perception.md, Contacts): a wheel-contact path that stopped fusing, or a correction
// that stopped calibrating, fails these.
/// Highest friction MAE over the cells the wheels drove over.
const MAX_DRIVEN_MAE: f64 = 0.05;
/// The ±2σ coverage over observed cells must lie in this range.
const COVERAGE: std::ops::RangeInclusive<f64> = 0.85..=0.995;
// A 60 s release run measured class accuracy 0.548 against the latest view's 0.550, and
// friction MAE 0.077 against 0.129 (docs/perception.md, fusion v2): a fusion that averaged
// in stale or misplaced views falls below the baseline.
/// Class accuracy the fused map may lose to the latest-view baseline.
const MAX_CLASS_LOSS_TO_BASELINE: f64 = 0.03;
/// Friction MAE the fused map must beat the latest-view baseline's by (contacts on).
const MIN_FRICTION_GAIN_OVER_BASELINE: f64 = 0.02;
/// Most false changes per 10,000 cell observations of the dry phase: confirmed shifts
/// (measured 0.19; 9.3 with the spectral statistic unwhitened) plus changes of a dry cell's
/// published condition away from dry (with model v3 and the head at one view's worth, 60 s
/// release runs on the AMD EPYC measured 4.2 to 8.0, this debug run 6.5, on three to six
/// changes a run; the head's conditions alone 208; issue 28's target is 1: this guard fails
/// on a regression toward the head alone, not on the few changes a run still makes).
const MAX_DRY_SHIFTS_PER_10K: f64 = 15.0;
// The condition estimator against its shadow in the same run (the head's fused conditions
// alone, on the same cells): 60 s release runs measured 0.82-0.83 against 0.68-0.69.
/// Condition accuracy the estimator must gain over the head alone.
const MIN_CONDITION_GAIN_OVER_HEAD: f64 = 0.05;

#[test]
fn shipped_model_maps_the_synthetic_world_and_follows_the_rain() {
    let model = repo_root().join("models/terraspec-rsnet-cell.onnx");
    assert!(model.is_file(), "the shipped model {} is missing", model.display());
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("demo-map.png");
    let output = Command::new(bin("terraspec"))
        .args(["--prefix", &unique_prefix("perception"), "demo", "--headless", "--json", "--duration", "60s"])
        .args(["--rain-at", "30s", "--output", png.to_str().unwrap()])
        .current_dir(repo_root())
        .output()
        .expect("run terraspec demo");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "demo failed:\n{stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&output.stdout).expect("one JSON object on stdout");
    eprintln!("{summary}");
    let number = |key: &str| summary[key].as_f64().unwrap_or_else(|| panic!("{key} missing in {summary}"));
    for key in ["frames", "cells_observed", "class_accuracy", "friction_mae", "latency_p50_ms", "latency_p99_ms"] {
        number(key);
    }
    assert!(number("frames") > 50.0 && number("cells_observed") > 500.0, "{summary}");
    assert!(number("class_accuracy") >= MIN_CLASS_ACCURACY, "{summary}");
    assert!(number("friction_mae") <= MAX_FRICTION_MAE, "{summary}");
    assert!(number("wet_cells_tracked") > 20.0, "too few wet cells seen both dry and wet: {summary}");
    assert!(number("wet_follow_observations") <= MAX_WET_FOLLOW_OBSERVATIONS, "{summary}");
    assert!(number("cells_measured") > 100.0, "the wheels' contacts measured too few cells: {summary}");
    assert!(number("friction_mae_driven_contacts") <= MAX_DRIVEN_MAE, "{summary}");
    assert!(COVERAGE.contains(&number("friction_coverage_2sigma_contacts")), "{summary}");
    let baseline = number("class_accuracy_latest_baseline");
    assert!(number("class_accuracy") >= baseline - MAX_CLASS_LOSS_TO_BASELINE, "{summary}");
    assert!(
        number("friction_mae") <= number("friction_mae_latest_baseline") - MIN_FRICTION_GAIN_OVER_BASELINE,
        "{summary}"
    );
    assert!(number("cells_latest_baseline") >= 0.95 * number("cells_observed"), "{summary}");
    assert!(number("dry_false_shifts_per_10k") <= MAX_DRY_SHIFTS_PER_10K, "{summary}");
    let head = number("condition_accuracy_head_only");
    assert!(number("condition_accuracy") >= head + MIN_CONDITION_GAIN_OVER_HEAD, "{summary}");
    assert!(png.is_file() && dir.path().join("demo-friction.png").is_file());
}
