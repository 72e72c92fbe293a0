//! The paper's networks on the training side (candle), with batch normalisation, and their
//! export to `core`'s inference networks.
//!
//! | network | layers | core type | tensor prefix |
//! |---|---|---|---|
//! | [`Encoder`] | 19-19-12-6-3 | [`network::Encoder`] | `encoder.0` .. `encoder.3` |
//! | [`Decoder`] | 3-6-12-19-19 | [`network::Decoder`] | `decoder.0` .. `decoder.3` |
//! | [`NonLinearDynamics`] | 9-15-3 | [`dynamics::NonLinearDynamics`] | `dynamics_nl.hidden`, `dynamics_nl.out` |
//! | [`LocallyLinearDynamics`] | 3-8-15-23-30 | [`dynamics::LocallyLinearDynamics`] | `dynamics_ll.0` .. `dynamics_ll.2`, `dynamics_ll.out` |
//!
//! Every hidden layer is `tanh(BN(W x + b))`: the batch normalisation sits directly after the
//! affine map and before the activation, so folding it (eval statistics) into the affine map
//! ([`Dense::fold_batch_norm`]) gives `core` exactly the same function. Output layers are linear
//! and have no batch normalisation.
//!
//! Parameters live in a [`candle_nn::VarMap`] under `core`'s tensor names (`encoder.0.weight`,
//! `encoder.0.bias`, ...) plus the batch-normalisation scale and shift of each hidden layer
//! (`encoder.0.bn.gamma`, `encoder.0.bn.beta`). The running statistics are *not* in the
//! `VarMap` (so `VarMap::all_vars` is exactly the trainable set); they are held by each
//! [`BatchNorm`] and listed by the networks' `buffers()` for checkpoints.
//!
//! Inputs are batches, shape `(N, features)`. The networks are built in the `VarBuilder`'s
//! dtype; the trainer uses `f64` on `Device::Cpu`, because `core` is `f64` and the parity with
//! it (1e-5 on outputs, 1e-6 on Jacobians) and the 3 x 3 solves of the inverse-dynamics loss
//! are then free of single-precision round-off. Input normalisation ([`normalize_readings`]) is
//! a fixed preprocessing step, not a trained layer.
//!
//! # Size
//!
//! Over 800 lines, as one idea: the paper's networks in candle (encoder, decoder, both dynamics,
//! batch normalisation) and their export to `core`, whose layer-for-layer parity with `core` is
//! checked in `tests/`; split, a network and its export would sit apart.

use candle_core::{D, DType, Device, Result, Tensor, Var, bail};
use candle_nn::{Init, VarBuilder};
use nalgebra::{SMatrix, SVector};
use rand::Rng;
use tactile_core::dynamics::{self, LL_OUTPUT, NL_HIDDEN, NL_INPUT};
use tactile_core::model;
use tactile_core::network::{self, Dense, InputNormalization};
use tactile_core::{ACTION_DIM, LATENT_DIM, N_ELECTRODES};

/// Batch-normalisation settings shared by every hidden layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchNormConfig {
    /// Added to the variance before the square root.
    pub eps: f64,
    /// Weight of the new batch statistic in the running average,
    /// `running = (1 - momentum) running + momentum batch` (PyTorch's and candle's convention;
    /// TensorFlow's `momentum = 0.99` is `0.01` here).
    pub momentum: f64,
}

impl Default for BatchNormConfig {
    /// TensorFlow's defaults (the paper's framework): `eps = 1e-3`, decay `0.99`.
    fn default() -> Self {
        Self {
            eps: 1e-3,
            momentum: 0.01,
        }
    }
}

