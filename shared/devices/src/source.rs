//! One way to open a recording: CSV, Axivity `.cwa` or an incline raw
//! recording of a live device, recognised by content (the raw recording's
//! block magic and CRC, the `.cwa` `"MD"` header, otherwise CSV), read in
//! bounded chunks and handed out one sample at a time. `incline estimate`,
//! the station's file transport and the supervisor (for a file's sample
//! rate) all read recordings through [`Source`], so they cannot disagree.
//!
//! Memory does not grow with the file: a CSV row, a 64 KiB chunk of a
//! `.cwa` file or a raw recording, the few `.cwa` sectors whose sample times
//! still wait for the next anchor, and the head of the file while the
//! sample rate is found ([`Source::nominal_rate_hz`]).
//!
//! Damage is counted and skipped (malformed CSV rows, bad `.cwa` sectors,
//! torn raw blocks and rejected frames); an error is only input that is no
//! recording at all, or a failing read.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use incline_filter::Sample;

use crate::csv::{CsvHeaderError, CsvReadError, CsvReader};
use crate::cwa::{CwaStream, HEADER_LEN as CWA_HEADER_LEN};
use crate::protocols::{ProtocolKind, ProtocolSettings};
use crate::rawrec::{RawReport, SessionHeader};
use crate::replay::{Decoded, DecoderLifetime, RawReplay, ReplayUser, SessionEnd, SessionStart};
use crate::stream::{DeviceSample, Protocol, Rejections};
use crate::timeline::{MappedSample, SampleMapper};

/// Bytes read at a time.
pub const CHUNK: usize = 64 * 1024;

/// Samples held at most while the sample rate is found from the head of the
/// file (the median of the first 100,000 positive time steps, as
/// [`incline_filter::nominal_rate_hz`] takes them).
pub const MAX_HEAD: usize = 1 << 20;

/// Positive time steps the rate is found from.
const RATE_STEPS: usize = 100_000;

/// What a file holds, by content.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Text `t,ax,ay,az[,wx,wy,wz]` with a header line.
    Csv,
    /// Axivity AX3 / AX6 `.cwa`.
    Cwa,
    /// An incline raw recording of a live device.
    Raw,
}

impl Format {
    /// The name used in messages.
    pub fn name(self) -> &'static str {
        match self {
            Format::Csv => "CSV",
            Format::Cwa => ".cwa",
            Format::Raw => "raw recording",
        }
    }
}

/// Recognises a file by its first bytes (up to
/// [`crate::rawrec::SNIFF_LEN`] + 32 are looked at).
pub fn sniff(head: &[u8]) -> Format {
    if crate::rawrec::looks_like_raw_recording(head) {
        Format::Raw
    } else if head.starts_with(b"MD") {
        Format::Cwa
    } else {
        Format::Csv
    }
}

/// The physical device a recording file comes from, where its content
/// names one: a `.cwa` file's device id (`axivity-<id>`). `None` for other
/// formats, an unreadable file or a header without an id.
pub fn device_id(path: &std::path::Path) -> Option<String> {
    use std::io::Read;
    let mut head = vec![0u8; crate::cwa::HEADER_LEN];
    let mut f = std::fs::File::open(path).ok()?;
    f.read_exact(&mut head).ok()?;
    if sniff(&head) != Format::Cwa {
        return None;
    }
    let h = crate::cwa::parse_header(&head).ok()?;
    (h.device_id != 0).then(|| format!("axivity-{}", h.device_id))
}

/// Why a recording cannot be opened or read (damage inside is not an error).
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The path names a directory.
    #[error("{0}: is a directory, not a recording file")]
    Directory(PathBuf),
    /// Nothing at the path.
    #[error("{0}: no such file")]
    NotFound(PathBuf),
    /// Opening or reading failed.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The content is not a recording this reader knows.
    #[error("{path}: {why}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, for the user.
        why: String,
    },
}

impl SourceError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        if source.kind() == std::io::ErrorKind::NotFound {
            return SourceError::NotFound(path.to_path_buf());
        }
        SourceError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Where a source is, to continue there later: the index of the next sample
