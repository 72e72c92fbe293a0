//! Errors that say what, where and what to do.

use std::fmt;
use std::ops::Range;
use std::path::Path;

use toml::de::{DeTable, DeValue};

use crate::validate::Violation;

/// What went wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ErrorKind {
    /// The file could not be read.
    Io,
    /// Not TOML, an unknown key or a value of the wrong type.
    Syntax,
    /// A value out of its allowed range.
    Range,
    /// Well-formed values that describe something impossible (a mesh with a hole, an
    /// electrode far from the skin).
    Invalid,
}

/// A configuration error with its location.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    /// What went wrong.
    pub kind: ErrorKind,
    /// The file (or `<defaults>`).
    pub origin: String,
    /// 1-based line, 0 when unknown.
    pub line: usize,
    /// 1-based column (in characters), 0 when unknown.
    pub column: usize,
    /// Dotted key path, when known.
    pub key: Option<String>,
    /// The explanation, with what is allowed.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.origin)?;
        if self.line > 0 {
            write!(f, ":{}:{}", self.line, self.column)?;
        }
        write!(f, ": ")?;
        if let Some(k) = &self.key {
            write!(f, "{k}: ")?;
        }
        write!(f, "{}", self.message)
    }
}

impl std::error::Error for ConfigError {}

/// 1-based line and column of byte `offset` in `text`.
pub(crate) fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let mut start = offset;
    while !text.is_char_boundary(start) {
        start -= 1;
    }
    let before = &text[..start];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, before[line_start..].chars().count() + 1)
}

/// The dotted path of the deepest key whose key or value contains `offset`.
fn key_at(table: &DeTable<'_>, offset: usize, prefix: &str) -> Option<String> {
    for (k, v) in table.iter() {
        let path = if prefix.is_empty() {
            k.get_ref().to_string()
        } else {
            format!("{prefix}.{}", k.get_ref())
        };
        let inside = |r: Range<usize>| r.start <= offset && offset < r.end.max(r.start + 1);
        if let DeValue::Table(t) = v.get_ref()
            && let Some(deeper) = key_at(t, offset, &path)
        {
            return Some(deeper);
        }
        if inside(k.span()) || inside(v.span()) {
            return Some(path);
        }
    }
    None
}

/// The span of the key at a dotted path, when every part of it is there.
fn key_span(table: &DeTable<'_>, key: &str) -> Option<Range<usize>> {
    let (parent, last) = key.rsplit_once('.').unwrap_or(("", key));
    let mut current = table;
    for part in parent.split('.').filter(|p| !p.is_empty()) {
        match current
            .iter()
            .find(|(k, _)| k.get_ref() == part)?
            .1
            .get_ref()
        {
            DeValue::Table(t) => current = t,
            _ => return None,
        }
    }
    current
        .iter()
        .find(|(k, _)| k.get_ref() == last)
        .map(|(k, _)| k.span())
}

/// The span of the value at a dotted path, or of the nearest table on the way.
fn span_of(table: &DeTable<'_>, key: &str) -> Option<Range<usize>> {
    let mut current = table;
    let mut best = None;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let (k, v) = current.iter().find(|(k, _)| k.get_ref() == part)?;
        best = Some(if i + 1 == parts.len() {
            v.span()
        } else {
            k.span()
        });
        match v.get_ref() {
            DeValue::Table(t) if i + 1 < parts.len() => current = t,
            _ => break,
        }
    }
    best
}

impl ConfigError {
    /// An error about the value at dotted `key` of the document `text` (read from `origin`),
    /// placed at that key's line and column when the document has it.
    pub fn at_key(text: &str, origin: &str, key: &str, kind: ErrorKind, message: String) -> Self {
        let located = DeTable::parse(text)
            .ok()
            .and_then(|t| span_of(t.get_ref(), key))
            .map(|s| line_col(text, s.start));
        let (line, column) = located.unwrap_or((0, 0));
        Self {
            kind,
            origin: origin.to_owned(),
            line,
            column,
            key: Some(key.to_owned()),
            message,
        }
    }

    pub(crate) fn io(path: &Path, e: &std::io::Error) -> Self {
        Self {
            kind: ErrorKind::Io,
            origin: path.display().to_string(),
            line: 0,
            column: 0,
            key: None,
            message: format!(
                "cannot read the configuration file ({e}); check the path given with --config or \
                 the TACTILE_*_CONFIG variable"
            ),
        }
    }

    pub(crate) fn from_toml(e: &toml::de::Error, text: &str, origin: &str) -> Self {
        let (mut line, mut column, mut key) = match e.span() {
            Some(span) => {
                let (l, c) = line_col(text, span.start);
                let key = DeTable::parse(text)
                    .ok()
                    .and_then(|t| key_at(t.get_ref(), span.start, ""));
                (l, c, key)
            }
            None => (0, 0, None),
        };
        // An unknown key of a table that embeds another type's fields (`#[serde(flatten)]`) is
        // reported at the table: find the key itself in it.
        let unknown = e
            .message()
            .strip_prefix("unknown field `")
            .and_then(|m| m.split('`').next());
        if let (Some(name), Some(table)) = (unknown, key.as_deref()) {
            let path = format!("{table}.{name}");
            let at = DeTable::parse(text)
                .ok()
                .and_then(|t| key_span(t.get_ref(), &path));
            if let Some(span) = at {
                (line, column) = line_col(text, span.start);
                key = Some(path);
            }
        }
        Self {
            kind: ErrorKind::Syntax,
            origin: origin.to_owned(),
            line,
            column,
            key,
            message: e.message().trim().to_owned(),
        }
    }

    pub(crate) fn from_violation(v: Violation, text: &str, origin: &str) -> Self {
        let located = DeTable::parse(text)
            .ok()
            .and_then(|t| span_of(t.get_ref(), &v.key))
            .map(|s| line_col(text, s.start));
        let (line, column) = located.unwrap_or((0, 0));
        let default_note = if located.is_none() {
            " (value from the defaults)"
        } else {
            ""
        };
        Self {
            kind: ErrorKind::Range,
            origin: origin.to_owned(),
            line,
            column,
            key: Some(v.key.clone()),
            message: format!(
                "value {}{default_note} is out of range; allowed {}",
                v.value, v.allowed
            ),
        }
    }
}
