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
use tactile_config::{TrainerConfig, TrainingSection};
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
/// electrodes, geodesic bins; on the skin of `sensor` when given (else the recording's).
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
    // The skin the user names is the one trained on: a simulator's file carries its built-in
    // skin, a live recording the recorder's sensor file (checked the same sensor above), and
    // their skin points differ (an analytic surface, a sampled mesh), so the contact points and
    // geodesics of the same demonstrations did, and with them the models of the two paths.
    let header = match sensor {
        Some(s) => {
            let mut h = rec.header.clone();
            h.extra.extend(s.header_entries());
            h
        }
        None => rec.header.clone(),
    };
    let skin = SkinModel::from_header(&header)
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
    /// Start every candidate from this checkpoint's networks instead of random weights (a
    /// fine-tune: [`Trainer::warm_start`]); a resumed candidate continues its own checkpoint.
    pub init: Option<PathBuf>,
    /// Losses as JSON lines, every `log_every` iterations.
    pub metrics: Option<PathBuf>,
    /// Iterations between metric lines.
    pub log_every: u64,
    /// Show a progress bar (else a log line every 10 %).
    pub progress: bool,
    /// Also write every candidate's model, as `<out>.candidate<c>.safetensors`
    /// ([`candidate_model`]), each with its own validation.
    pub keep_candidates: bool,
}

impl RunOptions {
    /// A plain run writing `out`: its checkpoint beside it (`<out>.ckpt`), not resumed, from
    /// random weights, no metrics file (a metric line every 1000 iterations when one is set),
    /// no progress bar, only the kept model written.
    pub fn to(out: PathBuf) -> Self {
        let mut checkpoint = out.clone().into_os_string();
        checkpoint.push(".ckpt");
        Self {
            out,
            checkpoint: PathBuf::from(checkpoint),
            resume: false,
            init: None,
            metrics: None,
            log_every: 1000,
            progress: false,
            keep_candidates: false,
        }
    }
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Iterations at the end (of each candidate).
    pub iterations: u64,
    /// Running losses at the end, of the model kept.
    pub losses: Losses,
    /// Wall time of the iterations this process ran (s), all candidates.
    pub seconds: f64,
    /// Iterations this process ran, all candidates.
    pub ran: u64,
    /// The model's content hash.
    pub model_hash: String,
    /// The model kept.
    pub model: Model,
    /// Every candidate, in order.
    pub candidates: Vec<CandidateSummary>,
    /// Which of them was kept.
    pub kept: usize,
    /// The kept candidate's last checkpoint: its networks, which `--init` fine-tunes from.
    pub kept_checkpoint: PathBuf,
    /// Candidates trained at once (threads).
    pub jobs: usize,
}

/// One candidate of a run ([`TrainingSection::candidates`](tactile_config::TrainingSection)).
#[derive(Debug, Clone)]
pub struct CandidateSummary {
    /// Its seed ([`candidate_seed`]).
    pub seed: u64,
    /// Its running losses at the end (`None`: it diverged, or ran no iteration in this process,
    /// resumed from a finished checkpoint).
    pub losses: Option<Losses>,
    /// Its servo agreement on the held-out demonstrations (`None`: diverged, or nothing held
    /// out to measure on).
    pub agreement: Option<crate::validation::Agreement>,
    /// Why it has no model, when it diverged.
    pub failed: Option<String>,
}

/// One line of the metrics file.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct MetricLine {
    /// Candidate (0 when there is one).
    #[serde(default)]
    pub candidate: u32,
    /// Iteration.
    pub iteration: u64,
    /// Running losses (exponential average over about 100 iterations).
    pub losses: Losses,
}

