//! Parity of the trainer's candle networks (eval mode) with `core`'s inference networks after
//! export with batch normalisation folded in: outputs within 1e-5 on 1,000 random inputs per
//! network, the NL Jacobians (analytic in candle, by autograd, and `core`'s `linearize`) within
//! 1e-6, and `core`'s NJ action on the exported network finite.

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactile_core::dynamics::DynamicsKind;
use tactile_core::dynamics::{Query, neural_jacobian};
use tactile_core::model::Model;
use tactile_core::network::InputNormalization;
use tactile_core::testing::random_model;
use tactile_core::{Action, Latent, Reading};
use tactile_trainer::nets::{
    BatchNormConfig, Decoder, Encoder, LocallyLinearDynamics, Networks, NonLinearDynamics,
    normalize_readings,
};

const N_TEST: usize = 1000;
/// Agreement of outputs: absolute below 1, relative above.
const TOL: f64 = 1e-5;
const TOL_JAC: f64 = 1e-6;

/// A fast-moving running average, so a few batches give non-trivial statistics.
const BN: BatchNormConfig = BatchNormConfig {
    eps: 1e-3,
    momentum: 0.3,
};

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn builder(vm: &VarMap) -> VarBuilder<'_> {
    VarBuilder::from_varmap(vm, DType::F64, &Device::Cpu)
}

/// `(n, width)` uniform in `[offset - spread, offset + spread]`.
fn random(n: usize, width: usize, offset: f64, spread: f64, r: &mut ChaCha8Rng) -> Tensor {
    let v: Vec<f64> = (0..n * width)
        .map(|_| offset + r.random_range(-spread..=spread))
        .collect();
    Tensor::from_vec(v, (n, width), &Device::Cpu).expect("tensor operation")
}

fn rows(t: &Tensor) -> Vec<Vec<f64>> {
    t.to_vec2::<f64>().expect("tensor operation")
}

/// Give every batch-norm scale and shift and every bias non-trivial values (they start at
/// 1, 0 and 0).
fn perturb(vm: &VarMap, r: &mut ChaCha8Rng) {
    let data = vm.data().lock().expect("tensor operation");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let n = var.elem_count();
        let v: Vec<f64> = if name.ends_with("gamma") {
            (0..n).map(|_| r.random_range(0.5..1.5)).collect()
        } else if name.ends_with("beta") || name.ends_with("bias") {
            (0..n).map(|_| r.random_range(-0.3..0.3)).collect()
        } else {
            continue;
        };
        var.set(&Tensor::from_vec(v, var.shape(), &Device::Cpu).expect("tensor operation"))
            .expect("set a parameter");
    }
}

/// The running statistics moved away from their initial 0 and 1.
fn assert_stats_moved(buffers: &[(String, Tensor)]) {
    assert!(!buffers.is_empty());
    for (name, t) in buffers {
        let v = t.to_vec1::<f64>().expect("tensor operation");
        let initial = if name.ends_with("running_mean") {
            0.0
        } else {
            1.0
        };
        let moved = v.iter().map(|x| (x - initial).abs()).fold(0.0, f64::max);
        assert!(moved > 1e-2, "{name} did not move: {v:?}");
        assert!(v.iter().all(|x| x.is_finite()), "{name}: {v:?}");
    }
}

fn assert_close(what: &str, i: usize, candle: &[f64], core: &[f64], tol: f64) {
    assert_eq!(candle.len(), core.len());
    for (k, (c, o)) in candle.iter().zip(core).enumerate() {
        let err = (c - o).abs() / o.abs().max(1.0);
        assert!(
            err <= tol,
            "{what}, sample {i}, element {k}: candle {c} vs core {o}"
        );
    }
}

#[test]
fn encoder_matches_core_after_folding() {
    let mut r = rng(1);
    let vm = VarMap::new();
    let enc = Encoder::new(&builder(&vm), BN, &mut r).unwrap();
    perturb(&vm, &mut r);
    for _ in 0..6 {
        enc.forward_t(&random(64, 19, 0.7, 2.0, &mut r), true)
            .unwrap();
    }
    assert_stats_moved(&enc.buffers());
    let core = enc.export().unwrap();
    let x = random(N_TEST, 19, 0.0, 3.0, &mut r);
    let out = rows(&enc.forward(&x).unwrap());
    for (i, (xi, oi)) in rows(&x).iter().zip(&out).enumerate() {
        let z = core.forward(&Reading::from_column_slice(xi));
        assert_close("encoder", i, oi, z.as_slice(), TOL);
    }
}

