//! Kill storms (issue 8, item 1): with the loop running in real time (`tactile-sim run`, and
//! `tactiled` servoing the finger toward a captured target), the simulator and the daemon are
//! SIGKILLed at seeded random moments, over and over, and restarted without any clean-up by
//! hand. After each kill:
//!
//! - the simulator killed: the daemon faults (sample deadline) with zero twist within its
//!   deadline and serves again when a new simulator comes;
//! - the daemon killed: the arm stops, by the simulator's own watchdog: every robot state
//!   stamped more than two command periods after the daemon's last command executes zero twist;
//!   a new daemon cleans the dead one's resources and serves.
//!
//! One prefix of its own; the processes are killed when the test ends, whatever happens.

use std::process::Command;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use tactile_ipc::*;
use tactile_tests::system::{node, status_sub, wait_status};
use tactile_tests::{Proc, binary};

/// A small seeded generator (xorshift64*): the moments are random but the same every run.
struct Moments(u64);

impl Moments {
    fn next_ms(&mut self, lo: u64, hi: u64) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        lo + self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) % (hi - lo)
    }
}

type SimClient =
    iceoryx2::port::client::Client<ipc::Service, SimControlRequest, (), SimControlResponse, ()>;

fn sim_client(node: &Node<ipc::Service>, names: &ServiceNames) -> SimClient {
    tactile_ipc::services::client::<tactile_ipc::services::SimControl>(
        node,
        names,
        tactile_ipc::services::Access::OpenOrCreate,
    )
    .expect("sim control client")
}

