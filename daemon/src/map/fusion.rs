//! Per-cell temporal fusion of model observations (`docs/perception.md`, section Fusion).
//!
//! Each map cell carries a [`CellState`]: a scalar Kalman filter on friction, Dirichlet class
//! evidence with exponential forgetting, and CUSUM change detectors on the normalised friction
//! and spectral innovations. Its fused spectrum lives in the caller's flat arrays and follows
//! a per-band Kalman smoother whose gain rises when the innovations stay larger than predicted.
//! Time comes from observation stamps only, never from the wall clock. Neither [`fuse`] nor
//! [`to_cell`] allocates.

use terraspec_ipc::map::{cell_flags, condition_evidence, provenance, Cell};
use terraspec_ipc::{MAX_CLASSES, MAX_CONDITIONS};

use terraspec_core::config::raw::RawFusion;
use terraspec_core::probs::argmax;
use crate::map::contact::ContactLayer;
use crate::map::novelty::Novelty;
use crate::map::spectral_noise::SpectralNoise;

/// Friction observations kept for re-initialising a cell after a shift.
pub const RING_LEN: usize = 4;

/// Weight of the newest observation in the running mean of normalised spectral innovations.
const SPECTRUM_ADAPT_RATE: f32 = 0.2;

/// Cap on the model's friction log-variance (variance 5e8: no information, still finite).
const MAX_LOG_VARIANCE: f32 = 20.0;

/// Friction innovations beyond this many standard deviations get Huber weights: the view
/// counts as if its variance were larger by |ν| / HUBER_K, so one wild view (a glare, a
/// heavy tail) cannot drag the estimate, while a run of them still moves it.
const HUBER_K: f32 = 2.5;

/// The friction CUSUM's input is clipped to this many standard deviations, so no single
/// heavy-tailed view, nor two, confirms a shift; a real shift (persistent) still fires
/// within four views at the default drift and threshold (4 × (4 − 1) > 9).
const FRICTION_CUSUM_CLIP: f32 = 4.0;

/// Views' worth of independent noise added to the friction variance when the spectrum
/// shifts: the friction estimate is kept, and the next views may move it fast if the
/// shift (rain, say) changed it too.
const SPECTRAL_SHIFT_DOUBT: f32 = 4.0;

/// Index of each CUSUM run counter in [`CellState::run_len`].
const RUN_UP: usize = 0;
const RUN_DOWN: usize = 1;
const RUN_SPECTRUM: usize = 2;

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

    /// The cell's class and condition probabilities (its normalised evidence; all zero
    /// before any evidence).
    pub fn probabilities(&self) -> ([f32; MAX_CLASSES], [f32; MAX_CONDITIONS]) {
        fn normalised<const N: usize>(evidence: &[f32; N]) -> [f32; N] {
            let total: f32 = evidence.iter().sum();
            if total > 0.0 {
                evidence.map(|a| a / total)
            } else {
                [0.0; N]
            }
        }
        (normalised(&self.class_evidence), normalised(&self.condition_evidence))
    }

    fn push_ring(&mut self, z: f32, r: f32) {
        let slot = self.ring_head as usize % RING_LEN;
        self.ring_z[slot] = z;
        self.ring_r[slot] = r;
        self.ring_head = ((slot + 1) % RING_LEN) as u32;
    }

    /// The newest ring entry: a friction measurement and its variance.
    fn newest_ring(&self) -> (f32, f32) {
        let slot = (self.ring_head as usize + RING_LEN - 1) % RING_LEN;
        (self.ring_z[slot], self.ring_r[slot])
    }

    /// Inverse-variance mean and variance of the newest `n` ring entries.
    fn ring_estimate(&self, n: usize) -> (f32, f32) {
        let (mut sw, mut swz) = (0.0, 0.0);
        for i in 0..n.clamp(1, RING_LEN) {
            let slot = (self.ring_head as usize + RING_LEN - 1 - i) % RING_LEN;
            sw += 1.0 / self.ring_r[slot];
            swz += self.ring_z[slot] / self.ring_r[slot];
        }
        (swz / sw, 1.0 / sw)
    }

    fn reset_spectral_detector(&mut self) {
        self.cusum_spectrum = 0.0;
        self.run_len[RUN_SPECTRUM] = 0;
        self.spectrum_nis = 1.0;
    }

    fn reset_detectors(&mut self) {
        (self.cusum_up, self.cusum_down, self.cusum_spectrum) = (0.0, 0.0, 0.0);
        self.run_len = [0; 3];
        self.spectrum_nis = 1.0;
        self.since_reset = 0;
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
    /// ([`crate::map::calibration`]); 1 from the config, the map's running estimate at run time.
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
        let threshold = if novelty.is_calibrated() { raw.novelty_score_threshold } else { raw.novelty_prototype_distance };
        FusionParams { novelty_threshold: threshold as f32, ..FusionParams::from(raw) }
    }
}

/// Outcome of one [`fuse`] call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuseOutcome {
    /// A condition shift was confirmed and the shifted layer re-initialised.
    pub shifted: bool,
    /// The repeat-view statistic u of this view and the cell's previous one
    /// ([`crate::map::calibration`]), when both came after the cell's last shift.
    pub repeat_view: Option<f32>,
}

/// Which layer a confirmed shift re-initialises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Shift {
    /// The friction CUSUM fired (run length of its triggering run).
    Friction(u32),
    /// The spectral CUSUM fired.
    Spectrum,
}

