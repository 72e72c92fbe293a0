//! The flight recorder's writer: continuous files rotate at their size cap and the oldest are
//! deleted, each file replays by itself; a queue that overflows drops records, counts them, and
//! the replay resumes at the next keyframe; the ring keeps the last `ring_seconds` and is dumped
//! on request and on entering the fault state, and each dump replays bit for bit.
//!
//! The loop is driven here as `Rt` drives it (a keyframe before each turn, commands recorded
//! before they are applied, each cycle after it is answered), on the same [`Machine`], without
//! iceoryx2: the end-to-end tests with the real daemon are in `tests/tests/flight_recorder.rs`.

mod common;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tactile_config::{DaemonConfig, RecorderMode};
use tactile_core::Latent;
use tactile_core::dynamics::DynamicsKind;
use tactile_core::servo::ServoParams;
use tactile_core::testing::random_model;
use tactile_daemon::machine::{Machine, Rules};
use tactile_daemon::recorder::{FlightControl, FlightTx, Recorder, spawn};
use tactile_daemon::replay::replay;
use tactile_daemon::shared::Cmd;
use tactile_ipc::N_ELECTRODES;

fn rules() -> Rules {
    common::rules(&common::settings())
}

fn config(dir: &Path, mode: RecorderMode, edit: impl FnOnce(&mut DaemonConfig)) -> DaemonConfig {
    let mut cfg = DaemonConfig::default();
    cfg.recorder.mode = mode;
    cfg.recorder.dir = dir.to_owned();
    edit(&mut cfg);
    cfg
}

/// A loop as `Rt` runs it, over a [`Machine`] and the recorder's queue.
struct Loop {
    machine: Machine,
    tx: FlightTx,
    k: u64,
}

impl Loop {
    fn new(control: &FlightControl, tx: FlightTx) -> Self {
        let model = random_model(11, DynamicsKind::NonLinear);
        let hash = model.content_hash();
        control.model(hash, &model);
        let mut l = Self {
            machine: Machine::new(
                rules(),
                ServoParams::default(),
                Some((Box::new(model), hash)),
                5,
            ),
            tx,
            k: 0,
        };
        l.command(Cmd::SetTarget(Latent::new(0.1, -0.1, 0.5)));
        l.command(Cmd::Enable(true));
        l
    }

    fn command(&mut self, cmd: Cmd) {
        self.tx.command(&cmd);
        drop(self.machine.apply(cmd));
    }

    /// One turn with a sample of a contact that presses and slides.
    fn turn(&mut self) {
        let machine = &self.machine;
        self.tx.turn(|| machine.snapshot());
        let k = self.k;
        self.k += 1;
        let mut counts = [2500u16; N_ELECTRODES];
        if k >= 5 {
            for (i, c) in counts.iter_mut().enumerate() {
                let centre = 9.0 + 6.0 * (0.02 * k as f64).sin();
                let dip = 150.0 * (-((i as f64 - centre) / 3.0).powi(2)).exp();
                *c = (2500.0 - dip) as u16;
            }
        }
        let ts = 1_000_000_000 + k * common::PERIOD_NS;
        let robot = common::robot_state(k, ts);
        let sample = common::sample(k, ts, counts);
        let answer = self.machine.cycle(&sample, Some(&robot));
        self.tx.cycle(
            tactile_ipc::clock::monotonic_ns(),
            Some(&sample),
            Some(&robot),
            k,
            &answer,
            self.machine.report(),
        );
    }

    /// A deadline miss.
    fn miss(&mut self) {
        let machine = &self.machine;
        self.tx.turn(|| machine.snapshot());
        let answer = self.machine.miss();
        self.tx.cycle(
            tactile_ipc::clock::monotonic_ns(),
            None,
            None,
            self.k,
            &answer,
            self.machine.report(),
        );
    }
}

/// The recorder of `cfg` started, with a loop feeding it: (the loop, the control thread's end,
/// the writer thread, its stop flag).
fn start(
    cfg: &DaemonConfig,
) -> (
    Loop,
    FlightControl,
    std::thread::JoinHandle<()>,
    Arc<AtomicBool>,
) {
    let stop = Arc::new(AtomicBool::new(false));
    let Recorder {
        tx,
        control,
        writer,
    } = spawn(cfg, rules(), Arc::clone(&stop)).expect("recorder");
    let l = Loop::new(&control, tx);
    (l, control, writer, stop)
}

fn files(dir: &Path, prefix: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("dir")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(prefix) && n.ends_with(".mcap"))
        })
        .collect();
    v.sort();
    v
}

