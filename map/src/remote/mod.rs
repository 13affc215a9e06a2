//! `RemoteLayer`: what other robots of a fleet said about the cells of this map's window,
//! kept apart from the map's own evidence (it is never re-shared and never in a snapshot).
//!
//! Each robot has a row of the layer; a robot's latest word on a cell replaces its earlier
//! one, so a re-sent or overlapping message never counts twice, and each robot counts once
//! however many messages named the cell. A robot that restarts (a newer epoch) loses its old
//! words; a message of an older epoch, or one whose sequence this robot already sent, is
//! stale. The words meet the own cell only when a cell is published ([`entry::merge`]).

pub mod entry;

use terraspec_ipc::evidence::{EvidenceKind, RemoteRejection, ROBOT_NAME_LEN};

use entry::{MergeParams, RemoteEntry};

/// A remote measurement teaches the learner once the sender's wheels left the cell this
/// long ago (and a later one only this long after it: another drive over the cell).
pub const SETTLED_NS: u64 = 1_000_000_000;

/// How the layer keeps and weighs remote words (`[remote]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RemoteSettings {
    /// `remote.max-robots`.
    pub max_robots: usize,
    /// `remote.age-scale-s`.
    pub age_scale_s: f32,
    /// `remote.evidence-cap`.
    pub evidence_cap: f32,
}

impl From<&terraspec_core::config::raw::RawRemote> for RemoteSettings {
    fn from(r: &terraspec_core::config::raw::RawRemote) -> Self {
        RemoteSettings {
            max_robots: r.max_robots as usize,
            age_scale_s: r.age_scale_s as f32,
            evidence_cap: r.evidence_cap as f32,
        }
    }
}

/// One robot the layer holds words from.
#[derive(Debug, Clone, PartialEq)]
struct Robot {
    name: String,
    epoch: u64,
    /// The newest update's sequence taken in `epoch`.
    update: u64,
    /// The newest keyframe's sequence and part taken in `epoch` (a keyframe may be older
    /// than updates already taken: a late joiner asks for it).
    keyframe: (u64, u16),
    /// Cells of the window holding a word from it.
    cells: u32,
    /// Its word per slot (allocated when the robot is first heard: memory grows with the
    /// robots present, never in the hot path).
    words: Vec<Option<RemoteEntry>>,
    /// Its quantised spectrum per slot, `bands` bytes each, for the words that carried one
    /// (allocated when its first spectrum arrives; empty for a robot that shares none).
    spectra: Vec<u8>,
}

/// Remote words per cell and robot, for the window's slots.
#[derive(Debug, Clone)]
pub struct RemoteLayer {
    settings: RemoteSettings,
    robots: Vec<Option<Robot>>,
    slots: usize,
    bands: usize,
}

/// What one message is, for [`RemoteLayer::admit`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageId<'a> {
    /// The sending robot.
    pub robot: &'a str,
    /// Its daemon's epoch.
    pub epoch: u64,
    /// The message's sequence in that epoch.
    pub sequence: u64,
    /// Update or keyframe (a keyframe's parts share a sequence).
    pub kind: EvidenceKind,
    /// The keyframe part.
    pub part: u16,
}

impl RemoteLayer {
    /// A layer for `slots` cells of `bands` spectrum bands and at most
    /// `settings.max_robots` robots at once.
    pub fn new(slots: usize, bands: usize, settings: RemoteSettings) -> RemoteLayer {
        RemoteLayer { settings, robots: vec![None; settings.max_robots.max(1)], slots, bands }
    }

    /// Most views a remote cell's evidence counts for.
    pub fn evidence_cap(&self) -> f32 {
        self.settings.evidence_cap
    }

    /// What [`entry::merge`] weighs this layer's words by, with the fusion's friction
    /// process noise `friction_process_noise`.
    pub fn merge_params(&self, friction_process_noise: f32) -> MergeParams {
        MergeParams {
            age_scale_s: self.settings.age_scale_s,
            evidence_cap: self.settings.evidence_cap,
            friction_process_noise,
        }
    }

