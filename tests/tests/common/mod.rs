//! What the multi-process tests share: an iceoryx2 node and the daemon's status stream.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use tactile_ipc::{ServiceNames, ServoStatus, pubsub};

/// A node that leaves signals to the test harness.
pub fn node() -> Node<ipc::Service> {
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("node")
}

/// A subscriber of the daemon's status.
pub type StatusSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, ServoStatus, ()>;

/// Subscribe to the daemon's status under `names`.
pub fn status_sub(node: &Node<ipc::Service>, names: &ServiceNames) -> StatusSub {
    pubsub::<ServoStatus>(node, &names.servo_status(), 16, 1)
        .expect("status service")
        .subscriber_builder()
        .create()
        .expect("status subscriber")
}

/// Read statuses until `pred` holds for one (returned), or panic after `secs`.
pub fn wait_status(
    sub: &StatusSub,
    secs: u64,
    what: &str,
    mut pred: impl FnMut(&ServoStatus) -> bool,
) -> ServoStatus {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        while let Some(s) = sub.receive().expect("receive") {
            if pred(&s) {
                return *s;
            }
        }
        assert!(Instant::now() < deadline, "timed out waiting for: {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}
