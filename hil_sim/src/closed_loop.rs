//! `tactile-sim eval`: the learned servo in closed loop, scored by the simulator's ground truth.
//!
//! Three kinds of process, as on a real robot: the simulator (`tactile-sim run`, lockstep or
//! real time), the daemon (`tactiled` with the model under test) and the client (`tactilectl`,
//! one process per request), all under a service prefix of their own. This process starts them,
//! places the finger through the simulator's control service, asks the daemon for targets through
//! `tactilectl`, and reads the simulator's ground truth to score each trial.
//!
//! A trial: put the finger on a random contact location (inside what the demonstrations cover),
//! let the 1 Hz filter settle, capture that reading as the target, put the finger on a start
//! location in contact elsewhere (the same roll angle and another place along the finger for a
//! translation trial, the same place along the finger and another roll angle for a rotation
//! trial), enable the servo and run for the timeout. Scores: the distance between the true
//! contact point and the target's (in the finger frame, mm: the chord, which is within 2 % of the
//! geodesic on the skin for the distances that matter here), the final force error, the time
//! after which the error stayed within the tolerance, and success (within the tolerance at the
//! timeout, having converged before it).
//!
//! The children are stopped (SIGTERM, then SIGKILL after two seconds) and the temporary
//! directory removed when this process ends, also on Ctrl-C, which abandons the trial under way
//! and prints the trials finished.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use iceoryx2::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tactile_config::{SimConfig, SimMode};
use tactile_ipc::{
    ControlStatus, GroundTruth, ServiceNames, ServoStatus, SimControlKind, SimControlRequest,
    SimControlResponse,
};

use crate::eval_plot::{Plotter, TrialTrace};
use crate::supervise::{ChildGuard, sibling};
use crate::world::World;

/// Samples (at 100 Hz) given to the 1 Hz filter after each placement.
const SETTLE_SAMPLES: u64 = 300;

/// What to evaluate and how.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Trials; even ones are rotation trials, odd ones translation trials.
    pub trials: u32,
    /// Seed of the trials' locations and forces.
    pub seed: u64,
    /// The model file the daemon runs.
    pub model: PathBuf,
    /// Inverse dynamics instead of the model's own (`NJ`, `LL`, `NG`).
    pub inverse_dynamics: Option<String>,
    /// Servo time per trial (s of simulated time).
    pub timeout_s: f64,
    /// Success tolerance on the contact point (mm).
    pub tolerance_mm: f64,
    /// Success tolerance on the finger's orientation (rad), for the targets whose contact point
    /// equals the start's (the pad's yaw targets).
    pub tolerance_rad: f64,
    /// The simulator's configuration (geometry, seed, clock); its prefix is replaced.
    pub sim: SimConfig,
    /// Extra `[servo]` settings of the daemon, `key = value` in TOML (e.g. `pressure_weight = 1`).
    pub servo: Vec<String>,
    /// Write every servo cycle of every trial (daemon status and ground truth) to this file as
    /// JSON lines.
    pub trace: Option<PathBuf>,
    /// Turn the daemon's flight recorder on (continuous) into this directory.
    pub record: Option<PathBuf>,
    /// Draw a figure per trial and a summary into this directory ([`crate::eval_plot`]).
    pub plot: Option<PathBuf>,
    /// Run the daemon with SCHED_FIFO and locked memory (its defaults) instead of without.
    pub fifo: bool,
    /// Run the geometry-aware servo (`tactile-sim oracle`, ground truth) instead of tactiled:
    /// the upper bound. `model`, `inverse_dynamics` and `servo` are then unused.
    pub geometry_aware: bool,
    /// Start nothing: evaluate the simulator and servo already running under the prefix of
    /// `sim` (a live system whose daemon got its model from `tactile-train publish`). The
    /// daemon's settings are its own; `model`, `inverse_dynamics`, `servo`, `record` and
    /// `fifo` are then unused.
    pub attach: bool,
    /// The demonstrations of the skin under test ([`crate::skin::Skin::ranges`]): the
    /// trials' targets and starts lie inside them.
    pub ranges: crate::demo::Ranges,
    /// The skin is flat ([`crate::skin::Skin::is_planar`]): its rotation targets are yaws.
    pub planar: bool,
    /// Name each trial's target by its true place and pressure (`tactilectl target at U V
    /// --pressure P`, the model's place map) instead of touching it and capturing the reading.
    pub by_place: bool,
}

/// One trial's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    /// Trial number.
    pub index: u32,
    /// `rotation` or `translation`.
    pub motion: &'static str,
    /// Target skin location `(u, v)`.
    pub target: [f64; 2],
    /// Start skin location `(u, v)`.
    pub start: [f64; 2],
    /// Pressing force of both placements (N).
    pub force_n: f64,
    /// By place: the target's true pressure, the noise-free one at that place and force
    /// (counts); `None` when the target was captured.
    pub target_pressure: Option<f64>,
    /// Targets drawn again before this one was taken (capture: below the contact threshold;
    /// by place: refused by the daemon as not demonstrated).
    pub targets_refused: u32,
    /// Contact error when the servo was enabled (mm).
    pub start_error_mm: f64,
    /// Contact error at the timeout (mm).
    pub final_error_mm: f64,
    /// Smallest contact error seen (mm).
    pub best_error_mm: f64,
    /// Force at the timeout minus the target's (N).
    pub force_error_n: f64,
    /// Angle between the finger's orientation at the target and at the timeout (rad). It
    /// decides success only where the contact point cannot (the pad's yaw targets): elsewhere a
    /// target may be felt again in another pose.
    pub orientation_error_rad: f64,
    /// Simulated time after which the error stayed within the tolerance (s); none if it did
    /// not end within it.
    pub converged_s: Option<f64>,
    /// Within the tolerance at the timeout.
    pub success: bool,
    /// The finger lost contact with the handle at some point.
    pub lost_contact: bool,
    /// Deadline misses the daemon counted during the trial (in real time, a loaded machine; in
    /// lockstep none, since the daemon counts its deadline in the simulator's time).
    pub deadline_misses: u64,
}

