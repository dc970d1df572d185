//! The raw recording format: what a transport read from (and wrote to) a
//! device, byte for byte, with host timestamps, so that a recorded day
//! replays through the very decoder acquisition ran (`incline decode`, the
//! station's replay).
//!
//! Pure: [`encode_session`] and [`encode_block`] append to a `Vec<u8>`,
//! [`RawReader`] and [`read_all`] read from bytes. Opening, appending to and
//! syncing the file is the caller's business.
//!
//! # Blocks
//!
//! A file is an append-only sequence of self-checked blocks, all integers
//! little-endian:
//!
//! | offset | size | field                                                  |
//! |--------|------|--------------------------------------------------------|
//! | 0      | 4    | [`MAGIC`] `89 49 52 42` (`\x89IRB`)                     |
//! | 4      | 1    | kind ([`BlockKind::code`])                              |
//! | 5      | 1    | flags (0; readers ignore them)                          |
//! | 6      | 2    | reserved (0; readers ignore it)                         |
//! | 8      | 4    | payload length `len` (at most [`MAX_PAYLOAD`])          |
//! | 12     | 8    | `host_mono_ns` u64: host monotonic clock, ns            |
//! | 20     | 8    | `unix_ns` i64: host wall clock, ns since 1970 (UTC)     |
//! | 28     | 4    | CRC-32 of bytes 0..28 (the header)                      |
//! | 32     | len  | payload                                                 |
//! | 32+len | 4    | CRC-32 of bytes 0..32+len (header, its CRC and payload) |
//!
//! CRC-32 is the IEEE / zlib one (reflected polynomial `0xEDB88320`). The
//! header has its own CRC so that a damaged length is never trusted: a reader
//! that believed a corrupted length could otherwise take the rest of the
//! file for one unfinished block.
//!
//! Kinds ([`BlockKind`]): `Session` (1, a JSON [`SessionHeader`]),
//! `FromDevice` (2, bytes read from the device; for HID exactly one input
//! report per block), `ToDevice` (3, bytes written: commands), `Connected`
//! (4, the link opened; payload empty or a UTF-8 description),
//! `Disconnected` (5, UTF-8 reason), `Note` (6, UTF-8 text). Other codes are
//! read as [`BlockKind::Unknown`] so that newer files stay readable.
//!
//! # Sessions
//!
//! A `Session` block starts a session: every following block belongs to it
//! until the next `Session` block. A station that restarts appends a new
//! `Session` block to the same file. Its JSON is one flat object (unknown
//! keys are ignored on reading, missing ones take their defaults):
//!
//! ```json
//! {"format":"incline-raw-recording","format_version":1,"protocol":"hid-sensor",
//!  "sensor":"trunk","source":"hidraw /dev/hidraw3 (usb 1022:0001)",
//!  "settings_toml":"report_interval_ms = 10\n","hid_descriptor_hex":"0520...",
//!  "software":"incline 0.1.0"}
//! ```
//!
//! # Damage
//!
//! - A torn tail (a partial last block, after a crash or while the writer is
//!   still appending) is not an error: [`RawReader`] waits for the rest, and
//!   at the end of input ([`RawReader::finish`], [`read_all`]) it is counted
//!   in [`RawReport::torn_tail_bytes`] and ignored.
//! - A block that fails a check (magic, header CRC, length, payload CRC) is
//!   skipped and counted in [`RawReport::bad_blocks`]; the reader resyncs at
//!   the next position holding a magic whose header CRC checks, so the
//!   blocks after a damaged one are read. Bytes between blocks that are no
//!   block at all (e.g. a block whose magic was hit) are one bad block per
//!   run.
//! - A block cut off by a crash and followed by the restarted writer's
//!   `Session` block (the torn tail is then inside the file) is counted in
//!   [`RawReport::interrupted_blocks`], not as damage.
//! - A `Session` block whose payload checks but is not a readable header
//!   starts a session without header ([`Session::header`] `None`), counted in
//!   [`RawReport::bad_headers`].
//!
//! Reading never panics, whatever the bytes (fuzzed and property-tested).
//! Decisions depend only on the bytes: pushing a file in any chunks reads
//! the same blocks as [`read_all`].

/// The four bytes every block starts with (`\x89IRB`: the high first byte
/// catches 7-bit transfers, as PNG's does).
pub const MAGIC: [u8; 4] = [0x89, b'I', b'R', b'B'];

/// Length of a block header, its CRC included (the payload follows).
pub const HEADER_LEN: usize = 32;

