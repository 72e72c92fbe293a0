//! Our training step against the same step in JAX, in one invocation (issue 18, item 1).
//!
//! `tactile-bench peers` prepares a small simulated recording, makes a trainer with the default
//! settings (NL dynamics, NJ inverse dynamics, batch 128, `f32`, the fused step) and writes what
//! a peer needs into a folder: the initial parameters and running statistics, and 64 batches as
//! our trainer draws them (`manifest.json` and one little-endian `f32` blob). The peer
//! (`bench/peers/step_jax.py`, run in a Python environment this command creates with pip)
//! prints the losses and gradients of the first batch from the initial parameters; they are
//! compared with ours before anything is timed, so the comparison is of the same work. Then our
//! step and the peer's (`jit` + `lax.scan` over the batches, and `jit` per step) are timed in
//! alternating runs, each pinned to the same one CPU (the last): ours is one thread, and XLA's
//! CPU client otherwise runs its work on every core (1.7 cores here, whatever its thread flags).
//! Our step is timed twice: as training runs it (drawing each iteration's batches), and on the
//! same 64 batches the peer is given, drawn beforehand (the like-for-like figure).
//!
//! PyTorch is not a peer here: PyPI's Linux wheel of `torch` pulls in the CUDA libraries (about
//! 3 GB), and the CPU-only wheels live on PyTorch's own index, which this machine cannot reach.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use tactile_config::{SimConfig, TrainerConfig};
use tactile_trainer::nets::BatchNormConfig;
use tactile_trainer::pipeline::prepare;
use tactile_trainer::train::{Batch, Gradients, Losses, Trainer, TrainingData};

use crate::stats::median;

/// The peer's source, written next to its data (so the bench runs from any directory).
const JAX_STEP: &str = include_str!("../peers/step_jax.py");
/// The JAX release the environment is made with (`jax[cpu]`), for results that can be repeated.
const JAX_VERSION: &str = "0.10.2";
/// Batches handed to the peer (one `lax.scan` runs over all of them).
const BATCHES: u64 = 64;
/// Demonstrations of the small recording (as the trainer's criterion benchmark).
const DEMOS: [u32; 10] = [0, 3, 8, 15, 20, 24, 29, 33, 40, 46];
/// Agreement required of each gradient: within this fraction of the larger of the tensor's
/// largest value and [`FLOOR`] times the step's largest gradient (single precision on both
/// sides, summed in different orders).
const TOLERANCE: f64 = 2e-3;
/// See [`TOLERANCE`].
const FLOOR: f64 = 1e-2;

/// What to run.
#[derive(Debug, Clone)]
pub struct PeersSettings {
    /// Iterations per timed run.
    pub iterations: u64,
    /// Timed runs of each.
    pub runs: u32,
    /// The Python environment (created with `python3 -m venv` and pip when it has no JAX).
    pub venv: PathBuf,
    /// A Python interpreter that has JAX, used instead of the environment.
    pub python: Option<PathBuf>,
}

/// The comparison.
#[derive(Debug, Clone, Serialize)]
pub struct PeersResult {
    /// Iterations per timed run.
    pub iterations: u64,
    /// Batch size.
    pub batch_size: u32,
    /// The one CPU both ran on.
    pub cpu: u16,
    /// Our iteration's ms (drawing its batches, as training runs), per run.
    pub ours_ms: Vec<f64>,
    /// Our step's ms on the peer's batches, drawn beforehand, per run.
    pub ours_step_ms: Vec<f64>,
    /// The peers' ms per iteration, per run.
    pub peers: Vec<PeerTiming>,
    /// The check before timing.
    pub check: PeerCheck,
}

/// One peer's timings.
#[derive(Debug, Clone, Serialize)]
pub struct PeerTiming {
    /// `jax lax.scan` or `jax jit per step`.
    pub name: String,
    /// Its version.
    pub version: String,
    /// Ms per iteration, per run.
    pub ms: Vec<f64>,
}

