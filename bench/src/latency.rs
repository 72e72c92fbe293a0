//! Sample to command across processes (issue 7, item 2), the transport's floor beside it in the
//! same run, and the daemon's footprint over that run (item 4: RSS, CPU).
//!
//! Per run: fresh `tactiled` (the release binary next to this one, the shipped model, a target
//! set and servoing enabled) and a fresh bare echo ([`crate::echo`]), each under its own service
//! prefix, both fed by one driver thread here. Every period the driver publishes a robot state
//! and a tactile sample to the daemon, and half a period later the same to the echo, so the two
//! round trips never overlap and see the same machine; it times each answer as it arrives.
//! Readings are the simulator's ([`crate::script`]): off contact while the daemon calibrates,
//! then in contact on a closed path around the target, after a settling time, measured.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use hdrhistogram::Histogram;
use serde::Serialize;
use tactile_client::{Client, StatusReader};
use tactile_daemon::rt::WaitMode;
use tactile_daemon::system;
use tactile_hil_sim::supervise::ChildGuard;
use tactile_ipc::clock::{monotonic_ns, precise_timers, sleep_until_ns};
use tactile_ipc::{ControlKind, ServiceNames, ServoStateCode};

use crate::driver::Driver;
use crate::procfs::{self, ThreadClock, ThreadTimes};
use crate::script::Script;
use crate::stats::median;
use crate::stats::{self, Percentiles, Ratios};

/// How to run the latency benchmark.
#[derive(Debug, Clone)]
pub struct LatencySettings {
    /// Tactile rate (Hz).
    pub rate_hz: u32,
    /// Measured time per run (s).
    pub seconds: f64,
    /// Runs, each with fresh processes.
    pub runs: u32,
    /// Where `tactiled` is.
    pub bin_dir: PathBuf,
    /// The model `tactiled` loads.
    pub model: PathBuf,
    /// SCHED_FIFO for the daemon, the echo and the driver (if the system allows).
    pub fifo: bool,
    /// Settling time in contact before measuring (s).
    pub settle_seconds: f64,
    /// The daemon's and its echo's wait mode (`realtime.wait`).
    pub wait: WaitMode,
    /// Their wake lead (µs); none: [`wake_lead_us`] of the period.
    pub wake_lead_us: Option<u32>,
    /// Measure the plain event wait's and the busy poll's floors too (interleaved: the event
    /// floor as a third side of each run, the busy floor in a run of its own right after, since
    /// it keeps a core busy).
    pub floors: bool,
    /// The daemon's flight recorder on (continuous, into the run's directory); each run's
    /// recording is then checked (complete, replays bit for bit).
    pub recorder: bool,
}

/// What a run's flight recording held, checked after the daemon stopped.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingCheck {
    /// Files written.
    pub files: usize,
    /// Bytes in them.
    pub bytes: u64,
    /// Cycle records.
    pub cycles: u64,
    /// The daemon's cycle count in its last status read while measuring ended (the file has
    /// more: the daemon ran on until it was stopped).
    pub daemon_cycles_seen: u64,
    /// Records the recorder dropped (its `dropped` events).
    pub dropped: u64,
    /// Files cut short or damaged.
    pub damaged: usize,
    /// Every file replayed bit for bit (`tactiled --replay`'s check, in process).
    pub replay_identical: bool,
}

/// One side of a run: the daemon or one of the floors.
#[derive(Debug, Clone, Serialize)]
pub struct SideRun {
    /// Sample published to command received by the driver.
    pub round_trip: Percentiles,
    /// Sample published to command published by the peer (the peer's own stamp).
    pub to_publish: Percentiles,
    /// Sample published to the driver done publishing it (its send and the event's notify):
    /// until then it cannot see an answer, however early the peer gives one.
    pub driver_publish: Percentiles,
    /// The driver's notify of the sample's event alone (a system call per listener).
    pub driver_notify: Percentiles,
    /// Samples with no answer within the side's share of the period after they were published
    /// (the next side's sample is due then). Each is in `round_trip` at that bound, so
    /// percentiles above `1 - misses / count` are lower bounds.
    pub misses: u64,
    /// Answers slower than [`slow_bound_ns`] and misses, each with what the machine did around
    /// it and whose fault it was.
    pub slow: Vec<Slow>,
}

