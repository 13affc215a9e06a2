//! The online correction of the model's friction, per (class, condition).
//!
//! Each driven cell the model also saw gives one pair: x, the model's fused friction, and y,
//! the friction its contacts measured; the cell belongs to (class c, condition m) with
//! probability φ = p(c)·p(m) from its fused evidence. The correction is one linear model
//! over every key k = (c, m):
//!
//! y − x = Σ_k φ_k · (a_k + s_k · (x − X_REF)) + ε,
//!
//! a bias a_k and a scale s_k (the corrected friction of key k is (a_k − s_k X_REF) +
//! (1 + s_k) x), fitted jointly by ridge-regularised weighted least squares over the last
//! `MAX_PAIRS` pairs, each weighted e^(−age / `contact.correction-memory-s`). Fitting the
//! keys jointly, with soft memberships, is what makes it work with a model that confuses
//! classes: a cell half asphalt, half concrete teaches both, in proportion, and the fit
//! sorts out which bias belongs to which. The ridge pulls every bias and scale towards 0
//! (the model as it is), so a key with no pairs is left alone.
//!
//! The uncertainty is measured, not assumed. Per pair, its leave-one-out residual (what the
//! fit misses on a cell it did not learn from); per key, the φ-weighted mean of their
//! squares, speaking for the key in proportion to the pairs it dominates (φ ≥ 1/2) and
//! blended with one pseudo-pair of the model's raw mean squared error (a class the model
//! only ever half-confused with driven classes was never driven, and keeps the raw error).
//! A cell's variance is its keys' mixture variance: the φ-weighted mean of their variances
//! plus the spread of their corrections. One factor, set so that 2 std cover 95 % of the
//! pairs' leave-one-out residuals (the errors are heavy-tailed: a Gaussian reading of the
//! mean square covers too much), scales the data-driven parts, never the raw-error prior.
//! The cell's own model variance is not added: it assumes independent views, while the
//! residuals already hold what repeating views of one cell leave.

use std::collections::VecDeque;

/// Pairs kept: about 20 minutes of driving at two new cells a second.
pub const MAX_PAIRS: usize = 2048;
/// Keys a pair may share its weight between.
pub const MAX_PAIR_KEYS: usize = 8;
/// Friction the scale pivots about.
const X_REF: f64 = 0.6;
/// Ridge weight on each bias: a prior std of 0.3 against a residual std of 0.1.
const BIAS_RIDGE: f64 = 0.11;
/// Ridge weight on each scale (per unit of x − X_REF): a prior std of 0.5.
const SCALE_RIDGE: f64 = 0.04;
/// Pseudo-pairs of the model's raw error a key's residual variance is shrunk with.
const RESIDUAL_PRIOR_PAIRS: f64 = 1.0;
/// Pairs the variance calibration needs before it departs from 1.
const MIN_CALIBRATION_PAIRS: usize = 20;
/// The calibration factor on variances stays within this range.
const CALIBRATION_RANGE: (f64, f64) = (0.25, 4.0);
/// Words per pair in a snapshot: stamp, x, y, then (key, weight) × [`MAX_PAIR_KEYS`].
pub const PAIR_WORDS: usize = 3 + 2 * MAX_PAIR_KEYS;

/// One driven-and-seen cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pair {
    /// When it paired (ns).
    pub stamp_ns: u64,
    /// The model's fused friction.
    pub x: f32,
    /// The friction its contacts measured.
    pub y: f32,
    /// (key, probability) of the keys it belongs to; probabilities sum to 1.
    pub keys: [(u16, f32); MAX_PAIR_KEYS],
    /// Entries of `keys` in use.
    pub len: u8,
}

impl Pair {
    fn keys(&self) -> &[(u16, f32)] {
        &self.keys[..usize::from(self.len)]
    }
}

/// The fitted correction of one key, for tables.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyFit {
    /// Corrected friction = offset + scale × model friction.
    pub offset: f64,
    /// See [`Self::offset`].
    pub scale: f64,
    /// Std of what the corrected friction misses on a cell of this key.
    pub residual_std: f64,
    /// Weight of the pairs this key dominates (φ ≥ 1/2).
    pub cells: f64,
}

