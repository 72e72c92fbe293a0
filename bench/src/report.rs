//! The report: the machine, every figure, printed as tables and written as JSON.

use serde::Serialize;

use crate::footprint::FootprintResult;
use crate::jitter::JitterResult;
use crate::latency::{LatencyResult, SIDES};
use crate::offline::OfflineResult;
use crate::stats::Percentiles;
use crate::step::StepResult;

/// The machine a report was made on.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    /// CPU model (`/proc/cpuinfo`).
    pub cpu: String,
    /// CPUs this process may use.
    pub cpus: usize,
    /// Kernel release (`uname -r`).
    pub kernel: String,
    /// Whether the CPU says it runs under a hypervisor.
    pub virtualised: bool,
    /// Memory (GB, `/proc/meminfo`).
    pub memory_gb: f64,
}

impl Machine {
    /// This machine.
    pub fn here() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let field = |name: &str| {
            cpuinfo
                .lines()
                .find(|l| l.starts_with(name))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
        };
        let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| s.trim().to_owned())
            .unwrap_or_default();
        let memory_gb = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|m| {
                m.lines()
                    .find(|l| l.starts_with("MemTotal:"))
                    .and_then(|l| l.split_whitespace().nth(1))
                    .and_then(|kb| kb.parse::<f64>().ok())
            })
            .map_or(f64::NAN, |kb| kb * 1024.0 / 1e9);
        Self {
            cpu: field("model name").unwrap_or_else(|| "unknown".into()),
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            kernel,
            virtualised: field("flags").is_some_and(|f| f.split(' ').any(|x| x == "hypervisor")),
            memory_gb,
        }
    }
}

/// Latency with tactiled's flight recorder off and on, from interleaved runs of one invocation.
#[derive(Debug, Clone, Serialize)]
pub struct RecorderResult {
    /// Recorder off.
    pub off: LatencyResult,
    /// Recorder on (continuous).
    pub on: LatencyResult,
}

/// Everything one invocation measured.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The command line.
    pub command: Vec<String>,
    /// Seconds since the Unix epoch at the start.
    pub started_unix_s: u64,
    /// Short mode (CI).
    pub short: bool,
    /// Runs of each measurement.
    pub runs: u32,
    /// Where it ran.
    pub machine: Machine,
    /// Item 1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step: Option<StepResult>,
    /// Item 2 (and RSS/CPU of item 4), one per rate.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub latency: Vec<LatencyResult>,
    /// The flight recorder's cost (issue 9): the same runs with it off and on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recorder: Option<RecorderResult>,
    /// The soak (issue 8).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub soak: Option<crate::soak::SoakResult>,
    /// Item 3.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub jitter: Option<JitterResult>,
    /// Item 4, allocations.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub footprint: Option<FootprintResult>,
    /// Item 5.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offline: Option<OfflineResult>,
    /// The training step against its JAX peer (issue 18).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peers: Option<crate::peers::PeersResult>,
    /// Through the ROS 2 bridge beside iceoryx2 (issue 35).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ros2: Option<crate::ros2::Ros2Result>,
}

fn pct(p: &Percentiles) -> String {
    format!(
        "{:>8.2} {:>8.2} {:>8.2} {:>9.2}",
        p.p50_us, p.p99_us, p.p999_us, p.max_us
    )
}

/// The slow answers of every side by cause, on one line.
fn causes_line(l: &LatencyResult) -> String {
    let mut s = String::new();
    s += &format!(
        "  slow answers (over {:.0} µs, and misses) by cause:",
        l.slow_bound_us
    );
    for (side, causes) in &l.causes {
        let list: Vec<String> = causes
            .iter()
            .map(|(c, n)| format!("{} {n}", c.as_str()))
            .collect();
        let list = if list.is_empty() {
            "none".to_owned()
        } else {
            list.join(", ")
        };
        s += &format!(" {side}: {list};");
    }
    s += "\n";
    s
}

/// The driver's notify of each side's sample event, the system call a waiting peer costs it
/// (nearly nothing while the peer holds a notification pending).
fn notify_line(l: &LatencyResult) -> String {
    let mut parts = Vec::new();
    for (k, name) in SIDES.iter().enumerate() {
        let per_run: Vec<String> = l
            .runs
            .iter()
            .filter_map(|r| r.sides()[k].map(|side| format!("{:.1}", side.driver_notify.p50_us)))
            .collect();
        if !per_run.is_empty() {
            parts.push(format!("{name} {}", per_run.join("/")));
        }
    }
    format!(
        "  (the driver's notify of the sample's event, p50 per run: {} µs)\n",
        parts.join(", ")
    )
}

