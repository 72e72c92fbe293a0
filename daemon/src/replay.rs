//! Replay of a flight recording (`tactiled --replay FILE`): the recorded inputs through the same
//! [`Machine`] the loop runs, with the recorded models, cycle by cycle; every output compared
//! bit for bit with the recorded one, and the first divergence reported with both values.
//!
//! A replay starts at the first keyframe and restarts at the next keyframe after a gap (records
//! the recorder dropped); at every later keyframe the replayed state itself is compared with the
//! recorded one. A file cut short (the daemon killed mid-write) replays up to its last complete
//! record, and the report says where it ends.
//!
//! With another model ([`replay`]'s `other`), the same inputs run under it instead and a
//! comparison is written: per-cycle twists of both (`compare.csv`); `tactile-train plot-replay`
//! draws it.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use tactile_core::model::Model;
use tactile_recording::{
    FlightCycle, FlightEvent, FlightEventKind, FlightKeyframe, Record, Recording,
    model_attachment_name,
};

use crate::machine::{Answer, Machine, MachineSnapshot, Rules};
use crate::recorder::{rules_from_header, snapshot_from_keyframe};
use crate::shared::Cmd;

/// The first output that differs.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// The cycle (the loop's count) where it happened.
    pub cycle: u64,
    /// The flight record number.
    pub n: u64,
    /// The sample's sequence number, if the cycle had a sample.
    pub sample_seq: Option<u64>,
    /// What differs, with the recorded and the replayed value.
    pub what: String,
}

/// What a replay found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplayReport {
    /// Cycle records in the file.
    pub cycles_recorded: u64,
    /// Cycles replayed and compared.
    pub cycles_replayed: u64,
    /// Of those, bit-identical in every output.
    pub identical: u64,
    /// Keyframes whose state the replay compared (after the one it started from).
    pub keyframes_checked: u64,
    /// Cycles before the first keyframe, or after a gap until the next one: not replayed.
    pub skipped: u64,
    /// Gaps (records the recorder dropped).
    pub gaps: u64,
    /// The first divergence, if any.
    pub first: Option<Divergence>,
    /// Divergent cycles in all.
    pub divergent: u64,
    /// Where the file is cut short or damaged, if it is.
    pub ends: Option<String>,
    /// The last cycle in the file (the loop's count).
    pub last_cycle: Option<u64>,
}

impl ReplayReport {
    /// Whether every replayed output was bit-identical.
    pub fn identical(&self) -> bool {
        self.first.is_none()
    }
}

/// Per-cycle twists of a replay under another model.
#[derive(Debug, Clone, Default)]
pub struct Comparison {
    /// (time since the first cycle replayed in s, as cycles x period; recorded twist; replayed
    /// twist).
    pub rows: Vec<(f64, [f64; 6], [f64; 6])>,
}

/// Equal bits (NaN equals NaN: a recording keeps no NaN payload).
fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

fn same_all(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| same(*x, *y))
}

/// Why a flight recording cannot be replayed (from where on).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be read.
    #[error(transparent)]
    Read(#[from] tactile_recording::RecordingError),
    /// Its header lacks the loop's rules.
    #[error(transparent)]
    Header(#[from] crate::recorder::RecorderError),
    /// The model file to replay under could not be loaded.
    #[error(transparent)]
    Model(#[from] crate::control::ModelFileError),
    /// It does not carry a model it ran.
    #[error(
        "the recording does not carry the model {name} that it ran; it cannot be replayed past \
         here"
    )]
    MissingModel {
        /// The attachment's name.
        name: String,
    },
    /// A model it carries is damaged.
    #[error("attachment {name}: {why}")]
    BadModel {
        /// The attachment's name.
        name: String,
        /// Why.
        why: String,
    },
    /// An event lacks what its kind needs.
    #[error("event {n} ({kind}) has no {what}")]
    Event {
        /// Its record number.
        n: u64,
        /// Its kind.
        kind: String,
        /// The missing field.
        what: &'static str,
    },
    /// A keyframe's servo state is out of range.
    #[error("keyframe {0}: the servo state is damaged (history head out of range)")]
    Keyframe(u64),
    /// No cycle records at all.
    #[error(
        "the recording has no /flight/cycle records: not a flight recording of tactiled (record \
         one with [recorder] mode = \"continuous\" or \"ring\")"
    )]
    NotFlight,
    /// The comparison could not be written.
    #[error("{}: {error}", path.display())]
    Write {
        /// The file or directory.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
}

