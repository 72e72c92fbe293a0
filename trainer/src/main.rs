//! `tactile-train`: see [`tactile_trainer::cli`].
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

use std::process::ExitCode;

// candle allocates a fresh buffer for every tensor of every step (thousands per iteration);
// under glibc's malloc that was a quarter of a training step (perf), and the two threads of a
// step contended on its arenas. mimalloc's thread-local free lists take most of that away.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    // candle sizes its thread pool from RAYON_NUM_THREADS; on these small matrices extra
    // threads cost more than they give (DESIGN.md, pitfalls), so one thread unless the user
    // asks for more.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: the first statement of `main`, before any other thread exists.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    match tactile_trainer::cli::run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("tactile-train: {e:#}");
            ExitCode::FAILURE
        }
    }
}
