//! `tactile-sim eval`: the learned servo in closed loop, scored by the simulator's ground truth.
//!
//! Three kinds of process, as on a real robot: the simulator (`tactile-sim run`, lockstep or
//! real time), the daemon (`tactiled` with the model under test) and the client (`tactilectl`,
//! one process per request), all under a service prefix of their own. This process starts them,
//! places the finger through the simulator's control service, asks the daemon for targets through
//! `tactilectl`, and reads the simulator's ground truth to score each trial.
//!
//! A trial: put the finger on a random contact location (inside what the demonstrations cover),
//! let the 1 Hz filter settle, capture that reading as the target, put the finger on a start
//! location in contact elsewhere (the same roll angle and another place along the finger for a
//! translation trial, the same place along the finger and another roll angle for a rotation
//! trial), enable the servo and run for the timeout. Scores: the distance between the true
//! contact point and the target's (in the finger frame, mm: the chord, which is within 2 % of the
//! geodesic on the skin for the distances that matter here), the final force error, the time
//! after which the error stayed within the tolerance, and success (within the tolerance at the
//! timeout, having converged before it).
//!
//! The children are stopped (SIGTERM, then SIGKILL after two seconds) and the temporary
//! directory removed when this process ends, also on Ctrl-C, which abandons the trial under way
//! and prints the trials finished.

mod plot;
mod rig;
mod score;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactile_config::SimConfig;
use tactile_ipc::{GroundTruth, SimControlKind, SimControlRequest};

use crate::world::World;
use plot::Plotter;
pub(crate) use rig::sim_request;
use rig::{Rig, check};
use score::distance_mm;
pub use score::{
    HoldRule, Holding, REST_ANGULAR_SPEED, REST_LINEAR_SPEED, Summary, Trial, TrialTrace, holding,
    summarize, table,
};

/// Samples (at 100 Hz) given to the 1 Hz filter after each placement.
const SETTLE_SAMPLES: u64 = 300;

