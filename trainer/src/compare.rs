//! `tactile-train report`: train what the paper's comparison needs, evaluate each model, and
//! write the figures and the claim-by-claim table ([`crate::report`]).
//!
//! Variants (all on the same prepared recording, same seed):
//!
//! | label | dynamics | latent structure | `L_ID` | used for |
//! |---|---|---|---|---|
//! | `NL_LatStruct_ID` | NL (NJ) | yes | yes | the default model; AE, MDS, chains, NJ and NG |
//! | `NL_LatStruct_noID` | NL | yes | no | chains; `NJ_noID` |
//! | `NL_noLatStruct_ID` | NL | no | yes | chains |
//! | `NL_noLatStruct_noID` | NL | no | no | chains |
//! | `LL_LatStruct_ID` | LL | yes | yes | LL inverse dynamics |

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use tactile_config::{DynamicsName, MethodName, TrainerConfig};
use tactile_core::Reading;
use tactile_core::model::Model;

use crate::eval::{EvalOptions, Evaluation, IdScore, evaluate};
use crate::pipeline::{Prepared, RunOptions, train};
use crate::report::{
    ChainCurve, ChainCurves, Claim, CosineBar, CosineBars, CosineGroup, LatentMap, LatentPoint,
    Report, Table, write_report,
};

/// One trained variant.
#[derive(Debug, Clone, Copy)]
struct Variant {
    label: &'static str,
    dynamics: DynamicsName,
    lat_struct: bool,
    id_loss: bool,
}

const VARIANTS: [Variant; 5] = [
    Variant {
        label: "NL_LatStruct_ID",
        dynamics: DynamicsName::NL,
        lat_struct: true,
        id_loss: true,
    },
    Variant {
        label: "NL_LatStruct_noID",
        dynamics: DynamicsName::NL,
        lat_struct: true,
        id_loss: false,
    },
    Variant {
        label: "NL_noLatStruct_ID",
        dynamics: DynamicsName::NL,
        lat_struct: false,
        id_loss: true,
    },
    Variant {
        label: "NL_noLatStruct_noID",
        dynamics: DynamicsName::NL,
        lat_struct: false,
        id_loss: false,
    },
    Variant {
        label: "LL_LatStruct_ID",
        dynamics: DynamicsName::LL,
        lat_struct: true,
        id_loss: true,
    },
];

/// Train the five variants on `prep` (models under `dir/models/`, each evaluation as
/// `dir/eval/LABEL.json`), then write the report into `dir`. Returns the written files.
/// A model already in `dir/models/` from the same settings is reused when `reuse` is set.
pub fn run(
    prep: &Prepared,
    cfg: &TrainerConfig,
    dir: &Path,
    stop: &Arc<AtomicBool>,
    reuse: bool,
) -> anyhow::Result<Vec<PathBuf>> {
    let models_dir = dir.join("models");
    let eval_dir = dir.join("eval");
    for d in [&models_dir, &eval_dir] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let mut results: Vec<(Variant, Model, Evaluation, f64)> = Vec::new();
    for v in VARIANTS {
        let mut c = cfg.clone();
        c.training.dynamics = v.dynamics;
        c.training.inverse_dynamics = match v.dynamics {
            DynamicsName::NL => MethodName::NJ,
            DynamicsName::LL => MethodName::LL,
        };
        c.training.lat_struct = v.lat_struct;
        c.training.id_loss = v.id_loss;
        let out = models_dir.join(format!("{}.safetensors", v.label));
        let (model, ms) = match reuse.then(|| existing(&out, &c)).flatten() {
            Some(m) => {
                eprintln!("tactile-train report: reusing {}", out.display());
                (m, f64::NAN)
            }
            None => {
                eprintln!(
                    "tactile-train report: training {} ({} iterations)",
                    v.label, c.training.iterations
                );
                let opts = RunOptions {
                    out: out.clone(),
                    checkpoint: models_dir.join(format!("{}.ckpt", v.label)),
                    resume: false,
                    metrics: Some(models_dir.join(format!("{}.metrics.jsonl", v.label))),
                    log_every: 100,
                    progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
                };
                let Some(s) = train(prep, &c, &opts, stop)? else {
                    anyhow::bail!("interrupted while training {}; no report written", v.label);
                };
                (s.model, 1e3 * s.seconds / s.ran.max(1) as f64)
            }
        };
        let opts = EvalOptions {
            step_samples: model.meta.step_samples as usize,
            seed: cfg.data.seed,
            latent_per_metre: cfg.training.latent_per_metre,
            ..EvalOptions::default()
        };
        let e = evaluate(&model, prep, &opts).with_context(|| format!("evaluating {}", v.label))?;
        crate::files::write_atomic(
            &eval_dir.join(format!("{}.json", v.label)),
            serde_json::to_string_pretty(&e)?.as_bytes(),
        )?;
        results.push((v, model, e, ms));
    }
    let report = build(prep, cfg, &results);
    let files = write_report(dir, &report)?;
    Ok(files)
}