/// Fuses one observation into a cell.
///
/// `spectrum_mean`/`spectrum_var` are the cell's fused spectrum and per-band variance (B
/// bands); `novelty` scores the fused spectrum; `noise`, the model's spectral error
/// covariance, whitens the spectral change statistic (without it, bands count as
/// independent). Observations with a non-finite value or a quality outside (0, 1] are
/// ignored.
pub fn fuse(
    state: &mut CellState,
    spectrum_mean: &mut [f32],
    spectrum_var: &mut [f32],
    obs: &Observation,
    params: &FusionParams,
    novelty: &Novelty,
    noise: Option<&SpectralNoise>,
) -> FuseOutcome {
    if !is_valid(obs) {
        return FuseOutcome { shifted: false, repeat_view: None };
    }
    let r = friction_variance(obs, params);
    let mut repeat_view = (state.is_observed() && state.since_reset > 0).then(|| {
        let (z, r_prev) = state.newest_ring();
        (obs.friction_mean - z).powi(2) / (r + r_prev)
    });
    state.push_ring(obs.friction_mean, r);
    let shift = if state.is_observed() {
        fuse_observed(state, spectrum_mean, spectrum_var, obs, params, r, noise)
    } else {
        initialise(state, spectrum_mean, spectrum_var, obs, params, r);
        None
    };
    if let Some(shift) = shift {
        state.shift_ns = obs.stamp_ns;
        repeat_view = None;
        // Wheels measured the friction that just changed; a lighting-only (spectral)
        // shift leaves it.
        if matches!(shift, Shift::Friction(_)) {
            crate::map::contact::measured::forget(state);
        }
    }
    let shifted = shift.is_some();
    state.observations = state.observations.saturating_add(1);
    state.since_reset = state.since_reset.saturating_add(1);
    state.last_ns = state.last_ns.max(obs.stamp_ns);
    state.restored = 0;
    state.novelty = novelty.score(spectrum_mean);
    FuseOutcome { shifted, repeat_view }
}