/// Bytes after the payload (its CRC).
pub const TRAILER_LEN: usize = 4;

/// The largest payload of one block (1 MiB); [`encode_block`] splits longer
/// data into several blocks.
pub const MAX_PAYLOAD: usize = 1 << 20;

/// The session header format this module writes.
pub const FORMAT_VERSION: u32 = 1;

/// The value of the `format` key of every session header.
pub const FORMAT_NAME: &str = "incline-raw-recording";

/// How far into a file [`looks_like_raw_recording`] looks for a block.
pub const SNIFF_LEN: usize = 64 * 1024;

// ---------------------------------------------------------------------------
// CRC-32 (IEEE 802.3, as zlib and PNG)

/// CRC-32 (IEEE, reflected polynomial `0xEDB88320`, as zlib's `crc32`) of
/// `bytes`: `crc32(b"123456789") == 0xCBF43926`.
pub fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// Continues a CRC-32: `crc32_update(crc32(a), b) == crc32(a ++ b)`.
pub fn crc32_update(crc: u32, bytes: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new_with_initial(crc);
    h.update(bytes);
    h.finalize()
}

// ---------------------------------------------------------------------------
// Blocks

/// What a block holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BlockKind {
    /// A session starts: the payload is a JSON [`SessionHeader`].
    Session,
    /// Bytes read from the device (for HID: exactly one input report).
    FromDevice,
    /// Bytes written to the device (commands).
    ToDevice,
    /// The link opened (or reopened after an unplug); payload empty or a
    /// UTF-8 description.
    Connected,
    /// The link closed; payload: the reason, UTF-8.
    Disconnected,
    /// A note, UTF-8 (e.g. an operator's remark, a configuration change).
    Note,
    /// A kind this version does not know (written by a newer one).
    Unknown(u8),
}

impl BlockKind {
    /// The kind's code in the block header.
    pub const fn code(self) -> u8 {
        match self {
            BlockKind::Session => 1,
            BlockKind::FromDevice => 2,
            BlockKind::ToDevice => 3,
            BlockKind::Connected => 4,
            BlockKind::Disconnected => 5,
            BlockKind::Note => 6,
            BlockKind::Unknown(c) => c,
        }
    }

    /// The kind for a header code (unassigned codes are
    /// [`BlockKind::Unknown`]).
    pub const fn from_code(code: u8) -> Self {
        match code {
            1 => BlockKind::Session,
            2 => BlockKind::FromDevice,
            3 => BlockKind::ToDevice,
            4 => BlockKind::Connected,
            5 => BlockKind::Disconnected,
            6 => BlockKind::Note,
            c => BlockKind::Unknown(c),
        }
    }

    /// A name for messages (`session`, `from_device`, ...).
    pub fn name(self) -> &'static str {
        match self {
            BlockKind::Session => "session",
            BlockKind::FromDevice => "from_device",
            BlockKind::ToDevice => "to_device",
            BlockKind::Connected => "connected",
            BlockKind::Disconnected => "disconnected",
            BlockKind::Note => "note",
            BlockKind::Unknown(_) => "unknown",
        }
    }
}

/// One block read back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Block {
    /// What it holds.
    pub kind: BlockKind,
    /// Host monotonic clock when the bytes were read or written, ns (the
    /// station's clock origin; only differences are meaningful).
    pub host_mono_ns: u64,
    /// Host wall clock at the same moment, ns since 1970-01-01 UTC.
    pub unix_ns: i64,
    /// The payload.
    pub data: Vec<u8>,
}

impl Block {
    /// The payload as text (invalid UTF-8 replaced), for `Connected`,
    /// `Disconnected` and `Note` blocks.
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.data).into_owned()
    }
}

fn header_bytes(code: u8, len: u32, host_mono_ns: u64, unix_ns: i64) -> [u8; HEADER_LEN] {
    let mut h = [0u8; HEADER_LEN];
    h[0..4].copy_from_slice(&MAGIC);
    h[4] = code;
    h[5] = 0;
    h[6..8].copy_from_slice(&0u16.to_le_bytes());
    h[8..12].copy_from_slice(&len.to_le_bytes());
    h[12..20].copy_from_slice(&host_mono_ns.to_le_bytes());
    h[20..28].copy_from_slice(&unix_ns.to_le_bytes());
    let c = crc32(&h[..28]);
    h[28..32].copy_from_slice(&c.to_le_bytes());
    h
}

