//! The Python peer: `python/read_recording.py` opens a recording with PyPI's `mcap` package and
//! decodes every message. Skipped (with the reason printed) when python3 or its `mcap` module is
//! missing, unless `TACTILE_REQUIRE_PYTHON=1` (as in `.ci/run`), where that is a failure.

mod common;

use std::path::Path;
use std::process::Command;

use common::*;
use serde_json::Value;
use tactile_recording::{Record, Writer, topics};

/// Whether the Python side can run; `Err` says why not.
fn python_ready() -> Result<(), String> {
    let out = Command::new("python3")
        .args(["-c", "import mcap.reader, zstandard"])
        .output()
        .map_err(|e| format!("cannot run python3: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "python3 cannot import mcap and zstandard ({}); install them with \
             `python3 -m pip install mcap zstandard lz4`",
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

#[test]
fn python_reads_what_rust_writes() {
    if let Err(why) = python_ready() {
        if std::env::var("TACTILE_REQUIRE_PYTHON").as_deref() == Ok("1") {
            panic!("TACTILE_REQUIRE_PYTHON=1 but the Python reader cannot run: {why}");
        }
        eprintln!("skipping the Python reader test: {why}");
        return;
    }
    // Enough for several chunks, every topic.
    let records = stream(500);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("peer.mcap");
    let mut w = Writer::create(&path, &header()).unwrap();
    for r in &records {
        w.write(r).unwrap();
    }
    let counts = w.counts().clone();
    w.finish().unwrap();

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/read_recording.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();

    // Counts per topic.
    let topics_seen = summary["topics"].as_object().unwrap();
    assert_eq!(topics_seen.len(), counts.len());
    for (topic, n) in &counts {
        assert_eq!(topics_seen[*topic].as_u64(), Some(*n), "{topic}");
    }

    // The header.
    let h = header();
    assert_eq!(summary["header"]["producer"], h.producer.as_str());
    assert_eq!(
        summary["header"]["seed"],
        h.seed.unwrap().to_string().as_str()
    );
    assert_eq!(summary["header"]["config_toml"], h.config_toml.as_str());
    assert_eq!(summary["header"]["scenario"], h.extra["scenario"].as_str());
    assert_eq!(summary["header"]["format"], tactile_recording::FORMAT);

    // Decoded values, down to the last bit of an f64.
    let first = |topic: &str| records.iter().find(|r| r.topic() == topic).unwrap();
    let py = &summary["first"];
    let Record::Robot(robot) = first(topics::ROBOT_STATE) else {
        panic!()
    };
    let joints: Vec<f64> = py[topics::ROBOT_STATE]["joint_positions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(joints.len(), 7);
    for (a, b) in joints.iter().zip(robot.joint_positions) {
        assert_eq!(a.to_bits(), b.to_bits(), "{a} vs {b}");
    }
    assert_eq!(py[topics::ROBOT_STATE]["seq"].as_u64(), Some(robot.seq));
    let Record::Tactile(t) = first(topics::TACTILE_SAMPLE) else {
        panic!()
    };
    assert_eq!(
        py[topics::TACTILE_SAMPLE]["counts"][18].as_u64(),
        Some(u64::from(t.counts[18]))
    );
    assert_eq!(
        py[topics::TACTILE_SAMPLE]["timestamp_ns"].as_u64(),
        Some(t.timestamp_ns)
    );
    let Record::Status(s) = first(topics::SERVO_STATUS) else {
        panic!()
    };
    assert_eq!(
        py[topics::SERVO_STATUS]["model_hash"].as_str().unwrap(),
        hex::encode(s.model_hash)
    );
    // seq 0 has no target: latent_error is NaN, left out of the JSON, absent in Python.
    assert!(s.latent_error.is_nan());
    assert!(py[topics::SERVO_STATUS].get("latent_error").is_none());
    let Record::Segment(seg) = first(topics::DEMO_SEGMENT) else {
        panic!()
    };
    assert_eq!(py[topics::DEMO_SEGMENT]["motion"], "rotation");
    assert_eq!(
        py[topics::DEMO_SEGMENT]["end_ns"].as_u64(),
        Some(seg.end_ns)
    );
}
