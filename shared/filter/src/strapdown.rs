//! The gyro-aided filter in a strapdown frame (the default gyro path,
//! `gyro.method = "strapdown"`).
//!
//! The gyroscope carries the sensor's orientation forward from a frame `I`
//! fixed at the start (quaternion `q`, sensor to I, integrated from the
//! bias-corrected rate of turn). In I gravity is constant but for the slow
//! drift the gyro bias error causes, so the accelerometer output turned into
//! I, `f = R(q) (y - b)`, is gravity plus an acceleration that has no power
//! at DC (a hand or a body segment does not fly off: its velocity stays
//! bounded). Per axis of I the same model as the accelerometer-only filter
//! separates the two (`[h, h', s_t, s_{t-1}]`: gravity, its drift rate and
//! the acceleration process, ALGORITHM.md §1-§2 and §8.1), with one shared
//! covariance for the three axes (one small Riccati step serves all three):
//!
//! ```text
//! h_t   = h_{t-1} + dt h'_{t-1} + n_h     n_h: gyro white noise turned into gravity (angle random walk)
//! h'_t  = rho h'_{t-1} + n_d              drift of h by the remaining bias error, e_I x h
//! f_t   = h_t + m . s_t + v_t             acceleration a = m . s with zero power at DC
//! ```
//!
//! What that adds to a fixed low-pass in the strapdown frame (VQF's idea):
//!
//! * the acceleration variance follows the measured activity (quiet periods
//!   trust the accelerometer, vigorous ones the gyro) and grows with the
//!   sample's deviation from the gravity norm;
//! * an innovation larger than `gyro.reject_sigma` standard deviations (a
//!   tap, a knock, a jolt) is down-weighted to that size (Huber), so a
//!   short disturbance moves gravity by at most a bounded step;
//! * the drift rate `h'` is the observed bias error: `e_I = h x h' / g0^2`
//!   (the part across gravity), turned back into the sensor frame, is the
//!   measurement (noise `gyro.bias_obs_sd`) of a small Kalman filter on the
//!   bias (3 states, sensor frame, prior `bias_prior_sd_radps`, random walk
//!   `bias_rw_radps_per_sqrt_s`): bias estimated in motion, fast while it is
//!   uncertain, slowly once known; what it takes over leaves the drift
//!   state (letting the drift state's noise follow the bias variance helped
//!   a large unknown bias without rest, 1.85 -> 0.71 deg on the simulated
//!   gyro trial with 0.02 rad/s added, but cost BROAD's tuning half 0.646
//!   -> 0.664 deg: not taken; such a recording is the EKF's case,
//!   `gyro.method = "ekf"`);
//! * at rest (gyro and accelerometer within `rest_gyro_radps` and
//!   `rest_acc_mps2` of their running means for `rest_time_s`) the bias
//!   follows the mean rate of turn (time constant `rest_tau_s`) and its
//!   variance shrinks to that of the mean;
//! * the accelerometer offset estimate `b` (see [`crate::offset`]) is removed
//!   before the rotation.
//!
//! Gravity in the sensor frame is `R(q)^T h`, its variance `P_hh` (the same
//! per-axis variance the smoother fuses). Causal, one pass, no allocation.

use crate::math::{m3_rows, mat_vec, V3};
use serde::{Deserialize, Serialize};

/// Per-axis state length `[h, h', s_t, s_{t-1}, s_{t-2}]`.
use crate::kalman::{p_update, MS, NS};

/// The bias filter runs every this many updates (the drift it reads
/// changes over seconds; its measurement variance is scaled to match).
const BIAS_EVERY: u32 = 8;

