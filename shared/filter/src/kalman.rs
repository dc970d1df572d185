//! The real-time (causal) filter: the Luinge-Veltink model (ALGORITHM.md §1,
//! §2, §4) with what §8 shows is needed to make it work.
//!
//! Signal model, sensor frame: `y = a + h + b + v` with `h = -g = g0 * up`.
//! Accelerometer only, per axis the state is `[h, h', s_t, s_{t-1}, s_{t-2}]`:
//!
//! * `h` rotates with the segment; its rate `h'` is a first-order Markov
//!   process with the segment's rms angular velocity (`rate_sd_radps`,
//!   eq. 17's `sw`) and correlation time `rate_tau_s`: the rotation of
//!   eq. 5-8 carried as a state, so the prediction follows a movement instead
//!   of lagging behind it. With `rate_activity_gain > 0` the rate noise
//!   follows the running power of the estimated rate (fast tracking during
//!   movement, strong smoothing when still).
//! * the acceleration is AR(2) (eq. 2) on a driven process `s`, and
//!   `a = (1 - z^-1)^d s` with `d = zeros_at_dc` (default 1). §8.1: an
//!   identified AR with a DC gain of 20-40 lets every gravity error hide in
//!   the acceleration; with `d >= 1` the model has no power at DC: the
//!   paper's assumption that acceleration is zero-mean, enforced. When
//!   `d < 2` the last state feeds nothing and the step runs on 4 states.
//! * the acceleration variance adapts to the measured activity (a running
//!   mean of the innovation power, `activity_tau_s`): quiet periods trust the
//!   accelerometer, vigorous ones the model.
//! * the centripetal acceleration of a segment turning about a joint below
//!   the sensor is not zero-mean: it always shortens the reading along the
//!   reference axis e, so the inclination looks larger whenever the segment
//!   turns. `r |w x e|^2` (lever `acceleration.centripetal_lever_m`, its
//!   sign from how the sensor is worn, bounded by `centripetal_max_mps2`)
//!   is added back along e in the update, with `w = h x h' / g0^2` the
//!   predicted rate across gravity.
//!
//! The three axes share dynamics and isotropic noise, so they share one
//! covariance and one gain: one small Riccati step per sample serves all
//! three (about 10 M samples/s on one core). After each update the gravity
//! estimate is put back on the sphere |h| = g0 and its rate made tangent to
//! it (eq. 4).
//!
//! With a gyroscope (`gyro.enabled` and a sample carrying a rate of turn)
//! the step switches to the gyro-aided EKF of [`crate::gyro`]: gravity
//! predicted by the measured rotation, the gyro bias a state.
//!
//! The offset is estimated apart (see [`crate::offset`]): from the gravity
//! norm and the vertical-velocity constraint, per window, along the
//! directions gravity visits (§8.2-8.5).

use crate::gyro::{GyroCoefficients, GyroState};
use crate::math::{incl_deg, is_plausible3, V3};
use crate::offset::OffsetState;
use crate::params::{AccelerationModel, GyroMethod, OffsetModel, Params, ParamsError};
use crate::strapdown::{StrapdownCoefficients, StrapdownState};
use crate::{flags, Estimate, Sample};
use serde::{Deserialize, Serialize};

/// Time constant of the running mean of up along the reference axis that
/// tells how the sensor is worn (the centripetal term's sign), s.
const MOUNT_TAU_S: f64 = 60.0;
/// That mean beyond -this: worn upside down; beyond +this: as mounted.
const MOUNT_SWITCH: f64 = 0.3;

/// Per-axis state length: `[h, h', s_t, s_{t-1}, s_{t-2}]`.
pub const NS: usize = 5;
pub(crate) type MS = [[f64; NS]; NS];

/// Coefficients derived from [`Params`] at one sample rate (VQF's
/// `Coefficients`): private, recomputed on `new`.
#[derive(Debug, Clone)]
struct Coefficients {
    dt: f64,
    g0: f64,
    /// Rate decay per step.
    rho: f64,
    /// Rate process noise per step (the floor when adaptive).
    q_rate: f64,
    /// Rate noise per step per unit of measured rate power.
    q_rate_gain: f64,
    /// AR(2) coefficients of s.
    c1: f64,
    c2: f64,
    /// s process noise per unit of acceleration variance.
    q_s_per_var: f64,
    /// Stationary covariance of [s_t, s_{t-1}, s_{t-2}] per unit acceleration variance.
    p_s_per_var: [[f64; 3]; 3],
    /// Measurement row of the acceleration: a = m . [s_t, s_{t-1}, s_{t-2}].
    m: [f64; 3],
    r_v: f64,
    act_alpha: f64,
    var_min: f64,
    var_max: f64,
    gain: f64,
    norm_gain: f64,
    /// Huber threshold of the accelerometer-only update, squared, times the
    /// 3 axes (infinite when off).
    reject_lim2: f64,
    gap_s: f64,
    /// `acceleration.centripetal_lever_m / g0^4`: times |(h x h') x e|^2
    /// it is the centripetal acceleration along the reference axis e.
    centripetal: f64,
    /// `acceleration.centripetal_max_mps2`.
    centripetal_max: f64,
    /// Gain per step of the running mean `axis_mean`.
    mount_alpha: f64,
    settle_s: f64,
    window_n: u64,
    window_s: f64,
    axis: usize,
    saturation: f64,
    gyro_enabled: bool,
    gyro: GyroCoefficients,
    strapdown: Option<StrapdownCoefficients>,
    offset_sd_max: f64,
    /// The offset model of the accelerometer-only filter: `params.offset`
    /// with `dynamic_sd_per_var_acc_only` in place of `dynamic_sd_per_var`.
    offset_acc_only: OffsetModel,
}

