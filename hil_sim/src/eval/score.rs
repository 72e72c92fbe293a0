//! How a trial is scored: reaching the target and holding still at it.
//!
//! A trial's course is the true contact point every tenth of a second and the commanded twist of
//! every servo cycle ([`TrialTrace`]); from it come the old measure, *reached* (the contact
//! within the tolerance at the timeout, having stayed there since [`Trial::converged_s`]), and
//! the measures of holding ([`Holding`]): the time to settle, the contact's travel and the rms
//! commanded speed over the trial's last [`HoldRule::window_s`]. A trial *succeeds* only if it
//! reached the target and ended still there ([`HoldRule`]): a servo that arrives and then slides
//! back and forth across the target at its speed limit reaches but does not succeed.

use serde::Serialize;

use super::EvalOptions;

/// Commanded linear speed under which the servo counts as at rest for the time to settle (m/s):
/// a fifth of the daemon's default `max_linear_speed`.
pub const REST_LINEAR_SPEED: f64 = 1e-3;
/// Commanded angular speed under which the servo counts as at rest (rad/s): a fifth of the
/// daemon's default `max_angular_speed`.
pub const REST_ANGULAR_SPEED: f64 = 0.06;

/// What ending still means: over the last `window_s` of a trial, the true contact point stays
/// within `still_mm` of itself (the largest distance between two of its positions).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HoldRule {
    /// The closing window (s).
    pub window_s: f64,
    /// The largest travel of a trial that ends still (mm).
    pub still_mm: f64,
}

impl Default for HoldRule {
    fn default() -> Self {
        Self {
            window_s: 3.0,
            still_mm: 0.2,
        }
    }
}

/// What a trial's scores and figure need that its [`Trial`] does not keep: the true contact
/// every tenth of a second of simulated time, and the commanded speed of every servo cycle.
#[derive(Debug, Clone, Default)]
pub struct TrialTrace {
    /// Simulated time since the servo was enabled (s).
    pub t_s: Vec<f64>,
    /// Distance from the true contact point to the target's (mm; NaN off contact).
    pub contact_error_mm: Vec<f64>,
    /// The daemon's latent error as its newest status gave it (NaN when it had none).
    pub latent_error: Vec<f64>,
    /// The true contact point (finger frame, m).
    pub contact: Vec<[f64; 3]>,
    /// The target's contact point and outward normal (finger frame).
    pub goal: ([f64; 3], [f64; 3]),
    /// Per servo cycle: simulated time since enabling (s), the commanded linear speed (m/s)
    /// and angular speed (rad/s).
    pub command: Vec<(f64, f64, f64)>,
}

impl TrialTrace {
    /// One more point of the course.
    pub fn push(&mut self, t_s: f64, contact_error_mm: f64, latent_error: f64, contact: [f64; 3]) {
        self.t_s.push(t_s);
        self.contact_error_mm.push(contact_error_mm);
        self.latent_error.push(latent_error);
        self.contact.push(contact);
    }

    /// One servo cycle's command at `t_s`: the twist (base frame; its speeds are the same in any
    /// frame).
    pub fn push_command(&mut self, t_s: f64, twist: &[f64; 6]) {
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        self.command
            .push((t_s, norm(&twist[..3]), norm(&twist[3..])));
    }
}

/// How a trial held its target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Holding {
    /// Time from enabling after which, to the end, the contact stayed within the tolerance and
    /// the commanded twist under [`REST_LINEAR_SPEED`] and [`REST_ANGULAR_SPEED`] (s); none
    /// if that never began.
    pub settled_s: Option<f64>,
    /// The largest distance between two true contact points of the closing window (mm;
    /// infinite when contact was lost in it).
    pub travel_mm: f64,
    /// Root mean square of the commanded linear speed over the closing window (mm/s).
    pub rms_speed_mm_s: f64,
    /// Root mean square of the commanded angular speed over the closing window (rad/s).
    pub rms_angular_speed_rad_s: f64,
}

