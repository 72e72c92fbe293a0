//! The JSON form of every topic: serde mirrors of the `tactile-ipc` messages (which have no
//! serde), their hand-written JSON Schemas, and encoding and decoding.
//!
//! The mirrors have the wire structs' fields by name, without the `_reserved` padding; arrays
//! are JSON arrays, `model_hash` is 64 lowercase hex digits, and a number that is not finite
//! (NaN, ±infinity) is `null`, read back as NaN (JSON has no NaN; `ServoStatus::latent_error`
//! is NaN whenever there is no target).

use serde::de::{self, DeserializeOwned, Deserializer, Visitor};
use serde::ser::Serializer;
use serde::{Deserialize, Serialize};
use tactile_ipc::{
    GroundTruth, N_ELECTRODES, N_JOINTS, RobotState, ServoStatus, TactileSample, TwistCommand,
};

use crate::{DemoSegment, FlightCycle, FlightEvent, FlightKeyframe, Record};

/// The nine topics, in channel-id order (channel and schema id = index + 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Kind {
    Tactile,
    Robot,
    Twist,
    Truth,
    Status,
    Segment,
    Cycle,
    Event,
    Keyframe,
}

impl Kind {
    pub(crate) const ALL: [Kind; 9] = [
        Kind::Tactile,
        Kind::Robot,
        Kind::Twist,
        Kind::Truth,
        Kind::Status,
        Kind::Segment,
        Kind::Cycle,
        Kind::Event,
        Kind::Keyframe,
    ];

    pub(crate) fn index(self) -> usize {
        self as usize
    }

    /// Channel id and schema id in the files this crate writes.
    pub(crate) fn channel_id(self) -> u16 {
        self as u16 + 1
    }

    pub(crate) fn topic(self) -> &'static str {
        match self {
            Kind::Tactile => crate::topics::TACTILE_SAMPLE,
            Kind::Robot => crate::topics::ROBOT_STATE,
            Kind::Twist => crate::topics::ROBOT_TWIST,
            Kind::Truth => crate::topics::GROUND_TRUTH,
            Kind::Status => crate::topics::SERVO_STATUS,
            Kind::Segment => crate::topics::DEMO_SEGMENT,
            Kind::Cycle => crate::topics::FLIGHT_CYCLE,
            Kind::Event => crate::topics::FLIGHT_EVENT,
            Kind::Keyframe => crate::topics::FLIGHT_KEYFRAME,
        }
    }

    pub(crate) fn from_topic(topic: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.topic() == topic)
    }

    /// Schema name: the ipc type name (`tactile::…`), so a reader can tell the layout it mirrors.
    pub(crate) fn schema_name(self) -> &'static str {
        match self {
            Kind::Tactile => "tactile::TactileSample",
            Kind::Robot => "tactile::RobotState",
            Kind::Twist => "tactile::TwistCommand",
            Kind::Truth => "tactile::GroundTruth",
            Kind::Status => "tactile::ServoStatus",
            Kind::Segment => "tactile::DemoSegment",
            Kind::Cycle => "tactile::FlightCycle",
            Kind::Event => "tactile::FlightEvent",
            Kind::Keyframe => "tactile::FlightKeyframe",
        }
    }

    /// The JSON Schema (encoding `jsonschema`).
    pub(crate) fn schema(self) -> &'static str {
        match self {
            Kind::Tactile => SCHEMA_TACTILE_SAMPLE,
            Kind::Robot => SCHEMA_ROBOT_STATE,
            Kind::Twist => SCHEMA_TWIST_COMMAND,
            Kind::Truth => SCHEMA_GROUND_TRUTH,
            Kind::Status => SCHEMA_SERVO_STATUS,
            Kind::Segment => SCHEMA_DEMO_SEGMENT,
            Kind::Cycle => SCHEMA_FLIGHT_CYCLE,
            Kind::Event => SCHEMA_FLIGHT_EVENT,
            Kind::Keyframe => SCHEMA_FLIGHT_KEYFRAME,
        }
    }
}

/// JSON Schema of `/tactile/sample`.
pub(crate) const SCHEMA_TACTILE_SAMPLE: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "tactile::TactileSample",
  "description": "One reading of the BioTac tactile sensor (100 Hz). Mirrors tactile-ipc's TactileSample without its padding.",
  "type": "object",
  "properties": {
    "seq": { "type": "integer", "minimum": 0, "description": "Increments by one per sample; a gap means samples were lost." },
    "timestamp_ns": { "type": "integer", "minimum": 0, "description": "When the sample was taken (ns, CLOCK_MONOTONIC; simulated ns in lockstep simulation)." },
    "counts": { "type": "array", "items": { "type": "integer", "minimum": 0, "maximum": 65535 }, "minItems": 19, "maxItems": 19, "description": "Raw 12-bit electrode counts (0..=4095), electrode i + 1 at index i." }
  },
  "required": ["seq", "timestamp_ns", "counts"],
  "additionalProperties": false
}"#;

/// JSON Schema of `/robot/state`.
pub(crate) const SCHEMA_ROBOT_STATE: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "tactile::RobotState",
  "description": "Arm state (300 Hz). Mirrors tactile-ipc's RobotState. A number that is not finite is written as null.",
  "type": "object",
  "properties": {
    "seq": { "type": "integer", "minimum": 0, "description": "Increments by one per state." },
    "timestamp_ns": { "type": "integer", "minimum": 0, "description": "When the state was measured (ns, CLOCK_MONOTONIC; simulated ns in lockstep simulation)." },
    "joint_positions": { "type": "array", "items": { "type": "number" }, "minItems": 7, "maxItems": 7, "description": "Joint positions (rad), joint 1 first." },
    "ee_position": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "End-effector (finger frame) position in the base frame (m)." },
    "ee_rotation": { "type": "array", "items": { "type": "number" }, "minItems": 9, "maxItems": 9, "description": "End-effector orientation R_e in the base frame, row-major: r[3 * row + col]." },
    "joint_velocities": { "type": "array", "items": { "type": "number" }, "minItems": 7, "maxItems": 7, "description": "Joint velocities (rad/s) over the last control period, joint 1 first." },
    "ee_twist": { "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": "End-effector twist actually executed over the last control period, base frame (J q_dot), [v_x, v_y, v_z, w_x, w_y, w_z] (m/s, rad/s); in a demonstration, the demonstrator's motion." }
  },
  "required": ["seq", "timestamp_ns", "joint_positions", "ee_position", "ee_rotation", "joint_velocities", "ee_twist"],
  "additionalProperties": false
}"#;

