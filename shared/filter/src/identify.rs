//! Identification of the acceleration model from a recording with a
//! reference orientation (ALGORITHM.md §2: "a tool identifies them from a
//! recording with reference orientation, by least squares on a_t = y_t + g_t").
//!
//! Why: the defaults serve unknown recordings; a lab session with a
//! reference (optical markers, a simulator's truth) lets the acceleration
//! model, the noise and the rate of the segment be measured instead of
//! guessed. Given the samples and the true up vector per sample:
//!
//! * free acceleration `a = y - g0 * up - b`, with `b` given per sample or
//!   estimated by least squares (the mean of `y - g0 * up`; §8.4 warns that
//!   the sensor-frame acceleration is not zero-mean, so this estimate carries
//!   that mean);
//! * the AR(2) of the filter's acceleration model, in the filter's form:
//!   with `zeros_at_dc = d` the filter drives `s` with the AR(2) and
//!   `a = (1 - z^-1)^d s`, so `s` is `a` summed `d` times (mean removed
//!   first), and the AR(2) is fitted to `s` by least squares, pooled over the
//!   three axes, then projected into the stationary triangle. The poles also
//!   give the rate-independent `freq_hz` / `damping`;
//! * the paper's AR(5) on `a` itself, for information (its DC gain shows
//!   §8.1's problem);
//! * the acceleration sd, the white-noise sd (from the third difference of
//!   `a`, where a smooth acceleration has no power left: `var(Δ³v) = 20 sv²`),
//!   and the per-axis rms rate of the up vector (`rate_sd_radps`).
//!
//! [`Identified::apply`] writes the refinement into a [`Params`].

use crate::math::{is_finite3, V3};

/// One value per axis (x, y, z): the reference tracks come as arrays (the
/// estimates' and the truth files' form), and the identification works per
/// axis.
type Axes = [f64; 3];
use crate::params::Params;
use crate::Sample;
use serde::{Deserialize, Serialize};

/// Errors of [`identify`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    /// The reference (or offset) has another length than the recording.
    #[error("the reference has {reference} rows but the recording {samples} samples")]
    LengthMismatch {
        /// Samples in the recording.
        samples: usize,
        /// Rows of the reference.
        reference: usize,
    },
    /// Too few usable (finite, consecutive) samples to fit the models.
    #[error("only {0} usable samples: at least 100 are needed")]
    TooFewSamples(usize),
    /// The sample rate is not a finite positive number.
    #[error("sample rate {0} Hz must be a finite number > 0")]
    BadRate(f64),
}

/// What [`identify`] found: a refinement of [`Params`] plus figures for
/// information. Serialisable (TOML, JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identified {
    /// Sample rate the coefficients belong to, Hz.
    pub rate_hz: f64,
    /// Samples used.
    pub samples_used: usize,
    /// Offset used (the mean of the given one, or the least-squares one), m/s^2.
    pub offset_mps2: Axes,
    /// Whether the offset was estimated (no reference offset given).
    pub offset_estimated: bool,
    /// Mean free acceleration per axis after removing the offset (zero when
    /// the offset was estimated), m/s^2.
    pub acc_mean_mps2: Axes,
    /// Standard deviation of the free acceleration, pooled per axis, m/s^2.
    pub acc_sd_mps2: f64,
    /// Accelerometer white-noise sd, m/s^2 per axis.
    pub noise_sd_mps2: f64,
    /// Rms rate of the up vector per axis, rad/s (the filter's `rate_sd_radps`).
    pub rate_sd_radps: f64,
    /// Zeros at DC of the model the AR(2) was fitted for.
    pub zeros_at_dc: u32,
    /// AR(2) coefficients of the filter's driven process `s`, at `rate_hz`.
    pub ar2: [f64; 2],
    /// Resonance frequency of the AR(2) poles, Hz.
    pub freq_hz: f64,
    /// Damping ratio of the AR(2) poles.
    pub damping: f64,
    /// The paper's AR(5) on the acceleration itself (information only).
    pub ar5: [f64; 5],
    /// DC gain of the AR(5), `1 / (1 - sum c)` (§8.1: 20-40 when identified).
    pub ar5_dc_gain: f64,
}

