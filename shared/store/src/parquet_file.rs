//! Parquet estimate files, through the parquet crate's low-level column
//! writer (no Arrow: the arrow feature roughly doubles what a 2-core build
//! compiles, and 17 fixed columns need none of it).
//!
//! Columns as in the CSV: 16 `double` columns holding the CSV text's values
//! ([`crate::row`]) and `flags` as `int32 (INTEGER(32, false))`, i.e. uint32.
//! Pages are zstd compressed. The value columns are encoded per column
//! ([`crate::ParquetEncoding::PerColumn`], the default): BYTE_STREAM_SPLIT
//! for `t`, `incl_deg` and the up vector ([`BYTE_STREAM_SPLIT_COLUMNS`]),
//! dictionary for pitch and free acceleration
//! ([`DICTIONARY_COLUMNS`]), PLAIN for roll and the offset columns; `flags` is
//! dictionary/RLE encoded. Every encoding is lossless: the values read back
//! are the same whichever. Statistics per column chunk (min/max of t per
//! row group lets readers skip by time). A row group holds at most
//! [`crate::SinkOptions::row_group_rows`] rows (memory: ~136 bytes per row
//! buffered; twice that with the encoder thread,
//! [`crate::SinkOptions::parquet_encode_thread`]), so a week is written in
//! bounded memory.

use crate::row::{Row, COLUMNS, DECIMALS, VALUE_COLUMNS};
use crate::{EstimateSink, FinishReport, FlushStats, Format, SinkOptions, StoreError};
use incline_filter::Estimate;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::column::reader::ColumnReader;
use parquet::data_type::{DoubleType, Int32Type};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::file::reader::FileReader;
use parquet::file::serialized_reader::SerializedFileReader;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::ColumnPath;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The Parquet schema of an estimate file.
fn schema() -> Arc<parquet::schema::types::Type> {
    let mut s = String::from("message estimate {\n");
    for name in &COLUMNS[..VALUE_COLUMNS] {
        s.push_str(&format!("  required double {name};\n"));
    }
    s.push_str("  required int32 flags (INTEGER(32, false));\n}\n");
    // The text above is fixed; parsing it cannot fail.
    #[allow(clippy::expect_used)]
    Arc::new(parquet::schema::parser::parse_message_type(&s).expect("the fixed schema parses"))
}

/// Value columns BYTE_STREAM_SPLIT encoded by default
/// ([`crate::ParquetEncoding::PerColumn`]). On estimates (a day of a real
/// AX3's samples) these are as small or smaller that way and several times
/// faster to compress than PLAIN, whose zstd pass over noisy doubles was
/// the largest cost of writing a file.
pub const BYTE_STREAM_SPLIT_COLUMNS: [&str; 5] = ["t", "incl_deg", "upx", "upy", "upz"];

/// Value columns dictionary encoded by default (falling back on PLAIN
/// within a column chunk when its dictionary outgrows the page limit):
/// few distinct values at their decimals (pitch in 0.001 deg, free
/// acceleration in 0.0001 m/s^2), smaller than PLAIN and cheaper to
/// compress. `roll_deg` (-180..180 deg, more distinct values) is PLAIN:
/// on 3 M rows of a day of a real AX3's estimates 3.46 bytes/row and 36 ns
/// per row to encode against 4.39 and 52 dictionary encoded
/// (`colcost` example). The offset columns stay PLAIN: long runs of one
/// value, which zstd takes fastest.
pub const DICTIONARY_COLUMNS: [&str; 4] = ["pitch_deg", "fax", "fay", "faz"];

/// Columns [`crate::ParquetEncoding::Fast`] leaves uncompressed (their
/// encodings as [`crate::ParquetEncoding::PerColumn`]'s): the noisy ones,
/// whose zstd pass saves 1-3.5 bytes of 8 per value at 14-35 ns per row
/// each (`colcost` example). `t` (2.5 bytes/row with zstd) and the offset
/// columns (runs) stay compressed.
pub const UNCOMPRESSED_FAST_COLUMNS: [&str; 9] = [
    "incl_deg",
    "upx",
    "upy",
    "upz",
    "pitch_deg",
    "roll_deg",
    "fax",
    "fay",
    "faz",
];

