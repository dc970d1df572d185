//! Shimmer3 sensor choices, settings and the data packet layout they give.

use serde::Deserialize;

use super::*;

/// The three inertial sensors this module calibrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InertialSensor {
    /// Low-noise (analog, Kionix KXRB5-2042 / KXTC9-2050) accelerometer.
    LowNoiseAccel,
    /// Wide-range (digital, ST LSM303) accelerometer.
    WideRangeAccel,
    /// Gyroscope (InvenSense MPU9150 / MPU9250).
    Gyro,
}

impl InertialSensor {
    pub(super) const ALL: [InertialSensor; 3] =
        [Self::LowNoiseAccel, Self::WideRangeAccel, Self::Gyro];

    pub(super) fn index(self) -> usize {
        match self {
            Self::LowNoiseAccel => 0,
            Self::WideRangeAccel => 1,
            Self::Gyro => 2,
        }
    }

    pub(super) fn first_channel(self) -> u8 {
        match self {
            Self::LowNoiseAccel => channel::LOW_NOISE_ACCEL_X,
            Self::WideRangeAccel => channel::WIDE_RANGE_ACCEL_X,
            Self::Gyro => channel::GYRO_X,
        }
    }

    pub(super) fn get_command(self) -> u8 {
        match self {
            Self::LowNoiseAccel => GET_A_ACCEL_CALIBRATION_COMMAND,
            Self::WideRangeAccel => GET_WR_ACCEL_CALIBRATION_COMMAND,
            Self::Gyro => GET_GYRO_CALIBRATION_COMMAND,
        }
    }

    /// Stored sensitivities are divided by this (the gyroscope's are × 100).
    pub(super) fn sensitivity_scale(self) -> f64 {
        match self {
            Self::Gyro => 100.0,
            _ => 1.0,
        }
    }

    pub(super) fn name(self) -> &'static str {
        match self {
            Self::LowNoiseAccel => "low-noise accelerometer",
            Self::WideRangeAccel => "wide-range accelerometer",
            Self::Gyro => "gyroscope",
        }
    }
}

/// Which accelerometer feeds [`DeviceSample::acc`] when both are enabled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum AccelChoice {
    /// The low-noise analog accelerometer (±2 g, 12-bit).
    #[serde(rename = "low_noise")]
    LowNoise,
    /// The wide-range LSM303 accelerometer (±2..16 g, 16-bit).
    #[serde(rename = "wide_range")]
    WideRange,
}

/// The low-noise accelerometer chip, for the nominal calibration used when
/// the device stores none.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
pub enum LowNoiseChip {
    /// Kionix KXTC9-2050 (Shimmer3 units from about 2017): offset 2253, 92 counts per m/s².
    #[default]
    #[serde(rename = "kxtc9_2050")]
    Kxtc9_2050,
    /// Kionix KXRB5-2042 (earlier units): offset 2047, 83 counts per m/s².
    #[serde(rename = "kxrb5_2042")]
    Kxrb5_2042,
}

/// Settings of the `shimmer` protocol (a `[device]` table of a station
/// file, or `incline decode` options).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShimmerSettings {
    /// Run the exchange (stop, inquiry, calibration, start). When false the
    /// decoder sends nothing and decodes what arrives: the layout comes from
    /// an inquiry response in the stream or from `channels` and `rate_hz`.
    pub configure: bool,
    /// Accelerometer to report when both are enabled (default: low-noise,
    /// else wide-range).
    pub accel: Option<AccelChoice>,
    /// Passive layout: channel ids in packet order, as an inquiry response
    /// lists them (e.g. `[0, 1, 2, 10, 11, 12]` for low-noise accel and
    /// gyroscope). Needs `rate_hz`.
    pub channels: Option<Vec<u8>>,
    /// Passive layout: the sampling rate, Hz (32768 / divider).
    pub rate_hz: Option<f64>,
    /// Passive layout: the wide-range accel range, g (2, 4, 8, 16), for its
    /// nominal calibration.
    pub wide_range_g: u8,
    /// Passive layout: the gyroscope range, deg/s (250, 500, 1000, 2000),
    /// for its nominal calibration.
    pub gyro_dps: u16,
    /// Low-noise accel chip for the nominal calibration.
    pub low_noise_chip: LowNoiseChip,
    /// Resends of an unanswered command before giving up.
    pub retries: u32,
    /// Silence after a command before it is resent, s.
    pub timeout_s: f64,
}

impl Default for ShimmerSettings {
    fn default() -> Self {
        Self {
            configure: true,
            accel: None,
            channels: None,
            rate_hz: None,
            wide_range_g: 2,
            gyro_dps: 500,
            low_noise_chip: LowNoiseChip::default(),
            retries: 3,
            timeout_s: 1.0,
        }
    }
}

