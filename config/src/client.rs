//! `tactilectl`'s configuration.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::{Check, Config, IpcSection};

/// `tactilectl`'s configuration file.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ClientConfig {
    /// Services.
    pub ipc: IpcSection,
    /// How long to wait for the daemon's answer (ms).
    #[schemars(range(min = 1, max = 600_000), extend("unit" = "ms"))]
    pub timeout_ms: u32,
}

impl Default for ClientConfig {
    fn default() -> Self {
        Self {
            ipc: IpcSection::default(),
            timeout_ms: 2000,
        }
    }
}

impl Config for ClientConfig {
    const PROCESS: &'static str = "client";

    fn check(&self, c: &mut Check) {
        self.ipc.check(c);
    }
}
