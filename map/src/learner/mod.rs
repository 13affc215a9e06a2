//! Friction learned online from the wheels, by appearance (`docs/perception.md`, section
//! "The online friction learner").
//!
//! Every driven cell the model also saw teaches one pair: its appearance (the model's
//! embedding, fused over the cell's views, projected and standardised, [`features`]), its
//! condition probabilities and the friction its contacts measured y. A cell the camera saw
//! is predicted from its `learner.neighbours` nearest pairs (by appearance, a condition
//! change counting as half the typical distance of two views), each worth the evidence
//! e = ω exp(−d² / 2ℓ²) of its distance d and its weight ω (none beyond 2.5 ℓ). The cell's friction has the prior
//! N(x, τ²) centred on the model's friction x (τ = `learner.prior-std`); its neighbours
//! are W = Σe observations of it with mean ŷ and noise σ² (`learner.noise-std`), so the
//! posterior is
//!
//! ```text
//! mean = (x / τ² + W ŷ / σ²) / (1 / τ² + W / σ²)
//! var  = c · (1 / (1 / τ² + W / σ²) + σ² + s²)
//! ```
//!
//! with s² the neighbours' weighted spread and c the calibration. A cell far from every
//! pair (a surface never driven) keeps the model's friction and the prior's variance; one
//! among many pairs of its look gets their friction, to their noise.
//!
//! The learner predicts friction itself, not the model's error: a residual carries the
//! model's cell-to-cell noise into the prediction (measured on the demo's final map: 0.040
//! against 0.021 seen-only MAE). It replaced two fits measured on the same map: a Bayesian
//! linear regression on the appearance (0.080, and confident about surfaces never driven:
//! it extrapolates along every direction the pairs' noisy views span) and a Gaussian process
//! on inducing appearances (0.044 exact, 0.061 online: one kernel cannot be narrow enough to
//! keep surfaces apart and wide enough to be sure where the nearest pair is a view away).
//!
//! - **Forgetting:** every pair's weight falls by e every `learner.memory-s`; a condition
//!   shift the map confirms in a cell keeps only `learner.shift-keep` of that cell's pairs.
//! - **Robust:** before a pair is learned, the learner predicts it (a held-out prediction,
//!   the fit's honest error); its weight is the Student-t (ν = `learner.robust-nu`) weight
//!   of that standardised residual, so a wheel that lies by 10 std counts a twentieth.
//! - **Calibrated:** the held-out residuals set one factor on the predicted variance, so
//!   that their 80 % quantile is where a normal error's would be (robust to a fifth of
//!   outliers; a 95 % rule would let one wild pair in twenty inflate every variance); it
//!   only widens, never narrows the prior.
//! - **Bounded:** at most `learner.max-pairs` pairs in a ring; learning a pair costs one
//!   prediction, a prediction one pass over the pairs' features (P × 35 values in blocks
//!   of 32 pairs, stored by feature within a block so the pass vectorises across pairs,
//!   AVX-512 or AVX2 where the CPU has it; a block is left after 8, 16, ... features once
//!   they put every one of its pairs beyond the nearest so far).

pub mod features;
pub mod posterior;

use std::collections::VecDeque;

use terraspec_core::config::raw::RawLearner;
use terraspec_ipc::MAX_CONDITIONS;

use features::{Appearance, MAX_DIM};

/// Held-out residuals remembered for the calibration and the report.
const HOLDOUT_LEN: usize = 256;
/// Held-out residuals the calibration needs before it departs from 1.
const MIN_CALIBRATION: usize = 20;
/// The calibration matches this quantile of the held-out squared standardised residuals
/// to the χ²(1) distribution's: a fifth of the pairs can be outliers (a wheel on a kerb, a
/// lie) without inflating every variance, as a 95 % quantile would be by one in twenty.
const CALIBRATION_QUANTILE: f64 = 0.8;
/// The 80 % quantile of χ²(1).
const CHI2_1_QUANTILE: f64 = 1.642_4;
/// The calibration factor on variances stays within this range: it only widens, since
/// held-out errors on the surfaces driven say nothing of the prior's width on surfaces never
/// driven (a fit tighter than it claims keeps the variance it claims).
const CALIBRATION_RANGE: (f64, f64) = (1.0, 16.0);
/// Smallest weight the robust rule gives a pair.
const MIN_ROBUST_WEIGHT: f64 = 0.02;
/// Words of a pair in a snapshot before its conditions and appearance.
const PAIR_HEAD_WORDS: usize = 6;
/// Most neighbours a prediction reads (`learner.neighbours` is at most this).
pub const MAX_NEIGHBOURS: usize = 16;
/// A pair farther than this many ℓ is no evidence at all (e^(−3.1) would still be some:
/// σ² is small against τ², so a few far pairs of other surfaces would add up to the prior).
const CUTOFF_LENGTHS: f64 = 2.5;

