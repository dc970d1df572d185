//! Online gain, offset and temperature calibration of a 3-D accelerometer
//! (what GGIR's `g.calibrate` and actipy's `calibrate_gravity` do offline,
//! here as the windows arrive).
//!
//! Model, per axis `k`, with `dT = T - T_ref` (temperature centred on a
//! reference):
//!
//! ```text
//! y_k = (s_k + d_k dT) a_k + o_k + c_k dT        (sensor output)
//! a_k = (y_k - o_k - c_k dT) / (s_k + d_k dT)    (calibrated)
//! ```
//!
//! `o` offset (m/s^2), `s` gain, `c` offset temperature coefficient
//! (m/s^2 per degC), `d` gain temperature coefficient (per degC): twelve
//! parameters `theta = [o, s, c, d]`. The offset `o` is the same quantity the
//! inclination filter's offset estimator tracks (`y = a + h + b`): with
//! calibration on, that estimator sees calibrated acceleration and tracks
//! only what the calibration has not (yet) explained.
//!
//! Estimation: the samples are cut into windows (`window_s`, 10 s). A
//! window is still when the sd of every axis is below `still_sd_g` (GGIR's
//! 13 mg) and above zero (an idle device that repeats one value, sd exactly
//! 0, is not at rest: it is asleep) and every axis mean is below
//! `max_mean_g`. A still window's mean `m` and temperature are one point:
//! at rest `|a(m)| = g0`. Points are pooled in bins (orientation cell x
//! temperature degree), so a night asleep in one posture is one bin and does
//! not outweigh the rest; a bin weighs its window count up to
//! `bin_weight_cap` (default 1: one bin, one point). After every still window the parameters are refitted:
//! Gauss-Newton on `sum w_b (|a(m_b)| - g0)^2 / sigma^2 + prior`, with Huber
//! weights (`robust_k`) and `sigma^2` the per-window residual variance
//! pooled with a prior guess.
//!
//! Observability: every parameter is fitted with its prior (a MAP
//! estimate), so a parameter whose direction the data never excited gets no
//! information from them and keeps its prior value and prior sd; it is
//! reported observed only when its posterior sd is below
//! `observed_sd_ratio` times its prior sd ([`CalibrationSummary::observed`]).
//! A partly excited one (an axis seen only near +1 g: its offset and gain
//! are nearly one) moves as far as the data say and keeps a large sd, and so
//! do the parameters it is confounded with. Without temperature the
//! temperature terms are not fitted at all.
//!
//! Health (GGIR/actipy's "calibration error"): the mean over still windows
//! of `| |m| - 1 g |` before and `| |a(m)| - 1 g |` after, in mg, over
//! actipy's windows (10 s, sd below `health_sd_g` = 15 mg on every axis,
//! every axis mean below 2 g), so the figures compare with actipy's.
//!
//! Pure: no I/O. Cost per sample: a few additions (window sums) and the
//! calibration of the sample; the refit runs once per still window.

use serde::{Deserialize, Serialize};

use crate::math::V3;

/// One value per axis (x, y, z). The calibration's parameters, window sums
/// and bin means are per-axis quantities, kept as arrays (the checkpoint's
/// and the summary's form); the few vector operations on them (a norm, a
/// difference) go through nalgebra's [`V3`].
type Axes = [f64; 3];
use crate::params::ParamsError;

/// Number of calibration parameters: offset, gain, offset temperature
/// coefficient and gain temperature coefficient, per axis.
pub const NP: usize = 12;

/// Calibration settings (units in the names; `g` is `g0`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationModel {
    /// Window length, s.
    pub window_s: f64,
    /// A window is still for the estimator when every axis sd is below this, g.
    pub still_sd_g: f64,
    /// A window is still for the health figures when every axis sd is below
    /// this, g (actipy: 15 mg).
    pub health_sd_g: f64,
    /// Every axis mean of a still window is below this, g.
    pub max_mean_g: f64,
    /// Prior sd of the offset, g.
    pub offset_prior_sd_g: f64,
    /// Prior sd of the gain (around 1).
    pub gain_prior_sd: f64,
    /// Prior sd of the offset temperature coefficient, g per degC.
    pub temp_offset_prior_sd_g_per_c: f64,
    /// Prior sd of the gain temperature coefficient, per degC.
    pub temp_gain_prior_sd_per_c: f64,
    /// Estimate the gain temperature coefficients (else they stay 0).
    pub temp_gain: bool,
    /// Reference temperature, degC (default: the first still window's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temp_ref_c: Option<f64>,
    /// A parameter counts as observed when its posterior sd is below this
    /// fraction of its prior sd.
    pub observed_sd_ratio: f64,
    /// Largest weight of one bin, windows. Default 1: each bin counts
    /// once, however many windows it holds, so errors that the windows of
    /// one posture share (sway, a slow movement) do not average away and
    /// the sds stay honest (with 30, on simulated days, offsets came out
    /// within 0.1 mg but up to 8 of their sds away).
    pub bin_weight_cap: f64,
    /// Orientation cells per unit of each component of the up direction.
    pub cells_per_unit: f64,
    /// Temperature bin, degC.
    pub temp_bin_c: f64,
    /// Huber threshold of the robust weights, sds.
    pub robust_k: f64,
    /// Prior guess of the per-window residual sd, g (pooled with the data's).
    pub residual_sd_prior_g: f64,
    /// Weight of that guess, windows' worth of degrees of freedom.
    pub residual_sd_prior_dof: f64,
    /// Longest step between samples inside a window, s (a longer one drops
    /// the window).
    pub max_step_s: f64,
    /// Health windows kept for the "after" figure (a reservoir beyond).
    pub health_windows_max: usize,
    /// Refit every this many still windows once the first minutes are
    /// past (and at every new bin).
    pub refit_every: u64,
}

impl Default for CalibrationModel {
    fn default() -> Self {
        Self {
            window_s: 10.0,
            still_sd_g: 0.013,
            health_sd_g: 0.015,
            max_mean_g: 2.0,
            offset_prior_sd_g: 0.1,
            gain_prior_sd: 0.05,
            temp_offset_prior_sd_g_per_c: 0.005,
            temp_gain_prior_sd_per_c: 0.0005,
            temp_gain: true,
            temp_ref_c: None,
            observed_sd_ratio: 0.5,
            bin_weight_cap: 1.0,
            cells_per_unit: 4.0,
            temp_bin_c: 1.0,
            robust_k: 3.0,
            residual_sd_prior_g: 0.002,
            residual_sd_prior_dof: 3.0,
            max_step_s: 1.0,
            health_windows_max: 1 << 18,
            refit_every: 30,
        }
    }
}

fn check(key: &'static str, v: f64, ok: bool, why: &'static str) -> Result<(), ParamsError> {
    if v.is_finite() && ok {
        Ok(())
    } else {
        Err(ParamsError {
            key,
            value: v.to_string(),
            why,
        })
    }
}

impl CalibrationModel {
    /// Check every setting; the error names the first bad key.
    pub fn validate(&self) -> Result<(), ParamsError> {
        let pos = "must be a finite number > 0";
        for (k, v) in [
            ("calibration.window_s", self.window_s),
            ("calibration.still_sd_g", self.still_sd_g),
            ("calibration.health_sd_g", self.health_sd_g),
            ("calibration.max_mean_g", self.max_mean_g),
            ("calibration.offset_prior_sd_g", self.offset_prior_sd_g),
            ("calibration.gain_prior_sd", self.gain_prior_sd),
            (
                "calibration.temp_offset_prior_sd_g_per_c",
                self.temp_offset_prior_sd_g_per_c,
            ),
            (
                "calibration.temp_gain_prior_sd_per_c",
                self.temp_gain_prior_sd_per_c,
            ),
            ("calibration.bin_weight_cap", self.bin_weight_cap),
            ("calibration.cells_per_unit", self.cells_per_unit),
            ("calibration.temp_bin_c", self.temp_bin_c),
            ("calibration.robust_k", self.robust_k),
            ("calibration.residual_sd_prior_g", self.residual_sd_prior_g),
            ("calibration.max_step_s", self.max_step_s),
        ] {
            check(k, v, v > 0.0, pos)?;
        }
        check(
            "calibration.observed_sd_ratio",
            self.observed_sd_ratio,
            self.observed_sd_ratio > 0.0 && self.observed_sd_ratio <= 1.0,
            "must be in (0, 1]",
        )?;
        check(
            "calibration.residual_sd_prior_dof",
            self.residual_sd_prior_dof,
            self.residual_sd_prior_dof >= 0.0,
            "must be a finite number >= 0",
        )?;
        if let Some(t) = self.temp_ref_c {
            check("calibration.temp_ref_c", t, true, "must be finite")?;
        }
        Ok(())
    }
}

