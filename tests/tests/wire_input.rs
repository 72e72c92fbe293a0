//! Bad input on the wire (issue 8, item 2): `tactiled` as a process with the shipped model, and a
//! driver in this test feeding it crafted samples and robot states over real iceoryx2 services
//! under a prefix of its own. Each bad input is refused or clamped by the rule in
//! `daemon/src/rt.rs` (docs/RELIABILITY.md has the table), counted in the status, and no command
//! the daemon sends, good input or bad, is non-finite or faster than the configured limits.
//!
//! The samples are stamped on a clock of the test's own (10 ms apart, not the wall clock), so the
//! daemon waits on the event and the test does not depend on the machine's timing.

use std::path::Path;
use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use tactile_bench::script::{Frame, Script};
use tactile_client::Client;
use tactile_ipc::services::Publisher as Pub;
use tactile_ipc::services::Subscriber as Sub;
use tactile_ipc::*;
use tactile_tests::{Proc, workspace_root};

const PERIOD: u64 = 10_000_000;
/// The daemon's default limits (config/daemon.toml).
const MAX_LINEAR: f64 = 0.005;
const MAX_ANGULAR: f64 = 0.3;
const MAX_NORMAL: f64 = 0.002;
const MAX_LINEAR_ACCEL: f64 = 0.2;
const MAX_ANGULAR_ACCEL: f64 = 5.0;

struct Rig {
    names: ServiceNames,
    _daemon: Proc,
    _node: Node<ipc::Service>,
    samples: Pub<TactileSample>,
    wake: iceoryx2::port::notifier::Notifier<ipc::Service>,
    robot: Pub<RobotState>,
    twists: Sub<TwistCommand>,
    status: tactile_tests::system::StatusSub,
    /// Every command received with the `R_e` of its sample's robot state, to check the limits
    /// at the end.
    commands: Vec<(TwistCommand, [f64; 9])>,
}

