//! Sample to twist through the ROS 2 bridge (issue 35, item 3), beside the iceoryx2 path in the
//! same run.
//!
//! Per run: two fresh `tactiled` with the shipped model, configured alike (no SCHED_FIFO: the
//! bridge has none either), each targeted and enabled by its own control thread
//! ([`crate::latency`]'s). One is fed over iceoryx2 by this process's [`Driver`], as every
//! driver of `docs/HARDWARE.md` feeds it; the other sits behind a fresh `tactile-ros2` on a DDS
//! domain of the run's own, fed by this process as a ROS 2 robot feeds it: a
//! `geometry_msgs/msg/PoseStamped` of the tool frame, then a `biotac_sensors/msg/BioTacHand`
//! stamped with the system clock. The same readings go to both ([`Script`]). Every period the
//! driver publishes the iceoryx2 side's sample and times its `TwistCommand`; half a period later
//! the ROS 2 side's messages, timed to the first `TwistStamped` that carries the hand message's
//! stamp (the bridge stamps a twist with the stamp of the sample it answers). Both figures are
//! from a message leaving this process to its answer arriving here (µs). The bridge's CPU is its
//! user and system time over the measured stretch, in % of one core.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Context as _, bail};
use hdrhistogram::Histogram;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use ros2_client::{
    Context, ContextOptions, NodeName, NodeOptions, Publisher, QosProfile, Subscription,
};
use serde::Serialize;
use tactile_hil_sim::supervise::ChildGuard;
use tactile_ipc::ServiceNames;
use tactile_ipc::clock::{monotonic_ns, precise_timers, sleep_until_ns};
use tactile_ros2::bridge::topic;
use tactile_ros2::msgs::{
    BioTacData, BioTacHand, Header, Pose, PoseStamped, Quaternion, Time, TwistStamped, Vector3,
};

use crate::driver::Driver;
use crate::latency::control::{Control, control_thread};
use crate::script::{Frame, Script};
use crate::stats::{self, Percentiles};

/// The tactile period (100 Hz, the BioTac's rate).
const PERIOD_NS: u64 = 10_000_000;
/// How long before a slot the driver stops sleeping and polls the clock.
const SPIN_NS: u64 = 250_000;

/// How to run the bridge's benchmark.
#[derive(Debug, Clone)]
pub struct Ros2Settings {
    /// Measured time per run (s).
    pub seconds: f64,
    /// Runs, each with fresh processes.
    pub runs: u32,
    /// Where `tactiled` and `tactile-ros2` are.
    pub bin_dir: PathBuf,
    /// The model both daemons load.
    pub model: PathBuf,
    /// Settling time in contact before measuring (s).
    pub settle_seconds: f64,
}

/// One run.
#[derive(Debug, Clone, Serialize)]
pub struct Ros2Run {
    /// Sample to `TwistCommand`, iceoryx2 (µs).
    pub iceoryx2: Percentiles,
    /// `BioTacHand` to `TwistStamped`, through `tactile-ros2` (µs).
    pub ros2: Percentiles,
    /// Samples of the iceoryx2 side with no answer within half a period.
    pub iceoryx2_unanswered: u64,
    /// Hand messages with no twist within half a period.
    pub ros2_unanswered: u64,
    /// The bridge's CPU over the measured stretch (% of one core).
    pub bridge_cpu_percent: f64,
    /// Each daemon's deadline misses at the end (iceoryx2 side, ROS 2 side).
    pub daemon_deadline_misses: [u64; 2],
}

/// The runs and their medians.
#[derive(Debug, Clone, Serialize)]
pub struct Ros2Result {
    /// Measured seconds per run.
    pub seconds: f64,
    /// Each run.
    pub runs: Vec<Ros2Run>,
    /// Median of the runs' percentiles, iceoryx2 side (µs).
    pub iceoryx2: Percentiles,
    /// Median of the runs' percentiles, ROS 2 side (µs).
    pub ros2: Percentiles,
    /// Median of the runs' bridge CPU (% of one core).
    pub bridge_cpu_percent: f64,
}

