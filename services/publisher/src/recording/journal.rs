//! A segment's journal file: rows appended in units that either land whole
//! or are cut back, so the file only ever holds complete rows.
//!
//! Plain CSV appends the rows' bytes; zstd CSV appends them as one
//! independent frame (so every earlier frame still decodes after a crash).
//! On a failed write (disk full, I/O error) the file is cut back to its
//! length before the write, so a later successful write continues a
//! well-formed file.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use super::Compression;

/// An open journal.
pub struct Journal {
    path: PathBuf,
    file: File,
    len: u64,
    compression: Compression,
    level: i32,
}

impl std::fmt::Debug for Journal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Journal")
            .field("path", &self.path)
            .field("len", &self.len)
            .finish_non_exhaustive()
    }
}

/// Largest frame a reader looks for before it calls the rest damage.
const MAX_FRAME_BYTES: usize = 64 << 20;

/// How far back the last complete line of a plain journal is looked for.
const TAIL_BYTES: u64 = 1 << 20;

impl Journal {
    /// Opens `path` for appending (creating it and its folder). With
    /// `durable_len` (the cursor's), the file is cut to it; without, a
    /// plain CSV loses a torn last line and a zstd one a torn last frame.
    /// Returns the journal and the last complete CSV line in it, if any
    /// (with `\n`; the header when there is no row; not looked for in a
    /// zstd journal cut at `durable_len`, whose last row the cursor knows).
    pub fn open(
        path: &Path,
        compression: Compression,
        level: i32,
        durable_len: Option<u64>,
    ) -> std::io::Result<(Journal, Option<Vec<u8>>)> {
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)?;
        }
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)?;
        let size = file.metadata()?.len();
        let (keep, last) = match compression {
            Compression::None => plain_tail(&mut file, size, durable_len)?,
            Compression::Zstd => zstd_tail(&mut file, size, durable_len)?,
        };
        if keep != size {
            file.set_len(keep)?;
        }
        file.seek(SeekFrom::Start(keep))?;
        Ok((
            Journal {
                path: path.to_path_buf(),
                file,
                len: keep,
                compression,
                level: if level == 0 { 1 } else { level },
            },
            last,
        ))
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Its length, bytes (everything in it is complete).
    pub fn len(&self) -> u64 {
        self.len
    }

    /// True when nothing was written yet.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The bytes that [`Journal::append`] would write for `csv` (plain CSV:
    /// `csv` itself, not a copy).
    pub fn encode<'a>(&self, csv: &'a [u8]) -> std::io::Result<std::borrow::Cow<'a, [u8]>> {
        match self.compression {
            Compression::None => Ok(std::borrow::Cow::Borrowed(csv)),
            Compression::Zstd => zstd::bulk::compress(csv, self.level).map(std::borrow::Cow::Owned),
        }
    }

    /// Appends `encoded` (from [`Journal::encode`]) in one write; on failure
    /// the file is cut back to its length before, and the error returned.
    pub fn append(&mut self, encoded: &[u8]) -> std::io::Result<u64> {
        match self.file.write_all(encoded) {
            Ok(()) => {
                self.len += encoded.len() as u64;
                Ok(encoded.len() as u64)
            }
            Err(e) => {
                // Cutting back needs no free space; if even that fails the
                // next open (from the cursor) cuts the file.
                let _ = self.file.set_len(self.len);
                let _ = self.file.seek(SeekFrom::Start(self.len));
                Err(e)
            }
        }
    }

    /// Flushes the file to the disk (fsync).
    pub fn sync(&self) -> std::io::Result<()> {
        self.file.sync_all()
    }

    /// Another handle on the file (a duplicated descriptor) for an fsync
    /// on another thread: it flushes what was written through this one.
    pub fn sync_handle(&self) -> std::io::Result<File> {
        self.file.try_clone()
    }
}

/// Plain CSV: where to cut (the durable length, or after the last `\n`) and
/// the last complete line before it.
fn plain_tail(
    file: &mut File,
    size: u64,
    durable_len: Option<u64>,
) -> std::io::Result<(u64, Option<Vec<u8>>)> {
    let end = durable_len.map_or(size, |l| l.min(size));
    let start = end.saturating_sub(TAIL_BYTES);
    file.seek(SeekFrom::Start(start))?;
    let mut tail = vec![0u8; (end - start) as usize];
    file.read_exact(&mut tail)?;
    let keep_in_tail = match tail.iter().rposition(|&b| b == b'\n') {
        Some(i) => i + 1,
        None if start == 0 => 0,
        // A line longer than the tail: keep it (rows are short; this is
        // not a journal of ours).
        None => tail.len(),
    };
    let keep = start + keep_in_tail as u64;
    let body = &tail[..keep_in_tail];
    let last = if body.is_empty() {
        None
    } else {
        let b = &body[..body.len() - 1];
        let from = b.iter().rposition(|&c| c == b'\n').map_or(0, |i| i + 1);
        Some(body[from..].to_vec())
    };
    Ok((keep, last))
}

