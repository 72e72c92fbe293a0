//! The servo's whole per-cycle step (`core::servo::step`: offsets, 1 Hz filter, encoder, inverse
//! dynamics, limits, frame conversion) with the shipped models and each inverse dynamics, on a
//! reading in contact with a target set, so every cycle runs the full path. The budget is a p99
//! under 2 µs (issue 7); criterion reports the mean and median of its samples.
//!
//! `cargo bench -p tactile-core --bench servo_step`

// criterion's macros generate undocumented public items.
#![allow(missing_docs)]

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Matrix3;
use tactile_core::dynamics::Method;
use tactile_core::model::Model;
use tactile_core::servo::{CycleInput, ServoParams, ServoState, step};
use tactile_core::{Latent, Reading};

fn model(name: &str) -> Model {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../models")
        .join(name);
    let bytes = std::fs::read(&path).expect("a shipped model in models/ (models/README.md)");
    Model::from_safetensors(&bytes).expect("a valid shipped model")
}

fn bench(c: &mut Criterion) {
    let nl = model("default.safetensors");
    let ll = model("ll.safetensors");
    let offsets = Reading::from_element(3000.0);
    // Pressed: every electrode 150 counts below its offset, one a little more (a contact off
    // the centre), so the filtered reading is in contact after the filter has settled.
    let mut raw = Reading::from_element(2850.0);
    raw[4] = 2700.0;
    for (name, m, method) in [
        ("NJ", &nl, Method::NeuralJacobian),
        ("NG", &nl, Method::NegativeGradient),
        ("LL", &ll, Method::LocallyLinear),
    ] {
        let params = ServoParams {
            method: Some(method),
            ..ServoParams::default()
        };
        let mut state = ServoState::new(offsets);
        let input = CycleInput {
            raw,
            r_e: Matrix3::identity(),
            target: Some(Latent::new(0.8, 0.2, 0.2)),
            enabled: true,
        };
        // Settle the filter and fill the latent history (a model step is 31 samples).
        for _ in 0..1000 {
            step(m, &params, &mut state, &input);
        }
        let out = step(m, &params, &mut state, &input);
        assert!(
            out.latent_error.is_some(),
            "{name}: not servoing ({:?})",
            out.mode
        );
        c.bench_function(&format!("servo step {name}"), |b| {
            b.iter(|| black_box(step(m, &params, &mut state, black_box(&input))))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