/// The pairs and the fit they give.
#[derive(Debug, Clone, PartialEq)]
pub struct PairBook {
    keys: usize,
    memory_s: f64,
    pairs: VecDeque<Pair>,
    /// Biases then scales, 2 × keys.
    theta: Vec<f64>,
    /// Per key: pair weight, weight of the pairs it dominates (φ ≥ 1/2), weighted sum of
    /// squared leave-one-out residuals, and the variance a cell of the key gets.
    key_weight: Vec<f64>,
    key_dominant: Vec<f64>,
    key_loo: Vec<f64>,
    key_var: Vec<f64>,
    /// Weighted mean squared raw model error (y − x)² of the pairs.
    raw_var: f64,
    /// Factor on the mixture variance that makes 2 std cover 95 % of the pairs.
    calibration: f64,
    /// Scratch: per pair, leave-one-out residual and its key-mixture variance.
    loo: Vec<(f64, f64)>,
    solver: Solver,
}

/// The normal equations and their solution's scratch, sized once so a refit does not
/// allocate. Not state: two books with the same pairs are equal whatever it holds.
#[derive(Debug, Clone)]
struct Solver {
    dim: usize,
    /// A = ridge + Σ w φ φᵀ, then its Cholesky factor in place of `l`.
    a: Vec<f64>,
    /// b = Σ w φ r.
    b: Vec<f64>,
    l: Vec<f64>,
    inverse: Vec<f64>,
    col: Vec<f64>,
}

impl PartialEq for Solver {
    fn eq(&self, other: &Self) -> bool {
        self.dim == other.dim
    }
}

impl Solver {
    fn new(dim: usize) -> Solver {
        Solver {
            dim,
            a: vec![0.0; dim * dim],
            b: vec![0.0; dim],
            l: vec![0.0; dim * dim],
            inverse: vec![0.0; dim * dim],
            col: vec![0.0; dim],
        }
    }

    /// Inverts `a` (symmetric positive definite, Cholesky) into `inverse`; false if it is
    /// not positive definite.
    fn invert(&mut self) -> bool {
        let (dim, a, l) = (self.dim, &self.a, &mut self.l);
        for i in 0..dim {
            for j in 0..=i {
                let sum: f64 = a[i * dim + j] - (0..j).map(|k| l[i * dim + k] * l[j * dim + k]).sum::<f64>();
                if i == j {
                    if sum.is_nan() || sum <= 0.0 {
                        return false;
                    }
                    l[i * dim + i] = sum.sqrt();
                } else {
                    l[i * dim + j] = sum / l[j * dim + j];
                }
            }
        }
        // Solve L Lᵀ X = I column by column.
        let (col, inv) = (&mut self.col, &mut self.inverse);
        for c in 0..dim {
            for i in 0..dim {
                let e = if i == c { 1.0 } else { 0.0 };
                col[i] = (e - (0..i).map(|k| l[i * dim + k] * col[k]).sum::<f64>()) / l[i * dim + i];
            }
            for i in (0..dim).rev() {
                col[i] = (col[i] - (i + 1..dim).map(|k| l[k * dim + i] * col[k]).sum::<f64>()) / l[i * dim + i];
            }
            for i in 0..dim {
                inv[i * dim + c] = col[i];
            }
        }
        true
    }
}

impl PairBook {
    /// An empty book for `keys` keys whose pairs fade with `memory_s`.
    pub fn new(keys: usize, memory_s: f64) -> PairBook {
        PairBook {
            keys,
            memory_s,
            pairs: VecDeque::with_capacity(MAX_PAIRS),
            theta: vec![0.0; 2 * keys],
            key_weight: vec![0.0; keys],
            key_dominant: vec![0.0; keys],
            key_loo: vec![0.0; keys],
            key_var: vec![0.0; keys],
            raw_var: 0.0,
            calibration: 1.0,
            loo: Vec::with_capacity(MAX_PAIRS),
            solver: Solver::new(2 * keys),
        }
    }

    /// Adds a pair; the fit changes at the next [`Self::refit`].
    pub fn push(&mut self, pair: Pair) {
        if self.pairs.len() == MAX_PAIRS {
            self.pairs.pop_front();
        }
        self.pairs.push_back(pair);
    }

    fn weight(&self, pair: &Pair, now_ns: u64) -> f64 {
        (-(now_ns.saturating_sub(pair.stamp_ns) as f64 * 1e-9) / self.memory_s).exp()
    }

    /// Feature (index, value) pairs of a cell of model friction `x` with key weights `keys`.
    fn features(keys: &[(u16, f32)], x: f64, key_count: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        keys.iter().flat_map(move |&(k, w)| {
            let (k, w) = (usize::from(k), f64::from(w));
            [(k, w), (key_count + k, w * (x - X_REF))]
        })
    }

