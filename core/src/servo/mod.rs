//! The per-cycle servo step of the daemon (DESIGN.md section 3, steps 1-7), as one pure function
//! over an explicit state.
//!
//! Each tactile sample goes through: offset subtraction, the causal 1 Hz low-pass, contact
//! pressure, the encoder, inverse dynamics toward the target (with `z_{t-1}` and `a_{t-1}`
//! taken one model step back from a ring buffer), speed and acceleration limits and the dead-band,
//! and the conversion of the end-effector twist to the base frame.
//!
//! So that the servo settles and stays settled (docs/SERVO-IN-CLOSED-LOOP.md, "Holding
//! still"), two things differ from the paper's servo, each a [`ServoTuning`] field whose other
//! value gives the paper's: the filter's delay is compensated with the model's own dynamics and
//! the action scaled to a closed-loop time constant (`delay_compensation`, `time_constant_s`),
//! and the dead band has hysteresis (`resume_factor`).
//!
//! [`step`] allocates nothing, takes no lock, reads no clock and logs nothing; the same inputs
//! from the same state give bit-identical outputs. Faults (a non-finite input, an inverse
//! dynamics with no solution) give a zero twist and say why in [`CycleOutput::mode`].
//!
//! # Size
//!
//! Over 800 lines, of which about 740 are the tests (the servo's behaviour: limits, the dead band
//! and hold, delay compensation, regain, faults), kept beside the step they specify; the code
//! itself is under 500.

use nalgebra::{Matrix3, SMatrix};

use crate::dynamics::{ActionError, Dynamics, Method, NjPrepared, Query};
use crate::frames;
use crate::model::{MAX_STEP_SAMPLES, Model};
use crate::{ACTION_DIM, Action, LATENT_DIM, Latent, Reading, pressure};

mod params;
mod state;

pub use params::{ServoParams, ServoTuning};
pub use state::{OffsetEstimator, ServoSnapshot, ServoState};

/// Depth of the history ring: more than [`MAX_STEP_SAMPLES`] entries.
pub const HISTORY: usize = MAX_STEP_SAMPLES as usize + 1;

/// What the servo did this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServoMode {
    /// In contact, but disabled or without a target: zero twist.
    Idle,
    /// Pressure below the model's contact threshold: zero twist.
    NoContact,
    /// Moving toward the target (or, the contact fading, pressing to regain it:
    /// [`ServoTuning::regain_fraction`]).
    Servoing,
    /// Within the dead-band of the target: zero twist.
    TargetReached,
    /// Zero twist because of the fault named.
    Fault(Fault),
}

/// Why a cycle commanded zero twist although it could have servoed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// A raw reading, `R_e` or the target was not finite.
    NonFiniteInput,
    /// The inverse dynamics had no (finite) solution.
    NoSolution,
    /// The requested method does not fit the model's dynamics (NJ, NG need NL; LL needs LL).
    MethodMismatch,
}

/// Inputs of one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleInput {
    /// Raw electrode counts.
    pub raw: Reading,
    /// End-effector orientation in the base frame, from the latest robot state.
    pub r_e: Matrix3<f64>,
    /// Target latent state, if any.
    pub target: Option<Latent>,
    /// Whether servoing is enabled.
    pub enabled: bool,
}

/// Outputs of one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleOutput {
    /// Twist command in the base frame (what is sent to the robot).
    pub twist_base: Action,
    /// The same in the end-effector frame (the model's action).
    pub twist_ee: Action,
    /// Latent state of this sample.
    pub latent: Latent,
    /// Contact pressure `p` of the filtered reading (counts).
    pub pressure: f64,
    /// Latent distance to the target, if there is one.
    pub latent_error: Option<f64>,
    /// What the servo did.
    pub mode: ServoMode,
    /// Whether a speed or acceleration limit changed the action.
    pub limited: bool,
}

/// The largest `s <= 1` with `s * n <= max` (1 when `n` is within `max`).
fn fit(n: f64, max: f64) -> f64 {
    if n > max { max / n } else { 1.0 }
}

/// The limits of `p` on the end-effector twist `desired`: the speed along the pad's normal (the
/// end-effector z axis), the linear and the angular speed, then the change from the last command
/// `last` (the accelerations); whether anything was clipped.
///
/// Each limit scales the whole twist (or the whole change) rather than its own part: a twist is
/// a screw motion, and clipping the angular part alone would turn a roll about the contact into
/// a roll plus a translation (measured: the finger rolled off the handle). Since the last command
/// obeyed the speed limits, moving toward the speed-limited action keeps obeying them.
#[inline]
pub fn limit(desired: Action, last: &Action, p: &ServoParams) -> (Action, bool) {
    let speed = fit(desired[2].abs(), p.tuning.max_normal_speed)
        .min(fit(
            desired.fixed_rows::<3>(0).norm(),
            p.tuning.max_linear_speed,
        ))
        .min(fit(
            desired.fixed_rows::<3>(3).norm(),
            p.tuning.max_angular_speed,
        ));
    let a = desired * speed;
    let delta = a - last;
    let accel = fit(
        delta.fixed_rows::<3>(0).norm(),
        p.tuning.max_linear_accel * p.period_s,
    )
    .min(fit(
        delta.fixed_rows::<3>(3).norm(),
        p.tuning.max_angular_accel * p.period_s,
    ));
    (last + delta * accel, speed < 1.0 || accel < 1.0)
}

/// One servo cycle. See the module documentation.
pub fn step(
    model: &Model,
    params: &ServoParams,
    state: &mut ServoState,
    input: &CycleInput,
) -> CycleOutput {
    step_prepared(model, params, state, input, None)
}

