//! The supervisor behind `incline run`, `incline replay` and `incline demo`:
//! starts every process of a station (publisher, one worker per segment,
//! one acquisition per sensor; each the `incline` binary in that role, so
//! one build carries the whole station), restarts one that dies per the
//! restart policy with capped exponential backoff, kills and restarts one
//! that hangs (no heartbeat for `hang_timeout_s`), and on SIGINT/SIGTERM
//! stops them in data-flow order (acquisition, workers, publisher last, so
//! it flushes everything) and removes the station's shared memory.
//!
//! One station per name and state folder ([`crate::guard::StationLock`]);
//! children die with it (parent-death signal); what an earlier, killed
//! supervisor left is stopped and cleaned up first.
//!
//! Liveness: each child beats into `state_dir/run/<process>.heartbeat`
//! (`incline_ipc::heartbeat`) from its loops, which wake at least every
//! 0.5 s even when idle, so silence means stopped or stuck, not idle. A
//! process blocked by the one it feeds (a worker whose estimates wait for a
//! stopped publisher: the estimate stream has backpressure) is not blamed
//! while that one is silent or restarting: the most downstream silent
//! process is the hung one. A process that has not beaten yet is starting
//! (reading its recording, opening its device) and not judged.
//!
//! Start-up: a child that cannot start writes its error to
//! `state_dir/run/<process>.error`; a first start that fails before the
//! process ran its loop (or a publisher that exits before it listens)
//! stops the station at once with that error as its last line: exit 1 for
//! a configuration error (the child's exit 1), 2 otherwise.
//!
//! It watches its children with `try_wait` every 50 ms: process supervision
//! is not the data path (the data path is event-driven, in shared memory).

use crate::config::{Policy, SensorSource, StationConfig};
use crate::guard;
use anyhow::{anyhow, Context, Result};
use std::collections::{BTreeMap, VecDeque};
use std::ffi::OsString;
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A process's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// `incline publisher`.
    Publisher,
    /// `incline worker`.
    Worker,
    /// `incline acquire`.
    Acquire,
}

impl Role {
    fn subcommand(self) -> &'static str {
        match self {
            Role::Publisher => "publisher",
            Role::Worker => "worker",
            Role::Acquire => "acquire",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ProcState {
    Running,
    Waiting,
    Done,
    Failed,
}

impl ProcState {
    fn label(self) -> &'static str {
        match self {
            ProcState::Running => "running",
            ProcState::Waiting => "restarting",
            ProcState::Done => "done",
            ProcState::Failed => "failed",
        }
    }
}

struct Proc {
    name: String,
    role: Role,
    /// The program (`None`: this binary, started with the role's
    /// subcommand before `args`).
    program: Option<PathBuf>,
    args: Vec<OsString>,
    child: Option<Child>,
    state: ProcState,
    recent: VecDeque<Instant>,
    restarts: u64,
    next_start: Option<Instant>,
    /// CPU time of this process and its earlier incarnations, s.
    cpu_s: f64,
    /// CPU time of the earlier incarnations, s.
    cpu_prev_s: f64,
    /// The current incarnation's threads' CPU time as last read.
    cpu: CpuTracker,
    /// Times it was killed as hung.
    hangs: u64,
    /// The backoff waited before the current (or next) start, s.
    backoff_s: f64,
    /// Its heartbeat file and the file it writes its fatal error to.
    heartbeat: PathBuf,
    fatal: PathBuf,
    /// The heartbeat file of this incarnation, held open for the polls
    /// (`None`: read by path).
    heartbeat_file: Option<std::fs::File>,
    /// Last heartbeat of this incarnation (`CLOCK_MONOTONIC` ns); `None`
    /// while it starts.
    last_beat_ns: Option<u64>,
    /// Silence before this moment does not count (it was blocked by a
    /// silent process downstream).
    excused_ns: u64,
    /// When this incarnation was started (`CLOCK_MONOTONIC` ns).
    started_ns: u64,
    /// The processes it feeds (indices), blamed first when both are silent.
    downstream: Vec<usize>,
    /// Start time of the running incarnation (`/proc/PID/stat`), recorded so
    /// a later supervisor can tell it from a recycled pid.
    start_ticks: Option<u64>,
    /// Why it last ended, when not cleanly.
    last_error: Option<String>,
}

/// One process the supervisor runs: the station's own are this binary in a
/// role ([`run`]); a test gives others (fixtures that crash, hang or
/// ignore SIGTERM) to check the policy on them ([`run_specs`]).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    /// Its name in status.json and the logs (`worker/trunk`); also names
    /// its heartbeat and error files.
    pub name: String,
    /// Its role: the start order (publisher, workers, acquisition), the
    /// stop order (the reverse) and the restart policy's exceptions.
    pub role: Role,
    /// The program; absent: this binary with the role's subcommand.
    #[serde(default)]
    pub program: Option<PathBuf>,
    /// Its arguments (after the subcommand for this binary).
    #[serde(default, deserialize_with = "os_strings")]
    pub args: Vec<OsString>,
    /// The processes it feeds (indices into the list): while one of them is
    /// silent, this one is not blamed for its own silence.
    #[serde(default)]
    pub downstream: Vec<usize>,
}

/// Arguments as text (TOML and JSON have no other strings).
fn os_strings<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<OsString>, D::Error> {
    let v: Vec<String> = serde::Deserialize::deserialize(d)?;
    Ok(v.into_iter().map(OsString::from).collect())
}