/// The models of the recording, by hash, checked against their hash.
fn load_model(rec: &Recording, hash: &[u8; 32]) -> Result<Box<Model>, ReplayError> {
    let name = model_attachment_name(hash);
    let Some(a) = rec.attachment(&name) else {
        return Err(ReplayError::MissingModel { name });
    };
    let model = Model::from_safetensors(&a.data).map_err(|e| ReplayError::BadModel {
        name: name.clone(),
        why: e.to_string(),
    })?;
    if model.content_hash() != *hash {
        return Err(ReplayError::BadModel {
            why: format!(
                "its content hash is {}, not the name's",
                model.content_hash_hex()
            ),
            name,
        });
    }
    Ok(Box::new(model))
}

/// The snapshot without what a replay does not reproduce (times and the loop's own drops).
fn comparable(mut s: MachineSnapshot) -> String {
    s.report.compute_ns = 0;
    s.report.latency_ns = 0;
    s.report.dropped_reports = 0;
    // Debug prints every f64 with the shortest text that parses back to it: equal text is equal
    // bits (and NaN equals NaN).
    format!("{s:?}")
}

/// Compare a replayed answer with the recorded cycle; the first difference.
fn compare(c: &FlightCycle, m: &Machine, a: &Answer) -> Option<String> {
    let r = m.report();
    if !same_all(&c.twist, &a.twist) {
        return Some(format!(
            "twist: recorded {:?}, replayed {:?}",
            c.twist, a.twist
        ));
    }
    if (c.state, c.reason) != (r.state, r.reason) {
        return Some(format!(
            "state/reason: recorded {}/{}, replayed {}/{}",
            c.state, c.reason, r.state, r.reason
        ));
    }
    if !same_all(&c.latent, &r.latent) {
        return Some(format!(
            "latent: recorded {:?}, replayed {:?}",
            c.latent, r.latent
        ));
    }
    if !same(c.pressure, r.pressure) {
        return Some(format!(
            "pressure: recorded {:?}, replayed {:?}",
            c.pressure, r.pressure
        ));
    }
    let le = |v: Option<f64>| v.map(f64::to_bits);
    if le(c.latent_error) != le(a.latent_error) {
        return Some(format!(
            "latent error: recorded {:?}, replayed {:?}",
            c.latent_error, a.latent_error
        ));
    }
    if c.stepped != a.stepped || c.cycle != r.cycles {
        return Some(format!(
            "step/cycle: recorded stepped {} at cycle {}, replayed stepped {} at cycle {}",
            c.stepped, c.cycle, a.stepped, r.cycles
        ));
    }
    None
}

fn cmd_of(
    e: &FlightEvent,
    rec: &Recording,
    other: Option<&(Box<Model>, [u8; 32])>,
) -> Result<Option<Cmd>, ReplayError> {
    let need = |what: &'static str| ReplayError::Event {
        n: e.n,
        kind: format!("{:?}", e.event),
        what,
    };
    Ok(Some(match e.event {
        FlightEventKind::Dropped => return Ok(None),
        FlightEventKind::SetTarget => {
            Cmd::SetTarget(e.target.ok_or_else(|| need("target"))?.into())
        }
        FlightEventKind::ClearTarget => Cmd::ClearTarget,
        FlightEventKind::Enable => Cmd::Enable(true),
        FlightEventKind::Disable => Cmd::Enable(false),
        FlightEventKind::Calibrate => Cmd::Calibrate(e.samples.ok_or_else(|| need("samples"))?),
        FlightEventKind::SwapModel => {
            let hash = e.model_hash.ok_or_else(|| need("model_hash"))?;
            match other {
                Some((m, h)) => Cmd::SwapModel(m.clone(), *h),
                None => Cmd::SwapModel(load_model(rec, &hash)?, hash),
            }
        }
        FlightEventKind::Params => Cmd::Params(e.params.ok_or_else(|| need("params"))?),
    }))
}

