//! Watching the sensor while the loop runs, without a person: failed electrodes found from the
//! raw counts ([`SensorWatch::observe`]), and the offsets re-tared while the finger is off
//! contact ([`SensorWatch::tare_step`]), which follows a real BioTac's baselines as it warms.
//!
//! **Failed electrodes.** A real electrode always shows its noise; one that does not, or that
//! is far noisier than the others, has failed:
//!
//! - *stuck* (frozen, or dead at its offset): the same count for [`STUCK_SAMPLES`] samples in a
//!   row;
//! - *at the rail* (an open or shorted connection): at 0 or 4095 for [`RAIL_SAMPLES`] samples;
//! - *noisy*: the median of its last [`WINDOW`] second differences (a smooth change of the
//!   reading, as contact makes, cancels in them; a single spike or step does not move a median)
//!   above [`NOISY_RATIO`] times the median electrode's and above [`NOISY_FLOOR`] counts.
//!
//! When more than [`MAX_FAILED`] electrodes meet a rule at once, the rule flags none: that is a
//! noise-free source (a test's constant samples) or the whole sensor moving, not failures.
//!
//! **Re-tare.** Off contact means a pressure, with the offsets in use, below half the contact
//! threshold; while the servo is enabled, a re-tare that would take readings heavier than the
//! offsets in use (a light touch looks so: the finger resting on the surface under half the
//! threshold) is dropped, so a servo that ends on a light touch cannot ratchet the offsets into
//! the touch. After [`TARE_GUARD`] such samples in a row (the skin relaxing after a release),
//! the next `samples` are averaged into new offsets, which take over; contact at any point
//! drops the average, so no reading in or near contact ever becomes an offset. Failed
//! electrodes keep theirs. A drift larger than half the contact threshold between two
//! off-contact stretches reads as contact and needs a `calibrate`.
//!
//! Everything is fixed size, allocation-free and plain data (a flight recorder's keyframe holds
//! it, so a replay from any keyframe decides as the original did).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::{N_ELECTRODES, Reading};

/// Second differences kept per electrode for the noise rule.
pub const WINDOW: usize = 16;
/// The same count this many samples in a row: stuck (0.5 s at 100 Hz).
pub const STUCK_SAMPLES: u32 = 50;
/// At 0 or 4095 this many samples in a row: at the rail.
pub const RAIL_SAMPLES: u32 = 5;
/// Noisy: a median second difference this many times the median electrode's...
pub const NOISY_RATIO: u32 = 6;
/// ... and above this (counts).
pub const NOISY_FLOOR: u16 = 10;
/// More electrodes than this meeting a rule at once: none is flagged by it.
pub const MAX_FAILED: usize = 3;
/// While servoing, the largest mean pressure (a fraction of the contact threshold) a re-tare may
/// take for the baseline: the noise of an off-contact average, not a touch (1/20: half a count
/// for the shipped models' threshold of 10).
pub const SERVOING_TARE_MARGIN: f64 = 0.05;

/// Off-contact samples in a row before a re-tare starts averaging.
pub const TARE_GUARD: u32 = 20;
/// The largest converter count.
const RAIL_HIGH: u16 = 4095;

/// How an electrode failed (on the wire, `ServoStatus::electrode_fault`, whose
/// `tactile_ipc::electrode_fault_text` describes the codes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum ElectrodeFault {
    /// Working.
    #[default]
    None = 0,
    /// The same count for [`STUCK_SAMPLES`] samples: frozen, or dead at its offset.
    Stuck = 1,
    /// At 0 or 4095: an open or shorted connection.
    Rail = 2,
    /// Far noisier than the others.
    Noisy = 3,
}

impl ElectrodeFault {
    /// The fault of a wire code (unknown codes: `None`).
    pub fn from_code(c: u8) -> Self {
        match c {
            1 => Self::Stuck,
            2 => Self::Rail,
            3 => Self::Noisy,
            _ => Self::None,
        }
    }
}

