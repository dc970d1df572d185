//! The gyro-aided path (ALGORITHM.md §3 "beyond the paper", §8.7): when a
//! sample carries a rate of turn, gravity is predicted by the measured
//! rotation, `h_t = R(-(w - bias) dt) h_{t-1}` (eq. 5-8 with a measured w),
//! and the gyroscope bias is a state: §8.7 measured that a bias of
//! 0.02 rad/s ruins the prediction unless it is estimated.
//!
//! A small error-state EKF, state `[δh (3), δbias (3)]` with `h = g0 * up`:
//!
//! ```text
//! δh_t    = R_t δh_{t-1} - dt [h×] δbias - dt [h×] n_w     (n_w: gyro noise)
//! δbias_t = δbias_{t-1} + w_b                               (bias random walk)
//! z_t     = y_t - b - h_t = δh + a_t + v_t                  (H = [I 0])
//! ```
//!
//! The free acceleration acts as measurement noise (eq. 10-13), with a
//! variance that follows the innovation power (as the accelerometer-only
//! path does) and grows with the sample's deviation from the gravity norm.
//! After each update h is put back on the sphere |h| = g0 and the radial
//! variance projected out of the covariance (§8.3). The bias along gravity
//! is not observable from the accelerometer: its variance stays at the
//! prior (plus the random walk), honestly.

use crate::math::{m3_rows, M3, V3};
use serde::{Deserialize, Serialize};

type M6 = [[f64; 6]; 6];

/// Coefficients of the gyro path at one sample rate.
#[derive(Debug, Clone)]
pub(crate) struct GyroCoefficients {
    /// Gyro white-noise variance per axis, (rad/s)^2.
    pub var_w: f64,
    /// Bias random walk variance per step, (rad/s)^2.
    pub q_bias: f64,
    /// Bias prior variance, (rad/s)^2.
    pub p_bias: f64,
    /// Rate variance used when a sample has no rate of turn, (rad/s)^2.
    pub var_rate: f64,
    /// Acceleration variance floor and ceiling, (m/s^2)^2.
    pub var_min: f64,
    pub var_max: f64,
    /// Gain from the activity to the acceleration variance.
    pub gain: f64,
    /// Extra measurement variance per (m/s^2)^2 of the norm deviation.
    pub norm_gain: f64,
}

/// The gyro path's state (part of [`crate::State`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GyroState {
    /// Gravity h = g0 * up, sensor frame, m/s^2.
    pub h: V3,
    /// Gyroscope bias estimate, rad/s.
    pub bias: V3,
    /// Covariance of `[δh, δbias]`.
    pub p: M6,
    /// Running acceleration variance (activity), (m/s^2)^2 per axis.
    pub activity: f64,
}

/// `exp(-dt [w×]) x`: x turned by the angle `-|w| dt` about w (Rodrigues).
#[inline]
pub(crate) fn rotate(x: &V3, w: &V3, dt: f64) -> V3 {
    let th = w.norm() * dt;
    if th.is_nan() || th <= 1e-12 {
        return x - w.cross(x) * dt;
    }
    let k = w * (1.0 / w.norm());
    let (s, c) = (-th).sin_cos();
    let kx = k.cross(x);
    let kd = k.dot(x);
    // Per component in this order (Rodrigues), as the estimates were made.
    V3::from_fn(|i, _| x[i] * c + kx[i] * s + k[i] * kd * (1.0 - c))
}

/// The rotation matrix of [`rotate`]: the axes turned, as columns.
fn rotation_matrix(w: &V3, dt: f64) -> M3 {
    M3::from_columns(&[
        rotate(&V3::x(), w, dt),
        rotate(&V3::y(), w, dt),
        rotate(&V3::z(), w, dt),
    ])
}

impl GyroState {
    /// Start at gravity `h` (length g0), with the bias `bias` (kept across a
    /// gap) or zero, and the covariance of a fresh start.
    pub(crate) fn start(
        h: V3,
        bias: Option<(V3, [f64; 3])>,
        c: &GyroCoefficients,
        g0: f64,
    ) -> Self {
        let mut p = [[0.0; 6]; 6];
        let u = h * (1.0 / g0);
        let v0 = (0.3 * g0).powi(2);
        for i in 0..3 {
            for j in 0..3 {
                let d = if i == j { 1.0 } else { 0.0 };
                p[i][j] = v0 * (d - u[i] * u[j]);
            }
        }
        let (b, vb) = bias.unwrap_or((V3::zeros(), [c.p_bias; 3]));
        for k in 0..3 {
            p[3 + k][3 + k] = vb[k].max(1e-12);
            p[k][k] = p[k][k].max(1e-9);
        }
        Self {
            h,
            bias: b,
            p,
            activity: 0.0,
        }
    }

    /// Bias and its variance per axis (to keep across a gap).
    pub(crate) fn bias_with_var(&self) -> (V3, [f64; 3]) {
        (self.bias, [self.p[3][3], self.p[4][4], self.p[5][5]])
    }

