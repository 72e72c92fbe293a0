//! Range checks that remember which key failed.

use std::fmt::Display;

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

/// Collects violations in the order the checks run.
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

    /// `lo < v <= hi` (or `lo <= v` when `lo_inclusive`), finite.
    pub fn float(&mut self, key: &str, v: f64, lo: f64, lo_inclusive: bool, hi: f64, unit: &str) {
        let ok = v.is_finite() && (if lo_inclusive { v >= lo } else { v > lo }) && v <= hi;
        let op = if lo_inclusive { "<=" } else { "<" };
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" ({unit})")
        };
        self.require(key, ok, v, format!("{lo} {op} value <= {hi}{unit}"));
    }

    /// `lo <= v <= hi` for integers.
    pub fn int<T: PartialOrd + Display + Copy>(&mut self, key: &str, v: T, lo: T, hi: T) {
        self.require(key, v >= lo && v <= hi, v, format!("{lo} <= value <= {hi}"));
    }

    /// Every element finite with absolute value at most `bound`.
    pub fn finite_array(&mut self, key: &str, v: &[f64], bound: f64, unit: &str) {
        let ok = v.iter().all(|x| x.is_finite() && x.abs() <= bound);
        self.require(
            key,
            ok,
            format!("{v:?}"),
            format!("finite numbers with |x| <= {bound} ({unit})"),
        );
    }

    /// The first violation, if any.
    pub fn into_first(self) -> Option<Violation> {
        self.violations.into_iter().next()
    }

    /// All violations.
    pub fn violations(&self) -> &[Violation] {
        &self.violations
    }
}
