//! `tactile-train record` against `tactile-sim run`, as separate processes: what was received is
//! in the file, in order, and the file reads back whole.

use std::process::{Command, Stdio};

use tactile_recording::{Record, Recording, topics};
use tactile_tests::binary;

#[test]
fn a_live_recording_holds_every_stream_and_reads_back() {
    let names = tactile_ipc::ServiceNames::unique("test-e2e/record").expect("prefix");
    let prefix = names.prefix().to_owned();
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("live.mcap");
    let mut sim = Command::new(binary("tactile-sim").expect("binary"))
        .args(["--prefix", &prefix, "run", "--seconds", "4"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("sim");
    let rec = Command::new(binary("tactile-train").expect("binary"))
        .args(["--prefix", &prefix, "record", "--seconds", "2"])
        .arg("--out")
        .arg(&out)
        .output()
        .expect("record");
    let _ = sim.kill();
    let _ = sim.wait();
    let stdout = String::from_utf8_lossy(&rec.stdout);
    assert!(
        rec.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&rec.stderr)
    );
    println!("{stdout}");
    let r = Recording::read(&out).expect("read");
    assert!(r.damage.is_none(), "{:?}", r.damage);
    let counts = r.counts();
    let n = |t: &str| counts.get(t).copied().unwrap_or(0);
    assert!(n(topics::TACTILE_SAMPLE) >= 100, "{counts:?}");
    assert!(n(topics::ROBOT_STATE) >= 300, "{counts:?}");
    assert!(n(topics::GROUND_TRUTH) >= 100, "{counts:?}");
    // The file holds exactly what the recorder says it wrote.
    assert!(
        stdout.contains(&format!(
            "{}: {} messages",
            topics::TACTILE_SAMPLE,
            n(topics::TACTILE_SAMPLE)
        )),
        "{stdout}"
    );
    // Samples in increasing order.
    let seqs: Vec<u64> = r
        .records
        .iter()
        .filter_map(|x| match x {
            Record::Tactile(s) => Some(s.seq),
            _ => None,
        })
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]));
}
