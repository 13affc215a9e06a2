//! The map: what flows out of the daemon to planners.
//!
//! A keyframe on `<prefix>/map` is a [`MapHeader`] and `width × height` [`Cell`]s; updates
//! on `<prefix>/map/updates` carry the changed cells. Both are in the header's [`CellOrder`]:
//! the daemon publishes ring order, its own storage order, where a window shift renumbers no
//! cell (the cells that left come as cleared cells in the next update). Use
//! [`MapHeader::cell_index`], [`MapHeader::payload_index`] and [`MapHeader::cell_centre`],
//! which follow the order, or [`crate::replica::MapReplica`], which applies both kinds of
//! message and gives a row-major copy.

use iceoryx2::prelude::ZeroCopySend;

use crate::{CLASS_NAME_LEN, MAX_BANDS, MAX_CLASSES, MAX_CONDITIONS};

/// Bits of [`Cell::flags`].
pub mod cell_flags {
    /// The cell holds at least one observation.
    pub const OBSERVED: u8 = 1;
    /// The fused spectrum is far from every class prototype: unknown material.
    pub const NOVEL: u8 = 2;
    /// A condition shift was confirmed within the last shift-hold period.
    pub const SHIFTED: u8 = 4;
    /// The last observation is older than the configured staleness age.
    pub const STALE: u8 = 8;
}

/// Bits of [`Cell::provenance`]: where the cell's values came from.
pub mod provenance {
    /// Fused from camera observations (the model's predictions).
    pub const SEEN: u8 = 1;
    /// Friction fused from wheel or foot contacts (zero until the contact issue).
    pub const MEASURED: u8 = 2;
    /// The model's friction was corrected online from contacts on other cells (zero until
    /// the contact issue).
    pub const CORRECTED: u8 = 4;
    /// Restored from a snapshot and not observed since.
    pub const RESTORED: u8 = 8;
    /// Friction learned online from the wheels by an appearance → friction regressor
    /// (`[learner]`): set where the learner's variance is below the class-keyed
    /// correction's, in place of [`CORRECTED`].
    pub const LEARNED: u8 = 16;
    /// Evidence received from another robot of the fleet (`docs/fleet.md`).
    pub const REMOTE: u8 = 32;

    /// Every bit with its stable name (for `--json` and fleet answers), lowest first.
    pub const NAMES: [(u8, &str); 6] = [
        (SEEN, "seen"),
        (MEASURED, "measured"),
        (CORRECTED, "corrected"),
        (RESTORED, "restored"),
        (LEARNED, "learned"),
        (REMOTE, "remote"),
    ];
}

/// Bits of [`Cell::condition_evidence`]: which evidence decided the cell's condition (each
/// source that favours it over the strongest other condition by more than 2 : 1; `HEAD`
/// alone when none does, and always `HEAD` alone while the daemon's condition estimator is
/// off).
pub mod condition_evidence {
    /// The model's condition head.
    pub const HEAD: u8 = 1;
    /// The cell's own change of brightness against its reference.
    pub const CHANGE: u8 = 2;
    /// Its observed neighbours.
    pub const NEIGHBOURS: u8 = 4;
    /// Measured friction from wheel contacts against the cell's dry friction.
    pub const WHEELS: u8 = 8;
}

/// Sentinel for [`Cell::class_id`] when no class is known.
pub const NO_CLASS: u8 = u8::MAX;

/// Sentinel for [`Cell::condition_id`] when no surface condition is known.
pub const NO_CONDITION: u8 = u8::MAX;

