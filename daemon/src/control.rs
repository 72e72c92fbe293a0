//! The control thread: everything that may allocate, block or log, beside the real-time loop.
//!
//! It serves the control service (request-response), takes model updates, keeps the latest
//! cycle report and the HDR histograms of compute time and latency, logs state changes, reloads
//! the configuration on SIGHUP, pings the systemd watchdog while the loop turns, and frees the
//! models the loop has replaced. Requests are validated here; what the loop must do is queued as
//! a [`Cmd`], so a request never delays a cycle.
//!
//! **Nothing here blocks without a bound.** Each turn stores a heartbeat that the loop watches
//! (`Rt::with_control_watch`): if this thread stops turning for `realtime.control_timeout_ms`,
//! the loop disables servoing by itself. The systemd watchdog is pinged from here, and only
//! while the loop turns, so it is pinged only while both threads are alive. What may take long
//! is bounded and keeps the heartbeat while it waits: a model file is read on a thread of its
//! own for at most [`MODEL_READ_TIMEOUT`] ([`load_model_file`] checks it before opening it), a
//! flight recorder dump for at most 1 s.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use rtrb::{Consumer, Producer};
use sha2::{Digest, Sha256};
use tactile_config::DaemonConfig;
use tactile_core::dynamics::Method;
use tactile_core::dynamics::{Dynamics, DynamicsKind};
use tactile_core::model::Model;
use tactile_core::place::PlaceMap;
use tactile_core::{Latent, Reading};
use tactile_ipc::{
    ControlKind, ControlRequest, ControlResponse, ControlStatus, DynamicsCode, FixedText,
    MODEL_CAPACITY, MethodCode, ModelUpdate, ServiceNames,
};

use crate::recorder::FlightControl;
use crate::shared::{Cmd, CycleReport, Reason};

type Server = iceoryx2::port::server::Server<ipc::Service, ControlRequest, (), ControlResponse, ()>;
type Sub<T> = iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>;

/// The control thread's ports.
pub struct ControlPorts {
    server: Server,
    updates: Sub<ModelUpdate>,
    readings: iceoryx2::port::publisher::Publisher<ipc::Service, tactile_ipc::ServoReadings, ()>,
    readings_seq: u64,
    // The node after its ports: fields drop in order.
    _node: Node<ipc::Service>,
}

impl ControlPorts {
    /// The tared, filtered readings of one served cycle, for viewers (a full or absent
    /// subscriber is not this thread's problem), with the contact's place on the skin when the
    /// model carries a place map.
    fn publish_readings(&mut self, r: &CycleReport, places: Option<&PlaceMap>) {
        let place = places
            .filter(|_| r.in_contact)
            .and_then(|m| m.place_of(&Latent::from(r.latent), r.pressure))
            .map_or([f64::NAN; 2], |(uv, _)| uv);
        let msg = tactile_ipc::ServoReadings {
            seq: self.readings_seq,
            timestamp_ns: tactile_ipc::clock::monotonic_ns(),
            sample_seq: r.sample_seq,
            cycles: r.cycles,
            pressure: r.pressure,
            filtered: r.filtered,
            in_contact: u32::from(r.in_contact),
            _reserved: 0,
            place,
        };
        self.readings_seq += 1;
        let _ = self.readings.send_copy(msg);
        if self.readings_seq.is_multiple_of(128) {
            use iceoryx2::port::update_connections::UpdateConnections;
            let _ = self.readings.update_connections();
        }
    }

    /// Open the control, model-update and readings services under `names`.
    pub fn open(names: &ServiceNames) -> anyhow::Result<Self> {
        use tactile_ipc::services::{self, Access::OpenOrCreate};
        let node = services::node()?;
        // One server on the control service (`services::CONTROL`): a second daemon, or any
        // other process, cannot answer the clients.
        let server = services::server::<services::Control>(&node, names, OpenOrCreate)?;
        let updates = services::subscriber(&node, names, OpenOrCreate)?;
        // One publisher of the readings (`services::SERVO_READINGS`): this thread.
        let readings = services::publisher(&node, names, OpenOrCreate)?;
        Ok(Self {
            server,
            updates,
            readings,
            readings_seq: 0,
            _node: node,
        })
    }
}

/// A model that passed every check, with its content hash.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// The model.
    pub model: Model,
    /// Its content hash.
    pub hash: [u8; 32],
}

