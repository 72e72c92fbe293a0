//! `tactile-train adapt`: the servo learns while it works. Rounds of live data, each
//! fine-tuning the model in force and publishing the result only when it is better.
//!
//! One round:
//! 1. **Record** the live streams (as `tactile-train record`) without a break, a file of
//!    `round_seconds` per round (`DIR/round-NNN.mcap`), in a thread of its own; the round
//!    trains on the last `window_rounds` of them merged (the rolling buffer, bounded by
//!    `window_rounds x round_seconds`: one round alone is too little for the split and the
//!    geodesic bins), while the next round records. Older recordings are removed, so a day
//!    of rounds takes a bounded disk.
//! 2. **Check the data** ([`quality`]): enough in-contact tuples, enough of them moving, no failed
//!    electrode (the daemon's own watch run over the raw counts). Poor data pauses the round,
//!    and says why; nothing is trained on it.
//! 3. **Fine-tune** the model in force from its checkpoint's networks
//!    ([`crate::train::Trainer::warm_start`]; every loss kept, the latent structure's too, so the
//!    latent space keeps its meaning and a target set by reading or place keeps its place: the
//!    daemon re-encodes a reading target and re-maps a place target at the swap).
//! 4. **Validate** the candidate beside the model in force on the same round's held-out
//!    demonstrations: the servo agreement ([`crate::validation`]: the servo's closed loop along
//!    the demonstrations, the figure that predicts the closed loop), and the one-step and
//!    chained prediction and reconstruction errors ([`crate::eval`]), printed for both.
//! 5. **Publish** only a candidate whose agreement beats the model in force's by more than
//!    `margin` on the live window and is not worse by more than `margin` on the reference
//!    demonstrations (those the model in force learned from: [`guard`])
//!    ([`decide`]); a diverged or worse one never is. After an accepted publish the candidate is
//!    the model in force (its checkpoint the next round's start). The daemon keeps the model it
//!    replaced: `tactilectl model rollback` puts it back, and the flight recorder records each
//!    model it runs.
//!
//! Every round is one line on stdout and one JSON object in `DIR/adapt.jsonl`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use tactile_config::TrainerConfig;
use tactile_core::model::Model;
use tactile_core::watch::SensorWatch;
use tactile_ipc::ServiceNames;
use tactile_recording::{Header, Record, Recording};

use crate::pipeline::{Prepared, RunOptions, prepare, train};
use crate::preprocess::Split;
use crate::validation::Agreement;

/// Round recordings kept in the directory (the newest); older ones are removed.
pub const KEEP_RECORDINGS: usize = 3;

/// How `adapt` runs.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Live data per round (s).
    pub round_seconds: f64,
    /// Rounds of live data each round trains on (the rolling buffer: the newest this many
    /// rounds' recordings, merged).
    pub window_rounds: u32,
    /// Stop after this many rounds (`None`: until Ctrl-C or SIGTERM).
    pub rounds: Option<u32>,
    /// Fine-tuning iterations per round.
    pub iterations: u64,
    /// Candidates fine-tuned per round (the best kept, as `train --candidates`).
    pub candidates: u32,
    /// A candidate is published when its agreement is above the incumbent's plus this.
    pub margin: f64,
    /// Fewest in-contact training tuples a round must have.
    pub min_tuples: usize,
    /// Fewest of those in which the finger moves at `min_speed` or faster.
    pub min_moving: usize,
    /// The speed (m/s) from which a tuple counts as moving.
    pub min_speed: f64,
    /// Publish (`false`: say what would be published, keep the model in force).
    pub publish: bool,
    /// Seconds to wait for the daemon's verdict on a publish.
    pub timeout: Duration,
    /// Rehearsal: these demonstrations (the reference) are appended to every round's window
    /// for training, so that the dynamics keep seeing motions the servo's own data lacks (a
    /// servo that holds still gives tuples whose actions are near zero: fine-tuned on them
    /// alone, the forward model learns that actions do not matter and its Jacobian, the inverse
    /// dynamics, collapses). The candidate is still measured on the window alone.
    pub rehearse: Option<PathBuf>,
    /// The fine-tuning's nice value (0 to 19; the recorder's thread keeps the one it was started
    /// with): the background work beside a real-time loop on the same cores, so that it takes
    /// what the loop leaves.
    pub nice: i32,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            round_seconds: 60.0,
            window_rounds: 3,
            rounds: None,
            iterations: 20_000,
            candidates: 1,
            margin: 0.02,
            min_tuples: 300,
            min_moving: 200,
            min_speed: 0.5e-3,
            publish: true,
            timeout: Duration::from_secs(5),
            rehearse: None,
            nice: 19,
        }
    }
}

