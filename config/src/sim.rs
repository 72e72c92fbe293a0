//! `tactile-sim`'s configuration.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::{Check, Config, IpcSection};

/// `tactile-sim`'s configuration file.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Services.
    pub ipc: IpcSection,
    /// Clock and rates.
    pub sim: SimSection,
    /// The tactile skin.
    pub skin: SkinSection,
    /// The drawer handle.
    pub handle: HandleSection,
    /// The arm.
    pub arm: ArmSection,
}

/// How simulated time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum SimMode {
    /// Its own absolute-deadline clock, like hardware.
    #[default]
    Realtime,
    /// Advance when the command for the last sample arrives (deterministic, faster than real time).
    Lockstep,
}

/// `[sim]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SimSection {
    /// Clock mode.
    pub mode: SimMode,
    /// Seed of every random choice (noise, drift, offsets).
    pub seed: u64,
    /// Tactile sampling rate (Hz).
    #[schemars(range(min = 1, max = 10_000), extend("unit" = "Hz"))]
    pub tactile_rate_hz: u32,
    /// Robot state and control rate (Hz).
    #[schemars(range(min = 1, max = 10_000), extend("unit" = "Hz"))]
    pub robot_rate_hz: u32,
    /// No fresh command for this many command periods (tactile periods: the daemon commands once
    /// per sample): zero velocity.
    #[schemars(range(min = 1, max = 1000), extend("unit" = "tactile periods"))]
    pub watchdog_periods: u32,
    /// Lockstep: advance anyway when no command answers the last sample within this (ms, on
    /// this machine's clock); 0: wait for the answer however long it takes, so a loaded machine
    /// cannot change a run (`tactile-sim eval` sets 0; the simulator then never advances
    /// without its servo).
    #[schemars(range(min = 0, max = 60_000), extend("unit" = "ms"))]
    pub lockstep_timeout_ms: u32,
    /// Lockstep: publish no sample until a client grants some (`SimControlKind::Advance`), so a
    /// run does not depend on when its client started metering the clock.
    pub start_held: bool,
}

impl Default for SimSection {
    fn default() -> Self {
        Self {
            mode: SimMode::Realtime,
            seed: 1,
            tactile_rate_hz: 100,
            robot_rate_hz: 300,
            watchdog_periods: 2,
            lockstep_timeout_ms: 100,
            start_held: false,
        }
    }
}

/// Skin geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum SkinGeometry {
    /// BioTac: cylinder with a hemispherical tip, 19 electrodes.
    #[default]
    Biotac,
    /// A hemispherical dome.
    Dome,
    /// A flat pad.
    Pad,
}

/// `[skin]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SkinSection {
    /// Geometry.
    pub geometry: SkinGeometry,
    /// A sensor description file (`sensors/README.md`) to build the skin from instead of
    /// `geometry`: any shape a file describes (it needs a `[demonstrations]` section).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensor: Option<std::path::PathBuf>,
    /// Standard deviation of electrode noise (counts).
    #[schemars(range(min = 0.0, max = 200.0), extend("unit" = "counts"))]
    pub noise_counts: f64,
    /// Rate of the slow thermal drift of offsets (counts per second, standard deviation).
    #[schemars(range(min = 0.0, max = 100.0), extend("unit" = "counts/s"))]
    pub drift_counts_per_s: f64,
    /// Smallest resting offset (counts).
    #[schemars(range(min = 0, max = 4095), extend("unit" = "counts"))]
    pub offset_min: u16,
    /// Largest resting offset (counts).
    #[schemars(range(min = 0, max = 4095), extend("unit" = "counts"))]
    pub offset_max: u16,
    /// Relative spread of the per-electrode gains (uniform, +-), drawn per seed: how far one
    /// unit's electrodes differ from another's.
    #[schemars(range(min = 0.0, max = 0.9), extend("unit" = "relative"))]
    pub gain_spread: f64,
    /// Occasional spikes: how often each electrode jumps for one sample (per second).
    #[schemars(range(min = 0.0, max = 100.0), extend("unit" = "per s"))]
    pub spike_rate_hz: f64,
    /// A spike's size (counts, either sign).
    #[schemars(range(min = 0.0, max = 4095.0), extend("unit" = "counts"))]
    pub spike_counts: f64,
    /// Warm-up: the largest shift of an electrode's baseline as the finger warms from power-on
    /// (counts; each electrode draws its own shift in +-this).
    #[schemars(range(min = 0.0, max = 1000.0), extend("unit" = "counts"))]
    pub warmup_counts: f64,
    /// Warm-up: the time constant of the approach to the warm baseline (s; each electrode's
    /// own within +-50 % of it, the fluid being no one temperature).
    #[schemars(range(max = 1e5), extend("exclusiveMinimum" = 0.0, "unit" = "s"))]
    pub warmup_tau_s: f64,
    /// Creep: under a held load the drop of a reading grows by this fraction of itself, and
    /// relaxes the same way when the load goes (hysteresis).
    #[schemars(range(min = 0.0, max = 1.0), extend("unit" = "relative"))]
    pub creep_fraction: f64,
    /// Creep: its time constant (s).
    #[schemars(range(max = 1e4), extend("exclusiveMinimum" = 0.0, "unit" = "s"))]
    pub creep_tau_s: f64,
    /// A failed electrode (1 to 19; 0: none).
    #[schemars(range(min = 0, max = 19))]
    pub failed_electrode: u32,
    /// How it fails.
    pub failure: ElectrodeFailure,
    /// When it fails (s after power-on).
    #[schemars(range(min = 0.0, max = 1e7), extend("unit" = "s"))]
    pub failure_at_s: f64,
}

