//! The training step written out by hand (issue 18): the same networks, losses, batch
//! normalisation and RMSProp as the candle step in [`crate::train`], computed on flat
//! feature-major buffers allocated once, with every gradient derived by hand. candle's step
//! spends most of its time on per-tensor overhead (the step's arithmetic is a few million
//! floating-point operations); this one spends it on the arithmetic.
//!
//! The gradients are checked against candle's autodiff on the same batch from the same
//! parameters (`trainer/tests/fused.rs`): every loss, every parameter's gradient and every
//! running statistic.
//!
//! The step is one thread, in a fixed order: the same seed gives the same model bit for bit
//! whatever the thread count.
//!
//! # The order of one step (as the candle step)
//!
//! 1. the encoder in training mode on the AE and Siamese rows (one batch; the running
//!    statistics are updated), then in eval mode on the tuples' rows (detached);
//! 2. `L_totalAE`: the decoder in training mode on the AE rows' latent states, `L_AER`,
//!    `L_CDP`, `L_MDS`; backward through the decoder and the encoder;
//! 3. `L_totalDyn`: the dynamics network in training mode on `(z_{t-1}, a_{t-1})` (the LL
//!    network on `z_{t-1}` and `z_t` as one batch), `L_ID` through its Jacobian (NJ) or its
//!    matrices (LL), the chained prediction in training mode again; backward.
//!
//! # Size
//!
//! Over 800 lines, as one idea: the forward and backward passes of one training step, written out
//! by hand in the order they run (the kernels are in `kernels`); a split would cut a pass from its
//! gradient.

// The small per-sample matrices (3 x 3, 3 x 6, 3 x 9) are written with indices, as their
// formulas are: one index addresses several arrays at once.
#![allow(clippy::needless_range_loop)]

pub mod kernels;
pub mod mlp;

use tactile_config::TrainingSection;
use tactile_core::dynamics::DynamicsKind;
use tactile_core::{ACTION_DIM, LATENT_DIM, N_ELECTRODES};

use kernels::{Real, transpose_in};
use mlp::{FirstLayerExtra, Mode, Net, Segment, Tape};

/// Added under the square roots of norms, so that a zero distance or action has a gradient
/// (both steps).
pub const NORM_EPS: f64 = 1e-12;
/// RMSProp's `eps` (both steps).
pub const RMSPROP_EPS: f64 = 1e-10;
/// `h_fcnnNL`'s input, `[z; a]`.
const NL_IN: usize = LATENT_DIM + ACTION_DIM;

/// One iteration's batches as the candle step draws them: row-major host buffers.
#[derive(Debug, Clone, Copy)]
pub struct BatchView<'a> {
    /// Encoder rows of `L_totalAE`: `n` AE rows, then (latent structure) `n` MDS a rows and
    /// `n` MDS b rows, `N_ELECTRODES` each.
    pub x: &'a [f64],
    /// Tuple rows t-1, t, t+1 (`n` each).
    pub x_tuples: &'a [f64],
    /// `L_CDP`'s targets.
    pub p: &'a [f64],
    /// `L_MDS`'s latent distances.
    pub g: &'a [f64],
    /// `a_{t-1}`, `(n, 6)`.
    pub a_prev: &'a [f64],
    /// `a_t`, `(n, 6)`.
    pub a_t: &'a [f64],
    /// `a_t / ||a_t||` (0 when left out of `L_ID`).
    pub a_t_unit: &'a [f64],
    /// `L_ID`'s weight of each tuple (summing to 1).
    pub id_weight: &'a [f64],
    /// Each tuple's step (s).
    pub dt: &'a [f64],
}

/// The losses of one step: `[L_AER, L_MDS, L_CDP, L_LFD, L_ID, L_totalAE, L_totalDyn]`.
pub type StepLosses = [f64; 7];

/// Networks, their tapes and buffers, and the RMSProp state, in precision `T`.
#[derive(Debug, Clone)]
pub struct Fused<T> {
    /// `f_enc`.
    pub encoder: Net<T>,
    /// `f_dec`.
    pub decoder: Net<T>,
    /// `h_fcnnNL` or `h_fcnnLL`.
    pub dynamics: Net<T>,
    kind: DynamicsKind,
    n: usize,
    enc_train: Tape<T>,
    enc_eval: Tape<T>,
    dec: Tape<T>,
    dyn1: Tape<T>,
    dyn2: Tape<T>,
    b: Buffers<T>,
    /// RMSProp's running mean of squared gradients, per network, as `params`.
    pub square_avg: [Vec<f64>; 3],
}

