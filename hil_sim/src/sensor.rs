//! The electrode read-out: from the pressure on the skin to 12-bit counts.
//!
//! A BioTac electrode measures the impedance of the conductive fluid between it and the skin.
//! Pressing the skin thins the fluid over nearby electrodes, the impedance rises and the reading
//! falls; so the tared value `s - offset` is negative in contact and the pressure the paper uses,
//! `p = -mean(s - offset)`, is positive. The model, per electrode `i`:
//!
//! ```text
//! F_i   = sum_j  f_j m_j exp(-|x_j - e_i|^2 / (2 sigma^2))        effective local force (N)
//! s_i   = offset_i + drift_i(t) - S tanh(g_i F_i / S) + noise      then rounded, clamped 0..4095
//! ```
//!
//! with `f_j` the force on skin point `x_j` (from [`crate::contact`]), `m_j` = [`NAIL_FACTOR`] on
//! the rigid nail and 1 elsewhere, `e_i` the electrode position, `sigma` = [`FALLOFF`], `g_i` a
//! per-electrode gain around [`GAIN`] (spread [`GAIN_SPREAD`]), `S` = [`SATURATION`], the offsets
//! spread uniformly over the configured range, the drift a slow sine per electrode whose slope
//! never exceeds the configured rate, and Gaussian noise of the configured standard deviation.
//! `hil_sim/README.md` gives the reasoning behind each constant.

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use tactile_config::SkinSection;

use crate::skin::{N_SITES, Skin};

/// Spatial fall-off of an electrode's sensitivity (m, standard deviation of the Gaussian).
pub const FALLOFF: f64 = 0.0025;
/// Mean gain (counts per newton of effective local force).
pub const GAIN: f64 = 150.0;
/// Relative spread of the per-electrode gains (uniform, +-).
pub const GAIN_SPREAD: f64 = 0.15;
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
            gains[i] = GAIN * (1.0 + GAIN_SPREAD * (2.0 * rng.random::<f64>() - 1.0));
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
        Self {
            gains,
            offsets,
            drift_amplitude,
            drift_period_s,
            drift_phase,
            weights,
            noise_sd: cfg.noise_counts.max(0.0),
            rng,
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

    /// The offset of each electrode at time `t_s` (with drift), without noise (counts).
    pub fn offsets_at(&self, t_s: f64) -> [f64; N_SITES] {
        let mut out = self.offsets;
        for (i, o) in out.iter_mut().enumerate() {
            *o += self.drift_amplitude[i]
                * (2.0 * PI * t_s / self.drift_period_s[i] + self.drift_phase[i]).sin();
        }
        out
    }

    /// One reading at time `t_s` for the points in contact `active`.
    pub fn read(&mut self, active: &[(u32, f64)], t_s: f64) -> [u16; N_SITES] {
        let drop = self.response(active);
        let base = self.offsets_at(t_s);
        let mut out = [0u16; N_SITES];
        for i in 0..N_SITES {
            let noise: f64 = self.rng.sample(StandardNormal);
            let v = base[i] - drop[i] + self.noise_sd * noise;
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
}
