//! From a recording file to a model file: read and check the recording, preprocess, estimate
//! contact points, compute geodesic bins, train with checkpoints and a progress bar, export.
//!
//! The model file is written only when training has finished, atomically
//! ([`crate::files::write_atomic`]): a failed, diverged or interrupted run never leaves a
//! partial model under the output name. An interrupted run (Ctrl-C, SIGTERM) writes a
//! checkpoint first, and `--resume` continues it exactly.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, bail};
use sha2::{Digest, Sha256};
use tactile_config::TrainerConfig;
use tactile_core::dynamics::Method;
use tactile_core::model::{Model, ModelMeta, ServoFromData};
use tactile_recording::Recording;

use crate::contact::SkinModel;
use crate::geodesic::{GeodesicParams, bin_geodesics};
use crate::preprocess::{Dataset, preprocess};
use crate::train::{Losses, Trainer, TrainingData};

/// A recording made ready for training and evaluation.
#[derive(Debug)]
pub struct Prepared {
    /// The preprocessed samples, segments and tuples.
    pub dataset: Dataset,
    /// Batches' sources, normalisation and geodesic bins.
    pub data: TrainingData,
    /// SHA-256 (hex, first 16 digits) of the recording file.
    pub fingerprint: String,
    /// Estimated contact points of the samples in contact (sample index, point).
    pub contact_points: Vec<(usize, [f64; 3])>,
    /// The places on the skin `(u, v)` of [`Prepared::contact_points`], when the recording
    /// carries the skin's coordinates (`skin.coordinates`; [`crate::place_map`]).
    pub places: crate::place_map::Places,
    /// The sensor's name (`skin.geometry`).
    pub sensor: String,
}

/// Read `recording` and prepare it with `cfg`: preprocessing, contact estimation from the
/// electrodes, geodesic bins.
///
/// # Errors
///
/// A missing, damaged (truncated) or wrong-schema recording, one without the sensor geometry
/// or (with `sensor`) of another sensor than `sensor`,
/// an empty split, too few contact points for one geodesic bin; each names the file and what to
/// do.
pub fn prepare(
    recording: &Path,
    cfg: &TrainerConfig,
    sensor: Option<&tactile_sensor::Sensor>,
) -> anyhow::Result<Prepared> {
    let bytes = std::fs::read(recording)
        .with_context(|| format!("reading the recording {}", recording.display()))?;
    let fingerprint = hex::encode(&Sha256::digest(&bytes)[..8]);
    let rec = Recording::from_bytes(&bytes)
        .with_context(|| format!("reading the recording {}", recording.display()))?;
    if let Some(d) = &rec.damage {
        bail!(
            "recording {} is damaged from byte {} ({}): training refuses a damaged recording; \
             record it again (tactile-sim demos, tactile-train record), or see what is left \
             with `tactile-train prepare`",
            recording.display(),
            d.offset,
            d.reason
        );
    }
    if let Some(sensor) = sensor {
        sensor
            .check_recording(&rec.header.extra, &recording.display().to_string())
            .map_err(anyhow::Error::msg)?;
    }
    let dataset = preprocess(&rec, &cfg.data)
        .with_context(|| format!("preprocessing {}", recording.display()))?;
    let skin = SkinModel::from_header(&rec.header)
        .with_context(|| format!("the sensor geometry of {}", recording.display()))?;
    let estimates = skin.estimate_all(&dataset.samples);
    let contact_points: Vec<(usize, [f64; 3])> = dataset
        .samples
        .iter()
        .zip(&estimates)
        .enumerate()
        .filter_map(|(i, (s, e))| match (s.segment, e) {
            (Some(_), Some(p)) => Some((i, *p)),
            _ => None,
        })
        .collect();
    let places = crate::place_map::demonstrated_places(&skin, &dataset, &contact_points);
    let points: Vec<[f64; 3]> = contact_points.iter().map(|(_, p)| *p).collect();
    let params = GeodesicParams::from(&cfg.geodesic);
    let mut bins = bin_geodesics(&points, &params, cfg.data.seed).with_context(|| {
        format!(
            "geodesics of the {} contact points of {} (geodesic.bin_size = {})",
            points.len(),
            recording.display(),
            params.bin_size
        )
    })?;
    for bin in &mut bins {
        for i in &mut bin.indices {
            *i = contact_points[*i].0;
        }
    }
    let data = TrainingData::new(
        &dataset,
        bins,
        &cfg.training,
        f64::from(tactile_ipc::TACTILE_RATE_HZ),
    )
    .with_context(|| format!("training data from {}", recording.display()))?;
    Ok(Prepared {
        dataset,
        data,
        fingerprint,
        contact_points,
        places,
        sensor: skin.geometry().to_owned(),
    })
}

