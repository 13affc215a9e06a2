//! One robot's word on one cell ([`RemoteEntry`]) and how a published cell takes in the
//! words of other robots ([`merge`]).
//!
//! - **Class and condition** probabilities are averaged, each source weighted by its
//!   evidence (capped at `remote.evidence-cap` views for a remote cell), its trust and its
//!   age, `exp(-age / remote.age-scale-s)`; for the condition the own cell's evidence fades
//!   with its age the same way, so the newest word on a wet or icy cell counts most.
//! - **Friction** is combined by inverse variance only where it is independent of the own
//!   estimate: a remote cell's friction the sender's wheels measured (provenance
//!   `MEASURED`). A remote friction that is the model's prediction (another robot running
//!   the same model on the same ground) shares the own estimate's error, so it is used only
//!   for a cell the map has not observed itself (the remote entry with the least variance).
//!   A remote variance grows with age by the fusion's `friction-process-noise` and is
//!   divided by the trust.
//! - **Spectra**, where senders share them, are averaged with the class probabilities'
//!   weights ([`merge_spectrum`]).

use terraspec_core::probs::argmax;
use terraspec_ipc::evidence::{quantise_reflectance, reflectance, EvidenceCell, NEVER};
use terraspec_ipc::map::{cell_flags, provenance, Cell, NO_CONDITION};
use terraspec_ipc::{MAX_CLASSES, MAX_CONDITIONS};

/// A remote cell's evidence weight below which it is left out (a long-faded word).
const NEGLIGIBLE: f32 = 1e-4;

/// One robot's latest word on one cell, on this map's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RemoteEntry {
    /// Class probabilities (all zero for a cell the sender knows from its wheels only).
    pub class_probs: [f32; MAX_CLASSES],
    /// Condition probabilities (all zero if none).
    pub condition_probs: [f32; MAX_CONDITIONS],
    /// The sender's published condition ([`NO_CONDITION`] while it has none): its decision,
    /// which its hysteresis and witness rule may hold against the probabilities' argmax.
    pub condition_id: u8,
    /// The sender's friction for the cell.
    pub friction_mean: f32,
    /// Its variance when it was sent.
    pub friction_var: f32,
    /// Class evidence behind the probabilities, capped.
    pub evidence: f32,
    /// Measured (contact) evidence behind the friction (0: the model's).
    pub measured_evidence: f32,
    /// The sender's newest view of the cell, on this map's clock (ns); 0 if none.
    pub observed_ns: u64,
    /// The sender's newest contact on the cell, on this map's clock (ns); 0 if none.
    pub measured_ns: u64,
    /// How far this map trusts the sender, (0, 1].
    pub trust: f32,
    /// The sender's provenance bits.
    pub provenance: u8,
    /// The sender's NOVEL flag, as [`cell_flags::NOVEL`].
    pub novel: u8,
    /// The sequence of the message it came in (a later message's word replaces it).
    pub sequence: u64,
    /// The contact stamp whose friction this map's learner was taught from this robot's
    /// word on the cell (0: none), carried from word to word.
    pub taught_ns: u64,
    /// Whether the word came with the sender's spectrum (kept beside it by the layer).
    pub has_spectrum: bool,
}

/// The settings [`merge`] weighs remote evidence by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MergeParams {
    /// `remote.age-scale-s` (s).
    pub age_scale_s: f32,
    /// `remote.evidence-cap`, in views.
    pub evidence_cap: f32,
    /// The fusion's friction process noise (variance per second).
    pub friction_process_noise: f32,
}

