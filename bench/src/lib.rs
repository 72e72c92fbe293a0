//! `tactile-bench`: the system's latency, jitter, footprint and offline costs, measured so that
//! another engineer can rerun them and trust them (issue 7; results in `docs/BENCHMARKS.md`).
//!
//! Every latency is reported beside its floor: the same round trip through the same iceoryx2
//! services, with the same message sizes and the same wake-up, answered by a bare echo that does
//! no servo work ([`echo`]). Figures are percentiles from HDR histograms, and every measurement
//! is repeated (`--runs`, default 3): each run's figures and their median are reported.
//!
//! - [`step`]: `core`'s servo step, each step timed (item 1);
//! - [`latency`]: sample to command across processes, `tactiled` against the floor, and the
//!   daemon's RSS and CPU use over that run (items 2 and 4);
//! - [`jitter`]: the simulator's clock and the daemon's wake-up, idle and loaded, with and
//!   without SCHED_FIFO (item 3);
//! - [`footprint`]: allocations per cycle of the real-time loop (item 4);
//! - [`offline`]: trainer, geodesics, demonstrations (item 5);
//! - [`peers`]: our training step against the same step in JAX (issue 18);
//! - `recorder` (in [`latency`]): the same latency with `tactiled`'s flight recorder off and on
//!   (issue 9);
//! - [`ros2`]: sample to twist through `tactile-ros2` beside the iceoryx2 path (issue 35);
//! - [`soak`]: the closed loop in real time for an hour, with the recording checked (issue 8);
//! - [`cli`]: the command line; `main` only calls [`cli::run`].
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

pub mod alloc;
pub mod cli;
pub mod driver;
pub mod echo;
pub mod footprint;
pub mod jitter;
pub mod latency;
pub mod offline;
pub mod peers;
pub mod procfs;
pub mod report;
pub mod ros2;
pub mod script;
pub mod soak;
pub mod stats;
pub mod step;
