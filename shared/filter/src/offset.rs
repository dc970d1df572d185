//! The offset estimator (the paper's autocalibration, ALGORITHM.md §2 eq. 9
//! and §8.2-8.5): a 3-state Kalman filter on the offset b, updated once per
//! window from two facts that hold for any body-worn sensor over a window:
//!
//! * gravity has length g0, and
//! * the body does not fly away: the mean vertical acceleration over a window
//!   is the change of vertical velocity divided by the window length, small
//!   and known to within `velocity_per_acc_s * dynamic_rms / window`.
//!
//! So `mean(u·y) - g0 = mean(u)·b + e`, with u the estimated up vector,
//! a scalar measurement of b along the window's mean up direction. The
//! offset is observable only along directions that gravity takes: the
//! covariance keeps the prior on every other direction, so the reported
//! standard deviation never claims what the data cannot reveal (§8.2, §8.5).
//!
//! Windows do not overlap and each is one measurement, so correlated noise
//! within a window does not make the filter over-confident. A quasi-static
//! window also yields the offset-health figure: `| |mean(y) - b| - g0 |`
//! (GGIR's calibration error), in mg.

use crate::math::V3;
use crate::params::OffsetModel;
use serde::{Deserialize, Serialize};

/// The offset estimator's state (part of the calibration checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OffsetState {
    /// Offset estimate, m/s^2.
    pub b: V3,
    /// Its covariance, (m/s^2)^2.
    pub p: [[f64; 3]; 3],
    /// Windows used so far.
    pub windows: u64,
    /// Quasi-static windows so far.
    pub quasi_static_windows: u64,
    /// Windows whose measurement failed the innovation gate (not used).
    #[serde(default)]
    pub rejected_windows: u64,
    /// Offset health of the last quasi-static window, mg (`None` before one).
    pub last_health_mg: Option<f64>,
    /// How `b` answers a change of the calibration its windows were
    /// measured with: had every window's acceleration been off by `d`
    /// more, `b` would be `learnt_offset * d` more (a constant `d`) and
    /// `learnt_gain * e` more for `d = e * (mean u * mean y)` per axis (a
    /// gain change). The estimate is linear in the windows' measurements,
    /// so both follow from the Kalman gains exactly:
    /// `M <- (I - k u^T) M + k w^T`, with `w` the window's mean up (or its
    /// product with the window's mean acceleration). Zero: nothing learnt
    /// (the prior), the identity: everything. The calibrated filter's
    /// hand-over at a refit reads them (`CalibratedKalman`).
    #[serde(default)]
    pub learnt_offset: [[f64; 3]; 3],
    /// See [`Self::learnt_offset`].
    #[serde(default)]
    pub learnt_gain: [[f64; 3]; 3],
    /// Running sums of the current window.
    acc: WindowSums,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct WindowSums {
    n: u64,
    uy: f64,
    u: V3,
    y: V3,
    yy: f64,
    /// Sum of the squared rate of the estimated gravity, |h'|^2,
    /// (m/s^3)^2 (the leak correction of `rate_bias_s2`).
    #[serde(default)]
    hd2: f64,
}

/// What a finished window produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowResult {
    /// Whether the window was quasi-static.
    pub quasi_static: bool,
    /// Offset health, mg, for a quasi-static window.
    pub health_mg: Option<f64>,
}

impl OffsetState {
    /// A fresh estimator at the configured initial offset and prior.
    pub fn new(m: &OffsetModel) -> Self {
        let v = m.prior_sd_mps2 * m.prior_sd_mps2;
        Self {
            b: V3::from(m.initial_mps2),
            p: [[v, 0.0, 0.0], [0.0, v, 0.0], [0.0, 0.0, v]],
            windows: 0,
            quasi_static_windows: 0,
            rejected_windows: 0,
            last_health_mg: None,
            learnt_offset: [[0.0; 3]; 3],
            learnt_gain: [[0.0; 3]; 3],
            acc: WindowSums::default(),
        }
    }

    /// Standard deviation per axis, m/s^2.
    pub fn sd(&self) -> V3 {
        V3::new(
            self.p[0][0].max(0.0).sqrt(),
            self.p[1][1].max(0.0).sqrt(),
            self.p[2][2].max(0.0).sqrt(),
        )
    }

    /// Add one used sample: accelerometer output `y`, the estimated up `u`
    /// and the squared rate of the estimated gravity `hd2` = |h'|^2,
    /// (m/s^3)^2 (0 when not known).
    #[inline]
    pub fn add(&mut self, y: &V3, u: &V3, hd2: f64) {
        let a = &mut self.acc;
        a.n += 1;
        a.uy += u.dot(y);
        a.u += u;
        a.y += y;
        a.yy += y.dot(y);
        a.hd2 += hd2;
    }