/// and, for CSV, the byte offset and line number of its row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Position {
    /// Samples handed out before this position.
    pub index: u64,
    /// CSV: byte offset of the next row (0: not known, re-read from the start).
    pub csv_offset: u64,
    /// CSV: lines (header included) before `csv_offset`.
    pub csv_line: u64,
}

/// An open recording, read as a stream of samples.
pub struct Source {
    path: PathBuf,
    format: Format,
    inner: Inner,
    /// Samples read ahead (for the sample rate), handed out first.
    head: VecDeque<MappedSample>,
    /// Samples handed out.
    index: u64,
    /// The end of the head read for the rate: index, CSV offset and line.
    ended: bool,
}

enum Inner {
    Csv(Box<CsvReader<BufReader<File>>>),
    Cwa(Box<CwaSource>),
    Raw(Box<RawSource>),
}

impl std::fmt::Debug for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Source")
            .field("path", &self.path)
            .field("format", &self.format)
            .field("index", &self.index)
            .finish_non_exhaustive()
    }
}

impl Source {
    /// Opens `path` and recognises its format by content. A directory, a
    /// missing file, a CSV without a usable header, a `.cwa` file shorter
    /// than its header and a file named `.cwa` that is not one are errors.
    pub fn open(path: &Path) -> Result<Self, SourceError> {
        let meta = std::fs::metadata(path).map_err(|e| SourceError::io(path, e))?;
        if meta.is_dir() {
            return Err(SourceError::Directory(path.to_path_buf()));
        }
        let mut file = File::open(path).map_err(|e| SourceError::io(path, e))?;
        let mut head = Vec::new();
        (&mut file)
            .take((crate::rawrec::SNIFF_LEN + crate::rawrec::HEADER_LEN) as u64)
            .read_to_end(&mut head)
            .map_err(|e| SourceError::io(path, e))?;
        file.seek(SeekFrom::Start(0))
            .map_err(|e| SourceError::io(path, e))?;
        let format = sniff(&head);
        let named_cwa = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("cwa"));
        let bad = |why: String| SourceError::Format {
            path: path.to_path_buf(),
            why,
        };
        let inner = match format {
            Format::Raw => Inner::Raw(Box::new(RawSource::new(file))),
            Format::Cwa => Inner::Cwa(Box::new(
                CwaSource::new(file, &head).map_err(|e| bad(format!("{e}")))?,
            )),
            Format::Csv if named_cwa => {
                return Err(bad(format!(
                    "named .cwa but not a .cwa file ({} bytes{}): it does not start with the \"MD\" header",
                    meta.len(),
                    if meta.len() < CWA_HEADER_LEN as u64 {
                        ", shorter than the 1024-byte header"
                    } else {
                        ""
                    }
                )))
            }
            Format::Csv => {
                let r = CsvReader::new(BufReader::with_capacity(CHUNK, file)).map_err(|e| match e {
                    CsvHeaderError::Io(e) => SourceError::io(path, e),
                    other => bad(format!("reading as CSV: {other}")),
                })?;
                Inner::Csv(Box::new(r))
            }
        };
        Ok(Self {
            path: path.to_path_buf(),
            format,
            inner,
            head: VecDeque::new(),
            index: 0,
            ended: false,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the file holds.
    pub fn format(&self) -> Format {
        self.format
    }

    /// Samples handed out so far.
    pub fn index(&self) -> u64 {
        self.index
    }

    /// Whether samples carry a rate of turn (CSV: the header has gyroscope
    /// columns; otherwise known once a sample has been read).
    pub fn has_gyro(&self) -> bool {
        match &self.inner {
            Inner::Csv(r) => r.columns().gyr.is_some(),
            _ => self.head.front().is_some_and(|s| s.sample.gyr.is_some()),
        }
    }

    fn pull(&mut self) -> Result<Option<MappedSample>, SourceError> {
        if self.ended {
            return Ok(None);
        }
        let path = &self.path;
        let next = match &mut self.inner {
            Inner::Csv(r) => match r.next() {
                None => None,
                Some(Ok(s)) => Some(MappedSample {
                    temperature_c: r.temperature(),
                    ..plain(s, 0)
                }),
                Some(Err(CsvReadError::Io { source, .. })) => {
                    return Err(SourceError::io(path, source))
                }
            },
            Inner::Cwa(c) => c
                .next()
                .map_err(|e| SourceError::io(path, e))?
                .map(|(s, temp)| MappedSample {
                    temperature_c: temp,
                    ..plain(s, 0)
                }),
            Inner::Raw(r) => r.next().map_err(|e| SourceError::io(path, e))?,
        };
        if next.is_none() {
            self.ended = true;
        }
        Ok(next)
    }

    /// The next sample; `None` at the end of the file. For CSV and `.cwa`
    /// the device counter is the sample's index in the file.
    pub fn next_sample(&mut self) -> Result<Option<MappedSample>, SourceError> {
        let s = match self.head.pop_front() {
            Some(s) => Some(s),
            None => self.pull()?,
        };
        Ok(s.map(|mut s| {
            if self.format != Format::Raw {
                s.device_counter = self.index;
            }
            self.index += 1;
            s
        }))
    }

    /// Appends up to `max` samples, each with its temperature (degC, where
    /// the file has one), to `out`: the samples and values
    /// [`Source::next_sample`] hands out, in the same order, a `.cwa` file's
    /// straight from the decoder's buffer. Returns how many were appended: 0
    /// at the end of the file. On an error the samples read before it are
    /// in `out`.
    pub fn next_batch(
        &mut self,
        out: &mut Vec<(Sample, Option<f64>)>,
        max: usize,
    ) -> Result<usize, SourceError> {
        let mut n = 0;
        while n < max && !self.head.is_empty() {
            let Some(s) = self.next_sample()? else { break };
            out.push((s.sample, s.temperature_c));
            n += 1;
        }
        if let (Inner::Cwa(c), false) = (&mut self.inner, self.ended) {
            let got = c.take(out, max - n);
            let k = match &got {
                Ok(k) => *k,
                Err((k, _)) => *k,
            };
            self.index += k as u64;
            n += k;
            match got {
                Err((_, e)) => return Err(SourceError::io(&self.path, e)),
                Ok(_) if n < max => self.ended = true,
                Ok(_) => {}
            }
            return Ok(n);
        }
        while n < max {
            let Some(s) = self.next_sample()? else { break };
            out.push((s.sample, s.temperature_c));
            n += 1;
        }
        Ok(n)
    }

    /// The nominal sample rate from the head of the file: the median of the
    /// first 100,000 positive, finite time steps (what
    /// [`incline_filter::nominal_rate_hz`] finds on the whole recording),
    /// reading ahead at most [`MAX_HEAD`] samples, which
    /// [`Source::next_sample`] then hands out. `None` with fewer than two
    /// samples of increasing time.
    pub fn nominal_rate_hz(&mut self) -> Result<Option<f64>, SourceError> {
        let mut steps = count_steps(&self.head);
        while steps < RATE_STEPS && self.head.len() < MAX_HEAD {
            let Some(s) = self.pull()? else {
                break;
            };
            if let Some(prev) = self.head.back() {
                let d = s.sample.t - prev.sample.t;
                if d.is_finite() && d > 0.0 {
                    steps += 1;
                }
            }
            self.head.push_back(s);
        }
        let samples: Vec<Sample> = self.head.iter().map(|s| s.sample).collect();
        Ok(incline_filter::nominal_rate_hz(&samples).ok())
    }

    /// Samples read ahead and not yet handed out.
    pub fn head_len(&self) -> usize {
        self.head.len()
    }

    /// Whether the whole file has been read (into the head or out).
    pub fn read_all(&self) -> bool {
        self.ended
    }

    /// Where the source is (after the samples handed out).
    pub fn position(&self) -> Position {
        let mut p = Position {
            index: self.index,
            ..Position::default()
        };
        if let Inner::Csv(r) = &self.inner {
            if self.head.is_empty() {
                p.csv_offset = r.offset();
                p.csv_line = r.line();
            }
        }
        p
    }

    /// Skips to `pos` (a position of the same file): CSV with an offset
    /// seeks there, everything else is read and discarded up to the index.
    /// Returns the samples skipped (fewer than asked when the file is
    /// shorter).
    pub fn skip_to(&mut self, pos: Position) -> Result<u64, SourceError> {
        if pos.index <= self.index {
            return Ok(0);
        }
        let before = self.index;
        if let Inner::Csv(r) = &mut self.inner {
            if pos.csv_offset > 0 && self.head.is_empty() && self.index == 0 {
                r.seek_to(pos.csv_offset, pos.csv_line, pos.index)
                    .map_err(|e| SourceError::io(&self.path, e))?;
                self.index = pos.index;
                return Ok(pos.index - before);
            }
        }
        while self.index < pos.index {
            if self.next_sample()?.is_none() {
                break;
            }
        }
        Ok(self.index - before)
    }

    /// One line about the file and what was read, for stderr and logs.
    pub fn summary(&self) -> String {
        let p = self.path.display();
        match &self.inner {
            Inner::Csv(r) => {
                let rep = r.report();
                format!(
                    "{p}: CSV, {} samples{}, {} rows skipped",
                    rep.rows_read,
                    if rep.has_gyro() { " with gyro" } else { "" },
                    rep.rows_skipped
                )
            }
            Inner::Cwa(c) => {
                let i = c.dec.info();
                let cn = &i.counts;
                format!(
                    "{p}: .cwa {:?} device {} session {}, {} samples, {} data sectors, {} bad ({} checksum), {} other, {}, {} discontinuities",
                    i.header.hardware,
                    i.header.device_id,
                    i.header.session_id,
                    i.samples,
                    cn.data_sectors,
                    cn.bad(),
                    cn.bad_checksum,
                    cn.other,
                    match i.measured_rate_hz {
                        Some(r) => format!("rate {r:.2} Hz measured"),
                        None => format!(
                            "rate {:.2} Hz configured (too few samples to measure it)",
                            i.header.sample_rate_hz
                        ),
                    },
                    i.discontinuities
                )
            }
            Inner::Raw(r) => format!(
                "{p}: raw recording ({}), {} sessions, {} connections, {} samples, {} gaps",
                r.protocol.map(|k| k.name()).unwrap_or("?"),
                r.sessions,
                r.connections,
                r.samples(),
                r.gaps()
            ),
        }
    }

    /// What was skipped (rows, sectors, blocks, frames), one line each.
    pub fn problems(&self) -> Vec<String> {
        match &self.inner {
            Inner::Csv(r) => {
                let rep = r.report();
                let mut v: Vec<String> = rep
                    .first_skipped
                    .iter()
                    .map(|r| format!("line {}: {} (skipped)", r.line, r.fault))
                    .collect();
                if rep.rows_skipped as usize > rep.first_skipped.len() {
                    v.push(format!("... {} rows skipped in all", rep.rows_skipped));
                }
                v
            }
            Inner::Cwa(c) => {
                let i = c.dec.info();
                let cn = &i.counts;
                let mut v: Vec<String> = i
                    .problems
                    .iter()
                    .map(|p| format!("sector {}: {:?} (skipped)", p.sector, p.fault))
                    .collect();
                if cn.bad() > i.problems.len() {
                    v.push(format!("... {} bad sectors in all", cn.bad()));
                }
                if cn.truncated_bytes > 0 {
                    v.push(format!(
                        "incomplete final sector ({} bytes) ignored",
                        cn.truncated_bytes
                    ));
                }
                if c.clipped > 0 {
                    v.push(format!(
                        "{} samples with the gyroscope at its range (+-{} deg/s): accelerometer only there",
                        c.clipped,
                        c.dec.gyro_range_dps().unwrap_or(0)
                    ));
                }
                v
            }
            Inner::Raw(r) => {
                let mut v = r.problems.clone();
                let rep = r.report();
                if rep.bad_blocks > 0 || rep.torn_tail_bytes > 0 {
                    v.push(format!("blocks: {rep}"));
                }
                if r.rejections.total() > 0 {
                    v.push(format!("rejected frames: {}", r.rejections));
                }
                v
            }
        }
    }

    /// Damaged input skipped so far: CSV rows, bad `.cwa` sectors, bad raw
    /// blocks plus rejected frames.
    pub fn skipped(&self) -> u64 {
        match &self.inner {
            Inner::Csv(r) => r.report().rows_skipped,
            Inner::Cwa(c) => c.dec.info().counts.bad() as u64,
            Inner::Raw(r) => r.report().bad_blocks + r.rejections.total(),
        }
    }

    /// The `.cwa` information (header, sector counts), for a `.cwa` file.
    pub fn cwa_info(&self) -> Option<crate::cwa::CwaInfo> {
        match &self.inner {
            Inner::Cwa(c) => Some(c.dec.info()),
            _ => None,
        }
    }
}

impl Iterator for Source {
    type Item = Result<MappedSample, SourceError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_sample().transpose()
    }
}

fn count_steps(head: &VecDeque<MappedSample>) -> usize {
    head.iter()
        .zip(head.iter().skip(1))
        .filter(|(a, b)| {
            let d = b.sample.t - a.sample.t;
            d.is_finite() && d > 0.0
        })
        .count()
}

fn plain(sample: Sample, counter: u64) -> MappedSample {
    MappedSample {
        sample,
        gap_before: false,
        corrupt_before: false,
        device_counter: counter,
        temperature_c: None,
        host_ns: 0,
    }
}

/// Fills `buf` from `file` up to its capacity; `Ok(0)` at the end.
fn read_chunk(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match file.read(buf) {
            Ok(n) => return Ok(n),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
}

/// A `.cwa` file, decoded a chunk at a time ([`CwaStream`]). A rate of turn
/// at the gyroscope's range is clipped: the filter must not integrate it,
/// so it becomes NaN (the filter marks the sample `GYRO_UNUSED` and goes on
/// with the accelerometer).
struct CwaSource {
    file: File,
    dec: CwaStream,
    buf: Vec<u8>,
    out: Vec<Sample>,
    at: usize,
    eof: bool,
    clipped: u64,
    /// Samples handed out (for the sector temperature).
    handed: usize,
}

impl CwaSource {
    fn new(mut file: File, head: &[u8]) -> Result<Self, crate::cwa::CwaError> {
        let dec = CwaStream::new(head)?;
        // The header is in `head` (it is at least 1024 bytes here); data
        // starts after it.
        let _ = file.seek(SeekFrom::Start(CWA_HEADER_LEN as u64));
        Ok(Self {
            file,
            dec,
            buf: vec![0; CHUNK],
            out: Vec::new(),
            at: 0,
            eof: false,
            clipped: 0,
            handed: 0,
        })
    }

    /// Decodes the next chunk of the file when every decoded sample has
    /// been handed out; `false` at the end.
    fn fill(&mut self) -> std::io::Result<bool> {
        while self.at >= self.out.len() {
            if self.eof {
                return Ok(false);
            }
            self.out.clear();
            self.at = 0;
            let n = read_chunk(&mut self.file, &mut self.buf)?;
            if n == 0 {
                self.eof = true;
                self.dec.finish(&mut self.out);
            } else {
                self.dec.push(&self.buf[..n], &mut self.out);
            }
        }
        Ok(true)
    }

    /// The decoded sample at `self.at`, clipped, and its temperature.
    #[inline]
    fn hand_out(&mut self) -> (Sample, Option<f64>) {
        let mut s = self.out[self.at];
        self.at += 1;
        if let (Some(range), Some(w)) = (self.dec.gyro_range_dps(), s.gyr) {
            let lim = f64::from(range).to_radians() * 0.995;
            if w.iter().any(|v| v.abs() >= lim) {
                s.gyr = Some([f64::NAN; 3]);
                self.clipped += 1;
            }
        }
        let temp = self.dec.temperature_of(self.handed);
        self.handed += 1;
        (s, temp)
    }

    /// The next sample and its sector's temperature, degC.
    fn next(&mut self) -> std::io::Result<Option<(Sample, Option<f64>)>> {
        if !self.fill()? {
            return Ok(None);
        }
        Ok(Some(self.hand_out()))
    }

    /// Appends up to `max` samples (as [`CwaSource::next`] gives them) to
    /// `out`; how many, fewer than `max` only at the end. On a read error,
    /// how many were appended before it, and the error.
    fn take(
        &mut self,
        out: &mut Vec<(Sample, Option<f64>)>,
        max: usize,
    ) -> Result<usize, (usize, std::io::Error)> {
        let mut n = 0;
        while n < max {
            match self.fill() {
                Ok(true) => {}
                Ok(false) => break,
                Err(e) => return Err((n, e)),
            }
            let k = (self.out.len() - self.at).min(max - n);
            out.reserve(k);
            for _ in 0..k {
                out.push(self.hand_out());
            }
            n += k;
        }
        Ok(n)
    }
}

/// A raw recording replayed through the same code the live acquisition
/// ran: per connection a fresh host-side protocol built from the session
/// header (protocol, settings, HID descriptor), fed the bytes read from the
/// device in the order and chunks they arrived, flushed
/// ([`Protocol::finish`]) at the end of every connection and of the file,
/// its samples mapped by the same [`SampleMapper`] with the recorded host
/// times. So a replayed day gives the samples the station produced live.
/// Bytes the host wrote are in the recording too; replay does not need them
/// (the device's answers are in the bytes read). The sessions and
/// connections are [`RawReplay`]'s, which `incline decode` shares.
pub struct RawSource {
    file: Option<File>,
    buf: Vec<u8>,
    replay: RawReplay<OnTimeline>,
    timeline: OnTimeline,
    /// Sessions (acquisition starts) seen.
    pub sessions: usize,
    /// Connections (link opened) seen.
    pub connections: usize,
    /// Frames the decoders rejected, by reason.
    pub rejections: Rejections,
    /// Problems worth telling (sessions without a usable header, decoders
    /// that cannot be built).
    pub problems: Vec<String>,
    /// The protocol of the last session.
    pub protocol: Option<ProtocolKind>,
    done: bool,
}

/// What the station's replay does with a raw recording's sessions: the
/// settings from the session header (a session without usable ones is
/// skipped), the host-side protocol as live acquisition built it, and the
/// samples mapped onto the time line.
struct OnTimeline {
    mapper: SampleMapper,
    queue: VecDeque<MappedSample>,
    /// Problems not yet moved to [`RawSource::problems`].
    problems: Vec<String>,
    protocol: Option<ProtocolKind>,
}

/// Why a raw recording's session cannot be decoded (its blocks are
/// skipped and counted).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SessionSettingsError {
    /// The session's header is missing or unreadable.
    #[error("no readable header")]
    NoHeader,
    /// The header names a protocol this version does not know.
    #[error("{0}")]
    UnknownProtocol(String),
    /// The settings are not TOML.
    #[error("settings: {0}")]
    Toml(String),
    /// The settings do not fit the protocol.
    #[error("{kind} settings: {message}")]
    Settings {
        /// The protocol.
        kind: ProtocolKind,
        /// What is wrong, naming the key.
        message: String,
    },
}

fn settings_of(h: &SessionHeader) -> Result<ProtocolSettings, SessionSettingsError> {
    let kind: ProtocolKind = h
        .protocol
        .parse()
        .map_err(SessionSettingsError::UnknownProtocol)?;
    let table = toml::Deserializer::parse(&h.settings_toml)
        .map_err(|e| SessionSettingsError::Toml(e.to_string()))?;
    ProtocolSettings::deserialize(kind, table).map_err(|e| SessionSettingsError::Settings {
        kind,
        message: e.to_string(),
    })
}

impl ReplayUser for OnTimeline {
    type Plan = (ProtocolSettings, Option<Vec<u8>>);
    type Skip = SessionSettingsError;
    type Error = std::convert::Infallible;

