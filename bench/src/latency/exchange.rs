//! The driver's exchange with one side per period: publish, wait for the answer, time it.

use std::sync::mpsc;
use std::time::Duration;

use anyhow::bail;
use hdrhistogram::Histogram;
use tactile_daemon::system;
use tactile_ipc::clock::{monotonic_ns, precise_timers, sleep_until_ns};

use super::control::Control;
use super::peers::{BackAndForth, Gathered, Peers, Side, Steal};
use super::{Cause, LatencySettings, Slow, slow_bound_ns};
use crate::procfs::{self, ThreadClock, ThreadTimes};
use crate::script::Script;
use crate::stats;

/// How long before each slot the driver stops sleeping and polls the clock (at most an eighth
/// of a side's share of the period): longer than its timer's lateness here at p99
/// (docs/EXPERIMENTS.md, "2026-12-17 and 2026-12-18, commits 357bc94 and c6c9bfc: the driver on
/// time, quiet and loaded").
pub(super) const DRIVER_SPIN_NS: u64 = 250_000;

/// One exchange's timing: the slot, how long its answer may take, whether it is measured.
pub(super) struct Slot {
    pub(super) at_ns: u64,
    /// The answer is a miss when it comes later than this after the sample was published
    /// (counted from the publish, not the slot: a driver that publishes late has its lateness
    /// counted apart, and the peer still has the whole window).
    pub(super) window_ns: u64,
    pub(super) measuring: bool,
    /// Since measuring began (s).
    pub(super) since_s: f64,
    /// The driver sleeps until this long before the slot and polls the clock from there, so
    /// that it publishes on time (woken by the timer alone it is late here: docs/EXPERIMENTS.md,
    /// "2026-12-17 and 2026-12-18, commits 357bc94 and c6c9bfc: the driver on time, quiet and
    /// loaded"; and a late publish is noise in every side's schedule and round trip).
    pub(super) spin_ns: u64,
}

/// One sample to one side at its slot, its answer timed (when measuring), and a slow answer
/// kept with the evidence for its cause.
pub(super) fn exchange(
    side: &mut Side,
    me: &mut Option<ThreadClock>,
    frame: &crate::script::Frame,
    slot: &Slot,
    g: &mut Gathered,
    slow_bound_ns: u64,
) -> anyhow::Result<Option<usize>> {
    // The scheduler statistics before the slot, read while there is time (each is a procfs
    // read, long enough to make the publish late: docs/BENCHMARKS.md, section 2, "The driver
    // publishes on time"), then on time to the slot.
    sleep_until_ns(slot.at_ns.saturating_sub(slot.spin_ns));
    let peer0 = side.clock.as_mut().and_then(ThreadClock::read);
    let me0 = me.as_mut().and_then(ThreadClock::read);
    while monotonic_ns() < slot.at_ns {
        std::hint::spin_loop();
    }
    let published = side.driver.publish(frame)?;
    let (seq, ts) = (published.seq, published.timestamp_ns);
    let late = ts.saturating_sub(slot.at_ns);
    if slot.measuring {
        stats::record(&mut g.driver_late, late);
        stats::record(
            &mut side.driver_publish,
            published.done_ns.saturating_sub(ts),
        );
        stats::record(
            &mut side.driver_notify,
            published.done_ns.saturating_sub(published.sent_ns),
        );
    }
    let deadline_ns = ts + slot.window_ns;
    let answer = side.driver.answer(seq, deadline_ns, side.block)?;
    if !slot.measuring {
        return Ok(None);
    }
    let round_trip = match &answer {
        Some(a) => {
            stats::record(
                &mut side.to_publish,
                a.command.timestamp_ns.saturating_sub(ts),
            );
            if side.index == 0
                && let Some(n) = g.states.get_mut(a.command.state as usize)
            {
                *n += 1;
            }
            a.arrived_ns.saturating_sub(ts)
        }
        None => {
            side.misses += 1;
            slot.window_ns
        }
    };
    stats::record(&mut side.round_trip, round_trip);
    if round_trip < slow_bound_ns && answer.is_some() {
        return Ok(None);
    }
    let peer1 = side.clock.as_mut().and_then(ThreadClock::read);
    let me1 = me.as_mut().and_then(ThreadClock::read);
    let waited = |a: Option<ThreadTimes>, b: Option<ThreadTimes>| {
        a.zip(b)
            .map(|(a, b)| b.wait_ns.saturating_sub(a.wait_ns) as f64 / 1e3)
    };
    let us = |ns: u64| ns as f64 / 1e3;
    let mut slow = Slow {
        at_s: slot.since_s,
        round_trip_us: us(round_trip),
        missed: answer.is_none(),
        driver_late_us: us(late),
        peer_us: answer.map(|a| us(a.command.timestamp_ns.saturating_sub(ts))),
        back_us: answer.map(|a| us(a.arrived_ns.saturating_sub(a.command.timestamp_ns))),
        peer_waited_us: waited(peer0, peer1),
        peer_cpu: peer1.map(|t| t.cpu),
        peer_ran_us: peer0
            .zip(peer1)
            .map(|(a, b)| b.run_ns.saturating_sub(a.run_ns) as f64 / 1e3),
        peer_state: peer1.map(|t| char::from(t.state)),
        driver_waited_us: waited(me0, me1),
        driver_cpu: me1.map(|t| t.cpu),
        steal_percent: 0.0,
        bound_us: us(slow_bound_ns),
        cause: Cause::Wake,
    };
    slow.judge();
    side.slow.push(slow);
    Ok(Some(side.slow.len() - 1))
}

