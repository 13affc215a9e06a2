//! The map's condition estimator (`docs/perception.md`, "Conditions"): per
//! cell a hidden Markov model over the model's conditions, fed by the cell's change of
//! brightness against its own reference (at each frame's end), judged at each cycle with
//! the head's fused probabilities, the wheels' friction and the observed neighbours
//! ([`ConditionLayer::refresh`]). A cycle re-judges the cells with new evidence, those whose
//! neighbourhood moved and a slice of the others, so its cost follows what changed, not the
//! map's size.
//!
//! Only the change accumulates in the hidden Markov model: its views are relative to the
//! cell's own past, so their errors are nearly independent. The head's views of one cell
//! share their error (the same surface under the same light), so its fused probabilities
//! count as `condition.head-weight` views however many it fused. The head's, the wheels'
//! and the neighbourhood's factors are recomputed each cycle from what they hold now and
//! never fed back, so evidence does not echo between neighbours: a cell's neighbourhood
//! reads its neighbours' own evidence (change, head, wheels), never their published
//! (neighbour-informed) conditions. The published condition, its age and which evidence
//! decided it come out as a [`FusedCondition`], with the factor by which the model's
//! friction follows it.

pub mod evidence;
pub mod label_shift;
pub mod slot_set;

use terraspec_core::config::raw::RawCondition;
use terraspec_ipc::map::{condition_evidence, NO_CONDITION};
use terraspec_ipc::MAX_CONDITIONS;

use crate::cell::{seconds_between, CellState, Observation};
use crate::contact::ContactLayer;
use crate::window::Window;
use evidence::{favours, update, EvidenceParams, Likelihood};
use slot_set::SlotSet;

/// A cell published this confidently takes the view's brightness as its reference.
const CONFIDENT: f32 = 0.8;

/// Views a brightness reference averages at most (its mean follows slow drift beyond).
const REFERENCE_VIEWS: u32 = 20;

/// Width of the interval of log-brightness changes whose densest place is a frame's offset.
const OFFSET_WINDOW: f32 = 0.2;

/// Views with a reference a frame needs before its offset can be found.
const MIN_FRAME_PATCHES: usize = 6;

/// Layout version of [`ConditionLayer::to_words`].
const WORDS_VERSION: u16 = 1;

/// A published probability that moved by more than this republishes the cell.
const NOTABLE_CHANGE: f32 = 0.05;

/// A source whose evidence favours the published condition by more than 2 : 1 decided it.
const DECIDING_RATIO: f32 = 2.0;

/// A cell not due this cycle is re-fused when, since it was last judged, its neighbourhood's
/// factor moved by more than this as it bears on the probabilities it came to
/// ([`evidence::EvidenceParams::neighbours_drift`]), or its count of neighbours changed:
/// otherwise what it publishes would move by less than twice this, under [`NOTABLE_CHANGE`].
const NEIGHBOURS_TOLERANCE: f32 = 0.02;

/// A counted cell not due is carried forward every this many cycles (in turn by slot): the
/// drift of a few cycles (0.3 s at 10 frames/s against `condition.hold-s` of minutes) moves a
/// posterior by well under 1 %, while each carry costs the cell's cache misses.
const CARRY_EVERY: u32 = 4;

/// The condition a cell publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedCondition {
    /// Probabilities over the model's conditions.
    pub probs: [f32; MAX_CONDITIONS],
    /// The published condition: their argmax, except that a condition holds until another
    /// is `condition.switch-ratio` times as likely and (`condition.switch-needs-witness`)
    /// favoured by a source besides the head; [`NO_CONDITION`] until one first reaches
    /// `condition.decide-probability`.
    pub id: u8,
    /// Stamp since which [`Self::id`] has held (ns).
    pub since_ns: u64,
    /// [`condition_evidence`] bits of the sources that decided it.
    pub evidence: u8,
    /// The model's friction under these probabilities over its friction under the head's.
    pub friction_factor: f32,
    /// Variance the friction gains for the condition the model's friction did not assume.
    pub friction_extra_var: f32,
}

impl FusedCondition {
    /// The model's friction (mean, variance) following this condition.
    pub fn model_friction(&self, (mean, var): (f32, f32)) -> (f32, f32) {
        (mean * self.friction_factor, var * self.friction_factor.powi(2) + self.friction_extra_var)
    }
}

/// One cell's estimator state.
#[derive(Debug, Clone, Copy)]
struct Track {
    /// Posterior from the change and time; all zero before the first view.
    own: [f32; MAX_CONDITIONS],
    /// Stamp the posterior was last predicted to (ns).
    last_ns: u64,
    /// Decaying sum of the change's log likelihoods (whether it decided).
    change_llr: [f32; MAX_CONDITIONS],
    /// Log brightness relative to its frame under `reference_condition`, over `reference_views`.
    reference: f32,
    reference_condition: u8,
    reference_views: u32,
    /// What the cell published last, if anything.
    published: Option<FusedCondition>,
}

impl Track {
    const EMPTY: Track = Track {
        own: [0.0; MAX_CONDITIONS],
        last_ns: 0,
        change_llr: [0.0; MAX_CONDITIONS],
        reference: 0.0,
        reference_condition: 0,
        reference_views: 0,
        published: None,
    };

    fn has_posterior(&self) -> bool {
        self.own.iter().any(|p| *p > 0.0)
    }
}

