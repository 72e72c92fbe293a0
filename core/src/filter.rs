//! The 1 Hz low-pass filter of the paper (section IV-A), one state per electrode.
//!
//! The design is a second-order Butterworth low-pass (bilinear transform, pre-warped so the
//! -3 dB point sits exactly at the cutoff); the coefficients come from the `biquad` crate. The
//! state is kept here rather than in `biquad`'s filter objects so that it is a plain `Copy` value
//! the servo step can own, compare and reset, with one set of coefficients for all 19 channels.
//!
//! Two uses:
//! - [`CausalLowPass`] filters sample by sample in the live loop (it lags, as any causal filter);
//! - [`zero_phase`] runs the same filter forward and backward over a whole recording, the way the
//!   training data are prepared offline, so the result has no phase lag (and twice the
//!   attenuation in decibels).

use biquad::{Coefficients, Hertz, Q_BUTTERWORTH_F64, Type};
use thiserror::Error;

use crate::{N_ELECTRODES, Reading};

/// Sampling rate of the tactile sensor (Hz).
pub const TACTILE_RATE_HZ: f64 = 100.0;
/// Cutoff of the paper's low-pass filter (Hz).
pub const PAPER_CUTOFF_HZ: f64 = 1.0;

/// A filter that cannot be designed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FilterError {
    /// The cutoff is not in `(0, fs / 2)`.
    #[error(
        "low-pass cutoff {cutoff_hz} Hz is not between 0 and the Nyquist frequency {nyquist_hz} Hz; \
         choose a cutoff below half the sampling rate"
    )]
    Cutoff {
        /// The cutoff asked for.
        cutoff_hz: f64,
        /// Half the sampling rate.
        nyquist_hz: f64,
    },
}

/// Coefficients of one biquad section, normalised so `a0 = 1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    /// Numerator.
    pub b: [f64; 3],
    /// Denominator without the leading 1: `[a1, a2]`.
    pub a: [f64; 2],
}

impl Biquad {
    /// A second-order Butterworth low-pass at `cutoff_hz` for samples at `sample_rate_hz`.
    pub fn butterworth_low_pass(sample_rate_hz: f64, cutoff_hz: f64) -> Result<Self, FilterError> {
        let nyquist_hz = sample_rate_hz / 2.0;
        let err = FilterError::Cutoff {
            cutoff_hz,
            nyquist_hz,
        };
        if !(cutoff_hz > 0.0 && cutoff_hz < nyquist_hz && sample_rate_hz.is_finite()) {
            return Err(err);
        }
        let fs = Hertz::<f64>::from_hz(sample_rate_hz).map_err(|_| err.clone())?;
        let f0 = Hertz::<f64>::from_hz(cutoff_hz).map_err(|_| err.clone())?;
        let c = Coefficients::<f64>::from_params(Type::LowPass, fs, f0, Q_BUTTERWORTH_F64)
            .map_err(|_| err)?;
        Ok(Self {
            b: [c.b0, c.b1, c.b2],
            a: [c.a1, c.a2],
        })
    }

    /// The paper's filter: 1 Hz at 100 Hz.
    pub fn paper() -> Self {
        // The arguments are constants inside the valid range; the fallback is never taken but
        // keeps this function free of panics.
        Self::butterworth_low_pass(TACTILE_RATE_HZ, PAPER_CUTOFF_HZ).unwrap_or(Self {
            b: [1.0, 0.0, 0.0],
            a: [0.0, 0.0],
        })
    }

    /// The delay of slow signals through the filter (s): its group delay at zero frequency,
    /// `sum(k b_k) / sum(b_k) - sum(k a_k) / sum(a_k)` samples (`a_0 = 1`) at `sample_rate_hz`.
    /// For the paper's filter 0.225 s (a second-order Butterworth: `sqrt(2) / (2 pi f_c)`):
    /// what the servo sees of the skin is that much late.
    pub fn dc_group_delay_s(&self, sample_rate_hz: f64) -> f64 {
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        let samples = (b1 + 2.0 * b2) / (b0 + b1 + b2) - (a1 + 2.0 * a2) / (1.0 + a1 + a2);
        samples / sample_rate_hz
    }

    /// Complex gain `|H(e^{jw})|` at `freq_hz` for samples at `sample_rate_hz`.
    pub fn gain_at(&self, sample_rate_hz: f64, freq_hz: f64) -> f64 {
        let w = 2.0 * std::f64::consts::PI * freq_hz / sample_rate_hz;
        let (c1, s1) = (w.cos(), -w.sin());
        let (c2, s2) = ((2.0 * w).cos(), -(2.0 * w).sin());
        let num = (
            self.b[0] + self.b[1] * c1 + self.b[2] * c2,
            self.b[1] * s1 + self.b[2] * s2,
        );
        let den = (
            1.0 + self.a[0] * c1 + self.a[1] * c2,
            self.a[0] * s1 + self.a[1] * s2,
        );
        (num.0.hypot(num.1)) / (den.0.hypot(den.1))
    }

