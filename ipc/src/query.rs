//! Request-response lookups of one cell on `<prefix>/query`.

use iceoryx2::prelude::ZeroCopySend;

use crate::map::Cell;
use crate::MAX_BANDS;

/// How a [`QueryRequest`] names its cell.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QueryKind {
    /// By map-frame coordinates `x`, `y`.
    World = 0,
    /// By payload index `index` of the keyframe (ring order, [`crate::map::CellOrder::Ring`]).
    Index = 1,
}

/// A lookup of one cell.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecQueryRequestV3")]
pub struct QueryRequest {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// [`QueryKind`] wire value.
    pub kind: u32,
    /// Map-frame x (m), for [`QueryKind::World`].
    pub x: f64,
    /// Map-frame y (m), for [`QueryKind::World`].
    pub y: f64,
    /// Keyframe payload index (ring order), for [`QueryKind::Index`].
    pub index: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl QueryRequest {
    /// A lookup by map-frame coordinates.
    pub fn world(x: f64, y: f64) -> Self {
        QueryRequest { version: crate::IPC_VERSION, kind: QueryKind::World as u32, x, y, ..Default::default() }
    }

    /// A lookup by keyframe payload index (ring order).
    pub fn index(index: u32) -> Self {
        QueryRequest { version: crate::IPC_VERSION, kind: QueryKind::Index as u32, index, ..Default::default() }
    }
}

crate::wire_enum! {
    /// Outcome of a query, [`QueryResponse::status`].
    pub enum QueryStatus {
        /// The cell is in the response.
        Ok = 0 => "ok",
        /// The point or index lies outside the current window.
        OutsideMap = 1 => "outside_map",
        /// The request's version or kind is unknown, or a coordinate is not finite.
        BadRequest = 2 => "bad_request",
    }
}

/// The answer to a [`QueryRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecQueryResponseV3")]
pub struct QueryResponse {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// [`QueryStatus`] wire value.
    pub status: u32,
    /// Sequence of the map state answered from.
    pub map_sequence: u64,
    /// Keyframe payload index of the cell (ring order).
    pub index: u32,
    /// Valid entries in the spectrum arrays.
    pub band_count: u32,
    /// Map-frame x of the cell centre (m).
    pub centre_x: f64,
    /// Map-frame y of the cell centre (m).
    pub centre_y: f64,
    /// The cell.
    pub cell: Cell,
    /// Fused reflectance per band.
    pub spectrum: [f32; MAX_BANDS],
    /// Standard deviation per band.
    pub spectrum_std: [f32; MAX_BANDS],
}

impl Default for QueryResponse {
    fn default() -> Self {
        QueryResponse {
            version: crate::IPC_VERSION,
            status: QueryStatus::BadRequest as u32,
            map_sequence: 0,
            index: 0,
            band_count: 0,
            centre_x: 0.0,
            centre_y: 0.0,
            cell: Cell::UNOBSERVED,
            spectrum: [0.0; MAX_BANDS],
            spectrum_std: [0.0; MAX_BANDS],
        }
    }
}