    /// Samples in the current window.
    pub fn window_len(&self) -> u64 {
        self.acc.n
    }

    /// Drop the current window (after a gap: it would span the gap).
    pub fn discard_window(&mut self) {
        self.acc = WindowSums::default();
    }

    /// Close the window: one Kalman update of b. `window_s` is its length,
    /// `noise_var` the accelerometer noise variance per axis, `g0` gravity.
    pub fn finish_window(
        &mut self,
        m: &OffsetModel,
        window_s: f64,
        noise_var: f64,
        g0: f64,
    ) -> Option<WindowResult> {
        let a = std::mem::take(&mut self.acc);
        if a.n < 2 {
            return None;
        }
        let n = a.n as f64;
        let ybar = a.y / n;
        let ubar = a.u / n;
        // Dynamic part: rms of |y - mean(y)| (per axis), m/s^2.
        let dyn_var = ((a.yy / n) - ybar.dot(&ybar)).max(0.0) / 3.0;
        let dyn_rms = dyn_var.sqrt();
        let quasi_static = dyn_rms < m.quasi_static_sd_mps2;
        let health_mg =
            quasi_static.then(|| (((ybar - self.b).norm() - g0).abs() / g0 * 1000.0).min(1e6));
        if quasi_static {
            self.quasi_static_windows += 1;
            self.last_health_mg = health_mg;
        }
        self.windows += 1;
        // Random walk of b over the window (eq. 9).
        let q = (m.drift_mps2_per_sqrt_h * m.drift_mps2_per_sqrt_h) * window_s / 3600.0;
        for k in 0..3 {
            self.p[k][k] += q;
        }
        if m.estimate {
            // The up estimate's leak of the free acceleration biases
            // mean(u·y) upwards; the bias grows with how fast the estimate
            // turns: `rate_bias_s2 * mean|h'|^2 / g0` is taken off.
            let mut z = a.uy / n - g0 - ubar.dot(&self.b);
            if m.rate_bias_s2 > 0.0 {
                z -= m.rate_bias_s2 * (a.hd2 / n) / g0;
            }
            let vel = m.velocity_per_acc_s * dyn_rms * std::f64::consts::SQRT_2 / window_s;
            let bias = m.dynamic_sd_per_var * dyn_var;
            let r = m.floor_sd_mps2 * m.floor_sd_mps2 + vel * vel + bias * bias + noise_var / n;
            let ph = V3::new(
                V3::from(self.p[0]).dot(&ubar),
                V3::from(self.p[1]).dot(&ubar),
                V3::from(self.p[2]).dot(&ubar),
            );
            let s = ubar.dot(&ph) + r;
            // Innovation gate: a window whose offset measurement is
            // further than `gate_sigma` standard deviations from what the
            // estimate predicts is not gravity plus a small offset (a shaken
            // device, a saturated gyro, a vehicle): it is counted, not used.
            let gated = m.gate_sigma > 0.0 && z * z > m.gate_sigma * m.gate_sigma * s;
            if gated {
                self.rejected_windows += 1;
            }
            if !gated && s.is_finite() && s > 0.0 && z.is_finite() {
                let kf = [ph[0] / s, ph[1] / s, ph[2] / s];
                for i in 0..3 {
                    self.b[i] += kf[i] * z;
                    for j in 0..3 {
                        self.p[i][j] -= kf[i] * ph[j];
                    }
                }
                let uy = ubar.component_mul(&ybar);
                learn(&mut self.learnt_offset, &kf, &ubar, &ubar);
                learn(&mut self.learnt_gain, &kf, &ubar, &uy);
                // Keep P symmetric and positive.
                for i in 0..3 {
                    for j in 0..i {
                        let v = 0.5 * (self.p[i][j] + self.p[j][i]);
                        self.p[i][j] = v;
                        self.p[j][i] = v;
                    }
                    self.p[i][i] = self.p[i][i].max(1e-10);
                }
            }
        }
        Some(WindowResult {
            quasi_static,
            health_mg,
        })
    }

    /// Replace non-finite values (a thawed checkpoint) with the prior.
    pub fn repair(&mut self, m: &OffsetModel) {
        let ok = self.b.iter().all(|v| v.is_finite())
            && self.p.iter().flatten().all(|v| v.is_finite())
            && self
                .learnt_offset
                .iter()
                .chain(self.learnt_gain.iter())
                .flatten()
                .all(|v| v.is_finite())
            && (0..3).all(|k| self.p[k][k] > 0.0);
        if !ok {
            *self = Self::new(m);
        }
    }
}

