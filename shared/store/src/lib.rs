//! The formats estimates are recorded in, and the one interface that writes
//! them, so `incline estimate -o OUT` and the station's publisher share the
//! code and the bytes.
//!
//! - **CSV** (`.csv`): `incline_devices::estimate_csv` rows, byte for byte.
//!   Append after a crash: [`CsvSink::open_append`] cuts a torn last line
//!   (reading only the file's tail) and returns the last complete line.
//! - **zstd CSV journal** (`.csv.zst`): the same bytes, compressed as
//!   independent zstd frames, one per flush. A crash loses at most the rows
//!   since the last flush; every earlier frame still decodes (with `zstd
//!   -d`, polars, pandas; see the README of this crate). [`JournalReader`]
//!   reads it frame by frame in bounded memory and reports a torn tail;
//!   [`ZstdJournal::open_append`] cuts that tail and continues the file.
//! - **Parquet** (`.parquet`): the same columns (f64, flags as uint32),
//!   zstd compressed, bounded row groups. The values are the CSV text's
//!   values ([`row`]), so a file converted from a journal
//!   ([`convert_journal_to_parquet`]) equals one written directly.
//!
//! Why a separate crate: the publisher runs a sink on its own writer thread
//! (every sink is `Send`), `incline estimate` on its output path; neither
//! should know how a format is framed, compressed or recovered.

mod convert;
mod csv;
mod error;
mod journal;
mod output;
mod parquet_file;
pub mod row;

pub use convert::{
    convert_journal_to_parquet, convert_journal_to_parquet_with, ConvertReport, JournalRows,
};
pub use csv::CsvSink;
pub use error::{FormatError, StoreError};
pub use journal::{Frame, JournalReader, TornTail, ZstdJournal};
pub use parquet_file::{
    ParquetRows, ParquetSink, BYTE_STREAM_SPLIT_COLUMNS, DICTIONARY_COLUMNS,
    UNCOMPRESSED_FAST_COLUMNS,
};
pub use row::Row;

use incline_filter::Estimate;
use std::path::Path;

/// A recording format, chosen by the file name's extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    /// Plain CSV (`.csv`).
    Csv,
    /// CSV in independent zstd frames (`.csv.zst`): the crash-safe journal.
    CsvZstd,
    /// Parquet (`.parquet`), zstd compressed: for analysis.
    Parquet,
}

impl Format {
    /// Every format, in the order their extensions are listed in errors.
    pub const ALL: [Format; 3] = [Format::Csv, Format::CsvZstd, Format::Parquet];

    /// The format of `path` by its extension (ASCII case-insensitive).
    pub fn from_path(path: &Path) -> Result<Self, FormatError> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        // The longest extension first: "x.csv.zst" is not "x.csv".
        let mut all = Self::ALL;
        all.sort_by_key(|f| std::cmp::Reverse(f.extension().len()));
        for f in all {
            let ext = f.extension();
            if name.len() > ext.len() + 1
                && name.ends_with(ext)
                && name.as_bytes()[name.len() - ext.len() - 1] == b'.'
            {
                return Ok(f);
            }
        }
        Err(FormatError::UnknownExtension {
            path: path.to_path_buf(),
        })
    }

    /// The extension without the leading dot: `csv`, `csv.zst`, `parquet`.
    pub fn extension(self) -> &'static str {
        match self {
            Format::Csv => "csv",
            Format::CsvZstd => "csv.zst",
            Format::Parquet => "parquet",
        }
    }

    /// Whether the format is an append-only journal (continued after a
    /// restart): CSV and zstd CSV; Parquet is written once.
    pub fn is_journal(self) -> bool {
        !matches!(self, Format::Parquet)
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.extension())
    }
}

