//! The servo in closed loop along the demonstrations (no simulator): each demonstrated contact
//! is a path through readings, and a trial lets the daemon's own servo step
//! (`tactile_core::servo::step`, its filter, limits, dead band and hold) steer a point along
//! it toward the reading of another point of the same path, for the evaluation's 10 s.
//!
//! The point moves by the part of the commanded twist along the path: the demonstrated twist
//! there (its tangent), projected with translation in metres and rotation times a skin radius
//! ([`RADIUS_M`]); what the servo commands across the path is lost, as if the skin allowed no
//! other motion. What it sees is the demonstration's reading at the point (interpolated), so
//! the model's map from readings to latent states is exercised where it was taught, and its
//! inverse dynamics must move the point the right way, as fast as the limits allow, and stop
//! there: a fold in the latent space along a sweep (the servo hunting back and forth at the
//! speed limit) or a model that mistakes how far a twist moves the reading (overshoot, or
//! stalling short) shows as a trial that does not reach or does not hold, as in the
//! evaluation's rule (within 2 mm of path at the end, less than 0.2 mm of travel over the last
//! 3 s).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactile_core::model::Model;
use tactile_core::servo::{self, CycleInput, ServoParams, ServoState};
use tactile_core::{Action, Reading};

use crate::preprocess::{Dataset, Split};

/// The skin radius that weighs rotation against translation (m): a BioTac's.
pub const RADIUS_M: f64 = 0.007;
/// Trial length (cycles at 100 Hz: 10 s).
const CYCLES: usize = 1000;
/// Within this much path at the end (m).
const REACHED_M: f64 = 0.002;
/// Less than this travel over the last [`HOLD_CYCLES`] (m).
const STILL_M: f64 = 0.0002;
const HOLD_CYCLES: usize = 300;
/// Targets this far along the path from the start (m), as the evaluation's 3-8 mm.
const GAP_M: [f64; 2] = [0.003, 0.008];
/// Samples each side over which the path's tangent is averaged.
const TANGENT_HALF: usize = 5;

/// What the trials along the paths gave.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PathServo {
    /// Trials run.
    pub trials: usize,
    /// Within 2 mm of path of the target at the end.
    pub reached: usize,
    /// Reached and less than 0.2 mm of travel over the last 3 s.
    pub held: usize,
}

impl PathServo {
    /// Held, as a fraction of the trials (0 with none).
    pub fn rate(&self) -> f64 {
        if self.trials == 0 {
            0.0
        } else {
            self.held as f64 / self.trials as f64
        }
    }
}

/// One contact as a path: readings, the arc length at each sample (m), and the tangent (the
/// demonstrated twist, end-effector frame, averaged about each sample).
struct Path {
    readings: Vec<Reading>,
    arc: Vec<f64>,
    tangent: Vec<Action>,
}

fn weighted(a: &Action) -> Action {
    let mut w = *a;
    for v in w.iter_mut().skip(3) {
        *v *= RADIUS_M;
    }
    w
}

impl Path {
    fn of(ds: &Dataset, run: std::ops::Range<usize>, dt: f64) -> Option<Self> {
        let s = &ds.samples[run.clone()];
        if s.len() < 4 * TANGENT_HALF {
            return None;
        }
        let twists: Vec<Action> = s
            .iter()
            .map(|x| Action::from_column_slice(&x.twist_ee))
            .collect();
        let tangent: Vec<Action> = (0..s.len())
            .map(|i| {
                let (a, b) = (
                    i.saturating_sub(TANGENT_HALF),
                    (i + TANGENT_HALF + 1).min(s.len()),
                );
                twists[a..b].iter().sum::<Action>() / (b - a) as f64
            })
            .collect();
        let mut arc = vec![0.0; s.len()];
        for i in 1..s.len() {
            arc[i] = arc[i - 1] + weighted(&twists[i - 1]).norm() * dt;
        }
        Some(Self {
            readings: s
                .iter()
                .map(|x| Reading::from_column_slice(&x.reading))
                .collect(),
            arc,
            tangent,
        })
    }

    fn len(&self) -> usize {
        self.readings.len()
    }

    /// The reading and arc length at the continuous index `tau`.
    fn at(&self, tau: f64) -> (Reading, f64) {
        let i = (tau.floor() as usize).min(self.len() - 2);
        let f = (tau - i as f64).clamp(0.0, 1.0);
        (
            self.readings[i] * (1.0 - f) + self.readings[i + 1] * f,
            self.arc[i] * (1.0 - f) + self.arc[i + 1] * f,
        )
    }

    /// Samples per cycle the point moves under the end-effector twist `c` (the servo's
    /// period is the samples'): the part of `c` along the demonstrated twist there, in units of
    /// it (the demonstrated twist itself moves one sample per sample).
    fn rate(&self, tau: f64, c: &Action) -> f64 {
        let t = weighted(&self.tangent[(tau.round() as usize).min(self.len() - 1)]);
        let tt = t.norm_squared();
        if tt < 1e-12 {
            return 0.0;
        }
        weighted(c).dot(&t) / tt
    }
}