#[test]
fn continuous_files_rotate_at_their_cap_and_each_replays_by_itself() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = config(dir.path(), RecorderMode::Continuous, |c| {
        c.recorder.max_file_mb = 1;
        c.recorder.max_files = 2;
        c.recorder.queue = 16_384;
        // Few keyframes besides those a new file asks for: the 32-slot keyframe ring never
        // fills, however slowly the writer runs on a loaded machine.
        c.recorder.keyframe_every = 2_000;
    });
    let (mut l, control, writer, stop) = start(&cfg);
    // Ten times the real rate (a turn per millisecond), not faster however fast the turns
    // are (an optimised build runs them at hundreds of times it): the writer drains every
    // 10 ms.
    let began = std::time::Instant::now();
    for k in 0..6000u64 {
        l.turn();
        if k % 100 == 0 {
            let due = began + Duration::from_millis(k);
            if let Some(wait) = due.checked_duration_since(std::time::Instant::now()) {
                std::thread::sleep(wait);
            }
        }
    }
    stop.store(true, Ordering::Relaxed);
    writer.join().expect("writer");
    assert_eq!(control.dropped(), 0);

    let kept = files(dir.path(), "flight-");
    assert_eq!(kept.len(), 2, "max_files = 2: {kept:?}");
    // The ones kept are the last: indexes of at least 0002 were written before.
    let last = kept[1].to_string_lossy().into_owned();
    let index: u32 = last[last.len() - 9..last.len() - 5].parse().expect("index");
    assert!(
        index >= 3,
        "about 6000 cycles of ~1.2 kB in 1 MiB files: {kept:?}"
    );
    for (i, f) in kept.iter().enumerate() {
        let (report, _) = replay(f, None).expect("replay");
        assert!(report.identical(), "{f:?}: {report:?}");
        assert_eq!(
            report.skipped, 0,
            "{f:?} starts with a keyframe: {report:?}"
        );
        // A full file holds about 870 cycles; the last one what was left.
        assert!(
            report.cycles_replayed > if i == 0 { 500 } else { 0 },
            "{f:?}: {report:?}"
        );
        let mode = std::fs::metadata(f).expect("meta").permissions();
        assert_eq!(
            std::os::unix::fs::PermissionsExt::mode(&mode) & 0o777,
            0o600,
            "{f:?}"
        );
    }
}

#[test]
fn a_full_queue_drops_records_counts_them_and_the_replay_resumes_at_a_keyframe() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = config(dir.path(), RecorderMode::Continuous, |c| {
        c.recorder.queue = 16;
        c.recorder.keyframe_every = 50;
    });
    let (mut l, control, writer, stop) = start(&cfg);
    // Bursts of 500 cycles, each far more than 16 slots hold between two drains (the writer
    // drains every 10 ms), and a pause after each that lets the writer catch up however busy
    // the machine is: records are dropped in every burst and kept after every pause.
    for _ in 0..6 {
        for _ in 0..500 {
            l.turn();
        }
        std::thread::sleep(Duration::from_millis(40));
    }
    stop.store(true, Ordering::Relaxed);
    writer.join().expect("writer");
    let dropped = control.dropped();
    assert!(dropped > 0, "a 16-record queue fed bursts of 500 cycles");

    let f = &files(dir.path(), "flight-")[0];
    let (report, _) = replay(f, None).expect("replay");
    assert!(report.identical(), "{report:?}");
    assert!(report.gaps > 0, "{report:?}");
    assert!(report.cycles_replayed > 0, "{report:?}");
    assert_eq!(
        report.cycles_replayed + report.skipped,
        report.cycles_recorded,
        "{report:?}"
    );
    let rec = tactile_recording::Recording::read(f).expect("read");
    // The keyframe a full queue refused is taken at the first turn with room, so a replay
    // often resumes without skipping anything. Without the first keyframe after the first
    // gap, it skips the cycles up to the next one and is identical again from there.
    let mut cut = rec.clone();
    let first_gap = cut
        .records
        .iter()
        .position(|r| {
            matches!(r, tactile_recording::Record::Event(e)
                if e.event == tactile_recording::FlightEventKind::Dropped)
        })
        .expect("a gap is noted");
    let key = first_gap
        + cut.records[first_gap..]
            .iter()
            .position(|r| matches!(r, tactile_recording::Record::Keyframe(_)))
            .expect("a keyframe after the gap");
    // The cycles from it to the next keyframe or gap: replayed before, skipped now.
    let lost = cut.records[key + 1..]
        .iter()
        .take_while(|r| match r {
            tactile_recording::Record::Keyframe(_) => false,
            tactile_recording::Record::Event(e) => {
                e.event != tactile_recording::FlightEventKind::Dropped
            }
            _ => true,
        })
        .filter(|r| matches!(r, tactile_recording::Record::Cycle(_)))
        .count() as u64;
    cut.records.remove(key);
    let (cut_report, _) = tactile_daemon::replay::replay_recording(&cut, None).expect("replay");
    assert!(cut_report.identical(), "{cut_report:?}");
    assert_eq!(cut_report.skipped, report.skipped + lost, "{cut_report:?}");
    assert!(cut_report.cycles_replayed > 0, "{cut_report:?}");
    let noted: u64 = rec
        .records
        .iter()
        .filter_map(|r| match r {
            tactile_recording::Record::Event(e)
                if e.event == tactile_recording::FlightEventKind::Dropped =>
            {
                e.count
            }
            _ => None,
        })
        .sum();
    // Every drop is noted in the file (those after the last record written are not: none here,
    // the loop stopped first).
    assert!(
        noted > 0 && noted <= dropped,
        "{noted} noted, {dropped} dropped"
    );
}

