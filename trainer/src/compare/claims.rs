//! The report's content from the models of every seed: each of the paper's quantitative claims
//! with its mean and 95 % interval over the seeds, judged from the interval, the closed-loop
//! success of each variant, and the chained prediction per latent dimension against the
//! no-motion baseline.
//!
//! A claim compares, seed by seed, two figures it says are ordered (`a < b`), or a figure and a
//! threshold. Over `k` seeds the difference `a - b` has a mean and a 95 % interval (Student's t
//! with `k - 1` degrees of freedom, paired by seed): the claim **holds** when every interval it
//! needs lies below zero, **does not hold** when one lies above zero, and is **not resolved**
//! otherwise. With one seed there is no interval; the verdict is then the sign, and says so.
//!
//! # Size
//!
//! Over 800 lines, as one idea: each of the paper's claims with its judgement and the tables that
//! show it, one function each, in the order of the report.

use tactile_core::Reading;

use super::{ReportOptions, Trained, VARIANTS};
use crate::eval::{Evaluation, IdScore};
use crate::pipeline::Prepared;
use crate::report::{
    ChainCurve, ChainCurves, Claim, CosineBar, CosineBars, CosineGroup, LatentMap, LatentPoint,
    Report, Table,
};
use tactile_config::TrainerConfig;

/// Student's t 0.975 quantiles for 1 to 30 degrees of freedom (beyond, the normal's 1.96 is
/// within 2 %). A table: the report needs nothing else of a statistics crate.
const T975: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
    2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
    2.052, 2.048, 2.045, 2.042,
];

/// A mean and its 95 % interval over `n` values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Interval {
    pub(crate) mean: f64,
    pub(crate) lo: f64,
    pub(crate) hi: f64,
    pub(crate) n: usize,
}

/// The interval of the finite values of `v` (`None` when there are none; with one, the value).
pub(crate) fn interval(v: &[f64]) -> Option<Interval> {
    let v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let n = v.len();
    if n == 0 {
        return None;
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return Some(Interval {
            mean,
            lo: mean,
            hi: mean,
            n,
        });
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let t = T975.get(n - 2).copied().unwrap_or(1.96);
    let half = t * (var / n as f64).sqrt();
    Some(Interval {
        mean,
        lo: mean - half,
        hi: mean + half,
        n,
    })
}

impl Interval {
    fn show(&self, digits: usize) -> String {
        if self.n < 2 {
            format!("{:.digits$}", self.mean)
        } else {
            format!(
                "{:.digits$} [{:.digits$}, {:.digits$}]",
                self.mean, self.lo, self.hi
            )
        }
    }
}

fn show(i: Option<Interval>, digits: usize) -> String {
    i.map_or_else(|| "-".to_owned(), |i| i.show(digits))
}

/// The models of one seed, looked up by variant, method and setting.
struct Results<'a>(Vec<&'a Trained>);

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

fn mean_cos(s: &IdScore) -> f64 {
    (s.rotational + s.translational) / 2.0
}

