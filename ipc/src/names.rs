//! Service names under a configurable prefix.

use thiserror::Error;

/// A prefix that cannot start service names.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
#[error(
    "service prefix {prefix:?} is invalid: {reason}; use 1 to 64 characters from A-Z a-z 0-9 _ - . /, \
     not starting or ending with '/'"
)]
pub struct PrefixError {
    /// The prefix given.
    pub prefix: String,
    /// What is wrong with it.
    pub reason: &'static str,
}

/// The names of every service of one tactile servo system.
///
/// All sit under one prefix (`tactile` by default) so several systems, or parallel tests, share a
/// machine without colliding: a test uses a prefix of its own.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    prefix: String,
}

impl ServiceNames {
    /// The default prefix.
    pub const DEFAULT_PREFIX: &'static str = "tactile";

    /// Names under `prefix`.
    pub fn new(prefix: &str) -> Result<Self, PrefixError> {
        let err = |reason| PrefixError {
            prefix: prefix.to_owned(),
            reason,
        };
        if prefix.is_empty() || prefix.len() > 64 {
            return Err(err("length must be 1 to 64"));
        }
        if !prefix
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/'))
        {
            return Err(err("it has a character outside the allowed set"));
        }
        if prefix.starts_with('/') || prefix.ends_with('/') || prefix.contains("//") {
            return Err(err("it has a leading, trailing or doubled '/'"));
        }
        Ok(Self {
            prefix: prefix.to_owned(),
        })
    }

    /// Names under a prefix no other process uses: `stem-PID-NANOS`, so tests and
    /// evaluations that run side by side never share a service.
    pub fn unique(stem: &str) -> Result<Self, PrefixError> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        Self::new(&format!("{stem}-{}-{nanos}", std::process::id()))
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn name(&self, tail: &str) -> String {
        format!("{}/{tail}", self.prefix)
    }

    /// [`crate::TactileSample`], publish-subscribe; the event of the same name wakes the daemon.
    pub fn tactile_sample(&self) -> String {
        self.name("tactile/sample")
    }

    /// [`crate::RobotState`], publish-subscribe.
    pub fn robot_state(&self) -> String {
        self.name("robot/state")
    }

    /// [`crate::TwistCommand`], publish-subscribe; the event of the same name wakes the driver.
    pub fn twist_command(&self) -> String {
        self.name("robot/twist")
    }

    /// [`crate::ServoStatus`], publish-subscribe.
    pub fn servo_status(&self) -> String {
        self.name("servo/status")
    }

    /// [`crate::ServoReadings`], publish-subscribe.
    pub fn servo_readings(&self) -> String {
        self.name("servo/readings")
    }

    /// [`crate::ControlRequest`] / [`crate::ControlResponse`], request-response.
    pub fn control(&self) -> String {
        self.name("servo/control")
    }

    /// [`crate::ModelUpdate`], publish-subscribe.
    pub fn model_update(&self) -> String {
        self.name("model/update")
    }

    /// [`crate::GroundTruth`], publish-subscribe (simulator only).
    pub fn ground_truth(&self) -> String {
        self.name("sim/ground_truth")
    }

    /// [`crate::SimControlRequest`] / [`crate::SimControlResponse`], request-response
    /// (simulator only).
    pub fn sim_control(&self) -> String {
        self.name("sim/control")
    }

    /// Every name, for listing and clean-up.
    pub fn all(&self) -> [String; 9] {
        [
            self.tactile_sample(),
            self.robot_state(),
            self.twist_command(),
            self.servo_status(),
            self.servo_readings(),
            self.control(),
            self.model_update(),
            self.ground_truth(),
            self.sim_control(),
        ]
    }
}

impl Default for ServiceNames {
    fn default() -> Self {
        Self {
            prefix: Self::DEFAULT_PREFIX.to_owned(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefixes_are_checked() {
        assert!(ServiceNames::new("tactile").is_ok());
        assert!(ServiceNames::new("test/run-42.a_b").is_ok());
        for bad in [
            "",
            "/abs",
            "trail/",
            "a//b",
            "sp ace",
            "ümlaut",
            &"x".repeat(65),
        ] {
            assert!(ServiceNames::new(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn names_sit_under_the_prefix_and_are_distinct() {
        let n = ServiceNames::new("p1").expect("valid");
        let all = n.all();
        for name in &all {
            assert!(name.starts_with("p1/"));
        }
        let mut sorted = all.to_vec();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), all.len());
    }
}