/// The model at `path` if it exists, parses and was trained with `c`'s variant settings.
fn existing(path: &Path, c: &TrainerConfig) -> Option<Model> {
    let bytes = std::fs::read(path).ok()?;
    let m = Model::from_safetensors(&bytes).ok()?;
    let want = format!(
        "{} iterations, seed {}, lat_struct {}, id_loss {}",
        c.training.iterations, c.training.seed, c.training.lat_struct, c.training.id_loss
    );
    (m.meta.description.contains(&want)
        && m.dynamics.kind() == tactile_core::dynamics::DynamicsKind::from(c.training.dynamics))
    .then_some(m)
}

fn find<'a>(e: &'a Evaluation, method: &str, setting: &str) -> Option<&'a IdScore> {
    e.inverse_dynamics
        .iter()
        .find(|s| s.method == method && s.setting == setting)
}

fn mean_cos(s: &IdScore) -> f64 {
    (s.rotational + s.translational) / 2.0
}

/// The trained variants and their evaluations, looked up by label, method and setting.
struct Results<'a>(&'a [(Variant, Model, Evaluation, f64)]);

/// Where each cosine bar comes from: bar name, variant, method. LL from the LL model, NG and NJ
/// from the default, NJ_noID from the variant trained without L_ID.
const COSINE_SOURCES: [(&str, &str, &str); 4] = [
    ("LL", "LL_LatStruct_ID", "LL"),
    ("NG", "NL_LatStruct_ID", "NG"),
    ("NJ", "NL_LatStruct_ID", "NJ"),
    ("NJ_noID", "NL_LatStruct_noID", "NJ"),
];

/// The paper's three settings of the inverse dynamics evaluation.
const SETTINGS: [&str; 3] = ["fwddynpred", "AEpred", "fwddynpred vs AEpred"];

impl Results<'_> {
    fn by(&self, label: &str) -> Option<&(Variant, Model, Evaluation, f64)> {
        self.0.iter().find(|r| r.0.label == label)
    }

    /// The score of cosine bar `name` in `setting`.
    fn score(&self, name: &str, setting: &str) -> Option<IdScore> {
        let (_, label, method) = COSINE_SOURCES.iter().find(|s| s.0 == name)?;
        find(&self.by(label)?.2, method, setting).cloned()
    }

    /// The mean chained NMSE of variant `label` over the chain lengths.
    fn mean_chain(&self, label: &str) -> Option<f64> {
        self.by(label)
            .map(|r| r.2.chain_nmse.iter().sum::<f64>() / r.2.chain_nmse.len().max(1) as f64)
    }

    /// The mean cosine distance (rotational and translational) of bar `name` over `which`
    /// settings, when every one was measured.
    fn avg_over(&self, name: &str, which: &[&str]) -> Option<f64> {
        let v: Vec<f64> = which
            .iter()
            .filter_map(|s| self.score(name, s).map(|s| mean_cos(&s)))
            .collect();
        (v.len() == which.len()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }
}

