//! The learner on synthetic surfaces: each has a mean embedding, views scatter about it,
//! and the model's friction of it is off by a surface-specific error. Measurement errors
//! are heavy-tailed (Student-t with 3 degrees of freedom) and a wheel may lie.

use super::*;
use crate::test_rng::Rng;

const EMBEDDING: usize = 160;
const SECOND: u64 = 1_000_000_000;

fn params() -> LearnerParams {
    LearnerParams::new(&RawLearner::default())
}

/// A synthetic surface: its mean embedding, true friction and the model's friction of it.
#[derive(Clone)]
struct Surface {
    embedding: Vec<f32>,
    truth: f32,
    model: f32,
}

fn surfaces(rng: &mut Rng, specs: &[(f32, f32)]) -> Vec<Surface> {
    specs
        .iter()
        .map(|&(truth, model)| Surface {
            embedding: (0..EMBEDDING).map(|_| (rng.normal().abs() * 0.5) as f32).collect(),
            truth,
            model,
        })
        .collect()
}

/// A cell's fused appearance: the mean of `views` noisy views of surface `s`, projected.
fn appearance(learner: &mut FrictionLearner, rng: &mut Rng, s: &Surface, views: usize) -> Vec<f32> {
    let dim = learner.appearance_dim();
    let (mut sum, mut z) = (vec![0.0; dim], vec![0.0; dim]);
    for _ in 0..views {
        let view: Vec<f32> = s.embedding.iter().map(|v| v + 0.15 * rng.normal32()).collect();
        assert!(learner.project(&view, &mut z));
        sum.iter_mut().zip(&z).for_each(|(a, b)| *a += b / views as f32);
    }
    sum
}

/// A learner warmed up on views of every surface and of eight more the tests never
/// drive (a site shows many surfaces; standardised on two, each would be the other's
/// negative and teach it).
fn warmed(rng: &mut Rng, all: &[Surface]) -> FrictionLearner {
    let mut learner = FrictionLearner::new(params(), EMBEDDING, 3).unwrap();
    let others = surfaces(rng, &[(0.6, 0.6); 8]);
    while !learner.appearance.is_ready() {
        for s in all.iter().chain(&others) {
            appearance(&mut learner, rng, s, 1);
        }
    }
    learner
}

const DRY: [f32; 3] = [1.0, 0.0, 0.0];

/// Drives `cells` cells of each of `driven` surfaces, one pair each, one cell every 0.5 s
/// from `t0`; measurements with heavy-tailed noise of std 0.02. Returns the next stamp.
fn drive(learner: &mut FrictionLearner, rng: &mut Rng, driven: &[&Surface], cells: usize, t0: u64) -> u64 {
    let mut t = t0;
    for i in 0..cells {
        for (j, s) in driven.iter().enumerate() {
            let z = appearance(learner, rng, s, 4);
            let measured = s.truth + 0.02 * rng.student3() as f32;
            learner.learn(t, (i as i64, j as i64), &z, &DRY, s.model, measured);
            t += SECOND / 2;
        }
    }
    learner.refresh(t);
    t
}

fn predict(learner: &mut FrictionLearner, rng: &mut Rng, s: &Surface) -> (f32, f32) {
    let z = appearance(learner, rng, s, 4);
    learner.predict(&z, &DRY, s.model).expect("a prediction")
}

#[test]
fn two_surfaces_the_model_confuses_are_told_apart_once_both_were_driven() {
    let mut rng = Rng(11);
    // Same model friction (the model sees one class), different truth.
    let all = surfaces(&mut rng, &[(0.45, 0.6), (0.8, 0.6)]);
    let mut learner = warmed(&mut rng, &all);
    drive(&mut learner, &mut rng, &[&all[0], &all[1]], 40, SECOND);
    for s in &all {
        let (mean, var) = predict(&mut learner, &mut rng, s);
        assert!((mean - s.truth).abs() < 0.05, "learned {mean} for a surface of {}", s.truth);
        // Known to about the noise (0.03): its nearest pairs agree.
        assert!(var.sqrt() < 0.045, "std {} after 40 pairs (prior 0.15)", var.sqrt());
    }
}

