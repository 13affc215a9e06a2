//! The planner-facing [`Cell`] of a cell state: class and condition probabilities, the
//! friction a planner should use (the model's, corrected and combined with what wheels
//! measured, by the contact layer), its std predicted to the publishing time, and the
//! OBSERVED, NOVEL, SHIFTED and STALE flags. [`to_cell`] does not allocate.
//!
//! It stands above the filters and the contact layer: it reads a [`CellState`] and asks the
//! [`ContactLayer`] for the friction, and neither imports it.

use terraspec_core::probs::argmax;
use terraspec_ipc::map::{cell_flags, condition_evidence, provenance, Cell};

use crate::calibration::shared_share;
use crate::cell::{seconds_between, CellState, FusionParams};
use crate::condition::FusedCondition;
use crate::contact::ContactLayer;
use crate::remote::entry::merge;
use crate::remote::RemoteLayer;

/// What the layers above the filters say of one cell.
#[derive(Debug, Clone, Copy)]
pub struct CellLayers<'a> {
    /// Its friction where wheels measured it or taught the model.
    pub contacts: &'a ContactLayer,
    /// The friction the learner predicts for it (mean, variance), if any.
    pub learned: Option<(f32, f32)>,
    /// The condition the estimator publishes for it, if any (else the head's alone).
    pub condition: Option<&'a FusedCondition>,
    /// Other robots' words, and the cell's slot in them (`None`: its own evidence alone).
    pub remote: Option<(&'a RemoteLayer, usize)>,
}

/// Writes the planner-facing [`Cell`] of a cell as seen at `now_ns`: its own evidence, then
/// other robots' words merged in ([`crate::remote::entry::merge`]) where the layers carry them.
pub fn to_cell(
    state: &CellState,
    now_ns: u64,
    stale_after_ns: u64,
    params: &FusionParams,
    layers: &CellLayers,
    out: &mut Cell,
) {
    own_cell(state, now_ns, stale_after_ns, params, layers, out);
    if let Some((remote, slot)) = layers.remote {
        merge(out, remote.words(slot), now_ns, stale_after_ns, &remote.merge_params(params.friction_process_noise));
    }
}

/// The cell of the map's own evidence.
fn own_cell(
    state: &CellState,
    now_ns: u64,
    stale_after_ns: u64,
    params: &FusionParams,
    layers: &CellLayers,
    out: &mut Cell,
) {
    *out = Cell::UNOBSERVED;
    if !state.holds_evidence() {
        return;
    }
    let total: f32 = state.class_evidence.iter().sum();
    if total > 0.0 {
        for (p, a) in out.class_probs.iter_mut().zip(&state.class_evidence) {
            *p = a / total;
        }
        let (id, confidence) = argmax(&out.class_probs);
        (out.class_id, out.confidence) = (id as u8, confidence);
    }
    out.evidence = total;
    let mut model = (state.friction_mean, friction_std_at(state, now_ns, params).powi(2));
    if let Some(c) = layers.condition {
        out.condition_probs = c.probs;
        (out.condition_id, out.condition_since_ns, out.condition_evidence) = (c.id, c.since_ns, c.evidence);
        model = c.model_friction(model);
    } else {
        let conditions: f32 = state.condition_evidence.iter().sum();
        if conditions > 0.0 {
            for (p, a) in out.condition_probs.iter_mut().zip(&state.condition_evidence) {
                *p = a / conditions;
            }
            out.condition_id = argmax(&out.condition_probs).0 as u8;
            // The head alone: `condition_since_ns` stays 0 (unknown) without the estimator.
            out.condition_evidence = condition_evidence::HEAD;
        }
    }
    let friction = layers.contacts.cell_friction(state, model, now_ns, layers.learned);
    let seen = if state.is_observed() { provenance::SEEN } else { 0 };
    out.provenance = seen | friction.provenance | if state.restored != 0 { provenance::RESTORED } else { 0 };
    out.friction_mean = friction.mean;
    out.friction_std = friction.var.sqrt();
    out.novelty = state.novelty;
    out.last_observed_ns = state.last_ns;
    out.last_shift_ns = state.shift_ns;
    out.observations = state.observations;
    out.measurements = state.measurements;
    out.last_measured_ns = state.measured_ns;
    if friction.provenance & provenance::MEASURED != 0 {
        out.measured_evidence = state.measured_since_reset as f32;
    }
    out.flags = flags(state, now_ns, stale_after_ns, params);
}