/// Replay `rec`; under `other` (a model and its hash) instead of the recorded models when given,
/// collecting the twists of both.
pub fn replay_recording(
    rec: &Recording,
    other: Option<&(Box<Model>, [u8; 32])>,
) -> Result<(ReplayReport, Comparison), ReplayError> {
    let mut r = Replayer {
        rec,
        other,
        rules: rules_from_header(&rec.header)?,
        report: ReplayReport {
            ends: rec.damage.as_ref().map(|d| d.to_string()),
            ..ReplayReport::default()
        },
        comparison: Comparison::default(),
        machine: None,
        t0: None,
    };
    let mut last_n: Option<u64> = None;
    for record in &rec.records {
        let n = match record {
            Record::Cycle(c) => c.n,
            Record::Event(e) => e.n,
            Record::Keyframe(k) => k.n,
            _ => continue,
        };
        let gap = last_n.is_some_and(|l| n > l + 1)
            || matches!(record, Record::Event(e) if e.event == FlightEventKind::Dropped);
        if gap {
            r.report.gaps += 1;
            r.machine = None;
        }
        last_n = Some(n);
        match record {
            Record::Keyframe(k) => r.keyframe(n, k)?,
            Record::Event(e) => {
                if let Some(m) = r.machine.as_mut()
                    && let Some(cmd) = cmd_of(e, rec, other)?
                {
                    drop(m.apply(cmd));
                }
            }
            Record::Cycle(c) => r.cycle(n, c),
            _ => {}
        }
    }
    if r.report.cycles_recorded == 0 {
        return Err(ReplayError::NotFlight);
    }
    Ok((r.report, r.comparison))
}

/// A replay under way: the machine (from the last keyframe after a gap), the report so far.
struct Replayer<'a> {
    rec: &'a Recording,
    other: Option<&'a (Box<Model>, [u8; 32])>,
    rules: Rules,
    report: ReplayReport,
    comparison: Comparison,
    machine: Option<Machine>,
    /// The first replayed cycle's count (the comparison's time origin).
    t0: Option<u64>,
}

impl Replayer<'_> {
    /// Keyframe `n`: the start of a machine (the first, or the first after a gap), else a check
    /// of the replayed state against the recorded one (not under another model).
    fn keyframe(&mut self, n: u64, k: &FlightKeyframe) -> Result<(), ReplayError> {
        let snap = snapshot_from_keyframe(k);
        match &self.machine {
            Some(m) if self.other.is_none() => {
                self.report.keyframes_checked += 1;
                let (got, want) = (comparable(m.snapshot()), comparable(snap));
                if got != want && self.report.first.is_none() {
                    self.report.first = Some(Divergence {
                        cycle: snap.report.cycles,
                        n,
                        sample_seq: None,
                        what: format!(
                            "the loop's state at keyframe {n}: recorded {want}, replayed {got}"
                        ),
                    });
                }
            }
            Some(_) => {}
            None => {
                let model = match (self.other, snap.has_model) {
                    (Some((m, _)), _) => Some(m.clone()),
                    (None, true) => Some(load_model(self.rec, &snap.model_hash)?),
                    (None, false) => None,
                };
                let m =
                    Machine::restore(self.rules, &snap, model).ok_or(ReplayError::Keyframe(n))?;
                self.machine = Some(m);
            }
        }
        Ok(())
    }

    /// Cycle record `n`: run it through the machine (skipped without one) and compare the
    /// outputs with the recorded ones.
    fn cycle(&mut self, n: u64, c: &FlightCycle) {
        self.report.cycles_recorded += 1;
        self.report.last_cycle = Some(c.cycle);
        let Some(m) = self.machine.as_mut() else {
            self.report.skipped += 1;
            return;
        };
        let answer = match &c.sample {
            Some(s) => m.cycle(s, c.robot.as_ref()),
            None => m.miss(),
        };
        self.report.cycles_replayed += 1;
        match compare(c, m, &answer) {
            None => self.report.identical += 1,
            Some(what) => {
                self.report.divergent += 1;
                if self.report.first.is_none() {
                    self.report.first = Some(Divergence {
                        cycle: c.cycle,
                        n,
                        sample_seq: c.sample.map(|s| s.seq),
                        what,
                    });
                }
            }
        }
        // The loop's own time base (cycles x period): in lockstep simulation the wall clock
        // between cycles says nothing.
        let start = *self.t0.get_or_insert(c.cycle);
        self.comparison.rows.push((
            c.cycle.saturating_sub(start) as f64 * self.rules.period_ns as f64 * 1e-9,
            c.twist,
            answer.twist,
        ));
    }
}