/// A cell's own evidence as it was last judged: the head's and the wheels' factors (the
/// posterior times them, what its neighbours read of it, is kept apart: `own_probs`).
#[derive(Debug, Clone, Copy)]
struct OwnEvidence {
    head: Likelihood,
    wheels: Likelihood,
    /// The head's fused probabilities and the model's fused friction, which assumed them.
    head_probs: [f32; MAX_CONDITIONS],
    friction: f32,
}

impl OwnEvidence {
    const NONE: OwnEvidence = OwnEvidence {
        head: [1.0; MAX_CONDITIONS],
        wheels: [1.0; MAX_CONDITIONS],
        head_probs: [0.0; MAX_CONDITIONS],
        friction: 0.0,
    };
}

/// Sums over a cell's observed neighbours (itself left out) of their own probabilities,
/// then their count.
type Neighbourhood = [f32; MAX_CONDITIONS + 1];

/// What a cell was last judged with and to (kept apart from its track, small: every
/// counted cell's is read each cycle).
#[derive(Debug, Clone, Copy)]
struct Judged {
    heard: Neighbourhood,
    probs: [f32; MAX_CONDITIONS],
    /// The neighbourhood's condition shares it was judged with ([`label_shift::shares`];
    /// all zero before any): the next estimate starts from them.
    shares: [f32; MAX_CONDITIONS],
    /// With `condition.neighbour-shares`: its neighbours favoured its published condition
    /// by 2 : 1 at some judgement since it was published (only then may they witness a
    /// switch: a region that changed, not one that was seen further).
    neighbours_agreed: bool,
}

impl Judged {
    const NONE: Judged = Judged {
        heard: [0.0; MAX_CONDITIONS + 1],
        probs: [0.0; MAX_CONDITIONS],
        shares: [0.0; MAX_CONDITIONS],
        neighbours_agreed: false,
    };
}

/// Which sources the estimator uses (`[condition]`'s switches).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Sources {
    head: bool,
    change: bool,
    neighbours: bool,
    wheels: bool,
}

/// The condition estimator over the map's window.
#[derive(Debug, Clone)]
pub struct ConditionLayer {
    params: EvidenceParams,
    sources: Sources,
    hold_s: f32,
    switch_ratio: f32,
    switch_needs_witness: bool,
    frame_offset: bool,
    decide_probability: f32,
    vision_floor: f32,
    friction_follows: bool,
    /// The neighbourhood's factor from its condition shares ([`label_shift`]), not its mean.
    neighbour_shares: bool,
    /// The neighbourhood counts as at most this many independent views in its shares.
    neighbour_views: f32,
    radius: usize,
    refresh_cells: usize,
    tracks: Vec<Track>,
    /// Per slot, its own evidence as last judged.
    own: Vec<OwnEvidence>,
    /// Per slot, its posterior times its head's and wheels' factors as last judged
    /// (normalised); all zero for a cell that does not count (unobserved, no posterior).
    own_probs: Vec<[f32; MAX_CONDITIONS]>,
    /// Per slot, the neighbourhood it was last judged with and the probabilities it came to.
    judged: Vec<Judged>,
    /// The slots with a posterior.
    active: SlotSet,
    /// The last slot of the slice of cells refreshed in turn.
    cursor: usize,
    /// Every cell is due at the next cycle (after a restore).
    all_due: bool,
    /// This cycle's number, and per slot the cycle it was last due in.
    cycle: u32,
    due_in: Vec<u32>,
    /// This cycle's due slots.
    due: Vec<u32>,
    /// This cycle's counted cells: slot and place in the grid.
    placed: Vec<(u32, u32)>,
    /// This frame's views: slot, log brightness and the view's head argmax, for the change
    /// at the frame's end.
    frame: Vec<(u32, f32, u8)>,
    scratch: Vec<f32>,
    /// Per cell of the counted cells' bounding box (row-major, world order): its own
    /// evidence as probabilities and a 1 when counted, then the neighbourhood sums of those.
    grid: Vec<f32>,
    sums: Vec<f32>,
    /// The grid's sums along x, for the box filter.
    rows: Vec<f32>,
}

impl ConditionLayer {
    /// The estimator for a model whose conditions are `names` on a `width` × `height` window
    /// of `resolution` m; `None` when `[condition]` is off or the model has no condition head.
    pub fn new(raw: &RawCondition, names: &[String], width: usize, height: usize, resolution: f64) -> Option<Self> {
        if !raw.enabled || names.is_empty() {
            return None;
        }
        let params = EvidenceParams::new(raw, names);
        let stride = params.conditions + 1;
        Some(ConditionLayer {
            sources: Sources { head: raw.head, change: raw.change, neighbours: raw.neighbours, wheels: raw.wheels },
            hold_s: raw.hold_s as f32,
            switch_ratio: raw.switch_ratio as f32,
            switch_needs_witness: raw.switch_needs_witness,
            frame_offset: raw.frame_offset,
            decide_probability: raw.decide_probability as f32,
            vision_floor: raw.vision_floor as f32,
            friction_follows: raw.friction_follows,
            neighbour_shares: raw.neighbour_shares,
            neighbour_views: raw.neighbour_views as f32,
            radius: (raw.neighbour_radius_m / resolution).round() as usize,
            refresh_cells: raw.refresh_cells as usize,
            tracks: vec![Track::EMPTY; width * height],
            own: vec![OwnEvidence::NONE; width * height],
            own_probs: vec![[0.0; MAX_CONDITIONS]; width * height],
            judged: vec![Judged::NONE; width * height],
            active: SlotSet::new(width * height),
            cursor: 0,
            all_due: false,
            cycle: 0,
            due_in: vec![0; width * height],
            due: Vec::with_capacity(1024),
            placed: Vec::with_capacity(4096),
            frame: Vec::with_capacity(1024),
            scratch: Vec::with_capacity(1024),
            grid: vec![0.0; width * height * stride],
            sums: vec![0.0; width * height * stride],
            rows: vec![0.0; width * height * stride],
            params,
        })
    }