/// Whose fault a slow answer was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Cause {
    /// The benchmark's driver: it published late (the peer's schedule broke) or was slow to see
    /// an answer that was already out.
    Driver,
    /// The machine: the peer was ready to run but waited for a CPU (another task, or the
    /// hypervisor's steal).
    Machine,
    /// The wake design: the peer had a CPU when it wanted one, but was not awake when the sample
    /// came (a timer that fired late, a sleep past the sample).
    Wake,
}

/// One slow answer (or miss), with the evidence for its cause.
#[derive(Debug, Clone, Serialize)]
pub struct Slow {
    /// Since measuring began (s).
    pub at_s: f64,
    /// Sample published to answer received (µs); for a miss, the bound it reached.
    pub round_trip_us: f64,
    /// No answer within the slot.
    pub missed: bool,
    /// How late the driver published after its slot (µs).
    pub driver_late_us: f64,
    /// Sample published to the peer's answer published, by the peer's stamp (µs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peer_us: Option<f64>,
    /// The peer's answer published to the driver seeing it (µs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub back_us: Option<f64>,
    /// Time the peer's serving thread was runnable but not running over the exchange (µs;
    /// its scheduler statistics).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peer_waited_us: Option<f64>,
    /// The CPU the peer last ran on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peer_cpu: Option<u32>,
    /// CPU time the peer's thread ran over the exchange (µs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peer_ran_us: Option<f64>,
    /// The peer thread's state when the answer came or the slot ended (`R` running or
    /// runnable, `S` sleeping).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peer_state: Option<char>,
    /// The same for the driver's thread.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub driver_waited_us: Option<f64>,
    /// The CPU the driver last ran on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub driver_cpu: Option<u32>,
    /// The machine's steal over the 100 ms or more around the exchange (% of all CPUs' time;
    /// `/proc/stat` counts in 10 ms ticks, so a finer window says nothing).
    pub steal_percent: f64,
    /// What counted as slow (µs).
    pub bound_us: f64,
    /// The verdict.
    pub cause: Cause,
}

impl Cause {
    /// The cause's name, as in the JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Driver => "driver",
            Self::Machine => "machine",
            Self::Wake => "wake",
        }
    }
}

impl Slow {
    /// Whose fault: the driver's when the answer was out and it did not see it for most of the
    /// round trip, or when it published later than half the bound; the machine's when the peer
    /// waited for a CPU for most of its part, or is still runnable at the end having run for less
    /// than half of it (a wait the scheduler has not yet accounted), or the hypervisor stole over
    /// a tenth of the time; else the wake design's (the peer slept through the sample).
    fn judge(&mut self) {
        let bound_us = self.bound_us;
        let part = self.peer_us.unwrap_or(self.round_trip_us);
        let starved =
            self.peer_state == Some('R') && self.peer_ran_us.is_some_and(|r| r < part / 2.0);
        self.cause = if self.back_us.is_some_and(|b| b > self.round_trip_us / 2.0)
            || self.driver_late_us > bound_us / 2.0
        {
            Cause::Driver
        } else if self.peer_waited_us.is_some_and(|w| w > part / 2.0)
            || starved
            || self.steal_percent > 10.0
        {
            Cause::Machine
        } else {
            Cause::Wake
        };
    }
}

/// What counts as slow at a period: a quarter of it, at most 500 µs (a plain event wait's p99.9
/// on this machine when it is quiet; docs/BENCHMARKS.md).
pub fn slow_bound_ns(period_ns: u64) -> u64 {
    (period_ns / 4).min(500_000)
}

