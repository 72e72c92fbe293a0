//! The flight recorder end to end, with `tactiled`, `tactile-sim` and `tactilectl` as processes
//! over real iceoryx2 services (each test under its own prefix, in its own directory):
//!
//! - a closed-loop lockstep run (`tactile-sim eval --record --plot`) replays bit for bit (and
//!   draws its figures)
//!   (`tactiled --replay`), and the same file with one input byte changed (one electrode count
//!   of one servoing cycle) is reported as divergent at exactly that cycle;
//! - a recording cut short by SIGKILL of the daemon replays up to its last complete record and
//!   says where it ends;
//! - in ring mode, `tactilectl record dump` writes the last seconds of a real-time run, which
//!   replay bit for bit from their first keyframe, and `tactilectl record summary` reads them.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use tactile_ipc::{ServiceNames, ServoStateCode};
use tactile_recording::{Record, Recording, Writer};
use tactile_tests::system::{node, status_sub, wait_status};
use tactile_tests::{Proc, binary, workspace_root};

fn recordings(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("dir")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    v.sort();
    v
}

fn replay(file: &Path) -> (Option<i32>, String) {
    let out: Output = Command::new(binary("tactiled").expect("tactiled"))
        .arg("--replay")
        .arg(file)
        .output()
        .expect("tactiled --replay");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.code(), text)
}

/// "N cycles recorded, M replayed, K bit-identical" from a replay's report.
fn counts(text: &str) -> (u64, u64, u64) {
    let line = text.lines().find(|l| l.contains("cycles recorded"));
    assert!(line.is_some(), "no counts in: {text}");
    let line = line.unwrap_or_default();
    let nums: Vec<u64> = line
        .split(|c: char| !c.is_ascii_digit())
        .filter(|s| !s.is_empty())
        .filter_map(|s| s.parse().ok())
        .collect();
    (nums[0], nums[1], nums[2])
}

#[test]
fn a_closed_loop_run_replays_bit_identical_and_a_changed_input_byte_is_found() {
    let dir = tempfile::tempdir().expect("tmp");
    let rec_dir = dir.path().join("flight");
    let model = workspace_root().join("models/default.safetensors");
    let out = Command::new(binary("tactile-sim").expect("tactile-sim"))
        .args(["eval", "--trials", "2", "--model"])
        .arg(&model)
        .arg("--record")
        .arg(&rec_dir)
        .arg("--plot")
        .arg(dir.path().join("plots"))
        .env("TACTILE_LOG", "warn")
        .output()
        .expect("tactile-sim eval");
    assert!(
        out.status.success(),
        "eval: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // `--plot`: a figure per trial and the summary, each a PNG of the size drawn.
    for (name, width) in [
        ("trial-000.png", 2000),
        ("trial-001.png", 2000),
        ("summary.png", 1500),
    ] {
        let png = std::fs::read(dir.path().join("plots").join(name)).expect(name);
        assert_eq!(&png[1..4], b"PNG", "{name}");
        let (w, h) = (
            u32::from_be_bytes(png[16..20].try_into().expect("width")),
            u32::from_be_bytes(png[20..24].try_into().expect("height")),
        );
        assert_eq!((w, h), (width, 480), "{name}");
    }
    let files = recordings(&rec_dir);
    assert_eq!(files.len(), 1, "{files:?}");
    let file = &files[0];

    let (code, text) = replay(file);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("every replayed output is bit-identical"),
        "{text}"
    );
    let (recorded, replayed, identical) = counts(&text);
    assert!(
        recorded > 1000,
        "two trials are thousands of cycles: {text}"
    );
    assert_eq!((replayed, identical), (recorded, recorded), "{text}");

    python_reads(file);

    // One byte of one input: the low byte of electrode 8's count in a servoing cycle.
    let rec = Recording::read(file).expect("read");
    assert!(
        rec.damage.is_none(),
        "a daemon stopped by SIGTERM finishes its file"
    );
    let mut records = rec.records.clone();
    let (at, cycle) = records
        .iter()
        .enumerate()
        .filter_map(|(i, r)| match r {
            Record::Cycle(c) if c.state == ServoStateCode::Servoing as u32 && c.stepped => {
                Some((i, c.cycle))
            }
            _ => None,
        })
        .nth(200)
        .expect("servoing cycles");
    let Record::Cycle(c) = &mut records[at] else {
        unreachable!("found above")
    };
    let sample = c.sample.as_mut().expect("sample");
    sample.counts[7] ^= 1;
    let changed = dir.path().join("changed.mcap");
    let mut w = Writer::create(&changed, &rec.header).expect("create");
    for a in &rec.attachments {
        w.attach(&a.name, &a.media_type, a.log_time, &a.data)
            .expect("attach");
    }
    for r in &records {
        w.write(r).expect("write");
    }
    w.finish().expect("finish");

    let (code, text) = replay(&changed);
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains(&format!("first divergence at cycle {cycle} ")),
        "expected the divergence at cycle {cycle}: {text}"
    );
    assert!(
        text.contains("recorded") && text.contains("replayed"),
        "{text}"
    );
}