/// AR(2) coefficients of the acceleration model at sample interval `dt`.
pub fn ar2_coefficients(m: &AccelerationModel, dt: f64) -> [f64; 2] {
    if let (Some(c), Some(r)) = (m.ar, m.ar_rate_hz) {
        if (r * dt - 1.0).abs() < 1e-3 {
            return c;
        }
    }
    let w = 2.0 * std::f64::consts::PI * m.freq_hz * dt;
    let z = m.damping;
    if z < 1.0 {
        let r = (-z * w).exp();
        let th = w * (1.0 - z * z).sqrt();
        [2.0 * r * th.cos(), -r * r]
    } else {
        // Two real poles.
        let d = (z * z - 1.0).sqrt();
        let p1 = (-(z - d) * w).exp();
        let p2 = (-(z + d) * w).exp();
        [p1 + p2, -p1 * p2]
    }
}

/// Stationary covariance of `[s_t, s_{t-1}, s_{t-2}]` for the AR(2)
/// `s_t = c1 s_{t-1} + c2 s_{t-2} + w`, `var(w) = 1`: the discrete Lyapunov
/// equation `P = A P A^T + e1 e1^T`, solved by doubling.
fn ar2_stationary(c1: f64, c2: f64) -> [[f64; 3]; 3] {
    type M = [[f64; 3]; 3];
    let mul = |a: &M, b: &M| -> M {
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        r
    };
    let tr = |a: &M| -> M {
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = a[j][i];
            }
        }
        r
    };
    let mut a: M = [[c1, c2, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let mut p: M = [[1.0, 0.0, 0.0], [0.0; 3], [0.0; 3]];
    for _ in 0..64 {
        let apa = mul(&mul(&a, &p), &tr(&a));
        for i in 0..3 {
            for j in 0..3 {
                p[i][j] += apa[i][j];
            }
        }
        a = mul(&a, &a);
        if a.iter().flatten().all(|v| v.abs() < 1e-18) {
            break;
        }
    }
    p
}

impl Coefficients {
    fn new(p: &Params, fs: f64) -> Result<Self, ParamsError> {
        p.validate()?;
        if !(fs.is_finite() && fs > 0.0) {
            return Err(ParamsError {
                key: "sample_rate_hz",
                value: fs.to_string(),
                why: "must be a finite number > 0",
            });
        }
        let dt = 1.0 / fs;
        let g0 = p.gravity_mps2;
        let rho = (-dt / p.rate_tau_s).exp();
        let rate_var = (g0 * p.rate_sd_radps).powi(2);
        let a = &p.acceleration;
        let [c1, c2] = ar2_coefficients(a, dt);
        let m = match a.zeros_at_dc {
            0 => [1.0, 0.0, 0.0],
            1 => [1.0, -1.0, 0.0],
            _ => [1.0, -2.0, 1.0],
        };
        let ps = ar2_stationary(c1, c2);
        // Variance of a per unit driving noise: m P m^T.
        let mut var_per_q = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                var_per_q += m[i] * ps[i][j] * m[j];
            }
        }
        let q_per_var = 1.0 / var_per_q.max(1e-300);
        let mut p_s_per_var = ps;
        for row in p_s_per_var.iter_mut() {
            for v in row.iter_mut() {
                *v *= q_per_var;
            }
        }
        let window_n = (p.offset.window_s * fs).round().max(2.0) as u64;
        let gm = &p.gyro;
        let strapdown = (gm.method == GyroMethod::Strapdown).then(|| {
            let rho_d = (-dt / gm.drift_tau_s).exp();
            let var_d = (g0 * gm.drift_sd_radps).powi(2);
            StrapdownCoefficients {
                q_h: (g0 * gm.noise_sd_radps * dt).powi(2),
                rho: rho_d,
                q_d: var_d * (1.0 - rho_d * rho_d),
                p_d: var_d,
                c1,
                c2,
                m,
                q_s_per_var: q_per_var,
                p_s_per_var,
                var_min: gm.acc_sd_min_mps2.powi(2),
                var_max: a.sd_max_mps2.max(gm.acc_sd_min_mps2).powi(2),
                gain: gm.activity_gain,
                norm_gain: gm.norm_gain,
                reject_sigma: gm.reject_sigma,
                bias_q: gm.bias_rw_radps_per_sqrt_s.powi(2) * dt,
                bias_r: if gm.bias_obs_sd > 0.0 {
                    gm.bias_obs_sd.powi(2) / dt
                } else {
                    0.0
                },
                bias_p0: gm.bias_prior_sd_radps.powi(2),
                rest_var: (gm.rest_gyro_radps * 0.1).powi(2),
                rest_alpha: 1.0 - (-dt / gm.rest_tau_s).exp(),
                rest_w: gm.rest_gyro_radps,
                rest_a: gm.rest_acc_mps2,
                rest_n: (gm.rest_time_s * fs).round().min(u32::MAX as f64) as u32,
                rest_bias_k: 1.0 - (-dt / gm.rest_tau_s).exp(),
                bias_max: gm.bias_max_radps,
                midpoint: gm.midpoint_rate,
            }
        });
        Ok(Self {
            dt,
            g0,
            rho,
            q_rate: rate_var * (1.0 - rho * rho),
            q_rate_gain: p.rate_activity_gain * (1.0 - rho * rho),
            c1,
            c2,
            q_s_per_var: q_per_var,
            p_s_per_var,
            m,
            r_v: p.noise_sd_mps2 * p.noise_sd_mps2,
            act_alpha: 1.0 - (-dt / a.activity_tau_s).exp(),
            var_min: a.sd_min_mps2 * a.sd_min_mps2,
            var_max: a.sd_max_mps2 * a.sd_max_mps2,
            gain: a.activity_gain,
            norm_gain: a.norm_gain,
            reject_lim2: if a.reject_sigma > 0.0 {
                3.0 * a.reject_sigma * a.reject_sigma
            } else {
                f64::INFINITY
            },
            gap_s: p.gap_intervals * dt,
            centripetal: a.centripetal_lever_m / (g0 * g0 * g0 * g0),
            centripetal_max: a.centripetal_max_mps2,
            mount_alpha: 1.0 - (-dt / MOUNT_TAU_S).exp(),
            settle_s: p.settle_s,
            window_n,
            window_s: window_n as f64 * dt,
            axis: p.reference_axis.index(),
            saturation: p.saturation_mps2.unwrap_or(f64::INFINITY),
            gyro_enabled: p.gyro.enabled,
            gyro: GyroCoefficients {
                var_w: p.gyro.noise_sd_radps.powi(2),
                q_bias: p.gyro.bias_rw_radps_per_sqrt_s.powi(2) * dt,
                p_bias: p.gyro.bias_prior_sd_radps.powi(2),
                var_rate: p.rate_sd_radps.powi(2),
                var_min: p.gyro.acc_sd_min_mps2.powi(2),
                var_max: a.sd_max_mps2.max(p.gyro.acc_sd_min_mps2).powi(2),
                gain: p.gyro.activity_gain,
                norm_gain: p.gyro.norm_gain,
            },
            strapdown,
            offset_sd_max: p.gyro.offset_sd_max_mps2,
            offset_acc_only: OffsetModel {
                dynamic_sd_per_var: p.offset.dynamic_sd_per_var_acc_only,
                rate_bias_s2: p.offset.rate_bias_s2_acc_only,
                ..p.offset.clone()
            },
        })
    }
}

