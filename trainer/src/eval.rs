//! The paper's evaluation (section IV) of one trained model, computed with `core`'s inference
//! (the functions the daemon runs), on a prepared recording.
//!
//! - **AE reconstruction NMSE** per split: the mean squared error of `f_dec(f_enc(s))`
//!   summed over the electrodes, divided by the variance of `s` summed over the electrodes
//!   (contact samples of the split). Pooled rather than averaged per electrode: an electrode
//!   that a split's few segments barely touch has almost no variance there, and its ratio would
//!   swamp the others.
//! - **MDS NMSE**: on random Siamese pairs from the geodesic bins (any split), the squared error
//!   of the latent x-y distance against the approximate geodesic, divided by the geodesics'
//!   variance.
//! - **Chained-prediction NMSE** against chain length `1..=C_test` on the test split at the
//!   servo step: from `z_t = f_enc(s_t)`, predict `c` steps with the demonstrated actions and
//!   compare with `f_enc(s_{t+c})`; NMSE averaged over the latent dimensions.
//! - **Inverse-dynamics cosine distance** on the test split's tuples at the servo step, for each
//!   method the model supports (NL: NJ, NG; LL: LL), rotational (last three action components)
//!   and translational (first three) separately, weighted by the ground truth's norm, in the
//!   paper's three settings: `fwddynpred` (target `f(z_t, a_t)`), `AEpred` (target
//!   `f_enc(s_{t+1})`), and `fwddynpred vs AEpred` (the two actions against each other).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactile_core::dynamics::{Method, Query};
use tactile_core::model::Model;
use tactile_core::{Action, Latent, Reading};

use crate::pipeline::Prepared;
use crate::preprocess::{Split, mean_twist};

/// Evaluation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalOptions {
    /// Siamese pairs for the MDS NMSE (the paper: 10,000).
    pub mds_pairs: usize,
    /// Longest chain (`C_test`, the paper: 3).
    pub chain: usize,
    /// Model step of chains and inverse dynamics (samples; the paper tests at 31).
    pub step_samples: usize,
    /// Seed of the pair sampling.
    pub seed: u64,
    /// Latent x-y units per metre of geodesic (`training.latent_per_metre`).
    pub latent_per_metre: f64,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            mds_pairs: 10_000,
            chain: 3,
            step_samples: 31,
            seed: 0,
            latent_per_metre: 100.0,
        }
    }
}

/// One value per split.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PerSplit {
    /// Training split.
    pub train: f64,
    /// Validation split.
    pub validation: f64,
    /// Test split.
    pub test: f64,
}

/// Cosine distances of one method in one setting.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IdScore {
    /// `NJ`, `NG` or `LL`.
    pub method: String,
    /// `fwddynpred`, `AEpred` or `fwddynpred vs AEpred`.
    pub setting: String,
    /// Weighted cosine distance of the rotational part.
    pub rotational: f64,
    /// Weighted cosine distance of the translational part.
    pub translational: f64,
    /// Tuples used.
    pub tuples: usize,
}

/// Everything [`evaluate`] measures.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Evaluation {
    /// The model's content hash.
    pub model_hash: String,
    /// AE reconstruction NMSE.
    pub ae_nmse: PerSplit,
    /// MDS NMSE.
    pub mds_nmse: f64,
    /// Pairs it was measured on.
    pub mds_pairs: usize,
    /// Chained-prediction NMSE, index 0 = one step.
    pub chain_nmse: Vec<f64>,
    /// Chains per length.
    pub chains: usize,
    /// Inverse dynamics.
    pub inverse_dynamics: Vec<IdScore>,
    /// The servo agreement on the held-out segments ([`crate::validation`]); `None` in
    /// evaluations written before it.
    #[serde(default)]
    pub agreement: Option<crate::validation::Agreement>,
}

/// Evaluate `model` on `prep`.
///
/// # Errors
///
/// When a split has no contact samples, the test split has no chain or tuple at the step, or
/// the bins have no pair: the measure would be undefined.
pub fn evaluate(model: &Model, prep: &Prepared, opts: &EvalOptions) -> anyhow::Result<Evaluation> {
    let ae_nmse = ae_nmse(model, prep)?;
    let (mds_nmse, mds_pairs) = mds_nmse(model, prep, opts)?;
    let (chain_nmse, chains) = chain_nmse(model, prep, opts)?;
    let inverse_dynamics = inverse_dynamics_scores(model, prep, opts)?;
    let agreement = Some(crate::validation::agreement(
        model,
        prep,
        opts.latent_per_metre,
    )?);
    Ok(Evaluation {
        model_hash: model.content_hash_hex(),
        ae_nmse,
        mds_nmse,
        mds_pairs,
        chain_nmse,
        chains,
        inverse_dynamics,
        agreement,
    })
}

