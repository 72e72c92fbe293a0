//! `tactile-ros2`'s command line: the effective configuration, and a bad file refused with its
//! file, line and key before anything starts. (Its presence also makes `cargo test` build the
//! binary that `tests/tests/ros2_bridge.rs` runs.)

use std::process::Command;

fn bridge() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tactile-ros2"));
    c.env_remove("TACTILE_ROS2_CONFIG");
    c
}

#[test]
fn the_effective_configuration_is_printed_and_a_bad_one_is_refused_where_it_is_wrong() {
    let out = bridge()
        .args(["--print-config", "--domain-id", "7"])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("domain_id = 7") && text.contains("/servo_node/delta_twist_cmds"),
        "{text}"
    );

    let dir = tempfile::tempdir().expect("tmp");
    let cfg = dir.path().join("ros2.toml");
    std::fs::write(&cfg, "[twist]\nrate_hz = 0\n").expect("write");
    let out = bridge()
        .args(["--config", cfg.to_str().expect("utf8")])
        .output()
        .expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("ros2.toml") && err.contains("twist.rate_hz") && err.contains(":2"),
        "{err}"
    );
}
