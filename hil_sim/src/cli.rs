//! The `tactile-sim` command line; `main` only calls [`run`].

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::{Parser, Subcommand, ValueEnum};
use tactile_config::condition::Condition;
use tactile_config::{SimConfig, SimMode, SkinGeometry};
use tactile_core::dynamics::Method;
use tactile_ipc::{ControlStatus, ServiceNames, SimControlKind, SimControlRequest};
use tactile_recording::{DemoSegment, Header, Motion as RecMotion, Record, Writer};

use crate::demo::{self, Event, Motion, N_DEMOS};
use crate::eval;
use crate::serve::{self, Limits};
use crate::skin::{self, Skin};
use crate::world::World;

/// Hardware-in-the-loop simulator: a BioTac (or a dome or pad skin) on a Barrett WAM touching a
/// drawer handle, serving the same iceoryx2 services a real driver would.
#[derive(Debug, Parser)]
#[command(name = "tactile-sim", version, about)]
pub struct Cli {
    /// Configuration file (else $TACTILE_SIM_CONFIG, else /etc/tactile/sim.toml, else defaults).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Skin geometry (overrides skin.geometry).
    #[arg(long, global = true)]
    geometry: Option<Geometry>,
    /// A sensor description file to build the skin from instead of a built-in geometry
    /// (sensors/README.md; overrides skin.sensor).
    #[arg(long, global = true, value_name = "FILE", conflicts_with = "geometry")]
    sensor: Option<PathBuf>,
    /// Seed of every random choice (overrides sim.seed).
    #[arg(long, global = true)]
    seed: Option<u64>,
    /// Service name prefix (overrides ipc.prefix).
    #[arg(long, global = true)]
    prefix: Option<String>,
    /// A sensor condition laid over `[skin]`: a name of config/conditions/ (built in: benign,
    /// warmup, noise3x, spikes, unit, creep, dead, stuck, noisy-electrode, open) or a file of
    /// that form. Example: `tactile-sim --condition warmup eval --trials 100`
    #[arg(long, global = true, value_name = "NAME|FILE")]
    condition: Option<String>,
    /// A `[skin]` setting, `KEY=VALUE` (repeatable; after --condition), e.g. `--skin
    /// failed_electrode=7`.
    #[arg(long, global = true, value_name = "KEY=VALUE")]
    skin: Vec<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Geometry {
    Biotac,
    Dome,
    Pad,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Mode {
    Realtime,
    Lockstep,
}

impl From<Mode> for SimMode {
    fn from(m: Mode) -> Self {
        match m {
            Mode::Realtime => SimMode::Realtime,
            Mode::Lockstep => SimMode::Lockstep,
        }
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Write the demonstration set to an MCAP recording, faster than real time.
    Demos {
        /// Output file (.mcap).
        #[arg(long)]
        out: PathBuf,
        /// Contact time per demonstration relative to the paper's (1 = about 55,000 in-contact
        /// samples over the set).
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// Only these demonstrations (indices 0..49, comma separated); default all.
        #[arg(long, value_delimiter = ',')]
        only: Vec<u32>,
    },
    /// Serve the simulator live over iceoryx2 until Ctrl-C (or a limit).
    Run {
        /// Clock (overrides sim.mode).
        #[arg(long)]
        mode: Option<Mode>,
        /// Stop after this much simulated time (s).
        #[arg(long)]
        seconds: Option<f64>,
        /// Stop after this many tactile samples.
        #[arg(long)]
        samples: Option<u64>,
        /// Move the arm through these demonstrations of the set from the start (indices 0..48,
        /// comma separated, ranges as 0-9), one after another, standing in for a person who
        /// moves the arm by hand: record them live with `tactile-train record --sensor FILE`.
        /// Twist commands are ignored until they end; then the simulator serves on.
        #[arg(long, value_name = "LIST")]
        demo: Option<String>,
        /// Contact time per demonstration of --demo relative to the paper's.
        #[arg(long, default_value_t = 1.0, requires = "demo")]
        scale: f64,
    },
    /// Write the built-in skins as sensor description files (NAME.toml and NAME.stl for the
    /// biotac, dome and pad) into DIR: the files shipped in sensors/.
    SensorFiles {
        /// Directory to write into (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
    /// Send one request to a running simulator's control service and print the answer.
    Ctl {
        #[command(subcommand)]
        request: CtlRequest,
        /// Give up after this many milliseconds without an answer.
        #[arg(long, default_value_t = 2000)]
        timeout_ms: u64,
    },
    /// The learned servo in closed loop: start this simulator, tactiled with MODEL and
    /// tactilectl as separate processes, run seeded trials (capture a target contact, move the
    /// finger elsewhere, servo) and score them from ground truth. Example:
    /// `tactile-sim eval --trials 100 --json`
    Eval {
        /// Trials (even: rotation targets, odd: translation targets).
        #[arg(long, default_value_t = 20)]
        trials: u32,
        /// The model tactiled runs.
        #[arg(long, default_value = "models/default.safetensors")]
        model: PathBuf,
        /// Inverse dynamics instead of the model's own.
        #[arg(long, value_parser = PossibleValuesParser::new(Method::NAMES).try_map(|s| s.parse::<Method>()))]
        inverse_dynamics: Option<Method>,
        /// Clock of the simulator: lockstep (as fast as the loop runs, deterministic) or real
        /// time (as on hardware).
        #[arg(long, default_value = "lockstep")]
        mode: Mode,
        /// Servo time per trial (s of simulated time).
        #[arg(long, default_value_t = 10.0)]
        timeout: f64,
        /// Success tolerance on the contact point (mm).
        #[arg(long, default_value_t = 2.0)]
        tolerance_mm: f64,
        /// Success also needs the trial to end still: the true contact moving less than this
        /// over the trial's last `--hold-window` seconds (mm).
        #[arg(long, default_value_t = 0.2)]
        still_mm: f64,
        /// The closing window over which holding still is measured (s of simulated time).
        #[arg(long, default_value_t = 3.0)]
        hold_window: f64,
        /// Off contact at the start of each trial, after the arm's reset, for this long (s of
        /// simulated time): the finger in free space between two targets, as when a person
        /// works through a list of them (from 0.7 s, 20 + 50 samples at 100 Hz, the daemon
        /// re-tares there, `servo.auto_tare`; the default is too short for it).
        #[arg(long, default_value_t = 0.05, value_name = "S")]
        rest: f64,
        /// Push the finger back to the trial's start contact this long after enabling (s),
        /// the servo still enabled, and run on for the timeout from there: is it servoed back
        /// and does it settle again?
        #[arg(long, value_name = "S")]
        disturb_at: Option<f64>,
        /// Success tolerance on the finger's orientation (rad) for the targets the contact point
        /// cannot tell apart: the pad's rotation (yaw) targets.
        #[arg(long, default_value_t = 0.1)]
        tolerance_rad: f64,
        /// Print JSON (trials and summaries) instead of the table.
        #[arg(long)]
        json: bool,
        /// Write every servo cycle (daemon status with the ground truth of its sample) to this
        /// file as JSON lines.
        #[arg(long)]
        trace: Option<PathBuf>,
        /// Run the daemon under test with its flight recorder on (continuous), writing into this
        /// directory (replay a file with `tactiled --replay FILE`).
        #[arg(long, value_name = "DIR")]
        record: Option<PathBuf>,
        /// Draw into this directory a figure per trial (`trial-NNN.png`: the contact and latent
        /// errors over time, the contact point's path on the skin) and `summary.png` (success by
        /// motion, errors before and after, time to converge).
        #[arg(long, value_name = "DIR")]
        plot: Option<PathBuf>,
        /// Run the daemon under test with SCHED_FIFO and locked memory, as its configuration's
        /// defaults ask (otherwise both are off, for machines that refuse them).
        #[arg(long)]
        fifo: bool,
        /// A `[servo]` setting of the daemon under test, `KEY=VALUE` (repeatable), e.g.
        /// `--servo pressure_weight=1`; tactiled checks it as it checks its configuration.
        #[arg(long, value_name = "KEY=VALUE")]
        servo: Vec<String>,
        /// The servo under test: tactiled (the learned one, with MODEL) or geometry (the
        /// geometry-aware servo of `tactile-sim oracle`, which reads ground truth: the upper
        /// bound).
        #[arg(long, default_value = "tactiled")]
        controller: Controller,
        /// Start nothing: evaluate the simulator and tactiled already running under --prefix
        /// (a live system, its model published with `tactile-train publish`), in its clock;
        /// give the running simulator's --geometry or --sensor (the trials' places come from
        /// the skin).
        #[arg(long, conflicts_with_all = ["record", "fifo", "servo", "inverse_dynamics"])]
        attach: bool,
        /// With --attach: the servo (tactiled) runs under this prefix, not the simulator's:
        /// something carries the simulator's streams to it, as `tactile-ros2` and a ROS 2 robot
        /// do (docs/HARDWARE.md, "With ROS 2"). Its statuses are paired with the simulator's
        /// samples by time stamp (real time only).
        #[arg(long, requires = "attach", value_name = "PREFIX")]
        servo_prefix: Option<String>,
        /// How each trial's target is given: `capture` (touch it, `tactilectl target
        /// capture`) or `by-place` (name its true place and pressure, `tactilectl target at U
        /// V --pressure P`, which the model's place map turns into a latent state; the daemon
        /// never feels the target).
        #[arg(long, default_value = "capture", value_parser = ["capture", "by-place"])]
        targets: String,
    },
    /// The geometry-aware servo, the upper bound of `eval`: serves tactiled's twist, status and
    /// control services from the simulator's ground truth (true contact point, normal, force)
    /// until Ctrl-C. Only a simulator has that truth; no model is used.
    Oracle,
    /// Print the effective configuration (every key, defaults included).
    Config,
}

/// The servo `eval` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Controller {
    /// tactiled with the learned model.
    Tactiled,
    /// The geometry-aware servo (ground truth).
    Geometry,
}

#[derive(Debug, Subcommand)]
enum CtlRequest {
    /// Status and ground truth.
    Status,
    /// Back to the initial joints.
    Reset,
    /// Put skin location (u, v) on the handle with a force (N).
    PlaceContact {
        /// Skin coordinate u (see hil_sim/README.md).
        #[arg(allow_hyphen_values = true)]
        u: f64,
        /// Skin coordinate v.
        #[arg(allow_hyphen_values = true)]
        v: f64,
        /// Normal force (N).
        force: f64,
    },
    /// Move the finger to a position (m, base frame) with the rotation "identity" (finger along
    /// base x, pad down).
    PlacePose {
        /// The position `X Y Z` (m).
        #[arg(required = true, num_args = 3, value_names = ["X", "Y", "Z"], allow_hyphen_values = true)]
        position: Vec<f64>,
    },
    /// Run demonstration N of the set.
    Demo {
        /// Index, 0..49.
        index: u32,
    },
    /// Stop a running demonstration.
    StopDemo,
}

/// Parse the command line and run it.
#[allow(
    clippy::too_many_lines,
    reason = "one match arm per subcommand, each a few lines that hand over to its module."
)]
pub fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    init_logging();
    let cfg = effective_config(&cli)?;
    if let Some(name) = &cli.condition {
        let c = Condition::load(name)?;
        eprintln!(
            "tactile-sim: sensor condition {}: {}",
            c.name, c.description
        );
    }
    match &cli.command {
        Command::Config => {
            print!("{}", tactile_config::to_toml(&cfg));
            Ok(ExitCode::SUCCESS)
        }
        Command::Oracle => {
            crate::oracle::serve(&cfg)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Demos { out, scale, only } => demos(&cfg, out, *scale, only),
        Command::SensorFiles { out } => sensor_files(out),
        Command::Run {
            mode,
            seconds,
            samples,
            demo,
            scale,
        } => {
            let plan = serve::DemoPlan {
                indices: match demo {
                    Some(list) => demo_list(list)?,
                    None => Vec::new(),
                },
                scale: *scale,
            };
            let mut cfg = cfg.clone();
            if let Some(m) = mode {
                cfg.sim.mode = SimMode::from(*m);
            }
            let stop = Arc::new(AtomicBool::new(false));
            for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
                signal_hook::flag::register(sig, Arc::clone(&stop))
                    .context("installing signal handlers")?;
            }
            let report = serve::run(
                &cfg,
                &stop,
                Limits {
                    max_samples: *samples,
                    max_seconds: *seconds,
                },
                &plan,
            )?;
            println!(
                "tactile-sim: {} samples, {} ticks, {} commands ({} refused), {} watchdog trips, \
                 {} lockstep timeouts, {} overruns, tactile jitter p50 {} us p99 {} us max {} us, \
                 {} control requests",
                report.samples,
                report.ticks,
                report.commands,
                report.refused_commands,
                report.watchdog_trips,
                report.lockstep_timeouts,
                report.overruns,
                report.jitter_ns[0] / 1000,
                report.jitter_ns[1] / 1000,
                report.jitter_ns[2] / 1000,
                report.control_requests
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Ctl {
            request,
            timeout_ms,
        } => ctl(&cfg, request, Duration::from_millis(*timeout_ms)),
        Command::Eval {
            trials,
            model,
            inverse_dynamics,
            mode,
            timeout,
            tolerance_mm,
            still_mm,
            hold_window,
            rest,
            disturb_at,
            tolerance_rad,
            json,
            trace,
            record,
            plot,
            fifo,
            servo,
            controller,
            attach,
            servo_prefix,
            targets,
        } => {
            let mut sim = cfg.clone();
            sim.sim.mode = SimMode::from(*mode);
            let skin = Skin::from_config(&sim).map_err(anyhow::Error::msg)?;
            let opts = eval::EvalOptions {
                ranges: skin.ranges(),
                planar: skin.is_planar(),
                trials: *trials,
                seed: cfg.sim.seed,
                model: model.clone(),
                inverse_dynamics: *inverse_dynamics,
                timeout_s: *timeout,
                tolerance_mm: *tolerance_mm,
                hold: eval::HoldRule {
                    window_s: *hold_window,
                    still_mm: *still_mm,
                },
                disturb_at_s: *disturb_at,
                rest_s: *rest,
                tolerance_rad: *tolerance_rad,
                sim,
                trace: trace.clone(),
                record: record.clone(),
                plot: plot.clone(),
                fifo: *fifo,
                geometry_aware: *controller == Controller::Geometry,
                attach: *attach,
                servo_prefix: servo_prefix.clone(),
                by_place: targets == "by-place",
                servo: servo
                    .iter()
                    .map(|kv| match kv.split_once('=') {
                        Some((k, v)) if !k.trim().is_empty() && !v.trim().is_empty() => {
                            Ok(format!("{} = {}", k.trim(), v.trim()))
                        }
                        _ => bail!("--servo {kv:?}: expected KEY=VALUE, e.g. pressure_weight=1"),
                    })
                    .collect::<anyhow::Result<_>>()?,
            };
            eval(&opts, *json)
        }
    }
}

/// `0,3,5-9` as the indices 0, 3, 5, 6, 7, 8, 9 (checked against the set by `serve::run`).
fn demo_list(list: &str) -> anyhow::Result<Vec<u32>> {
    let mut out = Vec::new();
    for part in list.split(',').map(str::trim) {
        let bad =
            || anyhow::anyhow!("--demo {list:?}: {part:?} is not an index or a range like 0-9");
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (u32, u32) = (
                    a.trim().parse().map_err(|_| bad())?,
                    b.trim().parse().map_err(|_| bad())?,
                );
                if a > b || b - a > 1000 {
                    return Err(bad());
                }
                out.extend(a..=b);
            }
            None => out.push(part.parse().map_err(|_| bad())?),
        }
    }
    Ok(out)
}

