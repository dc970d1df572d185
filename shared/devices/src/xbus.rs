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
//! Turns MTData2 into [`DeviceSample`]s: counter = PacketCounter (0x1020)
//! unwrapped from 16 bits, `missing_before` from its steps, device time =
//! SampleTimeFine (0x1060, 10 kHz ticks, unwrapped from 32 bits), specific
//! force = Acceleration (0x4020), rate of turn = RateOfTurn (0x8020),
//! temperature = Temperature (0x0810). Two modes ([`XbusSettings`]):
//!
//! - `configure = true` (the default): on connect it sends GoToConfig (0x30);
//!   on its acknowledgement SetOutputConfiguration (0xC0: PacketCounter and
//!   SampleTimeFine on every message, Acceleration and optionally RateOfTurn
//!   and Temperature at `rate_hz` in the chosen precision); on that
//!   acknowledgement GoToMeasurement (0x10); on its acknowledgement it is
//!   [`LinkState::Streaming`]. MTData2 arriving meanwhile (a device still
//!   streaming its previous configuration) is ignored. An Error (0x42) during
//!   the exchange, or no answer after a few resends, is [`LinkState::Failed`]
//!   with what to check.
//! - `configure = false` (and for files): passive, streaming at once; the
//!   device's stored configuration is used as it is and [`Protocol::advice`]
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

use serde::Deserialize;

use crate::stream::{CounterUnwrapper, DeviceModel, DeviceSample, LinkState, Protocol, Rejections};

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

// ---------------------------------------------------------------------------
// Frames

/// One Xbus message: its identifier and data (without preamble, BID, length
/// and checksum).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct XbusMessage {
    /// Message identifier.
    pub mid: u8,
    /// The DATA field.
    pub data: Vec<u8>,
}

impl XbusMessage {
    /// Appends this message as a whole frame to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        encode_frame(self.mid, &self.data, out);
    }

    /// The MTData2 items when this is an MTData2 message (damaged items are
    /// skipped and counted in `rejections` as `mtdata2_item`).
    pub fn mtdata2_items(&self, rejections: &mut Rejections) -> Option<Vec<Mtdata2Item>> {
        (self.mid == mid::MTDATA2).then(|| parse_mtdata2(&self.data, rejections))
    }
}

/// Appends one frame `FA FF mid len [ext len] data cs` to `out`. Data longer
/// than [`MAX_DATA_LEN`] is cut to it (a device would refuse it anyway).
pub fn encode_frame(mid: u8, data: &[u8], out: &mut Vec<u8>) {
    let data = data.get(..MAX_DATA_LEN).unwrap_or(data);
    let start = out.len();
    out.push(PREAMBLE);
    out.push(BID);
    out.push(mid);
    if data.len() < 0xFF {
        out.push(data.len() as u8);
    } else {
        out.push(0xFF);
        out.extend_from_slice(&(data.len() as u16).to_be_bytes());
    }
    out.extend_from_slice(data);
    let sum = out
        .iter()
        .skip(start + 1)
        .fold(0u8, |acc, b| acc.wrapping_add(*b));
    out.push(sum.wrapping_neg());
}

/// Name of a message identifier, for listings (`"MTData2"`, `"Error"`...).
pub fn mid_name(m: u8) -> &'static str {
    match m {
        mid::REQ_DID => "ReqDID",
        mid::DEVICE_ID => "DeviceID",
        mid::GO_TO_MEASUREMENT => "GoToMeasurement",
        mid::GO_TO_MEASUREMENT_ACK => "GoToMeasurementAck",
        mid::REQ_FW_REV => "ReqFWRev",
        mid::FIRMWARE_REV => "FirmwareRev",
        mid::REQ_BAUDRATE => "ReqBaudrate",
        mid::BAUDRATE_ACK => "ReqBaudrateAck",
        mid::REQ_PRODUCT_CODE => "ReqProductCode",
        mid::PRODUCT_CODE => "ProductCode",
        mid::GO_TO_CONFIG => "GoToConfig",
        mid::GO_TO_CONFIG_ACK => "GoToConfigAck",
        mid::MTDATA => "MTData",
        mid::MTDATA2 => "MTData2",
        mid::WAKE_UP => "WakeUp",
        mid::WAKE_UP_ACK => "WakeUpAck",
        mid::RESET => "Reset",
        mid::RESET_ACK => "ResetAck",
        mid::ERROR => "Error",
        mid::SET_OUTPUT_CONFIGURATION => "SetOutputConfiguration",
        mid::SET_OUTPUT_CONFIGURATION_ACK => "SetOutputConfigurationAck",
        _ => "other",
    }
}

/// What an Xbus error code (the data byte of an Error message) means.
pub fn error_code_text(code: u8) -> &'static str {
    match code {
        0 => "no error",
        1 => "no bus communication possible",
        2 => "InitBus and/or SetBID are not issued",
        3 => "the period sent is invalid",
        4 => "the message is invalid or not implemented",
        16..=18 => "bus initialisation failed",
        20 | 21 => "SetBID failed",
        24 => "period too short to collect all data",
        25..=30 => "measurement failed (timer overflow or no correct response)",
        32 => "the baud rate is outside the valid range",
        33 => "an invalid parameter was supplied (e.g. an output rate or data type the device does not support)",
        35 | 36 => "the transmit buffer is full: more data than the link can carry",
        40 => "the device generated an error; try updating the firmware",
        41 => "the device generates more data than the bus can carry (baud rate too low)",
        42 => "the sample buffer was full during a communication outage",
        _ => "unknown error code",
    }
}

/// How a frame candidate at the front of the buffer looks.
enum Candidate {
    /// Not enough bytes yet to judge.
    Incomplete,
    /// Extended length beyond [`MAX_DATA_LEN`].
    BadLength,
    /// Checksum mismatch.
    BadChecksum,
    /// Checksum fine but an MTData2 body whose items do not tile it.
    BadStructure,
    /// A valid frame: mid, data range, whole length.
    Valid {
        mid: u8,
        data: std::ops::Range<usize>,
        len: usize,
    },
}

/// Judges the candidate at the start of `b` (which starts with `FA FF`).
fn judge(b: &[u8]) -> Candidate {
    let (Some(&mid), Some(&len)) = (b.get(2), b.get(3)) else {
        return Candidate::Incomplete;
    };
    let (header, data_len) = if len == 0xFF {
        let (Some(&hi), Some(&lo)) = (b.get(4), b.get(5)) else {
            return Candidate::Incomplete;
        };
        let n = usize::from(u16::from_be_bytes([hi, lo]));
        if n > MAX_DATA_LEN {
            return Candidate::BadLength;
        }
        (6, n)
    } else {
        (4, usize::from(len))
    };
    let total = header + data_len + 1;
    let Some(frame) = b.get(..total) else {
        return Candidate::Incomplete;
    };
    let sum = frame
        .iter()
        .skip(1)
        .fold(0u8, |acc, x| acc.wrapping_add(*x));
    if sum != 0 {
        return Candidate::BadChecksum;
    }
    let data = header..header + data_len;
    if mid == mid::MTDATA2 && !mtdata2_tiles(frame.get(data.clone()).unwrap_or(&[])) {
        return Candidate::BadStructure;
    }
    Candidate::Valid {
        mid,
        data,
        len: total,
    }
}

/// Whether MTData2 items `[id][len][value]` tile `data` exactly.
fn mtdata2_tiles(data: &[u8]) -> bool {
    let mut i = 0usize;
    while i < data.len() {
        let Some(&n) = data.get(i + 2) else {
            return false;
        };
        i += 3 + usize::from(n);
    }
    i == data.len()
}

/// Incremental Xbus frame scanner (see the module documentation).
#[derive(Debug, Clone, Default)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    pos: usize,
}

impl FrameDecoder {
    /// A new, empty scanner.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds `bytes` and appends every complete frame to `out`; rejected
    /// bytes and frames are counted in `rejections`.
    pub fn push(&mut self, bytes: &[u8], rejections: &mut Rejections, out: &mut Vec<XbusMessage>) {
        for chunk in bytes.chunks(FEED_CHUNK) {
            self.feed(chunk);
            while let Some(m) = self.next_frame(rejections, false) {
                out.push(m);
            }
        }
    }

    /// The input has ended: frames hidden behind a candidate that can no
    /// longer complete are recovered, the rest is counted (`truncated`,
    /// `garbage_bytes`) and the buffer emptied.
    pub fn finish(&mut self, rejections: &mut Rejections, out: &mut Vec<XbusMessage>) {
        while let Some(m) = self.next_frame(rejections, true) {
            out.push(m);
        }
        self.buf.clear();
        self.pos = 0;
    }