/// The holding measures of `trace`, a trial of `end_s` seconds, with success within
/// `tolerance_mm`, over `rule`'s window.
pub fn holding(trace: &TrialTrace, end_s: f64, tolerance_mm: f64, rule: &HoldRule) -> Holding {
    let from = end_s - rule.window_s;
    let window: Vec<[f64; 3]> = trace
        .t_s
        .iter()
        .zip(&trace.contact_error_mm)
        .zip(&trace.contact)
        .filter(|((t, _), _)| **t >= from)
        .map(|((_, e), c)| {
            if e.is_finite() {
                *c
            } else {
                [f64::INFINITY; 3]
            }
        })
        .collect();
    let mut travel: f64 = 0.0;
    for (i, a) in window.iter().enumerate() {
        for b in &window[i + 1..] {
            travel = travel.max(distance_mm(a, b));
        }
    }
    if travel.is_nan() {
        travel = f64::INFINITY;
    }
    let closing: Vec<&(f64, f64, f64)> = trace.command.iter().filter(|c| c.0 >= from).collect();
    let rms = |f: fn(&(f64, f64, f64)) -> f64| {
        if closing.is_empty() {
            0.0
        } else {
            (closing.iter().map(|c| f(c).powi(2)).sum::<f64>() / closing.len() as f64).sqrt()
        }
    };
    // Settled since the first point after which every point is within the tolerance and every
    // command at rest: found walking back from the end.
    let at_rest = |c: &(f64, f64, f64)| c.1 <= REST_LINEAR_SPEED && c.2 <= REST_ANGULAR_SPEED;
    let last_moving = trace
        .command
        .iter()
        .rev()
        .find(|c| !at_rest(c))
        .map_or(f64::NEG_INFINITY, |c| c.0);
    let mut settled = None;
    for (t, e) in trace.t_s.iter().zip(&trace.contact_error_mm).rev() {
        if e.is_nan() || *e > tolerance_mm || *t <= last_moving {
            break;
        }
        settled = Some(*t);
    }
    Holding {
        settled_s: settled,
        travel_mm: travel,
        rms_speed_mm_s: rms(|c| c.1) * 1e3,
        rms_angular_speed_rad_s: rms(|c| c.2),
    }
}

/// Distance between two points given in metres, in millimetres.
pub(super) fn distance_mm(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
        * 1e3
}

/// One trial's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    /// Trial number.
    pub index: u32,
    /// When the trial ended: simulated time since the simulator (its sensor) started (s).
    pub ended_at_s: f64,
    /// `rotation` or `translation`.
    pub motion: &'static str,
    /// Target skin location `(u, v)`.
    pub target: [f64; 2],
    /// Start skin location `(u, v)`.
    pub start: [f64; 2],
    /// Pressing force of both placements (N).
    pub force_n: f64,
    /// By place: the target's true pressure, the noise-free one at that place and force
    /// (counts); `None` when the target was captured.
    pub target_pressure: Option<f64>,
    /// Targets drawn again before this one was taken (capture: below the contact threshold;
    /// by place: refused by the daemon as not demonstrated).
    pub targets_refused: u32,
    /// Contact error when the servo was enabled (mm).
    pub start_error_mm: f64,
    /// Contact error at the timeout (mm).
    pub final_error_mm: f64,
    /// Smallest contact error seen (mm).
    pub best_error_mm: f64,
    /// Force at the timeout minus the target's (N).
    pub force_error_n: f64,
    /// Angle between the finger's orientation at the target and at the timeout (rad). It
    /// decides success only where the contact point cannot (the pad's yaw targets): elsewhere a
    /// target may be felt again in another pose.
    pub orientation_error_rad: f64,
    /// Simulated time after which the error stayed within the tolerance (s); none if it did
    /// not end within it.
    pub converged_s: Option<f64>,
    /// Within the tolerance at the timeout, having stayed there since `converged_s` (the
    /// evaluation's success rule before it measured holding).
    pub reached: bool,
    /// How the trial held the target ([`holding`]).
    #[serde(flatten)]
    pub holding: Holding,
    /// The contact moved less than the rule's `still_mm` over the closing window.
    pub still: bool,
    /// Reached and still (and, for the pad's yaw targets, within the orientation tolerance).
    pub success: bool,
    /// With `--disturb-at`: the contact error just after the finger was pushed back to the
    /// start (mm; none without a disturbance).
    pub disturbed_error_mm: Option<f64>,
    /// The finger lost contact with the handle at some point.
    pub lost_contact: bool,
    /// Deadline misses the daemon counted during the trial (in real time, a loaded machine; in
    /// lockstep none, since the daemon counts its deadline in the simulator's time).
    pub deadline_misses: u64,
}

