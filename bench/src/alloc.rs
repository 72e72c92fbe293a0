//! Allocations per cycle of a loop running in this process beside other threads: a window over
//! the counts of `tactile_core::testing::CountingAlloc` (the one counting allocator of the
//! workspace, which `tactile-bench` installs), for the thread that opens it.

use std::cell::Cell;

thread_local! {
    static START: Cell<Option<u64>> = const { Cell::new(None) };
}

/// Count this thread's allocations from now on (the count starts at zero).
pub fn start_counting() {
    START.with(|s| s.set(Some(tactile_core::testing::allocations().0)));
}

/// Stop counting on this thread; the allocations since [`start_counting`]. Zero unless the
/// binary installs `tactile_core::testing::CountingAlloc` as its global allocator
/// (`tactile-bench` does).
pub fn stop_counting() -> u64 {
    let start = START.with(|s| s.take());
    start.map_or(0, |s| tactile_core::testing::allocations().0 - s)
}
