//! The pure core of learned tactile servoing (Sutanto et al., "Learning Latent Space Dynamics for
//! Tactile Servoing").
//!
//! Everything in this crate is math over fixed-size [`nalgebra`] types: no I/O, no clocks, no
//! threads, no inter-process communication. The daemon, the simulator and the trainer wrap it.
//!
//! - [`filter`]: the 1 Hz Butterworth low-pass, causal for the live loop and zero-phase offline;
//! - [`network`]: inference of the encoder, decoder and the two latent dynamics networks;
//! - [`dynamics`]: the latent dynamics (NL, LL, linearised) and the closed-form actions of the
//!   paper (LL, NG, NJ) with their one dispatch;
//! - [`frames`]: end-effector twist to base twist and back;
//! - [`servo`]: the per-cycle step of the daemon, one pure function over an explicit state;
//! - [`model`]: the model file (safetensors) with every network and its metadata;
//! - [`place`]: places on the skin and the latent states felt there (targets by place);
//! - [`report`]: what the daemon's loop reports after each cycle;
//! - [`serde_num`]: numbers in JSON, `null` for one that is not finite;
//! - [`stats`]: the median;
//! - [`testing`]: seeded random weights and models, and the counting allocator of the
//!   no-allocation proofs.
//!
//! Shapes follow the paper: 19 electrodes, a 3-D latent state `z` (x, y: skin map; z: pressure)
//! and a 6-D action `a` (linear then angular velocity of the end effector in its own frame).
//!
//! ```
//! use nalgebra::Matrix3;
//! use tactile_core::dynamics::DynamicsKind;
//! use tactile_core::testing::random_model;
//! use tactile_core::servo::{CycleInput, ServoMode, ServoParams, ServoState, step};
//! use tactile_core::{Latent, Reading};
//!
//! // A model normally comes from a file: `Model::from_safetensors(&std::fs::read(path)?)?`.
//! let model = random_model(1, DynamicsKind::NonLinear);
//! let params = ServoParams::default();
//! let mut state = ServoState::new(Reading::from_element(2500.0)); // offsets (counts)
//! let out = step(&model, &params, &mut state, &CycleInput {
//!     raw: Reading::from_element(2300.0), // one sample (counts): pressed 200 counts
//!     r_e: Matrix3::identity(),           // from the latest robot state
//!     target: Some(Latent::new(2.0, -1.0, 0.5)),
//!     enabled: true,
//! });
//! assert_eq!(out.mode, ServoMode::Servoing);
//! assert!(out.twist_base.fixed_rows::<3>(0).norm() <= params.tuning.max_linear_speed);
//! ```
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

pub mod dynamics;
pub mod filter;
pub mod frames;
pub mod model;
pub mod network;
pub mod place;
pub mod report;
pub mod serde_num;
pub mod servo;
pub mod stats;
pub mod testing;
pub mod watch;

use nalgebra::{SVector, Vector3, Vector6};

/// Number of sensing electrodes of a (classic) BioTac, and the length of a tactile reading.
pub const N_ELECTRODES: usize = 19;
/// Dimension of the latent state `z`.
pub const LATENT_DIM: usize = 3;
/// Dimension of an action: the end-effector twist `[v; w]`.
pub const ACTION_DIM: usize = 6;

/// A tactile reading, one value per electrode (raw counts, tared or filtered, as the name says).
pub type Reading = SVector<f64, N_ELECTRODES>;
/// A latent state `z = f_enc(s)`.
pub type Latent = Vector3<f64>;
/// An action: twist `[v_x, v_y, v_z, w_x, w_y, w_z]` (m/s, rad/s).
pub type Action = Vector6<f64>;

/// Contact pressure of a tared reading, `p = -mean(s)` (the paper, section IV-A).
///
/// Electrode impedance rises when the conductive fluid thins under contact, so a pressed
/// electrode reads below its offset and `p` is positive in contact.
pub fn pressure(tared: &Reading) -> f64 {
    -tared.sum() / N_ELECTRODES as f64
}