fn properties(opts: &SinkOptions) -> Result<WriterProperties, parquet::errors::ParquetError> {
    use crate::ParquetEncoding;
    let mut b = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(
            opts.parquet_zstd_level,
        )?))
        .set_dictionary_enabled(false)
        .set_encoding(match opts.parquet_encoding {
            ParquetEncoding::ByteStreamSplit => Encoding::BYTE_STREAM_SPLIT,
            ParquetEncoding::Plain | ParquetEncoding::PerColumn | ParquetEncoding::Fast => {
                Encoding::PLAIN
            }
        })
        .set_statistics_enabled(EnabledStatistics::Chunk)
        .set_created_by(format!("incline-store {}", env!("CARGO_PKG_VERSION")))
        .set_key_value_metadata(Some(vec![
            KeyValue::new(
                "incline.format".to_string(),
                "estimate/v1: the values of incline_devices::estimate_csv rows".to_string(),
            ),
            KeyValue::new(
                "incline.decimals".to_string(),
                COLUMNS[..VALUE_COLUMNS]
                    .iter()
                    .zip(DECIMALS)
                    .map(|(c, d)| format!("{c}={d}"))
                    .collect::<Vec<_>>()
                    .join(","),
            ),
        ]));
    if matches!(
        opts.parquet_encoding,
        ParquetEncoding::PerColumn | ParquetEncoding::Fast
    ) {
        for c in BYTE_STREAM_SPLIT_COLUMNS {
            b = b.set_column_encoding(ColumnPath::from(c), Encoding::BYTE_STREAM_SPLIT);
        }
        for c in DICTIONARY_COLUMNS {
            b = b.set_column_dictionary_enabled(ColumnPath::from(c), true);
        }
    }
    if opts.parquet_encoding == ParquetEncoding::Fast {
        for c in UNCOMPRESSED_FAST_COLUMNS {
            b = b.set_column_compression(ColumnPath::from(c), Compression::UNCOMPRESSED);
        }
    }
    let flags = ColumnPath::from("flags");
    b = b
        .set_column_encoding(flags.clone(), Encoding::PLAIN)
        .set_column_dictionary_enabled(flags, true);
    Ok(b.build())
}

/// One row group's columns.
#[derive(Debug, Default)]
struct Group {
    cols: Vec<Vec<f64>>,
    flags: Vec<i32>,
}

impl Group {
    fn with_capacity(n: usize) -> Self {
        Self {
            cols: (0..VALUE_COLUMNS).map(|_| Vec::with_capacity(n)).collect(),
            flags: Vec::with_capacity(n),
        }
    }

    fn clear(&mut self) {
        for c in &mut self.cols {
            c.clear();
        }
        self.flags.clear();
    }
}

/// Writes `g` as the next row group of `w`.
fn write_group(
    w: &mut SerializedFileWriter<File>,
    g: &Group,
) -> Result<(), parquet::errors::ParquetError> {
    let mut rg = w.next_row_group()?;
    for col in &g.cols {
        let mut c = rg.next_column()?.ok_or_else(|| {
            parquet::errors::ParquetError::General("schema has fewer columns".into())
        })?;
        c.typed::<DoubleType>().write_batch(col, None, None)?;
        c.close()?;
    }
    let mut c = rg.next_column()?.ok_or_else(|| {
        parquet::errors::ParquetError::General("schema has no flags column".into())
    })?;
    c.typed::<Int32Type>().write_batch(&g.flags, None, None)?;
    c.close()?;
    rg.close()?;
    Ok(())
}

/// One column chunk encoded apart, into memory, with what closing its
/// writer reported (offsets relative to the buffer's start).
struct EncodedChunk {
    bytes: bytes::Bytes,
    close: parquet::column::writer::ColumnCloseResult,
}

/// Encodes column `i` of `g` into memory, with exactly the writer
/// `SerializedRowGroupWriter::next_column` would use (the same pages).
fn encode_column(
    descr: parquet::schema::types::ColumnDescPtr,
    props: &parquet::file::properties::WriterPropertiesPtr,
    g: &Group,
    i: usize,
) -> Result<EncodedChunk, parquet::errors::ParquetError> {
    use parquet::column::writer::{get_column_writer, ColumnWriter};
    use parquet::file::writer::{SerializedPageWriter, TrackedWrite};
    let mut buf = TrackedWrite::new(Vec::new());
    let close = {
        let pages = Box::new(SerializedPageWriter::new(&mut buf));
        let mut w = get_column_writer(descr, props.clone(), pages);
        match (&mut w, g.cols.get(i)) {
            (ColumnWriter::DoubleColumnWriter(c), Some(col)) => {
                c.write_batch(col, None, None)?;
            }
            (ColumnWriter::Int32ColumnWriter(c), None) => {
                c.write_batch(&g.flags, None, None)?;
            }
            _ => {
                return Err(parquet::errors::ParquetError::General(format!(
                    "column {i} does not match the schema"
                )))
            }
        }
        w.close()?
    };
    Ok(EncodedChunk {
        bytes: bytes::Bytes::from(buf.into_inner()?),
        close,
    })
}