/// An affine layer `y = x W^T + b`, `W` of shape `(out, in)` as in `core` and the model file.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    /// Create `weight` (Glorot-uniform from `rng`) and `bias` (zero) under `vb`, which must be
    /// backed by a [`candle_nn::VarMap`]: the seeded values are written into its variables.
    pub fn new<R: Rng + ?Sized>(
        in_dim: usize,
        out_dim: usize,
        vb: &VarBuilder,
        rng: &mut R,
    ) -> Result<Self> {
        let bound = (6.0 / (in_dim + out_dim) as f64).sqrt();
        let w: Vec<f64> = (0..in_dim * out_dim)
            .map(|_| rng.random_range(-bound..=bound))
            .collect();
        let weight = seeded_param(vb, &[out_dim, in_dim], "weight", w)?;
        let bias = seeded_param(vb, &[out_dim], "bias", vec![0.0; out_dim])?;
        Ok(Self { weight, bias })
    }

    /// `x W^T + b` for `x` of shape `(N, in)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.weight.t()?)? + repeat_rows(&self.bias, x.dim(0)?)?
    }

    /// The weight, `(out, in)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, `(out,)`.
    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    fn export<const I: usize, const O: usize>(&self, name: &str) -> Result<Dense<I, O>> {
        if self.weight.dims() != [O, I] || self.bias.dims() != [O] {
            bail!(
                "{name}: weight {:?} and bias {:?}, expected [{O}, {I}] and [{O}]",
                self.weight.dims(),
                self.bias.dims()
            );
        }
        let w = to_f64_vec(&self.weight)?;
        let b = to_f64_vec(&self.bias)?;
        Ok(Dense {
            weight: SMatrix::from_row_slice(&w),
            bias: SVector::from_column_slice(&b),
        })
    }
}

/// Batch normalisation over the batch dimension of `(N, F)` inputs, with a learnt scale
/// `gamma` and shift `beta` (in the `VarMap`) and running statistics (outside it).
///
/// Training mode normalises with the batch mean and biased batch variance (gradients flow
/// through both) and updates the running mean and the unbiased running variance; eval mode
/// normalises with the running statistics.
#[derive(Debug, Clone)]
pub struct BatchNorm {
    gamma: Tensor,
    beta: Tensor,
    running_mean: Var,
    running_var: Var,
    config: BatchNormConfig,
}

impl BatchNorm {
    /// `gamma = 1` and `beta = 0` under `vb` (a `VarMap`-backed builder); running mean 0 and
    /// running variance 1.
    pub fn new(features: usize, config: BatchNormConfig, vb: &VarBuilder) -> Result<Self> {
        if !(config.eps > 0.0 && (0.0..=1.0).contains(&config.momentum)) {
            bail!("batch norm: eps must be positive and momentum in [0, 1], got {config:?}");
        }
        let gamma = seeded_param(vb, &[features], "gamma", vec![1.0; features])?;
        let beta = seeded_param(vb, &[features], "beta", vec![0.0; features])?;
        let running_mean = Var::zeros(features, vb.dtype(), vb.device())?;
        let running_var = Var::ones(features, vb.dtype(), vb.device())?;
        Ok(Self {
            gamma,
            beta,
            running_mean,
            running_var,
            config,
        })
    }

    /// Normalise `x` (`(N, F)`); also returns the per-feature factor `gamma / sqrt(var + eps)`
    /// (shape `(F,)`) that multiplies `x`, which the analytic Jacobians need. In training mode
    /// (`N >= 2` required) the running statistics are updated.
    pub fn forward_with_scale(&self, x: &Tensor, train: bool) -> Result<(Tensor, Tensor)> {
        let eps = self.config.eps;
        if train {
            let n = x.dim(0)?;
            if n < 2 {
                bail!("batch norm in training mode needs a batch of at least 2, got {n}");
            }
            let mean = column_mean(x)?;
            let centred = (x - repeat_rows(&mean, n)?)?;
            let var = column_mean(&centred.sqr()?)?;
            let scale = ((var.affine(1.0, eps)?.sqrt()?.recip()?).squeeze(0)? * &self.gamma)?;
            let y = ((centred * repeat_rows(&scale, n)?)? + repeat_rows(&self.beta, n)?)?;
            let m = self.config.momentum;
            let unbiased = n as f64 / (n as f64 - 1.0);
            let new_mean = (self.running_mean.as_tensor().affine(1.0 - m, 0.0)?
                + mean.detach().squeeze(0)?.affine(m, 0.0)?)?;
            let new_var = (self.running_var.as_tensor().affine(1.0 - m, 0.0)?
                + var.detach().squeeze(0)?.affine(m * unbiased, 0.0)?)?;
            self.running_mean.set(&new_mean)?;
            self.running_var.set(&new_var)?;
            Ok((y, scale))
        } else {
            let scale = (self
                .running_var
                .as_detached_tensor()
                .affine(1.0, eps)?
                .sqrt()?
                .recip()?
                * &self.gamma)?;
            let y = x
                .broadcast_sub(&self.running_mean.as_detached_tensor())?
                .broadcast_mul(&scale)?
                .broadcast_add(&self.beta)?;
            Ok((y, scale))
        }
    }

