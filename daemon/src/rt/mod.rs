//! The real-time loop: one thread, woken by each tactile sample, running DESIGN.md §3 steps 1-8.
//!
//! Per turn: wait for the next sample, apply the commands the control thread queued (so one
//! answered before the sample came is in force for it), check the control thread's heartbeat
//! (disabling servoing when it is stale), take the newest robot state, run `core`'s servo step,
//! publish the twist (and wake the driver), hand a report to the control thread, publish the
//! status. Nothing on this path allocates, locks or logs: the ports are created before the loop,
//! the rings are pre-allocated, a replaced model is handed back to be freed elsewhere, and
//! `tests/no_alloc.rs` counts the allocations of many turns (zero).
//!
//! **Waiting** (`realtime.wait`). A blocking wake-up through the event is slow on a VM (DESIGN.md
//! §6; the event floor of docs/BENCHMARKS.md, section 2); the loop knows when the next sample is
//! due (one period after the last one was taken, by its time stamp; in lockstep simulation, whose
//! stamps are simulated, it waits on the event), so by default (`hybrid`) it waits on the sample's
//! event with a timeout of `wake_lead` before that, polls until a little after it, and only then
//! waits on the event again until the deadline (`deadline_periods` periods after the last sample).
//! A sample on time finds the loop polling (the median of a busy poll); a sample that comes early
//! (the driver was late once and is on time again) wakes it through the event at once, so the tail
//! is never the timer's. While it polls it keeps a notification of its own pending on its listener
//! ([`StreamWake`]), so that the driver's notify of a sample on time costs the driver no system
//! call. `predictive` sleeps on the clock instead (such a sample then waits for the timer),
//! `event` waits on the event alone (as does `wake_lead_us = 0`), `spin` polls throughout.
//!
//! **Deadlines.** No sample within the deadline: zero twist (answering the last sample), a miss is
//! counted, the state is fault / sample deadline, and every further period without a sample counts
//! another. With `realtime.clock = "driver"` (lockstep simulation only) the deadline is the
//! driver's: the loop waits for each sample however long it takes on this machine's clock. A
//! robot state older than the deadline relative to the sample (both time stamps come from the
//! driver, so this holds in lockstep simulation too) is also a miss: zero twist, fault / robot
//! state stale. When inputs return the servo resumes by itself.
//!
//! **Decisions.** What a sample, a miss or a command does (refusals, bursts, calibration, the
//! robot-state checks, the servo step, the state machine) is [`Machine`]'s, the same code a
//! replay runs (`crate::machine`); this module adds the ports, the schedule and the rings, and
//! hands every turn to the flight recorder when it is on (`crate::recorder`).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use rtrb::{Consumer, Producer};
pub use tactile_config::WaitMode;
use tactile_core::model::Model;
use tactile_core::servo::{ServoParams, ServoState};
use tactile_core::{Latent, Reading};
use tactile_ipc::clock::monotonic_ns;
use tactile_ipc::services::{Publisher as Pub, Subscriber as Sub};
use tactile_ipc::{
    RobotState, ServiceNames, ServoStateCode, ServoStatus, TactileSample, TwistCommand,
};

use crate::machine::{Answer, Machine, Rules};
use crate::recorder::FlightTx;
use crate::shared::{COMMANDS, Cmd, CycleReport, REPORTS};

mod wait;

pub use wait::{Schedule, StreamWake, wait_scheduled};

pub use crate::machine::MAX_COUNT;

/// A twist sample loaned ahead of its command ([`RtPorts::twist_loan`]).
type TwistLoan = iceoryx2::sample_mut_uninit::SampleMutUninit<
    ipc::Service,
    core::mem::MaybeUninit<TwistCommand>,
    (),
>;

/// Failure of the loop's transport.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    /// A service or port could not be opened (the error names which).
    #[error(transparent)]
    Open(#[from] tactile_ipc::IpcError),
    /// iceoryx2 failed to receive from a subscriber the loop holds.
    #[error("iceoryx2: receiving {what}: {why}")]
    Receive {
        /// What was received.
        what: &'static str,
        /// iceoryx2's reason.
        why: String,
    },
}