#[test]
fn decoder_matches_core_after_folding() {
    let mut r = rng(2);
    let vm = VarMap::new();
    let dec = Decoder::new(&builder(&vm), BN, &mut r).unwrap();
    perturb(&vm, &mut r);
    for _ in 0..6 {
        dec.forward_t(&random(64, 3, -0.4, 1.5, &mut r), true)
            .unwrap();
    }
    assert_stats_moved(&dec.buffers());
    let core = dec.export().unwrap();
    let z = random(N_TEST, 3, 0.0, 2.0, &mut r);
    let out = rows(&dec.forward(&z).unwrap());
    for (i, (zi, oi)) in rows(&z).iter().zip(&out).enumerate() {
        let x = core.forward(&Latent::from_column_slice(zi));
        assert_close("decoder", i, oi, x.as_slice(), TOL);
    }
}

fn trained_nl(seed: u64) -> (NonLinearDynamics, ChaCha8Rng) {
    let mut r = rng(seed);
    let vm = VarMap::new();
    let nl = NonLinearDynamics::new(&builder(&vm), BN, &mut r).expect("tensor operation");
    perturb(&vm, &mut r);
    for _ in 0..6 {
        let z = random(64, 3, 0.5, 1.0, &mut r);
        let a = random(64, 6, -0.2, 0.5, &mut r);
        nl.z_dot_t(&z, &a, true).expect("tensor operation");
    }
    assert_stats_moved(&nl.buffers());
    (nl, r)
}

#[test]
fn nl_dynamics_matches_core_after_folding() {
    let (nl, mut r) = trained_nl(3);
    let core = nl.export().unwrap();
    let z = random(N_TEST, 3, 0.0, 2.0, &mut r);
    let a = random(N_TEST, 6, 0.0, 1.0, &mut r);
    let dt = 0.31;
    let out = rows(&nl.z_dot(&z, &a).unwrap());
    let pred = rows(&nl.predict_t(&z, &a, dt, false).unwrap());
    for (i, ((zi, ai), (oi, pi))) in rows(&z)
        .iter()
        .zip(rows(&a).iter())
        .zip(out.iter().zip(&pred))
        .enumerate()
    {
        let (zc, ac) = (Latent::from_column_slice(zi), Action::from_column_slice(ai));
        assert_close("NL z_dot", i, oi, core.z_dot(&zc, &ac).as_slice(), TOL);
        assert_close(
            "NL predict",
            i,
            pi,
            core.predict(&zc, &ac, dt).as_slice(),
            TOL,
        );
    }
}

/// The Jacobians the trainer's `L_ID` uses (analytic, batched) equal autograd's and `core`'s
/// `linearize`, and `core`'s NJ action on the exported network is finite.
#[test]
fn nl_jacobians_match_core_and_autograd_and_nj_is_finite() {
    let (nl, mut r) = trained_nl(4);
    let core = nl.export().unwrap();
    let n = 200;
    let z = Var::from_tensor(&random(n, 3, 0.0, 2.0, &mut r)).unwrap();
    let a = Var::from_tensor(&random(n, 6, 0.0, 1.0, &mut r)).unwrap();
    let lin = nl.linearize_t(z.as_tensor(), a.as_tensor(), false).unwrap();
    let j_z: Vec<Vec<Vec<f64>>> = lin.j_z.to_vec3().unwrap();
    let j_a: Vec<Vec<Vec<f64>>> = lin.j_a.to_vec3().unwrap();
    let z_dot = rows(&lin.z_dot);

    // Autograd: samples are independent in eval mode, so the gradient of the batch sum of
    // output i is row i of each sample's Jacobian.
    let out = nl.z_dot(z.as_tensor(), a.as_tensor()).unwrap();
    for i in 0..3 {
        let g = out
            .narrow(1, i, 1)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let gz = rows(g.get(z.as_tensor()).unwrap());
        let ga = rows(g.get(a.as_tensor()).unwrap());
        for s in 0..n {
            assert_close("autograd J_z", s, &gz[s], &j_z[s][i], TOL_JAC);
            assert_close("autograd J_a", s, &ga[s], &j_a[s][i], TOL_JAC);
        }
    }

    let zs = rows(z.as_tensor());
    let as_ = rows(a.as_tensor());
    for s in 0..n {
        let (zc, ac) = (
            Latent::from_column_slice(&zs[s]),
            Action::from_column_slice(&as_[s]),
        );
        let c = core.linearize(&zc, &ac);
        assert_close("NL linearize z_dot", s, &z_dot[s], c.z_dot.as_slice(), TOL);
        for i in 0..3 {
            let cz: Vec<f64> = c.j_z.row(i).iter().copied().collect();
            let ca: Vec<f64> = c.j_a.row(i).iter().copied().collect();
            assert_close("J_z vs core", s, &j_z[s][i], &cz, TOL_JAC);
            assert_close("J_a vs core", s, &j_a[s][i], &ca, TOL_JAC);
        }
        let q = Query {
            z_target: Latent::from_fn(|_, _| r.random_range(-1.0..1.0)),
            z_t: zc + Latent::from_fn(|_, _| r.random_range(-0.1..0.1)),
            z_prev: zc,
            a_prev: ac,
            dt: 0.31,
            beta: 0.1,
            alpha: 1.0,
            weights: Latent::repeat(1.0),
            action_scale: tactile_core::Action::repeat(1.0),
        };
        let act = neural_jacobian(&core, &q).expect("NJ action");
        assert!(act.iter().all(|v| v.is_finite()), "NJ action {act}");
    }
}