    /// Normalise `x` in training (`train = true`) or eval mode.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        Ok(self.forward_with_scale(x, train)?.0)
    }

    /// The learnt scale `gamma`, `(F,)`.
    pub fn gamma(&self) -> &Tensor {
        &self.gamma
    }

    /// The learnt shift `beta`, `(F,)`.
    pub fn beta(&self) -> &Tensor {
        &self.beta
    }

    /// The running mean, `(F,)`.
    pub fn running_mean(&self) -> &Var {
        &self.running_mean
    }

    /// The running (unbiased) variance, `(F,)`.
    pub fn running_var(&self) -> &Var {
        &self.running_var
    }

    /// The settings.
    pub fn config(&self) -> BatchNormConfig {
        self.config
    }

    fn fold<const I: usize, const O: usize>(&self, d: &Dense<I, O>) -> Result<Dense<I, O>> {
        let v = |t: &Tensor| -> Result<SVector<f64, O>> {
            let x = to_f64_vec(t)?;
            if x.len() != O {
                bail!("batch norm of width {} folded into a layer of {O}", x.len());
            }
            Ok(SVector::from_column_slice(&x))
        };
        Ok(d.fold_batch_norm(
            &v(&self.gamma)?,
            &v(&self.beta)?,
            &v(self.running_mean.as_tensor())?,
            &v(self.running_var.as_tensor())?,
            self.config.eps,
        ))
    }
}

/// A hidden layer `tanh(BN(W x + b))`.
#[derive(Debug, Clone)]
pub struct Hidden {
    /// The affine map.
    pub linear: Linear,
    /// The batch normalisation after it.
    pub bn: BatchNorm,
}

impl Hidden {
    /// A layer under `vb` (`weight`, `bias`, `bn.gamma`, `bn.beta`).
    pub fn new<R: Rng + ?Sized>(
        in_dim: usize,
        out_dim: usize,
        bn: BatchNormConfig,
        vb: &VarBuilder,
        rng: &mut R,
    ) -> Result<Self> {
        Ok(Self {
            linear: Linear::new(in_dim, out_dim, vb, rng)?,
            bn: BatchNorm::new(out_dim, bn, &vb.pp("bn"))?,
        })
    }

    /// The activation and the batch-norm factor (see [`BatchNorm::forward_with_scale`]).
    pub fn forward_with_scale(&self, x: &Tensor, train: bool) -> Result<(Tensor, Tensor)> {
        let (y, scale) = self
            .bn
            .forward_with_scale(&self.linear.forward(x)?, train)?;
        Ok((y.apply_op1(FastTanh)?, scale))
    }

    /// `tanh(BN(W x + b))`.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        Ok(self.forward_with_scale(x, train)?.0)
    }

    /// `core`'s layer with the eval-mode batch normalisation folded in.
    fn export<const I: usize, const O: usize>(&self, name: &str) -> Result<Dense<I, O>> {
        self.bn.fold(&self.linear.export::<I, O>(name)?)
    }

    fn buffers(&self, prefix: &str, out: &mut Vec<(String, Var)>) {
        out.push((
            format!("{prefix}.bn.running_mean"),
            self.bn.running_mean.clone(),
        ));
        out.push((
            format!("{prefix}.bn.running_var"),
            self.bn.running_var.clone(),
        ));
    }
}

/// Three hidden layers and a linear output: the shape of the encoder, decoder and `h_fcnnLL`.
#[derive(Debug, Clone)]
struct Mlp3 {
    prefix: &'static str,
    hidden: [Hidden; 3],
    out: Linear,
}

impl Mlp3 {
    fn new<R: Rng + ?Sized>(
        prefix: &'static str,
        out_name: &str,
        dims: [usize; 5],
        bn: BatchNormConfig,
        vb: &VarBuilder,
        rng: &mut R,
    ) -> Result<Self> {
        let vb = vb.pp(prefix);
        let hidden = [
            Hidden::new(dims[0], dims[1], bn, &vb.pp("0"), rng)?,
            Hidden::new(dims[1], dims[2], bn, &vb.pp("1"), rng)?,
            Hidden::new(dims[2], dims[3], bn, &vb.pp("2"), rng)?,
        ];
        let out = Linear::new(dims[3], dims[4], &vb.pp(out_name), rng)?;
        Ok(Self {
            prefix,
            hidden,
            out,
        })
    }

    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let mut h = x.clone();
        for layer in &self.hidden {
            h = layer.forward_t(&h, train)?;
        }
        self.out.forward(&h)
    }

    fn buffers(&self) -> Vec<(String, Var)> {
        let mut out = Vec::new();
        for (i, layer) in self.hidden.iter().enumerate() {
            layer.buffers(&format!("{}.{i}", self.prefix), &mut out);
        }
        out
    }

    fn name(&self, layer: &str) -> String {
        format!("{}.{layer}", self.prefix)
    }
}

