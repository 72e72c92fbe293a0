//! Inference of the paper's networks (section IV-A), with static sizes and no allocation.
//!
//! | network | layers | activations |
//! |---|---|---|
//! | encoder `f_enc` | 19-19-12-6-3 | tanh hidden, linear out |
//! | decoder `f_dec` | 3-6-12-19-19 | tanh hidden, linear out |
//! | `h_fcnnNL` | 9-15-3 | tanh hidden, linear out |
//! | `h_fcnnLL` | 3-8-15-23-30 | tanh hidden, linear out |
//!
//! Batch normalisation, used in training, is folded into the affine layers when a model is
//! exported ([`Dense::fold_batch_norm`]), so inference is affine maps and `tanh` only.

use nalgebra::{SMatrix, SVector};

use crate::{LATENT_DIM, Latent, N_ELECTRODES, Reading};

/// One fully connected layer `y = W x + b`, `W` of shape `O x I` (output by input, as in the file).
#[derive(Debug, Clone, PartialEq)]
pub struct Dense<const I: usize, const O: usize> {
    /// Weight, `O x I`.
    pub weight: SMatrix<f64, O, I>,
    /// Bias, length `O`.
    pub bias: SVector<f64, O>,
}

impl<const I: usize, const O: usize> Dense<I, O> {
    /// All weights and biases zero.
    pub fn zeros() -> Self {
        Self {
            weight: SMatrix::zeros(),
            bias: SVector::zeros(),
        }
    }

    /// `W x + b`.
    #[inline]
    pub fn affine(&self, x: &SVector<f64, I>) -> SVector<f64, O> {
        self.weight * x + self.bias
    }

    /// `tanh(W x + b)`.
    #[inline]
    pub fn tanh(&self, x: &SVector<f64, I>) -> SVector<f64, O> {
        self.affine(x).map(f64::tanh)
    }

    /// Fold a batch normalisation that follows this layer,
    /// `gamma * (W x + b - mean) / sqrt(var + eps) + beta`, into the layer itself.
    pub fn fold_batch_norm(
        &self,
        gamma: &SVector<f64, O>,
        beta: &SVector<f64, O>,
        running_mean: &SVector<f64, O>,
        running_var: &SVector<f64, O>,
        eps: f64,
    ) -> Self {
        let scale = gamma.component_div(&running_var.map(|v| (v + eps).sqrt()));
        let mut weight = self.weight;
        for (mut row, s) in weight.row_iter_mut().zip(scale.iter()) {
            row *= *s;
        }
        let bias = (self.bias - running_mean).component_mul(&scale) + beta;
        Self { weight, bias }
    }

    /// Visit each parameter tensor as `(suffix, shape, values in row-major order)`.
    pub(crate) fn for_each_tensor(&self, mut f: impl FnMut(&'static str, Vec<usize>, Vec<f64>)) {
        let mut w = Vec::with_capacity(O * I);
        for r in 0..O {
            for c in 0..I {
                w.push(self.weight[(r, c)]);
            }
        }
        f("weight", vec![O, I], w);
        f("bias", vec![O], self.bias.iter().copied().collect());
    }

    /// Build from row-major weight values and bias values; lengths are checked by the caller.
    pub(crate) fn from_row_major(weight: &[f64], bias: &[f64]) -> Self {
        Self {
            weight: SMatrix::from_row_slice(weight),
            bias: SVector::from_column_slice(bias),
        }
    }
}

/// Per-electrode input normalisation applied before the encoder: `x = (s - mean) / scale`.
#[derive(Debug, Clone, PartialEq)]
pub struct InputNormalization {
    /// Mean of the tared, filtered training readings.
    pub mean: Reading,
    /// Spread (standard deviation or range) of the same; every entry positive.
    pub scale: Reading,
}

impl InputNormalization {
    /// No normalisation.
    pub fn identity() -> Self {
        Self {
            mean: Reading::zeros(),
            scale: Reading::from_element(1.0),
        }
    }

    /// Normalise a reading.
    #[inline]
    pub fn apply(&self, s: &Reading) -> Reading {
        (s - self.mean).component_div(&self.scale)
    }

    /// Undo [`Self::apply`].
    #[inline]
    pub fn invert(&self, x: &Reading) -> Reading {
        x.component_mul(&self.scale) + self.mean
    }
}

/// The encoder `f_enc`: normalised reading (19) to latent state (3).
#[derive(Debug, Clone, PartialEq)]
pub struct Encoder {
    /// 19 -> 19, tanh.
    pub l0: Dense<N_ELECTRODES, 19>,
    /// 19 -> 12, tanh.
    pub l1: Dense<19, 12>,
    /// 12 -> 6, tanh.
    pub l2: Dense<12, 6>,
    /// 6 -> 3, linear.
    pub l3: Dense<6, LATENT_DIM>,
}

impl Encoder {
    /// `z = f_enc(x)` for a normalised reading `x`.
    #[inline]
    pub fn forward(&self, x: &Reading) -> Latent {
        self.l3
            .affine(&self.l2.tanh(&self.l1.tanh(&self.l0.tanh(x))))
    }
}

/// The decoder `f_dec`: latent state (3) to normalised reading (19), the encoder mirrored.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoder {
    /// 3 -> 6, tanh.
    pub l0: Dense<LATENT_DIM, 6>,
    /// 6 -> 12, tanh.
    pub l1: Dense<6, 12>,
    /// 12 -> 19, tanh.
    pub l2: Dense<12, 19>,
    /// 19 -> 19, linear.
    pub l3: Dense<19, N_ELECTRODES>,
}

impl Decoder {
    /// `x = f_dec(z)`, a normalised reading.
    #[inline]
    pub fn forward(&self, z: &Latent) -> Reading {
        self.l3
            .affine(&self.l2.tanh(&self.l1.tanh(&self.l0.tanh(z))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::testing::TestRng;

    #[test]
    fn batch_norm_folding_matches_the_unfolded_layer() {
        let mut rng = TestRng(3);
        let d: Dense<6, 4> = rng.dense(1.0);
        let gamma = rng.vec::<4>(1.0).map(|v| v + 1.5);
        let beta = rng.vec::<4>(1.0);
        let mean = rng.vec::<4>(1.0);
        let var = rng.vec::<4>(1.0).map(|v| v + 1.2);
        let eps = 1e-3;
        let folded = d.fold_batch_norm(&gamma, &beta, &mean, &var, eps);
        for _ in 0..10 {
            let x = rng.vec::<6>(2.0);
            let raw = d.affine(&x);
            let bn = (raw - mean)
                .component_div(&var.map(|v| (v + eps).sqrt()))
                .component_mul(&gamma)
                + beta;
            assert!((bn - folded.affine(&x)).amax() < 1e-12);
        }
    }

    #[test]
    fn normalization_round_trips() {
        let mut rng = TestRng(11);
        let n = InputNormalization {
            mean: rng.vec(100.0),
            scale: rng.vec::<19>(1.0).map(|v| v.abs() + 0.5),
        };
        let s: Reading = rng.vec(300.0);
        assert!((n.invert(&n.apply(&s)) - s).amax() < 1e-9);
    }
}
