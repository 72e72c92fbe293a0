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
use clap::{Parser, Subcommand};
use tactile_config::TrainerConfig;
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
    /// Ctrl-C or --seconds. Example: `tactile-train record --out demo.mcap --seconds 60`.
    Record {
        /// Output file (.mcap).
        #[arg(long)]
        out: PathBuf,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Preprocess a recording and print its segments, tuples and split (what training gets).
    Prepare {
        /// The recording (.mcap).
        recording: PathBuf,
    },
    /// Send a model file to a running tactiled over iceoryx2 and report whether it was
    /// accepted. Example: `tactile-train publish models/nj.safetensors`.
    Publish {
        /// The model file (safetensors, as `tactile-train train` writes it).
        model: PathBuf,
        /// Seconds to wait for the daemon's answer.
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
    },
    /// Print the effective configuration.
    Config,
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

/// Parse the command line and run it.
pub fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    init_logging();
    let (mut cfg, _) = tactile_config::resolve::<TrainerConfig>(cli.config.as_deref())?;
    if let Some(p) = &cli.prefix {
        cfg.ipc.prefix = p.clone();
    }
    let cfg: TrainerConfig = tactile_config::parse(
        &tactile_config::to_toml(&cfg),
        "<configuration with command-line overrides>",
    )?;
    match &cli.command {
        Command::Config => {
            print!("{}", tactile_config::to_toml(&cfg));
            Ok(ExitCode::SUCCESS)
        }
        Command::Record { out, seconds } => {
            let duration = match seconds {
                Some(s) if s.is_finite() && *s > 0.0 => Some(Duration::from_secs_f64(*s)),
                Some(s) => bail!("--seconds {s}: give a positive number of seconds"),
                None => None,
            };
            let stop = Arc::new(AtomicBool::new(false));
            for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
                signal_hook::flag::register(sig, Arc::clone(&stop))
                    .context("installing signal handlers")?;
            }
            let names = ServiceNames::new(&cfg.ipc.prefix)?;
            let header = Header {
                producer: format!("tactile-train record {}", env!("CARGO_PKG_VERSION")),
                seed: None,
                config_toml: tactile_config::to_toml(&cfg),
                extra: [("prefix".to_owned(), cfg.ipc.prefix.clone())]
                    .into_iter()
                    .collect(),
            };
            let report = crate::record::record(&names, out, &header, duration, &stop)
                .with_context(|| format!("recording to {}", out.display()))?;
            for (topic, n) in &report.counts {
                let lost = report.gaps.get(topic).copied().unwrap_or(0);
                println!("{topic}: {n} messages, {lost} missing from the sequence");
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Publish { model, timeout } => crate::publish::run(&cfg, model, *timeout),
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
            println!(
                "{} samples, {} in contact in {} segments, {} tuples",
                data.samples.len(),
                contact,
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
            Ok(ExitCode::SUCCESS)
        }
    }
}