    /// Bytes held, waiting for the rest of a frame.
    pub fn buffered(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// Forgets any partial frame.
    pub fn reset(&mut self) {
        self.buf.clear();
        self.pos = 0;
    }

    /// Appends at most one chunk; callers drain with `next_frame` before the
    /// next one, which keeps the buffer bounded.
    fn feed(&mut self, chunk: &[u8]) {
        if self.pos > 0 {
            self.buf.drain(..self.pos);
            self.pos = 0;
        }
        self.buf.extend_from_slice(chunk);
    }

    /// The next frame in the buffer, counting what is skipped before it.
    fn next_frame(&mut self, rejections: &mut Rejections, at_end: bool) -> Option<XbusMessage> {
        loop {
            let rest = self.buf.get(self.pos..).unwrap_or(&[]);
            if rest.is_empty() {
                return None;
            }
            // Scan for the preamble FA FF.
            let mut skip = 0usize;
            let mut found = false;
            let mut partial = false;
            while let Some(&b) = rest.get(skip) {
                if b == PREAMBLE {
                    match rest.get(skip + 1) {
                        Some(&BID) => {
                            found = true;
                            break;
                        }
                        Some(_) => {}
                        None => {
                            partial = true;
                            break;
                        }
                    }
                }
                skip += 1;
            }
            rejections.add("garbage_bytes", skip as u64);
            self.pos += skip;
            if partial {
                if at_end {
                    rejections.count("truncated");
                    self.pos += 1;
                }
                return None;
            }
            if !found {
                return None;
            }
            let rest = self.buf.get(self.pos..).unwrap_or(&[]);
            match judge(rest) {
                Candidate::Incomplete => {
                    if !at_end {
                        return None;
                    }
                    rejections.count("truncated");
                    self.pos += 1;
                }
                Candidate::BadLength => {
                    rejections.count("length");
                    self.pos += 1;
                }
                Candidate::BadChecksum => {
                    rejections.count("checksum");
                    self.pos += 1;
                }
                Candidate::BadStructure => {
                    rejections.count("mtdata2_item");
                    self.pos += 1;
                }
                Candidate::Valid { mid, data, len } => {
                    let data = rest.get(data).unwrap_or(&[]).to_vec();
                    self.pos += len;
                    return Some(XbusMessage { mid, data });
                }
            }
        }
    }
}

/// Every message in `bytes` (a whole capture), with what was rejected.
pub fn decode_messages(bytes: &[u8]) -> (Vec<XbusMessage>, Rejections) {
    let mut framer = FrameDecoder::new();
    let mut rejections = Rejections::default();
    let mut out = Vec::new();
    framer.push(bytes, &mut rejections, &mut out);
    framer.finish(&mut rejections, &mut out);
    (out, rejections)
}

/// Every sample in `bytes` (a whole capture), decoded passively (no
/// configuration exchange), with what was rejected.
pub fn decode_samples(bytes: &[u8]) -> (Vec<DeviceSample>, Rejections) {
    let mut dec = XbusDecoder::passive();
    let mut out = Vec::new();
    let mut ignored = Vec::new();
    dec.push(bytes, &mut out, &mut ignored);
    dec.finish(&mut out);
    (out, dec.rejections().clone())
}

// ---------------------------------------------------------------------------
// MTData2 items

/// Precision of floating values, the low two bits of a data id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// IEEE 754 single, 4 bytes.
    #[default]
    Float32,
    /// Fixed point 12.20: `i32 / 2^20`, 4 bytes, range [-2048, 2048).
    Fp1220,
    /// Fixed point 16.32: `i48 / 2^32`, 6 bytes (fraction then integer part).
    Fp1632,
    /// IEEE 754 double, 8 bytes.
    Float64,
}

impl Precision {
    /// From the id's low two bits.
    pub fn from_bits(bits: u16) -> Self {
        match bits & 3 {
            0 => Self::Float32,
            1 => Self::Fp1220,
            2 => Self::Fp1632,
            _ => Self::Float64,
        }
    }

    /// The id's low two bits.
    pub fn bits(self) -> u16 {
        match self {
            Self::Float32 => 0,
            Self::Fp1220 => 1,
            Self::Fp1632 => 2,
            Self::Float64 => 3,
        }
    }

    /// Bytes per value.
    pub fn size(self) -> usize {
        match self {
            Self::Float32 | Self::Fp1220 => 4,
            Self::Fp1632 => 6,
            Self::Float64 => 8,
        }
    }

    /// Name as in Xsens documents (`Float32`, `FP1220`, `FP1632`, `Float64`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Float32 => "Float32",
            Self::Fp1220 => "FP1220",
            Self::Fp1632 => "FP1632",
            Self::Float64 => "Float64",
        }
    }

    /// Decodes one value from exactly [`Precision::size`] bytes.
    pub fn read(self, b: &[u8]) -> Option<f64> {
        match self {
            Self::Float32 => Some(f64::from(f32::from_be_bytes(b.try_into().ok()?))),
            Self::Fp1220 => Some(f64::from(i32::from_be_bytes(b.try_into().ok()?)) / 1048576.0),
            Self::Fp1632 => {
                let b: [u8; 6] = b.try_into().ok()?;
                // Fraction b0..b3, integer part b4..b5; sign-extend 48 bits.
                let raw = (u64::from(b[4]) << 40)
                    | (u64::from(b[5]) << 32)
                    | u64::from(u32::from_be_bytes([b[0], b[1], b[2], b[3]]));
                let v = ((raw << 16) as i64) >> 16;
                Some(v as f64 / 4294967296.0)
            }
            Self::Float64 => Some(f64::from_be_bytes(b.try_into().ok()?)),
        }
    }

    /// Encodes one value (fixed point rounded to nearest and saturated).
    pub fn write(self, v: f64, out: &mut Vec<u8>) {
        match self {
            Self::Float32 => out.extend_from_slice(&(v as f32).to_be_bytes()),
            Self::Fp1220 => {
                let i = (v * 1048576.0).round();
                let i = if i.is_nan() { 0 } else { i as i32 };
                out.extend_from_slice(&i.to_be_bytes());
            }
            Self::Fp1632 => {
                let i = (v * 4294967296.0).round();
                let i = if i.is_nan() {
                    0i64
                } else {
                    (i as i64).clamp(-(1i64 << 47), (1i64 << 47) - 1)
                };
                let u = i as u64;
                out.extend_from_slice(&(u as u32).to_be_bytes());
                out.extend_from_slice(&((u >> 32) as u16).to_be_bytes());
            }
            Self::Float64 => out.extend_from_slice(&v.to_be_bytes()),
        }
    }

    /// The step between representable values near `v` (for round-trip
    /// tolerances): half of it is the worst rounding error.
    pub fn resolution(self, v: f64) -> f64 {
        match self {
            Self::Float32 => f64::from(f32::EPSILON) * v.abs().max(f64::from(f32::MIN_POSITIVE)),
            Self::Fp1220 => 1.0 / 1048576.0,
            Self::Fp1632 => 1.0 / 4294967296.0,
            Self::Float64 => f64::EPSILON * v.abs(),
        }
    }
}

/// Coordinate system of orientation and velocity outputs (id bits 0x000C).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoordinateSystem {
    /// East-North-Up (bits 0x0).
    EastNorthUp,
    /// North-East-Down (bits 0x4).
    NorthEastDown,
    /// North-West-Up (bits 0x8).
    NorthWestUp,
    /// Bits 0xC, undefined.
    Reserved,
}

impl CoordinateSystem {
    /// Name as printed by Xsens tools.
    pub fn name(self) -> &'static str {
        match self {
            Self::EastNorthUp => "EastNorthUp",
            Self::NorthEastDown => "NorthEastDown",
            Self::NorthWestUp => "NorthWestUp",
            Self::Reserved => "Reserved",
        }
    }
}

/// An MTData2 data identifier: type, coordinate system and precision.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct DataId(pub u16);

impl DataId {
    /// `data_type` (see [`data_type`]) with `precision` bits.
    pub fn new(data_type: u16, precision: Precision) -> Self {
        Self((data_type & 0xF8F0) | precision.bits())
    }

    /// The data type (bits 0xF8F0).
    pub fn data_type(self) -> u16 {
        self.0 & 0xF8F0
    }

    /// Precision of floating values (bits 0x0003).
    pub fn precision(self) -> Precision {
        Precision::from_bits(self.0)
    }

    /// Coordinate system (bits 0x000C).
    pub fn coordinate_system(self) -> CoordinateSystem {
        match self.0 & 0x000C {
            0x0 => CoordinateSystem::EastNorthUp,
            0x4 => CoordinateSystem::NorthEastDown,
            0x8 => CoordinateSystem::NorthWestUp,
            _ => CoordinateSystem::Reserved,
        }
    }