#[test]
fn ll_dynamics_matches_core_after_folding() {
    let mut r = rng(5);
    let vm = VarMap::new();
    let ll = LocallyLinearDynamics::new(&builder(&vm), BN, &mut r).unwrap();
    perturb(&vm, &mut r);
    for _ in 0..6 {
        ll.outputs_t(&random(64, 3, 0.3, 1.0, &mut r), true)
            .unwrap();
    }
    assert_stats_moved(&ll.buffers());
    let core = ll.export().unwrap();
    let z = random(N_TEST, 3, 0.0, 2.0, &mut r);
    let a = random(N_TEST, 6, 0.0, 1.0, &mut r);
    let m = ll.matrices_t(&z, false).unwrap();
    type Batch3 = Vec<Vec<Vec<f64>>>;
    let (ma, mb, mc): (Batch3, Batch3, _) =
        (m.a.to_vec3().unwrap(), m.b.to_vec3().unwrap(), rows(&m.c));
    let out = rows(&ll.z_dot(&z, &a).unwrap());
    for (i, (zi, ai)) in rows(&z).iter().zip(rows(&a).iter()).enumerate() {
        let (zc, ac) = (Latent::from_column_slice(zi), Action::from_column_slice(ai));
        let c = core.matrices(&zc);
        for row in 0..3 {
            let ca: Vec<f64> = c.a.row(row).iter().copied().collect();
            let cb: Vec<f64> = c.b.row(row).iter().copied().collect();
            assert_close("LL A", i, &ma[i][row], &ca, TOL);
            assert_close("LL B", i, &mb[i][row], &cb, TOL);
        }
        assert_close("LL c", i, &mc[i], c.c.as_slice(), TOL);
        assert_close("LL z_dot", i, &out[i], core.z_dot(&zc, &ac).as_slice(), TOL);
    }
}

/// The whole export gives a valid model that survives the model file, and input normalisation
/// in candle is `core`'s.
#[test]
fn exported_networks_make_a_valid_model_file() {
    for (seed, kind) in [
        (6, DynamicsKind::NonLinear),
        (7, DynamicsKind::LocallyLinear),
    ] {
        let mut r = rng(seed);
        let vm = VarMap::new();
        let nets = Networks::new(kind, &builder(&vm), BN, &mut r).unwrap();
        perturb(&vm, &mut r);
        let reference = random_model(seed, kind);
        let model = nets
            .export(reference.meta.clone(), reference.input_norm.clone())
            .unwrap();
        model.validate().unwrap();
        let back = Model::from_safetensors(&model.to_safetensors().unwrap()).unwrap();
        assert_eq!(back, model);
        assert_eq!(
            nets.buffers().len(),
            2 * (3 + 3 + if seed == 6 { 1 } else { 3 })
        );

        let norm = InputNormalization {
            mean: Reading::from_fn(|_, _| r.random_range(-100.0..100.0)),
            scale: Reading::from_fn(|_, _| r.random_range(10.0..200.0)),
        };
        let s = random(20, 19, 50.0, 300.0, &mut r);
        let x = rows(&normalize_readings(&s, &norm).unwrap());
        for (i, (si, xi)) in rows(&s).iter().zip(&x).enumerate() {
            let c = norm.apply(&Reading::from_column_slice(si));
            assert_close("normalisation", i, xi, c.as_slice(), 1e-12);
        }
    }
}

/// The trainer's `tanh` ([`tactile_trainer::nets::FastTanh`]) against `std`'s, which `core`
/// uses: within 1e-15 in `f64` and 3e-7 in `f32` over [-30, 30].
#[test]
fn fast_tanh_matches_std() {
    use tactile_trainer::nets::{fast_tanh_f32, fast_tanh_f64};
    let (mut worst64, mut worst32) = (0.0f64, 0.0f64);
    for i in -300_000..=300_000 {
        let x = f64::from(i) * 1e-4;
        worst64 = worst64.max((fast_tanh_f64(x) - x.tanh()).abs());
        let xf = x as f32;
        worst32 = worst32.max((f64::from(fast_tanh_f32(xf)) - f64::from(xf).tanh()).abs());
    }
    println!("fast tanh: largest error {worst64:.2e} (f64), {worst32:.2e} (f32)");
    assert!(worst64 < 1e-15, "{worst64}");
    assert!(worst32 < 3e-7, "{worst32}");
    // Odd, and exact at 0.
    assert_eq!(fast_tanh_f64(0.0), 0.0);
    assert_eq!(fast_tanh_f64(-0.3), -fast_tanh_f64(0.3));
}