/// One map cell, planner-first: everything needed to plan, no spectrum.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecCellV3")]
pub struct Cell {
    /// Fused class probabilities; entries past the map's class count are zero.
    pub class_probs: [f32; MAX_CLASSES],
    /// Fused surface-condition probabilities, in the header's condition order; entries past
    /// its condition count are zero (all zero until the model has a condition head).
    pub condition_probs: [f32; MAX_CONDITIONS],
    /// Fused friction coefficient.
    pub friction_mean: f32,
    /// Standard deviation of [`Self::friction_mean`].
    pub friction_std: f32,
    /// Probability of the argmax class.
    pub confidence: f32,
    /// How unlike known ground the fused spectrum is: with a v2 model the calibrated score
    /// in [0, 1] (the share of the model's validation patches lying closer; the NOVEL flag
    /// says when it passes `fusion.novelty-score-threshold`), with a v1 model the RMS
    /// reflectance distance to the nearest class prototype.
    pub novelty: f32,
    /// Total class evidence behind [`Self::class_probs`]: the quality-weighted, forgotten
    /// count of observations (0 when unobserved).
    pub evidence: f32,
    /// Evidence of measured (contact) friction, in observations of unit weight (zero until
    /// the contact issue).
    pub measured_evidence: f32,
    /// Stamp of the last fused observation (ns), 0 if never.
    pub last_observed_ns: u64,
    /// Stamp of the last confirmed condition shift (ns), 0 if never.
    pub last_shift_ns: u64,
    /// Stamp of the last fused contact measurement (ns), 0 if never (zero until the contact
    /// issue).
    pub last_measured_ns: u64,
    /// Stamp since which the current [`Self::condition_id`] has held (ns), 0 if unknown (the
    /// condition estimator off). Not [`Self::last_shift_ns`], a friction or spectral shift.
    pub condition_since_ns: u64,
    /// Number of fused observations.
    pub observations: u32,
    /// Number of fused contact measurements (zero until the contact issue).
    pub measurements: u32,
    /// Argmax class index, [`NO_CLASS`] when unobserved.
    pub class_id: u8,
    /// Argmax condition index, [`NO_CONDITION`] when unknown.
    pub condition_id: u8,
    /// [`cell_flags`] bits.
    pub flags: u8,
    /// [`provenance`] bits.
    pub provenance: u8,
    /// [`condition_evidence`] bits: what decided [`Self::condition_id`] (0 without one).
    pub condition_evidence: u8,
    /// Reserved, zero.
    pub reserved: [u8; 3],
}

impl Cell {
    /// A cell that was never observed.
    pub const UNOBSERVED: Cell = Cell {
        class_probs: [0.0; MAX_CLASSES],
        condition_probs: [0.0; MAX_CONDITIONS],
        friction_mean: 0.0,
        friction_std: 0.0,
        confidence: 0.0,
        novelty: 0.0,
        evidence: 0.0,
        measured_evidence: 0.0,
        last_observed_ns: 0,
        last_shift_ns: 0,
        last_measured_ns: 0,
        condition_since_ns: 0,
        observations: 0,
        measurements: 0,
        class_id: NO_CLASS,
        condition_id: NO_CONDITION,
        flags: 0,
        provenance: 0,
        condition_evidence: 0,
        reserved: [0; 3],
    };

    /// True when the cell holds at least one observation.
    pub fn is_observed(&self) -> bool {
        self.flags & cell_flags::OBSERVED != 0
    }

    /// True when both cells are equal but for what a keyframe refreshes as a cell ages
    /// without observation: its friction std and STALE flag.
    pub fn same_but_age(&self, other: &Cell) -> bool {
        let strip = |c: &Cell| Cell { friction_std: 0.0, flags: c.flags & !cell_flags::STALE, ..*c };
        strip(self) == strip(other)
    }
}

impl Default for Cell {
    fn default() -> Self {
        Self::UNOBSERVED
    }
}

crate::wire_enum! {
    /// What one message on `<prefix>/map` or `<prefix>/map/updates` is.
    pub enum MapMessageKind {
        /// Every cell of the window (on `<prefix>/map`, and to late joiners).
        Keyframe = 0 => "keyframe",
        /// The cells changed since the previous message of the same epoch.
        Update = 1 => "update",
        /// The map was cleared or replaced (window jump, restore, localisation jump): drop
        /// every cell and wait for the next keyframe.
        Reset = 2 => "reset",
    }
}

crate::wire_enum! {
    /// How a payload's cell indices map onto the window.
    pub enum CellOrder {
        /// `row * width + col`, `col` along +x from `origin_x`, `row` along +y from `origin_y`.
        RowMajor = 0 => "row_major",
        /// The daemon's ring: world cell (`origin_col + col`, `origin_row + row`) sits at
        /// `rem_euclid(row_world, height) * width + rem_euclid(col_world, width)`, so a window
        /// shift renumbers no cell.
        Ring = 1 => "ring",
    }
}

