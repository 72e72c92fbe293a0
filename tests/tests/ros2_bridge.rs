//! `tactile-ros2` against an independent ROS 2 implementation: a "ROS 2 robot" written with
//! Eclipse Cyclone DDS's Python binding (`ros2/peers/cyclone_robot.py`) publishes a BioTac hand
//! message and the tool's pose at 100 Hz and prints the `TwistStamped` it receives; this test
//! plays the daemon on the iceoryx2 side (reads the samples and robot states, sends twist
//! commands). Checked: the chosen finger's electrodes arrive as `TactileSample`s and the pose
//! as `RobotState`s; an electrode above 4095 is refused with a log line and never passed on;
//! the daemon's twist reaches ROS in its frame, and once the daemon stops commanding, the
//! bridge's watchdog publishes zero. Each run takes a DDS domain and a service prefix of its
//! own. Skipped without cyclonedds, unless `TACTILE_REQUIRE_PYTHON=1` (as in `.ci/run`).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tactile_ipc::services::{self, Access::OpenOrCreate};
use tactile_ipc::{RobotState, ServiceNames, TactileSample, TwistCommand};
use tactile_tests::{Proc, workspace_root};

/// Whether python3 has cyclonedds (else the test is skipped, or fails under CI).
#[allow(clippy::panic)]
fn cyclone_or_skip() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import cyclonedds.domain"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        let why = "python3 cannot import cyclonedds (python3 -m pip install cyclonedds==11.0.1)";
        if std::env::var("TACTILE_REQUIRE_PYTHON").as_deref() == Ok("1") {
            panic!("TACTILE_REQUIRE_PYTHON=1 but {why}");
        }
        eprintln!("skipping the ROS 2 bridge test: {why}");
    }
    ok
}

#[test]
#[allow(clippy::too_many_lines)]
fn the_bridge_carries_a_ros_biotac_and_pose_in_and_the_twist_out_and_stops_it() {
    if !cyclone_or_skip() {
        return;
    }
    let names = ServiceNames::unique("test-ros2").expect("prefix");
    // A domain of this run's own (0..=232 are valid), so parallel runs do not hear each other.
    let domain = 100 + std::process::id() % 100;
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = dir.path().join("ros2.toml");
    std::fs::write(
        &cfg,
        format!(
            "[ipc]\nprefix = \"{}\"\n[node]\ndomain_id = {domain}\n[tactile]\nfinger = 1\n\
             [pose]\nsource = \"pose_stamped\"\ntopic = \"/tool_pose\"\n",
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
        .args([
            "--domain",
            &domain.to_string(),
            "--seconds",
            "6",
            "--bad-at",
            "150",
        ])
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

    // Play the daemon: answer samples with a twist for 2 s once they flow, then stop.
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
    bridge.signal(libc::SIGTERM);
    let (code, stderr) = bridge.stop();
    assert_eq!(code, Some(0), "{stderr}");

    // In: finger 1's electrodes (1000 + k % 10 + i), never the refused message's 5000.
    assert!(got.len() > 200, "{} samples: {stderr}", got.len());
    for s in &got {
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
        got.windows(2).all(|w| w[1].seq == w[0].seq + 1),
        "sequence numbers count by one"
    );
    assert!(
        stderr.contains("refused") && stderr.contains("E5") && stderr.contains("5000"),
        "{stderr}"
    );
    // The pose: (0.5, 0, 0.3), rotated 180 degrees about x.
    assert!(poses.len() > 200, "{} robot states", poses.len());
    let p = poses[poses.len() - 1];
    assert_eq!(p.ee_position, [0.5, 0.0, 0.3]);
    let expected = [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0];
    assert!(
        p.ee_rotation
            .iter()
            .zip(expected)
            .all(|(a, b)| (a - b).abs() < 1e-12),
        "{p:?}"
    );

    // Out: the daemon's twist in the base frame, then zero once it stopped.
    let twists: Vec<serde_json::Value> = lines
        .iter()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("linear").is_some())
        .collect();
    let moving = |v: &serde_json::Value| v["linear"][0].as_f64() == Some(0.001);
    let first = twists
        .iter()
        .position(moving)
        .expect("the daemon's twist reached ROS");
    let last = twists.iter().rposition(moving).expect("moving");
    assert_eq!(twists[first]["angular"][2].as_f64(), Some(0.02));
    assert_eq!(twists[first]["frame"], "base_link");
    assert!(sent > 100 && last > first, "{sent} commands");
    let after = &twists[last + 1..];
    assert!(
        after.len() > 50 && after.iter().all(|v| v["linear"][0].as_f64() == Some(0.0)),
        "{} twists after the last command, all zero?",
        after.len()
    );
}
