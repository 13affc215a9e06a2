//! A persistent thread that owns one session and runs its share of each batch, so split
//! sessions (`inference.sessions > 1`) start no thread and allocate nothing per batch.
//!
//! The engine posts a share (raw views of disjoint parts of its buffers), runs its own
//! share on the calling thread, then waits for every posted share; a [`Pending`] guard does
//! that waiting even when the caller unwinds, so no worker can touch the buffers after the
//! engine's borrow of them ends.

use std::panic::{self, AssertUnwindSafe};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;

use crate::inference::buffers::{Rows, Share, MAX_INPUTS, MAX_OUTPUTS};
use crate::inference::session_slot::{RunError, SessionSlot};

/// Raw view of one input's rows.
#[derive(Clone, Copy)]
enum RawRows {
    U8(*const u8, usize),
    F32(*const f32, usize),
}

/// One share of a batch: raw views of the engine's input and output buffers.
struct Job {
    rows: usize,
    inputs: [RawRows; MAX_INPUTS],
    outputs: [(*mut f32, usize); MAX_OUTPUTS],
}

// SAFETY: a Job's pointers are views of buffers the poster keeps borrowed (shared for the
// inputs, exclusive and disjoint per share for the outputs) until `Pending` has seen the job
// done, so sending them to the worker thread cannot outlive or alias those borrows.
unsafe impl Send for Job {}

impl Job {
    fn new(share: Share<'_>) -> Job {
        let inputs = share.inputs.map(|rows| match rows {
            Rows::U8(v) => RawRows::U8(v.as_ptr(), v.len()),
            Rows::F32(v) => RawRows::F32(v.as_ptr(), v.len()),
        });
        Job { rows: share.rows, inputs, outputs: share.outputs.map(|o| (o.as_mut_ptr(), o.len())) }
    }

    /// The share again.
    ///
    /// # Safety
    /// The buffers the job was made from must still be borrowed as [`Job::new`]'s share
    /// borrowed them, and the share returned must be dropped before the job is reported done.
    unsafe fn share<'a>(&self) -> Share<'a> {
        // SAFETY (both arms): the caller keeps the views live and unaliased (see `Job`'s
        // Send impl).
        let inputs = self.inputs.map(|raw| match raw {
            // SAFETY: see above.
            RawRows::U8(ptr, len) => Rows::U8(unsafe { std::slice::from_raw_parts(ptr, len) }),
            // SAFETY: see above.
            RawRows::F32(ptr, len) => Rows::F32(unsafe { std::slice::from_raw_parts(ptr, len) }),
        });
        // SAFETY: as above; the output views are this job's alone.
        let outputs = self.outputs.map(|(ptr, len)| unsafe { std::slice::from_raw_parts_mut(ptr, len) });
        Share { rows: self.rows, inputs, outputs }
    }
}

enum Mailbox {
    Idle,
    Posted(Job),
    Done(Result<(), RunError>),
    Exit,
}

struct Shared {
    mailbox: Mutex<Mailbox>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Mailbox> {
        // A panic never happens while the lock is held (runs are caught outside it).
        self.mailbox.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// A session running on its own thread.
pub struct SessionWorker {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl SessionWorker {
    /// Starts thread `name` owning `slot`.
    pub fn spawn(mut slot: SessionSlot, name: String) -> std::io::Result<Self> {
        let shared = Arc::new(Shared { mailbox: Mutex::new(Mailbox::Idle), changed: Condvar::new() });
        let theirs = Arc::clone(&shared);
        let thread = std::thread::Builder::new().name(name).spawn(move || {
            while let Some(job) = next_job(&theirs) {
                let result = panic::catch_unwind(AssertUnwindSafe(|| {
                    // SAFETY: see `Job`'s Send impl: the views are live and unaliased
                    // until this job is reported done, after the share is dropped here.
                    slot.run(unsafe { job.share() })
                }))
                .unwrap_or(Err(RunError::Panicked));
                *theirs.lock() = Mailbox::Done(result);
                theirs.changed.notify_all();
            }
        })?;
        Ok(SessionWorker { shared, thread: Some(thread) })
    }
}

/// Blocks until a job or the exit request arrives.
fn next_job(shared: &Shared) -> Option<Job> {
    let mut mailbox = shared.lock();
    loop {
        match std::mem::replace(&mut *mailbox, Mailbox::Idle) {
            Mailbox::Posted(job) => return Some(job),
            Mailbox::Exit => return None,
            other => {
                *mailbox = other;
                mailbox = shared.changed.wait(mailbox).unwrap_or_else(PoisonError::into_inner);
            }
        }
    }
}

impl Drop for SessionWorker {
    fn drop(&mut self) {
        *self.shared.lock() = Mailbox::Exit;
        self.shared.changed.notify_all();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Shares posted to workers and not yet collected; waits for them when dropped.
pub struct Pending<'w> {
    workers: &'w [SessionWorker],
    posted: usize,
}

impl<'w> Pending<'w> {
    /// Nothing posted yet to `workers`; each post takes the next worker.
    pub fn new(workers: &'w [SessionWorker]) -> Self {
        Pending { workers, posted: 0 }
    }

    /// Hands the next worker `share`; it runs until [`Self::wait`] (or drop). Panics when
    /// every worker already has a share.
    ///
    /// # Safety
    /// The buffers `share` borrows must stay borrowed (not read mutably or written
    /// elsewhere) until this `Pending` has been waited for or dropped.
    pub unsafe fn post(&mut self, share: Share<'_>) {
        let worker = &self.workers[self.posted];
        *worker.shared.lock() = Mailbox::Posted(Job::new(share));
        worker.shared.changed.notify_all();
        self.posted += 1;
    }

    /// Waits for every posted share; the first error wins.
    pub fn wait(mut self) -> Result<(), RunError> {
        self.collect()
    }

    fn collect(&mut self) -> Result<(), RunError> {
        let mut result = Ok(());
        for worker in &self.workers[..self.posted] {
            let mut mailbox = worker.shared.lock();
            let done = loop {
                match std::mem::replace(&mut *mailbox, Mailbox::Idle) {
                    Mailbox::Done(done) => break done,
                    other => {
                        *mailbox = other;
                        mailbox = worker.shared.changed.wait(mailbox).unwrap_or_else(PoisonError::into_inner);
                    }
                }
            };
            result = result.and(done);
        }
        self.posted = 0;
        result
    }
}

impl Drop for Pending<'_> {
    fn drop(&mut self) {
        let _ = self.collect();
    }
}
