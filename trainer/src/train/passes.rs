//! One iteration's batches and forward passes: the losses of the auto-encoder (`L_AER`,
//! `L_MDS`, `L_CDP`) and of the dynamics (`L_LFD`, `L_ID`), with candle's gradients.

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactile_config::TrainingSection;
use tactile_core::{ACTION_DIM, N_ELECTRODES};

use super::{Trainer, TrainingData, least_effort_actions, nj_actions};
use crate::fused::{BatchView, NORM_EPS};
use crate::nets::{Decoder, Dynamics};
use crate::preprocess::Tuple;

/// The losses of one iteration (unweighted) and the two weighted totals.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Losses {
    /// `L_AER`.
    pub aer: f64,
    /// `L_MDS` (0 without latent structure).
    pub mds: f64,
    /// `L_CDP` (0 without latent structure).
    pub cdp: f64,
    /// `L_LFD`.
    pub lfd: f64,
    /// `L_ID` (0 without the ID loss).
    pub id: f64,
    /// `L_totalAE`.
    pub total_ae: f64,
    /// `L_totalDyn`.
    pub total_dyn: f64,
}

impl Losses {
    /// The first loss that is not finite, by name.
    pub fn non_finite(&self) -> Option<&'static str> {
        [
            ("L_AER", self.aer),
            ("L_MDS", self.mds),
            ("L_CDP", self.cdp),
            ("L_LFD", self.lfd),
            ("L_ID", self.id),
        ]
        .into_iter()
        .find(|(_, v)| !v.is_finite())
        .map(|(n, _)| n)
    }

    /// `self * (1 - k) + other * k`, for running averages.
    pub fn blend(&self, other: &Self, k: f64) -> Self {
        let m = |a: f64, b: f64| a * (1.0 - k) + b * k;
        Self {
            aer: m(self.aer, other.aer),
            mds: m(self.mds, other.mds),
            cdp: m(self.cdp, other.cdp),
            lfd: m(self.lfd, other.lfd),
            id: m(self.id, other.id),
            total_ae: m(self.total_ae, other.total_ae),
            total_dyn: m(self.total_dyn, other.total_dyn),
        }
    }
}

/// Host buffers of one iteration's batches, row-major (what a peer implementation of the step
/// is given: `tactile-bench peers`).
#[derive(Debug, Clone)]
pub struct Batch {
    /// Encoder inputs of `L_totalAE` (normalised readings, 19 per row): AE rows, then (latent
    /// structure) MDS a rows and MDS b rows.
    pub x: Vec<f64>,
    /// Tuple rows t-1, t, t+1.
    pub x_tuples: Vec<f64>,
    /// The AE rows again (the reconstruction targets).
    pub x_ae: Vec<f64>,
    /// `L_CDP`'s targets.
    pub p: Vec<f64>,
    /// `L_MDS`'s latent distances.
    pub g: Vec<f64>,
    /// `a_{t-1}`, 6 per tuple.
    pub a_prev: Vec<f64>,
    /// `a_t`.
    pub a_t: Vec<f64>,
    /// `a_t / ||a_t||` (0 for tuples left out of `L_ID`).
    pub a_t_unit: Vec<f64>,
    /// `L_ID`'s weight of each tuple (summing to 1).
    pub id_weight: Vec<f64>,
    /// Each tuple's step (s).
    pub dt: Vec<f64>,
}

/// What `L_totalAE` needs beyond the networks: the encoder's training-mode output for the AE
/// rows, then the MDS a and b rows, and their host targets.
pub(super) struct AeInputs {
    pub(super) z: Tensor,
    pub(super) x_ae: Vec<f64>,
    pub(super) p: Vec<f64>,
    pub(super) g: Vec<f64>,
}

/// What `L_totalDyn` needs: the tuples' detached latent states (rows t-1, t, t+1) and the
/// actions, targets and steps.
pub(super) struct DynInputs {
    pub(super) zt: Tensor,
    pub(super) a_prev: Vec<f64>,
    pub(super) a_t: Vec<f64>,
    pub(super) a_t_unit: Vec<f64>,
    pub(super) id_weight: Vec<f64>,
    pub(super) dt: Vec<f64>,
}

