//! The iceoryx2 sink: the map zero-copy to planners on this host. Keyframes (every cell and
//! spectrum), updates (the changed cells with their spectra) and resets are written straight
//! into loaned shared-memory samples, in ring order (`terraspec_ipc::map::CellOrder::Ring`),
//! then the map event wakes planners; stats and corrections go out on their services. Once
//! the services are open this path allocates nothing but iceoryx2's one per loan (a test
//! with a counting allocator checks it).

use terraspec_ipc::correction::CorrectionTable;
use terraspec_ipc::map::{CellOrder, SpectraHeader};
use terraspec_ipc::ports::{MapWriter, Writer};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::StatsSample;
use terraspec_ipc::transport::{IpcNode, OpenError};

use crate::inference::model::ModelInfo;
use crate::output::outputs::MAX_UPDATE_CELLS;
use crate::output::sink::{MapSink, MapView, Message, SinkError};

/// The daemon's iceoryx2 output ports.
pub struct Iceoryx2Sink {
    ports: MapWriter,
    stats: Writer<StatsSample>,
    corrections: Writer<CorrectionTable>,
    spectra_header: SpectraHeader,
}

impl Iceoryx2Sink {
    /// Opens the output services for a map of `cells` cells and the model's bands.
    pub fn open(node: &IpcNode, names: &ServiceNames, cells: usize, model: &ModelInfo) -> Result<Self, OpenError> {
        // A cycle changes a few hundred cells; a window jump, which changes them all, goes out
        // as a reset and a keyframe instead.
        let ports = MapWriter::open(node, names, cells, model.bands(), MAX_UPDATE_CELLS)?;
        let stats = Writer::open(node, names)?;
        let corrections = Writer::open(node, names)?;
        let mut spectra_header = SpectraHeader {
            band_count: model.bands() as u32,
            cell_order: CellOrder::Ring as u32,
            ..SpectraHeader::default()
        };
        for (slot, nm) in spectra_header.wavelengths_nm.iter_mut().zip(&model.wavelengths_nm) {
            *slot = *nm;
        }
        Ok(Iceoryx2Sink { ports, stats, corrections, spectra_header })
    }
}

fn failed<E: std::error::Error + Send + Sync + 'static>(what: &'static str) -> impl FnOnce(E) -> SinkError {
    move |e| SinkError::transport(what, e)
}

impl MapSink for Iceoryx2Sink {
    fn name(&self) -> &'static str {
        "iceoryx2"
    }

    /// The map's messages, stats and corrections; nothing to keep at persistence or shutdown.
    fn takes(&self, message: Message) -> bool {
        !matches!(message, Message::Product | Message::Persist | Message::Shutdown)
    }

    /// Every cell as the view sees it on the map service (ages, STALE flags and std grow
    /// while no frame comes), every spectrum on the spectra service, then the map event.
    fn keyframe(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        let header = map.header();
        let len = map.cells();
        let mut sample = self.ports.keyframes().loan_slice_uninit(len).map_err(failed("map"))?;
        *sample.user_header_mut() = *header;
        map.write_cells(sample.payload_mut());
        // SAFETY: write_cells initialised every element of the payload.
        unsafe { sample.assume_init() }.send().map_err(failed("map"))?;

        let mut sample = self.ports.spectra().loan_slice_uninit(len * map.bands()).map_err(failed("spectra"))?;
        let sh = &mut self.spectra_header;
        (sh.sequence, sh.epoch, sh.cell_count) = (header.sequence, header.epoch, len as u32);
        *sample.user_header_mut() = *sh;
        map.write_spectra(sample.payload_mut());
        // SAFETY: write_spectra initialised every element of the payload.
        unsafe { sample.assume_init() }.send().map_err(failed("spectra"))?;
        self.ports.notify().map_err(failed("map event"))
    }

    /// The changed cells with their spectra on the updates service, then the map event.
    fn update(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        let mut sample = self.ports.updates().loan_slice_uninit(map.changed()).map_err(failed("updates"))?;
        *sample.user_header_mut() = *map.header();
        map.write_updates(sample.payload_mut());
        // SAFETY: write_updates initialised every element of the payload.
        unsafe { sample.assume_init() }.send().map_err(failed("updates"))?;
        self.ports.notify().map_err(failed("map event"))
    }

    /// An empty reset message on the updates service: planners drop every cell and wait
    /// for the keyframe that follows.
    fn reset(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        let mut sample = self.ports.updates().loan_slice_uninit(0).map_err(failed("reset"))?;
        *sample.user_header_mut() = *map.header();
        // SAFETY: an empty payload has nothing to initialise.
        unsafe { sample.assume_init() }.send().map_err(failed("reset"))?;
        Ok(())
    }

    fn stats(&mut self, stats: &StatsSample) -> Result<(), SinkError> {
        self.stats.send(*stats).map_err(failed("stats"))
    }

    fn corrections(&mut self, table: &CorrectionTable) -> Result<(), SinkError> {
        self.corrections.send(*table).map_err(failed("corrections"))
    }

    /// Connects subscribers that appeared since the last send, so a planner that starts
    /// while the daemon is idle still receives the latest map at once (iceoryx2 delivers
    /// history only when the publisher updates its connections).
    fn poll(&mut self) -> Result<(), SinkError> {
        let results = [
            self.ports.update_connections(),
            self.stats.update_connections(),
            self.corrections.update_connections(),
        ];
        for e in results.into_iter().filter_map(Result::err) {
            tracing::debug!(error = ?e, "connection update failed; retried next cycle");
        }
        Ok(())
    }
}
