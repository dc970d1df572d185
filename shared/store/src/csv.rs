//! Plain CSV: the bytes `incline_devices::estimate_csv` formats, written in
//! large appends, and continued after a crash without a torn or repeated
//! line (reading only the end of the file, however long the day).

use crate::output::AppendFile;
use crate::{EstimateSink, FinishReport, FlushStats, Format, Resume, SinkOptions, StoreError};
use incline_devices::estimate_csv;
use incline_filter::Estimate;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

/// A CSV estimate file being written.
#[derive(Debug)]
pub struct CsvSink {
    out: AppendFile,
    buf: Vec<u8>,
    buf_rows: u64,
    rows: u64,
    opts: SinkOptions,
}

impl CsvSink {
    /// Creates (truncates) `path` and writes the header first.
    pub fn create(path: &Path, opts: SinkOptions) -> Result<Self, StoreError> {
        let file = File::create(path).map_err(|e| StoreError::io(path, "creating", e))?;
        Self::from_file(file, path, true, opts)
    }

    /// Continues `path` (created when missing): a torn last line is cut, a
    /// new or empty file gets the header.
    pub fn open_append(path: &Path, opts: SinkOptions) -> Result<(Self, Resume), StoreError> {
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(path)
            .map_err(|e| StoreError::io(path, "opening", e))?;
        let resume = cut_torn_line(&mut file, path)?;
        let sink = Self::from_file(file, path, resume.kept_bytes == 0, opts)?;
        Ok((sink, resume))
    }

    /// Writes into a file the caller opened (e.g. in append mode), after its
    /// current end; `write_header` for a new file. `path` is for messages.
    pub fn from_file(
        file: File,
        path: &Path,
        write_header: bool,
        opts: SinkOptions,
    ) -> Result<Self, StoreError> {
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
            opts,
        })
    }

    fn write_buffer(&mut self) -> Result<FlushStats, StoreError> {
        if self.buf.is_empty() {
            return Ok(FlushStats::default());
        }
        let rows = std::mem::take(&mut self.buf_rows);
        let res = self.out.append(&self.buf, rows);
        let bytes = self.buf.len() as u64;
        self.buf.clear();
        res?;
        Ok(FlushStats {
            rows,
            bytes,
            pending_rows: 0,
        })
    }
}

/// A sink dropped without `finish()` still writes what it buffered (best
/// effort: an error here cannot be reported; call `flush` or `finish` to
/// know).
impl Drop for CsvSink {
    fn drop(&mut self) {
        let _ = self.write_buffer();
    }
}

impl EstimateSink for CsvSink {
    fn format(&self) -> Format {
        Format::Csv
    }

    fn push(&mut self, e: &Estimate) -> Result<(), StoreError> {
        estimate_csv::push_row(&mut self.buf, e);
        self.buf_rows += 1;
        self.rows += 1;
        if self.buf.len() >= self.opts.frame_bytes {
            self.write_buffer()?;
        }
        Ok(())
    }

