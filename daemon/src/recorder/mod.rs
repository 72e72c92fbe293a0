//! The flight recorder: every cycle of the loop, its inputs and outputs, into MCAP files
//! (`tactile-recording`'s `/flight/*` topics), without touching the real-time path.
//!
//! The loop holds a [`FlightTx`]: it pushes fixed-size `Copy` records into two pre-allocated
//! wait-free rings (`rtrb`; cycles and events in one, the larger keyframes in another) and never
//! waits: a full ring drops the record and counts it. A writer thread ([`spawn`]) drains the
//! rings every 10 ms, turns the records into JSON and writes them:
//!
//! - **continuous**: into `flight-<unix seconds>-<index>.mcap` files, each begun with a keyframe
//!   and the model in use (an attachment), flushed every second (a crash loses at most that);
//!   past `max_file_mb` the next file begins at the next keyframe; beyond `max_files` the
//!   oldest is deleted.
//! - **ring**: the last `ring_seconds` in memory (from the keyframe before them), written to
//!   `dump-<unix seconds>-<index>-<why>.mcap` on a fault (`dump_on_fault`, at most once per
//!   `ring_seconds`) or on request (`tactilectl record dump`).
//!
//! Every record carries a number `n` from one counter: a gap is what was dropped, recorded as
//! a `dropped` event, and a replay resumes at the next keyframe after it.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::Sender;
use std::time::Duration;

use rtrb::RingBuffer;
use tactile_config::{DaemonConfig, RecorderMode};
use tactile_core::model::Model;
use tactile_recording::{FlightCalibration, FlightKeyframe, Header, Record};

use crate::machine::{MachineSnapshot, Rules};

mod tx;
mod writer;

use tx::KEYFRAMES;
pub use tx::{CmdRecord, FlightTx, Item, KeyItem};
use writer::WriterState;

