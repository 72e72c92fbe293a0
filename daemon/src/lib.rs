//! `tactiled`: the real-time tactile servo daemon.
//!
//! Two threads. The **real-time thread** ([`rt`]) is woken by each tactile sample and runs
//! `core`'s servo step (DESIGN.md §3 steps 1-8) with no allocation, lock or log call; where the
//! system allows it runs with SCHED_FIFO, pinned, with memory locked. The **control thread**
//! ([`control`]) serves the control service and model updates, keeps the statistics, logs,
//! reloads the configuration on SIGHUP and pings the systemd watchdog. They talk through
//! wait-free rings ([`shared`]). `daemon/README.md` is the operator's guide.
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

// The wire's electrode count (ipc) and the model's input width (core) live in two leaf crates
// that may not depend on each other (ARCHITECTURE.md, rule 1); the process joining them checks
// they agree.
const _: () = assert!(tactile_core::N_ELECTRODES == tactile_ipc::N_ELECTRODES);

pub mod cli;
pub mod control;
pub mod machine;
pub mod recorder;
pub mod replay;
pub mod rt;
pub mod shared;
pub mod system;
