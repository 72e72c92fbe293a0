#!/usr/bin/env python3
"""The project's training step in JAX: the peer `tactile-bench peers` times ours against.

The same work as `tactile-train`'s step (trainer/src/train.rs, trainer/src/fused): encoder
19-19-12-6-3 and decoder 3-6-12-19-19 with hidden layers tanh(BN(W x + b)), the NL dynamics
9-15-3, batch normalisation in training mode (batch mean, biased variance, gradients through
both; running statistics updated with momentum 0.01) and eval mode for the tuples' latent
states, L_AER + L_MDS + L_CDP on the encoder and decoder, L_LFD with two chained predictions and
L_ID through the NJ inverse dynamics (the Jacobian W_out diag(1 - t^2) diag(s) W_hidden, the 3 x 3
system by its adjugate) on the dynamics network, two RMSProp optimizers, an exponentially
decaying learning rate, float32, one thread.

`tactile-bench peers` writes the initial parameters, running statistics and a run of batches
(drawn by our trainer) into a folder; this script reads them (numpy only), and prints one JSON
object: the losses and gradients of the first batch from the initial parameters (which the
bench compares with ours before timing anything), and milliseconds per iteration with
`jit` + `lax.scan` over the batches and with `jit` per step.

    python step_jax.py --data DIR --iterations N --runs R [--cpu K]
"""

import argparse
import json
import os
import sys
import time

# One CPU, as our trainer's one thread: XLA's CPU client otherwise spreads its work over every
# core (its thread flags do not stop it), so the process is pinned before JAX starts (`--cpu`;
# the threads it starts inherit the pinning).
if "--cpu" in sys.argv:
    os.sched_setaffinity(0, {int(sys.argv[sys.argv.index("--cpu") + 1])})
os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jax import lax  # noqa: E402

ENCODER = ["encoder.0", "encoder.1", "encoder.2", "encoder.3"]
DECODER = ["decoder.0", "decoder.1", "decoder.2", "decoder.3"]
DYNAMICS = ["dynamics_nl.hidden", "dynamics_nl.out"]


def load(folder):
    with open(os.path.join(folder, "manifest.json")) as f:
        man = json.load(f)
    blob = np.fromfile(os.path.join(folder, man["blob"]), dtype="<f4")

    def take(entries, lead=()):
        out = {}
        for e in entries:
            shape = tuple(lead) + tuple(e["shape"])
            size = int(np.prod(shape)) if shape else 1
            out[e["name"]] = jnp.asarray(blob[e["offset"]:e["offset"] + size].reshape(shape))
        return out

    params = take(man["params"])
    stats = take(man["stats"])
    batches = take(man["batches"]["fields"], (man["batches"]["count"],))
    return man["config"], params, stats, batches


def layer(p, s, name, x, hidden, train, cfg, updates):
    u = x @ p[name + ".weight"].T + p[name + ".bias"]
    if not hidden:
        return u, None
    rm, rv = name + ".bn.running_mean", name + ".bn.running_var"
    if train:
        n = x.shape[0]
        mean = u.mean(0)
        c = u - mean
        var = (c * c).mean(0)
        m = cfg["momentum"]
        updates[rm] = s[rm] * (1 - m) + lax.stop_gradient(mean) * m
        updates[rv] = s[rv] * (1 - m) + lax.stop_gradient(var) * (m * n / (n - 1))
    else:
        c = u - s[rm]
        var = s[rv]
    scale = p[name + ".bn.gamma"] / jnp.sqrt(var + cfg["eps"])
    return jnp.tanh(c * scale + p[name + ".bn.beta"]), scale


def mlp(p, s, names, x, train, cfg, updates):
    for k, name in enumerate(names):
        x, _ = layer(p, s, name, x, k + 1 < len(names), train, cfg, updates)
    return x


def ae_loss(p, s, b, cfg):
    n, w = cfg["n"], cfg["weights"]
    up = {}
    z = mlp(p, s, ENCODER, b["x"], True, cfg, up)
    z_ae = z[:n]
    recon = mlp(p, s, DECODER, z_ae, True, cfg, up)
    aer = ((recon - b["x"][:n]) ** 2).sum(1).mean()
    cdp = ((z_ae[:, 2] - b["p"]) ** 2).mean()
    za, zb = z[n:2 * n, :2], z[2 * n:, :2]
    d = jnp.sqrt(((za - zb) ** 2).sum(1) + cfg["norm_eps"])
    mds = ((d - b["g"]) ** 2).mean()
    total = w["aer"] * aer + w["mds"] * mds + w["cdp"] * cdp
    return total, (up, aer, mds, cdp)


def least_effort(bm, r, dt, beta):
    m = bm @ jnp.swapaxes(bm, 1, 2)
    lam = beta / (dt * dt)
    a = m[:, 0, 0] + lam
    bb = m[:, 0, 1]
    c = m[:, 0, 2]
    d = m[:, 1, 1] + lam
    e = m[:, 1, 2]
    f = m[:, 2, 2] + lam
    k11, k12, k13 = d * f - e * e, c * e - bb * f, bb * e - c * d
    k22, k23, k33 = a * f - c * c, bb * c - a * e, a * d - bb * bb
    det = a * k11 + bb * k12 + c * k13
    adj = jnp.stack(
        [
            jnp.stack([k11, k12, k13], 1),
            jnp.stack([k12, k22, k23], 1),
            jnp.stack([k13, k23, k33], 1),
        ],
        1,
    )
    y = jnp.einsum("nij,nj->ni", adj, r) / det[:, None]
    return jnp.einsum("nij,ni->nj", bm, y)


