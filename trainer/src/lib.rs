//! The learning half of the paper: recordings to a trained model.
//!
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
//!   loop;
//! - [`report`] and [`compare`]: the variants the paper compares, figures and claims;
//! - [`publish`]: a model file to a running daemon;
//! - [`files`]: output files that are never half written.
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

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
