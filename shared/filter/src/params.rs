//! Tuning of the filter: every (choice) of ALGORITHM.md is a setting here,
//! with its unit and default. Parameters are independent of the sample rate;
//! the coefficients derived from them at a given rate are private to each
//! filter.
//!
//! The defaults were tuned on a subset of the simulated trials in
//! ../shared/data/sim and serve unknown recordings without per-file tuning;
//! `incline identify` refines the acceleration model from a recording with a
//! reference orientation.

use serde::{Deserialize, Serialize};

/// The estimation methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Real-time (causal) Kalman filter.
    Kalman,
    /// Offline smoother: forward filter plus a backward pass, whole recording.
    Smoother,
    /// Zero-phase Butterworth low-pass of each axis (the paper's baseline).
    Lowpass,
    /// Causal Butterworth low-pass of each axis (the fair real-time baseline).
    LowpassCausal,
}

impl Method {
    /// Every method, in the order of the help text.
    pub const ALL: [Method; 4] = [
        Method::Kalman,
        Method::Smoother,
        Method::Lowpass,
        Method::LowpassCausal,
    ];

    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Method::Kalman => "kalman",
            Method::Smoother => "smoother",
            Method::Lowpass => "lowpass",
            Method::LowpassCausal => "lowpass-causal",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                format!("unknown method '{s}': use kalman, smoother, lowpass or lowpass-causal")
            })
    }
}

/// The sensor axis that inclination is measured from (ALGORITHM.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// x (the paper: mounted cranially).
    #[default]
    X,
    /// y.
    Y,
    /// z.
    Z,
}

impl Axis {
    /// Index 0, 1 or 2.
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
}

impl std::str::FromStr for Axis {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "x" | "X" => Ok(Axis::X),
            "y" | "Y" => Ok(Axis::Y),
            "z" | "Z" => Ok(Axis::Z),
            _ => Err(format!("unknown axis '{s}': use x, y or z")),
        }
    }
}

/// How the free acceleration is modelled (ALGORITHM.md §2, eq. 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AccelerationModel {
    /// Resonance frequency of the AR(2) acceleration model, Hz.
    pub freq_hz: f64,
    /// Damping ratio of the AR(2) poles (0 < damping; 1 = critically damped).
    pub damping: f64,
    /// Zeros of the acceleration model at DC, 0, 1 or 2 (default 1). The
    /// AR(2) drives a process `s` and the acceleration is its `d`-th
    /// difference, `a = (1 - z^-1)^d s`. 0: the paper's plain AR; 1: the
    /// paper's assumption 2 enforced (acceleration has zero mean, no power at
    /// DC, ALGORITHM.md §8.1); 2: also the velocity is bounded (`s` is then
    /// a position: a body-worn sensor does not drift away).
    pub zeros_at_dc: u32,
    /// AR(2) coefficients identified by `incline identify` at `ar_rate_hz`;
    /// when set (and the rate matches) they replace `freq_hz` / `damping`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ar: Option<[f64; 2]>,
    /// The sample rate the `ar` coefficients belong to, Hz.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ar_rate_hz: Option<f64>,
    /// Floor of the acceleration standard deviation, m/s^2 per axis.
    pub sd_min_mps2: f64,
    /// Ceiling of the acceleration standard deviation, m/s^2 per axis.
    pub sd_max_mps2: f64,
    /// Time constant of the running activity estimate that scales the
    /// acceleration variance (adaptive noise), s.
    pub activity_tau_s: f64,
    /// Gain from the measured activity (innovation power) to the
    /// acceleration variance, dimensionless.
    pub activity_gain: f64,
    /// Extra measurement variance per (m/s^2)^2 of the sample's deviation
    /// from the gravity norm, `(|y - b| - g0)^2`: a sample whose length is
    /// not g0 carries acceleration, so it is trusted less (dimensionless).
    pub norm_gain: f64,
    /// Huber threshold on the innovation, in standard deviations of its
    /// prediction (per axis, on the vector's length): an innovation beyond
    /// it counts as that size, so a tap or a knock moves gravity by a
    /// bounded step. 0 turns it off. Default 5: chosen on the BROAD tuning
    /// half (accelerometer only) and the tuning simulations; the tapping
    /// trial of the held-out half goes from 51 to 8 deg RMS.
    pub reject_sigma: f64,
    /// Lever of the centripetal term, m (0 turns it off; accelerometer-only
    /// filter): a segment turning at rate w about a joint `r` below the
    /// sensor along the reference axis e accelerates towards the joint by
    /// `r |w x e|^2`, so the accelerometer reads that much less along the
    /// axis than gravity and the inclination looks larger than it is,
    /// whichever way the segment turns (a bias, not noise: the causal
    /// estimates of fast lifting were ~7 deg too inclined on average). The
    /// update adds it back along e, with the rate across gravity the filter
    /// predicts, `w = h x h' / g0^2` (its part about e itself, a lying trunk
    /// rolling over, adds nothing). Default 0.5 m (the trunk's T4 sensor is
    /// ~0.47 m above the hips), chosen on issue 12's tuning set over 0 / 0.3
    /// / 0.5 / 0.7 with the cap below: kalman / lowpass-causal mean 0.693 /
    /// 0.658 / 0.647 / 0.640, max 0.855 / 0.789 / 0.801 / 0.813 (0.5 for the
    /// mean and max together and the physical lever; the smoother within
    /// 0.003), BROAD's tuning half accelerometer-only 24.94 / 24.42 / 24.21
    /// / 24.14 deg. It is not only the physical lever: the estimated rate
    /// lags, and a simulated thigh (joint above the sensor: the physical
    /// sign is the other; never used to choose) is also better with +0.5 in
    /// crate lifting (5.57 -> 5.42 deg), 0.4 % worse in daily life (1.856
    /// -> 1.864). A first form with all of |h'|^2 (the roll about e
    /// included) made the handbook's lying daily-life trunk 0.455 -> 0.494
    /// deg; this one 0.455 -> 0.438. The lever's sign follows how the
    /// sensor is worn: a minute's running mean of up along e, past -0.3
    /// (e points to the feet on the whole: worn upside down) the joint is
    /// taken to be the other way (the tuning trial trunk at 3.2 s turned
    /// upside down: 12.38 deg with a fixed sign, 9.25 with it, 10.46
    /// without the term; no other figure changes). A segment whose joint
    /// is above the sensor as mounted (a thigh) keeps +: measured better
    /// so, see above.
    pub centripetal_lever_m: f64,
    /// Largest centripetal correction, m/s^2 (default 1.5): a body segment
    /// does not keep turning fast about a far joint, and a device spun in
    /// the hand turns about itself. Scanned 1.0 / 1.5 / 2 / 3 with the lever
    /// at 0.5 m: tuning sims kalman / lowpass-causal mean 0.649 / 0.647 /
    /// 0.648 / 0.650, BROAD's tuning half accelerometer-only 24.28 / 24.21 /
    /// 24.36 / 24.83 deg (27.06 uncapped with the first form; 24.94 without
    /// the term): best at 1.5 on both.
    pub centripetal_max_mps2: f64,
}