    /// The same estimator with no cell known.
    pub fn cleared(&self) -> ConditionLayer {
        let mut layer = self.clone();
        layer.tracks.fill(Track::EMPTY);
        layer.frame.clear();
        layer.forget_active();
        layer
    }

    /// No slot active, none judged.
    fn forget_active(&mut self) {
        self.active.clear();
        self.own.fill(OwnEvidence::NONE);
        self.own_probs.fill([0.0; MAX_CONDITIONS]);
        self.judged.fill(Judged::NONE);
        self.cursor = 0;
    }

    /// What slot `slot` publishes, once refreshed after its first view.
    pub fn published(&self, slot: usize) -> Option<&FusedCondition> {
        self.tracks.get(slot).and_then(|t| t.published.as_ref())
    }

    /// The model friction the friction learner takes as its prior for cell `state` at slot
    /// `slot`: the model's friction following the published condition. (Its features keep
    /// the head's fused probabilities, a soft description of the patch like its embedding:
    /// with the published, near one-hot conditions as features the demo's seen-only
    /// friction error rose from 0.033 to 0.041.)
    pub fn learner_prior(&self, slot: usize, state: &CellState) -> f32 {
        state.friction_mean * self.published(slot).map_or(1.0, |c| c.friction_factor)
    }

    /// The estimator as snapshot words: the layout version, the condition count, then per
    /// cell with a posterior its slot and its state (stamps split in two exact 32-bit
    /// halves).
    pub fn to_words(&self) -> Vec<f64> {
        let n = self.params.conditions;
        let mut out = vec![f64::from(WORDS_VERSION), n as f64];
        for (slot, t) in self.tracks.iter().enumerate().filter(|(_, t)| t.has_posterior()) {
            out.push(slot as f64);
            out.extend(t.own[..n].iter().chain(&t.change_llr[..n]).map(|v| f64::from(*v)));
            push_stamp(&mut out, t.last_ns);
            out.extend([f64::from(t.reference), f64::from(t.reference_condition), f64::from(t.reference_views)]);
            let p = t.published.unwrap_or(FusedCondition {
                probs: [0.0; MAX_CONDITIONS],
                id: NO_CONDITION,
                since_ns: 0,
                evidence: 0,
                friction_factor: 1.0,
                friction_extra_var: 0.0,
            });
            out.push(f64::from(u8::from(t.published.is_some())));
            out.extend(p.probs[..n].iter().map(|v| f64::from(*v)));
            out.extend([f64::from(p.id), f64::from(p.evidence)]);
            push_stamp(&mut out, p.since_ns);
            out.extend([f64::from(p.friction_factor), f64::from(p.friction_extra_var)]);
        }
        out
    }

    /// Restores the estimator from [`Self::to_words`] output; false (and the estimator left
    /// empty) if the words do not fit it: another layout, condition count or window, or a
    /// value out of range.
    pub fn restore_words(&mut self, words: &[f64]) -> bool {
        let restored = self.decode_words(words);
        self.tracks.fill(Track::EMPTY);
        self.forget_active();
        let Some(tracks) = restored else { return false };
        for (slot, track) in tracks {
            self.tracks[slot] = track;
            self.active.insert(slot);
        }
        self.all_due = true;
        true
    }

    fn decode_words(&self, words: &[f64]) -> Option<Vec<(usize, Track)>> {
        let n = self.params.conditions;
        let (header, body) = words.split_at_checked(2)?;
        if header != [f64::from(WORDS_VERSION), n as f64] || body.len() % track_words(n) != 0 {
            return None;
        }
        let mut out = Vec::with_capacity(body.len() / track_words(n));
        for w in body.chunks_exact(track_words(n)) {
            let mut it = w.iter().copied();
            let mut next = || it.next().filter(|v| v.is_finite());
            let slot = whole(next()?, self.tracks.len() as f64 - 1.0)? as usize;
            let mut t = Track::EMPTY;
            for v in t.own.iter_mut().take(n) {
                *v = probability(next()?)?;
            }
            for v in t.change_llr.iter_mut().take(n) {
                *v = next()? as f32;
            }
            t.last_ns = stamp(next()?, next()?)?;
            t.reference = next()? as f32;
            t.reference_condition = whole(next()?, n as f64 - 1.0)? as u8;
            t.reference_views = whole(next()?, f64::from(REFERENCE_VIEWS))? as u32;
            let published = whole(next()?, 1.0)? == 1.0;
            let mut probs = [0.0; MAX_CONDITIONS];
            for v in probs.iter_mut().take(n) {
                *v = probability(next()?)?;
            }
            let id = whole(next()?, 255.0)? as u8;
            let evidence = whole(next()?, 255.0)? as u8;
            let since_ns = stamp(next()?, next()?)?;
            let (friction_factor, friction_extra_var) = (next()? as f32, next()? as f32);
            if usize::from(id) >= n && id != NO_CONDITION || !t.has_posterior() {
                return None;
            }
            t.published = published.then_some(FusedCondition {
                probs,
                id,
                since_ns,
                evidence,
                friction_factor,
                friction_extra_var,
            });
            out.push((slot, t));
        }
        Some(out)
    }

