//! The estimator's pieces: the neighbourhood box filter against a direct sum, and each
//! source's likelihood pointing the way its physics says.

use super::evidence::EvidenceParams;
use super::*;

fn params() -> EvidenceParams {
    let names: Vec<String> = ["dry", "wet", "icy"].iter().map(|s| s.to_string()).collect();
    EvidenceParams::new(&RawCondition::default(), &names)
}

#[test]
fn box_sums_match_a_direct_sum_at_every_cell_and_edge() {
    let (w, h, stride) = (9, 7, 2);
    let grid: Vec<f32> = (0..w * h * stride).map(|i| ((i * 37) % 11) as f32).collect();
    // No neighbours, a few, and a square wider than the grid.
    for radius in [0, 1, 2, 8] {
        let (mut sums, mut scratch) = (vec![f32::NAN; grid.len()], vec![f32::NAN; grid.len()]);
        box_sums(&grid, &mut sums, &mut scratch, w, h, stride, radius);
        for y in 0..h {
            for x in 0..w {
                for k in 0..stride {
                    let mut direct = 0.0;
                    for yy in y.saturating_sub(radius)..(y + radius + 1).min(h) {
                        for xx in x.saturating_sub(radius)..(x + radius + 1).min(w) {
                            direct += grid[(yy * w + xx) * stride + k];
                        }
                    }
                    assert_eq!(sums[(y * w + x) * stride + k], direct, "radius {radius}, cell ({x}, {y}) value {k}");
                }
            }
        }
    }
}

#[test]
fn a_darker_view_of_a_dry_cell_says_wet_and_a_brighter_one_icy() {
    let p = params();
    let darker = p.change(-0.4, 0, 20);
    assert!(darker[1] > 5.0 * darker[0] && darker[1] > darker[2], "{darker:?}");
    let brighter = p.change(0.9, 0, 20);
    assert!(brighter[2] > 5.0 * brighter[0] && brighter[2] > brighter[1], "{brighter:?}");
    let same = p.change(0.05, 0, 20);
    assert!(same[0] > 2.0 * same[1] && same[0] > same[2], "{same:?}");
    // A glare 10 std out is heavy-tailed evidence, not certainty.
    let wild = p.change(-3.0, 0, 20);
    assert!(wild[0] > 1e-12, "{wild:?}");
}

#[test]
fn wheels_on_ice_say_icy_and_wheels_on_the_dry_friction_say_dry() {
    let p = params();
    let ice = p.wheels(0.12, 0.0004, 0.65);
    assert!(ice[2] > 100.0 * ice[0] && ice[2] > 100.0 * ice[1], "{ice:?}");
    let dry = p.wheels(0.66, 0.0004, 0.65);
    assert!(dry[0] > dry[1] && dry[0] > 100.0 * dry[2], "{dry:?}");
}

#[test]
fn friction_above_the_dry_friction_says_dry_however_wrong_the_dry_friction() {
    // The wheels read 0.86 where the model put the dry friction at 0.45: no condition
    // explains it, but a lower ratio least of all.
    for model_std in [0.05, 0.1, 0.28] {
        let mut p = params();
        p.model_friction_std = model_std;
        let l = p.wheels(0.86, 0.0005, 0.45);
        assert!(l[0] > 3.0 * l[1] && l[0] > 100.0 * l[2], "{model_std}: {l:?}");
    }
    // A reading of the wet ratio below a well-known dry friction still says wet.
    let mut p = params();
    p.model_friction_std = 0.05;
    let wet = p.wheels(0.41, 0.0005, 0.55);
    assert!(wet[1] > 3.0 * wet[0] && wet[1] > 100.0 * wet[2], "{wet:?}");
}

#[test]
fn the_capped_ratios_density_integrates_to_a_sum_of_samples() {
    // The density of log dry + log ratio (ratio capped at 1) against a histogram of draws
    // from a generator unlike the formula (Box-Muller, rejection for the cap).
    let mut rng = crate::test_rng::Rng(7);
    let (dry_std, mean, ratio_std) = (0.15f64, (0.74f64).ln(), 0.3f64);
    let mut draws = Vec::new();
    while draws.len() < 200_000 {
        let r = mean + ratio_std * rng.normal();
        if r <= 0.0 {
            draws.push(dry_std * rng.normal() + r);
        }
    }
    for x in [-0.9, -0.5, -0.3, 0.0, 0.2] {
        let width = 0.02;
        let share = draws.iter().filter(|&&d| (d - x).abs() < width / 2.0).count() as f64 / draws.len() as f64;
        let density = evidence_density(x, dry_std, mean, ratio_std);
        assert!((share / width - density).abs() < 0.03 + 0.03 * density, "at {x}: {} against {density}", share / width);
    }
}

fn evidence_density(x: f64, dry_std: f64, mean: f64, ratio_std: f64) -> f64 {
    let log_density = super::evidence::log_sum_density(x, dry_std * dry_std, mean, ratio_std * ratio_std, true);
    (log_density - 0.5 * std::f64::consts::TAU.ln()).exp()
}

#[test]
fn the_friction_follows_the_published_condition() {
    let p = params();
    let wet = [0.0, 1.0, 0.0];
    assert!((p.friction_ratio(&wet) - 0.74).abs() < 1e-6);
    let dry = [1.0, 0.0, 0.0];
    assert_eq!(p.friction_ratio(&dry), 1.0);
}

#[test]
fn a_condition_with_no_known_name_moves_nothing() {
    let names: Vec<String> = ["dry", "muddy"].iter().map(|s| s.to_string()).collect();
    let p = EvidenceParams::new(&RawCondition::default(), &names);
    assert_eq!(p.friction_ratio(&[0.0, 1.0]), 1.0);
    let l = p.change(0.0, 0, 20);
    assert!(l[0] >= l[1], "{l:?}");
}
