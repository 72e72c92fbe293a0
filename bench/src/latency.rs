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
use tactile_daemon::system;
use tactile_hil_sim::supervise::ChildGuard;
use tactile_ipc::clock::{monotonic_ns, precise_timers, sleep_until_ns};
use tactile_ipc::{ControlKind, ServiceNames, ServoStateCode};

use crate::driver::Driver;
use crate::script::Script;
use crate::stats::{self, Percentiles, Ratios};
use crate::{procfs, stats::median};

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
    /// Both peers' wake lead (µs); none: [`wake_lead_us`] of the period.
    pub wake_lead_us: Option<u32>,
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

/// One side of a run: the daemon or the echo.
#[derive(Debug, Clone, Serialize)]
pub struct SideRun {
    /// Sample published to command received by the driver.
    pub round_trip: Percentiles,
    /// Sample published to command published by the peer (the peer's own stamp).
    pub to_publish: Percentiles,
    /// Samples with no answer within half a period (the next sample of the other side is due
    /// then). Each is in `round_trip` at that bound, so percentiles above `1 - misses / count`
    /// are lower bounds.
    pub misses: u64,
}

/// One run of both sides.
#[derive(Debug, Clone, Serialize)]
pub struct Run {
    /// `tactiled`.
    pub servo: SideRun,
    /// The bare echo.
    pub floor: SideRun,
    /// Servo / floor of the round trip at each percentile.
    pub ratio: Ratios,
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
    /// The round trips (ns): daemon, echo. Not serialised (the HDR log has them).
    #[serde(skip)]
    pub histograms: [Histogram<u64>; 2],
}