/// The encoder and the decoder: an [`Mlp3`] under a name, with the same passes and an export
/// to `core`'s network of that name (written once here, for both).
macro_rules! auto_encoder_half {
    ($(#[$doc:meta])* $name:ident, $prefix:literal, $widths:expr, $core:ident, $input:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone)]
        pub struct $name(Mlp3);

        impl $name {
            #[doc = concat!("Parameters `", $prefix, ".{0,1,2,3}.*` under `vb`, initialised from `rng`.")]
            pub fn new<R: Rng + ?Sized>(
                vb: &VarBuilder,
                bn: BatchNormConfig,
                rng: &mut R,
            ) -> Result<Self> {
                Mlp3::new($prefix, "3", $widths, bn, vb, rng).map(Self)
            }

            #[doc = concat!("The forward pass on `", $input, "`; `train` selects batch statistics (and updates the running ones).")]
            pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
                self.0.forward_t(x, train)
            }

            /// Eval-mode forward pass (running statistics), the function [`Self::export`] gives
            /// `core`.
            pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
                self.forward_t(x, false)
            }

            /// The hidden layers, in order.
            pub fn hidden(&self) -> &[Hidden; 3] {
                &self.0.hidden
            }

            #[doc = concat!("The running statistics, named `", $prefix, ".<i>.bn.running_{mean,var}`.")]
            pub fn buffers(&self) -> Vec<(String, Tensor)> {
                detached(self.0.buffers())
            }

            /// `core`'s network, batch normalisation folded in.
            pub fn export(&self) -> Result<network::$core> {
                let m = &self.0;
                Ok(network::$core {
                    l0: m.hidden[0].export(&m.name("0"))?,
                    l1: m.hidden[1].export(&m.name("1"))?,
                    l2: m.hidden[2].export(&m.name("2"))?,
                    l3: m.out.export(&m.name("3"))?,
                })
            }
        }
    };
}

auto_encoder_half!(
    /// The encoder `f_enc`, normalised readings `(N, 19)` to latent states `(N, 3)`.
    Encoder,
    "encoder",
    [N_ELECTRODES, 19, 12, 6, LATENT_DIM],
    Encoder,
    "normalised readings"
);

auto_encoder_half!(
    /// The decoder `f_dec`, latent states `(N, 3)` to normalised readings `(N, 19)`.
    Decoder,
    "decoder",
    [LATENT_DIM, 6, 12, 19, N_ELECTRODES],
    Decoder,
    "latent states"
);

/// `h_fcnnNL` and its Jacobians for a batch (see [`NonLinearDynamics::linearize_t`]).
#[derive(Debug, Clone)]
pub struct NlLinearization {
    /// `z_dot = h(z, a)`, `(N, 3)`.
    pub z_dot: Tensor,
    /// `J_z = dh/dz`, `(N, 3, 3)`.
    pub j_z: Tensor,
    /// `J_a = dh/da`, `(N, 3, 6)`.
    pub j_a: Tensor,
}

/// The non-linear latent dynamics `z_dot = h_fcnnNL([z; a])`, 9-15-3.
#[derive(Debug, Clone)]
pub struct NonLinearDynamics {
    hidden: Hidden,
    out: Linear,
}

impl NonLinearDynamics {
    /// Parameters `dynamics_nl.{hidden,out}.*` under `vb`, initialised from `rng`.
    pub fn new<R: Rng + ?Sized>(vb: &VarBuilder, bn: BatchNormConfig, rng: &mut R) -> Result<Self> {
        let vb = vb.pp("dynamics_nl");
        Ok(Self {
            hidden: Hidden::new(NL_INPUT, NL_HIDDEN, bn, &vb.pp("hidden"), rng)?,
            out: Linear::new(NL_HIDDEN, LATENT_DIM, &vb.pp("out"), rng)?,
        })
    }

    /// `z_dot = h([z; a])` for `z` `(N, 3)` and `a` `(N, 6)`.
    pub fn z_dot_t(&self, z: &Tensor, a: &Tensor, train: bool) -> Result<Tensor> {
        let x = Tensor::cat(&[z, a], D::Minus1)?;
        self.out.forward(&self.hidden.forward_t(&x, train)?)
    }