/// The model in force: its file, the model, and the checkpoint whose networks it was exported
/// from (what a fine-tune starts from).
#[derive(Debug, Clone)]
pub struct Incumbent {
    /// The model file.
    pub file: PathBuf,
    /// The model.
    pub model: Model,
    /// Its checkpoint.
    pub checkpoint: PathBuf,
}

impl Incumbent {
    /// Read the model file; the checkpoint must exist (it is read when the first round
    /// fine-tunes).
    ///
    /// # Errors
    ///
    /// A missing or unreadable model file, or a missing checkpoint, each named.
    pub fn load(file: &Path, checkpoint: &Path) -> anyhow::Result<Self> {
        let bytes = std::fs::read(file)
            .with_context(|| format!("reading the model in force {}", file.display()))?;
        let model = Model::from_safetensors(&bytes)
            .with_context(|| format!("reading the model in force {}", file.display()))?;
        if !checkpoint.is_file() {
            anyhow::bail!(
                "no checkpoint {}: adapt fine-tunes the networks the model was exported from; \
                 `tactile-train train` writes them beside its model (OUT.ckpt) and names the \
                 kept one when it finishes",
                checkpoint.display()
            );
        }
        Ok(Self {
            file: file.to_owned(),
            model,
            checkpoint: checkpoint.to_owned(),
        })
    }
}

/// Whether a candidate replaces the model in force.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Publish it.
    Publish,
    /// Keep the model in force, for this reason.
    Keep(String),
}

/// [`Decision::Publish`] when the candidate's agreement is above the incumbent's plus
/// `margin`, or the incumbent cannot be measured on this round's data and the candidate is
/// trusted; a candidate that cannot be measured (it diverged, or nothing was held out) is never
/// published.
pub fn decide(
    incumbent: Option<&Agreement>,
    candidate: Option<&Agreement>,
    margin: f64,
) -> Decision {
    let Some(c) = candidate.filter(|c| c.score.is_finite()) else {
        return Decision::Keep(
            "the candidate could not be measured (it diverged, or nothing was held out)".into(),
        );
    };
    match incumbent.filter(|i| i.score.is_finite()) {
        Some(i) if c.score > i.score + margin => Decision::Publish,
        Some(i) => Decision::Keep(format!(
            "the candidate's agreement {:.3} does not beat the incumbent's {:.3} by {margin}",
            c.score, i.score
        )),
        None if c.trusted() => Decision::Publish,
        None => Decision::Keep(format!(
            "the incumbent cannot be measured on this round and the candidate's agreement {:.3} \
             is below the trusted level {}",
            c.score,
            crate::validation::TRUSTED_AGREEMENT
        )),
    }
}

/// How much lower (relative) the candidate's one-step prediction error on the window must be
/// when the window cannot judge the servo ([`decide_by_prediction`]).
pub const PREDICTION_MARGIN: f64 = 0.05;

/// [`Decision::Publish`] when the candidate predicts the window's next readings better than the
/// incumbent by [`PREDICTION_MARGIN`] (one-step NMSE, `[incumbent, candidate]`). For a window
/// whose servo agreement judges nothing: a working servo's window has no held-out motion to
/// test the servo on (`Agreement::along_trials` 0; measured: 0.05 for the model in force and
/// every candidate alike), but it does show how the sensor in front of the servo responds,
/// which is what adapting is for; the reference demonstrations' guard then keeps the servo's
/// skill ([`guard`]).
pub fn decide_by_prediction(prediction: Option<[f64; 2]>) -> Decision {
    match prediction {
        Some([i, c]) if i.is_finite() && c.is_finite() && c < i * (1.0 - PREDICTION_MARGIN) => {
            Decision::Publish
        }
        Some([i, c]) if c.is_finite() => Decision::Keep(format!(
            "the window cannot judge the servo (no held-out motion), and the candidate's \
             prediction error {c:.4} is not {:.0} % below the incumbent's {i:.4}",
            PREDICTION_MARGIN * 100.0
        )),
        _ => Decision::Keep(
            "the candidate could not be measured (it diverged, or nothing was held out)".into(),
        ),
    }
}