/// JSON Schema of `/robot/twist`.
pub(crate) const SCHEMA_TWIST_COMMAND: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "tactile::TwistCommand",
  "description": "A velocity command for the arm, one per tactile sample (100 Hz). Mirrors tactile-ipc's TwistCommand without its padding. A number that is not finite is written as null.",
  "type": "object",
  "properties": {
    "seq": { "type": "integer", "minimum": 0, "description": "Increments by one per command." },
    "timestamp_ns": { "type": "integer", "minimum": 0, "description": "When the command was published (ns, CLOCK_MONOTONIC; simulated ns in lockstep simulation)." },
    "sample_seq": { "type": "integer", "minimum": 0, "description": "seq of the tactile sample this command answers." },
    "sample_timestamp_ns": { "type": "integer", "minimum": 0, "description": "timestamp_ns of that sample (ns), for sample-to-command latency." },
    "twist": { "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": "End-effector twist in the base frame, [v_x, v_y, v_z, w_x, w_y, w_z] (m/s, rad/s)." },
    "state": { "type": "integer", "minimum": 0, "description": "The daemon's servo state when it sent this: 0 idle, 1 servoing, 2 no contact, 3 target reached, 4 fault." }
  },
  "required": ["seq", "timestamp_ns", "sample_seq", "sample_timestamp_ns", "twist", "state"],
  "additionalProperties": false
}"#;

/// JSON Schema of `/sim/ground_truth`.
pub(crate) const SCHEMA_GROUND_TRUTH: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "tactile::GroundTruth",
  "description": "What only the simulator knows, for evaluation (100 Hz). Mirrors tactile-ipc's GroundTruth. A number that is not finite is written as null.",
  "type": "object",
  "properties": {
    "seq": { "type": "integer", "minimum": 0, "description": "Increments by one per message." },
    "timestamp_ns": { "type": "integer", "minimum": 0, "description": "Simulation time (ns; CLOCK_MONOTONIC in real-time mode, simulated ns in lockstep)." },
    "sample_seq": { "type": "integer", "minimum": 0, "description": "The tactile sample this truth belongs to." },
    "in_contact": { "type": "integer", "minimum": 0, "description": "1 when the skin touches the handle." },
    "contact_regions": { "type": "integer", "minimum": 0, "description": "Number of separate contact regions (0 when not in contact)." },
    "contact_point": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "Contact point on the outer skin, finger frame (m); centroid of the main region." },
    "contact_normal": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "Outward skin normal at the contact point, finger frame (unit vector)." },
    "normal_force": { "type": "number", "description": "Total normal force (N)." },
    "penetration": { "type": "number", "description": "Largest penetration of skin into the handle (m)." }
  },
  "required": ["seq", "timestamp_ns", "sample_seq", "in_contact", "contact_regions", "contact_point", "contact_normal", "normal_force", "penetration"],
  "additionalProperties": false
}"#;

/// JSON Schema of `/servo/status`.
pub(crate) const SCHEMA_SERVO_STATUS: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "tactile::ServoStatus",
  "description": "The daemon's status, one per cycle (100 Hz). Mirrors tactile-ipc's ServoStatus without its padding. A number that is not finite is written as null (latent_error is null whenever there is no target).",
  "type": "object",
  "properties": {
    "seq": { "type": "integer", "minimum": 0, "description": "Increments by one per status." },
    "timestamp_ns": { "type": "integer", "minimum": 0, "description": "When the status was published (ns, CLOCK_MONOTONIC; simulated ns in lockstep simulation)." },
    "sample_seq": { "type": "integer", "minimum": 0, "description": "The tactile sample of this cycle." },
    "state": { "type": "integer", "minimum": 0, "description": "Servo state: 0 idle, 1 servoing, 2 no contact, 3 target reached, 4 fault." },
    "reason": { "type": "integer", "minimum": 0, "description": "Why the daemon is in this state: a daemon-defined code, 0 = none." },
    "latent": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "Latent state of this cycle." },
    "target": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "Target latent state (meaningful when has_target is 1)." },
    "latent_error": { "type": "number", "description": "Distance from latent to target; null (NaN) without a target." },
    "pressure": { "type": "number", "description": "Contact pressure p (counts)." },
    "twist": { "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": "The twist command of this cycle, base frame, [v_x, v_y, v_z, w_x, w_y, w_z] (m/s, rad/s)." },
    "has_target": { "type": "integer", "minimum": 0, "maximum": 255, "description": "1 when a target is set." },
    "enabled": { "type": "integer", "minimum": 0, "maximum": 255, "description": "1 when servoing is enabled." },
    "cycles": { "type": "integer", "minimum": 0, "description": "Cycles run since start." },
    "deadline_misses": { "type": "integer", "minimum": 0, "description": "Deadline misses (samples or robot state late) since start." },
    "rejected_samples": { "type": "integer", "minimum": 0, "description": "Samples refused (out of range, out of order) since start." },
    "state_changes": { "type": "integer", "minimum": 0, "description": "State changes since start." },
    "compute_ns": { "type": "integer", "minimum": 0, "description": "Compute time of this cycle (ns)." },
    "latency_ns": { "type": "integer", "minimum": 0, "description": "Sample timestamp to command publication of this cycle (ns)." },
    "model_hash": { "type": "string", "pattern": "^[0-9a-f]{64}$", "description": "Content hash (SHA-256) of the model in use, 64 lowercase hex digits; all zeros when no model is loaded." }
  },
  "required": ["seq", "timestamp_ns", "sample_seq", "state", "reason", "latent", "target", "latent_error", "pressure", "twist", "has_target", "enabled", "cycles", "deadline_misses", "rejected_samples", "state_changes", "compute_ns", "latency_ns", "model_hash"],
  "additionalProperties": false
}"#;