/// Work buffers, feature-major.
#[derive(Debug, Clone)]
struct Buffers<T> {
    x: Vec<T>,
    xt: Vec<T>,
    z_ae: Vec<T>,
    d_rec: Vec<T>,
    d_zae: Vec<T>,
    dz: Vec<T>,
    z: [Vec<T>; 3],
    a0: Vec<T>,
    a1: Vec<T>,
    dt: Vec<T>,
    x1: Vec<T>,
    x2: Vec<T>,
    z1h: Vec<T>,
    z2h: Vec<T>,
    d_out1: Vec<T>,
    d_out2: Vec<T>,
    dx2: Vec<T>,
    extra_out: Vec<T>,
    d_outer: Vec<T>,
}

fn zeros<T: Real>(len: usize) -> Vec<T> {
    vec![T::ZERO; len]
}

impl<T: Real> Fused<T> {
    /// Zero networks of `kind` for batches of `n` (copy the parameters in through
    /// [`Self::nets_mut`]), with batch normalisation `eps` and `momentum`.
    pub fn new(kind: DynamicsKind, n: usize, eps: f64, momentum: f64) -> Self {
        let encoder = Net::new(
            "encoder",
            &["0", "1", "2", "3"],
            &[N_ELECTRODES, 19, 12, 6, LATENT_DIM],
            eps,
            momentum,
        );
        let decoder = Net::new(
            "decoder",
            &["0", "1", "2", "3"],
            &[LATENT_DIM, 6, 12, 19, N_ELECTRODES],
            eps,
            momentum,
        );
        let dynamics = match kind {
            DynamicsKind::NonLinear => Net::new(
                "dynamics_nl",
                &["hidden", "out"],
                &[NL_IN, tactile_core::dynamics::NL_HIDDEN, LATENT_DIM],
                eps,
                momentum,
            ),
            DynamicsKind::LocallyLinear => Net::new(
                "dynamics_ll",
                &["0", "1", "2", "out"],
                &[LATENT_DIM, 8, 15, 23, tactile_core::dynamics::LL_OUTPUT],
                eps,
                momentum,
            ),
        };
        let dyn_rows = match kind {
            DynamicsKind::NonLinear => n,
            DynamicsKind::LocallyLinear => 2 * n,
        };
        let out = dynamics.output();
        let b = Buffers {
            x: zeros(N_ELECTRODES * 3 * n),
            xt: zeros(N_ELECTRODES * 3 * n),
            z_ae: zeros(LATENT_DIM * n),
            d_rec: zeros(N_ELECTRODES * n),
            d_zae: zeros(LATENT_DIM * n),
            dz: zeros(LATENT_DIM * 3 * n),
            z: [
                zeros(LATENT_DIM * n),
                zeros(LATENT_DIM * n),
                zeros(LATENT_DIM * n),
            ],
            a0: zeros(ACTION_DIM * n),
            a1: zeros(ACTION_DIM * n),
            dt: zeros(n),
            x1: zeros(NL_IN * dyn_rows),
            x2: zeros(NL_IN * n),
            z1h: zeros(LATENT_DIM * n),
            z2h: zeros(LATENT_DIM * n),
            d_out1: zeros(out * dyn_rows),
            d_out2: zeros(out * n),
            dx2: zeros(NL_IN * n),
            extra_out: zeros(tactile_core::dynamics::NL_HIDDEN * n),
            d_outer: zeros(tactile_core::dynamics::NL_HIDDEN * LATENT_DIM * NL_IN),
        };
        let square_avg = [
            vec![0.0; encoder.params.len()],
            vec![0.0; decoder.params.len()],
            vec![0.0; dynamics.params.len()],
        ];
        Self {
            enc_train: Tape::new(&encoder, 3 * n),
            enc_eval: Tape::new(&encoder, 3 * n),
            dec: Tape::new(&decoder, n),
            dyn1: Tape::new(&dynamics, dyn_rows),
            dyn2: Tape::new(&dynamics, n),
            encoder,
            decoder,
            dynamics,
            kind,
            n,
            b,
            square_avg,
        }
    }

    /// The three networks.
    pub fn nets_mut(&mut self) -> [&mut Net<T>; 3] {
        [&mut self.encoder, &mut self.decoder, &mut self.dynamics]
    }

    /// The three networks.
    pub fn nets(&self) -> [&Net<T>; 3] {
        [&self.encoder, &self.decoder, &self.dynamics]
    }

