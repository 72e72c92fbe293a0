//! The learning half of the paper: recordings to a trained model.
//!
//! - [`cli`]: the `tactile-train` command line;
//! - [`adapt`]: rounds of live data fine-tuning the model in force, published when better;
//! - [`record`]: live streams to a recording;
//! - [`preprocess`]: offsets, filtering, segmentation, training tuples, the split;
//! - [`contact`]: contact points estimated from electrode values and the recorded sensor
//!   geometry;
//! - [`geodesic`]: approximate skin geodesics on the estimated contact points;
//! - [`nets`]: the paper's networks in candle, BatchNorm folded into `core`'s layers at export;
//! - [`fused`]: the training step written out by hand (the default; candle's is the reference);
//! - [`train`]: the training loop (losses, two RMSProp optimizers, checkpoints, export);
//! - [`pipeline`]: recording file to model file;
//! - [`eval`]: the paper's evaluation of a model;
//! - [`validation`]: the servo agreement on held-out demonstrations, which predicts the closed
//!   loop; [`path_servo`]: its closed loop along the demonstrations;
//! - [`place_map`]: latent states to places on the skin, stored in the model;
//! - [`servo_settings`]: the servo's per-sensor settings derived from the demonstrations;
//! - [`replay_figure`]: a flight recording replayed under another model, as a figure;
//! - [`report`] and [`compare`]: the variants the paper compares, figures and claims;
//! - [`publish`]: a model file to a running daemon;
//! - [`files`]: output files that are never half written.
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

pub mod adapt;
pub mod cli;
pub mod compare;
pub mod contact;
pub mod eval;
pub mod files;
pub mod fused;
pub mod geodesic;
pub mod nets;
pub mod path_servo;
pub mod pipeline;
pub mod place_map;
pub mod preprocess;
pub mod publish;
pub mod record;
pub mod replay_figure;
pub mod report;
pub mod servo_settings;
pub mod train;
pub mod validation;
