//! The soak (issue 8, item 5): the closed loop in real time for a long time, targets changing,
//! with the flight recorder on, and what it did over time.
//!
//! `tactile-sim eval --mode realtime --record DIR` runs the loop: the simulator in real time,
//! `tactiled` (shipped model, recorder continuous) and `tactilectl`, trial after trial, each
//! trial a new target captured at one contact location and servoed to from another. This
//! process samples the daemon's resident memory once a second, stops the evaluation after the
//! time asked (SIGTERM: it reports the trials so far and stops its children, the daemon
//! finishing its recording), then reads the recording: per window, cycles, deadline misses
//! (cycles without a sample, and robot states too old), faults and the latency from sample to
//! command publication (the daemon's own stamp, in every cycle record); and whether anything was
//! lost: record numbers contiguous over all files, no `dropped` event, no damaged file, every
//! file replaying bit for bit from its first keyframe.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use hdrhistogram::Histogram;
use serde::Serialize;
use tactile_ipc::{ServoReason, ServoStateCode};
use tactile_recording::{FlightCycle, FlightEventKind, Record, Recording};

use crate::procfs;
use crate::stats::{self, Percentiles};

/// How long and where.
#[derive(Debug, Clone)]
pub struct SoakSettings {
    /// Minutes of closed loop.
    pub minutes: f64,
    /// Seconds per reported window.
    pub window_s: f64,
    /// Where the binaries are.
    pub bin_dir: PathBuf,
    /// The model the daemon runs.
    pub model: PathBuf,
    /// Where the recording goes (kept: it is the evidence).
    pub record_dir: PathBuf,
}

/// One window of the soak.
#[derive(Debug, Clone, Serialize)]
pub struct Window {
    /// Start, seconds after the first cycle.
    pub start_s: f64,
    /// Cycles in it.
    pub cycles: u64,
    /// Cycles answering a sample deadline miss (no sample in time).
    pub sample_misses: u64,
    /// Cycles answering a robot state too old.
    pub robot_stale: u64,
    /// Cycles in the fault state (any reason).
    pub faults: u64,
    /// Cycles servoing or at the target.
    pub servoing: u64,
    /// Sample time stamp to command publication (the daemon's clock).
    pub latency: Percentiles,
    /// The daemon's largest RSS sampled in the window (MB); NaN when none was sampled.
    pub rss_max_mb: f64,
}

/// What the recording shows was kept.
#[derive(Debug, Clone, Serialize)]
pub struct Kept {
    /// Files.
    pub files: usize,
    /// Their bytes.
    pub bytes: u64,
    /// Cycle records.
    pub cycles: u64,
    /// The loop's cycle count in the first and the last cycle record: with nothing lost,
    /// `cycles == last - first + 1`.
    pub first_cycle: u64,
    /// See `first_cycle`.
    pub last_cycle: u64,
    /// Gaps in the record numbers (over all files, in order).
    pub gaps: u64,
    /// Records the recorder reported dropped.
    pub dropped: u64,
    /// Files damaged or cut short.
    pub damaged: usize,
    /// Every file replays bit for bit from its first keyframe.
    pub replay_identical: bool,
}

/// The soak's result.
#[derive(Debug, Clone, Serialize)]
pub struct SoakResult {
    /// Minutes asked.
    pub minutes: f64,
    /// Seconds of cycles recorded (first to last).
    pub recorded_s: f64,
    /// Trials the evaluation finished, and those that succeeded.
    pub trials: u64,
    /// See `trials`.
    pub succeeded: u64,
    /// Window by window.
    pub windows: Vec<Window>,
    /// Over the whole soak.
    pub total: Window,
    /// The daemon's RSS once a second: (s since the daemon was found, MB).
    pub rss_mb: Vec<(f64, f64)>,
    /// Cycles recorded after the soak ended (the teardown: the simulator stops first), not in
    /// the windows.
    pub teardown_cycles: u64,
    /// What the recording kept.
    pub kept: Kept,
    /// States visited (name: cycles).
    pub states: BTreeMap<String, u64>,
}

/// The recordings (`.mcap`) in `dir`, by name (which is their order).
pub fn recordings(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    Ok(files)
}

