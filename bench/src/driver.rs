//! The benchmark's side of the wire: a driver that publishes stamped tactile samples (and the robot
//! state that goes with each) to a peer, the daemon or the bare echo, and times each answering
//! twist command as it arrives.
//!
//! It waits for an answer by polling the twist subscriber: it is the measuring instrument and
//! knows an answer is coming, and a blocking wake-up of its own (slow on a VM: the event floor of
//! docs/BENCHMARKS.md, section 2; DESIGN.md §6) would be added to every figure. Every peer is
//! timed by the same code; only the plain event wait's floor, whose point is both sides blocking,
//! is waited for on the twist's event.

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use tactile_ipc::clock::monotonic_ns;
use tactile_ipc::services::Publisher as Pub;
use tactile_ipc::services::Subscriber as Sub;
use tactile_ipc::{RobotState, ServiceNames, TactileSample, TwistCommand};

use crate::script::Frame;

type PubSub<T> = tactile_ipc::services::Topic<T>;

/// The ports of one driver, on the calling thread (iceoryx2 ports are not `Send`).
pub struct Driver {
    _node: Node<ipc::Service>,
    sample_service: PubSub<TactileSample>,
    twist_service: PubSub<TwistCommand>,
    samples: Pub<TactileSample>,
    sample_wake: iceoryx2::port::notifier::Notifier<ipc::Service>,
    robot: Pub<RobotState>,
    twists: Sub<TwistCommand>,
    twist_wake: iceoryx2::port::listener::Listener<ipc::Service>,
    seq: u64,
    robot_seq: u64,
}

/// A sample published: its sequence number and stamp, and when the driver was done with it.
#[derive(Debug, Clone, Copy)]
pub struct Published {
    /// The sample's sequence number.
    pub seq: u64,
    /// Its time stamp (monotonic ns), taken just before its send.
    pub timestamp_ns: u64,
    /// Sent (monotonic ns): a polling peer can take it from here.
    pub sent_ns: u64,
    /// The peer's event notified (monotonic ns): the driver looks for the answer from here.
    pub done_ns: u64,
}

/// An answer: when it arrived and what it was.
#[derive(Debug, Clone, Copy)]
pub struct Answer {
    /// Arrival on this side (monotonic ns).
    pub arrived_ns: u64,
    /// The command.
    pub command: TwistCommand,
}

/// iceoryx2 failing to send or receive `what` (the bench's peers too).
pub(crate) fn transport(what: &str, e: &dyn std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("iceoryx2 ({what}): {e:?}")
}

impl Driver {
    /// Open the sample, robot-state and twist services under `names` (creating them if the peer
    /// has not yet), with the same service settings as the simulator and the daemon.
    pub fn open(names: &ServiceNames) -> anyhow::Result<Self> {
        use tactile_ipc::services::{self, Access::OpenOrCreate, Event};
        let node = services::node()?;
        let sample_service = services::tactile_sample(&node, names, OpenOrCreate)?;
        let samples = services::publisher(&node, names, OpenOrCreate)?;
        let sample_wake = services::notifier(&node, names, Event::TactileWake, OpenOrCreate)?;
        let robot = services::publisher(&node, names, OpenOrCreate)?;
        let twist_service = services::twist_command(&node, names, OpenOrCreate)?;
        let twists = services::subscriber(&node, names, OpenOrCreate)?;
        let twist_wake = services::listener(&node, names, Event::TwistWake, OpenOrCreate)?;
        Ok(Self {
            _node: node,
            sample_service,
            twist_service,
            samples,
            sample_wake,
            robot,
            twists,
            twist_wake,
            seq: 0,
            robot_seq: 0,
        })
    }

    /// Whether the peer is there: subscribed to the samples and publishing twists.
    pub fn peer_connected(&self) -> bool {
        self.sample_service.dynamic_config().number_of_subscribers() > 0
            && self.twist_service.dynamic_config().number_of_publishers() > 0
    }

    /// Connect peers that arrived since the last call (a publisher learns of late subscribers
    /// only here).
    pub fn update_connections(&self) {
        let _ = self.samples.update_connections();
        let _ = self.robot.update_connections();
    }

    /// Publish `frame`'s robot state and then its sample, both stamped now, and wake the peer.
    pub fn publish(&mut self, frame: &Frame) -> anyhow::Result<Published> {
        let now = monotonic_ns();
        let mut state = frame.robot;
        state.seq = self.robot_seq;
        state.timestamp_ns = now;
        self.robot_seq += 1;
        self.robot
            .send_copy(state)
            .map_err(|e| transport("robot send", &e))?;
        let seq = self.seq;
        self.seq += 1;
        let ts = monotonic_ns();
        self.samples
            .send_copy(TactileSample {
                seq,
                timestamp_ns: ts,
                counts: frame.counts,
                _reserved: 0,
            })
            .map_err(|e| transport("sample send", &e))?;
        let sent_ns = monotonic_ns();
        let _ = self.sample_wake.notify();
        Ok(Published {
            seq,
            timestamp_ns: ts,
            sent_ns,
            done_ns: monotonic_ns(),
        })
    }

    /// Wait for the answer to sample `seq` until `until_ns`, polling (`block` false) or
    /// blocking on the twist's event (`block`: the plain event wait's floor, both sides
    /// blocking); older answers are dropped.
    pub fn answer(&self, seq: u64, until_ns: u64, block: bool) -> anyhow::Result<Option<Answer>> {
        loop {
            while let Some(cmd) = self
                .twists
                .receive()
                .map_err(|e| transport("twist receive", &e))?
            {
                let arrived_ns = monotonic_ns();
                if cmd.sample_seq == seq {
                    return Ok(Some(Answer {
                        arrived_ns,
                        command: *cmd,
                    }));
                }
            }
            let now = monotonic_ns();
            if now >= until_ns {
                return Ok(None);
            }
            if block {
                let left = std::time::Duration::from_nanos((until_ns - now).min(2_000_000));
                let _ = self.twist_wake.timed_wait(|_| {}, left);
            } else {
                std::hint::spin_loop();
            }
        }
    }
}
