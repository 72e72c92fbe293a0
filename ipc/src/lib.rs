//! The wire contract of the tactile servo: every message that crosses a process boundary, the
//! names of the iceoryx2 services that carry them, and small helpers to open those services.
//!
//! Every message is `#[repr(C)]`, fixed-size, self-contained (no pointers), [`ZeroCopySend`] and
//! has a stable `#[type_name]` (`tactile::…`), so a Python or C++ peer that declares the same
//! layout opens the same service. `README.md` beside this crate gives every byte offset; the test
//! `tests/layout.rs` pins them. Padding is explicit (`_reserved` fields, always zero) so no byte
//! in shared memory is uninitialised.
//!
//! Conventions:
//! - timestamps are `CLOCK_MONOTONIC` nanoseconds (one clock for all processes on a machine);
//! - twists are `[v_x, v_y, v_z, w_x, w_y, w_z]` in m/s and rad/s;
//! - rotation matrices are row-major, `r[3 * row + col]`;
//! - strings are UTF-8 in fixed byte arrays, padded with NUL bytes ([`FixedText`]).
//!
//! This crate depends on no crate of the project: a driver for real hardware needs only this.
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

use iceoryx2::prelude::*;

pub mod clock;
mod names;
pub mod services;
mod text;
pub mod unfinished;

pub use names::{PrefixError, ServiceNames};
pub use text::FixedText;

/// Number of BioTac sensing electrodes in a [`TactileSample`].
pub const N_ELECTRODES: usize = 19;
/// Number of arm joints in a [`RobotState`].
pub const N_JOINTS: usize = 7;
/// Tactile sampling rate (Hz).
pub const TACTILE_RATE_HZ: u32 = 100;
/// Robot state and control rate (Hz).
pub const ROBOT_RATE_HZ: u32 = 300;
/// Largest model file a [`ModelUpdate`] carries (bytes).
pub const MODEL_CAPACITY: usize = 64 * 1024;
/// Largest path in a [`ControlRequest`] (bytes of UTF-8).
pub const PATH_CAPACITY: usize = 256;
/// Largest message in a [`ControlResponse`] (bytes of UTF-8).
pub const MESSAGE_CAPACITY: usize = 192;

/// One reading of the tactile sensor, published at [`TACTILE_RATE_HZ`] by the driver (or the
/// simulator). Service: [`ServiceNames::tactile_sample`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::TactileSample")]
pub struct TactileSample {
    /// Increments by one per sample; a gap means samples were lost.
    pub seq: u64,
    /// When the sample was taken (monotonic ns).
    pub timestamp_ns: u64,
    /// Raw 12-bit electrode counts (0..=4095), electrode `i + 1` at index `i`.
    pub counts: [u16; N_ELECTRODES],
    /// Zero.
    pub _reserved: u16,
}

/// Arm state, published at [`ROBOT_RATE_HZ`]. Service: [`ServiceNames::robot_state`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::RobotState")]
pub struct RobotState {
    /// Increments by one per state.
    pub seq: u64,
    /// When the state was measured (monotonic ns).
    pub timestamp_ns: u64,
    /// Joint positions (rad), joint 1 first.
    pub joint_positions: [f64; N_JOINTS],
    /// End-effector (finger frame) position in the base frame (m).
    pub ee_position: [f64; 3],
    /// End-effector orientation `R_e` in the base frame, row-major.
    pub ee_rotation: [f64; 9],
    /// Joint velocities (rad/s) over the last control period.
    pub joint_velocities: [f64; N_JOINTS],
    /// End-effector twist actually executed over the last control period, base frame
    /// (`J q_dot`; m/s, rad/s). In a demonstration this is the demonstrator's motion.
    pub ee_twist: [f64; 6],
}

/// A velocity command for the arm, published by the daemon once per tactile sample.
/// Service: [`ServiceNames::twist_command`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::TwistCommand")]
pub struct TwistCommand {
    /// Increments by one per command.
    pub seq: u64,
    /// When the command was published (monotonic ns).
    pub timestamp_ns: u64,
    /// `seq` of the tactile sample this command answers.
    pub sample_seq: u64,
    /// `timestamp_ns` of that sample (so a receiver measures sample-to-command latency).
    pub sample_timestamp_ns: u64,
    /// End-effector twist in the base frame (m/s, rad/s).
    pub twist: [f64; 6],
    /// The daemon's [`ServoStateCode`] when it sent this.
    pub state: u32,
    /// Zero.
    pub _reserved: u32,
}

