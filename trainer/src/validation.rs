//! How good a model is, from the demonstrations alone (no simulator): the **servo
//! agreement**, which `tactile-train train` prints and stores in the model, and which predicts
//! the closed loop (README.md, "A model you can trust").
//!
//! **The figure** is the servo's closed loop along the demonstrations
//! ([`crate::path_servo`]: the daemon's own servo step steering a point along each demonstrated
//! contact toward the reading of another point of it, scored by the evaluation's rule, reached
//! and held), the mean of its success on all the demonstrations and on the held-out ones,
//! times two checks of the latent structure the servo relies on (below). It replaced, as the
//! figure, the direction of the servo's first action (next paragraph, still measured and
//! printed): on the 15 small-data models of docs/VALIDATION.md, whose closed loop ranged from
//! 42 to 99 %, the direction did not rank them (Spearman -0.07), the closed loop along the
//! demonstrations did (0.76): a latent space that folds along a sweep makes the servo hunt at
//! the speed limit, and only a closed loop shows that.
//!
//! **The direction.** On the contact segments the training never saw (the validation and test splits), the servo's
//! first decision is asked for where the demonstration really went: from sample `i`, with the
//! target the latent state of sample `j = i + h` of the same contact (`h` one to three model
//! steps), the servo gives the action the daemon would take (`tactile_core::servo::action_toward`:
//! the model's own inverse dynamics with its `beta` and derived `action_scale`, the daemon's
//! default weights, time constant and pressure hold), and that
//! action is compared with the motion the demonstrator made from `i` to `j` (the mean executed
//! end-effector twist). As in the paper's evaluation, the translational and rotational parts are
//! compared apart, by cosine, each weighted by the length of the demonstrated part; the figure
//! is the mean of the two weighted cosines, from -1 (the servo would move away from every
//! target) to 1 (it would move along the demonstrated way to each).
//!
//! Why this figure: the closed loop fails when the servo's action for a target does not move the
//! contact toward it (a wrong sign in rotation is the typical failure of a poor training seed).
//! Pairs over several steps ask for what the servo asks for (a target some millimetres away),
//! not only for the one-step prediction the losses see. The rank correlation with closed-loop
//! success is measured in the README.

use tactile_core::dynamics::Query;
use tactile_core::model::Model;
use tactile_core::servo::{self, ServoParams};
use tactile_core::{Action, Latent, Reading};

use crate::pipeline::Prepared;
use crate::preprocess::{Split, mean_twist};

pub use tactile_core::model::TRUSTED_AGREEMENT;

/// Horizons of the pairs, in model steps.
const HORIZONS: [usize; 3] = [1, 2, 3];
/// Samples between the starts of two pairs of one segment.
const STRIDE: usize = 3;
/// The level of each structure part from which it is whole ([`structure`]).
const STRUCTURE_NEEDED: f64 = 0.5;
/// Pairs whose contact points are closer than this (m) say nothing of the latent scale.
const MIN_CHORD_M: f64 = 1e-3;

/// Path-servo trials on each of the two sets (all demonstrations, the held-out ones).
const PATH_TRIALS: usize = 300;

/// The servo agreement of a model on its demonstrations.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Agreement {
    /// The figure (0 to 1): the mean of [`Self::along`] and [`Self::along_held_out`], times the
    /// two structure parts ([`Self::distance`], [`Self::pressure`]) where they fall below what
    /// the servo needs.
    pub score: f64,
    /// The servo's closed loop along all the demonstrations: the fraction of trials reached
    /// and held ([`crate::path_servo`]).
    #[serde(default)]
    pub along: f64,
    /// The same along the held-out demonstrations only.
    #[serde(default)]
    pub along_held_out: f64,
    /// Trials along the demonstrations (each of the two sets).
    #[serde(default)]
    pub along_trials: usize,
    /// Weighted cosine between the servo's and the demonstrated translation.
    pub translational: f64,
    /// Weighted cosine between the servo's and the demonstrated rotation.
    pub rotational: f64,
    /// How well latent x-y distances are skin distances: the median over the pairs of the
    /// ratio of the latent x-y distance to the chord between the estimated contact points (in
    /// latent units, `training.latent_per_metre`), or its inverse when over 1 (0 to 1).
    pub distance: f64,
    /// How well the latent z is the pressure: the correlation of the two over the held-out
    /// contact samples, 0 when negative.
    pub pressure: f64,
    /// Pairs compared.
    pub pairs: usize,
    /// Held-out stretches of contact they came from (runs of held-out blocks).
    pub segments: usize,
}

