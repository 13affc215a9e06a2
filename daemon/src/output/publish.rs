//! Publishing the map zero-copy: keyframes (every cell and spectrum), updates (the changed
//! cells with their spectra) and resets are written straight into loaned shared-memory
//! samples, in ring order (`terraspec_ipc::map::CellOrder::Ring`), then the map event wakes
//! planners. Once the services are
//! open this path allocates nothing (a test with a counting allocator checks it).

use terraspec_ipc::correction::CorrectionTable;
use terraspec_ipc::map::{CellOrder, MapHeader, MapMessageKind, SpectraHeader};
use terraspec_ipc::ports::{MapWriter, Writer};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::StatsSample;
use terraspec_ipc::transport::{IpcNode, OpenError};
use terraspec_ipc::{MAX_BANDS, MAX_CLASSES, MAX_CONDITIONS};

use crate::map::cell::FusionParams;
use crate::inference::model::ModelInfo;
use crate::map::terrain_map::TerrainMap;

/// Most cells one update carries (a frame's cells plus a row and a column leaving the
/// window); when more change (a window jump), the daemon publishes a reset and a keyframe
/// instead, so the update pool never grows in the hot path (its samples are 512 × 408 bytes
/// ≈ 209 KB).
pub const MAX_UPDATE_CELLS: usize = 512;

/// What [`MapPublisher::publish_changes`] sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sent {
    /// One update with the changed cells.
    Update,
    /// A reset, then a keyframe.
    ResetAndKeyframe,
}

/// Why a publish failed (the daemon logs it, counts it and carries on).
#[derive(Debug, thiserror::Error)]
#[error("publishing {what} failed: {cause}")]
pub struct PublishError {
    /// Which service.
    pub what: &'static str,
    /// iceoryx2's error.
    pub cause: String,
}

fn publish_error(what: &'static str) -> impl Fn(&dyn std::fmt::Debug) -> PublishError {
    move |e| PublishError { what, cause: format!("{e:?}") }
}

/// The daemon's output ports.
pub struct MapPublisher {
    ports: MapWriter,
    stats: Writer<StatsSample>,
    corrections: Writer<CorrectionTable>,
    header: MapHeader,
    spectra_header: SpectraHeader,
}

impl MapPublisher {
    /// Opens the output services for a map of `cells` cells and the model's classes and
    /// bands; every message carries `epoch` (the daemon run).
    pub fn open(
        node: &IpcNode,
        names: &ServiceNames,
        cells: usize,
        model: &ModelInfo,
        epoch: u64,
    ) -> Result<Self, OpenError> {
        // A cycle changes a few hundred cells; a window jump, which changes them all, goes out
        // as a reset and a keyframe instead.
        let ports = MapWriter::open(node, names, cells, model.bands(), MAX_UPDATE_CELLS)?;
        let stats = Writer::open(node, names)?;
        let corrections = Writer::open(node, names)?;
        Ok(MapPublisher {
            ports,
            stats,
            corrections,
            header: MapHeader { epoch, cell_order: CellOrder::Ring as u32, ..header_for(model) },
            spectra_header: SpectraHeader { cell_order: CellOrder::Ring as u32, ..spectra_header_for(model) },
        })
    }

    /// Publishes what changed in `map` since the last publish: an update, or, when more
    /// cells changed than an update carries ([`MAX_UPDATE_CELLS`], a window jump), a reset
    /// (in a new epoch) and a keyframe seen at `now_ns`. Each message takes the next `map.sequence`, and the
    /// changed set is cleared whether or not the send succeeded (a replica that misses a
    /// message sees the gap and waits for the next keyframe).
    pub fn publish_changes(
        &mut self,
        map: &mut TerrainMap,
        now_ns: u64,
        stale_after_ns: u64,
        params: &FusionParams,
    ) -> Result<Sent, PublishError> {
        if map.changed_count() > MAX_UPDATE_CELLS {
            // A reset starts a new epoch: what planners held belongs to the old one.
            self.header.epoch = next_epoch(self.header.epoch);
            map.sequence += 1;
            let reset = self.send_reset(map);
            let keyframe = self.publish_keyframe(map, now_ns, stale_after_ns, params);
            return reset.and(keyframe).map(|()| Sent::ResetAndKeyframe);
        }
        map.sequence += 1;
        let sent = self.send_update(map, stale_after_ns, params);
        map.clear_changed();
        sent.map(|()| Sent::Update)
    }