/// One bin of still-window means.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Bin {
    key: [i32; 4],
    n: f64,
    sum_m: Axes,
    /// Sum of the products of the means with the bin's first, xx yy zz xy xz yz.
    sum_mm: [f64; 6],
    first: Axes,
    sum_t: f64,
}

fn outer6(d: Axes) -> [f64; 6] {
    [
        d[0] * d[0],
        d[1] * d[1],
        d[2] * d[2],
        d[0] * d[1],
        d[0] * d[2],
        d[1] * d[2],
    ]
}

/// A bin as a point of the fit.
struct Point {
    m: Axes,
    dt: f64,
    w: f64,
    cov: [f64; 6],
}

/// The running sums of the current window.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct Window {
    n: u64,
    t0: f64,
    t_last: f64,
    first: Axes,
    d: Axes,
    dd: Axes,
    temp_n: u64,
    temp: f64,
    broken: bool,
}

/// The calibration's state: serialisable, so it is the checkpoint of a
/// physical sensor (except the health windows, which restart).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationState {
    /// Parameters `[o (m/s^2), s, c (m/s^2/degC), d (1/degC)]`, axis x, y, z each.
    pub theta: [f64; NP],
    /// Their sd (prior sd for a parameter not estimated).
    pub sd: [f64; NP],
    /// Whether each parameter is estimated (its direction excited).
    pub observed: [bool; NP],
    /// Reference temperature, degC (`None` before a window with one).
    pub temp_ref_c: Option<f64>,
    /// Windows closed.
    pub windows: u64,
    /// Still windows used by the estimator.
    pub still_windows: u64,
    /// Windows with an axis sd exactly 0 (idle sleep mode), not used.
    pub zero_sd_windows: u64,
    /// Windows that carried a temperature.
    pub temp_windows: u64,
    /// Smallest and largest still-window mean per axis, g (NaN before the
    /// first still window: `null` in JSON).
    #[serde(deserialize_with = "nan_for_null")]
    pub coverage_g: [[f64; 2]; 3],
    /// Smallest and largest still-window temperature, degC.
    pub temp_range_c: Option<[f64; 2]>,
    /// Per-window residual sd of the last fit, g.
    pub residual_sd_g: f64,
    /// Health windows (actipy's definition) seen.
    pub health_windows: u64,
    /// Sum over them of `| |m| - 1 g |`, mg.
    pub health_before_sum_mg: f64,
    bins: Vec<Bin>,
    win: Window,
    /// Health windows kept: mean and temperature (NaN: none).
    #[serde(skip)]
    kept: Vec<[f32; 4]>,
}

/// Reads numbers that JSON wrote as `null` (non-finite) back as NaN.
fn nan_for_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[[f64; 2]; 3], D::Error> {
    let v: [[Option<f64>; 2]; 3] = Deserialize::deserialize(d)?;
    Ok(v.map(|p| p.map(|x| x.unwrap_or(f64::NAN))))
}

/// What a closed window was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowOutcome {
    /// Used by the estimator (the parameters were refitted).
    pub used: bool,
    /// Counted for the health figures.
    pub health: bool,
}

/// The calibration in the units people read (mg, mg/degC), with health.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationSummary {
    /// Calibration error before, mg (mean `| |m| - 1 g |` over health windows).
    pub error_before_mg: Option<f64>,
    /// Calibration error after, with the current parameters, mg.
    pub error_after_mg: Option<f64>,
    /// Still windows used by the estimator.
    pub still_windows: u64,
    /// Health windows (actipy's definition).
    pub health_windows: u64,
    /// Windows closed.
    pub windows: u64,
    /// Windows with sd exactly 0 on an axis (idle), not used.
    pub zero_sd_windows: u64,
    /// Offset per axis, mg.
    pub offset_mg: Axes,
    /// Its sd, mg.
    pub offset_mg_sd: Axes,
    /// Gain per axis.
    pub gain: Axes,
    /// Its sd.
    pub gain_sd: Axes,
    /// Offset temperature coefficient per axis, mg/degC.
    pub temp_coeff_mg_per_c: Axes,
    /// Its sd.
    pub temp_coeff_mg_per_c_sd: Axes,
    /// Gain temperature coefficient per axis, per degC.
    pub gain_temp_per_c: Axes,
    /// Its sd.
    pub gain_temp_per_c_sd: Axes,
    /// Whether each parameter is estimated, `[offset, gain, temp_coeff,
    /// gain_temp]` per axis (false: the prior, not excited by the data).
    pub observed: [[bool; 3]; 4],
    /// Sphere coverage: smallest and largest still-window mean per axis, g.
    pub coverage_g: [[f64; 2]; 3],
    /// GGIR's condition: every axis seen below -0.3 g and above +0.3 g.
    pub sphere_populated: bool,
    /// Reference temperature, degC.
    pub temp_ref_c: Option<f64>,
    /// Temperature range of the still windows, degC.
    pub temp_range_c: Option<[f64; 2]>,
    /// Per-window residual sd of the fit, mg.
    pub residual_sd_mg: f64,
}

/// The online calibration of one physical sensor.
#[derive(Debug, Clone)]
pub struct Calibrator {
    m: CalibrationModel,
    g0: f64,
    prior: [f64; NP],
    prior_sd: [f64; NP],
    st: CalibrationState,
    /// The coefficients applied to the samples, at one temperature.
    cache: Applied,
    reservoir_seed: u64,
    /// Refits that changed the parameters (since this calibrator started).
    refits: u64,
    /// The parameters before the last refit.
    prev_theta: [f64; NP],
    /// Health windows since the last [`Self::take_health_log`], when the
    /// owner keeps a log of them ([`Self::log_health_windows`]).
    health_log: Option<Vec<HealthWindow>>,
}

/// The coefficients [`Calibrator::apply`] uses, kept from one sample to
/// the next: they change only with the temperature and at a refit.
#[derive(Debug, Clone)]
struct Applied {
    /// The bits of the temperature they are for (`u64::MAX`: none;
    /// [`STALE`]: none yet, or the parameters changed).
    key: u64,
    /// Offset `o + c dT`, m/s^2.
    offset: Axes,
    /// 1/gain.
    inv: Axes,
    /// The gain `s + d dT` (1 where it is implausibly small, as `inv`).
    gain: Axes,
    /// The bits of the gain that `inv` and `gain` were computed from (they
    /// are a function of it alone): a new temperature whose gain is the
    /// same bits (no gain drift, or no reference yet) reuses them instead
    /// of dividing again.
    gain_bits: [u64; 3],
    /// Moves whenever `gain` or the calibration's offset sd may have
    /// changed, so that what is derived from them ([`CalibratedKalman`]'s
    /// whole offset sd) is keyed on one integer.
    epoch: u64,
}

/// An [`Applied::key`] no temperature has (a NaN pattern, and not
/// `u64::MAX`, which stands for no temperature).
const STALE: u64 = u64::MAX - 1;

/// One health window (actipy's definition) as the "after" figure keeps it:
/// its mean and temperature, and its ordinal among the calibration's health
/// windows (1 for the first; `CalibrationState::health_windows` counts
/// them). A worker logs them beside the sensor's calibration file, so the
/// figure continues across a restart instead of starting again.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthWindow {
    /// Ordinal, from 1.
    pub ordinal: u64,
    /// Mean output per axis, m/s^2.
    pub mean_mps2: [f32; 3],
    /// Mean temperature, degC (NaN: none).
    pub temp_c: f32,
}

fn prior_of(m: &CalibrationModel, g0: f64) -> ([f64; NP], [f64; NP]) {
    let mut p = [0.0; NP];
    let mut sd = [0.0; NP];
    for k in 0..3 {
        p[3 + k] = 1.0;
        sd[k] = m.offset_prior_sd_g * g0;
        sd[3 + k] = m.gain_prior_sd;
        sd[6 + k] = m.temp_offset_prior_sd_g_per_c * g0;
        sd[9 + k] = m.temp_gain_prior_sd_per_c;
    }
    (p, sd)
}

