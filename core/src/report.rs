//! What the daemon's loop reports after each cycle: its counters and last outputs. Defined once:
//! the loop fills it, the control thread publishes it as `tactile_ipc::ServoStatus`, and the
//! flight recorder writes it in every keyframe (`report`, its JSON Schema generated from this
//! type). Plain data; the loop's state machine lives in the daemon.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::N_ELECTRODES;

/// One cycle, as the real-time loop reports it. The three fields a replay does not reproduce
/// (timings and the report ring's own drops) are not recorded, and read back as 0.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CycleReport {
    /// Cycles run so far (this one included).
    pub cycles: u64,
    /// The sample of this cycle (or the last one, for a deadline miss).
    pub sample_seq: u64,
    /// The state after the cycle (`tactile_ipc::ServoStateCode`).
    pub state: u32,
    /// Why (`tactile_ipc::ServoReason`).
    pub reason: u32,
    /// Latent state.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "[f64; 3]")]
    pub latent: [f64; 3],
    /// Pressure (counts).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    pub pressure: f64,
    /// Whether the pressure is at or above the model's contact threshold.
    pub in_contact: bool,
    /// The tared, filtered reading of this cycle (what a captured target encodes).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "[f64; N_ELECTRODES]")]
    pub filtered: [f64; N_ELECTRODES],
    /// Compute time of the servo step (ns). Not recorded.
    #[serde(skip)]
    pub compute_ns: u64,
    /// Sample time stamp to command publication (ns); 0 when the time stamps are not on this
    /// machine's monotonic clock (lockstep simulation). Not recorded.
    #[serde(skip)]
    pub latency_ns: u64,
    /// Deadline misses so far.
    pub misses: u64,
    /// Samples refused so far.
    pub rejected: u64,
    /// Sequence gaps (lost samples) so far.
    pub gaps: u64,
    /// State changes so far.
    pub state_changes: u64,
    /// Calibrations completed so far.
    pub calibrations: u64,
    /// Models swapped in so far.
    pub swaps: u64,
    /// Reports the report ring had no room for so far. Not recorded.
    #[serde(skip)]
    pub dropped_reports: u64,
    /// Servoing enabled.
    pub enabled: bool,
    /// A target is set.
    pub has_target: bool,
    /// Automatic re-tares off contact so far (`tactile_core::watch`).
    #[serde(default)]
    pub retares: u64,
    /// The failed electrodes, bit `i` for electrode `i + 1`.
    #[serde(default)]
    pub failed_electrodes: u32,
    /// How the lowest-numbered one failed (`tactile_core::watch::ElectrodeFault` code).
    #[serde(default)]
    pub electrode_fault: u8,
}