/// Why a candidate better on the live window is still not published: it is worse by more than
/// `margin` on the reference demonstrations (those the model in force learned from), or cannot
/// be measured there. Measured (docs/adapt.sh, spikes, seed 2): without this guard a candidate
/// better on a live window (0.300 -> 0.423) was published and the servo fell from 36 of 40
/// targets to 15; the live windows are the servo's own short moves and holds, a noisy judge.
pub fn guard(
    incumbent: Option<&Agreement>,
    candidate: Option<&Agreement>,
    margin: f64,
) -> Option<String> {
    let Some(c) = candidate.filter(|c| c.score.is_finite()) else {
        return Some(
            "better on the live window, but not measurable on the reference demonstrations".into(),
        );
    };
    let i = incumbent.filter(|i| i.score.is_finite())?;
    (c.score < i.score - margin).then(|| {
        format!(
            "better on the live window, but worse on the reference demonstrations ({:.3} \
             against the incumbent's {:.3})",
            c.score, i.score
        )
    })
}

/// Why a round's data is too poor to adapt on (`Err`), from its recording and preparation.
///
/// # Errors
///
/// The reason, as the round's line says it.
pub fn quality(rec: &Recording, prep: &Prepared, s: &Settings) -> Result<(), String> {
    let mut watch = SensorWatch::default();
    for r in &rec.records {
        if let Record::Tactile(t) = r {
            watch.observe(&t.counts);
        }
    }
    if let Some((i, fault)) = watch.first_failure() {
        return Err(format!(
            "electrode E{} failed ({fault:?}): adapting would learn the fault; replace or \
             repair the sensor, then calibrate",
            i + 1
        ));
    }
    let tuples = prep.dataset.tuples_of(Split::Train);
    if tuples.len() < s.min_tuples {
        return Err(format!(
            "{} in-contact training tuples, fewer than {}: too little contact (is the servo \
             reaching targets?)",
            tuples.len(),
            s.min_tuples
        ));
    }
    // The servo holds still most of the time once it reaches: what teaches the dynamics is the
    // tuples in which the finger moved.
    let moving = moving_tuples(prep, s.min_speed);
    if moving < s.min_moving {
        return Err(format!(
            "{moving} in-contact tuples moving at {:.2} mm/s or more, fewer than {}: the arm \
             hardly moved, nothing to learn the dynamics from",
            s.min_speed * 1e3,
            s.min_moving
        ));
    }
    Ok(())
}

/// The in-contact training tuples of `prep` whose end-effector speed is at least `min_speed`.
pub fn moving_tuples(prep: &Prepared, min_speed: f64) -> usize {
    prep.dataset
        .tuples_of(Split::Train)
        .iter()
        .filter(|t| t.a_t[..3].iter().map(|v| v * v).sum::<f64>().sqrt() >= min_speed)
        .count()
}

/// What one round did (a line of `adapt.jsonl`).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct RoundReport {
    /// Round number, from 1.
    pub round: u32,
    /// Its recording.
    pub recording: String,
    /// In-contact training tuples in it.
    pub tuples: usize,
    /// Those in which the finger moved ([`moving_tuples`]).
    pub moving: usize,
    /// Why the round did not train, when it did not.
    pub paused: Option<String>,
    /// The model in force's agreement on the round's held-out demonstrations.
    pub incumbent: Option<Agreement>,
    /// The candidate's.
    pub candidate: Option<Agreement>,
    /// The incumbent's and the candidate's agreement on the reference demonstrations, when the
    /// candidate was better on the live window ([`guard`]).
    pub reference: Option<[f64; 2]>,
    /// One-step prediction error (latent NMSE, held-out) of the incumbent, then of the
    /// candidate.
    pub prediction: Option<[f64; 2]>,
    /// The longest chained prediction's error (latent NMSE, held-out), the same two.
    pub chained: Option<[f64; 2]>,
    /// Reconstruction error (NMSE) of the incumbent, then of the candidate.
    pub reconstruction: Option<[f64; 2]>,
    /// Why the candidate was or was not published.
    pub decision: String,
    /// The content hash of the model published, when the daemon accepted it.
    pub published: Option<String>,
    /// The candidate's model file.
    pub candidate_file: Option<String>,
    /// Seconds of fine-tuning and validating.
    pub train_seconds: f64,
}