/// The learner's settings (`[learner]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearnerParams {
    /// Dimensions the embedding is projected to.
    pub dim: usize,
    /// Pairs a prediction reads (its nearest).
    pub neighbours: usize,
    /// Distance at which a pair's evidence falls by e^(−1/2), in units of the typical
    /// distance of two standardised views.
    pub lengthscale: f64,
    /// Views whose appearance sets the standardisation.
    pub warmup_views: u64,
    /// e-folding time of a pair's weight (s).
    pub memory_s: f64,
    /// Std of a prediction with no pair (the prior's).
    pub prior_std: f64,
    /// Std of a cell's friction about its look-alikes' (measurement and cell to cell).
    pub noise_std: f64,
    /// Degrees of freedom of the robust (Student-t) weights.
    pub robust_nu: f64,
    /// Share of a cell's pairs kept when the map confirms a condition shift in it.
    pub shift_keep: f64,
    /// Pairs kept at most.
    pub max_pairs: usize,
}

impl LearnerParams {
    /// From the `[learner]` section.
    pub fn new(raw: &RawLearner) -> LearnerParams {
        LearnerParams {
            dim: raw.dim as usize,
            neighbours: (raw.neighbours as usize).clamp(1, MAX_NEIGHBOURS),
            lengthscale: raw.lengthscale,
            warmup_views: raw.warmup_views,
            memory_s: raw.memory_s,
            prior_std: raw.prior_std,
            noise_std: raw.noise_std,
            robust_nu: raw.robust_nu,
            shift_keep: raw.shift_keep,
            max_pairs: raw.max_pairs as usize,
        }
    }
}

/// What the learner holds, for stats and tables.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LearnerReport {
    /// Pairs held.
    pub pairs: u32,
    /// Their summed current weight (forgetting and robust weights applied).
    pub effective_pairs: f32,
    /// Mean |error| of the held-out predictions of the last pairs (before each was
    /// learned); NaN before any.
    pub holdout_mae: f32,
    /// Share of them within 2 predicted std (after calibration); NaN before any.
    pub holdout_coverage_2sigma: f32,
    /// Factor on the predicted variance.
    pub calibration: f32,
    /// Pairs learned since start (also those forgotten since).
    pub learned: u64,
}

/// One driven-and-seen cell.
#[derive(Debug, Clone, PartialEq)]
struct LearnedPair {
    stamp_ns: u64,
    cell: (i64, i64),
    /// The friction its contacts measured.
    measured: f32,
    /// Weight at `stamp_ns` (robust weight times what shifts kept).
    weight: f64,
    /// Its features are in the slab (false while the appearance warms up).
    inserted: bool,
    conditions: [f32; MAX_CONDITIONS],
    /// Projected appearance.
    z: Box<[f32]>,
}

/// What a cell's nearest pairs say of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Evidence {
    /// Summed evidence W.
    weight: f64,
    /// Their weighted mean friction ŷ.
    mean: f64,
    /// Their weighted spread s².
    spread: f64,
    /// The block of the nearest pair (where a search for a similar cell starts).
    block: usize,
}

impl Evidence {
    /// The block of the slab holding the nearest pair.
    pub(crate) fn block(&self) -> usize {
        self.block
    }
}