/// Per motion type: trials, successes and medians.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// `rotation`, `translation` or `all`.
    pub motion: &'static str,
    /// Trials.
    pub trials: usize,
    /// Successful trials.
    pub successes: usize,
    /// Median start error (mm).
    pub median_start_error_mm: f64,
    /// Median final error (mm); trials that lost contact count as the largest (NaN when they are
    /// more than half).
    pub median_final_error_mm: f64,
    /// Median time to converge of the successful trials (s).
    pub median_converged_s: Option<f64>,
}

/// Summaries for rotation, translation and all trials.
pub fn summarize(trials: &[Trial]) -> Vec<Summary> {
    let median = |v: Vec<f64>| tactile_core::stats::median(v);
    ["rotation", "translation", "all"]
        .into_iter()
        .map(|motion| {
            let t: Vec<&Trial> = trials
                .iter()
                .filter(|t| motion == "all" || t.motion == motion)
                .collect();
            Summary {
                motion,
                trials: t.len(),
                successes: t.iter().filter(|t| t.success).count(),
                median_start_error_mm: median(t.iter().map(|t| t.start_error_mm).collect())
                    .unwrap_or(f64::NAN),
                median_final_error_mm: median(t.iter().map(|t| t.final_error_mm).collect())
                    .unwrap_or(f64::NAN),
                median_converged_s: median(
                    t.iter()
                        .filter(|t| t.success)
                        .filter_map(|t| t.converged_s)
                        .collect(),
                ),
            }
        })
        .collect()
}

/// The table `tactile-sim eval` prints.
pub fn table(trials: &[Trial], opts: &EvalOptions) -> String {
    let mut s = String::new();
    s.push_str(
        "trial motion       target (u mm, v rad)  start (u mm, v rad)   error start -> end (mm)  \
         converged  force err  angle err  result\n",
    );
    for t in trials {
        s.push_str(&format!(
            "{:>5} {:<12} ({:>6.1}, {:>5.2})        ({:>6.1}, {:>5.2})        {:>6.2} -> {:>6.2}         \
             {:>9}  {:>+7.2} N  {:>5.3} rad  {}\n",
            t.index,
            t.motion,
            t.target[0] * 1e3,
            t.target[1],
            t.start[0] * 1e3,
            t.start[1],
            t.start_error_mm,
            t.final_error_mm,
            t.converged_s
                .map_or_else(|| "-".to_owned(), |c| format!("{c:.2} s")),
            t.force_error_n,
            t.orientation_error_rad,
            match (t.success, t.lost_contact) {
                (true, _) => "ok",
                (false, true) => "FAILED (lost contact)",
                (false, false) => "FAILED",
            }
        ));
    }
    s.push_str(&format!(
        "\nsuccess = within {} mm at the timeout{}\n",
        opts.tolerance_mm,
        if opts.planar {
            format!(" (rotation targets: and within {} rad)", opts.tolerance_rad)
        } else {
            String::new()
        }
    ));
    let misses: u64 = trials.iter().map(|t| t.deadline_misses).sum();
    if misses > 0 {
        s.push_str(&format!(
            "the daemon missed {misses} sample deadlines during servoing (a loaded machine, in \
             real time)\n"
        ));
    }
    for m in summarize(trials) {
        if m.trials == 0 {
            continue;
        }
        s.push_str(&format!(
            "{:<12} {:>3}/{:<3} succeeded ({:>5.1} %), median error {:.2} mm -> {}, median time to \
             converge {}\n",
            m.motion,
            m.successes,
            m.trials,
            100.0 * m.successes as f64 / m.trials as f64,
            m.median_start_error_mm,
            // Trials that lost contact count as the largest errors.
            if m.median_final_error_mm.is_nan() {
                "no contact (most trials lost it)".to_owned()
            } else {
                format!("{:.2} mm", m.median_final_error_mm)
            },
            m.median_converged_s
                .map_or_else(|| "-".to_owned(), |c| format!("{c:.2} s"))
        ));
    }
    s
}

type TruthSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, GroundTruth, ()>;
type StatusSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, ServoStatus, ()>;
/// A client of the simulator's control service.
pub(crate) type SimClient =
    iceoryx2::port::client::Client<ipc::Service, SimControlRequest, (), SimControlResponse, ()>;