/// The driver loop: off contact until the daemon is enabled (at once when there is no daemon), a
/// settling time in contact, then the measured periods, the sides a fraction of a period apart.
pub(super) fn drive(
    set: &LatencySettings,
    period_ns: u64,
    script: &Script,
    peers: &mut Peers,
    rx: Option<&mpsc::Receiver<anyhow::Result<Control>>>,
) -> anyhow::Result<Gathered> {
    let n = peers.sides.len() as u64;
    let share = period_ns / n;
    let guard = (period_ns / 20).min(50_000);
    let settle = (set.settle_seconds * 1e9) as u64 / period_ns;
    let measured = ((set.seconds * 1e9) as u64 / period_ns).max(1);
    let pids = (peers.pid(0), peers.pid(1));
    let bound = slow_bound_ns(period_ns).min(share - guard);
    let mut me = ThreadClock::open(std::process::id(), procfs::this_thread());
    let mut g = Gathered::new();
    let mut steal = Steal::new();
    let mut enabled = rx.is_none();
    let mut measure_from = if enabled { settle } else { u64::MAX };
    let mut next_rss = 0u64;
    let mut path = BackAndForth::default();
    let t0 = monotonic_ns() + 10_000_000;
    let mut started_ns = 0;
    for k in 0u64.. {
        if let Some(rx) = rx.filter(|_| !enabled) {
            match rx.try_recv() {
                Ok(Ok(Control::Enabled)) => {
                    enabled = true;
                    measure_from = k + settle;
                }
                Ok(Ok(Control::Final(..))) | Err(_) => {}
                Ok(Err(e)) => return Err(e),
            }
            if k > 60 * u64::from(set.rate_hz) {
                bail!("tactiled was not enabled within 60 s");
            }
        }
        if k == measure_from {
            g.begin(pids);
            started_ns = monotonic_ns();
        }
        if k >= measure_from.saturating_add(measured) {
            break;
        }
        let measuring = k >= measure_from;
        // Off contact until the daemon has calibrated and taken the target; then in contact,
        // back and forth along the path.
        let frame = if enabled {
            &script.on[path.next(script.on.len())]
        } else {
            &script.off[(k as usize) % script.off.len()]
        };
        for i in 0..peers.sides.len() {
            let at_ns = t0 + k * period_ns + i as u64 * share;
            let slot = Slot {
                at_ns,
                window_ns: share - guard,
                spin_ns: DRIVER_SPIN_NS.min(share / 8),
                measuring,
                since_s: at_ns.saturating_sub(started_ns) as f64 * 1e-9,
            };
            let side = &mut peers.sides[i];
            if let Some(j) = exchange(side, &mut me, frame, &slot, &mut g, bound)? {
                steal.pending.push((i, j));
            }
        }
        steal.tick(&mut peers.sides, false);
        if measuring && monotonic_ns() >= next_rss && pids.0 > 0 {
            let now = monotonic_ns();
            next_rss = now + 1_000_000_000;
            if let Some(b) = procfs::rss_bytes(pids.0) {
                g.rss.push(((now - g.cpu0.2) as f64 * 1e-9, b as f64 / 1e6));
            }
        }
        if k.is_multiple_of(128) {
            peers.check()?;
        }
    }
    steal.tick(&mut peers.sides, true);
    g.end_ns = monotonic_ns();
    Ok(g)
}

/// The control thread's final report: the daemon's deadline misses, cycles and compute times.
pub(super) fn final_status(
    rx: &mpsc::Receiver<anyhow::Result<Control>>,
) -> anyhow::Result<(u64, u64, Box<Histogram<u64>>)> {
    loop {
        match rx.recv_timeout(Duration::from_secs(5)) {
            Ok(Ok(Control::Final(m, n, c))) => return Ok((m, n, c)),
            Ok(Ok(Control::Enabled)) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => bail!("the control thread did not report the daemon's final status"),
        }
    }
}

/// The process settings of the driver, the instrument: timer slack and SCHED_FIFO below the
/// peers' 80, so that it cannot starve them, reset on fork: the peers of the next run, started
/// from this thread, must not inherit it (a busy-polling echo at SCHED_FIFO is throttled by the
/// kernel, 50 ms of every second, and a peer run `--no-fifo` would not be).
pub(super) fn driver_settings(set: &LatencySettings) {
    let _ = precise_timers();
    if set.fifo {
        let param = libc::sched_param { sched_priority: 70 };
        // SAFETY: a valid sched_param; pid 0 is the calling thread.
        let rc = unsafe {
            libc::sched_setscheduler(0, libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK, &param)
        };
        if rc != 0 {
            let _ = system::sched_fifo(70);
        }
    }
}
