//! Where a file acquisition is, so that a restart continues there
//! (`state_dir/sources/<sensor>.json`).
//!
//! A sensor's stream is its files' samples in order; `RawSample.seq` is a
//! sample's index in that stream, so a restarted acquisition continues the
//! numbering where it left off and downstream (which drops samples whose
//! seq is not after the last it processed) sees no duplicate. Per file the
//! position keeps the file's identity (path, length, modification time, a
//! CRC-32 of its first 64 KiB): a file whose identity changed is started
//! over (its samples then follow the stream's last seq), with a warning.
//!
//! The position is written atomically ([`incline_process::replace_file`]) at most
//! every second and at the end, and always names the next sample after the
//! last one *published*: resuming there can only repeat what downstream
//! drops, never skip a sample.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use anyhow::Context;
use serde::{Deserialize, Serialize};

/// Bytes of a file's head that its identity hashes.
pub const HEAD_BYTES: u64 = 64 * 1024;

/// A file's identity: a change in any field means another file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileIdentity {
    /// Absolute path (as given).
    pub path: PathBuf,
    /// Length, bytes.
    pub len: u64,
    /// Modification time, ns since 1970 (0 when the file system has none).
    pub mtime_ns: u64,
    /// CRC-32 of the first [`HEAD_BYTES`] bytes, hex.
    pub head_crc32: String,
}

impl FileIdentity {
    /// The identity of the file at `path` now.
    pub fn of(path: &Path) -> anyhow::Result<Self> {
        let meta =
            std::fs::metadata(path).with_context(|| format!("reading {}", path.display()))?;
        let mtime_ns = meta
            .modified()
            .ok()
            .and_then(|m| m.duration_since(UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos() as u64);
        let mut head = Vec::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(HEAD_BYTES).read_to_end(&mut head))
            .with_context(|| format!("reading {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            len: meta.len(),
            mtime_ns,
            head_crc32: format!("{:08x}", incline_devices::rawrec::crc32(&head)),
        })
    }

    /// What differs from `other`, for the message (`None`: the same file).
    pub fn differs(&self, other: &FileIdentity) -> Option<String> {
        let mut d = Vec::new();
        if self.len != other.len {
            d.push(format!("length {} -> {}", other.len, self.len));
        }
        if self.mtime_ns != other.mtime_ns {
            d.push("modification time".to_string());
        }
        if self.head_crc32 != other.head_crc32 {
            d.push("content of its head".to_string());
        }
        (!d.is_empty()).then(|| d.join(", "))
    }
}

/// Where reading a file stands.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FilePosition {
    /// Which file.
    pub identity: FileIdentity,
    /// Stream seq of the file's first sample.
    pub first_seq: u64,
    /// Samples of the file published (the next one's index in the file).
    pub next_index: u64,
    /// Every sample of the file was published.
    pub complete: bool,
    /// CSV: a row start at or before `next_index` to seek to (index,
    /// byte offset, lines before it); absent for other formats.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seek: Option<[u64; 3]>,
}

impl FilePosition {
    /// Moves the position back to stream seq `cap` when it is further on
    /// (a worker's checkpoint behind the recorded position: the worker
    /// needs the samples after its checkpoint again). Returns how many
    /// samples it went back. A file read to its end stays so (its worker
    /// checkpointed at the end of the stream).
    pub fn cap_at(&mut self, cap: Option<u64>) -> u64 {
        let Some(cap) = cap else {
            return 0;
        };
        if self.complete || cap < self.first_seq {
            return 0;
        }
        let index = cap - self.first_seq;
        if index >= self.next_index {
            return 0;
        }
        let back = self.next_index - index;
        self.next_index = index;
        back
    }
}

/// A sensor's recorded position.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SourcePosition {
    /// Format version (1).
    pub version: u32,
    /// The sensor.
    pub sensor: String,
    /// Seq of the next sample the stream will publish.
    pub next_seq: u64,
    /// The files read, in stream order.
    pub files: Vec<FilePosition>,
}

impl SourcePosition {
    /// A stream that has not started.
    pub fn new(sensor: &str) -> Self {
        Self {
            version: 1,
            sensor: sensor.to_string(),
            next_seq: 0,
            files: Vec::new(),
        }
    }

