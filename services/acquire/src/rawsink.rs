//! Writes a live source's raw recording (`incline_devices::rawrec`): every
//! block goes to the operating system as soon as it is made (a crash of
//! the process loses nothing already read), and the file is synced to disk
//! at least every [`SYNC_INTERVAL`] and at every disconnection and stop (a
//! power cut loses at most that much). A restarted acquisition appends a new
//! session to the same file; a torn last block from a crash is left in
//! place, where readers recognise it.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
pub use incline_devices::rawrec::BlockKind;
use incline_devices::rawrec::{encode_block, encode_session, SessionHeader};
use incline_ipc::monotonic_ns;

/// Longest time between two syncs of the file to disk.
pub const SYNC_INTERVAL: Duration = Duration::from_secs(1);

/// An open raw recording.
pub struct RawSink {
    path: PathBuf,
    file: File,
    buf: Vec<u8>,
    last_sync: Instant,
    dirty: bool,
}

fn unix_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
        .unwrap_or(0)
}

impl RawSink {
    /// Opens (creates, or appends to) the recording at `path`.
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("opening raw recording {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            buf: Vec::with_capacity(4096),
            last_sync: Instant::now(),
            dirty: false,
        })
    }

    /// Starts a session (at every connection): what a later decoder needs
    /// to read the bytes without the station file.
    pub fn session(
        &mut self,
        protocol: &str,
        settings_toml: &str,
        sensor: &str,
        source: &str,
        hid_descriptor: Option<&[u8]>,
        continues: Option<incline_devices::timeline::TimelineState>,
    ) -> anyhow::Result<()> {
        let mut h = SessionHeader::new(protocol);
        h.continues = continues;
        h.settings_toml = settings_toml.to_string();
        h.sensor = sensor.to_string();
        h.source = source.to_string();
        h.hid_descriptor = hid_descriptor.map(<[u8]>::to_vec);
        self.buf.clear();
        encode_session(&h, monotonic_ns(), unix_ns(), &mut self.buf);
        self.write_buf()
    }

    /// Appends one block; `host_ns` is the host monotonic time of the event
    /// (for bytes read: when they were read), the wall clock is now.
    pub fn block(&mut self, kind: BlockKind, host_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        self.buf.clear();
        encode_block(kind, host_ns, unix_ns(), data, &mut self.buf);
        self.write_buf()?;
        if self.last_sync.elapsed() >= SYNC_INTERVAL {
            self.sync()?;
        }
        Ok(())
    }

    fn write_buf(&mut self) -> anyhow::Result<()> {
        self.file
            .write_all(&self.buf)
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.dirty = true;
        Ok(())
    }

    /// Syncs what was written to disk.
    pub fn sync(&mut self) -> anyhow::Result<()> {
        self.last_sync = Instant::now();
        if self.dirty {
            self.file
                .sync_data()
                .with_context(|| format!("syncing {}", self.path.display()))?;
            self.dirty = false;
        }
        Ok(())
    }
}
