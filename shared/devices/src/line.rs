//! A configurable text line protocol for DIY wearables: one sample per line,
//! e.g. an Arduino printing `1234,0.01,-0.02,1.00` (ms, then g) over serial.
//!
//! **Why.** Home-made devices print text; rather than a parser per sketch,
//! [`LineSettings`] says what the columns are, how they are separated and
//! how to scale them to SI units, and [`LineDecoder`] (a passive
//! [`Protocol`]: streaming at once, nothing sent) turns the byte stream into
//! [`DeviceSample`]s. [`LineDevice`] prints the same format, for the
//! emulator.
//!
//! **Format.** Lines end in `\n` or `\r\n`. The first `header_lines` lines
//! are skipped, as are blank lines and lines starting with `comment`
//! (default `#`). Fields are separated by `separator` (`,` `;` `\t`, `" "`
//! for runs of spaces, or `whitespace` for runs of spaces and tabs); spaces
//! around fields are ignored and one trailing separator is tolerated.
//! `columns` names each field in order: `t` (time, × `time_scale` to s),
//! `counter` (a sample counter that steps by 1 per sample, wrapping at
//! `counter_bits`), `ax ay az` (× `acc_scale` to m/s^2), `wx wy wz`
//! (× `gyr_scale` to rad/s), `temp` (°C), `skip`. Numbers are Rust `f64`
//! syntax (`1`, `-0.5`, `1e-3`); `nan`/`inf` are rejected.
//!
//! **Damage.** A line is rejected and counted by reason: `not_utf8`,
//! `field_count`, `number`, `line_too_long` (longer than `max_line_bytes`;
//! the decoder skips to the next newline), and for a line whose counter or
//! time does not continue the stream, `counter_backwards`, `counter_jump`,
//! `time_backwards`, `time_jump`. A line that does not continue the last
//! sample (a counter step other than the lines since it, time going back,
//! or with `rate_hz` time ahead by more than the lines since it allow) is
//! held back one line: if the next line continues it, both are delivered
//! (a real gap, or a device restart); if the next line instead continues
//! the last sample, the held line was damaged and is rejected. So one
//! corrupted digit in a counter or time column cannot throw away the lines
//! after it, at the cost of one line of latency after a gap.
//!
//! Without a checksum not every corruption is detectable: most damaged
//! bytes make a bad number, a wrong field count or a discontinuous counter,
//! but a digit changed into another digit of an acceleration column yields
//! a plausible, wrong value that is delivered. Devices that can should add
//! a `counter` column, which at least shows lost lines as
//! [`DeviceSample::missing_before`].
//!
//! `counter` in the samples is the counter column unwrapped (monotonic),
//! else the index of the data line. `device_time_s` is `t × time_scale`,
//! else `counter / rate_hz` when both are known. `missing_before` comes
//! from the counter step, else from the time step with `rate_hz` (more than
//! 1.5 periods), else from rejected lines.

use serde::Deserialize;

use crate::stream::{DeviceModel, DeviceSample, LinkState, Protocol, Rejections};

/// The most columns a line may have.
pub const MAX_COLUMNS: usize = 64;

/// What a field of a line holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Column {
    /// Time, in units of `time_scale` seconds.
    T,
    /// Sample counter (steps by 1 per sample; wraps at `counter_bits`).
    Counter,
    /// Specific force X, in units of `acc_scale` m/s^2.
    Ax,
    /// Specific force Y.
    Ay,
    /// Specific force Z.
    Az,
    /// Rate of turn X, in units of `gyr_scale` rad/s.
    Wx,
    /// Rate of turn Y.
    Wy,
    /// Rate of turn Z.
    Wz,
    /// Temperature, °C.
    Temp,
    /// A field to ignore.
    Skip,
}