/// The watch's state (module doc). Plain data.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SensorWatch {
    /// The last two counts of each electrode.
    last: [[u16; 2]; N_ELECTRODES],
    /// Samples seen (saturating).
    seen: u32,
    /// Samples in a row at the same count, per electrode.
    same_run: [u32; N_ELECTRODES],
    /// Samples in a row at 0 or 4095, per electrode.
    rail_run: [u32; N_ELECTRODES],
    /// The last [`WINDOW`] absolute second differences, per electrode (a ring at `head`).
    diffs: [[u16; WINDOW]; N_ELECTRODES],
    /// Where the next second difference goes in `diffs`.
    head: u32,
    /// The fault of each electrode ([`ElectrodeFault`] codes).
    faults: [u8; N_ELECTRODES],
    /// Off-contact samples in a row.
    off_run: u32,
    /// The re-tare's running sum of raw readings.
    tare_sum: [f64; N_ELECTRODES],
    /// The readings in `tare_sum`.
    tare_count: u32,
}

impl Default for SensorWatch {
    fn default() -> Self {
        Self {
            last: [[0; 2]; N_ELECTRODES],
            seen: 0,
            same_run: [0; N_ELECTRODES],
            rail_run: [0; N_ELECTRODES],
            diffs: [[0; WINDOW]; N_ELECTRODES],
            head: 0,
            faults: [0; N_ELECTRODES],
            off_run: 0,
            tare_sum: [0.0; N_ELECTRODES],
            tare_count: 0,
        }
    }
}

/// The median of `v` (sorted in place; `v` is small).
fn median(v: &mut [u16]) -> u16 {
    let mid = v.len() / 2;
    *v.select_nth_unstable(mid).1
}

impl SensorWatch {
    /// Take one sample's raw counts; `true` when the set of failed electrodes changed.
    pub fn observe(&mut self, counts: &[u16; N_ELECTRODES]) -> bool {
        let head = self.head as usize % WINDOW;
        for (i, &c) in counts.iter().enumerate() {
            let [a, b] = self.last[i];
            if self.seen >= 1 && c == b {
                self.same_run[i] = self.same_run[i].saturating_add(1);
            } else {
                self.same_run[i] = 1;
            }
            if c == 0 || c >= RAIL_HIGH {
                self.rail_run[i] = self.rail_run[i].saturating_add(1);
            } else {
                self.rail_run[i] = 0;
            }
            if self.seen >= 2 {
                let d2 = i32::from(c) - 2 * i32::from(b) + i32::from(a);
                self.diffs[i][head] = d2.unsigned_abs().min(u32::from(u16::MAX)) as u16;
            }
            self.last[i] = [b, c];
        }
        self.seen = self.seen.saturating_add(1);
        if self.seen > 2 {
            self.head = ((head + 1) % WINDOW) as u32;
        }
        let before = self.faults;
        self.classify();
        before != self.faults
    }

    fn classify(&mut self) {
        let mut next = [ElectrodeFault::None; N_ELECTRODES];
        let rail: [bool; N_ELECTRODES] = std::array::from_fn(|i| self.rail_run[i] >= RAIL_SAMPLES);
        let stuck: [bool; N_ELECTRODES] =
            std::array::from_fn(|i| !rail[i] && self.same_run[i] >= STUCK_SAMPLES);
        let noisy = self.noisy();
        for (rule, fault) in [
            (rail, ElectrodeFault::Rail),
            (stuck, ElectrodeFault::Stuck),
            (noisy, ElectrodeFault::Noisy),
        ] {
            if rule.iter().filter(|b| **b).count() <= MAX_FAILED {
                for (n, r) in next.iter_mut().zip(rule) {
                    if r && *n == ElectrodeFault::None {
                        *n = fault;
                    }
                }
            }
        }
        self.faults = next.map(|f| f as u8);
    }

    /// The noise rule of each electrode, once the window is full.
    fn noisy(&self) -> [bool; N_ELECTRODES] {
        if (self.seen as usize) < WINDOW + 2 {
            return [false; N_ELECTRODES];
        }
        let medians: [u16; N_ELECTRODES] = std::array::from_fn(|i| {
            let mut w = self.diffs[i];
            median(&mut w)
        });
        let mut sorted = medians;
        let typical = u32::from(median(&mut sorted));
        medians.map(|m| m > NOISY_FLOOR && u32::from(m) > NOISY_RATIO * typical.max(1))
    }