/// `trials` seeded trials of the servo of `params` with `model` along the contact runs of `ds`
/// in `splits` (the path of each chosen at random, weighted by its length).
pub fn path_servo(
    model: &Model,
    ds: &Dataset,
    splits: &[Split],
    params: &ServoParams,
    trials: usize,
    seed: u64,
) -> PathServo {
    let dt = params.period_s;
    let paths: Vec<Path> = splits
        .iter()
        .flat_map(|s| ds.runs(*s))
        .filter_map(|r| Path::of(ds, r, dt))
        .filter(|p| p.arc.last().copied().unwrap_or(0.0) > GAP_M[0] + 0.001)
        .collect();
    let mut out = PathServo::default();
    if paths.is_empty() {
        return out;
    }
    let total: usize = paths.iter().map(Path::len).sum();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut attempts = 0;
    while out.trials < trials && attempts < 4 * trials {
        attempts += 1;
        // A path by length, a start on it, a target 3-8 mm of path away (or as far as it goes).
        let mut k = rng.random_range(0..total);
        let path = paths
            .iter()
            .find(|p| {
                if k < p.len() {
                    true
                } else {
                    k -= p.len();
                    false
                }
            })
            .unwrap_or(&paths[0]);
        let start = rng.random_range(0..path.len());
        let gap = rng.random_range(GAP_M[0]..GAP_M[1]);
        let forward = rng.random_bool(0.5);
        let want = if forward {
            path.arc[start] + gap
        } else {
            path.arc[start] - gap
        };
        let Some(goal) = (0..path.len()).min_by(|a, b| {
            (path.arc[*a] - want)
                .abs()
                .total_cmp(&(path.arc[*b] - want).abs())
        }) else {
            continue;
        };
        if (path.arc[goal] - path.arc[start]).abs() < GAP_M[0] * 0.9 {
            continue;
        }
        let target = model.encode(&path.readings[goal]);
        let mut state = ServoState::new(Reading::zeros());
        let mut tau = start as f64;
        let mut arcs = Vec::with_capacity(CYCLES);
        for _ in 0..CYCLES {
            let (reading, arc) = path.at(tau);
            arcs.push(arc);
            let out = servo::step(
                model,
                params,
                &mut state,
                &CycleInput {
                    raw: reading,
                    r_e: nalgebra::Matrix3::identity(),
                    target: Some(target),
                    enabled: true,
                },
            );
            tau = (tau + path.rate(tau, &out.twist_ee)).clamp(0.0, (path.len() - 1) as f64);
        }
        out.trials += 1;
        let end = *arcs.last().unwrap_or(&0.0);
        let reached = (end - path.arc[goal]).abs() < REACHED_M;
        let last = &arcs[arcs.len() - HOLD_CYCLES..];
        let (lo, hi) = last
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), a| (l.min(*a), h.max(*a)));
        out.reached += usize::from(reached);
        out.held += usize::from(reached && hi - lo < STILL_M);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight path of `n` samples, translating along x at 10 mm/s, readings ramping.
    fn path(n: usize) -> Path {
        let v = Action::new(0.01, 0.0, 0.0, 0.0, 0.0, 0.0);
        Path {
            readings: (0..n).map(|i| Reading::from_element(i as f64)).collect(),
            arc: (0..n).map(|i| i as f64 * 0.01 * 0.01).collect(),
            tangent: vec![v; n],
        }
    }

    #[test]
    fn the_point_moves_by_the_part_of_the_command_along_the_path() {
        let p = path(100);
        // The demonstrated twist: one sample per cycle; twice it, two; across it, none.
        assert!((p.rate(10.0, &Action::new(0.01, 0.0, 0.0, 0.0, 0.0, 0.0)) - 1.0).abs() < 1e-12);
        assert!((p.rate(10.0, &Action::new(0.02, 0.005, 0.0, 0.0, 0.0, 0.0)) - 2.0).abs() < 1e-12);
        assert_eq!(
            p.rate(10.0, &Action::new(0.0, 0.01, 0.0, 0.0, 0.3, 0.0)),
            0.0
        );
        assert!(p.rate(10.0, &Action::new(-0.01, 0.0, 0.0, 0.0, 0.0, 0.0)) < 0.0);
        // Rotation weighs by the skin radius.
        let mut r = path(10);
        r.tangent = vec![Action::new(0.0, 0.0, 0.0, 0.3, 0.0, 0.0); 10];
        assert!((r.rate(2.0, &Action::new(0.0, 0.0, 0.0, 0.15, 0.0, 0.0)) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn readings_and_arc_length_interpolate_between_samples() {
        let p = path(100);
        let (r, arc) = p.at(10.25);
        assert!((r[0] - 10.25).abs() < 1e-12);
        assert!((arc - 10.25e-4).abs() < 1e-12);
        // Clamped at the ends.
        assert!((p.at(99.0).0[0] - 99.0).abs() < 1e-12);
    }
}