    /// Reads a position file; `Ok(None)` when there is none. A file that
    /// does not parse is an error naming it (it is not silently replaced:
    /// the operator decides, e.g. with `--fresh`).
    pub fn load(path: &Path) -> anyhow::Result<Option<Self>> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let p: Self = serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: not a source position file (remove it, or start with --fresh)",
                path.display()
            )
        })?;
        Ok(Some(p))
    }

    /// Writes it atomically (synced: it is what a restart trusts).
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let text = serde_json::to_string_pretty(self).context("encoding the source position")?;
        incline_process::replace_state_file(path, text.as_bytes())
    }

    /// Where to start `path` whose identity is `id` now: the file's entry
    /// (continued, or started over after the stream's last seq when the
    /// identity changed, with the reason) or a new entry at the end.
    pub fn plan(&mut self, id: FileIdentity) -> (usize, Option<String>) {
        if let Some(i) = self.files.iter().position(|f| f.identity.path == id.path) {
            let f = &mut self.files[i];
            if let Some(why) = id.differs(&f.identity) {
                let msg = format!(
                    "{} changed since its recorded position ({why}): reading it from its start",
                    id.path.display()
                );
                *f = FilePosition {
                    identity: id,
                    first_seq: self.next_seq,
                    next_index: 0,
                    complete: false,
                    seek: None,
                };
                return (i, Some(msg));
            }
            return (i, None);
        }
        self.files.push(FilePosition {
            identity: id,
            first_seq: self.next_seq,
            next_index: 0,
            complete: false,
            seek: None,
        });
        (self.files.len() - 1, None)
    }
}

/// How often a resumable source writes its position at most.
pub const POSITION_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// A resumable source writes its position after this many samples too, even
/// within [`POSITION_EVERY`]: at full speed a second is 100-200 k samples,
/// and a restarted acquisition resends everything after its position. A
/// worker takes a sample for a resend only within
/// `incline_worker::RESEND_WINDOW` of what it filtered last; one second
/// behind (115,391 samples, measured) it took them for a new sequence,
/// filtered them twice, and every later estimate differed from the offline
/// filter's (within tolerance, but not the same).
pub const POSITION_EVERY_SAMPLES: u64 = 1 << 14;

/// A resumable source's position as it publishes: one entry of a
/// [`SourcePosition`], written to its file at most every
/// [`POSITION_EVERY`] unless flushed. The file and simulated transports
/// both keep theirs through it.
#[derive(Debug)]
pub struct PositionKeeper {
    /// The position file.
    pub file: PathBuf,
    /// The positions of the sensor's sources.
    pub pos: SourcePosition,
    /// This source's entry.
    pub entry: usize,
    last_write: Option<std::time::Instant>,
    /// The `next_seq` last written.
    last_written_seq: u64,
    /// Writes the positions between flushes off the publishing loop (one
    /// at a time: the file is at most one position behind, within
    /// `incline_worker::RESEND_WINDOW`); `None`: written in place.
    saver: Option<incline_process::save_thread::SaveThread<SourcePosition>>,
}

impl PositionKeeper {
    /// Keeps entry `entry` of `pos` in `file`.
    pub fn new(file: &Path, pos: SourcePosition, entry: usize) -> Self {
        let path = file.to_path_buf();
        let saver = incline_process::save_thread::SaveThread::start(
            "position",
            move |p: &SourcePosition| {
                if let Err(e) = p.save(&path) {
                    tracing::warn!(file = %path.display(), error = %format!("{e:#}"), "source position not written");
                }
            },
        )
        .map_err(|e| tracing::warn!(error = %e, "no position thread: positions are written in place"))
        .ok();
        Self {
            file: file.to_path_buf(),
            last_written_seq: pos.next_seq,
            pos,
            entry,
            last_write: None,
            saver,
        }
    }

    /// Waits until every position recorded is in the file.
    pub fn wait_written(&self) {
        if let Some(s) = &self.saver {
            s.wait_idle();
        }
    }