/// Settings that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShimmerSettingsError {
    /// `channels` without `rate_hz`.
    #[error("shimmer: `channels` needs `rate_hz` (the device's sampling rate, 32768/divider Hz)")]
    ChannelsWithoutRate,
    /// `rate_hz` outside (0, 32768].
    #[error("shimmer: rate_hz {0} is not a rate in (0, 32768] Hz")]
    BadRate(f64),
    /// A channel id the Shimmer3 headers do not define.
    #[error("shimmer: channel id {0:#04x} in `channels` is not a Shimmer3 channel (0x00..=0x28)")]
    UnknownChannel(u8),
    /// More channels than a Shimmer3 packet can hold.
    #[error("shimmer: {0} channels is more than a Shimmer3 packet holds")]
    TooManyChannels(usize),
    /// `wide_range_g` not one of 2, 4, 8, 16.
    #[error("shimmer: wide_range_g {0} must be 2, 4, 8 or 16")]
    BadWideRange(u8),
    /// `gyro_dps` not one of 250, 500, 1000, 2000.
    #[error("shimmer: gyro_dps {0} must be 250, 500, 1000 or 2000")]
    BadGyroRange(u16),
    /// `timeout_s` not positive.
    #[error("shimmer: timeout_s {0} must be a positive number of seconds")]
    BadTimeout(f64),
}

pub(super) fn wide_range_code(g: u8) -> Option<u8> {
    match g {
        2 => Some(0),
        4 => Some(1),
        8 => Some(2),
        16 => Some(3),
        _ => None,
    }
}

pub(super) fn gyro_code(dps: u16) -> Option<u8> {
    match dps {
        250 => Some(0),
        500 => Some(1),
        1000 => Some(2),
        2000 => Some(3),
        _ => None,
    }
}

pub(super) fn divider_for(rate_hz: f64) -> u16 {
    let d = (TICKS_PER_SECOND / rate_hz).round();
    if d.is_finite() {
        d.clamp(1.0, f64::from(u16::MAX)) as u16
    } else {
        640
    }
}

/// The packet layout a device announced in its inquiry response (or that
/// the settings give a passive decoder).
#[derive(Debug, Clone, PartialEq)]
pub struct ShimmerLayout {
    /// Sampling divider of the 32768 Hz clock.
    pub divider: u16,
    /// The four config setup bytes (ranges of the digital sensors).
    pub config_bytes: [u8; 4],
    /// Channel ids in packet order.
    pub channels: Vec<u8>,
    /// Bytes of a data packet: 1 (type) + 3 (timestamp) + channels.
    pub packet_len: usize,
    /// Channel ids this module does not know, assumed 2 bytes.
    pub unknown_channels: Vec<u8>,
    pub(super) offsets: [Option<[usize; 3]>; 3],
    pub(super) adc12: Vec<usize>,
}

impl ShimmerLayout {
    /// The layout of `channels` at `divider` with `config_bytes`.
    pub fn new(divider: u16, config_bytes: [u8; 4], channels: &[u8]) -> Self {
        let mut at = 4usize;
        let mut positions = Vec::with_capacity(channels.len());
        let mut unknown = Vec::new();
        let mut adc12 = Vec::new();
        for &id in channels {
            positions.push((id, at));
            if is_adc12(id) {
                adc12.push(at);
            }
            let size = channel_size(id).unwrap_or_else(|| {
                unknown.push(id);
                2
            });
            at += size;
        }
        let find = |id: u8| positions.iter().find(|(c, _)| *c == id).map(|(_, p)| *p);
        let mut offsets = [None; 3];
        for s in InertialSensor::ALL {
            let x = s.first_channel();
            if let (Some(a), Some(b), Some(c)) = (find(x), find(x + 1), find(x + 2)) {
                offsets[s.index()] = Some([a, b, c]);
            }
        }
        Self {
            divider: divider.max(1),
            config_bytes,
            channels: channels.to_vec(),
            packet_len: at,
            unknown_channels: unknown,
            offsets,
            adc12,
        }
    }

    /// Nominal sample rate, Hz (32768 / divider).
    pub fn rate_hz(&self) -> f64 {
        TICKS_PER_SECOND / f64::from(self.divider)
    }

    /// Whether all three axes of `sensor` are in the packet.
    pub fn has(&self, sensor: InertialSensor) -> bool {
        self.offsets[sensor.index()].is_some()
    }

    /// Wide-range accel range, g, from config byte 0 bits 2-3.
    pub fn wide_range_g(&self) -> u8 {
        [2, 4, 8, 16][usize::from((self.config_bytes[0] >> 2) & 0x03)]
    }

    /// Gyroscope range, deg/s, from config byte 2 bits 0-1.
    pub fn gyro_dps(&self) -> u16 {
        [250, 500, 1000, 2000][usize::from(self.config_bytes[2] & 0x03)]
    }
}
