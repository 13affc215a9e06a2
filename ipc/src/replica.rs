//! A planner's copy of the map, kept current from keyframes and updates.
//!
//! The daemon publishes a keyframe (every cell, on `<prefix>/map`, with its spectra on
//! `<prefix>/map/spectra`) once a second and to late joiners, and after each frame an update
//! (the changed cells with their spectra, on `<prefix>/map/updates`). Both use ring order
//! ([`CellOrder::Ring`]): a window shift renumbers no cell, and the cells that left the
//! window come as cleared cells in the next update. A reset ([`MapMessageKind::Reset`]: a
//! window jump, a restore) is one message, followed by a keyframe.
//!
//! [`MapReplica`] applies them in sequence order. An update that arrives before the
//! keyframe it follows (the services are separate queues) is held back and applied once
//! the keyframe is in; a gap in the sequence, a reset or a new epoch (the daemon restarted)
//! make the replica wait for the next keyframe rather than show a wrong map.

use std::collections::VecDeque;

use crate::map::{Cell, CellOrder, CellUpdate, MapHeader, MapMessageKind, SpectraHeader};

/// Updates held back while a keyframe is awaited, at most.
const HELD_UPDATES: usize = 64;

/// What one message did to the replica.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// A keyframe replaced every cell.
    Keyframe,
    /// An update changed its cells.
    Update,
    /// Held back until its keyframe arrives.
    Held,
    /// Older than the replica: ignored.
    Old,
    /// A reset, a sequence gap or a new epoch: the replica waits for a keyframe.
    Invalidated,
    /// Malformed (wrong version, kind, order or sizes): ignored.
    Rejected,
}

/// One held-back update: its header, cells and spectra.
#[derive(Debug, Clone)]
struct Held {
    header: MapHeader,
    updates: Vec<CellUpdate>,
}

/// A planner-side map built from keyframes and updates.
#[derive(Debug, Clone, Default)]
pub struct MapReplica {
    header: Option<MapHeader>,
    cells: Vec<Cell>,
    spectra: Vec<f32>,
    spectra_header: Option<SpectraHeader>,
    valid: bool,
    held: VecDeque<Held>,
}

impl MapReplica {
    /// An empty replica waiting for its first keyframe.
    pub fn new() -> MapReplica {
        MapReplica::default()
    }

    /// True once a keyframe is in and no gap or reset has happened since.
    pub fn is_valid(&self) -> bool {
        self.valid
    }

    /// The header of the last message applied (origin, robot and stamp follow updates).
    pub fn header(&self) -> Option<&MapHeader> {
        self.header.as_ref().filter(|_| self.valid)
    }

    /// Every cell, in the header's ring order.
    pub fn cells(&self) -> &[Cell] {
        if self.valid {
            &self.cells
        } else {
            &[]
        }
    }

    /// Whether the keyframe's spectra are in.
    pub fn has_spectra(&self) -> bool {
        self.header().is_some() && self.spectra_header.is_some()
    }

    /// Spectrum of cell `index` (ring order), when the keyframe's spectra are in.
    pub fn spectrum(&self, index: usize) -> Option<&[f32]> {
        let h = self.header()?;
        self.spectra_header?;
        let b = h.band_count as usize;
        self.spectra.get(index * b..(index + 1) * b)
    }

    /// The cell holding map-frame point (x, y).
    pub fn cell_at(&self, x: f64, y: f64) -> Option<&Cell> {
        self.cells.get(self.header()?.cell_index(x, y)?)
    }

    /// Applies a keyframe from `<prefix>/map`.
    pub fn apply_keyframe(&mut self, header: &MapHeader, cells: &[Cell]) -> Applied {
        let well_formed = header.version == crate::IPC_VERSION
            && header.message_kind() == Some(MapMessageKind::Keyframe)
            && CellOrder::from_wire(header.cell_order).is_some()
            && cells.len() == header.width as usize * header.height as usize
            && header.cell_count as usize == cells.len();
        if !well_formed {
            return Applied::Rejected;
        }
        if self.valid && self.header.is_some_and(|h| h.epoch == header.epoch && h.sequence >= header.sequence) {
            return Applied::Old;
        }
        self.cells.clear();
        self.cells.extend_from_slice(cells);
        if self.header.is_none_or(|h| h.epoch != header.epoch || h.band_count != header.band_count) {
            self.spectra_header = None;
        }
        let b = header.band_count as usize;
        self.spectra.resize(cells.len() * b, 0.0);
        self.header = Some(*header);
        self.valid = true;
        self.replay_held();
        Applied::Keyframe
    }