/// The online appearance → friction learner of one map.
#[derive(Debug, Clone, PartialEq)]
pub struct FrictionLearner {
    params: LearnerParams,
    conditions: usize,
    appearance: Appearance,
    /// Features per pair: standardised appearance, scaled conditions.
    width: usize,
    /// The pairs' features in blocks of [`BLOCK`] pairs, by feature within a block: feature
    /// f of pair j at `((j / BLOCK) * width + f) * BLOCK + j % BLOCK`, so one feature of a
    /// block's pairs is contiguous (a distance pass vectorises across pairs) and a block is
    /// one contiguous run (the pass streams it). A slot without an inserted pair has +∞ as
    /// its first feature: it is never near.
    columns: Vec<f32>,
    pairs: Vec<LearnedPair>,
    /// Pairs inserted.
    inserted: usize,
    /// Where the next pair goes once `pairs` is full (the oldest).
    next: usize,
    /// 1 / (2 ℓ²).
    inv_two_ell2: f64,
    /// (`CUTOFF_LENGTHS` ℓ)².
    cutoff2: f32,
    /// Conditions enter the distance multiplied by this: a full condition change adds half
    /// the typical squared distance of two views.
    condition_scale: f32,
    /// Weights are read at this stamp (the last refresh or pair).
    now_ns: u64,
    /// Scratch of the calibration: the held-out squared residuals.
    quantile_scratch: Vec<f64>,
    /// (standardised residual², |residual|) of the last held-out predictions.
    holdout: VecDeque<(f64, f64)>,
    calibration: f64,
    learned: u64,
}

impl FrictionLearner {
    /// A learner for embeddings of width `embedding` and a model of `conditions`
    /// conditions (0 without a condition head); `None` for a model without an embedding.
    pub fn new(params: LearnerParams, embedding: usize, conditions: usize) -> Option<FrictionLearner> {
        if embedding == 0 || params.dim == 0 {
            return None;
        }
        let appearance = Appearance::new(embedding, params.dim, params.warmup_views);
        let conditions = conditions.min(MAX_CONDITIONS);
        let k = appearance.dim();
        let width = k + conditions;
        // Two standardised views are √(2K) apart on average.
        let ell2 = params.lengthscale.powi(2) * 2.0 * k as f64;
        Some(FrictionLearner {
            params,
            conditions,
            appearance,
            width,
            columns: absent_columns(params.max_pairs, width),
            pairs: Vec::with_capacity(params.max_pairs),
            inserted: 0,
            next: 0,
            inv_two_ell2: 0.5 / ell2,
            cutoff2: (CUTOFF_LENGTHS * CUTOFF_LENGTHS * ell2) as f32,
            condition_scale: (k as f32 / 2.0).sqrt(),
            now_ns: 0,
            quantile_scratch: Vec::with_capacity(HOLDOUT_LEN),
            holdout: VecDeque::with_capacity(HOLDOUT_LEN),
            calibration: 1.0,
            learned: 0,
        })
    }

    /// An empty learner of the same settings and shape (a map started afresh).
    pub fn cleared(&self) -> FrictionLearner {
        FrictionLearner::new(self.params, self.appearance.input(), self.conditions).expect("the same shape")
    }

    /// Width of a projected appearance (what a cell stores).
    pub fn appearance_dim(&self) -> usize {
        self.appearance.dim()
    }

    /// Projects one view's `embedding` into `out` ([`Self::appearance_dim`] values),
    /// counting it in the warm-up; false for an embedding of the wrong width or with a
    /// non-finite value.
    pub fn project(&mut self, embedding: &[f32], out: &mut [f32]) -> bool {
        let was_ready = self.appearance.is_ready();
        let ok = self.appearance.project(embedding, out);
        if !was_ready && self.appearance.is_ready() {
            self.insert_waiting();
        }
        ok
    }

    /// The features of appearance `z` and condition probabilities `conditions` into `out`
    /// (`width` values); false before the appearance is standardised.
    fn features(&self, z: &[f32], conditions: &[f32], out: &mut [f32]) -> bool {
        let k = self.appearance.dim();
        if z.len() != k || !self.appearance.standardise(z, &mut out[..k]) {
            return false;
        }
        for (i, o) in out[k..].iter_mut().enumerate() {
            *o = conditions.get(i).copied().unwrap_or(0.0) * self.condition_scale;
        }
        true
    }

    /// Writes features `q` as pair `slot`'s.
    fn write_features(&mut self, slot: usize, q: &[f32]) {
        let base = slot / BLOCK * self.width * BLOCK + slot % BLOCK;
        for (f, &v) in q.iter().enumerate() {
            self.columns[base + f * BLOCK] = v;
        }
    }