/// JSON Schema of `/demo/segment`.
pub(crate) const SCHEMA_DEMO_SEGMENT: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "tactile::DemoSegment",
  "description": "One demonstration of the scripted demonstrator, written when it ends.",
  "type": "object",
  "properties": {
    "demo": { "type": "integer", "minimum": 0, "description": "0-based index of the demonstration over the whole set." },
    "motion": { "type": "string", "enum": ["rotation", "translation"], "description": "Kind of demonstrated motion." },
    "sub_part": { "type": "integer", "minimum": 0, "description": "Sub-part of the motion (0-based)." },
    "repetition": { "type": "integer", "minimum": 0, "description": "Repetition of that sub-part (0-based)." },
    "start_ns": { "type": "integer", "minimum": 0, "description": "Simulated time the demonstration starts, when the approach begins (ns)." },
    "end_ns": { "type": "integer", "minimum": 0, "description": "Simulated time it ends, after release (ns); also the message's log time." },
    "contact_samples": { "type": "integer", "minimum": 0, "description": "Tactile samples in contact during the demonstration." }
  },
  "required": ["demo", "motion", "sub_part", "repetition", "start_ns", "end_ns", "contact_samples"],
  "additionalProperties": false
}"#;

/// JSON Schema of `/flight/cycle`.
pub(crate) const SCHEMA_FLIGHT_CYCLE: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "tactile::FlightCycle",
  "description": "One turn of tactiled's loop that answered: a sample served, or a deadline miss (no sample). Inputs (sample, robot state) and outputs (twist, state, latent state). A number that is not finite is written as null.",
  "type": "object",
  "properties": {
    "n": { "type": "integer", "minimum": 0, "description": "Flight record number, over all flight topics; a gap means the recorder dropped records." },
    "cycle": { "type": "integer", "minimum": 0, "description": "The loop's cycle count after this one." },
    "time_ns": { "type": "integer", "minimum": 0, "description": "When the loop took the sample or declared the miss (ns, CLOCK_MONOTONIC)." },
    "sample": { "type": "object", "description": "The sample served; absent for a deadline miss.", "properties": {
        "seq": { "type": "integer", "minimum": 0, "description": "Sample sequence number." },
        "timestamp_ns": { "type": "integer", "minimum": 0, "description": "When the sample was taken (ns)." },
        "counts": { "type": "array", "items": { "type": "integer", "minimum": 0, "maximum": 65535 }, "minItems": 19, "maxItems": 19, "description": "Raw electrode counts." }
      }, "required": ["seq", "timestamp_ns", "counts"], "additionalProperties": false },
    "robot": { "type": "object", "description": "The robot state the cycle used (the newest at the sample's arrival); absent before the first and for a miss.", "properties": {
        "seq": { "type": "integer", "minimum": 0, "description": "Increments by one per state." },
        "timestamp_ns": { "type": "integer", "minimum": 0, "description": "When the state was measured (ns)." },
        "joint_positions": { "type": "array", "items": { "type": "number" }, "minItems": 7, "maxItems": 7, "description": "Joint positions (rad)." },
        "ee_position": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "End-effector position, base frame (m)." },
        "ee_rotation": { "type": "array", "items": { "type": "number" }, "minItems": 9, "maxItems": 9, "description": "R_e, row-major." },
        "joint_velocities": { "type": "array", "items": { "type": "number" }, "minItems": 7, "maxItems": 7, "description": "Joint velocities (rad/s)." },
        "ee_twist": { "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": "Executed end-effector twist, base frame." }
      }, "required": ["seq", "timestamp_ns", "joint_positions", "ee_position", "ee_rotation", "joint_velocities", "ee_twist"], "additionalProperties": false },
    "twist_seq": { "type": "integer", "minimum": 0, "description": "Sequence number of the twist command published." },
    "twist": { "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": "Twist commanded, base frame [v_x, v_y, v_z, w_x, w_y, w_z] (m/s, rad/s)." },
    "state": { "type": "integer", "minimum": 0, "description": "State after the cycle: 0 idle, 1 servoing, 2 no contact, 3 target reached, 4 fault." },
    "reason": { "type": "integer", "minimum": 0, "description": "Why (tactile-ipc ServoReason; tactilectl prints the names)." },
    "latent": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "Latent state (the last computed)." },
    "pressure": { "type": "number", "description": "Contact pressure (counts)." },
    "latent_error": { "type": "number", "description": "Latent distance to the target; absent when no step ran with a target." },
    "stepped": { "type": "boolean", "description": "Whether the servo step ran." },
    "compute_ns": { "type": "integer", "minimum": 0, "description": "Time the servo step took (ns); 0 without a step. Not reproduced by a replay." },
    "latency_ns": { "type": "integer", "minimum": 0, "description": "Sample time stamp to command publication (ns); 0 when the stamps are not on this machine's clock." }
  },
  "required": ["n", "cycle", "time_ns", "twist_seq", "twist", "state", "reason", "latent", "pressure", "stepped", "compute_ns", "latency_ns"],
  "additionalProperties": false
}"#;