/// All runs at one rate.
#[derive(Debug, Clone, Serialize)]
pub struct LatencyResult {
    /// Tactile rate (Hz).
    pub rate_hz: u32,
    /// Measured seconds per run.
    pub seconds: f64,
    /// Both peers' wake lead (µs; 0: the event alone).
    pub wake_lead_us: u32,
    /// Each run.
    pub runs: Vec<Run>,
    /// Per-percentile median over the runs, daemon round trip.
    pub servo_median: Percentiles,
    /// Same, echo.
    pub floor_median: Percentiles,
    /// The ratio of those medians.
    pub ratio_median: Ratios,
    /// Every run's round trips together, daemon.
    pub servo_all: Percentiles,
    /// Same, echo.
    pub floor_all: Percentiles,
    /// Misses over all runs: daemon, echo.
    pub misses: [u64; 2],
    /// Largest RSS seen over all runs (MB).
    pub daemon_rss_max_mb: f64,
    /// Median CPU use over the runs (% of one core).
    pub daemon_cpu_percent: f64,
    /// Whether the daemon's flight recorder was on.
    pub recorder: bool,
    /// Every run's histograms merged (ns): daemon, echo. Not serialised.
    #[serde(skip)]
    pub histograms: [Histogram<u64>; 2],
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
    let mut all = [stats::histogram(), stats::histogram()];
    for run in &runs {
        for (a, h) in all.iter_mut().zip(&run.histograms) {
            a.add(h)
                .map_err(|e| anyhow::anyhow!("merging histograms: {e:?}"))?;
        }
    }
    let servo_median =
        Percentiles::median_of(&runs.iter().map(|r| r.servo.round_trip).collect::<Vec<_>>());
    let floor_median =
        Percentiles::median_of(&runs.iter().map(|r| r.floor.round_trip).collect::<Vec<_>>());
    Ok(LatencyResult {
        rate_hz: set.rate_hz,
        seconds: set.seconds,
        wake_lead_us: set.wake_lead_us.unwrap_or_else(|| wake_lead_us(period_ns)),
        ratio_median: servo_median.ratio(&floor_median),
        servo_median,
        floor_median,
        servo_all: Percentiles::of(&all[0]),
        floor_all: Percentiles::of(&all[1]),
        misses: [
            runs.iter().map(|r| r.servo.misses).sum(),
            runs.iter().map(|r| r.floor.misses).sum(),
        ],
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

/// The wake lead both peers use: the daemon's default (`realtime.wake_lead_us`), or a fifth of
/// the period when that is shorter, so the two peers' polling windows, half a period apart,
/// never overlap.
pub fn wake_lead_us(period_ns: u64) -> u32 {
    let default = tactile_config::DaemonConfig::default()
        .realtime
        .wake_lead_us;
    (period_ns / 5_000).min(u64::from(default)) as u32
}

struct Side {
    driver: Driver,
    round_trip: Histogram<u64>,
    to_publish: Histogram<u64>,
    misses: u64,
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

/// The two peers of a run, started, with their services connected to the driver's.
struct Peers {
    servo_names: ServiceNames,
    /// The daemon's side, then the echo's.
    sides: [Side; 2],
    daemon: ChildGuard,
    echo: ChildGuard,
}

impl Peers {
    fn start(set: &LatencySettings, period_ns: u64, dir: &Path) -> anyhow::Result<Self> {
        let servo_names = ServiceNames::unique("bench/servo")?;
        let floor_names = ServiceNames::unique("bench/floor")?;
        let sides = [Side::open(&servo_names)?, Side::open(&floor_names)?];
        let lead_us = set.wake_lead_us.unwrap_or_else(|| wake_lead_us(period_ns));
        let tactiled = set.bin_dir.join("tactiled");
        if !tactiled.is_file() {
            bail!(
                "{} not found; build it first: cargo build --release -p tactile-daemon",
                tactiled.display()
            );
        }
        let mut cmd = Command::new(&tactiled);
        let config = daemon_config(dir, servo_names.prefix(), set, lead_us)?;
        cmd.arg("--config").arg(config);
        let mut daemon = ChildGuard::start("tactiled", cmd)?;
        let mut cmd = Command::new(std::env::current_exe().context("this binary's path")?);
        cmd.args(["echo", "--prefix", floor_names.prefix()])
            .args(["--rate", &set.rate_hz.to_string()])
            .args(["--wake-lead-us", &lead_us.to_string()]);
        if set.fifo {
            cmd.arg("--fifo");
        }
        let mut echo = ChildGuard::start("tactile-bench echo", cmd)?;
        let start = Instant::now();
        while !sides.iter().all(|s| s.driver.peer_connected()) {
            daemon.check()?;
            echo.check()?;
            if start.elapsed() > Duration::from_secs(20) {
                bail!("tactiled or the echo did not open its services within 20 s");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        for s in &sides {
            s.driver.update_connections();
        }
        Ok(Self {
            servo_names,
            sides,
            daemon,
            echo,
        })
    }

    /// Both peers still running, and the driver's view of their connections current.
    fn check(&mut self) -> anyhow::Result<()> {
        for s in &self.sides {
            s.driver.update_connections();
        }
        self.daemon.check()?;
        self.echo.check()?;
        Ok(())
    }
}

impl Side {
    fn open(names: &ServiceNames) -> anyhow::Result<Self> {
        Ok(Self {
            driver: Driver::open(names)?,
            round_trip: stats::histogram(),
            to_publish: stats::histogram(),
            misses: 0,
        })
    }

    fn run(&self) -> SideRun {
        SideRun {
            round_trip: Percentiles::of(&self.round_trip),
            to_publish: Percentiles::of(&self.to_publish),
            misses: self.misses,
        }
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

/// One sample to one side at its slot, and its answer timed (when measuring).
fn exchange(
    side: &mut Side,
    frame: &crate::script::Frame,
    slot: u64,
    deadline: u64,
    measuring: bool,
    states: Option<&mut [u64; 5]>,
    driver_late: &mut Histogram<u64>,
) -> anyhow::Result<()> {
    sleep_until_ns(slot);
    let (seq, ts) = side.driver.publish(frame)?;
    if measuring {
        stats::record(driver_late, ts.saturating_sub(slot));
    }
    let answer = side.driver.answer(seq, deadline)?;
    if !measuring {
        return Ok(());
    }
    match answer {
        Some(a) => {
            stats::record(&mut side.round_trip, a.arrived_ns.saturating_sub(ts));
            stats::record(
                &mut side.to_publish,
                a.command.timestamp_ns.saturating_sub(ts),
            );
            if let Some(n) = states.and_then(|s| s.get_mut(a.command.state as usize)) {
                *n += 1;
            }
        }
        None => {
            side.misses += 1;
            stats::record(&mut side.round_trip, deadline.saturating_sub(ts));
        }
    }
    Ok(())
}

/// The driver loop: off contact until the control thread has enabled the daemon, a settling
/// time in contact, then the measured periods.
fn drive(
    set: &LatencySettings,
    period_ns: u64,
    script: &Script,
    peers: &mut Peers,
    rx: &mpsc::Receiver<anyhow::Result<Control>>,
) -> anyhow::Result<Gathered> {
    let half = period_ns / 2;
    let guard = (period_ns / 20).min(50_000);
    let settle = (set.settle_seconds * 1e9) as u64 / period_ns;
    let measured = ((set.seconds * 1e9) as u64 / period_ns).max(1);
    let pids = (
        peers.daemon.pid().unwrap_or(0),
        peers.echo.pid().unwrap_or(0),
    );
    let mut g = Gathered::new();
    let mut enabled = false;
    let mut measure_from = u64::MAX;
    let mut next_rss = 0u64;
    let mut path = BackAndForth::default();
    let t0 = monotonic_ns() + 10_000_000;
    for k in 0u64.. {
        if !enabled {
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
        for (i, side) in peers.sides.iter_mut().enumerate() {
            let slot = t0 + k * period_ns + i as u64 * half;
            let states = (i == 0).then_some(&mut g.states);
            let deadline = slot + half - guard;
            exchange(
                side,
                frame,
                slot,
                deadline,
                measuring,
                states,
                &mut g.driver_late,
            )?;
        }
        if measuring && monotonic_ns() >= next_rss {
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

fn run_once(set: &LatencySettings, period_ns: u64, script: &Script) -> anyhow::Result<Run> {
    let dir = tempfile::tempdir().context("a temporary directory")?;
    let mut peers = Peers::start(set, period_ns, dir.path())?;
    let _ = precise_timers();
    if set.fifo {
        // Below the peers' 80: the instrument must not starve them.
        let _ = system::sched_fifo(70);
    }
    let (tx, rx) = mpsc::channel();
    let done = Arc::new(AtomicBool::new(false));
    let control = {
        let (names, target, done) = (
            peers.servo_names.clone(),
            script.target_reading,
            Arc::clone(&done),
        );
        std::thread::spawn(move || control_thread(names, target, done, tx))
    };
    let g = drive(set, period_ns, script, &mut peers, &rx)?;
    let pids = (
        peers.daemon.pid().unwrap_or(0),
        peers.echo.pid().unwrap_or(0),
    );
    let (daemon_cpu, echo_cpu, steal) = g.cpu_percent(pids);
    done.store(true, Ordering::Relaxed);
    let (daemon_misses, daemon_cycles, compute) = final_status(&rx)?;
    let _ = control.join();
    let Peers {
        sides,
        daemon,
        echo,
        ..
    } = peers;
    // SIGTERM: the daemon's recorder finishes its file before the daemon exits.
    drop(daemon);
    drop(echo);
    let recording = if set.recorder {
        Some(check_recording(&dir.path().join("flight"), daemon_cycles)?)
    } else {
        None
    };
    let (servo, floor) = (sides[0].run(), sides[1].run());
    let servo_states = g
        .states
        .iter()
        .enumerate()
        .filter(|(_, n)| **n > 0)
        .map(|(code, n)| (ServoStateCode::name_of(code as u32).into_owned(), *n))
        .collect();
    let [a, b] = sides;
    Ok(Run {
        ratio: servo.round_trip.ratio(&floor.round_trip),
        servo,
        floor,
        servo_states,
        daemon_deadline_misses: daemon_misses,
        daemon_compute: Percentiles::of(&compute),
        driver_late: Percentiles::of(&g.driver_late),
        daemon_rss_mb: g.rss,
        daemon_cpu_percent: daemon_cpu,
        floor_cpu_percent: echo_cpu,
        steal_percent: steal,
        recording,
        histograms: [a.round_trip, b.round_trip],
    })
}
