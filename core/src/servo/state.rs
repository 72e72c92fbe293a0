//! What the servo carries from one cycle to the next ([`ServoState`]), its plain form for the
//! flight recorder ([`ServoSnapshot`]), and the off-contact offsets' mean
//! ([`OffsetEstimator`]).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{HISTORY, Linearised, ServoParams};
use crate::dynamics::{Dynamics, NjPrepared, Query};
use crate::filter::{Biquad, CausalLowPass};
use crate::model::Model;
use crate::{ACTION_DIM, Action, Latent, N_ELECTRODES, Reading};

/// Everything the servo carries from one cycle to the next. Fixed size, no heap.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoState {
    pub(super) offsets: Reading,
    pub(super) filter: CausalLowPass,
    pub(super) filtered: Reading,
    pub(super) z_hist: [Latent; HISTORY],
    pub(super) a_hist: [Action; HISTORY],
    pub(super) head: usize,
    pub(super) history_valid: bool,
    pub(super) last_command: Action,
    pub(super) regain_left: u32,
    /// The command filter's delay lines ([`ServoTuning::delay_compensation`](super::ServoTuning::delay_compensation)).
    pub(super) cmd_s1: [f64; ACTION_DIM],
    pub(super) cmd_s2: [f64; ACTION_DIM],
    /// Holding still at the target until the error passes the resume band.
    pub(super) holding: bool,
    /// The commanded motion since contact began (twist integrated over time, end-effector
    /// frame), and its filter's delay lines: the part of it the filtered readings do not show
    /// yet is [`ServoState::lead`].
    pub(super) moved: Action,
    pub(super) moved_s1: [f64; ACTION_DIM],
    pub(super) moved_s2: [f64; ACTION_DIM],
    /// `moved` minus `moved` through the readings' filter: the commanded motion still hidden by
    /// the filter's delay.
    pub(super) lead: Action,
}

impl ServoState {
    /// A fresh state with the given electrode offsets (raw counts at rest).
    pub fn new(offsets: Reading) -> Self {
        Self {
            offsets,
            filter: CausalLowPass::paper(),
            filtered: Reading::zeros(),
            z_hist: [Latent::zeros(); HISTORY],
            a_hist: [Action::zeros(); HISTORY],
            head: 0,
            history_valid: false,
            last_command: Action::zeros(),
            regain_left: 0,
            cmd_s1: [0.0; ACTION_DIM],
            cmd_s2: [0.0; ACTION_DIM],
            holding: false,
            moved: Action::zeros(),
            moved_s1: [0.0; ACTION_DIM],
            moved_s2: [0.0; ACTION_DIM],
            lead: Action::zeros(),
        }
    }

    /// Replace the offsets (after a calibration); the filter restarts from the next sample.
    pub fn set_offsets(&mut self, offsets: Reading) {
        self.offsets = offsets;
        self.filter.reset();
        self.history_valid = false;
        self.holding = false;
    }

    /// The offsets in use.
    pub fn offsets(&self) -> &Reading {
        &self.offsets
    }

    /// The last tared, filtered reading (what a "capture the current reading" target uses).
    pub fn filtered(&self) -> &Reading {
        &self.filtered
    }

    /// The last commanded end-effector twist.
    pub fn last_command(&self) -> &Action {
        &self.last_command
    }

    /// Every field of the state, for a flight recorder's keyframe: replaying from a keyframe
    /// with [`ServoState::from_snapshot`] continues bit for bit as the original run did.
    pub fn snapshot(&self) -> ServoSnapshot {
        let (filter_coeffs, filter_s1, filter_s2, filter_primed) = self.filter.parts();
        ServoSnapshot {
            offsets: self.offsets.into(),
            filter_b: filter_coeffs.b,
            filter_a: filter_coeffs.a,
            filter_s1,
            filter_s2,
            filter_primed,
            filtered: self.filtered.into(),
            z_hist: self.z_hist.map(Into::into),
            a_hist: self.a_hist.map(Into::into),
            head: self.head,
            history_valid: self.history_valid,
            last_command: self.last_command.into(),
            regain_left: self.regain_left,
            command_filter_s1: self.cmd_s1,
            command_filter_s2: self.cmd_s2,
            holding: self.holding,
            moved: self.moved.into(),
            moved_filter_s1: self.moved_s1,
            moved_filter_s2: self.moved_s2,
            lead: self.lead.into(),
        }
    }