/// The `tactiled` whose parent is `parent`, if there is one yet.
fn child_named(parent: u32, name: &str) -> Option<u32> {
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // pid (comm) state ppid ...: comm may hold spaces, so split at the last ')'.
        let Some((head, tail)) = stat.rsplit_once(')') else {
            continue;
        };
        let comm = head.split_once('(').map(|(_, c)| c).unwrap_or("");
        let ppid = tail
            .split_whitespace()
            .nth(1)
            .and_then(|p| p.parse::<u32>().ok());
        if comm == name && ppid == Some(parent) {
            return Some(pid);
        }
    }
    None
}

/// `tactile-sim eval` in real time, endless, recording into `set.record_dir`, its JSON into
/// `out`.
fn start_eval(set: &SoakSettings, out: &Path) -> anyhow::Result<std::process::Child> {
    let sim = set.bin_dir.join("tactile-sim");
    for bin in ["tactile-sim", "tactiled", "tactilectl"] {
        if !set.bin_dir.join(bin).is_file() {
            bail!(
                "{} not found; build it first: cargo build --release -p tactile-hil-sim -p \
                 tactile-daemon -p tactile-client",
                set.bin_dir.join(bin).display()
            );
        }
    }
    if set.record_dir.exists() {
        std::fs::remove_dir_all(&set.record_dir)
            .with_context(|| format!("clearing {}", set.record_dir.display()))?;
    }
    let eval_out = std::fs::File::create(out).with_context(|| format!("{}", out.display()))?;
    Command::new(&sim)
        .args([
            "eval", "--mode", "realtime", "--fifo", "--trials", "1000000", "--json",
        ])
        .arg("--model")
        .arg(&set.model)
        .arg("--record")
        .arg(&set.record_dir)
        .env("TACTILE_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(eval_out)
        .stderr(Stdio::inherit())
        .spawn()
        .context("starting tactile-sim eval")
}

/// The evaluation's trials and successes, from its JSON.
fn eval_counts(out: &Path) -> anyhow::Result<(u64, u64)> {
    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out).with_context(|| format!("reading {}", out.display()))?,
    )
    .context("tactile-sim eval's JSON")?;
    let trials = report["trials"].as_array().map_or(0, Vec::len) as u64;
    let succeeded = report["trials"].as_array().map_or(0, |t| {
        t.iter()
            .filter(|t| t["success"].as_bool() == Some(true))
            .count()
    }) as u64;
    Ok((trials, succeeded))
}

/// Run the soak.
pub fn run(set: &SoakSettings, mut progress: impl FnMut(&str)) -> anyhow::Result<SoakResult> {
    let out = set.record_dir.with_extension("eval.json");
    let mut eval = start_eval(set, &out)?;
    let eval_pid = eval.id();
    let start = Instant::now();
    let until = start + Duration::from_secs_f64(set.minutes * 60.0);
    let mut daemon = None;
    let mut rss = Vec::new();
    let mut next_report = start + Duration::from_secs(60);
    while Instant::now() < until {
        if let Some(status) = eval.try_wait()? {
            bail!("tactile-sim eval stopped early ({status}); its messages are above");
        }
        if daemon.is_none() {
            daemon = child_named(eval_pid, "tactiled");
        }
        if let Some(pid) = daemon
            && let Some(b) = procfs::rss_bytes(pid)
        {
            rss.push((start.elapsed().as_secs_f64(), b as f64 / 1e6));
        }
        if Instant::now() >= next_report {
            next_report += Duration::from_secs(60);
            progress(&format!(
                "soak: {:.0} of {:.0} min, daemon RSS {:.2} MB",
                start.elapsed().as_secs_f64() / 60.0,
                set.minutes,
                rss.last().map_or(f64::NAN, |r| r.1)
            ));
        }
        std::thread::sleep(Duration::from_secs(1));
    }
    // The soak ends here: what the recording holds after this is the teardown (the simulator
    // stops first, so the daemon's last cycles are misses), reported apart.
    let ended_ns = tactile_ipc::clock::monotonic_ns();
    // SAFETY: signalling our own child.
    unsafe {
        libc::kill(eval_pid as i32, libc::SIGTERM);
    }
    let status = eval.wait()?;
    // Interrupted, it prints the finished trials and exits 130.
    if !(status.success() || status.code() == Some(130)) {
        bail!("tactile-sim eval failed after SIGTERM ({status})");
    }
    let (trials, succeeded) = eval_counts(&out)?;
    progress("soak: reading the recording");
    let mut result = analyse(&set.record_dir, set.window_s, &rss, ended_ns)?;
    result.minutes = set.minutes;
    result.trials = trials;
    result.succeeded = succeeded;
    result.rss_mb = rss;
    Ok(result)
}