impl Default for AccelerationModel {
    fn default() -> Self {
        Self {
            freq_hz: 1.2,
            damping: 0.37,
            zeros_at_dc: 1,
            ar: None,
            ar_rate_hz: None,
            sd_min_mps2: 0.087,
            sd_max_mps2: 30.0,
            activity_tau_s: 0.63,
            activity_gain: 1.52,
            norm_gain: 0.0,
            reject_sigma: 5.0,
            centripetal_lever_m: 0.5,
            centripetal_max_mps2: 1.5,
        }
    }
}

/// Offset (autocalibration) settings (ALGORITHM.md §2 eq. 9, §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OffsetModel {
    /// Offset at the start (or a stored calibration), m/s^2.
    pub initial_mps2: [f64; 3],
    /// Prior standard deviation of the offset per axis, m/s^2: how far the
    /// real offset may be from `initial_mps2`.
    pub prior_sd_mps2: f64,
    /// Random walk of the offset (eq. 9), m/s^2 per sqrt(hour).
    pub drift_mps2_per_sqrt_h: f64,
    /// Length of the windows over which the vertical-acceleration and
    /// gravity-norm constraints are applied, s.
    pub window_s: f64,
    /// Vertical velocity standard deviation per m/s^2 of dynamic
    /// acceleration in the window, s: how far a window's mean vertical
    /// acceleration may be from zero.
    pub velocity_per_acc_s: f64,
    /// Error floor of one window's offset measurement, m/s^2 (model errors:
    /// gain, misalignment, residual acceleration).
    pub floor_sd_mps2: f64,
    /// Extra error of one window's measurement per unit of its dynamic
    /// variance, (m/s^2)^-1: `sd += k * dyn_rms^2`. During vigorous movement
    /// the up estimate's error correlates with the acceleration, which
    /// biases `mean(u·y)` by about `|a_h|^2 / g0` in every window alike, so
    /// averaging windows does not remove it (default 0.05).
    pub dynamic_sd_per_var: f64,
    /// `dynamic_sd_per_var` while the filter runs on the accelerometer
    /// alone (no gyro state), (m/s^2)^-1. Without a gyro the up estimate
    /// follows the free acceleration much more closely, so the bias of
    /// `mean(u·y)` is larger and a window of vigorous movement says less
    /// about the offset. Default 0.05, the gyro path's value. 1 was chosen
    /// on issue 12's tuning set (`tools/measure/tuneset.sh`: the four tuning
    /// sims of ../shared/data/sim and `incline simulate` seeds 1001-1014):
    /// kalman / lowpass-causal mean 0.703 -> 0.695, max 0.890 -> 0.854;
    /// smoother / lowpass mean 0.533 -> 0.522, max 1.281 -> 0.824; held out
    /// (`tools/measure/heldout.sh`) 0.728 / 0.921 -> 0.701 / 0.809 and
    /// 0.521 / 0.997 -> 0.474 / 0.971. Not the default: in 2 min of vigorous
    /// lifting the offset is no longer learned (crate_trunk_p3.5_offx end
    /// error -0.10 -> -0.92 m/s^2, smoother 2.00 -> 2.86 deg), and with
    /// `--calibrate` the hand-over at refits assumes the residual had
    /// learned the offset the calibration takes over: adl_pelvis_30min
    /// 1.30 -> 1.53 deg with calibration.
    pub dynamic_sd_per_var_acc_only: f64,
    /// Leak correction of a window's measurement, s^2: an up estimate that
    /// follows part of the free acceleration makes `mean(u·y)` larger than
    /// g0 (by `k (1 - k/2) |a_h|^2 / g0` for a leaked fraction k), and how
    /// much is predicted by how fast the estimate turns:
    /// `rate_bias_s2 * mean|h'|^2 / g0` (h' the rate of the estimated
    /// gravity, m/s^3) is taken off the measurement. Default 0 (the gyro
    /// path: its up estimate hardly leaks).
    pub rate_bias_s2: f64,
    /// `rate_bias_s2` while the filter runs on the accelerometer alone, s^2.
    /// Default 0.007, chosen on issue 12's tuning set
    /// (`tools/measure/tuneset.sh`) as the value that minimises the end
    /// offset error (rms over axes and trials 0.125 -> 0.107 m/s^2; the
    /// trunk's axial offset error +0.046 -> -0.010 on average, worst
    /// |error| / (3 sd + 0.05) 0.86 -> 0.34): kalman / lowpass-causal mean
    /// 0.703 -> 0.693, max 0.890 -> 0.855; smoother / lowpass 0.533 ->
    /// 0.532, max 1.281 -> 1.260. Held out (`tools/measure/heldout.sh`),
    /// measured once after the choice: 0.728 / 0.921 -> 0.713 / 0.892 and
    /// 0.521 / 0.997 -> 0.499 / 1.012. Checked again with the centripetal
    /// term (`acceleration.centripetal_lever_m`): end offset rms 0.108 at
    /// 0.007, 0.107 at 0.009 (the minimum), mean axial error -0.0005 and
    /// -0.013: 0.007 kept.
    pub rate_bias_s2_acc_only: f64,
    /// A window is quasi-static when the rms of the dynamic acceleration
    /// in it is below this, m/s^2 (offset health, GGIR's criterion).
    pub quasi_static_sd_mps2: f64,
    /// Estimate the offset at all (false: keep `initial_mps2`).
    pub estimate: bool,
    /// Innovation gate, standard deviations: a window whose offset
    /// measurement is further than this from the prediction is counted and
    /// not used (0: no gate). Default 4.
    pub gate_sigma: f64,
}

