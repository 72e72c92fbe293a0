//! Range checks that remember which key failed.
//!
//! A setting's range is declared once, beside its field, in the attributes its JSON Schema is
//! generated from (schemars): `#[schemars(range(min = .., max = ..))]` for inclusive bounds,
//! `extend("exclusiveMinimum" = ..)` (or `exclusiveMaximum`) for a strict one, and
//! `extend("unit" = "m/s")` for the unit the error names; `inner(range(..))` bounds every element
//! of an array. [`ranges`] reads the schema and checks a value against it, so the file format,
//! the schema a tool reads and the check cannot disagree. What one field cannot say on its own (a
//! rule between two keys, a string's form) stays a [`Check::require`] in the section's `check`.

use std::fmt::Display;

use schemars::JsonSchema;
use serde::Serialize;
use serde_json::{Map, Value};

/// One value out of range.
#[derive(Debug, Clone, PartialEq)]
pub struct Violation {
    /// Dotted key path, e.g. `servo.max_linear_speed`.
    pub key: String,
    /// The value found, as text.
    pub value: String,
    /// What is allowed.
    pub allowed: String,
}

/// Collects violations; [`crate::parse`] reports the one first in the file.
#[derive(Debug, Default)]
pub struct Check {
    violations: Vec<Violation>,
}

impl Check {
    /// Record a violation unless `ok`.
    pub fn require(&mut self, key: &str, ok: bool, value: impl Display, allowed: impl Display) {
        if !ok {
            self.violations.push(Violation {
                key: key.to_owned(),
                value: value.to_string(),
                allowed: allowed.to_string(),
            });
        }
    }

    /// All violations, to choose from.
    pub(crate) fn into_violations(self) -> Vec<Violation> {
        self.violations
    }
}

/// Check every number of `value` against the bounds its JSON Schema declares (`minimum`,
/// `maximum`, `exclusiveMinimum`, `exclusiveMaximum`, on a field or on an array's items), and
/// that every number is finite; one violation per value out of range, keyed by its dotted path
/// (the file's keys: the schema follows serde's names and `flatten`).
pub fn ranges<T: Serialize + JsonSchema>(value: &T, c: &mut Check) {
    let schema = schemars::schema_for!(T);
    let root = schema.as_value();
    let empty = Map::new();
    let defs = root
        .get("$defs")
        .and_then(Value::as_object)
        .unwrap_or(&empty);
    // Serialising plain structs of numbers, strings and arrays cannot fail; a value that could
    // not be written would not be checked, which the tests of every section would show.
    if let Ok(v) = serde_json::to_value(value) {
        walk(root, defs, &v, "", None, c);
    }
}

/// The schema `$ref` points to in `defs`, else `schema` itself.
fn resolve<'a>(schema: &'a Value, defs: &'a Map<String, Value>) -> &'a Value {
    schema
        .get("$ref")
        .and_then(Value::as_str)
        .and_then(|r| r.strip_prefix("#/$defs/"))
        .and_then(|name| defs.get(name))
        .unwrap_or(schema)
}

/// Whether `schema` lets `null` stand (an absent option).
fn allows_null(schema: &Value) -> bool {
    match schema.get("type") {
        Some(Value::String(t)) => t == "null",
        Some(Value::Array(ts)) => ts.iter().any(|t| t == "null"),
        _ => false,
    }
}

/// Check `value` at `key` against `schema`; `unit` is the enclosing array's, for its items.
fn walk(
    schema: &Value,
    defs: &Map<String, Value>,
    value: &Value,
    key: &str,
    unit: Option<&str>,
    c: &mut Check,
) {
    let own = schema;
    let schema = resolve(schema, defs);
    let unit = own
        .get("unit")
        .or_else(|| schema.get("unit"))
        .and_then(Value::as_str)
        .or(unit);
    // An option: `anyOf [T, null]`; the value is checked against the one that is not null.
    if let Some(branches) = schema.get("anyOf").and_then(Value::as_array) {
        let nullable = branches.iter().any(allows_null);
        if value.is_null() && nullable {
            return;
        }
        let others: Vec<&Value> = branches.iter().filter(|b| !allows_null(b)).collect();
        if let [only] = others.as_slice() {
            walk(only, defs, value, key, unit, c);
        }
        return;
    }
    match value {
        Value::Object(fields) => {
            let props = schema.get("properties").and_then(Value::as_object);
            let extra = schema.get("additionalProperties").filter(|s| s.is_object());
            for (name, v) in fields {
                let path = if key.is_empty() {
                    name.clone()
                } else {
                    format!("{key}.{name}")
                };
                if let Some(s) = props.and_then(|p| p.get(name)).or(extra) {
                    walk(s, defs, v, &path, None, c);
                }
            }
        }
        Value::Array(items) => {
            if let Some(s) = schema.get("items").filter(|s| s.is_object()) {
                for v in items {
                    walk(s, defs, v, key, unit, c);
                }
            }
        }
        Value::Number(n) => {
            if let Some(x) = n.as_f64() {
                number(own, schema, x, key, unit, c);
            }
        }
        // A number that is not finite is written as `null`.
        Value::Null if is_number(schema) && !allows_null(schema) => {
            let allowed = allowed(own, schema, unit);
            c.require(key, false, "a number that is not finite", allowed);
        }
        _ => {}
    }
}

fn is_number(schema: &Value) -> bool {
    matches!(
        schema.get("type").and_then(Value::as_str),
        Some("number" | "integer")
    )
}

/// A bound of the field's own schema, else of the schema it refers to.
fn bound(own: &Value, schema: &Value, name: &str) -> Option<f64> {
    own.get(name)
        .or_else(|| schema.get(name))
        .and_then(Value::as_f64)
}

fn number(own: &Value, schema: &Value, x: f64, key: &str, unit: Option<&str>, c: &mut Check) {
    let ok = bound(own, schema, "minimum").is_none_or(|lo| x >= lo)
        && bound(own, schema, "exclusiveMinimum").is_none_or(|lo| x > lo)
        && bound(own, schema, "maximum").is_none_or(|hi| x <= hi)
        && bound(own, schema, "exclusiveMaximum").is_none_or(|hi| x < hi);
    if !ok {
        c.require(key, false, x, allowed(own, schema, unit));
    }
}

/// The range a schema declares, as `0 < value <= 1 (m/s)`.
fn allowed(own: &Value, schema: &Value, unit: Option<&str>) -> String {
    let lo = bound(own, schema, "exclusiveMinimum")
        .map(|v| format!("{v} < "))
        .or_else(|| bound(own, schema, "minimum").map(|v| format!("{v} <= ")))
        .unwrap_or_default();
    let hi = bound(own, schema, "exclusiveMaximum")
        .map(|v| format!(" < {v}"))
        .or_else(|| bound(own, schema, "maximum").map(|v| format!(" <= {v}")))
        .unwrap_or_default();
    let unit = unit.map(|u| format!(" ({u})")).unwrap_or_default();
    if lo.is_empty() && hi.is_empty() {
        format!("a finite number{unit}")
    } else {
        format!("{lo}value{hi}{unit}")
    }
}