/// Writes the planner-facing [`Cell`] of a cell as seen at `now_ns`; `contacts` gives its
/// friction where wheels measured it or taught the model.
pub fn to_cell(
    state: &CellState,
    now_ns: u64,
    stale_after_ns: u64,
    params: &FusionParams,
    contacts: &ContactLayer,
    out: &mut Cell,
) {
    *out = Cell::UNOBSERVED;
    if !state.is_observed() && state.measurements == 0 {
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
    let conditions: f32 = state.condition_evidence.iter().sum();
    if conditions > 0.0 {
        for (p, a) in out.condition_probs.iter_mut().zip(&state.condition_evidence) {
            *p = a / conditions;
        }
        out.condition_id = argmax(&out.condition_probs).0 as u8;
        // The head is the condition's only evidence so far. `condition_since_ns` stays 0
        // (unknown): the map does not track when the argmax condition last changed (its
        // `shift_ns` is the last CUSUM shift, which neither implies nor follows one) until
        // the condition issue (28) does.
        out.condition_evidence = condition_evidence::HEAD;
    }
    let model_var = friction_std_at(state, now_ns, params).powi(2);
    let friction = contacts.cell_friction(state, model_var, now_ns);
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
/// ([`crate::map::calibration::shared_share`] of κ) of its best recent view's reported variance.
fn shared_error_floor(state: &CellState, params: &FusionParams) -> f32 {
    let shared = crate::map::calibration::shared_share(params.friction_independent_share);
    let best = state.ring_r.iter().copied().filter(|r| *r > 0.0).reduce(f32::min).unwrap_or(0.0);
    shared * best
}

fn is_valid(obs: &Observation) -> bool {
    obs.quality > 0.0
        && obs.quality <= 1.0
        && obs.friction_mean.is_finite()
        && obs.friction_log_var.is_finite()
        && obs.spectrum.iter().chain(obs.class_probs).chain(obs.condition_probs).all(|v| v.is_finite())
}

/// Measurement variance R = max(exp(log_var), floor) / quality, kept finite.
fn friction_variance(obs: &Observation, params: &FusionParams) -> f32 {
    obs.friction_log_var.min(MAX_LOG_VARIANCE).exp().max(params.friction_min_variance) / obs.quality
}

fn seconds_between(from_ns: u64, to_ns: u64) -> f32 {
    (to_ns.saturating_sub(from_ns) as f64 * 1e-9) as f32
}

fn initialise(
    state: &mut CellState,
    mean: &mut [f32],
    var: &mut [f32],
    obs: &Observation,
    params: &FusionParams,
    r: f32,
) {
    (state.friction_mean, state.friction_var) = (obs.friction_mean, params.friction_independent_share * r);
    reset_spectrum(mean, var, obs, params);
    state.class_evidence = [0.0; MAX_CLASSES];
    state.condition_evidence = [0.0; MAX_CONDITIONS];
    add_class_evidence(state, obs);
    state.reset_detectors();
}

/// Predicts, tests for a shift, re-initialises the layer that shifted, and updates the
/// rest; returns the shift, if one was confirmed.
///
/// The filter takes κ r as a view's independent noise (κ the map's running estimate,
/// [`crate::map::calibration`]) and Huber-weights friction innovations beyond [`HUBER_K`]. A
/// friction shift re-initialises friction from the views of its CUSUM run; a spectral one
/// re-initialises the spectrum and adds [`SPECTRAL_SHIFT_DOUBT`] views' worth of doubt to
/// friction instead of replacing it. Either keeps [`FusionParams::shift_evidence_keep`] of
/// the class and condition evidence.
fn fuse_observed(
    state: &mut CellState,
    mean: &mut [f32],
    var: &mut [f32],
    obs: &Observation,
    params: &FusionParams,
    r: f32,
    noise: Option<&SpectralNoise>,
) -> Option<Shift> {
    let dt = seconds_between(state.last_ns, obs.stamp_ns);
    let r_own = params.friction_independent_share * r;
    let mut p = state.friction_var + params.friction_process_noise * dt;
    let nu = (obs.friction_mean - state.friction_mean) / (p + r_own).sqrt();
    let r_band = params.spectrum_noise / obs.quality;
    let q_band = params.spectrum_process_noise * dt;
    let nis = match noise.filter(|n| n.bands() == mean.len()) {
        Some(noise) => noise.nis(mean, var, obs.spectrum, q_band, obs.quality),
        None => spectral_nis(mean, var, obs.spectrum, q_band, r_band),
    };
    let shift = update_cusums(state, nu, nis, params);
    match shift {
        Some(Shift::Friction(run)) => {
            let (x, ring_var) = state.ring_estimate(run as usize);
            (state.friction_mean, state.friction_var) = (x, params.friction_independent_share * ring_var);
        }
        Some(Shift::Spectrum) => {
            reset_spectrum(mean, var, obs, params);
            p += SPECTRAL_SHIFT_DOUBT * r_own;
        }
        None => {}
    }
    if !matches!(shift, Some(Shift::Friction(_))) {
        let nu = (obs.friction_mean - state.friction_mean) / (p + r_own).sqrt();
        let weight = (HUBER_K / nu.abs()).min(1.0);
        let gain = p / (p + r_own / weight);
        state.friction_mean += gain * (obs.friction_mean - state.friction_mean);
        state.friction_var = (1.0 - gain) * p;
    }
    if let Some(shift) = shift {
        let keep = params.shift_evidence_keep;
        for a in state.class_evidence.iter_mut().chain(&mut state.condition_evidence) {
            *a *= keep;
        }
        match shift {
            Shift::Friction(_) => state.reset_detectors(),
            // The friction detectors run on: rain moves friction too, and their sums
            // confirm it a view or two later.
            Shift::Spectrum => state.reset_spectral_detector(),
        }
    } else {
        // Forgetting per unit of evidence and of time: a view at quality w forgets λ^w, so
        // a run of poor views cannot erase what good ones established faster than it adds
        // its own weight, and Δt unseen forgets exp(−Δt / T).
        let keep = params.class_forgetting.powf(obs.quality);
        let faded = |memory_s: f32| if memory_s > 0.0 { keep * (-dt / memory_s).exp() } else { keep };
        let (class_keep, condition_keep) = (faded(params.class_memory_s), faded(params.condition_memory_s));
        state.class_evidence.iter_mut().for_each(|a| *a *= class_keep);
        state.condition_evidence.iter_mut().for_each(|a| *a *= condition_keep);
    }
    if !matches!(shift, Some(Shift::Spectrum)) {
        state.spectrum_nis += SPECTRUM_ADAPT_RATE * (nis - state.spectrum_nis);
        update_spectrum(mean, var, obs.spectrum, q_band, r_band, state.spectrum_nis.max(1.0));
    }
    add_class_evidence(state, obs);
    shift
}

fn reset_spectrum(mean: &mut [f32], var: &mut [f32], obs: &Observation, params: &FusionParams) {
    let r_band = params.spectrum_noise / obs.quality;
    for ((m, v), y) in mean.iter_mut().zip(var.iter_mut()).zip(obs.spectrum) {
        (*m, *v) = (*y, r_band);
    }
}

/// Adds the observation's class and condition probabilities, weighted by its quality.
fn add_class_evidence(state: &mut CellState, obs: &Observation) {
    for (a, p) in state.class_evidence.iter_mut().zip(obs.class_probs) {
        *a += obs.quality * p.max(0.0);
    }
    for (a, p) in state.condition_evidence.iter_mut().zip(obs.condition_probs) {
        *a += obs.quality * p.max(0.0);
    }
}

/// Mean over bands of the normalised squared innovation (y − m)² / (v + q + r).
fn spectral_nis(mean: &[f32], var: &[f32], y: &[f32], q: f32, r: f32) -> f32 {
    let (mut sum, mut n) = (0.0, 0usize);
    for ((m, v), y) in mean.iter().zip(var).zip(y) {
        sum += (y - m) * (y - m) / (v + q + r);
        n += 1;
    }
    if n == 0 {
        1.0
    } else {
        sum / n as f32
    }
}

/// Per-band Kalman update; the predicted variance is inflated so that the innovation
/// variance matches `nis_mean` times its prediction (fading memory when `nis_mean` > 1).
fn update_spectrum(mean: &mut [f32], var: &mut [f32], y: &[f32], q: f32, r: f32, nis_mean: f32) {
    for ((m, v), y) in mean.iter_mut().zip(var.iter_mut()).zip(y) {
        let predicted = *v + q;
        let p = predicted.max(nis_mean * (predicted + r) - r);
        let gain = p / (p + r);
        *m += gain * (y - *m);
        *v = (1.0 - gain) * p;
    }
}

/// Advances the three CUSUM sums; returns the shift one of them confirmed.
///
/// The spectral statistic `(nis − 1) / √2` has mean 0 and at most unit variance under no
/// change, whatever the correlation between bands (its tail is not: with noise common to
/// all bands it is a scaled χ²₁, which is why a spectral shift only re-initialises the
/// spectrum). The friction input is clipped to ±[`FRICTION_CUSUM_CLIP`].
fn update_cusums(state: &mut CellState, nu: f32, nis: f32, params: &FusionParams) -> Option<Shift> {
    let k = params.cusum_drift;
    let nu = nu.clamp(-FRICTION_CUSUM_CLIP, FRICTION_CUSUM_CLIP);
    let spectral = (nis - 1.0) * std::f32::consts::FRAC_1_SQRT_2;
    let sums =
        [(&mut state.cusum_up, nu - k), (&mut state.cusum_down, -nu - k), (&mut state.cusum_spectrum, spectral - k)];
    for (i, (sum, step)) in sums.into_iter().enumerate() {
        *sum = (*sum + step).max(0.0);
        state.run_len[i] = if *sum > 0.0 { state.run_len[i] + 1 } else { 0 };
    }
    if state.since_reset < params.shift_min_observations {
        return None;
    }
    let h = params.cusum_threshold;
    if state.cusum_up > h {
        Some(Shift::Friction(state.run_len[RUN_UP]))
    } else if state.cusum_down > h {
        Some(Shift::Friction(state.run_len[RUN_DOWN]))
    } else {
        (state.cusum_spectrum > h).then_some(Shift::Spectrum)
    }
}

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
    use terraspec_ipc::map::{NO_CLASS, NO_CONDITION};

    const BANDS: usize = 61;
    const CLASSES: usize = 8;
    const DT_NS: u64 = 100_000_000;
    const FRICTION_STD: f32 = 0.05;
    const SPECTRUM_STD: f32 = 0.02;
    const ASPHALT: usize = 0;
    const GRASS: usize = 3;
    const SEEDS: u64 = 200;

    use crate::test_rng::Rng;

    /// What the simulated model sees: class, friction and a brightness factor on the spectrum.
    #[derive(Clone, Copy)]
    struct Truth {
        class: usize,
        friction: f32,
        brightness: f32,
    }

    const DRY: Truth = Truth { class: ASPHALT, friction: 0.70, brightness: 1.0 };

    /// A contact layer that never heard a contact.
    fn no_contacts() -> ContactLayer {
        use terraspec_core::config::raw::RawContact;
        ContactLayer::new(crate::map::contact::ContactParams::new(&RawContact::default()), CLASSES, 0)
    }

    /// A fused cell with its spectrum arrays.
    struct Fused {
        state: CellState,
        mean: Vec<f32>,
        var: Vec<f32>,
    }

    impl Fused {
        fn new() -> Fused {
            Fused { state: CellState::EMPTY, mean: vec![0.0; BANDS], var: vec![0.0; BANDS] }
        }

        fn cell(&self, now_ns: u64, params: &FusionParams) -> Cell {
            let mut cell = Cell::default();
            to_cell(&self.state, now_ns, u64::MAX, params, &no_contacts(), &mut cell);
            cell
        }
    }

    /// A model observing one cell every 0.1 s at its measured noise level.
    struct Sim {
        rng: Rng,
        protos: Vec<Vec<f32>>,
        novelty: Novelty,
        spectrum: Vec<f32>,
        probs: Vec<f32>,
        stamp_ns: u64,
        params: FusionParams,
        /// The spectral error covariance the fusion is told (None: bands independent).
        noise: Option<SpectralNoise>,
    }

    fn prototypes() -> Vec<Vec<f32>> {
        let shape = |c: usize, b: usize| {
            let x = b as f32 / (BANDS - 1) as f32;
            0.15 + 0.04 * c as f32 + 0.1 * (std::f32::consts::PI * x * (1.0 + 0.5 * c as f32)).sin()
        };
        (0..CLASSES).map(|c| (0..BANDS).map(|b| shape(c, b)).collect()).collect()
    }

    impl Sim {
        fn new(seed: u64) -> Sim {
            Sim {
                rng: Rng(seed),
                protos: prototypes(),
                novelty: Novelty::Prototypes(prototypes()),
                spectrum: vec![0.0; BANDS],
                probs: vec![0.0; CLASSES],
                stamp_ns: 1_000_000_000,
                params: defaults(),
                noise: None,
            }
        }

        fn draw_probs(&mut self, class: usize) {
            let p_true = (0.7 + 0.1 * self.rng.normal32()).clamp(0.3, 0.95);
            for p in &mut self.probs {
                *p = 0.1 + self.rng.uniform() as f32;
            }
            self.probs[class] = 0.0;
            let rest: f32 = self.probs.iter().sum();
            for p in &mut self.probs {
                *p *= (1.0 - p_true) / rest;
            }
            self.probs[class] = p_true;
        }

        fn step(&mut self, cell: &mut Fused, truth: Truth) -> FuseOutcome {
            self.step_at(cell, truth, 1.0)
        }

        /// One observation of `truth` at patch quality `quality`.
        fn step_at(&mut self, cell: &mut Fused, truth: Truth, quality: f32) -> FuseOutcome {
            self.stamp_ns += DT_NS;
            for (s, p) in self.spectrum.iter_mut().zip(&self.protos[truth.class]) {
                *s = p * truth.brightness + SPECTRUM_STD * self.rng.normal32();
            }
            self.draw_probs(truth.class);
            let obs = Observation {
                stamp_ns: self.stamp_ns,
                quality,
                spectrum: &self.spectrum,
                class_probs: &self.probs,
                condition_probs: &[],
                friction_mean: truth.friction + FRICTION_STD * self.rng.normal32(),
                friction_log_var: (FRICTION_STD * FRICTION_STD).ln(),
            };
            fuse(&mut cell.state, &mut cell.mean, &mut cell.var, &obs, &self.params, &self.novelty, self.noise.as_ref())
        }

        /// Runs `n` observations of `truth`; returns the 1-based index of the first shift.
        fn run(&mut self, cell: &mut Fused, truth: Truth, n: usize) -> Option<usize> {
            let mut first = None;
            for i in 1..=n {
                if self.step(cell, truth).shifted {
                    first = first.or(Some(i));
                }
            }
            first
        }
    }

    /// A quality-1 observation of the simulator's current spectrum and probabilities.
    fn observation(sim: &Sim, stamp_ns: u64) -> Observation<'_> {
        Observation {
            stamp_ns,
            quality: 1.0,
            spectrum: &sim.spectrum,
            class_probs: &sim.probs,
            condition_probs: &[],
            friction_mean: 0.5,
            friction_log_var: -6.0,
        }
    }

    #[test]
    fn stationary_cell_reduces_friction_std_threefold() {
        let (mut sum_sq, mut worst, mut filter_std) = (0.0f32, 0.0f32, 0.0f32);
        for seed in 0..SEEDS {
            let (mut sim, mut cell) = (Sim::new(seed), Fused::new());
            sim.run(&mut cell, DRY, 20);
            let out = cell.cell(sim.stamp_ns, &sim.params);
            let error = (out.friction_mean - DRY.friction).abs();
            (sum_sq, worst, filter_std) = (sum_sq + error * error, worst.max(error), out.friction_std);
            if seed == 0 {
                assert!(out.friction_std <= FRICTION_STD / 3.0, "std {}", out.friction_std);
                assert!(error <= 0.03, "error {error}");
            }
        }
        let rms = (sum_sq / SEEDS as f32).sqrt();
        eprintln!("stationary, 20 obs: filter std {filter_std:.4}, empirical RMS error {rms:.4}, worst {worst:.4} (raw std {FRICTION_STD})");
        assert!(rms <= FRICTION_STD / 3.0);
    }

    /// Figures of `SEEDS` step responses: shift delays, friction error and class after 5 observations.
    struct StepStats {
        delays: Vec<usize>,
        within: usize,
        worst: f32,
        class_right: usize,
        class_follow: Vec<usize>,
    }

    fn step_response(after: Truth, params: FusionParams) -> StepStats {
        step_response_told(after, params, None)
    }

    /// [`step_response`] with the fusion told the spectral covariance `noise`.
    fn step_response_told(after: Truth, params: FusionParams, noise: Option<&SpectralNoise>) -> StepStats {
        let mut stats = StepStats { delays: vec![], within: 0, worst: 0.0, class_right: 0, class_follow: vec![] };
        for seed in 0..SEEDS {
            let (mut sim, mut cell) = (Sim::new(seed), Fused::new());
            sim.params = params;
            sim.noise = noise.cloned();
            assert_eq!(sim.run(&mut cell, DRY, 50), None, "false shift before the step");
            let (mut shift, mut follow) = (None, None);
            for i in 1..=5 {
                shift = shift.or(sim.step(&mut cell, after).shifted.then_some(i));
                let out = cell.cell(sim.stamp_ns, &sim.params);
                follow = follow.or((out.class_id as usize == after.class).then_some(i));
            }
            stats.delays.extend(shift);
            let out = cell.cell(sim.stamp_ns, &sim.params);
            let error = (out.friction_mean - after.friction).abs();
            stats.within += usize::from(error <= 0.05);
            stats.worst = stats.worst.max(error);
            stats.class_right += usize::from(out.class_id as usize == after.class);
            stats.class_follow.push(follow.unwrap_or(usize::MAX));
        }
        stats
    }

    fn report(name: &str, stats: &StepStats) {
        let mean_delay = stats.delays.iter().sum::<usize>() as f32 / stats.delays.len().max(1) as f32;
        let followed: Vec<usize> = stats.class_follow.iter().copied().filter(|&i| i <= 5).collect();
        eprintln!(
            "{name}: shift reported in {}/{SEEDS} within 5 obs (mean delay {mean_delay:.2}, max {:?}); \
             friction within 0.05 after 5 obs in {}/{SEEDS} (worst error {:.4}); class right after 5 obs \
             in {}/{SEEDS}; argmax followed within 5 obs in {}/{SEEDS} (latest at obs {:?})",
            stats.delays.len(),
            stats.delays.iter().max(),
            stats.within,
            stats.worst,
            stats.class_right,
            followed.len(),
            followed.iter().max(),
        );
    }

    fn defaults() -> FusionParams {
        FusionParams::from(&RawFusion::default())
    }

    /// Defaults with the change detector switched off, to measure the filters alone.
    fn without_detector() -> FusionParams {
        FusionParams { cusum_threshold: f32::INFINITY, ..defaults() }
    }

    #[test]
    fn dry_to_wet_step_is_followed_within_five_observations() {
        let wet = Truth { class: ASPHALT, friction: 0.45, brightness: 0.6 };
        let stats = step_response(wet, defaults());
        report("dry -> wet", &stats);
        assert_eq!(stats.delays.len(), SEEDS as usize);
        assert!(stats.within as f32 >= 0.95 * SEEDS as f32);
        assert_eq!(stats.class_right, SEEDS as usize);
        let friction_only = step_response(Truth { brightness: 1.0, ..wet }, defaults());
        report("friction-only step", &friction_only);
        assert_eq!(friction_only.delays.len(), SEEDS as usize);
        assert!(friction_only.within as f32 >= 0.9 * SEEDS as f32);
    }

    #[test]
    fn class_change_is_followed_within_five_observations() {
        let grass = Truth { class: GRASS, friction: 0.55, brightness: 1.0 };
        let stats = step_response(grass, defaults());
        report("asphalt -> grass", &stats);
        assert!(stats.class_follow.iter().all(|&i| i <= 5));
        let evidence_only = step_response(grass, without_detector());
        report("asphalt -> grass, detector off", &evidence_only);
        let followed = evidence_only.class_follow.iter().filter(|&&i| i <= 5).count();
        assert!(followed as f32 >= 0.95 * SEEDS as f32);
    }

    #[test]
    fn whitening_with_the_true_covariance_keeps_steps_followed() {
        // The simulated bands are independent with std 0.02: told exactly that, the
        // whitened statistic must follow the steps as the plain one does.
        let iid: Vec<Vec<f32>> = (0..BANDS)
            .map(|i| (0..BANDS).map(|j| if i == j { SPECTRUM_STD * SPECTRUM_STD } else { 0.0 }).collect())
            .collect();
        let noise = SpectralNoise::new(&iid).unwrap();
        let grass =
            step_response_told(Truth { class: GRASS, friction: 0.55, brightness: 1.0 }, defaults(), Some(&noise));
        report("asphalt -> grass, whitened", &grass);
        assert!(grass.class_follow.iter().all(|&i| i <= 5));
        let wet =
            step_response_told(Truth { class: ASPHALT, friction: 0.45, brightness: 0.6 }, defaults(), Some(&noise));
        report("dry -> wet, whitened", &wet);
        assert_eq!(wet.delays.len(), SEEDS as usize);
        assert!(wet.within as f32 >= 0.95 * SEEDS as f32);
    }

    #[test]
    fn spectrum_gain_rises_with_persistent_innovations() {
        let wet = Truth { class: ASPHALT, friction: 0.70, brightness: 0.6 };
        let (mut sim, mut cell) = (Sim::new(5), Fused::new());
        sim.params = without_detector();
        sim.run(&mut cell, DRY, 50);
        let mut errors = [0.0f32; 5];
        for e in &mut errors {
            sim.step(&mut cell, wet);
            let sq: f32 = cell.mean.iter().zip(&sim.protos[ASPHALT]).map(|(m, p)| (m - 0.6 * p).powi(2)).sum();
            *e = (sq / BANDS as f32).sqrt();
        }
        eprintln!("spectrum RMS error after a x0.6 step, detector off, obs 1..5: {errors:?}");
        assert!(errors[4] <= SPECTRUM_STD);
    }

    #[test]
    fn no_false_shift_in_ten_thousand_stationary_observations() {
        for seed in 0..3 {
            let (mut sim, mut cell) = (Sim::new(1000 + seed), Fused::new());
            let (mut up, mut down, mut spectral) = (0.0f32, 0.0f32, 0.0f32);
            for _ in 0..10_000 {
                assert!(!sim.step(&mut cell, DRY).shifted, "false shift, seed {seed}");
                up = up.max(cell.state.cusum_up);
                down = down.max(cell.state.cusum_down);
                spectral = spectral.max(cell.state.cusum_spectrum);
            }
            let h = sim.params.cusum_threshold;
            eprintln!("10000 stationary obs, seed {seed}: max CUSUM up {up:.2}, down {down:.2}, spectral {spectral:.2} (h {h})");
        }
    }

    /// How the simulated model errs on friction, beyond what it reports.
    #[derive(Debug, Clone, Copy)]
    enum FrictionErrors {
        /// Gaussian, independent between views, reported exactly (the filter's own model).
        Independent,
        /// Student-t₃ of the reported std, independent between views.
        StudentT3,
        /// A per-cell bias of std 0.05 shared by every view, plus view noise of 0.05; the
        /// model reports the total (std 0.0707).
        BiasedViews,
        /// Gaussian with 1.5 × the reported std.
        UnderReported,
        /// Gaussian, but a fifth of the views offset by +3 reported std (glare, shadow).
        OffsetViews,
    }

    /// Friction std the simulated model reports.
    const REPORTED_STD: f32 = 0.05;

    impl FrictionErrors {
        fn reported_std(self) -> f32 {
            match self {
                FrictionErrors::BiasedViews => (2.0 * REPORTED_STD * REPORTED_STD).sqrt(),
                _ => REPORTED_STD,
            }
        }

        fn cell_bias(self, rng: &mut Rng) -> f32 {
            match self {
                FrictionErrors::BiasedViews => REPORTED_STD * rng.normal32(),
                _ => 0.0,
            }
        }

        fn view_error(self, rng: &mut Rng) -> f32 {
            match self {
                FrictionErrors::Independent | FrictionErrors::BiasedViews => REPORTED_STD * rng.normal32(),
                FrictionErrors::StudentT3 => REPORTED_STD * rng.student3() as f32,
                FrictionErrors::UnderReported => 1.5 * REPORTED_STD * rng.normal32(),
                FrictionErrors::OffsetViews => {
                    let offset = if rng.uniform() < 0.2 { 3.0 * REPORTED_STD } else { 0.0 };
                    offset + REPORTED_STD * rng.normal32()
                }
            }
        }
    }

    /// What a map of unchanging cells made of: ±2σ coverage and RMS error after 20 views,
    /// false shifts, and the κ it learned.
    struct MapRun {
        coverage: f32,
        rms: f32,
        reported: f32,
        shifts: usize,
        kappa: f32,
    }

    /// Views `cells` cells `views` times each (after `warmup` cells that teach the map's κ),
    /// their surfaces unchanged but for the slow drift the process noise allows, the
    /// friction erring as `errors` says; the 20th view of each cell is scored.
    fn map_run(errors: FrictionErrors, warmup: usize, cells: usize, views: usize, seed: u64) -> MapRun {
        let mut sim = Sim::new(seed);
        let mut calibration = crate::map::calibration::FrictionCalibration::default();
        let log_var = (errors.reported_std() * errors.reported_std()).ln();
        let (mut covered, mut sum_sq, mut sum_var, mut scored, mut shifts) = (0, 0.0f64, 0.0f64, 0, 0);
        for n in 0..warmup + cells {
            let mut cell = Fused::new();
            let bias = errors.cell_bias(&mut sim.rng);
            // The truth drifts as slowly as the filter's process noise says surfaces do.
            let (mut truth, drift) = (DRY.friction, (sim.params.friction_process_noise * DT_NS as f32 * 1e-9).sqrt());
            for view in 1..=views {
                truth += drift * sim.rng.normal32();
                sim.stamp_ns += DT_NS;
                for (s, p) in sim.spectrum.iter_mut().zip(&sim.protos[DRY.class]) {
                    *s = p + SPECTRUM_STD * sim.rng.normal32();
                }
                sim.draw_probs(DRY.class);
                let params = calibration.applied(&sim.params);
                let obs = Observation {
                    stamp_ns: sim.stamp_ns,
                    quality: 1.0,
                    spectrum: &sim.spectrum,
                    class_probs: &sim.probs,
                    condition_probs: &[],
                    friction_mean: truth + bias + errors.view_error(&mut sim.rng),
                    friction_log_var: log_var,
                };
                let outcome = fuse(
                    &mut cell.state,
                    &mut cell.mean,
                    &mut cell.var,
                    &obs,
                    &params,
                    &sim.novelty,
                    sim.noise.as_ref(),
                );
                calibration.observe_outcome(&outcome);
                if n >= warmup {
                    shifts += usize::from(outcome.shifted);
                    if view == 20 {
                        let error = cell.state.friction_mean - truth;
                        let std = friction_std_at(&cell.state, sim.stamp_ns, &params);
                        covered += usize::from(error.abs() <= 2.0 * std);
                        (sum_sq, sum_var, scored) =
                            (sum_sq + f64::from(error * error), sum_var + f64::from(std * std), scored + 1);
                    }
                }
            }
        }
        let scored_f = scored.max(1) as f64;
        MapRun {
            coverage: covered as f32 / scored.max(1) as f32,
            rms: (sum_sq / scored_f).sqrt() as f32,
            reported: (sum_var / scored_f).sqrt() as f32,
            shifts,
            kappa: calibration.independent_share(),
        }
    }

    #[test]
    fn friction_std_covers_the_error_under_errors_it_does_not_assume() {
        use FrictionErrors::*;
        let runs = [Independent, StudentT3, BiasedViews, UnderReported].map(|errors| {
            let run = map_run(errors, 600, 1500, 20, 11);
            eprintln!(
                "{errors:?}: ±2σ coverage after 20 views {:.3}, RMS error {:.4}, reported std {:.4}, κ {:.2}",
                run.coverage, run.rms, run.reported, run.kappa
            );
            (errors, run.coverage)
        });
        for (errors, coverage) in runs {
            assert!((0.90..=0.98).contains(&coverage), "{errors:?}: coverage {coverage:.3}");
        }
    }

    #[test]
    fn at_most_one_false_shift_per_hundred_thousand_stationary_views() {
        use FrictionErrors::*;
        for errors in [Independent, StudentT3, UnderReported, OffsetViews, BiasedViews] {
            // 100 cells of 1,000 views each, after 50 that teach κ.
            let run = map_run(errors, 50, 100, 1000, 23);
            eprintln!("{errors:?}: {} false shifts in 100,000 stationary views (κ {:.2})", run.shifts, run.kappa);
            assert!(run.shifts <= 1, "{errors:?}: {} false shifts in 100,000 views", run.shifts);
        }
    }

    /// False shifts in 100 cells × 1,000 stationary views whose spectral noise (std 0.02 a
    /// band) is a share `rho` common to all bands, the fusion told the covariance or not.
    fn spectral_false_shifts(rho: f32, whiten: bool) -> usize {
        let mut sim = Sim::new(41);
        let covariance: Vec<Vec<f32>> = (0..BANDS)
            .map(|i| (0..BANDS).map(|j| SPECTRUM_STD * SPECTRUM_STD * if i == j { 1.0 } else { rho }).collect())
            .collect();
        sim.noise = whiten.then(|| SpectralNoise::new(&covariance).unwrap());
        let mut shifts = 0;
        for _ in 0..100 {
            let mut cell = Fused::new();
            for _ in 0..1000 {
                sim.stamp_ns += DT_NS;
                let shared = sim.rng.normal32();
                for (s, p) in sim.spectrum.iter_mut().zip(&sim.protos[DRY.class]) {
                    *s = p + SPECTRUM_STD * (rho.sqrt() * shared + (1.0 - rho).sqrt() * sim.rng.normal32());
                }
                sim.draw_probs(DRY.class);
                let obs = Observation {
                    friction_mean: DRY.friction + FRICTION_STD * sim.rng.normal32(),
                    friction_log_var: (FRICTION_STD * FRICTION_STD).ln(),
                    ..observation(&sim, sim.stamp_ns)
                };
                let outcome = fuse(
                    &mut cell.state,
                    &mut cell.mean,
                    &mut cell.var,
                    &obs,
                    &sim.params,
                    &sim.novelty,
                    sim.noise.as_ref(),
                );
                shifts += usize::from(outcome.shifted);
            }
        }
        shifts
    }

    #[test]
    fn noise_common_to_all_bands_confirms_no_shift_once_whitened() {
        for rho in [0.99, 0.9, 0.75] {
            let (plain, whitened) = (spectral_false_shifts(rho, false), spectral_false_shifts(rho, true));
            eprintln!(
                "band noise common share {rho}: {plain} false shifts in 100,000 views unwhitened, {whitened} whitened"
            );
            assert!(whitened <= 1, "ρ {rho}: {whitened} false shifts in 100,000 whitened views");
        }
        // The unwhitened statistic is what the covariance is for.
        assert!(spectral_false_shifts(0.99, false) > 10, "common-mode noise no longer fools the plain statistic");
    }

    #[test]
    fn a_lighting_shift_keeps_the_friction_and_the_class() {
        // The spectrum darkens ×0.6 (a cloud, a shadow) while the surface stays dry
        // asphalt: the spectral detector fires, the friction estimate and the class stay.
        let dark = Truth { brightness: 0.6, ..DRY };
        let (mut sum_sq, mut shifted, mut class_kept) = (0.0f32, 0, 0);
        for seed in 0..SEEDS {
            let (mut sim, mut cell) = (Sim::new(300 + seed), Fused::new());
            sim.run(&mut cell, DRY, 30);
            shifted += usize::from(sim.run(&mut cell, dark, 5).is_some());
            let out = cell.cell(sim.stamp_ns, &sim.params);
            sum_sq += (out.friction_mean - DRY.friction).powi(2);
            class_kept += usize::from(out.class_id as usize == DRY.class);
        }
        let rms = (sum_sq / SEEDS as f32).sqrt();
        eprintln!("darkening ×0.6: shift in {shifted}/{SEEDS}, friction RMS error 5 views later {rms:.4}, class kept {class_kept}/{SEEDS}");
        assert!(
            shifted as f32 >= 0.95 * SEEDS as f32,
            "the darkening went unnoticed in {} runs",
            SEEDS as usize - shifted
        );
        // A full reset to the latest view leaves the raw view's error, 0.05.
        assert!(rms < 0.025, "friction RMS error {rms} after a lighting shift");
        assert_eq!(class_kept, SEEDS as usize);
    }

    #[test]
    fn a_friction_shift_scales_the_class_evidence_down_instead_of_dropping_it() {
        let icy = Truth { friction: 0.2, ..DRY };
        let (mut sim, mut cell) = (Sim::new(77), Fused::new());
        sim.run(&mut cell, DRY, 30);
        let before: f32 = cell.state.class_evidence.iter().sum();
        let mut views = 0;
        while !sim.step(&mut cell, icy).shifted {
            views += 1;
            assert!(views < 10, "the friction shift was not confirmed");
        }
        let after: f32 = cell.state.class_evidence.iter().sum();
        let keep = sim.params.shift_evidence_keep;
        // The evidence kept, plus the confirming view's own (quality 1, probabilities summing to 1).
        assert!(after > 0.8 * keep * before && after < 1.2 * keep * before + 1.0, "evidence {before} -> {after}");
        assert!((cell.state.friction_mean - icy.friction).abs() < 0.1, "friction {}", cell.state.friction_mean);
    }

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
        assert_eq!((out.condition_evidence, out.condition_since_ns), (condition_evidence::HEAD, 0), "0: not tracked yet");
        let sum: f32 = out.condition_probs.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5 && out.condition_probs[1] > 0.6, "{:?}", out.condition_probs);
        assert_eq!(out.condition_probs[3], 0.0, "no fourth condition");
        assert!(out.evidence > 1.0, "evidence {}", out.evidence);
        assert_eq!(out.provenance, provenance::SEEN, "fusing clears the restored mark");
        cell.state.restored = 1;
        assert_eq!(cell.cell(sim.stamp_ns, &sim.params).provenance, provenance::SEEN | provenance::RESTORED);
    }

    #[test]
    fn evidence_fades_with_the_time_a_cell_goes_unseen() {
        let (mut sim, mut cell) = (Sim::new(9), Fused::new());
        sim.run(&mut cell, DRY, 30);
        let class_total = |c: &Fused| c.state.class_evidence.iter().sum::<f32>();
        // Seen again 0.1 s later: only λ forgets (the time factor is e^(−0.1/600)).
        let before = class_total(&cell);
        sim.step(&mut cell, DRY);
        let (lambda, memory) = (sim.params.class_forgetting, sim.params.class_memory_s);
        let added = 1.0; // a quality-1 view's probabilities sum to 1
        assert!((class_total(&cell) - (before * lambda * (-0.1 / memory).exp() + added)).abs() < 1e-3);
        // Seen again after 2 T: the old evidence is down by e^(−2) on top of λ.
        let before = class_total(&cell);
        sim.stamp_ns += (2.0 * memory * 1e9) as u64;
        sim.step(&mut cell, DRY);
        let want = before * lambda * (-2.0f32 - 0.1 / memory).exp() + added;
        assert!((class_total(&cell) - want).abs() < 1e-2 * want, "{} vs {want}", class_total(&cell));
        // A config of 0 turns the fading off.
        let mut off = Sim::new(9);
        off.params.class_memory_s = 0.0;
        let mut kept = Fused::new();
        off.run(&mut kept, DRY, 30);
        let before = class_total(&kept);
        off.stamp_ns += 1_000_000_000_000;
        off.step(&mut kept, DRY);
        assert!((class_total(&kept) - (before * lambda + added)).abs() < 1e-3);
    }

    #[test]
    fn poor_views_cannot_erase_what_good_ones_established() {
        // 30 good views of asphalt, then 24 barely usable ones (quality 0.06, a patch at
        // the edge of the range) that call it grass: together they weigh 1.4 good views.
        // Forgetting per view (λ each) flipped the class; per unit of quality (λ^w) keeps it.
        let (mut sim, mut cell) = (Sim { params: without_detector(), ..Sim::new(31) }, Fused::new());
        for _ in 0..30 {
            sim.step_at(&mut cell, DRY, 1.0);
        }
        for _ in 0..24 {
            sim.step_at(&mut cell, Truth { class: GRASS, ..DRY }, 0.06);
        }
        let out = cell.cell(sim.stamp_ns, &sim.params);
        assert_eq!(out.class_id as usize, ASPHALT, "{:?}", out.class_probs);
        // A good grass view still counts fully: five of them flip it.
        for _ in 0..5 {
            sim.step_at(&mut cell, Truth { class: GRASS, ..DRY }, 1.0);
        }
        assert_eq!(cell.cell(sim.stamp_ns, &sim.params).class_id as usize, GRASS);
    }

    #[test]
    fn a_model_without_a_condition_head_leaves_the_condition_unknown() {
        let (mut sim, mut cell) = (Sim::new(22), Fused::new());
        sim.run(&mut cell, DRY, 5);
        let out = cell.cell(sim.stamp_ns, &sim.params);
        assert_eq!((out.condition_id, out.condition_probs), (NO_CONDITION, [0.0; MAX_CONDITIONS]));
    }

    #[test]
    fn uninformative_observation_leaves_friction_unchanged() {
        let (mut sim, mut cell) = (Sim::new(13), Fused::new());
        sim.run(&mut cell, DRY, 10);
        let before = cell.state.friction_mean;
        let obs = Observation { friction_mean: 0.1, friction_log_var: 1e30, ..observation(&sim, sim.stamp_ns + DT_NS) };
        fuse(&mut cell.state, &mut cell.mean, &mut cell.var, &obs, &sim.params, &sim.novelty, None);
        assert!((cell.state.friction_mean - before).abs() < 1e-6);
        assert!(cell.state.friction_var.is_finite());
    }

    #[test]
    fn flags_follow_time() {
        let (mut sim, mut cell) = (Sim::new(11), Fused::new());
        sim.run(&mut cell, DRY, 10);
        let shift = sim.run(&mut cell, Truth { class: GRASS, friction: 0.5, brightness: 1.0 }, 5);
        assert!(shift.is_some());
        let (shift_ns, hold) = (cell.state.shift_ns, sim.params.shift_hold_ns);
        let mut out = Cell::default();
        to_cell(&cell.state, shift_ns + hold - 1, u64::MAX, &sim.params, &no_contacts(), &mut out);
        assert_eq!(out.flags, cell_flags::OBSERVED | cell_flags::SHIFTED);
        to_cell(&cell.state, shift_ns + hold, 1_000, &sim.params, &no_contacts(), &mut out);
        assert_eq!(out.flags, cell_flags::OBSERVED | cell_flags::STALE);
        assert_eq!((out.class_id as usize, out.last_shift_ns, out.observations), (GRASS, shift_ns, 15));
        assert_eq!((out.condition_evidence, out.condition_since_ns), (0, 0), "no condition head, no condition");
        assert!((out.class_probs.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    }
}