/// Send `req` to the simulator's control service and wait up to `timeout` for the answer,
/// whatever its status.
pub(crate) fn sim_request(
    client: &SimClient,
    req: SimControlRequest,
    timeout: Duration,
) -> anyhow::Result<SimControlResponse> {
    let send = || {
        client
            .send_copy(req)
            .map_err(|e| anyhow::anyhow!("sending the request: {e:?}"))
    };
    let deadline = Instant::now() + timeout;
    let mut pending = send()?;
    // A request sent before the simulator's server is attached reaches nobody and is never
    // answered (a simulator just started has created the service but not yet its server):
    // nothing was done, so sending again is safe.
    while pending.number_of_server_connections() == 0 {
        if Instant::now() > deadline {
            bail!(
                "no simulator serves its control service (no server attached within {timeout:?}); \
                 is it running with this prefix?"
            );
        }
        std::thread::sleep(Duration::from_millis(20));
        pending = send()?;
    }
    loop {
        if let Some(r) = pending
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving the answer: {e:?}"))?
        {
            return Ok(*r);
        }
        if Instant::now() > deadline {
            bail!(
                "no answer from the simulator within {timeout:?}; is it running with this prefix?"
            );
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The three processes and this process's ports.
struct Rig<'a> {
    names: ServiceNames,
    ctl: PathBuf,
    /// The processes this evaluation started (none when attached).
    sim: Option<ChildGuard>,
    daemon: Option<ChildGuard>,
    truth: TruthSub,
    /// The daemon's statuses, read while waiting for it to be ready and when tracing.
    status: StatusSub,
    /// The latest ground truths (up to 256), to pair with the statuses of their samples.
    truths: std::collections::VecDeque<GroundTruth>,
    /// The statuses received and not yet traced (up to 256).
    statuses: std::collections::VecDeque<ServoStatus>,
    sim_client: SimClient,
    last: Option<GroundTruth>,
    /// The simulator runs in lockstep, metered by [`Rig::advance`].
    lockstep: bool,
    /// The daemon's deadline misses, as its latest status read says.
    misses: u64,
    stop: &'a AtomicBool,
    _node: Node<ipc::Service>,
    _dir: tempfile::TempDir,
}

/// This process's ports of a rig.
struct Endpoints {
    names: ServiceNames,
    node: Node<ipc::Service>,
    truth: TruthSub,
    status: StatusSub,
    sim_client: SimClient,
}

/// Whether a child this evaluation started is still running ([`ChildGuard::check`]); nothing to
/// check when attached.
fn check(child: &mut Option<ChildGuard>) -> anyhow::Result<()> {
    child.as_mut().map_or(Ok(()), ChildGuard::check)
}

/// The servo under test: `tactiled` with the model, or the geometry-aware oracle.
fn start_servo(
    opts: &EvalOptions,
    sim_path: &Path,
    prefix: &str,
    dir: &Path,
) -> anyhow::Result<ChildGuard> {
    if opts.geometry_aware {
        let mut cmd = Command::new(std::env::current_exe().context("locating tactile-sim")?);
        cmd.arg("--config").arg(sim_path).arg("oracle");
        cmd.env("TACTILE_LOG", "warn");
        return ChildGuard::start("tactile-sim oracle", cmd);
    }
    let model = std::fs::canonicalize(&opts.model).with_context(|| {
        format!(
            "the model {} (the shipped one is models/default.safetensors)",
            opts.model.display()
        )
    })?;
    let daemon_toml = daemon_config(opts, prefix, &model)?;
    let daemon_path = dir.join("daemon.toml");
    std::fs::write(&daemon_path, daemon_toml)?;
    let mut cmd = Command::new(sibling("tactiled")?);
    cmd.arg("--config").arg(&daemon_path);
    ChildGuard::start("tactiled", cmd)
}

impl<'a> Rig<'a> {
    fn start(opts: &EvalOptions, stop: &'a AtomicBool) -> anyhow::Result<Self> {
        if opts.attach {
            return Self::attach(opts, stop);
        }
        let names = ServiceNames::unique("eval")?;
        let prefix = names.prefix().to_owned();
        let dir = tempfile::Builder::new()
            .prefix(&format!("tactile-{prefix}-"))
            .tempdir()
            .context("creating the evaluation's configuration directory")?;

        let mut sim_cfg = opts.sim.clone();
        sim_cfg.ipc.prefix = prefix.clone();
        if sim_cfg.sim.mode == SimMode::Lockstep {
            // The simulator waits for every answer however long the machine takes (no timeout
            // on its clock), so a loaded machine cannot change a run.
            sim_cfg.sim.lockstep_timeout_ms = 0;
            // Every sample is granted by this process (`Rig::advance`), from the first on.
            sim_cfg.sim.start_held = true;
        }
        let sim_path = dir.path().join("sim.toml");
        std::fs::write(&sim_path, tactile_config::to_toml(&sim_cfg))?;

        use tactile_ipc::services::{self, Access::OpenOrCreate};
        let node = services::node()?;
        let truth = services::ground_truth(&node, &names, OpenOrCreate)?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("ground truth subscriber: {e:?}"))?;
        // The largest buffer the status service gives: a trial's statuses between two reads.
        let status = services::servo_status(&node, &names, OpenOrCreate)?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("status subscriber: {e:?}"))?;

        let exe = std::env::current_exe().context("locating tactile-sim")?;
        let mut cmd = Command::new(&exe);
        cmd.arg("--config").arg(&sim_path).arg("run");
        cmd.env("TACTILE_LOG", "warn");
        let sim = ChildGuard::start("tactile-sim run", cmd)?;
        let mut daemon = start_servo(opts, &sim_path, &prefix, dir.path())?;

        // The servo under test is up once its twist publisher is (it opens its inputs first):
        // from then on it sees every sample, so a lockstep run starts the same every time.
        let twist = services::twist_command(&node, &names, OpenOrCreate)?;
        let deadline = Instant::now() + Duration::from_secs(20);
        wait_for(&mut daemon, deadline, "open its twist service", || {
            twist.dynamic_config().number_of_publishers() > 0
        })?;
        // And its control server (opened after the loop's ports), which `tactilectl` needs.
        wait_for(&mut daemon, deadline, "serve its control service", || {
            services::control(&node, &names, services::Access::Open)
                .is_ok_and(|s| s.dynamic_config().number_of_servers() > 0)
        })?;

        let sim_client = sim_client(&node, &names)?;
        let mut rig = Self::assemble(
            Endpoints {
                names,
                node,
                truth,
                status,
                sim_client,
            },
            (Some(sim), Some(daemon)),
            opts.sim.sim.mode == SimMode::Lockstep,
            stop,
            dir,
        )?;
        rig.calibrate()?;
        Ok(rig)
    }

    /// The rig from its parts, nothing read yet.
    fn assemble(
        e: Endpoints,
        (sim, daemon): (Option<ChildGuard>, Option<ChildGuard>),
        lockstep: bool,
        stop: &'a AtomicBool,
        dir: tempfile::TempDir,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            names: e.names,
            ctl: sibling("tactilectl")?,
            sim,
            daemon,
            truth: e.truth,
            status: e.status,
            truths: std::collections::VecDeque::new(),
            statuses: std::collections::VecDeque::new(),
            sim_client: e.sim_client,
            last: None,
            lockstep,
            misses: 0,
            stop,
            _node: e.node,
            _dir: dir,
        })
    }

    /// The rig of a running simulator and servo under `opts.sim`'s prefix: the finger back at
    /// the initial joints (off contact), the daemon calibrated there.
    fn attach(opts: &EvalOptions, stop: &'a AtomicBool) -> anyhow::Result<Self> {
        let names = ServiceNames::new(&opts.sim.ipc.prefix)?;
        use tactile_ipc::services::{self, Access::OpenOrCreate};
        let node = services::node()?;
        let truth = services::ground_truth(&node, &names, OpenOrCreate)?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("ground truth subscriber: {e:?}"))?;
        let status = services::servo_status(&node, &names, services::Access::Open)
            .map_err(|e| {
                anyhow::anyhow!(
                    "no servo is running under the prefix {:?} ({e}); start tactiled (same \
                     --prefix) or run eval without --attach",
                    names.prefix()
                )
            })?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("status subscriber: {e:?}"))?;
        let sim_client = sim_client(&node, &names)?;
        let dir = tempfile::Builder::new()
            .prefix("tactile-eval-attach-")
            .tempdir()
            .context("creating the evaluation's directory")?;
        let mut rig = Self::assemble(
            Endpoints {
                names,
                node,
                truth,
                status,
                sim_client,
            },
            (None, None),
            false,
            stop,
            dir,
        )?;
        let s = rig.sim_request(SimControlRequest::new(1, SimControlKind::Status))?;
        if s.demo_running != 0 {
            bail!(
                "the simulator is still running {} demonstration(s); evaluate when they are done",
                s.demo_running
            );
        }
        rig.lockstep = s.lockstep == 1;
        rig.sim_request(SimControlRequest::new(1, SimControlKind::Reset))?;
        // Off contact now, but the daemon's 1 Hz filter still remembers the last touch.
        rig.advance(SETTLE_SAMPLES)?;
        rig.calibrate()?;
        Ok(rig)
    }

    /// The daemon up and calibrated off contact, where the arm starts.
    fn calibrate(&mut self) -> anyhow::Result<()> {
        // The daemon answers every sample (zero twist while idle), so lockstep time runs once it
        // is up; the offsets are taken off contact, where the arm starts.
        self.advance(50)?;
        self.wait_ready("start-up")?;
        self.ctl(&["calibrate"])?;
        self.advance(50)?;
        let s = self.wait_ready("calibration")?;
        if s.pressure.is_nan() || s.pressure.abs() >= 5.0 {
            bail!(
                "after calibrating off contact the daemon reads a pressure of {:.1} counts (expected \
                 about 0)",
                s.pressure
            );
        }
        Ok(())
    }

    /// Let `samples` tactile periods pass; the last ground truth. In lockstep the simulator is
    /// granted exactly that many samples and then holds, so what this process does next (a
    /// placement, a request to the daemon) lands on a known sample whatever the machine's load.
    fn advance(&mut self, samples: u64) -> anyhow::Result<GroundTruth> {
        let samples = samples.clamp(1, u64::from(u32::MAX));
        // The sequence number of the last sample to wait for.
        let until = if self.lockstep {
            let mut req = SimControlRequest::new(1, SimControlKind::Advance);
            req.demo = samples as u32;
            // The samples to come are numbered from the count published so far.
            self.sim_request(req)?.tactile_samples + samples - 1
        } else {
            self.last.map_or(0, |t| t.sample_seq) + samples
        };
        let deadline = Instant::now() + Duration::from_secs(30 + samples / 20);
        loop {
            while let Some(t) = self
                .truth
                .receive()
                .map_err(|e| anyhow::anyhow!("receiving ground truth: {e:?}"))?
            {
                self.last = Some(*t);
                if self.truths.len() == 256 {
                    self.truths.pop_front();
                }
                self.truths.push_back(*t);
            }
            if let Some(t) = self.last
                && t.sample_seq >= until
            {
                if !self.lockstep {
                    return Ok(t);
                }
                // In lockstep, also the servo's answer to it: the truth comes with the sample,
                // before the servo served it, and what this process asks next (a target
                // captured) must see that sample served, however the machine schedules the
                // processes.
                self.pump_status()?;
                if self.statuses.back().is_some_and(|s| s.sample_seq >= until) {
                    return Ok(t);
                }
            }
            if Instant::now() > deadline {
                check(&mut self.sim)?;
                check(&mut self.daemon)?;
                bail!(
                    "the simulator did not advance {samples} samples within {} s",
                    30 + samples / 20
                );
            }
            if self.stop.load(Ordering::Relaxed) {
                bail!("interrupted");
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }

    /// Write the daemon statuses received since the last call, each with the ground truth of
    /// its sample, as JSON lines; forget them when `out` is none.
    fn trace(
        &mut self,
        trial: u32,
        out: Option<&mut std::io::BufWriter<std::fs::File>>,
    ) -> anyhow::Result<()> {
        use std::io::Write;
        self.pump_status()?;
        let statuses = std::mem::take(&mut self.statuses);
        let Some(out) = out else {
            return Ok(());
        };
        for s in statuses {
            let truth = self.truths.iter().find(|t| t.sample_seq == s.sample_seq);
            let line = serde_json::json!({
                "trial": trial,
                "sample": s.sample_seq,
                "state": tactile_ipc::ServoStateCode::name_of(s.state),
                "reason": s.reason,
                "latent": s.latent,
                "target": s.target,
                "latent_error": s.latent_error,
                "pressure": s.pressure,
                "twist": s.twist,
                "contact_point": truth.map(|t| t.contact_point),
                "normal_force": truth.map(|t| t.normal_force),
                "in_contact": truth.map(|t| t.in_contact),
            });
            writeln!(out, "{line}")?;
        }
        Ok(())
    }

    /// The latent error of the newest status received (NaN when there is none, or no target).
    fn latest_latent_error(&mut self) -> anyhow::Result<f64> {
        self.pump_status()?;
        Ok(self.statuses.back().map_or(f64::NAN, |s| s.latent_error))
    }

    /// Move the statuses received into [`Rig::statuses`] (the newest 256), noting the misses.
    fn pump_status(&mut self) -> anyhow::Result<()> {
        while let Some(s) = self
            .status
            .receive()
            .map_err(|e| anyhow::anyhow!("status: {e:?}"))?
        {
            self.misses = s.deadline_misses;
            if self.statuses.len() == 256 {
                self.statuses.pop_front();
            }
            self.statuses.push_back(*s);
        }
        Ok(())
    }

    /// Wait until the daemon serves samples with a model and finished offsets (idle or, off
    /// contact, no-contact; not calibrating); its status.
    fn wait_ready(&mut self, what: &str) -> anyhow::Result<ServoStatus> {
        use tactile_ipc::ServoReason::{Calibrating, NoModel};
        use tactile_ipc::ServoStateCode::{Idle, NoContact};
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            // The status of the last sample (in lockstep `advance` waited for it, so which
            // sample decides is known whatever the load).
            self.pump_status()?;
            let last = self.statuses.back().copied();
            self.statuses.clear();
            if let Some(s) = last {
                let idle = s.state == Idle as u32 || s.state == NoContact as u32;
                if idle && s.reason != Calibrating as u32 && s.reason != NoModel as u32 {
                    return Ok(s);
                }
            }
            if Instant::now() > deadline {
                check(&mut self.daemon)?;
                bail!("tactiled was not ready within 30 s ({what})");
            }
            self.advance(5)?;
        }
    }

    /// `tactilectl --prefix P ARGS`.
    fn ctl(&mut self, args: &[&str]) -> anyhow::Result<()> {
        let out = Command::new(&self.ctl)
            .args(["--prefix", self.names.prefix()])
            .args(args)
            .output()
            .context("running tactilectl")?;
        if !out.status.success() {
            check(&mut self.daemon)?;
            bail!(
                "tactilectl {}: {}",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        Ok(())
    }

    /// A simulator control request; its answer (refusals are errors).
    fn sim_request(&mut self, req: SimControlRequest) -> anyhow::Result<SimControlResponse> {
        let r = match sim_request(&self.sim_client, req, Duration::from_secs(5)) {
            Ok(r) => r,
            Err(e) => {
                check(&mut self.sim)?;
                return Err(e);
            }
        };
        if ControlStatus::from_repr(r.status) != Some(ControlStatus::Ok) {
            bail!(
                "the simulator refused: {}",
                r.message.as_str().unwrap_or("<not UTF-8>")
            );
        }
        Ok(r)
    }

    /// The finger's orientation now (base frame, row-major), from the simulator.
    fn finger_rotation(&mut self) -> anyhow::Result<[f64; 9]> {
        Ok(self
            .sim_request(SimControlRequest::new(1, SimControlKind::Status))?
            .robot
            .ee_rotation)
    }

    /// Put skin location `uv` on the handle at `force` and let the filter settle.
    fn place(&mut self, uv: [f64; 2], force: f64) -> anyhow::Result<GroundTruth> {
        let mut req = SimControlRequest::new(1, SimControlKind::PlaceContact);
        req.skin_location = uv;
        req.force = force;
        self.sim_request(req)?;
        let t = self.advance(SETTLE_SAMPLES)?;
        if t.in_contact == 1 {
            return Ok(t);
        }
        // The placement's inverse kinematics starts from the arm's joints, which a failed
        // trial can leave far away: from the initial joints once more.
        self.sim_request(SimControlRequest::new(1, SimControlKind::Reset))?;
        self.advance(5)?;
        self.sim_request(req)?;
        let t = self.advance(SETTLE_SAMPLES)?;
        if t.in_contact != 1 {
            bail!("not in contact after placing at {uv:?} (also from the initial joints)");
        }
        Ok(t)
    }
}

/// The configuration of the daemon under test: the model, the evaluation's servo settings,
/// real-time scheduling as asked, the driver's clock in lockstep, the flight recorder if asked.
fn daemon_config(opts: &EvalOptions, prefix: &str, model: &Path) -> anyhow::Result<String> {
    let mut daemon_toml = format!(
        "[ipc]\nprefix = \"{prefix}\"\n[model]\npath = {}\n",
        toml_string(model)
    );
    if let Some(m) = &opts.inverse_dynamics {
        daemon_toml.push_str(&format!("inverse_dynamics = \"{m}\"\n"));
    }
    daemon_toml.push_str("[servo]\ncalibration_samples = 20\n");
    for kv in &opts.servo {
        daemon_toml.push_str(kv);
        daemon_toml.push('\n');
    }
    if opts.fifo {
        daemon_toml.push_str("[realtime]\n");
    } else {
        daemon_toml.push_str("[realtime]\nsched_fifo = false\nlock_memory = false\n");
    }
    if opts.sim.sim.mode == SimMode::Lockstep {
        // While the simulator holds for a request no sample comes, however long the
        // machine takes: the deadline is counted in the simulator's time.
        daemon_toml.push_str("clock = \"driver\"\n");
    }
    daemon_toml.push_str("[logging]\nlevel = \"warn\"\n");
    if let Some(dir) = &opts.record {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the recording directory {}", dir.display()))?;
        let dir = std::fs::canonicalize(dir)?;
        daemon_toml.push_str(&format!(
            "[recorder]\nmode = \"continuous\"\ndir = {}\n",
            toml_string(&dir)
        ));
    }
    Ok(daemon_toml)
}

/// A client of the simulator's control service, once the simulator serves it (at most 20 s).
fn sim_client(
    node: &iceoryx2::node::Node<ipc::Service>,
    names: &ServiceNames,
) -> anyhow::Result<SimClient> {
    use tactile_ipc::services;
    let deadline = Instant::now() + Duration::from_secs(20);
    let service = loop {
        match services::sim_control(node, names, services::Access::Open) {
            Ok(s) => break s,
            Err(e) if Instant::now() > deadline => {
                bail!("the simulator did not start within 20 s: {e}")
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    };
    service
        .client_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("simulator control client: {e:?}"))
}

/// Poll `ready` until it holds; past `deadline`, an error: the servo's exit if it exited, else
/// that it did not `what` in time.
fn wait_for(
    servo: &mut ChildGuard,
    deadline: Instant,
    what: &str,
    mut ready: impl FnMut() -> bool,
) -> anyhow::Result<()> {
    while !ready() {
        if Instant::now() > deadline {
            servo.check()?;
            bail!("the servo under test did not {what} within 20 s");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

/// The angle of the rotation between two row-major rotation matrices (rad).
fn angle_between(a: &[f64; 9], b: &[f64; 9]) -> f64 {
    let (ra, rb) = (
        nalgebra::Matrix3::from_row_slice(a),
        nalgebra::Matrix3::from_row_slice(b),
    );
    let c = (((ra.transpose() * rb).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos()
}

fn toml_string(p: &Path) -> String {
    let s = p.display().to_string();
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

fn distance_mm(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
        * 1e3
}

/// Draw trial `i`'s motion, target, start and force.
fn draw(
    rng: &mut ChaCha8Rng,
    i: u32,
    opts: &EvalOptions,
) -> (&'static str, [f64; 2], [f64; 2], f64) {
    let r = opts.ranges;
    // Keep a margin inside the demonstrated ranges: the model knows nothing beyond them.
    let inner = |[lo, hi]: [f64; 2], f: f64| {
        let m = (hi - lo) * f;
        [lo + m, hi - m]
    };
    let pick = |rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]| rng.random_range(lo..=hi);
    let force = rng.random_range(1.5..=2.5);
    if i.is_multiple_of(2) {
        let u = pick(rng, inner(r.rotation_u, 0.15));
        let [lo, hi] = inner(r.rotation_v, 0.15);
        // A sixth of the demonstrated roll (0.4 rad on the BioTac: about 3 mm of skin).
        let (target, start) = apart(rng, lo, hi, (r.rotation_v[1] - r.rotation_v[0]) / 6.0);
        ("rotation", [u, target], [u, start], force)
    } else {
        let v = pick(rng, inner(r.translation_v, 0.15));
        let [lo, hi] = inner(r.translation_u, 0.1);
        // A fifth of the demonstrated swipe (4 mm on the BioTac).
        let (target, start) = apart(rng, lo, hi, (r.translation_u[1] - r.translation_u[0]) / 5.0);
        ("translation", [target, v], [start, v], force)
    }
}

/// The target, touched and captured: its ground truth, the finger's rotation there, no named
/// pressure.
fn capture_target(
    rig: &mut Rig<'_>,
    target: [f64; 2],
    force: f64,
) -> anyhow::Result<(GroundTruth, [f64; 9], Option<f64>)> {
    let goal = rig.place(target, force).context("placing the target")?;
    rig.ctl(&["target", "capture"])?;
    Ok((goal, rig.finger_rotation()?, None))
}

/// The target named by its true place and pressure (`tactilectl target at`): the ground truth
/// and the finger's rotation of `world` placed there, and the noise-free pressure it reads.
fn name_target(
    rig: &mut Rig<'_>,
    world: &mut World,
    target: [f64; 2],
    force: f64,
) -> anyhow::Result<(GroundTruth, [f64; 9], Option<f64>)> {
    world.reset();
    world
        .place_contact(target[0], target[1], force)
        .map_err(|e| anyhow::anyhow!("placing the evaluation's world at the target: {e}"))?;
    let goal = world.truth(0, 0);
    if goal.in_contact != 1 {
        bail!("the target place {target:?} at {force} N is not in contact");
    }
    let pressure = tactile_core::pressure(&tactile_core::Reading::from(world.clean_tared()));
    let rotation = world.peek_robot_state(0).ee_rotation;
    rig.ctl(&[
        "target",
        "at",
        &(target[0] * 1e3).to_string(),
        &target[1].to_degrees().to_string(),
        "--pressure",
        &pressure.to_string(),
    ])?;
    Ok((goal, rotation, Some(pressure)))
}

/// Two values in `[lo, hi]` at least `min_gap` and at most twice that apart.
fn apart(rng: &mut ChaCha8Rng, lo: f64, hi: f64, min_gap: f64) -> (f64, f64) {
    let gap = rng.random_range(min_gap..=(2.0 * min_gap).min(hi - lo));
    let target = rng.random_range(lo..=(hi - gap));
    let start = target + gap;
    if rng.random_bool(0.5) {
        (target, start)
    } else {
        (start, target)
    }
}

/// Trial `i`: reset, a target captured (drawn again when the daemon cannot capture it), the
/// start placed, servoing for `duration_samples`; `None` when it was interrupted.
#[allow(
    clippy::too_many_lines,
    reason = "one trial's protocol in the order it runs (the evaluation's definition of a trial, hil_sim/README.md), with the conditions of its figures beside the steps."
)]
fn run_trial(
    rig: &mut Rig<'_>,
    mut world: Option<&mut World>,
    opts: &EvalOptions,
    i: u32,
    stop: &AtomicBool,
    mut trace: Option<&mut std::io::BufWriter<std::fs::File>>,
    duration_samples: u64,
) -> anyhow::Result<Option<(Trial, TrialTrace)>> {
    let rate = f64::from(opts.sim.sim.tactile_rate_hz);
    // Trial i is a function of (seed, i) alone, whatever the servo did before: its own
    // random stream, and the arm back at its initial joints (where each placement's inverse
    // kinematics starts).
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    rng.set_stream(u64::from(i));
    rig.sim_request(SimControlRequest::new(1, SimControlKind::Reset))?;
    rig.advance(5)?;
    // A target the daemon cannot take (captured: the reading below the model's contact
    // threshold at that place and force; by place: not demonstrated there) is drawn again.
    let mut attempt = 0;
    let (motion, target, start, force, (goal, goal_rotation, target_pressure)) = loop {
        attempt += 1;
        let (motion, target, start, force) = draw(&mut rng, i, opts);
        let named = match world.as_deref_mut() {
            None => capture_target(rig, target, force),
            Some(w) => name_target(rig, w, target, force),
        };
        match named {
            Ok(named) => break (motion, target, start, force, named),
            Err(e) if attempt < 20 => {
                eprintln!("trial {i}: target drawn again: {e:#}");
            }
            Err(e) => return Err(e.context(format!("trial {i}: 20 targets refused"))),
        }
    };
    let from = rig.place(start, force)?;
    let e0 = distance_mm(&from.contact_point, &goal.contact_point);
    rig.trace(i, None)?;
    let misses0 = rig.misses;
    rig.ctl(&["enable"])?;
    // Time counts in samples from the settled start placement (so it includes the enable's
    // round trip): in lockstep the simulator keeps running while this process works.
    let enabled_at = from.sample_seq;
    let end = enabled_at + duration_samples;
    let mut now = from;
    let (mut best, mut converged, mut lost) = (e0, None, false);
    let mut course = TrialTrace {
        goal: (goal.contact_point, goal.contact_normal),
        ..TrialTrace::default()
    };
    course.push(0.0, e0, rig.latest_latent_error()?, from.contact_point);
    while now.sample_seq < end {
        now = match rig.advance(10) {
            Ok(t) => t,
            Err(_) if stop.load(Ordering::Relaxed) => return Ok(None),
            Err(e) => return Err(e),
        };
        let latent_error = rig.latest_latent_error()?;
        rig.trace(i, trace.as_deref_mut())?;
        let e = distance_mm(&now.contact_point, &goal.contact_point);
        course.push(
            (now.sample_seq - enabled_at) as f64 / rate,
            if now.in_contact == 1 { e } else { f64::NAN },
            latent_error,
            now.contact_point,
        );
        lost |= now.in_contact != 1;
        best = best.min(e);
        if now.in_contact == 1 && e <= opts.tolerance_mm {
            converged.get_or_insert((now.sample_seq - enabled_at) as f64 / rate);
        } else {
            converged = None;
        }
    }
    let orientation_error = angle_between(&goal_rotation, &rig.finger_rotation()?);
    rig.ctl(&["disable"])?;
    rig.ctl(&["target", "clear"])?;
    if stop.load(Ordering::Relaxed) {
        return Ok(None);
    }
    let e1 = distance_mm(&now.contact_point, &goal.contact_point);
    let trial = Trial {
        index: i,
        motion,
        target,
        start,
        force_n: force,
        target_pressure,
        targets_refused: attempt - 1,
        start_error_mm: e0,
        final_error_mm: if now.in_contact == 1 { e1 } else { f64::NAN },
        best_error_mm: best,
        force_error_n: now.normal_force - goal.normal_force,
        orientation_error_rad: orientation_error,
        converged_s: converged,
        success: converged.is_some()
            && (motion != "rotation" || !opts.planar || orientation_error <= opts.tolerance_rad),
        lost_contact: lost,
        deadline_misses: rig.misses - misses0,
    };
    Ok(Some((trial, course)))
}

/// Run the evaluation; `progress` sees each trial as it ends. Stops early (with the trials so
/// far) when `stop` is set.
pub fn evaluate(
    opts: &EvalOptions,
    stop: &AtomicBool,
    mut progress: impl FnMut(&Trial),
) -> anyhow::Result<Vec<Trial>> {
    if !(opts.timeout_s.is_finite() && opts.timeout_s > 0.0) {
        bail!(
            "--timeout must be a positive number of seconds, not {}",
            opts.timeout_s
        );
    }
    let mut trace = match &opts.trace {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    let plotter = match &opts.plot {
        Some(dir) => Some(Plotter::new(
            dir,
            crate::skin::Skin::from_config(&opts.sim).map_err(anyhow::Error::msg)?,
            opts.tolerance_mm,
            opts.timeout_s,
        )?),
        None => None,
    };
    let mut rig = Rig::start(opts, stop)?;
    // By place, the targets' true pressures come from a world of this process (the same
    // configuration and seed as the simulator's, so the same skin and sensor), placed where
    // the target is: the daemon never feels the target.
    let mut world = if opts.by_place {
        Some(World::new(&opts.sim).context("the evaluation's own world (true pressures)")?)
    } else {
        None
    };
    let mut trials = Vec::new();
    let rate = f64::from(opts.sim.sim.tactile_rate_hz);
    let duration_samples = (opts.timeout_s * rate).round() as u64;
    for i in 0..opts.trials {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if let Err(e) = check(&mut rig.sim).and_then(|()| check(&mut rig.daemon)) {
            return Err(e.context(format!("before trial {i}")));
        }
        let outcome = run_trial(
            &mut rig,
            world.as_mut(),
            opts,
            i,
            stop,
            trace.as_mut(),
            duration_samples,
        );
        match outcome {
            Ok(Some((trial, course))) => {
                if let Some(p) = &plotter {
                    p.trial(&trial, &course)?;
                }
                progress(&trial);
                trials.push(trial);
            }
            Ok(None) => break,
            // Interrupted (SIGTERM, Ctrl-C) in the middle of a trial, in whatever step: the
            // trials finished stand. (Before, a stop while placing a target failed the run.)
            Err(_) if stop.load(Ordering::Relaxed) => break,
            Err(e) => return Err(e),
        }
    }
    if let Some(t) = &mut trace {
        use std::io::Write;
        t.flush()?;
    }
    if let Some(p) = &plotter {
        let summary = p.summary(&trials)?;
        eprintln!(
            "tactile-sim eval: figures in {}: {} and trial-NNN.png per trial",
            p.dir().display(),
            summary.display()
        );
    }
    Ok(trials)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> EvalOptions {
        EvalOptions {
            trials: 0,
            seed: 1,
            model: PathBuf::new(),
            inverse_dynamics: None,
            geometry_aware: false,
            attach: false,
            by_place: false,
            ranges: crate::demo::ranges(tactile_config::SkinGeometry::Biotac),
            planar: false,
            timeout_s: 10.0,
            tolerance_mm: 2.0,
            tolerance_rad: 0.1,
            sim: SimConfig::default(),
            servo: Vec::new(),
            trace: None,
            record: None,
            plot: None,
            fifo: false,
        }
    }

    #[test]
    fn trials_stay_inside_the_demonstrations_and_start_away_from_the_target() {
        let o = opts();
        let r = o.ranges;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for i in 0..200 {
            let (motion, target, start, force) = draw(&mut rng, i, &o);
            assert!((1.5..=2.5).contains(&force));
            let inside = |x: f64, [lo, hi]: [f64; 2]| lo <= x && x <= hi;
            if motion == "rotation" {
                assert_eq!(target[0], start[0], "rotation trials keep u");
                assert!(inside(target[0], r.rotation_u) && inside(target[1], r.rotation_v));
                assert!(inside(start[1], r.rotation_v));
                assert!(
                    (target[1] - start[1]).abs()
                        >= (r.rotation_v[1] - r.rotation_v[0]) / 6.0 - 1e-12
                );
            } else {
                assert_eq!(target[1], start[1], "translation trials keep v");
                assert!(inside(target[0], r.translation_u) && inside(start[0], r.translation_u));
                assert!(inside(target[1], r.translation_v));
                assert!(
                    (target[0] - start[0]).abs()
                        >= (r.translation_u[1] - r.translation_u[0]) / 5.0 - 1e-12
                );
            }
        }
    }

    #[test]
    fn summaries_count_and_take_medians_per_motion() {
        let trial = |motion, e0, e1, ok: bool| Trial {
            index: 0,
            motion,
            target: [0.0; 2],
            start: [0.0; 2],
            force_n: 2.0,
            target_pressure: None,
            targets_refused: 0,
            start_error_mm: e0,
            final_error_mm: e1,
            best_error_mm: e1,
            force_error_n: 0.0,
            orientation_error_rad: 0.0,
            converged_s: ok.then_some(1.0),
            success: ok,
            lost_contact: false,
            deadline_misses: 0,
        };
        let t = [
            trial("rotation", 4.0, 3.0, false),
            trial("translation", 6.0, 0.5, true),
            trial("translation", 8.0, 1.5, true),
            trial("translation", 5.0, 2.5, false),
        ];
        let s = summarize(&t);
        assert_eq!((s[0].trials, s[0].successes), (1, 0));
        assert_eq!(s[0].median_converged_s, None);
        assert_eq!((s[1].trials, s[1].successes), (3, 2));
        assert_eq!(s[1].median_final_error_mm, 1.5);
        assert_eq!(s[1].median_start_error_mm, 6.0);
        assert_eq!((s[2].trials, s[2].successes), (4, 2));
        assert_eq!(s[2].median_final_error_mm, 2.0);
        let text = table(&t, &opts());
        assert!(text.contains("translation    2/3"), "{text}");
        assert!(text.contains("FAILED"), "{text}");
    }
}
