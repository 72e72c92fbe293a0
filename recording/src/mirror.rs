//! Serde mirrors of the `tactile-ipc` messages (which have no serde): the wire structs' fields
//! by name, without the `_reserved` padding; arrays are JSON arrays, `model_hash` is 64
//! lowercase hex digits. A number field that is not finite (NaN, ±infinity), or an array of
//! numbers with one such, is left out, and one left out reads back as NaN: so every message
//! fits its schema (`"type": "number"`, one type per field as Foxglove reads them, and such a
//! field is not `required`). `null` (what these files held before) still reads as NaN.
//! Their JSON Schemas are derived with them (`crate::json` generates the files' schemas).

use schemars::JsonSchema;
use serde::de::{self, Deserializer};
use serde::ser::Serializer;
use serde::{Deserialize, Serialize};
use tactile_core::serde_num::Num;
use tactile_ipc::{
    GroundTruth, N_ELECTRODES, N_JOINTS, RobotState, ServoReadings, ServoStatus, TactileSample,
    TwistCommand,
};

pub(crate) fn nums<const N: usize>(a: [f64; N]) -> [Num; N] {
    a.map(Num)
}

pub(crate) fn floats<const N: usize>(a: [Num; N]) -> [f64; N] {
    a.map(|n| n.0)
}

/// A number field left out (not finite: NaN when there is no target, no contact, ...).
fn not_finite(n: &Num) -> bool {
    !n.0.is_finite()
}

/// An array of numbers left out (one of them not finite).
fn any_not_finite<const N: usize>(a: &[Num; N]) -> bool {
    a.iter().any(not_finite)
}

/// A number field absent: NaN.
fn nan() -> Num {
    Num(f64::NAN)
}

/// An array of numbers absent: NaNs.
fn nans<const N: usize>() -> [Num; N] {
    [Num(f64::NAN); N]
}

/// 32 bytes as 64 lowercase hex digits (`model_hash`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Hash32(pub(crate) [u8; 32]);

impl Serialize for Hash32 {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&hex::encode(self.0))
    }
}

impl<'de> Deserialize<'de> for Hash32 {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = <std::borrow::Cow<'de, str>>::deserialize(d)?;
        let lower = text.len() == 64 && !text.bytes().any(|c| c.is_ascii_uppercase());
        let mut out = [0u8; 32];
        match hex::decode_to_slice(text.as_bytes(), &mut out) {
            Ok(()) if lower => Ok(Hash32(out)),
            _ => Err(de::Error::invalid_value(
                de::Unexpected::Str(&text),
                &"a string of 64 lowercase hex digits",
            )),
        }
    }
}

impl JsonSchema for Hash32 {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Hash32".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({ "type": "string", "pattern": "^[0-9a-f]{64}$" })
    }
}

/// One reading of the BioTac tactile sensor (100 Hz). Mirrors tactile-ipc's TactileSample without
/// its padding.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub(crate) struct TactileSampleJson {
    /// Increments by one per sample; a gap means samples were lost.
    seq: u64,
    /// When the sample was taken (ns, CLOCK_MONOTONIC; simulated ns in lockstep simulation).
    timestamp_ns: u64,
    /// Raw 12-bit electrode counts (0..=4095), electrode i + 1 at index i.
    #[schemars(with = "[u16; N_ELECTRODES]")]
    counts: [u16; N_ELECTRODES],
}

/// Arm state (300 Hz). Mirrors tactile-ipc's RobotState. A number that is not finite is left out.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub(crate) struct RobotStateJson {
    /// Increments by one per state.
    seq: u64,
    /// When the state was measured (ns, CLOCK_MONOTONIC; simulated ns in lockstep simulation).
    timestamp_ns: u64,
    /// Joint positions (rad), joint 1 first.
    #[schemars(with = "[f64; N_JOINTS]")]
    #[serde(default = "nans::<N_JOINTS>", skip_serializing_if = "any_not_finite")]
    joint_positions: [Num; N_JOINTS],
    /// End-effector (finger frame) position in the base frame (m).
    #[schemars(with = "[f64; 3]")]
    #[serde(default = "nans::<3>", skip_serializing_if = "any_not_finite")]
    ee_position: [Num; 3],
    /// End-effector orientation R_e in the base frame, row-major: r[3 * row + col].
    #[schemars(with = "[f64; 9]")]
    #[serde(default = "nans::<9>", skip_serializing_if = "any_not_finite")]
    ee_rotation: [Num; 9],
    /// Joint velocities (rad/s) over the last control period, joint 1 first.
    #[schemars(with = "[f64; N_JOINTS]")]
    #[serde(default = "nans::<N_JOINTS>", skip_serializing_if = "any_not_finite")]
    joint_velocities: [Num; N_JOINTS],
    /// End-effector twist actually executed over the last control period, base frame (J q_dot),
    /// [v_x, v_y, v_z, w_x, w_y, w_z] (m/s, rad/s); in a demonstration, the demonstrator's motion.
    #[schemars(with = "[f64; 6]")]
    #[serde(default = "nans::<6>", skip_serializing_if = "any_not_finite")]
    ee_twist: [Num; 6],
}