/// Run the benchmark.
///
/// # Errors
///
/// A binary missing, a process failing to start or dying, DDS or iceoryx2 failing.
pub fn run(set: &Ros2Settings, mut progress: impl FnMut(&str)) -> anyhow::Result<Ros2Result> {
    for bin in ["tactiled", "tactile-ros2"] {
        if !set.bin_dir.join(bin).is_file() {
            bail!(
                "{} not found; build it first: cargo build --release -p tactile-daemon -p \
                 tactile-ros2",
                set.bin_dir.join(bin).display()
            );
        }
    }
    let script = Script::new(200, 500)?;
    let _ = precise_timers();
    let mut runs = Vec::new();
    for r in 0..set.runs {
        progress(&format!(
            "ros2: run {} of {}, {:.0} s: sample to twist through tactile-ros2 beside iceoryx2",
            r + 1,
            set.runs,
            set.seconds
        ));
        runs.push(run_once(set, &script, r)?);
    }
    let median = |f: fn(&Ros2Run) -> Percentiles| {
        Percentiles::median_of(&runs.iter().map(f).collect::<Vec<_>>())
    };
    Ok(Ros2Result {
        seconds: set.seconds,
        iceoryx2: median(|r| r.iceoryx2),
        ros2: median(|r| r.ros2),
        bridge_cpu_percent: stats::median(runs.iter().map(|r| r.bridge_cpu_percent)),
        runs,
    })
}

/// This process as the ROS 2 robot: the pose and hand publishers, the twist subscription.
struct Robot {
    hands: Publisher<BioTacHand>,
    poses: Publisher<PoseStamped>,
    twists: Subscription<TwistStamped>,
    _node: ros2_client::Node,
}

impl Robot {
    fn open(domain: u16) -> anyhow::Result<Self> {
        let ctx = Context::with_options(ContextOptions::new().domain_id(domain))
            .map_err(|e| anyhow::anyhow!("DDS on domain {domain}: {e:?}"))?;
        let name = NodeName::new("/", "tactile_bench_robot")
            .map_err(|e| anyhow::anyhow!("node name: {e:?}"))?;
        let mut node = ctx
            .new_node(name, NodeOptions::new())
            .map_err(|e| anyhow::anyhow!("the ROS 2 node: {e:?}"))?;
        // As a sensor driver publishes: best effort, the newest.
        let sensor = QosProfile::subscription_default();
        let hands = node
            .create_publisher(
                &topic::<BioTacHand>(&node, "bench", "/biotac_pub", &sensor)?,
                None,
            )
            .map_err(|e| anyhow::anyhow!("publishing BioTacHand: {e:?}"))?;
        let poses = node
            .create_publisher(
                &topic::<PoseStamped>(&node, "bench", "/tool_pose", &sensor)?,
                None,
            )
            .map_err(|e| anyhow::anyhow!("publishing PoseStamped: {e:?}"))?;
        let reliable = QosProfile::publisher_default()
            .history(ros2_client::qos::History::KeepLast { depth: 16 });
        let t = topic::<TwistStamped>(&node, "bench", "/servo_node/delta_twist_cmds", &reliable)?;
        let twists = node
            .create_subscription(&t, None)
            .map_err(|e| anyhow::anyhow!("subscribing to TwistStamped: {e:?}"))?;
        Ok(Self {
            hands,
            poses,
            twists,
            _node: node,
        })
    }

    /// Publish `frame`'s pose, then its reading as a hand message stamped now; the stamp and
    /// when the hand message's publish began (monotonic ns).
    fn publish(&self, frame: &Frame) -> anyhow::Result<(Time, u64)> {
        let r = &frame.robot;
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_row_slice(&r.ee_rotation),
        ));
        let p = r.ee_position;
        self.poses
            .publish(PoseStamped {
                header: Header {
                    stamp: tactile_ros2::convert::ros_now(),
                    frame_id: "base_link".into(),
                },
                pose: Pose {
                    position: Vector3 {
                        x: p[0],
                        y: p[1],
                        z: p[2],
                    },
                    orientation: Quaternion {
                        x: q.i,
                        y: q.j,
                        z: q.k,
                        w: q.w,
                    },
                },
            })
            .map_err(|e| anyhow::anyhow!("publishing the pose: {e:?}"))?;
        let stamp = tactile_ros2::convert::ros_now();
        let hand = BioTacHand {
            header: Header {
                stamp,
                frame_id: "hand".into(),
            },
            hand_id: "bench".into(),
            bt_data: vec![BioTacData {
                electrode_data: frame.counts,
                ..BioTacData::default()
            }],
            ..BioTacHand::default()
        };
        let before = monotonic_ns();
        self.hands
            .publish(hand)
            .map_err(|e| anyhow::anyhow!("publishing the hand message: {e:?}"))?;
        Ok((stamp, before))
    }
}

/// The messages whose answers are awaited: the iceoryx2 side's sample (its sequence number,
/// stamp, whether measured) and the ROS 2 side's hand messages (stamp, publish time, whether
/// measured).
#[derive(Default)]
struct Waiting {
    iceoryx2: Option<(u64, u64, bool)>,
    ros2: std::collections::VecDeque<(Time, u64, bool)>,
}