#[test]
fn surfaces_never_driven_keep_a_wide_variance_that_covers_their_error() {
    let mut rng = Rng(12);
    // Two driven surfaces the model gets wrong in opposite ways, and 40 never driven whose
    // model error is heavy-tailed (Student-t, std 0.1) and unlike either.
    let mut specs = vec![(0.45, 0.6), (0.8, 0.6)];
    for _ in 0..40 {
        let truth = 0.3 + 0.5 * rng.uniform() as f32;
        specs.push((truth, truth + 0.1 * rng.student3() as f32));
    }
    let all = surfaces(&mut rng, &specs);
    let mut learner = warmed(&mut rng, &all);
    drive(&mut learner, &mut rng, &[&all[0], &all[1]], 40, SECOND);
    let (mut covered, mut pulled, mut std) = (0, 0.0, 0.0);
    let never = &all[2..];
    for s in never {
        let (mean, var) = predict(&mut learner, &mut rng, s);
        covered += usize::from((mean - s.truth).abs() <= 2.0 * var.sqrt());
        pulled += (mean - s.model).abs() / never.len() as f32;
        std += var.sqrt() / never.len() as f32;
    }
    assert!(std > 0.1, "mean std {std} of surfaces never driven (prior 0.15)");
    assert!(covered as f32 >= 0.9 * never.len() as f32, "2 std cover {covered} of {}", never.len());
    assert!(pulled < 0.05, "pulled {pulled} from the model towards the driven surfaces");
    // The driven ones are learned, and known to be.
    for s in &all[..2] {
        let (mean, var) = predict(&mut learner, &mut rng, s);
        assert!((mean - s.truth).abs() < 0.05 && var.sqrt() < 0.045, "{mean} ± {} for {}", var.sqrt(), s.truth);
    }
}

#[test]
fn a_few_pairs_do_not_beat_the_prior() {
    let mut rng = Rng(13);
    let all = surfaces(&mut rng, &[(0.45, 0.6), (0.8, 0.6)]);
    let mut learner = warmed(&mut rng, &all);
    drive(&mut learner, &mut rng, &[&all[0]], 2, SECOND);
    let (_, var) = predict(&mut learner, &mut rng, &all[1]);
    assert!(var.sqrt() > 0.1, "std {} after two pairs of another surface", var.sqrt());
}

#[test]
fn a_lying_wheel_and_outliers_barely_move_the_fit() {
    let mut rng = Rng(14);
    let all = surfaces(&mut rng, &[(0.45, 0.6), (0.8, 0.6)]);
    let clean = {
        let mut learner = warmed(&mut Rng(99), &all);
        drive(&mut learner, &mut Rng(5), &[&all[0], &all[1]], 40, SECOND);
        predict(&mut learner, &mut Rng(6), &all[0]).0
    };
    let mut learner = warmed(&mut Rng(99), &all);
    let mut rng = Rng(5);
    let mut t = SECOND;
    for i in 0..40 {
        for (j, s) in all.iter().enumerate() {
            let z = appearance(&mut learner, &mut rng, s, 4);
            // One pair in ten is a wild outlier (a wheel spinning on a kerb, a lie).
            let lie = if i % 10 == 3 { 0.9 } else { 0.0 };
            let measured = s.truth + 0.02 * rng.student3() as f32 + lie;
            learner.learn(t, (i, j as i64), &z, &DRY, s.model, measured);
            t += SECOND / 2;
        }
    }
    learner.refresh(t);
    let robust = predict(&mut learner, &mut Rng(6), &all[0]).0;
    assert!((robust - clean).abs() < 0.03, "outliers moved the fit from {clean} to {robust}");
}

#[test]
fn after_rain_aged_pairs_give_way_and_the_wet_surface_is_relearned() {
    let mut rng = Rng(15);
    let dry = surfaces(&mut rng, &[(0.75, 0.7)]);
    // The same ground wet: it looks different (its own embedding) and the model's
    // friction of it is off the other way.
    let wet = surfaces(&mut rng, &[(0.4, 0.55)]);
    let all = [dry, wet].concat();
    let mut learner = warmed(&mut rng, &all);
    let t = drive(&mut learner, &mut rng, &[&all[0]], 40, SECOND);
    // Rain: every driven cell shifts.
    for i in 0..40 {
        learner.age_cell(t, (i, 0));
    }
    // Right after the shift, before any wet pair: the dry pairs do not speak for the wet
    // look, so the error is the model's own (0.15) and 2 std cover it.
    let (mean, var) = predict(&mut learner, &mut rng, &all[1]);
    assert!((mean - 0.55).abs() < 0.02, "wet ground pulled to {mean} by dry pairs");
    assert!((mean - 0.4).abs() <= 2.0 * var.sqrt(), "{mean} ± {} does not cover 0.4", var.sqrt());
    // Five wet pairs (2.5 s of driving here) re-learn it.
    drive(&mut learner, &mut rng, &[&all[1]], 5, t + SECOND);
    let (mean, _) = predict(&mut learner, &mut rng, &all[1]);
    assert!((mean - 0.4).abs() < 0.05, "wet ground learned as {mean} after five pairs");
}