impl Calibrator {
    /// A calibration at its prior (offset 0, gain 1, no temperature drift),
    /// `g0` the gravity the filter uses, m/s^2.
    pub fn new(m: &CalibrationModel, g0: f64) -> Result<Self, ParamsError> {
        m.validate()?;
        check("gravity_mps2", g0, g0 > 0.0, "must be a finite number > 0")?;
        let (prior, prior_sd) = prior_of(m, g0);
        let st = CalibrationState {
            theta: prior,
            sd: prior_sd,
            observed: [false; NP],
            temp_ref_c: m.temp_ref_c,
            windows: 0,
            still_windows: 0,
            zero_sd_windows: 0,
            temp_windows: 0,
            // NaN: `min`/`max` take the first value over it.
            coverage_g: [[f64::NAN; 2]; 3],
            temp_range_c: None,
            residual_sd_g: m.residual_sd_prior_g,
            health_windows: 0,
            health_before_sum_mg: 0.0,
            bins: Vec::new(),
            win: Window::default(),
            kept: Vec::new(),
        };
        Ok(Self {
            m: m.clone(),
            g0,
            prior,
            prior_sd,
            st,
            cache: Applied {
                key: STALE,
                offset: [0.0; 3],
                // The 1/gain and gain of a gain 1.
                inv: [1.0; 3],
                gain: [1.0; 3],
                gain_bits: [1.0f64.to_bits(); 3],
                epoch: 0,
            },
            reservoir_seed: 0x9e37_79b9_7f4a_7c15,
            refits: 0,
            prev_theta: prior,
            health_log: None,
        })
    }

    /// The settings.
    pub fn model(&self) -> &CalibrationModel {
        &self.m
    }

    /// The state (checkpoint).
    pub fn state(&self) -> &CalibrationState {
        &self.st
    }

    /// Resume from a checkpoint (a new day, or the sensor on another
    /// segment): the parameters and their evidence are kept, the window in
    /// progress is dropped. A broken checkpoint (non-finite values, a gain
    /// not near 1) is ignored.
    pub fn set_state(&mut self, mut st: CalibrationState) {
        st.win = Window::default();
        self.resume(st);
    }

    /// Resume exactly where a checkpoint of this calibration was taken (the
    /// same sensor, the next sample): the window in progress is kept too,
    /// so the estimates that follow are the ones an uninterrupted run makes.
    /// The health windows kept for the "after" figure restart. A broken
    /// checkpoint is ignored, as in [`Self::set_state`].
    pub fn resume(&mut self, mut st: CalibrationState) {
        let finite = st.theta.iter().chain(st.sd.iter()).all(|v| v.is_finite())
            && st
                .bins
                .iter()
                .all(|b| b.n.is_finite() && b.n > 0.0 && b.sum_m.iter().all(|v| v.is_finite()));
        let gains_ok = (3..6).all(|k| (st.theta[k] - 1.0).abs() < 0.5);
        if !(finite && gains_ok) {
            return;
        }
        st.kept.clear();
        self.st = st;
        self.cache.key = STALE;
        // The offset sd changed with the state.
        self.cache.epoch = self.cache.epoch.wrapping_add(1);
    }

    /// The offset in effect at temperature `temp`, m/s^2 (`o + c dT`).
    pub fn offset_at(&self, temp: Option<f64>) -> Axes {
        let dt = self.dt(temp);
        let th = &self.st.theta;
        [th[0] + th[6] * dt, th[1] + th[7] * dt, th[2] + th[8] * dt]
    }

    /// How many times the parameters were refitted (a counter that moves
    /// when they may have changed).
    pub fn refits(&self) -> u64 {
        self.refits
    }

    /// The offset and gain at temperature `temp` with the parameters
    /// before the last refit.
    pub fn previous_at(&self, temp: Option<f64>) -> (Axes, Axes) {
        let dt = self.dt(temp);
        let th = &self.prev_theta;
        (
            [th[0] + th[6] * dt, th[1] + th[7] * dt, th[2] + th[8] * dt],
            [th[3] + th[9] * dt, th[4] + th[10] * dt, th[5] + th[11] * dt],
        )
    }

    /// The gain in effect at temperature `temp` (`s + d dT`).
    pub fn gain_at(&self, temp: Option<f64>) -> Axes {
        let dt = self.dt(temp);
        let th = &self.st.theta;
        [th[3] + th[9] * dt, th[4] + th[10] * dt, th[5] + th[11] * dt]
    }

    /// The sd of the offset, m/s^2.
    pub fn offset_sd(&self) -> Axes {
        [self.st.sd[0], self.st.sd[1], self.st.sd[2]]
    }

    #[inline]
    fn dt(&self, temp: Option<f64>) -> f64 {
        match (temp, self.st.temp_ref_c) {
            (Some(t), Some(r)) if t.is_finite() => t - r,
            _ => 0.0,
        }
    }

    /// Calibrated acceleration of one sensor output `y` at temperature
    /// `temp`, m/s^2.
    #[inline]
    pub fn apply(&mut self, y: Axes, temp: Option<f64>) -> Axes {
        self.apply_finite(y, temp.filter(|t| t.is_finite()))
    }

    /// [`Self::apply`] of a temperature known to be finite (or none): the
    /// calibrated filter tests it once for all its uses.
    #[inline(always)]
    fn apply_finite(&mut self, y: Axes, temp: Option<f64>) -> Axes {
        let key = temp.map_or(u64::MAX, f64::to_bits);
        if key != self.cache.key {
            self.recache(key, temp);
        }
        let c = &self.cache;
        [
            (y[0] - c.offset[0]) * c.inv[0],
            (y[1] - c.offset[1]) * c.inv[1],
            (y[2] - c.offset[2]) * c.inv[2],
        ]
    }

    /// The coefficients at a new temperature (or after a refit). A
    /// temperature that moves at every sample (a simulated one, not
    /// quantised as a device's is) comes here every sample, so this is
    /// written for the compiler to pair the axes: the three gains compared
    /// in turn, and when one moved all three divided again (the same gain
    /// gives the same bits, and two divisions side by side are one
    /// instruction: `divpd` and `divsd` where there were three `divsd`).
    #[inline(always)]
    fn recache(&mut self, key: u64, temp: Option<f64>) {
        // `temp` is finite (or none): `apply_finite`'s.
        let dt = match (temp, self.st.temp_ref_c) {
            (Some(t), Some(r)) => t - r,
            _ => 0.0,
        };
        let th = &self.st.theta;
        let c = &mut self.cache;
        c.key = key;
        c.offset = [th[0] + th[6] * dt, th[1] + th[7] * dt, th[2] + th[8] * dt];
        let g = [th[3] + th[9] * dt, th[4] + th[10] * dt, th[5] + th[11] * dt];
        let bits = g.map(f64::to_bits);
        if bits[0] != c.gain_bits[0] || bits[1] != c.gain_bits[1] || bits[2] != c.gain_bits[2] {
            let q = [1.0 / g[0], 1.0 / g[1], 1.0 / g[2]];
            for k in 0..3 {
                // A gain this far from 1 is no gain (a broken fit): none.
                let ok = g[k].abs() > 0.1;
                c.inv[k] = if ok { q[k] } else { 1.0 };
                c.gain[k] = if ok { g[k] } else { 1.0 };
            }
            c.gain_bits = bits;
            c.epoch = c.epoch.wrapping_add(1);
        }
    }

    /// The offset and the gain applied to the last sample calibrated
    /// ([`Self::apply`]).
    #[inline]
    pub fn applied(&self) -> (Axes, Axes) {
        (self.cache.offset, self.cache.gain)
    }

    /// A number that moves whenever the gain of [`Self::applied`] or the
    /// offset sd ([`Self::offset_sd`]) may have changed.
    #[inline]
    pub(crate) fn epoch(&self) -> u64 {
        self.cache.epoch
    }

    /// Add one sample (time s, raw output m/s^2, temperature degC). When it
    /// closes a window, says what the window was.
    #[inline]
    pub fn observe(&mut self, t: f64, y: Axes, temp: Option<f64>) -> Option<WindowOutcome> {
        let plausible = crate::math::is_plausible3(&V3::from(y));
        self.observe_checked(t, y, temp.filter(|v| v.is_finite()), plausible)
    }

