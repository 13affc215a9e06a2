//! Per-cell fusion: ns per observation fused into one cell, and per cell written out.
//!
//! Sizes are the shipped model's: 61 bands, 8 classes, 3 surface conditions, and a
//! calibrated novelty score of 8 principal components.
//! `first_observation` initialises an empty cell; `update` fuses into an observed cell
//! (Kalman friction, Dirichlet classes, per-band spectrum, CUSUM detectors, novelty), with
//! bands taken as independent or (`update_whitened`) whitened with a 61 × 61 covariance;
//! `to_cell` is the planner view the publisher writes for every cell of every map, with no
//! contacts heard and with the online correction fitted from 2,048 pairs (`to_cell_corrected`).
//!
//! Run: `cargo bench -p terraspecd --bench fusion`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_main, BatchSize, Criterion, Throughput};
use terraspec_core::config::raw::{RawContact, RawFusion};
use terraspec_ipc::map::Cell;
use terraspec_map::cell::{CellState, FusionParams, Observation};
use terraspec_map::contact::correction::{MAX_PAIRS, MAX_PAIR_KEYS, PAIR_WORDS};
use terraspec_map::contact::{ContactLayer, ContactParams};
use terraspec_map::fusion::fuse;
use terraspec_map::novelty::Novelty;
use terraspec_map::planner_cell::{to_cell, CellLayers};
use terraspec_map::spectral_noise::SpectralNoise;

const BANDS: usize = 61;
const CLASSES: usize = 8;
/// Frame period of the synthetic camera (ns): observations of a cell arrive this far apart.
const PERIOD_NS: u64 = 100_000_000;

struct Inputs {
    spectrum: Vec<f32>,
    probs: Vec<f32>,
    conditions: Vec<f32>,
    novelty: Novelty,
    params: FusionParams,
}

impl Inputs {
    fn new() -> Inputs {
        let spectrum = (0..BANDS).map(|b| 0.2 + 0.3 * b as f32 / BANDS as f32).collect();
        let mut probs = vec![0.02; CLASSES];
        probs[3] = 1.0 - 0.02 * (CLASSES - 1) as f32;
        let novelty = calibrated_novelty();
        Inputs {
            spectrum,
            probs,
            conditions: vec![0.6, 0.3, 0.1],
            params: FusionParams::for_novelty(&RawFusion::default(), &novelty),
            novelty,
        }
    }

    fn observation(&self, stamp_ns: u64) -> Observation<'_> {
        Observation {
            stamp_ns,
            quality: 0.8,
            spectrum: &self.spectrum,
            class_probs: &self.probs,
            condition_probs: &self.conditions,
            friction_mean: 0.62,
            friction_log_var: -5.0,
            embedding: &[],
        }
    }
}

/// A `terraspec.novelty` of the shipped size: 8 orthonormal components, 103 quantiles.
fn calibrated_novelty() -> Novelty {
    let components: Vec<Vec<f32>> =
        (0..8).map(|j| (0..BANDS).map(|b| if b == 7 * j { 1.0 } else { 0.0 }).collect()).collect();
    let p: Vec<f64> = (0..=102).map(|i| f64::from(i) / 102.0).collect();
    let d: Vec<f64> = p.iter().map(|p| 10.0 * p).collect();
    let json = serde_json::json!({
        "kind": "pca_mahalanobis", "input": "spectrum", "mean": vec![0.3f32; BANDS],
        "components": components, "variances": vec![1e-3f32; 8], "residual_variance": 1e-2,
        "quantiles": {"p": p, "d": d},
    });
    Novelty::calibrated(&json.to_string(), BANDS).expect("a valid novelty calibration")
}