/// What a run did.
#[derive(Debug, Default)]
pub struct RunReport {
    /// Restarts per process name.
    pub restarts: BTreeMap<String, u64>,
    /// Times each process was killed as hung.
    pub hangs: BTreeMap<String, u64>,
    /// Processes given up on (restart limit reached or configuration error).
    pub failed: Vec<String>,
    /// Shared-memory and iceoryx2 files of the station left after clean-up
    /// (empty after a clean stop).
    pub files_left: Vec<PathBuf>,
    /// Whether the run ended because every recording was consumed (replay).
    pub completed: bool,
    /// CPU time per process (s; see `cpu_seconds`), read before it was stopped.
    pub cpu_s: BTreeMap<String, f64>,
    /// Wall time from the first start to the stop, s.
    pub wall_s: f64,
}

/// A callback given the running station.
pub type StationHook = Arc<dyn Fn(&incline_ipc::Station) + Send + Sync>;

/// How a run behaves.
#[derive(Clone, Default)]
pub struct RunOptions {
    /// Stop once the publisher has recorded every segment's end of stream
    /// (`incline replay`).
    pub until_complete: bool,
    /// Set from elsewhere to stop the station (e.g. the demo's `--seconds`).
    pub stop: Option<Arc<AtomicBool>>,
    /// Children's stderr goes to /dev/null instead of ours.
    pub quiet_children: bool,
    /// Called once the publisher and workers run, before acquisition starts
    /// (the demo's live table, the bench's probe subscribe then).
    pub on_started: Option<StationHook>,
    /// Called before the processes are stopped (to end the caller's own
    /// iceoryx2 nodes, so the station's shared memory can be removed).
    pub before_shutdown: Option<Arc<dyn Fn() + Send + Sync>>,
    /// End once no process is running or waiting to restart (every one
    /// finished or given up on): `incline supervise`.
    pub until_idle: bool,
}

/// glibc's tunables variable; see [`malloc_tunables`].
const MALLOC_TUNABLES_ENV: &str = "GLIBC_TUNABLES";

/// The children's glibc tunables: the supervisor's own (an operator's
/// choice wins), else a fixed mmap threshold of 256 KiB.
fn malloc_tunables() -> String {
    match std::env::var(MALLOC_TUNABLES_ENV) {
        Ok(t) if t.contains("glibc.malloc.mmap_threshold") => t,
        Ok(t) if !t.is_empty() => format!("{t}:glibc.malloc.mmap_threshold=262144"),
        _ => "glibc.malloc.mmap_threshold=262144".to_string(),
    }
}

fn exe() -> Result<PathBuf> {
    std::env::current_exe().context("finding the incline binary to start the station's processes")
}

/// Where the publisher keeps the figures of its run, rewritten every minute
/// and when it stops (rows per segment, latency per stage):
/// `<state_dir>/latency.json`.
pub fn latency_report_path(cfg: &StationConfig) -> PathBuf {
    cfg.state_dir.join("latency.json")
}

/// The supervisor's status file: `<state_dir>/status.json`.
pub fn status_path(cfg: &StationConfig) -> PathBuf {
    cfg.state_dir.join("status.json")
}

/// The folder of the children's heartbeat and error files.
fn run_dir(cfg: &StationConfig) -> PathBuf {
    cfg.state_dir.join("run")
}

/// The process table of a station.
/// A process not started yet: its files in `run` (the run folder).
fn new_proc(
    run: &std::path::Path,
    name: String,
    role: Role,
    program: Option<PathBuf>,
    args: Vec<OsString>,
) -> Proc {
    let stem = name.replace('/', ".");
    Proc {
        heartbeat: run.join(format!("{stem}.heartbeat")),
        fatal: run.join(format!("{stem}.error")),
        heartbeat_file: None,
        name,
        role,
        program,
        args,
        child: None,
        state: ProcState::Waiting,
        recent: VecDeque::new(),
        restarts: 0,
        next_start: Some(Instant::now()),
        cpu_s: 0.0,
        cpu_prev_s: 0.0,
        cpu: CpuTracker::default(),
        hangs: 0,
        backoff_s: 0.0,
        last_beat_ns: None,
        excused_ns: 0,
        started_ns: 0,
        downstream: Vec::new(),
        start_ticks: None,
        last_error: None,
    }
}

/// The processes of a list of specs.
fn procs_of(cfg: &StationConfig, specs: Vec<ProcessSpec>) -> Vec<Proc> {
    let run = run_dir(cfg);
    specs
        .into_iter()
        .map(|sp| {
            let mut p = new_proc(&run, sp.name, sp.role, sp.program, sp.args);
            p.downstream = sp.downstream;
            p
        })
        .collect()
}

