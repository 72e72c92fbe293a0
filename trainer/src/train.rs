//! The training loop of the paper (section III, IV-A): two RMSProp optimizers over
//! `L_totalAE = w_AER L_AER + w_MDS L_MDS + w_CDP L_CDP` (encoder and decoder) and
//! `L_totalDyn = w_LFD L_LFD + w_ID L_ID` (the dynamics network), batch normalisation, chained
//! predictions, checkpoints that resume bit for bit, and the export to `core`'s model file.
//!
//! # One iteration
//!
//! Three batches of `batch_size` are drawn (from a generator seeded by the training seed and
//! the iteration number, so a resumed run draws what an uninterrupted one would):
//!
//! - AE samples `s` (training split, in contact) for `L_AER` and `L_CDP`;
//! - Siamese pairs `(s_a, s_b)` from one geodesic bin (both in the training split) for `L_MDS`;
//! - tuples `(s_{t-1}, a_{t-1}, s_t, a_t, s_{t+1})` for `L_LFD` and `L_ID`.
//!
//! The AE and Siamese readings go through the encoder as one batch (so batch normalisation sees
//! one batch). The tuples' latent states are encoded in eval mode (running statistics, which is
//! what `core` computes at run time) and detached: `L_totalDyn` trains the dynamics network
//! only, as the paper's two optimizers do.
//!
//! # Losses (means over the batch, not sums: the weights then do not depend on the batch size)
//!
//! - `L_AER = mean ||f_dec(f_enc(s)) - s||^2` on normalised readings;
//! - `L_MDS = mean (||z_a,xy - z_b,xy|| - g_ab)^2`, `g` the approximate geodesic in latent
//!   units (`latent_per_metre` per metre: centimetres by default);
//! - `L_CDP = mean (z_z - p * latent_pressure_scale)^2`;
//! - `L_LFD = mean (||ẑ_t - z_t||^2 + ||ẑ_{t+1} - z_{t+1}||^2)`, with `ẑ_t = f(z_{t-1}, a_{t-1})`
//!   and `ẑ_{t+1} = f(ẑ_t, a_t)` (`C_train = 2`: the second prediction starts from the first);
//! - `L_ID = mean ||a_ID / ||a_ID|| - a_t / ||a_t|| ||^2` with
//!   `a_ID = f_id(z_T = z_{t+1}, z_t, z_{t-1}, a_{t-1})` by NJ (NL dynamics) or LL, over tuples
//!   whose `||a_t||` is at least `min_action_norm`.
//!
//! The 3 x 3 system of the inverse dynamics is symmetric positive definite; candle has no
//! batched solve, so it is inverted by its adjugate ([`least_effort_actions`]).
//!
//! # Weights
//!
//! Latent units are centimetres of skin (x-y) and hundreds of counts (pressure): latent states
//! of order one, which RMSProp's absolute step sizes need (in metres, a learning rate of 1e-3
//! jitters the dynamics by more than the motion it should predict). The paper's weights on
//! squared latent errors are converted to these units (`w_MDS = w_CDP = 2e3`, `w_LFD = 1e4`,
//! i.e. `2e7` and `1e8` per square metre), and `w_MDS` then raised to `1e4` to reach the
//! paper's MDS NMSE; `w_AER = 100` is the paper's. Its `w_ID = 1e7` is
//! not: our `L_ID` is a mean of `O(1)` terms and would drown `L_LFD`; `w_ID = 100` makes the
//! two comparable, as the paper asks (see `tactile_config::LossWeights`).
//!
//! # RMSProp
//!
//! Not in candle; written here on the host (`v = rho v + (1 - rho) g^2`,
//! `w -= lr g / (sqrt(v) + eps)`): the state is plain `f64` vectors, never part of a graph, so
//! nothing grows from step to step, and checkpoints store it as it is.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, bail};
use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactile_config::TrainingSection;
use tactile_core::dynamics::DynamicsKind;
use tactile_core::model::{Model, ModelMeta};
use tactile_core::network::InputNormalization;
use tactile_core::{ACTION_DIM, LATENT_DIM, N_ELECTRODES, Reading};

use crate::fused::kernels::Real;
use crate::fused::{BatchView, Fused, NORM_EPS, RMSPROP_EPS};
use crate::geodesic::Bin;
use crate::nets::{BatchNormConfig, Decoder, Dynamics, Networks};
use crate::preprocess::{Dataset, Split, Tuple};

/// Smallest per-electrode scale of the input normalisation (counts): an electrode that never
/// moves is not blown up.
const MIN_SCALE: f64 = 1.0;

/// What training reads, gathered once from a dataset and its geodesic bins.
#[derive(Debug, Clone)]
pub struct TrainingData {
    /// Input normalisation (mean and standard deviation of the training split's contact
    /// readings).
    pub norm: InputNormalization,
    /// Normalised readings of every sample of the dataset (same indices).
    pub x: Vec<[f64; N_ELECTRODES]>,
    /// `L_CDP`'s target for every sample.
    pub pressure_target: Vec<f64>,
    /// Training-split contact samples.
    pub train_samples: Vec<usize>,
    /// Training-split tuples.
    pub train_tuples: Vec<Tuple>,
    /// Geodesic bins; their `indices` are sample indices.
    pub bins: Vec<Bin>,
    /// For each bin, the positions (within the bin) of its training-split samples.
    pub bin_train: Vec<Vec<u32>>,
    /// Cumulative number of training pairs of the bins (to draw a bin by its share).
    bin_cumulative: Vec<f64>,
    /// Sampling rate (Hz), for `dt`.
    pub sample_rate_hz: f64,
    /// Latent x-y units per metre of geodesic.
    pub latent_per_metre: f64,
}

