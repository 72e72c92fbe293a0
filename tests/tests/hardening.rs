//! The control plane against a second process of the same user (issue 19): no request can hang
//! the daemon's control thread, only the daemon commands the arm and answers its clients, and a
//! rogue process that tries every service of the system is refused or harmless while the daemon
//! keeps serving within its limits. `tactiled` and `tactile-sim` run as real processes; this
//! test process is the second, hostile one. Each test has its own service prefix.

use std::ffi::CString;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use tactile_client::Client;
use tactile_ipc::services::{self, Access::OpenOrCreate};
use tactile_ipc::*;
use tactile_tests::system::{
    node, realtime_configs, start_sim_and_daemon as start, status_sub, wait_status,
};

fn prefix(test: &str) -> ServiceNames {
    ServiceNames::unique(&format!("test-harden/{test}")).expect("prefix")
}

#[allow(clippy::panic)] // a test helper
fn load(client: &Client, path: &str) -> ControlResponse {
    let mut req = client.new_request(ControlKind::LoadModel);
    req.path = FixedText::new(path).expect("fits");
    client
        .exchange(req)
        .unwrap_or_else(|e| panic!("no answer to loading {path}: {e}"))
}

#[test]
fn a_model_path_naming_a_fifo_or_a_device_is_refused_and_the_daemon_keeps_answering() {
    let names = prefix("fifo");
    let dir = tempfile::tempdir().expect("tmp");
    let node = node();
    let status = status_sub(&node, &names);
    let (_sim, mut daemon) = start(dir.path(), &names);
    wait_status(&status, 30, "serving", |s| s.cycles > 30);

    let fifo = dir.path().join("model.fifo");
    let c = CString::new(fifo.to_str().expect("utf8")).expect("path");
    // SAFETY: `c` is a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
    let link = dir.path().join("link.safetensors");
    std::os::unix::fs::symlink(&fifo, &link).expect("symlink");
    // Before, opening the FIFO blocked the control thread until a writer came: every later
    // request timed out and SIGTERM did not end the daemon.
    let client = Client::connect(&names, Duration::from_secs(5)).expect("control");
    for (path, what) in [
        (fifo.to_str().expect("utf8"), "FIFO"),
        (link.to_str().expect("utf8"), "FIFO"),
        ("/dev/zero", "device"),
        (dir.path().to_str().expect("utf8"), "directory"),
    ] {
        let r = load(&client, path);
        assert_eq!(r.status, ControlStatus::Refused as u32, "{path}");
        let msg = r.message.as_str().expect("utf8");
        assert!(msg.contains(what), "{path}: {msg}");
    }
    // The daemon still answers, and a disable still stops the servo.
    let r = client
        .exchange(client.new_request(ControlKind::Disable))
        .expect("disable answered");
    assert_eq!(r.status, ControlStatus::Ok as u32);
    // A target far outside the latent range is refused with a number that fits its field.
    let mut req = client.new_request(ControlKind::SetTargetLatent);
    req.latent = [1e308, 0.0, 0.0];
    let r = client.exchange(req).expect("answered");
    assert_eq!(r.status, ControlStatus::Refused as u32);
    let msg = r.message.as_str().expect("utf8");
    assert!(msg.contains("1.000e308"), "{msg}");
    assert!(!msg.contains("00000000000"), "{msg}");
    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "the daemon did not stop on SIGTERM: {log}");
}

/// A payload of the twist command's name with another size.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::TwistCommand")]
struct WrongSize {
    seq: u64,
    twist: [f64; 6],
}

/// A payload of the twist command's size under another name.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("rogue::Twist")]
struct WrongName {
    bytes: [u64; 11],
}

fn refused<T, E: std::fmt::Debug>(what: &str, r: Result<T, E>) {
    assert!(r.is_err(), "a rogue {what} was accepted");
}