/// States of the daemon's servo, as carried in [`ServoStatus::state`] and
/// [`TwistCommand::state`].
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, strum::FromRepr, strum::IntoStaticStr, strum::EnumIter,
)]
#[strum(serialize_all = "snake_case")]
#[repr(u32)]
pub enum ServoStateCode {
    /// Running but not servoing (disabled or no target).
    Idle = 0,
    /// Moving toward the target.
    Servoing = 1,
    /// Pressure below the contact threshold: zero twist.
    NoContact = 2,
    /// Within the dead-band of the target: zero twist.
    TargetReached = 3,
    /// Zero twist because of a fault; [`ServoStatus::reason`] says which.
    Fault = 4,
}

/// Why the daemon is in its state: the `reason` of [`ServoStatus`] (and of the daemon's logs).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    strum::FromRepr,
    strum::IntoStaticStr,
    strum::EnumIter,
    strum::EnumMessage,
)]
#[strum(serialize_all = "snake_case")]
#[repr(u32)]
pub enum ServoReason {
    /// Nothing to say.
    #[strum(message = "none")]
    None = 0,
    /// No model loaded.
    #[strum(message = "no model loaded")]
    NoModel = 1,
    /// Estimating offsets (at start-up or after `calibrate`).
    #[strum(message = "calibrating offsets")]
    Calibrating = 2,
    /// No tactile sample within the deadline.
    #[strum(message = "tactile sample deadline missed")]
    SampleDeadline = 3,
    /// No robot state, or the latest is older than the deadline.
    #[strum(message = "robot state missing or stale")]
    RobotStateStale = 4,
    /// The robot state's `R_e` is not a rotation.
    #[strum(message = "R_e is not a rotation")]
    BadRotation = 5,
    /// A sample, `R_e` or target was not finite.
    #[strum(message = "non-finite input")]
    NonFiniteInput = 6,
    /// The inverse dynamics had no solution.
    #[strum(message = "inverse dynamics has no solution")]
    NoSolution = 7,
    /// The configured inverse dynamics does not fit the model's dynamics.
    #[strum(message = "inverse dynamics does not fit the model")]
    MethodMismatch = 8,
    /// Servoing is disabled.
    #[strum(message = "disabled")]
    Disabled = 9,
    /// Enabled, but no target is set.
    #[strum(message = "no target")]
    NoTarget = 10,
    /// The sample was refused (out of range, repeated or out of order, reserved field not
    /// zero).
    #[strum(message = "sample refused")]
    RejectedSample = 11,
    /// The daemon's control thread stopped turning, so the loop disabled servoing by itself
    /// (`realtime.control_timeout_ms`); enable again once it answers.
    #[strum(message = "control thread not answering: servoing disabled by the loop")]
    ControlStalled = 12,
    /// An electrode failed ([`ServoStatus::failed_electrodes`]); the servo goes on without it,
    /// its reading filled in from the others.
    #[strum(message = "electrode failed: servoing without it")]
    ElectrodeFailed = 13,
    /// The offsets were re-tared off contact this cycle (`servo.auto_tare`).
    #[strum(message = "offsets re-tared off contact")]
    OffsetsRetared = 14,
}

/// A [`ServoStatus::electrode_fault`] code in words, for logs and the client.
pub fn electrode_fault_text(code: u8) -> &'static str {
    match code {
        0 => "working",
        1 => "stuck (the same count for 0.5 s: frozen, or dead at its offset)",
        2 => "at the rail (0 or 4095: an open or shorted connection)",
        3 => "noisy (far noisier than the other electrodes)",
        _ => "failed (a code this version does not know)",
    }
}

/// The electrodes set in a [`ServoStatus::failed_electrodes`] mask, numbered from 1, as text
/// (`E4, E10`), or `None` when none.
pub fn failed_electrodes_text(mask: u32) -> Option<String> {
    let names: Vec<String> = (0..N_ELECTRODES)
        .filter(|i| mask & (1 << i) != 0)
        .map(|i| format!("E{}", i + 1))
        .collect();
    (!names.is_empty()).then(|| names.join(", "))
}

