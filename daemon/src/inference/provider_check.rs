//! Choosing an execution provider by measurement: each candidate runs the committed check
//! batch (real patches of the demo render family, every class), and the fastest whose
//! outputs agree with the CPU EP's fp32 ones is kept.
//!
//! Agreement: mean squared difference of the spectra at most `inference.check-max-spectrum-mse`
//! (≤ 1e-5) and the same argmax class on at least `inference.check-min-class-agreement`
//! (≥ 99.5 %) of the patches. An all-zero batch would agree trivially; this one does not.

use std::path::Path;
use std::time::Instant;

use terraspec_core::probs::argmax;

use crate::inference::error::EngineError;
use terraspec_core::error_chain::Chain;
use crate::inference::io_table::Output;
use crate::inference::model::ModelInfo;
use crate::inference::providers::Backend;
use crate::inference::buffers::Predictions;
use terraspec_ipc::stats::{CandidateOutcome, InferencePrecision, InferenceProvider, ProviderCandidate};

/// Timed passes over the check batch per provider, after the one that yields its outputs
/// (and warms the provider up); the best counts, so that a pass slowed by another process
/// does not decide. Three cost about 2 s per candidate on two cores, paid once per machine,
/// model and runtimes ([`crate::inference::choice_cache`]).
const TIMED_PASSES: usize = 3;

/// The check batch: `count` patches of the model's input size, RGB8.
#[derive(Debug, Clone)]
pub struct CheckBatch {
    patches: Vec<u8>,
    count: usize,
}

impl CheckBatch {
    /// Loads a PNG mosaic of patches laid out in rows, each the model's input size.
    pub fn load(path: &Path, info: &ModelInfo) -> Result<CheckBatch, EngineError> {
        let img = image::open(path)
            .map_err(|source| EngineError::CheckBatchRead { path: path.into(), source })?
            .to_rgb8();
        let [h, w] = info.input_hw;
        let (cols, rows) = (img.width() as usize / w, img.height() as usize / h);
        let (width, height) = (img.width() as usize, img.height() as usize);
        if cols == 0 || rows == 0 || !width.is_multiple_of(w) || !height.is_multiple_of(h) {
            let size = [img.width(), img.height()];
            return Err(EngineError::CheckBatchGrid { path: path.into(), size, patch: info.input_hw });
        }
        let mut patches = Vec::with_capacity(cols * rows * info.patch_bytes());
        for r in 0..rows {
            for c in 0..cols {
                for y in 0..h {
                    let start = ((r * h + y) * img.width() as usize + c * w) * 3;
                    patches.extend_from_slice(&img.as_raw()[start..start + w * 3]);
                }
            }
        }
        Ok(CheckBatch { patches, count: cols * rows })
    }

    /// Number of patches.
    #[cfg(any(test, feature = "internals"))]
    pub fn len(&self) -> usize {
        self.count
    }

    /// True for a batch of no patches (never, once loaded).
    #[cfg(any(test, feature = "internals"))]
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }
}

/// Agreement thresholds (validated: at most as loose as the defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    /// Largest mean squared spectrum difference.
    pub max_spectrum_mse: f64,
    /// Smallest fraction of patches with the same class.
    pub min_class_agreement: f64,
}

/// One provider's result on the check batch.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckReport {
    /// The provider.
    pub provider: InferenceProvider,
    /// The precision it ran at.
    pub precision: InferencePrecision,
    /// Patches checked (0 when it failed).
    pub patches: usize,
    /// Best wall time of one pass, per patch (µs).
    pub per_patch_us: f64,
    /// Mean squared spectrum difference from the CPU EP.
    pub spectrum_mse_delta: f64,
    /// Fraction of patches whose class equals the CPU EP's.
    pub class_agreement: f64,
    /// What the check made of it.
    pub outcome: CandidateOutcome,
}

impl CheckReport {
    /// Whether it met the thresholds.
    pub fn agrees(&self) -> bool {
        matches!(self.outcome, CandidateOutcome::Chosen | CandidateOutcome::Slower)
    }

    /// A provider that failed to load or to run the check batch.
    fn failed(backend: &Backend) -> CheckReport {
        CheckReport {
            provider: backend.provider(),
            precision: backend.precision(),
            patches: 0,
            per_patch_us: 0.0,
            spectrum_mse_delta: 0.0,
            class_agreement: 0.0,
            outcome: CandidateOutcome::FailedToLoad,
        }
    }