/// One run: the daemon and its echo (same wait), the event floor with them when floors are
/// measured, and the busy floor's run right after.
#[derive(Debug, Clone, Serialize)]
pub struct Run {
    /// `tactiled`.
    pub servo: SideRun,
    /// The bare echo, waiting as the daemon does.
    pub floor: SideRun,
    /// The bare echo blocking on the event, the driver blocking too.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub event_floor: Option<SideRun>,
    /// The bare echo busy-polling, the driver polling, in a run of its own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub busy_floor: Option<SideRun>,
    /// Servo / floor of the round trip at each percentile.
    pub ratio: Ratios,
    /// Servo / the best of the floors at each percentile (the floor itself when floors are not
    /// measured).
    pub ratio_best: Ratios,
    /// The daemon's states in its answers while measured (name: count).
    pub servo_states: BTreeMap<String, u64>,
    /// The daemon's own deadline-miss count over the whole run (its status).
    pub daemon_deadline_misses: u64,
    /// The servo step's compute time inside the daemon while servoing, from its status
    /// (`compute_ns`, every cycle): cold caches after 10 ms asleep, unlike the hot loop of
    /// `tactile-bench step`.
    pub daemon_compute: Percentiles,
    /// How late the driver published after its slot (its own wake-up; not in the round trips,
    /// but it moves the sample against the peer's schedule).
    pub driver_late: Percentiles,
    /// The daemon's resident memory, once a second while measured: (s since start, MB).
    pub daemon_rss_mb: Vec<(f64, f64)>,
    /// The daemon's CPU use while measured (% of one core, all its threads).
    pub daemon_cpu_percent: f64,
    /// The echo's CPU use while measured (% of one core).
    pub floor_cpu_percent: f64,
    /// CPU time the hypervisor took from this VM while measured (% of all CPUs' time).
    pub steal_percent: f64,
    /// The flight recording of the run, when the recorder was on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<RecordingCheck>,
    /// The round trips (ns): daemon, echo, event floor, busy floor (empty when not measured).
    /// Not serialised (the HDR log has them).
    #[serde(skip)]
    pub histograms: [Histogram<u64>; 4],
}

/// All runs at one rate.
#[derive(Debug, Clone, Serialize)]
pub struct LatencyResult {
    /// Tactile rate (Hz).
    pub rate_hz: u32,
    /// Measured seconds per run.
    pub seconds: f64,
    /// The daemon's and its echo's wait mode.
    pub wait: &'static str,
    /// Their wake lead (µs; 0: the event alone).
    pub wake_lead_us: u32,
    /// What counts as slow (µs): [`slow_bound_ns`].
    pub slow_bound_us: f64,
    /// Each run.
    pub runs: Vec<Run>,
    /// Per-percentile median over the runs, daemon round trip.
    pub servo_median: Percentiles,
    /// Same, echo.
    pub floor_median: Percentiles,
    /// Same, event floor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub event_floor_median: Option<Percentiles>,
    /// Same, busy floor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub busy_floor_median: Option<Percentiles>,
    /// The best floor at each percentile (of the medians above).
    pub best_floor_median: Percentiles,
    /// The ratio of the daemon's and the echo's medians.
    pub ratio_median: Ratios,
    /// The ratio of the daemon's median and the best floor's, at each percentile.
    pub ratio_best_median: Ratios,
    /// Every run's round trips together, daemon.
    pub servo_all: Percentiles,
    /// Same, echo.
    pub floor_all: Percentiles,
    /// Misses over all runs: daemon, echo, event floor, busy floor.
    pub misses: [u64; 4],
    /// Slow answers over all runs by side and cause.
    pub causes: BTreeMap<String, BTreeMap<Cause, u64>>,
    /// Largest RSS seen over all runs (MB).
    pub daemon_rss_max_mb: f64,
    /// Median CPU use over the runs (% of one core).
    pub daemon_cpu_percent: f64,
    /// Whether the daemon's flight recorder was on.
    pub recorder: bool,
    /// Every run's histograms merged (ns): daemon, echo, event floor, busy floor. Not serialised.
    #[serde(skip)]
    pub histograms: [Histogram<u64>; 4],
}