/// User header of the map (`<prefix>/map`) and of updates (`<prefix>/map/updates`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecMapHeaderV3")]
pub struct MapHeader {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// Classes in use (≤ [`MAX_CLASSES`]).
    pub class_count: u32,
    /// Publish counter, strictly increasing within an epoch.
    pub sequence: u64,
    /// Identifies one stretch of the map: the daemon run's start time (ns since the Unix
    /// epoch), moved on by every reset. A planner that sees it change drops what it holds;
    /// `sequence` never repeats within an epoch.
    pub epoch: u64,
    /// Sequence of the keyframe this message builds on (its own sequence for a keyframe).
    pub keyframe_sequence: u64,
    /// Stamp of the newest frame fused into this map (ns).
    pub stamp_ns: u64,
    /// Map-frame x of the window's lower-left corner (m).
    pub origin_x: f64,
    /// Map-frame y of the window's lower-left corner (m).
    pub origin_y: f64,
    /// World cell column of the window's lower-left cell (`origin_x / resolution`).
    pub origin_col: i64,
    /// World cell row of the window's lower-left cell (`origin_y / resolution`).
    pub origin_row: i64,
    /// Robot base x at `stamp_ns` (m).
    pub robot_x: f64,
    /// Robot base y at `stamp_ns` (m).
    pub robot_y: f64,
    /// Robot heading at `stamp_ns` (rad).
    pub robot_yaw: f64,
    /// Cell edge length (m).
    pub resolution: f32,
    /// Cells along x.
    pub width: u32,
    /// Cells along y.
    pub height: u32,
    /// Spectral bands on `<prefix>/map/spectra` and in updates.
    pub band_count: u32,
    /// Number of cells in the payload (`width × height` for keyframes, changed cells for
    /// updates, zero for a reset).
    pub cell_count: u32,
    /// [`MapMessageKind`] wire value.
    pub kind: u32,
    /// [`CellOrder`] wire value of the payload's indices.
    pub cell_order: u32,
    /// Surface conditions in use (≤ [`MAX_CONDITIONS`]; zero until the model has a condition
    /// head).
    pub condition_count: u32,
    /// First 16 bytes of the model file's SHA-256.
    pub model_id: [u8; 16],
    /// Class names, NUL-padded UTF-8 ([`crate::decode_name`]).
    pub class_names: [[u8; CLASS_NAME_LEN]; MAX_CLASSES],
    /// Condition names, NUL-padded UTF-8.
    pub condition_names: [[u8; CLASS_NAME_LEN]; MAX_CONDITIONS],
}

impl Default for MapHeader {
    fn default() -> Self {
        MapHeader {
            version: crate::IPC_VERSION,
            class_count: 0,
            sequence: 0,
            epoch: 0,
            keyframe_sequence: 0,
            stamp_ns: 0,
            origin_x: 0.0,
            origin_y: 0.0,
            origin_col: 0,
            origin_row: 0,
            robot_x: 0.0,
            robot_y: 0.0,
            robot_yaw: 0.0,
            resolution: 0.0,
            width: 0,
            height: 0,
            band_count: 0,
            cell_count: 0,
            kind: MapMessageKind::Keyframe as u32,
            cell_order: CellOrder::RowMajor as u32,
            condition_count: 0,
            model_id: [0; 16],
            class_names: [[0; CLASS_NAME_LEN]; MAX_CLASSES],
            condition_names: [[0; CLASS_NAME_LEN]; MAX_CONDITIONS],
        }
    }
}

impl MapHeader {
    /// Payload index of the cell holding map-frame point (x, y) in the header's
    /// [`CellOrder`], `None` outside the window.
    pub fn cell_index(&self, x: f64, y: f64) -> Option<usize> {
        let res = f64::from(self.resolution);
        if res <= 0.0 || !x.is_finite() || !y.is_finite() {
            return None;
        }
        let col = ((x - self.origin_x) / res).floor();
        let row = ((y - self.origin_y) / res).floor();
        if col < 0.0 || row < 0.0 || col >= f64::from(self.width) || row >= f64::from(self.height) {
            return None;
        }
        Some(self.payload_index(col as usize, row as usize))
    }

    /// Payload index of window cell (`col`, `row`), counted from the lower-left corner, in
    /// the header's [`CellOrder`].
    pub fn payload_index(&self, col: usize, row: usize) -> usize {
        let w = self.width as usize;
        if self.cell_order == CellOrder::Ring as u32 {
            let (w64, h64) = (i64::from(self.width.max(1)), i64::from(self.height.max(1)));
            let ring_col = (self.origin_col.wrapping_add(col as i64)).rem_euclid(w64) as usize;
            let ring_row = (self.origin_row.wrapping_add(row as i64)).rem_euclid(h64) as usize;
            ring_row * w + ring_col
        } else {
            row * w + col
        }
    }

    /// Window cell (`col`, `row`) of payload index `index`, the inverse of
    /// [`Self::payload_index`].
    pub fn window_cell(&self, index: usize) -> (usize, usize) {
        let w = self.width.max(1) as usize;
        let (ring_row, ring_col) = (index / w, index % w);
        if self.cell_order == CellOrder::Ring as u32 {
            let (w64, h64) = (i64::from(self.width.max(1)), i64::from(self.height.max(1)));
            let col = (ring_col as i64 - self.origin_col).rem_euclid(w64) as usize;
            let row = (ring_row as i64 - self.origin_row).rem_euclid(h64) as usize;
            (col, row)
        } else {
            (ring_col, ring_row)
        }
    }

