//! Shimmer3 **LogAndStream** over Bluetooth serial (SPP/RFCOMM): the host
//! side ([`ShimmerDecoder`], a [`Protocol`]), the device side for the
//! emulator ([`ShimmerDevice`], a [`DeviceModel`]) and [`decode_capture`]
//! for `incline decode --protocol shimmer FILE`. Pure: bytes in, samples
//! and command bytes out; the transport owns the port.
//!
//! Why: Shimmer3 units are a common research wearable; their stream carries
//! raw ADC counts whose meaning (which channels, in which order, how wide,
//! which calibration) is only known from the device's inquiry response and
//! its stored calibration, so the host must ask before it can decode.
//!
//! # The exchange (configured decoder, the default)
//!
//! Every command is one byte; the firmware answers each with the
//! acknowledgement `0xFF`, followed directly by the response if the command
//! has one (`SendResponse()` in the firmware writes both in one go):
//!
//! | host sends                          | device answers                          |
//! |-------------------------------------|-----------------------------------------|
//! | `0x20` STOP_STREAMING               | `FF` (after the last data packet if it was streaming) |
//! | `0x01` INQUIRY                      | `FF 02` divider:u16le, config:4 bytes, n:u8, buffer size:u8, n channel ids |
//! | `0x13` GET_A_ACCEL_CALIBRATION      | `FF 12` + 21-byte block (low-noise accel) |
//! | `0x1C` GET_LSM303DLHC_ACCEL_CALIBRATION | `FF 1B` + 21-byte block (wide-range accel) |
//! | `0x16` GET_MPU9150_GYRO_CALIBRATION | `FF 15` + 21-byte block (gyroscope)     |
//! | `0x07` START_STREAMING              | `FF`, then data packets                 |
//!
//! STOP comes first because a unit that is still streaming (a host that
//! restarted while a serial bridge kept the link) would otherwise bury the
//! inquiry response in data; a stopped unit just acknowledges it. Only the
//! calibrations of sensors the inquiry lists are requested. Responses are
//! only taken right after an acknowledgement, which keeps stray data bytes
//! from being read as an inquiry. Unanswered commands are resent from
//! [`Protocol::on_idle`] (`retries`, `timeout_s`); an unanswered inquiry,
//! stop or start ends in [`LinkState::Failed`] with what to check, an
//! unanswered calibration request falls back to the nominal calibration.
//! If a stream stops for 5 s the exchange starts again.
//!
//! # Data packets
//!
//! `00`, timestamp u24 little-endian (32768 Hz ticks, wraps every 512 s),
//! then the channels in inquiry order. Channel sizes (ids from
//! `shimmer_btsd.h`): 12-bit ADC channels (low-noise accel `00-02`, battery
//! `03`, ADCs `0D-13`, bridge amp `27-28`) 2 bytes little-endian, 0..4095;
//! wide-range accel LSM303 `04-06` i16 little-endian; magnetometer `07-09`
//! 2 bytes; gyroscope MPU9150/9250 `0A-0C` i16 **big-endian**; MPU accel and
//! mag `14-19` 2 bytes; BMP temperature `1A` 2, pressure `1B` 3; GSR `1C` 2;
//! ExG status `1D`/`20` 1, ExG 24-bit `1E-1F`/`21-22` 3, ExG 16-bit `23-26`
//! 2. Ids this table does not know are assumed 2 bytes (as Shimmer's own
//! API does) and named in [`Protocol::advice`].
//!
//! Outside data packets the stream may carry `FF` (acknowledgements, e.g.
//! of a stop) and LogAndStream's unsolicited `8A` in-stream responses
//! (`8A 71 status`, `8A 94 vbatt[3]`, `8A 88 len dir`): they are skipped
//! and counted in [`ShimmerStats`].
//!
//! # Calibration
//!
//! A 21-byte block is offset b (3 × i16 BE), sensitivity k (3 × i16 BE;
//! the gyroscope's is stored × 100) and alignment R (9 × i8 / 100, row
//! major). Calibrated = R⁻¹ K⁻¹ (u − b) with K = diag(k) (Ferraris et al.,
//! as in Shimmer's `UtilCalibration.calibrateInertialSensorData`): accel in
//! m/s² (k in counts per m/s²), gyro in deg/s (k in counts per deg/s, then
//! converted to rad/s). A block with a sensitivity ≤ 0 (erased flash reads
//! `FFFF` = −1) or a singular alignment is "not stored": Shimmer's nominal
//! calibration is used instead, as its API does — low-noise accel KXTC9-2050
//! b 2253, k 92 (or KXRB5-2042 b 2047, k 83: `low_noise_chip`), wide-range
//! LSM303DLHC b 0, k 1631/815/408/135 for ±2/4/8/16 g, gyro b 0, k
//! 131/65.5/32.8/16.4 for ±250/500/1000/2000 deg/s; ranges from the
//! inquiry's config bytes (byte 0 bits 2-3, byte 2 bits 0-1).
//!
//! # What is checked, and what cannot be
//!
//! A data packet has no checksum, so what can be checked is its framing,
//! its timestamp and the top bits of its 12-bit ADC channels (≤ 4095):
//!
//! - In sync (the last frame ended where this one starts), a packet whose
//!   timestamp is one period (± 1/8) after the last one is taken as soon as
//!   it is complete: no added latency in the steady state.
//! - Any other packet waits for the next bytes: the byte after it must start
//!   a frame (`00`, `FF`, `8A`) and, when it is a data packet, that packet's
//!   timestamp must come 1 to 16 periods later ("confirmed"). Confirmed
//!   packets up to 60 s after the last one are taken (`missing_before` =
//!   rounded step / period − 1); a confirmed packet that does not follow the
//!   last one at all (a gap over 60 s, a device restart) restarts the
//!   counter one period on. When the packet after it follows the last good
//!   one instead, the framing holds and this packet's timestamp is damaged:
//!   `timestamp`. A packet with an ADC value over 4095 is `adc_range`.
//! - After a start is acknowledged (for a passive decoder: after any
//!   acknowledgement) or a new inquiry, the first packet must be confirmed
//!   and the counter goes on from the last one: a forward step as it is,
//!   with `missing_before` 0 (a pause is not a loss), otherwise one period
//!   on. The counter is monotonic until [`Protocol::on_connect`].
//! - Anything else is dropped one byte at a time (`garbage_bytes`, one
//!   `resync` per loss of sync) until a packet is confirmed; while
//!   resynchronising `FF` and `8A` are not trusted (they are common data
//!   bytes). `truncated` counts a partial packet at the end of a capture,
//!   `bad_response` a response that fails its checks (an inquiry with
//!   duplicate channels, over 64 channels or a zero divider).
//!
//! These decisions depend only on the bytes, never on how they were chunked
//! (tested). Not detectable: a corrupted value byte in an otherwise
//! well-framed packet (outside the top bits of 12-bit channels) is delivered
//! as is; a lost byte inside a packet in sync corrupts that one sample (the
//! loss shows at the next packet, which resynchronises). In the test with 1 %
//! of the bytes of a 24-byte-packet stream replaced at random, 99.7 % of the
//! intact packets are decoded and 9 % of the samples delivered carry a
//! corrupted value. A real RFCOMM link has its own frame check, so byte
//! errors should be rare; loss of whole chunks is the realistic failure and
//! is what framing and timestamps catch.
//!
//! Not supported: BtStream firmware (2-byte timestamps; its packets are one
//! byte shorter, so the stream only shows garbage), Shimmer3R (7 config
//! bytes in its inquiry), the optional CRC mode of recent LogAndStream
//! releases, wide-range accel chips other than LSM303DLHC for the nominal
//! calibration (the LSM303AH differs; stored calibrations are fine).
//!
//! # Sources followed
//!
//! Shimmer3 firmware sources (ShimmerResearch `shimmer3`: BtStream/LogAndStream
//! `main.c` `SendResponse()`, `shimmer_btsd.h`, LogAndStream
//! `python_scripts/Bluetooth commands/aAccel5Hz.py` for the 3-byte timestamp
//! and u16 LE analog accel), `log-and-stream-common` `shimmer_bt_comms.c`
//! (in-stream status responses), seemoo-lab/pyshimmer (`bt_const.py`,
//! `bt_commands.py` inquiry `<HIBB`, `channels.py` data types and sensor
//! bits, `calibration.py` 21-byte blocks), ShimmerEngineering C# API
//! (`RetrieveKinematicCalibrationParametersFromPacket`, default matrices) and
//! Java API (`UtilCalibration`). Written from those descriptions; no code
//! copied.

use serde::Deserialize;

use crate::stream::{CounterUnwrapper, DeviceModel, DeviceSample, LinkState, Protocol, Rejections};

/// Shimmer3 clock: timestamp ticks per second.
pub const TICKS_PER_SECOND: f64 = 32768.0;

/// Width of the LogAndStream data-packet timestamp, bits.
pub const TIMESTAMP_BITS: u32 = 24;

const TS_MASK: u32 = 0x00FF_FFFF;

/// Longest timestamp step taken as a real gap (60 s), ticks.
const MAX_GAP_TICKS: u32 = 60 * 32768;

/// Length of a calibration block, bytes.
pub const CALIBRATION_BLOCK_LEN: usize = 21;

/// Inquiry channel lists longer than this are not believed.
const MAX_CHANNELS: usize = 64;

/// Garbage bytes tolerated while waiting for a response before resending.
const GARBAGE_BUDGET: usize = 4096;

/// A stream silent this long (s) is restarted (configured decoder).
const STALL_S: f64 = 5.0;

