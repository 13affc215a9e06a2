//! A counting global allocator, so `bench pipeline` can report how many heap allocations a
//! warmed-up daemon cycle makes (the target is none).
//!
//! It wraps the system allocator and adds one relaxed atomic increment per allocation,
//! negligible next to the allocation itself, for the whole CLI binary. Threads that are not
//! the daemon's (the synthetic camera, the measuring subscriber, the waiting main thread)
//! call [`exclude_this_thread`], so the count covers the daemon's thread and every thread
//! it uses (its inference workers and ONNX Runtime's pool) and nothing else.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// The system allocator, counting.
pub struct CountingAllocator;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    // Const-initialised without a destructor: reading it never allocates, which matters
    // inside the allocator.
    static EXCLUDED: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if !EXCLUDED.try_with(Cell::get).unwrap_or(true) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator; counting touches only
// an atomic and a const thread-local.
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

/// Heap allocations (and reallocations) so far on threads that are not excluded.
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

/// Leaves the calling thread's allocations out of [`allocations`] from now on.
pub fn exclude_this_thread() {
    EXCLUDED.with(|e| e.set(true));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_allocations_of_a_counted_thread() {
        let before = allocations();
        let v = std::hint::black_box(vec![1u8; 64]);
        assert!(allocations() > before);
        drop(v);
    }
}
