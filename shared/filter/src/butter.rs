//! Butterworth low-pass filters: the paper's baseline (Sec. III) and the
//! smoothing of dy/dt for the rotation estimate (ALGORITHM.md §3, §6).
//!
//! Designed for any order (even), sample rate and cut-off by the bilinear
//! transform with pre-warping, run as a cascade of second-order sections in
//! transposed direct form II. `filtfilt` is the zero-phase (forward-backward)
//! version, started in steady state on an odd reflection of each end, as
//! SciPy's `sosfiltfilt` does.

use serde::{Deserialize, Serialize};

/// One second-order section: `H(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Biquad {
    /// Numerator coefficients b0, b1, b2.
    pub b: [f64; 3],
    /// Denominator coefficients a1, a2 (a0 = 1).
    pub a: [f64; 2],
}

impl Biquad {
    /// Gain at DC.
    pub fn dc_gain(&self) -> f64 {
        (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1])
    }

    /// The transposed-direct-form-II state that a constant input `x0` has
    /// settled into (output `dc_gain * x0`).
    pub fn steady_state(&self, x0: f64) -> [f64; 2] {
        let y0 = self.dc_gain() * x0;
        let z2 = self.b[2] * x0 - self.a[1] * y0;
        let z1 = self.b[1] * x0 - self.a[0] * y0 + z2;
        [z1, z2]
    }

    /// One step: input `x`, state `z` updated, output returned.
    #[inline(always)]
    pub fn step(&self, z: &mut [f64; 2], x: f64) -> f64 {
        let y = self.b[0] * x + z[0];
        z[0] = self.b[1] * x - self.a[0] * y + z[1];
        z[1] = self.b[2] * x - self.a[1] * y;
        y
    }
}

/// Design errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    /// The cut-off must lie strictly between 0 and the Nyquist frequency.
    #[error("cut-off {cutoff_hz} Hz must be > 0 and below the Nyquist frequency {nyquist_hz} Hz")]
    CutoffOutOfRange {
        /// Requested cut-off, Hz.
        cutoff_hz: f64,
        /// Half the sample rate, Hz.
        nyquist_hz: f64,
    },
    /// Only even orders from 2 to 16 are designed.
    #[error("order {0} is not supported: use an even order from 2 to 16")]
    BadOrder(usize),
}

/// A designed Butterworth low-pass: the cascade of its sections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Butterworth {
    /// Sections, applied in order.
    pub sections: Vec<Biquad>,
}

impl Butterworth {
    /// Design an `order`-th order low-pass with cut-off `cutoff_hz` (-3 dB)
    /// at sample rate `fs_hz`.
    pub fn lowpass(order: usize, cutoff_hz: f64, fs_hz: f64) -> Result<Self, DesignError> {
        let nyquist_hz = fs_hz / 2.0;
        if !(cutoff_hz > 0.0 && cutoff_hz < nyquist_hz && fs_hz.is_finite()) {
            return Err(DesignError::CutoffOutOfRange {
                cutoff_hz,
                nyquist_hz,
            });
        }
        if !(2..=16).contains(&order) || !order.is_multiple_of(2) {
            return Err(DesignError::BadOrder(order));
        }
        // Pre-warped analogue cut-off; bilinear transform s = 2 fs (z-1)/(z+1).
        let k = (std::f64::consts::PI * cutoff_hz / fs_hz).tan();
        let k2 = k * k;
        let sections = (0..order / 2)
            .map(|i| {
                // Analogue pole pair: s^2 + 2 sin(theta) s + 1 (normalised), theta
                // the pole angle from the imaginary axis.
                let theta = std::f64::consts::PI * (2 * i + 1) as f64 / (2 * order) as f64;
                let q2 = 2.0 * theta.sin(); // 1/Q
                let norm = 1.0 / (1.0 + q2 * k + k2);
                let b0 = k2 * norm;
                Biquad {
                    b: [b0, 2.0 * b0, b0],
                    a: [2.0 * (k2 - 1.0) * norm, (1.0 - q2 * k + k2) * norm],
                }
            })
            .collect();
        Ok(Self { sections })
    }

