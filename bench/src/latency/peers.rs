//! The two sides of a run (the daemon and the bare echo) and what the driver gathers of each:
//! the answers' times, the stolen and back-and-forth intervals.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use hdrhistogram::Histogram;
use tactile_daemon::rt::WaitMode;
use tactile_hil_sim::supervise::ChildGuard;
use tactile_ipc::ServiceNames;
use tactile_ipc::clock::monotonic_ns;

use super::{LatencySettings, SIDES, SideRun, Slow, daemon_config, wake_lead_us};
use crate::driver::Driver;
use crate::procfs::{self, ThreadClock};
use crate::stats::{self, Percentiles};

/// The peer behind a side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Peer {
    /// `tactiled`, with the benchmark's wait mode.
    Daemon,
    /// The bare echo waiting in this mode.
    Echo(WaitMode),
}

/// One side of a run: the driver's ports to its peer and what it measured.
pub(super) struct Side {
    /// Index into [`SIDES`].
    pub(super) index: usize,
    pub(super) driver: Driver,
    /// The driver blocks on the twist's event for this side's answers (the event floor).
    pub(super) block: bool,
    /// The peer's process (taken to stop it).
    pub(super) peer: Option<ChildGuard>,
    /// The peer's serving thread's scheduler statistics, once found.
    pub(super) clock: Option<ThreadClock>,
    pub(super) round_trip: Histogram<u64>,
    pub(super) to_publish: Histogram<u64>,
    pub(super) driver_publish: Histogram<u64>,
    pub(super) driver_notify: Histogram<u64>,
    pub(super) misses: u64,
    pub(super) slow: Vec<Slow>,
}

impl Side {
    pub(super) fn start(
        index: usize,
        peer: Peer,
        set: &LatencySettings,
        lead_us: u32,
        dir: &Path,
    ) -> anyhow::Result<(Self, ServiceNames)> {
        let names = ServiceNames::unique(&format!("bench/{}", SIDES[index].replace(' ', "-")))?;
        let driver = Driver::open(&names)?;
        let child = match peer {
            Peer::Daemon => {
                let tactiled = set.bin_dir.join("tactiled");
                if !tactiled.is_file() {
                    bail!(
                        "{} not found; build it first: cargo build --release -p tactile-daemon",
                        tactiled.display()
                    );
                }
                let mut cmd = Command::new(&tactiled);
                let config = daemon_config(dir, names.prefix(), set, lead_us)?;
                cmd.arg("--config").arg(config);
                ChildGuard::start("tactiled", cmd)?
            }
            Peer::Echo(wait) => {
                let mut cmd = Command::new(std::env::current_exe().context("this binary's path")?);
                cmd.args(["echo", "--prefix", names.prefix()])
                    .args(["--rate", &set.rate_hz.to_string()])
                    .args(["--wait", wait.as_str()])
                    .args(["--wake-lead-us", &lead_us.to_string()]);
                // Not the busy poll: SCHED_FIFO spinning a whole core is throttled by the
                // kernel (sched_rt_runtime_us: 50 ms of every second), which stalls it.
                if set.fifo && wait != WaitMode::Spin {
                    cmd.arg("--fifo");
                }
                ChildGuard::start("tactile-bench echo", cmd)?
            }
        };
        let side = Self {
            index,
            driver,
            block: peer == Peer::Echo(WaitMode::Event),
            peer: Some(child),
            clock: None,
            round_trip: stats::histogram(),
            to_publish: stats::histogram(),
            driver_publish: stats::histogram(),
            driver_notify: stats::histogram(),
            misses: 0,
            slow: Vec::new(),
        };
        Ok((side, names))
    }

    /// The peer's serving thread: the daemon's loop (`tactiled-rt`), the echo's main thread.
    pub(super) fn find_clock(&mut self) {
        let Some(pid) = self.pid() else { return };
        let tid = if self.index == 0 {
            procfs::thread_named(pid, "tactiled-rt")
        } else {
            Some(pid)
        };
        self.clock = tid.and_then(|tid| ThreadClock::open(pid, tid));
    }

    pub(super) fn pid(&self) -> Option<u32> {
        self.peer.as_ref().and_then(ChildGuard::pid)
    }

    pub(super) fn check(&mut self) -> anyhow::Result<()> {
        self.peer.as_mut().map_or(Ok(()), ChildGuard::check)
    }

    pub(super) fn run(&self) -> SideRun {
        SideRun {
            round_trip: Percentiles::of(&self.round_trip),
            to_publish: Percentiles::of(&self.to_publish),
            driver_publish: Percentiles::of(&self.driver_publish),
            driver_notify: Percentiles::of(&self.driver_notify),
            misses: self.misses,
            slow: self.slow.clone(),
        }
    }
}

/// The peers of a run, started, with their services connected to the driver's.
pub(super) struct Peers {
    /// The daemon's names, when it is one of the peers.
    pub(super) servo_names: Option<ServiceNames>,
    pub(super) sides: Vec<Side>,
}