/// Writes `g` as the next row group of `w`, its column chunks encoded by
/// `workers` threads (this one and `workers - 1` more) and appended in
/// schema order: the same file, byte for byte, as [`write_group`].
fn write_group_parallel(
    w: &mut SerializedFileWriter<File>,
    g: &Group,
    workers: usize,
) -> Result<(), parquet::errors::ParquetError> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let ncols = VALUE_COLUMNS + 1;
    let descrs: Vec<_> = (0..ncols).map(|i| w.schema_descr().column(i)).collect();
    let props = w.properties().clone();
    let next = AtomicUsize::new(0);
    type Slot = std::sync::Mutex<Option<Result<EncodedChunk, parquet::errors::ParquetError>>>;
    let slots: Vec<Slot> = (0..ncols).map(|_| std::sync::Mutex::new(None)).collect();
    let work = || loop {
        let i = next.fetch_add(1, Ordering::Relaxed);
        let (Some(d), Some(slot)) = (descrs.get(i), slots.get(i)) else {
            break;
        };
        let r = encode_column(d.clone(), &props, g, i);
        if let Ok(mut s) = slot.lock() {
            *s = Some(r);
        }
    };
    std::thread::scope(|s| {
        for _ in 1..workers.min(ncols) {
            s.spawn(work);
        }
        work();
    });
    let mut rg = w.next_row_group()?;
    for (i, slot) in slots.into_iter().enumerate() {
        let chunk = slot.into_inner().ok().flatten().ok_or_else(|| {
            parquet::errors::ParquetError::General(format!("column {i} was not encoded"))
        })??;
        rg.append_column(&chunk.bytes, chunk.close)?;
    }
    rg.close()?;
    Ok(())
}

/// The OS error inside a Parquet write error (or the error as one).
fn io_error(e: parquet::errors::ParquetError) -> std::io::Error {
    match e {
        parquet::errors::ParquetError::External(inner) => {
            match inner.downcast::<std::io::Error>() {
                Ok(io) => *io,
                Err(other) => std::io::Error::other(other),
            }
        }
        other => std::io::Error::other(other),
    }
}

/// A row group that could not be written: the error and its rows.
struct Failed {
    error: parquet::errors::ParquetError,
    rows: u64,
}

/// The encoder thread of [`SinkOptions::parquet_encode_thread`]: it owns
/// the file writer and writes the row groups it is handed, in order, with
/// exactly the calls the inline path makes (so the file is the same
/// bytes). One group is encoded while the next fills; the channel holds
/// none (a rendezvous), so at most two groups exist.
struct Encoder {
    tx: Option<std::sync::mpsc::SyncSender<Group>>,
    /// Groups written and cleared, for reuse.
    back: std::sync::mpsc::Receiver<Group>,
    /// The thread's writer at the end, or the failed group.
    handle: Option<std::thread::JoinHandle<Result<SerializedFileWriter<File>, Failed>>>,
    /// Rows and file bytes written so far by the thread.
    written_rows: Arc<std::sync::atomic::AtomicU64>,
    bytes: Arc<std::sync::atomic::AtomicU64>,
}

impl Encoder {
    fn start(mut w: SerializedFileWriter<File>, workers: usize) -> std::io::Result<Self> {
        use std::sync::atomic::{AtomicU64, Ordering};
        let (tx, rx) = std::sync::mpsc::sync_channel::<Group>(0);
        let (back_tx, back) = std::sync::mpsc::sync_channel::<Group>(1);
        let written_rows = Arc::new(AtomicU64::new(0));
        let bytes = Arc::new(AtomicU64::new(0));
        let (wr, by) = (written_rows.clone(), bytes.clone());
        let handle = std::thread::Builder::new()
            .name("parquet-encode".into())
            .spawn(move || {
                for mut g in rx {
                    let rows = g.flags.len() as u64;
                    let res = if workers > 1 {
                        write_group_parallel(&mut w, &g, workers)
                    } else {
                        write_group(&mut w, &g)
                    };
                    if let Err(error) = res {
                        return Err(Failed { error, rows });
                    }
                    wr.fetch_add(rows, Ordering::Release);
                    by.store(w.bytes_written() as u64, Ordering::Release);
                    g.clear();
                    // The sink may be gone or have enough spares: drop it then.
                    let _ = back_tx.try_send(g);
                }
                Ok(w)
            })?;
        Ok(Self {
            tx: Some(tx),
            back,
            handle: Some(handle),
            written_rows,
            bytes,
        })
    }