impl RemoteEntry {
    /// The entry for `cell` of message `sequence`, received when this map's clock read
    /// `now_ns`, from a sender trusted `trust`, its evidence capped at `cap` views.
    pub fn from_evidence(cell: &EvidenceCell, now_ns: u64, trust: f32, cap: f32, sequence: u64) -> RemoteEntry {
        let stamp = |age_ms: u32| {
            if age_ms == NEVER {
                0
            } else {
                now_ns.saturating_sub(u64::from(age_ms) * 1_000_000).max(1)
            }
        };
        RemoteEntry {
            class_probs: cell.class_probs,
            condition_probs: cell.condition_probs,
            condition_id: cell.condition_id,
            friction_mean: cell.friction_mean,
            friction_var: cell.friction_std * cell.friction_std,
            evidence: cell.evidence.min(cap),
            measured_evidence: cell.measured_evidence,
            observed_ns: stamp(cell.observed_age_ms),
            measured_ns: stamp(cell.measured_age_ms),
            trust,
            provenance: cell.provenance & !provenance::REMOTE,
            novel: cell.flags & cell_flags::NOVEL,
            sequence,
            taught_ns: 0,
            has_spectrum: false,
        }
    }

    /// Its weight in a class (and spectrum) average at `now_ns`: evidence × trust × fading;
    /// `None` when it has no class probabilities or its weight is negligible.
    fn class_weight(&self, now_ns: u64, p: &MergeParams) -> Option<f32> {
        let w = self.fading(now_ns, p) * self.evidence;
        (self.class_probs.iter().any(|v| *v > 0.0) && w > NEGLIGIBLE).then_some(w)
    }

    /// True when the sender's friction came from its wheels.
    pub fn is_measured(&self) -> bool {
        self.provenance & provenance::MEASURED != 0 && self.measured_ns != 0
    }

    /// The newest of its view and contact stamps.
    fn newest_ns(&self) -> u64 {
        self.observed_ns.max(self.measured_ns)
    }

    /// Its weight as evidence at `now_ns`: trust × fading with the age of its newest view.
    fn fading(&self, now_ns: u64, p: &MergeParams) -> f32 {
        self.trust * fade(self.observed_ns, now_ns, p)
    }

    /// Its friction variance at `now_ns`: grown with age, divided by the trust.
    fn friction_var_at(&self, now_ns: u64, p: &MergeParams) -> f32 {
        let age_s = seconds(self.newest_ns(), now_ns);
        (self.friction_var + p.friction_process_noise * age_s) / self.trust
    }
}

/// A sender's published condition `id`, kept only when its own probabilities `probs` give
/// it some weight (a decision for a condition it rules out is malformed), else
/// [`NO_CONDITION`].
fn decided(id: u8, probs: &[f32; MAX_CONDITIONS]) -> u8 {
    if probs.get(usize::from(id)).is_some_and(|p| *p > 0.0) {
        id
    } else {
        NO_CONDITION
    }
}

fn seconds(from_ns: u64, to_ns: u64) -> f32 {
    (to_ns.saturating_sub(from_ns) as f64 * 1e-9) as f32
}

/// `exp(-age / age-scale)` of a stamp (0 for a stamp never set).
fn fade(stamp_ns: u64, now_ns: u64, p: &MergeParams) -> f32 {
    if stamp_ns == 0 {
        return 0.0;
    }
    (-seconds(stamp_ns, now_ns) / p.age_scale_s).exp()
}

/// The word this robot shares on its own published cell `cell` of world cell `world`, with
/// fused spectrum `spectrum` (quantised), at `now_ns` (a cell with no finite friction std yet
/// is not shared).
pub fn to_evidence(cell: &Cell, world: (i64, i64), spectrum: &[f32], now_ns: u64) -> Option<EvidenceCell> {
    let finite = cell.friction_std.is_finite() && cell.friction_std > 0.0;
    let (Ok(gx), Ok(gy)) = (i32::try_from(world.0), i32::try_from(world.1)) else { return None };
    if !finite {
        return None;
    }
    let age = |stamp_ns: u64| {
        if stamp_ns == 0 {
            NEVER
        } else {
            (now_ns.saturating_sub(stamp_ns) / 1_000_000).min(u64::from(NEVER - 1)) as u32
        }
    };
    let mut word = EvidenceCell {
        gx,
        gy,
        class_probs: cell.class_probs,
        condition_probs: cell.condition_probs,
        friction_mean: cell.friction_mean,
        friction_std: cell.friction_std,
        evidence: cell.evidence,
        measured_evidence: cell.measured_evidence,
        observed_age_ms: age(cell.last_observed_ns),
        measured_age_ms: age(cell.last_measured_ns),
        observations: cell.observations,
        measurements: cell.measurements,
        class_id: cell.class_id,
        condition_id: cell.condition_id,
        provenance: cell.provenance & !provenance::REMOTE,
        flags: cell.flags & (cell_flags::NOVEL | cell_flags::SHIFTED),
        ..EvidenceCell::default()
    };
    for (q, r) in word.spectrum.iter_mut().zip(spectrum) {
        *q = quantise_reflectance(*r);
    }
    Some(word)
}

