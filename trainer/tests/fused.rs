//! The fused step (`trainer/src/fused`) against candle's autodiff: from the same parameters
//! (a candle run's checkpoint, resumed by a fused trainer) on the same batch, every loss, every
//! parameter's gradient and every running statistic agree, for each variant the report trains
//! (NL/NJ, LL, no latent structure, no `L_ID`, one chained step) in `f64`, and in `f32` (both
//! backends in `f32`) within single precision. This guards every hand-written gradient.

use std::sync::OnceLock;

use tactile_config::{Backend, Precision, SimConfig, TrainerConfig};
use tactile_core::dynamics::{DynamicsKind, Method};
use tactile_trainer::pipeline::{Prepared, prepare};
use tactile_trainer::train::{Gradients, Losses, Trainer};

const DEMOS: [u32; 10] = [0, 3, 8, 15, 20, 24, 29, 33, 40, 46];

fn prepared() -> &'static (tempfile::TempDir, Prepared, TrainerConfig) {
    static PREP: OnceLock<(tempfile::TempDir, Prepared, TrainerConfig)> = OnceLock::new();
    PREP.get_or_init(|| {
        let bytes = tactile_hil_sim::cli::demos_recording(&SimConfig::default(), &DEMOS, 0.2)
            .expect("demonstrations");
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("demos.mcap");
        std::fs::write(&path, bytes).expect("write");
        let mut cfg = TrainerConfig::default();
        cfg.geodesic.bin_size = 400;
        cfg.data.split = [0.6, 0.2, 0.2];
        cfg.training.batch_size = 64;
        cfg.training.checkpoint_every = 0;
        let prep = prepare(&path, &cfg, None).expect("prepare");
        (dir, prep, cfg)
    })
}

/// Losses, gradients and running statistics of one batch after `warm` candle steps, from
/// the candle backend and from a fused trainer resuming the candle run's checkpoint.
fn both(
    cfg: &tactile_config::TrainingSection,
    warm: u64,
    tag: &str,
    precision: Precision,
) -> [(Losses, Gradients, Gradients); 2] {
    let (dir, prep, _) = prepared();
    let ckpt = dir.path().join(format!("{tag}.ckpt"));
    let mut candle_cfg = cfg.clone();
    candle_cfg.backend = Backend::Candle;
    candle_cfg.precision = precision;
    let mut candle = Trainer::new(&candle_cfg).expect("candle trainer");
    for _ in 0..warm {
        candle.step(&prep.data).expect("step");
    }
    candle
        .save_checkpoint(&ckpt, &prep.fingerprint)
        .expect("checkpoint");
    let mut fused_cfg = candle_cfg.clone();
    fused_cfg.backend = Backend::Fused;
    let mut fused = Trainer::new(&fused_cfg).expect("fused trainer");
    fused
        .load_checkpoint(&ckpt, &prep.fingerprint)
        .expect("the fused trainer resumes the candle checkpoint");
    assert_eq!(fused.iteration(), warm);
    [&mut candle, &mut fused].map(|t| {
        let (losses, grads) = t.gradients(&prep.data).expect("gradients");
        let stats = t
            .networks()
            .expect("networks")
            .buffers()
            .into_iter()
            .map(|(n, v)| {
                let v = v
                    .to_dtype(candle_core::DType::F64)
                    .and_then(|v| v.to_vec1::<f64>())
                    .expect("statistic");
                (n, v)
            })
            .collect();
        (losses, grads, stats)
    })
}

/// `a` and `b` agree within `rel` of the larger of their largest value and `floor` (the
/// biases of layers followed by batch normalisation have no gradient, and both steps give
/// rounding noise there: `floor` is a fraction of the step's largest gradient).
fn close(what: &str, a: &[f64], b: &[f64], (rel, floor): (f64, f64)) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = a.iter().chain(b).fold(floor, |m, v| m.max(v.abs()));
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= rel * scale + 1e-300,
            "{what}[{k}]: candle {x:e}, fused {y:e} (largest {scale:e})"
        );
    }
}