    /// An empty group to fill (a recycled one when there is one).
    fn spare(&self, n: usize) -> Group {
        self.back
            .try_recv()
            .unwrap_or_else(|_| Group::with_capacity(n))
    }

    /// The thread's end: its writer, or why it stopped.
    fn join(&mut self) -> Result<SerializedFileWriter<File>, Failed> {
        self.tx = None;
        match self.handle.take().map(|h| h.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(Failed {
                error: parquet::errors::ParquetError::General(
                    "the Parquet encoder thread panicked".into(),
                ),
                rows: 0,
            }),
            None => Err(Failed {
                error: parquet::errors::ParquetError::General(
                    "the Parquet encoder already stopped".into(),
                ),
                rows: 0,
            }),
        }
    }
}

enum Writer {
    /// Row groups written on the caller's thread.
    Inline(SerializedFileWriter<File>),
    /// Row groups written by an encoder thread.
    Thread(Encoder),
}

/// A Parquet estimate file being written; it appears under its name only
/// when `finish()` has written, synced and renamed it.
pub struct ParquetSink {
    /// The name errors use: the target, or the file itself when unplaced.
    path: PathBuf,
    tmp: PathBuf,
    /// Rename `tmp` to `path` in `finish()`.
    place: bool,
    /// `None` once a write has failed (the writer's state is unknown).
    writer: Option<Writer>,
    group: Group,
    row_group_rows: usize,
    rows: u64,
    /// Rows written by the inline writer.
    written_rows: u64,
    finished: bool,
}

impl std::fmt::Debug for ParquetSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParquetSink")
            .field("path", &self.path)
            .field("rows", &self.rows)
            .finish_non_exhaustive()
    }
}

/// The temporary name beside `path` a file is written under.
pub(crate) fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

impl ParquetSink {
    /// Starts `path` (written as a temporary file beside it until `finish`).
    pub fn create(path: &Path, opts: SinkOptions) -> Result<Self, StoreError> {
        Self::start(path, temp_path(path), true, opts)
    }

    /// Writes `path` itself, without a rename (the conversion renames after
    /// verifying); removed if dropped unfinished.
    pub(crate) fn create_unplaced(path: &Path, opts: SinkOptions) -> Result<Self, StoreError> {
        Self::start(path, path.to_path_buf(), false, opts)
    }

