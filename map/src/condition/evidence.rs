//! What each source of condition evidence says about a cell, as likelihoods over the
//! model's conditions: the head's view, the change of brightness against the cell's
//! reference, the wheels' friction against the cell's dry friction, and the neighbourhood.
//! Pure functions of the [`EvidenceParams`]; the estimator that keeps them per cell is
//! [`crate::condition`].

use terraspec_core::config::raw::RawCondition;
use terraspec_ipc::MAX_CONDITIONS;

/// Likelihoods over the conditions (only the first `conditions` entries are used).
pub type Likelihood = [f32; MAX_CONDITIONS];

/// Floor of a head probability before it is tempered: no single view rules a condition out.
const HEAD_FLOOR: f32 = 0.02;

/// Floor of the neighbourhood's mean probability, and least share of a condition in it
/// (`condition.neighbour-shares`): a neighbourhood never rules a condition out (one cell in
/// twenty may differ from its region: a puddle, shade, a frozen patch).
pub const NEIGHBOUR_FLOOR: f32 = 0.05;

/// A change statistic beyond this many std of its expectation is heavy-tailed (a glare, a
/// shadow): its log likelihood grows linearly past it, not quadratically.
const CHANGE_HUBER: f32 = 2.0;

/// Least friction (and friction ratio) the wheels' evidence takes a logarithm of.
const MIN_FRICTION: f32 = 0.01;

/// What each condition is, physically: the role its name gives it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Dry: the reference for brightness and friction.
    Dry,
    /// Wet: a water film.
    Wet,
    /// Icy: glaze or frost.
    Icy,
    /// A condition the estimator has no physics for: it moves neither brightness nor friction.
    Other,
}

impl Role {
    /// The role of a condition named `name` (case-insensitive).
    pub fn of(name: &str) -> Role {
        match name.to_ascii_lowercase().as_str() {
            "dry" => Role::Dry,
            "wet" => Role::Wet,
            "icy" | "ice" | "frost" | "snow" => Role::Icy,
            _ => Role::Other,
        }
    }
}

/// The sources' parameters per condition, from `[condition]` and the model's condition names.
#[derive(Debug, Clone, PartialEq)]
pub struct EvidenceParams {
    /// Conditions of the model (≤ [`MAX_CONDITIONS`]).
    pub conditions: usize,
    /// What a cell's fused head probabilities are worth, in independent views.
    pub head_weight: f32,
    /// Log brightness of each condition relative to dry, mean and std across surfaces.
    pub log_brightness: [(f32, f32); MAX_CONDITIONS],
    /// Std of a view's log brightness against a same-condition reference.
    pub change_std: f32,
    /// Friction of each condition relative to the surface's dry friction, mean and std.
    pub friction_ratio: [(f32, f32); MAX_CONDITIONS],
    /// Relative std of a surface's dry friction as the model predicts it.
    pub model_friction_std: f32,
    /// Exponent of the neighbourhood's mean probabilities, or of its condition shares.
    pub neighbour_weight: f32,
}

impl EvidenceParams {
    /// The parameters for a model whose conditions are named `names`.
    pub fn new(raw: &RawCondition, names: &[String]) -> EvidenceParams {
        let conditions = names.len().min(MAX_CONDITIONS);
        let (mut log_brightness, mut friction_ratio) = ([(0.0, 0.0); MAX_CONDITIONS], [(1.0, 1.0); MAX_CONDITIONS]);
        for (i, name) in names.iter().take(conditions).enumerate() {
            let ((b, b_std), (ratio, std)) = match Role::of(name) {
                Role::Dry => ((0.0, 0.0), (1.0, 0.0)),
                Role::Wet => (
                    (raw.wet_log_brightness, raw.wet_log_brightness_std),
                    (raw.wet_friction_ratio, raw.wet_friction_ratio_std),
                ),
                Role::Icy => (
                    (raw.icy_log_brightness, raw.icy_log_brightness_std),
                    (raw.icy_friction_ratio, raw.icy_friction_ratio_std),
                ),
                // No physics: as bright as dry, give or take a factor e, any friction.
                Role::Other => ((0.0, 1.0), (1.0, 1.0)),
            };
            log_brightness[i] = (b as f32, b_std as f32);
            friction_ratio[i] = (ratio as f32, std as f32);
        }
        EvidenceParams {
            conditions,
            head_weight: raw.head_weight as f32,
            log_brightness,
            change_std: raw.change_std as f32,
            friction_ratio,
            model_friction_std: raw.dry_friction_ratio_std as f32,
            neighbour_weight: if raw.neighbours { raw.neighbour_weight as f32 } else { 0.0 },
        }
    }

