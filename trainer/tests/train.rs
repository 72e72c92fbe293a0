//! Training on a small simulated recording: losses finite and improving, the model readable by
//! `core`, checkpoints that resume exactly, divergence and bad inputs stopping with a message
//! and no model file, and the NJ action of `L_ID` equal to `core`'s.
//!
//! The recording is made in process as `tactile-sim demos` makes it (ten demonstrations at a
//! fifth of the paper's contact time), once per test binary.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, OnceLock};

use candle_core::{DType, Device, Tensor};
use tactile_config::{SimConfig, TrainerConfig};
use tactile_core::dynamics::Dynamics as CoreDynamics;
use tactile_core::dynamics::{Query, neural_jacobian};
use tactile_core::model::Model;
use tactile_core::{Action, Latent, Reading};
use tactile_trainer::eval::{EvalOptions, evaluate};
use tactile_trainer::nets::Dynamics;
use tactile_trainer::pipeline::{MetricLine, RunOptions, prepare, train};
use tactile_trainer::train::{Trainer, nj_actions};

const DEMOS: [u32; 10] = [0, 3, 8, 15, 20, 24, 29, 33, 40, 46];

fn recording_bytes() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        tactile_hil_sim::cli::demos_recording(&SimConfig::default(), &DEMOS, 0.2)
            .expect("demonstrations")
    })
}

/// The small configuration CI trains: bins of 400 points, a 60/20/20 split.
fn small_config(iterations: u64) -> TrainerConfig {
    let mut cfg = TrainerConfig::default();
    cfg.geodesic.bin_size = 400;
    cfg.data.split = [0.6, 0.2, 0.2];
    cfg.training.iterations = iterations;
    cfg.training.batch_size = 64;
    cfg.training.checkpoint_every = 0;
    // One model per run, as the paper trains (none more when it warns, as these small ones
    // do); the candidates' tests ask for more.
    cfg.training.candidates = 1;
    cfg.training.extra_candidates = 0;
    cfg
}

fn write_recording(dir: &Path) -> PathBuf {
    let path = dir.join("demos.mcap");
    std::fs::write(&path, recording_bytes()).expect("write recording");
    path
}

fn run_options(dir: &Path) -> RunOptions {
    RunOptions {
        out: dir.join("model.safetensors"),
        checkpoint: dir.join("model.ckpt"),
        resume: false,
        init: None,
        metrics: Some(dir.join("metrics.jsonl")),
        log_every: 10,
        progress: false,
        keep_candidates: false,
    }
}

/// The recording written into `dir`, prepared, and trained with `cfg` to its end.
fn train_to_end(
    dir: &Path,
    cfg: &TrainerConfig,
) -> (
    tactile_trainer::pipeline::Prepared,
    RunOptions,
    tactile_trainer::pipeline::RunSummary,
) {
    let prep = prepare(&write_recording(dir), cfg, None).expect("prepare");
    let opts = run_options(dir);
    let summary = train(&prep, cfg, &opts, &Arc::new(AtomicBool::new(false)))
        .expect("train")
        .expect("not interrupted");
    (prep, opts, summary)
}

