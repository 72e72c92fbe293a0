//! Wake-up jitter (issue 7, item 3): the period error of the simulator's real-time clock and of
//! the daemon's timed wake-up, with and without a CPU load on the other core, with and without
//! SCHED_FIFO where the system allows it.
//!
//! Both run in this process on the code the processes run: the simulator's clock is
//! [`tactile_hil_sim::serve::run`] itself in real time (it keeps its own HDR histogram of how late
//! each tactile tick woke); the daemon's wake-up is its mechanism, `clock_nanosleep` to an absolute
//! deadline with 1 ns timer slack ([`tactile_ipc::clock`]), at the tactile period, measured the
//! same way. The measured thread is pinned to the last CPU; the load, when on, is a thread
//! spinning on the first CPU.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use serde::Serialize;
use tactile_config::{SimConfig, SimMode};
use tactile_daemon::system;
use tactile_hil_sim::serve::{self, Limits};
use tactile_ipc::ServiceNames;
use tactile_ipc::clock::{monotonic_ns, precise_timers, sleep_until_ns};

use crate::stats::{self, median};

/// Whose wake-ups.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Source {
    /// `tactile-sim`'s real-time clock (its tactile ticks).
    SimulatorClock,
    /// `tactiled`'s timed wake-up before a sample is due.
    DaemonWakeUp,
}

/// One condition's runs.
#[derive(Debug, Clone, Serialize)]
pub struct Condition {
    /// Whose wake-ups.
    pub source: Source,
    /// A thread spinning on the other CPU.
    pub load: bool,
    /// SCHED_FIFO (priority 80, as the daemon's default).
    pub fifo: bool,
    /// Each run's period error: p50, p99, max (µs).
    pub runs: Vec<[f64; 3]>,
    /// The per-figure median over the runs (µs).
    pub median: [f64; 3],
    /// Wake-ups per run.
    pub wake_ups: u64,
}

/// The whole measurement.
#[derive(Debug, Clone, Serialize)]
pub struct JitterResult {
    /// Seconds per run.
    pub seconds: f64,
    /// Every condition measured.
    pub conditions: Vec<Condition>,
    /// Why SCHED_FIFO conditions are missing, if they are.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fifo_refused: Option<String>,
    /// Why the measured thread is not pinned, if it is not.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pinning_refused: Option<String>,
}

pub(crate) fn cpus() -> u16 {
    std::thread::available_parallelism().map_or(1, |n| n.get().min(1024) as u16)
}

/// Measure every condition, `runs` runs of `seconds` each.
pub fn run(
    seconds: f64,
    runs: u32,
    mut progress: impl FnMut(&str),
) -> anyhow::Result<JitterResult> {
    // Whether this system grants SCHED_FIFO at all: try on a throw-away thread.
    let fifo_refused = std::thread::spawn(|| system::sched_fifo(80).err())
        .join()
        .map_err(|_| anyhow::anyhow!("the SCHED_FIFO probe thread panicked"))?;
    let last = cpus().saturating_sub(1);
    let pinning_refused = std::thread::spawn(move || system::pin_to_cpu(last).err())
        .join()
        .map_err(|_| anyhow::anyhow!("the pinning probe thread panicked"))?;
    let mut conditions = Vec::new();
    for source in [Source::SimulatorClock, Source::DaemonWakeUp] {
        for fifo in [false, true] {
            if fifo && fifo_refused.is_some() {
                continue;
            }
            for load in [false, true] {
                progress(&format!(
                    "jitter: {source:?}, {}, {}",
                    if load {
                        "load on the other CPU"
                    } else {
                        "idle"
                    },
                    if fifo {
                        "SCHED_FIFO"
                    } else {
                        "normal scheduling"
                    }
                ));
                let mut per_run = Vec::new();
                let mut wake_ups = 0;
                for _ in 0..runs {
                    let (fig, n) = one(source, load, fifo, seconds, last)?;
                    per_run.push(fig);
                    wake_ups = n;
                }
                let med = |i: usize| median(per_run.iter().map(|r| r[i]));
                conditions.push(Condition {
                    source,
                    load,
                    fifo,
                    median: [med(0), med(1), med(2)],
                    runs: per_run,
                    wake_ups,
                });
            }
        }
    }
    Ok(JitterResult {
        seconds,
        conditions,
        fifo_refused: fifo_refused.map(|e| e.to_string()),
        pinning_refused: pinning_refused.map(|e| e.to_string()),
    })
}

/// One run: (p50, p99, max) in µs and the number of wake-ups.
fn one(
    source: Source,
    load: bool,
    fifo: bool,
    seconds: f64,
    cpu: u16,
) -> anyhow::Result<([f64; 3], u64)> {
    let stop = Arc::new(AtomicBool::new(false));
    let spinner = (load && cpus() > 1).then(|| {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let _ = system::pin_to_cpu(0);
            let mut x = 1u64;
            while !stop.load(Ordering::Relaxed) {
                for _ in 0..10_000 {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                }
                std::hint::black_box(x);
            }
        })
    });
    let measured = std::thread::spawn(move || -> anyhow::Result<([f64; 3], u64)> {
        let _ = system::pin_to_cpu(cpu);
        if fifo {
            system::sched_fifo(80).map_err(anyhow::Error::msg)?;
        }
        match source {
            Source::SimulatorClock => simulator_clock(seconds),
            Source::DaemonWakeUp => daemon_wake_up(seconds),
        }
    });
    let result = measured
        .join()
        .map_err(|_| anyhow::anyhow!("the measured thread panicked"));
    stop.store(true, Ordering::Relaxed);
    if let Some(s) = spinner {
        let _ = s.join();
    }
    result?
}

fn simulator_clock(seconds: f64) -> anyhow::Result<([f64; 3], u64)> {
    let mut cfg = SimConfig::default();
    cfg.ipc.prefix = ServiceNames::unique("bench/jitter")?.prefix().to_owned();
    cfg.sim.mode = SimMode::Realtime;
    let stop = Arc::new(AtomicBool::new(false));
    let report = serve::run(
        &cfg,
        &stop,
        Limits {
            max_samples: None,
            max_seconds: Some(seconds),
        },
        &serve::DemoPlan::default(),
    )
    .context("the simulator in real time")?;
    let us = |ns: u64| ns as f64 / 1e3;
    Ok((
        [
            us(report.jitter_ns[0]),
            us(report.jitter_ns[1]),
            us(report.jitter_ns[2]),
        ],
        report.samples,
    ))
}

fn daemon_wake_up(seconds: f64) -> anyhow::Result<([f64; 3], u64)> {
    let _ = precise_timers();
    let period = 1_000_000_000 / u64::from(tactile_ipc::TACTILE_RATE_HZ);
    let n = ((seconds * 1e9) as u64 / period).max(1);
    let mut h = stats::histogram();
    let t0 = monotonic_ns() + period;
    for k in 0..n {
        let deadline = t0 + k * period;
        sleep_until_ns(deadline);
        stats::record(&mut h, monotonic_ns().saturating_sub(deadline));
    }
    let us = |ns: u64| ns as f64 / 1e3;
    Ok((
        [
            us(h.value_at_quantile(0.5)),
            us(h.value_at_quantile(0.99)),
            us(h.max()),
        ],
        n,
    ))
}