    /// Every parameter tensor, with the network (0 encoder, 1 decoder, 2 dynamics) it is in.
    pub fn param_segments(&self) -> Vec<(usize, Segment)> {
        self.nets()
            .iter()
            .enumerate()
            .flat_map(|(k, net)| net.param_segments().into_iter().map(move |s| (k, s)))
            .collect()
    }

    /// Every running statistic, with its network.
    pub fn stat_segments(&self) -> Vec<(usize, Segment)> {
        self.nets()
            .iter()
            .enumerate()
            .flat_map(|(k, net)| net.stat_segments().into_iter().map(move |s| (k, s)))
            .collect()
    }

    /// The losses and gradients ([`Net::grads`]) of one step on `batch`; the running
    /// statistics are updated, the parameters are not.
    pub fn compute(&mut self, cfg: &TrainingSection, batch: &BatchView<'_>) -> StepLosses {
        for net in self.nets_mut() {
            net.grads.fill(T::ZERO);
        }
        let n = self.n;
        let rows = batch.x.len() / N_ELECTRODES;
        transpose_in(batch.x, N_ELECTRODES, 0..rows, &mut self.b.x);
        self.encoder
            .forward(&self.b.x, rows, &mut self.enc_train, Mode::Train);
        transpose_in(batch.x_tuples, N_ELECTRODES, 0..3 * n, &mut self.b.xt);
        self.encoder
            .forward(&self.b.xt, 3 * n, &mut self.enc_eval, Mode::Eval);
        let (aer, mds, cdp, total_ae) = self.ae_pass(cfg, batch, rows);
        let (lfd, id, total_dyn) = self.dyn_pass(cfg, batch);
        [aer, mds, cdp, lfd, id, total_ae, total_dyn]
    }

    /// `L_totalAE` and its gradients (encoder and decoder).
    fn ae_pass(
        &mut self,
        cfg: &TrainingSection,
        batch: &BatchView<'_>,
        rows: usize,
    ) -> (f64, f64, f64, f64) {
        let n = self.n;
        let w = &cfg.weights;
        let b = &mut self.b;
        let z = self.enc_train.output();
        for f in 0..LATENT_DIM {
            b.z_ae[f * n..(f + 1) * n].copy_from_slice(&z[f * rows..f * rows + n]);
        }
        self.decoder.forward(&b.z_ae, n, &mut self.dec, Mode::Train);
        let recon = self.dec.output();
        let k = T::of(w.aer * 2.0 / n as f64);
        let mut aer = 0.0;
        for f in 0..N_ELECTRODES {
            for j in 0..n {
                let e = recon[f * n + j] - b.x[f * rows + j];
                aer += (e * e).f64();
                b.d_rec[f * n + j] = k * e;
            }
        }
        aer /= n as f64;
        self.decoder
            .backward(&b.z_ae, &mut self.dec, &b.d_rec, Some(&mut b.d_zae), None);
        let dz = &mut b.dz[..LATENT_DIM * rows];
        dz.fill(T::ZERO);
        for f in 0..LATENT_DIM {
            dz[f * rows..f * rows + n].copy_from_slice(&b.d_zae[f * n..(f + 1) * n]);
        }
        let (mut mds, mut cdp) = (0.0, 0.0);
        if cfg.lat_struct {
            let k = T::of(w.cdp * 2.0 / n as f64);
            for j in 0..n {
                let e = z[2 * rows + j] - T::of(batch.p[j]);
                cdp += (e * e).f64();
                dz[2 * rows + j] += k * e;
            }
            cdp /= n as f64;
            let k = T::of(w.mds * 2.0 / n as f64);
            for j in 0..n {
                let (ia, ib) = (n + j, 2 * n + j);
                let dx = z[ia] - z[ib];
                let dy = z[rows + ia] - z[rows + ib];
                let d = (dx * dx + dy * dy + T::of(NORM_EPS)).sqrt();
                let e = d - T::of(batch.g[j]);
                mds += (e * e).f64();
                let c = k * e / d;
                dz[ia] += c * dx;
                dz[ib] -= c * dx;
                dz[rows + ia] += c * dy;
                dz[rows + ib] -= c * dy;
            }
            mds /= n as f64;
        }
        self.encoder
            .backward(&b.x, &mut self.enc_train, dz, None, None);
        let total = w.aer * aer
            + if cfg.lat_struct {
                w.mds * mds + w.cdp * cdp
            } else {
                0.0
            };
        (aer, mds, cdp, total)
    }