impl ServoReason {
    /// A short description of a wire value, for logs and the client (`unknown` for a code this
    /// version does not know).
    pub fn describe(code: u32) -> &'static str {
        use strum::EnumMessage;
        Self::from_repr(code)
            .and_then(|r| r.get_message())
            .unwrap_or("unknown")
    }
}

/// The model's dynamics in [`ControlResponse::model_dynamics`] (0: no model).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, strum::FromRepr, strum::IntoStaticStr, strum::EnumIter,
)]
#[repr(u32)]
pub enum DynamicsCode {
    /// Non-linear, `h_fcnnNL`.
    #[strum(serialize = "NL")]
    NonLinear = 1,
    /// Locally linear, `h_fcnnLL`.
    #[strum(serialize = "LL")]
    LocallyLinear = 2,
}

/// The model's inverse dynamics in [`ControlResponse::model_method`] (0: no model).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, strum::FromRepr, strum::IntoStaticStr, strum::EnumIter,
)]
#[repr(u32)]
pub enum MethodCode {
    /// Neural-network Jacobian.
    #[strum(serialize = "NJ")]
    NeuralJacobian = 1,
    /// Locally linear.
    #[strum(serialize = "LL")]
    LocallyLinear = 2,
    /// Negative gradient.
    #[strum(serialize = "NG")]
    NegativeGradient = 3,
}

/// `name`, `name_of` and `ALL` for the wire enums: each value's one name, defined by its enum
/// (`snake_case` of the variant; `NL`, `NJ`, ... for the model codes), used by the daemon's logs,
/// the client, the evaluation and (checked by a test) the Python peer.
macro_rules! wire_names {
    ($($t:ty),* $(,)?) => {$(
        impl $t {
            /// This value's name.
            pub fn name(self) -> &'static str {
                self.into()
            }

            /// The name of wire value `code`, or `unknown_<code>` for one this version does not
            /// know.
            pub fn name_of(code: u32) -> std::borrow::Cow<'static, str> {
                match Self::from_repr(code) {
                    Some(v) => v.name().into(),
                    None => format!("unknown_{code}").into(),
                }
            }

            /// Every value, in wire order.
            pub fn all() -> impl Iterator<Item = Self> {
                <Self as strum::IntoEnumIterator>::iter()
            }
        }
    )*};
}

wire_names!(
    ServoStateCode,
    ServoReason,
    ControlKind,
    ControlStatus,
    SimControlKind,
    DynamicsCode,
    MethodCode,
);

/// The daemon's status, published after each command. Service: [`ServiceNames::servo_status`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::ServoStatus")]
pub struct ServoStatus {
    /// Increments by one per status.
    pub seq: u64,
    /// When the status was published (monotonic ns).
    pub timestamp_ns: u64,
    /// The tactile sample of this cycle.
    pub sample_seq: u64,
    /// [`ServoStateCode`].
    pub state: u32,
    /// Why the daemon is in this state: a [`ServoReason`] code, 0 = none.
    pub reason: u32,
    /// Latent state of this cycle.
    pub latent: [f64; 3],
    /// Target latent state (meaningful when `has_target` is 1).
    pub target: [f64; 3],
    /// Distance from latent to target (NaN without a target).
    pub latent_error: f64,
    /// Contact pressure `p` (counts).
    pub pressure: f64,
    /// The twist command of this cycle (base frame).
    pub twist: [f64; 6],
    /// 1 when a target is set.
    pub has_target: u8,
    /// 1 when servoing is enabled.
    pub enabled: u8,
    /// How the lowest-numbered failed electrode failed: 0 none, 1 stuck (frozen or dead), 2 at
    /// the rail (0 or 4095), 3 far noisier than the others.
    pub electrode_fault: u8,
    /// Zero.
    pub _reserved: u8,
    /// The failed electrodes: bit `i` set for electrode `i + 1` (0: none).
    pub failed_electrodes: u32,
    /// Cycles run since start.
    pub cycles: u64,
    /// Deadline misses (samples or robot state late) since start.
    pub deadline_misses: u64,
    /// Samples refused (out of range, out of order) since start.
    pub rejected_samples: u64,
    /// State changes since start.
    pub state_changes: u64,
    /// Compute time of this cycle (ns).
    pub compute_ns: u64,
    /// Sample timestamp to command publication of this cycle (ns).
    pub latency_ns: u64,
    /// Content hash (SHA-256) of the model in use; zero when none is loaded.
    pub model_hash: [u8; 32],
}

