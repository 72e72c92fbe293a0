//! `tactile-train publish` against a real `tactiled` over iceoryx2 shared memory: a valid model
//! is accepted and then reported by the daemon, a corrupt file is refused before anything is
//! sent (the daemon keeps its model), a model the daemon cannot use is refused by the daemon,
//! and with no daemon on the prefix the command gives up within its timeout. Each test has its
//! own service prefix and temporary directory, and kills its processes when it ends.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use tactile_core::dynamics::DynamicsKind;
use tactile_core::testing::random_model;
use tactile_ipc::ServiceNames;
use tactile_tests::{Proc, binary};

fn prefix(test: &str) -> ServiceNames {
    ServiceNames::unique(&format!("test-publish/{test}")).expect("prefix")
}

fn model_file(dir: &Path, seed: u64, kind: DynamicsKind) -> (PathBuf, [u8; 32]) {
    let m = random_model(seed, kind);
    let p = dir.join(format!("model-{seed}.safetensors"));
    std::fs::write(&p, m.to_safetensors().expect("bytes")).expect("write model");
    (p, m.content_hash())
}

/// A daemon on `names` running `model`, with `extra` appended to its configuration.
fn daemon(dir: &Path, names: &ServiceNames, model: &Path, extra: &str) -> Proc {
    let cfg = dir.join("daemon.toml");
    std::fs::write(
        &cfg,
        format!(
            "[ipc]\nprefix = \"{}\"\n[model]\npath = \"{}\"\n{extra}\n[servo]\n\
             calibration_samples = 10\n[realtime]\nsched_fifo = false\nlock_memory = false\n",
            names.prefix(),
            model.display()
        ),
    )
    .expect("write config");
    Proc::spawn("tactiled", &["--config", cfg.to_str().expect("utf8")])
}

/// `tactile-train --prefix P publish FILE --timeout SECS`, run to its end.
fn publish(names: &ServiceNames, file: &Path, timeout_s: &str) -> Output {
    let out = Command::new(binary("tactile-train").expect("binary"))
        .args([
            "--prefix",
            names.prefix(),
            "publish",
            file.to_str().expect("utf8"),
            "--timeout",
            timeout_s,
        ])
        .env_remove("TACTILE_TRAINER_CONFIG")
        .stdin(Stdio::null())
        .output()
        .expect("run tactile-train");
    // Shown with --nocapture, or when a test fails.
    println!(
        "publish {} --timeout {timeout_s}: {}\n  stdout: {}\n  stderr: {}",
        file.display(),
        out.status,
        text(&out.stdout).trim(),
        text(&out.stderr).trim()
    );
    out
}