/// JSON Schema of `/flight/event`.
pub(crate) const SCHEMA_FLIGHT_EVENT: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "tactile::FlightEvent",
  "description": "A control event tactiled's loop applied, in order with the cycles, or one of the recorder's own.",
  "type": "object",
  "properties": {
    "n": { "type": "integer", "minimum": 0, "description": "Flight record number, over all flight topics." },
    "time_ns": { "type": "integer", "minimum": 0, "description": "When the loop applied it (ns, CLOCK_MONOTONIC)." },
    "event": { "type": "string", "enum": ["set_target", "clear_target", "enable", "disable", "calibrate", "swap_model", "params", "dropped"], "description": "What happened." },
    "target": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "set_target: the latent target." },
    "samples": { "type": "integer", "minimum": 0, "description": "calibrate: samples averaged." },
    "model_hash": { "type": "string", "description": "Content hash of the model (64 lowercase hex digits); the model is the attachment model-<hash>.safetensors." },
    "params": { "type": "object", "description": "Servo parameters (mirror of ServoParams).", "properties": {
        "period_s": { "type": "number", "description": "Tactile period (s)." },
        "max_linear_speed": { "type": "number", "description": "m/s." },
        "max_angular_speed": { "type": "number", "description": "rad/s." },
        "max_normal_speed": { "type": "number", "description": "m/s along the pad's normal." },
        "max_linear_accel": { "type": "number", "description": "m/s^2." },
        "max_angular_accel": { "type": "number", "description": "rad/s^2." },
        "deadband": { "type": "number", "description": "Latent dead-band of the target." },
        "method": { "type": "string", "enum": ["NJ", "LL", "NG"], "description": "Inverse dynamics override; absent: the model's own." },
        "pressure_weight": { "type": "number", "description": "Weight of the pressure error." },
        "pressure_gain": { "type": "number", "description": "Pressure hold gain (m/s per latent unit)." },
        "action_scale": { "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": "Scale of each action component in the effort term." }
      }, "required": ["period_s", "max_linear_speed", "max_angular_speed", "max_normal_speed", "max_linear_accel", "max_angular_accel", "deadband", "pressure_weight", "pressure_gain", "action_scale"], "additionalProperties": false },
    "count": { "type": "integer", "minimum": 0, "description": "dropped: records the recorder lost before this point." }
  },
  "required": ["n", "time_ns", "event"],
  "additionalProperties": false
}"#;

/// JSON Schema of `/flight/keyframe`.
pub(crate) const SCHEMA_FLIGHT_KEYFRAME: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "tactile::FlightKeyframe",
  "description": "Everything tactiled's loop carries between cycles except the model: a replay starts at a keyframe.",
  "type": "object",
  "properties": {
    "n": { "type": "integer", "minimum": 0, "description": "Flight record number, over all flight topics." },
    "time_ns": { "type": "integer", "minimum": 0, "description": "When it was taken (ns, CLOCK_MONOTONIC)." },
    "servo": { "type": "object", "description": "The servo step's state (mirror of ServoSnapshot).", "properties": {
        "offsets": { "type": "array", "items": { "type": "number" }, "minItems": 19, "maxItems": 19, "description": "Electrode offsets (counts)." },
        "filter_b": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "Low-pass b0, b1, b2." },
        "filter_a": { "type": "array", "items": { "type": "number" }, "minItems": 2, "maxItems": 2, "description": "Low-pass a1, a2." },
        "filter_s1": { "type": "array", "items": { "type": "number" }, "minItems": 19, "maxItems": 19, "description": "First delay line." },
        "filter_s2": { "type": "array", "items": { "type": "number" }, "minItems": 19, "maxItems": 19, "description": "Second delay line." },
        "filter_primed": { "type": "boolean", "description": "Whether the filter was primed." },
        "filtered": { "type": "array", "items": { "type": "number" }, "minItems": 19, "maxItems": 19, "description": "Last tared, filtered reading." },
        "z_hist": { "type": "array", "items": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "z" }, "minItems": 64, "maxItems": 64, "description": "Latent history ring." },
        "a_hist": { "type": "array", "items": { "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": "a" }, "minItems": 64, "maxItems": 64, "description": "Command history ring (end-effector frame)." },
        "head": { "type": "integer", "minimum": 0, "description": "Next slot of the rings." },
        "history_valid": { "type": "boolean", "description": "Whether the history may be used." },
        "last_command": { "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": "Last command (end-effector frame)." }
      }, "required": ["offsets", "filter_b", "filter_a", "filter_s1", "filter_s2", "filter_primed", "filtered", "z_hist", "a_hist", "head", "history_valid", "last_command"], "additionalProperties": false },
    "params": { "type": "object", "description": "Servo parameters (mirror of ServoParams).", "properties": {
        "period_s": { "type": "number", "description": "Tactile period (s)." },
        "max_linear_speed": { "type": "number", "description": "m/s." },
        "max_angular_speed": { "type": "number", "description": "rad/s." },
        "max_normal_speed": { "type": "number", "description": "m/s along the pad's normal." },
        "max_linear_accel": { "type": "number", "description": "m/s^2." },
        "max_angular_accel": { "type": "number", "description": "rad/s^2." },
        "deadband": { "type": "number", "description": "Latent dead-band of the target." },
        "method": { "type": "string", "enum": ["NJ", "LL", "NG"], "description": "Inverse dynamics override; absent: the model's own." },
        "pressure_weight": { "type": "number", "description": "Weight of the pressure error." },
        "pressure_gain": { "type": "number", "description": "Pressure hold gain (m/s per latent unit)." },
        "action_scale": { "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": "Scale of each action component in the effort term." }
      }, "required": ["period_s", "max_linear_speed", "max_angular_speed", "max_normal_speed", "max_linear_accel", "max_angular_accel", "deadband", "pressure_weight", "pressure_gain", "action_scale"], "additionalProperties": false },
    "model_hash": { "type": "string", "description": "Content hash of the model (64 lowercase hex digits); the model is the attachment model-<hash>.safetensors." },
    "target": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "The latent target; absent: none." },
    "enabled": { "type": "boolean", "description": "Servoing enabled." },
    "calibration": { "type": "object", "description": "A calibration under way; absent: none.", "properties": {
        "sum": { "type": "array", "items": { "type": "number" }, "minItems": 19, "maxItems": 19, "description": "Sum of the raw readings." },
        "count": { "type": "integer", "minimum": 0, "description": "Readings summed." },
        "left": { "type": "integer", "minimum": 0, "description": "Samples still to take." }
      }, "required": ["sum", "count", "left"], "additionalProperties": false },
    "last_seq": { "type": "integer", "minimum": 0, "description": "Last sample's sequence number; absent before the first." },
    "last_sample_ts": { "type": "integer", "minimum": 0, "description": "Last served sample's time stamp (ns)." },
    "last_twist": { "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": "Last twist commanded (base frame)." },
    "report": { "type": "object", "description": "Counters and last outputs of the loop.", "properties": {
        "cycles": { "type": "integer", "minimum": 0, "description": "Cycles run." },
        "sample_seq": { "type": "integer", "minimum": 0, "description": "Last sample's sequence number." },
        "state": { "type": "integer", "minimum": 0, "description": "State." },
        "reason": { "type": "integer", "minimum": 0, "description": "Reason." },
        "latent": { "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3, "description": "Latent state." },
        "pressure": { "type": "number", "description": "Pressure (counts)." },
        "in_contact": { "type": "boolean", "description": "In contact." },
        "filtered": { "type": "array", "items": { "type": "number" }, "minItems": 19, "maxItems": 19, "description": "Tared, filtered reading." },
        "misses": { "type": "integer", "minimum": 0, "description": "Deadline misses." },
        "rejected": { "type": "integer", "minimum": 0, "description": "Samples refused." },
        "gaps": { "type": "integer", "minimum": 0, "description": "Sequence gaps." },
        "state_changes": { "type": "integer", "minimum": 0, "description": "State changes." },
        "calibrations": { "type": "integer", "minimum": 0, "description": "Calibrations completed." },
        "swaps": { "type": "integer", "minimum": 0, "description": "Models swapped in." },
        "enabled": { "type": "boolean", "description": "Servoing enabled." },
        "has_target": { "type": "boolean", "description": "A target is set." }
      }, "required": ["cycles", "sample_seq", "state", "reason", "latent", "pressure", "in_contact", "filtered", "misses", "rejected", "gaps", "state_changes", "calibrations", "swaps", "enabled", "has_target"], "additionalProperties": false }
  },
  "required": ["n", "time_ns", "servo", "params", "enabled", "last_sample_ts", "last_twist", "report"],
  "additionalProperties": false
}"#;