impl Results<'_> {
    /// Variant `label`'s model of this seed, if its training did not diverge.
    fn by(&self, label: &str) -> Option<&Trained> {
        self.0
            .iter()
            .copied()
            .find(|r| r.variant.label == label && r.m.diverged.is_none())
    }

    /// Its offline evaluation.
    fn ev(&self, label: &str) -> Option<&Evaluation> {
        self.by(label)?.m.evaluation.as_ref()
    }

    /// The score of cosine bar `name` in `setting`.
    fn score(&self, name: &str, setting: &str) -> Option<IdScore> {
        let (_, label, method) = COSINE_SOURCES.iter().find(|s| s.0 == name)?;
        self.ev(label)?
            .inverse_dynamics
            .iter()
            .find(|s| s.method == *method && s.setting == setting)
            .cloned()
    }

    /// The mean chained NMSE of variant `label` over the chain lengths.
    fn mean_chain(&self, label: &str) -> Option<f64> {
        let c = &self.ev(label)?.chain_nmse;
        Some(c.iter().sum::<f64>() / c.len().max(1) as f64)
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

/// A claim's two figures of one seed, `(a, b)` with the claim `a < b`.
type Values = Box<dyn Fn(&Results<'_>) -> Option<(f64, f64)>>;

/// One ordered comparison of a claim: `a < b` seed by seed (`b` a threshold when `threshold`).
struct Pair {
    labels: (String, String),
    threshold: Option<f64>,
    values: Values,
}

/// A claim: the comparisons it needs.
struct Spec {
    claim: String,
    paper: String,
    pairs: Vec<Pair>,
    digits: usize,
}

fn less(a: &str, b: &str, values: impl Fn(&Results<'_>) -> Option<(f64, f64)> + 'static) -> Pair {
    Pair {
        labels: (a.to_owned(), b.to_owned()),
        threshold: None,
        values: Box::new(values),
    }
}

fn below(what: &str, limit: f64, value: impl Fn(&Results<'_>) -> Option<f64> + 'static) -> Pair {
    Pair {
        labels: (what.to_owned(), String::new()),
        threshold: Some(limit),
        values: Box::new(move |r| value(r).map(|v| (v, limit))),
    }
}

/// The verdict and our figures of `spec` over the seeds.
fn judge(spec: &Spec, seeds: &[Results<'_>]) -> Claim {
    let mut texts = Vec::new();
    let mut verdicts = Vec::new();
    for p in &spec.pairs {
        let v: Vec<(f64, f64)> = seeds.iter().filter_map(|r| (p.values)(r)).collect();
        let a = interval(&v.iter().map(|x| x.0).collect::<Vec<_>>());
        let b = interval(&v.iter().map(|x| x.1).collect::<Vec<_>>());
        let d = interval(&v.iter().map(|x| x.0 - x.1).collect::<Vec<_>>());
        let verdict = d.map(|d| {
            if d.n < 2 {
                Some(d.mean < 0.0)
            } else if d.hi < 0.0 {
                Some(true)
            } else if d.lo > 0.0 {
                Some(false)
            } else {
                None
            }
        });
        verdicts.push(verdict.flatten());
        let k = spec.digits;
        texts.push(match p.threshold {
            Some(t) => format!("{} {} (limit {t})", p.labels.0, show(a, k)),
            None => format!(
                "{} {} vs {} {}; difference {}",
                p.labels.0,
                show(a, k),
                p.labels.1,
                show(b, k),
                show(d, k)
            ),
        });
        if d.is_none_or(|d| d.n < 2) {
            texts.push("one seed: no interval".into());
        }
    }
    let holds = if verdicts.iter().all(|v| *v == Some(true)) {
        Some(true)
    } else if verdicts.contains(&Some(false)) {
        Some(false)
    } else {
        None
    };
    Claim {
        claim: spec.claim.clone(),
        paper: spec.paper.clone(),
        ours: texts.join("; "),
        holds,
    }
}

/// The paper's quantitative claims.
#[allow(
    clippy::too_many_lines,
    reason = "one block per claim of the paper, in the order of the report's table."
)]
fn specs() -> Vec<Spec> {
    let mut s = vec![
        Spec {
            claim: "AE reconstruction NMSE below 0.25 on every split".into(),
            paper: "all < 0.25".into(),
            pairs: vec![below("worst split", 0.25, |r| {
                let a = r.ev("NL_LatStruct_ID")?.ae_nmse;
                Some(a.train.max(a.validation).max(a.test))
            })],
            digits: 3,
        },
        Spec {
            claim: "MDS NMSE below 0.02 on 10,000 random Siamese pairs".into(),
            paper: "< 0.02".into(),
            pairs: vec![below("MDS NMSE", 0.02, |r| {
                Some(r.ev("NL_LatStruct_ID")?.mds_nmse)
            })],
            digits: 4,
        },
    ];
    for (with, without, what) in [
        ("NL_LatStruct_ID", "NL_noLatStruct_ID", "IDloss"),
        ("NL_LatStruct_noID", "NL_noLatStruct_noID", "noIDloss"),
    ] {
        s.push(Spec {
            claim: format!(
                "LatStruct predicts better than noLatStruct ({what}; mean chained NMSE, lengths 1-3)"
            ),
            paper: "LatStruct lower".into(),
            pairs: vec![less("LatStruct", "noLatStruct", move |r| {
                Some((r.mean_chain(with)?, r.mean_chain(without)?))
            })],
            digits: 4,
        });
    }
    for (with, without, what) in [
        ("NL_LatStruct_ID", "NL_LatStruct_noID", "LatStruct"),
        ("NL_noLatStruct_ID", "NL_noLatStruct_noID", "noLatStruct"),
    ] {
        s.push(Spec {
            claim: format!(
                "Training with L_ID makes forward prediction worse ({what}; mean chained NMSE)"
            ),
            paper: "IDloss higher".into(),
            pairs: vec![less("noIDloss", "IDloss", move |r| {
                Some((r.mean_chain(without)?, r.mean_chain(with)?))
            })],
            digits: 4,
        });
    }
    s.push(Spec {
        claim: "NJ is the best inverse dynamics (mean cosine distance over the three settings, \
                rotational and translational)"
            .into(),
        paper: "NJ best".into(),
        pairs: ["LL", "NG"]
            .into_iter()
            .map(|other| {
                less("NJ", other, move |r| {
                    Some((r.avg_over("NJ", &SETTINGS)?, r.avg_over(other, &SETTINGS)?))
                })
            })
            .collect(),
        digits: 3,
    });
    s.push(Spec {
        claim: "NJ trained with L_ID beats NJ without it (AEpred cosine distance)".into(),
        paper: "NJ_ID lower".into(),
        pairs: vec![less("NJ_ID", "NJ_noID", |r| {
            Some((
                r.avg_over("NJ", &["AEpred"])?,
                r.avg_over("NJ_noID", &["AEpred"])?,
            ))
        })],
        digits: 3,
    });
    for name in ["LL", "NG", "NJ", "NJ_noID"] {
        s.push(Spec {
            claim: format!("fwddynpred is an easier target than AEpred ({name})"),
            paper: "fwddynpred lower".into(),
            pairs: vec![less("fwddynpred", "AEpred", move |r| {
                Some((
                    r.avg_over(name, &["fwddynpred"])?,
                    r.avg_over(name, &["AEpred"])?,
                ))
            })],
            digits: 3,
        });
    }
    s
}

/// The models grouped by seed, in the order of `opts.seeds`.
fn by_seed<'a>(opts: &ReportOptions, trained: &'a [Trained]) -> Vec<Results<'a>> {
    opts.seeds
        .iter()
        .map(|&s| Results(trained.iter().filter(|t| t.m.seed == s).collect()))
        .collect()
}

/// The whole report.
pub(super) fn build(
    prep: &Prepared,
    cfg: &TrainerConfig,
    opts: &ReportOptions,
    trained: &[Trained],
    seconds: f64,
) -> Report {
    let seeds = by_seed(opts, trained);
    let claims: Vec<Claim> = specs().iter().map(|s| judge(s, &seeds)).collect();
    let main_first = seeds.first().and_then(|r| r.by("NL_LatStruct_ID"));
    let intro = intro(prep, cfg, opts, trained, &seeds, seconds);
    Report {
        title: "Learning latent space dynamics for tactile servoing: our reproduction over seeds"
            .into(),
        intro,
        latent: LatentMap {
            points: main_first
                .and_then(|m| m.model.as_ref())
                .map_or_else(Vec::new, |m| latent_points(prep, m)),
        },
        chains: ChainCurves {
            curves: chain_curves(&seeds),
        },
        cosine: CosineBars {
            groups: cosine_groups(&seeds),
        },
        claims,
        tables: vec![
            variant_table(&seeds),
            closed_loop_table(opts, &seeds),
            agreement_table(opts, &seeds),
            chain_dims_table(&seeds),
        ],
    }
}

/// The paragraphs under the title.
fn intro(
    prep: &Prepared,
    cfg: &TrainerConfig,
    opts: &ReportOptions,
    trained: &[Trained],
    seeds: &[Results<'_>],
    seconds: f64,
) -> Vec<String> {
    let seed_list = opts
        .seeds
        .iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(", ");
    let mut intro = vec![
        format!(
            "Recording {} ({} samples, {} tuples in the training split); {} variants x {} seeds \
             ({seed_list}) of {} iterations each, {} at a time; {:.1} minutes in all; made by \
             `tactile-train report` {} with the `{}` training step.",
            prep.fingerprint,
            prep.dataset.samples.len(),
            prep.data.train_tuples.len(),
            VARIANTS.len(),
            opts.seeds.len(),
            cfg.training.iterations,
            opts.jobs,
            seconds / 60.0,
            env!("CARGO_PKG_VERSION"),
            match cfg.training.backend {
                tactile_config::Backend::Fused => "fused",
                tactile_config::Backend::Candle => "candle",
            }
        ),
        "Evaluation as in the paper's section IV, on the test split at the servo step (see \
         `tactile-train eval` and trainer/README.md for the definitions). Each figure is the mean \
         over the seeds with its 95 % interval in brackets (Student's t, paired by seed for \
         differences). A claim **holds** when every interval of the differences it needs lies \
         on its side of zero, **does not hold** when one lies on the other side, and is **not \
         resolved** when an interval contains zero."
            .into(),
    ];
    if let Some(cl) = &opts.closed_loop {
        intro.push(format!(
            "Closed loop: `tactile-sim --seed S eval --trials {}` with each model (the servo in \
             lockstep with the simulated BioTac and arm, tactiled's default settings and the \
             model's own inverse dynamics); the models of training seed S meet the same targets.",
            cl.trials
        ));
    }
    let reused = trained.iter().filter(|t| t.m.reused).count();
    if reused > 0 {
        intro.push(format!(
            "{reused} of {} models were reused from an earlier run of the same settings in this \
             directory (`--reuse`; their training times as measured then), so the minutes above \
             are this run's, not their training's.",
            trained.len()
        ));
    }
    let diverged = trained.iter().filter(|t| t.m.diverged.is_some()).count();
    if diverged > 0 {
        intro.push(format!(
            "{diverged} of {} trainings diverged (a loss not finite; which, and where, is in the \
             table \"Every variant over the seeds\"). They are results of the comparison: each \
             variant is trained with the same settings, and a claim is judged on the seeds where \
             every model it compares trained to the end.",
            trained.len()
        ));
    }
    intro.extend(pressure_note(seeds));
    intro.push(
        "The figures are drawn from the first seed's models (latent map) and from the means over \
         the seeds (chains, cosine distances)."
            .into(),
    );
    intro
}

/// Per length, the default variant's chained NMSE per dimension and the no-motion baseline's,
/// each a list over the seeds.
fn chain_dims(seeds: &[Results<'_>]) -> Vec<[[Vec<f64>; 2]; 3]> {
    let len = seeds
        .iter()
        .filter_map(|r| r.by("NL_LatStruct_ID"))
        .filter_map(|t| t.m.chains.as_ref())
        .map(|c| c.per_dim.len())
        .max()
        .unwrap_or(0);
    (0..len)
        .map(|c| {
            std::array::from_fn(|d| {
                let of = |f: &dyn Fn(&Trained) -> Option<f64>| -> Vec<f64> {
                    seeds
                        .iter()
                        .filter_map(|r| r.by("NL_LatStruct_ID").and_then(f))
                        .collect()
                };
                [
                    of(&|t| t.m.chains.as_ref()?.per_dim.get(c).map(|v| v[d])),
                    of(&|t| t.m.chains.as_ref()?.baseline_per_dim.get(c).map(|v| v[d])),
                ]
            })
        })
        .collect()
}

/// What the chained error is made of, and what would make the pressure dynamics learnable.
fn pressure_note(seeds: &[Results<'_>]) -> Option<String> {
    let dims = chain_dims(seeds);
    let one = dims.first()?;
    let m = |v: &[f64]| interval(v).map_or(f64::NAN, |i| i.mean);
    let [x, y, p] = [&one[0], &one[1], &one[2]].map(|v| (m(&v[0]), m(&v[1])));
    Some(format!(
        "**Where the chained-prediction error is.** One step ahead, the default variant's NMSE is \
         {:.3} on latent x, {:.3} on y and {:.3} on pressure, against {:.3}, {:.3} and {:.3} for \
         predicting no motion at all (the table \"Chained prediction per latent dimension\"): \
         the dynamics cut the no-motion error {:.0}-fold on x and {:.0}-fold on y but only \
         {:.1}-fold on pressure, which carries {:.0} % of the error the paper's averaged NMSE \
         shows. In the demonstrations the \
         pressure is held by the demonstrator's force loop, so its changes are small, are driven \
         by the normal component of the twist (a sliver of each action) and reach the filtered \
         signal a second late (the 1 Hz low-pass filter). What would make them learnable: \
         demonstrations that press and release on purpose (normal motion of the size of the \
         tangential one), the normal velocity weighed as much as the others in the action, and \
         a target the model can predict from one step (the unfiltered pressure, or the filter \
         state as an input).",
        x.0,
        y.0,
        p.0,
        x.1,
        y.1,
        p.1,
        x.1 / x.0,
        y.1 / y.0,
        p.1 / p.0,
        100.0 * p.0 / (x.0 + y.0 + p.0)
    ))
}

fn chain_dims_table(seeds: &[Results<'_>]) -> Table {
    let rows = chain_dims(seeds)
        .iter()
        .enumerate()
        .map(|(c, dims)| {
            let mut row = vec![(c + 1).to_string()];
            for d in dims {
                row.push(show(interval(&d[0]), 3));
                row.push(show(interval(&d[1]), 3));
            }
            row
        })
        .collect();
    Table {
        title: "Chained prediction per latent dimension (NL_LatStruct_ID; NMSE) against \
                predicting no motion"
            .into(),
        header: [
            "length",
            "x",
            "x, no motion",
            "y",
            "y, no motion",
            "pressure",
            "pressure, no motion",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect(),
        rows,
    }
}

/// Every variant over the seeds.
fn variant_table(seeds: &[Results<'_>]) -> Table {
    let mut rows = Vec::new();
    for v in VARIANTS {
        let of = |f: &dyn Fn(&Trained) -> Option<f64>| -> Vec<f64> {
            seeds
                .iter()
                .filter_map(|r| r.by(v.label).and_then(f))
                .collect()
        };
        let chains: Vec<String> = (0..3)
            .map(|c| {
                show(
                    interval(&of(&|t| {
                        t.m.evaluation.as_ref()?.chain_nmse.get(c).copied()
                    })),
                    3,
                )
            })
            .collect();
        let ms = of(&|t| t.m.ms_per_iteration);
        let ms = tactile_core::stats::median(ms.into_iter().filter(|x| x.is_finite()));
        rows.push(vec![
            v.label.to_owned(),
            show(
                interval(&of(&|t| Some(t.m.evaluation.as_ref()?.ae_nmse.test))),
                3,
            ),
            show(
                interval(&of(&|t| Some(t.m.evaluation.as_ref()?.mds_nmse))),
                4,
            ),
            chains.join(" / "),
            show(
                interval(&of(&|t| t.m.closed_loop.map(|c| 100.0 * c.rate()))),
                1,
            ),
            show(interval(&of(&|t| own_id_cosine(t))), 3),
            ms.map_or_else(|| "-".to_owned(), |m| format!("{m:.2}")),
            runs(v.label, seeds),
        ]);
    }
    Table {
        title: "Every variant over the seeds (mean [95 % interval])".into(),
        header: [
            "variant",
            "AE NMSE (test)",
            "MDS NMSE",
            "chain NMSE 1 / 2 / 3",
            "closed loop, % of targets",
            "its ID cosine distance, AEpred",
            "ms per iteration (median)",
            "trained",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect(),
        rows,
    }
}

/// The mean cosine distance (rotational and translational) of a model's own inverse dynamics
/// (NJ for NL models, LL for LL) in the AEpred setting: the offline measure of what the servo
/// does.
fn own_id_cosine(t: &Trained) -> Option<f64> {
    let method = match t.variant.label {
        l if l.starts_with("LL") => "LL",
        _ => "NJ",
    };
    t.m.evaluation
        .as_ref()?
        .inverse_dynamics
        .iter()
        .find(|s| s.method == method && s.setting == "AEpred")
        .map(mean_cos)
}

/// How many of a variant's seeds trained to the end, and where the others diverged.
fn runs(label: &str, seeds: &[Results<'_>]) -> String {
    let mine: Vec<&Trained> = seeds
        .iter()
        .filter_map(|r| r.0.iter().copied().find(|t| t.variant.label == label))
        .collect();
    let failed: Vec<String> = mine
        .iter()
        .filter_map(|t| {
            t.m.diverged.as_ref().map(|d| {
                format!(
                    "seed {} diverged at iteration {} ({} not finite)",
                    t.m.seed, d.iteration, d.loss
                )
            })
        })
        .collect();
    let ok = mine.len() - failed.len();
    if failed.is_empty() {
        format!("{ok} of {}", mine.len())
    } else {
        format!("{ok} of {}; {}", mine.len(), failed.join("; "))
    }
}

/// A row per variant and a column per seed, each cell `cell` of that model (`None`: none).
fn per_model(
    opts: &ReportOptions,
    seeds: &[Results<'_>],
    mut cell: impl FnMut(Option<&Trained>) -> String,
) -> (Vec<String>, Vec<Vec<String>>) {
    let mut header = vec!["variant".to_owned()];
    header.extend(opts.seeds.iter().map(|s| format!("seed {s}")));
    let rows = VARIANTS
        .iter()
        .map(|v| {
            let mut row = vec![v.label.to_owned()];
            for r in seeds {
                row.push(cell(
                    r.0.iter().copied().find(|t| t.variant.label == v.label),
                ));
            }
            row
        })
        .collect();
    (header, rows)
}

/// Closed-loop successes of each model.
fn closed_loop_table(opts: &ReportOptions, seeds: &[Results<'_>]) -> Table {
    let (header, rows) = per_model(opts, seeds, |t| {
        match t.map(|t| (&t.m.diverged, t.m.closed_loop)) {
            Some((Some(d), _)) => format!("diverged ({})", d.iteration),
            Some((None, Some(c))) => format!("{}/{}", c.successes, c.trials),
            _ => "-".into(),
        }
    });
    Table {
        title: "Closed loop, targets reached per model".into(),
        header,
        rows,
    }
}

/// Each model's servo agreement on the held-out demonstrations against its closed loop, and
/// their rank correlation over every model with both (the validation figure's test: README.md,
/// "A model you can trust").
fn agreement_table(opts: &ReportOptions, seeds: &[Results<'_>]) -> Table {
    let mut pairs = Vec::new();
    let (header, rows) = per_model(opts, seeds, |t| {
        let a = t
            .and_then(|t| t.m.evaluation.as_ref())
            .and_then(|e| e.agreement);
        let cl = t.and_then(|t| t.m.closed_loop);
        if let (Some(a), Some(cl)) = (a, cl) {
            pairs.push((a.score, cl.rate()));
        }
        match (a, cl) {
            (Some(a), Some(cl)) => format!("{:.3} / {}", a.score, cl.successes),
            (Some(a), None) => format!("{:.3}", a.score),
            _ => "-".into(),
        }
    });
    let (x, y): (Vec<f64>, Vec<f64>) = pairs.into_iter().unzip();
    let rho = crate::validation::spearman(&x, &y);
    Table {
        title: format!(
            "Servo agreement on held-out demonstrations / closed-loop successes per model \
             (Spearman's rank correlation over the {} models with both: {})",
            x.len(),
            rho.map_or_else(|| "-".to_owned(), |r| format!("{r:.2}"))
        ),
        header,
        rows,
    }
}

/// The latent map of `model`: every contact sample (at most 20,000).
fn latent_points(prep: &Prepared, model: &tactile_core::model::Model) -> Vec<LatentPoint> {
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

/// The chained predictions of the four NL ablations, means over the seeds.
fn chain_curves(seeds: &[Results<'_>]) -> Vec<ChainCurve> {
    [
        ("NL_LatStruct_ID", "LatStruct IDloss"),
        ("NL_LatStruct_noID", "LatStruct noIDloss"),
        ("NL_noLatStruct_ID", "noLatStruct IDloss"),
        ("NL_noLatStruct_noID", "noLatStruct noIDloss"),
    ]
    .iter()
    .filter_map(|(l, name)| {
        let curves: Vec<&Vec<f64>> = seeds
            .iter()
            .filter_map(|r| r.ev(l).map(|e| &e.chain_nmse))
            .collect();
        let len = curves.iter().map(|c| c.len()).min()?;
        Some(ChainCurve {
            label: (*name).to_owned(),
            nmse: (0..len)
                .map(|c| {
                    interval(&curves.iter().map(|v| v[c]).collect::<Vec<_>>())
                        .map_or(f64::NAN, |i| i.mean)
                })
                .collect(),
        })
    })
    .collect()
}

/// The cosine bars, one group per setting, means over the seeds.
fn cosine_groups(seeds: &[Results<'_>]) -> Vec<CosineGroup> {
    SETTINGS
        .iter()
        .map(|setting| CosineGroup {
            setting: (*setting).to_owned(),
            bars: COSINE_SOURCES
                .iter()
                .filter_map(|(name, _, _)| {
                    let s: Vec<IdScore> = seeds
                        .iter()
                        .filter_map(|r| r.score(name, setting))
                        .collect();
                    let mean = |f: fn(&IdScore) -> f64| {
                        interval(&s.iter().map(f).collect::<Vec<_>>()).map(|i| i.mean)
                    };
                    Some(CosineBar {
                        method: (*name).to_owned(),
                        rotational: mean(|s| s.rotational)?,
                        translational: mean(|s| s.translational)?,
                    })
                })
                .collect(),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_are_students_t() {
        let i = interval(&[1.0, 2.0, 3.0, 4.0, 5.0]).expect("interval");
        assert_eq!(i.mean, 3.0);
        // sd = sqrt(2.5), t(4) = 2.776: half-width 2.776 * sqrt(2.5 / 5).
        let half = 2.776 * (2.5f64 / 5.0).sqrt();
        assert!((i.hi - 3.0 - half).abs() < 1e-12 && (3.0 - i.lo - half).abs() < 1e-12);
        assert_eq!(interval(&[f64::NAN]), None);
        let one = interval(&[2.0, f64::NAN]).expect("one");
        assert_eq!((one.lo, one.hi, one.n), (2.0, 2.0, 1));
    }
}