/// How a training run is driven.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Where the model goes.
    pub out: PathBuf,
    /// Checkpoint file (default: `<out>.ckpt`).
    pub checkpoint: PathBuf,
    /// Continue from the checkpoint.
    pub resume: bool,
    /// Losses as JSON lines, every `log_every` iterations.
    pub metrics: Option<PathBuf>,
    /// Iterations between metric lines.
    pub log_every: u64,
    /// Show a progress bar (else a log line every 10 %).
    pub progress: bool,
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Iterations at the end.
    pub iterations: u64,
    /// Running losses at the end.
    pub losses: Losses,
    /// Wall time of the iterations this process ran (s).
    pub seconds: f64,
    /// Iterations this process ran.
    pub ran: u64,
    /// The model's content hash.
    pub model_hash: String,
    /// The model.
    pub model: Model,
}

/// One line of the metrics file.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct MetricLine {
    /// Iteration.
    pub iteration: u64,
    /// Running losses (exponential average over about 100 iterations).
    pub losses: Losses,
}

/// Continue from the checkpoint of `opts` (`--resume`), which must exist.
fn resume(trainer: &mut Trainer, prep: &Prepared, opts: &RunOptions) -> anyhow::Result<()> {
    if !opts.checkpoint.exists() {
        bail!(
            "--resume: no checkpoint {} to resume from",
            opts.checkpoint.display()
        );
    }
    trainer.load_checkpoint(&opts.checkpoint, &prep.fingerprint)?;
    tracing::info!(
        iteration = trainer.iteration(),
        checkpoint = %opts.checkpoint.display(),
        "resumed"
    );
    Ok(())
}

/// The metrics file (`--metrics`), appended to when resuming.
fn open_metrics(opts: &RunOptions) -> anyhow::Result<Option<std::io::BufWriter<std::fs::File>>> {
    let Some(p) = &opts.metrics else {
        return Ok(None);
    };
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(opts.resume)
        .write(true)
        .truncate(!opts.resume)
        .open(p)
        .with_context(|| format!("opening the metrics file {}", p.display()))?;
    Ok(Some(std::io::BufWriter::new(file)))
}

/// The progress bar of a run of `total` iterations, at `at`.
fn progress_bar(total: u64, at: u64) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} ({per_sec}, eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_position(at);
    bar
}

/// Iteration `it`'s running losses on the bar (every 50), or in the log (every tenth of the run)
/// without one.
fn show_progress(bar: Option<&indicatif::ProgressBar>, it: u64, total: u64, avg: &Losses) {
    if let Some(b) = bar {
        if it.is_multiple_of(50) || it == total {
            b.set_position(it);
            b.set_message(format!(
                "AER {:.3} MDS {:.2e} CDP {:.2e} LFD {:.2e} ID {:.3}",
                avg.aer, avg.mds, avg.cdp, avg.lfd, avg.id
            ));
        }
    } else if total >= 10 && it.is_multiple_of(total / 10) {
        tracing::info!(
            iteration = it,
            aer = avg.aer,
            mds = avg.mds,
            cdp = avg.cdp,
            lfd = avg.lfd,
            id = avg.id,
            "training"
        );
    }
}

/// The error of a training step that failed (diverged), saying what was kept.
fn diverged(
    e: anyhow::Error,
    opts: &RunOptions,
    bar: Option<&indicatif::ProgressBar>,
) -> anyhow::Error {
    if let Some(b) = bar {
        b.abandon_with_message("diverged");
    }
    let kept = if opts.checkpoint.exists() {
        format!("the last checkpoint {} is kept", opts.checkpoint.display())
    } else {
        "no checkpoint was written yet".to_owned()
    };
    e.context(format!(
        "training stopped, no model written to {}; {kept}",
        opts.out.display()
    ))
}

/// One line of the metrics file.
fn write_metric(m: &mut impl std::io::Write, iteration: u64, losses: Losses) -> anyhow::Result<()> {
    serde_json::to_writer(&mut *m, &MetricLine { iteration, losses })?;
    m.write_all(b"\n")?;
    Ok(())
}