    fn start_session(
        &mut self,
        start: &SessionStart<'_>,
    ) -> Result<Result<Self::Plan, Self::Skip>, Self::Error> {
        let plan = match start.header {
            None => Err(SessionSettingsError::NoHeader),
            Some(h) => settings_of(h).map(|s| (s, h.hid_descriptor.clone())),
        };
        if let Ok((s, _)) = &plan {
            self.protocol = Some(s.kind());
        }
        // A restarted acquisition went on from where its time line was.
        if let Some(c) = start.header.and_then(|h| h.continues) {
            self.mapper.continue_from(c);
        }
        Ok(plan)
    }

    fn decoder(
        &mut self,
        session: usize,
        (settings, descriptor): &Self::Plan,
    ) -> Result<Option<Box<dyn Protocol>>, Self::Error> {
        match settings.host(descriptor.as_deref()) {
            Ok(p) => Ok(Some(p)),
            Err(e) => {
                self.problems.push(format!("session {session}: {e}"));
                Ok(None)
            }
        }
    }

    fn connected(&mut self, reconnection: bool) {
        if reconnection {
            self.mapper.connection_lost();
        }
    }

    fn samples(
        &mut self,
        from: &Decoded,
        samples: &mut Vec<DeviceSample>,
    ) -> Result<(), Self::Error> {
        for d in samples.drain(..) {
            if let Some(m) = self.mapper.convert(&d, from.host_mono_ns) {
                self.queue.push_back(m);
            }
        }
        Ok(())
    }

