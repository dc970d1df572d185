//! What every station process shares, whatever its role: exit codes and
//! the configuration/runtime split the supervisor's restart policy reads,
//! the command-line plumbing of the roles' typed arguments ([`args`]), the
//! exact conversions between the layout payloads and the filter's types
//! ([`convert`]), the worker's checkpoint and calibration files that
//! acquisition and the publisher read too ([`checkpoint`]), which device a
//! live sensor's samples come from ([`device_file`]), atomic file
//! replacement and the startup handshake.
//!
//! The roles, one crate each, in data-flow order: incline-acquire (a
//! sensor's transport onto its raw stream), incline-worker (one segment's
//! filter), incline-publisher (the recording and /metrics),
//! incline-supervisor (the station file and the process policy). This crate
//! depends on none of them.
//!
//! Exit codes of every process (read by the supervisor's restart policy):
//! [`EXIT_OK`] 0 clean, [`EXIT_CONFIG`] 1 configuration, [`EXIT_RUNTIME`] 2
//! runtime failure.
#![warn(missing_docs)]

pub mod args;
pub mod checkpoint;
pub mod convert;
pub mod device_file;
pub mod save_thread;

pub use args::{
    check_round_trip, finish, parse_or_exit, run_process, to_argv, ArgvError, FATAL_FILE_ENV,
};

/// The temporary file [`replace_file`] writes beside `path`: its name with
/// `.tmp` appended.
pub fn tmp_path(path: &std::path::Path) -> std::path::PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Replaces the file at `path` with `bytes` so that a reader (or a crash)
/// sees the old content or the new, never half of it: writes a temporary
/// file beside it, with `sync` flushes that to disk, and renames it over
/// `path`.
pub fn replace_file(path: &std::path::Path, bytes: &[u8], sync: bool) -> anyhow::Result<()> {
    use anyhow::Context;
    use std::io::Write;
    let tmp = tmp_path(path);
    {
        let mut f =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(bytes)
            .and_then(|()| if sync { f.sync_all() } else { Ok(()) })
            .with_context(|| format!("writing {}", tmp.display()))?;
    }
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    Ok(())
}

/// [`replace_file`] for a state file that is rewritten often and read only
/// when its writer is not running (a worker's checkpoint, a source's
/// position): the same all-or-nothing replacement, synced, but by swapping
/// the names of the file and its spare ([`tmp_path`]) in one step
/// (`renameat2(RENAME_EXCHANGE)`) after writing the spare in place.
///
/// Why: a rename over `path` frees the old file's inode and the next write
/// allocates a new one, and on ext4 allocating an inode scans the recently
/// deleted ones. A replay at full speed rewrites a few hundred state files
/// a second, and that churn was 12 % of the whole station's CPU (perf, 8
/// sensors at `--speed max`). With the swap the same two inodes take
/// turns: the spare keeps the previous content until the next write
/// overwrites it. A reader that opened the old file just before a swap
/// and is still reading it at the next write would see that overwrite:
/// files read while they are rewritten take [`replace_file`]; the
/// checkpoint reader (acquisition reads a running worker's checkpoint
/// when it restarts alone) reads again once when what it read does not
/// parse. Where the filesystem cannot swap (or on the first write, when
/// `path` does not exist yet) it is a plain rename.
pub fn replace_state_file(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    use anyhow::Context;
    use rustix::fs::{renameat_with, RenameFlags, CWD};
    use rustix::io::Errno;
    use std::io::{Seek, Write};
    let tmp = tmp_path(path);
    {
        // Not truncated first: the new content overwrites the old in place
        // and the length is set after (a torn spare is never read).
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(false)
            .open(&tmp)
            .with_context(|| format!("creating {}", tmp.display()))?;
        f.rewind()
            .and_then(|_| f.write_all(bytes))
            .and_then(|()| f.set_len(bytes.len() as u64))
            .and_then(|()| f.sync_all())
            .with_context(|| format!("writing {}", tmp.display()))?;
    }
    match renameat_with(CWD, &tmp, CWD, path, RenameFlags::EXCHANGE) {
        Ok(()) => return Ok(()),
        // `path` does not exist yet, or the filesystem cannot swap.
        Err(Errno::NOENT | Errno::INVAL | Errno::NOSYS | Errno::OPNOTSUPP) => {}
        Err(e) => {
            return Err(std::io::Error::from(e))
                .with_context(|| format!("swapping {} and {}", tmp.display(), path.display()))
        }
    }
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    Ok(())
}

/// Exit code: the process finished cleanly (end of stream, SIGTERM).
pub const EXIT_OK: i32 = 0;
/// Exit code: the configuration (arguments, station environment, params
/// file, input file) is unusable; restarting will not help.
pub const EXIT_CONFIG: i32 = 1;
/// Exit code: a runtime failure (shared memory, I/O); a restart may help.
pub const EXIT_RUNTIME: i32 = 2;