    /// `L_totalDyn` and its gradients (the dynamics network).
    fn dyn_pass(&mut self, cfg: &TrainingSection, batch: &BatchView<'_>) -> (f64, f64, f64) {
        let n = self.n;
        let zt = self.enc_eval.output();
        let b = &mut self.b;
        for (k, z) in b.z.iter_mut().enumerate() {
            for f in 0..LATENT_DIM {
                z[f * n..(f + 1) * n]
                    .copy_from_slice(&zt[f * 3 * n + k * n..f * 3 * n + (k + 1) * n]);
            }
        }
        transpose_in(batch.a_prev, ACTION_DIM, 0..n, &mut b.a0);
        transpose_in(batch.a_t, ACTION_DIM, 0..n, &mut b.a1);
        for (d, &s) in b.dt.iter_mut().zip(batch.dt) {
            *d = T::of(s);
        }
        let (lfd, id) = match self.kind {
            DynamicsKind::NonLinear => self.nl_pass(cfg, batch),
            DynamicsKind::LocallyLinear => self.ll_pass(cfg, batch),
        };
        let total = cfg.weights.lfd * lfd
            + if cfg.id_loss {
                cfg.weights.id * id
            } else {
                0.0
            };
        (lfd, id, total)
    }

    fn nl_pass(&mut self, cfg: &TrainingSection, batch: &BatchView<'_>) -> (f64, f64) {
        let n = self.n;
        let chained = cfg.chain >= 2;
        let b = &mut self.b;
        b.x1[..LATENT_DIM * n].copy_from_slice(&b.z[0]);
        b.x1[LATENT_DIM * n..NL_IN * n].copy_from_slice(&b.a0);
        self.dynamics
            .forward(&b.x1[..NL_IN * n], n, &mut self.dyn1, Mode::Train);
        euler(&b.z[0], self.dyn1.output(), &b.dt, &mut b.z1h);
        if chained {
            b.x2[..LATENT_DIM * n].copy_from_slice(&b.z1h);
            b.x2[LATENT_DIM * n..].copy_from_slice(&b.a1);
            self.dynamics.forward(&b.x2, n, &mut self.dyn2, Mode::Train);
            euler(&b.z1h, self.dyn2.output(), &b.dt, &mut b.z2h);
        }
        let lfd = lfd_value(b, n, chained);
        let mut d_scale = [T::ZERO; NL_HIDDEN];
        let id = if cfg.id_loss {
            nj_loss(
                cfg,
                batch,
                &mut self.dynamics,
                &self.dyn1,
                b,
                n,
                &mut d_scale,
            )
        } else {
            0.0
        };
        let k = T::of(cfg.weights.lfd * 2.0 / n as f64);
        if chained {
            for i in 0..LATENT_DIM * n {
                b.d_out2[i] = k * (b.z2h[i] - b.z[2][i]) * b.dt[i % n];
            }
            self.dynamics.backward(
                &b.x2,
                &mut self.dyn2,
                &b.d_out2[..LATENT_DIM * n],
                Some(&mut b.dx2),
                None,
            );
        }
        for i in 0..LATENT_DIM * n {
            let mut d = k * (b.z1h[i] - b.z[1][i]);
            if chained {
                d += k * (b.z2h[i] - b.z[2][i]) + b.dx2[i];
            }
            b.d_out1[i] = d * b.dt[i % n];
        }
        let extra = cfg.id_loss.then_some(FirstLayerExtra {
            d_out: &b.extra_out,
            d_scale: &d_scale,
        });
        self.dynamics.backward(
            &b.x1[..NL_IN * n],
            &mut self.dyn1,
            &b.d_out1[..LATENT_DIM * n],
            None,
            extra,
        );
        (lfd, id)
    }