/// Everything that changes: serialisable, so it is the calibration
/// checkpoint (`state()` / `set_state()`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// Per axis `[h, h', s_t, s_{t-1}, s_{t-2}]`, m/s^2 and m/s^3 (s in
    /// the units that make its `zeros_at_dc`-th difference m/s^2).
    pub x: [[f64; NS]; 3],
    /// Shared covariance of the per-axis state.
    pub p: MS,
    /// Running acceleration variance (activity), (m/s^2)^2 per axis.
    pub activity: f64,
    /// Running mean square of the gravity rate, (m/s^3)^2 per axis.
    pub rate_activity: f64,
    /// The offset estimator.
    pub offset: OffsetState,
    /// The gyro-aided path, once a sample with a rate of turn was used.
    #[serde(default)]
    pub gyro: Option<GyroState>,
    /// The strapdown gyro path (`gyro.method = "strapdown"`), once a sample
    /// with a rate of turn was used.
    #[serde(default)]
    pub strapdown: Option<StrapdownState>,
    /// Whether gravity has been initialised (false at start and after a gap).
    pub initialised: bool,
    /// Time of the last sample, s.
    pub t_last: Option<f64>,
    /// Time since the last (re)initialisation, s.
    pub since_init_s: f64,
    /// Samples seen.
    pub samples: u64,
    /// Samples not used (non-finite or saturated).
    pub unused: u64,
    /// Time gaps seen.
    pub gaps: u64,
    /// Running mean of the up vector's component along the reference
    /// axis (time constant `MOUNT_TAU_S`): which way the sensor is worn.
    #[serde(default)]
    pub axis_mean: f64,
    /// +1 while the reference axis points up on the whole (worn as the
    /// paper mounts it), -1 while it points down (worn upside down): the
    /// sign of the centripetal term's lever. 0 before the first sample.
    #[serde(default)]
    pub mount_sign: f64,
}

impl State {
    /// Whether a gyro-aided path (EKF or strapdown) has taken over.
    #[inline]
    fn gyro_in_use(&self) -> bool {
        self.gyro.is_some() || self.strapdown.is_some()
    }
}

/// `P -= k ph^T` on the lower triangle, mirrored, the diagonal floored at
/// `floor` (the measurement update of the per-axis state, here and in the
/// strapdown path).
#[inline(always)]
pub(crate) fn p_update<const N: usize>(p: &mut MS, k: &[f64; NS], ph: &[f64; NS], floor: f64) {
    for i in 0..N {
        for j in 0..=i {
            let v = p[i][j] - k[i] * ph[j];
            p[i][j] = v;
            p[j][i] = v;
        }
        p[i][i] = p[i][i].max(floor);
    }
}

