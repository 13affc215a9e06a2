//! The model's spectral error covariance, for a change statistic that stays calm when the
//! errors of all bands move together (`docs/perception.md`, section "Condition shifts").
//!
//! Model v2 carries the covariance Σ of its validation residuals
//! (`terraspec.residual_covariance`, B × B). Its errors are far from independent between
//! bands: a patch seen a little brighter or darker errs in every band at once. The
//! per-band normalised innovation then behaves like a scaled χ²₁ with a heavy right tail,
//! and a CUSUM on it confirms shifts that never happened. Whitened with Σ's Cholesky
//! factor L (Σ = L Lᵀ), the innovation's squared norm is χ²_B whatever the correlation.

use terraspec_ipc::MAX_BANDS;

/// Ridge added to Σ's diagonal before factoring, relative to its mean diagonal: a
/// covariance estimated from finite residuals may be singular in directions nothing varied.
const RIDGE: f64 = 1e-4;

/// Σ's Cholesky factor, and its diagonal.
#[derive(Debug, Clone, PartialEq)]
pub struct SpectralNoise {
    bands: usize,
    /// Row-major B × B lower-triangular factor L.
    lower: Vec<f32>,
    /// Σ's diagonal (each band's own variance) with the ridge.
    variance: Vec<f32>,
}

impl SpectralNoise {
    /// Factors a B × B covariance (B ≤ [`MAX_BANDS`]); a matrix that is not symmetric
    /// positive definite is named in the error.
    pub fn new(covariance: &[Vec<f32>]) -> Result<SpectralNoise, String> {
        let b = covariance.len();
        if b == 0 || b > MAX_BANDS || covariance.iter().any(|row| row.len() != b) {
            return Err(format!("the covariance must be B × B with 1 ≤ B ≤ {MAX_BANDS}, not {b} rows"));
        }
        let at = |i: usize, j: usize| f64::from(covariance[i][j]);
        let scale = (0..b).map(|i| at(i, i)).sum::<f64>() / b as f64;
        let asymmetric = (0..b).any(|i| (0..i).any(|j| (at(i, j) - at(j, i)).abs() > 1e-4 * scale.abs().max(1e-12)));
        if !(scale.is_finite() && scale > 0.0) || asymmetric {
            return Err("the covariance is not symmetric with a positive diagonal".into());
        }
        let ridge = RIDGE * scale;
        let mut lower = vec![0.0f64; b * b];
        for i in 0..b {
            for j in 0..=i {
                let dot: f64 = (0..j).map(|k| lower[i * b + k] * lower[j * b + k]).sum();
                let value = at(i, j) + if i == j { ridge } else { 0.0 } - dot;
                if i == j {
                    if value <= 0.0 || !value.is_finite() {
                        return Err(format!("the covariance is not positive definite (band {i})"));
                    }
                    lower[i * b + i] = value.sqrt();
                } else {
                    lower[i * b + j] = value / lower[j * b + j];
                }
            }
        }
        Ok(SpectralNoise {
            bands: b,
            lower: lower.iter().map(|&v| v as f32).collect(),
            variance: (0..b).map(|i| (at(i, i) + ridge) as f32).collect(),
        })
    }

    /// Bands the covariance covers.
    pub fn bands(&self) -> usize {
        self.bands
    }

    /// The whitened normalised innovation of a view `y` of quality `quality` against a
    /// fused spectrum `mean` of per-band variance `var`, predicted `q` ahead:
    /// `quality · |L⁻¹ (y − mean)|² / (c · B)`, with `c = 1 + mean_b((var_b + q) · quality / Σ_bb)`
    /// accounting (as a scalar) for the fused spectrum's own uncertainty. Its mean is 1 and
    /// its variance about 2 / B when the view errs as Σ says. With `ignore_gain`, the judged
    /// part is taken against the best gain `g · mean` instead (in the whitened metric), over
    /// B − 1 degrees of freedom: a view brighter or darker by one factor in every band is no
    /// change. Allocation-free.
    pub fn nis(&self, mean: &[f32], var: &[f32], y: &[f32], q: f32, quality: f32, ignore_gain: bool) -> Innovation {
        let b = self.bands.min(mean.len()).min(var.len()).min(y.len());
        let (mut white, mut shape) = ([0.0f32; MAX_BANDS], [0.0f32; MAX_BANDS]);
        let (mut fit, mut own) = (GainFit::default(), 0.0f32);
        for i in 0..b {
            let row = &self.lower[i * self.bands..i * self.bands + i + 1];
            let carried: f32 = row[..i].iter().zip(&white[..i]).map(|(l, w)| l * w).sum();
            white[i] = (y[i] - mean[i] - carried) / row[i];
            if ignore_gain {
                let carried: f32 = row[..i].iter().zip(&shape[..i]).map(|(l, w)| l * w).sum();
                shape[i] = (mean[i] - carried) / row[i];
            }
            fit.add(white[i], shape[i], 1.0);
            own += (var[i] + q) * quality / self.variance[i];
        }
        let scale = quality / (1.0 + own / b.max(1) as f32);
        fit.innovation(ignore_gain, b, scale)
    }
}

/// A view's normalised innovation against its cell's fused spectrum (mean 1 when the view
/// errs as its noise model says).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovation {
    /// All of it: what the fused spectrum's fading memory follows.
    pub total: f32,
    /// What the change detector judges: `total`, or what is left of it once a gain on the
    /// whole spectrum is fitted out (`fusion.spectral-shift-ignores-gain`).
    pub judged: f32,
}

