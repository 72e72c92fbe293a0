//! `tactile-sim run`: the simulated hardware live over iceoryx2, as a real driver would serve it.
//!
//! Streams: tactile samples (with the event that wakes the daemon) at the tactile rate, robot
//! state at the robot rate, ground truth with every sample; twist commands are taken from the
//! twist service; the control service resets, places the finger, runs a demonstration and reports
//! status. Two clocks:
//!
//! - **real time**: robot ticks on an absolute-deadline clock (`clock_nanosleep`, no drift); the
//!   wake-up error of each tactile tick is the jitter, kept in an HDR histogram and reported in
//!   every control response and at exit; a tick that starts more than one period late is an
//!   overrun. Time stamps are `CLOCK_MONOTONIC`.
//! - **lockstep**: after each sample the simulator waits for the command that answers it (its
//!   `sample_seq`) or for the configured timeout, then advances one tactile period at once. Time
//!   stamps are simulated time, so a run is a pure function of the commands it receives. A
//!   client may also meter the clock ([`SimControlKind::Advance`]: so many samples, then hold),
//!   so that its own requests land on known samples whatever the machine's load.
//!
//! The watchdog: a command older than `watchdog_periods` tactile periods (the daemon commands once
//! per sample) is stale, and the arm gets zero velocity; each fall into staleness is a trip.
//! As a real arm's driver would, the simulator enforces its own limits on what it is commanded,
//! whoever commands it (`[arm]`): a command with a non-finite value or a non-zero reserved
//! field, faster than `arm.max_linear_speed` / `arm.max_angular_speed`, or not after the last
//! one taken (sequence and time stamp: a repeat) is refused and counted, and the last good
//! command stays in force until it goes stale; a command that changes the velocity faster than
//! `arm.max_linear_accel` / `arm.max_angular_accel` allow is ramped to. A stop is never
//! ramped.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use hdrhistogram::Histogram;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use tactile_config::{SimConfig, SimMode};
use tactile_ipc::clock::{monotonic_ns, precise_timers, sleep_until_ns};
use tactile_ipc::services::Publisher as Pub;
use tactile_ipc::services::Subscriber as Sub;
use tactile_ipc::{
    ControlStatus, FixedText, GroundTruth, RobotState, ServiceNames, SimControlKind,
    SimControlRequest, SimControlResponse, TactileSample, TwistCommand,
};

use crate::arm::Twist;
use crate::demo::{DemoId, Script};
use crate::world::{SimError, World, pose_from_wire};

/// What the simulated driver lets a command do (`[arm]` of the configuration).
#[derive(Debug, Clone, Copy, PartialEq)]
struct CommandLimits {
    linear_speed: f64,
    angular_speed: f64,
    /// Largest velocity change per robot tick (m/s, rad/s).
    linear_step: f64,
    angular_step: f64,
}

/// `to` reached from `from` by a change of at most `max` in norm.
fn ramp(
    from: &nalgebra::Vector3<f64>,
    to: &nalgebra::Vector3<f64>,
    max: f64,
) -> nalgebra::Vector3<f64> {
    let d = to - from;
    let n = d.norm();
    if n <= max { *to } else { from + d * (max / n) }
}

/// When to stop.
#[derive(Debug, Clone, Copy, Default)]
pub struct Limits {
    /// Stop after this many tactile samples.
    pub max_samples: Option<u64>,
    /// Stop after this much simulated time (s).
    pub max_seconds: Option<f64>,
}