/// The station's processes: the publisher, a worker per segment, an
/// acquisition per sensor, each this binary in its role.
fn processes(cfg: &StationConfig, until_complete: bool) -> Result<Vec<Proc>> {
    use incline_acquire::AcquireArgs;
    use incline_process::to_argv;
    use incline_publisher::PublisherArgs;
    use incline_worker::WorkerArgs;
    let run = run_dir(cfg);
    let mk = |name: String, role: Role, args: Vec<OsString>| new_proc(&run, name, role, None, args);
    let argv = |name: &str, r: Result<Vec<OsString>, incline_process::ArgvError>| {
        r.map_err(|e| incline_process::config_err(anyhow!("{name}'s command line: {e}")))
    };
    let rec = &cfg.recording;
    let publisher = PublisherArgs {
        dir: cfg.record_dir.clone(),
        segments: cfg.segments.iter().map(|g| g.name.clone()).collect(),
        metrics: cfg.metrics,
        status_file: Some(status_path(cfg)),
        sensor_of: cfg
            .segments
            .iter()
            .map(|g| (g.name.clone(), cfg.sensors[g.sensor].name.clone()))
            .collect(),
        calibration_of: cfg
            .segments
            .iter()
            .filter_map(|g| {
                let c = cfg.sensors[g.sensor].calibration.as_ref()?;
                Some((g.name.clone(), calibration_path(cfg, &c.device)))
            })
            .collect(),
        device_file_of: cfg
            .segments
            .iter()
            .filter_map(|g| {
                let c = cfg.sensors[g.sensor].calibration.as_ref()?;
                Some((g.name.clone(), c.device_file.clone()?))
            })
            .collect(),
        latency_report: Some(latency_report_path(cfg)),
        rotate: rec.rotation,
        compression: rec.compression,
        zstd_level: rec.zstd_level.max(1),
        keep_days: rec.keep_days,
        parquet: rec.parquet,
        period_clock: rec.clock,
        segment_ids: cfg
            .segments
            .iter()
            .map(|g| (g.name.clone(), g.id))
            .collect(),
        // A replay ends when its recordings do; a station's publisher stays
        // (and /metrics with it) until the station is stopped.
        exit_at_end: until_complete,
    };
    let mut v = vec![mk(
        "publisher".into(),
        Role::Publisher,
        argv("publisher", to_argv(&publisher))?,
    )];
    for g in &cfg.segments {
        let s = &cfg.sensors[g.sensor];
        let worker = WorkerArgs {
            sensor: s.name.clone(),
            segment: Some(g.name.clone()),
            segment_id: g.id,
            rate: s.rate_hz,
            params: g.params.clone(),
            checkpoint: Some(checkpoint_path(cfg, &g.name)),
            unrecorded: false,
            calibrate: s.calibration.is_some(),
            calibration: s.calibration.as_ref().and_then(|c| c.settings.clone()),
            device: s.calibration.as_ref().map(|c| c.device.clone()),
            calibration_file: s
                .calibration
                .as_ref()
                .map(|c| calibration_path(cfg, &c.device)),
            device_file: s.calibration.as_ref().and_then(|c| c.device_file.clone()),
        };
        let name = format!("worker/{}", g.name);
        let mut w = mk(name.clone(), Role::Worker, argv(&name, to_argv(&worker))?);
        // Its estimates go to the publisher (index 0).
        w.downstream = vec![0];
        v.push(w);
    }
    for (i, g) in cfg.segments.iter().enumerate() {
        let s = &cfg.sensors[g.sensor];
        let mut a = match &s.source {
            SensorSource::File { path, speed } => AcquireArgs {
                file: Some(path.clone()),
                speed: *speed,
                ack_segment: Some(g.name.clone()),
                // Where the replay stands, so a restart continues there.
                position: Some(incline_acquire::position::path_in(&cfg.state_dir, &s.name)),
                ..AcquireArgs::new(&s.name, s.id)
            },
            SensorSource::Simulated { config, speed } => AcquireArgs {
                simulate: Some(
                    serde_json::to_string(config.as_ref())
                        .context("the simulated sensor's settings")?,
                ),
                speed: *speed,
                ack_segment: Some(g.name.clone()),
                position: Some(incline_acquire::position::path_in(&cfg.state_dir, &s.name)),
                ..AcquireArgs::new(&s.name, s.id)
            },
            // A live device is opened once its worker listens (so the
            // estimates start with the raw recording's first sample); if
            // the worker does not come, it is read anyway (recorded raw).
            SensorSource::Live { acquire } => AcquireArgs {
                sensor: s.name.clone(),
                sensor_id: s.id,
                ..acquire.as_ref().clone()
            },
        };
        a.wait_subscribers = 1;
        // A replaced worker asks its acquisition for the samples after its
        // checkpoint; a resumed source starts no later than that.
        a.rewind_segment = Some(g.name.clone());
        a.rewind_checkpoint = Some(checkpoint_path(cfg, &g.name));
        a.rewind_depth = usize::try_from(cfg.restart.rewind_samples).unwrap_or(usize::MAX);
        let name = format!("acquire/{}", s.name);
        let mut q = mk(name.clone(), Role::Acquire, argv(&name, to_argv(&a))?);
        // Its samples go to the segment's worker, and on to the publisher.
        q.downstream = vec![1 + i, 0];
        v.push(q);
    }
    Ok(v)
}

/// A physical sensor's calibration file in the station's state folder.
pub fn calibration_path(cfg: &StationConfig, device: &str) -> PathBuf {
    incline_process::checkpoint::calibration_path(&cfg.state_dir.join("calibration"), device)
}

fn checkpoint_path(cfg: &StationConfig, segment: &str) -> PathBuf {
    cfg.state_dir
        .join("checkpoints")
        .join(format!("{segment}.json"))
}

/// `status.json`: per process its state, and a pid only while it runs.
fn write_status(cfg: &StationConfig, procs: &[Proc]) {
    let restarts: BTreeMap<&str, u64> = procs
        .iter()
        .map(|p| (p.name.as_str(), p.restarts))
        .collect();
    let hangs: BTreeMap<&str, u64> = procs.iter().map(|p| (p.name.as_str(), p.hangs)).collect();
    let pids: BTreeMap<&str, u32> = procs
        .iter()
        .filter_map(|p| p.child.as_ref().map(|c| (p.name.as_str(), c.id())))
        .collect();
    let ticks: BTreeMap<&str, u64> = procs
        .iter()
        .filter(|p| p.child.is_some())
        .filter_map(|p| p.start_ticks.map(|t| (p.name.as_str(), t)))
        .collect();
    let detail: serde_json::Map<String, serde_json::Value> = procs
        .iter()
        .map(|p| {
            let mut o = serde_json::json!({
                "role": p.role.subcommand(),
                "state": if p.state == ProcState::Waiting && p.restarts == 0 {
                    "starting"
                } else {
                    p.state.label()
                },
                "restarts": p.restarts,
                "hangs": p.hangs,
                "backoff_s": p.backoff_s,
            });
            if let Some(c) = &p.child {
                o["pid"] = c.id().into();
            }
            if let Some(e) = &p.last_error {
                o["last_error"] = e.clone().into();
            }
            (p.name.clone(), o)
        })
        .collect();
    let body = serde_json::json!({
        "restarts": restarts,
        "hangs": hangs,
        "pids": pids,
        "start_ticks": ticks,
        "processes": detail,
        "supervisor_pid": std::process::id(),
    })
    .to_string();
    let path = status_path(cfg);
    if let Err(e) = incline_process::replace_file(&path, body.as_bytes(), false) {
        tracing::warn!(path = %path.display(), error = format!("{e:#}"), "could not write the status file");
    }
}

