//! `tactile-train publish`: send a model file to a running daemon (being written).

use std::path::Path;
use std::process::ExitCode;

use tactile_config::TrainerConfig;

/// Publish `model` to the daemon of `cfg.ipc.prefix` and wait up to `timeout_s` for its verdict.
pub fn run(cfg: &TrainerConfig, model: &Path, timeout_s: f64) -> anyhow::Result<ExitCode> {
    let _ = (cfg, timeout_s);
    anyhow::bail!("{}: publishing is not built yet", model.display())
}