/// Fine-tune `inc` on `train_on` (the window `prep`, or the window with the reference appended:
/// [`Settings::rehearse`]), validate the candidate beside it on `prep`, decide (no publish):
/// the report and the candidate (as the next incumbent, should it be published).
///
/// # Errors
///
/// Training errors other than divergence (a diverged candidate is a kept incumbent).
pub fn fine_tune_round(
    (prep, train_on): (&Prepared, &Prepared),
    reference: Option<&Prepared>,
    cfg: &TrainerConfig,
    s: &Settings,
    inc: &Incumbent,
    out: &Path,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<(RoundReport, Option<Incumbent>)> {
    let started = Instant::now();
    let mut cfg = cfg.clone();
    cfg.training.iterations = s.iterations;
    cfg.training.candidates = s.candidates;
    // A round's candidate is judged against the incumbent, not the warning level.
    cfg.training.extra_candidates = 0;
    cfg.training.checkpoint_every = 0;
    let mut opts = RunOptions::to(out.to_owned());
    opts.init = Some(inc.checkpoint.clone());
    let lpm = cfg.training.latent_per_metre;
    let before = measure(&inc.model, prep, lpm);
    let mut report = RoundReport {
        tuples: prep.dataset.tuples_of(Split::Train).len(),
        moving: moving_tuples(prep, s.min_speed),
        incumbent: before.agreement,
        ..RoundReport::default()
    };
    let summary = match train(train_on, &cfg, &opts, stop) {
        Ok(Some(s)) => s,
        Ok(None) => {
            report.decision = "interrupted".into();
            return Ok((report, None));
        }
        Err(e) => {
            report.decision = format!("the candidate diverged ({e:#}): not published");
            report.train_seconds = started.elapsed().as_secs_f64();
            return Ok((report, None));
        }
    };
    let after = measure(&summary.model, prep, lpm);
    report.candidate = after.agreement;
    report.candidate_file = Some(out.display().to_string());
    let both = |a: Option<f64>, b: Option<f64>| a.zip(b).map(|(a, b)| [a, b]);
    report.prediction = both(before.one_step, after.one_step);
    report.chained = both(before.chained, after.chained);
    report.reconstruction = both(before.reconstruction, after.reconstruction);
    let window_judges = report.incumbent.as_ref().is_none_or(|i| i.along_trials > 0);
    let mut decision = if window_judges {
        decide(
            report.incumbent.as_ref(),
            report.candidate.as_ref(),
            s.margin,
        )
    } else {
        decide_by_prediction(report.prediction)
    };
    if let (Decision::Publish, Some(r)) = (&decision, reference) {
        let i = crate::validation::agreement(&inc.model, r, lpm).ok();
        let c = crate::validation::agreement(&summary.model, r, lpm).ok();
        report.reference = i.zip(c).map(|(i, c)| [i.score, c.score]);
        if let Some(why) = guard(i.as_ref(), c.as_ref(), s.margin) {
            decision = Decision::Keep(why);
        }
    }
    report.train_seconds = started.elapsed().as_secs_f64();
    let next = match decision {
        Decision::Publish => {
            report.decision = if window_judges {
                "better by the margin".into()
            } else {
                format!(
                    "predicts the window at least {:.0} % better, not worse on the reference",
                    PREDICTION_MARGIN * 100.0
                )
            };
            Some(Incumbent {
                file: out.to_owned(),
                model: summary.model,
                checkpoint: summary.kept_checkpoint,
            })
        }
        Decision::Keep(why) => {
            report.decision = why;
            None
        }
    };
    Ok((report, next))
}

/// Run rounds on the live streams of `names` until `stop`, or `s.rounds` rounds; the rounds'
/// reports. A thread records the streams without a break, one file per round; each round
/// trains on the last `s.window_rounds` of them (merged), while the next one records. A round
/// that finishes recording while the one before still trains waits; when several wait, the
/// newest is taken.
///
/// # Errors
///
/// A directory or recording that cannot be written, a failure of iceoryx2.
#[allow(
    clippy::too_many_arguments,
    reason = "the live side, the model side and the settings"
)]
pub fn run(
    cfg: &TrainerConfig,
    reference: Option<&Prepared>,
    names: &ServiceNames,
    header: &Header,
    s: &Settings,
    dir: &Path,
    mut inc: Incumbent,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<Vec<RoundReport>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let log_path = dir.join("adapt.jsonl");
    let round_time = Duration::try_from_secs_f64(s.round_seconds)
        .context("--round-seconds: give a positive number of seconds")?;
    // Set by Ctrl-C (through `stop`) or when the rounds are done: the recorder's stop.
    let halt = AtomicBool::new(false);
    let (tx, rx) = std::sync::mpsc::channel::<anyhow::Result<u32>>();
    std::thread::scope(|scope| {
        scope.spawn(|| {
            for k in 1.. {
                if halt.load(Ordering::Relaxed) || s.rounds.is_some_and(|n| k > n) {
                    break;
                }
                let path = round_path(dir, k);
                let r = crate::record::record(names, &path, header, Some(round_time), &halt)
                    .with_context(|| format!("recording round {k} to {}", path.display()));
                let failed = r.is_err();
                if tx.send(r.map(|_| k)).is_err() || failed {
                    break;
                }
            }
        });
        let reports = rounds(
            cfg, reference, names, s, dir, &mut inc, stop, &halt, &rx, &log_path,
        );
        halt.store(true, Ordering::Relaxed);
        reports
    })
}

