//! A patch's appearance as the friction learner reads it: the model's embedding projected
//! to a few dimensions, then standardised.
//!
//! The model's embedding (64 wide for model v3, 160 pooled trunk features for model v2) is
//! projected by a fixed random Gaussian matrix to `K` dimensions (Johnson–Lindenstrauss:
//! distances survive, the learner's cost and every cell's stored appearance shrink by
//! D / K), the same matrix in every run (a fixed seed), so a snapshot's appearances stay
//! valid. The projected values are standardised per dimension by their mean and std over
//! the first views the map fuses (`learner.warmup-views`); then the statistics are frozen,
//! so a pair's features never change after it was learned, and kept in the snapshot.

/// Seed of the projection (any fixed value; changing it invalidates snapshots' appearances).
const PROJECTION_SEED: u64 = 0x7e44_a5ec_f00d_2027;
/// Widest projected appearance (`learner.dim` is at most this).
pub const MAX_DIM: usize = 64;
/// A dimension whose std over the warm-up is below this carried no information then and
/// is left out (scaled by 0).
const MIN_STD: f64 = 1e-6;

/// The projection from the model's embedding and the standardisation of its output.
#[derive(Debug, Clone, PartialEq)]
pub struct Appearance {
    input: usize,
    output: usize,
    /// Row-major `output × input`, or empty when the embedding is used as it is.
    projection: Vec<f32>,
    warmup: u64,
    /// Welford sums over the warm-up: count, mean, M2 per dimension.
    count: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
    /// Per dimension (mean, 1 / std) once frozen.
    frozen: Option<Vec<(f32, f32)>>,
}

impl Appearance {
    /// Projects embeddings of width `input` to at most `dim` (≤ [`MAX_DIM`]) dimensions
    /// (as they are when `input` ≤ `dim`), standardised after `warmup` views.
    pub fn new(input: usize, dim: usize, warmup: u64) -> Appearance {
        let output = input.min(dim).min(MAX_DIM);
        let projection = if input <= output {
            Vec::new()
        } else {
            let mut rng = Seeded(PROJECTION_SEED);
            let scale = 1.0 / (output as f64).sqrt();
            (0..output * input).map(|_| (rng.normal() * scale) as f32).collect()
        };
        Appearance {
            input,
            output,
            projection,
            warmup,
            count: 0,
            mean: vec![0.0; output],
            m2: vec![0.0; output],
            frozen: None,
        }
    }

    /// Width of the model's embedding.
    pub fn input(&self) -> usize {
        self.input
    }

    /// Width of a projected appearance.
    pub fn dim(&self) -> usize {
        self.output
    }

    /// True once the standardisation is frozen and features can be made.
    pub fn is_ready(&self) -> bool {
        self.frozen.is_some()
    }

    /// Projects `embedding` into `out` (`dim` values) and, during the warm-up, counts it in
    /// the statistics. False (and `out` untouched) when the width or a value is wrong.
    pub fn project(&mut self, embedding: &[f32], out: &mut [f32]) -> bool {
        if embedding.len() != self.input || out.len() != self.output || !embedding.iter().all(|v| v.is_finite()) {
            return false;
        }
        if self.projection.is_empty() {
            out.copy_from_slice(embedding);
        } else {
            for (o, row) in out.iter_mut().zip(self.projection.chunks_exact(self.input)) {
                *o = dot(row, embedding);
            }
        }
        if self.frozen.is_none() {
            self.count += 1;
            let n = self.count as f64;
            for ((m, m2), &v) in self.mean.iter_mut().zip(&mut self.m2).zip(out.iter()) {
                let d = f64::from(v) - *m;
                *m += d / n;
                *m2 += d * (f64::from(v) - *m);
            }
            if self.count >= self.warmup {
                self.freeze();
            }
        }
        true
    }

    fn freeze(&mut self) {
        let n = self.count.max(2) as f64;
        self.frozen = Some(
            self.mean
                .iter()
                .zip(&self.m2)
                .map(|(&m, &m2)| {
                    let std = (m2 / (n - 1.0)).sqrt();
                    (m as f32, if std > MIN_STD { (1.0 / std) as f32 } else { 0.0 })
                })
                .collect(),
        );
    }

    /// The standardised features of projected appearance `z` into `out`; false before the
    /// statistics are frozen.
    pub fn standardise(&self, z: &[f32], out: &mut [f32]) -> bool {
        let Some(stats) = &self.frozen else { return false };
        for ((o, &v), &(m, inv_std)) in out.iter_mut().zip(z).zip(stats) {
            *o = (v - m) * inv_std;
        }
        true
    }