impl Agreement {
    /// Whether the figure reaches [`TRUSTED_AGREEMENT`].
    pub fn trusted(&self) -> bool {
        self.score >= TRUSTED_AGREEMENT
    }
}

/// The servo agreement of `model` on the held-out segments of `prep`.
///
/// # Errors
///
/// When no held-out segment is long enough for one pair (a step back and one ahead), or the
/// model's inverse dynamics solves for none of them.
pub fn agreement(
    model: &Model,
    prep: &Prepared,
    latent_per_metre: f64,
) -> anyhow::Result<Agreement> {
    let ds = &prep.dataset;
    let k = model.meta.step_samples as usize;
    let dt = model.dt();
    // The daemon's defaults, with the model's derived action scale (as `tactiled` takes it).
    let mut params = ServoParams::default();
    if let Some(s) = &model.meta.servo {
        params.tuning.action_scale = s.action_scale;
    }
    let tuning = params.tuning;
    let encode = |i: usize| model.encode(&Reading::from_column_slice(&ds.samples[i].reading));
    let mut point: Vec<Option<[f64; 3]>> = vec![None; ds.samples.len()];
    for (i, p) in &prep.contact_points {
        point[*i] = Some(*p);
    }
    let mut sums = Sums::default();
    let held_out = [ds.runs(Split::Validation), ds.runs(Split::Test)].concat();
    for seg in &held_out {
        for i in seg.clone() {
            sums.latent_z.push(encode(i)[2]);
            sums.pressure.push(ds.samples[i].pressure);
        }
        let mut used = false;
        let mut i = seg.start + k;
        while i + k < seg.end {
            let z_t = encode(i);
            let z_prev = encode(i - k);
            let a_prev = Action::from_column_slice(&mean_twist(&ds.samples[i - k..i]));
            for h in HORIZONS
                .map(|h| h * k)
                .into_iter()
                .filter(|h| i + h < seg.end)
            {
                let q = Query {
                    z_target: encode(i + h),
                    z_t,
                    z_prev,
                    a_prev,
                    dt,
                    beta: model.meta.beta,
                    alpha: model.meta.ng_alpha,
                    weights: Latent::new(1.0, 1.0, tuning.pressure_weight),
                    action_scale: Action::from_column_slice(&tuning.action_scale),
                };
                let Some(a) = servo_action(model, &params, &q) else {
                    continue;
                };
                let d = q.z_target - z_t;
                if let Some(r) = distance_ratio(point[i], point[i + h], &d, latent_per_metre) {
                    sums.ratios.push(r);
                }
                let shown = Action::from_column_slice(&mean_twist(&ds.samples[i..i + h]));
                add(&mut sums.trans, &a, &shown, 0);
                add(&mut sums.rot, &a, &shown, 3);
                sums.pairs += 1;
                used = true;
            }
            i += STRIDE;
        }
        sums.segments += usize::from(used);
    }
    if sums.pairs == 0 || sums.trans[1] <= 0.0 || sums.rot[1] <= 0.0 {
        anyhow::bail!(
            "no held-out contact segment gives a pair to validate on ({} held out, each needs \
             more than {} samples in contact, with translation and rotation among them); record \
             longer or more demonstrations",
            ds.segments
                .iter()
                .filter(|s| s.split != Split::Train)
                .count(),
            2 * k
        );
    }
    let mut a = sums.agreement();
    (a.along, a.along_held_out, a.along_trials) = along(model, ds, &params);
    a.score = 0.5 * (a.along + a.along_held_out) * structure(a.distance) * structure(a.pressure);
    Ok(a)
}

/// The servo's closed loop along the demonstrations ([`crate::path_servo`]): the fraction of
/// trials reached and held on all of them and on the held-out ones, and the trials of each.
fn along(
    model: &Model,
    ds: &crate::preprocess::Dataset,
    params: &ServoParams,
) -> (f64, f64, usize) {
    use crate::path_servo::path_servo;
    let all = path_servo(
        model,
        ds,
        &[Split::Train, Split::Validation, Split::Test],
        params,
        PATH_TRIALS,
        1,
    );
    let held = path_servo(
        model,
        ds,
        &[Split::Validation, Split::Test],
        params,
        PATH_TRIALS,
        2,
    );
    (all.rate(), held.rate(), all.trials.min(held.trials))
}

