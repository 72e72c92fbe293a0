//! The servo's parameters: its tuning (the daemon configuration's `[servo]`), the period and
//! the inverse dynamics override, and their ranges.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::dynamics::Method;

/// The servo's tuning: the limits and weights the daemon configuration's `[servo]` section sets
/// (daemon/README.md). Defined once: the configuration embeds it, the flight recorder writes it
/// inside [`ServoParams`], and its JSON Schema is generated from it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct ServoTuning {
    /// Largest linear speed commanded (m/s).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(max = 1.0), extend("exclusiveMinimum" = 0.0, "unit" = "m/s"))]
    pub max_linear_speed: f64,
    /// Largest angular speed commanded (rad/s).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(max = 10.0), extend("exclusiveMinimum" = 0.0, "unit" = "rad/s"))]
    pub max_angular_speed: f64,
    /// Largest speed along the end-effector z axis, the pad's normal (m/s).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(max = 1.0), extend("exclusiveMinimum" = 0.0, "unit" = "m/s"))]
    pub max_normal_speed: f64,
    /// Largest change of linear velocity per second (m/s^2).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(max = 20.0), extend("exclusiveMinimum" = 0.0, "unit" = "m/s^2"))]
    pub max_linear_accel: f64,
    /// Largest change of angular velocity per second (rad/s^2).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(max = 200.0), extend("exclusiveMinimum" = 0.0, "unit" = "rad/s^2"))]
    pub max_angular_accel: f64,
    /// Latent distance to the target under which the target counts as reached (zero twist).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(min = 0.0, max = 10.0), extend("unit" = "latent units"))]
    pub deadband: f64,
    /// Weight of the latent pressure error against the latent contact-location error in the
    /// inverse dynamics' objective (the paper: 1). See docs/DEVIATIONS.md, "The servo differs
    /// from the paper's".
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(max = 1000.0), extend("exclusiveMinimum" = 0.0))]
    pub pressure_weight: f64,
    /// Pressure hold (m/s per latent unit of pressure error); 0: off, the paper's servo. When
    /// on, the motion along the end-effector z axis (the pad's normal) is
    /// `-pressure_gain * (z_T,p - z_p)` instead of the inverse dynamics' own.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(min = 0.0, max = 1.0), extend("unit" = "m/s per latent unit"))]
    pub pressure_gain: f64,
    /// Scale of each action component `(v_x, v_y, v_z, w_x, w_y, w_z)` in the inverse
    /// dynamics' effort term (the paper: all 1): components with a small scale cost more.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "[f64; 6]")]
    #[schemars(extend(
        "items" = { "type": "number", "exclusiveMinimum": 0.0, "maximum": 1000.0 },
        "unit" = "each element"
    ))]
    pub action_scale: [f64; 6],
    /// A contact fading while servoing: when the pressure falls under the model's contact
    /// threshold but stays at or above this fraction of it, the finger is still touching, and
    /// the servo presses along the pad's normal at half `max_normal_speed` to regain it, for at
    /// most `regain_s`; below the fraction, or after that, it is off contact (zero twist), as
    /// when the surface is gone. 0 < x <= 1.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(max = 1.0), extend("exclusiveMinimum" = 0.0, "unit" = "of the contact threshold"))]
    pub regain_fraction: f64,
    /// Longest a fading contact is pressed for (s); 0: never (zero twist as soon as the pressure
    /// falls under the threshold, the paper's servo). Bounds the distance: `regain_s` times
    /// half `max_normal_speed` (2 mm by default).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(min = 0.0, max = 60.0), extend("unit" = "s"))]
    pub regain_s: f64,
    /// Closed-loop time constant of the approach (s), under
    /// [`ServoTuning::delay_compensation`]: the inverse dynamics' action is scaled so that the
    /// latent error it removes decays with this time constant ([`MAX_ACTION_SCALE`](super::MAX_ACTION_SCALE) at most),
    /// instead of being shrunk by the regularisation wherever the model's `B` is weak. 0 (the
    /// default): one model step, `dt`. Without delay compensation it is not used (the paper's
    /// servo).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(min = 0.0, max = 60.0), extend("unit" = "s (0: one model step)"))]
    pub time_constant_s: f64,
    /// The filter's delay compensated with the model's own dynamics: the servo decides on the
    /// latent state now, `z + B lead` (`lead` the commanded motion the filtered readings do not
    /// show yet: the motion commanded since contact began minus the same through the readings'
    /// 1 Hz filter; `B` the model's action Jacobian), the command history NJ linearises at
    /// (`a_{t-1}`) is seen through the same filter, so that it matches the latent motion the
    /// filtered readings show, and the action is scaled to [`ServoTuning::time_constant_s`].
    /// Without it (`false`, the paper's servo) the servo sees the skin 0.225 s late and reads
    /// the lag as its commands having done too little: it pushes harder each step, overshoots
    /// at its speed limit and hunts (docs/SERVO-IN-CLOSED-LOOP.md).
    pub delay_compensation: bool,
    /// Hysteresis of the dead band: once the target is reached (latent error within
    /// `deadband`), the servo holds still until the error grows past `resume_factor *
    /// deadband`; 1: no hysteresis (the servo resumes as soon as the error leaves the dead
    /// band). At least 1.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    #[schemars(range(min = 1.0, max = 100.0), extend("unit" = "times the dead band"))]
    pub resume_factor: f64,
}

impl Default for ServoTuning {
    fn default() -> Self {
        Self {
            max_linear_speed: 0.005,
            max_angular_speed: 0.3,
            max_normal_speed: 0.002,
            max_linear_accel: 0.2,
            max_angular_accel: 5.0,
            deadband: 0.02,
            pressure_weight: 0.3,
            pressure_gain: 0.01,
            action_scale: [1.0, 0.3, 1.0, 1.0, 0.3, 0.3],
            regain_fraction: 0.5,
            regain_s: 2.0,
            time_constant_s: 0.0,
            delay_compensation: true,
            resume_factor: 2.0,
        }
    }
}

/// Everything the servo step is parameterised by: the tactile period, the inverse dynamics
/// override and the [`ServoTuning`]. Its JSON form (the flight recorder's `params`) is flat:
/// the tuning's fields beside `period_s` and `method`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ServoParams {
    /// Tactile sample period (s), for the acceleration limits.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "f64")]
    pub period_s: f64,
    /// Inverse dynamics to use instead of the model's own (for baselines); absent: the model's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<Method>,
    /// Limits and weights.
    #[serde(flatten)]
    pub tuning: ServoTuning,
}

impl Default for ServoParams {
    fn default() -> Self {
        Self {
            period_s: 0.01,
            method: None,
            tuning: ServoTuning::default(),
        }
    }
}