fn check(cfg: &tactile_config::TrainingSection, tag: &str, precision: Precision) {
    let rel = match precision {
        Precision::F64 => (1e-9, 1e-4),
        Precision::F32 => (2e-3, 1e-2),
    };
    let [(cl, cg, cs), (fl, fg, fs)] = both(cfg, 20, tag, precision);
    let losses = |l: &Losses| [l.aer, l.mds, l.cdp, l.lfd, l.id, l.total_ae, l.total_dyn];
    close(&format!("{tag}: losses"), &losses(&cl), &losses(&fl), rel);
    assert!(cl.aer > 0.0 && cl.lfd > 0.0, "{tag}: {cl:?}");
    assert_eq!(cg.len(), fg.len(), "{tag}: the same parameters");
    let mut nonzero = 0;
    // The largest gradient of the whole step: noise on a zero gradient is measured against it.
    let largest = cg
        .iter()
        .flat_map(|(_, g)| g.iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let rel = (rel.0, rel.1 * largest);
    for (name, g) in &cg {
        let f = fg.iter().find(|(n, _)| n == name).map(|(_, f)| f);
        assert!(
            f.is_some(),
            "{tag}: the fused step has no gradient of {name}"
        );
        let f = f.expect("checked");
        close(&format!("{tag}: d/d {name}"), g, f, rel);
        nonzero += usize::from(g.iter().any(|v| *v != 0.0));
    }
    assert!(nonzero * 10 >= cg.len() * 9, "{tag}: gradients mostly zero");
    assert_eq!(cs.len(), fs.len(), "{tag}: the same statistics");
    for ((name, c), (fname, f)) in cs.iter().zip(&fs) {
        assert_eq!(name, fname);
        close(&format!("{tag}: {name}"), c, f, rel);
    }
}

fn variant(
    dynamics: DynamicsKind,
    lat_struct: bool,
    id_loss: bool,
    chain: u32,
) -> tactile_config::TrainingSection {
    let (_, _, cfg) = prepared();
    let mut t = cfg.training.clone();
    t.dynamics = dynamics;
    t.inverse_dynamics = match dynamics {
        DynamicsKind::NonLinear => Method::NeuralJacobian,
        DynamicsKind::LocallyLinear => Method::LocallyLinear,
    };
    t.lat_struct = lat_struct;
    t.id_loss = id_loss;
    t.chain = chain;
    t
}

#[test]
fn the_nl_nj_step_has_candles_gradients() {
    check(
        &variant(DynamicsKind::NonLinear, true, true, 2),
        "nl",
        Precision::F64,
    );
}

#[test]
fn the_ll_step_has_candles_gradients() {
    check(
        &variant(DynamicsKind::LocallyLinear, true, true, 2),
        "ll",
        Precision::F64,
    );
}

#[test]
fn the_variants_without_latent_structure_id_loss_or_chain_have_candles_gradients() {
    check(
        &variant(DynamicsKind::NonLinear, false, true, 2),
        "no-lat",
        Precision::F64,
    );
    check(
        &variant(DynamicsKind::NonLinear, true, false, 2),
        "no-id",
        Precision::F64,
    );
    check(
        &variant(DynamicsKind::NonLinear, true, true, 1),
        "chain-1",
        Precision::F64,
    );
    check(
        &variant(DynamicsKind::LocallyLinear, false, false, 1),
        "ll-bare",
        Precision::F64,
    );
}

#[test]
fn the_f32_step_has_candles_f32_gradients_within_single_precision() {
    check(
        &variant(DynamicsKind::NonLinear, true, true, 2),
        "nl-f32",
        Precision::F32,
    );
    check(
        &variant(DynamicsKind::LocallyLinear, true, true, 2),
        "ll-f32",
        Precision::F32,
    );
}

/// Two fused runs of the same seed give the same parameters bit for bit.
#[test]
fn the_fused_step_is_deterministic() {
    let (_, prep, cfg) = prepared();
    let run = || {
        let mut t = Trainer::new(&cfg.training).expect("trainer");
        for _ in 0..30 {
            t.step(&prep.data).expect("step");
        }
        t.gradients(&prep.data).expect("gradients").1
    };
    assert_eq!(run(), run());
}
