//! What the multi-process tests share: an iceoryx2 node, the daemon's status stream, and the
//! configs of a real-time run.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use tactile_ipc::services::{self, Access};
use tactile_ipc::{ServiceNames, ServoStatus};

/// A node that leaves signals to the test harness.
pub fn node() -> Node<ipc::Service> {
    tactile_ipc::services::node().expect("node")
}

/// A subscriber of the daemon's status.
pub type StatusSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, ServoStatus, ()>;

/// Subscribe to the daemon's status under `names`.
pub fn status_sub(node: &Node<ipc::Service>, names: &ServiceNames) -> StatusSub {
    services::subscriber::<tactile_ipc::ServoStatus>(node, names, Access::OpenOrCreate)
        .expect("status subscriber")
}

/// Read statuses until `pred` holds for one (returned), or panic after `secs`.
pub fn wait_status(
    sub: &StatusSub,
    secs: u64,
    what: &str,
    mut pred: impl FnMut(&ServoStatus) -> bool,
) -> ServoStatus {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        while let Some(s) = sub.receive().expect("receive") {
            if pred(&s) {
                return *s;
            }
        }
        assert!(Instant::now() < deadline, "timed out waiting for: {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Write `daemon.toml` (the shipped model, `calibration_samples`, no SCHED_FIFO, no locked
/// memory, then `extra`) and `sim.toml` (real time) under `names` into `dir`; their paths.
pub fn realtime_configs(
    dir: &Path,
    names: &ServiceNames,
    calibration_samples: u32,
    extra: &str,
) -> (PathBuf, PathBuf) {
    let model = crate::workspace_root().join("models/default.safetensors");
    let daemon = dir.join("daemon.toml");
    std::fs::write(
        &daemon,
        format!(
            "[ipc]\nprefix = \"{}\"\n[model]\npath = \"{}\"\n[servo]\n\
             calibration_samples = {calibration_samples}\n[realtime]\nsched_fifo = false\n\
             lock_memory = false\n{extra}",
            names.prefix(),
            model.display()
        ),
    )
    .expect("daemon.toml");
    let sim = dir.join("sim.toml");
    std::fs::write(
        &sim,
        format!(
            "[ipc]\nprefix = \"{}\"\n[sim]\nmode = \"realtime\"\n",
            names.prefix()
        ),
    )
    .expect("sim.toml");
    (daemon, sim)
}

/// `tactile-sim` (real time) and `tactiled` with the shipped model under `names` (the configs of
/// [`realtime_configs`] in `dir`, 10 calibration samples), serving.
pub fn start_sim_and_daemon(dir: &Path, names: &ServiceNames) -> (crate::Proc, crate::Proc) {
    let (dcfg, scfg) = realtime_configs(dir, names, 10, "");
    let sim = crate::Proc::spawn(
        "tactile-sim",
        &["--config", scfg.to_str().expect("utf8"), "run"],
    );
    let daemon = crate::Proc::spawn("tactiled", &["--config", dcfg.to_str().expect("utf8")]);
    (sim, daemon)
}

/// Wait until the daemon has calibrated its offsets off contact (no contact, not calibrating).
pub fn wait_calibrated(sub: &StatusSub) -> ServoStatus {
    let calibrating = tactile_ipc::ServoReason::Calibrating as u32;
    wait_status(sub, 30, "the daemon calibrated, off contact", |s| {
        s.state == tactile_ipc::ServoStateCode::NoContact as u32 && s.reason != calibrating
    })
}

/// The PyPI iceoryx2 the Python peers need: the version of the Rust crate (shared-memory layouts of
/// iceoryx2 itself differ between versions).
pub const PYTHON_ICEORYX2: &str = "0.10.0";

/// Whether the Python side can run; `Err` says why not.
pub fn python_ready() -> Result<(), String> {
    let install = format!("install it with `python3 -m pip install iceoryx2=={PYTHON_ICEORYX2}`");
    let out = std::process::Command::new("python3")
        .args([
            "-c",
            "import importlib.metadata, iceoryx2; print(importlib.metadata.version('iceoryx2'))",
        ])
        .output()
        .map_err(|e| format!("cannot run python3 ({e}); {install}"))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(format!(
            "python3 cannot import iceoryx2 ({}); {install}",
            err.trim().lines().last().unwrap_or("no message")
        ));
    }
    let version = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    if version != PYTHON_ICEORYX2 {
        return Err(format!(
            "python3 has iceoryx2 {version}, not {PYTHON_ICEORYX2} as the Rust side; {install}"
        ));
    }
    Ok(())
}

/// Whether a test of `what` (a Python peer) can run: true when python3 has the right iceoryx2;
/// otherwise it says why and the test is skipped, unless `TACTILE_REQUIRE_PYTHON=1` (as in
/// `.ci/run`), where it fails.
#[allow(clippy::panic)] // a test helper
pub fn python_or_skip(what: &str) -> bool {
    match python_ready() {
        Ok(()) => true,
        Err(why) if std::env::var("TACTILE_REQUIRE_PYTHON").as_deref() == Ok("1") => {
            panic!("TACTILE_REQUIRE_PYTHON=1 but {what} cannot run: {why}")
        }
        Err(why) => {
            eprintln!("skipping {what}: {why}");
            false
        }
    }
}

/// Whether python3 has Cyclone DDS's binding (`ros2/peers/cyclone_robot.py`, the ROS 2 side of
/// the `tactile-ros2` tests): true when it does; otherwise it says why and the test is skipped,
/// unless `TACTILE_REQUIRE_PYTHON=1` (as in `.ci/run`), where it fails.
#[allow(clippy::panic)] // a test helper
pub fn cyclone_or_skip(what: &str) -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import cyclonedds.domain"])
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        let why = "python3 cannot import cyclonedds (python3 -m pip install cyclonedds==11.0.1)";
        if std::env::var("TACTILE_REQUIRE_PYTHON").as_deref() == Ok("1") {
            panic!("TACTILE_REQUIRE_PYTHON=1 but {what} cannot run: {why}");
        }
        eprintln!("skipping {what}: {why}");
    }
    ok
}

/// A DDS domain of this test process's own (0..=232 are valid), so that parallel runs do not
/// hear each other; `offset` tells two tests of one process apart.
pub fn dds_domain(offset: u32) -> u32 {
    100 + (std::process::id() + offset) % 100
}