    /// [`Self::observe`] with `plausible = is_plausible3(y)` already known
    /// and the temperature known to be finite or none (the calibrated
    /// filter asks both once for the calibration and itself).
    #[inline(always)]
    fn observe_checked(
        &mut self,
        t: f64,
        y: Axes,
        temp: Option<f64>,
        plausible: bool,
    ) -> Option<WindowOutcome> {
        // NaN and infinities fail the plausibility bound too.
        if !(t.is_finite() && plausible) {
            self.st.win.broken = true;
            return None;
        }
        let mut out = None;
        let w = &mut self.st.win;
        if w.n > 0 {
            let step = t - w.t_last;
            if !(step > 0.0 && step <= self.m.max_step_s) {
                // A gap or time going back: this window is not one interval.
                *w = Window::default();
            } else if t - w.t0 >= self.m.window_s {
                let done = std::mem::take(w);
                out = Some(self.close(done));
            }
        }
        let w = &mut self.st.win;
        if w.n == 0 {
            w.t0 = t;
            w.first = y;
        }
        w.n += 1;
        w.t_last = t;
        for k in 0..3 {
            let d = y[k] - w.first[k];
            w.d[k] += d;
            w.dd[k] += d * d;
        }
        if let Some(tc) = temp {
            w.temp_n += 1;
            w.temp += tc;
        }
        out
    }

    #[inline(never)]
    fn close(&mut self, w: Window) -> WindowOutcome {
        self.st.windows += 1;
        let none = WindowOutcome {
            used: false,
            health: false,
        };
        if w.broken || w.n < 10 {
            return none;
        }
        let n = w.n as f64;
        let g0 = self.g0;
        let mut mean = [0.0; 3];
        let mut sd = [0.0; 3];
        for k in 0..3 {
            let md = w.d[k] / n;
            mean[k] = w.first[k] + md;
            let var = (w.dd[k] - n * md * md).max(0.0) / (n - 1.0);
            sd[k] = var.sqrt();
        }
        let temp = (w.temp_n * 2 >= w.n).then(|| w.temp / w.temp_n as f64);
        let mean_ok = mean.iter().all(|v| v.abs() < self.m.max_mean_g * g0);
        let health = mean_ok && sd.iter().all(|s| *s < self.m.health_sd_g * g0);
        if health {
            self.st.health_windows += 1;
            let before = ((V3::from(mean).norm() - g0).abs() / g0 * 1000.0).min(1e6);
            self.st.health_before_sum_mg += before;
            self.keep(mean, temp);
        }
        let zero = sd.contains(&0.0);
        if zero {
            self.st.zero_sd_windows += 1;
        }
        let used = mean_ok && !zero && sd.iter().all(|s| *s < self.m.still_sd_g * g0);
        if used {
            let new_bin = self.add_point(mean, temp);
            // Refit at every new bin, at every window of the first few
            // minutes, then every `refit_every` still windows: a bin that
            // gains one more window moves the fit by little.
            let k = self.st.still_windows;
            if new_bin || k <= 60 || k.is_multiple_of(self.m.refit_every.max(1)) {
                self.refit();
            }
        }
        WindowOutcome { used, health }
    }

    fn keep(&mut self, mean: Axes, temp: Option<f64>) {
        let v = [
            mean[0] as f32,
            mean[1] as f32,
            mean[2] as f32,
            temp.map_or(f32::NAN, |t| t as f32),
        ];
        if let Some(log) = &mut self.health_log {
            log.push(HealthWindow {
                ordinal: self.st.health_windows,
                mean_mps2: [v[0], v[1], v[2]],
                temp_c: v[3],
            });
        }
        self.keep_value(v);
    }

    fn keep_value(&mut self, v: [f32; 4]) {
        let cap = self.m.health_windows_max.max(1);
        if self.st.kept.len() < cap {
            self.st.kept.push(v);
        } else {
            // Reservoir sampling with a fixed-seed generator: every health
            // window has the same chance to be kept.
            self.reservoir_seed ^= self.reservoir_seed << 13;
            self.reservoir_seed ^= self.reservoir_seed >> 7;
            self.reservoir_seed ^= self.reservoir_seed << 17;
            let j = self.reservoir_seed % self.st.health_windows.max(1);
            if let Some(slot) = self.st.kept.get_mut(j as usize) {
                *slot = v;
            }
        }
    }

    fn add_point(&mut self, mean: Axes, temp: Option<f64>) -> bool {
        let g0 = self.g0;
        let st = &mut self.st;
        st.still_windows += 1;
        for k in 0..3 {
            let v = mean[k] / g0;
            st.coverage_g[k][0] = st.coverage_g[k][0].min(v);
            st.coverage_g[k][1] = st.coverage_g[k][1].max(v);
        }
        if let Some(t) = temp {
            st.temp_windows += 1;
            if st.temp_ref_c.is_none() {
                st.temp_ref_c = Some((t * 10.0).round() / 10.0);
                self.cache.key = STALE;
            }
            st.temp_range_c = Some(match st.temp_range_c {
                Some([a, b]) => [a.min(t), b.max(t)],
                None => [t, t],
            });
        }
        let nm = V3::from(mean).norm().max(1e-9);
        let c = self.m.cells_per_unit;
        let key = [
            (mean[0] / nm * c).round() as i32,
            (mean[1] / nm * c).round() as i32,
            (mean[2] / nm * c).round() as i32,
            match temp {
                Some(t) => (t / self.m.temp_bin_c).round().clamp(-1e6, 1e6) as i32,
                None => i32::MIN,
            },
        ];
        let tv = temp.unwrap_or(0.0);
        match st.bins.iter_mut().find(|b| b.key == key) {
            Some(b) => {
                b.n += 1.0;
                let d: Axes = (V3::from(mean) - V3::from(b.first)).into();
                for k in 0..3 {
                    b.sum_m[k] += d[k];
                }
                let o = outer6(d);
                for k in 0..6 {
                    b.sum_mm[k] += o[k];
                }
                b.sum_t += tv;
                false
            }
            None => {
                st.bins.push(Bin {
                    key,
                    n: 1.0,
                    sum_m: [0.0; 3],
                    sum_mm: [0.0; 6],
                    first: mean,
                    sum_t: tv,
                });
                true
            }
        }
    }

    /// Residual `|a(m)| - g0` and its gradient over the 12 parameters.
    fn residual(&self, th: &[f64; NP], m: Axes, dt: f64) -> (f64, [f64; NP]) {
        self.residual_spread(th, m, dt, None)
    }

    /// The same for the mean `m` of a bin whose means scatter with
    /// covariance `cov` (xx yy zz xy xz yz): the mean of `|a|` over the bin
    /// is `|a(m)|` plus half the scatter across `a` over `|a|` (second
    /// order), so a bin of nearby orientations is not biased inwards.
    fn residual_spread(
        &self,
        th: &[f64; NP],
        m: Axes,
        dt: f64,
        cov: Option<&[f64; 6]>,
    ) -> (f64, [f64; NP]) {
        let mut a = [0.0; 3];
        let mut inv = [0.0; 3];
        for k in 0..3 {
            let g = th[3 + k] + th[9 + k] * dt;
            inv[k] = 1.0 / g;
            a[k] = (m[k] - th[k] - th[6 + k] * dt) * inv[k];
        }
        let na = V3::from(a).norm().max(1e-9);
        let mut j = [0.0; NP];
        for k in 0..3 {
            let u = a[k] / na;
            j[k] = -u * inv[k];
            j[3 + k] = -u * a[k] * inv[k];
            j[6 + k] = j[k] * dt;
            j[9 + k] = j[3 + k] * dt;
        }
        let mut spread = 0.0;
        if let Some(c) = cov {
            // Covariance of a: D^-1 C D^-1; its part across u.
            let u = [a[0] / na, a[1] / na, a[2] / na];
            let ca = |i: usize, j: usize| -> f64 {
                let v = match (i.min(j), i.max(j)) {
                    (0, 0) => c[0],
                    (1, 1) => c[1],
                    (2, 2) => c[2],
                    (0, 1) => c[3],
                    (0, 2) => c[4],
                    _ => c[5],
                };
                v * inv[i] * inv[j]
            };
            let tr = ca(0, 0) + ca(1, 1) + ca(2, 2);
            let mut uau = 0.0;
            for i in 0..3 {
                for jj in 0..3 {
                    uau += u[i] * ca(i, jj) * u[jj];
                }
            }
            spread = ((tr - uau) / (2.0 * na)).max(0.0);
        }
        (na + spread - self.g0, j)
    }

