//! `tactile-sim`: see [`tactile_hil_sim::cli`].

use std::process::ExitCode;

fn main() -> ExitCode {
    match tactile_hil_sim::cli::run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("tactile-sim: {e:#}");
            ExitCode::FAILURE
        }
    }
}
