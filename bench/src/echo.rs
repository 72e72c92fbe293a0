//! The transport's floors: a bare peer in its own process that answers every tactile sample with a
//! twist command at once, no servo work, over the same services and message sizes as `tactiled`,
//! waking as `tactiled`'s loop does ([`tactile_daemon::rt::wait_scheduled`], in any of its wait
//! modes) and under the same process settings (timer slack, SCHED_FIFO, locked memory) when it
//! may. With the daemon's wait mode, the difference between the daemon and this echo is what the
//! daemon adds; with `event` or `spin` it is the plain event wait's or the busy poll's floor.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;
use tactile_daemon::rt::{Schedule, StreamWake, WaitMode, wait_scheduled};
use tactile_daemon::system;
use tactile_ipc::clock::{monotonic_ns, precise_timers};
use tactile_ipc::services::Subscriber as Sub;
use tactile_ipc::{ServiceNames, TactileSample, TwistCommand};

use crate::driver::transport;

/// How the echo runs.
#[derive(Debug, Clone)]
pub struct EchoSettings {
    /// Service prefix.
    pub prefix: String,
    /// The samples' period (ns).
    pub period_ns: u64,
    /// As the daemon's `realtime.wait`.
    pub wait: WaitMode,
    /// As the daemon's `realtime.wake_lead_us` (ns).
    pub wake_lead_ns: u64,
    /// As the daemon's `realtime.deadline_periods`.
    pub deadline_periods: f64,
    /// Ask for SCHED_FIFO at this priority (as the daemon's `realtime.priority`).
    pub fifo_priority: Option<u8>,
}

/// The echo's ends of the daemon's services.
struct EchoPorts {
    samples: Sub<TactileSample>,
    wake: StreamWake,
    robot: Sub<tactile_ipc::RobotState>,
    twist: iceoryx2::port::publisher::Publisher<ipc::Service, TwistCommand, ()>,
    twist_wake: iceoryx2::port::notifier::Notifier<ipc::Service>,
}

impl EchoPorts {
    fn open(names: &ServiceNames) -> anyhow::Result<Self> {
        use tactile_ipc::services::{self, Access::OpenOrCreate, Event};
        let node = services::node()?;
        Ok(Self {
            samples: services::subscriber(&node, names, OpenOrCreate)?,
            wake: StreamWake::open(&services::tactile_wake(&node, names, OpenOrCreate)?)?,
            robot: services::subscriber(&node, names, OpenOrCreate)?,
            twist: services::publisher(&node, names, OpenOrCreate)?,
            twist_wake: services::notifier(&node, names, Event::TwistWake, OpenOrCreate)?,
        })
    }

    fn receive(&self) -> anyhow::Result<Option<TactileSample>> {
        Ok(self
            .samples
            .receive()
            .map_err(|e| transport("sample receive", &e))?
            .map(|s| *s))
    }

    /// Answer `sample` as the daemon would, after reading the newest robot state.
    fn answer(&self, sample: &TactileSample, seq: u64) -> anyhow::Result<()> {
        // The robot state is read as the daemon reads it: the newest, after the sample.
        while self
            .robot
            .receive()
            .map_err(|e| transport("robot receive", &e))?
            .is_some()
        {}
        let _ = self.twist.send_copy(TwistCommand {
            seq,
            timestamp_ns: monotonic_ns(),
            sample_seq: sample.seq,
            sample_timestamp_ns: sample.timestamp_ns,
            twist: [0.0; 6],
            state: 0,
            _reserved: 0,
        });
        let _ = self.twist_wake.notify();
        Ok(())
    }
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
        warnings.push(e.to_string());
    }
    let _ = precise_timers();
    let ports = EchoPorts::open(&ServiceNames::new(&set.prefix)?)?;
    if let Err(e) = system::lock_memory() {
        warnings.push(e.to_string());
    }
    if !warnings.is_empty() {
        eprintln!(
            "tactile-bench echo: running without {}",
            warnings.join("; ")
        );
    }
    let deadline_ns = (set.deadline_periods * set.period_ns as f64) as u64;
    let mut schedule = Schedule::new(set.wait, set.period_ns, set.wake_lead_ns);
    let mut last_arrival: Option<u64> = None;
    let mut last_stamp = 0;
    let mut answered = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let sample = match last_arrival {
            None => {
                let _ = ports
                    .wake
                    .listener()
                    .timed_wait(|_| {}, Duration::from_millis(10));
                ports.receive()?
            }
            Some(last) => wait_scheduled(
                &mut schedule,
                &ports.wake,
                || ports.receive(),
                || {},
                last_stamp,
                last + deadline_ns,
            )?,
        };
        let Some(sample) = sample else {
            // A deadline passed (the driver paused): wait afresh, as the daemon does.
            last_arrival = last_arrival.map(|_| monotonic_ns());
            continue;
        };
        last_arrival = Some(monotonic_ns());
        last_stamp = sample.timestamp_ns;
        ports.answer(&sample, answered)?;
        answered += 1;
        if answered.is_multiple_of(128) {
            let _ = ports.twist.update_connections();
        }
    }
    Ok(answered)
}
