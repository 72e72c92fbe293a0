//! The `tactile-train` command line; `main` only calls [`run`].
//!
//! So far: `record` (live streams to a recording), `prepare` (preprocess a recording and print
//! what training would get), `config`. Training, evaluation, reports and publishing come with
//! the rest of the trainer issue.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::{Parser, Subcommand};
use tactile_config::TrainerConfig;
use tactile_core::dynamics::DynamicsKind;
use tactile_ipc::ServiceNames;
use tactile_recording::{Header, Recording};

use crate::preprocess::{Split, preprocess};

/// Learn tactile servoing from demonstrations: record, preprocess, (train, evaluate, publish).
#[derive(Debug, Parser)]
#[command(name = "tactile-train", version, about)]
pub struct Cli {
    /// Configuration file (else $TACTILE_TRAINER_CONFIG, else /etc/tactile/trainer.toml, else
    /// defaults).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Service name prefix (overrides ipc.prefix).
    #[arg(long, global = true)]
    prefix: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Record the live tactile, robot, twist and ground-truth streams to an MCAP file, until
    /// Ctrl-C or --seconds. Example: `tactile-train record --sensor sensors/biotac.toml --out
    /// demo.mcap --seconds 60`.
    Record {
        /// Output file (.mcap).
        #[arg(long)]
        out: PathBuf,
        /// The sensor's description file (sensors/README.md), written into the recording so that
        /// `tactile-train train` can learn from it. Without it the recording cannot be trained on.
        #[arg(long, value_name = "FILE")]
        sensor: Option<PathBuf>,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Preprocess a recording and print its segments, tuples and split (what training gets).
    Prepare {
        /// The recording (.mcap).
        recording: PathBuf,
    },
    /// Train a model on a recording and write the model file (the paper's training: 200,000
    /// iterations by default). Example:
    /// `tactile-train train demos.mcap --out models/nj.safetensors`.
    Train {
        /// The recording (.mcap), e.g. from `tactile-sim demos` or `tactile-train record`.
        recording: PathBuf,
        /// Train only if the recording is of this sensor (its description file): the same name
        /// and, for a live recording, the same file.
        #[arg(long, value_name = "FILE")]
        sensor: Option<PathBuf>,
        /// The model file to write (safetensors). Written only when training finishes.
        #[arg(long)]
        out: PathBuf,
        /// Checkpoint file (default: OUT.ckpt).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Continue from the checkpoint.
        #[arg(long)]
        resume: bool,
        /// Fine-tune: start every candidate from the networks of this checkpoint (a trained
        /// model's, which `train` writes beside it and names when it finishes) instead of
        /// random weights. The input normalisation is this recording's.
        #[arg(long, value_name = "CKPT", conflicts_with = "resume")]
        init: Option<PathBuf>,
        /// Iterations (overrides training.iterations).
        #[arg(long)]
        iterations: Option<u64>,
        /// Latent dynamics (overrides training.dynamics): NL (with NJ inverse dynamics) or LL.
        #[arg(long, value_parser = PossibleValuesParser::new(DynamicsKind::NAMES).try_map(|s| s.parse::<DynamicsKind>()))]
        dynamics: Option<DynamicsKind>,
        /// Train without latent structure (no L_MDS, no L_CDP).
        #[arg(long)]
        no_lat_struct: bool,
        /// Train without the inverse-dynamics loss L_ID.
        #[arg(long)]
        no_id_loss: bool,
        /// Seed (overrides training.seed).
        #[arg(long)]
        seed: Option<u64>,
        /// Models to train, each from its own seed, keeping the one with the best servo
        /// agreement on the held-out demonstrations (overrides training.candidates; 1: one
        /// model, as the paper trains).
        #[arg(long)]
        candidates: Option<u32>,
        /// More candidates to train when even the best scores under the warning level (0.5),
        /// the best of all kept (overrides training.extra_candidates; 0: never; with
        /// `--candidates 1`, the paper's single model).
        #[arg(long)]
        extra_candidates: Option<u32>,
        /// Also write every candidate's model beside OUT, as OUT.candidateN.safetensors (to
        /// compare them, or keep another).
        #[arg(long)]
        keep_candidates: bool,
        /// Write the running losses as JSON lines to this file.
        #[arg(long)]
        metrics: Option<PathBuf>,
        /// Iterations between metric lines.
        #[arg(long, default_value_t = 100)]
        log_every: u64,
        /// No progress bar (log lines instead); the default when stderr is not a terminal.
        #[arg(long)]
        no_progress: bool,
    },
    /// Evaluate a model on a recording as the paper does (AE and MDS NMSE, chained
    /// predictions, inverse-dynamics cosine distances). Example:
    /// `tactile-train eval models/nj.safetensors demos.mcap --json`.
    Eval {
        /// The model file.
        model: PathBuf,
        /// The recording (.mcap); the same configuration as training gives the same split.
        recording: PathBuf,
        /// Print JSON instead of tables.
        #[arg(long)]
        json: bool,
        /// Siamese pairs for the MDS NMSE.
        #[arg(long, default_value_t = 10_000)]
        pairs: usize,
        /// Longest chained prediction (C_test).
        #[arg(long, default_value_t = 3)]
        chain: usize,
    },
    /// Train the variants the paper compares (NL/LL, with and without latent structure and
    /// L_ID), evaluate each, and write PNG figures and a claim-by-claim markdown table into
    /// DIR, each claim judged over the seeds. Example: `tactile-train report demos.mcap --out
    /// report/` (5 variants x 5 seeds of 200,000 iterations: about 22 minutes on 2 cores).
    Report {
        /// The recording (.mcap).
        recording: PathBuf,
        /// Output directory (report.md, *.png, models/, eval/).
        #[arg(long)]
        out: PathBuf,
        /// Iterations per variant (overrides training.iterations).
        #[arg(long)]
        iterations: Option<u64>,
        /// Reuse models already in OUT/models made with the same settings.
        #[arg(long)]
        reuse: bool,
        /// Training seeds; every variant is trained once with each (default 0,1,2,3,4).
        #[arg(long, value_delimiter = ',', default_value = "0,1,2,3,4")]
        seeds: Vec<u64>,
        /// Trainings at a time (default: the number of CPUs).
        #[arg(long)]
        jobs: Option<usize>,
        /// Closed-loop trials per model (tactile-sim eval --trials).
        #[arg(long, default_value_t = 100)]
        trials: u32,
        /// Skip the closed-loop evaluation.
        #[arg(long)]
        no_closed_loop: bool,
        /// The tactile-sim binary (default: beside this one).
        #[arg(long)]
        sim: Option<PathBuf>,
    },
    /// Adapt the model in force to the sensor in front of it while the servo works: rounds of
    /// live data (as `record`), each fine-tuning the model from its checkpoint, validated beside
    /// it on the round's held-out demonstrations and published to tactiled only when better
    /// (trainer/README.md, "Adapting while it works"). Example: `tactile-train adapt --model
    /// base.safetensors --sensor sensors/biotac.toml --demos demos.mcap --dir adapt/`.
    Adapt(AdaptArgs),
    /// Send a model file to a running tactiled over iceoryx2 and report whether it was
    /// accepted. Example: `tactile-train publish models/nj.safetensors`.
    Publish {
        /// The model file (safetensors, as `tactile-train train` writes it).
        model: PathBuf,
        /// Seconds to wait for the daemon's answer.
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
    },
    /// Draw the figure of a replay under another model from the `compare.csv` that
    /// `tactiled --replay FILE --model M --out DIR` wrote. Example:
    /// `tactile-train plot-replay cmp/compare.csv` (writes cmp/compare.png).
    PlotReplay {
        /// The comparison (compare.csv).
        csv: PathBuf,
        /// The PNG to write (default: beside the CSV, compare.png).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Print the effective configuration.
    Config,
}

/// `tactile-train adapt`'s arguments.
#[derive(clap::Args, Debug)]
pub struct AdaptArgs {
    /// The model tactiled runs.
    #[arg(long)]
    pub model: PathBuf,
    /// Its checkpoint, the networks it was exported from (default: MODEL.ckpt).
    #[arg(long, value_name = "CKPT")]
    pub init: Option<PathBuf>,
    /// The sensor's description file, written into each round's recording.
    #[arg(long, value_name = "FILE")]
    pub sensor: PathBuf,
    /// The reference demonstrations (the recording the model in force learned from): a
    /// candidate better on the live data but worse on these is not published.
    #[arg(long, value_name = "RECORDING")]
    pub demos: PathBuf,
    /// Where the rounds' recordings (the window's), candidates, checkpoints and adapt.jsonl go.
    #[arg(long)]
    pub dir: PathBuf,
    /// Seconds of live data per round.
    #[arg(long, default_value_t = 60.0)]
    pub round_seconds: f64,
    /// Rounds of live data each round trains on (the rolling buffer: the newest this many
    /// rounds' recordings).
    #[arg(long, default_value_t = 3)]
    pub window_rounds: u32,
    /// Stop after this many rounds (default: until Ctrl-C).
    #[arg(long)]
    pub rounds: Option<u32>,
    /// Fine-tuning iterations per round.
    #[arg(long, default_value_t = 20_000)]
    pub iterations: u64,
    /// Candidates per round, the best kept.
    #[arg(long, default_value_t = 1)]
    pub candidates: u32,
    /// Publish a candidate whose servo agreement beats the model in force's by this.
    #[arg(long, default_value_t = 0.02)]
    pub margin: f64,
    /// Fewest in-contact training tuples a round needs (fewer: the round pauses).
    #[arg(long, default_value_t = 300)]
    pub min_tuples: usize,
    /// Fewest of them in which the finger moves at 0.5 mm/s or faster (fewer: the round
    /// pauses; a servo holding still teaches no dynamics).
    #[arg(long, default_value_t = 200)]
    pub min_moving: usize,
    /// Train each round on the live window alone, without the reference demonstrations
    /// appended (rehearsal, the default: a servo's own data lacks the motions the inverse
    /// dynamics is learned from).
    #[arg(long)]
    pub no_rehearsal: bool,
    /// Say what would be published, publish nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Seconds to wait for the daemon's verdict on a publish.
    #[arg(long, default_value_t = 5.0)]
    pub timeout: f64,
    /// The fine-tuning's nice value, 0 to 19 (19: it takes only what tactiled and the driver
    /// leave of the cores; 0: as started).
    #[arg(long, default_value_t = 19, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub nice: i32,
}

impl AdaptArgs {
    /// The adapter's settings, checked.
    fn settings(&self) -> anyhow::Result<crate::adapt::Settings> {
        let positive = |name: &str, v: f64| {
            (v.is_finite() && v > 0.0)
                .then_some(v)
                .ok_or_else(|| anyhow::anyhow!("--{name} {v}: give a positive number of seconds"))
        };
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            bail!(
                "--margin {}: give a number of at least 0 (agreement is 0 to 1)",
                self.margin
            );
        }
        if self.iterations == 0 || self.candidates == 0 {
            bail!("--iterations and --candidates: give at least 1");
        }
        Ok(crate::adapt::Settings {
            round_seconds: positive("round-seconds", self.round_seconds)?,
            window_rounds: self.window_rounds.max(1),
            rounds: self.rounds,
            iterations: self.iterations,
            candidates: self.candidates,
            margin: self.margin,
            min_tuples: self.min_tuples,
            min_moving: self.min_moving,
            publish: !self.dry_run,
            timeout: Duration::from_secs_f64(positive("timeout", self.timeout)?),
            rehearse: (!self.no_rehearsal).then(|| self.demos.clone()),
            nice: self.nice,
            ..crate::adapt::Settings::default()
        })
    }
}

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("TACTILE_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}

/// A flag that SIGINT and SIGTERM set.
fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    Ok(stop)
}

/// The header of a recording of the live streams by `tactile-train COMMAND`.
fn live_header(
    cfg: &TrainerConfig,
    sensor: Option<&tactile_sensor::Sensor>,
    command: &str,
) -> Header {
    Header {
        producer: format!("tactile-train {command} {}", env!("CARGO_PKG_VERSION")),
        seed: None,
        config_toml: tactile_config::to_toml(cfg),
        extra: [("prefix".to_owned(), cfg.ipc.prefix.clone())]
            .into_iter()
            .chain(
                sensor
                    .into_iter()
                    .flat_map(tactile_sensor::Sensor::header_entries),
            )
            .collect(),
    }
}

/// `tactile-train adapt`.
fn adapt(cfg: &TrainerConfig, args: &AdaptArgs) -> anyhow::Result<ExitCode> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let settings = args.settings()?;
    let AdaptArgs {
        model,
        init,
        sensor,
        demos,
        dir,
        margin,
        dry_run,
        ..
    } = args;
    let ckpt = init.clone().unwrap_or_else(|| {
        let mut p = model.clone().into_os_string();
        p.push(".ckpt");
        PathBuf::from(p)
    });
    let incumbent = crate::adapt::Incumbent::load(model, &ckpt)?;
    let sensor = tactile_sensor::Sensor::load(sensor)?;
    let header = live_header(cfg, Some(&sensor), "adapt");
    let names = ServiceNames::new(&cfg.ipc.prefix)?;
    let dry = if *dry_run {
        " (dry run: nothing published)"
    } else {
        ""
    };
    eprintln!(
        "tactile-train adapt: rounds of {} s of live data on prefix {}, each training on the \
         last {} rounds' ({} s), {} iterations from {}, publishing a candidate whose servo \
         agreement beats the model in force's by more than {margin}{dry}",
        settings.round_seconds,
        names.prefix(),
        settings.window_rounds,
        f64::from(settings.window_rounds) * settings.round_seconds,
        settings.iterations,
        ckpt.display(),
    );
    let stop = stop_flag()?;
    let reference = crate::pipeline::prepare(demos, cfg, Some(&sensor))
        .with_context(|| format!("the reference demonstrations --demos {}", demos.display()))?;
    let reports = crate::adapt::run(
        cfg,
        Some(&reference),
        &names,
        &header,
        &settings,
        dir,
        incumbent,
        &stop,
    )?;
    let published = reports.iter().filter(|r| r.published.is_some()).count();
    eprintln!(
        "tactile-train adapt: {} rounds, {published} published; each in {}",
        reports.len(),
        dir.join("adapt.jsonl").display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `cfg` after command-line overrides, checked as a configuration file would be.
fn checked(cfg: &TrainerConfig) -> anyhow::Result<TrainerConfig> {
    Ok(tactile_config::parse(
        &tactile_config::to_toml(cfg),
        "<configuration with command-line overrides>",
    )?)
}

/// Parse the command line and run it.
#[allow(
    clippy::too_many_lines,
    reason = "one match arm per subcommand (record, prepare, train, eval, ...), each handing over \
              to its module."
)]
pub fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    init_logging();
    let (mut cfg, _) = tactile_config::resolve::<TrainerConfig>(cli.config.as_deref())?;
    if let Some(p) = &cli.prefix {
        cfg.ipc.prefix = p.clone();
    }
    let cfg = checked(&cfg)?;
    match &cli.command {
        Command::Config => {
            print!("{}", tactile_config::to_toml(&cfg));
            Ok(ExitCode::SUCCESS)
        }
        Command::Record {
            out,
            seconds,
            sensor,
        } => {
            let sensor = sensor
                .as_deref()
                .map(tactile_sensor::Sensor::load)
                .transpose()?;
            let duration = match seconds {
                Some(s) if s.is_finite() && *s > 0.0 => Some(Duration::from_secs_f64(*s)),
                Some(s) => bail!("--seconds {s}: give a positive number of seconds"),
                None => None,
            };
            let stop = stop_flag()?;
            let names = ServiceNames::new(&cfg.ipc.prefix)?;
            let header = live_header(&cfg, sensor.as_ref(), "record");
            if sensor.is_none() {
                eprintln!(
                    "tactile-train record: no --sensor: the recording will carry no sensor \
                     description and `tactile-train train` will refuse it (sensors/README.md)"
                );
            }
            let report = crate::record::record(&names, out, &header, duration, &stop)
                .with_context(|| format!("recording to {}", out.display()))?;
            for (topic, n) in &report.counts {
                let lost = report.gaps.get(topic).copied().unwrap_or(0);
                println!("{topic}: {n} messages, {lost} missing from the sequence");
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Train {
            recording,
            sensor,
            out,
            checkpoint,
            resume,
            init,
            iterations,
            dynamics,
            no_lat_struct,
            no_id_loss,
            seed,
            candidates,
            extra_candidates,
            keep_candidates,
            metrics,
            log_every,
            no_progress,
        } => {
            let mut cfg = cfg.clone();
            let t = &mut cfg.training;
            if let Some(n) = iterations {
                t.iterations = *n;
            }
            if let Some(d) = dynamics {
                t.dynamics = *d;
                t.inverse_dynamics = d.default_method();
            }
            if *no_lat_struct {
                t.lat_struct = false;
            }
            if *no_id_loss {
                t.id_loss = false;
            }
            if let Some(s) = seed {
                t.seed = *s;
            }
            if let Some(n) = candidates {
                t.candidates = *n;
            }
            if let Some(n) = extra_candidates {
                t.extra_candidates = *n;
            }
            let cfg = checked(&cfg)?;
            let stop = stop_flag()?;
            let started = std::time::Instant::now();
            let sensor = sensor
                .as_deref()
                .map(tactile_sensor::Sensor::load)
                .transpose()?;
            let prep = crate::pipeline::prepare(recording, &cfg, sensor.as_ref())?;
            tracing::info!(
                seconds = started.elapsed().as_secs_f64(),
                samples = prep.dataset.samples.len(),
                contact = prep.data.train_samples.len(),
                tuples = prep.data.train_tuples.len(),
                bins = prep.data.bins.len(),
                "prepared"
            );
            let plain = crate::pipeline::RunOptions::to(out.clone());
            let opts = crate::pipeline::RunOptions {
                checkpoint: checkpoint
                    .clone()
                    .unwrap_or_else(|| plain.checkpoint.clone()),
                resume: *resume,
                init: init.clone(),
                metrics: metrics.clone(),
                log_every: *log_every,
                progress: !*no_progress && std::io::IsTerminal::is_terminal(&std::io::stderr()),
                keep_candidates: *keep_candidates,
                ..plain
            };
            match crate::pipeline::train(&prep, &cfg, &opts, &stop)? {
                None => Ok(ExitCode::from(130)),
                Some(s) => {
                    print_run(out, &s);
                    Ok(ExitCode::SUCCESS)
                }
            }
        }
        Command::Eval {
            model,
            recording,
            json,
            pairs,
            chain,
        } => {
            let bytes = std::fs::read(model)
                .with_context(|| format!("reading the model {}", model.display()))?;
            let m = tactile_core::model::Model::from_safetensors(&bytes)
                .with_context(|| format!("the model {}", model.display()))?;
            let prep = crate::pipeline::prepare(recording, &cfg, None)?;
            let opts = crate::eval::EvalOptions {
                mds_pairs: *pairs,
                chain: *chain,
                step_samples: m.meta.step_samples as usize,
                seed: cfg.data.seed,
                latent_per_metre: cfg.training.latent_per_metre,
            };
            let e = crate::eval::evaluate(&m, &prep, &opts)?;
            if *json {
                println!("{}", serde_json::to_string_pretty(&e)?);
            } else {
                print!("{}", crate::eval::to_text(&e));
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Report {
            recording,
            out,
            iterations,
            reuse,
            seeds,
            jobs,
            trials,
            no_closed_loop,
            sim,
        } => {
            let mut cfg = cfg.clone();
            if let Some(n) = iterations {
                cfg.training.iterations = *n;
            }
            let cfg = checked(&cfg)?;
            let stop = stop_flag()?;
            let prep = crate::pipeline::prepare(recording, &cfg, None)?;
            let sim = match sim {
                Some(p) => p.clone(),
                None => std::env::current_exe()
                    .context("where tactile-train is")?
                    .with_file_name("tactile-sim"),
            };
            let opts = crate::compare::ReportOptions {
                seeds: seeds.clone(),
                jobs: jobs.unwrap_or_else(|| {
                    std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
                }),
                reuse: *reuse,
                closed_loop: (!*no_closed_loop).then_some(crate::compare::ClosedLoopOptions {
                    sim,
                    trials: *trials,
                }),
            };
            let files = crate::compare::run(&prep, &cfg, out, &stop, &opts)?;
            for f in files {
                println!("{}", f.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Publish { model, timeout } => crate::publish::run(&cfg, model, *timeout),
        Command::Adapt(args) => adapt(&cfg, args),
        Command::PlotReplay { csv, out } => {
            let text = std::fs::read_to_string(csv)
                .with_context(|| format!("reading {}", csv.display()))?;
            let rows = crate::replay_figure::read_csv(csv, &text)?;
            let png = out.clone().unwrap_or_else(|| csv.with_extension("png"));
            let written = crate::replay_figure::write(&png, &rows)?;
            println!("wrote {}", written.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Prepare { recording } => {
            let rec = Recording::read(recording)
                .with_context(|| format!("reading {}", recording.display()))?;
            if let Some(d) = &rec.damage {
                eprintln!(
                    "tactile-train: {} is damaged from byte {} ({}); using the {} complete records before it",
                    recording.display(),
                    d.offset,
                    d.reason,
                    rec.records.len()
                );
            }
            let data = preprocess(&rec, &cfg.data)?;
            let contact: usize = data.segments.iter().map(|s| s.end - s.start).sum();
            let contacts = data.segments.last().map_or(0, |s| s.contact + 1);
            println!(
                "{} samples, {} in contact in {} segments ({} blocks of the split), {} tuples",
                data.samples.len(),
                contact,
                contacts,
                data.segments.len(),
                data.tuples.len()
            );
            for split in [Split::Train, Split::Validation, Split::Test] {
                println!(
                    "{split:?}: {} contact samples, {} tuples",
                    data.contact_samples(split).len(),
                    data.tuples_of(split).len()
                );
            }
            match crate::servo_settings::derive(&data) {
                Some(d) => println!(
                    "servo settings from the demonstrations: action_scale {:?} (rms of the \
                     demonstrated twist {:?} m/s, rad/s over {} tuples)",
                    d.action_scale.map(|v| (v * 1000.0).round() / 1000.0),
                    d.rms.map(|v| (v * 1e5).round() / 1e5),
                    d.tuples
                ),
                None => println!("servo settings from the demonstrations: none (no motion)"),
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// What `train` prints when it has written the model: the run, each candidate, the agreement of
/// the one kept (with a warning below the trusted level).
fn print_run(out: &std::path::Path, s: &crate::pipeline::RunSummary) {
    println!(
        "{}: {} iterations x {} candidate{} ({} in this run, {:.2} ms per iteration, {:.1} s), \
         model {}",
        out.display(),
        s.iterations,
        s.candidates.len(),
        if s.candidates.len() == 1 { "" } else { "s" },
        s.ran,
        // The wall time of one iteration of one candidate, `jobs` running at once.
        1e3 * s.seconds * s.jobs as f64 / s.ran.max(1) as f64,
        s.seconds,
        s.model_hash
    );
    for (c, k) in s.candidates.iter().enumerate() {
        let mark = if c == s.kept { "kept" } else { "    " };
        let losses = k.losses.map_or_else(
            || "no iteration in this run".to_owned(),
            |l| {
                format!(
                    "losses AER {:.4} MDS {:.3e} CDP {:.3e} LFD {:.3e} ID {:.4}",
                    l.aer, l.mds, l.cdp, l.lfd, l.id
                )
            },
        );
        match (&k.failed, &k.agreement) {
            (Some(why), _) => {
                println!("  {mark} candidate {c} (seed {}): diverged ({why})", k.seed)
            }
            (None, Some(a)) => println!(
                "  {mark} candidate {c} (seed {}): agreement {:.3} (translation {:.3}, rotation \
                 {:.3}); {losses}",
                k.seed, a.score, a.translational, a.rotational
            ),
            (None, None) => println!(
                "  {mark} candidate {c} (seed {}): no agreement (nothing held out to measure \
                 on); {losses}",
                k.seed
            ),
        }
    }
    println!(
        "  the kept candidate's networks: {} (fine-tune from them with --init)",
        s.kept_checkpoint.display()
    );
    match &s.candidates[s.kept].agreement {
        Some(a) => println!("{}", crate::validation::describe(a)),
        None => println!(
            "no servo agreement: the held-out demonstrations give no pair to measure on; the \
             model is not validated (record longer demonstrations)"
        ),
    }
}