    /// Refits from the pairs, weighting them at `now_ns`.
    pub fn refit(&mut self, now_ns: u64) {
        let (n, dim) = (self.keys, 2 * self.keys);
        let mut solver = std::mem::replace(&mut self.solver, Solver::new(0));
        let (a, b) = (&mut solver.a, &mut solver.b);
        a.fill(0.0);
        b.fill(0.0);
        for i in 0..n {
            a[i * dim + i] = BIAS_RIDGE;
            a[(n + i) * dim + n + i] = SCALE_RIDGE;
        }
        let (mut sw, mut raw) = (0.0, 0.0);
        for pair in &self.pairs {
            let w = self.weight(pair, now_ns);
            let (x, r) = (f64::from(pair.x), f64::from(pair.y - pair.x));
            for (i, fi) in Self::features(pair.keys(), x, n) {
                b[i] += w * fi * r;
                for (j, fj) in Self::features(pair.keys(), x, n) {
                    a[i * dim + j] += w * fi * fj;
                }
            }
            sw += w;
            raw += w * r * r;
        }
        if !solver.invert() {
            self.solver = solver;
            return;
        }
        let inverse = &solver.inverse;
        for (i, t) in self.theta.iter_mut().enumerate() {
            *t = (0..dim).map(|j| inverse[i * dim + j] * solver.b[j]).sum();
        }
        self.raw_var = if sw > 0.0 { raw / sw } else { 0.0 };
        self.key_weight.fill(0.0);
        self.key_dominant.fill(0.0);
        self.key_loo.fill(0.0);
        self.loo.clear();
        for pair in &self.pairs {
            let w = self.weight(pair, now_ns);
            let x = f64::from(pair.x);
            let fitted = self.residual(pair.keys(), x);
            let mut leverage = 0.0;
            for (i, fi) in Self::features(pair.keys(), x, n) {
                for (j, fj) in Self::features(pair.keys(), x, n) {
                    leverage += fi * inverse[i * dim + j] * fj;
                }
            }
            let loo = (f64::from(pair.y - pair.x) - fitted) / (1.0 - (w * leverage).min(0.95));
            self.loo.push((loo, 0.0));
            for &(k, phi) in pair.keys() {
                let weight = w * f64::from(phi);
                self.key_weight[usize::from(k)] += weight;
                self.key_loo[usize::from(k)] += weight * loo * loo;
                if phi >= 0.5 {
                    self.key_dominant[usize::from(k)] += w;
                }
            }
        }
        self.solver = solver;
        self.set_key_vars(1.0);
        self.calibrate();
        self.set_key_vars(self.calibration);
    }

    /// Each key's variance: its pairs' mean squared leave-one-out residual times
    /// `calibration`, speaking for it in proportion to the pairs it dominates, blended with
    /// the model's raw error (a class the model only ever half-confused with driven ones was
    /// never driven, and its cells keep the raw error, uncalibrated, as their variance).
    fn set_key_vars(&mut self, calibration: f64) {
        let prior = self.raw_var.max(1e-6);
        for k in 0..self.keys {
            let mse = calibration * self.key_loo[k] / self.key_weight[k].max(1e-12);
            let own = self.key_dominant[k];
            self.key_var[k] = (own * mse + RESIDUAL_PRIOR_PAIRS * prior) / (own + RESIDUAL_PRIOR_PAIRS);
        }
    }

    /// Sets [`Self::calibration`] from the pairs' leave-one-out residuals: the factor on
    /// the mixture variance that puts the pairs' 95th-percentile normalised residual at 2.
    fn calibrate(&mut self) {
        self.calibration = 1.0;
        if self.loo.len() < MIN_CALIBRATION_PAIRS {
            return;
        }
        for i in 0..self.loo.len() {
            let pair = &self.pairs[i];
            let (own, spread) = self.mixture_var(pair.keys(), f64::from(pair.x));
            self.loo[i].1 = self.loo[i].0.abs() / (own + spread).max(1e-12).sqrt();
        }
        self.loo.sort_by(|a, b| a.1.total_cmp(&b.1));
        let q95 = self.loo[(self.loo.len() * 95 / 100).min(self.loo.len() - 1)].1;
        if q95 > 0.0 {
            self.calibration = (q95 / 2.0).powi(2).clamp(CALIBRATION_RANGE.0, CALIBRATION_RANGE.1);
        }
    }

