//! The hardware bring-up path (issue 17, item 4): the two minimal drivers,
//! `ipc/examples/minimal_driver.rs` (on `tactile-ipc` alone) and `ipc/examples/minimal_driver.py`
//! (on PyPI's iceoryx2 and ctypes alone), each drive a real `tactiled` over real iceoryx2
//! services under a prefix of its own: the daemon calibrates on its readings and serves every
//! sample; the driver accepts the daemon's commands and, when the daemon is stopped, its own
//! watchdog stops the arm. `docs/HARDWARE.md` gives the same services as `ipc/README.md`.

use std::process::{Command, Stdio};
use std::time::Duration;

use tactile_ipc::{ServiceNames, ServoReason, ServoStateCode};
use tactile_tests::system::{node, status_sub, wait_status};
use tactile_tests::{Proc, binary, workspace_root};

/// The example's binary, which `cargo test --workspace` builds with `tactile-ipc`'s tests.
fn example(name: &str) -> std::path::PathBuf {
    let tactiled = binary("tactiled").expect("tactiled");
    let path = tactiled
        .parent()
        .expect("profile dir")
        .join("examples")
        .join(name);
    assert!(
        path.is_file(),
        "{} is not built: `cargo test --workspace` builds it (or `cargo build --examples -p tactile-ipc`)",
        path.display()
    );
    path
}

/// `driver` (started by the caller, under `names`) against a fresh `tactiled`.
fn drives_tactiled(
    names: &ServiceNames,
    driver: std::process::Child,
    what: &str,
    dir: &std::path::Path,
) {
    let (dcfg, _) = tactile_tests::system::realtime_configs(dir, names, 10, "");
    let node = node();
    let status = status_sub(&node, names);
    let mut driver = Proc::adopt(what, driver);
    let mut daemon = Proc::spawn("tactiled", &["--config", dcfg.to_str().expect("utf8")]);

    let calibrating = ServoReason::Calibrating as u32;
    let first = wait_status(
        &status,
        30,
        "the daemon calibrated on the driver's readings",
        |s| s.state == ServoStateCode::NoContact as u32 && s.reason != calibrating,
    );
    std::thread::sleep(Duration::from_secs(2));
    // The newest status (the subscriber holds the last 256, about 2.5 s).
    let mut later = first;
    while let Some(s) = status.receive().expect("receive") {
        later = *s;
    }
    let served = later.cycles - first.cycles;
    let samples = later.sample_seq - first.sample_seq;
    let misses = later.deadline_misses - first.deadline_misses;
    println!("{what}: {samples} samples, {served} cycles, {misses} misses");
    // A cycle is a sample served or a miss; a miss is the driver late by more than the deadline,
    // which a busy machine makes now and then: every sample that came is still served once.
    assert_eq!(
        served - misses,
        samples,
        "every sample of the driver served"
    );
    assert!(
        samples >= 150,
        "the driver keeps 100 Hz: {samples} in about 2 s"
    );
    assert_eq!(later.rejected_samples, 0, "the driver keeps the rules");

    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "{log}");
    std::thread::sleep(Duration::from_millis(500));
    let (code, out) = driver.stop();
    assert_eq!(code, Some(0), "{out}");
    assert!(
        out.contains("no fresh command for 2 periods: arm stopped"),
        "the driver's watchdog stopped the arm when the daemon went:\n{out}"
    );
}

#[test]
fn the_minimal_driver_on_ipc_alone_drives_tactiled_and_its_watchdog_stops_the_arm() {
    let names = ServiceNames::unique("test-hw/minimal").expect("prefix");
    let dir = tempfile::tempdir().expect("tmp");
    let driver = Command::new(example("minimal_driver"))
        .args(["--prefix", names.prefix(), "--seconds", "60"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the example driver");
    drives_tactiled(&names, driver, "minimal_driver", dir.path());
}

#[test]
fn the_python_minimal_driver_drives_tactiled_and_its_watchdog_stops_the_arm() {
    if !tactile_tests::system::python_or_skip("the Python driver") {
        return;
    }
    let names = ServiceNames::unique("test-hw/python").expect("prefix");
    let dir = tempfile::tempdir().expect("tmp");
    let driver = Command::new("python3")
        .arg(workspace_root().join("ipc/examples/minimal_driver.py"))
        .args(["--prefix", names.prefix(), "--seconds", "60"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start python3 ipc/examples/minimal_driver.py");
    drives_tactiled(&names, driver, "minimal_driver.py", dir.path());
}

/// Every service `docs/HARDWARE.md` names is one of `ipc/README.md`'s, with the same pattern
/// and payload.
#[test]
fn hardware_md_names_the_services_of_the_wire_contract() {
    let root = workspace_root();
    let hw = std::fs::read_to_string(root.join("docs/HARDWARE.md")).expect("docs/HARDWARE.md");
    let ipc = std::fs::read_to_string(root.join("ipc/README.md")).expect("ipc/README.md");
    let rows = |text: &str| -> Vec<(String, String, String)> {
        text.lines()
            .filter(|l| l.starts_with("| `<prefix>/"))
            .map(|l| {
                let cells: Vec<String> = l.split('|').map(|c| c.trim().to_owned()).collect();
                (cells[1].clone(), cells[2].clone(), cells[3].clone())
            })
            .collect()
    };
    let ours = rows(&hw);
    let theirs = rows(&ipc);
    assert_eq!(ours.len(), 3, "HARDWARE.md's service table: {ours:?}");
    for (service, pattern, payload) in &ours {
        let found = theirs.iter().find(|(s, _, _)| s == service);
        assert!(found.is_some(), "{service} is not in ipc/README.md");
        assert_eq!(
            found.map(|(_, pat, pay)| (pat, pay)),
            Some((pattern, payload)),
            "{service}: pattern or payload differs from ipc/README.md"
        );
    }
}
