//! Wheels that teach the map friction (`docs/perception.md`, section Contacts).
//!
//! - [`ContactMeasurement`]: one accepted sample, as the daemon's contact intake (`intake::contact`)
//!   hands it over;
//! - [`measured`]: a cell's measured friction, fused from the samples under it;
//! - [`sources`]: how far each wheel can be trusted;
//! - [`correction`]: the per-(class, condition) correction of the model's friction;
//! - [`ContactLayer`]: all of it for one map, and the friction a cell publishes.

pub mod correction;
pub mod measured;
pub mod sources;

use terraspec_ipc::correction::{Correction, CorrectionTable, MAX_CORRECTIONS};
use terraspec_ipc::map::provenance;
use terraspec_ipc::{MAX_CLASSES, MAX_CONDITIONS};

use terraspec_core::config::raw::RawContact;

use crate::cell::CellState;
use crate::contact::correction::{Pair, PairBook, MAX_PAIR_KEYS};
use crate::contact::measured::MeasuredParams;
use crate::contact::sources::{SourceBook, SourceStats};

/// Smallest probability of a (class, condition) that takes part in a cell's correction or
/// in its pair.
const MIN_KEY_WEIGHT: f32 = 0.02;
/// Cells the pairing queue holds without growing: four wheels cross a few cells a second,
/// and each waits `contact.pair-settle-ms`.
const PENDING_CAPACITY: usize = 1024;
/// Measured friction the newer camera evidence contradicts by more than this many std of
/// their difference is not used: the surface changed after the wheels crossed it.
const CONTRADICTION_SIGMAS: f32 = 3.0;
/// Words of a source's statistics in a snapshot.
const SOURCE_WORDS: usize = 4;

/// The contact settings one map needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactParams {
    /// The measured layer's noise.
    pub measured: MeasuredParams,
    /// A driven cell pairs once no contact touched it for this long (ns).
    pub settle_ns: u64,
    /// Model observations a cell needs to pair.
    pub pair_min_observations: u32,
    /// Pair weight a key needs before the cells of that key count as corrected.
    pub min_cells: f64,
    /// e-folding time of a pair's weight (s).
    pub memory_s: f64,
    /// Weight of a new comparison in a source's statistics.
    pub source_adapt_rate: f32,
    /// Sources tracked.
    pub max_sources: usize,
}

impl ContactParams {
    /// From the `[contact]` section.
    pub fn new(contact: &RawContact) -> ContactParams {
        ContactParams {
            measured: MeasuredParams {
                process_noise: contact.process_noise as f32,
                correlated_var: (contact.correlated_std * contact.correlated_std) as f32,
            },
            settle_ns: contact.pair_settle_ms.saturating_mul(1_000_000),
            pair_min_observations: contact.pair_min_observations,
            min_cells: contact.min_cells,
            memory_s: contact.correction_memory_s,
            source_adapt_rate: contact.source_adapt_rate as f32,
            max_sources: contact.max_sources as usize,
        }
    }
}

/// A contact sample accepted as a friction measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactMeasurement {
    /// Source index (below `contact.max-sources`).
    pub source: u32,
    /// Stamp of the measurement (ns).
    pub stamp_ns: u64,
    /// Contact point in the map frame (m).
    pub x: f64,
    /// Contact point in the map frame (m).
    pub y: f64,
    /// Friction coefficient.
    pub friction: f32,
    /// Its variance, as the source reported it (or as the slip model derived it).
    pub variance: f32,
}

/// The friction a cell publishes, and where it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellFriction {
    /// Friction coefficient.
    pub mean: f32,
    /// Its variance.
    pub var: f32,
    /// [`provenance`] bits of the friction: MEASURED and/or CORRECTED.
    pub provenance: u8,
}

/// A cell's (key, probability) list, probabilities summing to 1.
#[derive(Debug, Clone, Copy)]
struct Keys {
    keys: [(u16, f32); MAX_PAIR_KEYS],
    len: usize,
}

impl Keys {
    fn as_slice(&self) -> &[(u16, f32)] {
        &self.keys[..self.len]
    }
}

/// Pairs, the correction they fit, and source statistics of one map.
#[derive(Debug, Clone, PartialEq)]
pub struct ContactLayer {
    params: ContactParams,
    classes: usize,
    conditions: usize,
    book: PairBook,
    sources: SourceBook,
    pending: Vec<(i64, i64)>,
    /// Contact samples fused since start.
    pub contacts_fused: u64,
}