    /// The variance of the key mixture `keys` at model friction `x`: (the φ-weighted mean
    /// of the keys' own, how far the keys' corrections disagree).
    fn mixture_var(&self, keys: &[(u16, f32)], x: f64) -> (f64, f64) {
        let mean = self.residual(keys, x);
        keys.iter().fold((0.0, 0.0), |(own, spread), &(k, w)| {
            let k = usize::from(k);
            let key_mean = self.theta[k] + self.theta[self.keys + k] * (x - X_REF);
            (own + f64::from(w) * self.key_var[k], spread + f64::from(w) * (key_mean - mean).powi(2))
        })
    }

    /// The fitted y − x of a cell with key weights `keys` and model friction `x`.
    fn residual(&self, keys: &[(u16, f32)], x: f64) -> f64 {
        Self::features(keys, x, self.keys).map(|(i, f)| self.theta[i] * f).sum()
    }

    /// Corrected friction and its variance for a cell with key weights `keys` (summing to
    /// 1) and model friction `x`; `None` before any pair.
    pub fn predict(&self, keys: &[(u16, f32)], x: f64) -> Option<(f64, f64)> {
        if self.pairs.is_empty() {
            return None;
        }
        let mean = x + self.residual(keys, x);
        let (own, spread) = self.mixture_var(keys, x);
        Some((mean, own + self.calibration * spread))
    }

    /// The weight of the pairs key `k` dominates (φ ≥ 1/2): the driven cells it is about.
    pub fn key_cells(&self, k: usize) -> f64 {
        self.key_dominant.get(k).copied().unwrap_or(0.0)
    }

    /// Key `k`'s correction as offset and scale on the model friction.
    pub fn key_fit(&self, k: usize) -> KeyFit {
        let (bias, slope) = (self.theta[k], self.theta[self.keys + k]);
        KeyFit {
            offset: bias - slope * X_REF,
            scale: 1.0 + slope,
            residual_std: self.key_var[k].sqrt(),
            cells: self.key_dominant[k],
        }
    }