    /// The type's name (`Acceleration`, `UTCTime`...), `None` when unknown.
    pub fn type_name(self) -> Option<&'static str> {
        use data_type::*;
        Some(match self.data_type() {
            TEMPERATURE => "Temperature",
            UTC_TIME => "UTCTime",
            PACKET_COUNTER => "PacketCounter",
            SAMPLE_TIME_FINE => "SampleTimeFine",
            SAMPLE_TIME_COARSE => "SampleTimeCoarse",
            QUATERNION => "Quaternion",
            ROTATION_MATRIX => "RotationMatrix",
            EULER_ANGLES => "EulerAngles",
            BARO_PRESSURE => "BaroPressure",
            DELTA_V => "DeltaV",
            ACCELERATION => "Acceleration",
            FREE_ACCELERATION => "FreeAcceleration",
            ACCELERATION_HR => "AccelerationHR",
            ALTITUDE_ELLIPSOID => "AltitudeEllipsoid",
            POSITION_ECEF => "PositionECEF",
            LAT_LON => "LatLon",
            GNSS_PVT_DATA => "GNSSPVTData",
            GNSS_SAT_INFO => "GNSSSatInfo",
            RATE_OF_TURN => "RateOfTurn",
            DELTA_Q => "DeltaQ",
            RATE_OF_TURN_HR => "RateOfTurnHR",
            MAGNETIC_FIELD => "MagneticField",
            VELOCITY_XYZ => "VelocityXYZ",
            STATUS_BYTE => "StatusByte",
            STATUS_WORD => "StatusWord",
            _ => return None,
        })
    }

    /// How many floating values the type carries (`None` for integer and
    /// structured types).
    pub fn float_count(self) -> Option<usize> {
        use data_type::*;
        match self.data_type() {
            TEMPERATURE | ALTITUDE_ELLIPSOID => Some(1),
            LAT_LON => Some(2),
            EULER_ANGLES | DELTA_V | ACCELERATION | FREE_ACCELERATION | ACCELERATION_HR
            | POSITION_ECEF | RATE_OF_TURN | RATE_OF_TURN_HR | MAGNETIC_FIELD | VELOCITY_XYZ => {
                Some(3)
            }
            QUATERNION | DELTA_Q => Some(4),
            ROTATION_MATRIX => Some(9),
            _ => None,
        }
    }

    /// Whether the type has a coordinate system (orientation, velocity).
    pub fn has_coordinate_system(self) -> bool {
        use data_type::*;
        matches!(
            self.data_type(),
            QUATERNION | ROTATION_MATRIX | EULER_ANGLES | VELOCITY_XYZ
        )
    }

    /// Display name as Xsens tools print it: `PacketCounter`,
    /// `Acceleration(Float32)`, `EulerAngles(EastNorthUp,FP1220)`, or
    /// `0xABCD` for an unknown id.
    pub fn name(self) -> String {
        let Some(t) = self.type_name() else {
            return format!("0x{:04X}", self.0);
        };
        if self.float_count().is_none() {
            t.to_string()
        } else if self.has_coordinate_system() {
            format!(
                "{t}({},{})",
                self.coordinate_system().name(),
                self.precision().name()
            )
        } else {
            format!("{t}({})", self.precision().name())
        }
    }
}

/// UTCTime item (0x1010).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct UtcTime {
    /// Nanoseconds of the second.
    pub ns: u32,
    /// Year.
    pub year: u16,
    /// Month 1..=12.
    pub month: u8,
    /// Day of the month.
    pub day: u8,
    /// Hour 0..=23.
    pub hour: u8,
    /// Minute.
    pub minute: u8,
    /// Second (0..=60).
    pub second: u8,
    /// Validity flags (bit 2: UTC time valid).
    pub flags: u8,
}

/// GNSSPVTData item (0x7010, 94 bytes; fields as the u-blox NAV-PVT).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GnssPvtData {
    /// GPS time of week, ms.
    pub itow: u32,
    /// Year (UTC).
    pub year: u16,
    /// Month (UTC).
    pub month: u8,
    /// Day (UTC).
    pub day: u8,
    /// Hour (UTC).
    pub hour: u8,
    /// Minute (UTC).
    pub min: u8,
    /// Second (UTC).
    pub sec: u8,
    /// Validity flags.
    pub valid: u8,
    /// Time accuracy, ns.
    pub t_acc: u32,
    /// Fraction of the second, ns.
    pub nano: i32,
    /// Fix type (0 none .. 5 time only).
    pub fix_type: u8,
    /// Fix status flags.
    pub flags: u8,
    /// Satellites used.
    pub num_sv: u8,
    /// Reserved.
    pub reserved1: u8,
    /// Longitude, 1e-7 degrees.
    pub lon: i32,
    /// Latitude, 1e-7 degrees.
    pub lat: i32,
    /// Height above the ellipsoid, mm.
    pub height: i32,
    /// Height above mean sea level, mm.
    pub h_msl: i32,
    /// Horizontal accuracy, mm.
    pub h_acc: u32,
    /// Vertical accuracy, mm.
    pub v_acc: u32,
    /// North velocity, mm/s.
    pub vel_n: i32,
    /// East velocity, mm/s.
    pub vel_e: i32,
    /// Down velocity, mm/s.
    pub vel_d: i32,
    /// Ground speed, mm/s.
    pub g_speed: i32,
    /// Heading of motion, 1e-5 degrees.
    pub head_mot: i32,
    /// Speed accuracy, mm/s.
    pub s_acc: u32,
    /// Heading accuracy, 1e-5 degrees.
    pub head_acc: u32,
    /// Heading of the vehicle, 1e-5 degrees.
    pub head_veh: u32,
    /// Geometric DOP, 0.01.
    pub gdop: u16,
    /// Position DOP, 0.01.
    pub pdop: u16,
    /// Time DOP, 0.01.
    pub tdop: u16,
    /// Vertical DOP, 0.01.
    pub vdop: u16,
    /// Horizontal DOP, 0.01.
    pub hdop: u16,
    /// Northing DOP, 0.01.
    pub ndop: u16,
    /// Easting DOP, 0.01.
    pub edop: u16,
}

/// Big-endian reader over an item's value; every read checks bounds.
struct Be<'a> {
    b: &'a [u8],
    i: usize,
}

impl<'a> Be<'a> {
    fn new(b: &'a [u8]) -> Self {
        Self { b, i: 0 }
    }
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let s = self.b.get(self.i..self.i + N)?;
        self.i += N;
        s.try_into().ok()
    }
    fn u8(&mut self) -> Option<u8> {
        Some(self.take::<1>()?[0])
    }
    fn u16(&mut self) -> Option<u16> {
        Some(u16::from_be_bytes(self.take()?))
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_be_bytes(self.take()?))
    }
    fn i32(&mut self) -> Option<i32> {
        Some(i32::from_be_bytes(self.take()?))
    }
    fn done(&self) -> bool {
        self.i == self.b.len()
    }
}

impl GnssPvtData {
    /// Encoded size, bytes.
    pub const SIZE: usize = 94;

    fn read(b: &[u8]) -> Option<Self> {
        let mut r = Be::new(b);
        let g = Self {
            itow: r.u32()?,
            year: r.u16()?,
            month: r.u8()?,
            day: r.u8()?,
            hour: r.u8()?,
            min: r.u8()?,
            sec: r.u8()?,
            valid: r.u8()?,
            t_acc: r.u32()?,
            nano: r.i32()?,
            fix_type: r.u8()?,
            flags: r.u8()?,
            num_sv: r.u8()?,
            reserved1: r.u8()?,
            lon: r.i32()?,
            lat: r.i32()?,
            height: r.i32()?,
            h_msl: r.i32()?,
            h_acc: r.u32()?,
            v_acc: r.u32()?,
            vel_n: r.i32()?,
            vel_e: r.i32()?,
            vel_d: r.i32()?,
            g_speed: r.i32()?,
            head_mot: r.i32()?,
            s_acc: r.u32()?,
            head_acc: r.u32()?,
            head_veh: r.u32()?,
            gdop: r.u16()?,
            pdop: r.u16()?,
            tdop: r.u16()?,
            vdop: r.u16()?,
            hdop: r.u16()?,
            ndop: r.u16()?,
            edop: r.u16()?,
        };
        r.done().then_some(g)
    }