/// The hash `tactilectl model info --json` reports, waiting up to 20 s for the daemon to answer.
fn daemon_model_hash(names: &ServiceNames) -> String {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let out = Command::new(binary("tactilectl").expect("binary"))
            .args(["--prefix", names.prefix(), "--json", "model", "info"])
            .env_remove("TACTILE_CLIENT_CONFIG")
            .stdin(Stdio::null())
            .output()
            .expect("run tactilectl");
        if out.status.success() {
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
            return v["model"]["hash"].as_str().unwrap_or("none").to_owned();
        }
        assert!(
            Instant::now() < deadline,
            "tactilectl model info failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn a_valid_model_is_accepted_and_the_daemon_reports_it() {
    let names = prefix("valid");
    let dir = tempfile::tempdir().expect("tmp");
    let (old, old_hash) = model_file(dir.path(), 11, DynamicsKind::NonLinear);
    let (new, new_hash) = model_file(dir.path(), 12, DynamicsKind::NonLinear);
    let mut d = daemon(dir.path(), &names, &old, "");
    // The daemon may still be starting: publish waits for it within its timeout.
    let out = publish(&names, &new, "20");
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(
        out.status.code(),
        Some(0),
        "stdout: {stdout}\nstderr: {stderr}"
    );
    assert_eq!(
        stdout.trim(),
        format!("accepted: model {} is running", hex::encode(new_hash)),
        "stderr: {stderr}"
    );
    assert_ne!(old_hash, new_hash);
    assert_eq!(daemon_model_hash(&names), hex::encode(new_hash));

    // Publishing the model that already runs is accepted too (the daemon swaps it in again).
    let again = publish(&names, &new, "20");
    assert_eq!(again.status.code(), Some(0), "{}", text(&again.stderr));

    let (code, log) = d.stop();
    assert_eq!(code, Some(0), "{log}");
    assert!(log.contains("model swapped in"), "{log}");
    assert!(!log.contains("model update refused"), "{log}");
}

#[test]
fn a_corrupt_file_is_refused_locally_and_the_daemon_keeps_its_model() {
    let names = prefix("corrupt");
    let dir = tempfile::tempdir().expect("tmp");
    let (old, old_hash) = model_file(dir.path(), 21, DynamicsKind::NonLinear);
    let mut d = daemon(dir.path(), &names, &old, "");
    assert_eq!(daemon_model_hash(&names), hex::encode(old_hash));

    let good = random_model(22, DynamicsKind::NonLinear)
        .to_safetensors()
        .expect("bytes");
    let truncated = dir.path().join("truncated.safetensors");
    std::fs::write(&truncated, &good[..good.len() / 2]).expect("write");
    // The last 8 bytes are the last f64 of the last tensor: make it NaN.
    let mut nan = good.clone();
    let n = nan.len();
    nan[n - 8..].copy_from_slice(&f64::NAN.to_le_bytes());
    let nan_file = dir.path().join("nan-weight.safetensors");
    std::fs::write(&nan_file, &nan).expect("write");
    let junk = dir.path().join("junk.safetensors");
    std::fs::write(&junk, b"not a model at all").expect("write");
    let missing = dir.path().join("missing.safetensors");

    for file in [&truncated, &nan_file, &junk, &missing] {
        let out = publish(&names, file, "5");
        let stderr = text(&out.stderr);
        assert!(!out.status.success(), "{} was accepted", file.display());
        assert!(
            stderr.contains(file.to_str().expect("utf8")),
            "the message does not name {}: {stderr}",
            file.display()
        );
        assert!(!text(&out.stdout).contains("accepted"), "{stderr}");
    }
    assert_eq!(daemon_model_hash(&names), hex::encode(old_hash));

    let (code, log) = d.stop();
    assert_eq!(code, Some(0), "{log}");
    // Nothing reached the daemon.
    assert!(!log.contains("model update refused"), "{log}");
    assert!(!log.contains("model swapped in"), "{log}");
}

#[test]
fn a_model_the_daemon_cannot_use_is_refused_by_the_daemon() {
    let names = prefix("refused");
    let dir = tempfile::tempdir().expect("tmp");
    // The daemon is configured for LL inverse dynamics: an NL model passes the local checks
    // but not the daemon's.
    let (old, old_hash) = model_file(dir.path(), 31, DynamicsKind::LocallyLinear);
    let (nl, _) = model_file(dir.path(), 32, DynamicsKind::NonLinear);
    let mut d = daemon(dir.path(), &names, &old, "inverse_dynamics = \"LL\"");
    let out = publish(&names, &nl, "20");
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("refused") && stderr.contains("log"),
        "{stderr}"
    );
    assert_eq!(daemon_model_hash(&names), hex::encode(old_hash));
    let (code, log) = d.stop();
    assert_eq!(code, Some(0), "{log}");
    assert!(log.contains("model update refused"), "{log}");
}

#[test]
fn with_no_daemon_publish_gives_up_within_its_timeout() {
    let names = prefix("nobody");
    let dir = tempfile::tempdir().expect("tmp");
    let (model, _) = model_file(dir.path(), 41, DynamicsKind::NonLinear);
    let started = Instant::now();
    let out = publish(&names, &model, "1");
    let took = started.elapsed();
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(took < Duration::from_secs(5), "took {took:?}");
    assert!(
        stderr.contains(names.prefix()) && stderr.contains("tactilectl"),
        "{stderr}"
    );
    assert!(text(&out.stdout).is_empty());

    // A timeout that is not a positive number is an error, and nothing is tried.
    for bad in ["0", "0.0", "NaN", "inf"] {
        let out = publish(&names, &model, bad);
        assert!(!out.status.success(), "--timeout {bad} was taken");
        assert!(
            text(&out.stderr).contains("--timeout"),
            "{}",
            text(&out.stderr)
        );
    }
}