/// Friction std of a cell predicted forward to `now_ns`, the shared-error floor and a
/// NOVEL cell's unknown-ground variance included; infinite for a cell never observed.
pub fn friction_std_at(state: &CellState, now_ns: u64, params: &FusionParams) -> f32 {
    if !state.is_observed() {
        return f32::INFINITY;
    }
    let dt = seconds_between(state.last_ns, now_ns);
    let unknown_ground = if is_novel(state, params) { params.novelty_friction_var } else { 0.0 };
    (state.friction_var + params.friction_process_noise * dt + shared_error_floor(state, params) + unknown_ground)
        .sqrt()
}

fn is_novel(state: &CellState, params: &FusionParams) -> bool {
    state.novelty > params.novelty_threshold
}

/// The variance no number of views of a cell averages away: the shared share
/// ([`crate::calibration::shared_share`] of κ) of its best recent view's reported variance.
fn shared_error_floor(state: &CellState, params: &FusionParams) -> f32 {
    let shared = shared_share(params.friction_independent_share);
    let best = state.ring_r.iter().copied().filter(|r| *r > 0.0).reduce(f32::min).unwrap_or(0.0);
    shared * best
}

/// The OBSERVED, NOVEL, SHIFTED and STALE flags of an observed or measured cell at `now_ns`.
fn flags(state: &CellState, now_ns: u64, stale_after_ns: u64, params: &FusionParams) -> u8 {
    let mut flags = cell_flags::OBSERVED;
    let newest = state.last_ns.max(state.measured_ns);
    if is_novel(state, params) {
        flags |= cell_flags::NOVEL;
    }
    if state.shift_ns != 0 && now_ns.saturating_sub(state.shift_ns) < params.shift_hold_ns {
        flags |= cell_flags::SHIFTED;
    }
    if now_ns.saturating_sub(newest) > stale_after_ns {
        flags |= cell_flags::STALE;
    }
    flags
}

#[cfg(test)]
mod tests {
    use super::*;
    use terraspec_core::config::raw::RawFusion;
    use terraspec_ipc::map::{NO_CLASS, NO_CONDITION};
    use terraspec_ipc::MAX_CONDITIONS;

    use crate::cell::Observation;
    use crate::fusion::fuse;
    use crate::novelty::Novelty;
    use crate::test_sim::*;

    /// A `terraspec.novelty` calibration built as export builds it, from single views of
    /// every class (brightness N(1, 0.05), Gaussian band noise): the mean and the leading
    /// principal components (power iteration) of the even views, the distance quantiles of
    /// the odd ones.
    fn calibrated_novelty(sim: &mut Sim, views: usize, components: usize) -> Novelty {
        let spectra: Vec<Vec<f64>> = (0..views)
            .map(|i| {
                let brightness = 1.0 + 0.05 * sim.rng.normal();
                let class = &sim.protos[i % CLASSES];
                class.iter().map(|p| f64::from(*p) * brightness + f64::from(SPECTRUM_STD) * sim.rng.normal()).collect()
            })
            .collect();
        let basis_views: Vec<&Vec<f64>> = spectra.iter().step_by(2).collect();
        let n = basis_views.len() as f64;
        let mean: Vec<f64> = (0..BANDS).map(|b| basis_views.iter().map(|v| v[b]).sum::<f64>() / n).collect();
        let mut cov = vec![vec![0.0f64; BANDS]; BANDS];
        for v in &basis_views {
            for i in 0..BANDS {
                for j in 0..BANDS {
                    cov[i][j] += (v[i] - mean[i]) * (v[j] - mean[j]) / (n - 1.0);
                }
            }
        }
        let total: f64 = (0..BANDS).map(|i| cov[i][i]).sum();
        let (mut basis, mut variances) = (Vec::<Vec<f64>>::new(), Vec::new());
        for _ in 0..components {
            let mut e: Vec<f64> = (0..BANDS).map(|b| 1.0 + b as f64 * 0.01).collect();
            let mut lambda = 0.0;
            for _ in 0..300 {
                let mut next: Vec<f64> = (0..BANDS).map(|i| (0..BANDS).map(|j| cov[i][j] * e[j]).sum()).collect();
                for u in &basis {
                    let dot: f64 = next.iter().zip(u).map(|(a, b)| a * b).sum();
                    next.iter_mut().zip(u).for_each(|(a, b)| *a -= dot * b);
                }
                lambda = next.iter().map(|a| a * a).sum::<f64>().sqrt();
                e = next.iter().map(|a| a / lambda).collect();
            }
            basis.push(e);
            variances.push(lambda);
        }
        let residual_variance = (total - variances.iter().sum::<f64>()).max(1e-12);
        let distance = |v: &Vec<f64>| {
            let x: Vec<f64> = v.iter().zip(&mean).map(|(s, m)| s - m).collect();
            let z: Vec<f64> = basis.iter().map(|e| e.iter().zip(&x).map(|(a, b)| a * b).sum()).collect();
            let r = x.iter().map(|a| a * a).sum::<f64>() - z.iter().map(|a| a * a).sum::<f64>();
            let inside: f64 = z.iter().zip(&variances).map(|(z, l)| z * z / l).sum();
            (inside + r.max(0.0) / residual_variance).sqrt()
        };
        let mut d: Vec<f64> = spectra.iter().skip(1).step_by(2).map(distance).collect();
        d.sort_by(f64::total_cmp);
        let p: Vec<f64> = (0..=100).map(|i| f64::from(i) / 100.0).collect();
        let qd: Vec<f64> = p.iter().map(|p| d[(p * (d.len() - 1) as f64).round() as usize]).collect();
        let json = serde_json::json!({
            "kind": "pca_mahalanobis", "input": "spectrum", "mean": mean, "components": basis,
            "variances": variances, "residual_variance": residual_variance, "quantiles": {"p": p, "d": qd},
        });
        Novelty::calibrated(&json.to_string(), BANDS).expect("a valid calibration")
    }

