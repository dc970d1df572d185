//! The device side: the emulated Shimmer3 (LogAndStream firmware).

use super::*;
use crate::stream::DeviceModel;

/// Which sensors an emulated Shimmer3 has enabled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShimmerSensors {
    /// Low-noise accelerometer (channels `00-02`).
    pub low_noise_accel: bool,
    /// Wide-range accelerometer (channels `04-06`).
    pub wide_range_accel: bool,
    /// Gyroscope (channels `0A-0C`).
    pub gyro: bool,
    /// Magnetometer (channels `07-09`).
    pub mag: bool,
    /// Battery voltage (channel `03`).
    pub battery: bool,
}

impl Default for ShimmerSensors {
    /// The firmware default: low-noise accel, gyroscope, magnetometer, battery.
    fn default() -> Self {
        Self {
            low_noise_accel: true,
            wide_range_accel: false,
            gyro: true,
            mag: true,
            battery: true,
        }
    }
}

impl ShimmerSensors {
    /// The three sensor bitfield bytes (`SET_SENSORS_COMMAND` argument).
    pub fn bitfield(&self) -> [u8; 3] {
        let bit = |on: bool, b: u8| if on { b } else { 0 };
        [
            bit(self.low_noise_accel, 0x80) | bit(self.gyro, 0x40) | bit(self.mag, 0x20),
            bit(self.battery, 0x20) | bit(self.wide_range_accel, 0x10),
            0,
        ]
    }

    /// The sensors of a bitfield (others ignored: the emulator lacks them).
    pub fn from_bitfield(b: [u8; 3]) -> Self {
        Self {
            low_noise_accel: b[0] & 0x80 != 0,
            gyro: b[0] & 0x40 != 0,
            mag: b[0] & 0x20 != 0,
            battery: b[1] & 0x20 != 0,
            wide_range_accel: b[1] & 0x10 != 0,
        }
    }

    /// Channel ids in firmware packet order: ADC channels (low-noise accel,
    /// battery), then digital ones (gyroscope, wide-range accel, magnetometer).
    pub fn channels(&self) -> Vec<u8> {
        let mut c = Vec::new();
        if self.low_noise_accel {
            c.extend([0x00, 0x01, 0x02]);
        }
        if self.battery {
            c.push(channel::VBATT);
        }
        if self.gyro {
            c.extend([0x0A, 0x0B, 0x0C]);
        }
        if self.wide_range_accel {
            c.extend([0x04, 0x05, 0x06]);
        }
        if self.mag {
            c.extend([0x07, 0x08, 0x09]);
        }
        c
    }
}

/// Configuration of an emulated Shimmer3.
#[derive(Debug, Clone, PartialEq)]
pub struct ShimmerDeviceConfig {
    /// Sampling rate, Hz (rounded to 32768 / integer divider).
    pub rate_hz: f64,
    /// Enabled sensors.
    pub sensors: ShimmerSensors,
    /// Wide-range accel range, g (2, 4, 8, 16).
    pub wide_range_g: u8,
    /// Gyroscope range, deg/s (250, 500, 1000, 2000).
    pub gyro_dps: u16,
    /// The low-noise accel chip (its nominal calibration when none is stored).
    pub low_noise_chip: LowNoiseChip,
    /// Stored low-noise accel calibration (`None`: erased, nominal applies).
    pub low_noise_calibration: Option<InertialCalibration>,
    /// Stored wide-range accel calibration.
    pub wide_range_calibration: Option<InertialCalibration>,
    /// Stored gyroscope calibration.
    pub gyro_calibration: Option<InertialCalibration>,
    /// Timestamp of the first sample, ticks (24-bit).
    pub initial_timestamp: u32,
}