fn encode_one(kind: BlockKind, host_mono_ns: u64, unix_ns: i64, data: &[u8], out: &mut Vec<u8>) {
    // data.len() <= MAX_PAYLOAD < u32::MAX here.
    let len = u32::try_from(data.len()).unwrap_or(u32::MAX);
    let h = header_bytes(kind.code(), len, host_mono_ns, unix_ns);
    let crc = crc32_update(crc32(&h), data);
    out.reserve(HEADER_LEN + data.len() + TRAILER_LEN);
    out.extend_from_slice(&h);
    out.extend_from_slice(data);
    out.extend_from_slice(&crc.to_le_bytes());
}

/// Appends one block of `kind` holding `data` to `out` (data longer than
/// [`MAX_PAYLOAD`] becomes several blocks of the same kind and times, which
/// is right for byte streams; the texts and HID reports a station writes
/// are far shorter). Empty `data` gives one empty block.
///
/// To start a session use [`encode_session`] rather than passing
/// [`BlockKind::Session`] here.
pub fn encode_block(
    kind: BlockKind,
    host_mono_ns: u64,
    unix_ns: i64,
    data: &[u8],
    out: &mut Vec<u8>,
) {
    if data.len() <= MAX_PAYLOAD {
        encode_one(kind, host_mono_ns, unix_ns, data, out);
        return;
    }
    for chunk in data.chunks(MAX_PAYLOAD) {
        encode_one(kind, host_mono_ns, unix_ns, chunk, out);
    }
}

/// Appends a `Session` block holding `header` as JSON to `out`: the first
/// block a writer puts into a new file, and the first it appends after a
/// restart.
pub fn encode_session(header: &SessionHeader, host_mono_ns: u64, unix_ns: i64, out: &mut Vec<u8>) {
    encode_block(
        BlockKind::Session,
        host_mono_ns,
        unix_ns,
        header.to_json().as_bytes(),
        out,
    );
}

/// Whether `data` (the start of a file is enough) is a raw recording: a
/// block header whose CRC checks starts within its first [`SNIFF_LEN`]
/// bytes (normally at offset 0; further in when the first block is
/// damaged). Device bytes practically never hold one by chance (a magic and
/// a matching 32-bit CRC).
pub fn looks_like_raw_recording(data: &[u8]) -> bool {
    let end = data.len().min(SNIFF_LEN + HEADER_LEN);
    let Some(head) = data.get(..end) else {
        return false;
    };
    let mut from = 0;
    while let Some(i) = find_magic(head, from) {
        if parse_header(head.get(i..).unwrap_or(&[])).is_some() {
            return true;
        }
        from = i + 1;
    }
    false
}

// ---------------------------------------------------------------------------
// Session header

/// What a session recorded, so that its bytes can be decoded later without
/// the station file: the first block of every session.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionHeader {
    /// The header format version ([`FORMAT_VERSION`] when written by this
    /// version; a reader accepts any, as newer versions only add keys).
    pub format_version: u32,
    /// The protocol's name (`xbus`, `shimmer`, `hid-sensor`, `line`; see
    /// [`crate::protocols::ProtocolKind`]).
    pub protocol: String,
    /// The sensor's name in the station file (empty when unknown).
    pub sensor: String,
    /// Where the bytes came from: serial port path and baud rate, or the HID
    /// device's path and vendor/product ids.
    pub source: String,
    /// The protocol's settings table as TOML text (as in the station file;
    /// empty: every default).
    pub settings_toml: String,
    /// The HID report descriptor (hid-sensor only): stored as hex.
    pub hid_descriptor: Option<Vec<u8>>,
    /// The recording software and its version (e.g. `incline 0.1.0`).
    pub software: String,
    /// A restarted acquisition's first session: the time line continues
    /// from this last sample of the one before (its station time, s, and
    /// host monotonic ns), as the acquisition did live (keys
    /// `continues_t` and `continues_host_ns`; absent: the time line goes on
    /// from the previous session's own last sample, or starts).
    pub continues: Option<crate::timeline::TimelineState>,
}

