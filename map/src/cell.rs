//! A map cell's state and what every floor of the map shares about it: the per-cell state
//! ([`CellState`]), one model observation ([`Observation`]), the fusion parameters
//! ([`FusionParams`]) and a fusion's outcome ([`FuseOutcome`]).
//!
//! This is the map's bottom floor: the filters ([`crate::fusion`]), the error
//! calibration ([`crate::calibration`]), the contact layer ([`crate::contact`]) and
//! the planner-facing cell ([`crate::planner_cell`]) all build on it, and it imports
//! none of them.

use terraspec_ipc::{MAX_CLASSES, MAX_CONDITIONS};

use crate::novelty::Novelty;
use terraspec_core::config::raw::RawFusion;

/// Friction observations kept for re-initialising a cell after a shift.
pub const RING_LEN: usize = 4;

/// Variance added to a cell's measured friction when the model confirms a shift (the
/// contacts describe the surface as it was); a measured variance this large marks the
/// measurement as forgotten, and the next contact sample starts it afresh.
pub const FORGET_VARIANCE: f32 = 1.0;

/// Per-cell filter state (snapshots store it field by field, `snapshot.rs`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellState {
    /// Stamp of the newest fused observation (ns), 0 if never.
    pub last_ns: u64,
    /// Stamp of the last confirmed condition shift (ns), 0 if never.
    pub shift_ns: u64,
    /// Fused friction coefficient.
    pub friction_mean: f32,
    /// Variance of [`Self::friction_mean`] at [`Self::last_ns`].
    pub friction_var: f32,
    /// Dirichlet class evidence (unnormalised); probabilities are `alpha / Σ alpha`.
    pub class_evidence: [f32; MAX_CLASSES],
    /// Dirichlet surface-condition evidence, like [`Self::class_evidence`] (zero while the
    /// model has no condition head).
    pub condition_evidence: [f32; MAX_CONDITIONS],
    /// Upper CUSUM sum on normalised friction innovations.
    pub cusum_up: f32,
    /// Lower CUSUM sum on normalised friction innovations.
    pub cusum_down: f32,
    /// One-sided CUSUM sum on the spectral innovation statistic.
    pub cusum_spectrum: f32,
    /// Running mean of the normalised squared spectral innovation (1 when the filter is consistent).
    pub spectrum_nis: f32,
    /// Last [`RING_LEN`] friction measurements.
    pub ring_z: [f32; RING_LEN],
    /// Measurement variances of [`Self::ring_z`].
    pub ring_r: [f32; RING_LEN],
    /// RMS distance of the fused spectrum to the nearest class prototype.
    pub novelty: f32,
    /// Observations fused since the cell was first seen.
    pub observations: u32,
    /// Observations fused since the cell was last (re)initialised.
    pub since_reset: u32,
    /// Observations since each CUSUM sum (up, down, spectrum) last left zero.
    pub run_len: [u32; 3],
    /// Ring slot the next friction measurement goes to.
    pub ring_head: u32,
    /// 1 when the state was restored from a snapshot and no observation was fused since.
    pub restored: u32,
    /// Friction measured by contacts (`contact::measured`).
    pub measured_mean: f32,
    /// Variance of [`Self::measured_mean`] at [`Self::measured_ns`], before the sources'
    /// shared error.
    pub measured_var: f32,
    /// Stamp of the newest contact sample (ns), 0 if never.
    pub measured_ns: u64,
    /// Contact samples fused since the cell was first touched.
    pub measurements: u32,
    /// Contact samples behind [`Self::measured_mean`] since it was last reset.
    pub measured_since_reset: u32,
    /// Bit i set: dense source i contributed since that reset.
    pub measured_sources: u32,
    /// 1 while the cell waits in the contact layer's pairing queue.
    pub pair_pending: u32,
}

impl CellState {
    /// A cell that was never observed.
    pub const EMPTY: CellState = CellState {
        last_ns: 0,
        shift_ns: 0,
        friction_mean: 0.0,
        friction_var: 0.0,
        class_evidence: [0.0; MAX_CLASSES],
        condition_evidence: [0.0; MAX_CONDITIONS],
        cusum_up: 0.0,
        cusum_down: 0.0,
        cusum_spectrum: 0.0,
        spectrum_nis: 1.0,
        ring_z: [0.0; RING_LEN],
        ring_r: [0.0; RING_LEN],
        novelty: 0.0,
        observations: 0,
        since_reset: 0,
        run_len: [0; 3],
        ring_head: 0,
        restored: 0,
        measured_mean: 0.0,
        measured_var: 0.0,
        measured_ns: 0,
        measurements: 0,
        measured_since_reset: 0,
        measured_sources: 0,
        pair_pending: 0,
    };

    /// True once the cell holds at least one observation.
    pub fn is_observed(&self) -> bool {
        self.observations > 0
    }

    /// True once the cell holds anything of its own: a view or a wheel contact.
    pub fn holds_evidence(&self) -> bool {
        self.is_observed() || self.measurements > 0
    }

    /// The cell's class and condition probabilities (its normalised evidence; all zero
    /// before any evidence).
    pub fn probabilities(&self) -> ([f32; MAX_CLASSES], [f32; MAX_CONDITIONS]) {
        (normalised(&self.class_evidence), self.condition_probabilities())
    }

    /// The cell's condition probabilities alone.
    pub fn condition_probabilities(&self) -> [f32; MAX_CONDITIONS] {
        normalised(&self.condition_evidence)
    }

    /// The model saw the surface change: what the contacts said no longer holds.
    pub fn forget_measured(&mut self) {
        if self.measurements > 0 {
            self.measured_var += FORGET_VARIANCE;
            self.measured_since_reset = 0;
        }
    }
}