/// Kinds of [`ControlRequest`].
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, strum::FromRepr, strum::IntoStaticStr, strum::EnumIter,
)]
#[strum(serialize_all = "snake_case")]
#[repr(u32)]
pub enum ControlKind {
    /// Target = the current (tared, filtered) reading's latent state.
    SetTargetCapture = 1,
    /// Target = the latent state of [`ControlRequest::reading`].
    SetTargetReading = 2,
    /// Target = [`ControlRequest::latent`].
    SetTargetLatent = 3,
    /// Forget the target.
    ClearTarget = 4,
    /// Start servoing toward the target.
    Enable = 5,
    /// Stop servoing (zero twist).
    Disable = 6,
    /// Re-estimate electrode offsets (refused in contact).
    Calibrate = 7,
    /// Load the model file at [`ControlRequest::path`].
    LoadModel = 8,
    /// Report the model in use.
    ModelInfo = 9,
    /// Report statistics.
    Stats = 10,
    /// Write the flight recorder's ring to a file now (ring mode), or flush the current file
    /// (continuous mode); the response's message names the file.
    RecordDump = 11,
    /// Target = the latent state the model's place map gives for [`ControlRequest::place`]
    /// (a place on the skin and a pressure); refused, with the demonstrated range, for a place
    /// or pressure the demonstrations did not reach, or a model without a place map.
    SetTargetPlace = 12,
    /// Put back the model that ran before the one in use (refused when there was none); the
    /// one in use becomes the one before, so a second rollback undoes the first. A target given
    /// as a reading or a place keeps its meaning, as on every model swap.
    ModelRollback = 13,
}

/// A request to the daemon's control service ([`ServiceNames::control`], request-response).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::ControlRequest")]
pub struct ControlRequest {
    /// Chosen by the client, echoed in the response.
    pub request_id: u64,
    /// [`ControlKind`].
    pub kind: u32,
    /// Zero.
    pub _reserved: u32,
    /// Target latent state for [`ControlKind::SetTargetLatent`].
    pub latent: [f64; 3],
    /// Tared, filtered reading for [`ControlKind::SetTargetReading`] (counts).
    pub reading: [f64; N_ELECTRODES],
    /// Model file path for [`ControlKind::LoadModel`].
    pub path: FixedText<PATH_CAPACITY>,
    /// For [`ControlKind::SetTargetPlace`]: `u` (m) and `v` (rad) in the sensor file's skin
    /// coordinates, and the pressure (counts), NaN for the one typical of the demonstrations
    /// there.
    pub place: [f64; 3],
}

impl ControlRequest {
    /// A request of `kind` with every other field zero.
    pub fn new(request_id: u64, kind: ControlKind) -> Self {
        Self {
            request_id,
            kind: kind as u32,
            _reserved: 0,
            latent: [0.0; 3],
            reading: [0.0; N_ELECTRODES],
            path: FixedText::empty(),
            place: [0.0; 3],
        }
    }
}

/// Outcome of a [`ControlRequest`].
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, strum::FromRepr, strum::IntoStaticStr, strum::EnumIter,
)]
#[strum(serialize_all = "snake_case")]
#[repr(u32)]
pub enum ControlStatus {
    /// Done.
    Ok = 0,
    /// Refused; [`ControlResponse::message`] says why, nothing changed.
    Refused = 1,
    /// Failed while doing it; nothing changed.
    Error = 2,
}