/// The names of the sides, in the order of [`Run::histograms`] and [`LatencyResult::misses`].
pub const SIDES: [&str; 4] = ["tactiled", "floor", "event floor", "busy floor"];

impl Run {
    /// The sides measured, in the order of [`SIDES`].
    pub fn sides(&self) -> [Option<&SideRun>; 4] {
        [
            Some(&self.servo),
            Some(&self.floor),
            self.event_floor.as_ref(),
            self.busy_floor.as_ref(),
        ]
    }
}

/// The driver's script at `set`'s rate: twice the daemon's calibration (100 samples) off
/// contact; one lap in contact per 4 s.
fn script(set: &LatencySettings) -> anyhow::Result<Script> {
    let per_period = set.rate_hz as usize;
    Script::new(200, (4 * per_period).max(100))
}

/// Run the benchmark `set.runs` times.
pub fn run(set: &LatencySettings, mut progress: impl FnMut(&str)) -> anyhow::Result<LatencyResult> {
    let period_ns = 1_000_000_000 / u64::from(set.rate_hz);
    let script = script(set)?;
    let mut runs = Vec::new();
    for i in 0..set.runs {
        progress(&format!(
            "latency {} Hz: run {}/{} ({:.0} s measured)",
            set.rate_hz,
            i + 1,
            set.runs,
            set.seconds
        ));
        runs.push(run_once(set, period_ns, &script)?);
    }
    summarise(set, runs)
}

/// The recorder's cost: `set.runs` pairs of runs, recorder off then on, each with fresh
/// processes, interleaved so that both see the same machine; (off, on).
pub fn run_recorder_pairs(
    set: &LatencySettings,
    mut progress: impl FnMut(&str),
) -> anyhow::Result<(LatencyResult, LatencyResult)> {
    let period_ns = 1_000_000_000 / u64::from(set.rate_hz);
    let script = script(set)?;
    let off_set = LatencySettings {
        recorder: false,
        ..set.clone()
    };
    let on_set = LatencySettings {
        recorder: true,
        ..set.clone()
    };
    let (mut off, mut on) = (Vec::new(), Vec::new());
    for i in 0..set.runs {
        for (s, runs, name) in [(&off_set, &mut off, "off"), (&on_set, &mut on, "on")] {
            progress(&format!(
                "recorder {name}, {} Hz: pair {}/{} ({:.0} s measured)",
                set.rate_hz,
                i + 1,
                set.runs,
                set.seconds
            ));
            runs.push(run_once(s, period_ns, &script)?);
        }
    }
    Ok((summarise(&off_set, off)?, summarise(&on_set, on)?))
}

fn summarise(set: &LatencySettings, runs: Vec<Run>) -> anyhow::Result<LatencyResult> {
    let period_ns = 1_000_000_000 / u64::from(set.rate_hz);
    let mut all = std::array::from_fn(|_| stats::histogram());
    let mut misses = [0u64; 4];
    let mut causes: BTreeMap<String, BTreeMap<Cause, u64>> = BTreeMap::new();
    for run in &runs {
        for (a, h) in all.iter_mut().zip(&run.histograms) {
            a.add(h)
                .map_err(|e| anyhow::anyhow!("merging histograms: {e:?}"))?;
        }
        for (i, side) in run.sides().into_iter().enumerate() {
            let Some(side) = side else { continue };
            misses[i] += side.misses;
            let by = causes.entry(SIDES[i].to_owned()).or_default();
            for slow in &side.slow {
                *by.entry(slow.cause).or_insert(0) += 1;
            }
        }
    }
    let median_of = |f: fn(&Run) -> Option<&SideRun>| {
        let per: Vec<Percentiles> = runs.iter().filter_map(f).map(|s| s.round_trip).collect();
        (!per.is_empty()).then(|| Percentiles::median_of(&per))
    };
    let nan = Percentiles::of(&stats::histogram());
    let servo_median = median_of(|r| Some(&r.servo)).unwrap_or(nan);
    let floor_median = median_of(|r| Some(&r.floor)).unwrap_or(nan);
    let event_floor_median = median_of(|r| r.event_floor.as_ref());
    let busy_floor_median = median_of(|r| r.busy_floor.as_ref());
    let mut floors = vec![floor_median];
    floors.extend(event_floor_median);
    floors.extend(busy_floor_median);
    let best_floor_median = Percentiles::best_of(&floors);
    Ok(LatencyResult {
        rate_hz: set.rate_hz,
        seconds: set.seconds,
        wait: set.wait.as_str(),
        wake_lead_us: set.wake_lead_us.unwrap_or_else(|| wake_lead_us(period_ns)),
        slow_bound_us: slow_bound_ns(period_ns) as f64 / 1e3,
        ratio_median: servo_median.ratio(&floor_median),
        ratio_best_median: servo_median.ratio(&best_floor_median),
        servo_median,
        floor_median,
        event_floor_median,
        busy_floor_median,
        best_floor_median,
        servo_all: Percentiles::of(&all[0]),
        floor_all: Percentiles::of(&all[1]),
        misses,
        causes,
        daemon_rss_max_mb: runs
            .iter()
            .flat_map(|r| r.daemon_rss_mb.iter().map(|(_, m)| *m))
            .fold(f64::NAN, f64::max),
        daemon_cpu_percent: median(runs.iter().map(|r| r.daemon_cpu_percent)),
        recorder: set.recorder,
        runs,
        histograms: all,
    })
}