/// Tuning of the sinks. The defaults keep up with a replay at millions of
/// rows per second on one core and bound memory (see the crate README).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinkOptions {
    /// zstd level of the CSV journal's frames. Level 1 is both faster and
    /// (on estimate CSV in 1 MiB frames) slightly smaller than level 3.
    pub zstd_level: i32,
    /// CSV bytes after which a sink writes (and a journal closes a frame)
    /// without waiting for `flush()`; bounds memory and the loss on a crash
    /// at replay speed.
    pub frame_bytes: usize,
    /// Rows per Parquet row group (memory: about 136 bytes per row).
    pub row_group_rows: usize,
    /// zstd level of Parquet pages.
    pub parquet_zstd_level: i32,
    /// Encoding of the Parquet value columns (the values are the same
    /// whichever: every encoding is lossless).
    pub parquet_encoding: ParquetEncoding,
    /// Parquet: encode and compress row groups on a thread of their own,
    /// one row group while the next fills (the same file, byte for byte;
    /// memory: one more row group). `incline estimate` turns it on; off by
    /// default, so a station's background conversion stays on one core.
    pub parquet_encode_thread: bool,
    /// Parquet with the encoder thread: threads that encode the column
    /// chunks of one row group (the encoder thread and `n - 1` more, each
    /// chunk encoded into memory and appended in schema order: the same
    /// file, byte for byte; memory: the group's compressed chunks, ~3 MB
    /// at 65,536 rows). 1 (the default): the encoder thread alone.
    pub parquet_encode_workers: usize,
}

/// How the Parquet value columns are encoded (all zstd compressed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ParquetEncoding {
    /// All PLAIN (the format until 2026-12-17).
    Plain,
    /// All BYTE_STREAM_SPLIT: fast to compress, but on a day of estimates
    /// 58 % larger than PLAIN.
    ByteStreamSplit,
    /// BYTE_STREAM_SPLIT for `t`, `incl_deg` and the up vector
    /// ([`BYTE_STREAM_SPLIT_COLUMNS`]), dictionary for pitch and free
    /// acceleration ([`DICTIONARY_COLUMNS`]), PLAIN for roll and the offset
    /// columns:
    /// on a day of a real AX3's estimates 12 % smaller than all PLAIN and
    /// much faster to compress. The default.
    #[default]
    PerColumn,
    /// [`ParquetEncoding::PerColumn`]'s encodings with the noisy columns
    /// not zstd compressed ([`UNCOMPRESSED_FAST_COLUMNS`]): the same values,
    /// about half the encoding CPU, a larger file (see the crate README).
    Fast,
}

impl Default for SinkOptions {
    fn default() -> Self {
        Self {
            zstd_level: 1,
            frame_bytes: 1 << 20,
            row_group_rows: 1 << 17,
            parquet_zstd_level: 1,
            parquet_encoding: ParquetEncoding::PerColumn,
            parquet_encode_thread: false,
            parquet_encode_workers: 1,
        }
    }
}

/// What one `flush()` handed to the operating system.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FlushStats {
    /// Rows written by this call.
    pub rows: u64,
    /// Bytes written to the file by this call.
    pub bytes: u64,
    /// Rows accepted but still in memory (only Parquet keeps any: rows wait
    /// for their row group).
    pub pending_rows: u64,
}

/// What a sink wrote in its life, returned by `finish()`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FinishReport {
    /// Rows written.
    pub rows: u64,
    /// Bytes written by this sink (a continued file's earlier bytes not
    /// counted).
    pub bytes: u64,
}

/// Where estimates go. Every row pushed is either written by a later
/// `flush()`/`finish()` or reported lost in a [`StoreError::Write`].
pub trait EstimateSink: Send {
    /// The format written.
    fn format(&self) -> Format;

    /// Records one estimate (buffered; written when the buffer reaches
    /// [`SinkOptions::frame_bytes`] or at `flush()`).
    fn push(&mut self, e: &Estimate) -> Result<(), StoreError>;

    /// Records estimates in order; on an error, the rows of `es` not yet
    /// accepted are counted in its `rows_lost` too.
    fn push_batch(&mut self, es: &[Estimate]) -> Result<(), StoreError> {
        for (i, e) in es.iter().enumerate() {
            if let Err(err) = self.push(e) {
                return Err(err.with_more_lost((es.len() - i - 1) as u64));
            }
        }
        Ok(())
    }