impl Column {
    /// The name used in settings.
    pub fn name(self) -> &'static str {
        match self {
            Column::T => "t",
            Column::Counter => "counter",
            Column::Ax => "ax",
            Column::Ay => "ay",
            Column::Az => "az",
            Column::Wx => "wx",
            Column::Wy => "wy",
            Column::Wz => "wz",
            Column::Temp => "temp",
            Column::Skip => "skip",
        }
    }
}

/// Settings of the line protocol (the `[device]` table of a station file).
/// Every key has a default; unknown keys are an error.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LineSettings {
    /// Field separator: `","` (default), `";"`, `"\t"`, `" "` or
    /// `"whitespace"`.
    pub separator: String,
    /// The fields of a line, in order (default `["t", "ax", "ay", "az"]`).
    pub columns: Vec<Column>,
    /// Multiplier from the printed acceleration to m/s^2 (default 1; 9.80665
    /// for g, 9.80665/4096 for raw counts of a ±8 g 16-bit sensor).
    pub acc_scale: f64,
    /// Multiplier from the printed rate of turn to rad/s (default 1;
    /// 0.017453292519943295 for deg/s).
    pub gyr_scale: f64,
    /// Multiplier from the printed time to s (default 1; 0.001 for ms).
    pub time_scale: f64,
    /// Width of the counter column, bits (2..=64), for unwrapping (default 32).
    pub counter_bits: u32,
    /// Nominal sample rate, Hz (default none): gap detection from time,
    /// device time from the counter, and the emulator's rate (100 Hz when
    /// unset).
    pub rate_hz: Option<f64>,
    /// Lines to skip at the start of the stream (default 0).
    pub header_lines: usize,
    /// Lines starting with this are skipped (default `"#"`; empty: none).
    pub comment: String,
    /// The longest line accepted, bytes without the line end (default 256).
    pub max_line_bytes: usize,
}

impl Default for LineSettings {
    fn default() -> Self {
        Self {
            separator: ",".to_string(),
            columns: vec![Column::T, Column::Ax, Column::Ay, Column::Az],
            acc_scale: 1.0,
            gyr_scale: 1.0,
            time_scale: 1.0,
            counter_bits: 32,
            rate_hz: None,
            header_lines: 0,
            comment: "#".to_string(),
            max_line_bytes: 256,
        }
    }
}

/// A bad setting: which key, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line protocol setting `{key}`: {message}")]
pub struct LineSettingsError {
    /// The settings key.
    pub key: &'static str,
    /// What is wrong with it.
    pub message: String,
}

