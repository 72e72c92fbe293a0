//! The flight recorder's topics: what `tactiled` saw and did, cycle by cycle, and the state a
//! replay starts from (a keyframe). The daemon writes them; its replay and `tactilectl record
//! summary` read them. Plain data: the servo's parameters, state and cycle report are
//! `tactile-core`'s own types, recorded through their serde forms.
//!
//! Every flight record carries `n`, a number counting all of a run's flight records together: a
//! gap in `n` is records the recorder dropped (its writer fell behind), which a replay cannot
//! cross except at the next keyframe.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use tactile_core::report::CycleReport;
use tactile_core::serde_num as nn;
use tactile_core::servo::{ServoParams, ServoSnapshot};
use tactile_core::watch::SensorWatch;
use tactile_ipc::{N_ELECTRODES, RobotState, TactileSample};

/// One turn of the loop that answered: a sample served, or a deadline miss. Topic
/// `/flight/cycle`; log time `time_ns`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FlightCycle {
    /// Flight record number.
    pub n: u64,
    /// The loop's cycle count after this one (1 for the first).
    pub cycle: u64,
    /// When the loop took the sample, or declared the miss (ns, `CLOCK_MONOTONIC`).
    pub time_ns: u64,
    /// The sample served; absent for a deadline miss.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "sample_json")]
    #[schemars(with = "crate::mirror::TactileSampleJson")]
    pub sample: Option<TactileSample>,
    /// The newest robot state at the sample's arrival, the one the cycle used; absent before
    /// the first and for a miss.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "robot_json")]
    #[schemars(with = "crate::mirror::RobotStateJson")]
    pub robot: Option<RobotState>,
    /// Sequence number of the twist command published.
    pub twist_seq: u64,
    /// The twist commanded (base frame, m/s and rad/s).
    #[serde(with = "nn")]
    #[schemars(with = "[f64; 6]")]
    pub twist: [f64; 6],
    /// State after the cycle (`tactile_ipc::ServoStateCode`).
    pub state: u32,
    /// Why (`tactile_ipc::ServoReason`).
    pub reason: u32,
    /// Latent state (the last one computed).
    #[serde(with = "nn")]
    #[schemars(with = "[f64; 3]")]
    pub latent: [f64; 3],
    /// Contact pressure (counts).
    #[serde(with = "nn")]
    #[schemars(with = "f64")]
    pub pressure: f64,
    /// Latent distance to the target, when a step ran with one.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "nn")]
    #[schemars(with = "f64")]
    pub latent_error: Option<f64>,
    /// Whether the servo step ran.
    pub stepped: bool,
    /// Time the servo step took (ns; 0 without a step). Not reproduced by a replay.
    pub compute_ns: u64,
    /// Sample time stamp to command publication (ns; 0 when the stamps are not on this
    /// machine's clock). Not reproduced by a replay.
    pub latency_ns: u64,
}

/// What an event is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FlightEventKind {
    /// A target was set (`target`).
    SetTarget,
    /// The target was cleared.
    ClearTarget,
    /// Servoing enabled.
    Enable,
    /// Servoing disabled.
    Disable,
    /// A calibration over `samples` samples started.
    Calibrate,
    /// A model was swapped in (`model_hash`; the model is the attachment of that name).
    SwapModel,
    /// New servo parameters (`params`).
    Params,
    /// The recorder dropped `count` records before this one (its writer fell behind).
    Dropped,
}

/// A control event the loop applied, or one of the recorder's own. Topic `/flight/event`; log
/// time `time_ns`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FlightEvent {
    /// Flight record number (a `dropped` event has the number of the record after the gap).
    pub n: u64,
    /// When the loop applied it (ns, `CLOCK_MONOTONIC`).
    pub time_ns: u64,
    /// What happened.
    pub event: FlightEventKind,
    /// `set_target`: the latent target.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "nn")]
    #[schemars(with = "[f64; 3]")]
    pub target: Option<[f64; 3]>,
    /// `calibrate`: samples averaged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples: Option<u32>,
    /// `swap_model`: the model's content hash.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "hash_json")]
    #[schemars(with = "crate::mirror::Hash32")]
    pub model_hash: Option<[u8; 32]>,
    /// `params`: the new parameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub params: Option<ServoParams>,
    /// `dropped`: records lost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub count: Option<u64>,
}