/// How closely the peer's losses and gradients match ours on the first batch.
#[derive(Debug, Clone, Serialize)]
pub struct PeerCheck {
    /// Our seven losses (`L_AER`, `L_MDS`, `L_CDP`, `L_LFD`, `L_ID`, `L_totalAE`,
    /// `L_totalDyn`).
    pub ours: [f64; 7],
    /// The peer's.
    pub peer: [f64; 7],
    /// The largest relative difference of a loss.
    pub worst_loss: f64,
    /// The largest difference of a gradient, as a fraction of its tensor's scale (the larger
    /// of its largest value and 1 % of the step's largest gradient).
    pub worst_gradient: f64,
    /// The tensor of `worst_gradient`.
    pub worst_tensor: String,
    /// Gradients compared (values).
    pub values: usize,
    /// The tolerance both worsts are within.
    pub tolerance: f64,
}

#[derive(Debug, Deserialize)]
struct PeerOutput {
    version: String,
    check: PeerChecked,
    ms_per_iteration: PeerMs,
}

#[derive(Debug, Deserialize)]
struct PeerChecked {
    losses: [f64; 7],
    grads: std::collections::HashMap<String, Vec<f64>>,
}

#[derive(Debug, Deserialize)]
struct PeerMs {
    scan: Vec<f64>,
    step: Vec<f64>,
}

/// Run the comparison.
///
/// # Errors
///
/// The recording, the Python environment or the peer failing, or the peer computing other
/// losses or gradients than ours (then nothing is timed).
pub fn run(set: &PeersSettings, progress: impl Fn(&str)) -> anyhow::Result<PeersResult> {
    progress("peers: a small recording and the default trainer");
    let dir = tempfile::tempdir().context("a temporary folder")?;
    let bytes = tactile_hil_sim::cli::demos_recording(&SimConfig::default(), &DEMOS, 0.2)?;
    let rec = dir.path().join("demos.mcap");
    std::fs::write(&rec, bytes).with_context(|| format!("writing {}", rec.display()))?;
    let mut cfg = TrainerConfig::default();
    cfg.geodesic.bin_size = 400;
    cfg.data.split = [0.6, 0.2, 0.2];
    let prep = prepare(&rec, &cfg, None)?;
    let trainer = Trainer::new(&cfg.training)?;
    let data_dir = dir.path().join("peer");
    // The batches the peer is given and our step alone is timed on.
    let batches: Vec<Batch> = (0..BATCHES)
        .map(|k| trainer.draw_at(&prep.data, k))
        .collect();
    write_peer_data(&data_dir, &trainer, &batches, &cfg)?;
    let script = dir.path().join("step_jax.py");
    std::fs::write(&script, JAX_STEP).context("writing the peer's script")?;
    let (losses, grads) = Trainer::new(&cfg.training)?.gradients(&prep.data)?;

    let cpu = crate::jitter::cpus().saturating_sub(1);
    let python = match &set.python {
        Some(py) if has_jax(py) => py.clone(),
        Some(py) => bail!(
            "{} cannot import jax and numpy: `{} -m pip install jax[cpu]=={JAX_VERSION}`, or leave \
             out --python to have an environment made",
            py.display(),
            py.display()
        ),
        None => ensure_venv(&set.venv, &progress)?,
    };
    let mut ours_ms = Vec::new();
    let mut ours_step_ms = Vec::new();
    let (mut scan, mut step) = (Vec::new(), Vec::new());
    let mut version = String::new();
    let mut check = None;
    for r in 0..set.runs {
        progress(&format!("peers: run {} of {}: ours", r + 1, set.runs));
        let (full, alone) = time_ours(&cfg, &prep.data, &batches, set.iterations, cpu)?;
        ours_ms.push(full);
        ours_step_ms.push(alone);
        progress(&format!("peers: run {} of {}: jax", r + 1, set.runs));
        let out = run_peer(&python, &script, &data_dir, set.iterations, cpu)?;
        if check.is_none() {
            let c = compare(&losses, &grads, &out.check)?;
            progress(&format!(
                "peers: the same work: losses within {:.1e}, gradients within {:.1e} (of {:.0e} allowed)",
                c.worst_loss, c.worst_gradient, c.tolerance
            ));
            check = Some(c);
        }
        version = out.version;
        scan.extend(out.ms_per_iteration.scan);
        step.extend(out.ms_per_iteration.step);
    }
    Ok(PeersResult {
        iterations: set.iterations,
        batch_size: cfg.training.batch_size,
        cpu,
        ours_ms,
        ours_step_ms,
        peers: vec![
            PeerTiming {
                name: "jax jit + lax.scan".into(),
                version: version.clone(),
                ms: scan,
            },
            PeerTiming {
                name: "jax jit per step".into(),
                version,
                ms: step,
            },
        ],
        check: check.context("no run")?,
    })
}

