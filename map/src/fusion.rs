//! Per-cell temporal fusion of model observations (`docs/perception.md`, section Fusion):
//! the filters that change a [`CellState`].
//!
//! Each map cell carries a scalar Kalman filter on friction, Dirichlet class evidence with
//! exponential forgetting, and CUSUM change detectors on the normalised friction and
//! spectral innovations. Its fused spectrum lives in the caller's flat arrays and follows a
//! per-band Kalman smoother whose gain rises when the innovations stay larger than
//! predicted. Time comes from observation stamps only, never from the wall clock. [`fuse`]
//! does not allocate. What a planner reads of a cell is built above this floor, in
//! [`crate::planner_cell`].

use terraspec_ipc::{MAX_CLASSES, MAX_CONDITIONS};

use crate::cell::{seconds_between, CellState, FuseOutcome, FusionParams, Observation, RING_LEN};
use crate::novelty::Novelty;
use crate::spectral_noise::{GainFit, Innovation, SpectralNoise};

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
        let (z, r_prev) = newest_ring(state);
        (obs.friction_mean - z).powi(2) / (r + r_prev)
    });
    push_ring(state, obs.friction_mean, r);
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
            state.forget_measured();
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
    reset_detectors(state);
}

/// Predicts, tests for a shift, re-initialises the layer that shifted, and updates the
/// rest; returns the shift, if one was confirmed.
///
/// The filter takes κ r as a view's independent noise (κ the map's running estimate,
/// [`crate::calibration`]) and Huber-weights friction innovations beyond [`HUBER_K`]. A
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
        Some(noise) => noise.nis(mean, var, obs.spectrum, q_band, obs.quality, params.spectral_shift_ignores_gain),
        None => spectral_nis(mean, var, obs.spectrum, q_band, r_band, params.spectral_shift_ignores_gain),
    };
    let shift = update_cusums(state, nu, nis.judged, params);
    match shift {
        Some(Shift::Friction(run)) => {
            let (x, ring_var) = ring_estimate(state, run as usize);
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
            Shift::Friction(_) => reset_detectors(state),
            // The friction detectors run on: rain moves friction too, and their sums
            // confirm it a view or two later.
            Shift::Spectrum => reset_spectral_detector(state),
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
        state.spectrum_nis += SPECTRUM_ADAPT_RATE * (nis.total - state.spectrum_nis);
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

/// Mean over bands of the normalised squared innovation (y − m)² / (v + q + r); with
/// `ignore_gain`, the judged part is that of y − g·m for the best gain g, over one band fewer.
fn spectral_nis(mean: &[f32], var: &[f32], y: &[f32], q: f32, r: f32, ignore_gain: bool) -> Innovation {
    let mut fit = GainFit::default();
    let mut n = 0usize;
    for ((m, v), y) in mean.iter().zip(var).zip(y) {
        fit.add(y - m, *m, 1.0 / (v + q + r));
        n += 1;
    }
    if n == 0 {
        return Innovation { total: 1.0, judged: 1.0 };
    }
    fit.innovation(ignore_gain, n, 1.0)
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

/// Writes friction measurement `z` (variance `r`) into the cell's ring.
fn push_ring(state: &mut CellState, z: f32, r: f32) {
    let slot = state.ring_head as usize % RING_LEN;
    state.ring_z[slot] = z;
    state.ring_r[slot] = r;
    state.ring_head = ((slot + 1) % RING_LEN) as u32;
}

/// The newest ring entry: a friction measurement and its variance.
fn newest_ring(state: &CellState) -> (f32, f32) {
    let slot = (state.ring_head as usize + RING_LEN - 1) % RING_LEN;
    (state.ring_z[slot], state.ring_r[slot])
}

/// Inverse-variance mean and variance of the newest `n` ring entries.
fn ring_estimate(state: &CellState, n: usize) -> (f32, f32) {
    let (mut sw, mut swz) = (0.0, 0.0);
    for i in 0..n.clamp(1, RING_LEN) {
        let slot = (state.ring_head as usize + RING_LEN - 1 - i) % RING_LEN;
        sw += 1.0 / state.ring_r[slot];
        swz += state.ring_z[slot] / state.ring_r[slot];
    }
    (swz / sw, 1.0 / sw)
}

fn reset_spectral_detector(state: &mut CellState) {
    state.cusum_spectrum = 0.0;
    state.run_len[RUN_SPECTRUM] = 0;
    state.spectrum_nis = 1.0;
}

fn reset_detectors(state: &mut CellState) {
    (state.cusum_up, state.cusum_down, state.cusum_spectrum) = (0.0, 0.0, 0.0);
    state.run_len = [0; 3];
    state.spectrum_nis = 1.0;
    state.since_reset = 0;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::FrictionCalibration;
    use crate::planner_cell::friction_std_at;
    use crate::test_rng::Rng;
    use crate::test_sim::*;

    const SEEDS: u64 = 200;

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
        let mut calibration = FrictionCalibration::default();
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
                    embedding: &[],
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
    /// band) is a share `rho` common to all bands, the fusion told the covariance or not and
    /// ignoring a gain on the whole spectrum or not.
    fn spectral_false_shifts(rho: f32, whiten: bool, ignore_gain: bool) -> usize {
        let mut sim = Sim::new(41);
        sim.params.spectral_shift_ignores_gain = ignore_gain;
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
                    embedding: &[],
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
            for ignore_gain in [false, true] {
                let plain = spectral_false_shifts(rho, false, ignore_gain);
                let whitened = spectral_false_shifts(rho, true, ignore_gain);
                eprintln!(
                    "band noise common share {rho}, gain ignored {ignore_gain}: {plain} false shifts in 100,000 views unwhitened, {whitened} whitened"
                );
                assert!(
                    whitened <= 1,
                    "ρ {rho}, gain ignored {ignore_gain}: {whitened} false shifts in 100,000 whitened views"
                );
            }
        }
        // The unwhitened statistic is what the covariance is for.
        assert!(
            spectral_false_shifts(0.99, false, false) > 10,
            "common-mode noise no longer fools the plain statistic"
        );
    }

    /// Darkens dry asphalt ×0.6 (a cloud, a shadow, an exposure) after 30 views, for five
    /// views, in each of `SEEDS` cells: the runs that confirmed a shift, and after the five
    /// views the RMS errors of the fused spectrum and friction, and the cells that kept their
    /// class.
    fn lighting_change(params: FusionParams) -> (usize, f32, f32, usize) {
        let dark = Truth { brightness: 0.6, ..DRY };
        let (mut shifted, mut spectrum_sq, mut friction_sq, mut class_kept) = (0, 0.0f32, 0.0f32, 0);
        for seed in 0..SEEDS {
            let (mut sim, mut cell) = (Sim::new(300 + seed), Fused::new());
            sim.params = params;
            sim.run(&mut cell, DRY, 30);
            shifted += usize::from(sim.run(&mut cell, dark, 5).is_some());
            let out = cell.cell(sim.stamp_ns, &sim.params);
            let sq: f32 = cell.mean.iter().zip(&sim.protos[ASPHALT]).map(|(m, p)| (m - 0.6 * p).powi(2)).sum();
            spectrum_sq += sq / BANDS as f32;
            friction_sq += (out.friction_mean - DRY.friction).powi(2);
            class_kept += usize::from(out.class_id as usize == DRY.class);
        }
        let rms = |sq: f32| (sq / SEEDS as f32).sqrt();
        (shifted, rms(spectrum_sq), rms(friction_sq), class_kept)
    }

    #[test]
    fn a_lighting_change_is_no_shift_and_the_spectrum_follows_it() {
        let (shifted, spectrum, friction, class_kept) = lighting_change(defaults());
        eprintln!(
            "darkening ×0.6, gain ignored: shift in {shifted}/{SEEDS}, 5 views later spectrum RMS error {spectrum:.4}, \
             friction {friction:.4}, class kept {class_kept}/{SEEDS}"
        );
        assert_eq!(shifted, 0, "one gain on every band is no change of the surface");
        // The fading memory follows the lighting: one view's band error is 0.02, the step 0.06-0.2.
        assert!(spectrum < 0.02, "spectrum RMS error {spectrum} five views after the darkening");
        assert!(friction < 0.025, "friction RMS error {friction} after a lighting change");
        assert_eq!(class_kept, SEEDS as usize);
    }

    #[test]
    fn a_lighting_shift_counted_as_change_keeps_the_friction_and_the_class() {
        // With the gain counted (the switch off), the spectral detector fires on the
        // darkening; the friction estimate and the class stay.
        let params = FusionParams { spectral_shift_ignores_gain: false, ..defaults() };
        let (shifted, spectrum, friction, class_kept) = lighting_change(params);
        eprintln!(
            "darkening ×0.6, gain counted: shift in {shifted}/{SEEDS}, 5 views later spectrum RMS error {spectrum:.4}, \
             friction {friction:.4}, class kept {class_kept}/{SEEDS}"
        );
        assert!(
            shifted as f32 >= 0.95 * SEEDS as f32,
            "the darkening went unnoticed in {} runs",
            SEEDS as usize - shifted
        );
        // A full reset to the latest view leaves the raw view's error, 0.05.
        assert!(friction < 0.025, "friction RMS error {friction} after a lighting shift");
        assert_eq!(class_kept, SEEDS as usize);
    }

    /// Shifts confirmed in 100 cells × 1,000 stationary views of dry asphalt whose exposure
    /// wanders: every band of a view times one gain, its log a slow random walk pulled
    /// back to 0 (correlated from view to view) with a re-metering jump of heavy-tailed
    /// size (Student-t, 2 degrees of freedom, scale 0.1) at one view in 20.
    fn exposure_false_shifts(ignore_gain: bool) -> usize {
        let mut sim = Sim::new(43);
        sim.params.spectral_shift_ignores_gain = ignore_gain;
        let mut shifts = 0;
        for _ in 0..100 {
            let (mut cell, mut log_gain) = (Fused::new(), 0.0f32);
            for _ in 0..1000 {
                log_gain = 0.95 * log_gain + 0.03 * sim.rng.normal32();
                if sim.rng.uniform() < 0.05 {
                    let chi2 = sim.rng.normal32().powi(2) + sim.rng.normal32().powi(2);
                    log_gain += 0.1 * sim.rng.normal32() / (chi2 / 2.0).sqrt();
                }
                log_gain = log_gain.clamp(-1.0, 1.0);
                let brightness = log_gain.exp();
                shifts += usize::from(sim.step(&mut cell, Truth { brightness, ..DRY }).shifted);
            }
        }
        shifts
    }

    #[test]
    fn a_wandering_exposure_confirms_no_shift_once_the_gain_is_ignored() {
        let (counted, ignored) = (exposure_false_shifts(false), exposure_false_shifts(true));
        eprintln!(
            "wandering exposure: {counted} false shifts in 100,000 views with the gain counted, {ignored} ignored"
        );
        assert!(counted > 10, "the wandering exposure no longer fools the statistic that counts the gain: {counted}");
        assert!(ignored <= 1, "{ignored} false shifts in 100,000 views with the gain ignored");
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
    fn uninformative_observation_leaves_friction_unchanged() {
        let (mut sim, mut cell) = (Sim::new(13), Fused::new());
        sim.run(&mut cell, DRY, 10);
        let before = cell.state.friction_mean;
        let obs = Observation { friction_mean: 0.1, friction_log_var: 1e30, ..observation(&sim, sim.stamp_ns + DT_NS) };
        fuse(&mut cell.state, &mut cell.mean, &mut cell.var, &obs, &sim.params, &sim.novelty, None);
        assert!((cell.state.friction_mean - before).abs() < 1e-6);
        assert!(cell.state.friction_var.is_finite());
    }
}