    fn write(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.itow.to_be_bytes());
        out.extend_from_slice(&self.year.to_be_bytes());
        out.extend_from_slice(&[
            self.month, self.day, self.hour, self.min, self.sec, self.valid,
        ]);
        out.extend_from_slice(&self.t_acc.to_be_bytes());
        out.extend_from_slice(&self.nano.to_be_bytes());
        out.extend_from_slice(&[self.fix_type, self.flags, self.num_sv, self.reserved1]);
        for v in [self.lon, self.lat, self.height, self.h_msl] {
            out.extend_from_slice(&v.to_be_bytes());
        }
        out.extend_from_slice(&self.h_acc.to_be_bytes());
        out.extend_from_slice(&self.v_acc.to_be_bytes());
        for v in [
            self.vel_n,
            self.vel_e,
            self.vel_d,
            self.g_speed,
            self.head_mot,
        ] {
            out.extend_from_slice(&v.to_be_bytes());
        }
        for v in [self.s_acc, self.head_acc, self.head_veh] {
            out.extend_from_slice(&v.to_be_bytes());
        }
        for v in [
            self.gdop, self.pdop, self.tdop, self.vdop, self.hdop, self.ndop, self.edop,
        ] {
            out.extend_from_slice(&v.to_be_bytes());
        }
    }
}

/// The decoded value of one MTData2 item. Floating values are in the
/// precision of the item's id, converted exactly to `f64`.
#[derive(Debug, Clone, PartialEq)]
pub enum Mtdata2Value {
    /// Temperature, degrees Celsius.
    Temperature(f64),
    /// UTC time.
    UtcTime(UtcTime),
    /// Packet counter (one step per MTData2 message, wraps at 2^16).
    PacketCounter(u16),
    /// Sample time, 10 kHz ticks (wraps at 2^32).
    SampleTimeFine(u32),
    /// Sample time, s.
    SampleTimeCoarse(u32),
    /// Orientation quaternion q0..q3.
    Quaternion([f64; 4]),
    /// Orientation matrix, column-major as sent (a, b, c ... i).
    RotationMatrix([f64; 9]),
    /// Roll, pitch, yaw, degrees.
    EulerAngles([f64; 3]),
    /// Barometric pressure, Pa.
    BaroPressure(u32),
    /// Velocity increment, m/s.
    DeltaV([f64; 3]),
    /// Specific force, m/s^2.
    Acceleration([f64; 3]),
    /// Acceleration without gravity, m/s^2.
    FreeAcceleration([f64; 3]),
    /// High-rate specific force, m/s^2.
    AccelerationHr([f64; 3]),
    /// Altitude above the WGS-84 ellipsoid, m.
    AltitudeEllipsoid(f64),
    /// Position ECEF, m.
    PositionEcef([f64; 3]),
    /// Latitude, longitude, degrees.
    LatLon([f64; 2]),
    /// GNSS position, velocity, time.
    GnssPvtData(GnssPvtData),
    /// Rate of turn, rad/s.
    RateOfTurn([f64; 3]),
    /// Orientation increment quaternion.
    DeltaQ([f64; 4]),
    /// High-rate rate of turn, rad/s.
    RateOfTurnHr([f64; 3]),
    /// Magnetic field, arbitrary units (1.0 at calibration).
    MagneticField([f64; 3]),
    /// Velocity, m/s.
    VelocityXyz([f64; 3]),
    /// Status byte (bits 0-7 of the status word).
    StatusByte(u8),
    /// Status word.
    StatusWord(u32),
    /// A type not decoded here (e.g. GNSSSatInfo), as raw bytes.
    Raw(Vec<u8>),
}

/// One MTData2 item.
#[derive(Debug, Clone, PartialEq)]
pub struct Mtdata2Item {
    /// Its identifier.
    pub id: DataId,
    /// Its value.
    pub value: Mtdata2Value,
}

fn floats<const N: usize>(b: &[u8], p: Precision) -> Option<[f64; N]> {
    if b.len() != N * p.size() {
        return None;
    }
    let mut v = [0.0; N];
    for (slot, chunk) in v.iter_mut().zip(b.chunks_exact(p.size())) {
        *slot = p.read(chunk)?;
    }
    Some(v)
}

impl Mtdata2Item {
    /// Decodes an item from its id and value bytes; `None` when the size
    /// does not fit the type.
    pub fn decode(id: DataId, b: &[u8]) -> Option<Self> {
        use data_type::*;
        use Mtdata2Value as V;
        let p = id.precision();
        let exact = |n: usize| (b.len() == n).then_some(());
        let value = match id.data_type() {
            TEMPERATURE => V::Temperature(floats::<1>(b, p)?[0]),
            ALTITUDE_ELLIPSOID => V::AltitudeEllipsoid(floats::<1>(b, p)?[0]),
            LAT_LON => V::LatLon(floats(b, p)?),
            EULER_ANGLES => V::EulerAngles(floats(b, p)?),
            DELTA_V => V::DeltaV(floats(b, p)?),
            ACCELERATION => V::Acceleration(floats(b, p)?),
            FREE_ACCELERATION => V::FreeAcceleration(floats(b, p)?),
            ACCELERATION_HR => V::AccelerationHr(floats(b, p)?),
            POSITION_ECEF => V::PositionEcef(floats(b, p)?),
            RATE_OF_TURN => V::RateOfTurn(floats(b, p)?),
            RATE_OF_TURN_HR => V::RateOfTurnHr(floats(b, p)?),
            MAGNETIC_FIELD => V::MagneticField(floats(b, p)?),
            VELOCITY_XYZ => V::VelocityXyz(floats(b, p)?),
            QUATERNION => V::Quaternion(floats(b, p)?),
            DELTA_Q => V::DeltaQ(floats(b, p)?),
            ROTATION_MATRIX => V::RotationMatrix(floats(b, p)?),
            PACKET_COUNTER => {
                exact(2)?;
                V::PacketCounter(Be::new(b).u16()?)
            }
            SAMPLE_TIME_FINE => {
                exact(4)?;
                V::SampleTimeFine(Be::new(b).u32()?)
            }
            SAMPLE_TIME_COARSE => {
                exact(4)?;
                V::SampleTimeCoarse(Be::new(b).u32()?)
            }
            BARO_PRESSURE => {
                exact(4)?;
                V::BaroPressure(Be::new(b).u32()?)
            }
            STATUS_BYTE => {
                exact(1)?;
                V::StatusByte(Be::new(b).u8()?)
            }
            STATUS_WORD => {
                exact(4)?;
                V::StatusWord(Be::new(b).u32()?)
            }
            UTC_TIME => {
                exact(12)?;
                let mut r = Be::new(b);
                V::UtcTime(UtcTime {
                    ns: r.u32()?,
                    year: r.u16()?,
                    month: r.u8()?,
                    day: r.u8()?,
                    hour: r.u8()?,
                    minute: r.u8()?,
                    second: r.u8()?,
                    flags: r.u8()?,
                })
            }
            GNSS_PVT_DATA => V::GnssPvtData(GnssPvtData::read(b)?),
            _ => V::Raw(b.to_vec()),
        };
        Some(Self { id, value })
    }

    /// Appends the item `[id][len][value]` (floating values in the id's
    /// precision).
    pub fn encode(&self, out: &mut Vec<u8>) {
        use Mtdata2Value as V;
        out.extend_from_slice(&self.id.0.to_be_bytes());
        let len_at = out.len();
        out.push(0);
        let p = self.id.precision();
        let fl = |v: &[f64], out: &mut Vec<u8>| v.iter().for_each(|x| p.write(*x, out));
        match &self.value {
            V::Temperature(v) | V::AltitudeEllipsoid(v) => fl(&[*v], out),
            V::LatLon(v) => fl(v, out),
            V::EulerAngles(v)
            | V::DeltaV(v)
            | V::Acceleration(v)
            | V::FreeAcceleration(v)
            | V::AccelerationHr(v)
            | V::PositionEcef(v)
            | V::RateOfTurn(v)
            | V::RateOfTurnHr(v)
            | V::MagneticField(v)
            | V::VelocityXyz(v) => fl(v, out),
            V::Quaternion(v) | V::DeltaQ(v) => fl(v, out),
            V::RotationMatrix(v) => fl(v, out),
            V::PacketCounter(v) => out.extend_from_slice(&v.to_be_bytes()),
            V::SampleTimeFine(v)
            | V::SampleTimeCoarse(v)
            | V::BaroPressure(v)
            | V::StatusWord(v) => out.extend_from_slice(&v.to_be_bytes()),
            V::StatusByte(v) => out.push(*v),
            V::UtcTime(t) => {
                out.extend_from_slice(&t.ns.to_be_bytes());
                out.extend_from_slice(&t.year.to_be_bytes());
                out.extend_from_slice(&[t.month, t.day, t.hour, t.minute, t.second, t.flags]);
            }
            V::GnssPvtData(g) => g.write(out),
            V::Raw(b) => out.extend_from_slice(b.get(..255).unwrap_or(b)),
        }
        let n = out.len() - len_at - 1;
        if let Some(slot) = out.get_mut(len_at) {
            *slot = n.min(255) as u8;
        }
    }
}