    /// The epoch of the messages sent now (the daemon run's start time, advanced by each
    /// reset).
    pub fn epoch(&self) -> u64 {
        self.header.epoch
    }

    /// Publishes a keyframe of `map` (next sequence) seen at `now_ns`, and clears the
    /// changed set: the keyframe carries every cell.
    pub fn publish_keyframe(
        &mut self,
        map: &mut TerrainMap,
        now_ns: u64,
        stale_after_ns: u64,
        params: &FusionParams,
    ) -> Result<(), PublishError> {
        map.sequence += 1;
        let sent = self.send_keyframe(map, now_ns, stale_after_ns, params);
        map.clear_changed();
        sent
    }

    /// Fills the header's per-message fields from `map` (sequence, stamp, window, robot).
    fn refresh_header(&mut self, map: &TerrainMap) {
        let w = map.window();
        let h = &mut self.header;
        h.sequence = map.sequence;
        h.stamp_ns = map.stamp_ns;
        (h.origin_x, h.origin_y) = w.origin_m();
        (h.origin_col, h.origin_row) = w.origin();
        (h.robot_x, h.robot_y, h.robot_yaw) = map.robot;
        (h.width, h.height) = (w.width() as u32, w.height() as u32);
        h.resolution = w.resolution() as f32;
    }

    /// Publishes a keyframe of `map` with sequence `map.sequence`: every cell as seen at
    /// `now_ns` (ages, STALE flags and std grow with it while no frame comes) on the map
    /// service, and every spectrum on the spectra service; then notifies the map event.
    fn send_keyframe(
        &mut self,
        map: &TerrainMap,
        now_ns: u64,
        stale_after_ns: u64,
        params: &FusionParams,
    ) -> Result<(), PublishError> {
        self.refresh_header(map);
        let len = map.window().len();
        let h = &mut self.header;
        h.keyframe_sequence = map.sequence;
        (h.kind, h.cell_count) = (MapMessageKind::Keyframe as u32, len as u32);
        let mut sample = self.ports.keyframes().loan_slice_uninit(len).map_err(|e| publish_error("map")(&e))?;
        *sample.user_header_mut() = *h;
        map.write_cells(sample.payload_mut(), now_ns.max(map.stamp_ns), stale_after_ns, params);
        // SAFETY: write_cells initialised every element of the payload.
        unsafe { sample.assume_init() }.send().map_err(|e| publish_error("map")(&e))?;

        let mut sample = self.ports.spectra().loan_slice_uninit(len * map.bands()).map_err(|e| publish_error("spectra")(&e))?;
        let sh = &mut self.spectra_header;
        (sh.sequence, sh.epoch, sh.cell_count) = (map.sequence, self.header.epoch, len as u32);
        *sample.user_header_mut() = *sh;
        map.write_spectra(sample.payload_mut());
        // SAFETY: write_spectra initialised every element of the payload.
        unsafe { sample.assume_init() }.send().map_err(|e| publish_error("spectra")(&e))?;
        self.ports.notify().map_err(|e| publish_error("map event")(&e))
    }