    /// The evidence of the nearest inserted pairs about the cell with features `q` (none
    /// when every pair is beyond the cutoff); `None` before any pair is inserted.
    /// The search starts at block `first` (a nearer first block prunes more of the others).
    fn evidence(&self, q: &[f32], first: usize) -> Option<Evidence> {
        if self.inserted == 0 {
            return None;
        }
        let k = self.params.neighbours;
        let mut best = [(self.cutoff2, usize::MAX); MAX_NEIGHBOURS];
        let best = &mut best[..k];
        let used = self.pairs.len().div_ceil(BLOCK) * self.width * BLOCK;
        nearest(&self.columns[..used], self.width, q, first, best);
        let (mut w, mut wy, mut wyy) = (0.0, 0.0, 0.0);
        for &(d2, i) in best.iter().filter(|b| b.1 != usize::MAX) {
            let pair = &self.pairs[i];
            let e = self.weight_at(pair) * (-f64::from(d2) * self.inv_two_ell2).exp();
            let y = f64::from(pair.measured);
            w += e;
            wy += e * y;
            wyy += e * y * y;
        }
        let mean = if w > 0.0 { wy / w } else { 0.0 };
        let spread = if w > 0.0 { (wyy / w - mean * mean).max(0.0) } else { 0.0 };
        let block = if best[0].1 == usize::MAX { first } else { best[0].1 / BLOCK };
        Some(Evidence { weight: w, mean, spread, block })
    }

    /// The posterior (mean, variance) of a cell of model friction `model` given `evidence`.
    fn posterior(&self, evidence: Evidence, model: f32) -> (f64, f64) {
        let prior = 1.0 / self.params.prior_std.powi(2);
        let noise = self.params.noise_std.powi(2);
        let precision = prior + evidence.weight / noise;
        let mean = (f64::from(model) * prior + evidence.weight * evidence.mean / noise) / precision;
        let var = (1.0 / precision + noise + evidence.spread) * self.calibration;
        (mean, var)
    }

    /// Learns from driven cell `cell` at `now_ns`: projected appearance `z`, condition
    /// probabilities `conditions`, the model's fused friction `model` and the measured
    /// friction `measured`. Non-finite values are ignored.
    pub fn learn(&mut self, now_ns: u64, cell: (i64, i64), z: &[f32], conditions: &[f32], model: f32, measured: f32) {
        if z.len() != self.appearance.dim() || !(model.is_finite() && measured.is_finite()) {
            return;
        }
        self.now_ns = self.now_ns.max(now_ns);
        let mut q = [0.0f32; MAX_DIM + MAX_CONDITIONS];
        let q = &mut q[..self.width];
        let ready = self.features(z, conditions, q);
        let mut weight = 1.0;
        let evidence = if ready { self.evidence(q, 0) } else { None };
        if let Some(evidence) = evidence {
            // The held-out prediction of this pair, before it is learned.
            let (mean, var) = self.posterior(evidence, model);
            let residual = f64::from(measured) - mean;
            let z2 = residual * residual / var;
            weight = ((self.params.robust_nu + 1.0) / (self.params.robust_nu + z2)).clamp(MIN_ROBUST_WEIGHT, 1.0);
            self.remember_holdout(z2 * self.calibration, residual.abs());
        }
        let mut kept = [0.0; MAX_CONDITIONS];
        kept.iter_mut().zip(conditions).for_each(|(k, p)| *k = *p);
        let pair =
            LearnedPair { stamp_ns: now_ns, cell, measured, weight, inserted: ready, conditions: kept, z: z.into() };
        let slot = if self.pairs.len() < self.params.max_pairs {
            self.pairs.push(pair);
            self.pairs.len() - 1
        } else {
            let slot = self.next;
            self.next = (self.next + 1) % self.params.max_pairs;
            self.inserted -= usize::from(self.pairs[slot].inserted);
            self.pairs[slot] = pair;
            slot
        };
        self.inserted += usize::from(ready);
        if !ready {
            q[0] = ABSENT;
        }
        self.write_features(slot, q);
        self.learned += 1;
    }

