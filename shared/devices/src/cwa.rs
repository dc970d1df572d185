//! Axivity AX3 / AX6 `.cwa` recordings, the common research-grade body-worn
//! accelerometer format, decoded into [`Sample`]s.
//!
//! Layout (openmovement `Docs/ax3/cwa.h`, little-endian, packed): a 1024-byte
//! header block `"MD"`, then 512-byte data sectors `"AX"`, each carrying its
//! own format, rate, timestamp and a 16-bit word checksum (the sum of all 256
//! words is zero). Sample formats (`numAxesBPS`, top nibble = axes, bottom =
//! bytes per axis):
//!
//! - `0x30`: AX3 packed, 3 axes in one 32-bit word (3 x 10-bit signed and a
//!   2-bit left-shift exponent), 120 samples a sector;
//! - `0x32`: 3 x 16-bit signed accelerometer, 80 samples a sector;
//! - `0x62`: AX6, 16-bit gyroscope x,y,z then accelerometer x,y,z, 40 samples
//!   a sector (`0x92` adds a magnetometer, ignored here, 26 samples).
//!
//! Scales come from each sector's `lightScale` word (`AAAGGGLLLLLLLLLL`):
//! accelerometer 1/2^(8+A) g per count (AX3: 1/256), gyroscope range
//! 8000/2^G deg/s for 32768 counts (falling back on the header's
//! `sensorConfig`, then on 2000 deg/s).
//!
//! Time: each sector's RTC timestamp (whole seconds, plus a 1/65536 s
//! fraction when the top bit of `deviceFractional` is set) is valid at sample
//! index `timestampOffset` (corrected for the fraction) of that sector. These
//! anchors are joined piecewise linearly across runs of consecutive sectors, so
//! the sample times follow the device's true rate and strictly increase; a run
//! breaks at a gap in the sequence numbers, a change of session or rate, or an
//! implausible jump, and a lone sector uses its nominal rate.
//!
//! Damage is never fatal: a sector with a bad checksum, an unknown signature,
//! an impossible field or a truncated tail is skipped, counted
//! ([`SectorCounts`]) and the first few are listed ([`SectorProblem`]); erased
//! sectors and copies of the header are skipped and counted as `other`. Only
//! input without a `"MD"` header is an error ([`CwaError`]).

use std::io::Read;

use incline_filter::Sample;
use serde::Serialize;

use crate::STANDARD_GRAVITY;

/// Length of the header block, bytes.
pub const HEADER_LEN: usize = 1024;
/// Length of a data sector, bytes.
pub const SECTOR_LEN: usize = 512;
/// How many problem sectors a [`CwaInfo`] lists in detail.
pub const MAX_REPORTED_PROBLEMS: usize = 16;

/// Offset of the sample data in a sector.
const DATA_OFFSET: usize = 30;
/// Bytes of sample data in a sector.
const DATA_LEN: usize = 480;
/// Implied rate within this factor of the nominal one to join two sectors.
const RATE_TOLERANCE: f64 = 1.25;

/// Which device wrote the file (header `hardwareType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Hardware {
    /// AX3 (codes 0x00, 0xff, 0x17): accelerometer only.
    Ax3,
    /// AX6 (code 0x64): accelerometer and gyroscope.
    Ax6,
    /// Another code.
    Other(u8),
}

/// The file header (the 1024-byte `"MD"` block).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CwaHeader {
    /// Device type.
    pub hardware: Hardware,
    /// Device identifier (upper word included when set).
    pub device_id: u32,
    /// Session identifier.
    pub session_id: u32,
    /// Raw sampling-rate code (`samplingRate`: rate in the low nibble,
    /// range in the top two bits).
    pub rate_code: u8,
    /// Configured sampling rate, Hz: 3200 / 2^(15 - (code & 15)).
    pub sample_rate_hz: f64,
    /// Configured accelerometer range, +-g: 16 >> (code >> 6).
    pub accel_range_g: u32,
    /// Configured gyroscope range, +-deg/s (`sensorConfig`), if any.
    pub gyro_range_dps: Option<u32>,
    /// Firmware revision.
    pub firmware_revision: u8,
}

/// Sample layout of a data sector (`numAxesBPS`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum SampleFormat {
    /// `0x30`: 3 accelerometer axes packed in 32 bits (10-bit + exponent).
    Packed3,
    /// `0x32`: 3 x 16-bit accelerometer.
    Int16Acc,
    /// `0x62`: 3 x 16-bit gyroscope then 3 x 16-bit accelerometer.
    Int16GyrAcc,
    /// `0x92`: gyroscope, accelerometer, magnetometer (16-bit; magnetometer
    /// not decoded).
    Int16GyrAccMag,
}

