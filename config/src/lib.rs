//! Typed TOML configuration for every process of the tactile servo: `tactiled` ([`DaemonConfig`]),
//! `tactile-sim` ([`SimConfig`]), `tactile-train` ([`TrainerConfig`]) and `tactilectl`
//! ([`ClientConfig`]).
//!
//! Every section has serde defaults (an empty file is a valid configuration), refuses unknown
//! keys, and is validated after parsing. Every error names the file, line and column, the key,
//! and what is allowed:
//!
//! ```text
//! config/daemon.toml:12:20: servo.max_linear_speed = 5: out of range; allowed 0 < value <= 1 (m/s)
//! ```
//!
//! # Where a process finds its file
//!
//! [`locate`] gives the search order: the path given on the command line (`--config`), else the
//! path in the environment variable `TACTILE_<PROCESS>_CONFIG` (for example
//! `TACTILE_DAEMON_CONFIG`), else `/etc/tactile/<process>.toml` if it exists, else the built-in
//! defaults. [`to_toml`] prints the effective configuration (each binary has a command for it).
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

mod client;
pub mod condition;
mod daemon;
mod error;
mod ros2;
mod sim;
mod trainer;
mod validate;

use std::path::{Path, PathBuf};

use schemars::JsonSchema;
use serde::Serialize;
use serde::de::DeserializeOwned;

pub use client::ClientConfig;
pub use daemon::{
    DaemonConfig, DeadlineClock, LogLevel, LoggingSection, ModelSection, RealtimeSection,
    RecorderMode, RecorderSection, ServoSection, SettingSource, StatusSection, WaitMode,
};
pub use error::{ConfigError, ErrorKind};
pub use ros2::{
    PoseSource, Reliability, Ros2Config, RosDiagnosticsSection, RosJointsSection, RosNodeSection,
    RosPoseSection, RosQosSection, RosServicesSection, RosTactileSection, RosTwistSection,
    ServiceMappingSetting, TactileMessage,
};
pub use sim::{
    ArmSection, ElectrodeFailure, HandleSection, SimConfig, SimMode, SimSection, SkinGeometry,
    SkinSection,
};
pub use trainer::{
    Backend, DataSection, FilterMode, GeodesicSection, LossWeights, Precision, TrainerConfig,
    TrainingSection,
};
pub use validate::{Check, Violation, ranges};

/// The shared `[ipc]` section: where the services live.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct IpcSection {
    /// Prefix of every service name, so several systems (or parallel tests) share a machine.
    pub prefix: String,
}

impl Default for IpcSection {
    fn default() -> Self {
        Self {
            prefix: "tactile".into(),
        }
    }
}

impl IpcSection {
    fn check(&self, c: &mut Check) {
        // The same rule as `tactile_ipc::ServiceNames::new` (config does not depend on ipc, by
        // the workspace's dependency rule); that constructor checks again at start-up.
        let p = &self.prefix;
        let ok = !p.is_empty()
            && p.len() <= 64
            && p.chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/'))
            && !p.starts_with('/')
            && !p.ends_with('/')
            && !p.contains("//");
        c.require(
            "ipc.prefix",
            ok,
            p,
            "1 to 64 characters from A-Z a-z 0-9 _ - . / without a leading, trailing or doubled '/'",
        );
    }
}

/// A configuration file type: parse, then validate (the ranges its schema declares, then
/// [`Config::check`]).
pub trait Config: DeserializeOwned + Serialize + Default + schemars::JsonSchema {
    /// The process name used in [`locate`] (`daemon`, `sim`, `trainer`, `client`).
    const PROCESS: &'static str;
    /// Record what the ranges declared on the fields cannot say: rules between keys.
    fn check(&self, c: &mut Check);
    /// When parsing failed: the same error located more precisely, if the type has a way
    /// (a section embedding another type's fields with `#[serde(flatten)]`, whose errors toml
    /// can only place at the table).
    fn refine(_text: &str) -> Option<toml::de::Error> {
        None
    }
    /// The keys a table embedding another type's fields accepts, for the message of an unknown
    /// key there (serde names the expected keys only for a table without `flatten`).
    fn keys_of(_table: &str) -> Option<Vec<String>> {
        None
    }
    /// After parsing: note what only the text tells (which keys the file sets), for the
    /// fields `#[serde(skip)]` keeps out of the file format.
    fn note_text(&mut self, _text: &str) {}
}

