//! The bridge's loop: ROS 2 in, iceoryx2 out, and back.
//!
//! Every pass (every 200 µs):
//! - the newest BioTac hand message becomes a `TactileSample` (the electrodes of
//!   `tactile.finger`, stamped with `CLOCK_MONOTONIC` on arrival as the contract requires,
//!   sequence numbers counting up by one), published with its event, never sooner than half a
//!   period after the last (the daemon refuses closer ones as a burst); the message's header
//!   stamp is kept for the twist that answers it;
//! - each pose (TF or `PoseStamped`) becomes a `RobotState` (position, `R_e`, the executed twist:
//!   the newest of `pose.twist_topic`, else differenced from the previous pose; the newest joint
//!   state's positions and velocities);
//! - a `TwistStamped` on `twist.topic` as soon as a command of the daemon's arrives (checked
//!   against the contract and the arm's speed limits, ramped within its acceleration limits), and, when
//!   none arrives, once every period of `twist.rate_hz`: the last command while it is younger
//!   than `twist.watchdog_periods` periods, then zero (the daemon stopped, or answers no more;
//!   logged once per stop). So after the daemon's last command at most `watchdog_periods - 1`
//!   ticks repeat it, and the zero follows `watchdog_periods` periods after it. Its stamp is the header stamp of the tactile message the command answers, so a ROS
//!   node measures the loop's latency from the sensor's stamp; zero twists are stamped now.
//!
//! A malformed or out-of-range message is refused, logged (the first of each kind, then every
//! 100th) and counted; it is never passed on.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context as _;
use ros2_client::qos::History;
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, NodeName, NodeOptions, Publisher, QosProfile,
    Subscription,
};
use tactile_config::{PoseSource, Reliability, Ros2Config, TactileMessage};
use tactile_ipc::clock::monotonic_ns;
use tactile_ipc::services::{self, Access::OpenOrCreate};
use tactile_ipc::{
    N_JOINTS, RobotState, ServiceNames, TACTILE_RATE_HZ, TactileSample, TwistCommand,
};

use crate::convert;
use crate::msgs::{
    BioTacHand, BiotacAll, Header, JointState, PoseStamped, RosType, TfMessage, Time, TwistStamped,
};
use crate::services::{Counters, Services};

/// What the bridge did, printed when it stops.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Tally {
    /// Tactile samples published.
    pub samples: u64,
    /// Robot states published.
    pub states: u64,
    /// Twists published.
    pub twists: u64,
    /// Of those, zero because no fresh command came (the watchdog).
    pub watchdog_zeros: u64,
    /// Times the watchdog tripped: commands stopped coming for `twist.watchdog_periods`.
    pub watchdog_trips: u64,
    /// Messages refused (tactile, pose, command, or not decodable).
    pub refused: u64,
}

/// A refusal's log line: the first of each kind, then every 100th.
#[derive(Default)]
struct Refusals {
    counts: [u64; 4],
}

impl Refusals {
    fn refuse(&mut self, tally: &mut Tally, kind: usize, what: &str, why: &str) {
        tally.refused += 1;
        self.counts[kind] += 1;
        let n = self.counts[kind];
        if n == 1 || n.is_multiple_of(100) {
            tracing::warn!(refused = n, "{what} refused, not passed on: {why}");
        }
    }
}

/// The topic `name` (`/ns/base`) of message `M` on `node`, the errors naming the setting `key`
/// (the bridge's topics, its diagnostics, and `tactile-bench ros2`'s robot).
///
/// # Errors
///
/// Not a ROS 2 name, or DDS refusing the topic.
pub fn topic<M: RosType>(
    node: &ros2_client::Node,
    key: &str,
    name: &str,
    qos: &QosProfile,
) -> anyhow::Result<ros2_client::dds::rustdds::Topic> {
    let (ns, base) = name.rsplit_once('/').unwrap_or(("", name));
    let ns = if ns.is_empty() { "/" } else { ns };
    let n = Name::new(ns, base).map_err(|e| anyhow::anyhow!("{key} {name:?}: {e:?}"))?;
    node.create_topic(&n, MessageTypeName::new(M::PACKAGE, M::NAME), qos)
        .map_err(|e| anyhow::anyhow!("{key} {name:?}: cannot create the topic: {e:?}"))
}

