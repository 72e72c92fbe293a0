//! The `tactiled` command line and start-up; `main` only calls [`run`].

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use anyhow::Context;
use clap::Parser;
use tactile_config::{DaemonConfig, LogLevel, Source};
use tactile_core::dynamics::Method;
use tactile_ipc::ServiceNames;

use crate::control::{Control, ControlPorts, Loaded, load_model_file};
use crate::rt::{Rt, RtPorts, RtRings, RtSettings};
use crate::system;

/// The real-time tactile servo daemon: reads tactile samples and robot state over iceoryx2,
/// runs the learned servo at 100 Hz, publishes twist commands and status. Run it under systemd
/// (daemon/tactiled.service) or in a terminal; stop it with SIGTERM or Ctrl-C, reload its
/// configuration with SIGHUP. Drive it with `tactilectl`.
#[derive(Debug, Parser)]
#[command(name = "tactiled", version, about)]
pub struct Cli {
    /// Configuration file (else $TACTILE_DAEMON_CONFIG, else /etc/tactile/daemon.toml, else
    /// defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Service name prefix (overrides ipc.prefix).
    #[arg(long)]
    prefix: Option<String>,
    /// Model file to load at start-up (overrides model.path).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Print the effective configuration (or the error) and exit.
    #[arg(long)]
    check_config: bool,
    /// Replay a flight recording instead of serving: run its inputs through the same loop with
    /// the recorded models and report whether every output is bit-identical (exit 0) or the
    /// first divergence (exit 1). With --model, replay under that model instead and write a
    /// comparison (see --out).
    #[arg(long, value_name = "FILE")]
    replay: Option<PathBuf>,
    /// With --replay --model: the directory for compare.csv (drawn by `tactile-train plot-replay`).
    #[arg(long, value_name = "DIR", default_value = "replay-compare")]
    out: PathBuf,
}

/// `tactiled --replay FILE [--model M]`.
fn run_replay(file: &std::path::Path, cli: &Cli) -> anyhow::Result<ExitCode> {
    let other = cli.model.as_deref();
    let (report, comparison) = match crate::replay::replay(file, other) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("tactiled: cannot replay {}: {e}", file.display());
            return Ok(ExitCode::from(2));
        }
    };
    print!("{}", crate::replay::report_text(file, &report, other));
    if other.is_some() {
        let ((lin_mean, lin_max), (ang_mean, ang_max)) = crate::replay::differences(&comparison);
        println!(
            "  twist difference: linear mean {:.3} mm/s, max {:.3} mm/s; angular mean {:.4} rad/s, max {:.4} rad/s",
            lin_mean * 1e3,
            lin_max * 1e3,
            ang_mean,
            ang_max
        );
        match crate::replay::write_comparison(&cli.out, &comparison) {
            Ok(files) => {
                for f in &files {
                    println!("  wrote {}", f.display());
                }
                if let Some(csv) = files.first() {
                    println!("  its figure: tactile-train plot-replay {}", csv.display());
                }
            }
            Err(e) => {
                eprintln!("tactiled: comparison not written: {e}");
                return Ok(ExitCode::from(2));
            }
        }
        return Ok(ExitCode::SUCCESS);
    }
    Ok(if report.identical() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn effective(cli: &Cli) -> anyhow::Result<(DaemonConfig, Option<PathBuf>)> {
    let (mut cfg, source) = tactile_config::resolve::<DaemonConfig>(cli.config.as_deref())?;
    if let Some(p) = &cli.prefix {
        cfg.ipc.prefix = p.clone();
    }
    if let Some(m) = &cli.model {
        cfg.model.path = Some(m.clone());
    }
    let set_by_file = std::mem::take(&mut cfg.servo.set_by_file);
    let mut cfg: DaemonConfig = tactile_config::parse(
        &tactile_config::to_toml(&cfg),
        "<configuration with command-line overrides>",
    )?;
    // The printed configuration has every key: which ones the file set is the file's.
    cfg.servo.set_by_file = set_by_file;
    let path = match source {
        Source::File { path, .. } => Some(path),
        Source::Defaults => None,
    };
    Ok((cfg, path))
}

fn init_logging(level: LogLevel) {
    use tracing_subscriber::prelude::*;
    // iceoryx2's own log: errors only (it warns on every start that no iceoryx2 config file
    // exists, which is how this project runs); IOX2_LOG_LEVEL overrides.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let name = match level {
        LogLevel::Error => "error",
        LogLevel::Warn => "warn",
        LogLevel::Info => "info",
        LogLevel::Debug => "debug",
        LogLevel::Trace => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(name));
    // Under systemd, stderr is connected to the journal (JOURNAL_STREAM): log to journald
    // natively, with levels and fields; otherwise plain lines on stderr.
    let journald = std::env::var_os("JOURNAL_STREAM")
        .is_some()
        .then(|| tracing_journald::layer().ok())
        .flatten();
    let registry = tracing_subscriber::registry().with(filter);
    let _ = match journald {
        Some(layer) => registry.with(layer).try_init(),
        None => registry
            .with(
                tracing_subscriber::fmt::layer()
                    .with_writer(std::io::stderr)
                    .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr())),
            )
            .try_init(),
    };
}