    /// The friction of a surface under conditions `probs` relative to its dry friction.
    pub fn friction_ratio(&self, probs: &[f32]) -> f32 {
        probs.iter().zip(&self.friction_ratio).map(|(p, (r, _))| p * r).sum()
    }

    /// The head's likelihood: a cell's fused head probabilities, floored, to the power
    /// `head-weight × share` (`share` in [0, 1]: how much of its full worth they have; flat
    /// where they are all zero: no head evidence yet).
    pub fn head(&self, probs: &[f32], share: f32) -> Likelihood {
        let mut out = [1.0; MAX_CONDITIONS];
        if probs.iter().take(self.conditions).sum::<f32>() <= 0.0 {
            return out;
        }
        let power = self.head_weight * share;
        for (o, p) in out.iter_mut().zip(probs).take(self.conditions) {
            *o = (p.max(0.0) + HEAD_FLOOR).powf(power);
        }
        out
    }

    /// The change likelihood of a view whose log brightness (relative to its frame) is
    /// `delta` above its cell's reference, taken under condition `reference` from `views`
    /// views: Gaussian in the expected change of each condition from the reference, Huber
    /// beyond 2 std (scaled so its largest entry is 1).
    pub fn change(&self, delta: f32, reference: usize, views: u32) -> Likelihood {
        normalised(&self.change_log(delta, reference, views), self.conditions)
    }

    /// [`Self::change`] as natural-log densities, unscaled.
    fn change_log(&self, delta: f32, reference: usize, views: u32) -> Likelihood {
        let view_var = self.change_std.powi(2) * (1.0 + 1.0 / views.max(1) as f32);
        let (base, base_std) = self.log_brightness[reference.min(MAX_CONDITIONS - 1)];
        let mut log_l = [0.0f32; MAX_CONDITIONS];
        for (c, l) in log_l.iter_mut().enumerate().take(self.conditions) {
            let (mean, std) = self.log_brightness[c];
            // The same condition as the reference: no change but the view's noise.
            let spread = if c == reference { 0.0 } else { std.powi(2) + base_std.powi(2) };
            let var = view_var + spread;
            let z = ((delta - (mean - base)) / var.sqrt()).abs();
            let tail = if z <= CHANGE_HUBER { -0.5 * z * z } else { -CHANGE_HUBER * (z - 0.5 * CHANGE_HUBER) };
            *l = tail - 0.5 * var.ln();
        }
        log_l
    }

    /// The wheels' likelihood: measured friction `measured` (variance `measured_var`) on a
    /// surface whose dry friction the model puts at `dry` (relative std
    /// `condition.dry-friction-ratio-std`), under each condition's friction ratio. In log
    /// friction, where the sources of error multiply: log measured = log dry + log ratio,
    /// the model's error and the measurement's Gaussian, the ratio Gaussian across surfaces
    /// but, for a condition that lowers friction, never above 1 (a wet or icy surface grips
    /// no better than dry): so friction measured above the dry friction is no evidence for
    /// a lower ratio of wider spread, however wrong the model's dry friction.
    pub fn wheels(&self, measured: f32, measured_var: f32, dry: f32) -> Likelihood {
        let mut log_l = [0.0f32; MAX_CONDITIONS];
        let (z, dry) = (f64::from(measured.max(MIN_FRICTION)), f64::from(dry.max(MIN_FRICTION)));
        let base_var = f64::from(measured_var) / (z * z) + f64::from(self.model_friction_std).powi(2);
        for (c, l) in log_l.iter_mut().enumerate().take(self.conditions) {
            let (ratio, std) = self.friction_ratio[c];
            let (ratio, std) = (f64::from(ratio.max(MIN_FRICTION)), f64::from(std));
            *l = log_sum_density(z.ln() - dry.ln(), base_var, ratio.ln(), (std / ratio).powi(2), ratio < 1.0) as f32;
        }
        normalised(&log_l, self.conditions)
    }

    /// The neighbourhood's likelihood: the mean of `count` observed neighbours'
    /// probabilities (their sum `sums`), floored, to the power `neighbour-weight`; flat
    /// without neighbours.
    pub fn neighbours(&self, sums: &[f32], count: f32) -> Likelihood {
        let mut out = [1.0; MAX_CONDITIONS];
        if count <= 0.0 || self.neighbour_weight <= 0.0 {
            return out;
        }
        let whole = self.neighbour_weight.fract() == 0.0 && self.neighbour_weight <= 8.0;
        for (o, s) in out.iter_mut().zip(sums).take(self.conditions) {
            let mean = s / count + NEIGHBOUR_FLOOR;
            // A whole exponent (the default, 2) by multiplications: this runs per cell and cycle.
            *o = if whole { mean.powi(self.neighbour_weight as i32) } else { mean.powf(self.neighbour_weight) };
        }
        out
    }

