//! A cell's measured friction: a scalar Kalman filter on the contact samples under it.
//!
//! Samples of one source share an error (its calibration, its tyre model) that averaging
//! cannot remove, so the variance a cell reports never falls below `contact.correlated-std`²
//! divided by the number of distinct sources that touched it. The state lives in
//! [`CellState`] (its `measured_*` fields) so snapshots keep it; a confirmed shift forgets it
//! ([`CellState::forget_measured`]).

use crate::cell::{seconds_between, CellState, FORGET_VARIANCE};

/// Measured friction whose variance grew past this (std 0.1) no longer counts: the cell is
/// "seen", not "measured", again.
pub const LIVE_VARIANCE: f32 = 0.01;

/// What the measured layer needs from the config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasuredParams {
    /// Friction variance added per second without a sample (`contact.process-noise`).
    pub process_noise: f32,
    /// Variance every sample of one source shares (`contact.correlated-std`²).
    pub correlated_var: f32,
}

/// Fuses one sample (friction `z`, variance `r`, already scaled for its source) into a cell.
pub fn fuse(state: &mut CellState, z: f32, r: f32, stamp_ns: u64, source: u32, p: &MeasuredParams) {
    if state.measurements == 0 || state.measured_var >= FORGET_VARIANCE {
        (state.measured_mean, state.measured_var) = (z, r);
        state.measured_since_reset = 0;
        state.measured_sources = 0;
    } else {
        let dt = seconds_between(state.measured_ns, stamp_ns);
        let prior = state.measured_var + p.process_noise * dt;
        let gain = prior / (prior + r);
        state.measured_mean += gain * (z - state.measured_mean);
        state.measured_var = (1.0 - gain) * prior;
    }
    state.measured_ns = state.measured_ns.max(stamp_ns);
    state.measurements = state.measurements.saturating_add(1);
    state.measured_since_reset = state.measured_since_reset.saturating_add(1);
    state.measured_sources |= source_bit(source);
}

/// The measured friction and its variance at `now_ns`, if it still counts.
pub fn estimate(state: &CellState, now_ns: u64, p: &MeasuredParams) -> Option<(f32, f32)> {
    if state.measurements == 0 {
        return None;
    }
    let sources = state.measured_sources.count_ones().max(1) as f32;
    let var =
        state.measured_var + p.process_noise * seconds_between(state.measured_ns, now_ns) + p.correlated_var / sources;
    (var < LIVE_VARIANCE).then_some((state.measured_mean, var))
}

/// True if `source` already contributed to the cell's measured friction since its reset.
pub fn has_source(state: &CellState, source: u32) -> bool {
    state.measured_sources & source_bit(source) != 0
}

fn source_bit(source: u32) -> u32 {
    1u32.checked_shl(source).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: MeasuredParams = MeasuredParams { process_noise: 5e-5, correlated_var: 4e-4 };

    #[test]
    fn samples_average_down_to_the_shared_error_of_their_sources() {
        let mut s = CellState::EMPTY;
        assert_eq!(estimate(&s, 0, &P), None);
        for i in 0..100 {
            fuse(&mut s, 0.6 + if i % 2 == 0 { 0.02 } else { -0.02 }, 4e-4, 1_000 + i, 0, &P);
        }
        let (mean, var) = estimate(&s, 1_100, &P).unwrap();
        assert!((mean - 0.6).abs() < 0.005, "{mean}");
        // One source: its shared error stays, however many samples.
        assert!((var - 4e-4).abs() < 3e-5, "{var}");
        fuse(&mut s, 0.6, 4e-4, 1_200, 1, &P);
        let (_, two) = estimate(&s, 1_200, &P).unwrap();
        assert!((two - 2e-4).abs() < 3e-5, "two sources halve it: {two}");
        assert!(has_source(&s, 1) && !has_source(&s, 2));
    }

    #[test]
    fn a_shift_or_time_retires_the_measurement() {
        let mut s = CellState::EMPTY;
        fuse(&mut s, 0.6, 4e-4, 1, 0, &P);
        assert!(estimate(&s, 1, &P).is_some());
        // Process noise: after ~190 s the std passes 0.1.
        assert!(estimate(&s, 200_000_000_000, &P).is_none());
        s.forget_measured();
        assert!(estimate(&s, 1, &P).is_none());
        // The next sample starts afresh.
        fuse(&mut s, 0.3, 4e-4, 2, 3, &P);
        let (mean, _) = estimate(&s, 2, &P).unwrap();
        assert_eq!(mean, 0.3);
        assert!(!has_source(&s, 0), "the old sources are forgotten with the old value");
        assert_eq!(s.measurements, 2);
    }
}