fn build(
    prep: &Prepared,
    cfg: &TrainerConfig,
    results: &[(Variant, Model, Evaluation, f64)],
) -> Report {
    let r = Results(results);
    let main = r.by("NL_LatStruct_ID");
    Report {
        title: "Learning latent space dynamics for tactile servoing: our reproduction".into(),
        intro: vec![
            format!(
                "Recording {} ({} samples, {} tuples in the training split), {} iterations per \
                 variant, seed {}, made by `tactile-train report` {}.",
                prep.fingerprint,
                prep.dataset.samples.len(),
                prep.data.train_tuples.len(),
                cfg.training.iterations,
                cfg.training.seed,
                env!("CARGO_PKG_VERSION")
            ),
            String::new(),
            "Evaluation as in the paper's section IV, on the test split at the servo step; \
             see `tactile-train eval` and trainer/README.md for the definitions."
                .into(),
        ],
        latent: LatentMap {
            points: main.map_or_else(Vec::new, |m| latent_points(prep, &m.1)),
        },
        chains: ChainCurves {
            curves: chain_curves(&r),
        },
        cosine: CosineBars {
            groups: cosine_groups(&r),
        },
        claims: claims(&r),
        tables: variant_table(results),
    }
}

/// The latent map of `model`: every contact sample (at most 20,000).
fn latent_points(prep: &Prepared, model: &Model) -> Vec<LatentPoint> {
    let contact: Vec<usize> = prep
        .dataset
        .samples
        .iter()
        .enumerate()
        .filter(|(_, s)| s.segment.is_some())
        .map(|(i, _)| i)
        .collect();
    let stride = contact.len().div_ceil(20_000).max(1);
    contact
        .iter()
        .step_by(stride)
        .map(|&i| {
            let r = &prep.dataset.samples[i].reading;
            let z = model.encode(&Reading::from_column_slice(r));
            let electrode = r
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .map(|(k, _)| k as u8)
                .unwrap_or(0);
            LatentPoint {
                x: z[0],
                y: z[1],
                electrode,
            }
        })
        .collect()
}

/// The chained predictions of the four NL ablations.
fn chain_curves(r: &Results<'_>) -> Vec<ChainCurve> {
    [
        ("NL_LatStruct_ID", "LatStruct IDloss"),
        ("NL_LatStruct_noID", "LatStruct noIDloss"),
        ("NL_noLatStruct_ID", "noLatStruct IDloss"),
        ("NL_noLatStruct_noID", "noLatStruct noIDloss"),
    ]
    .iter()
    .filter_map(|(l, name)| {
        r.by(l).map(|v| ChainCurve {
            label: (*name).to_owned(),
            nmse: v.2.chain_nmse.clone(),
        })
    })
    .collect()
}

/// The cosine bars, one group per setting.
fn cosine_groups(r: &Results<'_>) -> Vec<CosineGroup> {
    SETTINGS
        .iter()
        .map(|setting| CosineGroup {
            setting: (*setting).to_owned(),
            bars: COSINE_SOURCES
                .iter()
                .filter_map(|(name, _, _)| {
                    r.score(name, setting).map(|s| CosineBar {
                        method: (*name).to_owned(),
                        rotational: s.rotational,
                        translational: s.translational,
                    })
                })
                .collect(),
        })
        .collect()
}