/// A velocity command for the arm, one per tactile sample (100 Hz). Mirrors tactile-ipc's
/// TwistCommand without its padding. A number that is not finite is left out.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub(crate) struct TwistCommandJson {
    /// Increments by one per command.
    seq: u64,
    /// When the command was published (ns, CLOCK_MONOTONIC; simulated ns in lockstep simulation).
    timestamp_ns: u64,
    /// seq of the tactile sample this command answers.
    sample_seq: u64,
    /// timestamp_ns of that sample (ns), for sample-to-command latency.
    sample_timestamp_ns: u64,
    /// End-effector twist in the base frame, [v_x, v_y, v_z, w_x, w_y, w_z] (m/s, rad/s).
    #[schemars(with = "[f64; 6]")]
    #[serde(default = "nans::<6>", skip_serializing_if = "any_not_finite")]
    twist: [Num; 6],
    /// The daemon's servo state when it sent this: 0 idle, 1 servoing, 2 no contact, 3 target
    /// reached, 4 fault.
    state: u32,
}

/// What only the simulator knows, for evaluation (100 Hz). Mirrors tactile-ipc's GroundTruth. A
/// number that is not finite is left out.
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub(crate) struct GroundTruthJson {
    /// Increments by one per message.
    seq: u64,
    /// Simulation time (ns; CLOCK_MONOTONIC in real-time mode, simulated ns in lockstep).
    timestamp_ns: u64,
    /// The tactile sample this truth belongs to.
    sample_seq: u64,
    /// 1 when the skin touches the handle.
    in_contact: u32,
    /// Number of separate contact regions (0 when not in contact).
    contact_regions: u32,
    /// Contact point on the outer skin, finger frame (m); centroid of the main region.
    #[schemars(with = "[f64; 3]")]
    #[serde(default = "nans::<3>", skip_serializing_if = "any_not_finite")]
    contact_point: [Num; 3],
    /// Outward skin normal at the contact point, finger frame (unit vector).
    #[schemars(with = "[f64; 3]")]
    #[serde(default = "nans::<3>", skip_serializing_if = "any_not_finite")]
    contact_normal: [Num; 3],
    /// Total normal force (N).
    #[schemars(with = "f64")]
    #[serde(default = "nan", skip_serializing_if = "not_finite")]
    normal_force: Num,
    /// Largest penetration of skin into the handle (m).
    #[schemars(with = "f64")]
    #[serde(default = "nan", skip_serializing_if = "not_finite")]
    penetration: Num,
}