    /// One Euler step `z + h(z, a) dt` (the paper's `f_dfd`).
    pub fn predict_t(&self, z: &Tensor, a: &Tensor, dt: f64, train: bool) -> Result<Tensor> {
        z + self.z_dot_t(z, a, train)?.affine(dt, 0.0)?
    }

    /// `h` and its per-sample Jacobians `J = W_out diag(1 - t^2) diag(s) W_hidden` (`s` the
    /// batch-norm factor), differentiable with respect to the parameters (for `L_ID`). In eval
    /// mode this equals `core`'s `linearize` of the exported network. In training mode the batch
    /// statistics are held constant per sample (the batch's coupling is not differentiated), and
    /// the running statistics are updated: do not also call [`Self::z_dot_t`] on the same batch.
    pub fn linearize_t(&self, z: &Tensor, a: &Tensor, train: bool) -> Result<NlLinearization> {
        let x = Tensor::cat(&[z, a], D::Minus1)?;
        let (t, scale) = self.hidden.forward_with_scale(&x, train)?;
        let z_dot = self.out.forward(&t)?;
        let n = t.dim(0)?;
        let d = t.sqr()?.affine(-1.0, 1.0)?; // (N, 15)
        // diag(s) W_hidden: (15, 9).
        let w_eff = self
            .hidden
            .linear
            .weight
            .broadcast_mul(&scale.unsqueeze(1)?)?;
        // J_n = W_out diag(d_n) W_eff = sum_k d_nk outer(W_out[:, k], W_eff[k, :]): one matmul
        // of d with the 15 outer products (15, 27). Broadcasting over the batch instead would
        // make candle reduce over the batch dimension in the backward pass, which is slow.
        let outer = self
            .out
            .weight
            .t()?
            .unsqueeze(2)?
            .broadcast_mul(&w_eff.unsqueeze(1)?)? // (15, 3, 9)
            .reshape((NL_HIDDEN, LATENT_DIM * NL_INPUT))?;
        let j = d.matmul(&outer)?.reshape((n, LATENT_DIM, NL_INPUT))?;
        Ok(NlLinearization {
            z_dot,
            j_z: j.narrow(2, 0, LATENT_DIM)?,
            j_a: j.narrow(2, LATENT_DIM, ACTION_DIM)?,
        })
    }

    /// Eval-mode `z_dot`, the function [`Self::export`] gives `core`.
    pub fn z_dot(&self, z: &Tensor, a: &Tensor) -> Result<Tensor> {
        self.z_dot_t(z, a, false)
    }

    /// The hidden layer.
    pub fn hidden(&self) -> &Hidden {
        &self.hidden
    }

    /// The running statistics, named `dynamics_nl.hidden.bn.running_{mean,var}`.
    pub fn buffers(&self) -> Vec<(String, Tensor)> {
        detached(self.buffer_vars())
    }

    fn buffer_vars(&self) -> Vec<(String, Var)> {
        let mut out = Vec::new();
        self.hidden.buffers("dynamics_nl.hidden", &mut out);
        out
    }

    /// `core`'s network, batch normalisation folded in.
    pub fn export(&self) -> Result<dynamics::NonLinearDynamics> {
        Ok(dynamics::NonLinearDynamics {
            hidden: self.hidden.export("dynamics_nl.hidden")?,
            out: self.out.export("dynamics_nl.out")?,
        })
    }
}

/// `A(z)`, `B(z)`, `c(z)` for a batch.
#[derive(Debug, Clone)]
pub struct LlMatrices {
    /// `A`, `(N, 3, 3)`.
    pub a: Tensor,
    /// `B`, `(N, 3, 6)`.
    pub b: Tensor,
    /// `c`, `(N, 3)`.
    pub c: Tensor,
}

/// The locally linear latent dynamics `z_dot = A(z) z + B(z) a + c(z)`,
/// `[vec(A); vec(B); c] = h_fcnnLL(z)`, 3-8-15-23-30, `vec` stacking columns as in `core`.
#[derive(Debug, Clone)]
pub struct LocallyLinearDynamics(Mlp3);

impl LocallyLinearDynamics {
    /// Parameters `dynamics_ll.{0,1,2,out}.*` under `vb`, initialised from `rng`.
    pub fn new<R: Rng + ?Sized>(vb: &VarBuilder, bn: BatchNormConfig, rng: &mut R) -> Result<Self> {
        Mlp3::new(
            "dynamics_ll",
            "out",
            [LATENT_DIM, 8, 15, 23, LL_OUTPUT],
            bn,
            vb,
            rng,
        )
        .map(Self)
    }

