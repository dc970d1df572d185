//! The Shimmer3 inertial calibration (offset, sensitivity, alignment per
//! sensor) and the calibration registers it comes from.

use super::*;
use nalgebra::{Matrix3, Vector3};

/// One sensor's calibration: calibrated = R⁻¹ K⁻¹ (raw − offset).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InertialCalibration {
    /// Offset b, counts.
    pub offset: [f64; 3],
    /// Sensitivity k per axis: counts per m/s² (accelerometers) or per
    /// deg/s (gyroscope).
    pub sensitivity: [f64; 3],
    /// Alignment matrix R, row major as stored (entries in steps of 0.01).
    pub alignment: [[f64; 3]; 3],
}

/// A row-major matrix as stored in the registers, as nalgebra's.
fn matrix(m: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| m[r][c])
}

pub(super) const ALIGN_KX: [[f64; 3]; 3] = [[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]];
pub(super) const ALIGN_LSM303DLHC: [[f64; 3]; 3] =
    [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];

impl InertialCalibration {
    /// Parses a 21-byte block; `None` when the device stores none (a
    /// sensitivity ≤ 0, e.g. erased `FFFF`) or it is unusable (singular
    /// alignment) or `block` is shorter than 21 bytes. `sensitivity_scale`
    /// divides the stored sensitivities (100 for the gyroscope).
    pub fn from_block(block: &[u8], sensitivity_scale: f64) -> Option<Self> {
        let b = block.get(..CALIBRATION_BLOCK_LEN)?;
        let i16_at = |i: usize| -> Option<f64> {
            Some(f64::from(i16::from_be_bytes([*b.get(i)?, *b.get(i + 1)?])))
        };
        let mut offset = [0.0; 3];
        let mut sensitivity = [0.0; 3];
        let mut alignment = [[0.0; 3]; 3];
        for i in 0..3 {
            offset[i] = i16_at(2 * i)?;
            sensitivity[i] = i16_at(6 + 2 * i)? / sensitivity_scale;
        }
        for (r, row) in alignment.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = f64::from(*b.get(12 + 3 * r + c)? as i8) / 100.0;
            }
        }
        let cal = Self {
            offset,
            sensitivity,
            alignment,
        };
        if sensitivity.iter().any(|k| k.is_nan() || *k <= 0.0) || Calibrator::new(cal).is_none() {
            return None;
        }
        Some(cal)
    }

    /// The 21-byte block as the firmware stores it (values rounded to the
    /// stored resolution).
    pub fn to_block(&self, sensitivity_scale: f64) -> [u8; CALIBRATION_BLOCK_LEN] {
        let mut b = [0u8; CALIBRATION_BLOCK_LEN];
        let q16 = |v: f64| (v.round().clamp(-32768.0, 32767.0) as i16).to_be_bytes();
        for i in 0..3 {
            let o = q16(self.offset[i]);
            b[2 * i] = o[0];
            b[2 * i + 1] = o[1];
            let k = q16(self.sensitivity[i] * sensitivity_scale);
            b[6 + 2 * i] = k[0];
            b[6 + 2 * i + 1] = k[1];
        }
        for r in 0..3 {
            for c in 0..3 {
                let v = (self.alignment[r][c] * 100.0).round().clamp(-128.0, 127.0) as i8;
                b[12 + 3 * r + c] = v as u8;
            }
        }
        b
    }

    /// Shimmer's nominal calibration of `sensor` at the given ranges.
    pub fn nominal(
        sensor: InertialSensor,
        chip: LowNoiseChip,
        wide_range_g: u8,
        gyro_dps: u16,
    ) -> Self {
        match sensor {
            InertialSensor::LowNoiseAccel => {
                let (b, k) = match chip {
                    LowNoiseChip::Kxtc9_2050 => (2253.0, 92.0),
                    LowNoiseChip::Kxrb5_2042 => (2047.0, 83.0),
                };
                Self {
                    offset: [b; 3],
                    sensitivity: [k; 3],
                    alignment: ALIGN_KX,
                }
            }
            InertialSensor::WideRangeAccel => {
                let k = match wide_range_g {
                    4 => 815.0,
                    8 => 408.0,
                    16 => 135.0,
                    _ => 1631.0,
                };
                Self {
                    offset: [0.0; 3],
                    sensitivity: [k; 3],
                    alignment: ALIGN_LSM303DLHC,
                }
            }
            InertialSensor::Gyro => {
                let k = match gyro_dps {
                    250 => 131.0,
                    1000 => 32.8,
                    2000 => 16.4,
                    _ => 65.5,
                };
                Self {
                    offset: [0.0; 3],
                    sensitivity: [k; 3],
                    alignment: ALIGN_KX,
                }
            }
        }
    }

    /// Raw counts (unrounded) for a calibrated value: K R v + b.
    pub fn uncalibrate(&self, value: [f64; 3]) -> [f64; 3] {
        let rv = matrix(&self.alignment) * Vector3::from(value);
        (Vector3::from(self.sensitivity).component_mul(&rv) + Vector3::from(self.offset)).into()
    }
}

/// A calibration with its inverse precomputed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Calibrator {
    /// (K R)⁻¹ = R⁻¹ K⁻¹.
    pub(super) m: Matrix3<f64>,
    b: Vector3<f64>,
}

impl Calibrator {
    pub(super) fn new(cal: InertialCalibration) -> Option<Self> {
        let kr = Matrix3::from_fn(|r, c| cal.alignment[r][c] * cal.sensitivity[r]);
        // A singular (or not finite) K R is no calibration.
        let d = kr.determinant();
        if !d.is_finite() || d.abs() < 1e-9 {
            return None;
        }
        Some(Self {
            m: kr.try_inverse()?,
            b: Vector3::from(cal.offset),
        })
    }

    pub(super) fn apply(&self, raw: [f64; 3]) -> [f64; 3] {
        (self.m * (Vector3::from(raw) - self.b)).into()
    }
}

/// Where the calibration in use came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationSource {
    /// Read from the device.
    Device,
    /// Shimmer's nominal values (the device stores none, or was not asked).
    Nominal,
}

/// The calibration a decoder applies to one sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveCalibration {
    /// The calibration.
    pub calibration: InertialCalibration,
    /// Where it came from.
    pub source: CalibrationSource,
}