/// A thread that reports a stuck control thread: an error when its heartbeat is older than
/// `timeout_ns` (the loop has then disabled servoing by itself), and when it turns again.
fn watch_control(
    beat: Arc<AtomicU64>,
    timeout_ns: u64,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("tactiled-watch".into())
        .spawn(move || {
            let mut stuck = false;
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(std::time::Duration::from_millis(100));
                let age =
                    tactile_ipc::clock::monotonic_ns().saturating_sub(beat.load(Ordering::Relaxed));
                if !stuck && age > timeout_ns {
                    stuck = true;
                    tracing::error!(
                        stuck_ms = age / 1_000_000,
                        "the control thread is not answering: the loop has disabled servoing \
                         (zero twist); the systemd watchdog is no longer pinged"
                    );
                } else if stuck && age <= timeout_ns {
                    stuck = false;
                    tracing::warn!(
                        "the control thread answers again; servoing stays disabled until enabled"
                    );
                }
            }
        })
        .context("starting the control watch thread")
}

/// The real-time thread's stack. Locked whole by `mlockall(MCL_CURRENT)`, so it counts whole in
/// the RSS (the default is 2 MiB). Each size is several times the thread's measured high-water
/// mark in its build (the stack mapping's RSS with `lock_memory = false`, through start-up,
/// calibration, a requested and a fault dump of the flight recorder; unoptimised, every
/// temporary has its own slot: a 512 KiB stack overflowed in the debug build). The marks:
/// docs/EXPERIMENTS.md, "2026-12-16, after commit d892a16: the RSS, the recorder's code and the
/// loop's stack".
const RT_STACK: usize = if cfg!(debug_assertions) {
    4 << 20
} else {
    1 << 20
};

/// How the real-time thread's start went, sent once to the main thread.
enum RtStart {
    /// Running with everything the configuration asked for.
    Ready,
    /// Running without some of it (SCHED_FIFO refused, memory not locked, ...): each why.
    Degraded(Vec<system::Refused>),
    /// Not running: why.
    Failed(String),
}

/// What the real-time thread is started with.
struct RtSpawn {
    cfg: tactile_config::RealtimeSection,
    names: ServiceNames,
    settings: RtSettings,
    rings: RtRings,
    progress: Arc<AtomicU64>,
    beat: Arc<AtomicU64>,
    control_timeout_ns: u64,
    params: tactile_core::servo::ServoParams,
    model: Option<(Box<tactile_core::model::Model>, [u8; 32])>,
    flight: Option<crate::recorder::FlightTx>,
}

