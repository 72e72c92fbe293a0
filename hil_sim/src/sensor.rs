//! The electrode read-out: from the pressure on the skin to 12-bit counts.
//!
//! A BioTac electrode measures the impedance of the conductive fluid between it and the skin.
//! Pressing the skin thins the fluid over nearby electrodes, the impedance rises and the reading
//! falls; so the tared value `s - offset` is negative in contact and the pressure the paper uses,
//! `p = -mean(s - offset)`, is positive. The model, per electrode `i`:
//!
//! ```text
//! F_i   = sum_j  f_j m_j exp(-|x_j - e_i|^2 / (2 sigma^2))        effective local force (N)
//! d_i   = S tanh(g_i F_i / S)                                      the skin's drop (counts)
//! s_i   = offset_i + drift_i(t) + warm_i(t) - d_i - k c_i + noise + spike
//!                                                                   then rounded, clamped 0..4095
//! ```
//!
//! with `f_j` the force on skin point `x_j` (from [`crate::contact`]), `m_j` = [`NAIL_FACTOR`] on
//! the rigid nail and 1 elsewhere, `e_i` the electrode position, `sigma` = [`FALLOFF`], `g_i` a
//! per-electrode gain around [`GAIN`] (spread `skin.gain_spread`), `S` = [`SATURATION`], the
//! offsets spread uniformly over the configured range, the drift a slow sine per electrode whose
//! slope never exceeds the configured rate, and Gaussian noise of the configured standard
//! deviation. The rest is off by default (`[skin]` in `config/sim.toml`): the warm-up
//! `warm_i(t) = W_i (1 - exp(-t / tau_i))` after power-on; creep, `c_i` following `d_i` with a
//! first-order lag and `k` the creep fraction (a held load reads ever deeper, a released one
//! relaxes slowly: hysteresis); spikes; and one failed electrode. `hil_sim/README.md` gives the
//! reasoning behind each constant and setting.

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use tactile_config::{ElectrodeFailure, SkinSection};

use crate::skin::{N_SITES, Skin};

/// Spatial fall-off of an electrode's sensitivity (m, standard deviation of the Gaussian).
pub const FALLOFF: f64 = 0.0025;
/// Mean gain (counts per newton of effective local force).
pub const GAIN: f64 = 150.0;
/// A noisy failed electrode's noise, relative to the configured noise.
pub const NOISY_FACTOR: f64 = 15.0;
/// Saturation: the largest drop of a reading below its offset (counts).
pub const SATURATION: f64 = 600.0;
/// What the rigid nail passes on to the electrodes, relative to the soft pad.
pub const NAIL_FACTOR: f64 = 0.05;
/// Largest count of the 12-bit converter.
pub const MAX_COUNT: f64 = 4095.0;

/// One sensor: its electrodes' constants and its noise source.
#[derive(Debug, Clone)]
pub struct Sensor {
    gains: [f64; N_SITES],
    offsets: [f64; N_SITES],
    drift_amplitude: [f64; N_SITES],
    drift_period_s: [f64; N_SITES],
    drift_phase: [f64; N_SITES],
    /// Sensitivity of each electrode to each skin point, times its nail factor.
    weights: Vec<[f32; N_SITES]>,
    noise_sd: f64,
    rng: ChaCha8Rng,
    /// What a real unit does beyond noise and drift (off by default).
    quirks: Quirks,
}

/// The non-idealities of `[skin]` beyond noise and the slow drift, with their own random
/// stream, so that turning them on leaves the noise of every sample as it was.
#[derive(Debug, Clone)]
struct Quirks {
    warmup: [f64; N_SITES],
    warmup_tau_s: [f64; N_SITES],
    creep_fraction: f64,
    creep_tau_s: f64,
    /// The creep's lagged drop per electrode.
    creep: [f64; N_SITES],
    /// When the sensor was last read (s).
    last_t_s: Option<f64>,
    spike_rate_hz: f64,
    spike_counts: f64,
    /// The failed electrode (index), how and from when; its frozen value once stuck.
    failed: Option<(usize, ElectrodeFailure, f64)>,
    frozen: Option<f64>,
    rng: ChaCha8Rng,
}

