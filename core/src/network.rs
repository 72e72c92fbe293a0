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

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::inverse_dynamics::LinearDynamics;
use crate::{ACTION_DIM, Action, LATENT_DIM, Latent, N_ELECTRODES, Reading};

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

/// Input width of `h_fcnnNL`: latent state and action.
pub const NL_INPUT: usize = LATENT_DIM + ACTION_DIM;
/// Hidden width of `h_fcnnNL`.
pub const NL_HIDDEN: usize = 15;

/// The non-linear latent dynamics `z_dot = h_fcnnNL([z; a])` (paper eq. for the NL LFD model).
#[derive(Debug, Clone, PartialEq)]
pub struct NonLinearDynamics {
    /// 9 -> 15, tanh.
    pub hidden: Dense<NL_INPUT, NL_HIDDEN>,
    /// 15 -> 3, linear.
    pub out: Dense<NL_HIDDEN, LATENT_DIM>,
}

/// `h_fcnnNL` and its Jacobians at one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NlLinearization {
    /// `z_dot = h(z, a)`.
    pub z_dot: Vector3<f64>,
    /// `J_z = dh/dz`, 3 x 3.
    pub j_z: Matrix3<f64>,
    /// `J_a = dh/da`, 3 x 6.
    pub j_a: SMatrix<f64, LATENT_DIM, ACTION_DIM>,
}

impl NonLinearDynamics {
    fn input(z: &Latent, a: &Action) -> SVector<f64, NL_INPUT> {
        let mut x = SVector::<f64, NL_INPUT>::zeros();
        x.fixed_rows_mut::<LATENT_DIM>(0).copy_from(z);
        x.fixed_rows_mut::<ACTION_DIM>(LATENT_DIM).copy_from(a);
        x
    }

    /// `z_dot = h_fcnnNL([z; a])`.
    #[inline]
    pub fn z_dot(&self, z: &Latent, a: &Action) -> Vector3<f64> {
        self.out.affine(&self.hidden.tanh(&Self::input(z, a)))
    }

    /// One Euler step `z + h(z, a) dt` (the paper's `f_dfd`).
    #[inline]
    pub fn predict(&self, z: &Latent, a: &Action, dt: f64) -> Latent {
        z + self.z_dot(z, a) * dt
    }

    /// `h` and its analytic Jacobians: `J = W_out diag(1 - tanh^2) W_hidden`, split into the
    /// columns of `z` and of `a`.
    #[inline]
    pub fn linearize(&self, z: &Latent, a: &Action) -> NlLinearization {
        let h = self.hidden.tanh(&Self::input(z, a));
        let z_dot = self.out.affine(&h);
        let d = h.map(|t| 1.0 - t * t);
        // W_out * diag(d): scale column k of W_out by d_k.
        let mut wd = self.out.weight;
        for (mut col, dk) in wd.column_iter_mut().zip(d.iter()) {
            col *= *dk;
        }
        let j = wd * self.hidden.weight; // 3 x 9
        NlLinearization {
            z_dot,
            j_z: j.fixed_columns::<LATENT_DIM>(0).into_owned(),
            j_a: j.fixed_columns::<ACTION_DIM>(LATENT_DIM).into_owned(),
        }
    }
}

/// Output width of `h_fcnnLL`: `vec(A)` (9), `vec(B)` (18), `c` (3).
pub const LL_OUTPUT: usize = LATENT_DIM * LATENT_DIM + LATENT_DIM * ACTION_DIM + LATENT_DIM;

/// The locally linear latent dynamics `z_dot = A(z) z + B(z) a + c(z)`, with
/// `[vec(A); vec(B); c] = h_fcnnLL(z)` (Watter et al.'s E2C form).
///
/// `vec` stacks columns (the usual definition): output `k < 9` is `A[k % 3, k / 3]`, output
/// `9 + k` (`k < 18`) is `B[k % 3, k / 3]`, and the last three are `c`.
#[derive(Debug, Clone, PartialEq)]
pub struct LocallyLinearDynamics {
    /// 3 -> 8, tanh.
    pub l0: Dense<LATENT_DIM, 8>,
    /// 8 -> 15, tanh.
    pub l1: Dense<8, 15>,
    /// 15 -> 23, tanh.
    pub l2: Dense<15, 23>,
    /// 23 -> 30, linear.
    pub out: Dense<23, LL_OUTPUT>,
}