def dyn_loss(p, s, zt, b, cfg):
    n, w = cfg["n"], cfg["weights"]
    z0, z1, z2 = zt[:n], zt[n:2 * n], zt[2 * n:]
    dt = b["dt"]
    hid, out = DYNAMICS
    up = {}
    t, scale = layer(p, s, hid, jnp.concatenate([z0, b["a_prev"]], 1), True, True, cfg, up)
    wo, bo = p[out + ".weight"], p[out + ".bias"]
    z1h = z0 + (t @ wo.T + bo) * dt[:, None]
    # J_n = W_out diag(1 - t_n^2) diag(s) W_hidden.
    w_eff = p[hid + ".weight"] * scale[:, None]
    jac = jnp.einsum("ik,nk,kj->nij", wo, 1 - t * t, w_eff)
    jz, ja = jac[:, :, :3], jac[:, :, 3:]
    r = (z2 - 2 * z1 + z0) / dt[:, None]
    r = r - jnp.einsum("nij,nj->ni", jz, z1 - z0) + jnp.einsum("nij,nj->ni", ja, b["a_prev"])
    a_id = least_effort(ja, r, dt, cfg["beta"])
    s1 = dict(s, **up)
    t2, _ = layer(p, s1, hid, jnp.concatenate([z1h, b["a_t"]], 1), True, True, cfg, up)
    z2h = z1h + (t2 @ wo.T + bo) * dt[:, None]
    lfd = ((z1h - z1) ** 2).sum(1).mean() + ((z2h - z2) ** 2).sum(1).mean()
    norm = jnp.sqrt((a_id * a_id).sum(1, keepdims=True) + cfg["norm_eps"])
    ident = ((((a_id / norm) - b["a_t_unit"]) ** 2).sum(1) * b["id_weight"]).sum()
    total = w["lfd"] * lfd + w["id"] * ident
    return total, (up, lfd, ident)


def split(params):
    ae = {k: v for k, v in params.items() if not k.startswith("dynamics")}
    dyn = {k: v for k, v in params.items() if k.startswith("dynamics")}
    return ae, dyn


def losses_and_grads(params, stats, b, cfg):
    """Both totals' values and gradients, and the updated running statistics."""
    ae, dyn = split(params)
    (t_ae, (up, aer, mds, cdp)), g_ae = jax.value_and_grad(ae_loss, has_aux=True)(ae, stats, b, cfg)
    stats = dict(stats, **up)
    zt = mlp(lax.stop_gradient(ae), stats, ENCODER, b["xt"], False, cfg, {})
    (t_dyn, (up, lfd, ident)), g_dyn = jax.value_and_grad(dyn_loss, has_aux=True)(
        dyn, stats, zt, b, cfg
    )
    stats = dict(stats, **up)
    return (aer, mds, cdp, lfd, ident, t_ae, t_dyn), dict(g_ae, **g_dyn), stats


def make_step(cfg):
    lr0, lr1, total = cfg["learning_rate"], cfg["final_learning_rate"], cfg["iterations"]
    rho, eps = cfg["rmsprop_decay"], cfg["rmsprop_eps"]

    def step(carry, b):
        params, stats, sq, it = carry
        losses, grads, stats = losses_and_grads(params, stats, b, cfg)
        frac = jnp.minimum(it / max(total - 1, 1), 1.0)
        lr = lr0 * (lr1 / lr0) ** frac
        sq = {k: rho * sq[k] + (1 - rho) * grads[k] ** 2 for k in params}
        params = {k: params[k] - lr * grads[k] / (jnp.sqrt(sq[k]) + eps) for k in params}
        return (params, stats, sq, it + 1), losses[5] + losses[6]

    return step


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cpu", type=int, help="the one CPU to run on (pinned before JAX starts)")
    args = ap.parse_args()
    cfg, params, stats, batches = load(args.data)
    count = next(iter(batches.values())).shape[0]

    first = {k: v[0] for k, v in batches.items()}
    losses, grads, _ = jax.jit(lambda p, s, b: losses_and_grads(p, s, b, cfg))(params, stats, first)
    check = {
        "losses": [float(v) for v in losses],
        "grads": {k: np.asarray(v, dtype=np.float64).ravel().tolist() for k, v in grads.items()},
    }

    step = make_step(cfg)
    carry0 = (params, stats, {k: jnp.zeros_like(v) for k, v in params.items()}, jnp.float32(0))
    scan = jax.jit(lambda c, bs: lax.scan(step, c, bs))
    per_step = jax.jit(step)
    rounds = max(1, args.iterations // count)
    singles = [{n: v[k] for n, v in batches.items()} for k in range(count)]
    timings = {"scan": [], "step": []}
    # Compile both before timing.
    jax.block_until_ready(scan(carry0, batches))
    jax.block_until_ready(per_step(carry0, first))
    for _ in range(args.runs):
        c = carry0
        t0 = time.perf_counter()
        for _ in range(rounds):
            c, _ = scan(c, batches)
        jax.block_until_ready(c)
        timings["scan"].append((time.perf_counter() - t0) * 1e3 / (rounds * count))
        c = carry0
        t0 = time.perf_counter()
        for _ in range(rounds):
            for b in singles:
                c, _ = per_step(c, b)
        jax.block_until_ready(c)
        timings["step"].append((time.perf_counter() - t0) * 1e3 / (rounds * count))
    json.dump(
        {
            "peer": "jax",
            "version": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
            "iterations": rounds * count,
            "check": check,
            "ms_per_iteration": timings,
        },
        sys.stdout,
    )
    print()


if __name__ == "__main__":
    main()
