//! The terrain map: the rolling window's cell states and fused spectra, and their
//! planner-facing views. The top floor of `map/`: it puts the filters, the contact layer and
//! the planner-facing cell to work on every cell of the window.

use std::mem::MaybeUninit;

use terraspec_ipc::correction::LearnerSummary;
use terraspec_ipc::map::{Cell, CellUpdate};

use terraspec_core::config::raw::{RawContact, RawMap};

use crate::calibration::FrictionCalibration;
use crate::cell::{CellState, FuseOutcome, FusionParams, Observation};
use crate::condition::{ConditionLayer, FusedCondition};
use crate::contact::{ContactLayer, ContactMeasurement, ContactParams};
use crate::fusion;
use crate::learned::LearnedLayer;
use crate::learner::LearnerReport;
use crate::novelty::Novelty;
use crate::planner_cell::{friction_std_at, to_cell, CellLayers};
use crate::spectral_noise::SpectralNoise;
use crate::window::Window;

/// Band variance of a cell that was never observed: reflectance is somewhere in [0, 1].
const UNKNOWN_BAND_VARIANCE: f32 = 1.0;

/// What the map knows of one cell at a given time: what the scheduler ranks it by
/// (`patches::schedule::Tier::of`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellFacts {
    /// Model observations fused into the cell.
    pub observations: u32,
    /// Time since its newest observation (ns).
    pub age_ns: u64,
    /// Its friction std, predicted to that time with the map's calibration
    /// ([`friction_std_at`]); infinite for a cell never observed.
    pub friction_std: f32,
}

/// Per-cell state of the window, in storage-slot order.
#[derive(Debug, Clone)]
pub struct TerrainMap {
    window: Window,
    states: Vec<CellState>,
    spectrum_mean: Vec<f32>,
    spectrum_var: Vec<f32>,
    bands: usize,
    changed: Vec<u32>,
    is_changed: Vec<bool>,
    contacts: ContactLayer,
    /// Friction learned by appearance, for a model with an embedding.
    learned: Option<LearnedLayer>,
    /// Slots the last learner or condition refresh moved notably, to mark changed (reused).
    moved: Vec<usize>,
    conditions: Option<ConditionLayer>,
    /// How much of the model's friction error repeats between views of a cell, learned
    /// from this map's repeat views (not kept in snapshots: it is re-learned in seconds).
    calibration: FrictionCalibration,
    /// Stamp of the newest fused frame (ns).
    pub stamp_ns: u64,
    /// Robot base (x, y, yaw) at `stamp_ns`.
    pub robot: (f64, f64, f64),
    /// Sequence of the last published snapshot.
    pub sequence: u64,
}

impl TerrainMap {
    /// An empty map of the configured size, centred on the map-frame origin, whose contact
    /// layer has the default settings and no classes (see [`Self::with_contacts`]).
    pub fn new(cfg: &RawMap, bands: usize) -> TerrainMap {
        let mut window = Window::new(cfg.resolution, cfg.width, cfg.height, (0, 0));
        let origin = window.centred_origin(0.0, 0.0);
        window.move_to(origin, |_| {});
        let n = window.len();
        TerrainMap {
            window,
            states: vec![CellState::EMPTY; n],
            spectrum_mean: vec![0.0; n * bands],
            spectrum_var: vec![UNKNOWN_BAND_VARIANCE; n * bands],
            bands,
            changed: Vec::with_capacity(n),
            is_changed: vec![false; n],
            contacts: ContactLayer::new(ContactParams::new(&RawContact::default()), 0, 0),
            learned: None,
            moved: Vec::new(),
            conditions: None,
            calibration: FrictionCalibration::default(),
            stamp_ns: 0,
            robot: (0.0, 0.0, 0.0),
            sequence: 0,
        }
    }

    /// The map with `contacts` as its contact layer.
    pub fn with_contacts(mut self, contacts: ContactLayer) -> TerrainMap {
        self.contacts = contacts;
        self
    }

    /// The map with `learned` as its friction learner (`None`: the per-(class,
    /// condition) correction alone).
    pub fn with_learned(mut self, learned: Option<LearnedLayer>) -> TerrainMap {
        self.learned = learned;
        self
    }

