//! `tactile-train report`: train what the paper's comparison needs over several seeds, evaluate
//! each model offline (the paper's measures) and in the closed loop (`tactile-sim eval`, which
//! the paper never gave), and write the figures and the claim-by-claim table with intervals
//! over the seeds ([`crate::report`], `claims.rs`).
//!
//! Variants (all on the same prepared recording; each trained once per seed):
//!
//! | label | dynamics | latent structure | `L_ID` | used for |
//! |---|---|---|---|---|
//! | `NL_LatStruct_ID` | NL (NJ) | yes | yes | the default model; AE, MDS, chains, NJ and NG |
//! | `NL_LatStruct_noID` | NL | yes | no | chains; `NJ_noID` |
//! | `NL_noLatStruct_ID` | NL | no | yes | chains |
//! | `NL_noLatStruct_noID` | NL | no | no | chains |
//! | `LL_LatStruct_ID` | LL | yes | yes | LL inverse dynamics |
//!
//! The trainings run `jobs` at a time (each is one thread); the closed-loop evaluation of a
//! model trained with seed `s` runs `tactile-sim --seed s eval`, so the variants of one seed meet
//! the same targets (paired comparisons).

mod claims;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, bail};
use tactile_config::TrainerConfig;
use tactile_core::dynamics::{DynamicsKind, Method};
use tactile_core::model::Model;

use crate::eval::{ChainDetails, EvalOptions, Evaluation, chain_details, evaluate};
use crate::pipeline::{Prepared, RunOptions, train};
use crate::report::write_report_leaving_out_empty;

/// One trained variant.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Variant {
    pub(crate) label: &'static str,
    dynamics: DynamicsKind,
    lat_struct: bool,
    id_loss: bool,
}

pub(crate) const VARIANTS: [Variant; 5] = [
    Variant {
        label: "NL_LatStruct_ID",
        dynamics: DynamicsKind::NonLinear,
        lat_struct: true,
        id_loss: true,
    },
    Variant {
        label: "NL_LatStruct_noID",
        dynamics: DynamicsKind::NonLinear,
        lat_struct: true,
        id_loss: false,
    },
    Variant {
        label: "NL_noLatStruct_ID",
        dynamics: DynamicsKind::NonLinear,
        lat_struct: false,
        id_loss: true,
    },
    Variant {
        label: "NL_noLatStruct_noID",
        dynamics: DynamicsKind::NonLinear,
        lat_struct: false,
        id_loss: false,
    },
    Variant {
        label: "LL_LatStruct_ID",
        dynamics: DynamicsKind::LocallyLinear,
        lat_struct: true,
        id_loss: true,
    },
];

impl Variant {
    /// `cfg` for this variant and `seed`.
    fn config(&self, cfg: &TrainerConfig, seed: u64) -> TrainerConfig {
        let mut c = cfg.clone();
        c.training.dynamics = self.dynamics;
        c.training.inverse_dynamics = match self.dynamics {
            DynamicsKind::NonLinear => Method::NeuralJacobian,
            DynamicsKind::LocallyLinear => Method::LocallyLinear,
        };
        c.training.lat_struct = self.lat_struct;
        c.training.id_loss = self.id_loss;
        c.training.seed = seed;
        // The paper's protocol: one model per variant and seed (the report itself is the
        // spread over seeds), each run on one thread (the report runs `jobs` of them).
        c.training.candidates = 1;
        c.training.extra_candidates = 0;
        c.training.jobs = 1;
        c
    }
}

/// How the report runs.
#[derive(Debug, Clone)]
pub struct ReportOptions {
    /// Training seeds; every variant is trained once with each.
    pub seeds: Vec<u64>,
    /// Trainings at a time.
    pub jobs: usize,
    /// Reuse models already in `DIR/models` made with the same settings.
    pub reuse: bool,
    /// The closed-loop evaluation, if any.
    pub closed_loop: Option<ClosedLoopOptions>,
}

/// The closed-loop evaluation of each model.
#[derive(Debug, Clone)]
pub struct ClosedLoopOptions {
    /// The `tactile-sim` binary.
    pub sim: PathBuf,
    /// Trials per model (`tactile-sim eval --trials`).
    pub trials: u32,
}

/// One model's closed-loop result.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClosedLoop {
    /// Targets reached.
    pub successes: u32,
    /// Targets set.
    pub trials: u32,
}

impl ClosedLoop {
    /// Successes as a fraction.
    pub fn rate(&self) -> f64 {
        f64::from(self.successes) / f64::from(self.trials.max(1))
    }
}

/// Where a training diverged.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DivergedAt {
    /// The iteration (counted from 1).
    pub iteration: u64,
    /// The loss that was not finite.
    pub loss: String,
}