/// Command and response codes of the Shimmer3 Bluetooth protocol
/// (`shimmer_btsd.h`, pyshimmer `bt_const.py`).
pub mod codes {
    /// Data packet.
    pub const DATA_PACKET: u8 = 0x00;
    /// Inquiry (sampling divider, config bytes, channel list).
    pub const INQUIRY_COMMAND: u8 = 0x01;
    /// Inquiry response.
    pub const INQUIRY_RESPONSE: u8 = 0x02;
    /// Get sampling rate (divider of 32768 Hz).
    pub const GET_SAMPLING_RATE_COMMAND: u8 = 0x03;
    /// Sampling rate response (u16 LE divider).
    pub const SAMPLING_RATE_RESPONSE: u8 = 0x04;
    /// Set sampling rate (u16 LE divider).
    pub const SET_SAMPLING_RATE_COMMAND: u8 = 0x05;
    /// Start streaming.
    pub const START_STREAMING_COMMAND: u8 = 0x07;
    /// Set enabled sensors (3 bitfield bytes).
    pub const SET_SENSORS_COMMAND: u8 = 0x08;
    /// Config setup bytes response (4 bytes).
    pub const CONFIG_SETUP_BYTES_RESPONSE: u8 = 0x0F;
    /// Low-noise (analog) accel calibration response.
    pub const A_ACCEL_CALIBRATION_RESPONSE: u8 = 0x12;
    /// Get low-noise (analog) accel calibration.
    pub const GET_A_ACCEL_CALIBRATION_COMMAND: u8 = 0x13;
    /// Gyroscope calibration response.
    pub const GYRO_CALIBRATION_RESPONSE: u8 = 0x15;
    /// Get gyroscope (MPU9150/9250) calibration.
    pub const GET_GYRO_CALIBRATION_COMMAND: u8 = 0x16;
    /// Magnetometer calibration response.
    pub const MAG_CALIBRATION_RESPONSE: u8 = 0x18;
    /// Get magnetometer calibration.
    pub const GET_MAG_CALIBRATION_COMMAND: u8 = 0x19;
    /// Wide-range (LSM303) accel calibration response.
    pub const WR_ACCEL_CALIBRATION_RESPONSE: u8 = 0x1B;
    /// Get wide-range (LSM303) accel calibration.
    pub const GET_WR_ACCEL_CALIBRATION_COMMAND: u8 = 0x1C;
    /// Stop streaming.
    pub const STOP_STREAMING_COMMAND: u8 = 0x20;
    /// Get all calibration (4 blocks: low-noise accel, gyro, mag, wide-range accel).
    pub const GET_ALL_CALIBRATION_COMMAND: u8 = 0x2C;
    /// All calibration response (84 bytes).
    pub const ALL_CALIBRATION_RESPONSE: u8 = 0x2D;
    /// Get firmware version.
    pub const GET_FW_VERSION_COMMAND: u8 = 0x2E;
    /// Firmware version response (type u16 LE, major u16 LE, minor, release).
    pub const FW_VERSION_RESPONSE: u8 = 0x2F;
    /// In-stream status response sub-code.
    pub const STATUS_RESPONSE: u8 = 0x71;
    /// Get status (answered as `8A 71 status`).
    pub const GET_STATUS_COMMAND: u8 = 0x72;
    /// SD directory response sub-code (length-prefixed).
    pub const DIR_RESPONSE: u8 = 0x88;
    /// Prefix of LogAndStream's in-stream responses.
    pub const INSTREAM_CMD_RESPONSE: u8 = 0x8A;
    /// Battery voltage response sub-code (3 bytes).
    pub const VBATT_RESPONSE: u8 = 0x94;
    /// Dummy command (acknowledged only).
    pub const DUMMY_COMMAND: u8 = 0x96;
    /// Acknowledgement of a processed command.
    pub const ACK_COMMAND_PROCESSED: u8 = 0xFF;
}

use codes::*;

/// Channel ids of the inquiry response that this module decodes.
pub mod channel {
    /// Low-noise accel X (12-bit ADC).
    pub const LOW_NOISE_ACCEL_X: u8 = 0x00;
    /// Battery voltage (12-bit ADC).
    pub const VBATT: u8 = 0x03;
    /// Wide-range accel X (LSM303, i16 LE).
    pub const WIDE_RANGE_ACCEL_X: u8 = 0x04;
    /// Magnetometer X (LSM303).
    pub const MAG_X: u8 = 0x07;
    /// Gyroscope X (MPU9150/9250, i16 BE).
    pub const GYRO_X: u8 = 0x0A;
}

/// Size in bytes of a Shimmer3 channel, `None` for ids the firmware
/// headers do not define.
pub fn channel_size(id: u8) -> Option<usize> {
    match id {
        0x00..=0x1A => Some(2),
        0x1B => Some(3),
        0x1C => Some(2),
        0x1D | 0x20 => Some(1),
        0x1E | 0x1F | 0x21 | 0x22 => Some(3),
        0x23..=0x28 => Some(2),
        _ => None,
    }
}

/// Channels that carry a 12-bit ADC value (0..4095 in two bytes).
fn is_adc12(id: u8) -> bool {
    matches!(id, 0x00..=0x03 | 0x0D..=0x13 | 0x27 | 0x28)
}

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
    const ALL: [InertialSensor; 3] = [Self::LowNoiseAccel, Self::WideRangeAccel, Self::Gyro];

    fn index(self) -> usize {
        match self {
            Self::LowNoiseAccel => 0,
            Self::WideRangeAccel => 1,
            Self::Gyro => 2,
        }
    }

    fn first_channel(self) -> u8 {
        match self {
            Self::LowNoiseAccel => channel::LOW_NOISE_ACCEL_X,
            Self::WideRangeAccel => channel::WIDE_RANGE_ACCEL_X,
            Self::Gyro => channel::GYRO_X,
        }
    }

    fn get_command(self) -> u8 {
        match self {
            Self::LowNoiseAccel => GET_A_ACCEL_CALIBRATION_COMMAND,
            Self::WideRangeAccel => GET_WR_ACCEL_CALIBRATION_COMMAND,
            Self::Gyro => GET_GYRO_CALIBRATION_COMMAND,
        }
    }

    /// Stored sensitivities are divided by this (the gyroscope's are × 100).
    fn sensitivity_scale(self) -> f64 {
        match self {
            Self::Gyro => 100.0,
            _ => 1.0,
        }
    }

    fn name(self) -> &'static str {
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

fn wide_range_code(g: u8) -> Option<u8> {
    match g {
        2 => Some(0),
        4 => Some(1),
        8 => Some(2),
        16 => Some(3),
        _ => None,
    }
}

fn gyro_code(dps: u16) -> Option<u8> {
    match dps {
        250 => Some(0),
        500 => Some(1),
        1000 => Some(2),
        2000 => Some(3),
        _ => None,
    }
}

fn divider_for(rate_hz: f64) -> u16 {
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
    offsets: [Option<[usize; 3]>; 3],
    adc12: Vec<usize>,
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

fn det3(m: &[[f64; 3]; 3]) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

fn inv3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let d = det3(m);
    if !d.is_finite() || d.abs() < 1e-9 {
        return None;
    }
    let c =
        |r0: usize, c0: usize, r1: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    Some([
        [c(1, 1, 2, 2) / d, -c(0, 1, 2, 2) / d, c(0, 1, 1, 2) / d],
        [-c(1, 0, 2, 2) / d, c(0, 0, 2, 2) / d, -c(0, 0, 1, 2) / d],
        [c(1, 0, 2, 1) / d, -c(0, 0, 2, 1) / d, c(0, 0, 1, 1) / d],
    ])
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

const ALIGN_KX: [[f64; 3]; 3] = [[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]];
const ALIGN_LSM303DLHC: [[f64; 3]; 3] = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];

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
        let rv = mat_vec(&self.alignment, value);
        [
            self.sensitivity[0] * rv[0] + self.offset[0],
            self.sensitivity[1] * rv[1] + self.offset[1],
            self.sensitivity[2] * rv[2] + self.offset[2],
        ]
    }
}

/// A calibration with its inverse precomputed.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Calibrator {
    /// (K R)⁻¹ = R⁻¹ K⁻¹.
    m: [[f64; 3]; 3],
    b: [f64; 3],
}

impl Calibrator {
    fn new(cal: InertialCalibration) -> Option<Self> {
        let mut kr = cal.alignment;
        for (i, row) in kr.iter_mut().enumerate() {
            for v in row.iter_mut() {
                *v *= cal.sensitivity[i];
            }
        }
        Some(Self {
            m: inv3(&kr)?,
            b: cal.offset,
        })
    }

