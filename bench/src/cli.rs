//! The `tactile-bench` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, SystemTime};

use anyhow::Context;
use clap::{Parser, Subcommand};

use crate::echo::{self, EchoSettings};
use crate::latency::{self, LatencyResult, LatencySettings};
use crate::offline::{self, OfflineSettings};
use crate::peers::{self, PeersSettings};
use crate::report::{Machine, RecorderResult, Report};
use crate::soak::{self, SoakSettings};
use crate::stats::{self, Interval};
use crate::{footprint, jitter, step};

/// Benchmarks of the tactile servo: the servo step, sample-to-command latency across processes
/// against the bare transport's floor, wake-up jitter, the daemon's footprint, and the offline
/// costs. Prints tables; writes JSON and HDR histogram logs to --out. Build the binaries it runs
/// first: `cargo build --release -p tactile-bench -p tactile-daemon -p tactile-hil-sim -p
/// tactile-trainer`.
#[derive(Debug, Parser)]
#[command(name = "tactile-bench", version, about)]
pub struct Cli {
    /// A short run of everything (seconds, for CI): the figures are real but from few samples.
    #[arg(long, global = true)]
    short: bool,
    /// Directory for the JSON report and the HDR logs.
    #[arg(long, global = true, default_value = "target/tactile-bench")]
    out: PathBuf,
    /// Runs of each measurement (default 3; 2 with --short).
    #[arg(long, global = true, value_parser = clap::value_parser!(u32).range(1..=100))]
    runs: Option<u32>,
    /// Where tactiled, tactile-sim and tactile-train are (default: beside this binary).
    #[arg(long, global = true)]
    bin_dir: Option<PathBuf>,
    /// The shipped models (default: ./models, else the checkout's models/).
    #[arg(long, global = true)]
    models: Option<PathBuf>,
    /// What to measure.
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Everything below but the soak, in order (about 14 minutes on 2 cores; about a minute with
    /// --short).
    All,
    /// The servo step with the NJ, NG and LL inverse dynamics, each step timed.
    Step {
        /// Steps per run (default 200,000; 20,000 with --short).
        #[arg(long)]
        steps: Option<u64>,
    },
    /// Sample to command across processes: tactiled against the bare echo waiting as it does (the
    /// floor), the plain event wait's floor and the busy poll's, with every slow answer's cause
    /// and the daemon's RSS and CPU use.
    Latency {
        /// Tactile rates (Hz), comma separated.
        #[arg(long, value_delimiter = ',', default_value = "100,1000",
              value_parser = clap::value_parser!(u32).range(10..=2000))]
        rate: Vec<u32>,
        /// Measured seconds per run (default 60 at 100 Hz, 10 at other rates; 3 and 1 with
        /// --short).
        #[arg(long)]
        seconds: Option<f64>,
        /// Without SCHED_FIFO (the daemon's default asks for it).
        #[arg(long)]
        no_fifo: bool,
        /// The daemon's and its echo's realtime.wait: event, predictive, hybrid or spin (default
        /// tactiled's).
        #[arg(long)]
        wait: Option<tactile_config::WaitMode>,
        /// Their realtime.wake_lead_us (0: wait on the event alone; default tactiled's, or a
        /// seventh of the period when shorter).
        #[arg(long)]
        wake_lead_us: Option<u32>,
        /// Without the event and busy floors (the daemon and its echo only).
        #[arg(long)]
        no_floors: bool,
    },
    /// The flight recorder's cost: pairs of 100 Hz latency runs with tactiled's recorder off and
    /// on (continuous), interleaved; each recording checked for completeness and replayed.
    Recorder {
        /// Measured seconds per run (default 60; 3 with --short).
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// The soak: the closed loop in real time (tactile-sim eval --mode realtime), targets changing
    /// trial after trial, tactiled's recorder on; misses, latency and RSS over time, and the
    /// recording checked for completeness. Not part of `all`.
    Soak {
        /// Minutes of closed loop (default 60; 1 with --short).
        #[arg(long)]
        minutes: Option<f64>,
        /// Seconds per reported window (default 300; 10 with --short).
        #[arg(long)]
        window_s: Option<f64>,
    },
    /// Wake-up jitter of the simulator's clock and the daemon, idle and loaded, with and without
    /// SCHED_FIFO.
    Jitter {
        /// Seconds per run and condition (default 5; 1 with --short).
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Allocations per cycle of the daemon's real-time loop.
    Footprint {
        /// Cycles counted (default 1,000; 200 with --short).
        #[arg(long)]
        cycles: Option<u64>,
    },
    /// Trainer ms per iteration and peak memory, geodesic cost against points, demonstrations'
    /// speed.
    Offline {
        /// Training iterations per run (default 2,000; 100 with --short).
        #[arg(long)]
        iterations: Option<u64>,
    },
    /// Our training step against the same step in JAX, in one invocation: the same losses and
    /// gradients checked first, then ms per iteration (not part of `all`: it makes a Python
    /// environment with pip the first time).
    Peers {
        /// Iterations per timed run (default 2,048; 256 with --short).
        #[arg(long)]
        iterations: Option<u64>,
        /// The Python environment, made when it has no JAX (default target/peers-venv).
        #[arg(long, default_value = "target/peers-venv")]
        venv: PathBuf,
        /// A Python that has JAX, instead of the environment.
        #[arg(long)]
        python: Option<PathBuf>,
    },
    /// Sample to twist through the ROS 2 bridge (tactile-ros2) beside the iceoryx2 path, in one
    /// run: two tactiled alike, one fed over iceoryx2, one through the bridge by this process as
    /// a ROS 2 robot; the bridge's CPU. Not part of `all`.
    Ros2 {
        /// Measured seconds per run (default 60; 3 with --short).
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// The floor's bare echo (started by `latency`).
    #[command(hide = true)]
    Echo {
        /// Service prefix.
        #[arg(long)]
        prefix: String,
        /// Tactile rate (Hz).
        #[arg(long, value_parser = clap::value_parser!(u32).range(10..=2000))]
        rate: u32,
        /// As tactiled's realtime.wait: event, predictive, hybrid or spin.
        #[arg(long, default_value = "hybrid")]
        wait: tactile_config::WaitMode,
        /// As tactiled's realtime.wake_lead_us.
        #[arg(long, default_value_t = 300)]
        wake_lead_us: u32,
        /// SCHED_FIFO at tactiled's default priority.
        #[arg(long)]
        fifo: bool,
    },
}

fn default_models() -> PathBuf {
    let here = PathBuf::from("models");
    if here.join("default.safetensors").is_file() {
        here
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
    }
}

/// Parse the command line and run it.
#[allow(
    clippy::too_many_lines,
    reason = "one match arm per subcommand, each a few lines that hand over to its module."
)]
pub fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    if let Command::Echo {
        prefix,
        rate,
        wait,
        wake_lead_us,
        fifo,
    } = &cli.command
    {
        let defaults = tactile_config::DaemonConfig::default();
        echo::run(&EchoSettings {
            prefix: prefix.clone(),
            period_ns: 1_000_000_000 / u64::from(*rate),
            wait: *wait,
            wake_lead_ns: u64::from(*wake_lead_us) * 1000,
            deadline_periods: defaults.realtime.deadline_periods,
            fifo_priority: fifo.then_some(defaults.realtime.priority),
        })?;
        return Ok(ExitCode::SUCCESS);
    }
    // candle's thread pool (the trainer's code is linked for the geodesics): one thread, as the
    // trainer runs (trainer/src/main.rs).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: before this process starts any thread.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    let short = cli.short;
    let runs = cli.runs.unwrap_or(if short { 2 } else { 3 });
    let bin_dir = match &cli.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()
            .context("this binary's path")?
            .parent()
            .map(Path::to_path_buf)
            .context("this binary's directory")?,
    };
    let models = cli.models.clone().unwrap_or_else(default_models);
    let model = models.join("default.safetensors");
    if !model.is_file() {
        anyhow::bail!(
            "no shipped model at {}; run from the checkout or give --models DIR",
            model.display()
        );
    }
    std::fs::create_dir_all(&cli.out).with_context(|| format!("creating {}", cli.out.display()))?;
    let mut report = Report {
        command: std::env::args().collect(),
        started_unix_s: SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
        short,
        runs,
        machine: Machine::here(),
        step: None,
        latency: Vec::new(),
        recorder: None,
        soak: None,
        jitter: None,
        footprint: None,
        offline: None,
        peers: None,
        ros2: None,
    };
    let started = std::time::Instant::now();
    let progress = |m: &str| {
        eprintln!(
            "tactile-bench [{:.1} s]: {m}",
            started.elapsed().as_secs_f64()
        )
    };
    let all = matches!(cli.command, Command::All);
    let name = match &cli.command {
        Command::All => "all",
        Command::Step { .. } => "step",
        Command::Latency { .. } => "latency",
        Command::Recorder { .. } => "recorder",
        Command::Soak { .. } => "soak",
        Command::Jitter { .. } => "jitter",
        Command::Footprint { .. } => "footprint",
        Command::Offline { .. } => "offline",
        Command::Peers { .. } => "peers",
        Command::Ros2 { .. } => "ros2",
        Command::Echo { .. } => "echo",
    };
    if all || matches!(cli.command, Command::Step { .. }) {
        let steps = match &cli.command {
            Command::Step { steps: Some(n) } => *n,
            _ if short => 20_000,
            _ => 200_000,
        };
        progress("servo step");
        report.step = Some(step::run(&models, steps, runs)?);
    }
    if all || matches!(cli.command, Command::Latency { .. }) {
        let default_wait = tactile_config::DaemonConfig::default().realtime.wait;
        let (rates, seconds, no_fifo, wait, lead, no_floors) = match &cli.command {
            Command::Latency {
                rate,
                seconds,
                no_fifo,
                wait,
                wake_lead_us,
                no_floors,
            } => (
                rate.clone(),
                *seconds,
                *no_fifo,
                wait.unwrap_or(default_wait),
                *wake_lead_us,
                *no_floors,
            ),
            _ => (vec![100, 1000], None, false, default_wait, None, false),
        };
        for rate in rates {
            let secs = seconds.unwrap_or(match (short, rate) {
                (true, 100) => 3.0,
                (true, _) => 1.0,
                (false, 100) => 60.0,
                (false, _) => 10.0,
            });
            let set = LatencySettings {
                rate_hz: rate,
                seconds: secs,
                runs,
                bin_dir: bin_dir.clone(),
                model: model.clone(),
                fifo: !no_fifo,
                settle_seconds: if short { 1.0 } else { 3.0 },
                wait,
                wake_lead_us: lead,
                floors: !no_floors,
                recorder: false,
            };
            let result = latency::run(&set, progress)?;
            write_hdr_log(&cli.out, &result, "")?;
            report.latency.push(result);
        }
    }
    if all || matches!(cli.command, Command::Recorder { .. }) {
        let seconds = match &cli.command {
            Command::Recorder { seconds: Some(s) } => *s,
            _ if short => 3.0,
            _ => 60.0,
        };
        let set = LatencySettings {
            rate_hz: 100,
            seconds,
            runs,
            bin_dir: bin_dir.clone(),
            model: model.clone(),
            fifo: true,
            settle_seconds: if short { 1.0 } else { 3.0 },
            wait: tactile_config::DaemonConfig::default().realtime.wait,
            wake_lead_us: None,
            floors: false,
            recorder: false,
        };
        let (off, on) = latency::run_recorder_pairs(&set, progress)?;
        write_hdr_log(&cli.out, &off, "recorder-off-")?;
        write_hdr_log(&cli.out, &on, "recorder-on-")?;
        report.recorder = Some(RecorderResult { off, on });
    }
    if let Command::Soak { minutes, window_s } = &cli.command {
        let set = SoakSettings {
            minutes: minutes.unwrap_or(if short { 1.0 } else { 60.0 }),
            window_s: window_s.unwrap_or(if short { 10.0 } else { 300.0 }),
            bin_dir: bin_dir.clone(),
            model: model.clone(),
            record_dir: cli.out.join("soak-flight"),
        };
        report.soak = Some(soak::run(&set, progress)?);
    }
    if all || matches!(cli.command, Command::Jitter { .. }) {
        let seconds = match &cli.command {
            Command::Jitter { seconds: Some(s) } => *s,
            _ if short => 1.0,
            _ => 5.0,
        };
        report.jitter = Some(jitter::run(seconds, runs, progress)?);
    }
    if all || matches!(cli.command, Command::Footprint { .. }) {
        let cycles = match &cli.command {
            Command::Footprint { cycles: Some(n) } => *n,
            _ if short => 200,
            _ => 1000,
        };
        progress("footprint: allocations of the real-time loop");
        report.footprint = Some(footprint::run(&model, cycles)?);
    }
    if all || matches!(cli.command, Command::Offline { .. }) {
        let iterations = match &cli.command {
            Command::Offline {
                iterations: Some(n),
            } => *n,
            _ if short => 100,
            _ => 2000,
        };
        let set = OfflineSettings {
            bin_dir: bin_dir.clone(),
            iterations,
            geodesic_points: if short {
                vec![100, 200, 400]
            } else {
                vec![250, 500, 1000, 2000]
            },
            demos_scale: if short { 0.2 } else { 1.0 },
            demos_only: if short { vec![0, 30] } else { Vec::new() },
            runs,
        };
        report.offline = Some(offline::run(&set, progress)?);
    }
    if let Command::Peers {
        iterations,
        venv,
        python,
    } = &cli.command
    {
        let set = PeersSettings {
            iterations: iterations.unwrap_or(if short { 256 } else { 2048 }),
            runs,
            venv: venv.clone(),
            python: python.clone(),
        };
        report.peers = Some(peers::run(&set, progress)?);
    }
    if let Command::Ros2 { seconds } = &cli.command {
        let set = crate::ros2::Ros2Settings {
            seconds: seconds.unwrap_or(if short { 3.0 } else { 60.0 }),
            runs,
            bin_dir: bin_dir.clone(),
            model: model.clone(),
            settle_seconds: if short { 1.0 } else { 3.0 },
        };
        report.ros2 = Some(crate::ros2::run(&set, progress)?);
    }
    print!("{}", report.tables());
    let path = cli.out.join(format!("{name}.json"));
    let json = serde_json::to_string_pretty(&report).context("the report as JSON")?;
    std::fs::write(&path, json + "\n").with_context(|| format!("writing {}", path.display()))?;
    eprintln!("tactile-bench: wrote {}", path.display());
    Ok(ExitCode::SUCCESS)
}