    /// The map confirmed a condition shift in `cell` at `now_ns`: its pairs describe the
    /// surface as it was, and keep `learner.shift-keep` of their weight.
    pub fn age_cell(&mut self, now_ns: u64, cell: (i64, i64)) {
        self.now_ns = self.now_ns.max(now_ns);
        let keep = self.params.shift_keep;
        self.pairs.iter_mut().filter(|p| p.cell == cell).for_each(|p| p.weight *= keep);
    }

    /// Reads the pairs' weights at `now_ns` from now on (call once per cycle).
    pub fn refresh(&mut self, now_ns: u64) {
        self.now_ns = self.now_ns.max(now_ns);
    }

    /// The learned friction (mean, variance) of a cell with projected appearance `z`,
    /// condition probabilities `conditions` and model friction `model`; `None` before the
    /// appearance is standardised or any pair was learned.
    pub fn predict(&self, z: &[f32], conditions: &[f32], model: f32) -> Option<(f32, f32)> {
        self.predict_from(self.evidence_for(z, conditions, 0)?, model)
    }

    /// What the nearest pairs say of a cell with projected appearance `z` and condition
    /// probabilities `conditions` (the search, which the cell's model friction does not
    /// enter; it starts at block `first`, where the cell's last search found its nearest
    /// pair: [`Evidence::block`]); `None` as for [`Self::predict`].
    pub(crate) fn evidence_for(&self, z: &[f32], conditions: &[f32], first: usize) -> Option<Evidence> {
        let mut q = [0.0f32; MAX_DIM + MAX_CONDITIONS];
        let q = &mut q[..self.width];
        if !self.features(z, conditions, q) {
            return None;
        }
        self.evidence(q, first)
    }

    /// The learned friction (mean, variance) of a cell of model friction `model` whose
    /// nearest pairs say `evidence`; `None` for a non-finite `model`.
    pub(crate) fn predict_from(&self, evidence: Evidence, model: f32) -> Option<(f32, f32)> {
        if !model.is_finite() {
            return None;
        }
        let (mean, var) = self.posterior(evidence, model);
        let max = f64::from(terraspec_ipc::contact::ContactSample::MAX_FRICTION);
        Some((mean.clamp(0.0, max) as f32, var as f32))
    }

    /// What the learner holds at `now_ns`.
    pub fn report(&self, now_ns: u64) -> LearnerReport {
        let nan = f32::NAN;
        let n = self.holdout.len();
        let (mae, covered) = if n == 0 {
            (nan, nan)
        } else {
            let mae = self.holdout.iter().map(|h| h.1).sum::<f64>() / n as f64;
            let covered = self.holdout.iter().filter(|h| h.0 <= 4.0 * self.calibration).count();
            (mae as f32, covered as f32 / n as f32)
        };
        let effective = self.pairs.iter().filter(|p| p.inserted).map(|p| self.weight_at_ns(p, now_ns)).sum::<f64>();
        LearnerReport {
            pairs: self.pairs.len() as u32,
            effective_pairs: effective as f32,
            holdout_mae: mae,
            holdout_coverage_2sigma: covered,
            calibration: self.calibration as f32,
            learned: self.learned,
        }
    }

    fn weight_at(&self, pair: &LearnedPair) -> f64 {
        self.weight_at_ns(pair, self.now_ns)
    }

    fn weight_at_ns(&self, pair: &LearnedPair, at_ns: u64) -> f64 {
        let age_s = at_ns.saturating_sub(pair.stamp_ns) as f64 * 1e-9;
        pair.weight * (-age_s / self.params.memory_s).exp()
    }

    /// Inserts the pairs learned while the appearance warmed up.
    fn insert_waiting(&mut self) {
        let mut q = vec![0.0f32; self.width];
        for i in 0..self.pairs.len() {
            if !self.pairs[i].inserted && self.features(&self.pairs[i].z, &self.pairs[i].conditions, &mut q) {
                self.write_features(i, &q);
                self.pairs[i].inserted = true;
                self.inserted += 1;
            }
        }
    }