/// Why the flight recorder could not start, dump or read a header: what, where, what to do.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// The directory could not be made or written.
    #[error(
        "recorder.dir {}: cannot {action}: {error}; make it writable by the daemon's user or set \
         another",
        dir.display()
    )]
    Dir {
        /// `recorder.dir`.
        dir: PathBuf,
        /// What failed (`create it`, `write there`).
        action: &'static str,
        /// Why.
        error: std::io::Error,
    },
    /// The writer thread could not be started.
    #[error("starting the flight recorder's thread: {0}")]
    Thread(std::io::Error),
    /// Writing the file failed.
    #[error(transparent)]
    Recording(#[from] tactile_recording::RecordingError),
    /// A file's permissions could not be set to the owner's alone.
    #[error("{}: {error}", path.display())]
    Permissions {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// `[recorder] mode = "off"`.
    #[error(
        "the flight recorder is off; set [recorder] mode = \"ring\" or \"continuous\" in the \
         daemon's configuration and restart it"
    )]
    Off,
    /// The writer thread has ended.
    #[error("the flight recorder's writer has stopped (see the log)")]
    WriterStopped,
    /// A dump took longer than [`DUMP_WAIT`].
    #[error(
        "the flight recorder is still writing the dump after {} ms; it will appear in {}",
        DUMP_WAIT.as_millis(),
        dir.display()
    )]
    StillWriting {
        /// Where it will appear.
        dir: PathBuf,
    },
    /// Continuous mode before the first cycle.
    #[error("the flight recorder has no file open yet (no cycle so far)")]
    NoFile,
    /// Ring mode before the first keyframe.
    #[error("the ring holds no keyframe yet (no cycle so far)")]
    NoKeyframe,
    /// A header key a flight recording has is missing.
    #[error("the header has no `{0}`: not a flight recording of tactiled")]
    HeaderMissing(&'static str),
    /// A header key is not a number.
    #[error("the header's `{0}` is not a number")]
    HeaderNotNumber(&'static str),
}

/// How long the control thread waits for a dump (see [`FlightControl::dump`]).
pub const DUMP_WAIT: Duration = Duration::from_millis(1000);

/// What the control thread tells the writer.
pub enum ToWriter {
    /// A model that the loop may run (sent before the loop is told to swap to it).
    Model([u8; 32], Box<Model>),
    /// Write the ring now (ring mode) or flush the current file (continuous); answers with the
    /// file.
    Dump(Sender<Result<PathBuf, RecorderError>>),
}

/// The control thread's end of the recorder.
pub struct FlightControl {
    to_writer: Sender<ToWriter>,
    dropped: Arc<AtomicU64>,
    mode: RecorderMode,
}

impl FlightControl {
    /// Tell the writer about a model before the loop runs it.
    pub fn model(&self, hash: [u8; 32], model: &Model) {
        let _ = self
            .to_writer
            .send(ToWriter::Model(hash, Box::new(model.clone())));
    }

    /// Dump the ring (or flush the continuous file); the file written. Waits at most
    /// [`DUMP_WAIT`]: the control thread also pings the systemd watchdog (2 s), so a slow disk
    /// gets an answer that the dump is still being written, and the file appears in the
    /// directory when it is done. `beat` is called while waiting (the control thread's
    /// heartbeat, which the loop watches).
    pub fn dump(&self, dir: &std::path::Path, beat: &dyn Fn()) -> Result<PathBuf, RecorderError> {
        if self.mode == RecorderMode::Off {
            return Err(RecorderError::Off);
        }
        let (tx, rx) = std::sync::mpsc::channel();
        self.to_writer
            .send(ToWriter::Dump(tx))
            .map_err(|_| RecorderError::WriterStopped)?;
        let give_up = std::time::Instant::now() + DUMP_WAIT;
        loop {
            match rx.recv_timeout(std::time::Duration::from_millis(10)) {
                Ok(result) => return result,
                Err(std::sync::mpsc::RecvTimeoutError::Timeout)
                    if std::time::Instant::now() < give_up =>
                {
                    beat();
                }
                Err(_) => {
                    return Err(RecorderError::StillWriting {
                        dir: dir.to_owned(),
                    });
                }
            }
        }
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The mode.
    pub fn mode(&self) -> RecorderMode {
        self.mode
    }
}

/// A started recorder: the loop's end, the control thread's end and the writer thread.
pub struct Recorder {
    /// For the loop.
    pub tx: FlightTx,
    /// For the control thread.
    pub control: FlightControl,
    /// The writer thread (ends when `stop` is set, after writing what is queued).
    pub writer: std::thread::JoinHandle<()>,
}

/// A recorder whose writer thread has not started yet ([`PendingWriter::start`]): `tactiled`
/// starts it after the real-time thread has locked its memory, so that the writer's stack and
/// buffers are not locked (`mlockall(MCL_CURRENT)`) and count in the RSS only as far as used.
pub struct Prepared {
    /// For the loop.
    pub tx: FlightTx,
    /// For the control thread.
    pub control: FlightControl,
    /// The writer, to start.
    pub writer: PendingWriter,
}

/// The writer thread, not started.
pub struct PendingWriter(WriterState);

/// The writer thread's stack: JSON encoding and zstd (whose state is on the heap) need little.
const WRITER_STACK: usize = 256 << 10;

impl PendingWriter {
    /// Start the writer thread; it stops when `stop` is set, after writing what is queued.
    pub fn start(
        self,
        stop: Arc<AtomicBool>,
    ) -> Result<std::thread::JoinHandle<()>, RecorderError> {
        let state = self.0;
        std::thread::Builder::new()
            .name("tactiled-rec".into())
            .stack_size(WRITER_STACK)
            .spawn(move || state.run(&stop))
            .map_err(RecorderError::Thread)
    }
}

/// Start the recorder of `cfg` (`[recorder]`, not off), for a loop with `rules`; the writer
/// stops when `stop` is set. Fails when the directory cannot be made or written.
pub fn spawn(
    cfg: &DaemonConfig,
    rules: Rules,
    stop: Arc<AtomicBool>,
) -> Result<Recorder, RecorderError> {
    let p = prepare(cfg, rules)?;
    Ok(Recorder {
        tx: p.tx,
        control: p.control,
        writer: p.writer.start(stop)?,
    })
}

/// The recorder of `cfg` with its rings made and its directory checked, the writer not started.
pub fn prepare(cfg: &DaemonConfig, rules: Rules) -> Result<Prepared, RecorderError> {
    let rc = cfg.recorder.clone();
    std::fs::create_dir_all(&rc.dir).map_err(|error| RecorderError::Dir {
        dir: rc.dir.clone(),
        action: "create it",
        error,
    })?;
    let probe = rc.dir.join(".tactiled-write-probe");
    std::fs::write(&probe, b"").map_err(|error| RecorderError::Dir {
        dir: rc.dir.clone(),
        action: "write there",
        error,
    })?;
    let _ = std::fs::remove_file(&probe);
    let (items_tx, items_rx) = RingBuffer::new(rc.queue as usize);
    let (keys_tx, keys_rx) = RingBuffer::new(KEYFRAMES);
    let want_keyframe = Arc::new(AtomicBool::new(false));
    let dropped = Arc::new(AtomicU64::new(0));
    let (to_writer, from_control) = std::sync::mpsc::channel();
    let header = Header {
        producer: concat!("tactiled flight recorder ", env!("CARGO_PKG_VERSION")).to_owned(),
        seed: None,
        config_toml: tactile_config::to_toml(cfg),
        extra: rules_header(&rules),
    };
    let state = WriterState {
        rc: rc.clone(),
        header,
        items: items_rx,
        keyframes: keys_rx,
        from_control,
        want_keyframe: Arc::clone(&want_keyframe),
        models: HashMap::new(),
        out: None,
        file_index: 0,
        files: VecDeque::new(),
        ring: VecDeque::new(),
        last_n: None,
        last_state: None,
        last_fault_dump: None,
        current_model: None,
        pending_dumps: Vec::new(),
        failed: false,
    };
    Ok(Prepared {
        tx: FlightTx {
            items: items_tx,
            keyframes: keys_tx,
            n: 0,
            keyframe_every: u64::from(rc.keyframe_every),
            // Due at once: the first turn takes a keyframe, whatever commands came before it.
            since_keyframe: u64::from(rc.keyframe_every),
            want_keyframe,
            dropped: Arc::clone(&dropped),
        },
        control: FlightControl {
            to_writer,
            dropped,
            mode: rc.mode,
        },
        writer: PendingWriter(state),
    })
}

/// The header keys of the loop's rules (what a replay decides with besides the records).
pub fn rules_header(rules: &Rules) -> std::collections::BTreeMap<String, String> {
    [
        ("rules.period_ns", rules.period_ns.to_string()),
        ("rules.deadline_ns", rules.deadline_ns.to_string()),
        // Rust prints the shortest text that parses back to the same f64.
        (
            "rules.max_rotation_error",
            rules.max_rotation_error.to_string(),
        ),
        (
            "rules.auto_tare_samples",
            rules.auto_tare_samples.to_string(),
        ),
        ("rules.electrode_watch", rules.electrode_watch.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect()
}

/// The rules stored by [`rules_header`], or what is missing.
pub fn rules_from_header(h: &Header) -> Result<Rules, RecorderError> {
    let get = |key: &'static str| h.extra.get(key).ok_or(RecorderError::HeaderMissing(key));
    let bad = RecorderError::HeaderNotNumber;
    Ok(Rules {
        period_ns: get("rules.period_ns")?
            .parse()
            .map_err(|_| bad("rules.period_ns"))?,
        deadline_ns: get("rules.deadline_ns")?
            .parse()
            .map_err(|_| bad("rules.deadline_ns"))?,
        max_rotation_error: get("rules.max_rotation_error")?
            .parse()
            .map_err(|_| bad("rules.max_rotation_error"))?,
        // Absent from the recordings of versions before the sensor watch: off, as they ran.
        auto_tare_samples: match h.extra.get("rules.auto_tare_samples") {
            Some(v) => v.parse().map_err(|_| bad("rules.auto_tare_samples"))?,
            None => 0,
        },
        electrode_watch: match h.extra.get("rules.electrode_watch") {
            Some(v) => v.parse().map_err(|_| bad("rules.electrode_watch"))?,
            None => false,
        },
    })
}

/// A flight record's number and log time.
pub fn flight_n_time(r: &Record) -> (u64, u64) {
    match r {
        Record::Cycle(c) => (c.n, c.time_ns),
        Record::Event(e) => (e.n, e.time_ns),
        Record::Keyframe(k) => (k.n, k.time_ns),
        other => (0, other.log_time_ns()),
    }
}

/// The recorded form of a machine snapshot.
pub fn keyframe_record(n: u64, time_ns: u64, s: &MachineSnapshot) -> FlightKeyframe {
    FlightKeyframe {
        n,
        time_ns,
        servo: s.servo,
        params: s.params,
        model_hash: s.has_model.then_some(s.model_hash),
        target: s.target,
        enabled: s.enabled,
        calibration: s
            .calibration
            .map(|(sum, count, left)| FlightCalibration { sum, count, left }),
        last_seq: s.last_seq,
        last_sample_ts: s.last_sample_ts,
        last_twist: s.last_twist,
        report: s.report,
        watch: s.watch,
    }
}

/// A machine snapshot from its recorded form. (The servo state's own check, a ring head below
/// the history's length, is `Machine::from_snapshot`'s.)
pub fn snapshot_from_keyframe(k: &FlightKeyframe) -> MachineSnapshot {
    MachineSnapshot {
        servo: k.servo,
        params: k.params,
        model_hash: k.model_hash.unwrap_or([0; 32]),
        has_model: k.model_hash.is_some(),
        target: k.target,
        enabled: k.enabled,
        calibration: k.calibration.as_ref().map(|c| (c.sum, c.count, c.left)),
        last_seq: k.last_seq,
        last_sample_ts: k.last_sample_ts,
        last_twist: k.last_twist,
        report: k.report,
        watch: k.watch,
    }
}
