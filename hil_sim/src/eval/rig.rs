//! The evaluation's processes and ports: the simulator and the servo under test started (or
//! attached to), the daemon's configuration, the simulator's control client, lockstep metering
//! ([`Rig::advance`]) and the statuses and ground truth read back.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use iceoryx2::prelude::*;
use tactile_config::SimMode;
use tactile_ipc::{
    ControlStatus, GroundTruth, ServiceNames, ServoStatus, SimControlKind, SimControlRequest,
    SimControlResponse,
};

use super::{EvalOptions, SETTLE_SAMPLES};
use crate::supervise::{ChildGuard, sibling};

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
pub(super) struct Rig<'a> {
    names: ServiceNames,
    ctl: PathBuf,
    /// The processes this evaluation started (none when attached).
    pub(super) sim: Option<ChildGuard>,
    pub(super) daemon: Option<ChildGuard>,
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
    /// The servo numbers its samples its own way (it runs under another prefix, fed through a
    /// bridge): each status's `sample_seq` is replaced by the simulator's sample it served, the
    /// newest published before the status (by their monotonic time stamps).
    paired_by_time: bool,
    /// The daemon's deadline misses, as its latest status read says.
    pub(super) misses: u64,
    stop: &'a AtomicBool,
    _node: Node<ipc::Service>,
    _dir: tempfile::TempDir,
}

/// This process's ports of a rig: the services' names, its node, the ground-truth and status
/// subscribers, the simulator's control client.
struct Endpoints(
    ServiceNames,
    Node<ipc::Service>,
    TruthSub,
    StatusSub,
    SimClient,
);

