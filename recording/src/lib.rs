//! MCAP recordings of the tactile servo's streams: the one file format that the simulator
//! writes its demonstrations in, the trainer records live streams in and reads back, and the
//! daemon's flight recorder writes (the `/flight/*` topics, its models as attachments).
//!
//! # Why this format
//!
//! - **MCAP** is an open, self-describing container for timestamped messages: Foxglove opens it
//!   for plotting, Python's `mcap` package reads it, and `mcap` (the CLI) inspects, filters and
//!   recovers it. No peer needs this crate.
//! - **JSON messages with a JSON Schema per topic**: the message on `/robot/state` is the
//!   [`tactile_ipc::RobotState`] with its fields by name, so a notebook reads a recording with
//!   `json.loads` and no layout table. `f64` values are printed with the shortest representation
//!   that parses back to the same bits, so a recording loses no precision (checked by the tests).
//!   A number that is not finite (NaN, ±infinity) is `null`, read back as NaN.
//! - **zstd chunks of about 256 KiB**: the JSON compresses about 2.4x, and a file cut short
//!   (a killed process, a full disk) loses at most the chunk being written. [`Writer::flush`]
//!   ends a chunk early, so a flight recorder can bound what a crash loses.
//! - **Byte-for-byte deterministic**: the same writes give the same file, so a simulator run is
//!   reproducible down to its recording and a test can compare hashes. (This is why the
//!   container is written by this crate: the `mcap` crate's writer orders its summary by
//!   `HashMap` iteration. The `mcap` crate reads this crate's files in the tests.)
//!
//! # Reading
//!
//! [`Recording::read`] returns every record in file order. A file that is truncated or has a
//! damaged chunk is not an error: the records before the damage come back with
//! [`Recording::damage`] saying at which byte and why the rest is unreadable. Topics this crate
//! does not know are skipped, so a later version can add topics without breaking old readers. A
//! message on a known topic that does not match the schema *is* an error, naming the topic, the
//! message and the field.
//!
//! ```
//! use tactile_recording::{Header, Record, Recording, Writer};
//! # fn sample() -> tactile_ipc::TactileSample {
//! #     tactile_ipc::TactileSample { seq: 0, timestamp_ns: 1, counts: [2500; 19], _reserved: 0 }
//! # }
//! # fn main() -> Result<(), tactile_recording::RecordingError> {
//! let path = std::env::temp_dir().join(format!("doc-{}.mcap", std::process::id()));
//! let path = path.as_path();
//! let header = Header { producer: "tactile-sim demos 0.1.0".into(), ..Header::default() };
//! let mut writer = Writer::create(path, &header)?;
//! writer.write(&Record::Tactile(sample()))?;
//! writer.finish()?;
//!
//! let recording = Recording::read(path)?;
//! assert!(recording.damage.is_none());
//! println!("{:?}", recording.counts());
//! # let _ = std::fs::remove_file(path);
//! # Ok(()) }
//! ```
//!
//! `README.md` beside this crate gives every topic's JSON fields with units, a Python example
//! and the Foxglove steps.
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

mod container;
mod error;
mod flight;
mod json;
mod mirror;
mod read;
mod write;

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use tactile_ipc::{GroundTruth, RobotState, ServoStatus, TactileSample, TwistCommand};

pub use error::RecordingError;
pub use flight::{
    FlightCalibration, FlightCycle, FlightEvent, FlightEventKind, FlightKeyframe,
    model_attachment_name,
};
pub use read::{Attachment, Damage, Recording};
pub use write::Writer;