/// Check the flight recording of a run in `dir`, after the daemon stopped.
fn check_recording(dir: &Path, daemon_cycles_seen: u64) -> anyhow::Result<RecordingCheck> {
    let files = crate::soak::recordings(dir)?;
    let mut check = RecordingCheck {
        files: files.len(),
        bytes: 0,
        cycles: 0,
        daemon_cycles_seen,
        dropped: 0,
        damaged: 0,
        replay_identical: !files.is_empty(),
    };
    for f in &files {
        check.bytes += std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
        let rec = tactile_recording::Recording::read(f)?;
        check.damaged += usize::from(rec.damage.is_some());
        for r in &rec.records {
            match r {
                tactile_recording::Record::Cycle(_) => check.cycles += 1,
                tactile_recording::Record::Event(e)
                    if e.event == tactile_recording::FlightEventKind::Dropped =>
                {
                    check.dropped += e.count.unwrap_or(0);
                }
                _ => {}
            }
        }
        let (report, _) = tactile_daemon::replay::replay_recording(&rec, None)
            .map_err(|e| anyhow::anyhow!("replaying {}: {e}", f.display()))?;
        check.replay_identical &= report.identical() && report.skipped == 0;
    }
    Ok(check)
}

/// The wake lead the daemon and its echo use: the daemon's default (`realtime.wake_lead_us`), or
/// a seventh of the period when that is shorter, so the polling windows (twice the lead) of
/// sides a third of a period apart never overlap.
pub fn wake_lead_us(period_ns: u64) -> u32 {
    let default = tactile_config::DaemonConfig::default()
        .realtime
        .wake_lead_us;
    (period_ns / 7_000).min(u64::from(default)) as u32
}