impl Default for ShimmerDeviceConfig {
    /// The firmware's default sensors at 51.2 Hz (divider 640), ±2 g, ±500
    /// deg/s, with a stored calibration that has bias, per-axis sensitivity
    /// and a small misalignment.
    fn default() -> Self {
        Self {
            rate_hz: 51.2,
            sensors: ShimmerSensors::default(),
            wide_range_g: 2,
            gyro_dps: 500,
            low_noise_chip: LowNoiseChip::Kxtc9_2050,
            low_noise_calibration: Some(InertialCalibration {
                offset: [2248.0, 2261.0, 2239.0],
                sensitivity: [91.0, 93.0, 92.0],
                alignment: [[0.01, -0.99, 0.02], [-0.99, -0.01, 0.0], [0.02, 0.01, -1.0]],
            }),
            wide_range_calibration: Some(InertialCalibration {
                offset: [15.0, -22.0, 40.0],
                sensitivity: [1625.0, 1640.0, 1628.0],
                alignment: [[-1.0, 0.01, 0.0], [0.02, 0.99, 0.0], [0.0, -0.01, -1.0]],
            }),
            gyro_calibration: Some(InertialCalibration {
                offset: [12.0, -7.0, 3.0],
                sensitivity: [65.53, 65.41, 65.6],
                alignment: [[0.0, -1.0, 0.01], [-0.99, 0.02, 0.0], [0.01, 0.0, -1.0]],
            }),
            initial_timestamp: 12_345,
        }
    }
}

/// An emulated Shimmer3 running LogAndStream: answers the host's commands
/// and encodes samples as raw counts with its calibration inverted.
#[derive(Debug, Clone)]
pub struct ShimmerDevice {
    config: ShimmerDeviceConfig,
    sensors: ShimmerSensors,
    divider: u16,
    timestamp: u32,
    streaming: bool,
    pending: Vec<u8>,
    /// Stored blocks (what GET_*_CALIBRATION answers), per sensor index.
    blocks: [[u8; CALIBRATION_BLOCK_LEN]; 3],
    /// The calibration the physics follows, per sensor index.
    truth: [InertialCalibration; 3],
}

impl Default for ShimmerDevice {
    fn default() -> Self {
        Self::new(ShimmerDeviceConfig::default())
    }
}

impl ShimmerDevice {
    /// A device with `config` (an unusable rate becomes 51.2 Hz, unknown
    /// ranges ±2 g / ±500 deg/s).
    pub fn new(config: ShimmerDeviceConfig) -> Self {
        let mut config = config;
        if wide_range_code(config.wide_range_g).is_none() {
            config.wide_range_g = 2;
        }
        if gyro_code(config.gyro_dps).is_none() {
            config.gyro_dps = 500;
        }
        let divider = if config.rate_hz > 0.0 && config.rate_hz <= TICKS_PER_SECOND {
            divider_for(config.rate_hz)
        } else {
            640
        };
        let stored = [
            config.low_noise_calibration,
            config.wide_range_calibration,
            config.gyro_calibration,
        ];
        let mut blocks = [[0xFFu8; CALIBRATION_BLOCK_LEN]; 3];
        let mut truth = [InertialCalibration::nominal(
            InertialSensor::LowNoiseAccel,
            config.low_noise_chip,
            config.wide_range_g,
            config.gyro_dps,
        ); 3];
        for s in InertialSensor::ALL {
            let i = s.index();
            let nominal = InertialCalibration::nominal(
                s,
                config.low_noise_chip,
                config.wide_range_g,
                config.gyro_dps,
            );
            // Use what the block represents, so host and device agree exactly.
            let stored_cal = stored[i].and_then(|c| {
                let b = c.to_block(s.sensitivity_scale());
                InertialCalibration::from_block(&b, s.sensitivity_scale()).map(|p| (b, p))
            });
            match stored_cal {
                Some((b, p)) => {
                    blocks[i] = b;
                    truth[i] = p;
                }
                None => truth[i] = nominal,
            }
        }
        Self {
            sensors: config.sensors,
            timestamp: config.initial_timestamp & TS_MASK,
            config,
            divider,
            streaming: false,
            pending: Vec::new(),
            blocks,
            truth,
        }
    }

    /// The enabled sensors (changed by the host's SET_SENSORS command).
    pub fn sensors(&self) -> ShimmerSensors {
        self.sensors
    }

    /// The sampling divider of the 32768 Hz clock.
    pub fn divider(&self) -> u16 {
        self.divider
    }

    /// The timestamp the next sample will carry, ticks.
    pub fn timestamp(&self) -> u32 {
        self.timestamp
    }

