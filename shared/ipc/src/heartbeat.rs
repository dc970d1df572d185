//! Liveness: a heartbeat only a process's running loop can give, read by
//! its supervisor.
//!
//! Why: a process that is stopped (SIGSTOP), deadlocked or stuck in a
//! callback still exists, so `waitpid` says nothing about it. Each station
//! process is given a file by its supervisor ([`HEARTBEAT_ENV`]); its loops
//! call [`beat`] on every wake-up (the [`crate::EventLoop`] does so itself
//! and, with a heartbeat file, wakes at least every [`BEAT_INTERVAL`] even
//! when nothing arrives; other loops, such as acquisition's read and pacing
//! loops, call [`beat`] and [`sleep_beating`]). A beat writes the host's
//! `CLOCK_MONOTONIC` time, at most every [`WRITE_INTERVAL`], into the file;
//! the supervisor compares it with its own clock ([`read`]). A thread that
//! is not the process's loop (the /metrics server) must not beat: it would
//! vouch for a loop that is stuck.
//!
//! The file holds the stamp twice (16 bytes, little-endian); a reader that
//! sees two different halves caught a write half-way and ignores it.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;
use std::time::Duration;

use crate::clock::monotonic_ns;

/// Environment variable that names a process's heartbeat file (set by the
/// supervisor for each child; without it [`beat`] does nothing).
pub const HEARTBEAT_ENV: &str = "INCLINE_HEARTBEAT_FILE";

/// The longest a healthy loop goes without a beat while it waits: an
/// [`crate::EventLoop`] with a heartbeat file wakes at least this often.
pub const BEAT_INTERVAL: Duration = Duration::from_millis(500);

/// Beats closer together than this are not written (one `pwrite` per
/// interval at most, however busy the loop).
pub const WRITE_INTERVAL: Duration = Duration::from_millis(100);

static FILE: OnceLock<Option<File>> = OnceLock::new();
static LAST_WRITE_NS: AtomicU64 = AtomicU64::new(0);

fn file() -> Option<&'static File> {
    FILE.get_or_init(|| {
        let path = std::env::var_os(HEARTBEAT_ENV)?;
        if path.is_empty() {
            return None;
        }
        match std::fs::OpenOptions::new().write(true).open(&path) {
            Ok(f) => Some(f),
            Err(e) => {
                tracing::warn!(path = ?path, error = %e, "cannot open the heartbeat file: no liveness reports");
                None
            }
        }
    })
    .as_ref()
}

/// True when this process reports liveness (its supervisor gave it a
/// heartbeat file).
pub fn enabled() -> bool {
    file().is_some()
}

/// Says "the loop is running": cheap (a clock read) unless a write is due.
pub fn beat() {
    let Some(f) = file() else {
        return;
    };
    let now = monotonic_ns();
    let last = LAST_WRITE_NS.load(Ordering::Relaxed);
    if now.saturating_sub(last) < WRITE_INTERVAL.as_nanos() as u64 {
        return;
    }
    LAST_WRITE_NS.store(now, Ordering::Relaxed);
    let mut buf = [0u8; 16];
    buf[..8].copy_from_slice(&now.to_le_bytes());
    buf[8..].copy_from_slice(&now.to_le_bytes());
    // A failed write costs a liveness report, never the process's work.
    let _ = f.write_at(&buf, 0);
}

/// Sleeps `d` in steps of at most [`BEAT_INTERVAL`], beating before each:
/// for a loop that paces itself with sleeps (a replay at N x real time
/// across a long pause in its recording).
pub fn sleep_beating(d: Duration) {
    let mut left = d;
    while !left.is_zero() {
        beat();
        let step = left.min(BEAT_INTERVAL);
        std::thread::sleep(step);
        left -= step;
    }
    beat();
}

/// Creates (or empties) a heartbeat file before its process starts: "no
/// beat yet".
pub fn reset(path: &Path) -> std::io::Result<()> {
    let f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(path)?;
    f.write_all_at(&[0u8; 16], 0)
}

/// The last beat in `path` (`CLOCK_MONOTONIC` ns, comparable with
/// [`monotonic_ns`]); `None` when there was none yet, or the read caught a
/// write half-way (read again later).
pub fn read(path: &Path) -> std::io::Result<Option<u64>> {
    read_file(&File::open(path)?)
}

/// [`read`] from the heartbeat file held open (the supervisor reads every
/// child's every 50 ms: opening the file each time was most of it).
pub fn read_file(f: &File) -> std::io::Result<Option<u64>> {
    let mut buf = [0u8; 16];
    let n = f.read_at(&mut buf, 0)?;
    if n < 16 {
        return Ok(None);
    }
    let mut a = [0u8; 8];
    let mut b = [0u8; 8];
    a.copy_from_slice(&buf[..8]);
    b.copy_from_slice(&buf[8..]);
    let (a, b) = (u64::from_le_bytes(a), u64::from_le_bytes(b));
    Ok((a == b && a != 0).then_some(a))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reset_then_read_is_no_beat_and_torn_stamps_are_ignored() {
        let dir = std::env::temp_dir().join(format!("incline-hb-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = dir.join("hb");
        reset(&p).expect("reset");
        assert_eq!(read(&p).expect("read"), None);
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&p)
            .expect("open");
        let t = monotonic_ns();
        let mut buf = [0u8; 16];
        buf[..8].copy_from_slice(&t.to_le_bytes());
        f.write_all_at(&buf[..8], 0).expect("half");
        assert_eq!(read(&p).expect("read"), None, "half a stamp");
        buf[8..].copy_from_slice(&t.to_le_bytes());
        f.write_all_at(&buf, 0).expect("whole");
        assert_eq!(read(&p).expect("read"), Some(t));
        assert!(read(&dir.join("missing")).is_err());
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
