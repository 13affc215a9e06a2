//! The one output interface: a [`MapSink`] receives every message the map produces, in the
//! spirit of ripgrep's `Sink`: the loop drives, the sink is handed borrowed data and writes
//! what it needs straight into its own buffers (shared memory for the iceoryx2 sink).
//!
//! A sink's calls run on the loop's thread and must not block: a sink that may (a disk, a
//! network) runs behind [`crate::output::detached::Detached`], which hands it owned copies
//! on its own thread and drops what it cannot keep up with. [`crate::output::outputs::Outputs`]
//! calls every sink in turn and counts a failure without stopping at it.

use std::any::Any;
use std::mem::MaybeUninit;

use terraspec_ipc::correction::CorrectionTable;
use terraspec_ipc::evidence::EvidenceCell;
use terraspec_ipc::map::{Cell, CellUpdate, MapHeader};
use terraspec_ipc::stats::StatsSample;

use terraspec_map::cell::FusionParams;
use terraspec_map::terrain_map::TerrainMap;
use crate::output::snapshot::{self, MapShape};

/// Why a sink could not take a message.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    /// The transport refused the message (iceoryx2, a file, a socket).
    #[error("{what}: {source}")]
    Transport {
        /// What was being sent ("map", "spectra", "snapshot", …).
        what: &'static str,
        /// The transport's own error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A detached sink's queue was full: the message was dropped.
    #[error("behind: its queue is full, the message was dropped")]
    Behind,
    /// A detached sink's worker stopped (it panicked or returned).
    #[error("its worker stopped")]
    Stopped,
}

impl SinkError {
    /// A transport error about `what`.
    pub fn transport(what: &'static str, source: impl std::error::Error + Send + Sync + 'static) -> SinkError {
        SinkError::Transport { what, source: Box::new(source) }
    }
}

/// One map message, as a sink sees it: the header to send (kind, sequence, epoch, window,
/// cell count already filled) and the map, whose cells the sink writes where it wants them.
pub struct MapView<'a> {
    header: &'a MapHeader,
    map: &'a TerrainMap,
    shape: &'a MapShape,
    now_ns: u64,
    stale_after_ns: u64,
    params: &'a FusionParams,
}

impl<'a> MapView<'a> {
    /// A view of `map` as message `header`, its cells seen at `now_ns`.
    pub fn new(
        header: &'a MapHeader,
        map: &'a TerrainMap,
        shape: &'a MapShape,
        now_ns: u64,
        stale_after_ns: u64,
        params: &'a FusionParams,
    ) -> Self {
        MapView { header, map, shape, now_ns, stale_after_ns, params }
    }

    /// The message's header.
    pub fn header(&self) -> &MapHeader {
        self.header
    }

    /// The moment its cells are seen at (ns, the map's clock: the newest frame's stamp
    /// carried forward).
    pub fn now_ns(&self) -> u64 {
        self.now_ns.max(self.map.stamp_ns)
    }

    /// Cells in the window.
    pub fn cells(&self) -> usize {
        self.map.window().len()
    }

    /// Bands per spectrum.
    pub fn bands(&self) -> usize {
        self.map.bands()
    }

    /// Cells changed since the last message (an update carries them).
    pub fn changed(&self) -> usize {
        self.map.changed_count()
    }

    /// Writes every cell, in ring order, into `out` (length [`Self::cells`]).
    pub fn write_cells(&self, out: &mut [MaybeUninit<Cell>]) {
        self.map.write_cells(out, self.now_ns.max(self.map.stamp_ns), self.stale_after_ns, self.params);
    }

    /// Writes every spectrum, band-major per cell in ring order (length cells × bands).
    pub fn write_spectra(&self, out: &mut [MaybeUninit<f32>]) {
        self.map.write_spectra(out);
    }

    /// Writes the changed cells with their spectra (length [`Self::changed`]).
    pub fn write_updates(&self, out: &mut [MaybeUninit<CellUpdate>]) {
        self.map.write_updates(out, self.stale_after_ns, self.params);
    }

    /// Cells holding own evidence (a keyframe of own evidence carries them all).
    pub fn own_evidence_count(&self) -> usize {
        self.map.own_evidence_count()
    }

    /// Writes the own evidence (no other robot's word merged) of the changed cells, or with
    /// `all` of every cell, into `out`; returns how many it wrote.
    pub fn write_own_evidence(&self, out: &mut [MaybeUninit<EvidenceCell>], all: bool) -> usize {
        self.map.write_own_evidence(out, all, self.now_ns(), self.stale_after_ns, self.params)
    }

    /// Encodes the map's whole state as a snapshot into `out` (`output::snapshot`'s format).
    pub fn encode_snapshot(&self, out: &mut Vec<u8>) {
        snapshot::encode_into(self.map, self.shape, out);
    }
}

/// A per-cycle product beyond the map (remote intake's counters, for the evidence sink):
/// sinks that know its type downcast it; the others ignore it.
pub struct Product<'a> {
    /// What it is, for logs and routing ("contact_evidence", …).
    pub name: &'static str,
    /// The product itself.
    pub value: &'a dyn Any,
}

/// The messages a sink can be handed, one per [`MapSink`] method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// [`MapSink::keyframe`].
    Keyframe,
    /// [`MapSink::update`].
    Update,
    /// [`MapSink::reset`].
    Reset,
    /// [`MapSink::stats`].
    Stats,
    /// [`MapSink::corrections`].
    Corrections,
    /// [`MapSink::product`].
    Product,
    /// [`MapSink::persist`].
    Persist,
    /// [`MapSink::shutdown`].
    Shutdown,
}

/// Where the map goes. Every method but [`Self::name`] and [`Self::takes`] has a default
/// that ignores the message, so a sink implements what it serves and says so in `takes`.
pub trait MapSink {
    /// Name in logs and counters ("iceoryx2", "snapshot", …).
    fn name(&self) -> &'static str;

    /// True for the messages this sink serves; it is handed (and counted for) no other.
    fn takes(&self, message: Message) -> bool;

    /// Every cell of the window ([`MapView::write_cells`]), after a reset or periodically.
    fn keyframe(&mut self, _map: &MapView<'_>) -> Result<(), SinkError> {
        Ok(())
    }

    /// The cells changed since the previous message ([`MapView::write_updates`]).
    fn update(&mut self, _map: &MapView<'_>) -> Result<(), SinkError> {
        Ok(())
    }

    /// The map was cleared or replaced (a window jump, a new epoch): a keyframe follows.
    fn reset(&mut self, _map: &MapView<'_>) -> Result<(), SinkError> {
        Ok(())
    }

    /// One stats report.
    fn stats(&mut self, _stats: &StatsSample) -> Result<(), SinkError> {
        Ok(())
    }

    /// The contact layer's friction corrections.
    fn corrections(&mut self, _table: &CorrectionTable) -> Result<(), SinkError> {
        Ok(())
    }

    /// A further per-cycle product.
    fn product(&mut self, _product: &Product<'_>) -> Result<(), SinkError> {
        Ok(())
    }

    /// The whole map state is due to be kept (`persistence.interval-s`).
    fn persist(&mut self, _map: &MapView<'_>) -> Result<(), SinkError> {
        Ok(())
    }

    /// The daemon stops: the last chance to keep the map. May block until done.
    fn shutdown(&mut self, _map: &MapView<'_>) -> Result<(), SinkError> {
        Ok(())
    }

    /// Called once a cycle between messages (connect late subscribers, collect a detached
    /// worker's results); returns a failure the sink learnt of since the last call. Never
    /// blocks.
    fn poll(&mut self) -> Result<(), SinkError> {
        Ok(())
    }
}