/// The tactile topic's reader, of the message `tactile.message` names.
enum TactileSub {
    Hand(Subscription<BioTacHand>),
    All(Subscription<BiotacAll>),
}

impl TactileSub {
    /// The next message's header stamp and finger's counts (`None`: no message waiting).
    fn take(&self, finger: usize) -> Option<Result<(Time, [u16; 19]), String>> {
        match self {
            Self::Hand(s) => match s.take() {
                Ok(Some((m, _))) => {
                    Some(convert::counts_of(&m, finger).map(|c| (m.header.stamp, c)))
                }
                Ok(None) => None,
                Err(e) => Some(Err(format!("{e:?}"))),
            },
            Self::All(s) => match s.take() {
                Ok(Some((m, _))) => {
                    Some(convert::counts_of_all(&m, finger).map(|c| (m.header.stamp, c)))
                }
                Ok(None) => None,
                Err(e) => Some(Err(format!("{e:?}"))),
            },
        }
    }
}

/// The bridge's ROS 2 ends. Fields drop in order: the readers and writer before their node
/// (RustDDS logs an error for each one its node no longer knows of).
struct Ros {
    tactile: TactileSub,
    pose: Option<Subscription<PoseStamped>>,
    tf: Option<Subscription<TfMessage>>,
    joints: Option<Subscription<JointState>>,
    executed: Option<Subscription<TwistStamped>>,
    twist: Publisher<TwistStamped>,
    _node: ros2_client::Node,
    _context: Context,
}

/// A QoS profile of `reliability` keeping the last `depth`.
fn qos(reliability: Reliability, depth: u32) -> QosProfile {
    let base = match reliability {
        Reliability::BestEffort => QosProfile::subscription_default(),
        Reliability::Reliable => QosProfile::publisher_default(),
    };
    base.history(History::KeepLast {
        depth: depth as usize,
    })
}

/// A subscription to `name` (`key` names the setting in errors).
fn subscribe<M: RosType + ros2_client::Message + serde::de::DeserializeOwned + 'static>(
    node: &mut ros2_client::Node,
    key: &str,
    name: &str,
    qos: &QosProfile,
) -> anyhow::Result<Subscription<M>> {
    let t = topic::<M>(node, key, name, qos)?;
    node.create_subscription(&t, None)
        .map_err(|e| anyhow::anyhow!("{key}: subscribing to {name}: {e:?}"))
}

impl Ros {
    fn open(cfg: &Ros2Config) -> anyhow::Result<(Self, Services)> {
        let ctx = Context::with_options(ContextOptions::new().domain_id(cfg.node.domain_id))
            .map_err(|e| {
                anyhow::anyhow!("cannot start DDS on domain {}: {e:?}", cfg.node.domain_id)
            })?;
        let name = NodeName::new(&cfg.node.namespace, &cfg.node.name)
            .map_err(|e| anyhow::anyhow!("node.name {:?}: {e:?}", cfg.node.name))?;
        let mut node = ctx
            .new_node(name, NodeOptions::new())
            .map_err(|e| anyhow::anyhow!("cannot create the ROS 2 node: {e:?}"))?;
        // Sensor data: best effort by default (a best-effort reader matches reliable and
        // best-effort writers), the last few kept between two passes.
        let sensor_qos = qos(cfg.qos.sensor_reliability, cfg.qos.sensor_depth);
        let (key, topic_name) = ("tactile.topic", &cfg.tactile.topic);
        let tactile = match cfg.tactile.message {
            TactileMessage::BiotacHand => {
                TactileSub::Hand(subscribe(&mut node, key, topic_name, &sensor_qos)?)
            }
            TactileMessage::BiotacAll => {
                TactileSub::All(subscribe(&mut node, key, topic_name, &sensor_qos)?)
            }
        };
        let (mut pose, mut tf) = (None, None);
        match cfg.pose.source {
            PoseSource::PoseStamped => {
                pose = Some(subscribe(
                    &mut node,
                    "pose.topic",
                    &cfg.pose.topic,
                    &sensor_qos,
                )?);
            }
            PoseSource::Tf => {
                tf = Some(subscribe(
                    &mut node,
                    "pose.topic",
                    &cfg.pose.topic,
                    &sensor_qos,
                )?);
            }
        }
        let joints = if cfg.joints.topic.is_empty() {
            None
        } else {
            Some(subscribe(
                &mut node,
                "joints.topic",
                &cfg.joints.topic,
                &sensor_qos,
            )?)
        };
        let executed = if cfg.pose.twist_topic.is_empty() {
            None
        } else {
            Some(subscribe(
                &mut node,
                "pose.twist_topic",
                &cfg.pose.twist_topic,
                &sensor_qos,
            )?)
        };
        // Reliable by default (MoveIt Servo's reader may be either), the newest only.
        let out_qos = qos(cfg.qos.twist_reliability, cfg.qos.twist_depth);
        let t = topic::<TwistStamped>(&node, "twist.topic", &cfg.twist.topic, &out_qos)?;
        let twist = node
            .create_publisher(&t, None)
            .map_err(|e| anyhow::anyhow!("publishing on {}: {e:?}", cfg.twist.topic))?;
        let services = Services::open(&mut node, cfg)?;
        Ok((
            Self {
                tactile,
                pose,
                tf,
                joints,
                executed,
                twist,
                _node: node,
                _context: ctx,
            },
            services,
        ))
    }
}

