//! The servo closed through ROS 2 (issue 35): the simulator is the robot (`tactile-sim run`
//! under a prefix of its own), a "ROS 2 robot" written with Eclipse Cyclone DDS's Python binding
//! (`ros2/peers/cyclone_robot.py --sim-prefix`) carries its tactile samples onto ROS 2 as
//! `biotac_sensors/msg/BioTacHand`, its tool frame as `/tf` and the `TwistStamped` it receives
//! back to the simulator; `tactile-ros2` bridges ROS 2 to `tactiled` under a second prefix. No
//! iceoryx2 service joins the simulator and the daemon: everything they exchange crosses DDS.
//!
//! Checked, over real processes, shared memory and DDS:
//! - 20 targets of `tactile-sim eval --attach --servo-prefix` (real time, evaluation seed 2):
//!   at least 18 reached and held (the holding rule: still at the end);
//! - the bridge's ROS 2 services, called by the robot's DDS (`std_srvs` on `rq/`/`rr/` topics):
//!   `calibrate`, `capture_target`, `enable` true and false, each answered by the daemon;
//!   `/diagnostics` says the servo's state while it runs and goes STALE once it is gone;
//! - `tactiled` killed (SIGKILL) while it drives the arm (target and enable set through the
//!   services): the bridge repeats the last command on at most `watchdog_periods - 1` ticks
//!   and then publishes zero twist (so within two periods of its last command), says so in its
//!   log, and the robot stops.
//!
//! Skipped without cyclonedds or iceoryx2 for Python, unless `TACTILE_REQUIRE_PYTHON=1` (as in
//! `.ci/run`). Takes about five minutes (real time).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use serde_json::Value;
use tactile_ipc::{ServiceNames, ServoStateCode};
use tactile_tests::system::{self, wait_status};
use tactile_tests::{Proc, binary, workspace_root};

const TARGETS: u32 = 20;