/// The seed of candidate `c` of a run seeded `seed`: `seed` itself for the first, so that a
/// run of one candidate trains exactly as before there were candidates; for the others a
/// SplitMix64 mix of both, so that the candidates of seed `s` are not those of seed `s + 1`.
pub fn candidate_seed(seed: u64, c: u32) -> u64 {
    if c == 0 {
        return seed;
    }
    let mut z = seed.wrapping_add(u64::from(c).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The checkpoint of candidate `c`: `opts.checkpoint` for the first, `<checkpoint>.<c>` after.
pub fn candidate_checkpoint(opts: &RunOptions, c: u32) -> PathBuf {
    if c == 0 {
        return opts.checkpoint.clone();
    }
    let mut p = opts.checkpoint.clone().into_os_string();
    p.push(format!(".{c}"));
    PathBuf::from(p)
}

/// Where `--keep-candidates` writes candidate `c`'s model: `<out>.candidate<c>.safetensors`
/// (the extension of `out` replaced).
pub fn candidate_model(opts: &RunOptions, c: u32) -> PathBuf {
    opts.out.with_extension(format!("candidate{c}.safetensors"))
}

/// Continue candidate `c` from its checkpoint (`--resume`), which must exist.
fn resume(trainer: &mut Trainer, prep: &Prepared, checkpoint: &Path, c: u32) -> anyhow::Result<()> {
    if !checkpoint.exists() {
        bail!(
            "--resume: no checkpoint {} to resume candidate {c} from",
            checkpoint.display()
        );
    }
    trainer.load_checkpoint(checkpoint, &prep.fingerprint)?;
    tracing::info!(
        candidate = c,
        iteration = trainer.iteration(),
        checkpoint = %checkpoint.display(),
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
/// The progress bar of a run of `total` iterations (all candidates), at `at`.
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

/// What the candidates' threads share: the options, the stop flag, the progress bar and the
/// metrics file.
struct Shared<'a> {
    prep: &'a Prepared,
    opts: &'a RunOptions,
    stop: &'a AtomicBool,
    bar: Option<indicatif::ProgressBar>,
    metrics: Option<std::sync::Mutex<std::io::BufWriter<std::fs::File>>>,
    /// `training.candidates`: the first round; those after it are extra.
    candidates: u32,
}

impl Shared<'_> {
    /// Iteration `it` of candidate `c`: its running losses on the bar (every 50 iterations,
    /// those of the first candidate), or in the log (every tenth of its run) without one; the
    /// metrics line.
    fn show(&self, c: u32, it: u64, total: u64, avg: &Losses) -> anyhow::Result<()> {
        if let Some(b) = &self.bar {
            if it.is_multiple_of(50) || it == total {
                b.inc(if it.is_multiple_of(50) { 50 } else { it % 50 });
                if c == 0 {
                    b.set_message(format!(
                        "AER {:.3} MDS {:.2e} CDP {:.2e} LFD {:.2e} ID {:.3}",
                        avg.aer, avg.mds, avg.cdp, avg.lfd, avg.id
                    ));
                }
            }
        } else if total >= 10 && it.is_multiple_of(total / 10) {
            tracing::info!(
                candidate = c,
                iteration = it,
                aer = avg.aer,
                mds = avg.mds,
                cdp = avg.cdp,
                lfd = avg.lfd,
                id = avg.id,
                "training"
            );
        }
        if let Some(m) = &self.metrics
            && (it.is_multiple_of(self.opts.log_every.max(1)) || it == total)
        {
            let mut m = m
                .lock()
                .map_err(|_| anyhow::anyhow!("the metrics file's lock"))?;
            serde_json::to_writer(
                &mut *m,
                &MetricLine {
                    candidate: c,
                    iteration: it,
                    losses: *avg,
                },
            )?;
            m.write_all(b"\n")?;
        }
        Ok(())
    }

    fn flush_metrics(&self) -> anyhow::Result<()> {
        if let Some(m) = &self.metrics {
            m.lock()
                .map_err(|_| anyhow::anyhow!("the metrics file's lock"))?
                .flush()?;
        }
        Ok(())
    }
}

/// How one candidate's training ended.
enum Outcome {
    /// All its iterations: the trainer, its running losses (none if this process ran none),
    /// the iterations this process ran.
    Done(Box<Trainer>, Option<Losses>, u64),
    /// Stopped early; its checkpoint was written.
    Stopped(u64),
    /// A step failed (diverged).
    Failed(anyhow::Error),
}

/// Train candidate `c` (its seed set in `t`) to `t.iterations`, with checkpoints.
fn run_candidate(sh: &Shared, t: &TrainingSection, c: u32) -> anyhow::Result<Outcome> {
    let checkpoint = candidate_checkpoint(sh.opts, c);
    let mut trainer = Trainer::new(t)?;
    // An extra candidate (trained when the first ones warned) starts afresh when the run was
    // stopped before it began.
    if sh.opts.resume && (c < sh.candidates || checkpoint.exists()) {
        resume(&mut trainer, sh.prep, &checkpoint, c)?;
        if let Some(b) = &sh.bar {
            b.inc(trainer.iteration());
        }
    } else if let Some(init) = &sh.opts.init {
        trainer
            .warm_start(init)
            .context("--init: the checkpoint to fine-tune from")?;
    }
    let start_iteration = trainer.iteration();
    let total = t.iterations;
    let mut running: Option<Losses> = None;
    while trainer.iteration() < total {
        if sh.stop.load(Ordering::Relaxed) {
            trainer.save_checkpoint(&checkpoint, &sh.prep.fingerprint)?;
            return Ok(Outcome::Stopped(trainer.iteration()));
        }
        let losses = match trainer.step(&sh.prep.data) {
            Ok(l) => l,
            Err(e) => return Ok(Outcome::Failed(e)),
        };
        let avg = match running {
            None => losses,
            Some(r) => r.blend(&losses, 0.01),
        };
        running = Some(avg);
        let it = trainer.iteration();
        sh.show(c, it, total, &avg)?;
        if t.checkpoint_every > 0 && it % t.checkpoint_every == 0 && it < total {
            trainer.save_checkpoint(&checkpoint, &sh.prep.fingerprint)?;
            // What the checkpoint holds, the metrics file shows (for `tail -f` too).
            sh.flush_metrics()?;
        }
    }
    trainer.save_checkpoint(&checkpoint, &sh.prep.fingerprint)?;
    let ran = trainer.iteration() - start_iteration;
    Ok(Outcome::Done(Box::new(trainer), running, ran))
}

/// Candidates trained at once: `training.jobs` (0: one per core), at most the candidates.
fn jobs(cfg: &TrainerConfig, n: u32) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    match cfg.training.jobs {
        0 => cores,
        j => j as usize,
    }
    .clamp(1, n as usize)
}

/// Run candidates `range` of `cfg`, [`jobs`] at a time; their outcomes in order.
fn run_candidates(
    sh: &Shared,
    cfg: &TrainerConfig,
    range: std::ops::Range<u32>,
) -> anyhow::Result<Vec<Outcome>> {
    let n = range.len() as u32;
    let jobs = jobs(cfg, n);
    let next = std::sync::atomic::AtomicU32::new(0);
    let outcomes: std::sync::Mutex<Vec<Option<anyhow::Result<Outcome>>>> =
        std::sync::Mutex::new((0..n).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    let c = range.start + i;
                    let mut t = cfg.training.clone();
                    t.seed = candidate_seed(cfg.training.seed, c);
                    let out = run_candidate(sh, &t, c);
                    if let Ok(mut o) = outcomes.lock() {
                        o[i as usize] = Some(out);
                    }
                }
            });
        }
    });
    outcomes
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a candidate's thread panicked"))?
        .into_iter()
        .zip(range)
        .map(|(o, c)| o.unwrap_or_else(|| Err(anyhow::anyhow!("candidate {c} did not run"))))
        .collect()
}