impl SessionHeader {
    /// A header for `protocol` with everything else empty and this crate's
    /// version as `software`.
    pub fn new(protocol: &str) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            protocol: protocol.to_string(),
            sensor: String::new(),
            source: String::new(),
            settings_toml: String::new(),
            hid_descriptor: None,
            software: concat!("incline ", env!("CARGO_PKG_VERSION")).to_string(),
            continues: None,
        }
    }

    /// The header as one line of JSON (the payload of a `Session` block).
    pub fn to_json(&self) -> String {
        let wire = HeaderJson {
            format: FORMAT_NAME.to_string(),
            format_version: self.format_version,
            protocol: Some(self.protocol.clone()),
            sensor: Some(self.sensor.clone()),
            source: Some(self.source.clone()),
            settings_toml: Some(self.settings_toml.clone()),
            hid_descriptor_hex: self.hid_descriptor.as_deref().map(hex::encode),
            software: Some(self.software.clone()),
            continues_t: self.continues.map(|c| c.last_t),
            continues_host_ns: self.continues.map(|c| c.last_host_ns),
        };
        // Strings, numbers and options only: serialising cannot fail.
        serde_json::to_string(&wire).unwrap_or_default()
    }

    /// Reads a header from a `Session` block's payload. Unknown keys are
    /// ignored; `format` must be [`FORMAT_NAME`] and `protocol` present.
    pub fn from_json(payload: &[u8]) -> Result<Self, HeaderError> {
        let text = std::str::from_utf8(payload).map_err(|_| HeaderError::new("not UTF-8"))?;
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| HeaderError::new(format!("JSON: {e}")))?;
        if too_deep(&value, 0) {
            return Err(HeaderError::new("JSON: nesting too deep"));
        }
        if !value.is_object() {
            return Err(HeaderError::new("not a JSON object"));
        }
        let w: HeaderJson =
            serde_json::from_value(value).map_err(|e| HeaderError::new(e.to_string()))?;
        if w.format != FORMAT_NAME {
            return Err(HeaderError::new(format!(
                "`format` is not \"{FORMAT_NAME}\""
            )));
        }
        let protocol = w.protocol.unwrap_or_default();
        if protocol.is_empty() {
            return Err(HeaderError::new("`protocol` is missing"));
        }
        let hid_descriptor = match &w.hid_descriptor_hex {
            None => None,
            Some(h) => Some(
                from_hex(h)
                    .ok_or_else(|| HeaderError::new("`hid_descriptor_hex` is not hex bytes"))?,
            ),
        };
        let continues = match (w.continues_t, w.continues_host_ns) {
            (None, None) => None,
            (Some(t), Some(h)) if t.is_finite() => Some(crate::timeline::TimelineState {
                last_t: t,
                last_host_ns: h,
            }),
            (Some(_), Some(_)) => {
                return Err(HeaderError::new(
                    "`continues_t`/`continues_host_ns` are not a finite time and whole ns",
                ))
            }
            _ => {
                return Err(HeaderError::new(
                    "`continues_t` and `continues_host_ns` come together",
                ))
            }
        };
        Ok(Self {
            continues,
            format_version: w.format_version,
            protocol,
            sensor: w.sensor.unwrap_or_default(),
            source: w.source.unwrap_or_default(),
            settings_toml: w.settings_toml.unwrap_or_default(),
            hid_descriptor,
            software: w.software.unwrap_or_default(),
        })
    }
}

/// A session header as JSON: one flat object, the keys in this order.
/// Unknown keys are ignored on reading; a text key that is missing or
/// `null` is empty.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct HeaderJson {
    format: String,
    format_version: u32,
    #[serde(default)]
    protocol: Option<String>,
    #[serde(default)]
    sensor: Option<String>,
    #[serde(default)]
    source: Option<String>,
    #[serde(default)]
    settings_toml: Option<String>,
    #[serde(default)]
    hid_descriptor_hex: Option<String>,
    #[serde(default)]
    software: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    continues_t: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    continues_host_ns: Option<u64>,
}

/// Deepest nesting a session header may have: the top value is at depth 0,
/// the values inside a container one deeper than it. (Newer headers with
/// nested values stay readable; serde_json itself stops at 128.)
const MAX_JSON_DEPTH: usize = 32;

fn too_deep(v: &serde_json::Value, depth: usize) -> bool {
    use serde_json::Value;
    depth > MAX_JSON_DEPTH
        || match v {
            Value::Array(a) => a.iter().any(|x| too_deep(x, depth + 1)),
            Value::Object(m) => m.values().any(|x| too_deep(x, depth + 1)),
            _ => false,
        }
}

/// A `Session` block whose payload is not a readable [`SessionHeader`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("raw recording session header: {message}")]
pub struct HeaderError {
    /// What is wrong.
    pub message: String,
}

impl HeaderError {
    fn new(message: impl Into<String>) -> Self {
        Self {
            message: message.into(),
        }
    }
}

