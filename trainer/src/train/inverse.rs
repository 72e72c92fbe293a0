//! The inverse dynamics in candle, for `L_ID`: NJ's least-effort actions, the 3 x 3 system
//! inverted by its adjugate (candle has no batched solve).

use candle_core::Tensor;

use tactile_core::LATENT_DIM;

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
