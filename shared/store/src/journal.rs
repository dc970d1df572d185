//! The zstd CSV journal (`.csv.zst`): the estimate CSV bytes as a sequence
//! of independent zstd frames, one per flush.
//!
//! Why frames: a zstd stream that is never closed cannot be read by anyone
//! after a crash, and one that is closed only at the end of the day loses the
//! day. A frame closed at every flush (and written with one `write_all`)
//! costs a few bytes of header and some ratio, and a crash then leaves at
//! most one torn frame at the end: every earlier frame decodes with any zstd
//! decoder (the format concatenates frames), and a restarted writer cuts the
//! torn one ([`ZstdJournal::open_append`]) and continues the same file.
//! Frames carry their content size and a checksum of their content.
//!
//! Reading: [`JournalReader`] decodes frame by frame over any `Read` in
//! memory bounded by the largest frame, and reports where the intact part
//! ends. Appending finds the last frame by walking the frame and block
//! headers (a few bytes read per 128 KiB block), not by decoding the day.

use crate::output::AppendFile;
use crate::{EstimateSink, FinishReport, FlushStats, Format, Resume, SinkOptions, StoreError};
use incline_devices::estimate_csv;
use incline_filter::Estimate;
use std::fs::{File, OpenOptions};
use std::io::Read;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use zstd::stream::raw::{InBuffer, Operation, OutBuffer};

/// Undecodable bytes at the end up to this many are a torn tail (a crash
/// mid-write, or blocks the file system left zeroed); more is corruption
/// that is reported, never cut.
pub const TORN_LIMIT: u64 = 16 << 20;

/// Default bound on one frame's decompressed size in [`JournalReader`].
pub const MAX_FRAME_BYTES: usize = 64 << 20;

const ZSTD_MAGIC: u32 = 0xFD2F_B528;
const BLOCK_MAX: u64 = 128 << 10;

/// A zstd CSV journal being written.
pub struct ZstdJournal {
    out: AppendFile,
    buf: Vec<u8>,
    buf_rows: u64,
    rows: u64,
    frame: Vec<u8>,
    cctx: zstd::bulk::Compressor<'static>,
    frames: u64,
    opts: SinkOptions,
}

impl std::fmt::Debug for ZstdJournal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZstdJournal")
            .field("path", &self.out.path)
            .field("rows", &self.rows)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

impl ZstdJournal {
    /// Creates (truncates) `path`; the header goes into the first frame.
    pub fn create(path: &Path, opts: SinkOptions) -> Result<Self, StoreError> {
        let file = File::create(path).map_err(|e| StoreError::io(path, "creating", e))?;
        Self::from_file(file, path, true, opts)
    }

    /// Continues `path` (created when missing): a torn or undecodable last
    /// frame is cut; the last complete CSV line is returned so the caller can
    /// drop a repeated row. A new or empty file gets the header.
    pub fn open_append(path: &Path, opts: SinkOptions) -> Result<(Self, Resume), StoreError> {
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(path)
            .map_err(|e| StoreError::io(path, "opening", e))?;
        let (resume, partial) = recover(&mut file, path)?;
        let new_file = resume.kept_bytes == 0 && partial.is_none();
        let mut j = Self::from_file(file, path, new_file, opts)?;
        if let Some(lines) = partial {
            // A last frame that ended mid-line (not written by this crate):
            // its complete lines were kept and go back as a frame of their own.
            j.buf.extend_from_slice(&lines);
            j.close_frame()?;
        }
        Ok((j, resume))
    }

    /// Writes into a file the caller opened (e.g. in append mode) after its
    /// current end, which must be a frame boundary; `write_header` for a
    /// new file. `path` is for messages.
    pub fn from_file(
        file: File,
        path: &Path,
        write_header: bool,
        opts: SinkOptions,
    ) -> Result<Self, StoreError> {
        let zerr = |e| StoreError::io(path, "setting up zstd", e);
        let mut cctx = zstd::bulk::Compressor::new(opts.zstd_level).map_err(zerr)?;
        cctx.set_parameter(zstd::zstd_safe::CParameter::ChecksumFlag(true))
            .map_err(zerr)?;
        cctx.set_parameter(zstd::zstd_safe::CParameter::ContentSizeFlag(true))
            .map_err(zerr)?;
        let mut buf = Vec::with_capacity(opts.frame_bytes + 4096);
        if write_header {
            buf.extend_from_slice(estimate_csv::HEADER.as_bytes());
            buf.push(b'\n');
        }
        Ok(Self {
            out: AppendFile::new(file, path)?,
            buf,
            buf_rows: 0,
            rows: 0,
            frame: Vec::new(),
            cctx,
            frames: 0,
            opts,
        })
    }

