//! Named sensor conditions (`config/conditions/NAME.toml`): a set of `[skin]` settings laid over
//! the simulator's configuration, so that an evaluation runs the same trials with a sensor that
//! misbehaves in a named way (`tactile-sim --condition warmup eval`). The files shipped in
//! `config/conditions/` are built in, so a name works from any directory; a path to a file of
//! the same form works too.
//!
//! A condition file holds a `description` and a `[skin]` table with any of the keys of
//! `[skin]` in `config/sim.toml` (and nothing else):
//!
//! ```toml
//! description = "warm-up drift: baselines move by up to 50 counts"
//! [skin]
//! warmup_counts = 50.0
//! ```

use std::path::Path;

use serde::Deserialize;

use crate::{ConfigError, ErrorKind, SimConfig, SkinSection};

/// The conditions shipped in `config/conditions/`, by name.
pub const BUILT_IN: [(&str, &str); 10] = [
    ("benign", include_str!("../conditions/benign.toml")),
    ("warmup", include_str!("../conditions/warmup.toml")),
    ("noise3x", include_str!("../conditions/noise3x.toml")),
    ("spikes", include_str!("../conditions/spikes.toml")),
    ("unit", include_str!("../conditions/unit.toml")),
    ("creep", include_str!("../conditions/creep.toml")),
    ("dead", include_str!("../conditions/dead.toml")),
    ("stuck", include_str!("../conditions/stuck.toml")),
    (
        "noisy-electrode",
        include_str!("../conditions/noisy-electrode.toml"),
    ),
    ("open", include_str!("../conditions/open.toml")),
];

/// A condition file (module doc). Parsed whole only to check its keys and types against its
/// own text, so that an error points into it (its types, and the ranges of `[skin]`).
#[derive(Debug, Deserialize, serde::Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct ConditionFile {
    #[allow(
        dead_code,
        reason = "read for its check; the text is printed by `describe`"
    )]
    description: String,
    #[serde(default)]
    #[allow(dead_code, reason = "checked here; applied key by key from the table")]
    skin: SkinSection,
}

/// A condition: its name, description and the `[skin]` keys it sets.
#[derive(Debug, Clone, PartialEq)]
pub struct Condition {
    /// The name (a built-in's, or the file's path).
    pub name: String,
    /// What it does, one line.
    pub description: String,
    skin: toml::Table,
}

impl Condition {
    /// The built-in condition `name_or_path`, else the condition file at that path.
    pub fn load(name_or_path: &str) -> Result<Self, ConfigError> {
        if let Some((name, text)) = BUILT_IN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::parse(name, text, &format!("<built-in condition {name}>"));
        }
        let path = Path::new(name_or_path);
        let text = std::fs::read_to_string(path).map_err(|e| {
            let names: Vec<&str> = BUILT_IN.iter().map(|(n, _)| *n).collect();
            plain_error(
                ErrorKind::Io,
                &path.display().to_string(),
                format!(
                    "cannot read the condition ({e}); a condition is a file or one of the \
                     built-in names {}",
                    names.join(", ")
                ),
            )
        })?;
        Self::parse(name_or_path, &text, &path.display().to_string())
    }

    /// A condition from its text; `origin` names it in errors.
    pub fn parse(name: &str, text: &str, origin: &str) -> Result<Self, ConfigError> {
        crate::parse_document::<ConditionFile>(text, origin, |_, _| {})?;
        let mut table: toml::Table =
            toml::from_str(text).map_err(|e| ConfigError::from_toml(&e, text, origin))?;
        let description = match table.remove("description") {
            Some(toml::Value::String(s)) => s,
            _ => String::new(),
        };
        let skin = match table.remove("skin") {
            Some(toml::Value::Table(t)) => t,
            _ => toml::Table::new(),
        };
        Ok(Self {
            name: name.to_owned(),
            description,
            skin,
        })
    }

    /// `cfg` with this condition's `[skin]` keys, then `overrides` (`KEY=VALUE` of `[skin]`, as
    /// TOML values), laid over it; checked as a whole configuration.
    pub fn apply(&self, cfg: &SimConfig, overrides: &[String]) -> Result<SimConfig, ConfigError> {
        apply_skin(
            cfg,
            &self.skin,
            overrides,
            &format!("condition {}", self.name),
        )
    }
}

/// `cfg` with `overrides` (`KEY=VALUE` of `[skin]`) laid over it.
pub fn apply_skin_overrides(
    cfg: &SimConfig,
    overrides: &[String],
) -> Result<SimConfig, ConfigError> {
    apply_skin(cfg, &toml::Table::new(), overrides, "--skin")
}

fn apply_skin(
    cfg: &SimConfig,
    keys: &toml::Table,
    overrides: &[String],
    what: &str,
) -> Result<SimConfig, ConfigError> {
    let text = crate::to_toml(cfg);
    let mut doc: toml::Table = toml::from_str(&text)
        .map_err(|e| ConfigError::from_toml(&e, &text, "<the configuration>"))?;
    let mut skin = match doc.remove("skin") {
        Some(toml::Value::Table(t)) => t,
        _ => toml::Table::new(),
    };
    for (k, v) in keys {
        skin.insert(k.clone(), v.clone());
    }
    for kv in overrides {
        let line = match kv.split_once('=') {
            Some((k, v)) if !k.trim().is_empty() && !v.trim().is_empty() => {
                format!("{} = {}", k.trim(), v.trim())
            }
            _ => {
                return Err(plain_error(
                    ErrorKind::Syntax,
                    "--skin",
                    format!("{kv:?}: expected KEY=VALUE of [skin], e.g. failed_electrode=7"),
                ));
            }
        };
        // A bare word is a string (`failure=stuck`).
        let parsed: toml::Table = toml::from_str(&line)
            .or_else(|_| {
                let (k, v) = line.split_once(" = ").unwrap_or((&line, ""));
                toml::from_str(&format!("{k} = {v:?}"))
            })
            .map_err(|e| ConfigError::from_toml(&e, &line, "--skin"))?;
        skin.extend(parsed);
    }
    doc.insert("skin".into(), toml::Value::Table(skin));
    let merged = toml::to_string(&doc).unwrap_or_default();
    crate::parse::<SimConfig>(&merged, &format!("<the configuration with {what}>"))
}

fn plain_error(kind: ErrorKind, origin: &str, message: String) -> ConfigError {
    ConfigError {
        kind,
        origin: origin.to_owned(),
        line: 0,
        column: 0,
        key: None,
        message,
    }
}
