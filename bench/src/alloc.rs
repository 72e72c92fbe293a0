//! A global allocator that counts the allocations of the threads that ask it to, so a benchmark
//! can report allocations per cycle of a loop running in this process beside other threads.
//!
//! Written here rather than taken from a crate: the counting-allocator crates count every thread
//! (`stats_alloc`, `dhat` as a profiler), and the loop under measurement shares the process with a
//! driver thread whose allocations must not be counted.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// The system allocator, counting allocations (and reallocations) of threads between
/// [`start_counting`] and [`stop_counting`].
pub struct Counting;

fn note() {
    // `try_with`: a thread being torn down has no locals left; its allocations go uncounted.
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        }
    });
}

// SAFETY: forwards every call to the system allocator with the same arguments; the counting
// touches only const-initialised thread locals of `Copy` types, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract is the system allocator's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Count this thread's allocations from now on (the count starts at zero).
pub fn start_counting() {
    ALLOCATIONS.with(|n| n.set(0));
    COUNTING.with(|on| on.set(true));
}

/// Stop counting on this thread; the allocations since [`start_counting`]. Zero unless the
/// binary installs [`Counting`] as its global allocator (`tactile-bench` does).
pub fn stop_counting() -> u64 {
    COUNTING.with(|on| on.set(false));
    ALLOCATIONS.with(Cell::get)
}
