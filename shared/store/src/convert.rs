//! Closing a day: a CSV or zstd CSV journal becomes a Parquet file, and the
//! journal may be removed only once the Parquet file is on disk, synced,
//! and read back equal to it.
//!
//! The check reads the whole Parquet file back (one row group in memory at
//! a time) and compares its row count, first row, last row and a digest of
//! every value's bits with what was read from the journal, so a bad write
//! anywhere in the file is caught, not only at its ends.

use crate::journal::{JournalReader, TornTail};
use crate::parquet_file::{sync_dir, temp_path, ParquetRows, ParquetSink};
use crate::row::Row;
use crate::{EstimateSink, Format, SinkOptions, StoreError};
use incline_devices::estimate_csv;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

enum Source {
    Csv(File),
    Zstd(Box<JournalReader<BufReader<File>>>),
}

/// The complete rows of a CSV or zstd CSV journal, streamed (memory: one
/// frame, or 1 MiB of CSV), after its header line.
pub struct JournalRows {
    path: PathBuf,
    src: Source,
    data: Vec<u8>,
    pos: usize,
    end: bool,
    line: u64,
    /// Compressed bytes of a torn tail (zstd).
    torn: Option<TornTail>,
    /// Bytes of a last line without its newline.
    partial_line: u64,
}

impl std::fmt::Debug for JournalRows {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JournalRows")
            .field("path", &self.path)
            .field("line", &self.line)
            .finish_non_exhaustive()
    }
}

impl JournalRows {
    /// Opens a `.csv` or `.csv.zst` journal and reads past its header (an
    /// empty journal has no rows; any other first line is an error).
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let file = File::open(path).map_err(|e| StoreError::io(path, "opening", e))?;
        let src = match Format::from_path(path)? {
            Format::Csv => Source::Csv(file),
            Format::CsvZstd => Source::Zstd(Box::new(JournalReader::new(
                BufReader::with_capacity(1 << 20, file),
                path,
            )?)),
            Format::Parquet => {
                return Err(StoreError::BadHeader {
                    path: path.to_path_buf(),
                    found: "a Parquet file is not a journal".into(),
                })
            }
        };
        let mut r = Self {
            path: path.to_path_buf(),
            src,
            data: Vec::with_capacity(1 << 20),
            pos: 0,
            end: false,
            line: 0,
            torn: None,
            partial_line: 0,
        };
        let header = r.next_line()?.map(<[u8]>::to_vec);
        if let Some(h) = header {
            if h.strip_suffix(b"\n") != Some(estimate_csv::HEADER.as_bytes()) {
                return Err(StoreError::BadHeader {
                    path: path.to_path_buf(),
                    found: String::from_utf8_lossy(&h[..h.len().min(200)]).into_owned(),
                });
            }
        }
        Ok(r)
    }

    /// Lines read so far (the header is line 1).
    pub fn line(&self) -> u64 {
        self.line
    }

    /// The torn zstd tail, once the rows are exhausted.
    pub fn torn_tail(&self) -> Option<&TornTail> {
        self.torn.as_ref()
    }

    /// Bytes not converted, once the rows are exhausted: the compressed
    /// torn tail plus a last line without its newline.
    pub fn torn_bytes(&self) -> u64 {
        self.torn.as_ref().map_or(0, |t| t.bytes) + self.partial_line
    }

    /// The next complete line with its `\n`, or `None` at the end.
    pub fn next_line(&mut self) -> Result<Option<&[u8]>, StoreError> {
        loop {
            if let Some(i) = self.data[self.pos..].iter().position(|&b| b == b'\n') {
                let start = self.pos;
                self.pos += i + 1;
                self.line += 1;
                return Ok(Some(&self.data[start..self.pos]));
            }
            if self.end {
                self.partial_line = (self.data.len() - self.pos) as u64;
                self.pos = self.data.len();
                return Ok(None);
            }
            self.data.drain(..self.pos);
            self.pos = 0;
            match &mut self.src {
                Source::Csv(f) => {
                    let have = self.data.len();
                    self.data.resize(have + (1 << 20), 0);
                    let n = loop {
                        match f.read(&mut self.data[have..]) {
                            Ok(n) => break n,
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                            Err(e) => return Err(StoreError::io(&self.path, "reading", e)),
                        }
                    };
                    self.data.truncate(have + n);
                    self.end = n == 0;
                }
                Source::Zstd(r) => match r.next_frame()? {
                    Some(fr) => self.data.extend_from_slice(fr.data),
                    None => {
                        self.torn = r.torn_tail().cloned();
                        self.end = true;
                    }
                },
            }
        }
    }

    /// The next row, parsed; a line that is not a row is an error naming it.
    pub fn next_row(&mut self) -> Result<Option<Row>, StoreError> {
        let Some(line) = self.next_line()? else {
            return Ok(None);
        };
        match Row::parse_csv(line) {
            Some(r) => Ok(Some(r)),
            None => {
                let shown = String::from_utf8_lossy(&line[..line.len().min(200)]).into_owned();
                Err(StoreError::BadRow {
                    path: self.path.clone(),
                    line: self.line,
                    reason: format!("{shown:?}"),
                })
            }
        }
    }
}

