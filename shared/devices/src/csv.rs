//! Text CSV recordings: `t,ax,ay,az[,wx,wy,wz]` (s, m/s^2, rad/s), the
//! simplest way to bring any device's data (and the simulator's trials) to the
//! filter.
//!
//! A header line is required; columns are found by name (case-insensitive, in
//! any order, extra columns ignored) and the gyroscope columns are optional.
//! Rows are parsed by hand (`str::parse::<f64>`) while streaming from an
//! [`std::io::BufRead`], so a day at 100 Hz (8.64 M rows) reads in seconds.
//!
//! A malformed row (wrong number of columns, text that is not a number, bytes
//! that are not UTF-8) is not fatal: it is skipped and counted in the
//! [`CsvReport`], which keeps the first few line numbers and reasons. `NaN`
//! and `inf` are numbers here and pass through (the filter flags them).
//! Blank lines and a trailing `\r` (CRLF files) are fine.

use std::io::BufRead;

use incline_filter::Sample;
use serde::Serialize;

/// How many skipped rows a [`CsvReport`] keeps in detail.
pub const MAX_REPORTED_ROWS: usize = 10;

/// The longest offending field text kept in a [`RowFault::BadNumber`].
const MAX_FIELD_TEXT: usize = 40;

/// Where the wanted quantities are in each row (0-based column indices).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Columns {
    /// Column of `t` (s).
    pub t: usize,
    /// Columns of `ax`, `ay`, `az` (m/s^2).
    pub acc: [usize; 3],
    /// Columns of `wx`, `wy`, `wz` (rad/s), when the file has a gyroscope.
    pub gyr: Option<[usize; 3]>,
    /// Column of `temp_c` (degC), when the file has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub temp: Option<usize>,
    /// Number of columns in the header; every data row must have as many.
    pub count: usize,
}

/// Why a data row was skipped.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, thiserror::Error)]
pub enum RowFault {
    /// The row does not have as many columns as the header.
    #[error("expected {expected} columns, found {found}")]
    ColumnCount {
        /// Columns in the header.
        expected: usize,
        /// Columns in this row.
        found: usize,
    },
    /// A wanted field is not a number (empty, or text `f64` does not parse).
    #[error("column {column}: {text:?} is not a number")]
    BadNumber {
        /// Name of the column (`t`, `ax`, ..., `wz`).
        column: &'static str,
        /// The field's text (cut to 40 characters).
        text: String,
    },
    /// The line is not valid UTF-8.
    #[error("line is not valid UTF-8")]
    NotUtf8,
}

/// One skipped row: where and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SkippedRow {
    /// 1-based line number in the file (the header is a line).
    pub line: u64,
    /// Why it was skipped.
    pub fault: RowFault,
}

/// What a read did: rows taken, rows skipped and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CsvReport {
    /// The columns found in the header.
    pub columns: Columns,
    /// Data rows decoded into samples.
    pub rows_read: u64,
    /// Malformed data rows skipped.
    pub rows_skipped: u64,
    /// Blank (empty or whitespace-only) lines ignored.
    pub blank_lines: u64,
    /// The first [`MAX_REPORTED_ROWS`] skipped rows, in file order.
    pub first_skipped: Vec<SkippedRow>,
}

impl CsvReport {
    /// Whether the file has gyroscope columns.
    pub fn has_gyro(&self) -> bool {
        self.columns.gyr.is_some()
    }
}