impl std::fmt::Display for Mtdata2Item {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        use Mtdata2Value as V;
        write!(f, "{}:", self.id.name())?;
        let list = |f: &mut std::fmt::Formatter<'_>, v: &[f64]| -> std::fmt::Result {
            for x in v {
                write!(f, " {x}")?;
            }
            Ok(())
        };
        match &self.value {
            V::Temperature(v) | V::AltitudeEllipsoid(v) => write!(f, " {v}"),
            V::LatLon(v) => list(f, v),
            V::EulerAngles(v)
            | V::DeltaV(v)
            | V::Acceleration(v)
            | V::FreeAcceleration(v)
            | V::AccelerationHr(v)
            | V::PositionEcef(v)
            | V::RateOfTurn(v)
            | V::RateOfTurnHr(v)
            | V::MagneticField(v)
            | V::VelocityXyz(v) => list(f, v),
            V::Quaternion(v) | V::DeltaQ(v) => list(f, v),
            V::RotationMatrix(v) => list(f, v),
            V::PacketCounter(v) => write!(f, " {v}"),
            V::SampleTimeFine(v) | V::SampleTimeCoarse(v) | V::BaroPressure(v) => {
                write!(f, " {v}")
            }
            V::StatusByte(v) => write!(f, " {v:08b}"),
            V::StatusWord(v) => write!(f, " {v:032b}"),
            V::UtcTime(t) => write!(
                f,
                " {:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:09}Z",
                t.year, t.month, t.day, t.hour, t.minute, t.second, t.ns
            ),
            V::GnssPvtData(g) => write!(
                f,
                " lat {} lon {} height {} mm fix {} sats {}",
                f64::from(g.lat) * 1e-7,
                f64::from(g.lon) * 1e-7,
                g.height,
                g.fix_type,
                g.num_sv
            ),
            V::Raw(b) => {
                for x in b {
                    write!(f, " {x:02x}")?;
                }
                Ok(())
            }
        }
    }
}

/// Parses an MTData2 body into items. Items whose size does not fit their
/// type, and a body that ends inside an item, are counted as `mtdata2_item`
/// and skipped; the items before them are kept.
pub fn parse_mtdata2(data: &[u8], rejections: &mut Rejections) -> Vec<Mtdata2Item> {
    let mut items = Vec::new();
    let mut i = 0usize;
    while i < data.len() {
        let (Some(&hi), Some(&lo), Some(&n)) = (data.get(i), data.get(i + 1), data.get(i + 2))
        else {
            rejections.count("mtdata2_item");
            break;
        };
        let start = i + 3;
        let end = start + usize::from(n);
        let Some(value) = data.get(start..end) else {
            rejections.count("mtdata2_item");
            break;
        };
        match Mtdata2Item::decode(DataId(u16::from_be_bytes([hi, lo])), value) {
            Some(item) => items.push(item),
            None => rejections.count("mtdata2_item"),
        }
        i = end;
    }
    items
}

/// Appends the MTData2 body of `items`.
pub fn encode_mtdata2(items: &[Mtdata2Item], out: &mut Vec<u8>) {
    for item in items {
        item.encode(out);
    }
}

/// One entry of an output configuration (SetOutputConfiguration data).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputConfigItem {
    /// Which data, in which precision.
    pub id: DataId,
    /// Output rate, Hz; [`RATE_EVERY_MESSAGE`] (0xFFFF, "Max") attaches it
    /// to every message.
    pub rate: u16,
}

impl OutputConfigItem {
    /// The rate in Hz, `None` for "in every message".
    pub fn rate_hz(&self) -> Option<u16> {
        (self.rate != RATE_EVERY_MESSAGE).then_some(self.rate)
    }
}

/// Parses SetOutputConfiguration data (`[id u16][rate u16]`...); `None`
/// when its length is not a multiple of 4.
pub fn parse_output_configuration(data: &[u8]) -> Option<Vec<OutputConfigItem>> {
    let chunks = data.chunks_exact(4);
    if !chunks.remainder().is_empty() {
        return None;
    }
    Some(
        chunks
            .map(|c| OutputConfigItem {
                id: DataId(u16::from_be_bytes([c[0], c[1]])),
                rate: u16::from_be_bytes([c[2], c[3]]),
            })
            .collect(),
    )
}

/// Appends SetOutputConfiguration data for `items`.
pub fn encode_output_configuration(items: &[OutputConfigItem], out: &mut Vec<u8>) {
    for it in items {
        out.extend_from_slice(&it.id.0.to_be_bytes());
        out.extend_from_slice(&it.rate.to_be_bytes());
    }
}

// ---------------------------------------------------------------------------
// Host side

/// Settings of an Xbus link (a `[device.xbus]`-style table).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct XbusSettings {
    /// Configure the device on connect (GoToConfig, SetOutputConfiguration,
    /// GoToMeasurement); `false` takes the stream as it comes.
    pub configure: bool,
    /// Output rate to configure, Hz (MTi devices accept divisors of their
    /// maximum rate, e.g. 400 or 100).
    pub rate_hz: u16,
    /// Precision of the floating outputs to configure.
    pub precision: Precision,
    /// Also configure RateOfTurn (0x8020).
    pub gyro: bool,
    /// Also configure Temperature (0x0810).
    pub temperature: bool,
}

impl Default for XbusSettings {
    fn default() -> Self {
        Self {
            configure: true,
            rate_hz: 100,
            precision: Precision::Float32,
            gyro: true,
            temperature: false,
        }
    }
}

impl XbusSettings {
    /// Passive settings: no configuration exchange.
    pub fn passive() -> Self {
        Self {
            configure: false,
            ..Self::default()
        }
    }

    /// Checks the values; the message names the bad key.
    pub fn validate(&self) -> Result<(), String> {
        if self.rate_hz == 0 || self.rate_hz > 2000 {
            return Err(format!(
                "xbus rate_hz = {} is outside 1..=2000 (MTi devices support divisors of 400 or 2000 Hz, e.g. 100)",
                self.rate_hz
            ));
        }
        Ok(())
    }

    /// The output configuration these settings request.
    pub fn output_configuration(&self) -> Vec<OutputConfigItem> {
        let rate = self.rate_hz.clamp(1, 2000);
        let mut items = vec![
            OutputConfigItem {
                id: DataId(data_type::PACKET_COUNTER),
                rate: RATE_EVERY_MESSAGE,
            },
            OutputConfigItem {
                id: DataId(data_type::SAMPLE_TIME_FINE),
                rate: RATE_EVERY_MESSAGE,
            },
            OutputConfigItem {
                id: DataId::new(data_type::ACCELERATION, self.precision),
                rate,
            },
        ];
        if self.gyro {
            items.push(OutputConfigItem {
                id: DataId::new(data_type::RATE_OF_TURN, self.precision),
                rate,
            });
        }
        if self.temperature {
            items.push(OutputConfigItem {
                id: DataId::new(data_type::TEMPERATURE, self.precision),
                rate,
            });
        }
        items
    }
}

/// Resends of an unanswered command before giving up.
const MAX_RESENDS: u32 = 5;
/// Silence, s, after which an unanswered command is resent.
const RESEND_AFTER_S: f64 = 0.5;
/// Bytes received without the expected answer before a resend.
const PATIENCE_BYTES: usize = 16_384;
/// Largest PacketCounter step taken without confirmation by the next
/// message (a bigger one is held until the stream confirms it).
const MAX_PLAUSIBLE_STEP: u32 = 1000;

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    /// Awaiting the acknowledgement `ack` of `command` (sent with `data`).
    Awaiting {
        command: u8,
        ack: u8,
        data: Vec<u8>,
    },
    Streaming,
    Failed(String),
}

/// A device counter unwrapper that stays monotonic across device restarts.
#[derive(Debug, Clone)]
struct SessionCounter {
    bits: u32,
    unwrap: CounterUnwrapper,
    offset: u64,
    origin: Option<u64>,
    last: Option<u64>,
    has_previous: bool,
}

impl SessionCounter {
    fn new(bits: u32) -> Self {
        Self {
            bits,
            unwrap: CounterUnwrapper::new(bits),
            offset: 0,
            origin: Some(0),
            last: None,
            has_previous: false,
        }
    }