/// The daemon's answer to a [`ControlRequest`]; model and statistics fields are filled for every
/// kind (the daemon's view at the time of the answer).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::ControlResponse")]
pub struct ControlResponse {
    /// The request's id.
    pub request_id: u64,
    /// The request's kind.
    pub kind: u32,
    /// [`ControlStatus`].
    pub status: u32,
    /// Human-readable outcome: what was done, or why not and what to do.
    pub message: FixedText<MESSAGE_CAPACITY>,
    /// Content hash of the model in use (zero: none).
    pub model_hash: [u8; 32],
    /// Model dynamics: a [`DynamicsCode`] (1 = NL, 2 = LL), 0 = no model.
    pub model_dynamics: u32,
    /// Model inverse dynamics: a [`MethodCode`] (1 = NJ, 2 = LL, 3 = NG), 0 = no model.
    pub model_method: u32,
    /// Model step (samples).
    pub model_step_samples: u32,
    /// Zero.
    pub _reserved: u32,
    /// Model `beta`.
    pub model_beta: f64,
    /// Model contact threshold (counts).
    pub model_contact_threshold: f64,
    /// Model latent range, minimum per axis.
    pub model_latent_min: [f64; 3],
    /// Model latent range, maximum per axis.
    pub model_latent_max: [f64; 3],
    /// Current target (NaN when none).
    pub target: [f64; 3],
    /// Cycles run.
    pub cycles: u64,
    /// Deadline misses.
    pub deadline_misses: u64,
    /// Samples refused.
    pub rejected_samples: u64,
    /// Compute time percentiles p50, p99, p99.9, max (ns).
    pub compute_ns: [u64; 4],
    /// Sample-to-command latency percentiles p50, p99, p99.9, max (ns).
    pub latency_ns: [u64; 4],
}

impl ControlResponse {
    /// The answer to `req` with `status` and `message` (cut to [`MESSAGE_CAPACITY`] bytes at a
    /// character boundary), as a daemon without a model and without statistics would send it:
    /// no model (zeros), no target (NaN), zero counters. A server fills in what it has with
    /// struct update syntax: `ControlResponse { cycles, ..ControlResponse::answer(req, ..) }`.
    pub fn answer(req: &ControlRequest, status: ControlStatus, message: &str) -> Self {
        Self::to(req.request_id, req.kind, status, message)
    }

    /// The same for a request known by its id and kind.
    pub fn to(request_id: u64, kind: u32, status: ControlStatus, message: &str) -> Self {
        Self {
            request_id,
            kind,
            status: status as u32,
            message: FixedText::truncated(message),
            model_hash: [0; 32],
            model_dynamics: 0,
            model_method: 0,
            model_step_samples: 0,
            _reserved: 0,
            model_beta: 0.0,
            model_contact_threshold: 0.0,
            model_latent_min: [0.0; 3],
            model_latent_max: [0.0; 3],
            target: [f64::NAN; 3],
            cycles: 0,
            deadline_misses: 0,
            rejected_samples: 0,
            compute_ns: [0; 4],
            latency_ns: [0; 4],
        }
    }
}

/// A new model for the daemon, published by the trainer ([`ServiceNames::model_update`]).
///
/// The daemon applies it only if `len` fits, the SHA-256 of `bytes[..len]` equals `sha256`, and
/// the model file parses and validates; a half-written or damaged update is never applied.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::ModelUpdate")]
pub struct ModelUpdate {
    /// Increments by one per update from one publisher.
    pub seq: u64,
    /// When it was published (monotonic ns).
    pub timestamp_ns: u64,
    /// Bytes used in `bytes`.
    pub len: u32,
    /// Zero.
    pub _reserved: u32,
    /// SHA-256 of `bytes[..len]` (of the file, not the model's content hash).
    pub sha256: [u8; 32],
    /// The model file (safetensors), `len` bytes, the rest zero.
    pub bytes: [u8; MODEL_CAPACITY],
}

/// What the daemon makes of each sample it served: the tared, low-passed electrode readings its
/// model encodes, published by its control thread (never the loop) from the loop's cycle
/// reports, for viewers (`tactilectl serve-foxglove`). Service: [`ServiceNames::servo_readings`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::ServoReadings")]
pub struct ServoReadings {
    /// Increments by one per message.
    pub seq: u64,
    /// When it was published (monotonic ns).
    pub timestamp_ns: u64,
    /// The tactile sample served.
    pub sample_seq: u64,
    /// The loop's cycle count after serving it.
    pub cycles: u64,
    /// Contact pressure: minus the mean of `filtered` (counts; electrodes read lower in contact).
    pub pressure: f64,
    /// Each electrode's reading minus its offset, after the 1 Hz low-pass (counts), electrode 1
    /// first.
    pub filtered: [f64; N_ELECTRODES],
    /// 1 when the pressure is over the model's contact threshold.
    pub in_contact: u32,
    /// Zero.
    pub _reserved: u32,
    /// The contact's estimated place on the skin, `[u, v]` in the sensor file's skin
    /// coordinates (m, rad; `sensors/README.md`): where the model's place map puts this latent
    /// state at this pressure. NaN when not in contact or when the model carries no place map.
    pub place: [f64; 2],
}