    /// Map-frame centre of the cell at payload index `index`.
    pub fn cell_centre(&self, index: usize) -> (f64, f64) {
        let res = f64::from(self.resolution);
        let (col, row) = self.window_cell(index);
        (self.origin_x + (col as f64 + 0.5) * res, self.origin_y + (row as f64 + 0.5) * res)
    }

    /// Name of class `id`, `"?"` when out of range.
    pub fn class_name(&self, id: usize) -> &str {
        if id < self.class_count as usize && id < MAX_CLASSES {
            crate::decode_name(&self.class_names[id])
        } else {
            "?"
        }
    }

    /// Name of condition `id`, `"?"` when out of range.
    pub fn condition_name(&self, id: usize) -> &str {
        if id < self.condition_count as usize && id < MAX_CONDITIONS {
            crate::decode_name(&self.condition_names[id])
        } else {
            "?"
        }
    }

    /// The message's kind, `None` for an unknown wire value.
    pub fn message_kind(&self) -> Option<MapMessageKind> {
        MapMessageKind::from_wire(self.kind)
    }
}

/// User header of `<prefix>/map/spectra`: `band_count × cell_count` f32 follow, cell-major
/// (cell `i`'s bands at `i * band_count ..`), in the same cell order as the snapshot.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecSpectraHeaderV3")]
pub struct SpectraHeader {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// Bands per cell (≤ [`MAX_BANDS`]).
    pub band_count: u32,
    /// Sequence of the keyframe these spectra belong to.
    pub sequence: u64,
    /// The daemon run ([`MapHeader::epoch`]).
    pub epoch: u64,
    /// Cells in the payload.
    pub cell_count: u32,
    /// [`CellOrder`] wire value, as the keyframe's.
    pub cell_order: u32,
    /// Band centres (nm); entries past `band_count` are zero.
    pub wavelengths_nm: [f32; MAX_BANDS],
}

impl Default for SpectraHeader {
    fn default() -> Self {
        SpectraHeader {
            version: crate::IPC_VERSION,
            band_count: 0,
            sequence: 0,
            epoch: 0,
            cell_count: 0,
            cell_order: CellOrder::RowMajor as u32,
            wavelengths_nm: [0.0; MAX_BANDS],
        }
    }
}

/// One changed cell on `<prefix>/map/updates`, with its spectrum.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecCellUpdateV3")]
pub struct CellUpdate {
    /// Index in the header's [`CellOrder`].
    pub index: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// The cell's new state.
    pub cell: Cell,
    /// Its fused spectrum; bands past the header's `band_count` are zero.
    pub spectrum: [f32; MAX_BANDS],
}

impl Default for CellUpdate {
    fn default() -> Self {
        CellUpdate { index: 0, reserved: 0, cell: Cell::UNOBSERVED, spectrum: [0.0; MAX_BANDS] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> MapHeader {
        MapHeader { origin_x: -5.0, origin_y: -5.0, resolution: 0.5, width: 20, height: 20, ..Default::default() }
    }

    #[test]
    fn ring_indices_invert_and_a_shift_keeps_a_cell_where_it_is() {
        let ring = MapHeader { cell_order: CellOrder::Ring as u32, origin_col: -10, origin_row: -10, ..header() };
        for index in 0..400 {
            let (col, row) = ring.window_cell(index);
            assert_eq!(ring.payload_index(col, row), index);
            let (x, y) = ring.cell_centre(index);
            assert_eq!(ring.cell_index(x, y), Some(index));
        }
        // The window moves one cell along +x: the world point keeps its payload index.
        let moved = MapHeader { origin_col: -9, origin_x: -4.5, ..ring };
        assert_eq!(moved.cell_index(0.1, 0.1), ring.cell_index(0.1, 0.1));
    }

    #[test]
    fn cell_index_and_centre_agree() {
        let h = header();
        let i = h.cell_index(0.1, -4.9).unwrap();
        assert_eq!(i, 10);
        assert_eq!(h.cell_centre(i), (0.25, -4.75));
        assert_eq!(h.cell_index(5.0, 0.0), None);
        assert_eq!(h.cell_index(-5.01, 0.0), None);
        assert_eq!(h.cell_index(f64::NAN, 0.0), None);
    }
}