    /// A fresh causal runner with every section at rest at `x0`.
    pub fn runner(&self, x0: f64) -> Runner<'_> {
        Runner {
            filter: self,
            state: self.steady_states(x0),
        }
    }

    fn steady_states(&self, x0: f64) -> Vec<[f64; 2]> {
        // Unity DC gain per section, so each section sees x0 at its input.
        self.sections.iter().map(|s| s.steady_state(x0)).collect()
    }

    /// Causal filtering of `x`, started in steady state on `x[0]`.
    pub fn filter(&self, x: &[f64]) -> Vec<f64> {
        let Some(&x0) = x.first() else {
            return Vec::new();
        };
        let mut r = self.runner(x0);
        x.iter().map(|&v| r.step(v)).collect()
    }

    /// Zero-phase filtering: forward then backward, each started in steady
    /// state, over an odd reflection of `pad` samples at both ends (SciPy's
    /// `sosfiltfilt` with `padtype='odd'`). `pad` is clamped to `x.len() - 1`.
    pub fn filtfilt(&self, x: &[f64], pad: usize) -> Vec<f64> {
        let n = x.len();
        if n == 0 {
            return Vec::new();
        }
        let pad = pad.min(n - 1);
        let mut ext = Vec::with_capacity(n + 2 * pad);
        for i in (1..=pad).rev() {
            ext.push(2.0 * x[0] - x[i]);
        }
        ext.extend_from_slice(x);
        for i in 1..=pad {
            ext.push(2.0 * x[n - 1] - x[n - 1 - i]);
        }
        let mut fwd = self.filter(&ext);
        fwd.reverse();
        let mut back = self.filter(&fwd);
        back.reverse();
        back.drain(..pad);
        back.truncate(n);
        back
    }
}

/// A causal Butterworth in progress (one channel).
#[derive(Debug, Clone)]
pub struct Runner<'a> {
    filter: &'a Butterworth,
    state: Vec<[f64; 2]>,
}

impl Runner<'_> {
    /// Filter one sample.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        let mut v = x;
        for (s, z) in self.filter.sections.iter().zip(self.state.iter_mut()) {
            v = s.step(z, v);
        }
        v
    }

    /// Restart at rest on `x0` (after a gap).
    pub fn reset(&mut self, x0: f64) {
        self.state = self.filter.steady_states(x0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gain_at(f: &Butterworth, hz: f64, fs: f64) -> f64 {
        // Measure by simulation: amplitude of the steady-state response.
        let n = (fs * 40.0) as usize;
        let x: Vec<f64> = (0..n)
            .map(|i| (2.0 * std::f64::consts::PI * hz * i as f64 / fs).sin())
            .collect();
        let y = f.filter(&x);
        y[n / 2..].iter().fold(0.0f64, |m, v| m.max(v.abs()))
    }

    #[test]
    fn butterworth_has_unity_dc_and_minus_3db_at_cutoff() {
        for &(fs, fc) in &[(100.0, 4.0), (50.0, 1.0), (1000.0, 40.0), (12.5, 4.0)] {
            let f = Butterworth::lowpass(4, fc, fs).expect("design");
            let dc: f64 = f.sections.iter().map(|s| s.dc_gain()).product();
            assert!((dc - 1.0).abs() < 1e-12, "dc {dc}");
            let g = gain_at(&f, fc, fs);
            assert!(
                (g - std::f64::consts::FRAC_1_SQRT_2).abs() < 0.01,
                "fs {fs} fc {fc}: {g}"
            );
            // 4th order: -24 dB/octave well above the cut-off.
            if 4.0 * fc < fs / 2.0 {
                assert!(gain_at(&f, 4.0 * fc, fs) < 0.01);
            }
        }
    }

    #[test]
    fn matches_scipy_design() {
        // scipy.signal.butter(4, 4, fs=100, output='sos')
        let f = Butterworth::lowpass(4, 4.0, 100.0).expect("design");
        let b0 = f.sections[0].b[0] * f.sections[1].b[0];
        assert!((b0 - 0.000_183_216_023_369_7).abs() < 1e-12, "{b0}");
    }

    #[test]
    fn filtfilt_is_zero_phase_and_keeps_constants() {
        let f = Butterworth::lowpass(4, 2.0, 100.0).expect("design");
        let c = vec![3.5; 500];
        for v in f.filtfilt(&c, 60) {
            assert!((v - 3.5).abs() < 1e-9);
        }
        // A slow sine comes out without delay.
        let x: Vec<f64> = (0..2000)
            .map(|i| (2.0 * std::f64::consts::PI * 0.2 * i as f64 / 100.0).sin())
            .collect();
        let y = f.filtfilt(&x, 60);
        let err = x[200..1800]
            .iter()
            .zip(&y[200..1800])
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(err < 1e-3, "{err}");
    }

    #[test]
    fn rejects_bad_designs() {
        assert!(Butterworth::lowpass(4, 60.0, 100.0).is_err());
        assert!(Butterworth::lowpass(4, 0.0, 100.0).is_err());
        assert!(Butterworth::lowpass(3, 4.0, 100.0).is_err());
    }
}