impl RtError {
    fn receive(what: &'static str, e: impl std::fmt::Debug) -> Self {
        RtError::Receive {
            what,
            why: format!("{e:?}"),
        }
    }
}

/// The loop thread's ports (iceoryx2 ports are not `Send`: they are made on that thread).
pub struct RtPorts {
    _node: Node<ipc::Service>,
    samples: Sub<TactileSample>,
    sample_wake: StreamWake,
    robot: Sub<RobotState>,
    twist: Pub<TwistCommand>,
    /// The next twist's sample, loaned while the loop polls for its sample: the loan is the cold
    /// part of a send after 10 ms asleep (the figures: docs/EXPERIMENTS.md, "2026-12-18, commit
    /// 4da7d63: the twist loaned while polling"), and loaning it early takes it off the way from
    /// sample to command. It is the same loan `send_copy` makes (iceoryx2's one allocation per
    /// message sent), only earlier; none is made that is not sent.
    twist_loan: Option<TwistLoan>,
    twist_wake: iceoryx2::port::notifier::Notifier<ipc::Service>,
    status: Pub<ServoStatus>,
}

impl RtPorts {
    /// Open every service the loop uses under `names`.
    pub fn open(names: &ServiceNames) -> Result<Self, RtError> {
        use tactile_ipc::services::{self, Access::OpenOrCreate, Event};
        let node = services::node()?;
        let samples = services::subscriber(&node, names, OpenOrCreate)?;
        let sample_wake =
            StreamWake::open(&Event::TactileWake.service(&node, names, OpenOrCreate)?)?;
        let robot = services::subscriber(&node, names, OpenOrCreate)?;
        // One publisher and one notifier on the arm's commands (`services::TWIST_COMMAND`): a
        // second daemon, or any other process, is refused here.
        let twist = services::publisher(&node, names, OpenOrCreate)?;
        let twist_wake = services::notifier(&node, names, Event::TwistWake, OpenOrCreate)?;
        let status = services::publisher(&node, names, OpenOrCreate)?;
        Ok(Self {
            _node: node,
            samples,
            sample_wake,
            robot,
            twist,
            twist_loan: None,
            twist_wake,
            status,
        })
    }
}

/// The next sample of `samples`, copied out, if one is there.
fn receive_sample(samples: &Sub<TactileSample>) -> Result<Option<TactileSample>, RtError> {
    Ok(samples
        .receive()
        .map_err(|e| RtError::receive("a sample", e))?
        .map(|s| *s))
}

/// Timing and limits of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RtSettings {
    /// Tactile period (ns).
    pub period_ns: u64,
    /// Later than this after the last sample is a miss (ns).
    pub deadline_ns: u64,
    /// How the loop waits for its samples.
    pub wait: WaitMode,
    /// `predictive` and `hybrid`: wake this long before a sample is due, then poll (ns); 0:
    /// event only.
    pub wake_lead_ns: u64,
    /// Publish a status every this many cycles.
    pub status_every: u64,
    /// Largest accepted `R_e` error.
    pub max_rotation_error: f64,
    /// Off-contact samples of the start-up calibration.
    pub calibration_samples: u32,
    /// Off-contact samples of each automatic re-tare; 0: none.
    pub auto_tare_samples: u32,
    /// Watch for failed electrodes.
    pub electrode_watch: bool,
    /// The sample deadline is counted in the driver's time stamps, not on this machine's clock
    /// (`realtime.clock = "driver"`, lockstep simulation): the loop waits for each sample as
    /// long as it takes and never declares a miss itself.
    pub driver_clock: bool,
}

