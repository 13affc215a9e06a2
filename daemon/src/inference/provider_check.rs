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
/// (and warms the provider up). The passes are interleaved across the providers, so that a
/// stretch of load from another process slows each of them alike, and each provider's best
/// counts. Three cost about 2 s per candidate on two cores, paid once per machine, model
/// and runtimes ([`crate::inference::choice_cache`]).
const TIMED_PASSES: usize = 3;

/// How much faster than the CPU EP a candidate must be for `auto` to take it: a tie within
/// timing noise keeps the reference.
const MARGIN: f64 = 0.05;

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

    /// The first `n` patches (all of them when there are fewer).
    fn head(&self, n: usize) -> CheckBatch {
        let count = n.min(self.count);
        let patch = self.patches.len() / self.count.max(1);
        CheckBatch { patches: self.patches[..count * patch].to_vec(), count }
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

/// Patches a remembered choice is confirmed on at start-up (two runs of each engine at the
/// default batch): a remembered provider is not re-timed, but it must still agree.
pub const CONFIRM_PATCHES: usize = 64;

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
}

/// The batch through `engine` in runs of its largest batch, calling `each` after every run
/// with the run's size.
fn pass<E: CheckedEngine>(engine: &mut E, batch: &CheckBatch, mut each: impl FnMut(&E, usize)) -> Result<(), EngineError> {
    let patch = engine.info().patch_bytes();
    for chunk in batch.patches.chunks(engine.max_batch() * patch) {
        let n = chunk.len() / patch;
        engine.input_mut()[..chunk.len()].copy_from_slice(chunk);
        engine.run(n)?;
        each(engine, n);
    }
    Ok(())
}

/// The spectra and classes `engine` gives the batch (its first, untimed pass).
fn outputs_of(engine: &mut impl CheckedEngine, batch: &CheckBatch) -> Result<Outputs, EngineError> {
    let k = engine.info().class_count();
    let mut out = Outputs { spectra: Vec::new(), classes: Vec::with_capacity(batch.count) };
    pass(engine, batch, |engine, n| {
        let p = engine.predictions(n);
        out.spectra.extend_from_slice(p.output(Output::Spectrum));
        out.classes.extend(p.output(Output::ClassLogits).chunks(k).map(|logits| argmax(logits).0));
    })?;
    Ok(out)
}

/// One timed pass: wall time per patch (µs).
fn timed_pass(engine: &mut impl CheckedEngine, batch: &CheckBatch) -> Result<f64, EngineError> {
    let start = Instant::now();
    pass(engine, batch, |_, _| {})?;
    Ok(start.elapsed().as_secs_f64() * 1e6 / batch.count as f64)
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
        per_patch_us: 0.0,
        spectrum_mse_delta: mse,
        class_agreement: agreement,
        outcome: if agrees { CandidateOutcome::Slower } else { CandidateOutcome::Disagreed },
    }
}