fn bad(key: &'static str, message: impl Into<String>) -> LineSettingsError {
    LineSettingsError {
        key,
        message: message.into(),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sep {
    Char(char),
    Spaces,
    Whitespace,
}

impl Sep {
    fn text(self) -> &'static str {
        match self {
            Sep::Char(',') => ",",
            Sep::Char(';') => ";",
            Sep::Char(_) => "\t",
            Sep::Spaces | Sep::Whitespace => " ",
        }
    }
}

/// Where each quantity is in a line.
#[derive(Debug, Clone, Default)]
struct Indices {
    t: Option<usize>,
    counter: Option<usize>,
    acc: [usize; 3],
    gyr: Option<[usize; 3]>,
    temp: Option<usize>,
}

impl LineSettings {
    /// Checks the settings; the error names the key and says why.
    pub fn validate(&self) -> Result<(), LineSettingsError> {
        self.compile().map(|_| ())
    }

    fn compile(&self) -> Result<(Sep, Indices), LineSettingsError> {
        let sep = match self.separator.as_str() {
            "," => Sep::Char(','),
            ";" => Sep::Char(';'),
            "\t" | "tab" => Sep::Char('\t'),
            " " | "space" => Sep::Spaces,
            "whitespace" => Sep::Whitespace,
            other => {
                return Err(bad(
                    "separator",
                    format!("{other:?} is not one of \",\", \";\", \"\\t\", \" \", \"whitespace\""),
                ))
            }
        };
        if self.columns.is_empty() {
            return Err(bad(
                "columns",
                "is empty; list the fields in order, e.g. [\"t\", \"ax\", \"ay\", \"az\"]",
            ));
        }
        if self.columns.len() > MAX_COLUMNS {
            return Err(bad(
                "columns",
                format!("lists {} fields; at most {MAX_COLUMNS}", self.columns.len()),
            ));
        }
        let find = |c: Column| -> Result<Option<usize>, LineSettingsError> {
            let mut it = self
                .columns
                .iter()
                .enumerate()
                .filter(|(_, x)| **x == c)
                .map(|(i, _)| i);
            let first = it.next();
            if it.next().is_some() {
                return Err(bad(
                    "columns",
                    format!("lists {:?} more than once", c.name()),
                ));
            }
            Ok(first)
        };
        let mut acc = [0usize; 3];
        let mut missing = Vec::new();
        for (slot, c) in acc.iter_mut().zip([Column::Ax, Column::Ay, Column::Az]) {
            match find(c)? {
                Some(i) => *slot = i,
                None => missing.push(c.name()),
            }
        }
        if !missing.is_empty() {
            return Err(bad(
                "columns",
                format!("lacks {} (ax, ay and az are required)", missing.join(", ")),
            ));
        }
        let g = [find(Column::Wx)?, find(Column::Wy)?, find(Column::Wz)?];
        let gyr = match g {
            [Some(x), Some(y), Some(z)] => Some([x, y, z]),
            [None, None, None] => None,
            _ => return Err(bad("columns", "has some of wx, wy, wz but not all three")),
        };
        let idx = Indices {
            t: find(Column::T)?,
            counter: find(Column::Counter)?,
            acc,
            gyr,
            temp: find(Column::Temp)?,
        };
        let finite_nonzero = |key: &'static str, v: f64| {
            if v.is_finite() && v != 0.0 {
                Ok(())
            } else {
                Err(bad(key, format!("{v} must be a finite, non-zero number")))
            }
        };
        finite_nonzero("acc_scale", self.acc_scale)?;
        finite_nonzero("gyr_scale", self.gyr_scale)?;
        if !(self.time_scale.is_finite() && self.time_scale > 0.0) {
            return Err(bad(
                "time_scale",
                format!(
                    "{} must be a positive number of seconds per unit (0.001 for ms)",
                    self.time_scale
                ),
            ));
        }
        if !(2..=64).contains(&self.counter_bits) {
            return Err(bad(
                "counter_bits",
                format!(
                    "{} is not in 2..=64 (a 1-bit counter cannot tell forward from back)",
                    self.counter_bits
                ),
            ));
        }
        if let Some(r) = self.rate_hz {
            if !(r.is_finite() && r > 0.0 && r <= 1e6) {
                return Err(bad(
                    "rate_hz",
                    format!("{r} is not a rate in Hz (0 < rate_hz <= 1e6)"),
                ));
            }
        }
        if self.comment.contains(['\n', '\r']) {
            return Err(bad("comment", "must not contain a line end"));
        }
        if !(16..=65536).contains(&self.max_line_bytes) {
            return Err(bad(
                "max_line_bytes",
                format!("{} is not in 16..=65536", self.max_line_bytes),
            ));
        }
        Ok((sep, idx))
    }

    fn counter_mask(&self) -> u64 {
        if self.counter_bits >= 64 {
            u64::MAX
        } else {
            (1u64 << self.counter_bits.max(1)) - 1
        }
    }
}

/// One line that parsed.
#[derive(Debug, Clone, Copy)]
struct Parsed {
    /// Index of the data line.
    line: u64,
    t: Option<f64>,
    counter: Option<u64>,
    acc: [f64; 3],
    gyr: Option<[f64; 3]>,
    temp: Option<f64>,
}

/// The last delivered sample.
#[derive(Debug, Clone, Copy)]
struct Anchor {
    line: u64,
    t: Option<f64>,
    counter: Option<u64>,
    unwrapped: u64,
}