    fn start(
        path: &Path,
        tmp: PathBuf,
        place: bool,
        opts: SinkOptions,
    ) -> Result<Self, StoreError> {
        let file = File::create(&tmp).map_err(|e| StoreError::io(&tmp, "creating", e))?;
        let props = properties(&opts).map_err(|e| StoreError::parquet(path, e))?;
        let writer = SerializedFileWriter::new(file, schema(), Arc::new(props))
            .map_err(|e| StoreError::parquet(path, e))?;
        let writer = if opts.parquet_encode_thread {
            match Encoder::start(writer, opts.parquet_encode_workers) {
                Ok(e) => Writer::Thread(e),
                Err(e) => {
                    let _ = std::fs::remove_file(&tmp);
                    return Err(StoreError::io(path, "starting the encoder thread", e));
                }
            }
        } else {
            Writer::Inline(writer)
        };
        let n = opts.row_group_rows.max(1);
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            place,
            writer: Some(writer),
            group: Group::with_capacity(n),
            row_group_rows: n,
            rows: 0,
            written_rows: 0,
            finished: false,
        })
    }

    #[inline]
    pub(crate) fn push_row(&mut self, r: &Row) -> Result<(), StoreError> {
        for (c, v) in self.group.cols.iter_mut().zip(r.values.iter()) {
            c.push(*v);
        }
        self.group.flags.push(r.flags as i32);
        self.rows += 1;
        if self.group.flags.len() >= self.row_group_rows {
            self.write_row_group()?;
        }
        Ok(())
    }

    fn broken(&self, rows_lost: u64) -> StoreError {
        StoreError::Broken {
            path: self.path.clone(),
            rows_lost,
        }
    }

    fn failed(&self, f: Failed, more_lost: u64) -> StoreError {
        StoreError::Write {
            path: self.path.clone(),
            rows_lost: f.rows + more_lost,
            source: io_error(f.error),
        }
    }

    /// Writes the buffered rows as a row group (hands them to the encoder
    /// thread, which may report a failure of an earlier group here).
    fn write_row_group(&mut self) -> Result<(), StoreError> {
        let n = self.group.flags.len();
        if n == 0 {
            return Ok(());
        }
        match self.writer.as_mut() {
            None => {
                self.group.clear();
                Err(self.broken(n as u64))
            }
            Some(Writer::Inline(w)) => {
                let res = write_group(w, &self.group);
                self.group.clear();
                match res {
                    Ok(()) => {
                        self.written_rows += n as u64;
                        Ok(())
                    }
                    Err(error) => {
                        // The writer's state is unknown after a failed row group.
                        self.writer = None;
                        Err(self.failed(
                            Failed {
                                error,
                                rows: n as u64,
                            },
                            0,
                        ))
                    }
                }
            }
            Some(Writer::Thread(enc)) => {
                let spare = enc.spare(self.row_group_rows);
                let g = std::mem::replace(&mut self.group, spare);
                let sent = match &enc.tx {
                    Some(tx) => tx.send(g).is_ok(),
                    None => false,
                };
                if sent {
                    return Ok(());
                }
                // The thread stopped at a failed group: those rows and these.
                let res = enc.join();
                self.writer = None;
                match res {
                    Err(f) => Err(self.failed(f, n as u64)),
                    Ok(_) => Err(self.broken(n as u64)),
                }
            }
        }
    }

    fn bytes(&self) -> u64 {
        match &self.writer {
            Some(Writer::Inline(w)) => w.bytes_written() as u64,
            Some(Writer::Thread(e)) => e.bytes.load(std::sync::atomic::Ordering::Acquire),
            None => 0,
        }
    }

    fn rows_written(&self) -> u64 {
        match &self.writer {
            Some(Writer::Thread(e)) => e.written_rows.load(std::sync::atomic::Ordering::Acquire),
            _ => self.written_rows,
        }
    }
}

impl Drop for ParquetSink {
    fn drop(&mut self) {
        if let Some(Writer::Thread(enc)) = self.writer.as_mut() {
            let _ = enc.join();
        }
        if !self.finished {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

impl EstimateSink for ParquetSink {
    fn format(&self) -> Format {
        Format::Parquet
    }

    fn push(&mut self, e: &Estimate) -> Result<(), StoreError> {
        self.push_row(&Row::from_estimate(e))
    }

    fn push_csv_rows(&mut self, rows: &[u8]) -> Result<(), StoreError> {
        crate::csv::check_rows(rows, &self.path)?;
        for (i, line) in rows.split_inclusive(|&b| b == b'\n').enumerate() {
            let r = Row::parse_csv(line).ok_or_else(|| StoreError::BadRow {
                path: self.path.clone(),
                line: i as u64 + 1,
                reason: format!(
                    "{:?}",
                    String::from_utf8_lossy(&line[..line.len().min(200)])
                ),
            })?;
            self.push_row(&r)?;
        }
        Ok(())
    }

    /// Parquet writes whole row groups: rows wait in memory until theirs is
    /// full and written (`pending_rows`, those handed to the encoder thread
    /// included) or `finish()`.
    fn flush(&mut self) -> Result<FlushStats, StoreError> {
        Ok(FlushStats {
            rows: 0,
            bytes: 0,
            pending_rows: self.rows - self.rows_written(),
        })
    }

    fn sync(&mut self) -> Result<FlushStats, StoreError> {
        self.flush()
    }

    fn rows(&self) -> u64 {
        self.rows
    }

    fn bytes_written(&self) -> u64 {
        self.bytes()
    }

    fn finish(mut self: Box<Self>) -> Result<FinishReport, StoreError> {
        self.write_row_group()?;
        let (w, written_rows) = match self.writer.take() {
            None => return Err(self.broken(0)),
            Some(Writer::Inline(w)) => (w, self.written_rows),
            Some(Writer::Thread(mut enc)) => {
                let rows = |e: &Encoder| e.written_rows.load(std::sync::atomic::Ordering::Acquire);
                match enc.join() {
                    Ok(w) => (w, rows(&enc)),
                    Err(f) => return Err(self.failed(f, 0)),
                }
            }
        };
        // Writes the footer and hands the file back.
        let file = w
            .into_inner()
            .map_err(|e| StoreError::parquet(&self.path, e))?;
        file.sync_all()
            .map_err(|e| StoreError::io(&self.tmp, "syncing", e))?;
        let bytes = file
            .metadata()
            .map_err(|e| StoreError::io(&self.tmp, "reading the length", e))?
            .len();
        drop(file);
        if self.place {
            std::fs::rename(&self.tmp, &self.path)
                .map_err(|e| StoreError::io(&self.path, "renaming into place", e))?;
            self.finished = true;
            sync_dir(&self.path)?;
        }
        self.finished = true;
        Ok(FinishReport {
            rows: written_rows,
            bytes,
        })
    }
}

/// Syncs the directory holding `path` (so a rename survives a crash).
pub(crate) fn sync_dir(path: &Path) -> Result<(), StoreError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| StoreError::io(dir, "syncing the directory", e))
}

/// Reads a Parquet estimate file back, one row group in memory at a time.
pub struct ParquetRows {
    path: PathBuf,
    reader: SerializedFileReader<File>,
    next_group: usize,
    cols: Vec<Vec<f64>>,
    flags: Vec<i32>,
    pos: usize,
}

impl std::fmt::Debug for ParquetRows {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParquetRows")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl ParquetRows {
    /// Opens `path` and checks that its columns are the estimate columns.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let file = File::open(path).map_err(|e| StoreError::io(path, "opening", e))?;
        let reader = SerializedFileReader::new(file).map_err(|e| StoreError::parquet(path, e))?;
        let want = schema();
        let got = reader.metadata().file_metadata().schema();
        if got.get_fields().len() != want.get_fields().len()
            || got
                .get_fields()
                .iter()
                .zip(want.get_fields())
                .any(|(a, b)| {
                    a.name() != b.name() || a.get_physical_type() != b.get_physical_type()
                })
        {
            return Err(StoreError::Mismatch {
                path: path.to_path_buf(),
                what: "the columns are not those of an estimate file".into(),
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
            reader,
            next_group: 0,
            cols: vec![Vec::new(); VALUE_COLUMNS],
            flags: Vec::new(),
            pos: 0,
        })
    }