    /// Transposed direct form II update of one channel: returns the output, updates `(s1, s2)`.
    #[inline]
    pub fn run(&self, s1: &mut f64, s2: &mut f64, x: f64) -> f64 {
        let y = *s1 + self.b[0] * x;
        *s1 = *s2 + self.b[1] * x - self.a[0] * y;
        *s2 = self.b[2] * x - self.a[1] * y;
        y
    }

    /// State of one channel that has seen the constant input `x` forever (output `x`, since the
    /// DC gain of a low-pass is 1): starting here avoids the start-up transient.
    #[inline]
    pub fn steady_state(&self, x: f64) -> (f64, f64) {
        let dc = (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1]);
        let y = dc * x;
        (y - self.b[0] * x, self.b[2] * x - self.a[1] * y)
    }
}

/// The causal low-pass of the live loop: one biquad state per electrode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CausalLowPass {
    coeffs: Biquad,
    s1: [f64; N_ELECTRODES],
    s2: [f64; N_ELECTRODES],
    primed: bool,
}

impl CausalLowPass {
    /// A filter with the given coefficients; the first sample primes it to steady state.
    pub fn new(coeffs: Biquad) -> Self {
        Self {
            coeffs,
            s1: [0.0; N_ELECTRODES],
            s2: [0.0; N_ELECTRODES],
            primed: false,
        }
    }

    /// The paper's 1 Hz filter at 100 Hz.
    pub fn paper() -> Self {
        Self::new(Biquad::paper())
    }

    /// The coefficients in use.
    pub fn coefficients(&self) -> &Biquad {
        &self.coeffs
    }

    /// The filter's whole state: coefficients, the two delay lines per electrode, and whether it
    /// has been primed (a flight recorder's keyframe; [`CausalLowPass::from_parts`] restores it).
    pub fn parts(&self) -> (Biquad, [f64; N_ELECTRODES], [f64; N_ELECTRODES], bool) {
        (self.coeffs, self.s1, self.s2, self.primed)
    }

    /// A filter in exactly the state [`CausalLowPass::parts`] gave.
    pub fn from_parts(
        coeffs: Biquad,
        s1: [f64; N_ELECTRODES],
        s2: [f64; N_ELECTRODES],
        primed: bool,
    ) -> Self {
        Self {
            coeffs,
            s1,
            s2,
            primed,
        }
    }

    /// Forget the history: the next sample primes the filter to steady state again (used after
    /// new offsets, which make the tared signal jump).
    pub fn reset(&mut self) {
        self.primed = false;
    }

    /// Filter one reading.
    #[inline]
    pub fn step(&mut self, x: &Reading) -> Reading {
        if !self.primed {
            for i in 0..N_ELECTRODES {
                (self.s1[i], self.s2[i]) = self.coeffs.steady_state(x[i]);
            }
            self.primed = true;
        }
        let mut y = Reading::zeros();
        for i in 0..N_ELECTRODES {
            y[i] = self.coeffs.run(&mut self.s1[i], &mut self.s2[i], x[i]);
        }
        y
    }
}

/// Zero-phase filtering of one channel, in place: the biquad forward, then backward.
///
/// As `filtfilt` does, the signal is extended at each end by its point reflection (odd extension)
/// over `pad` samples (capped at `len - 1`), and each pass starts from the steady state of its
/// first input, so the ends carry no start-up transient. Allocates the padded copy: this is for
/// offline data.
pub fn zero_phase(coeffs: &Biquad, signal: &mut [f64], pad: usize) {
    let n = signal.len();
    if n == 0 {
        return;
    }
    let pad = pad.min(n - 1);
    let mut ext = Vec::with_capacity(n + 2 * pad);
    let (first, last) = (signal[0], signal[n - 1]);
    ext.extend((1..=pad).rev().map(|i| 2.0 * first - signal[i]));
    ext.extend_from_slice(signal);
    ext.extend((1..=pad).map(|i| 2.0 * last - signal[n - 1 - i]));
    let pass = |data: &mut dyn Iterator<Item = &mut f64>, x0: f64| {
        let (mut s1, mut s2) = coeffs.steady_state(x0);
        for v in data {
            *v = coeffs.run(&mut s1, &mut s2, *v);
        }
    };
    let x0 = ext[0];
    pass(&mut ext.iter_mut(), x0);
    let xn = ext[ext.len() - 1];
    pass(&mut ext.iter_mut().rev(), xn);
    signal.copy_from_slice(&ext[pad..pad + n]);
}

/// Default padding of [`zero_phase`] for the paper's filter: one second of samples, several
/// time constants of a 1 Hz second-order section.
pub const ZERO_PHASE_PAD: usize = 100;

#[cfg(test)]
mod tests {
    use super::*;

    fn db(g: f64) -> f64 {
        20.0 * g.log10()
    }

    #[test]
    fn causal_gain_meets_the_paper_band() {
        let f = Biquad::paper();
        assert!((db(f.gain_at(100.0, 0.05))).abs() < 0.01, "gain at 0.05 Hz");
        let g1 = db(f.gain_at(100.0, 1.0));
        assert!((g1 + 3.0103).abs() < 0.2, "gain at 1 Hz is {g1} dB");
        let g10 = db(f.gain_at(100.0, 10.0));
        assert!(g10 < -35.0, "gain at 10 Hz is {g10} dB");
    }