    /// The state a [`ServoState::snapshot`] was taken of; `None` when `head` is not below
    /// [`HISTORY`] (a damaged or foreign snapshot).
    pub fn from_snapshot(s: &ServoSnapshot) -> Option<Self> {
        (s.head < HISTORY).then(|| Self {
            offsets: s.offsets.into(),
            filter: CausalLowPass::from_parts(
                Biquad {
                    b: s.filter_b,
                    a: s.filter_a,
                },
                s.filter_s1,
                s.filter_s2,
                s.filter_primed,
            ),
            filtered: s.filtered.into(),
            z_hist: s.z_hist.map(Into::into),
            a_hist: s.a_hist.map(Into::into),
            head: s.head,
            history_valid: s.history_valid,
            last_command: s.last_command.into(),
            regain_left: s.regain_left,
            cmd_s1: s.command_filter_s1,
            cmd_s2: s.command_filter_s2,
            holding: s.holding,
            moved: s.moved.into(),
            moved_s1: s.moved_filter_s1,
            moved_s2: s.moved_filter_s2,
            lead: s.lead.into(),
        })
    }

    /// The caller commanded zero twist without a step (a refused input): the next step's
    /// acceleration limit starts from rest, not from the command before, so resuming ramps up
    /// within the limits instead of jumping back to the old speed. The motion history is kept.
    pub fn note_zero_command(&mut self) {
        self.last_command = Action::zeros();
    }

    /// Forget the motion history (after a model swap: old latent states mean nothing to a new
    /// encoder); the next in-contact cycle refills it.
    pub fn reset_history(&mut self) {
        self.history_valid = false;
        self.last_command = Action::zeros();
        self.holding = false;
    }

    pub(super) fn back(&self, k: usize) -> usize {
        (self.head + HISTORY - k) % HISTORY
    }

    /// `command` as the history should hold it for the model's linearisation: through the
    /// readings' causal filter under [`ServoTuning::delay_compensation`](super::ServoTuning::delay_compensation) (so it lags as the
    /// filtered latent state does), else as commanded.
    pub(super) fn seen_command(&mut self, params: &ServoParams, command: &Action) -> Action {
        if !params.tuning.delay_compensation {
            return *command;
        }
        let c = *self.filter.coefficients();
        self.moved += command * params.period_s;
        let seen_moved = Action::from_fn(|i, _| {
            c.run(&mut self.moved_s1[i], &mut self.moved_s2[i], self.moved[i])
        });
        self.lead = self.moved - seen_moved;
        Action::from_fn(|i, _| c.run(&mut self.cmd_s1[i], &mut self.cmd_s2[i], command[i]))
    }

    /// The latent state now, as the servo decides on it: under
    /// [`ServoTuning::delay_compensation`](super::ServoTuning::delay_compensation) the filtered reading's `z` moved on by the commanded
    /// motion the filter still hides (`z + B lead`, `B` the model's action Jacobian where the
    /// inverse dynamics linearise, [`Dynamics::action_jacobian`]); else `z` (and no
    /// linearisation). An LL model's linearisation at `z` is kept for its action.
    pub(super) fn latent_now(
        &self,
        model: &Model,
        params: &ServoParams,
        q: &Query,
        prepared: Option<&NjPrepared>,
    ) -> (Latent, Option<Linearised>) {
        if !params.tuning.delay_compensation {
            return (q.z_t, None);
        }
        let lin = match &model.dynamics {
            Dynamics::LocallyLinear(ll) => {
                let at_z = ll.matrices(&q.z_t);
                Linearised {
                    b: at_z.b,
                    ll: Some(at_z),
                }
            }
            Dynamics::NonLinear(_) => Linearised {
                b: prepared
                    .and_then(|p| p.action_jacobian(q))
                    .unwrap_or_else(|| model.dynamics.action_jacobian(q)),
                ll: None,
            },
        };
        (q.z_t + lin.b * self.lead, Some(lin))
    }

    pub(super) fn push(&mut self, z: Latent, a: Action) {
        self.z_hist[self.head] = z;
        self.a_hist[self.head] = a;
        self.head = (self.head + 1) % HISTORY;
    }

    /// `z_{t-1}` (the latent state `k` cycles ago) and `a_{t-1}` (the mean command over those `k`
    /// cycles, as the trainer averages the twist over a step).
    pub(super) fn one_step_back(&self, k: usize) -> (Latent, Action) {
        let mut sum = Action::zeros();
        for j in 1..=k {
            sum += self.a_hist[self.back(j)];
        }
        (self.z_hist[self.back(k)], sum / k as f64)
    }
}

