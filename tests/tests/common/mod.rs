//! What the multi-process tests share: an iceoryx2 node, the daemon's status stream, and the
//! configs of a real-time run.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use tactile_ipc::services::{self, Access};
use tactile_ipc::{ServiceNames, ServoStatus};

/// A node that leaves signals to the test harness.
pub fn node() -> Node<ipc::Service> {
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("node")
}

/// A subscriber of the daemon's status.
pub type StatusSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, ServoStatus, ()>;

/// Subscribe to the daemon's status under `names`.
pub fn status_sub(node: &Node<ipc::Service>, names: &ServiceNames) -> StatusSub {
    services::servo_status(node, names, Access::OpenOrCreate)
        .expect("status service")
        .subscriber_builder()
        .create()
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
#[allow(dead_code)] // not every test binary that includes this module runs in real time
pub fn realtime_configs(
    dir: &Path,
    names: &ServiceNames,
    calibration_samples: u32,
    extra: &str,
) -> (PathBuf, PathBuf) {
    let model = tactile_tests::workspace_root().join("models/default.safetensors");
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
#[allow(dead_code)] // not every test binary that includes this module starts them
pub fn start_sim_and_daemon(
    dir: &Path,
    names: &ServiceNames,
) -> (tactile_tests::Proc, tactile_tests::Proc) {
    let (dcfg, scfg) = realtime_configs(dir, names, 10, "");
    let sim = tactile_tests::Proc::spawn(
        "tactile-sim",
        &["--config", scfg.to_str().expect("utf8"), "run"],
    );
    let daemon =
        tactile_tests::Proc::spawn("tactiled", &["--config", dcfg.to_str().expect("utf8")]);
    (sim, daemon)
}

/// Wait until the daemon has calibrated its offsets off contact (no contact, not calibrating).
#[allow(dead_code)] // as above
pub fn wait_calibrated(sub: &StatusSub) -> ServoStatus {
    let calibrating = tactile_ipc::ServoReason::Calibrating as u32;
    wait_status(sub, 30, "the daemon calibrated, off contact", |s| {
        s.state == tactile_ipc::ServoStateCode::NoContact as u32 && s.reason != calibrating
    })
}
