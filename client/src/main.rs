//! `tactilectl`: see [`tactile_client::cli`].
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

use std::process::ExitCode;

fn main() -> ExitCode {
    match tactile_client::run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("tactilectl: {e:#}");
            ExitCode::FAILURE
        }
    }
}