    fn bin_points(&self) -> Vec<Point> {
        let has_t = self.st.temp_ref_c.is_some();
        self.st
            .bins
            .iter()
            .map(|b| {
                let d = [b.sum_m[0] / b.n, b.sum_m[1] / b.n, b.sum_m[2] / b.n];
                let m = (V3::from(b.first) + V3::from(d)).into();
                let o = outer6(d);
                let mut cov = [0.0; 6];
                for k in 0..6 {
                    cov[k] = (b.sum_mm[k] / b.n - o[k]).max(if k < 3 { 0.0 } else { f64::MIN });
                }
                let dt = if has_t && b.key[3] != i32::MIN {
                    self.dt(Some(b.sum_t / b.n))
                } else {
                    0.0
                };
                Point {
                    m,
                    dt,
                    w: b.n.min(self.m.bin_weight_cap),
                    cov,
                }
            })
            .collect()
    }

    /// Normal equations over all parameters, without the prior: the lower
    /// triangle of `J^T W J / sigma^2`, `J^T W r / sigma^2` and the weighted
    /// residual sum of squares.
    fn normal_full(
        &self,
        pts: &[Point],
        th: &[f64; NP],
        sigma2: f64,
        robust: bool,
    ) -> ([f64; NP * NP], [f64; NP], f64) {
        let mut h = [0.0; NP * NP];
        let mut g = [0.0; NP];
        let mut rss = 0.0;
        let sigma = sigma2.sqrt();
        for pt in pts {
            let w0 = pt.w;
            let (r, j) = self.residual_spread(th, pt.m, pt.dt, Some(&pt.cov));
            let mut w = w0;
            if robust {
                let z = (r * w0.sqrt() / sigma).abs();
                if z > self.m.robust_k {
                    w *= self.m.robust_k / z;
                }
            }
            rss += w0 * r * r;
            let w = w / sigma2;
            // Row by row of the lower triangle, written out so that every
            // row has a length the compiler knows (it pairs the products
            // and runs no loop); every element gets the same one product
            // per point, in the same order of points, as in a loop.
            macro_rules! lower_rows {
                ($($a:literal)*) => {$(
                    let ja = j[$a] * w;
                    if ja != 0.0 {
                        g[$a] += ja * r;
                        for b in 0..=$a {
                            h[$a * NP + b] += ja * j[b];
                        }
                    }
                )*};
            }
            const _: () = assert!(NP == 12, "one row each below");
            lower_rows!(0 1 2 3 4 5 6 7 8 9 10 11);
        }
        (h, g, rss)
    }

    /// The normal equations of `active` with the prior added.
    fn restrict(
        &self,
        full: &([f64; NP * NP], [f64; NP], f64),
        th: &[f64; NP],
        active: &[usize],
        sigma2: f64,
    ) -> (Vec<f64>, Vec<f64>) {
        let p = active.len();
        let mut h = vec![0.0; p * p];
        let mut g = vec![0.0; p];
        for (a, &ia) in active.iter().enumerate() {
            g[a] = full.1[ia] / sigma2;
            for (b, &ib) in active.iter().enumerate() {
                let (i, j) = if ia >= ib { (ia, ib) } else { (ib, ia) };
                h[a * p + b] = full.0[i * NP + j] / sigma2;
            }
            let ps = self.prior_sd[ia];
            h[a * p + a] += 1.0 / (ps * ps);
            g[a] += (th[ia] - self.prior[ia]) / (ps * ps);
        }
        (h, g)
    }

    fn sigma2(&self, rss: f64, n_pts: usize, p: usize) -> f64 {
        let s0 = self.m.residual_sd_prior_g * self.g0;
        let dof0 = self.m.residual_sd_prior_dof;
        let dof = n_pts.saturating_sub(p) as f64;
        let v = (rss + dof0 * s0 * s0) / (dof + dof0).max(1e-9);
        v.max(1e-12)
    }

    /// Refit all parameters from the bins (Gauss-Newton, robust weights,
    /// observability-aware admission).
    fn refit(&mut self) {
        let pts = self.bin_points();
        if pts.is_empty() {
            return;
        }
        let temp_ok = self.st.temp_ref_c.is_some() && self.st.temp_windows > 0;
        let mut candidates: Vec<usize> = (0..6).collect();
        if temp_ok {
            candidates.extend(6..9);
            if self.m.temp_gain {
                candidates.extend(9..12);
            }
        }
        let mut th = self.st.theta;
        // Every parameter the data could inform is fitted with its prior
        // (MAP): one whose direction the data never excited gets no
        // information and stays at its prior with its prior sd; one that is
        // only partly excited moves as far as the data say and keeps a large
        // sd. Fixing such a parameter at its prior instead would push its
        // error into the others and make their sds lie.
        let active = candidates;
        for i in 0..NP {
            if !active.contains(&i) {
                th[i] = self.prior[i];
            }
        }
        let mut sigma2 = {
            let s = self.st.residual_sd_g * self.g0;
            (s * s).max(1e-12)
        };
        for _ in 0..6 {
            let full = self.normal_full(&pts, &th, sigma2, true);
            let (h, g) = self.restrict(&full, &th, &active, 1.0);
            sigma2 = self.sigma2(full.2, pts.len(), active.len());
            let Some(step) = solve(&h, &g, active.len()) else {
                break;
            };
            let mut big = 0.0f64;
            for (a, &i) in active.iter().enumerate() {
                let s = step[a].clamp(-self.prior_sd[i], self.prior_sd[i]);
                th[i] -= s;
                big = big.max((s / self.prior_sd[i]).abs());
            }
            if big < 1e-5 {
                break;
            }
        }
        let mut sd = self.prior_sd;
        let mut observed = [false; NP];
        let unit = self.normal_full(&pts, &th, 1.0, false);
        sigma2 = self.sigma2(unit.2, pts.len(), active.len());
        let (h, _) = self.restrict(&unit, &th, &active, sigma2);
        if let Some(var) = diag_inverse(&h, active.len()) {
            for (a, &i) in active.iter().enumerate() {
                sd[i] = var[a].max(0.0).sqrt();
                // Observed: the data, not the prior, set its sd.
                observed[i] = sd[i] < self.m.observed_sd_ratio * self.prior_sd[i];
            }
        }
        if th.iter().all(|v| v.is_finite()) && (3..6).all(|k| (th[k] - 1.0).abs() < 0.5) {
            self.st.sd = sd;
            self.st.observed = observed;
            self.st.residual_sd_g = sigma2.sqrt() / self.g0;
            self.cache.key = STALE;
            // The offset sd changed.
            self.cache.epoch = self.cache.epoch.wrapping_add(1);
            self.prev_theta = self.st.theta;
            self.st.theta = th;
            self.refits += 1;
        }
    }

    /// Keep a log of the health windows from now on, for
    /// [`Self::take_health_log`] (a worker writes it beside the sensor's
    /// calibration file).
    pub fn log_health_windows(&mut self) {
        self.health_log.get_or_insert_with(Vec::new);
    }

    /// The health windows closed since the last call (empty without
    /// [`Self::log_health_windows`]).
    pub fn take_health_log(&mut self) -> Vec<HealthWindow> {
        self.health_log
            .as_mut()
            .map(std::mem::take)
            .unwrap_or_default()
    }

    /// Restore one health window of the "after" figure after a
    /// [`Self::resume`] or [`Self::set_state`] (which start it empty), in
    /// order: those of the state's past, ordinals 1 to its
    /// `health_windows`, are taken; later ones (logged after the
    /// checkpoint, to be seen again) and damaged ones are not. Whether it
    /// was taken.
    pub fn restore_health_window(&mut self, w: &HealthWindow) -> bool {
        let usable = w.ordinal >= 1
            && w.ordinal <= self.st.health_windows
            && w.mean_mps2.iter().all(|v| v.is_finite());
        if usable {
            self.keep_value([w.mean_mps2[0], w.mean_mps2[1], w.mean_mps2[2], w.temp_c]);
        }
        usable
    }

    /// Calibration error after, mg, over the kept health windows with the
    /// current parameters (`None` before one).
    pub fn error_after_mg(&self) -> Option<f64> {
        if self.st.kept.is_empty() {
            return None;
        }
        let th = &self.st.theta;
        let mut s = 0.0;
        for v in &self.st.kept {
            let m = [f64::from(v[0]), f64::from(v[1]), f64::from(v[2])];
            let temp = (!v[3].is_nan()).then(|| f64::from(v[3]));
            let (r, _) = self.residual(th, m, self.dt(temp));
            s += (r.abs() / self.g0 * 1000.0).min(1e6);
        }
        Some(s / self.st.kept.len() as f64)
    }

    /// Calibration error before, mg (`None` before a health window).
    pub fn error_before_mg(&self) -> Option<f64> {
        (self.st.health_windows > 0)
            .then(|| self.st.health_before_sum_mg / self.st.health_windows as f64)
    }