    /// `(value, step, repeat)`: step 0 for the first value and for repeats;
    /// `repeat` when the raw value did not move forward.
    fn push(&mut self, raw: u64) -> (u64, u64, bool) {
        let (u, step) = self.unwrap.push(raw);
        let repeat = step == 0 && self.has_previous;
        self.has_previous = true;
        let origin = *self.origin.get_or_insert(u);
        let v = self.offset.saturating_add(u.saturating_sub(origin));
        self.last = Some(v);
        (v, step, repeat)
    }

    /// A new device session: continue after the last value.
    fn restart(&mut self) {
        self.unwrap.reset();
        self.has_previous = false;
        if let Some(last) = self.last {
            self.offset = last.saturating_add(1);
            self.origin = None;
        }
    }

    /// Forget everything (a new link).
    fn clear(&mut self) {
        *self = Self::new(self.bits);
    }
}

/// The host side of Xbus (see the module documentation).
#[derive(Debug, Clone)]
pub struct XbusDecoder {
    settings: XbusSettings,
    framer: FrameDecoder,
    rejections: Rejections,
    phase: Phase,
    resends: u32,
    last_idle_s: f64,
    idle_bucket: u64,
    bytes_since_command: usize,
    ignored_mtdata2: u64,
    counter: SessionCounter,
    time: SessionCounter,
    held: Option<Reading>,
    ref_counter: Option<u16>,
    ref_ticks: Option<u32>,
    last_seq: Option<u64>,
    pending_missing: u64,
    rejections_at_sample: u64,
    mtdata2_seen: u64,
    with_acc: u64,
    with_counter: u64,
    legacy_mtdata: u64,
    last_device_error: Option<u8>,
    rate_hz: Option<f64>,
    last_sample_ticks: Option<u64>,
}

impl XbusDecoder {
    /// A decoder with `settings` (rate clamped to 1..=2000 Hz; see
    /// [`XbusSettings::validate`]).
    pub fn new(settings: XbusSettings) -> Self {
        let mut settings = settings;
        settings.rate_hz = settings.rate_hz.clamp(1, 2000);
        let rate_hz = settings.configure.then_some(f64::from(settings.rate_hz));
        Self {
            phase: if settings.configure {
                // Until on_connect sends GoToConfig.
                Phase::Awaiting {
                    command: mid::GO_TO_CONFIG,
                    ack: mid::GO_TO_CONFIG_ACK,
                    data: Vec::new(),
                }
            } else {
                Phase::Streaming
            },
            settings,
            framer: FrameDecoder::new(),
            rejections: Rejections::default(),
            resends: 0,
            last_idle_s: 0.0,
            idle_bucket: 0,
            bytes_since_command: 0,
            ignored_mtdata2: 0,
            counter: SessionCounter::new(16),
            time: SessionCounter::new(32),
            held: None,
            ref_counter: None,
            ref_ticks: None,
            last_seq: None,
            pending_missing: 0,
            rejections_at_sample: 0,
            mtdata2_seen: 0,
            with_acc: 0,
            with_counter: 0,
            legacy_mtdata: 0,
            last_device_error: None,
            rate_hz,
            last_sample_ticks: None,
        }
    }

    /// A passive decoder (files, devices configured elsewhere).
    pub fn passive() -> Self {
        Self::new(XbusSettings::passive())
    }

    /// The settings in use.
    pub fn settings(&self) -> &XbusSettings {
        &self.settings
    }

    /// MTData2 messages ignored because they arrived during configuration.
    pub fn ignored_while_configuring(&self) -> u64 {
        self.ignored_mtdata2
    }

    /// The input has ended (a file): decode what the buffer still hides.
    pub fn finish(&mut self, out: &mut Vec<DeviceSample>) {
        let mut sink = Vec::new();
        while let Some(m) = self.framer.next_frame(&mut self.rejections, true) {
            self.handle(m, out, &mut sink);
        }
        self.framer.reset();
        // A held jump can no longer be confirmed or refuted: keep it.
        if let Some(h) = self.held.take() {
            self.accept(h, out);
        }
    }

    fn send(&mut self, command: u8, ack: u8, data: Vec<u8>, to_device: &mut Vec<u8>) {
        encode_frame(command, &data, to_device);
        self.phase = Phase::Awaiting { command, ack, data };
        self.resends = 0;
        self.bytes_since_command = 0;
    }

    fn start_configuration(&mut self, to_device: &mut Vec<u8>) {
        self.send(
            mid::GO_TO_CONFIG,
            mid::GO_TO_CONFIG_ACK,
            Vec::new(),
            to_device,
        );
    }

    /// The pending command got no answer: resend it, or fail.
    fn retry(&mut self, to_device: &mut Vec<u8>) {
        let Phase::Awaiting { command, data, .. } = &self.phase else {
            return;
        };
        if self.resends >= MAX_RESENDS {
            let heard = if self.ignored_mtdata2 > 0 {
                format!(
                    "; the device streams MTData2 ({} messages) but ignores commands: is another program configuring it, or is its receive line unconnected?",
                    self.ignored_mtdata2
                )
            } else if self.rejections.total() > 0 {
                format!(
                    "; bytes arrive but no valid Xbus frame ({}): the baud rate is probably wrong",
                    self.rejections
                )
            } else {
                "; nothing arrived at all".to_string()
            };
            self.phase = Phase::Failed(format!(
                "no answer from the Xsens device to {} (0x{:02X}) after {} tries: check the serial port, the baud rate (MTi default 115200 bit/s) and that the device is powered{}",
                mid_name(*command),
                command,
                self.resends + 1,
                heard
            ));
            return;
        }
        encode_frame(*command, data, to_device);
        self.resends += 1;
        self.bytes_since_command = 0;
    }

    fn handle(&mut self, m: XbusMessage, out: &mut Vec<DeviceSample>, to_device: &mut Vec<u8>) {
        match m.mid {
            mid::MTDATA2 => {
                if self.phase == Phase::Streaming {
                    self.on_mtdata2(&m.data, out);
                } else {
                    self.ignored_mtdata2 += 1;
                }
            }
            mid::MTDATA => self.legacy_mtdata += 1,
            mid::WAKE_UP => {
                // The device has just powered up: a new session.
                self.new_session();
                if self.settings.configure {
                    encode_frame(mid::WAKE_UP_ACK, &[], to_device);
                    self.start_configuration(to_device);
                }
            }
            mid::ERROR => {
                let code = m.data.first().copied().unwrap_or(0);
                if let Phase::Awaiting { command, .. } = &self.phase {
                    self.phase = Phase::Failed(format!(
                        "the Xsens device answered {} (0x{:02X}) with error {} ({}){}",
                        mid_name(*command),
                        command,
                        code,
                        error_code_text(code),
                        if *command == mid::SET_OUTPUT_CONFIGURATION {
                            ": check rate_hz, precision and the optional outputs (gyro, temperature) against the device model"
                        } else {
                            ""
                        }
                    ));
                } else {
                    self.rejections.count("error_message");
                    self.last_device_error = Some(code);
                }
            }
            ack => {
                let Phase::Awaiting { ack: expected, .. } = &self.phase else {
                    return;
                };
                if ack != *expected {
                    return;
                }
                match ack {
                    mid::GO_TO_CONFIG_ACK => {
                        let mut data = Vec::new();
                        encode_output_configuration(
                            &self.settings.output_configuration(),
                            &mut data,
                        );
                        self.send(
                            mid::SET_OUTPUT_CONFIGURATION,
                            mid::SET_OUTPUT_CONFIGURATION_ACK,
                            data,
                            to_device,
                        );
                    }
                    mid::SET_OUTPUT_CONFIGURATION_ACK => {
                        // The acknowledgement echoes what the device adopted.
                        if let Some(items) = parse_output_configuration(&m.data) {
                            if let Some(acc) = items
                                .iter()
                                .find(|i| i.id.data_type() == data_type::ACCELERATION)
                                .and_then(OutputConfigItem::rate_hz)
                            {
                                self.rate_hz = Some(f64::from(acc));
                            } else if !items.is_empty() {
                                self.phase = Phase::Failed(
                                    "the Xsens device did not adopt Acceleration (0x4020) in its output configuration: check precision and rate_hz against the device model".to_string(),
                                );
                                return;
                            }
                        }
                        self.send(
                            mid::GO_TO_MEASUREMENT,
                            mid::GO_TO_MEASUREMENT_ACK,
                            Vec::new(),
                            to_device,
                        );
                    }
                    _ => {
                        self.phase = Phase::Streaming;
                        self.new_session();
                    }
                }
            }
        }
    }

    /// Starts a new device session: counters continue after their last
    /// values, the plausibility reference is forgotten.
    fn new_session(&mut self) {
        self.counter.restart();
        self.time.restart();
        self.last_sample_ticks = None;
        self.ref_counter = None;
        self.ref_ticks = None;
        self.held = None;
    }