    /// The map with condition estimator `conditions` (`None`: the head's conditions alone).
    pub fn with_conditions(mut self, conditions: Option<ConditionLayer>) -> TerrainMap {
        self.conditions = conditions;
        self
    }

    /// The condition estimator, if any.
    pub fn conditions(&self) -> Option<&ConditionLayer> {
        self.conditions.as_ref()
    }

    /// The condition estimator, if any, for restoring it.
    pub fn conditions_mut(&mut self) -> Option<&mut ConditionLayer> {
        self.conditions.as_mut()
    }

    /// The contact layer: pairs, corrections, source statistics.
    pub fn contacts(&self) -> &ContactLayer {
        &self.contacts
    }

    /// The friction learner and what it serves each cell, if the map has one.
    pub fn learned(&self) -> Option<&LearnedLayer> {
        self.learned.as_ref()
    }

    /// The friction learner, for a snapshot restore.
    pub fn learned_mut(&mut self) -> Option<&mut LearnedLayer> {
        self.learned.as_mut()
    }

    /// What the friction learner holds at the map's stamp, if the map has one.
    pub fn learner_report(&self) -> Option<LearnerReport> {
        self.learned.as_ref().map(|l| l.report(self.stamp_ns))
    }

    /// The friction learner's summary for the correction table (zero without one).
    pub fn learner_summary(&self) -> LearnerSummary {
        let (Some(layer), Some(r)) = (self.learned.as_ref(), self.learner_report()) else {
            return LearnerSummary::default();
        };
        LearnerSummary {
            enabled: 1,
            pairs: r.pairs,
            learned: r.learned,
            effective_pairs: r.effective_pairs,
            holdout_mae: r.holdout_mae,
            holdout_coverage_2sigma: r.holdout_coverage_2sigma,
            calibration: r.calibration,
            cells_predicted: (0..self.states.len()).filter(|&s| layer.friction(s).is_some()).count() as u32,
            reserved: 0,
        }
    }

    /// The class-keyed friction (mean, variance, provenance) slot `slot` would publish at
    /// `now_ns` without the learner: the shadow the learner is measured against.
    pub fn class_keyed_friction(&self, slot: usize, now_ns: u64, p: &FusionParams) -> crate::contact::CellFriction {
        let state = &self.states[slot];
        let model_var = friction_std_at(state, now_ns, &self.calibrated(p)).powi(2);
        let model = (state.friction_mean, model_var);
        let (mean, var) = self.condition_of(slot).map_or(model, |c| c.model_friction(model));
        self.contacts.cell_friction(state, (mean, var), now_ns, None)
    }

    /// Cell states in slot order.
    pub fn states(&self) -> &[CellState] {
        &self.states
    }

    /// The contact layer, for a snapshot restore.
    pub fn contacts_mut(&mut self) -> &mut ContactLayer {
        &mut self.contacts
    }

    /// Fuses a contact measurement into the cell under it (scaled by its source's trust);
    /// false when the point is outside the window.
    pub fn fuse_contact(&mut self, m: &ContactMeasurement) -> bool {
        let cell = self.window.world_cell(m.x, m.y);
        let Some(slot) = self.window.slot(cell) else { return false };
        self.contacts.fuse(&mut self.states[slot], cell, m);
        self.mark_changed(slot);
        true
    }

    /// Pairs the driven cells that settled by `now_ns` (see [`ContactLayer::settle`]); the
    /// learner learns each pair.
    pub fn settle_contacts(&mut self, now_ns: u64) {
        let (window, learned, conditions) = (&self.window, &mut self.learned, &self.conditions);
        self.contacts.settle(
            now_ns,
            &mut self.states,
            |c| window.slot(c),
            |slot, cell, state, measured| {
                if let Some(layer) = learned.as_mut() {
                    let prior = learner_prior(conditions.as_ref(), slot, state);
                    layer.learn(slot, cell, state, prior, measured, now_ns);
                }
            },
        );
    }

