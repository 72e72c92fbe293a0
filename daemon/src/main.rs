//! `tactiled`: see [`tactile_daemon::cli`].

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
