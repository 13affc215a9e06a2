//! The terrain map: the rolling window's cell states and fused spectra, and their
//! planner-facing views. The top floor of `map/`: it puts the filters, the contact layer and
//! the planner-facing cell to work on every cell of the window.

use std::mem::MaybeUninit;

use terraspec_ipc::correction::LearnerSummary;
use terraspec_ipc::evidence::{EvidenceCell, RemoteRejection};
use terraspec_ipc::map::{Cell, CellUpdate};
use terraspec_ipc::MAX_BANDS;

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
use crate::remote::entry::{merge_spectrum, to_evidence, RemoteEntry};
use crate::remote::{MessageId, RemoteLayer};
use crate::spectral_noise::SpectralNoise;
use crate::window::Window;

/// Band variance of a cell that was never observed: reflectance is somewhere in [0, 1].
const UNKNOWN_BAND_VARIANCE: f32 = 1.0;

/// A cell's own evidence changed (a view, a contact, the learner or the estimator).
const OWN_CHANGE: u8 = 1;
/// Only another robot's word on it changed.
const REMOTE_CHANGE: u8 = 2;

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
    /// Per slot, what changed it since the last message ([`OWN_CHANGE`], [`REMOTE_CHANGE`]
    /// bits; 0: unchanged).
    changed_by: Vec<u8>,
    contacts: ContactLayer,
    /// Friction learned by appearance, for a model with an embedding.
    learned: Option<LearnedLayer>,
    /// Slots the last learner or condition refresh moved notably, to mark changed (reused).
    moved: Vec<usize>,
    conditions: Option<ConditionLayer>,
    /// Other robots' words on the window's cells, kept apart from the own state.
    remote: Option<RemoteLayer>,
    /// Slots a remote message forgot (reused).
    forgotten: Vec<usize>,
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
            changed_by: vec![0; n],
            contacts: ContactLayer::new(ContactParams::new(&RawContact::default()), 0, 0),
            learned: None,
            moved: Vec::new(),
            conditions: None,
            remote: None,
            forgotten: Vec::new(),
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

    /// The map with remote layer `remote` (`None`: other robots' evidence is not taken).
    pub fn with_remote(mut self, remote: Option<RemoteLayer>) -> TerrainMap {
        self.remote = remote;
        self
    }

    /// The remote layer, if any.
    pub fn remote(&self) -> Option<&RemoteLayer> {
        self.remote.as_ref()
    }

    /// Takes one remote message's `cells` (validated by the caller; `spectra`: they carry
    /// spectra of this map's bands) from robot `id.robot`, trusted `trust`, at map time
    /// `now_ns`: each cell in the window replaces the robot's
    /// earlier word on it (unless that came from a later message) and is marked changed; a
    /// settled measurement of the sender's wheels teaches the friction learner once per
    /// drive ([`RemoteLayer::teach`]).
    /// Returns the cells taken and those outside the window, or why the message was refused ([`RemoteLayer::admit`]).
    pub fn fuse_remote(
        &mut self,
        id: &MessageId<'_>,
        cells: &[EvidenceCell],
        spectra: bool,
        trust: f32,
        now_ns: u64,
    ) -> Result<(u32, u32), RemoteRejection> {
        let Some(layer) = self.remote.as_mut() else { return Ok((0, cells.len() as u32)) };
        self.forgotten.clear();
        let row = layer.admit(id, &mut self.forgotten)?;
        let (mut taken, mut outside) = (0, 0);
        let cap = layer.evidence_cap();
        for cell in cells {
            let world = (i64::from(cell.gx), i64::from(cell.gy));
            let Some(slot) = self.window.slot(world) else {
                outside += 1;
                continue;
            };
            let entry = RemoteEntry::from_evidence(cell, now_ns, trust, cap, id.sequence);
            let spectrum = spectra.then(|| &cell.spectrum[..self.bands.min(cell.spectrum.len())]);
            if !layer.put(slot, row, entry, spectrum) {
                continue;
            }
            taken += 1;
            mark(&mut self.changed, &mut self.changed_by, slot, REMOTE_CHANGE);
            // Friction another robot's wheels measured teaches the learner too, on this
            // robot's own appearance of the cell (a no-op for a cell it never saw).
            let Some(learned) = self.learned.as_mut().filter(|l| l.has_appearance(slot)) else { continue };
            if let Some(friction) = layer.teach(slot, row, now_ns) {
                let state = &self.states[slot];
                let prior = learner_prior(self.conditions.as_ref(), slot, state);
                learned.learn(slot, world, state, prior, friction, now_ns);
            }
        }
        self.mark_forgotten();
        Ok((taken, outside))
    }

    /// Forgets every word of robot `name` (it left, or restarts); its cells are marked
    /// changed. False when the map held nothing from it.
    pub fn forget_remote(&mut self, name: &str) -> bool {
        let Some(layer) = self.remote.as_mut() else { return false };
        self.forgotten.clear();
        let found = layer.forget(name, &mut self.forgotten);
        self.mark_forgotten();
        found
    }

    fn mark_forgotten(&mut self) {
        for i in 0..self.forgotten.len() {
            self.mark(self.forgotten[i], REMOTE_CHANGE);
        }
    }

    /// Writes the map's **own** evidence (no remote word merged) of the cells its own
    /// evidence changed (`all` false: a cell changed only by another robot's word is not
    /// its own news, and re-sending it would bounce between robots) or of every cell (`all`
    /// true) that holds any, as seen at `now_ns`, into `out`; returns how many it wrote (at
    /// most `out.len()`).
    pub fn write_own_evidence(
        &self,
        out: &mut [MaybeUninit<EvidenceCell>],
        all: bool,
        now_ns: u64,
        stale_after_ns: u64,
        p: &FusionParams,
    ) -> usize {
        let p = &self.calibrated(p);
        if all {
            self.write_own_words(out, 0..self.states.len(), now_ns, stale_after_ns, p)
        } else {
            let own = self.changed.iter().map(|&s| s as usize).filter(|&s| self.changed_by[s] & OWN_CHANGE != 0);
            self.write_own_words(out, own, now_ns, stale_after_ns, p)
        }
    }

    /// Writes the own evidence of `slots` that hold any into `out` (`p` calibrated).
    fn write_own_words(
        &self,
        out: &mut [MaybeUninit<EvidenceCell>],
        slots: impl Iterator<Item = usize>,
        now_ns: u64,
        stale_after_ns: u64,
        p: &FusionParams,
    ) -> usize {
        let mut written = 0;
        for slot in slots.filter(|&s| self.states[s].holds_evidence()) {
            if written == out.len() {
                break;
            }
            let state = &self.states[slot];
            let mut cell = Cell::UNOBSERVED;
            to_cell(state, now_ns, stale_after_ns, p, &self.own_layers(slot), &mut cell);
            let spectrum = &self.spectrum_mean[slot * self.bands..(slot + 1) * self.bands];
            if let Some(word) = to_evidence(&cell, self.window.world_of_slot(slot), spectrum, now_ns) {
                out[written].write(word);
                written += 1;
            }
        }
        written
    }

    /// Slots holding own evidence (what [`Self::write_own_evidence`] writes with `all`).
    pub fn own_evidence_count(&self) -> usize {
        self.states.iter().filter(|s| s.holds_evidence()).count()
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

    /// The condition estimator's cycle at `now_ns` (after a frame's views): the published
    /// condition from their views, wheels and neighbours of the changed cells, those whose
    /// neighbourhood moved and a slice of the others; the cells whose condition moved
    /// notably are marked changed.
    pub fn refresh_conditions(&mut self, now_ns: u64) {
        let Some(layer) = self.conditions.as_mut() else { return };
        let moved = &mut self.moved;
        moved.clear();
        let changed = self.changed.iter().map(|&s| s as usize);
        layer.refresh(now_ns, &self.window, &self.states, &self.contacts, changed, |slot| moved.push(slot));
        for i in 0..self.moved.len() {
            self.mark_changed(self.moved[i]);
        }
    }

    fn condition_of(&self, slot: usize) -> Option<&FusedCondition> {
        self.conditions.as_ref().and_then(|c| c.published(slot))
    }

    /// Every layer's word on slot `slot`, other robots' included.
    fn layers(&self, slot: usize) -> CellLayers<'_> {
        CellLayers { remote: self.remote.as_ref().map(|r| (r, slot)), ..self.own_layers(slot) }
    }

    /// The layers of the map's own evidence on slot `slot`.
    fn own_layers(&self, slot: usize) -> CellLayers<'_> {
        CellLayers {
            contacts: &self.contacts,
            learned: self.learned_friction(slot),
            condition: self.condition_of(slot),
            remote: None,
        }
    }

    /// Marks slot `slot` changed by its own evidence.
    fn mark_changed(&mut self, slot: usize) {
        self.mark(slot, OWN_CHANGE);
    }

    fn mark(&mut self, slot: usize, by: u8) {
        mark(&mut self.changed, &mut self.changed_by, slot, by);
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
    /// observed cells (own or remote) count as changed: an unobserved cell leaves its slot exactly as the
    /// entering cell finds it (empty state, zero spectrum), so a planner's copy needs no
    /// update for it.
    pub fn recentre(&mut self, x: f64, y: f64) {
        let origin = self.window.centred_origin(x, y);
        let (states, mean, var, b) = (&mut self.states, &mut self.spectrum_mean, &mut self.spectrum_var, self.bands);
        let (changed, changed_by, learned) = (&mut self.changed, &mut self.changed_by, &mut self.learned);
        let (conditions, remote) = (&mut self.conditions, &mut self.remote);
        self.window.move_to(origin, |slot| {
            let had_words = remote.as_mut().is_some_and(|layer| {
                let had = layer.has_words(slot);
                layer.clear_slot(slot);
                had
            });
            if let Some(layer) = learned.as_mut() {
                layer.clear_slot(slot);
            }
            if let Some(layer) = conditions.as_mut() {
                layer.clear_slot(slot);
            }
            if !states[slot].holds_evidence() && !had_words {
                return;
            }
            states[slot] = CellState::EMPTY;
            mean[slot * b..(slot + 1) * b].fill(0.0);
            var[slot * b..(slot + 1) * b].fill(UNKNOWN_BAND_VARIANCE);
            mark(changed, changed_by, slot, OWN_CHANGE);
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

    /// Writes every cell's published spectrum (its own, other robots' merged in where they
    /// shared one), ring order, `bands` values each.
    pub fn write_spectra(&self, out: &mut [MaybeUninit<f32>]) {
        out.write_copy_of_slice(&self.spectrum_mean);
        let (Some(layer), b) = (self.remote.as_ref(), self.bands) else { return };
        let mut merged = [0.0; MAX_BANDS];
        for slot in (0..self.states.len()).filter(|&s| layer.spectra(s).next().is_some()) {
            self.published_spectrum(slot, &mut merged);
            out[slot * b..(slot + 1) * b].write_copy_of_slice(&merged[..b]);
        }
    }

    /// Slot `slot`'s published spectrum into `out` (`bands` values): its own fused spectrum,
    /// with the spectra other robots shared averaged in by the class probabilities' weights
    /// ([`merge_spectrum`]).
    fn published_spectrum(&self, slot: usize, out: &mut [f32]) {
        let b = self.bands;
        out[..b].copy_from_slice(&self.spectrum_mean[slot * b..(slot + 1) * b]);
        let Some(layer) = self.remote.as_ref() else { return };
        let own: f32 = self.states[slot].class_evidence.iter().sum();
        let params = layer.merge_params(0.0);
        merge_spectrum(&mut out[..b], own, layer.spectra(slot), self.stamp_ns, &params);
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
            self.published_spectrum(i, &mut update.spectrum[..b]);
            dst.write(update);
        }
    }

    /// Forgets which cells changed.
    pub fn clear_changed(&mut self) {
        for &slot in &self.changed {
            self.changed_by[slot as usize] = 0;
        }
        self.changed.clear();
    }

    /// The planner view, published spectrum and per-band std of world cell `cell` (the std
    /// is the own fused spectrum's: other robots share no band variances, so a cell known
    /// only from them reports the unknown band std, 1).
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
        self.published_spectrum(slot, spectrum);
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

/// Marks `slot` changed by `by` ([`OWN_CHANGE`], [`REMOTE_CHANGE`]), listing it once.
fn mark(changed: &mut Vec<u32>, changed_by: &mut [u8], slot: usize, by: u8) {
    if changed_by[slot] == 0 {
        changed.push(slot as u32);
    }
    changed_by[slot] |= by;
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

    /// Another robot's word on the window's origin cell: seen 10 ms ago with 4 views'
    /// evidence, friction `mean` ± `std`.
    fn word_at_origin(map: &TerrainMap, mean: f32, std: f32) -> EvidenceCell {
        let (ox, oy) = map.window().origin();
        EvidenceCell {
            gx: ox as i32,
            gy: oy as i32,
            friction_mean: mean,
            friction_std: std,
            evidence: 4.0,
            observed_age_ms: 10,
            ..Default::default()
        }
    }

    #[test]
    fn another_robots_word_goes_out_in_the_published_cell_but_never_as_own_evidence() {
        use crate::remote::{MessageId, RemoteSettings};
        use terraspec_ipc::evidence::EvidenceKind;
        let p = FusionParams::from(&RawFusion::default());
        let map = wrapped_map(&p);
        let slots = map.window().len();
        let settings = RemoteSettings { max_robots: 2, age_scale_s: 120.0, evidence_cap: 4.0 };
        let mut map = map.with_remote(Some(RemoteLayer::new(slots, 3, settings)));
        let mut own = vec![MaybeUninit::<EvidenceCell>::uninit(); slots];
        assert_eq!(map.write_own_evidence(&mut own, false, map.stamp_ns, u64::MAX, &p), slots, "every cell was fused");
        // SAFETY: write_own_evidence initialised the first `slots` elements.
        let first = unsafe { own[0].assume_init() };
        let slot = map.window().slot((i64::from(first.gx), i64::from(first.gy))).unwrap();
        let fused = &map.parts().1[slot * 3..slot * 3 + 3];
        let shared: Vec<f32> = first.spectrum[..3].iter().map(|q| terraspec_ipc::evidence::reflectance(*q)).collect();
        assert!(shared.iter().zip(fused).all(|(s, f)| (s - f).abs() <= 0.5 / 255.0 + 1e-6), "{shared:?} vs {fused:?}");
        map.clear_changed();
        let mut word = EvidenceCell { measured_evidence: 3.0, measured_age_ms: 10, ..word_at_origin(&map, 0.9, 0.01) };
        word.class_probs[..2].copy_from_slice(&[1.0, 0.0]);
        word.provenance = terraspec_ipc::map::provenance::SEEN | terraspec_ipc::map::provenance::MEASURED;
        let id = MessageId { robot: "b", epoch: 1, sequence: 1, kind: EvidenceKind::Update, part: 0 };
        assert_eq!(map.fuse_remote(&id, &[word], false, 1.0, map.stamp_ns), Ok((1, 0)));
        assert_eq!(map.changed_count(), 1);
        assert_eq!(map.write_own_evidence(&mut own, false, map.stamp_ns, u64::MAX, &p), 0, "an echo");
        let mut updates = vec![MaybeUninit::<CellUpdate>::uninit(); 1];
        map.write_updates(&mut updates, u64::MAX, &p);
        // SAFETY: write_updates initialises every element.
        let cell = unsafe { updates[0].assume_init() }.cell;
        assert_ne!(cell.provenance & terraspec_ipc::map::provenance::REMOTE, 0);
        assert!(cell.friction_mean > 0.5, "the measured remote friction moved it: {}", cell.friction_mean);
        // The own evidence of the cell is still its own.
        assert_eq!(map.write_own_evidence(&mut own, true, map.stamp_ns, u64::MAX, &p), slots);
    }

    #[test]
    fn a_shared_spectrum_is_published_for_a_cell_only_another_robot_saw() {
        use crate::remote::{MessageId, RemoteSettings};
        use terraspec_ipc::evidence::EvidenceKind;
        let p = FusionParams::from(&RawFusion::default());
        let settings = RemoteSettings { max_robots: 2, age_scale_s: 120.0, evidence_cap: 4.0 };
        let mut map = TerrainMap::new(&RawMap { resolution: 1.0, width: 3, height: 2 }, 3)
            .with_remote(Some(RemoteLayer::new(6, 3, settings)));
        let (ox, oy) = map.window().origin();
        let mut word =
            EvidenceCell { provenance: terraspec_ipc::map::provenance::SEEN, ..word_at_origin(&map, 0.5, 0.1) };
        word.class_probs[..2].copy_from_slice(&[0.0, 1.0]);
        word.spectrum[..3].copy_from_slice(&[51, 102, 204]);
        let want = [0.2, 0.4, 0.8];
        let close = |got: &[f32]| got.iter().zip(&want).all(|(g, w)| (g - w).abs() < 1e-6);
        let id = |sequence| MessageId { robot: "b", epoch: 1, sequence, kind: EvidenceKind::Update, part: 0 };
        // Shared without its spectrum (the sender's fleet process keeps spectra off): nothing.
        map.fuse_remote(&id(1), &[word], false, 1.0, map.stamp_ns).unwrap();
        let (mut spectrum, mut std) = ([0.0; 3], [0.0; 3]);
        map.lookup((ox, oy), u64::MAX, &p, &mut spectrum, &mut std).unwrap();
        assert_eq!(spectrum, [0.0; 3]);
        map.clear_changed();
        map.fuse_remote(&id(2), &[word], true, 1.0, map.stamp_ns).unwrap();
        let mut updates = vec![MaybeUninit::<CellUpdate>::uninit(); 1];
        map.write_updates(&mut updates, u64::MAX, &p);
        // SAFETY: write_updates initialises every element.
        let update = unsafe { updates[0].assume_init() };
        assert!(close(&update.spectrum[..3]), "{:?}", &update.spectrum[..3]);
        let cell = map.lookup((ox, oy), u64::MAX, &p, &mut spectrum, &mut std).unwrap();
        assert!(close(&spectrum), "{spectrum:?}");
        assert_eq!(std, [1.0; 3], "no band variance is shared: unknown");
        assert_eq!(cell.class_id, 1);
        let mut all = vec![MaybeUninit::<f32>::uninit(); 6 * 3];
        map.write_spectra(&mut all);
        // SAFETY: write_spectra initialises every element.
        let all: Vec<f32> = all.iter().map(|v| unsafe { v.assume_init() }).collect();
        let slot = update.index as usize;
        assert!(close(&all[slot * 3..slot * 3 + 3]));
        assert_eq!(all.iter().filter(|v| **v != 0.0).count(), 3, "other cells untouched");
    }

    #[test]
    fn another_robots_settled_wheel_measurement_teaches_the_learner_once_per_drive() {
        use crate::learner::{FrictionLearner, LearnerParams};
        use crate::remote::{MessageId, RemoteSettings};
        use terraspec_core::config::raw::RawLearner;
        use terraspec_ipc::evidence::EvidenceKind;
        use terraspec_ipc::map::provenance;
        let p = FusionParams::from(&RawFusion::default());
        let params = LearnerParams::new(&RawLearner { warmup_views: 1, ..RawLearner::default() });
        let learner = FrictionLearner::new(params, 3, 2).expect("an embedding");
        let settings = RemoteSettings { max_robots: 2, age_scale_s: 120.0, evidence_cap: 4.0 };
        let mut map = TerrainMap::new(&RawMap { resolution: 1.0, width: 3, height: 2 }, 3)
            .with_learned(Some(LearnedLayer::new(learner, 6, 6)))
            .with_remote(Some(RemoteLayer::new(6, 3, settings)));
        let (ox, oy) = map.window().origin();
        let seen = (ox, oy);
        let obs = Observation {
            stamp_ns: 1_000,
            quality: 1.0,
            spectrum: &[0.2, 0.3, 0.4],
            class_probs: &[0.5, 0.5],
            condition_probs: &[],
            friction_mean: 0.6,
            friction_log_var: -4.0,
            embedding: &[0.1, 0.2, 0.3],
        };
        map.fuse(seen, &obs, &p, &Novelty::Prototypes(Vec::new()), None).unwrap();
        let word = |gx: i64, gy: i64, measured_age_ms: u32| {
            let mut w = EvidenceCell {
                gx: gx as i32,
                gy: gy as i32,
                friction_mean: 0.2,
                friction_std: 0.02,
                evidence: 2.0,
                measured_evidence: 3.0,
                observed_age_ms: 10,
                measured_age_ms,
                ..Default::default()
            };
            w.class_probs[..2].copy_from_slice(&[0.5, 0.5]);
            w.provenance = provenance::SEEN | provenance::MEASURED;
            w
        };
        let now = 10_000_000_000;
        let learned = |map: &TerrainMap| map.learner_report().unwrap().learned;
        let id = |sequence| MessageId { robot: "b", epoch: 1, sequence, kind: EvidenceKind::Update, part: 0 };
        // Still under the sender's wheels: not yet.
        map.fuse_remote(&id(1), &[word(seen.0, seen.1, 200)], false, 1.0, now).unwrap();
        assert_eq!(learned(&map), 0);
        // Settled: taught once, however often the word comes again.
        map.fuse_remote(&id(2), &[word(seen.0, seen.1, 2_000)], false, 1.0, now).unwrap();
        map.fuse_remote(&id(3), &[word(seen.0, seen.1, 2_001)], false, 1.0, now + 1_000_000).unwrap();
        assert_eq!(learned(&map), 1);
        // A cell this robot never saw has no appearance to learn on.
        map.fuse_remote(&id(4), &[word(seen.0 + 1, seen.1, 2_000)], false, 1.0, now).unwrap();
        assert_eq!(learned(&map), 1);
        // Another drive over the seen cell, later: taught again.
        map.fuse_remote(&id(5), &[word(seen.0, seen.1, 2_000)], false, 1.0, now + 5_000_000_000).unwrap();
        assert_eq!(learned(&map), 2);
    }
}