impl Trial {
    /// Trial `index`, ended at `ended_at_s`, in which the servo took none of the targets drawn
    /// (each refused: below the model's contact threshold, or not demonstrated there); the
    /// last one drawn is `target` from `start` at `force_n`. A failure: nothing reached, no
    /// error measured (NaN), no hold.
    #[must_use]
    pub fn refused(
        index: u32,
        ended_at_s: f64,
        motion: &'static str,
        target: [f64; 2],
        start: [f64; 2],
        force_n: f64,
    ) -> Self {
        Self {
            index,
            ended_at_s,
            motion,
            target,
            start,
            force_n,
            target_pressure: None,
            targets_refused: super::MAX_TARGET_DRAWS,
            start_error_mm: f64::NAN,
            final_error_mm: f64::NAN,
            best_error_mm: f64::NAN,
            force_error_n: f64::NAN,
            orientation_error_rad: f64::NAN,
            converged_s: None,
            reached: false,
            holding: Holding {
                settled_s: None,
                travel_mm: f64::INFINITY,
                rms_speed_mm_s: f64::NAN,
                rms_angular_speed_rad_s: f64::NAN,
            },
            still: false,
            success: false,
            disturbed_error_mm: None,
            lost_contact: false,
            deadline_misses: 0,
        }
    }
}

/// Per motion type: trials, successes and medians.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// `rotation`, `translation` or `all`.
    pub motion: &'static str,
    /// Trials.
    pub trials: usize,
    /// Successful trials: reached and ended still.
    pub successes: usize,
    /// Trials that reached the target (within the tolerance at the timeout).
    pub reached: usize,
    /// Trials that ended still.
    pub still: usize,
    /// Median start error (mm).
    pub median_start_error_mm: f64,
    /// Median final error (mm); trials that lost contact count as the largest (NaN when they are
    /// more than half).
    pub median_final_error_mm: f64,
    /// Median time to converge of the successful trials (s).
    pub median_converged_s: Option<f64>,
    /// Median time to settle of the successful trials (s).
    pub median_settled_s: Option<f64>,
    /// Median travel over the closing window (mm; trials that lost contact in it count as the
    /// largest).
    pub median_travel_mm: f64,
}

/// Summaries for rotation, translation and all trials.
pub fn summarize(trials: &[Trial]) -> Vec<Summary> {
    let median = |v: Vec<f64>| tactile_core::stats::median(v);
    ["rotation", "translation", "all"]
        .into_iter()
        .map(|motion| {
            let t: Vec<&Trial> = trials
                .iter()
                .filter(|t| motion == "all" || t.motion == motion)
                .collect();
            Summary {
                motion,
                trials: t.len(),
                successes: t.iter().filter(|t| t.success).count(),
                reached: t.iter().filter(|t| t.reached).count(),
                still: t.iter().filter(|t| t.still).count(),
                median_start_error_mm: median(t.iter().map(|t| t.start_error_mm).collect())
                    .unwrap_or(f64::NAN),
                median_final_error_mm: median(t.iter().map(|t| t.final_error_mm).collect())
                    .unwrap_or(f64::NAN),
                median_converged_s: median(
                    t.iter()
                        .filter(|t| t.success)
                        .filter_map(|t| t.converged_s)
                        .collect(),
                ),
                median_settled_s: median(
                    t.iter()
                        .filter(|t| t.success)
                        .filter_map(|t| t.holding.settled_s)
                        .collect(),
                ),
                median_travel_mm: median(t.iter().map(|t| t.holding.travel_mm).collect())
                    .unwrap_or(f64::NAN),
            }
        })
        .collect()
}