    /// Every sample before seq `next_seq` is published: record it (now if
    /// `flush`, else at most every [`POSITION_EVERY`] or every
    /// [`POSITION_EVERY_SAMPLES`], whichever comes first). `complete` says,
    /// from the entry's index, whether the source is published to its end;
    /// `seek` where a reader may seek to for that index.
    pub fn record(
        &mut self,
        next_seq: u64,
        flush: bool,
        complete: impl FnOnce(u64) -> bool,
        seek: impl FnOnce(u64) -> Option<[u64; 3]>,
    ) {
        if !flush
            && next_seq.saturating_sub(self.last_written_seq) < POSITION_EVERY_SAMPLES
            && self
                .last_write
                .is_some_and(|w| w.elapsed() < POSITION_EVERY)
        {
            return;
        }
        let Some(f) = self.pos.files.get_mut(self.entry) else {
            return;
        };
        let index = next_seq.saturating_sub(f.first_seq);
        f.next_index = index;
        f.complete = complete(index);
        f.seek = seek(index);
        self.pos.next_seq = next_seq;
        self.last_write = Some(std::time::Instant::now());
        self.last_written_seq = next_seq;
        // Between flushes on the position thread (the publishing loop
        // does not wait for the disk); a flush (a stop, the end) is in
        // the file, after any position before it, when this returns.
        if let (Some(s), false) = (&self.saver, flush) {
            s.submit(self.pos.clone());
            return;
        }
        self.wait_written();
        if let Err(e) = self.pos.save(&self.file) {
            tracing::warn!(file = %self.file.display(), error = %format!("{e:#}"), "source position not written");
        }
    }
}

/// The position file of `sensor` in `state_dir`.
pub fn path_in(state_dir: &Path, sensor: &str) -> PathBuf {
    state_dir.join("sources").join(format!("{sensor}.json"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(len: u64, crc: &str) -> FileIdentity {
        FileIdentity {
            path: "/data/a.csv".into(),
            len,
            mtime_ns: 7,
            head_crc32: crc.into(),
        }
    }

    #[test]
    fn the_position_is_written_every_second_or_every_block_of_samples() {
        let dir = std::env::temp_dir().join(format!("incline-pos-{}", std::process::id()));
        let file = dir.join("s.json");
        let mut p = SourcePosition::new("s");
        p.plan(id(100, "aa"));
        let mut k = PositionKeeper::new(&file, p, 0);
        let saved = |f: &Path| SourcePosition::load(f).unwrap().map(|p| p.next_seq);
        // The first record is written; within the second, a few more
        // samples are not; a block of them is, at once.
        k.record(10, false, |_| false, |_| None);
        k.wait_written();
        assert_eq!(saved(&file), Some(10));
        k.record(10 + POSITION_EVERY_SAMPLES - 1, false, |_| false, |_| None);
        k.wait_written();
        assert_eq!(saved(&file), Some(10));
        k.record(10 + POSITION_EVERY_SAMPLES, false, |_| false, |_| None);
        k.wait_written();
        assert_eq!(saved(&file), Some(10 + POSITION_EVERY_SAMPLES));
        // A flush is in the file when it returns.
        k.record(11 + POSITION_EVERY_SAMPLES, true, |_| false, |_| None);
        assert_eq!(saved(&file), Some(11 + POSITION_EVERY_SAMPLES));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_known_file_continues_a_changed_one_starts_over_after_the_stream() {
        let mut p = SourcePosition::new("s");
        let (i, why) = p.plan(id(100, "aa"));
        assert_eq!((i, why), (0, None));
        p.files[0].next_index = 40;
        p.next_seq = 40;
        // The same file: continue at 40.
        let (i, why) = p.plan(id(100, "aa"));
        assert_eq!((i, why), (0, None));
        assert_eq!(p.files[0].next_index, 40);
        assert_eq!(p.files[0].first_seq, 0);
        // Rewritten: from its start, numbered after the stream's last seq.
        let (i, why) = p.plan(id(120, "bb"));
        assert_eq!(i, 0);
        let why = why.expect("changed");
        assert!(
            why.contains("length 100 -> 120") && why.contains("head"),
            "{why}"
        );
        assert_eq!(p.files[0].next_index, 0);
        assert_eq!(p.files[0].first_seq, 40);
    }

    #[test]
    fn saves_and_loads_atomically_and_names_a_bad_file() {
        let dir = std::env::temp_dir().join(format!("incline-pos-{}", std::process::id()));
        let path = path_in(&dir, "trunk-src");
        assert_eq!(SourcePosition::load(&path).expect("none"), None);
        let mut p = SourcePosition::new("trunk-src");
        p.plan(id(5, "cc"));
        p.files[0].seek = Some([3, 100, 4]);
        p.save(&path).expect("save");
        assert_eq!(SourcePosition::load(&path).expect("load"), Some(p));
        std::fs::write(&path, "{").expect("write");
        let e = SourcePosition::load(&path).expect_err("bad");
        assert!(format!("{e:#}").contains("trunk-src.json"), "{e:#}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