/// The encoder's latent state of sample `i`.
fn encoder<'a>(model: &'a Model, prep: &'a Prepared) -> impl Fn(usize) -> Latent + 'a {
    move |i| {
        model.encode(&Reading::from_column_slice(
            &prep.dataset.samples[i].reading,
        ))
    }
}

/// The auto-encoder's reconstruction NMSE on the contact samples of each split.
fn ae_nmse(model: &Model, prep: &Prepared) -> anyhow::Result<PerSplit> {
    let ds = &prep.dataset;
    let ae = |split: Split| -> anyhow::Result<f64> {
        let idx = ds.contact_samples(split);
        if idx.is_empty() {
            anyhow::bail!("the {split:?} split has no contact samples to evaluate on");
        }
        let truth: Vec<Reading> = idx
            .iter()
            .map(|&i| Reading::from_column_slice(&ds.samples[i].reading))
            .collect();
        let pred: Vec<Reading> = truth
            .iter()
            .map(|s| model.decode(&model.encode(s)))
            .collect();
        Ok(pooled_nmse(&truth, &pred))
    };
    let ae_nmse = PerSplit {
        train: ae(Split::Train)?,
        validation: ae(Split::Validation)?,
        test: ae(Split::Test)?,
    };

    Ok(ae_nmse)
}

/// The MDS NMSE over `opts.mds_pairs` random Siamese pairs of the geodesic bins, and the pairs.
fn mds_nmse(model: &Model, prep: &Prepared, opts: &EvalOptions) -> anyhow::Result<(f64, usize)> {
    let encode = encoder(model, prep);
    let bins = &prep.data.bins;
    let sizes: Vec<usize> = bins.iter().map(|b| b.len()).collect();
    let total: usize = sizes.iter().sum();
    if bins.is_empty() || sizes.iter().all(|&n| n < 2) {
        anyhow::bail!("the geodesic bins hold no pair to evaluate MDS on");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut d_err = Vec::with_capacity(opts.mds_pairs);
    let mut g_all = Vec::with_capacity(opts.mds_pairs);
    while g_all.len() < opts.mds_pairs {
        let mut r = rng.random_range(0..total);
        let mut b = 0;
        while r >= sizes[b] {
            r -= sizes[b];
            b += 1;
        }
        let bin = &bins[b];
        if bin.len() < 2 {
            continue;
        }
        let ka = r;
        let kb = rng.random_range(0..bin.len());
        if ka == kb {
            continue;
        }
        let Some(g) = bin.distance(ka, kb) else {
            continue;
        };
        let g = f64::from(g) * opts.latent_per_metre;
        let (za, zb) = (encode(bin.indices[ka]), encode(bin.indices[kb]));
        let d = ((za[0] - zb[0]).powi(2) + (za[1] - zb[1]).powi(2)).sqrt();
        d_err.push((d - g).powi(2));
        g_all.push(g);
    }
    let mds_nmse = mean(&d_err) / variance(&g_all).max(f64::MIN_POSITIVE);

    Ok((mds_nmse, g_all.len()))
}

/// The chained predictions' NMSE on the test split at the servo step, per chain length, and the
/// chains.
fn chain_nmse(
    model: &Model,
    prep: &Prepared,
    opts: &EvalOptions,
) -> anyhow::Result<(Vec<f64>, usize)> {
    let c = chains(model, prep, opts)?;
    let chain_nmse: Vec<f64> = (0..c.truth.len())
        .map(|k| nmse(&c.truth[k], &c.pred[k]))
        .collect();
    Ok((chain_nmse, c.truth[0].len()))
}

/// The chained predictions of [`Evaluation::chain_nmse`] in more detail: per latent dimension,
/// and against the no-motion baseline (the latent state at the chain's start predicted for
/// every length), which tells how much of the error is the dynamics' and how much the data's.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ChainDetails {
    /// NMSE of latent x, y and pressure, index 0 = one step.
    pub per_dim: Vec<[f64; 3]>,
    /// The no-motion baseline's NMSE (mean over the dimensions), per length.
    pub baseline: Vec<f64>,
    /// The no-motion baseline's NMSE per dimension.
    pub baseline_per_dim: Vec<[f64; 3]>,
}