    /// Remembers a held-out prediction's squared standardised residual before calibration
    /// `z2` and its |residual|, and re-derives the calibration.
    fn remember_holdout(&mut self, z2: f64, abs: f64) {
        if self.holdout.len() == HOLDOUT_LEN {
            self.holdout.pop_front();
        }
        self.holdout.push_back((z2, abs));
        if self.holdout.len() >= MIN_CALIBRATION {
            let z2 = &mut self.quantile_scratch;
            z2.clear();
            z2.extend(self.holdout.iter().map(|h| h.0));
            let k = ((z2.len() as f64 * CALIBRATION_QUANTILE).ceil() as usize).min(z2.len()) - 1;
            let q = *z2.select_nth_unstable_by(k, f64::total_cmp).1;
            self.calibration = (q / CHI2_1_QUANTILE).clamp(CALIBRATION_RANGE.0, CALIBRATION_RANGE.1);
        }
    }

    /// The learner as snapshot words: its shape, the appearance's statistics, the
    /// calibration, the pairs (oldest first).
    pub fn to_words(&self) -> Vec<f64> {
        let appearance = self.appearance.to_words();
        let mut out = vec![self.conditions as f64, appearance.len() as f64];
        out.extend(appearance);
        out.extend([self.calibration, self.learned as f64, self.now_ns as f64, self.pairs.len() as f64]);
        let n = self.pairs.len();
        for p in (0..n).map(|i| &self.pairs[(self.next + i) % n]) {
            out.extend([
                p.stamp_ns as f64,
                p.cell.0 as f64,
                p.cell.1 as f64,
                f64::from(p.measured),
                p.weight,
                f64::from(u8::from(p.inserted)),
            ]);
            out.extend(p.conditions[..self.conditions].iter().map(|&v| f64::from(v)));
            out.extend(p.z.iter().map(|&v| f64::from(v)));
        }
        out
    }

    /// Restores [`Self::to_words`] output of a learner of the same shape; false (and the
    /// learner unchanged) if the words do not fit or hold a bad value.
    pub fn restore_words(&mut self, words: &[f64]) -> bool {
        let mut fresh = self.cleared();
        if fresh.restore_into(words).is_none() {
            return false;
        }
        *self = fresh;
        true
    }

    fn restore_into(&mut self, words: &[f64]) -> Option<()> {
        let (&conditions, rest) = words.split_first()?;
        let (&len, rest) = rest.split_first()?;
        if conditions != self.conditions as f64 || !(len >= 0.0 && len <= rest.len() as f64) {
            return None;
        }
        let (appearance, rest) = rest.split_at(len as usize);
        if !self.appearance.restore_words(appearance) {
            return None;
        }
        let [calibration, learned, now, count, rest @ ..] = rest else { return None };
        let pair_words = PAIR_HEAD_WORDS + self.conditions + self.appearance.dim();
        let plausible = |v: f64| v.is_finite() && v >= 0.0;
        if !(plausible(*calibration) && plausible(*learned) && plausible(*now) && plausible(*count))
            || *count > self.params.max_pairs as f64
            || rest.len() != *count as usize * pair_words
            || !rest.iter().all(|v| v.is_finite())
        {
            return None;
        }
        self.calibration = calibration.clamp(CALIBRATION_RANGE.0, CALIBRATION_RANGE.1);
        self.learned = *learned as u64;
        self.now_ns = *now as u64;
        for w in rest.chunks_exact(pair_words) {
            let (head, tail) = w.split_at(PAIR_HEAD_WORDS);
            let (conditions, z) = tail.split_at(self.conditions);
            if head[0] < 0.0 || head[4] < 0.0 || !(head[5] == 0.0 || head[5] == 1.0) {
                return None;
            }
            let mut kept = [0.0; MAX_CONDITIONS];
            kept.iter_mut().zip(conditions).for_each(|(k, &v)| *k = v as f32);
            self.pairs.push(LearnedPair {
                stamp_ns: head[0] as u64,
                cell: (head[1] as i64, head[2] as i64),
                measured: head[3] as f32,
                weight: head[4],
                inserted: false,
                conditions: kept,
                z: z.iter().map(|&v| v as f32).collect(),
            });
        }
        self.next = 0;
        if self.appearance.is_ready() {
            self.insert_waiting();
        }
        Some(())
    }
}

/// Pairs per block of the feature slab: two AVX-512 or four AVX2 registers hold a block's
/// distances while its features pass.
const BLOCK: usize = 32;

/// A block's distances are checked after every this many features: when every one of its
/// partial sums is already beyond the farthest of the nearest pairs so far (or the cutoff),
/// none of its pairs can be among them (a partial sum of squares only grows), and the rest
/// of the block is skipped.
const PRUNE_EVERY: usize = 8;