    fn apply(&self, raw: [f64; 3]) -> [f64; 3] {
        mat_vec(
            &self.m,
            [raw[0] - self.b[0], raw[1] - self.b[1], raw[2] - self.b[2]],
        )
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

/// Frames a decoder skipped that are not damage.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ShimmerStats {
    /// Data packets decoded into samples.
    pub packets: u64,
    /// Acknowledgements (`FF`) seen.
    pub acks: u64,
    /// LogAndStream in-stream responses (`8A ...`) skipped.
    pub instream_responses: u64,
    /// Times a stalled stream was reconfigured.
    pub restarts: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    StopAck,
    Inquiry,
    Calibration(InertialSensor),
    StartAck,
}

impl Step {
    fn command(self) -> u8 {
        match self {
            Step::StopAck => STOP_STREAMING_COMMAND,
            Step::Inquiry => INQUIRY_COMMAND,
            Step::Calibration(s) => s.get_command(),
            Step::StartAck => START_STREAMING_COMMAND,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    /// Configured, `on_connect` not called yet.
    Connecting,
    /// Waiting for the answer to a command.
    Await(Step),
    Streaming,
    Failed(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TsCheck {
    /// No timestamp taken yet.
    NoRef,
    /// One period after the last one.
    Next,
    /// 2..=[`NEAR_PERIODS`] periods after the last one.
    Near,
    /// More periods after the last one, at most 60 s.
    Far,
    /// At or a few periods before the last one.
    Behind,
    Implausible,
}

/// Timestamp steps of up to this many periods are taken without looking
/// further ahead when in sync, and confirm a packet when resynchronising.
const NEAR_PERIODS: u32 = 16;

/// Whether `step` ticks is about a whole number (1..=`max_periods`) of
/// sample periods, within 1/8 period (at least 3 ticks).
fn whole_periods(step: u32, divider: u32, max_periods: u32) -> bool {
    if step == 0 || divider == 0 || step > MAX_GAP_TICKS {
        return false;
    }
    let k = (step + divider / 2) / divider;
    let tol = (divider / 8).max(3);
    (1..=max_periods).contains(&k) && step.abs_diff(k * divider) <= tol
}

fn ts_step(from: u32, to: u32) -> u32 {
    to.wrapping_sub(from) & TS_MASK
}

/// The device clock: 24-bit timestamps unwrapped into a monotonic counter.
#[derive(Debug, Clone)]
struct Clock {
    unwrapper: CounterUnwrapper,
    offset: i128,
    last_raw: Option<u32>,
    last_counter: u64,
    /// The stream restarted (new layout, new start): the next packet must
    /// be confirmed and is taken as a jump, so the counter stays monotonic.
    restarted: bool,
}

impl Clock {
    fn new() -> Self {
        Self {
            unwrapper: CounterUnwrapper::new(TIMESTAMP_BITS),
            offset: 0,
            last_raw: None,
            last_counter: 0,
            restarted: false,
        }
    }

    fn restart(&mut self) {
        self.restarted = self.last_raw.is_some();
    }

    fn check(&self, raw: u32, divider: u32) -> TsCheck {
        let Some(last) = self.last_raw.filter(|_| !self.restarted) else {
            return TsCheck::NoRef;
        };
        let step = ts_step(last, raw);
        if whole_periods(step, divider, 1) {
            TsCheck::Next
        } else if whole_periods(step, divider, NEAR_PERIODS) {
            TsCheck::Near
        } else if whole_periods(step, divider, u32::MAX) {
            TsCheck::Far
        } else if ts_step(raw, last) <= NEAR_PERIODS.saturating_mul(divider) + divider / 2 {
            TsCheck::Behind
        } else {
            TsCheck::Implausible
        }
    }

    /// Takes `raw` (checked `Near`, `Far` or `NoRef`); returns (counter,
    /// missing periods before it).
    fn accept(&mut self, raw: u32, divider: u32) -> (u64, u64) {
        if self.restarted {
            return self.jump(raw, divider);
        }
        let had_ref = self.last_raw.is_some();
        let (u, step) = self.unwrapper.push(u64::from(raw));
        let counter = (i128::from(u) + self.offset).clamp(0, i128::from(u64::MAX)) as u64;
        let missing = if had_ref && divider > 0 {
            ((step + u64::from(divider) / 2) / u64::from(divider)).saturating_sub(1)
        } else {
            0
        };
        self.last_raw = Some(raw);
        self.last_counter = counter;
        (counter, missing)
    }

    /// Takes a timestamp that does not follow the last one but that the
    /// next packet confirms (a long gap, a device restart, or a bad earlier
    /// reference): forward steps under half the range are followed as they
    /// are, otherwise the counter goes on one period after the last one.
    fn jump(&mut self, raw: u32, divider: u32) -> (u64, u64) {
        // A pause between a stop and a start is not missing samples.
        let restarted = std::mem::replace(&mut self.restarted, false);
        if let Some(last) = self.last_raw {
            let step = ts_step(last, raw);
            if step > 0 && step < (1 << (TIMESTAMP_BITS - 1)) {
                let (counter, missing) = self.accept(raw, divider);
                return (counter, if restarted { 0 } else { missing });
            }
            self.unwrapper = CounterUnwrapper::new(TIMESTAMP_BITS);
            self.offset = i128::from(self.last_counter) + i128::from(divider) - i128::from(raw);
            self.last_raw = None;
        }
        self.accept(raw, divider)
    }
}

fn is_frame_start(b: u8) -> bool {
    matches!(
        b,
        DATA_PACKET | ACK_COMMAND_PROCESSED | INSTREAM_CMD_RESPONSE
    )
}

fn is_response_code(b: u8) -> bool {
    matches!(
        b,
        INQUIRY_RESPONSE
            | SAMPLING_RATE_RESPONSE
            | CONFIG_SETUP_BYTES_RESPONSE
            | A_ACCEL_CALIBRATION_RESPONSE
            | GYRO_CALIBRATION_RESPONSE
            | MAG_CALIBRATION_RESPONSE
            | WR_ACCEL_CALIBRATION_RESPONSE
            | ALL_CALIBRATION_RESPONSE
            | FW_VERSION_RESPONSE
    )
}

enum Parsed {
    Need,
    Done(usize),
    Bad,
}

fn u16_le(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes([*b.get(at)?, *b.get(at + 1)?]))
}

fn i16_le(b: &[u8], at: usize) -> Option<i16> {
    Some(i16::from_le_bytes([*b.get(at)?, *b.get(at + 1)?]))
}

fn i16_be(b: &[u8], at: usize) -> Option<i16> {
    Some(i16::from_be_bytes([*b.get(at)?, *b.get(at + 1)?]))
}

fn ts_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes([
        *b.get(at)?,
        *b.get(at + 1)?,
        *b.get(at + 2)?,
        0,
    ]))
}

fn read3(b: &[u8], at: [usize; 3], f: fn(&[u8], usize) -> Option<f64>) -> Option<[f64; 3]> {
    Some([f(b, at[0])?, f(b, at[1])?, f(b, at[2])?])
}

/// The host side of the Shimmer3 LogAndStream protocol.
#[derive(Debug, Clone)]
pub struct ShimmerDecoder {
    settings: ShimmerSettings,
    phase: Phase,
    buf: Vec<u8>,
    layout: Option<ShimmerLayout>,
    device_cal: [Option<InertialCalibration>; 3],
    active: [Option<(Calibrator, ActiveCalibration)>; 3],
    clock: Clock,
    in_sync: bool,
    prev_ack: bool,
    corrupt_pending: bool,
    rejections: Rejections,
    stats: ShimmerStats,
    attempts: u32,
    idle_mark: f64,
    garbage_since_progress: usize,
    cal_unanswered: [bool; 3],
    bytes_seen: u64,
}

impl ShimmerDecoder {
    /// A decoder with `settings`, checked.
    pub fn new(settings: ShimmerSettings) -> Result<Self, ShimmerSettingsError> {
        let wr = wide_range_code(settings.wide_range_g)
            .ok_or(ShimmerSettingsError::BadWideRange(settings.wide_range_g))?;
        let gy = gyro_code(settings.gyro_dps)
            .ok_or(ShimmerSettingsError::BadGyroRange(settings.gyro_dps))?;
        if !(settings.timeout_s > 0.0 && settings.timeout_s.is_finite()) {
            return Err(ShimmerSettingsError::BadTimeout(settings.timeout_s));
        }
        if let Some(r) = settings.rate_hz {
            if !(r > 0.0 && r <= TICKS_PER_SECOND) {
                return Err(ShimmerSettingsError::BadRate(r));
            }
        }
        let mut layout = None;
        if let Some(ch) = &settings.channels {
            if ch.len() > MAX_CHANNELS {
                return Err(ShimmerSettingsError::TooManyChannels(ch.len()));
            }
            if let Some(&bad) = ch.iter().find(|c| channel_size(**c).is_none()) {
                return Err(ShimmerSettingsError::UnknownChannel(bad));
            }
            let rate = settings
                .rate_hz
                .ok_or(ShimmerSettingsError::ChannelsWithoutRate)?;
            layout = Some(ShimmerLayout::new(
                divider_for(rate),
                [wr << 2, 0, gy, 0],
                ch,
            ));
        }
        let phase = if settings.configure {
            Phase::Connecting
        } else {
            Phase::Streaming
        };
        let mut d = Self {
            settings,
            phase,
            buf: Vec::new(),
            layout: None,
            device_cal: [None; 3],
            active: [None; 3],
            clock: Clock::new(),
            in_sync: true,
            prev_ack: false,
            corrupt_pending: false,
            rejections: Rejections::default(),
            stats: ShimmerStats::default(),
            attempts: 0,
            idle_mark: 0.0,
            garbage_since_progress: 0,
            cal_unanswered: [false; 3],
            bytes_seen: 0,
        };
        d.layout = layout;
        d.recompute_calibration();
        Ok(d)
    }

    /// The packet layout in use, once known.
    pub fn layout(&self) -> Option<&ShimmerLayout> {
        self.layout.as_ref()
    }

    /// The calibration applied to `sensor` (`None` before the layout is
    /// known or when the packet lacks the sensor).
    pub fn calibration(&self, sensor: InertialSensor) -> Option<ActiveCalibration> {
        self.active[sensor.index()].map(|(_, a)| a)
    }

    /// Skipped non-damage frames and decoded packets.
    pub fn stats(&self) -> &ShimmerStats {
        &self.stats
    }

    /// End of input (a capture file): decodes a final complete packet
    /// without waiting for the byte after it, and counts a truncated tail.
    pub fn finish(&mut self, out: &mut Vec<DeviceSample>) {
        let mut sink = Vec::new();
        self.parse(out, &mut sink, true);
    }

    fn recompute_calibration(&mut self) {
        let (wr_g, gyro_dps) = match &self.layout {
            Some(l) => (l.wide_range_g(), l.gyro_dps()),
            None => (self.settings.wide_range_g, self.settings.gyro_dps),
        };
        for s in InertialSensor::ALL {
            let i = s.index();
            let present = self.layout.as_ref().is_some_and(|l| l.has(s));
            if !present {
                self.active[i] = None;
                continue;
            }
            let device = self.device_cal[i].and_then(|c| Calibrator::new(c).map(|k| (k, c)));
            self.active[i] = match device {
                Some((k, c)) => Some((
                    k,
                    ActiveCalibration {
                        calibration: c,
                        source: CalibrationSource::Device,
                    },
                )),
                None => {
                    let c = InertialCalibration::nominal(
                        s,
                        self.settings.low_noise_chip,
                        wr_g,
                        gyro_dps,
                    );
                    Calibrator::new(c).map(|k| {
                        (
                            k,
                            ActiveCalibration {
                                calibration: c,
                                source: CalibrationSource::Nominal,
                            },
                        )
                    })
                }
            };
        }
    }

    fn needed_calibrations(&self) -> Vec<InertialSensor> {
        InertialSensor::ALL
            .into_iter()
            .filter(|s| self.layout.as_ref().is_some_and(|l| l.has(*s)))
            .collect()
    }

    fn enter(&mut self, step: Step, to_device: &mut Vec<u8>) {
        self.phase = Phase::Await(step);
        self.attempts = 1;
        self.garbage_since_progress = 0;
        to_device.push(step.command());
    }

    fn after_inquiry_or_cal(&mut self, done: Option<InertialSensor>, to_device: &mut Vec<u8>) {
        let needed = self.needed_calibrations();
        let next = match done {
            None => needed.first().copied(),
            Some(d) => needed.iter().skip_while(|s| **s != d).nth(1).copied(),
        };
        match next {
            Some(s) => self.enter(Step::Calibration(s), to_device),
            None => self.enter(Step::StartAck, to_device),
        }
    }

    fn on_ack(&mut self, to_device: &mut Vec<u8>) {
        match self.phase {
            Phase::Await(Step::StopAck) => {
                self.garbage_since_progress = 0;
                // Whatever was buffered belonged to the stopped stream.
                self.enter(Step::Inquiry, to_device);
            }
            Phase::Await(Step::StartAck) => {
                self.phase = Phase::Streaming;
                self.in_sync = true;
                self.clock.restart();
                self.garbage_since_progress = 0;
            }
            // A passive decoder cannot tell a start from other commands: any
            // acknowledgement may be a restart, whose pause is not a loss.
            _ if !self.settings.configure => self.clock.restart(),
            _ => {}
        }
    }

