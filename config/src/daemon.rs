//! `tactiled`'s configuration.

use std::path::PathBuf;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use tactile_core::dynamics::Method;
use tactile_core::model::ServoFromData;
use tactile_core::servo::{ServoParams, ServoTuning};

use crate::{Check, Config, IpcSection};

/// `tactiled`'s configuration file.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// Services.
    pub ipc: IpcSection,
    /// The model to load at start-up.
    pub model: ModelSection,
    /// Servo limits.
    pub servo: ServoSection,
    /// Real-time scheduling and deadlines.
    pub realtime: RealtimeSection,
    /// Status publication.
    pub status: StatusSection,
    /// Logging.
    pub logging: LoggingSection,
    /// The flight recorder.
    pub recorder: RecorderSection,
}

/// Which clock the loop's sample deadline is counted on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum DeadlineClock {
    /// This machine's monotonic clock (default; the only choice for real hardware): no sample
    /// within `deadline_periods` periods is a miss, answered with zero twist.
    #[default]
    Monotonic,
    /// The driver's time stamps (a lockstep simulation, whose time stands still while it
    /// holds): the loop waits for the next sample however long it takes on this machine's
    /// clock, so a slow or loaded machine cannot change a run. Never for real hardware, whose
    /// time does not stop.
    Driver,
}

/// How the real-time loop waits for its next sample (`realtime.wait`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum WaitMode {
    /// Block on the sample's event until the deadline: the most robust tail, the slowest
    /// median (the event floor of docs/BENCHMARKS.md, section 2).
    Event,
    /// Sleep on the clock until `wake_lead_us` before the sample is due, poll until as long
    /// after, then block on the event: the fastest median, but a sample that comes before the
    /// loop wakes waits for it (a driver that was late once and on time again).
    Predictive,
    /// As `predictive`, but the wait before the sample is due is on the sample's event with that
    /// timeout, so a sample that comes early wakes the loop at once (default: the predictive
    /// median and no tail beyond the event wait's; docs/BENCHMARKS.md).
    #[default]
    Hybrid,
    /// Poll the subscriber until the deadline: the lowest latency, a whole core kept busy.
    Spin,
}

impl WaitMode {
    /// Every mode, in the order of the docs.
    pub const ALL: [Self; 4] = [Self::Event, Self::Predictive, Self::Hybrid, Self::Spin];

    /// The mode's name in the configuration (`realtime.wait`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Event => "event",
            Self::Predictive => "predictive",
            Self::Hybrid => "hybrid",
            Self::Spin => "spin",
        }
    }
}

impl std::str::FromStr for WaitMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Self::ALL.iter().map(|m| m.as_str()).collect();
                format!("unknown wait mode {s:?}; one of {}", names.join(", "))
            })
    }
}

/// What the flight recorder keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum RecorderMode {
    /// Nothing recorded (default).
    #[default]
    Off,
    /// Every cycle, into rotating files of at most `max_file_mb`, the oldest deleted beyond
    /// `max_files`.
    Continuous,
    /// The last `ring_seconds` in memory, written to a file on a fault or on `tactilectl record
    /// dump`.
    Ring,
}

/// `[recorder]`: the flight recorder (daemon/README.md, "Flight recorder").
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderSection {
    /// Off, continuous or ring.
    pub mode: RecorderMode,
    /// Directory of the recordings (created if missing).
    pub dir: PathBuf,
    /// Continuous: a file is closed and the next begun at the first keyframe after it reaches
    /// this size (MiB).
    #[schemars(range(min = 1, max = 65_536), extend("unit" = "MiB"))]
    pub max_file_mb: u32,
    /// Files of this run kept (continuous files, or ring dumps); the oldest are deleted.
    #[schemars(range(min = 1, max = 100_000))]
    pub max_files: u32,
    /// Ring: seconds kept in memory (at least; from the keyframe before them).
    #[schemars(range(min = 1, max = 3_600), extend("unit" = "s"))]
    pub ring_seconds: u32,
    /// Ring: dump when the servo enters the fault state (at most once per `ring_seconds`).
    pub dump_on_fault: bool,
    /// A keyframe (the loop's whole state, where a replay can start) every this many cycles.
    #[schemars(range(min = 1, max = 1_000_000), extend("unit" = "cycles"))]
    pub keyframe_every: u32,
    /// Records the queue from the loop to the writer holds; when it is full, records are
    /// dropped and counted, the loop is never delayed.
    #[schemars(range(min = 16, max = 1 << 20), extend("unit" = "records"))]
    pub queue: u32,
}

impl Default for RecorderSection {
    fn default() -> Self {
        Self {
            mode: RecorderMode::Off,
            dir: PathBuf::from("/var/lib/tactiled/flight"),
            max_file_mb: 64,
            max_files: 16,
            ring_seconds: 30,
            dump_on_fault: true,
            keyframe_every: 100,
            queue: 512,
        }
    }
}