    /// Parameters, sds, health and coverage in mg and g.
    pub fn summary(&self) -> CalibrationSummary {
        let g0 = self.g0;
        let th = &self.st.theta;
        let sd = &self.st.sd;
        let pick = |base: usize, f: f64| [th[base] * f, th[base + 1] * f, th[base + 2] * f];
        let pick_sd = |base: usize, f: f64| [sd[base] * f, sd[base + 1] * f, sd[base + 2] * f];
        let mg = 1000.0 / g0;
        let ob = &self.st.observed;
        let obs = |b: usize| [ob[b], ob[b + 1], ob[b + 2]];
        let cov = self.st.coverage_g.map(|[a, b]| {
            if a.is_finite() && b.is_finite() {
                [a, b]
            } else {
                [0.0, 0.0]
            }
        });
        CalibrationSummary {
            error_before_mg: self.error_before_mg(),
            error_after_mg: self.error_after_mg(),
            still_windows: self.st.still_windows,
            health_windows: self.st.health_windows,
            windows: self.st.windows,
            zero_sd_windows: self.st.zero_sd_windows,
            offset_mg: pick(0, mg),
            offset_mg_sd: pick_sd(0, mg),
            gain: pick(3, 1.0),
            gain_sd: pick_sd(3, 1.0),
            temp_coeff_mg_per_c: pick(6, mg),
            temp_coeff_mg_per_c_sd: pick_sd(6, mg),
            gain_temp_per_c: pick(9, 1.0),
            gain_temp_per_c_sd: pick_sd(9, 1.0),
            observed: [obs(0), obs(3), obs(6), obs(9)],
            coverage_g: cov,
            sphere_populated: cov.iter().all(|[a, b]| *a < -0.3 && *b > 0.3),
            temp_ref_c: self.st.temp_ref_c,
            temp_range_c: self.st.temp_range_c,
            residual_sd_mg: self.st.residual_sd_g * 1000.0,
        }
    }
}

/// The inclination filter fed calibrated acceleration: the calibration
/// learns from the raw output, the filter runs on `a = (y - o - c dT) /
/// (s + d dT)`, and its own offset estimator tracks only what the
/// calibration has not explained (a residual, small once the calibration
/// is observed). The estimate's offset is the whole offset in the sensor's
/// units, `o + c dT + (s + d dT) b_residual`, with the sd of both.
#[derive(Debug, Clone)]
pub struct CalibratedKalman {
    /// The calibration.
    pub cal: Calibrator,
    /// The inclination filter.
    pub kalman: crate::Kalman,
    saturation: f64,
    /// The saturation is at or beyond [`crate::math::MAX_ABS`]: a plausible
    /// sample is never saturated.
    saturation_beyond_plausible: bool,
    refits: u64,
    /// The filter's residual sd, and the whole sd from it at the
    /// calibration's epoch ([`Calibrator::epoch`]).
    sd_cache: (Axes, Axes, u64),
}

impl CalibratedKalman {
    /// The filter of `params` at `fs` Hz with the calibration of `model`.
    pub fn new(
        params: &crate::Params,
        fs: f64,
        model: &CalibrationModel,
    ) -> Result<Self, ParamsError> {
        Ok(Self {
            cal: Calibrator::new(model, params.gravity_mps2)?,
            kalman: crate::Kalman::new(params, fs)?,
            saturation: params.saturation_mps2.unwrap_or(f64::INFINITY),
            saturation_beyond_plausible: params
                .saturation_mps2
                .is_none_or(|v| v >= crate::math::MAX_ABS),
            refits: 0,
            // NaN: no sd compares equal to it, so the first sample computes.
            sd_cache: ([f64::NAN; 3], [0.0; 3], u64::MAX),
        })
    }

    /// Resume from a checkpoint taken after some sample (the filter's and
    /// the calibration's state then): the estimates that follow are the
    /// ones an uninterrupted run makes.
    pub fn resume(&mut self, kalman: crate::State, cal: CalibrationState) {
        self.kalman.set_state(kalman);
        self.cal.resume(cal);
    }

    /// One sample (with its temperature, degC, when the device gives one)
    /// in, one estimate out.
    #[inline]
    pub fn step(&mut self, s: &crate::Sample, temp: Option<f64>) -> crate::Estimate {
        // A non-finite temperature is none to every use of it below.
        let temp = temp.filter(|t| t.is_finite());
        let y = s.acc;
        let plausible = crate::math::is_plausible3(&V3::from(y));
        self.cal.observe_checked(s.t, y, temp, plausible);
        if self.cal.refits() != self.refits {
            self.hand_over(temp);
        }
        // A saturated or broken sample goes in as it came: the filter flags
        // it. A plausible one is finite and below MAX_ABS, so below a
        // saturation at or beyond it too: no test to make.
        let raw = !(plausible && self.saturation_beyond_plausible)
            && (!crate::math::is_finite3(&V3::from(y))
                || y[0].abs() >= self.saturation
                || y[1].abs() >= self.saturation
                || y[2].abs() >= self.saturation);
        let acc = if raw {
            y
        } else {
            self.cal.apply_finite(y, temp)
        };
        let mut e = self.kalman.step(&crate::Sample { acc, ..*s });
        let (o, gain) = self.cal.applied();
        // Keyed on everything it depends on: the filter's sd and the
        // calibration's epoch (it moves with the gain in effect, which
        // moves with temperature, and with the calibration's sd, which
        // moves at a refit).
        let epoch = self.cal.epoch();
        if epoch != self.sd_cache.2 || e.offset_sd != self.sd_cache.0 {
            let osd = self.cal.offset_sd();
            let mut c = [0.0; 3];
            for k in 0..3 {
                let r = e.offset_sd[k] * gain[k];
                c[k] = (osd[k] * osd[k] + r * r).sqrt();
            }
            self.sd_cache = (e.offset_sd, c, epoch);
        }
        for k in 0..3 {
            e.offset[k] = o[k] + e.offset[k] * gain[k];
        }
        e.offset_sd = self.sd_cache.1;
        e
    }

    /// After a refit: the filter's residual offset is what its windows
    /// showed with the old calibration, and it becomes what they would have
    /// shown with the new one: each window's acceleration would have been
    /// off by `((s0 - s1) a + (o0 - o1)) / s1` more, and the residual is
    /// linear in its windows, so it moves by `M (o0 - o1) / s1 + N (s0 -
    /// s1) / s1` (the sensitivities the offset estimator keeps:
    /// `OffsetState::learnt_offset`, M the identity once it has seen every
    /// direction, zero before it has seen any). Why not `(s0 b - (o1 -
    /// o0)) / s1` (the whole offset kept, i.e. M the identity): that takes
    /// the calibration's offset change out of the residual whether or not
    /// the residual had learnt it; where it had not (an axis the residual
    /// never measured, or a calibration that had held the offset all
    /// along), the residual was left with the change's negative to
    /// unlearn, 0.1-0.4 m/s^2 for minutes. Once in many windows: out of
    /// the per-sample path.
    #[cold]
    #[inline(never)]
    fn hand_over(&mut self, temp: Option<f64>) {
        self.refits = self.cal.refits();
        let (o1, g1) = (self.cal.offset_at(temp), self.cal.gain_at(temp));
        let (o0, g0) = self.cal.previous_at(temp);
        let off = &self.kalman.state().offset;
        let (m, n) = (&off.learnt_offset, &off.learnt_gain);
        let b = off.b;
        let d_off = [0, 1, 2].map(|k| (o0[k] - o1[k]) / g1[k]);
        let d_gain = [0, 1, 2].map(|k| (g0[k] - g1[k]) / g1[k]);
        let mut nb = [0.0; 3];
        for i in 0..3 {
            nb[i] = g0[i] * b[i] / g1[i];
            for j in 0..3 {
                nb[i] += m[i][j] * d_off[j] + n[i][j] * d_gain[j];
            }
        }
        if nb.iter().all(|v| v.is_finite()) {
            self.kalman.set_offset(V3::from(nb));
        }
    }
}

/// Cholesky factor of the `p x p` symmetric positive definite `h`.
fn cholesky(h: &[f64], p: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; p * p];
    for i in 0..p {
        for j in 0..=i {
            let mut s = h[i * p + j];
            for k in 0..j {
                s -= l[i * p + k] * l[j * p + k];
            }
            if i == j {
                if !(s > 0.0 && s.is_finite()) {
                    return None;
                }
                l[i * p + i] = s.sqrt();
            } else {
                l[i * p + j] = s / l[j * p + j];
            }
        }
    }
    Some(l)
}