/// What to evaluate and how.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Trials; even ones are rotation trials, odd ones translation trials.
    pub trials: u32,
    /// Seed of the trials' locations and forces.
    pub seed: u64,
    /// The model file the daemon runs.
    pub model: PathBuf,
    /// Inverse dynamics instead of the model's own (`NJ`, `LL`, `NG`).
    pub inverse_dynamics: Option<tactile_core::dynamics::Method>,
    /// Servo time per trial (s of simulated time).
    pub timeout_s: f64,
    /// Success tolerance on the contact point (mm).
    pub tolerance_mm: f64,
    /// What ending still means ([`HoldRule`]).
    pub hold: HoldRule,
    /// A disturbance: this long after enabling (s), the finger is pushed back to the trial's
    /// start contact (the simulator's control service, the servo still enabled), and the
    /// trial runs on for the timeout from there.
    pub disturb_at_s: Option<f64>,
    /// Off contact at the start of each trial, after the reset (s; at least 5 samples).
    pub rest_s: f64,
    /// Success tolerance on the finger's orientation (rad), for the targets whose contact point
    /// equals the start's (the pad's yaw targets).
    pub tolerance_rad: f64,
    /// The simulator's configuration (geometry, seed, clock); its prefix is replaced.
    pub sim: SimConfig,
    /// Extra `[servo]` settings of the daemon, `key = value` in TOML (e.g. `pressure_weight = 1`).
    pub servo: Vec<String>,
    /// Write every servo cycle of every trial (daemon status and ground truth) to this file as
    /// JSON lines.
    pub trace: Option<PathBuf>,
    /// Turn the daemon's flight recorder on (continuous) into this directory.
    pub record: Option<PathBuf>,
    /// Draw a figure per trial and a summary into this directory (module `eval::plot`).
    pub plot: Option<PathBuf>,
    /// Run the daemon with SCHED_FIFO and locked memory (its defaults) instead of without.
    pub fifo: bool,
    /// Run the geometry-aware servo (`tactile-sim oracle`, ground truth) instead of tactiled:
    /// the upper bound. `model`, `inverse_dynamics` and `servo` are then unused.
    pub geometry_aware: bool,
    /// Start nothing: evaluate the simulator and servo already running under the prefix of
    /// `sim` (a live system whose daemon got its model from `tactile-train publish`). The
    /// daemon's settings are its own; `model`, `inverse_dynamics`, `servo`, `record` and
    /// `fifo` are then unused.
    pub attach: bool,
    /// When attached: the servo's own prefix, when it is not the simulator's (its statuses are
    /// then paired with the simulator's samples by time stamp).
    pub servo_prefix: Option<String>,
    /// The demonstrations of the skin under test ([`crate::skin::Skin::ranges`]): the
    /// trials' targets and starts lie inside them.
    pub ranges: crate::demo::Ranges,
    /// The skin is flat ([`crate::skin::Skin::is_planar`]): its rotation targets are yaws.
    pub planar: bool,
    /// Name each trial's target by its true place and pressure (`tactilectl target at U V
    /// --pressure P`, the model's place map) instead of touching it and capturing the reading.
    pub by_place: bool,
}
/// The angle of the rotation between two row-major rotation matrices (rad).
fn angle_between(a: &[f64; 9], b: &[f64; 9]) -> f64 {
    let (ra, rb) = (
        nalgebra::Matrix3::from_row_slice(a),
        nalgebra::Matrix3::from_row_slice(b),
    );
    let c = (((ra.transpose() * rb).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos()
}

/// Draw trial `i`'s motion, target, start and force.
fn draw(
    rng: &mut ChaCha8Rng,
    i: u32,
    opts: &EvalOptions,
) -> (&'static str, [f64; 2], [f64; 2], f64) {
    let r = opts.ranges;
    // Keep a margin inside the demonstrated ranges: the model knows nothing beyond them.
    let inner = |[lo, hi]: [f64; 2], f: f64| {
        let m = (hi - lo) * f;
        [lo + m, hi - m]
    };
    let pick = |rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]| rng.random_range(lo..=hi);
    let force = rng.random_range(1.5..=2.5);
    if i.is_multiple_of(2) {
        let u = pick(rng, inner(r.rotation_u, 0.15));
        let [lo, hi] = inner(r.rotation_v, 0.15);
        // A sixth of the demonstrated roll (0.4 rad on the BioTac: about 3 mm of skin).
        let (target, start) = apart(rng, lo, hi, (r.rotation_v[1] - r.rotation_v[0]) / 6.0);
        ("rotation", [u, target], [u, start], force)
    } else {
        let v = pick(rng, inner(r.translation_v, 0.15));
        let [lo, hi] = inner(r.translation_u, 0.1);
        // A fifth of the demonstrated swipe (4 mm on the BioTac).
        let (target, start) = apart(rng, lo, hi, (r.translation_u[1] - r.translation_u[0]) / 5.0);
        ("translation", [target, v], [start, v], force)
    }
}

/// The target, touched and captured: its ground truth, the finger's rotation there, no named
/// pressure.
fn capture_target(
    rig: &mut Rig<'_>,
    target: [f64; 2],
    force: f64,
) -> anyhow::Result<(GroundTruth, [f64; 9], Option<f64>)> {
    let goal = rig.place(target, force).context("placing the target")?;
    rig.ctl(&["target", "capture"])?;
    Ok((goal, rig.finger_rotation()?, None))
}

/// The target named by its true place and pressure (`tactilectl target at`): the ground truth
/// and the finger's rotation of `world` placed there, and the noise-free pressure it reads.
fn name_target(
    rig: &mut Rig<'_>,
    world: &mut World,
    target: [f64; 2],
    force: f64,
) -> anyhow::Result<(GroundTruth, [f64; 9], Option<f64>)> {
    world.reset();
    world
        .place_contact(target[0], target[1], force)
        .map_err(|e| anyhow::anyhow!("placing the evaluation's world at the target: {e}"))?;
    let goal = world.truth(0, 0);
    if goal.in_contact != 1 {
        bail!("the target place {target:?} at {force} N is not in contact");
    }
    let pressure = tactile_core::pressure(&tactile_core::Reading::from(world.clean_tared()));
    let rotation = world.peek_robot_state(0).ee_rotation;
    rig.ctl(&[
        "target",
        "at",
        &(target[0] * 1e3).to_string(),
        &target[1].to_degrees().to_string(),
        "--pressure",
        &pressure.to_string(),
    ])?;
    Ok((goal, rotation, Some(pressure)))
}

/// Two values in `[lo, hi]` at least `min_gap` and at most twice that apart.
fn apart(rng: &mut ChaCha8Rng, lo: f64, hi: f64, min_gap: f64) -> (f64, f64) {
    let gap = rng.random_range(min_gap..=(2.0 * min_gap).min(hi - lo));
    let target = rng.random_range(lo..=(hi - gap));
    let start = target + gap;
    if rng.random_bool(0.5) {
        (target, start)
    } else {
        (start, target)
    }
}

/// Trial `i`: reset, a target captured (drawn again when the daemon cannot capture it), the
/// start placed, servoing for `duration_samples`; `None` when it was interrupted.
#[allow(
    clippy::too_many_lines,
    reason = "one trial's protocol in the order it runs (the evaluation's definition of a trial, hil_sim/README.md), with the conditions of its figures beside the steps."
)]
fn run_trial(
    rig: &mut Rig<'_>,
    mut world: Option<&mut World>,
    opts: &EvalOptions,
    i: u32,
    stop: &AtomicBool,
    mut trace: Option<&mut std::io::BufWriter<std::fs::File>>,
    duration_samples: u64,
) -> anyhow::Result<Option<(Trial, TrialTrace)>> {
    let rate = f64::from(opts.sim.sim.tactile_rate_hz);
    // Trial i is a function of (seed, i) alone, whatever the servo did before: its own
    // random stream, and the arm back at its initial joints (where each placement's inverse
    // kinematics starts).
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    rng.set_stream(u64::from(i));
    rig.sim_request(SimControlRequest::new(1, SimControlKind::Reset))?;
    rig.advance(((opts.rest_s * rate).round() as u64).max(5))?;
    // The rest's cycles (off contact: where the daemon re-tares) go into the trace too.
    rig.trace(i, trace.as_deref_mut())?;
    // A target the daemon cannot take (captured: the reading below the model's contact
    // threshold at that place and force; by place: not demonstrated there) is drawn again.
    let mut attempt = 0;
    let (motion, target, start, force, (goal, goal_rotation, target_pressure)) = loop {
        attempt += 1;
        let (motion, target, start, force) = draw(&mut rng, i, opts);
        let named = match world.as_deref_mut() {
            None => capture_target(rig, target, force),
            Some(w) => name_target(rig, w, target, force),
        };
        match named {
            Ok(named) => break (motion, target, start, force, named),
            Err(e) if attempt < MAX_TARGET_DRAWS => {
                eprintln!("trial {i}: target drawn again: {e:#}");
            }
            // The servo would not take a target here: a failed trial (the user could not set
            // one), not the end of the evaluation.
            Err(e) => {
                eprintln!("trial {i}: failed, {MAX_TARGET_DRAWS} targets refused; the last: {e:#}");
                let ended_at_s = rig.advance(1)?.sample_seq as f64 / rate;
                let trial = Trial::refused(i, ended_at_s, motion, target, start, force);
                return Ok(Some((trial, TrialTrace::default())));
            }
        }
    };
    let from = rig.place(start, force)?;
    let e0 = distance_mm(&from.contact_point, &goal.contact_point);
    rig.trace(i, None)?;
    let misses0 = rig.misses;
    rig.ctl(&["enable"])?;
    // Time counts in samples from the settled start placement (so it includes the enable's
    // round trip): in lockstep the simulator keeps running while this process works.
    let enabled_at = from.sample_seq;
    let disturb_at = opts
        .disturb_at_s
        .map(|t| enabled_at + (t * rate).round() as u64);
    let end = disturb_at.unwrap_or(enabled_at) + duration_samples;
    let mut disturbed = None;
    let mut now = from;
    let (mut best, mut converged, mut lost) = (e0, None, false);
    let mut course = TrialTrace {
        goal: (goal.contact_point, goal.contact_normal),
        ..TrialTrace::default()
    };
    course.push(0.0, e0, rig.latest_latent_error()?, from.contact_point);
    while now.sample_seq < end {
        now = match rig.advance(10) {
            Ok(t) => t,
            Err(_) if stop.load(Ordering::Relaxed) => return Ok(None),
            Err(e) => return Err(e),
        };
        let latent_error = rig.latest_latent_error()?;
        for (seq, twist) in rig.trace(i, trace.as_deref_mut())? {
            if seq > enabled_at {
                course.push_command((seq - enabled_at) as f64 / rate, &twist);
            }
        }
        let e = distance_mm(&now.contact_point, &goal.contact_point);
        course.push(
            (now.sample_seq - enabled_at) as f64 / rate,
            if now.in_contact == 1 { e } else { f64::NAN },
            latent_error,
            now.contact_point,
        );
        if disturbed.is_none() && disturb_at.is_some_and(|at| now.sample_seq >= at) {
            // Pushed away while holding: the finger put back at the start contact at once.
            let mut req = SimControlRequest::new(1, SimControlKind::PlaceContact);
            req.skin_location = start;
            req.force = force;
            rig.sim_request(req)?;
            now = rig.advance(1)?;
            disturbed = Some(distance_mm(&now.contact_point, &goal.contact_point));
            converged = None;
            continue;
        }
        lost |= now.in_contact != 1;
        best = best.min(e);
        if now.in_contact == 1 && e <= opts.tolerance_mm {
            converged.get_or_insert((now.sample_seq - enabled_at) as f64 / rate);
        } else {
            converged = None;
        }
    }
    let orientation_error = angle_between(&goal_rotation, &rig.finger_rotation()?);
    rig.ctl(&["disable"])?;
    rig.ctl(&["target", "clear"])?;
    if stop.load(Ordering::Relaxed) {
        return Ok(None);
    }
    let e1 = distance_mm(&now.contact_point, &goal.contact_point);
    let held = holding(
        &course,
        (now.sample_seq - enabled_at) as f64 / rate,
        opts.tolerance_mm,
        &opts.hold,
    );
    let reached = converged.is_some();
    let still = held.travel_mm < opts.hold.still_mm;
    let trial = Trial {
        index: i,
        ended_at_s: now.sample_seq as f64 / rate,
        motion,
        target,
        start,
        force_n: force,
        target_pressure,
        targets_refused: attempt - 1,
        start_error_mm: e0,
        final_error_mm: if now.in_contact == 1 { e1 } else { f64::NAN },
        best_error_mm: best,
        force_error_n: now.normal_force - goal.normal_force,
        orientation_error_rad: orientation_error,
        converged_s: converged,
        reached,
        holding: held,
        still,
        success: reached
            && still
            && (motion != "rotation" || !opts.planar || orientation_error <= opts.tolerance_rad),
        disturbed_error_mm: disturbed,
        lost_contact: lost,
        deadline_misses: rig.misses - misses0,
    };
    Ok(Some((trial, course)))
}

