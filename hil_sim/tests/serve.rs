//! `tactile-sim run` as a real process over real shared memory: lockstep determinism, the control
//! service, the watchdog and the real-time jitter report. Each test has its own service prefix.

use std::io::Write;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use tactile_ipc::services::{self, Access, Publisher, Subscriber};
use tactile_ipc::*;

fn prefix(test: &str) -> ServiceNames {
    ServiceNames::unique(&format!("test-sim/{test}")).expect("prefix")
}

fn node() -> Node<ipc::Service> {
    tactile_ipc::services::node().expect("node")
}

/// This test's publisher of `T` (it plays the daemon).
fn publisher<T: services::Stream>(node: &Node<ipc::Service>, names: &ServiceNames) -> Publisher<T> {
    services::publisher::<T>(node, names, Access::OpenOrCreate).expect("publisher")
}

/// A subscriber of the simulator's `T`.
fn subscriber<T: services::Stream>(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Subscriber<T> {
    services::subscriber::<T>(node, names, Access::OpenOrCreate).expect("subscriber")
}

/// A test's services' names (under its own prefix), its directory with the simulator's
/// default configuration file, and a node.
fn setup(
    test: &str,
) -> (
    ServiceNames,
    tempfile::TempDir,
    std::path::PathBuf,
    Node<ipc::Service>,
) {
    let names = prefix(test);
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = config(&dir, &names, "");
    (names, dir, cfg, node())
}

/// The control client of the simulator's control service.
type SimClient =
    iceoryx2::port::client::Client<ipc::Service, SimControlRequest, (), SimControlResponse, ()>;

/// What must live as long as a test's simulator: its directory and the test's node.
type Keep = (tempfile::TempDir, Node<ipc::Service>);

/// A simulator running for `seconds` under the test's own prefix, with this test's ends of the
/// arm (it plays the daemon: twists; and watches the robot states), its control client, the
/// child, and what must live as long (the directory, the node).
fn arm(
    test: &str,
    seconds: &str,
) -> (
    Publisher<TwistCommand>,
    Subscriber<RobotState>,
    SimClient,
    Child,
    Keep,
) {
    let (names, dir, cfg, node) = setup(test);
    let twist_pub = publisher::<TwistCommand>(&node, &names);
    let state_sub = subscriber::<RobotState>(&node, &names);
    let client = control_client(&node, &names);
    let child = spawn(&cfg, &["run", "--seconds", seconds]);
    (twist_pub, state_sub, client, child, (dir, node))
}

/// A config file for the simulator under `names`.
fn config(dir: &tempfile::TempDir, names: &ServiceNames, extra: &str) -> std::path::PathBuf {
    let path = dir.path().join("sim.toml");
    let mut f = std::fs::File::create(&path).expect("config");
    writeln!(
        f,
        "[ipc]\nprefix = \"{}\"\n[sim]\nlockstep_timeout_ms = 5000\n{extra}",
        names.prefix()
    )
    .expect("write");
    path
}

fn spawn(cfg: &std::path::Path, args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_tactile-sim"))
        .arg("--config")
        .arg(cfg)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn tactile-sim")
}

fn finish(child: Child) -> String {
    let out = child.wait_with_output().expect("wait");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "tactile-sim failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// Play the daemon in lockstep: answer each sample with a twist that depends on its sequence
/// number, and collect what the simulator sent.
fn lockstep_run(test: &str, samples: u64) -> (Vec<TactileSample>, Vec<RobotState>, String) {
    let names = prefix(test);
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = config(&dir, &names, "mode = \"lockstep\"\nseed = 11");
    let node = node();
    let sample_sub = subscriber::<TactileSample>(&node, &names);
    let state_sub = subscriber::<RobotState>(&node, &names);
    let twist_pub = publisher::<TwistCommand>(&node, &names);
    let n = samples.to_string();
    let child = spawn(&cfg, &["run", "--samples", &n]);
    let mut got = Vec::new();
    let mut states = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut seq = 0u64;
    while (got.len() as u64) < samples {
        assert!(
            Instant::now() < deadline,
            "only {} samples arrived",
            got.len()
        );
        while let Some(s) = state_sub.receive().expect("receive") {
            states.push(*s);
        }
        let Some(s) = sample_sub.receive().expect("receive") else {
            std::thread::sleep(Duration::from_micros(200));
            continue;
        };
        let s = *s;
        got.push(s);
        // Down toward the handle slowly, then roll: a deterministic function of the sample.
        let k = s.seq as f64;
        let twist = [0.0, 0.0, -0.01, 0.2 * (k * 0.05).sin(), 0.0, 0.0];
        twist_pub.update_connections().expect("connections");
        twist_pub
            .send_copy(TwistCommand {
                seq,
                timestamp_ns: s.timestamp_ns,
                sample_seq: s.seq,
                sample_timestamp_ns: s.timestamp_ns,
                twist,
                state: ServoStateCode::Servoing as u32,
                _reserved: 0,
            })
            .expect("send");
        seq += 1;
    }
    let out = finish(child);
    while let Some(s) = state_sub.receive().expect("receive") {
        states.push(*s);
    }
    (got, states, out)
}

#[test]
fn lockstep_runs_are_deterministic() {
    let (a, sa, out_a) = lockstep_run("lockstep-a", 200);
    let (b, sb, out_b) = lockstep_run("lockstep-b", 200);
    assert!(out_a.contains(" 0 lockstep timeouts"), "{out_a}");
    assert!(out_b.contains(" 0 lockstep timeouts"), "{out_b}");
    assert_eq!(a.len(), 200);
    assert_eq!(a, b, "same seed and commands, different samples");
    // Sample time stamps are simulated: exactly one tactile period apart.
    for w in a.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1);
        assert_eq!(w[1].timestamp_ns - w[0].timestamp_ns, 10_000_000);
    }
    let common = sa.len().min(sb.len());
    assert!(common > 500, "{} robot states", common);
    assert_eq!(&sa[..common], &sb[..common]);
    // The commands moved the arm: it rolled and went down.
    let first = sa.first().expect("state");
    let last = &sa[common - 1];
    assert!(
        last.ee_position[2] < first.ee_position[2] - 0.01,
        "{first:?} {last:?}"
    );
}

