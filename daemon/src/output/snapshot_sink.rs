//! The snapshot sink: the map state to disk at the persistence period and at shutdown,
//! written (temp file, fsync, rename) on its own thread behind
//! [`Detached`](crate::output::detached::Detached), so a slow disk never delays a frame.

use std::path::PathBuf;

use crate::output::detached::{Detached, Owned, Wants, Worker};
use crate::output::sink::SinkError;
use crate::output::snapshot;

/// Writes each snapshot it is handed to one file.
pub struct SnapshotWriter {
    path: PathBuf,
}

impl SnapshotWriter {
    /// A writer to `path`.
    pub fn new(path: PathBuf) -> Self {
        SnapshotWriter { path }
    }

    /// This writer on its own thread, with `queue` snapshots waiting at most and `buffer`
    /// (the map encoded once, at its working size) for the loop to reuse.
    pub fn detach(self, queue: usize, buffer: Vec<u8>) -> std::io::Result<Detached> {
        Ok(Detached::spawn(self, queue)?.with_buffer(Owned::Snapshot { bytes: buffer, last: false }))
    }
}

impl Worker for SnapshotWriter {
    fn name(&self) -> &'static str {
        "snapshot"
    }

    fn wants(&self) -> Wants {
        Wants { snapshots: true, ..Wants::default() }
    }

    fn handle(&mut self, message: &Owned) -> Result<(), SinkError> {
        let Owned::Snapshot { bytes, last } = message else { return Ok(()) };
        snapshot::write_atomic(&self.path, bytes).map_err(|e| SinkError::transport("snapshot", e))?;
        tracing::debug!(path = %self.path.display(), bytes = bytes.len(), last, "snapshot written");
        Ok(())
    }
}