impl Waiting {
    /// Look for answers until `until_ns`: spinning while the iceoryx2 side's is awaited (it
    /// comes within microseconds), else in steps of 20 µs (the ROS 2 side's take a
    /// millisecond or more; the step is the resolution of its arrival times). An answer is
    /// recorded in `hist` (0 iceoryx2, 1 ROS 2) when measured; a message a period old without
    /// one is counted in `unanswered`.
    fn poll_until(
        &mut self,
        until_ns: u64,
        driver: &Driver,
        robot: &Robot,
        hist: &mut [Histogram<u64>; 2],
        unanswered: &mut [u64; 2],
    ) -> anyhow::Result<()> {
        loop {
            let now = monotonic_ns();
            if let Some((seq, sent, measured)) = self.iceoryx2 {
                if let Some(a) = driver.answer(seq, 0, false)? {
                    if measured {
                        stats::record(&mut hist[0], a.arrived_ns.saturating_sub(sent));
                    }
                    self.iceoryx2 = None;
                } else if now > sent + PERIOD_NS {
                    unanswered[0] += u64::from(measured);
                    self.iceoryx2 = None;
                }
            }
            while let Ok(Some((t, _))) = robot.twists.take() {
                let at = monotonic_ns();
                if let Some(i) = self.ros2.iter().position(|w| w.0 == t.header.stamp)
                    && let Some((_, sent, measured)) = self.ros2.remove(i)
                    && measured
                {
                    stats::record(&mut hist[1], at.saturating_sub(sent));
                }
            }
            while self.ros2.front().is_some_and(|w| now > w.1 + PERIOD_NS) {
                if let Some((_, _, measured)) = self.ros2.pop_front() {
                    unanswered[1] += u64::from(measured);
                }
            }
            let now = monotonic_ns();
            if now >= until_ns {
                return Ok(());
            }
            if self.iceoryx2.is_some() || until_ns - now < SPIN_NS {
                std::hint::spin_loop();
            } else {
                sleep_until_ns(now + 20_000);
            }
        }
    }
}

/// `tactiled` under `prefix` with the model, no SCHED_FIFO, no locked memory.
fn start_daemon(set: &Ros2Settings, dir: &Path, prefix: &str) -> anyhow::Result<ChildGuard> {
    let mut cfg = tactile_config::DaemonConfig::default();
    cfg.ipc.prefix = prefix.to_owned();
    cfg.model.path = Some(set.model.clone());
    cfg.realtime.sched_fifo = false;
    cfg.realtime.lock_memory = false;
    cfg.logging.level = tactile_config::LogLevel::Warn;
    let path = dir.join(format!("{}.toml", prefix.replace('/', "-")));
    std::fs::write(&path, tactile_config::to_toml(&cfg))
        .with_context(|| format!("writing {}", path.display()))?;
    let mut cmd = Command::new(set.bin_dir.join("tactiled"));
    cmd.arg("--config").arg(path);
    ChildGuard::start("tactiled", cmd)
}

