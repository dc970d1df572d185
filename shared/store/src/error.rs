//! The errors of this crate: every one names the file and says what was
//! lost, so a caller can count rows it could not write and go on.

use std::path::PathBuf;

/// A file name whose extension is not a recording format.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The name ends in none of the known extensions.
    #[error("{path}: unknown recording format; the name must end in .csv, .csv.zst or .parquet", path = path.display())]
    UnknownExtension {
        /// The path as given.
        path: PathBuf,
    },
}

/// Errors of the sinks, readers and the conversion.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The path's extension names no format.
    #[error(transparent)]
    Format(#[from] FormatError),

    /// Opening, reading, seeking, cutting, syncing or renaming a file failed.
    #[error("{path}: {op}: {source}", path = path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done ("opening", "reading the tail", ...).
        op: &'static str,
        /// The OS error.
        source: std::io::Error,
    },

    /// Writing buffered rows failed (full disk, I/O error). Those rows are
    /// lost and counted here; the file was cut back to its last complete
    /// line or frame, so the sink can be used again (later rows follow the
    /// last good one).
    #[error("{path}: writing failed, {rows_lost} rows lost: {source}", path = path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Rows that were accepted but are not in the file.
        rows_lost: u64,
        /// The OS error.
        source: std::io::Error,
    },

    /// A failed write could not be undone (the cut back failed too): the
    /// file may end in a torn line or frame. Nothing more is written through
    /// this sink; reopen the file with `open_append`, which cuts the tail.
    #[error("{path}: an earlier write failed and could not be undone; reopen the file to continue it", path = path.display())]
    Broken {
        /// The file.
        path: PathBuf,
        /// Rows refused by this call.
        rows_lost: u64,
    },

    /// Parquet encoding or decoding failed.
    #[error("{path}: parquet: {source}", path = path.display())]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The parquet crate's error.
        source: parquet::errors::ParquetError,
    },

    /// Bytes given as estimate rows, or read from a journal, are not rows of
    /// the estimate format (17 numeric fields, complete lines).
    #[error("{path}: line {line}: not an estimate row: {reason}", path = path.display())]
    BadRow {
        /// The file (or the sink's file for `push_csv_rows`).
        path: PathBuf,
        /// 1-based line number within the journal, or within the call.
        line: u64,
        /// What is wrong.
        reason: String,
    },

    /// A journal's first line is not `estimate_csv::HEADER`.
    #[error("{path}: the first line is not the estimate header: {found:?}", path = path.display())]
    BadHeader {
        /// The file.
        path: PathBuf,
        /// The first line found (at most 200 bytes).
        found: String,
    },

    /// Undecodable bytes that are not a torn tail: too many to be the last
    /// frame of a crash, so cutting them could lose data. Nothing was cut.
    #[error("{path}: {bytes} undecodable bytes from offset {offset} ({reason}); too many for a torn last frame, refusing to cut them", path = path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Offset of the first undecodable byte (a frame start).
        offset: u64,
        /// Bytes from there to the end of the file.
        bytes: u64,
        /// The decoder's complaint.
        reason: String,
    },

    /// A zstd frame decompresses to more than the reader's bound.
    #[error("{path}: the zstd frame at offset {offset} decompresses to more than {limit} bytes", path = path.display())]
    FrameTooLarge {
        /// The file.
        path: PathBuf,
        /// Offset of the frame.
        offset: u64,
        /// The bound, bytes.
        limit: usize,
    },

    /// The format cannot be continued (Parquet is written once).
    #[error("{path}: a Parquet file cannot be appended to; record into a .csv or .csv.zst journal and convert it", path = path.display())]
    NotAppendable {
        /// The file.
        path: PathBuf,
    },

    /// A conversion's read-back does not match the journal; the journal is
    /// untouched and no target file was left.
    #[error("{path}: verification failed: {what}", path = path.display())]
    Mismatch {
        /// The Parquet file that was checked.
        path: PathBuf,
        /// What differed.
        what: String,
    },
}

impl StoreError {
    /// Rows this error says were lost (0 for errors that lose none).
    pub fn rows_lost(&self) -> u64 {
        match self {
            StoreError::Write { rows_lost, .. } | StoreError::Broken { rows_lost, .. } => {
                *rows_lost
            }
            _ => 0,
        }
    }

    /// The same error, counting `more` rows lost besides.
    pub(crate) fn with_more_lost(mut self, more: u64) -> Self {
        match &mut self {
            StoreError::Write { rows_lost, .. } | StoreError::Broken { rows_lost, .. } => {
                *rows_lost += more
            }
            _ => {}
        }
        self
    }

    pub(crate) fn io(path: &std::path::Path, op: &'static str, source: std::io::Error) -> Self {
        StoreError::Io {
            path: path.to_path_buf(),
            op,
            source,
        }
    }

    pub(crate) fn parquet(path: &std::path::Path, source: parquet::errors::ParquetError) -> Self {
        StoreError::Parquet {
            path: path.to_path_buf(),
            source,
        }
    }
}
