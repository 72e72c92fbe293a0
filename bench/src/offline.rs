//! Offline costs (issue 7, item 5): `tactile-train`'s milliseconds per iteration and peak memory,
//! the geodesic matrices' cost against the number of points, and `tactile-sim demos`' speed as a
//! multiple of real time. The two binaries run as child processes (their peak memory is theirs
//! alone, from `wait4`'s resource usage); the geodesics run in this process on the trainer's code.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{Context, bail};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use serde::Serialize;
use tactile_config::{SimConfig, SkinGeometry, TrainerConfig};
use tactile_hil_sim::skin::Skin;
use tactile_trainer::geodesic::{GeodesicParams, bin_distances};

use crate::stats::median;

/// How much of each to run.
#[derive(Debug, Clone)]
pub struct OfflineSettings {
    /// Where `tactile-train` and `tactile-sim` are.
    pub bin_dir: PathBuf,
    /// Training iterations per run.
    pub iterations: u64,
    /// Point counts of the geodesic matrices.
    pub geodesic_points: Vec<usize>,
    /// Demonstration scale and subset for `tactile-sim demos` (empty: all).
    pub demos_scale: f64,
    /// The demonstrations (empty: all 49).
    pub demos_only: Vec<u32>,
    /// Runs of each.
    pub runs: u32,
}

/// One child process's run.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ChildRun {
    /// Wall time (s), from start to exit.
    pub wall_s: f64,
    /// Peak resident memory (MB).
    pub peak_rss_mb: f64,
    /// What the run reports as its figure (ms per iteration; multiple of real time).
    pub figure: f64,
}

/// The trainer's runs.
#[derive(Debug, Clone, Serialize)]
pub struct TrainerCost {
    /// Iterations per run.
    pub iterations: u64,
    /// Each run.
    pub runs: Vec<ChildRun>,
    /// Median ms per iteration (the trainer's own figure, iterations only).
    pub ms_per_iteration: f64,
    /// Median peak memory (MB).
    pub peak_rss_mb: f64,
}

/// One geodesic matrix size.
#[derive(Debug, Clone, Serialize)]
pub struct GeodesicCost {
    /// Points.
    pub points: usize,
    /// Median seconds over the runs (one thread).
    pub seconds: f64,
    /// The matrix's memory (MB, `f32`).
    pub matrix_mb: f64,
}

/// The demonstrations' runs.
#[derive(Debug, Clone, Serialize)]
pub struct DemosCost {
    /// Scale of the set.
    pub scale: f64,
    /// Demonstrations run (empty: all).
    pub only: Vec<u32>,
    /// Each run (figure: simulated seconds over wall seconds of the whole process).
    pub runs: Vec<ChildRun>,
    /// Median multiple of real time.
    pub real_time_multiple: f64,
}

/// Everything offline.
#[derive(Debug, Clone, Serialize)]
pub struct OfflineResult {
    /// `tactile-train train`.
    pub trainer: TrainerCost,
    /// Geodesic matrices by size.
    pub geodesics: Vec<GeodesicCost>,
    /// Least-squares slope of log(seconds) on log(points): the cost grows as points^this.
    pub geodesic_exponent: f64,
    /// `tactile-sim demos`.
    pub demos: DemosCost,
}

/// Run all three.
pub fn run(set: &OfflineSettings, mut progress: impl FnMut(&str)) -> anyhow::Result<OfflineResult> {
    let dir = tempfile::tempdir().context("a temporary directory")?;
    progress("offline: trainer");
    let trainer = trainer(set, dir.path())?;
    progress("offline: geodesics");
    let geodesics = geodesics(&set.geodesic_points, set.runs)?;
    let geodesic_exponent = slope(
        &geodesics
            .iter()
            .map(|g| ((g.points as f64).ln(), g.seconds.ln()))
            .collect::<Vec<_>>(),
    );
    progress("offline: demonstrations");
    let demos = demos(set, dir.path())?;
    Ok(OfflineResult {
        trainer,
        geodesics,
        geodesic_exponent,
        demos,
    })
}