/// What the next [`step`] from `state` can compute before its sample comes: NJ's linearisation
/// at the state one model step back and the factor of its system ([`NjPrepared`]), when `model`
/// runs NJ and the finger is in contact with a history (else `None`). The loop computes it while
/// it waits for the sample and hands it to [`step_prepared`]; dropped when the model changes.
pub fn prepare(model: &Model, params: &ServoParams, state: &ServoState) -> Option<NjPrepared> {
    let method = params.method.unwrap_or(model.meta.inverse_dynamics);
    let (Method::NeuralJacobian, Dynamics::NonLinear(nl)) = (method, &model.dynamics) else {
        return None;
    };
    if !state.history_valid {
        return None;
    }
    // Only the fields NJ's sample-free part reads are meaningful here.
    let q = query(model, params, state, Latent::zeros(), Latent::zeros());
    Some(NjPrepared::new(nl, &q))
}

/// [`step`], with NJ's sample-free part computed ahead ([`prepare`]) when it was prepared for
/// this step's query (else computed here): the output is the same to the bit either way.
pub fn step_prepared(
    model: &Model,
    params: &ServoParams,
    state: &mut ServoState,
    input: &CycleInput,
    prepared: Option<&NjPrepared>,
) -> CycleOutput {
    let finite_input = input.raw.iter().all(|v| v.is_finite())
        && input.r_e.iter().all(|v| v.is_finite())
        && input.target.is_none_or(|t| t.iter().all(|v| v.is_finite()));
    if !finite_input {
        // Keep the filter and history untouched: one bad sample must not poison them.
        state.last_command = Action::zeros();
        return CycleOutput {
            twist_base: Action::zeros(),
            twist_ee: Action::zeros(),
            latent: state.z_hist[state.back(1)],
            pressure: pressure(&state.filtered),
            latent_error: None,
            mode: ServoMode::Fault(Fault::NonFiniteInput),
            limited: false,
        };
    }

    // 1-2. offsets, causal low-pass
    let tared = input.raw - state.offsets;
    state.filtered = state.filter.step(&tared);
    // 3. pressure
    let p = pressure(&state.filtered);
    // 4. encoder
    let z = model.encode(&state.filtered);
    let latent_error = input.target.map(|t| (t - z).norm());

    let in_contact = p >= model.meta.contact_threshold;
    let fading = !in_contact
        && state.regain_left > 0
        && input.enabled
        && input.target.is_some()
        && p >= params.tuning.regain_fraction * model.meta.contact_threshold;
    let (mode, command, limited) = if fading {
        // Still touching, lightly: press along the pad's normal (it faces -z) to regain it.
        // With the delay compensated the history goes on through the fade (the filtered
        // readings still show the motion before it); the paper's servo starts afresh.
        if !params.tuning.delay_compensation {
            state.history_valid = false;
        }
        state.regain_left -= 1;
        let mut desired = Action::zeros();
        desired[2] = -0.5 * params.tuning.max_normal_speed;
        let (a, limited) = limit(desired, &state.last_command, params);
        (ServoMode::Servoing, a, limited)
    } else if !in_contact {
        state.history_valid = false;
        state.regain_left = 0;
        state.holding = false;
        (ServoMode::NoContact, Action::zeros(), false)
    } else {
        in_contact_step(model, params, state, z, input, prepared)
    };
    if in_contact || (fading && state.history_valid) {
        let seen = state.seen_command(params, &command);
        state.push(z, seen);
    }
    state.last_command = command;

    // 7. frame conversion
    let twist_base = frames::ee_to_base(&input.r_e, &command);
    CycleOutput {
        twist_base,
        twist_ee: command,
        latent: z,
        pressure: p,
        latent_error,
        mode,
        limited,
    }
}

/// A cycle in contact: the history started if contact just began, then idle, held at the
/// target (within the dead band, or the resume band while holding) or servoing toward it.
#[inline]
fn in_contact_step(
    model: &Model,
    params: &ServoParams,
    state: &mut ServoState,
    z: Latent,
    input: &CycleInput,
    prepared: Option<&NjPrepared>,
) -> (ServoMode, Action, bool) {
    if !state.history_valid {
        // Contact begins: the finger was at rest here, as far as the model can know.
        state.z_hist = [z; HISTORY];
        state.a_hist = [Action::zeros(); HISTORY];
        state.cmd_s1 = [0.0; ACTION_DIM];
        state.cmd_s2 = [0.0; ACTION_DIM];
        state.moved = Action::zeros();
        state.moved_s1 = [0.0; ACTION_DIM];
        state.moved_s2 = [0.0; ACTION_DIM];
        state.lead = Action::zeros();
        state.history_valid = true;
    }
    if !(input.enabled && input.target.is_some()) {
        state.holding = false;
    }
    // The dead band, wider while holding (hysteresis): a held servo resumes only when the
    // error grows past `resume_factor` times it.
    let band = params.tuning.deadband
        * if state.holding {
            params.tuning.resume_factor
        } else {
            1.0
        };
    match (input.enabled, input.target) {
        (true, Some(target)) => {
            let q = query(model, params, state, z, target);
            let (z_now, lin) = state.latent_now(model, params, &q, prepared);
            if (target - z_now).norm() <= band {
                // Without hysteresis (the paper's) there is no holding to remember.
                state.holding = params.tuning.resume_factor > 1.0;
                (ServoMode::TargetReached, Action::zeros(), false)
            } else {
                state.holding = false;
                // Servoing in contact: a fade from here may be pressed for `regain_s`.
                state.regain_left = (params.tuning.regain_s / params.period_s).round() as u32;
                servo_toward(
                    model,
                    params,
                    &state.last_command,
                    q,
                    (z_now, lin),
                    prepared,
                )
            }
        }
        _ => (ServoMode::Idle, Action::zeros(), false),
    }
}