/// Sets the calling thread's nice value to `nice` (Linux's nice is a thread's: the threads it
/// starts after inherit it, the others keep theirs). By hand: one libc call, which no crate in
/// the tree wraps.
fn lower_priority(nice: i32) -> std::io::Result<()> {
    // SAFETY: integer arguments only; `gettid` cannot fail.
    let rc = unsafe {
        libc::setpriority(
            libc::PRIO_PROCESS,
            libc::gettid() as libc::id_t,
            nice.clamp(0, 19),
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The trainer's side of [`run`]: each recorded round, in turn.
#[allow(
    clippy::too_many_arguments,
    reason = "the parts of `run` its two threads share"
)]
fn rounds(
    cfg: &TrainerConfig,
    reference: Option<&Prepared>,
    names: &ServiceNames,
    s: &Settings,
    dir: &Path,
    inc: &mut Incumbent,
    stop: &Arc<AtomicBool>,
    halt: &AtomicBool,
    rx: &std::sync::mpsc::Receiver<anyhow::Result<u32>>,
    log_path: &Path,
) -> anyhow::Result<Vec<RoundReport>> {
    // This thread trains, and the candidates' threads it starts inherit its nice value; the
    // recorder's thread, started before, keeps its own.
    if s.nice > 0
        && let Err(e) = lower_priority(s.nice)
    {
        tracing::warn!(
            "cannot lower the fine-tuning's priority to nice {}: {e}",
            s.nice
        );
    }
    let mut reports = Vec::new();
    loop {
        if stop.load(Ordering::Relaxed) {
            halt.store(true, Ordering::Relaxed);
            return Ok(reports);
        }
        let mut k = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(k) => k?,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return Ok(reports),
        };
        // Rounds recorded while the last one trained: the newest is the one to train on.
        while let Ok(next) = rx.try_recv() {
            k = next?;
        }
        let window = window(dir, k, s.window_rounds)?;
        let (mut report, next) = one_round(cfg, reference, s, inc, &window, k, stop)?;
        if let Some(next) = next {
            report.published = publish(names, s, &next, &mut report)?;
            if report.published.is_some() {
                *inc = next;
            }
        }
        report.round = k;
        report.recording = window.display().to_string();
        println!("{}", line(&report));
        append_json(log_path, &report)?;
        reports.push(report);
        prune(dir, k, s.window_rounds);
        if s.rounds.is_some_and(|n| k >= n) {
            return Ok(reports);
        }
    }
}

/// Round `k`'s recording.
fn round_path(dir: &Path, k: u32) -> PathBuf {
    dir.join(format!("round-{k:03}.mcap"))
}

/// The recordings of rounds `k - rounds + 1 ..= k` merged into one (`window-K.mcap`; round
/// `k`'s own file when `rounds` is 1). The rounds follow each other without a break, so the
/// merge is one recording of their whole time.
fn window(dir: &Path, k: u32, rounds: u32) -> anyhow::Result<PathBuf> {
    if rounds <= 1 {
        return Ok(round_path(dir, k));
    }
    let out = dir.join(format!("window-{k:03}.mcap"));
    let mut writer: Option<tactile_recording::Writer<std::io::BufWriter<std::fs::File>>> = None;
    for r in k.saturating_sub(rounds - 1).max(1)..=k {
        let path = round_path(dir, r);
        let Ok(bytes) = std::fs::read(&path) else {
            continue;
        };
        let rec = Recording::from_bytes(&bytes)
            .with_context(|| format!("reading round {r}'s {}", path.display()))?;
        let w = match &mut writer {
            Some(w) => w,
            None => writer.insert(
                tactile_recording::Writer::create(&out, &rec.header)
                    .with_context(|| format!("writing {}", out.display()))?,
            ),
        };
        for record in &rec.records {
            w.write(record)?;
        }
    }
    if let Some(w) = writer {
        w.finish()?;
    }
    Ok(out)
}

