//! `tactile-train adapt`'s round on a small simulated recording (the one `train.rs` trains
//! on): a candidate is chosen exactly when better than the model in force, a diverged one or
//! one not better by the margin never is, and poor data (a failed electrode, too little contact) pauses the round.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use tactile_config::{SimConfig, TrainerConfig};
use tactile_recording::{Record, Recording, Writer};
use tactile_trainer::adapt::{Incumbent, Settings, fine_tune_round, quality, rehearsal};
use tactile_trainer::pipeline::{RunOptions, prepare, train};

const DEMOS: [u32; 10] = [0, 3, 8, 15, 20, 24, 29, 33, 40, 46];

fn small_config(iterations: u64) -> TrainerConfig {
    let mut cfg = TrainerConfig::default();
    cfg.geodesic.bin_size = 400;
    cfg.data.split = [0.6, 0.2, 0.2];
    cfg.training.iterations = iterations;
    cfg.training.batch_size = 64;
    cfg.training.checkpoint_every = 0;
    cfg.training.candidates = 1;
    cfg.training.extra_candidates = 0;
    cfg
}

/// The test's demonstrations (DEMOS at scale 0.2) written to `dir/demos.mcap`: the file and
/// its bytes.
fn demos(dir: &Path) -> (PathBuf, Vec<u8>) {
    let bytes = tactile_hil_sim::cli::demos_recording(&SimConfig::default(), &DEMOS, 0.2)
        .expect("demonstrations");
    let path = dir.join("demos.mcap");
    std::fs::write(&path, &bytes).expect("write recording");
    (path, bytes)
}

/// A model trained `iterations` on `rec` in `dir`, as the model in force.
fn incumbent(dir: &Path, rec: &Path, iterations: u64) -> Incumbent {
    let cfg = small_config(iterations);
    let prep = prepare(rec, &cfg, None).expect("prepare");
    let stop = Arc::new(AtomicBool::new(false));
    let summary = train(
        &prep,
        &cfg,
        &RunOptions::to(dir.join("incumbent.safetensors")),
        &stop,
    )
    .expect("train")
    .expect("finished");
    Incumbent::load(&dir.join("incumbent.safetensors"), &summary.kept_checkpoint)
        .expect("incumbent")
}

#[test]
fn a_round_publishes_only_a_better_candidate() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (rec, _) = demos(dir.path());
    let cfg = small_config(1);
    let prep = prepare(&rec, &cfg, None).expect("prepare");
    let stop = Arc::new(AtomicBool::new(false));
    // Barely trained, so the round's fine-tune has something to improve.
    let inc = incumbent(dir.path(), &rec, 20);
    let settings = Settings {
        iterations: 1000,
        margin: 0.0,
        ..Settings::default()
    };
    let out = dir.path().join("round-001.safetensors");
    let (report, next) =
        fine_tune_round((&prep, &prep), None, &cfg, &settings, &inc, &out, &stop).expect("round");
    let (i, c) = (
        report.incumbent.expect("incumbent measured"),
        report.candidate.expect("candidate measured"),
    );
    eprintln!(
        "incumbent {:.3}, candidate {:.3}: {}",
        i.score, c.score, report.decision
    );
    // Chosen exactly when better (the rule itself is `decide`'s unit test).
    assert_eq!(next.is_some(), c.score > i.score, "{report:?}");
    if let Some(next) = &next {
        assert_eq!(next.file, out);
        assert!(
            next.checkpoint.is_file(),
            "its checkpoint, for the next round"
        );
    }
    assert!(
        out.is_file(),
        "the candidate's file is written either way, for inspection"
    );
    assert!(report.prediction.is_some() && report.reconstruction.is_some());
    assert!(report.train_seconds > 0.0);

    // The same candidate against a margin no agreement can beat: kept out, and said why.
    let strict = Settings {
        margin: 1.5,
        ..settings.clone()
    };
    let out2 = dir.path().join("round-002.safetensors");
    let (report, next) =
        fine_tune_round((&prep, &prep), None, &cfg, &strict, &inc, &out2, &stop).expect("round");
    assert!(next.is_none(), "{report:?}");
    assert!(
        report.decision.contains("does not beat"),
        "{}",
        report.decision
    );

    // A candidate that diverges is never chosen, and no model file is left.
    let mut broken = prepare(&rec, &cfg, None).expect("prepare");
    for x in &mut broken.data.x {
        x[0] = f64::NAN;
    }
    let out3 = dir.path().join("round-003.safetensors");
    let (report, next) = fine_tune_round(
        (&broken, &broken),
        None,
        &cfg,
        &settings,
        &inc,
        &out3,
        &stop,
    )
    .expect("round");
    assert!(next.is_none(), "{report:?}");
    assert!(report.decision.contains("diverged"), "{}", report.decision);
    assert!(!out3.exists());
}