/// Coefficients of the strapdown path at one sample rate.
#[derive(Debug, Clone)]
pub(crate) struct StrapdownCoefficients {
    /// Gravity random walk per step from the gyro noise, (m/s^2)^2.
    pub q_h: f64,
    /// Drift rate decay per step.
    pub rho: f64,
    /// Drift rate process noise per step, (m/s^3)^2.
    pub q_d: f64,
    /// Drift rate prior variance, (m/s^3)^2.
    pub p_d: f64,
    /// AR(2) of the acceleration process and its measurement row.
    pub c1: f64,
    pub c2: f64,
    pub m: [f64; 3],
    pub q_s_per_var: f64,
    pub p_s_per_var: [[f64; 3]; 3],
    pub var_min: f64,
    pub var_max: f64,
    pub gain: f64,
    pub norm_gain: f64,
    /// Huber threshold on the normalised innovation per axis.
    pub reject_sigma: f64,
    /// Bias filter: random walk per step and the drift observation's
    /// variance per step, (rad/s)^2; prior variance.
    pub bias_q: f64,
    pub bias_r: f64,
    pub bias_p0: f64,
    /// Rest detection.
    pub rest_alpha: f64,
    pub rest_w: f64,
    pub rest_a: f64,
    pub rest_n: u32,
    pub rest_bias_k: f64,
    /// Variance of the bias measured at rest, (rad/s)^2.
    pub rest_var: f64,
    /// Largest bias magnitude accepted, rad/s.
    pub bias_max: f64,
    /// The rotation between samples from the mean of their rates.
    pub midpoint: bool,
}

/// The strapdown path's state (part of [`crate::State`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StrapdownState {
    /// Orientation, sensor to the strapdown frame I: `[w, x, y, z]`.
    pub q: [f64; 4],
    /// Per axis of I: `[h, h', s_t, s_{t-1}, s_{t-2}]`.
    pub x: [[f64; NS]; 3],
    /// Shared covariance of the per-axis state.
    pub p: MS,
    /// Gyroscope bias estimate, rad/s, sensor frame.
    pub bias: V3,
    /// Running acceleration variance (activity), (m/s^2)^2 per axis.
    pub activity: f64,
    /// Running mean of the rate of turn (rest detection), rad/s.
    pub w_mean: V3,
    /// Running mean of the accelerometer (rest detection), m/s^2.
    pub y_mean: V3,
    /// Consecutive samples at rest.
    pub rest_n: u32,
    /// Covariance of the gyro bias estimate, (rad/s)^2, sensor frame.
    #[serde(default)]
    pub pb: [[f64; 3]; 3],
    /// Updates since the start (the bias filter runs every
    /// `BIAS_EVERY`-th).
    #[serde(default)]
    pub bias_n: u32,
    /// The previous sample's rate of turn, rad/s, kept only with the
    /// midpoint rule (`None` without it).
    #[serde(default)]
    pub w_prev: Option<V3>,
}

#[inline(always)]
fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// `R(q) v` (sensor to I).
#[inline(always)]
fn rot(q: [f64; 4], v: &V3) -> V3 {
    let u = V3::new(q[1], q[2], q[3]);
    let t = u.cross(v) * 2.0;
    let c = u.cross(&t);
    // `v + w t + c` in this order (nalgebra's `UnitQuaternion * v` adds
    // them in another, which rounds differently).
    (v + t * q[0]) + c
}

/// `R(q)^T v` (I to sensor).
#[inline(always)]
fn rot_t(q: [f64; 4], v: &V3) -> V3 {
    rot([q[0], -q[1], -q[2], -q[3]], v)
}

/// `R(q)^T v`: a vector of the strapdown frame in the sensor frame (the
/// smoother's RTS pass turns its smoothed gravity back with it).
#[inline]
pub(crate) fn to_sensor(q: [f64; 4], v: &V3) -> V3 {
    rot_t(q, v)
}

/// The rotation over one interval at the rate `wc`, rad/s:
/// `[cos(a), sin(a) wc / |wc|]` with `a = |wc| dt / 2`. Below `a = 0.1`
/// (|wc| dt < 0.2 rad: 57 rad/s at 285 Hz) from the Taylor series of
/// `cos a` and `sin(a) / a` in `a^2` (the first term left out is below
/// 1e-20): no square root, division or `sin_cos` call; beyond that, exact.
#[inline(always)]
fn delta_q(wc: &V3, dt: f64) -> [f64; 4] {
    let hdt = 0.5 * dt;
    let a2 = wc.dot(wc) * (hdt * hdt);
    if a2 < 0.01 {
        let co = 1.0
            - a2 * (1.0 / 2.0
                - a2 * (1.0 / 24.0
                    - a2 * (1.0 / 720.0 - a2 * (1.0 / 40_320.0 - a2 * (1.0 / 3_628_800.0)))));
        let sinc = 1.0
            - a2 * (1.0 / 6.0
                - a2 * (1.0 / 120.0
                    - a2 * (1.0 / 5_040.0 - a2 * (1.0 / 362_880.0 - a2 * (1.0 / 39_916_800.0)))));
        let k = sinc * hdt;
        [co, wc[0] * k, wc[1] * k, wc[2] * k]
    } else {
        let n = wc.norm();
        let (s, co) = (n * hdt).sin_cos();
        let k = s / n;
        [co, wc[0] * k, wc[1] * k, wc[2] * k]
    }
}