/// `window` followed by the tactile samples and robot states of the recording `demos`, moved in
/// time to begin a second after the window ends and numbered on from it, written to `out`: one
/// recording the trainer prepares as a whole (the demonstrations start off contact, so the
/// preprocessing re-tares there).
///
/// # Errors
///
/// `demos` unreadable, `out` not writable.
pub fn rehearsal(window: &Recording, demos: &Path, out: &Path) -> anyhow::Result<()> {
    let bytes = std::fs::read(demos).with_context(|| format!("reading {}", demos.display()))?;
    let demo =
        Recording::from_bytes(&bytes).with_context(|| format!("reading {}", demos.display()))?;
    let end = window
        .records
        .iter()
        .map(Record::log_time_ns)
        .max()
        .unwrap_or(0);
    let (mut seq, mut robot_seq) = (0, 0);
    for r in &window.records {
        match r {
            Record::Tactile(t) => seq = seq.max(t.seq + 1),
            Record::Robot(t) => robot_seq = robot_seq.max(t.seq + 1),
            _ => {}
        }
    }
    let start = demo
        .records
        .iter()
        .map(Record::log_time_ns)
        .min()
        .unwrap_or(0);
    let shift = |t: u64| t - start + end + 1_000_000_000;
    let mut w = tactile_recording::Writer::create(out, &window.header)
        .with_context(|| format!("writing {}", out.display()))?;
    for r in &window.records {
        w.write(r)?;
    }
    for r in &demo.records {
        match r {
            Record::Tactile(t) => {
                let mut t = *t;
                t.seq += seq;
                t.timestamp_ns = shift(t.timestamp_ns);
                w.write(&Record::Tactile(t))?;
            }
            Record::Robot(t) => {
                let mut t = *t;
                t.seq += robot_seq;
                t.timestamp_ns = shift(t.timestamp_ns);
                w.write(&Record::Robot(t))?;
            }
            _ => {}
        }
    }
    w.finish()?;
    Ok(())
}

/// What [`fine_tune_round`] measures of a model on the round's held-out demonstrations.
struct Measured {
    agreement: Option<Agreement>,
    one_step: Option<f64>,
    chained: Option<f64>,
    reconstruction: Option<f64>,
}

/// The agreement, prediction and reconstruction errors of `m` on `prep` ([`crate::eval`], with
/// fewer MDS pairs than the paper's table: they are not reported here).
fn measure(m: &Model, prep: &Prepared, latent_per_metre: f64) -> Measured {
    let opts = crate::eval::EvalOptions {
        mds_pairs: 1000,
        step_samples: m.meta.step_samples as usize,
        latent_per_metre,
        ..crate::eval::EvalOptions::default()
    };
    match crate::eval::evaluate(m, prep, &opts) {
        Ok(e) => Measured {
            agreement: e.agreement,
            one_step: e.chain_nmse.first().copied(),
            chained: e.chain_nmse.last().copied(),
            reconstruction: Some(e.ae_nmse.test),
        },
        Err(_) => Measured {
            agreement: crate::validation::agreement(m, prep, latent_per_metre).ok(),
            one_step: None,
            chained: None,
            reconstruction: None,
        },
    }
}