impl Sensor {
    /// A sensor for `skin` with the configured noise, drift and offsets, drawn from `seed`.
    pub fn new(skin: &Skin, cfg: &SkinSection, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5e45_0a11);
        let mut gains = [0.0; N_SITES];
        let mut offsets = [0.0; N_SITES];
        let mut drift_amplitude = [0.0; N_SITES];
        let mut drift_period_s = [0.0; N_SITES];
        let mut drift_phase = [0.0; N_SITES];
        let (lo, hi) = (f64::from(cfg.offset_min), f64::from(cfg.offset_max));
        for i in 0..N_SITES {
            gains[i] = GAIN * (1.0 + cfg.gain_spread * (2.0 * rng.random::<f64>() - 1.0));
            offsets[i] = (lo + (hi - lo) * rng.random::<f64>()).round();
            drift_period_s[i] = 200.0 + 400.0 * rng.random::<f64>();
            // Slope of A sin(2 pi t / P) peaks at 2 pi A / P: keep it at the configured rate.
            drift_amplitude[i] = cfg.drift_counts_per_s * drift_period_s[i] / (2.0 * PI);
            drift_phase[i] = 2.0 * PI * rng.random::<f64>();
        }
        let sites = skin.sites();
        let weights = skin
            .points()
            .iter()
            .map(|p| {
                let m = if p.nail { NAIL_FACTOR } else { 1.0 };
                let mut w = [0.0f32; N_SITES];
                for (wi, s) in w.iter_mut().zip(sites) {
                    let d2 = (p.position - s.position).norm_squared();
                    *wi = (m * (-d2 / (2.0 * FALLOFF * FALLOFF)).exp()) as f32;
                }
                w
            })
            .collect();
        let mut qrng = ChaCha8Rng::seed_from_u64(seed ^ 0x0071_1e55_c0de);
        let mut warmup = [0.0; N_SITES];
        let mut warmup_tau_s = [0.0; N_SITES];
        for i in 0..N_SITES {
            warmup[i] = cfg.warmup_counts * (2.0 * qrng.random::<f64>() - 1.0);
            warmup_tau_s[i] = cfg.warmup_tau_s * (0.5 + qrng.random::<f64>());
        }
        let quirks = Quirks {
            warmup,
            warmup_tau_s,
            creep_fraction: cfg.creep_fraction,
            creep_tau_s: cfg.creep_tau_s,
            creep: [0.0; N_SITES],
            last_t_s: None,
            spike_rate_hz: cfg.spike_rate_hz,
            spike_counts: cfg.spike_counts,
            failed: (1..=N_SITES as u32)
                .contains(&cfg.failed_electrode)
                .then(|| {
                    (
                        cfg.failed_electrode as usize - 1,
                        cfg.failure,
                        cfg.failure_at_s,
                    )
                }),
            frozen: None,
            rng: qrng,
        };
        Self {
            gains,
            offsets,
            drift_amplitude,
            drift_period_s,
            drift_phase,
            weights,
            noise_sd: cfg.noise_counts.max(0.0),
            rng,
            quirks,
        }
    }

    /// Resting offsets at time zero (counts).
    pub fn offsets(&self) -> &[f64; N_SITES] {
        &self.offsets
    }

    /// Per-electrode gains (counts/N).
    pub fn gains(&self) -> &[f64; N_SITES] {
        &self.gains
    }

    /// The noise-free drop below the offset of each electrode (counts, >= 0) for the points in
    /// contact `active` (`(point index, force in N)`).
    pub fn response(&self, active: &[(u32, f64)]) -> [f64; N_SITES] {
        let mut f = [0.0; N_SITES];
        for &(j, force) in active {
            let w = &self.weights[j as usize];
            for i in 0..N_SITES {
                f[i] += force * f64::from(w[i]);
            }
        }
        let mut out = [0.0; N_SITES];
        for i in 0..N_SITES {
            out[i] = SATURATION * (self.gains[i] * f[i] / SATURATION).tanh();
        }
        out
    }

    /// The offset of each electrode at time `t_s` after power-on (with drift and warm-up),
    /// without noise (counts).
    pub fn offsets_at(&self, t_s: f64) -> [f64; N_SITES] {
        let mut out = self.offsets;
        let q = &self.quirks;
        for (i, o) in out.iter_mut().enumerate() {
            *o += self.drift_amplitude[i]
                * (2.0 * PI * t_s / self.drift_period_s[i] + self.drift_phase[i]).sin();
            if q.warmup[i] != 0.0 {
                *o += q.warmup[i] * (1.0 - (-t_s.max(0.0) / q.warmup_tau_s[i]).exp());
            }
        }
        out
    }

    /// The failed electrode (index) and how it fails, once it has at `t_s`.
    pub fn failed_at(&self, t_s: f64) -> Option<(usize, ElectrodeFailure)> {
        self.quirks
            .failed
            .filter(|&(_, _, at)| t_s >= at)
            .map(|(i, how, _)| (i, how))
    }

    /// One reading at time `t_s` (after power-on, increasing from call to call) for the points
    /// in contact `active`.
    pub fn read(&mut self, active: &[(u32, f64)], t_s: f64) -> [u16; N_SITES] {
        let mut drop = self.response(active);
        let q = &mut self.quirks;
        // The time since the last reading (a 100 Hz period before the first).
        let dt = q.last_t_s.map_or(0.01, |last| (t_s - last).max(0.0));
        q.last_t_s = Some(t_s);
        if q.creep_fraction > 0.0 {
            // The lag toward the drop over that time.
            let k = 1.0 - (-dt / q.creep_tau_s).exp();
            for (c, d) in q.creep.iter_mut().zip(&mut drop) {
                *c += k * (*d - *c);
                *d += q.creep_fraction * *c;
            }
        }
        let spike_probability = q.spike_rate_hz * dt;
        let base = self.offsets_at(t_s);
        let failed = self.failed_at(t_s);
        let q = &mut self.quirks;
        let mut out = [0u16; N_SITES];
        for i in 0..N_SITES {
            // Drawn for every electrode, failed or not: the noise stream stays as it was.
            let noise: f64 = self.rng.sample(StandardNormal);
            let mut v = base[i] - drop[i] + self.noise_sd * noise;
            if spike_probability > 0.0 && q.rng.random::<f64>() < spike_probability {
                v += if q.rng.random::<bool>() { 1.0 } else { -1.0 } * q.spike_counts;
            }
            if let Some((f, how)) = failed
                && f == i
            {
                v = match how {
                    ElectrodeFailure::Stuck => *q.frozen.get_or_insert(v),
                    ElectrodeFailure::Dead => self.offsets[i],
                    ElectrodeFailure::Noisy => {
                        let extra: f64 = q.rng.sample(StandardNormal);
                        v + (NOISY_FACTOR - 1.0) * self.noise_sd.max(1.0) * extra
                    }
                    ElectrodeFailure::Open => MAX_COUNT,
                };
            }
            out[i] = v.round().clamp(0.0, MAX_COUNT) as u16;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contact::{ContactSolver, Handle};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use tactile_config::SkinGeometry;

    use crate::skin::BIOTAC_RADIUS;

    fn setup() -> (Skin, Sensor, ContactSolver, Handle) {
        let skin = Skin::new(SkinGeometry::Biotac);
        let sensor = Sensor::new(&skin, &SkinSection::default(), 7);
        let solver = ContactSolver::new(&skin);
        let handle = Handle {
            point: Vector3::zeros(),
            axis: Vector3::y_axis(),
            radius: 0.012,
        };
        (skin, sensor, solver, handle)
    }

    /// Finger rolled by `roll` about its axis, the pad point at `x` pressed `depth` into the top.
    fn pose(x: f64, roll: f64, depth: f64) -> Isometry3<f64> {
        let r = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -roll);
        let p_skin = Vector3::new(x, BIOTAC_RADIUS * roll.sin(), -BIOTAC_RADIUS * roll.cos());
        let t = Vector3::new(0.0, 0.0, 0.012 - depth) - r * p_skin;
        Isometry3::from_parts(Translation3::from(t), r)
    }

    #[test]
    fn readings_fall_monotonically_with_force() {
        let (skin, sensor, mut solver, handle) = setup();
        for (x, roll) in [(-0.006, 0.0), (-0.010, 0.7), (0.002, -0.4)] {
            let mut last = [0.0; N_SITES];
            let mut last_force = 0.0;
            for k in 1..=15 {
                let c = solver.compute(&skin, &pose(x, roll, k as f64 * 0.0002), &handle);
                assert!(c.force > last_force);
                last_force = c.force;
                let drop = sensor.response(solver.active());
                for i in 0..N_SITES {
                    assert!(
                        drop[i] >= last[i],
                        "electrode {} at ({x}, {roll}) step {k}",
                        i + 1
                    );
                    assert!(drop[i] <= SATURATION);
                }
                last = drop;
            }
            // The pressure p = mean drop is clearly positive in contact.
            let p = last.iter().sum::<f64>() / N_SITES as f64;
            assert!(p > 20.0, "p = {p} at ({x}, {roll})");
        }
    }

    #[test]
    fn mirrored_contacts_give_mirrored_readings() {
        let skin = Skin::new(SkinGeometry::Biotac);
        // Equal gains so the symmetry of the geometry alone is tested.
        let mut sensor = Sensor::new(&skin, &SkinSection::default(), 1);
        sensor.gains = [GAIN; N_SITES];
        let mut solver = ContactSolver::new(&skin);
        let handle = Handle {
            point: Vector3::zeros(),
            axis: Vector3::y_axis(),
            radius: 0.012,
        };
        // Electrode pairs mirrored in y: 1-11, 2-12, ..., 6-16; 7-10 and 17-19 on the midline.
        let pairs: [(usize, usize); 6] = [(0, 10), (1, 11), (2, 12), (3, 13), (4, 14), (5, 15)];
        for (x, roll) in [(-0.005, 0.5), (-0.011, 1.0), (0.001, 0.3)] {
            solver.compute(&skin, &pose(x, roll, 0.001), &handle);
            let a = sensor.response(solver.active());
            solver.compute(&skin, &pose(x, -roll, 0.001), &handle);
            let b = sensor.response(solver.active());
            for (l, r) in pairs {
                let scale = a[l].abs().max(1.0);
                assert!(
                    (a[l] - b[r]).abs() / scale < 0.03,
                    "E{} {} vs E{} {}",
                    l + 1,
                    a[l],
                    r + 1,
                    b[r]
                );
            }
            // 8 and 9 mirror each other too.
            assert!((a[7] - b[8]).abs() / a[7].abs().max(1.0) < 0.03);
        }
    }

    #[test]
    fn the_nail_side_gives_little_signal() {
        let (skin, sensor, mut solver, handle) = setup();
        solver.compute(&skin, &pose(-0.006, 0.0, 0.001), &handle);
        let pad: f64 = sensor.response(solver.active()).iter().sum();
        solver.compute(&skin, &pose(-0.006, std::f64::consts::PI, 0.001), &handle);
        let nail: f64 = sensor.response(solver.active()).iter().sum();
        assert!(nail < 0.02 * pad, "nail {nail} vs pad {pad}");
    }

    #[test]
    fn readings_are_12_bit_noisy_and_drift_slowly() {
        let (_skin, mut sensor, _solver, _handle) = setup();
        let cfg = SkinSection::default();
        let offsets = *sensor.offsets();
        for o in offsets {
            assert!((f64::from(cfg.offset_min)..=f64::from(cfg.offset_max)).contains(&o));
        }
        // Off contact: mean = offset, standard deviation = configured noise.
        let n = 4000;
        let mut sum = [0.0; N_SITES];
        let mut sq = [0.0; N_SITES];
        for _ in 0..n {
            let r = sensor.read(&[], 0.0);
            for i in 0..N_SITES {
                let v = f64::from(r[i]) - offsets[i] - sensor.offsets_at(0.0)[i] + offsets[i];
                sum[i] += v;
                sq[i] += v * v;
            }
        }
        for i in 0..N_SITES {
            let mean = sum[i] / n as f64;
            let sd = (sq[i] / n as f64 - mean * mean).sqrt();
            assert!(mean.abs() < 0.2, "mean {mean}");
            assert!((sd - cfg.noise_counts).abs() < 0.25, "sd {sd}");
        }
        // Drift: never faster than the configured rate.
        for i in 0..N_SITES {
            for k in 0..600 {
                let t = k as f64;
                let d = sensor.offsets_at(t + 1.0)[i] - sensor.offsets_at(t)[i];
                assert!(d.abs() <= cfg.drift_counts_per_s * 1.0001);
            }
        }
        // Saturation and clamping keep counts in 12 bits even for absurd forces.
        let huge = [(0u32, 1e9)];
        for c in sensor.read(&huge, 0.0) {
            assert!(c <= 4095);
        }
    }

    /// A contact pressing the pad, for the quirks' tests.
    fn pressed(solver: &mut ContactSolver, skin: &Skin, handle: &Handle) -> Vec<(u32, f64)> {
        solver.compute(skin, &pose(-0.006, 0.0, 0.001), handle);
        solver.active().to_vec()
    }

    #[test]
    fn the_quirks_leave_the_noise_as_it_was() {
        // Every quirk on but no failure: the same seed's noise, sample for sample (the
        // readings differ by the quirks alone, which are smooth or rare).
        let skin = Skin::new(SkinGeometry::Biotac);
        let mut plain = Sensor::new(&skin, &SkinSection::default(), 3);
        let quirky_cfg = SkinSection {
            warmup_counts: 50.0,
            ..SkinSection::default()
        };
        let mut quirky = Sensor::new(&skin, &quirky_cfg, 3);
        for k in 0..200 {
            let t = f64::from(k) * 0.01;
            let (a, b) = (plain.read(&[], t), quirky.read(&[], t));
            let shift = quirky.offsets_at(t)[0] - plain.offsets_at(t)[0];
            assert!((f64::from(b[0]) - f64::from(a[0]) - shift).abs() <= 1.0);
        }
    }

    #[test]
    fn the_warmup_approaches_its_own_baseline_per_electrode() {
        let skin = Skin::new(SkinGeometry::Biotac);
        let cfg = SkinSection {
            warmup_counts: 50.0,
            warmup_tau_s: 300.0,
            drift_counts_per_s: 0.0,
            ..SkinSection::default()
        };
        let s = Sensor::new(&skin, &cfg, 5);
        let (start, warm) = (s.offsets_at(0.0), s.offsets_at(1e6));
        let shifts: Vec<f64> = (0..N_SITES).map(|i| warm[i] - start[i]).collect();
        assert!(shifts.iter().all(|d| d.abs() <= 50.0));
        assert!(shifts.iter().any(|d| *d > 20.0) && shifts.iter().any(|d| *d < -20.0));
        // Monotonic, most of it within three time constants' worth (tau within 150-450 s).
        for i in 0..N_SITES {
            let (a, b) = (
                s.offsets_at(300.0)[i] - start[i],
                s.offsets_at(1350.0)[i] - start[i],
            );
            assert!(a.abs() <= b.abs() + 1e-9 && b.abs() >= 0.95 * shifts[i].abs());
        }
    }

    #[test]
    fn creep_deepens_a_held_load_and_relaxes_after_it() {
        let (skin, _, mut solver, handle) = setup();
        let cfg = SkinSection {
            creep_fraction: 0.15,
            creep_tau_s: 2.0,
            noise_counts: 0.0,
            drift_counts_per_s: 0.0,
            ..SkinSection::default()
        };
        let mut s = Sensor::new(&skin, &cfg, 2);
        let active = pressed(&mut solver, &skin, &handle);
        let rest = s.read(&[], 0.0);
        let sum = |r: [u16; N_SITES]| r.iter().map(|c| f64::from(*c)).sum::<f64>();
        let first = sum(s.read(&active, 0.01));
        let mut held = first;
        for k in 2..=1000 {
            held = sum(s.read(&active, f64::from(k) * 0.01));
        }
        let (drop0, drop1) = (sum(rest) - first, sum(rest) - held);
        assert!(
            drop1 > 1.13 * drop0 && drop1 < 1.16 * drop0,
            "{drop0} -> {drop1}"
        );
        // Released: still below rest at first (hysteresis), back within a few time constants.
        let after = sum(s.read(&[], 10.02));
        assert!(sum(rest) - after > 0.1 * drop0);
        let mut late = after;
        for k in 1..=1500 {
            late = sum(s.read(&[], 10.02 + f64::from(k) * 0.01));
        }
        assert!((sum(rest) - late).abs() < 0.01 * drop0 + 19.0);
    }

    #[test]
    fn a_failed_electrode_reads_as_configured_from_its_time() {
        let (skin, _, mut solver, handle) = setup();
        let active = pressed(&mut solver, &skin, &handle);
        for how in [
            ElectrodeFailure::Stuck,
            ElectrodeFailure::Dead,
            ElectrodeFailure::Noisy,
            ElectrodeFailure::Open,
        ] {
            let cfg = SkinSection {
                failed_electrode: 4,
                failure: how,
                failure_at_s: 1.0,
                ..SkinSection::default()
            };
            let mut s = Sensor::new(&skin, &cfg, 9);
            let before: Vec<u16> = (0..100)
                .map(|k| s.read(&[], f64::from(k) * 0.01)[3])
                .collect();
            assert!(
                before.windows(2).any(|w| w[0] != w[1]),
                "{how:?}: alive before"
            );
            let after: Vec<u16> = (100..300)
                .map(|k| {
                    let contact = if k >= 200 { &active[..] } else { &[] };
                    s.read(contact, f64::from(k) * 0.01)[3]
                })
                .collect();
            let spread = |v: &[u16]| {
                let m = v.iter().map(|c| f64::from(*c)).sum::<f64>() / v.len() as f64;
                (v.iter().map(|c| (f64::from(*c) - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
            };
            match how {
                ElectrodeFailure::Stuck => assert!(after.iter().all(|c| *c == after[0])),
                ElectrodeFailure::Dead => {
                    assert!(after.iter().all(|c| f64::from(*c) == s.offsets()[3]));
                }
                ElectrodeFailure::Noisy => {
                    assert!(spread(&after[..100]) > 10.0 * spread(&before), "{how:?}");
                }
                ElectrodeFailure::Open => assert!(after.iter().all(|c| *c == 4095)),
            }
            assert_eq!(s.failed_at(0.5), None);
            assert_eq!(s.failed_at(1.5), Some((3, how)));
        }
    }
}