#[allow(
    clippy::too_many_lines,
    reason = "one run in the order it happens: the processes, the exchange slot by slot, the \
              figures"
)]
fn run_once(set: &Ros2Settings, script: &Script, run: u32) -> anyhow::Result<Ros2Run> {
    let dir = tempfile::tempdir().context("a temporary directory")?;
    let direct = ServiceNames::unique("bench/ros2-iceoryx2")?;
    let bridged = ServiceNames::unique("bench/ros2-bridged")?;
    let domain = (100 + (std::process::id() + run) % 100) as u16;
    let mut driver = Driver::open(&direct)?;
    let mut daemons = [
        start_daemon(set, dir.path(), direct.prefix())?,
        start_daemon(set, dir.path(), bridged.prefix())?,
    ];
    let bridge_cfg = dir.path().join("ros2.toml");
    std::fs::write(
        &bridge_cfg,
        format!(
            "[ipc]\nprefix = \"{}\"\n[node]\ndomain_id = {domain}\n[pose]\nsource = \
             \"pose_stamped\"\ntopic = \"/tool_pose\"\n",
            bridged.prefix()
        ),
    )?;
    let mut cmd = Command::new(set.bin_dir.join("tactile-ros2"));
    cmd.arg("--config").arg(&bridge_cfg);
    cmd.env("TACTILE_LOG", "warn,rustdds=error,ros2_client=error");
    let mut bridge = ChildGuard::start("tactile-ros2", cmd)?;
    let robot = Robot::open(domain)?;

    let done = Arc::new(AtomicBool::new(false));
    let (controls, rxs): (Vec<_>, Vec<_>) = [&direct, &bridged]
        .into_iter()
        .map(|names| {
            let (tx, rx) = mpsc::channel();
            let (names, target, done) = (names.clone(), script.target_reading, Arc::clone(&done));
            let thread = std::thread::spawn(move || control_thread(names, target, done, tx));
            (thread, rx)
        })
        .unzip();

    let mut hist: [Histogram<u64>; 2] = std::array::from_fn(|_| stats::histogram());
    let mut unanswered = [0u64; 2];
    let mut enabled = 0;
    let mut finals = [0u64; 2];
    let start = monotonic_ns() + PERIOD_NS;
    // Measuring from (monotonic ns), once both are enabled and settled; the bridge's CPU then.
    let mut measure: Option<(u64, f64)> = None;
    let bridge_pid = bridge.pid().context("the bridge's pid")?;
    let mut k = 0u64;
    let mut waiting = Waiting::default();
    loop {
        let slot = start + k * PERIOD_NS;
        k += 1;
        let now = monotonic_ns();
        if let Some((from, _)) = measure
            && now >= from + (set.seconds * 1e9) as u64
        {
            break;
        }
        if now > slot + PERIOD_NS / 4 {
            continue; // woken late: skip the slot rather than publish closer than half a period
        }
        waiting.poll_until(slot, &driver, &robot, &mut hist, &mut unanswered)?;
        let frame = if enabled == 2 {
            &script.on[(k as usize) % script.on.len()]
        } else {
            &script.off[(k as usize) % script.off.len()]
        };
        let measuring = measure.is_some_and(|(from, _)| slot >= from);
        // The iceoryx2 side at the slot, the ROS 2 side half a period later; each answer is
        // looked for until a period after its message (then it is unanswered), meanwhile.
        let p = driver.publish(frame)?;
        if let Some((_, _, m)) = waiting.iceoryx2.replace((p.seq, p.timestamp_ns, measuring))
            && m
        {
            unanswered[0] += 1;
        }
        let half = slot + PERIOD_NS / 2;
        waiting.poll_until(half, &driver, &robot, &mut hist, &mut unanswered)?;
        let (stamp, sent) = robot.publish(frame)?;
        waiting.ros2.push_back((stamp, sent, measuring));
        let next = slot + PERIOD_NS - SPIN_NS;
        waiting.poll_until(next, &driver, &robot, &mut hist, &mut unanswered)?;
        for rx in &rxs {
            while let Ok(m) = rx.try_recv() {
                if let Control::Enabled = m? {
                    enabled += 1;
                    if enabled == 2 {
                        let from = monotonic_ns() + (set.settle_seconds * 1e9) as u64;
                        measure = Some((from, 0.0));
                    }
                }
            }
        }
        if let Some((from, cpu)) = &mut measure
            && *cpu == 0.0
            && monotonic_ns() >= *from
        {
            *cpu = crate::procfs::cpu_seconds(bridge_pid).unwrap_or(f64::NAN);
        }
        if k.is_multiple_of(100) {
            driver.update_connections();
            for d in &mut daemons {
                d.check()?;
            }
            bridge.check()?;
        }
        if measure.is_none() && k > 3000 {
            bail!("the daemons were not both targeted and enabled within 30 s");
        }
    }
    let (from, cpu0) = measure.context("measured")?;
    let cpu1 = crate::procfs::cpu_seconds(bridge_pid).unwrap_or(f64::NAN);
    let wall = monotonic_ns().saturating_sub(from) as f64 * 1e-9;
    done.store(true, Ordering::Relaxed);
    for c in controls {
        let _ = c.join();
    }
    for (rx, last) in rxs.iter().zip(&mut finals) {
        while let Ok(m) = rx.try_recv() {
            if let Control::Final(misses, _, _) = m? {
                *last = misses;
            }
        }
    }
    drop(daemons);
    bridge.signal(libc::SIGTERM);
    let _ = bridge.stop();
    std::thread::sleep(Duration::from_millis(10));
    Ok(Ros2Run {
        iceoryx2: Percentiles::of(&hist[0]),
        ros2: Percentiles::of(&hist[1]),
        iceoryx2_unanswered: unanswered[0],
        ros2_unanswered: unanswered[1],
        bridge_cpu_percent: 100.0 * (cpu1 - cpu0) / wall,
        daemon_deadline_misses: finals,
    })
}