/// Hex text (upper or lower case, whitespace between bytes allowed) to
/// bytes; `None` when it is not whole hex bytes.
pub fn from_hex(text: &str) -> Option<Vec<u8>> {
    let digits: String = text.chars().filter(|c| !c.is_ascii_whitespace()).collect();
    hex::decode(digits).ok()
}

// ---------------------------------------------------------------------------
// Reading

/// What reading found besides the blocks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RawReport {
    /// Good blocks read (every kind).
    pub blocks: u64,
    /// Damaged blocks skipped: blocks failing their magic, header CRC,
    /// length or payload CRC, and runs of bytes between blocks that are no
    /// block at all (one per run).
    pub bad_blocks: u64,
    /// Blocks cut off by a crash and followed by a restarted writer's
    /// `Session` block (not damage).
    pub interrupted_blocks: u64,
    /// Bytes of bad and interrupted blocks (not in any good block, not the
    /// torn tail).
    pub skipped_bytes: u64,
    /// The partial block at the end of the input (a crash, or a writer still
    /// appending), ignored.
    pub torn_tail_bytes: u64,
    /// `Session` blocks whose payload is not a readable header.
    pub bad_headers: u64,
    /// Offset just past the last good block: a writer reopening a file after
    /// a crash may truncate it to this length before appending.
    pub intact_len: u64,
}

impl std::fmt::Display for RawReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} blocks, {} bad, {} interrupted, {} bytes skipped, torn tail {} bytes, {} bad session headers",
            self.blocks,
            self.bad_blocks,
            self.interrupted_blocks,
            self.skipped_bytes,
            self.torn_tail_bytes,
            self.bad_headers
        )
    }
}

/// A valid block header.
#[derive(Debug, Clone, Copy)]
struct Header {
    code: u8,
    len: usize,
    host_mono_ns: u64,
    unix_ns: i64,
}

fn le_u32(b: &[u8], at: usize) -> u32 {
    let mut a = [0u8; 4];
    if let Some(s) = b.get(at..at + 4) {
        a.copy_from_slice(s);
    }
    u32::from_le_bytes(a)
}

fn le_u64(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    if let Some(s) = b.get(at..at + 8) {
        a.copy_from_slice(s);
    }
    u64::from_le_bytes(a)
}

/// The header at the start of `b` when it is complete, has the magic, its
/// CRC checks and its length is allowed.
fn parse_header(b: &[u8]) -> Option<Header> {
    let h = b.get(..HEADER_LEN)?;
    if h.get(..4)? != MAGIC || crc32(h.get(..28)?) != le_u32(h, 28) {
        return None;
    }
    let len = le_u32(h, 8) as usize;
    if len > MAX_PAYLOAD {
        return None;
    }
    Some(Header {
        code: h[4],
        len,
        host_mono_ns: le_u64(h, 12),
        unix_ns: le_u64(h, 20) as i64,
    })
}

fn find_magic(b: &[u8], from: usize) -> Option<usize> {
    let tail = b.get(from..)?;
    tail.windows(MAGIC.len())
        .position(|w| w == MAGIC)
        .map(|i| i + from)
}

/// A place where a block may start, at or after `from`.
enum Candidate {
    /// A complete header that checks.
    Valid(usize, Header),
    /// Too close to the end of the data to tell (a magic, or the start of
    /// one, with less than a header after it).
    Partial(usize),
}

fn next_candidate(b: &[u8], from: usize) -> Option<Candidate> {
    let mut i = from;
    while let Some(m) = find_magic(b, i) {
        let rest = b.get(m..).unwrap_or(&[]);
        if rest.len() < HEADER_LEN {
            return Some(Candidate::Partial(m));
        }
        if let Some(h) = parse_header(rest) {
            return Some(Candidate::Valid(m, h));
        }
        i = m + 1;
    }
    // A magic cut off by the end of the data.
    let start = b.len().saturating_sub(MAGIC.len() - 1).max(from);
    (start..b.len())
        .find(|&k| {
            let rest = b.get(k..).unwrap_or(&[]);
            MAGIC.get(..rest.len()) == Some(rest)
        })
        .map(Candidate::Partial)
}

/// What the bytes at the read position are.
enum Step {
    /// A good block of `total` bytes.
    Good(Header, usize),
    /// `n` bytes to skip; `bad`: damage (`fresh`: a block whose header
    /// checks, so new damage whatever came before), `interrupted`: a block
    /// cut off by a restart; `lands_valid`: a checked block header follows.
    Skip {
        n: usize,
        bad: bool,
        fresh: bool,
        interrupted: bool,
        lands_valid: bool,
    },
    /// More bytes are needed to decide (at the end of input: a torn tail).
    Wait,
}