#[test]
fn the_ring_keeps_the_last_seconds_and_dumps_on_request_and_on_a_fault() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = config(dir.path(), RecorderMode::Ring, |c| {
        c.recorder.ring_seconds = 1;
        c.recorder.keyframe_every = 20;
    });
    let (mut l, control, writer, stop) = start(&cfg);
    // About 2 s of cycles, 2 ms apart.
    let t0 = std::time::Instant::now();
    while t0.elapsed() < Duration::from_millis(2000) {
        l.turn();
        std::thread::sleep(Duration::from_millis(2));
    }
    let dumped = control.dump(dir.path(), &|| {}).expect("dump");
    let (report, _) = replay(&dumped, None).expect("replay");
    assert!(report.identical(), "{report:?}");
    assert_eq!(report.skipped, 0, "a dump starts at a keyframe: {report:?}");
    let rec = tactile_recording::Recording::read(&dumped).expect("read");
    let times: Vec<u64> = rec
        .records
        .iter()
        .filter_map(|r| match r {
            tactile_recording::Record::Cycle(c) => Some(c.time_ns),
            _ => None,
        })
        .collect();
    let first_cycle = rec.records.iter().find_map(|r| match r {
        tactile_recording::Record::Cycle(c) => Some(c.cycle),
        _ => None,
    });
    assert!(
        first_cycle > Some(1),
        "older cycles were forgotten: {first_cycle:?}"
    );
    let span = times.last().copied().unwrap_or(0) - times.first().copied().unwrap_or(0);
    assert!(
        span >= 1_000_000_000,
        "the ring keeps ring_seconds: {span} ns"
    );

    // Entering the fault state dumps by itself.
    l.miss();
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let fault = loop {
        if let Some(f) = files(dir.path(), "dump-")
            .into_iter()
            .find(|p| p.to_string_lossy().ends_with("-fault.mcap"))
        {
            break f;
        }
        assert!(std::time::Instant::now() < deadline, "no fault dump");
        std::thread::sleep(Duration::from_millis(20));
    };
    stop.store(true, Ordering::Relaxed);
    writer.join().expect("writer");
    let (report, _) = replay(&fault, None).expect("replay");
    assert!(report.identical(), "{report:?}");
    let summary = tactile_recording::Recording::read(&fault).expect("read");
    let last = summary.records.iter().rev().find_map(|r| match r {
        tactile_recording::Record::Cycle(c) => Some(c.clone()),
        _ => None,
    });
    let last = last.expect("cycles");
    assert!(
        last.sample.is_none(),
        "the dump ends with the miss: {last:?}"
    );
    assert_eq!(last.state, tactile_ipc::ServoStateCode::Fault as u32);
}

#[test]
fn the_recorder_refuses_a_directory_it_cannot_write() {
    let dir = tempfile::tempdir().expect("tmp");
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").expect("write");
    let cfg = config(&file.join("sub"), RecorderMode::Ring, |_| {});
    let err = spawn(&cfg, rules(), Arc::new(AtomicBool::new(false)))
        .err()
        .expect("refused")
        .to_string();
    assert!(
        err.contains("recorder.dir") && err.contains("cannot create"),
        "{err}"
    );
}
