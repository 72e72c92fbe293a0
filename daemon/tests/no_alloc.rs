//! The real-time path's own code allocates nothing: a counting global allocator around many turns
//! of the loop over real iceoryx2 shared memory (a driver in this process publishes samples and
//! robot states; the loop serves them, servoing toward a target with a model loaded, and swaps the
//! model mid-run). Locks are not used by the loop's code; the only blocking call on its path is
//! the wait for the next sample.
//!
//! One allocation per published message is iceoryx2's, not ours: in 0.10 every `loan` (and so
//! every `send_copy`) creates a 48-byte reference-counted `ChunkMutSharedState`
//! (`iceoryx2/src/sample_mut_uninit.rs`), freed when the sample is sent; no publisher API avoids
//! it (upstream's allocator integration, eclipse-iceoryx/iceoryx2#1833, is not released). The
//! test therefore counts exactly: allocations must equal the messages the loop published (two
//! per turn: twist and status), so any allocation of the daemon's own code fails it.
//!
//! The same with the flight recorder on: the loop's records go into its pre-allocated queue
//! and nothing more is allocated on the loop's thread (the writer thread allocates as it
//! likes). The allocator counts on the thread that runs the turns only.

mod common;
use common::Push as _;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::port::update_connections::UpdateConnections;
use tactile_core::Latent;
use tactile_core::dynamics::DynamicsKind;

use tactile_core::testing::random_model;
use tactile_daemon::rt::{
    RtPorts, RtSettings, Schedule, StreamWake, Turn, WaitMode, wait_scheduled,
};
use tactile_daemon::shared::Cmd;
use tactile_ipc::*;

#[global_allocator]
static GLOBAL: tactile_core::testing::CountingAlloc = tactile_core::testing::CountingAlloc;

#[test]
fn the_loop_allocates_nothing_of_its_own_per_turn() {
    turns_allocate_only_iceoryx2s("test-daemon/noalloc", None);
}

#[test]
fn the_loop_allocates_nothing_with_the_flight_recorder_on() {
    let dir = tempfile::tempdir().expect("tmp");
    let stop = Arc::new(AtomicBool::new(false));
    let recorder = recorder_into(dir.path(), 10_000_000, 15_000_000, &stop);
    let control = recorder.control;
    turns_allocate_only_iceoryx2s("test-daemon/noalloc-rec", Some((recorder.tx, &control)));
    stop.store(true, Ordering::Relaxed);
    recorder.writer.join().expect("writer");
    assert_eq!(control.dropped(), 0, "records dropped");
    // What was recorded replays bit for bit.
    let report = replay_the_recording(dir.path());
    assert_eq!(report.cycles_replayed, 700, "{report:?}");
    assert!(report.keyframes_checked >= 10, "{report:?}");
}

/// A continuous flight recorder into `dir` (a keyframe every 50 cycles), for a loop with this
/// period and deadline.
fn recorder_into(
    dir: &std::path::Path,
    period_ns: u64,
    deadline_ns: u64,
    stop: &Arc<AtomicBool>,
) -> tactile_daemon::recorder::Recorder {
    let mut cfg = tactile_config::DaemonConfig::default();
    cfg.recorder.mode = tactile_config::RecorderMode::Continuous;
    cfg.recorder.dir = dir.to_owned();
    cfg.recorder.keyframe_every = 50;
    let rules = tactile_daemon::machine::Rules {
        period_ns,
        deadline_ns,
        ..common::rules(&common::settings())
    };
    tactile_daemon::recorder::spawn(&cfg, rules, Arc::clone(stop)).expect("recorder")
}

/// Replay the recording in `dir`, which must be bit-identical.
fn replay_the_recording(dir: &std::path::Path) -> tactile_daemon::replay::ReplayReport {
    let file = std::fs::read_dir(dir)
        .expect("dir")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("a recording");
    let (report, _) = tactile_daemon::replay::replay(&file, None).expect("replay");
    assert!(report.identical(), "{report:?}");
    report
}