/// Decides about the bytes at the start of `b` (non-empty). `at_end`: no
/// more bytes will come; `in_damage`: skipping damage, so this position is
/// no block boundary unless a checked header starts here.
fn scan(b: &[u8], at_end: bool, in_damage: bool) -> Step {
    let skip_to = |from: usize, fresh: bool| -> Step {
        match next_candidate(b, from) {
            Some(Candidate::Valid(i, _)) => Step::Skip {
                n: i,
                bad: true,
                fresh,
                interrupted: false,
                lands_valid: true,
            },
            Some(Candidate::Partial(i)) => Step::Skip {
                n: i,
                bad: true,
                fresh,
                interrupted: false,
                lands_valid: false,
            },
            None => Step::Skip {
                n: b.len(),
                bad: true,
                fresh,
                interrupted: false,
                lands_valid: false,
            },
        }
    };
    // A block may start here: wait for enough bytes to tell a damaged
    // header from one cut off by a crash and a restart (a new session's
    // header starting within this one's).
    let may_start = !in_damage && b.first() == MAGIC.first();
    if may_start && !at_end && b.len() < 2 * HEADER_LEN && parse_header(b).is_none() {
        return Step::Wait;
    }
    if b.len() < HEADER_LEN {
        let n = b.len().min(MAGIC.len());
        if MAGIC.get(..n) == b.get(..n) {
            return Step::Wait;
        }
        return skip_to(1, false);
    }
    let Some(h) = parse_header(b) else {
        // A header cut off by a crash, then the restarted writer's session?
        if let Some(Candidate::Valid(i, next)) = next_candidate(b, 1).filter(|_| may_start) {
            let n = i.min(MAGIC.len());
            if i < HEADER_LEN
                && next.code == BlockKind::Session.code()
                && b.get(..n) == MAGIC.get(..n)
            {
                return Step::Skip {
                    n: i,
                    bad: false,
                    fresh: false,
                    interrupted: true,
                    lands_valid: true,
                };
            }
        }
        // Not a block here (damaged header, or bytes that are no block).
        return skip_to(1, false);
    };
    let total = HEADER_LEN + h.len + TRAILER_LEN;
    if b.len() < total {
        if !at_end {
            return Step::Wait;
        }
        // The input ends inside this block: a torn tail, unless a writer
        // restarted after the crash and appended a new session meanwhile.
        return match next_candidate(b, 1) {
            Some(Candidate::Valid(i, next)) => {
                let interrupted = next.code == BlockKind::Session.code();
                Step::Skip {
                    n: i,
                    bad: !interrupted,
                    fresh: true,
                    interrupted,
                    lands_valid: true,
                }
            }
            _ => Step::Wait,
        };
    }
    let body = b.get(..HEADER_LEN + h.len).unwrap_or(&[]);
    if crc32(body) == le_u32(b, HEADER_LEN + h.len) {
        return Step::Good(h, total);
    }
    match next_candidate(b, 1) {
        Some(Candidate::Valid(i, next)) => {
            let interrupted = i < total && next.code == BlockKind::Session.code();
            Step::Skip {
                n: i,
                bad: !interrupted,
                fresh: true,
                interrupted,
                lands_valid: true,
            }
        }
        Some(Candidate::Partial(i)) if i < total && !at_end => {
            // Cannot tell yet whether a restart interrupted this block.
            Step::Wait
        }
        _ => skip_to(1, true),
    }
}

/// Shared state of [`RawReader`] and [`read_all`].
#[derive(Debug, Clone, Default)]
struct Scanner {
    report: RawReport,
    /// Bytes consumed before the current position.
    offset: u64,
    /// The previous step skipped damage (a run of garbage counts once).
    in_damage: bool,
}