/// The paper's claims, each with our figure and whether it holds.
#[allow(
    clippy::too_many_lines,
    reason = "one block per claim of the paper, in the order of the report's table."
)]
fn claims(r: &Results<'_>) -> Vec<Claim> {
    let main = r.by("NL_LatStruct_ID");
    let mut claims = Vec::new();
    if let Some((_, _, e, _)) = main {
        let a = e.ae_nmse;
        let worst = a.train.max(a.validation).max(a.test);
        claims.push(Claim {
            claim: "AE reconstruction NMSE below 0.25 on every split".into(),
            paper: "all < 0.25".into(),
            ours: format!(
                "train {:.3}, validation {:.3}, test {:.3}",
                a.train, a.validation, a.test
            ),
            holds: Some(worst < 0.25),
        });
        claims.push(Claim {
            claim: "MDS NMSE below 0.02 on 10,000 random Siamese pairs".into(),
            paper: "< 0.02".into(),
            ours: format!("{:.4} ({} pairs)", e.mds_nmse, e.mds_pairs),
            holds: Some(e.mds_nmse < 0.02),
        });
    }
    for (with, without, what) in [
        ("NL_LatStruct_ID", "NL_noLatStruct_ID", "IDloss"),
        ("NL_LatStruct_noID", "NL_noLatStruct_noID", "noIDloss"),
    ] {
        if let (Some(a), Some(b)) = (r.mean_chain(with), r.mean_chain(without)) {
            claims.push(Claim {
                claim: format!(
                    "LatStruct predicts better than noLatStruct ({what}; mean chained NMSE, \
                     lengths 1-3)"
                ),
                paper: "LatStruct lower".into(),
                ours: format!("{a:.4} vs {b:.4}"),
                holds: Some(a < b),
            });
        }
    }
    for (with, without, what) in [
        ("NL_LatStruct_ID", "NL_LatStruct_noID", "LatStruct"),
        ("NL_noLatStruct_ID", "NL_noLatStruct_noID", "noLatStruct"),
    ] {
        if let (Some(a), Some(b)) = (r.mean_chain(with), r.mean_chain(without)) {
            claims.push(Claim {
                claim: format!(
                    "Training with L_ID makes forward prediction worse ({what}; mean chained NMSE)"
                ),
                paper: "IDloss higher".into(),
                ours: format!("{a:.4} vs {b:.4}"),
                holds: Some(a > b),
            });
        }
    }
    if let (Some(nj), Some(ll), Some(ng)) = (
        r.avg_over("NJ", &SETTINGS),
        r.avg_over("LL", &SETTINGS),
        r.avg_over("NG", &SETTINGS),
    ) {
        claims.push(Claim {
            claim: "NJ is the best inverse dynamics (mean cosine distance over the three \
                    settings, rotational and translational)"
                .into(),
            paper: "NJ best".into(),
            ours: format!("NJ {nj:.3}, LL {ll:.3}, NG {ng:.3}"),
            holds: Some(nj <= ll && nj <= ng),
        });
    }
    if let (Some(id), Some(noid)) = (
        r.avg_over("NJ", &["AEpred"]),
        r.avg_over("NJ_noID", &["AEpred"]),
    ) {
        claims.push(Claim {
            claim: "NJ trained with L_ID beats NJ without it (AEpred cosine distance)".into(),
            paper: "NJ_ID lower".into(),
            ours: format!("{id:.3} vs {noid:.3}"),
            holds: Some(id < noid),
        });
    }
    for name in ["LL", "NG", "NJ", "NJ_noID"] {
        if let (Some(f), Some(a)) = (
            r.avg_over(name, &["fwddynpred"]),
            r.avg_over(name, &["AEpred"]),
        ) {
            claims.push(Claim {
                claim: format!("fwddynpred is an easier target than AEpred ({name})"),
                paper: "fwddynpred lower".into(),
                ours: format!("{f:.3} vs {a:.3}"),
                holds: Some(f < a),
            });
        }
    }

    claims
}

/// Every trained variant's numbers.
fn variant_table(results: &[(Variant, Model, Evaluation, f64)]) -> Vec<Table> {
    let mut rows = Vec::new();
    for (v, m, e, ms) in results {
        rows.push(vec![
            v.label.to_owned(),
            format!("{:.3}", e.ae_nmse.test),
            format!("{:.4}", e.mds_nmse),
            e.chain_nmse
                .iter()
                .map(|c| format!("{c:.3}"))
                .collect::<Vec<_>>()
                .join(" / "),
            if ms.is_finite() {
                format!("{ms:.2}")
            } else {
                "reused".into()
            },
            m.content_hash_hex()[..12].to_owned(),
        ]);
    }
    vec![Table {
        title: "Every trained variant".into(),
        header: [
            "variant",
            "AE NMSE (test)",
            "MDS NMSE",
            "chain NMSE 1 / 2 / 3",
            "ms per iteration",
            "model",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect(),
        rows,
    }]
}