/// The causal filter.
#[derive(Debug, Clone)]
pub struct Kalman {
    params: Params,
    c: Coefficients,
    st: State,
    /// Gravity before the last update and its variance per axis (for the
    /// smoother); infinite variance when the last step (re)initialised.
    prior: (V3, f64),
    /// Noise schedule for the next prediction (the smoother's final passes):
    /// acceleration variance per axis, (m/s^2)^2, and rate variance of h'
    /// per axis, (m/s^3)^2, in place of the causal activity estimates.
    schedule: Option<(f64, f64)>,
    /// Gravity and its rate before the last update, with their covariance.
    joint_prior: Option<Joint>,
    /// Keep the predictions (`gravity_prior`, `joint_prior`) of every step:
    /// only the smoother needs them, so the real-time path skips the copies.
    record_priors: bool,
    /// Gyro bias to start the strapdown path with (see `seed_gyro_bias`).
    seed_bias: Option<V3>,
    /// The strapdown path's prediction (state and covariance, before the
    /// update) of the last step, when priors are recorded (the smoother's
    /// RTS pass); `None` when the last step made no strapdown prediction.
    strapdown_prior: Option<([[f64; NS]; 3], MS)>,
    /// The sd of an offset set from outside (`set_offset_with_sd`).
    offset_sd: Option<V3>,
    /// The offset estimator's sd (`OffsetState::sd`) for the bits of its
    /// covariance's diagonal: it changes once a window, the output reports
    /// it every sample (three square roots saved per sample).
    offset_sd_memo: ([u64; 3], V3),
}

/// Gravity `h = g0 * up` and its rate `h'` with their shared per-axis
/// covariance `[var h, cov(h, h'), var h']` (for the smoother's fusion).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Joint {
    pub h: V3,
    pub hd: V3,
    pub p: [f64; 3],
}

impl Kalman {
    /// A filter for sample rate `fs` (Hz).
    pub fn new(params: &Params, fs: f64) -> Result<Self, ParamsError> {
        let c = Coefficients::new(params, fs)?;
        let st = Self::initial_state(params);
        Ok(Self {
            params: params.clone(),
            c,
            st,
            prior: (V3::zeros(), f64::INFINITY),
            schedule: None,
            joint_prior: None,
            record_priors: false,
            seed_bias: None,
            strapdown_prior: None,
            offset_sd: None,
            offset_sd_memo: ([u64::MAX; 3], V3::zeros()),
        })
    }