/// The daemon's status, one per cycle (100 Hz). Mirrors tactile-ipc's ServoStatus without its
/// padding. A number that is not finite is left out (latent_error and target whenever there is no
/// target).
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub(crate) struct ServoStatusJson {
    /// Increments by one per status.
    seq: u64,
    /// When the status was published (ns, CLOCK_MONOTONIC; simulated ns in lockstep simulation).
    timestamp_ns: u64,
    /// The tactile sample of this cycle.
    sample_seq: u64,
    /// Servo state: 0 idle, 1 servoing, 2 no contact, 3 target reached, 4 fault.
    state: u32,
    /// Why the daemon is in this state: a daemon-defined code, 0 = none.
    reason: u32,
    /// Latent state of this cycle.
    #[schemars(with = "[f64; 3]")]
    #[serde(default = "nans::<3>", skip_serializing_if = "any_not_finite")]
    latent: [Num; 3],
    /// Target latent state; absent (NaN) without a target.
    #[schemars(with = "[f64; 3]")]
    #[serde(default = "nans::<3>", skip_serializing_if = "any_not_finite")]
    target: [Num; 3],
    /// Distance from latent to target; absent (NaN) without a target.
    #[schemars(with = "f64")]
    #[serde(default = "nan", skip_serializing_if = "not_finite")]
    latent_error: Num,
    /// Contact pressure p (counts).
    #[schemars(with = "f64")]
    #[serde(default = "nan", skip_serializing_if = "not_finite")]
    pressure: Num,
    /// The twist command of this cycle, base frame, [v_x, v_y, v_z, w_x, w_y, w_z] (m/s, rad/s).
    #[schemars(with = "[f64; 6]")]
    #[serde(default = "nans::<6>", skip_serializing_if = "any_not_finite")]
    twist: [Num; 6],
    /// 1 when a target is set.
    has_target: u8,
    /// 1 when servoing is enabled.
    enabled: u8,
    /// How the lowest-numbered failed electrode failed (0 none, 1 stuck, 2 at the rail, 3
    /// noisy); absent in older recordings.
    #[serde(default)]
    electrode_fault: u8,
    /// The failed electrodes, bit `i` for electrode `i + 1`.
    #[serde(default)]
    failed_electrodes: u32,
    /// Cycles run since start.
    cycles: u64,
    /// Deadline misses (samples or robot state late) since start.
    deadline_misses: u64,
    /// Samples refused (out of range, out of order) since start.
    rejected_samples: u64,
    /// State changes since start.
    state_changes: u64,
    /// Compute time of this cycle (ns).
    compute_ns: u64,
    /// Sample timestamp to command publication of this cycle (ns).
    latency_ns: u64,
    /// Content hash (SHA-256) of the model in use, 64 lowercase hex digits; all zeros when no model
    /// is loaded.
    model_hash: Hash32,
}

impl From<&TactileSample> for TactileSampleJson {
    fn from(m: &TactileSample) -> Self {
        Self {
            seq: m.seq,
            timestamp_ns: m.timestamp_ns,
            counts: m.counts,
        }
    }
}

impl From<TactileSampleJson> for TactileSample {
    fn from(j: TactileSampleJson) -> Self {
        Self {
            seq: j.seq,
            timestamp_ns: j.timestamp_ns,
            counts: j.counts,
            _reserved: 0,
        }
    }
}

impl From<&RobotState> for RobotStateJson {
    fn from(m: &RobotState) -> Self {
        Self {
            seq: m.seq,
            timestamp_ns: m.timestamp_ns,
            joint_positions: nums(m.joint_positions),
            ee_position: nums(m.ee_position),
            ee_rotation: nums(m.ee_rotation),
            joint_velocities: nums(m.joint_velocities),
            ee_twist: nums(m.ee_twist),
        }
    }
}

impl From<RobotStateJson> for RobotState {
    fn from(j: RobotStateJson) -> Self {
        Self {
            seq: j.seq,
            timestamp_ns: j.timestamp_ns,
            joint_positions: floats(j.joint_positions),
            ee_position: floats(j.ee_position),
            ee_rotation: floats(j.ee_rotation),
            joint_velocities: floats(j.joint_velocities),
            ee_twist: floats(j.ee_twist),
        }
    }
}

impl From<&TwistCommand> for TwistCommandJson {
    fn from(m: &TwistCommand) -> Self {
        Self {
            seq: m.seq,
            timestamp_ns: m.timestamp_ns,
            sample_seq: m.sample_seq,
            sample_timestamp_ns: m.sample_timestamp_ns,
            twist: nums(m.twist),
            state: m.state,
        }
    }
}

impl From<TwistCommandJson> for TwistCommand {
    fn from(j: TwistCommandJson) -> Self {
        Self {
            seq: j.seq,
            timestamp_ns: j.timestamp_ns,
            sample_seq: j.sample_seq,
            sample_timestamp_ns: j.sample_timestamp_ns,
            twist: floats(j.twist),
            state: j.state,
            _reserved: 0,
        }
    }
}

impl From<&GroundTruth> for GroundTruthJson {
    fn from(m: &GroundTruth) -> Self {
        Self {
            seq: m.seq,
            timestamp_ns: m.timestamp_ns,
            sample_seq: m.sample_seq,
            in_contact: m.in_contact,
            contact_regions: m.contact_regions,
            contact_point: nums(m.contact_point),
            contact_normal: nums(m.contact_normal),
            normal_force: Num(m.normal_force),
            penetration: Num(m.penetration),
        }
    }
}