/// Checks what the station needs before anything starts, each failure a
/// configuration error naming its key: the folders exist (or are created)
/// and take files, and the metrics address can be listened on.
fn preflight(cfg: &StationConfig) -> Result<()> {
    for (key, dir) in [
        ("station.state_dir", &cfg.state_dir),
        ("station.record_dir", &cfg.record_dir),
    ] {
        let check = || -> std::io::Result<()> {
            std::fs::create_dir_all(dir)?;
            let probe = dir.join(format!(".incline-write-test-{}", std::process::id()));
            std::fs::write(&probe, b"")?;
            std::fs::remove_file(&probe)
        };
        check().map_err(|e| {
            incline_process::config_err(anyhow!(
                "`{key}` = {}: cannot write there: {e}",
                dir.display()
            ))
        })?;
    }
    if let Some(addr) = cfg.metrics.filter(|a| a.port() != 0) {
        // Released at once; the publisher binds it next (a port taken in
        // between still ends the start, with the publisher's error).
        std::net::TcpListener::bind(addr).map_err(|e| {
            incline_process::config_err(anyhow!(
                "`station.metrics` = {addr}: cannot serve /metrics there: {e}"
            ))
        })?;
    }
    Ok(())
}

/// How a child ended, in words: its own error when it wrote one.
fn describe_exit(p: &Proc, status: Option<ExitStatus>) -> String {
    let how = match status {
        Some(s) => match (s.code(), s.signal()) {
            (Some(c), _) => format!("exited with code {c}"),
            (None, Some(sig)) => format!("killed by signal {sig}"),
            _ => "ended".to_string(),
        },
        None => "hung".to_string(),
    };
    match std::fs::read_to_string(&p.fatal) {
        Ok(t) if !t.trim().is_empty() => format!("{how}: {}", t.trim()),
        _ => how,
    }
}

/// Stops everything started so far and removes the station's shared
/// memory: for a start that failed.
fn abort_start(procs: &mut [Proc], cfg: &StationConfig, station: &incline_ipc::Station) {
    shutdown(procs, cfg);
    let _ = incline_ipc::cleanup_station(station);
    write_status(cfg, procs);
}

/// What to do about a process that ended (or was killed as hung).
enum Ended {
    /// Keep supervising.
    Continue,
    /// The replay is complete.
    Complete,
    /// Stop the station (a process given up on in a replay).
    Stop,
    /// The station cannot start: this error, as the last word.
    StartFailed(anyhow::Error),
}

fn on_end(
    p: &mut Proc,
    status: Option<ExitStatus>,
    cfg: &StationConfig,
    opts: &RunOptions,
    report: &mut RunReport,
    now: Instant,
) -> Ended {
    let r = &cfg.restart;
    let code = status.and_then(|s| s.code());
    if code == Some(0) && (p.role != Role::Worker || r.policy != Policy::Always) {
        p.state = ProcState::Done;
        p.last_error = None;
        tracing::info!(process = %p.name, role = p.role.subcommand(), "finished");
        if p.role == Role::Publisher && opts.until_complete {
            return Ended::Complete;
        }
        return Ended::Continue;
    }
    let why = describe_exit(p, status);
    p.last_error = Some(why.clone());
    let config_error = code == Some(incline_process::EXIT_CONFIG);
    // A first start that failed before the process ever ran its loop (a
    // hang needs a loop that ran): the station as configured cannot run.
    // Its cause is the station's last word; a configuration error exits 1.
    if status.is_some() && p.restarts == 0 && p.last_beat_ns.is_none() {
        p.state = ProcState::Failed;
        report.failed.push(p.name.clone());
        let e = anyhow!("{} could not start: {why}", p.name);
        return Ended::StartFailed(if config_error {
            incline_process::config_err(e)
        } else {
            e
        });
    }
    let restart = match r.policy {
        Policy::Never => false,
        Policy::OnFailure => code != Some(0),
        Policy::Always => true,
    } && !config_error;
    while p
        .recent
        .front()
        .map(|t| now.duration_since(*t) > r.window)
        .unwrap_or(false)
    {
        p.recent.pop_front();
    }
    if !restart || p.recent.len() as u32 >= r.max_restarts {
        let verdict = if config_error {
            "a configuration error: not restarted".to_string()
        } else if restart {
            format!(
                "{} restarts within {:?}: giving up",
                p.recent.len(),
                r.window
            )
        } else {
            "not restarted (policy)".to_string()
        };
        tracing::error!(process = %p.name, role = p.role.subcommand(), cause = %why, "{verdict}");
        p.state = ProcState::Failed;
        report.failed.push(p.name.clone());
        if opts.until_complete {
            return Ended::Stop;
        }
        return Ended::Continue;
    }
    let k = p.recent.len() as u32;
    let delay = r
        .backoff_initial
        .saturating_mul(1u32 << k.min(16))
        .min(r.backoff_max);
    tracing::warn!(
        process = %p.name,
        role = p.role.subcommand(),
        cause = %why,
        delay_s = delay.as_secs_f64(),
        "restarting"
    );
    p.recent.push_back(now);
    p.restarts += 1;
    p.backoff_s = delay.as_secs_f64();
    p.next_start = Some(now + delay);
    p.state = ProcState::Waiting;
    Ended::Continue
}

