//! The supervisor behind `incline run`, `incline replay` and `incline demo`:
//! starts every process of a station (publisher, one worker per segment,
//! one acquisition per sensor; each the `incline` binary in that role, so
//! one build carries the whole station), restarts one that dies per the
//! restart policy with capped exponential backoff, and on SIGINT/SIGTERM
//! stops them in data-flow order (acquisition, workers, publisher last, so
//! it flushes everything) and removes the station's shared memory.
//!
//! It watches its children with `try_wait` every 50 ms: process supervision
//! is not the data path (the data path is event-driven, in shared memory).

use super::config::{Policy, SensorSource, StationConfig};
use anyhow::{bail, Context, Result};
use std::collections::{BTreeMap, VecDeque};
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A process's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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

struct Proc {
    name: String,
    role: Role,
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
}

/// What a run did.
#[derive(Debug, Default)]
pub struct RunReport {
    /// Restarts per process name.
    pub restarts: BTreeMap<String, u64>,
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
}

fn exe() -> Result<PathBuf> {
    std::env::current_exe().context("finding the incline binary to start the station's processes")
}

fn signal(pid: u32, sig: &str) {
    // `kill(1)`: no unsafe code for a once-per-stop signal.
    let _ = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(pid.to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
}

/// Where the publisher keeps the figures of its run, rewritten every minute
/// and when it stops (rows per segment, latency per stage):
/// `<state_dir>/latency.json`.
pub fn latency_report_path(cfg: &StationConfig) -> PathBuf {
    cfg.state_dir.join("latency.json")
}

/// The process table of a station.
fn processes(cfg: &StationConfig) -> Vec<Proc> {
    let mut v = Vec::new();
    let mk = |name: String, role: Role, args: Vec<OsString>| Proc {
        name,
        role,
        args,
        child: None,
        state: ProcState::Waiting,
        recent: VecDeque::new(),
        restarts: 0,
        next_start: Some(Instant::now()),
        cpu_s: 0.0,
        cpu_prev_s: 0.0,
    };
    let mut pa: Vec<OsString> = vec!["--dir".into(), cfg.record_dir.clone().into()];
    for g in &cfg.segments {
        pa.push("--segment".into());
        pa.push(g.name.clone().into());
        pa.push("--sensor-of".into());
        pa.push(format!("{}={}", g.name, cfg.sensors[g.sensor].name).into());
    }
    if let Some(m) = cfg.metrics {
        pa.push("--metrics".into());
        pa.push(m.to_string().into());
    }
    pa.push("--status-file".into());
    pa.push(cfg.state_dir.join("status.json").into());
    pa.push("--latency-report".into());
    pa.push(latency_report_path(cfg).into());
    v.push(mk("publisher".into(), Role::Publisher, pa));
    for g in &cfg.segments {
        let s = &cfg.sensors[g.sensor];
        let mut a: Vec<OsString> = vec![
            "--sensor".into(),
            s.name.clone().into(),
            "--segment".into(),
            g.name.clone().into(),
            "--segment-id".into(),
            g.id.to_string().into(),
            "--rate".into(),
            s.rate_hz.to_string().into(),
            "--checkpoint".into(),
            cfg.state_dir
                .join("checkpoints")
                .join(format!("{}.json", g.name))
                .into(),
        ];
        if let Some(p) = &g.params {
            a.push("--params".into());
            a.push(p.clone().into());
        }
        v.push(mk(format!("worker/{}", g.name), Role::Worker, a));
    }
    for g in &cfg.segments {
        let s = &cfg.sensors[g.sensor];
        let mut a: Vec<OsString> = vec![
            "--sensor".into(),
            s.name.clone().into(),
            "--sensor-id".into(),
            s.id.to_string().into(),
        ];
        match &s.source {
            SensorSource::File { path, speed } => a.extend([
                "--file".into(),
                path.clone().into(),
                "--speed".into(),
                speed.clone().into(),
                "--ack-segment".into(),
                g.name.clone().into(),
                "--wait-subscribers".into(),
                "1".into(),
                // Where the replay stands, so a restart continues there.
                "--position".into(),
                incline_station::position::path_in(&cfg.state_dir, &s.name).into(),
            ]),
            // A live device is opened once its worker listens (so the
            // estimates start with the raw recording's first sample); if
            // the worker does not come, it is read anyway (recorded raw).
            SensorSource::Live { args } => {
                a.extend(args.iter().cloned());
                a.extend(["--wait-subscribers".into(), "1".into()]);
            }
        }
        v.push(mk(format!("acquire/{}", s.name), Role::Acquire, a));
    }
    v
}

fn write_status(cfg: &StationConfig, procs: &[Proc]) {
    let restarts: BTreeMap<&str, u64> = procs
        .iter()
        .map(|p| (p.name.as_str(), p.restarts))
        .collect();
    let pids: BTreeMap<&str, u32> = procs
        .iter()
        .filter_map(|p| p.child.as_ref().map(|c| (p.name.as_str(), c.id())))
        .collect();
    let body = serde_json::json!({
        "restarts": restarts,
        "pids": pids,
        "supervisor_pid": std::process::id(),
    })
    .to_string();
    let path = cfg.state_dir.join("status.json");
    if incline_station::replace_file(&path, body.as_bytes(), false).is_err() {
        eprintln!("incline: could not write {}", path.display());
    }
}

/// Run a station until it is told to stop (or, with `until_complete`, until
/// every recording has been consumed and written).
pub fn run(cfg: &StationConfig, opts: &RunOptions) -> Result<RunReport> {
    incline_ipc::install_termination_handler();
    let station = incline_ipc::Station::new(&cfg.name)
        .with_context(|| format!("station name {:?}", cfg.name))?;
    // A previous run that crashed may have left dead nodes behind.
    let _ = incline_ipc::cleanup_dead_nodes(&station);
    std::fs::create_dir_all(cfg.state_dir.join("checkpoints"))
        .with_context(|| format!("creating {}", cfg.state_dir.display()))?;
    std::fs::create_dir_all(&cfg.record_dir)
        .with_context(|| format!("creating {}", cfg.record_dir.display()))?;
    let exe = exe()?;
    let mut procs = processes(cfg);
    write_status(cfg, &procs);
    let node = station
        .create_node("supervisor")
        .context("creating the supervisor's node (is another station of this name running?)")?;
    let mut report = RunReport::default();
    let start = |p: &mut Proc| -> Result<()> {
        let mut cmd = Command::new(&exe);
        cmd.arg(p.role.subcommand())
            .args(&p.args)
            .stdin(Stdio::null());
        station.configure_command(&mut cmd);
        if opts.quiet_children {
            cmd.stderr(Stdio::null()).stdout(Stdio::null());
        } else {
            cmd.stdout(Stdio::null());
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {} ({})", p.name, exe.display()))?;
        p.child = Some(child);
        p.cpu_prev_s = p.cpu_s;
        p.state = ProcState::Running;
        p.next_start = None;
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
            start(p)?;
        }
        if role == Role::Publisher {
            for g in &cfg.segments {
                let ok = incline_station::wait_for_subscribers::<incline_layout::Estimate>(
                    &node,
                    &g.name,
                    1,
                    Duration::from_secs(20),
                )?;
                if !ok {
                    shutdown(&mut procs, cfg);
                    let _ = incline_ipc::cleanup_station(&station);
                    bail!(
                        "the publisher did not subscribe to segment {:?} within 20 s",
                        g.name
                    );
                }
            }
        }
    }
    write_status(cfg, &procs);
    let r = &cfg.restart;
    let started_at = Instant::now();
    let mut stop_reason = "stopped";
    'main: loop {
        if incline_ipc::termination_requested() {
            stop_reason = "termination requested";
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
        let mut changed = false;
        for p in procs.iter_mut() {
            match p.state {
                ProcState::Running => {
                    let Some(child) = p.child.as_mut() else {
                        continue;
                    };
                    // The last reading before it exits is its CPU time.
                    if let Some(c) = cpu_seconds(child.id()) {
                        p.cpu_s = p.cpu_prev_s + c;
                    }
                    let status = match child.try_wait() {
                        Ok(Some(s)) => s,
                        Ok(None) => continue,
                        Err(e) => {
                            eprintln!("incline: waiting for {}: {e}", p.name);
                            continue;
                        }
                    };
                    p.child = None;
                    let code = status.code();
                    if code == Some(0) && (p.role != Role::Worker || r.policy != Policy::Always) {
                        p.state = ProcState::Done;
                        if p.role == Role::Publisher && opts.until_complete {
                            report.completed = true;
                            break 'main;
                        }
                        continue;
                    }
                    let config_error = code == Some(incline_station::EXIT_CONFIG);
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
                        eprintln!(
                            "incline: {} exited ({}); {}",
                            p.name,
                            code.map(|c| format!("code {c}"))
                                .unwrap_or_else(|| "killed by a signal".into()),
                            if config_error {
                                "a configuration error: not restarted".to_string()
                            } else if restart {
                                format!(
                                    "{} restarts within {:?}: giving up",
                                    p.recent.len(),
                                    r.window
                                )
                            } else {
                                "not restarted (policy)".to_string()
                            }
                        );
                        p.state = ProcState::Failed;
                        report.failed.push(p.name.clone());
                        if opts.until_complete {
                            stop_reason = "a process failed";
                            break 'main;
                        }
                        continue;
                    }
                    let k = p.recent.len() as u32;
                    let delay = r
                        .backoff_initial
                        .saturating_mul(1u32 << k.min(16))
                        .min(r.backoff_max);
                    eprintln!(
                        "incline: {} exited ({}); restarting in {:.1} s",
                        p.name,
                        code.map(|c| format!("code {c}"))
                            .unwrap_or_else(|| "killed by a signal".into()),
                        delay.as_secs_f64()
                    );
                    p.recent.push_back(now);
                    p.restarts += 1;
                    p.next_start = Some(now + delay);
                    p.state = ProcState::Waiting;
                    changed = true;
                }
                ProcState::Waiting => {
                    if p.next_start.map(|t| now >= t).unwrap_or(false) {
                        if let Err(e) = start(p) {
                            eprintln!("incline: {e:#}");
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
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = stop_reason;
    if let Some(cb) = &opts.before_shutdown {
        cb();
    }
    report.wall_s = started_at.elapsed().as_secs_f64();
    for p in procs.iter_mut() {
        if let Some(c) = &p.child {
            if let Some(cpu) = cpu_seconds(c.id()) {
                p.cpu_s = p.cpu_prev_s + cpu;
            }
        }
        report.cpu_s.insert(p.name.clone(), p.cpu_s);
    }
    shutdown(&mut procs, cfg);
    drop(node);
    for p in &procs {
        report.restarts.insert(p.name.clone(), p.restarts);
    }
    let _ = incline_ipc::cleanup_station(&station);
    report.files_left = incline_ipc::station_files(&station).unwrap_or_default();
    Ok(report)
}

/// CPU time of a running process, s: the sum of its threads' scheduler
/// run time (`/proc/PID/task/*/schedstat`, ns), or where that is missing
/// the user + system ticks of `/proc/PID/stat`. Ticks are sampled at 100 Hz
/// and so biased for processes that wake on a 10 ms grid (the paced
/// replays): the run time is exact. A thread that has exited no longer
/// counts (the station's threads live as long as their process).
pub(crate) fn cpu_seconds(pid: u32) -> Option<f64> {
    schedstat_seconds(pid).or_else(|| tick_seconds(pid))
}

fn schedstat_seconds(pid: u32) -> Option<f64> {
    let mut ns: u64 = 0;
    let mut any = false;
    for entry in std::fs::read_dir(format!("/proc/{pid}/task")).ok()? {
        let Ok(entry) = entry else { continue };
        let Ok(text) = std::fs::read_to_string(entry.path().join("schedstat")) else {
            continue;
        };
        if let Some(run) = text
            .split_whitespace()
            .next()
            .and_then(|f| f.parse::<u64>().ok())
        {
            ns = ns.saturating_add(run);
            any = true;
        }
    }
    any.then_some(ns as f64 * 1e-9)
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
                signal(c.id(), "TERM");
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
                            eprintln!("incline: {} ignored SIGTERM: killing it", p.name);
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
        let after = cpu_seconds(me).expect("cpu time");
        // 60 ms of wall time spinning is some time on a CPU, even on a
        // loaded machine.
        assert!(after > before, "{before} -> {after}");
        assert!(tick_seconds(me).is_some());
    }
}