/// Least squares AR(n) fit pooled over several series: `x_t = sum c_i x_{t-i}`.
pub(crate) fn fit_ar<const N: usize>(series: &[Vec<f64>]) -> Option<[f64; N]> {
    let mut ata = vec![[0.0f64; N]; N];
    let mut atb = [0.0f64; N];
    let mut rows = 0usize;
    for x in series {
        for t in N..x.len() {
            let mut reg = [0.0; N];
            for (i, r) in reg.iter_mut().enumerate() {
                *r = x[t - 1 - i];
            }
            for i in 0..N {
                for j in 0..N {
                    ata[i][j] += reg[i] * reg[j];
                }
                atb[i] += reg[i] * x[t];
            }
            rows += 1;
        }
    }
    if rows < 2 * N {
        return None;
    }
    // Ridge of a relative 1e-12 keeps it solvable on degenerate input.
    let tr: f64 = (0..N).map(|i| ata[i][i]).sum::<f64>() / N as f64;
    for (i, row) in ata.iter_mut().enumerate() {
        row[i] += 1e-12 * tr + 1e-300;
    }
    solve(ata, atb)
}

/// Gaussian elimination with partial pivoting.
fn solve<const N: usize>(mut a: Vec<[f64; N]>, mut b: [f64; N]) -> Option<[f64; N]> {
    for c in 0..N {
        let p = (c..N).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c] == 0.0 || !a[p][c].is_finite() {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        for r in c + 1..N {
            let f = a[r][c] / a[c][c];
            for k in c..N {
                a[r][k] -= f * a[c][k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0; N];
    for c in (0..N).rev() {
        let s: f64 = (c + 1..N).map(|k| a[c][k] * x[k]).sum();
        x[c] = (b[c] - s) / a[c][c];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Project AR(2) coefficients into the stationary triangle
/// (`|c2| < 1`, `c2 < 1 - |c1|`) with a small margin.
pub(crate) fn stationary_ar2(c: [f64; 2]) -> [f64; 2] {
    let m = 1e-4;
    let c2 = c[1].clamp(-1.0 + m, 1.0 - m);
    let lim = 1.0 - c2 - m;
    [c[0].clamp(-lim, lim), c2]
}

/// Resonance frequency (Hz) and damping of a stationary AR(2) at interval `dt`.
pub fn ar2_to_freq_damping(c: [f64; 2], dt: f64) -> (f64, f64) {
    let [c1, c2] = c;
    let disc = c1 * c1 + 4.0 * c2;
    let (re_ln, im_ln) = if disc < 0.0 {
        // Complex pair r e^{±iθ}: r² = -c2, cos θ = c1 / (2r).
        let r = (-c2).sqrt();
        let th = (c1 / (2.0 * r)).clamp(-1.0, 1.0).acos();
        (r.ln(), th)
    } else {
        // Two real poles p1, p2: continuous-time s = ln p / dt; the
        // equivalent critically/over-damped pair has w0 = sqrt(s1 s2).
        let sq = disc.sqrt();
        let p1 = ((c1 + sq) / 2.0).clamp(1e-9, 1.0 - 1e-9);
        let p2 = ((c1 - sq) / 2.0).clamp(1e-9, 1.0 - 1e-9);
        let (s1, s2) = (-p1.ln() / dt, -p2.ln() / dt);
        let w0 = (s1 * s2).sqrt();
        let z = (s1 + s2) / (2.0 * w0);
        return (w0 / (2.0 * std::f64::consts::PI), z);
    };
    let sr = re_ln / dt;
    let si = im_ln / dt;
    let w0 = (sr * sr + si * si).sqrt();
    let z = (-sr / w0).max(1e-6);
    (w0 / (2.0 * std::f64::consts::PI), z)
}

/// Identify the acceleration model from `samples` and the true `up` vector
/// per sample (unit, sensor frame). `offset`: the true offset per sample, or
/// `None` to estimate a constant one by least squares. `fs`: sample rate, Hz.
/// Uses the default [`Params`] (gravity, zeros at DC); see [`identify_with`].
pub fn identify(
    samples: &[Sample],
    up: &[Axes],
    offset: Option<&[Axes]>,
    fs: f64,
) -> Result<Identified, IdentifyError> {
    identify_with(samples, up, offset, fs, &Params::default())
}

/// [`identify`] with the gravity and model form taken from `params`.
pub fn identify_with(
    samples: &[Sample],
    up: &[Axes],
    offset: Option<&[Axes]>,
    fs: f64,
    params: &Params,
) -> Result<Identified, IdentifyError> {
    if !(fs.is_finite() && fs > 0.0) {
        return Err(IdentifyError::BadRate(fs));
    }
    if up.len() != samples.len() {
        return Err(IdentifyError::LengthMismatch {
            samples: samples.len(),
            reference: up.len(),
        });
    }
    if let Some(b) = offset {
        if b.len() != samples.len() {
            return Err(IdentifyError::LengthMismatch {
                samples: samples.len(),
                reference: b.len(),
            });
        }
    }
    let g0 = params.gravity_mps2;
    let dt = 1.0 / fs;
    // Usable samples, split into runs at unusable ones and at time gaps.
    let ok = |i: usize| {
        is_finite3(&V3::from(samples[i].acc))
            && is_finite3(&V3::from(up[i]))
            && offset.is_none_or(|b| is_finite3(&V3::from(b[i])))
            && samples[i].t.is_finite()
    };
    let mut runs: Vec<Vec<usize>> = Vec::new();
    let mut cur: Vec<usize> = Vec::new();
    for i in 0..samples.len() {
        let cont = cur.last().is_some_and(|&j| {
            let d = samples[i].t - samples[j].t;
            i == j + 1 && d > 0.0 && d < 1.5 * dt
        });
        if !ok(i) || !cont {
            if cur.len() > 1 {
                runs.push(std::mem::take(&mut cur));
            } else {
                cur.clear();
            }
        }
        if ok(i) {
            cur.push(i);
        }
    }
    if cur.len() > 1 {
        runs.push(cur);
    }
    let used: usize = runs.iter().map(Vec::len).sum();
    if used < 100 {
        return Err(IdentifyError::TooFewSamples(used));
    }
    // y - g0 up.
    let rest = |i: usize| -> Axes {
        let y = samples[i].acc;
        let u = up[i];
        [y[0] - g0 * u[0], y[1] - g0 * u[1], y[2] - g0 * u[2]]
    };
    let mut mean_rest = [0.0; 3];
    let mut mean_b = [0.0; 3];
    for &i in runs.iter().flatten() {
        let r = rest(i);
        for k in 0..3 {
            mean_rest[k] += r[k] / used as f64;
            if let Some(b) = offset {
                mean_b[k] += b[i][k] / used as f64;
            }
        }
    }
    let offset_estimated = offset.is_none();
    let b_of = |i: usize| -> Axes {
        match offset {
            Some(b) => b[i],
            None => mean_rest,
        }
    };
    let offset_mps2 = if offset_estimated { mean_rest } else { mean_b };
    // Free acceleration per run and axis.
    let acc: Vec<[Vec<f64>; 3]> = runs
        .iter()
        .map(|r| {
            let mut a: [Vec<f64>; 3] = Default::default();
            for &i in r {
                let v = rest(i);
                let b = b_of(i);
                for k in 0..3 {
                    a[k].push(v[k] - b[k]);
                }
            }
            a
        })
        .collect();
    let mut acc_mean = [0.0; 3];
    for a in &acc {
        for k in 0..3 {
            acc_mean[k] += a[k].iter().sum::<f64>() / used as f64;
        }
    }
    let mut var = 0.0;
    for a in &acc {
        for k in 0..3 {
            var += a[k].iter().map(|v| (v - acc_mean[k]).powi(2)).sum::<f64>();
        }
    }
    let acc_sd = (var / (3 * used) as f64).sqrt();
    // Noise from the third difference.
    let (mut d3, mut nd3) = (0.0, 0usize);
    for a in &acc {
        for x in a.iter() {
            for t in 3..x.len() {
                let d = x[t] - 3.0 * x[t - 1] + 3.0 * x[t - 2] - x[t - 3];
                d3 += d * d;
                nd3 += 1;
            }
        }
    }
    let noise_sd = if nd3 > 0 {
        (d3 / nd3 as f64 / 20.0).sqrt()
    } else {
        params.noise_sd_mps2
    };
    // Rate of the up vector.
    let (mut w2, mut nw) = (0.0, 0usize);
    for r in &runs {
        for p in r.windows(3) {
            let (a, c) = (up[p[0]], up[p[2]]);
            let d = [
                (c[0] - a[0]) / (2.0 * dt),
                (c[1] - a[1]) / (2.0 * dt),
                (c[2] - a[2]) / (2.0 * dt),
            ];
            w2 += d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            nw += 1;
        }
    }
    let rate_sd = if nw > 0 {
        (w2 / nw as f64 / 3.0).sqrt().max(1e-3)
    } else {
        params.rate_sd_radps
    };
    // The filter's driven process: a summed `zeros_at_dc` times.
    let zd = params.acceleration.zeros_at_dc;
    let mut driven: Vec<Vec<f64>> = Vec::new();
    for a in &acc {
        for (k, x) in a.iter().enumerate() {
            let mut s: Vec<f64> = x.iter().map(|v| v - acc_mean[k]).collect();
            for _ in 0..zd {
                let mut c = 0.0;
                for v in s.iter_mut() {
                    c += *v;
                    *v = c;
                }
                let m = s.iter().sum::<f64>() / s.len().max(1) as f64;
                for v in s.iter_mut() {
                    *v -= m;
                }
            }
            driven.push(s);
        }
    }
    let ar2 = stationary_ar2(fit_ar::<2>(&driven).unwrap_or([0.0, 0.0]));
    let (freq_hz, damping) = ar2_to_freq_damping(ar2, dt);
    let centred: Vec<Vec<f64>> = acc
        .iter()
        .flat_map(|a| {
            (0..3).map(move |k| a[k].iter().map(|v| v - acc_mean[k]).collect::<Vec<f64>>())
        })
        .collect();
    let ar5 = fit_ar::<5>(&centred).unwrap_or([0.0; 5]);
    let s5: f64 = ar5.iter().sum();
    Ok(Identified {
        rate_hz: fs,
        samples_used: used,
        offset_mps2,
        offset_estimated,
        acc_mean_mps2: if offset_estimated { [0.0; 3] } else { acc_mean },
        acc_sd_mps2: acc_sd,
        noise_sd_mps2: noise_sd,
        rate_sd_radps: rate_sd,
        zeros_at_dc: zd,
        ar2,
        freq_hz,
        damping,
        ar5,
        ar5_dc_gain: if (1.0 - s5).abs() > 1e-12 {
            1.0 / (1.0 - s5)
        } else {
            f64::INFINITY
        },
    })
}

impl Identified {
    /// Write the refinement into `p`: the AR(2) (coefficients at
    /// `rate_hz`, and the equivalent `freq_hz` / `damping` for other rates),
    /// the model form it was fitted for, the noise and the rate sd. The
    /// offset becomes the initial offset when it came from a reference.
    pub fn apply(&self, p: &mut Params) {
        let a = &mut p.acceleration;
        a.zeros_at_dc = self.zeros_at_dc;
        a.ar = Some(self.ar2);
        a.ar_rate_hz = Some(self.rate_hz);
        if self.freq_hz.is_finite() && self.freq_hz > 0.0 {
            a.freq_hz = self.freq_hz;
        }
        if self.damping.is_finite() && self.damping > 0.0 {
            a.damping = self.damping;
        }
        if self.noise_sd_mps2.is_finite() && self.noise_sd_mps2 > 0.0 {
            p.noise_sd_mps2 = self.noise_sd_mps2;
        }
        if self.rate_sd_radps.is_finite() && self.rate_sd_radps > 0.0 {
            p.rate_sd_radps = self.rate_sd_radps;
        }
        if !self.offset_estimated && self.offset_mps2.iter().all(|v| v.is_finite()) {
            p.offset.initial_mps2 = self.offset_mps2;
        }
    }

    /// One line for a report.
    pub fn summary(&self) -> String {
        format!(
            "{} samples at {:.2} Hz: acceleration sd {:.3} m/s^2, noise sd {:.4} m/s^2, rate sd {:.3} rad/s; \
             AR(2) of the {}-times summed acceleration [{:.5}, {:.5}] ({:.3} Hz, damping {:.3}); \
             AR(5) [{:.3}, {:.3}, {:.3}, {:.3}, {:.3}] (DC gain {:.1}); offset [{:.3}, {:.3}, {:.3}] m/s^2{}",
            self.samples_used,
            self.rate_hz,
            self.acc_sd_mps2,
            self.noise_sd_mps2,
            self.rate_sd_radps,
            self.zeros_at_dc,
            self.ar2[0],
            self.ar2[1],
            self.freq_hz,
            self.damping,
            self.ar5[0],
            self.ar5[1],
            self.ar5[2],
            self.ar5[3],
            self.ar5[4],
            self.ar5_dc_gain,
            self.offset_mps2[0],
            self.offset_mps2[1],
            self.offset_mps2[2],
            if self.offset_estimated {
                " (least squares)"
            } else {
                " (reference)"
            }
        )
    }
}