impl Default for OffsetModel {
    fn default() -> Self {
        Self {
            initial_mps2: [0.0; 3],
            prior_sd_mps2: 0.5,
            drift_mps2_per_sqrt_h: 0.02,
            window_s: 8.0,
            velocity_per_acc_s: 0.3,
            floor_sd_mps2: 0.03,
            dynamic_sd_per_var: 0.05,
            dynamic_sd_per_var_acc_only: 0.05,
            rate_bias_s2: 0.0,
            rate_bias_s2_acc_only: 0.007,
            quasi_static_sd_mps2: 0.13,
            estimate: true,
            gate_sigma: 4.0,
        }
    }
}

/// Gyroscope settings (ALGORITHM.md §3, beyond the paper).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GyroModel {
    /// Use the rate of turn when a sample carries one.
    pub enabled: bool,
    /// Gyroscope white noise, rad/s per axis.
    pub noise_sd_radps: f64,
    /// Prior standard deviation of the gyroscope bias, rad/s.
    pub bias_prior_sd_radps: f64,
    /// Random walk of the gyroscope bias, rad/s per sqrt(s).
    pub bias_rw_radps_per_sqrt_s: f64,
    /// Floor of the acceleration sd treated as measurement noise, m/s^2.
    pub acc_sd_min_mps2: f64,
    /// Gain from the innovation power (activity) to the acceleration
    /// variance, dimensionless.
    pub activity_gain: f64,
    /// Extra measurement variance per (m/s^2)^2 of the deviation from the
    /// gravity norm, dimensionless.
    pub norm_gain: f64,
    /// The gyro-aided filter: `strapdown` (gravity in a frame the gyro holds
    /// still, [`crate::strapdown`]) or `ekf` (the error-state EKF in the
    /// sensor frame, [`crate::gyro`]).
    pub method: GyroMethod,
    /// Strapdown: standard deviation of the remaining gyro bias error the
    /// drift state allows, rad/s.
    pub drift_sd_radps: f64,
    /// Strapdown: correlation time of the drift of gravity in the strapdown
    /// frame, s (the bias error turns with the sensor).
    pub drift_tau_s: f64,
    /// Strapdown: noise of the bias error the drift reveals, rad/s per
    /// sqrt(Hz) (the drift state read as a measurement of the bias error
    /// across gravity, for a small Kalman filter on the bias with prior
    /// `bias_prior_sd_radps` and random walk `bias_rw_radps_per_sqrt_s`;
    /// 0: no bias estimation in motion).
    pub bias_obs_sd: f64,
    /// Strapdown: innovations beyond this many standard deviations count as
    /// that size (a tap or a jolt moves gravity by a bounded step; default
    /// 2, chosen on the BROAD tuning half: 3 -> 2 took its kalman mean 0.646
    /// -> 0.640 deg, the smoother 0.497 -> 0.495).
    pub reject_sigma: f64,
    /// Rest: largest deviation of the rate of turn from its running mean, rad/s.
    pub rest_gyro_radps: f64,
    /// Rest: largest deviation of the accelerometer from its running mean, m/s^2.
    pub rest_acc_mps2: f64,
    /// Rest: time within both bounds before the bias follows the rate, s.
    pub rest_time_s: f64,
    /// Rest: time constant of the running means and of the bias at rest, s.
    pub rest_tau_s: f64,
    /// Largest gyro bias magnitude accepted per axis, rad/s.
    pub bias_max_radps: f64,
    /// Strapdown, the smoother's gravity passes: a component of the fused
    /// offset track is removed from the accelerometer only where its sd is
    /// at most this, m/s^2 (the others stay at `offset.initial_mps2`); the
    /// reported offset and sd are not changed.
    pub offset_sd_max_mps2: f64,
    /// Strapdown: the rotation from one sample to the next from the mean
    /// of their two rates of turn (the gyro samples the rate at its
    /// instants: the midpoint rule) instead of the later one's alone
    /// (default false: right for the simulator, whose rates are the
    /// instants', kalman 0.303 -> 0.296 deg and smoother 0.316 -> 0.202 on
    /// crate_trunk_p3.5_gyro; BROAD's tuning half went 0.640 -> 0.766 and
    /// 0.495 -> 0.671 deg).
    pub midpoint_rate: bool,
}

