//! The one clock of every process: `CLOCK_MONOTONIC` in nanoseconds, and a sleep to an absolute
//! deadline on it.
//!
//! Message time stamps are compared across processes, so all of them come from here. A relative
//! sleep drifts by its own overhead every period; `clock_nanosleep` with `TIMER_ABSTIME` does
//! not, which is what a periodic real-time loop needs (iceoryx2's waits round up to whole
//! milliseconds, see DESIGN.md §7).

/// Now, on `CLOCK_MONOTONIC` (ns).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// Sleep until `CLOCK_MONOTONIC` reaches `deadline_ns` (returns at once if it has passed).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with
        // TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // Interrupted by a signal: sleep on to the same deadline.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Ask the kernel to wake this thread at its deadlines without the default 50 µs timer slack
/// (Linux coalesces the wake-ups of normal threads by that much). Returns whether it took.
pub fn precise_timers() -> bool {
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument and affects only the calling thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) == 0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_moves_forward_and_sleeps_past_a_deadline() {
        let a = monotonic_ns();
        let deadline = a + 2_000_000;
        sleep_until_ns(deadline);
        let b = monotonic_ns();
        assert!(b >= deadline, "woke before the deadline");
        // A deadline in the past returns at once (no assertion on how fast: only that it does).
        sleep_until_ns(a);
        assert!(precise_timers());
    }
}