/// Run a station until it is told to stop (or, with `until_complete`, until
/// every recording has been consumed and written).
pub fn run(cfg: &StationConfig, opts: &RunOptions) -> Result<RunReport> {
    run_procs(cfg, processes(cfg, opts.until_complete)?, opts)
}

/// Run these processes under the station's policy (`cfg.restart`, its
/// state folder and lock) instead of the station's own: the same start
/// order by role, liveness, restarts and stop. A publisher that is not this
/// binary is not waited for (it listens on no estimate stream).
pub fn run_specs(
    cfg: &StationConfig,
    specs: Vec<ProcessSpec>,
    opts: &RunOptions,
) -> Result<RunReport> {
    run_procs(cfg, procs_of(cfg, specs), opts)
}

fn run_procs(cfg: &StationConfig, procs: Vec<Proc>, opts: &RunOptions) -> Result<RunReport> {
    incline_ipc::install_termination_handler();
    let station = incline_ipc::Station::new(&cfg.name)
        .with_context(|| format!("station name {:?}", cfg.name))?;
    std::fs::create_dir_all(&cfg.state_dir).map_err(|e| {
        incline_process::config_err(anyhow!(
            "`station.state_dir` = {}: cannot create it: {e}",
            cfg.state_dir.display()
        ))
    })?;
    // One station per name and state folder; held until this returns (or
    // this process dies). First: a second station is told so, whatever
    // else it would trip over (the metrics port of the first).
    let lock = guard::StationLock::acquire(&station, &cfg.state_dir)?;
    tracing::debug!(locks = ?lock.paths, "station locked");
    preflight(cfg)?;
    std::fs::create_dir_all(cfg.state_dir.join("checkpoints"))
        .with_context(|| format!("creating {}", cfg.state_dir.display()))?;
    std::fs::create_dir_all(run_dir(cfg))
        .with_context(|| format!("creating {}", run_dir(cfg).display()))?;
    // What a killed supervisor left: its children, then the shared memory.
    let reaped = guard::reap_stale(&station, &status_path(cfg), cfg.restart.stop_timeout);
    let _ = incline_ipc::cleanup_dead_nodes(&station);
    match incline_ipc::cleanup_station(&station) {
        Ok(c) if c.dead_nodes_removed > 0 || !c.files_removed.is_empty() || !reaped.is_empty() => {
            tracing::warn!(
                station = %cfg.name,
                stopped = reaped.len(),
                dead_nodes = c.dead_nodes_removed,
                files = c.files_removed.len(),
                "cleaned up after an earlier run that did not stop cleanly"
            );
        }
        Ok(_) => {}
        // A node of this station that is not ours (an observer) is alive:
        // its resources stay; only dead nodes were removed.
        Err(e) => tracing::info!(error = %e, "station clean-up before the start"),
    }
    let exe = exe()?;
    let mut procs = procs;
    write_status(cfg, &procs);
    let node = station
        .create_node("supervisor")
        .context("creating the supervisor's node")?;
    let mut report = RunReport::default();
    let start = |p: &mut Proc| -> Result<()> {
        incline_ipc::heartbeat::reset(&p.heartbeat)
            .with_context(|| format!("creating {}", p.heartbeat.display()))?;
        p.heartbeat_file = std::fs::File::open(&p.heartbeat).ok();
        let _ = std::fs::remove_file(&p.fatal);
        let mut cmd = match &p.program {
            None => {
                let mut c = Command::new(&exe);
                c.arg(p.role.subcommand());
                c
            }
            Some(program) => Command::new(program),
        };
        cmd.args(&p.args)
            .stdin(Stdio::null())
            .env(incline_ipc::heartbeat::HEARTBEAT_ENV, &p.heartbeat)
            .env(incline_process::FATAL_FILE_ENV, &p.fatal)
            // Its lines name the process, in this station's log format.
            .env(incline_telemetry::log::PROCESS_ENV, &p.name)
            // glibc raises its mmap threshold to the largest block freed
            // (up to 32 MiB), after which a burst's buffers (the recorder's
            // full-disk hold) come from the heap and are never returned: a
            // fixed threshold keeps them mapped, and returned when freed.
            .env(MALLOC_TUNABLES_ENV, malloc_tunables())
            .env(
                incline_telemetry::log::FORMAT_ENV,
                incline_telemetry::log::format().name(),
            );
        station.configure_command(&mut cmd);
        guard::die_with_parent(&mut cmd);
        if opts.quiet_children {
            cmd.stderr(Stdio::null()).stdout(Stdio::null());
        } else {
            cmd.stdout(Stdio::null());
        }
        let child = cmd.spawn().with_context(|| {
            format!(
                "starting {} ({})",
                p.name,
                p.program.as_ref().unwrap_or(&exe).display()
            )
        })?;
        p.start_ticks = guard::start_ticks(child.id());
        p.child = Some(child);
        p.cpu_prev_s = p.cpu_s;
        p.cpu = CpuTracker::default();
        p.state = ProcState::Running;
        p.next_start = None;
        p.last_beat_ns = None;
        p.excused_ns = 0;
        p.started_ns = incline_ipc::monotonic_ns();
        Ok(())
    };
    // Start in data-flow order against the stream: the publisher first, so
    // no estimate is published before it listens; then workers; then
    // acquisition (which waits for its worker itself).
    for role in [Role::Publisher, Role::Worker, Role::Acquire] {
        if role == Role::Acquire {
            // Observers (the demo's table, the bench's probe) subscribe
            // before the first sample flows.
            if let Some(cb) = &opts.on_started {
                cb(&station);
            }
        }
        for p in procs.iter_mut().filter(|p| p.role == role) {
            if let Err(e) = start(p) {
                // This node first: the clean-up removes only what no live
                // node holds (it left the station's management file).
                drop(node);
                abort_start(&mut procs, cfg, &station);
                return Err(e);
            }
        }
        let own_publisher = procs
            .iter()
            .any(|p| p.role == Role::Publisher && p.program.is_none());
        if role == Role::Publisher && own_publisher {
            if let Err(e) = wait_for_publisher(&node, cfg, &mut procs) {
                drop(node);
                abort_start(&mut procs, cfg, &station);
                return Err(e);
            }
            if incline_ipc::termination_requested() {
                break;
            }
        }
    }
    write_status(cfg, &procs);
    let started_at = Instant::now();
    let mut failure: Option<anyhow::Error> = None;
    'main: loop {
        if incline_ipc::termination_requested() {
            break;
        }
        if opts
            .stop
            .as_ref()
            .map(|s| s.load(Ordering::Acquire))
            .unwrap_or(false)
        {
            break;
        }
        let now = Instant::now();
        let now_ns = incline_ipc::monotonic_ns();
        let mut changed = false;
        let healthy = liveness(&mut procs, cfg, now_ns);
        for p in procs.iter_mut() {
            let downstream_ok = p.downstream.iter().all(|&j| healthy[j]);
            match p.state {
                ProcState::Running => {
                    let Some(child) = p.child.as_mut() else {
                        continue;
                    };
                    let pid = child.id();
                    // The last reading before it exits is its CPU time
                    // (with the threads that ended before it).
                    if let Some(c) = p.cpu.read(pid) {
                        p.cpu_s = p.cpu_prev_s + c;
                    }
                    let status = match child.try_wait() {
                        Ok(s) => s,
                        Err(e) => {
                            tracing::warn!(process = %p.name, error = %e, "waiting for a child failed");
                            continue;
                        }
                    };
                    let status = match status {
                        Some(s) => Some(s),
                        None => {
                            let Some(silence) = hung(p, cfg, now_ns, downstream_ok) else {
                                continue;
                            };
                            tracing::warn!(
                                process = %p.name,
                                role = p.role.subcommand(),
                                pid,
                                silence_s = silence.as_secs_f64(),
                                hang_timeout_s = cfg.restart.hang_timeout.map(|d| d.as_secs_f64()),
                                "no heartbeat: the process is hung; killing it (SIGKILL)"
                            );
                            if let Some(c) = p.child.as_mut() {
                                let _ = c.kill();
                                let _ = c.wait();
                            }
                            p.hangs += 1;
                            let _ = std::fs::write(
                                &p.fatal,
                                format!("no heartbeat for {:.1} s", silence.as_secs_f64()),
                            );
                            None
                        }
                    };
                    p.child = None;
                    changed = true;
                    match on_end(p, status, cfg, opts, &mut report, now) {
                        Ended::Continue => {}
                        Ended::Complete => {
                            report.completed = true;
                            break 'main;
                        }
                        Ended::Stop => break 'main,
                        Ended::StartFailed(e) => {
                            failure = Some(e);
                            break 'main;
                        }
                    }
                }
                ProcState::Waiting => {
                    if p.next_start.map(|t| now >= t).unwrap_or(false) {
                        if let Err(e) = start(p) {
                            tracing::error!(process = %p.name, error = format!("{e:#}"), "cannot start");
                            p.state = ProcState::Failed;
                            report.failed.push(p.name.clone());
                        }
                        changed = true;
                    }
                }
                ProcState::Done | ProcState::Failed => {}
            }
        }
        if changed {
            write_status(cfg, &procs);
        }
        if opts.until_idle
            && procs
                .iter()
                .all(|p| matches!(p.state, ProcState::Done | ProcState::Failed))
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    if let Some(cb) = &opts.before_shutdown {
        cb();
    }
    report.wall_s = started_at.elapsed().as_secs_f64();
    for p in procs.iter_mut() {
        if let Some(c) = &p.child {
            if let Some(cpu) = p.cpu.read(c.id()) {
                p.cpu_s = p.cpu_prev_s + cpu;
            }
        }
        report.cpu_s.insert(p.name.clone(), p.cpu_s);
    }
    shutdown(&mut procs, cfg);
    drop(node);
    write_status(cfg, &procs);
    for p in &procs {
        report.restarts.insert(p.name.clone(), p.restarts);
        report.hangs.insert(p.name.clone(), p.hangs);
    }
    let _ = incline_ipc::cleanup_station(&station);
    report.files_left = incline_ipc::station_files(&station).unwrap_or_default();
    if let Some(e) = failure {
        return Err(e);
    }
    Ok(report)
}