fn daemon_config(
    dir: &Path,
    prefix: &str,
    set: &LatencySettings,
    lead_us: u32,
) -> anyhow::Result<PathBuf> {
    let mut cfg = tactile_config::DaemonConfig::default();
    cfg.ipc.prefix = prefix.to_owned();
    cfg.model.path = Some(set.model.clone());
    cfg.realtime.rate_hz = set.rate_hz;
    cfg.realtime.wait = set.wait;
    cfg.realtime.wake_lead_us = lead_us;
    cfg.realtime.sched_fifo = set.fifo;
    cfg.logging.level = tactile_config::LogLevel::Warn;
    if set.recorder {
        cfg.recorder.mode = tactile_config::RecorderMode::Continuous;
        cfg.recorder.dir = dir.join("flight");
    }
    let path = dir.join("daemon.toml");
    std::fs::write(&path, tactile_config::to_toml(&cfg))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// What the control thread reports.
enum Control {
    /// Target set and servoing enabled.
    Enabled,
    /// The daemon's status at the end: deadline misses, and the step's compute times (ns) of
    /// every status while servoing.
    Final(u64, u64, Box<Histogram<u64>>),
}

fn control_thread(
    names: ServiceNames,
    target: [f64; tactile_ipc::N_ELECTRODES],
    done: Arc<AtomicBool>,
    tx: mpsc::Sender<anyhow::Result<Control>>,
) {
    let result = (|| -> anyhow::Result<()> {
        let start = Instant::now();
        let status = loop {
            match StatusReader::connect(&names, false) {
                Ok(s) => break s,
                Err(_) if start.elapsed() < Duration::from_secs(20) => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                Err(e) => return Err(e).context("tactiled's status"),
            }
        };
        // Calibrated: the daemon leaves Idle/Calibrating once its offsets are estimated.
        let calibrating = tactile_ipc::ServoReason::Calibrating as u32;
        loop {
            if let Some(s) = status.latest()?
                && s.reason != calibrating
            {
                break;
            }
            if start.elapsed() > Duration::from_secs(30) {
                bail!("tactiled did not finish calibrating within 30 s");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let client =
            Client::connect(&names, Duration::from_secs(5)).context("tactiled's control")?;
        let mut req = client.new_request(ControlKind::SetTargetReading);
        req.reading = target;
        client.request(req).context("setting the target")?;
        client
            .request(client.new_request(ControlKind::Enable))
            .context("enabling")?;
        let _ = tx.send(Ok(Control::Enabled));
        let mut compute = Box::new(stats::histogram());
        let mut misses = 0;
        let mut cycles = 0;
        let servoing = ServoStateCode::Servoing as u32;
        while !done.load(Ordering::Relaxed) {
            status.drain(|s| {
                misses = s.deadline_misses;
                cycles = s.cycles;
                if s.state == servoing && s.compute_ns > 0 {
                    stats::record(&mut compute, s.compute_ns);
                }
            })?;
            std::thread::sleep(Duration::from_millis(2));
        }
        status.drain(|s| {
            misses = s.deadline_misses;
            cycles = s.cycles;
        })?;
        let _ = tx.send(Ok(Control::Final(misses, cycles, compute)));
        Ok(())
    })();
    if let Err(e) = result {
        let _ = tx.send(Err(e));
    }
}

/// The peer behind a side.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Peer {
    /// `tactiled`, with the benchmark's wait mode.
    Daemon,
    /// The bare echo waiting in this mode.
    Echo(WaitMode),
}

/// One side of a run: the driver's ports to its peer and what it measured.
struct Side {
    /// Index into [`SIDES`].
    index: usize,
    driver: Driver,
    /// The driver blocks on the twist's event for this side's answers (the event floor).
    block: bool,
    /// The peer's process (taken to stop it).
    peer: Option<ChildGuard>,
    /// The peer's serving thread's scheduler statistics, once found.
    clock: Option<ThreadClock>,
    round_trip: Histogram<u64>,
    to_publish: Histogram<u64>,
    driver_publish: Histogram<u64>,
    driver_notify: Histogram<u64>,
    misses: u64,
    slow: Vec<Slow>,
}

impl Side {
    fn start(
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
    fn find_clock(&mut self) {
        let Some(pid) = self.pid() else { return };
        let tid = if self.index == 0 {
            procfs::thread_named(pid, "tactiled-rt")
        } else {
            Some(pid)
        };
        self.clock = tid.and_then(|tid| ThreadClock::open(pid, tid));
    }

    fn pid(&self) -> Option<u32> {
        self.peer.as_ref().and_then(ChildGuard::pid)
    }

    fn check(&mut self) -> anyhow::Result<()> {
        self.peer.as_mut().map_or(Ok(()), ChildGuard::check)
    }

    fn run(&self) -> SideRun {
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
struct Peers {
    /// The daemon's names, when it is one of the peers.
    servo_names: Option<ServiceNames>,
    sides: Vec<Side>,
}

impl Peers {
    fn start(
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
    fn check(&mut self) -> anyhow::Result<()> {
        for s in &mut self.sides {
            s.driver.update_connections();
            s.check()?;
        }
        Ok(())
    }

    fn pid(&self, index: usize) -> u32 {
        self.sides
            .iter()
            .find(|s| s.index == index)
            .and_then(Side::pid)
            .unwrap_or(0)
    }
}

/// Back and forth along the in-contact path: the index of the next frame.
#[derive(Default)]
struct BackAndForth {
    index: usize,
    forward: bool,
}

impl BackAndForth {
    fn next(&mut self, len: usize) -> usize {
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
struct Steal {
    last: (f64, f64),
    at_ns: u64,
    /// Slow answers (side, index) waiting for the window they fell in to close.
    pending: Vec<(usize, usize)>,
}

impl Steal {
    const WINDOW_NS: u64 = 100_000_000;

    fn new() -> Self {
        Self {
            last: procfs::machine_cpu_seconds().unwrap_or((0.0, 0.0)),
            at_ns: monotonic_ns(),
            pending: Vec::new(),
        }
    }

    /// Close the window if it is 100 ms old (or `end`), and fill in the steal of the slow answers
    /// in it.
    fn tick(&mut self, sides: &mut [Side], end: bool) {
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
struct Gathered {
    /// The daemon's answers by servo state code.
    states: [u64; 5],
    driver_late: Histogram<u64>,
    rss: Vec<(f64, f64)>,
    /// The daemon's and the echo's CPU seconds, and the monotonic time, when measuring began.
    cpu0: (f64, f64, u64),
    /// The machine's steal and total CPU seconds when measuring began.
    steal0: (f64, f64),
    /// The end of measuring (monotonic ns).
    end_ns: u64,
}

impl Gathered {
    fn new() -> Self {
        Self {
            states: [0; 5],
            driver_late: stats::histogram(),
            rss: Vec::new(),
            cpu0: (0.0, 0.0, 0),
            steal0: (0.0, 0.0),
            end_ns: 0,
        }
    }

    fn begin(&mut self, pids: (u32, u32)) {
        self.steal0 = procfs::machine_cpu_seconds().unwrap_or((f64::NAN, f64::NAN));
        self.cpu0 = (
            procfs::cpu_seconds(pids.0).unwrap_or(f64::NAN),
            procfs::cpu_seconds(pids.1).unwrap_or(f64::NAN),
            monotonic_ns(),
        );
    }

    /// The daemon's and the echo's CPU (% of one core) and the steal (%) since [`Self::begin`].
    fn cpu_percent(&self, pids: (u32, u32)) -> (f64, f64, f64) {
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

/// How long before each slot the driver stops sleeping and polls the clock (at most an eighth
/// of a side's share of the period): longer than its timer's lateness here (p99 about 120 µs).
const DRIVER_SPIN_NS: u64 = 250_000;

/// One exchange's timing: the slot, how long its answer may take, whether it is measured.
struct Slot {
    at_ns: u64,
    /// The answer is a miss when it comes later than this after the sample was published
    /// (counted from the publish, not the slot: a driver that publishes late has its lateness
    /// counted apart, and the peer still has the whole window).
    window_ns: u64,
    measuring: bool,
    /// Since measuring began (s).
    since_s: f64,
    /// The driver sleeps until this long before the slot and polls the clock from there, so
    /// that it publishes on time (woken by the timer alone it is 60-120 µs late here, and
    /// a late publish is noise in every side's schedule and round trip).
    spin_ns: u64,
}

/// One sample to one side at its slot, its answer timed (when measuring), and a slow answer
/// kept with the evidence for its cause.
fn exchange(
    side: &mut Side,
    me: &mut Option<ThreadClock>,
    frame: &crate::script::Frame,
    slot: &Slot,
    g: &mut Gathered,
    slow_bound_ns: u64,
) -> anyhow::Result<Option<usize>> {
    // The scheduler statistics before the slot, read while there is time (each is a procfs
    // read of some 10 µs, which would make the publish late), then on time to the slot.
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
fn drive(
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
fn final_status(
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
fn driver_settings(set: &LatencySettings) {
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

/// The busy floor: the echo polling, alone (it keeps a core busy).
fn run_busy(set: &LatencySettings, period_ns: u64, script: &Script) -> anyhow::Result<Side> {
    let dir = tempfile::tempdir().context("a temporary directory")?;
    let mut peers = Peers::start(
        set,
        period_ns,
        dir.path(),
        &[(3, Peer::Echo(WaitMode::Spin))],
    )?;
    driver_settings(set);
    drive(set, period_ns, script, &mut peers, None)?;
    let mut side = peers.sides.pop().context("the busy floor's side")?;
    drop(side.peer.take());
    Ok(side)
}

fn run_once(set: &LatencySettings, period_ns: u64, script: &Script) -> anyhow::Result<Run> {
    let dir = tempfile::tempdir().context("a temporary directory")?;
    let mut layout = vec![(0, Peer::Daemon), (1, Peer::Echo(set.wait))];
    if set.floors {
        layout.push((2, Peer::Echo(WaitMode::Event)));
    }
    let mut peers = Peers::start(set, period_ns, dir.path(), &layout)?;
    driver_settings(set);
    let (tx, rx) = mpsc::channel();
    let done = Arc::new(AtomicBool::new(false));
    let control = {
        let names = peers.servo_names.clone().context("the daemon's names")?;
        let (target, done) = (script.target_reading, Arc::clone(&done));
        std::thread::spawn(move || control_thread(names, target, done, tx))
    };
    let g = drive(set, period_ns, script, &mut peers, Some(&rx))?;
    let pids = (peers.pid(0), peers.pid(1));
    let (daemon_cpu, echo_cpu, steal) = g.cpu_percent(pids);
    done.store(true, Ordering::Relaxed);
    let (daemon_misses, daemon_cycles, compute) = final_status(&rx)?;
    let _ = control.join();
    // SIGTERM: the daemon's recorder finishes its file before the daemon exits.
    let mut sides = peers.sides;
    for s in &mut sides {
        drop(s.peer.take());
    }
    let recording = if set.recorder {
        Some(check_recording(&dir.path().join("flight"), daemon_cycles)?)
    } else {
        None
    };
    let busy = if set.floors {
        Some(run_busy(set, period_ns, script)?)
    } else {
        None
    };
    let runs: Vec<SideRun> = sides.iter().map(Side::run).collect();
    let servo = runs[0].clone();
    let floor = runs[1].clone();
    let event_floor = runs.get(2).cloned();
    let busy_floor = busy.as_ref().map(Side::run);
    let mut floors = vec![floor.round_trip];
    floors.extend(event_floor.iter().map(|f| f.round_trip));
    floors.extend(busy_floor.iter().map(|f| f.round_trip));
    let ratio_best = servo.round_trip.ratio(&Percentiles::best_of(&floors));
    let servo_states = g
        .states
        .iter()
        .enumerate()
        .filter(|(_, n)| **n > 0)
        .map(|(code, n)| (ServoStateCode::name_of(code as u32).into_owned(), *n))
        .collect();
    let mut histograms: [Histogram<u64>; 4] = std::array::from_fn(|_| stats::histogram());
    for s in sides.into_iter().chain(busy) {
        histograms[s.index] = s.round_trip;
    }
    Ok(Run {
        ratio: servo.round_trip.ratio(&floor.round_trip),
        ratio_best,
        servo,
        floor,
        event_floor,
        busy_floor,
        servo_states,
        daemon_deadline_misses: daemon_misses,
        daemon_compute: Percentiles::of(&compute),
        driver_late: Percentiles::of(&g.driver_late),
        daemon_rss_mb: g.rss,
        daemon_cpu_percent: daemon_cpu,
        floor_cpu_percent: echo_cpu,
        steal_percent: steal,
        recording,
        histograms,
    })
}