impl LocallyLinearDynamics {
    /// `A(z)`, `B(z)`, `c(z)`.
    #[inline]
    pub fn matrices(&self, z: &Latent) -> LinearDynamics {
        let o = self
            .out
            .affine(&self.l2.tanh(&self.l1.tanh(&self.l0.tanh(z))));
        LinearDynamics {
            a: Matrix3::from_column_slice(&o.as_slice()[0..9]),
            b: SMatrix::<f64, LATENT_DIM, ACTION_DIM>::from_column_slice(&o.as_slice()[9..27]),
            c: Vector3::from_column_slice(&o.as_slice()[27..30]),
        }
    }

    /// `z_dot = A z + B a + c`.
    #[inline]
    pub fn z_dot(&self, z: &Latent, a: &Action) -> Vector3<f64> {
        let m = self.matrices(z);
        m.a * z + m.b * a + m.c
    }

    /// One Euler step `z + z_dot dt`.
    #[inline]
    pub fn predict(&self, z: &Latent, a: &Action, dt: f64) -> Latent {
        z + self.z_dot(z, a) * dt
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small deterministic generator for test weights (SplitMix64): tests must not depend on
    /// an RNG crate's version to be reproducible.
    pub(crate) struct TestRng(pub u64);
    impl TestRng {
        pub(crate) fn next_f64(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
        pub(crate) fn dense<const I: usize, const O: usize>(&mut self, scale: f64) -> Dense<I, O> {
            Dense {
                weight: SMatrix::from_fn(|_, _| self.next_f64() * scale),
                bias: SVector::from_fn(|_, _| self.next_f64() * scale * 0.5),
            }
        }
        pub(crate) fn nl(&mut self) -> NonLinearDynamics {
            NonLinearDynamics {
                hidden: self.dense(0.8),
                out: self.dense(0.8),
            }
        }
        pub(crate) fn ll(&mut self) -> LocallyLinearDynamics {
            LocallyLinearDynamics {
                l0: self.dense(0.8),
                l1: self.dense(0.8),
                l2: self.dense(0.8),
                out: self.dense(0.5),
            }
        }
        pub(crate) fn vec<const N: usize>(&mut self, scale: f64) -> SVector<f64, N> {
            SVector::from_fn(|_, _| self.next_f64() * scale)
        }
    }

    #[test]
    fn nl_jacobians_equal_finite_differences() {
        let mut rng = TestRng(7);
        for _ in 0..20 {
            let nl = rng.nl();
            let z: Latent = rng.vec(1.0);
            let a: Action = rng.vec(1.0);
            let lin = nl.linearize(&z, &a);
            assert_eq!(lin.z_dot, nl.z_dot(&z, &a));
            let h = 1e-6;
            for k in 0..NL_INPUT {
                let (mut zp, mut zm, mut ap, mut am) = (z, z, a, a);
                if k < 3 {
                    zp[k] += h;
                    zm[k] -= h;
                } else {
                    ap[k - 3] += h;
                    am[k - 3] -= h;
                }
                let fd = (nl.z_dot(&zp, &ap) - nl.z_dot(&zm, &am)) / (2.0 * h);
                let col = if k < 3 {
                    lin.j_z.column(k).into_owned()
                } else {
                    lin.j_a.column(k - 3).into_owned()
                };
                assert!(
                    (fd - col).amax() < 1e-8,
                    "column {k}: fd {fd} vs analytic {col}"
                );
            }
        }
    }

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
    fn ll_output_layout_is_column_major_vec() {
        let mut ll = LocallyLinearDynamics {
            l0: Dense::zeros(),
            l1: Dense::zeros(),
            l2: Dense::zeros(),
            out: Dense::zeros(),
        };
        for k in 0..LL_OUTPUT {
            ll.out.bias[k] = k as f64;
        }
        let m = ll.matrices(&Latent::zeros());
        assert_eq!(m.a[(1, 0)], 1.0);
        assert_eq!(m.a[(0, 1)], 3.0);
        assert_eq!(m.b[(0, 0)], 9.0);
        assert_eq!(m.b[(2, 5)], 26.0);
        assert_eq!(m.c, Vector3::new(27.0, 28.0, 29.0));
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