/// Waits until the publisher listens on every segment's estimate stream; an
/// error as soon as it exits (with its own cause), or after 20 s.
fn wait_for_publisher(
    node: &incline_ipc::IpcNode,
    cfg: &StationConfig,
    procs: &mut [Proc],
) -> Result<()> {
    let limit = Duration::from_secs(20);
    let t0 = Instant::now();
    let mut pending: Vec<&str> = cfg.segments.iter().map(|g| g.name.as_str()).collect();
    loop {
        let mut still = Vec::new();
        for seg in pending {
            if !incline_process::wait_for_subscribers::<incline_layout::Estimate>(
                node,
                seg,
                1,
                Duration::ZERO,
            )? {
                still.push(seg);
            }
        }
        pending = still;
        if pending.is_empty() || incline_ipc::termination_requested() {
            return Ok(());
        }
        let Some(p) = procs.iter_mut().find(|p| p.role == Role::Publisher) else {
            return Ok(());
        };
        if let Some(c) = p.child.as_mut() {
            if let Ok(Some(status)) = c.try_wait() {
                p.child = None;
                p.state = ProcState::Failed;
                let why = describe_exit(p, Some(status));
                p.last_error = Some(why.clone());
                let e = anyhow!("the publisher could not start: {why}");
                return Err(if status.code() == Some(incline_process::EXIT_CONFIG) {
                    incline_process::config_err(e)
                } else {
                    e
                });
            }
        }
        if t0.elapsed() >= limit {
            return Err(anyhow!(
                "the publisher did not subscribe to segment {:?} within {} s (it is still running; see its messages above)",
                pending[0],
                limit.as_secs()
            ));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Reads every running process's heartbeat; returns, per process, whether
/// it is healthy (running and beating within the hang timeout).
fn liveness(procs: &mut [Proc], cfg: &StationConfig, now_ns: u64) -> Vec<bool> {
    let limit = cfg.restart.hang_timeout;
    procs
        .iter_mut()
        .map(|p| {
            if p.state != ProcState::Running {
                return false;
            }
            let beat = match &p.heartbeat_file {
                Some(f) => incline_ipc::heartbeat::read_file(f),
                None => incline_ipc::heartbeat::read(&p.heartbeat),
            };
            if let Ok(Some(t)) = beat {
                p.last_beat_ns = Some(p.last_beat_ns.map_or(t, |l| l.max(t)));
            }
            match (p.last_beat_ns, limit) {
                (None, _) => false,
                (Some(_), None) => true,
                (Some(t), Some(h)) => now_ns.saturating_sub(t) < h.as_nanos() as u64,
            }
        })
        .collect()
}

/// Hang timeouts a process has from its start to its first heartbeat
/// (opening shared memory, restoring a checkpoint, continuing a
/// recording).
const START_GRACE: u64 = 4;

/// The silence of a running process when it counts as hung: it has beaten
/// before (it is past its start), has been silent for longer than the hang
/// timeout, and what it feeds is healthy (otherwise it waits on that, and
/// its silence from now on is what counts).
fn hung(p: &mut Proc, cfg: &StationConfig, now_ns: u64, downstream_ok: bool) -> Option<Duration> {
    let h = cfg.restart.hang_timeout?;
    // A process that never beats (stopped, or stuck while it starts) is
    // given START_GRACE hang timeouts from its start.
    let beat = p
        .last_beat_ns
        .unwrap_or_else(|| p.started_ns + (START_GRACE - 1) * h.as_nanos() as u64);
    let since = beat.max(p.excused_ns);
    let silence = Duration::from_nanos(now_ns.saturating_sub(since));
    if silence <= h {
        return None;
    }
    if !downstream_ok {
        p.excused_ns = now_ns;
        return None;
    }
    Some(Duration::from_nanos(
        now_ns.saturating_sub(p.last_beat_ns.unwrap_or(p.started_ns)),
    ))
}

/// CPU time of a running process, s: the sum of its threads' scheduler
/// run time (`/proc/PID/task/*/schedstat`, ns), or where that is missing
/// the user + system ticks of `/proc/PID/stat`. Ticks are sampled at 100 Hz
/// and so biased for processes that wake on a 10 ms grid (the paced
/// replays): the run time is exact. A thread that has exited no longer
/// counts (the station's threads live as long as their process).
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    schedstat_seconds(pid).or_else(|| tick_seconds(pid))
}

fn schedstat_seconds(pid: u32) -> Option<f64> {
    let mut t = CpuTracker::default();
    t.scan(pid, &mut [0u8; 128]);
    (!t.threads.is_empty()).then(|| t.total_ns() as f64 * 1e-9)
}

/// The CPU time of one process as the supervisor reads it over the
/// process's life ([`cpu_seconds`] per thread): each thread's run time as
/// last read, so a thread that ended before the process still counts.
/// Measured: the reading that finds the publisher exited saw its main
/// thread only, and the station's report gave it 0.32 s of CPU where its
/// main thread and its writer thread had run 0.32 + 1.00 s (the writer is
/// joined before the process exits); the workers' checkpoint and the
/// acquisitions' position threads were missing the same way.
///
/// Read every poll (50 ms), so each `schedstat` file is opened once per
/// thread and read again in place (`pread`), and the process's thread list
/// is listed again only when its thread count (`/proc/PID/stat`) differs
/// from the threads held open, or once a second ([`TASK_RESCAN`]).
/// Measured: listing `/proc/PID/task` and opening every thread's file at
/// every poll was 1,697 opens in a 3 s replay, most of the supervisor's
/// CPU (path walks through procfs).
#[derive(Debug, Default)]
pub struct CpuTracker {
    /// Per thread id: run time last read, ns, and its `schedstat` file
    /// while the thread lives.
    threads: BTreeMap<u64, TaskStat>,
    /// Run time of threads whose id a later thread took, ns.
    reused_ns: u64,
    /// The process these threads belong to, its `/proc/PID/stat` and when
    /// its thread list is listed again at the latest.
    pid: Option<u32>,
    stat: Option<std::fs::File>,
    rescan_at: Option<Instant>,
}

/// One thread's run time as last read and its open `schedstat`.
#[derive(Debug)]
struct TaskStat {
    ns: u64,
    file: Option<std::fs::File>,
}

/// Longest time a [`CpuTracker`] goes without listing the thread ids
/// (a thread started as another ended keeps the count the same).
const TASK_RESCAN: Duration = Duration::from_secs(1);

/// The first number of a `/proc` file read in place from its start.
fn read_first_u64(f: &std::fs::File, buf: &mut [u8]) -> Option<u64> {
    use std::os::unix::fs::FileExt;
    let n = f.read_at(buf, 0).ok()?;
    let text = std::str::from_utf8(buf.get(..n)?).ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// `num_threads` of a `/proc/PID/stat` read in place.
fn read_num_threads(f: &std::fs::File) -> Option<usize> {
    use std::os::unix::fs::FileExt;
    let mut buf = [0u8; 1024];
    let n = f.read_at(&mut buf, 0).ok()?;
    let text = std::str::from_utf8(buf.get(..n)?).ok()?;
    // Fields after the command name (which may contain spaces) in
    // parentheses: the state is field 3, num_threads field 20.
    let rest = text.get(text.rfind(')')? + 2..)?;
    rest.split_whitespace().nth(17)?.parse().ok()
}

impl CpuTracker {
    /// Reads `pid`'s threads and returns the CPU time of every thread seen
    /// so far, s (without scheduler statistics: [`cpu_seconds`]' ticks).
    pub fn read(&mut self, pid: u32) -> Option<f64> {
        if self.pid != Some(pid) {
            // Another process: nothing of the files held applies to it.
            for t in self.threads.values_mut() {
                t.file = None;
            }
            self.pid = Some(pid);
            self.stat = std::fs::File::open(format!("/proc/{pid}/stat")).ok();
            self.rescan_at = None;
        }
        let mut buf = [0u8; 128];
        let mut live = 0usize;
        for t in self.threads.values_mut() {
            if let Some(f) = &t.file {
                match read_first_u64(f, &mut buf) {
                    Some(ns) => {
                        t.ns = ns;
                        live += 1;
                    }
                    // The thread ended: its last reading stays.
                    None => t.file = None,
                }
            }
        }
        let now = Instant::now();
        let due = self.rescan_at.is_none_or(|t| now >= t)
            || self
                .stat
                .as_ref()
                .and_then(read_num_threads)
                .is_none_or(|n| n != live);
        if due {
            self.rescan_at = Some(now + TASK_RESCAN);
            self.scan(pid, &mut buf);
        }
        if self.threads.is_empty() {
            return tick_seconds(pid);
        }
        Some((self.total_ns().saturating_add(self.reused_ns)) as f64 * 1e-9)
    }

    /// The run time of the threads held, ns (the ids reused aside).
    fn total_ns(&self) -> u64 {
        self.threads
            .values()
            .fold(0u64, |a, t| a.saturating_add(t.ns))
    }

    /// Opens the `schedstat` of every thread of `pid` not held open yet.
    fn scan(&mut self, pid: u32, buf: &mut [u8]) {
        let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
            return;
        };
        for entry in dir {
            let Ok(entry) = entry else { continue };
            let Some(tid) = entry.file_name().to_str().and_then(|t| t.parse().ok()) else {
                continue;
            };
            if self.threads.get(&tid).is_some_and(|t| t.file.is_some()) {
                continue;
            }
            let Ok(file) = std::fs::File::open(entry.path().join("schedstat")) else {
                continue;
            };
            let Some(ns) = read_first_u64(&file, buf) else {
                continue;
            };
            match self.threads.get_mut(&tid) {
                Some(t) => {
                    if ns < t.ns {
                        // A new thread with an ended one's id.
                        self.reused_ns = self.reused_ns.saturating_add(t.ns);
                    }
                    t.ns = ns;
                    t.file = Some(file);
                }
                None => {
                    self.threads.insert(
                        tid,
                        TaskStat {
                            ns,
                            file: Some(file),
                        },
                    );
                }
            }
        }
    }
}

fn tick_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may contain spaces) in parentheses.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / clock_ticks())
}