/// An `f64` whose JSON form is a number, or `null` when it is not finite (read back as NaN).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Num(pub(crate) f64);

impl Serialize for Num {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if self.0.is_finite() {
            s.serialize_f64(self.0)
        } else {
            s.serialize_none()
        }
    }
}

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Option::<f64>::deserialize(d).map(|v| Num(v.unwrap_or(f64::NAN)))
    }
}

fn nums<const N: usize>(a: [f64; N]) -> [Num; N] {
    a.map(Num)
}

fn floats<const N: usize>(a: [Num; N]) -> [f64; N] {
    a.map(|n| n.0)
}

/// `#[serde(with = "nn")]` for `f64` fields of the public flight types: numbers that are not
/// finite are `null` ("not a number is null"), read back as NaN, as [`Num`] does for the
/// mirrors; for `f64`, arrays and vectors of them, and options of those (an absent option is
/// skipped by the field's `skip_serializing_if`, so `null` never stands for `None`).
pub(crate) mod nn {
    use serde::de::DeserializeOwned;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use super::Num;

    pub(crate) trait Floats: Sized {
        type Json: Serialize + DeserializeOwned;
        fn to_json(&self) -> Self::Json;
        fn from_json(j: Self::Json) -> Self;
    }

    impl Floats for f64 {
        type Json = Num;
        fn to_json(&self) -> Num {
            Num(*self)
        }
        fn from_json(j: Num) -> Self {
            j.0
        }
    }

    impl<const N: usize> Floats for [f64; N]
    where
        [Num; N]: Serialize + DeserializeOwned,
    {
        type Json = [Num; N];
        fn to_json(&self) -> [Num; N] {
            self.map(Num)
        }
        fn from_json(j: [Num; N]) -> Self {
            j.map(|n| n.0)
        }
    }

    impl<T: Floats> Floats for Vec<T> {
        type Json = Vec<T::Json>;
        fn to_json(&self) -> Self::Json {
            self.iter().map(T::to_json).collect()
        }
        fn from_json(j: Self::Json) -> Self {
            j.into_iter().map(T::from_json).collect()
        }
    }

    impl<T: Floats> Floats for Option<T> {
        type Json = Option<T::Json>;
        fn to_json(&self) -> Self::Json {
            self.as_ref().map(T::to_json)
        }
        fn from_json(j: Self::Json) -> Self {
            j.map(T::from_json)
        }
    }

    pub(crate) fn serialize<S: Serializer, T: Floats>(v: &T, s: S) -> Result<S::Ok, S::Error> {
        v.to_json().serialize(s)
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>, T: Floats>(d: D) -> Result<T, D::Error> {
        T::Json::deserialize(d).map(T::from_json)
    }
}

/// 32 bytes as 64 lowercase hex digits.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Hash32(pub(crate) [u8; 32]);

const HEX: &[u8; 16] = b"0123456789abcdef";

impl Serialize for Hash32 {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut text = [0u8; 64];
        for (i, b) in self.0.iter().enumerate() {
            text[2 * i] = HEX[usize::from(b >> 4)];
            text[2 * i + 1] = HEX[usize::from(b & 0x0f)];
        }
        let text = std::str::from_utf8(&text).map_err(serde::ser::Error::custom)?;
        s.serialize_str(text)
    }
}

