//! Sinks that may block (a disk, a network) run on their own thread behind [`Detached`]: the
//! loop copies what the worker wants into a recycled buffer and queues it without waiting;
//! when the worker is behind (its queue and buffers full) the message is dropped and counted
//! ([`SinkError::Behind`]), so a slow sink never delays a frame or the other sinks.

use std::mem::MaybeUninit;
use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError, TrySendError};
use std::thread::JoinHandle;

use terraspec_ipc::correction::CorrectionTable;
use terraspec_ipc::map::{Cell, CellUpdate, MapHeader};
use terraspec_ipc::stats::StatsSample;

use crate::output::sink::{MapSink, MapView, Message, SinkError};

/// Which messages a [`Worker`] takes (the loop copies nothing else for it).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Wants {
    /// Keyframes (every cell and spectrum: the largest copy).
    pub keyframes: bool,
    /// Updates and resets.
    pub updates: bool,
    /// Stats reports and correction tables.
    pub reports: bool,
    /// The whole state, encoded as a snapshot, at the persistence period and at shutdown.
    pub snapshots: bool,
}

/// A message handed to a worker, owned (its buffers come back to the loop to be reused).
/// The one detached sink of this build (snapshots) reads only `Snapshot`; the map's messages
/// are for detached transports, which the tests drive.
#[derive(Debug)]
#[cfg_attr(not(feature = "internals"), allow(dead_code))]
#[expect(
    clippy::large_enum_variant,
    reason = "a stats report (960 bytes) travels by value: the queue holds one or two, and boxing it would allocate once a second in the loop"
)]
pub enum Owned {
    /// A keyframe: its header, every cell and every spectrum (band-major per cell).
    Keyframe {
        /// The message header.
        header: MapHeader,
        /// Every cell, ring order.
        cells: Vec<Cell>,
        /// Every spectrum.
        spectra: Vec<f32>,
    },
    /// An update: its header and the changed cells with their spectra.
    Update {
        /// The message header.
        header: MapHeader,
        /// The changed cells.
        cells: Vec<CellUpdate>,
    },
    /// A reset.
    Reset(MapHeader),
    /// A stats report.
    Stats(StatsSample),
    /// A correction table.
    Corrections(Box<CorrectionTable>),
    /// The map state encoded as a snapshot; `last` at shutdown.
    Snapshot {
        /// The encoded snapshot.
        bytes: Vec<u8>,
        /// True for the shutdown snapshot (the worker's last message).
        last: bool,
    },
}

/// A sink's work on its own thread.
pub trait Worker: Send + 'static {
    /// Name in logs and counters.
    fn name(&self) -> &'static str;
    /// What it takes.
    fn wants(&self) -> Wants;
    /// Handles one message (may block: it is off the loop).
    fn handle(&mut self, message: &Owned) -> Result<(), SinkError>;
}

/// A [`Worker`] on its own thread, seen by the loop as a [`MapSink`] that never blocks
/// (but at shutdown, which waits for the worker to finish).
pub struct Detached {
    name: &'static str,
    wants: Wants,
    queue: Option<SyncSender<Owned>>,
    /// Handled messages (their buffers) and the worker's result for each.
    returned: Receiver<(Owned, Result<(), SinkError>)>,
    pool: Vec<Owned>,
    in_flight: usize,
    max_in_flight: usize,
    thread: Option<JoinHandle<()>>,
}

impl Detached {
    /// Starts `worker` on a thread of its own; at most `depth` messages wait for it (besides
    /// the one it is handling), the rest are dropped as [`SinkError::Behind`].
    pub fn spawn<W: Worker>(mut worker: W, depth: usize) -> std::io::Result<Detached> {
        let (name, wants) = (worker.name(), worker.wants());
        let (queue, inbox) = mpsc::sync_channel::<Owned>(depth);
        let (back, returned) = mpsc::channel();
        let thread = std::thread::Builder::new().name(format!("sink-{name}")).spawn(move || {
            for message in inbox {
                let result = worker.handle(&message);
                if back.send((message, result)).is_err() {
                    return;
                }
            }
        })?;
        Ok(Detached {
            name,
            wants,
            queue: Some(queue),
            returned,
            pool: Vec::new(),
            in_flight: 0,
            max_in_flight: depth + 1,
            thread: Some(thread),
        })
    }

    /// Gives the loop a buffer to reuse before the first message needs one (a snapshot
    /// buffer at its working size, so the first save allocates nothing).
    pub fn with_buffer(mut self, buffer: Owned) -> Self {
        self.pool.push(buffer);
        self
    }

    /// Takes back what the worker handled; the first failure it reported since the last
    /// call, or [`SinkError::Stopped`] if the worker is gone.
    fn collect(&mut self) -> Result<(), SinkError> {
        let mut first = Ok(());
        loop {
            match self.returned.try_recv() {
                Ok((message, result)) => {
                    self.in_flight -= 1;
                    self.pool.push(message);
                    if first.is_ok() {
                        first = result;
                    }
                }
                Err(TryRecvError::Empty) => return first,
                Err(TryRecvError::Disconnected) if self.in_flight > 0 => return Err(SinkError::Stopped),
                Err(TryRecvError::Disconnected) => return first,
            }
        }
    }