impl ContactLayer {
    /// An empty layer for a model of `classes` classes and `conditions` conditions (0 for a
    /// model without a condition head).
    pub fn new(params: ContactParams, classes: usize, conditions: usize) -> ContactLayer {
        let classes = classes.min(MAX_CLASSES);
        let conditions = conditions.clamp(1, MAX_CONDITIONS);
        ContactLayer {
            params,
            classes,
            conditions,
            book: PairBook::new((classes * conditions).min(MAX_CORRECTIONS), params.memory_s),
            sources: SourceBook::new(params.max_sources, params.source_adapt_rate),
            pending: Vec::with_capacity(PENDING_CAPACITY),
            contacts_fused: 0,
        }
    }

    /// An empty layer of the same settings and shape (a map started afresh).
    pub fn cleared(&self) -> ContactLayer {
        ContactLayer::new(self.params, self.classes, self.conditions)
    }

    /// The cell's keys: every (class, condition) of probability p(c)·p(m) of at least
    /// [`MIN_KEY_WEIGHT`] (condition 0 alone for a model without a condition head), the
    /// [`MAX_PAIR_KEYS`] likeliest, renormalised; `None` before any class evidence.
    fn keys_of(&self, state: &CellState) -> Option<Keys> {
        let (classes, conditions) = state.probabilities();
        let conditions: &[f32] = if self.conditions > 1 { &conditions[..self.conditions] } else { &[1.0] };
        let mut keys = Keys { keys: [(0, 0.0); MAX_PAIR_KEYS], len: 0 };
        for (c, pc) in classes[..self.classes].iter().enumerate() {
            for (m, pm) in conditions.iter().enumerate() {
                let w = pc * pm;
                if w < MIN_KEY_WEIGHT {
                    continue;
                }
                let k = (c * self.conditions + m) as u16;
                if keys.len < MAX_PAIR_KEYS {
                    keys.keys[keys.len] = (k, w);
                    keys.len += 1;
                } else if let Some(weakest) = keys.keys.iter_mut().min_by(|a, b| a.1.total_cmp(&b.1)) {
                    if weakest.1 < w {
                        *weakest = (k, w);
                    }
                }
            }
        }
        let total: f32 = keys.as_slice().iter().map(|(_, w)| w).sum();
        if total.is_nan() || total <= 0.0 {
            return None;
        }
        keys.keys[..keys.len].iter_mut().for_each(|(_, w)| *w /= total);
        Some(keys)
    }

    /// The model's friction of cell `state` (variance `model_var`), corrected by the fit of
    /// its likely (class, condition)s: (mean, variance, corrected). Before any pair the
    /// model's own; a cell whose keys were never driven keeps the model's friction, with at
    /// least the model's raw error on the pairs as its variance. `corrected` when keys with
    /// `contact.min-cells` cells of their own carry at least half its probability.
    fn corrected_model(&self, state: &CellState, (x, model_var): (f32, f32)) -> (f32, f32, bool) {
        let Some(keys) = self.keys_of(state) else { return (x, model_var, false) };
        let Some((mean, var)) = self.book.predict(keys.as_slice(), f64::from(x)) else {
            return (x, model_var, false);
        };
        let fitted: f32 = keys
            .as_slice()
            .iter()
            .filter(|(k, _)| self.book.key_cells(usize::from(*k)) >= self.params.min_cells)
            .map(|(_, w)| w)
            .sum();
        let max = f64::from(terraspec_ipc::contact::ContactSample::MAX_FRICTION);
        (mean.clamp(0.0, max) as f32, var as f32, fitted >= 0.5)
    }

    /// The friction the wheels measured on cell `state` and its variance at `now_ns`, while
    /// it still counts ([`measured::estimate`]).
    pub fn measured(&self, state: &CellState, now_ns: u64) -> Option<(f32, f32)> {
        measured::estimate(state, now_ns, &self.params.measured)
    }

