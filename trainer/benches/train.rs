//! The cost of one training iteration (draw the batches, all five losses, both backward
//! passes, both RMSProp steps) with the paper's batch of 128, for the default NL/NJ model in
//! `f32` and `f64` and for the LL model, with the fused step (the default) and candle's; the paper's 200,000 iterations take 200,000 times the
//! median. The data is a small simulated recording: an iteration's cost does not depend on the
//! recording's size.
//!
//! `cargo bench -p tactile-trainer --bench train`

// criterion's macros generate undocumented public items.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use tactile_config::{Backend, Precision, SimConfig, TrainerConfig};
use tactile_core::dynamics::{DynamicsKind, Method};
use tactile_trainer::pipeline::prepare;
use tactile_trainer::train::Trainer;

// The allocator `tactile-train` runs with (trainer/src/main.rs).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn bench(c: &mut Criterion) {
    // candle reads this when it first runs an operation (see trainer/src/main.rs).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: before any thread of this benchmark starts.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("demos.mcap");
    let bytes = tactile_hil_sim::cli::demos_recording(
        &SimConfig::default(),
        &[0, 3, 8, 15, 20, 24, 29, 33, 40, 46],
        0.2,
    )
    .expect("demonstrations");
    std::fs::write(&path, bytes).expect("write");
    let mut cfg = TrainerConfig::default();
    cfg.geodesic.bin_size = 400;
    cfg.data.split = [0.6, 0.2, 0.2];
    let prep = prepare(&path, &cfg, None).expect("prepare");

    let mut group = c.benchmark_group("training iteration, batch 128");
    for (name, dynamics, method, precision, backend) in [
        (
            "fused NL NJ f32 (default)",
            DynamicsKind::NonLinear,
            Method::NeuralJacobian,
            Precision::F32,
            Backend::Fused,
        ),
        (
            "fused NL NJ f64",
            DynamicsKind::NonLinear,
            Method::NeuralJacobian,
            Precision::F64,
            Backend::Fused,
        ),
        (
            "fused LL f32",
            DynamicsKind::LocallyLinear,
            Method::LocallyLinear,
            Precision::F32,
            Backend::Fused,
        ),
        (
            "candle NL NJ f32",
            DynamicsKind::NonLinear,
            Method::NeuralJacobian,
            Precision::F32,
            Backend::Candle,
        ),
        (
            "candle NL NJ f64",
            DynamicsKind::NonLinear,
            Method::NeuralJacobian,
            Precision::F64,
            Backend::Candle,
        ),
        (
            "candle LL f32",
            DynamicsKind::LocallyLinear,
            Method::LocallyLinear,
            Precision::F32,
            Backend::Candle,
        ),
    ] {
        let mut t = cfg.training.clone();
        t.dynamics = dynamics;
        t.inverse_dynamics = method;
        t.precision = precision;
        t.backend = backend;
        let mut trainer = Trainer::new(&t).expect("trainer");
        group.bench_function(name, |b| {
            b.iter(|| black_box(trainer.step(&prep.data).expect("step")))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