/// What [`agreement`] adds up over the held-out segments.
#[derive(Debug, Default)]
struct Sums {
    /// Weighted cosines (sum, weight), translational and rotational.
    trans: [f64; 2],
    rot: [f64; 2],
    /// [`distance_ratio`] of each pair that has one.
    ratios: Vec<f64>,
    /// Latent z and pressure (in latent units) of each held-out contact sample.
    latent_z: Vec<f64>,
    pressure: Vec<f64>,
    pairs: usize,
    segments: usize,
}

impl Sums {
    fn agreement(mut self) -> Agreement {
        let (translational, rotational) =
            (self.trans[0] / self.trans[1], self.rot[0] / self.rot[1]);
        self.ratios.sort_by(f64::total_cmp);
        let distance = self
            .ratios
            .get(self.ratios.len() / 2)
            .copied()
            .unwrap_or(0.0);
        let pressure = correlation(&self.latent_z, &self.pressure).max(0.0);
        Agreement {
            // Set from the closed loop along the demonstrations by [`agreement`].
            score: 0.0,
            along: 0.0,
            along_held_out: 0.0,
            along_trials: 0,
            translational,
            rotational,
            distance,
            pressure,
            pairs: self.pairs,
            segments: self.segments,
        }
    }
}

/// The servo's action for `q` (zero within the dead band, where it holds still); `None` when
/// the inverse dynamics has no solution.
fn servo_action(model: &Model, params: &ServoParams, q: &Query) -> Option<Action> {
    if (q.z_target - q.z_t).norm() <= params.tuning.deadband {
        return Some(Action::zeros());
    }
    servo::action_toward(model, params, q).ok()
}

/// The latent x-y distance `d` against the chord between the contact points `a` and `b` in
/// latent units, as a ratio of at most 1 (the smaller over the larger); `None` when a point is
/// unknown or they are closer than [`MIN_CHORD_M`].
fn distance_ratio(
    a: Option<[f64; 3]>,
    b: Option<[f64; 3]>,
    d: &Latent,
    latent_per_metre: f64,
) -> Option<f64> {
    let (a, b) = (a?, b?);
    let chord = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let latent = (d[0] * d[0] + d[1] * d[1]).sqrt();
    if chord < MIN_CHORD_M || latent <= 0.0 {
        return None;
    }
    let r = latent / (chord * latent_per_metre);
    Some(r.min(1.0 / r))
}

/// Add the cosine of the parts of `a` and `shown` from component `from` (three of them),
/// weighted by the length of `shown`'s, to `acc` (sum, weight).
fn add(acc: &mut [f64; 2], a: &Action, shown: &Action, from: usize) {
    let part = |v: &Action| nalgebra::Vector3::new(v[from], v[from + 1], v[from + 2]);
    let (pa, ps) = (part(a), part(shown));
    let w = ps.norm();
    if w > 0.0 {
        let den = pa.norm() * w;
        let cos = if den > 0.0 { pa.dot(&ps) / den } else { 0.0 };
        acc[0] += w * cos;
        acc[1] += w;
    }
}

/// One line: the figure, its parts, what it was measured on, and a warning below
/// [`TRUSTED_AGREEMENT`].
pub fn describe(a: &Agreement) -> String {
    let verdict = if a.trusted() {
        String::new()
    } else {
        format!(
            "; WARNING: below {TRUSTED_AGREEMENT}, where the models measured reached under 90 % \
             of their targets in closed loop: train again with another --seed, or record more \
             demonstrations"
        )
    };
    format!(
        "servo agreement: {:.3} (the servo along the demonstrations reaches and holds {:.0} % of \
         {} targets, {:.0} % on the held-out ones; direction: translation {:.3}, rotation {:.3}; \
         latent distance {:.3}, latent pressure {:.3}; {} pairs from {} held-out \
         segments){verdict}",
        a.score,
        100.0 * a.along,
        a.along_trials,
        100.0 * a.along_held_out,
        a.translational,
        a.rotational,
        a.distance,
        a.pressure,
        a.pairs,
        a.segments
    )
}