/// Python's `mcap` package reads the flight recording (CRCs checked): every message fits its
/// schema, the model is attached. Skipped without python3 and `mcap`, unless
/// `TACTILE_REQUIRE_PYTHON=1` (as in `.ci/run`).
fn python_reads(file: &Path) {
    let script = workspace_root().join("recording/python/read_recording.py");
    let out = Command::new("python3").arg(&script).arg(file).output();
    let required = std::env::var("TACTILE_REQUIRE_PYTHON").as_deref() == Ok("1");
    let missing = match &out {
        Ok(o) => !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("No module"),
        Err(_) => true,
    };
    if missing && !required {
        eprintln!("skipping the Python reader: python3 or its mcap package is missing");
        return;
    }
    let out = out.expect("python3 runs (TACTILE_REQUIRE_PYTHON=1)");
    assert!(
        out.status.success(),
        "{} failed on {}: {}",
        script.display(),
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    for topic in ["/flight/cycle", "/flight/event", "/flight/keyframe"] {
        assert!(
            summary["topics"][topic].as_u64().is_some_and(|n| n > 0),
            "{topic}: {}",
            summary["topics"]
        );
    }
    let attachments = summary["attachments"].as_array().expect("attachments");
    assert!(
        attachments.iter().any(|a| a["name"]
            .as_str()
            .is_some_and(|n| n.starts_with("model-") && n.ends_with(".safetensors"))),
        "{attachments:?}"
    );
}

fn configs(dir: &Path, names: &ServiceNames, recorder: &str) -> (PathBuf, PathBuf) {
    let extra = format!(
        "[recorder]\n{recorder}\ndir = \"{}\"\n",
        dir.join("flight").display()
    );
    tactile_tests::system::realtime_configs(dir, names, 10, &extra)
}

/// The simulator and a daemon whose `[recorder]` is `recorder`, under `names`, configured in
/// `dir`: a node (kept for the subscriber), the daemon's status, the two processes.
fn start(
    dir: &Path,
    names: &ServiceNames,
    recorder: &str,
) -> (
    iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    tactile_tests::system::StatusSub,
    Proc,
    Proc,
) {
    let (dcfg, scfg) = configs(dir, names, recorder);
    let node = node();
    let status = status_sub(&node, names);
    let sim = Proc::spawn(
        "tactile-sim",
        &["--config", scfg.to_str().expect("utf8"), "run"],
    );
    let daemon = Proc::spawn("tactiled", &["--config", dcfg.to_str().expect("utf8")]);
    (node, status, sim, daemon)
}

#[test]
fn a_recording_cut_short_by_sigkill_replays_up_to_its_last_complete_record() {
    let names = ServiceNames::unique("test-flight/killed").expect("prefix");
    let dir = tempfile::tempdir().expect("tmp");
    let (_node, status, _sim, mut daemon) = start(dir.path(), &names, "mode = \"continuous\"");
    // Over two seconds of cycles: the recorder has flushed (every second) at least once.
    wait_status(&status, 60, "300 cycles", |s| s.cycles > 300);
    daemon.kill9();

    let files = recordings(&dir.path().join("flight"));
    assert_eq!(files.len(), 1, "{files:?}");
    let (code, text) = replay(&files[0]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("cut short"), "{text}");
    assert!(
        text.contains("every replayed output is bit-identical"),
        "{text}"
    );
    let (recorded, replayed, identical) = counts(&text);
    assert!(recorded >= 100, "a second of cycles at least: {text}");
    assert_eq!((replayed, identical), (recorded, recorded), "{text}");

    let out = Command::new(binary("tactilectl").expect("tactilectl"))
        .args(["record", "summary"])
        .arg(&files[0])
        .output()
        .expect("summary");
    let summary = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{summary}");
    assert!(summary.contains("ends"), "{summary}");
}

#[test]
fn a_ring_dump_on_request_replays_bit_identical_from_its_first_keyframe() {
    let names = ServiceNames::unique("test-flight/ring").expect("prefix");
    let dir = tempfile::tempdir().expect("tmp");
    let (_node, status, _sim, mut daemon) = start(
        dir.path(),
        &names,
        "mode = \"ring\"\nring_seconds = 2\nkeyframe_every = 50",
    );
    wait_status(&status, 60, "400 cycles", |s| s.cycles > 400);

    let ctl = |args: &[&str]| {
        Command::new(binary("tactilectl").expect("tactilectl"))
            .args(["--prefix", names.prefix()])
            .args(args)
            .output()
            .expect("tactilectl")
    };
    let out = ctl(&["--json", "record", "dump"]);
    let answer: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert!(out.status.success(), "{answer}");
    let message = answer["message"].as_str().expect("message");
    let file = PathBuf::from(
        message
            .strip_prefix("flight recording written to ")
            .unwrap_or_else(|| panic!("{message}")),
    );
    let (code, text) = replay(&file);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("every replayed output is bit-identical"),
        "{text}"
    );
    let (recorded, replayed, _) = counts(&text);
    assert_eq!(recorded, replayed, "a dump starts at a keyframe: {text}");
    assert!(recorded >= 200, "two seconds at 100 Hz: {text}");

    let out = ctl(&["--json", "record", "summary", file.to_str().expect("utf8")]);
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(s["cycles"].as_u64(), Some(recorded), "{s}");
    // Real time: the samples are stamped on the daemon's clock, so latencies are there.
    assert!(
        s["latency_us"]["p50"].as_f64().is_some_and(|v| v > 0.0),
        "{s}"
    );
    assert!(s["models"].as_array().is_some_and(|m| m.len() == 1), "{s}");

    let (code, stderr) = daemon.stop();
    assert_eq!(code, Some(0), "{stderr}");
}