    /// Applies the keyframe's spectra from `<prefix>/map/spectra` (same sequence, or a later
    /// one of the same epoch whose updates are all in: spectra follow updates too).
    pub fn apply_spectra(&mut self, header: &SpectraHeader, values: &[f32]) -> Applied {
        let Some(h) = self.header.filter(|_| self.valid) else { return Applied::Held };
        let expected = (h.width * h.height * h.band_count) as usize;
        if header.version != crate::IPC_VERSION
            || header.epoch != h.epoch
            || header.band_count != h.band_count
            || header.cell_order != h.cell_order
            || values.len() != expected
        {
            return Applied::Rejected;
        }
        if header.sequence != h.keyframe_sequence {
            return Applied::Old;
        }
        self.spectra.copy_from_slice(values);
        self.spectra_header = Some(*header);
        Applied::Keyframe
    }

    /// Applies one message from `<prefix>/map/updates`.
    pub fn apply_update(&mut self, header: &MapHeader, updates: &[CellUpdate]) -> Applied {
        let kind = header.message_kind();
        if header.version != crate::IPC_VERSION
            || !matches!(kind, Some(MapMessageKind::Update | MapMessageKind::Reset))
            || header.cell_count as usize != updates.len()
        {
            return Applied::Rejected;
        }
        let Some(current) = self.header.filter(|_| self.valid) else {
            self.hold(header, updates);
            return Applied::Held;
        };
        if header.epoch != current.epoch {
            self.valid = false;
            self.hold(header, updates);
            return Applied::Invalidated;
        }
        if header.sequence <= current.sequence {
            return Applied::Old;
        }
        if header.sequence != current.sequence + 1 || kind == Some(MapMessageKind::Reset) {
            self.valid = false;
            self.hold(header, updates);
            return Applied::Invalidated;
        }
        self.write(header, updates)
    }

    fn write(&mut self, header: &MapHeader, updates: &[CellUpdate]) -> Applied {
        let b = header.band_count as usize;
        let n = self.cells.len();
        if updates.iter().any(|u| u.index as usize >= n) || b > crate::MAX_BANDS {
            self.valid = false;
            return Applied::Rejected;
        }
        for u in updates {
            let i = u.index as usize;
            self.cells[i] = u.cell;
            self.spectra[i * b..(i + 1) * b].copy_from_slice(&u.spectrum[..b]);
        }
        self.header = Some(*header);
        Applied::Update
    }

    fn hold(&mut self, header: &MapHeader, updates: &[CellUpdate]) {
        if header.message_kind() == Some(MapMessageKind::Reset) {
            self.held.clear();
            return;
        }
        if self.held.len() == HELD_UPDATES {
            self.held.pop_front();
        }
        self.held.push_back(Held { header: *header, updates: updates.to_vec() });
    }

    /// Applies the held updates that follow the keyframe just loaded, in sequence order.
    fn replay_held(&mut self) {
        let mut held: Vec<Held> = self.held.drain(..).collect();
        held.sort_by_key(|h| h.header.sequence);
        for h in held {
            let Some(current) = self.header else { return };
            if h.header.epoch != current.epoch || h.header.sequence <= current.sequence {
                continue;
            }
            if h.header.sequence != current.sequence + 1 {
                // A gap: keep the rest for the next keyframe.
                self.hold(&h.header, &h.updates);
                continue;
            }
            self.write(&h.header, &h.updates);
        }
    }

    /// The cells in row-major order (`row * width + col`), as a v1 planner read them.
    pub fn row_major(&self, out: &mut Vec<Cell>) {
        out.clear();
        let Some(h) = self.header() else { return };
        for row in 0..h.height as usize {
            for col in 0..h.width as usize {
                out.push(self.cells[h.payload_index(col, row)]);
            }
        }
    }

    /// The header for [`Self::row_major`]'s cells: the last one applied, with
    /// [`CellOrder::RowMajor`] and every cell counted.
    pub fn row_major_header(&self) -> Option<MapHeader> {
        let h = self.header()?;
        Some(MapHeader { cell_order: CellOrder::RowMajor as u32, cell_count: h.width * h.height, ..*h })
    }

