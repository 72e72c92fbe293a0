//! What the daemon's tests share: the loop's settings at 100 Hz, an [`Rt`] with its rings, the
//! still finger's robot state and the samples a driver publishes.
#![allow(dead_code)] // each test binary uses part of it

use std::sync::Arc;
use std::sync::atomic::AtomicU64;

use tactile_core::model::Model;
use tactile_core::servo::ServoParams;
use tactile_daemon::machine::Rules;
use tactile_daemon::rt::{Rt, RtPorts, RtRings, RtSettings, WaitMode};
use tactile_daemon::shared::Cmd;
use tactile_ipc::services::Publisher;
use tactile_ipc::{N_ELECTRODES, RobotState, TactileSample};

/// 100 Hz.
pub const PERIOD_NS: u64 = 10_000_000;

/// The loop's settings at 100 Hz with the event wait, a status every cycle, five calibration
/// samples, the sensor watch on.
pub fn settings() -> RtSettings {
    RtSettings {
        period_ns: PERIOD_NS,
        deadline_ns: PERIOD_NS * 3 / 2,
        wait: WaitMode::Event,
        wake_lead_ns: 0,
        status_every: 1,
        max_rotation_error: 1e-3,
        calibration_samples: 5,
        auto_tare_samples: 50,
        electrode_watch: true,
        driver_clock: false,
    }
}

/// The rules of a loop with `settings`.
pub fn rules(set: &RtSettings) -> Rules {
    Rules {
        period_ns: set.period_ns,
        deadline_ns: set.deadline_ns,
        max_rotation_error: set.max_rotation_error,
        auto_tare_samples: set.auto_tare_samples,
        electrode_watch: set.electrode_watch,
    }
}

/// The control thread's ends of a loop's rings.
pub use tactile_daemon::rt::ControlRings as ControlEnds;

/// Queue a command for the loop (a test's ring never fills).
pub trait Push {
    /// Queue `cmd`.
    fn push(&mut self, cmd: Cmd);
}

impl Push for ControlEnds {
    fn push(&mut self, cmd: Cmd) {
        self.commands.push(cmd).map_err(|_| ()).expect("push");
    }
}

/// The loop over `ports` with `set`, default servo parameters and `model`, and the control
/// thread's ends of its rings (`reports` of a 256-report ring).
pub fn rt(
    ports: RtPorts,
    set: RtSettings,
    model: Option<(Box<Model>, [u8; 32])>,
) -> (Rt, ControlEnds) {
    let (rings, ends) = RtRings::new();
    let rt = Rt::new(
        ports,
        set,
        rings,
        Arc::new(AtomicU64::new(0)),
        ServoParams::default(),
        model,
    );
    (rt, ends)
}

/// Robot state `seq` stamped `ts`: the finger still, its frame aligned with the base's.
pub fn robot_state(seq: u64, ts: u64) -> RobotState {
    RobotState {
        seq,
        timestamp_ns: ts,
        joint_positions: [0.0; 7],
        ee_position: [0.7, 0.0, 0.55],
        ee_rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        joint_velocities: [0.0; 7],
        ee_twist: [0.0; 6],
    }
}

/// Tactile sample `seq` stamped `ts`.
pub fn sample(seq: u64, ts: u64, counts: [u16; N_ELECTRODES]) -> TactileSample {
    TactileSample {
        seq,
        timestamp_ns: ts,
        counts,
        _reserved: 0,
    }
}

/// Robot state and tactile sample `k`, stamped `ts`, published as a driver does (the state
/// first).
pub fn publish(
    states: &Publisher<RobotState>,
    samples: &Publisher<TactileSample>,
    k: u64,
    ts: u64,
    counts: [u16; N_ELECTRODES],
) {
    states.send_copy(robot_state(k, ts)).expect("state");
    samples.send_copy(sample(k, ts, counts)).expect("sample");
}