/// The error of a run whose every candidate failed (diverged), saying what was kept.
fn diverged(e: anyhow::Error, opts: &RunOptions) -> anyhow::Error {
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

/// Train on `prep` with `cfg` and write the model to `opts.out`: `training.candidates` models,
/// each from its own seed ([`candidate_seed`]), `training.jobs` at a time, of which the one
/// with the best servo agreement on the held-out demonstrations ([`crate::validation`]) is
/// kept; when even the best is under the warning level, `training.extra_candidates` more, and
/// the best of all kept. Its metadata carries the agreement and the candidates'. `stop` ends
/// the run early (each candidate writes its checkpoint, no model is written).
pub fn train(
    prep: &Prepared,
    cfg: &TrainerConfig,
    opts: &RunOptions,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<Option<RunSummary>> {
    let t = &cfg.training;
    let n = t.candidates.max(1);
    let sh = Shared {
        prep,
        opts,
        stop,
        bar: opts
            .progress
            .then(|| progress_bar(t.iterations * u64::from(n), 0)),
        metrics: open_metrics(opts)?.map(std::sync::Mutex::new),
        candidates: n,
    };
    // The training's wall time, without the candidates' measurement between the rounds.
    let mut seconds = 0.0;
    let meta = model_meta(cfg, prep);
    let mut measured = Vec::new();
    let mut first = 0;
    for (round, count) in [n, t.extra_candidates].into_iter().enumerate() {
        if round > 0 {
            let best = measured
                .iter()
                .filter_map(|m: &Measured| m.summary.agreement.map(|a| a.score))
                .fold(f64::NEG_INFINITY, f64::max);
            if count == 0 || best >= crate::validation::TRUSTED_AGREEMENT {
                break;
            }
            // A poor best is the seeds' luck more often than the data's (docs/VALIDATION.md,
            // "Every training seed": live seed 5's three warned, one of three more reached
            // 96 %): a few more are cheaper than a user retraining by hand.
            eprintln!(
                "tactile-train: the best of {n} candidates scored {} (under {}): training {count} \
                 more",
                if best.is_finite() {
                    format!("{best:.3}")
                } else {
                    "nothing".to_owned()
                },
                crate::validation::TRUSTED_AGREEMENT
            );
            if let Some(b) = &sh.bar {
                b.inc_length(t.iterations * u64::from(count));
            }
        }
        let started = Instant::now();
        let outcomes = run_candidates(&sh, cfg, first..first + count)?;
        seconds += started.elapsed().as_secs_f64();
        sh.flush_metrics()?;
        if let Some(at) = outcomes.iter().find_map(|o| match o {
            Outcome::Stopped(at) => Some(*at),
            _ => None,
        }) {
            if let Some(b) = &sh.bar {
                b.abandon_with_message("interrupted");
            }
            eprintln!(
                "tactile-train: interrupted (candidate at iteration {at}); the checkpoints {}{} \
                 are written, no model; continue with --resume",
                opts.checkpoint.display(),
                if n > 1 { " (and .1, .2, ...)" } else { "" }
            );
            return Ok(None);
        }
        for (c, outcome) in (first..).zip(outcomes) {
            measured.push(measure(prep, cfg, opts, &meta, c, outcome)?);
        }
        first += count;
    }
    if let Some(b) = &sh.bar {
        b.finish();
    }
    keep_best(opts, measured, seconds, jobs(cfg, n)).map(Some)
}

/// A candidate after its training: its summary, and its model when it has one.
struct Measured {
    summary: CandidateSummary,
    /// The model, its running losses, its iterations.
    model: Option<(Model, Option<Losses>, u64)>,
    /// Iterations this process ran for it.
    ran: u64,
    /// Why it has no model (it diverged): the error itself, which the report reads.
    error: Option<anyhow::Error>,
}

/// Export candidate `c`'s model when it finished and measure its agreement (written as a
/// file of its own with `--keep-candidates`).
fn measure(
    prep: &Prepared,
    cfg: &TrainerConfig,
    opts: &RunOptions,
    meta: &ModelMeta,
    c: u32,
    outcome: Outcome,
) -> anyhow::Result<Measured> {
    let seed = candidate_seed(cfg.training.seed, c);
    let (trainer, losses, ran) = match outcome {
        Outcome::Done(t, l, r) => (t, l, r),
        Outcome::Failed(e) => {
            tracing::warn!(candidate = c, seed, error = %format!("{e:#}"), "candidate diverged");
            return Ok(Measured {
                summary: CandidateSummary {
                    seed,
                    losses: None,
                    agreement: None,
                    failed: Some(format!("{e:#}")),
                },
                model: None,
                ran: 0,
                error: Some(e),
            });
        }
        Outcome::Stopped(_) => bail!("candidate {c} stopped after the others finished"),
    };
    let mut model = trainer.export(&prep.data, meta.clone())?;
    model.places = crate::place_map::fit(&model, prep);
    let agreement = crate::validation::agreement(&model, prep, cfg.training.latent_per_metre).ok();
    if opts.keep_candidates {
        let mut own = model.clone();
        if let Some(a) = &agreement {
            own.meta.validation = Some(tactile_core::model::Validation {
                agreement: a.score,
                source: crate::validation::describe(a),
            });
        }
        crate::files::write_atomic(&candidate_model(opts, c), &own.to_safetensors()?)?;
    }
    Ok(Measured {
        summary: CandidateSummary {
            seed,
            losses,
            agreement,
            failed: None,
        },
        model: Some((model, losses, trainer.iteration())),
        ran,
        error: None,
    })
}

/// Write the candidate with the best agreement (unmeasurable ones rank last; among equals the
/// first is kept).
fn keep_best(
    opts: &RunOptions,
    measured: Vec<Measured>,
    seconds: f64,
    jobs: usize,
) -> anyhow::Result<RunSummary> {
    let mut summaries = Vec::new();
    let mut best: Option<(usize, Model, Option<Losses>, u64, f64)> = None;
    let mut first_error = None;
    let mut ran_all = 0;
    for (c, m) in measured.into_iter().enumerate() {
        ran_all += m.ran;
        if let Some((model, losses, iterations)) = m.model {
            let score = m.summary.agreement.map_or(f64::NEG_INFINITY, |a| a.score);
            if best.as_ref().is_none_or(|b| score > b.4) {
                best = Some((c, model, losses, iterations, score));
            }
        } else if let Some(e) = m.error {
            first_error.get_or_insert(e);
        }
        summaries.push(m.summary);
    }
    let Some((kept, mut model, losses, iterations, _)) = best else {
        let e = first_error.unwrap_or_else(|| anyhow::anyhow!("no candidate trained"));
        return Err(diverged(e, opts));
    };
    if summaries.len() > 1 {
        model.meta.description = format!(
            "{}; candidate {kept} of {} kept, seed {}",
            model.meta.description,
            summaries.len(),
            summaries[kept].seed
        );
    }
    if let Some(a) = summaries[kept].agreement {
        model.meta.validation = Some(tactile_core::model::Validation {
            agreement: a.score,
            source: crate::validation::source(&a, &summaries, kept),
        });
    }
    let bytes = model.to_safetensors()?;
    crate::files::write_atomic(&opts.out, &bytes)?;
    Ok(RunSummary {
        iterations,
        losses: losses.unwrap_or_default(),
        seconds,
        ran: ran_all,
        model_hash: model.content_hash_hex(),
        model,
        candidates: summaries,
        kept,
        kept_checkpoint: candidate_checkpoint(opts, kept as u32),
        jobs,
    })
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
        inverse_dynamics: t.inverse_dynamics,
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
            t.dynamics,
            t.iterations,
            t.seed,
            t.lat_struct,
            t.id_loss
        ),
        servo,
        validation: None,
    }
}