/// What a conversion did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConvertReport {
    /// Rows converted (and verified).
    pub rows: u64,
    /// Size of the journal, bytes.
    pub journal_bytes: u64,
    /// Size of the Parquet file, bytes.
    pub parquet_bytes: u64,
    /// Journal bytes not converted: a torn tail (compressed bytes) and a
    /// last line without its newline.
    pub torn_bytes: u64,
}

/// A digest of every row's bits, in order.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
struct Digest(u64);

impl Digest {
    fn add(&mut self, r: &Row) {
        const K: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut h = self.0;
        for v in r.values {
            h = (h.rotate_left(5) ^ v.to_bits()).wrapping_mul(K);
        }
        self.0 = (h.rotate_left(5) ^ u64::from(r.flags)).wrapping_mul(K);
    }
}

/// Converts a `.csv` or `.csv.zst` journal into `parquet`: written as a
/// temporary file beside it, synced, read back and verified against the
/// journal (row count, first and last row, a digest of all values), then
/// renamed into place and the directory synced. Only an `Ok` means the
/// journal may be removed; on any error no target file is left and the
/// journal is untouched. A torn tail is not converted and is reported in
/// [`ConvertReport::torn_bytes`].
pub fn convert_journal_to_parquet(
    journal: &Path,
    parquet: &Path,
) -> Result<ConvertReport, StoreError> {
    convert_with(journal, parquet, SinkOptions::default(), &|_| {})
}

/// [`convert_journal_to_parquet`] with sink options (row group size, level).
pub fn convert_journal_to_parquet_with(
    journal: &Path,
    parquet: &Path,
    opts: SinkOptions,
) -> Result<ConvertReport, StoreError> {
    convert_with(journal, parquet, opts, &|_| {})
}

