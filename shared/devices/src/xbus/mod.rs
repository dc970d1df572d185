//! Xsens MTi over serial: the **Xbus** protocol, pure (bytes in, messages and
//! samples out; no I/O).
//!
//! # Frames
//!
//! `FA FF MID LEN [LENH LENL] DATA CS`: preamble `0xFA`, bus identifier `0xFF`
//! (the device itself), message identifier, length; `LEN == 0xFF` announces an
//! extended frame whose length follows as a big-endian `u16` (at most
//! [`MAX_DATA_LEN`] bytes). The checksum byte makes the sum of every byte after
//! the preamble (BID .. CS) zero modulo 256 (MT Low-Level Communication
//! Protocol, "Message structure").
//!
//! [`FrameDecoder`] takes arbitrary chunks (one byte at a time gives exactly
//! the same result as everything at once), scans for `FA FF`, and when a
//! candidate fails (checksum, length, or an MTData2 body whose items do not
//! tile it exactly) it retries from the next `0xFA` after the candidate's
//! start, so an intact frame right after (or inside) a damaged one is never
//! lost. Its buffer never holds more than one maximal frame plus one chunk.
//! Rejections are counted by fixed reasons: `garbage_bytes` (bytes outside
//! any frame), `checksum`, `length`, `truncated` (a candidate cut off by the
//! end of the input), `mtdata2_item` (an MTData2 body that does not parse, or
//! an item whose size does not fit its type), `error_message` (the device
//! reported an Error while streaming), `counter_jump` (an MTData2 whose
//! PacketCounter or SampleTimeFine jumps, e.g. backwards, and that the next
//! message does not confirm: damage that passed the 8-bit checksum; a jump
//! the next message confirms is real, e.g. a device restart).
//!
//! # MTData2 (MID 0x36)
//!
//! The body is a sequence of items `[id u16 BE][len u8][value]`. The id's
//! bits `0xF8F0` are the data type, bits `0x000C` the coordinate system
//! (East-North-Up, North-East-Down, North-West-Up) and bits `0x0003` the
//! precision of floating values: Float32, FP12.20 (`i32 / 2^20`), FP16.32
//! (48 bits sent as the 4-byte fractional part then the 2-byte integer part,
//! each big-endian: `i48 / 2^32`) or Float64. Every type of the MTi family
//! manual is decoded into [`Mtdata2Value`] (timestamps, orientation,
//! acceleration, position, GNSS PVT, angular velocity, magnetic field,
//! velocity, status; unknown ids are kept as raw bytes), and can be encoded
//! back bit for bit. The real captures in `../shared/data/xbus` (einride
//! xsens-go) are reproduced exactly by the tests.
//!
//! # Host side: [`XbusDecoder`]
//!
//! Turns MTData2 into [`DeviceSample`](crate::stream::DeviceSample)s: counter = PacketCounter (0x1020)
//! unwrapped from 16 bits, `missing_before` from its steps, device time =
//! SampleTimeFine (0x1060, 10 kHz ticks, unwrapped from 32 bits), specific
//! force = Acceleration (0x4020), rate of turn = RateOfTurn (0x8020),
//! temperature = Temperature (0x0810). Two modes ([`XbusSettings`]):
//!
//! - `configure = true` (the default): on connect it sends GoToConfig (0x30);
//!   on its acknowledgement SetOutputConfiguration (0xC0: PacketCounter and
//!   SampleTimeFine on every message, Acceleration and optionally RateOfTurn
//!   and Temperature at `rate_hz` in the chosen precision); on that
//!   acknowledgement ReqDID (0x00: the DeviceID it answers is
//!   `Protocol::device_id`; an Error answer goes on without one); then
//!   GoToMeasurement (0x10); on its acknowledgement it is
//!   [`LinkState::Streaming`](crate::stream::LinkState::Streaming). MTData2 arriving meanwhile (a device still
//!   streaming its previous configuration) is ignored. An Error (0x42) during
//!   the exchange, or no answer after a few resends, is [`LinkState::Failed`](crate::stream::LinkState::Failed)
//!   with what to check.
//! - `configure = false` (and for files): passive, streaming at once; the
//!   device's stored configuration is used as it is and [`Protocol::advice`](crate::stream::Protocol::advice)
//!   says what to add when it lacks Acceleration.
//!
//! # Device side: [`XbusDevice`]
//!
//! The emulator's brain. A real MTi announces itself with WakeUp (0x3E) at
//! power-up and, unless the host answers WakeUpAck within 500 ms, goes to
//! measurement mode and streams its stored output configuration; the model
//! therefore starts measuring ([`XbusDevice::new`]) with PacketCounter,
//! SampleTimeFine, Acceleration and RateOfTurn (Float32, 100 Hz), and answers
//! GoToConfig, SetOutputConfiguration (adopting items, precisions and rate,
//! and echoing the configuration in the acknowledgement as a real device
//! does), GoToMeasurement, ReqDID, ReqFWRev, ReqProductCode, WakeUpAck and
//! Reset.

