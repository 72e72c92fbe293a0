//! The latent forward dynamics of the paper (section III-C) and its closed-form inverse dynamics
//! (section III-D), in one place: the non-linear `h_fcnnNL` ([`NonLinearDynamics`]), the locally
//! linear `h_fcnnLL` ([`LocallyLinearDynamics`]), the linear(ised) form both reduce to
//! ([`LinearDynamics`]), which method runs on which ([`Method::dynamics`]), and the one dispatch
//! from a method and a [`Query`] to an action ([`Dynamics::action`]), used by the servo step and
//! the trainer's evaluation alike. Depends on [`crate::network`] (the layers) only.
//!
//! The inverse dynamics: the action that brings the next latent state toward a target.
//!
//! Each method solves, for one model step `dt`,
//!
//! ```text
//! min_{a_t, z_{t+1}}  1/2 ||z_T - z_{t+1}||^2 + beta/2 ||a_t||^2
//! s.t.                z_{t+1} = z_t + (A z_t + B a_t + c) dt
//! ```
//!
//! whose solution is `a_t = B^T (B B^T + beta/dt^2 I)^-1 ((z_T - z_t)/dt - A z_t - c)`
//! ([`LinearDynamics::least_effort_action`]). The methods differ in where `A`, `B`, `c` come from:
//!
//! - [`Method::LocallyLinear`] (LL): `h_fcnnLL(z_t)` predicts them;
//! - [`Method::NeuralJacobian`] (NJ, the default): linearise `h_fcnnNL` at `(z_{t-1}, a_{t-1})`,
//!   `A = I/dt + J_z`, `B = J_a`, `c = -A z_{t-1} - B a_{t-1}`;
//! - [`Method::NegativeGradient`] (NG): no closed form of the optimum; the action is
//!   `-alpha d/da ||z_t + h(z_t, a) dt - z_T||^2` at `a = 0`.
//!
//! `B B^T + beta/dt^2 I` is 3 x 3 and symmetric positive definite for `beta > 0`; it is solved by
//! Cholesky, and a singular system (only possible with `beta = 0` and rank-deficient `B`) gives
//! `None` rather than a huge action.
//!
//! # Size
//!
//! Over 800 lines, of which about 300 are the tests (each inverse dynamics against an independent
//! solution); the code is the paper's section III-C and III-D in one place.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::network::Dense;
use crate::{ACTION_DIM, Action, LATENT_DIM, Latent};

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

/// Which latent forward dynamics a model carries; in files and configuration `NL`, `LL` (the
/// one place these names are written: serde, `FromStr`, `Display` and the command lines'
/// possible values, [`strum::VariantNames`], derive from it).
#[derive(
    Debug,
    Default,
    Clone,
    Copy,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::Display,
    strum::VariantNames,
)]
pub enum DynamicsKind {
    /// `h_fcnnNL`.
    #[default]
    #[serde(rename = "NL")]
    #[strum(serialize = "NL")]
    NonLinear,
    /// `h_fcnnLL`.
    #[serde(rename = "LL")]
    #[strum(serialize = "LL")]
    LocallyLinear,
}

impl DynamicsKind {
    /// Every name, as the command lines offer them.
    pub const NAMES: &'static [&'static str] = <Self as strum::VariantNames>::VARIANTS;

    /// `NL` or `LL`.
    pub fn as_str(self) -> &'static str {
        self.into()
    }

    /// The inverse dynamics a model of this dynamics runs by default: NJ for NL, LL for LL.
    pub fn default_method(self) -> Method {
        match self {
            DynamicsKind::NonLinear => Method::NeuralJacobian,
            DynamicsKind::LocallyLinear => Method::LocallyLinear,
        }
    }

    /// The methods that run on this dynamics, as text: `NJ or NG`, `LL`.
    pub fn method_names(self) -> String {
        let names: Vec<&str> = Method::ALL
            .into_iter()
            .filter(|m| m.dynamics() == self)
            .map(Method::as_str)
            .collect();
        names.join(" or ")
    }
}