/// The topic names, one per [`Record`] variant.
pub mod topics {
    /// [`crate::Record::Tactile`]: [`tactile_ipc::TactileSample`].
    pub const TACTILE_SAMPLE: &str = "/tactile/sample";
    /// [`crate::Record::Robot`]: [`tactile_ipc::RobotState`].
    pub const ROBOT_STATE: &str = "/robot/state";
    /// [`crate::Record::Twist`]: [`tactile_ipc::TwistCommand`].
    pub const ROBOT_TWIST: &str = "/robot/twist";
    /// [`crate::Record::Truth`]: [`tactile_ipc::GroundTruth`].
    pub const GROUND_TRUTH: &str = "/sim/ground_truth";
    /// [`crate::Record::Status`]: [`tactile_ipc::ServoStatus`].
    pub const SERVO_STATUS: &str = "/servo/status";
    /// [`crate::Record::Segment`]: [`crate::DemoSegment`].
    pub const DEMO_SEGMENT: &str = "/demo/segment";
    /// [`crate::Record::Cycle`]: [`crate::FlightCycle`].
    pub const FLIGHT_CYCLE: &str = "/flight/cycle";
    /// [`crate::Record::Event`]: [`crate::FlightEvent`].
    pub const FLIGHT_EVENT: &str = "/flight/event";
    /// [`crate::Record::Keyframe`]: [`crate::FlightKeyframe`].
    pub const FLIGHT_KEYFRAME: &str = "/flight/keyframe";
    /// [`tactile_ipc::ServoReadings`], the daemon's tared, filtered readings: a live topic
    /// only (`tactilectl serve-foxglove`), never in a file (the flight recorder's
    /// `/flight/cycle` has them), so not in [`ALL`].
    pub const SERVO_READINGS: &str = "/servo/readings";
    /// All of them, in channel-id order (channel 1 first).
    pub const ALL: [&str; 9] = [
        TACTILE_SAMPLE,
        ROBOT_STATE,
        ROBOT_TWIST,
        GROUND_TRUTH,
        SERVO_STATUS,
        DEMO_SEGMENT,
        FLIGHT_CYCLE,
        FLIGHT_EVENT,
        FLIGHT_KEYFRAME,
    ];
}

/// The schema of `topic` (one of [`topics::ALL`], or the live-only
/// [`topics::SERVO_READINGS`]) as the files carry it: its name (the ipc type it mirrors,
/// `tactile::TactileSample`) and its JSON Schema (encoding `jsonschema`, messages encoded
/// `json`). None for a topic this crate does not know. For a live peer that serves the same
/// channels, so that one Foxglove layout reads live and recorded data alike.
pub fn topic_schema(topic: &str) -> Option<(&'static str, &'static str)> {
    if topic == topics::SERVO_READINGS {
        return Some(json::readings_schema());
    }
    json::Kind::from_topic(topic).map(|k| (k.schema_name(), k.schema()))
}

/// The JSON form of `m` on the live-only topic [`topics::SERVO_READINGS`] (its schema:
/// [`topic_schema`]).
pub fn readings_json(m: &tactile_ipc::ServoReadings) -> Vec<u8> {
    json::readings_json(m)
}

/// The format this crate writes, stored under the key `format` of the `tactile` metadata record.
/// It changes only when an old reader could not read the new files (a changed field); adding a
/// topic does not change it, since readers skip unknown topics. Version 2 leaves out a number
/// that is not finite where version 1 wrote `null` (an old reader refuses an absent array).
pub const FORMAT: &str = "tactile-recording/2";

/// The formats this crate reads: its own and every earlier one.
pub const FORMATS_READ: [&str; 2] = ["tactile-recording/1", FORMAT];

/// One message on one topic.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    /// A tactile sample, topic `/tactile/sample`.
    Tactile(TactileSample),
    /// A robot state, topic `/robot/state`.
    Robot(RobotState),
    /// A twist command, topic `/robot/twist`.
    Twist(TwistCommand),
    /// The simulator's ground truth, topic `/sim/ground_truth`.
    Truth(GroundTruth),
    /// The daemon's status, topic `/servo/status`.
    Status(ServoStatus),
    /// The end of one demonstration, topic `/demo/segment`.
    Segment(DemoSegment),
    /// One cycle of the daemon's loop, topic `/flight/cycle`.
    Cycle(Box<FlightCycle>),
    /// A control event of the daemon's loop, topic `/flight/event`.
    Event(FlightEvent),
    /// The daemon loop's state, topic `/flight/keyframe`.
    Keyframe(Box<FlightKeyframe>),
}