/// A [`ServoState`] as plain arrays (see [`ServoState::snapshot`]); the flight recorder's
/// keyframe `servo`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ServoSnapshot {
    /// Electrode offsets (counts).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "[f64; N_ELECTRODES]")]
    pub offsets: [f64; N_ELECTRODES],
    /// The low-pass filter's numerator `b0, b1, b2`.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "[f64; 3]")]
    pub filter_b: [f64; 3],
    /// The low-pass filter's denominator without the leading 1, `a1, a2`.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "[f64; 2]")]
    pub filter_a: [f64; 2],
    /// The filter's first delay line, per electrode.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "[f64; N_ELECTRODES]")]
    pub filter_s1: [f64; N_ELECTRODES],
    /// The filter's second delay line, per electrode.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "[f64; N_ELECTRODES]")]
    pub filter_s2: [f64; N_ELECTRODES],
    /// Whether the filter was primed (started from its first sample's steady state).
    pub filter_primed: bool,
    /// The last tared, filtered reading.
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "[f64; N_ELECTRODES]")]
    pub filtered: [f64; N_ELECTRODES],
    /// Latent history ring ([`HISTORY`] entries).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "Vec<[f64; 3]>", length(equal = HISTORY))]
    pub z_hist: [[f64; 3]; HISTORY],
    /// Command history ring, end-effector frame ([`HISTORY`] entries).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "Vec<[f64; 6]>", length(equal = HISTORY))]
    pub a_hist: [[f64; 6]; HISTORY],
    /// Next slot of the rings (below [`HISTORY`]).
    pub head: usize,
    /// Whether the history may be used.
    pub history_valid: bool,
    /// The last command (end-effector frame).
    #[serde(with = "crate::serde_num")]
    #[schemars(with = "[f64; 6]")]
    pub last_command: [f64; 6],
    /// Cycles a fading contact may still be pressed for ([`ServoTuning::regain_s`](super::ServoTuning::regain_s)); 0 in
    /// recordings made before there was a regain.
    #[serde(default)]
    pub regain_left: u32,
    /// The command filter's first delay line, per twist component
    /// ([`ServoTuning::delay_compensation`](super::ServoTuning::delay_compensation)); zeros in recordings made before it.
    #[serde(default, with = "crate::serde_num")]
    #[schemars(with = "[f64; 6]")]
    pub command_filter_s1: [f64; 6],
    /// The command filter's second delay line, per twist component.
    #[serde(default, with = "crate::serde_num")]
    #[schemars(with = "[f64; 6]")]
    pub command_filter_s2: [f64; 6],
    /// Holding at the target ([`ServoTuning::resume_factor`](super::ServoTuning::resume_factor)); false in recordings made before
    /// the hold.
    #[serde(default)]
    pub holding: bool,
    /// The commanded motion since contact began (end-effector frame); zeros in recordings
    /// made before the delay compensation.
    #[serde(default, with = "crate::serde_num")]
    #[schemars(with = "[f64; 6]")]
    pub moved: [f64; 6],
    /// Its filter's first delay line.
    #[serde(default, with = "crate::serde_num")]
    #[schemars(with = "[f64; 6]")]
    pub moved_filter_s1: [f64; 6],
    /// Its filter's second delay line.
    #[serde(default, with = "crate::serde_num")]
    #[schemars(with = "[f64; 6]")]
    pub moved_filter_s2: [f64; 6],
    /// The commanded motion the filtered readings do not show yet.
    #[serde(default, with = "crate::serde_num")]
    #[schemars(with = "[f64; 6]")]
    pub lead: [f64; 6],
}

/// Mean of readings taken off contact: the offsets of [`ServoState::new`]. Fixed size.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OffsetEstimator {
    sum: Reading,
    count: u32,
}

impl OffsetEstimator {
    /// Add one raw reading; non-finite readings are refused (`false`).
    pub fn push(&mut self, raw: &Reading) -> bool {
        if !raw.iter().all(|v| v.is_finite()) {
            return false;
        }
        self.sum += raw;
        self.count += 1;
        true
    }

    /// How many readings were added.
    pub fn count(&self) -> u32 {
        self.count
    }

    /// The running sum (with [`OffsetEstimator::count`], the whole state).
    pub fn sum(&self) -> [f64; N_ELECTRODES] {
        self.sum.into()
    }

    /// An estimator in the state `sum` and `count` describe.
    pub fn from_parts(sum: [f64; N_ELECTRODES], count: u32) -> Self {
        Self {
            sum: sum.into(),
            count,
        }
    }

    /// The mean, once at least one reading was added.
    pub fn offsets(&self) -> Option<Reading> {
        (self.count > 0).then(|| self.sum / f64::from(self.count))
    }
}
