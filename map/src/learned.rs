//! The friction learner put to work on the window: every cell's appearance (its views'
//! projected embeddings, averaged over the last few), the pairs its driven cells teach, and
//! each cell's learned friction, refreshed for the changed cells every cycle and for the
//! other observed cells in turn (`learner.refresh-cells` per cycle). A changed cell whose
//! appearance did not change (a new condition, a wheel on it) keeps what its nearest pairs
//! said at its last search and only takes its new model friction: the pairs around it are
//! searched again when a view or its own pair changes it, or its turn comes.

use crate::cell::CellState;
use crate::learner::{Evidence, FrictionLearner, LearnerReport};

/// A cell's appearance averages its last this many views (a running mean until then).
const APPEARANCE_VIEWS: u32 = 4;
/// A refreshed prediction that moved less than this (mean) ...
const NOTABLE_MEAN: f32 = 0.005;
/// ... and whose std moved by less than this share is not republished.
const NOTABLE_STD: f32 = 0.05;

/// The learner, every cell's appearance and its learned friction.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedLayer {
    learner: FrictionLearner,
    dim: usize,
    /// Per slot, `dim` values.
    appearance: Vec<f32>,
    /// Views behind each slot's appearance (capped at [`APPEARANCE_VIEWS`]).
    views: Vec<u32>,
    /// Per slot (mean, variance) of the learned friction; NaN mean: none.
    cache: Vec<(f32, f32)>,
    /// Per slot what its nearest pairs said at its last search; `None`: search again (its
    /// appearance or its own pair changed since, or the search found nothing to say).
    evidence: Vec<Option<Evidence>>,
    /// Per slot the block of the learner's pairs where its last search found the nearest
    /// (the next search starts there: a near first block prunes more of the others).
    first_block: Vec<u16>,
    cursor: usize,
    refresh_cells: usize,
    /// Scratch: one view's projection.
    view: Vec<f32>,
}

impl LearnedLayer {
    /// A layer of `cells` slots around `learner`, refreshing `refresh_cells` observed cells
    /// a cycle besides the changed ones.
    pub fn new(learner: FrictionLearner, cells: usize, refresh_cells: usize) -> LearnedLayer {
        let dim = learner.appearance_dim();
        LearnedLayer {
            learner,
            dim,
            appearance: vec![0.0; cells * dim],
            views: vec![0; cells],
            cache: vec![(f32::NAN, 0.0); cells],
            evidence: vec![None; cells],
            first_block: vec![0; cells],
            cursor: 0,
            refresh_cells: refresh_cells.max(1),
            view: vec![0.0; dim],
        }
    }

    /// An empty layer of the same settings and shape (a map started afresh).
    pub fn cleared(&self) -> LearnedLayer {
        LearnedLayer::new(self.learner.cleared(), self.views.len(), self.refresh_cells)
    }

    /// Slot `slot`'s projected appearance; `None` before its first view with an embedding.
    pub fn appearance(&self, slot: usize) -> Option<&[f32]> {
        (self.views.get(slot).copied().unwrap_or(0) > 0)
            .then(|| &self.appearance[slot * self.dim..(slot + 1) * self.dim])
    }

    /// Slot `slot`'s learned friction (mean, variance) as of its last refresh.
    pub fn friction(&self, slot: usize) -> Option<(f32, f32)> {
        self.cache.get(slot).copied().filter(|(m, _)| !m.is_nan())
    }

    /// A view of world cell `cell` (slot `slot`) with `embedding` at `stamp_ns` was fused;
    /// `shifted` when the fusion confirmed a condition shift (the cell's appearance starts
    /// afresh and its pairs age).
    pub fn observe(&mut self, slot: usize, cell: (i64, i64), embedding: &[f32], shifted: bool, stamp_ns: u64) {
        if shifted {
            self.views[slot] = 0;
            self.learner.age_cell(stamp_ns, cell);
        }
        if embedding.is_empty() || !self.learner.project(embedding, &mut self.view) {
            return;
        }
        let n = (self.views[slot] + 1).min(APPEARANCE_VIEWS);
        let rate = 1.0 / n as f32;
        self.evidence[slot] = None;
        for (a, v) in self.appearance[slot * self.dim..(slot + 1) * self.dim].iter_mut().zip(&self.view) {
            *a += rate * (v - *a);
        }
        self.views[slot] = n;
    }

    /// Driven cell `cell` (slot `slot`, state `state`, its model friction as the map holds
    /// it `model`) paired with measured friction `measured` at `now_ns`: the learner learns
    /// it if the cell has an appearance.
    pub fn learn(&mut self, slot: usize, cell: (i64, i64), state: &CellState, model: f32, measured: f32, now_ns: u64) {
        if self.views[slot] == 0 {
            return;
        }
        let (_, conditions) = state.probabilities();
        let z = &self.appearance[slot * self.dim..(slot + 1) * self.dim];
        self.learner.learn(now_ns, cell, z, &conditions, model, measured);
        self.evidence[slot] = None;
    }

    /// True when slot `slot` has an appearance to learn on (it was seen).
    pub fn has_appearance(&self, slot: usize) -> bool {
        self.views[slot] > 0
    }

    /// Slot `slot` left the window.
    pub fn clear_slot(&mut self, slot: usize) {
        self.views[slot] = 0;
        self.appearance[slot * self.dim..(slot + 1) * self.dim].fill(0.0);
        self.cache[slot] = (f32::NAN, 0.0);
        self.evidence[slot] = None;
    }