/// The report as text (what `tactiled --replay` prints).
pub fn report_text(path: &Path, r: &ReplayReport, other: Option<&Path>) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "replay of {}", path.display());
    if let Some(m) = other {
        let _ = writeln!(s, "  under model {} (not the recorded ones)", m.display());
    }
    let _ = writeln!(
        s,
        "  {} cycles recorded, {} replayed, {} bit-identical, {} divergent; {} keyframes compared",
        r.cycles_recorded, r.cycles_replayed, r.identical, r.divergent, r.keyframes_checked
    );
    if r.skipped > 0 || r.gaps > 0 {
        let _ = writeln!(
            s,
            "  {} cycles not replayed ({} gaps of dropped records; a replay resumes at the next keyframe)",
            r.skipped, r.gaps
        );
    }
    match &r.first {
        None if other.is_none() => {
            let _ = writeln!(
                s,
                "  every replayed output is bit-identical to the recording"
            );
        }
        None => {}
        Some(d) if other.is_some() => {
            let _ = writeln!(
                s,
                "  the outputs first differ at cycle {} (sample {}), as expected under another model",
                d.cycle,
                d.sample_seq
                    .map_or_else(|| "none".to_owned(), |q| q.to_string())
            );
        }
        Some(d) => {
            let seq = d
                .sample_seq
                .map_or_else(String::new, |q| format!(", sample {q}"));
            let _ = writeln!(
                s,
                "  first divergence at cycle {} (record {}{seq}): {}",
                d.cycle, d.n, d.what
            );
        }
    }
    if let Some(e) = &r.ends {
        let last = r
            .last_cycle
            .map_or_else(|| "none".to_owned(), |c| c.to_string());
        let _ = writeln!(
            s,
            "  the file is cut short ({e}); replayed up to its last complete record, cycle {last}"
        );
    }
    s
}

/// Write the comparison of a replay under another model: `compare.csv` in `dir` (its figure:
/// `tactile-train plot-replay DIR/compare.csv`; the daemon links no plotting crate).
pub fn write_comparison(dir: &Path, c: &Comparison) -> Result<Vec<PathBuf>, ReplayError> {
    std::fs::create_dir_all(dir).map_err(|error| ReplayError::Write {
        path: dir.to_owned(),
        error,
    })?;
    let csv = dir.join("compare.csv");
    let mut text = String::from(
        "t_s,rec_vx,rec_vy,rec_vz,rec_wx,rec_wy,rec_wz,new_vx,new_vy,new_vz,new_wx,new_wy,new_wz,diff_linear,diff_angular\n",
    );
    for (t, a, b) in &c.rows {
        let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| y - x).collect();
        let lin = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let ang = (d[3] * d[3] + d[4] * d[4] + d[5] * d[5]).sqrt();
        let _ = write!(text, "{t}");
        for v in a.iter().chain(b) {
            let _ = write!(text, ",{v}");
        }
        let _ = writeln!(text, ",{lin},{ang}");
    }
    std::fs::write(&csv, text).map_err(|error| ReplayError::Write {
        path: csv.clone(),
        error,
    })?;
    Ok(vec![csv])
}

/// Summary of the per-cycle twist differences: (mean, max) of the linear (m/s) and angular
/// (rad/s) difference norms.
pub fn differences(c: &Comparison) -> ((f64, f64), (f64, f64)) {
    let mut lin = (0.0, 0.0f64);
    let mut ang = (0.0, 0.0f64);
    for (_, a, b) in &c.rows {
        let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| y - x).collect();
        let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let w = (d[3] * d[3] + d[4] * d[4] + d[5] * d[5]).sqrt();
        lin = (lin.0 + l, lin.1.max(l));
        ang = (ang.0 + w, ang.1.max(w));
    }
    let n = c.rows.len().max(1) as f64;
    ((lin.0 / n, lin.1), (ang.0 / n, ang.1))
}

/// Read `path` and replay it (see [`replay_recording`]); `other` is a model file to replay
/// under instead of the recorded ones.
pub fn replay(
    path: &Path,
    other: Option<&Path>,
) -> Result<(ReplayReport, Comparison), ReplayError> {
    let rec = Recording::read(path)?;
    let other = match other {
        None => None,
        Some(p) => {
            let loaded = crate::control::load_model_file(p, None)?;
            Some((Box::new(loaded.model), loaded.hash))
        }
    };
    replay_recording(&rec, other.as_ref())
}