/// Each wait mode, as the loop calls it, allocates nothing: neither when the sample is there, nor
/// when it comes while waiting, nor when the deadline passes with none. (The turns above run
/// with samples already published, so their wait returns at once; this one waits.)
#[test]
fn every_wait_mode_allocates_nothing_whether_the_sample_comes_or_not() {
    use std::sync::mpsc;
    use tactile_ipc::services::{self, Access::OpenOrCreate};
    let names = ServiceNames::unique("test-daemon/noalloc-wait").expect("prefix");
    let node = tactile_ipc::services::node().expect("node");
    let subscriber =
        services::subscriber::<tactile_ipc::TactileSample>(&node, &names, OpenOrCreate)
            .expect("sub");
    let listener =
        StreamWake::open(&services::tactile_wake(&node, &names, OpenOrCreate).expect("event"))
            .expect("listener");
    // The driver, the samples' one publisher, on its own thread (ports are not `Send`): asked
    // for sample `seq` after `delay`, it sends it then (and says so), while this thread waits
    // or not.
    let (ask, asked) = mpsc::channel::<(u64, u64)>();
    let (sent, sent_rx) = mpsc::channel::<()>();
    let driver = {
        let names = names.clone();
        std::thread::spawn(move || {
            let node = tactile_ipc::services::node().expect("node");
            let publisher =
                services::publisher::<tactile_ipc::TactileSample>(&node, &names, OpenOrCreate)
                    .expect("pub");
            let notifier = services::notifier(
                &node,
                &names,
                tactile_ipc::services::Event::TactileWake,
                OpenOrCreate,
            )
            .expect("notifier");
            while let Ok((seq, delay_ms)) = asked.recv() {
                std::thread::sleep(std::time::Duration::from_millis(delay_ms));
                publisher.update_connections().expect("connections");
                publisher
                    .send_copy(TactileSample {
                        seq,
                        timestamp_ns: clock::monotonic_ns(),
                        counts: [2500; N_ELECTRODES],
                        _reserved: 0,
                    })
                    .expect("send");
                notifier.notify().expect("notify");
                let _ = sent.send(());
            }
        })
    };
    let receive = || subscriber.receive().map(|s| s.map(|s| s.seq));
    let period = 4_000_000;
    let lead = 500_000;
    let mut seq = 0;
    for mode in WaitMode::ALL {
        let mut schedule = Schedule::new(mode, period, lead);
        for round in 0..3 {
            // There already (its event pending: returned at once); it comes while waiting,
            // before it is due (the schedule says 4 ms, it comes in 1); it comes on time (the
            // poll finds it, the loop's own notification held; or, the driver's thread late,
            // the event wait after). The first round fills iceoryx2's tables.
            for (delay_ms, when) in [(0, "there"), (1, "early"), (4, "on time")] {
                ask.send((seq, delay_ms)).expect("ask");
                if delay_ms == 0 {
                    sent_rx.recv().expect("sent");
                }
                let last = clock::monotonic_ns();
                let before = tactile_core::testing::allocations();
                let got = wait_scheduled(
                    &mut schedule,
                    &listener,
                    receive,
                    || {},
                    last,
                    last + 50 * period,
                );
                let after = tactile_core::testing::allocations();
                assert_eq!(got.expect("wait"), Some(seq), "{mode:?}, {when}");
                if delay_ms > 0 {
                    sent_rx.recv().expect("sent");
                }
                if round > 0 {
                    assert_eq!(
                        after, before,
                        "{mode:?}: allocations in a wait with the sample {when}"
                    );
                }
                seq += 1;
            }
            // None comes: the deadline passes (1.5 periods after the last stamp).
            let last = clock::monotonic_ns();
            let deadline = last + period * 3 / 2;
            let before = tactile_core::testing::allocations();
            let got = wait_scheduled(&mut schedule, &listener, receive, || {}, last, deadline);
            let after = tactile_core::testing::allocations();
            assert_eq!(got.expect("wait"), None, "{mode:?}");
            assert!(
                clock::monotonic_ns() >= deadline,
                "{mode:?} returned before its deadline"
            );
            if round > 0 {
                assert_eq!(
                    after, before,
                    "{mode:?}: allocations in a wait that timed out"
                );
            }
        }
    }
    drop(ask);
    driver.join().expect("the driver thread");
}