    /// Brings the learner to `now_ns` and refreshes the learned friction of the `changed`
    /// slots and of the next `learner.refresh-cells` observed cells with an appearance (at
    /// most one lap of the window per cycle); `moved` is told each of those whose learned
    /// friction changed notably (to be republished). `prior` gives a slot's model friction
    /// as the map holds it (following its condition).
    pub fn refresh(
        &mut self,
        now_ns: u64,
        states: &[CellState],
        changed: impl Iterator<Item = usize>,
        prior: impl Fn(usize) -> f32,
        mut moved: impl FnMut(usize),
    ) {
        self.learner.refresh(now_ns);
        for slot in changed {
            self.predict_slot(slot, states, &prior, false);
        }
        let n = states.len();
        let mut left = self.refresh_cells;
        for _ in 0..n {
            if left == 0 {
                break;
            }
            self.cursor = (self.cursor + 1) % n;
            if self.views[self.cursor] == 0 || !states[self.cursor].is_observed() {
                continue;
            }
            left -= 1;
            // A change too small to republish is not kept either: what the map holds is what
            // planners were sent, so a keyframe never differs from the updates.
            let before = self.cache[self.cursor];
            if self.predict_slot(self.cursor, states, &prior, true) {
                moved(self.cursor);
            } else {
                self.cache[self.cursor] = before;
            }
        }
    }

    /// Recomputes slot `slot`'s learned friction (searching its nearest pairs again when
    /// `search`, or when what they said is no longer known); true when it changed notably.
    fn predict_slot(&mut self, slot: usize, states: &[CellState], prior: &impl Fn(usize) -> f32, search: bool) -> bool {
        let before = self.cache[slot];
        let fresh = if self.views[slot] > 0 && states[slot].is_observed() {
            if search || self.evidence[slot].is_none() {
                let (_, conditions) = states[slot].probabilities();
                let z = &self.appearance[slot * self.dim..(slot + 1) * self.dim];
                self.evidence[slot] = self.learner.evidence_for(z, &conditions, self.first_block[slot] as usize);
                if let Some(e) = &self.evidence[slot] {
                    self.first_block[slot] = e.block() as u16;
                }
            }
            self.evidence[slot].and_then(|e| self.learner.predict_from(e, prior(slot)))
        } else {
            None
        };
        self.cache[slot] = fresh.unwrap_or((f32::NAN, 0.0));
        match (fresh, before) {
            (None, (m, _)) => !m.is_nan(),
            (Some(_), (m, _)) if m.is_nan() => true,
            (Some((m, v)), (m0, v0)) => {
                (m - m0).abs() > NOTABLE_MEAN || (v.sqrt() / v0.sqrt().max(1e-6) - 1.0).abs() > NOTABLE_STD
            }
        }
    }

    /// What the learner holds at `now_ns`.
    pub fn report(&self, now_ns: u64) -> LearnerReport {
        self.learner.report(now_ns)
    }

    /// The learner as snapshot words ([`FrictionLearner::to_words`]).
    pub fn to_words(&self) -> Vec<f64> {
        self.learner.to_words()
    }

    /// Restores the learner from [`Self::to_words`] output; false (unchanged) if it does
    /// not fit. Cells' appearances are restored apart ([`Self::restore_appearances`]).
    pub fn restore_words(&mut self, words: &[f64]) -> bool {
        self.evidence.fill(None);
        self.learner.restore_words(words)
    }

    /// Every seen cell's fused appearance for a snapshot: the projected width, then for each
    /// slot with an appearance its slot, its views and its `dim` values.
    pub fn appearance_words(&self) -> Vec<f64> {
        let mut out = vec![self.dim as f64];
        for (slot, &views) in self.views.iter().enumerate().filter(|(_, &v)| v > 0) {
            out.extend([slot as f64, f64::from(views)]);
            out.extend(self.appearance[slot * self.dim..(slot + 1) * self.dim].iter().map(|&v| f64::from(v)));
        }
        out
    }

    /// Restores [`Self::appearance_words`] output; false, with every appearance cleared,
    /// if it does not fit (another width, a slot outside the window, a bad count or value).
    pub fn restore_appearances(&mut self, words: &[f64]) -> bool {
        self.evidence.fill(None);
        self.views.fill(0);
        self.appearance.fill(0.0);
        let fits = self.read_appearances(words).is_some();
        if !fits {
            self.views.fill(0);
            self.appearance.fill(0.0);
        }
        fits
    }

    fn read_appearances(&mut self, words: &[f64]) -> Option<()> {
        let (&dim, rest) = words.split_first()?;
        if dim != self.dim as f64 || rest.len() % (self.dim + 2) != 0 {
            return None;
        }
        for record in rest.chunks_exact(self.dim + 2) {
            let (slot, views) = (record[0], record[1]);
            let whole = |v: f64| v >= 0.0 && v.fract() == 0.0;
            let counted = whole(views) && (1.0..=f64::from(APPEARANCE_VIEWS)).contains(&views);
            if !(whole(slot) && (slot as usize) < self.views.len() && counted)
                || record[2..].iter().any(|v| !v.is_finite())
            {
                return None;
            }
            let slot = slot as usize;
            self.views[slot] = views as u32;
            for (a, &v) in self.appearance[slot * self.dim..(slot + 1) * self.dim].iter_mut().zip(&record[2..]) {
                *a = v as f32;
            }
        }
        Some(())
    }
}
