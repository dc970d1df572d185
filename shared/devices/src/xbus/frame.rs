//! Xbus frames: encoding, the scanner that finds them in a byte stream,
//! and message names ([`super`] has the format).

use super::*;
use crate::stream::Rejections;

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
    pub(super) fn feed(&mut self, chunk: &[u8]) {
        if self.pos > 0 {
            self.buf.drain(..self.pos);
            self.pos = 0;
        }
        self.buf.extend_from_slice(chunk);
    }

    /// The next frame in the buffer, counting what is skipped before it.
    pub(super) fn next_frame(
        &mut self,
        rejections: &mut Rejections,
        at_end: bool,
    ) -> Option<XbusMessage> {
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