    #[allow(
        clippy::too_many_lines,
        reason = "one pass: forward, then backward, in order"
    )]
    fn ll_pass(&mut self, cfg: &TrainingSection, batch: &BatchView<'_>) -> (f64, f64) {
        let n = self.n;
        let n2 = 2 * n;
        let chained = cfg.chain >= 2;
        let b = &mut self.b;
        // z_{t-1} and z_t as one batch (the candle step's `cat`).
        for f in 0..LATENT_DIM {
            b.x1[f * n2..f * n2 + n].copy_from_slice(&b.z[0][f * n..(f + 1) * n]);
            b.x1[f * n2 + n..(f + 1) * n2].copy_from_slice(&b.z[1][f * n..(f + 1) * n]);
        }
        self.dynamics
            .forward(&b.x1[..LATENT_DIM * n2], n2, &mut self.dyn1, Mode::Train);
        let o = self.dyn1.output();
        for j in 0..n {
            let m = LlMatrices::at(o, n2, j);
            let z_dot = m.z_dot(&col3(&b.z[0], n, j), &col6(&b.a0, n, j));
            for i in 0..LATENT_DIM {
                b.z1h[i * n + j] = b.z[0][i * n + j] + z_dot[i] * b.dt[j];
            }
        }
        if chained {
            self.dynamics
                .forward(&b.z1h, n, &mut self.dyn2, Mode::Train);
            let o2 = self.dyn2.output();
            for j in 0..n {
                let m = LlMatrices::at(o2, n, j);
                let z_dot = m.z_dot(&col3(&b.z1h, n, j), &col6(&b.a1, n, j));
                for i in 0..LATENT_DIM {
                    b.z2h[i * n + j] = b.z1h[i * n + j] + z_dot[i] * b.dt[j];
                }
            }
        }
        let lfd = lfd_value(b, n, chained);
        let d1 = &mut b.d_out1[..LL_OUT * n2];
        d1.fill(T::ZERO);
        let w_id = cfg.weights.id;
        let mut id = 0.0;
        if cfg.id_loss {
            for j in 0..n {
                let weight = batch.id_weight[j];
                if weight == 0.0 {
                    continue;
                }
                let m = LlMatrices::at(o, n2, n + j);
                let (z1, z2) = (col3(&b.z[1], n, j), col3(&b.z[2], n, j));
                let dt = b.dt[j];
                let az = mul3(&m.a, &z1);
                let r: [T; 3] = std::array::from_fn(|i| (z2[i] - z1[i]) / dt - az[i] - m.c[i]);
                let le = LeastEffort::new(&m.b, r, T::of(cfg.beta) / (dt * dt));
                let target = &batch.a_t_unit[j * ACTION_DIM..(j + 1) * ACTION_DIM];
                let (loss, d_a) = direction_loss(&le.a, target, weight, w_id);
                id += loss;
                let (db, dr) = le.backward(&m.b, &d_a);
                let c = n + j;
                for i in 0..LATENT_DIM {
                    for q in 0..ACTION_DIM {
                        d1[(9 + q * 3 + i) * n2 + c] = db[i][q];
                    }
                    for q in 0..LATENT_DIM {
                        d1[(q * 3 + i) * n2 + c] = -dr[i] * z1[q];
                    }
                    d1[(27 + i) * n2 + c] = -dr[i];
                }
            }
        }
        let k = T::of(cfg.weights.lfd * 2.0 / n as f64);
        // d z1h, accumulated in dx2's first rows: the chained step's part first.
        let d_z1h = &mut b.dx2[..LATENT_DIM * n];
        d_z1h.fill(T::ZERO);
        if chained {
            let o2 = self.dyn2.output();
            let d2 = &mut b.d_out2[..LL_OUT * n];
            for j in 0..n {
                let m = LlMatrices::at(o2, n, j);
                let (z1h, a1) = (col3(&b.z1h, n, j), col6(&b.a1, n, j));
                let mut g = [T::ZERO; 3];
                for i in 0..LATENT_DIM {
                    let e = k * (b.z2h[i * n + j] - b.z[2][i * n + j]);
                    g[i] = e * b.dt[j];
                    // z2h = z1h + z_dot2 dt: the identity path.
                    d_z1h[i * n + j] += e;
                }
                LlMatrices::<T>::backward_cols(d2, n, j, &g, &z1h, &a1);
                // z_dot2 = A z1h + ...: the path through A's argument.
                for q in 0..LATENT_DIM {
                    let mut s = T::ZERO;
                    for i in 0..LATENT_DIM {
                        s += m.a[i][q] * g[i];
                    }
                    d_z1h[q * n + j] += s;
                }
            }
            // The path through the network's input.
            let dx = &mut b.x2[..LATENT_DIM * n];
            self.dynamics
                .backward(&b.z1h, &mut self.dyn2, &*d2, Some(dx), None);
            for (d, &x) in b.dx2[..LATENT_DIM * n]
                .iter_mut()
                .zip(&b.x2[..LATENT_DIM * n])
            {
                *d += x;
            }
        }
        for j in 0..n {
            let (z0, a0) = (col3(&b.z[0], n, j), col6(&b.a0, n, j));
            let mut g = [T::ZERO; 3];
            for i in 0..LATENT_DIM {
                let d = b.dx2[i * n + j] + k * (b.z1h[i * n + j] - b.z[1][i * n + j]);
                g[i] = d * b.dt[j];
            }
            LlMatrices::backward_cols(&mut b.d_out1[..LL_OUT * n2], n2, j, &g, &z0, &a0);
        }
        self.dynamics.backward(
            &b.x1[..LATENT_DIM * n2],
            &mut self.dyn1,
            &b.d_out1[..LL_OUT * n2],
            None,
            None,
        );
        (lfd, id)
    }

    /// One RMSProp step of every parameter with the gradients of the last [`Self::compute`]
    /// (`v = rho v + (1 - rho) g^2`, `w -= lr g / (sqrt(v) + eps)`, in `f64`, as the candle
    /// step).
    pub fn rmsprop(&mut self, lr: f64, decay: f64) {
        let [e, d, y] = &mut self.square_avg;
        for (net, avg) in [
            (&mut self.encoder, e),
            (&mut self.decoder, d),
            (&mut self.dynamics, y),
        ] {
            for ((w, g), v) in net.params.iter_mut().zip(&net.grads).zip(avg.iter_mut()) {
                let g = g.f64();
                *v = decay * *v + (1.0 - decay) * g * g;
                *w = T::of(w.f64() - lr * g / (v.sqrt() + RMSPROP_EPS));
            }
        }
    }
}