impl RtSpawn {
    /// The real-time thread's body: scheduling and memory as configured (what the system
    /// refuses is reported, not fatal), the ports, then the loop until `stop`.
    fn run(
        self,
        ready: std::sync::mpsc::Sender<RtStart>,
        stop: &AtomicBool,
    ) -> Result<(), crate::rt::RtError> {
        let mut missing = Vec::new();
        if let Some(cpu) = self.cfg.cpu
            && let Err(e) = system::pin_to_cpu(cpu)
        {
            missing.push(e);
        }
        if self.cfg.sched_fifo
            && let Err(e) = system::sched_fifo(self.cfg.priority)
        {
            missing.push(e);
        }
        let _ = tactile_ipc::clock::precise_timers();
        let ports = match RtPorts::open(&self.names) {
            Ok(p) => p,
            Err(e) => {
                let _ = ready.send(RtStart::Failed(e.to_string()));
                return Err(e);
            }
        };
        if self.cfg.lock_memory
            && let Err(e) = system::lock_memory()
        {
            missing.push(e);
        }
        let _ = ready.send(if missing.is_empty() {
            RtStart::Ready
        } else {
            RtStart::Degraded(missing)
        });
        let mut rt = Rt::new(
            ports,
            self.settings,
            self.rings,
            self.progress,
            self.params,
            self.model,
        )
        .with_control_watch(self.beat, self.control_timeout_ns);
        if let Some(tx) = self.flight {
            rt = rt.with_recorder(tx);
        }
        rt.run(stop)
    }
}

/// The model of `model.path`, if one is configured.
fn startup_model(cfg: &DaemonConfig, method: Option<Method>) -> anyhow::Result<Option<Loaded>> {
    match &cfg.model.path {
        Some(p) => {
            let loaded = load_model_file(p, method)?;
            tracing::info!(path = %p.display(), "model loaded");
            Ok(Some(loaded))
        }
        None => {
            tracing::warn!(
                "no model configured (model.path): the servo stays idle until `tactilectl model load` or `tactile-train publish`"
            );
            Ok(None)
        }
    }
}

/// The stop flag (SIGTERM, SIGINT) and the reload flag (SIGHUP).
fn signal_flags() -> anyhow::Result<(Arc<AtomicBool>, Arc<AtomicBool>)> {
    let stop = Arc::new(AtomicBool::new(false));
    let reload = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    signal_hook::flag::register(signal_hook::consts::SIGHUP, Arc::clone(&reload))
        .context("installing the SIGHUP handler")?;
    Ok((stop, reload))
}

/// The configuration `--check-config` asks about: printed (exit 0) or refused (exit 2); `None`
/// to run the daemon with it.
fn configuration(cli: &Cli) -> anyhow::Result<Result<(DaemonConfig, Option<PathBuf>), ExitCode>> {
    match effective(cli) {
        Ok(c) if cli.check_config => {
            print!("{}", tactile_config::to_toml(&c.0));
            Ok(Err(ExitCode::SUCCESS))
        }
        Ok(c) => Ok(Ok(c)),
        Err(e) if cli.check_config => {
            eprintln!("tactiled: configuration refused: {e:#}");
            Ok(Err(ExitCode::from(2)))
        }
        Err(e) => Err(e),
    }
}

/// Wait for the real-time thread's start: running (with what the system refused logged), or
/// why it could not.
fn wait_for_loop(ready: &std::sync::mpsc::Receiver<RtStart>) -> anyhow::Result<()> {
    match ready.recv() {
        Ok(RtStart::Ready) => {
            tracing::info!(
                "real-time loop running with SCHED_FIFO and locked memory as configured"
            );
            Ok(())
        }
        Ok(RtStart::Degraded(missing)) => {
            let missing: Vec<String> = missing.iter().map(ToString::to_string).collect();
            tracing::warn!("real-time loop running without: {}", missing.join("; "));
            Ok(())
        }
        Ok(RtStart::Failed(e)) => anyhow::bail!("the real-time loop could not start: {e}"),
        Err(_) => anyhow::bail!("the real-time loop stopped during start-up"),
    }
}