    /// The report as the stats publish it.
    pub fn candidate(&self) -> ProviderCandidate {
        ProviderCandidate {
            provider: self.provider as u32,
            precision: self.precision as u32,
            outcome: self.outcome as u32,
            per_patch_us: self.per_patch_us as f32,
            spectrum_mse: self.spectrum_mse_delta as f32,
            class_agreement: self.class_agreement as f32,
            ..ProviderCandidate::default()
        }
    }
}

/// What the check needs of an engine (`InferenceEngine` is the one there is): the
/// check stands below the engine, which calls it, and never names it.
pub trait CheckedEngine {
    /// The model it runs.
    fn info(&self) -> &ModelInfo;
    /// The largest batch one run takes.
    fn max_batch(&self) -> usize;
    /// Its patch input, `max_batch` patches long.
    fn input_mut(&mut self) -> &mut [u8];
    /// Runs the first `n` patches of the input.
    fn run(&mut self, n: usize) -> Result<(), EngineError>;
    /// The outputs of the last run's `n` patches.
    fn predictions(&self, n: usize) -> Predictions<'_>;
    /// Its execution provider.
    fn backend(&self) -> &Backend;
}

/// Outputs of one provider on the batch.
struct Outputs {
    spectra: Vec<f32>,
    classes: Vec<usize>,
    per_patch_us: f64,
}

fn run_batch(engine: &mut impl CheckedEngine, batch: &CheckBatch) -> Result<Outputs, EngineError> {
    let patch = engine.info().patch_bytes();
    let max = engine.max_batch();
    let k = engine.info().class_count();
    let mut spectra = Vec::new();
    let mut classes = Vec::with_capacity(batch.count);
    let mut best = f64::INFINITY;
    for pass in 0..=TIMED_PASSES {
        let start = Instant::now();
        for chunk in batch.patches.chunks(max * patch) {
            let n = chunk.len() / patch;
            engine.input_mut()[..chunk.len()].copy_from_slice(chunk);
            engine.run(n)?;
            if pass == 0 {
                let p = engine.predictions(n);
                spectra.extend_from_slice(p.output(Output::Spectrum));
                classes.extend(p.output(Output::ClassLogits).chunks(k).map(|logits| argmax(logits).0));
            }
        }
        if pass > 0 {
            best = best.min(start.elapsed().as_secs_f64() * 1e6 / batch.count as f64);
        }
    }
    Ok(Outputs { spectra, classes, per_patch_us: best })
}

fn compare(backend: &Backend, reference: &Outputs, other: &Outputs, t: &Thresholds) -> CheckReport {
    let n = reference.spectra.len().max(1) as f64;
    let mse = reference.spectra.iter().zip(&other.spectra).map(|(a, b)| f64::from(a - b).powi(2)).sum::<f64>() / n;
    let same = reference.classes.iter().zip(&other.classes).filter(|(a, b)| a == b).count();
    let agreement = same as f64 / reference.classes.len().max(1) as f64;
    let agrees = mse <= t.max_spectrum_mse && agreement >= t.min_class_agreement;
    CheckReport {
        provider: backend.provider(),
        precision: backend.precision(),
        patches: reference.classes.len(),
        per_patch_us: other.per_patch_us,
        spectrum_mse_delta: mse,
        class_agreement: agreement,
        outcome: if agrees { CandidateOutcome::Slower } else { CandidateOutcome::Disagreed },
    }
}

/// How the check picks among the candidates that agree.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pick {
    /// The fastest, the CPU EP included (`inference.provider = "auto"`).
    Fastest,
    /// The fastest of the candidates that agree, even where the CPU EP is faster: the
    /// provider was named (its precisions may be several candidates).
    Named,
}