/// Why a CSV header could not be used (fatal: nothing can be read).
#[derive(Debug, thiserror::Error)]
pub enum CsvHeaderError {
    /// Reading the header line failed.
    #[error("reading the CSV header: {0}")]
    Io(#[from] std::io::Error),
    /// The input has no header line (it is empty or only blank lines).
    #[error("the CSV input is empty: a header line (t,ax,ay,az[,wx,wy,wz]) is required")]
    Empty,
    /// The header line is not valid UTF-8.
    #[error("the CSV header line is not valid UTF-8")]
    NotUtf8,
    /// A required column is not in the header (a file without a header
    /// line ends up here, as its first row is taken for the header).
    #[error("the CSV header has no column {0:?} (header: {1:?}); required: t,ax,ay,az")]
    MissingColumn(&'static str, String),
    /// A wanted column name appears more than once.
    #[error("the CSV header has column {0:?} more than once")]
    DuplicateColumn(&'static str),
    /// Some but not all of the gyroscope columns `wx,wy,wz` are present.
    #[error(
        "the CSV header has some gyroscope columns but not {0:?}: give all of wx,wy,wz or none"
    )]
    PartialGyro(&'static str),
}

/// Why reading CSV rows stopped (fatal; malformed rows are not errors).
#[derive(Debug, thiserror::Error)]
pub enum CsvReadError {
    /// The underlying reader failed.
    #[error("reading CSV line {line}: {source}")]
    Io {
        /// 1-based number of the line being read.
        line: u64,
        /// The reader's error.
        source: std::io::Error,
    },
}

/// Why [`read`] failed: the header, or the reader part-way.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    /// The header line is missing or unusable.
    #[error(transparent)]
    Header(#[from] CsvHeaderError),
    /// The reader failed part-way through the rows.
    #[error(transparent)]
    Read(#[from] CsvReadError),
}

/// Column names, in the order of the slots of a parsed row.
const NAMES: [&str; 8] = ["t", "ax", "ay", "az", "wx", "wy", "wz", "temp_c"];

/// Finds the wanted columns in a header line (without its line ending).
///
/// Names are trimmed, unquoted (`"t"`) and compared case-insensitively;
/// `time` is accepted for `t`. A leading UTF-8 byte-order mark is ignored.
pub fn parse_header(line: &str) -> Result<Columns, CsvHeaderError> {
    let line = line.strip_prefix('\u{feff}').unwrap_or(line);
    let line = line.strip_suffix('\r').unwrap_or(line);
    let mut slots: [Option<usize>; 8] = [None; 8];
    let mut count = 0;
    for (i, raw) in line.split(',').enumerate() {
        count = i + 1;
        let name = raw.trim();
        let name = name
            .strip_prefix('"')
            .and_then(|n| n.strip_suffix('"'))
            .unwrap_or(name)
            .trim();
        let slot = if name.eq_ignore_ascii_case("time") {
            Some(0)
        } else {
            NAMES.iter().position(|n| name.eq_ignore_ascii_case(n))
        };
        if let Some(s) = slot {
            if slots[s].is_some() {
                return Err(CsvHeaderError::DuplicateColumn(NAMES[s]));
            }
            slots[s] = Some(i);
        }
    }
    let required =
        |s: usize| slots[s].ok_or_else(|| CsvHeaderError::MissingColumn(NAMES[s], line.to_owned()));
    let t = required(0)?;
    let acc = [required(1)?, required(2)?, required(3)?];
    let gyr = match (slots[4], slots[5], slots[6]) {
        (None, None, None) => None,
        (Some(x), Some(y), Some(z)) => Some([x, y, z]),
        (x, y, _) => {
            let missing = if x.is_none() {
                "wx"
            } else if y.is_none() {
                "wy"
            } else {
                "wz"
            };
            return Err(CsvHeaderError::PartialGyro(missing));
        }
    };
    Ok(Columns {
        t,
        acc,
        gyr,
        temp: slots[7],
        count,
    })
}

/// Streaming CSV reader: an iterator of samples over any [`BufRead`].
///
/// Malformed rows are skipped and counted ([`CsvReader::report`]); an item is
/// an error only when the underlying reader fails, after which the iterator
/// ends.
#[derive(Debug)]
pub struct CsvReader<R> {
    reader: R,
    /// For each column, the slot it fills (index into [`NAMES`]), if wanted.
    slot_of_column: Vec<Option<u8>>,
    buf: Vec<u8>,
    line: u64,
    /// Bytes consumed (the header and the rows read).
    offset: u64,
    done: bool,
    /// Temperature of the last row read, degC (a `temp_c` column).
    temp: Option<f64>,
    report: CsvReport,
}

impl<R: BufRead> CsvReader<R> {
    /// Reads the header line (skipping blank lines before it) and prepares
    /// to stream the rows.
    pub fn new(mut reader: R) -> Result<Self, CsvHeaderError> {
        let mut buf = Vec::new();
        let mut line = 0u64;
        let mut blank_lines = 0u64;
        let mut offset = 0u64;
        let columns = loop {
            buf.clear();
            if reader.read_until(b'\n', &mut buf)? == 0 {
                return Err(CsvHeaderError::Empty);
            }
            line += 1;
            offset += buf.len() as u64;
            let text =
                std::str::from_utf8(trim_line_end(&buf)).map_err(|_| CsvHeaderError::NotUtf8)?;
            let text = match line {
                1 => text.strip_prefix('\u{feff}').unwrap_or(text),
                _ => text,
            };
            if text.trim().is_empty() {
                blank_lines += 1;
                continue;
            }
            break parse_header(text)?;
        };
        let mut slot_of_column = vec![None; columns.count];
        let mut set = |col: usize, slot: u8| {
            if let Some(c) = slot_of_column.get_mut(col) {
                *c = Some(slot);
            }
        };
        set(columns.t, 0);
        for (k, &c) in columns.acc.iter().enumerate() {
            set(c, 1 + k as u8);
        }
        if let Some(g) = columns.gyr {
            for (k, &c) in g.iter().enumerate() {
                set(c, 4 + k as u8);
            }
        }
        if let Some(c) = columns.temp {
            set(c, 7);
        }
        Ok(Self {
            reader,
            slot_of_column,
            buf,
            line,
            offset,
            done: false,
            temp: None,
            report: CsvReport {
                columns,
                rows_read: 0,
                rows_skipped: 0,
                blank_lines,
                first_skipped: Vec::new(),
            },
        })
    }

    /// Temperature of the row last handed out, degC (`None` without a
    /// `temp_c` column or when that row's field is empty).
    pub fn temperature(&self) -> Option<f64> {
        self.temp
    }

    /// The columns found in the header.
    pub fn columns(&self) -> &Columns {
        &self.report.columns
    }

    /// What has been read so far.
    pub fn report(&self) -> &CsvReport {
        &self.report
    }

    /// Bytes consumed so far: the offset of the next line.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// Lines read so far (the header included).
    pub fn line(&self) -> u64 {
        self.line
    }

    /// Continues at byte `offset`, a line start that [`CsvReader::offset`]
    /// gave for this file after `line` lines and `rows` rows (counted as
    /// read).
    pub fn seek_to(&mut self, offset: u64, line: u64, rows: u64) -> std::io::Result<()>
    where
        R: std::io::Seek,
    {
        self.reader.seek(std::io::SeekFrom::Start(offset))?;
        self.offset = offset;
        self.line = line;
        self.report.rows_read = rows;
        self.done = false;
        Ok(())
    }

    /// The report, consuming the reader.
    pub fn into_report(self) -> CsvReport {
        self.report
    }

    fn skip(&mut self, fault: RowFault) {
        self.report.rows_skipped += 1;
        if self.report.first_skipped.len() < MAX_REPORTED_ROWS {
            self.report.first_skipped.push(SkippedRow {
                line: self.line,
                fault,
            });
        }
    }

    /// Parses the row `line` (with or without its line end): `Ok(None)`
    /// for a blank line. An associated function over the fields it reads,
    /// so the line can be the reader's own buffer.
    fn parse_row(
        slots: &[Option<u8>],
        columns: &Columns,
        line: &[u8],
    ) -> Result<Option<(Sample, Option<f64>)>, RowFault> {
        let line = trim_line_end(line);
        match Self::parse_ascii_row(slots, columns, line) {
            Some(row) => Ok(Some(row)),
            None => Self::parse_text_row(slots, columns, line),
        }
    }

    /// The common row, on its bytes: all ASCII, every wanted field a
    /// number, as many columns as the header. For such a line (ASCII text
    /// is UTF-8, and `str::trim` strips exactly [`is_space`] from it) this
    /// is what [`CsvReader::parse_text_row`] gives, without the UTF-8
    /// check, the `str` splitting and trimming per field (measured: about
    /// half of acquisition's CPU per sample at full speed went to them).
    /// Anything else (`None`: a blank line, a bad field, a wrong column
    /// count, non-ASCII bytes) goes to that path, which says why.
    #[inline]
    fn parse_ascii_row(
        slots: &[Option<u8>],
        columns: &Columns,
        line: &[u8],
    ) -> Option<(Sample, Option<f64>)> {
        if !line.is_ascii() {
            return None;
        }
        let mut values = [0.0f64; 8];
        let mut temp = None;
        let mut found = 0usize;
        for field in line.split(|&b| b == b',') {
            if let Some(Some(slot)) = slots.get(found) {
                let slot = usize::from(*slot);
                let v = parse_ascii_f64(trim_space(field));
                if slot == 7 {
                    temp = v.filter(|v| v.is_finite());
                } else {
                    *values.get_mut(slot)? = v?;
                }
            }
            found += 1;
        }
        if found != columns.count {
            return None;
        }
        let [t, ax, ay, az, wx, wy, wz, _] = values;
        Some((
            Sample {
                t,
                acc: [ax, ay, az],
                gyr: columns.gyr.map(|_| [wx, wy, wz]),
            },
            temp,
        ))
    }

    /// Parses a row as text (any row; see [`CsvReader::parse_row`]).
    fn parse_text_row(
        slots: &[Option<u8>],
        columns: &Columns,
        line: &[u8],
    ) -> Result<Option<(Sample, Option<f64>)>, RowFault> {
        let text = std::str::from_utf8(line).map_err(|_| RowFault::NotUtf8)?;
        if text.trim().is_empty() {
            return Ok(None);
        }
        let mut values = [0.0f64; 8];
        let mut temp = None;
        let mut found = 0usize;
        for field in text.split(',') {
            if let Some(Some(slot)) = slots.get(found) {
                let slot = usize::from(*slot);
                let f = field.trim();
                if slot == 7 {
                    // temp_c is optional per row: empty or not a number is none.
                    temp = parse_f64(f).ok().filter(|v| v.is_finite());
                    found += 1;
                    continue;
                }
                match parse_f64(f) {
                    Ok(v) => {
                        if let Some(dst) = values.get_mut(slot) {
                            *dst = v;
                        }
                    }
                    Err(_) => {
                        return Err(RowFault::BadNumber {
                            column: NAMES.get(slot).copied().unwrap_or("?"),
                            text: f.chars().take(MAX_FIELD_TEXT).collect(),
                        });
                    }
                }
            }
            found += 1;
        }
        let expected = columns.count;
        if found != expected {
            return Err(RowFault::ColumnCount { expected, found });
        }
        let [t, ax, ay, az, wx, wy, wz, _] = values;
        Ok(Some((
            Sample {
                t,
                acc: [ax, ay, az],
                gyr: columns.gyr.map(|_| [wx, wy, wz]),
            },
            temp,
        )))
    }
}

impl<R: BufRead> Iterator for CsvReader<R> {
    type Item = Result<Sample, CsvReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            // A line whole in the reader's buffer is parsed there; one
            // across its end (or the last, without a newline) is gathered
            // in `buf` first. Measured: copying every line out of the
            // buffer (`read_until`) was a fifth of reading a CSV recording.
            let (n, parsed) = match self.reader.fill_buf() {
                Ok([]) => {
                    self.done = true;
                    continue;
                }
                Ok(avail) => {
                    if let Some((n, sample, temp)) =
                        plain_row(&self.slot_of_column, &self.report.columns, avail)
                    {
                        self.reader.consume(n);
                        self.line += 1;
                        self.offset += n as u64;
                        self.temp = temp;
                        self.report.rows_read += 1;
                        return Some(Ok(sample));
                    }
                    match avail.iter().position(|&b| b == b'\n') {
                        Some(i) => {
                            let line = &avail[..=i];
                            let parsed =
                                Self::parse_row(&self.slot_of_column, &self.report.columns, line);
                            (i + 1, parsed)
                        }
                        None => {
                            self.buf.clear();
                            match self.reader.read_until(b'\n', &mut self.buf) {
                                Ok(0) => {
                                    self.done = true;
                                    continue;
                                }
                                Ok(n) => {
                                    let parsed = Self::parse_row(
                                        &self.slot_of_column,
                                        &self.report.columns,
                                        &self.buf,
                                    );
                                    // Consumed by `read_until` already.
                                    self.line += 1;
                                    self.offset += n as u64;
                                    match self.accept(parsed) {
                                        Some(item) => return Some(item),
                                        None => continue,
                                    }
                                }
                                Err(e) => match self.io_error(e) {
                                    Some(item) => return Some(item),
                                    None => continue,
                                },
                            }
                        }
                    }
                }
                Err(e) => match self.io_error(e) {
                    Some(item) => return Some(item),
                    None => continue,
                },
            };
            self.reader.consume(n);
            self.line += 1;
            self.offset += n as u64;
            if let Some(item) = self.accept(parsed) {
                return Some(item);
            }
        }
        None
    }
}

impl<R: BufRead> CsvReader<R> {
    /// Counts a parsed line: the sample to hand out, or `None` for a blank
    /// or skipped line (read the next).
    #[inline]
    fn accept(
        &mut self,
        parsed: Result<Option<(Sample, Option<f64>)>, RowFault>,
    ) -> Option<Result<Sample, CsvReadError>> {
        match parsed {
            Ok(Some((s, temp))) => {
                self.temp = temp;
                self.report.rows_read += 1;
                Some(Ok(s))
            }
            Ok(None) => {
                self.report.blank_lines += 1;
                None
            }
            Err(fault) => {
                self.skip(fault);
                None
            }
        }
    }