    /// Slot `slot` left the window.
    pub fn clear_slot(&mut self, slot: usize) {
        self.tracks[slot] = Track::EMPTY;
        self.own[slot] = OwnEvidence::NONE;
        self.own_probs[slot] = [0.0; MAX_CONDITIONS];
        self.judged[slot] = Judged::NONE;
        self.active.remove(slot);
    }

    /// A view of slot `slot`: the hidden Markov model predicts to its stamp; its brightness
    /// waits for the frame's end.
    pub fn observe(&mut self, slot: usize, obs: &Observation) {
        let n = self.params.conditions;
        let track = &mut self.tracks[slot];
        if !track.has_posterior() {
            track.own[..n].fill(1.0 / n as f32);
            track.last_ns = obs.stamp_ns;
        }
        predict(track, obs.stamp_ns, self.hold_s, n);
        self.active.insert(slot);
        let brightness = mean_log(obs.spectrum);
        if brightness.is_finite() {
            let head = if obs.condition_probs.len() >= n { argmax(&obs.condition_probs[..n]) as u8 } else { u8::MAX };
            self.frame.push((slot as u32, brightness, head));
        }
    }

    /// The cycle after a frame: the change of each view's brightness against its cell's
    /// reference, then the published condition from each cell's own posterior, its wheels
    /// and its neighbours at `now_ns`, for the cells due (with `condition.refresh-cells` N > 0
    /// the `changed` slots, new views or wheels, then N others in turn; every observed cell
    /// with 0) and those whose neighbourhood moved notably. A cell not due keeps its factors
    /// as last judged, its posterior carried to `now_ns` every fourth cycle.
    /// `moved` is told each slot whose published condition changed notably.
    pub fn refresh(
        &mut self,
        now_ns: u64,
        window: &Window,
        states: &[CellState],
        contacts: &ContactLayer,
        changed: impl Iterator<Item = usize>,
        mut moved: impl FnMut(usize),
    ) {
        self.frame_change();
        self.gather_due(changed);
        for i in 0..self.due.len() {
            let slot = self.due[i] as usize;
            (self.own[slot], self.own_probs[slot]) = self.judge_own(slot, now_ns, &states[slot], contacts);
        }
        if self.refresh_cells > 0 {
            self.carry_forward(now_ns);
        }
        let (bw, bh) = self.place(window);
        let n = self.params.conditions;
        let stride = n + 1;
        if self.uses_neighbours() {
            let cells = bw * bh * stride;
            box_sums(
                &self.grid[..cells],
                &mut self.sums[..cells],
                &mut self.rows[..cells],
                bw,
                bh,
                stride,
                self.radius,
            );
        }
        for k in 0..self.placed.len() {
            let (slot, at) = (self.placed[k].0 as usize, self.placed[k].1 as usize * stride);
            let mut heard: Neighbourhood = [0.0; MAX_CONDITIONS + 1];
            if self.uses_neighbours() {
                for (c, h) in heard.iter_mut().enumerate().take(stride) {
                    *h = self.sums[at + c] - self.grid[at + c];
                }
            }
            if self.due_in[slot] != self.cycle && !self.neighbourhood_moved(slot, &heard) {
                continue;
            }
            let shares = if self.uses_neighbours() && self.neighbour_shares {
                self.shares(slot, at / stride, (bw, bh), &heard)
            } else {
                [0.0; MAX_CONDITIONS]
            };
            let fused = self.fuse_cell(slot, &heard, &shares, now_ns);
            let held = self.tracks[slot].published.is_some_and(|p| p.id == fused.id);
            let agree = fused.evidence & condition_evidence::NEIGHBOURS != 0;
            let neighbours_agreed = agree || (held && self.judged[slot].neighbours_agreed);
            self.judged[slot] = Judged { heard, probs: fused.probs, shares, neighbours_agreed };
            let track = &mut self.tracks[slot];
            // Kept only when it moved notably, and then republished: what the map holds
            // is what planners were sent, so a keyframe never differs from the updates.
            if notably_changed(track.published.as_ref(), &fused, n) {
                moved(slot);
                track.published = Some(fused);
            }
        }
    }

    /// This cycle's due slots: `changed`, then the next `condition.refresh-cells` active
    /// slots in turn (every active slot when that is 0, and after a restore).
    fn gather_due(&mut self, changed: impl Iterator<Item = usize>) {
        self.cycle = self.cycle.wrapping_add(1);
        if self.cycle == 0 {
            self.due_in.fill(0);
            self.cycle = 1;
        }
        self.due.clear();
        let (cycle, due_in, due) = (self.cycle, &mut self.due_in, &mut self.due);
        let mut mark = |slot: usize| {
            if due_in[slot] != cycle {
                due_in[slot] = cycle;
                due.push(slot as u32);
            }
        };
        changed.filter(|&slot| slot < self.tracks.len()).for_each(&mut mark);
        let len = self.active.len();
        let every = self.refresh_cells == 0;
        let slice = if std::mem::take(&mut self.all_due) || every { len } else { self.refresh_cells.min(len) };
        let start = self.cursor + 1;
        let wrapped = self.active.iter().take_while(|&slot| slot < start);
        for slot in self.active.from(start).chain(wrapped).take(slice) {
            mark(slot);
            self.cursor = slot;
        }
    }

