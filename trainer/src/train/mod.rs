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
//!
//! # Modules
//!
//! The [`Trainer`] and its step are here; `data` (the dataset, splits and normalisation),
//! `passes` (batches and the forward passes with their losses), `backend` (the fused step or
//! candle's), `rmsprop`, `inverse` (NJ's actions in candle, for `L_ID`), `checkpoint` and
//! `export` (to `core`'s model file) hold the rest.

use std::collections::HashMap;

use anyhow::bail;
use candle_core::{DType, Device, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tactile_config::TrainingSection;
use tactile_core::dynamics::DynamicsKind;

use crate::fused::Fused;
use crate::nets::{BatchNormConfig, Networks};

mod backend;
mod checkpoint;
mod data;
mod export;
mod inverse;
mod passes;
mod rmsprop;

use backend::{FusedStep, Which};
pub use data::TrainingData;
pub use inverse::{least_effort_actions, nj_actions};
pub use passes::{Batch, Losses};
use rmsprop::RmsProp;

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

impl Trainer {
    /// Fresh networks of `cfg.dynamics`, initialised from `cfg.seed`.
    pub fn new(cfg: &TrainingSection) -> anyhow::Result<Self> {
        let device = Device::Cpu;
        let kind = cfg.dynamics;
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
}
