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
//!
//! The runs and their summary are here; `exchange` is the driver's exchange with one side per
//! period, `peers` the two sides and what is gathered of each, `control` the thread that talks
//! to the daemon meanwhile.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;

use anyhow::Context;
use hdrhistogram::Histogram;
use serde::Serialize;
use tactile_daemon::rt::WaitMode;
use tactile_ipc::ServoStateCode;

use crate::script::Script;
use crate::stats::median;
use crate::stats::{self, Percentiles, Ratios};

pub(crate) mod control;
mod exchange;
mod peers;
use control::control_thread;
use exchange::{drive, driver_settings, final_status};
use peers::{Peer, Peers, Side};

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
/// on this machine when it is quiet; docs/BENCHMARKS.md, section 2).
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