/// Check, fine-tune and validate one round's recording.
fn one_round(
    cfg: &TrainerConfig,
    reference: Option<&Prepared>,
    s: &Settings,
    inc: &Incumbent,
    rec_path: &Path,
    round: u32,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<(RoundReport, Option<Incumbent>)> {
    let paused = |why: String| {
        Ok((
            RoundReport {
                paused: Some(why.clone()),
                decision: format!("paused: {why}"),
                ..RoundReport::default()
            },
            None,
        ))
    };
    let bytes = std::fs::read(rec_path)
        .with_context(|| format!("reading round {round}'s {}", rec_path.display()))?;
    let rec = Recording::from_bytes(&bytes)
        .with_context(|| format!("reading round {round}'s {}", rec_path.display()))?;
    let prep = match prepare(rec_path, cfg, None) {
        Ok(p) => p,
        Err(e) => return paused(format!("{e:#}")),
    };
    if let Err(why) = quality(&rec, &prep, s) {
        let mut r = paused(why)?;
        r.0.tuples = prep.dataset.tuples_of(Split::Train).len();
        r.0.moving = moving_tuples(&prep, s.min_speed);
        return Ok(r);
    }
    // The incumbent's input normalisation, not the window's: a window covers a small part of
    // the skin, and its own statistics would rescale every input the networks were trained on
    // (a fine-tune under the window's scored 0.15 against the incumbent's 0.64 on that window).
    let mut train_on = match &s.rehearse {
        None => None,
        Some(demos) => {
            let path = rec_path.with_extension("rehearsal.mcap");
            let merged = rehearsal(&rec, demos, &path).and_then(|()| {
                prepare(&path, cfg, None)
                    .with_context(|| format!("the window with the reference {}", demos.display()))
            });
            let _ = std::fs::remove_file(&path);
            match merged {
                Ok(p) => Some(p),
                Err(e) => return paused(format!("{e:#}")),
            }
        }
    };
    let mut prep = prep;
    prep.data
        .renormalize(&prep.dataset, inc.model.input_norm.clone());
    if let Some(t) = &mut train_on {
        t.data.renormalize(&t.dataset, inc.model.input_norm.clone());
    }
    let out = rec_path.with_extension("safetensors");
    let on = train_on.as_ref().unwrap_or(&prep);
    fine_tune_round((&prep, on), reference, cfg, s, inc, &out, stop)
}

/// Publish `next` when the settings say so: its hash when the daemon accepted it; the decision
/// amended with what happened.
fn publish(
    names: &ServiceNames,
    s: &Settings,
    next: &Incumbent,
    report: &mut RoundReport,
) -> anyhow::Result<Option<String>> {
    if !s.publish {
        report.decision.push_str("; not published (--dry-run)");
        return Ok(None);
    }
    let checked = crate::publish::check_model_file(&next.file)?;
    let hash = hex::encode(checked.content_hash);
    match crate::publish::publish(names, &checked, s.timeout)? {
        crate::publish::Verdict::Accepted => {
            report.decision.push_str("; published, the daemon runs it");
            Ok(Some(hash))
        }
        v => {
            report.decision.push_str(&format!(
                "; published but not running ({v:?}): the model in force stays"
            ));
            Ok(None)
        }
    }
}

/// The round's line on stdout.
fn line(r: &RoundReport) -> String {
    let score = |a: &Option<Agreement>| a.map_or("-".to_owned(), |a| format!("{:.3}", a.score));
    let pair =
        |p: &Option<[f64; 2]>| p.map_or("-".to_owned(), |p| format!("{:.4} -> {:.4}", p[0], p[1]));
    format!(
        "round {}: {} tuples ({} moving); agreement incumbent {} candidate {}; prediction {}; chained {}; \
         reconstruction {}; {:.1} s; {}",
        r.round,
        r.tuples,
        r.moving,
        score(&r.incumbent),
        score(&r.candidate),
        pair(&r.prediction),
        pair(&r.chained),
        pair(&r.reconstruction),
        r.train_seconds,
        r.decision
    )
}

fn append_json(path: &Path, r: &RoundReport) -> anyhow::Result<()> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    writeln!(f, "{}", serde_json::to_string(r)?)
        .with_context(|| format!("writing {}", path.display()))
}