    /// Advances the clock by `n` samples without sending them (samples lost
    /// on the device, as when its Bluetooth buffer overflows).
    pub fn skip_samples(&mut self, n: u32) {
        let step = u64::from(self.divider) * u64::from(n);
        self.timestamp = ((u64::from(self.timestamp) + step) & u64::from(TS_MASK)) as u32;
    }

    pub(super) fn config_bytes(&self) -> [u8; 4] {
        let wr = wide_range_code(self.config.wide_range_g).unwrap_or(0);
        let gy = gyro_code(self.config.gyro_dps).unwrap_or(1);
        // LSM303 accel 100 Hz, MPU rate byte, mag 1.3 Ga at 75 Hz, GSR 40k.
        [(5 << 4) | (wr << 2), 0x9B, (1 << 5) | (6 << 2) | gy, 0]
    }

    /// The inquiry response (without its acknowledgement).
    pub fn inquiry_response(&self) -> Vec<u8> {
        let ch = self.sensors.channels();
        let mut r = vec![INQUIRY_RESPONSE];
        r.extend(self.divider.to_le_bytes());
        r.extend(self.config_bytes());
        r.push(ch.len() as u8);
        r.push(1);
        r.extend(ch);
        r
    }

    /// Raw counts of `sensor` for a calibrated value, rounded and clamped
    /// to the sensor's range.
    pub fn raw_counts(&self, sensor: InertialSensor, value: [f64; 3]) -> [i32; 3] {
        let (lo, hi) = match sensor {
            InertialSensor::LowNoiseAccel => (0.0, 4095.0),
            _ => (-32768.0, 32767.0),
        };
        let v = if sensor == InertialSensor::Gyro {
            value.map(f64::to_degrees)
        } else {
            value
        };
        self.truth[sensor.index()].uncalibrate(v).map(|u| {
            if u.is_finite() {
                u.round().clamp(lo, hi) as i32
            } else {
                0
            }
        })
    }

    pub(super) fn command(&mut self, cmd: u8, args: &[u8], to_host: &mut Vec<u8>) {
        to_host.push(ACK_COMMAND_PROCESSED);
        match cmd {
            INQUIRY_COMMAND => to_host.extend(self.inquiry_response()),
            GET_SAMPLING_RATE_COMMAND => {
                to_host.push(SAMPLING_RATE_RESPONSE);
                to_host.extend(self.divider.to_le_bytes());
            }
            SET_SAMPLING_RATE_COMMAND => {
                if let Some(d) = u16_le(args, 0) {
                    self.divider = d.max(1);
                }
            }
            SET_SENSORS_COMMAND => {
                if let (Some(&a), Some(&b), Some(&c)) = (args.first(), args.get(1), args.get(2)) {
                    self.sensors = ShimmerSensors::from_bitfield([a, b, c]);
                }
            }
            START_STREAMING_COMMAND => self.streaming = true,
            STOP_STREAMING_COMMAND => self.streaming = false,
            GET_A_ACCEL_CALIBRATION_COMMAND => {
                to_host.push(A_ACCEL_CALIBRATION_RESPONSE);
                to_host.extend(self.blocks[0]);
            }
            GET_WR_ACCEL_CALIBRATION_COMMAND => {
                to_host.push(WR_ACCEL_CALIBRATION_RESPONSE);
                to_host.extend(self.blocks[1]);
            }
            GET_GYRO_CALIBRATION_COMMAND => {
                to_host.push(GYRO_CALIBRATION_RESPONSE);
                to_host.extend(self.blocks[2]);
            }
            GET_MAG_CALIBRATION_COMMAND => {
                to_host.push(MAG_CALIBRATION_RESPONSE);
                to_host.extend([0xFF; CALIBRATION_BLOCK_LEN]);
            }
            GET_ALL_CALIBRATION_COMMAND => {
                to_host.push(ALL_CALIBRATION_RESPONSE);
                to_host.extend(self.blocks[0]);
                to_host.extend(self.blocks[2]);
                to_host.extend([0xFF; CALIBRATION_BLOCK_LEN]);
                to_host.extend(self.blocks[1]);
            }
            GET_FW_VERSION_COMMAND => {
                // LogAndStream (type 3), version 0.11.0.
                to_host.extend([FW_VERSION_RESPONSE, 3, 0, 0, 0, 11, 0]);
            }
            GET_STATUS_COMMAND => {
                to_host.extend([
                    INSTREAM_CMD_RESPONSE,
                    STATUS_RESPONSE,
                    (u8::from(self.streaming) << 4) | 0x02,
                ]);
            }
            _ => {}
        }
    }
}