    /// Fuses `views` views of `spectrum` (a cell's true spectrum times a per-cell brightness
    /// error) with Student-t₃ band noise of the calibration's std; returns the cell.
    fn fuse_heavy_tailed(sim: &mut Sim, truth: &[f32], views: usize) -> Cell {
        let mut cell = Fused::new();
        let bias = 1.0 + 0.05 * sim.rng.normal32();
        for _ in 0..views {
            sim.stamp_ns += DT_NS;
            for (s, t) in sim.spectrum.iter_mut().zip(truth) {
                *s = t * bias + SPECTRUM_STD * (sim.rng.student3() / 3f64.sqrt()) as f32;
            }
            sim.draw_probs(ASPHALT);
            let obs = observation(sim, sim.stamp_ns);
            fuse(&mut cell.state, &mut cell.mean, &mut cell.var, &obs, &sim.params, &sim.novelty, None);
        }
        cell.cell(sim.stamp_ns, &sim.params)
    }

    #[test]
    fn calibrated_novelty_flags_ground_unlike_training_and_widens_its_friction() {
        let mut sim = Sim::new(7);
        sim.novelty = calibrated_novelty(&mut sim, 4000, 8);
        sim.params = FusionParams::for_novelty(&RawFusion::default(), &sim.novelty);
        // An unseen material: a known class's spectrum with two absorption bands no
        // training class has.
        let unseen: Vec<f32> = (0..BANDS)
            .map(|b| {
                let dip = |centre: f32| 0.5 * (-0.5 * ((b as f32 - centre) / 1.5).powi(2)).exp();
                sim.protos[3][b] - dip(20.0) - dip(40.0)
            })
            .collect();
        let v1 = Novelty::Prototypes(sim.protos.clone()).score(&unseen);
        let cells = 300;
        let (mut known_novel, mut unseen_novel, mut known_var, mut unseen_var) = (0, 0, 0.0f32, 0.0f32);
        for i in 0..cells {
            let truth = sim.protos[i % CLASSES].clone();
            let k = fuse_heavy_tailed(&mut sim, &truth, 10);
            let u = fuse_heavy_tailed(&mut sim, &unseen, 10);
            known_novel += usize::from(k.flags & cell_flags::NOVEL != 0);
            unseen_novel += usize::from(u.flags & cell_flags::NOVEL != 0);
            if k.flags & cell_flags::NOVEL == 0 && u.flags & cell_flags::NOVEL != 0 {
                (known_var, unseen_var) = (k.friction_std.powi(2), u.friction_std.powi(2));
            }
        }
        let (known_rate, unseen_rate) = (known_novel as f32 / cells as f32, unseen_novel as f32 / cells as f32);
        eprintln!("calibrated novelty after 10 heavy-tailed, brightness-biased views: known ground flagged {known_rate:.3}, unseen {unseen_rate:.3} (v1 distance {v1:.3})");
        assert!(known_rate <= 0.03, "known ground flagged in {known_rate}");
        assert!(unseen_rate >= 0.95, "unseen ground flagged in only {unseen_rate}");
        let widened = unseen_var - known_var;
        assert!((widened - sim.params.novelty_friction_var).abs() < 1e-4, "friction variance widened by {widened}");
    }

    #[test]
    fn friction_std_grows_with_time_since_last_observation() {
        let (mut sim, mut cell) = (Sim::new(3), Fused::new());
        sim.run(&mut cell, DRY, 20);
        let last = cell.state.last_ns;
        let std_after = |s: u64| friction_std_at(&cell.state, last + s * 1_000_000_000, &sim.params);
        let stds = [std_after(0), std_after(10), std_after(100), std_after(1000)];
        eprintln!("friction std after 0/10/100/1000 s unobserved: {stds:?}");
        assert!(stds.windows(2).all(|w| w[1] > w[0]));
        let expected = (cell.state.friction_var + sim.params.friction_process_noise * 100.0).sqrt();
        assert!((stds[2] - expected).abs() < 1e-6);
        assert_eq!(cell.cell(last + 100_000_000_000, &sim.params).friction_std, stds[2]);
    }