impl TrainingData {
    /// Gather what training needs. `bins` must index `data.samples` (map the geodesic bins'
    /// point indices to sample indices first).
    pub fn new(
        data: &Dataset,
        bins: Vec<Bin>,
        cfg: &TrainingSection,
        sample_rate_hz: f64,
    ) -> anyhow::Result<Self> {
        let train_samples = data.contact_samples(Split::Train);
        if train_samples.len() < 2 {
            bail!(
                "the training split has {} contact samples; at least 2 are needed",
                train_samples.len()
            );
        }
        let train_tuples: Vec<Tuple> = data.tuples_of(Split::Train).into_iter().copied().collect();
        if train_tuples.len() < 2 {
            bail!(
                "the training split has {} tuples; at least 2 are needed (longer contact \
                 segments, or shorter data.step_samples)",
                train_tuples.len()
            );
        }
        let norm = normalization(data, &train_samples);
        let x = data
            .samples
            .iter()
            .map(|s| {
                let r = norm.apply(&Reading::from_column_slice(&s.reading));
                let mut out = [0.0; N_ELECTRODES];
                out.copy_from_slice(r.as_slice());
                out
            })
            .collect();
        let pressure_target = data
            .samples
            .iter()
            .map(|s| s.pressure * cfg.latent_pressure_scale)
            .collect();
        let is_train: Vec<bool> = {
            let mut v = vec![false; data.samples.len()];
            for &i in &train_samples {
                v[i] = true;
            }
            v
        };
        let mut bin_train = Vec::with_capacity(bins.len());
        let mut bin_cumulative = Vec::with_capacity(bins.len());
        let mut total = 0.0;
        for (b, bin) in bins.iter().enumerate() {
            if let Some(&bad) = bin.indices.iter().find(|&&i| i >= data.samples.len()) {
                bail!(
                    "geodesic bin {b} names sample {bad}, past the {} samples",
                    data.samples.len()
                );
            }
            let members: Vec<u32> = bin
                .indices
                .iter()
                .enumerate()
                .filter(|&(_, &i)| is_train[i])
                .map(|(k, _)| k as u32)
                .collect();
            let n = members.len() as f64;
            total += n * (n - 1.0).max(0.0);
            bin_cumulative.push(total);
            bin_train.push(members);
        }
        if cfg.lat_struct && total <= 0.0 {
            bail!(
                "no geodesic bin holds two training samples, so L_MDS has no pairs: use a larger \
                 recording, a larger geodesic.bin_size, or --no-lat-struct"
            );
        }
        Ok(Self {
            norm,
            x,
            pressure_target,
            train_samples,
            train_tuples,
            bins,
            bin_train,
            bin_cumulative,
            sample_rate_hz,
            latent_per_metre: cfg.latent_per_metre,
        })
    }
}

/// Mean and standard deviation per electrode of the given samples' readings.
fn normalization(data: &Dataset, samples: &[usize]) -> InputNormalization {
    let n = samples.len().max(1) as f64;
    let mut mean = Reading::zeros();
    for &i in samples {
        mean += Reading::from_column_slice(&data.samples[i].reading);
    }
    mean /= n;
    let mut var = Reading::zeros();
    for &i in samples {
        let d = Reading::from_column_slice(&data.samples[i].reading) - mean;
        var += d.component_mul(&d);
    }
    var /= n;
    InputNormalization {
        mean,
        scale: var.map(|v| v.sqrt().max(MIN_SCALE)),
    }
}

/// The losses of one iteration (unweighted) and the two weighted totals.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Losses {
    /// `L_AER`.
    pub aer: f64,
    /// `L_MDS` (0 without latent structure).
    pub mds: f64,
    /// `L_CDP` (0 without latent structure).
    pub cdp: f64,
    /// `L_LFD`.
    pub lfd: f64,
    /// `L_ID` (0 without the ID loss).
    pub id: f64,
    /// `L_totalAE`.
    pub total_ae: f64,
    /// `L_totalDyn`.
    pub total_dyn: f64,
}

impl Losses {
    /// The first loss that is not finite, by name.
    pub fn non_finite(&self) -> Option<&'static str> {
        [
            ("L_AER", self.aer),
            ("L_MDS", self.mds),
            ("L_CDP", self.cdp),
            ("L_LFD", self.lfd),
            ("L_ID", self.id),
        ]
        .into_iter()
        .find(|(_, v)| !v.is_finite())
        .map(|(n, _)| n)
    }

    /// `self * (1 - k) + other * k`, for running averages.
    pub fn blend(&self, other: &Self, k: f64) -> Self {
        let m = |a: f64, b: f64| a * (1.0 - k) + b * k;
        Self {
            aer: m(self.aer, other.aer),
            mds: m(self.mds, other.mds),
            cdp: m(self.cdp, other.cdp),
            lfd: m(self.lfd, other.lfd),
            id: m(self.id, other.id),
            total_ae: m(self.total_ae, other.total_ae),
            total_dyn: m(self.total_dyn, other.total_dyn),
        }
    }
}

/// One RMSProp optimizer over a set of variables.
#[derive(Debug, Clone)]
struct RmsProp {
    vars: Vec<(String, Var)>,
    square_avg: Vec<Vec<f64>>,
}

impl RmsProp {
    fn new(vars: Vec<(String, Var)>) -> Self {
        let square_avg = vars
            .iter()
            .map(|(_, v)| vec![0.0; v.elem_count()])
            .collect();
        Self { vars, square_avg }
    }

    fn step(&mut self, grads: &GradStore, lr: f64, decay: f64) -> candle_core::Result<()> {
        for ((_, var), avg) in self.vars.iter().zip(&mut self.square_avg) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = g.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?;
            let mut w = var
                .as_tensor()
                .flatten_all()?
                .to_dtype(DType::F64)?
                .to_vec1::<f64>()?;
            for ((w, g), v) in w.iter_mut().zip(&g).zip(avg.iter_mut()) {
                *v = decay * *v + (1.0 - decay) * g * g;
                *w -= lr * g / (v.sqrt() + RMSPROP_EPS);
            }
            var.set(&Tensor::from_vec(w, var.shape(), var.device())?.to_dtype(var.dtype())?)?;
        }
        Ok(())
    }
}

/// The fused step ([`crate::fused`]) in the training precision.
#[derive(Debug)]
enum FusedStep {
    F32(Box<Fused<f32>>),
    F64(Box<Fused<f64>>),
}

/// Values of a fused step's tensors by name: parameters, running statistics, RMSProp state.
#[derive(Debug, Default)]
struct FusedValues {
    params: Vec<(String, Vec<f64>)>,
    stats: Vec<(String, Vec<f64>)>,
    square_avg: Vec<(String, Vec<f64>)>,
}

fn fused_values<T: Real>(f: &Fused<T>) -> FusedValues {
    let nets = f.nets();
    let take = |segs: Vec<(usize, crate::fused::mlp::Segment)>, of: &dyn Fn(usize) -> Vec<f64>| {
        segs.into_iter()
            .map(|(k, s)| {
                let all = of(k);
                (s.name.clone(), all[s.offset..s.offset + s.size()].to_vec())
            })
            .collect()
    };
    FusedValues {
        params: take(f.param_segments(), &|k| {
            nets[k].params.iter().map(|v| v.f64()).collect()
        }),
        stats: take(f.stat_segments(), &|k| {
            nets[k].stats.iter().map(|v| v.f64()).collect()
        }),
        square_avg: take(f.param_segments(), &|k| f.square_avg[k].clone()),
    }
}

/// Set a fused step's tensors from `get` (by name); a name it does not know is an error.
fn set_fused<T: Real>(
    f: &mut Fused<T>,
    get: &dyn Fn(&str, Which) -> anyhow::Result<Vec<f64>>,
) -> anyhow::Result<()> {
    for (k, seg) in f.param_segments() {
        let v = get(&seg.name, Which::Param)?;
        let a = get(&seg.name, Which::SquareAvg)?;
        if v.len() != seg.size() || a.len() != seg.size() {
            bail!("{}: {} values, expected {}", seg.name, v.len(), seg.size());
        }
        let r = seg.offset..seg.offset + seg.size();
        for (d, s) in f.nets_mut()[k].params[r.clone()].iter_mut().zip(&v) {
            *d = T::of(*s);
        }
        f.square_avg[k][r].copy_from_slice(&a);
    }
    for (k, seg) in f.stat_segments() {
        let v = get(&seg.name, Which::Stat)?;
        if v.len() != seg.size() {
            bail!("{}: {} values, expected {}", seg.name, v.len(), seg.size());
        }
        for (d, s) in f.nets_mut()[k].stats[seg.offset..seg.offset + seg.size()]
            .iter_mut()
            .zip(&v)
        {
            *d = T::of(*s);
        }
    }
    Ok(())
}

