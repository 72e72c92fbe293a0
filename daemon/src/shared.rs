//! What passes between the real-time thread and the control thread: commands one way, a report
//! per cycle the other, and models returned for freeing. All through wait-free single-producer
//! single-consumer rings (`rtrb`): neither side ever blocks on the other, and the real-time side
//! never allocates or frees (a replaced model goes back to the control thread to be dropped).

use tactile_core::model::Model;
use tactile_core::servo::ServoParams;
use tactile_core::{Latent, N_ELECTRODES};

/// Capacity of the command ring.
pub const COMMANDS: usize = 64;
/// Capacity of the report ring (about 2.5 s at 100 Hz).
pub const REPORTS: usize = 256;

/// A command for the real-time thread.
#[derive(Debug)]
pub enum Cmd {
    /// Servo toward this latent target.
    SetTarget(Latent),
    /// Forget the target.
    ClearTarget,
    /// Enable (true) or disable (false) servoing.
    Enable(bool),
    /// Re-estimate the offsets over this many off-contact samples.
    Calibrate(u32),
    /// Use this model (with its content hash) from the next cycle on.
    SwapModel(Box<Model>, [u8; 32]),
    /// New servo limits (after a configuration reload).
    Params(ServoParams),
}

pub use tactile_ipc::ServoReason as Reason;

/// One cycle, as the real-time thread reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleReport {
    /// Cycles run so far (this one included).
    pub cycles: u64,
    /// The sample of this cycle (or the last one, for a deadline miss).
    pub sample_seq: u64,
    /// [`tactile_ipc::ServoStateCode`].
    pub state: u32,
    /// [`Reason`].
    pub reason: u32,
    /// Latent state.
    pub latent: [f64; 3],
    /// Pressure (counts).
    pub pressure: f64,
    /// Whether the pressure is at or above the model's contact threshold.
    pub in_contact: bool,
    /// The tared, filtered reading of this cycle (what a captured target encodes).
    pub filtered: [f64; N_ELECTRODES],
    /// Compute time of the servo step (ns).
    pub compute_ns: u64,
    /// Sample time stamp to command publication (ns); 0 when the time stamps are not on this
    /// machine's monotonic clock (lockstep simulation).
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
    /// Reports the ring had no room for so far.
    pub dropped_reports: u64,
    /// Servoing enabled.
    pub enabled: bool,
    /// A target is set.
    pub has_target: bool,
}