/// `h_fcnnNL`'s hidden width.
const NL_HIDDEN: usize = tactile_core::dynamics::NL_HIDDEN;
/// `h_fcnnLL`'s outputs, `[vec(A); vec(B); c]`.
const LL_OUT: usize = tactile_core::dynamics::LL_OUTPUT;

/// `out = z + z_dot dt` for `(3, n)` buffers and per-sample steps.
fn euler<T: Real>(z: &[T], z_dot: &[T], dt: &[T], out: &mut [T]) {
    let n = dt.len();
    for i in 0..LATENT_DIM * n {
        out[i] = z[i] + z_dot[i] * dt[i % n];
    }
}

/// `L_LFD = mean ||z1h - z1||^2 (+ mean ||z2h - z2||^2 chained)`.
fn lfd_value<T: Real>(b: &Buffers<T>, n: usize, chained: bool) -> f64 {
    let mut l = 0.0;
    for i in 0..LATENT_DIM * n {
        let e1 = (b.z1h[i] - b.z[1][i]).f64();
        l += e1 * e1;
        if chained {
            let e2 = (b.z2h[i] - b.z[2][i]).f64();
            l += e2 * e2;
        }
    }
    l / n as f64
}

fn col3<T: Real>(v: &[T], n: usize, j: usize) -> [T; 3] {
    std::array::from_fn(|f| v[f * n + j])
}

fn col6<T: Real>(v: &[T], n: usize, j: usize) -> [T; 6] {
    std::array::from_fn(|f| v[f * n + j])
}

fn mul3<T: Real>(a: &[[T; 3]; 3], x: &[T; 3]) -> [T; 3] {
    std::array::from_fn(|i| a[i][0] * x[0] + a[i][1] * x[1] + a[i][2] * x[2])
}

/// `A`, `B`, `c` of one sample from `h_fcnnLL`'s outputs (`vec` stacking columns, as `core`).
struct LlMatrices<T> {
    a: [[T; 3]; 3],
    b: [[T; 6]; 3],
    c: [T; 3],
}

impl<T: Real> LlMatrices<T> {
    /// Sample `col` of the `(30, stride)` outputs `o`.
    fn at(o: &[T], stride: usize, col: usize) -> Self {
        let v = |r: usize| o[r * stride + col];
        Self {
            a: std::array::from_fn(|i| std::array::from_fn(|m| v(m * 3 + i))),
            b: std::array::from_fn(|i| std::array::from_fn(|m| v(9 + m * 3 + i))),
            c: std::array::from_fn(|i| v(27 + i)),
        }
    }

    /// `A z + B a + c`.
    fn z_dot(&self, z: &[T; 3], a: &[T; 6]) -> [T; 3] {
        let az = mul3(&self.a, z);
        std::array::from_fn(|i| {
            let mut s = az[i] + self.c[i];
            for q in 0..ACTION_DIM {
                s += self.b[i][q] * a[q];
            }
            s
        })
    }