/// `L_totalAE`'s values and gradients.
pub(super) struct AePass {
    pub(super) aer: f64,
    pub(super) mds: f64,
    pub(super) cdp: f64,
    pub(super) total: f64,
    pub(super) grads: GradStore,
}

/// `L_totalDyn`'s values and gradients.
pub(super) struct DynPass {
    pub(super) lfd: f64,
    pub(super) id: f64,
    pub(super) total: f64,
    pub(super) grads: GradStore,
}

pub(super) fn scalar(t: &Tensor) -> candle_core::Result<f64> {
    t.to_dtype(DType::F64)?.to_scalar::<f64>()
}

/// Where a step's tensors live: the device and the training precision.
#[derive(Clone, Copy)]
pub(super) struct Host<'a> {
    pub(super) dev: &'a Device,
    pub(super) dtype: DType,
}

impl Host<'_> {
    /// A host buffer as a `shape` tensor.
    pub(super) fn tensor(self, v: Vec<f64>, shape: (usize, usize)) -> candle_core::Result<Tensor> {
        Tensor::from_vec(v, shape, self.dev)?.to_dtype(self.dtype)
    }
}

/// `L_totalAE = w_AER L_AER + w_MDS L_MDS + w_CDP L_CDP`, its values and gradients.
pub(super) fn ae_pass(
    cfg: &TrainingSection,
    decoder: &Decoder,
    inp: AeInputs,
    n: usize,
    host: Host<'_>,
) -> candle_core::Result<AePass> {
    let w = &cfg.weights;
    let z = inp.z;
    let z_ae = z.narrow(0, 0, n)?;
    let x_ae = host.tensor(inp.x_ae, (n, N_ELECTRODES))?;
    let recon = decoder.forward_t(&z_ae, true)?;
    let l_aer = (recon - x_ae)?.sqr()?.sum(1)?.mean(0)?;
    let mut total = l_aer.affine(w.aer, 0.0)?;
    let mut l_mds_v = 0.0;
    let mut l_cdp_v = 0.0;
    if cfg.lat_struct {
        let p = host.tensor(inp.p, (n, 1))?;
        let l_cdp = (z_ae.narrow(1, 2, 1)? - p)?.sqr()?.mean_all()?;
        let za = z.narrow(0, n, n)?.narrow(1, 0, 2)?;
        let zb = z.narrow(0, 2 * n, n)?.narrow(1, 0, 2)?;
        let g = host.tensor(inp.g, (n, 1))?;
        let d = (za - zb)?
            .sqr()?
            .sum_keepdim(1)?
            .affine(1.0, NORM_EPS)?
            .sqrt()?;
        let l_mds = (d - g)?.sqr()?.mean_all()?;
        l_mds_v = scalar(&l_mds)?;
        l_cdp_v = scalar(&l_cdp)?;
        total = ((total + l_mds.affine(w.mds, 0.0)?)? + l_cdp.affine(w.cdp, 0.0)?)?;
    }
    Ok(AePass {
        aer: scalar(&l_aer)?,
        mds: l_mds_v,
        cdp: l_cdp_v,
        total: scalar(&total)?,
        grads: total.backward()?,
    })
}

