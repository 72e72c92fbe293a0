//! What passes between the real-time thread and the control thread: commands one way, a report
//! per cycle the other, and models returned for freeing. All through wait-free single-producer
//! single-consumer rings (`rtrb`): neither side ever blocks on the other, and the real-time side
//! never allocates or frees (a replaced model goes back to the control thread to be dropped).

use tactile_core::Latent;
use tactile_core::model::Model;
use tactile_core::servo::ServoParams;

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

pub use tactile_core::report::CycleReport;
