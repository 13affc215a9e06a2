//! A counting wrapper around the system allocator, for measuring the hot path's heap
//! allocations: `terraspec bench pipeline` counts the daemon's threads with it, and the
//! allocation regression tests (`daemon/tests/*_alloc.rs`) the calling thread. The daemon
//! binary does not install it.
//!
//! Install it in a binary or test crate with
//! `#[global_allocator] static GLOBAL: CountingAllocator = CountingAllocator;`.
//! Each allocation (or reallocation) costs one relaxed atomic increment and a thread-local
//! one, negligible next to the allocation itself.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// The system allocator, counting.
pub struct CountingAllocator;

static PROCESS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    // Const-initialised without destructors: touching them never allocates, which
    // matters inside the allocator.
    static EXCLUDED: Cell<bool> = const { Cell::new(false) };
    static THREAD: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    // `try_with` fails only while a thread is being torn down; nothing to count then.
    let _ = THREAD.try_with(|n| n.set(n.get() + 1));
    if !EXCLUDED.try_with(Cell::get).unwrap_or(true) {
        PROCESS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator; counting touches only
// an atomic and const thread-locals.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations so far on every thread not excluded by [`exclude_this_thread`] (zero unless
/// [`CountingAllocator`] is the global allocator).
pub fn allocations() -> u64 {
    PROCESS.load(Ordering::Relaxed)
}

/// Leaves the calling thread's allocations out of [`allocations`] from now on.
pub fn exclude_this_thread() {
    EXCLUDED.with(|e| e.set(true));
}

/// Allocations so far on the calling thread, excluded or not.
pub fn thread_allocations() -> u64 {
    THREAD.with(Cell::get)
}

/// Runs `f` and takes its allocations back out of [`thread_allocations`] (work that is not
/// the code being measured, such as a test's planner reading what was published).
pub fn uncounted<T>(f: impl FnOnce() -> T) -> T {
    let before = thread_allocations();
    let result = f();
    THREAD.with(|n| n.set(before));
    result
}