    /// Robots the layer holds words from, with the cells of the window each holds.
    pub fn robots(&self) -> impl Iterator<Item = (&str, u32)> + '_ {
        self.robots.iter().flatten().map(|r| (r.name.as_str(), r.cells))
    }

    /// Decides whether message `id` may be taken, and returns the robot's row for it: a new
    /// robot takes a free row ([`RemoteRejection::Robots`] when none is left); a newer epoch
    /// forgets the robot's old words first (their slots go to `forgotten`); an older epoch,
    /// or a sequence (keyframe part) already taken, is [`RemoteRejection::Stale`].
    pub fn admit(&mut self, id: &MessageId<'_>, forgotten: &mut Vec<usize>) -> Result<usize, RemoteRejection> {
        if id.robot.is_empty() || id.robot.len() > ROBOT_NAME_LEN {
            return Err(RemoteRejection::Header);
        }
        let row = match self.row_of(id.robot) {
            Some(row) => row,
            None => {
                let row = self.robots.iter().position(Option::is_none).ok_or(RemoteRejection::Robots)?;
                self.robots[row] = Some(Robot {
                    name: id.robot.to_string(),
                    epoch: id.epoch,
                    update: 0,
                    keyframe: (0, 0),
                    cells: 0,
                    words: vec![None; self.slots],
                    spectra: Vec::new(),
                });
                row
            }
        };
        let robot = self.robots[row].as_ref().expect("the row is in use");
        if id.epoch < robot.epoch {
            return Err(RemoteRejection::Stale);
        }
        if id.epoch > robot.epoch {
            self.clear_row(row, forgotten);
            let robot = self.robots[row].as_mut().expect("the row is in use");
            (robot.epoch, robot.update, robot.keyframe) = (id.epoch, 0, (0, 0));
        }
        let robot = self.robots[row].as_mut().expect("the row is in use");
        let fresh = match id.kind {
            EvidenceKind::Keyframe => {
                let (sequence, part) = robot.keyframe;
                id.sequence > sequence || (id.sequence == sequence && id.part > part)
            }
            _ => id.sequence > robot.update,
        };
        if !fresh {
            return Err(RemoteRejection::Stale);
        }
        match id.kind {
            EvidenceKind::Keyframe => robot.keyframe = (id.sequence, id.part),
            _ => robot.update = id.sequence,
        }
        Ok(row)
    }

    /// Forgets every word of robot `name` and frees its row; the slots that held one go to
    /// `forgotten`. False when the layer holds nothing from it.
    pub fn forget(&mut self, name: &str, forgotten: &mut Vec<usize>) -> bool {
        let Some(row) = self.row_of(name) else { return false };
        self.clear_row(row, forgotten);
        self.robots[row] = None;
        true
    }

    /// Puts robot row `row`'s word on slot `slot`, with its quantised `spectrum` of this
    /// layer's bands if it carried one, in place of its earlier one, unless that came from a
    /// later message (a keyframe asked for late may be older than an update); false when it
    /// was kept.
    pub fn put(&mut self, slot: usize, row: usize, entry: RemoteEntry, spectrum: Option<&[u8]>) -> bool {
        let (b, slots) = (self.bands, self.slots);
        let Some(robot) = self.robots[row].as_mut() else { return false };
        let mut entry = entry;
        match &robot.words[slot] {
            Some(held) if held.sequence > entry.sequence => return false,
            Some(held) => entry.taught_ns = held.taught_ns,
            None => robot.cells += 1,
        }
        entry.has_spectrum = false;
        if let Some(spectrum) = spectrum.filter(|s| b > 0 && s.len() >= b) {
            if robot.spectra.is_empty() {
                robot.spectra = vec![0; slots * b];
            }
            robot.spectra[slot * b..(slot + 1) * b].copy_from_slice(&spectrum[..b]);
            entry.has_spectrum = true;
        }
        robot.words[slot] = Some(entry);
        true
    }

    /// The words on slot `slot` that carried a spectrum, each with it (this layer's bands,
    /// quantised).
    pub fn spectra(&self, slot: usize) -> impl Iterator<Item = (&RemoteEntry, &[u8])> + '_ {
        let b = self.bands;
        self.robots.iter().flatten().filter_map(move |r| {
            let word = r.words[slot].as_ref().filter(|w| w.has_spectrum)?;
            Some((word, &r.spectra[slot * b..(slot + 1) * b]))
        })
    }

    /// The friction robot row `row`'s word on slot `slot` may teach this map's learner at
    /// `now_ns`, once per drive over the cell: measured by the sender's wheels, the wheels
    /// gone from it for [`SETTLED_NS`] (so the measurement is whole), and not within
    /// [`SETTLED_NS`] of the measurement already taught. Marks it taught.
    pub fn teach(&mut self, slot: usize, row: usize, now_ns: u64) -> Option<f32> {
        let word = self.robots[row].as_mut()?.words[slot].as_mut()?;
        let settled = now_ns.saturating_sub(word.measured_ns) >= SETTLED_NS;
        let new = word.measured_ns > word.taught_ns.saturating_add(SETTLED_NS);
        if !(word.is_measured() && settled && new) {
            return None;
        }
        word.taught_ns = word.measured_ns;
        Some(word.friction_mean)
    }

    /// The words on slot `slot`, one per robot that said something.
    pub fn words(&self, slot: usize) -> impl Iterator<Item = &RemoteEntry> + Clone {
        self.robots.iter().flatten().filter_map(move |r| r.words[slot].as_ref())
    }

    /// True when some robot said something of slot `slot`.
    pub fn has_words(&self, slot: usize) -> bool {
        self.words(slot).next().is_some()
    }

    /// Forgets every word on slot `slot` (its cell left the window).
    pub fn clear_slot(&mut self, slot: usize) {
        for robot in self.robots.iter_mut().flatten() {
            if robot.words[slot].take().is_some() {
                robot.cells -= 1;
            }
        }
    }

    fn row_of(&self, name: &str) -> Option<usize> {
        self.robots.iter().position(|r| r.as_ref().is_some_and(|r| r.name == name))
    }

    fn clear_row(&mut self, row: usize, forgotten: &mut Vec<usize>) {
        let Some(robot) = self.robots[row].as_mut() else { return };
        for (slot, word) in robot.words.iter_mut().enumerate() {
            if word.take().is_some() {
                forgotten.push(slot);
            }
        }
        robot.cells = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use terraspec_ipc::evidence::EvidenceCell;

    fn word(friction: f32) -> RemoteEntry {
        word_of(friction, 1)
    }

    fn word_of(friction: f32, sequence: u64) -> RemoteEntry {
        let cell = EvidenceCell {
            friction_mean: friction,
            friction_std: 0.1,
            evidence: 2.0,
            observed_age_ms: 100,
            ..Default::default()
        };
        RemoteEntry::from_evidence(&cell, 5_000_000_000, 1.0, 4.0, sequence)
    }

    fn new_layer(slots: usize, max_robots: usize) -> RemoteLayer {
        RemoteLayer::new(slots, 2, RemoteSettings { max_robots, age_scale_s: 120.0, evidence_cap: 4.0 })
    }

    fn id(robot: &str, epoch: u64, sequence: u64) -> MessageId<'_> {
        MessageId { robot, epoch, sequence, kind: EvidenceKind::Update, part: 0 }
    }

    #[test]
    fn a_robots_later_word_replaces_its_earlier_one_and_counts_once() {
        let mut layer = new_layer(4, 2);
        let mut forgotten = Vec::new();
        let a = layer.admit(&id("a", 1, 1), &mut forgotten).unwrap();
        layer.put(2, a, word(0.5), None);
        let a = layer.admit(&id("a", 1, 2), &mut forgotten).unwrap();
        layer.put(2, a, word_of(0.3, 2), None);
        let words: Vec<f32> = layer.words(2).map(|w| w.friction_mean).collect();
        assert_eq!(words, [0.3]);
        assert_eq!(layer.robots().collect::<Vec<_>>(), [("a", 1)]);
    }

    #[test]
    fn re_sent_and_older_messages_are_stale_and_a_new_epoch_forgets_the_old_words() {
        let mut layer = new_layer(4, 2);
        let mut forgotten = Vec::new();
        let a = layer.admit(&id("a", 5, 3), &mut forgotten).unwrap();
        layer.put(1, a, word(0.5), None);
        assert_eq!(layer.admit(&id("a", 5, 3), &mut forgotten), Err(RemoteRejection::Stale));
        assert_eq!(layer.admit(&id("a", 4, 9), &mut forgotten), Err(RemoteRejection::Stale));
        // The parts of one keyframe share its sequence.
        let key = |part| MessageId { kind: EvidenceKind::Keyframe, part, ..id("a", 5, 4) };
        assert!(layer.admit(&key(0), &mut forgotten).is_ok());
        assert!(layer.admit(&key(1), &mut forgotten).is_ok());
        assert_eq!(layer.admit(&key(1), &mut forgotten), Err(RemoteRejection::Stale));
        // A keyframe asked for late may be older than an update taken: it is admitted, but
        // fills only the cells no later word covers.
        let late = MessageId { kind: EvidenceKind::Keyframe, part: 0, ..id("a", 5, 2) };
        let mut fresh = layer.clone();
        assert!(fresh.admit(&late, &mut forgotten).is_err(), "older than the keyframe already taken");
        let mut other = new_layer(4, 2);
        let row = other.admit(&id("a", 5, 9), &mut forgotten).unwrap();
        assert!(other.put(0, row, word_of(0.5, 9), None));
        let row = other.admit(&late, &mut forgotten).unwrap();
        assert!(!other.put(0, row, word_of(0.1, 2), None), "an older keyframe's word replaced a newer one");
        assert!(other.put(1, row, word_of(0.1, 2), None));
        // A restart: a new epoch, sequences from 1 again.
        assert!(layer.admit(&id("a", 6, 1), &mut forgotten).is_ok());
        assert_eq!(forgotten, [1]);
        assert!(!layer.has_words(1));
    }

    #[test]
    fn a_robot_beyond_the_limit_is_refused_until_one_is_forgotten() {
        let mut layer = new_layer(2, 2);
        let mut forgotten = Vec::new();
        for name in ["a", "b"] {
            let row = layer.admit(&id(name, 1, 1), &mut forgotten).unwrap();
            layer.put(0, row, word(0.4), None);
        }
        assert_eq!(layer.admit(&id("c", 1, 1), &mut forgotten), Err(RemoteRejection::Robots));
        assert!(layer.forget("a", &mut forgotten));
        assert_eq!(forgotten, [0]);
        assert!(layer.admit(&id("c", 1, 1), &mut forgotten).is_ok());
        assert_eq!(layer.words(0).count(), 1);
        assert_eq!(layer.admit(&id("", 1, 1), &mut forgotten), Err(RemoteRejection::Header));
    }

    #[test]
    fn a_spectrum_stays_with_its_word_and_a_word_without_one_drops_it() {
        let mut layer = new_layer(3, 2);
        let mut forgotten = Vec::new();
        let row = layer.admit(&id("a", 1, 1), &mut forgotten).unwrap();
        assert!(layer.put(1, row, word(0.4), Some(&[10, 20])));
        let held: Vec<(f32, Vec<u8>)> = layer.spectra(1).map(|(w, s)| (w.friction_mean, s.to_vec())).collect();
        assert_eq!(held, [(0.4, vec![10, 20])]);
        assert_eq!(layer.spectra(0).count(), 0);
        let row = layer.admit(&id("a", 1, 2), &mut forgotten).unwrap();
        assert!(layer.put(1, row, word_of(0.3, 2), None));
        assert_eq!(layer.spectra(1).count(), 0, "the newer word carried none");
        assert!(layer.put(2, row, word_of(0.3, 2), Some(&[1])), "too few bands: the word, not the spectrum");
        assert_eq!(layer.spectra(2).count(), 0);
    }

    #[test]
    fn a_slot_leaving_the_window_loses_its_words() {
        let mut layer = new_layer(3, 2);
        let row = layer.admit(&id("a", 1, 1), &mut Vec::new()).unwrap();
        layer.put(1, row, word(0.4), None);
        layer.clear_slot(1);
        assert!(!layer.has_words(1));
        assert_eq!(layer.robots().collect::<Vec<_>>(), [("a", 0)]);
    }
}