    /// Records rows already formatted by `incline_devices::estimate_csv`
    /// (complete lines, no header). CSV sinks copy the bytes; Parquet
    /// parses them ([`Row::parse_csv`]).
    fn push_csv_rows(&mut self, rows: &[u8]) -> Result<(), StoreError>;

    /// Writes what is buffered to the operating system (a journal closes
    /// its frame): a crash of this process after it loses nothing.
    fn flush(&mut self) -> Result<FlushStats, StoreError>;

    /// `flush()` and then the file's data to the device (`fdatasync`).
    fn sync(&mut self) -> Result<FlushStats, StoreError>;

    /// Rows accepted so far (written or pending).
    fn rows(&self) -> u64;

    /// Bytes written to the file so far by this sink.
    fn bytes_written(&self) -> u64;

    /// Writes everything, completes the file (Parquet: its footer, then
    /// the rename into place), syncs it and closes it.
    fn finish(self: Box<Self>) -> Result<FinishReport, StoreError>;
}

/// Creates (or truncates) `path` and returns the sink for its extension.
/// A Parquet file is written beside it and renamed into place by
/// `finish()`, so a failed run never leaves a half-written `.parquet`.
pub fn create_sink(path: &Path, opts: SinkOptions) -> Result<Box<dyn EstimateSink>, StoreError> {
    Ok(match Format::from_path(path)? {
        Format::Csv => Box::new(CsvSink::create(path, opts)?),
        Format::CsvZstd => Box::new(ZstdJournal::create(path, opts)?),
        Format::Parquet => Box::new(ParquetSink::create(path, opts)?),
    })
}

/// How an existing journal was continued.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Resume {
    /// The last complete line of the file, with its `\n` (the header when
    /// the file has no rows yet); `None` for a new or empty file. A caller
    /// that replays from a checkpoint drops its first row if it equals this.
    pub last_line: Option<Vec<u8>>,
    /// Bytes cut from the end: a torn line or a torn/undecodable frame.
    pub torn_bytes: u64,
    /// Length of the file after the cut, bytes.
    pub kept_bytes: u64,
}

impl Resume {
    /// Whether `row` (a CSV row with its `\n`) repeats the file's last line.
    pub fn is_repeat(&self, row: &[u8]) -> bool {
        self.last_line.as_deref() == Some(row)
    }
}

/// Opens `path` to continue it (a new file when it does not exist): a CSV
/// or zstd CSV journal by its extension. Parquet cannot be continued.
pub fn open_append_sink(
    path: &Path,
    opts: SinkOptions,
) -> Result<(Box<dyn EstimateSink>, Resume), StoreError> {
    match Format::from_path(path)? {
        Format::Csv => {
            let (s, r) = CsvSink::open_append(path, opts)?;
            Ok((Box::new(s), r))
        }
        Format::CsvZstd => {
            let (s, r) = ZstdJournal::open_append(path, opts)?;
            Ok((Box::new(s), r))
        }
        Format::Parquet => Err(StoreError::NotAppendable {
            path: path.to_path_buf(),
        }),
    }
}

#[cfg(test)]
pub(crate) mod testutil {
    use std::path::PathBuf;

    /// A fresh directory under the system temp dir, removed on drop.
    pub struct TempDir(pub PathBuf);