#[test]
fn a_rogue_process_cannot_command_the_arm_answer_clients_or_disturb_the_loop() {
    let names = prefix("rogue");
    let dir = tempfile::tempdir().expect("tmp");
    let node = node();
    let status = status_sub(&node, &names);
    let (_sim, mut daemon) = start(dir.path(), &names);
    wait_status(&status, 30, "serving", |s| s.cycles > 30);
    let rogue = tactile_ipc::services::node().expect("node");

    // Command streams and control services: one writer each, already taken.
    let twist = services::twist_command(&rogue, &names, OpenOrCreate).expect("open");
    refused("twist publisher", twist.publisher_builder().create());
    let twist_wake = services::twist_wake(&rogue, &names, OpenOrCreate).expect("open");
    refused("twist notifier", twist_wake.notifier_builder().create());
    let sample = services::tactile_sample(&rogue, &names, OpenOrCreate).expect("open");
    refused("sample publisher", sample.publisher_builder().create());
    let wake = services::tactile_wake(&rogue, &names, OpenOrCreate).expect("open");
    refused(
        "sample notifier (a notification flood)",
        wake.notifier_builder().create(),
    );
    let robot = services::robot_state(&rogue, &names, OpenOrCreate).expect("open");
    refused("robot state publisher", robot.publisher_builder().create());
    let st = services::servo_status(&rogue, &names, OpenOrCreate).expect("open");
    refused("status publisher", st.publisher_builder().create());
    let readings = services::servo_readings(&rogue, &names, OpenOrCreate).expect("open");
    refused("readings publisher", readings.publisher_builder().create());
    let truth = services::ground_truth(&rogue, &names, OpenOrCreate).expect("open");
    refused("ground truth publisher", truth.publisher_builder().create());
    let control = services::control(&rogue, &names, OpenOrCreate).expect("open");
    refused("control server", control.server_builder().create());
    let sim_control = services::sim_control(&rogue, &names, OpenOrCreate).expect("open");
    refused(
        "simulator control server",
        sim_control.server_builder().create(),
    );

    // Another payload size or type name on a service's name, and another shape.
    let raw = |name: String| ServiceName::new(&name).expect("name");
    refused(
        "twist payload of another size",
        rogue
            .service_builder(&raw(names.twist_command()))
            .publish_subscribe::<WrongSize>()
            .open_or_create(),
    );
    refused(
        "twist payload of another type name",
        rogue
            .service_builder(&raw(names.twist_command()))
            .publish_subscribe::<WrongName>()
            .open_or_create(),
    );
    refused(
        "control service with other payloads",
        rogue
            .service_builder(&raw(names.control()))
            .request_response::<WrongName, ControlResponse>()
            .open_or_create(),
    );
    let bigger = rogue
        .service_builder(&raw(names.robot_state()))
        .publish_subscribe::<RobotState>()
        .subscriber_max_buffer_size(1024)
        .open();
    refused("robot state service with a bigger buffer", bigger);

    // What a rogue may do is harmless: listen, and flood model updates and requests, which
    // the daemon checks and refuses. Meanwhile the daemon keeps serving (it is not enabled
    // here, so its commands are zero: the limits under motion are `wire_input.rs`'s).
    let listen = twist
        .subscriber_builder()
        .create()
        .expect("listening is allowed");
    let updates = services::model_update(&rogue, &names, OpenOrCreate)
        .expect("open")
        .publisher_builder()
        .create()
        .expect("model updates take several publishers");
    let client = Client::connect(&names, Duration::from_secs(5)).expect("client");
    let before = wait_status(&status, 10, "a status", |_| true);
    let until = Instant::now() + Duration::from_secs(2);
    let mut seq = 0;
    let mut commands = Vec::new();
    while Instant::now() < until {
        seq += 1;
        let mut u = updates.loan_uninit().expect("loan");
        // SAFETY: every field of ModelUpdate is an integer or an array of them: all zero is valid.
        let mut u = unsafe {
            u.payload_mut().as_mut_ptr().write_bytes(0, 1);
            u.assume_init()
        };
        let p = u.payload_mut();
        p.seq = seq;
        p.len = 11;
        p.bytes[..11].copy_from_slice(b"not a model");
        u.send().expect("send");
        let mut req = client.new_request(ControlKind::Stats);
        req._reserved = 7;
        let r = client.exchange(req).expect("answered");
        assert_eq!(r.status, ControlStatus::Refused as u32);
        while let Some(c) = listen.receive().expect("receive") {
            commands.push(*c);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let after = wait_status(&status, 10, "a status", |_| true);
    assert_eq!(
        after.model_hash, before.model_hash,
        "a rogue model was applied"
    );
    assert!(after.cycles > before.cycles, "the loop stopped");
    println!(
        "cycles {} -> {}, misses {} -> {}, {} commands seen",
        before.cycles,
        before.deadline_misses,
        after.cycles,
        after.deadline_misses,
        commands.len()
    );
    assert!(!commands.is_empty(), "no command seen while flooding");
    for c in &commands {
        assert!(c.twist.iter().all(|v| v.is_finite()), "{c:?}");
        let lin = c.twist[..3].iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(lin <= 0.005 * (1.0 + 1e-9), "{c:?}");
    }
    let r = client
        .exchange(client.new_request(ControlKind::Stats))
        .expect("stats");
    let msg = r.message.as_str().expect("utf8").to_owned();
    drop((listen, updates, client));
    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "{log}");
    assert!(log.contains("model update refused"), "{msg}\n{log}");
}

/// A process that creates the daemon's services first, with room for a second publisher or
/// server, does not get a daemon that uses them: tactiled refuses to start, saying why.
#[test]
fn a_daemon_refuses_services_created_with_another_shape() {
    let names = prefix("preempt");
    let dir = tempfile::tempdir().expect("tmp");
    let rogue = tactile_ipc::services::node().expect("node");
    let _twist = rogue
        .service_builder(&ServiceName::new(&names.twist_command()).expect("name"))
        .publish_subscribe::<TwistCommand>()
        .history_size(0)
        .subscriber_max_buffer_size(services::TWIST_COMMAND.buffer)
        .enable_safe_overflow(true)
        .max_publishers(2)
        .max_subscribers(services::TWIST_COMMAND.subscribers)
        .create()
        .expect("rogue service");
    let (dcfg, _) = realtime_configs(dir.path(), &names, 10, "");
    let out = std::process::Command::new(tactile_tests::binary("tactiled").expect("tactiled"))
        .args(["--config", dcfg.to_str().expect("utf8")])
        .output()
        .expect("run tactiled");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "tactiled ran on a rogue's service: {err}"
    );
    assert!(err.contains("2 publishers, not 1"), "{err}");
}