impl FlightEvent {
    /// An event of `kind` with no payload.
    pub fn new(n: u64, time_ns: u64, event: FlightEventKind) -> Self {
        Self {
            n,
            time_ns,
            event,
            target: None,
            samples: None,
            model_hash: None,
            params: None,
            count: None,
        }
    }
}

/// A calibration under way.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FlightCalibration {
    /// Sum of the raw readings so far.
    #[serde(with = "nn")]
    #[schemars(with = "[f64; N_ELECTRODES]")]
    pub sum: [f64; N_ELECTRODES],
    /// Readings summed.
    pub count: u32,
    /// Samples still to take.
    pub left: u32,
}

/// Everything the loop carries between cycles except the model itself: a replay starts here.
/// Topic `/flight/keyframe`; log time `time_ns`. The recorder writes one when it starts, every
/// `recorder.keyframe_every` cycles, and first in every file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FlightKeyframe {
    /// Flight record number.
    pub n: u64,
    /// When it was taken (ns, `CLOCK_MONOTONIC`), before the loop's next turn.
    pub time_ns: u64,
    /// The servo step's state.
    pub servo: ServoSnapshot,
    /// The servo's parameters.
    pub params: ServoParams,
    /// Content hash of the model in use (the attachment of that name); absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "hash_json")]
    #[schemars(with = "crate::mirror::Hash32")]
    pub model_hash: Option<[u8; 32]>,
    /// The target.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "nn")]
    #[schemars(with = "[f64; 3]")]
    pub target: Option<[f64; 3]>,
    /// Servoing enabled.
    pub enabled: bool,
    /// A calibration under way.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<FlightCalibration>,
    /// Last sample's sequence number; absent before the first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_seq: Option<u64>,
    /// Last served sample's time stamp.
    pub last_sample_ts: u64,
    /// Last twist commanded.
    #[serde(with = "nn")]
    #[schemars(with = "[f64; 6]")]
    pub last_twist: [f64; 6],
    /// The counters and last outputs.
    pub report: CycleReport,
    /// The sensor watch (failed electrodes, the re-tare under way); absent in recordings of
    /// versions before it: a fresh watch.
    #[serde(default)]
    pub watch: SensorWatch,
}

/// The attachment name of the model with content hash `hash`: `model-<64 hex digits>.safetensors`.
pub fn model_attachment_name(hash: &[u8; 32]) -> String {
    format!("model-{}.safetensors", hex::encode(hash))
}

mod sample_json {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use tactile_ipc::TactileSample;

    use crate::mirror::TactileSampleJson;

    pub fn serialize<S: Serializer>(v: &Option<TactileSample>, s: S) -> Result<S::Ok, S::Error> {
        v.as_ref().map(TactileSampleJson::from).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<TactileSample>, D::Error> {
        Ok(Option::<TactileSampleJson>::deserialize(d)?.map(Into::into))
    }
}

mod robot_json {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use tactile_ipc::RobotState;

    use crate::mirror::RobotStateJson;

    pub fn serialize<S: Serializer>(v: &Option<RobotState>, s: S) -> Result<S::Ok, S::Error> {
        v.as_ref().map(RobotStateJson::from).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<RobotState>, D::Error> {
        Ok(Option::<RobotStateJson>::deserialize(d)?.map(Into::into))
    }
}

mod hash_json {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use crate::mirror::Hash32;

    pub fn serialize<S: Serializer>(v: &Option<[u8; 32]>, s: S) -> Result<S::Ok, S::Error> {
        v.map(Hash32).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<[u8; 32]>, D::Error> {
        Ok(Option::<Hash32>::deserialize(d)?.map(|h| h.0))
    }
}