/// Targets drawn for one trial before it counts as failed, none taken.
const MAX_TARGET_DRAWS: u32 = 20;

/// The options' numbers in range, or an error naming the flag.
fn check_options(opts: &EvalOptions) -> anyhow::Result<()> {
    if !(opts.timeout_s.is_finite() && opts.timeout_s > 0.0) {
        bail!(
            "--timeout must be a positive number of seconds, not {}",
            opts.timeout_s
        );
    }
    if !(opts.hold.window_s.is_finite()
        && opts.hold.window_s > 0.0
        && opts.hold.window_s <= opts.timeout_s)
    {
        bail!(
            "--hold-window must be a positive number of seconds within --timeout ({} s), not {}",
            opts.timeout_s,
            opts.hold.window_s
        );
    }
    if !(opts.rest_s.is_finite() && (0.0..=600.0).contains(&opts.rest_s)) {
        bail!(
            "--rest must be between 0 and 600 seconds, not {}",
            opts.rest_s
        );
    }
    if let Some(t) = opts.disturb_at_s
        && !(t.is_finite() && t > 0.0)
    {
        bail!("--disturb-at must be a positive number of seconds, not {t}");
    }
    if !(opts.hold.still_mm.is_finite() && opts.hold.still_mm > 0.0) {
        bail!(
            "--still-mm must be a positive number of millimetres, not {}",
            opts.hold.still_mm
        );
    }
    Ok(())
}