#[test]
fn a_small_run_improves_finite_losses_and_writes_a_model_core_reads() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut cfg = small_config(400);
    cfg.training.candidates = 2;
    let (prep, opts, summary) = train_to_end(dir.path(), &cfg);
    assert_eq!(summary.iterations, 400);

    // Two candidates of their own seeds; the one with the better servo agreement kept, its
    // agreement in the model's metadata.
    assert_eq!(summary.candidates.len(), 2);
    assert_eq!(summary.candidates[0].seed, cfg.training.seed);
    assert_ne!(summary.candidates[1].seed, summary.candidates[0].seed);
    let scores: Vec<f64> = summary
        .candidates
        .iter()
        .map(|c| c.agreement.expect("measured").score)
        .collect();
    let best = if scores[1] > scores[0] { 1 } else { 0 };
    assert_eq!(summary.kept, best, "{scores:?}");
    let v = summary.model.meta.validation.clone().expect("validation");
    assert_eq!(v.agreement, scores[best]);
    assert!(
        v.source.contains("candidate") && v.source.contains("held-out"),
        "{}",
        v.source
    );
    assert!(dir.path().join("model.ckpt.1").exists());

    let all_lines: Vec<MetricLine> = std::fs::read_to_string(dir.path().join("metrics.jsonl"))
        .expect("metrics")
        .lines()
        .map(|l| serde_json::from_str(l).expect("metric line"))
        .collect();
    assert_eq!(all_lines.len(), 80);
    let lines: Vec<&MetricLine> = all_lines.iter().filter(|l| l.candidate == 0).collect();
    assert_eq!(lines.len(), 40);
    for l in &lines {
        assert!(l.losses.non_finite().is_none(), "{l:?}");
    }
    let (first, last) = (&lines[0].losses, &lines[lines.len() - 1].losses);
    println!("first {first:?}\nlast  {last:?}");
    assert!(
        last.total_ae < 0.5 * first.total_ae,
        "{first:?} -> {last:?}"
    );
    assert!(
        last.total_dyn < 0.5 * first.total_dyn,
        "{first:?} -> {last:?}"
    );
    assert!(last.aer < first.aer && last.mds < first.mds && last.lfd < first.lfd);

    let bytes = std::fs::read(&opts.out).expect("model file");
    let model = Model::from_safetensors(&bytes).expect("core reads the model");
    assert_eq!(model.content_hash_hex(), summary.model_hash);
    assert_eq!(model.meta.validation, Some(v), "the validation round-trips");
    assert!(opts.checkpoint.exists());

    let e = evaluate(
        &model,
        &prep,
        &EvalOptions {
            mds_pairs: 2000,
            ..EvalOptions::default()
        },
    )
    .expect("evaluate");
    println!("{}", tactile_trainer::eval::to_text(&e));
    let all = [
        e.ae_nmse.train,
        e.ae_nmse.validation,
        e.ae_nmse.test,
        e.mds_nmse,
    ]
    .into_iter()
    .chain(e.chain_nmse.iter().copied())
    .chain(
        e.inverse_dynamics
            .iter()
            .flat_map(|s| [s.rotational, s.translational]),
    );
    for v in all {
        assert!(v.is_finite(), "{e:?}");
    }
    assert_eq!(e.chain_nmse.len(), 3);
    assert_eq!(e.inverse_dynamics.len(), 6, "NJ and NG in three settings");
}

/// When even the best candidate scores under the warning level, `extra_candidates` more are
/// trained, from seeds of their own, and the best of all is kept.
#[test]
fn candidates_that_warn_are_followed_by_more_and_the_best_of_all_is_kept() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut cfg = small_config(100);
    cfg.training.extra_candidates = 2;
    let (_, _, summary) = train_to_end(dir.path(), &cfg);
    let scores: Vec<f64> = summary
        .candidates
        .iter()
        .map(|c| c.agreement.map_or(f64::NEG_INFINITY, |a| a.score))
        .collect();
    assert!(
        scores[0] < tactile_trainer::validation::TRUSTED_AGREEMENT,
        "100 iterations were expected to give a model that warns: {scores:?}"
    );
    assert_eq!(summary.candidates.len(), 3, "{scores:?}");
    let seeds: Vec<u64> = summary.candidates.iter().map(|c| c.seed).collect();
    assert_eq!(
        seeds,
        (0..3)
            .map(|c| tactile_trainer::pipeline::candidate_seed(cfg.training.seed, c))
            .collect::<Vec<_>>()
    );
    let best = (0..3)
        .max_by(|a, b| scores[*a].total_cmp(&scores[*b]).then(b.cmp(a)))
        .expect("three");
    assert_eq!(summary.kept, best, "{scores:?}");
    assert!(dir.path().join("model.ckpt.2").exists());
    assert!(
        summary
            .model
            .meta
            .description
            .contains(&format!("candidate {best} of 3 kept")),
        "{}",
        summary.model.meta.description
    );
}

