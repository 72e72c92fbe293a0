//! `tactiled` with `tactile-sim` as separate processes over real iceoryx2 shared memory: faults
//! when the simulator dies and recovery when it returns, restart after SIGKILL without clean-up,
//! bad model updates refused while the old model runs, bad configurations refused at start and
//! on SIGHUP. Each test has its own service prefix and temporary directory.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections;
use sha2::{Digest, Sha256};
use tactile_core::dynamics::DynamicsKind;
use tactile_core::testing::random_model;
use tactile_ipc::*;
use tactile_tests::system::{node, status_sub, wait_status};
use tactile_tests::{Proc, binary};

fn prefix(test: &str) -> ServiceNames {
    ServiceNames::unique(&format!("test-e2e/{test}")).expect("prefix")
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    let mut f = std::fs::File::create(&p).expect("create");
    f.write_all(text.as_bytes()).expect("write");
    p
}

fn model_file(dir: &Path, seed: u64) -> (PathBuf, [u8; 32]) {
    let m = random_model(seed, DynamicsKind::NonLinear);
    let p = dir.join(format!("model-{seed}.safetensors"));
    std::fs::write(&p, m.to_safetensors().expect("bytes")).expect("write model");
    (p, m.content_hash())
}

fn daemon_config(dir: &Path, names: &ServiceNames, model: &Path) -> PathBuf {
    write(
        dir,
        "daemon.toml",
        &format!(
            "[ipc]\nprefix = \"{}\"\n[model]\npath = \"{}\"\n[servo]\ncalibration_samples = 10\n\
             [realtime]\nsched_fifo = false\nlock_memory = false\n",
            names.prefix(),
            model.display()
        ),
    )
}

fn sim_config(dir: &Path, names: &ServiceNames, mode: &str) -> PathBuf {
    write(
        dir,
        "sim.toml",
        &format!(
            "[ipc]\nprefix = \"{}\"\n[sim]\nmode = \"{mode}\"\nlockstep_timeout_ms = 2000\n",
            names.prefix()
        ),
    )
}

#[test]
fn the_daemon_faults_when_the_simulator_dies_and_resumes_when_it_returns() {
    let names = prefix("sim-dies");
    let dir = tempfile::tempdir().expect("tmp");
    let (model, hash) = model_file(dir.path(), 1);
    let dcfg = daemon_config(dir.path(), &names, &model);
    let scfg = sim_config(dir.path(), &names, "realtime");
    let node = node();
    let status = status_sub(&node, &names);
    let mut sim = Proc::spawn(
        "tactile-sim",
        &["--config", scfg.to_str().expect("utf8"), "run"],
    );
    let mut daemon = Proc::spawn("tactiled", &["--config", dcfg.to_str().expect("utf8")]);

    let running = wait_status(&status, 30, "the daemon serving samples", |s| {
        s.cycles > 50 && s.state != ServoStateCode::Fault as u32
    });
    assert_eq!(running.model_hash, hash);
    let rss = std::fs::read_to_string(format!("/proc/{}/status", daemon.pid()))
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("VmRSS"))
                .map(str::to_owned)
        })
        .unwrap_or_default();
    println!("daemon {rss}");

    sim.kill9();
    // Every status after the kill: the first one that is not a served sample is a fault for a
    // missed deadline with zero twist, and no served sample comes between.
    let fault = wait_status(&status, 10, "a deadline fault", |s| {
        s.state == ServoStateCode::Fault as u32
    });
    assert_eq!(fault.reason, 3, "reason {}", fault.reason);
    assert!(fault.twist.iter().all(|v| *v == 0.0));
    assert!(fault.deadline_misses >= 1);
    let later = wait_status(&status, 10, "more misses", |s| {
        s.deadline_misses > fault.deadline_misses
    });
    assert_eq!(later.state, ServoStateCode::Fault as u32);
    println!(
        "first fault status {} us after the last sample's time stamp",
        fault.timestamp_ns.saturating_sub(running.timestamp_ns) / 1000
    );

    // The simulator returns (a new process, its sequence from zero): the daemon serves again.
    let _sim2 = Proc::spawn(
        "tactile-sim",
        &["--config", scfg.to_str().expect("utf8"), "run"],
    );
    let back = wait_status(&status, 30, "serving again", |s| {
        s.state != ServoStateCode::Fault as u32
    });
    assert!(back.cycles > later.cycles);
    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "{log}");
    assert!(log.contains("stopped"), "{log}");
}

#[test]
fn a_daemon_killed_with_sigkill_restarts_without_manual_cleanup() {
    let names = prefix("restart");
    let dir = tempfile::tempdir().expect("tmp");
    let (model, _) = model_file(dir.path(), 2);
    let dcfg = daemon_config(dir.path(), &names, &model);
    let scfg = sim_config(dir.path(), &names, "realtime");
    let node = node();
    let status = status_sub(&node, &names);
    let _sim = Proc::spawn(
        "tactile-sim",
        &["--config", scfg.to_str().expect("utf8"), "run"],
    );
    let mut first = Proc::spawn("tactiled", &["--config", dcfg.to_str().expect("utf8")]);
    wait_status(&status, 30, "first daemon serving", |s| s.cycles > 20);
    first.kill9();
    // Its publisher of the status service (one allowed) is now a dead node's: the new daemon
    // must clean it to start.
    let mut second = Proc::spawn("tactiled", &["--config", dcfg.to_str().expect("utf8")]);
    let s = wait_status(&status, 30, "second daemon serving", |s| {
        s.cycles > 20 && s.seq < 1000
    });
    assert!(s.cycles > 20);
    let (code, log) = second.stop();
    assert_eq!(code, Some(0), "{log}");
}