/// What only a simulator knows, for evaluation; never read by the daemon.
/// Service: [`ServiceNames::ground_truth`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::GroundTruth")]
pub struct GroundTruth {
    /// Increments by one per message.
    pub seq: u64,
    /// Simulation time (monotonic ns in real-time mode, simulated ns in lockstep).
    pub timestamp_ns: u64,
    /// The tactile sample this truth belongs to.
    pub sample_seq: u64,
    /// 1 when the skin touches the handle.
    pub in_contact: u32,
    /// Number of separate contact regions (0 when not in contact).
    pub contact_regions: u32,
    /// Contact point on the outer skin, finger frame (m); centroid of the main region.
    pub contact_point: [f64; 3],
    /// Outward skin normal at the contact point, finger frame.
    pub contact_normal: [f64; 3],
    /// Total normal force (N).
    pub normal_force: f64,
    /// Largest penetration of skin into the handle (m).
    pub penetration: f64,
}

/// Kinds of [`SimControlRequest`].
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, strum::FromRepr, strum::IntoStaticStr, strum::EnumIter,
)]
#[strum(serialize_all = "snake_case")]
#[repr(u32)]
pub enum SimControlKind {
    /// Back to the configured initial state (arm, offsets, clock keep running).
    Reset = 1,
    /// Move the finger to [`SimControlRequest::position`] / [`SimControlRequest::rotation`]
    /// (base frame) at once.
    PlacePose = 2,
    /// Put the finger in contact with the handle at skin location
    /// [`SimControlRequest::skin_location`] with normal force [`SimControlRequest::force`].
    PlaceContact = 3,
    /// Run demonstration number [`SimControlRequest::demo`] of the scripted set (the demonstrator
    /// moves the arm; twist commands are ignored until it ends).
    RunDemo = 4,
    /// Stop a running demonstration where it is.
    StopDemo = 5,
    /// Report the current ground truth and status only.
    Status = 6,
    /// Lockstep only: publish [`SimControlRequest::demo`] more tactile samples, then hold
    /// (serving control requests, publishing nothing) until the next advance. The first advance
    /// ends free running; an evaluation uses it to make every request land on a known sample.
    Advance = 7,
}

/// A request to the simulator's control service ([`ServiceNames::sim_control`],
/// request-response). Only a simulator serves it; a real driver does not.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::SimControlRequest")]
pub struct SimControlRequest {
    /// Chosen by the client, echoed in the response.
    pub request_id: u64,
    /// [`SimControlKind`].
    pub kind: u32,
    /// Demonstration index for [`SimControlKind::RunDemo`]; number of samples for
    /// [`SimControlKind::Advance`].
    pub demo: u32,
    /// Finger position, base frame (m), for [`SimControlKind::PlacePose`].
    pub position: [f64; 3],
    /// Finger orientation, base frame, row-major, for [`SimControlKind::PlacePose`].
    pub rotation: [f64; 9],
    /// Skin coordinates `(u, v)` for [`SimControlKind::PlaceContact`] (meaning per geometry:
    /// see `hil_sim/README.md`).
    pub skin_location: [f64; 2],
    /// Normal force (N) for [`SimControlKind::PlaceContact`].
    pub force: f64,
}

impl SimControlRequest {
    /// A request of `kind` with every other field zero (rotation identity).
    pub fn new(request_id: u64, kind: SimControlKind) -> Self {
        Self {
            request_id,
            kind: kind as u32,
            demo: 0,
            position: [0.0; 3],
            rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            skin_location: [0.0; 2],
            force: 0.0,
        }
    }
}