    /// The failed electrodes, bit `i` for electrode `i + 1`.
    pub fn failed_mask(&self) -> u32 {
        self.faults
            .iter()
            .enumerate()
            .filter(|(_, f)| **f != 0)
            .fold(0, |m, (i, _)| m | (1 << i))
    }

    /// Electrode `i`'s fault (0-based).
    pub fn fault(&self, i: usize) -> ElectrodeFault {
        ElectrodeFault::from_code(self.faults.get(i).copied().unwrap_or(0))
    }

    /// The lowest-numbered failed electrode (0-based) and its fault.
    pub fn first_failure(&self) -> Option<(usize, ElectrodeFault)> {
        (0..N_ELECTRODES)
            .map(|i| (i, self.fault(i)))
            .find(|(_, f)| *f != ElectrodeFault::None)
    }

    /// One step of the re-tare with `raw` (failed electrodes already filled in), the offsets in
    /// use, the contact threshold and the samples to average; new offsets when a re-tare
    /// completes (failed electrodes keep theirs). While `servoing` (the servo enabled, so the
    /// finger is expected to touch), a re-tare whose samples read heavier than the offsets in use
    /// (a mean pressure above [`SERVOING_TARE_MARGIN`] of the threshold: a light touch under half
    /// the threshold looks just so) is dropped; a baseline that rose (lighter readings) is
    /// followed.
    pub fn tare_step(
        &mut self,
        raw: &Reading,
        offsets: &Reading,
        threshold: f64,
        samples: u32,
        servoing: bool,
    ) -> Option<Reading> {
        let off = raw.iter().all(|v| v.is_finite())
            && crate::pressure(&(raw - offsets)) < 0.5 * threshold;
        if !off || samples == 0 {
            self.off_run = 0;
            self.tare_count = 0;
            self.tare_sum = [0.0; N_ELECTRODES];
            return None;
        }
        self.off_run = self.off_run.saturating_add(1);
        if self.off_run <= TARE_GUARD {
            return None;
        }
        for (s, r) in self.tare_sum.iter_mut().zip(raw.iter()) {
            *s += r;
        }
        self.tare_count += 1;
        if self.tare_count < samples {
            return None;
        }
        let n = f64::from(self.tare_count);
        let mean = Reading::from_fn(|i, _| self.tare_sum[i] / n);
        self.tare_count = 0;
        self.tare_sum = [0.0; N_ELECTRODES];
        if servoing && crate::pressure(&(mean - offsets)) > SERVOING_TARE_MARGIN * threshold {
            return None;
        }
        // Failed electrodes keep their offsets.
        Some(Reading::from_fn(|i, _| {
            if self.faults[i] == 0 {
                mean[i]
            } else {
                offsets[i]
            }
        }))
    }