impl StrapdownState {
    /// Start with gravity `h` (sensor frame, length g0): I is the sensor
    /// frame of this sample. `bias`: a bias kept across a gap.
    pub(crate) fn start(
        h: V3,
        bias: Option<V3>,
        var_a: f64,
        c: &StrapdownCoefficients,
        g0: f64,
    ) -> Self {
        let mut p = [[0.0; NS]; NS];
        p[0][0] = (0.3 * g0).powi(2);
        p[1][1] = c.p_d;
        let va = var_a.clamp(c.var_min, c.var_max);
        for i in 0..3 {
            for j in 0..3 {
                p[2 + i][2 + j] = c.p_s_per_var[i][j] * va;
            }
        }
        let mut x = [[0.0; NS]; 3];
        for k in 0..3 {
            x[k][0] = h[k];
        }
        Self {
            q: [1.0, 0.0, 0.0, 0.0],
            x,
            p,
            bias: bias.unwrap_or_else(V3::zeros),
            activity: 0.0,
            w_mean: V3::zeros(),
            y_mean: h,
            rest_n: 0,
            bias_n: 0,
            w_prev: None,
            pb: [
                [c.bias_p0, 0.0, 0.0],
                [0.0, c.bias_p0, 0.0],
                [0.0, 0.0, c.bias_p0],
            ],
        }
    }

    /// Gravity in the sensor frame (length g0 after an update).
    #[inline]
    pub(crate) fn h_sensor(&self) -> V3 {
        rot_t(self.q, &V3::new(self.x[0][0], self.x[1][0], self.x[2][0]))
    }

    /// Gravity variance per axis, (m/s^2)^2.
    #[inline]
    pub(crate) fn gravity_var(&self) -> f64 {
        self.p[0][0]
    }

    /// Rest detection and the bias at rest.
    #[inline(always)]
    fn rest(&mut self, w: &V3, y: &V3, c: &StrapdownCoefficients) {
        let a = c.rest_alpha;
        for k in 0..3 {
            self.w_mean[k] += a * (w[k] - self.w_mean[k]);
            self.y_mean[k] += a * (y[k] - self.y_mean[k]);
        }
        let dw = w - self.w_mean;
        let dy = y - self.y_mean;
        if dw.dot(&dw) < c.rest_w * c.rest_w && dy.dot(&dy) < c.rest_a * c.rest_a {
            self.rest_n = self.rest_n.saturating_add(1);
        } else {
            self.rest_n = 0;
        }
        if self.rest_n >= c.rest_n {
            for k in 0..3 {
                self.bias[k] += c.rest_bias_k * (self.w_mean[k] - self.bias[k]);
            }
            // At rest the bias is measured directly: its variance follows
            // that of the running mean of the rate.
            let floor = c.rest_var;
            for i in 0..3 {
                for j in 0..3 {
                    self.pb[i][j] *= 1.0 - c.rest_bias_k;
                }
                self.pb[i][i] += c.rest_bias_k * floor;
            }
        }
    }

