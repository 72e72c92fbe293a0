//! `tactile-train`'s configuration.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use tactile_core::dynamics::DynamicsKind;
use tactile_core::dynamics::Method;
use tactile_core::model::MAX_STEP_SAMPLES;

use crate::{Check, Config, IpcSection};

/// `tactile-train`'s configuration file.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrainerConfig {
    /// Services.
    pub ipc: IpcSection,
    /// Preprocessing.
    pub data: DataSection,
    /// Geodesic distances.
    pub geodesic: GeodesicSection,
    /// Training.
    pub training: TrainingSection,
}

/// How recordings are low-pass filtered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FilterMode {
    /// Forward-backward, no lag (default).
    #[default]
    ZeroPhase,
    /// Forward only, as the live loop filters.
    Causal,
}

/// `[data]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct DataSection {
    /// Model steps (samples) of the training tuples.
    #[schemars(inner(range(min = 1, max = MAX_STEP_SAMPLES)), extend("unit" = "samples"))]
    pub step_samples: Vec<u32>,
    /// Model step the servo runs at (samples).
    #[schemars(range(min = 1, max = MAX_STEP_SAMPLES), extend("unit" = "samples"))]
    pub servo_step_samples: u32,
    /// Low-pass filtering of recordings.
    pub filter: FilterMode,
    /// Cutoff of the low-pass (Hz).
    #[schemars(range(max = 49.0), extend("exclusiveMinimum" = 0.0, "unit" = "Hz, below the 50 Hz Nyquist frequency"))]
    pub cutoff_hz: f64,
    /// Pressure `p` below which a sample is off contact (counts).
    #[schemars(range(min = 0.0, max = 4095.0), extend("unit" = "counts"))]
    pub contact_threshold: f64,
    /// Train / validation / test fractions.
    #[schemars(inner(range(min = 0.0, max = 1.0)), extend("unit" = "fractions"))]
    pub split: [f64; 3],
    /// The split's unit: blocks of this long (s) of each contact segment; 0: whole contact
    /// segments (the paper's split).
    #[schemars(range(min = 0.0, max = 3600.0), extend("unit" = "s"))]
    pub split_block_s: f64,
    /// Seed of the split.
    pub seed: u64,
}

impl Default for DataSection {
    fn default() -> Self {
        Self {
            step_samples: vec![29, 30, 31, 32, 33],
            servo_step_samples: 31,
            filter: FilterMode::ZeroPhase,
            cutoff_hz: 1.0,
            contact_threshold: 10.0,
            split: [0.85, 0.075, 0.075],
            split_block_s: 2.0,
            seed: 0,
        }
    }
}

/// `[geodesic]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct GeodesicSection {
    /// Nearest neighbours in the graph (the paper's M).
    #[schemars(range(min = 2, max = 256))]
    pub neighbours: u32,
    /// Points per geodesic matrix (the paper's N').
    #[schemars(range(min = 3, max = 100_000))]
    pub bin_size: u32,
    /// Worker threads; 0: one per core.
    #[schemars(range(min = 0, max = 1024))]
    pub threads: u32,
}

impl Default for GeodesicSection {
    fn default() -> Self {
        Self {
            neighbours: 18,
            bin_size: 2310,
            threads: 0,
        }
    }
}

/// Floating-point precision of training (the model file is always `f64`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// Single precision: about a third faster on the CPU for these small networks.
    #[default]
    F32,
    /// Double precision, as `core` computes (parity tests use it).
    F64,
}

/// How a training step is computed; both give the same losses and gradients (to rounding:
/// `trainer/tests/fused.rs`), but not the same bits, so a model is reproduced bit for bit
/// only with the backend it was trained with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// The step written out by hand (`trainer/src/fused`), several times faster.
    #[default]
    Fused,
    /// candle's autodiff: the reference the fused step is checked against.
    Candle,
}

/// `[training.weights]`: the paper's loss weights, converted to our units. The paper's
/// `w_MDS = w_CDP = 2e7` and `w_LFD = 1e8` weigh squared latent errors; our latent unit is a
/// centimetre (`training.latent_per_metre = 100`), so the same weights on squared metres are
/// `1e4` times smaller: `2e3` and `1e4`. `w_AER = 100` is unchanged (normalised readings).
/// `w_MDS` is five times that, `1e4`: at `2e3` the MDS NMSE stayed at 0.030 after 200,000
/// iterations, above the paper's 0.02 (trainer/README.md).
/// `w_ID` is `100`, not the paper's `1e7`: our `L_ID` is a mean of `O(1)` terms, and `1e7`
/// would leave `L_LFD` no say (the paper asks for weights that make the terms comparable).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LossWeights {
    /// `w_AER`.
    #[schemars(range(min = 0.0, max = 1e12))]
    pub aer: f64,
    /// `w_MDS`.
    #[schemars(range(min = 0.0, max = 1e12))]
    pub mds: f64,
    /// `w_CDP`.
    #[schemars(range(min = 0.0, max = 1e12))]
    pub cdp: f64,
    /// `w_LFD`.
    #[schemars(range(min = 0.0, max = 1e12))]
    pub lfd: f64,
    /// `w_ID`.
    #[schemars(range(min = 0.0, max = 1e12))]
    pub id: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            aer: 100.0,
            mds: 1e4,
            cdp: 2e3,
            lfd: 1e4,
            id: 100.0,
        }
    }
}