/// Averages the remote spectra `words` of one cell into its own fused spectrum `spectrum`
/// (weighted `own_weight`, its class evidence; 0 for a cell it never saw) at `now_ns`, with
/// the weights [`merge`] gives their class probabilities. Returns whether any word
/// contributed; a cell with neither own evidence nor a contributing word is left as it was.
pub fn merge_spectrum<'a>(
    spectrum: &mut [f32],
    own_weight: f32,
    words: impl Iterator<Item = (&'a RemoteEntry, &'a [u8])>,
    now_ns: u64,
    p: &MergeParams,
) -> bool {
    let mut total = own_weight.max(0.0);
    let mut used = false;
    for (e, bands) in words {
        let Some(w) = e.class_weight(now_ns, p) else { continue };
        if !used {
            spectrum.iter_mut().for_each(|v| *v *= total);
            used = true;
        }
        total += w;
        for (s, q) in spectrum.iter_mut().zip(bands) {
            *s += w * reflectance(*q);
        }
    }
    if used {
        spectrum.iter_mut().for_each(|v| *v /= total);
    }
    used
}

/// Merges the remote `entries` of one cell into its own published cell `out` at `now_ns`
/// (see the module doc); `stale_after_ns` re-judges the STALE flag on the newest word.
/// Returns whether any entry contributed (the cell then carries provenance `REMOTE`).
pub fn merge<'a>(
    out: &mut Cell,
    entries: impl Iterator<Item = &'a RemoteEntry> + Clone,
    now_ns: u64,
    stale_after_ns: u64,
    p: &MergeParams,
) -> bool {
    let own_observed = out.is_observed();
    let own_seen = out.evidence > 0.0;
    let mut used = false;
    // Class probabilities: evidence-weighted average.
    let mut class_weight = if own_seen { out.evidence } else { 0.0 };
    let mut class_sum = out.class_probs.map(|v| v * class_weight);
    // Condition: the same, with the own cell fading with its age too.
    let own_condition = out.condition_probs.iter().any(|v| *v > 0.0);
    let own_condition_weight = if own_condition {
        out.evidence.min(p.evidence_cap.max(1.0)) * fade(out.last_observed_ns, now_ns, p)
    } else {
        0.0
    };
    let mut condition_weight = own_condition_weight;
    let mut condition_sum = out.condition_probs.map(|v| v * condition_weight);
    // ... and each source's published condition votes with the same weight: a robot's
    // decision holds against a small lead of another condition (hysteresis, a witness), so
    // the map that takes its word holds what it decided, not the average's argmax.
    let mut votes = [0.0f32; MAX_CONDITIONS];
    if let Some(v) = votes.get_mut(usize::from(decided(out.condition_id, &out.condition_probs))) {
        *v += own_condition_weight;
    }
    // Friction: the own estimate and the independent (measured) remote ones by inverse variance.
    let own_var = out.friction_std * out.friction_std;
    let own_friction = own_observed && own_var.is_finite() && own_var > 0.0;
    let (mut info, mut info_mean) =
        if own_friction { (1.0 / own_var, out.friction_mean / own_var) } else { (0.0, 0.0) };
    let mut best_model: Option<(f32, f32)> = None;
    let mut newest = out.last_observed_ns.max(out.last_measured_ns);
    let mut measured_evidence = out.measured_evidence;
    let mut novel = out.flags & cell_flags::NOVEL;
    for e in entries.clone() {
        let class_w = e.class_weight(now_ns, p);
        let has_classes = class_w.is_some();
        if let Some(w) = class_w {
            class_weight += w;
            for (s, v) in class_sum.iter_mut().zip(&e.class_probs) {
                *s += w * v;
            }
            if e.condition_probs.iter().any(|v| *v > 0.0) {
                condition_weight += w;
                for (s, v) in condition_sum.iter_mut().zip(&e.condition_probs) {
                    *s += w * v;
                }
                if let Some(v) = votes.get_mut(usize::from(decided(e.condition_id, &e.condition_probs))) {
                    *v += w;
                }
            }
            novel |= e.novel;
        }
        let var = e.friction_var_at(now_ns, p);
        let friction = var.is_finite() && var > 0.0;
        if friction && e.is_measured() {
            info += 1.0 / var;
            info_mean += e.friction_mean / var;
            measured_evidence += e.measured_evidence * e.trust;
        } else if friction && !own_observed && has_classes && best_model.is_none_or(|(_, v)| var < v) {
            best_model = Some((e.friction_mean, var));
        }
        used |= has_classes || (friction && e.is_measured());
        newest = newest.max(e.newest_ns());
    }
    if !used {
        return false;
    }
    if class_weight > 0.0 {
        out.class_probs = class_sum.map(|v| v / class_weight);
        let (id, confidence) = argmax(&out.class_probs);
        (out.class_id, out.confidence) = (id as u8, confidence);
        out.evidence = class_weight;
    }
    if condition_weight > own_condition_weight {
        out.condition_probs = condition_sum.map(|v| v / condition_weight);
        let decisions = if votes.iter().any(|v| *v > 0.0) { &votes } else { &out.condition_probs };
        out.condition_id = argmax(decisions).0 as u8;
    }
    if info > 0.0 {
        let var = 1.0 / info;
        (out.friction_mean, out.friction_std) = (info_mean * var, var.sqrt());
    } else if let Some((mean, var)) = best_model {
        (out.friction_mean, out.friction_std) = (mean, var.sqrt());
    }
    out.measured_evidence = measured_evidence;
    out.provenance |= provenance::REMOTE;
    out.last_observed_ns = out.last_observed_ns.max(entries.map(|e| e.observed_ns).max().unwrap_or(0));
    let mut flags = out.flags | cell_flags::OBSERVED | novel;
    if now_ns.saturating_sub(newest) > stale_after_ns {
        flags |= cell_flags::STALE;
    } else {
        flags &= !cell_flags::STALE;
    }
    out.flags = flags;
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;
    const P: MergeParams = MergeParams { age_scale_s: 120.0, evidence_cap: 4.0, friction_process_noise: 1e-4 };

    fn remote(class: usize, friction: f32, measured: bool, at_ns: u64) -> RemoteEntry {
        let mut e = RemoteEntry {
            class_probs: [0.0; MAX_CLASSES],
            condition_probs: [0.0; MAX_CONDITIONS],
            condition_id: NO_CONDITION,
            friction_mean: friction,
            friction_var: 0.01,
            evidence: 4.0,
            measured_evidence: if measured { 3.0 } else { 0.0 },
            observed_ns: at_ns,
            measured_ns: if measured { at_ns } else { 0 },
            trust: 1.0,
            provenance: provenance::SEEN | if measured { provenance::MEASURED } else { 0 },
            novel: 0,
            sequence: 1,
            taught_ns: 0,
            has_spectrum: false,
        };
        e.class_probs[class] = 1.0;
        e.condition_probs[0] = 1.0;
        e
    }

    fn own(class: usize, evidence: f32, friction: f32, at_ns: u64) -> Cell {
        let mut c =
            Cell { evidence, friction_mean: friction, friction_std: 0.1, last_observed_ns: at_ns, ..Cell::UNOBSERVED };
        c.class_probs[class] = 1.0;
        c.condition_probs[0] = 1.0;
        (c.class_id, c.condition_id, c.flags, c.provenance) = (class as u8, 0, cell_flags::OBSERVED, provenance::SEEN);
        c
    }

    #[test]
    fn a_cell_only_another_robot_saw_takes_its_word() {
        let mut out = Cell::UNOBSERVED;
        let e = remote(3, 0.45, false, 10 * S);
        assert!(merge(&mut out, [e].iter(), 11 * S, 60 * S, &P));
        assert_eq!(out.class_id, 3);
        assert_eq!(out.condition_id, 0);
        assert!((out.friction_mean - 0.45).abs() < 1e-6);
        assert!(out.is_observed());
        assert_eq!(out.provenance, provenance::REMOTE, "not SEEN: this robot never saw it");
        assert_eq!(out.observations, 0);
    }

    #[test]
    fn remote_model_friction_does_not_move_an_observed_cell_but_measured_friction_does() {
        let mine = own(1, 10.0, 0.6, 10 * S);
        let mut out = mine;
        merge(&mut out, [remote(1, 0.2, false, 10 * S)].iter(), 10 * S, 60 * S, &P);
        assert_eq!(out.friction_mean, 0.6, "the same model's prediction shares the own error");
        assert_eq!(out.friction_std, 0.1);
        let mut out = mine;
        merge(&mut out, [remote(1, 0.2, true, 10 * S)].iter(), 10 * S, 60 * S, &P);
        // Equal variances (0.01): the mean halves the way, the variance halves.
        assert!((out.friction_mean - 0.4).abs() < 1e-4, "{}", out.friction_mean);
        assert!((out.friction_std - (0.005f32).sqrt()).abs() < 1e-4);
        assert!(out.measured_evidence > 0.0);
    }

    #[test]
    fn the_cap_keeps_a_remote_cell_from_outvoting_own_views() {
        let mut out = own(1, 10.0, 0.6, 10 * S);
        let mut e = remote(2, 0.6, false, 10 * S);
        e.evidence = 4.0; // capped at the sender: 4 views against 10
        merge(&mut out, [e].iter(), 10 * S, 60 * S, &P);
        assert_eq!(out.class_id, 1);
        assert!((out.class_probs[2] - 4.0 / 14.0).abs() < 1e-5);
    }

    #[test]
    fn a_newer_remote_condition_outweighs_an_old_own_one() {
        // Seen dry four minutes ago by this robot; wet a second ago by another.
        let mut out = own(1, 10.0, 0.6, 10 * S);
        let mut e = remote(1, 0.6, false, 249 * S);
        e.condition_probs = [0.0, 1.0, 0.0, 0.0];
        e.condition_id = 1;
        merge(&mut out, [e].iter(), 250 * S, 600 * S, &P);
        assert_eq!(out.condition_id, 1, "{:?}", out.condition_probs);
    }

    #[test]
    fn a_cell_known_only_from_others_holds_what_they_decided() {
        // The sender holds dry while its probabilities lean wet (its hysteresis): a map that
        // never saw the cell publishes dry, with the sender's probabilities.
        let mut out = Cell::default();
        let mut e = remote(1, 0.6, false, 10 * S);
        (e.condition_probs, e.condition_id) = ([0.45, 0.55, 0.0, 0.0], 0);
        merge(&mut out, [e].iter(), 10 * S, 600 * S, &P);
        assert_eq!((out.condition_id, out.condition_probs[1]), (0, 0.55));
        // Two senders decided differently: the weightier decision wins.
        let mut wet = remote(1, 0.6, false, 10 * S);
        (wet.condition_probs, wet.condition_id, wet.evidence) = ([0.3, 0.7, 0.0, 0.0], 1, 1.0);
        let mut out = Cell::default();
        merge(&mut out, [e, wet].iter(), 10 * S, 600 * S, &P);
        assert_eq!(out.condition_id, 0, "{:?}", out.condition_probs);
        // A decision for a condition the sender's own probabilities rule out is no vote.
        let mut odd = remote(1, 0.6, false, 10 * S);
        (odd.condition_probs, odd.condition_id) = ([0.2, 0.8, 0.0, 0.0], 2);
        let mut out = Cell::default();
        merge(&mut out, [odd].iter(), 10 * S, 600 * S, &P);
        assert_eq!(out.condition_id, 1);
    }

    #[test]
    fn a_long_faded_word_and_an_untrusted_one_count_less() {
        let e_new = remote(2, 0.6, false, 100 * S);
        let e_old = remote(2, 0.6, false, 10 * S);
        let weight_of = |e: RemoteEntry| {
            let mut out = own(1, 4.0, 0.6, 100 * S);
            merge(&mut out, [e].iter(), 100 * S, 600 * S, &P);
            out.class_probs[2]
        };
        assert!(weight_of(e_old) < weight_of(e_new));
        let untrusted = RemoteEntry { trust: 0.25, ..e_new };
        assert!(weight_of(untrusted) < weight_of(e_new));
    }

    #[test]
    fn a_shared_word_comes_back_as_the_same_cell_on_the_receivers_clock() {
        let mine = own(2, 6.0, 0.55, 10 * S);
        let word = to_evidence(&mine, (-3, 7), &[0.2, 0.5, 1.3], 12 * S).unwrap();
        assert_eq!((word.gx, word.gy, word.observed_age_ms, word.class_id), (-3, 7, 2_000, 2));
        assert_eq!(word.spectrum[..4], [51, 128, 255, 0], "quantised, clamped, zero past the bands");
        assert!(word.validate(4, 3, 3));
        // The receiver's clock reads 500 s: the word is 2 s old there too.
        let entry = RemoteEntry::from_evidence(&word, 500 * S, 1.0, 4.0, 1);
        assert_eq!(entry.observed_ns, 498 * S);
        assert_eq!(entry.measured_ns, 0);
        assert_eq!(entry.evidence, 4.0, "capped");
        let unknown = Cell { friction_std: f32::INFINITY, ..mine };
        assert!(to_evidence(&unknown, (0, 0), &[], 12 * S).is_none());
    }

    #[test]
    fn spectra_average_with_the_class_weights_and_a_cell_only_others_saw_takes_theirs() {
        let q = |r: f32| quantise_reflectance(r);
        let (a, b) = ([q(0.2), q(0.4)], [q(0.6), q(0.8)]);
        let e = remote(1, 0.5, false, 10 * S);
        // Never seen here: the senders' spectra alone, equal evidence, equal weight.
        let mut spectrum = [0.0, 0.0];
        assert!(merge_spectrum(&mut spectrum, 0.0, [(&e, &a[..]), (&e, &b[..])].into_iter(), 10 * S, &P));
        assert!((spectrum[0] - 0.4).abs() < 2.0 / 255.0 && (spectrum[1] - 0.6).abs() < 2.0 / 255.0, "{spectrum:?}");
        // Seen here with 12 views' evidence against a sender's 4 (capped): 3 : 1.
        let mut spectrum = [0.0, 1.0];
        assert!(merge_spectrum(&mut spectrum, 12.0, [(&e, &b[..])].into_iter(), 10 * S, &P));
        assert!((spectrum[0] - 0.15).abs() < 1e-2 && (spectrum[1] - 0.95).abs() < 1e-2, "{spectrum:?}");
        // A word with no class probabilities (wheels only) says nothing of the spectrum.
        let wheels = RemoteEntry { class_probs: [0.0; MAX_CLASSES], ..e };
        let mut spectrum = [0.3, 0.3];
        assert!(!merge_spectrum(&mut spectrum, 5.0, [(&wheels, &b[..])].into_iter(), 10 * S, &P));
        assert_eq!(spectrum, [0.3, 0.3]);
    }

    #[test]
    fn nothing_to_merge_leaves_the_cell_as_it_was() {
        let mine = own(1, 10.0, 0.6, 10 * S);
        let mut out = mine;
        assert!(!merge(&mut out, std::iter::empty(), 10 * S, 60 * S, &P));
        assert_eq!(out, mine);
    }
}