/// `L_totalDyn = w_LFD L_LFD + w_ID L_ID` on the detached latent states, its values and
/// gradients.
pub(super) fn dyn_pass(
    cfg: &TrainingSection,
    dynamics: &Dynamics,
    inp: DynInputs,
    n: usize,
    host: Host<'_>,
) -> candle_core::Result<DynPass> {
    let w = &cfg.weights;
    let zt = inp.zt;
    let z0 = zt.narrow(0, 0, n)?;
    let z1 = zt.narrow(0, n, n)?;
    let z2 = zt.narrow(0, 2 * n, n)?;
    let a0 = host.tensor(inp.a_prev, (n, ACTION_DIM))?;
    let a1 = host.tensor(inp.a_t, (n, ACTION_DIM))?;
    let dt = host.tensor(inp.dt, (n, 1))?;
    let (z1_hat, a_id) = match dynamics {
        Dynamics::NonLinear(nl) => {
            let lin = nl.linearize_t(&z0, &a0, true)?;
            let z1_hat = (&z0 + lin.z_dot.broadcast_mul(&dt)?)?;
            let a_id = if cfg.id_loss {
                Some(nj_actions(&lin, &z0, &a0, &z1, &z2, &dt, cfg.beta)?)
            } else {
                None
            };
            (z1_hat, a_id)
        }
        Dynamics::LocallyLinear(ll) => {
            // One pass for z0 (prediction) and z1 (inverse dynamics).
            let both = Tensor::cat(&[&z0, &z1], 0)?;
            let m = ll.matrices_t(&both, true)?;
            let (a0m, a1m) = (m.a.narrow(0, 0, n)?, m.a.narrow(0, n, n)?);
            let (b0m, b1m) = (m.b.narrow(0, 0, n)?, m.b.narrow(0, n, n)?);
            let (c0, c1) = (m.c.narrow(0, 0, n)?, m.c.narrow(0, n, n)?);
            let z_dot = ((a0m.matmul(&z0.unsqueeze(2)?)?.squeeze(2)?
                + b0m.matmul(&a0.unsqueeze(2)?)?.squeeze(2)?)?
                + c0)?;
            let z1_hat = (&z0 + z_dot.broadcast_mul(&dt)?)?;
            let a_id = if cfg.id_loss {
                let r = (&z2 - &z1)?.broadcast_div(&dt)?;
                let r = ((r - a1m.matmul(&z1.unsqueeze(2)?)?.squeeze(2)?)? - c1)?;
                Some(least_effort_actions(&b1m, &r, &dt, cfg.beta)?)
            } else {
                None
            };
            (z1_hat, a_id)
        }
    };
    let mut l_lfd = (&z1_hat - &z1)?.sqr()?.sum(1)?.mean(0)?;
    if cfg.chain >= 2 {
        let z_dot2 = match dynamics {
            Dynamics::NonLinear(nl) => nl.z_dot_t(&z1_hat, &a1, true)?,
            Dynamics::LocallyLinear(ll) => ll.z_dot_t(&z1_hat, &a1, true)?,
        };
        let z2_hat = (&z1_hat + z_dot2.broadcast_mul(&dt)?)?;
        l_lfd = (l_lfd + (z2_hat - &z2)?.sqr()?.sum(1)?.mean(0)?)?;
    }
    let mut total = l_lfd.affine(w.lfd, 0.0)?;
    let mut l_id_v = 0.0;
    if let Some(a_id) = a_id {
        let norm = a_id.sqr()?.sum_keepdim(1)?.affine(1.0, NORM_EPS)?.sqrt()?;
        let unit = a_id.broadcast_div(&norm)?;
        let target = host.tensor(inp.a_t_unit, (n, ACTION_DIM))?;
        let weight = host.tensor(inp.id_weight, (n, 1))?;
        let l_id = ((unit - target)?.sqr()?.sum_keepdim(1)? * weight)?.sum_all()?;
        l_id_v = scalar(&l_id)?;
        total = (total + l_id.affine(w.id, 0.0)?)?;
    }
    Ok(DynPass {
        lfd: scalar(&l_lfd)?,
        id: l_id_v,
        total: scalar(&total)?,
        grads: total.backward()?,
    })
}