fn binary(dir: &Path, name: &str, package: &str) -> anyhow::Result<PathBuf> {
    let p = dir.join(name);
    if !p.is_file() {
        bail!(
            "{} not found; build it first: cargo build --release -p {package}",
            p.display()
        );
    }
    Ok(p)
}

/// Run `cmd` to its end: its stdout, wall time and peak RSS.
fn measure(mut cmd: Command) -> anyhow::Result<(String, f64, f64)> {
    let start = Instant::now();
    // Their per-iteration and per-demonstration log lines are not the figure: warnings only.
    if std::env::var_os("TACTILE_LOG").is_none() {
        cmd.env("TACTILE_LOG", "warn");
    }
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {cmd:?}"))?;
    let mut out = String::new();
    if let Some(mut s) = child.stdout.take() {
        s.read_to_string(&mut out)
            .context("reading the child's output")?;
    }
    let mut status = 0;
    // SAFETY: an all-zero rusage is valid; wait4 writes it and the status for our own child.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `child` is our child, not yet reaped (std reaps only in wait/try_wait).
    let rc = unsafe { libc::wait4(child.id() as libc::pid_t, &mut status, 0, &mut usage) };
    let wall = start.elapsed().as_secs_f64();
    if rc < 0 {
        bail!("wait4: {}", std::io::Error::last_os_error());
    }
    if !(libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0) {
        bail!("{cmd:?} failed (wait status {status}); its messages are above");
    }
    // ru_maxrss is in KiB on Linux.
    Ok((out, wall, usage.ru_maxrss as f64 * 1024.0 / 1e6))
}

fn trainer(set: &OfflineSettings, dir: &Path) -> anyhow::Result<TrainerCost> {
    let bin = binary(&set.bin_dir, "tactile-train", "tactile-trainer")?;
    // The trainer's criterion bench's recording and settings: ten demonstrations at scale 0.2,
    // 400-point geodesic bins (an iteration's cost does not depend on the recording's size).
    let rec = dir.join("demos.mcap");
    let bytes = tactile_hil_sim::cli::demos_recording(
        &SimConfig::default(),
        &[0, 3, 8, 15, 20, 24, 29, 33, 40, 46],
        0.2,
    )?;
    std::fs::write(&rec, bytes).with_context(|| format!("writing {}", rec.display()))?;
    let mut cfg = TrainerConfig::default();
    cfg.geodesic.bin_size = 400;
    cfg.data.split = [0.6, 0.2, 0.2];
    // One model per run: the figure is one training's cost (the candidates multiply it).
    cfg.training.candidates = 1;
    cfg.training.extra_candidates = 0;
    let cfg_path = dir.join("trainer.toml");
    std::fs::write(&cfg_path, tactile_config::to_toml(&cfg))?;
    let mut runs = Vec::new();
    for i in 0..set.runs {
        let mut cmd = Command::new(&bin);
        cmd.env("RAYON_NUM_THREADS", "1")
            .arg("--config")
            .arg(&cfg_path)
            .arg("train")
            .arg(&rec)
            .arg("--out")
            .arg(dir.join(format!("model{i}.safetensors")))
            .args(["--iterations", &set.iterations.to_string(), "--no-progress"]);
        let (out, wall, rss) = measure(cmd)?;
        // "OUT: N iterations x 1 candidate (N in this run, X ms per iteration, S s), model HASH"
        let ms = out
            .split(" ms per iteration")
            .next()
            .and_then(|s| s.rsplit(", ").next())
            .and_then(|s| s.trim().parse::<f64>().ok())
            .with_context(|| format!("no \"ms per iteration\" in tactile-train's output: {out}"))?;
        runs.push(ChildRun {
            wall_s: wall,
            peak_rss_mb: rss,
            figure: ms,
        });
    }
    Ok(TrainerCost {
        iterations: set.iterations,
        ms_per_iteration: median(runs.iter().map(|r| r.figure)),
        peak_rss_mb: median(runs.iter().map(|r| r.peak_rss_mb)),
        runs,
    })
}