/// The inverse dynamics' query for the latent state `z` and the target, from `state`'s
/// history, the model and the tuning.
#[inline]
fn query(
    model: &Model,
    params: &ServoParams,
    state: &ServoState,
    z: Latent,
    target: Latent,
) -> Query {
    let (z_prev, a_prev) = state.one_step_back(model.meta.step_samples as usize);
    Query {
        z_target: target,
        z_t: z,
        z_prev,
        a_prev,
        dt: model.dt(),
        beta: model.meta.beta,
        alpha: model.meta.ng_alpha,
        weights: Latent::new(1.0, 1.0, params.tuning.pressure_weight),
        action_scale: Action::from_column_slice(&params.tuning.action_scale),
    }
}

/// Steps 5 and 6 in contact with a target outside the dead-band: the inverse dynamics' action
/// toward the point of the way to the target that the time constant asks for (from the latent
/// state `z_now` the filter's delay hides, under delay compensation), with the optional pressure
/// hold, within the limits; the mode, the command (end-effector frame) and whether a limit
/// changed it. `q` is the query for the target itself.
#[inline]
fn servo_toward(
    model: &Model,
    params: &ServoParams,
    last: &Action,
    q: Query,
    (z_now, lin): (Latent, Option<Linearised>),
    prepared: Option<&NjPrepared>,
) -> (ServoMode, Action, bool) {
    let (z, target) = (q.z_t, q.z_target);
    // Under delay compensation, toward the target from the state now: the target as far ahead
    // of the filtered `z` as it is of `z_now`.
    let q = match lin {
        Some(_) => Query {
            z_target: z + (target - z_now),
            ..q
        },
        None => q,
    };
    let method = params.method.unwrap_or(model.meta.inverse_dynamics);
    let ahead = prepared
        .filter(|_| method == Method::NeuralJacobian)
        .and_then(|p| p.action(&q));
    let ll = lin
        .and_then(|l| l.ll)
        .filter(|_| method == Method::LocallyLinear);
    let action = match (ahead, ll) {
        (Some(a), _) => a.ok_or(ActionError::NoSolution),
        // The same as the dispatch's `locally_linear` (its `z_t` is this `z`), computed once.
        (None, Some(at_z)) => at_z.action_for(&q).ok_or(ActionError::NoSolution),
        (None, None) => model.dynamics.action(method, &q),
    };
    let mut desired = match action {
        Ok(a) => a,
        Err(ActionError::MethodMismatch) => {
            return (
                ServoMode::Fault(Fault::MethodMismatch),
                Action::zeros(),
                false,
            );
        }
        Err(ActionError::NoSolution) => {
            return (ServoMode::Fault(Fault::NoSolution), Action::zeros(), false);
        }
    };
    desired = shape(
        desired,
        lin.as_ref().map(|l| &l.b),
        &(target - z_now),
        target[2] - z[2],
        &q,
        params,
    );
    let (a, limited) = limit(desired, last, params);
    (ServoMode::Servoing, a, limited)
}

/// The inverse dynamics' action `desired` made the servo's: scaled to the time constant when
/// `b` is given (under delay compensation; `e` the latent error it removes), and with the
/// optional pressure hold from the latent pressure error: the motion along the pad's normal
/// comes from it instead of the inverse dynamics (the pad faces -z, so pressing is -z).
#[inline]
fn shape(
    mut desired: Action,
    b: Option<&SMatrix<f64, LATENT_DIM, ACTION_DIM>>,
    e: &Latent,
    pressure_error: f64,
    q: &Query,
    params: &ServoParams,
) -> Action {
    if let Some(b) = b {
        desired *= time_constant_scale(b, &desired, e, q, params);
    }
    if params.tuning.pressure_gain > 0.0 {
        desired[2] = -params.tuning.pressure_gain * pressure_error;
    }
    desired
}

/// The servo's action toward `q.z_target` from `q.z_t` when nothing it commanded is still
/// hidden by the readings' filter: the inverse dynamics' action (the method of `params`, else
/// the model's), scaled to the time constant under delay compensation, with the pressure hold;
/// before the limits, which scale the whole twist and keep its direction. What the trainer's
/// validation compares with the demonstrated motion (`tactile_trainer::validation`).
///
/// # Errors
///
/// As [`Model::dynamics`]' `action`: a method the model's dynamics do not support, or no
/// solution.
pub fn action_toward(
    model: &Model,
    params: &ServoParams,
    q: &Query,
) -> Result<Action, ActionError> {
    let method = params.method.unwrap_or(model.meta.inverse_dynamics);
    let desired = model.dynamics.action(method, q)?;
    let b = params
        .tuning
        .delay_compensation
        .then(|| model.dynamics.action_jacobian(q));
    Ok(shape(
        desired,
        b.as_ref(),
        &(q.z_target - q.z_t),
        q.z_target[2] - q.z_t[2],
        q,
        params,
    ))
}

/// What the delay compensation linearised: `B` ([`Dynamics::action_jacobian`]), and for an LL
/// model its whole linearisation at `z_t`, which its action needs too (computed once).
#[derive(Debug, Clone, Copy)]
struct Linearised {
    b: SMatrix<f64, LATENT_DIM, ACTION_DIM>,
    ll: Option<crate::dynamics::LinearDynamics>,
}

