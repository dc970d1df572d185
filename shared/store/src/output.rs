//! An append-only file that never keeps a torn write: each append is one
//! `write_all`, and when it fails the file is cut back to the end of the
//! last complete one, so a later append (after the disk has space again)
//! continues from a clean line or frame boundary.

use crate::StoreError;
use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// A journal file and the length of its last complete append.
#[derive(Debug)]
pub(crate) struct AppendFile {
    pub(crate) path: PathBuf,
    file: File,
    /// Length of the file after the last successful append.
    committed: u64,
    /// Bytes written by this process.
    pub(crate) written: u64,
    /// A failed append could not be undone.
    broken: bool,
}

impl AppendFile {
    /// Takes over `file` (in append mode or not) and positions at its end.
    pub(crate) fn new(mut file: File, path: &Path) -> Result<Self, StoreError> {
        let committed = file
            .seek(SeekFrom::End(0))
            .map_err(|e| StoreError::io(path, "seeking to the end", e))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            committed,
            written: 0,
            broken: false,
        })
    }

    /// Appends `bytes` holding `rows` rows; on failure, those rows are
    /// reported lost and the file is back at its previous length.
    pub(crate) fn append(&mut self, bytes: &[u8], rows: u64) -> Result<(), StoreError> {
        if self.broken {
            return Err(StoreError::Broken {
                path: self.path.clone(),
                rows_lost: rows,
            });
        }
        match self.file.write_all(bytes) {
            Ok(()) => {
                self.committed += bytes.len() as u64;
                self.written += bytes.len() as u64;
                Ok(())
            }
            Err(source) => {
                let undone = self
                    .file
                    .set_len(self.committed)
                    .and_then(|()| self.file.seek(SeekFrom::Start(self.committed)));
                if undone.is_err() {
                    self.broken = true;
                }
                Err(StoreError::Write {
                    path: self.path.clone(),
                    rows_lost: rows,
                    source,
                })
            }
        }
    }

    /// The file's data to the device.
    pub(crate) fn sync(&mut self) -> Result<(), StoreError> {
        self.file
            .sync_data()
            .map_err(|e| StoreError::io(&self.path, "syncing", e))
    }
}