fn turns_allocate_only_iceoryx2s(
    prefix: &str,
    recorder: Option<(
        tactile_daemon::recorder::FlightTx,
        &tactile_daemon::recorder::FlightControl,
    )>,
) {
    let names = ServiceNames::unique(prefix).expect("prefix");
    let node = tactile_ipc::services::node().expect("node");
    let samples = tactile_ipc::services::publisher::<tactile_ipc::TactileSample>(
        &node,
        &names,
        tactile_ipc::services::Access::OpenOrCreate,
    )
    .expect("pub");
    let states = tactile_ipc::services::publisher::<tactile_ipc::RobotState>(
        &node,
        &names,
        tactile_ipc::services::Access::OpenOrCreate,
    )
    .expect("pub");
    let twists = tactile_ipc::services::subscriber::<tactile_ipc::TwistCommand>(
        &node,
        &names,
        tactile_ipc::services::Access::OpenOrCreate,
    )
    .expect("sub");

    let ports = RtPorts::open(&names).expect("ports");
    let model = random_model(3, DynamicsKind::NonLinear);
    let hash = model.content_hash();
    let (mut rt, mut ends) = common::rt(
        ports,
        common::settings(),
        Some((Box::new(model.clone()), hash)),
    );
    let (flight_tx, control) = match recorder {
        Some((tx, control)) => (Some(tx), Some(control)),
        None => (None, None),
    };
    if let (Some(tx), Some(control)) = (flight_tx, control) {
        control.model(hash, &model);
        rt = rt.with_recorder(tx);
    }
    ends.push(Cmd::SetTarget(Latent::new(0.1, -0.1, 0.5)));
    ends.push(Cmd::Enable(true));
    samples.update_connections().expect("connections");
    states.update_connections().expect("connections");

    let mut allocs_in_turns = 0;
    let mut frees_in_turns = 0;
    let mut measured = 0u64;
    let mut states_seen = [0usize; 5];
    let total = 700u64;
    let (mut retares, mut failed) = (0, 0);
    // Ten times the real rate (a turn per millisecond) at most: the flight recorder's writer
    // drains every 10 ms, and optimised turns would outrun it by far.
    let began = std::time::Instant::now();
    for k in 0..total {
        let due = began + std::time::Duration::from_millis(k);
        if let Some(wait) = due.checked_duration_since(std::time::Instant::now()) {
            std::thread::sleep(wait);
        }
        // A contact that presses and slides after the calibration, with a little noise; from
        // sample 100 electrode 4 sticks (the watch finds it, the loop fills it in); from 550
        // the finger is off contact (the loop re-tares).
        let mut counts = [2500u16; N_ELECTRODES];
        for (i, c) in counts.iter_mut().enumerate() {
            let noise = ((k * 7 + i as u64 * 13) % 5) as f64;
            let dip = if (5..550).contains(&k) {
                let centre = 9.0 + 6.0 * (0.02 * k as f64).sin();
                150.0 * (-((i as f64 - centre) / 3.0).powi(2)).exp()
            } else {
                0.0
            };
            *c = (2500.0 + noise - dip) as u16;
        }
        if k >= 100 {
            counts[3] = 2433;
        }
        let ts = 1_000_000_000 + k * 10_000_000;
        common::publish(&states, &samples, k, ts, counts);
        if k == 550 {
            // The finger lifted, the servo disabled, as a user does between targets (servoing,
            // the loop takes no baseline heavier than the one in use, and the random model's
            // fill-in of the stuck electrode may read so).
            ends.push(Cmd::Enable(false));
        }
        if k == 300 {
            // A model swap mid-run: the new box is made here, the old one comes back to be freed.
            let m = random_model(4, DynamicsKind::NonLinear);
            let h = m.content_hash();
            if let Some(control) = control {
                control.model(h, &m);
            }
            ends.push(Cmd::SwapModel(Box::new(m), h));
            ends.push(Cmd::SetTarget(Latent::new(0.0, 0.0, 0.5)));
        }
        let before = tactile_core::testing::allocations();
        let turn = rt.turn().expect("turn");
        let after = tactile_core::testing::allocations();
        // The first turns connect ports and fill iceoryx2's internal tables.
        if k >= 20 {
            allocs_in_turns += after.0 - before.0;
            frees_in_turns += after.1 - before.1;
            measured += 1;
        }
        assert_eq!(turn, Turn::Cycle, "turn {k}");
        while let Ok(r) = ends.reports.pop() {
            states_seen[r.state as usize] += 1;
            (retares, failed) = (r.retares, r.failed_electrodes);
        }
        while let Ok(old) = ends.garbage.pop() {
            drop(old);
        }
        while twists.receive().expect("twist").is_some() {}
    }
    // Exactly iceoryx2's one per published message (twist + status per turn), nothing of ours;
    // the replaced model is freed by the test (the control thread's role), not in the turn.
    assert_eq!(
        allocs_in_turns,
        2 * measured,
        "allocations in {measured} turns beyond iceoryx2's one per published message"
    );
    assert_eq!(frees_in_turns, 2 * measured, "frees in {measured} turns");
    // The loop really servoed (not only idled) on the way.
    assert!(
        states_seen[ServoStateCode::Servoing as usize]
            + states_seen[ServoStateCode::TargetReached as usize]
            > 100,
        "{states_seen:?}"
    );
    // And watched the sensor: the stuck electrode found, the offsets re-tared off contact.
    assert_eq!(failed, 1 << 3);
    assert!(retares >= 1);
}