    /// The counted cells not due this cycle whose turn it is (one in `CARRY_EVERY`), their
    /// posterior carried to `now_ns` under their factors as last judged: the hidden Markov
    /// model's drift towards uniform is the same in every cell, so leaving it out biases
    /// every neighbourhood alike.
    fn carry_forward(&mut self, now_ns: u64) {
        let n = self.params.conditions;
        let turn = self.cycle % CARRY_EVERY;
        for slot in self.active.iter() {
            if slot as u32 % CARRY_EVERY != turn || self.due_in[slot] == self.cycle || !self.counts(slot) {
                continue;
            }
            let track = &mut self.tracks[slot];
            predict(track, now_ns, self.hold_s, n);
            let mut probs = track.own;
            update(&mut probs, &self.own[slot].head, n);
            update(&mut probs, &self.own[slot].wheels, n);
            self.own_probs[slot] = probs;
        }
    }

    /// Slot `slot`'s own evidence at `now_ns` (cell `state`), and its posterior predicted
    /// to then times the head's and the wheels' factors (zero when it does not count).
    fn judge_own(
        &mut self,
        slot: usize,
        now_ns: u64,
        state: &CellState,
        contacts: &ContactLayer,
    ) -> (OwnEvidence, [f32; MAX_CONDITIONS]) {
        let n = self.params.conditions;
        let track = &mut self.tracks[slot];
        if !track.has_posterior() || !state.is_observed() {
            return (OwnEvidence::NONE, [0.0; MAX_CONDITIONS]);
        }
        // Time passes for cells out of view too: their condition may have changed.
        predict(track, now_ns, self.hold_s, n);
        let mut probs = track.own;
        let flat = [1.0; MAX_CONDITIONS];
        let head_probs = state.condition_probabilities();
        let head = if self.sources.head { self.head(state, &head_probs, now_ns) } else { flat };
        let wheels = if self.sources.wheels { self.wheels(state, &head_probs, now_ns, contacts) } else { flat };
        update(&mut probs, &head, n);
        update(&mut probs, &wheels, n);
        (OwnEvidence { head, wheels, head_probs, friction: state.friction_mean }, probs)
    }

    /// Lays the counted cells' own evidence on the grid over their bounding box (world
    /// order) and lists them with their place in `placed`; the box's width and height.
    fn place(&mut self, window: &Window) -> (usize, usize) {
        let n = self.params.conditions;
        let stride = n + 1;
        let origin = window.origin();
        self.placed.clear();
        let (mut lo, mut hi) = ((usize::MAX, usize::MAX), (0, 0));
        // Slot (sx, sy) holds world cell origin + ((sx − ox) mod w, (sy − oy) mod h).
        let (w, h) = (window.width(), window.height());
        let (ox, oy) = (origin.0.rem_euclid(w as i64) as usize, origin.1.rem_euclid(h as i64) as usize);
        for slot in self.active.iter() {
            if !self.counts(slot) {
                continue;
            }
            let sy = slot / w;
            let sx = slot - sy * w;
            let gx = if sx >= ox { sx - ox } else { sx + w - ox };
            let gy = if sy >= oy { sy - oy } else { sy + h - oy };
            (lo, hi) = ((lo.0.min(gx), lo.1.min(gy)), (hi.0.max(gx), hi.1.max(gy)));
            // The place in the window for now (y in the high half, x in the low); in the box
            // below, once it is known.
            self.placed.push((slot as u32, (gy << 16 | gx) as u32));
        }
        if self.placed.is_empty() {
            return (0, 0);
        }
        let (bw, bh) = (hi.0 - lo.0 + 1, hi.1 - lo.1 + 1);
        self.grid[..bw * bh * stride].fill(0.0);
        for (slot, at) in self.placed.iter_mut() {
            let (gx, gy) = (*at as usize & 0xffff, *at as usize >> 16);
            *at = ((gy - lo.1) * bw + gx - lo.0) as u32;
            let g = &mut self.grid[*at as usize * stride..(*at as usize + 1) * stride];
            g[..n].copy_from_slice(&self.own_probs[*slot as usize][..n]);
            g[n] = 1.0;
        }
        (bw, bh)
    }

    /// Whether slot `slot`'s neighbourhood moved notably to `now` since it was last judged.
    fn neighbourhood_moved(&self, slot: usize, now: &Neighbourhood) -> bool {
        let (n, before) = (self.params.conditions, &self.judged[slot]);
        if before.heard[n] != now[n] {
            return true;
        }
        self.params.neighbours_drift(&before.heard[..n], &now[..n], now[n], &before.probs[..n]) > NEIGHBOURS_TOLERANCE
    }

    /// Whether slot `slot` counted when last judged (observed, with a posterior).
    fn counts(&self, slot: usize) -> bool {
        self.own_probs[slot][..self.params.conditions].iter().any(|&p| p > 0.0)
    }

    /// Whether the neighbours inform a cell (on, with a weight and a radius of a cell or more).
    fn uses_neighbours(&self) -> bool {
        self.sources.neighbours && self.params.neighbour_weight > 0.0 && self.radius > 0
    }

    /// The condition shares of the neighbourhood of slot `slot`, at place `at` of the grid
    /// of the counted cells' `(width, height)` box, whose sums are `heard`: started from
    /// the shares it was last judged with, or from the neighbours' mean.
    fn shares(
        &self,
        slot: usize,
        at: usize,
        (width, height): (usize, usize),
        heard: &Neighbourhood,
    ) -> [f32; MAX_CONDITIONS] {
        let n = self.params.conditions;
        if heard[n] <= 0.0 {
            return [0.0; MAX_CONDITIONS];
        }
        let last = self.judged[slot].shares;
        let start =
            if last[..n].iter().sum::<f32>() > 0.0 { last } else { heard[..MAX_CONDITIONS].try_into().expect("sums") };
        let neighbours =
            label_shift::Neighbours { grid: &self.grid, width, height, stride: n + 1, at, radius: self.radius };
        label_shift::shares(&neighbours, n, &start, evidence::NEIGHBOUR_FLOOR, self.neighbour_views)
    }