    /// Rows in the file (from its footer).
    pub fn num_rows(&self) -> u64 {
        self.reader.metadata().file_metadata().num_rows().max(0) as u64
    }

    /// Row groups in the file.
    pub fn num_row_groups(&self) -> usize {
        self.reader.num_row_groups()
    }

    fn load_group(&mut self, i: usize) -> Result<(), StoreError> {
        let path = self.path.clone();
        let perr = |e| StoreError::parquet(&path, e);
        let mismatch = |what: String| StoreError::Mismatch {
            path: path.clone(),
            what,
        };
        let rg = self.reader.get_row_group(i).map_err(perr)?;
        let n = rg.metadata().num_rows().max(0) as usize;
        for (c, col) in self.cols.iter_mut().enumerate() {
            col.clear();
            match rg.get_column_reader(c).map_err(perr)? {
                ColumnReader::DoubleColumnReader(mut r) => {
                    while col.len() < n {
                        let (records, _, _) = r
                            .read_records(n - col.len(), None, None, col)
                            .map_err(perr)?;
                        if records == 0 {
                            break;
                        }
                    }
                }
                _ => return Err(mismatch(format!("column {} is not double", COLUMNS[c]))),
            }
            if col.len() != n {
                return Err(mismatch(format!(
                    "row group {i}: column {} has {} of {n} values",
                    COLUMNS[c],
                    col.len()
                )));
            }
        }
        self.flags.clear();
        match rg.get_column_reader(VALUE_COLUMNS).map_err(perr)? {
            ColumnReader::Int32ColumnReader(mut r) => {
                while self.flags.len() < n {
                    let want = n - self.flags.len();
                    let (records, _, _) = r
                        .read_records(want, None, None, &mut self.flags)
                        .map_err(perr)?;
                    if records == 0 {
                        break;
                    }
                }
            }
            _ => return Err(mismatch("column flags is not int32".into())),
        }
        if self.flags.len() != n {
            return Err(mismatch(format!(
                "row group {i}: flags has {} of {n} values",
                self.flags.len()
            )));
        }
        self.pos = 0;
        Ok(())
    }

    fn row_at(&self, i: usize) -> Row {
        let mut values = [0.0; VALUE_COLUMNS];
        for (v, c) in values.iter_mut().zip(&self.cols) {
            *v = c[i];
        }
        Row {
            values,
            flags: self.flags[i] as u32,
        }
    }