/// The simulator's answer to a [`SimControlRequest`], with its state after the request.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tactile::SimControlResponse")]
pub struct SimControlResponse {
    /// The request's id.
    pub request_id: u64,
    /// The request's kind.
    pub kind: u32,
    /// [`ControlStatus`].
    pub status: u32,
    /// What was done, or why not and what to do.
    pub message: FixedText<MESSAGE_CAPACITY>,
    /// Ground truth now.
    pub truth: GroundTruth,
    /// Finger pose now (see [`RobotState`]).
    pub robot: RobotState,
    /// Simulated time (ns since start).
    pub sim_time_ns: u64,
    /// Tactile samples published.
    pub tactile_samples: u64,
    /// Control periods in which the watchdog zeroed the velocity (no fresh command).
    pub watchdog_trips: u64,
    /// Control periods in which a joint limit stopped a joint.
    pub limit_hits: u64,
    /// Tactile period jitter (|actual - nominal wake-up|) p50, p99, max (ns); real-time mode only.
    pub jitter_ns: [u64; 3],
    /// Ticks that started more than one period late (real-time mode).
    pub overruns: u64,
    /// Demonstrations running or queued (`tactile-sim run --demo`): 0 when none is.
    pub demo_running: u32,
    /// 1 in lockstep mode, 0 in real time.
    pub lockstep: u32,
}

/// Reads a payload type's stable name, as peers must declare it.
pub fn type_name_of<T: ZeroCopySend>() -> &'static str {
    // SAFETY: `type_name` is only unsafe to *implement* (it must be unique and stable); calling
    // it has no preconditions.
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// Remove what processes killed earlier left in shared memory (iceoryx2's dead-node API), so no
/// restart needs a manual clean-up. Every long-running process calls it at start-up. Returns
/// how many dead nodes were cleaned, and logs the number (info) when there were any.
///
/// Segments a process was killed while creating are removed first
/// ([`unfinished::remove_unfinished_segments`]): iceoryx2 would wait for them forever.
pub fn clean_dead_nodes() -> usize {
    unfinished::remove_unfinished_segments();
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    });
    if cleaned > 0 {
        tracing::info!(
            cleaned,
            "removed stale iceoryx2 resources of dead processes"
        );
    }
    cleaned
}

/// Failure to open a service.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The name is not a valid iceoryx2 service name.
    #[error("service name {name:?} is invalid ({reason}); check the configured prefix")]
    Name {
        /// The name.
        name: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// The service does not exist (nobody serves it) and the opener was not to create it.
    #[error("no service {name:?}: is the process that serves it running, with this prefix?")]
    Missing {
        /// The name.
        name: String,
    },
    /// The service exists with another shape than this project's (`services`): created by
    /// another version, or by a process that is not part of the system.
    #[error(
        "service {name:?} exists with {found} {what}, not {expected}: it was created by another \
         version of the wire contract or by a process that is not part of this system; stop the \
         processes using this prefix (or choose another prefix) and start again"
    )]
    Shape {
        /// The name.
        name: String,
        /// The setting that differs.
        what: &'static str,
        /// The service's value.
        found: usize,
        /// This project's value.
        expected: usize,
    },
    /// iceoryx2 could not create a node.
    #[error("cannot create an iceoryx2 node ({reason}); is /dev/shm writable?")]
    Node {
        /// iceoryx2's reason.
        reason: String,
    },
    /// A port could not be created on an existing service: most often the service's one
    /// publisher or server (`services`: the command streams and control services allow one) is
    /// held by another process.
    #[error("cannot create the {port} of service {name:?} ({reason}){hint}")]
    Port {
        /// The service's name.
        name: String,
        /// Which port (`publisher`, `subscriber`, `notifier`, `listener`, `server`, `client`).
        port: &'static str,
        /// iceoryx2's reason.
        reason: String,
        /// What to do, when iceoryx2's reason says (empty otherwise).
        hint: &'static str,
    },
    /// The service exists with other settings or types, or shared memory failed.
    #[error(
        "cannot open service {name:?} ({reason}); another process may use the same prefix with a \
         different version of the wire contract, or stale shared memory is left: see ipc/README.md"
    )]
    Service {
        /// The name.
        name: String,
        /// iceoryx2's reason.
        reason: String,
    },
}