//!
//! # Files
//!
//! [`frame`] (the framing and the scanner), [`mtdata2`] (the items, their
//! values and the output configuration), [`decoder`] (the host side) and
//! [`device`] (the emulated device). Everything is re-exported here.

pub mod decoder;
pub mod device;
pub mod frame;
pub mod mtdata2;

pub use decoder::*;
pub use device::*;
pub use frame::*;
pub use mtdata2::*;

/// Largest DATA length accepted in an (extended) frame, bytes.
pub const MAX_DATA_LEN: usize = 2048;
/// Largest whole frame: preamble, BID, MID, LEN, extended length, data, CS.
pub const MAX_FRAME_LEN: usize = 6 + MAX_DATA_LEN + 1;
/// SampleTimeFine ticks per second.
pub const SAMPLE_TIME_FINE_HZ: f64 = 10_000.0;
/// Rate value in an output configuration meaning "in every message".
pub const RATE_EVERY_MESSAGE: u16 = 0xFFFF;

const PREAMBLE: u8 = 0xFA;
const BID: u8 = 0xFF;
/// Bytes handed to the frame scanner at once (bounds its buffer).
const FEED_CHUNK: usize = 4096;

/// Message identifiers (MID) used here.
pub mod mid {
    /// ReqDID: request the device identifier.
    pub const REQ_DID: u8 = 0x00;
    /// DeviceID: the 4-byte device identifier.
    pub const DEVICE_ID: u8 = 0x01;
    /// GoToMeasurement: start streaming.
    pub const GO_TO_MEASUREMENT: u8 = 0x10;
    /// GoToMeasurementAck.
    pub const GO_TO_MEASUREMENT_ACK: u8 = 0x11;
    /// ReqFWRev: request the firmware revision.
    pub const REQ_FW_REV: u8 = 0x12;
    /// FirmwareRev: major, minor, revision (then build number and SVN
    /// revision, `u32` each, on newer firmware).
    pub const FIRMWARE_REV: u8 = 0x13;
    /// ReqBaudrate / SetBaudrate.
    pub const REQ_BAUDRATE: u8 = 0x18;
    /// ReqBaudrateAck / SetBaudrateAck.
    pub const BAUDRATE_ACK: u8 = 0x19;
    /// ReqProductCode.
    pub const REQ_PRODUCT_CODE: u8 = 0x1C;
    /// ProductCode: ASCII product code.
    pub const PRODUCT_CODE: u8 = 0x1D;
    /// GoToConfig: stop streaming, accept configuration.
    pub const GO_TO_CONFIG: u8 = 0x30;
    /// GoToConfigAck.
    pub const GO_TO_CONFIG_ACK: u8 = 0x31;
    /// MTData: the legacy data message (not decoded here).
    pub const MTDATA: u8 = 0x32;
    /// MTData2: measurement data items.
    pub const MTDATA2: u8 = 0x36;
    /// WakeUp: sent by the device at power-up.
    pub const WAKE_UP: u8 = 0x3E;
    /// WakeUpAck: keeps a freshly powered device in configuration mode.
    pub const WAKE_UP_ACK: u8 = 0x3F;
    /// Reset.
    pub const RESET: u8 = 0x40;
    /// ResetAck.
    pub const RESET_ACK: u8 = 0x41;
    /// Error: one error code byte (see [`super::error_code_text`]).
    pub const ERROR: u8 = 0x42;
    /// ReqOutputConfiguration (empty) / SetOutputConfiguration (items).
    pub const SET_OUTPUT_CONFIGURATION: u8 = 0xC0;
    /// OutputConfiguration / SetOutputConfigurationAck: the configuration.
    pub const SET_OUTPUT_CONFIGURATION_ACK: u8 = 0xC1;
}

