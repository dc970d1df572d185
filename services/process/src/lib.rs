//! What every station process shares, whatever its role: exit codes and
//! the configuration/runtime split the supervisor's restart policy reads,
//! the command-line plumbing of the roles' typed arguments ([`args`]), the
//! exact conversions between the layout payloads and the filter's types
//! ([`convert`]), the worker's checkpoint and calibration files that
//! acquisition and the publisher read too ([`checkpoint`]), atomic file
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
