//! Ground truth of a synthetic world on `<prefix>/truth`, for scoring a live map.
//!
//! The grid is fixed in the map frame (it does not follow the robot): `width × height`
//! [`TruthCell`]s, row-major from (`origin_x`, `origin_y`), like the map.

use iceoryx2::prelude::ZeroCopySend;

/// Surface conditions, [`TruthCell::condition`].
pub mod condition {
    /// Dry surface.
    pub const DRY: u8 = 0;
    /// Wet surface.
    pub const WET: u8 = 1;
    /// Frosted or icy surface.
    pub const ICY: u8 = 2;
}

/// User header of the truth grid.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecTruthHeaderV3")]
pub struct TruthHeader {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// Cell edge (m).
    pub resolution: f32,
    /// Map-frame x of the lower-left corner (m).
    pub origin_x: f64,
    /// Map-frame y of the lower-left corner (m).
    pub origin_y: f64,
    /// Cells along x.
    pub width: u32,
    /// Cells along y.
    pub height: u32,
    /// Stamp from which this truth holds (ns).
    pub stamp_ns: u64,
    /// Stamp at which rain began, 0 before rain.
    pub rain_started_ns: u64,
}

/// The true material and friction of one world cell.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecTruthCellV3")]
pub struct TruthCell {
    /// Class index in the model's class list.
    pub class_id: u8,
    /// [`condition`] value.
    pub condition: u8,
    /// Reserved, zero.
    pub reserved: [u8; 2],
    /// True friction coefficient.
    pub friction: f32,
}

impl TruthHeader {
    /// Index of the truth cell holding (x, y), `None` outside.
    pub fn cell_index(&self, x: f64, y: f64) -> Option<usize> {
        let res = f64::from(self.resolution);
        let col = ((x - self.origin_x) / res).floor();
        let row = ((y - self.origin_y) / res).floor();
        let inside =
            res > 0.0 && col >= 0.0 && row >= 0.0 && col < f64::from(self.width) && row < f64::from(self.height);
        inside.then(|| row as usize * self.width as usize + col as usize)
    }
}
