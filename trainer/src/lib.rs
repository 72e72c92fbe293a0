//! The learning half of the paper: recordings to a trained model.
//!
//! This crate is built in parts (the trainer issue); so far: [`record`] (live streams to a
//! recording), [`preprocess`] (offsets, filtering, segmentation, training tuples, the split),
//! [`geodesic`] (approximate skin geodesics on the estimated contact points) and [`nets`] (the
//! paper's networks in candle, with BatchNorm folded into `core`'s layers at export). The
//! training loop, evaluation, reports and publishing follow.

pub mod cli;
pub mod compare;
pub mod contact;
pub mod eval;
pub mod files;
pub mod geodesic;
pub mod nets;
pub mod pipeline;
pub mod preprocess;
pub mod publish;
pub mod record;
pub mod report;
pub mod train;
