//! The monitoring station's processes as libraries: each binary's `main`
//! parses its arguments ([`cli`]) and calls one `cli::run_*(..)` here, so
//! tests, the standalone binaries and the `incline` binary's subcommands run
//! the same code.
//!
//! * [`cli`]: the processes' command lines ([`cli::AcquireArgs`],
//!   [`cli::WorkerArgs`], [`cli::PublisherArgs`]) and `run_*` returning the
//!   exit code.
//! * [`acquire`]: a [`acquire::Transport`] (here: a recording file) decoded
//!   into `RawSample`s and published on `incline/v2/raw/<sensor>`.
//! * [`worker`]: one segment's Kalman filter between the raw and the
//!   estimate stream, with calibration checkpoints.
//! * [`recorder`]: the publisher's recording: every segment's estimates into
//!   its recording, byte-identical to `incline estimate`, nothing lost
//!   without a gap record and a count, and the station's Prometheus metrics.
//! * [`recording`]: the recording's files (rotation per UTC day or hour,
//!   zstd frames, retention), the cursor that makes restarts exact, and the
//!   writer thread.
//! * [`convert`]: the exact conversions between the layout payloads and the
//!   filter's types.
//! * [`checkpoint`]: the worker's atomic, serde_json calibration checkpoint.
//!
//! Exit codes of every binary (read by the supervisor's restart policy):
//! [`EXIT_OK`] 0 clean, [`EXIT_CONFIG`] 1 configuration, [`EXIT_RUNTIME`] 2
//! runtime failure.
#![warn(missing_docs)]

pub mod acquire;
pub mod checkpoint;
pub mod cli;
pub mod convert;
pub mod hid;
pub mod live;
pub mod position;
pub mod rawsink;
pub mod recorder;
pub mod recording;
pub mod serial;
pub mod simulated;
pub mod worker;

/// The temporary file [`replace_file`] writes beside `path`: its name with
/// `.tmp` appended.
pub(crate) fn tmp_path(path: &std::path::Path) -> std::path::PathBuf {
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
