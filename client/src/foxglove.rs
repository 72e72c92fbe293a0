//! `tactilectl serve-foxglove`: the running system, live in Foxglove, over the Foxglove
//! WebSocket protocol (the `foxglove` SDK's server).
//!
//! The bridge is one more subscriber of the system's topics (the driver's tactile samples and
//! robot states, the daemon's twist commands, status and tared, filtered readings (the live-only
//! `/servo/readings`), the simulator's ground truth when there is one). Each becomes a channel of the same name and JSON Schema as in the flight recorder's
//! and the simulator's MCAP files ([`tactile_recording::topic_schema`]), so one Foxglove layout
//! (`docs/foxglove-layout.json`) serves live and recorded data alike; the robot state is also
//! published as a `foxglove.FrameTransform` on `/tf` (`base` to `finger`), so the 3D panel shows
//! the finger moving. Messages are stamped with their own `timestamp_ns`, as in the files.
//!
//! It cannot slow the daemon: its subscriptions are iceoryx2's safe-overflow ones (a
//! subscriber that falls behind loses its oldest samples; the publisher never waits), and the
//! SDK keeps a bounded queue per viewer that drops the oldest messages when a viewer reads too
//! slowly. It binds to 127.0.0.1 unless told otherwise.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use foxglove::schemas::{FrameTransform, Quaternion, Timestamp, Vector3};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema};
use iceoryx2::prelude::*;
use tactile_ipc::services::Subscriber as Sub;
use tactile_ipc::services::{self, Access};
use tactile_ipc::{
    GroundTruth, RobotState, ServiceNames, ServoReadings, ServoStatus, TactileSample, TwistCommand,
};
use tactile_recording::{Record, topic_schema, topics};

use crate::client::ClientError;

/// How often the bridge looks for new messages.
const POLL: Duration = Duration::from_millis(2);
/// How often it looks for a service that does not exist yet.
const REOPEN: Duration = Duration::from_millis(500);

/// One topic: its iceoryx2 subscription (once the service exists) and its Foxglove channel.
struct Topic<T: std::fmt::Debug + ZeroCopySend + 'static> {
    sub: Option<Sub<T>>,
    channel: Arc<RawChannel>,
    open: fn(&Node<ipc::Service>, &ServiceNames) -> Option<Sub<T>>,
    /// When to look for the service again while it does not exist (a topic of the simulator's
    /// on real hardware never will).
    next_open: Instant,
    forwarded: u64,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Topic<T> {
    fn new(
        topic: &str,
        open: fn(&Node<ipc::Service>, &ServiceNames) -> Option<Sub<T>>,
    ) -> Result<Self, ClientError> {
        let (name, schema) = topic_schema(topic)
            .ok_or_else(|| ClientError::Ipc(format!("no schema for topic {topic}")))?;
        let channel = ChannelBuilder::new(topic)
            .message_encoding("json")
            .schema(Schema::new(name, "jsonschema", schema.as_bytes().to_vec()))
            .build_raw()
            .map_err(|e| ClientError::Ipc(format!("Foxglove channel {topic}: {e}")))?;
        Ok(Self {
            sub: None,
            channel,
            open,
            next_open: Instant::now(),
            forwarded: 0,
        })
    }

    /// Forward what came since the last call, each as `encode` gives it (log time, JSON);
    /// `also` sees each message too.
    fn pump(
        &mut self,
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        encode: fn(&T) -> (u64, Vec<u8>),
        mut also: impl FnMut(&T),
    ) {
        if self.sub.is_none() && Instant::now() >= self.next_open {
            self.sub = (self.open)(node, names);
            self.next_open = Instant::now() + REOPEN;
        }
        let Some(sub) = &self.sub else { return };
        loop {
            match sub.receive() {
                Ok(Some(m)) => {
                    let m = *m;
                    also(&m);
                    let (log_time, json) = encode(&m);
                    self.channel
                        .log_with_meta(&json, PartialMetadata::with_log_time(log_time));
                    self.forwarded += 1;
                }
                Ok(None) => break,
                // The service went (its publisher's process ended and was cleaned up):
                // subscribe again when it is back.
                Err(_) => {
                    self.sub = None;
                    break;
                }
            }
        }
    }
}

/// A message of a recorded topic as the files carry it: its log time and JSON.
fn recorded(r: &Record) -> (u64, Vec<u8>) {
    (r.log_time_ns(), r.to_json())
}