/// Everything measured of one model (written as `DIR/eval/LABEL.seedS.json`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Measured {
    /// The variant.
    pub variant: String,
    /// The training seed.
    pub seed: u64,
    /// Where training diverged (then there is no model and nothing else was measured).
    pub diverged: Option<DivergedAt>,
    /// The paper's offline measures.
    pub evaluation: Option<Evaluation>,
    /// The chained predictions per latent dimension and against the no-motion baseline.
    pub chains: Option<ChainDetails>,
    /// The closed loop (none when not run).
    pub closed_loop: Option<ClosedLoop>,
    /// Training's ms per iteration (for a reused model, as measured when it was trained, if
    /// that was recorded).
    pub ms_per_iteration: Option<f64>,
    /// The model was reused from an earlier run in the same directory (`--reuse`).
    #[serde(default)]
    pub reused: bool,
}

/// One model of the report.
pub(crate) struct Trained {
    pub(crate) variant: Variant,
    /// None when training diverged.
    pub(crate) model: Option<Model>,
    pub(crate) m: Measured,
}

/// Train every variant with every seed on `prep` (models under `dir/models/`, measures as
/// `dir/eval/LABEL.seedS.json`), then write the report into `dir`. Returns the written files.
pub fn run(
    prep: &Prepared,
    cfg: &TrainerConfig,
    dir: &Path,
    stop: &Arc<AtomicBool>,
    opts: &ReportOptions,
) -> anyhow::Result<Vec<PathBuf>> {
    if opts.seeds.is_empty() {
        bail!("the report needs at least one seed");
    }
    let models_dir = dir.join("models");
    let eval_dir = dir.join("eval");
    for d in [&models_dir, &eval_dir] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let tasks: Vec<(Variant, u64)> = opts
        .seeds
        .iter()
        .flat_map(|&s| VARIANTS.iter().map(move |&v| (v, s)))
        .collect();
    let started = Instant::now();
    let next = AtomicUsize::new(0);
    let done: Mutex<Vec<anyhow::Result<Trained>>> = Mutex::new(Vec::new());
    let jobs = opts.jobs.clamp(1, tasks.len());
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(v, seed)) = tasks.get(k) else {
                        break;
                    };
                    let r = one(prep, cfg, dir, stop, opts, v, seed)
                        .with_context(|| format!("{} with seed {seed}", v.label));
                    let failed = r.is_err();
                    if let Ok(mut d) = done.lock() {
                        d.push(r);
                    }
                    if failed {
                        // The others stop after their current model.
                        next.store(tasks.len(), Ordering::Relaxed);
                    }
                }
            });
        }
    });
    let mut trained = Vec::with_capacity(tasks.len());
    for r in done
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a report worker panicked"))?
    {
        trained.push(r?);
    }
    if trained.len() != tasks.len() {
        bail!(
            "interrupted: {} of {} models made; no report written",
            trained.len(),
            tasks.len()
        );
    }
    let order = |t: &Trained| {
        (
            opts.seeds.iter().position(|&s| s == t.m.seed),
            VARIANTS.iter().position(|v| v.label == t.variant.label),
        )
    };
    trained.sort_by_key(order);
    let report = claims::build(prep, cfg, opts, &trained, started.elapsed().as_secs_f64());
    Ok(write_report_leaving_out_empty(dir, &report)?)
}

/// Train (or reuse), evaluate and drive one model.
fn one(
    prep: &Prepared,
    cfg: &TrainerConfig,
    dir: &Path,
    stop: &Arc<AtomicBool>,
    opts: &ReportOptions,
    v: Variant,
    seed: u64,
) -> anyhow::Result<Trained> {
    let c = v.config(cfg, seed);
    let name = format!("{}.seed{seed}", v.label);
    let models_dir = dir.join("models");
    let out = models_dir.join(format!("{name}.safetensors"));
    let reused_model = opts.reuse.then(|| existing(&out, &c)).flatten();
    let reused = reused_model.is_some();
    let (model, ms) = match reused_model {
        Some(m) => {
            eprintln!("tactile-train report: reusing {}", out.display());
            let before = ms_before(dir, &name, &m);
            (m, before.unwrap_or(f64::NAN))
        }
        None => {
            eprintln!(
                "tactile-train report: training {name} ({} iterations)",
                c.training.iterations
            );
            let run = RunOptions {
                checkpoint: models_dir.join(format!("{name}.ckpt")),
                metrics: Some(models_dir.join(format!("{name}.metrics.jsonl"))),
                ..RunOptions::to(out.clone())
            };
            let started = Instant::now();
            let summary = match train(prep, &c, &run, stop) {
                Ok(s) => s,
                Err(e) => {
                    let Some(&d) = e.downcast_ref::<crate::train::Diverged>() else {
                        return Err(e);
                    };
                    // A result of the comparison, not a failure of the report.
                    eprintln!("tactile-train report: {name}: {d}");
                    let _ = std::fs::remove_file(&run.checkpoint);
                    let ms = 1e3 * started.elapsed().as_secs_f64() / d.iteration.max(1) as f64;
                    return diverged(dir, v, seed, d, ms);
                }
            };
            let Some(s) = summary else {
                bail!("interrupted while training {name}; no report written");
            };
            // The checkpoint is only for resuming this one run.
            let _ = std::fs::remove_file(&run.checkpoint);
            (s.model, 1e3 * s.seconds / s.ran.max(1) as f64)
        }
    };
    let eval_opts = EvalOptions {
        step_samples: model.meta.step_samples as usize,
        seed: cfg.data.seed,
        latent_per_metre: cfg.training.latent_per_metre,
        ..EvalOptions::default()
    };
    let evaluation = evaluate(&model, prep, &eval_opts)?;
    let chains = chain_details(&model, prep, &eval_opts)?;
    let closed_loop = match &opts.closed_loop {
        Some(cl) => Some(closed_loop(cl, &out, seed)?),
        None => None,
    };
    let m = Measured {
        variant: v.label.to_owned(),
        seed,
        diverged: None,
        evaluation: Some(evaluation),
        chains: Some(chains),
        closed_loop,
        ms_per_iteration: ms.is_finite().then_some(ms),
        reused,
    };
    write_measured(dir, &m)?;
    if let Some(cl) = &m.closed_loop {
        eprintln!(
            "tactile-train report: {name}: closed loop {}/{}",
            cl.successes, cl.trials
        );
    }
    Ok(Trained {
        variant: v,
        model: Some(model),
        m,
    })
}