fn empty_window(start_s: f64) -> (Window, Histogram<u64>) {
    (
        Window {
            start_s,
            cycles: 0,
            sample_misses: 0,
            robot_stale: 0,
            faults: 0,
            servoing: 0,
            latency: Percentiles::of(&stats::histogram()),
            rss_max_mb: f64::NAN,
        },
        stats::histogram(),
    )
}

impl Window {
    /// One recorded cycle counted, its latency into `h`.
    fn count(&mut self, h: &mut Histogram<u64>, c: &FlightCycle) {
        self.cycles += 1;
        if c.sample.is_none() {
            self.sample_misses += 1;
        }
        if c.reason == ServoReason::RobotStateStale as u32 {
            self.robot_stale += 1;
        }
        if c.state == ServoStateCode::Fault as u32 {
            self.faults += 1;
        }
        if c.state == ServoStateCode::Servoing as u32
            || c.state == ServoStateCode::TargetReached as u32
        {
            self.servoing += 1;
        }
        if c.latency_ns > 0 {
            stats::record(h, c.latency_ns);
        }
    }
}

/// The cycles of a soak's recordings, window by window, as they are read.
struct Windows {
    window_s: f64,
    /// Cycles after this (monotonic ns) are the teardown.
    ended_ns: u64,
    windows: Vec<(Window, Histogram<u64>)>,
    total: (Window, Histogram<u64>),
    states: BTreeMap<String, u64>,
    /// The first and the last counted cycle's time (ns).
    t0: Option<u64>,
    last_t: u64,
    teardown: u64,
}

impl Windows {
    fn cycle(&mut self, c: &FlightCycle) {
        if c.time_ns > self.ended_ns {
            self.teardown += 1;
            return;
        }
        let start = *self.t0.get_or_insert(c.time_ns);
        self.last_t = c.time_ns;
        let at = c.time_ns.saturating_sub(start) as f64 * 1e-9;
        let i = (at / self.window_s) as usize;
        while self.windows.len() <= i {
            let from = self.windows.len() as f64 * self.window_s;
            self.windows.push(empty_window(from));
        }
        let name = ServoStateCode::name_of(c.state).into_owned();
        *self.states.entry(name).or_insert(0) += 1;
        let (w, h) = &mut self.windows[i];
        w.count(h, c);
        let (w, h) = &mut self.total;
        w.count(h, c);
    }
}

/// One recording's records counted into `kept` and `acc`; `last_n` is the record number before
/// it (a gap is a jump in the numbers).
fn tally(rec: &Recording, kept: &mut Kept, acc: &mut Windows, last_n: &mut Option<u64>) {
    for r in &rec.records {
        let n = match r {
            Record::Cycle(c) => c.n,
            Record::Event(e) => e.n,
            Record::Keyframe(k) => k.n,
            _ => continue,
        };
        if last_n.is_some_and(|l| n != l + 1) {
            kept.gaps += 1;
        }
        *last_n = Some(n);
        match r {
            Record::Event(e) if e.event == FlightEventKind::Dropped => {
                kept.dropped += e.count.unwrap_or(0);
            }
            Record::Cycle(c) => {
                kept.cycles += 1;
                if kept.cycles == 1 {
                    kept.first_cycle = c.cycle;
                }
                kept.last_cycle = c.cycle;
                acc.cycle(c);
            }
            _ => {}
        }
    }
}