    /// Brings the learner to `now_ns` and refreshes the learned friction of the changed
    /// cells and of a slice of the others (those it moved count as changed).
    pub fn refresh_learned(&mut self, now_ns: u64) {
        let Some(layer) = self.learned.as_mut() else { return };
        let moved = &mut self.moved;
        moved.clear();
        let changed = self.changed.iter().map(|&s| s as usize);
        let conditions = self.conditions.as_ref();
        let states = &self.states;
        layer.refresh(
            now_ns,
            states,
            changed,
            |slot| learner_prior(conditions, slot, &states[slot]),
            |slot| {
                moved.push(slot);
            },
        );
        for i in 0..self.moved.len() {
            self.mark_changed(self.moved[i]);
        }
    }

    /// The condition estimator's cycle at `now_ns` (after a frame's views): every observed
    /// cell's published condition from its views, its wheels and its neighbours; the cells
    /// whose condition moved notably are marked changed.
    pub fn refresh_conditions(&mut self, now_ns: u64) {
        let Some(layer) = self.conditions.as_mut() else { return };
        let moved = &mut self.moved;
        moved.clear();
        layer.refresh(now_ns, &self.window, &self.states, &self.contacts, |slot| moved.push(slot));
        for i in 0..self.moved.len() {
            self.mark_changed(self.moved[i]);
        }
    }

    fn condition_of(&self, slot: usize) -> Option<&FusedCondition> {
        self.conditions.as_ref().and_then(|c| c.published(slot))
    }