    #[test]
    fn unobserved_cell_reads_as_unobserved() {
        let params = defaults();
        let mut cell = Fused::new();
        let nan = Observation {
            stamp_ns: 1,
            quality: 1.0,
            spectrum: &[0.1; BANDS],
            class_probs: &[0.5, 0.5],
            condition_probs: &[],
            friction_mean: f32::NAN,
            friction_log_var: -6.0,
            embedding: &[],
        };
        fuse(&mut cell.state, &mut cell.mean, &mut cell.var, &nan, &params, &Novelty::Prototypes(prototypes()), None);
        assert_eq!(cell.state, CellState::EMPTY);
        let out = cell.cell(10, &params);
        assert_eq!(out, Cell::UNOBSERVED);
        assert_eq!((out.class_id, out.flags), (NO_CLASS, 0));
        assert!(friction_std_at(&cell.state, 10, &params).is_infinite());
    }

    #[test]
    fn condition_evidence_is_fused_like_the_class_and_provenance_is_published() {
        let (mut sim, mut cell) = (Sim::new(21), Fused::new());
        sim.draw_probs(ASPHALT);
        cell.state.restored = 1;
        // Eight views that mostly say "wet", two that say "dry": the cell reads wet.
        for i in 0..10u64 {
            let probs: &[f32] = if i % 5 == 0 { &[0.7, 0.2, 0.1] } else { &[0.1, 0.8, 0.1] };
            let obs = Observation { condition_probs: probs, ..observation(&sim, sim.stamp_ns + i * DT_NS) };
            fuse(&mut cell.state, &mut cell.mean, &mut cell.var, &obs, &sim.params, &sim.novelty, None);
        }
        let out = cell.cell(sim.stamp_ns + 10 * DT_NS, &sim.params);
        assert_eq!(out.condition_id, 1, "{:?}", out.condition_probs);
        assert_eq!(
            (out.condition_evidence, out.condition_since_ns),
            (condition_evidence::HEAD, 0),
            "0: not tracked yet"
        );
        let sum: f32 = out.condition_probs.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5 && out.condition_probs[1] > 0.6, "{:?}", out.condition_probs);
        assert_eq!(out.condition_probs[3], 0.0, "no fourth condition");
        assert!(out.evidence > 1.0, "evidence {}", out.evidence);
        assert_eq!(out.provenance, provenance::SEEN, "fusing clears the restored mark");
        cell.state.restored = 1;
        assert_eq!(cell.cell(sim.stamp_ns, &sim.params).provenance, provenance::SEEN | provenance::RESTORED);
    }

    #[test]
    fn a_model_without_a_condition_head_leaves_the_condition_unknown() {
        let (mut sim, mut cell) = (Sim::new(22), Fused::new());
        sim.run(&mut cell, DRY, 5);
        let out = cell.cell(sim.stamp_ns, &sim.params);
        assert_eq!((out.condition_id, out.condition_probs), (NO_CONDITION, [0.0; MAX_CONDITIONS]));
    }

    #[test]
    fn flags_follow_time() {
        let (mut sim, mut cell) = (Sim::new(11), Fused::new());
        sim.run(&mut cell, DRY, 10);
        let shift = sim.run(&mut cell, Truth { class: GRASS, friction: 0.5, brightness: 1.0 }, 5);
        assert!(shift.is_some());
        let (shift_ns, hold) = (cell.state.shift_ns, sim.params.shift_hold_ns);
        let mut out = Cell::default();
        to_cell(
            &cell.state,
            shift_ns + hold - 1,
            u64::MAX,
            &sim.params,
            &CellLayers { contacts: &no_contacts(), learned: None, condition: None, remote: None },
            &mut out,
        );
        assert_eq!(out.flags, cell_flags::OBSERVED | cell_flags::SHIFTED);
        to_cell(
            &cell.state,
            shift_ns + hold,
            1_000,
            &sim.params,
            &CellLayers { contacts: &no_contacts(), learned: None, condition: None, remote: None },
            &mut out,
        );
        assert_eq!(out.flags, cell_flags::OBSERVED | cell_flags::STALE);
        assert_eq!((out.class_id as usize, out.last_shift_ns, out.observations), (GRASS, shift_ns, 15));
        assert_eq!((out.condition_evidence, out.condition_since_ns), (0, 0), "no condition head, no condition");
        assert!((out.class_probs.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    }
}
