//! The map's outputs: one stream of messages (keyframes, updates, resets, numbered in one
//! sequence and epoch) fanned out to every [`MapSink`] the `[output]` config names.
//!
//! A sink that fails is counted and logged (the first failure, then every
//! [`LOG_EVERY`]th), and the others still get the message; the changed set is cleared
//! whatever the sinks did (a planner that misses a message sees the gap and waits for the
//! next keyframe).

use terraspec_ipc::correction::CorrectionTable;
use terraspec_ipc::map::{CellOrder, MapHeader, MapMessageKind};
use terraspec_ipc::stats::StatsSample;
use terraspec_ipc::{MAX_BANDS, MAX_CLASSES, MAX_CONDITIONS};

use crate::inference::model::ModelInfo;
use terraspec_map::cell::FusionParams;
use terraspec_map::terrain_map::TerrainMap;
use crate::output::sink::{MapSink, MapView, Message, Product, SinkError};
use crate::output::snapshot::MapShape;

/// Most cells one update carries (a frame's cells plus a row and a column leaving the
/// window); when more change (a window jump), the daemon publishes a reset and a keyframe
/// instead, so the update pool never grows in the hot path (its samples are 512 × 408 bytes
/// ≈ 209 KB).
pub const MAX_UPDATE_CELLS: usize = 512;

/// A failing sink is logged on its first failure and then once every this many.
pub const LOG_EVERY: u64 = 100;

/// What [`Outputs::publish_changes`] sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sent {
    /// One update with the changed cells.
    Update,
    /// A reset, then a keyframe.
    ResetAndKeyframe,
}

/// The moment a message describes and how its cells are seen.
#[derive(Debug, Clone, Copy)]
pub struct Moment<'a> {
    /// The map's clock (frame stamps, carried on between frames), ns.
    pub now_ns: u64,
    /// The host's wall clock, ns since the Unix epoch (a reset's new epoch).
    pub wall_ns: u64,
    /// Age at which a cell is flagged STALE (ns).
    pub stale_after_ns: u64,
    /// The fusion parameters the planner cells are built with.
    pub params: &'a FusionParams,
}

/// How one sink fared, over the messages it takes ([`MapSink::takes`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SinkCounters {
    /// Messages it took.
    pub delivered: u64,
    /// Messages it refused (its transport failed).
    pub failed: u64,
    /// Messages dropped because it was behind (a detached sink's full queue).
    pub behind: u64,
}

struct Slot {
    sink: Box<dyn MapSink>,
    counters: SinkCounters,
}

impl Slot {
    /// Hands the sink `message` through `call` if it takes it, and counts the outcome.
    fn offer(&mut self, message: Message, what: &'static str, call: impl FnOnce(&mut dyn MapSink) -> Result<(), SinkError>) {
        if self.sink.takes(message) {
            let result = call(&mut *self.sink);
            self.count(what, result);
        }
    }

    fn count(&mut self, what: &'static str, result: Result<(), SinkError>) {
        match result {
            Ok(()) => self.counters.delivered += 1,
            Err(SinkError::Behind) => self.counters.behind += 1,
            Err(e) => {
                self.counters.failed += 1;
                if self.counters.failed % LOG_EVERY == 1 {
                    tracing::warn!(sink = self.sink.name(), message = what, failures = self.counters.failed, error = %e,
                        "sink refused a message (counted; logged on the first and every 100th failure)");
                }
            }
        }
    }
}

/// The map's message stream and the sinks it goes to.
pub struct Outputs {
    sinks: Vec<Slot>,
    header: MapHeader,
    shape: MapShape,
}

impl Outputs {
    /// A stream for `model`'s maps of `shape`, in epoch `epoch` (the daemon run), with no sink.
    pub fn new(model: &ModelInfo, shape: MapShape, epoch: u64) -> Self {
        let header = MapHeader { epoch, cell_order: CellOrder::Ring as u32, ..header_for(model) };
        Outputs { sinks: Vec::new(), header, shape }
    }

    /// Adds `sink`; it gets every message from now on.
    pub fn with(mut self, sink: Box<dyn MapSink>) -> Self {
        self.sinks.push(Slot { sink, counters: SinkCounters::default() });
        self
    }

    /// The epoch of the messages sent now (the daemon run's start time, advanced by each
    /// reset).
    pub fn epoch(&self) -> u64 {
        self.header.epoch
    }

