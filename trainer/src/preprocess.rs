//! From a recording to training data (DESIGN.md §4, the paper's section III-A):
//!
//! 1. **Offsets** from off-contact samples. Contact lowers every reading, so the resting level
//!    is the typical reading when nothing touches: a first estimate is the per-electrode median
//!    of the recording's first samples (a demonstration starts off contact); with it each sample
//!    is classified, and every off-contact stretch then gives fresh offsets for the contact that
//!    follows it, which follows the sensor's slow thermal drift.
//! 2. **Low-pass** at the configured cutoff (1 Hz): zero-phase forward-backward by default (no
//!    lag against the actions), or causal like the live loop (an option, to measure which serves
//!    the closed loop better).
//! 3. **Pressure** `p = -mean(s)` and **segmentation**: the contact segments are the maximal runs
//!    with `p` at or above the contact threshold (the zero crossings of `p - threshold`); samples
//!    below it are excluded.
//! 4. **Actions**: the end-effector twist of every robot state (executed, base frame) turned into
//!    the end-effector frame with that state's `R_e`, averaged over each model step.
//! 5. **Tuples** `(s_{t-1}, a_{t-1}, s_t, a_t, s_{t+1})` at each configured step (29 to 33
//!    samples), all three samples inside one segment.
//! 6. **Split** 85 / 7.5 / 7.5, seeded, by blocks of `data.split_block_s` (2 s) of the contact
//!    segments: with few demonstrations every place on the skin is touched by one contact, and a
//!    split by whole contacts (`split_block_s = 0`, the paper's) would leave the places of the
//!    held-out ones out of training altogether (docs/VALIDATION.md); tuples and validation pairs
//!    stay within one run of blocks of one split, so held-out data never leaks into training.

use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use tactile_config::{DataSection, FilterMode};
use tactile_core::filter::{Biquad, CausalLowPass, zero_phase};
use tactile_core::{N_ELECTRODES, Reading};
use tactile_recording::{Record, Recording};

/// Samples at the start of a recording whose median is the first offset estimate.
pub const FIRST_OFFSET_SAMPLES: usize = 50;
/// Off-contact samples needed before a stretch gives fresh offsets.
pub const MIN_OFF_CONTACT: usize = 20;
/// Padding of the zero-phase filter (samples).
const PAD: usize = 100;

/// One tactile sample after preprocessing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Sequence number in the recording.
    pub seq: u64,
    /// Time stamp (ns).
    pub timestamp_ns: u64,
    /// Tared, filtered reading (counts).
    pub reading: [f64; N_ELECTRODES],
    /// `p = -mean(reading)`.
    pub pressure: f64,
    /// Contact segment, or `None` below the threshold.
    pub segment: Option<u32>,
    /// Mean end-effector twist (end-effector frame) from this sample to the next one.
    pub twist_ee: [f64; 6],
    /// The finger's pose at this sample (base frame: position in m, rotation row-major): the
    /// latest robot state stamped at or before it; `None` before the first.
    pub pose: Option<([f64; 3], [f64; 9])>,
}

/// A training tuple: indices into [`Dataset::samples`] and the actions over its two steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tuple {
    /// Model step (samples).
    pub step: u32,
    /// `t - step`, `t`, `t + step`.
    pub index: [usize; 3],
    /// `a_{t-1}`: mean end-effector twist over `[t - step, t)`.
    pub a_prev: [f64; 6],
    /// `a_t`: mean end-effector twist over `[t, t + step)`.
    pub a_t: [f64; 6],
}

/// Which split.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// Training.
    Train,
    /// Validation.
    Validation,
    /// Test.
    Test,
}

/// A contact segment, or a block of one (`data.split_block_s`): the unit of the split.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// First sample index.
    pub start: usize,
    /// One past the last.
    pub end: usize,
    /// Its split.
    pub split: Split,
    /// The contact it is (a block of): blocks of one contact share it.
    pub contact: u32,
}

/// Everything training needs from one recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Every tactile sample, in order.
    pub samples: Vec<Sample>,
    /// Contact segments.
    pub segments: Vec<Segment>,
    /// Tuples, in order of `t`.
    pub tuples: Vec<Tuple>,
}