    /// The gradient of `A z + B a + c` with respect to the outputs, for the upstream `g`,
    /// written into column `col` of `d` `(30, stride)`.
    fn backward_cols(d: &mut [T], stride: usize, col: usize, g: &[T; 3], z: &[T; 3], a: &[T; 6]) {
        for i in 0..LATENT_DIM {
            for q in 0..LATENT_DIM {
                d[(q * 3 + i) * stride + col] = g[i] * z[q];
            }
            for q in 0..ACTION_DIM {
                d[(9 + q * 3 + i) * stride + col] = g[i] * a[q];
            }
            d[(27 + i) * stride + col] = g[i];
        }
    }
}

/// `B^T (B B^T + lambda I)^-1 r` for one sample, the 3 x 3 system inverted by its adjugate as
/// the candle step does ([`crate::train::least_effort_actions`]), with what its gradient needs.
struct LeastEffort<T> {
    y: [T; 3],
    m_inv: [[T; 3]; 3],
    a: [T; 6],
}

impl<T: Real> LeastEffort<T> {
    fn new(bm: &[[T; 6]; 3], r: [T; 3], lambda: T) -> Self {
        let mut m = [[T::ZERO; 3]; 3];
        for i in 0..3 {
            for k in 0..3 {
                let mut s = T::ZERO;
                for q in 0..ACTION_DIM {
                    s += bm[i][q] * bm[k][q];
                }
                m[i][k] = s;
            }
            m[i][i] += lambda;
        }
        let (a, b, c) = (m[0][0], m[0][1], m[0][2]);
        let (d, e, f) = (m[1][1], m[1][2], m[2][2]);
        let k11 = d * f - e * e;
        let k12 = c * e - b * f;
        let k13 = b * e - c * d;
        let k22 = a * f - c * c;
        let k23 = b * c - a * e;
        let k33 = a * d - b * b;
        let det = a * k11 + b * k12 + c * k13;
        let m_inv =
            [[k11, k12, k13], [k12, k22, k23], [k13, k23, k33]].map(|row| row.map(|v| v / det));
        let y = mul3(&m_inv, &r);
        let a = std::array::from_fn(|q| bm[0][q] * y[0] + bm[1][q] * y[1] + bm[2][q] * y[2]);
        Self { y, m_inv, a }
    }

    /// The gradients with respect to `B` and `r` of a loss whose gradient with respect to the
    /// action is `d_a`.
    fn backward(&self, bm: &[[T; 6]; 3], d_a: &[T; 6]) -> ([[T; 6]; 3], [T; 3]) {
        let mut db = [[T::ZERO; 6]; 3];
        let mut dy = [T::ZERO; 3];
        for i in 0..3 {
            for q in 0..ACTION_DIM {
                dy[i] += bm[i][q] * d_a[q];
                db[i][q] = self.y[i] * d_a[q];
            }
        }
        // y = M^-1 r: dr = M^-T dy (M symmetric), dM = -dr y^T; M = B B^T + lambda I.
        let dr = mul3(&self.m_inv, &dy);
        for i in 0..3 {
            for k in 0..3 {
                let s = -(dr[i] * self.y[k] + dr[k] * self.y[i]);
                for q in 0..ACTION_DIM {
                    db[i][q] += s * bm[k][q];
                }
            }
        }
        (db, dr)
    }
}

/// `weight ||a / |a| - target||^2` (`|a| = sqrt(a . a + NORM_EPS)`) and the gradient of
/// `w_id` times it with respect to `a`.
fn direction_loss<T: Real>(a: &[T; 6], target: &[f64], weight: f64, w_id: f64) -> (f64, [T; 6]) {
    let mut sq = T::of(NORM_EPS);
    for &v in a {
        sq += v * v;
    }
    let norm = sq.sqrt();
    let unit: [T; 6] = std::array::from_fn(|q| a[q] / norm);
    let k = T::of(w_id * weight * 2.0);
    let mut loss = 0.0;
    let mut d_unit = [T::ZERO; 6];
    let mut along = T::ZERO;
    for q in 0..ACTION_DIM {
        let e = unit[q] - T::of(target[q]);
        loss += (e * e).f64();
        d_unit[q] = k * e;
        along += unit[q] * d_unit[q];
    }
    (
        weight * loss,
        std::array::from_fn(|q| (d_unit[q] - unit[q] * along) / norm),
    )
}

