//! `tactiled`: see [`tactile_daemon::cli`].
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

use std::process::ExitCode;

fn main() -> ExitCode {
    match tactile_daemon::cli::run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("tactiled: {e:#}");
            ExitCode::FAILURE
        }
    }
}