/// Parse and validate configuration text; `origin` names it in errors (a path, or `<defaults>`).
pub fn parse<T: Config>(text: &str, origin: &str) -> Result<T, ConfigError> {
    let mut value: T = toml::from_str(text).map_err(|e| {
        let e = T::refine(text).unwrap_or(e);
        let mut err = ConfigError::from_toml(&e, text, origin);
        let table = err
            .key
            .as_deref()
            .and_then(|k| k.rsplit_once('.'))
            .map(|(t, _)| t);
        if err.message.starts_with("unknown field")
            && !err.message.contains("expected")
            && let Some(keys) = table.and_then(T::keys_of)
        {
            err.message = format!("{}, expected one of `{}`", err.message, keys.join("`, `"));
        }
        err
    })?;
    value.note_text(text);
    let mut check = Check::default();
    validate::ranges(&value, &mut check);
    value.check(&mut check);
    first_in_file(check, text, origin).map_or(Ok(value), Err)
}

/// The violation whose key comes first in the file (those of keys the file does not set, in
/// the order they were found, after them).
fn first_in_file(check: Check, text: &str, origin: &str) -> Option<ConfigError> {
    let mut errors: Vec<ConfigError> = check
        .into_violations()
        .into_iter()
        .map(|v| ConfigError::from_violation(v, text, origin))
        .collect();
    errors.sort_by_key(|e| (e.line == 0, e.line, e.column));
    errors.into_iter().next()
}

/// Parse and validate a TOML document that is not a process's configuration (a sensor
/// description, for example) with the same located errors as [`parse`]: the ranges its schema
/// declares ([`ranges`]) and what `check` records, the first in the file reported at its key's
/// line.
///
/// # Errors
///
/// Not TOML, an unknown key or a wrong type ([`ErrorKind::Syntax`]); a value `check` refused
/// ([`ErrorKind::Range`]).
pub fn parse_document<T: DeserializeOwned + Serialize + schemars::JsonSchema>(
    text: &str,
    origin: &str,
    check: impl FnOnce(&T, &mut Check),
) -> Result<T, ConfigError> {
    let value: T = toml::from_str(text).map_err(|e| ConfigError::from_toml(&e, text, origin))?;
    let mut c = Check::default();
    ranges(&value, &mut c);
    check(&value, &mut c);
    first_in_file(c, text, origin).map_or(Ok(value), Err)
}

/// Read, parse and validate a configuration file.
pub fn load<T: Config>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::io(path, &e))?;
    parse(&text, &path.display().to_string())
}

/// Where a configuration came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// A file, and why it was chosen.
    File {
        /// The file.
        path: PathBuf,
        /// `--config`, the environment variable's name, or the system path.
        chosen_by: String,
    },
    /// No file: built-in defaults.
    Defaults,
}

/// The search order of the module documentation: `explicit` (from `--config`), then
/// `TACTILE_<PROCESS>_CONFIG`, then `/etc/tactile/<process>.toml` if it exists, else defaults.
pub fn locate<T: Config>(explicit: Option<&Path>) -> Source {
    if let Some(p) = explicit {
        return Source::File {
            path: p.to_owned(),
            chosen_by: "--config".into(),
        };
    }
    let var = format!("TACTILE_{}_CONFIG", T::PROCESS.to_ascii_uppercase());
    if let Some(p) = std::env::var_os(&var).filter(|v| !v.is_empty()) {
        return Source::File {
            path: PathBuf::from(p),
            chosen_by: var,
        };
    }
    let system = PathBuf::from(format!("/etc/tactile/{}.toml", T::PROCESS));
    if system.is_file() {
        return Source::File {
            path: system,
            chosen_by: "system default location".into(),
        };
    }
    Source::Defaults
}

/// [`locate`], then [`load`] (or the defaults).
pub fn resolve<T: Config>(explicit: Option<&Path>) -> Result<(T, Source), ConfigError> {
    let source = locate::<T>(explicit);
    let config = match &source {
        Source::File { path, .. } => load(path)?,
        Source::Defaults => T::default(),
    };
    Ok((config, source))
}

/// The configuration as TOML (every key, defaults included): what a process actually runs with.
pub fn to_toml<T: Config>(config: &T) -> String {
    // Serialising plain structs of numbers, strings and arrays cannot fail; should a future type
    // make it fail, the message says so instead of panicking.
    toml::to_string_pretty(config)
        .unwrap_or_else(|e| format!("# cannot print configuration: {e}\n"))
}

#[cfg(test)]
mod tests;