    /// The analytic gain must agree with what the filter does to a sine in steady state.
    #[test]
    fn measured_sine_gain_matches_analytic_gain() {
        let coeffs = Biquad::paper();
        for &f in &[0.05, 1.0, 10.0] {
            let mut lp = CausalLowPass::new(coeffs);
            let n = 40_000; // 400 s: whole periods of each test frequency
            // Amplitude of the steady-state output by projection on sin and cos over the
            // second half (a sample peak misses the true peak at 10 samples a period).
            let (mut ps, mut pc) = (0.0, 0.0);
            for k in 0..n {
                let ph = 2.0 * std::f64::consts::PI * f * k as f64 / 100.0;
                let y = lp.step(&Reading::from_element(ph.sin()))[0];
                if k >= n / 2 {
                    ps += y * ph.sin();
                    pc += y * ph.cos();
                }
            }
            let peak = 2.0 / (n / 2) as f64 * ps.hypot(pc);
            let expected = coeffs.gain_at(100.0, f);
            assert!(
                (peak - expected).abs() < 2e-3 * expected.max(1e-3) + 1e-4,
                "{f} Hz: measured {peak}, analytic {expected}"
            );
        }
    }

    #[test]
    fn steady_state_start_has_no_transient() {
        let mut lp = CausalLowPass::paper();
        let x = Reading::from_element(-123.5);
        for _ in 0..10 {
            let y = lp.step(&x);
            assert!((y - x).amax() < 1e-9);
        }
    }

    #[test]
    fn zero_phase_has_no_lag_on_a_slow_sine() {
        let coeffs = Biquad::paper();
        let n = 2000; // 20 s, four periods of 0.2 Hz
        let w = 2.0 * std::f64::consts::PI * 0.2 / 100.0;
        let clean: Vec<f64> = (0..n).map(|k| (w * k as f64).sin()).collect();
        let mut zp = clean.clone();
        zero_phase(&coeffs, &mut zp, ZERO_PHASE_PAD);
        let mut causal = clean.clone();
        let mut lp = CausalLowPass::new(coeffs);
        for v in causal.iter_mut() {
            *v = lp.step(&Reading::from_element(*v))[0];
        }
        // Lag by cross-correlation over the middle, in samples.
        let lag_of = |y: &[f64]| -> i64 {
            let mut best = (0i64, f64::MIN);
            for lag in -50i64..=50 {
                let mut acc = 0.0;
                for k in 200..(n - 200) {
                    acc += clean[k] * y[(k as i64 + lag) as usize];
                }
                if acc > best.1 {
                    best = (lag, acc);
                }
            }
            best.0
        };
        assert_eq!(lag_of(&zp), 0, "zero-phase output lags");
        assert!(
            lag_of(&causal) > 5,
            "the causal filter should lag, else this test proves nothing"
        );
        // Also pointwise: the zero-phase output tracks the sine within its (squared) gain.
        let g = coeffs.gain_at(100.0, 0.2).powi(2);
        for k in 0..n {
            assert!((zp[k] - g * clean[k]).abs() < 0.01, "sample {k}");
        }
    }

    #[test]
    fn bad_cutoffs_are_refused() {
        assert!(Biquad::butterworth_low_pass(100.0, 0.0).is_err());
        assert!(Biquad::butterworth_low_pass(100.0, 50.0).is_err());
        assert!(Biquad::butterworth_low_pass(100.0, f64::NAN).is_err());
        assert!(Biquad::butterworth_low_pass(f64::NAN, 1.0).is_err());
    }

    #[test]
    fn zero_phase_handles_tiny_inputs() {
        let c = Biquad::paper();
        let mut empty: [f64; 0] = [];
        zero_phase(&c, &mut empty, 100);
        let mut one = [3.0];
        zero_phase(&c, &mut one, 100);
        assert!((one[0] - 3.0).abs() < 1e-12);
    }

    /// The delay the servo's time constant is derived from: the analogue prototype's
    /// `sqrt(2) / (2 pi f_c)`, and what a slow ramp through the filter shows.
    #[test]
    fn the_dc_group_delay_is_the_butterworth_s_and_a_ramp_lags_by_it() {
        let f = Biquad::paper();
        let d = f.dc_group_delay_s(TACTILE_RATE_HZ);
        let analogue = std::f64::consts::SQRT_2 / (2.0 * std::f64::consts::PI * PAPER_CUTOFF_HZ);
        assert!((d - analogue).abs() < 1e-3, "{d} against {analogue}");
        // A ramp of one count per sample, after the transient, trails by the delay in samples.
        let (mut s1, mut s2) = f.steady_state(0.0);
        let mut y = 0.0;
        for k in 0..2000 {
            y = f.run(&mut s1, &mut s2, f64::from(k));
        }
        let lag = 1999.0 - y;
        assert!((lag - d * TACTILE_RATE_HZ).abs() < 1e-6, "{lag} samples");
    }
}
