//! What the tests that demonstrate live share: the recorder started and waited for, the
//! simulator's demonstrations waited out.

use std::path::Path;
use std::time::{Duration, Instant};

/// Demonstrations still running or queued on the simulator under `prefix`, from `tactile-sim
/// ctl status`; `None` while it does not answer.
pub fn demos_left(prefix: &str) -> Option<u32> {
    let out = std::process::Command::new(crate::binary("tactile-sim").ok()?)
        .args(["--prefix", prefix, "ctl", "status"])
        .stdin(std::process::Stdio::null())
        .output()
        .ok()?;
    let s = String::from_utf8_lossy(&out.stdout);
    let after = s.split("demo running ").nth(1)?;
    after.split(',').next()?.trim().parse().ok()
}

/// Wait until the simulator under `prefix` has started its planned demonstrations and ended
/// them all; panic after `secs`.
pub fn wait_demos_done(prefix: &str, secs: u64) {
    let deadline = Instant::now() + Duration::from_secs(secs);
    let mut started = false;
    loop {
        match demos_left(prefix) {
            Some(0) if started => return,
            Some(n) if n > 0 => started = true,
            _ => {}
        }
        assert!(
            Instant::now() < deadline,
            "the demonstrations did not end in {secs} s"
        );
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// Start `tactile-train --prefix PREFIX record --sensor SENSOR --out OUT` with its stderr in
/// `log`, and wait (up to 60 s) for the line that says it records: what a driver sends before
/// it is not kept.
pub fn start_recorder(prefix: &str, sensor: &Path, out: &Path, log: &Path) -> crate::Proc {
    let err = std::fs::File::create(log).expect("recorder log");
    let child = std::process::Command::new(crate::binary("tactile-train").expect("binary"))
        .args(["--prefix", prefix, "record", "--sensor"])
        .arg(sensor)
        .arg("--out")
        .arg(out)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(err)
        .spawn()
        .expect("tactile-train record");
    let proc = crate::Proc::adopt("tactile-train record", child);
    let deadline = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(log)
        .is_ok_and(|s| s.contains("tactile-train record: recording to"))
    {
        assert!(
            Instant::now() < deadline,
            "tactile-train record did not start in 60 s: {}",
            std::fs::read_to_string(log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    proc
}
