//! The learning half of the paper: recordings to a trained model.
//!
//! This crate is built in parts (the trainer issue); so far: [`geodesic`] (approximate skin
//! geodesics on the estimated contact points) and [`preprocess`] (offsets, filtering,
//! segmentation, training tuples, the split).

pub mod geodesic;
pub mod preprocess;
