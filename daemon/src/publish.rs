//! Publishing the map zero-copy: snapshot, spectra and updates are written straight into
//! loaned shared-memory samples, then the map event wakes planners. Once the services are
//! open this path allocates nothing (a test with a counting allocator checks it).

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::AllocationStrategy;
use terraspec_ipc::map::{Cell, CellUpdate, MapHeader, MapMessageKind, SpectraHeader};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::StatsSample;
use terraspec_ipc::transport::{self, EventNotifier, Ipc, IpcNode, OpenError};
use terraspec_ipc::{MAX_BANDS, MAX_CLASSES};

use crate::fusion::FusionParams;
use crate::model::ModelInfo;
use crate::terrain_map::TerrainMap;

/// Update samples start with room for this many cells (82 pool chunks × 1024 × 112 bytes
/// ≈ 9 MB of shared memory instead of 235 MB at the full map size).
const INITIAL_UPDATE_CELLS: usize = 1024;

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
    map: Publisher<Ipc, [Cell], MapHeader>,
    spectra: Publisher<Ipc, [f32], SpectraHeader>,
    updates: Publisher<Ipc, [CellUpdate], MapHeader>,
    stats: Publisher<Ipc, StatsSample, ()>,
    notifier: EventNotifier,
    header: MapHeader,
    spectra_header: SpectraHeader,
    // Services must outlive their ports.
    _services: (transport::MapService, transport::SpectraService, transport::UpdatesService, transport::StatsService),
    _event: transport::EventService,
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
        let map_service = transport::map(node, &names.map())?;
        let spectra_service = transport::spectra(node, &names.spectra())?;
        let updates_service = transport::updates(node, &names.updates())?;
        let stats_service = transport::stats(node, &names.stats())?;
        let event = transport::events(node, &names.map())?;
        let bands = model.bands();
        let map = map_service
            .publisher_builder()
            .initial_max_slice_len(cells)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| OpenError::publisher(&names.map(), e))?;
        let spectra = spectra_service
            .publisher_builder()
            .initial_max_slice_len(cells * bands)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| OpenError::publisher(&names.spectra(), e))?;
        // A cycle changes a few hundred cells; only a window jump changes them all. Start
        // small and let iceoryx2 grow the pool by powers of two when that happens.
        let updates = updates_service
            .publisher_builder()
            .initial_max_slice_len(cells.min(INITIAL_UPDATE_CELLS))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| OpenError::publisher(&names.updates(), e))?;
        let stats = stats_service.publisher_builder().create().map_err(|e| OpenError::publisher(&names.stats(), e))?;
        let notifier = event.notifier_builder().create().map_err(|e| OpenError::new(&names.map(), e))?;
        Ok(MapPublisher {
            map,
            spectra,
            updates,
            stats,
            notifier,
            header: MapHeader { epoch, ..header_for(model) },
            spectra_header: spectra_header_for(model),
            _services: (map_service, spectra_service, updates_service, stats_service),
            _event: event,
        })
    }

    /// Publishes the snapshot, spectra and changed cells of `map` with sequence
    /// `map.sequence`, then notifies the map event.
    pub fn publish(
        &mut self,
        map: &TerrainMap,
        stale_after_ns: u64,
        params: &FusionParams,
    ) -> Result<(), PublishError> {
        let w = map.window();
        let (ox, oy) = w.origin_m();
        let h = &mut self.header;
        h.sequence = map.sequence;
        h.keyframe_sequence = map.sequence;
        h.stamp_ns = map.stamp_ns;
        (h.origin_x, h.origin_y) = (ox, oy);
        (h.origin_col, h.origin_row) = w.origin();
        (h.robot_x, h.robot_y, h.robot_yaw) = map.robot;
        (h.width, h.height, h.cell_count) = (w.width() as u32, w.height() as u32, w.len() as u32);
        h.resolution = w.resolution() as f32;

        let mut sample = self.map.loan_slice_uninit(w.len()).map_err(|e| publish_error("map")(&e))?;
        *sample.user_header_mut() = *h;
        map.write_cells(sample.payload_mut(), stale_after_ns, params);
        // SAFETY: write_cells initialised every element of the payload.
        unsafe { sample.assume_init() }.send().map_err(|e| publish_error("map")(&e))?;

        let mut sample =
            self.spectra.loan_slice_uninit(w.len() * map.bands()).map_err(|e| publish_error("spectra")(&e))?;
        self.spectra_header.sequence = map.sequence;
        self.spectra_header.epoch = h.epoch;
        self.spectra_header.cell_count = w.len() as u32;
        *sample.user_header_mut() = self.spectra_header;
        map.write_spectra(sample.payload_mut());
        // SAFETY: write_spectra initialised every element of the payload.
        unsafe { sample.assume_init() }.send().map_err(|e| publish_error("spectra")(&e))?;

        let changed = map.changed_count();
        let mut sample = self.updates.loan_slice_uninit(changed).map_err(|e| publish_error("updates")(&e))?;
        *sample.user_header_mut() = MapHeader { cell_count: changed as u32, kind: MapMessageKind::Update as u32, ..*h };
        map.write_updates(sample.payload_mut(), stale_after_ns, params);
        // SAFETY: write_updates initialised every element of the payload.
        unsafe { sample.assume_init() }.send().map_err(|e| publish_error("updates")(&e))?;

        self.notifier.notify().map_err(|e| publish_error("map event")(&e))?;
        Ok(())
    }

    /// Connects subscribers that appeared since the last send, so a planner that starts
    /// while the daemon is idle still receives the latest map at once (iceoryx2 delivers
    /// history only when the publisher updates its connections).
    pub fn update_connections(&self) {
        let results = [
            self.map.update_connections(),
            self.spectra.update_connections(),
            self.updates.update_connections(),
            self.stats.update_connections(),
        ];
        for e in results.into_iter().filter_map(Result::err) {
            tracing::debug!(error = ?e, "connection update failed; retried next cycle");
        }
    }

    /// Publishes one stats report.
    pub fn publish_stats(&self, stats: &StatsSample) -> Result<(), PublishError> {
        self.stats.send_copy(*stats).map(|_| ()).map_err(|e| publish_error("stats")(&e))
    }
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
    header
}

fn spectra_header_for(model: &ModelInfo) -> SpectraHeader {
    let mut header = SpectraHeader { band_count: model.bands() as u32, ..SpectraHeader::default() };
    for (slot, nm) in header.wavelengths_nm.iter_mut().zip(&model.wavelengths_nm) {
        *slot = *nm;
    }
    header
}