/// Which of a tensor's values [`set_fused`] asks for.
#[derive(Debug, Clone, Copy)]
enum Which {
    Param,
    Stat,
    SquareAvg,
}

impl FusedStep {
    fn compute(&mut self, cfg: &TrainingSection, b: &BatchView<'_>) -> crate::fused::StepLosses {
        match self {
            Self::F32(f) => f.compute(cfg, b),
            Self::F64(f) => f.compute(cfg, b),
        }
    }

    fn rmsprop(&mut self, lr: f64, decay: f64) {
        match self {
            Self::F32(f) => f.rmsprop(lr, decay),
            Self::F64(f) => f.rmsprop(lr, decay),
        }
    }

    fn values(&self) -> FusedValues {
        match self {
            Self::F32(f) => fused_values(f),
            Self::F64(f) => fused_values(f),
        }
    }

    fn set(&mut self, get: &dyn Fn(&str, Which) -> anyhow::Result<Vec<f64>>) -> anyhow::Result<()> {
        match self {
            Self::F32(f) => set_fused(f, get),
            Self::F64(f) => set_fused(f, get),
        }
    }

    /// The gradients of the last step, by parameter name.
    fn gradients(&self) -> Vec<(String, Vec<f64>)> {
        fn of<T: Real>(f: &Fused<T>) -> Vec<(String, Vec<f64>)> {
            let nets = f.nets();
            f.param_segments()
                .into_iter()
                .map(|(k, s)| {
                    let g = &nets[k].grads[s.offset..s.offset + s.size()];
                    (s.name.clone(), g.iter().map(|v| v.f64()).collect())
                })
                .collect()
        }
        match self {
            Self::F32(f) => of(f),
            Self::F64(f) => of(f),
        }
    }
}

/// A training step whose loss was not finite: the run diverged (the parameters are as before the
/// step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "iteration {iteration}: {loss} is not finite (the run diverged); lower \
     training.learning_rate or check the recording"
)]
pub struct Diverged {
    /// The iteration (counted from 1).
    pub iteration: u64,
    /// The loss, by name (`L_ID`).
    pub loss: &'static str,
}

/// A parameter: name, shape and values.
pub type Parameter = (String, Vec<usize>, Vec<f64>);

/// Every parameter's gradient, by name.
pub type Gradients = Vec<(String, Vec<f64>)>;

/// Networks, optimizers and the iteration count: everything a checkpoint holds.
///
/// With the fused backend the fused step holds the parameters, running statistics and
/// RMSProp state; candle's variables are brought up to date from it when they are read
/// ([`Self::networks`], [`Self::export`], [`Self::save_checkpoint`]).
pub struct Trainer {
    cfg: TrainingSection,
    kind: DynamicsKind,
    nets: Networks,
    ae: RmsProp,
    dynamics: RmsProp,
    fused: Option<FusedStep>,
    iteration: u64,
    device: Device,
    dtype: DType,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("kind", &self.kind)
            .field("iteration", &self.iteration)
            .finish_non_exhaustive()
    }
}

/// Host buffers of one iteration's batches, row-major (what a peer implementation of the step
/// is given: `tactile-bench peers`).
#[derive(Debug, Clone)]
pub struct Batch {
    /// Encoder inputs of `L_totalAE` (normalised readings, 19 per row): AE rows, then (latent
    /// structure) MDS a rows and MDS b rows.
    pub x: Vec<f64>,
    /// Tuple rows t-1, t, t+1.
    pub x_tuples: Vec<f64>,
    /// The AE rows again (the reconstruction targets).
    pub x_ae: Vec<f64>,
    /// `L_CDP`'s targets.
    pub p: Vec<f64>,
    /// `L_MDS`'s latent distances.
    pub g: Vec<f64>,
    /// `a_{t-1}`, 6 per tuple.
    pub a_prev: Vec<f64>,
    /// `a_t`.
    pub a_t: Vec<f64>,
    /// `a_t / ||a_t||` (0 for tuples left out of `L_ID`).
    pub a_t_unit: Vec<f64>,
    /// `L_ID`'s weight of each tuple (summing to 1).
    pub id_weight: Vec<f64>,
    /// Each tuple's step (s).
    pub dt: Vec<f64>,
}

/// What `L_totalAE` needs beyond the networks: the encoder's training-mode output for the AE
/// rows, then the MDS a and b rows, and their host targets.
struct AeInputs {
    z: Tensor,
    x_ae: Vec<f64>,
    p: Vec<f64>,
    g: Vec<f64>,
}

/// What `L_totalDyn` needs: the tuples' detached latent states (rows t-1, t, t+1) and the
/// actions, targets and steps.
struct DynInputs {
    zt: Tensor,
    a_prev: Vec<f64>,
    a_t: Vec<f64>,
    a_t_unit: Vec<f64>,
    id_weight: Vec<f64>,
    dt: Vec<f64>,
}

/// `L_totalAE`'s values and gradients.
struct AePass {
    aer: f64,
    mds: f64,
    cdp: f64,
    total: f64,
    grads: GradStore,
}

/// `L_totalDyn`'s values and gradients.
struct DynPass {
    lfd: f64,
    id: f64,
    total: f64,
    grads: GradStore,
}

fn scalar(t: &Tensor) -> candle_core::Result<f64> {
    t.to_dtype(DType::F64)?.to_scalar::<f64>()
}

/// Where a step's tensors live: the device and the training precision.
#[derive(Clone, Copy)]
struct Host<'a> {
    dev: &'a Device,
    dtype: DType,
}

impl Host<'_> {
    /// A host buffer as a `shape` tensor.
    fn tensor(self, v: Vec<f64>, shape: (usize, usize)) -> candle_core::Result<Tensor> {
        Tensor::from_vec(v, shape, self.dev)?.to_dtype(self.dtype)
    }
}