/// One window's update of a sensitivity of `b` ([`OffsetState::learnt_offset`]):
/// `M <- (I - k u^T) M + k w^T`.
fn learn(m: &mut [[f64; 3]; 3], k: &[f64; 3], u: &V3, w: &V3) {
    let mut um = [0.0; 3];
    for (j, v) in um.iter_mut().enumerate() {
        *v = u[0] * m[0][j] + u[1] * m[1][j] + u[2] * m[2][j];
    }
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] += k[i] * (w[j] - um[j]);
        }
    }
}

#[cfg(test)]
mod gate_tests {
    use super::*;

    fn window(st: &mut OffsetState, y: [f64; 3], u: [f64; 3], n: usize) {
        for _ in 0..n {
            st.add(&V3::from(y), &V3::from(u), 0.0);
        }
    }

    /// The sensitivities say exactly how the estimate would have moved had
    /// every window's acceleration been off by a constant `d` more (the
    /// estimate is linear in the measurements): `b(y + d) - b(y) = M d`,
    /// and for a gain change `e` (`y_k (1 + e_k)`), `N e` to first order.
    /// Seen only upright, M is zero across (nothing learnt there).
    #[test]
    fn the_learnt_sensitivities_predict_a_shifted_calibration() {
        let m = OffsetModel::default();
        let g0 = crate::STANDARD_GRAVITY;
        let ups = [
            [0.0, 0.0, 1.0],
            [0.6, 0.0, 0.8],
            [0.0, -0.6, 0.8],
            [0.48, 0.36, 0.8],
        ];
        let offset = V3::new(0.2, -0.1, 0.3);
        let run = |d: V3, e: V3, n_ups: usize| {
            let mut st = OffsetState::new(&m);
            for w in 0..40 {
                let u = V3::from(ups[w % n_ups]);
                let y0 = u * g0 + offset;
                let y = y0 + d + y0.component_mul(&e);
                window(&mut st, [y[0], y[1], y[2]], [u[0], u[1], u[2]], 500);
                st.finish_window(&m, 5.0, 0.0025, g0);
            }
            st
        };
        for n_ups in [1, 4] {
            let base = run(V3::zeros(), V3::zeros(), n_ups);
            let d = V3::new(0.01, -0.02, 0.015);
            let shifted = run(d, V3::zeros(), n_ups);
            let want = shifted.b - base.b;
            let got = nalgebra::Matrix3::from_fn(|i, j| base.learnt_offset[i][j]) * d;
            assert!((want - got).norm() < 1e-9, "{n_ups}: {want:?} vs {got:?}");
            let e = V3::new(0.002, -0.001, 0.003);
            let scaled = run(V3::zeros(), e, n_ups);
            let want = scaled.b - base.b;
            let got = nalgebra::Matrix3::from_fn(|i, j| base.learnt_gain[i][j]) * e;
            assert!(
                (want - got).norm() < 2e-3 * want.norm() + 1e-6,
                "{n_ups}: {want:?} vs {got:?}"
            );
        }
        // Upright only: z learnt, x and y not.
        let up = run(V3::zeros(), V3::zeros(), 1);
        assert!(up.learnt_offset[2][2] > 0.9, "{:?}", up.learnt_offset);
        assert!(up.learnt_offset[0][0].abs() < 1e-9 && up.learnt_offset[1][1].abs() < 1e-9);
    }

    // Regression: a shaken AX6 file drove the offset to 6 m/s^2 with an sd
    // of 0.24 before the innovation gate.
    #[test]
    fn an_implausible_window_is_counted_and_not_used() {
        let m = OffsetModel::default();
        let g0 = crate::STANDARD_GRAVITY;
        let mut st = OffsetState::new(&m);
        // Still, upright, gravity reads 9 m/s^2 too much along up: not an
        // offset the prior (0.5 m/s^2) allows.
        window(&mut st, [g0 + 9.0, 0.0, 0.0], [1.0, 0.0, 0.0], 800);
        st.finish_window(&m, 8.0, 0.0025, g0);
        assert_eq!(st.rejected_windows, 1);
        assert_eq!(st.b, V3::zeros());
        assert!((st.sd()[0] - m.prior_sd_mps2).abs() < 1e-3);
        // A plausible one is used.
        window(&mut st, [g0 + 0.3, 0.0, 0.0], [1.0, 0.0, 0.0], 800);
        st.finish_window(&m, 8.0, 0.0025, g0);
        assert_eq!(st.rejected_windows, 1);
        assert!((st.b[0] - 0.3).abs() < 0.05, "{:?}", st.b);
        // With the gate off, the implausible window moves the estimate.
        let m0 = OffsetModel {
            gate_sigma: 0.0,
            ..OffsetModel::default()
        };
        let mut st = OffsetState::new(&m0);
        window(&mut st, [g0 + 9.0, 0.0, 0.0], [1.0, 0.0, 0.0], 800);
        st.finish_window(&m0, 8.0, 0.0025, g0);
        assert!(st.b[0] > 5.0);
    }
}