#[test]
fn a_restored_learner_predicts_what_it_predicted_before() {
    let mut rng = Rng(16);
    let all = surfaces(&mut rng, &[(0.45, 0.6), (0.8, 0.6)]);
    let mut learner = warmed(&mut rng, &all);
    let t = drive(&mut learner, &mut rng, &[&all[0], &all[1]], 20, SECOND);
    let z = appearance(&mut learner, &mut rng, &all[0], 4);
    let before = learner.predict(&z, &DRY, 0.6).unwrap();
    let mut restored = FrictionLearner::new(params(), EMBEDDING, 3).unwrap();
    assert!(restored.restore_words(&learner.to_words()));
    restored.refresh(t);
    let after = restored.predict(&z, &DRY, 0.6).unwrap();
    assert!((before.0 - after.0).abs() < 1e-5 && (before.1 / after.1 - 1.0).abs() < 1e-4, "{before:?} vs {after:?}");
    assert_eq!(restored.report(t).pairs, 40);
    // Words of another shape, or a bad value, leave it unchanged.
    let mut other = FrictionLearner::new(params(), EMBEDDING, 2).unwrap();
    assert!(!other.restore_words(&learner.to_words()));
    let mut words = learner.to_words();
    let last = words.len() - 1;
    words[last] = f64::NAN;
    assert!(!restored.restore_words(&words));
    assert_eq!(restored.report(t).pairs, 40);
}

#[test]
fn memory_is_bounded_and_the_held_out_error_is_reported() {
    let mut rng = Rng(17);
    let all = surfaces(&mut rng, &[(0.45, 0.6), (0.8, 0.6)]);
    let mut learner = warmed(&mut rng, &all);
    let max = learner.params.max_pairs;
    let t = drive(&mut learner, &mut rng, &[&all[0], &all[1]], max / 2 + 50, SECOND);
    let report = learner.report(t);
    assert_eq!(report.pairs as usize, max);
    assert_eq!(report.learned as usize, 2 * (max / 2 + 50));
    assert!(report.holdout_mae < 0.05, "{report:?}");
    assert!((0.85..=1.0).contains(&report.holdout_coverage_2sigma), "{report:?}");
}

#[test]
fn a_model_without_an_embedding_has_no_learner() {
    assert!(FrictionLearner::new(params(), 0, 3).is_none());
}

#[test]
fn every_search_kernel_finds_the_nearest_pairs_a_plain_search_finds() {
    let mut rng = Rng(17);
    // 1,000 pairs (not a whole number of blocks) of 35 features; a few absent.
    let (pairs, width, k) = (1000, 35, 5);
    let mut columns = absent_columns(1024, width);
    let features: Vec<Vec<f32>> = (0..pairs).map(|_| (0..width).map(|_| rng.normal32()).collect()).collect();
    for (j, x) in features.iter().enumerate().filter(|(j, _)| j % 97 != 3) {
        for (f, &v) in x.iter().enumerate() {
            columns[(j / BLOCK * width + f) * BLOCK + j % BLOCK] = v;
        }
    }
    for trial in 0..20 {
        // Queries near a pair and far from all, with a cutoff that leaves some out.
        let q: Vec<f32> = if trial % 2 == 0 {
            features[trial * 37].iter().map(|v| v + 0.3 * rng.normal32()).collect()
        } else {
            (0..width).map(|_| 2.0 * rng.normal32()).collect()
        };
        let cutoff = if trial % 4 < 2 { f32::INFINITY } else { 60.0 };
        let mut plain: Vec<(f32, usize)> = (0..pairs)
            .filter(|j| j % 97 != 3)
            .map(|j| ((0..width).map(|f| (features[j][f] - q[f]).powi(2)).sum::<f32>(), j))
            .filter(|(d2, _)| *d2 < cutoff)
            .collect();
        plain.sort_by(|a, b| a.0.total_cmp(&b.0));
        plain.truncate(k);
        type Kernel = fn(&[f32], usize, &[f32], usize, &mut [(f32, usize)]);
        let mut kernels: Vec<(&str, Kernel)> = vec![("dispatched", nearest), ("portable", nearest_any)];
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports AVX2 and FMA, checked just above.
            kernels.push(("avx2", |c, w, q, f, b| unsafe { nearest_avx2(c, w, q, f, b) }));
        }
        for (name, kernel) in kernels {
            let mut best = [(cutoff, usize::MAX); 5];
            kernel(&columns, width, &q, trial % 32, &mut best);
            let found: Vec<(f32, usize)> = best.into_iter().filter(|b| b.1 != usize::MAX).collect();
            assert_eq!(found.len(), plain.len(), "{name}, trial {trial}: {found:?} against {plain:?}");
            for (a, b) in found.iter().zip(&plain) {
                assert_eq!(a.1, b.1, "{name}, trial {trial}: {found:?} against {plain:?}");
                assert!((a.0 - b.0).abs() <= 1e-4 * b.0.max(1.0), "{name}, trial {trial}: {a:?} against {b:?}");
            }
        }
    }
}