    fn on_layout(&mut self, layout: ShimmerLayout, to_device: &mut Vec<u8>) {
        if self.layout.as_ref() != Some(&layout) {
            self.layout = Some(layout);
            self.clock.restart();
            self.in_sync = true;
        }
        self.recompute_calibration();
        if self.phase == Phase::Await(Step::Inquiry) {
            self.after_inquiry_or_cal(None, to_device);
        }
    }

    fn on_calibration(&mut self, sensor: InertialSensor, block: &[u8], to_device: &mut Vec<u8>) {
        let i = sensor.index();
        self.device_cal[i] = InertialCalibration::from_block(block, sensor.sensitivity_scale());
        self.cal_unanswered[i] = false;
        self.recompute_calibration();
        if self.phase == Phase::Await(Step::Calibration(sensor)) {
            self.after_inquiry_or_cal(Some(sensor), to_device);
        }
    }

    fn garbage(&mut self, n: usize) {
        self.rejections.add("garbage_bytes", n as u64);
        self.garbage_since_progress = self.garbage_since_progress.saturating_add(n);
        self.corrupt_pending = true;
        if self.layout.is_some() && self.in_sync && self.phase == Phase::Streaming {
            self.in_sync = false;
            self.rejections.count("resync");
        }
    }

    fn failed_message(&self, step: Step) -> String {
        let what = match step {
            Step::StopAck => "the stop-streaming command (0x20)",
            Step::Inquiry => "the inquiry (0x01)",
            Step::StartAck => "the start-streaming command (0x07)",
            Step::Calibration(_) => "a calibration request",
        };
        let garbage = if self.rejections.get("garbage_bytes") > 0 {
            format!(
                " ({} bytes arrived that were not Shimmer responses)",
                self.rejections.get("garbage_bytes")
            )
        } else {
            String::new()
        };
        format!(
            "Shimmer3 did not answer {what} after {} attempts{garbage}: check that the unit is on, \
             charged, paired with this host and not connected to another one, that the port is its \
             Bluetooth serial (SPP/rfcomm) port, that the baud rate is the firmware's (115200 by \
             default) and that it runs LogAndStream firmware",
            self.attempts
        )
    }

    fn timeout(&mut self, to_device: &mut Vec<u8>) {
        let Phase::Await(step) = self.phase else {
            return;
        };
        self.garbage_since_progress = 0;
        if self.attempts <= self.settings.retries {
            self.attempts += 1;
            to_device.push(step.command());
            return;
        }
        match step {
            Step::Calibration(s) => {
                self.cal_unanswered[s.index()] = true;
                self.after_inquiry_or_cal(Some(s), to_device);
            }
            _ => self.phase = Phase::Failed(self.failed_message(step)),
        }
    }

    fn instream_len(rest: &[u8]) -> Parsed {
        let Some(&sub) = rest.get(1) else {
            return Parsed::Need;
        };
        match sub {
            STATUS_RESPONSE => Parsed::Done(3),
            VBATT_RESPONSE => Parsed::Done(5),
            DIR_RESPONSE => match rest.get(2) {
                Some(&n) => Parsed::Done(3 + usize::from(n)),
                None => Parsed::Need,
            },
            _ => Parsed::Bad,
        }
    }

    fn response(&mut self, rest: &[u8], to_device: &mut Vec<u8>) -> Parsed {
        let Some(&code) = rest.first() else {
            return Parsed::Need;
        };
        let need = |n: usize| rest.len() < n;
        match code {
            INQUIRY_RESPONSE => {
                if need(9) {
                    return Parsed::Need;
                }
                let n = usize::from(rest.get(7).copied().unwrap_or(0));
                if n > MAX_CHANNELS {
                    return Parsed::Bad;
                }
                let total = 9 + n;
                let (Some(divider), Some(cfg), Some(ids)) =
                    (u16_le(rest, 1), rest.get(3..7), rest.get(9..total))
                else {
                    return Parsed::Need;
                };
                let mut seen = [false; 256];
                for &id in ids {
                    if std::mem::replace(&mut seen[usize::from(id)], true) {
                        return Parsed::Bad;
                    }
                }
                if divider == 0 {
                    return Parsed::Bad;
                }
                let Ok(cfg) = <[u8; 4]>::try_from(cfg) else {
                    return Parsed::Bad;
                };
                self.on_layout(ShimmerLayout::new(divider, cfg, ids), to_device);
                Parsed::Done(total)
            }
            A_ACCEL_CALIBRATION_RESPONSE
            | GYRO_CALIBRATION_RESPONSE
            | WR_ACCEL_CALIBRATION_RESPONSE => {
                let Some(block) = rest.get(1..1 + CALIBRATION_BLOCK_LEN) else {
                    return Parsed::Need;
                };
                let sensor = match code {
                    A_ACCEL_CALIBRATION_RESPONSE => InertialSensor::LowNoiseAccel,
                    GYRO_CALIBRATION_RESPONSE => InertialSensor::Gyro,
                    _ => InertialSensor::WideRangeAccel,
                };
                self.on_calibration(sensor, block, to_device);
                Parsed::Done(1 + CALIBRATION_BLOCK_LEN)
            }
            MAG_CALIBRATION_RESPONSE => {
                if need(1 + CALIBRATION_BLOCK_LEN) {
                    Parsed::Need
                } else {
                    Parsed::Done(1 + CALIBRATION_BLOCK_LEN)
                }
            }
            ALL_CALIBRATION_RESPONSE => {
                let total = 1 + 4 * CALIBRATION_BLOCK_LEN;
                let Some(all) = rest.get(1..total) else {
                    return Parsed::Need;
                };
                // Order: low-noise accel, gyro, mag, wide-range accel.
                let block =
                    |i: usize| all.get(i * CALIBRATION_BLOCK_LEN..(i + 1) * CALIBRATION_BLOCK_LEN);
                for (s, i) in [
                    (InertialSensor::LowNoiseAccel, 0),
                    (InertialSensor::Gyro, 1),
                    (InertialSensor::WideRangeAccel, 3),
                ] {
                    if let Some(b) = block(i) {
                        self.device_cal[s.index()] =
                            InertialCalibration::from_block(b, s.sensitivity_scale());
                    }
                }
                self.recompute_calibration();
                if let Phase::Await(Step::Calibration(_)) = self.phase {
                    self.enter(Step::StartAck, to_device);
                }
                Parsed::Done(total)
            }
            SAMPLING_RATE_RESPONSE => {
                if need(3) {
                    Parsed::Need
                } else {
                    Parsed::Done(3)
                }
            }
            CONFIG_SETUP_BYTES_RESPONSE => {
                if need(5) {
                    Parsed::Need
                } else {
                    Parsed::Done(5)
                }
            }
            FW_VERSION_RESPONSE => {
                if need(7) {
                    Parsed::Need
                } else {
                    Parsed::Done(7)
                }
            }
            _ => Parsed::Bad,
        }
    }

    /// One data packet at the start of `rest` (which starts with `00`):
    /// the bytes consumed, or `None` to wait for more input.
    fn data(&mut self, rest: &[u8], at_end: bool, out: &mut Vec<DeviceSample>) -> Option<usize> {
        let layout = self.layout.as_ref()?;
        let len = layout.packet_len;
        let divider = u32::from(layout.divider);
        let Some(pkt) = rest.get(..len) else {
            if at_end {
                self.rejections.add("truncated", rest.len() as u64);
                self.corrupt_pending = true;
                return Some(rest.len());
            }
            return None;
        };
        let adc_ok = layout
            .adc12
            .iter()
            .all(|&at| u16_le(pkt, at).is_some_and(|v| v <= 4095));
        let ts = ts_at(pkt, 1)?;
        let check = self.clock.check(ts, divider);
        let in_sync = self.in_sync;
        // In sync, a packet one period after the last one is taken as soon
        // as it is complete.
        if in_sync && check == TsCheck::Next {
            if adc_ok {
                self.take(pkt, ts, divider, false, out);
            } else {
                self.rejections.count("adc_range");
                self.corrupt_pending = true;
            }
            return Some(len);
        }
        // Otherwise the next bytes decide: the byte after the packet must
        // start a frame, and a following data packet's timestamp must come
        // a few periods after this one ("confirmed"). Waiting for them does
        // not depend on how the input is chunked; at the end of a capture
        // there is nothing to wait for.
        let next = match rest.get(len) {
            Some(b) => Some(*b),
            None if at_end => None,
            None => return None,
        };
        let successor = match next {
            Some(DATA_PACKET) => match ts_at(rest, len + 1) {
                Some(t) => Some(t),
                None if at_end => None,
                None => return None,
            },
            _ => None,
        };
        if !next.is_none_or(is_frame_start) || !adc_ok {
            self.garbage(1);
            return Some(1);
        }
        let confirmed =
            successor.is_some_and(|t2| whole_periods(ts_step(ts, t2), divider, NEAR_PERIODS));
        let unconfirmable = successor.is_none();
        let follows_last = |c: TsCheck| matches!(c, TsCheck::Next | TsCheck::Near);
        let damaged_ts =
            in_sync && successor.is_some_and(|t2| follows_last(self.clock.check(t2, divider)));
        match check {
            TsCheck::NoRef | TsCheck::Next | TsCheck::Near | TsCheck::Far
                if confirmed || (unconfirmable && (in_sync || (at_end && follows_last(check)))) =>
            {
                self.take(pkt, ts, divider, false, out);
                Some(len)
            }
            TsCheck::Implausible if confirmed => {
                self.take(pkt, ts, divider, true, out);
                Some(len)
            }
            // Framing holds (the next packet follows the last good one): this
            // packet's timestamp is damaged.
            TsCheck::Behind | TsCheck::Implausible | TsCheck::Near | TsCheck::Far if damaged_ts => {
                self.rejections.count("timestamp");
                self.corrupt_pending = true;
                Some(len)
            }
            _ => {
                self.garbage(1);
                Some(1)
            }
        }
    }

    fn take(&mut self, pkt: &[u8], ts: u32, divider: u32, jump: bool, out: &mut Vec<DeviceSample>) {
        let (counter, missing) = if jump {
            self.clock.jump(ts, divider)
        } else {
            self.clock.accept(ts, divider)
        };
        let sample = self.sample(pkt, counter, missing);
        self.in_sync = true;
        self.corrupt_pending = false;
        self.garbage_since_progress = 0;
        self.stats.packets += 1;
        out.push(sample);
    }