/// Whether `remembered`, the provider an earlier check chose, still agrees with `cpu` on
/// the first [`CONFIRM_PATCHES`] patches of the batch (untimed): the cache's key covers the
/// CPU, the model and the runtimes, and this covers what it cannot (a library replaced in
/// place).
pub fn confirm<E: CheckedEngine>(
    cpu: &mut E,
    remembered: &mut E,
    batch: &CheckBatch,
    thresholds: &Thresholds,
) -> Result<bool, EngineError> {
    let sample = batch.head(CONFIRM_PATCHES);
    let reference = outputs_of(cpu, &sample)?;
    let outputs = outputs_of(remembered, &sample)?;
    Ok(compare(remembered.backend(), &reference, &outputs, thresholds).agrees())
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
    let reference = outputs_of(&mut cpu, batch)?;
    let mut reports = vec![compare(&Backend::Cpu, &reference, &reference, thresholds)];
    // The engines still in the race, with their report's index; the CPU EP first.
    let mut racing = vec![(cpu, 0)];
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
        let outputs = match outputs_of(&mut engine, batch) {
            Ok(outputs) => outputs,
            Err(e) => {
                warn_failed_run(name, &e);
                reports.push(failed);
                continue;
            }
        };
        let report = compare(engine.backend(), &reference, &outputs, thresholds);
        if report.agrees() {
            racing.push((engine, reports.len()));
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
    let mut best_us = vec![f64::INFINITY; racing.len()];
    let mut dropped = vec![false; racing.len()];
    for _ in 0..TIMED_PASSES {
        for (i, (engine, index)) in racing.iter_mut().enumerate() {
            if dropped[i] {
                continue;
            }
            match timed_pass(engine, batch) {
                Ok(us) => best_us[i] = best_us[i].min(us),
                // The CPU EP is the reference: its failure fails the load.
                Err(e) if *index == 0 => return Err(e),
                Err(e) => {
                    warn_failed_run(engine.backend().name(), &e);
                    reports[*index] = CheckReport::failed(engine.backend());
                    (best_us[i], dropped[i]) = (f64::INFINITY, true);
                }
            }
        }
    }
    for (i, (engine, index)) in racing.iter().enumerate() {
        if dropped[i] {
            continue;
        }
        reports[*index].per_patch_us = best_us[i];
        if *index > 0 {
            let r = &reports[*index];
            tracing::info!(
                provider = engine.backend().name(),
                precision = engine.backend().precision().name(),
                per_patch_us = r.per_patch_us,
                cpu_per_patch_us = best_us[0],
                spectrum_mse_delta = r.spectrum_mse_delta,
                class_agreement = r.class_agreement,
                "provider agrees with the CPU EP"
            );
        }
    }
    let winner = pick_winner(&best_us, pick);
    let (engine, index) = racing.swap_remove(winner);
    tracing::info!(
        provider = engine.backend().name(),
        precision = engine.backend().precision().name(),
        per_patch_us = best_us[winner],
        cpu_per_patch_us = best_us[0],
        patches = batch.count,
        "execution provider chosen by the check batch"
    );
    reports[index].outcome = CandidateOutcome::Chosen;
    Ok((engine, reports))
}

fn warn_failed_run(provider: &str, e: &EngineError) {
    tracing::warn!(provider, error = %Chain(e), "provider failed on the check batch; not a candidate");
}

/// Which of the racing engines (times per patch, the CPU EP's first; infinite for one that
/// failed) `pick` takes: the fastest, a candidate only when it beats the CPU EP by
/// [`MARGIN`]; for a named provider, the fastest candidate, the CPU EP only when none
/// agreed and ran.
fn pick_winner(best_us: &[f64], pick: Pick) -> usize {
    let fastest = |from: usize| {
        (from..best_us.len()).filter(|&i| best_us[i].is_finite()).min_by(|&a, &b| best_us[a].total_cmp(&best_us[b]))
    };
    match pick {
        Pick::Named => fastest(1).unwrap_or(0),
        Pick::Fastest => fastest(1).filter(|&i| best_us[i] < best_us[0] * (1.0 - MARGIN)).unwrap_or(0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOOSE: Thresholds = Thresholds { max_spectrum_mse: 1e-5, min_class_agreement: 0.995 };

    fn outputs(spectra: Vec<f32>, classes: Vec<usize>) -> Outputs {
        Outputs { spectra, classes }
    }

    #[test]
    fn auto_takes_a_candidate_only_when_it_beats_the_cpu_ep_by_the_margin_and_a_named_one_whenever_it_agrees() {
        assert_eq!(pick_winner(&[100.0, 96.0], Pick::Fastest), 0, "4 % faster is a tie");
        assert_eq!(pick_winner(&[100.0, 96.0, 80.0], Pick::Fastest), 2);
        assert_eq!(pick_winner(&[100.0, 120.0, 130.0], Pick::Named), 1, "named: its fastest, even if slower");
        assert_eq!(pick_winner(&[100.0], Pick::Named), 0, "none agreed");
        assert_eq!(pick_winner(&[100.0], Pick::Fastest), 0);
        assert_eq!(pick_winner(&[100.0, f64::INFINITY], Pick::Named), 0, "a candidate that failed its passes");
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
        assert_eq!((agreed.per_patch_us, agreed.spectrum_mse, agreed.class_agreement), (0.0, 0.0, 1.0));
        let failed = CheckReport::failed(&Backend::Cuda);
        assert!(!failed.agrees());
        let failed = failed.candidate();
        assert_eq!((failed.provider, failed.outcome), (InferenceProvider::Cuda as u32, CandidateOutcome::FailedToLoad as u32));
        assert_eq!(failed.per_patch_us, 0.0, "nothing measured");
    }
}