    /// The neighbourhood's likelihood from its condition `shares` ([`super::label_shift`]:
    /// the prior its cells' probabilities say it holds, over the training data's equal
    /// shares) to the power `neighbour-weight`; flat without neighbours (all zero).
    pub fn neighbour_shares(&self, shares: &[f32; MAX_CONDITIONS]) -> Likelihood {
        let mut out = [1.0; MAX_CONDITIONS];
        if shares[..self.conditions].iter().sum::<f32>() <= 0.0 || self.neighbour_weight <= 0.0 {
            return out;
        }
        for (o, s) in out.iter_mut().zip(shares).take(self.conditions) {
            *o = s.powf(self.neighbour_weight);
        }
        out
    }

    /// A bound on how far the neighbourhood's factor moved, as it bears on a cell
    /// publishing `probs`, from neighbour sums `before` to `now` (the same `count`):
    /// Σ_c p_c |Δ ln factor_c|, which bounds the change of the cell's probabilities by twice
    /// itself (the factor is (mean + floor)^weight, and |Δ ln (m + f)| ≤ |Δm| / (min m + f)).
    /// With `condition.neighbour-shares` a trigger, not a bound: the shares follow the mean,
    /// and move by more where they sharpen it (every cell is re-judged in turn besides).
    pub fn neighbours_drift(&self, before: &[f32], now: &[f32], count: f32, probs: &[f32]) -> f32 {
        if count <= 0.0 || self.neighbour_weight <= 0.0 {
            return 0.0;
        }
        let drift: f32 = (0..self.conditions)
            .map(|c| {
                let (b, m) = (before[c] / count, now[c] / count);
                probs[c] * (m - b).abs() / (b.min(m) + NEIGHBOUR_FLOOR)
            })
            .sum();
        self.neighbour_weight * drift
    }
}

/// Log density at `x`, less ½ ln 2π, of a sum of two Gaussians N(0, `var`) and N(`mean`,
/// `ratio_var`), the second truncated to at most 0 when `capped` (the sum of a Gaussian and
/// a truncated one: the untruncated density, Φ-weighted).
pub(super) fn log_sum_density(x: f64, var: f64, mean: f64, ratio_var: f64, capped: bool) -> f64 {
    let total = var + ratio_var;
    let d = x - mean;
    let gaussian = -0.5 * d * d / total - 0.5 * total.ln();
    if !capped || ratio_var <= 0.0 {
        return gaussian;
    }
    // The ratio's part given the sum: N(mean + ratio_var / total · d, ratio_var · var / total),
    // of which the share at or below 0 counts, over the truncated ratio's mass.
    let given = mean + ratio_var / total * d;
    let given_std = (ratio_var * var / total).sqrt().max(1e-9);
    gaussian + log_normal_cdf(-given / given_std) - log_normal_cdf(-mean / ratio_var.sqrt())
}

/// ln Φ(x), the standard normal's cumulative distribution, finite far into the lower tail.
fn log_normal_cdf(x: f64) -> f64 {
    (0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)).max(f64::MIN_POSITIVE).ln()
}

/// Likelihoods from natural-log densities `log_l` (first `n` entries), the largest 1.
pub fn normalised(log_l: &Likelihood, n: usize) -> Likelihood {
    let mut out = [1.0; MAX_CONDITIONS];
    let top = log_l[..n].iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for (o, l) in out.iter_mut().zip(log_l).take(n) {
        *o = (l - top).exp();
    }
    out
}

/// Multiplies `p` by `l` over the first `n` entries and normalises; false (and `p`
/// unchanged) when the product vanishes or is not finite.
pub fn update(p: &mut [f32; MAX_CONDITIONS], l: &Likelihood, n: usize) -> bool {
    let mut next = *p;
    let mut total = 0.0;
    for (q, l) in next.iter_mut().zip(l).take(n) {
        *q *= l;
        total += *q;
    }
    if !(total.is_finite() && total > 0.0) {
        return false;
    }
    next[..n].iter_mut().for_each(|q| *q /= total);
    *p = next;
    true
}

/// Whether `l` favours condition `id` over the strongest other one by more than `ratio`.
pub fn favours(l: &Likelihood, id: usize, n: usize, ratio: f32) -> bool {
    let other = (0..n).filter(|&c| c != id).map(|c| l[c]).fold(0.0f32, f32::max);
    l[id].max(1e-30) > ratio * other.max(1e-30)
}