/// Parse and check a model file's bytes against what this daemon runs (`method` override).
pub fn check_model(bytes: &[u8], method: Option<Method>) -> Result<Loaded, String> {
    let model = Model::from_safetensors(bytes).map_err(|e| e.to_string())?;
    model.validate().map_err(|e| e.to_string())?;
    let method = method.unwrap_or(model.meta.inverse_dynamics);
    let fits = matches!(
        (method, model.dynamics.kind()),
        (
            Method::NeuralJacobian | Method::NegativeGradient,
            DynamicsKind::NonLinear
        ) | (Method::LocallyLinear, DynamicsKind::LocallyLinear)
    );
    if !fits {
        return Err(format!(
            "the model has {} dynamics, which the {} inverse dynamics cannot use (NJ and NG need \
             NL, LL needs LL); train the other variant or change model.inverse_dynamics",
            model.dynamics.kind().as_str(),
            method.as_str()
        ));
    }
    let hash = model.content_hash();
    Ok(Loaded { model, hash })
}

/// Largest model file read (bytes). The shipped models are 16-25 kB; the cap keeps a request
/// naming a huge file from filling the daemon's memory.
pub const MAX_MODEL_BYTES: u64 = 16 << 20;

/// How long a model file may take to be read and checked; past it the request is refused and
/// the control thread goes on (the read is left to finish or hang on a thread of its own).
pub const MODEL_READ_TIMEOUT: Duration = Duration::from_secs(1);

/// What kind of file `t` is, for a refusal.
fn file_kind(t: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO (named pipe)"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else {
        "a special file"
    }
}