    /// Frames written by this sink.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Compresses the buffer into one frame and appends it.
    fn close_frame(&mut self) -> Result<FlushStats, StoreError> {
        if self.buf.is_empty() {
            return Ok(FlushStats::default());
        }
        let rows = std::mem::take(&mut self.buf_rows);
        self.frame.clear();
        self.frame
            .reserve(zstd::zstd_safe::compress_bound(self.buf.len()));
        let compressed = self.cctx.compress_to_buffer(&self.buf, &mut self.frame);
        self.buf.clear();
        if let Err(source) = compressed {
            return Err(StoreError::Write {
                path: self.out.path.clone(),
                rows_lost: rows,
                source,
            });
        }
        self.out.append(&self.frame, rows)?;
        self.frames += 1;
        Ok(FlushStats {
            rows,
            bytes: self.frame.len() as u64,
            pending_rows: 0,
        })
    }
}

/// A sink dropped without `finish()` still writes what it buffered (best
/// effort: an error here cannot be reported; call `flush` or `finish` to
/// know).
impl Drop for ZstdJournal {
    fn drop(&mut self) {
        let _ = self.close_frame();
    }
}

impl EstimateSink for ZstdJournal {
    fn format(&self) -> Format {
        Format::CsvZstd
    }

    fn push(&mut self, e: &Estimate) -> Result<(), StoreError> {
        estimate_csv::push_row(&mut self.buf, e);
        self.buf_rows += 1;
        self.rows += 1;
        if self.buf.len() >= self.opts.frame_bytes {
            self.close_frame()?;
        }
        Ok(())
    }

    fn push_csv_rows(&mut self, rows: &[u8]) -> Result<(), StoreError> {
        let n = crate::csv::check_rows(rows, &self.out.path)?;
        self.buf.extend_from_slice(rows);
        self.buf_rows += n;
        self.rows += n;
        if self.buf.len() >= self.opts.frame_bytes {
            self.close_frame()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<FlushStats, StoreError> {
        self.close_frame()
    }

    fn sync(&mut self) -> Result<FlushStats, StoreError> {
        let s = self.close_frame()?;
        self.out.sync()?;
        Ok(s)
    }

    fn rows(&self) -> u64 {
        self.rows
    }

    fn bytes_written(&self) -> u64 {
        self.out.written
    }

    fn finish(mut self: Box<Self>) -> Result<FinishReport, StoreError> {
        self.sync()?;
        Ok(FinishReport {
            rows: self.rows,
            bytes: self.out.written,
        })
    }
}

/// One decoded frame.
#[derive(Debug)]
pub struct Frame<'a> {
    /// Offset of the frame in the compressed file.
    pub offset: u64,
    /// Compressed length of the frame.
    pub compressed_len: u64,
    /// The decompressed bytes.
    pub data: &'a [u8],
}

/// Where the intact part of a journal ends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TornTail {
    /// Offset of the first byte not in a complete frame: cut the file here
    /// to continue it.
    pub offset: u64,
    /// Bytes from `offset` to the end.
    pub bytes: u64,
    /// Why they do not decode ("truncated frame", or the decoder's error).
    pub reason: String,
}

/// Reads a zstd journal frame by frame, in memory bounded by the largest
/// frame (and [`JournalReader::with_max_frame`]).
pub struct JournalReader<R: Read> {
    src: R,
    path: PathBuf,
    dec: zstd::stream::raw::Decoder<'static>,
    inbuf: Box<[u8]>,
    in_pos: usize,
    in_len: usize,
    eof: bool,
    /// Bytes of `src` handed to the decoder.
    consumed: u64,
    chunk: Box<[u8]>,
    frame: Vec<u8>,
    max_frame: usize,
    frames: u64,
    torn: Option<TornTail>,
    done: bool,
}