    /// The spectra in row-major cell order, with their header (order set to row-major),
    /// once the keyframe's spectra are in.
    pub fn row_major_spectra(&self) -> Option<(SpectraHeader, Vec<f32>)> {
        let h = self.header()?;
        let sh = self.spectra_header?;
        let b = h.band_count as usize;
        let mut out = Vec::with_capacity(self.spectra.len());
        for row in 0..h.height as usize {
            for col in 0..h.width as usize {
                let i = h.payload_index(col, row);
                out.extend_from_slice(&self.spectra[i * b..(i + 1) * b]);
            }
        }
        Some((SpectraHeader { cell_order: CellOrder::RowMajor as u32, ..sh }, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: u32 = 4;
    const H: u32 = 3;

    fn header(kind: MapMessageKind, sequence: u64, cell_count: u32) -> MapHeader {
        MapHeader {
            sequence,
            epoch: 9,
            keyframe_sequence: 10,
            width: W,
            height: H,
            band_count: 2,
            resolution: 0.5,
            origin_col: -2,
            origin_row: -1,
            origin_x: -1.0,
            origin_y: -0.5,
            cell_count,
            kind: kind as u32,
            cell_order: CellOrder::Ring as u32,
            ..Default::default()
        }
    }

    fn keyframe() -> (MapHeader, Vec<Cell>) {
        (header(MapMessageKind::Keyframe, 10, W * H), vec![Cell::UNOBSERVED; (W * H) as usize])
    }

    fn update(sequence: u64, index: u32, observations: u32) -> (MapHeader, Vec<CellUpdate>) {
        let cell = Cell { observations, ..Cell::UNOBSERVED };
        let mut u = CellUpdate { index, cell, ..Default::default() };
        u.spectrum[..2].copy_from_slice(&[0.25, observations as f32]);
        (header(MapMessageKind::Update, sequence, 1), vec![u])
    }

    #[test]
    fn updates_after_a_keyframe_apply_in_order_and_old_ones_are_ignored() {
        let mut r = MapReplica::new();
        let (kh, kc) = keyframe();
        assert_eq!(r.apply_keyframe(&kh, &kc), Applied::Keyframe);
        let (h, u) = update(11, 5, 3);
        assert_eq!(r.apply_update(&h, &u), Applied::Update);
        assert_eq!(r.cells()[5].observations, 3);
        assert_eq!(r.spectrum(5), None, "no spectra keyframe yet");
        assert_eq!(r.apply_update(&h, &u), Applied::Old);
        let (h, u) = update(13, 5, 4);
        assert_eq!(r.apply_update(&h, &u), Applied::Invalidated, "12 is missing");
        assert!(!r.is_valid() && r.cells().is_empty());
    }

    #[test]
    fn an_update_that_overtakes_its_keyframe_is_held_and_replayed() {
        let mut r = MapReplica::new();
        let (h, u) = update(11, 7, 2);
        assert_eq!(r.apply_update(&h, &u), Applied::Held);
        let (kh, kc) = keyframe();
        assert_eq!(r.apply_keyframe(&kh, &kc), Applied::Keyframe);
        assert_eq!((r.cells()[7].observations, r.header().unwrap().sequence), (2, 11));
        let spectra = SpectraHeader {
            band_count: 2,
            sequence: 10,
            epoch: 9,
            cell_count: W * H,
            cell_order: CellOrder::Ring as u32,
            ..Default::default()
        };
        assert_eq!(r.apply_spectra(&spectra, &[0.5; (W * H * 2) as usize]), Applied::Keyframe);
        assert_eq!(r.spectrum(0), Some(&[0.5, 0.5][..]));
    }

    #[test]
    fn a_reset_or_a_new_epoch_waits_for_the_next_keyframe() {
        let mut r = MapReplica::new();
        let (kh, kc) = keyframe();
        r.apply_keyframe(&kh, &kc);
        assert_eq!(r.apply_update(&header(MapMessageKind::Reset, 11, 0), &[]), Applied::Invalidated);
        assert!(!r.is_valid());
        let next = MapHeader { sequence: 12, keyframe_sequence: 12, ..kh };
        assert_eq!(r.apply_keyframe(&next, &kc), Applied::Keyframe);
        let (mut h, u) = update(13, 1, 1);
        h.epoch = 10;
        assert_eq!(r.apply_update(&h, &u), Applied::Invalidated, "the daemon restarted");
    }

    #[test]
    fn malformed_messages_are_rejected() {
        let mut r = MapReplica::new();
        let (kh, kc) = keyframe();
        assert_eq!(r.apply_keyframe(&MapHeader { version: 1, ..kh }, &kc), Applied::Rejected);
        assert_eq!(r.apply_keyframe(&kh, &kc[1..]), Applied::Rejected);
        r.apply_keyframe(&kh, &kc);
        let (h, u) = update(11, W * H, 1);
        assert_eq!(r.apply_update(&h, &u), Applied::Rejected, "index past the window");
        assert!(!r.is_valid());
    }

    #[test]
    fn ring_order_maps_back_to_row_major_and_world_points() {
        let mut r = MapReplica::new();
        let (kh, mut kc) = keyframe();
        // World cell (origin_col + 1, origin_row + 2) = (-1, 1): ring index 1*4 + 3 = 7.
        kc[7].observations = 42;
        r.apply_keyframe(&kh, &kc);
        let mut rows = Vec::new();
        r.row_major(&mut rows);
        assert_eq!(rows[2 * W as usize + 1].observations, 42);
        assert_eq!(r.cell_at(-1.0 + 0.5 + 0.1, -0.5 + 1.0 + 0.1).unwrap().observations, 42);
    }
}