/// The first feature of a slot with no inserted pair.
const ABSENT: f32 = f32::INFINITY;

/// A feature slab of `max_pairs` slots (whole blocks) of `width` features, every slot absent.
fn absent_columns(max_pairs: usize, width: usize) -> Vec<f32> {
    let blocks = max_pairs.div_ceil(BLOCK);
    let mut columns = vec![0.0; blocks * width * BLOCK];
    for block in columns.chunks_exact_mut(width * BLOCK) {
        block[..BLOCK].fill(ABSENT);
    }
    columns
}

/// The nearest pairs to features `q` in slab `columns` (blocks of `width` features): `best`
/// (ascending squared distance, then slot; entries beyond its last distance, the cutoff, are
/// left out) takes every pair nearer than its last entry, searching block `first` first
/// (where a similar query found its nearest pair). A block at a time: its squared
/// distances stay in registers while its features pass, and a block none of whose pairs can
/// still be nearer is left after [`PRUNE_EVERY`] features. Sixteen lanes wide where the CPU
/// has AVX-512, eight with AVX2 and FMA (detected at run time), one elsewhere.
fn nearest(columns: &[f32], width: usize, q: &[f32], first: usize, best: &mut [(f32, usize)]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F, checked just above.
            return unsafe { nearest_avx512(columns, width, q, first, best) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports AVX2 and FMA, checked just above.
            return unsafe { nearest_avx2(columns, width, q, first, best) };
        }
    }
    nearest_any(columns, width, q, first, best);
}

/// [`nearest_any`] with AVX-512F: a block's 32 sums in two registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn nearest_avx512(columns: &[f32], width: usize, q: &[f32], first: usize, best: &mut [(f32, usize)]) {
    use std::arch::x86_64::*;
    'blocks: for (b, block) in blocks_from(columns, width, first) {
        let mut acc = [_mm512_setzero_ps(); 2];
        let mut near = 0;
        for from in (0..q.len()).step_by(PRUNE_EVERY) {
            add_squares_avx512(&mut acc, block, q, from, (from + PRUNE_EVERY).min(q.len()));
            near = below_avx512(&acc, best[best.len() - 1].0);
            if near == 0 {
                continue 'blocks;
            }
        }
        let mut out = [0.0f32; BLOCK];
        for (lanes, a) in out.chunks_exact_mut(16).zip(&acc) {
            // SAFETY: `lanes` holds the 16 values the store writes.
            unsafe { _mm512_storeu_ps(lanes.as_mut_ptr(), *a) };
        }
        insert_marked(best, &out, near, b * BLOCK);
    }
}

/// [`nearest_any`] with AVX2 and FMA: a block's 32 sums in four registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn nearest_avx2(columns: &[f32], width: usize, q: &[f32], first: usize, best: &mut [(f32, usize)]) {
    use std::arch::x86_64::*;
    'blocks: for (b, block) in blocks_from(columns, width, first) {
        let mut acc = [_mm256_setzero_ps(); 4];
        let mut near = 0;
        for from in (0..q.len()).step_by(PRUNE_EVERY) {
            add_squares_avx2(&mut acc, block, q, from, (from + PRUNE_EVERY).min(q.len()));
            near = below_avx2(&acc, best[best.len() - 1].0);
            if near == 0 {
                continue 'blocks;
            }
        }
        let mut out = [0.0f32; BLOCK];
        for (lanes, a) in out.chunks_exact_mut(8).zip(&acc) {
            // SAFETY: `lanes` holds the 8 values the store writes.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *a) };
        }
        insert_marked(best, &out, near, b * BLOCK);
    }
}

/// Adds (feature f − `q[f]`)² for features `from..to` of `block` to the sums `acc`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn add_squares_avx512(acc: &mut [std::arch::x86_64::__m512; 2], block: &[f32], q: &[f32], from: usize, to: usize) {
    use std::arch::x86_64::*;
    for (run, &qf) in block[from * BLOCK..to * BLOCK].chunks_exact(BLOCK).zip(&q[from..to]) {
        let qf = _mm512_set1_ps(qf);
        for (lanes, a) in run.chunks_exact(16).zip(acc.iter_mut()) {
            // SAFETY: `lanes` holds the 16 values the load reads.
            let v = unsafe { _mm512_loadu_ps(lanes.as_ptr()) };
            let x = _mm512_sub_ps(v, qf);
            *a = _mm512_fmadd_ps(x, x, *a);
        }
    }
}

