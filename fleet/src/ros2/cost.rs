//! A cost of the map as `nav_msgs/OccupancyGrid`, for Nav2's costmaps: 100 where the fused
//! friction is at or below `lethal`, 0 at or above `free`, linear between, −1 (unknown)
//! where the map does not know the friction. Row-major from the window's lower-left cell,
//! which is also the grid's origin.

use terraspec_ipc::frame::Pose;
use terraspec_ipc::map::{Cell, MapHeader};

use super::cdr::CdrWriter;
use super::messages::{write_header, write_pose, write_time};

/// The friction-to-cost ramp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionCost {
    /// Friction at or below which a cell is lethal (100).
    pub lethal: f32,
    /// Friction at or above which a cell is free (0).
    pub free: f32,
}

impl FrictionCost {
    /// The cost of one cell, −1 when unknown.
    pub fn of(&self, cell: &Cell) -> i8 {
        let f = cell.friction_mean;
        if !cell.is_observed() || !f.is_finite() {
            return -1;
        }
        let t = ((self.free - f) / (self.free - self.lethal)).clamp(0.0, 1.0);
        (t * 100.0).round() as i8
    }
}

/// Encodes the window of `header` (cells row-major from its lower-left) in `frame_id`.
pub fn encode(header: &MapHeader, cells: &[Cell], ramp: FrictionCost, frame_id: &str, stamp_ns: u64) -> Vec<u8> {
    let mut out = CdrWriter::with_capacity(128 + cells.len());
    write_header(&mut out, stamp_ns, frame_id);
    write_time(&mut out, stamp_ns); // map_load_time
    out.f32(header.resolution);
    out.u32(header.width);
    out.u32(header.height);
    write_pose(&mut out, &Pose::planar(header.origin_x, header.origin_y, 0.0));
    let costs: Vec<u8> = cells.iter().map(|c| ramp.of(c) as u8).collect();
    out.bytes(&costs);
    out.finish()
}

#[cfg(test)]
mod tests {
    use terraspec_ipc::map::cell_flags;

    use super::super::dynamic::decode;
    use super::*;

    #[test]
    fn friction_ramps_to_cost_and_unknown_stays_unknown() {
        let ramp = FrictionCost { lethal: 0.2, free: 0.6 };
        let mut cell = Cell { flags: cell_flags::OBSERVED, ..Cell::UNOBSERVED };
        for (f, cost) in [(0.1, 100), (0.2, 100), (0.4, 50), (0.6, 0), (0.9, 0)] {
            cell.friction_mean = f;
            assert_eq!(ramp.of(&cell), cost, "friction {f}");
        }
        cell.friction_mean = f32::NAN;
        assert_eq!(ramp.of(&cell), -1);
        assert_eq!(ramp.of(&Cell::UNOBSERVED), -1);

        let header = MapHeader { width: 2, height: 1, resolution: 0.25, origin_x: -1.0, ..MapHeader::default() };
        let cells = [Cell { friction_mean: 0.1, ..cell }, Cell::UNOBSERVED];
        let v = decode("nav_msgs/msg/OccupancyGrid", &encode(&header, &cells, ramp, "map", 7)).unwrap();
        let data: Vec<f64> = v.get("data").unwrap().list().iter().map(|x| x.num()).collect();
        assert_eq!(data, [100.0, -1.0]);
        let origin = v.get("info").unwrap().get("origin").unwrap().get("position").unwrap();
        assert_eq!(origin.get("x").unwrap().num(), -1.0);
    }
}