impl RtSettings {
    /// The machine's rules under these settings.
    pub fn rules(&self) -> Rules {
        Rules {
            period_ns: self.period_ns,
            deadline_ns: self.deadline_ns,
            max_rotation_error: self.max_rotation_error,
            auto_tare_samples: self.auto_tare_samples,
            electrode_watch: self.electrode_watch,
        }
    }

    /// The settings `tactiled` runs with under `cfg` (`[realtime]`, `[status]`, `[servo]`).
    pub fn from_config(cfg: &tactile_config::DaemonConfig) -> Self {
        let period_ns = 1_000_000_000 / u64::from(cfg.realtime.rate_hz.max(1));
        Self {
            period_ns,
            deadline_ns: (cfg.realtime.deadline_periods * period_ns as f64) as u64,
            wait: cfg.realtime.wait,
            wake_lead_ns: u64::from(cfg.realtime.wake_lead_us) * 1000,
            status_every: u64::from(cfg.status.every_cycles),
            max_rotation_error: cfg.servo.max_rotation_error,
            calibration_samples: cfg.servo.calibration_samples,
            auto_tare_samples: if cfg.servo.auto_tare {
                cfg.servo.auto_tare_samples
            } else {
                0
            },
            electrode_watch: cfg.servo.electrode_watch,
            driver_clock: cfg.realtime.clock == tactile_config::DeadlineClock::Driver,
        }
    }
}

/// The ends of the rings the loop holds.
pub struct RtRings {
    /// Commands from the control thread.
    pub commands: Consumer<Cmd>,
    /// Reports to the control thread.
    pub reports: Producer<CycleReport>,
    /// Replaced models, to be freed by the control thread.
    pub garbage: Producer<Box<Model>>,
}

/// The ends of the rings the control thread holds.
pub struct ControlRings {
    /// Commands to the loop.
    pub commands: Producer<Cmd>,
    /// The loop's reports.
    pub reports: Consumer<CycleReport>,
    /// Models the loop replaced, to be freed here.
    pub garbage: Consumer<Box<Model>>,
}

impl RtRings {
    /// The rings between the loop and the control thread ([`COMMANDS`] commands, [`REPORTS`]
    /// reports, 8 replaced models): the loop's ends and the control thread's.
    #[must_use]
    pub fn new() -> (Self, ControlRings) {
        let (commands, cmd_rx) = rtrb::RingBuffer::new(COMMANDS);
        let (rep_tx, reports) = rtrb::RingBuffer::new(REPORTS);
        let (gar_tx, garbage) = rtrb::RingBuffer::new(8);
        let rt = Self {
            commands: cmd_rx,
            reports: rep_tx,
            garbage: gar_tx,
        };
        let control = ControlRings {
            commands,
            reports,
            garbage,
        };
        (rt, control)
    }
}

/// What one turn did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Turn {
    /// A sample was served.
    Cycle,
    /// The deadline passed without a sample.
    Miss,
    /// No sample has ever arrived; waited a little.
    Waiting,
}

/// The loop: ports, timing and rings around a [`Machine`].
pub struct Rt {
    ports: RtPorts,
    set: RtSettings,
    /// How the loop waits for its samples, with the timer lateness it has seen.
    schedule: Schedule,
    rings: RtRings,
    progress: Arc<AtomicU64>,
    machine: Machine,
    held_garbage: Option<Box<Model>>,
    /// A state to re-run the last step on while waiting (cache warming).
    scratch: ServoState,
    last_arrival: Option<u64>,
    robot: Option<RobotState>,
    twist_seq: u64,
    status_seq: u64,
    /// The flight recorder's end, when it is on.
    flight: Option<FlightTx>,
    /// The control thread's heartbeat (monotonic ns of its last turn; 0: not started) and how
    /// old it may get before the loop disables servoing.
    control_watch: Option<(Arc<AtomicU64>, u64)>,
    /// The loop disabled servoing because the control thread stopped turning; until the next
    /// enable, statuses give [`tactile_ipc::ServoReason::ControlStalled`] for "disabled".
    control_lost: bool,
}