    fn sample(&self, pkt: &[u8], counter: u64, missing: u64) -> DeviceSample {
        let calibrated = |s: InertialSensor| -> Option<[f64; 3]> {
            let at = self.layout.as_ref()?.offsets[s.index()]?;
            let (k, _) = self.active[s.index()]?;
            let raw = match s {
                InertialSensor::LowNoiseAccel => {
                    read3(pkt, at, |b, i| u16_le(b, i).map(f64::from))?
                }
                InertialSensor::WideRangeAccel => {
                    read3(pkt, at, |b, i| i16_le(b, i).map(f64::from))?
                }
                InertialSensor::Gyro => read3(pkt, at, |b, i| i16_be(b, i).map(f64::from))?,
            };
            Some(k.apply(raw))
        };
        let ln = calibrated(InertialSensor::LowNoiseAccel);
        let wr = calibrated(InertialSensor::WideRangeAccel);
        let acc = match self.settings.accel {
            Some(AccelChoice::WideRange) => wr.or(ln),
            _ => ln.or(wr),
        };
        let gyr = calibrated(InertialSensor::Gyro).map(|g| g.map(f64::to_radians));
        DeviceSample {
            counter,
            device_time_s: Some(counter as f64 / TICKS_PER_SECOND),
            acc,
            gyr,
            temperature_c: None,
            missing_before: missing,
            corrupt_before: self.corrupt_pending,
        }
    }

    fn next_frame(
        &mut self,
        rest: &[u8],
        at_end: bool,
        out: &mut Vec<DeviceSample>,
        to_device: &mut Vec<u8>,
    ) -> Option<usize> {
        let first = *rest.first()?;
        if first == DATA_PACKET && self.layout.is_some() {
            let n = self.data(rest, at_end, out);
            if n.is_some() {
                self.prev_ack = false;
            }
            return n;
        }
        // While resynchronising on a known layout only a data packet that
        // passes the checks restores sync: FF and 8A are common data bytes.
        let resyncing = self.layout.is_some() && !self.in_sync && self.phase == Phase::Streaming;
        if !resyncing {
            if first == ACK_COMMAND_PROCESSED {
                self.prev_ack = true;
                self.stats.acks += 1;
                self.on_ack(to_device);
                return Some(1);
            }
            if first == INSTREAM_CMD_RESPONSE {
                match Self::instream_len(rest) {
                    Parsed::Need if !at_end => return None,
                    Parsed::Done(n) if n <= rest.len() => {
                        self.prev_ack = false;
                        self.stats.instream_responses += 1;
                        return Some(n);
                    }
                    Parsed::Done(_) if !at_end => return None,
                    _ => {}
                }
            } else if self.prev_ack && is_response_code(first) {
                match self.response(rest, to_device) {
                    Parsed::Need if !at_end => return None,
                    Parsed::Done(n) => {
                        self.prev_ack = false;
                        self.garbage_since_progress = 0;
                        return Some(n);
                    }
                    Parsed::Bad => self.rejections.count("bad_response"),
                    Parsed::Need => {}
                }
            }
        }
        self.prev_ack = false;
        self.garbage(1);
        Some(1)
    }

    fn parse(&mut self, out: &mut Vec<DeviceSample>, to_device: &mut Vec<u8>, at_end: bool) {
        let buf = std::mem::take(&mut self.buf);
        let mut pos = 0usize;
        while let Some(rest) = buf.get(pos..) {
            if rest.is_empty() {
                break;
            }
            match self.next_frame(rest, at_end, out, to_device) {
                Some(n) => pos += n.max(1),
                None => break,
            }
        }
        let mut buf = buf;
        buf.drain(..pos.min(buf.len()));
        self.buf = buf;
    }

    fn advice_parts(&self) -> Vec<String> {
        let mut parts = Vec::new();
        match &self.layout {
            None => {
                if !self.settings.configure && self.bytes_seen > 0 {
                    parts.push(
                        "no inquiry response (FF 02 ...) in the stream and no `channels` set: capture \
                         from the moment the host connects, or give `channels` and `rate_hz`"
                            .to_string(),
                    );
                }
            }
            Some(l) => {
                let ln = l.has(InertialSensor::LowNoiseAccel);
                let wr = l.has(InertialSensor::WideRangeAccel);
                if !ln && !wr {
                    parts.push(format!(
                        "the Shimmer's inquiry lists no accelerometer (channels {:02x?}): enable the \
                         low-noise accelerometer (sensor bitfield byte 0 bit 0x80, \"Low Noise \
                         Accelerometer\" in Consensys) or the wide-range accelerometer (byte 1 bit \
                         0x10){}",
                        l.channels,
                        if l.has(InertialSensor::Gyro) {
                            ""
                        } else {
                            ", and the gyroscope (byte 0 bit 0x40) for rate of turn"
                        }
                    ));
                } else {
                    match self.settings.accel {
                        Some(AccelChoice::WideRange) if !wr => parts.push(
                            "`accel = \"wide_range\"` but the wide-range accelerometer is not enabled \
                             (sensor bitfield byte 1 bit 0x10): using the low-noise one"
                                .to_string(),
                        ),
                        Some(AccelChoice::LowNoise) if !ln => parts.push(
                            "`accel = \"low_noise\"` but the low-noise accelerometer is not enabled \
                             (sensor bitfield byte 0 bit 0x80): using the wide-range one"
                                .to_string(),
                        ),
                        _ => {}
                    }
                }
                if !l.unknown_channels.is_empty() {
                    parts.push(format!(
                        "channel ids {:02x?} are unknown to this decoder and assumed 2 bytes wide; if \
                         packets are rejected, disable those sensors",
                        l.unknown_channels
                    ));
                }
                let nominal: Vec<String> = InertialSensor::ALL
                    .into_iter()
                    .filter(|s| {
                        self.active[s.index()]
                            .is_some_and(|(_, a)| a.source == CalibrationSource::Nominal)
                    })
                    .map(|s| {
                        if self.cal_unanswered[s.index()] {
                            format!("{} (request unanswered)", s.name())
                        } else {
                            s.name().to_string()
                        }
                    })
                    .collect();
                if !nominal.is_empty()
                    && self.phase == Phase::Streaming
                    && (self.settings.configure || self.stats.packets > 0)
                {
                    parts.push(format!(
                        "no stored calibration for the {}: Shimmer's nominal values are used (a few \
                         percent off); calibrate the unit with Consensys",
                        nominal.join(", ")
                    ));
                }
            }
        }
        let garbage = self.rejections.get("garbage_bytes");
        if garbage > 256 && garbage.saturating_mul(4) > self.bytes_seen {
            parts.push(format!(
                "{garbage} of {} bytes were not Shimmer frames: check the baud rate and that the unit \
                 runs LogAndStream (BtStream's 2-byte timestamps are not supported)",
                self.bytes_seen
            ));
        }
        parts
    }
}

impl Protocol for ShimmerDecoder {
    fn name(&self) -> &'static str {
        "shimmer"
    }

    fn finish(&mut self, out: &mut Vec<DeviceSample>) {
        ShimmerDecoder::finish(self, out);
    }

    fn on_connect(&mut self, to_device: &mut Vec<u8>) {
        self.buf.clear();
        self.clock = Clock::new();
        self.in_sync = true;
        self.prev_ack = false;
        self.idle_mark = 0.0;
        self.corrupt_pending = false;
        if self.settings.configure {
            self.layout = None;
            self.device_cal = [None; 3];
            self.cal_unanswered = [false; 3];
            self.recompute_calibration();
            self.enter(Step::StopAck, to_device);
        } else {
            self.phase = Phase::Streaming;
        }
    }

    fn push(&mut self, bytes: &[u8], out: &mut Vec<DeviceSample>, to_device: &mut Vec<u8>) {
        if bytes.is_empty() {
            return;
        }
        self.idle_mark = 0.0;
        self.bytes_seen = self.bytes_seen.saturating_add(bytes.len() as u64);
        self.buf.extend_from_slice(bytes);
        self.parse(out, to_device, false);
        if matches!(self.phase, Phase::Await(_)) && self.garbage_since_progress > GARBAGE_BUDGET {
            self.timeout(to_device);
        }
    }

    fn on_idle(&mut self, idle_s: f64, to_device: &mut Vec<u8>) {
        if !(idle_s.is_finite() && idle_s >= 0.0) {
            return;
        }
        let elapsed = if idle_s > self.idle_mark {
            idle_s - self.idle_mark
        } else {
            idle_s
        };
        match self.phase {
            Phase::Await(_) if elapsed >= self.settings.timeout_s => {
                self.idle_mark = idle_s;
                self.timeout(to_device);
            }
            Phase::Streaming if self.settings.configure && elapsed >= STALL_S => {
                self.idle_mark = idle_s;
                self.stats.restarts += 1;
                self.buf.clear();
                self.enter(Step::StopAck, to_device);
            }
            _ => {}
        }
    }

    fn state(&self) -> LinkState {
        match &self.phase {
            Phase::Connecting | Phase::Await(_) => LinkState::Configuring,
            Phase::Streaming => LinkState::Streaming,
            Phase::Failed(m) => LinkState::Failed(m.clone()),
        }
    }

    fn rejections(&self) -> &Rejections {
        &self.rejections
    }

    fn rate_hz(&self) -> Option<f64> {
        self.layout.as_ref().map(ShimmerLayout::rate_hz)
    }

    fn advice(&self) -> Option<String> {
        let parts = self.advice_parts();
        if parts.is_empty() {
            None
        } else {
            Some(parts.join("; "))
        }
    }
}

/// What [`decode_capture`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct ShimmerCapture {
    /// Decoded samples in stream order.
    pub samples: Vec<DeviceSample>,
    /// Rejected bytes and packets by reason.
    pub rejections: Rejections,
    /// Skipped non-damage frames.
    pub stats: ShimmerStats,
    /// The layout used (from the capture's inquiry response or the settings).
    pub layout: Option<ShimmerLayout>,
    /// Nominal sample rate, Hz, when the layout is known.
    pub rate_hz: Option<f64>,
    /// What to fix, as [`Protocol::advice`].
    pub advice: Option<String>,
}

