//! The learning half of the paper: recordings to a trained model.
//!
//! This crate is built in parts (the trainer issue); so far: [`record`] (live streams to a
//! recording), [`preprocess`] (offsets, filtering, segmentation, training tuples, the split) and
//! [`geodesic`] (approximate skin geodesics on the estimated contact points). Training with
//! candle, evaluation, reports and publishing follow.

pub mod cli;
pub mod geodesic;
pub mod preprocess;
pub mod record;