/// `[model]`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ModelSection {
    /// Model file loaded at start-up; none: wait for `tactilectl model load` or a publish.
    pub path: Option<PathBuf>,
    /// Inverse dynamics to use instead of the model's own (`NJ`, `LL`, `NG`).
    pub inverse_dynamics: Option<Method>,
}

/// `[servo]`: limits enforced whatever the model or target says. The servo's own tuning is
/// `tactile_core::servo::ServoTuning`, embedded here as it is defined there.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ServoSection {
    /// Speed and acceleration limits, dead-band and the weights of the inverse dynamics.
    #[serde(flatten)]
    pub tuning: ServoTuning,
    /// Off-contact samples averaged by a calibration.
    #[schemars(range(min = 1, max = 100_000))]
    pub calibration_samples: u32,
    /// Targets outside the model's latent range widened by this fraction of its span are refused.
    #[schemars(range(min = 0.0, max = 10.0), extend("unit" = "fraction of the latent span"))]
    pub target_range_margin: f64,
    /// Largest `max |R^T R - I|` accepted in a robot state's `R_e`.
    #[schemars(range(max = 0.1), extend("exclusiveMinimum" = 0.0))]
    pub max_rotation_error: f64,
    /// Re-tare the offsets by itself while the finger is off contact (`tactile_core::watch`):
    /// follows a sensor's baselines as it warms, never while in contact.
    pub auto_tare: bool,
    /// Off-contact samples averaged by each automatic re-tare.
    #[schemars(range(min = 1, max = 100_000))]
    pub auto_tare_samples: u32,
    /// Watch for failed electrodes (stuck, at the rail, far noisier than the others), report
    /// them and servo without them (their readings filled in by the model's auto-encoder).
    pub electrode_watch: bool,
    /// The keys of `[servo]` the configuration file sets (filled in by [`crate::parse`]): a
    /// setting the file sets wins over the model's derived one.
    #[serde(skip)]
    #[schemars(skip)]
    pub set_by_file: Vec<String>,
}

/// Equal settings, whichever keys the file spelt out ([`ServoSection::set_by_file`]).
impl PartialEq for ServoSection {
    fn eq(&self, other: &Self) -> bool {
        self.tuning == other.tuning
            && self.calibration_samples == other.calibration_samples
            && self.target_range_margin == other.target_range_margin
            && self.max_rotation_error == other.max_rotation_error
            && self.auto_tare == other.auto_tare
            && self.auto_tare_samples == other.auto_tare_samples
            && self.electrode_watch == other.electrode_watch
    }
}

/// Where a servo setting in force comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SettingSource {
    /// The daemon's configuration file sets it.
    Configuration,
    /// The model's metadata (derived by the trainer from the demonstrations).
    Model,
    /// Neither: the built-in default.
    Default,
}

impl SettingSource {
    /// Lower-case name, for messages.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Configuration => "the configuration",
            Self::Model => "the model (derived from its demonstrations)",
            Self::Default => "the default",
        }
    }
}

impl Default for ServoSection {
    fn default() -> Self {
        Self {
            tuning: ServoTuning::default(),
            calibration_samples: 100,
            target_range_margin: 0.25,
            max_rotation_error: 1e-3,
            auto_tare: true,
            auto_tare_samples: 50,
            electrode_watch: true,
            set_by_file: Vec::new(),
        }
    }
}

impl ServoSection {
    /// The servo step's parameters for a tactile period.
    pub fn params(&self, period_s: f64, method: Option<Method>) -> ServoParams {
        ServoParams {
            period_s,
            method,
            tuning: self.tuning,
        }
    }

    /// The parameters with the settings a model derived from its demonstrations (`model`)
    /// where the configuration file does not set them, and where `action_scale` comes from.
    pub fn params_for(
        &self,
        period_s: f64,
        method: Option<Method>,
        model: Option<&ServoFromData>,
    ) -> (ServoParams, SettingSource) {
        let mut p = self.params(period_s, method);
        let source = if self.set_by_file.iter().any(|k| k == "action_scale") {
            SettingSource::Configuration
        } else if let Some(m) = model {
            p.tuning.action_scale = m.action_scale;
            SettingSource::Model
        } else {
            SettingSource::Default
        };
        (p, source)
    }
}