impl Record {
    /// The record's topic (one of [`topics::ALL`]).
    pub fn topic(&self) -> &'static str {
        self.kind().topic()
    }

    /// The record's MCAP log time (and publish time): its `timestamp_ns`, for a
    /// [`DemoSegment`] its `end_ns`, for a flight record its `time_ns`.
    pub fn log_time_ns(&self) -> u64 {
        match self {
            Record::Tactile(m) => m.timestamp_ns,
            Record::Robot(m) => m.timestamp_ns,
            Record::Twist(m) => m.timestamp_ns,
            Record::Truth(m) => m.timestamp_ns,
            Record::Status(m) => m.timestamp_ns,
            Record::Segment(m) => m.end_ns,
            Record::Cycle(m) => m.time_ns,
            Record::Event(m) => m.time_ns,
            Record::Keyframe(m) => m.time_ns,
        }
    }

    /// The MCAP message's sequence field: the low 32 bits of the message's `seq`, for a
    /// [`DemoSegment`] its `demo` index, for a flight record its number `n`. (The full value is
    /// in the JSON.)
    fn sequence(&self) -> u32 {
        let seq = match self {
            Record::Tactile(m) => m.seq,
            Record::Robot(m) => m.seq,
            Record::Twist(m) => m.seq,
            Record::Truth(m) => m.seq,
            Record::Status(m) => m.seq,
            Record::Segment(m) => u64::from(m.demo),
            Record::Cycle(m) => m.n,
            Record::Event(m) => m.n,
            Record::Keyframe(m) => m.n,
        };
        // Truncation intended: MCAP's sequence is 32 bits.
        seq as u32
    }

    /// The record's message as the files carry it: JSON with the topic's fields by name (see
    /// [`topic_schema`]), for a live peer that serves the same topics (the Foxglove bridge).
    pub fn to_json(&self) -> Vec<u8> {
        let mut out = Vec::new();
        // Writing into a Vec fails only on a serializer error, and these types have none.
        let _ = json::encode(self, &mut out);
        out
    }

    fn kind(&self) -> json::Kind {
        match self {
            Record::Tactile(_) => json::Kind::Tactile,
            Record::Robot(_) => json::Kind::Robot,
            Record::Twist(_) => json::Kind::Twist,
            Record::Truth(_) => json::Kind::Truth,
            Record::Status(_) => json::Kind::Status,
            Record::Segment(_) => json::Kind::Segment,
            Record::Cycle(_) => json::Kind::Cycle,
            Record::Event(_) => json::Kind::Event,
            Record::Keyframe(_) => json::Kind::Keyframe,
        }
    }
}

/// Kind of motion a demonstration teaches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Motion {
    /// A rotation demonstration (JSON `"rotation"`).
    Rotation,
    /// A translation demonstration (JSON `"translation"`).
    Translation,
}

/// One demonstration of the scripted demonstrator, written when it ends (its log time is
/// `end_ns`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DemoSegment {
    /// 0-based index of the demonstration over the whole set.
    pub demo: u32,
    /// Kind of motion.
    pub motion: Motion,
    /// Sub-part of the motion (0-based).
    pub sub_part: u32,
    /// Repetition of that sub-part (0-based).
    pub repetition: u32,
    /// Simulated time the demonstration starts, when the approach begins (ns).
    pub start_ns: u64,
    /// Simulated time it ends, after release (ns); also the record's log time.
    pub end_ns: u64,
    /// Tactile samples in contact during the demonstration.
    pub contact_samples: u64,
}

/// What a recording is and how it was made, stored as the MCAP metadata record named `tactile`
/// (keys `producer`, `seed` when set, `config_toml`, `format`, and the `extra` keys as they are).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    /// Who wrote the file, with version, e.g. `tactile-sim demos 0.1.0`.
    pub producer: String,
    /// The random seed of the run, when there is one (stored in decimal).
    pub seed: Option<u64>,
    /// The producer's effective configuration, as TOML.
    pub config_toml: String,
    /// Anything else worth keeping; keys must not be `producer`, `seed`, `config_toml` or
    /// `format`.
    pub extra: BTreeMap<String, String>,
}

/// Metadata keys the header stores itself.
pub(crate) const RESERVED_KEYS: [&str; 4] = ["producer", "seed", "config_toml", "format"];

/// Name of the metadata record that holds the [`Header`].
pub(crate) const METADATA_NAME: &str = "tactile";
