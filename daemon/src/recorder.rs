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
use std::sync::mpsc::{Receiver, Sender};
use std::time::{Duration, Instant};

use rtrb::{Consumer, Producer, RingBuffer};
use tactile_config::{DaemonConfig, RecorderMode, RecorderSection};
use tactile_core::model::Model;
use tactile_core::servo::ServoParams;
use tactile_ipc::clock::monotonic_ns;
use tactile_ipc::{RobotState, ServoStateCode, TactileSample};
use tactile_recording::{
    FlightCalibration, FlightCycle, FlightEvent, FlightEventKind, FlightKeyframe, Header, Record,
    Writer, model_attachment_name,
};

use crate::machine::{Answer, MachineSnapshot, Rules};
use crate::shared::{Cmd, CycleReport};

/// How long the control thread waits for a dump (see [`FlightControl::dump`]).
pub const DUMP_WAIT: Duration = Duration::from_millis(1000);

/// Capacity of the keyframe ring: keyframes are about 6 kB each, one a second by default; 32
/// cover a writer that stalls for 3 s at 1 kHz with the default spacing.
const KEYFRAMES: usize = 32;

/// A command as recorded (a model by its hash only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CmdRecord {
    /// `SetTarget`.
    SetTarget([f64; 3]),
    /// `ClearTarget`.
    ClearTarget,
    /// `Enable(on)`.
    Enable(bool),
    /// `Calibrate(n)`.
    Calibrate(u32),
    /// `SwapModel` with this hash.
    SwapModel([u8; 32]),
    /// `Params`.
    Params(ServoParams),
}

impl CmdRecord {
    /// The record of `cmd`.
    pub fn of(cmd: &Cmd) -> Self {
        match cmd {
            Cmd::SetTarget(z) => Self::SetTarget([z.x, z.y, z.z]),
            Cmd::ClearTarget => Self::ClearTarget,
            Cmd::Enable(on) => Self::Enable(*on),
            Cmd::Calibrate(n) => Self::Calibrate(*n),
            Cmd::SwapModel(_, hash) => Self::SwapModel(*hash),
            Cmd::Params(p) => Self::Params(*p),
        }
    }
}

/// One record from the loop: fixed size, `Copy`, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
#[expect(
    clippy::large_enum_variant,
    reason = "the ring's slots are fixed-size; boxing the cycle would allocate on the loop"
)]
pub enum Item {
    /// A cycle (a sample served, or a miss when `sample` is `None`).
    Cycle {
        /// Record number.
        n: u64,
        /// When the sample was taken by the loop, or the miss declared.
        time_ns: u64,
        /// The sample.
        sample: Option<TactileSample>,
        /// The robot state used.
        robot: Option<RobotState>,
        /// The twist command's sequence number.
        twist_seq: u64,
        /// The answer.
        answer: Answer,
        /// The report after the cycle.
        report: CycleReport,
    },
    /// A keyframe was taken: its state is in the keyframe ring under this number. (The marker
    /// keeps keyframes in order with the rest; the state travels in a ring of its own so that
    /// the slots of this one stay small.)
    Keyframe {
        /// Record number.
        n: u64,
    },
    /// A command the loop applied.
    Event {
        /// Record number.
        n: u64,
        /// When.
        time_ns: u64,
        /// What.
        cmd: CmdRecord,
    },
}

/// A keyframe from the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyItem {
    n: u64,
    time_ns: u64,
    snap: MachineSnapshot,
}

/// The loop's end of the recorder. Every method is wait-free and allocation-free.
pub struct FlightTx {
    items: Producer<Item>,
    keyframes: Producer<KeyItem>,
    n: u64,
    keyframe_every: u64,
    since_keyframe: u64,
    /// Set by the writer when it wants a keyframe now (a new file).
    want_keyframe: Arc<AtomicBool>,
    /// Records dropped so far (read by the control thread).
    dropped: Arc<AtomicU64>,
}