    /// A read error: `None` to try again (interrupted), else the error,
    /// after which the iterator ends.
    #[cold]
    fn io_error(&mut self, e: std::io::Error) -> Option<Result<Sample, CsvReadError>> {
        if e.kind() == std::io::ErrorKind::Interrupted {
            return None;
        }
        self.done = true;
        Some(Err(CsvReadError::Io {
            line: self.line + 1,
            source: e,
        }))
    }
}

/// Reads a whole CSV recording into memory.
pub fn read<R: BufRead>(reader: R) -> Result<(Vec<Sample>, CsvReport), CsvError> {
    let mut rows = CsvReader::new(reader)?;
    let mut samples = Vec::new();
    for s in rows.by_ref() {
        samples.push(s?);
    }
    Ok((samples, rows.into_report()))
}

/// Reads CSV text already in memory (see [`read`]).
pub fn decode(bytes: &[u8]) -> Result<(Vec<Sample>, CsvReport), CsvError> {
    read(bytes)
}

/// The row at the start of `avail` when it is the plain form recordings
/// hold, in one pass over its bytes up to its `\n`: every wanted field
/// `[-+]?digits[.digits]` within [`plain_decimal`]'s limits (the same
/// value: [`plain_decimal_prefix`] reads both), the other fields ASCII, as
/// many fields as the header, no `\r`. Returns the bytes it takes (with
/// the `\n`), the sample and the temperature; `None` for anything else,
/// a line not ended within `avail` included, which the general path
/// ([`CsvReader::parse_row`]) reads instead: for the rows this takes it
/// gives the same sample (measured: splitting, trimming and the ASCII
/// check were separate passes over each line, and finding its end
/// another).
#[inline]
fn plain_row(
    slots: &[Option<u8>],
    columns: &Columns,
    avail: &[u8],
) -> Option<(usize, Sample, Option<f64>)> {
    let mut values = [0.0f64; 8];
    let mut temp = None;
    let mut col = 0usize;
    let mut i = 0usize;
    loop {
        match slots.get(col).copied().flatten() {
            None => loop {
                let b = *avail.get(i)?;
                if b == b',' || b == b'\n' {
                    break;
                }
                if !b.is_ascii() || b == b'\r' {
                    return None;
                }
                i += 1;
            },
            Some(slot) => {
                let (v, n) = plain_decimal_prefix(avail.get(i..)?)?;
                i += n;
                let b = *avail.get(i)?;
                if b != b',' && b != b'\n' {
                    return None;
                }
                if slot == 7 {
                    temp = Some(v);
                } else {
                    *values.get_mut(usize::from(slot))? = v;
                }
            }
        }
        col += 1;
        if *avail.get(i)? == b'\n' {
            break;
        }
        i += 1;
    }
    if col != columns.count {
        return None;
    }
    let [t, ax, ay, az, wx, wy, wz, _] = values;
    Some((
        i + 1,
        Sample {
            t,
            acc: [ax, ay, az],
            gyr: columns.gyr.map(|_| [wx, wy, wz]),
        },
        temp,
    ))
}

/// `s.parse::<f64>()`, the same value to the bit, with a fast path for the
/// plain decimals recordings hold (`-12.345678`): those with at most 19
/// digits whose digits as an integer `m` are at most 2^53 and that have at
/// most 22 decimals are `m / 10^decimals`, one correctly rounded division
/// of two exact doubles (Clinger's fast path, which `str::parse` takes for
/// them too), hence the correctly rounded value `str::parse` returns.
/// Everything else (exponents, `nan`, `inf`, long or malformed text) goes
/// to `str::parse`.
pub fn parse_f64(s: &str) -> Result<f64, std::num::ParseFloatError> {
    match plain_decimal(s.as_bytes()) {
        Some(v) => Ok(v),
        None => s.parse(),
    }
}

/// Powers of ten exact as doubles.
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// `[+-]digits[.digits]` within the fast path's limits ([`parse_f64`]).
#[inline]
fn plain_decimal(b: &[u8]) -> Option<f64> {
    let (v, n) = plain_decimal_prefix(b)?;
    (n == b.len()).then_some(v)
}

/// The plain decimal `[-+]?digits[.digits]` at the start of `b`, within
/// [`plain_decimal`]'s limits: its value and the bytes it takes (what
/// follows is the caller's to check). Shared by [`plain_decimal`] (a whole
/// field) and [`plain_row`] (a field read in place, up to its delimiter).
#[inline]
fn plain_decimal_prefix(b: &[u8]) -> Option<(f64, usize)> {
    let (neg, start) = match b.first() {
        Some(b'-') => (true, 1),
        Some(b'+') => (false, 1),
        _ => (false, 0),
    };
    let mut m: u64 = 0;
    let mut i = start;
    // Wrapping: more than 19 digits are refused below, before `m` is used.
    while let Some(&c) = b.get(i).filter(|c| c.is_ascii_digit()) {
        m = m.wrapping_mul(10).wrapping_add(u64::from(c - b'0'));
        i += 1;
    }
    let int_digits = i - start;
    if int_digits == 0 {
        return None;
    }
    let mut decimals = 0;
    if b.get(i) == Some(&b'.') {
        i += 1;
        let first = i;
        while let Some(&c) = b.get(i).filter(|c| c.is_ascii_digit()) {
            m = m.wrapping_mul(10).wrapping_add(u64::from(c - b'0'));
            i += 1;
        }
        decimals = i - first;
        if decimals == 0 {
            return None;
        }
    }
    if int_digits + decimals > 19 || m > 1 << 53 || decimals >= POW10.len() {
        return None;
    }
    let v = m as f64 / POW10[decimals];
    Some((if neg { -v } else { v }, i))
}

/// [`parse_f64`] of an ASCII field; `None` where that is an error.
#[inline]
fn parse_ascii_f64(b: &[u8]) -> Option<f64> {
    match plain_decimal(b) {
        Some(v) => Some(v),
        None => std::str::from_utf8(b).ok()?.parse().ok(),
    }
}

/// An ASCII byte that `char::is_whitespace` (hence `str::trim`) strips:
/// tab, line feed, vertical tab, form feed, carriage return, space.
#[inline]
fn is_space(b: u8) -> bool {
    matches!(b, b'\t' | b'\n' | 0x0b | 0x0c | b'\r' | b' ')
}

/// An ASCII field without the [`is_space`] bytes at its ends: `str::trim`
/// of it.
#[inline]
fn trim_space(mut b: &[u8]) -> &[u8] {
    while let [first, rest @ ..] = b {
        if !is_space(*first) {
            break;
        }
        b = rest;
    }
    while let [rest @ .., last] = b {
        if !is_space(*last) {
            break;
        }
        b = rest;
    }
    b
}

/// The line without its `\n` or `\r\n`.
fn trim_line_end(buf: &[u8]) -> &[u8] {
    let buf = buf.strip_suffix(b"\n").unwrap_or(buf);
    buf.strip_suffix(b"\r").unwrap_or(buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ASCII row path gives the text path's sample to the bit wherever
    /// it gives one, and leaves every other row (blank, bad, short, long,
    /// non-ASCII) to it.
    #[test]
    fn ascii_rows_parse_as_text_rows() {
        let bits = |r: &Option<(Sample, Option<f64>)>| {
            r.as_ref().map(|(s, temp)| {
                let mut v = vec![s.t.to_bits()];
                v.extend(s.acc.iter().map(|x| x.to_bits()));
                v.extend(s.gyr.iter().flatten().map(|x| x.to_bits()));
                (v, s.gyr.is_some(), temp.map(f64::to_bits))
            })
        };
        let fields = [
            "0",
            "-0",
            "+1",
            "1.5",
            "-12.345678",
            " 2.25 ",
            "\t3\x0b",
            "\x0c4\r",
            "",
            " ",
            "nan",
            "NaN",
            "inf",
            "-inf",
            "1e3",
            "1E-3",
            ".5",
            "5.",
            "00012.5000",
            "12345678901234567890",
            "9007199254740993",
            "0.1234567890123456789012345",
            "abc",
            "1,5",
            "1..2",
            "--1",
            "é",
            "1\u{a0}",
        ];
        for header in [
            "t,ax,ay,az",
            "t,ax,ay,az,wx,wy,wz",
            "az,extra,t,ay,ax,temp_c",
            "t,ax,ay,az,wx,wy,wz,temp_c",
        ] {
            let head = format!("{header}\n");
            let r = CsvReader::new(head.as_bytes()).unwrap();
            let n = r.report.columns.count;
            let mut lines = vec![String::new(), "   ".into(), ",,,".into()];
            for (k, f) in fields.iter().enumerate() {
                for cols in [n - 1, n, n + 1] {
                    let row: Vec<String> = (0..cols)
                        .map(|c| match (c + k) % 3 {
                            0 => (*f).to_string(),
                            1 => format!("{}.{}", c + 1, k),
                            _ => format!("-{k}.0{c}"),
                        })
                        .collect();
                    lines.push(row.join(","));
                    let plain: Vec<String> = (0..cols).map(|c| format!("{c}.5")).collect();
                    let mut one = plain.clone();
                    one[k % cols] = (*f).to_string();
                    lines.push(one.join(","));
                }
            }
            let mut fast = 0;
            let mut plain = 0;
            for line in &lines {
                let (slots, cols) = (&r.slot_of_column, &r.report.columns);
                let text = CsvReader::<&[u8]>::parse_text_row(slots, cols, line.as_bytes())
                    .ok()
                    .flatten();
                let ended = format!("{line}\n");
                if let Some((n, sample, temp)) = plain_row(slots, cols, ended.as_bytes()) {
                    plain += 1;
                    assert_eq!(n, ended.len(), "{header}: {line:?}");
                    assert_eq!(
                        bits(&Some((sample, temp))),
                        bits(&text),
                        "{header}: {line:?}"
                    );
                }
                // Not ended within the buffer: left to the general path.
                assert!(plain_row(slots, cols, line.as_bytes()).is_none());
                match CsvReader::<&[u8]>::parse_ascii_row(slots, cols, line.as_bytes()) {
                    Some(row) => {
                        fast += 1;
                        assert_eq!(bits(&Some(row)), bits(&text), "{header}: {line:?}");
                    }
                    // Only a non-ASCII row with a sample may take the text
                    // path (`str::trim` strips Unicode spaces too).
                    None => assert!(
                        text.is_none() || !line.is_ascii(),
                        "{header}: {line:?} has a sample but took the text path"
                    ),
                }
            }
            assert!(plain >= 10, "{header}: {plain} plain rows");
            assert!(
                fast >= 20,
                "{header}: {fast} of {} rows took the ASCII path",
                lines.len()
            );
        }
    }

    /// Lines parsed in the reader's buffer and lines that cross its end
    /// (gathered first) give the same samples, temperatures, offsets, line
    /// numbers and report, whatever the buffer's size.
    #[test]
    fn rows_across_the_buffer_end_read_as_rows_within_it() {
        let mut text = String::from("t,ax,ay,az,temp_c\n");
        for k in 0..40 {
            match k % 8 {
                0 => text.push_str(&format!("{}.01,9.81,-0.{k},0.5,21.5\n", k)),
                1 => text.push_str(&format!("{}.02,1,2,3,\r\n", k)),
                2 => text.push('\n'),
                3 => text.push_str("1,2,x,4,5\n"),
                4 => text.push_str(&format!(
                    "{k}.000000000000000000001,  9.80665000000000000000001 ,1e-3,-0.0,nan\n"
                )),
                5 => text.push_str("2,\u{e9},3,4,5\n"),
                6 => text.push_str("1,2,3\n"),
                _ => text.push_str(&format!("{k},0.25,0.5,0.75,-3\n")),
            }
        }
        text.push_str("99,1,2,3,4");
        let read_all = |r: &mut dyn Iterator<Item = Result<Sample, CsvReadError>>| {
            r.map(|s| format!("{:?}", s.map_err(|e| e.to_string())))
                .collect::<Vec<_>>()
        };
        // Every sample (or error) with what the reader says beside it.
        fn observe<R: std::io::BufRead>(
            r: &mut CsvReader<R>,
        ) -> Vec<(String, Option<u64>, u64, u64)> {
            let mut v = Vec::new();
            while let Some(s) = r.next() {
                v.push((
                    format!("{:?}", s.map_err(|e| e.to_string())),
                    r.temperature().map(f64::to_bits),
                    r.offset(),
                    r.line(),
                ));
            }
            v
        }
        let mut whole = CsvReader::new(text.as_bytes()).unwrap();
        let want = observe(&mut whole);
        assert_eq!(whole.offset(), text.len() as u64);
        let report = whole.into_report();
        assert!(report.rows_read > 20 && report.rows_skipped > 5 && report.blank_lines > 3);
        for cap in [1, 2, 3, 7, 16, 31, 64, 4096] {
            let mut r =
                CsvReader::new(std::io::BufReader::with_capacity(cap, text.as_bytes())).unwrap();
            assert_eq!(observe(&mut r), want, "buffer of {cap} bytes");
            assert_eq!(r.into_report(), report, "buffer of {cap} bytes");
        }
        let mut again = CsvReader::new(text.as_bytes()).unwrap();
        assert_eq!(read_all(&mut again).len(), want.len());
    }

    /// The fast path gives `str::parse`'s value to the bit (or its error)
    /// on the recordings' decimals of every magnitude and length, the
    /// limits of the fast path (19 digits, 2^53, 22 decimals), signs,
    /// negative zero, leading zeros and text it leaves to `str::parse`.
    #[test]
    fn parse_f64_equals_std_parse() {
        let check = |s: &str| {
            let want = s.parse::<f64>();
            let got = parse_f64(s);
            match (want, got) {
                (Ok(w), Ok(g)) => assert_eq!(w.to_bits(), g.to_bits(), "{s:?}: {g:e} vs {w:e}"),
                (Err(_), Err(_)) => {}
                (w, g) => panic!("{s:?}: {g:?} vs {w:?}"),
            }
        };
        for s in [
            "0",
            "-0",
            "+0",
            "0.0",
            "-0.0",
            "-0.000000",
            "00",
            "007.50",
            "1",
            "-1",
            "+1.5",
            "0.1",
            "0.2",
            "0.3",
            "2.5",
            "-2.5",
            "9007199254740992",
            "9007199254740993",
            "9007199254740991",
            "-9007199254740993",
            "900719925474099.2",
            "900719925474099.3",
            "0.9007199254740993",
            "1234567890123456789",
            "12345678901234567890",
            "0.0000000000000000000001",
            "0.00000000000000000000001",
            "1.0000000000000000000001",
            "4.9406564584124654e-324",
            "1e5",
            "1E5",
            "-1e-5",
            "inf",
            "-inf",
            "NaN",
            "nan",
            "infinity",
            "",
            "-",
            "+",
            ".",
            ".5",
            "5.",
            "-.5",
            "1.2.3",
            "1,2",
            " 1",
            "1 ",
            "0x10",
            "1_000",
            "--1",
            "+-1",
            "١",
            "1.5\u{0}",
            "179.99995",
            "-98.7654",
            "12.345678",
            "9.80665",
            "0.000001",
            "-0.000001",
            "99999999999999999999",
            "0.30000000000000004",
            "123456.789012",
        ] {
            check(s);
        }
        let mut rng = incline_sim::rng::Rng::new(0x5eed_f10a7);
        for _ in 0..300_000 {
            let r = rng.next_u64();
            let unit = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
            let mag = 10f64.powi((r % 30) as i32 - 12);
            let v = unit * mag;
            // As recordings write them: fixed decimals, and the shortest.
            let d = ((r >> 8) % 24) as usize;
            check(&format!("{v:.d$}"));
            check(&format!("{v}"));
            // Random digit strings around the fast path's limits.
            let int_len = ((r >> 16) % 21) as usize;
            let dec_len = ((r >> 24) % 25) as usize;
            let mut t = String::new();
            if r >> 40 & 1 == 1 {
                t.push('-');
            }
            let mut digits = rng.next_u64();
            for k in 0..int_len + dec_len {
                if k == int_len {
                    t.push(if dec_len > 0 && int_len > 0 { '.' } else { '0' });
                }
                if digits < 10 {
                    digits = rng.next_u64();
                }
                t.push(char::from(b'0' + (digits % 10) as u8));
                digits /= 10;
            }
            check(&t);
            // Integers at and around 2^53.
            let m = (1u64 << 53).wrapping_add(r % 64).wrapping_sub(32);
            let dec = ((r >> 32) % 23) as usize;
            let text = m.to_string();
            if dec < text.len() {
                let (a, b) = text.split_at(text.len() - dec);
                check(&format!("{a}.{b}"));
                check(&format!("-{a}.{b}"));
            }
        }
    }

    #[test]
    fn header_in_any_order_with_extras() {
        let c = parse_header("Extra, AZ ,\"t\",ax,ay,wz,foo,wx,wy").expect("header");
        assert_eq!(c.t, 2);
        assert_eq!(c.acc, [3, 4, 1]);
        assert_eq!(c.gyr, Some([7, 8, 5]));
        assert_eq!(c.count, 9);
    }

    #[test]
    fn header_errors() {
        assert!(matches!(
            parse_header("t,ax,ay"),
            Err(CsvHeaderError::MissingColumn("az", _))
        ));
        assert!(matches!(
            parse_header("t,ax,ay,az,ax"),
            Err(CsvHeaderError::DuplicateColumn("ax"))
        ));
        assert!(matches!(
            parse_header("t,ax,ay,az,wx,wz"),
            Err(CsvHeaderError::PartialGyro("wy"))
        ));
        // A file without a header: its first row is not a header.
        assert!(matches!(
            parse_header("0.0,1,2,3"),
            Err(CsvHeaderError::MissingColumn("t", _))
        ));
    }
}