    fn layers(&self, slot: usize) -> CellLayers<'_> {
        CellLayers {
            contacts: &self.contacts,
            learned: self.learned_friction(slot),
            condition: self.condition_of(slot),
        }
    }

    fn mark_changed(&mut self, slot: usize) {
        if !self.is_changed[slot] {
            self.is_changed[slot] = true;
            self.changed.push(slot as u32);
        }
    }

    /// The window.
    pub fn window(&self) -> &Window {
        &self.window
    }

    /// Bands per cell.
    pub fn bands(&self) -> usize {
        self.bands
    }

    /// Moves the window to centre on (x, y); cells that leave are cleared. Only the slots of
    /// observed cells count as changed: an unobserved cell leaves its slot exactly as the
    /// entering cell finds it (empty state, zero spectrum), so a planner's copy needs no
    /// update for it.
    pub fn recentre(&mut self, x: f64, y: f64) {
        let origin = self.window.centred_origin(x, y);
        let (states, mean, var, b) = (&mut self.states, &mut self.spectrum_mean, &mut self.spectrum_var, self.bands);
        let (changed, is_changed, learned) = (&mut self.changed, &mut self.is_changed, &mut self.learned);
        let conditions = &mut self.conditions;
        self.window.move_to(origin, |slot| {
            if let Some(layer) = learned.as_mut() {
                layer.clear_slot(slot);
            }
            if let Some(layer) = conditions.as_mut() {
                layer.clear_slot(slot);
            }
            if !states[slot].is_observed() && states[slot].measurements == 0 {
                return;
            }
            states[slot] = CellState::EMPTY;
            mean[slot * b..(slot + 1) * b].fill(0.0);
            var[slot * b..(slot + 1) * b].fill(UNKNOWN_BAND_VARIANCE);
            if !is_changed[slot] {
                is_changed[slot] = true;
                changed.push(slot as u32);
            }
        });
    }

    /// The map's friction calibration (κ, [`crate::calibration`]).
    pub fn calibration(&self) -> &FrictionCalibration {
        &self.calibration
    }

    /// `p` with the map's running calibration in place of the configured one.
    fn calibrated(&self, p: &FusionParams) -> FusionParams {
        self.calibration.applied(p)
    }

    /// What the map knows of world cell `cell` at `now_ns`; `None` when it is outside the
    /// window.
    pub fn facts(&self, cell: (i64, i64), now_ns: u64, p: &FusionParams) -> Option<CellFacts> {
        let s = &self.states[self.window.slot(cell)?];
        Some(CellFacts {
            observations: s.observations,
            age_ns: now_ns.saturating_sub(s.last_ns),
            friction_std: friction_std_at(s, now_ns, &self.calibrated(p)),
        })
    }

    /// Fuses one observation into world cell `cell`; `None` when it is outside the window.
    pub fn fuse(
        &mut self,
        cell: (i64, i64),
        obs: &Observation,
        p: &FusionParams,
        novelty: &Novelty,
        noise: Option<&SpectralNoise>,
    ) -> Option<FuseOutcome> {
        let slot = self.window.slot(cell)?;
        let b = self.bands;
        let range = slot * b..(slot + 1) * b;
        let p = &self.calibrated(p);
        let outcome = fusion::fuse(
            &mut self.states[slot],
            &mut self.spectrum_mean[range.clone()],
            &mut self.spectrum_var[range],
            obs,
            p,
            novelty,
            noise,
        );
        self.calibration.observe_outcome(&outcome);
        if let Some(layer) = self.learned.as_mut() {
            layer.observe(slot, cell, obs.embedding, outcome.shifted, obs.stamp_ns);
        }
        if let Some(layer) = self.conditions.as_mut() {
            layer.observe(slot, obs);
        }
        self.mark_changed(slot);
        Some(outcome)
    }

    /// Writes every cell, as seen at `now_ns`, in ring (storage) order into `out` (length =
    /// cells): slot `rem(gy, height) * width + rem(gx, width)` for world cell (gx, gy).
    pub fn write_cells(&self, out: &mut [MaybeUninit<Cell>], now_ns: u64, stale_after_ns: u64, p: &FusionParams) {
        let p = &self.calibrated(p);
        for (slot, (state, d)) in self.states.iter().zip(out).enumerate() {
            let mut cell = Cell::UNOBSERVED;
            to_cell(state, now_ns, stale_after_ns, p, &self.layers(slot), &mut cell);
            d.write(cell);
        }
    }

    /// Slot `slot`'s learned friction (mean, variance), if the learner has one for it.
    fn learned_friction(&self, slot: usize) -> Option<(f32, f32)> {
        self.learned.as_ref().and_then(|l| l.friction(slot))
    }

    /// Writes every cell's fused spectrum, ring order, `bands` values each.
    pub fn write_spectra(&self, out: &mut [MaybeUninit<f32>]) {
        out.write_copy_of_slice(&self.spectrum_mean);
    }

    /// Cells changed since [`Self::clear_changed`].
    pub fn changed_count(&self) -> usize {
        self.changed.len()
    }

    /// Ring slots of the cells changed since [`Self::clear_changed`].
    pub fn changed_slots(&self) -> impl Iterator<Item = usize> + '_ {
        self.changed.iter().map(|&s| s as usize)
    }

    /// Writes the changed cells, with their spectra, as updates into `out` (length =
    /// [`Self::changed_count`]); indices are ring slots, as in [`Self::write_cells`].
    pub fn write_updates(&self, out: &mut [MaybeUninit<CellUpdate>], stale_after_ns: u64, p: &FusionParams) {
        let (b, p) = (self.bands, &self.calibrated(p));
        for (dst, &slot) in out.iter_mut().zip(&self.changed) {
            let i = slot as usize;
            let mut update = CellUpdate { index: slot, ..Default::default() };
            to_cell(&self.states[i], self.stamp_ns, stale_after_ns, p, &self.layers(i), &mut update.cell);
            update.spectrum[..b].copy_from_slice(&self.spectrum_mean[i * b..(i + 1) * b]);
            dst.write(update);
        }
    }

    /// Forgets which cells changed.
    pub fn clear_changed(&mut self) {
        for &slot in &self.changed {
            self.is_changed[slot as usize] = false;
        }
        self.changed.clear();
    }

    /// The planner view, spectrum and per-band std of world cell `cell`.
    pub fn lookup(
        &self,
        cell: (i64, i64),
        stale_after_ns: u64,
        p: &FusionParams,
        spectrum: &mut [f32],
        std: &mut [f32],
    ) -> Option<Cell> {
        let slot = self.window.slot(cell)?;
        let b = self.bands;
        spectrum[..b].copy_from_slice(&self.spectrum_mean[slot * b..(slot + 1) * b]);
        for (s, v) in std[..b].iter_mut().zip(&self.spectrum_var[slot * b..(slot + 1) * b]) {
            *s = v.max(0.0).sqrt();
        }
        let mut cell_out = Cell::UNOBSERVED;
        let p = &self.calibrated(p);
        to_cell(&self.states[slot], self.stamp_ns, stale_after_ns, p, &self.layers(slot), &mut cell_out);
        Some(cell_out)
    }

    /// Cells observed at least once, and the age (ms) of each observed cell into `ages`.
    pub fn coverage(&self, ages: &mut Vec<f32>) -> u32 {
        ages.clear();
        for s in self.states.iter().filter(|s| s.observations > 0) {
            ages.push(self.stamp_ns.saturating_sub(s.last_ns) as f32 / 1e6);
        }
        ages.len() as u32
    }

    /// Raw parts for the snapshot writer: states, spectrum means, spectrum variances.
    pub fn parts(&self) -> (&[CellState], &[f32], &[f32]) {
        (&self.states, &self.spectrum_mean, &self.spectrum_var)
    }

    /// Replaces the whole state (snapshot restore); lengths must match this map's size.
    pub fn restore(&mut self, origin: (i64, i64), states: Vec<CellState>, mean: Vec<f32>, var: Vec<f32>) {
        assert_eq!(states.len(), self.states.len());
        assert_eq!(mean.len(), self.spectrum_mean.len());
        assert_eq!(var.len(), self.spectrum_var.len());
        self.window =
            Window::new(self.window.resolution(), self.window.width() as u32, self.window.height() as u32, origin);
        self.states = states;
        self.spectrum_mean = mean;
        self.spectrum_var = var;
    }
}