/// The latent-structure pairs of a batch: `n` pairs of samples of one geodesic bin (bins drawn
/// by their weight), the first rows appended to `x`, then the second rows, and their target
/// latent distances to `g`.
pub(super) fn draw_pairs(
    rng: &mut ChaCha8Rng,
    data: &TrainingData,
    n: usize,
    x: &mut Vec<f64>,
    g: &mut Vec<f64>,
) {
    let total = data.bin_cumulative.last().copied().unwrap_or(0.0);
    let mut b_rows = Vec::with_capacity(n * N_ELECTRODES);
    for _ in 0..n {
        let r = rng.random_range(0.0..total);
        let b = data.bin_cumulative.partition_point(|&c| c <= r);
        let b = b.min(data.bins.len() - 1);
        let members = &data.bin_train[b];
        let ka = members[rng.random_range(0..members.len())] as usize;
        let mut kb = ka;
        while kb == ka {
            kb = members[rng.random_range(0..members.len())] as usize;
        }
        let bin = &data.bins[b];
        x.extend_from_slice(&data.x[bin.indices[ka]]);
        b_rows.extend_from_slice(&data.x[bin.indices[kb]]);
        g.push(f64::from(bin.distance(ka, kb).unwrap_or(0.0)) * data.latent_per_metre);
    }
    x.extend_from_slice(&b_rows);
}

/// The dynamics tuples of a batch, column by column.
pub(super) struct TupleBatch {
    /// The readings at t-1, t and t+1.
    pub(super) rows: [Vec<f64>; 3],
    pub(super) a_prev: Vec<f64>,
    pub(super) a_t: Vec<f64>,
    pub(super) a_t_unit: Vec<f64>,
    pub(super) id_weight: Vec<f64>,
    pub(super) dt: Vec<f64>,
}

impl TupleBatch {
    pub(super) fn with_capacity(n: usize) -> Self {
        Self {
            rows: [
                Vec::with_capacity(n * N_ELECTRODES),
                Vec::with_capacity(n * N_ELECTRODES),
                Vec::with_capacity(n * N_ELECTRODES),
            ],
            a_prev: Vec::with_capacity(n * ACTION_DIM),
            a_t: Vec::with_capacity(n * ACTION_DIM),
            a_t_unit: Vec::with_capacity(n * ACTION_DIM),
            id_weight: Vec::with_capacity(n),
            dt: Vec::with_capacity(n),
        }
    }

    /// Tuple `t`; its inverse-dynamics weight is 0 when its action is shorter than
    /// `min_action_norm` (no direction to learn from).
    pub(super) fn push(&mut self, data: &TrainingData, t: &Tuple, min_action_norm: f64) {
        for (row, &i) in self.rows.iter_mut().zip(&t.index) {
            row.extend_from_slice(&data.x[i]);
        }
        self.a_prev.extend_from_slice(&t.a_prev);
        self.a_t.extend_from_slice(&t.a_t);
        let norm = t.a_t.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm >= min_action_norm && norm > 0.0 {
            self.a_t_unit.extend(t.a_t.iter().map(|v| v / norm));
            self.id_weight.push(1.0);
        } else {
            self.a_t_unit.extend([0.0; ACTION_DIM]);
            self.id_weight.push(0.0);
        }
        self.dt.push(f64::from(t.step) / data.sample_rate_hz);
    }
}

impl Trainer {
    pub(super) fn draw(&self, data: &TrainingData) -> Batch {
        self.draw_at(data, self.iteration)
    }