/// A flight recording written before the servo's parameters, state and report were defined once
/// in `tactile-core` (commit 835bce2: one lockstep trial of `tactile-sim eval --record` with the
/// shipped model) still reads, and replays bit for bit: the recorded form did not change. It
/// was also made before the servo regained a fading contact: its parameters, without
/// `regain_s`, replay the servo of its time (`regain_s = 0`).
#[test]
fn a_recording_from_before_the_types_moved_to_core_still_replays_bit_identical() {
    let file = workspace_root().join("tests/fixtures/flight-before-one-definition.mcap");
    let rec = Recording::read(&file).expect("the committed recording reads");
    assert!(rec.damage.is_none());
    let keyframes = rec
        .records
        .iter()
        .filter(|r| matches!(r, Record::Keyframe(_)))
        .count();
    assert!(keyframes > 10, "{keyframes} keyframes");
    let (code, text) = replay(&file);
    assert_eq!(code, Some(0), "{text}");
    let (recorded, replayed, identical) = counts(&text);
    assert_eq!(
        (recorded, replayed, identical),
        (1705, 1705, 1705),
        "{text}"
    );
    // And what this version writes of those records is what the file holds.
    for r in &rec.records {
        if let Record::Keyframe(k) = r {
            let again = serde_json::to_value(k.as_ref()).expect("json");
            let back: tactile_recording::FlightKeyframe =
                serde_json::from_value(again).expect("reads back");
            assert_eq!(&back, k.as_ref());
        }
    }
}
