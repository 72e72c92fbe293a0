//! `tactilectl`, the command-line client of the tactile servo daemon `tactiled`.
//!
//! It talks to the daemon over the two services of the wire contract ([`tactile_ipc`]): the
//! control service ([`tactile_ipc::ServiceNames::control`], one
//! [`ControlRequest`](tactile_ipc::ControlRequest) answered by one
//! [`ControlResponse`](tactile_ipc::ControlResponse)) and the status stream
//! ([`tactile_ipc::ServiceNames::servo_status`], [`ServoStatus`](tactile_ipc::ServoStatus)).
//!
//! The pieces are separate so they can be tested without a daemon:
//! - [`client`]: [`Client`] sends one request and waits for its answer; [`StatusReader`] reads
//!   the status stream; [`ClientError`] says what went wrong and which exit code that is;
//! - [`format`](mod@format): pure functions that turn a response or a status into text or JSON;
//! - [`target`]: parsing and checking a target reading file;
//! - [`summary`]: `record summary`, what a flight recording holds;
//! - [`top`]: `top`, the terminal dashboard;
//! - [`foxglove`]: `serve-foxglove`, the live bridge to Foxglove;
//! - [`cli`]: the command line; `main` only calls [`run`].
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

pub mod cli;
pub mod client;
pub mod format;
pub mod foxglove;
pub mod summary;
pub mod target;
pub mod top;

pub use cli::run;
pub use client::{Client, ClientError, StatusReader};