/// How a line relates to an anchor.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Relation {
    /// Continues it (within the lines since it).
    Continues,
    /// Counter forward, but further than the lines since it allow.
    CounterJump,
    /// Time forward by more than the lines since it allow (with `rate_hz`).
    TimeJump,
    /// Counter backwards or repeated.
    CounterBack,
    /// Time backwards.
    TimeBack,
}

/// Host side of the line protocol: incremental over arbitrary chunks.
#[derive(Debug, Clone)]
pub struct LineDecoder {
    settings: LineSettings,
    sep: Sep,
    idx: Indices,
    mask: u64,
    buf: Vec<u8>,
    discarding: bool,
    lines_seen: u64,
    data_lines: u64,
    rejections: Rejections,
    anchor: Option<Anchor>,
    pending: Option<Parsed>,
    rejected_since_sample: bool,
    samples: u64,
    last_field_count: usize,
}

impl LineDecoder {
    /// A decoder for valid settings.
    pub fn new(settings: LineSettings) -> Result<Self, LineSettingsError> {
        let (sep, idx) = settings.compile()?;
        let mask = settings.counter_mask();
        Ok(Self {
            settings,
            sep,
            idx,
            mask,
            buf: Vec::new(),
            discarding: false,
            lines_seen: 0,
            data_lines: 0,
            rejections: Rejections::default(),
            anchor: None,
            pending: None,
            rejected_since_sample: false,
            samples: 0,
            last_field_count: 0,
        })
    }

    /// The settings.
    pub fn settings(&self) -> &LineSettings {
        &self.settings
    }