    /// A recycled buffer that `is_kind` accepts, a new one from `make` while fewer than the
    /// most are out, or `None` (behind).
    fn buffer(&mut self, is_kind: fn(&Owned) -> bool, make: impl FnOnce() -> Owned) -> Option<Owned> {
        if let Some(i) = self.pool.iter().position(is_kind) {
            return Some(self.pool.swap_remove(i));
        }
        (self.in_flight + self.pool.len() < self.max_in_flight).then(make)
    }

    /// Queues `message` without waiting.
    fn enqueue(&mut self, message: Owned) -> Result<(), SinkError> {
        let Some(queue) = &self.queue else { return Err(SinkError::Stopped) };
        match queue.try_send(message) {
            Ok(()) => {
                self.in_flight += 1;
                Ok(())
            }
            Err(TrySendError::Full(message)) => {
                self.pool.push(message);
                Err(SinkError::Behind)
            }
            Err(TrySendError::Disconnected(message)) => {
                self.pool.push(message);
                Err(SinkError::Stopped)
            }
        }
    }

    fn snapshot(&mut self, map: &MapView<'_>, last: bool) -> Option<Owned> {
        let Owned::Snapshot { mut bytes, .. } = self.buffer(
            |o| matches!(o, Owned::Snapshot { .. }),
            || Owned::Snapshot { bytes: Vec::new(), last },
        )?
        else {
            return None;
        };
        map.encode_snapshot(&mut bytes);
        Some(Owned::Snapshot { bytes, last })
    }
}

/// Fills `vec` with `len` elements written by `write`, reusing its allocation.
fn refill<T>(vec: &mut Vec<T>, len: usize, write: impl FnOnce(&mut [MaybeUninit<T>])) {
    vec.clear();
    vec.reserve(len);
    write(&mut vec.spare_capacity_mut()[..len]);
    // SAFETY: `write` is one of MapView's writers, which initialise every element they are
    // given, and it was given the first `len` elements of the spare capacity.
    unsafe { vec.set_len(len) };
}

impl MapSink for Detached {
    fn name(&self) -> &'static str {
        self.name
    }

    fn takes(&self, message: Message) -> bool {
        let w = self.wants;
        match message {
            Message::Keyframe => w.keyframes,
            Message::Update | Message::Reset => w.updates,
            Message::Stats | Message::Corrections => w.reports,
            Message::Persist => w.snapshots,
            // Every worker is joined at shutdown (and handed the last snapshot if it takes them).
            Message::Shutdown => true,
            Message::Product => false,
        }
    }

    fn keyframe(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        let make = || Owned::Keyframe { header: MapHeader::default(), cells: Vec::new(), spectra: Vec::new() };
        let Some(Owned::Keyframe { mut cells, mut spectra, .. }) =
            self.buffer(|o| matches!(o, Owned::Keyframe { .. }), make)
        else {
            return Err(SinkError::Behind);
        };
        refill(&mut cells, map.cells(), |out| map.write_cells(out));
        refill(&mut spectra, map.cells() * map.bands(), |out| map.write_spectra(out));
        self.enqueue(Owned::Keyframe { header: *map.header(), cells, spectra })
    }

    fn update(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        let make = || Owned::Update { header: MapHeader::default(), cells: Vec::new() };
        let Some(Owned::Update { mut cells, .. }) = self.buffer(|o| matches!(o, Owned::Update { .. }), make) else {
            return Err(SinkError::Behind);
        };
        refill(&mut cells, map.changed(), |out| map.write_updates(out));
        self.enqueue(Owned::Update { header: *map.header(), cells })
    }

    fn reset(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        self.enqueue(Owned::Reset(*map.header()))
    }

    fn stats(&mut self, stats: &StatsSample) -> Result<(), SinkError> {
        self.enqueue(Owned::Stats(*stats))
    }

    fn corrections(&mut self, table: &CorrectionTable) -> Result<(), SinkError> {
        let make = || Owned::Corrections(Box::new(*table));
        let Some(Owned::Corrections(mut boxed)) = self.buffer(|o| matches!(o, Owned::Corrections(_)), make) else {
            return Err(SinkError::Behind);
        };
        *boxed = *table;
        self.enqueue(Owned::Corrections(boxed))
    }

    fn persist(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        let message = self.snapshot(map, false).ok_or(SinkError::Behind)?;
        self.enqueue(message)
    }

    /// Waits for the worker to finish what it holds, hands it the last snapshot (if it takes
    /// snapshots) and joins its thread.
    fn shutdown(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        let Some(queue) = self.queue.take() else { return Ok(()) };
        let mut result = Ok(());
        if self.wants.snapshots {
            // The last save is never dropped: it waits for room in the queue.
            let message = self.snapshot(map, true).unwrap_or_else(|| {
                let mut bytes = Vec::new();
                map.encode_snapshot(&mut bytes);
                Owned::Snapshot { bytes, last: true }
            });
            queue.send(message).map_err(|_| SinkError::Stopped)?;
            self.in_flight += 1;
        }
        drop(queue);
        if let Some(thread) = self.thread.take() {
            thread.join().map_err(|_| SinkError::Stopped)?;
        }
        while let Ok((_, r)) = self.returned.try_recv() {
            self.in_flight -= 1;
            result = result.and(r);
        }
        result
    }

    fn poll(&mut self) -> Result<(), SinkError> {
        self.collect()
    }
}