impl Dataset {
    /// Indices of the in-contact samples of `split`.
    pub fn contact_samples(&self, split: Split) -> Vec<usize> {
        self.segments
            .iter()
            .filter(|s| s.split == split)
            .flat_map(|s| s.start..s.end)
            .collect()
    }

    /// The runs of `split`: maximal stretches of consecutive blocks of one contact in it, as
    /// sample ranges (with whole contacts as the unit, its contact segments).
    pub fn runs(&self, split: Split) -> Vec<std::ops::Range<usize>> {
        runs(&self.segments)
            .into_iter()
            .filter(|(_, sp)| *sp == split)
            .map(|(r, _)| r)
            .collect()
    }

    /// The tuples of `split`.
    pub fn tuples_of(&self, split: Split) -> Vec<&Tuple> {
        self.tuples
            .iter()
            .filter(|t| {
                self.samples[t.index[1]]
                    .segment
                    .is_some_and(|s| self.segments[s as usize].split == split)
            })
            .collect()
    }
}

/// Why a recording gave no training data.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PreprocessError {
    /// Not enough tactile samples.
    #[error(
        "the recording has {found} tactile samples; at least {needed} are needed (is it a \
         recording of tactile-sim demos or tactile-train record?)"
    )]
    TooFewSamples {
        /// Found.
        found: usize,
        /// Needed.
        needed: usize,
    },
    /// No robot states, so no actions.
    #[error("the recording has no robot states on /robot/state: actions cannot be computed")]
    NoRobotStates,
    /// No contact at all.
    #[error(
        "no sample reaches the contact threshold of {threshold} counts (largest pressure \
         {largest:.1}); lower data.contact_threshold or check the recording"
    )]
    NoContact {
        /// Threshold.
        threshold: f64,
        /// Largest pressure seen.
        largest: f64,
    },
    /// A split came out empty.
    #[error(
        "the {split} split is empty ({segments} blocks of contact in all, data.split_block_s \
         long); record more demonstrations, or change data.split or data.split_block_s"
    )]
    EmptySplit {
        /// Which.
        split: &'static str,
        /// Segments available.
        segments: usize,
    },
    /// A configuration value that makes no sense here.
    #[error("{0}")]
    Config(String),
}

/// Preprocess `rec` with the `[data]` settings.
pub fn preprocess(rec: &Recording, cfg: &DataSection) -> Result<Dataset, PreprocessError> {
    let tactile: Vec<_> = rec
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Tactile(s) => Some(*s),
            _ => None,
        })
        .collect();
    let robot: Vec<_> = rec
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Robot(s) => Some(*s),
            _ => None,
        })
        .collect();
    let needed =
        FIRST_OFFSET_SAMPLES + 2 * cfg.step_samples.iter().copied().max().unwrap_or(31) as usize;
    if tactile.len() < needed {
        return Err(PreprocessError::TooFewSamples {
            found: tactile.len(),
            needed,
        });
    }
    if robot.is_empty() {
        return Err(PreprocessError::NoRobotStates);
    }
    let n = tactile.len();
    let raw: Vec<Reading> = tactile
        .iter()
        .map(|s| Reading::from_fn(|i, _| f64::from(s.counts[i])))
        .collect();
    let threshold = cfg.contact_threshold;
    // 1-2. Offsets, low-pass.
    let offsets = offsets(&raw, threshold);
    let tared: Vec<Reading> = raw.iter().zip(&offsets).map(|(r, o)| r - o).collect();
    let filtered = low_pass(&tared, cfg)?;
    // 3. Pressure and segments.
    let pressure: Vec<f64> = filtered.iter().map(tactile_core::pressure).collect();
    let seqs: Vec<u64> = tactile.iter().map(|s| s.seq).collect();
    let (segments, seg_of) = contact_segments(&pressure, &seqs, threshold);
    if segments.is_empty() {
        let largest = pressure.iter().copied().fold(f64::MIN, f64::max);
        return Err(PreprocessError::NoContact { threshold, largest });
    }
    // 4. Actions: mean end-effector twist between consecutive samples.
    let twist_ee = per_sample_twists(&tactile, &robot);
    let poses = per_sample_poses(&tactile, &robot);
    let block = (cfg.split_block_s * f64::from(tactile_ipc::TACTILE_RATE_HZ)).round() as usize;
    let (mut segments, seg_of) = blocks(&segments, &seg_of, block);
    let samples: Vec<Sample> = (0..n)
        .map(|i| {
            let mut reading = [0.0; N_ELECTRODES];
            reading.copy_from_slice(filtered[i].as_slice());
            Sample {
                seq: tactile[i].seq,
                timestamp_ns: tactile[i].timestamp_ns,
                reading,
                pressure: pressure[i],
                segment: seg_of[i],
                twist_ee: twist_ee[i],
                pose: poses[i],
            }
        })
        .collect();
    // 5-6. The split by segment (or block); tuples within one run of a split.
    split_segments(&mut segments, cfg)?;
    let tuples = tuples(&segments, &samples, &cfg.step_samples);
    Ok(Dataset {
        samples,
        segments,
        tuples,
    })
}

