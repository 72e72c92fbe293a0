//! The hardware-in-the-loop simulator: a BioTac (or another skin) on a Barrett WAM touching a
//! drawer handle, the scripted demonstrator, and the services a real driver would offer.
//!
//! The modules follow the physical chain: [`skin`] (geometry), [`contact`] (skin against the
//! handle), [`sensor`] (pressure to electrode counts), [`arm`] (kinematics and twist tracking);
//! [`world`] puts them together on one clock, [`demo`] moves the arm as a demonstrator would, and
//! [`serve`] offers it all over iceoryx2. `hil_sim/README.md` gives the model and its constants.
//! [`eval`] evaluates a servo against the ground truth (reaching and holding, with figures);
//! [`oracle`] is the geometry-aware servo that reads it (the evaluation's upper bound).
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

pub mod arm;
pub mod cli;
pub mod contact;
pub mod demo;
pub mod eval;
pub mod oracle;
pub mod sensor;
pub mod sensor_files;
pub mod serve;
pub mod skin;
pub mod supervise;
pub mod world;
