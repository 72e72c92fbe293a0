//! The servo's per-sensor settings derived from the demonstrations instead of tuned by hand.
//!
//! `action_scale` is the unit in which the inverse dynamics measures the effort of each action
//! component (`tactile_core::servo::ServoTuning::action_scale`): a component with a small
//! scale costs more, so the servo prefers the motions with large scales. The demonstrations say
//! which motions the sensor's servo needs: the spread of each demonstrated twist component. The
//! derived scale of a component is its root-mean-square over the training tuples' actions
//! (`a_t`, end-effector frame) relative to the largest of its kind (linear components against
//! linear, angular against angular, so that the units never mix), never below
//! [`MIN_ACTION_SCALE`].

use crate::preprocess::{Dataset, Split};

/// The smallest derived action scale: a component the demonstrations never use stays possible,
/// at about 100 times the cost of the most demonstrated one.
pub const MIN_ACTION_SCALE: f64 = 0.1;

/// Settings derived from one dataset, with the evidence.
#[derive(Debug, Clone, PartialEq)]
pub struct Derived {
    /// The action scales `(v_x, v_y, v_z, w_x, w_y, w_z)`.
    pub action_scale: [f64; 6],
    /// Root-mean-square of each demonstrated component (m/s, rad/s).
    pub rms: [f64; 6],
    /// Tuples they come from.
    pub tuples: usize,
}

/// The settings of the training split of `data`; `None` when it has no tuple or no motion.
pub fn derive(data: &Dataset) -> Option<Derived> {
    let tuples = data.tuples_of(Split::Train);
    if tuples.is_empty() {
        return None;
    }
    let mut sum = [0.0; 6];
    for t in &tuples {
        for (s, a) in sum.iter_mut().zip(&t.a_t) {
            *s += a * a;
        }
    }
    let rms = sum.map(|s| (s / tuples.len() as f64).sqrt());
    let mut action_scale = [0.0; 6];
    for group in [0..3, 3..6] {
        let largest = rms[group.clone()].iter().copied().fold(0.0, f64::max);
        if !(largest.is_finite() && largest > 0.0) {
            return None;
        }
        for i in group {
            action_scale[i] = (rms[i] / largest).max(MIN_ACTION_SCALE);
        }
    }
    Some(Derived {
        action_scale,
        rms,
        tuples: tuples.len(),
    })
}

impl Derived {
    /// One line for the model file's `servo.source`: where the settings come from.
    pub fn describe(&self) -> String {
        let rms = self.rms.map(|v| format!("{v:.3e}"));
        format!(
            "derived by tactile-train {} from {} demonstrated tuples: action_scale = rms of each \
             twist component over the largest of its kind (min {MIN_ACTION_SCALE}); rms {}",
            env!("CARGO_PKG_VERSION"),
            self.tuples,
            rms.join(",")
        )
    }
}