impl SampleFormat {
    fn from_code(code: u8) -> Option<Self> {
        match code {
            0x30 => Some(Self::Packed3),
            0x32 => Some(Self::Int16Acc),
            0x62 => Some(Self::Int16GyrAcc),
            0x92 => Some(Self::Int16GyrAccMag),
            _ => None,
        }
    }

    /// Bytes per sample.
    pub fn bytes_per_sample(self) -> usize {
        match self {
            Self::Packed3 => 4,
            Self::Int16Acc => 6,
            Self::Int16GyrAcc => 12,
            Self::Int16GyrAccMag => 18,
        }
    }

    /// Samples in a full sector (120, 80, 40 or 26).
    pub fn samples_per_sector(self) -> usize {
        DATA_LEN / self.bytes_per_sample()
    }

    /// Whether samples carry a gyroscope.
    pub fn has_gyro(self) -> bool {
        matches!(self, Self::Int16GyrAcc | Self::Int16GyrAccMag)
    }
}

/// Why a sector was skipped as bad.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, thiserror::Error)]
pub enum SectorFault {
    /// The 16-bit word sum of the sector is not zero.
    #[error("checksum: word sum is {0:#06x}, not 0")]
    BadChecksum(u16),
    /// The sector starts with neither `"AX"`, `"MD"` nor erased bytes.
    #[error("unknown signature {0:#06x}")]
    BadSignature(u16),
    /// `packetLength` is not 508.
    #[error("packet length {0}, not 508")]
    BadLength(u16),
    /// `numAxesBPS` is not a known sample format.
    #[error("unknown sample format {0:#04x}")]
    UnknownFormat(u8),
    /// `sampleCount` is more than the sector holds.
    #[error("{count} samples, more than the {capacity} a sector holds")]
    TooManySamples {
        /// `sampleCount`.
        count: u16,
        /// Samples a full sector holds in its format.
        capacity: u16,
    },
    /// The packed timestamp is not a date and time.
    #[error("timestamp {0:#010x} is not a valid date and time")]
    BadTimestamp(u32),
    /// The sample rate is zero (old-format sectors keep it in `timestampOffset`).
    #[error("no sample rate (rate code {rate_code:#04x}, timestampOffset {offset})")]
    BadRate {
        /// `sampleRate` code.
        rate_code: u8,
        /// `timestampOffset`.
        offset: i16,
    },
    /// The file ends part-way through this sector.
    #[error("truncated: {0} of 512 bytes")]
    Truncated(usize),
}

/// A skipped bad sector.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SectorProblem {
    /// 0-based sector index after the header (byte offset 1024 + 512 index).
    pub sector: usize,
    /// What is wrong with it.
    pub fault: SectorFault,
}

/// What became of the sectors after the header.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SectorCounts {
    /// Complete 512-byte sectors after the header.
    pub sectors: usize,
    /// Data sectors decoded into samples.
    pub data_sectors: usize,
    /// `"AX"` sectors skipped for a bad checksum.
    pub bad_checksum: usize,
    /// `"AX"` sectors with a good checksum skipped for an impossible field
    /// (length, format, sample count, timestamp, rate).
    pub bad_field: usize,
    /// Sectors with an unknown signature.
    pub bad_signature: usize,
    /// Other sectors skipped: erased (all 0x00 or 0xff) and header copies.
    pub other: usize,
    /// Bytes of an incomplete final sector (0 if the file ends on a sector).
    pub truncated_bytes: usize,
}

impl SectorCounts {
    /// Bad sectors: checksum, signature and field faults (not `other`, nor a
    /// truncated tail).
    pub fn bad(&self) -> usize {
        self.bad_checksum + self.bad_field + self.bad_signature
    }
}

/// Everything about a decoded file but the samples.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CwaInfo {
    /// The header block.
    pub header: CwaHeader,
    /// Format of the first decoded data sector.
    pub format: Option<SampleFormat>,
    /// Accelerometer scale of the first decoded sector, counts per g.
    pub accel_counts_per_g: Option<u32>,
    /// Gyroscope range of the first decoded sector with a gyroscope, +-deg/s.
    pub gyro_range_dps: Option<u32>,
    /// Absolute time of the first sample (`t = 0`), Unix seconds (UTC as
    /// far as the device clock was set to UTC).
    pub start_unix_s: Option<f64>,
    /// Samples decoded.
    pub samples: usize,
    /// Mean rate from the sample times, (n - 1) / (t_last - t_first), Hz.
    pub measured_rate_hz: Option<f64>,
    /// Sector tallies.
    pub counts: SectorCounts,
    /// Breaks between runs of consecutive data sectors (gaps in sequence
    /// number, skipped sectors, session or rate changes, clock jumps).
    pub discontinuities: usize,
    /// Samples whose time is not after the previous one's (only possible at
    /// a discontinuity, when the device clock stepped back).
    pub time_backsteps: usize,
    /// The first [`MAX_REPORTED_PROBLEMS`] bad sectors.
    pub problems: Vec<SectorProblem>,
}