#[test]
fn a_resumed_run_is_the_uninterrupted_run() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = write_recording(dir.path());
    let cfg = small_config(40);
    let prep = prepare(&rec, &cfg, None).expect("prepare");

    let mut straight = Trainer::new(&cfg.training).expect("trainer");
    let mut straight_losses = Vec::new();
    for _ in 0..40 {
        straight_losses.push(straight.step(&prep.data).expect("step"));
    }

    let ckpt = dir.path().join("half.ckpt");
    let mut first = Trainer::new(&cfg.training).expect("trainer");
    for _ in 0..20 {
        first.step(&prep.data).expect("step");
    }
    first
        .save_checkpoint(&ckpt, &prep.fingerprint)
        .expect("save");
    drop(first);
    let mut second = Trainer::new(&cfg.training).expect("trainer");
    second
        .load_checkpoint(&ckpt, &prep.fingerprint)
        .expect("load");
    assert_eq!(second.iteration(), 20);
    let mut resumed_losses = Vec::new();
    for _ in 0..20 {
        resumed_losses.push(second.step(&prep.data).expect("step"));
    }
    assert_eq!(&straight_losses[20..], &resumed_losses[..]);
    let a = straight
        .export(
            &prep.data,
            tactile_trainer::pipeline::model_meta(&cfg, &prep),
        )
        .expect("export");
    let b = second
        .export(
            &prep.data,
            tactile_trainer::pipeline::model_meta(&cfg, &prep),
        )
        .expect("export");
    assert_eq!(a.content_hash(), b.content_hash(), "bit-identical models");

    // Another seed (other settings) or another recording refuses the checkpoint.
    let mut other = cfg.training.clone();
    other.seed = 7;
    let mut t = Trainer::new(&other).expect("trainer");
    let e = t
        .load_checkpoint(&ckpt, &prep.fingerprint)
        .expect_err("other settings");
    assert!(
        format!("{e:#}").contains("other training settings"),
        "{e:#}"
    );
    let mut t = Trainer::new(&cfg.training).expect("trainer");
    let e = t
        .load_checkpoint(&ckpt, "another-recording")
        .expect_err("other data");
    assert!(format!("{e:#}").contains("another recording"), "{e:#}");
    // A damaged checkpoint is an error naming it.
    std::fs::write(&ckpt, b"not a checkpoint").expect("write");
    let e = t
        .load_checkpoint(&ckpt, &prep.fingerprint)
        .expect_err("damaged");
    assert!(format!("{e:#}").contains("half.ckpt"), "{e:#}");
}

#[test]
fn a_diverging_run_stops_with_the_iteration_and_leaves_no_model() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = write_recording(dir.path());
    let cfg = small_config(50);
    let mut prep = prepare(&rec, &cfg, None).expect("prepare");
    for x in &mut prep.data.x {
        x[0] = f64::NAN;
    }
    let opts = run_options(dir.path());
    let stop = Arc::new(AtomicBool::new(false));
    let e = train(&prep, &cfg, &opts, &stop).expect_err("diverges");
    let msg = format!("{e:#}");
    assert!(
        msg.contains("iteration 1") && msg.contains("not finite"),
        "{msg}"
    );
    assert!(msg.contains("no model written"), "{msg}");
    assert!(!opts.out.exists(), "no model file");
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .expect("dir")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("model.safetensors"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn bad_recordings_and_settings_stop_with_what_and_where() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = write_recording(dir.path());
    let cfg = small_config(10);
    let err = |path: &Path, cfg: &TrainerConfig| {
        format!("{:#}", prepare(path, cfg, None).expect_err("refused"))
    };

    let missing = dir.path().join("missing.mcap");
    let m = err(&missing, &cfg);
    assert!(m.contains("missing.mcap"), "{m}");

    let truncated = dir.path().join("truncated.mcap");
    let bytes = recording_bytes();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).expect("write");
    let m = err(&truncated, &cfg);
    assert!(m.contains("truncated.mcap") && m.contains("damaged"), "{m}");

    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"this is not an MCAP file at all").expect("write");
    let m = err(&junk, &cfg);
    assert!(m.contains("junk.mcap"), "{m}");

    let mut empty_split = cfg.clone();
    empty_split.data.split = [1.0, 0.0, 0.0];
    let m = err(&rec, &empty_split);
    assert!(m.contains("split is empty"), "{m}");

    let mut big_bin = cfg.clone();
    big_bin.geodesic.bin_size = 1_000_000;
    let m = err(&rec, &big_bin);
    assert!(m.contains("bin_size"), "{m}");
}