/// `latency-<rate>hz.hlog`: each run's round trips, tagged `tactiled`, `floor`, `event-floor`
/// and `busy-floor` (those measured), one interval per run.
fn write_hdr_log(dir: &Path, r: &LatencyResult, prefix: &str) -> anyhow::Result<()> {
    let length = Duration::from_secs_f64(r.seconds);
    let mut intervals = Vec::new();
    for (i, run) in r.runs.iter().enumerate() {
        let start = length * i as u32;
        // Tags without spaces (the log's format): tactiled, floor, event-floor, busy-floor.
        for (tag, h) in ["tactiled", "floor", "event-floor", "busy-floor"]
            .into_iter()
            .zip(&run.histograms)
            .filter(|(_, h)| !h.is_empty())
        {
            intervals.push(Interval {
                tag,
                start,
                length,
                histogram: h,
            });
        }
    }
    let path = dir.join(format!("{prefix}latency-{}hz.hlog", r.rate_hz));
    stats::write_log(
        &path,
        &format!(
            "tactile-bench latency at {} Hz{}: sample published -> command received, tactiled, the bare echo and the floors",
            r.rate_hz,
            if r.recorder {
                ", flight recorder on"
            } else {
                ""
            }
        ),
        &intervals,
    )?;
    eprintln!("tactile-bench: wrote {}", path.display());
    Ok(())
}