/// A decoded recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CwaRecording {
    /// Header, counts and timing.
    pub info: CwaInfo,
    /// The samples; `t` is seconds since the first sample, `gyr` is set for
    /// sectors with a gyroscope.
    pub samples: Vec<Sample>,
}

/// Why the bytes are not a `.cwa` file at all (sector damage is not an error).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CwaError {
    /// Fewer bytes than the 1024-byte header.
    #[error("too short for a .cwa file: {0} bytes, the header alone is 1024")]
    TooShort(usize),
    /// The file does not start with the `"MD"` header signature.
    #[error("not a .cwa file: starts with {0:#06x}, not \"MD\"")]
    NotCwa(u16),
}

/// Why [`read`] failed.
#[derive(Debug, thiserror::Error)]
pub enum CwaReadError {
    /// The reader failed.
    #[error("reading .cwa data: {0}")]
    Io(#[from] std::io::Error),
    /// The bytes are not a `.cwa` file.
    #[error(transparent)]
    Format(#[from] CwaError),
}

fn u16_at(b: &[u8], i: usize) -> u16 {
    match b.get(i..i + 2) {
        Some(&[a, c]) => u16::from_le_bytes([a, c]),
        _ => 0,
    }
}

fn u32_at(b: &[u8], i: usize) -> u32 {
    match b.get(i..i + 4) {
        Some(&[a, c, d, e]) => u32::from_le_bytes([a, c, d, e]),
        _ => 0,
    }
}

fn i16_at(b: &[u8], i: usize) -> i16 {
    u16_at(b, i) as i16
}

fn rate_hz(code: u8) -> f64 {
    3200.0 / f64::from(1u32 << (15 - u32::from(code & 0x0f)))
}

/// Gyro range for a 3-bit (sector) or 4-bit (header) code: 8000 / 2^n deg/s.
fn gyro_range(code: u8) -> Option<u32> {
    (1..=7).contains(&code).then(|| 8000u32 >> code)
}

/// Parses the 1024-byte header block.
pub fn parse_header(bytes: &[u8]) -> Result<CwaHeader, CwaError> {
    if bytes.len() < HEADER_LEN {
        return Err(CwaError::TooShort(bytes.len()));
    }
    let sig = u16_at(bytes, 0);
    if sig != u16::from_le_bytes(*b"MD") {
        return Err(CwaError::NotCwa(sig));
    }
    let hw = bytes[4];
    let hardware = match hw {
        0x00 | 0xff | 0x17 => Hardware::Ax3,
        0x64 => Hardware::Ax6,
        other => Hardware::Other(other),
    };
    let upper = u16_at(bytes, 11);
    let upper = if upper == 0xffff { 0 } else { upper };
    let device_id = u32::from(u16_at(bytes, 5)) | (u32::from(upper) << 16);
    let sensor_config = bytes[35];
    let gyro_range_dps = if sensor_config == 0x00 || sensor_config == 0xff {
        None
    } else {
        gyro_range(sensor_config & 0x0f)
    };
    let rate_code = bytes[36];
    Ok(CwaHeader {
        hardware,
        device_id,
        session_id: u32_at(bytes, 7),
        rate_code,
        sample_rate_hz: rate_hz(rate_code),
        accel_range_g: 16 >> (rate_code >> 6),
        gyro_range_dps,
        firmware_revision: bytes[41],
    })
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's
/// `days_from_civil`).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Unix seconds of a packed `YYYYYYMM MMDDDDDh hhhhmmmm mmssssss` time.
fn packed_time(v: u32) -> Option<i64> {
    let year = 2000 + i64::from((v >> 26) & 0x3f);
    let month = i64::from((v >> 22) & 0x0f);
    let day = i64::from((v >> 17) & 0x1f);
    let hours = i64::from((v >> 12) & 0x1f);
    let mins = i64::from((v >> 6) & 0x3f);
    let secs = i64::from(v & 0x3f);
    let leap = year % 4 == 0 && (year % 100 != 0 || year % 400 == 0);
    let month_days = match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        2 if leap => 29,
        2 => 28,
        _ => return None,
    };
    if day < 1 || day > month_days || hours > 23 || mins > 59 || secs > 59 {
        return None;
    }
    let t = days_from_civil(year, month, day) * 86_400 + hours * 3600 + mins * 60 + secs;
    Some(t)
}

/// A checked data sector, before its samples are decoded.
#[derive(Debug, Clone, Copy)]
struct DataSector {
    /// Byte offset of the sector in the file.
    offset: usize,
    session: u32,
    sequence: u32,
    rate_code: u8,
    rate: f64,
    format: SampleFormat,
    count: usize,
    /// Whole seconds of the timestamp, Unix.
    whole: i64,
    /// Fraction of a second of the timestamp.
    frac: f64,
    /// Sample index (from this sector's first) at which the timestamp holds.
    anchor: f64,
    accel_counts_per_g: u32,
    gyro_range_dps: Option<u32>,
    /// The sector's temperature, degC (`temperature` word at byte 20).
    temperature_c: f32,
}

/// A sector's temperature word (byte 20, low 10 bits) in degC: the
/// openmovement conversion `(raw * 150 - 20500) / 1000` (AX3 and AX6; what
/// actipy reads too).
fn temperature_c(raw: u16) -> f32 {
    (f32::from(raw & 0x03ff) * 150.0 - 20500.0) / 1000.0
}

enum Sector {
    Data(DataSector),
    Bad(SectorFault),
    Other,
}

fn classify(s: &[u8], offset: usize, header: &CwaHeader) -> Sector {
    let sig = u16_at(s, 0);
    if sig != u16::from_le_bytes(*b"AX") {
        if sig == u16::from_le_bytes(*b"MD")
            || s.iter().all(|&b| b == 0)
            || s.iter().all(|&b| b == 0xff)
        {
            return Sector::Other;
        }
        return Sector::Bad(SectorFault::BadSignature(sig));
    }
    let sum = s.chunks_exact(2).fold(0u16, |acc, w| {
        acc.wrapping_add(u16::from_le_bytes([w[0], w[1]]))
    });
    if sum != 0 {
        return Sector::Bad(SectorFault::BadChecksum(sum));
    }
    let length = u16_at(s, 2);
    if length != 508 {
        return Sector::Bad(SectorFault::BadLength(length));
    }
    let format_code = s[25];
    let Some(format) = SampleFormat::from_code(format_code) else {
        return Sector::Bad(SectorFault::UnknownFormat(format_code));
    };
    let count = u16_at(s, 28);
    let capacity = format.samples_per_sector();
    if usize::from(count) > capacity {
        return Sector::Bad(SectorFault::TooManySamples {
            count,
            capacity: capacity as u16,
        });
    }
    let stamp = u32_at(s, 14);
    let Some(whole) = packed_time(stamp) else {
        return Sector::Bad(SectorFault::BadTimestamp(stamp));
    };
    let rate_code = s[24];
    let ts_offset = i16_at(s, 26);
    let device_fractional = u16_at(s, 4);
    let (rate, mut anchor, mut frac) = if rate_code == 0 {
        // Very old format: timestampOffset holds the rate, the time is the first sample's.
        (f64::from(ts_offset), 0.0, 0.0)
    } else {
        (rate_hz(rate_code), f64::from(ts_offset), 0.0)
    };
    if rate <= 0.0 {
        return Sector::Bad(SectorFault::BadRate {
            rate_code,
            offset: ts_offset,
        });
    }
    if rate_code != 0 && device_fractional & 0x8000 != 0 {
        // The firmware moved timestampOffset back by the whole samples the
        // fraction accounts for (at the integer rate); undo that.
        let frac16 = i64::from(device_fractional & 0x7fff) << 1;
        anchor += ((frac16 * rate as i64) >> 16) as f64;
        frac = frac16 as f64 / 65536.0;
    }
    let light_scale = u16_at(s, 18);
    let accel_counts_per_g = 1u32 << (8 + u32::from(light_scale >> 13));
    let gyro_range_dps = format.has_gyro().then(|| {
        gyro_range(((light_scale >> 10) & 0x07) as u8)
            .or(header.gyro_range_dps)
            .unwrap_or(2000)
    });
    Sector::Data(DataSector {
        offset,
        session: u32_at(s, 6),
        sequence: u32_at(s, 10),
        rate_code,
        rate,
        format,
        count: usize::from(count),
        whole,
        frac,
        anchor,
        accel_counts_per_g,
        gyro_range_dps,
        temperature_c: temperature_c(u16_at(s, 20)),
    })
}

/// Sign-extends a 10-bit field and applies the exponent.
fn unpack10(v: u32, shift: u32, exponent: u32) -> i32 {
    let raw = ((v >> shift) & 0x3ff) as i32;
    ((raw ^ 0x200) - 0x200) << exponent
}

/// Appends the samples of one sector (times filled in later).
fn decode_samples(s: &[u8], d: &DataSector, out: &mut Vec<Sample>) {
    let acc_scale = STANDARD_GRAVITY / f64::from(d.accel_counts_per_g);
    let gyr_scale =
        f64::from(d.gyro_range_dps.unwrap_or(0)) / 32768.0 * std::f64::consts::PI / 180.0;
    let bps = d.format.bytes_per_sample();
    for i in 0..d.count {
        let at = DATA_OFFSET + i * bps;
        let sample = match d.format {
            SampleFormat::Packed3 => {
                let v = u32_at(s, at);
                let e = v >> 30;
                Sample {
                    t: 0.0,
                    acc: [
                        f64::from(unpack10(v, 0, e)) * acc_scale,
                        f64::from(unpack10(v, 10, e)) * acc_scale,
                        f64::from(unpack10(v, 20, e)) * acc_scale,
                    ],
                    gyr: None,
                }
            }
            SampleFormat::Int16Acc => Sample {
                t: 0.0,
                acc: [0, 2, 4].map(|k| f64::from(i16_at(s, at + k)) * acc_scale),
                gyr: None,
            },
            SampleFormat::Int16GyrAcc | SampleFormat::Int16GyrAccMag => Sample {
                t: 0.0,
                acc: [6, 8, 10].map(|k| f64::from(i16_at(s, at + k)) * acc_scale),
                gyr: Some([0, 2, 4].map(|k| f64::from(i16_at(s, at + k)) * gyr_scale)),
            },
        };
        out.push(sample);
    }
}

/// Whether two data sectors continue one another closely enough to join
/// their time anchors.
fn joins(a: &DataSector, b: &DataSector, a_start: f64, b_start: f64, base: i64) -> bool {
    if b.sequence != a.sequence.wrapping_add(1)
        || b.session != a.session
        || b.rate_code != a.rate_code
        || b.rate != a.rate
    {
        return false;
    }
    let di = (b_start + b.anchor) - (a_start + a.anchor);
    let dt = ((b.whole - base) as f64 + b.frac) - ((a.whole - base) as f64 + a.frac);
    if !(di > 0.0 && dt > 0.0) {
        return false;
    }
    let ratio = di / dt / a.rate;
    (1.0 / RATE_TOLERANCE..=RATE_TOLERANCE).contains(&ratio)
}

/// Decodes a whole `.cwa` file held in memory.
pub fn decode(bytes: &[u8]) -> Result<CwaRecording, CwaError> {
    let header = parse_header(bytes)?;
    let body = bytes.get(HEADER_LEN..).unwrap_or_default();
    let mut counts = SectorCounts {
        sectors: body.len() / SECTOR_LEN,
        truncated_bytes: body.len() % SECTOR_LEN,
        ..SectorCounts::default()
    };
    let mut problems = Vec::new();
    let note = |problems: &mut Vec<SectorProblem>, sector: usize, fault: SectorFault| {
        if problems.len() < MAX_REPORTED_PROBLEMS {
            problems.push(SectorProblem { sector, fault });
        }
    };

    // Pass 1: check every sector.
    let mut data: Vec<DataSector> = Vec::new();
    for (k, s) in body.chunks_exact(SECTOR_LEN).enumerate() {
        match classify(s, HEADER_LEN + k * SECTOR_LEN, &header) {
            Sector::Data(d) => data.push(d),
            Sector::Other => counts.other += 1,
            Sector::Bad(fault) => {
                match fault {
                    SectorFault::BadChecksum(_) => counts.bad_checksum += 1,
                    SectorFault::BadSignature(_) => counts.bad_signature += 1,
                    _ => counts.bad_field += 1,
                }
                note(&mut problems, k, fault);
            }
        }
    }
    if counts.truncated_bytes > 0 {
        note(
            &mut problems,
            counts.sectors,
            SectorFault::Truncated(counts.truncated_bytes),
        );
    }
    counts.data_sectors = data.len();

    // Pass 2: samples, then times from the anchors of runs of joined sectors.
    let total: usize = data.iter().map(|d| d.count).sum();
    let mut samples = Vec::with_capacity(total);
    let mut starts = Vec::with_capacity(data.len());
    for d in &data {
        starts.push(samples.len() as f64);
        let s = bytes
            .get(d.offset..d.offset + SECTOR_LEN)
            .unwrap_or_default();
        decode_samples(s, d, &mut samples);
    }
    let base = data.first().map_or(0, |d| d.whole);
    // (global sample index, time since `base`) of each sector's anchor.
    let anchors: Vec<(f64, f64)> = data
        .iter()
        .zip(&starts)
        .map(|(d, &st)| (st + d.anchor, (d.whole - base) as f64 + d.frac))
        .collect();
    let mut discontinuities = 0;
    let mut run_start = 0;
    for k in 0..data.len() {
        let run_ends = match (data.get(k), data.get(k + 1), starts.get(k + 1)) {
            (Some(a), Some(b), Some(&b_start)) => !joins(a, b, starts[k], b_start, base),
            _ => true,
        };
        if !run_ends {
            continue;
        }
        if k + 1 < data.len() {
            discontinuities += 1;
        }
        // Sectors run_start..=k form a run: interpolate between consecutive
        // anchors, extrapolate beyond the first and last.
        let run = run_start..k + 1;
        let first = starts[run_start] as usize;
        let end = first + data[run.clone()].iter().map(|d| d.count).sum::<usize>();
        let run_anchors = &anchors[run.clone()];
        let nominal = 1.0 / data[run_start].rate;
        let mut m = 0;
        for j in first..end {
            let jf = j as f64;
            while m + 2 < run_anchors.len() && jf >= run_anchors[m + 1].0 {
                m += 1;
            }
            let (i0, t0) = run_anchors[m];
            let step = match run_anchors.get(m + 1) {
                Some(&(i1, t1)) => (t1 - t0) / (i1 - i0),
                None => nominal,
            };
            if let Some(s) = samples.get_mut(j) {
                s.t = t0 + (jf - i0) * step;
            }
        }
        run_start = k + 1;
    }

    let mut time_backsteps = 0;
    for w in samples.windows(2) {
        if w[1].t <= w[0].t || w[1].t.is_nan() {
            time_backsteps += 1;
        }
    }
    let t0 = samples.first().map(|s| s.t);
    if let Some(t0) = t0 {
        for s in &mut samples {
            s.t -= t0;
        }
    }
    let measured_rate_hz = match samples.last() {
        Some(last) if samples.len() > 1 && last.t > 0.0 => {
            Some((samples.len() - 1) as f64 / last.t)
        }
        _ => None,
    };
    let info = CwaInfo {
        format: data.first().map(|d| d.format),
        accel_counts_per_g: data.first().map(|d| d.accel_counts_per_g),
        gyro_range_dps: data.iter().find_map(|d| d.gyro_range_dps),
        start_unix_s: t0.map(|t| base as f64 + t),
        samples: samples.len(),
        measured_rate_hz,
        counts,
        discontinuities,
        time_backsteps,
        problems,
        header,
    };
    Ok(CwaRecording { info, samples })
}

/// Reads a whole `.cwa` file from a reader into memory and decodes it.
pub fn read<R: Read>(mut reader: R) -> Result<CwaRecording, CwaReadError> {
    let mut bytes = Vec::new();
    reader.read_to_end(&mut bytes)?;
    Ok(decode(&bytes)?)
}

/// Streaming `.cwa` decoder: sectors pushed in any chunks, samples out in
/// file order with exactly the times [`decode`] gives, holding only the
/// sectors whose sample times still depend on a later anchor (normally one
/// or two) and the anchors of the current run from the sample being timed
/// on. Memory does not grow with the file.
#[derive(Debug)]
pub struct CwaStream {
    header: CwaHeader,
    counts: SectorCounts,
    problems: Vec<SectorProblem>,
    /// Bytes of an incomplete sector.
    part: Vec<u8>,
    first: Option<DataSector>,
    gyro_range_dps: Option<u32>,
    base: i64,
    /// The last data sector and its global start (sample index).
    last: Option<(DataSector, f64)>,
    /// Anchors of the current run, from `anchors_from` on: (index, time).
    anchors: std::collections::VecDeque<(f64, f64)>,
    /// Index (in the run) of the anchor segment in use.
    m: usize,
    nominal: f64,
    /// Samples decoded, not yet timed; the first has global index `next_j`.
    pending: std::collections::VecDeque<Sample>,
    next_j: usize,
    /// Samples decoded so far (the next sector's start).
    decoded: usize,
    discontinuities: usize,
    time_backsteps: usize,
    prev_t: Option<f64>,
    t0: Option<f64>,
    emitted: usize,
    last_t: f64,
    finished: bool,
    /// Per data sector not yet passed: the global index of its first
    /// sample and its temperature.
    temps: std::collections::VecDeque<(usize, f32)>,
}

impl CwaStream {
    /// A decoder for the file whose 1024-byte header block is `header`
    /// (bytes after the first 1024 are ignored: push them as data).
    pub fn new(header: &[u8]) -> Result<Self, CwaError> {
        let h = parse_header(header)?;
        let mut s = Self {
            header: h,
            counts: SectorCounts::default(),
            problems: Vec::new(),
            part: Vec::with_capacity(SECTOR_LEN),
            first: None,
            gyro_range_dps: None,
            base: 0,
            last: None,
            anchors: Default::default(),
            m: 0,
            nominal: 0.0,
            pending: Default::default(),
            next_j: 0,
            decoded: 0,
            discontinuities: 0,
            time_backsteps: 0,
            prev_t: None,
            t0: None,
            emitted: 0,
            last_t: 0.0,
            finished: false,
            temps: std::collections::VecDeque::new(),
        };
        s.m = 0;
        Ok(s)
    }

    /// The header block.
    pub fn header(&self) -> &CwaHeader {
        &self.header
    }

    /// Gyroscope range of the first data sector with a gyroscope so far.
    pub fn gyro_range_dps(&self) -> Option<u32> {
        self.gyro_range_dps
    }

    /// The temperature, degC, of the sector that held the `j`-th sample
    /// handed out (0-based, in order: call with increasing `j`; the sectors
    /// before are forgotten).
    pub fn temperature_of(&mut self, j: usize) -> Option<f64> {
        while self.temps.len() >= 2 && self.temps.get(1).is_some_and(|n| n.0 <= j) {
            self.temps.pop_front();
        }
        self.temps
            .front()
            .filter(|f| f.0 <= j)
            .map(|f| f64::from(f.1))
    }

    /// Samples timed and handed out so far.
    pub fn samples(&self) -> usize {
        self.emitted
    }

    /// Bytes after the header, part-way through this many sectors.
    fn sector_index(&self) -> usize {
        self.counts.sectors
    }

    /// Bytes that follow those pushed before; samples whose time is known
    /// are appended to `out`.
    pub fn push(&mut self, mut bytes: &[u8], out: &mut Vec<Sample>) {
        if self.finished {
            return;
        }
        if !self.part.is_empty() {
            let need = SECTOR_LEN - self.part.len();
            let take = need.min(bytes.len());
            self.part.extend_from_slice(&bytes[..take]);
            bytes = &bytes[take..];
            if self.part.len() < SECTOR_LEN {
                return;
            }
            let sector = std::mem::take(&mut self.part);
            self.sector(&sector, out);
            self.part = sector;
            self.part.clear();
        }
        let mut chunks = bytes.chunks_exact(SECTOR_LEN);
        for s in chunks.by_ref() {
            self.sector(s, out);
        }
        self.part.extend_from_slice(chunks.remainder());
    }

    fn sector(&mut self, s: &[u8], out: &mut Vec<Sample>) {
        let k = self.sector_index();
        self.counts.sectors += 1;
        match classify(s, HEADER_LEN + k * SECTOR_LEN, &self.header) {
            Sector::Data(d) => self.data(s, d, out),
            Sector::Other => self.counts.other += 1,
            Sector::Bad(fault) => {
                match fault {
                    SectorFault::BadChecksum(_) => self.counts.bad_checksum += 1,
                    SectorFault::BadSignature(_) => self.counts.bad_signature += 1,
                    _ => self.counts.bad_field += 1,
                }
                self.note(k, fault);
            }
        }
    }

    fn note(&mut self, sector: usize, fault: SectorFault) {
        if self.problems.len() < MAX_REPORTED_PROBLEMS {
            self.problems.push(SectorProblem { sector, fault });
        }
    }

    fn data(&mut self, s: &[u8], d: DataSector, out: &mut Vec<Sample>) {
        self.counts.data_sectors += 1;
        if self.first.is_none() {
            self.first = Some(d);
            self.base = d.whole;
        }
        if self.gyro_range_dps.is_none() {
            self.gyro_range_dps = d.gyro_range_dps;
        }
        let start = self.decoded as f64;
        if let Some((a, a_start)) = self.last {
            if !joins(&a, &d, a_start, start, self.base) {
                self.discontinuities += 1;
                self.end_run(out);
            }
        }
        if self.anchors.is_empty() {
            self.nominal = 1.0 / d.rate;
            self.m = 0;
        }
        self.anchors
            .push_back((start + d.anchor, (d.whole - self.base) as f64 + d.frac));
        self.temps.push_back((self.decoded, d.temperature_c));
        let mut v = Vec::with_capacity(d.count);
        decode_samples(s, &d, &mut v);
        self.decoded += v.len();
        self.pending.extend(v);
        self.last = Some((d, start));
        // A sample's time is final once a later anchor exists in its run
        // (two anchors at least: with one the step is still the nominal).
        if self.anchors.len() >= 2 {
            let limit = self.anchors.back().map_or(0.0, |a| a.0);
            self.emit(out, |j| j < limit);
        }
    }

    fn end_run(&mut self, out: &mut Vec<Sample>) {
        self.emit(out, |_| true);
        self.anchors.clear();
        self.m = 0;
    }

    fn emit(&mut self, out: &mut Vec<Sample>, ready: impl Fn(f64) -> bool) {
        while let Some(&s) = self.pending.front() {
            let jf = self.next_j as f64;
            if !ready(jf) {
                break;
            }
            self.pending.pop_front();
            while self.m + 2 < self.anchors.len()
                && self.anchors.get(self.m + 1).is_some_and(|a| jf >= a.0)
            {
                self.m += 1;
            }
            // Anchors before the segment in use are not needed again.
            while self.m > 0 {
                self.anchors.pop_front();
                self.m -= 1;
            }
            let (i0, t0) = self.anchors.get(self.m).copied().unwrap_or((jf, 0.0));
            let step = match self.anchors.get(self.m + 1) {
                Some(&(i1, t1)) => (t1 - t0) / (i1 - i0),
                None => self.nominal,
            };
            let t = t0 + (jf - i0) * step;
            if let Some(p) = self.prev_t {
                if t <= p || t.is_nan() {
                    self.time_backsteps += 1;
                }
            }
            self.prev_t = Some(t);
            let first = *self.t0.get_or_insert(t);
            let mut s = s;
            s.t = t - first;
            self.last_t = s.t;
            self.emitted += 1;
            self.next_j += 1;
            out.push(s);
        }
    }

    /// The input has ended: the last samples are timed and appended, a
    /// partial sector counted as truncated.
    pub fn finish(&mut self, out: &mut Vec<Sample>) {
        if self.finished {
            return;
        }
        self.end_run(out);
        self.finished = true;
        if !self.part.is_empty() {
            self.counts.truncated_bytes = self.part.len();
            self.note(self.counts.sectors, SectorFault::Truncated(self.part.len()));
            self.part.clear();
        }
    }

    /// Header, counts and timing of what was decoded so far (complete
    /// after [`CwaStream::finish`]).
    pub fn info(&self) -> CwaInfo {
        CwaInfo {
            header: self.header.clone(),
            format: self.first.map(|d| d.format),
            accel_counts_per_g: self.first.map(|d| d.accel_counts_per_g),
            gyro_range_dps: self.gyro_range_dps,
            start_unix_s: self.t0.map(|t| self.base as f64 + t),
            samples: self.emitted,
            measured_rate_hz: (self.emitted > 1 && self.last_t > 0.0)
                .then(|| (self.emitted - 1) as f64 / self.last_t),
            counts: self.counts,
            discontinuities: self.discontinuities,
            time_backsteps: self.time_backsteps,
            problems: self.problems.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seconds from 1970-01-01 to 2000-01-01 (the packed time's epoch).
    const UNIX_2000: i64 = 946_684_800;

    #[test]
    fn packed_time_known_values() {
        // 2000-01-01 00:00:00
        let v = (1 << 22) | (1 << 17);
        assert_eq!(packed_time(v), Some(UNIX_2000));
        // 2024-02-29 12:34:56 = 1709210096
        let v = (24 << 26) | (2 << 22) | (29 << 17) | (12 << 12) | (34 << 6) | 56;
        assert_eq!(packed_time(v), Some(1_709_210_096));
        // 2023-02-29 does not exist; month 0 / 13 do not either.
        let v = (23 << 26) | (2 << 22) | (29 << 17);
        assert_eq!(packed_time(v), None);
        assert_eq!(packed_time(0), None);
        assert_eq!(packed_time(13 << 22 | 1 << 17), None);
    }

    #[test]
    fn unpack_sign_and_exponent() {
        // x = -1 (0x3ff), y = 256, z = -512, exponent 2.
        let v: u32 = 0x3ff | (256 << 10) | (0x200 << 20) | (2 << 30);
        assert_eq!(unpack10(v, 0, 2), -4);
        assert_eq!(unpack10(v, 10, 2), 1024);
        assert_eq!(unpack10(v, 20, 2), -2048);
    }

    #[test]
    fn rates_and_ranges() {
        assert_eq!(rate_hz(0x4a), 100.0);
        assert_eq!(rate_hz(0x0a), 100.0);
        assert_eq!(rate_hz(0x0c), 400.0);
        assert_eq!(gyro_range(5), Some(250));
        assert_eq!(gyro_range(2), Some(2000));
        assert_eq!(gyro_range(0), None);
    }
}
