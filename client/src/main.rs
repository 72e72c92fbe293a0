//! `tactilectl`: see [`tactile_client::cli`].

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
