//! The map: what flows out of the daemon to planners.
//!
//! The snapshot on `<prefix>/map` is a [`MapHeader`] and `width × height` [`Cell`]s in
//! row-major order: index `row * width + col`, `col` along +x from `origin_x`, `row` along
//! +y from `origin_y`. The window is robot-centred and moves by whole cells; the daemon's
//! circular buffer is unrolled before publishing, so planners never see its offset.

use iceoryx2::prelude::ZeroCopySend;

use crate::{CLASS_NAME_LEN, MAX_BANDS, MAX_CLASSES};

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

/// Sentinel for [`Cell::class_id`] when no class is known.
pub const NO_CLASS: u8 = u8::MAX;

/// One map cell, planner-first: everything needed to plan, no spectrum.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecCellV1")]
pub struct Cell {
    /// Fused class probabilities; entries past the map's class count are zero.
    pub class_probs: [f32; MAX_CLASSES],
    /// Fused friction coefficient.
    pub friction_mean: f32,
    /// Standard deviation of [`Self::friction_mean`].
    pub friction_std: f32,
    /// Probability of the argmax class.
    pub confidence: f32,
    /// Distance of the fused spectrum to the nearest class prototype (RMS reflectance).
    pub novelty: f32,
    /// Stamp of the last fused observation (ns), 0 if never.
    pub last_observed_ns: u64,
    /// Stamp of the last confirmed condition shift (ns), 0 if never.
    pub last_shift_ns: u64,
    /// Number of fused observations.
    pub observations: u32,
    /// Argmax class index, [`NO_CLASS`] when unobserved.
    pub class_id: u8,
    /// [`cell_flags`] bits.
    pub flags: u8,
    /// Reserved, zero.
    pub reserved: [u8; 2],
}

impl Cell {
    /// A cell that was never observed.
    pub const UNOBSERVED: Cell = Cell {
        class_probs: [0.0; MAX_CLASSES],
        friction_mean: 0.0,
        friction_std: 0.0,
        confidence: 0.0,
        novelty: 0.0,
        last_observed_ns: 0,
        last_shift_ns: 0,
        observations: 0,
        class_id: NO_CLASS,
        flags: 0,
        reserved: [0; 2],
    };

    /// True when the cell holds at least one observation.
    pub fn is_observed(&self) -> bool {
        self.flags & cell_flags::OBSERVED != 0
    }
}

impl Default for Cell {
    fn default() -> Self {
        Self::UNOBSERVED
    }
}

/// User header of the map snapshot (`<prefix>/map`) and of updates (`<prefix>/map/updates`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecMapHeaderV1")]
pub struct MapHeader {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// Classes in use (≤ [`MAX_CLASSES`]).
    pub class_count: u32,
    /// Publish counter, strictly increasing over a daemon's life (and across restarts
    /// that restore a snapshot).
    pub sequence: u64,
    /// Stamp of the newest frame fused into this map (ns).
    pub stamp_ns: u64,
    /// Map-frame x of the window's lower-left corner (m).
    pub origin_x: f64,
    /// Map-frame y of the window's lower-left corner (m).
    pub origin_y: f64,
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
    /// Spectral bands on `<prefix>/map/spectra`.
    pub band_count: u32,
    /// Number of cells in the payload (`width × height` for snapshots, changed cells for updates).
    pub cell_count: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// First 16 bytes of the model file's SHA-256.
    pub model_id: [u8; 16],
    /// Class names, NUL-padded UTF-8 ([`crate::decode_name`]).
    pub class_names: [[u8; CLASS_NAME_LEN]; MAX_CLASSES],
}

impl Default for MapHeader {
    fn default() -> Self {
        MapHeader {
            version: crate::IPC_VERSION,
            class_count: 0,
            sequence: 0,
            stamp_ns: 0,
            origin_x: 0.0,
            origin_y: 0.0,
            robot_x: 0.0,
            robot_y: 0.0,
            robot_yaw: 0.0,
            resolution: 0.0,
            width: 0,
            height: 0,
            band_count: 0,
            cell_count: 0,
            reserved: 0,
            model_id: [0; 16],
            class_names: [[0; CLASS_NAME_LEN]; MAX_CLASSES],
        }
    }
}

impl MapHeader {
    /// Index of the cell holding map-frame point (x, y), `None` outside the window.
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
        Some(row as usize * self.width as usize + col as usize)
    }

    /// Map-frame centre of cell `index`.
    pub fn cell_centre(&self, index: usize) -> (f64, f64) {
        let w = self.width.max(1) as usize;
        let res = f64::from(self.resolution);
        let (row, col) = (index / w, index % w);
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
}

/// User header of `<prefix>/map/spectra`: `band_count × cell_count` f32 follow, cell-major
/// (cell `i`'s bands at `i * band_count ..`), in the same cell order as the snapshot.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecSpectraHeaderV1")]
pub struct SpectraHeader {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// Bands per cell (≤ [`MAX_BANDS`]).
    pub band_count: u32,
    /// Sequence of the snapshot these spectra belong to.
    pub sequence: u64,
    /// Cells in the payload.
    pub cell_count: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Band centres (nm); entries past `band_count` are zero.
    pub wavelengths_nm: [f32; MAX_BANDS],
}

impl Default for SpectraHeader {
    fn default() -> Self {
        SpectraHeader {
            version: crate::IPC_VERSION,
            band_count: 0,
            sequence: 0,
            cell_count: 0,
            reserved: 0,
            wavelengths_nm: [0.0; MAX_BANDS],
        }
    }
}

/// One changed cell on `<prefix>/map/updates`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecCellUpdateV1")]
pub struct CellUpdate {
    /// Index in the snapshot of the same sequence.
    pub index: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// The cell's new state.
    pub cell: Cell,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> MapHeader {
        MapHeader { origin_x: -5.0, origin_y: -5.0, resolution: 0.5, width: 20, height: 20, ..Default::default() }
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