impl Rig {
    fn start(dir: &Path) -> Self {
        let names = ServiceNames::unique("test-wire").expect("prefix");
        let model = workspace_root().join("models/default.safetensors");
        let cfg = dir.join("daemon.toml");
        std::fs::write(
            &cfg,
            format!(
                "[ipc]\nprefix = \"{}\"\n[model]\npath = \"{}\"\n[servo]\ncalibration_samples = 5\n\
                 [realtime]\nsched_fifo = false\nlock_memory = false\ndeadline_periods = 10\n\
                 wake_lead_us = 0\n",
                names.prefix(),
                model.display()
            ),
        )
        .expect("config");
        let daemon = Proc::spawn("tactiled", &["--config", &cfg.display().to_string()]);
        let node = tactile_tests::system::node();
        let sample_service = tactile_ipc::services::tactile_sample(
            &node,
            &names,
            tactile_ipc::services::Access::OpenOrCreate,
        )
        .expect("sample service");
        let samples = tactile_ipc::services::publisher::<tactile_ipc::TactileSample>(
            &node,
            &names,
            tactile_ipc::services::Access::OpenOrCreate,
        )
        .expect("publisher");
        let wake = tactile_ipc::services::notifier(
            &node,
            &names,
            tactile_ipc::services::Event::TactileWake,
            tactile_ipc::services::Access::OpenOrCreate,
        )
        .expect("notifier");
        let robot = tactile_ipc::services::publisher::<tactile_ipc::RobotState>(
            &node,
            &names,
            tactile_ipc::services::Access::OpenOrCreate,
        )
        .expect("publisher");
        let twist_service = tactile_ipc::services::twist_command(
            &node,
            &names,
            tactile_ipc::services::Access::OpenOrCreate,
        )
        .expect("twist service");
        let twists = tactile_ipc::services::subscriber::<tactile_ipc::TwistCommand>(
            &node,
            &names,
            tactile_ipc::services::Access::OpenOrCreate,
        )
        .expect("subscriber");
        let status = tactile_tests::system::status_sub(&node, &names);
        let deadline = Instant::now() + Duration::from_secs(30);
        // The loop's ports and the control server, which the control thread opens after the
        // loop runs (a client connecting before it exists is told the daemon is not running).
        let serving = || {
            tactile_ipc::services::control(&node, &names, tactile_ipc::services::Access::Open)
                .is_ok_and(|s| s.dynamic_config().number_of_servers() > 0)
        };
        while sample_service.dynamic_config().number_of_subscribers() == 0
            || twist_service.dynamic_config().number_of_publishers() == 0
            || !serving()
        {
            assert!(
                Instant::now() < deadline,
                "tactiled did not open its services in 30 s"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        samples.update_connections().expect("connections");
        robot.update_connections().expect("connections");
        Self {
            names,
            _daemon: daemon,
            _node: node,
            samples,
            wake,
            robot,
            twists,
            status,
            commands: Vec::new(),
        }
    }

    /// Publish `robot` and then the sample (`seq`, `ts`, `counts`); the command answering it and
    /// the status of that cycle.
    fn send(
        &mut self,
        seq: u64,
        ts: u64,
        counts: [u16; N_ELECTRODES],
        robot: RobotState,
    ) -> (TwistCommand, ServoStatus) {
        while self.twists.receive().expect("receive").is_some() {}
        self.robot.send_copy(robot).expect("robot send");
        self.samples
            .send_copy(TactileSample {
                seq,
                timestamp_ns: ts,
                counts,
                _reserved: 0,
            })
            .expect("sample send");
        self.wake.notify().expect("notify");
        let deadline = Instant::now() + Duration::from_secs(10);
        let cmd = loop {
            if let Some(c) = self.twists.receive().expect("receive") {
                if c.sample_seq == seq && c.timestamp_ns > 0 {
                    break *c;
                }
                continue;
            }
            assert!(
                Instant::now() < deadline,
                "no command answered sample {seq}"
            );
            std::thread::sleep(Duration::from_micros(200));
        };
        self.commands.push((cmd, robot.ee_rotation));
        let status =
            tactile_tests::system::wait_status(&self.status, 10, "the status of that cycle", |s| {
                s.sample_seq == seq
            });
        (cmd, status)
    }
}

fn state(frame: &Frame, ts: u64, seq: u64) -> RobotState {
    let mut r = frame.robot;
    r.timestamp_ns = ts;
    r.seq = seq;
    r
}

fn is_zero(c: &TwistCommand) -> bool {
    c.twist.iter().all(|v| *v == 0.0)
}

#[test]
fn every_bad_input_on_the_wire_is_refused_counted_and_bounded() {
    let dir = tempfile::tempdir().expect("tempdir");
    let script = Script::new(10, 60).expect("simulated readings");
    let mut rig = Rig::start(dir.path());
    let t0 = 5_000_000_000u64;
    let mut seq = 0u64;
    let mut ts = t0;
    let next = |seq: &mut u64, ts: &mut u64| {
        *seq += 1;
        *ts += PERIOD;
        (*seq, *ts)
    };

    // Calibration off contact, then a target and servoing in contact.
    for f in &script.off[..6] {
        let (s, t) = next(&mut seq, &mut ts);
        rig.send(s, t, f.counts, state(f, t, s));
    }
    let client = Client::connect(&rig.names, Duration::from_secs(10)).expect("control");
    let mut req = client.new_request(ControlKind::SetTargetReading);
    req.reading = script.target_reading;
    client.request(req).expect("target from a reading");
    client
        .request(client.new_request(ControlKind::Enable))
        .expect("enable");

    // Targets: not finite, or far outside the learned latent range, are refused.
    for latent in [
        [f64::NAN, 0.0, 0.0],
        [0.0, f64::INFINITY, 0.0],
        [1e6, 1e6, 1e6],
    ] {
        let mut req = client.new_request(ControlKind::SetTargetLatent);
        req.latent = latent;
        let resp = client.exchange(req).expect("an answer");
        assert_eq!(
            ControlStatus::from_repr(resp.status),
            Some(ControlStatus::Refused),
            "target {latent:?} accepted"
        );
    }

    // Targets by place (the shipped model carries a place map): not finite, off the
    // demonstrated places or at a pressure not demonstrated there are refused, and the target
    // set before stands (the loop below servoes toward it).
    for place in [
        [f64::NAN, 0.0, f64::NAN],
        [-0.008, f64::INFINITY, f64::NAN],
        [-0.008, 0.35, f64::INFINITY],
        [-0.2, 0.0, f64::NAN],
        [-0.008, 0.35, 1e9],
    ] {
        let mut req = client.new_request(ControlKind::SetTargetPlace);
        req.place = place;
        let resp = client.exchange(req).expect("an answer");
        assert_eq!(
            ControlStatus::from_repr(resp.status),
            Some(ControlStatus::Refused),
            "place {place:?} accepted"
        );
    }

    let mut frames = script.on.iter().cycle();
    let mut good = |rig: &mut Rig, seq: &mut u64, ts: &mut u64| {
        let f = frames.next().expect("frames");
        let (s, t) = next(seq, ts);
        rig.send(s, t, f.counts, state(f, t, s))
    };
    let mut last = None;
    for _ in 0..40 {
        last = Some(good(&mut rig, &mut seq, &mut ts));
    }
    let (cmd, st) = last.expect("cycles");
    assert_eq!(
        ServoStateCode::from_repr(st.state),
        Some(ServoStateCode::Servoing),
        "{st:?}"
    );
    assert!(!is_zero(&cmd), "servoing with zero twist");
    let frame = script.on[0];

    // Counts above 4095: refused, zero twist, counted.
    let before = st.rejected_samples;
    let mut counts = frame.counts;
    counts[3] = 5000;
    let (s, t) = next(&mut seq, &mut ts);
    let (cmd, st) = rig.send(s, t, counts, state(&frame, t, s));
    assert!(is_zero(&cmd), "an out-of-range count was served");
    assert_eq!(st.reason, ServoReason::RejectedSample as u32, "{st:?}");
    assert_eq!(st.rejected_samples, before + 1);
    good(&mut rig, &mut seq, &mut ts);

    // A repeated and a reordered sequence number: refused, counted.
    let (_, st) = good(&mut rig, &mut seq, &mut ts);
    let before = st.rejected_samples;
    ts += PERIOD;
    let (cmd, st) = rig.send(seq, ts, frame.counts, state(&frame, ts, seq));
    assert!(is_zero(&cmd), "a repeated sample was served");
    assert_eq!(st.rejected_samples, before + 1, "{st:?}");
    ts += PERIOD;
    let (cmd, st) = rig.send(seq - 3, ts, frame.counts, state(&frame, ts, seq));
    assert!(is_zero(&cmd), "a reordered sample was served");
    assert_eq!(st.rejected_samples, before + 2, "{st:?}");

    // A gap is counted by the daemon and the sample used.
    seq += 10;
    let (_, st) = good(&mut rig, &mut seq, &mut ts);
    assert_eq!(
        ServoStateCode::from_repr(st.state),
        Some(ServoStateCode::Servoing),
        "{st:?}"
    );

    // R_e not finite, or not a rotation: zero twist and the fault named.
    for (bad, reason) in [
        (f64::NAN, ServoReason::BadRotation),
        (f64::INFINITY, ServoReason::BadRotation),
        (1.01, ServoReason::BadRotation),
    ] {
        let (s, t) = next(&mut seq, &mut ts);
        let mut r = state(&frame, t, s);
        r.ee_rotation[4] *= bad;
        if bad.is_nan() {
            r.ee_rotation[4] = f64::NAN;
        }
        let (cmd, st) = rig.send(s, t, frame.counts, r);
        assert!(is_zero(&cmd), "R_e {bad} was served");
        assert_eq!(st.reason, reason as u32, "R_e {bad}: {st:?}");
        good(&mut rig, &mut seq, &mut ts);
    }

    // A robot state older than the deadline relative to the sample: a miss, zero twist.
    let (_, st) = good(&mut rig, &mut seq, &mut ts);
    let misses = st.deadline_misses;
    let (s, t) = next(&mut seq, &mut ts);
    let (cmd, st) = rig.send(s, t, frame.counts, state(&frame, t - 20 * PERIOD, s));
    assert!(is_zero(&cmd), "a stale robot state was used");
    assert_eq!(st.reason, ServoReason::RobotStateStale as u32, "{st:?}");
    assert_eq!(st.deadline_misses, misses + 1);

    // A burst faster than the rate: the extra sample gets the last command, not a new step.
    for _ in 0..5 {
        good(&mut rig, &mut seq, &mut ts);
    }
    let (cmd, st) = good(&mut rig, &mut seq, &mut ts);
    let before = st.rejected_samples;
    let (s, _) = next(&mut seq, &mut ts);
    ts -= PERIOD - 1_000_000; // 1 ms after the last sample
    let (burst, st) = rig.send(s, ts, script.on[30].counts, state(&frame, ts, s));
    assert_eq!(burst.twist, cmd.twist, "a burst sample was stepped");
    assert_eq!(st.rejected_samples, before + 1, "{st:?}");
    let (_, st) = good(&mut rig, &mut seq, &mut ts);
    assert_eq!(
        ServoStateCode::from_repr(st.state),
        Some(ServoStateCode::Servoing),
        "{st:?}"
    );

    // A second publisher on the sample service (another participant) is refused.
    let other = tactile_tests::system::node();
    let second = tactile_ipc::services::publisher::<tactile_ipc::TactileSample>(
        &other,
        &rig.names,
        tactile_ipc::services::Access::OpenOrCreate,
    );
    let Err(refused) = second else {
        panic!("a second publisher was accepted")
    };
    // The refusal names the service, the port and what to check.
    let text = refused.to_string();
    assert!(
        text.contains(&rig.names.tactile_sample())
            && text.contains("publisher")
            && text.contains("running with this prefix"),
        "{text}"
    );

    // Nothing the daemon commanded was unbounded: speeds, the normal speed (end-effector z) and,
    // into every servoing command from whatever came before it (a fault's zero twist too), the
    // accelerations, in the end-effector frame the limits apply in.
    assert!(rig.commands.len() > 60);
    let ee = |c: &TwistCommand, r: &[f64; 9]| {
        if is_zero(c) {
            // The bad-rotation answers: zero in any frame (their R_e is not one).
            return (nalgebra::Vector3::zeros(), nalgebra::Vector3::zeros());
        }
        let r = nalgebra::Matrix3::from_row_slice(r);
        let v = r.transpose() * nalgebra::Vector3::new(c.twist[0], c.twist[1], c.twist[2]);
        let w = r.transpose() * nalgebra::Vector3::new(c.twist[3], c.twist[4], c.twist[5]);
        (v, w)
    };
    let tol = 1.0 + 1e-9;
    let dt = PERIOD as f64 * 1e-9;
    let mut servoing = 0;
    for (i, (c, r)) in rig.commands.iter().enumerate() {
        assert!(c.twist.iter().all(|v| v.is_finite()), "{c:?}");
        let (v, w) = ee(c, r);
        assert!(
            v.norm() <= MAX_LINEAR * tol,
            "linear speed {} in {c:?}",
            v.norm()
        );
        assert!(
            w.norm() <= MAX_ANGULAR * tol,
            "angular speed {} in {c:?}",
            w.norm()
        );
        assert!(
            v.z.abs() <= MAX_NORMAL * tol,
            "normal speed {} in {c:?}",
            v.z
        );
        if i > 0 && c.state == ServoStateCode::Servoing as u32 {
            servoing += 1;
            let (pc, pr) = &rig.commands[i - 1];
            let (pv, pw) = ee(pc, pr);
            let (dv, dw) = ((v - pv).norm(), (w - pw).norm());
            assert!(
                dv <= MAX_LINEAR_ACCEL * dt * tol + 1e-12,
                "linear step {dv} into {c:?} from {pc:?}"
            );
            assert!(
                dw <= MAX_ANGULAR_ACCEL * dt * tol + 1e-12,
                "angular step {dw} into {c:?} from {pc:?}"
            );
        }
    }
    assert!(servoing > 25, "only {servoing} servoing commands");
}