/// The latency benchmark at one rate: each run's sides, the medians, the ratios, the slow
/// answers by cause.
fn latency_table(l: &LatencyResult) -> String {
    let mut s = format!(
        "\nsample -> command across processes, {} Hz, wait {}, wake lead {} µs, {} runs of {:.0} s (round trip as the driver sees it; µs)\n",
        l.rate_hz,
        l.wait,
        l.wake_lead_us,
        l.runs.len(),
        l.seconds
    );
    s += "  side                    p50      p99    p99.9       max  misses (no answer in the side's slot; in the percentiles at that bound)\n";
    for (i, r) in l.runs.iter().enumerate() {
        for (name, side) in SIDES.iter().zip(r.sides()) {
            if let Some(side) = side {
                s += &format!(
                    "  run {} {name:<12}  {}  {}\n",
                    i + 1,
                    pct(&side.round_trip),
                    side.misses
                );
            }
        }
    }
    s += &format!(
        "  steal (CPU time the hypervisor took) per run: {}\n",
        l.runs
            .iter()
            .map(|r| format!("{:.1} %", r.steal_percent))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let medians = [
        Some(&l.servo_median),
        Some(&l.floor_median),
        l.event_floor_median.as_ref(),
        l.busy_floor_median.as_ref(),
    ];
    for ((name, m), misses) in SIDES.iter().zip(medians).zip(l.misses) {
        if let Some(m) = m {
            s += &format!("  median {name:<11}  {}  {misses}\n", pct(m));
        }
    }
    s += &format!("  best floor          {}\n", pct(&l.best_floor_median));
    for (what, r) in [
        ("tactiled / floor", &l.ratio_median),
        ("tactiled / best", &l.ratio_best_median),
    ] {
        s += &format!(
            "  {what:<17} {:>8.2} {:>8.2} {:>8.2} {:>9.2}\n",
            r.p50, r.p99, r.p999, r.max
        );
    }
    s += &format!(
        "  (servo step inside tactiled, from its status, per run: p50/p99 {} µs)\n",
        l.runs
            .iter()
            .map(|r| format!(
                "{:.1}/{:.1}",
                r.daemon_compute.p50_us, r.daemon_compute.p99_us
            ))
            .collect::<Vec<_>>()
            .join(", ")
    );
    s += &notify_line(l);
    s += &causes_line(l);
    s += &format!(
        "  tactiled: RSS max {:.1} MB, CPU {:.1} % of a core (median of runs), deadline misses {}\n",
        l.daemon_rss_max_mb,
        l.daemon_cpu_percent,
        l.runs.iter().map(|r| r.daemon_deadline_misses).sum::<u64>()
    );
    s
}

impl Report {
    /// The figures as text tables.
    #[allow(
        clippy::too_many_lines,
        reason = "one table per benchmark, in the order of docs/BENCHMARKS.md."
    )]
    pub fn tables(&self) -> String {
        let mut s = String::new();
        let m = &self.machine;
        s += &format!(
            "machine: {}, {} CPUs, {:.1} GB, Linux {}{}\n",
            m.cpu,
            m.cpus,
            m.memory_gb,
            m.kernel,
            if m.virtualised { ", virtualised" } else { "" }
        );
        s += &format!(
            "runs per figure: {}{}\n",
            self.runs,
            if self.short { " (short mode)" } else { "" }
        );
        if let Some(st) = &self.step {
            s += &format!(
                "\nservo step (core::servo::step, {} steps per run, median of runs; µs)\n",
                st.steps
            );
            s += "  method           p50      p99    p99.9       max\n";
            for c in &st.cases {
                s += &format!("  {:<11} {}\n", c.method, pct(&c.median));
            }
            s += &format!(
                "  clock       {}   (two clock reads: the timing's own cost)\n",
                pct(&st.clock)
            );
            s += "  (NJ prepared: the part after the sample, NJ's linearisation and factor computed before it, as the loop does while it waits)\n";
        }
        for l in &self.latency {
            s += &latency_table(l);
        }
        if let Some(rc) = &self.recorder {
            s += &format!(
                "\nflight recorder off / on, 100 Hz, {} interleaved pairs of runs of {:.0} s (round trip as the driver sees it; µs)\n",
                rc.on.runs.len(),
                rc.on.seconds
            );
            s += "  recorder  side          p50      p99    p99.9       max  misses\n";
            for (name, l) in [("off", &rc.off), ("on", &rc.on)] {
                s += &format!(
                    "  {name:<8}  tactiled {}  {}\n",
                    pct(&l.servo_median),
                    l.misses[0]
                );
                s += &format!(
                    "  {name:<8}  floor    {}  {}\n",
                    pct(&l.floor_median),
                    l.misses[1]
                );
                s += &format!(
                    "  {name:<8}  ratio    {:>8.2} {:>8.2} {:>8.2} {:>9.2}   RSS max {:.1} MB, CPU {:.1} %, deadline misses {}\n",
                    l.ratio_median.p50,
                    l.ratio_median.p99,
                    l.ratio_median.p999,
                    l.ratio_median.max,
                    l.daemon_rss_max_mb,
                    l.daemon_cpu_percent,
                    l.runs.iter().map(|r| r.daemon_deadline_misses).sum::<u64>()
                );
            }
            for (i, r) in rc.on.runs.iter().enumerate() {
                if let Some(c) = &r.recording {
                    s += &format!(
                        "  run {} recording: {} file(s), {:.1} MB, {} cycles (daemon's status said {} when measuring ended), {} dropped, {} damaged, replay {}\n",
                        i + 1,
                        c.files,
                        c.bytes as f64 / 1e6,
                        c.cycles,
                        c.daemon_cycles_seen,
                        c.dropped,
                        c.damaged,
                        if c.replay_identical {
                            "bit-identical"
                        } else {
                            "DIVERGED"
                        }
                    );
                }
            }
        }
        if let Some(soak) = &self.soak {
            s += &crate::soak::table(soak);
        }
        if let Some(j) = &self.jitter {
            s += &format!(
                "\nwake-up jitter (period error, median of runs of {:.0} s; µs)\n",
                j.seconds
            );
            s += "  source          load  fifo       p50       p99       max\n";
            for c in &j.conditions {
                s += &format!(
                    "  {:<15} {:<5} {:<5} {:>9.1} {:>9.1} {:>9.1}\n",
                    format!("{:?}", c.source),
                    if c.load { "yes" } else { "no" },
                    if c.fifo { "yes" } else { "no" },
                    c.median[0],
                    c.median[1],
                    c.median[2]
                );
            }
            if let Some(w) = &j.fifo_refused {
                s += &format!("  SCHED_FIFO refused: {w}\n");
            }
        }
        if let Some(f) = &self.footprint {
            s += &format!(
                "\nreal-time loop allocations: {} over {} cycles ({} servoing) = {:.3} per cycle; \
                 {} messages published (iceoryx2 allocates one each); the loop's own: {:.3} per cycle\n",
                f.allocations,
                f.cycles,
                f.servoing_cycles,
                f.allocations_per_cycle,
                f.messages,
                f.own_allocations_per_cycle
            );
        }
        if let Some(o) = &self.offline {
            s += &format!(
                "\ntrainer: {:.2} ms per iteration, peak RSS {:.0} MB ({} iterations, median of runs)\n",
                o.trainer.ms_per_iteration, o.trainer.peak_rss_mb, o.trainer.iterations
            );
            s += "geodesic matrix (one thread):";
            for g in &o.geodesics {
                s += &format!(" {} points {:.3} s;", g.points, g.seconds);
            }
            s += &format!(" cost ~ points^{:.2}\n", o.geodesic_exponent);
            s += &format!(
                "tactile-sim demos (scale {}): {:.0}x real time (median of runs)\n",
                o.demos.scale, o.demos.real_time_multiple
            );
        }
        if let Some(p) = &self.peers {
            s += &p.table();
        }
        if let Some(r) = &self.ros2 {
            s += &ros2_table(r);
        }
        s
    }
}