/// zstd CSV: where to cut (the durable length, or after the last frame
/// that decodes) and the last complete line of the frames before it.
fn zstd_tail(
    file: &mut File,
    size: u64,
    durable_len: Option<u64>,
) -> std::io::Result<(u64, Option<Vec<u8>>)> {
    // The cursor's lengths are frame boundaries by construction: a
    // restart cuts there without decoding the day's frames (the caller
    // takes the last row from the cursor, not from the file).
    if let Some(l) = durable_len {
        return Ok((l.min(size), None));
    }
    let end = size;
    file.seek(SeekFrom::Start(0))?;
    let mut frames = FrameWalker::new(file.take(end));
    let mut keep = 0u64;
    let mut last: Option<Vec<u8>> = None;
    while let Some(frame) = frames.next_frame()? {
        let Ok(data) = zstd::stream::decode_all(frame) else {
            break;
        };
        keep += frame.len() as u64;
        if let Some(i) = data.iter().rposition(|&b| b == b'\n') {
            let b = &data[..i];
            let from = b.iter().rposition(|&c| c == b'\n').map_or(0, |j| j + 1);
            last = Some(data[from..=i].to_vec());
        }
    }
    Ok((keep, last))
}

/// Walks the zstd frames of a stream one whole frame at a time, in memory
/// bounded by the largest frame; stops at a torn or unreadable frame.
pub struct FrameWalker<R: Read> {
    r: R,
    buf: Vec<u8>,
    start: usize,
    eof: bool,
    last_len: usize,
}

impl<R: Read> FrameWalker<R> {
    /// Walks `r` from its current position.
    pub fn new(r: R) -> Self {
        Self {
            r,
            buf: Vec::with_capacity(1 << 16),
            start: 0,
            eof: false,
            last_len: 0,
        }
    }

    /// The next whole frame, or `None` at the end or at a torn frame.
    pub fn next_frame(&mut self) -> std::io::Result<Option<&[u8]>> {
        self.start += self.last_len;
        self.last_len = 0;
        loop {
            let avail = &self.buf[self.start..];
            if !avail.is_empty() {
                if let Ok(n) = zstd::zstd_safe::find_frame_compressed_size(avail) {
                    if n <= avail.len() && n > 0 {
                        self.last_len = n;
                        return Ok(Some(&self.buf[self.start..self.start + n]));
                    }
                }
            }
            // A frame never grows beyond what one write produced (a few MB):
            // past that the bytes are no frame of ours.
            if self.eof || self.buf.len() - self.start > MAX_FRAME_BYTES {
                return Ok(None);
            }
            if self.start > 0 {
                self.buf.drain(..self.start);
                self.start = 0;
            }
            let old = self.buf.len();
            self.buf.resize(old + (1 << 16), 0);
            let k = self.r.read(&mut self.buf[old..])?;
            self.buf.truncate(old + k);
            if k == 0 {
                self.eof = true;
            }
        }
    }
}

/// The CSV text of a journal (plain, or zstd frames up to the first torn or
/// damaged one), whole: for tests and tools on closed files of bounded size.
pub fn read_all(path: &Path) -> std::io::Result<Vec<u8>> {
    let bytes = std::fs::read(path)?;
    let zstd_magic = [0x28, 0xb5, 0x2f, 0xfd];
    if !bytes.starts_with(&zstd_magic) {
        return Ok(bytes);
    }
    let mut out = Vec::new();
    let mut frames = FrameWalker::new(&bytes[..]);
    while let Some(f) = frames.next_frame()? {
        match zstd::stream::decode_all(f) {
            Ok(d) => out.extend_from_slice(&d),
            Err(_) => break,
        }
    }
    Ok(out)
}

/// A segment's rows over every journal of its recording, in time order
/// (the days of a rotated recording concatenated, each day's header
/// dropped but the first): what `incline estimate` would have written.
pub fn read_segment(paths: &super::SegmentPaths) -> std::io::Result<Vec<u8>> {
    let files: Vec<PathBuf> = match paths.rotation {
        super::Rotation::Never => vec![paths.journal(None)],
        _ => paths
            .periods_on_disk()
            .into_keys()
            .map(|k| paths.journal(Some(k)))
            .filter(|p| p.exists())
            .collect(),
    };
    let mut out = Vec::new();
    for (i, f) in files.iter().enumerate() {
        let text = read_all(f)?;
        let body = if i == 0 {
            &text[..]
        } else {
            match text.iter().position(|&b| b == b'\n') {
                Some(n) => &text[n + 1..],
                None => &[][..],
            }
        };
        out.extend_from_slice(body);
    }
    Ok(out)
}
