//! The servo step (issue 7, item 1): `core`'s whole per-cycle step with the shipped models and
//! each inverse dynamics, every step timed on its own so the histogram has a p99 (criterion's
//! `cargo bench -p tactile-core --bench servo_step` gives the same step's mean and median).
//!
//! The input is the criterion bench's: a reading in contact with a target set, after the filter
//! has settled, so every step runs the whole path. A step is about a microsecond and the clock
//! read is tens of nanoseconds, so the clock's own cost (two reads back to back, measured here
//! the same way) is reported beside it rather than subtracted.

use std::hint::black_box;
use std::path::Path;

use anyhow::Context;
use nalgebra::Matrix3;
use serde::Serialize;
use tactile_core::dynamics::Method;
use tactile_core::model::Model;
use tactile_core::servo::{CycleInput, ServoParams, ServoState, prepare, step, step_prepared};
use tactile_core::{Latent, Reading};
use tactile_ipc::clock::monotonic_ns;

use crate::stats::{self, Percentiles};

/// One inverse dynamics' runs.
#[derive(Debug, Clone, Serialize)]
pub struct StepCase {
    /// NJ, NG or LL; "NJ prepared": NJ's step with its sample-free part computed before the
    /// clock starts, as the loop does while it waits (`servo::prepare`), so only the part after
    /// the sample is timed.
    pub method: String,
    /// The model file.
    pub model: String,
    /// Each run's percentiles.
    pub runs: Vec<Percentiles>,
    /// The per-percentile median over the runs.
    pub median: Percentiles,
}

/// All cases and the clock's cost.
#[derive(Debug, Clone, Serialize)]
pub struct StepResult {
    /// Steps per run.
    pub steps: u64,
    /// NJ, NG, LL.
    pub cases: Vec<StepCase>,
    /// Two clock reads back to back (the timing's own cost), median over the runs.
    pub clock: Percentiles,
}

fn load(path: &Path) -> anyhow::Result<Model> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Model::from_safetensors(&bytes).with_context(|| format!("loading {}", path.display()))
}

/// One run of `steps` timed steps of `m` from a settled state (`ahead`: each with its NJ part
/// prepared before the clock starts).
fn one_run(
    name: &str,
    m: &Model,
    params: &ServoParams,
    input: &CycleInput,
    offsets: Reading,
    steps: u64,
    ahead: bool,
) -> anyhow::Result<Percentiles> {
    let mut state = ServoState::new(offsets);
    for _ in 0..1000 {
        step(m, params, &mut state, input);
    }
    let out = step(m, params, &mut state, input);
    anyhow::ensure!(
        out.latent_error.is_some(),
        "{name}: the bench input is not servoing ({:?})",
        out.mode
    );
    let mut h = stats::histogram();
    for _ in 0..steps {
        let prepared = if ahead {
            let p = prepare(m, params, &state);
            anyhow::ensure!(p.is_some(), "{name}: nothing to prepare");
            p
        } else {
            None
        };
        let t0 = monotonic_ns();
        black_box(step_prepared(
            m,
            params,
            &mut state,
            black_box(input),
            prepared.as_ref(),
        ));
        stats::record(&mut h, monotonic_ns() - t0);
    }
    Ok(Percentiles::of(&h))
}

/// Time `steps` steps per run, `runs` runs, with the models in `models`.
pub fn run(models: &Path, steps: u64, runs: u32) -> anyhow::Result<StepResult> {
    let nl = load(&models.join("default.safetensors"))?;
    let ll = load(&models.join("ll.safetensors"))?;
    let offsets = Reading::from_element(3000.0);
    let mut raw = Reading::from_element(2850.0);
    raw[4] = 2700.0;
    let input = CycleInput {
        raw,
        r_e: Matrix3::identity(),
        target: Some(Latent::new(0.8, 0.2, 0.2)),
        enabled: true,
    };
    let mut cases = Vec::new();
    for (name, file, m, method, ahead) in [
        (
            "NJ",
            "default.safetensors",
            &nl,
            Method::NeuralJacobian,
            false,
        ),
        (
            "NJ prepared",
            "default.safetensors",
            &nl,
            Method::NeuralJacobian,
            true,
        ),
        (
            "NG",
            "default.safetensors",
            &nl,
            Method::NegativeGradient,
            false,
        ),
        ("LL", "ll.safetensors", &ll, Method::LocallyLinear, false),
    ] {
        let params = ServoParams {
            method: Some(method),
            ..ServoParams::default()
        };
        let mut per_run = Vec::new();
        for _ in 0..runs {
            per_run.push(one_run(name, m, &params, &input, offsets, steps, ahead)?);
        }
        cases.push(StepCase {
            method: name.into(),
            model: file.into(),
            median: Percentiles::median_of(&per_run),
            runs: per_run,
        });
    }
    let mut clock = Vec::new();
    for _ in 0..runs {
        let mut h = stats::histogram();
        for _ in 0..steps {
            let t0 = monotonic_ns();
            stats::record(&mut h, black_box(monotonic_ns()) - t0);
        }
        clock.push(Percentiles::of(&h));
    }
    Ok(StepResult {
        steps,
        cases,
        clock: Percentiles::median_of(&clock),
    })
}