    fn push_csv_rows(&mut self, rows: &[u8]) -> Result<(), StoreError> {
        let n = check_rows(rows, &self.out.path)?;
        self.buf.extend_from_slice(rows);
        self.buf_rows += n;
        self.rows += n;
        if self.buf.len() >= self.opts.frame_bytes {
            self.write_buffer()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<FlushStats, StoreError> {
        self.write_buffer()
    }

    fn sync(&mut self) -> Result<FlushStats, StoreError> {
        let s = self.write_buffer()?;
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

/// Counts the lines of `rows`, which must be complete (end in `\n`).
/// Only the framing is checked here (cheap); rows are the formatter's.
pub(crate) fn check_rows(rows: &[u8], path: &Path) -> Result<u64, StoreError> {
    if rows.is_empty() {
        return Ok(0);
    }
    if rows.last() != Some(&b'\n') {
        return Err(StoreError::BadRow {
            path: path.to_path_buf(),
            line: bytecount(rows) + 1,
            reason: "the rows do not end with a newline (a partial row)".into(),
        });
    }
    Ok(bytecount(rows))
}

fn bytecount(b: &[u8]) -> u64 {
    b.iter().filter(|&&c| c == b'\n').count() as u64
}

/// Cuts a torn last line from `file` (opened for reading) and returns the
/// last complete line. Reads the end of the file only: a window that
/// doubles from 64 KiB until it holds the last line's start.
pub(crate) fn cut_torn_line(file: &mut File, path: &Path) -> Result<Resume, StoreError> {
    let len = file
        .metadata()
        .map_err(|e| StoreError::io(path, "reading the length", e))?
        .len();
    let mut window: u64 = 64 << 10;
    let mut tail = Vec::new();
    loop {
        let start = len.saturating_sub(window);
        tail.resize((len - start) as usize, 0);
        file.seek(SeekFrom::Start(start))
            .and_then(|_| file.read_exact(&mut tail))
            .map_err(|e| StoreError::io(path, "reading the tail", e))?;
        let last_nl = tail.iter().rposition(|&b| b == b'\n');
        let resume = match last_nl {
            None if start > 0 => None,
            None => Some(Resume {
                last_line: None,
                torn_bytes: len,
                kept_bytes: 0,
            }),
            Some(i) => {
                let line_start = tail[..i].iter().rposition(|&b| b == b'\n');
                match line_start {
                    None if start > 0 => None,
                    _ => {
                        let from = line_start.map_or(0, |j| j + 1);
                        Some(Resume {
                            last_line: Some(tail[from..=i].to_vec()),
                            torn_bytes: len - (start + i as u64 + 1),
                            kept_bytes: start + i as u64 + 1,
                        })
                    }
                }
            }
        };
        if let Some(r) = resume {
            if r.torn_bytes > 0 {
                file.set_len(r.kept_bytes)
                    .map_err(|e| StoreError::io(path, "cutting the torn last line", e))?;
            }
            return Ok(r);
        }
        window = window.saturating_mul(2);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{estimates, TempDir};

    fn csv_of(es: &[Estimate]) -> Vec<u8> {
        let mut v = format!("{}\n", estimate_csv::HEADER).into_bytes();
        for e in es {
            estimate_csv::push_row(&mut v, e);
        }
        v
    }

    #[test]
    fn writes_the_formatter_bytes() {
        let d = TempDir::new("csv");
        let p = d.path("a.csv");
        let es = estimates(5000, 1);
        let mut s: Box<dyn EstimateSink> = Box::new(
            CsvSink::create(
                &p,
                SinkOptions {
                    frame_bytes: 10_000,
                    ..Default::default()
                },
            )
            .unwrap(),
        );
        s.push_batch(&es[..3000]).unwrap();
        let mut rows = Vec::new();
        for e in &es[3000..] {
            estimate_csv::push_row(&mut rows, e);
        }
        s.push_csv_rows(&rows).unwrap();
        assert!(s.push_csv_rows(b"1,2").is_err());
        let r = s.finish().unwrap();
        assert_eq!(r.rows, 5000);
        let want = csv_of(&es);
        assert_eq!(r.bytes, want.len() as u64);
        assert_eq!(std::fs::read(&p).unwrap(), want);
    }

    /// A crash mid-line, then a restart that replays the last row again:
    /// the file continues without a torn or a repeated line.
    #[test]
    fn append_after_a_crash_has_no_torn_or_duplicate_line() {
        let d = TempDir::new("csv-append");
        let p = d.path("seg.csv");
        let es = estimates(20_000, 2);
        let full = csv_of(&es);
        // Rows 0..12000 complete, then half of row 12000.
        let upto = csv_of(&es[..12_000]);
        let torn_row = &full[upto.len()..upto.len() + 40];
        let mut on_disk = upto.clone();
        on_disk.extend_from_slice(torn_row);
        std::fs::write(&p, &on_disk).unwrap();

        let (mut s, resume) = CsvSink::open_append(&p, SinkOptions::default()).unwrap();
        assert_eq!(resume.torn_bytes, 40);
        assert_eq!(resume.kept_bytes, upto.len() as u64);
        let mut last = Vec::new();
        estimate_csv::push_row(&mut last, &es[11_999]);
        assert_eq!(resume.last_line.as_deref(), Some(&last[..]));
        // The worker resumes from a checkpoint one row earlier.
        for e in &es[11_999..] {
            let mut row = Vec::new();
            estimate_csv::push_row(&mut row, e);
            if resume.is_repeat(&row) {
                continue;
            }
            s.push(e).unwrap();
        }
        Box::new(s).finish().unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), full);
    }

    #[test]
    fn append_to_new_empty_and_header_only_files() {
        let d = TempDir::new("csv-new");
        let es = estimates(3, 3);
        // Missing file.
        let p = d.path("new.csv");
        let (mut s, r) = CsvSink::open_append(&p, SinkOptions::default()).unwrap();
        assert_eq!(r, Resume::default());
        s.push(&es[0]).unwrap();
        Box::new(s).finish().unwrap();
        // Reopened: header not written again.
        let (mut s, r) = CsvSink::open_append(&p, SinkOptions::default()).unwrap();
        assert_eq!(r.torn_bytes, 0);
        s.push(&es[1]).unwrap();
        Box::new(s).finish().unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), csv_of(&es[..2]));
        // Torn header only: the file restarts.
        let p = d.path("torn-header.csv");
        std::fs::write(&p, &estimate_csv::HEADER.as_bytes()[..10]).unwrap();
        let (mut s, r) = CsvSink::open_append(&p, SinkOptions::default()).unwrap();
        assert_eq!((r.torn_bytes, r.kept_bytes, r.last_line), (10, 0, None));
        s.push(&es[2]).unwrap();
        Box::new(s).finish().unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), csv_of(&es[2..3]));
    }

    #[test]
    fn tail_window_grows_for_long_lines() {
        let d = TempDir::new("csv-long");
        let p = d.path("long.csv");
        let long_a = vec![b'a'; 100_000];
        let long_b = vec![b'b'; 200_000];
        let mut content = long_a.clone();
        content.push(b'\n');
        content.extend_from_slice(&long_b);
        content.push(b'\n');
        content.extend_from_slice(&[b'c'; 70_000]);
        std::fs::write(&p, &content).unwrap();
        let mut f = OpenOptions::new().read(true).write(true).open(&p).unwrap();
        let r = cut_torn_line(&mut f, &p).unwrap();
        assert_eq!(r.torn_bytes, 70_000);
        let mut want = long_b.clone();
        want.push(b'\n');
        assert_eq!(r.last_line.unwrap(), want);
        assert_eq!(std::fs::metadata(&p).unwrap().len(), 300_002);
    }
}