/// `L_totalAE = w_AER L_AER + w_MDS L_MDS + w_CDP L_CDP`, its values and gradients.
fn ae_pass(
    cfg: &TrainingSection,
    decoder: &Decoder,
    inp: AeInputs,
    n: usize,
    host: Host<'_>,
) -> candle_core::Result<AePass> {
    let w = &cfg.weights;
    let z = inp.z;
    let z_ae = z.narrow(0, 0, n)?;
    let x_ae = host.tensor(inp.x_ae, (n, N_ELECTRODES))?;
    let recon = decoder.forward_t(&z_ae, true)?;
    let l_aer = (recon - x_ae)?.sqr()?.sum(1)?.mean(0)?;
    let mut total = l_aer.affine(w.aer, 0.0)?;
    let mut l_mds_v = 0.0;
    let mut l_cdp_v = 0.0;
    if cfg.lat_struct {
        let p = host.tensor(inp.p, (n, 1))?;
        let l_cdp = (z_ae.narrow(1, 2, 1)? - p)?.sqr()?.mean_all()?;
        let za = z.narrow(0, n, n)?.narrow(1, 0, 2)?;
        let zb = z.narrow(0, 2 * n, n)?.narrow(1, 0, 2)?;
        let g = host.tensor(inp.g, (n, 1))?;
        let d = (za - zb)?
            .sqr()?
            .sum_keepdim(1)?
            .affine(1.0, NORM_EPS)?
            .sqrt()?;
        let l_mds = (d - g)?.sqr()?.mean_all()?;
        l_mds_v = scalar(&l_mds)?;
        l_cdp_v = scalar(&l_cdp)?;
        total = ((total + l_mds.affine(w.mds, 0.0)?)? + l_cdp.affine(w.cdp, 0.0)?)?;
    }
    Ok(AePass {
        aer: scalar(&l_aer)?,
        mds: l_mds_v,
        cdp: l_cdp_v,
        total: scalar(&total)?,
        grads: total.backward()?,
    })
}

/// `L_totalDyn = w_LFD L_LFD + w_ID L_ID` on the detached latent states, its values and
/// gradients.
fn dyn_pass(
    cfg: &TrainingSection,
    dynamics: &Dynamics,
    inp: DynInputs,
    n: usize,
    host: Host<'_>,
) -> candle_core::Result<DynPass> {
    let w = &cfg.weights;
    let zt = inp.zt;
    let z0 = zt.narrow(0, 0, n)?;
    let z1 = zt.narrow(0, n, n)?;
    let z2 = zt.narrow(0, 2 * n, n)?;
    let a0 = host.tensor(inp.a_prev, (n, ACTION_DIM))?;
    let a1 = host.tensor(inp.a_t, (n, ACTION_DIM))?;
    let dt = host.tensor(inp.dt, (n, 1))?;
    let (z1_hat, a_id) = match dynamics {
        Dynamics::NonLinear(nl) => {
            let lin = nl.linearize_t(&z0, &a0, true)?;
            let z1_hat = (&z0 + lin.z_dot.broadcast_mul(&dt)?)?;
            let a_id = if cfg.id_loss {
                Some(nj_actions(&lin, &z0, &a0, &z1, &z2, &dt, cfg.beta)?)
            } else {
                None
            };
            (z1_hat, a_id)
        }
        Dynamics::LocallyLinear(ll) => {
            // One pass for z0 (prediction) and z1 (inverse dynamics).
            let both = Tensor::cat(&[&z0, &z1], 0)?;
            let m = ll.matrices_t(&both, true)?;
            let (a0m, a1m) = (m.a.narrow(0, 0, n)?, m.a.narrow(0, n, n)?);
            let (b0m, b1m) = (m.b.narrow(0, 0, n)?, m.b.narrow(0, n, n)?);
            let (c0, c1) = (m.c.narrow(0, 0, n)?, m.c.narrow(0, n, n)?);
            let z_dot = ((a0m.matmul(&z0.unsqueeze(2)?)?.squeeze(2)?
                + b0m.matmul(&a0.unsqueeze(2)?)?.squeeze(2)?)?
                + c0)?;
            let z1_hat = (&z0 + z_dot.broadcast_mul(&dt)?)?;
            let a_id = if cfg.id_loss {
                let r = (&z2 - &z1)?.broadcast_div(&dt)?;
                let r = ((r - a1m.matmul(&z1.unsqueeze(2)?)?.squeeze(2)?)? - c1)?;
                Some(least_effort_actions(&b1m, &r, &dt, cfg.beta)?)
            } else {
                None
            };
            (z1_hat, a_id)
        }
    };
    let mut l_lfd = (&z1_hat - &z1)?.sqr()?.sum(1)?.mean(0)?;
    if cfg.chain >= 2 {
        let z_dot2 = match dynamics {
            Dynamics::NonLinear(nl) => nl.z_dot_t(&z1_hat, &a1, true)?,
            Dynamics::LocallyLinear(ll) => ll.z_dot_t(&z1_hat, &a1, true)?,
        };
        let z2_hat = (&z1_hat + z_dot2.broadcast_mul(&dt)?)?;
        l_lfd = (l_lfd + (z2_hat - &z2)?.sqr()?.sum(1)?.mean(0)?)?;
    }
    let mut total = l_lfd.affine(w.lfd, 0.0)?;
    let mut l_id_v = 0.0;
    if let Some(a_id) = a_id {
        let norm = a_id.sqr()?.sum_keepdim(1)?.affine(1.0, NORM_EPS)?.sqrt()?;
        let unit = a_id.broadcast_div(&norm)?;
        let target = host.tensor(inp.a_t_unit, (n, ACTION_DIM))?;
        let weight = host.tensor(inp.id_weight, (n, 1))?;
        let l_id = ((unit - target)?.sqr()?.sum_keepdim(1)? * weight)?.sum_all()?;
        l_id_v = scalar(&l_id)?;
        total = (total + l_id.affine(w.id, 0.0)?)?;
    }
    Ok(DynPass {
        lfd: scalar(&l_lfd)?,
        id: l_id_v,
        total: scalar(&total)?,
        grads: total.backward()?,
    })
}

/// The latent-structure pairs of a batch: `n` pairs of samples of one geodesic bin (bins drawn
/// by their weight), the first rows appended to `x`, then the second rows, and their target
/// latent distances to `g`.
fn draw_pairs(
    rng: &mut ChaCha8Rng,
    data: &TrainingData,
    n: usize,
    x: &mut Vec<f64>,
    g: &mut Vec<f64>,
) {
    let total = data.bin_cumulative.last().copied().unwrap_or(0.0);
    let mut b_rows = Vec::with_capacity(n * N_ELECTRODES);
    for _ in 0..n {
        let r = rng.random_range(0.0..total);
        let b = data.bin_cumulative.partition_point(|&c| c <= r);
        let b = b.min(data.bins.len() - 1);
        let members = &data.bin_train[b];
        let ka = members[rng.random_range(0..members.len())] as usize;
        let mut kb = ka;
        while kb == ka {
            kb = members[rng.random_range(0..members.len())] as usize;
        }
        let bin = &data.bins[b];
        x.extend_from_slice(&data.x[bin.indices[ka]]);
        b_rows.extend_from_slice(&data.x[bin.indices[kb]]);
        g.push(f64::from(bin.distance(ka, kb).unwrap_or(0.0)) * data.latent_per_metre);
    }
    x.extend_from_slice(&b_rows);
}

/// The dynamics tuples of a batch, column by column.
struct TupleBatch {
    /// The readings at t-1, t and t+1.
    rows: [Vec<f64>; 3],
    a_prev: Vec<f64>,
    a_t: Vec<f64>,
    a_t_unit: Vec<f64>,
    id_weight: Vec<f64>,
    dt: Vec<f64>,
}