/// `[training]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrainingSection {
    /// Latent dynamics variant.
    pub dynamics: DynamicsKind,
    /// Inverse dynamics trained through `L_ID` and written as the model's default.
    pub inverse_dynamics: Method,
    /// Iterations.
    #[schemars(range(min = 1, max = 100_000_000))]
    pub iterations: u64,
    /// Batch size.
    #[schemars(range(min = 2, max = 65_536))]
    pub batch_size: u32,
    /// Chained prediction steps (`C_train`).
    #[schemars(range(min = 1, max = 16))]
    pub chain: u32,
    /// RMSProp learning rate of both optimizers.
    #[schemars(range(max = 1.0), extend("exclusiveMinimum" = 0.0))]
    pub learning_rate: f64,
    /// Learning rate at the last iteration: the rate decays exponentially from
    /// `learning_rate` to this over `iterations` (0 or equal: constant).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub final_learning_rate: f64,
    /// RMSProp decay.
    #[schemars(range(max = 0.999_999), extend("exclusiveMinimum" = 0.0))]
    pub rmsprop_decay: f64,
    /// `beta` of the inverse dynamics.
    #[schemars(range(min = 0.0, max = 1e3))]
    pub beta: f64,
    /// Impose latent structure (`L_MDS`, `L_CDP`).
    pub lat_struct: bool,
    /// Train through `L_ID`.
    pub id_loss: bool,
    /// Seed of initialisation and batches (of the first candidate; the others' are derived
    /// from it).
    pub seed: u64,
    /// Models trained, each from its own seed, of which the one with the best servo agreement
    /// on the held-out demonstrations is kept (`tactile_trainer::validation`); 1: one model,
    /// as the paper trains.
    #[schemars(range(min = 1, max = 64))]
    pub candidates: u32,
    /// When the best of the `candidates` scores under the warning level of the servo
    /// agreement (`tactile_core::model::TRUSTED_AGREEMENT`), this many more are trained, and
    /// the best of all is kept; 0: never.
    #[schemars(range(min = 0, max = 64))]
    pub extra_candidates: u32,
    /// Candidates trained at once (threads, each runs one); 0: one per core.
    #[schemars(range(min = 0, max = 1024))]
    pub jobs: u32,
    /// Precision of the training computation.
    pub precision: Precision,
    /// How the step is computed.
    pub backend: Backend,
    /// Write a checkpoint every this many iterations; 0: only at the end.
    #[schemars(range(min = 0, max = 100_000_000), extend("unit" = "iterations"))]
    pub checkpoint_every: u64,
    /// Latent x-y units per metre of skin geodesic (100: the latent x-y is in centimetres,
    /// so latent states are of order one, which suits RMSProp's absolute step sizes).
    #[schemars(range(max = 1e6), extend("exclusiveMinimum" = 0.0, "unit" = "latent units per metre"))]
    pub latent_per_metre: f64,
    /// Latent units per pressure count: `L_CDP` pulls the latent z toward
    /// `p * latent_pressure_scale`, so that pressure and the x-y geodesics have comparable
    /// ranges (1e-2: 100 counts, a firm touch, is one latent unit, as 1 cm of skin is).
    #[schemars(range(max = 1.0), extend("exclusiveMinimum" = 0.0, "unit" = "latent units per count"))]
    pub latent_pressure_scale: f64,
    /// Tuples whose demonstrated action `a_t` is shorter than this (m/s and rad/s together)
    /// have no direction and are left out of `L_ID`.
    #[schemars(range(min = 0.0, max = 10.0))]
    pub min_action_norm: f64,
    /// Loss weights.
    pub weights: LossWeights,
}

impl Default for TrainingSection {
    fn default() -> Self {
        Self {
            dynamics: DynamicsKind::NonLinear,
            inverse_dynamics: Method::NeuralJacobian,
            iterations: 200_000,
            batch_size: 128,
            chain: 2,
            learning_rate: 1e-3,
            final_learning_rate: 1e-5,
            rmsprop_decay: 0.9,
            beta: 0.1,
            lat_struct: true,
            id_loss: true,
            seed: 0,
            candidates: 3,
            extra_candidates: 3,
            jobs: 0,
            precision: Precision::default(),
            backend: Backend::default(),
            checkpoint_every: 10_000,
            latent_per_metre: 100.0,
            latent_pressure_scale: 1e-2,
            min_action_norm: 1e-4,
            weights: LossWeights::default(),
        }
    }
}

impl Config for TrainerConfig {
    const PROCESS: &'static str = "trainer";

    fn check(&self, c: &mut Check) {
        self.ipc.check(c);
        let d = &self.data;
        c.require(
            "data.step_samples",
            !d.step_samples.is_empty(),
            "[]",
            format!("a non-empty list of steps, each 1..={MAX_STEP_SAMPLES} samples"),
        );
        let sum: f64 = d.split.iter().sum();
        c.require(
            "data.split",
            d.split[0] > 0.0 && (sum - 1.0).abs() < 1e-9,
            format!("{:?}", d.split),
            "three fractions in [0, 1], training > 0, adding up to 1",
        );
        let g = &self.geodesic;
        c.require(
            "geodesic.bin_size",
            g.bin_size > g.neighbours,
            g.bin_size,
            format!("more than geodesic.neighbours ({})", g.neighbours),
        );
        let t = &self.training;
        let kind: DynamicsKind = t.dynamics;
        let method: Method = t.inverse_dynamics;
        c.require(
            "training.inverse_dynamics",
            method.dynamics() == kind,
            method,
            format!("a method for {kind} dynamics ({})", kind.method_names()),
        );
        c.require(
            "training.final_learning_rate",
            t.final_learning_rate <= t.learning_rate,
            t.final_learning_rate,
            "0 <= value <= training.learning_rate",
        );
    }
}