/// The model file with `input_norm.mean` one element short (shape [18] instead of [19]).
fn misshaped(bytes: &[u8]) -> Vec<u8> {
    use safetensors::tensor::TensorView;
    let st = safetensors::SafeTensors::deserialize(bytes).expect("valid file");
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes).expect("metadata");
    let info = meta.metadata().clone();
    let mut tensors = Vec::new();
    for (name, view) in st.tensors() {
        let (shape, data) = if name == "input_norm.mean" {
            (vec![18], view.data()[..18 * 8].to_vec())
        } else {
            (view.shape().to_vec(), view.data().to_vec())
        };
        tensors.push((name, view.dtype(), shape, data));
    }
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).expect("view")))
        .collect();
    safetensors::serialize(views, info).expect("serialize")
}

#[test]
fn bad_model_updates_are_refused_and_the_old_model_keeps_running() {
    let names = prefix("bad-model");
    let dir = tempfile::tempdir().expect("tmp");
    let (model, hash) = model_file(dir.path(), 3);
    let dcfg = daemon_config(dir.path(), &names, &model);
    let scfg = sim_config(dir.path(), &names, "lockstep");
    let node = node();
    let status = status_sub(&node, &names);
    let updates = tactile_ipc::services::publisher::<tactile_ipc::ModelUpdate>(
        &node,
        &names,
        tactile_ipc::services::Access::OpenOrCreate,
    )
    .expect("publisher");
    let _sim = Proc::spawn(
        "tactile-sim",
        &["--config", scfg.to_str().expect("utf8"), "run"],
    );
    let mut daemon = Proc::spawn("tactiled", &["--config", dcfg.to_str().expect("utf8")]);
    wait_status(&status, 30, "serving", |s| s.cycles > 30);

    let good = random_model(4, DynamicsKind::NonLinear);
    let good_bytes = good.to_safetensors().expect("bytes");
    let update = |bytes: &[u8], sha: [u8; 32], seq: u64| {
        let mut u = ModelUpdate {
            seq,
            timestamp_ns: clock::monotonic_ns(),
            len: bytes.len() as u32,
            _reserved: 0,
            sha256: sha,
            bytes: [0; MODEL_CAPACITY],
        };
        u.bytes[..bytes.len()].copy_from_slice(bytes);
        u
    };
    let sha = |b: &[u8]| -> [u8; 32] { Sha256::digest(b).into() };
    let truncated = &good_bytes[..good_bytes.len() / 2];
    // The last 8 bytes are the last f64 of the last tensor: make it NaN.
    let mut flipped = good_bytes.clone();
    let n = flipped.len();
    flipped[n - 8..].copy_from_slice(&f64::NAN.to_le_bytes());
    let ll = misshaped(&good_bytes);
    // ModelUpdate is 64 KiB: build and send one at a time (not an array of them on the stack).
    let ll_sha = sha(&ll);
    let bad: [(&[u8], [u8; 32]); 5] = [
        (&good_bytes, [0; 32]),                // half-sent: hash does not match
        (truncated, sha(truncated)),           // truncated file
        (b"not a model", sha(b"not a model")), // not safetensors at all
        (&ll, ll_sha),                         // a tensor of the wrong shape
        (&flipped, sha(&flipped)),             // a NaN weight
    ];
    for (seq, (bytes, digest)) in bad.iter().enumerate() {
        updates.update_connections().expect("connections");
        updates
            .send_copy(update(bytes, *digest, seq as u64))
            .expect("send");
        std::thread::sleep(Duration::from_millis(100));
    }
    let after_bad = wait_status(&status, 10, "status after the bad updates", |_| true);
    if after_bad.model_hash != hash {
        let (_, log) = daemon.stop();
        panic!("a bad model was applied: {log}");
    }

    updates.update_connections().expect("connections");
    updates
        .send_copy(update(&good_bytes, sha(&good_bytes), 6))
        .expect("send");
    let swapped = wait_status(&status, 10, "the good update applied", |s| {
        s.model_hash == good.content_hash()
    });
    // A reserved field set, a replay of an older sequence number of the same publisher, and
    // bytes after the model's length: each refused, the good model kept.
    let other = random_model(5, DynamicsKind::NonLinear);
    let other_bytes = other.to_safetensors().expect("bytes");
    for (seq, reserved, pad) in [(7, 1, 0), (6, 0, 0), (8, 0, 1)] {
        // One at a time (a ModelUpdate is 64 KiB).
        let mut u = update(&other_bytes, sha(&other_bytes), seq);
        u._reserved = reserved;
        u.bytes[MODEL_CAPACITY - 1] = pad;
        updates.update_connections().expect("connections");
        updates.send_copy(u).expect("send");
        std::thread::sleep(Duration::from_millis(100));
    }
    let kept = wait_status(&status, 10, "status after the refused updates", |_| true);
    if kept.model_hash != good.content_hash() {
        let (_, log) = daemon.stop();
        panic!("a refused update was applied: {log}");
    }
    updates.update_connections().expect("connections");
    updates
        .send_copy(update(&other_bytes, sha(&other_bytes), 9))
        .expect("send");
    wait_status(&status, 10, "the next good update applied", |s| {
        s.model_hash == other.content_hash()
    });
    // Deadline misses are a timing matter on a shared machine, not a property this test can
    // assert (the loop's swap is lock- and allocation-free: tests/no_alloc.rs in daemon/).
    println!(
        "deadline misses around the updates: {}",
        swapped.deadline_misses
    );
    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "{log}");
    assert!(log.contains("model update refused"), "{log}");
}