/// MTData2 data types (the id with coordinate-system and precision bits
/// cleared).
pub mod data_type {
    /// Temperature, degrees Celsius (scalar).
    pub const TEMPERATURE: u16 = 0x0810;
    /// UTCTime (12 bytes).
    pub const UTC_TIME: u16 = 0x1010;
    /// PacketCounter (`u16`, one step per MTData2 message).
    pub const PACKET_COUNTER: u16 = 0x1020;
    /// SampleTimeFine (`u32`, 10 kHz ticks).
    pub const SAMPLE_TIME_FINE: u16 = 0x1060;
    /// SampleTimeCoarse (`u32`, s).
    pub const SAMPLE_TIME_COARSE: u16 = 0x1070;
    /// Quaternion (4 values).
    pub const QUATERNION: u16 = 0x2010;
    /// RotationMatrix (9 values).
    pub const ROTATION_MATRIX: u16 = 0x2020;
    /// EulerAngles, degrees (3 values).
    pub const EULER_ANGLES: u16 = 0x2030;
    /// BaroPressure, Pa (`u32`).
    pub const BARO_PRESSURE: u16 = 0x3010;
    /// DeltaV, m/s (3 values).
    pub const DELTA_V: u16 = 0x4010;
    /// Acceleration, m/s^2 (3 values): calibrated specific force.
    pub const ACCELERATION: u16 = 0x4020;
    /// FreeAcceleration, m/s^2 (3 values): gravity removed.
    pub const FREE_ACCELERATION: u16 = 0x4030;
    /// AccelerationHR, m/s^2 (3 values).
    pub const ACCELERATION_HR: u16 = 0x4040;
    /// AltitudeEllipsoid, m (scalar).
    pub const ALTITUDE_ELLIPSOID: u16 = 0x5020;
    /// PositionEcef, m (3 values).
    pub const POSITION_ECEF: u16 = 0x5030;
    /// LatLon, degrees (2 values).
    pub const LAT_LON: u16 = 0x5040;
    /// GNSSPVTData (94 bytes).
    pub const GNSS_PVT_DATA: u16 = 0x7010;
    /// GNSSSatInfo (variable).
    pub const GNSS_SAT_INFO: u16 = 0x7020;
    /// RateOfTurn, rad/s (3 values).
    pub const RATE_OF_TURN: u16 = 0x8020;
    /// DeltaQ (4 values).
    pub const DELTA_Q: u16 = 0x8030;
    /// RateOfTurnHR, rad/s (3 values).
    pub const RATE_OF_TURN_HR: u16 = 0x8040;
    /// MagneticField, arbitrary units (3 values).
    pub const MAGNETIC_FIELD: u16 = 0xC020;
    /// VelocityXYZ, m/s (3 values).
    pub const VELOCITY_XYZ: u16 = 0xD010;
    /// StatusByte (`u8`).
    pub const STATUS_BYTE: u16 = 0xE010;
    /// StatusWord (`u32`).
    pub const STATUS_WORD: u16 = 0xE020;
}