/// See [`ChainDetails`].
///
/// # Errors
///
/// As [`evaluate`], when the test split has no chain.
pub fn chain_details(
    model: &Model,
    prep: &Prepared,
    opts: &EvalOptions,
) -> anyhow::Result<ChainDetails> {
    let c = chains(model, prep, opts)?;
    let mut d = ChainDetails::default();
    for k in 0..c.truth.len() {
        let still = &c.start;
        d.per_dim.push(nmse_per_dim(&c.truth[k], &c.pred[k]));
        d.baseline.push(nmse(&c.truth[k], still));
        d.baseline_per_dim.push(nmse_per_dim(&c.truth[k], still));
    }
    Ok(d)
}

/// The test split's chains: the encoded truth and the prediction at each length, and the
/// encoded start.
struct Chains {
    truth: Vec<Vec<Latent>>,
    pred: Vec<Vec<Latent>>,
    start: Vec<Latent>,
}

fn chains(model: &Model, prep: &Prepared, opts: &EvalOptions) -> anyhow::Result<Chains> {
    let ds = &prep.dataset;
    let encode = encoder(model, prep);
    let k = opts.step_samples;
    let dt = k as f64 / prep.data.sample_rate_hz;
    let c_max = opts.chain.max(1);
    let mut truth: Vec<Vec<Latent>> = vec![Vec::new(); c_max];
    let mut pred: Vec<Vec<Latent>> = vec![Vec::new(); c_max];
    let mut start = Vec::new();
    for seg in ds.runs(Split::Test) {
        let mut t = seg.start;
        while t + c_max * k < seg.end {
            let mut z = encode(t);
            start.push(z);
            for c in 0..c_max {
                let a =
                    Action::from_column_slice(&mean_twist(&ds.samples[t + c * k..t + (c + 1) * k]));
                z = model.dynamics.predict(&z, &a, dt);
                pred[c].push(z);
                truth[c].push(encode(t + (c + 1) * k));
            }
            t += 3;
        }
    }
    if truth[0].is_empty() {
        anyhow::bail!(
            "the test split has no contact segment longer than {} samples: no chain to evaluate",
            c_max * k
        );
    }
    Ok(Chains { truth, pred, start })
}

/// The inverse dynamics' cosine distances in the paper's three settings, for each method of the
/// model's dynamics, on the test split's tuples at the servo step.
fn inverse_dynamics_scores(
    model: &Model,
    prep: &Prepared,
    opts: &EvalOptions,
) -> anyhow::Result<Vec<IdScore>> {
    let ds = &prep.dataset;
    let encode = encoder(model, prep);
    let k = opts.step_samples;
    let dt = k as f64 / prep.data.sample_rate_hz;
    let kind = model.dynamics.kind();
    let methods = Method::ALL.into_iter().filter(|m| m.dynamics() == kind);
    let tuples: Vec<_> = ds
        .tuples_of(Split::Test)
        .into_iter()
        .filter(|t| t.step as usize == k)
        .collect();
    if tuples.is_empty() {
        anyhow::bail!("the test split has no tuple at the step of {k} samples");
    }
    let mut inverse_dynamics = Vec::new();
    for method in methods {
        let mut acc = [CosAcc::default(), CosAcc::default(), CosAcc::default()];
        for t in &tuples {
            let z_t = encode(t.index[1]);
            let a_t = Action::from_column_slice(&t.a_t);
            let q = |target: Latent| Query {
                z_target: target,
                z_t,
                z_prev: encode(t.index[0]),
                a_prev: Action::from_column_slice(&t.a_prev),
                dt,
                beta: model.meta.beta,
                alpha: model.meta.ng_alpha,
                weights: Latent::repeat(1.0),
                action_scale: tactile_core::Action::repeat(1.0),
            };
            let solve = |q: &Query| model.dynamics.action(method, q).ok();
            let fwd = solve(&q(model.dynamics.predict(&z_t, &a_t, dt)));
            let aep = solve(&q(encode(t.index[2])));
            if let Some(f) = &fwd {
                acc[0].add(f, &a_t, &a_t);
            }
            if let Some(a) = &aep {
                acc[1].add(a, &a_t, &a_t);
            }
            if let (Some(f), Some(a)) = (&fwd, &aep) {
                acc[2].add(f, a, &a_t);
            }
        }
        for (setting, a) in ["fwddynpred", "AEpred", "fwddynpred vs AEpred"]
            .iter()
            .zip(&acc)
        {
            inverse_dynamics.push(IdScore {
                method: method.as_str().to_owned(),
                setting: (*setting).to_owned(),
                rotational: a.rot(),
                translational: a.trans(),
                tuples: a.n,
            });
        }
    }

    Ok(inverse_dynamics)
}

/// Weighted cosine distances, rotational and translational.
#[derive(Debug, Default, Clone, Copy)]
struct CosAcc {
    rot: [f64; 2],
    trans: [f64; 2],
    n: usize,
}