/// The gyro-aided filter ([`GyroModel::method`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GyroMethod {
    /// Gravity estimated in the frame the gyro holds still ([`crate::strapdown`]).
    Strapdown,
    /// The error-state EKF in the sensor frame ([`crate::gyro`]).
    Ekf,
}

impl Default for GyroModel {
    fn default() -> Self {
        Self {
            enabled: true,
            noise_sd_radps: 0.01,
            bias_prior_sd_radps: 0.05,
            bias_rw_radps_per_sqrt_s: 1e-4,
            acc_sd_min_mps2: 2.0,
            activity_gain: 5.0,
            norm_gain: 0.0,
            method: GyroMethod::Strapdown,
            drift_sd_radps: 0.002,
            drift_tau_s: 2.0,
            bias_obs_sd: 0.01,
            reject_sigma: 2.0,
            rest_gyro_radps: 0.035,
            rest_acc_mps2: 0.5,
            rest_time_s: 1.5,
            rest_tau_s: 0.5,
            bias_max_radps: 0.2,
            offset_sd_max_mps2: 0.1,
            midpoint_rate: false,
        }
    }
}

/// Settings of the offline smoother (ALGORITHM.md §8.6). The smoother has
/// the whole recording, so it smooths harder than the causal filter and
/// adapts its strength to the motion seen from both sides: after a pilot
/// smoothing it measures, two-sided, the power of the rate of the up vector
/// and of the residual acceleration, and sets the process and acceleration
/// noise of its final passes from them (strong smoothing in quiet periods,
/// fast tracking during movement).
///
/// Each `Option` field overrides the top-level setting of the same name for
/// the smoother only (`None`: use the top-level value).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmootherModel {
    /// Overrides `rate_sd_radps` (rad/s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rate_sd_radps: Option<f64>,
    /// Overrides `rate_tau_s` (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rate_tau_s: Option<f64>,
    /// Overrides `noise_sd_mps2` (m/s^2).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise_sd_mps2: Option<f64>,
    /// Overrides `acceleration.freq_hz` (Hz).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub freq_hz: Option<f64>,
    /// Overrides `acceleration.damping`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub damping: Option<f64>,
    /// Overrides `acceleration.sd_min_mps2` (m/s^2).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sd_min_mps2: Option<f64>,
    /// Overrides `acceleration.activity_tau_s` (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub activity_tau_s: Option<f64>,
    /// Overrides `acceleration.activity_gain`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub activity_gain: Option<f64>,
    /// Overrides `acceleration.norm_gain`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub norm_gain: Option<f64>,
    /// Fuse the forward and backward gravity together with their rates
    /// (2x2 per axis) instead of gravity alone (default true).
    pub joint_fusion: bool,
    /// With the strapdown gyro path: smooth the forward pass by
    /// Rauch-Tung-Striebel in its strapdown frame (gravity, drift and
    /// acceleration states together) instead of fusing the forward and
    /// backward gravity (default false: on the simulated gyro trial
    /// crate_trunk_p3.5_gyro it took the smoother 0.316 -> 0.260 deg, with
    /// `gyro.midpoint_rate` 0.202 -> 0.063, but BROAD's tuning half went
    /// 0.495 -> 0.504; see smoother.rs on why).
    pub gyro_rts: bool,
    /// With the strapdown gyro path (and `gyro_rts` off): the weight of
    /// the Rauch-Tung-Striebel pass in the up estimate, the rest the
    /// two-filter fusion's (0: the fusion alone; 1: as `gyro_rts`; in
    /// between: the weighted mean of the two unit vectors, normalised).
    /// Both passes then run, one after the other. Default 0.5, the plain
    /// mean, chosen on BROAD's tuning half (24, 27, 31, 33, 35; weights 0,
    /// 0.25, 0.5, 0.75, 1: smoother mean 0.495, 0.486, 0.485, 0.491,
    /// 0.504 deg); held out: BROAD's other half 0.525 -> 0.498, the
    /// simulated gyro trials crate_trunk_p3.5_gyro 0.316 -> 0.271 and
    /// seeds 917 / 919 0.346 / 0.164 -> 0.308 / 0.159 deg. Costs the
    /// second pass (~1.35x the smoother's CPU with a gyro) and ~170 bytes
    /// a sample more within a block (472 MB at a full block of 1.06 M
    /// samples, 301 MB without it).
    pub gyro_rts_weight: f64,
    /// Use the two-sided noise schedule (default true).
    pub schedule: bool,
    /// Time constant of the two-sided (forward-backward exponential)
    /// smoothing of the pilot's rate and acceleration power, s.
    pub schedule_tau_s: f64,
    /// Acceleration variance per unit of the pilot's residual acceleration
    /// power (dimensionless); floored by `sd_min_mps2`.
    pub schedule_acc_gain: f64,
    /// Rate variance of h' per unit of the pilot's h' power
    /// (dimensionless); floored by `schedule_rate_floor_radps`.
    pub schedule_rate_gain: f64,
    /// Floor of the scheduled rms rate, rad/s.
    pub schedule_rate_floor_radps: f64,
    /// Final lever-arm stage (accelerometer only; see `smoother.rs`): blend
    /// the model smoother's up vector with the direction of a zero-phase
    /// first-order low-pass of the offset-corrected acceleration (default
    /// true).
    pub lever_stage: bool,
    /// Spread of the recording's inclination (standard deviation of the
    /// 1 Hz first-order zero-phase estimate over the whole recording, deg)
    /// at and below which the `_lo` settings apply (default 8).
    pub lever_sd_lo_deg: f64,
    /// Inclination spread at and above which the `_hi` settings apply, deg
    /// (default 14; linear in between).
    pub lever_sd_hi_deg: f64,
    /// Cut-off of the first-order zero-phase low-pass at small spread, Hz
    /// (default 1.2: short lever arm, r = g0 / (2 pi fc)^2 = 0.17 m).
    pub lever_cutoff_lo_hz: f64,
    /// Cut-off at large spread, Hz (default 0.8: r = 0.39 m).
    pub lever_cutoff_hi_hz: f64,
    /// Weight of the model smoother (the rest: the low-pass) at small
    /// spread, 0-1 (default 0.85).
    pub lever_weight_lo: f64,
    /// Weight of the model smoother at large spread, 0-1 (default 0.2).
    pub lever_weight_hi: f64,
    /// Vertical-leak stage (accelerometer only; see `smoother.rs`): before
    /// the gravity passes, remove from each axis the part of the
    /// acceleration that moves with the vertical acceleration (|y| - g0),
    /// its gain found per recording by regression (default true). Applied
    /// in full at an inclination spread of `lever_sd_lo_deg` and below,
    /// not at all from `lever_sd_hi_deg` on.
    pub vertical_stage: bool,
    /// Lower edge of the band of that regression, Hz (default 0.2).
    pub vertical_band_lo_hz: f64,
    /// Upper edge of the band of that regression, Hz (default 5).
    pub vertical_band_hi_hz: f64,
    /// Shrinkage of the regressed gains towards 0, 0-1 (default 0.5:
    /// 1 takes them as estimated).
    pub vertical_shrink: f64,
}

