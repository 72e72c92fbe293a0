//! `tactile-train`: see [`tactile_trainer::cli`].

use std::process::ExitCode;

fn main() -> ExitCode {
    match tactile_trainer::cli::run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("tactile-train: {e:#}");
            ExitCode::FAILURE
        }
    }
}