impl From<GroundTruthJson> for GroundTruth {
    fn from(j: GroundTruthJson) -> Self {
        Self {
            seq: j.seq,
            timestamp_ns: j.timestamp_ns,
            sample_seq: j.sample_seq,
            in_contact: j.in_contact,
            contact_regions: j.contact_regions,
            contact_point: floats(j.contact_point),
            contact_normal: floats(j.contact_normal),
            normal_force: j.normal_force.0,
            penetration: j.penetration.0,
        }
    }
}

impl From<&ServoStatus> for ServoStatusJson {
    fn from(m: &ServoStatus) -> Self {
        Self {
            seq: m.seq,
            timestamp_ns: m.timestamp_ns,
            sample_seq: m.sample_seq,
            state: m.state,
            reason: m.reason,
            latent: nums(m.latent),
            target: nums(m.target),
            latent_error: Num(m.latent_error),
            pressure: Num(m.pressure),
            twist: nums(m.twist),
            has_target: m.has_target,
            enabled: m.enabled,
            electrode_fault: m.electrode_fault,
            failed_electrodes: m.failed_electrodes,
            cycles: m.cycles,
            deadline_misses: m.deadline_misses,
            rejected_samples: m.rejected_samples,
            state_changes: m.state_changes,
            compute_ns: m.compute_ns,
            latency_ns: m.latency_ns,
            model_hash: Hash32(m.model_hash),
        }
    }
}

impl From<ServoStatusJson> for ServoStatus {
    fn from(j: ServoStatusJson) -> Self {
        Self {
            seq: j.seq,
            timestamp_ns: j.timestamp_ns,
            sample_seq: j.sample_seq,
            state: j.state,
            reason: j.reason,
            latent: floats(j.latent),
            target: floats(j.target),
            latent_error: j.latent_error.0,
            pressure: j.pressure.0,
            twist: floats(j.twist),
            has_target: j.has_target,
            enabled: j.enabled,
            electrode_fault: j.electrode_fault,
            _reserved: 0,
            failed_electrodes: j.failed_electrodes,
            cycles: j.cycles,
            deadline_misses: j.deadline_misses,
            rejected_samples: j.rejected_samples,
            state_changes: j.state_changes,
            compute_ns: j.compute_ns,
            latency_ns: j.latency_ns,
            model_hash: j.model_hash.0,
        }
    }
}

/// What the daemon made of each sample it served (100 Hz): its tared, low-passed readings. A
/// live topic (`tactilectl serve-foxglove`); the flight recorder keeps the same in
/// `/flight/cycle`. Mirrors tactile-ipc's ServoReadings without its padding. A number that is not
/// finite is left out (place off contact).
#[derive(Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub(crate) struct ServoReadingsJson {
    /// Increments by one per message.
    seq: u64,
    /// When it was published (ns, CLOCK_MONOTONIC).
    timestamp_ns: u64,
    /// seq of the tactile sample served.
    sample_seq: u64,
    /// The loop's cycle count after serving it.
    cycles: u64,
    /// Contact pressure: minus the mean of filtered (counts).
    #[schemars(with = "f64")]
    #[serde(default = "nan", skip_serializing_if = "not_finite")]
    pressure: Num,
    /// Each electrode's reading minus its offset, after the 1 Hz low-pass (counts), electrode
    /// i + 1 at index i.
    #[schemars(with = "[f64; N_ELECTRODES]")]
    #[serde(
        default = "nans::<N_ELECTRODES>",
        skip_serializing_if = "any_not_finite"
    )]
    filtered: [Num; N_ELECTRODES],
    /// 1 when the pressure is over the model's contact threshold.
    in_contact: u32,
    /// The contact's estimated place [u, v] (m, rad) in the sensor file's skin coordinates;
    /// absent (NaN) off contact or without a place map.
    #[schemars(with = "[f64; 2]")]
    #[serde(default = "nans::<2>", skip_serializing_if = "any_not_finite")]
    place: [Num; 2],
}

impl From<&ServoReadings> for ServoReadingsJson {
    fn from(m: &ServoReadings) -> Self {
        Self {
            seq: m.seq,
            timestamp_ns: m.timestamp_ns,
            sample_seq: m.sample_seq,
            cycles: m.cycles,
            pressure: Num(m.pressure),
            filtered: nums(m.filtered),
            in_contact: m.in_contact,
            place: nums(m.place),
        }
    }
}
