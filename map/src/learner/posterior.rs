//! Bayesian linear regression with weighted data: the linear alternative to the
//! friction learner, which `terraspec demo` fits once on its final map as a ceiling to
//! measure the learner against (`friction_mae_seen_only_ceiling_blr`).
//!
//! The target r (measured minus model friction) of a feature vector ψ is wᵀψ + ε, with the
//! prior w ~ N(0, diag(τ²)) and ε ~ N(0, σ²). The data enter as the weighted sums
//! S = Σ ωᵢ ψᵢ ψᵢᵀ and t = Σ ωᵢ ψᵢ rᵢ; the posterior has precision Λ = S / σ² + diag(1 / τ²),
//! mean μ = Λ⁻¹ t / σ² and covariance Λ⁻¹. A feature vector's predictive mean is μᵀψ and
//! its variance ψᵀ Λ⁻¹ ψ + σ²: far from what the data span it tends to the prior's
//! Σ τ²ᵢ ψᵢ² + σ², near many pairs to σ². Data are added one pair at a time, and a pair can
//! be taken out again (in part), each in O(F²) for F features; [`Posterior::solve`]
//! refactors Λ (O(F³)) once after any number of changes.

/// The posterior of one fit, in f64 (sums of up to thousands of rank-one terms).
#[derive(Debug, Clone, PartialEq)]
pub struct Posterior {
    dim: usize,
    /// 1 / τ² per feature.
    prior_precision: Vec<f64>,
    noise_var: f64,
    /// S, row-major F × F.
    s: Vec<f64>,
    /// t.
    t: Vec<f64>,
    /// Λ⁻¹, row-major, valid when `solved`.
    cov: Vec<f64>,
    /// μ, valid when `solved`.
    mean: Vec<f64>,
    solved: bool,
    /// Scratch for the factorisation and the inverse of its factor.
    chol: Vec<f64>,
    scratch: Vec<f64>,
}

impl Posterior {
    /// An empty fit of `prior_var.len()` features with prior variance `prior_var[i]` (τ²ᵢ)
    /// on weight i and noise variance `noise_var` (σ²).
    pub fn new(prior_var: &[f64], noise_var: f64) -> Posterior {
        let dim = prior_var.len();
        let mut p = Posterior {
            dim,
            prior_precision: prior_var.iter().map(|v| 1.0 / v).collect(),
            noise_var,
            s: vec![0.0; dim * dim],
            t: vec![0.0; dim],
            cov: vec![0.0; dim * dim],
            mean: vec![0.0; dim],
            solved: false,
            chol: vec![0.0; dim * dim],
            scratch: vec![0.0; dim * dim],
        };
        p.solve();
        p
    }

    /// Adds pair (ψ, r) with weight ω (a negative ω takes that much of it out again).
    pub fn add(&mut self, psi: &[f32], r: f64, weight: f64) {
        debug_assert_eq!(psi.len(), self.dim);
        for (i, &a) in psi.iter().enumerate() {
            let wa = weight * f64::from(a);
            self.t[i] += wa * r;
            let row = &mut self.s[i * self.dim..(i + 1) * self.dim];
            for (s, &b) in row.iter_mut().zip(psi) {
                *s += wa * f64::from(b);
            }
        }
        self.solved = false;
    }

    /// Forgets every pair.
    pub fn clear(&mut self) {
        self.s.fill(0.0);
        self.t.fill(0.0);
        self.solved = false;
    }

    /// Refactors Λ after changes; a no-op when nothing changed. A Λ that lost positive
    /// definiteness to rounding (after many take-outs) is rebuilt from the prior alone and
    /// reported as false, so the caller re-adds its pairs.
    pub fn solve(&mut self) -> bool {
        if self.solved {
            return true;
        }
        let n = self.dim;
        let inv_noise = 1.0 / self.noise_var;
        for i in 0..n {
            for j in 0..n {
                let prior = if i == j { self.prior_precision[i] } else { 0.0 };
                self.chol[i * n + j] = self.s[i * n + j] * inv_noise + prior;
            }
        }
        if !cholesky_in_place(&mut self.chol, n) {
            self.clear();
            self.solve();
            return false;
        }
        invert_from_cholesky(&self.chol, n, &mut self.scratch, &mut self.cov);
        for i in 0..n {
            self.mean[i] = (0..n).map(|j| self.cov[i * n + j] * self.t[j]).sum::<f64>() * inv_noise;
        }
        self.solved = true;
        true
    }