    /// Publishes the cells changed since the last publish (with their spectra) as an update
    /// with sequence `map.sequence`, then notifies the map event.
    fn send_update(
        &mut self,
        map: &TerrainMap,
        stale_after_ns: u64,
        params: &FusionParams,
    ) -> Result<(), PublishError> {
        self.refresh_header(map);
        let changed = map.changed_count();
        let h = &mut self.header;
        (h.kind, h.cell_count) = (MapMessageKind::Update as u32, changed as u32);
        let mut sample = self.ports.updates().loan_slice_uninit(changed).map_err(|e| publish_error("updates")(&e))?;
        *sample.user_header_mut() = *h;
        map.write_updates(sample.payload_mut(), stale_after_ns, params);
        // SAFETY: write_updates initialised every element of the payload.
        unsafe { sample.assume_init() }.send().map_err(|e| publish_error("updates")(&e))?;
        self.ports.notify().map_err(|e| publish_error("map event")(&e))
    }

    /// Publishes a reset with sequence `map.sequence` (the window jumped or the map was
    /// replaced): planners drop every cell and wait for the keyframe that follows.
    fn send_reset(&mut self, map: &TerrainMap) -> Result<(), PublishError> {
        self.refresh_header(map);
        let h = &mut self.header;
        (h.kind, h.cell_count) = (MapMessageKind::Reset as u32, 0);
        let mut sample = self.ports.updates().loan_slice_uninit(0).map_err(|e| publish_error("reset")(&e))?;
        *sample.user_header_mut() = *h;
        // SAFETY: an empty payload has nothing to initialise.
        unsafe { sample.assume_init() }.send().map_err(|e| publish_error("reset")(&e))?;
        Ok(())
    }

    /// Connects subscribers that appeared since the last send, so a planner that starts
    /// while the daemon is idle still receives the latest map at once (iceoryx2 delivers
    /// history only when the publisher updates its connections).
    pub fn update_connections(&self) {
        let results = [
            self.ports.update_connections(),
            self.stats.update_connections(),
            self.corrections.update_connections(),
        ];
        for e in results.into_iter().filter_map(Result::err) {
            tracing::debug!(error = ?e, "connection update failed; retried next cycle");
        }
    }

    /// Publishes the contact layer's correction table, stamped and named like the map.
    pub fn publish_corrections(
        &self,
        map: &TerrainMap,
        source_ids: impl IntoIterator<Item = u32>,
    ) -> Result<(), PublishError> {
        let mut table = map.contacts().table(source_ids);
        table.epoch = self.header.epoch;
        table.stamp_ns = map.stamp_ns;
        table.class_names = self.header.class_names;
        table.condition_names = self.header.condition_names;
        self.corrections.send(table).map_err(|e| publish_error("corrections")(&e))
    }

    /// Publishes one stats report.
    pub fn publish_stats(&self, stats: &StatsSample) -> Result<(), PublishError> {
        self.stats.send(*stats).map_err(|e| publish_error("stats")(&e))
    }
}

/// An epoch after `epoch`: the wall clock (ns since the Unix epoch), or `epoch + 1` when the
/// clock is not ahead of it.
fn next_epoch(epoch: u64) -> u64 {
    terraspec_ipc::wall_ns().max(epoch + 1)
}

/// The constant part of the map header: version, classes, bands, model id.
pub fn header_for(model: &ModelInfo) -> MapHeader {
    let mut header = MapHeader {
        class_count: model.class_count().min(MAX_CLASSES) as u32,
        band_count: model.bands().min(MAX_BANDS) as u32,
        model_id: model.model_id,
        ..MapHeader::default()
    };
    for (slot, name) in header.class_names.iter_mut().zip(&model.classes) {
        *slot = terraspec_ipc::encode_name(name);
    }
    header.condition_count = model.condition_count().min(MAX_CONDITIONS) as u32;
    for (slot, name) in header.condition_names.iter_mut().zip(&model.conditions) {
        *slot = terraspec_ipc::encode_name(name);
    }
    header
}

fn spectra_header_for(model: &ModelInfo) -> SpectraHeader {
    let mut header = SpectraHeader { band_count: model.bands() as u32, ..SpectraHeader::default() };
    for (slot, nm) in header.wavelengths_nm.iter_mut().zip(&model.wavelengths_nm) {
        *slot = *nm;
    }
    header
}