/// `[realtime]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeSection {
    /// The tactile rate the driver publishes at (Hz). The shipped models are learned from 100 Hz
    /// demonstrations, and the simulator publishes at 100 Hz; other rates are for drivers that
    /// publish faster and for benchmarks of the loop (`tactile-bench latency --rate 1000`).
    #[schemars(range(min = 10, max = 2000), extend("unit" = "Hz"))]
    pub rate_hz: u32,
    /// Ask for SCHED_FIFO (a warning, not an error, when the system refuses).
    pub sched_fifo: bool,
    /// SCHED_FIFO priority.
    #[schemars(range(min = 1, max = 99))]
    pub priority: u8,
    /// CPU to pin the loop thread to; none: not pinned.
    #[schemars(range(min = 0, max = 1023))]
    pub cpu: Option<u16>,
    /// `mlockall` the process.
    pub lock_memory: bool,
    /// A sample or robot state later than this many periods is a deadline miss.
    #[schemars(range(min = 1.0, max = 10.0), extend("unit" = "tactile periods"))]
    pub deadline_periods: f64,
    /// How the loop waits for its next sample: `event`, `predictive`, `hybrid` or `spin`.
    pub wait: WaitMode,
    /// `predictive` and `hybrid`: wake this long before a sample is due, then poll until as long
    /// after (µs); 0: wait on the event only.
    #[schemars(range(min = 0, max = 9_000), extend("unit" = "µs"))]
    pub wake_lead_us: u32,
    /// The clock of the sample deadline: `monotonic` (real hardware) or `driver` (lockstep
    /// simulation only).
    pub clock: DeadlineClock,
    /// The loop disables servoing (zero twist, fault / control thread not answering) when the
    /// control thread has not turned for this long (ms), so a stuck control thread cannot
    /// leave the arm moving with no way to stop it.
    #[schemars(range(min = 100, max = 60_000), extend("unit" = "ms"))]
    pub control_timeout_ms: u32,
}

impl Default for RealtimeSection {
    fn default() -> Self {
        Self {
            // tactile_ipc::TACTILE_RATE_HZ (config does not depend on ipc).
            rate_hz: 100,
            sched_fifo: true,
            priority: 80,
            cpu: None,
            lock_memory: true,
            deadline_periods: 1.5,
            // tactile-bench latency at 100 Hz on the 2-core VM: 150 µs keeps the loop under 5 % of
            // a core with the median of 300 (docs/EXPERIMENTS.md, the predictive wake).
            wait: WaitMode::Hybrid,
            wake_lead_us: 150,
            clock: DeadlineClock::Monotonic,
            control_timeout_ms: 1000,
        }
    }
}

/// `[status]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct StatusSection {
    /// Publish a status every this many cycles.
    #[schemars(range(min = 1, max = 1000), extend("unit" = "cycles"))]
    pub every_cycles: u32,
}

impl Default for StatusSection {
    fn default() -> Self {
        Self { every_cycles: 1 }
    }
}

/// Log verbosity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum LogLevel {
    /// Errors only.
    Error,
    /// And warnings.
    Warn,
    /// And information (default).
    #[default]
    Info,
    /// And debugging.
    Debug,
    /// Everything.
    Trace,
}

/// `[logging]`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LoggingSection {
    /// Verbosity (`RUST_LOG` overrides it).
    pub level: LogLevel,
}

impl Config for DaemonConfig {
    const PROCESS: &'static str = "daemon";

    /// A flattened table loses the key of a value of the wrong type (toml reports the table):
    /// the tuning of `[servo]` is read once more on its own to name the key.
    fn refine(text: &str) -> Option<toml::de::Error> {
        #[derive(Deserialize)]
        struct Probe {
            #[serde(default)]
            #[allow(dead_code)] // read only for its errors
            servo: Option<ServoTuning>,
        }
        toml::from_str::<Probe>(text).err()
    }

    fn note_text(&mut self, text: &str) {
        self.servo.set_by_file = text
            .parse::<toml::Table>()
            .ok()
            .and_then(|t| t.get("servo").and_then(|s| s.as_table()).cloned())
            .map(|s| s.keys().cloned().collect())
            .unwrap_or_default();
    }

    fn keys_of(table: &str) -> Option<Vec<String>> {
        (table == "servo").then(|| {
            let schema = schemars::schema_for!(ServoSection);
            let props = schema.get("properties").and_then(|p| p.as_object());
            props.into_iter().flat_map(|p| p.keys().cloned()).collect()
        })
    }

    fn check(&self, c: &mut Check) {
        self.ipc.check(c);
        let r = &self.realtime;
        let rec = &self.recorder;
        c.require(
            "recorder.dir",
            rec.mode == RecorderMode::Off || !rec.dir.as_os_str().is_empty(),
            rec.dir.display(),
            "a directory for the recordings",
        );
        if let Some(period_us) = 1_000_000u32.checked_div(r.rate_hz) {
            c.require(
                "realtime.wake_lead_us",
                r.wake_lead_us < period_us,
                r.wake_lead_us,
                format!("less than the tactile period, {period_us} µs at realtime.rate_hz"),
            );
        }
        if let Some(p) = &self.model.path {
            c.require(
                "model.path",
                !p.as_os_str().is_empty(),
                "\"\"",
                "a path to a model file, or no key at all",
            );
        }
    }
}
