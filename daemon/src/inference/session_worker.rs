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

use crate::inference::session_slot::{RunShape, SessionSlot};

/// One share of a batch: raw views of the engine's input and output buffers.
struct Job {
    input: (*const u8, usize),
    context: (*const f32, usize),
    out: [(*mut f32, usize); 4],
    shape: RunShape,
}

// SAFETY: a Job's pointers are views of buffers the poster keeps borrowed (shared for the
// input, exclusive and disjoint per share for the outputs) until `Pending` has seen the job
// done, so sending them to the worker thread cannot outlive or alias those borrows.
unsafe impl Send for Job {}

enum Mailbox {
    Idle,
    Posted(Job),
    Done(Result<(), String>),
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
                    // until this job is reported done.
                    let input = unsafe { std::slice::from_raw_parts(job.input.0, job.input.1) };
                    // SAFETY: as above.
                    let context = unsafe { std::slice::from_raw_parts(job.context.0, job.context.1) };
                    // SAFETY: as above; the output view is this job's alone.
                    let out = job.out.map(|(ptr, len)| unsafe { std::slice::from_raw_parts_mut(ptr, len) });
                    slot.run(input, context, job.shape, out)
                }))
                .unwrap_or_else(|_| Err("inference thread panicked".into()));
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

    /// Hands the next worker the share `input` (and its `context` rows) → `out`; it runs
    /// until [`Self::wait`] (or drop). Panics when every worker already has a share.
    ///
    /// # Safety
    /// `input`, `context` and `out` must stay borrowed (not read mutably or written
    /// elsewhere) until this `Pending` has been waited for or dropped.
    pub unsafe fn post(&mut self, input: &[u8], context: &[f32], out: [&mut [f32]; 4], shape: RunShape) {
        let worker = &self.workers[self.posted];
        let job = Job {
            input: (input.as_ptr(), input.len()),
            context: (context.as_ptr(), context.len()),
            out: out.map(|o| (o.as_mut_ptr(), o.len())),
            shape,
        };
        *worker.shared.lock() = Mailbox::Posted(job);
        worker.shared.changed.notify_all();
        self.posted += 1;
    }

    /// Waits for every posted share; the first error wins.
    pub fn wait(mut self) -> Result<(), String> {
        self.collect()
    }

    fn collect(&mut self) -> Result<(), String> {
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