/// The model friction the friction learner takes as its prior for cell `state` at `slot`:
/// following the estimator's condition, or the model's own without it.
fn learner_prior(conditions: Option<&ConditionLayer>, slot: usize, state: &CellState) -> f32 {
    conditions.map_or(state.friction_mean, |layer| layer.learner_prior(slot, state))
}

#[cfg(test)]
mod tests {
    use super::*;
    use terraspec_core::config::raw::RawFusion;

    /// A 7 × 5 map whose cells each hold a distinct spectrum and friction, after a move
    /// that wraps its storage in both axes.
    fn wrapped_map(p: &FusionParams) -> TerrainMap {
        let bands = 3;
        let mut map = TerrainMap::new(&RawMap { resolution: 1.0, width: 7, height: 5 }, bands);
        map.recentre(5.0, -2.0);
        let probs = [0.5, 0.5];
        let (ox, oy) = map.window().origin();
        for y in 0..5 {
            for x in 0..7 {
                let v = (y * 7 + x) as f32 / 40.0;
                let spectrum = [v, v + 0.01, v + 0.02];
                let obs = Observation {
                    stamp_ns: 1_000,
                    quality: 1.0,
                    spectrum: &spectrum,
                    class_probs: &probs,
                    condition_probs: &[],
                    friction_mean: 0.1 + v,
                    friction_log_var: -4.0,
                    embedding: &[],
                };
                map.fuse((ox + x, oy + y), &obs, p, &Novelty::Prototypes(Vec::new()), None);
            }
        }
        map.stamp_ns = 1_000;
        map
    }

    #[test]
    fn whole_map_writes_follow_ring_order_across_the_wrap() {
        let p = FusionParams::from(&RawFusion::default());
        let map = wrapped_map(&p);
        let (w, b) = (map.window().width(), map.bands());
        assert_ne!(map.window().origin().0.rem_euclid(w as i64), 0, "the move must wrap x");
        let mut cells = vec![MaybeUninit::<Cell>::uninit(); map.window().len()];
        let mut spectra = vec![MaybeUninit::<f32>::uninit(); map.window().len() * b];
        map.write_cells(&mut cells, map.stamp_ns, u64::MAX, &p);
        map.write_spectra(&mut spectra);
        let (mut spectrum, mut std) = (vec![0.0; b], vec![0.0; b]);
        for i in 0..map.window().len() {
            let c = map.window().world_of_slot(i);
            let want = map.lookup(c, u64::MAX, &p, &mut spectrum, &mut std).unwrap();
            // SAFETY: write_cells initialises every element.
            let cell = unsafe { cells[i].assume_init() };
            // SAFETY: write_spectra initialises every element.
            let got = unsafe { spectra[i * b..(i + 1) * b].assume_init_ref() };
            assert_eq!(cell, want, "cell {i}");
            assert_eq!(got, &spectrum[..], "spectrum of cell {i}");
        }
    }
}