/// Runs the check batch on the CPU engine and on each candidate `build` yields, and returns
/// the engine `pick` says among those that agree (the CPU one when none does), with every report (the CPU
/// EP's first, the chosen one marked [`CandidateOutcome::Chosen`]; a candidate that failed
/// to load or run is [`CandidateOutcome::FailedToLoad`]).
pub fn choose<E: CheckedEngine>(
    mut cpu: E,
    candidates: Vec<Backend>,
    batch: &CheckBatch,
    thresholds: &Thresholds,
    pick: Pick,
    mut build: impl FnMut(Backend) -> Result<E, EngineError>,
) -> Result<(E, Vec<CheckReport>), EngineError> {
    let reference = run_batch(&mut cpu, batch)?;
    let mut reports = vec![compare(&Backend::Cpu, &reference, &reference, thresholds)];
    // The engine, its time per patch and its report's index.
    let mut best = (cpu, reference.per_patch_us, 0);
    for backend in candidates {
        let name = backend.name();
        let failed = CheckReport::failed(&backend);
        let mut engine = match build(backend) {
            Ok(engine) => engine,
            Err(e) => {
                tracing::warn!(provider = name, error = %Chain(&e), "provider failed to load; not a candidate");
                reports.push(failed);
                continue;
            }
        };
        let outputs = match run_batch(&mut engine, batch) {
            Ok(o) => o,
            Err(e) => {
                tracing::warn!(
                    provider = name,
                    error = %Chain(&e),
                    "provider failed on the check batch; not a candidate"
                );
                reports.push(failed);
                continue;
            }
        };
        let report = compare(engine.backend(), &reference, &outputs, thresholds);
        if report.agrees() {
            tracing::info!(
                provider = name,
                per_patch_us = report.per_patch_us,
                spectrum_mse_delta = report.spectrum_mse_delta,
                class_agreement = report.class_agreement,
                "provider agrees with the CPU EP"
            );
            let beats = match pick {
                Pick::Fastest => report.per_patch_us < best.1,
                Pick::Named => best.2 == 0 || report.per_patch_us < best.1,
            };
            if beats {
                best = (engine, report.per_patch_us, reports.len());
            }
        } else {
            tracing::warn!(
                provider = name,
                spectrum_mse_delta = report.spectrum_mse_delta,
                class_agreement = report.class_agreement,
                ?thresholds,
                "provider disagrees with the CPU EP; not used"
            );
        }
        reports.push(report);
    }
    tracing::info!(
        provider = best.0.backend().name(),
        precision = best.0.backend().precision().name(),
        per_patch_us = best.1,
        cpu_per_patch_us = reference.per_patch_us,
        patches = batch.count,
        "execution provider chosen by the check batch"
    );
    reports[best.2].outcome = CandidateOutcome::Chosen;
    Ok((best.0, reports))
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOOSE: Thresholds = Thresholds { max_spectrum_mse: 1e-5, min_class_agreement: 0.995 };

    fn outputs(spectra: Vec<f32>, classes: Vec<usize>) -> Outputs {
        Outputs { spectra, classes, per_patch_us: 1.0 }
    }

    #[test]
    fn identical_outputs_agree_and_exact_agreement_refuses_any_difference() {
        let reference = outputs(vec![0.2, 0.4, 0.6, 0.8], vec![1, 2]);
        assert!(compare(&Backend::Cpu, &reference, &reference, &LOOSE).agrees());
        let nudged = outputs(vec![0.2, 0.4, 0.6, 0.8 + 1e-4], vec![1, 2]);
        assert!(compare(&Backend::Cpu, &reference, &nudged, &LOOSE).agrees(), "a 1e-4 nudge is within 1e-5 MSE");
        let exact = Thresholds { max_spectrum_mse: 0.0, ..LOOSE };
        let report = compare(&Backend::Cpu, &reference, &nudged, &exact);
        assert!(!report.agrees() && report.spectrum_mse_delta > 0.0, "{report:?}");
    }

    #[test]
    fn a_spectrum_or_class_difference_beyond_the_thresholds_disagrees() {
        let reference = outputs(vec![0.5; 8], (0..200).map(|i| i % 4).collect());
        let far = outputs(vec![0.51; 8], reference.classes.clone());
        let report = compare(&Backend::Cpu, &reference, &far, &LOOSE);
        assert!(!report.agrees() && (report.spectrum_mse_delta - 1e-4).abs() < 1e-6, "{report:?}");
        // Two classes in 200 differ: 99 % agreement, below 99.5 %.
        let mut classes = reference.classes.clone();
        classes[0] += 1;
        classes[1] += 1;
        let report = compare(&Backend::Cpu, &reference, &outputs(vec![0.5; 8], classes), &LOOSE);
        assert!(!report.agrees() && (report.class_agreement - 0.99).abs() < 1e-9, "{report:?}");
    }

    #[test]
    fn reports_become_stats_candidates_with_their_outcome() {
        let reference = outputs(vec![0.2, 0.4], vec![1]);
        let agreed = compare(&Backend::Cpu, &reference, &reference, &LOOSE).candidate();
        assert_eq!(
            (agreed.provider, agreed.precision, agreed.outcome),
            (InferenceProvider::Cpu as u32, InferencePrecision::Fp32 as u32, CandidateOutcome::Slower as u32)
        );
        assert_eq!((agreed.per_patch_us, agreed.spectrum_mse, agreed.class_agreement), (1.0, 0.0, 1.0));
        let failed = CheckReport::failed(&Backend::Cuda);
        assert!(!failed.agrees());
        let failed = failed.candidate();
        assert_eq!((failed.provider, failed.outcome), (InferenceProvider::Cuda as u32, CandidateOutcome::FailedToLoad as u32));
        assert_eq!(failed.per_patch_us, 0.0, "nothing measured");
    }
}