    /// The raw 30 outputs `(N, 30)`.
    pub fn outputs_t(&self, z: &Tensor, train: bool) -> Result<Tensor> {
        self.0.forward_t(z, train)
    }

    /// `A`, `B`, `c` from `z` `(N, 3)`.
    pub fn matrices_t(&self, z: &Tensor, train: bool) -> Result<LlMatrices> {
        let o = self.outputs_t(z, train)?;
        let n = o.dim(0)?;
        let na = LATENT_DIM * LATENT_DIM;
        let nb = LATENT_DIM * ACTION_DIM;
        // Column-major vec: reshaping row-major gives the transpose.
        let a = o
            .narrow(1, 0, na)?
            .reshape((n, LATENT_DIM, LATENT_DIM))?
            .transpose(1, 2)?;
        let b = o
            .narrow(1, na, nb)?
            .reshape((n, ACTION_DIM, LATENT_DIM))?
            .transpose(1, 2)?;
        let c = o.narrow(1, na + nb, LATENT_DIM)?;
        Ok(LlMatrices { a, b, c })
    }

    /// `z_dot = A z + B a + c` for `z` `(N, 3)` and `a` `(N, 6)`.
    pub fn z_dot_t(&self, z: &Tensor, a: &Tensor, train: bool) -> Result<Tensor> {
        let m = self.matrices_t(z, train)?;
        let az = m.a.matmul(&z.unsqueeze(2)?)?.squeeze(2)?;
        let ba = m.b.matmul(&a.unsqueeze(2)?)?.squeeze(2)?;
        (az + ba)? + m.c
    }

    /// One Euler step `z + z_dot dt`.
    pub fn predict_t(&self, z: &Tensor, a: &Tensor, dt: f64, train: bool) -> Result<Tensor> {
        z + self.z_dot_t(z, a, train)?.affine(dt, 0.0)?
    }

    /// Eval-mode `z_dot`, the function [`Self::export`] gives `core`.
    pub fn z_dot(&self, z: &Tensor, a: &Tensor) -> Result<Tensor> {
        self.z_dot_t(z, a, false)
    }

    /// The hidden layers, in order.
    pub fn hidden(&self) -> &[Hidden; 3] {
        &self.0.hidden
    }

    /// The running statistics, named `dynamics_ll.<i>.bn.running_{mean,var}`.
    pub fn buffers(&self) -> Vec<(String, Tensor)> {
        detached(self.0.buffers())
    }

    /// `core`'s network, batch normalisation folded in.
    pub fn export(&self) -> Result<dynamics::LocallyLinearDynamics> {
        let m = &self.0;
        Ok(dynamics::LocallyLinearDynamics {
            l0: m.hidden[0].export(&m.name("0"))?,
            l1: m.hidden[1].export(&m.name("1"))?,
            l2: m.hidden[2].export(&m.name("2"))?,
            out: m.out.export(&m.name("out"))?,
        })
    }
}

/// The dynamics network a model is trained with (the model file stores one).
#[derive(Debug, Clone)]
pub enum Dynamics {
    /// `h_fcnnNL`.
    NonLinear(NonLinearDynamics),
    /// `h_fcnnLL`.
    LocallyLinear(LocallyLinearDynamics),
}

impl Dynamics {
    /// A network of `kind` under `vb`.
    pub fn new<R: Rng + ?Sized>(
        kind: dynamics::DynamicsKind,
        vb: &VarBuilder,
        bn: BatchNormConfig,
        rng: &mut R,
    ) -> Result<Self> {
        Ok(match kind {
            dynamics::DynamicsKind::NonLinear => {
                Self::NonLinear(NonLinearDynamics::new(vb, bn, rng)?)
            }
            dynamics::DynamicsKind::LocallyLinear => {
                Self::LocallyLinear(LocallyLinearDynamics::new(vb, bn, rng)?)
            }
        })
    }

    /// One Euler step `z + z_dot(z, a) dt`.
    pub fn predict_t(&self, z: &Tensor, a: &Tensor, dt: f64, train: bool) -> Result<Tensor> {
        match self {
            Self::NonLinear(nl) => nl.predict_t(z, a, dt, train),
            Self::LocallyLinear(ll) => ll.predict_t(z, a, dt, train),
        }
    }