    /// Samples delivered so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    fn reject(&mut self, reason: &'static str) {
        self.rejections.count(reason);
        self.rejected_since_sample = true;
    }

    fn end_line(&mut self, out: &mut Vec<DeviceSample>) {
        let line = std::mem::take(&mut self.buf);
        let discarded = std::mem::replace(&mut self.discarding, false);
        self.lines_seen += 1;
        if self.lines_seen <= self.settings.header_lines as u64 {
            self.buf = line;
            self.buf.clear();
            return;
        }
        if discarded {
            self.data_lines += 1;
            self.buf = line;
            self.buf.clear();
            return;
        }
        let body = line.strip_suffix(b"\r").unwrap_or(&line);
        let trimmed = body.trim_ascii();
        let comment = self.settings.comment.as_bytes();
        if trimmed.is_empty() || (!comment.is_empty() && trimmed.starts_with(comment)) {
            self.buf = line;
            self.buf.clear();
            return;
        }
        let index = self.data_lines;
        self.data_lines += 1;
        let parsed = match std::str::from_utf8(trimmed) {
            Err(_) => Err("not_utf8"),
            Ok(text) => self.parse(text, index),
        };
        self.buf = line;
        self.buf.clear();
        match parsed {
            Err(reason) => self.reject(reason),
            Ok(p) => self.sequence(p, out),
        }
    }

    fn parse(&mut self, text: &str, line: u64) -> Result<Parsed, &'static str> {
        let n = self.settings.columns.len();
        // At most n + 2 fields are looked at: enough to tell a wrong count.
        let mut fields: Vec<&str> = match self.sep {
            Sep::Char(c) => text.split(c).map(str::trim).take(n + 2).collect(),
            Sep::Spaces => text
                .split(' ')
                .filter(|f| !f.is_empty())
                .take(n + 2)
                .collect(),
            Sep::Whitespace => text.split_ascii_whitespace().take(n + 2).collect(),
        };
        if fields.len() == n + 1 && fields.last().is_some_and(|f| f.is_empty()) {
            fields.pop();
        }
        if fields.len() != n {
            self.last_field_count = match self.sep {
                Sep::Char(c) => text.split(c).count(),
                Sep::Spaces => text.split(' ').filter(|f| !f.is_empty()).count(),
                Sep::Whitespace => text.split_ascii_whitespace().count(),
            };
            return Err("field_count");
        }
        let num = |i: usize| -> Result<f64, &'static str> {
            let f = fields.get(i).ok_or("field_count")?;
            match f.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err("number"),
            }
        };
        let t = match self.idx.t {
            Some(i) => Some(num(i)? * self.settings.time_scale),
            None => None,
        };
        let counter = match self.idx.counter {
            Some(i) => Some(
                fields
                    .get(i)
                    .and_then(|f| f.parse::<u64>().ok())
                    .ok_or("number")?
                    & self.mask,
            ),
            None => None,
        };
        let mut acc = [0.0; 3];
        for (a, i) in acc.iter_mut().zip(self.idx.acc) {
            *a = num(i)? * self.settings.acc_scale;
        }
        let gyr = match self.idx.gyr {
            Some(g) => {
                let mut w = [0.0; 3];
                for (a, i) in w.iter_mut().zip(g) {
                    *a = num(i)? * self.settings.gyr_scale;
                }
                Some(w)
            }
            None => None,
        };
        let temp = match self.idx.temp {
            Some(i) => Some(num(i)?),
            None => None,
        };
        Ok(Parsed {
            line,
            t,
            counter,
            acc,
            gyr,
            temp,
        })
    }

    /// How `p` relates to `a`; `strict`: the step must fit the lines since
    /// `a`, else any forward step continues.
    fn relation(&self, a: &Anchor, p: &Parsed, strict: bool) -> Relation {
        let lines = p.line.saturating_sub(a.line).max(1);
        let half = if self.settings.counter_bits >= 64 {
            1u64 << 63
        } else {
            1u64 << (self.settings.counter_bits.max(1) - 1)
        };
        if let (Some(c0), Some(c1)) = (a.counter, p.counter) {
            let step = c1.wrapping_sub(c0) & self.mask;
            if step == 0 || step >= half {
                return Relation::CounterBack;
            }
            if strict && step > lines {
                return Relation::CounterJump;
            }
        }
        if let (Some(t0), Some(t1)) = (a.t, p.t) {
            let dt = t1 - t0;
            if dt < 0.0 {
                return Relation::TimeBack;
            }
            if let Some(rate) = self.settings.rate_hz {
                if strict && dt * rate > lines as f64 + 0.5 {
                    return Relation::TimeJump;
                }
            }
        }
        Relation::Continues
    }

    fn sequence(&mut self, p: Parsed, out: &mut Vec<DeviceSample>) {
        let Some(a) = self.anchor else {
            self.emit(None, p, out);
            return;
        };
        let rel = self.relation(&a, &p, true);
        if let Some(held) = self.pending.take() {
            if rel == Relation::Continues {
                let why = self.relation(&a, &held, true);
                self.reject(reason_for(why));
                self.emit(Some(a), p, out);
            } else if self.continues_loosely(&held, &p) {
                self.emit(Some(a), held, out);
                let a2 = self.anchor;
                self.emit(a2, p, out);
            } else {
                let why = self.relation(&a, &held, true);
                self.reject(reason_for(why));
                self.pending = Some(p);
            }
            return;
        }
        if rel == Relation::Continues {
            self.emit(Some(a), p, out);
        } else {
            self.pending = Some(p);
        }
    }

    fn continues_loosely(&self, held: &Parsed, p: &Parsed) -> bool {
        let a = Anchor {
            line: held.line,
            t: held.t,
            counter: held.counter,
            unwrapped: 0,
        };
        self.relation(&a, p, false) == Relation::Continues
    }

    fn emit(&mut self, prev: Option<Anchor>, p: Parsed, out: &mut Vec<DeviceSample>) {
        let rate = self.settings.rate_hz;
        let (unwrapped, missing) = match (prev, p.counter) {
            (None, Some(c)) => (c, 0),
            (None, None) => (p.line, 0),
            (Some(a), Some(c)) => {
                let step = a.counter.map_or(1, |c0| c.wrapping_sub(c0) & self.mask);
                let back =
                    step == 0 || step >= 1u64 << (self.settings.counter_bits.clamp(1, 64) - 1);
                if back {
                    // A confirmed restart of the device: a new counter run.
                    (a.unwrapped.saturating_add(1), 0)
                } else {
                    (a.unwrapped.saturating_add(step), step - 1)
                }
            }
            (Some(a), None) => {
                let lines = p.line.saturating_sub(a.line);
                let missing = match (a.t, p.t, rate) {
                    (Some(t0), Some(t1), Some(r)) => {
                        let periods = (t1 - t0) * r;
                        if periods > 1.5 {
                            (periods.round() as u64).saturating_sub(1)
                        } else {
                            0
                        }
                    }
                    (Some(_), Some(_), None) | (None, _, _) | (_, None, _) => {
                        lines.saturating_sub(1)
                    }
                };
                (p.line, missing)
            }
        };
        let device_time_s = match (p.t, p.counter, rate) {
            (Some(t), _, _) => Some(t),
            (None, Some(_), Some(r)) => Some(unwrapped as f64 / r),
            _ => None,
        };
        out.push(DeviceSample {
            counter: unwrapped,
            device_time_s,
            acc: Some(p.acc),
            gyr: p.gyr,
            temperature_c: p.temp,
            missing_before: missing,
            corrupt_before: std::mem::take(&mut self.rejected_since_sample),
        });
        self.samples += 1;
        self.anchor = Some(Anchor {
            line: p.line,
            t: p.t,
            counter: p.counter,
            unwrapped,
        });
    }
}