impl Default for SmootherModel {
    fn default() -> Self {
        Self {
            rate_sd_radps: Some(0.223),
            rate_tau_s: Some(0.135),
            noise_sd_mps2: Some(0.296),
            freq_hz: Some(1.95),
            damping: Some(0.19),
            sd_min_mps2: Some(0.559),
            activity_tau_s: Some(0.229),
            activity_gain: Some(0.467),
            norm_gain: Some(3.43),
            joint_fusion: true,
            gyro_rts: false,
            gyro_rts_weight: 0.5,
            schedule: true,
            schedule_tau_s: 0.121,
            schedule_acc_gain: 0.479,
            schedule_rate_gain: 0.698,
            schedule_rate_floor_radps: 0.0207,
            lever_stage: true,
            lever_sd_lo_deg: 8.0,
            lever_sd_hi_deg: 14.0,
            lever_cutoff_lo_hz: 1.2,
            lever_cutoff_hi_hz: 0.8,
            lever_weight_lo: 0.85,
            lever_weight_hi: 0.2,
            vertical_stage: true,
            vertical_band_lo_hz: 0.2,
            vertical_band_hi_hz: 5.0,
            vertical_shrink: 0.5,
        }
    }
}

impl SmootherModel {
    /// No overrides, no schedule: the smoother runs the causal settings.
    pub fn plain() -> Self {
        Self {
            rate_sd_radps: None,
            rate_tau_s: None,
            noise_sd_mps2: None,
            freq_hz: None,
            damping: None,
            sd_min_mps2: None,
            activity_tau_s: None,
            activity_gain: None,
            norm_gain: None,
            schedule: false,
            lever_stage: false,
            vertical_stage: false,
            ..Self::default()
        }
    }
}