/// `core`'s NJ action equals the one `L_ID` is computed from (eval mode, same networks).
#[test]
fn the_nj_action_of_the_id_loss_is_cores() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = write_recording(dir.path());
    let mut cfg = small_config(30);
    cfg.training.precision = tactile_config::Precision::F64;
    let prep = prepare(&rec, &cfg, None).expect("prepare");
    let mut trainer = Trainer::new(&cfg.training).expect("trainer");
    for _ in 0..30 {
        trainer.step(&prep.data).expect("step");
    }
    let model = trainer
        .export(
            &prep.data,
            tactile_trainer::pipeline::model_meta(&cfg, &prep),
        )
        .expect("export");
    let CoreDynamics::NonLinear(core_nl) = &model.dynamics else {
        panic!("NL model expected");
    };
    let Dynamics::NonLinear(nl) = &trainer.networks().expect("networks").dynamics else {
        panic!("NL networks expected");
    };
    let tuples: Vec<_> = prep.data.train_tuples.iter().take(1000).collect();
    let n = tuples.len();
    let enc = |i: usize| {
        model.encode(&Reading::from_column_slice(
            &prep.dataset.samples[i].reading,
        ))
    };
    let mut zs = [Vec::new(), Vec::new(), Vec::new()];
    let (mut a0, mut dt) = (Vec::new(), Vec::new());
    for t in &tuples {
        for (k, z) in zs.iter_mut().enumerate() {
            z.extend(enc(t.index[k]).iter().copied());
        }
        a0.extend(t.a_prev);
        dt.push(f64::from(t.step) / 100.0);
    }
    let dev = Device::Cpu;
    let tensor =
        |v: &Vec<f64>, w: usize| Tensor::from_vec(v.clone(), (n, w), &dev).expect("tensor");
    let (z0, z1, z2) = (tensor(&zs[0], 3), tensor(&zs[1], 3), tensor(&zs[2], 3));
    let (a0t, dtt) = (tensor(&a0, 6), tensor(&dt, 1));
    let lin = nl.linearize_t(&z0, &a0t, false).expect("linearize");
    let ours = nj_actions(&lin, &z0, &a0t, &z1, &z2, &dtt, cfg.training.beta)
        .expect("nj")
        .to_dtype(DType::F64)
        .expect("dtype")
        .to_vec2::<f64>()
        .expect("vec");
    let mut worst: f64 = 0.0;
    for (k, t) in tuples.iter().enumerate() {
        let q = Query {
            z_target: Latent::from_column_slice(&zs[2][3 * k..3 * k + 3]),
            z_t: Latent::from_column_slice(&zs[1][3 * k..3 * k + 3]),
            z_prev: Latent::from_column_slice(&zs[0][3 * k..3 * k + 3]),
            a_prev: Action::from_column_slice(&t.a_prev),
            dt: dt[k],
            beta: cfg.training.beta,
            alpha: 1.0,
            weights: Latent::repeat(1.0),
            action_scale: tactile_core::Action::repeat(1.0),
        };
        let core = neural_jacobian(core_nl, &q).expect("core NJ");
        for j in 0..6 {
            let scale = core[j].abs().max(1.0);
            worst = worst.max((ours[k][j] - core[j]).abs() / scale);
        }
    }
    println!("largest NJ difference over {n} tuples: {worst:.2e}");
    assert!(worst < 1e-6, "{worst}");
}

/// A model file of the workspace's `models/`.
fn shipped(name: &str) -> Model {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../models")
        .join(name);
    Model::from_safetensors(&std::fs::read(&path).expect("model file")).expect("model")
}

#[test]
fn the_servo_agreement_trusts_the_shipped_model_and_flags_one_without_latent_structure() {
    // In closed loop (docs/EVALUATION.md) the shipped model reaches and holds 100 % of its
    // targets, LL 99 %, the model trained without latent structure 9 %.
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = write_recording(dir.path());
    let cfg = small_config(1);
    let prep = prepare(&rec, &cfg, None).expect("prepare");
    let per_metre = cfg.training.latent_per_metre;
    let agree = |name: &str| {
        let a = tactile_trainer::validation::agreement(&shipped(name), &prep, per_metre)
            .expect("agreement");
        println!("{name}: {}", tactile_trainer::validation::describe(&a));
        a
    };
    for good in ["default.safetensors", "ll.safetensors"] {
        let a = agree(good);
        assert!(a.trusted(), "{good}: {a:?}");
    }
    let bad = agree("no-lat-struct.safetensors");
    assert!(!bad.trusted(), "{bad:?}");
    assert!(tactile_trainer::validation::describe(&bad).contains("WARNING"));
    // Its directions alone would pass: what fails is the latent pressure the servo's pressure
    // hold reads.
    assert!(bad.translational > 0.5 && bad.pressure < 0.5, "{bad:?}");
}