/// Run the evaluation; `progress` sees each trial as it ends. Stops early (with the trials so
/// far) when `stop` is set.
pub fn evaluate(
    opts: &EvalOptions,
    stop: &AtomicBool,
    mut progress: impl FnMut(&Trial),
) -> anyhow::Result<Vec<Trial>> {
    check_options(opts)?;
    let mut trace = match &opts.trace {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    let plotter = match &opts.plot {
        Some(dir) => Some(Plotter::new(
            dir,
            crate::skin::Skin::from_config(&opts.sim).map_err(anyhow::Error::msg)?,
            opts.tolerance_mm,
            opts.timeout_s,
        )?),
        None => None,
    };
    let mut rig = Rig::start(opts, stop)?;
    // By place, the targets' true pressures come from a world of this process (the same
    // configuration and seed as the simulator's, so the same skin and sensor), placed where
    // the target is: the daemon never feels the target.
    let mut world = if opts.by_place {
        Some(World::new(&opts.sim).context("the evaluation's own world (true pressures)")?)
    } else {
        None
    };
    let mut trials = Vec::new();
    let rate = f64::from(opts.sim.sim.tactile_rate_hz);
    let duration_samples = (opts.timeout_s * rate).round() as u64;
    for i in 0..opts.trials {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if let Err(e) = check(&mut rig.sim).and_then(|()| check(&mut rig.daemon)) {
            return Err(e.context(format!("before trial {i}")));
        }
        let outcome = run_trial(
            &mut rig,
            world.as_mut(),
            opts,
            i,
            stop,
            trace.as_mut(),
            duration_samples,
        );
        match outcome {
            Ok(Some((trial, course))) => {
                if let Some(p) = &plotter {
                    p.trial(&trial, &course)?;
                }
                progress(&trial);
                trials.push(trial);
            }
            Ok(None) => break,
            // Interrupted (SIGTERM, Ctrl-C) in the middle of a trial, in whatever step: the
            // trials finished stand. (Before, a stop while placing a target failed the run.)
            Err(_) if stop.load(Ordering::Relaxed) => break,
            Err(e) => return Err(e),
        }
    }
    if let Some(t) = &mut trace {
        use std::io::Write;
        t.flush()?;
    }
    if let Some(p) = &plotter {
        let summary = p.summary(&trials)?;
        eprintln!(
            "tactile-sim eval: figures in {}: {} and trial-NNN.png per trial",
            p.dir().display(),
            summary.display()
        );
    }
    Ok(trials)
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(super) fn opts() -> EvalOptions {
        EvalOptions {
            trials: 0,
            seed: 1,
            model: PathBuf::new(),
            inverse_dynamics: None,
            geometry_aware: false,
            attach: false,
            servo_prefix: None,
            by_place: false,
            ranges: crate::demo::ranges(tactile_config::SkinGeometry::Biotac),
            planar: false,
            timeout_s: 10.0,
            tolerance_mm: 2.0,
            hold: HoldRule::default(),
            disturb_at_s: None,
            rest_s: 0.05,
            tolerance_rad: 0.1,
            sim: SimConfig::default(),
            servo: Vec::new(),
            trace: None,
            record: None,
            plot: None,
            fifo: false,
        }
    }

    #[test]
    fn trials_stay_inside_the_demonstrations_and_start_away_from_the_target() {
        let o = opts();
        let r = o.ranges;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for i in 0..200 {
            let (motion, target, start, force) = draw(&mut rng, i, &o);
            assert!((1.5..=2.5).contains(&force));
            let inside = |x: f64, [lo, hi]: [f64; 2]| lo <= x && x <= hi;
            if motion == "rotation" {
                assert_eq!(target[0], start[0], "rotation trials keep u");
                assert!(inside(target[0], r.rotation_u) && inside(target[1], r.rotation_v));
                assert!(inside(start[1], r.rotation_v));
                assert!(
                    (target[1] - start[1]).abs()
                        >= (r.rotation_v[1] - r.rotation_v[0]) / 6.0 - 1e-12
                );
            } else {
                assert_eq!(target[1], start[1], "translation trials keep v");
                assert!(inside(target[0], r.translation_u) && inside(start[0], r.translation_u));
                assert!(inside(target[1], r.translation_v));
                assert!(
                    (target[0] - start[0]).abs()
                        >= (r.translation_u[1] - r.translation_u[0]) / 5.0 - 1e-12
                );
            }
        }
    }
}