/// The table `tactile-sim eval` prints.
pub fn table(trials: &[Trial], opts: &EvalOptions) -> String {
    let mut s = String::new();
    s.push_str(
        "trial motion       target (u mm, v rad)  start (u mm, v rad)   error start -> end (mm)  \
         converged   settled  travel  force err  angle err  result\n",
    );
    for t in trials {
        s.push_str(&row(t));
    }
    s.push_str(&format!(
        "\nsuccess = reached (within {} mm at the timeout, having stayed within it) and still (the \
         true contact moved less than {} mm over the last {} s){}\n",
        opts.tolerance_mm,
        opts.hold.still_mm,
        opts.hold.window_s,
        if opts.planar {
            format!(" (rotation targets: and within {} rad)", opts.tolerance_rad)
        } else {
            String::new()
        }
    ));
    let misses: u64 = trials.iter().map(|t| t.deadline_misses).sum();
    if misses > 0 {
        s.push_str(&format!(
            "the daemon missed {misses} sample deadlines during servoing (a loaded machine, in \
             real time)\n"
        ));
    }
    for m in summarize(trials) {
        if m.trials == 0 {
            continue;
        }
        s.push_str(&format!(
            "{:<12} {:>3}/{:<3} succeeded ({:>5.1} %; reached {}, still {}), median error {:.2} mm \
             -> {}, median time to converge {}, to settle {}, median travel {:.2} mm\n",
            m.motion,
            m.successes,
            m.trials,
            100.0 * m.successes as f64 / m.trials as f64,
            m.reached,
            m.still,
            m.median_start_error_mm,
            // Trials that lost contact count as the largest errors.
            if m.median_final_error_mm.is_nan() {
                "no contact (most trials lost it)".to_owned()
            } else {
                format!("{:.2} mm", m.median_final_error_mm)
            },
            m.median_converged_s
                .map_or_else(|| "-".to_owned(), |c| format!("{c:.2} s")),
            m.median_settled_s
                .map_or_else(|| "-".to_owned(), |c| format!("{c:.2} s")),
            m.median_travel_mm,
        ));
    }
    s
}