/// Read and check a model file: a regular file of at most [`MAX_MODEL_BYTES`] (a symbolic link
/// is followed to one). What a control request names is checked before it is opened, and
/// opened so that opening cannot block: a FIFO would block `open` until a writer came, and
/// `/dev/zero` would never end. The file opened must be the one checked (same device and
/// inode), so swapping it for something else in between is refused too. This can still block
/// on a hung file system; [`Control`] runs it on a thread of its own, bounded by
/// [`MODEL_READ_TIMEOUT`].
pub fn load_model_file(path: &Path, method: Option<Method>) -> Result<Loaded, String> {
    use std::io::Read;
    use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
    let cannot = |e: std::io::Error| format!("cannot read model file {}: {e}", path.display());
    let checked = std::fs::metadata(path).map_err(cannot)?;
    if !checked.is_file() {
        return Err(format!(
            "model file {} is {}, not a regular file; give the path of a .safetensors file",
            path.display(),
            file_kind(checked.file_type())
        ));
    }
    let too_big = |len: u64| {
        format!(
            "model file {} has {len} bytes, more than a model's {MAX_MODEL_BYTES} at most; is it \
             the right file?",
            path.display()
        )
    };
    if checked.len() > MAX_MODEL_BYTES {
        return Err(too_big(checked.len()));
    }
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(path)
        .map_err(cannot)?;
    let opened = file.metadata().map_err(cannot)?;
    if !opened.is_file() || (opened.dev(), opened.ino()) != (checked.dev(), checked.ino()) {
        return Err(format!(
            "model file {} changed while it was opened (now {}); try again",
            path.display(),
            if opened.is_file() {
                "another file"
            } else {
                file_kind(opened.file_type())
            }
        ));
    }
    let mut bytes = Vec::with_capacity(opened.len().min(MAX_MODEL_BYTES) as usize);
    // `take`: the file may grow between the check and the read.
    file.take(MAX_MODEL_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(cannot)?;
    if bytes.len() as u64 > MAX_MODEL_BYTES {
        return Err(too_big(bytes.len() as u64));
    }
    check_model(&bytes, method).map_err(|e| format!("model file {}: {e}", path.display()))
}

/// What a target was given as.
#[derive(Debug, Clone, Copy)]
enum TargetSource {
    /// A reading (captured or sent): re-encoded by a new model.
    Reading(Reading),
    /// A place on the skin and a pressure (`u` m, `v` rad, counts or NaN): mapped again by a
    /// new model's place map.
    Place([f64; 3]),
    /// A latent point: meaningless under another encoder.
    Latent,
}

/// The latent state `map` gives place `[u, v, pressure]` (a NaN pressure: the typical one
/// there).
fn resolve_place(
    map: &PlaceMap,
    [u, v, p]: [f64; 3],
) -> Result<tactile_core::place::Resolved, tactile_core::place::PlaceError> {
    map.latent_at(u, v, (!p.is_nan()).then_some(p))
}

/// A number for a message: plain with `decimals` when it is of a reasonable size, else in
/// scientific notation (`1e308`, not 309 digits), so refusals fit their field.
pub fn num(x: f64, decimals: usize) -> String {
    if x.is_finite() && (x == 0.0 || (1e-3..1e6).contains(&x.abs())) {
        format!("{x:.decimals$}")
    } else {
        format!("{x:.3e}")
    }
}

/// The control thread's state.
pub struct Control {
    cfg: DaemonConfig,
    config_path: Option<PathBuf>,
    ports: ControlPorts,
    commands: Producer<Cmd>,
    reports: Consumer<CycleReport>,
    garbage: Consumer<Box<Model>>,
    model: Option<Loaded>,
    /// The target, and what it was given as (a reading or a place keeps its meaning when the
    /// model changes).
    target: Option<(Latent, TargetSource)>,
    last: Option<CycleReport>,
    compute: Histogram<u64>,
    latency: Histogram<u64>,
    progress: Arc<AtomicU64>,
    refused_updates: u64,
    /// The flight recorder's control end, when it is on.
    flight: Option<FlightControl>,
    /// When this thread last turned (monotonic ns), for the loop's control watch.
    beat: Arc<AtomicU64>,
    /// Set while a model file read runs on its own thread (it may hang on a file system).
    loading: Arc<AtomicBool>,
    /// When a refused model update was last logged.
    update_log: Option<Instant>,
    /// The last model update applied or refused: its publisher and sequence number.
    last_update: Option<(iceoryx2::identifiers::UniquePublisherId, u64)>,
}

impl Control {
    /// The control thread's state; `model` is what the loop starts with.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: DaemonConfig,
        config_path: Option<PathBuf>,
        ports: ControlPorts,
        commands: Producer<Cmd>,
        reports: Consumer<CycleReport>,
        garbage: Consumer<Box<Model>>,
        model: Option<Loaded>,
        progress: Arc<AtomicU64>,
    ) -> anyhow::Result<Self> {
        let hist = || Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3);
        Ok(Self {
            cfg,
            config_path,
            ports,
            commands,
            reports,
            garbage,
            model,
            target: None,
            last: None,
            compute: hist()?,
            latency: hist()?,
            progress,
            refused_updates: 0,
            flight: None,
            beat: Arc::new(AtomicU64::new(0)),
            loading: Arc::new(AtomicBool::new(false)),
            last_update: None,
            update_log: None,
        })
    }

    /// Tell `flight` (the flight recorder) about every model swapped in, and serve its dumps.
    pub fn with_recorder(mut self, flight: FlightControl) -> Self {
        self.flight = Some(flight);
        self
    }

    /// Store when this thread turns in `beat`, which the loop watches
    /// (`Rt::with_control_watch`).
    pub fn with_heartbeat(mut self, beat: Arc<AtomicU64>) -> Self {
        self.beat = beat;
        self.beat();
        self
    }

    fn beat(&self) {
        self.beat
            .store(tactile_ipc::clock::monotonic_ns(), Ordering::Relaxed);
    }

    fn method(&self) -> Option<Method> {
        self.cfg.model.inverse_dynamics.map(Method::from)
    }

    /// Serve until `stop`; reload the configuration when `reload` is set.
    pub fn run(&mut self, stop: &AtomicBool, reload: &AtomicBool) -> anyhow::Result<()> {
        let mut watchdog_usec = 0u64;
        let watchdog = sd_notify::watchdog_enabled(false, &mut watchdog_usec);
        let ping_every = Duration::from_micros(watchdog_usec / 2);
        let mut last_ping = Instant::now();
        let mut last_progress = self.progress.load(Ordering::Relaxed);
        let mut last_status_note = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            self.beat();
            self.drain_reports();
            while let Ok(old) = self.garbage.pop() {
                drop(old);
            }
            while let Some(active) = self
                .ports
                .server
                .receive()
                .map_err(|e| anyhow::anyhow!("control receive: {e:?}"))?
            {
                // The reports the loop pushed before this request came (it pushes a cycle's
                // report before publishing its status): a client that saw a status gets an
                // answer that knows that cycle.
                self.drain_reports();
                let resp = self.handle(&active);
                let _ = active.send_copy(resp);
            }
            while let Some(update) = self
                .ports
                .updates
                .receive()
                .map_err(|e| anyhow::anyhow!("model update receive: {e:?}"))?
            {
                let publisher = update.header().publisher_id();
                self.apply_update(&update, publisher);
            }
            if reload.swap(false, Ordering::Relaxed) {
                self.reload();
            }
            if watchdog && last_ping.elapsed() >= ping_every {
                let now = self.progress.load(Ordering::Relaxed);
                if now != last_progress {
                    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Watchdog]);
                    last_progress = now;
                }
                last_ping = Instant::now();
            }
            if last_status_note.elapsed() >= Duration::from_secs(5) {
                last_status_note = Instant::now();
                let _ = sd_notify::notify(
                    false,
                    &[sd_notify::NotifyState::Status(&self.status_line())],
                );
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }

    fn status_line(&self) -> String {
        match &self.last {
            None => "waiting for tactile samples".into(),
            Some(r) => format!(
                "state {} ({}), {} cycles, {} misses, {} rejected",
                tactile_ipc::ServoStateCode::name_of(r.state),
                Reason::describe(r.reason),
                r.cycles,
                r.misses,
                r.rejected
            ),
        }
    }

    fn drain_reports(&mut self) {
        while let Ok(r) = self.reports.pop() {
            let places = self.model.as_ref().and_then(|m| m.model.places.as_ref());
            self.ports.publish_readings(&r, places);
            if r.compute_ns > 0 {
                let _ = self.compute.record(r.compute_ns);
            }
            if r.latency_ns > 0 {
                let _ = self.latency.record(r.latency_ns);
            }
            if let Some(prev) = &self.last {
                // A re-tare's one-cycle reason is logged as the re-tare, not as two changes.
                let retare = Reason::OffsetsRetared as u32;
                if (prev.state, prev.reason) != (r.state, r.reason)
                    && r.reason != retare
                    && prev.reason != retare
                {
                    tracing::info!(
                        state = &*tactile_ipc::ServoStateCode::name_of(r.state),
                        reason = Reason::describe(r.reason),
                        sample = r.sample_seq,
                        "state change"
                    );
                }
                if r.misses > prev.misses {
                    tracing::warn!(misses = r.misses, "deadline missed: zero twist sent");
                }
                if r.rejected > prev.rejected {
                    tracing::warn!(rejected = r.rejected, "sample refused");
                }
                if r.gaps > prev.gaps {
                    tracing::warn!(lost = r.gaps - prev.gaps, "samples lost (sequence gap)");
                }
                if r.calibrations > prev.calibrations {
                    tracing::info!("offsets calibrated");
                }
                if r.retares > prev.retares {
                    tracing::info!(retares = r.retares, "offsets re-tared off contact");
                }
                if r.failed_electrodes != prev.failed_electrodes {
                    match tactile_ipc::failed_electrodes_text(r.failed_electrodes) {
                        Some(list) => tracing::warn!(
                            electrodes = %list,
                            fault = tactile_ipc::electrode_fault_text(r.electrode_fault),
                            sample = r.sample_seq,
                            "electrode failed: servoing without it, its reading filled in from \
                             the others by the model"
                        ),
                        None => {
                            tracing::info!(sample = r.sample_seq, "every electrode working again")
                        }
                    }
                }
            }
            self.last = Some(r);
        }
    }

    fn send(&mut self, cmd: Cmd) -> Result<(), (ControlStatus, String)> {
        self.commands.push(cmd).map_err(|_| {
            (
                ControlStatus::Error,
                "the servo loop is not taking commands (its queue is full); is it running?".into(),
            )
        })
    }

    /// The servo parameters of configuration `cfg` with `model`'s derived settings where the
    /// configuration does not set them, and where `action_scale` comes from.
    fn params_of(
        cfg: &DaemonConfig,
        model: Option<&Loaded>,
    ) -> (
        tactile_core::servo::ServoParams,
        tactile_config::SettingSource,
    ) {
        cfg.servo.params_for(
            1.0 / f64::from(cfg.realtime.rate_hz),
            cfg.model.inverse_dynamics.map(Method::from),
            model.and_then(|l| l.model.meta.servo.as_ref()),
        )
    }

    fn swap(&mut self, loaded: Loaded) -> Result<(), (ControlStatus, String)> {
        // The recorder gets the model before the loop is told to run it (a recording names the
        // model by its hash and carries it).
        if let Some(f) = &self.flight {
            f.model(loaded.hash, &loaded.model);
        }
        self.send(Cmd::SwapModel(Box::new(loaded.model.clone()), loaded.hash))?;
        // The new model's derived servo settings (or the defaults again, for a model without
        // any) from its first cycle on, unless the configuration sets them.
        let (old, _) = Self::params_of(&self.cfg, self.model.as_ref());
        let (new, source) = Self::params_of(&self.cfg, Some(&loaded));
        if new != old {
            self.send(Cmd::Params(new))?;
            tracing::info!(
                action_scale = ?new.tuning.action_scale,
                from = source.as_str(),
                "servo settings of the new model"
            );
        }
        // A target given as a reading or a place keeps its meaning under a new encoder (a
        // place through the new model's place map, if it has one and reaches the place); a
        // latent point does not and is cleared.
        let keep = match self.target.take() {
            Some((_, TargetSource::Reading(reading))) => {
                let z = loaded.model.encode(&reading);
                self.send(Cmd::SetTarget(z))?;
                Some((z, TargetSource::Reading(reading)))
            }
            Some((_, TargetSource::Place(place))) => {
                let resolved = match &loaded.model.places {
                    Some(m) => resolve_place(m, place).map_err(|e| e.to_string()),
                    None => Err("the new model carries no place map".to_owned()),
                };
                match resolved {
                    Ok(r) => {
                        self.send(Cmd::SetTarget(r.latent))?;
                        Some((r.latent, TargetSource::Place(place)))
                    }
                    Err(why) => {
                        tracing::warn!(%why, "the target place is not the new model's: target cleared");
                        self.send(Cmd::ClearTarget)?;
                        None
                    }
                }
            }
            Some((_, TargetSource::Latent)) => {
                self.send(Cmd::ClearTarget)?;
                None
            }
            None => None,
        };
        self.target = keep;
        tracing::info!(hash = %hex::encode(loaded.hash), "model swapped in");
        self.model = Some(loaded);
        Ok(())
    }

    /// Check a model update from `publisher`; `Ok` with the model, or why it is refused.
    fn check_update(
        &self,
        u: &ModelUpdate,
        publisher: iceoryx2::identifiers::UniquePublisherId,
    ) -> Result<Loaded, String> {
        if u._reserved != 0 {
            return Err(format!(
                "reserved field is {:#x}, not 0: a publisher of another version of the protocol?",
                u._reserved
            ));
        }
        // Sequence numbers increase by one per update of one publisher (each `tactile-train
        // publish` is a publisher of its own, starting anywhere): a repeat or an older one is
        // a replay, refused.
        if let Some((last_publisher, last_seq)) = self.last_update
            && last_publisher == publisher
            && u.seq <= last_seq
        {
            return Err(format!(
                "sequence {} is not after this publisher's last update, {last_seq}: a repeat or \
                 a replay",
                u.seq
            ));
        }
        let len = u.len as usize;
        if len == 0 || len > MODEL_CAPACITY {
            return Err(format!("length {len} outside 1..={MODEL_CAPACITY}"));
        }
        if u.bytes[len..].iter().any(|b| *b != 0) {
            return Err(format!(
                "bytes after the model's {len} are not zero (ipc/README.md: the rest zero)"
            ));
        }
        let bytes = &u.bytes[..len];
        let digest: [u8; 32] = Sha256::digest(bytes).into();
        if digest != u.sha256 {
            return Err(
                "SHA-256 of the bytes does not match: a damaged or half-written update".into(),
            );
        }
        check_model(bytes, self.method())
    }

    fn apply_update(
        &mut self,
        u: &ModelUpdate,
        publisher: iceoryx2::identifiers::UniquePublisherId,
    ) {
        let outcome = self.check_update(u, publisher);
        // The newest sequence number of the publisher heard last, applied or refused.
        let newer = match self.last_update {
            Some((p, s)) if p == publisher => u.seq > s,
            _ => true,
        };
        if newer {
            self.last_update = Some((publisher, u.seq));
        }
        match outcome {
            Ok(loaded) => {
                if let Err((_, why)) = self.swap(loaded) {
                    tracing::error!(%why, "model update not applied");
                }
            }
            Err(why) => {
                self.refused_updates += 1;
                // At most one line a second: a flood of bad updates from another process must
                // not flood the log (nor block this thread on a full log pipe).
                let now = Instant::now();
                if self
                    .update_log
                    .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1))
                {
                    self.update_log = Some(now);
                    tracing::error!(
                        seq = u.seq,
                        %why,
                        refused_so_far = self.refused_updates,
                        "model update refused; the old model keeps running"
                    );
                }
            }
        }
    }

    /// [`load_model_file`] on a thread of its own, waited for at most [`MODEL_READ_TIMEOUT`]
    /// while this thread keeps its heartbeat: a file on a hung file system cannot stop the
    /// control thread. While such a read hangs, further loads are refused.
    fn load_bounded(&mut self, path: &Path) -> Result<Loaded, String> {
        use std::sync::mpsc::RecvTimeoutError;
        if self.loading.load(Ordering::Acquire) {
            return Err(
                "an earlier model file read has not finished (a hung file system?); try again \
                 later or restart tactiled"
                    .into(),
            );
        }
        let (tx, rx) = std::sync::mpsc::channel();
        let (p, method, loading) = (path.to_owned(), self.method(), Arc::clone(&self.loading));
        self.loading.store(true, Ordering::Release);
        let spawned = std::thread::Builder::new()
            .name("tactiled-load".into())
            .spawn(move || {
                let result = load_model_file(&p, method);
                loading.store(false, Ordering::Release);
                let _ = tx.send(result);
            });
        if let Err(e) = spawned {
            self.loading.store(false, Ordering::Release);
            return Err(format!("cannot start reading the model file: {e}"));
        }
        let give_up = Instant::now() + MODEL_READ_TIMEOUT;
        loop {
            match rx.recv_timeout(Duration::from_millis(10)) {
                Ok(result) => return result,
                Err(RecvTimeoutError::Disconnected) => {
                    return Err("the model file reader stopped without an answer".into());
                }
                Err(RecvTimeoutError::Timeout) => {
                    self.beat();
                    if Instant::now() >= give_up {
                        return Err(format!(
                            "model file {} could not be read within {} ms (a hung file \
                             system?); nothing changed",
                            path.display(),
                            MODEL_READ_TIMEOUT.as_millis()
                        ));
                    }
                }
            }
        }
    }

    fn reload(&mut self) {
        let Some(path) = self.config_path.clone() else {
            tracing::info!("SIGHUP: no configuration file in use; nothing to reload");
            return;
        };
        match tactile_config::load::<DaemonConfig>(&path) {
            Err(e) => tracing::error!("SIGHUP: configuration refused, keeping the old one: {e}"),
            Ok(new) => {
                if new.ipc != self.cfg.ipc
                    || new.realtime != self.cfg.realtime
                    || new.status != self.cfg.status
                {
                    tracing::warn!(
                        "SIGHUP: [ipc], [realtime] and [status] change only at a restart; applying [servo] and [model]"
                    );
                }
                let params = Self::params_of(&new, self.model.as_ref()).0;
                if self.send(Cmd::Params(params)).is_ok() {
                    tracing::info!(path = %path.display(), "SIGHUP: configuration reloaded");
                }
                self.cfg = new;
            }
        }
    }

    /// Answer one request, as [`Control::run`] does for each it receives (public so that the
    /// fuzz target and tests can call it without a client).
    pub fn handle(&mut self, req: &ControlRequest) -> ControlResponse {
        let mut resp = self.response(req.request_id, req.kind);
        let outcome = match ControlKind::from_repr(req.kind) {
            // Reserved means zero: a later version may give it a meaning, and a client that
            // sets it expects one this daemon does not know.
            _ if req._reserved != 0 => Err((
                ControlStatus::Refused,
                format!(
                    "the request's reserved field is {:#x}, not 0: a client of another version of \
                     the protocol? (ipc/README.md)",
                    req._reserved
                ),
            )),
            None => Err((
                ControlStatus::Refused,
                format!(
                    "unknown request kind {}; see ipc/README.md for ControlKind",
                    req.kind
                ),
            )),
            Some(kind) => self.serve(kind, req),
        };
        match outcome {
            Ok(msg) => resp.message = FixedText::truncated(&msg),
            Err((status, msg)) => {
                resp.status = status as u32;
                resp.message = FixedText::truncated(&msg);
            }
        }
        // Fields reflect the state after the request.
        let after = self.response(req.request_id, req.kind);
        resp.model_hash = after.model_hash;
        resp.model_dynamics = after.model_dynamics;
        resp.model_method = after.model_method;
        resp.model_step_samples = after.model_step_samples;
        resp.model_beta = after.model_beta;
        resp.model_contact_threshold = after.model_contact_threshold;
        resp.model_latent_min = after.model_latent_min;
        resp.model_latent_max = after.model_latent_max;
        resp.target = after.target;
        resp
    }

    /// [`ControlKind::SetTargetPlace`]: the latent state the model's place map gives `place`
    /// (`u` m, `v` rad, pressure counts or NaN).
    fn target_place(&mut self, place: [f64; 3]) -> Result<String, (ControlStatus, String)> {
        let Some(m) = &self.model else {
            return Err((
                ControlStatus::Refused,
                "no model is loaded; load one first (tactilectl model load PATH)".into(),
            ));
        };
        let Some(map) = &m.model.places else {
            return Err((
                ControlStatus::Refused,
                "the model carries no place map (made before models had one, or of a sensor \
                 whose skin coordinates a contact point does not give, as a flat pad's yaw): \
                 retrain it with tactile-train, or touch the target and capture it"
                    .into(),
            ));
        };
        let r = resolve_place(map, place).map_err(|e| (ControlStatus::Refused, e.to_string()))?;
        self.check_target(&r.latent)?;
        self.send(Cmd::SetTarget(r.latent))?;
        self.target = Some((r.latent, TargetSource::Place(place)));
        Ok(format!(
            "target at u {} mm, v {} degrees, pressure {} counts (demonstrated there: {} to {}): \
             latent [{:.3}, {:.3}, {:.3}]",
            num(place[0] * 1e3, 2),
            num(place[1].to_degrees(), 1),
            num(r.pressure, 1),
            num(r.range[0], 1),
            num(r.range[1], 1),
            r.latent.x,
            r.latent.y,
            r.latent.z
        ))
    }

    fn check_target(&self, z: &Latent) -> Result<(), (ControlStatus, String)> {
        let Some(m) = &self.model else {
            return Err((
                ControlStatus::Refused,
                "no model is loaded; load one first (tactilectl model load PATH)".into(),
            ));
        };
        if !z.iter().all(|v| v.is_finite()) {
            return Err((ControlStatus::Refused, "the target is not finite".into()));
        }
        if !m
            .model
            .latent_in_range(z, self.cfg.servo.target_range_margin)
        {
            return Err((ControlStatus::Refused, {
                let (lo, hi) = (&m.model.meta.latent_min, &m.model.meta.latent_max);
                format!(
                    "target [{}, {}, {}] is outside the model's latent range [{}..{}, {}..{}, \
                         {}..{}] widened by {} of its span",
                    num(z.x, 3),
                    num(z.y, 3),
                    num(z.z, 3),
                    num(lo[0], 3),
                    num(hi[0], 3),
                    num(lo[1], 3),
                    num(hi[1], 3),
                    num(lo[2], 3),
                    num(hi[2], 3),
                    self.cfg.servo.target_range_margin
                )
            }));
        }
        Ok(())
    }

    #[allow(
        clippy::too_many_lines,
        reason = "one arm per control request kind, each with its own checks, in the order of ipc::ControlKind."
    )]
    fn serve(
        &mut self,
        kind: ControlKind,
        req: &ControlRequest,
    ) -> Result<String, (ControlStatus, String)> {
        match kind {
            ControlKind::SetTargetCapture => {
                let Some(r) = self.last else {
                    return Err((
                        ControlStatus::Refused,
                        "no tactile sample has arrived yet".into(),
                    ));
                };
                if r.reason == Reason::Calibrating as u32 {
                    return Err((
                        ControlStatus::Refused,
                        "offsets are still being calibrated; try again in a second".into(),
                    ));
                }
                if self.model.is_none() {
                    return Err((
                        ControlStatus::Refused,
                        "no model is loaded; load one first (tactilectl model load PATH)".into(),
                    ));
                }
                if !r.in_contact {
                    return Err((
                        ControlStatus::Refused,
                        format!(
                            "not in contact (pressure {:.1} counts is below the model's threshold); touch the target first",
                            r.pressure
                        ),
                    ));
                }
                let reading = Reading::from_column_slice(&r.filtered);
                let z = Latent::from(r.latent);
                self.check_target(&z)?;
                self.send(Cmd::SetTarget(z))?;
                self.target = Some((z, TargetSource::Reading(reading)));
                Ok(format!(
                    "target captured at latent [{:.3}, {:.3}, {:.3}]",
                    z.x, z.y, z.z
                ))
            }
            ControlKind::SetTargetReading => {
                let reading = Reading::from_column_slice(&req.reading);
                if !reading.iter().all(|v| v.is_finite()) {
                    return Err((
                        ControlStatus::Refused,
                        "the reading has non-finite values".into(),
                    ));
                }
                let Some(m) = &self.model else {
                    return Err((
                        ControlStatus::Refused,
                        "no model is loaded; load one first (tactilectl model load PATH)".into(),
                    ));
                };
                let z = m.model.encode(&reading);
                self.check_target(&z)?;
                self.send(Cmd::SetTarget(z))?;
                self.target = Some((z, TargetSource::Reading(reading)));
                Ok(format!(
                    "target set from the reading: latent [{:.3}, {:.3}, {:.3}]",
                    z.x, z.y, z.z
                ))
            }
            ControlKind::SetTargetLatent => {
                let z = Latent::from(req.latent);
                self.check_target(&z)?;
                self.send(Cmd::SetTarget(z))?;
                self.target = Some((z, TargetSource::Latent));
                Ok(format!(
                    "target set at latent [{:.3}, {:.3}, {:.3}]",
                    z.x, z.y, z.z
                ))
            }
            ControlKind::SetTargetPlace => self.target_place(req.place),
            ControlKind::ClearTarget => {
                self.send(Cmd::ClearTarget)?;
                self.target = None;
                Ok("target cleared".into())
            }
            ControlKind::Enable => {
                self.send(Cmd::Enable(true))?;
                Ok(if self.target.is_some() {
                    "enabled: servoing toward the target"
                } else {
                    "enabled; set a target to start servoing"
                }
                .into())
            }
            ControlKind::Disable => {
                self.send(Cmd::Enable(false))?;
                Ok("disabled: zero twist".into())
            }
            ControlKind::Calibrate => {
                match &self.last {
                    None => {
                        return Err((
                            ControlStatus::Refused,
                            "no tactile sample has arrived yet".into(),
                        ));
                    }
                    Some(r) if r.in_contact => {
                        return Err((
                            ControlStatus::Refused,
                            format!(
                                "in contact (pressure {:.1} counts): lift the finger off before calibrating",
                                r.pressure
                            ),
                        ));
                    }
                    _ => {}
                }
                let n = self.cfg.servo.calibration_samples;
                self.send(Cmd::Calibrate(n))?;
                Ok(format!(
                    "calibrating offsets over the next {n} samples (zero twist meanwhile)"
                ))
            }
            ControlKind::LoadModel => {
                let path = req
                    .path
                    .as_str()
                    .map_err(|_| (ControlStatus::Refused, "the path is not UTF-8".to_string()))?;
                if path.is_empty() {
                    return Err((ControlStatus::Refused, "no path given".into()));
                }
                let loaded = self
                    .load_bounded(Path::new(path))
                    .map_err(|e| (ControlStatus::Refused, e))?;
                let h = hex::encode(loaded.hash);
                self.swap(loaded)?;
                Ok(format!("model {h} loaded from {path}"))
            }
            ControlKind::ModelInfo => Ok(match &self.model {
                Some(m) => {
                    let (p, source) = Self::params_of(&self.cfg, Some(m));
                    let scale = p.tuning.action_scale.map(|v| format!("{v:.3}"));
                    // The hash is in `model_hash`; the message has room for the rest, the
                    // validation first (a warning must not be cut off).
                    let validation = match &m.model.meta.validation {
                        Some(v) if v.trusted() => format!("agreement {:.3}", v.agreement),
                        Some(v) => format!(
                            "WARNING agreement {:.3} < {}: expect under 90 % of targets; \
                             train again",
                            v.agreement,
                            tactile_core::model::TRUSTED_AGREEMENT
                        ),
                        None => "not validated (made before models were)".to_owned(),
                    };
                    format!(
                        "{validation}; action_scale [{}] from {}; {}",
                        scale.join(", "),
                        source.as_str(),
                        m.model.meta.description
                    )
                }
                None => "no model loaded".into(),
            }),
            ControlKind::Stats => Ok(format!(
                "{} cycles, {} deadline misses, {} samples refused, {} model updates refused, {} \
                 calibrations, {} automatic re-tares, {}",
                self.last.map_or(0, |r| r.cycles),
                self.last.map_or(0, |r| r.misses),
                self.last.map_or(0, |r| r.rejected),
                self.refused_updates,
                self.last.map_or(0, |r| r.calibrations),
                self.last.map_or(0, |r| r.retares),
                match &self.flight {
                    Some(f) => format!("{} flight records dropped", f.dropped()),
                    None => "flight recorder off".to_owned(),
                }
            )),
            ControlKind::RecordDump => match &self.flight {
                None => Err((
                    ControlStatus::Refused,
                    "the flight recorder is off; set [recorder] mode = \"ring\" or \"continuous\" \
                     in the daemon's configuration and restart it"
                        .into(),
                )),
                Some(f) => f
                    .dump(&self.cfg.recorder.dir, &|| self.beat())
                    .map(|p| format!("flight recording written to {}", p.display()))
                    .map_err(|e| (ControlStatus::Error, e)),
            },
        }
    }

    fn response(&self, request_id: u64, kind: u32) -> ControlResponse {
        let pct = |h: &Histogram<u64>| {
            if h.is_empty() {
                [0; 4]
            } else {
                [
                    h.value_at_quantile(0.5),
                    h.value_at_quantile(0.99),
                    h.value_at_quantile(0.999),
                    h.max(),
                ]
            }
        };
        let (hash, dynamics, method, step, beta, threshold, lo, hi) = match &self.model {
            Some(m) => {
                let meta = &m.model.meta;
                let method = self.method().unwrap_or(meta.inverse_dynamics);
                (
                    m.hash,
                    match m.model.dynamics {
                        Dynamics::NonLinear(_) => DynamicsCode::NonLinear,
                        Dynamics::LocallyLinear(_) => DynamicsCode::LocallyLinear,
                    } as u32,
                    match method {
                        Method::NeuralJacobian => MethodCode::NeuralJacobian,
                        Method::LocallyLinear => MethodCode::LocallyLinear,
                        Method::NegativeGradient => MethodCode::NegativeGradient,
                    } as u32,
                    meta.step_samples,
                    meta.beta,
                    meta.contact_threshold,
                    meta.latent_min,
                    meta.latent_max,
                )
            }
            None => ([0; 32], 0, 0, 0, 0.0, 0.0, [0.0; 3], [0.0; 3]),
        };
        let t = self.target.map_or([f64::NAN; 3], |(z, _)| [z.x, z.y, z.z]);
        ControlResponse {
            request_id,
            kind,
            status: ControlStatus::Ok as u32,
            message: FixedText::empty(),
            model_hash: hash,
            model_dynamics: dynamics,
            model_method: method,
            model_step_samples: step,
            _reserved: 0,
            model_beta: beta,
            model_contact_threshold: threshold,
            model_latent_min: lo,
            model_latent_max: hi,
            target: t,
            cycles: self.last.map_or(0, |r| r.cycles),
            deadline_misses: self.last.map_or(0, |r| r.misses),
            rejected_samples: self.last.map_or(0, |r| r.rejected),
            compute_ns: pct(&self.compute),
            latency_ns: pct(&self.latency),
        }
    }
}