/// The latent forward dynamics network of a model.
// Inline weights keep inference free of pointer chasing; a model is held once (behind an `Arc`
// in the daemon), so the size difference between the variants costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Dynamics {
    /// Non-linear: `z_dot = h_fcnnNL([z; a])`.
    NonLinear(NonLinearDynamics),
    /// Locally linear: `z_dot = A(z) z + B(z) a + c(z)`.
    LocallyLinear(LocallyLinearDynamics),
}

impl Dynamics {
    /// `B`, how the latent state's rate answers the action, where the inverse dynamics use it:
    /// NL linearised at `(z_prev, a_prev)` (as NJ and NG are), LL at `z_t`.
    #[inline]
    pub fn action_jacobian(&self, q: &Query) -> SMatrix<f64, LATENT_DIM, ACTION_DIM> {
        match self {
            Dynamics::NonLinear(nl) => nl.linearize(&q.z_prev, &q.a_prev).j_a,
            Dynamics::LocallyLinear(ll) => ll.matrices(&q.z_t).b,
        }
    }

    /// Which variant this is.
    pub fn kind(&self) -> DynamicsKind {
        match self {
            Dynamics::NonLinear(_) => DynamicsKind::NonLinear,
            Dynamics::LocallyLinear(_) => DynamicsKind::LocallyLinear,
        }
    }

    /// One Euler step of the latent dynamics, `f_dfd(z, a, dt)`.
    pub fn predict(&self, z: &Latent, a: &crate::Action, dt: f64) -> Latent {
        match self {
            Dynamics::NonLinear(nl) => nl.predict(z, a, dt),
            Dynamics::LocallyLinear(ll) => ll.predict(z, a, dt),
        }
    }
}

/// The three inverse dynamics of the paper; in files and configuration `NJ`, `LL`, `NG` (the
/// one place these names are written: serde, `FromStr`, `Display` and the command lines'
/// possible values, [`strum::VariantNames`], derive from it).
#[derive(
    Debug,
    Hash,
    Clone,
    Copy,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::Display,
    strum::VariantNames,
)]
#[strum(ascii_case_insensitive)]
pub enum Method {
    /// Neural-network Jacobian (NJ): linearised `h_fcnnNL` one model step back. Needs NL dynamics.
    #[serde(rename = "NJ", alias = "nj")]
    #[strum(serialize = "NJ")]
    NeuralJacobian,
    /// Locally linear (LL): `A`, `B`, `c` from `h_fcnnLL`. Needs LL dynamics.
    #[serde(rename = "LL", alias = "ll")]
    #[strum(serialize = "LL")]
    LocallyLinear,
    /// Negative gradient (NG) of the predicted distance at `a = 0`. Needs NL dynamics.
    #[serde(rename = "NG", alias = "ng")]
    #[strum(serialize = "NG")]
    NegativeGradient,
}

impl Method {
    /// Every name, as the command lines offer them.
    pub const NAMES: &'static [&'static str] = <Self as strum::VariantNames>::VARIANTS;

    /// Short name as written in files and configuration: `NJ`, `LL`, `NG`.
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

/// Linear (or linearised) latent dynamics `z_dot = A z + B a + c`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearDynamics {
    /// `A`, 3 x 3.
    pub a: Matrix3<f64>,
    /// `B`, 3 x 6.
    pub b: SMatrix<f64, LATENT_DIM, ACTION_DIM>,
    /// `c`, 3.
    pub c: Latent,
}

impl LinearDynamics {
    /// `z_{t+1} = z_t + (A z_t + B a_t + c) dt`.
    #[inline]
    pub fn predict(&self, z_t: &Latent, a_t: &Action, dt: f64) -> Latent {
        z_t + (self.a * z_t + self.b * a_t + self.c) * dt
    }

    /// The minimiser of `1/2 ||z_T - z_{t+1}||^2 + beta/2 ||a||^2` under [`Self::predict`]:
    /// `B^T (B B^T + beta/dt^2 I)^-1 ((z_T - z_t)/dt - A z_t - c)`. `None` when the 3 x 3 system
    /// is singular or the result is not finite.
    #[inline]
    pub fn least_effort_action(
        &self,
        z_t: &Latent,
        z_target: &Latent,
        dt: f64,
        beta: f64,
    ) -> Option<Action> {
        self.scaled_least_effort_action(
            z_t,
            z_target,
            dt,
            beta,
            &Latent::repeat(1.0),
            &Action::repeat(1.0),
        )
    }