fn chol_solve(l: &[f64], b: &[f64], p: usize) -> Vec<f64> {
    let mut y = b.to_vec();
    for i in 0..p {
        let mut s = y[i];
        for k in 0..i {
            s -= l[i * p + k] * y[k];
        }
        y[i] = s / l[i * p + i];
    }
    for i in (0..p).rev() {
        let mut s = y[i];
        for k in i + 1..p {
            s -= l[k * p + i] * y[k];
        }
        y[i] = s / l[i * p + i];
    }
    y
}

fn solve(h: &[f64], g: &[f64], p: usize) -> Option<Vec<f64>> {
    let l = cholesky(h, p)?;
    Some(chol_solve(&l, g, p))
}

/// The diagonal of `h^-1`: element `i` of `chol_solve(l, e_i)` for each
/// unit vector `e_i`, without the operations that cannot change it.
/// Forward, the rows above `i` solve zeros into exactly +0 (a finite `l`
/// times +0 is a zero, and +0 less a zero is +0), and those +0s only
/// subtract zeros from the sums below, which start at +0 or 1 and stay
/// there: the pass starts at row `i`. Backward, element `i` needs only the
/// rows after it. The same values, bit for bit, in about a third of the
/// operations (a Cholesky factor that exists is finite: [`cholesky`]
/// refuses a non-finite or non-positive pivot).
fn diag_inverse(h: &[f64], p: usize) -> Option<Vec<f64>> {
    let l = cholesky(h, p)?;
    let mut d = vec![0.0; p];
    let mut y = vec![0.0; p];
    for i in 0..p {
        for r in i..p {
            let mut s = if r == i { 1.0 } else { 0.0 };
            for k in i..r {
                s -= l[r * p + k] * y[k];
            }
            y[r] = s / l[r * p + r];
        }
        for r in (i..p).rev() {
            let mut s = y[r];
            for k in r + 1..p {
                s -= l[k * p + r] * y[k];
            }
            y[r] = s / l[r * p + r];
        }
        d[i] = y[i];
    }
    Some(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The workspace's one generator (incline-sim's, a dev-dependency).
    use incline_sim::rng::Rng;

    const G0: f64 = 9.81;

    /// Still postures in random orientations, 60 s each, at `temps`:
    /// the sensor with offset `o`, gain `s`, temperature terms `c`, `d`.
    fn feed(
        cal: &mut Calibrator,
        rng: &mut Rng,
        truth: &[f64; NP],
        postures: usize,
        temp: &dyn Fn(usize) -> Option<f64>,
        orient: &dyn Fn(&mut Rng) -> Axes,
    ) {
        let fs = 50.0;
        let mut t = 0.0;
        for p in 0..postures {
            let up = orient(rng);
            let tc = temp(p);
            let dt = match (tc, truth_ref()) {
                (Some(a), r) => a - r,
                _ => 0.0,
            };
            for _ in 0..(60.0 * fs) as usize {
                let mut y = [0.0; 3];
                for k in 0..3 {
                    let g = truth[3 + k] + truth[9 + k] * dt;
                    y[k] = g * G0 * up[k] + truth[k] + truth[6 + k] * dt + 0.02 * rng.normal();
                }
                cal.observe(t, y, tc);
                t += 1.0 / fs;
            }
            // Movement between postures: not still.
            for i in 0..(5.0 * fs) as usize {
                let y = [G0 + 3.0 * (i as f64).sin(), 2.0, 0.0];
                cal.observe(t, y, tc);
                t += 1.0 / fs;
            }
        }
    }

    fn truth_ref() -> f64 {
        25.0
    }

    fn sphere(rng: &mut Rng) -> Axes {
        let v = [rng.normal(), rng.normal(), rng.normal()];
        let n = V3::from(v).norm();
        [v[0] / n, v[1] / n, v[2] / n]
    }

    fn truth() -> [f64; NP] {
        [
            0.3, -0.45, 0.2, 1.015, 0.985, 1.01, 0.004, -0.006, 0.003, 1e-4, -2e-4, 1.5e-4,
        ]
    }

    #[test]
    fn recovers_every_parameter_within_its_sd_on_the_sphere_with_temperature() {
        let m = CalibrationModel {
            temp_ref_c: Some(truth_ref()),
            ..CalibrationModel::default()
        };
        let mut cal = Calibrator::new(&m, G0).expect("calibrator");
        let mut rng = Rng::new(7);
        let tr = truth();
        feed(
            &mut cal,
            &mut rng,
            &tr,
            400,
            &|p| Some(20.0 + 10.0 * ((p as f64) * 0.05).sin()),
            &sphere,
        );
        let st = cal.state();
        for i in 0..NP {
            assert!(st.observed[i], "parameter {i} not observed");
            let z = (st.theta[i] - tr[i]) / st.sd[i];
            assert!(
                z.abs() < 3.5,
                "parameter {i}: {} vs {} sd {}",
                st.theta[i],
                tr[i],
                st.sd[i]
            );
        }
        let s = cal.summary();
        let after = s.error_after_mg.expect("after");
        let before = s.error_before_mg.expect("before");
        assert!(before > 10.0, "{before}");
        assert!(after < 2.0, "{after}");
        assert!(s.sphere_populated);
    }

    #[test]
    fn without_temperature_the_temperature_terms_keep_their_prior() {
        let mut cal = Calibrator::new(&CalibrationModel::default(), G0).expect("calibrator");
        let mut rng = Rng::new(3);
        let mut tr = truth();
        for k in 6..12 {
            tr[k] = 0.0;
        }
        feed(&mut cal, &mut rng, &tr, 200, &|_| None, &sphere);
        let st = cal.state();
        for i in 0..6 {
            assert!(st.observed[i], "{i}");
            assert!(((st.theta[i] - tr[i]) / st.sd[i]).abs() < 3.5, "{i}");
        }
        for i in 6..12 {
            assert!(!st.observed[i]);
            assert_eq!(st.theta[i], 0.0);
            assert_eq!(st.sd[i], cal.prior_sd[i]);
        }
    }

    #[test]
    fn a_sensor_that_never_turns_over_does_not_claim_the_gain_it_cannot_see() {
        // A thigh-like sensor: x always near +1 g (within 40 degrees).
        let mut cal = Calibrator::new(&CalibrationModel::default(), G0).expect("calibrator");
        let mut rng = Rng::new(11);
        let mut tr = truth();
        for k in 6..12 {
            tr[k] = 0.0;
        }
        let cone = |r: &mut Rng| {
            let a = 0.7 * r.uniform();
            let b = 2.0 * std::f64::consts::PI * r.uniform();
            [a.cos(), a.sin() * b.cos(), a.sin() * b.sin()]
        };
        feed(&mut cal, &mut rng, &tr, 200, &|_| None, &cone);
        let s = cal.summary();
        assert!(!s.sphere_populated);
        // x's offset and gain are nearly confounded (x only near +1 g):
        // what is estimated is within its sd, the rest keeps its prior.
        let st = cal.state();
        for i in 0..NP {
            // Observed or not, what is reported is within its sd.
            assert!(
                ((st.theta[i] - tr[i]) / st.sd[i]).abs() < 3.5,
                "{i}: {} vs {} sd {}",
                st.theta[i],
                tr[i],
                st.sd[i]
            );
            if !st.observed[i] {
                assert!(st.sd[i] >= 0.5 * cal.prior_sd[i]);
            }
        }
        // The gain of x, seen only near +1 g, is not claimed.
        assert!(!st.observed[3], "{:?}", st.sd);
        // The calibrated norm is right where the sensor goes.
        assert!(s.error_after_mg.expect("after") < 3.0, "{s:?}");
    }

    /// The hand-over at a refit keeps the whole offset (calibration plus
    /// the filter's residual) and lets the filter's offset estimator
    /// unlearn what the new gains explain. A sensor with 3 % gain errors
    /// sits upright for 20 minutes (the filter learns the apparent offset
    /// the gains make there), then goes through still postures on the
    /// sphere (the calibration learns the gains): at the end the residual
    /// is small and the postures' tilt right (measured: residual below
    /// 5 mg, 0.14 deg).
    #[test]
    fn after_refits_the_residual_offset_unlearns_what_the_gains_explain() {
        let fs = 50.0;
        let tr = [
            0.1, -0.2, 0.15, 1.03, 0.97, 1.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let mut rng = Rng::new(31);
        let params = crate::Params::default();
        let mut f =
            CalibratedKalman::new(&params, fs, &CalibrationModel::default()).expect("filter");
        let mut t = 0.0;
        let mut err = Vec::new();
        let upright = {
            let v = V3::from([0.3, 0.2, 1.0]);
            let n = v.norm();
            [v[0] / n, v[1] / n, v[2] / n]
        };
        for p in 0..80 {
            let up = if p == 0 { upright } else { sphere(&mut rng) };
            let n = if p == 0 { 20 * 60 } else { 40 } as f64 * fs;
            for i in 0..n as usize {
                let mut y = [0.0; 3];
                for k in 0..3 {
                    y[k] = tr[3 + k] * G0 * up[k] + tr[k] + 0.02 * rng.normal();
                }
                let e = f.step(
                    &crate::Sample {
                        t,
                        acc: y,
                        gyr: None,
                    },
                    None,
                );
                t += 1.0 / fs;
                if p >= 60 && i as f64 > 20.0 * fs {
                    let c = (e.up[0] * up[0] + e.up[1] * up[1] + e.up[2] * up[2]).clamp(-1.0, 1.0);
                    err.push(c.acos().to_degrees());
                }
            }
        }
        let b = f.kalman.state().offset.b;
        let rms = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
        let g = f.cal.gain_at(None);
        for k in 0..3 {
            assert!((g[k] - tr[3 + k]).abs() < 0.003, "gains {g:?}");
            assert!(b[k].abs() < 0.02, "residual offset {b:?} m/s^2");
        }
        // (Taking the gain change times the present gravity out of the
        // residual as well, which is right only for a residual learnt in
        // the present posture: residual 0.3-0.6 m/s^2, 3.5 deg.)
        assert!(rms < 0.3, "tilt rms {rms} deg in the last 20 postures");
    }

    #[test]
    fn idle_windows_with_zero_sd_are_not_used() {
        let mut cal = Calibrator::new(&CalibrationModel::default(), G0).expect("calibrator");
        for i in 0..(10 * 50 * 30) {
            cal.observe(i as f64 / 50.0, [G0 * 1.02, 0.0, 0.0], None);
        }
        let st = cal.state();
        assert!(st.zero_sd_windows >= 28);
        assert_eq!(st.still_windows, 0);
        assert_eq!(st.theta, cal.prior);
        // They are health windows all the same (actipy counts them).
        assert!(st.health_windows >= 28);
    }

    #[test]
    fn a_filter_resumed_from_a_checkpoint_makes_the_uninterrupted_runs_estimates() {
        // Postures and movement with temperature, as `feed` makes them.
        let fs = 50.0;
        let tr = truth();
        let mut rng = Rng::new(21);
        let mut samples = Vec::new();
        let mut t = 0.0;
        for p in 0..40 {
            let up = sphere(&mut rng);
            let tc = 20.0 + 0.2 * p as f64;
            let dt = tc - truth_ref();
            for i in 0..(40.0 * fs) as usize {
                let mut y = [0.0; 3];
                for k in 0..3 {
                    let g = tr[3 + k] + tr[9 + k] * dt;
                    y[k] = g * G0 * up[k] + tr[k] + tr[6 + k] * dt + 0.02 * rng.normal();
                }
                if i > (35.0 * fs) as usize {
                    y[0] += 3.0 * (i as f64).sin();
                }
                samples.push((t, y, tc));
                t += 1.0 / fs;
            }
        }
        let params = crate::Params::default();
        let model = CalibrationModel::default();
        let mut whole = CalibratedKalman::new(&params, fs, &model).expect("filter");
        whole.cal.log_health_windows();
        let sample = |&(t, acc, _): &(f64, Axes, f64)| crate::Sample { t, acc, gyr: None };
        let all: Vec<crate::Estimate> = samples
            .iter()
            .map(|s| whole.step(&sample(s), Some(s.2)))
            .collect();
        assert!(whole.cal.state().still_windows > 20);
        // Every health window, as a worker logs them beside the calibration.
        let log = whole.cal.take_health_log();
        assert_eq!(log.len() as u64, whole.cal.state().health_windows);
        assert!(log
            .iter()
            .enumerate()
            .all(|(i, w)| w.ordinal == i as u64 + 1));
        assert!(whole.cal.take_health_log().is_empty());
        let after = whole.cal.error_after_mg();
        assert!(after.is_some());
        // Checkpoints before the first still window, mid-window after refits,
        // and near the end.
        for cut in [100, 20_000 + 137, samples.len() - 10] {
            let mut a = CalibratedKalman::new(&params, fs, &model).expect("filter");
            for s in &samples[..cut] {
                a.step(&sample(s), Some(s.2));
            }
            let k = serde_json::to_string(a.kalman.state()).expect("json");
            let c = serde_json::to_string(a.cal.state()).expect("json");
            let mut b = CalibratedKalman::new(&params, fs, &model).expect("filter");
            b.resume(
                serde_json::from_str(&k).expect("kalman state"),
                serde_json::from_str(&c).expect("calibration state"),
            );
            // The "after" figure's windows of the checkpoint's past come
            // from the log; the log's later ones (written after the
            // checkpoint) are skipped: the resumed run sees them again.
            let restored = log
                .iter()
                .filter(|w| b.cal.restore_health_window(w))
                .count();
            assert_eq!(restored as u64, b.cal.state().health_windows, "cut {cut}");
            for (i, s) in samples.iter().enumerate().skip(cut) {
                let e = b.step(&sample(s), Some(s.2));
                assert_eq!(
                    format!("{e:?}"),
                    format!("{:?}", all[i]),
                    "cut {cut}, sample {i}"
                );
            }
            assert_eq!(b.cal.error_after_mg(), after, "cut {cut}");
            assert_eq!(b.cal.summary(), whole.cal.summary(), "cut {cut}");
        }
        // Without the log the figure starts again (what a restart did).
        let mut c = CalibratedKalman::new(&params, fs, &model).expect("filter");
        let cut = samples.len() - 10;
        for s in &samples[..cut] {
            c.step(&sample(s), Some(s.2));
        }
        let mut d = CalibratedKalman::new(&params, fs, &model).expect("filter");
        d.resume(c.kalman.state().clone(), c.cal.state().clone());
        for s in &samples[cut..] {
            d.step(&sample(s), Some(s.2));
        }
        assert_ne!(d.cal.error_after_mg(), after);
    }

    #[test]
    fn diag_inverse_is_the_full_solves_diagonal_bit_for_bit() {
        let mut rng = Rng::new(11);
        for p in 1..=NP {
            for _ in 0..50 {
                // A random positive definite matrix, scales as in a fit.
                let a: Vec<f64> = (0..p * p).map(|_| rng.normal()).collect();
                let mut h = vec![0.0; p * p];
                for i in 0..p {
                    for j in 0..p {
                        for k in 0..p {
                            h[i * p + j] += a[i * p + k] * a[j * p + k];
                        }
                    }
                    h[i * p + i] += 1e-3 * 10f64.powi((i % 5) as i32);
                }
                let d = diag_inverse(&h, p).expect("positive definite");
                let l = cholesky(&h, p).expect("positive definite");
                for i in 0..p {
                    let mut e = vec![0.0; p];
                    e[i] = 1.0;
                    assert_eq!(d[i].to_bits(), chol_solve(&l, &e, p)[i].to_bits());
                }
            }
        }
    }

    #[test]
    fn checkpoint_round_trips_and_resumes() {
        let mut cal = Calibrator::new(&CalibrationModel::default(), G0).expect("calibrator");
        let mut rng = Rng::new(5);
        let mut tr = truth();
        for k in 6..12 {
            tr[k] = 0.0;
        }
        feed(&mut cal, &mut rng, &tr, 60, &|_| None, &sphere);
        let json = serde_json::to_string(cal.state()).expect("json");
        let back: CalibrationState = serde_json::from_str(&json).expect("back");
        let mut other = Calibrator::new(&CalibrationModel::default(), G0).expect("calibrator");
        other.set_state(back);
        assert_eq!(other.state().theta, cal.state().theta);
        assert_eq!(
            other.apply([1.0, 2.0, 3.0], None),
            cal.apply([1.0, 2.0, 3.0], None)
        );
        // A broken one is ignored.
        let mut bad = cal.state().clone();
        bad.theta[3] = f64::NAN;
        let mut fresh = Calibrator::new(&CalibrationModel::default(), G0).expect("calibrator");
        fresh.set_state(bad);
        assert_eq!(fresh.state().theta, fresh.prior);
    }
}
