//! The transport's floor: a bare peer in its own process that answers every tactile sample with a
//! twist command at once, no servo work, over the same services and message sizes as `tactiled`,
//! waking exactly as `tactiled`'s loop does ([`tactile_daemon::rt::wait_scheduled`]) and under the
//! same process settings (timer slack, SCHED_FIFO, locked memory) when it may. The difference
//! between the daemon and this echo is what the daemon adds.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::port::update_connections::UpdateConnections;
use tactile_daemon::rt::wait_scheduled;
use tactile_daemon::system;
use tactile_ipc::clock::{monotonic_ns, precise_timers};
use tactile_ipc::{ServiceNames, TactileSample, TwistCommand};

/// How the echo runs.
#[derive(Debug, Clone)]
pub struct EchoSettings {
    /// Service prefix.
    pub prefix: String,
    /// The samples' period (ns).
    pub period_ns: u64,
    /// As the daemon's `realtime.wake_lead_us` (ns).
    pub wake_lead_ns: u64,
    /// As the daemon's `realtime.deadline_periods`.
    pub deadline_periods: f64,
    /// Ask for SCHED_FIFO at this priority (as the daemon's `realtime.priority`).
    pub fifo_priority: Option<u8>,
}

fn ipc_err(what: &str) -> impl Fn(&dyn std::fmt::Debug) -> anyhow::Error + '_ {
    move |e| anyhow::anyhow!("iceoryx2 ({what}): {e:?}")
}

/// Answer samples until SIGTERM or SIGINT. Returns the samples answered.
pub fn run(set: &EchoSettings) -> anyhow::Result<u64> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let mut warnings = Vec::new();
    if let Some(p) = set.fifo_priority
        && let Err(e) = system::sched_fifo(p)
    {
        warnings.push(e);
    }
    let _ = precise_timers();
    let names = ServiceNames::new(&set.prefix)?;
    use tactile_ipc::services::{self, Access::OpenOrCreate};
    let node = services::node()?;
    let samples = services::tactile_sample(&node, &names, OpenOrCreate)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc_err("sample subscriber")(&e))?;
    let wake = services::tactile_wake(&node, &names, OpenOrCreate)?
        .listener_builder()
        .create()
        .map_err(|e| ipc_err("sample listener")(&e))?;
    let robot = services::robot_state(&node, &names, OpenOrCreate)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc_err("robot subscriber")(&e))?;
    let twist = services::twist_command(&node, &names, OpenOrCreate)?
        .publisher_builder()
        .create()
        .map_err(|e| ipc_err("twist publisher")(&e))?;
    let twist_wake = services::twist_wake(&node, &names, OpenOrCreate)?
        .notifier_builder()
        .create()
        .map_err(|e| ipc_err("twist notifier")(&e))?;
    if let Err(e) = system::lock_memory() {
        warnings.push(e);
    }
    if !warnings.is_empty() {
        eprintln!(
            "tactile-bench echo: running without {}",
            warnings.join("; ")
        );
    }
    let deadline_ns = (set.deadline_periods * set.period_ns as f64) as u64;
    let receive = || -> anyhow::Result<Option<TactileSample>> {
        Ok(samples
            .receive()
            .map_err(|e| ipc_err("sample receive")(&e))?
            .map(|s| *s))
    };
    let mut last_arrival: Option<u64> = None;
    let mut last_stamp = 0;
    let mut answered = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let sample = match last_arrival {
            None => {
                let _ = wake.timed_wait(|_| {}, Duration::from_millis(10));
                receive()?
            }
            Some(last) => wait_scheduled(
                &wake,
                receive,
                || {},
                last_stamp,
                last + deadline_ns,
                set.period_ns,
                set.wake_lead_ns,
            )?,
        };
        let Some(sample) = sample else {
            // A deadline passed (the driver paused): wait afresh, as the daemon does.
            last_arrival = last_arrival.map(|_| monotonic_ns());
            continue;
        };
        last_arrival = Some(monotonic_ns());
        last_stamp = sample.timestamp_ns;
        // The robot state is read as the daemon reads it: the newest, after the sample.
        while robot
            .receive()
            .map_err(|e| ipc_err("robot receive")(&e))?
            .is_some()
        {}
        let _ = twist.send_copy(TwistCommand {
            seq: answered,
            timestamp_ns: monotonic_ns(),
            sample_seq: sample.seq,
            sample_timestamp_ns: sample.timestamp_ns,
            twist: [0.0; 6],
            state: 0,
            _reserved: 0,
        });
        let _ = twist_wake.notify();
        answered += 1;
        if answered.is_multiple_of(128) {
            let _ = twist.update_connections();
        }
    }
    Ok(answered)
}