/// `evidence` normalised to sum to 1 (all zero when it sums to none).
fn normalised<const N: usize>(evidence: &[f32; N]) -> [f32; N] {
    let total: f32 = evidence.iter().sum();
    if total > 0.0 {
        evidence.map(|a| a / total)
    } else {
        [0.0; N]
    }
}

impl Default for CellState {
    fn default() -> Self {
        Self::EMPTY
    }
}

/// One model observation of a cell.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Stamp of the frame the patch came from (ns).
    pub stamp_ns: u64,
    /// Patch quality weight in (0, 1]; measurement variances are divided by it.
    pub quality: f32,
    /// Predicted spectrum, B bands of reflectance.
    pub spectrum: &'a [f32],
    /// Class probabilities (softmax of the model logits), C ≤ [`MAX_CLASSES`] entries.
    pub class_probs: &'a [f32],
    /// Surface-condition probabilities, M ≤ [`MAX_CONDITIONS`] entries; empty for a model
    /// without a condition head.
    pub condition_probs: &'a [f32],
    /// Predicted friction coefficient.
    pub friction_mean: f32,
    /// Model log-variance of [`Self::friction_mean`].
    pub friction_log_var: f32,
    /// The patch's embedding (the friction learner's appearance); empty for a model
    /// without one.
    pub embedding: &'a [f32],
}

/// Fusion parameters, built from the `[fusion]` config section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionParams {
    /// Friction variance added per second without observation.
    pub friction_process_noise: f32,
    /// Floor of the friction measurement variance.
    pub friction_min_variance: f32,
    /// Factor applied to the class evidence at each observation of quality 1 (λ^w at quality w).
    pub class_forgetting: f32,
    /// Spectrum variance per band added per second without observation.
    pub spectrum_process_noise: f32,
    /// Measurement variance of one band of a predicted spectrum at quality 1.
    pub spectrum_noise: f32,
    /// CUSUM allowance k (in standard deviations).
    pub cusum_drift: f32,
    /// CUSUM threshold h: a shift is confirmed when a sum exceeds it.
    pub cusum_threshold: f32,
    /// Observations since the last (re)initialisation before a shift may be confirmed.
    pub shift_min_observations: u32,
    /// The spectral change statistic fits out a gain on the whole spectrum before it
    /// judges the view (`fusion.spectral-shift-ignores-gain`).
    pub spectral_shift_ignores_gain: bool,
    /// How long the SHIFTED flag stays on after a shift (ns).
    pub shift_hold_ns: u64,
    /// Novelty above which a cell is NOVEL: `fusion.novelty-score-threshold` for a model with
    /// a calibrated score, `fusion.novelty-prototype-distance` (RMS distance) for prototypes
    /// ([`FusionParams::for_novelty`]).
    pub novelty_threshold: f32,
    /// Friction variance a NOVEL cell's model friction gains: ground unlike any training
    /// surface has a friction the model does not know.
    pub novelty_friction_var: f32,
    /// Share of the class and condition evidence kept through a confirmed shift.
    pub shift_evidence_keep: f32,
    /// Time constant (s) of the class evidence's fading while unseen (0: never).
    pub class_memory_s: f32,
    /// Time constant (s) of the condition evidence's fading while unseen (0: never).
    pub condition_memory_s: f32,
    /// κ: the share of the model's friction variance that is independent from view to view
    /// ([`crate::calibration`]); 1 from the config, the map's running estimate at run time.
    pub friction_independent_share: f32,
}

impl From<&RawFusion> for FusionParams {
    fn from(raw: &RawFusion) -> Self {
        FusionParams {
            friction_process_noise: raw.friction_process_noise as f32,
            friction_min_variance: raw.friction_min_variance as f32,
            class_forgetting: raw.class_forgetting as f32,
            spectrum_process_noise: raw.spectrum_process_noise as f32,
            spectrum_noise: raw.spectrum_noise as f32,
            cusum_drift: raw.cusum_drift as f32,
            cusum_threshold: raw.cusum_threshold as f32,
            shift_min_observations: raw.shift_min_observations,
            spectral_shift_ignores_gain: raw.spectral_shift_ignores_gain,
            shift_hold_ns: raw.shift_hold_ms.saturating_mul(1_000_000),
            novelty_threshold: raw.novelty_prototype_distance as f32,
            novelty_friction_var: (raw.novelty_friction_std * raw.novelty_friction_std) as f32,
            shift_evidence_keep: raw.shift_evidence_keep as f32,
            class_memory_s: raw.class_memory_s as f32,
            condition_memory_s: raw.condition_memory_s as f32,
            friction_independent_share: 1.0,
        }
    }
}

impl FusionParams {
    /// The parameters for a model scoring novelty with `novelty`: a calibrated score
    /// compares with `fusion.novelty-score-threshold`, a prototype distance with
    /// `fusion.novelty-prototype-distance`.
    pub fn for_novelty(raw: &RawFusion, novelty: &Novelty) -> FusionParams {
        let threshold =
            if novelty.is_calibrated() { raw.novelty_score_threshold } else { raw.novelty_prototype_distance };
        FusionParams { novelty_threshold: threshold as f32, ..FusionParams::from(raw) }
    }
}

/// Outcome of one [`fuse`](crate::fusion::fuse) call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuseOutcome {
    /// A condition shift was confirmed and the shifted layer re-initialised.
    pub shifted: bool,
    /// The repeat-view statistic u of this view and the cell's previous one
    /// ([`crate::calibration`]), when both came after the cell's last shift.
    pub repeat_view: Option<f32>,
}

/// Seconds from `from_ns` to `to_ns`; 0 if `to_ns` is earlier.
pub fn seconds_between(from_ns: u64, to_ns: u64) -> f32 {
    (to_ns.saturating_sub(from_ns) as f64 * 1e-9) as f32
}