/// Whether a child this evaluation started is still running ([`ChildGuard::check`]); nothing to
/// check when attached.
pub(super) fn check(child: &mut Option<ChildGuard>) -> anyhow::Result<()> {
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
    pub(super) fn start(opts: &EvalOptions, stop: &'a AtomicBool) -> anyhow::Result<Self> {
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
        let truth = services::subscriber(&node, &names, OpenOrCreate)?;
        // The largest buffer the status service gives: a trial's statuses between two reads.
        let status = services::subscriber(&node, &names, OpenOrCreate)?;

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
            Endpoints(names, node, truth, status, sim_client),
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
        Endpoints(names, node, truth, status, sim_client): Endpoints,
        (sim, daemon): (Option<ChildGuard>, Option<ChildGuard>),
        lockstep: bool,
        stop: &'a AtomicBool,
        dir: tempfile::TempDir,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            names,
            ctl: sibling("tactilectl")?,
            sim,
            daemon,
            truth,
            status,
            truths: std::collections::VecDeque::new(),
            statuses: std::collections::VecDeque::new(),
            sim_client,
            last: None,
            lockstep,
            paired_by_time: false,
            misses: 0,
            stop,
            _node: node,
            _dir: dir,
        })
    }

    /// The rig of a running simulator and servo under `opts.sim`'s prefix: the finger back at
    /// the initial joints (off contact), the daemon calibrated there.
    fn attach(opts: &EvalOptions, stop: &'a AtomicBool) -> anyhow::Result<Self> {
        let sim_names = ServiceNames::new(&opts.sim.ipc.prefix)?;
        let names = match &opts.servo_prefix {
            Some(p) => ServiceNames::new(p)?,
            None => sim_names.clone(),
        };
        use tactile_ipc::services::{self, Access::OpenOrCreate};
        let node = services::node()?;
        let truth = services::subscriber(&node, &sim_names, OpenOrCreate)?;
        let status = services::subscriber(&node, &names, services::Access::Open).map_err(|e| {
            anyhow::anyhow!(
                "no servo is running under the prefix {:?} ({e}); start tactiled (same \
                 --prefix) or run eval without --attach",
                names.prefix()
            )
        })?;
        let sim_client = sim_client(&node, &sim_names)?;
        let dir = tempfile::Builder::new()
            .prefix("tactile-eval-attach-")
            .tempdir()
            .context("creating the evaluation's directory")?;
        let mut rig = Self::assemble(
            Endpoints(names, node, truth, status, sim_client),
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
        rig.paired_by_time = opts.servo_prefix.is_some();
        if rig.lockstep && rig.paired_by_time {
            bail!(
                "--servo-prefix needs the simulator in real time (a servo fed through a bridge \
                 does not answer the simulator's samples by their numbers)"
            );
        }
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
    pub(super) fn advance(&mut self, samples: u64) -> anyhow::Result<GroundTruth> {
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
            self.pump_truth()?;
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
    /// its sample, as JSON lines (nothing when `out` is none); their samples and twists.
    pub(super) fn trace(
        &mut self,
        trial: u32,
        out: Option<&mut std::io::BufWriter<std::fs::File>>,
    ) -> anyhow::Result<Vec<(u64, [f64; 6])>> {
        use std::io::Write;
        self.pump_status()?;
        let statuses = std::mem::take(&mut self.statuses);
        let commands = statuses.iter().map(|s| (s.sample_seq, s.twist)).collect();
        let Some(out) = out else {
            return Ok(commands);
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
                "failed_electrodes": s.failed_electrodes,
                "contact_point": truth.map(|t| t.contact_point),
                "normal_force": truth.map(|t| t.normal_force),
                "in_contact": truth.map(|t| t.in_contact),
            });
            writeln!(out, "{line}")?;
        }
        Ok(commands)
    }

    /// The latent error of the newest status received (NaN when there is none, or no target).
    pub(super) fn latest_latent_error(&mut self) -> anyhow::Result<f64> {
        self.pump_status()?;
        Ok(self.statuses.back().map_or(f64::NAN, |s| s.latent_error))
    }

    /// Move the ground truths received into [`Rig::truths`] (the newest 256) and
    /// [`Rig::last`].
    fn pump_truth(&mut self) -> anyhow::Result<()> {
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
        Ok(())
    }

    /// Move the statuses received into [`Rig::statuses`] (the newest 256), noting the misses;
    /// numbered by the simulator's samples when [`Rig::paired_by_time`].
    fn pump_status(&mut self) -> anyhow::Result<()> {
        if self.paired_by_time {
            // Every truth published before these statuses, to pair them with.
            self.pump_truth()?;
        }
        while let Some(s) = self
            .status
            .receive()
            .map_err(|e| anyhow::anyhow!("status: {e:?}"))?
        {
            let mut s = *s;
            self.misses = s.deadline_misses;
            if self.paired_by_time {
                s.sample_seq = self
                    .truths
                    .iter()
                    .rev()
                    .find(|t| t.timestamp_ns <= s.timestamp_ns)
                    .map_or(0, |t| t.sample_seq);
            }
            if self.statuses.len() == 256 {
                self.statuses.pop_front();
            }
            self.statuses.push_back(s);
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
    pub(super) fn ctl(&mut self, args: &[&str]) -> anyhow::Result<()> {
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
    pub(super) fn sim_request(
        &mut self,
        req: SimControlRequest,
    ) -> anyhow::Result<SimControlResponse> {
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
    pub(super) fn finger_rotation(&mut self) -> anyhow::Result<[f64; 9]> {
        Ok(self
            .sim_request(SimControlRequest::new(1, SimControlKind::Status))?
            .robot
            .ee_rotation)
    }

    /// Put skin location `uv` on the handle at `force` and let the filter settle.
    pub(super) fn place(&mut self, uv: [f64; 2], force: f64) -> anyhow::Result<GroundTruth> {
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
    loop {
        match services::client::<services::SimControl>(node, names, services::Access::Open) {
            Ok(c) => return Ok(c),
            Err(e) if Instant::now() > deadline => {
                bail!("the simulator did not start within 20 s: {e}")
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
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

fn toml_string(p: &Path) -> String {
    let s = p.display().to_string();
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}
