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

//!
//! # Files
//!
//! Here the codes, channels and constants; [`config`] (sensor choices,
//! settings, the data packet's layout), [`calibration`] (the inertial
//! calibration and its registers), [`decoder`] (the host side) and
//! [`device`] (the emulated Shimmer3). Everything is re-exported here.

// The names the documentation above links to.
#[cfg(doc)]
use crate::stream::{DeviceModel, DeviceSample, LinkState, Protocol, Rejections};

pub mod calibration;
pub mod config;
pub mod decoder;
pub mod device;
#[cfg(test)]
mod tests;

pub use calibration::*;
pub use config::*;
pub use decoder::*;
pub use device::*;

/// Shimmer3 clock: timestamp ticks per second.
pub const TICKS_PER_SECOND: f64 = 32768.0;

/// Width of the LogAndStream data-packet timestamp, bits.
pub const TIMESTAMP_BITS: u32 = 24;

pub(super) const TS_MASK: u32 = 0x00FF_FFFF;

/// Longest timestamp step taken as a real gap (60 s), ticks.
pub(super) const MAX_GAP_TICKS: u32 = 60 * 32768;

/// Length of a calibration block, bytes.
pub const CALIBRATION_BLOCK_LEN: usize = 21;

/// Inquiry channel lists longer than this are not believed.
pub(super) const MAX_CHANNELS: usize = 64;

/// Garbage bytes tolerated while waiting for a response before resending.
pub(super) const GARBAGE_BUDGET: usize = 4096;

/// A stream silent this long (s) is restarted (configured decoder).
pub(super) const STALL_S: f64 = 5.0;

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
pub(super) fn is_adc12(id: u8) -> bool {
    matches!(id, 0x00..=0x03 | 0x0D..=0x13 | 0x27 | 0x28)
}