/// Ask the simulator, sending again until a (new) server answers; the answer's status.
fn sim_request(client: &SimClient, req: SimControlRequest) -> u32 {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let pending = client.send_copy(req).expect("send");
        let retry = Instant::now() + Duration::from_millis(300);
        while Instant::now() < retry {
            if let Some(r) = pending.receive().expect("receive") {
                return r.status;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(Instant::now() < deadline, "the simulator does not answer");
    }
}

fn ctl(names: &ServiceNames, args: &[&str]) -> bool {
    let out = Command::new(binary("tactilectl").expect("tactilectl"))
        .args(["--prefix", names.prefix()])
        .args(args)
        .output()
        .expect("tactilectl");
    if !out.status.success() {
        eprintln!(
            "tactilectl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    out.status.success()
}

/// Lift the finger and calibrate, put it in contact, capture that as the target, move 4 mm
/// along the finger and enable: the daemon servos (moves the arm) from then on. Whether it got there is returned
/// (the storm's checks hold either way; the moving arm makes the daemon-kill check bite).
fn engage(
    client: &SimClient,
    names: &ServiceNames,
    status: &tactile_tests::system::StatusSub,
) -> bool {
    let place = |u: f64| {
        let mut req = SimControlRequest::new(1, SimControlKind::PlaceContact);
        req.skin_location = [u, 0.3];
        req.force = 2.0;
        sim_request(client, req) == ControlStatus::Ok as u32
    };
    // A new daemon calibrates its offsets on its first samples, and a daemon whose driver came
    // back calibrates anew: with the finger in contact, the contact would become the offset.
    // So: stop servoing, lift the finger (reset), calibrate, and only then touch.
    // (Calibrating is refused while the filtered reading still shows contact: it decays at 1 Hz.)
    if !ctl(names, &["disable"])
        || sim_request(client, SimControlRequest::new(1, SimControlKind::Reset))
            != ControlStatus::Ok as u32
    {
        eprintln!("engage: disable or reset refused");
        return false;
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    while !ctl(names, &["calibrate"]) {
        if Instant::now() > deadline {
            eprintln!("engage: calibrate refused for 10 s");
            return false;
        }
        std::thread::sleep(Duration::from_millis(300));
    }
    std::thread::sleep(Duration::from_secs(1));
    if !place(-0.006) {
        eprintln!("engage: PlaceContact refused");
        return false;
    }
    // The 1 Hz filter settles, then capture (refused until calibrated and in contact).
    std::thread::sleep(Duration::from_secs(3));
    let deadline = Instant::now() + Duration::from_secs(10);
    while !ctl(names, &["target", "capture"]) {
        if Instant::now() > deadline {
            eprintln!("engage: capture refused for 10 s");
            return false;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    if !place(-0.002) || !ctl(names, &["enable"]) {
        eprintln!("engage: the second PlaceContact or enable refused");
        return false;
    }
    let enabled_at = tactile_ipc::clock::monotonic_ns();
    let moving = Instant::now() + Duration::from_secs(5);
    while Instant::now() < moving {
        while let Some(s) = status.receive().expect("status") {
            if s.timestamp_ns > enabled_at
                && s.state == ServoStateCode::Servoing as u32
                && s.twist.iter().any(|v| *v != 0.0)
            {
                return true;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    eprintln!("engage: no servoing twist within 5 s of enable");
    false
}

#[test]
fn the_loop_survives_storms_of_kills_of_the_simulator_and_the_daemon() {
    let names = ServiceNames::unique("test-storm").expect("prefix");
    let dir = tempfile::tempdir().expect("tmp");
    let (dcfg, scfg) = tactile_tests::system::realtime_configs(
        dir.path(),
        &names,
        20,
        "[logging]\nlevel = \"warn\"\n",
    );
    let (dcfg, scfg) = (
        dcfg.to_str().expect("utf8").to_owned(),
        scfg.to_str().expect("utf8").to_owned(),
    );
    let node = node();
    let status = status_sub(&node, &names);
    let robot = tactile_ipc::services::subscriber::<tactile_ipc::RobotState>(
        &node,
        &names,
        tactile_ipc::services::Access::OpenOrCreate,
    )
    .expect("robot state subscriber");
    let client = sim_client(&node, &names);
    let start_sim = || Proc::spawn("tactile-sim", &["--config", &scfg, "run"]);
    let start_daemon = || Proc::spawn("tactiled", &["--config", &dcfg]);
    let mut sim = start_sim();
    let mut daemon = start_daemon();
    let mut moments = Moments(0x5eed_1234_abcd_0042);
    let period_ns = 10_000_000u64;
    let robot_tick_ns = 1_000_000_000u64 / 300;
    let mut engaged = 0;
    let rounds = 8;

    // Statuses of a killed daemon may still wait in the subscriber's buffer: only those stamped
    // after the last (re)start count.
    let mut since = tactile_ipc::clock::monotonic_ns();
    for round in 0..rounds {
        let serving = wait_status(&status, 60, "the daemon serving", |s| {
            s.timestamp_ns > since && s.cycles > 20 && s.state != ServoStateCode::Fault as u32
        });
        if engage(&client, &names, &status) {
            engaged += 1;
        }
        std::thread::sleep(Duration::from_millis(moments.next_ms(100, 2000)));
        if round % 2 == 0 {
            // The simulator dies: the daemon faults with zero twist within its deadline.
            let killed_at = tactile_ipc::clock::monotonic_ns();
            sim.kill9();
            let fault = wait_status(&status, 5, "a deadline fault", |s| {
                s.timestamp_ns > killed_at
                    && s.state == ServoStateCode::Fault as u32
                    && s.reason == ServoReason::SampleDeadline as u32
            });
            assert!(
                fault.twist.iter().all(|v| *v == 0.0),
                "round {round}: {fault:?}"
            );
            assert!(fault.cycles > serving.cycles, "round {round}");
            since = tactile_ipc::clock::monotonic_ns();
            sim = start_sim();
        } else {
            // The daemon dies: the simulator's watchdog stops the arm.
            while robot.receive().expect("robot").is_some() {}
            let killed_at = tactile_ipc::clock::monotonic_ns();
            daemon.kill9();
            let deadline = Instant::now() + Duration::from_secs(5);
            let mut stopped = 0;
            while stopped < 30 {
                assert!(
                    Instant::now() < deadline,
                    "round {round}: robot states stopped coming after the daemon died"
                );
                while let Some(r) = robot.receive().expect("robot") {
                    // The watchdog counts two command periods from when the simulator took
                    // the last command, which is at its next robot tick (300 Hz: up to 3.3 ms
                    // after it was sent, and it may be sent a moment after `killed_at`), and
                    // it checks at tick boundaries: so two periods and two ticks.
                    if r.timestamp_ns > killed_at + 2 * period_ns + 2 * robot_tick_ns {
                        assert!(
                            r.ee_twist.iter().all(|v| *v == 0.0),
                            "round {round}: the arm still moves {:?} at {} ms after the daemon died",
                            r.ee_twist,
                            (r.timestamp_ns - killed_at) / 1_000_000
                        );
                        stopped += 1;
                    }
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            since = tactile_ipc::clock::monotonic_ns();
            daemon = start_daemon();
        }
    }
    let back = wait_status(&status, 60, "serving after the storm", |s| {
        s.timestamp_ns > since && s.cycles > 20 && s.state != ServoStateCode::Fault as u32
    });
    assert!(back.cycles > 20);
    assert!(ctl(&names, &["stats"]), "tactilectl stats after the storm");
    // The storm must have had the arm moving at least in some rounds, or the daemon-kill check
    // showed nothing.
    assert!(
        engaged >= rounds / 2,
        "servoing in only {engaged} of {rounds} rounds"
    );
    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "{log}");
    drop(sim);
}