/// Step 1, the offsets of every sample: a first estimate from the first samples, which
/// classifies the samples off contact; then, per stretch off contact long enough, the mean of
/// the stretch without its edges (the finger may still be lifting), held until the next one.
fn offsets(raw: &[Reading], threshold: f64) -> Vec<Reading> {
    let n = raw.len();
    let first = first_estimate(raw, threshold);
    let off: Vec<bool> = raw
        .iter()
        .map(|r| tactile_core::pressure(&(r - first)) < 0.5 * threshold)
        .collect();
    let mut offsets = vec![first; n];
    let mut current = first;
    let mut i = 0;
    while i < n {
        if off[i] {
            let j = (i..n).find(|&j| !off[j]).unwrap_or(n);
            if j - i >= MIN_OFF_CONTACT {
                let a = i + (j - i) / 4;
                let b = j - (j - i) / 4;
                current = raw[a..b].iter().sum::<Reading>() / (b - a) as f64;
            }
            for o in &mut offsets[i..j] {
                *o = current;
            }
            i = j;
        } else {
            offsets[i] = current;
            i += 1;
        }
    }
    offsets
}

/// The first offset estimate: the median of the first [`FIRST_OFFSET_SAMPLES`], unless a later
/// block of as many is pressed less than they are by more than half the threshold: then the
/// recording began in contact (a window of a working servo, `tactile-train adapt`, starts where
/// the servo holds a target), and that least pressed block's median is the estimate. A recording
/// that starts off contact, as a demonstration does, keeps its first samples' estimate.
fn first_estimate(raw: &[Reading], threshold: f64) -> Reading {
    let k = FIRST_OFFSET_SAMPLES.min(raw.len()).max(1);
    let first = median_reading(&raw[..k.min(raw.len())]);
    let relief = |m: &Reading| tactile_core::pressure(&(m - first));
    raw.chunks_exact(k)
        .map(median_reading)
        .min_by(|a, b| relief(a).total_cmp(&relief(b)))
        .filter(|m| relief(m) < -0.5 * threshold)
        .unwrap_or(first)
}

/// Step 2, the low-pass per electrode (zero-phase, or causal as the daemon's).
fn low_pass(tared: &[Reading], cfg: &DataSection) -> Result<Vec<Reading>, PreprocessError> {
    let coeffs =
        Biquad::butterworth_low_pass(f64::from(tactile_ipc::TACTILE_RATE_HZ), cfg.cutoff_hz)
            .map_err(|e| PreprocessError::Config(format!("data.cutoff_hz: {e}")))?;
    Ok(match cfg.filter {
        FilterMode::ZeroPhase => {
            let mut out = tared.to_vec();
            let mut column = vec![0.0; tared.len()];
            for e in 0..N_ELECTRODES {
                for (c, r) in column.iter_mut().zip(tared) {
                    *c = r[e];
                }
                zero_phase(&coeffs, &mut column, PAD);
                for (o, c) in out.iter_mut().zip(&column) {
                    o[e] = *c;
                }
            }
            out
        }
        FilterMode::Causal => {
            let mut f = CausalLowPass::new(coeffs);
            tared.iter().map(|r| f.step(r)).collect()
        }
    })
}

