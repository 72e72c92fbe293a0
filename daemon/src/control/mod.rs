//! The control thread: everything that may allocate, block or log, beside the real-time loop.
//!
//! It serves the control service (request-response), takes model updates, keeps the latest
//! cycle report and the HDR histograms of compute time and latency, logs state changes, reloads
//! the configuration on SIGHUP, pings the systemd watchdog while the loop turns, and frees the
//! models the loop has replaced. Requests are validated here; what the loop must do is queued as
//! a [`Cmd`](crate::shared::Cmd), so a request never delays a cycle.
//!
//! **Nothing here blocks without a bound.** Each turn stores a heartbeat that the loop watches
//! (`Rt::with_control_watch`): if this thread stops turning for `realtime.control_timeout_ms`,
//! the loop disables servoing by itself. The systemd watchdog is pinged from here, and only
//! while the loop turns, so it is pinged only while both threads are alive. What may take long
//! is bounded and keeps the heartbeat while it waits: a model file is read on a thread of its
//! own for at most [`MODEL_READ_TIMEOUT`] ([`load_model_file`] checks it before opening it), a
//! flight recorder dump for at most 1 s.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crate::rt::ControlRings;
use hdrhistogram::Histogram;

use tactile_config::DaemonConfig;
use tactile_core::dynamics::Method;

use tactile_core::Latent;
use tactile_ipc::ControlStatus;

use crate::recorder::FlightControl;
use crate::shared::{CycleReport, Reason};

mod model_file;
mod models;
mod ports;
mod requests;

pub use model_file::{
    Loaded, MAX_MODEL_BYTES, MODEL_READ_TIMEOUT, ModelFileError, UnfitModel, check_model,
    load_model_file,
};
pub use ports::ControlPorts;
use requests::TargetSource;

/// A request refused, or one that failed: its status and the message the client shows (what
/// was wrong, what to do).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    /// [`ControlStatus::Refused`] (nothing changed) or [`ControlStatus::Error`].
    pub status: ControlStatus,
    /// Why, and what to do.
    pub message: String,
}

impl Refusal {
    /// Refused: nothing was done.
    pub fn refused(message: impl Into<String>) -> Self {
        Self {
            status: ControlStatus::Refused,
            message: message.into(),
        }
    }

    /// Failed while doing it.
    pub fn error(message: impl Into<String>) -> Self {
        Self {
            status: ControlStatus::Error,
            message: message.into(),
        }
    }
}

/// The control thread's state.
pub struct Control {
    cfg: DaemonConfig,
    config_path: Option<PathBuf>,
    ports: ControlPorts,
    rings: ControlRings,
    model: Option<Loaded>,
    /// The model that ran before `model`, which `ModelRollback` puts back.
    previous: Option<Loaded>,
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
    /// The control thread's state over its ends of the loop's `rings`; `model` is what the
    /// loop starts with.
    pub fn new(
        cfg: DaemonConfig,
        config_path: Option<PathBuf>,
        ports: ControlPorts,
        rings: ControlRings,
        model: Option<Loaded>,
        progress: Arc<AtomicU64>,
    ) -> anyhow::Result<Self> {
        let hist = || Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3);
        Ok(Self {
            cfg,
            config_path,
            ports,
            rings,
            model,
            previous: None,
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
        self.cfg.model.inverse_dynamics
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
            while let Ok(old) = self.rings.garbage.pop() {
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
        while let Ok(r) = self.rings.reports.pop() {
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
}