/// Marks an error as a configuration error (exit code [`EXIT_CONFIG`]);
/// every other error of a `run` is a runtime error ([`EXIT_RUNTIME`]).
#[derive(Debug)]
pub struct ConfigError(pub anyhow::Error);

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "configuration: {:#}", self.0)
    }
}

impl std::error::Error for ConfigError {}

/// Wraps any error as a [`ConfigError`].
pub fn config_err(e: impl Into<anyhow::Error>) -> anyhow::Error {
    anyhow::Error::new(ConfigError(e.into()))
}

/// The exit code for the result of a `run`, after logging the error (an
/// ERROR event: the process's subscriber, [`incline_telemetry::log::init`], is
/// installed first).
pub fn exit_code(result: &anyhow::Result<()>) -> i32 {
    match result {
        Ok(()) => EXIT_OK,
        Err(e) => {
            tracing::error!("{e:#}");
            if e.downcast_ref::<ConfigError>().is_some() {
                EXIT_CONFIG
            } else {
                EXIT_RUNTIME
            }
        }
    }
}

/// The station this process belongs to, from the environment the supervisor
/// (or a test) set ([`incline_ipc::PREFIX_ENV`]); a configuration error when
/// missing.
pub fn station_from_env() -> anyhow::Result<incline_ipc::Station> {
    incline_ipc::Station::from_env().map_err(config_err)
}

/// Waits until the data service of `T`'s stream for `key` has at least `n`
/// subscribers, or `timeout` passes (returns whether it got them).
///
/// Why: raw samples have no history, so a sample published before the
/// worker subscribed is gone; startup (a one-time handshake, not the data
/// path) therefore waits for the consumer. iceoryx2 emits no event when a
/// subscriber connects, so this checks the service's dynamic config every
/// 5 ms. Ends early on SIGINT/SIGTERM (returns false).
pub fn wait_for_subscribers<T: incline_ipc::StreamPayload>(
    node: &incline_ipc::IpcNode,
    key: &str,
    n: usize,
    timeout: std::time::Duration,
) -> anyhow::Result<bool> {
    use iceoryx2::prelude::{PortFactory, ServiceName};
    let names = incline_layout::services::service_names(T::STREAM, key).map_err(config_err)?;
    let name = ServiceName::new(&names.data)
        .map_err(|e| config_err(anyhow::anyhow!("service name {:?}: {e:?}", names.data)))?;
    let start = std::time::Instant::now();
    loop {
        if incline_ipc::termination_requested() {
            return Ok(false);
        }
        // The service may not exist yet (its consumer has not started).
        if let Ok(service) = node
            .service_builder(&name)
            .publish_subscribe::<[T]>()
            .open()
        {
            if service.dynamic_config().number_of_subscribers() >= n {
                return Ok(true);
            }
        }
        if start.elapsed() >= timeout {
            return Ok(false);
        }
        // Waiting is not hanging (the supervisor's liveness check).
        incline_ipc::heartbeat::beat();
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

#[cfg(test)]
mod replace_tests {
    use super::*;

    #[test]
    fn a_state_file_swapped_in_is_whole_and_its_spare_holds_the_one_before() {
        let dir = std::env::temp_dir().join(format!("incline-replace-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("s.json");
        let spare = tmp_path(&path);
        let read = |p: &std::path::Path| std::fs::read(p).expect("read");
        // First write: nothing to swap with, renamed in, no spare.
        replace_state_file(&path, b"first, the longest of them").expect("first");
        assert_eq!(read(&path), b"first, the longest of them");
        assert!(!spare.exists());
        // Then the two names take turns; shorter content leaves no tail.
        replace_state_file(&path, b"second").expect("second");
        assert_eq!(read(&path), b"second");
        assert_eq!(read(&spare), b"first, the longest of them");
        replace_state_file(&path, b"third!!").expect("third");
        assert_eq!(read(&path), b"third!!");
        assert_eq!(read(&spare), b"second");
        // The same two inodes, not new ones.
        use std::os::unix::fs::MetadataExt;
        let inodes = |()| {
            let mut v = [
                std::fs::metadata(&path).expect("meta").ino(),
                std::fs::metadata(&spare).expect("meta").ino(),
            ];
            v.sort_unstable();
            v
        };
        let before = inodes(());
        replace_state_file(&path, b"fourth").expect("fourth");
        assert_eq!(inodes(()), before);
        // A torn spare (a crash while it was written) is overwritten whole.
        std::fs::write(&spare, b"torn garbage that is longer than the rest").expect("tear");
        replace_state_file(&path, b"fifth").expect("fifth");
        assert_eq!(read(&path), b"fifth");
        assert_eq!(read(&spare), b"fourth");
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