/// Step 3, the contact segments (pressure at or above `threshold`), all in the training split
/// until [`split_segments`], and each sample's segment. A gap in the sequence numbers `seqs`
/// (samples a live recording lost) ends a segment, so that no tuple's step spans one.
fn contact_segments(
    pressure: &[f64],
    seqs: &[u64],
    threshold: f64,
) -> (Vec<Segment>, Vec<Option<u32>>) {
    let n = pressure.len();
    let mut segments = Vec::new();
    let mut seg_of = vec![None; n];
    let mut i = 0;
    while i < n {
        if pressure[i] >= threshold {
            let j = (i + 1..n)
                .find(|&j| pressure[j] < threshold || seqs[j] != seqs[j - 1].wrapping_add(1))
                .unwrap_or(n);
            for s in &mut seg_of[i..j] {
                *s = Some(segments.len() as u32);
            }
            segments.push(Segment {
                start: i,
                end: j,
                split: Split::Train,
                contact: segments.len() as u32,
            });
            i = j;
        } else {
            i += 1;
        }
    }
    (segments, seg_of)
}

/// Step 3b, the contact segments cut into blocks of `block` samples (the last block of a contact
/// takes the rest, and a contact shorter than two blocks stays whole), the unit of the split;
/// `block` 0: whole contacts. Each sample's block.
fn blocks(
    contacts: &[Segment],
    seg_of: &[Option<u32>],
    block: usize,
) -> (Vec<Segment>, Vec<Option<u32>>) {
    if block == 0 {
        return (contacts.to_vec(), seg_of.to_vec());
    }
    let mut out = Vec::new();
    let mut of = vec![None; seg_of.len()];
    for c in contacts {
        let n = ((c.end - c.start) / block).max(1);
        for b in 0..n {
            let start = c.start + b * block;
            let end = if b + 1 == n { c.end } else { start + block };
            for o in &mut of[start..end] {
                *o = Some(out.len() as u32);
            }
            out.push(Segment { start, end, ..*c });
        }
    }
    (out, of)
}

/// The maximal stretches of consecutive segments (blocks) of one contact in one split, as
/// sample ranges with their split.
fn runs(segments: &[Segment]) -> Vec<(std::ops::Range<usize>, Split)> {
    let mut out: Vec<(std::ops::Range<usize>, Split, u32)> = Vec::new();
    for s in segments {
        match out.last_mut() {
            Some((r, sp, c)) if *c == s.contact && *sp == s.split && r.end == s.start => {
                r.end = s.end;
            }
            _ => out.push((s.start..s.end, s.split, s.contact)),
        }
    }
    out.into_iter().map(|(r, sp, _)| (r, sp)).collect()
}

/// Step 5, every tuple `(t - k, t, t + k)` of each step `k` within one run of a split.
fn tuples(segments: &[Segment], samples: &[Sample], steps: &[u32]) -> Vec<Tuple> {
    let mut tuples = Vec::new();
    for (seg, _) in runs(segments) {
        for t in seg.clone() {
            for &k in steps {
                let k = k as usize;
                if t < seg.start + k || t + k >= seg.end {
                    continue;
                }
                tuples.push(Tuple {
                    step: k as u32,
                    index: [t - k, t, t + k],
                    a_prev: mean_twist(&samples[t - k..t]),
                    a_t: mean_twist(&samples[t..t + k]),
                });
            }
        }
    }
    tuples
}

/// Step 6, the split by segment: segments in a seeded order, each in the split its middle
/// sample falls in by `cfg.split`; every split must get one.
fn split_segments(segments: &mut [Segment], cfg: &DataSection) -> Result<(), PreprocessError> {
    let mut order: Vec<usize> = (0..segments.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(cfg.seed));
    let total: usize = segments.iter().map(|s| s.end - s.start).sum();
    let train_until = cfg.split[0] * total as f64;
    let val_until = (cfg.split[0] + cfg.split[1]) * total as f64;
    let mut acc = 0usize;
    for &k in &order {
        let len = segments[k].end - segments[k].start;
        let mid = acc as f64 + len as f64 / 2.0;
        segments[k].split = if mid < train_until {
            Split::Train
        } else if mid < val_until {
            Split::Validation
        } else {
            Split::Test
        };
        acc += len;
    }
    for (split, name) in [
        (Split::Train, "training"),
        (Split::Validation, "validation"),
        (Split::Test, "test"),
    ] {
        if !segments.iter().any(|s| s.split == split) {
            return Err(PreprocessError::EmptySplit {
                split: name,
                segments: segments.len(),
            });
        }
    }
    Ok(())
}