impl TupleBatch {
    fn with_capacity(n: usize) -> Self {
        Self {
            rows: [
                Vec::with_capacity(n * N_ELECTRODES),
                Vec::with_capacity(n * N_ELECTRODES),
                Vec::with_capacity(n * N_ELECTRODES),
            ],
            a_prev: Vec::with_capacity(n * ACTION_DIM),
            a_t: Vec::with_capacity(n * ACTION_DIM),
            a_t_unit: Vec::with_capacity(n * ACTION_DIM),
            id_weight: Vec::with_capacity(n),
            dt: Vec::with_capacity(n),
        }
    }

    /// Tuple `t`; its inverse-dynamics weight is 0 when its action is shorter than
    /// `min_action_norm` (no direction to learn from).
    fn push(&mut self, data: &TrainingData, t: &Tuple, min_action_norm: f64) {
        for (row, &i) in self.rows.iter_mut().zip(&t.index) {
            row.extend_from_slice(&data.x[i]);
        }
        self.a_prev.extend_from_slice(&t.a_prev);
        self.a_t.extend_from_slice(&t.a_t);
        let norm = t.a_t.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm >= min_action_norm && norm > 0.0 {
            self.a_t_unit.extend(t.a_t.iter().map(|v| v / norm));
            self.id_weight.push(1.0);
        } else {
            self.a_t_unit.extend([0.0; ACTION_DIM]);
            self.id_weight.push(0.0);
        }
        self.dt.push(f64::from(t.step) / data.sample_rate_hz);
    }
}

impl Trainer {
    /// Fresh networks of `cfg.dynamics`, initialised from `cfg.seed`.
    pub fn new(cfg: &TrainingSection) -> anyhow::Result<Self> {
        let device = Device::Cpu;
        let kind = DynamicsKind::from(cfg.dynamics);
        let varmap = VarMap::new();
        let dtype = match cfg.precision {
            tactile_config::Precision::F32 => DType::F32,
            tactile_config::Precision::F64 => DType::F64,
        };
        let vb = VarBuilder::from_varmap(&varmap, dtype, &device);
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let nets = Networks::new(kind, &vb, BatchNormConfig::default(), &mut rng)?;
        let mut all: Vec<(String, Var)> = varmap
            .data()
            .lock()
            .map_err(|_| anyhow::anyhow!("the variable map's lock is poisoned"))?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        all.sort_by(|a, b| a.0.cmp(&b.0));
        let (dyn_vars, ae_vars): (Vec<_>, Vec<_>) = all
            .into_iter()
            .partition(|(k, _)| k.starts_with("dynamics"));
        let mut trainer = Self {
            cfg: cfg.clone(),
            kind,
            nets,
            ae: RmsProp::new(ae_vars),
            dynamics: RmsProp::new(dyn_vars),
            fused: None,
            iteration: 0,
            device,
            dtype,
        };
        if cfg.backend == tactile_config::Backend::Fused {
            let n = cfg.batch_size as usize;
            let bn = BatchNormConfig::default();
            let mut f = match cfg.precision {
                tactile_config::Precision::F32 => {
                    FusedStep::F32(Box::new(Fused::new(kind, n, bn.eps, bn.momentum)))
                }
                tactile_config::Precision::F64 => {
                    FusedStep::F64(Box::new(Fused::new(kind, n, bn.eps, bn.momentum)))
                }
            };
            f.set(&|name, which| trainer.candle_value(name, which))?;
            trainer.fused = Some(f);
        }
        Ok(trainer)
    }

    /// candle's variable of the trainable parameter `name`.
    fn param_var(&self, name: &str) -> anyhow::Result<&Var> {
        self.ae
            .vars
            .iter()
            .chain(&self.dynamics.vars)
            .find(|(n, _)| n == name)
            .map(|(_, v)| v)
            .with_context(|| format!("no parameter {name}"))
    }

    /// A tensor's value in candle's variables (or the candle optimizers' state), by name.
    fn candle_value(&self, name: &str, which: Which) -> anyhow::Result<Vec<f64>> {
        let flat = |t: &Tensor| -> anyhow::Result<Vec<f64>> {
            Ok(t.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?)
        };
        match which {
            Which::Param => flat(self.param_var(name)?.as_tensor()),
            Which::SquareAvg => {
                for opt in [&self.ae, &self.dynamics] {
                    if let Some(k) = opt.vars.iter().position(|(n, _)| n == name) {
                        return Ok(opt.square_avg[k].clone());
                    }
                }
                bail!("no optimizer state for {name}")
            }
            Which::Stat => {
                let (_, v) = self
                    .nets
                    .buffer_vars()
                    .into_iter()
                    .find(|(n, _)| n == name)
                    .with_context(|| format!("no running statistic {name}"))?;
                flat(v.as_tensor())
            }
        }
    }

    /// Bring candle's variables up to date with the fused step's parameters and running
    /// statistics (nothing to do with the candle backend).
    fn sync_candle(&self) -> anyhow::Result<()> {
        let Some(f) = &self.fused else {
            return Ok(());
        };
        let values = f.values();
        let set = |var: &Var, v: &[f64]| -> anyhow::Result<()> {
            let t = Tensor::from_slice(v, var.shape(), &self.device)?.to_dtype(self.dtype)?;
            var.set(&t)?;
            Ok(())
        };
        for (name, v) in &values.params {
            set(self.param_var(name)?, v)?;
        }
        let buffers = self.nets.buffer_vars();
        for (name, v) in &values.stats {
            let (_, var) = buffers
                .iter()
                .find(|(n, _)| n == name)
                .with_context(|| format!("no running statistic {name}"))?;
            set(var, v)?;
        }
        Ok(())
    }

    /// The learning rate of the next iteration: exponential decay from `learning_rate` to
    /// `final_learning_rate` over `iterations`.
    pub fn learning_rate(&self) -> f64 {
        let (lr0, lr1) = (self.cfg.learning_rate, self.cfg.final_learning_rate);
        if lr1 <= 0.0 || lr1 >= lr0 || self.cfg.iterations <= 1 {
            return lr0;
        }
        let f = (self.iteration as f64 / (self.cfg.iterations - 1) as f64).min(1.0);
        lr0 * (lr1 / lr0).powf(f)
    }

    /// Iterations done so far.
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// The networks (candle's, up to date).
    ///
    /// # Errors
    ///
    /// A candle error copying the fused step's values in.
    pub fn networks(&self) -> anyhow::Result<&Networks> {
        self.sync_candle()?;
        Ok(&self.nets)
    }