    /// The published condition of slot `slot` at `now_ns` from its own evidence as last
    /// judged and its neighbourhood: its sums `heard`, or its condition `shares` with
    /// `condition.neighbour-shares`.
    fn fuse_cell(
        &self,
        slot: usize,
        heard: &Neighbourhood,
        shares: &[f32; MAX_CONDITIONS],
        now_ns: u64,
    ) -> FusedCondition {
        let n = self.params.conditions;
        let track = &self.tracks[slot];
        let OwnEvidence { head, wheels, head_probs, friction } = self.own[slot];
        let mut space = [1.0; MAX_CONDITIONS];
        if self.uses_neighbours() {
            space = if self.neighbour_shares {
                self.params.neighbour_shares(shares)
            } else {
                self.params.neighbours(&heard[..n], heard[n])
            };
        }
        // What the camera says (change, head, neighbours), floored: it cannot rule out a
        // condition that looks like another (black ice, a clear film); then the wheels.
        let mut probs = track.own;
        update(&mut probs, &head, n);
        update(&mut probs, &space, n);
        let floored = probs.map(|p| p.max(self.vision_floor));
        probs[..n].copy_from_slice(&floored[..n]);
        update(&mut probs, &wheels, n);
        // The published condition holds until another is `switch-ratio` times as likely, so
        // a cell near a tie does not flicker, and (`condition.switch-needs-witness`) a source
        // besides the head favours the newcomer over it: a cell's head views share their
        // error, so the head alone moving is mostly the same error seen again, while a real
        // change shows in the cell's own brightness, its neighbours or its wheels.
        let witnessed = |to: usize, from: usize| {
            !self.switch_needs_witness
                || !self.sources.head
                || (self.sources.change && track.change_llr[to] - track.change_llr[from] > DECIDING_RATIO.ln())
                || (space[to] > DECIDING_RATIO * space[from]
                    && (!self.neighbour_shares || self.judged[slot].neighbours_agreed))
                || wheels[to] > DECIDING_RATIO * wheels[from]
        };
        let best = argmax(&probs[..n]);
        let id = match track.published.map(|p| usize::from(p.id)) {
            Some(held) if held < n && (probs[held] * self.switch_ratio >= probs[best] || !witnessed(best, held)) => {
                held
            }
            _ => best,
        };
        let mut bits = 0;
        let change_margin = {
            let llr = &track.change_llr;
            let other = (0..n).filter(|&c| c != id).map(|c| llr[c]).fold(f32::NEG_INFINITY, f32::max);
            llr[id] - other
        };
        if favours(&head, id, n, DECIDING_RATIO) {
            bits |= condition_evidence::HEAD;
        }
        if self.sources.change && change_margin > DECIDING_RATIO.ln() {
            bits |= condition_evidence::CHANGE;
        }
        if favours(&space, id, n, DECIDING_RATIO) {
            bits |= condition_evidence::NEIGHBOURS;
        }
        if favours(&wheels, id, n, DECIDING_RATIO) {
            bits |= condition_evidence::WHEELS;
        }
        if bits == 0 && self.sources.head {
            bits = condition_evidence::HEAD;
        }
        let since_ns = match track.published {
            Some(p) if usize::from(p.id) == id => p.since_ns,
            _ => now_ns,
        };
        let (friction_factor, friction_extra_var) = self.friction_following(friction, &head_probs, &probs);
        // A cell's first condition waits for `decide-probability`: a cell's first views
        // (weak, and at the edge of what was seen) would otherwise set a condition its next
        // views overturn.
        let undecided = track.published.is_none_or(|p| p.id == NO_CONDITION) && probs[id] < self.decide_probability;
        let (id, since_ns, evidence) = if undecided { (NO_CONDITION, 0, 0) } else { (id as u8, since_ns, bits) };
        FusedCondition { probs, id, since_ns, evidence, friction_factor, friction_extra_var }
    }

    /// The factor by which the model's friction `friction` (which assumed the head's
    /// conditions `head`) follows the published `probs`, and the variance the moved share
    /// adds.
    fn friction_following(&self, friction: f32, head: &[f32], probs: &[f32]) -> (f32, f32) {
        let n = self.params.conditions;
        let assumed = self.params.friction_ratio(&head[..n]);
        if !self.friction_follows || head[..n].iter().sum::<f32>() <= 0.0 || assumed <= 0.0 {
            return (1.0, 0.0);
        }
        let dry = friction / assumed;
        let factor = self.params.friction_ratio(&probs[..n]) / assumed;
        let moved: f32 = 0.5 * head[..n].iter().zip(&probs[..n]).map(|(a, b)| (a - b).abs()).sum::<f32>();
        // The spread of both ratios: the one the head assumed and the one taken instead.
        let spread: f32 = (head[..n].iter().zip(&probs[..n]))
            .zip(&self.params.friction_ratio)
            .map(|((h, p), (_, s))| 0.5 * (h + p) * s * s)
            .sum();
        (factor, dry * dry * spread * moved)
    }

    /// The head's factor for cell `state` at `now_ns`: its fused condition probabilities
    /// `probs`, worth `condition.head-weight` views however many views it fused (they share their
    /// error; the head is calibrated per view, so its first view is worth as much as its
    /// fused hundredth); what they say fades as the condition may have changed since they
    /// were seen (by exp(−age / hold-s)).
    fn head(&self, state: &CellState, probs: &[f32; MAX_CONDITIONS], now_ns: u64) -> Likelihood {
        let fresh = (-seconds_between(state.last_ns, now_ns) / self.hold_s).exp();
        self.params.head(probs, fresh)
    }