fn fusion(c: &mut Criterion) {
    let inputs = Inputs::new();
    let mut group = c.benchmark_group("fusion_per_cell");
    group.throughput(Throughput::Elements(1));
    group.sample_size(50).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    group.bench_function("first_observation", |b| {
        b.iter_batched_ref(
            || (CellState::EMPTY, vec![0.0f32; BANDS], vec![1.0f32; BANDS]),
            |(state, mean, var)| {
                let obs = inputs.observation(PERIOD_NS);
                black_box(fuse(state, mean, var, &obs, &inputs.params, &inputs.novelty, None))
            },
            BatchSize::SmallInput,
        );
    });
    let (mut state, mut mean, mut var) = (CellState::EMPTY, vec![0.0f32; BANDS], vec![1.0f32; BANDS]);
    let mut stamp = PERIOD_NS;
    for _ in 0..10 {
        fuse(&mut state, &mut mean, &mut var, &inputs.observation(stamp), &inputs.params, &inputs.novelty, None);
        stamp += PERIOD_NS;
    }
    // Every band shares 90 % of its error variance with the others.
    let covariance: Vec<Vec<f32>> =
        (0..BANDS).map(|i| (0..BANDS).map(|j| 4e-4 * if i == j { 1.0 } else { 0.9 }).collect()).collect();
    let noise = SpectralNoise::new(&covariance).expect("a covariance");
    // `*_gain_counted`: the spectral change statistic without its gain fit
    // (`fusion.spectral-shift-ignores-gain = false`), the fit's cost side by side.
    let variants = [
        ("update", None, true),
        ("update_gain_counted", None, false),
        ("update_whitened", Some(&noise), true),
        ("update_whitened_gain_counted", Some(&noise), false),
    ];
    for (name, noise, ignore_gain) in variants {
        let params = FusionParams { spectral_shift_ignores_gain: ignore_gain, ..inputs.params };
        group.bench_function(name, |b| {
            b.iter(|| {
                stamp += PERIOD_NS;
                let obs = inputs.observation(stamp);
                black_box(fuse(&mut state, &mut mean, &mut var, &obs, &params, &inputs.novelty, noise))
            });
        });
    }
    let mut cell = Cell::UNOBSERVED;
    let (plain, corrected) = (contact_layer(false), contact_layer(true));
    group.bench_function("to_cell", |b| {
        b.iter(|| {
            to_cell(
                black_box(&state),
                stamp,
                4_000_000_000,
                &inputs.params,
                &CellLayers { contacts: &plain, learned: None, condition: None, remote: None },
                &mut cell,
            );
            black_box(&cell);
        });
    });
    group.bench_function("to_cell_corrected", |b| {
        b.iter(|| {
            to_cell(
                black_box(&state),
                stamp,
                4_000_000_000,
                &inputs.params,
                &CellLayers { contacts: &corrected, learned: None, condition: None, remote: None },
                &mut cell,
            );
            black_box(&cell);
        });
    });
    group.finish();
}

/// A contact layer for the bench's classes and three conditions: empty, or holding
/// [`MAX_PAIRS`] pairs spread over every class, each shared between two keys (restored
/// through the snapshot words, the one public way to load pairs wholesale).
fn contact_layer(with_pairs: bool) -> ContactLayer {
    let raw = RawContact::default();
    let mut layer = ContactLayer::new(ContactParams::new(&raw), CLASSES, 3);
    if with_pairs {
        let sources = raw.max_sources as usize;
        let mut words = vec![0.0, sources as f64];
        for _ in 0..sources {
            words.extend([0.0, 0.0, 1.0, 0.0]);
        }
        for i in 0..MAX_PAIRS {
            let key = (i % (3 * CLASSES)) as f64;
            let x = 0.4 + 0.3 * ((i * 7) % 11) as f64 / 11.0;
            let mut pair = vec![i as f64 * 1e8, x, x + 0.1, key, 0.7, (key + 1.0) % (3 * CLASSES) as f64, 0.3];
            pair.resize(PAIR_WORDS, 0.0);
            debug_assert_eq!(PAIR_WORDS, 3 + 2 * MAX_PAIR_KEYS);
            words.extend(pair);
        }
        assert!(layer.restore_words(&words), "bench pairs refused");
    }
    layer
}

/// The bench entry point (criterion's macro writes it; private, so it needs no docs).
mod entry {
    criterion::criterion_group!(benches, super::fusion);
}
criterion_main!(entry::benches);