    /// The running statistics.
    pub fn buffers(&self) -> Vec<(String, Tensor)> {
        match self {
            Self::NonLinear(nl) => nl.buffers(),
            Self::LocallyLinear(ll) => ll.buffers(),
        }
    }

    /// `core`'s dynamics, batch normalisation folded in.
    pub fn export(&self) -> Result<dynamics::Dynamics> {
        Ok(match self {
            Self::NonLinear(nl) => dynamics::Dynamics::NonLinear(nl.export()?),
            Self::LocallyLinear(ll) => dynamics::Dynamics::LocallyLinear(ll.export()?),
        })
    }
}

/// Encoder, decoder and one dynamics network, all in one `VarMap`.
#[derive(Debug, Clone)]
pub struct Networks {
    /// `f_enc`.
    pub encoder: Encoder,
    /// `f_dec`.
    pub decoder: Decoder,
    /// `h_fcnnNL` or `h_fcnnLL`.
    pub dynamics: Dynamics,
}

impl Networks {
    /// All three under `vb` (a `VarMap`-backed builder), initialised from `rng` in the order
    /// encoder, decoder, dynamics.
    pub fn new<R: Rng + ?Sized>(
        kind: dynamics::DynamicsKind,
        vb: &VarBuilder,
        bn: BatchNormConfig,
        rng: &mut R,
    ) -> Result<Self> {
        Ok(Self {
            encoder: Encoder::new(vb, bn, rng)?,
            decoder: Decoder::new(vb, bn, rng)?,
            dynamics: Dynamics::new(kind, vb, bn, rng)?,
        })
    }

    /// Every running statistic, by name.
    pub fn buffers(&self) -> Vec<(String, Tensor)> {
        detached(self.buffer_vars())
    }

    /// Every running statistic, by name, as the variable that holds it (to restore a
    /// checkpoint).
    pub fn buffer_vars(&self) -> Vec<(String, Var)> {
        let mut out = self.encoder.0.buffers();
        out.extend(self.decoder.0.buffers());
        out.extend(match &self.dynamics {
            Dynamics::NonLinear(nl) => nl.buffer_vars(),
            Dynamics::LocallyLinear(ll) => ll.0.buffers(),
        });
        out
    }

    /// `core`'s model with these networks (batch normalisation folded in) and the given
    /// metadata and input normalisation. The caller validates and writes it.
    pub fn export(
        &self,
        meta: model::ModelMeta,
        input_norm: InputNormalization,
    ) -> Result<model::Model> {
        Ok(model::Model {
            meta,
            input_norm,
            encoder: self.encoder.export()?,
            decoder: self.decoder.export()?,
            dynamics: self.dynamics.export()?,
            places: None,
        })
    }
}

/// `(s - mean) / scale` for readings `s` of shape `(N, 19)`, in `s`'s dtype and device: the
/// fixed preprocessing `core`'s [`InputNormalization::apply`] does before the encoder.
pub fn normalize_readings(s: &Tensor, norm: &InputNormalization) -> Result<Tensor> {
    let (mean, scale) = norm_tensors(norm, s.dtype(), s.device())?;
    s.broadcast_sub(&mean)?.broadcast_div(&scale)
}

/// Undo [`normalize_readings`].
pub fn denormalize_readings(x: &Tensor, norm: &InputNormalization) -> Result<Tensor> {
    let (mean, scale) = norm_tensors(norm, x.dtype(), x.device())?;
    x.broadcast_mul(&scale)?.broadcast_add(&mean)
}

fn norm_tensors(
    norm: &InputNormalization,
    dtype: DType,
    device: &Device,
) -> Result<(Tensor, Tensor)> {
    let mean = Tensor::from_slice(norm.mean.as_slice(), N_ELECTRODES, device)?.to_dtype(dtype)?;
    let scale = Tensor::from_slice(norm.scale.as_slice(), N_ELECTRODES, device)?.to_dtype(dtype)?;
    Ok((mean, scale))
}

/// A parameter of `shape` named `name` under `vb`, set to `values` (row-major, `f64`, converted
/// to the builder's dtype). `vb` must be `VarMap`-backed, else the values could not be written.
fn seeded_param(vb: &VarBuilder, shape: &[usize], name: &str, values: Vec<f64>) -> Result<Tensor> {
    let t = vb.get_with_hints(shape, name, Init::Const(0.0))?;
    if !t.is_variable() {
        bail!(
            "{}.{name}: the VarBuilder must be backed by a VarMap (trainable variables)",
            vb.prefix()
        );
    }
    let value = Tensor::from_vec(values, shape, vb.device())?.to_dtype(vb.dtype())?;
    Var::from_tensor(&t)?.set(&value)?;
    Ok(t)
}