/// The squared norm of an innovation d, and (to fit a gain out of it) its projection on
/// the spectrum m, both in one metric: `Σ w d²`, `Σ w d m`, `Σ w m²`.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct GainFit {
    squared: f32,
    cross: f32,
    norm: f32,
}

impl GainFit {
    /// Adds one band of innovation `d` and spectrum `m` at weight `w`.
    pub(crate) fn add(&mut self, d: f32, m: f32, w: f32) {
        self.squared += w * d * d;
        self.cross += w * d * m;
        self.norm += w * m * m;
    }

    /// The innovation over `bands` bands, each part per degree of freedom and times
    /// `scale`: with `ignore_gain`, the judged part is what is left once the best multiple of
    /// m is taken out (one degree fewer). A zero spectrum, or a single band, has no gain to
    /// fit.
    pub(crate) fn innovation(&self, ignore_gain: bool, bands: usize, scale: f32) -> Innovation {
        let total = scale * self.squared / bands.max(1) as f32;
        let judged = if ignore_gain && bands > 1 && self.norm > 0.0 {
            scale * (self.squared - self.cross * self.cross / self.norm).max(0.0) / (bands - 1) as f32
        } else {
            total
        };
        Innovation { total, judged }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Rng;

    /// Σ = σ² (ρ 11ᵀ + (1 − ρ) I): every band shares a fraction ρ of its error.
    fn common_mode(b: usize, sigma: f32, rho: f32) -> Vec<Vec<f32>> {
        (0..b).map(|i| (0..b).map(|j| sigma * sigma * if i == j { 1.0 } else { rho }).collect()).collect()
    }

    #[test]
    fn the_statistic_has_mean_one_and_a_thin_tail_under_common_mode_noise() {
        let (b, sigma) = (61, 0.02f32);
        for (rho, gain_free) in [0.99, 0.9, 0.75, 0.0].into_iter().flat_map(|rho| [(rho, false), (rho, true)]) {
            let noise = SpectralNoise::new(&common_mode(b, sigma, rho)).unwrap();
            let mut rng = Rng(3);
            let (mean, var) = (vec![0.3f32; b], vec![0.0f32; b]);
            let mut y = vec![0.0f32; b];
            let draws: Vec<f32> = (0..20_000)
                .map(|_| {
                    let shared = rng.normal32();
                    for v in &mut y {
                        *v = 0.3 + sigma * (rho.sqrt() * shared + (1.0 - rho).sqrt() * rng.normal32());
                    }
                    noise.nis(&mean, &var, &y, 0.0, 1.0, gain_free).judged
                })
                .collect();
            let avg = draws.iter().sum::<f32>() / draws.len() as f32;
            let worst = draws.iter().copied().fold(0.0f32, f32::max);
            // χ²₆₁ / 61: mean 1; its 1-in-20,000 value is about 1.8.
            assert!((avg - 1.0).abs() < 0.05, "ρ {rho}, gain free {gain_free}: mean {avg}");
            assert!(worst < 2.2, "ρ {rho}, gain free {gain_free}: largest {worst}");
        }
    }

    #[test]
    fn a_change_of_shape_stands_out() {
        let b = 61;
        let noise = SpectralNoise::new(&common_mode(b, 0.02, 0.9)).unwrap();
        let mean = vec![0.3f32; b];
        // Half the bands up 0.03, half down: small next to the brightness noise, but not
        // a brightness change.
        let y: Vec<f32> = (0..b).map(|i| 0.3 + if i < b / 2 { 0.03 } else { -0.03 }).collect();
        for gain_free in [false, true] {
            let nis = noise.nis(&mean, &vec![0.0; b], &y, 0.0, 1.0, gain_free).judged;
            assert!(nis > 15.0, "gain free {gain_free}: nis {nis}");
        }
    }

    #[test]
    fn a_view_brighter_in_every_band_by_one_factor_is_no_change_once_the_gain_is_fitted_out() {
        let b = 61;
        // Band noise 0.02, independent: a 20 % gain on a sloped spectrum is far outside it
        // unless fitted out.
        let noise = SpectralNoise::new(&common_mode(b, 0.02, 0.0)).unwrap();
        let mean: Vec<f32> = (0..b).map(|i| 0.1 + 0.3 * i as f32 / b as f32).collect();
        let mut rng = Rng(5);
        for gain in [0.6f32, 0.8, 1.25, 1.6] {
            let y: Vec<f32> = mean.iter().map(|m| gain * m + 0.02 * rng.normal32()).collect();
            let nis = noise.nis(&mean, &vec![0.0; b], &y, 0.0, 1.0, true);
            let (plain, free) = (nis.total, nis.judged);
            assert!(plain > 4.0, "gain {gain}: nis {plain} with the gain counted");
            assert!(free < 1.6, "gain {gain}: nis {free} with the gain fitted out");
        }
    }

    #[test]
    fn a_matrix_that_is_not_a_covariance_is_refused() {
        assert!(SpectralNoise::new(&[vec![1.0, 0.0], vec![0.5, 1.0]]).unwrap_err().contains("symmetric"));
        assert!(SpectralNoise::new(&[vec![1.0, 2.0], vec![2.0, 1.0]]).unwrap_err().contains("positive definite"));
        assert!(SpectralNoise::new(&[vec![1.0], vec![1.0]]).is_err());
        assert!(SpectralNoise::new(&[]).is_err());
    }
}