    /// The same with the latent error weighted per dimension and the action measured in units
    /// `s` per component: the minimiser of
    /// `1/2 ||W (z_T - z_{t+1})||^2 + beta/2 ||S^-1 a||^2`, `W = diag(w)`, `S = diag(s)`, which
    /// is the paper's problem in the coordinates `W z` and `S^-1 a`:
    /// `S (W B S)^T (W B S S B^T W + beta/dt^2 I)^-1 W r`, `r` the unweighted right-hand side.
    /// A component with a small `s` is expensive; `w = s = 1` is the paper's.
    #[inline]
    pub fn scaled_least_effort_action(
        &self,
        z_t: &Latent,
        z_target: &Latent,
        dt: f64,
        beta: f64,
        w: &Latent,
        s: &Action,
    ) -> Option<Action> {
        LeastEffort::factor(&self.b, dt, beta, w, s)?.solve(self, z_t, z_target, dt, w, s)
    }
}

/// The part of [`LinearDynamics::scaled_least_effort_action`] that `B`, `dt`, `beta` and the
/// weights decide alone: `W B S` and the Cholesky factor of its 3 x 3 system. Split out so that
/// NJ, whose `B` is known one sample ahead, can factor it before the sample comes
/// ([`NjPrepared`]); the two halves are the whole computation in its order, so the action is the
/// same to the bit either way.
#[derive(Debug, Clone, Copy)]
struct LeastEffort {
    wb: SMatrix<f64, LATENT_DIM, ACTION_DIM>,
    chol: nalgebra::Cholesky<f64, nalgebra::U3>,
}

impl LeastEffort {
    /// `None` when the system is singular.
    #[inline]
    fn factor(
        b: &SMatrix<f64, LATENT_DIM, ACTION_DIM>,
        dt: f64,
        beta: f64,
        w: &Latent,
        s: &Action,
    ) -> Option<Self> {
        let wb = SMatrix::<f64, LATENT_DIM, ACTION_DIM>::from_fn(|i, j| w[i] * b[(i, j)] * s[j]);
        let m = wb * wb.transpose() + Matrix3::identity() * (beta / (dt * dt));
        Some(Self {
            wb,
            chol: m.cholesky()?,
        })
    }

    /// The action for `z_t` and the target under `lin`, whose `B` this was factored from.
    #[inline]
    fn solve(
        &self,
        lin: &LinearDynamics,
        z_t: &Latent,
        z_target: &Latent,
        dt: f64,
        w: &Latent,
        s: &Action,
    ) -> Option<Action> {
        let rhs = ((z_target - z_t) / dt - lin.a * z_t - lin.c).component_mul(w);
        let y = self.chol.solve(&rhs);
        let a = (self.wb.transpose() * y).component_mul(s);
        a.iter().all(|v| v.is_finite()).then_some(a)
    }
}

/// NJ's work that does not depend on the sample it serves: the linearisation at `(z_{t-1},
/// a_{t-1})` and the factor of its system, which the state one model step back, the model step,
/// `beta` and the weights decide. The loop computes it while it waits for the sample
/// (`servo::prepare`), which takes more than half of NJ's step off the way from sample to
/// command; [`NjPrepared::action`] gives exactly [`neural_jacobian`]'s action for a query with
/// the same such inputs (compared to the bit), and `None` for any other (compute it afresh).
/// It does not know the network: whoever holds one drops it when the model changes.
#[derive(Debug, Clone, Copy)]
pub struct NjPrepared {
    z_prev: Latent,
    a_prev: Action,
    dt: f64,
    beta: f64,
    weights: Latent,
    action_scale: Action,
    lin: LinearDynamics,
    /// `None`: the system is singular (the action is `None` too).
    system: Option<LeastEffort>,
}

impl NjPrepared {
    /// NJ's sample-free part for queries with `q`'s `z_prev`, `a_prev`, `dt`, `beta`, weights
    /// and action scale (its `z_t` and target are not used).
    pub fn new(nl: &NonLinearDynamics, q: &Query) -> Self {
        let lin = neural_jacobian_dynamics(nl, &q.z_prev, &q.a_prev, q.dt);
        let system = LeastEffort::factor(&lin.b, q.dt, q.beta, &q.weights, &q.action_scale);
        Self {
            z_prev: q.z_prev,
            a_prev: q.a_prev,
            dt: q.dt,
            beta: q.beta,
            weights: q.weights,
            action_scale: q.action_scale,
            lin,
            system,
        }
    }