/// `v` (`F` values) repeated over `n` rows, `(n, F)`, as the product of a column of ones and
/// `v`: its gradient is then a matrix product as well. candle computes the gradient of a
/// broadcast over the batch by a reduction over the first dimension, which its CPU backend does
/// element by element with index arithmetic, several times slower than the whole rest of a
/// training step for these small layers.
pub fn repeat_rows(v: &Tensor, n: usize) -> Result<Tensor> {
    let f = v.elem_count();
    let ones = Tensor::ones((n, 1), v.dtype(), v.device())?;
    ones.matmul(&v.reshape((1, f))?)
}

/// Column means of `x` `(N, F)` as `(1, F)`, by a matrix product (see [`repeat_rows`] for why
/// not `mean_keepdim(0)`).
pub fn column_mean(x: &Tensor) -> Result<Tensor> {
    let n = x.dim(0)?;
    let w = Tensor::full(1.0 / n as f64, (1, n), x.device())?.to_dtype(x.dtype())?;
    w.matmul(x)
}

/// `tanh` as a candle operation with a cheaper forward pass than candle's own, which calls
/// libm's `tanh`/`tanhf` (through `expm1`) element by element: that was a quarter of a training
/// step. Here `tanh(x) = sign(x) (1 - 2 / (exp(2|x|) + 1))`, and below `|x| < 0.05` (where that
/// form cancels) its Taylor series to `x^9`. Error: below 1e-15 in `f64`, 2 ulp in `f32` (test
/// `fast_tanh_matches_std`); `core`'s inference uses `std` `tanh`, and the parity test holds. The
/// backward pass is `grad (1 - tanh^2)` from the result, as candle's.
#[derive(Debug, Clone, Copy)]
pub struct FastTanh;

/// See [`FastTanh`].
#[inline]
pub fn fast_tanh_f64(x: f64) -> f64 {
    let a = x.abs();
    if a < 0.05 {
        let x2 = x * x;
        // x - x^3/3 + 2x^5/15 - 17x^7/315 + 62x^9/2835
        x * (1.0
            + x2 * (-1.0 / 3.0 + x2 * (2.0 / 15.0 + x2 * (-17.0 / 315.0 + x2 * (62.0 / 2835.0)))))
    } else if a > 20.0 {
        x.signum()
    } else {
        (1.0 - 2.0 / ((2.0 * a).exp() + 1.0)).copysign(x)
    }
}

/// See [`FastTanh`].
#[inline]
pub fn fast_tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    if a < 0.05 {
        let x2 = x * x;
        x * (1.0 + x2 * (-1.0 / 3.0 + x2 * (2.0 / 15.0 + x2 * (-17.0 / 315.0))))
    } else if a > 10.0 {
        x.signum()
    } else {
        (1.0 - 2.0 / ((2.0 * a).exp() + 1.0)).copysign(x)
    }
}

impl candle_core::CustomOp1 for FastTanh {
    fn name(&self) -> &'static str {
        "fast-tanh"
    }

    fn cpu_fwd(
        &self,
        storage: &candle_core::CpuStorage,
        layout: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        use candle_core::CpuStorage;
        let Some((start, end)) = layout.contiguous_offsets() else {
            bail!("fast-tanh: the input must be contiguous");
        };
        let out = match storage {
            CpuStorage::F64(v) => {
                CpuStorage::F64(v[start..end].iter().map(|&x| fast_tanh_f64(x)).collect())
            }
            CpuStorage::F32(v) => {
                CpuStorage::F32(v[start..end].iter().map(|&x| fast_tanh_f32(x)).collect())
            }
            other => bail!(
                "fast-tanh: {:?} is not supported (f32 and f64 are)",
                candle_core::backend::BackendStorage::dtype(other)
            ),
        };
        Ok((out, layout.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some((grad_res * res.sqr()?.affine(-1.0, 1.0)?)?))
    }
}

fn detached(vars: Vec<(String, Var)>) -> Vec<(String, Tensor)> {
    vars.into_iter()
        .map(|(name, v)| (name, v.as_detached_tensor()))
        .collect()
}

fn to_f64_vec(t: &Tensor) -> Result<Vec<f64>> {
    t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()
}