    /// Predict by the measured rate `w` (rad/s), or, without one, by no
    /// rotation and a rate variance.
    pub(crate) fn predict(&mut self, w: Option<V3>, dt: f64, c: &GyroCoefficients) {
        let h0 = self.h;
        let sk = h0.cross_matrix();
        // Noise of the rotation: gyro noise (or the unknown rate) across h.
        let var = match w {
            Some(_) => c.var_w,
            None => c.var_rate,
        };
        let (r, b_gain) = match w {
            Some(w) => {
                let wc = w - self.bias;
                self.h = rotate(&h0, &wc, dt);
                (rotation_matrix(&wc, dt), dt)
            }
            None => (M3::identity(), 0.0),
        };
        // F = [[R, -b_gain [h×]], [0, I]].
        let mut f = [[0.0; 6]; 6];
        for i in 0..3 {
            for j in 0..3 {
                f[i][j] = r[(i, j)];
                f[i][3 + j] = -b_gain * sk[(i, j)];
            }
            f[3 + i][3 + i] = 1.0;
        }
        let p = &self.p;
        let mut fp = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                let mut s = 0.0;
                for k in 0..6 {
                    s += f[i][k] * p[k][j];
                }
                fp[i][j] = s;
            }
        }
        let mut np = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in 0..=i {
                let mut s = 0.0;
                for k in 0..6 {
                    s += fp[i][k] * f[j][k];
                }
                np[i][j] = s;
                np[j][i] = s;
            }
        }
        // Q: dt^2 var [h×][h×]^T = dt^2 var (g0^2 I - h h^T); bias walk.
        let g2 = h0.dot(&h0);
        for i in 0..3 {
            for j in 0..3 {
                let d = if i == j { g2 } else { 0.0 };
                np[i][j] += dt * dt * var * (d - h0[i] * h0[j]);
            }
            np[3 + i][3 + i] += c.q_bias;
        }
        self.p = np;
    }

    /// Measurement update with the accelerometer output `y` and the offset
    /// `b`; returns false when the state broke (re-initialise).
    pub(crate) fn update(
        &mut self,
        y: &V3,
        b: V3,
        g0: f64,
        r_v: f64,
        act_alpha: f64,
        c: &GyroCoefficients,
    ) -> bool {
        let z = y - b - self.h;
        let dn = (y - b).norm() - g0;
        let var_a = (c.gain * self.activity).clamp(c.var_min, c.var_max);
        let r = r_v + var_a + c.norm_gain * dn * dn;
        // S = P_hh + r I.
        let mut s = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] = self.p[i][j];
            }
            s[i][i] += r;
        }
        let Some(si) = crate::math::inv3(&m3_rows(&s)) else {
            return false;
        };
        // K = P[:, 0..3] S^-1 (6x3).
        let mut k = [[0.0; 3]; 6];
        for i in 0..6 {
            for j in 0..3 {
                k[i][j] = (0..3).map(|m| self.p[i][m] * si[(m, j)]).sum();
            }
        }
        let mut dx = [0.0; 6];
        for i in 0..6 {
            dx[i] = k[i][0] * z[0] + k[i][1] * z[1] + k[i][2] * z[2];
        }
        // P -= K P[0..3, :].
        let mut np = self.p;
        for i in 0..6 {
            for j in 0..6 {
                np[i][j] -= (0..3).map(|m| k[i][m] * self.p[m][j]).sum::<f64>();
            }
        }
        // Innovation power less what the model explains (activity).
        let mut expl = 0.0;
        for i in 0..3 {
            expl += self.p[i][i];
        }
        let z2 = z.dot(&z);
        self.activity += act_alpha * (((z2 - expl) / 3.0 - r_v).max(0.0) - self.activity);
        let h = self.h + V3::new(dx[0], dx[1], dx[2]);
        let n = h.norm();
        if !(n > 1e-6 && n.is_finite()) {
            return false;
        }
        let u = h * (1.0 / n);
        self.h = u * g0;
        for k in 0..3 {
            self.bias[k] += dx[3 + k];
        }
        // Project the radial direction out of the gravity block (§8.3).
        let mut pr = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                let d = if i == j { 1.0 } else { 0.0 };
                pr[i][j] = if i < 3 && j < 3 { d - u[i] * u[j] } else { d };
            }
        }
        let mut t = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                t[i][j] = (0..6).map(|m| pr[i][m] * np[m][j]).sum();
            }
        }
        for i in 0..6 {
            for j in 0..=i {
                let v: f64 = (0..6).map(|m| t[i][m] * pr[j][m]).sum();
                np[i][j] = v;
                np[j][i] = v;
            }
        }
        for i in 0..6 {
            np[i][i] = np[i][i].max(if i < 3 { 1e-9 } else { 1e-14 });
        }
        self.p = np;
        self.h.iter().chain(self.bias.iter()).all(|v| v.is_finite())
            && self.p.iter().flatten().all(|v| v.is_finite())
    }

    /// Gravity variance per axis (mean of the tangential variances).
    pub(crate) fn gravity_var(&self) -> f64 {
        (self.p[0][0] + self.p[1][1] + self.p[2][2]) / 2.0
    }
}