/// `L_ID` by NJ: the value, and its gradients (times `w_ID`) with respect to the hidden layer's
/// `tanh` output (into `b.extra_out`), its batch-normalisation factor (`d_scale`), and directly
/// to `W_hidden` and `W_out` (into `net.grads`), through the per-sample Jacobian
/// `J = W_out diag(1 - t^2) diag(s) W_hidden` of [`crate::nets::NonLinearDynamics::linearize_t`].
#[allow(
    clippy::too_many_arguments,
    clippy::too_many_lines,
    reason = "the pass's parts, borrowed separately; one per-sample loop, then the sums"
)]
fn nj_loss<T: Real>(
    cfg: &TrainingSection,
    batch: &BatchView<'_>,
    net: &mut Net<T>,
    tape: &Tape<T>,
    b: &mut Buffers<T>,
    n: usize,
    d_scale: &mut [T; NL_HIDDEN],
) -> f64 {
    const H: usize = NL_HIDDEN;
    const Q: usize = LATENT_DIM * NL_IN;
    let (hid, out) = (&net.layers[0], &net.layers[1]);
    let wh = &net.params[hid.w..hid.w + H * NL_IN];
    let wo = &net.params[out.w..out.w + LATENT_DIM * H];
    let t = tape.layer_output(0);
    let s = tape.layer_scale(0);
    // outer[k][i 9 + m] = W_out[i][k] s[k] W_hidden[k][m]: J = sum_k (1 - t_k^2) outer[k].
    let mut outer = [[T::ZERO; Q]; H];
    for (k, row) in outer.iter_mut().enumerate() {
        for i in 0..LATENT_DIM {
            for m in 0..NL_IN {
                row[i * NL_IN + m] = wo[i * H + k] * s[k] * wh[k * NL_IN + m];
            }
        }
    }
    let d_outer = &mut b.d_outer[..H * Q];
    d_outer.fill(T::ZERO);
    b.extra_out[..H * n].fill(T::ZERO);
    let mut id = 0.0;
    for j in 0..n {
        let weight = batch.id_weight[j];
        if weight == 0.0 {
            continue;
        }
        let d: [T; H] = std::array::from_fn(|k| T::ONE - t[k * n + j] * t[k * n + j]);
        let mut jac = [T::ZERO; Q];
        for k in 0..H {
            kernels::axpy(&mut jac, d[k], &outer[k]);
        }
        let (z0, z1, z2) = (
            col3(&b.z[0], n, j),
            col3(&b.z[1], n, j),
            col3(&b.z[2], n, j),
        );
        let a0 = col6(&b.a0, n, j);
        let dt = b.dt[j];
        let dz: [T; 3] = std::array::from_fn(|m| z1[m] - z0[m]);
        let bm: [[T; 6]; 3] =
            std::array::from_fn(|i| std::array::from_fn(|q| jac[i * NL_IN + LATENT_DIM + q]));
        let r: [T; 3] = std::array::from_fn(|i| {
            let mut v = (z2[i] - T::of(2.0) * z1[i] + z0[i]) / dt;
            for m in 0..LATENT_DIM {
                v -= jac[i * NL_IN + m] * dz[m];
            }
            for q in 0..ACTION_DIM {
                v += bm[i][q] * a0[q];
            }
            v
        });
        let le = LeastEffort::new(&bm, r, T::of(cfg.beta) / (dt * dt));
        let target = &batch.a_t_unit[j * ACTION_DIM..(j + 1) * ACTION_DIM];
        let (loss, d_a) = direction_loss(&le.a, target, weight, cfg.weights.id);
        id += loss;
        let (db, dr) = le.backward(&bm, &d_a);
        let mut dj = [T::ZERO; Q];
        for i in 0..LATENT_DIM {
            for m in 0..LATENT_DIM {
                dj[i * NL_IN + m] = -dr[i] * dz[m];
            }
            for q in 0..ACTION_DIM {
                dj[i * NL_IN + LATENT_DIM + q] = db[i][q] + dr[i] * a0[q];
            }
        }
        for k in 0..H {
            kernels::axpy(&mut d_outer[k * Q..(k + 1) * Q], d[k], &dj);
            let dd = kernels::dot(&dj, &outer[k]);
            b.extra_out[k * n + j] = dd * (-T::of(2.0) * t[k * n + j]);
        }
    }
    let (hw, ow) = (hid.w, out.w);
    for k in 0..H {
        for m in 0..NL_IN {
            let w_eff = s[k] * wh[k * NL_IN + m];
            let mut d_weff = T::ZERO;
            for i in 0..LATENT_DIM {
                let g = d_outer[k * Q + i * NL_IN + m];
                net.grads[ow + i * H + k] += g * w_eff;
                d_weff += g * wo[i * H + k];
            }
            net.grads[hw + k * NL_IN + m] += s[k] * d_weff;
            d_scale[k] += wh[k * NL_IN + m] * d_weff;
        }
    }
    id
}