impl Scanner {
    /// The next good block of `b` (the data at the read position), with
    /// the bytes consumed; `None` with the bytes consumed when more data is
    /// needed (at the end: the torn tail was counted).
    fn next(&mut self, b: &[u8], at_end: bool) -> (Option<Block>, usize) {
        let mut pos = 0;
        loop {
            let rest = b.get(pos..).unwrap_or(&[]);
            if rest.is_empty() {
                return (None, pos);
            }
            match scan(rest, at_end, self.in_damage) {
                Step::Good(h, total) => {
                    let data = rest
                        .get(HEADER_LEN..HEADER_LEN + h.len)
                        .unwrap_or(&[])
                        .to_vec();
                    pos += total;
                    self.offset += total as u64;
                    self.report.blocks += 1;
                    self.report.intact_len = self.offset;
                    self.in_damage = false;
                    let block = Block {
                        kind: BlockKind::from_code(h.code),
                        host_mono_ns: h.host_mono_ns,
                        unix_ns: h.unix_ns,
                        data,
                    };
                    return (Some(block), pos);
                }
                Step::Skip {
                    n,
                    bad,
                    fresh,
                    interrupted,
                    lands_valid,
                } => {
                    let n = n.clamp(1, rest.len());
                    if interrupted {
                        self.report.interrupted_blocks += 1;
                    } else if bad && (fresh || !self.in_damage) {
                        self.report.bad_blocks += 1;
                    }
                    // Skipping ends at a checked header (whatever follows is
                    // a new block) or at the end of what is known so far:
                    // then bytes still to come continue the same damage.
                    self.in_damage = bad && !lands_valid;
                    self.report.skipped_bytes += n as u64;
                    self.offset += n as u64;
                    pos += n;
                }
                Step::Wait => {
                    if at_end {
                        self.report.torn_tail_bytes += rest.len() as u64;
                        self.offset += rest.len() as u64;
                        pos += rest.len();
                    }
                    return (None, pos);
                }
            }
        }
    }
}

/// Reads blocks incrementally: push bytes as they are read from a file
/// (possibly one still being written), take blocks out. At the end of the
/// input call [`RawReader::finish`] and take out what remains.
///
/// ```
/// use incline_devices::rawrec::{encode_block, BlockKind, RawReader};
/// let mut file = Vec::new();
/// encode_block(BlockKind::FromDevice, 1, 2, b"abc", &mut file);
/// let mut r = RawReader::new();
/// r.push(&file[..10]);
/// assert!(r.next_block().is_none()); // waits for the rest
/// r.push(&file[10..]);
/// assert_eq!(r.next_block().unwrap().data, b"abc");
/// r.finish();
/// assert!(r.next_block().is_none());
/// assert_eq!(r.report().blocks, 1);
/// ```
#[derive(Debug, Clone, Default)]
pub struct RawReader {
    buf: Vec<u8>,
    pos: usize,
    ended: bool,
    scanner: Scanner,
}

impl RawReader {
    /// A reader at the start of a file.
    pub fn new() -> Self {
        Self::default()
    }

