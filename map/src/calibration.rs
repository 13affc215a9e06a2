//! How much of the model's friction error repeats from view to view of one cell, learned
//! online from repeat views (`docs/perception.md`, section "Errors that repeat").
//!
//! The model reports a friction variance s for each view. Part of its error is shared by
//! every view of a cell (the same surface fools it the same way each time), part is new
//! with each view. Averaging views shrinks only the second part. For two consecutive views
//! z₁, z₂ of an unchanged cell the shared part cancels in the difference, so
//! E[(z₂ − z₁)²] = κ (s₁/q₁ + s₂/q₂), where κ is the share of the reported variance that is
//! independent between views (qᵢ the patch qualities). κ is estimated map-wide as the
//! running mean of u = (z₂ − z₁)² / (s₁/q₁ + s₂/q₂). The fusion then treats κ s/q as a
//! view's independent noise and keeps (1 − κ) s as a floor under the fused variance. κ > 1
//! means the model under-reports even its view-to-view scatter; the noise is then scaled up
//! and there is no floor. A shared share under a margin is read as estimation noise.

use crate::cell::{FuseOutcome, FusionParams};

/// Weight of the newest pair once warmed up: the estimate spans the last ~10,000 repeat
/// views, about ten seconds of a map fusing 1,000 views a second, so one cell's shift
/// barely moves it and its noise stays a few per cent.
const RATE: f64 = 1e-4;

/// Each pair's statistic is clipped here (a 20σ difference) so a mislabelled pair (a cell
/// that changed between the views without a detected shift) cannot swing the estimate
/// alone; a tighter clip would bias κ low for heavy-tailed view errors.
const CLIP: f64 = 400.0;

/// A shared share 1 − κ below this is taken for the estimate's own shortfall (heavy-tailed
/// view errors, whose rare large pairs a running mean mostly has not seen yet, read a few
/// per cent to a tenth low) and puts no floor under the fused variance; above it, only
/// the excess does.
const SHARED_MARGIN: f64 = 0.1;

/// The share of a view's reported variance taken as shared by the cell's other views, for
/// an independent share κ: 1 − κ beyond a margin of 0.1 (the estimate's own shortfall),
/// never negative.
pub fn shared_share(independent_share: f32) -> f32 {
    (1.0 - f64::from(independent_share) - SHARED_MARGIN).max(0.0) as f32
}

/// Range the estimate is kept in.
const MIN_SHARE: f64 = 0.05;
const MAX_SHARE: f64 = 16.0;

/// The running estimate of κ, the view-to-view independent share of the model's variance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionCalibration {
    share: f64,
    pairs: u64,
}

impl Default for FrictionCalibration {
    /// Before any pair, the model is taken at its word: every view independent (κ = 1).
    fn default() -> Self {
        FrictionCalibration { share: 1.0, pairs: 0 }
    }
}

impl FrictionCalibration {
    /// Adds one repeat-view statistic u (see the module docs); non-finite ones are ignored.
    pub fn observe(&mut self, u: f32) {
        if !u.is_finite() || u < 0.0 {
            return;
        }
        self.pairs += 1;
        // A plain running mean until it spans 1/RATE pairs, then exponential forgetting.
        let rate = (1.0 / self.pairs as f64).max(RATE);
        self.share += rate * (f64::from(u).min(CLIP) - self.share);
    }

    /// κ: the share of a view's reported variance that is independent of the cell's other
    /// views.
    pub fn independent_share(&self) -> f32 {
        self.share.clamp(MIN_SHARE, MAX_SHARE) as f32
    }

    /// Adds the repeat-view statistic of one [`fuse`](crate::fusion::fuse) call, if it
    /// has one.
    pub fn observe_outcome(&mut self, outcome: &FuseOutcome) {
        if let Some(u) = outcome.repeat_view {
            self.observe(u);
        }
    }

    /// `params` with this calibration's κ in place of the configured one.
    pub fn applied(&self, params: &FusionParams) -> FusionParams {
        FusionParams { friction_independent_share: self.independent_share(), ..*params }
    }

    /// Repeat-view pairs seen.
    pub fn pairs(&self) -> u64 {
        self.pairs
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Rng;

    /// κ learned from `n` pairs of views of cells with a shared error of variance `shared`
    /// and an independent one drawn by `noise`, the model reporting variance `reported`.
    fn learned(n: usize, shared: f32, reported: f32, mut noise: impl FnMut(&mut Rng) -> f32) -> f32 {
        let mut rng = Rng(7);
        let mut cal = FrictionCalibration::default();
        for _ in 0..n {
            let bias = shared.sqrt() * rng.normal32();
            let (z1, z2) = (0.5 + bias + noise(&mut rng), 0.5 + bias + noise(&mut rng));
            cal.observe((z2 - z1).powi(2) / (2.0 * reported));
        }
        cal.independent_share()
    }

    #[test]
    fn a_shared_half_of_the_error_is_found() {
        // Bias std 0.05 plus view noise 0.05: the model's total variance 0.005, half shared.
        let k = learned(30_000, 0.0025, 0.005, |r| 0.05 * r.normal32());
        assert!((k - 0.5).abs() < 0.04, "κ {k}, want 0.5");
    }

    #[test]
    fn independent_heavy_tailed_errors_are_not_mistaken_for_shared_ones() {
        // Student-t₃ view errors of std 0.07, reported exactly: nothing is shared.
        let k = learned(30_000, 0.0, 0.0049, |r| 0.07 * r.student3() as f32);
        assert!((k - 1.0).abs() < 0.12, "κ {k}, want 1");
    }

    #[test]
    fn an_under_reported_variance_is_scaled_up() {
        // The model says std 0.05; its views scatter with std 0.075 (1.5×).
        let k = learned(30_000, 0.0, 0.0025, |r| 0.075 * r.normal32());
        assert!((k - 2.25).abs() < 0.15, "κ {k}, want 2.25");
    }

    #[test]
    fn wild_pairs_are_clipped_and_bad_values_ignored() {
        let mut cal = FrictionCalibration::default();
        for _ in 0..2000 {
            cal.observe(1.0);
        }
        cal.observe(1e9);
        cal.observe(f32::NAN);
        cal.observe(-1.0);
        assert_eq!(cal.pairs(), 2001);
        assert!(cal.independent_share() < 1.5, "one wild pair moved κ to {}", cal.independent_share());
    }
}