/// Parse the command line, start the two threads, run until SIGTERM.
#[allow(
    clippy::too_many_lines,
    reason = "one sequence on purpose: the order is the daemon's start-up contract (rings, then \
              the loop, which locks its memory, then the recorder's writer, then the control \
              thread, then READY=1; on SIGTERM the control thread, the loop and the writer stop \
              in that order), and reads best in one place"
)]
pub fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    if let Some(file) = &cli.replay {
        return run_replay(file, &cli);
    }
    let (cfg, config_path) = match configuration(&cli)? {
        Ok(c) => c,
        Err(code) => return Ok(code),
    };
    init_logging(cfg.logging.level);
    let names = ServiceNames::new(&cfg.ipc.prefix)?;
    tactile_ipc::clean_dead_nodes();
    let method = cfg.model.inverse_dynamics;
    let model = startup_model(&cfg, method)?;
    let (stop, reload) = signal_flags()?;

    let (rt_rings, control_rings) = RtRings::new();
    let progress = Arc::new(AtomicU64::new(0));
    // The control thread's heartbeat, which the loop watches (and the watch thread reports).
    let beat = Arc::new(AtomicU64::new(0));
    let control_timeout_ns = u64::from(cfg.realtime.control_timeout_ms) * 1_000_000;
    let settings = RtSettings::from_config(&cfg);
    if settings.driver_clock {
        tracing::warn!(
            "realtime.clock = \"driver\": sample deadlines are counted in the driver's time \
             stamps, and a driver that stops sending is not a fault; for lockstep simulation only, \
             never for real hardware"
        );
    }
    // The flight recorder: its rings now (the loop locks them with its memory), its writer
    // thread once the loop runs (not locked), stopped after the loop so that it writes all the
    // loop sent.
    let writer_stop = Arc::new(AtomicBool::new(false));
    let (flight_tx, flight_control, flight_writer) = match cfg.recorder.mode {
        tactile_config::RecorderMode::Off => (None, None, None),
        _ => {
            let p = crate::recorder::prepare(&cfg, settings.rules()).map_err(anyhow::Error::msg)?;
            if let Some(l) = &model {
                p.control.model(l.hash, &l.model);
            }
            (Some(p.tx), Some(p.control), Some(p.writer))
        }
    };
    let spawn = RtSpawn {
        cfg: cfg.realtime.clone(),
        names: names.clone(),
        params: cfg
            .servo
            .params_for(
                settings.period_ns as f64 * 1e-9,
                method,
                model.as_ref().and_then(|l| l.model.meta.servo.as_ref()),
            )
            .0,
        settings,
        rings: rt_rings,
        progress: Arc::clone(&progress),
        beat: Arc::clone(&beat),
        control_timeout_ns,
        model: model.as_ref().map(|l| (Box::new(l.model.clone()), l.hash)),
        flight: flight_tx,
    };
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<RtStart>();
    let rt_stop = Arc::clone(&stop);
    let rt = std::thread::Builder::new()
        .name("tactiled-rt".into())
        .stack_size(RT_STACK)
        .spawn(move || spawn.run(ready_tx, &rt_stop))
        .context("starting the real-time thread")?;
    wait_for_loop(&ready_rx)?;
    // The loop runs and has locked its memory: the recorder's writer may start.
    let flight_writer = match flight_writer {
        Some(w) => {
            let handle = w
                .start(Arc::clone(&writer_stop))
                .map_err(anyhow::Error::msg)?;
            tracing::info!(mode = ?cfg.recorder.mode, dir = %cfg.recorder.dir.display(), "flight recorder on");
            Some(handle)
        }
        None => None,
    };

    let ports = ControlPorts::open(&names)?;
    let control = Control::new(
        cfg.clone(),
        config_path,
        ports,
        control_rings,
        model,
        Arc::clone(&progress),
    )?;
    let control = control.with_heartbeat(Arc::clone(&beat));
    let mut control = match flight_control {
        Some(f) => control.with_recorder(f),
        None => control,
    };
    let watch = watch_control(Arc::clone(&beat), control_timeout_ns, Arc::clone(&stop))?;
    let _ = sd_notify::notify(
        false,
        &[
            sd_notify::NotifyState::Ready,
            sd_notify::NotifyState::Status("serving"),
        ],
    );
    tracing::info!(prefix = %cfg.ipc.prefix, "tactiled ready");
    let served = control.run(&stop, &reload);
    stop.store(true, Ordering::Relaxed);
    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Stopping]);
    let _ = watch.join();
    let looped = rt
        .join()
        .map_err(|_| anyhow::anyhow!("the real-time thread panicked"))?;
    writer_stop.store(true, Ordering::Relaxed);
    if let Some(w) = flight_writer
        && w.join().is_err()
    {
        tracing::error!("the flight recorder's thread panicked");
    }
    served?;
    looped?;
    if let Some(rss) = system::rss_bytes() {
        tracing::info!(
            rss_mb = rss as f64 / 1e6,
            "tactiled stopped (zero twist sent)"
        );
    }
    Ok(ExitCode::SUCCESS)
}