    /// Predictive (mean, variance) of feature vector ψ; [`Self::solve`] must have run
    /// since the last change.
    pub fn predict(&self, psi: &[f32]) -> (f64, f64) {
        debug_assert!(self.solved, "predict before solve");
        let n = self.dim;
        let (mut mean, mut quad) = (0.0, 0.0);
        for i in 0..n {
            let a = f64::from(psi[i]);
            mean += self.mean[i] * a;
            let row = &self.cov[i * n..(i + 1) * n];
            let dot: f64 = row.iter().zip(psi).map(|(c, &b)| c * f64::from(b)).sum();
            quad += a * dot;
        }
        (mean, quad.max(0.0) + self.noise_var)
    }
}

/// Cholesky factor L (lower, row-major) of symmetric `a` in place; false when `a` is not
/// positive definite.
fn cholesky_in_place(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut v = a[i * n + j];
            for k in 0..j {
                v -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = v / d;
        }
        for i in 0..j {
            a[i * n + j] = 0.0;
        }
    }
    true
}

/// (L Lᵀ)⁻¹ into `out` from the Cholesky factor `l`; `inv` (n × n) is scratch.
fn invert_from_cholesky(l: &[f64], n: usize, inv: &mut [f64], out: &mut [f64]) {
    // Columns of L⁻¹ by forward substitution, then out = L⁻ᵀ L⁻¹.
    inv.fill(0.0);
    for c in 0..n {
        for i in c..n {
            let mut v = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                v -= l[i * n + k] * inv[k * n + c];
            }
            inv[i * n + c] = v / l[i * n + i];
        }
    }
    for i in 0..n {
        for j in 0..=i {
            let v: f64 = (i.max(j)..n).map(|k| inv[k * n + i] * inv[k * n + j]).sum();
            out[i * n + j] = v;
            out[j * n + i] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Rng;

    #[test]
    fn with_no_data_the_prediction_is_the_prior() {
        let mut p = Posterior::new(&[0.04; 3], 0.01);
        assert!(p.solve());
        let (m, v) = p.predict(&[1.0, 2.0, 0.0]);
        assert_eq!(m, 0.0);
        assert!((v - (0.04 * 5.0 + 0.01)).abs() < 1e-12, "{v}");
    }

    #[test]
    fn many_pairs_recover_the_weights_and_the_variance_shrinks_to_the_noise() {
        let mut rng = Rng(3);
        let w = [0.3, -0.2, 0.05];
        let mut p = Posterior::new(&[1.0; 3], 0.01);
        for _ in 0..2000 {
            let psi = [rng.normal32(), rng.normal32(), 1.0];
            let r: f64 = psi.iter().zip(&w).map(|(a, b)| f64::from(*a) * b).sum::<f64>() + 0.1 * rng.normal();
            p.add(&psi, r, 1.0);
        }
        assert!(p.solve());
        let (m, v) = p.predict(&[1.0, 1.0, 1.0]);
        assert!((m - 0.15).abs() < 0.01, "{m}");
        assert!(v > 0.01 && v < 0.0102, "{v}");
    }

    #[test]
    fn taking_a_pair_out_undoes_it() {
        let mut p = Posterior::new(&[1.0; 2], 0.01);
        p.add(&[1.0, 0.0], 0.5, 1.0);
        p.solve();
        let one = p.predict(&[1.0, 0.0]);
        p.add(&[0.0, 1.0], -0.3, 1.0);
        p.add(&[0.0, 1.0], -0.3, -1.0);
        p.solve();
        let again = p.predict(&[1.0, 0.0]);
        assert!((one.0 - again.0).abs() < 1e-12 && (one.1 - again.1).abs() < 1e-12);
    }

    #[test]
    fn the_inverse_is_the_inverse() {
        let mut rng = Rng(9);
        let n = 6;
        let mut a = vec![0.0; n * n];
        for _ in 0..20 {
            let v: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
            for i in 0..n {
                for j in 0..n {
                    a[i * n + j] += v[i] * v[j];
                }
            }
        }
        let mut l = a.clone();
        assert!(cholesky_in_place(&mut l, n));
        let (mut scratch, mut inv) = (vec![0.0; n * n], vec![0.0; n * n]);
        invert_from_cholesky(&l, n, &mut scratch, &mut inv);
        for i in 0..n {
            for j in 0..n {
                let v: f64 = (0..n).map(|k| a[i * n + k] * inv[k * n + j]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-9, "({i}, {j}) = {v}");
            }
        }
    }
}