impl Rt {
    /// A loop over `ports`, starting with a calibration of the offsets.
    pub fn new(
        ports: RtPorts,
        set: RtSettings,
        rings: RtRings,
        progress: Arc<AtomicU64>,
        params: ServoParams,
        model: Option<(Box<Model>, [u8; 32])>,
    ) -> Self {
        let machine = Machine::new(set.rules(), params, model, set.calibration_samples);
        Self {
            ports,
            schedule: Schedule::new(set.wait, set.period_ns, set.wake_lead_ns),
            set,
            rings,
            progress,
            machine,
            held_garbage: None,
            scratch: ServoState::new(Reading::zeros()),
            last_arrival: None,
            robot: None,
            twist_seq: 0,
            status_seq: 0,
            flight: None,
            control_watch: None,
            control_lost: false,
        }
    }

    /// Watch the control thread's heartbeat `beat` (monotonic ns, as `Control::with_heartbeat`
    /// stores it): when it is older than `timeout_ns` at a turn, the loop disables servoing by
    /// itself (a disable command, recorded as one), so the arm stops even if the control thread
    /// is stuck and no client can be answered.
    pub fn with_control_watch(mut self, beat: Arc<AtomicU64>, timeout_ns: u64) -> Self {
        self.control_watch = Some((beat, timeout_ns));
        self
    }

    /// Whether the loop disabled servoing because the control thread stopped turning.
    pub fn control_lost(&self) -> bool {
        self.control_lost
    }

    /// Record every turn into `flight` (the flight recorder's queue).
    pub fn with_recorder(mut self, flight: FlightTx) -> Self {
        self.flight = Some(flight);
        self
    }

