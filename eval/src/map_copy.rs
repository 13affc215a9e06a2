//! Owned copies of what the daemon publishes (map, spectra, truth), so every view and score
//! works on plain data and is testable without a daemon.

use terraspec_ipc::map::{Cell, MapHeader, SpectraHeader};
use terraspec_ipc::truth::{TruthCell, TruthHeader};
use terraspec_ipc::{MAX_BANDS, MAX_CLASSES};

/// Per-cell fused spectra of one map.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectra {
    /// The spectra header (band count and wavelengths).
    pub header: SpectraHeader,
    /// `band_count` values per cell, cell-major.
    pub values: Vec<f32>,
}

impl Spectra {
    /// Band centres (nm) in use.
    pub fn wavelengths(&self) -> &[f32] {
        &self.header.wavelengths_nm[..(self.header.band_count as usize).min(MAX_BANDS)]
    }

    /// The band whose centre is nearest to `nm`, with that centre.
    pub fn nearest_band(&self, nm: f32) -> Option<(usize, f32)> {
        let dist = |w: f32| (w - nm).abs();
        self.wavelengths().iter().copied().enumerate().min_by(|a, b| dist(a.1).total_cmp(&dist(b.1)))
    }

    /// Reflectance of `band` at cell `index`.
    pub fn value(&self, index: usize, band: usize) -> Option<f32> {
        let bands = self.header.band_count as usize;
        (band < bands).then(|| self.values.get(index * bands + band).copied()).flatten()
    }
}

/// The latest map: header, cells and (when published for the same cells) spectra.
#[derive(Debug, Clone, PartialEq)]
pub struct MapCopy {
    /// The map header.
    pub header: MapHeader,
    /// `width × height` cells, row-major from the lower-left corner.
    pub cells: Vec<Cell>,
    /// Spectra, when a matching spectra sample was received.
    pub spectra: Option<Spectra>,
}

impl MapCopy {
    /// Copies a received map sample.
    pub fn from_sample(header: &MapHeader, cells: &[Cell]) -> Self {
        MapCopy { header: *header, cells: cells.to_vec(), spectra: None }
    }

    /// Attaches spectra when they describe the same number of cells (they may lag the map by
    /// a cycle, which is fine for display; a different window size is not).
    pub fn attach_spectra(&mut self, header: &SpectraHeader, values: &[f32]) {
        let bands = header.band_count as usize;
        if header.cell_count as usize == self.cells.len() && values.len() >= bands * self.cells.len() {
            self.spectra = Some(Spectra { header: *header, values: values.to_vec() });
        }
    }

    /// The world cell (map-frame cell indices at the map's resolution) of cell `i`.
    pub fn world_cell(&self, i: usize) -> (i64, i64) {
        let res = f64::from(self.header.resolution);
        let (x, y) = self.header.cell_centre(i);
        ((x / res).floor() as i64, (y / res).floor() as i64)
    }

    /// Class names in class-id order.
    pub fn class_names(&self) -> Vec<String> {
        (0..self.class_count()).map(|i| self.header.class_name(i).to_string()).collect()
    }

    /// Classes in use.
    pub fn class_count(&self) -> usize {
        (self.header.class_count as usize).min(MAX_CLASSES)
    }

    /// Map-frame extent `(x0, x1, y0, y1)` of the window (m).
    pub fn extent(&self) -> (f64, f64, f64, f64) {
        let h = &self.header;
        let res = f64::from(h.resolution);
        (h.origin_x, h.origin_x + f64::from(h.width) * res, h.origin_y, h.origin_y + f64::from(h.height) * res)
    }

    /// Cells of the window observed at least once.
    pub fn observed_count(&self) -> usize {
        self.cells.iter().filter(|c| c.is_observed()).count()
    }

    /// Seconds from `stamp_ns` to the map stamp; `None` when `stamp_ns` is 0 (never).
    pub fn age_s(&self, stamp_ns: u64) -> Option<f64> {
        (stamp_ns != 0).then(|| self.header.stamp_ns.saturating_sub(stamp_ns) as f64 * 1e-9)
    }

    /// A deterministic map for tests: vertical stripes of each class, friction rising with
    /// `y`, the left-most column unobserved, the robot at the centre heading +x, and
    /// `bands` spectral bands from 400 nm in 50 nm steps.
    pub fn synthetic(width: u32, height: u32, class_names: &[&str], bands: usize) -> Self {
        let mut header = MapHeader {
            class_count: class_names.len().min(MAX_CLASSES) as u32,
            sequence: 7,
            keyframe_sequence: 7,
            stamp_ns: 10_000_000_000,
            origin_x: -f64::from(width) * 0.125,
            origin_y: -f64::from(height) * 0.125,
            resolution: 0.25,
            width,
            height,
            band_count: bands as u32,
            cell_count: width * height,
            ..Default::default()
        };
        for (slot, name) in header.class_names.iter_mut().zip(class_names) {
            *slot = terraspec_ipc::encode_name(name);
        }
        let classes = header.class_count.max(1) as usize;
        let cells = (0..width * height).map(|i| synthetic_cell(i % width, i / width, width, height, classes)).collect();
        let mut map = MapCopy { header, cells, spectra: None };
        let mut spectra = SpectraHeader {
            band_count: bands as u32,
            cell_count: width * height,
            sequence: header.sequence,
            ..Default::default()
        };
        for (b, w) in spectra.wavelengths_nm.iter_mut().take(bands).enumerate() {
            *w = 400.0 + 50.0 * b as f32;
        }
        let values: Vec<f32> = map
            .cells
            .iter()
            .flat_map(|c| (0..bands).map(move |b| c.friction_mean * (b + 1) as f32 / bands as f32))
            .collect();
        map.attach_spectra(&spectra, &values);
        map
    }
}

/// One cell of [`MapCopy::synthetic`].
fn synthetic_cell(col: u32, row: u32, width: u32, height: u32, classes: usize) -> Cell {
    if col == 0 {
        return Cell::UNOBSERVED;
    }
    let class = (col as usize * classes / width as usize).min(classes - 1);
    let mut cell = Cell { class_id: class as u8, flags: terraspec_ipc::map::cell_flags::OBSERVED, ..Cell::UNOBSERVED };
    cell.class_probs[class] = 0.7;
    cell.class_probs[(class + 1) % classes] += 0.3;
    cell.confidence = 0.7;
    cell.friction_mean = (row as f32 + 0.5) / height as f32;
    cell.friction_std = 0.05;
    cell.novelty = col as f32 / width as f32 * 0.2;
    cell.observations = row + 1;
    cell.last_observed_ns = 10_000_000_000u64.saturating_sub(u64::from(col) * 10_000_000);
    cell
}

/// An owned ground-truth grid from `<prefix>/truth`.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthGrid {
    /// The truth header.
    pub header: TruthHeader,
    /// `width × height` truth cells, row-major from the lower-left corner.
    pub cells: Vec<TruthCell>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_band_and_values() {
        let map = MapCopy::synthetic(4, 2, &["a"], 5);
        let spectra = map.spectra.as_ref().expect("synthetic spectra");
        assert_eq!(spectra.nearest_band(530.0), Some((3, 550.0)));
        assert_eq!(spectra.nearest_band(10.0), Some((0, 400.0)));
        let last = spectra.value(5, 4).unwrap();
        assert!((last - map.cells[5].friction_mean).abs() < 1e-6);
        assert_eq!(spectra.value(5, 5), None);
    }
}
