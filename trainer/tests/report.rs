//! `tactile-train report` over seeds, small (two seeds, a few hundred iterations, no closed
//! loop): every variant trained once per seed, each measured, and the report's claims judged
//! from intervals over the seeds, with the chained prediction per latent dimension against the
//! no-motion baseline.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use tactile_config::{SimConfig, TrainerConfig};
use tactile_trainer::compare::{Measured, ReportOptions, run};
use tactile_trainer::pipeline::prepare;

#[test]
fn the_report_over_two_seeds_judges_every_claim_from_intervals() {
    let bytes = tactile_hil_sim::cli::demos_recording(
        &SimConfig::default(),
        &[0, 3, 8, 15, 20, 24, 29, 33, 40, 46],
        0.2,
    )
    .expect("demonstrations");
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = dir.path().join("demos.mcap");
    std::fs::write(&rec, bytes).expect("write");
    let mut cfg = TrainerConfig::default();
    cfg.geodesic.bin_size = 400;
    cfg.data.split = [0.6, 0.2, 0.2];
    cfg.training.iterations = 300;
    cfg.training.batch_size = 64;
    cfg.training.checkpoint_every = 0;
    let prep = prepare(&rec, &cfg, None).expect("prepare");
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
            assert_eq!(m.chains.per_dim.len(), 3);
            assert!(m.chains.baseline.iter().all(|v| v.is_finite() && *v > 0.0));
            assert!(
                out.join("models")
                    .join(format!("{name}.safetensors"))
                    .is_file()
            );
            assert!(!out.join("models").join(format!("{name}.ckpt")).exists());
        }
    }
}