/// The loop waiting for its samples as it does live (hybrid wait, stamps on this clock, a
/// driver thread publishing every 4 ms): the twist loaned while it polls is the one it sends,
/// so its turns still allocate exactly iceoryx2's one per message published, whether the
/// sample came while it polled (the loan made early) or before it woke (made on sending).
/// What it did, with NJ's part of each step computed while it waited, is recorded and replays
/// bit for bit (a replay never waits: it computes that part in the step).
#[test]
fn a_waiting_loop_loans_only_the_twists_it_sends() {
    use tactile_ipc::services::{self, Access::OpenOrCreate};
    let names = ServiceNames::unique("test-daemon/noalloc-live").expect("prefix");
    let dir = tempfile::tempdir().expect("tmp");
    let recorder_stop = Arc::new(AtomicBool::new(false));
    let recorder = recorder_into(dir.path(), 4_000_000, 12_000_000, &recorder_stop);
    let ports = RtPorts::open(&names).expect("ports");
    let node = services::node().expect("node");
    let twists = services::subscriber::<tactile_ipc::TwistCommand>(&node, &names, OpenOrCreate)
        .expect("sub");
    let period = 4_000_000u64;
    let stop = Arc::new(AtomicBool::new(false));
    let driver = {
        let (names, stop) = (names.clone(), Arc::clone(&stop));
        std::thread::spawn(move || {
            let node = services::node().expect("node");
            let samples =
                services::publisher::<tactile_ipc::TactileSample>(&node, &names, OpenOrCreate)
                    .expect("pub");
            let wake = services::notifier(
                &node,
                &names,
                tactile_ipc::services::Event::TactileWake,
                OpenOrCreate,
            )
            .expect("notifier");
            let states =
                services::publisher::<tactile_ipc::RobotState>(&node, &names, OpenOrCreate)
                    .expect("pub");
            let start = clock::monotonic_ns();
            let mut k = 0u64;
            while !stop.load(Ordering::Relaxed) {
                let slot = start + k * period;
                while clock::monotonic_ns() < slot {
                    std::thread::sleep(std::time::Duration::from_micros(200));
                }
                let _ = samples.update_connections();
                let _ = states.update_connections();
                let ts = clock::monotonic_ns();
                let mut counts = [2500u16; N_ELECTRODES];
                if k >= 5 {
                    for c in counts.iter_mut().take(8) {
                        *c = 2350;
                    }
                }
                common::publish(&states, &samples, k, ts, counts);
                wake.notify().expect("notify");
                k += 1;
            }
        })
    };
    let set = RtSettings {
        period_ns: period,
        deadline_ns: 3 * period,
        wait: WaitMode::Hybrid,
        wake_lead_ns: 1_000_000,
        ..common::settings()
    };
    let model = random_model(3, DynamicsKind::NonLinear);
    let hash = model.content_hash();
    recorder.control.model(hash, &model);
    let (rt, mut ends) = common::rt(ports, set, Some((Box::new(model), hash)));
    let mut rt = rt.with_recorder(recorder.tx);
    for c in [
        Cmd::SetTarget(Latent::new(0.1, -0.1, 0.5)),
        Cmd::Enable(true),
    ] {
        ends.push(c);
    }
    let (mut allocs, mut measured, mut published, mut servoing) = (0, 0u64, 0u64, 0u64);
    for k in 0..300 {
        let before = tactile_core::testing::allocations();
        let turn = rt.turn().expect("turn");
        let after = tactile_core::testing::allocations();
        let mut reports = 0;
        while let Ok(r) = ends.reports.pop() {
            reports += 1;
            servoing += u64::from(r.state == ServoStateCode::Servoing as u32);
        }
        // The first turns connect ports and fill iceoryx2's internal tables.
        if k >= 30 && turn == Turn::Cycle {
            allocs += after.0 - before.0;
            measured += 1;
            // A cycle publishes its twist and its status (status_every = 1).
            published += 2 * reports;
        }
        while twists.receive().expect("twist").is_some() {}
    }
    stop.store(true, Ordering::Relaxed);
    driver.join().expect("the driver thread");
    drop(rt);
    recorder_stop.store(true, Ordering::Relaxed);
    recorder.writer.join().expect("writer");
    assert!(measured > 200, "only {measured} cycles");
    assert_eq!(
        allocs, published,
        "allocations in {measured} waiting turns beyond iceoryx2's one per published message"
    );
    assert!(servoing > 200, "only {servoing} servoing cycles");
    let report = replay_the_recording(dir.path());
    assert!(report.cycles_replayed > 200, "{report:?}");
}
