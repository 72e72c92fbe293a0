//! How the loop waits for a periodic stream: the event wait, the poll near the due time (the
//! hybrid wait) and the waiter's own notification that keeps the driver's notify cheap
//! ([`StreamWake`]); [`wait_scheduled`] is the one waiter every wait mode goes through.

use std::time::Duration;

use iceoryx2::prelude::*;
use tactile_config::WaitMode;
use tactile_ipc::clock::{monotonic_ns, sleep_until_ns};

use super::RtError;

/// A periodic stream's event as its waiter holds it: the listener it blocks on, and a notifier
/// of its own to that listener alone, with which it keeps a notification pending while it polls.
///
/// iceoryx2 coalesces notifications: while one is pending (sent, not yet taken by the listener), a
/// further notify sets a bit in shared memory and skips the socket's system call. A waiter that
/// polls has no use for the publisher's wake-up, which costs the publisher that system call
/// (`driver_notify` in `tactile-bench latency`; the figures: docs/EXPERIMENTS.md, "2026-12-18,
/// commit 1187bb6") between its send and whatever it does next; a driver that waits for the answer
/// has all of it in its round trip. So on reaching its poll the waiter notifies itself
/// ([`StreamWake::hold`]), and the publisher's notify is then nearly free; before it blocks again
/// the waiter takes the pending notification (its own or the publisher's) as it always did, so a
/// message that comes while it blocks wakes it as before. The stream's event has a notifier for
/// this beside the publisher's (`tactile_ipc::services::TACTILE_WAKE`).
pub struct StreamWake {
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    own: iceoryx2::port::notifier::Notifier<ipc::Service>,
    key: Option<iceoryx2::port::notifier::ListenerKey>,
}