fn reason_for(r: Relation) -> &'static str {
    match r {
        Relation::CounterBack => "counter_backwards",
        Relation::TimeBack => "time_backwards",
        Relation::CounterJump => "counter_jump",
        Relation::TimeJump | Relation::Continues => "time_jump",
    }
}

impl Protocol for LineDecoder {
    fn name(&self) -> &'static str {
        "line"
    }

    fn finish(&mut self, out: &mut Vec<DeviceSample>) {
        // A last line without its line end.
        if !self.buf.is_empty() || self.discarding {
            self.push(b"\n", out, &mut Vec::new());
        }
    }

    /// A new session: the header is skipped again and the counter starts
    /// over (rejection counts are kept).
    fn on_connect(&mut self, _to_device: &mut Vec<u8>) {
        self.buf.clear();
        self.discarding = false;
        self.lines_seen = 0;
        self.anchor = None;
        self.pending = None;
    }

    fn push(&mut self, bytes: &[u8], out: &mut Vec<DeviceSample>, _to_device: &mut Vec<u8>) {
        let max = self.settings.max_line_bytes;
        let mut rest = bytes;
        while !rest.is_empty() {
            let (seg, nl) = match rest.iter().position(|b| *b == b'\n') {
                Some(i) => (rest.get(..i).unwrap_or(&[]), true),
                None => (rest, false),
            };
            rest = rest.get(seg.len() + usize::from(nl)..).unwrap_or(&[]);
            if !self.discarding {
                // The line end's `\r` is not counted against the limit.
                if self.buf.len() + seg.len() > max + 1 {
                    self.reject("line_too_long");
                    self.discarding = true;
                    self.buf.clear();
                } else {
                    self.buf.extend_from_slice(seg);
                }
            }
            if nl {
                if !self.discarding && self.buf.len() > max && self.buf.last() != Some(&b'\r') {
                    self.reject("line_too_long");
                    self.discarding = true;
                    self.buf.clear();
                }
                self.end_line(out);
            }
        }
    }

    fn state(&self) -> LinkState {
        LinkState::Streaming
    }

    fn rejections(&self) -> &Rejections {
        &self.rejections
    }

    fn rate_hz(&self) -> Option<f64> {
        self.settings.rate_hz
    }

    fn advice(&self) -> Option<String> {
        if self.samples > 0 || self.rejections.total() < 20 {
            return None;
        }
        let (reason, _) = self.rejections.iter().max_by_key(|(_, n)| *n)?;
        let n = self.settings.columns.len();
        Some(match reason {
            "field_count" => format!(
                "no line decoded: lines have {} fields but `columns` lists {n}; check `columns` and `separator` ({:?})",
                self.last_field_count, self.settings.separator
            ),
            "number" => "no line decoded: fields are not numbers; check `separator`, `columns` and `header_lines`".to_string(),
            "not_utf8" => "no line decoded: the bytes are not text; check the baud rate and that the device prints the line protocol".to_string(),
            "line_too_long" => format!(
                "no line decoded: no line end within `max_line_bytes` ({}); check the baud rate and that lines end in \\n",
                self.settings.max_line_bytes
            ),
            _ => "no line decoded: the counter or time column never continues; check the order of `columns`, `counter_bits` and `rate_hz`".to_string(),
        })
    }
}