fn request(
    client: &iceoryx2::port::client::Client<
        ipc::Service,
        SimControlRequest,
        (),
        SimControlResponse,
        (),
    >,
    req: SimControlRequest,
) -> SimControlResponse {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        // A request sent before the simulator's server exists reaches no one: send again until
        // an answer comes (every request of these tests may be repeated).
        let pending = client.send_copy(req).expect("send");
        let retry = Instant::now() + Duration::from_millis(300);
        while Instant::now() < retry {
            if let Some(r) = pending.receive().expect("receive") {
                return *r;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(Instant::now() < deadline, "no answer");
    }
}

fn control_client(node: &Node<ipc::Service>, names: &ServiceNames) -> SimClient {
    tactile_ipc::services::client::<tactile_ipc::services::SimControl>(
        node,
        names,
        tactile_ipc::services::Access::OpenOrCreate,
    )
    .expect("client")
}

#[test]
fn the_control_service_places_refuses_and_reports() {
    let (names, _dir, cfg, node) = setup("control");
    let client = control_client(&node, &names);
    let child = spawn(&cfg, &["run", "--seconds", "2.5"]);

    let status = request(&client, SimControlRequest::new(1, SimControlKind::Status));
    assert_eq!(status.status, ControlStatus::Ok as u32);
    assert_eq!(status.lockstep, 0);

    let mut place = SimControlRequest::new(2, SimControlKind::PlaceContact);
    place.skin_location = [-0.006, 0.3];
    place.force = 2.0;
    let r = request(&client, place);
    assert_eq!(
        r.status,
        ControlStatus::Ok as u32,
        "{:?}",
        r.message.as_str()
    );
    assert_eq!(r.truth.in_contact, 1);
    assert!(
        (r.truth.normal_force - 2.0).abs() < 0.05,
        "{}",
        r.truth.normal_force
    );

    for (kind, set, why) in [
        (SimControlKind::PlaceContact, 0usize, "Force"),
        (SimControlKind::PlacePose, 1, "unreachable"),
        (SimControlKind::PlacePose, 2, "not a rotation"),
        (SimControlKind::RunDemo, 3, "no demonstration"),
    ] {
        let mut req = SimControlRequest::new(3, kind);
        match set {
            0 => {
                req.skin_location = [-0.006, 0.0];
                req.force = -1.0;
            }
            1 => req.position = [3.0, 0.0, 0.5],
            2 => {
                req.position = [0.75, 0.0, 0.6];
                req.rotation[0] = 2.0;
            }
            _ => req.demo = 99,
        }
        let r = request(&client, req);
        assert_eq!(r.status, ControlStatus::Refused as u32, "{why}");
        let msg = r.message.as_str().unwrap_or("");
        assert!(
            msg.to_lowercase().contains(&why.to_lowercase()),
            "{why}: {msg}"
        );
    }
    // A demonstration runs live and can be stopped.
    let mut demo = SimControlRequest::new(6, SimControlKind::RunDemo);
    demo.demo = 3;
    let r = request(&client, demo);
    assert_eq!(
        r.status,
        ControlStatus::Ok as u32,
        "{:?}",
        r.message.as_str()
    );
    assert_eq!(r.demo_running, 1);
    std::thread::sleep(Duration::from_millis(200));
    let r = request(&client, SimControlRequest::new(7, SimControlKind::StopDemo));
    assert_eq!(r.status, ControlStatus::Ok as u32);
    assert_eq!(r.demo_running, 0);
    assert!(r.message.as_str().unwrap_or("").contains("stopped"));

    // Unknown kinds are refused too.
    let mut odd = SimControlRequest::new(4, SimControlKind::Status);
    odd.kind = 77;
    assert_eq!(request(&client, odd).status, ControlStatus::Refused as u32);

    // After a second of real time the jitter of the tactile clock is measured.
    std::thread::sleep(Duration::from_millis(1200));
    let r = request(&client, SimControlRequest::new(5, SimControlKind::Status));
    assert!(r.tactile_samples > 50, "{}", r.tactile_samples);
    assert!(
        r.jitter_ns[2] > 0 && r.jitter_ns[0] <= r.jitter_ns[1] && r.jitter_ns[1] <= r.jitter_ns[2]
    );
    let out = finish(child);
    assert!(out.contains("tactile jitter p50"), "{out}");
}

#[test]
fn the_watchdog_stops_the_arm_when_commands_stop() {
    let (twist_pub, state_sub, client, child, _keep) = arm("watchdog", "2.0");
    let _ = request(&client, SimControlRequest::new(1, SimControlKind::Status));
    // Command upward motion at 100 Hz for 0.3 s, then fall silent.
    for seq in 0..30 {
        twist_pub.update_connections().expect("connections");
        twist_pub
            .send_copy(TwistCommand {
                seq,
                timestamp_ns: clock::monotonic_ns(),
                sample_seq: 0,
                sample_timestamp_ns: 0,
                twist: [0.0, 0.0, 0.02, 0.0, 0.0, 0.0],
                state: ServoStateCode::Servoing as u32,
                _reserved: 0,
            })
            .expect("send");
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(200));
    let r = request(&client, SimControlRequest::new(2, SimControlKind::Status));
    assert!(r.watchdog_trips >= 1, "no watchdog trip");
    // Once stale, the arm stands still.
    let mut last = None;
    while let Some(s) = state_sub.receive().expect("receive") {
        last = Some(*s);
    }
    std::thread::sleep(Duration::from_millis(100));
    let mut moved = 0.0_f64;
    while let Some(s) = state_sub.receive().expect("receive") {
        if let Some(l) = last {
            moved = moved.max((s.ee_position[2] - l.ee_position[2]).abs());
        }
        assert!(s.ee_twist.iter().all(|v| *v == 0.0), "{:?}", s.ee_twist);
    }
    assert!(moved < 1e-9, "arm moved {moved} m after the watchdog");
    let _ = finish(child);
}

/// A metered lockstep run (`sim.start_held`, `SimControlKind::Advance`): nothing before the first
/// grant, exactly the granted samples after each, and the simulator serves control requests
/// while it holds. Nobody answers the samples here, so each waits out a short lockstep timeout.
#[test]
fn a_metered_lockstep_publishes_exactly_the_granted_samples() {
    let names = prefix("metered");
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("sim.toml");
    std::fs::write(
        &path,
        format!(
            "[ipc]\nprefix = \"{}\"\n[sim]\nmode = \"lockstep\"\nlockstep_timeout_ms = 1\n\
             start_held = true\n",
            names.prefix()
        ),
    )
    .expect("config");
    let node = node();
    let sample_sub = subscriber::<TactileSample>(&node, &names);
    let client = control_client(&node, &names);
    let mut child = spawn(&path, &["run"]);
    let count = |sub: &iceoryx2::port::subscriber::Subscriber<ipc::Service, TactileSample, ()>| {
        let mut seqs = Vec::new();
        while let Some(s) = sub.receive().expect("receive") {
            seqs.push(s.seq);
        }
        seqs
    };

    // Held from the start: a status request is answered, and no sample comes.
    let status = request(&client, SimControlRequest::new(1, SimControlKind::Status));
    assert_eq!(status.tactile_samples, 0, "{status:?}");
    std::thread::sleep(Duration::from_millis(300));
    assert!(count(&sample_sub).is_empty());

    let mut seen = Vec::new();
    for (i, n) in [7u32, 1, 20].into_iter().enumerate() {
        let mut req = SimControlRequest::new(10 + i as u64, SimControlKind::Advance);
        req.demo = n;
        let r = request(&client, req);
        assert_eq!(r.status, ControlStatus::Ok as u32, "{r:?}");
        let want = seen.len() + n as usize;
        let deadline = Instant::now() + Duration::from_secs(20);
        while seen.len() < want {
            assert!(Instant::now() < deadline, "only {} samples", seen.len());
            seen.extend(count(&sample_sub));
            std::thread::sleep(Duration::from_millis(2));
        }
        // And then it holds.
        std::thread::sleep(Duration::from_millis(200));
        seen.extend(count(&sample_sub));
        assert_eq!(seen.len(), want, "granted {want} in all");
        let status = request(&client, SimControlRequest::new(1, SimControlKind::Status));
        assert_eq!(status.tactile_samples, want as u64);
    }
    assert_eq!(seen, (0..28).collect::<Vec<u64>>());

    // SIGTERM while holding ends the run cleanly.
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().expect("wait");
    assert!(status.success(), "{status:?}");
}

/// In real time the clock cannot be metered: an advance is refused with the reason.
#[test]
fn advance_is_refused_in_real_time() {
    let (names, _dir, cfg, node) = setup("advance-rt");
    let client = control_client(&node, &names);
    let child = spawn(&cfg, &["run", "--seconds", "1.5"]);
    let mut req = SimControlRequest::new(1, SimControlKind::Advance);
    req.demo = 5;
    let r = request(&client, req);
    assert_eq!(r.status, ControlStatus::Refused as u32);
    assert!(
        r.message.as_str().unwrap_or("").contains("lockstep"),
        "{:?}",
        r.message.as_str()
    );
    finish(child);
}

/// As a real arm's driver, the simulator enforces its own limits whoever commands it
/// (`[arm]`): a command faster than `arm.max_linear_speed` is refused (0.1 m/s moved the finger
/// before), and a jump in velocity is ramped to within `arm.max_linear_accel`.
#[test]
fn commands_beyond_the_arms_limits_are_refused_or_ramped() {
    let (twist_pub, state_sub, client, child, _keep) = arm("arm-limits", "3.0");
    let before = request(&client, SimControlRequest::new(1, SimControlKind::Status));
    let send = |seq: u64, vz: f64| {
        twist_pub.update_connections().expect("connections");
        twist_pub
            .send_copy(TwistCommand {
                seq,
                timestamp_ns: clock::monotonic_ns(),
                sample_seq: 0,
                sample_timestamp_ns: 0,
                twist: [0.0, 0.0, vz, 0.0, 0.0, 0.0],
                state: ServoStateCode::Servoing as u32,
                _reserved: 0,
            })
            .expect("send");
        std::thread::sleep(Duration::from_millis(10));
    };
    // Twice the default speed limit (0.05 m/s), for 0.3 s: refused, the arm does not move.
    for seq in 0..30 {
        send(seq, 0.1);
    }
    let mut fastest = 0.0_f64;
    while let Some(s) = state_sub.receive().expect("receive") {
        fastest = fastest.max(s.ee_twist[2].abs());
    }
    assert!(
        fastest < 1e-9,
        "a command over the speed limit moved the arm at {fastest} m/s"
    );
    // From rest to 0.04 m/s (allowed) at once: followed, but no faster than 2 m/s² allows,
    // 0.0067 m/s more per 300 Hz tick.
    let mut last = 0.0_f64;
    let mut biggest_step = 0.0_f64;
    for seq in 30..60 {
        send(seq, 0.04);
        while let Some(s) = state_sub.receive().expect("receive") {
            let vz = s.ee_twist[2];
            biggest_step = biggest_step.max((vz - last).abs());
            last = vz;
        }
    }
    let after = request(&client, SimControlRequest::new(2, SimControlKind::Status));
    let _ = finish(child);
    assert!(
        (last - 0.04).abs() < 1e-3,
        "the allowed command was not followed: {last} m/s"
    );
    assert!(
        biggest_step <= 2.0 / 300.0 * 1.05,
        "the velocity jumped by {biggest_step} m/s in one tick"
    );
    // The finger moved: 0.3 s at up to 0.04 m/s, not the 50 mm a rogue's 0.1 m/s gave.
    let dz = after.robot.ee_position[2] - before.robot.ee_position[2];
    assert!(dz > 0.0 && dz < 0.015, "moved {dz} m");
}