/// A warm start takes a checkpoint's networks whatever data and settings made it (a fine-tune's
/// start): the exported model is the checkpoint's, the optimiser starts afresh at iteration 0,
/// and training on goes on from there.
#[test]
fn a_warm_start_takes_a_checkpoints_networks_with_a_fresh_optimiser() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = write_recording(dir.path());
    let cfg = small_config(30);
    let prep = prepare(&rec, &cfg, None).expect("prepare");
    let meta = || tactile_trainer::pipeline::model_meta(&cfg, &prep);

    let mut first = Trainer::new(&cfg.training).expect("trainer");
    for _ in 0..30 {
        first.step(&prep.data).expect("step");
    }
    let ckpt = dir.path().join("trained.ckpt");
    first
        .save_checkpoint(&ckpt, &prep.fingerprint)
        .expect("save");
    let trained = first.export(&prep.data, meta()).expect("export");

    // Other settings (another seed: other initial weights and batches), as a fine-tune has.
    let mut other = cfg.training.clone();
    other.seed = 11;
    let mut tuned = Trainer::new(&other).expect("trainer");
    let fresh = tuned.export(&prep.data, meta()).expect("export");
    assert_ne!(fresh.content_hash(), trained.content_hash());
    tuned.warm_start(&ckpt).expect("warm start");
    assert_eq!(tuned.iteration(), 0, "a fresh run");
    let started = tuned.export(&prep.data, meta()).expect("export");
    assert_eq!(
        started.content_hash(),
        trained.content_hash(),
        "the checkpoint's networks"
    );
    let losses = tuned.step(&prep.data).expect("step");
    assert_eq!(losses.non_finite(), None);
    // A checkpoint of other networks (LL dynamics) is refused with its path.
    let mut ll = cfg.training.clone();
    ll.dynamics = tactile_core::dynamics::DynamicsKind::LocallyLinear;
    ll.inverse_dynamics = tactile_core::dynamics::Method::LocallyLinear;
    let e = Trainer::new(&ll)
        .expect("trainer")
        .warm_start(&ckpt)
        .expect_err("other networks");
    assert!(format!("{e:#}").contains("trained.ckpt"), "{e:#}");
}

/// `train --init CKPT`: every candidate starts from the checkpoint's networks, so a fine-tune's
/// first iterations are where the trained run ended, not where a fresh one starts; the summary
/// names the kept candidate's checkpoint to fine-tune from.
#[test]
fn a_run_from_init_starts_where_the_trained_networks_are() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = write_recording(dir.path());
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let cfg = small_config(200);
    let prep = prepare(&rec, &cfg, None).expect("prepare");
    let trained = train(&prep, &cfg, &run_options(dir.path()), &stop)
        .expect("train")
        .expect("finished");
    assert_eq!(trained.kept_checkpoint, dir.path().join("model.ckpt"));

    let one = small_config(1);
    let run = |name: &str, init: Option<PathBuf>| {
        let sub = dir.path().join(name);
        std::fs::create_dir_all(&sub).expect("dir");
        let opts = RunOptions {
            init,
            ..run_options(&sub)
        };
        train(&prep, &one, &opts, &stop)
            .expect("train")
            .expect("finished")
            .losses
    };
    let fresh = run("fresh", None);
    let tuned = run("tuned", Some(trained.kept_checkpoint.clone()));
    assert!(
        tuned.total_ae < 0.5 * fresh.total_ae && tuned.total_dyn < fresh.total_dyn,
        "a fine-tune starts trained: {tuned:?} against {fresh:?}"
    );
    // A checkpoint that is not one is refused, named.
    let bad = dir.path().join("not.ckpt");
    std::fs::write(&bad, b"no").expect("write");
    let sub = dir.path().join("bad");
    std::fs::create_dir_all(&sub).expect("dir");
    let opts = RunOptions {
        init: Some(bad),
        ..run_options(&sub)
    };
    let e = train(&prep, &one, &opts, &stop).expect_err("not a checkpoint");
    assert!(format!("{e:#}").contains("not.ckpt"), "{e:#}");
}