impl CosAcc {
    /// Compare `a` with `b`, weighted by the norms of the parts of `truth`.
    fn add(&mut self, a: &Action, b: &Action, truth: &Action) {
        let part = |v: &Action, r: std::ops::Range<usize>| {
            nalgebra::Vector3::new(v[r.start], v[r.start + 1], v[r.start + 2])
        };
        for (acc, r) in [(&mut self.trans, 0..3), (&mut self.rot, 3..6)] {
            let (pa, pb, w) = (
                part(a, r.clone()),
                part(b, r.clone()),
                part(truth, r).norm(),
            );
            let den = pa.norm() * pb.norm();
            if den > 0.0 && w > 0.0 {
                acc[0] += w * (1.0 - pa.dot(&pb) / den);
                acc[1] += w;
            }
        }
        self.n += 1;
    }

    fn rot(&self) -> f64 {
        self.rot[0] / self.rot[1]
    }

    fn trans(&self) -> f64 {
        self.trans[0] / self.trans[1]
    }
}

/// Mean over dimensions of (MSE / variance of the truth), skipping constant dimensions.
/// [`nmse`] of each latent dimension (NaN where the truth does not vary).
fn nmse_per_dim(truth: &[Latent], pred: &[Latent]) -> [f64; 3] {
    std::array::from_fn(|d| {
        let t: Vec<Latent> = truth.iter().map(|v| Latent::new(v[d], 0.0, 0.0)).collect();
        let p: Vec<Latent> = pred.iter().map(|v| Latent::new(v[d], 0.0, 0.0)).collect();
        nmse(&t, &p)
    })
}

fn nmse<const N: usize>(
    truth: &[nalgebra::SVector<f64, N>],
    pred: &[nalgebra::SVector<f64, N>],
) -> f64 {
    let mut sum = 0.0;
    let mut dims = 0;
    for d in 0..N {
        let t: Vec<f64> = truth.iter().map(|v| v[d]).collect();
        let var = variance(&t);
        if var <= 0.0 {
            continue;
        }
        let mse = truth
            .iter()
            .zip(pred)
            .map(|(a, b)| (a[d] - b[d]).powi(2))
            .sum::<f64>()
            / truth.len() as f64;
        sum += mse / var;
        dims += 1;
    }
    if dims == 0 {
        f64::NAN
    } else {
        sum / dims as f64
    }
}

/// MSE summed over dimensions divided by the variance summed over dimensions.
fn pooled_nmse<const N: usize>(
    truth: &[nalgebra::SVector<f64, N>],
    pred: &[nalgebra::SVector<f64, N>],
) -> f64 {
    let (mut err, mut var) = (0.0, 0.0);
    for d in 0..N {
        let t: Vec<f64> = truth.iter().map(|v| v[d]).collect();
        var += variance(&t);
        err += truth
            .iter()
            .zip(pred)
            .map(|(a, b)| (a[d] - b[d]).powi(2))
            .sum::<f64>()
            / truth.len().max(1) as f64;
    }
    if var > 0.0 { err / var } else { f64::NAN }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn variance(v: &[f64]) -> f64 {
    let m = mean(v);
    v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len().max(1) as f64
}

/// A human-readable rendering of `e`.
pub fn to_text(e: &Evaluation) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "model {}", e.model_hash);
    let _ = writeln!(
        s,
        "AE reconstruction NMSE: train {:.4}, validation {:.4}, test {:.4}",
        e.ae_nmse.train, e.ae_nmse.validation, e.ae_nmse.test
    );
    let _ = writeln!(s, "MDS NMSE: {:.4} on {} pairs", e.mds_nmse, e.mds_pairs);
    let chain: Vec<String> = e
        .chain_nmse
        .iter()
        .enumerate()
        .map(|(i, v)| format!("{}: {v:.4}", i + 1))
        .collect();
    let _ = writeln!(
        s,
        "chained prediction NMSE (test, {} chains): {}",
        e.chains,
        chain.join(", ")
    );
    let _ = writeln!(s, "inverse dynamics, weighted cosine distance (test):");
    let _ = writeln!(
        s,
        "  {:<6} {:<22} {:>10} {:>13} {:>7}",
        "method", "setting", "rotational", "translational", "tuples"
    );
    for r in &e.inverse_dynamics {
        let _ = writeln!(
            s,
            "  {:<6} {:<22} {:>10.4} {:>13.4} {:>7}",
            r.method, r.setting, r.rotational, r.translational, r.tuples
        );
    }
    if let Some(a) = &e.agreement {
        let _ = writeln!(s, "{}", crate::validation::describe(a));
    }
    s
}