    fn initial_state(params: &Params) -> State {
        State {
            axis_mean: 0.0,
            mount_sign: 0.0,
            x: [[0.0; NS]; 3],
            p: [[0.0; NS]; NS],
            activity: 0.0,
            rate_activity: 0.0,
            offset: OffsetState::new(&params.offset),
            gyro: None,
            strapdown: None,
            initialised: false,
            t_last: None,
            since_init_s: 0.0,
            samples: 0,
            unused: 0,
            gaps: 0,
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The state (checkpoint).
    pub fn state(&self) -> &State {
        &self.st
    }

    /// Resume from a checkpoint. Non-finite values are repaired: a broken
    /// offset returns to the prior, broken gravity re-initialises.
    pub fn set_state(&mut self, mut st: State) {
        st.offset.repair(&self.params.offset);
        let ok = st.x.iter().flatten().all(|v| v.is_finite())
            && st.p.iter().flatten().all(|v| v.is_finite())
            && st.activity.is_finite();
        if let Some(g) = &st.strapdown {
            let gok =
                g.q.iter()
                    .chain(g.bias.iter())
                    .chain(g.w_mean.iter())
                    .chain(g.y_mean.iter())
                    .all(|v| v.is_finite())
                    && g.x.iter().flatten().all(|v| v.is_finite())
                    && g.p.iter().flatten().all(|v| v.is_finite())
                    && g.activity.is_finite();
            if !gok {
                st.strapdown = None;
                st.initialised = false;
            }
        }
        if let Some(g) = &st.gyro {
            let gok = g.h.iter().chain(g.bias.iter()).all(|v| v.is_finite())
                && g.p.iter().flatten().all(|v| v.is_finite())
                && g.activity.is_finite();
            if !gok {
                st.gyro = None;
                st.initialised = false;
            }
        }
        if !ok {
            st.initialised = false;
            st.activity = 0.0;
            st.x = [[0.0; NS]; 3];
            st.p = [[0.0; NS]; NS];
        }
        self.st = st;
    }

    /// Keep only the calibration (offset) of a checkpoint: for the next
    /// day's start, when gravity and time must start afresh.
    pub fn set_calibration(&mut self, offset: OffsetState) {
        let mut o = offset;
        o.repair(&self.params.offset);
        o.discard_window();
        self.st.offset = o;
    }

    /// Back to the start (the configured initial offset).
    pub fn reset(&mut self) {
        self.st = Self::initial_state(&self.params);
    }

    #[inline(never)]
    fn init_gravity(&mut self, y: &V3) {
        let c = &self.c;
        let v = y - self.st.offset.b;
        let n = v.norm();
        let up = if n > 1e-6 { v * (1.0 / n) } else { V3::x() };
        let var_a = c.var_min.max(self.st.activity.min(c.var_max));
        for k in 0..3 {
            self.st.x[k] = [c.g0 * up[k], 0.0, 0.0, 0.0, 0.0];
        }
        let mut p = [[0.0; NS]; NS];
        // Start: h from one sample, its error the acceleration in it.
        p[0][0] = (0.3 * c.g0).powi(2);
        p[1][1] = c.q_rate / (1.0 - c.rho * c.rho);
        for i in 0..3 {
            for j in 0..3 {
                p[2 + i][2 + j] = c.p_s_per_var[i][j] * var_a;
            }
        }
        self.st.p = p;
        if self.st.mount_sign == 0.0 {
            let ua = up[c.axis];
            self.st.axis_mean = ua;
            self.st.mount_sign = if ua < -MOUNT_SWITCH { -1.0 } else { 1.0 };
        }
        self.st.initialised = true;
        self.st.since_init_s = 0.0;
    }

    /// One sample in, one estimate out. Never returns NaN.
    pub fn step(&mut self, s: &Sample) -> Estimate {
        self.step_with::<true>(s)
    }

    /// [`Self::step`] without the inclination (`incl_deg` is NaN): for the
    /// smoother's passes, which read the flags, `up` and the state, never
    /// the angle, and so skip its `acos` (the same filter otherwise).
    pub(crate) fn step_without_incl(&mut self, s: &Sample) -> Estimate {
        self.step_with::<false>(s)
    }

    #[inline(always)]
    fn step_with<const INCL: bool>(&mut self, s: &Sample) -> Estimate {
        let mut fl = 0u32;
        let y = V3::from(s.acc);
        // Non-finite, or finite but no device's reading (as good as
        // non-finite): `is_plausible3` is false for both.
        let usable = if !is_plausible3(&y) {
            fl |= flags::NONFINITE;
            false
        } else if y[0].abs() >= self.c.saturation
            || y[1].abs() >= self.c.saturation
            || y[2].abs() >= self.c.saturation
        {
            fl |= flags::SATURATED;
            false
        } else {
            true
        };
        // Time.
        let mut steps = 1.0;
        match self.st.t_last {
            Some(tl) if s.t.is_finite() => {
                let d = s.t - tl;
                if d.is_nan() || d <= 0.0 {
                    fl |= flags::TIME_NOT_INCREASING;
                } else if d > self.c.gap_s {
                    fl |= flags::GAP_BEFORE;
                    steps = d / self.c.dt;
                }
            }
            Some(_) => fl |= flags::TIME_NOT_INCREASING,
            None => {}
        }
        if s.t.is_finite() {
            self.st.t_last = Some(s.t);
        }
        self.st.samples += 1;
        if !usable {
            self.st.unused += 1;
        }
        if fl & flags::GAP_BEFORE != 0 {
            self.st.gaps += 1;
            // Gravity may have turned any way during the gap: start it again
            // (the offset is kept; the window spanning the gap is dropped).
            self.st.initialised = false;
            self.st.offset.discard_window();
            let _ = steps;
        }
        self.prior.1 = f64::INFINITY;
        self.joint_prior = None;
        if self.record_priors {
            self.strapdown_prior = None;
        }
        // The rate of turn, when the device has one and it is to be used.
        let w = match s.gyr.map(V3::from) {
            Some(w) if self.c.gyro_enabled => {
                if is_plausible3(&w) {
                    Some(w)
                } else {
                    fl |= flags::GYRO_UNUSED;
                    None
                }
            }
            _ => None,
        };
        if !self.st.initialised {
            if usable {
                self.init_gravity(&y);
                if w.is_some() || self.st.gyro_in_use() {
                    self.start_gyro();
                }
            } else {
                // Nothing to go on yet: report the configured start.
                return self.output::<INCL>(s, &y, fl | flags::SETTLING, false);
            }
        } else {
            if w.is_some() && !self.st.gyro_in_use() {
                self.start_gyro();
            }
            if self.st.strapdown.is_some() {
                self.step_strapdown(w, y, usable);
            } else if self.st.gyro.is_some() {
                self.step_gyro(w, y, usable);
            } else {
                if self.c.m[2] == 0.0 {
                    self.predict::<4>();
                } else {
                    self.predict::<NS>();
                }
                if self.record_priors {
                    self.prior = (
                        V3::new(self.st.x[0][0], self.st.x[1][0], self.st.x[2][0]),
                        self.st.p[0][0],
                    );
                    self.joint_prior = self.joint();
                }
                if usable {
                    if self.c.m[2] == 0.0 {
                        self.update::<4>(&y);
                    } else {
                        self.update::<NS>(&y);
                    }
                }
            }
        }
        self.st.since_init_s += self.c.dt;
        if self.st.since_init_s < self.c.settle_s {
            fl |= flags::SETTLING;
        }
        self.output::<INCL>(s, &y, fl, usable)
    }

    /// Start (or restart after a gap) the gyro path at the current gravity,
    /// keeping a bias estimate it already had.
    #[inline(never)]
    fn start_gyro(&mut self) {
        let h = V3::new(self.st.x[0][0], self.st.x[1][0], self.st.x[2][0]);
        if let Some(sc) = &self.c.strapdown {
            let keep = self
                .st
                .strapdown
                .as_ref()
                .map(|g| g.bias)
                .or(self.seed_bias);
            self.st.strapdown = Some(StrapdownState::start(
                h,
                keep,
                self.st.activity,
                sc,
                self.c.g0,
            ));
            return;
        }
        let keep = self.st.gyro.as_ref().map(GyroState::bias_with_var);
        self.st.gyro = Some(GyroState::start(h, keep, &self.c.gyro, self.c.g0));
    }

    // The gyro paths and the (re)starts out of line: the accelerometer-only
    // step stays a small function (it was 5,300 instructions with both gyro
    // paths inlined, 1,600 without), with the same operations.
    #[inline(never)]
    fn step_strapdown(&mut self, w: Option<V3>, y: V3, usable: bool) {
        let c = &self.c;
        let (Some(g), Some(sc)) = (self.st.strapdown.as_mut(), c.strapdown.as_ref()) else {
            return;
        };
        // The smoother's passes (an offset track given with its sd) remove
        // only the components the windows revealed (sd at most
        // `gyro.offset_sd_max_mps2`); the others stay at the configured
        // start: an unrevealed component is a guess, and on hand-held motion
        // (BROAD tuning half) the guess cost the smoother more than it
        // gained (0.524 -> 0.497 deg), while the causal filter did better
        // with its own full estimate (0.644 vs 0.650 deg), so it keeps it.
        let mut b = self.st.offset.b;
        if let Some(sd) = self.offset_sd {
            for k in 0..3 {
                // A NaN sd counts as not revealed.
                if sd[k].is_nan() || sd[k] > c.offset_sd_max {
                    b[k] = self.params.offset.initial_mps2[k];
                }
            }
        }
        if self.record_priors {
            // The prediction without this sample's update (the smoother's
            // backward pass fuses it).
            let mut pr = g.clone();
            pr.step(w, y, false, b, c.g0, c.dt, c.r_v, c.act_alpha, sc);
            self.prior = (pr.h_sensor(), pr.gravity_var());
            self.strapdown_prior = Some((pr.x, pr.p));
        }
        let ok = g.step(w, y, usable, b, c.g0, c.dt, c.r_v, c.act_alpha, sc);
        self.joint_prior = None;
        let h = g.h_sensor();
        // `g.rate_sensor(w)`, with the gravity just turned into the sensor
        // frame (the same rotation of the same values).
        let rate = match w {
            Some(w) => h.cross(&(w - g.bias)),
            None => V3::zeros(),
        };
        for k in 0..3 {
            self.st.x[k][0] = h[k];
            self.st.x[k][1] = rate[k];
        }
        if !ok {
            self.st.initialised = false;
        }
    }

    #[inline(never)]
    fn step_gyro(&mut self, w: Option<V3>, y: V3, usable: bool) {
        let c = &self.c;
        let Some(g) = self.st.gyro.as_mut() else {
            return;
        };
        g.predict(w, c.dt, &c.gyro);
        self.prior = (g.h, g.gravity_var());
        self.joint_prior = None;
        let mut ok = true;
        if usable {
            ok = g.update(&y, self.st.offset.b, c.g0, c.r_v, c.act_alpha, &c.gyro);
        }
        let h = g.h;
        let rate = match w {
            Some(w) => h.cross(&(w - g.bias)),
            None => V3::zeros(),
        };
        for k in 0..3 {
            self.st.x[k][0] = h[k];
            self.st.x[k][1] = rate[k];
        }
        if !ok {
            self.st.initialised = false;
        }
    }

    #[inline(always)]
    fn predict<const N: usize>(&mut self) {
        let c = &self.c;
        let mut var_a = (c.gain * self.st.activity).clamp(c.var_min, c.var_max);
        let mut q_rate = c.q_rate.max(c.q_rate_gain * self.st.rate_activity);
        if let Some((va, vr)) = self.schedule {
            // A scheduled value of 0 leaves the causal estimate in place.
            if va > 0.0 {
                var_a = va;
            }
            if vr > 0.0 {
                q_rate = vr * (1.0 - c.rho * c.rho);
            }
        }
        // x = F x: h += dt h', h' *= rho, s AR(2) and shifted.
        for x in self.st.x.iter_mut() {
            let s1 = c.c1 * x[2] + c.c2 * x[3];
            *x = [x[0] + c.dt * x[1], c.rho * x[1], s1, x[2], x[3]];
        }
        // P = F P F^T + Q, written out for this F (N = 4 when the last
        // state is not measured: it then feeds nothing and is skipped).
        let p = &self.st.p;
        let mut a: MS = [[0.0; NS]; NS];
        for j in 0..N {
            a[0][j] = p[0][j] + c.dt * p[1][j];
            a[1][j] = c.rho * p[1][j];
            a[2][j] = c.c1 * p[2][j] + c.c2 * p[3][j];
            a[3][j] = p[2][j];
            if N == NS {
                a[4][j] = p[3][j];
            }
        }
        let mut q: MS = [[0.0; NS]; NS];
        for i in 0..N {
            let ai = &a[i];
            q[i][0] = ai[0] + c.dt * ai[1];
            q[i][1] = c.rho * ai[1];
            q[i][2] = c.c1 * ai[2] + c.c2 * ai[3];
            q[i][3] = ai[2];
            if N == NS {
                q[i][4] = ai[3];
            }
        }
        q[1][1] += q_rate;
        q[2][2] += c.q_s_per_var * var_a;
        self.st.p = q;
    }

    #[inline(always)]
    fn update<const N: usize>(&mut self, y: &V3) {
        let c = &self.c;
        let [m0, m1, m2] = c.m;
        let p = &self.st.p;
        // P H^T with H = [1, 0, m0, m1, m2].
        let mut ph = [0.0; NS];
        for i in 0..N {
            let row = &p[i];
            ph[i] = row[0] + m0 * row[2] + m1 * row[3];
            if N == NS {
                ph[i] += m2 * row[4];
            }
        }
        let b = self.st.offset.b;
        let mut s = ph[0] + m0 * ph[2] + m1 * ph[3] + m2 * ph[4] + c.r_v;
        if c.norm_gain > 0.0 {
            let dn = (y - b).norm() - c.g0;
            s += c.norm_gain * dn * dn;
        }
        let inv_s = 1.0 / s;
        let mut k = [0.0; NS];
        for i in 0..N {
            k[i] = ph[i] * inv_s;
        }
        let mut z = [0.0; 3];
        for (ax, x) in self.st.x.iter().enumerate() {
            z[ax] = y[ax] - b[ax] - (x[0] + m0 * x[2] + m1 * x[3] + m2 * x[4]);
        }
        if c.centripetal != 0.0 {
            // The segment turning about a joint a lever below the sensor:
            // its centripetal acceleration points down the reference axis
            // e, `r |w x e|^2`, so the accelerometer reads that much less
            // along it than gravity alone. The rate seen is the part across
            // gravity, `w = h x h' / g0^2` (predicted); of it, the part
            // about e itself (a lying trunk rolling over) turns nothing
            // about the joint: only w's components across e count.
            let x = &self.st.x;
            let h = V3::new(x[0][0], x[1][0], x[2][0]);
            let w = h.cross(&V3::new(x[0][1], x[1][1], x[2][1]));
            let (wb, wc) = (w[(c.axis + 1) % 3], w[(c.axis + 2) % 3]);
            let ha = h[c.axis];
            // Worn upside down, the joint is the other way along e: the
            // sign follows which way e has pointed on the whole (a
            // minute's mean of up along e, switched past +-0.3).
            let st = &mut self.st;
            st.axis_mean += c.mount_alpha * (ha / c.g0 - st.axis_mean);
            if st.axis_mean < -MOUNT_SWITCH {
                st.mount_sign = -1.0;
            } else if st.axis_mean > MOUNT_SWITCH {
                st.mount_sign = 1.0;
            }
            let a = st.mount_sign * c.centripetal * (wb * wb + wc * wc);
            z[c.axis] += a.clamp(-c.centripetal_max, c.centripetal_max);
        }
        let z2 = z[0] * z[0] + z[1] * z[1] + z[2] * z[2];
        // Huber: an innovation beyond the threshold counts as that size (its
        // direction kept). The activity below sees it whole.
        let lim2 = c.reject_lim2 * s;
        if z2 > lim2 {
            crate::math::huber(&mut z, lim2, z2);
        }
        for (ax, x) in self.st.x.iter_mut().enumerate() {
            for i in 0..N {
                x[i] += k[i] * z[ax];
            }
        }
        // Back on the sphere |h| = g0, rate tangent to it (eq. 4).
        let h = V3::new(self.st.x[0][0], self.st.x[1][0], self.st.x[2][0]);
        let n = h.norm();
        if n > 1e-6 && n.is_finite() {
            let u = h * (1.0 / n);
            let hd = V3::new(self.st.x[0][1], self.st.x[1][1], self.st.x[2][1]);
            let radial = hd.dot(&u);
            let mut r2 = 0.0;
            for k in 0..3 {
                self.st.x[k][0] = c.g0 * u[k];
                self.st.x[k][1] = hd[k] - radial * u[k];
                r2 += self.st.x[k][1] * self.st.x[k][1];
            }
            self.st.rate_activity += c.act_alpha * (r2 / 3.0 - self.st.rate_activity);
        } else {
            // Free fall or a broken state: start again at the next sample.
            self.st.initialised = false;
        }
        // The covariance and the activity last: nothing above depends on
        // them, and the sphere's square root and division, which the output
        // waits for, start sooner (the same operations on the same values).
        p_update::<N>(&mut self.st.p, &k, &ph, 1e-12);
        // Activity: innovation power per axis, less what the model explains
        // without acceleration.
        self.st.activity += c.act_alpha * ((z2 / 3.0 - c.r_v).max(0.0) - self.st.activity);
    }

    /// `self.st.offset.sd()`, recomputed only when the diagonal it is
    /// taken from changed (compared bit for bit: the same bits give the
    /// same square roots).
    #[inline(always)]
    fn offset_sd_now(&mut self) -> V3 {
        let p = &self.st.offset.p;
        let key = [p[0][0].to_bits(), p[1][1].to_bits(), p[2][2].to_bits()];
        let m = &self.offset_sd_memo.0;
        // Element by element: an array compare goes through memory.
        if key[0] != m[0] || key[1] != m[1] || key[2] != m[2] {
            self.offset_sd_memo = (key, self.st.offset.sd());
        }
        self.offset_sd_memo.1
    }

    #[inline(always)]
    fn output<const INCL: bool>(
        &mut self,
        s: &Sample,
        y: &V3,
        mut fl: u32,
        usable: bool,
    ) -> Estimate {
        let c = &self.c;
        let h = V3::new(self.st.x[0][0], self.st.x[1][0], self.st.x[2][0]);
        let n = h.norm();
        let up = if n > 1e-6 && n.is_finite() {
            h * (1.0 / n)
        } else {
            let mut u = V3::zeros();
            u[c.axis] = 1.0;
            u
        };
        if usable && self.st.initialised {
            // Without a gyro the up estimate carries more of the free
            // acceleration: its own weight for vigorous windows, and its
            // leak correction.
            let model = if self.st.gyro_in_use() {
                &self.params.offset
            } else {
                &c.offset_acc_only
            };
            // The rate's square only where the window measurement uses it.
            let hd2 = if model.rate_bias_s2 > 0.0 {
                let x = &self.st.x;
                x[0][1] * x[0][1] + x[1][1] * x[1][1] + x[2][1] * x[2][1]
            } else {
                0.0
            };
            self.st.offset.add(y, &up, hd2);
            if self.st.offset.window_len() >= c.window_n {
                fl |= flags::OFFSET_UPDATED;
                let nv = c.r_v;
                if let Some(r) = self.st.offset.finish_window(model, c.window_s, nv, c.g0) {
                    if r.quasi_static {
                        fl |= flags::QUASI_STATIC;
                    }
                }
            }
        }
        // The offset and its sd as they stand after this sample (a window
        // may just have updated both).
        let b = self.st.offset.b;
        let free_acc = if usable {
            y - up * c.g0 - b
        } else {
            V3::zeros()
        };
        Estimate {
            t: if s.t.is_finite() {
                s.t
            } else {
                self.st.t_last.unwrap_or(0.0)
            },
            incl_deg: if INCL {
                incl_deg(&up, c.axis)
            } else {
                f64::NAN
            },
            up: up.into(),
            offset: b.into(),
            offset_sd: self.offset_sd_now().into(),
            free_acc: free_acc.into(),
            flags: fl,
        }
    }

    /// Gravity (g0 * up) before the last update and its variance per axis,
    /// (m/s^2)^2; infinite when the last step had no prediction (or the
    /// filter does not record its predictions: the smoother turns that on).
    pub fn gravity_prior(&self) -> (V3, f64) {
        self.prior
    }

    fn joint(&self) -> Option<Joint> {
        if self.st.gyro_in_use() {
            return None;
        }
        let x = &self.st.x;
        let p = &self.st.p;
        self.st.initialised.then_some(Joint {
            h: V3::new(x[0][0], x[1][0], x[2][0]),
            hd: V3::new(x[0][1], x[1][1], x[2][1]),
            p: [p[0][0], p[0][1], p[1][1]],
        })
    }

    /// Record the predictions of every step (for [`Self::gravity_prior`]
    /// and the smoother's fusion).
    pub(crate) fn record_priors(&mut self) {
        self.record_priors = true;
    }

    /// Gravity and rate before the last update (`None`: no prediction).
    pub(crate) fn joint_prior(&self) -> Option<Joint> {
        self.joint_prior
    }

    /// Gravity and rate after the last update (`None`: not initialised).
    pub(crate) fn joint_posterior(&self) -> Option<Joint> {
        self.joint()
    }

    /// Gravity (g0 * up) after the last update and its variance per axis.
    pub fn gravity_posterior(&self) -> (V3, f64) {
        let v = if let (true, Some(g)) = (self.st.initialised, &self.st.strapdown) {
            g.gravity_var()
        } else if let (true, Some(g)) = (self.st.initialised, &self.st.gyro) {
            g.gravity_var()
        } else if self.st.initialised {
            self.st.p[0][0]
        } else {
            f64::INFINITY
        };
        (
            V3::new(self.st.x[0][0], self.st.x[1][0], self.st.x[2][0]),
            v,
        )
    }

    /// The gyro bias estimate of the strapdown path, rad/s (`None` before
    /// a sample with a rate of turn).
    pub fn gyro_bias(&self) -> Option<V3> {
        self.st.strapdown.as_ref().map(|g| g.bias)
    }

    /// The strapdown path's prediction of the last step (state per axis of
    /// the strapdown frame and the shared covariance), recorded only with
    /// `record_priors`; `None` when the step made none (a (re)start).
    pub(crate) fn strapdown_prior(&self) -> Option<&([[f64; NS]; 3], MS)> {
        self.strapdown_prior.as_ref()
    }

    /// The strapdown path's transition matrix per step (`x_t = F x_{t-1}`,
    /// per axis) and the number of states in use (4 with one zero of the
    /// acceleration at DC, else 5); `None` without the strapdown path.
    pub(crate) fn strapdown_transition(&self) -> Option<(MS, usize)> {
        let sc = self.c.strapdown.as_ref()?;
        let mut f = [[0.0; NS]; NS];
        f[0][0] = 1.0;
        f[0][1] = self.c.dt;
        f[1][1] = sc.rho;
        f[2][2] = sc.c1;
        f[2][3] = sc.c2;
        f[3][2] = 1.0;
        f[4][3] = 1.0;
        Some((f, if sc.m[2] == 0.0 { 4 } else { NS }))
    }

    /// Start the strapdown path (when it starts) with this gyro bias, rad/s
    /// (the smoother's backward pass, from the forward pass's estimate).
    pub(crate) fn seed_gyro_bias(&mut self, b: V3) {
        if self.st.strapdown.is_none() {
            self.seed_bias = Some(b);
        }
    }

    /// Set the offset and its sd used from the next sample on (the
    /// smoother's passes with the fused offset track).
    pub(crate) fn set_offset_with_sd(&mut self, b: V3, sd: V3) {
        self.st.offset.b = b;
        self.offset_sd = Some(sd);
    }

    /// Set the offset used from the next sample on (the smoother's passes
    /// with a known offset track).
    pub fn set_offset(&mut self, b: V3) {
        self.st.offset.b = b;
    }

    /// Use this acceleration variance ((m/s^2)^2 per axis) and rate variance
    /// ((m/s^3)^2 per axis, of h') for the coming predictions instead of the
    /// causal activity estimates (the smoother's two-sided schedule).
    pub(crate) fn set_schedule(&mut self, var_a: f64, var_rate: f64) {
        self.schedule = Some((var_a, var_rate));
    }

    /// Run over a batch of samples.
    pub fn run(&mut self, samples: &[Sample]) -> Vec<Estimate> {
        samples.iter().map(|s| self.step(s)).collect()
    }
}