/// A subscriber of `T`'s service if it exists (a topic of the simulator's does not on real
/// hardware).
fn open_sub<T: services::Stream>(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Option<Sub<T>> {
    services::subscriber(node, names, Access::Open).ok()
}

/// The rotation matrix `r` (row-major) as a unit quaternion (Shepperd's method).
fn quaternion(r: &[f64; 9]) -> Quaternion {
    let m = nalgebra::Matrix3::from_row_slice(r);
    let rot = nalgebra::Rotation3::from_matrix_unchecked(m);
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rot);
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn transform(s: &RobotState) -> FrameTransform {
    FrameTransform {
        timestamp: Some(Timestamp::new(
            (s.timestamp_ns / 1_000_000_000) as u32,
            (s.timestamp_ns % 1_000_000_000) as u32,
        )),
        parent_frame_id: "base".into(),
        child_frame_id: "finger".into(),
        translation: Some(Vector3 {
            x: s.ee_position[0],
            y: s.ee_position[1],
            z: s.ee_position[2],
        }),
        rotation: Some(quaternion(&s.ee_rotation)),
    }
}

/// Serve the system under `names` on `listen` until SIGINT or SIGTERM.
pub fn serve(names: &ServiceNames, listen: SocketAddr) -> Result<(), ClientError> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .map_err(|e| ClientError::Ipc(format!("installing signal handlers: {e}")))?;
    }
    let node = crate::client::node(SignalHandlingMode::Disabled)?;
    let mut tactile = Topic::<TactileSample>::new(topics::TACTILE_SAMPLE, open_sub)?;
    let mut robot = Topic::<RobotState>::new(topics::ROBOT_STATE, open_sub)?;
    let mut twist = Topic::<TwistCommand>::new(topics::ROBOT_TWIST, open_sub)?;
    let mut status = Topic::<ServoStatus>::new(topics::SERVO_STATUS, open_sub)?;
    let mut readings = Topic::<ServoReadings>::new(topics::SERVO_READINGS, open_sub)?;
    let mut truth = Topic::<GroundTruth>::new(topics::GROUND_TRUTH, open_sub)?;
    let tf = ChannelBuilder::new("/tf").build::<FrameTransform>();
    let server = foxglove::WebSocketServer::new()
        .name(format!("tactile ({})", names.prefix()))
        .bind(listen.ip().to_string(), listen.port())
        .start_blocking()
        .map_err(|e| {
            ClientError::BadInput(format!("serve-foxglove: cannot listen on {listen}: {e}"))
        })?;
    // The address on stdout (a script or test reads it there), the advice on stderr.
    let bound = SocketAddr::new(listen.ip(), server.port());
    println!("ws://{bound}");
    eprintln!(
        "tactilectl serve-foxglove: serving prefix {:?} on ws://{bound}; in Foxglove: Open \
         connection, Foxglove WebSocket, that address (layout: docs/foxglove-layout.json). \
         Ctrl-C stops.",
        names.prefix()
    );
    let mut next_report = Instant::now() + Duration::from_secs(10);
    while !stop.load(Ordering::Relaxed) {
        tactile.pump(&node, names, |m| recorded(&Record::Tactile(*m)), |_| {});
        robot.pump(
            &node,
            names,
            |m| recorded(&Record::Robot(*m)),
            |s| {
                tf.log_with_time(&transform(s), s.timestamp_ns);
            },
        );
        twist.pump(&node, names, |m| recorded(&Record::Twist(*m)), |_| {});
        status.pump(&node, names, |m| recorded(&Record::Status(*m)), |_| {});
        readings.pump(
            &node,
            names,
            |m| (m.timestamp_ns, tactile_recording::readings_json(m)),
            |_| {},
        );
        truth.pump(&node, names, |m| recorded(&Record::Truth(*m)), |_| {});
        if Instant::now() >= next_report {
            next_report += Duration::from_secs(10);
            report(
                &server,
                &[
                    ("tactile", tactile.forwarded),
                    ("robot", robot.forwarded),
                    ("twist", twist.forwarded),
                    ("status", status.forwarded),
                    ("readings", readings.forwarded),
                    ("ground truth", truth.forwarded),
                ],
            );
        }
        std::thread::sleep(POLL);
    }
    // Close the viewers' connections and wait until the server's tasks have ended.
    server.stop().wait_blocking();
    Ok(())
}

fn report(server: &foxglove::WebSocketServerHandle, forwarded: &[(&str, u64)]) {
    let counts: Vec<String> = forwarded.iter().map(|(t, n)| format!("{t} {n}")).collect();
    eprintln!(
        "tactilectl serve-foxglove: {} viewer(s); forwarded: {}",
        server.client_count(),
        counts.join(", ")
    );
}
