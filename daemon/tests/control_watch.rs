//! A way to stop the servo that does not depend on the control thread answering (issue 19):
//! the loop watches the control thread's heartbeat and, when it is older than
//! `realtime.control_timeout_ms`, disables servoing by itself (zero twist, status reason
//! `ControlStalled`) until an enable comes from a control thread that turns again.
//!
//! The loop runs here on this test's thread over real iceoryx2 services; the heartbeat is an
//! atomic this test keeps fresh, or lets go stale as a stuck control thread would.

mod common;
use common::Push as _;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use iceoryx2::port::update_connections::UpdateConnections;
use tactile_core::Latent;
use tactile_core::dynamics::DynamicsKind;
use tactile_core::testing::random_model;
use tactile_daemon::rt::{Rt, RtPorts, Turn};
use tactile_daemon::shared::Cmd;
use tactile_ipc::clock::monotonic_ns;
use tactile_ipc::services::{self, Access::OpenOrCreate};
use tactile_ipc::*;

#[test]
fn the_loop_disables_servoing_when_the_control_thread_stops_turning() {
    let names = ServiceNames::unique("test-daemon/control-watch").expect("prefix");
    let node = services::node().expect("node");
    let samples = services::publisher::<tactile_ipc::TactileSample>(&node, &names, OpenOrCreate)
        .expect("pub");
    let states =
        services::publisher::<tactile_ipc::RobotState>(&node, &names, OpenOrCreate).expect("pub");
    let status =
        services::subscriber::<tactile_ipc::ServoStatus>(&node, &names, OpenOrCreate).expect("sub");

    let ports = RtPorts::open(&names).expect("ports");
    let model = random_model(3, DynamicsKind::NonLinear);
    let hash = model.content_hash();
    let beat = Arc::new(AtomicU64::new(monotonic_ns()));
    let timeout_ns = 100_000_000;
    let (rt, mut control) = common::rt(ports, common::settings(), Some((Box::new(model), hash)));
    let mut rt = rt.with_control_watch(Arc::clone(&beat), timeout_ns);
    control.push(Cmd::SetTarget(Latent::new(0.1, -0.1, 0.5)));
    control.push(Cmd::Enable(true));
    samples.update_connections().expect("connections");
    states.update_connections().expect("connections");

    // One cycle: a pressed sample and a fresh robot state, served; the status it published.
    let mut k = 0u64;
    let mut cycle = |rt: &mut Rt| -> ServoStatus {
        let ts = monotonic_ns();
        let mut counts = [2500u16; N_ELECTRODES];
        if k >= 5 {
            counts[9] = 2300;
        }
        common::publish(&states, &samples, k, ts, counts);
        k += 1;
        assert_eq!(rt.turn().expect("turn"), Turn::Cycle);
        let mut last = None;
        while let Some(s) = status.receive().expect("status") {
            last = Some(*s);
        }
        std::thread::sleep(Duration::from_millis(10));
        last.expect("a status per cycle")
    };

    // The control thread turns: servoing stays enabled.
    for _ in 0..20 {
        beat.store(monotonic_ns(), Ordering::Relaxed);
        let s = cycle(&mut rt);
        assert_eq!(s.enabled, 1, "{s:?}");
    }
    assert!(!rt.control_lost());

    // It stops turning (stuck in a request): past the timeout the loop disables servoing.
    std::thread::sleep(Duration::from_nanos(timeout_ns + 20_000_000));
    let s = cycle(&mut rt);
    assert!(rt.control_lost());
    assert_eq!(s.enabled, 0, "{s:?}");
    assert_eq!(s.reason, ServoReason::ControlStalled as u32, "{s:?}");
    assert!(s.twist.iter().all(|v| *v == 0.0), "{s:?}");
    // It stays disabled when the control thread turns again, until it is enabled again.
    beat.store(monotonic_ns(), Ordering::Relaxed);
    for _ in 0..5 {
        let s = cycle(&mut rt);
        assert_eq!(s.enabled, 0, "{s:?}");
        assert_eq!(s.reason, ServoReason::ControlStalled as u32, "{s:?}");
    }
    control.push(Cmd::Enable(true));
    beat.store(monotonic_ns(), Ordering::Relaxed);
    let s = cycle(&mut rt);
    assert_eq!(s.enabled, 1, "{s:?}");
    assert_ne!(s.reason, ServoReason::ControlStalled as u32, "{s:?}");
    assert!(!rt.control_lost());
}