/// Decodes a captured device-to-host byte stream (for `incline decode
/// --protocol shimmer FILE`).
///
/// The file must hold the bytes the Shimmer sent, from the moment the host
/// connected: then it starts with the acknowledged inquiry response (`FF
/// 02 ...`) and calibration responses (`FF 12 ...`, `FF 15 ...`, `FF 1B
/// ...`) that define the layout and calibration, followed by `FF` (start
/// acknowledged) and data packets. A capture that starts mid-stream needs
/// `channels` and `rate_hz` in `settings` (and then uses the nominal
/// calibration). Host-to-device bytes must not be mixed in. `configure` is
/// ignored (nothing is sent).
pub fn decode_capture(
    bytes: &[u8],
    settings: &ShimmerSettings,
) -> Result<ShimmerCapture, ShimmerSettingsError> {
    let mut s = settings.clone();
    s.configure = false;
    let mut d = ShimmerDecoder::new(s)?;
    let mut samples = Vec::new();
    let mut sink = Vec::new();
    d.on_connect(&mut sink);
    d.push(bytes, &mut samples, &mut sink);
    d.finish(&mut samples);
    Ok(ShimmerCapture {
        samples,
        rejections: d.rejections.clone(),
        stats: d.stats.clone(),
        layout: d.layout.clone(),
        rate_hz: d.rate_hz(),
        advice: d.advice(),
    })
}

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

    fn config_bytes(&self) -> [u8; 4] {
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

    fn command(&mut self, cmd: u8, args: &[u8], to_host: &mut Vec<u8>) {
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
fn command_args(cmd: u8) -> usize {
    match cmd {
        SET_SAMPLING_RATE_COMMAND => 2,
        SET_SENSORS_COMMAND => 3,
        _ => 0,
    }
}

/// Commands the emulator answers (others are ignored, as the firmware does
/// with codes it does not know).
fn known_command(cmd: u8) -> bool {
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Runs the exchange in memory; returns the device-to-host transcript.
    fn connect(host: &mut ShimmerDecoder, dev: &mut ShimmerDevice) -> Vec<u8> {
        let mut to_dev = Vec::new();
        host.on_connect(&mut to_dev);
        let mut transcript = Vec::new();
        let mut out = Vec::new();
        for _ in 0..50 {
            if to_dev.is_empty() {
                break;
            }
            let mut to_host = Vec::new();
            dev.on_host_bytes(&to_dev, &mut to_host);
            to_dev.clear();
            transcript.extend_from_slice(&to_host);
            host.push(&to_host, &mut out, &mut to_dev);
        }
        assert!(out.is_empty(), "no samples before streaming");
        transcript
    }

    fn motion(i: usize) -> ([f64; 3], [f64; 3]) {
        let t = i as f64 * 0.05;
        (
            [
                3.0 * t.sin(),
                -2.0 + 4.0 * (0.7 * t).cos(),
                9.81 * (0.3 * t).cos(),
            ],
            [
                0.5 * (1.3 * t).sin(),
                -0.8 * (0.4 * t).cos(),
                1.2 * (0.9 * t).sin(),
            ],
        )
    }

    /// Half a count through R⁻¹ K⁻¹, per output axis (plus rounding slack).
    fn half_count(host: &ShimmerDecoder, s: InertialSensor) -> [f64; 3] {
        let a = host.calibration(s).expect("calibrated");
        let k = Calibrator::new(a.calibration).expect("invertible");
        k.m.map(|row| 0.5 * row.iter().map(|v| v.abs()).sum::<f64>() + 1e-9)
    }

    fn within(a: [f64; 3], b: [f64; 3], tol: [f64; 3]) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() <= tol[i])
    }

    fn streaming_pair(
        config: ShimmerDeviceConfig,
        settings: ShimmerSettings,
    ) -> (ShimmerDecoder, ShimmerDevice, Vec<u8>) {
        let mut dev = ShimmerDevice::new(config);
        let mut host = ShimmerDecoder::new(settings).expect("settings");
        let transcript = connect(&mut host, &mut dev);
        assert_eq!(host.state(), LinkState::Streaming);
        assert!(dev.is_streaming());
        (host, dev, transcript)
    }

    #[test]
    fn exchange_streams_and_round_trips_the_calibration() {
        let (mut host, mut dev, transcript) =
            streaming_pair(ShimmerDeviceConfig::default(), ShimmerSettings::default());
        // Stop, inquiry, two calibrations (no wide-range accel), start.
        assert_eq!(
            transcript.get(..3),
            Some(&[0xFF, 0xFF, INQUIRY_RESPONSE][..])
        );
        assert_eq!(transcript.last(), Some(&ACK_COMMAND_PROCESSED));
        assert_eq!(host.rate_hz(), Some(51.2));
        assert_eq!(
            host.calibration(InertialSensor::LowNoiseAccel)
                .map(|a| a.source),
            Some(CalibrationSource::Device)
        );
        assert_eq!(
            host.calibration(InertialSensor::Gyro).map(|a| a.source),
            Some(CalibrationSource::Device)
        );
        assert!(host.calibration(InertialSensor::WideRangeAccel).is_none());
        assert_eq!(host.advice(), None);
        let mut bytes = Vec::new();
        let n = 500;
        for i in 0..n {
            let (a, g) = motion(i);
            dev.encode_sample(a, Some(g), &mut bytes);
        }
        let (mut out, mut to_dev) = (Vec::new(), Vec::new());
        host.push(&bytes, &mut out, &mut to_dev);
        assert!(to_dev.is_empty());
        assert_eq!(out.len(), n);
        let ta = half_count(&host, InertialSensor::LowNoiseAccel);
        let tg = half_count(&host, InertialSensor::Gyro).map(f64::to_radians);
        for (i, s) in out.iter().enumerate() {
            let (a, g) = motion(i);
            assert!(
                within(s.acc.expect("acc"), a, ta),
                "{i}: {:?} vs {a:?}",
                s.acc
            );
            assert!(
                within(s.gyr.expect("gyr"), g, tg),
                "{i}: {:?} vs {g:?}",
                s.gyr
            );
            assert_eq!(s.counter, 12_345 + 640 * i as u64);
            assert_eq!(s.missing_before, 0);
            assert!(!s.corrupt_before);
        }
        assert_eq!(host.rejections().total(), 0);
        assert_eq!(host.stats().packets, n as u64);
    }

    #[test]
    fn stop_ack_after_packets_and_stall_restart() {
        let (mut host, mut dev, _) =
            streaming_pair(ShimmerDeviceConfig::default(), ShimmerSettings::default());
        let mut bytes = Vec::new();
        for i in 0..10 {
            dev.encode_sample(motion(i).0, Some(motion(i).1), &mut bytes);
        }
        // LogAndStream appends the stop acknowledgement to the last packet.
        dev.on_host_bytes(&[STOP_STREAMING_COMMAND], &mut bytes);
        assert!(!dev.is_streaming());
        let (mut out, mut to_dev) = (Vec::new(), Vec::new());
        host.push(&bytes, &mut out, &mut to_dev);
        assert_eq!(out.len(), 10);
        assert_eq!(host.rejections().total(), 0);
        // Silence: after 5 s the exchange starts again and streams again.
        host.on_idle(2.0, &mut to_dev);
        assert!(to_dev.is_empty());
        host.on_idle(5.0, &mut to_dev);
        assert_eq!(to_dev, [STOP_STREAMING_COMMAND]);
        assert_eq!(host.state(), LinkState::Configuring);
        for _ in 0..10 {
            let mut to_host = Vec::new();
            dev.on_host_bytes(&to_dev, &mut to_host);
            to_dev.clear();
            host.push(&to_host, &mut out, &mut to_dev);
        }
        assert_eq!(host.state(), LinkState::Streaming);
        assert_eq!(host.stats().restarts, 1);
    }

    #[test]
    fn restart_keeps_the_counter_monotonic() {
        let (mut bytes, mut dev) = messy_transcript();
        // Stop and start again after a pause: no samples missing.
        dev.on_host_bytes(&[STOP_STREAMING_COMMAND], &mut bytes);
        dev.skip_samples(100);
        dev.on_host_bytes(&[START_STREAMING_COMMAND], &mut bytes);
        for i in 0..5 {
            dev.encode_sample(motion(i).0, None, &mut bytes);
        }
        // A unit whose clock is behind (another session) started in the same capture.
        let mut other = ShimmerDevice::new(ShimmerDeviceConfig {
            initial_timestamp: 100,
            ..ShimmerDeviceConfig::default()
        });
        other.on_host_bytes(&[INQUIRY_COMMAND, START_STREAMING_COMMAND], &mut bytes);
        for i in 0..5 {
            other.encode_sample(motion(i).0, None, &mut bytes);
        }
        let cap = decode_capture(&bytes, &ShimmerSettings::default()).expect("capture");
        let s = &cap.samples;
        assert!(s.len() > 400);
        for w in s.windows(2) {
            assert!(w[1].counter > w[0].counter);
        }
        let tail = &s[s.len() - 10..];
        assert!(tail.iter().all(|x| x.missing_before == 0), "{tail:?}");
        assert_eq!(tail[5].counter - tail[4].counter, 640);
    }

    #[test]
    fn wide_range_accel_and_accel_choice() {
        let config = ShimmerDeviceConfig {
            sensors: ShimmerSensors {
                wide_range_accel: true,
                ..ShimmerSensors::default()
            },
            wide_range_g: 4,
            gyro_dps: 2000,
            rate_hz: 102.4,
            ..ShimmerDeviceConfig::default()
        };
        let settings = ShimmerSettings {
            accel: Some(AccelChoice::WideRange),
            ..ShimmerSettings::default()
        };
        let (mut host, mut dev, _) = streaming_pair(config, settings);
        assert_eq!(
            host.layout()
                .map(|l| (l.wide_range_g(), l.gyro_dps(), l.divider)),
            Some((4, 2000, 320))
        );
        assert_eq!(
            host.calibration(InertialSensor::WideRangeAccel)
                .map(|a| a.source),
            Some(CalibrationSource::Device)
        );
        let mut bytes = Vec::new();
        for i in 0..50 {
            let (a, g) = motion(i);
            dev.encode_sample(a, Some(g), &mut bytes);
        }
        let mut out = Vec::new();
        host.push(&bytes, &mut out, &mut Vec::new());
        assert_eq!(out.len(), 50);
        let t = half_count(&host, InertialSensor::WideRangeAccel);
        for (i, s) in out.iter().enumerate() {
            assert!(within(s.acc.expect("acc"), motion(i).0, t));
        }
    }

    #[test]
    fn timestamp_wrap_is_unwrapped_and_time_is_monotonic() {
        let config = ShimmerDeviceConfig {
            initial_timestamp: TS_MASK - 3 * 640 + 7,
            ..ShimmerDeviceConfig::default()
        };
        let (mut host, mut dev, _) = streaming_pair(config, ShimmerSettings::default());
        // 600 s at 51.2 Hz: one more wrap on the way.
        let n = 30_720;
        let mut bytes = Vec::new();
        for _ in 0..n {
            dev.encode_sample([0.0, 0.0, 9.81], None, &mut bytes);
        }
        let mut out = Vec::new();
        for chunk in bytes.chunks(997) {
            host.push(chunk, &mut out, &mut Vec::new());
        }
        assert_eq!(out.len(), n);
        for w in out.windows(2) {
            assert_eq!(w[1].counter - w[0].counter, 640);
            assert!(w[1].device_time_s > w[0].device_time_s);
            assert_eq!(w[1].missing_before, 0);
        }
        let span = out[n - 1].device_time_s.unwrap_or(0.0) - out[0].device_time_s.unwrap_or(0.0);
        assert!((span - (n - 1) as f64 / 51.2).abs() < 1e-9);
        assert!(out[n - 1].counter > u64::from(TS_MASK) * 2);
    }

    #[test]
    fn skipped_samples_are_counted_missing() {
        let (mut host, mut dev, _) =
            streaming_pair(ShimmerDeviceConfig::default(), ShimmerSettings::default());
        let mut bytes = Vec::new();
        for _ in 0..5 {
            dev.encode_sample([0.0, 0.0, 9.81], None, &mut bytes);
        }
        dev.skip_samples(3);
        for _ in 0..5 {
            dev.encode_sample([0.0, 0.0, 9.81], None, &mut bytes);
        }
        let mut out = Vec::new();
        host.push(&bytes, &mut out, &mut Vec::new());
        assert_eq!(out.len(), 10);
        assert_eq!(out[5].missing_before, 3);
        assert_eq!(out[5].counter - out[4].counter, 4 * 640);
        assert_eq!(out.iter().map(|s| s.missing_before).sum::<u64>(), 3);
    }

    #[test]
    fn garbage_between_packets_resyncs() {
        let (mut host, mut dev, _) =
            streaming_pair(ShimmerDeviceConfig::default(), ShimmerSettings::default());
        let garbage: [&[u8]; 4] = [
            &[0x13, 0x00, 0x00, 0x55, 0xAA, 0xFF, 0x8A, 0x71],
            &[0x00],
            &[
                0xFF, 0xFF, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x00,
            ],
            &[0x42; 100],
        ];
        let mut bytes = Vec::new();
        let n = 200;
        for i in 0..n {
            let (a, g) = motion(i);
            dev.encode_sample(a, Some(g), &mut bytes);
            if i % 40 == 20 {
                bytes.extend_from_slice(garbage[(i / 40) % garbage.len()]);
            }
        }
        let mut out = Vec::new();
        host.push(&bytes, &mut out, &mut Vec::new());
        let r = host.rejections();
        assert!(r.get("garbage_bytes") >= 8 + 1 + 13 + 100, "{r}");
        assert_eq!(r.get("resync"), 5, "{r}");
        assert_eq!(out.len(), n, "{r}");
        let ta = half_count(&host, InertialSensor::LowNoiseAccel);
        for (i, s) in out.iter().enumerate() {
            assert!(within(s.acc.expect("acc"), motion(i).0, ta));
            assert_eq!(s.corrupt_before, i % 40 == 21, "{i}");
        }
    }

    /// A tiny deterministic PRNG (xorshift64*).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn one_percent_corrupted_bytes() {
        let (mut host, mut dev, _) =
            streaming_pair(ShimmerDeviceConfig::default(), ShimmerSettings::default());
        let n = 20_000;
        let len = host.layout().map(|l| l.packet_len).unwrap_or(0);
        assert_eq!(len, 24);
        let mut bytes = Vec::new();
        for i in 0..n {
            let (a, g) = motion(i);
            dev.encode_sample(a, Some(g), &mut bytes);
        }
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        let mut intact = vec![true; n];
        // The first packets stay intact: they anchor the clock.
        for (k, b) in bytes.iter_mut().enumerate().skip(10 * len) {
            if rng.unit() < 0.01 {
                let old = *b;
                while *b == old {
                    *b = (rng.next() >> 56) as u8;
                }
                intact[k / len] = false;
            }
        }
        let mut out = Vec::new();
        for chunk in bytes.chunks(61) {
            host.push(chunk, &mut out, &mut Vec::new());
        }
        let ta = half_count(&host, InertialSensor::LowNoiseAccel);
        let tg = half_count(&host, InertialSensor::Gyro).map(f64::to_radians);
        let (mut right_intact, mut wrong) = (0usize, 0usize);
        for w in out.windows(2) {
            assert!(w[1].counter > w[0].counter);
        }
        for s in &out {
            let d = s.counter.wrapping_sub(12_345);
            let idx = (d / 640) as usize;
            let ok = d % 640 == 0 && idx < n && {
                let (a, g) = motion(idx);
                within(s.acc.unwrap_or([f64::NAN; 3]), a, ta)
                    && within(s.gyr.unwrap_or([f64::NAN; 3]), g, tg)
            };
            if ok && intact[idx] {
                right_intact += 1;
            } else if !ok {
                wrong += 1;
            }
        }
        let n_intact = intact.iter().filter(|v| **v).count();
        let frac_intact = right_intact as f64 / n_intact as f64;
        let frac_wrong = wrong as f64 / out.len() as f64;
        eprintln!(
            "1% corruption: {} packets, {} intact, {} decoded; intact decoded {:.3}, wrong among decoded {:.3}; {}",
            n,
            n_intact,
            out.len(),
            frac_intact,
            frac_wrong,
            host.rejections()
        );
        assert!(frac_intact > 0.95, "{frac_intact}");
        assert!(frac_wrong < 0.15, "{frac_wrong}");
        assert!(host.rejections().get("resync") > 0);
    }

    fn messy_transcript() -> (Vec<u8>, ShimmerDevice) {
        let mut dev = ShimmerDevice::default();
        let mut host = ShimmerDecoder::new(ShimmerSettings::default()).expect("settings");
        let mut bytes = connect(&mut host, &mut dev);
        let mut rng = Rng(7);
        for i in 0..400 {
            let (a, g) = motion(i);
            dev.encode_sample(a, Some(g), &mut bytes);
            if i % 97 == 50 {
                bytes.extend([0x8A, STATUS_RESPONSE, 0x12]);
            }
            if i % 61 == 30 {
                for _ in 0..(rng.next() % 30) {
                    bytes.push((rng.next() >> 56) as u8);
                }
            }
        }
        (bytes, dev)
    }

    #[test]
    fn chunked_pushes_equal_whole() {
        let (bytes, _) = messy_transcript();
        let run = |chunk: usize| {
            let mut host = ShimmerDecoder::new(ShimmerSettings::default()).expect("settings");
            let (mut out, mut to_dev) = (Vec::new(), Vec::new());
            host.on_connect(&mut to_dev);
            for c in bytes.chunks(chunk) {
                host.push(c, &mut out, &mut to_dev);
            }
            (out, to_dev, host.rejections().clone(), host.stats().clone())
        };
        let whole = run(bytes.len());
        assert!(whole.0.len() > 390, "{}", whole.0.len());
        assert_eq!(whole.3.instream_responses, 4);
        for chunk in [1, 2, 3, 7, 24, 25, 100] {
            assert_eq!(run(chunk), whole, "chunk {chunk}");
        }
    }

    #[test]
    fn capture_decodes_like_the_live_decoder() {
        let (bytes, _) = messy_transcript();
        let mut host = ShimmerDecoder::new(ShimmerSettings::default()).expect("settings");
        let mut live = Vec::new();
        host.on_connect(&mut Vec::new());
        host.push(&bytes, &mut live, &mut Vec::new());
        let cap = decode_capture(&bytes, &ShimmerSettings::default()).expect("capture");
        assert_eq!(cap.samples, live);
        assert_eq!(cap.rate_hz, Some(51.2));
        assert_eq!(cap.layout.as_ref().map(|l| l.channels.len()), Some(10));
        assert_eq!(&cap.rejections, host.rejections());
    }

    #[test]
    fn passive_layout_from_settings_uses_nominal_calibration() {
        let config = ShimmerDeviceConfig {
            sensors: ShimmerSensors {
                low_noise_accel: true,
                wide_range_accel: false,
                gyro: true,
                mag: false,
                battery: false,
            },
            low_noise_calibration: None,
            gyro_calibration: None,
            rate_hz: 204.8,
            ..ShimmerDeviceConfig::default()
        };
        let mut dev = ShimmerDevice::new(config);
        let settings = ShimmerSettings {
            configure: false,
            channels: Some(vec![0, 1, 2, 10, 11, 12]),
            rate_hz: Some(204.8),
            ..ShimmerSettings::default()
        };
        let mut host = ShimmerDecoder::new(settings.clone()).expect("settings");
        let mut to_dev = Vec::new();
        host.on_connect(&mut to_dev);
        assert!(to_dev.is_empty());
        assert_eq!(host.state(), LinkState::Streaming);
        // Mid-stream: starts with the tail of a packet.
        let mut bytes = vec![0x34, 0x12, 0x00, 0x07];
        for i in 0..100 {
            let (a, g) = motion(i);
            dev.encode_sample(a, Some(g), &mut bytes);
        }
        let mut out = Vec::new();
        host.push(&bytes, &mut out, &mut to_dev);
        host.finish(&mut out);
        assert!(to_dev.is_empty());
        assert_eq!(out.len(), 100);
        assert_eq!(
            host.calibration(InertialSensor::Gyro).map(|a| a.source),
            Some(CalibrationSource::Nominal)
        );
        let ta = half_count(&host, InertialSensor::LowNoiseAccel);
        for (i, s) in out.iter().enumerate() {
            assert!(within(s.acc.expect("acc"), motion(i).0, ta));
        }
        assert!(host.advice().is_some_and(|a| a.contains("nominal")));
        let cap = decode_capture(&bytes, &settings).expect("capture");
        assert_eq!(cap.samples, out);
    }

    #[test]
    fn erased_calibration_falls_back_to_nominal() {
        let config = ShimmerDeviceConfig {
            low_noise_calibration: None,
            ..ShimmerDeviceConfig::default()
        };
        let (mut host, mut dev, _) = streaming_pair(config, ShimmerSettings::default());
        let a = host
            .calibration(InertialSensor::LowNoiseAccel)
            .expect("calibration");
        assert_eq!(a.source, CalibrationSource::Nominal);
        assert_eq!(a.calibration.offset, [2253.0; 3]);
        let mut bytes = Vec::new();
        dev.encode_sample([1.0, 2.0, 9.0], None, &mut bytes);
        let mut out = Vec::new();
        host.push(&bytes, &mut out, &mut Vec::new());
        host.finish(&mut out);
        assert!(within(
            out[0].acc.expect("acc"),
            [1.0, 2.0, 9.0],
            half_count(&host, InertialSensor::LowNoiseAccel)
        ));
        assert!(host
            .advice()
            .is_some_and(|m| m.contains("low-noise accelerometer")));
    }

    #[test]
    fn no_accelerometer_gives_advice() {
        let config = ShimmerDeviceConfig {
            sensors: ShimmerSensors {
                low_noise_accel: false,
                wide_range_accel: false,
                gyro: true,
                mag: false,
                battery: true,
            },
            ..ShimmerDeviceConfig::default()
        };
        let (host, _, _) = streaming_pair(config, ShimmerSettings::default());
        let advice = host.advice().expect("advice");
        assert!(advice.contains("no accelerometer"), "{advice}");
        assert!(
            advice.contains("0x80") && advice.contains("0x10"),
            "{advice}"
        );
    }

    #[test]
    fn silent_device_fails_with_what_to_check() {
        let mut host = ShimmerDecoder::new(ShimmerSettings::default()).expect("settings");
        let mut to_dev = Vec::new();
        host.on_connect(&mut to_dev);
        assert_eq!(to_dev, [STOP_STREAMING_COMMAND]);
        for i in 1..=10 {
            host.on_idle(f64::from(i) * 0.5, &mut to_dev);
        }
        assert_eq!(to_dev, [STOP_STREAMING_COMMAND; 4]);
        match host.state() {
            LinkState::Failed(m) => assert!(m.contains("paired") && m.contains("baud"), "{m}"),
            s => panic!("{s:?}"),
        }
    }

    #[test]
    fn lost_command_is_resent() {
        let mut dev = ShimmerDevice::default();
        let mut host = ShimmerDecoder::new(ShimmerSettings::default()).expect("settings");
        let (mut to_dev, mut to_host, mut out) = (Vec::new(), Vec::new(), Vec::new());
        host.on_connect(&mut to_dev);
        dev.on_host_bytes(&to_dev, &mut to_host);
        to_dev.clear();
        host.push(&to_host, &mut out, &mut to_dev);
        assert_eq!(to_dev, [INQUIRY_COMMAND]);
        // The inquiry is lost; after a second of silence it is sent again.
        to_dev.clear();
        host.on_idle(1.0, &mut to_dev);
        assert_eq!(to_dev, [INQUIRY_COMMAND]);
        for _ in 0..10 {
            to_host.clear();
            dev.on_host_bytes(&to_dev, &mut to_host);
            to_dev.clear();
            host.push(&to_host, &mut out, &mut to_dev);
        }
        assert_eq!(host.state(), LinkState::Streaming);
    }

    #[test]
    fn unanswered_calibration_uses_nominal_and_streams() {
        let mut dev = ShimmerDevice::default();
        let mut host = ShimmerDecoder::new(ShimmerSettings {
            retries: 1,
            ..ShimmerSettings::default()
        })
        .expect("settings");
        let (mut to_dev, mut to_host, mut out) = (Vec::new(), Vec::new(), Vec::new());
        host.on_connect(&mut to_dev);
        for _ in 0..20 {
            to_host.clear();
            // This firmware ignores calibration requests.
            let cmds: Vec<u8> = to_dev
                .drain(..)
                .filter(|c| ![0x13, 0x16, 0x1C].contains(c))
                .collect();
            dev.on_host_bytes(&cmds, &mut to_host);
            host.push(&to_host, &mut out, &mut to_dev);
            if to_dev.is_empty() {
                host.on_idle(1.0, &mut to_dev);
            }
        }
        assert_eq!(host.state(), LinkState::Streaming);
        assert_eq!(
            host.calibration(InertialSensor::Gyro).map(|a| a.source),
            Some(CalibrationSource::Nominal)
        );
        assert!(host.advice().is_some_and(|m| m.contains("unanswered")));
    }

    #[test]
    fn all_calibration_response_and_host_commands() {
        let mut dev = ShimmerDevice::default();
        let mut to_host = Vec::new();
        // Set sensors (LN accel + wide-range accel) and 256 Hz, then ask.
        dev.on_host_bytes(&[SET_SENSORS_COMMAND, 0x80, 0x10, 0x00], &mut to_host);
        dev.on_host_bytes(&[SET_SAMPLING_RATE_COMMAND, 128], &mut to_host);
        dev.on_host_bytes(&[0], &mut to_host);
        assert_eq!(to_host, [ACK_COMMAND_PROCESSED; 2]);
        assert_eq!(dev.divider(), 128);
        to_host.clear();
        dev.on_host_bytes(
            &[
                INQUIRY_COMMAND,
                GET_ALL_CALIBRATION_COMMAND,
                START_STREAMING_COMMAND,
            ],
            &mut to_host,
        );
        for i in 0..20 {
            dev.encode_sample(motion(i).0, None, &mut to_host);
        }
        let cap = decode_capture(&to_host, &ShimmerSettings::default()).expect("capture");
        assert_eq!(cap.samples.len(), 20);
        assert_eq!(cap.rate_hz, Some(256.0));
        assert!(cap.samples.iter().all(|s| s.gyr.is_none()));
        assert_eq!(cap.rejections.total(), 0, "{}", cap.rejections);
        assert_eq!(cap.advice, None);
    }

    #[test]
    fn calibration_block_round_trip() {
        let c = ShimmerDeviceConfig::default()
            .gyro_calibration
            .expect("cal");
        let b = c.to_block(100.0);
        let p = InertialCalibration::from_block(&b, 100.0).expect("stored");
        assert_eq!(p.to_block(100.0), b);
        assert!((p.sensitivity[0] - 65.53).abs() < 1e-9);
        assert_eq!(InertialCalibration::from_block(&[0xFF; 21], 100.0), None);
        assert_eq!(InertialCalibration::from_block(&[0x00; 21], 1.0), None);
        assert_eq!(InertialCalibration::from_block(&b[..20], 100.0), None);
    }

    #[test]
    fn settings_are_checked() {
        let bad = |s: ShimmerSettings| ShimmerDecoder::new(s).err();
        let d = ShimmerSettings::default;
        assert_eq!(
            bad(ShimmerSettings {
                channels: Some(vec![0, 1, 2]),
                ..d()
            }),
            Some(ShimmerSettingsError::ChannelsWithoutRate)
        );
        assert!(matches!(
            bad(ShimmerSettings {
                channels: Some(vec![0x50]),
                rate_hz: Some(51.2),
                ..d()
            }),
            Some(ShimmerSettingsError::UnknownChannel(0x50))
        ));
        assert!(matches!(
            bad(ShimmerSettings {
                wide_range_g: 3,
                ..d()
            }),
            Some(ShimmerSettingsError::BadWideRange(3))
        ));
        assert!(matches!(
            bad(ShimmerSettings {
                gyro_dps: 300,
                ..d()
            }),
            Some(ShimmerSettingsError::BadGyroRange(300))
        ));
        assert!(matches!(
            bad(ShimmerSettings {
                rate_hz: Some(0.0),
                ..d()
            }),
            Some(ShimmerSettingsError::BadRate(_))
        ));
        assert!(matches!(
            bad(ShimmerSettings {
                timeout_s: f64::NAN,
                ..d()
            }),
            Some(ShimmerSettingsError::BadTimeout(_))
        ));
    }

    #[test]
    fn settings_deserialize_with_defaults() {
        use serde::de::value::{Error, MapDeserializer};
        use serde::de::IntoDeserializer;
        let map = MapDeserializer::<_, Error>::new(
            [("configure", false.into_deserializer())].into_iter(),
        );
        let s = ShimmerSettings::deserialize(map).expect("settings");
        assert!(!s.configure);
        assert_eq!(s.retries, 3);
        let map =
            MapDeserializer::<_, Error>::new([("bogus", true.into_deserializer())].into_iter());
        assert!(ShimmerSettings::deserialize(map).is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn arbitrary_bytes_never_panic(
            data in proptest::collection::vec(any::<u8>(), 0..2048),
            cut in 1usize..64,
        ) {
            let passive = ShimmerSettings {
                configure: false,
                channels: Some(vec![0, 1, 2, 3, 10, 11, 12, 0x1B, 0x1D]),
                rate_hz: Some(51.2),
                ..ShimmerSettings::default()
            };
            for settings in [ShimmerSettings::default(), passive] {
                let mut host = ShimmerDecoder::new(settings).expect("settings");
                let (mut out, mut to_dev) = (Vec::new(), Vec::new());
                host.on_connect(&mut to_dev);
                for (k, chunk) in data.chunks(cut).enumerate() {
                    host.push(chunk, &mut out, &mut to_dev);
                    if k % 5 == 4 {
                        host.on_idle(1.5, &mut to_dev);
                    }
                }
                host.finish(&mut out);
                let _ = (host.advice(), host.state(), host.rate_hz());
                for w in out.windows(2) {
                    prop_assert!(w[1].counter >= w[0].counter);
                }
            }
            let mut dev = ShimmerDevice::default();
            let mut to_host = Vec::new();
            for chunk in data.chunks(cut) {
                dev.on_host_bytes(chunk, &mut to_host);
            }
            dev.encode_sample([f64::NAN, 1e300, -1e300], Some([f64::INFINITY; 3]), &mut to_host);
        }

        #[test]
        fn device_output_with_inserted_garbage_never_panics(
            garbage in proptest::collection::vec(any::<u8>(), 0..64),
            at in 0usize..4000,
        ) {
            let (mut bytes, _) = messy_transcript();
            // In the data stream: a response not right after its
            // acknowledgement is (rightly) not believed.
            let at = (at + 200).min(bytes.len());
            bytes.splice(at..at, garbage);
            let cap = decode_capture(&bytes, &ShimmerSettings::default()).expect("capture");
            prop_assert!(cap.samples.len() > 300);
        }
    }
}