/// Demonstrations to run from the start, one after another, as a person moving the arm by hand
/// would (`tactile-sim run --demo`): twist commands are ignored while they run, and the
/// simulator goes on serving when they are done.
#[derive(Debug, Clone, Default)]
pub struct DemoPlan {
    /// Indices into the demonstration set, in order.
    pub indices: Vec<u32>,
    /// Contact time per demonstration relative to the paper's (as `tactile-sim demos --scale`).
    pub scale: f64,
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Report {
    /// Robot ticks.
    pub ticks: u64,
    /// Tactile samples published.
    pub samples: u64,
    /// Commands applied.
    pub commands: u64,
    /// Commands refused (non-finite, too fast, reserved field set, or a repeat).
    pub refused_commands: u64,
    /// Robot ticks in which the commanded velocity was ramped to (the acceleration limit).
    pub ramped_ticks: u64,
    /// Falls into staleness of the command stream.
    pub watchdog_trips: u64,
    /// Real time: ticks that started more than a period late.
    pub overruns: u64,
    /// Lockstep: samples after which no answering command came within the timeout.
    pub lockstep_timeouts: u64,
    /// Tactile-period jitter p50, p99, max (ns), real time only.
    pub jitter_ns: [u64; 3],
    /// Control requests served.
    pub control_requests: u64,
}

/// Why `run` could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The world refused the configuration.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// A service or port could not be opened (the error names which).
    #[error(transparent)]
    Open(#[from] tactile_ipc::IpcError),
    /// iceoryx2 failed to send or receive on a port the simulator holds.
    #[error("iceoryx2: {what}: {why}")]
    Transport {
        /// What was sent or received.
        what: &'static str,
        /// iceoryx2's reason.
        why: String,
    },
    /// The configured service prefix is not one.
    #[error(transparent)]
    Prefix(#[from] tactile_ipc::PrefixError),
    /// The jitter histogram could not be made.
    #[error("the jitter histogram: {0}")]
    Histogram(#[from] hdrhistogram::CreationError),
    /// The demonstration plan names what is not there.
    #[error("{0}")]
    Plan(String),
}

impl ServeError {
    fn transport(what: &'static str, e: impl std::fmt::Debug) -> Self {
        ServeError::Transport {
            what,
            why: format!("{e:?}"),
        }
    }
}

struct Ports {
    _node: Node<ipc::Service>,
    tactile: Pub<TactileSample>,
    tactile_wake: iceoryx2::port::notifier::Notifier<ipc::Service>,
    robot: Pub<RobotState>,
    truth: Pub<GroundTruth>,
    twist: Sub<TwistCommand>,
    twist_wake: iceoryx2::port::listener::Listener<ipc::Service>,
    control:
        iceoryx2::port::server::Server<ipc::Service, SimControlRequest, (), SimControlResponse, ()>,
}

impl Ports {
    fn open(names: &ServiceNames) -> Result<Self, ServeError> {
        use tactile_ipc::services::{self, Access::OpenOrCreate, Event, SimControl};
        let node = services::node()?;
        let tactile = services::publisher(&node, names, OpenOrCreate)?;
        let tactile_wake = services::notifier(&node, names, Event::TactileWake, OpenOrCreate)?;
        let robot = services::publisher(&node, names, OpenOrCreate)?;
        let truth = services::publisher(&node, names, OpenOrCreate)?;
        let twist = services::subscriber(&node, names, OpenOrCreate)?;
        let twist_wake = services::listener(&node, names, Event::TwistWake, OpenOrCreate)?;
        let control = services::server::<SimControl>(&node, names, OpenOrCreate)?;
        Ok(Self {
            _node: node,
            tactile,
            tactile_wake,
            robot,
            truth,
            twist,
            twist_wake,
            control,
        })
    }
}

/// The simulator's live state around the world.
struct Live {
    world: World,
    lockstep: bool,
    seed: u64,
    cmd: Twist,
    /// The last command taken (sequence number and time stamp), to refuse repeats.
    cmd_id: Option<(u64, u64)>,
    /// The velocity the arm was last commanded (the command ramped to within the limits).
    applied: Twist,
    limits: CommandLimits,
    /// Time of the last good command (ns, on the run's clock); `None`: never.
    cmd_time: Option<u64>,
    stale: bool,
    stale_after_ns: u64,
    last_sample_seq: Option<u64>,
    demo: Option<(Script, f64)>,
    /// Demonstrations still to run after the current one, and their scale.
    queue: std::collections::VecDeque<u32>,
    queue_scale: f64,
    /// Lockstep: samples still granted by [`SimControlKind::Advance`] before holding; `None`:
    /// free running.
    grant: Option<u64>,
    jitter: Histogram<u64>,
    report: Report,
}

impl Live {
    fn status(&self, resp: &mut SimControlResponse, now: u64) {
        let (p50, p99, max) = if self.jitter.is_empty() {
            (0, 0, 0)
        } else {
            (
                self.jitter.value_at_quantile(0.5),
                self.jitter.value_at_quantile(0.99),
                self.jitter.max(),
            )
        };
        resp.truth = self
            .world
            .truth(self.world.tactile_samples().saturating_sub(1), now);
        resp.robot = self.world.peek_robot_state(now);
        resp.sim_time_ns = self.world.time_ns();
        resp.tactile_samples = self.world.tactile_samples();
        resp.watchdog_trips = self.report.watchdog_trips;
        resp.limit_hits = self.world.arm().limit_hits;
        resp.jitter_ns = [p50, p99, max];
        resp.overruns = self.report.overruns;
        resp.demo_running = u32::from(self.demo.is_some()) + self.queue.len() as u32;
        resp.lockstep = u32::from(self.lockstep);
    }

    #[allow(
        clippy::too_many_lines,
        reason = "one arm per simulator request kind, in the order of ipc::SimControlKind."
    )]
    fn handle(&mut self, req: &SimControlRequest, now: u64) -> SimControlResponse {
        self.report.control_requests += 1;
        let mut resp = SimControlResponse {
            request_id: req.request_id,
            kind: req.kind,
            status: ControlStatus::Ok as u32,
            message: FixedText::empty(),
            truth: self.world.truth(0, now),
            robot: RobotState {
                seq: 0,
                timestamp_ns: now,
                joint_positions: [0.0; 7],
                ee_position: [0.0; 3],
                ee_rotation: [0.0; 9],
                joint_velocities: [0.0; 7],
                ee_twist: [0.0; 6],
            },
            sim_time_ns: 0,
            tactile_samples: 0,
            watchdog_trips: 0,
            limit_hits: 0,
            jitter_ns: [0; 3],
            overruns: 0,
            demo_running: 0,
            lockstep: 0,
        };
        let outcome: Result<String, (ControlStatus, String)> = match SimControlKind::from_repr(
            req.kind,
        ) {
            None => Err((
                ControlStatus::Refused,
                format!(
                    "unknown request kind {}; see ipc/README.md for SimControlKind",
                    req.kind
                ),
            )),
            Some(SimControlKind::Reset) => {
                self.demo = None;
                self.world.reset();
                self.forget_command();
                Ok("reset to the initial joints".into())
            }
            Some(SimControlKind::PlacePose) => pose_from_wire(&req.position, &req.rotation)
                .and_then(|goal| self.world.place_pose(&goal))
                .map(|()| {
                    self.demo = None;
                    self.forget_command();
                    "finger placed at the pose".into()
                })
                .map_err(|e| (ControlStatus::Refused, e.to_string())),
            Some(SimControlKind::PlaceContact) => {
                let [u, v] = req.skin_location;
                self.world
                    .place_contact(u, v, req.force)
                    .map(|()| {
                        self.demo = None;
                        self.forget_command();
                        format!(
                            "finger in contact at (u, v) = ({u}, {v}) with {} N",
                            req.force
                        )
                    })
                    .map_err(|e| (ControlStatus::Refused, e.to_string()))
            }
            Some(SimControlKind::RunDemo) => match DemoId::nth(req.demo) {
                None => Err((
                    ControlStatus::Refused,
                    format!(
                        "there is no demonstration {}; the set has 49, numbered from 0",
                        req.demo
                    ),
                )),
                Some(id) => match Script::new(&mut self.world, id, 1.0, self.seed) {
                    Ok(script) => {
                        let d = script.duration();
                        self.demo = Some((script, 0.0));
                        Ok(format!(
                            "demonstration {} ({} sub-part {} repetition {}) running for {d:.1} s; \
                             twist commands are ignored until it ends",
                            id.index,
                            id.motion.as_str(),
                            id.sub_part,
                            id.repetition
                        ))
                    }
                    Err(e) => Err((ControlStatus::Error, e.to_string())),
                },
            },
            Some(SimControlKind::StopDemo) => {
                let was = self.demo.take().is_some();
                Ok(if was {
                    "demonstration stopped"
                } else {
                    "no demonstration was running"
                }
                .into())
            }
            Some(SimControlKind::Status) => Ok("status".into()),
            Some(SimControlKind::Advance) if !self.lockstep => Err((
                ControlStatus::Refused,
                "advance is for lockstep runs (sim.mode = \"lockstep\"); in real time the clock \
                 runs by itself"
                    .into(),
            )),
            Some(SimControlKind::Advance) => {
                let n = u64::from(req.demo);
                self.grant = Some(self.grant.unwrap_or(0) + n);
                Ok(format!("{n} more samples, then hold"))
            }
        };
        match outcome {
            Ok(msg) => resp.message = FixedText::truncated(&msg),
            Err((status, msg)) => {
                resp.status = status as u32;
                resp.message = FixedText::truncated(&msg);
            }
        }
        self.status(&mut resp, now);
        resp
    }

    fn forget_command(&mut self) {
        self.cmd = Twist::zeros();
        self.applied = Twist::zeros();
        self.cmd_time = None;
        self.stale = true;
    }

    fn take_command(&mut self, c: &TwistCommand, now: u64) -> bool {
        let t = Twist::from_column_slice(&c.twist);
        let repeat = self
            .cmd_id
            .is_some_and(|(seq, ts)| c.seq <= seq && c.timestamp_ns <= ts);
        let ok = c._reserved == 0
            && !repeat
            && t.iter().all(|v| v.is_finite())
            && t.fixed_rows::<3>(0).norm() <= self.limits.linear_speed
            && t.fixed_rows::<3>(3).norm() <= self.limits.angular_speed;
        if ok {
            self.cmd = t;
            self.cmd_id = Some((c.seq, c.timestamp_ns));
            self.cmd_time = Some(now);
            self.stale = false;
            self.report.commands += 1;
        } else {
            self.report.refused_commands += 1;
        }
        ok
    }

    /// The twist for this tick: the demonstrator's, or the fresh command, or zero.
    fn twist_now(&mut self, now: u64) -> Twist {
        let dt = self.world.robot_dt();
        if self.demo.is_none()
            && let Some(index) = self.queue.pop_front()
        {
            self.start_queued(index);
        }
        if let Some((script, t)) = &mut self.demo {
            match script.twist(&self.world, *t, dt) {
                Ok(Some(xi)) => {
                    *t += dt;
                    self.applied = Twist::zeros();
                    return xi;
                }
                Ok(None) | Err(_) => {
                    self.demo = None;
                    return Twist::zeros();
                }
            }
        }
        let fresh = self
            .cmd_time
            .is_some_and(|t| now.saturating_sub(t) <= self.stale_after_ns);
        if fresh {
            let cmd = self.cmd;
            self.applied = self.follow(&cmd);
            self.applied
        } else {
            if !self.stale && self.cmd_time.is_some() {
                self.report.watchdog_trips += 1;
            }
            self.stale = true;
            self.applied = Twist::zeros();
            self.applied
        }
    }

    /// Start demonstration `index` of the plan (checked by [`run`]); one that cannot start
    /// from where the arm is is logged and skipped.
    fn start_queued(&mut self, index: u32) {
        let Some(id) = DemoId::nth(index) else {
            return;
        };
        match Script::new(&mut self.world, id, self.queue_scale, self.seed) {
            Ok(script) => {
                tracing::info!(
                    demo = index,
                    seconds = script.duration(),
                    left = self.queue.len(),
                    "demonstration started"
                );
                self.demo = Some((script, 0.0));
            }
            Err(e) => tracing::warn!(demo = index, error = %e, "demonstration skipped"),
        }
        if self.queue.is_empty() {
            tracing::info!("last planned demonstration; serving on when it ends");
        }
    }

    /// The velocity this tick for command `cmd`: `cmd` itself, or ramped to from the last tick's
    /// within the acceleration limits; a stop at once.
    fn follow(&mut self, cmd: &Twist) -> Twist {
        if cmd.iter().all(|v| *v == 0.0) {
            return Twist::zeros();
        }
        let (l0, a0) = (
            self.applied.fixed_rows::<3>(0),
            self.applied.fixed_rows::<3>(3),
        );
        let (l1, a1) = (cmd.fixed_rows::<3>(0), cmd.fixed_rows::<3>(3));
        let l = ramp(&l0.into(), &l1.into(), self.limits.linear_step);
        let a = ramp(&a0.into(), &a1.into(), self.limits.angular_step);
        if l != l1 || a != a1 {
            self.report.ramped_ticks += 1;
        }
        let mut out = Twist::zeros();
        out.fixed_rows_mut::<3>(0).copy_from(&l);
        out.fixed_rows_mut::<3>(3).copy_from(&a);
        out
    }

    fn new(cfg: &SimConfig, world: World) -> Result<Self, ServeError> {
        let tactile_period_ns = 1_000_000_000 / u64::from(cfg.sim.tactile_rate_hz);
        let dt = 1.0 / f64::from(cfg.sim.robot_rate_hz);
        Ok(Self {
            world,
            lockstep: cfg.sim.mode == SimMode::Lockstep,
            seed: cfg.sim.seed,
            cmd: Twist::zeros(),
            cmd_id: None,
            applied: Twist::zeros(),
            limits: CommandLimits {
                linear_speed: cfg.arm.max_linear_speed,
                angular_speed: cfg.arm.max_angular_speed,
                linear_step: cfg.arm.max_linear_accel * dt,
                angular_step: cfg.arm.max_angular_accel * dt,
            },
            cmd_time: None,
            stale: true,
            stale_after_ns: tactile_period_ns * u64::from(cfg.sim.watchdog_periods),
            last_sample_seq: None,
            demo: None,
            queue: std::collections::VecDeque::new(),
            queue_scale: 1.0,
            grant: (cfg.sim.mode == SimMode::Lockstep && cfg.sim.start_held).then_some(0),
            jitter: Histogram::new_with_bounds(1, 10_000_000_000, 3)?,
            report: Report::default(),
        })
    }

    /// In real time, sleep until tick `k` is due (`start` + its time) and count how late the
    /// wake-up was; in lockstep, the simulated time at once.
    fn wait_for_tick(&mut self, start: u64, k: u64, robot_period_ns: u64) -> u64 {
        if self.lockstep {
            return self.world.time_ns();
        }
        let deadline = start + self.world.time_of_tick(k);
        sleep_until_ns(deadline);
        let woke = monotonic_ns();
        let late = woke.saturating_sub(deadline);
        if self.world.is_sample_tick() {
            let _ = self.jitter.record(late.max(1));
        }
        if late > robot_period_ns {
            self.report.overruns += 1;
        }
        woke
    }
}

impl Limits {
    /// Whether the run has served what it was asked for.
    fn reached(&self, world: &World) -> bool {
        let samples = self
            .max_samples
            .is_some_and(|n| world.tactile_samples() >= n && world.is_sample_tick());
        let seconds = self
            .max_seconds
            .is_some_and(|s| world.time_ns() as f64 * 1e-9 >= s);
        samples || seconds
    }
}

/// The tick's tactile sample and its ground truth, published; in lockstep, the daemon's
/// answer to it awaited. False when a hold ended the run.
fn serve_sample(
    ports: &Ports,
    live: &mut Live,
    now: u64,
    timeout_ns: u64,
    stop: &Arc<AtomicBool>,
) -> Result<bool, ServeError> {
    if !hold(ports, live, now, stop)? {
        return Ok(false);
    }
    let (sample, truth) = live.world.sample(now);
    live.last_sample_seq = Some(sample.seq);
    ports
        .tactile
        .send_copy(sample)
        .map_err(|e| ServeError::transport("send sample", e))?;
    let _ = ports.tactile_wake.notify();
    ports
        .truth
        .send_copy(truth)
        .map_err(|e| ServeError::transport("send truth", e))?;
    live.report.samples += 1;
    if live.lockstep {
        wait_for_answer(ports, live, sample.seq, now, timeout_ns, stop)?;
    }
    Ok(true)
}

/// Serve the simulator until `stop` is set or a limit is reached.
pub fn run(
    cfg: &SimConfig,
    stop: &Arc<AtomicBool>,
    limits: Limits,
    plan: &DemoPlan,
) -> Result<Report, ServeError> {
    if let Some(bad) = plan.indices.iter().find(|i| DemoId::nth(**i).is_none()) {
        return Err(ServeError::Plan(format!(
            "--demo {bad}: there is no such demonstration; the set has 49, numbered 0 to 48"
        )));
    }
    let scale_ok = plan.scale.is_finite() && plan.scale > 0.0;
    if !plan.indices.is_empty() && !scale_ok {
        return Err(ServeError::Plan(format!(
            "--scale {}: give a positive number (1 = the paper's contact time)",
            plan.scale
        )));
    }
    let names = ServiceNames::new(&cfg.ipc.prefix)?;
    tactile_ipc::clean_dead_nodes();
    let ports = Ports::open(&names)?;
    let mut live = Live::new(cfg, World::new(cfg)?)?;
    live.queue = plan.indices.iter().copied().collect();
    live.queue_scale = plan.scale;
    if !live.lockstep && !precise_timers() {
        tracing::warn!("cannot reduce the timer slack (prctl); tactile jitter will be higher");
    }
    let start = monotonic_ns();
    let robot_period_ns = 1_000_000_000 / u64::from(cfg.sim.robot_rate_hz);
    let timeout_ns = u64::from(cfg.sim.lockstep_timeout_ms) * 1_000_000;
    tracing::info!(prefix = %cfg.ipc.prefix, mode = ?cfg.sim.mode, "tactile-sim serving");
    while !stop.load(Ordering::Relaxed) {
        let k = live.world.tick();
        if limits.reached(&live.world) {
            break;
        }
        let now = live.wait_for_tick(start, k, robot_period_ns);
        // Commands and control requests that arrived since the last tick. A metered lockstep
        // run serves its control requests only while it holds (`hold`), at a known sample:
        // served between ticks, a request would land on whichever tick the machine's
        // scheduling gave it.
        let metered = live.lockstep && live.grant.is_some();
        drain(&ports, &mut live, now, !metered)?;
        if live.world.is_sample_tick() && !serve_sample(&ports, &mut live, now, timeout_ns, stop)? {
            break;
        }
        let xi = live.twist_now(now);
        live.world.step(&xi);
        let state = live.world.robot_state(if live.lockstep {
            live.world.time_ns()
        } else {
            monotonic_ns()
        });
        ports
            .robot
            .send_copy(state)
            .map_err(|e| ServeError::transport("send state", e))?;
        live.report.ticks += 1;
        if k.is_multiple_of(300) {
            // Late subscribers (a daemon started after us) are connected here, off the hot path.
            let _ = ports.tactile.update_connections();
            let _ = ports.robot.update_connections();
            let _ = ports.truth.update_connections();
        }
    }
    if !live.jitter.is_empty() {
        live.report.jitter_ns = [
            live.jitter.value_at_quantile(0.5),
            live.jitter.value_at_quantile(0.99),
            live.jitter.max(),
        ];
    }
    Ok(live.report)
}

/// Take the commands that arrived, and serve the control requests when `control`.
fn drain(ports: &Ports, live: &mut Live, now: u64, control: bool) -> Result<(), ServeError> {
    while let Some(c) = ports
        .twist
        .receive()
        .map_err(|e| ServeError::transport("receive twist", e))?
    {
        live.take_command(&c, now);
    }
    while control && answer_request(ports, live, now)? {}
    Ok(())
}

/// Answer one control request if one is there; whether one was.
fn answer_request(ports: &Ports, live: &mut Live, now: u64) -> Result<bool, ServeError> {
    let Some(active) = ports
        .control
        .receive()
        .map_err(|e| ServeError::transport("receive control", e))?
    else {
        return Ok(false);
    };
    let resp = live.handle(&active, now);
    // A client that left before its answer is not our failure.
    let _ = active.send_copy(resp);
    Ok(true)
}

/// Lockstep with a grant ([`SimControlKind::Advance`]): wait, serving control requests, until a
/// sample may be published, and take it from the grant. False when stopped while holding.
fn hold(
    ports: &Ports,
    live: &mut Live,
    now: u64,
    stop: &Arc<AtomicBool>,
) -> Result<bool, ServeError> {
    for i in 0u64.. {
        match live.grant {
            None => return Ok(true),
            Some(n) if n > 0 => {
                live.grant = Some(n - 1);
                return Ok(true);
            }
            Some(_) => {}
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        if i.is_multiple_of(10) {
            // Peers that came while holding (a daemon starting) get the next samples.
            let _ = ports.tactile.update_connections();
            let _ = ports.robot.update_connections();
            let _ = ports.truth.update_connections();
        }
        drain(ports, live, now, true)?;
        std::thread::sleep(Duration::from_micros(200));
    }
    Ok(true)
}

/// Lockstep: wait until the command answering `seq` arrives, or the timeout (wall clock; 0: no
/// timeout, wait as long as it takes).
fn wait_for_answer(
    ports: &Ports,
    live: &mut Live,
    seq: u64,
    now: u64,
    timeout_ns: u64,
    stop: &Arc<AtomicBool>,
) -> Result<(), ServeError> {
    let give_up = if timeout_ns == 0 {
        u64::MAX
    } else {
        monotonic_ns() + timeout_ns
    };
    loop {
        while let Some(c) = ports
            .twist
            .receive()
            .map_err(|e| ServeError::transport("receive twist", e))?
        {
            let answers = c.sample_seq == seq;
            live.take_command(&c, now);
            if answers {
                return Ok(());
            }
        }
        // Metered: requests wait for the hold (see `run`).
        while live.grant.is_none() && answer_request(ports, live, now)? {}
        // During a demonstration nobody commands: do not wait.
        if live.demo.is_some() {
            return Ok(());
        }
        let left = give_up.saturating_sub(monotonic_ns());
        if left == 0 || stop.load(Ordering::Relaxed) {
            if timeout_ns == 0 {
                return Ok(());
            }
            live.report.lockstep_timeouts += 1;
            return Ok(());
        }
        let _ = ports
            .twist_wake
            .timed_wait(|_| {}, Duration::from_nanos(left.min(1_000_000)));
    }
}