    /// Whether `r` plausibly follows the reference `(counter, ticks)`: the
    /// PacketCounter moves forward by 1..=MAX_PLAUSIBLE_STEP and, for an
    /// inertial message, SampleTimeFine moves forward by at most 2 s per
    /// counter step.
    fn plausible(r: &Reading, ref_counter: Option<u16>, ref_ticks: Option<u32>) -> bool {
        let mut step = 1u32;
        if let (Some(c), Some(c0)) = (r.counter, ref_counter) {
            step = u32::from(c.wrapping_sub(c0));
            if step == 0 || step > MAX_PLAUSIBLE_STEP {
                return false;
            }
        }
        if r.inertial() {
            if let (Some(t), Some(t0)) = (r.ticks, ref_ticks) {
                let dt = t.wrapping_sub(t0);
                if dt >= 1 << 31 || u64::from(dt) > u64::from(step) * 20_000 {
                    return false;
                }
            }
        }
        true
    }

    fn on_mtdata2(&mut self, data: &[u8], out: &mut Vec<DeviceSample>) {
        use Mtdata2Value as V;
        self.mtdata2_seen += 1;
        let items = parse_mtdata2(data, &mut self.rejections);
        let mut r = Reading::default();
        for item in &items {
            match &item.value {
                V::PacketCounter(c) => r.counter = Some(*c),
                V::SampleTimeFine(t) => r.ticks = Some(*t),
                V::Acceleration(a) => r.acc = Some(*a),
                V::RateOfTurn(w) => r.gyr = Some(*w),
                V::Temperature(t) => r.temperature = Some(*t),
                _ => {}
            }
        }
        if r.acc.is_some() {
            self.with_acc += 1;
        }
        if r.counter.is_some() {
            self.with_counter += 1;
        }
        if Self::plausible(&r, self.ref_counter, self.ref_ticks) {
            if self.held.take().is_some() {
                // A lone jump that the stream did not follow: damage that
                // passed the 8-bit checksum.
                self.rejections.count("counter_jump");
            }
            self.accept(r, out);
            return;
        }
        match self.held.take() {
            Some(h) if Self::plausible(&r, h.counter, h.ticks) => {
                // Two messages agree on the jump: it is real.
                let backwards = match (h.counter, self.ref_counter) {
                    (Some(c), Some(c0)) => {
                        let d = c.wrapping_sub(c0);
                        d == 0 || d >= 1 << 15
                    }
                    _ => false,
                } || match (h.ticks, self.ref_ticks) {
                    (Some(t), Some(t0)) => t.wrapping_sub(t0) >= 1 << 31,
                    _ => false,
                };
                if backwards {
                    // The device restarted (or was replaced).
                    self.new_session();
                }
                self.accept(h, out);
                self.accept(r, out);
            }
            Some(_) => {
                self.rejections.count("counter_jump");
                self.held = Some(r);
            }
            None => self.held = Some(r),
        }
    }

    /// Takes `r` into the sequence and emits its sample if it has one.
    fn accept(&mut self, r: Reading, out: &mut Vec<DeviceSample>) {
        let seq = match r.counter {
            Some(c) => {
                self.ref_counter = Some(c);
                let (v, step, _) = self.counter.push(u64::from(c));
                self.pending_missing += step.saturating_sub(1);
                v
            }
            None => self.last_seq.map_or(0, |l| l.saturating_add(1)),
        };
        if !r.inertial() {
            // GNSS-only or orientation-only message: it used a counter value
            // but carries no inertial sample (and its SampleTimeFine may be
            // arbitrary).
            return;
        }
        if r.ticks.is_some() {
            self.ref_ticks = r.ticks;
        }
        let device_ticks = r.ticks.map(|t| self.time.push(u64::from(t)).0);
        let missing = std::mem::take(&mut self.pending_missing);
        if !self.settings.configure {
            if let (Some(now), Some(prev)) = (device_ticks, self.last_sample_ticks) {
                if missing == 0 && now > prev {
                    self.rate_hz = Some(SAMPLE_TIME_FINE_HZ / (now - prev) as f64);
                }
            }
        }
        self.last_sample_ticks = device_ticks;
        // Monotonic even for a stream that mixes messages with and without
        // PacketCounter.
        let seq = match self.last_seq {
            Some(l) if seq <= l => l.saturating_add(1),
            _ => seq,
        };
        self.last_seq = Some(seq);
        let total = self.rejections.total();
        out.push(DeviceSample {
            counter: seq,
            device_time_s: device_ticks.map(|t| t as f64 / SAMPLE_TIME_FINE_HZ),
            acc: r.acc,
            gyr: r.gyr,
            temperature_c: r.temperature,
            missing_before: missing,
            corrupt_before: total != self.rejections_at_sample,
        });
        self.rejections_at_sample = total;
    }
}

/// What the decoder takes from one MTData2 message.
#[derive(Debug, Clone, Copy, Default)]
struct Reading {
    counter: Option<u16>,
    ticks: Option<u32>,
    acc: Option<[f64; 3]>,
    gyr: Option<[f64; 3]>,
    temperature: Option<f64>,
}

impl Reading {
    fn inertial(&self) -> bool {
        self.acc.is_some() || self.gyr.is_some()
    }
}

impl Protocol for XbusDecoder {
    fn name(&self) -> &'static str {
        "xbus"
    }

    fn finish(&mut self, out: &mut Vec<DeviceSample>) {
        XbusDecoder::finish(self, out);
    }

    fn on_connect(&mut self, to_device: &mut Vec<u8>) {
        self.framer.reset();
        self.counter.clear();
        self.time.clear();
        self.new_session();
        self.last_seq = None;
        self.pending_missing = 0;
        self.ignored_mtdata2 = 0;
        self.rejections_at_sample = self.rejections.total();
        if self.settings.configure {
            self.start_configuration(to_device);
        } else {
            self.phase = Phase::Streaming;
        }
    }

    fn push(&mut self, bytes: &[u8], out: &mut Vec<DeviceSample>, to_device: &mut Vec<u8>) {
        for chunk in bytes.chunks(FEED_CHUNK) {
            self.framer.feed(chunk);
            while let Some(m) = self.framer.next_frame(&mut self.rejections, false) {
                self.handle(m, out, to_device);
            }
            if matches!(self.phase, Phase::Awaiting { .. }) {
                self.bytes_since_command += chunk.len();
                if self.bytes_since_command > PATIENCE_BYTES {
                    self.retry(to_device);
                }
            }
        }
        self.last_idle_s = 0.0;
        self.idle_bucket = 0;
    }

    /// Each 0.5 s of silence (counted from `idle_s`, which may grow across
    /// calls or restart with each call) resends the pending command; after 5
    /// resends the link is Failed.
    fn on_idle(&mut self, idle_s: f64, to_device: &mut Vec<u8>) {
        if !matches!(self.phase, Phase::Awaiting { .. }) || !idle_s.is_finite() {
            return;
        }
        if idle_s <= self.last_idle_s {
            // The transport restarted its silence clock: a new period.
            self.idle_bucket = 0;
        }
        self.last_idle_s = idle_s;
        let bucket = (idle_s / RESEND_AFTER_S).floor().max(0.0) as u64;
        if bucket > self.idle_bucket {
            self.idle_bucket = bucket;
            self.retry(to_device);
        }
    }

    fn state(&self) -> LinkState {
        match &self.phase {
            Phase::Awaiting { .. } => LinkState::Configuring,
            Phase::Streaming => LinkState::Streaming,
            Phase::Failed(m) => LinkState::Failed(m.clone()),
        }
    }

    fn rejections(&self) -> &Rejections {
        &self.rejections
    }

    fn rate_hz(&self) -> Option<f64> {
        self.rate_hz
    }

    fn advice(&self) -> Option<String> {
        if self.mtdata2_seen > 0 && self.with_acc == 0 {
            return Some(format!(
                "{} MTData2 messages arrived but none carries Acceleration (0x4020): add Acceleration (0x4020) to the output configuration (MT Manager, or let incline configure the device: configure = true)",
                self.mtdata2_seen
            ));
        }
        if self.mtdata2_seen == 0 && self.legacy_mtdata > 0 {
            return Some(
                "the device sends legacy MTData (0x32) messages: switch it to MTData2 output with Acceleration (0x4020), or set configure = true".to_string(),
            );
        }
        if let Some(code) = self.last_device_error {
            return Some(format!(
                "the Xsens device reported error {code} while streaming ({}): lower rate_hz or raise the baud rate if data overflowed",
                error_code_text(code)
            ));
        }
        if self.with_acc > 0 && self.with_counter == 0 {
            return Some(
                "MTData2 messages carry no PacketCounter (0x1020): add it to the output configuration so that lost samples can be counted".to_string(),
            );
        }
        None
    }
}

