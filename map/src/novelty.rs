//! How unlike known ground a cell's fused spectrum is (`docs/perception.md`, "Novelty").
//!
//! A v2 model carries `terraspec.novelty` (`docs/model-contract.md`): a PCA basis of its
//! validation predictions and the quantiles of their Mahalanobis distance, so the score is
//! calibrated: the share of known-ground patches that lie closer. A v1 model has only
//! class prototypes, and its novelty is the RMS distance to the nearest one.

use serde::Deserialize;

/// The `terraspec.novelty` object, as the contract writes it.
#[derive(Debug, Deserialize)]
struct Calibration {
    kind: String,
    input: String,
    mean: Vec<f64>,
    components: Vec<Vec<f64>>,
    variances: Vec<f64>,
    residual_variance: f64,
    quantiles: Quantiles,
}

#[derive(Debug, Deserialize)]
struct Quantiles {
    p: Vec<f64>,
    d: Vec<f64>,
}

/// A v2 model's calibrated PCA-Mahalanobis novelty score (built by [`Novelty::calibrated`]).
#[derive(Debug, Clone, PartialEq)]
pub struct NoveltyCalibration {
    bands: usize,
    mean: Vec<f32>,
    /// k rows of B, orthonormal.
    components: Vec<f32>,
    inverse_variances: Vec<f32>,
    inverse_residual_variance: f32,
    distances: Vec<f32>,
    shares: Vec<f32>,
}

/// What a cell's novelty is measured against.
#[derive(Debug, Clone, PartialEq)]
pub enum Novelty {
    /// v1: RMS reflectance distance to the nearest class prototype (C rows of B); 0 with none.
    Prototypes(Vec<Vec<f32>>),
    /// v2: the calibrated score in [0, 1] of `terraspec.novelty`.
    Calibrated(NoveltyCalibration),
}

impl Novelty {
    /// Parses a `terraspec.novelty` JSON object for `bands` bands; the fault names the field.
    pub fn calibrated(json: &str, bands: usize) -> Result<Novelty, String> {
        let c: Calibration = serde_json::from_str(json).map_err(|e| format!("is not valid: {e}"))?;
        if c.kind != "pca_mahalanobis" || c.input != "spectrum" {
            return Err(format!(
                "kind {:?} on input {:?}: this daemon reads \"pca_mahalanobis\" on \"spectrum\"",
                c.kind, c.input
            ));
        }
        let k = c.components.len();
        if c.mean.len() != bands || k == 0 || k > bands || c.components.iter().any(|row| row.len() != bands) {
            return Err(format!("`mean` must have {bands} bands and `components` 1..={bands} rows of {bands}"));
        }
        if c.variances.len() != k || c.variances.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("`variances` must be {k} positive numbers, one per component"));
        }
        if !(c.residual_variance.is_finite() && c.residual_variance > 0.0) {
            return Err("`residual_variance` must be a positive number".into());
        }
        let q = &c.quantiles;
        let ascending = |v: &[f64]| v.windows(2).all(|w| w[0] <= w[1]) && v.iter().all(|x| x.is_finite());
        if q.p.len() < 2 || q.p.len() != q.d.len() || !ascending(&q.p) || !ascending(&q.d) {
            return Err("`quantiles` must hold `p` and `d` of equal length ≥ 2, both ascending".into());
        }
        if q.p[0] < 0.0 || q.p[q.p.len() - 1] > 1.0 {
            return Err("`quantiles.p` must lie in [0, 1]".into());
        }
        let finite = c.mean.iter().chain(c.components.iter().flatten()).all(|v| v.is_finite());
        if !finite {
            return Err("`mean` and `components` must be finite".into());
        }
        let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        Ok(Novelty::Calibrated(NoveltyCalibration {
            bands,
            mean: f(&c.mean),
            components: c.components.iter().flat_map(|row| f(row)).collect(),
            inverse_variances: c.variances.iter().map(|v| (1.0 / v) as f32).collect(),
            inverse_residual_variance: (1.0 / c.residual_variance) as f32,
            distances: f(&q.d),
            shares: f(&q.p),
        }))
    }

    /// The novelty of `spectrum`. Allocation-free.
    pub fn score(&self, spectrum: &[f32]) -> f32 {
        match self {
            Novelty::Prototypes(prototypes) => nearest_prototype(spectrum, prototypes),
            Novelty::Calibrated(c) => c.score(spectrum),
        }
    }

    /// True for a v2 calibrated score (its threshold is `fusion.novelty-score-threshold`).
    pub fn is_calibrated(&self) -> bool {
        matches!(self, Novelty::Calibrated(_))
    }
}

impl NoveltyCalibration {
    /// `d = √(Σ_j z_j² / λ_j + |r|² / σ_r²)`, then the share of validation distances below d.
    fn score(&self, spectrum: &[f32]) -> f32 {
        let b = self.bands.min(spectrum.len());
        let centred = || spectrum[..b].iter().zip(&self.mean).map(|(s, m)| s - m);
        let total: f32 = centred().map(|x| x * x).sum();
        let (mut explained, mut inside) = (0.0f32, 0.0f32);
        for (row, inverse) in self.components.chunks_exact(self.bands).zip(&self.inverse_variances) {
            let z: f32 = row.iter().zip(centred()).map(|(c, x)| c * x).sum();
            explained += z * z;
            inside += z * z * inverse;
        }
        // Orthonormal rows: |r|² = |x|² − Σ z².
        let residual = (total - explained).max(0.0);
        let d = (inside + residual * self.inverse_residual_variance).sqrt();
        interpolate(d, &self.distances, &self.shares)
    }
}

