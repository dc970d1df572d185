//! The Luinge-Veltink (2004) inclination and offset filter (ALGORITHM.md), its
//! offline smoother, the gyro-aided variant and the low-pass baselines.
//!
//! Pure: no I/O, no clocks. Time comes with every [`Sample`]. The filter
//! follows VQF's shape: [`Params`] (tuning, units and defaults on every field,
//! independent of the sample rate), derived coefficients (private), and a
//! serialisable [`State`] that is the calibration checkpoint.
#![warn(missing_docs)]
// The filters are small dense linear algebra; index loops over matrix rows
// and columns are the clearest way to write it (and match the equations).
#![allow(clippy::needless_range_loop)]

pub mod butter;
pub mod calibration;
pub mod gyro;
pub mod identify;
pub mod kalman;
pub mod lowpass;
mod math;
pub mod offset;
pub mod params;
pub mod smoother;
pub mod strapdown;
pub mod stream;

pub use kalman::{Kalman, State};
pub use params::{GyroMethod, Method, Params, ParamsError};

use serde::{Deserialize, Serialize};

/// Standard gravity, m/s^2 (the default for [`Params::gravity_mps2`]).
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// One accelerometer sample (optionally with a rate of turn), sensor frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Time, s (device time where the device has one).
    pub t: f64,
    /// Accelerometer output (specific force), m/s^2. At rest it reads +1 g upwards.
    pub acc: [f64; 3],
    /// Rate of turn, rad/s, when the device has a gyroscope.
    pub gyr: Option<[f64; 3]>,
}

/// Quality flags carried by an [`Estimate`] (bit set).
pub mod flags {
    /// The sample had a NaN or infinite value: it was not used (prediction only).
    pub const NONFINITE: u32 = 1 << 0;
    /// An axis was at the device's range: the sample was not used.
    pub const SATURATED: u32 = 1 << 1;
    /// Time jumped by more than the gap threshold before this sample.
    pub const GAP_BEFORE: u32 = 1 << 2;
    /// Time did not increase: the nominal interval was used.
    pub const TIME_NOT_INCREASING: u32 = 1 << 3;
    /// The estimate is still settling (the first seconds, or after a gap).
    pub const SETTLING: u32 = 1 << 4;
    /// The offset estimate was updated at this sample (end of a window).
    pub const OFFSET_UPDATED: u32 = 1 << 5;
    /// The window that ended here was quasi-static (counts for offset health).
    pub const QUASI_STATIC: u32 = 1 << 6;
    /// The gyroscope sample was missing or non-finite: accelerometer only.
    pub const GYRO_UNUSED: u32 = 1 << 7;
    /// The sample was not used for the measurement update.
    pub const NOT_USED: u32 = NONFINITE | SATURATED;
}

/// The filter's output for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// Time of the sample, s.
    pub t: f64,
    /// Inclination: angle between up and the reference axis, degrees (ALGORITHM.md §5).
    pub incl_deg: f64,
    /// Up = -g/|g| in the sensor frame (unit vector).
    pub up: [f64; 3],
    /// Offset estimate b, m/s^2, sensor frame.
    pub offset: [f64; 3],
    /// Standard deviation of the offset estimate per axis, m/s^2.
    pub offset_sd: [f64; 3],
    /// Free acceleration estimate a = y - g0*up - b, m/s^2, sensor frame.
    pub free_acc: [f64; 3],
    /// Quality flags ([`flags`]).
    pub flags: u32,
}

impl Estimate {
    /// Pitch and roll of the up vector, degrees: `pitch = asin(up_y)` (the
    /// tilt towards the y axis, forward in the paper's mounting) and
    /// `roll = atan2(up_z, up_x)` (the tilt towards z, left). One
    /// inclination angle hides the direction of tilt; these two give it.
    pub fn pitch_roll_deg(&self) -> (f64, f64) {
        let [ux, uy, uz] = self.up;
        (
            uy.clamp(-1.0, 1.0).asin().to_degrees(),
            uz.atan2(ux).to_degrees(),
        )
    }
}

/// Errors of [`estimate`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateError {
    /// The parameters are inconsistent (the message names the key).
    #[error(transparent)]
    Params(#[from] ParamsError),
    /// The sample rate could not be found from the time stamps.
    #[error("cannot find the sample rate: {0}")]
    SampleRate(String),
}

/// The nominal sample rate of a recording: the median of its positive time
/// steps, Hz.
pub fn nominal_rate_hz(samples: &[Sample]) -> Result<f64, EstimateError> {
    let mut dts: Vec<f64> = samples
        .windows(2)
        .map(|w| w[1].t - w[0].t)
        .filter(|d| d.is_finite() && *d > 0.0)
        .take(100_000)
        .collect();
    if dts.is_empty() {
        return Err(EstimateError::SampleRate(
            "fewer than two samples with increasing, finite time".into(),
        ));
    }
    let mid = dts.len() / 2;
    let (_, m, _) = dts.select_nth_unstable_by(mid, f64::total_cmp);
    Ok(1.0 / *m)
}

/// Run `method` over a whole recording: one estimate per sample.
pub fn estimate(
    samples: &[Sample],
    params: &Params,
    method: Method,
) -> Result<Vec<Estimate>, EstimateError> {
    if samples.is_empty() {
        return Ok(Vec::new());
    }
    params.validate()?;
    let fs = match params.sample_rate_hz {
        Some(fs) => fs,
        None if samples.len() < 2 => 100.0,
        None => nominal_rate_hz(samples)?,
    };
    Ok(match method {
        Method::Kalman => {
            let mut k = Kalman::new(params, fs)?;
            samples.iter().map(|s| k.step(s)).collect()
        }
        Method::Smoother => smoother::smooth(samples, params, fs)?,
        Method::Lowpass => lowpass::lowpass(samples, params, fs, true)?,
        Method::LowpassCausal => lowpass::lowpass(samples, params, fs, false)?,
    })
}

#[cfg(test)]
mod tests;