/// Device side of the line protocol, for the emulator: prints one line per
/// sample in the configured format (header lines first), with a counter
/// wrapping at `counter_bits` and time `n / rate_hz`.
#[derive(Debug, Clone)]
pub struct LineDevice {
    settings: LineSettings,
    sep: Sep,
    mask: u64,
    n: u64,
    header_sent: bool,
}

fn fmt_num(v: f64) -> String {
    if (v - v.round()).abs() < 1e-9 && v.abs() < 1e15 {
        format!("{:.0}", v.round())
    } else {
        format!("{v:.6}")
    }
}

impl LineDevice {
    /// A device printing lines as `settings` describe.
    pub fn new(settings: LineSettings) -> Result<Self, LineSettingsError> {
        let (sep, _) = settings.compile()?;
        let mask = settings.counter_mask();
        Ok(Self {
            settings,
            sep,
            mask,
            n: 0,
            header_sent: false,
        })
    }

    /// Starts the counter at `n` (e.g. just below a wrap, for tests).
    pub fn with_start(mut self, n: u64) -> Self {
        self.n = n;
        self
    }

    /// The settings.
    pub fn settings(&self) -> &LineSettings {
        &self.settings
    }
}

impl DeviceModel for LineDevice {
    fn on_host_bytes(&mut self, _bytes: &[u8], _to_host: &mut Vec<u8>) {}

    fn is_streaming(&self) -> bool {
        true
    }

    fn rate_hz(&self) -> f64 {
        self.settings.rate_hz.unwrap_or(100.0)
    }

    fn encode_sample(&mut self, acc: [f64; 3], gyr: Option<[f64; 3]>, to_host: &mut Vec<u8>) {
        let sep = self.sep.text();
        if !self.header_sent {
            self.header_sent = true;
            for i in 0..self.settings.header_lines {
                if i == 0 {
                    let names: Vec<&str> = self.settings.columns.iter().map(|c| c.name()).collect();
                    to_host.extend_from_slice(names.join(sep).as_bytes());
                } else {
                    to_host.extend_from_slice(b"incline line device");
                }
                to_host.push(b'\n');
            }
        }
        let s = &self.settings;
        let t_s = self.n as f64 / self.rate_hz();
        let w = gyr.unwrap_or([0.0; 3]);
        let fields: Vec<String> = s
            .columns
            .iter()
            .map(|c| match c {
                Column::T => fmt_num(t_s / s.time_scale),
                Column::Counter => (self.n & self.mask).to_string(),
                Column::Ax => fmt_num(acc[0] / s.acc_scale),
                Column::Ay => fmt_num(acc[1] / s.acc_scale),
                Column::Az => fmt_num(acc[2] / s.acc_scale),
                Column::Wx => fmt_num(w[0] / s.gyr_scale),
                Column::Wy => fmt_num(w[1] / s.gyr_scale),
                Column::Wz => fmt_num(w[2] / s.gyr_scale),
                Column::Temp => "25.00".to_string(),
                Column::Skip => "0".to_string(),
            })
            .collect();
        to_host.extend_from_slice(fields.join(sep).as_bytes());
        to_host.push(b'\n');
        self.n = self.n.wrapping_add(1);
    }
}