    /// Whether this was prepared for `q` (every input it used equal to the bit).
    pub fn serves(&self, q: &Query) -> bool {
        fn same(a: &[f64], b: &[f64]) -> bool {
            a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
        }
        same(self.z_prev.as_slice(), q.z_prev.as_slice())
            && same(self.a_prev.as_slice(), q.a_prev.as_slice())
            && same(&[self.dt, self.beta], &[q.dt, q.beta])
            && same(self.weights.as_slice(), q.weights.as_slice())
            && same(self.action_scale.as_slice(), q.action_scale.as_slice())
    }

    /// `B` of the linearisation ([`Dynamics::action_jacobian`] for `q`) when this was prepared
    /// for `q`.
    pub fn action_jacobian(&self, q: &Query) -> Option<SMatrix<f64, LATENT_DIM, ACTION_DIM>> {
        self.serves(q).then_some(self.lin.b)
    }

    /// NJ's action for `q`: `None` when this was not prepared for it ([`Self::serves`]),
    /// `Some` of what [`neural_jacobian`] gives otherwise.
    pub fn action(&self, q: &Query) -> Option<Option<Action>> {
        if !self.serves(q) {
            return None;
        }
        Some(self.system.and_then(|sys| {
            sys.solve(
                &self.lin,
                &q.z_t,
                &q.z_target,
                q.dt,
                &q.weights,
                &q.action_scale,
            )
        }))
    }
}

/// The inputs every method may use: `f_id(z_T, z_t, z_{t-1}, a_{t-1}, dt)` of the paper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Query {
    /// Target `z_T`.
    pub z_target: Latent,
    /// Current latent state `z_t`.
    pub z_t: Latent,
    /// Latent state one model step back, `z_{t-1}`.
    pub z_prev: Latent,
    /// Action over the previous model step, `a_{t-1}`.
    pub a_prev: Action,
    /// Model step (s).
    pub dt: f64,
    /// Action regulariser `beta` (LL, NJ).
    pub beta: f64,
    /// Gradient scale `alpha` (NG).
    pub alpha: f64,
    /// Weight of each latent dimension in the distance to the target (the paper: all 1);
    /// see [`LinearDynamics::scaled_least_effort_action`].
    pub weights: Latent,
    /// Scale of each action component in the effort term (the paper: all 1); see
    /// [`LinearDynamics::scaled_least_effort_action`]. Not used by NG.
    pub action_scale: Action,
}

/// NJ: the linearisation of `h_fcnnNL` at `(z_{t-1}, a_{t-1})` in the paper's `A_bar`, `B_bar`,
/// `c_bar` form.
#[inline]
pub fn neural_jacobian_dynamics(
    nl: &NonLinearDynamics,
    z_prev: &Latent,
    a_prev: &Action,
    dt: f64,
) -> LinearDynamics {
    let lin = nl.linearize(z_prev, a_prev);
    let a = Matrix3::identity() / dt + lin.j_z;
    let b = lin.j_a;
    LinearDynamics {
        a,
        b,
        c: -(a * z_prev) - b * a_prev,
    }
}

/// NJ action (paper eq. for `a_{t,ID}` under the linearised non-linear dynamics).
#[inline]
pub fn neural_jacobian(nl: &NonLinearDynamics, q: &Query) -> Option<Action> {
    neural_jacobian_dynamics(nl, &q.z_prev, &q.a_prev, q.dt).action_for(q)
}

/// LL action.
#[inline]
pub fn locally_linear(ll: &LocallyLinearDynamics, q: &Query) -> Option<Action> {
    ll.matrices(&q.z_t).action_for(q)
}

