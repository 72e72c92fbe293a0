//! `tactile-ros2` against an independent ROS 2 implementation: a "ROS 2 robot" written with
//! Eclipse Cyclone DDS's Python binding (`ros2/peers/cyclone_robot.py`) publishes a tactile
//! message, the tool's pose and the arm's joints at 100 Hz and prints the `TwistStamped` it
//! receives; this test plays the daemon on the iceoryx2 side (reads the samples and robot
//! states, sends twist commands). Checked, for `biotac_sensors/msg/BioTacHand` and for
//! `sr_robot_msgs/msg/BiotacAll`: the chosen finger's electrodes arrive as `TactileSample`s,
//! the pose, the named joints and the arm's executed twist as `RobotState`s; a count outside 0..=4095 is refused with a
//! log line and never passed on; the daemon's twist reaches ROS in its frame, repeated on at
//! most one tick once the daemon stops commanding, and then the bridge's watchdog publishes
//! zero. Each run takes a DDS domain and a service prefix of its own. Skipped without
//! cyclonedds, unless `TACTILE_REQUIRE_PYTHON=1` (as in `.ci/run`). The services and the
//! diagnostics are checked against a real `tactiled` in `ros2_closed_loop.rs`.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tactile_ipc::services::{self, Access::OpenOrCreate};
use tactile_ipc::{RobotState, ServiceNames, TactileSample, TwistCommand};
use tactile_tests::{Proc, workspace_root};

/// What one run of the bridge gave.
struct Carried {
    samples: Vec<TactileSample>,
    states: Vec<RobotState>,
    /// The twists the robot received, as JSON.
    twists: Vec<serde_json::Value>,
    commands_sent: u64,
    stderr: String,
}