fn clock_ticks() -> f64 {
    // USER_HZ is 100 on every Linux ABI this runs on.
    100.0
}

/// SIGTERM in data-flow order, wait, SIGKILL what is left.
fn shutdown(procs: &mut [Proc], cfg: &StationConfig) {
    for role in [Role::Acquire, Role::Worker, Role::Publisher] {
        let group: Vec<&mut Proc> = procs
            .iter_mut()
            .filter(|p| p.role == role && p.child.is_some())
            .collect();
        for p in &group {
            if let Some(c) = &p.child {
                crate::guard::signal(c.id(), crate::guard::Signal::TERM);
            }
        }
        let deadline = Instant::now() + cfg.restart.stop_timeout;
        for p in group {
            if let Some(mut c) = p.child.take() {
                loop {
                    match c.try_wait() {
                        Ok(Some(_)) => break,
                        Ok(None) if Instant::now() < deadline => {
                            std::thread::sleep(Duration::from_millis(10))
                        }
                        _ => {
                            tracing::warn!(
                                process = %p.name,
                                stop_timeout_s = cfg.restart.stop_timeout.as_secs_f64(),
                                "ignored SIGTERM: killing it (SIGKILL)"
                            );
                            let _ = c.kill();
                            let _ = c.wait();
                            break;
                        }
                    }
                }
                p.state = ProcState::Done;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_of_this_process_grows_with_work() {
        let me = std::process::id();
        let Some(before) = schedstat_seconds(me) else {
            // A kernel without scheduler statistics: ticks only.
            assert!(tick_seconds(me).is_some());
            println!("skipping: no /proc/PID/task/*/schedstat here");
            return;
        };
        let t = Instant::now();
        let mut x = 0u64;
        while t.elapsed() < Duration::from_millis(60) {
            x = std::hint::black_box(x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1));
        }
        let mut tracker = CpuTracker::default();
        let first = tracker.read(me).expect("cpu time");
        // A thread that spins and ends: its time stays in the tracker's
        // reading (read while it runs), not in a fresh one's.
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let spinner = std::thread::spawn(move || {
            let t = Instant::now();
            let mut y = 0u64;
            while t.elapsed() < Duration::from_millis(60) {
                y = std::hint::black_box(y.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1));
            }
            let _ = rx.recv();
        });
        std::thread::sleep(Duration::from_millis(80));
        let during = tracker.read(me).expect("cpu time");
        let _ = tx.send(());
        let _ = spinner.join();
        let kept = tracker.read(me).expect("cpu time");
        assert!(
            kept >= during && during > first,
            "{first} -> {during} -> {kept}"
        );
        let after = cpu_seconds(me).expect("cpu time");
        // 60 ms of wall time spinning is some time on a CPU, even on a
        // loaded machine.
        assert!(after > before, "{before} -> {after}");
        assert!(tick_seconds(me).is_some());
    }
}