impl LinearDynamics {
    /// [`Self::scaled_least_effort_action`] with everything from the query.
    #[inline]
    /// The least-effort action for `q` under these dynamics (LL's action when they are
    /// `h_fcnnLL(q.z_t)`'s).
    pub fn action_for(&self, q: &Query) -> Option<Action> {
        self.scaled_least_effort_action(
            &q.z_t,
            &q.z_target,
            q.dt,
            q.beta,
            &q.weights,
            &q.action_scale,
        )
    }
}

/// NG action: `-alpha * 2 dt J_a(z_t, 0)^T W^2 (z_t + h(z_t, 0) dt - z_T)`, `W = diag(weights)`.
#[inline]
pub fn negative_gradient(nl: &NonLinearDynamics, q: &Query) -> Option<Action> {
    let lin = nl.linearize(&q.z_t, &Action::zeros());
    let w2 = q.weights.component_mul(&q.weights);
    let residual = (q.z_t + lin.z_dot * q.dt - q.z_target).component_mul(&w2);
    let a = -(lin.j_a.transpose() * residual) * (2.0 * q.dt * q.alpha);
    a.iter().all(|v| v.is_finite()).then_some(a)
}

impl Method {
    /// Every method, those of the non-linear dynamics first (NJ, the default, then NG).
    pub const ALL: [Method; 3] = [
        Method::NeuralJacobian,
        Method::NegativeGradient,
        Method::LocallyLinear,
    ];

    /// The dynamics this method runs on: NJ and NG on non-linear, LL on locally linear. The one
    /// statement of the rule (the model file's check and the dispatch below both use it).
    pub fn dynamics(self) -> DynamicsKind {
        match self {
            Method::NeuralJacobian | Method::NegativeGradient => DynamicsKind::NonLinear,
            Method::LocallyLinear => DynamicsKind::LocallyLinear,
        }
    }
}

/// Why [`Dynamics::action`] gave no action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionError {
    /// The method does not run on these dynamics (see [`Method::dynamics`]).
    MethodMismatch,
    /// The method's system has no solution (singular) or a non-finite one.
    NoSolution,
}