/// A reused model's training time as measured when it was trained, if recorded (its earlier
/// `eval/NAME.json`, for the same model).
fn ms_before(dir: &Path, name: &str, m: &Model) -> Option<f64> {
    let bytes = std::fs::read(dir.join("eval").join(format!("{name}.json"))).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&bytes).ok()?;
    if v["evaluation"]["model_hash"] != m.content_hash_hex().as_str() {
        return None;
    }
    v["ms_per_iteration"].as_f64()
}

/// A model whose training diverged: recorded as such.
fn diverged(
    dir: &Path,
    v: Variant,
    seed: u64,
    d: crate::train::Diverged,
    ms: f64,
) -> anyhow::Result<Trained> {
    let m = Measured {
        variant: v.label.to_owned(),
        seed,
        diverged: Some(DivergedAt {
            iteration: d.iteration,
            loss: d.loss.to_owned(),
        }),
        evaluation: None,
        chains: None,
        closed_loop: None,
        ms_per_iteration: Some(ms),
        reused: false,
    };
    write_measured(dir, &m)?;
    Ok(Trained {
        variant: v,
        model: None,
        m,
    })
}

/// `DIR/eval/LABEL.seedS.json`.
fn write_measured(dir: &Path, m: &Measured) -> anyhow::Result<()> {
    crate::files::write_atomic(
        &dir.join("eval")
            .join(format!("{}.seed{}.json", m.variant, m.seed)),
        serde_json::to_string_pretty(m)?.as_bytes(),
    )
}

/// `tactile-sim --seed SEED eval --trials N --model MODEL --json`: the targets reached.
fn closed_loop(cl: &ClosedLoopOptions, model: &Path, seed: u64) -> anyhow::Result<ClosedLoop> {
    let out = Command::new(&cl.sim)
        .args(["--seed", &seed.to_string(), "eval", "--trials"])
        .arg(cl.trials.to_string())
        .arg("--model")
        .arg(model)
        .arg("--json")
        .output()
        .with_context(|| {
            format!(
                "running {} (build it: cargo build --release -p tactile-hil-sim; or \
                 --no-closed-loop)",
                cl.sim.display()
            )
        })?;
    if !out.status.success() {
        bail!(
            "{} eval failed ({}): {}",
            cl.sim.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).context("reading tactile-sim eval's JSON")?;
    let all = v["summary"]
        .as_array()
        .and_then(|s| s.iter().find(|m| m["motion"] == "all"))
        .context("tactile-sim eval's JSON has no summary of all motions")?;
    let n = |k: &str| {
        all[k]
            .as_u64()
            .and_then(|v| u32::try_from(v).ok())
            .with_context(|| format!("tactile-sim eval's summary has no {k}"))
    };
    Ok(ClosedLoop {
        successes: n("successes")?,
        trials: n("trials")?,
    })
}

/// The model at `path` if it exists, parses and was trained with `c`'s variant settings.
fn existing(path: &Path, c: &TrainerConfig) -> Option<Model> {
    let bytes = std::fs::read(path).ok()?;
    let m = Model::from_safetensors(&bytes).ok()?;
    let want = format!(
        "{} iterations, seed {}, lat_struct {}, id_loss {}",
        c.training.iterations, c.training.seed, c.training.lat_struct, c.training.id_loss
    );
    (m.meta.description.contains(&want) && m.dynamics.kind() == c.training.dynamics).then_some(m)
}