    /// Forget the re-tare under way (after a calibration).
    pub fn reset_tare(&mut self) {
        self.off_run = 0;
        self.tare_count = 0;
        self.tare_sum = [0.0; N_ELECTRODES];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Counts around 2000 with a deterministic +-3 count pattern per electrode and sample.
    fn noisy_counts(k: u64, amplitude: u64) -> [u16; N_ELECTRODES] {
        std::array::from_fn(|i| {
            let h = (k.wrapping_mul(2_654_435_761) ^ (i as u64).wrapping_mul(40_503)) % 7;
            (2000 + (h * amplitude) / 3) as u16
        })
    }

    #[test]
    fn a_healthy_sensor_has_no_failures() {
        let mut w = SensorWatch::default();
        for k in 0..500 {
            w.observe(&noisy_counts(k, 3));
        }
        assert_eq!(w.failed_mask(), 0);
    }

    #[test]
    fn each_failure_is_found_within_a_second() {
        for (fault, set) in [
            (ElectrodeFault::Stuck, 2111u16),
            (ElectrodeFault::Rail, 4095),
            (ElectrodeFault::Rail, 0),
            (ElectrodeFault::Noisy, 0),
        ] {
            let mut w = SensorWatch::default();
            for k in 0..300 {
                w.observe(&noisy_counts(k, 3));
            }
            let mut found = None;
            for k in 300..400 {
                let mut c = noisy_counts(k, 3);
                c[6] = if fault == ElectrodeFault::Noisy {
                    // Within 2000 +- 300, alternating: a huge second difference.
                    (2000 + (k % 2) * 300 + (k * 37 % 50)) as u16
                } else {
                    set
                };
                if w.observe(&c) && found.is_none() {
                    found = Some(k - 300);
                }
            }
            assert_eq!(w.failed_mask(), 1 << 6, "{fault:?}");
            assert_eq!(w.fault(6), fault);
            assert!(
                found.is_some_and(|n| n < 100),
                "{fault:?} after {found:?} samples"
            );
        }
    }

    #[test]
    fn constant_samples_everywhere_are_no_failure() {
        let mut w = SensorWatch::default();
        for _ in 0..200 {
            w.observe(&[2000; N_ELECTRODES]);
        }
        assert_eq!(w.failed_mask(), 0);
    }

    #[test]
    fn a_smooth_contact_and_a_step_are_not_noise() {
        let mut w = SensorWatch::default();
        for k in 0..400u64 {
            let mut c = noisy_counts(k, 3);
            // A press ramping 300 counts over 0.6 s on three electrodes, a sudden step on one.
            let ramp = (k.saturating_sub(100)).min(60) * 5;
            for e in [3, 4, 5] {
                c[e] -= ramp as u16;
            }
            if k >= 200 {
                c[9] -= 400;
            }
            w.observe(&c);
            assert_eq!(w.failed_mask(), 0, "sample {k}");
        }
    }

    #[test]
    fn the_retare_follows_drift_off_contact_and_never_takes_contact() {
        let mut w = SensorWatch::default();
        let offsets = Reading::from_element(2000.0);
        // Off contact, the baseline 3 counts up: after the guard and 50 samples, new offsets.
        let raw = Reading::from_element(2003.0);
        let mut got = None;
        for k in 0..(TARE_GUARD + 50) {
            got = w.tare_step(&raw, &offsets, 10.0, 50, false);
            assert_eq!(got.is_some(), k == TARE_GUARD + 49, "sample {k}");
        }
        assert_eq!(got, Some(raw));
        // In contact (pressure 20 >= 5) for one sample before a re-tare completes: nothing,
        // and it starts again after the contact.
        let pressed = Reading::from_element(1980.0);
        let mut w = SensorWatch::default();
        let mut retares = 0;
        for k in 0..200 {
            let r = if k == 60 { pressed } else { raw };
            if let Some(o) = w.tare_step(&r, &offsets, 10.0, 50, false) {
                assert!(
                    k >= 60 + TARE_GUARD + 50,
                    "re-tared at {k}, across the contact"
                );
                assert_eq!(o, raw);
                retares += 1;
            }
        }
        // At 130 (after the contact, the guard and 50 samples), then every 50: 180.
        assert_eq!(retares, 2);
        // Always in contact: never.
        let mut w = SensorWatch::default();
        for _ in 0..1000 {
            assert!(w.tare_step(&pressed, &offsets, 10.0, 50, false).is_none());
        }
    }

    #[test]
    fn while_servoing_a_light_touch_is_never_taken_for_the_baseline() {
        let offsets = Reading::from_element(2000.0);
        // A light touch: 3 counts of pressure, under half the threshold (5).
        let touch = Reading::from_element(1997.0);
        let mut w = SensorWatch::default();
        for _ in 0..1000 {
            assert!(w.tare_step(&touch, &offsets, 10.0, 50, true).is_none());
        }
        // Disabled, the same readings are a baseline that fell (as before).
        let mut w = SensorWatch::default();
        let n = (0..(TARE_GUARD + 50))
            .filter_map(|_| w.tare_step(&touch, &offsets, 10.0, 50, false))
            .count();
        assert_eq!(n, 1);
        // Servoing, a baseline that rose (readings lighter than the offsets) is followed.
        let risen = Reading::from_element(2003.0);
        let mut w = SensorWatch::default();
        let got = (0..(TARE_GUARD + 50))
            .filter_map(|_| w.tare_step(&risen, &offsets, 10.0, 50, true))
            .last();
        assert_eq!(got, Some(risen));
    }
}