/// The arm's last pose, for the executed twist.
struct LastPose {
    at_ns: u64,
    pose: ([f64; 3], [f64; 9]),
}

/// Run until `stop`.
///
/// # Errors
///
/// iceoryx2 or DDS failing to start or to publish.
pub fn run(cfg: &Ros2Config, stop: &AtomicBool) -> anyhow::Result<Tally> {
    let names = ServiceNames::new(&cfg.ipc.prefix)?;
    let node = services::node()?;
    let samples = services::publisher::<TactileSample>(&node, &names, OpenOrCreate)
        .context("the tactile sample service (is another driver running with this prefix?)")?;
    let wake = services::notifier(&node, &names, services::Event::TactileWake, OpenOrCreate)?;
    let states = services::publisher::<RobotState>(&node, &names, OpenOrCreate)
        .context("the robot state service (is another driver running with this prefix?)")?;
    let commands = services::subscriber::<TwistCommand>(&node, &names, OpenOrCreate)?;
    let (ros, ros_services) = Ros::open(cfg)?;
    let counters = Counters::default();
    let done = AtomicBool::new(false);
    std::thread::scope(|scope| {
        std::thread::Builder::new()
            .name("tactile-ros2-services".into())
            .spawn_scoped(scope, || ros_services.run(cfg, &counters, &done))
            .context("starting the services' thread")?;
        let r = serve(
            cfg,
            stop,
            &ros,
            &counters,
            Ports {
                names: &names,
                samples,
                wake,
                states,
                commands,
            },
        );
        done.store(true, Ordering::Relaxed);
        r
    })
}

/// The loop's iceoryx2 ports.
struct Ports<'a> {
    names: &'a ServiceNames,
    samples: services::Publisher<TactileSample>,
    wake: iceoryx2::port::notifier::Notifier<iceoryx2::prelude::ipc::Service>,
    states: services::Publisher<RobotState>,
    commands: services::Subscriber<TwistCommand>,
}

