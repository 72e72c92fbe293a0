//! `tactile-ros2`: the tactile servo on ROS 2 (`docs/HARDWARE.md`, "With ROS 2").

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use nix::sys::signal::{SigSet, Signal};
use tactile_config::Ros2Config;

/// The servo on ROS 2: reads a BioTac hand message and the arm's tool frame from ROS 2, feeds
/// them to tactiled over iceoryx2, and publishes tactiled's twist as
/// geometry_msgs/msg/TwistStamped for MoveIt Servo (zero when tactiled stops answering).
/// Example: `tactile-ros2 --config /etc/tactile/ros2.toml`.
#[derive(Parser, Debug)]
#[command(name = "tactile-ros2", version)]
struct Cli {
    /// Configuration file (else $TACTILE_ROS2_CONFIG, else /etc/tactile/ros2.toml, else
    /// defaults; config/ros2.toml lists every key).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Service name prefix of tactiled (overrides ipc.prefix).
    #[arg(long)]
    prefix: Option<String>,
    /// DDS domain (overrides node.domain_id).
    #[arg(long)]
    domain_id: Option<u16>,
    /// Print the effective configuration and exit.
    #[arg(long)]
    print_config: bool,
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    let (mut cfg, _) = tactile_config::resolve::<Ros2Config>(cli.config.as_deref())?;
    if let Some(p) = cli.prefix {
        cfg.ipc.prefix = p;
    }
    if let Some(d) = cli.domain_id {
        cfg.node.domain_id = d;
    }
    let cfg: Ros2Config = tactile_config::parse(
        &tactile_config::to_toml(&cfg),
        "<configuration with command-line overrides>",
    )?;
    if cli.print_config {
        print!("{}", tactile_config::to_toml(&cfg));
        return Ok(ExitCode::SUCCESS);
    }
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let stop = Arc::new(AtomicBool::new(false));
    stop_on_signals(Arc::clone(&stop))?;
    let tally = tactile_ros2::bridge::run(&cfg, &stop)?;
    eprintln!(
        "tactile-ros2: {} samples, {} robot states, {} twists ({} zero by the watchdog, which \
         tripped {} times), {} messages refused",
        tally.samples,
        tally.states,
        tally.twists,
        tally.watchdog_zeros,
        tally.watchdog_trips,
        tally.refused
    );
    Ok(ExitCode::SUCCESS)
}

/// SIGINT and SIGTERM set `stop`, taken on a thread of their own: every other thread blocks them
/// (the mask is set before any exists, and threads inherit it). A stop signal landing in RustDDS's
/// event-loop thread ends that loop ("dp_event_loop poll failed: Interrupted system call": it
/// treats EINTR as fatal), and the node's shutdown then fails entity by entity.
fn stop_on_signals(stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])?;
    stop_signals().thread_block()?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            // Unblocked here only, so the handler runs on this thread, whose wait retries EINTR.
            if let Err(e) = stop_signals().thread_unblock() {
                tracing::error!("cannot take SIGINT and SIGTERM on the signal thread: {e}");
                return;
            }
            for _ in signals.forever() {
                stop.store(true, Ordering::SeqCst);
            }
        })?;
    Ok(())
}

/// SIGINT and SIGTERM, the signals that stop the bridge.
fn stop_signals() -> SigSet {
    let mut set = SigSet::empty();
    set.add(Signal::SIGINT);
    set.add(Signal::SIGTERM);
    set
}

fn main() -> ExitCode {
    let filter = tracing_subscriber::EnvFilter::try_from_env("TACTILE_LOG").unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new("info,rustdds=warn,ros2_client=error")
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("tactile-ros2: {e:#}");
            ExitCode::FAILURE
        }
    }
}