impl PeersResult {
    /// The table: ms per iteration (median of runs and the range) and our ratio to each peer.
    pub fn table(&self) -> String {
        let ours = median(self.ours_step_ms.iter().copied());
        let range = |v: &[f64]| {
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            format!("{lo:.3}-{hi:.3}")
        };
        let mut s = format!(
            "\ntraining step, batch {}, f32, each on CPU {} alone ({} iterations per run; ms per iteration)\n",
            self.batch_size, self.cpu, self.iterations
        );
        s += &format!(
            "  {:<28} {:>8} {:>14} {:>12}\n",
            "", "median", "runs", "ours / it"
        );
        s += &format!(
            "  {:<28} {:>8.3} {:>14} {:>12}\n",
            "tactile-train (fused) step",
            ours,
            range(&self.ours_step_ms),
            "1.00"
        );
        s += &format!(
            "  {:<28} {:>8.3} {:>14} {:>12.2}\n",
            "  the same, drawing batches",
            median(self.ours_ms.iter().copied()),
            range(&self.ours_ms),
            ours / median(self.ours_ms.iter().copied())
        );
        for p in &self.peers {
            let m = median(p.ms.iter().copied());
            s += &format!(
                "  {:<28} {:>8.3} {:>14} {:>12.2}\n",
                format!("{} {}", p.name, p.version),
                m,
                range(&p.ms),
                ours / m
            );
        }
        let c = &self.check;
        s += &format!(
            "  the same work: losses within {:.1e}, {} gradient values within {:.1e} of their scale \
             (worst {}; allowed {:.0e})\n",
            c.worst_loss, c.values, c.worst_gradient, c.worst_tensor, c.tolerance
        );
        s
    }
}

/// Our ms per iteration over `iterations` steps of a fresh trainer, on a thread pinned to
/// `cpu`: drawing the batches as training does, and on `batches` drawn beforehand (cycled, as
/// the peer's).
fn time_ours(
    cfg: &TrainerConfig,
    data: &TrainingData,
    batches: &[Batch],
    iterations: u64,
    cpu: u16,
) -> anyhow::Result<(f64, f64)> {
    std::thread::scope(|s| {
        s.spawn(|| {
            tactile_daemon::system::pin_to_cpu(cpu).map_err(anyhow::Error::msg)?;
            let per = |d: std::time::Duration| d.as_secs_f64() * 1e3 / iterations.max(1) as f64;
            let mut t = Trainer::new(&cfg.training)?;
            // A few steps first, as the peer's are compiled before timing.
            for _ in 0..10 {
                t.step(data)?;
            }
            let started = Instant::now();
            for _ in 0..iterations {
                t.step(data)?;
            }
            let full = per(started.elapsed());
            let mut t = Trainer::new(&cfg.training)?;
            for b in batches.iter().take(10) {
                t.step_on(b)?;
            }
            let started = Instant::now();
            for b in batches.iter().cycle().take(iterations as usize) {
                t.step_on(b)?;
            }
            Ok((full, per(started.elapsed())))
        })
        .join()
        .map_err(|_| anyhow::anyhow!("the timing thread panicked"))?
    })
}