/// The scale that makes `action`'s latent rate along the error `e` (weighted as the inverse
/// dynamics weigh it) `e / tau`, `tau` the closed-loop time constant
/// ([`ServoTuning::time_constant_s`], one model step when 0): the least-squares `k` of
/// `k W B a = W e / tau`. The inverse dynamics' regularisation shrinks its action by how well
/// `B` is excited, so near the target the approach crawled; scaled, the error decays with the
/// time constant in every direction the action moves it. At most [`MAX_ACTION_SCALE`]; 1 when
/// the action does not move the state toward the target (there the inverse dynamics' own answer
/// stands).
#[inline]
fn time_constant_scale(
    b: &SMatrix<f64, LATENT_DIM, ACTION_DIM>,
    action: &Action,
    e: &Latent,
    q: &Query,
    params: &ServoParams,
) -> f64 {
    let tau = if params.tuning.time_constant_s > 0.0 {
        params.tuning.time_constant_s
    } else {
        q.dt
    };
    let rate = (b * action).component_mul(&q.weights);
    let wanted = e.component_mul(&q.weights) / tau;
    let rr = rate.norm_squared();
    let k = rate.dot(&wanted) / rr;
    if rr > 0.0 && k.is_finite() && k > 0.0 {
        k.min(MAX_ACTION_SCALE)
    } else {
        1.0
    }
}