impl<'de> Deserialize<'de> for Hash32 {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct HexVisitor;
        impl Visitor<'_> for HexVisitor {
            type Value = Hash32;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a string of 64 lowercase hex digits")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Hash32, E> {
                let digit = |c: u8| match c {
                    b'0'..=b'9' => Some(c - b'0'),
                    b'a'..=b'f' => Some(c - b'a' + 10),
                    _ => None,
                };
                let bytes = v.as_bytes();
                if bytes.len() != 64 {
                    return Err(E::invalid_value(de::Unexpected::Str(v), &self));
                }
                let mut out = [0u8; 32];
                for (i, pair) in bytes.chunks_exact(2).enumerate() {
                    match (digit(pair[0]), digit(pair[1])) {
                        (Some(hi), Some(lo)) => out[i] = hi << 4 | lo,
                        _ => return Err(E::invalid_value(de::Unexpected::Str(v), &self)),
                    }
                }
                Ok(Hash32(out))
            }
        }
        d.deserialize_str(HexVisitor)
    }
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct TactileSampleJson {
    seq: u64,
    timestamp_ns: u64,
    counts: [u16; N_ELECTRODES],
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RobotStateJson {
    seq: u64,
    timestamp_ns: u64,
    joint_positions: [Num; N_JOINTS],
    ee_position: [Num; 3],
    ee_rotation: [Num; 9],
    joint_velocities: [Num; N_JOINTS],
    ee_twist: [Num; 6],
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TwistCommandJson {
    seq: u64,
    timestamp_ns: u64,
    sample_seq: u64,
    sample_timestamp_ns: u64,
    twist: [Num; 6],
    state: u32,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GroundTruthJson {
    seq: u64,
    timestamp_ns: u64,
    sample_seq: u64,
    in_contact: u32,
    contact_regions: u32,
    contact_point: [Num; 3],
    contact_normal: [Num; 3],
    normal_force: Num,
    penetration: Num,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ServoStatusJson {
    seq: u64,
    timestamp_ns: u64,
    sample_seq: u64,
    state: u32,
    reason: u32,
    latent: [Num; 3],
    target: [Num; 3],
    latent_error: Num,
    pressure: Num,
    twist: [Num; 6],
    has_target: u8,
    enabled: u8,
    cycles: u64,
    deadline_misses: u64,
    rejected_samples: u64,
    state_changes: u64,
    compute_ns: u64,
    latency_ns: u64,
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
            _reserved: [0; 6],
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

/// Appends the JSON form of `record` to `out`.
pub(crate) fn encode(record: &Record, out: &mut Vec<u8>) -> Result<(), serde_json::Error> {
    match record {
        Record::Tactile(m) => serde_json::to_writer(out, &TactileSampleJson::from(m)),
        Record::Robot(m) => serde_json::to_writer(out, &RobotStateJson::from(m)),
        Record::Twist(m) => serde_json::to_writer(out, &TwistCommandJson::from(m)),
        Record::Truth(m) => serde_json::to_writer(out, &GroundTruthJson::from(m)),
        Record::Status(m) => serde_json::to_writer(out, &ServoStatusJson::from(m)),
        Record::Segment(m) => serde_json::to_writer(out, m),
        Record::Cycle(m) => serde_json::to_writer(out, m),
        Record::Event(m) => serde_json::to_writer(out, m),
        Record::Keyframe(m) => serde_json::to_writer(out, m),
    }
}

/// Why a message's JSON does not match its topic's schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct FieldError {
    /// Path of the offending field (`counts[3]`), `.` for the object itself.
    pub field: String,
    /// serde_json's explanation (with line and column).
    pub reason: String,
}

/// Decodes one message of topic `kind`.
pub(crate) fn decode(kind: Kind, data: &[u8]) -> Result<Record, FieldError> {
    Ok(match kind {
        Kind::Tactile => Record::Tactile(parse::<TactileSampleJson>(data)?.into()),
        Kind::Robot => Record::Robot(parse::<RobotStateJson>(data)?.into()),
        Kind::Twist => Record::Twist(parse::<TwistCommandJson>(data)?.into()),
        Kind::Truth => Record::Truth(parse::<GroundTruthJson>(data)?.into()),
        Kind::Status => Record::Status(parse::<ServoStatusJson>(data)?.into()),
        Kind::Segment => Record::Segment(parse::<DemoSegment>(data)?),
        Kind::Cycle => Record::Cycle(Box::new(parse::<FlightCycle>(data)?)),
        Kind::Event => Record::Event(parse::<FlightEvent>(data)?),
        Kind::Keyframe => Record::Keyframe(Box::new(parse::<FlightKeyframe>(data)?)),
    })
}

/// Parses at full speed; only when that fails, parses again to find the field's path.
fn parse<T: DeserializeOwned>(data: &[u8]) -> Result<T, FieldError> {
    let first = match serde_json::from_slice::<T>(data) {
        Ok(v) => return Ok(v),
        Err(e) => e,
    };
    let mut de = serde_json::Deserializer::from_slice(data);
    let (path, reason) = match serde_path_to_error::deserialize::<_, T>(&mut de) {
        Err(e) => (e.path().to_string(), e.inner().to_string()),
        // Only trailing characters after a valid object fail the first parse.
        Ok(_) => (".".to_owned(), first.to_string()),
    };
    Err(FieldError {
        field: field_of(&path, &reason),
        reason,
    })
}

/// The field an error is about: its path, or for a missing or unknown field (reported at the
/// object, path `.`) the name serde quotes in backticks.
fn field_of(path: &str, reason: &str) -> String {
    if path == "." {
        let mentions_field =
            reason.starts_with("missing field") || reason.starts_with("unknown field");
        if let Some(name) = reason.split('`').nth(1).filter(|_| mentions_field) {
            return name.to_owned();
        }
    }
    path.to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Motion;
    use serde_json::Value;

    /// One record of every kind, every number distinct and not round.
    fn samples() -> Vec<Record> {
        let f = |i: usize| 0.1 + i as f64 / 7.0;
        vec![
            Record::Tactile(TactileSample {
                seq: 1,
                timestamp_ns: 2,
                counts: std::array::from_fn(|i| i as u16 * 200),
                _reserved: 0,
            }),
            Record::Robot(RobotState {
                seq: 3,
                timestamp_ns: 4,
                joint_positions: std::array::from_fn(f),
                ee_position: std::array::from_fn(|i| f(i + 10)),
                ee_rotation: std::array::from_fn(|i| f(i + 20)),
                joint_velocities: std::array::from_fn(|i| f(i + 30)),
                ee_twist: std::array::from_fn(|i| f(i + 40)),
            }),
            Record::Twist(TwistCommand {
                seq: 5,
                timestamp_ns: 6,
                sample_seq: 7,
                sample_timestamp_ns: 8,
                twist: std::array::from_fn(f),
                state: 1,
                _reserved: 0,
            }),
            Record::Truth(GroundTruth {
                seq: 9,
                timestamp_ns: 10,
                sample_seq: 11,
                in_contact: 1,
                contact_regions: 2,
                contact_point: std::array::from_fn(f),
                contact_normal: std::array::from_fn(|i| f(i + 3)),
                normal_force: 1.25,
                penetration: 0.0005,
            }),
            Record::Status(ServoStatus {
                seq: 12,
                timestamp_ns: 13,
                sample_seq: 14,
                state: 1,
                reason: 0,
                latent: std::array::from_fn(f),
                target: std::array::from_fn(|i| f(i + 3)),
                latent_error: 0.5,
                pressure: 123.5,
                twist: std::array::from_fn(|i| f(i + 6)),
                has_target: 1,
                enabled: 1,
                _reserved: [0; 6],
                cycles: 15,
                deadline_misses: 16,
                rejected_samples: 17,
                state_changes: 18,
                compute_ns: 19,
                latency_ns: 20,
                model_hash: [0xab; 32],
            }),
            Record::Segment(DemoSegment {
                demo: 21,
                motion: Motion::Translation,
                sub_part: 3,
                repetition: 2,
                start_ns: 22,
                end_ns: 23,
                contact_samples: 24,
            }),
            Record::Cycle(Box::new(FlightCycle {
                n: 25,
                cycle: 26,
                time_ns: 27,
                sample: Some(TactileSample {
                    seq: 28,
                    timestamp_ns: 29,
                    counts: std::array::from_fn(|i| i as u16 * 100 + 1),
                    _reserved: 0,
                }),
                robot: Some(RobotState {
                    seq: 30,
                    timestamp_ns: 31,
                    joint_positions: std::array::from_fn(f),
                    ee_position: std::array::from_fn(|i| f(i + 10)),
                    ee_rotation: std::array::from_fn(|i| f(i + 20)),
                    joint_velocities: std::array::from_fn(|i| f(i + 30)),
                    ee_twist: std::array::from_fn(|i| f(i + 40)),
                }),
                twist_seq: 32,
                twist: std::array::from_fn(|i| f(i + 50)),
                state: 1,
                reason: 0,
                latent: std::array::from_fn(|i| f(i + 60)),
                pressure: 88.5,
                latent_error: Some(0.25),
                stepped: true,
                compute_ns: 33,
                latency_ns: 34,
            })),
            Record::Event(FlightEvent {
                n: 35,
                time_ns: 36,
                event: crate::FlightEventKind::Params,
                target: Some([0.1, 0.2, 0.3]),
                samples: Some(37),
                model_hash: Some([0x12; 32]),
                params: Some(params(f)),
                count: Some(38),
            }),
            Record::Keyframe(Box::new(FlightKeyframe {
                n: 39,
                time_ns: 40,
                servo: crate::FlightServo {
                    offsets: std::array::from_fn(|i| f(i + 70)),
                    filter_b: [0.1, 0.2, 0.1],
                    filter_a: [-1.9, 0.9],
                    filter_s1: std::array::from_fn(|i| f(i + 90)),
                    filter_s2: std::array::from_fn(|i| f(i + 110)),
                    filter_primed: true,
                    filtered: std::array::from_fn(|i| f(i + 130)),
                    z_hist: (0..64).map(|k| std::array::from_fn(|i| f(k + i))).collect(),
                    a_hist: (0..64)
                        .map(|k| std::array::from_fn(|i| f(k * 2 + i)))
                        .collect(),
                    head: 41,
                    history_valid: true,
                    last_command: std::array::from_fn(|i| f(i + 150)),
                },
                params: params(f),
                model_hash: Some([0x34; 32]),
                target: Some([0.4, 0.5, 0.6]),
                enabled: true,
                calibration: Some(crate::FlightCalibration {
                    sum: std::array::from_fn(|i| f(i + 160)),
                    count: 42,
                    left: 43,
                }),
                last_seq: Some(44),
                last_sample_ts: 45,
                last_twist: std::array::from_fn(|i| f(i + 180)),
                report: crate::FlightReport {
                    cycles: 46,
                    sample_seq: 47,
                    state: 2,
                    reason: 3,
                    latent: [0.7, 0.8, 0.9],
                    pressure: 12.5,
                    in_contact: true,
                    filtered: std::array::from_fn(|i| f(i + 190)),
                    misses: 48,
                    rejected: 49,
                    gaps: 50,
                    state_changes: 51,
                    calibrations: 52,
                    swaps: 53,
                    enabled: true,
                    has_target: true,
                },
            })),
        ]
    }

    fn params(f: impl Fn(usize) -> f64) -> crate::FlightParams {
        crate::FlightParams {
            period_s: 0.01,
            max_linear_speed: f(1),
            max_angular_speed: f(2),
            max_normal_speed: f(3),
            max_linear_accel: f(4),
            max_angular_accel: f(5),
            deadband: f(6),
            method: Some("NJ".into()),
            pressure_weight: f(7),
            pressure_gain: f(8),
            action_scale: std::array::from_fn(|i| f(i + 9)),
        }
    }

    /// Whether `value` is of JSON Schema type `ty` (with `items` for arrays).
    fn check_value(path: &str, schema: &Value, value: &Value) {
        let ty = schema["type"].as_str().unwrap_or_else(|| {
            panic!("{path}: \"type\" must be one string (Foxglove reads no other): {schema}")
        });
        match ty {
            "integer" => assert!(value.is_u64(), "{path}: {value} is not an integer"),
            "number" => assert!(value.is_number(), "{path}: {value} is not a number"),
            "boolean" => assert!(value.is_boolean(), "{path}: {value} is not a boolean"),
            "object" => check_object(path, schema, value),
            "string" => {
                let text = value
                    .as_str()
                    .unwrap_or_else(|| panic!("{path}: not a string"));
                if let Some(allowed) = schema.get("enum") {
                    assert!(
                        allowed.as_array().unwrap().iter().any(|a| a == value),
                        "{path}: {text} not in {allowed}"
                    );
                }
            }
            "array" => {
                let items = value
                    .as_array()
                    .unwrap_or_else(|| panic!("{path}: not an array"));
                assert_eq!(
                    schema["minItems"].as_u64(),
                    Some(items.len() as u64),
                    "{path}"
                );
                assert_eq!(
                    schema["maxItems"].as_u64(),
                    Some(items.len() as u64),
                    "{path}"
                );
                for (i, item) in items.iter().enumerate() {
                    check_value(&format!("{path}[{i}]"), &schema["items"], item);
                }
            }
            other => panic!("{path}: unexpected type {other}"),
        }
    }

    /// An object against its schema: exactly the declared properties (the samples have every
    /// optional field), the required ones among them, each described and of its type.
    fn check_object(path: &str, schema: &Value, value: &Value) {
        assert_eq!(schema["type"], "object", "{path}");
        assert_eq!(schema["additionalProperties"], false, "{path}");
        let object = value
            .as_object()
            .unwrap_or_else(|| panic!("{path}: not an object"));
        let properties = schema["properties"].as_object().unwrap();
        let fields: Vec<&String> = object.keys().collect();
        let declared: Vec<&String> = properties.keys().collect();
        assert_eq!(fields, declared, "{path}: fields vs schema properties");
        for r in schema["required"].as_array().unwrap() {
            assert!(
                object.contains_key(r.as_str().unwrap()),
                "{path}: required {r} not written"
            );
        }
        for (name, prop) in properties {
            assert!(
                prop["description"].is_string(),
                "{path}.{name}: no description"
            );
            check_value(&format!("{path}.{name}"), prop, &object[name]);
        }
    }

    #[test]
    fn schemas_have_exactly_the_serialised_fields() {
        let samples = samples();
        assert_eq!(samples.len(), Kind::ALL.len());
        for (kind, record) in Kind::ALL.into_iter().zip(&samples) {
            assert_eq!(record.kind(), kind);
            let schema: Value = serde_json::from_str(kind.schema())
                .unwrap_or_else(|e| panic!("{}: schema is not JSON: {e}", kind.topic()));
            assert_eq!(schema["title"], kind.schema_name());
            assert_eq!(schema["type"], "object");
            assert_eq!(schema["additionalProperties"], false);
            let mut out = Vec::new();
            encode(record, &mut out).unwrap();
            let value: Value = serde_json::from_slice(&out).unwrap();
            let object = value.as_object().unwrap();
            let properties = schema["properties"].as_object().unwrap();
            let fields: Vec<&String> = object.keys().collect();
            let declared: Vec<&String> = properties.keys().collect();
            assert_eq!(
                fields,
                declared,
                "{}: fields vs schema properties",
                kind.topic()
            );
            let mut required: Vec<&str> = schema["required"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r.as_str().unwrap())
                .collect();
            required.sort_unstable();
            let fields: Vec<&str> = object.keys().map(String::as_str).collect();
            if kind < Kind::Cycle {
                assert_eq!(required, fields, "{}: required", kind.topic());
            } else {
                // Flight records skip their absent options; the samples have them all.
                assert!(
                    required.iter().all(|r| fields.contains(r)),
                    "{}",
                    kind.topic()
                );
                assert!(required.len() < fields.len(), "{}", kind.topic());
            }
            for (name, prop) in properties {
                assert!(
                    prop["description"].is_string(),
                    "{}.{name}: no description",
                    kind.topic()
                );
                check_value(&format!("{}.{name}", kind.topic()), prop, &object[name]);
            }
            // And the object decodes to the same record.
            assert_eq!(&decode(kind, &out).unwrap(), record);
        }
    }

    #[test]
    fn hash_is_lowercase_hex_both_ways() {
        let mut h = [0u8; 32];
        h[0] = 0xab;
        h[31] = 0x0f;
        let text = serde_json::to_string(&Hash32(h)).unwrap();
        assert_eq!(text, format!("\"ab{}0f\"", "0".repeat(60)));
        let back: Hash32 = serde_json::from_str(&text).unwrap();
        assert_eq!(back.0, h);
        assert!(serde_json::from_str::<Hash32>(&text.to_uppercase()).is_err());
        assert!(serde_json::from_str::<Hash32>("\"abc\"").is_err());
    }

    #[test]
    fn non_finite_numbers_are_null_and_read_as_nan() {
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(serde_json::to_string(&Num(v)).unwrap(), "null");
        }
        assert!(serde_json::from_str::<Num>("null").unwrap().0.is_nan());
        assert_eq!(serde_json::from_str::<Num>("3").unwrap().0, 3.0);
    }

    #[test]
    fn field_errors_name_the_field() {
        let e = parse::<TactileSampleJson>(br#"{"seq":1,"timestamp_ns":2}"#).unwrap_err();
        assert_eq!(e.field, "counts");
        let e = parse::<TactileSampleJson>(br#"{"seq":1,"timestamp_ns":2,"counts":[],"extra":1}"#)
            .unwrap_err();
        assert!(e.field == "extra" || e.field == "counts", "{e:?}");
        let e =
            parse::<TactileSampleJson>(br#"{"seq":"x","timestamp_ns":2,"counts":[]}"#).unwrap_err();
        assert_eq!(e.field, "seq");
        let mut counts = vec!["1"; 19];
        counts[3] = "-1";
        let text = format!(
            r#"{{"seq":1,"timestamp_ns":2,"counts":[{}]}}"#,
            counts.join(",")
        );
        let e = parse::<TactileSampleJson>(text.as_bytes()).unwrap_err();
        assert_eq!(e.field, "counts[3]");
        let valid = format!(
            r#"{{"seq":1,"timestamp_ns":2,"counts":[{}]}}"#,
            ["1"; 19].join(",")
        );
        assert!(parse::<TactileSampleJson>(valid.as_bytes()).is_ok());
        let e = parse::<TactileSampleJson>(format!("{valid} x").as_bytes()).unwrap_err();
        assert_eq!(e.field, ".", "{e:?}");
        assert!(e.reason.contains("trailing"), "{e:?}");
    }
}