    /// Bytes that follow those pushed before (ignored after
    /// [`RawReader::finish`]).
    pub fn push(&mut self, bytes: &[u8]) {
        if self.ended {
            return;
        }
        if self.pos > 0 && (self.pos >= self.buf.len() || self.pos > 64 * 1024) {
            self.buf.drain(..self.pos.min(self.buf.len()));
            self.pos = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// The input has ended: what [`RawReader::next_block`] cannot complete
    /// any more is the torn tail. Take the remaining blocks out after it.
    pub fn finish(&mut self) {
        self.ended = true;
    }

    /// The next good block, or `None` until more bytes are pushed (after
    /// [`RawReader::finish`]: none is left).
    pub fn next_block(&mut self) -> Option<Block> {
        let rest = self.buf.get(self.pos..).unwrap_or(&[]);
        let (block, used) = self.scanner.next(rest, self.ended);
        self.pos += used;
        if self.ended && block.is_none() {
            self.buf = Vec::new();
            self.pos = 0;
        }
        block
    }

    /// What was found so far.
    pub fn report(&self) -> &RawReport {
        &self.scanner.report
    }

    /// Bytes pushed and not yet consumed (a block still being written).
    pub fn buffered(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    /// Bytes of input consumed so far (blocks, skipped bytes and, after
    /// [`RawReader::finish`], the torn tail).
    pub fn consumed(&self) -> u64 {
        self.scanner.offset
    }
}

impl Iterator for RawReader {
    type Item = Block;
    fn next(&mut self) -> Option<Block> {
        self.next_block()
    }
}

/// One session of a file: its header and the blocks up to the next
/// `Session` block.
#[derive(Debug, Clone, PartialEq)]
pub struct Session {
    /// The header; `None` for blocks before any readable `Session` block
    /// (its block was damaged, or is not a readable header).
    pub header: Option<SessionHeader>,
    /// Host monotonic time of the `Session` block, ns (`None` without one).
    pub host_mono_ns: Option<u64>,
    /// Host wall-clock time of the `Session` block, ns since 1970.
    pub unix_ns: Option<i64>,
    /// The session's blocks in file order, the `Session` block excluded.
    pub blocks: Vec<Block>,
}

/// Reads a whole file: its sessions in order (blocks before the first
/// readable `Session` block form a session without header) and the report.
/// A torn tail is ignored and counted.
pub fn read_all(data: &[u8]) -> (Vec<Session>, RawReport) {
    let mut scanner = Scanner::default();
    let mut sessions: Vec<Session> = Vec::new();
    let mut pos = 0;
    loop {
        let (block, used) = scanner.next(data.get(pos..).unwrap_or(&[]), true);
        pos += used;
        let Some(block) = block else {
            break;
        };
        if block.kind == BlockKind::Session {
            let header = match SessionHeader::from_json(&block.data) {
                Ok(h) => Some(h),
                Err(_) => {
                    scanner.report.bad_headers += 1;
                    None
                }
            };
            sessions.push(Session {
                header,
                host_mono_ns: Some(block.host_mono_ns),
                unix_ns: Some(block.unix_ns),
                blocks: Vec::new(),
            });
            continue;
        }
        if sessions.is_empty() {
            sessions.push(Session {
                header: None,
                host_mono_ns: None,
                unix_ns: None,
                blocks: Vec::new(),
            });
        }
        if let Some(s) = sessions.last_mut() {
            s.blocks.push(block);
        }
    }
    (sessions, scanner.report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restarted_acquisitions_header_says_where_its_time_line_continues() {
        let mut h = SessionHeader::new("xbus");
        assert_eq!(
            SessionHeader::from_json(h.to_json().as_bytes()).expect("reads"),
            h
        );
        h.continues = Some(crate::timeline::TimelineState {
            last_t: 3704.210000000001,
            last_host_ns: 18_446_744_073_709_551_000,
        });
        let back = SessionHeader::from_json(h.to_json().as_bytes()).expect("reads");
        // The time to the bit, the host time to the ns.
        assert_eq!(back, h);
        // One key without the other is a damaged header, said as such.
        let half = h
            .to_json()
            .replace(",\"continues_host_ns\":18446744073709551000", "");
        let e = SessionHeader::from_json(half.as_bytes()).expect_err("half");
        assert!(e.to_string().contains("continues"), "{e}");
    }

    #[test]
    fn crc32_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
        assert_eq!(crc32_update(crc32(b"1234"), b"56789"), 0xCBF4_3926);
    }

    #[test]
    fn json_escapes_round_trip() {
        let mut h = SessionHeader::new("line");
        h.settings_toml = "separator = \"\\t\"\ncolumns = [\"t\", \"ax\"]\n\u{1}é😀".into();
        h.hid_descriptor = Some(vec![0, 0xff, 0x10]);
        let j = h.to_json();
        assert!(j.contains("\"hid_descriptor_hex\":\"00ff10\""));
        assert_eq!(SessionHeader::from_json(j.as_bytes()).unwrap(), h);
        let t = r#" {"format":"incline-raw-recording","format_version":2,"protocol":"x\ud83d\ude00","new":{"a":[1,2,{"b":null}]},"hid_descriptor_hex":"0A0b"} "#;
        let h = SessionHeader::from_json(t.as_bytes()).unwrap();
        assert_eq!(h.protocol, "x😀");
        assert_eq!(h.format_version, 2);
        assert_eq!(h.hid_descriptor, Some(vec![10, 11]));
        for bad in [
            "",
            "[]",
            "{\"format\":\"other\",\"format_version\":1,\"protocol\":\"x\"}",
            "{\"format\":\"incline-raw-recording\",\"protocol\":\"x\"}",
            "{\"format\":\"incline-raw-recording\",\"format_version\":1}",
            "{\"format\":\"incline-raw-recording\",\"format_version\":1,\"protocol\":\"x\",\"hid_descriptor_hex\":\"abc\"}",
            "{\"a\":\"\\ud800\"}",
            "{\"a\":1}x",
        ] {
            assert!(SessionHeader::from_json(bad.as_bytes()).is_err(), "{bad}");
        }
        let deep = "[".repeat(1000);
        assert!(SessionHeader::from_json(deep.as_bytes()).is_err());
        // Unknown nested values are read up to 32 levels below the header.
        let nested = |k: usize| {
            format!(
                "{{\"format\":\"incline-raw-recording\",\"format_version\":1,\"protocol\":\"x\",\"new\":{}{}}}",
                "[".repeat(k),
                "]".repeat(k)
            )
        };
        assert!(SessionHeader::from_json(nested(32).as_bytes()).is_ok());
        assert!(SessionHeader::from_json(nested(33).as_bytes()).is_err());
    }
}
