//! The `tactilectl` command line; `main` only calls [`run`].

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{CommandFactory, Parser, Subcommand};
use tactile_config::ClientConfig;
use tactile_ipc::{ControlKind, ControlRequest, FixedText, PATH_CAPACITY, ServiceNames};

use crate::client::{Client, ClientError, EXIT_OTHER, StatusReader, check_status};
use crate::format;
use crate::target::read_target_file;

const TOP_HELP: &str = "\
Exit codes:
  0  done
  1  bad arguments, an unreadable file or configuration, any other error
  2  tactiled refused or failed the request (its message is printed)
  3  tactiled is not running, or did not answer within the timeout

Examples:
  tactilectl status                  the daemon's state, once
  tactilectl status --watch          follow it, one line per 100 ms (Ctrl-C stops)
  tactilectl target capture          make what the finger feels now the target
  tactilectl enable                  start servoing toward the target
  tactilectl disable                 stop (zero twist)
  tactilectl --prefix test1 stats    statistics of the daemon serving prefix \"test1\"

Configuration: --config FILE, else $TACTILE_CLIENT_CONFIG, else /etc/tactile/client.toml, else
the defaults (prefix \"tactile\", timeout 2000 ms). --json works with every command that prints.";

/// Command-line client of the tactile servo daemon tactiled: read its status, set the target,
/// enable or disable servoing, calibrate, load a model, read statistics.
#[derive(Debug, Parser)]
#[command(name = "tactilectl", version, after_help = TOP_HELP)]
pub struct Cli {
    /// Configuration file (else $TACTILE_CLIENT_CONFIG, else /etc/tactile/client.toml, else
    /// defaults).
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Service name prefix of the daemon to talk to (overrides ipc.prefix; default "tactile").
    #[arg(long, global = true, value_name = "P")]
    prefix: Option<String>,
    /// How long to wait for the daemon's answer, in milliseconds (overrides timeout_ms; default
    /// 2000).
    #[arg(long, global = true, value_name = "N")]
    timeout_ms: Option<u32>,
    /// Print JSON instead of text (one object per line).
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the daemon's latest status: state, target, latent error, twist, counters, timing.
    #[command(after_help = "\
Without --watch, waits up to the timeout for one status and prints it; no status means tactiled
is not running (exit code 3). The reason code is the daemon's (0 = none; see tactiled's docs).

Examples:
  tactilectl status
  tactilectl status --watch
  tactilectl status --json | jq .state
  tactilectl status --watch --json > status.jsonl")]
    Status {
        /// Keep printing, one line per status at most every 100 ms, until Ctrl-C.
        #[arg(long)]
        watch: bool,
    },
    /// Set or clear the servo target (what the finger should feel).
    #[command(subcommand)]
    Target(TargetCommand),
    /// Start servoing toward the target (needs a target and a model).
    #[command(after_help = "Example:\n  tactilectl target capture && tactilectl enable")]
    Enable,
    /// Stop servoing: the daemon commands zero twist.
    #[command(after_help = "Example:\n  tactilectl disable")]
    Disable,
    /// Re-estimate the electrode offsets (tare); the daemon refuses while in contact.
    #[command(after_help = "\
Lift the finger off the surface first.

Example:
  tactilectl calibrate")]
    Calibrate,
    /// Load a model file, or show the model in use.
    #[command(subcommand)]
    Model(ModelCommand),
    /// Print the daemon's statistics: cycles, deadline misses, rejected samples, and compute
    /// and latency percentiles in microseconds.
    #[command(after_help = "\
Examples:
  tactilectl stats
  tactilectl stats --json | jq .stats.latency_ns.p99")]
    Stats,
    /// The daemon's flight recorder: dump it, or summarise a recording.
    #[command(subcommand)]
    Record(RecordCommand),
    /// A live dashboard in the terminal: state, electrodes, latent error and its trend, twist,
    /// counters, model, latency; keys to enable, disable, capture a target and calibrate.
    #[command(after_help = "\
Keys: e enable, d disable, t capture the target, x clear it, c calibrate, q (or Ctrl-C) quit.
Works over ssh and in a plain terminal (80x30 or larger); the terminal is restored on exit.

Example:
  tactilectl top")]
    Top,
    /// Serve the running system to Foxglove, live, over the Foxglove WebSocket protocol: the
    /// tactile samples, robot state (also as a transform on /tf), twist, status and the
    /// simulator's ground truth, each with the flight recorder's JSON Schema.
    #[command(after_help = "\
Prints the address (ws://HOST:PORT) on stdout. In Foxglove: Open connection, Foxglove WebSocket,
that address; docs/foxglove-layout.json is a ready layout (it opens recordings alike). A slow
viewer loses messages; the daemon never waits for it.

Examples:
  tactilectl serve-foxglove
  tactilectl serve-foxglove --listen 0.0.0.0:8765    # reachable from other machines")]
    ServeFoxglove {
        /// Address to listen on (port 0: any free port, printed).
        #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:8765")]
        listen: std::net::SocketAddr,
    },
    /// Print a shell completion script.
    #[command(after_help = "\
Examples:
  tactilectl completions bash > ~/.local/share/bash-completion/completions/tactilectl
  tactilectl completions zsh > ~/.zfunc/_tactilectl     # with fpath+=~/.zfunc in ~/.zshrc
  tactilectl completions fish > ~/.config/fish/completions/tactilectl.fish")]
    Completions {
        /// The shell: bash, zsh, fish (also elvish, powershell).
        shell: clap_complete::Shell,
    },
}

#[derive(Debug, Subcommand)]
enum TargetCommand {
    /// The target becomes what the finger feels now (the current tared, filtered reading).
    #[command(after_help = "\
Touch the surface the way it should feel, then:
  tactilectl target capture")]
    Capture,
    /// The target becomes the reading in a file (19 tared, filtered electrode values in counts).
    #[command(after_help = "\
The file is JSON, {\"reading\": [19 numbers]}, or plain text: 19 numbers separated by spaces,
commas or newlines (# starts a comment). Electrode 1 comes first.

Examples:
  tactilectl target set --file target.json
  tactilectl target set --file reading.txt")]
    Set {
        /// The reading file (JSON or plain text, see below).
        #[arg(long, value_name = "F")]
        file: PathBuf,
    },
    /// The target becomes a point in the model's latent space.
    #[command(after_help = "\
Negative numbers are fine. `tactilectl model info` shows the latent range of the model.

Example:
  tactilectl target latent -0.1 0.2 0.3")]
    Latent {
        /// Latent x.
        #[arg(allow_hyphen_values = true)]
        x: f64,
        /// Latent y.
        #[arg(allow_hyphen_values = true)]
        y: f64,
        /// Latent z.
        #[arg(allow_hyphen_values = true)]
        z: f64,
    },
    /// The target becomes what the finger feels at a place on the skin, pressed with a pressure:
    /// the model's place map gives the latent state (learned from the demonstrations).
    #[command(after_help = "\
U and V are the sensor file's skin coordinates (sensors/README.md): on a fingertip, U is the arc
length along the finger from where the skin crosses x = 0 (mm, positive toward the tip) and V
the roll about the finger's axis (degrees, 0 on the pad's centre line). `tactilectl status`
shows the current contact's place in the same coordinates. Without --pressure, the pressure
the demonstrations pressed that place with. A place or pressure the demonstrations did not
reach is refused with the range they did.

Examples:
  tactilectl target at -8 20
  tactilectl target at 2.5 -30 --pressure 150")]
    At {
        /// Skin coordinate u (mm).
        #[arg(allow_hyphen_values = true)]
        u: f64,
        /// Skin coordinate v (degrees).
        #[arg(allow_hyphen_values = true)]
        v: f64,
        /// Contact pressure (counts, as `tactilectl status` shows it).
        #[arg(long, value_name = "P")]
        pressure: Option<f64>,
    },
    /// Forget the target (the servo idles).
    #[command(after_help = "Example:\n  tactilectl target clear")]
    Clear,
}

#[derive(Debug, Subcommand)]
enum RecordCommand {
    /// Make the daemon write its flight recorder's ring (the last `ring_seconds`) to a file now
    /// (ring mode), or flush its current file (continuous mode); prints the file.
    #[command(after_help = "\
The recorder is configured in tactiled's [recorder] section (mode = \"ring\" or \"continuous\").
The daemon writes the file into its recorder.dir; replay it with `tactiled --replay FILE`.

Example:
  tactilectl record dump")]
    Dump,
    /// Summarise a flight recording: duration, cycles, states visited, deadline misses, latency
    /// and compute percentiles, events, dropped records, models.
    #[command(after_help = "\
Reads the file only (no daemon needed). A file cut short is summarised up to its last complete
record, and the summary says where it ends.

Examples:
  tactilectl record summary /var/lib/tactiled/flight/dump-1797418897-0000-fault.mcap
  tactilectl record summary --json FILE | jq .latency_us.p99")]
    Summary {
        /// The recording (.mcap).
        file: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
enum ModelCommand {
    /// Make the daemon load a model file (safetensors, as tactile-train writes).
    #[command(after_help = "\
The daemon opens the file itself: the path is sent made absolute, and must be readable by
tactiled's user and at most 256 bytes long.

Example:
  tactilectl model load models/drawer-nj.safetensors")]
    Load {
        /// The model file.
        path: PathBuf,
    },
    /// Show the model in use: content hash, dynamics (NL/LL), inverse dynamics (NJ/LL/NG),
    /// step, beta, contact threshold and latent ranges.
    #[command(after_help = "\
Examples:
  tactilectl model info
  tactilectl model info --json | jq .model.hash")]
    Info,
    /// Put back the model that ran before the one in use (a model a trainer published, or one
    /// loaded by hand, undone); the one in use becomes the one before, so a second rollback
    /// undoes the first. Refused when no other model ran since the daemon started.
    #[command(after_help = "\
A target set by capture or by place keeps its meaning across the swap (re-encoded from its
reading, or re-mapped through the model's place map); a latent target is cleared.

Example:
  tactilectl model rollback")]
    Rollback,
}

/// Parse the command line and run it. Errors that have an exit code of their own
/// ([`ClientError::exit_code`]) are printed here and returned as that code.
pub fn run() -> anyhow::Result<ExitCode> {
    // iceoryx2 warns on stderr that it runs with its default configuration; only its errors
    // belong in a command-line tool's output (IOX2_LOG_LEVEL=info shows the rest).
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // --help and --version are not errors; a bad argument is exit code 1.
            let code = if e.use_stderr() { EXIT_OTHER } else { 0 };
            let _ = e.print();
            return Ok(ExitCode::from(code));
        }
    };
    if let Command::Completions { shell } = &cli.command {
        let mut cmd = Cli::command();
        let mut stdout = std::io::stdout();
        clap_complete::generate(*shell, &mut cmd, "tactilectl", &mut stdout);
        return Ok(ExitCode::SUCCESS);
    }
    let cfg = match effective_config(&cli) {
        Ok(cfg) => cfg,
        Err(e) => {
            eprintln!("tactilectl: {e:#}");
            return Ok(ExitCode::from(EXIT_OTHER));
        }
    };
    match execute(&cli, &cfg) {
        Ok(code) => Ok(code),
        Err(e) => {
            eprintln!("tactilectl: {e}");
            Ok(ExitCode::from(e.exit_code()))
        }
    }
}

/// The configuration file with the command line's overrides, validated again as a whole.
fn effective_config(cli: &Cli) -> anyhow::Result<ClientConfig> {
    let (mut cfg, _source) = tactile_config::resolve::<ClientConfig>(cli.config.as_deref())?;
    if let Some(p) = &cli.prefix {
        cfg.ipc.prefix = p.clone();
    }
    if let Some(t) = cli.timeout_ms {
        cfg.timeout_ms = t;
    }
    Ok(tactile_config::parse(
        &tactile_config::to_toml(&cfg),
        "<configuration with command-line overrides>",
    )?)
}

/// The contact's estimated place in the daemon's newest readings (`servo/readings`, published
/// each cycle), waiting up to `wait` for one; `None` when none came (an older daemon).
fn newest_place(sub: &crate::top::ReadingsSub, wait: Duration) -> Option<[f64; 2]> {
    let end = Instant::now() + wait;
    loop {
        let mut newest = None;
        while let Ok(Some(s)) = sub.port.receive() {
            newest = Some(s.payload().place);
        }
        if newest.is_some() || Instant::now() >= end {
            return newest;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// `tactilectl status`: one status, with the contact's estimated place from the readings.
fn status_once(
    names: &ServiceNames,
    timeout: Duration,
    json: bool,
) -> Result<ExitCode, ClientError> {
    let reader = StatusReader::connect(names, false)?;
    let readings = crate::top::readings_subscriber(names).ok();
    let s = reader.first(timeout)?;
    let place = readings.and_then(|r| newest_place(&r, Duration::from_millis(300)));
    let text = if json {
        let mut v = format::status_json(&s);
        v["place"] = format::place_json(place);
        v.to_string()
    } else {
        format!("{}\n{}", format::status_text(&s), format::place_text(place))
    };
    print_out(&text);
    Ok(ExitCode::SUCCESS)
}

fn execute(cli: &Cli, cfg: &ClientConfig) -> Result<ExitCode, ClientError> {
    let names =
        ServiceNames::new(&cfg.ipc.prefix).map_err(|e| ClientError::BadInput(e.to_string()))?;
    let timeout = Duration::from_millis(u64::from(cfg.timeout_ms));
    let json = cli.json;
    let control = |kind: ControlKind, fill: &dyn Fn(&mut ControlRequest)| {
        let client = Client::connect(&names, timeout)?;
        let mut req = client.new_request(kind);
        fill(&mut req);
        control_request(&client, req, json)
    };
    match &cli.command {
        Command::Status { watch: false } => status_once(&names, timeout, json),
        Command::Status { watch: true } => watch(&names, timeout, json),
        Command::Top => crate::top::run(&names, timeout).map(|()| ExitCode::SUCCESS),
        Command::ServeFoxglove { listen } => {
            crate::foxglove::serve(&names, *listen).map(|()| ExitCode::SUCCESS)
        }
        Command::Target(TargetCommand::Capture) => control(ControlKind::SetTargetCapture, &|_| {}),
        Command::Target(TargetCommand::Set { file }) => {
            let reading = read_target_file(file)?;
            control(ControlKind::SetTargetReading, &|r| r.reading = reading)
        }
        Command::Target(TargetCommand::Latent { x, y, z }) => {
            let latent = [*x, *y, *z];
            if let Some(bad) = latent.iter().find(|v| !v.is_finite()) {
                return Err(ClientError::BadInput(format!(
                    "target latent: {bad} is not a finite number"
                )));
            }
            control(ControlKind::SetTargetLatent, &|r| r.latent = latent)
        }
        Command::Target(TargetCommand::At { u, v, pressure }) => {
            if let Some(bad) = [*u, *v, pressure.unwrap_or(0.0)]
                .iter()
                .find(|x| !x.is_finite())
            {
                return Err(ClientError::BadInput(format!(
                    "target at: {bad} is not a finite number"
                )));
            }
            let place = [*u * 1e-3, v.to_radians(), pressure.unwrap_or(f64::NAN)];
            control(ControlKind::SetTargetPlace, &|r| r.place = place)
        }
        Command::Target(TargetCommand::Clear) => control(ControlKind::ClearTarget, &|_| {}),
        Command::Enable => control(ControlKind::Enable, &|_| {}),
        Command::Disable => control(ControlKind::Disable, &|_| {}),
        Command::Calibrate => control(ControlKind::Calibrate, &|_| {}),
        Command::Model(ModelCommand::Load { path }) => {
            let path = model_path(path)?;
            control(ControlKind::LoadModel, &|r| r.path = path)
        }
        Command::Model(ModelCommand::Info) => control(ControlKind::ModelInfo, &|_| {}),
        Command::Model(ModelCommand::Rollback) => control(ControlKind::ModelRollback, &|_| {}),
        Command::Stats => control(ControlKind::Stats, &|_| {}),
        Command::Record(RecordCommand::Dump) => {
            // Writing the ring takes the daemon a moment (30 s of cycles: about 0.1 s); it
            // answers within a second whatever the disk does.
            let client = Client::connect(&names, timeout.max(Duration::from_secs(5)))?;
            let req = client.new_request(ControlKind::RecordDump);
            control_request(&client, req, json)
        }
        Command::Record(RecordCommand::Summary { file }) => {
            let s = crate::summary::summarise(file).map_err(ClientError::BadInput)?;
            print_out(&if json {
                crate::summary::summary_json(&s).to_string()
            } else {
                crate::summary::summary_text(&s)
            });
            Ok(ExitCode::SUCCESS)
        }
        Command::Completions { .. } => Ok(ExitCode::SUCCESS),
    }
}

/// The model file's absolute path as the request carries it; errors name the file.
fn model_path(path: &Path) -> Result<FixedText<PATH_CAPACITY>, ClientError> {
    let abs = std::fs::canonicalize(path)
        .map_err(|e| ClientError::BadInput(format!("model file {}: {e}", path.display())))?;
    if !abs.is_file() {
        return Err(ClientError::BadInput(format!(
            "model file {}: not a file",
            abs.display()
        )));
    }
    let Some(text) = abs.to_str() else {
        return Err(ClientError::BadInput(format!(
            "model file {}: the path is not UTF-8, which the request cannot carry; rename or \
             link it",
            abs.display()
        )));
    };
    FixedText::new(text).ok_or_else(|| {
        ClientError::BadInput(format!(
            "model file {text}: the absolute path is {} bytes, the request carries at most \
             {PATH_CAPACITY}; move or link the file to a shorter path",
            text.len()
        ))
    })
}

/// Send one request, print the answer (JSON to stdout whatever the status; text to stdout when
/// done, the daemon's message to stderr when not) and give the exit code.
fn control_request(
    client: &Client,
    req: ControlRequest,
    json: bool,
) -> Result<ExitCode, ClientError> {
    let resp = client.exchange(req)?;
    if json {
        print_out(&format::response_json(&resp).to_string());
    }
    check_status(&resp)?;
    if !json {
        print_out(&format::response_text(&resp));
    }
    Ok(ExitCode::SUCCESS)
}

/// Print `text` and a newline; a closed pipe (`tactilectl ... | head`) is not an error.
/// Returns `false` when stdout is gone.
fn print_out(text: &str) -> bool {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{text}").and_then(|()| out.flush()).is_ok()
}

const WATCH_PERIOD: Duration = Duration::from_millis(100);

fn watch(names: &ServiceNames, timeout: Duration, json: bool) -> Result<ExitCode, ClientError> {
    let reader = StatusReader::connect(names, true)?;
    let mut last_print: Option<Instant> = None;
    let mut last_seen = Instant::now();
    let mut newest = None;
    let mut warned = false;
    loop {
        if let Some(s) = reader.latest()? {
            newest = Some(s);
            last_seen = Instant::now();
            warned = false;
        }
        if newest.is_some() && last_print.is_none_or(|t| t.elapsed() >= WATCH_PERIOD) {
            if let Some(s) = newest.take() {
                let line = if json {
                    format::status_json(&s).to_string()
                } else {
                    format::status_line(&s)
                };
                if !print_out(&line) {
                    break;
                }
            }
            last_print = Some(Instant::now());
        }
        if !warned && last_seen.elapsed() > timeout {
            eprintln!(
                "tactilectl: no status on {} for {} ms; is tactiled still running? (still \
                 watching; Ctrl-C stops)",
                reader.service(),
                timeout.as_millis()
            );
            warned = true;
        }
        if !reader.wait(Duration::from_millis(10)) {
            break;
        }
    }
    Ok(ExitCode::SUCCESS)
}