/// `before_verify` sees the written temporary file (tests damage it).
fn convert_with(
    journal: &Path,
    parquet: &Path,
    opts: SinkOptions,
    before_verify: &dyn Fn(&Path),
) -> Result<ConvertReport, StoreError> {
    if Format::from_path(parquet)? != Format::Parquet {
        return Err(StoreError::Format(crate::FormatError::UnknownExtension {
            path: parquet.to_path_buf(),
        }));
    }
    let journal_bytes = std::fs::metadata(journal)
        .map_err(|e| StoreError::io(journal, "reading the length", e))?
        .len();
    let mut rows = JournalRows::open(journal)?;
    let tmp = temp_path(parquet);
    let mut sink = Box::new(ParquetSink::create_unplaced(&tmp, opts)?);
    let (mut first, mut last) = (None, None);
    let mut digest = Digest::default();
    let mut n = 0u64;
    while let Some(r) = rows.next_row()? {
        digest.add(&r);
        if first.is_none() {
            first = Some(r);
        }
        last = Some(r);
        n += 1;
        sink.push_row(&r)?;
    }
    let torn_bytes = rows.torn_bytes();
    let written = sink.finish()?;
    let result = (|| {
        before_verify(&tmp);
        verify(&tmp, n, first, last, digest)?;
        std::fs::rename(&tmp, parquet)
            .map_err(|e| StoreError::io(parquet, "renaming into place", e))?;
        sync_dir(parquet)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    Ok(ConvertReport {
        rows: written.rows,
        journal_bytes,
        parquet_bytes: written.bytes,
        torn_bytes,
    })
}

fn verify(
    path: &Path,
    n: u64,
    first: Option<Row>,
    last: Option<Row>,
    digest: Digest,
) -> Result<(), StoreError> {
    let mismatch = |what: String| StoreError::Mismatch {
        path: path.to_path_buf(),
        what,
    };
    let mut rd = ParquetRows::open(path)?;
    if rd.num_rows() != n {
        return Err(mismatch(format!(
            "the footer says {} rows, the journal has {n}",
            rd.num_rows()
        )));
    }
    let mut got = Digest::default();
    let (mut got_first, mut got_last) = (None, None);
    let mut count = 0u64;
    while let Some(r) = rd.next_row()? {
        got.add(&r);
        if got_first.is_none() {
            got_first = Some(r);
        }
        got_last = Some(r);
        count += 1;
    }
    let same = |a: &Option<Row>, b: &Option<Row>| match (a, b) {
        (Some(a), Some(b)) => a.same(b),
        (None, None) => true,
        _ => false,
    };
    if count != n {
        return Err(mismatch(format!(
            "read back {count} rows, the journal has {n}"
        )));
    }
    if !same(&got_first, &first) {
        return Err(mismatch("the first row differs from the journal's".into()));
    }
    if !same(&got_last, &last) {
        return Err(mismatch("the last row differs from the journal's".into()));
    }
    if got != digest {
        return Err(mismatch("the values differ from the journal's".into()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{estimates, TempDir};
    use crate::{create_sink, ZstdJournal};

    fn journal(path: &Path, es: &[incline_filter::Estimate]) {
        let mut s = create_sink(path, SinkOptions::default()).unwrap();
        for chunk in es.chunks(900) {
            s.push_batch(chunk).unwrap();
            s.flush().unwrap();
        }
        s.finish().unwrap();
    }

    fn read_parquet(path: &Path) -> Vec<Row> {
        let mut rd = ParquetRows::open(path).unwrap();
        let mut v = Vec::new();
        while let Some(r) = rd.next_row().unwrap() {
            v.push(r);
        }
        v
    }

    #[test]
    fn converted_equals_written_directly() {
        let d = TempDir::new("conv");
        let es = estimates(30_000, 12);
        let direct = d.path("direct.parquet");
        let mut s = create_sink(&direct, SinkOptions::default()).unwrap();
        s.push_batch(&es).unwrap();
        s.finish().unwrap();
        let want = read_parquet(&direct);
        for name in ["day.csv", "day.csv.zst"] {
            let j = d.path(name);
            journal(&j, &es);
            let out = d.path(&format!("{name}.parquet"));
            let r = convert_journal_to_parquet(&j, &out).unwrap();
            assert_eq!(r.rows, 30_000);
            assert_eq!(r.torn_bytes, 0);
            assert_eq!(r.parquet_bytes, std::fs::metadata(&out).unwrap().len());
            let got = read_parquet(&out);
            assert_eq!(got.len(), want.len());
            assert!(got.iter().zip(&want).all(|(a, b)| a.same(b)), "{name}");
            assert_eq!(
                std::fs::read(&out).unwrap(),
                std::fs::read(&direct).unwrap(),
                "{name}: the same file, byte for byte"
            );
        }
        // Nothing but the journals and the results is left.
        let names: Vec<_> = std::fs::read_dir(&d.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
    }

    #[test]
    fn torn_tails_convert_their_intact_rows() {
        let d = TempDir::new("conv-torn");
        let es = estimates(5_000, 13);
        // zstd: last frame torn.
        let j = d.path("a.csv.zst");
        let mut s = ZstdJournal::create(&j, SinkOptions::default()).unwrap();
        s.push_batch(&es[..4_000]).unwrap();
        s.flush().unwrap();
        let intact = s.bytes_written();
        s.push_batch(&es[4_000..]).unwrap();
        s.flush().unwrap();
        Box::new(s).finish().unwrap();
        let len = std::fs::metadata(&j).unwrap().len();
        let f = std::fs::OpenOptions::new().write(true).open(&j).unwrap();
        f.set_len(len - 10).unwrap();
        let out = d.path("a.parquet");
        let r = convert_journal_to_parquet(&j, &out).unwrap();
        assert_eq!(r.rows, 4_000);
        assert_eq!(r.torn_bytes, len - 10 - intact);
        let got = read_parquet(&out);
        assert!(got.last().unwrap().same(&Row::from_estimate(&es[3_999])));
        // CSV: a torn last line.
        let j = d.path("b.csv");
        journal(&j, &es);
        let len = std::fs::metadata(&j).unwrap().len();
        std::fs::OpenOptions::new()
            .write(true)
            .open(&j)
            .unwrap()
            .set_len(len - 7)
            .unwrap();
        let r = convert_journal_to_parquet(&j, &d.path("b.parquet")).unwrap();
        assert_eq!(r.rows, 4_999);
        let mut last = Vec::new();
        estimate_csv::push_row(&mut last, &es[4_999]);
        assert_eq!(r.torn_bytes, last.len() as u64 - 7);
    }

    #[test]
    fn a_mismatch_refuses_and_leaves_no_target() {
        let d = TempDir::new("conv-bad");
        let es = estimates(3_000, 14);
        let j = d.path("a.csv.zst");
        journal(&j, &es);
        let before = std::fs::read(&j).unwrap();
        let out = d.path("a.parquet");
        // Replace the written file by one with a row missing.
        let other = estimates(2_999, 14);
        let damage = |tmp: &Path| {
            let alt = d.path("alt.parquet");
            let mut s = create_sink(&alt, SinkOptions::default()).unwrap();
            s.push_batch(&other).unwrap();
            s.finish().unwrap();
            std::fs::rename(&alt, tmp).unwrap();
        };
        let err = convert_with(&j, &out, SinkOptions::default(), &damage).unwrap_err();
        assert!(matches!(err, StoreError::Mismatch { .. }), "{err}");
        // One value changed in the middle: the digest catches it.
        let mut changed = es.clone();
        changed[1500].free_acc[1] += 0.01;
        let damage = |tmp: &Path| {
            let alt = d.path("alt2.parquet");
            let mut s = create_sink(&alt, SinkOptions::default()).unwrap();
            s.push_batch(&changed).unwrap();
            s.finish().unwrap();
            std::fs::rename(&alt, tmp).unwrap();
        };
        let err = convert_with(&j, &out, SinkOptions::default(), &damage).unwrap_err();
        assert!(err.to_string().contains("values differ"), "{err}");
        // Truncated: not even a Parquet file.
        let damage = |tmp: &Path| {
            let f = std::fs::OpenOptions::new().write(true).open(tmp).unwrap();
            f.set_len(100).unwrap();
        };
        assert!(convert_with(&j, &out, SinkOptions::default(), &damage).is_err());
        assert!(!out.exists());
        assert_eq!(std::fs::read(&j).unwrap(), before, "journal untouched");
        let left: Vec<_> = std::fs::read_dir(&d.0).unwrap().collect();
        assert_eq!(left.len(), 1, "only the journal is left");
    }

    #[test]
    fn bad_journals_are_refused() {
        let d = TempDir::new("conv-refuse");
        let j = d.path("a.csv");
        std::fs::write(&j, b"a,b,c\n1,2,3\n").unwrap();
        assert!(matches!(
            convert_journal_to_parquet(&j, &d.path("a.parquet")),
            Err(StoreError::BadHeader { .. })
        ));
        let mut text = format!("{}\n", estimate_csv::HEADER).into_bytes();
        estimate_csv::push_row(&mut text, &estimates(1, 1)[0]);
        text.extend_from_slice(b"1,2,3\n");
        std::fs::write(&j, &text).unwrap();
        let err = convert_journal_to_parquet(&j, &d.path("a.parquet")).unwrap_err();
        assert!(matches!(err, StoreError::BadRow { line: 3, .. }), "{err}");
        assert!(!d.path("a.parquet").exists());
        // An empty journal (created, crashed before its first flush).
        let e = d.path("empty.csv.zst");
        std::fs::write(&e, b"").unwrap();
        let r = convert_journal_to_parquet(&e, &d.path("empty.parquet")).unwrap();
        assert_eq!(r.rows, 0);
        assert_eq!(
            ParquetRows::open(&d.path("empty.parquet"))
                .unwrap()
                .num_rows(),
            0
        );
    }
}