/// The recording in `dir`, window by window; `rss` (s since start, MB) is spread over the
/// windows by time (the daemon starts within a second of the evaluation).
/// Cycles after `ended_ns` (the daemon's monotonic clock, as the records' `time_ns`) are the
/// teardown: counted apart, not in the windows.
pub fn analyse(
    dir: &Path,
    window_s: f64,
    rss: &[(f64, f64)],
    ended_ns: u64,
) -> anyhow::Result<SoakResult> {
    let files = recordings(dir)?;
    if files.is_empty() {
        bail!("no recording in {}", dir.display());
    }
    let mut kept = Kept {
        files: files.len(),
        bytes: 0,
        cycles: 0,
        first_cycle: 0,
        last_cycle: 0,
        gaps: 0,
        dropped: 0,
        damaged: 0,
        replay_identical: true,
    };
    let mut acc = Windows {
        window_s,
        ended_ns,
        windows: Vec::new(),
        total: empty_window(0.0),
        states: BTreeMap::new(),
        t0: None,
        last_t: 0,
        teardown: 0,
    };
    let mut last_n: Option<u64> = None;
    for f in &files {
        kept.bytes += std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
        let rec = Recording::read(f)?;
        kept.damaged += usize::from(rec.damage.is_some());
        let (replay, _) = tactile_daemon::replay::replay_recording(&rec, None)
            .map_err(|e| anyhow::anyhow!("replaying {}: {e}", f.display()))?;
        kept.replay_identical &= replay.identical() && replay.skipped == 0;
        tally(&rec, &mut kept, &mut acc, &mut last_n);
    }
    let Windows {
        mut windows,
        total: (mut total, total_h),
        states,
        t0,
        last_t,
        teardown,
        ..
    } = acc;
    for (w, h) in &mut windows {
        w.latency = Percentiles::of(h);
        w.rss_max_mb = rss
            .iter()
            .filter(|(t, _)| *t >= w.start_s && *t < w.start_s + window_s)
            .map(|(_, m)| *m)
            .fold(f64::NAN, f64::max);
    }
    total.latency = Percentiles::of(&total_h);
    total.rss_max_mb = rss.iter().map(|(_, m)| *m).fold(f64::NAN, f64::max);
    Ok(SoakResult {
        minutes: 0.0,
        recorded_s: last_t.saturating_sub(t0.unwrap_or(last_t)) as f64 * 1e-9,
        trials: 0,
        succeeded: 0,
        windows: windows.into_iter().map(|(w, _)| w).collect(),
        total,
        rss_mb: Vec::new(),
        teardown_cycles: teardown,
        kept,
        states,
    })
}

/// The soak as a table.
pub fn table(r: &SoakResult) -> String {
    let mut s = format!(
        "\nsoak: closed loop in real time (tactile-sim eval --mode realtime --record), {:.0} min asked, {:.1} min recorded, {} trials ({} succeeded)\n",
        r.minutes,
        r.recorded_s / 60.0,
        r.trials,
        r.succeeded
    );
    s += "  from (min)   cycles  sample misses  robot stale  faults  servoing   p50 µs   p99 µs  p99.9 µs   max µs  RSS MB\n";
    let row = |w: &Window, label: String| {
        format!(
            "  {label:>10} {:>8} {:>14} {:>12} {:>7} {:>9} {:>8.1} {:>8.1} {:>9.1} {:>8.1} {:>7.2}\n",
            w.cycles,
            w.sample_misses,
            w.robot_stale,
            w.faults,
            w.servoing,
            w.latency.p50_us,
            w.latency.p99_us,
            w.latency.p999_us,
            w.latency.max_us,
            w.rss_max_mb
        )
    };
    for w in &r.windows {
        s += &row(w, format!("{:.1}", w.start_s / 60.0));
    }
    s += &row(&r.total, "all".to_owned());
    s += &format!(
        "  (then {} cycles of teardown, after SIGTERM, not above: the simulator stops first)\n",
        r.teardown_cycles
    );
    let k = &r.kept;
    s += &format!(
        "  recording: {} file(s), {:.1} MB, {} cycles = cycles {}..={} ({}), {} gaps, {} dropped, {} damaged, replay {}\n",
        k.files,
        k.bytes as f64 / 1e6,
        k.cycles,
        k.first_cycle,
        k.last_cycle,
        if k.cycles == k.last_cycle.saturating_sub(k.first_cycle) + 1 {
            "none missing"
        } else {
            "SOME MISSING"
        },
        k.gaps,
        k.dropped,
        k.damaged,
        if k.replay_identical {
            "bit-identical"
        } else {
            "DIVERGED"
        }
    );
    let first = r
        .rss_mb
        .iter()
        .take(60)
        .map(|x| x.1)
        .fold(f64::NAN, f64::max);
    let last = r
        .rss_mb
        .iter()
        .rev()
        .take(60)
        .map(|x| x.1)
        .fold(f64::NAN, f64::max);
    s += &format!(
        "  daemon RSS: max {:.2} MB in the first minute, {:.2} MB in the last\n",
        first, last
    );
    s
}