    /// One step: strapdown with the rate `w` (none: no rotation known, the
    /// drift model alone carries gravity), then the update with the
    /// accelerometer `y` less the offset `b` when `usable`. Returns false
    /// when the state broke (re-initialise).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub(crate) fn step(
        &mut self,
        w: Option<V3>,
        y: V3,
        usable: bool,
        b: V3,
        g0: f64,
        dt: f64,
        r_v: f64,
        act_alpha: f64,
        c: &StrapdownCoefficients,
    ) -> bool {
        // With one zero at DC the last acceleration state feeds nothing:
        // run on 4 states.
        if c.m[2] == 0.0 {
            self.step_n::<4>(w, y, usable, b, g0, dt, r_v, act_alpha, c)
        } else {
            self.step_n::<NS>(w, y, usable, b, g0, dt, r_v, act_alpha, c)
        }
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn step_n<const N: usize>(
        &mut self,
        w: Option<V3>,
        y: V3,
        usable: bool,
        b: V3,
        g0: f64,
        dt: f64,
        r_v: f64,
        act_alpha: f64,
        c: &StrapdownCoefficients,
    ) -> bool {
        // Strapdown.
        let mut q_extra = 0.0;
        match w {
            Some(w) => {
                if usable {
                    self.rest(&w, &y, c);
                }
                // The rotation from the previous sample: its rate and this
                // one's averaged (the midpoint rule: samples of the rate at
                // their instants), or this one's alone (the rotation of the
                // interval ending at it).
                // (The previous rate is kept only for the midpoint rule:
                // nothing to store per sample otherwise.)
                let wi = if c.midpoint {
                    let wi = self.w_prev.map_or(w, |p| (p + w) * 0.5);
                    self.w_prev = Some(w);
                    wi
                } else {
                    w
                };
                let wc = wi - self.bias;
                let q = qmul(self.q, delta_q(&wc, dt));
                let n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
                // |q| is 1 to rounding (both factors are unit quaternions):
                // one Newton step of 1/sqrt from 1 is exact to ~(n2 - 1)^2,
                // far below an ulp; the square root and division otherwise.
                let d = n2 - 1.0;
                let inv = if d.abs() < 1e-8 {
                    1.0 - 0.5 * d
                } else {
                    1.0 / n2.sqrt()
                };
                self.q = [q[0] * inv, q[1] * inv, q[2] * inv, q[3] * inv];
            }
            None => {
                self.w_prev = None;
                // No rate of turn: gravity may turn at the segment's rate.
                q_extra = (g0 * c.bias_max).powi(2) * dt;
            }
        }
        // Predict (per axis, shared covariance).
        let var_a = (c.gain * self.activity).clamp(c.var_min, c.var_max);
        for x in self.x.iter_mut() {
            let s1 = c.c1 * x[2] + c.c2 * x[3];
            *x = [x[0] + dt * x[1], c.rho * x[1], s1, x[2], x[3]];
        }
        let p = &self.p;
        let mut a: MS = [[0.0; NS]; NS];
        for j in 0..N {
            a[0][j] = p[0][j] + dt * p[1][j];
            a[1][j] = c.rho * p[1][j];
            a[2][j] = c.c1 * p[2][j] + c.c2 * p[3][j];
            a[3][j] = p[2][j];
            if N == NS {
                a[4][j] = p[3][j];
            }
        }
        let mut np: MS = [[0.0; NS]; NS];
        for i in 0..N {
            let ai = &a[i];
            np[i][0] = ai[0] + dt * ai[1];
            np[i][1] = c.rho * ai[1];
            np[i][2] = c.c1 * ai[2] + c.c2 * ai[3];
            np[i][3] = ai[2];
            if N == NS {
                np[i][4] = ai[3];
            }
        }
        np[0][0] += c.q_h + q_extra;
        for k in 0..3 {
            self.pb[k][k] += c.bias_q;
        }
        np[1][1] += c.q_d;
        np[2][2] += c.q_s_per_var * var_a;
        self.p = np;
        if !usable {
            return true;
        }
        // Update with f = R(q) (y - b).
        let yb = y - b;
        let f = rot(self.q, &yb);
        let [m0, m1, m2] = c.m;
        let p = &self.p;
        let mut ph = [0.0; NS];
        for i in 0..N {
            let row = &p[i];
            ph[i] = row[0] + m0 * row[2] + m1 * row[3];
            if N == NS {
                ph[i] += m2 * row[4];
            }
        }
        let mut s = ph[0] + m0 * ph[2] + m1 * ph[3] + m2 * ph[4] + r_v;
        if c.norm_gain > 0.0 {
            let dn = yb.norm() - g0;
            s += c.norm_gain * dn * dn;
        }
        let mut z = [0.0; 3];
        let mut z2 = 0.0;
        for ax in 0..3 {
            let x = &self.x[ax];
            z[ax] = f[ax] - (x[0] + m0 * x[2] + m1 * x[3] + m2 * x[4]);
            z2 += z[ax] * z[ax];
        }
        // Huber: an innovation beyond reject_sigma sd counts as that size.
        let lim2 = c.reject_sigma * c.reject_sigma * s * 3.0;
        let inv_s = 1.0 / s;
        let mut k_gain = [0.0; NS];
        for i in 0..N {
            k_gain[i] = ph[i] * inv_s;
        }
        // The down-weighting is the rare case (out of line: a branch, not
        // a division and a square root every sample; `z * 1.0` is `z`).
        if z2 > lim2 {
            crate::math::huber(&mut z, lim2, z2);
        }
        for (ax, x) in self.x.iter_mut().enumerate() {
            let zi = z[ax];
            for i in 0..N {
                x[i] += k_gain[i] * zi;
            }
        }
        // Activity: innovation power per axis less what the model explains
        // without acceleration.
        let expl = ph[0] + r_v;
        self.activity += act_alpha * ((z2 / 3.0 - expl).max(0.0) - self.activity);
        // Back on the sphere, drift tangent to it; the drift across gravity
        // is the bias error: move it into the bias. (The covariance update
        // comes after: nothing here depends on it, and the square root and
        // division the output waits for start sooner.)
        let h = V3::new(self.x[0][0], self.x[1][0], self.x[2][0]);
        let n = h.norm();
        if !(n > 1e-6 && n.is_finite()) {
            p_update::<N>(&mut self.p, &k_gain, &ph, 1e-14);
            return false;
        }
        let u = h * (1.0 / n);
        let hd = V3::new(self.x[0][1], self.x[1][1], self.x[2][1]);
        let radial = hd.dot(&u);
        let mut hd = hd - u * radial;
        self.bias_n = self.bias_n.wrapping_add(1);
        if c.bias_r > 0.0 && w.is_some() && self.bias_n.is_multiple_of(BIAS_EVERY) {
            // hd = e_I x h  =>  e_I = h x hd / g0^2 (across gravity): the
            // bias error seen by the drift, turned into the sensor frame, is
            // the measurement of a small Kalman filter on the bias error
            // (H projects across gravity: along it nothing is seen).
            let z = rot_t(self.q, &(u.cross(&hd) * (1.0 / g0)));
            let us = rot_t(self.q, &u);
            let mut hm = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    hm[i][j] = if i == j { 1.0 } else { 0.0 } - us[i] * us[j];
                }
            }
            let pb = self.pb;
            // P H^T (H symmetric) and S = H P H + r I.
            let mut pht = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    pht[i][j] = (0..3).map(|m| pb[i][m] * hm[m][j]).sum();
                }
            }
            let mut sm = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    sm[i][j] = (0..3).map(|m| hm[i][m] * pht[m][j]).sum();
                }
                sm[i][i] += c.bias_r / BIAS_EVERY as f64;
            }
            if let Some(si) = crate::math::inv3(&m3_rows(&sm)) {
                let mut k = [[0.0; 3]; 3];
                for i in 0..3 {
                    for j in 0..3 {
                        k[i][j] = (0..3).map(|m| pht[i][m] * si[(m, j)]).sum();
                    }
                }
                let de = mat_vec(&m3_rows(&k), &z);
                let mut np = pb;
                for i in 0..3 {
                    for j in 0..3 {
                        let khp: f64 = (0..3)
                            .map(|m| k[i][m] * (0..3).map(|l| hm[m][l] * pb[l][j]).sum::<f64>())
                            .sum();
                        np[i][j] = pb[i][j] - khp;
                    }
                }
                for i in 0..3 {
                    for j in 0..i {
                        let v = 0.5 * (np[i][j] + np[j][i]);
                        np[i][j] = v;
                        np[j][i] = v;
                    }
                    np[i][i] = np[i][i].max(1e-14);
                }
                self.pb = np;
                for k in 0..3 {
                    self.bias[k] = (self.bias[k] + de[k]).clamp(-c.bias_max, c.bias_max);
                }
                // The drift that correction explains leaves the drift state.
                hd -= rot(self.q, &de).cross(&u) * g0;
            }
        }
        for k in 0..3 {
            self.x[k][0] = g0 * u[k];
            self.x[k][1] = hd[k];
        }
        p_update::<N>(&mut self.p, &k_gain, &ph, 1e-14);
        // A non-finite value anywhere reaches gravity within a step (the
        // norm check above) or is in the orientation or bias: checking
        // those is enough, and cheaper than every covariance entry.
        let fin = |v: &[f64]| v.iter().fold(0.0, |a, x| a + x * 0.0) == 0.0;
        fin(&self.q)
            && fin(self.bias.as_slice())
            && fin(&[self.x[0][1], self.x[1][1], self.x[2][1]])
    }
}