impl FlightTx {
    fn number(&mut self) -> u64 {
        let n = self.n;
        self.n += 1;
        n
    }

    fn push(&mut self, item: Item) {
        if self.items.push(item).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Before a turn: a keyframe of `machine` when one is due (the first turn, every
    /// `keyframe_every` cycles, or when the writer asks).
    pub fn turn(&mut self, snapshot: impl FnOnce() -> MachineSnapshot) {
        // A plain load first: the writer's request is rare, and a swap is a locked instruction.
        let asked = self.want_keyframe.load(Ordering::Relaxed);
        if asked {
            self.want_keyframe.store(false, Ordering::Relaxed);
        }
        let due = self.n == 0 || self.since_keyframe >= self.keyframe_every || asked;
        if due {
            self.since_keyframe = 0;
            let n = self.number();
            let key = KeyItem {
                n,
                time_ns: monotonic_ns(),
                snap: snapshot(),
            };
            // The state first, then its marker: the writer sees the state when it sees the
            // marker. Either one lost loses the keyframe (a gap in the numbers).
            if self.keyframes.push(key).is_err() {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            } else {
                self.push(Item::Keyframe { n });
            }
        }
    }

    /// A command, before the loop applies it.
    pub fn command(&mut self, cmd: &Cmd) {
        let n = self.number();
        self.push(Item::Event {
            n,
            time_ns: monotonic_ns(),
            cmd: CmdRecord::of(cmd),
        });
    }

    /// A cycle, after it was answered.
    pub fn cycle(
        &mut self,
        time_ns: u64,
        sample: Option<&TactileSample>,
        robot: Option<&RobotState>,
        twist_seq: u64,
        answer: &Answer,
        report: &CycleReport,
    ) {
        self.since_keyframe += 1;
        let n = self.number();
        self.push(Item::Cycle {
            n,
            time_ns,
            sample: sample.copied(),
            robot: robot.copied(),
            twist_seq,
            answer: *answer,
            report: *report,
        });
    }
}

/// What the control thread tells the writer.
pub enum ToWriter {
    /// A model that the loop may run (sent before the loop is told to swap to it).
    Model([u8; 32], Box<Model>),
    /// Write the ring now (ring mode) or flush the current file (continuous); answers with the
    /// file.
    Dump(Sender<Result<PathBuf, String>>),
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
    pub fn dump(&self, dir: &std::path::Path, beat: &dyn Fn()) -> Result<PathBuf, String> {
        if self.mode == RecorderMode::Off {
            return Err(
                "the flight recorder is off; set [recorder] mode = \"ring\" or \"continuous\" in \
                 the daemon's configuration and restart it"
                    .into(),
            );
        }
        let (tx, rx) = std::sync::mpsc::channel();
        self.to_writer
            .send(ToWriter::Dump(tx))
            .map_err(|_| "the flight recorder's writer has stopped (see the log)".to_owned())?;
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
                    return Err(format!(
                        "the flight recorder is still writing the dump after {} ms; it will \
                         appear in {}",
                        DUMP_WAIT.as_millis(),
                        dir.display()
                    ));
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
    pub fn start(self, stop: Arc<AtomicBool>) -> Result<std::thread::JoinHandle<()>, String> {
        let state = self.0;
        std::thread::Builder::new()
            .name("tactiled-rec".into())
            .stack_size(WRITER_STACK)
            .spawn(move || state.run(&stop))
            .map_err(|e| format!("starting the flight recorder's thread: {e}"))
    }
}

/// Start the recorder of `cfg` (`[recorder]`, not off), for a loop with `rules`; the writer
/// stops when `stop` is set. Fails when the directory cannot be made or written.
pub fn spawn(cfg: &DaemonConfig, rules: Rules, stop: Arc<AtomicBool>) -> Result<Recorder, String> {
    let p = prepare(cfg, rules)?;
    Ok(Recorder {
        tx: p.tx,
        control: p.control,
        writer: p.writer.start(stop)?,
    })
}

/// The recorder of `cfg` with its rings made and its directory checked, the writer not started.
pub fn prepare(cfg: &DaemonConfig, rules: Rules) -> Result<Prepared, String> {
    let rc = cfg.recorder.clone();
    std::fs::create_dir_all(&rc.dir).map_err(|e| {
        format!(
            "recorder.dir {}: cannot create it: {e}; make it writable by the daemon's user or \
             set another",
            rc.dir.display()
        )
    })?;
    let probe = rc.dir.join(".tactiled-write-probe");
    std::fs::write(&probe, b"").map_err(|e| {
        format!(
            "recorder.dir {}: cannot write there: {e}; make it writable by the daemon's user or \
             set another",
            rc.dir.display()
        )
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
            since_keyframe: 0,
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
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect()
}

/// The rules stored by [`rules_header`], or what is missing.
pub fn rules_from_header(h: &Header) -> Result<Rules, String> {
    let get = |key: &str| {
        h.extra
            .get(key)
            .ok_or_else(|| format!("the header has no `{key}`: not a flight recording of tactiled"))
    };
    let bad = |key: &str| format!("the header's `{key}` is not a number");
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
    })
}

/// An open continuous file.
struct Out {
    path: PathBuf,
    writer: Writer<std::io::BufWriter<std::fs::File>>,
    /// Models attached to this file.
    attached: Vec<[u8; 32]>,
    /// Bytes written (approximately: JSON before compression).
    bytes: u64,
    last_flush: Instant,
}

struct WriterState {
    rc: RecorderSection,
    header: Header,
    items: Consumer<Item>,
    keyframes: Consumer<KeyItem>,
    from_control: Receiver<ToWriter>,
    want_keyframe: Arc<AtomicBool>,
    /// Every model the loop may have run, serialised, by hash.
    models: HashMap<[u8; 32], Arc<Vec<u8>>>,
    out: Option<Out>,
    file_index: u32,
    files: VecDeque<PathBuf>,
    /// Ring mode: the records of the last `ring_seconds`, from a keyframe, with their time.
    ring: VecDeque<(u64, Record)>,
    last_n: Option<u64>,
    last_state: Option<u32>,
    last_fault_dump: Option<Instant>,
    /// The model in use as of the last record (a keyframe's or a swap's).
    current_model: Option<[u8; 32]>,
    /// Dump requests that came while writing.
    pending_dumps: Vec<Sender<Result<PathBuf, String>>>,
    failed: bool,
}

impl WriterState {
    fn run(mut self, stop: &AtomicBool) {
        loop {
            let stopping = stop.load(Ordering::Relaxed);
            self.control_messages();
            self.drain();
            if stopping {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // What the loop sent before it stopped.
        self.drain();
        if let Some(out) = self.out.take() {
            let path = out.path.clone();
            if let Err(e) = out.writer.finish() {
                tracing::error!(file = %path.display(), "flight recording not finished: {e}");
            }
        }
    }

    /// The control thread's messages: models kept, dumps answered.
    fn control_messages(&mut self) {
        self.receive_models();
        for reply in std::mem::take(&mut self.pending_dumps) {
            let _ = reply.send(self.dump("request"));
        }
    }

    /// The models among the control thread's messages (dump requests wait in `pending_dumps`:
    /// this runs in the middle of writing, where a dump cannot).
    fn receive_models(&mut self) {
        while let Ok(msg) = self.from_control.try_recv() {
            match msg {
                ToWriter::Model(hash, model) => match model.to_safetensors() {
                    Ok(bytes) => {
                        self.models.insert(hash, Arc::new(bytes));
                    }
                    Err(e) => tracing::error!("flight recorder: model not serialised: {e}"),
                },
                ToWriter::Dump(reply) => self.pending_dumps.push(reply),
            }
        }
    }

    /// Everything queued, in record order.
    fn drain(&mut self) {
        while let Ok(item) = self.items.pop() {
            if let Item::Keyframe { n } = item {
                // States whose marker was lost are older: dropped (their numbers are gaps).
                while self.keyframes.peek().is_ok_and(|k| k.n < n) {
                    let _ = self.keyframes.pop();
                }
                if self.keyframes.peek().is_ok_and(|k| k.n == n)
                    && let Ok(k) = self.keyframes.pop()
                {
                    self.keyframe(k);
                }
                continue;
            }
            if let Some(record) = self.record_of(item) {
                self.take(record);
            }
        }
    }

    fn keyframe(&mut self, k: KeyItem) {
        let record = Record::Keyframe(Box::new(keyframe_record(k.n, k.time_ns, &k.snap)));
        self.current_model = k.snap.has_model.then_some(k.snap.model_hash);
        if self.rc.mode == RecorderMode::Continuous {
            let full = self
                .out
                .as_ref()
                .is_some_and(|o| o.bytes >= u64::from(self.rc.max_file_mb) << 20);
            if self.out.is_none() || full {
                self.rotate();
            }
        }
        self.take(record);
    }

    /// The record of a cycle or an event (a keyframe's marker is `drain`'s: `None`).
    fn record_of(&mut self, item: Item) -> Option<Record> {
        Some(match item {
            Item::Keyframe { .. } => return None,
            Item::Event { n, time_ns, cmd } => {
                let event = match cmd {
                    CmdRecord::SetTarget(_) => FlightEventKind::SetTarget,
                    CmdRecord::ClearTarget => FlightEventKind::ClearTarget,
                    CmdRecord::Enable(true) => FlightEventKind::Enable,
                    CmdRecord::Enable(false) => FlightEventKind::Disable,
                    CmdRecord::Calibrate(_) => FlightEventKind::Calibrate,
                    CmdRecord::SwapModel(_) => FlightEventKind::SwapModel,
                    CmdRecord::Params(_) => FlightEventKind::Params,
                };
                let mut e = FlightEvent::new(n, time_ns, event);
                match cmd {
                    CmdRecord::SetTarget(z) => e.target = Some(z),
                    CmdRecord::Calibrate(k) => e.samples = Some(k),
                    CmdRecord::SwapModel(h) => {
                        e.model_hash = Some(h);
                        self.current_model = Some(h);
                    }
                    CmdRecord::Params(p) => e.params = Some(p),
                    CmdRecord::ClearTarget | CmdRecord::Enable(_) => {}
                }
                Record::Event(e)
            }
            Item::Cycle {
                n,
                time_ns,
                sample,
                robot,
                twist_seq,
                answer,
                report,
            } => Record::Cycle(Box::new(FlightCycle {
                n,
                cycle: report.cycles,
                time_ns,
                sample,
                robot,
                twist_seq,
                twist: answer.twist,
                state: report.state,
                reason: report.reason,
                latent: report.latent,
                pressure: report.pressure,
                latent_error: answer.latent_error,
                stepped: answer.stepped,
                compute_ns: answer.compute_ns,
                latency_ns: report.latency_ns,
            })),
        })
    }

    /// One record, in order: note a gap, then write it or keep it in the ring.
    fn take(&mut self, record: Record) {
        let (n, time) = flight_n_time(&record);
        if let Some(last) = self.last_n
            && n > last + 1
        {
            let mut e = FlightEvent::new(n, time, FlightEventKind::Dropped);
            e.count = Some(n - last - 1);
            tracing::warn!(
                dropped = n - last - 1,
                "flight recorder: records dropped (the writer fell behind)"
            );
            self.put(Record::Event(e));
        }
        self.last_n = Some(n);
        let fault_entered = match &record {
            Record::Cycle(c) => {
                let fault = c.state == ServoStateCode::Fault as u32;
                let entered = fault && self.last_state != Some(c.state);
                self.last_state = Some(c.state);
                entered
            }
            _ => false,
        };
        self.put(record);
        if fault_entered && self.rc.mode == RecorderMode::Ring && self.rc.dump_on_fault {
            let spaced = self.last_fault_dump.is_none_or(|t| {
                t.elapsed() >= Duration::from_secs(u64::from(self.rc.ring_seconds))
            });
            if spaced {
                self.last_fault_dump = Some(Instant::now());
                match self.dump("fault") {
                    Ok(path) => {
                        tracing::warn!(file = %path.display(), "fault: flight recorder dumped")
                    }
                    Err(e) => tracing::error!("fault: flight recorder dump failed: {e}"),
                }
            }
        }
    }

    fn put(&mut self, record: Record) {
        match self.rc.mode {
            RecorderMode::Off => {}
            RecorderMode::Ring => self.keep(record),
            RecorderMode::Continuous => self.write(record),
        }
    }

    /// Ring mode: keep `record`, forget what is older than `ring_seconds` before the newest,
    /// except from the last keyframe at or before that point (where a replay starts).
    fn keep(&mut self, record: Record) {
        let (_, time) = flight_n_time(&record);
        self.ring.push_back((time, record));
        let horizon = time.saturating_sub(u64::from(self.rc.ring_seconds) * 1_000_000_000);
        // The newest keyframe not after the horizon: everything before it can go.
        let cut = self
            .ring
            .iter()
            .enumerate()
            .take_while(|(_, (t, _))| *t <= horizon)
            .filter(|(_, (_, r))| matches!(r, Record::Keyframe(_)))
            .map(|(i, _)| i)
            .last();
        if let Some(cut) = cut {
            self.ring.drain(..cut);
        }
    }

    fn write(&mut self, record: Record) {
        if self.failed {
            return;
        }
        let Some(out) = self.out.as_mut() else {
            // No file before the first keyframe (the loop sends one first).
            return;
        };
        let swapped_in = match &record {
            Record::Event(FlightEvent {
                model_hash: Some(h),
                ..
            }) if !out.attached.contains(h) => Some(*h),
            _ => None,
        };
        if let Some(h) = swapped_in {
            let (_, time) = flight_n_time(&record);
            let bytes = self.model_bytes(&h);
            if let (Some(bytes), Some(out)) = (bytes, self.out.as_mut())
                && let Err(e) = attach(out, &h, &bytes, time)
            {
                tracing::error!("flight recorder: {e}");
            }
        }
        let Some(out) = self.out.as_mut() else {
            return;
        };
        let result = out.writer.write(&record).and_then(|()| {
            if out.last_flush.elapsed() >= Duration::from_secs(1) {
                out.last_flush = Instant::now();
                out.writer.flush()
            } else {
                Ok(())
            }
        });
        out.bytes += approx_size(&record);
        if let Err(e) = result {
            tracing::error!("flight recorder: writing stopped: {e}");
            self.failed = true;
        }
        if out.bytes >= u64::from(self.rc.max_file_mb) << 20 {
            // Rotate at the next keyframe, which the loop sends now.
            self.want_keyframe.store(true, Ordering::Relaxed);
        }
    }

    /// The serialised model of hash `h`: the control thread sends a model before the loop swaps
    /// to it, so one not seen yet is in the channel.
    fn model_bytes(&mut self, h: &[u8; 32]) -> Option<Arc<Vec<u8>>> {
        if !self.models.contains_key(h) {
            self.receive_models();
        }
        self.models.get(h).cloned()
    }

    fn new_file(&mut self, name: String) -> Result<Out, String> {
        let path = self.rc.dir.join(name);
        let writer = Writer::create(&path, &self.header).map_err(|e| e.to_string())?;
        // What the robot saw and did is the operator's: owner-only, like the shared memory.
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
                .map_err(|e| format!("{}: {e}", path.display()))?;
        }
        let mut out = Out {
            path,
            writer,
            attached: Vec::new(),
            bytes: 0,
            last_flush: Instant::now(),
        };
        if let Some(h) = self.current_model
            && let Some(bytes) = self.model_bytes(&h)
        {
            attach(&mut out, &h, &bytes, monotonic_ns())?;
        }
        Ok(out)
    }

    /// Continuous: close the current file, open the next (and delete the oldest beyond
    /// `max_files`).
    fn rotate(&mut self) {
        if let Some(out) = self.out.take() {
            let path = out.path.clone();
            if let Err(e) = out.writer.finish() {
                tracing::error!(file = %path.display(), "flight recording not finished: {e}");
            }
        }
        let name = format!("flight-{}-{:04}.mcap", unix_seconds(), self.file_index);
        self.file_index += 1;
        match self.new_file(name) {
            Ok(out) => {
                tracing::info!(file = %out.path.display(), "flight recorder: new file");
                self.files.push_back(out.path.clone());
                self.out = Some(out);
                self.failed = false;
            }
            Err(e) => {
                tracing::error!("flight recorder: cannot start a file: {e}");
                self.failed = true;
            }
        }
        self.keep_newest();
    }

    /// Delete the oldest of this run's files beyond `max_files` (continuous files, or dumps:
    /// so that neither a long run nor a client asking for dumps again and again fills the disk).
    fn keep_newest(&mut self) {
        while self.files.len() > self.rc.max_files as usize {
            if let Some(old) = self.files.pop_front() {
                let _ = std::fs::remove_file(&old);
            }
        }
    }

    /// Ring: write the ring to a new file; continuous: flush the current one.
    fn dump(&mut self, why: &str) -> Result<PathBuf, String> {
        match self.rc.mode {
            RecorderMode::Off => Err("the flight recorder is off".into()),
            RecorderMode::Continuous => {
                let out = self
                    .out
                    .as_mut()
                    .ok_or("the flight recorder has no file open yet (no cycle so far)")?;
                out.writer.flush().map_err(|e| e.to_string())?;
                out.last_flush = Instant::now();
                Ok(out.path.clone())
            }
            RecorderMode::Ring => {
                let first_model = self.ring.iter().find_map(|(_, r)| match r {
                    Record::Keyframe(k) => Some(k.model_hash),
                    _ => None,
                });
                let Some(first_model) = first_model else {
                    return Err("the ring holds no keyframe yet (no cycle so far)".into());
                };
                let saved = self.current_model;
                self.current_model = first_model;
                // The index keeps two dumps in one second apart.
                let name = format!("dump-{}-{:04}-{why}.mcap", unix_seconds(), self.file_index);
                self.file_index += 1;
                let out = self.new_file(name);
                self.current_model = saved;
                let mut out = out?;
                for (_, r) in &self.ring {
                    if let Record::Event(FlightEvent {
                        model_hash: Some(h),
                        ..
                    }) = r
                        && !out.attached.contains(h)
                        && let Some(bytes) = self.models.get(h)
                    {
                        attach(&mut out, h, bytes, flight_n_time(r).1)?;
                    }
                    out.writer.write(r).map_err(|e| e.to_string())?;
                }
                let path = out.path.clone();
                out.writer.finish().map_err(|e| e.to_string())?;
                self.files.push_back(path.clone());
                self.keep_newest();
                Ok(path)
            }
        }
    }
}

/// Attach the model `h` to `out` (once per file).
fn attach(out: &mut Out, h: &[u8; 32], bytes: &[u8], time: u64) -> Result<(), String> {
    out.writer
        .attach(
            &model_attachment_name(h),
            "application/octet-stream",
            time,
            bytes,
        )
        .map_err(|e| e.to_string())?;
    out.attached.push(*h);
    Ok(())
}

fn unix_seconds() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// Rough JSON size of a record, for the file size cap (the writer compresses about 2.4x).
fn approx_size(r: &Record) -> u64 {
    match r {
        Record::Cycle(_) => 1200,
        Record::Keyframe(_) => 14_000,
        _ => 200,
    }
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
    }
}