    fn end_session(&mut self, end: &SessionEnd<'_, Self::Skip>) -> Result<(), Self::Error> {
        if let Some(why) = end.skipped {
            self.problems.push(format!(
                "session {}: {why}; its {} blocks are skipped",
                end.index, end.skipped_blocks
            ));
        }
        Ok(())
    }
}

impl RawSource {
    fn new(file: File) -> Self {
        Self::with_file(Some(file))
    }

    fn with_file(file: Option<File>) -> Self {
        Self {
            file,
            buf: vec![0; CHUNK],
            replay: RawReplay::new(DecoderLifetime::Connection),
            timeline: OnTimeline {
                mapper: SampleMapper::new(),
                queue: VecDeque::new(),
                problems: Vec::new(),
                protocol: None,
            },
            sessions: 0,
            connections: 0,
            rejections: Rejections::default(),
            problems: Vec::new(),
            protocol: None,
            done: false,
        }
    }

    /// Replays a raw recording held in memory (tests, fuzzing): every sample
    /// and the replay's state at the end.
    pub fn replay_bytes(bytes: &[u8]) -> (Vec<MappedSample>, Self) {
        let mut r = Self::with_file(None);
        let mut out = Vec::new();
        for chunk in bytes.chunks(CHUNK) {
            r.push(chunk);
            out.extend(r.timeline.queue.drain(..));
        }
        r.end();
        out.extend(r.timeline.queue.drain(..));
        (out, r)
    }