impl Dynamics {
    /// The action of `method` for `q` under these dynamics: the one dispatch of the inverse
    /// dynamics.
    #[inline]
    pub fn action(&self, method: Method, q: &Query) -> Result<Action, ActionError> {
        let action = match (method, self) {
            (Method::NeuralJacobian, Dynamics::NonLinear(nl)) => neural_jacobian(nl, q),
            (Method::NegativeGradient, Dynamics::NonLinear(nl)) => negative_gradient(nl, q),
            (Method::LocallyLinear, Dynamics::LocallyLinear(ll)) => locally_linear(ll, q),
            _ => return Err(ActionError::MethodMismatch),
        };
        action.ok_or(ActionError::NoSolution)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::Dense;
    use crate::testing::TestRng;
    use nalgebra::{DMatrix, DVector};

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

    /// The KKT system of the paper's constrained problem, solved densely with LU:
    /// unknowns `[a (6); z1 (3); lambda (3)]`.
    fn kkt_solution(
        lin: &LinearDynamics,
        z_t: &Latent,
        z_target: &Latent,
        dt: f64,
        beta: f64,
    ) -> Action {
        let mut k = DMatrix::<f64>::zeros(12, 12);
        let mut r = DVector::<f64>::zeros(12);
        // dL/da = beta a - dt B^T lambda = 0
        for i in 0..6 {
            k[(i, i)] = beta;
            for j in 0..3 {
                k[(i, 9 + j)] = -dt * lin.b[(j, i)];
            }
        }
        // dL/dz1 = z1 - z_T + lambda = 0
        for i in 0..3 {
            k[(6 + i, 6 + i)] = 1.0;
            k[(6 + i, 9 + i)] = 1.0;
            r[6 + i] = z_target[i];
        }
        // constraint: z1 - dt B a = z_t + dt (A z_t + c)
        let rhs = z_t + (lin.a * z_t + lin.c) * dt;
        for i in 0..3 {
            k[(9 + i, 6 + i)] = 1.0;
            for j in 0..6 {
                k[(9 + i, j)] = -dt * lin.b[(i, j)];
            }
            r[9 + i] = rhs[i];
        }
        let x = k
            .lu()
            .solve(&r)
            .expect("KKT system is regular for beta > 0");
        Action::from_fn(|i, _| x[i])
    }

    fn rel_err(a: &Action, b: &Action) -> f64 {
        (a - b).norm() / b.norm().max(1e-300)
    }

    fn query(rng: &mut TestRng, beta: f64) -> Query {
        Query {
            z_target: rng.vec(1.0),
            z_t: rng.vec(1.0),
            z_prev: rng.vec(1.0),
            a_prev: rng.vec(0.2),
            dt: 0.31,
            beta,
            alpha: 1.0,
            weights: Latent::repeat(1.0),
            action_scale: Action::repeat(1.0),
        }
    }

    #[test]
    fn nj_equals_the_kkt_minimiser() {
        let mut rng = TestRng(21);
        for _ in 0..50 {
            let nl = rng.nl();
            let q = query(&mut rng, 0.1);
            let lin = neural_jacobian_dynamics(&nl, &q.z_prev, &q.a_prev, q.dt);
            let ours = neural_jacobian(&nl, &q).expect("regular");
            let kkt = kkt_solution(&lin, &q.z_t, &q.z_target, q.dt, q.beta);
            assert!(rel_err(&ours, &kkt) < 1e-6, "{ours} vs {kkt}");
        }
    }

    #[test]
    fn ll_equals_the_kkt_minimiser() {
        let mut rng = TestRng(22);
        for _ in 0..50 {
            let ll = rng.ll();
            let q = query(&mut rng, 0.1);
            let lin = ll.matrices(&q.z_t);
            let ours = locally_linear(&ll, &q).expect("regular");
            let kkt = kkt_solution(&lin, &q.z_t, &q.z_target, q.dt, q.beta);
            assert!(rel_err(&ours, &kkt) < 1e-6, "{ours} vs {kkt}");
        }
    }

    /// A second independent route: plain gradient descent on the unconstrained objective.
    #[test]
    fn ll_equals_gradient_descent_optimum() {
        let mut rng = TestRng(23);
        let ll = rng.ll();
        let q = query(&mut rng, 0.5);
        let lin = ll.matrices(&q.z_t);
        let objective_grad = |a: &Action| {
            let z1 = lin.predict(&q.z_t, a, q.dt);
            lin.b.transpose() * (z1 - q.z_target) * q.dt + a * q.beta
        };
        // Step size below 2 / L with L = dt^2 ||B||^2 + beta.
        let l = q.dt * q.dt * lin.b.norm_squared() + q.beta;
        let mut a = Action::zeros();
        for _ in 0..200_000 {
            a -= objective_grad(&a) / l;
        }
        let ours = locally_linear(&ll, &q).expect("regular");
        assert!(rel_err(&ours, &a) < 1e-6, "{ours} vs {a}");
    }

    #[test]
    fn nj_linearisation_matches_the_paper_discretisation() {
        // z_{t+1} = z_t + (I/dt + J_z) dt (z_t - z_{t-1}) + J_a dt (a_t - a_{t-1})
        let mut rng = TestRng(24);
        let nl = rng.nl();
        let q = query(&mut rng, 0.1);
        let a_t: Action = rng.vec(0.3);
        let lin = nl.linearize(&q.z_prev, &q.a_prev);
        let paper = q.z_t
            + (Matrix3::identity() / q.dt + lin.j_z) * q.dt * (q.z_t - q.z_prev)
            + lin.j_a * q.dt * (a_t - q.a_prev);
        let ours =
            neural_jacobian_dynamics(&nl, &q.z_prev, &q.a_prev, q.dt).predict(&q.z_t, &a_t, q.dt);
        assert!((paper - ours).amax() < 1e-12);
    }

    #[test]
    fn with_no_regularisation_one_step_reaches_the_target() {
        let mut rng = TestRng(25);
        for _ in 0..20 {
            let nl = rng.nl();
            let q = query(&mut rng, 0.0);
            let lin = neural_jacobian_dynamics(&nl, &q.z_prev, &q.a_prev, q.dt);
            assert!(lin.b.rank(1e-9) == 3, "random B is full rank");
            let a = neural_jacobian(&nl, &q).expect("full rank");
            let z1 = lin.predict(&q.z_t, &a, q.dt);
            assert!((z1 - q.z_target).amax() < 1e-9, "{z1} vs {}", q.z_target);

            let ll = rng.ll();
            let lin = ll.matrices(&q.z_t);
            let a = locally_linear(&ll, &q).expect("full rank");
            assert!((lin.predict(&q.z_t, &a, q.dt) - q.z_target).amax() < 1e-9);
        }
    }

    /// The weighted problem is the paper's problem in the coordinates `W z` (and, with action
    /// scales, `S^-1 a`).
    #[test]
    fn weighted_action_is_the_paper_action_in_scaled_coordinates() {
        let mut rng = TestRng(5);
        for _ in 0..50 {
            let nl = rng.nl();
            let q = query(&mut rng, 0.1);
            let w = Latent::new(1.0, 1.0, 0.3);
            let lin = neural_jacobian_dynamics(&nl, &q.z_prev, &q.a_prev, q.dt);
            let wm = Matrix3::from_diagonal(&w);
            let wi = Matrix3::from_diagonal(&w.map(|x| 1.0 / x));
            let scaled = LinearDynamics {
                a: wm * lin.a * wi,
                b: wm * lin.b,
                c: wm * lin.c,
            };
            let expected = scaled
                .least_effort_action(&(wm * q.z_t), &(wm * q.z_target), q.dt, q.beta)
                .expect("regular");
            let ours = neural_jacobian(&nl, &Query { weights: w, ..q }).expect("regular");
            assert!(rel_err(&ours, &expected) < 1e-9, "{ours} vs {expected}");
            // Action scales: the problem in `a' = S^-1 a` with `B S`.
            let sc = Action::from_column_slice(&[1.0, 0.3, 1.0, 2.0, 0.3, 0.5]);
            let sm = nalgebra::SMatrix::<f64, 6, 6>::from_diagonal(&sc);
            let scaled_b = LinearDynamics {
                b: scaled.b * sm,
                ..scaled
            };
            let expected_s = sm
                * scaled_b
                    .least_effort_action(&(wm * q.z_t), &(wm * q.z_target), q.dt, q.beta)
                    .expect("regular");
            let ours_s = neural_jacobian(
                &nl,
                &Query {
                    weights: w,
                    action_scale: sc,
                    ..q
                },
            )
            .expect("regular");
            assert!(
                rel_err(&ours_s, &expected_s) < 1e-9,
                "{ours_s} vs {expected_s}"
            );
            let unweighted = neural_jacobian(&nl, &q).expect("regular");
            assert!(
                rel_err(&ours, &unweighted) > 1e-6,
                "the weight changed nothing"
            );
        }
    }

    #[test]
    fn singular_systems_give_none_not_huge_actions() {
        let lin = LinearDynamics {
            a: Matrix3::zeros(),
            b: SMatrix::zeros(),
            c: Latent::zeros(),
        };
        assert!(
            lin.least_effort_action(&Latent::zeros(), &Latent::new(1.0, 0.0, 0.0), 0.31, 0.0)
                .is_none()
        );
        // With beta > 0 the same system is regular and asks for no action.
        let a = lin
            .least_effort_action(&Latent::zeros(), &Latent::new(1.0, 0.0, 0.0), 0.31, 0.1)
            .expect("regular");
        assert_eq!(a, Action::zeros());
    }

    #[test]
    fn ng_is_a_descent_direction() {
        let mut rng = TestRng(26);
        for _ in 0..20 {
            let nl = rng.nl();
            let q = query(&mut rng, 0.1);
            let d = |a: &Action| (nl.predict(&q.z_t, a, q.dt) - q.z_target).norm_squared();
            let a = negative_gradient(&nl, &q).expect("finite");
            let eps = 1e-4 / a.norm().max(1e-12);
            assert!(d(&(a * eps)) < d(&Action::zeros()));
        }
    }

    #[test]
    fn method_names_round_trip() {
        for m in Method::ALL {
            assert_eq!(m.as_str().parse::<Method>(), Ok(m));
            // The serde names (configuration, flight recordings) are the same.
            let json = serde_json::to_string(&m).expect("json");
            assert_eq!(json, format!("\"{}\"", m.as_str()));
            assert_eq!(serde_json::from_str::<Method>(&json).expect("back"), m);
        }
        assert!("XX".parse::<Method>().is_err());
    }
}