/// Whether `python` can import JAX and numpy.
fn has_jax(python: &Path) -> bool {
    Command::new(python)
        .args(["-c", "import jax, numpy"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The environment's Python, made (`python3 -m venv`, `pip install jax[cpu]`) when it has no JAX.
fn ensure_venv(venv: &Path, progress: &impl Fn(&str)) -> anyhow::Result<PathBuf> {
    let python = venv.join("bin").join("python");
    if has_jax(&python) {
        return Ok(python);
    }
    progress(&format!(
        "peers: creating the Python environment {} with jax[cpu]=={JAX_VERSION} (pip, about 600 MB)",
        venv.display()
    ));
    let status = Command::new("python3")
        .args(["-m", "venv"])
        .arg(venv)
        .status()
        .context("running python3 -m venv (is Python 3 installed?)")?;
    if !status.success() {
        bail!(
            "python3 -m venv {} failed ({status}); install Python 3 with venv (Debian: python3-venv)",
            venv.display()
        );
    }
    let status = Command::new(venv.join("bin").join("pip"))
        .args(["install", "--quiet", &format!("jax[cpu]=={JAX_VERSION}")])
        .status()
        .context("running pip")?;
    if !status.success() || !has_jax(&python) {
        bail!(
            "pip could not install jax[cpu]=={JAX_VERSION} into {} ({status}); it needs PyPI",
            venv.display()
        );
    }
    Ok(python)
}

fn run_peer(
    python: &Path,
    script: &Path,
    data: &Path,
    iterations: u64,
    cpu: u16,
) -> anyhow::Result<PeerOutput> {
    let out = Command::new(python)
        .arg(script)
        .arg("--data")
        .arg(data)
        .args(["--iterations", &iterations.to_string(), "--runs", "1"])
        .args(["--cpu", &cpu.to_string()])
        .stderr(Stdio::inherit())
        .output()
        .with_context(|| format!("running {}", script.display()))?;
    if !out.status.success() {
        bail!("the JAX peer failed ({})", out.status);
    }
    serde_json::from_slice(&out.stdout).context("reading the JAX peer's output")
}

/// The peer's losses and gradients against ours; an error if they are not the same work.
fn compare(losses: &Losses, grads: &Gradients, peer: &PeerChecked) -> anyhow::Result<PeerCheck> {
    let ours = [
        losses.aer,
        losses.mds,
        losses.cdp,
        losses.lfd,
        losses.id,
        losses.total_ae,
        losses.total_dyn,
    ];
    let worst_loss = ours
        .iter()
        .zip(&peer.losses)
        .map(|(a, b)| (a - b).abs() / a.abs().max(b.abs()).max(1e-12))
        .fold(0.0, f64::max);
    let largest = grads
        .iter()
        .flat_map(|(_, g)| g.iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let (mut worst, mut worst_tensor, mut values) = (0.0f64, String::new(), 0);
    for (name, g) in grads {
        let Some(p) = peer.grads.get(name) else {
            bail!("the peer computed no gradient of {name}");
        };
        if p.len() != g.len() {
            bail!(
                "the peer's gradient of {name} has {} values, ours {}",
                p.len(),
                g.len()
            );
        }
        let scale = g
            .iter()
            .chain(p)
            .fold(FLOOR * largest, |m, v| m.max(v.abs()));
        for (a, b) in g.iter().zip(p) {
            let e = (a - b).abs() / scale;
            if e > worst {
                worst = e;
                worst_tensor.clone_from(name);
            }
        }
        values += g.len();
    }
    if peer.grads.len() != grads.len() {
        bail!(
            "the peer computed {} gradients, we {}: not the same networks",
            peer.grads.len(),
            grads.len()
        );
    }
    let check = PeerCheck {
        ours,
        peer: peer.losses,
        worst_loss,
        worst_gradient: worst,
        worst_tensor,
        values,
        tolerance: TOLERANCE,
    };
    if worst_loss > TOLERANCE || worst > TOLERANCE {
        bail!(
            "the JAX peer does not compute our step (losses within {worst_loss:.1e}, gradient of {} \
             within {worst:.1e}; {TOLERANCE:.0e} allowed): nothing timed\n  ours: {:?}\n  peer: {:?}",
            check.worst_tensor,
            check.ours,
            check.peer
        );
    }
    Ok(check)
}

/// The step's settings as the peer reads them.
fn peer_config(cfg: &TrainerConfig) -> serde_json::Value {
    let t = &cfg.training;
    let bn = BatchNormConfig::default();
    serde_json::json!({
        "n": t.batch_size,
        "weights": t.weights,
        "beta": t.beta,
        "eps": bn.eps,
        "momentum": bn.momentum,
        "learning_rate": t.learning_rate,
        "final_learning_rate": t.final_learning_rate,
        "iterations": t.iterations,
        "rmsprop_decay": t.rmsprop_decay,
        "rmsprop_eps": tactile_trainer::fused::RMSPROP_EPS,
        "norm_eps": tactile_trainer::fused::NORM_EPS,
    })
}

/// A batch field: its name, shape per batch, and where it is in a [`Batch`].
type Field = (&'static str, Vec<usize>, fn(&Batch) -> &Vec<f64>);

/// The peer's folder: `manifest.json` (settings, and where each tensor is in the blob) and
/// `data.bin` (every value as little-endian `f32`).
fn write_peer_data(
    dir: &Path,
    trainer: &Trainer,
    batches: &[Batch],
    cfg: &TrainerConfig,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut blob: Vec<f32> = Vec::new();
    let mut put = |name: &str, shape: Vec<usize>, values: &[f64]| {
        let entry = serde_json::json!({ "name": name, "shape": shape, "offset": blob.len() });
        #[allow(clippy::cast_possible_truncation, reason = "the peer's data is f32")]
        blob.extend(values.iter().map(|&v| v as f32));
        entry
    };
    let params: Vec<_> = trainer
        .parameters()?
        .into_iter()
        .map(|(name, shape, v)| put(&name, shape, &v))
        .collect();
    let mut stats = Vec::new();
    for (name, v) in trainer.running_statistics()? {
        stats.push(put(&name, vec![v.len()], &v));
    }
    let n = cfg.training.batch_size as usize;
    let e = tactile_core::N_ELECTRODES;
    let a = tactile_core::ACTION_DIM;
    let fields: Vec<Field> = vec![
        ("x", vec![3 * n, e], |b| &b.x),
        ("xt", vec![3 * n, e], |b| &b.x_tuples),
        ("p", vec![n], |b| &b.p),
        ("g", vec![n], |b| &b.g),
        ("a_prev", vec![n, a], |b| &b.a_prev),
        ("a_t", vec![n, a], |b| &b.a_t),
        ("a_t_unit", vec![n, a], |b| &b.a_t_unit),
        ("id_weight", vec![n], |b| &b.id_weight),
        ("dt", vec![n], |b| &b.dt),
    ];
    let mut field_entries = Vec::new();
    for (name, shape, get) in fields {
        let all: Vec<f64> = batches
            .iter()
            .flat_map(|b| get(b).iter().copied())
            .collect();
        let size: usize = shape.iter().product();
        if all.len() != size * batches.len() {
            bail!(
                "batch field {name}: {} values, expected {}",
                all.len(),
                size * batches.len()
            );
        }
        field_entries.push(put(name, shape, &all));
    }
    let manifest = serde_json::json!({
        "blob": "data.bin",
        "config": peer_config(cfg),
        "params": params,
        "stats": stats,
        "batches": { "count": batches.len(), "fields": field_entries },
    });
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_vec_pretty(&manifest)?,
    )
    .context("writing the peer's manifest")?;
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(dir.join("data.bin")).context("writing the peer's data")?,
    );
    for v in &blob {
        f.write_all(&v.to_le_bytes())?;
    }
    f.flush()?;
    Ok(())
}