    /// The friction cell `state` publishes at `now_ns`: the (corrected) model's, or the
    /// `learned` one (mean, variance) where its variance is the smaller, and the measured
    /// one, combined by inverse variance. `model` is the model filter's friction (following
    /// the map's condition) and its variance carried to `now_ns`. Measured friction older
    /// than the cell's last camera view that the view (the corrected model's friction, not
    /// the learned one, which the wheels taught) contradicts by more than 3 std of their
    /// difference is left out.
    pub fn cell_friction(
        &self,
        state: &CellState,
        model: (f32, f32),
        now_ns: u64,
        learned: Option<(f32, f32)>,
    ) -> CellFriction {
        let measured = measured::estimate(state, now_ns, &self.params.measured);
        if !state.is_observed() {
            return match measured {
                Some((mean, var)) => CellFriction { mean, var, provenance: provenance::MEASURED },
                None => CellFriction { mean: 0.0, var: f32::INFINITY, provenance: 0 },
            };
        }
        let (camera, camera_var, corrected) = self.corrected_model(state, model);
        let (m, v, corrected_bit) = match learned {
            Some((lm, lv)) if lv < camera_var => (lm, lv, provenance::LEARNED),
            _ => (camera, camera_var, if corrected { provenance::CORRECTED } else { 0 }),
        };
        // A view newer than the wheels that contradicts them says the surface changed; the
        // learner's friction, which the wheels themselves taught, cannot say that.
        let contradicted = |z: f32, vz: f32| {
            state.last_ns > state.measured_ns && (camera - z).powi(2) > CONTRADICTION_SIGMAS.powi(2) * (camera_var + vz)
        };
        match measured {
            Some((z, vz)) if !contradicted(z, vz) => {
                let (wm, wz) = (1.0 / v, 1.0 / vz);
                CellFriction {
                    mean: (m * wm + z * wz) / (wm + wz),
                    var: 1.0 / (wm + wz),
                    provenance: provenance::MEASURED | corrected_bit,
                }
            }
            _ => CellFriction { mean: m, var: v, provenance: corrected_bit },
        }
    }

    /// Fuses contact measurement `m` into cell `state` at world cell `cell`, corrected by its
    /// source's bias and its variance scaled by its trust.
    pub fn fuse(&mut self, state: &mut CellState, cell: (i64, i64), m: &ContactMeasurement) {
        let (stamp_ns, source) = (m.stamp_ns, m.source);
        let z = m.friction - self.sources.bias(source);
        let r = m.variance;
        if !measured::has_source(state, source) {
            if let Some((mean, var)) = measured::estimate(state, stamp_ns, &self.params.measured) {
                self.sources.compare(source, state.measured_sources, z - mean, r + var);
            }
        }
        let r = r * self.sources.variance_scale(source);
        measured::fuse(state, z, r, stamp_ns, source, &self.params.measured);
        self.sources.count(source);
        self.contacts_fused += 1;
        if state.pair_pending == 0 {
            state.pair_pending = 1;
            self.pending.push(cell);
        }
    }

    /// Settles the pending pairs at `now_ns`: each cell no contact touched for
    /// `contact.pair-settle-ms` pairs (if the model saw it enough) and leaves the queue; the
    /// correction is refitted once if any paired. `slot_of` gives a world cell's index in
    /// `states`, `None` once it left the window; `on_pair` is told each pair (slot, world
    /// cell, state, measured friction).
    pub fn settle(
        &mut self,
        now_ns: u64,
        states: &mut [CellState],
        slot_of: impl Fn((i64, i64)) -> Option<usize>,
        mut on_pair: impl FnMut(usize, (i64, i64), &CellState, f32),
    ) {
        let (mut i, mut paired) = (0, false);
        while i < self.pending.len() {
            let cell = self.pending[i];
            let Some((slot, state)) = slot_of(cell).and_then(|slot| Some((slot, states.get_mut(slot)?))) else {
                self.pending.swap_remove(i);
                continue;
            };
            if now_ns.saturating_sub(state.measured_ns) < self.params.settle_ns {
                i += 1;
                continue;
            }
            state.pair_pending = 0;
            self.pending.swap_remove(i);
            if let Some(measured) = self.pair(state, now_ns) {
                on_pair(slot, cell, state, measured);
                paired = true;
            }
        }
        if paired {
            self.book.refit(now_ns);
        }
    }