fn geodesics(sizes: &[usize], runs: u32) -> anyhow::Result<Vec<GeodesicCost>> {
    // Contact points as the trainer sees them: points of the BioTac's skin, off the nail, drawn
    // at random (seeded), each size a prefix of the same draw.
    let skin = Skin::new(SkinGeometry::Biotac);
    let mut points: Vec<[f64; 3]> = skin
        .points()
        .iter()
        .filter(|p| !p.nail)
        .map(|p| [p.position.x, p.position.y, p.position.z])
        .collect();
    points.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(7));
    let params = GeodesicParams {
        threads: 1,
        ..GeodesicParams::default()
    };
    let mut out = Vec::new();
    for &n in sizes {
        if n > points.len() {
            bail!(
                "{n} geodesic points asked for; the skin has {} off the nail",
                points.len()
            );
        }
        let indices: Vec<usize> = (0..n).collect();
        let mut times = Vec::new();
        for _ in 0..runs {
            let start = Instant::now();
            let bin = bin_distances(&points, &indices, &params)?;
            times.push(start.elapsed().as_secs_f64());
            std::hint::black_box(bin);
        }
        out.push(GeodesicCost {
            points: n,
            seconds: median(times.into_iter()),
            matrix_mb: (n * n * 4) as f64 / 1e6,
        });
    }
    Ok(out)
}

fn demos(set: &OfflineSettings, dir: &Path) -> anyhow::Result<DemosCost> {
    let bin = binary(&set.bin_dir, "tactile-sim", "tactile-hil-sim")?;
    let mut runs = Vec::new();
    for _ in 0..set.runs {
        let mut cmd = Command::new(&bin);
        cmd.arg("demos")
            .arg("--out")
            .arg(dir.join("bench-demos.mcap"))
            .args(["--scale", &set.demos_scale.to_string()]);
        if !set.demos_only.is_empty() {
            let only: Vec<String> = set.demos_only.iter().map(u32::to_string).collect();
            cmd.args(["--only", &only.join(",")]);
        }
        let (out, wall, rss) = measure(cmd)?;
        // "... X s simulated in Y s (Zx real time) ..."
        let simulated = out
            .split(" s simulated")
            .next()
            .and_then(|s| s.rsplit([' ', ',']).next())
            .and_then(|s| s.parse::<f64>().ok())
            .with_context(|| format!("no \"s simulated\" in tactile-sim's output: {out}"))?;
        runs.push(ChildRun {
            wall_s: wall,
            peak_rss_mb: rss,
            figure: simulated / wall,
        });
    }
    Ok(DemosCost {
        scale: set.demos_scale,
        only: set.demos_only.clone(),
        real_time_multiple: median(runs.iter().map(|r| r.figure)),
        runs,
    })
}

/// Least-squares slope of `y` on `x`; NaN with fewer than two distinct `x`.
pub fn slope(xy: &[(f64, f64)]) -> f64 {
    let n = xy.len() as f64;
    let (mx, my) = (
        xy.iter().map(|p| p.0).sum::<f64>() / n,
        xy.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxx: f64 = xy.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = xy.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx > 0.0 { sxy / sxx } else { f64::NAN }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_of_a_power_law_is_its_exponent() {
        let xy: Vec<(f64, f64)> = [100.0f64, 200.0, 400.0, 800.0]
            .iter()
            .map(|n| (n.ln(), (3e-7 * n.powf(2.2)).ln()))
            .collect();
        assert!((slope(&xy) - 2.2).abs() < 1e-9);
        assert!(slope(&[(1.0, 1.0)]).is_nan());
    }
}