    /// The wheels' likelihood for cell `state` at `now_ns`: its measured friction against
    /// its dry friction as the model's friction (which assumed the head's conditions
    /// `head`) implies it (flat without a live measurement).
    fn wheels(
        &self,
        state: &CellState,
        head: &[f32; MAX_CONDITIONS],
        now_ns: u64,
        contacts: &ContactLayer,
    ) -> Likelihood {
        let n = self.params.conditions;
        let Some((z, var)) = contacts.measured(state, now_ns) else { return [1.0; MAX_CONDITIONS] };
        let assumed = self.params.friction_ratio(&head[..n]);
        if !state.is_observed() || assumed <= 0.0 {
            return [1.0; MAX_CONDITIONS];
        }
        self.params.wheels(z, var, state.friction_mean / assumed)
    }

    /// Each view of the frame against its cell's brightness reference, less the frame's
    /// common offset, then the references learn from the views they explain.
    ///
    /// An exposure change moves every patch of a frame alike; a condition change moves a
    /// region, which may be half the frame. The offset is taken where the frame's changes
    /// are densest among the views whose own head agrees with their cell's reference
    /// condition (the head errs, but independently of the change), or among all views
    /// when too few agree; there is none when most views' heads disagree with their
    /// references (a rain that fills the view, seen by the head). A rain the head misses is
    /// taken for exposure, so a camera whose exposure is locked turns the offset off
    /// (`condition.frame-offset`).
    fn frame_change(&mut self) {
        let n = self.params.conditions;
        let offset = self.common_offset();
        for &(slot, b, _) in &self.frame {
            let track = &mut self.tracks[slot as usize];
            let mut explained = track.reference_views == 0;
            if let (Some(offset), true) = (offset, track.reference_views > 0) {
                let reference = usize::from(track.reference_condition);
                let l = self.params.change(b - offset - track.reference, reference, track.reference_views);
                explained = argmax(&l[..n]) == reference;
                if self.sources.change {
                    update(&mut track.own, &l, n);
                    add_log(&mut track.change_llr, &l, n);
                }
            }
            // The reference is taken under the condition the cell was last published in with
            // confidence, and learns only from views it explains (a change it does not
            // explain is evidence, not drift).
            let confident = |p: &FusedCondition| p.id != NO_CONDITION && p.probs[usize::from(p.id)] >= CONFIDENT;
            let Some(published) = track.published.filter(confident) else {
                continue;
            };
            let id = usize::from(published.id);
            let relative = b - offset.unwrap_or(0.0);
            if track.reference_views == 0 || usize::from(track.reference_condition) != id {
                (track.reference, track.reference_condition, track.reference_views) = (relative, id as u8, 1);
            } else if explained {
                track.reference_views = (track.reference_views + 1).min(REFERENCE_VIEWS);
                track.reference += (relative - track.reference) / track.reference_views as f32;
            }
        }
        self.frame.clear();
    }

    /// This frame's common offset of the views' changes (`Some(0.0)` with
    /// `condition.frame-offset` off, or when most views' heads disagree with their
    /// references; `None` while too few views have a reference).
    fn common_offset(&mut self) -> Option<f32> {
        if !self.frame_offset {
            return Some(0.0);
        }
        self.scratch.clear();
        let mut referenced = 0;
        for &(slot, b, head) in &self.frame {
            let track = &self.tracks[slot as usize];
            referenced += usize::from(track.reference_views > 0);
            if track.reference_views > 0 && head == track.reference_condition {
                self.scratch.push(b - track.reference);
            }
        }
        if referenced < MIN_FRAME_PATCHES {
            return None;
        }
        // Most views' heads say their cell's condition moved: the frame's change is the
        // ground's (a rain that fills the view), not the camera's.
        if 2 * self.scratch.len() < referenced {
            return Some(0.0);
        }
        if self.scratch.len() < MIN_FRAME_PATCHES {
            self.scratch.clear();
            let all = self.frame.iter().filter(|(slot, ..)| self.tracks[*slot as usize].reference_views > 0);
            self.scratch.extend(all.map(|&(slot, b, _)| b - self.tracks[slot as usize].reference));
        }
        (self.scratch.len() >= MIN_FRAME_PATCHES).then(|| densest_centre(&mut self.scratch))
    }
}

/// The centre (median) of the densest interval of width [`OFFSET_WINDOW`] among `values`
/// (sorted in place).
fn densest_centre(values: &mut [f32]) -> f32 {
    values.sort_unstable_by(f32::total_cmp);
    let (mut best, mut start) = ((0, 1), 0);
    for end in 0..values.len() {
        while values[end] - values[start] > OFFSET_WINDOW {
            start += 1;
        }
        if end + 1 - start > best.1 - best.0 {
            best = (start, end + 1);
        }
    }
    values[(best.0 + best.1) / 2]
}

/// The hidden Markov model's prediction to `stamp_ns`: with probability
/// 1 − exp(−Δt / hold) the condition was redrawn uniformly; the attribution sums fade alike.
fn predict(track: &mut Track, stamp_ns: u64, hold_s: f32, n: usize) {
    let dt = seconds_between(track.last_ns, stamp_ns);
    let keep = (-dt / hold_s).exp();
    for p in track.own.iter_mut().take(n) {
        *p = keep * *p + (1.0 - keep) / n as f32;
    }
    for l in track.change_llr.iter_mut() {
        *l *= keep;
    }
    track.last_ns = track.last_ns.max(stamp_ns);
}