/// The bridge's table: each run and the median, both paths.
fn ros2_table(r: &crate::ros2::Ros2Result) -> String {
    let mut s = format!(
        "\nsample to twist at 100 Hz, {} runs of {:.0} s: iceoryx2 (TactileSample -> \
         TwistCommand) beside ROS 2 (BioTacHand -> tactile-ros2 -> tactiled -> TwistStamped); µs\n",
        r.runs.len(),
        r.seconds
    );
    s += "  run  path            p50      p99    p99.9       max  unanswered  bridge CPU  \
          daemon misses\n";
    for (i, run) in r.runs.iter().enumerate() {
        s += &format!(
            "  {:<4} iceoryx2   {}  {:>10}              {:>5}\n",
            i + 1,
            pct(&run.iceoryx2),
            run.iceoryx2_unanswered,
            run.daemon_deadline_misses[0]
        );
        s += &format!(
            "  {:<4} ROS 2      {}  {:>10}  {:>9.1} %  {:>5}\n",
            "",
            pct(&run.ros2),
            run.ros2_unanswered,
            run.bridge_cpu_percent,
            run.daemon_deadline_misses[1]
        );
    }
    s += &format!("  median iceoryx2   {}\n", pct(&r.iceoryx2));
    s += &format!(
        "  median ROS 2      {}              {:>9.1} %\n",
        pct(&r.ros2),
        r.bridge_cpu_percent
    );
    s
}