    /// The pairs as snapshot words, oldest first ([`PAIR_WORDS`] each).
    pub fn to_words(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.pairs.len() * PAIR_WORDS);
        for p in &self.pairs {
            out.extend([p.stamp_ns as f64, f64::from(p.x), f64::from(p.y)]);
            for i in 0..MAX_PAIR_KEYS {
                let (k, w) = p.keys.get(i).filter(|_| i < usize::from(p.len)).copied().unwrap_or((0, 0.0));
                out.extend([f64::from(k), f64::from(w)]);
            }
        }
        out
    }

    /// Replaces the pairs with snapshot words and refits; false (book unchanged) if a word
    /// is out of range or names a key this book does not have.
    pub fn restore_words(&mut self, words: &[f64]) -> bool {
        if !words.len().is_multiple_of(PAIR_WORDS) || words.len() / PAIR_WORDS > MAX_PAIRS {
            return false;
        }
        let mut pairs = VecDeque::with_capacity(MAX_PAIRS);
        for w in words.chunks_exact(PAIR_WORDS) {
            let finite = w.iter().all(|v| v.is_finite());
            let ranges = w[0] >= 0.0 && (0.0..=2.0).contains(&w[1]) && (0.0..=2.0).contains(&w[2]);
            if !finite || !ranges {
                return false;
            }
            let mut pair =
                Pair { stamp_ns: w[0] as u64, x: w[1] as f32, y: w[2] as f32, keys: [(0, 0.0); MAX_PAIR_KEYS], len: 0 };
            for kw in w[3..].chunks_exact(2).filter(|kw| kw[1] > 0.0) {
                if kw[0] < 0.0 || kw[0] >= self.keys as f64 || kw[1] > 1.0 {
                    return false;
                }
                pair.keys[usize::from(pair.len)] = (kw[0] as u16, kw[1] as f32);
                pair.len += 1;
            }
            pairs.push_back(pair);
        }
        let newest = pairs.iter().map(|p| p.stamp_ns).max().unwrap_or(0);
        self.pairs = pairs;
        self.refit(newest);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::Rng;

    fn pair(stamp_ns: u64, x: f64, y: f64, keys: &[(u16, f32)]) -> Pair {
        let mut p = Pair { stamp_ns, x: x as f32, y: y as f32, keys: [(0, 0.0); MAX_PAIR_KEYS], len: 0 };
        for (i, k) in keys.iter().enumerate() {
            p.keys[i] = *k;
        }
        p.len = keys.len() as u8;
        p
    }

    /// A model that confuses two classes: asphalt (truth 0.80) and sand (0.55). It reads
    /// asphalt as 0.62 and sand as 0.50, with heavy-tailed cell errors (Student-t, 0.03),
    /// and its class evidence is right only 85 % of the time. Returns (x, truth, keys).
    fn confused_cell(rng: &mut Rng) -> (f64, f64, [(u16, f32); 2]) {
        let asphalt = rng.uniform() < 0.5;
        let (truth, read) = if asphalt { (0.80, 0.62) } else { (0.55, 0.50) };
        let right = rng.uniform() < 0.85;
        let p_asphalt = if asphalt == right { 0.8 } else { 0.2 };
        let x = read + 0.03 * rng.student3();
        (x, truth + 0.01 * rng.normal(), [(0, p_asphalt as f32), (1, 1.0 - p_asphalt as f32)])
    }

    #[test]
    fn a_confused_biased_model_is_corrected_and_its_intervals_hold() {
        let mut rng = Rng(7);
        let mut book = PairBook::new(2, 600.0);
        for i in 0..300 {
            let (x, y, keys) = confused_cell(&mut rng);
            book.push(pair(i * 10_000_000, x, y, &keys));
        }
        book.refit(3_000_000_000);
        let (mut covered, mut before, mut after, n) = (0, 0.0, 0.0, 4000);
        for _ in 0..n {
            let (x, y, keys) = confused_cell(&mut rng);
            let (mean, var) = book.predict(&keys, x).unwrap();
            covered += usize::from((mean - y).abs() <= 2.0 * var.sqrt());
            before += (x - y).abs();
            after += (mean - y).abs();
        }
        let coverage = covered as f64 / n as f64;
        assert!((0.90..=0.98).contains(&coverage), "±2σ coverage {coverage}");
        assert!(after < 0.6 * before, "MAE {:.3} → {:.3}", before / n as f64, after / n as f64);
        // The fit attributes the biases to the right classes.
        let (asphalt, sand) = (book.key_fit(0), book.key_fit(1));
        let at = |f: KeyFit, x: f64| f.offset + f.scale * x;
        assert!((at(asphalt, 0.62) - 0.80).abs() < 0.05, "{asphalt:?}");
        assert!((at(sand, 0.50) - 0.55).abs() < 0.05, "{sand:?}");
    }

    #[test]
    fn a_key_never_paired_is_left_alone_and_old_pairs_fade() {
        let mut book = PairBook::new(3, 10.0);
        assert_eq!(book.predict(&[(2, 1.0)], 0.5), None);
        for i in 0..50 {
            book.push(pair(i, 0.5, 0.7, &[(0, 1.0)]));
        }
        book.refit(50);
        let (mean, var) = book.predict(&[(2, 1.0)], 0.5).unwrap();
        assert_eq!(mean, 0.5, "key 2 was never driven: no correction");
        assert!((var - 0.04).abs() < 0.005, "…but the model's raw error (0.2²) as its variance: {var}");
        assert!((book.predict(&[(0, 1.0)], 0.5).unwrap().0 - 0.7).abs() < 0.01);
        // 100 s later (10 memories) the new surface's pairs dominate.
        for i in 0..20 {
            book.push(pair(100_000_000_000 + i, 0.5, 0.4, &[(0, 1.0)]));
        }
        book.refit(100_000_000_020);
        let (mean, _) = book.predict(&[(0, 1.0)], 0.5).unwrap();
        assert!((mean - 0.4).abs() < 0.02, "{mean}");
    }

    #[test]
    fn pairs_round_trip_and_bad_words_are_refused() {
        let mut book = PairBook::new(2, 600.0);
        for i in 0..10 {
            book.push(pair(i, 0.5, 0.6 + 0.01 * i as f64, &[(0, 0.75), (1, 0.25)]));
        }
        book.refit(9);
        let words = book.to_words();
        let mut back = PairBook::new(2, 600.0);
        assert!(back.restore_words(&words));
        assert_eq!(back, book);
        let mut bad = words.clone();
        bad[4] = 7.0;
        assert!(!back.restore_words(&bad), "a key this book does not have");
        assert!(!back.restore_words(&[f64::NAN; PAIR_WORDS]));
    }

    #[test]
    fn cholesky_inverts() {
        let mut solver = Solver::new(2);
        solver.a.copy_from_slice(&[4.0, 2.0, 2.0, 3.0]);
        assert!(solver.invert());
        let (a, inv) = (&solver.a, &solver.inverse);
        let eye = [a[0] * inv[0] + a[1] * inv[2], a[0] * inv[1] + a[1] * inv[3]];
        assert!((eye[0] - 1.0).abs() < 1e-12 && eye[1].abs() < 1e-12);
        let mut singular = Solver::new(1);
        assert!(!singular.invert());
    }
}