    /// The batches iteration `iteration` (counted from 0) draws.
    pub fn draw_at(&self, data: &TrainingData, iteration: u64) -> Batch {
        let n = self.cfg.batch_size as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed);
        rng.set_stream(iteration + 1);
        let mut x = Vec::with_capacity(3 * n * N_ELECTRODES);
        let mut x_ae = Vec::with_capacity(n * N_ELECTRODES);
        let mut p = Vec::with_capacity(n);
        for _ in 0..n {
            let i = data.train_samples[rng.random_range(0..data.train_samples.len())];
            x.extend_from_slice(&data.x[i]);
            x_ae.extend_from_slice(&data.x[i]);
            p.push(data.pressure_target[i]);
        }
        let mut g = Vec::with_capacity(n);
        if self.cfg.lat_struct {
            draw_pairs(&mut rng, data, n, &mut x, &mut g);
        }
        let mut tuples = TupleBatch::with_capacity(n);
        for _ in 0..n {
            let t = &data.train_tuples[rng.random_range(0..data.train_tuples.len())];
            tuples.push(data, t, self.cfg.min_action_norm);
        }
        let used: f64 = tuples.id_weight.iter().sum();
        if used > 0.0 {
            tuples.id_weight.iter_mut().for_each(|w| *w /= used);
        }
        let mut x_tuples = Vec::with_capacity(3 * n * N_ELECTRODES);
        for row in tuples.rows {
            x_tuples.extend(row);
        }
        Batch {
            x,
            x_tuples,
            x_ae,
            p,
            g,
            a_prev: tuples.a_prev,
            a_t: tuples.a_t,
            a_t_unit: tuples.a_t_unit,
            id_weight: tuples.id_weight,
            dt: tuples.dt,
        }
    }

    /// The losses of batches `b`, and with the candle backend the gradients of both totals
    /// (with the fused one they are in the fused step).
    pub(super) fn pass(
        &mut self,
        b: &Batch,
    ) -> anyhow::Result<(Losses, Option<(GradStore, GradStore)>)> {
        if let Some(f) = &mut self.fused {
            let view = BatchView {
                x: &b.x,
                x_tuples: &b.x_tuples,
                p: &b.p,
                g: &b.g,
                a_prev: &b.a_prev,
                a_t: &b.a_t,
                a_t_unit: &b.a_t_unit,
                id_weight: &b.id_weight,
                dt: &b.dt,
            };
            let [aer, mds, cdp, lfd, id, total_ae, total_dyn] = f.compute(&self.cfg, &view);
            let losses = Losses {
                aer,
                mds,
                cdp,
                lfd,
                id,
                total_ae,
                total_dyn,
            };
            return Ok((losses, None));
        }
        let n = self.cfg.batch_size as usize;
        let host = Host {
            dev: &self.device,
            dtype: self.dtype,
        };
        let rows = b.x.len() / N_ELECTRODES;
        let x = host.tensor(b.x.clone(), (rows, N_ELECTRODES))?;
        let z = self.nets.encoder.forward_t(&x, true)?;
        // The tuples' latent states: eval mode (what `core` will compute), no gradient.
        let rows_t = b.x_tuples.len() / N_ELECTRODES;
        let x_t = host.tensor(b.x_tuples.clone(), (rows_t, N_ELECTRODES))?;
        let zt = self.nets.encoder.forward_t(&x_t, false)?.detach();

        // From here on the two totals share no variable and no tensor with a gradient (`zt` is
        // detached), so their forward and backward passes run on two threads; each pass is
        // sequential in itself, so the result is the same bit for bit as running them one after
        // the other (the determinism tests check it for any thread count).
        let ae_inputs = AeInputs {
            z,
            x_ae: b.x_ae.clone(),
            p: b.p.clone(),
            g: b.g.clone(),
        };
        let dyn_inputs = DynInputs {
            zt,
            a_prev: b.a_prev.clone(),
            a_t: b.a_t.clone(),
            a_t_unit: b.a_t_unit.clone(),
            id_weight: b.id_weight.clone(),
            dt: b.dt.clone(),
        };
        let cfg = &self.cfg;
        let nets = &self.nets;
        let (ae, dynamics) = std::thread::scope(|s| {
            let dyn_thread = s.spawn(|| dyn_pass(cfg, &nets.dynamics, dyn_inputs, n, host));
            let ae = ae_pass(cfg, &nets.decoder, ae_inputs, n, host);
            let dynamics = dyn_thread.join().unwrap_or_else(|_| {
                Err(candle_core::Error::Msg("the dynamics pass panicked".into()))
            });
            (ae, dynamics)
        });
        let (ae, dynamics) = (ae?, dynamics?);
        let losses = Losses {
            aer: ae.aer,
            mds: ae.mds,
            cdp: ae.cdp,
            lfd: dynamics.lfd,
            id: dynamics.id,
            total_ae: ae.total,
            total_dyn: dynamics.total,
        };
        Ok((losses, Some((ae.grads, dynamics.grads))))
    }
}