fn add_log(sums: &mut [f32; MAX_CONDITIONS], l: &Likelihood, n: usize) {
    for (s, l) in sums.iter_mut().zip(l).take(n) {
        *s += l.max(1e-30).ln();
    }
}

/// Mean natural log of a spectrum's mean reflectance (NaN for an empty or dark one).
fn mean_log(spectrum: &[f32]) -> f32 {
    let mean = spectrum.iter().sum::<f32>() / spectrum.len() as f32;
    if mean > 1e-3 {
        mean.ln()
    } else {
        f32::NAN
    }
}

/// Snapshot words per track for `n` conditions: slot, own and change sums (2n), last stamp
/// (2), reference (3), published flag, probabilities (n), id, evidence, since stamp (2),
/// friction factor and extra variance.
fn track_words(n: usize) -> usize {
    1 + 2 * n + 2 + 3 + 1 + n + 2 + 2 + 2
}

/// Appends stamp `ns` as two exact words (high and low 32 bits).
fn push_stamp(out: &mut Vec<f64>, ns: u64) {
    out.extend([(ns >> 32) as f64, (ns & 0xffff_ffff) as f64]);
}

/// The stamp of two words [`push_stamp`] wrote, if they are whole 32-bit numbers.
fn stamp(hi: f64, lo: f64) -> Option<u64> {
    let limit = f64::from(u32::MAX);
    Some((whole(hi, limit)? as u64) << 32 | whole(lo, limit)? as u64)
}

/// `v` if it is a whole number in [0, max].
fn whole(v: f64, max: f64) -> Option<f64> {
    (v.fract() == 0.0 && (0.0..=max).contains(&v)).then_some(v)
}

/// `v` as a probability, if it is one.
fn probability(v: f64) -> Option<f32> {
    (0.0..=1.0).contains(&v).then_some(v as f32)
}

/// Index of the largest entry (the first of equals).
fn argmax(p: &[f32]) -> usize {
    terraspec_core::probs::argmax(p).0
}

fn notably_changed(before: Option<&FusedCondition>, after: &FusedCondition, n: usize) -> bool {
    match before {
        None => true,
        Some(b) => {
            b.id != after.id
                || b.evidence != after.evidence
                || b.probs[..n].iter().zip(&after.probs[..n]).any(|(x, y)| (x - y).abs() > NOTABLE_CHANGE)
        }
    }
}

/// Sums of `grid` (cells of `stride` values, `w` × `h`) over the square of half-side
/// `radius` around each cell, into `sums` (a separable box filter; `rows`, as long as
/// `grid`, takes the sums along x).
fn box_sums(grid: &[f32], sums: &mut [f32], rows: &mut [f32], w: usize, h: usize, stride: usize, radius: usize) {
    let line = w * stride;
    // Rows: running sums along x.
    for y in 0..h {
        window_sums(&grid[y * line..(y + 1) * line], &mut rows[y * line..(y + 1) * line], w, stride, radius);
    }
    // Columns: running sums along y of whole lines (each step one contiguous line).
    for y in 0..h {
        let (done, rest) = sums.split_at_mut(y * line);
        let out = &mut rest[..line];
        if y == 0 {
            out.fill(0.0);
            for yy in 0..=radius.min(h - 1) {
                add_to(out, &rows[yy * line..(yy + 1) * line]);
            }
            continue;
        }
        out.copy_from_slice(&done[(y - 1) * line..]);
        if y + radius < h {
            add_to(out, &rows[(y + radius) * line..(y + radius + 1) * line]);
        }
        if y > radius {
            sub_from(out, &rows[(y - radius - 1) * line..(y - radius) * line]);
        }
    }
}

/// Running window sums of one line of `len` cells of `stride` values (at most
/// `MAX_CONDITIONS + 1`).
fn window_sums(line: &[f32], out: &mut [f32], len: usize, stride: usize, radius: usize) {
    let (line, out) = (&line[..len * stride], &mut out[..len * stride]);
    match stride {
        1 => window_sums_of::<1>(line, out, radius),
        2 => window_sums_of::<2>(line, out, radius),
        3 => window_sums_of::<3>(line, out, radius),
        4 => window_sums_of::<4>(line, out, radius),
        _ => window_sums_of::<{ MAX_CONDITIONS + 1 }>(line, out, radius),
    }
}

/// [`window_sums`] for cells of `S` values (a fixed width: the loop over them unrolls).
fn window_sums_of<const S: usize>(line: &[f32], out: &mut [f32], radius: usize) {
    let (cells, outs) = (line.as_chunks::<S>().0, out.as_chunks_mut::<S>().0);
    let len = cells.len();
    let mut acc = [0.0f32; S];
    for x in 0..len + radius {
        if x < len {
            acc.iter_mut().zip(&cells[x]).for_each(|(a, v)| *a += v);
        }
        if x > 2 * radius && x - 2 * radius - 1 < len {
            acc.iter_mut().zip(&cells[x - 2 * radius - 1]).for_each(|(a, v)| *a -= v);
        }
        if x >= radius {
            outs[x - radius] = acc;
        }
    }
}

fn add_to(acc: &mut [f32], v: &[f32]) {
    acc.iter_mut().zip(v).for_each(|(a, v)| *a += v);
}

fn sub_from(acc: &mut [f32], v: &[f32]) {
    acc.iter_mut().zip(v).for_each(|(a, v)| *a -= v);
}

#[cfg(test)]
mod tests;