    /// The block report (damaged blocks, torn tail, bad session headers).
    pub fn report(&self) -> RawReport {
        self.replay.report()
    }

    /// Gaps flagged.
    pub fn gaps(&self) -> u64 {
        self.timeline.mapper.gaps
    }

    /// Samples delivered.
    pub fn samples(&self) -> u64 {
        self.timeline.mapper.samples
    }

    fn next(&mut self) -> std::io::Result<Option<MappedSample>> {
        loop {
            if let Some(s) = self.timeline.queue.pop_front() {
                return Ok(Some(s));
            }
            if self.done {
                return Ok(None);
            }
            let n = match &mut self.file {
                Some(f) => read_chunk(f, &mut self.buf)?,
                None => 0,
            };
            if n == 0 {
                self.end();
            } else {
                let Self {
                    replay,
                    timeline,
                    buf,
                    ..
                } = self;
                let Ok(()) = replay.push(buf.get(..n).unwrap_or(&[]), timeline);
                self.sync();
            }
        }
    }

    fn push(&mut self, bytes: &[u8]) {
        let Ok(()) = self.replay.push(bytes, &mut self.timeline);
        self.sync();
    }

    /// The end of the file: the last connection and session are flushed.
    fn end(&mut self) {
        let Ok(()) = self.replay.finish(&mut self.timeline);
        self.done = true;
        self.sync();
    }

    /// Brings the public tallies up to the replay's.
    fn sync(&mut self) {
        self.sessions = self.replay.sessions();
        self.connections = self.replay.connections();
        if self.rejections != *self.replay.rejections() {
            self.rejections = self.replay.rejections().clone();
        }
        self.problems.append(&mut self.timeline.problems);
        self.protocol = self.timeline.protocol;
    }
}
