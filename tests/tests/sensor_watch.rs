//! The servo keeps working through a sensor that misbehaves like a real one (issue 33), each
//! test under its own prefix, over real processes and shared memory:
//!
//! - a failed electrode is named by `tactilectl status` within one second of its failure (the
//!   simulator's `[skin]` failure, real time);
//! - a compressed long session under warm-up drift (lockstep `tactile-sim eval`, the warm-up's
//!   time constant cut to 30 s so that it runs its whole course in a few minutes of simulated
//!   time): with the automatic re-tare it reaches its targets, without it fewer, and no re-tare
//!   ever happens in contact (the trace's ground truth);
//! - a dead electrode from power-on: found, and the trials still reached.
//!
//! The full-length figures (100 trials per condition, the 30-minute session) are commands in
//! README.md, "A sensor that misbehaves".

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use serde_json::Value;
use tactile_ipc::ServiceNames;
use tactile_tests::{Proc, binary, workspace_root};

/// Electrode 7 sticks 3 s after power-on.
const FAILED: u64 = 7;
const FAILS_AT_SAMPLE: u64 = 300;

#[test]
fn tactilectl_status_names_a_failed_electrode_within_a_second() {
    let names = ServiceNames::unique("test-sensor-watch").expect("prefix");
    let dir = tempfile::tempdir().expect("tmp");
    let (dcfg, scfg) = tactile_tests::system::realtime_configs(dir.path(), &names, 10, "");
    let mut sim_toml = std::fs::read_to_string(&scfg).expect("sim.toml");
    sim_toml.push_str(&format!(
        "[skin]\nfailed_electrode = {FAILED}\nfailure = \"stuck\"\nfailure_at_s = {}\n",
        FAILS_AT_SAMPLE as f64 / 100.0
    ));
    std::fs::write(&scfg, sim_toml).expect("sim.toml");
    let mut sim = Proc::spawn(
        "tactile-sim",
        &["--config", scfg.to_str().expect("utf8"), "run"],
    );
    let mut daemon = Proc::spawn("tactiled", &["--config", dcfg.to_str().expect("utf8")]);
    // Every status in order (the subscriber's buffer holds 2.5 s of them, however late this
    // process runs): none names a failure before it happened, and the first that does is of a
    // sample within a second (100 samples) after it.
    let node = tactile_tests::system::node();
    let sub = tactile_tests::system::status_sub(&node, &names);
    tactile_tests::system::wait_calibrated(&sub);
    let mut healthy_seen = 0;
    let first = tactile_tests::system::wait_status(&sub, 60, "electrode 7 named", |s| {
        if s.failed_electrodes == 0 {
            assert!(
                s.sample_seq < FAILS_AT_SAMPLE + 100,
                "not named by sample {}",
                s.sample_seq
            );
            healthy_seen += 1;
            return false;
        }
        true
    });
    assert!(
        first.sample_seq >= FAILS_AT_SAMPLE,
        "a failure named at sample {}, before it happened",
        first.sample_seq
    );
    assert_eq!(first.failed_electrodes, 1 << (FAILED - 1));
    assert_eq!(first.electrode_fault, 1, "stuck");
    assert!(healthy_seen > 5, "the healthy statuses before the failure");
    let first = first.sample_seq;
    println!(
        "electrode {FAILED} failed at sample {FAILS_AT_SAMPLE}, named at {first} ({} ms later)",
        (first - FAILS_AT_SAMPLE) * 10
    );
    assert!(first <= FAILS_AT_SAMPLE + 100, "named at sample {first}");
    // What a user watching sees: `tactilectl status --watch --json` names it.
    let mut watch = Command::new(binary("tactilectl").expect("tactilectl"))
        .args(["--prefix", names.prefix(), "--json", "status", "--watch"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("tactilectl status --watch");
    let stdout = watch.stdout.take().expect("stdout");
    let mut watcher = Proc::adopt("tactilectl status --watch", watch);
    let line = BufReader::new(stdout)
        .lines()
        .map_while(Result::ok)
        .find(|l| l.contains("failed_electrodes"))
        .expect("a status line");
    watcher.kill9();
    let s: Value = serde_json::from_str(&line).expect("JSON");
    assert_eq!(s["failed_electrodes"], serde_json::json!([FAILED]), "{s}");
    assert!(
        s["electrode_fault"]
            .as_str()
            .is_some_and(|f| f.starts_with("stuck")),
        "{s}"
    );
    // The plain status names it in words too.
    let out = Command::new(binary("tactilectl").expect("tactilectl"))
        .args(["--prefix", names.prefix(), "status"])
        .output()
        .expect("tactilectl status");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("E7 FAILED: stuck"), "{text}");
    assert!(
        text.contains("electrode failed: servoing without it"),
        "{text}"
    );
    daemon.signal(libc::SIGTERM);
    sim.signal(libc::SIGTERM);
    let _ = daemon.stop();
    let _ = sim.stop();
}

/// `tactile-sim` `args` (its own prefix) `eval --json` with `eval_args`: the summary of all
/// trials, and the trace's lines when `trace` is given.
fn eval(prefix: &str, args: &[&str], eval_args: &[&str], trace: Option<&std::path::Path>) -> Value {
    let model = workspace_root().join("models/default.safetensors");
    let mut cmd = Command::new(binary("tactile-sim").expect("tactile-sim"));
    cmd.args(["--prefix", prefix, "--seed", "2"])
        .args(args)
        .args(["eval", "--json", "--model", model.to_str().expect("utf8")])
        .args(eval_args);
    if let Some(t) = trace {
        cmd.arg("--trace").arg(t);
    }
    let out = cmd.output().expect("tactile-sim eval");
    assert!(
        out.status.success(),
        "tactile-sim eval: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("eval JSON");
    v["summary"]
        .as_array()
        .and_then(|s| s.iter().find(|m| m["motion"] == "all"))
        .cloned()
        .expect("the summary of all trials")
}

#[test]
fn a_compressed_session_under_warm_up_drift_holds_with_the_re_tare_and_never_tares_in_contact() {
    let dir = tempfile::tempdir().expect("tmp");
    let condition = ["--condition", "warmup", "--skin", "warmup_tau_s=30"];
    let session = ["--trials", "12", "--rest", "1"];
    let names = ServiceNames::unique("test-session").expect("prefix");
    let trace = dir.path().join("trace.jsonl");
    let with = eval(names.prefix(), &condition, &session, Some(&trace));
    let names = ServiceNames::unique("test-session-off").expect("prefix");
    let mut without_args = session.to_vec();
    without_args.extend(["--servo", "auto_tare=false"]);
    let without = eval(names.prefix(), &condition, &without_args, None);
    let (w, wo) = (
        with["successes"].as_u64().unwrap_or(0),
        without["successes"].as_u64().unwrap_or(0),
    );
    println!("12 trials under a 30 s warm-up: {w} successes with the re-tare, {wo} without");
    assert!(w >= 11, "with the re-tare: {with}");
    assert!(wo < w, "without the re-tare: {without}");

    // Re-tares happened, each off contact: the daemon's view and the ground truth of its
    // sample (a light touch under half the threshold once passed the daemon's view and was taken
    // for the baseline while servoing).
    let retared = tactile_ipc::ServoReason::OffsetsRetared as u64;
    let text = std::fs::read_to_string(&trace).expect("trace");
    let mut retares = 0;
    for line in text.lines() {
        let v: Value = serde_json::from_str(line).expect("trace line");
        if v["reason"].as_u64() == Some(retared) {
            retares += 1;
            assert_eq!(v["in_contact"], 0, "a re-tare in contact: {v}");
            assert_eq!(
                v["normal_force"].as_f64(),
                Some(0.0),
                "a re-tare on a touch: {v}"
            );
        }
    }
    assert!(retares >= 10, "{retares} re-tares in 12 trials");
}

#[test]
fn a_dead_electrode_is_found_and_the_servo_reaches_without_it() {
    let names = ServiceNames::unique("test-dead-electrode").expect("prefix");
    let dir = tempfile::tempdir().expect("tmp");
    let trace = dir.path().join("trace.jsonl");
    let all = eval(
        names.prefix(),
        &["--condition", "dead", "--skin", "failed_electrode=8"],
        &["--trials", "8"],
        Some(&trace),
    );
    assert!(all["successes"].as_u64().unwrap_or(0) >= 6, "{all}");
    let text = std::fs::read_to_string(&trace).expect("trace");
    let last: Value = serde_json::from_str(text.lines().last().expect("a cycle")).expect("JSON");
    assert_eq!(last["failed_electrodes"], 1 << 7, "{last}");
}
