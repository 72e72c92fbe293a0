//! Pins the byte layout of every message: a change here breaks every Python and C++ peer, so
//! it must be deliberate, and `README.md` must change with it.

use std::mem::{align_of, offset_of, size_of};

use tactile_ipc::*;

/// Size of a field, through a never-called projection.
macro_rules! field_size {
    ($t:ty, $f:ident) => {{
        fn size<T>(_: fn(&$t) -> &T) -> usize {
            size_of::<T>()
        }
        size(|m: &$t| &m.$f)
    }};
}

macro_rules! layout {
    ($t:ty, $size:expr, $align:expr, [$(($f:ident, $off:expr)),* $(,)?]) => {{
        assert_eq!(size_of::<$t>(), $size, "size of {}", stringify!($t));
        assert_eq!(align_of::<$t>(), $align, "alignment of {}", stringify!($t));
        $( assert_eq!(offset_of!($t, $f), $off, "offset of {}::{}", stringify!($t), stringify!($f)); )*
        // No implicit padding: the fields cover every byte.
        let covered = 0 $( + field_size!($t, $f) )*;
        assert_eq!(covered, $size, "{} has implicit padding", stringify!($t));
    }};
}

#[test]
fn message_layouts_are_pinned() {
    layout!(
        TactileSample,
        56,
        8,
        [(seq, 0), (timestamp_ns, 8), (counts, 16), (_reserved, 54)]
    );
    layout!(
        RobotState,
        272,
        8,
        [
            (seq, 0),
            (timestamp_ns, 8),
            (joint_positions, 16),
            (ee_position, 72),
            (ee_rotation, 96),
            (joint_velocities, 168),
            (ee_twist, 224)
        ]
    );
    layout!(
        TwistCommand,
        88,
        8,
        [
            (seq, 0),
            (timestamp_ns, 8),
            (sample_seq, 16),
            (sample_timestamp_ns, 24),
            (twist, 32),
            (state, 80),
            (_reserved, 84)
        ]
    );
    layout!(
        ServoStatus,
        232,
        8,
        [
            (seq, 0),
            (timestamp_ns, 8),
            (sample_seq, 16),
            (state, 24),
            (reason, 28),
            (latent, 32),
            (target, 56),
            (latent_error, 80),
            (pressure, 88),
            (twist, 96),
            (has_target, 144),
            (enabled, 145),
            (electrode_fault, 146),
            (_reserved, 147),
            (failed_electrodes, 148),
            (cycles, 152),
            (deadline_misses, 160),
            (rejected_samples, 168),
            (state_changes, 176),
            (compute_ns, 184),
            (latency_ns, 192),
            (model_hash, 200)
        ]
    );
    layout!(
        ControlRequest,
        472,
        8,
        [
            (request_id, 0),
            (kind, 8),
            (_reserved, 12),
            (latent, 16),
            (reading, 40),
            (path, 192),
            (place, 448)
        ]
    );
    layout!(
        ControlResponse,
        432,
        8,
        [
            (request_id, 0),
            (kind, 8),
            (status, 12),
            (message, 16),
            (model_hash, 208),
            (model_dynamics, 240),
            (model_method, 244),
            (model_step_samples, 248),
            (_reserved, 252),
            (model_beta, 256),
            (model_contact_threshold, 264),
            (model_latent_min, 272),
            (model_latent_max, 296),
            (target, 320),
            (cycles, 344),
            (deadline_misses, 352),
            (rejected_samples, 360),
            (compute_ns, 368),
            (latency_ns, 400)
        ]
    );
    layout!(
        ModelUpdate,
        65592,
        8,
        [
            (seq, 0),
            (timestamp_ns, 8),
            (len, 16),
            (_reserved, 20),
            (sha256, 24),
            (bytes, 56)
        ]
    );
    layout!(
        ServoReadings,
        216,
        8,
        [
            (seq, 0),
            (timestamp_ns, 8),
            (sample_seq, 16),
            (cycles, 24),
            (pressure, 32),
            (filtered, 40),
            (in_contact, 192),
            (_reserved, 196),
            (place, 200)
        ]
    );
    layout!(
        GroundTruth,
        96,
        8,
        [
            (seq, 0),
            (timestamp_ns, 8),
            (sample_seq, 16),
            (in_contact, 24),
            (contact_regions, 28),
            (contact_point, 32),
            (contact_normal, 56),
            (normal_force, 80),
            (penetration, 88)
        ]
    );
    layout!(
        SimControlRequest,
        136,
        8,
        [
            (request_id, 0),
            (kind, 8),
            (demo, 12),
            (position, 16),
            (rotation, 40),
            (skin_location, 112),
            (force, 128)
        ]
    );
    layout!(
        SimControlResponse,
        648,
        8,
        [
            (request_id, 0),
            (kind, 8),
            (status, 12),
            (message, 16),
            (truth, 208),
            (robot, 304),
            (sim_time_ns, 576),
            (tactile_samples, 584),
            (watchdog_trips, 592),
            (limit_hits, 600),
            (jitter_ns, 608),
            (overruns, 632),
            (demo_running, 640),
            (lockstep, 644)
        ]
    );
}

#[test]
fn type_names_are_stable() {
    assert_eq!(type_name_of::<TactileSample>(), "tactile::TactileSample");
    assert_eq!(type_name_of::<RobotState>(), "tactile::RobotState");
    assert_eq!(type_name_of::<TwistCommand>(), "tactile::TwistCommand");
    assert_eq!(type_name_of::<ServoStatus>(), "tactile::ServoStatus");
    assert_eq!(type_name_of::<ControlRequest>(), "tactile::ControlRequest");
    assert_eq!(
        type_name_of::<ControlResponse>(),
        "tactile::ControlResponse"
    );
    assert_eq!(type_name_of::<ModelUpdate>(), "tactile::ModelUpdate");
    assert_eq!(type_name_of::<GroundTruth>(), "tactile::GroundTruth");
    assert_eq!(type_name_of::<ServoReadings>(), "tactile::ServoReadings");
    assert_eq!(
        type_name_of::<SimControlRequest>(),
        "tactile::SimControlRequest"
    );
    assert_eq!(
        type_name_of::<SimControlResponse>(),
        "tactile::SimControlResponse"
    );
}

#[test]
fn enum_codes_are_pinned() {
    for (code, v) in [
        (ServoStateCode::Idle, 0),
        (ServoStateCode::Servoing, 1),
        (ServoStateCode::NoContact, 2),
        (ServoStateCode::TargetReached, 3),
        (ServoStateCode::Fault, 4),
    ] {
        assert_eq!(code as u32, v);
        assert_eq!(ServoStateCode::from_repr(v), Some(code));
    }
    assert_eq!(ServoStateCode::from_repr(5), None);
    for v in 1..=13 {
        assert_eq!(ControlKind::from_repr(v).map(|k| k as u32), Some(v));
    }
    assert_eq!(ControlKind::from_repr(0), None);
    assert_eq!(ControlKind::from_repr(14), None);
    for v in 0..=2 {
        assert_eq!(ControlStatus::from_repr(v).map(|k| k as u32), Some(v));
    }
    assert_eq!(ControlStatus::from_repr(3), None);
    for v in 1..=7 {
        assert_eq!(SimControlKind::from_repr(v).map(|k| k as u32), Some(v));
    }
    assert_eq!(SimControlKind::from_repr(0), None);
    assert_eq!(SimControlKind::from_repr(8), None);
}