impl<R: Read> JournalReader<R> {
    /// Reads `src`; `path` names it in errors.
    pub fn new(src: R, path: &Path) -> Result<Self, StoreError> {
        let dec = zstd::stream::raw::Decoder::new()
            .map_err(|e| StoreError::io(path, "setting up zstd", e))?;
        Ok(Self {
            src,
            path: path.to_path_buf(),
            dec,
            inbuf: vec![0; 128 << 10].into_boxed_slice(),
            in_pos: 0,
            in_len: 0,
            eof: false,
            consumed: 0,
            chunk: vec![0; 128 << 10].into_boxed_slice(),
            frame: Vec::new(),
            max_frame: MAX_FRAME_BYTES,
            frames: 0,
            torn: None,
            done: false,
        })
    }

    /// Bounds one frame's decompressed size (default [`MAX_FRAME_BYTES`]).
    pub fn with_max_frame(mut self, bytes: usize) -> Self {
        self.max_frame = bytes;
        self
    }

    /// Complete frames read so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The torn tail, once `next_frame` has returned `None`; `None` for a
    /// journal that ends with a complete frame.
    pub fn torn_tail(&self) -> Option<&TornTail> {
        self.torn.as_ref()
    }

    fn read_err(&self, e: std::io::Error) -> StoreError {
        StoreError::io(&self.path, "reading", e)
    }

    /// The next complete frame (skippable frames are passed over), or
    /// `None` at the end or at a torn tail (see [`Self::torn_tail`]).
    /// Undecodable bytes beyond [`TORN_LIMIT`] are an error.
    pub fn next_frame(&mut self) -> Result<Option<Frame<'_>>, StoreError> {
        if self.done {
            return Ok(None);
        }
        self.frame.clear();
        let mut start = self.consumed;
        loop {
            if self.in_pos == self.in_len && !self.eof {
                self.in_pos = 0;
                self.in_len = loop {
                    match self.src.read(&mut self.inbuf) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => return Err(self.read_err(e)),
                    }
                };
                self.eof = self.in_len == 0;
            }
            if self.in_pos == self.in_len && self.eof {
                self.done = true;
                if self.consumed > start || !self.frame.is_empty() {
                    self.torn = Some(TornTail {
                        offset: start,
                        bytes: self.consumed - start,
                        reason: "truncated frame".into(),
                    });
                }
                return Ok(None);
            }
            let mut input = InBuffer::around(&self.inbuf[self.in_pos..self.in_len]);
            let mut output = OutBuffer::around(&mut self.chunk[..]);
            let res = self.dec.run(&mut input, &mut output);
            let (used, produced) = (input.pos(), output.pos());
            self.in_pos += used;
            self.consumed += used as u64;
            match res {
                Ok(hint) => {
                    if self.frame.len() + produced > self.max_frame {
                        return Err(StoreError::FrameTooLarge {
                            path: self.path.clone(),
                            offset: start,
                            limit: self.max_frame,
                        });
                    }
                    self.frame.extend_from_slice(&self.chunk[..produced]);
                    if hint == 0 {
                        if self.frame.is_empty() {
                            // A skippable (or empty) frame.
                            start = self.consumed;
                            continue;
                        }
                        self.frames += 1;
                        return Ok(Some(Frame {
                            offset: start,
                            compressed_len: self.consumed - start,
                            data: &self.frame,
                        }));
                    }
                }
                Err(e) => {
                    self.done = true;
                    // Count the rest without keeping it.
                    let mut rest = (self.in_len - self.in_pos) as u64;
                    loop {
                        match self.src.read(&mut self.inbuf) {
                            Ok(0) => break,
                            Ok(n) => rest += n as u64,
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                            Err(e) => return Err(self.read_err(e)),
                        }
                    }
                    let bytes = self.consumed - start + rest;
                    if bytes > TORN_LIMIT {
                        return Err(StoreError::Corrupt {
                            path: self.path.clone(),
                            offset: start,
                            bytes,
                            reason: e.to_string(),
                        });
                    }
                    self.torn = Some(TornTail {
                        offset: start,
                        bytes,
                        reason: e.to_string(),
                    });
                    return Ok(None);
                }
            }
        }
    }
}