impl Peers {
    pub(super) fn start(
        set: &LatencySettings,
        period_ns: u64,
        dir: &Path,
        peers: &[(usize, Peer)],
    ) -> anyhow::Result<Self> {
        let lead_us = set.wake_lead_us.unwrap_or_else(|| wake_lead_us(period_ns));
        let mut sides = Vec::new();
        let mut servo_names = None;
        for &(index, peer) in peers {
            let (side, names) = Side::start(index, peer, set, lead_us, dir)?;
            if peer == Peer::Daemon {
                servo_names = Some(names);
            }
            sides.push(side);
        }
        let start = Instant::now();
        while !sides.iter().all(|s| s.driver.peer_connected()) {
            for s in &mut sides {
                s.check()?;
            }
            if start.elapsed() > Duration::from_secs(20) {
                bail!("a peer did not open its services within 20 s");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        for s in &mut sides {
            s.driver.update_connections();
            s.find_clock();
        }
        Ok(Self { servo_names, sides })
    }

    /// Every peer still running, and the driver's view of their connections current.
    pub(super) fn check(&mut self) -> anyhow::Result<()> {
        for s in &mut self.sides {
            s.driver.update_connections();
            s.check()?;
        }
        Ok(())
    }

    pub(super) fn pid(&self, index: usize) -> u32 {
        self.sides
            .iter()
            .find(|s| s.index == index)
            .and_then(Side::pid)
            .unwrap_or(0)
    }
}

/// Back and forth along the in-contact path: the index of the next frame.
#[derive(Default)]
pub(super) struct BackAndForth {
    pub(super) index: usize,
    pub(super) forward: bool,
}

impl BackAndForth {
    pub(super) fn next(&mut self, len: usize) -> usize {
        let at = self.index;
        if at + 1 >= len {
            self.forward = false;
        } else if at == 0 {
            self.forward = true;
        }
        self.index = if self.forward {
            at + 1
        } else {
            at.saturating_sub(1)
        };
        at
    }
}

/// The machine's steal, in windows of 100 ms or more (`/proc/stat` counts in 10 ms ticks): the
/// share of the window's CPU time the hypervisor took, for the slow answers that fell in it.
pub(super) struct Steal {
    pub(super) last: (f64, f64),
    pub(super) at_ns: u64,
    /// Slow answers (side, index) waiting for the window they fell in to close.
    pub(super) pending: Vec<(usize, usize)>,
}

impl Steal {
    const WINDOW_NS: u64 = 100_000_000;

    pub(super) fn new() -> Self {
        Self {
            last: procfs::machine_cpu_seconds().unwrap_or((0.0, 0.0)),
            at_ns: monotonic_ns(),
            pending: Vec::new(),
        }
    }

    /// Close the window if it is 100 ms old (or `end`), and fill in the steal of the slow answers
    /// in it.
    pub(super) fn tick(&mut self, sides: &mut [Side], end: bool) {
        let now = monotonic_ns();
        if !end && now < self.at_ns + Self::WINDOW_NS {
            return;
        }
        let (s, a) = procfs::machine_cpu_seconds().unwrap_or(self.last);
        let all = a - self.last.1;
        let percent = if all > 0.0 {
            100.0 * (s - self.last.0) / all
        } else {
            0.0
        };
        self.last = (s, a);
        self.at_ns = now;
        for (side, i) in self.pending.drain(..) {
            if let Some(slow) = sides.get_mut(side).and_then(|s| s.slow.get_mut(i)) {
                slow.steal_percent = percent;
                slow.judge();
            }
        }
    }
}

/// What the driver loop gathers while measuring, beside each side's histograms.
pub(super) struct Gathered {
    /// The daemon's answers by servo state code.
    pub(super) states: [u64; 5],
    pub(super) driver_late: Histogram<u64>,
    pub(super) rss: Vec<(f64, f64)>,
    /// The daemon's and the echo's CPU seconds, and the monotonic time, when measuring began.
    pub(super) cpu0: (f64, f64, u64),
    /// The machine's steal and total CPU seconds when measuring began.
    pub(super) steal0: (f64, f64),
    /// The end of measuring (monotonic ns).
    pub(super) end_ns: u64,
}

impl Gathered {
    pub(super) fn new() -> Self {
        Self {
            states: [0; 5],
            driver_late: stats::histogram(),
            rss: Vec::new(),
            cpu0: (0.0, 0.0, 0),
            steal0: (0.0, 0.0),
            end_ns: 0,
        }
    }

    pub(super) fn begin(&mut self, pids: (u32, u32)) {
        self.steal0 = procfs::machine_cpu_seconds().unwrap_or((f64::NAN, f64::NAN));
        self.cpu0 = (
            procfs::cpu_seconds(pids.0).unwrap_or(f64::NAN),
            procfs::cpu_seconds(pids.1).unwrap_or(f64::NAN),
            monotonic_ns(),
        );
    }

    /// The daemon's and the echo's CPU (% of one core) and the steal (%) since [`Self::begin`].
    pub(super) fn cpu_percent(&self, pids: (u32, u32)) -> (f64, f64, f64) {
        let wall = (self.end_ns - self.cpu0.2) as f64 * 1e-9;
        let cpu = |pid, before: f64| {
            100.0 * (procfs::cpu_seconds(pid).unwrap_or(f64::NAN) - before) / wall
        };
        let steal = procfs::machine_cpu_seconds().map_or(f64::NAN, |(s, a)| {
            100.0 * (s - self.steal0.0) / (a - self.steal0.1)
        });
        (cpu(pids.0, self.cpu0.0), cpu(pids.1, self.cpu0.1), steal)
    }
}