    /// Every trainable parameter: name, shape and values.
    ///
    /// # Errors
    ///
    /// A candle error reading a variable.
    pub fn parameters(&self) -> anyhow::Result<Vec<Parameter>> {
        if let Some(f) = &self.fused {
            let shapes: HashMap<&str, Vec<usize>> = self
                .ae
                .vars
                .iter()
                .chain(&self.dynamics.vars)
                .map(|(n, v)| (n.as_str(), v.dims().to_vec()))
                .collect();
            return f
                .values()
                .params
                .into_iter()
                .map(|(n, v)| {
                    let shape = shapes
                        .get(n.as_str())
                        .cloned()
                        .unwrap_or_else(|| vec![v.len()]);
                    Ok((n, shape, v))
                })
                .collect();
        }
        self.ae
            .vars
            .iter()
            .chain(&self.dynamics.vars)
            .map(|(n, v)| {
                Ok((
                    n.clone(),
                    v.dims().to_vec(),
                    self.candle_value(n, Which::Param)?,
                ))
            })
            .collect()
    }

    /// Every running statistic of the batch normalisations: name and values.
    ///
    /// # Errors
    ///
    /// A candle error reading a variable.
    pub fn running_statistics(&self) -> anyhow::Result<Vec<(String, Vec<f64>)>> {
        if let Some(f) = &self.fused {
            return Ok(f.values().stats);
        }
        self.nets
            .buffer_vars()
            .into_iter()
            .map(|(n, _)| {
                let v = self.candle_value(&n, Which::Stat)?;
                Ok((n, v))
            })
            .collect()
    }

    /// The training settings.
    pub fn config(&self) -> &TrainingSection {
        &self.cfg
    }

    fn draw(&self, data: &TrainingData) -> Batch {
        self.draw_at(data, self.iteration)
    }

