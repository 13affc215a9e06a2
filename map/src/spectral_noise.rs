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
    /// its variance about 2 / B when the view errs as Σ says. Allocation-free.
    pub fn nis(&self, mean: &[f32], var: &[f32], y: &[f32], q: f32, quality: f32) -> f32 {
        let b = self.bands.min(mean.len()).min(var.len()).min(y.len());
        let mut white = [0.0f32; MAX_BANDS];
        let (mut squared, mut own) = (0.0f32, 0.0f32);
        for i in 0..b {
            let row = &self.lower[i * self.bands..i * self.bands + i + 1];
            let carried: f32 = row[..i].iter().zip(&white[..i]).map(|(l, w)| l * w).sum();
            white[i] = (y[i] - mean[i] - carried) / row[i];
            squared += white[i] * white[i];
            own += (var[i] + q) * quality / self.variance[i];
        }
        let spread = 1.0 + own / b.max(1) as f32;
        quality * squared / (spread * b.max(1) as f32)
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
        for rho in [0.99, 0.9, 0.75, 0.0] {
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
                    noise.nis(&mean, &var, &y, 0.0, 1.0)
                })
                .collect();
            let avg = draws.iter().sum::<f32>() / draws.len() as f32;
            let worst = draws.iter().copied().fold(0.0f32, f32::max);
            // χ²₆₁ / 61: mean 1; its 1-in-20,000 value is about 1.8.
            assert!((avg - 1.0).abs() < 0.05, "ρ {rho}: mean {avg}");
            assert!(worst < 2.2, "ρ {rho}: largest {worst}");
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
        let nis = noise.nis(&mean, &vec![0.0; b], &y, 0.0, 1.0);
        assert!(nis > 15.0, "nis {nis}");
    }

    #[test]
    fn a_matrix_that_is_not_a_covariance_is_refused() {
        assert!(SpectralNoise::new(&[vec![1.0, 0.0], vec![0.5, 1.0]]).unwrap_err().contains("symmetric"));
        assert!(SpectralNoise::new(&[vec![1.0, 2.0], vec![2.0, 1.0]]).unwrap_err().contains("positive definite"));
        assert!(SpectralNoise::new(&[vec![1.0], vec![1.0]]).is_err());
        assert!(SpectralNoise::new(&[]).is_err());
    }
}