impl StreamWake {
    /// A listener on `event` and the notifier that holds its notifications.
    pub fn open(event: &tactile_ipc::services::Wake) -> Result<Self, RtError> {
        let listener = tactile_ipc::services::listener_of(event)?;
        let own = tactile_ipc::services::notifier_of(event)?;
        let id = listener.id();
        let mut key = None;
        own.for_each_listener(|m, d| {
            if d.listener_id == id {
                key = Some(m.listener_key());
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        Ok(Self { listener, own, key })
    }

    /// The listener.
    pub fn listener(&self) -> &iceoryx2::port::listener::Listener<ipc::Service> {
        &self.listener
    }

    /// Leave a notification pending on the listener, so that the publisher's next notify skips
    /// its system call. Taken by the next wait on the listener.
    pub fn hold(&self) {
        if let Some(key) = &self.key {
            let _ = self.own.notify_single_listener(key);
        }
    }
}

/// How a periodic stream is waited for: the mode, the period, the wake lead, and what the
/// timer's lateness on this machine has been (the lead grows by it, so a late timer still
/// wakes the waiter before the sample is due).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// How to wait.
    pub mode: WaitMode,
    /// The stream's period (ns).
    pub period_ns: u64,
    /// Wake this long before a message is due and poll until as long after (ns); 0: wait on
    /// the event alone.
    pub lead_ns: u64,
    /// A high quantile (about the 90th percentile) of how late the timed part of the wait
    /// ended after it was asked to, tracked over the waits so far (ns).
    timer_late_ns: u64,
}

impl Schedule {
    /// A schedule with no lateness seen yet.
    pub fn new(mode: WaitMode, period_ns: u64, lead_ns: u64) -> Self {
        Self {
            mode,
            period_ns,
            lead_ns,
            timer_late_ns: 0,
        }
    }

    /// The timer's lateness the schedule allows for now (ns).
    pub fn timer_late_ns(&self) -> u64 {
        self.timer_late_ns
    }

    /// One more lateness seen: up by an eighth of the excess, down by a 64th of the shortfall,
    /// which settles near the 90th percentile; at most an eighth of the period (the poll it
    /// adds must stay a small part of the period).
    pub(super) fn saw_late(&mut self, late_ns: u64) {
        let est = self.timer_late_ns;
        self.timer_late_ns = if late_ns > est {
            est + (late_ns - est) / 8
        } else {
            est - (est - late_ns) / 64
        }
        .min(self.period_ns / 8);
    }
}

/// Wait for the next message of a periodic stream, the way the loop waits for its samples (module
/// doc, "Waiting"): `receive` polls the subscriber, `stream` is the stream's event. The next
/// message is due one period after `last_stamp_ns`, the time stamp of the last one. In the predictive and
/// hybrid modes, when that stamp is on this machine's clock (recent, not in the future) and the
/// lead is not 0, the wait lasts until the lead (plus the timer's lateness seen so far) before it
/// is due (hybrid: on the event's descriptor with that precise timeout, so that a message that
/// comes early ends it; predictive: on the clock), then polls until the lead after, then waits on
/// the event until `deadline_ns`; otherwise it waits on the event (or polls throughout, `spin`).
/// Returns `None` when the deadline passed without a message. From the poll on, a notification
/// is held pending on the event ([`StreamWake`]), so that the publisher's notify is free.
///
/// `warm` runs once on waking before the polling: the loop re-runs its last step on a scratch
/// state there, so that the model and the step's code are back in the caches when the sample comes
/// (after 10 ms asleep they are not: the step inside the daemon, warmed and cold, is in
/// docs/BENCHMARKS.md, section 1, "Inside the daemon"), and computes the part of the next step
/// that does not need the sample (`Machine::warm`: NJ's linearisation and the factor of its
/// system). Public so that a benchmark's bare echo (`tactile-bench`'s transport floors) wakes
/// exactly as the daemon does.
pub fn wait_scheduled<T, E>(
    schedule: &mut Schedule,
    stream: &StreamWake,
    mut receive: impl FnMut() -> Result<Option<T>, E>,
    mut warm: impl FnMut(),
    last_stamp_ns: u64,
    deadline_ns: u64,
) -> Result<Option<T>, E> {
    let mode = schedule.mode;
    let wake = stream.listener();
    if mode == WaitMode::Spin {
        return poll_until(&mut receive, deadline_ns);
    }
    // When the next sample is due: one period after the last one was *taken* (its time
    // stamp), not after it arrived, or one late wake-up would make every later one as late.
    // Stamps on another clock (lockstep simulation) give no schedule: wait on the event.
    let now = monotonic_ns();
    let stamped_here =
        last_stamp_ns > 0 && last_stamp_ns <= now && now - last_stamp_ns < 1_000_000_000;
    if mode != WaitMode::Event && schedule.lead_ns > 0 && stamped_here {
        let due = last_stamp_ns + schedule.period_ns;
        let wake_at = due
            .saturating_sub(schedule.lead_ns + schedule.timer_late_ns)
            .min(deadline_ns);
        // Only a wait that slept says how late the timer is (not one begun after its time).
        let slept = monotonic_ns() < wake_at;
        if mode == WaitMode::Hybrid {
            loop {
                // Take the pending events first: those of samples already taken by polling
                // (or one that came late, after its sample) would end the wait at once.
                let _ = wake.try_wait(|_| {});
                if let Some(s) = receive()? {
                    return Ok(Some(s));
                }
                if !wait_readable(wake, wake_at) {
                    if slept {
                        schedule.saw_late(monotonic_ns().saturating_sub(wake_at));
                    }
                    break;
                }
            }
        } else {
            sleep_until_ns(wake_at);
            if slept {
                schedule.saw_late(monotonic_ns().saturating_sub(wake_at));
            }
        }
        // Polling from here: the publisher's wake-up would only cost it a system call.
        stream.hold();
        warm();
        if let Some(s) = poll_until(&mut receive, (due + schedule.lead_ns).min(deadline_ns))? {
            return Ok(Some(s));
        }
    }
    loop {
        if let Some(s) = receive()? {
            return Ok(Some(s));
        }
        let now = monotonic_ns();
        if now >= deadline_ns {
            return Ok(None);
        }
        let left = Duration::from_nanos((deadline_ns - now).min(2_000_000));
        let _ = wake.timed_wait(|_| {}, left);
    }
}

/// Poll `receive` until a message is there or `until_ns` has come (then one last look).
fn poll_until<T, E>(
    receive: &mut impl FnMut() -> Result<Option<T>, E>,
    until_ns: u64,
) -> Result<Option<T>, E> {
    loop {
        if let Some(s) = receive()? {
            return Ok(Some(s));
        }
        if monotonic_ns() >= until_ns {
            return Ok(None);
        }
        std::hint::spin_loop();
    }
}

/// Block until `wake` has an event (true) or `until_ns` has come (false). On the listener's
/// descriptor with `ppoll`, whose timeout is a high-resolution timer (under the thread's timer
/// slack, 1 ns here): the listener's own `timed_wait` is a socket receive timeout, which the
/// kernel counts in scheduler ticks (1-4 ms), far too coarse to wake shortly before a sample.
fn wait_readable(wake: &iceoryx2::port::listener::Listener<ipc::Service>, until_ns: u64) -> bool {
    use iceoryx2::prelude::FileDescriptorBased;
    // SAFETY: the descriptor belongs to `wake`, which outlives this call; it is only polled.
    let fd = unsafe { wake.file_descriptor().native_handle() };
    loop {
        let now = monotonic_ns();
        if now >= until_ns {
            return false;
        }
        let left = until_ns - now;
        let timeout = libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask.
        let n = unsafe { libc::ppoll(&mut pfd, 1, &timeout, std::ptr::null()) };
        if n > 0 {
            return true;
        }
        // 0: the timeout; -1: a signal (EINTR), so wait for what is left.
        if n == 0 {
            return false;
        }
    }
}