/// Every setting of the filters. `Params::default()` serves unknown
/// recordings; a TOML file (`--params`) may refine any key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Local gravity g0, m/s^2.
    pub gravity_mps2: f64,
    /// Inclination is the angle between up and this sensor axis.
    pub reference_axis: Axis,
    /// Sample rate, Hz; `None`: the median of the recording's time steps.
    pub sample_rate_hz: Option<f64>,
    /// Accelerometer white noise, m/s^2 per axis (eq. 1, `sv`).
    pub noise_sd_mps2: f64,
    /// Root-mean-square angular velocity of the segment, rad/s (`sw`, eq. 17).
    pub rate_sd_radps: f64,
    /// Correlation time of the angular velocity, s.
    pub rate_tau_s: f64,
    /// Gain from the estimated rotation (running mean square of the
    /// estimated gravity rate) to the rate variance; 0 keeps `rate_sd_radps`
    /// fixed, otherwise `rate_sd_radps` is the floor.
    pub rate_activity_gain: f64,
    /// The acceleration model.
    pub acceleration: AccelerationModel,
    /// The offset model.
    pub offset: OffsetModel,
    /// The gyroscope model.
    pub gyro: GyroModel,
    /// The smoother's own settings and overrides.
    pub smoother: SmootherModel,
    /// Device range, m/s^2: a sample with an axis at or beyond it is flagged
    /// saturated and not used. `None`: no check.
    pub saturation_mps2: Option<f64>,
    /// A time step longer than this many nominal intervals is a gap.
    pub gap_intervals: f64,
    /// After the start or a gap, estimates are flagged settling for this long, s.
    pub settle_s: f64,
    /// Cut-off of the low-pass baselines, Hz (the paper: 4).
    pub lowpass_cutoff_hz: f64,
    /// Order of the low-pass baselines (the paper: 4).
    pub lowpass_order: usize,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            gravity_mps2: crate::STANDARD_GRAVITY,
            reference_axis: Axis::X,
            sample_rate_hz: None,
            noise_sd_mps2: 0.018,
            rate_sd_radps: 0.17,
            rate_tau_s: 1.03,
            rate_activity_gain: 1.62,
            acceleration: AccelerationModel::default(),
            offset: OffsetModel::default(),
            gyro: GyroModel::default(),
            smoother: SmootherModel::default(),
            saturation_mps2: None,
            gap_intervals: 2.5,
            settle_s: 2.0,
            lowpass_cutoff_hz: 4.0,
            lowpass_order: 4,
        }
    }
}

impl Params {
    /// The settings the smoother's passes run with: these, with the
    /// `smoother` overrides applied (and `sd_max_mps2` raised to the floor
    /// when the override would cross it).
    pub fn for_smoother(&self) -> Params {
        let mut p = self.clone();
        let s = &self.smoother;
        if let Some(v) = s.rate_sd_radps {
            p.rate_sd_radps = v;
        }
        if let Some(v) = s.rate_tau_s {
            p.rate_tau_s = v;
        }
        if let Some(v) = s.noise_sd_mps2 {
            p.noise_sd_mps2 = v;
        }
        let a = &mut p.acceleration;
        if let Some(v) = s.freq_hz {
            a.freq_hz = v;
            // Identified coefficients describe another model: the override wins.
            a.ar = None;
            a.ar_rate_hz = None;
        }
        if let Some(v) = s.damping {
            a.damping = v;
            a.ar = None;
            a.ar_rate_hz = None;
        }
        if let Some(v) = s.sd_min_mps2 {
            a.sd_min_mps2 = v;
            a.sd_max_mps2 = a.sd_max_mps2.max(v);
        }
        if let Some(v) = s.activity_tau_s {
            a.activity_tau_s = v;
        }
        if let Some(v) = s.activity_gain {
            a.activity_gain = v;
        }
        if let Some(v) = s.norm_gain {
            a.norm_gain = v;
        }
        p
    }
}

