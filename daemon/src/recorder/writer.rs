//! The flight recorder's writer thread: drains the rings, turns the records into JSON and writes
//! the MCAP files (continuous, or the ring dumped on a fault or a request).

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender};
use std::time::{Duration, Instant};

use rtrb::Consumer;
use tactile_config::{RecorderMode, RecorderSection};
use tactile_ipc::ServoStateCode;
use tactile_ipc::clock::monotonic_ns;
use tactile_recording::{
    FlightCycle, FlightEvent, FlightEventKind, Header, Record, Writer, model_attachment_name,
};

use super::*;

/// An open continuous file.
pub(super) struct Out {
    pub(super) path: PathBuf,
    pub(super) writer: Writer<std::io::BufWriter<std::fs::File>>,
    /// Models attached to this file.
    pub(super) attached: Vec<[u8; 32]>,
    /// Bytes written (approximately: JSON before compression).
    pub(super) bytes: u64,
    pub(super) last_flush: Instant,
}

pub(super) struct WriterState {
    pub(super) rc: RecorderSection,
    pub(super) header: Header,
    pub(super) items: Consumer<Item>,
    pub(super) keyframes: Consumer<KeyItem>,
    pub(super) from_control: Receiver<ToWriter>,
    pub(super) want_keyframe: Arc<AtomicBool>,
    /// Every model the loop may have run, serialised, by hash.
    pub(super) models: HashMap<[u8; 32], Arc<Vec<u8>>>,
    pub(super) out: Option<Out>,
    pub(super) file_index: u32,
    pub(super) files: VecDeque<PathBuf>,
    /// Ring mode: the records of the last `ring_seconds`, from a keyframe, with their time.
    pub(super) ring: VecDeque<(u64, Record)>,
    pub(super) last_n: Option<u64>,
    pub(super) last_state: Option<u32>,
    pub(super) last_fault_dump: Option<Instant>,
    /// The model in use as of the last record (a keyframe's or a swap's).
    pub(super) current_model: Option<[u8; 32]>,
    /// Dump requests that came while writing.
    pub(super) pending_dumps: Vec<Sender<Result<PathBuf, RecorderError>>>,
    pub(super) failed: bool,
}

impl WriterState {
    pub(super) fn run(mut self, stop: &AtomicBool) {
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
    pub(super) fn control_messages(&mut self) {
        self.receive_models();
        for reply in std::mem::take(&mut self.pending_dumps) {
            let _ = reply.send(self.dump("request"));
        }
    }

    /// The models among the control thread's messages (dump requests wait in `pending_dumps`:
    /// this runs in the middle of writing, where a dump cannot).
    pub(super) fn receive_models(&mut self) {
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
    pub(super) fn drain(&mut self) {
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

    pub(super) fn keyframe(&mut self, k: KeyItem) {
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
    pub(super) fn record_of(&mut self, item: Item) -> Option<Record> {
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
    pub(super) fn take(&mut self, record: Record) {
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

    pub(super) fn put(&mut self, record: Record) {
        match self.rc.mode {
            RecorderMode::Off => {}
            RecorderMode::Ring => self.keep(record),
            RecorderMode::Continuous => self.write(record),
        }
    }

    /// Ring mode: keep `record`, forget what is older than `ring_seconds` before the newest,
    /// except from the last keyframe at or before that point (where a replay starts).
    pub(super) fn keep(&mut self, record: Record) {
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

    pub(super) fn write(&mut self, record: Record) {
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
    pub(super) fn model_bytes(&mut self, h: &[u8; 32]) -> Option<Arc<Vec<u8>>> {
        if !self.models.contains_key(h) {
            self.receive_models();
        }
        self.models.get(h).cloned()
    }

    pub(super) fn new_file(&mut self, name: String) -> Result<Out, RecorderError> {
        let path = self.rc.dir.join(name);
        let writer = Writer::create(&path, &self.header)?;
        // What the robot saw and did is the operator's: owner-only, like the shared memory.
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).map_err(
                |error| RecorderError::Permissions {
                    path: path.clone(),
                    error,
                },
            )?;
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
    pub(super) fn rotate(&mut self) {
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
    pub(super) fn keep_newest(&mut self) {
        while self.files.len() > self.rc.max_files as usize {
            if let Some(old) = self.files.pop_front() {
                let _ = std::fs::remove_file(&old);
            }
        }
    }

    /// Ring: write the ring to a new file; continuous: flush the current one.
    pub(super) fn dump(&mut self, why: &str) -> Result<PathBuf, RecorderError> {
        match self.rc.mode {
            RecorderMode::Off => Err(RecorderError::Off),
            RecorderMode::Continuous => {
                let out = self.out.as_mut().ok_or(RecorderError::NoFile)?;
                out.writer.flush()?;
                out.last_flush = Instant::now();
                Ok(out.path.clone())
            }
            RecorderMode::Ring => {
                let first_model = self.ring.iter().find_map(|(_, r)| match r {
                    Record::Keyframe(k) => Some(k.model_hash),
                    _ => None,
                });
                let Some(first_model) = first_model else {
                    return Err(RecorderError::NoKeyframe);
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
                    out.writer.write(r)?;
                }
                let path = out.path.clone();
                out.writer.finish()?;
                self.files.push_back(path.clone());
                self.keep_newest();
                Ok(path)
            }
        }
    }
}

/// Attach the model `h` to `out` (once per file).
pub(super) fn attach(
    out: &mut Out,
    h: &[u8; 32],
    bytes: &[u8],
    time: u64,
) -> Result<(), RecorderError> {
    out.writer.attach(
        &model_attachment_name(h),
        "application/octet-stream",
        time,
        bytes,
    )?;
    out.attached.push(*h);
    Ok(())
}

pub(super) fn unix_seconds() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// Rough JSON size of a record, for the file size cap (the writer compresses about 2.4x).
pub(super) fn approx_size(r: &Record) -> u64 {
    match r {
        Record::Cycle(_) => 1200,
        Record::Keyframe(_) => 14_000,
        _ => 200,
    }
}