/// Bit i set where sum i of `acc` is below `bound`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn below_avx512(acc: &[std::arch::x86_64::__m512; 2], bound: f32) -> u32 {
    use std::arch::x86_64::*;
    let bound = _mm512_set1_ps(bound);
    u32::from(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(acc[0], bound))
        | u32::from(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(acc[1], bound)) << 16
}

/// Adds (feature f − `q[f]`)² for features `from..to` of `block` to the sums `acc`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn add_squares_avx2(acc: &mut [std::arch::x86_64::__m256; 4], block: &[f32], q: &[f32], from: usize, to: usize) {
    use std::arch::x86_64::*;
    for (run, &qf) in block[from * BLOCK..to * BLOCK].chunks_exact(BLOCK).zip(&q[from..to]) {
        let qf = _mm256_set1_ps(qf);
        for (lanes, a) in run.chunks_exact(8).zip(acc.iter_mut()) {
            // SAFETY: `lanes` holds the 8 values the load reads.
            let v = unsafe { _mm256_loadu_ps(lanes.as_ptr()) };
            let x = _mm256_sub_ps(v, qf);
            *a = _mm256_fmadd_ps(x, x, *a);
        }
    }
}

/// Bit i set where sum i of `acc` is below `bound`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn below_avx2(acc: &[std::arch::x86_64::__m256; 4], bound: f32) -> u32 {
    use std::arch::x86_64::*;
    let bound = _mm256_set1_ps(bound);
    let mut mask = 0;
    for (h, a) in acc.iter().enumerate() {
        mask |= (_mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(*a, bound)) as u32) << (8 * h);
    }
    mask
}

/// The search, portably, a block at a time (as the vector versions).
fn nearest_any(columns: &[f32], width: usize, q: &[f32], first: usize, best: &mut [(f32, usize)]) {
    'blocks: for (b, block) in blocks_from(columns, width, first) {
        let mut acc = [0.0f32; BLOCK];
        for from in (0..q.len()).step_by(PRUNE_EVERY) {
            for (f, &qf) in q.iter().enumerate().take(from + PRUNE_EVERY).skip(from) {
                for (a, &v) in acc.iter_mut().zip(&block[f * BLOCK..(f + 1) * BLOCK]) {
                    let x = v - qf;
                    *a += x * x;
                }
            }
            if acc.iter().all(|&a| a >= best[best.len() - 1].0) {
                continue 'blocks;
            }
        }
        for (i, &d2) in acc.iter().enumerate() {
            insert_nearer(best, d2, b * BLOCK + i);
        }
    }
}

/// The slab's blocks with their numbers, block `first` first (when there is one).
fn blocks_from(columns: &[f32], width: usize, first: usize) -> impl Iterator<Item = (usize, &[f32])> {
    let size = width * BLOCK;
    let count = columns.len() / size;
    let first = if first < count { first } else { 0 };
    std::iter::once(first)
        .chain((0..count).filter(move |&b| b != first))
        .take(count)
        .map(move |b| (b, &columns[b * size..(b + 1) * size]))
}

/// Puts the pairs of a block (its first slot `base`, squared distances `d2`) whose bit is
/// set in `marked` into `best`.
#[inline(always)]
fn insert_marked(best: &mut [(f32, usize)], d2: &[f32; BLOCK], mut marked: u32, base: usize) {
    while marked != 0 {
        let i = marked.trailing_zeros() as usize;
        insert_nearer(best, d2[i], base + i);
        marked &= marked - 1;
    }
}

/// Puts pair `slot` at squared distance `d2` into `best` (ascending) if it is nearer than
/// the last entry.
#[inline(always)]
fn insert_nearer(best: &mut [(f32, usize)], d2: f32, slot: usize) {
    let k = best.len();
    if d2 < best[k - 1].0 {
        let mut j = k - 1;
        while j > 0 && best[j - 1].0 > d2 {
            best[j] = best[j - 1];
            j -= 1;
        }
        best[j] = (d2, slot);
    }
}

#[cfg(test)]
mod tests;