    impl TempDir {
        pub fn new(tag: &str) -> Self {
            use std::sync::atomic::{AtomicU32, Ordering};
            static N: AtomicU32 = AtomicU32::new(0);
            let p = std::env::temp_dir().join(format!(
                "incline-store-{tag}-{}-{}",
                std::process::id(),
                N.fetch_add(1, Ordering::Relaxed)
            ));
            let _ = std::fs::remove_dir_all(&p);
            std::fs::create_dir_all(&p).unwrap();
            Self(p)
        }
        pub fn path(&self, name: &str) -> PathBuf {
            self.0.join(name)
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// Deterministic estimates that look like a recording (t at 100 Hz).
    pub fn estimates(n: usize, seed: u64) -> Vec<incline_filter::Estimate> {
        // The workspace's one PRNG (incline-sim's, a dev-dependency).
        let mut rng = incline_sim::rng::Rng::new(seed);
        let mut next = move || rng.uniform() * 2.0 - 1.0;
        (0..n)
            .map(|i| {
                let up = [next() * 0.3, next() * 0.3, 1.0];
                let norm = (up[0] * up[0] + up[1] * up[1] + 1.0f64).sqrt();
                incline_filter::Estimate {
                    t: 1_700_000_000.0 + i as f64 * 0.01,
                    incl_deg: next().abs() * 90.0,
                    up: [up[0] / norm, up[1] / norm, up[2] / norm],
                    offset: [next() * 0.5, next() * 0.5, next() * 0.5],
                    offset_sd: [next().abs(), next().abs(), next().abs()],
                    free_acc: [next() * 3.0, next() * 3.0, next() * 3.0],
                    flags: (i % 7) as u32 * 16,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    /// Every journal format holds the formatter's bytes; Parquet cannot be
    /// continued; a dropped journal still writes what it buffered.
    #[test]
    fn sinks_by_extension() {
        let d = testutil::TempDir::new("lib");
        let es = testutil::estimates(2_000, 16);
        let mut want = format!("{}\n", incline_devices::estimate_csv::HEADER).into_bytes();
        for e in &es {
            incline_devices::estimate_csv::push_row(&mut want, e);
        }
        for name in ["a.csv", "a.csv.zst"] {
            let p = d.path(name);
            let mut s = create_sink(&p, SinkOptions::default()).unwrap();
            assert_eq!(s.format(), Format::from_path(&p).unwrap());
            s.push_batch(&es[..1_000]).unwrap();
            s.finish().unwrap();
            let (mut s, r) = open_append_sink(&p, SinkOptions::default()).unwrap();
            assert_eq!(r.torn_bytes, 0);
            s.push_batch(&es[1_000..]).unwrap();
            drop(s);
            let bytes = std::fs::read(&p).unwrap();
            let text = if name.ends_with(".zst") {
                zstd::stream::decode_all(&bytes[..]).unwrap()
            } else {
                bytes
            };
            assert_eq!(text, want, "{name}");
        }
        let p = d.path("a.parquet");
        assert!(matches!(
            open_append_sink(&p, SinkOptions::default()),
            Err(StoreError::NotAppendable { .. })
        ));
        assert!(create_sink(&d.path("a.txt"), SinkOptions::default()).is_err());
    }

    #[test]
    fn format_from_path() {
        let f = |s: &str| Format::from_path(&PathBuf::from(s));
        assert_eq!(f("a/day.csv").unwrap(), Format::Csv);
        assert_eq!(f("day.CSV").unwrap(), Format::Csv);
        assert_eq!(f("/x/2026-12-16.csv.zst").unwrap(), Format::CsvZstd);
        assert_eq!(f("day.est.parquet").unwrap(), Format::Parquet);
        for bad in [
            "day.zst",
            "day.txt",
            "csv",
            ".csv",
            "day",
            "day.csv.gz",
            "day.parquet.tmp",
        ] {
            let e = f(bad).unwrap_err().to_string();
            assert!(
                e.contains(".csv") && e.contains(".csv.zst") && e.contains(".parquet"),
                "{bad}: {e}"
            );
            assert!(e.contains(bad), "{e}");
        }
        for fmt in Format::ALL {
            assert_eq!(f(&format!("x.{}", fmt.extension())).unwrap(), fmt);
        }
        assert!(Format::Csv.is_journal() && Format::CsvZstd.is_journal());
        assert_eq!(Format::CsvZstd.to_string(), "csv.zst");
        assert!(!Format::Parquet.is_journal());
    }
}