/// Argument bytes of a host command this emulator understands.
pub(super) fn command_args(cmd: u8) -> usize {
    match cmd {
        SET_SAMPLING_RATE_COMMAND => 2,
        SET_SENSORS_COMMAND => 3,
        _ => 0,
    }
}

/// Commands the emulator answers (others are ignored, as the firmware does
/// with codes it does not know).
pub(super) fn known_command(cmd: u8) -> bool {
    matches!(
        cmd,
        INQUIRY_COMMAND
            | GET_SAMPLING_RATE_COMMAND
            | SET_SAMPLING_RATE_COMMAND
            | START_STREAMING_COMMAND
            | SET_SENSORS_COMMAND
            | GET_A_ACCEL_CALIBRATION_COMMAND
            | GET_GYRO_CALIBRATION_COMMAND
            | GET_MAG_CALIBRATION_COMMAND
            | GET_WR_ACCEL_CALIBRATION_COMMAND
            | STOP_STREAMING_COMMAND
            | GET_ALL_CALIBRATION_COMMAND
            | GET_FW_VERSION_COMMAND
            | GET_STATUS_COMMAND
            | DUMMY_COMMAND
    )
}

impl DeviceModel for ShimmerDevice {
    fn on_host_bytes(&mut self, bytes: &[u8], to_host: &mut Vec<u8>) {
        for &b in bytes {
            self.pending.push(b);
            let Some(&cmd) = self.pending.first() else {
                continue;
            };
            if !known_command(cmd) {
                self.pending.clear();
                continue;
            }
            let n = command_args(cmd);
            if self.pending.len() > n {
                let args: Vec<u8> = self
                    .pending
                    .get(1..)
                    .map(<[u8]>::to_vec)
                    .unwrap_or_default();
                self.pending.clear();
                self.command(cmd, &args, to_host);
            }
        }
    }

    fn is_streaming(&self) -> bool {
        self.streaming
    }

    fn rate_hz(&self) -> f64 {
        TICKS_PER_SECOND / f64::from(self.divider)
    }

    /// Writes one data packet (whether or not the host started the stream;
    /// an emulator should only call this while [`DeviceModel::is_streaming`]).
    fn encode_sample(&mut self, acc: [f64; 3], gyr: Option<[f64; 3]>, to_host: &mut Vec<u8>) {
        let ts = self.timestamp.to_le_bytes();
        to_host.extend([DATA_PACKET, ts[0], ts[1], ts[2]]);
        let ln = self.raw_counts(InertialSensor::LowNoiseAccel, acc);
        let wr = self.raw_counts(InertialSensor::WideRangeAccel, acc);
        let gy = self.raw_counts(InertialSensor::Gyro, gyr.unwrap_or([0.0; 3]));
        for id in self.sensors.channels() {
            let axis = usize::from(id % 3);
            match id {
                0x00..=0x02 => {
                    let v = ln.get(usize::from(id)).copied().unwrap_or(0) as u16;
                    to_host.extend(v.to_le_bytes());
                }
                channel::VBATT => to_host.extend(2900u16.to_le_bytes()),
                0x04..=0x06 => {
                    let v = wr.get(usize::from(id - 0x04)).copied().unwrap_or(0) as i16;
                    to_host.extend(v.to_le_bytes());
                }
                0x0A..=0x0C => {
                    let v = gy.get(usize::from(id - 0x0A)).copied().unwrap_or(0) as i16;
                    to_host.extend(v.to_be_bytes());
                }
                _ => {
                    // Magnetometer: a constant field.
                    let v = [120i16, -340, 410].get(axis).copied().unwrap_or(0);
                    to_host.extend(v.to_le_bytes());
                }
            }
        }
        self.skip_samples(1);
    }
}