/// The largest factor the time constant's scaling multiplies the inverse dynamics' action by: far
/// larger would mean the model sees the action barely moving the latent state, where its
/// direction is not to be trusted either (the limits clip what remains).
pub const MAX_ACTION_SCALE: f64 = 10.0;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::DynamicsKind;
    use crate::filter::Biquad;
    use crate::testing::random_model;
    use nalgebra::Rotation3;

    const OFFSET: f64 = 2500.0;

    /// A contact that presses and slides: electrodes dip below their offset by a bump that
    /// travels along the electrode index.
    fn raw_at(k: usize) -> Reading {
        let t = k as f64 * 0.01;
        let centre = 9.0 + 6.0 * (0.3 * t).sin();
        let depth = if (k / 700) % 4 == 3 {
            0.0
        } else {
            120.0 + 60.0 * (0.5 * t).cos()
        };
        Reading::from_fn(|i, _| {
            OFFSET - depth * (-((i as f64 - centre) / 3.0).powi(2)).exp() + ((k * 7 + i) % 5) as f64
        })
    }

    fn r_e_at(k: usize) -> Matrix3<f64> {
        Rotation3::from_euler_angles(0.1, 0.2 + k as f64 * 1e-4, -0.3).into_inner()
    }

    fn run(model: &Model, params: &ServoParams, n: usize) -> Vec<CycleOutput> {
        let mut state = ServoState::new(Reading::from_element(OFFSET));
        (0..n)
            .map(|k| {
                let input = CycleInput {
                    raw: raw_at(k),
                    r_e: r_e_at(k),
                    target: Some(Latent::new(0.3, -0.2, 0.5)),
                    enabled: true,
                };
                step(model, params, &mut state, &input)
            })
            .collect()
    }

    fn bits(o: &CycleOutput) -> Vec<u64> {
        o.twist_base
            .iter()
            .chain(o.twist_ee.iter())
            .chain(o.latent.iter())
            .chain([o.pressure, o.latent_error.unwrap_or(-1.0)].iter())
            .map(|v| v.to_bits())
            .collect()
    }

    #[test]
    fn a_state_restored_from_its_snapshot_continues_bit_for_bit() {
        let model = random_model(9, DynamicsKind::NonLinear);
        let params = ServoParams::default();
        let mut state = ServoState::new(Reading::from_element(OFFSET));
        let input = |k: usize| CycleInput {
            raw: raw_at(k),
            r_e: r_e_at(k),
            target: Some(Latent::new(0.3, -0.2, 0.5)),
            enabled: true,
        };
        for k in 0..500 {
            step(&model, &params, &mut state, &input(k));
        }
        let snap = state.snapshot();
        let mut restored = ServoState::from_snapshot(&snap).expect("head in range");
        assert_eq!(restored, state);
        for k in 500..1500 {
            let a = step(&model, &params, &mut state, &input(k));
            let b = step(&model, &params, &mut restored, &input(k));
            assert_eq!(bits(&a), bits(&b), "cycle {k}");
        }
        let bad = ServoSnapshot {
            head: HISTORY,
            ..snap
        };
        assert!(ServoState::from_snapshot(&bad).is_none());
    }

    /// NJ's part computed before the sample gives the same step to the bit, and is used: every
    /// servoing step with a history was served by what was prepared before it. One prepared
    /// for another state (here, one step stale) is not used.
    #[test]
    fn a_step_with_nj_prepared_ahead_is_the_same_to_the_bit() {
        let model = random_model(9, DynamicsKind::NonLinear);
        let params = ServoParams::default();
        let mut plain = ServoState::new(Reading::from_element(OFFSET));
        let mut ahead = plain.clone();
        let (mut served, mut servoing, mut stale_serves) = (0, 0, 0);
        let mut stale: Option<NjPrepared> = None;
        for k in 0..6000 {
            let input = CycleInput {
                raw: raw_at(k),
                r_e: r_e_at(k),
                target: Some(Latent::new(0.3, -0.2, 0.5)),
                enabled: true,
            };
            let prepared = prepare(&model, &params, &ahead);
            if let Some(p) = &prepared {
                let q = query(&model, &params, &ahead, Latent::zeros(), Latent::zeros());
                served += usize::from(p.serves(&q));
                stale_serves += usize::from(stale.as_ref().is_some_and(|old| old.serves(&q)));
            }
            // Every other step gets the one prepared for the step before (stale): not used.
            let given = if k % 2 == 0 {
                prepared.as_ref()
            } else {
                stale.as_ref()
            };
            let a = step(&model, &params, &mut plain, &input);
            let b = step_prepared(&model, &params, &mut ahead, &input, given);
            assert_eq!(bits(&a), bits(&b), "cycle {k}");
            assert_eq!(a.mode, b.mode, "cycle {k}");
            servoing += usize::from(a.mode == ServoMode::Servoing);
            stale = prepared;
        }
        assert!(servoing > 1000, "{servoing} servoing steps");
        assert!(served > 1000, "{served} steps prepared for");
        // The stale one fits only where the history stood still (out of contact): so the odd
        // steps above did run with one that does not fit, and were computed afresh.
        assert!(stale_serves < served / 2, "{stale_serves} of {served}");
        // Another model's method (LL) prepares nothing.
        let ll = random_model(9, DynamicsKind::LocallyLinear);
        assert!(prepare(&ll, &params, &ahead).is_none());
    }

    #[test]
    fn identical_input_gives_bit_identical_output_over_10000_cycles() {
        for kind in [DynamicsKind::NonLinear, DynamicsKind::LocallyLinear] {
            let model = random_model(9, kind);
            let params = ServoParams::default();
            let a = run(&model, &params, 10_000);
            let b = run(&model, &params, 10_000);
            let mut modes = std::collections::HashSet::new();
            for (k, (x, y)) in a.iter().zip(&b).enumerate() {
                assert_eq!(bits(x), bits(y), "cycle {k}");
                assert_eq!(x.mode, y.mode, "cycle {k}");
                modes.insert(format!("{:?}", x.mode));
            }
            // The run must exercise the interesting paths, or the test shows little.
            assert!(
                modes.contains("Servoing") && modes.contains("NoContact"),
                "{kind}: {modes:?}"
            );
        }
    }

    #[test]
    fn action_toward_is_the_inverse_dynamics_shaped_as_the_servo_shapes_it() {
        let model = random_model(5, DynamicsKind::NonLinear);
        let q = Query {
            z_target: Latent::new(0.4, -0.1, 0.3),
            z_t: Latent::new(0.1, 0.1, 0.2),
            z_prev: Latent::new(0.05, 0.12, 0.2),
            a_prev: Action::new(0.002, 0.0, 0.0, 0.1, 0.0, 0.0),
            dt: model.dt(),
            beta: model.meta.beta,
            alpha: model.meta.ng_alpha,
            weights: Latent::new(1.0, 1.0, 0.3),
            action_scale: Action::repeat(1.0),
        };
        let method = model.meta.inverse_dynamics;
        let raw = model.dynamics.action(method, &q).expect("solution");
        // The paper's servo: the inverse dynamics' action as it is.
        let mut p = ServoParams::default();
        p.tuning.delay_compensation = false;
        p.tuning.pressure_gain = 0.0;
        assert_eq!(action_toward(&model, &p, &q), Ok(raw));
        // The pressure hold replaces the normal motion by the latent pressure error's.
        p.tuning.pressure_gain = 0.05;
        let held = action_toward(&model, &p, &q).expect("solution");
        assert!((held[2] + 0.05 * 0.1).abs() < 1e-15, "{held:?}");
        assert_eq!(held.fixed_rows::<2>(0), raw.fixed_rows::<2>(0));
        // Under delay compensation the action is scaled to the time constant, its direction
        // kept (but for the pressure hold's component).
        p.tuning.pressure_gain = 0.0;
        p.tuning.delay_compensation = true;
        let scaled = action_toward(&model, &p, &q).expect("solution");
        let k = scaled[0] / raw[0];
        assert!(
            k > 0.0 && (scaled - raw * k).norm() < 1e-12 * raw.norm(),
            "{scaled:?} {raw:?}"
        );
    }

    #[test]
    fn limits_scale_the_whole_twist_and_keep_its_direction() {
        let p = ServoParams::default();
        // A roll about a contact 7 mm off the axis, far over the angular limit: v = c x w.
        let desired = Action::new(0.0, -0.0076, -0.0061, 1.38, 0.0, 0.0);
        // From a last command already close to it, so only the speed limits act.
        let last = desired * (p.tuning.max_angular_speed / 1.38);
        let (a, limited) = limit(desired, &last, &p);
        assert!(limited);
        let s = a[3] / desired[3];
        assert!(s > 0.0 && s < 1.0);
        assert!(
            (a - desired * s).norm() < 1e-15,
            "{a:?} is not {s} x {desired:?}"
        );
        assert!(a.fixed_rows::<3>(3).norm() <= p.tuning.max_angular_speed * (1.0 + 1e-12));
        assert!(a[2].abs() <= p.tuning.max_normal_speed * (1.0 + 1e-12));
        // An acceleration limit scales the change as a whole too.
        let (b, _) = limit(desired, &Action::zeros(), &p);
        let k = b[3] / a[3];
        assert!((b - a * k).norm() < 1e-15, "{b:?} is not {k} x {a:?}");
    }

    #[test]
    fn limits_hold_on_every_cycle() {
        let model = random_model(10, DynamicsKind::NonLinear);
        let params = ServoParams::default();
        let out = run(&model, &params, 5000);
        let mut last = Action::zeros();
        let mut limited = 0;
        for o in &out {
            let t = &o.twist_ee;
            assert!(t.fixed_rows::<3>(0).norm() <= params.tuning.max_linear_speed * (1.0 + 1e-12));
            assert!(t.fixed_rows::<3>(3).norm() <= params.tuning.max_angular_speed * (1.0 + 1e-12));
            if o.mode == ServoMode::Servoing {
                let d = t - last;
                assert!(
                    d.fixed_rows::<3>(0).norm()
                        <= params.tuning.max_linear_accel * params.period_s * (1.0 + 1e-9)
                );
                assert!(
                    d.fixed_rows::<3>(3).norm()
                        <= params.tuning.max_angular_accel * params.period_s * (1.0 + 1e-9)
                );
            } else {
                assert_eq!(*t, Action::zeros(), "{:?} must command zero", o.mode);
            }
            limited += usize::from(o.limited);
            last = *t;
        }
        assert!(limited > 0, "limits never engaged: the test shows nothing");
    }

    /// With the pressure hold on, the normal component is the pressure loop's, the others NJ's.
    #[test]
    fn the_pressure_hold_sets_the_normal_speed_from_the_pressure_error() {
        let model = random_model(11, DynamicsKind::NonLinear);
        let free = ServoParams {
            tuning: ServoTuning {
                max_linear_speed: 1e9,
                max_angular_speed: 1e9,
                max_normal_speed: 1e9,
                max_linear_accel: 1e12,
                max_angular_accel: 1e12,
                deadband: 0.0,
                pressure_gain: 0.0,
                ..ServoTuning::default()
            },
            ..ServoParams::default()
        };
        let hold = ServoParams {
            tuning: ServoTuning {
                pressure_gain: 0.05,
                ..free.tuning
            },
            ..free
        };
        let target = Latent::new(0.3, -0.2, 0.5);
        let (a, b) = (run(&model, &free, 300), run(&model, &hold, 300));
        let mut checked = 0;
        for (x, y) in a.iter().zip(&b) {
            if x.mode != ServoMode::Servoing || y.mode != ServoMode::Servoing {
                continue;
            }
            assert_eq!(y.twist_ee[2], -0.05 * (target[2] - y.latent[2]));
            checked += 1;
        }
        assert!(checked > 100, "only {checked} cycles checked");
        // Same inputs until the first command, so the first servoing cycle agrees elsewhere.
        let first = a
            .iter()
            .zip(&b)
            .find(|(x, _)| x.mode == ServoMode::Servoing)
            .expect("servoing");
        for j in [0, 1, 3, 4, 5] {
            assert_eq!(first.0.twist_ee[j], first.1.twist_ee[j], "component {j}");
        }
    }

    /// A contact fading while servoing is pressed along -z at half the normal speed limit,
    /// only while it is felt above `regain_fraction` of the threshold and for `regain_s` at
    /// most; a contact lost for good, or one never servoed on, gets zero twist.
    #[test]
    fn a_fading_contact_is_pressed_for_a_bounded_time() {
        let model = random_model(12, DynamicsKind::NonLinear);
        let params = ServoParams::default();
        let threshold = model.meta.contact_threshold;
        let press = |p: f64| Reading::from_element(OFFSET - p);
        let target = Some(Latent::new(0.3, -0.2, 0.5));
        // Pressed hard, servoing; then the pressure eases down to `light` over 4 s (slowly: a
        // step would make the 1 Hz filter overshoot below it) and stays there.
        let trace = |light: f64, enabled: bool| {
            let mut state = ServoState::new(Reading::from_element(OFFSET));
            let mut out = Vec::new();
            for k in 0..1200 {
                let eased = ((k as f64 - 300.0) / 400.0).clamp(0.0, 1.0);
                let raw = press(200.0 + (light - 200.0) * eased);
                let input = CycleInput {
                    raw,
                    r_e: Matrix3::identity(),
                    target,
                    enabled,
                };
                out.push(step(&model, &params, &mut state, &input));
            }
            out
        };
        let fading = trace(0.7 * threshold, true);
        let pressing: Vec<&CycleOutput> = fading
            .iter()
            .filter(|o| o.pressure < threshold && o.mode == ServoMode::Servoing)
            .collect();
        let cycles = (params.tuning.regain_s / params.period_s).round() as usize;
        assert_eq!(pressing.len(), cycles, "pressed for regain_s");
        let v = 0.5 * params.tuning.max_normal_speed;
        // The last servo command ramps away within the acceleration limits (under half a
        // second here); from there on only the press along z is left.
        for o in &pressing[50..] {
            let mut only_z = o.twist_ee;
            only_z[2] = 0.0;
            assert!(only_z.norm() < 1e-12 * v, "only along z: {:?}", o.twist_ee);
        }
        // After the acceleration ramp, at half the normal speed limit, pressing (-z).
        assert!((pressing[cycles - 1].twist_ee[2] + v).abs() < 1e-12 * v);
        // Then off contact: zero twist.
        let last = fading.last().expect("cycles");
        assert_eq!(
            (last.mode, last.twist_ee),
            (ServoMode::NoContact, Action::zeros())
        );
        // Felt under the fraction (the surface gone): no pressing once it is below.
        let gone = trace(0.2 * threshold, true);
        for o in gone
            .iter()
            .filter(|o| o.pressure < params.tuning.regain_fraction * threshold)
        {
            assert_eq!(
                (o.mode, o.twist_ee),
                (ServoMode::NoContact, Action::zeros())
            );
        }
        // Not servoing (disabled): never pressed.
        for o in trace(0.7 * threshold, false)
            .iter()
            .filter(|o| o.pressure < threshold)
        {
            assert_eq!(
                (o.mode, o.twist_ee),
                (ServoMode::NoContact, Action::zeros())
            );
        }
    }

    /// With limits out of the way, the servo's action is exactly NJ on the history it kept:
    /// `z_{t-1}` is the latent state `k` cycles back and `a_{t-1}` the mean command since.
    #[test]
    fn servo_uses_one_model_step_of_history() {
        let model = random_model(11, DynamicsKind::NonLinear);
        let crate::dynamics::Dynamics::NonLinear(nl) = &model.dynamics else {
            unreachable!()
        };
        let params = ServoParams {
            tuning: ServoTuning {
                max_linear_speed: 1e9,
                max_angular_speed: 1e9,
                max_linear_accel: 1e12,
                max_angular_accel: 1e12,
                max_normal_speed: 1e9,
                deadband: 0.0,
                // The NJ action exactly: no pressure hold replacing its normal component, and
                // the paper's one-step servo (no delay compensation, which shifts the target
                // by the lead and scales the action).
                pressure_gain: 0.0,
                delay_compensation: false,
                ..ServoTuning::default()
            },
            ..ServoParams::default()
        };
        let out = run(&model, &params, 600);
        let k = model.meta.step_samples as usize;
        let target = Latent::new(0.3, -0.2, 0.5);
        let mut checked = 0;
        for t in k..out.len() {
            let window = &out[t - k..t];
            if out[t].mode != ServoMode::Servoing
                || window.iter().any(|o| o.mode != ServoMode::Servoing)
            {
                continue;
            }
            let a_prev = window.iter().map(|o| o.twist_ee).sum::<Action>() / k as f64;
            let q = Query {
                z_target: target,
                z_t: out[t].latent,
                z_prev: out[t - k].latent,
                a_prev,
                dt: model.dt(),
                beta: model.meta.beta,
                alpha: model.meta.ng_alpha,
                weights: Latent::new(1.0, 1.0, params.tuning.pressure_weight),
                action_scale: Action::from_column_slice(&params.tuning.action_scale),
            };
            let expected = crate::dynamics::neural_jacobian(nl, &q).expect("regular");
            assert!(
                (expected - out[t].twist_ee).amax() <= 1e-12 * expected.amax().max(1.0),
                "cycle {t}"
            );
            checked += 1;
        }
        assert!(checked > 100, "only {checked} cycles checked");
    }

    #[test]
    fn no_contact_deadband_disabled_and_faults_give_zero() {
        let model = random_model(12, DynamicsKind::NonLinear);
        let params = ServoParams::default();
        let offsets = Reading::from_element(OFFSET);
        let press = Reading::from_element(OFFSET - 200.0);
        let base = CycleInput {
            raw: press,
            r_e: Matrix3::identity(),
            target: None,
            enabled: true,
        };

        // At rest (no pressure) the servo never moves.
        let mut s = ServoState::new(offsets);
        let o = step(
            &model,
            &params,
            &mut s,
            &CycleInput {
                raw: offsets,
                ..base
            },
        );
        assert_eq!(
            (o.mode, o.twist_base),
            (ServoMode::NoContact, Action::zeros())
        );

        // In contact without a target: idle.
        let mut s = ServoState::new(offsets);
        let o = step(&model, &params, &mut s, &base);
        assert_eq!((o.mode, o.twist_base), (ServoMode::Idle, Action::zeros()));

        // Target at the current latent state: reached.
        let z = o.latent;
        let o = step(
            &model,
            &params,
            &mut s,
            &CycleInput {
                target: Some(z),
                ..base
            },
        );
        assert_eq!(
            (o.mode, o.twist_base),
            (ServoMode::TargetReached, Action::zeros())
        );

        // Disabled with a far target: idle.
        let far = Some(z + Latent::new(1.0, 0.0, 0.0));
        let o = step(
            &model,
            &params,
            &mut s,
            &CycleInput {
                target: far,
                enabled: false,
                ..base
            },
        );
        assert_eq!(o.mode, ServoMode::Idle);

        // Enabled with a far target: moves.
        let o = step(
            &model,
            &params,
            &mut s,
            &CycleInput {
                target: far,
                ..base
            },
        );
        assert_eq!(o.mode, ServoMode::Servoing);
        assert!(o.twist_base.norm() > 0.0);

        // NaN anywhere: zero twist, state untouched.
        let before = s.clone();
        let mut nan_raw = press;
        nan_raw[4] = f64::NAN;
        for bad in [
            CycleInput {
                raw: nan_raw,
                target: far,
                ..base
            },
            CycleInput {
                r_e: Matrix3::from_element(f64::NAN),
                target: far,
                ..base
            },
            CycleInput {
                target: Some(Latent::new(f64::INFINITY, 0.0, 0.0)),
                ..base
            },
        ] {
            let o = step(&model, &params, &mut s, &bad);
            assert_eq!(
                (o.mode, o.twist_base),
                (ServoMode::Fault(Fault::NonFiniteInput), Action::zeros())
            );
        }
        assert_eq!(s.filtered(), before.filtered());

        // A method that does not fit the model: fault, zero.
        let ll_params = ServoParams {
            method: Some(Method::LocallyLinear),
            ..params
        };
        let o = step(
            &model,
            &ll_params,
            &mut s,
            &CycleInput {
                target: far,
                ..base
            },
        );
        assert_eq!(
            (o.mode, o.twist_base),
            (ServoMode::Fault(Fault::MethodMismatch), Action::zeros())
        );

        // NG on the same NL model is fine.
        let ng = ServoParams {
            method: Some(Method::NegativeGradient),
            ..params
        };
        let o = step(
            &model,
            &ng,
            &mut s,
            &CycleInput {
                target: far,
                ..base
            },
        );
        assert_eq!(o.mode, ServoMode::Servoing);
    }

    #[test]
    fn frame_conversion_uses_r_e() {
        let model = random_model(13, DynamicsKind::NonLinear);
        let params = ServoParams::default();
        let r = Rotation3::from_euler_angles(0.4, -0.7, 1.1).into_inner();
        let mut s = ServoState::new(Reading::from_element(OFFSET));
        let input = CycleInput {
            raw: Reading::from_element(OFFSET - 200.0),
            r_e: r,
            target: Some(Latent::new(2.0, 2.0, 2.0)),
            enabled: true,
        };
        let o = step(&model, &params, &mut s, &input);
        assert_eq!(o.mode, ServoMode::Servoing);
        assert!((frames::base_to_ee(&r, &o.twist_base) - o.twist_ee).amax() < 1e-15);
    }

    #[test]
    fn offsets_are_checked() {
        let mut est = OffsetEstimator::default();
        assert_eq!(est.offsets(), None);
        assert!(est.push(&Reading::from_element(10.0)));
        assert!(est.push(&Reading::from_element(20.0)));
        assert!(!est.push(&Reading::from_element(f64::NAN)));
        assert_eq!(est.offsets(), Some(Reading::from_element(15.0)));
    }

    /// The delay compensation's `lead` is the commanded motion the filter hides: after a long
    /// constant command, that command times the filter's delay (0.225 s).
    #[test]
    fn the_lead_is_the_motion_the_filter_still_hides() {
        let params = ServoParams::default();
        let mut state = ServoState::new(Reading::from_element(OFFSET));
        let v = Action::new(0.004, 0.0, -0.001, 0.2, 0.0, 0.0);
        for _ in 0..2000 {
            let seen = state.seen_command(&params, &v);
            // The history holds the command as the filter shows it: after the transient, the
            // command itself (the filter's gain at zero frequency is one).
            assert!(seen.iter().all(|x| x.is_finite()));
        }
        let delay = Biquad::paper().dc_group_delay_s(crate::filter::TACTILE_RATE_HZ);
        assert!(
            (state.lead - v * delay).norm() < 1e-9,
            "{:?} against {:?}",
            state.lead,
            v * delay
        );
        // Without compensation nothing is tracked.
        let paper = ServoParams {
            tuning: ServoTuning {
                delay_compensation: false,
                ..ServoTuning::default()
            },
            ..ServoParams::default()
        };
        let mut plain = ServoState::new(Reading::from_element(OFFSET));
        assert_eq!(plain.seen_command(&paper, &v), v);
        assert_eq!(plain.lead, Action::zeros());
    }

    /// The action is scaled so that its latent rate along the error is the error over the time
    /// constant; an action that does not move the state toward the target is left alone, and
    /// the scale is bounded.
    #[test]
    fn the_action_is_scaled_to_the_time_constant() {
        let params = ServoParams::default();
        let b = SMatrix::<f64, LATENT_DIM, ACTION_DIM>::from_fn(|i, j| {
            [
                [2.0, 0.0, 0.0, 0.5, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, 3.0, 0.0, 0.0, 0.0],
            ][i][j]
        });
        let q = Query {
            z_target: Latent::zeros(),
            z_t: Latent::zeros(),
            z_prev: Latent::zeros(),
            a_prev: Action::zeros(),
            dt: 0.31,
            beta: 1.0,
            alpha: 1.0,
            weights: Latent::new(1.0, 1.0, 0.3),
            action_scale: Action::repeat(1.0),
        };
        let e = Latent::new(0.05, 0.0, 0.0);
        // An action that moves along the error, too slowly: scaled to e / dt exactly.
        let a = Action::new(0.02, 0.0, 0.0, 0.0, 0.0, 0.0);
        let k = time_constant_scale(&b, &a, &e, &q, &params);
        assert!(k > 1.0 && k < MAX_ACTION_SCALE, "{k}");
        assert!(((b * a * k)[0] - e[0] / q.dt).abs() < 1e-12, "{k}");
        // With a time constant of its own.
        let slow = ServoParams {
            tuning: ServoTuning {
                time_constant_s: 0.62,
                ..ServoTuning::default()
            },
            ..params
        };
        let k2 = time_constant_scale(&b, &a, &e, &q, &slow);
        assert!((k2 - k / 2.0).abs() < 1e-12, "{k2} against {k}");
        // Away from the target: left as it is.
        assert_eq!(time_constant_scale(&b, &(-a), &e, &q, &params), 1.0);
        // Orthogonal: left as it is.
        let sideways = Action::new(0.0, 0.02, 0.0, 0.0, 0.0, 0.0);
        assert_eq!(time_constant_scale(&b, &sideways, &e, &q, &params), 1.0);
        // A tiny action is not blown up past the bound.
        assert_eq!(
            time_constant_scale(&b, &(a * 1e-6), &e, &q, &params),
            MAX_ACTION_SCALE
        );
    }

    /// The dead band has hysteresis: reached within it, held until the error passes
    /// `resume_factor` times it, then servoing again; with `resume_factor = 1` (the paper's)
    /// the servo resumes as soon as the error leaves the dead band.
    #[test]
    fn a_reached_target_is_held_until_the_error_passes_the_resume_band() {
        let model = random_model(13, DynamicsKind::NonLinear);
        let threshold = model.meta.contact_threshold;
        let raw = Reading::from_element(OFFSET - 40.0 * threshold.max(1.0));
        let modes = |params: &ServoParams| {
            let mut state = ServoState::new(Reading::from_element(OFFSET));
            // The filter settles on the constant reading: the latent state stands still.
            let mut z = Latent::zeros();
            for _ in 0..50 {
                z = step(
                    &model,
                    params,
                    &mut state,
                    &CycleInput {
                        raw,
                        r_e: Matrix3::identity(),
                        target: None,
                        enabled: true,
                    },
                )
                .latent;
            }
            let db = params.tuning.deadband;
            let dir = Latent::new(1.0, 0.0, 0.0);
            [0.5, 1.5, 1.9, 2.5].map(|f| {
                let input = CycleInput {
                    raw,
                    r_e: Matrix3::identity(),
                    target: Some(z + dir * (f * db)),
                    enabled: true,
                };
                step(&model, params, &mut state, &input).mode
            })
        };
        let params = ServoParams::default();
        assert_eq!(
            modes(&params),
            [
                ServoMode::TargetReached,
                ServoMode::TargetReached,
                ServoMode::TargetReached,
                ServoMode::Servoing
            ]
        );
        let paper = ServoParams {
            tuning: ServoTuning {
                resume_factor: 1.0,
                ..ServoTuning::default()
            },
            ..ServoParams::default()
        };
        assert_eq!(
            modes(&paper),
            [
                ServoMode::TargetReached,
                ServoMode::Servoing,
                ServoMode::Servoing,
                ServoMode::Servoing
            ]
        );
    }
}
