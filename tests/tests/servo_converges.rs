//! The closed loop: `tactile-sim eval` starts the simulator (lockstep), `tactiled` with the
//! shipped default model (`models/default.safetensors`, trained by `tactile-train` on the
//! simulator's demonstrations) and `tactilectl` as separate processes over real iceoryx2
//! services under a prefix of its own; each trial captures a target at one contact location,
//! puts the finger at another, enables the servo and scores the simulator's ground truth.
//!
//! The same trials with the geometry-aware servo (`--controller geometry`) check the upper bound
//! the learned servo is compared with.
//!
//! Lockstep makes a run a function of the commands only: the simulator advances one tactile
//! period when the daemon's command for the last sample arrives, so a loaded machine slows the
//! test down but does not change what it measures.

use std::process::Command;

use tactile_tests::{binary, workspace_root};

/// `tactile-sim eval --trials 8 --json ARGS`: the report, after checking every trial starts
/// more than 2 mm away; (trials ending closer, trials succeeding).
fn eval(args: &[&str]) -> (serde_json::Value, usize, usize) {
    eval_n(8, args)
}

/// The same with `trials` trials.
fn eval_n(n: usize, args: &[&str]) -> (serde_json::Value, usize, usize) {
    let out = Command::new(binary("tactile-sim").expect("tactile-sim"))
        .args(["eval", "--trials", &n.to_string(), "--json"])
        .args(args)
        .env("TACTILE_LOG", "warn")
        .output()
        .expect("run tactile-sim eval");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "tactile-sim eval failed: {stderr}");
    eprintln!("{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    let trials = report["trials"].as_array().expect("trials");
    assert_eq!(trials.len(), n, "{report}");

    for t in trials {
        let e0 = t["start_error_mm"].as_f64().expect("start error");
        assert!(
            e0 > 2.0,
            "the start is only {e0:.2} mm from the target: {t}"
        );
    }
    let closer = trials
        .iter()
        .filter(|t| {
            let e0 = t["start_error_mm"].as_f64().unwrap_or(0.0);
            t["final_error_mm"].as_f64().is_some_and(|e1| e1 < e0)
        })
        .count();
    let ok = trials
        .iter()
        .filter(|t| t["success"].as_bool() == Some(true))
        .count();
    for s in report["summary"].as_array().expect("summary") {
        println!("{s}");
    }
    (report, closer, ok)
}

#[test]
fn the_servo_brings_the_contact_to_the_target() {
    let model = workspace_root().join("models/default.safetensors");
    assert!(
        model.is_file(),
        "{} is missing: it ships with the repository (models/README.md)",
        model.display()
    );
    let model = model.display().to_string();
    let (report, closer, ok) = eval(&["--model", &model]);
    // The daemon's commands bring the true contact point closer to the target in every trial
    // but at most one, and within 2 mm in most (the shipped model reaches about 95 % over 100
    // trials: README.md).
    assert!(
        closer >= 7,
        "only {closer} of 8 trials ended closer: {report}"
    );
    assert!(
        ok >= 6,
        "only {ok} of 8 trials succeeded: {}",
        report["summary"]
    );
}

/// The evaluation's upper bound, the geometry-aware servo (`tactile-sim oracle`, ground truth),
/// on the same trials: it reaches every target.
#[test]
fn the_geometry_aware_servo_reaches_every_target() {
    let (report, closer, ok) = eval(&["--controller", "geometry"]);
    assert_eq!(report["controller"], "geometry", "{report}");
    assert_eq!(closer, 8, "{report}");
    assert_eq!(ok, 8, "{}", report["summary"]);
}

/// The shipped model's path (the tests run in `tests/`, not at the workspace root).
fn shipped_model() -> String {
    workspace_root()
        .join("models/default.safetensors")
        .display()
        .to_string()
}

/// Trials of `report` that ended still (their contact moved under 0.2 mm in the last 3 s).
fn still(report: &serde_json::Value) -> usize {
    report["trials"]
        .as_array()
        .expect("trials")
        .iter()
        .filter(|t| t["still"].as_bool() == Some(true))
        .count()
}

/// The servo holds still at its target (issue 31): on the same 8 trials the shipped model ends
/// still in all but at most one, where the one-step servo of before (no delay compensation, a
/// dead band without hysteresis: `--servo delay_compensation=false --servo resume_factor=1`)
/// reaches as often but slides back and forth across the target at its speed limit in most
/// (5 of these 8; 81 of 100 trials on this seed).
#[test]
fn the_servo_holds_still_where_the_one_step_servo_hunts() {
    let model = shipped_model();
    let (held, _, ok) = eval(&["--model", &model]);
    let (hunting, _, _) = eval(&[
        "--model",
        &model,
        "--servo",
        "delay_compensation=false",
        "--servo",
        "resume_factor=1",
    ]);
    let reached = |r: &serde_json::Value| r["summary"][2]["reached"].as_u64().unwrap_or(0);
    assert!(still(&held) >= 7, "{}", held["summary"]);
    assert!(ok >= 7, "only {ok} of 8 succeeded: {}", held["summary"]);
    assert!(reached(&hunting) >= 6, "{}", hunting["summary"]);
    assert!(
        still(&hunting) <= 4,
        "the one-step servo ended still in {} of 8: this test no longer shows the hunting ({})",
        still(&hunting),
        hunting["summary"]
    );
}

/// A settled contact pushed away (the finger put back at the trial's start, 3-8 mm from the
/// target, 5 s after enabling, the servo still enabled) is servoed back and settles again.
#[test]
fn a_settled_contact_pushed_away_is_servoed_back_and_settles_again() {
    let model = shipped_model();
    let (report, _, ok) = eval_n(4, &["--model", &model, "--disturb-at", "5"]);
    for t in report["trials"].as_array().expect("trials") {
        let pushed = t["disturbed_error_mm"].as_f64().expect("disturbed");
        assert!(
            pushed > 2.0,
            "the push moved the contact only {pushed:.2} mm: {t}"
        );
        let settled = t["settled_s"].as_f64();
        assert!(
            settled.is_none_or(|s| s > 5.0),
            "settled at {settled:?} s, before the push: {t}"
        );
    }
    assert!(
        ok >= 3,
        "only {ok} of 4 came back and held: {}",
        report["summary"]
    );
}