#[test]
fn poor_data_pauses_the_round() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (rec_path, bytes) = demos(dir.path());
    let cfg = small_config(1);
    let prep = prepare(&rec_path, &cfg, None).expect("prepare");
    let rec = Recording::from_bytes(&bytes).expect("read");
    let settings = Settings::default();
    quality(&rec, &prep, &settings).expect("good data adapts");

    let few = Settings {
        min_tuples: 1_000_000,
        ..Settings::default()
    };
    let why = quality(&rec, &prep, &few).expect_err("too few tuples");
    assert!(why.contains("too little contact"), "{why}");

    let still = Settings {
        min_speed: 10.0,
        ..Settings::default()
    };
    assert!(
        tactile_trainer::adapt::moving_tuples(&prep, settings.min_speed) >= settings.min_moving
    );
    let why = quality(&rec, &prep, &still).expect_err("no motion");
    assert!(why.contains("hardly moved"), "{why}");

    // Electrode 7 stuck at one count the whole recording.
    let stuck_path = dir.path().join("stuck.mcap");
    let mut w = Writer::create(&stuck_path, &rec.header).expect("writer");
    for r in &rec.records {
        let mut r = r.clone();
        if let Record::Tactile(t) = &mut r {
            t.counts[6] = 2000;
        }
        w.write(&r).expect("write");
    }
    w.finish().expect("finish");
    let stuck = Recording::from_bytes(&std::fs::read(&stuck_path).expect("read")).expect("read");
    let prep = prepare(&stuck_path, &cfg, None).expect("prepare");
    let why = quality(&stuck, &prep, &settings).expect_err("a failed electrode");
    assert!(why.contains("E7") && why.contains("Stuck"), "{why}");
}

#[test]
fn a_fine_tune_keeps_the_normalisation_it_is_given_and_its_model_carries_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (rec, _) = demos(dir.path());
    let cfg = small_config(1);
    let mut prep = prepare(&rec, &cfg, None).expect("prepare");
    assert_ne!(prep.data.norm.mean, tactile_core::Reading::zeros());
    let norm = tactile_core::network::InputNormalization {
        mean: tactile_core::Reading::from_element(-20.0),
        scale: tactile_core::Reading::from_element(8.0),
    };
    prep.data.renormalize(&prep.dataset, norm.clone());
    for (x, s) in prep.data.x.iter().zip(&prep.dataset.samples) {
        for (a, b) in x.iter().zip(&s.reading) {
            assert!((a - (b + 20.0) / 8.0).abs() < 1e-12);
        }
    }
    let stop = Arc::new(AtomicBool::new(false));
    let summary = train(
        &prep,
        &cfg,
        &RunOptions::to(dir.path().join("m.safetensors")),
        &stop,
    )
    .expect("train")
    .expect("finished");
    assert_eq!(summary.model.input_norm.mean, norm.mean);
    assert_eq!(summary.model.input_norm.scale, norm.scale);
}

#[test]
fn rehearsal_appends_the_demonstrations_after_the_window_numbered_on_from_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (demos, bytes) = demos(dir.path());
    let window = Recording::from_bytes(&bytes).expect("read");
    let out = dir.path().join("merged.mcap");
    rehearsal(&window, &demos, &out).expect("rehearsal");
    let merged = Recording::from_bytes(&std::fs::read(&out).expect("read")).expect("parse");
    let tactile = |r: &Recording| -> Vec<(u64, u64)> {
        r.records
            .iter()
            .filter_map(|r| match r {
                Record::Tactile(t) => Some((t.seq, t.timestamp_ns)),
                _ => None,
            })
            .collect()
    };
    let (w, m) = (tactile(&window), tactile(&merged));
    assert_eq!(m.len(), 2 * w.len());
    // Numbered on by one, and later in time, without a sample between.
    assert!(
        m.windows(2).all(|p| p[1].0 == p[0].0 + 1),
        "sequence numbers"
    );
    assert!(m.windows(2).all(|p| p[1].1 > p[0].1), "time stamps");
    let gap = m[w.len()].1 - m[w.len() - 1].1;
    assert!(gap >= 1_000_000_000, "a second between them: {gap} ns");
    // The merge prepares as one recording, with the contact of both.
    let cfg = small_config(1);
    let one = prepare(&demos, &cfg, None).expect("prepare");
    let both = prepare(&out, &cfg, None).expect("prepare merged");
    assert!(both.dataset.segments.len() >= 2 * one.dataset.segments.len() - 1);
}