/// The model metadata's `validation.source`: what the agreement `a` of candidate `kept` was
/// measured on, and every candidate's.
pub fn source(
    a: &Agreement,
    candidates: &[crate::pipeline::CandidateSummary],
    kept: usize,
) -> String {
    let each: Vec<String> = candidates
        .iter()
        .enumerate()
        .map(|(c, s)| match (&s.agreement, &s.failed) {
            (Some(x), _) => format!("{c} (seed {}) {:.3}", s.seed, x.score),
            (None, Some(_)) => format!("{c} (seed {}) diverged", s.seed),
            (None, None) => format!("{c} (seed {}) unmeasured", s.seed),
        })
        .collect();
    format!(
        "servo agreement: along the demonstrations {:.3}, the held-out ones {:.3} ({} trials \
         each); direction on {} pairs of {} held-out contact segments: translation {:.3}, \
         rotation {:.3}; candidate {kept} of {} kept (candidates: {})",
        a.along,
        a.along_held_out,
        a.along_trials,
        a.pairs,
        a.segments,
        a.translational,
        a.rotational,
        candidates.len(),
        each.join(", ")
    )
}

/// A part of the latent structure the servo relies on, as a factor of the figure: 1 from
/// [`STRUCTURE_NEEDED`] up, falling to 0 below. The servo's tolerances are in latent units of
/// skin distance and its pressure hold reads the latent z as pressure: a model without that
/// structure fails whatever its directions (the paper's noLatStruct variants), while among
/// models with it the differences did not tell the closed loop apart (README.md).
fn structure(x: f64) -> f64 {
    (x / STRUCTURE_NEEDED).clamp(0.0, 1.0)
}

/// Pearson's correlation of `a` and `b` (0 when either does not vary).
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len()) as f64;
    if n < 2.0 {
        return 0.0;
    }
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    if saa > 0.0 && sbb > 0.0 {
        sab / (saa * sbb).sqrt()
    } else {
        0.0
    }
}

/// Spearman's rank correlation of `a` and `b` (ties get their mean rank); `None` for fewer
/// than three pairs or when either does not vary.
pub fn spearman(a: &[f64], b: &[f64]) -> Option<f64> {
    fn ranks(v: &[f64]) -> Vec<f64> {
        let mut order: Vec<usize> = (0..v.len()).collect();
        order.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        let mut i = 0;
        while i < order.len() {
            let mut j = i;
            while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
                j += 1;
            }
            for &k in &order[i..=j] {
                r[k] = (i + j) as f64 / 2.0 + 1.0;
            }
            i = j + 1;
        }
        r
    }
    let n = a.len().min(b.len());
    if n < 3 {
        return None;
    }
    let (ra, rb) = (ranks(&a[..n]), ranks(&b[..n]));
    let varies = |r: &[f64]| r.windows(2).any(|w| w[0] != w[1]);
    (varies(&ra) && varies(&rb)).then(|| correlation(&ra, &rb))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_ranks_ties_and_orders() {
        let a = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(spearman(&a, &[10.0, 20.0, 30.0, 40.0]), Some(1.0));
        assert_eq!(spearman(&a, &[4.0, 3.0, 2.0, 1.0]), Some(-1.0));
        // Ties take their mean rank: [1, 2.5, 2.5, 4] against [1, 2, 3, 4].
        let r = spearman(&[1.0, 2.0, 2.0, 3.0], &a).expect("defined");
        assert!((r - 0.948_683_298).abs() < 1e-6, "{r}");
        assert_eq!(spearman(&a[..2], &a[..2]), None);
        assert_eq!(spearman(&a, &[5.0; 4]), None);
    }

    #[test]
    fn structure_gates_and_correlation_is_pearson() {
        assert_eq!(structure(0.9), 1.0);
        assert_eq!(structure(0.25), 0.5);
        assert_eq!(structure(-0.3), 0.0);
        let r = correlation(&[1.0, 2.0, 3.0], &[2.0, 4.0, 7.0]);
        assert!(r > 0.98 && r < 1.0, "{r}");
        assert_eq!(correlation(&[1.0, 1.0], &[1.0, 2.0]), 0.0);
    }

    #[test]
    fn below_the_trusted_level_the_description_warns() {
        let a = |score| Agreement {
            score,
            along: score,
            along_held_out: score,
            along_trials: 300,
            translational: 0.9,
            rotational: 0.2,
            distance: 0.9,
            pressure: 0.9,
            pairs: 10,
            segments: 2,
        };
        assert!(a(TRUSTED_AGREEMENT).trusted());
        assert!(describe(&a(TRUSTED_AGREEMENT - 0.01)).contains("WARNING"));
        assert!(!describe(&a(0.8)).contains("WARNING"));
    }
}