/// One trial's line of [`table`].
fn row(t: &Trial) -> String {
    format!(
        "{:>5} {:<12} ({:>6.1}, {:>5.2})        ({:>6.1}, {:>5.2})        {:>6.2} -> {:>6.2}         \
         {:>9} {:>9} {:>7}  {:>+7.2} N  {:>5.3} rad  {}\n",
        t.index,
        t.motion,
        t.target[0] * 1e3,
        t.target[1],
        t.start[0] * 1e3,
        t.start[1],
        t.start_error_mm,
        t.final_error_mm,
        t.converged_s
            .map_or_else(|| "-".to_owned(), |c| format!("{c:.2} s")),
        t.holding
            .settled_s
            .map_or_else(|| "-".to_owned(), |c| format!("{c:.2} s")),
        if t.holding.travel_mm.is_finite() {
            format!("{:.2}", t.holding.travel_mm)
        } else {
            "lost".to_owned()
        },
        t.force_error_n,
        t.orientation_error_rad,
        match (t.success, t.lost_contact, t.reached) {
            (true, _, _) => "ok",
            (false, _, true) if !t.still => "FAILED (reached, not still)",
            (false, true, _) => "FAILED (lost contact)",
            (false, false, _) => "FAILED",
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summaries_count_and_take_medians_per_motion() {
        let trial = |motion, e0, e1, ok: bool| Trial {
            index: 0,
            ended_at_s: 0.0,
            motion,
            target: [0.0; 2],
            start: [0.0; 2],
            force_n: 2.0,
            target_pressure: None,
            targets_refused: 0,
            start_error_mm: e0,
            final_error_mm: e1,
            best_error_mm: e1,
            force_error_n: 0.0,
            orientation_error_rad: 0.0,
            converged_s: ok.then_some(1.0),
            reached: ok,
            holding: Holding {
                settled_s: ok.then_some(1.5),
                travel_mm: if ok { 0.0 } else { 1.0 },
                rms_speed_mm_s: 0.0,
                rms_angular_speed_rad_s: 0.0,
            },
            still: ok,
            success: ok,
            disturbed_error_mm: None,
            lost_contact: false,
            deadline_misses: 0,
        };
        let t = [
            trial("rotation", 4.0, 3.0, false),
            trial("translation", 6.0, 0.5, true),
            trial("translation", 8.0, 1.5, true),
            trial("translation", 5.0, 2.5, false),
        ];
        let s = summarize(&t);
        assert_eq!((s[0].trials, s[0].successes), (1, 0));
        assert_eq!(s[0].median_converged_s, None);
        assert_eq!((s[1].trials, s[1].successes), (3, 2));
        assert_eq!(s[1].median_final_error_mm, 1.5);
        assert_eq!(s[1].median_start_error_mm, 6.0);
        assert_eq!((s[2].trials, s[2].successes), (4, 2));
        assert_eq!(s[2].median_final_error_mm, 2.0);
        let text = table(&t, &super::super::tests::opts());
        assert!(text.contains("translation    2/3"), "{text}");
        assert!(text.contains("FAILED"), "{text}");
    }

    #[test]
    fn a_trial_whose_targets_were_all_refused_is_a_failure_the_summary_counts() {
        let mut t = vec![Trial::refused(
            3,
            12.0,
            "rotation",
            [1.0, 0.5],
            [2.0, 0.4],
            2.0,
        )];
        let s = summarize(&t);
        assert_eq!((s[0].trials, s[0].successes, s[0].reached), (1, 0, 0));
        assert_eq!(t[0].targets_refused, super::super::MAX_TARGET_DRAWS);
        assert!(!t[0].still && t[0].final_error_mm.is_nan());
        let text = table(&t, &super::super::tests::opts());
        assert!(text.contains("rotation       0/1"), "{text}");
        // The JSON has every field (the non-finite numbers as null).
        t.push(t[0].clone());
        let json = serde_json::to_string(&t).expect("json");
        assert!(json.contains("\"targets_refused\":20"), "{json}");
    }

    /// A course sampled as the evaluation samples it: a contact point every 0.1 s and a command
    /// every cycle, from `at(t) -> (x mm along the skin, commanded speed m/s)`.
    fn course(end_s: f64, at: impl Fn(f64) -> (f64, f64)) -> TrialTrace {
        let mut c = TrialTrace::default();
        for k in 0..=(end_s * 100.0).round() as u32 {
            let t = f64::from(k) / 100.0;
            let (x, v) = at(t);
            c.push_command(t, &[v, 0.0, 0.0, 0.0, 0.0, 0.0]);
            if k % 10 == 0 {
                c.push(t, x.abs(), 0.0, [x * 1e-3, 0.0, 0.0]);
            }
        }
        c
    }

    /// A servo that reaches the target and then sweeps across it at 5 mm/s (today's hunting:
    /// ±1 mm around the target every 0.8 s) reaches but does not end still; one that comes to
    /// rest ends still, settled when it stopped.
    #[test]
    fn hunting_reaches_but_is_not_still_and_a_stop_settles() {
        let rule = HoldRule::default();
        let hunting = course(10.0, |t| {
            let phase = (t / 0.4).floor() as i64;
            let s = t / 0.4 - phase as f64;
            let x = if phase % 2 == 0 {
                -1.0 + 2.0 * s
            } else {
                1.0 - 2.0 * s
            };
            (x, 0.005)
        });
        let h = holding(&hunting, 10.0, 2.0, &rule);
        assert!((h.travel_mm - 2.0).abs() < 0.05, "{h:?}");
        assert!((h.rms_speed_mm_s - 5.0).abs() < 1e-9, "{h:?}");
        assert_eq!(h.settled_s, None, "it never stops commanding");
        assert!(h.travel_mm >= rule.still_mm);

        // From 5 mm at 5 mm/s for 1 s, then at rest on the target.
        let stopping = course(10.0, |t| {
            if t < 1.0 {
                (5.0 - 5.0 * t, 0.005)
            } else {
                (0.0, 0.0)
            }
        });
        let h = holding(&stopping, 10.0, 2.0, &rule);
        assert_eq!(h.travel_mm, 0.0);
        assert_eq!(h.rms_speed_mm_s, 0.0);
        // Within 2 mm from 0.6 s, but commanding until 0.99 s: settled at the first point after.
        assert_eq!(h.settled_s, Some(1.0), "{h:?}");

        // Contact lost in the closing window: infinitely far from still.
        let mut lost = stopping.clone();
        let n = lost.contact_error_mm.len();
        lost.contact_error_mm[n - 5] = f64::NAN;
        let h = holding(&lost, 10.0, 2.0, &rule);
        assert!(h.travel_mm.is_infinite() && h.settled_s.is_some(), "{h:?}");
    }
}