    /// Snapshot words: input, output, warm-up count, then (mean, 1 / std) per dimension
    /// once frozen (nothing more before: the warm-up restarts).
    pub fn to_words(&self) -> Vec<f64> {
        let mut out = vec![self.input as f64, self.output as f64];
        match &self.frozen {
            Some(stats) => {
                out.push(self.count as f64);
                out.extend(stats.iter().flat_map(|&(m, s)| [f64::from(m), f64::from(s)]));
            }
            None => out.push(0.0),
        }
        out
    }

    /// Restores [`Self::to_words`] output of the same shape; false (unchanged) otherwise.
    pub fn restore_words(&mut self, words: &[f64]) -> bool {
        let [input, output, count, rest @ ..] = words else { return false };
        if *input != self.input as f64 || *output != self.output as f64 || !(count.is_finite() && *count >= 0.0) {
            return false;
        }
        if *count == 0.0 {
            return rest.is_empty();
        }
        if rest.len() != 2 * self.output || !rest.iter().all(|v| v.is_finite()) || rest.chunks(2).any(|c| c[1] < 0.0) {
            return false;
        }
        self.count = *count as u64;
        self.frozen = Some(rest.chunks(2).map(|c| (c[0] as f32, c[1] as f32)).collect());
        true
    }
}

/// SplitMix64 from a fixed seed: the projection's numbers.
struct Seeded(u64);

impl Seeded {
    /// Uniform in (0, 1).
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (((z ^ (z >> 31)) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// A standard normal (Box-Muller).
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// `a · b` over eight running sums, so the compiler vectorises it (one sum in order would
/// keep it scalar: float addition is not associative).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for ((l, x), y) in lanes.iter_mut().zip(x).zip(y) {
            *l += x * y;
        }
    }
    lanes.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_are_standardised_after_the_warmup_and_frozen() {
        let mut a = Appearance::new(3, 8, 4);
        let mut z = [0.0; 3];
        for v in [[1.0, 10.0, 0.0], [3.0, 10.0, 0.0], [1.0, 12.0, 0.0]] {
            assert!(a.project(&v, &mut z));
            assert!(!a.is_ready());
        }
        assert!(a.project(&[3.0, 12.0, 0.0], &mut z));
        assert!(a.is_ready());
        let mut f = [0.0; 3];
        assert!(a.standardise(&[2.0, 11.0, 0.0], &mut f));
        assert_eq!(f, [0.0, 0.0, 0.0]);
        assert!(a.standardise(&[3.0, 12.0, 1e-6], &mut f));
        let unit = (1.0f32 / (4.0 / 3.0f32)).sqrt(); // std of {1, 3, 1, 3} is sqrt(4/3)
                                                     // The third dimension never varied in the warm-up: it is left out.
        assert!((f[0] - unit).abs() < 1e-5 && (f[1] - unit).abs() < 1e-5 && f[2] == 0.0, "{f:?}");
        // Frozen: later views change nothing.
        assert!(a.project(&[100.0, 100.0, 100.0], &mut z));
        assert!(a.standardise(&[2.0, 11.0, 0.0], &mut f) && f == [0.0, 0.0, 0.0]);
        let mut back = Appearance::new(3, 8, 4);
        assert!(back.restore_words(&a.to_words()));
        assert_eq!(back, Appearance { count: a.count, mean: vec![0.0; 3], m2: vec![0.0; 3], ..a.clone() });
        assert!(!back.restore_words(&[3.0, 4.0, 1.0]), "another shape");
    }

    #[test]
    fn a_wide_embedding_is_projected_keeping_distances_and_bad_input_is_refused() {
        let mut a = Appearance::new(160, 32, 1_000);
        let (mut x, mut y) = ([0.0; 32], [0.0; 32]);
        let e1: Vec<f32> = (0..160).map(|i| (i as f32 * 0.37).sin()).collect();
        let e2: Vec<f32> = (0..160).map(|i| (i as f32 * 0.11).cos()).collect();
        assert!(a.project(&e1, &mut x) && a.project(&e2, &mut y));
        let d_in: f32 = e1.iter().zip(&e2).map(|(a, b)| (a - b).powi(2)).sum();
        let d_out: f32 = x.iter().zip(&y).map(|(a, b)| (a - b).powi(2)).sum();
        assert!((d_out / d_in - 1.0).abs() < 0.5, "distance ratio {}", d_out / d_in);
        assert!(!a.project(&e1[..159], &mut x), "wrong width");
        let mut nan = e1.clone();
        nan[3] = f32::NAN;
        assert!(!a.project(&nan, &mut x), "NaN");
        assert_eq!(a.count, 2);
    }
}