#[test]
fn a_malformed_config_is_refused_at_start_and_on_sighup() {
    let names = prefix("config");
    let dir = tempfile::tempdir().expect("tmp");
    let bad = write(dir.path(), "bad.toml", "[servo]\nmax_linear_speed = 5.0\n");
    let out = Command::new(binary("tactiled").expect("binary"))
        .args(["--config", bad.to_str().expect("utf8")])
        .output()
        .expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("servo.max_linear_speed") && err.contains("bad.toml:2:"),
        "{err}"
    );
    let check = Command::new(binary("tactiled").expect("binary"))
        .args(["--check-config", "--config", bad.to_str().expect("utf8")])
        .output()
        .expect("run");
    assert_eq!(check.status.code(), Some(2));

    let (model, _) = model_file(dir.path(), 6);
    let cfg = daemon_config(dir.path(), &names, &model);
    let mut daemon = Proc::spawn("tactiled", &["--config", cfg.to_str().expect("utf8")]);
    std::thread::sleep(Duration::from_millis(800));
    let good = std::fs::read_to_string(&cfg).expect("read");
    std::fs::write(
        &cfg,
        format!("{good}\n[status]\nevery_cycles = \"often\"\n"),
    )
    .expect("write");
    daemon.signal(libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(500));
    std::fs::write(
        &cfg,
        good.replace("calibration_samples = 10", "calibration_samples = 20"),
    )
    .expect("write");
    daemon.signal(libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(500));
    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "the daemon died on a bad reload: {log}");
    assert!(
        log.contains("configuration refused") && log.contains("status.every_cycles"),
        "{log}"
    );
    assert!(log.contains("configuration reloaded"), "{log}");
}

#[test]
fn the_daemon_tells_systemd_it_is_ready_and_pings_the_watchdog() {
    use std::os::unix::net::UnixDatagram;
    let names = prefix("notify");
    let dir = tempfile::tempdir().expect("tmp");
    let (model, _) = model_file(dir.path(), 7);
    let dcfg = daemon_config(dir.path(), &names, &model);
    let scfg = sim_config(dir.path(), &names, "realtime");
    let sock_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).expect("bind");
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let _sim = Proc::spawn(
        "tactile-sim",
        &["--config", scfg.to_str().expect("utf8"), "run"],
    );
    // systemd sets WATCHDOG_PID to the service's pid: a shell that execs the daemon keeps its own.
    let daemon_bin = binary("tactiled").expect("binary");
    let child = Command::new("sh")
        .args([
            "-c",
            "WATCHDOG_PID=$$ exec \"$0\" --config \"$1\"",
            daemon_bin.to_str().expect("utf8"),
            dcfg.to_str().expect("utf8"),
        ])
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "200000")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let mut daemon = Proc::adopt("tactiled", child);
    let mut ready = false;
    let mut pings = 0;
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut buf = [0u8; 512];
    while Instant::now() < deadline && !(ready && pings >= 3) {
        if let Ok(n) = sock.recv(&mut buf) {
            let msg = String::from_utf8_lossy(&buf[..n]);
            ready |= msg.contains("READY=1");
            if msg.contains("WATCHDOG=1") {
                pings += 1;
            }
        }
    }
    assert!(ready, "no READY=1");
    assert!(pings >= 3, "{pings} watchdog pings");
    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "{log}");
}

#[test]
fn the_systemd_unit_has_what_a_real_time_service_needs() {
    let unit = std::fs::read_to_string(
        tactile_tests::workspace_root().join("daemon/systemd/tactiled.service"),
    )
    .expect("unit file");
    for key in [
        "Type=notify",
        "WatchdogSec=",
        "RemoveIPC=no",
        "LimitRTPRIO=",
        "LimitMEMLOCK=",
        "ExecReload=",
        // The flight recorder's default directory, /var/lib/tactiled.
        "StateDirectory=tactiled",
    ] {
        assert!(
            unit.lines().any(|l| l.trim().starts_with(key)),
            "missing {key}"
        );
    }
}