/// What the frame walk found.
struct Walk {
    /// Complete frames: (start, end).
    frames: Vec<(u64, u64)>,
    /// The first byte not in a complete frame, and why (None: the file ends
    /// with a complete frame).
    stop: Option<(u64, &'static str, bool)>,
}

/// Walks frame and block headers from the start (reads a few bytes per
/// block). `bool` in `stop`: true when the bytes are malformed rather than
/// cut short.
fn walk(file: &File, len: u64, path: &Path) -> Result<Walk, StoreError> {
    let mut frames = Vec::new();
    let mut pos = 0u64;
    let read = |at: u64, buf: &mut [u8]| -> Result<bool, StoreError> {
        if at + buf.len() as u64 > len {
            return Ok(false);
        }
        file.read_exact_at(buf, at)
            .map_err(|e| StoreError::io(path, "reading frame headers", e))?;
        Ok(true)
    };
    while pos < len {
        let start = pos;
        let mut magic = [0u8; 4];
        if !read(pos, &mut magic)? {
            return Ok(Walk {
                frames,
                stop: Some((start, "truncated frame header", false)),
            });
        }
        let magic = u32::from_le_bytes(magic);
        pos += 4;
        if magic & 0xFFFF_FFF0 == 0x184D_2A50 {
            let mut size = [0u8; 4];
            if !read(pos, &mut size)? {
                return Ok(Walk {
                    frames,
                    stop: Some((start, "truncated skippable frame", false)),
                });
            }
            pos += 4 + u64::from(u32::from_le_bytes(size));
            if pos > len {
                return Ok(Walk {
                    frames,
                    stop: Some((start, "truncated skippable frame", false)),
                });
            }
            frames.push((start, pos));
            continue;
        }
        if magic != ZSTD_MAGIC {
            return Ok(Walk {
                frames,
                stop: Some((start, "not a zstd frame", true)),
            });
        }
        let mut fhd = [0u8; 1];
        if !read(pos, &mut fhd)? {
            return Ok(Walk {
                frames,
                stop: Some((start, "truncated frame header", false)),
            });
        }
        let fhd = fhd[0];
        if fhd & 0x08 != 0 {
            return Ok(Walk {
                frames,
                stop: Some((start, "reserved bit set in the frame header", true)),
            });
        }
        let single = (fhd >> 5) & 1 == 1;
        let fcs = match fhd >> 6 {
            0 => u64::from(single),
            1 => 2,
            2 => 4,
            _ => 8,
        };
        let did = [0u64, 1, 2, 4][usize::from(fhd & 3)];
        let checksum = (fhd >> 2) & 1 == 1;
        pos += 1 + u64::from(!single) + did + fcs;
        let mut ok = false;
        loop {
            let mut bh = [0u8; 3];
            if !read(pos, &mut bh)? {
                break;
            }
            let h = u32::from(bh[0]) | u32::from(bh[1]) << 8 | u32::from(bh[2]) << 16;
            let last = h & 1 == 1;
            let size = u64::from(h >> 3);
            let body = match (h >> 1) & 3 {
                0 | 2 => size,
                1 => 1,
                _ => {
                    return Ok(Walk {
                        frames,
                        stop: Some((start, "reserved block type", true)),
                    })
                }
            };
            if size > BLOCK_MAX {
                return Ok(Walk {
                    frames,
                    stop: Some((start, "block larger than 128 KiB", true)),
                });
            }
            pos += 3 + body;
            if last {
                pos += if checksum { 4 } else { 0 };
                ok = pos <= len;
                break;
            }
        }
        if !ok {
            return Ok(Walk {
                frames,
                stop: Some((start, "truncated frame", false)),
            });
        }
        frames.push((start, pos));
    }
    Ok(Walk { frames, stop: None })
}

/// Finds the intact part of a journal, cuts the rest, and returns the last
/// complete line; also the complete lines of a last frame that ended
/// mid-line (cut with it, to be written again).
fn recover(file: &mut File, path: &Path) -> Result<(Resume, Option<Vec<u8>>), StoreError> {
    let len = file
        .metadata()
        .map_err(|e| StoreError::io(path, "reading the length", e))?
        .len();
    let w = walk(file, len, path)?;
    let mut keep = w.stop.map_or(len, |(at, _, _)| at);
    if let Some((at, reason, malformed)) = w.stop {
        if malformed && len - at > TORN_LIMIT {
            return Err(StoreError::Corrupt {
                path: path.to_path_buf(),
                offset: at,
                bytes: len - at,
                reason: reason.into(),
            });
        }
    }
    // Decode complete frames from the last one back until one has data.
    let mut last_line = None;
    let mut partial = None;
    for &(start, end) in w.frames.iter().rev() {
        let mut bytes = vec![0u8; (end - start) as usize];
        file.read_exact_at(&mut bytes, start)
            .map_err(|e| StoreError::io(path, "reading the last frame", e))?;
        let data = match zstd::stream::decode_all(&bytes[..]) {
            Ok(d) => d,
            Err(_) => {
                // Complete in structure but not decodable: torn too.
                if len - start > TORN_LIMIT {
                    return Err(StoreError::Corrupt {
                        path: path.to_path_buf(),
                        offset: start,
                        bytes: len - start,
                        reason: "the last complete frame does not decode".into(),
                    });
                }
                keep = start;
                continue;
            }
        };
        if data.is_empty() {
            continue;
        }
        match data.iter().rposition(|&b| b == b'\n') {
            Some(i) if i + 1 == data.len() => {
                let from = data[..i]
                    .iter()
                    .rposition(|&b| b == b'\n')
                    .map_or(0, |j| j + 1);
                last_line = Some(data[from..].to_vec());
            }
            Some(i) => {
                // Ends mid-line: keep its complete lines, rewritten below.
                let from = data[..i]
                    .iter()
                    .rposition(|&b| b == b'\n')
                    .map_or(0, |j| j + 1);
                last_line = Some(data[from..=i].to_vec());
                partial = Some(data[..=i].to_vec());
                keep = start;
            }
            None => keep = start,
        }
        break;
    }
    if keep < len {
        file.set_len(keep)
            .map_err(|e| StoreError::io(path, "cutting the torn tail", e))?;
    }
    if keep == 0 && partial.is_none() {
        last_line = None;
    }
    Ok((
        Resume {
            last_line,
            torn_bytes: len - keep,
            kept_bytes: keep,
        },
        partial,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{estimates, TempDir};

    fn csv_of(es: &[Estimate], header: bool) -> Vec<u8> {
        let mut v = Vec::new();
        if header {
            v.extend_from_slice(estimate_csv::HEADER.as_bytes());
            v.push(b'\n');
        }
        for e in es {
            estimate_csv::push_row(&mut v, e);
        }
        v
    }

    fn read_all(path: &Path) -> (Vec<u8>, Vec<(u64, u64)>, Option<TornTail>) {
        let f = File::open(path).unwrap();
        let mut r = JournalReader::new(std::io::BufReader::new(f), path).unwrap();
        let mut out = Vec::new();
        let mut frames = Vec::new();
        while let Some(fr) = r.next_frame().unwrap() {
            out.extend_from_slice(fr.data);
            frames.push((fr.offset, fr.compressed_len));
        }
        (out, frames, r.torn_tail().cloned())
    }

    /// Writes `es` in frames of `per` rows.
    fn write_journal(path: &Path, es: &[Estimate], per: usize) -> Vec<u64> {
        let mut j = ZstdJournal::create(path, SinkOptions::default()).unwrap();
        let mut ends = Vec::new();
        for chunk in es.chunks(per) {
            j.push_batch(chunk).unwrap();
            j.flush().unwrap();
            ends.push(j.bytes_written());
        }
        assert_eq!(j.frames(), ends.len() as u64);
        Box::new(j).finish().unwrap();
        ends
    }

    #[test]
    fn frames_decode_to_the_csv_bytes() {
        let d = TempDir::new("zst");
        let p = d.path("a.csv.zst");
        let es = estimates(10_000, 4);
        let ends = write_journal(&p, &es, 700);
        let (data, frames, torn) = read_all(&p);
        assert_eq!(data, csv_of(&es, true));
        assert_eq!(torn, None);
        assert_eq!(frames.len(), ends.len());
        assert_eq!(frames.last().map(|f| f.0 + f.1), ends.last().copied());
        // Any zstd decoder reads the concatenated frames as one stream.
        let all = zstd::stream::decode_all(File::open(&p).unwrap()).unwrap();
        assert_eq!(all, csv_of(&es, true));
        // An empty flush writes no frame.
        let p2 = d.path("b.csv.zst");
        let mut j = ZstdJournal::create(&p2, SinkOptions::default()).unwrap();
        j.flush().unwrap();
        assert_eq!(j.flush().unwrap(), FlushStats::default());
        assert_eq!(j.frames(), 1); // the header
    }

    #[test]
    fn frame_bytes_closes_frames_without_flush() {
        let d = TempDir::new("zst-auto");
        let p = d.path("a.csv.zst");
        let es = estimates(5_000, 5);
        let opts = SinkOptions {
            frame_bytes: 50_000,
            ..Default::default()
        };
        let mut j = ZstdJournal::create(&p, opts).unwrap();
        j.push_batch(&es).unwrap();
        assert!(j.frames() >= 10, "{}", j.frames());
        Box::new(j).finish().unwrap();
        let (data, frames, _) = read_all(&p);
        assert_eq!(data, csv_of(&es, true));
        assert!(frames.len() >= 10);
    }

    /// A crash mid-frame: the torn last frame is skipped and every earlier
    /// row is intact, at every cut point inside the last frame.
    #[test]
    fn torn_last_frame_is_skipped_and_earlier_rows_intact() {
        let d = TempDir::new("zst-torn");
        let p = d.path("a.csv.zst");
        let es = estimates(3_000, 6);
        let ends = write_journal(&p, &es, 500);
        let full = std::fs::read(&p).unwrap();
        let last_start = ends[ends.len() - 2];
        let intact = csv_of(&es[..2_500], true);
        let step = ((full.len() as u64 - last_start) / 37).max(1);
        let mut cut = last_start + 1;
        while cut < full.len() as u64 {
            std::fs::write(&p, &full[..cut as usize]).unwrap();
            let (data, frames, torn) = read_all(&p);
            assert_eq!(data, intact, "cut at {cut}");
            assert_eq!(frames.len(), ends.len() - 1);
            let torn = torn.expect("a torn tail");
            assert_eq!((torn.offset, torn.bytes), (last_start, cut - last_start));
            cut += step;
        }
        // Garbage instead of a frame (zeroed blocks after a power loss).
        let mut zeroed = full[..last_start as usize].to_vec();
        zeroed.extend_from_slice(&[0u8; 4096]);
        std::fs::write(&p, &zeroed).unwrap();
        let (data, _, torn) = read_all(&p);
        assert_eq!(data, intact);
        assert_eq!(torn.unwrap().offset, last_start);
    }

    #[test]
    fn corruption_larger_than_a_torn_tail_is_an_error() {
        let d = TempDir::new("zst-corrupt");
        let p = d.path("a.csv.zst");
        let es = estimates(100, 7);
        write_journal(&p, &es, 50);
        let mut bytes = std::fs::read(&p).unwrap();
        bytes.extend(std::iter::repeat_n(0xAAu8, TORN_LIMIT as usize + 1));
        std::fs::write(&p, &bytes).unwrap();
        let f = File::open(&p).unwrap();
        let mut r = JournalReader::new(f, &p).unwrap();
        let mut err = None;
        loop {
            match r.next_frame() {
                Ok(Some(_)) => {}
                Ok(None) => break,
                Err(e) => {
                    err = Some(e);
                    break;
                }
            }
        }
        assert!(matches!(err, Some(StoreError::Corrupt { .. })), "{err:?}");
        let before = std::fs::metadata(&p).unwrap().len();
        assert!(matches!(
            ZstdJournal::open_append(&p, SinkOptions::default()),
            Err(StoreError::Corrupt { .. })
        ));
        assert_eq!(std::fs::metadata(&p).unwrap().len(), before, "nothing cut");
    }

    /// A crash mid-frame, then a restart that replays from a checkpoint a
    /// few rows back: the journal continues with no torn frame and no
    /// repeated row.
    #[test]
    fn append_after_a_crash_continues_without_torn_or_duplicate_rows() {
        let d = TempDir::new("zst-append");
        let p = d.path("seg.csv.zst");
        let es = estimates(4_000, 8);
        let ends = write_journal(&p, &es[..3_000], 400);
        let full = std::fs::read(&p).unwrap();
        let last_start = ends[ends.len() - 2];
        // Half of the last frame made it to disk.
        let cut = last_start + (full.len() as u64 - last_start) / 2;
        std::fs::write(&p, &full[..cut as usize]).unwrap();
        let (mut j, resume) = ZstdJournal::open_append(&p, SinkOptions::default()).unwrap();
        assert_eq!(resume.kept_bytes, last_start);
        assert_eq!(resume.torn_bytes, cut - last_start);
        // Rows 0..2800 survived (7 frames of 400).
        let mut want_last = Vec::new();
        estimate_csv::push_row(&mut want_last, &es[2_799]);
        assert_eq!(resume.last_line.as_deref(), Some(&want_last[..]));
        // The worker resumes at row 2799 (its checkpoint): one repeat.
        for e in &es[2_799..] {
            let mut row = Vec::new();
            estimate_csv::push_row(&mut row, e);
            if resume.is_repeat(&row) {
                continue;
            }
            j.push(e).unwrap();
        }
        Box::new(j).finish().unwrap();
        let (data, _, torn) = read_all(&p);
        assert_eq!(torn, None);
        assert_eq!(data, csv_of(&es, true));
        // A clean reopen cuts nothing and writes no second header.
        let (j, resume) = ZstdJournal::open_append(&p, SinkOptions::default()).unwrap();
        assert_eq!(resume.torn_bytes, 0);
        let mut want_last = Vec::new();
        estimate_csv::push_row(&mut want_last, &es[3_999]);
        assert_eq!(resume.last_line.as_deref(), Some(&want_last[..]));
        Box::new(j).finish().unwrap();
        assert_eq!(read_all(&p).0, csv_of(&es, true));
    }

    #[test]
    fn append_to_new_torn_header_and_foreign_frames() {
        let d = TempDir::new("zst-new");
        let es = estimates(10, 9);
        // A frame that was torn before anything else completed.
        let p = d.path("a.csv.zst");
        let whole = zstd::stream::encode_all(&csv_of(&es, true)[..], 3).unwrap();
        std::fs::write(&p, &whole[..whole.len() / 2]).unwrap();
        let (mut j, r) = ZstdJournal::open_append(&p, SinkOptions::default()).unwrap();
        assert_eq!((r.kept_bytes, r.last_line.clone()), (0, None));
        assert_eq!(r.torn_bytes, (whole.len() / 2) as u64);
        j.push_batch(&es[..4]).unwrap();
        Box::new(j).finish().unwrap();
        assert_eq!(read_all(&p).0, csv_of(&es[..4], true));
        // A foreign frame that ends mid-line: its complete lines are kept.
        let p = d.path("b.csv.zst");
        let mut text = csv_of(&es[..5], true);
        text.extend_from_slice(b"12.5,1");
        std::fs::write(&p, zstd::stream::encode_all(&text[..], 3).unwrap()).unwrap();
        let (mut j, r) = ZstdJournal::open_append(&p, SinkOptions::default()).unwrap();
        let mut last = Vec::new();
        estimate_csv::push_row(&mut last, &es[4]);
        assert_eq!(r.last_line, Some(last));
        j.push_batch(&es[5..]).unwrap();
        Box::new(j).finish().unwrap();
        assert_eq!(read_all(&p).0, csv_of(&es, true));
    }

    #[test]
    fn a_failed_write_is_undone_and_counted() {
        // /dev/full: every write fails with ENOSPC.
        let Ok(file) = OpenOptions::new().write(true).open("/dev/full") else {
            return;
        };
        let mut j =
            ZstdJournal::from_file(file, Path::new("/dev/full"), true, SinkOptions::default())
                .unwrap();
        j.push_batch(&estimates(10, 10)).unwrap();
        let err = j.flush().unwrap_err();
        assert_eq!(err.rows_lost(), 10, "{err}");
        assert!(matches!(
            err,
            StoreError::Write { .. } | StoreError::Broken { .. }
        ));
    }
}