#[allow(
    clippy::too_many_lines,
    reason = "one pass of the loop: tactile in, poses in, twist out, each a few lines"
)]
fn serve(
    cfg: &Ros2Config,
    stop: &AtomicBool,
    ros: &Ros,
    counters: &Counters,
    ports: Ports<'_>,
) -> anyhow::Result<Tally> {
    let Ports {
        names,
        samples,
        wake,
        states,
        commands,
    } = ports;
    let frame_id = if cfg.twist.frame_id.is_empty() {
        cfg.pose.base_frame.clone()
    } else {
        cfg.twist.frame_id.clone()
    };
    tracing::info!(
        prefix = names.prefix(),
        domain = cfg.node.domain_id,
        tactile = %cfg.tactile.topic,
        pose = %cfg.pose.topic,
        twist = %cfg.twist.topic,
        "bridging"
    );

    let sample_period = 1_000_000_000 / u64::from(TACTILE_RATE_HZ);
    let twist_period = 1_000_000_000 / u64::from(cfg.twist.rate_hz);
    let watchdog_ns = u64::from(cfg.twist.watchdog_periods) * twist_period;
    let finger = cfg.tactile.finger as usize;
    let mut tally = Tally::default();
    let mut refusals = Refusals::default();
    let mut pending: Option<(Time, [u16; 19])> = None;
    let mut joints = ([0.0; N_JOINTS], [0.0; N_JOINTS]);
    // The newest executed twist of `pose.twist_topic` (none: differenced from the poses).
    let mut executed: Option<[f64; 6]> = None;
    let mut last_sample_ns = 0u64;
    // The header stamps of the last samples, by sequence number (a ring).
    let mut stamps = [(u64::MAX, Time::default()); 64];
    let mut last_pose: Option<LastPose> = None;
    let mut newest: Option<(TwistCommand, u64)> = None;
    let mut next_twist = monotonic_ns();
    // Zero since the watchdog tripped (or since the start: no command yet).
    let mut stopped = true;
    // The twist last published and when, for the ramp.
    let mut last_out = ([0.0; 6], monotonic_ns());
    let t = &cfg.twist;
    let limits = convert::Limits {
        linear_speed: t.max_linear_speed,
        angular_speed: t.max_angular_speed,
        linear_accel: t.max_linear_accel,
        angular_accel: t.max_angular_accel,
    };
    while !stop.load(Ordering::Relaxed) {
        // Tactile in: the newest valid message waits for its slot.
        while let Some(m) = ros.tactile.take(finger) {
            match m {
                Ok(m) => pending = Some(m),
                Err(why) => refusals.refuse(&mut tally, 0, "BioTac message", &why),
            }
        }
        let now = monotonic_ns();
        if pending.is_some() && now >= last_sample_ns + sample_period / 2 {
            let (stamp, counts) = pending.take().unwrap_or_default();
            let seq = tally.samples;
            stamps[(seq % 64) as usize] = (seq, stamp);
            samples.send_copy(TactileSample {
                seq,
                timestamp_ns: now,
                counts,
                _reserved: 0,
            })?;
            wake.notify()?;
            last_sample_ns = now;
            tally.samples += 1;
        }
        // Joints in: the newest, for the robot states that follow.
        if let Some(sub) = &ros.joints {
            loop {
                match sub.take() {
                    Ok(Some((js, _))) => match convert::joints_of(&js, &cfg.joints.names) {
                        Ok(j) => joints = j,
                        Err(why) => refusals.refuse(&mut tally, 3, "joint state", &why),
                    },
                    Ok(None) => break,
                    Err(e) => {
                        refusals.refuse(&mut tally, 3, "joint state", &format!("{e:?}"));
                    }
                }
            }
        }
        // The executed twist in, when the arm publishes it.
        if let Some(sub) = &ros.executed {
            loop {
                match sub.take() {
                    Ok(Some((t, _))) => {
                        let v = [
                            t.twist.linear.x,
                            t.twist.linear.y,
                            t.twist.linear.z,
                            t.twist.angular.x,
                            t.twist.angular.y,
                            t.twist.angular.z,
                        ];
                        if v.iter().all(|c| c.is_finite()) {
                            executed = Some(v);
                        } else {
                            let why = format!("executed twist {v:?} is not finite");
                            refusals.refuse(&mut tally, 1, "executed twist", &why);
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        refusals.refuse(&mut tally, 1, "executed twist", &format!("{e:?}"));
                    }
                }
            }
        }
        // Poses in.
        let mut poses = Vec::new();
        if let Some(sub) = &ros.pose {
            loop {
                match sub.take() {
                    Ok(Some((p, _))) => poses.push(
                        convert::position_of(&p.pose.position)
                            .and_then(|pos| Ok((pos, convert::rotation_of(&p.pose.orientation)?))),
                    ),
                    Ok(None) => break,
                    Err(e) => poses.push(Err(format!("{e:?}"))),
                }
            }
        }
        if let Some(sub) = &ros.tf {
            loop {
                match sub.take() {
                    Ok(Some((tf, _))) => {
                        if let Some(p) =
                            convert::tool_in_base(&tf, &cfg.pose.base_frame, &cfg.pose.tool_frame)
                        {
                            poses.push(p);
                        }
                    }
                    Ok(None) => break,
                    Err(e) => poses.push(Err(format!("{e:?}"))),
                }
            }
        }
        for p in poses {
            let pose = match p {
                Ok(p) => p,
                Err(why) => {
                    refusals.refuse(&mut tally, 1, "pose", &why);
                    continue;
                }
            };
            let at = monotonic_ns();
            let ee_twist = executed.unwrap_or_else(|| {
                last_pose.as_ref().map_or([0.0; 6], |l| {
                    let dt = at.saturating_sub(l.at_ns) as f64 * 1e-9;
                    convert::executed_twist(l.pose, pose, dt)
                })
            });
            states.send_copy(RobotState {
                seq: tally.states,
                timestamp_ns: at,
                joint_positions: joints.0,
                ee_position: pose.0,
                ee_rotation: pose.1,
                joint_velocities: joints.1,
                ee_twist,
            })?;
            tally.states += 1;
            last_pose = Some(LastPose { at_ns: at, pose });
        }
        // Commands in: the newest, published at once (a fresh command waits for no tick).
        let mut arrived = false;
        while let Some(c) = commands.receive()? {
            newest = Some((*c, monotonic_ns()));
            arrived = true;
        }
        // Twist out: on a new command, else once a period (the last command while it is
        // fresh, else zero).
        let now = monotonic_ns();
        if arrived || now >= next_twist {
            next_twist = now + twist_period;
            let fresh = newest.filter(|(_, at)| now.saturating_sub(*at) < watchdog_ns);
            let dt = now.saturating_sub(last_out.1) as f64 * 1e-9;
            let (twist, stamp) =
                match fresh.map(|(c, _)| (convert::checked(&c, &limits), c.sample_seq)) {
                    Some((Ok(t), seq)) => {
                        stopped = false;
                        let (s, stamp) = stamps[(seq % 64) as usize];
                        (
                            convert::ramp(last_out.0, t, dt, &limits),
                            if s == seq { stamp } else { convert::ros_now() },
                        )
                    }
                    Some((Err(why), _)) => {
                        refusals.refuse(&mut tally, 2, "twist command", &why);
                        newest = None;
                        ([0.0; 6], convert::ros_now())
                    }
                    None => {
                        if !stopped {
                            stopped = true;
                            tally.watchdog_trips += 1;
                            if let Some((c, at)) = newest {
                                tracing::warn!(
                                    "no command from tactiled for {:.1} ms (twist.watchdog_periods \
                                 {}): zero twist (last command {})",
                                    now.saturating_sub(at) as f64 * 1e-6,
                                    cfg.twist.watchdog_periods,
                                    c.seq
                                );
                            }
                        }
                        tally.watchdog_zeros += 1;
                        ([0.0; 6], convert::ros_now())
                    }
                };
            last_out = (twist, now);
            let twist = convert::twist_of(twist);
            let msg = TwistStamped {
                header: Header {
                    stamp,
                    frame_id: frame_id.clone(),
                },
                twist,
            };
            if let Err(e) = ros.twist.publish(msg) {
                tracing::warn!("publishing the twist on {}: {e:?}", cfg.twist.topic);
            } else {
                tally.twists += 1;
            }
        }
        counters.samples.store(tally.samples, Ordering::Relaxed);
        counters.refused.store(tally.refused, Ordering::Relaxed);
        counters
            .watchdog_trips
            .store(tally.watchdog_trips, Ordering::Relaxed);
        counters
            .holding
            .store(u64::from(stopped), Ordering::Relaxed);
        std::thread::sleep(Duration::from_micros(200));
    }
    Ok(tally)
}