    /// Run turns until `stop` is set; then command zero twist once more.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<(), RtError> {
        while !stop.load(Ordering::Relaxed) {
            self.turn()?;
            // Progress is every turn, served or not: the watchdog pings while the loop turns.
            self.progress.fetch_add(1, Ordering::Relaxed);
        }
        self.shutdown();
        Ok(())
    }

    /// The state of the last turn ([`ServoStateCode`] as on the wire).
    pub fn state(&self) -> u32 {
        self.machine.state()
    }

    /// Messages published so far (twist commands and statuses).
    pub fn published(&self) -> u64 {
        self.twist_seq + self.status_seq
    }

    /// Command zero twist (on exit).
    pub fn shutdown(&mut self) {
        let seq = self.machine.last_seq();
        let ts = self.machine.last_sample_ts();
        self.publish_twist(seq, ts, [0.0; 6], ServoStateCode::Idle as u32);
    }

    /// One turn: commands, wait for a sample (or its deadline), robot state, serve it.
    pub fn turn(&mut self) -> Result<Turn, RtError> {
        let machine = &self.machine;
        if let Some(f) = self.flight.as_mut() {
            f.turn(|| machine.snapshot());
        }
        self.release_garbage();
        let sample = self.wait_sample()?;
        // Commands after the wait: one the control thread answered before this sample came is
        // in force for it (in lockstep, where the driver holds while a client is answered, a
        // request lands on a known sample however the threads were scheduled).
        self.apply_commands();
        self.watch_control();
        let Some(sample) = sample else {
            return match self.last_arrival {
                None => Ok(Turn::Waiting),
                Some(_) if self.set.driver_clock => Ok(Turn::Waiting),
                Some(_) => {
                    self.miss();
                    Ok(Turn::Miss)
                }
            };
        };
        // The newest robot state at the sample's arrival, taken only now: a driver publishes the
        // states of the ticks before the sample while this loop waits (in lockstep simulation
        // always), and the servo must not depend on how far that wait had got.
        self.drain_robot()?;
        let arrival = monotonic_ns();
        self.last_arrival = Some(arrival);
        let answer = self.machine.cycle(&sample, self.robot.as_ref());
        self.publish_twist(
            sample.seq,
            sample.timestamp_ns,
            answer.twist,
            self.machine.state(),
        );
        self.finish_cycle(sample.seq, sample.timestamp_ns, &answer);
        if let Some(f) = self.flight.as_mut() {
            f.cycle(
                arrival,
                Some(&sample),
                self.robot.as_ref(),
                self.twist_seq - 1,
                &answer,
                self.machine.report(),
            );
        }
        Ok(Turn::Cycle)
    }

    fn apply_commands(&mut self) {
        while let Ok(cmd) = self.rings.commands.pop() {
            if matches!(cmd, Cmd::Enable(true)) {
                self.control_lost = false;
            }
            self.apply(cmd);
        }
    }

    fn apply(&mut self, cmd: Cmd) {
        if let Some(f) = self.flight.as_mut() {
            f.command(&cmd);
        }
        if let Some(old) = self.machine.apply(cmd) {
            self.hand_back(old);
        }
    }

    /// The control thread's heartbeat (see [`Rt::with_control_watch`]).
    fn watch_control(&mut self) {
        let Some((beat, timeout_ns)) = &self.control_watch else {
            return;
        };
        let last = beat.load(Ordering::Relaxed);
        if last == 0 || self.control_lost {
            return;
        }
        if monotonic_ns().saturating_sub(last) > *timeout_ns {
            self.control_lost = true;
            if self.machine.enabled() {
                self.apply(Cmd::Enable(false));
            }
        }
    }

    fn hand_back(&mut self, old: Box<Model>) {
        if let Err(rtrb::PushError::Full(old)) = self.rings.garbage.push(old) {
            // The control thread frees within a millisecond; hold one until it has room.
            if let Some(older) = self.held_garbage.replace(old) {
                // Two swaps faster than the control thread runs: free here (never in practice).
                drop(older);
            }
        }
    }

    fn release_garbage(&mut self) {
        if let Some(old) = self.held_garbage.take() {
            self.hand_back(old);
        }
    }

    fn drain_robot(&mut self) -> Result<(), RtError> {
        while let Some(s) = self
            .ports
            .robot
            .receive()
            .map_err(|e| RtError::receive("a robot state", e))?
        {
            // A repeat or an older state (its sequence number and time stamp not after the one
            // held) is ignored; a sequence that goes back with a later stamp is a restarted
            // driver counting anew, and is taken.
            let older = self
                .robot
                .is_some_and(|r| s.seq <= r.seq && s.timestamp_ns <= r.timestamp_ns);
            if !older {
                self.robot = Some(*s);
            }
        }
        Ok(())
    }

    fn wait_sample(&mut self) -> Result<Option<TactileSample>, RtError> {
        if let Some(s) = receive_sample(&self.ports.samples)? {
            return Ok(Some(s));
        }
        // Nothing yet from the driver, or time is the driver's (no deadline on this machine's
        // clock): wait on the event a little at a time (the caller checks for a stop between
        // turns).
        let last = match self.last_arrival {
            Some(last) if !self.set.driver_clock => last,
            _ => {
                let _ = self
                    .ports
                    .sample_wake
                    .listener()
                    .timed_wait(|_| {}, Duration::from_millis(10));
                return receive_sample(&self.ports.samples);
            }
        };
        let deadline = last + self.set.deadline_ns;
        let RtPorts {
            samples,
            sample_wake,
            twist,
            twist_loan,
            ..
        } = &mut self.ports;
        let last_ts = self.machine.last_sample_ts();
        let (machine, scratch) = (&mut self.machine, &mut self.scratch);
        wait_scheduled(
            &mut self.schedule,
            sample_wake,
            || receive_sample(samples),
            || {
                machine.warm(scratch);
                if twist_loan.is_none() {
                    *twist_loan = twist.loan_uninit().ok();
                }
            },
            last_ts,
            deadline,
        )
    }

    fn miss(&mut self) {
        let now = monotonic_ns();
        // The next miss is one period later.
        self.last_arrival = Some(now.saturating_sub(self.set.deadline_ns) + self.set.period_ns);
        let answer = self.machine.miss();
        let seq = self.machine.last_seq();
        let ts = self.machine.last_sample_ts();
        self.publish_twist(seq, ts, answer.twist, self.machine.state());
        self.finish_cycle(seq, ts, &answer);
        if let Some(f) = self.flight.as_mut() {
            f.cycle(
                now,
                None,
                None,
                self.twist_seq - 1,
                &answer,
                self.machine.report(),
            );
        }
    }

    fn publish_twist(&mut self, sample_seq: u64, sample_ts: u64, twist: [f64; 6], state: u32) {
        let cmd = TwistCommand {
            seq: self.twist_seq,
            timestamp_ns: monotonic_ns(),
            sample_seq,
            sample_timestamp_ns: sample_ts,
            twist,
            state,
            _reserved: 0,
        };
        self.twist_seq += 1;
        // A full or absent subscriber is not the loop's problem: the driver's watchdog stops.
        let loan = match self.ports.twist_loan.take() {
            Some(loan) => Ok(loan),
            None => self.ports.twist.loan_uninit(),
        };
        if let Ok(loan) = loan {
            let _ = loan.write_payload(cmd).send();
        }
        let _ = self.ports.twist_wake.notify();
    }

    fn finish_cycle(&mut self, sample_seq: u64, sample_ts: u64, answer: &Answer) {
        let now = monotonic_ns();
        // Latency only when the sample is stamped on this machine's monotonic clock (not in
        // lockstep simulation, whose stamps are simulated time).
        let latency = if sample_ts > 0 && sample_ts <= now && now - sample_ts < 1_000_000_000 {
            now - sample_ts
        } else {
            0
        };
        self.machine.report_mut().latency_ns = latency;
        let r = *self.machine.report();
        // The report first, then the status: a client that saw this status is answered by a
        // control thread that has this report (it drains the reports before each request).
        if self.rings.reports.push(r).is_err() {
            self.machine.report_mut().dropped_reports += 1;
        }
        if r.cycles.is_multiple_of(self.set.status_every) {
            let target = self.machine.target();
            let t = target.unwrap_or_else(|| Latent::from_element(f64::NAN));
            let status = ServoStatus {
                seq: self.status_seq,
                timestamp_ns: now,
                sample_seq,
                state: r.state,
                reason: if self.control_lost
                    && r.reason == tactile_ipc::ServoReason::Disabled as u32
                {
                    tactile_ipc::ServoReason::ControlStalled as u32
                } else {
                    r.reason
                },
                latent: r.latent,
                target: [t.x, t.y, t.z],
                latent_error: answer.latent_error.unwrap_or(f64::NAN),
                pressure: r.pressure,
                twist: answer.twist,
                has_target: u8::from(target.is_some()),
                enabled: u8::from(self.machine.enabled()),
                electrode_fault: r.electrode_fault,
                _reserved: 0,
                failed_electrodes: r.failed_electrodes,
                cycles: r.cycles,
                deadline_misses: r.misses,
                rejected_samples: r.rejected,
                state_changes: r.state_changes,
                compute_ns: answer.compute_ns,
                latency_ns: latency,
                model_hash: self.machine.model_hash(),
            };
            self.status_seq += 1;
            let _ = self.ports.status.send_copy(status);
        }
        if r.cycles.is_multiple_of(128) {
            // New subscribers (a restarted driver, a client) are connected here.
            let _ = self.ports.twist.update_connections();
            let _ = self.ports.status.update_connections();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whether the listener's descriptor has a datagram (a notification sent through the
    /// socket), without waiting.
    fn readable(wake: &StreamWake) -> bool {
        use iceoryx2::prelude::FileDescriptorBased;
        // SAFETY: the descriptor belongs to the listener, which outlives this call.
        let fd = unsafe { wake.listener().file_descriptor().native_handle() };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, no timeout.
        unsafe { libc::poll(&mut pfd, 1, 0) == 1 }
    }

    /// Take the datagrams off the listener's socket behind iceoryx2's back (its pending state
    /// stays as it was): what is sent from here on can be seen.
    fn empty_socket(wake: &StreamWake) {
        use iceoryx2::prelude::FileDescriptorBased;
        // SAFETY: as above; the buffer is valid for its length.
        let fd = unsafe { wake.listener().file_descriptor().native_handle() };
        let mut buf = [0u8; 64];
        while unsafe { libc::recv(fd, buf.as_mut_ptr().cast(), buf.len(), libc::MSG_DONTWAIT) } > 0
        {
        }
    }

    /// What the hold relies on in iceoryx2, checked so that an upgrade that changes it fails
    /// here: while the loop's own notification is pending the driver's notify sends nothing
    /// through the socket (the system call saved), and once the loop has taken the pending
    /// notification (as every wait that blocks does first) the driver's notify wakes it again.
    #[test]
    fn a_held_notification_saves_the_drivers_send_and_never_hides_the_next_one() {
        use tactile_ipc::services::{self, Access::OpenOrCreate};
        let names = ServiceNames::unique("test-daemon/hold").expect("prefix");
        let node = services::node().expect("node");
        let event = services::tactile_wake(&node, &names, OpenOrCreate).expect("event");
        let wake = StreamWake::open(&event).expect("wake");
        let driver = services::notifier_of(&event).expect("the driver's notifier");
        // A third notifier is refused: the driver and the loop hold the two.
        assert!(services::notifier_of(&event).is_err());

        // Not held: the driver's notify goes through the socket.
        driver.notify().expect("notify");
        assert!(readable(&wake));
        wake.listener().try_wait(|_| {}).expect("take");
        assert!(!readable(&wake));

        for _ in 0..3 {
            // Held: the loop's own datagram is there; with it taken off the socket (iceoryx2
            // still counts the notification pending), the driver's notify sends nothing.
            wake.hold();
            assert!(readable(&wake), "the hold sent no notification");
            empty_socket(&wake);
            driver.notify().expect("notify");
            assert!(
                !readable(&wake),
                "the driver's notify went through the socket while one was pending"
            );
            // The loop takes the pending notification before it blocks: the next notify wakes.
            wake.listener().try_wait(|_| {}).expect("take");
            driver.notify().expect("notify");
            assert!(
                readable(&wake),
                "a notify after the hold was taken was lost"
            );
            wake.listener().try_wait(|_| {}).expect("take");
            assert!(!readable(&wake));
        }
    }

    #[test]
    fn the_schedule_learns_the_timers_lateness_quickly_and_forgets_it_slowly() {
        let mut s = Schedule::new(WaitMode::Hybrid, 10_000_000, 150_000);
        assert_eq!(s.timer_late_ns(), 0);
        // A timer 100 µs late every time: the allowance comes to within a microsecond of it.
        for _ in 0..200 {
            s.saw_late(100_000);
        }
        assert!(
            (99_000..=100_000).contains(&s.timer_late_ns()),
            "{}",
            s.timer_late_ns()
        );
        // One wake-up 900 µs late raises it by an eighth of the excess at once ...
        s.saw_late(900_000);
        assert_eq!(s.timer_late_ns() / 1000, 199, "{}", s.timer_late_ns());
        // ... and one on time lowers it by only a 64th of the difference.
        let before = s.timer_late_ns();
        s.saw_late(0);
        assert_eq!(s.timer_late_ns(), before - before / 64);
        // Nine late in ten keep it near the late value (a high quantile, not the mean).
        for k in 0..2000 {
            s.saw_late(if k % 10 == 0 { 0 } else { 300_000 });
        }
        assert!(s.timer_late_ns() > 250_000, "{}", s.timer_late_ns());
        // Never more than an eighth of the period, however late the timer.
        for _ in 0..100 {
            s.saw_late(50_000_000);
        }
        assert_eq!(s.timer_late_ns(), 1_250_000);
    }
}