fn median_reading(rs: &[Reading]) -> Reading {
    Reading::from_fn(|e, _| {
        let mut v: Vec<f64> = rs.iter().map(|r| r[e]).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    })
}

/// The mean of [`Sample::twist_ee`] over `samples` (an action over a step); zeros if empty.
pub fn mean_twist(samples: &[Sample]) -> [f64; 6] {
    let mut out = [0.0; 6];
    for s in samples {
        for (o, v) in out.iter_mut().zip(&s.twist_ee) {
            *o += v;
        }
    }
    let n = samples.len().max(1) as f64;
    out.map(|v| v / n)
}

/// For each tactile sample, the pose of the latest robot state stamped at or before it.
fn per_sample_poses(
    tactile: &[tactile_ipc::TactileSample],
    robot: &[tactile_ipc::RobotState],
) -> Vec<Option<([f64; 3], [f64; 9])>> {
    let mut r = 0;
    tactile
        .iter()
        .map(|s| {
            while r < robot.len() && robot[r].timestamp_ns <= s.timestamp_ns {
                r += 1;
            }
            r.checked_sub(1)
                .map(|k| (robot[k].ee_position, robot[k].ee_rotation))
        })
        .collect()
}

/// For each tactile sample, the mean end-effector twist (end-effector frame) of the robot states
/// stamped after it and up to the next sample (the motion that happens over that period).
fn per_sample_twists(
    tactile: &[tactile_ipc::TactileSample],
    robot: &[tactile_ipc::RobotState],
) -> Vec<[f64; 6]> {
    let mut out = vec![[0.0; 6]; tactile.len()];
    let mut r = 0;
    for i in 0..tactile.len() {
        let t0 = tactile[i].timestamp_ns;
        let t1 = tactile.get(i + 1).map_or(u64::MAX, |s| s.timestamp_ns);
        while r < robot.len() && robot[r].timestamp_ns <= t0 {
            r += 1;
        }
        let mut sum = [0.0; 6];
        let mut count = 0;
        let mut k = r;
        while k < robot.len() && robot[k].timestamp_ns <= t1 {
            let rot = Matrix3::from_row_slice(&robot[k].ee_rotation).transpose();
            let v = rot
                * Vector3::new(
                    robot[k].ee_twist[0],
                    robot[k].ee_twist[1],
                    robot[k].ee_twist[2],
                );
            let w = rot
                * Vector3::new(
                    robot[k].ee_twist[3],
                    robot[k].ee_twist[4],
                    robot[k].ee_twist[5],
                );
            for (s, x) in sum.iter_mut().zip([v.x, v.y, v.z, w.x, w.y, w.z]) {
                *s += x;
            }
            count += 1;
            k += 1;
        }
        if count > 0 {
            out[i] = sum.map(|v| v / f64::from(count));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A resting level with a little per-electrode spread, `pressed` counts lower in contact.
    fn reading(pressed: f64) -> Reading {
        Reading::from_fn(|e, _| 2000.0 + e as f64 - pressed)
    }

    #[test]
    fn a_recording_that_starts_in_contact_is_tared_from_its_off_contact_stretch() {
        // 100 samples pressed by 40 counts, 100 at rest, 100 pressed again.
        let raw: Vec<Reading> = (0..300)
            .map(|i| reading(if (100..200).contains(&i) { 0.0 } else { 40.0 }))
            .collect();
        let off = offsets(&raw, 10.0);
        for (i, o) in off.iter().enumerate() {
            let p = tactile_core::pressure(&(raw[i] - o));
            let expected = if (100..200).contains(&i) { 0.0 } else { 40.0 };
            assert!((p - expected).abs() < 1e-9, "sample {i}: pressure {p}");
        }
    }

    #[test]
    fn a_recording_that_starts_off_contact_keeps_its_first_estimate() {
        // At rest, then pressed, then at rest 3 counts higher (drift): the first 50 samples'
        // median is the estimate, as before.
        let raw: Vec<Reading> = (0..300)
            .map(|i| match i {
                0..100 => reading(0.0),
                100..200 => reading(40.0),
                _ => reading(-3.0),
            })
            .collect();
        assert_eq!(first_estimate(&raw, 10.0), reading(0.0));
        let off = offsets(&raw, 10.0);
        assert_eq!(off[150], reading(0.0));
        assert_eq!(off[250], reading(-3.0));
    }
}