    /// Each sink's name and counters.
    pub fn counters(&self) -> impl Iterator<Item = (&'static str, SinkCounters)> + '_ {
        self.sinks.iter().map(|s| (s.sink.name(), s.counters))
    }

    /// Messages refused or dropped, over every sink.
    pub fn failures(&self) -> u64 {
        self.sinks.iter().map(|s| s.counters.failed + s.counters.behind).sum()
    }

    /// Publishes what changed in `map` since the last message: an update, or, when more
    /// cells changed than an update carries ([`MAX_UPDATE_CELLS`], a window jump), a reset
    /// (in a new epoch) and a keyframe. Each message takes the next `map.sequence`.
    pub fn publish_changes(&mut self, map: &mut TerrainMap, at: Moment<'_>) -> Sent {
        if map.changed_count() > MAX_UPDATE_CELLS {
            // A reset starts a new epoch: what planners held belongs to the old one.
            self.header.epoch = at.wall_ns.max(self.header.epoch + 1);
            map.sequence += 1;
            self.send(map, at, MapMessageKind::Reset);
            self.publish_keyframe(map, at);
            return Sent::ResetAndKeyframe;
        }
        map.sequence += 1;
        self.send(map, at, MapMessageKind::Update);
        map.clear_changed();
        Sent::Update
    }

    /// Publishes a keyframe of `map` (next sequence), and clears the changed set: the
    /// keyframe carries every cell.
    pub fn publish_keyframe(&mut self, map: &mut TerrainMap, at: Moment<'_>) {
        map.sequence += 1;
        self.send(map, at, MapMessageKind::Keyframe);
        map.clear_changed();
    }

    /// Hands every sink one stats report.
    pub fn publish_stats(&mut self, stats: &StatsSample) {
        for slot in &mut self.sinks {
            slot.offer(Message::Stats, "stats", |sink| sink.stats(stats));
        }
    }

    /// Hands every sink the contact layer's correction table, stamped and named like the map.
    pub fn publish_corrections(&mut self, map: &TerrainMap, source_ids: impl IntoIterator<Item = u32>) {
        let mut table = map.contacts().table(source_ids);
        table.learner = map.learner_summary();
        table.epoch = self.header.epoch;
        table.stamp_ns = map.stamp_ns;
        table.class_names = self.header.class_names;
        table.condition_names = self.header.condition_names;
        self.publish_table(&table);
    }

    fn publish_table(&mut self, table: &CorrectionTable) {
        for slot in &mut self.sinks {
            slot.offer(Message::Corrections, "corrections", |sink| sink.corrections(table));
        }
    }

    /// Hands every sink a further per-cycle product (remote intake's counters).
    pub fn publish_product(&mut self, product: &Product<'_>) {
        for slot in &mut self.sinks {
            slot.offer(Message::Product, product.name, |sink| sink.product(product));
        }
    }

    /// Asks every sink to keep the whole map state now (the snapshot period).
    pub fn persist(&mut self, map: &TerrainMap, at: Moment<'_>) {
        let header = self.header_of(map, MapMessageKind::Keyframe);
        let view = MapView::new(&header, map, &self.shape, at.now_ns, at.stale_after_ns, at.params);
        for slot in &mut self.sinks {
            slot.offer(Message::Persist, "persist", |sink| sink.persist(&view));
        }
    }

    /// The daemon stops: every sink keeps what it must (blocking until done).
    pub fn shutdown(&mut self, map: &TerrainMap, at: Moment<'_>) {
        let header = self.header_of(map, MapMessageKind::Keyframe);
        let view = MapView::new(&header, map, &self.shape, at.now_ns, at.stale_after_ns, at.params);
        for slot in &mut self.sinks {
            slot.offer(Message::Shutdown, "shutdown", |sink| sink.shutdown(&view));
        }
    }

    /// Lets every sink do its between-messages work (never blocks).
    pub fn poll(&mut self) {
        for slot in &mut self.sinks {
            if let Err(e) = slot.sink.poll() {
                slot.count("poll", Err(e));
            }
        }
    }

    fn send(&mut self, map: &TerrainMap, at: Moment<'_>, kind: MapMessageKind) {
        if kind == MapMessageKind::Keyframe {
            // Updates and resets name the keyframe they build on.
            self.header.keyframe_sequence = map.sequence;
        }
        let header = self.header_of(map, kind);
        let view = MapView::new(&header, map, &self.shape, at.now_ns, at.stale_after_ns, at.params);
        for slot in &mut self.sinks {
            match kind {
                MapMessageKind::Keyframe => slot.offer(Message::Keyframe, "keyframe", |sink| sink.keyframe(&view)),
                MapMessageKind::Update => slot.offer(Message::Update, "update", |sink| sink.update(&view)),
                MapMessageKind::Reset => slot.offer(Message::Reset, "reset", |sink| sink.reset(&view)),
            }
        }
    }

    /// The header of a `kind` message about `map` now: sequence, stamp, window, robot.
    fn header_of(&self, map: &TerrainMap, kind: MapMessageKind) -> MapHeader {
        let w = map.window();
        let mut h = self.header;
        h.sequence = map.sequence;
        h.stamp_ns = map.stamp_ns;
        (h.origin_x, h.origin_y) = w.origin_m();
        (h.origin_col, h.origin_row) = w.origin();
        (h.robot_x, h.robot_y, h.robot_yaw) = map.robot;
        (h.width, h.height) = (w.width() as u32, w.height() as u32);
        h.resolution = w.resolution() as f32;
        h.kind = kind as u32;
        h.cell_count = match kind {
            MapMessageKind::Keyframe => w.len() as u32,
            MapMessageKind::Update => map.changed_count() as u32,
            MapMessageKind::Reset => 0,
        };
        h
    }
}

/// The constant part of the map header: version, classes, conditions, bands, model id.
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
