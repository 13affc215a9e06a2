//! The evidence sink: the map's **own** evidence on `<prefix>/fleet/own`, for
//! `terraspec-fleet` to share with other robots (`docs/fleet.md`). Each update carries the
//! changed cells that hold own evidence, each keyframe every such cell, both without any
//! other robot's word merged in, so evidence never echoes around a fleet. Its epoch is the
//! daemon run's and does not move on with the map's resets: a window jump resets what
//! planners hold, but every word a robot sent of a world cell stays true. The header carries
//! remote intake's counters (handed over as the `remote_counters` product), so the fleet
//! process can report what the daemon refused.

use terraspec_ipc::evidence::{EvidenceHeader, EvidenceKind};
use terraspec_ipc::map::MapHeader;
use terraspec_ipc::ports::{EvidenceRoute, EvidenceWriter};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{IpcNode, OpenError};

use crate::intake::remote::RemoteCounters;
use crate::output::sink::{MapSink, MapView, Message, Product, SinkError};

/// The name of the product that hands the sink remote intake's counters.
pub const REMOTE_COUNTERS: &str = "remote_counters";

/// The daemon's own-evidence publisher.
pub struct EvidenceSink {
    writer: EvidenceWriter,
    /// The daemon run's first epoch, which every message carries.
    run_epoch: u64,
    counters: RemoteCounters,
}

impl EvidenceSink {
    /// Opens `<prefix>/fleet/own` for a window of `cells` cells (a keyframe is one message)
    /// for the daemon run of epoch `run_epoch`.
    pub fn open(node: &IpcNode, names: &ServiceNames, cells: usize, run_epoch: u64) -> Result<Self, OpenError> {
        let writer = EvidenceWriter::open(node, names, EvidenceRoute::Own, cells)?;
        Ok(EvidenceSink { writer, run_epoch, counters: RemoteCounters::default() })
    }

    /// The header of a `kind` message about `map` whose cells' ages count from `now_ns`.
    fn header(&self, map: &MapHeader, kind: EvidenceKind, now_ns: u64) -> EvidenceHeader {
        EvidenceHeader {
            kind: kind as u32,
            epoch: self.run_epoch,
            sequence: map.sequence,
            stamp_ns: now_ns,
            resolution: map.resolution,
            class_count: map.class_count,
            condition_count: map.condition_count,
            band_count: map.band_count,
            class_names: map.class_names,
            condition_names: map.condition_names,
            remote_received: self.counters.received,
            remote_cells: self.counters.cells,
            remote_rejected: self.counters.rejected,
            ..EvidenceHeader::default()
        }
    }

    fn send(&mut self, map: &MapView<'_>, kind: EvidenceKind) -> Result<(), SinkError> {
        let all = kind == EvidenceKind::Keyframe;
        let cells = if all { map.own_evidence_count() } else { map.changed() };
        let header = self.header(map.header(), kind, map.now_ns());
        self.writer
            .send_with(header, cells.min(self.writer.max_cells()), |out| map.write_own_evidence(out, all))
            .map_err(|e| SinkError::transport("own evidence", e))
    }
}

impl MapSink for EvidenceSink {
    fn name(&self) -> &'static str {
        "fleet"
    }

    /// Keyframes, updates and remote intake's counters; a reset needs nothing (the keyframe
    /// that follows carries the new epoch).
    fn takes(&self, message: Message) -> bool {
        matches!(message, Message::Keyframe | Message::Update | Message::Product)
    }

    fn keyframe(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        self.send(map, EvidenceKind::Keyframe)
    }

    fn update(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        self.send(map, EvidenceKind::Update)
    }

    fn product(&mut self, product: &Product<'_>) -> Result<(), SinkError> {
        if let Some(counters) = product.value.downcast_ref::<RemoteCounters>() {
            self.counters = *counters;
        }
        Ok(())
    }

    fn poll(&mut self) -> Result<(), SinkError> {
        if let Err(e) = self.writer.update_connections() {
            tracing::debug!(error = ?e, "connection update failed; retried next cycle");
        }
        Ok(())
    }
}