/// How a failed electrode reads ([`SkinSection::failed_electrode`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ElectrodeFailure {
    /// Frozen at the reading it had when it failed.
    Stuck,
    /// Flat at its resting offset, no noise, no response: a broken connection to the skin.
    #[default]
    Dead,
    /// Working, with 15 times the noise.
    Noisy,
    /// At the top of the converter's range (4095): an open circuit.
    Open,
}

impl Default for SkinSection {
    fn default() -> Self {
        Self {
            geometry: SkinGeometry::Biotac,
            sensor: None,
            noise_counts: 2.0,
            drift_counts_per_s: 0.05,
            offset_min: 2000,
            offset_max: 3500,
            gain_spread: 0.15,
            spike_rate_hz: 0.0,
            spike_counts: 0.0,
            warmup_counts: 0.0,
            warmup_tau_s: 300.0,
            creep_fraction: 0.0,
            creep_tau_s: 2.0,
            failed_electrode: 0,
            failure: ElectrodeFailure::Dead,
            failure_at_s: 0.0,
        }
    }
}

/// `[handle]`: a fixed horizontal cylinder.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct HandleSection {
    /// Radius (m).
    #[schemars(range(max = 0.2), extend("exclusiveMinimum" = 0.0, "unit" = "m"))]
    pub radius: f64,
    /// A point on the axis, base frame (m).
    #[schemars(inner(range(min = -2.0, max = 2.0)), extend("unit" = "m"))]
    pub position: [f64; 3],
    /// Axis direction, base frame (need not be unit length; must be horizontal).
    #[schemars(inner(range(min = -1e3, max = 1e3)), extend("unit" = "direction"))]
    pub axis: [f64; 3],
}

impl Default for HandleSection {
    fn default() -> Self {
        Self {
            radius: 0.012,
            position: [0.75, 0.0, 0.53],
            axis: [0.0, 1.0, 0.0],
        }
    }
}

/// `[arm]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ArmSection {
    /// Joint positions at start (rad).
    #[schemars(inner(range(min = -5.0, max = 5.0)), extend("unit" = "rad"))]
    pub initial_joints: [f64; 7],
    /// Damping of the damped least-squares twist tracking.
    #[schemars(range(max = 1.0), extend("exclusiveMinimum" = 0.0))]
    pub dls_damping: f64,
    /// Fastest linear speed a twist command may ask for (m/s), as a real arm's driver would
    /// enforce it; a faster command is refused (counted; the last good one stays in force until
    /// it goes stale).
    #[schemars(range(max = 0.5), extend("exclusiveMinimum" = 0.0, "unit" = "m/s"))]
    pub max_linear_speed: f64,
    /// Fastest angular speed a twist command may ask for (rad/s).
    #[schemars(range(max = 3.0), extend("exclusiveMinimum" = 0.0, "unit" = "rad/s"))]
    pub max_angular_speed: f64,
    /// Largest change of the commanded linear velocity the arm follows (m/s²): a command that
    /// jumps further is ramped to. A stop (zero twist, or the watchdog) is never ramped.
    #[schemars(range(max = 100.0), extend("exclusiveMinimum" = 0.0, "unit" = "m/s²"))]
    pub max_linear_accel: f64,
    /// Largest change of the commanded angular velocity the arm follows (rad/s²).
    #[schemars(range(max = 1000.0), extend("exclusiveMinimum" = 0.0, "unit" = "rad/s²"))]
    pub max_angular_accel: f64,
}

impl Default for ArmSection {
    fn default() -> Self {
        Self {
            initial_joints: [0.0, 0.6, 0.0, 1.6, 0.0, -0.6, 0.0],
            dls_damping: 0.01,
            // Ten times the servo's default speeds (and above the paper's 0.02 m/s, 0.5 rad/s);
            // the accelerations let the servo's own per-cycle changes (0.2 m/s², 5 rad/s² at
            // 100 Hz) through within one robot tick.
            max_linear_speed: 0.05,
            max_angular_speed: 1.0,
            max_linear_accel: 2.0,
            max_angular_accel: 50.0,
        }
    }
}

impl Config for SimConfig {
    const PROCESS: &'static str = "sim";

    fn check(&self, c: &mut Check) {
        self.ipc.check(c);
        let s = &self.sim;
        c.require(
            "sim.robot_rate_hz",
            s.robot_rate_hz.is_multiple_of(s.tactile_rate_hz),
            s.robot_rate_hz,
            format!(
                "a whole multiple of sim.tactile_rate_hz ({})",
                s.tactile_rate_hz
            ),
        );
        let k = &self.skin;
        c.require(
            "skin.offset_max",
            k.offset_max >= k.offset_min,
            k.offset_max,
            format!("at least skin.offset_min ({})", k.offset_min),
        );
        let h = &self.handle;
        let norm = h.axis.iter().map(|v| v * v).sum::<f64>().sqrt();
        c.require(
            "handle.axis",
            norm > 1e-9 && (h.axis[2] / norm).abs() < 1e-6,
            format!("{:?}", h.axis),
            "a horizontal direction (z component 0, not all zero)",
        );
    }
}