/// Train on `prep` with `cfg` and write the model to `opts.out`. `stop` ends the run early
/// (a checkpoint is written, no model).
pub fn train(
    prep: &Prepared,
    cfg: &TrainerConfig,
    opts: &RunOptions,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<Option<RunSummary>> {
    let t = &cfg.training;
    let mut trainer = Trainer::new(t)?;
    if opts.resume {
        resume(&mut trainer, prep, opts)?;
    }
    let mut metrics = open_metrics(opts)?;
    let total = t.iterations;
    let bar = opts
        .progress
        .then(|| progress_bar(total, trainer.iteration()));
    let start_iteration = trainer.iteration();
    let started = Instant::now();
    let mut running: Option<Losses> = None;
    while trainer.iteration() < total {
        if stop.load(Ordering::Relaxed) {
            trainer.save_checkpoint(&opts.checkpoint, &prep.fingerprint)?;
            if let Some(b) = &bar {
                b.abandon_with_message("interrupted");
            }
            eprintln!(
                "tactile-train: interrupted at iteration {}; checkpoint {} written, no model; \
                 continue with --resume",
                trainer.iteration(),
                opts.checkpoint.display()
            );
            return Ok(None);
        }
        let losses = match trainer.step(&prep.data) {
            Ok(l) => l,
            Err(e) => return Err(diverged(e, opts, bar.as_ref())),
        };
        let avg = match running {
            None => losses,
            Some(r) => r.blend(&losses, 0.01),
        };
        running = Some(avg);
        let it = trainer.iteration();
        if let Some(m) = &mut metrics
            && (it % opts.log_every.max(1) == 0 || it == total)
        {
            write_metric(m, it, avg)?;
        }
        show_progress(bar.as_ref(), it, total, &avg);
        if t.checkpoint_every > 0 && it % t.checkpoint_every == 0 && it < total {
            trainer.save_checkpoint(&opts.checkpoint, &prep.fingerprint)?;
            // What the checkpoint holds, the metrics file shows (for `tail -f` too).
            if let Some(m) = &mut metrics {
                m.flush()?;
            }
        }
    }
    if let Some(m) = &mut metrics {
        m.flush()?;
    }
    let seconds = started.elapsed().as_secs_f64();
    if let Some(b) = &bar {
        b.finish();
    }
    let meta = model_meta(cfg, prep);
    let mut model = trainer.export(&prep.data, meta)?;
    model.places = crate::place_map::fit(&model, prep);
    let bytes = model.to_safetensors()?;
    crate::files::write_atomic(&opts.out, &bytes)?;
    trainer.save_checkpoint(&opts.checkpoint, &prep.fingerprint)?;
    Ok(Some(RunSummary {
        iterations: trainer.iteration(),
        losses: running.unwrap_or_default(),
        seconds,
        ran: trainer.iteration() - start_iteration,
        model_hash: model.content_hash_hex(),
        model,
    }))
}

/// The model's metadata from the configuration and the servo settings derived from the
/// prepared demonstrations ([`crate::servo_settings`]; the latent range and `ng_alpha` are
/// filled in by [`Trainer::export`]).
pub fn model_meta(cfg: &TrainerConfig, prep: &Prepared) -> ModelMeta {
    let t = &cfg.training;
    let fingerprint = &prep.fingerprint;
    let servo = crate::servo_settings::derive(&prep.dataset).map(|d| ServoFromData {
        action_scale: d.action_scale,
        source: d.describe(),
    });
    ModelMeta {
        inverse_dynamics: Method::from(t.inverse_dynamics),
        sample_rate_hz: f64::from(tactile_ipc::TACTILE_RATE_HZ),
        step_samples: cfg.data.servo_step_samples,
        beta: t.beta,
        ng_alpha: 1.0,
        contact_threshold: cfg.data.contact_threshold,
        latent_min: [0.0; 3],
        latent_max: [0.0; 3],
        description: format!(
            "tactile-train {}: {} dynamics, {} iterations, seed {}, lat_struct {}, id_loss {}, \
             recording {fingerprint}",
            env!("CARGO_PKG_VERSION"),
            tactile_core::dynamics::DynamicsKind::from(t.dynamics),
            t.iterations,
            t.seed,
            t.lat_struct,
            t.id_loss
        ),
        servo,
    }
}
