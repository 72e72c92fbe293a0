//! `tactile-train report` over seeds, small (two seeds, a few hundred iterations, no closed
//! loop): every variant trained once per seed, each measured, and the report's claims judged
//! from intervals over the seeds, with the chained prediction per latent dimension against the
//! no-motion baseline.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use tactile_config::{SimConfig, TrainerConfig};
use tactile_trainer::compare::{Measured, ReportOptions, run};
use tactile_trainer::pipeline::{Prepared, prepare};

/// The small recording, prepared, and the settings of these tests.
fn prepared(dir: &std::path::Path) -> (Prepared, TrainerConfig) {
    let bytes = tactile_hil_sim::cli::demos_recording(
        &SimConfig::default(),
        &[0, 3, 8, 15, 20, 24, 29, 33, 40, 46],
        0.2,
    )
    .expect("demonstrations");
    let rec = dir.join("demos.mcap");
    std::fs::write(&rec, bytes).expect("write");
    let mut cfg = TrainerConfig::default();
    cfg.geodesic.bin_size = 400;
    cfg.data.split = [0.6, 0.2, 0.2];
    cfg.training.iterations = 300;
    cfg.training.batch_size = 64;
    cfg.training.checkpoint_every = 0;
    let prep = prepare(&rec, &cfg, None).expect("prepare");
    (prep, cfg)
}

#[test]
fn the_report_over_two_seeds_judges_every_claim_from_intervals() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (prep, cfg) = prepared(dir.path());
    let out = dir.path().join("report");
    let opts = ReportOptions {
        seeds: vec![3, 4],
        jobs: 2,
        reuse: false,
        closed_loop: None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let files = run(&prep, &cfg, &out, &stop, &opts).expect("report");
    assert_eq!(files.len(), 4, "{files:?}");
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(
        md.contains("5 variants x 2 seeds (3, 4) of 300 iterations"),
        "{md}"
    );
    assert!(md.contains("| claim | paper | ours | verdict |"), "{md}");
    let verdicts = ["| holds |", "| does not hold |", "| not resolved |"]
        .iter()
        .map(|v| md.matches(v).count())
        .sum::<usize>();
    assert_eq!(verdicts, 12, "every claim judged: {md}");
    // Differences with their interval, e.g. "difference 0.0123 [-0.0100, 0.0346]".
    assert!(md.contains("; difference "), "{md}");
    assert!(
        md.contains("Chained prediction per latent dimension"),
        "{md}"
    );
    assert!(md.contains("Where the chained-prediction error is"), "{md}");
    for seed in [3, 4] {
        for variant in [
            "NL_LatStruct_ID",
            "NL_LatStruct_noID",
            "NL_noLatStruct_ID",
            "NL_noLatStruct_noID",
            "LL_LatStruct_ID",
        ] {
            let name = format!("{variant}.seed{seed}");
            let m: Measured = serde_json::from_slice(
                &std::fs::read(out.join("eval").join(format!("{name}.json"))).expect(&name),
            )
            .expect("measures");
            assert_eq!((m.variant.as_str(), m.seed), (variant, seed));
            let chains = m.chains.expect("chain details");
            assert_eq!(chains.per_dim.len(), 3);
            assert!(chains.baseline.iter().all(|v| v.is_finite() && *v > 0.0));
            assert!(m.diverged.is_none() && m.evaluation.is_some());
            assert!(
                out.join("models")
                    .join(format!("{name}.safetensors"))
                    .is_file()
            );
            assert!(!out.join("models").join(format!("{name}.ckpt")).exists());
        }
    }
}

/// Trainings that diverge are results: recorded with where they stopped, the report still
/// written, and the claims they would decide not resolved.
#[test]
fn diverged_trainings_are_recorded_and_the_report_is_still_written() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (prep, mut cfg) = prepared(dir.path());
    cfg.training.learning_rate = 1e9;
    cfg.training.final_learning_rate = 1e9;
    let out = dir.path().join("report");
    let opts = ReportOptions {
        seeds: vec![0],
        jobs: 2,
        reuse: false,
        closed_loop: None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    run(&prep, &cfg, &out, &stop, &opts).expect("a report despite the divergences");
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(md.contains("trainings diverged"), "{md}");
    assert!(md.contains("diverged at iteration"), "{md}");
    // Which variants diverge at this rate is not the point; at least one does.
    let mut diverged = 0;
    for e in std::fs::read_dir(out.join("eval")).expect("eval/") {
        let text = std::fs::read_to_string(e.expect("entry").path()).expect("measures");
        let v: serde_json::Value = serde_json::from_str(&text).expect("JSON");
        if v["diverged"].is_null() {
            continue;
        }
        let m: Measured = serde_json::from_str(&text).expect("measures");
        let d = m.diverged.expect("diverged");
        assert!(
            d.iteration >= 1 && d.iteration <= 300 && d.loss.starts_with("L_"),
            "{d:?}"
        );
        assert!(m.evaluation.is_none() && m.closed_loop.is_none());
        diverged += 1;
    }
    assert!(diverged >= 1);
}