#[test]
#[allow(clippy::too_many_lines)]
fn the_servo_reaches_and_holds_targets_through_ros2_and_stops_when_the_daemon_dies() {
    if !system::cyclone_or_skip("the ROS 2 closed loop")
        || !system::python_or_skip("the ROS 2 closed loop (its robot)")
    {
        return;
    }
    let sim_names = ServiceNames::unique("test-ros2-robot").expect("prefix");
    let servo = ServiceNames::unique("test-ros2-servo").expect("prefix");
    let domain = system::dds_domain(50);
    let dir = tempfile::tempdir().expect("tmp");
    let (daemon_cfg, _) = system::realtime_configs(dir.path(), &servo, 10, "");
    let sim_cfg = dir.path().join("robot-sim.toml");
    std::fs::write(
        &sim_cfg,
        format!(
            "[ipc]\nprefix = \"{}\"\n[sim]\nmode = \"realtime\"\n",
            sim_names.prefix()
        ),
    )
    .expect("sim.toml");
    let bridge_cfg = dir.path().join("ros2.toml");
    std::fs::write(
        &bridge_cfg,
        format!(
            "[ipc]\nprefix = \"{}\"\n[node]\ndomain_id = {domain}\n",
            servo.prefix()
        ),
    )
    .expect("ros2.toml");
    let path = |p: &std::path::Path| p.to_str().expect("utf8").to_owned();
    let sim_arg = path(&sim_cfg);
    let mut sim = Proc::spawn("tactile-sim", &["--config", &sim_arg, "run"]);
    let mut daemon = Proc::spawn("tactiled", &["--config", &path(&daemon_cfg)]);
    let mut bridge = Proc::spawn("tactile-ros2", &["--config", &path(&bridge_cfg)]);
    let mut child = Command::new("python3")
        .arg(workspace_root().join("ros2/peers/cyclone_robot.py"))
        .args(["--domain", &domain.to_string(), "--sim-prefix"])
        .arg(sim_names.prefix())
        .args([
            "--seconds",
            "0",
            "--pose-source",
            "tf",
            "--pose-topic",
            "/tf",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 cyclone_robot.py");
    let out = child.stdout.take().expect("stdout");
    let robot = Proc::adopt("cyclone_robot.py", child);
    let report = std::thread::spawn(move || {
        BufReader::new(out)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<String>>()
    });

    // The daemon serving the samples the bridge carries, calibrated off contact.
    let node = system::node();
    let status = system::status_sub(&node, &servo);
    system::wait_calibrated(&status);
    // A ROS 2 client's call of the bridge's service (the robot's DDS), its JSON reply.
    let peer = workspace_root().join("ros2/peers/cyclone_robot.py");
    let ros = |args: &[&str]| -> Value {
        let out = Command::new("python3")
            .arg(&peer)
            .args(["--domain", &domain.to_string(), "--seconds", "30"])
            .args(args)
            .output()
            .expect("python3 cyclone_robot.py");
        assert!(out.status.success(), "cyclone_robot.py {args:?}: {out:?}");
        serde_json::from_slice(&out.stdout).expect("a JSON reply")
    };
    let unix_now = || {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .expect("clock")
            .as_secs_f64()
            .to_string()
    };
    let r = ros(&["--call", "/tactile_ros2/calibrate"]);
    assert_eq!(r["success"], true, "{r}");
    println!("calibrate through ROS 2: {r}");

    // 20 targets through ROS 2.
    let eval = Command::new(binary("tactile-sim").expect("tactile-sim"))
        .args(["--config", &sim_arg, "--seed", "2", "eval", "--attach"])
        .args(["--servo-prefix", servo.prefix()])
        .args(["--trials", &TARGETS.to_string(), "--timeout", "8", "--json"])
        .output()
        .expect("tactile-sim eval");
    let stderr = String::from_utf8_lossy(&eval.stderr);
    assert!(eval.status.success(), "eval: {stderr}");
    let v: Value = serde_json::from_slice(&eval.stdout).expect("eval JSON");
    let succeeded = v["trials"]
        .as_array()
        .expect("trials")
        .iter()
        .filter(|t| t["success"] == true)
        .count();
    println!("{stderr}");
    println!("through ROS 2: {succeeded} of {TARGETS} targets reached and held");
    assert!(
        succeeded * 10 >= TARGETS as usize * 9,
        "{succeeded} of {TARGETS}: {stderr}"
    );

    // The servo's status on /diagnostics.
    let d = ros(&["--diagnostics", "--after", &unix_now()]);
    println!("diagnostics: {d}");
    assert_eq!(d[0]["hardware_id"], servo.prefix(), "{d}");
    assert!(d[0]["level"].as_u64().is_some_and(|l| l <= 1), "{d}");
    assert!(d[0]["values"]["state"].is_string(), "{d}");
    let r = ros(&["--call", "/tactile_ros2/enable", "--data", "false"]);
    assert_eq!(r["success"], true, "{r}");

    // The daemon killed while it drives the arm toward a target 6 mm away, the target and the
    // enable given through the bridge's services.
    let place = |u: &str| {
        let out = Command::new(binary("tactile-sim").expect("tactile-sim"))
            .args([
                "--config",
                &sim_arg,
                "ctl",
                "place-contact",
                "--",
                u,
                "0.3",
                "2",
            ])
            .output()
            .expect("tactile-sim ctl");
        assert!(out.status.success(), "place-contact: {out:?}");
    };
    place("-0.006");
    wait_status(&status, 30, "in contact, idle", |s| {
        s.state == ServoStateCode::Idle as u32
    });
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let r = ros(&["--call", "/tactile_ros2/capture_target"]);
    assert_eq!(r["success"], true, "{r}");
    place("0.0");
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let r = ros(&["--call", "/tactile_ros2/enable", "--data", "true"]);
    assert_eq!(r["success"], true, "{r}");
    println!("enable through ROS 2: {r}");
    wait_status(&status, 30, "servoing, moving", |s| {
        s.state == ServoStateCode::Servoing as u32 && s.twist.iter().any(|c| *c != 0.0)
    });
    std::thread::sleep(std::time::Duration::from_millis(100));
    daemon.kill9();
    std::thread::sleep(std::time::Duration::from_secs(1));
    // Gone: the diagnostics say so, and a service call is answered with why.
    let d = ros(&["--diagnostics", "--after", &unix_now()]);
    assert_eq!(d[0]["level"], 3, "STALE: {d}");
    let r = ros(&["--call", "/tactile_ros2/enable", "--data", "true"]);
    assert_eq!(r["success"], false, "{r}");
    println!("enable with the daemon gone: {r}");
    robot.signal(libc::SIGTERM);
    let lines = report.join().expect("the robot's report");
    bridge.signal(libc::SIGTERM);
    let (code, bridge_log) = bridge.stop();
    sim.signal(libc::SIGTERM);
    let _ = sim.stop();
    assert_eq!(code, Some(0), "{bridge_log}");
    let r: Value = lines
        .iter()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .expect("the robot's JSON report");
    println!("the robot: {r}");
    let repeats = r["last_moving_repeats"].as_u64().expect("repeats");
    assert!(
        repeats < 2,
        "the last command was repeated {repeats} times before the zero twist (watchdog_periods 2): \
         {r}"
    );
    assert!(
        r["zeros_after"].as_u64().is_some_and(|n| n >= 20),
        "zero twists after the daemon died: {r}"
    );
    assert!(
        bridge_log.contains("no command from tactiled for"),
        "{bridge_log}"
    );
    assert!(
        !bridge_log.contains("ERROR"),
        "the bridge logged an error: {bridge_log}"
    );
}