    /// The batches iteration `iteration` (counted from 0) draws.
    pub fn draw_at(&self, data: &TrainingData, iteration: u64) -> Batch {
        let n = self.cfg.batch_size as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed);
        rng.set_stream(iteration + 1);
        let mut x = Vec::with_capacity(3 * n * N_ELECTRODES);
        let mut x_ae = Vec::with_capacity(n * N_ELECTRODES);
        let mut p = Vec::with_capacity(n);
        for _ in 0..n {
            let i = data.train_samples[rng.random_range(0..data.train_samples.len())];
            x.extend_from_slice(&data.x[i]);
            x_ae.extend_from_slice(&data.x[i]);
            p.push(data.pressure_target[i]);
        }
        let mut g = Vec::with_capacity(n);
        if self.cfg.lat_struct {
            draw_pairs(&mut rng, data, n, &mut x, &mut g);
        }
        let mut tuples = TupleBatch::with_capacity(n);
        for _ in 0..n {
            let t = &data.train_tuples[rng.random_range(0..data.train_tuples.len())];
            tuples.push(data, t, self.cfg.min_action_norm);
        }
        let used: f64 = tuples.id_weight.iter().sum();
        if used > 0.0 {
            tuples.id_weight.iter_mut().for_each(|w| *w /= used);
        }
        let mut x_tuples = Vec::with_capacity(3 * n * N_ELECTRODES);
        for row in tuples.rows {
            x_tuples.extend(row);
        }
        Batch {
            x,
            x_tuples,
            x_ae,
            p,
            g,
            a_prev: tuples.a_prev,
            a_t: tuples.a_t,
            a_t_unit: tuples.a_t_unit,
            id_weight: tuples.id_weight,
            dt: tuples.dt,
        }
    }

    /// One iteration: draw the batches, compute the losses, step both optimizers.
    ///
    /// # Errors
    ///
    /// A candle error, or a non-finite loss (divergence); the parameters are then left as they
    /// were before this step.
    pub fn step(&mut self, data: &TrainingData) -> anyhow::Result<Losses> {
        let b = self.draw(data);
        self.step_on(&b)
    }

    /// One iteration on given batches (as [`Self::draw_at`] gives them) instead of drawing
    /// them: for timing the step alone, as a peer that draws its batches beforehand is timed
    /// (`tactile-bench peers`).
    ///
    /// # Errors
    ///
    /// As [`Self::step`].
    pub fn step_on(&mut self, b: &Batch) -> anyhow::Result<Losses> {
        let (losses, grads) = self.pass(b)?;
        if let Some(loss) = losses.non_finite() {
            return Err(Diverged {
                iteration: self.iteration + 1,
                loss,
            }
            .into());
        }
        let (lr, decay) = (self.learning_rate(), self.cfg.rmsprop_decay);
        match (&mut self.fused, grads) {
            (Some(f), _) => f.rmsprop(lr, decay),
            (None, Some((ae, dynamics))) => {
                self.ae.step(&ae, lr, decay)?;
                self.dynamics.step(&dynamics, lr, decay)?;
            }
            (None, None) => bail!("the candle step gave no gradients"),
        }
        self.iteration += 1;
        Ok(losses)
    }

    /// The losses and every parameter's gradient (by name) of the next iteration's batch,
    /// without stepping (the running statistics are updated): what the tests compare between
    /// the backends.
    ///
    /// # Errors
    ///
    /// As [`Self::step`], but a non-finite loss is returned, not refused.
    pub fn gradients(&mut self, data: &TrainingData) -> anyhow::Result<(Losses, Gradients)> {
        let b = self.draw(data);
        let (losses, grads) = self.pass(&b)?;
        if let Some(f) = &self.fused {
            return Ok((losses, f.gradients()));
        }
        let Some((ae, dynamics)) = grads else {
            bail!("the candle step gave no gradients");
        };
        let mut out = Vec::new();
        for (opt, g) in [(&self.ae, &ae), (&self.dynamics, &dynamics)] {
            for (name, var) in &opt.vars {
                let v = match g.get(var.as_tensor()) {
                    Some(t) => t.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?,
                    None => vec![0.0; var.elem_count()],
                };
                out.push((name.clone(), v));
            }
        }
        Ok((losses, out))
    }

    /// The losses of batches `b`, and with the candle backend the gradients of both totals
    /// (with the fused one they are in the fused step).
    fn pass(&mut self, b: &Batch) -> anyhow::Result<(Losses, Option<(GradStore, GradStore)>)> {
        if let Some(f) = &mut self.fused {
            let view = BatchView {
                x: &b.x,
                x_tuples: &b.x_tuples,
                p: &b.p,
                g: &b.g,
                a_prev: &b.a_prev,
                a_t: &b.a_t,
                a_t_unit: &b.a_t_unit,
                id_weight: &b.id_weight,
                dt: &b.dt,
            };
            let [aer, mds, cdp, lfd, id, total_ae, total_dyn] = f.compute(&self.cfg, &view);
            let losses = Losses {
                aer,
                mds,
                cdp,
                lfd,
                id,
                total_ae,
                total_dyn,
            };
            return Ok((losses, None));
        }
        let n = self.cfg.batch_size as usize;
        let host = Host {
            dev: &self.device,
            dtype: self.dtype,
        };
        let rows = b.x.len() / N_ELECTRODES;
        let x = host.tensor(b.x.clone(), (rows, N_ELECTRODES))?;
        let z = self.nets.encoder.forward_t(&x, true)?;
        // The tuples' latent states: eval mode (what `core` will compute), no gradient.
        let rows_t = b.x_tuples.len() / N_ELECTRODES;
        let x_t = host.tensor(b.x_tuples.clone(), (rows_t, N_ELECTRODES))?;
        let zt = self.nets.encoder.forward_t(&x_t, false)?.detach();

        // From here on the two totals share no variable and no tensor with a gradient (`zt` is
        // detached), so their forward and backward passes run on two threads; each pass is
        // sequential in itself, so the result is the same bit for bit as running them one after
        // the other (the determinism tests check it for any thread count).
        let ae_inputs = AeInputs {
            z,
            x_ae: b.x_ae.clone(),
            p: b.p.clone(),
            g: b.g.clone(),
        };
        let dyn_inputs = DynInputs {
            zt,
            a_prev: b.a_prev.clone(),
            a_t: b.a_t.clone(),
            a_t_unit: b.a_t_unit.clone(),
            id_weight: b.id_weight.clone(),
            dt: b.dt.clone(),
        };
        let cfg = &self.cfg;
        let nets = &self.nets;
        let (ae, dynamics) = std::thread::scope(|s| {
            let dyn_thread = s.spawn(|| dyn_pass(cfg, &nets.dynamics, dyn_inputs, n, host));
            let ae = ae_pass(cfg, &nets.decoder, ae_inputs, n, host);
            let dynamics = dyn_thread.join().unwrap_or_else(|_| {
                Err(candle_core::Error::Msg("the dynamics pass panicked".into()))
            });
            (ae, dynamics)
        });
        let (ae, dynamics) = (ae?, dynamics?);
        let losses = Losses {
            aer: ae.aer,
            mds: ae.mds,
            cdp: ae.cdp,
            lfd: dynamics.lfd,
            id: dynamics.id,
            total_ae: ae.total,
            total_dyn: dynamics.total,
        };
        Ok((losses, Some((ae.grads, dynamics.grads))))
    }

    /// `core`'s model: networks with batch normalisation folded in, `meta` as given but for the
    /// latent range (measured on `data`'s training samples) and `ng_alpha` (scaled so that NG
    /// actions are as long as the demonstrated ones on the training tuples).
    pub fn export(&self, data: &TrainingData, mut meta: ModelMeta) -> anyhow::Result<Model> {
        self.sync_candle()?;
        let mut model = self.nets.export(meta.clone(), data.norm.clone())?;
        let mut lo = [f64::INFINITY; LATENT_DIM];
        let mut hi = [f64::NEG_INFINITY; LATENT_DIM];
        for &i in &data.train_samples {
            let z = model.encode(&Reading::from_column_slice(&data.samples_reading(i)));
            for k in 0..LATENT_DIM {
                lo[k] = lo[k].min(z[k]);
                hi[k] = hi[k].max(z[k]);
            }
        }
        meta.latent_min = lo;
        meta.latent_max = hi;
        meta.ng_alpha = ng_alpha(&model, data, meta.dt());
        model.meta = meta;
        model
            .validate()
            .context("the trained model does not validate")?;
        Ok(model)
    }

    /// Save everything needed to resume to `path` (written to a temporary file beside it and
    /// renamed, so `path` is never half written). `fingerprint` identifies the training data.
    pub fn save_checkpoint(&self, path: &Path, fingerprint: &str) -> anyhow::Result<()> {
        self.sync_candle()?;
        let fused_avg = self.fused.as_ref().map(|f| f.values().square_avg);
        let mut map: HashMap<String, Tensor> = HashMap::new();
        for (name, var) in self.ae.vars.iter().chain(&self.dynamics.vars) {
            map.insert(format!("param.{name}"), var.as_detached_tensor());
        }
        for (name, var) in self.nets.buffer_vars() {
            map.insert(format!("buffer.{name}"), var.as_detached_tensor());
        }
        for opt in [&self.ae, &self.dynamics] {
            for ((name, var), avg) in opt.vars.iter().zip(&opt.square_avg) {
                // The fused step keeps its own optimizer state.
                let avg = match &fused_avg {
                    Some(f) => f
                        .iter()
                        .find(|(n, _)| n == name)
                        .map(|(_, v)| v.clone())
                        .with_context(|| format!("no optimizer state for {name}"))?,
                    None => avg.clone(),
                };
                map.insert(
                    format!("rmsprop.{name}"),
                    Tensor::from_vec(avg, var.shape(), &self.device)?,
                );
            }
        }
        map.insert(
            "state.iteration".into(),
            Tensor::from_vec(vec![self.iteration as f64], 1, &self.device)?,
        );
        let ident = checkpoint_identity(&self.cfg, fingerprint);
        let bytes = ident.into_bytes();
        let len = bytes.len();
        map.insert(
            "state.identity".into(),
            Tensor::from_vec(bytes, len, &self.device)?,
        );
        let tmp = crate::files::temporary_beside(path)
            .with_context(|| format!("writing the checkpoint {}", path.display()))?;
        candle_core::safetensors::save(&map, tmp.path())
            .with_context(|| format!("writing the checkpoint {}", tmp.path().display()))?;
        crate::files::persist(tmp, path)
            .with_context(|| format!("writing the checkpoint {}", path.display()))
    }

    /// Restore a checkpoint written by [`Self::save_checkpoint`] with the same training
    /// settings (but for `iterations` and `checkpoint_every`) and data `fingerprint`.
    pub fn load_checkpoint(&mut self, path: &Path, fingerprint: &str) -> anyhow::Result<()> {
        let map = candle_core::safetensors::load(path, &self.device).with_context(|| {
            format!(
                "reading the checkpoint {} (delete it to start afresh)",
                path.display()
            )
        })?;
        let get = |name: &str| -> anyhow::Result<&Tensor> {
            map.get(name).with_context(|| {
                format!(
                    "checkpoint {}: no tensor {name}; it is not a checkpoint of this trainer",
                    path.display()
                )
            })
        };
        let ident = get("state.identity")?.to_vec1::<u8>()?;
        let want = checkpoint_identity(&self.cfg, fingerprint);
        if ident != want.as_bytes() {
            bail!(
                "checkpoint {} was made with other training settings or another recording; \
                 resume with the same ones, or delete it to start afresh\n  checkpoint: {}\n  \
                 now:        {}",
                path.display(),
                String::from_utf8_lossy(&ident).replace('\n', " "),
                want.replace('\n', " ")
            );
        }
        let set = |name: String, var: &Var| -> anyhow::Result<()> {
            let t = get(&name)?;
            if t.shape() != var.shape() {
                bail!(
                    "checkpoint {}: {name} has shape {:?}, expected {:?}",
                    path.display(),
                    t.dims(),
                    var.dims()
                );
            }
            var.set(&t.to_dtype(var.dtype())?)?;
            Ok(())
        };
        for (name, var) in self.ae.vars.iter().chain(&self.dynamics.vars) {
            set(format!("param.{name}"), var)?;
        }
        for (name, var) in self.nets.buffer_vars() {
            set(format!("buffer.{name}"), &var)?;
        }
        for opt in [&mut self.ae, &mut self.dynamics] {
            for ((name, _), avg) in opt.vars.iter().zip(opt.square_avg.iter_mut()) {
                let t = get(&format!("rmsprop.{name}"))?;
                let v = t.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?;
                if v.len() != avg.len() {
                    bail!(
                        "checkpoint {}: rmsprop.{name} has {} values, expected {}",
                        path.display(),
                        v.len(),
                        avg.len()
                    );
                }
                *avg = v;
            }
        }
        let it = get("state.iteration")?.to_vec1::<f64>()?;
        self.iteration = it.first().copied().unwrap_or(0.0) as u64;
        if let Some(mut f) = self.fused.take() {
            let set = f.set(&|name, which| self.candle_value(name, which));
            self.fused = Some(f);
            set.with_context(|| format!("checkpoint {}", path.display()))?;
        }
        Ok(())
    }
}