/// A setting that is out of its range: names the key and says why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("parameter `{key}` = {value}: {why}")]
pub struct ParamsError {
    /// The TOML key, dotted (`acceleration.freq_hz`).
    pub key: &'static str,
    /// The offending value, as text.
    pub value: String,
    /// What it must be.
    pub why: &'static str,
}

fn positive(key: &'static str, v: f64) -> Result<(), ParamsError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ParamsError {
            key,
            value: v.to_string(),
            why: "must be a finite number > 0",
        })
    }
}

fn non_negative(key: &'static str, v: f64) -> Result<(), ParamsError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ParamsError {
            key,
            value: v.to_string(),
            why: "must be a finite number >= 0",
        })
    }
}

impl Params {
    /// Check every setting; the error names the first bad key.
    pub fn validate(&self) -> Result<(), ParamsError> {
        positive("gravity_mps2", self.gravity_mps2)?;
        if let Some(fs) = self.sample_rate_hz {
            positive("sample_rate_hz", fs)?;
        }
        positive("noise_sd_mps2", self.noise_sd_mps2)?;
        positive("rate_sd_radps", self.rate_sd_radps)?;
        positive("rate_tau_s", self.rate_tau_s)?;
        non_negative("rate_activity_gain", self.rate_activity_gain)?;
        let a = &self.acceleration;
        positive("acceleration.freq_hz", a.freq_hz)?;
        positive("acceleration.damping", a.damping)?;
        positive("acceleration.sd_min_mps2", a.sd_min_mps2)?;
        positive("acceleration.sd_max_mps2", a.sd_max_mps2)?;
        if a.sd_max_mps2 < a.sd_min_mps2 {
            return Err(ParamsError {
                key: "acceleration.sd_max_mps2",
                value: a.sd_max_mps2.to_string(),
                why: "must be >= acceleration.sd_min_mps2",
            });
        }
        if a.zeros_at_dc > 2 {
            return Err(ParamsError {
                key: "acceleration.zeros_at_dc",
                value: a.zeros_at_dc.to_string(),
                why: "must be 0, 1 or 2",
            });
        }
        positive("acceleration.activity_tau_s", a.activity_tau_s)?;
        non_negative("acceleration.activity_gain", a.activity_gain)?;
        non_negative("acceleration.norm_gain", a.norm_gain)?;
        non_negative("acceleration.reject_sigma", a.reject_sigma)?;
        if let Some(c) = a.ar {
            // Stationary AR(2): the triangle |c2| < 1, c2 < 1 - |c1|.
            if !(c[0].is_finite()
                && c[1].is_finite()
                && c[1].abs() < 1.0
                && c[1] < 1.0 - c[0].abs())
            {
                return Err(ParamsError {
                    key: "acceleration.ar",
                    value: format!("{c:?}"),
                    why: "must be a stationary AR(2): |c2| < 1 and c2 < 1 - |c1|",
                });
            }
            match a.ar_rate_hz {
                Some(r) => positive("acceleration.ar_rate_hz", r)?,
                None => {
                    return Err(ParamsError {
                        key: "acceleration.ar_rate_hz",
                        value: "missing".into(),
                        why:
                            "is required with acceleration.ar (the rate the coefficients belong to)",
                    })
                }
            }
        }
        if !self.acceleration.centripetal_lever_m.is_finite() {
            return Err(ParamsError {
                key: "acceleration.centripetal_lever_m",
                value: self.acceleration.centripetal_lever_m.to_string(),
                why: "must be finite",
            });
        }
        non_negative(
            "acceleration.centripetal_max_mps2",
            self.acceleration.centripetal_max_mps2,
        )?;
        let o = &self.offset;
        for (i, v) in o.initial_mps2.iter().enumerate() {
            if !v.is_finite() {
                return Err(ParamsError {
                    key: "offset.initial_mps2",
                    value: format!("[{i}] = {v}"),
                    why: "must be finite",
                });
            }
        }
        positive("offset.prior_sd_mps2", o.prior_sd_mps2)?;
        non_negative("offset.drift_mps2_per_sqrt_h", o.drift_mps2_per_sqrt_h)?;
        positive("offset.window_s", o.window_s)?;
        non_negative("offset.velocity_per_acc_s", o.velocity_per_acc_s)?;
        positive("offset.floor_sd_mps2", o.floor_sd_mps2)?;
        non_negative("offset.dynamic_sd_per_var", o.dynamic_sd_per_var)?;
        non_negative(
            "offset.dynamic_sd_per_var_acc_only",
            o.dynamic_sd_per_var_acc_only,
        )?;
        non_negative("offset.rate_bias_s2", o.rate_bias_s2)?;
        non_negative("offset.rate_bias_s2_acc_only", o.rate_bias_s2_acc_only)?;
        positive("offset.quasi_static_sd_mps2", o.quasi_static_sd_mps2)?;
        non_negative("offset.gate_sigma", o.gate_sigma)?;
        let g = &self.gyro;
        positive("gyro.noise_sd_radps", g.noise_sd_radps)?;
        positive("gyro.bias_prior_sd_radps", g.bias_prior_sd_radps)?;
        non_negative("gyro.bias_rw_radps_per_sqrt_s", g.bias_rw_radps_per_sqrt_s)?;
        positive("gyro.acc_sd_min_mps2", g.acc_sd_min_mps2)?;
        non_negative("gyro.activity_gain", g.activity_gain)?;
        non_negative("gyro.norm_gain", g.norm_gain)?;
        positive("gyro.drift_sd_radps", g.drift_sd_radps)?;
        positive("gyro.drift_tau_s", g.drift_tau_s)?;
        non_negative("gyro.bias_obs_sd", g.bias_obs_sd)?;
        positive("gyro.reject_sigma", g.reject_sigma)?;
        positive("gyro.rest_gyro_radps", g.rest_gyro_radps)?;
        positive("gyro.rest_acc_mps2", g.rest_acc_mps2)?;
        non_negative("gyro.rest_time_s", g.rest_time_s)?;
        positive("gyro.rest_tau_s", g.rest_tau_s)?;
        positive("gyro.bias_max_radps", g.bias_max_radps)?;
        positive("gyro.offset_sd_max_mps2", g.offset_sd_max_mps2)?;
        let sm = &self.smoother;
        for (key, v) in [
            ("smoother.rate_sd_radps", sm.rate_sd_radps),
            ("smoother.rate_tau_s", sm.rate_tau_s),
            ("smoother.noise_sd_mps2", sm.noise_sd_mps2),
            ("smoother.freq_hz", sm.freq_hz),
            ("smoother.damping", sm.damping),
            ("smoother.sd_min_mps2", sm.sd_min_mps2),
            ("smoother.activity_tau_s", sm.activity_tau_s),
        ] {
            if let Some(v) = v {
                positive(key, v)?;
            }
        }
        for (key, v) in [
            ("smoother.activity_gain", sm.activity_gain),
            ("smoother.norm_gain", sm.norm_gain),
        ] {
            if let Some(v) = v {
                non_negative(key, v)?;
            }
        }
        if !(0.0..=1.0).contains(&sm.gyro_rts_weight) {
            return Err(ParamsError {
                key: "smoother.gyro_rts_weight",
                value: sm.gyro_rts_weight.to_string(),
                why: "must be between 0 and 1",
            });
        }
        positive("smoother.schedule_tau_s", sm.schedule_tau_s)?;
        non_negative("smoother.schedule_acc_gain", sm.schedule_acc_gain)?;
        non_negative("smoother.schedule_rate_gain", sm.schedule_rate_gain)?;
        positive(
            "smoother.schedule_rate_floor_radps",
            sm.schedule_rate_floor_radps,
        )?;
        non_negative("smoother.lever_sd_lo_deg", sm.lever_sd_lo_deg)?;
        if !(sm.lever_sd_hi_deg.is_finite() && sm.lever_sd_hi_deg > sm.lever_sd_lo_deg) {
            return Err(ParamsError {
                key: "smoother.lever_sd_hi_deg",
                value: sm.lever_sd_hi_deg.to_string(),
                why: "must be finite and above smoother.lever_sd_lo_deg",
            });
        }
        positive("smoother.lever_cutoff_lo_hz", sm.lever_cutoff_lo_hz)?;
        positive("smoother.lever_cutoff_hi_hz", sm.lever_cutoff_hi_hz)?;
        positive("smoother.vertical_band_lo_hz", sm.vertical_band_lo_hz)?;
        if !(sm.vertical_band_hi_hz.is_finite() && sm.vertical_band_hi_hz > sm.vertical_band_lo_hz)
        {
            return Err(ParamsError {
                key: "smoother.vertical_band_hi_hz",
                value: sm.vertical_band_hi_hz.to_string(),
                why: "must be finite and above smoother.vertical_band_lo_hz",
            });
        }
        for (key, v) in [
            ("smoother.lever_weight_lo", sm.lever_weight_lo),
            ("smoother.lever_weight_hi", sm.lever_weight_hi),
            ("smoother.vertical_shrink", sm.vertical_shrink),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(ParamsError {
                    key,
                    value: v.to_string(),
                    why: "must be from 0 to 1",
                });
            }
        }
        if let Some(s) = self.saturation_mps2 {
            positive("saturation_mps2", s)?;
        }
        if !(self.gap_intervals.is_finite() && self.gap_intervals > 1.0) {
            return Err(ParamsError {
                key: "gap_intervals",
                value: self.gap_intervals.to_string(),
                why: "must be a finite number > 1",
            });
        }
        non_negative("settle_s", self.settle_s)?;
        positive("lowpass_cutoff_hz", self.lowpass_cutoff_hz)?;
        if !(2..=16).contains(&self.lowpass_order) || !self.lowpass_order.is_multiple_of(2) {
            return Err(ParamsError {
                key: "lowpass_order",
                value: self.lowpass_order.to_string(),
                why: "must be even, from 2 to 16",
            });
        }
        Ok(())
    }
}