fn sensor_files(out: &std::path::Path) -> anyhow::Result<ExitCode> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for g in [SkinGeometry::Biotac, SkinGeometry::Dome, SkinGeometry::Pad] {
        let (toml, stl) = crate::sensor_files::files(g).map_err(anyhow::Error::msg)?;
        let name = skin::geometry_name(g);
        for (path, bytes) in [
            (out.join(format!("{name}.toml")), toml.into_bytes()),
            (out.join(format!("{name}.stl")), stl),
        ] {
            std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
            println!("{}", path.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn eval(opts: &eval::EvalOptions, json: bool) -> anyhow::Result<ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    eprintln!(
        "tactile-sim eval: {} trials of {} s with {}{}, {} clock; Ctrl-C stops and prints the \
         trials finished",
        opts.trials,
        opts.timeout_s,
        if opts.attach {
            format!("the running servo under {:?}", opts.sim.ipc.prefix)
        } else if opts.geometry_aware {
            "the geometry-aware servo (ground truth, tactile-sim oracle)".to_owned()
        } else {
            format!("{}", opts.model.display())
        },
        opts.inverse_dynamics
            .map_or_else(String::new, |m| format!(" ({m})")),
        if opts.attach {
            "the running simulator's".to_owned()
        } else {
            format!("{:?}", opts.sim.sim.mode)
        }
    );
    let trials = eval::evaluate(opts, &stop, |t| {
        eprintln!(
            "trial {:>3} {:<11} {:>6.2} mm -> {:>6.2} mm  settled {}  travel {:.2} mm  {}",
            t.index,
            t.motion,
            t.start_error_mm,
            t.final_error_mm,
            t.holding
                .settled_s
                .map_or_else(|| "-".to_owned(), |s| format!("{s:.2} s")),
            t.holding.travel_mm,
            match (t.success, t.reached) {
                (true, _) => "ok",
                (false, true) => "failed (reached, not still)",
                (false, false) => "failed",
            }
        );
    })?;
    let interrupted = stop.load(std::sync::atomic::Ordering::Relaxed);
    if json {
        let mut v = serde_json::json!({
                "controller": if opts.geometry_aware { "geometry" } else { "tactiled" },
                "model": (!opts.geometry_aware).then_some(&opts.model),
                "inverse_dynamics": opts.inverse_dynamics,
                "geometry": opts.sim.skin.geometry,
                "seed": opts.seed,
                "timeout_s": opts.timeout_s,
                "tolerance_mm": opts.tolerance_mm,
                "hold": opts.hold,
                "tolerance_rad": opts.tolerance_rad,
                "targets": if opts.by_place { "by-place" } else { "capture" },
                "interrupted": interrupted,
                "summary": eval::summarize(&trials),
                "trials": trials,
        });
        if let Some(sensor) = &opts.sim.skin.sensor {
            // A sensor file's skin: its file instead of the built-in geometry's name.
            v["geometry"] = serde_json::Value::Null;
            v["sensor"] = serde_json::json!(sensor);
        }
        println!("{v}");
    } else {
        print!("{}", eval::table(&trials, opts));
    }
    Ok(if interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

fn init_logging() {
    // iceoryx2's own log: errors only (it warns on every start that no iceoryx2 config file
    // exists, which is how this project runs); IOX2_LOG_LEVEL overrides.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let filter = tracing_subscriber::EnvFilter::try_from_env("TACTILE_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// The configuration file with the command line's overrides, validated again as a whole.
fn effective_config(cli: &Cli) -> anyhow::Result<SimConfig> {
    let (mut cfg, _source) = tactile_config::resolve::<SimConfig>(cli.config.as_deref())?;
    if let Some(g) = cli.geometry {
        cfg.skin.geometry = match g {
            Geometry::Biotac => SkinGeometry::Biotac,
            Geometry::Dome => SkinGeometry::Dome,
            Geometry::Pad => SkinGeometry::Pad,
        };
    }
    if let Some(p) = &cli.sensor {
        // Absolute, so that the processes `eval` starts find it from any directory.
        cfg.skin.sensor = Some(std::path::absolute(p).unwrap_or_else(|_| p.clone()));
    }
    if let Some(s) = cli.seed {
        cfg.sim.seed = s;
    }
    if let Some(p) = &cli.prefix {
        cfg.ipc.prefix = p.clone();
    }
    let cfg: SimConfig = tactile_config::parse(
        &tactile_config::to_toml(&cfg),
        "<configuration with command-line overrides>",
    )?;
    Ok(match &cli.condition {
        Some(name) => Condition::load(name)?.apply(&cfg, &cli.skin)?,
        None if cli.skin.is_empty() => cfg,
        None => tactile_config::condition::apply_skin_overrides(&cfg, &cli.skin)?,
    })
}

fn demos(
    cfg: &SimConfig,
    out: &std::path::Path,
    scale: f64,
    only: &[u32],
) -> anyhow::Result<ExitCode> {
    if !(scale.is_finite() && scale > 0.0 && scale <= 10.0) {
        bail!("--scale {scale} is out of range; allowed 0 < scale <= 10 (1 = paper scale)");
    }
    if let Some(bad) = only.iter().find(|i| **i >= N_DEMOS) {
        bail!(
            "--only {bad}: there is no such demonstration; the set has {N_DEMOS}, numbered from 0"
        );
    }
    let indices: Vec<u32> = if only.is_empty() {
        (0..N_DEMOS).collect()
    } else {
        only.to_vec()
    };
    let mut world = World::new(cfg)?;
    // Start above the first demonstration's area, like a person who has just grabbed the arm.
    let header = demos_header(cfg, world.skin(), scale, &indices);
    let mut writer = Writer::create(out, &header)
        .with_context(|| format!("creating the recording {}", out.display()))?;
    let started = Instant::now();
    let stats = write_demos(&mut world, &indices, scale, cfg.sim.seed, &mut writer)?;
    writer
        .finish()
        .with_context(|| format!("finishing the recording {}", out.display()))?;
    let wall = started.elapsed().as_secs_f64();
    let size = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    println!(
        "tactile-sim demos: {} demonstrations, {} tactile samples ({} in contact), {} robot states, \
         {:.1} s simulated in {:.2} s ({:.0}x real time); tracking error max {:.2} mm / {:.3} rad; \
         {} ({:.1} MB)",
        stats.demos,
        stats.tactile_samples,
        stats.contact_samples,
        stats.robot_states,
        stats.sim_seconds,
        wall,
        stats.sim_seconds / wall.max(1e-9),
        stats.max_position_error * 1e3,
        stats.max_rotation_error,
        out.display(),
        size as f64 / 1e6
    );
    Ok(ExitCode::SUCCESS)
}

/// Run the demonstrations `indices` at `scale` in `world` and write every sample, ground truth,
/// robot state and segment to `writer`, as `tactile-sim demos` does (tests and benchmarks make
/// their recordings with it, in memory).
pub fn write_demos<W: std::io::Write + std::io::Seek>(
    world: &mut World,
    indices: &[u32],
    scale: f64,
    seed: u64,
    writer: &mut Writer<W>,
) -> anyhow::Result<demo::DemoStats> {
    let stats = demo::run(world, indices.iter().copied(), scale, seed, |e| match e {
        Event::Sample(s, t) => {
            writer.write(&Record::Tactile(s))?;
            writer.write(&Record::Truth(t))
        }
        Event::Robot(r) => writer.write(&Record::Robot(r)),
        Event::Segment(seg) => writer.write(&Record::Segment(DemoSegment {
            demo: seg.id.index,
            motion: match seg.id.motion {
                Motion::Rotation => RecMotion::Rotation,
                Motion::Translation => RecMotion::Translation,
            },
            sub_part: seg.id.sub_part,
            repetition: seg.id.repetition,
            start_ns: seg.start_ns,
            end_ns: seg.end_ns,
            contact_samples: seg.contact_samples,
        })),
    })?;
    Ok(stats)
}

/// The demonstrations `indices` at `scale` on `cfg`'s skin as the bytes of a recording file
/// (header and records exactly as `tactile-sim demos` writes them).
pub fn demos_recording(cfg: &SimConfig, indices: &[u32], scale: f64) -> anyhow::Result<Vec<u8>> {
    let mut world = World::new(cfg)?;
    let header = demos_header(cfg, world.skin(), scale, indices);
    let mut writer = Writer::new(std::io::Cursor::new(Vec::new()), &header)?;
    write_demos(&mut world, indices, scale, cfg.sim.seed, &mut writer)?;
    Ok(writer.finish()?.into_inner())
}

/// The header `tactile-sim demos` writes: producer, seed, configuration, and the extra keys
/// `scale`, `geometry`, `demos` (the indices) and the sensor geometry of
/// [`skin::header_entries`] (`skin.geometry`, `skin.electrodes`, `skin.points`).
pub fn demos_header(cfg: &SimConfig, skin: &Skin, scale: f64, indices: &[u32]) -> Header {
    let mut extra: std::collections::BTreeMap<String, String> = [
        ("scale".to_owned(), format!("{scale}")),
        ("geometry".to_owned(), skin.name().to_owned()),
        ("demos".to_owned(), format!("{indices:?}")),
    ]
    .into_iter()
    .collect();
    extra.extend(skin::header_entries(skin));
    Header {
        producer: format!("tactile-sim demos {}", env!("CARGO_PKG_VERSION")),
        seed: Some(cfg.sim.seed),
        config_toml: tactile_config::to_toml(cfg),
        extra,
    }
}

fn ctl(cfg: &SimConfig, request: &CtlRequest, timeout: Duration) -> anyhow::Result<ExitCode> {
    let names = ServiceNames::new(&cfg.ipc.prefix)?;
    let node = tactile_ipc::services::node()?;
    let client = tactile_ipc::services::client::<tactile_ipc::services::SimControl>(
        &node,
        &names,
        tactile_ipc::services::Access::Open,
    )
    .map_err(|e| {
        anyhow::anyhow!(
            "no simulator is serving {} ({e}); start one with `tactile-sim run` (same --prefix)",
            names.sim_control()
        )
    })?;
    let mut req = SimControlRequest::new(1, SimControlKind::Status);
    match request {
        CtlRequest::Status => {}
        CtlRequest::Reset => req.kind = SimControlKind::Reset as u32,
        CtlRequest::PlaceContact { u, v, force } => {
            req.kind = SimControlKind::PlaceContact as u32;
            req.skin_location = [*u, *v];
            req.force = *force;
        }
        CtlRequest::PlacePose { position } => {
            req.kind = SimControlKind::PlacePose as u32;
            req.position = <[f64; 3]>::try_from(position.as_slice())
                .map_err(|_| anyhow::anyhow!("place-pose takes three numbers: X Y Z (m)"))?;
        }
        CtlRequest::Demo { index } => {
            req.kind = SimControlKind::RunDemo as u32;
            req.demo = *index;
        }
        CtlRequest::StopDemo => req.kind = SimControlKind::StopDemo as u32,
    }
    let resp = eval::sim_request(&client, req, timeout)?;
    let status = ControlStatus::from_repr(resp.status);
    let t = &resp.truth;
    println!(
        "{}: {}\n  sim time {:.3} s, samples {}, contact {} (regions {}), force {:.3} N, point \
         [{:.4}, {:.4}, {:.4}] m, finger at [{:.4}, {:.4}, {:.4}] m\n  watchdog trips {}, limit \
         hits {}, jitter p50/p99/max {}/{}/{} us, overruns {}, demo running {}, lockstep {}",
        match status {
            Some(ControlStatus::Ok) => "ok",
            Some(ControlStatus::Refused) => "refused",
            _ => "error",
        },
        resp.message.as_str().unwrap_or("<not UTF-8>"),
        resp.sim_time_ns as f64 * 1e-9,
        resp.tactile_samples,
        t.in_contact,
        t.contact_regions,
        t.normal_force,
        t.contact_point[0],
        t.contact_point[1],
        t.contact_point[2],
        resp.robot.ee_position[0],
        resp.robot.ee_position[1],
        resp.robot.ee_position[2],
        resp.watchdog_trips,
        resp.limit_hits,
        resp.jitter_ns[0] / 1000,
        resp.jitter_ns[1] / 1000,
        resp.jitter_ns[2] / 1000,
        resp.overruns,
        resp.demo_running,
        resp.lockstep
    );
    Ok(if status == Some(ControlStatus::Ok) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demos_header_describes_the_sensor() {
        let cfg = SimConfig::default();
        let skin = Skin::new(cfg.skin.geometry);
        let h = demos_header(&cfg, &skin, 0.5, &[0, 3]);
        for key in [
            "scale",
            "geometry",
            "demos",
            skin::HEADER_GEOMETRY,
            skin::HEADER_ELECTRODES,
            skin::HEADER_POINTS,
        ] {
            assert!(
                h.extra.contains_key(key),
                "no {key} in {:?}",
                h.extra.keys()
            );
        }
        assert_eq!(h.extra["geometry"], h.extra[skin::HEADER_GEOMETRY]);
        assert_eq!(h.extra["demos"], "[0, 3]");
    }
}