/// The bridge with `config` (its prefix and domain added) beside the robot run with `args`,
/// this test playing the daemon: it answers samples with a twist for 2 s once 50 came, then
/// stops commanding.
fn carry(config: &str, args: &[&str], offset: u32) -> Carried {
    let names = ServiceNames::unique("test-ros2").expect("prefix");
    let domain = tactile_tests::system::dds_domain(offset);
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = dir.path().join("ros2.toml");
    std::fs::write(
        &cfg,
        format!(
            "[ipc]\nprefix = \"{}\"\n[node]\ndomain_id = {domain}\n{config}",
            names.prefix()
        ),
    )
    .expect("config");
    let node = services::node().expect("node");
    let samples = services::subscriber::<TactileSample>(&node, &names, OpenOrCreate).expect("sub");
    let states = services::subscriber::<RobotState>(&node, &names, OpenOrCreate).expect("sub");
    let commands = services::publisher::<TwistCommand>(&node, &names, OpenOrCreate).expect("pub");
    let mut bridge = Proc::spawn("tactile-ros2", &["--config", cfg.to_str().expect("utf8")]);

    let peer = workspace_root().join("ros2/peers/cyclone_robot.py");
    let mut robot = Command::new("python3")
        .arg(&peer)
        .args(["--domain", &domain.to_string(), "--seconds", "6"])
        .args(["--bad-at", "150"])
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 cyclone_robot.py");
    let out = robot.stdout.take().expect("stdout");
    let lines = std::thread::spawn(move || {
        BufReader::new(out)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<String>>()
    });
    let mut got = Vec::new();
    let mut poses = Vec::new();
    let mut commanding: Option<Instant> = None;
    let mut sent = 0u64;
    let deadline = Instant::now() + Duration::from_secs(60);
    while robot.try_wait().expect("wait").is_none() {
        assert!(
            Instant::now() < deadline,
            "the robot did not finish in 60 s"
        );
        while let Some(s) = samples.receive().expect("receive") {
            got.push(*s);
            if got.len() == 50 {
                commanding = Some(Instant::now());
            }
            if commanding.is_some_and(|t| t.elapsed() < Duration::from_secs(2)) {
                commands
                    .send_copy(TwistCommand {
                        seq: sent,
                        timestamp_ns: tactile_ipc::clock::monotonic_ns(),
                        sample_seq: s.seq,
                        sample_timestamp_ns: s.timestamp_ns,
                        twist: [0.001, 0.0, 0.0, 0.0, 0.0, 0.02],
                        state: 2,
                        _reserved: 0,
                    })
                    .expect("send");
                sent += 1;
            }
        }
        while let Some(s) = states.receive().expect("receive") {
            poses.push(*s);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let lines = lines.join().expect("reader");
    // Stop signals in a burst, as a supervisor may repeat them: each one landing on a thread of
    // RustDDS rather than the bridge's signal thread ended its event loop with EINTR and the
    // shutdown logged an error per entity (4 of 30 stops before the signal thread).
    bridge.signal(libc::SIGTERM);
    bridge.signal(libc::SIGTERM);
    let (code, stderr) = bridge.stop();
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        !stderr.contains("ERROR"),
        "the bridge logged an error: {stderr}"
    );
    Carried {
        samples: got,
        states: poses,
        twists: lines
            .iter()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter(|v| v.get("linear").is_some())
            .collect(),
        commands_sent: sent,
        stderr,
    }
}

/// The samples are finger 1's electrodes (1000 + k % 10 + i), numbered by one, and the refused
/// message's count never among them.
fn check_samples(c: &Carried) {
    assert!(
        c.samples.len() > 200,
        "{} samples: {}",
        c.samples.len(),
        c.stderr
    );
    for s in &c.samples {
        let base = s.counts[0];
        assert!((1000..1010).contains(&base), "{s:?}");
        assert!(
            s.counts
                .iter()
                .enumerate()
                .all(|(i, c)| *c == base + i as u16),
            "{s:?}"
        );
    }
    assert!(
        c.samples.windows(2).all(|w| w[1].seq == w[0].seq + 1),
        "sequence numbers count by one"
    );
}

#[test]
fn the_bridge_carries_a_ros_biotac_pose_and_joints_in_and_the_twist_out_and_stops_it() {
    if !tactile_tests::system::cyclone_or_skip("the ROS 2 bridge test") {
        return;
    }
    let c = carry(
        "[tactile]\nfinger = 1\n[pose]\nsource = \"pose_stamped\"\ntopic = \"/tool_pose\"\n\
         twist_topic = \"/tool_twist\"\n[joints]\ntopic = \"/joint_states\"\n\
         names = [\"j3\", \"j1\"]\n",
        &[],
        0,
    );
    check_samples(&c);
    assert!(
        c.stderr.contains("refused") && c.stderr.contains("E5") && c.stderr.contains("5000"),
        "{}",
        c.stderr
    );
    // The pose: (0.5, 0, 0.3), rotated 180 degrees about x; the joints j3 and j1 in that order.
    assert!(c.states.len() > 200, "{} robot states", c.states.len());
    let p = c.states[c.states.len() - 1];
    assert_eq!(p.ee_position, [0.5, 0.0, 0.3]);
    let expected = [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0];
    assert!(
        p.ee_rotation
            .iter()
            .zip(expected)
            .all(|(a, b)| (a - b).abs() < 1e-12),
        "{p:?}"
    );
    assert_eq!(
        p.joint_positions[..3],
        [0.30000000000000004, 0.1, 0.0],
        "{p:?}"
    );
    assert_eq!(p.joint_velocities[..2], [0.03, 0.01], "{p:?}");
    // The executed twist from the arm's own topic, not differenced from the (fixed) pose.
    assert_eq!(p.ee_twist, [0.004, 0.0, 0.0, 0.0, 0.0, -0.2], "{p:?}");

    // Out: the daemon's twist in the base frame, then zero once it stopped.
    let moving = |v: &serde_json::Value| v["linear"][0].as_f64() == Some(0.001);
    let first = c
        .twists
        .iter()
        .position(moving)
        .expect("the daemon's twist reached ROS");
    let last = c.twists.iter().rposition(moving).expect("moving");
    assert_eq!(c.twists[first]["angular"][2].as_f64(), Some(0.02));
    assert_eq!(c.twists[first]["frame"], "base_link");
    assert!(
        c.commands_sent > 100 && last > first,
        "{} commands",
        c.commands_sent
    );
    // The last command's twist (its stamp) comes at most twice: when it arrived and on one
    // tick while it was younger than watchdog_periods (2) periods.
    let stamp = |v: &serde_json::Value| (v["sec"].as_i64(), v["nanosec"].as_i64());
    let repeats = c.twists[..=last]
        .iter()
        .filter(|v| stamp(v) == stamp(&c.twists[last]))
        .count();
    assert!(
        repeats <= 2,
        "the last command's twist came {repeats} times"
    );
    let after = &c.twists[last + 1..];
    assert!(
        after.len() > 50 && after.iter().all(|v| v["linear"][0].as_f64() == Some(0.0)),
        "{} twists after the last command, all zero?",
        after.len()
    );
    assert!(
        c.stderr.contains("no command from tactiled for"),
        "{}",
        c.stderr
    );
}

#[test]
fn the_bridge_reads_a_shadow_hand_biotac_all_and_refuses_a_negative_count() {
    if !tactile_tests::system::cyclone_or_skip("the ROS 2 bridge test") {
        return;
    }
    let c = carry(
        "[tactile]\ntopic = \"/rh/tactile\"\nmessage = \"biotac_all\"\nfinger = 1\n\
         [pose]\nsource = \"pose_stamped\"\ntopic = \"/tool_pose\"\n",
        &["--message", "biotac_all", "--tactile-topic", "/rh/tactile"],
        1,
    );
    check_samples(&c);
    assert!(
        c.stderr.contains("refused") && c.stderr.contains("E5") && c.stderr.contains("-3"),
        "{}",
        c.stderr
    );
    assert!(c.states.len() > 200, "{} robot states", c.states.len());
    assert!(
        c.twists
            .iter()
            .any(|v| v["linear"][0].as_f64() == Some(0.001))
    );
}
