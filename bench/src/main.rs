//! `tactile-bench`: see [`tactile_bench::cli`].
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

use std::process::ExitCode;

// Counts the allocations of threads that ask for it (the footprint benchmark's real-time loop);
// every other thread pays one thread-local read per allocation.
#[global_allocator]
static GLOBAL: tactile_core::testing::CountingAlloc = tactile_core::testing::CountingAlloc;

fn main() -> ExitCode {
    match tactile_bench::cli::run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("tactile-bench: {e:#}");
            ExitCode::FAILURE
        }
    }
}