impl TrainingData {
    fn samples_reading(&self, i: usize) -> [f64; N_ELECTRODES] {
        let r = self.norm.invert(&Reading::from_column_slice(&self.x[i]));
        let mut out = [0.0; N_ELECTRODES];
        out.copy_from_slice(r.as_slice());
        out
    }
}

/// What must match for a checkpoint to resume: the training settings but for the run length,
/// and the data.
fn checkpoint_identity(cfg: &TrainingSection, fingerprint: &str) -> String {
    let mut c = cfg.clone();
    c.iterations = 0;
    c.checkpoint_every = 0;
    // Either backend resumes either's checkpoint: the state is the same (a resumed run is bit
    // for bit the uninterrupted one only with the same backend).
    c.backend = tactile_config::Backend::default();
    format!(
        "data {fingerprint}\n{}",
        toml::to_string(&c).unwrap_or_default()
    )
}

/// `ng_alpha` such that the median NG action on the training tuples (target the encoded next
/// state) is as long as the median demonstrated action. 1 when it cannot be measured (LL
/// models, or no gradient).
fn ng_alpha(model: &Model, data: &TrainingData, dt: f64) -> f64 {
    use tactile_core::dynamics::Dynamics as CoreDynamics;
    use tactile_core::dynamics::{Query, negative_gradient};
    let CoreDynamics::NonLinear(nl) = &model.dynamics else {
        return 1.0;
    };
    let mut ratios = Vec::new();
    for t in data.train_tuples.iter().step_by(7).take(4000) {
        let enc = |i: usize| model.encode(&Reading::from_column_slice(&data.samples_reading(i)));
        let q = Query {
            z_target: enc(t.index[2]),
            z_t: enc(t.index[1]),
            z_prev: enc(t.index[0]),
            a_prev: tactile_core::Action::from_column_slice(&t.a_prev),
            dt,
            beta: model.meta.beta,
            alpha: 1.0,
            weights: tactile_core::Latent::repeat(1.0),
            action_scale: tactile_core::Action::repeat(1.0),
        };
        let demo = t.a_t.iter().map(|v| v * v).sum::<f64>().sqrt();
        if let Some(a) = negative_gradient(nl, &q) {
            let len = a.norm();
            if len > 1e-12 && demo > 0.0 {
                ratios.push(demo / len);
            }
        }
    }
    if ratios.is_empty() {
        return 1.0;
    }
    ratios.sort_by(f64::total_cmp);
    ratios[ratios.len() / 2]
}

/// The NJ inverse dynamics for a batch, as `L_ID` trains it: the linearisation `lin` of
/// `h_fcnnNL` at `(z0, a0)` gives `A = I/dt + J_z`, `B = J_a`, `c = -A z0 - B a0`, and the
/// action toward `z2` from `z1` is [`least_effort_actions`] of
/// `(z2 - z1)/dt - A z1 - c = (z2 - 2 z1 + z0)/dt - J_z (z1 - z0) + J_a a0`.
/// All `(N, 3)` but `a0` `(N, 6)` and `dt` `(N, 1)`. In eval mode this is `core`'s
/// [`tactile_core::dynamics::neural_jacobian`] with `z_prev = z0`, `z_t = z1`,
/// `z_target = z2`.
pub fn nj_actions(
    lin: &crate::nets::NlLinearization,
    z0: &Tensor,
    a0: &Tensor,
    z1: &Tensor,
    z2: &Tensor,
    dt: &Tensor,
    beta: f64,
) -> candle_core::Result<Tensor> {
    let dz = (z1 - z0)?;
    let r = ((z2 - z1.affine(2.0, 0.0)?)? + z0)?.broadcast_div(dt)?;
    let r = (r - lin.j_z.matmul(&dz.unsqueeze(2)?)?.squeeze(2)?)?;
    let r = (r + lin.j_a.matmul(&a0.unsqueeze(2)?)?.squeeze(2)?)?;
    least_effort_actions(&lin.j_a, &r, dt, beta)
}

/// `B^T (B B^T + beta/dt^2 I)^-1 r` for a batch: `b` `(N, 3, 6)`, `r` `(N, 3)`, `dt` `(N, 1)`;
/// the symmetric 3 x 3 system inverted by its adjugate (differentiable; candle has no batched
/// solve). Equals `core`'s [`tactile_core::dynamics::LinearDynamics::least_effort_action`].
pub fn least_effort_actions(
    b: &Tensor,
    r: &Tensor,
    dt: &Tensor,
    beta: f64,
) -> candle_core::Result<Tensor> {
    let n = b.dim(0)?;
    let bbt = b.matmul(&b.transpose(1, 2)?)?; // (N, 3, 3)
    let lambda = dt.sqr()?.recip()?.affine(beta, 0.0)?; // (N, 1)
    let m = bbt.reshape((n, 9))?;
    let col = |k: usize| m.narrow(1, k, 1);
    let (a, bb, c) = (col(0)?, col(1)?, col(2)?);
    let (d, e, f) = (col(4)?, col(5)?, col(8)?);
    let a = (a + &lambda)?;
    let d = (d + &lambda)?;
    let f = (f + &lambda)?;
    // Cofactors of the symmetric [[a b c] [b d e] [c e f]].
    let k11 = ((&d * &f)? - e.sqr()?)?;
    let k12 = ((&c * &e)? - (&bb * &f)?)?;
    let k13 = ((&bb * &e)? - (&c * &d)?)?;
    let k22 = ((&a * &f)? - c.sqr()?)?;
    let k23 = ((&bb * &c)? - (&a * &e)?)?;
    let k33 = ((&a * &d)? - bb.sqr()?)?;
    let det = (((&a * &k11)? + (&bb * &k12)?)? + (&c * &k13)?)?;
    let adj = Tensor::cat(&[&k11, &k12, &k13, &k12, &k22, &k23, &k13, &k23, &k33], 1)?
        .reshape((n, 3, 3))?;
    let y = adj
        .matmul(&r.unsqueeze(2)?)?
        .squeeze(2)?
        .broadcast_div(&det)?; // (N, 3)
    b.transpose(1, 2)?.matmul(&y.unsqueeze(2)?)?.squeeze(2)
}

// The adjugate in `least_effort_actions` is written for a 3-D latent space.
const _: () = assert!(LATENT_DIM == 3);