    /// The next row, or `None` after the last.
    pub fn next_row(&mut self) -> Result<Option<Row>, StoreError> {
        while self.pos >= self.flags.len() {
            if self.next_group >= self.reader.num_row_groups() {
                return Ok(None);
            }
            let g = self.next_group;
            self.next_group += 1;
            self.load_group(g)?;
        }
        let r = self.row_at(self.pos);
        self.pos += 1;
        Ok(Some(r))
    }

    /// The file's last row (reads only the last non-empty row group); the
    /// reader is positioned after it.
    pub fn last_row(&mut self) -> Result<Option<Row>, StoreError> {
        for g in (0..self.reader.num_row_groups()).rev() {
            self.load_group(g)?;
            if let Some(i) = self.flags.len().checked_sub(1) {
                self.next_group = self.reader.num_row_groups();
                self.pos = self.flags.len();
                return Ok(Some(self.row_at(i)));
            }
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{estimates, TempDir};
    use incline_devices::estimate_csv;

    #[test]
    fn rows_come_back_as_the_csv_values() {
        let d = TempDir::new("pq");
        let p = d.path("a.parquet");
        let es = estimates(25_000, 11);
        let opts = SinkOptions {
            row_group_rows: 4096,
            ..Default::default()
        };
        let mut s: Box<dyn EstimateSink> = Box::new(ParquetSink::create(&p, opts).unwrap());
        s.push_batch(&es[..10_000]).unwrap();
        assert!(!p.exists(), "not in place before finish");
        assert_eq!(s.flush().unwrap().pending_rows, 10_000 % 4096);
        let mut text = Vec::new();
        for e in &es[10_000..] {
            estimate_csv::push_row(&mut text, e);
        }
        s.push_csv_rows(&text).unwrap();
        let r = s.finish().unwrap();
        assert_eq!(r.rows, 25_000);
        assert_eq!(r.bytes, std::fs::metadata(&p).unwrap().len());
        let mut rd = ParquetRows::open(&p).unwrap();
        assert_eq!(rd.num_rows(), 25_000);
        assert_eq!(rd.num_row_groups(), 25_000usize.div_ceil(4096));
        let mut csv = Vec::new();
        let mut n = 0;
        while let Some(row) = rd.next_row().unwrap() {
            assert!(row.same(&Row::from_estimate(&es[n])), "row {n}");
            row.push_csv(&mut csv);
            n += 1;
        }
        assert_eq!(n, 25_000);
        let mut want = Vec::new();
        for e in &es {
            estimate_csv::push_row(&mut want, e);
        }
        assert_eq!(csv, want, "Parquet back to CSV gives the same bytes");
        let mut rd = ParquetRows::open(&p).unwrap();
        assert!(rd
            .last_row()
            .unwrap()
            .unwrap()
            .same(&Row::from_estimate(&es[24_999])));
        assert!(rd.next_row().unwrap().is_none());
    }

    #[test]
    fn byte_stream_split_reads_back_the_same() {
        let d = TempDir::new("pq-bss");
        let es = estimates(5_000, 15);
        let mut files = Vec::new();
        for (name, opts) in [
            ("plain", SinkOptions::default()),
            (
                "bss",
                SinkOptions {
                    parquet_encoding: crate::ParquetEncoding::ByteStreamSplit,
                    ..Default::default()
                },
            ),
        ] {
            let p = d.path(&format!("{name}.parquet"));
            let mut s = ParquetSink::create(&p, opts).unwrap();
            s.push_batch(&es).unwrap();
            Box::new(s).finish().unwrap();
            files.push(p);
        }
        let (mut a, mut b) = (
            ParquetRows::open(&files[0]).unwrap(),
            ParquetRows::open(&files[1]).unwrap(),
        );
        let mut n = 0;
        while let Some(x) = a.next_row().unwrap() {
            assert!(x.same(&b.next_row().unwrap().unwrap()));
            n += 1;
        }
        assert_eq!(n, 5_000);
        assert!(b.next_row().unwrap().is_none());
    }

    /// The encoder thread, alone or with column chunks encoded by several
    /// workers, writes the same file, byte for byte, as the inline writer, over many row groups (and a short last one), from
    /// estimates and from CSV rows; every encoding reads back the same rows.
    #[test]
    fn encoder_thread_writes_the_same_bytes() {
        let d = TempDir::new("pq-thread");
        let es = estimates(23_456, 21);
        let mut text = Vec::new();
        for e in &es[12_000..] {
            estimate_csv::push_row(&mut text, e);
        }
        for enc in [
            crate::ParquetEncoding::PerColumn,
            crate::ParquetEncoding::Plain,
            crate::ParquetEncoding::ByteStreamSplit,
            crate::ParquetEncoding::Fast,
        ] {
            for group in [1_000usize, 10_000] {
                let mut bytes = Vec::new();
                for (thread, workers) in [(false, 1), (true, 1), (true, 2), (true, 5)] {
                    let p = d.path(&format!("{enc:?}-{group}-{thread}-{workers}.parquet"));
                    let opts = SinkOptions {
                        row_group_rows: group,
                        parquet_encoding: enc,
                        parquet_encode_thread: thread,
                        parquet_encode_workers: workers,
                        ..Default::default()
                    };
                    let mut s: Box<dyn EstimateSink> =
                        Box::new(ParquetSink::create(&p, opts).unwrap());
                    s.push_batch(&es[..12_000]).unwrap();
                    assert!(s.flush().unwrap().pending_rows <= 2 * group as u64);
                    s.push_csv_rows(&text).unwrap();
                    let r = s.finish().unwrap();
                    assert_eq!(r.rows, 23_456);
                    let mut rd = ParquetRows::open(&p).unwrap();
                    assert_eq!(rd.num_row_groups(), 23_456usize.div_ceil(group));
                    let mut n = 0;
                    while let Some(row) = rd.next_row().unwrap() {
                        assert!(row.same(&Row::from_estimate(&es[n])), "{enc:?} row {n}");
                        n += 1;
                    }
                    assert_eq!(n, 23_456);
                    bytes.push(std::fs::read(&p).unwrap());
                }
                for (i, b) in bytes.iter().enumerate().skip(1) {
                    assert!(
                        bytes[0] == *b,
                        "{enc:?}: threaded file {i} and the inline one differ"
                    );
                }
            }
        }
    }

    /// `Fast` leaves exactly its noisy columns uncompressed, the others zstd.
    #[test]
    fn fast_leaves_the_noisy_columns_uncompressed() {
        let d = TempDir::new("pq-fast");
        let p = d.path("a.parquet");
        let opts = SinkOptions {
            parquet_encoding: crate::ParquetEncoding::Fast,
            ..Default::default()
        };
        let mut s = ParquetSink::create(&p, opts).unwrap();
        s.push_batch(&estimates(3_000, 5)).unwrap();
        Box::new(s).finish().unwrap();
        let r = SerializedFileReader::new(File::open(&p).unwrap()).unwrap();
        let rg = r.metadata().row_group(0);
        for (i, name) in COLUMNS.iter().enumerate() {
            let want = if UNCOMPRESSED_FAST_COLUMNS.contains(name) {
                Compression::UNCOMPRESSED
            } else {
                Compression::ZSTD(ZstdLevel::try_new(1).unwrap())
            };
            assert_eq!(rg.column(i).compression(), want, "{name}");
        }
    }

    #[test]
    fn a_dropped_threaded_sink_leaves_no_file() {
        let d = TempDir::new("pq-drop-thread");
        let p = d.path("a.parquet");
        let opts = SinkOptions {
            row_group_rows: 100,
            parquet_encode_thread: true,
            ..Default::default()
        };
        let mut s = ParquetSink::create(&p, opts).unwrap();
        s.push_batch(&estimates(1_234, 1)).unwrap();
        drop(s);
        assert_eq!(std::fs::read_dir(&d.0).unwrap().count(), 0);
    }

    #[test]
    fn a_dropped_sink_leaves_no_file() {
        let d = TempDir::new("pq-drop");
        let p = d.path("a.parquet");
        let mut s = ParquetSink::create(&p, SinkOptions::default()).unwrap();
        s.push(&estimates(1, 1)[0]).unwrap();
        drop(s);
        assert_eq!(std::fs::read_dir(&d.0).unwrap().count(), 0);
    }

    #[test]
    fn bad_csv_rows_are_refused() {
        let d = TempDir::new("pq-bad");
        let p = d.path("a.parquet");
        let mut s = ParquetSink::create(&p, SinkOptions::default()).unwrap();
        let err = s.push_csv_rows(b"1,2,3\n").unwrap_err();
        assert!(matches!(err, StoreError::BadRow { line: 1, .. }), "{err}");
        assert!(s.push_csv_rows(estimate_csv::HEADER.as_bytes()).is_err());
    }
}