/// Remove the recordings of rounds before the last `max(KEEP_RECORDINGS, window)` and the
/// window merged for the round before.
fn prune(dir: &Path, round: u32, window: u32) {
    let keep = (KEEP_RECORDINGS as u32).max(window);
    if let Some(old) = round.checked_sub(keep) {
        let _ = std::fs::remove_file(round_path(dir, old));
    }
    if let Some(prev) = round.checked_sub(1) {
        let _ = std::fs::remove_file(dir.join(format!("window-{prev:03}.mcap")));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fine-tuning's nice value is its thread's and the threads it starts: the recorder's,
    /// started before, keeps its own.
    #[test]
    fn the_fine_tuning_runs_at_its_own_nice_value() {
        // SAFETY: integer arguments only.
        let nice_of =
            |tid: libc::pid_t| unsafe { libc::getpriority(libc::PRIO_PROCESS, tid as libc::id_t) };
        let (tx, rx) = std::sync::mpsc::channel();
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let before = std::thread::spawn(move || {
            // SAFETY: `gettid` cannot fail.
            tx.send(unsafe { libc::gettid() }).expect("send");
            let _ = done_rx.recv();
        });
        let recorder = rx.recv().expect("the first thread's id");
        let start = nice_of(recorder);
        // Never below where the test runs (raising a priority needs a privilege).
        let target = start.max(15);
        let (mine, child) = std::thread::spawn(move || {
            lower_priority(target).expect("setpriority");
            // SAFETY: `gettid` cannot fail.
            let mine = nice_of(unsafe { libc::gettid() });
            let child = std::thread::spawn(move || nice_of(unsafe { libc::gettid() }))
                .join()
                .expect("child");
            (mine, child)
        })
        .join()
        .expect("trainer");
        assert_eq!((mine, child), (target, target));
        assert_eq!(
            nice_of(recorder),
            start,
            "the thread started before keeps its nice"
        );
        let _ = done_tx.send(());
        before.join().expect("first thread");
    }

    #[test]
    fn a_window_that_cannot_judge_the_servo_decides_by_prediction() {
        assert_eq!(decide_by_prediction(Some([0.10, 0.09])), Decision::Publish);
        // 4 % lower is not enough; higher, NaN or none never is.
        for p in [
            Some([0.10, 0.096]),
            Some([0.10, 0.2]),
            Some([0.10, f64::NAN]),
            None,
        ] {
            assert!(
                matches!(decide_by_prediction(p), Decision::Keep(_)),
                "{p:?}"
            );
        }
    }

    fn agreement(score: f64) -> Agreement {
        Agreement {
            score,
            along: score,
            along_held_out: score,
            along_trials: 300,
            translational: 0.9,
            rotational: 0.9,
            distance: 1.0,
            pressure: 1.0,
            pairs: 100,
            segments: 4,
        }
    }

    #[test]
    fn only_a_candidate_better_by_the_margin_is_published() {
        let (i, better, slightly, worse) = (
            agreement(0.80),
            agreement(0.85),
            agreement(0.81),
            agreement(0.60),
        );
        assert_eq!(decide(Some(&i), Some(&better), 0.02), Decision::Publish);
        assert!(matches!(
            decide(Some(&i), Some(&slightly), 0.02),
            Decision::Keep(_)
        ));
        // A tie is no improvement, even with no margin.
        assert!(matches!(decide(Some(&i), Some(&i), 0.0), Decision::Keep(_)));
        assert!(matches!(
            decide(Some(&i), Some(&worse), 0.02),
            Decision::Keep(_)
        ));
        assert!(matches!(decide(Some(&i), None, 0.0), Decision::Keep(_)));
        assert!(matches!(
            decide(Some(&i), Some(&agreement(f64::NAN)), 0.0),
            Decision::Keep(_)
        ));
        // No incumbent figure: only a trusted candidate.
        assert_eq!(decide(None, Some(&better), 0.02), Decision::Publish);
        assert!(matches!(
            decide(None, Some(&agreement(0.3)), 0.02),
            Decision::Keep(_)
        ));
    }

    #[test]
    fn a_candidate_worse_on_the_reference_demonstrations_is_held_back() {
        let (i, same, worse) = (agreement(0.68), agreement(0.67), agreement(0.40));
        assert_eq!(guard(Some(&i), Some(&same), 0.02), None);
        let why = guard(Some(&i), Some(&worse), 0.02).expect("held back");
        assert!(why.contains("worse on the reference"), "{why}");
        assert!(guard(Some(&i), None, 0.02).is_some());
        // The incumbent not measurable there: nothing to hold against.
        assert_eq!(guard(None, Some(&worse), 0.02), None);
    }

    #[test]
    fn old_round_recordings_are_pruned() {
        let dir = tempfile::tempdir().expect("tempdir");
        for r in 1..=5u32 {
            std::fs::write(dir.path().join(format!("round-{r:03}.mcap")), b"x").expect("write");
            prune(dir.path(), r, 1);
        }
        let left: Vec<_> = (1..=5u32)
            .filter(|r| dir.path().join(format!("round-{r:03}.mcap")).exists())
            .collect();
        assert_eq!(left, vec![3, 4, 5]);
    }
}