/// Piecewise-linear `d → p` through the quantiles: `p[0]` at or below `d[0]`, the last p at
/// or above the last d, `p[i + 1]` where `d[i] = d[i + 1]`.
fn interpolate(d: f32, ds: &[f32], ps: &[f32]) -> f32 {
    if d.is_nan() {
        return 1.0;
    }
    if d <= ds[0] {
        return ps[0];
    }
    let i = ds.partition_point(|&x| x < d);
    if i >= ds.len() {
        return ps[ps.len() - 1];
    }
    let (d0, d1, p0, p1) = (ds[i - 1], ds[i], ps[i - 1], ps[i]);
    if d1 <= d0 {
        p1
    } else {
        p0 + (p1 - p0) * (d - d0) / (d1 - d0)
    }
}

/// RMS distance of `spectrum` to the nearest prototype; 0 without prototypes.
fn nearest_prototype(spectrum: &[f32], prototypes: &[Vec<f32>]) -> f32 {
    let distance = |proto: &Vec<f32>| {
        let n = spectrum.len().min(proto.len()).max(1) as f32;
        let sum: f32 = spectrum.iter().zip(proto).map(|(s, p)| (s - p) * (s - p)).sum();
        (sum / n).sqrt()
    };
    prototypes.iter().map(distance).reduce(f32::min).unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two bands, one component along band 0 (variance 4), residual variance 1; distances
    /// 0, 1, 2, 3 at shares 0, 0.5, 0.9, 1.
    fn two_band() -> Novelty {
        let json = r#"{"kind": "pca_mahalanobis", "input": "spectrum", "mean": [0.5, 0.5],
            "components": [[1.0, 0.0]], "variances": [4.0], "residual_variance": 1.0,
            "quantiles": {"p": [0.0, 0.5, 0.9, 1.0], "d": [0.0, 1.0, 2.0, 3.0]},
            "n_basis": 10, "n_quantiles": 10}"#;
        Novelty::calibrated(json, 2).expect("a valid calibration")
    }

    #[test]
    fn calibrated_score_is_the_mahalanobis_distance_through_the_quantiles() {
        let n = two_band();
        // Along the component: d = |x| / 2.
        assert!((n.score(&[2.5, 0.5]) - 0.5).abs() < 1e-6, "d = 1 is the median");
        // Off it: d = |r| / 1, so 1.5 off is halfway between d = 1 (0.5) and d = 2 (0.9).
        assert!((n.score(&[0.5, 2.0]) - 0.7).abs() < 1e-6);
        // Both: d = √(1² + 2²) = 2.236 → 0.9 + 0.1 · 0.236.
        assert!((n.score(&[2.5, 2.5]) - 0.9236).abs() < 1e-4);
        assert_eq!(n.score(&[0.5, 0.5]), 0.0);
        assert_eq!(n.score(&[9.0, 9.0]), 1.0, "beyond the last quantile");
        assert_eq!(n.score(&[f32::NAN, 0.5]), 1.0, "a broken spectrum is novel");
        assert!(n.is_calibrated());
    }

    #[test]
    fn equal_quantiles_take_the_upper_share() {
        assert_eq!(interpolate(1.0, &[0.0, 1.0, 1.0, 2.0], &[0.0, 0.4, 0.6, 1.0]), 0.4);
        assert_eq!(interpolate(1.5, &[0.0, 1.0, 1.0, 2.0], &[0.0, 0.4, 0.6, 1.0]), 0.8);
    }

    #[test]
    fn a_malformed_calibration_names_its_field() {
        let base = r#"{"kind": "pca_mahalanobis", "input": "spectrum", "mean": [0.5, 0.5],
            "components": [[1.0, 0.0]], "variances": [4.0], "residual_variance": 1.0,
            "quantiles": {"p": [0.0, 1.0], "d": [0.0, 3.0]}}"#;
        for (from, to, field) in [
            (r#""variances": [4.0]"#, r#""variances": [0.0]"#, "variances"),
            (r#""mean": [0.5, 0.5]"#, r#""mean": [0.5]"#, "mean"),
            (r#""residual_variance": 1.0"#, r#""residual_variance": -1.0"#, "residual_variance"),
            (r#""d": [0.0, 3.0]"#, r#""d": [3.0, 0.0]"#, "quantiles"),
            (r#""kind": "pca_mahalanobis""#, r#""kind": "knn""#, "kind"),
            (r#""quantiles""#, r#""q""#, "quantiles"),
        ] {
            let json = base.replace(from, to);
            let err = Novelty::calibrated(&json, 2).expect_err(&json);
            assert!(err.contains(field), "{err}");
        }
    }

    #[test]
    fn prototype_novelty_is_the_rms_distance_to_the_nearest() {
        let n = Novelty::Prototypes(vec![vec![0.2, 0.2], vec![0.6, 0.6]]);
        assert!((n.score(&[0.5, 0.7]) - 0.1).abs() < 1e-6);
        assert_eq!(Novelty::Prototypes(Vec::new()).score(&[0.5, 0.5]), 0.0);
        assert!(!n.is_calibrated());
    }
}