// ---------------------------------------------------------------------------
// Device side

/// The device identifier the model reports (an MTi-3-style id).
pub const EMULATED_DEVICE_ID: u32 = 0x0370_1A2B;
/// The product code the model reports.
pub const EMULATED_PRODUCT_CODE: &str = "MTi-3-8A7G6";

/// An emulated MTi (see the module documentation).
#[derive(Debug, Clone)]
pub struct XbusDevice {
    framer: FrameDecoder,
    rejections: Rejections,
    measuring: bool,
    config: Vec<OutputConfigItem>,
    rate_hz: u16,
    packet_counter: u16,
    sample_time_fine: u32,
    stf_origin: u32,
    sample_index: u64,
    temperature_c: f64,
}

impl Default for XbusDevice {
    fn default() -> Self {
        Self::new()
    }
}

impl XbusDevice {
    /// A device just powered up: measuring with PacketCounter,
    /// SampleTimeFine, Acceleration and RateOfTurn (Float32) at 100 Hz.
    pub fn new() -> Self {
        let settings = XbusSettings::default();
        Self::with_output_configuration(settings.output_configuration())
    }

    /// A measuring device with a stored output configuration `config`.
    pub fn with_output_configuration(config: Vec<OutputConfigItem>) -> Self {
        let mut d = Self {
            framer: FrameDecoder::new(),
            rejections: Rejections::default(),
            measuring: true,
            config: Vec::new(),
            rate_hz: 100,
            packet_counter: 0,
            sample_time_fine: 0,
            stf_origin: 0,
            sample_index: 0,
            temperature_c: 25.0,
        };
        d.adopt(config);
        d
    }

    /// The same device but in configuration mode (as after a WakeUpAck).
    pub fn in_config_mode(mut self) -> Self {
        self.measuring = false;
        self
    }

    /// The current output configuration.
    pub fn output_configuration(&self) -> &[OutputConfigItem] {
        &self.config
    }

    /// Sets the next PacketCounter (e.g. near its wrap, for tests).
    pub fn set_packet_counter(&mut self, value: u16) {
        self.packet_counter = value;
    }

    /// Sets the next SampleTimeFine, ticks.
    pub fn set_sample_time_fine(&mut self, ticks: u32) {
        self.sample_time_fine = ticks;
        self.stf_origin = ticks;
        self.sample_index = 0;
    }

    /// Sets the temperature the device reports, degrees Celsius.
    pub fn set_temperature(&mut self, celsius: f64) {
        self.temperature_c = celsius;
    }

    /// Bytes from the host that were not valid frames.
    pub fn rejections(&self) -> &Rejections {
        &self.rejections
    }

    /// Writes the WakeUp message a device sends at power-up.
    pub fn wake_up(&self, to_host: &mut Vec<u8>) {
        encode_frame(mid::WAKE_UP, &[], to_host);
    }

    fn adopt(&mut self, config: Vec<OutputConfigItem>) {
        self.rate_hz = config
            .iter()
            .filter_map(OutputConfigItem::rate_hz)
            .filter(|r| *r > 0)
            .max()
            .unwrap_or(100);
        self.config = config;
        self.stf_origin = self.sample_time_fine;
        self.sample_index = 0;
    }

    fn error(code: u8, to_host: &mut Vec<u8>) {
        encode_frame(mid::ERROR, &[code], to_host);
    }

    fn on_message(&mut self, m: &XbusMessage, to_host: &mut Vec<u8>) {
        match m.mid {
            mid::GO_TO_CONFIG => {
                self.measuring = false;
                encode_frame(mid::GO_TO_CONFIG_ACK, &[], to_host);
            }
            mid::GO_TO_MEASUREMENT => {
                self.measuring = true;
                encode_frame(mid::GO_TO_MEASUREMENT_ACK, &[], to_host);
            }
            mid::WAKE_UP_ACK => self.measuring = false,
            mid::RESET => {
                encode_frame(mid::RESET_ACK, &[], to_host);
                // Reboots into measurement mode.
                self.measuring = true;
            }
            mid::REQ_DID => {
                encode_frame(mid::DEVICE_ID, &EMULATED_DEVICE_ID.to_be_bytes(), to_host)
            }
            mid::REQ_PRODUCT_CODE => {
                encode_frame(mid::PRODUCT_CODE, EMULATED_PRODUCT_CODE.as_bytes(), to_host)
            }
            mid::REQ_FW_REV => {
                let mut d = vec![1, 12, 0];
                d.extend_from_slice(&42u32.to_be_bytes());
                d.extend_from_slice(&4711u32.to_be_bytes());
                encode_frame(mid::FIRMWARE_REV, &d, to_host);
            }
            mid::REQ_BAUDRATE if m.data.is_empty() => {
                // 0x02: 115200 bit/s.
                encode_frame(mid::BAUDRATE_ACK, &[0x02], to_host);
            }
            mid::SET_OUTPUT_CONFIGURATION => {
                if m.data.is_empty() {
                    let mut d = Vec::new();
                    encode_output_configuration(&self.config, &mut d);
                    encode_frame(mid::SET_OUTPUT_CONFIGURATION_ACK, &d, to_host);
                    return;
                }
                if self.measuring {
                    return Self::error(4, to_host);
                }
                let Some(items) = parse_output_configuration(&m.data) else {
                    return Self::error(33, to_host);
                };
                let valid = items.iter().all(|i| {
                    i.id.type_name().is_some()
                        && (i.rate == RATE_EVERY_MESSAGE || (1..=2000).contains(&i.rate))
                });
                if !valid || items.len() > 32 {
                    return Self::error(33, to_host);
                }
                let mut d = Vec::new();
                encode_output_configuration(&items, &mut d);
                self.adopt(items);
                encode_frame(mid::SET_OUTPUT_CONFIGURATION_ACK, &d, to_host);
            }
            _ => Self::error(4, to_host),
        }
    }
}

impl DeviceModel for XbusDevice {
    fn on_host_bytes(&mut self, bytes: &[u8], to_host: &mut Vec<u8>) {
        let mut msgs = Vec::new();
        self.framer.push(bytes, &mut self.rejections, &mut msgs);
        for m in &msgs {
            self.on_message(m, to_host);
        }
    }

    fn is_streaming(&self) -> bool {
        self.measuring
    }

    fn rate_hz(&self) -> f64 {
        f64::from(self.rate_hz)
    }

    /// One MTData2 with the configured items (those the model can produce:
    /// PacketCounter, SampleTimeFine, Acceleration, RateOfTurn when `gyr` is
    /// given, Temperature, StatusWord/StatusByte; others are left out), each
    /// at its configured rate. Nothing is written in configuration mode.
    fn encode_sample(&mut self, acc: [f64; 3], gyr: Option<[f64; 3]>, to_host: &mut Vec<u8>) {
        use Mtdata2Value as V;
        if !self.measuring {
            return;
        }
        let n = self.sample_index;
        let base = u64::from(self.rate_hz.max(1));
        let mut items = Vec::with_capacity(self.config.len());
        for c in &self.config {
            // An item at a lower rate appears when its own clock ticks.
            let due = match c.rate_hz() {
                None => true,
                Some(r) if u64::from(r) >= base => true,
                Some(r) => n == 0 || (n * u64::from(r)) / base != ((n - 1) * u64::from(r)) / base,
            };
            if !due {
                continue;
            }
            let value = match c.id.data_type() {
                data_type::PACKET_COUNTER => V::PacketCounter(self.packet_counter),
                data_type::SAMPLE_TIME_FINE => V::SampleTimeFine(self.sample_time_fine),
                data_type::ACCELERATION => V::Acceleration(acc),
                data_type::RATE_OF_TURN => match gyr {
                    Some(w) => V::RateOfTurn(w),
                    None => continue,
                },
                data_type::TEMPERATURE => V::Temperature(self.temperature_c),
                data_type::STATUS_WORD => V::StatusWord(0),
                data_type::STATUS_BYTE => V::StatusByte(0),
                _ => continue,
            };
            items.push(Mtdata2Item { id: c.id, value });
        }
        let mut data = Vec::new();
        encode_mtdata2(&items, &mut data);
        encode_frame(mid::MTDATA2, &data, to_host);
        self.packet_counter = self.packet_counter.wrapping_add(1);
        self.sample_index += 1;
        let ticks = (self.sample_index * 10_000) / base;
        self.sample_time_fine = self.stf_origin.wrapping_add(ticks as u32);
    }
}
