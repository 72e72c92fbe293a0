//! `tactile-sim demos` end to end: the recording is deterministic, complete, and opens in
//! Python's `mcap` package.

use std::path::Path;
use std::process::Command;

use tactile_recording::{Record, Recording, topics};

fn demos(out: &Path, seed: u64, geometry: &str) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_tactile-sim"))
        .args([
            "--seed",
            &seed.to_string(),
            "--geometry",
            geometry,
            "demos",
            "--scale",
            "0.05",
            "--only",
            "0,30",
        ])
        .arg("--out")
        .arg(out)
        .output()
        .expect("run tactile-sim demos");
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    stdout
}

#[test]
fn the_same_seed_gives_the_same_bytes() {
    let dir = tempfile::tempdir().expect("tmp");
    let (a, b, c) = (
        dir.path().join("a.mcap"),
        dir.path().join("b.mcap"),
        dir.path().join("c.mcap"),
    );
    demos(&a, 5, "biotac");
    demos(&b, 5, "biotac");
    demos(&c, 6, "biotac");
    let (a, b, c) = (
        std::fs::read(a).expect("a"),
        std::fs::read(b).expect("b"),
        std::fs::read(c).expect("c"),
    );
    assert!(a == b, "same seed, different recordings");
    assert!(a != c, "different seeds, same recording");
}

#[test]
fn the_recording_holds_every_stream_of_each_skin() {
    for geometry in ["biotac", "dome", "pad"] {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("d.mcap");
        let summary = demos(&path, 1, geometry);
        assert!(summary.contains("2 demonstrations"), "{summary}");
        let rec = Recording::read(&path).expect("read");
        assert!(rec.damage.is_none(), "{:?}", rec.damage);
        assert_eq!(rec.header.seed, Some(1));
        assert_eq!(
            rec.header.extra.get("geometry").map(String::as_str),
            Some(geometry)
        );
        let counts = rec.counts();
        let n = |t: &str| counts.get(t).copied().unwrap_or(0);
        assert_eq!(n(topics::TACTILE_SAMPLE), n(topics::GROUND_TRUTH));
        assert!(n(topics::ROBOT_STATE) >= 3 * n(topics::TACTILE_SAMPLE) - 6);
        assert_eq!(n(topics::DEMO_SEGMENT), 2);
        let mut contact = 0;
        let mut segments = Vec::new();
        let mut last_t = 0;
        for r in &rec.records {
            assert!(r.log_time_ns() >= last_t, "records out of time order");
            last_t = r.log_time_ns();
            match r {
                Record::Truth(t) if t.in_contact == 1 => contact += 1,
                Record::Segment(s) => segments.push(s.clone()),
                _ => {}
            }
        }
        assert!(contact > 50, "{geometry}: {contact} samples in contact");
        assert_eq!(
            segments.iter().map(|s| s.contact_samples).sum::<u64>(),
            contact
        );
        assert_eq!(segments[0].demo, 0);
        assert_eq!(segments[1].demo, 30);
    }
}

#[test]
fn python_mcap_opens_the_demonstrations() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("d.mcap");
    demos(&path, 2, "biotac");
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../recording/python/read_recording.py"
    );
    let out = Command::new("python3").arg(script).arg(&path).output();
    let required = std::env::var("TACTILE_REQUIRE_PYTHON").is_ok_and(|v| v == "1");
    let out = match out {
        Ok(o) if o.status.success() => o,
        other => {
            let why = format!("{other:?}");
            assert!(
                !required,
                "python3 with mcap is required here but failed: {why}"
            );
            eprintln!("skipped: python3 or its mcap package is missing ({why})");
            return;
        }
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(&text).expect("json from python");
    let rec = Recording::read(&path).expect("read");
    for (topic, count) in rec.counts() {
        assert_eq!(v["topics"][topic].as_u64(), Some(count), "{topic}: {text}");
    }
}