    /// Adds cell `state`'s pair if the model saw it enough; its measured friction if it did.
    fn pair(&mut self, state: &CellState, now_ns: u64) -> Option<f32> {
        if state.observations < self.params.pair_min_observations {
            return None;
        }
        let (y, _) = measured::estimate(state, state.measured_ns, &self.params.measured)?;
        let keys = self.keys_of(state)?;
        let y = y.clamp(0.0, terraspec_ipc::contact::ContactSample::MAX_FRICTION);
        self.book.push(Pair { stamp_ns: now_ns, x: state.friction_mean, y, keys: keys.keys, len: keys.len as u8 });
        Some(y)
    }

    /// The table planners and `terraspec stats` read; `source_ids` are the writers' ids by
    /// dense index.
    pub fn table(&self, source_ids: impl IntoIterator<Item = u32>) -> CorrectionTable {
        let mut t = CorrectionTable {
            class_count: self.classes as u32,
            condition_count: self.conditions as u32,
            min_cells: self.params.min_cells as f32,
            contacts_fused: self.contacts_fused,
            ..CorrectionTable::default()
        };
        for k in 0..(self.classes * self.conditions).min(MAX_CORRECTIONS) {
            let f = self.book.key_fit(k);
            t.entries[k] = Correction {
                offset: f.offset as f32,
                scale: f.scale as f32,
                residual_std: f.residual_std as f32,
                cells: f.cells as f32,
            };
        }
        for (i, id) in source_ids.into_iter().enumerate().take(t.sources.len()) {
            t.sources[i] = self.sources.health(i, id);
        }
        t
    }

    /// The layer as snapshot words: samples fused, source count, each source's statistics,
    /// then the pairs.
    pub fn to_words(&self) -> Vec<f64> {
        let stats = self.sources.stats();
        let pairs = self.book.to_words();
        let mut out = Vec::with_capacity(2 + SOURCE_WORDS * stats.len() + pairs.len());
        out.extend([self.contacts_fused as f64, stats.len() as f64]);
        for s in stats {
            out.extend([f64::from(s.samples), f64::from(s.compared), f64::from(s.nis_mean), f64::from(s.bias)]);
        }
        out.extend(pairs);
        out
    }

    /// Restores [`Self::to_words`] output of a layer of the same shape; false (and the
    /// layer unchanged) if the words do not fit or hold a bad value.
    pub fn restore_words(&mut self, words: &[f64]) -> bool {
        let sources = self.sources.stats().len();
        let head = 2 + SOURCE_WORDS * sources;
        if words.len() < head || words[0].is_nan() || words[0] < 0.0 || words[1] != sources as f64 {
            return false;
        }
        let stats: Option<Vec<SourceStats>> = words[2..head]
            .chunks_exact(SOURCE_WORDS)
            .map(|w| {
                let ok = w.iter().all(|v| v.is_finite()) && w[0] >= 0.0 && w[1] >= 0.0 && w[2] >= 0.0;
                ok.then(|| SourceStats {
                    samples: w[0].min(f64::from(u32::MAX)) as u32,
                    compared: w[1].min(f64::from(u32::MAX)) as u32,
                    nis_mean: w[2] as f32,
                    bias: w[3] as f32,
                })
            })
            .collect();
        let Some(stats) = stats else { return false };
        let mut book = self.book.clone();
        if !book.restore_words(&words[head..]) {
            return false;
        }
        self.book = book;
        self.sources.restore(&stats);
        self.contacts_fused = words[0].min(u64::MAX as f64) as u64;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_newer_view_overrules_the_wheels_and_the_learner_does_not() {
        let layer = ContactLayer::new(ContactParams::new(&RawContact::default()), 2, 0);
        let mut state = CellState { observations: 3, last_ns: 2_000, ..CellState::EMPTY };
        measured::fuse(&mut state, 0.62, 4e-4, 1_000, 0, &layer.params.measured);
        // The learner, confidently wrong (another surface's look-alikes), keeps the wheels.
        let f = layer.cell_friction(&state, (0.64, 0.01), 2_000, Some((0.85, 4e-4)));
        assert_eq!(f.provenance & provenance::MEASURED, provenance::MEASURED, "{f:?}");
        assert!(f.mean > 0.62 && f.mean < 0.80, "{f:?}");
        // A view after the wheels that says 0.30 (to 0.03) says the surface changed.
        let f = layer.cell_friction(&state, (0.30, 9e-4), 2_000, None);
        assert_eq!(f.provenance & provenance::MEASURED, 0, "{f:?}");
        assert_eq!(f.mean, 0.30);
    }
}
