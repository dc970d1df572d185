//! `incline soak`: the real station (`incline run`, every real process)
//! for simulated days, with faults injected by PID on a schedule drawn from
//! a seed, and a verification of every recorded row against the offline
//! filter run on the same simulated stream.
//!
//! Inputs: sensor `i` streams the recording of `incline simulate --scenario
//! adl --segment SEG --seed S+i --duration D*86400` (segments rotate
//! trunk, pelvis, thigh), generated inside its acquisition
//! (`kind = "simulate"`), so nothing of the input is on disk.
//!
//! Recordings rotate per simulated hour (zstd); each closed hour is checked
//! as soon as it closes ([`verify`]) and then removed unless
//! `--keep-recordings`: a week of eight segments would be ~15 GB.
//!
//! Faults, one at a time, each waited out (the station whole again) before
//! the next. Their times are simulated (the recordings' progress); their
//! durations wall-clock (a hang is detected on the wall clock).

mod emulated;
mod faults;
mod plot;
mod verify;

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

pub use faults::FaultKind;

/// `incline soak` options (also the keys of `--config FILE.toml`).
#[derive(Debug, Clone, clap::Args)]
pub struct SoakArgs {
    /// Settings from a TOML file (keys as the long flags, with `_`); flags
    /// given on the command line override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Simulated sensors (one segment each).
    #[arg(long)]
    pub sensors: Option<usize>,
    /// Simulated days (fractions allowed: 0.0833 is two hours).
    #[arg(long)]
    pub days: Option<f64>,
    /// `max` (as fast as the station goes, lossless) or a factor of real time.
    #[arg(long)]
    pub speed: Option<String>,
    /// Fault kinds, comma-separated, or `all` (default) or `none`:
    /// kill-acquire, kill-worker, kill-publisher, hang-worker,
    /// hang-publisher, disk-full, kill-supervisor, unplug (with
    /// `--emulated`).
    #[arg(long)]
    pub faults: Option<String>,
    /// Faults per simulated hour on average (default 1).
    #[arg(long)]
    pub faults_per_hour: Option<f64>,
    /// Seed of the inputs and of the fault schedule.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output folder: soak.json, the plots, the station's state.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The station's `restart.hang_timeout_s` (default 2).
    #[arg(long)]
    pub hang_timeout_s: Option<f64>,
    /// Keep the recordings (by default each closed hour is removed once
    /// verified).
    #[arg(long)]
    pub keep_recordings: bool,
    /// Of the sensors, this many are emulated serial devices (`incline
    /// emulate`: Xbus, Shimmer, line protocol in turn) on pseudo-terminals,
    /// read live by the station, unplugged and replugged (fault `unplug`).
    #[arg(long)]
    pub emulated: Option<usize>,
    /// How much faster than real time the emulated devices stream
    /// (default: the soak's speed factor; 100 at `max`).
    #[arg(long)]
    pub emulated_speed: Option<f64>,
    /// The simulated sensors have gain errors (+2 %, -1.5 %, +1 % on x, y,
    /// z) and the station calibrates them online (`calibrate = true`);
    /// every row is checked against `incline estimate --calibrate`.
    #[arg(long)]
    pub calibrate: bool,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SoakFile {
    sensors: Option<usize>,
    days: Option<f64>,
    speed: Option<String>,
    faults: Option<String>,
    faults_per_hour: Option<f64>,
    seed: Option<u64>,
    out: Option<PathBuf>,
    hang_timeout_s: Option<f64>,
    keep_recordings: Option<bool>,
    emulated: Option<usize>,
    emulated_speed: Option<f64>,
    calibrate: Option<bool>,
}

/// Resolved settings.
#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    /// Sensors.
    pub sensors: usize,
    /// Simulated days.
    pub days: f64,
    /// Station speed.
    pub speed: String,
    /// Fault kinds on.
    pub kinds: Vec<FaultKind>,
    /// Mean faults per simulated hour.
    pub faults_per_hour: f64,
    /// Seed.
    pub seed: u64,
    /// Output folder.
    pub out: PathBuf,
    /// `restart.hang_timeout_s`.
    pub hang_timeout_s: f64,
    /// `restart.backoff_initial_s`.
    pub backoff_s: f64,
    /// Keep recordings.
    pub keep_recordings: bool,
    /// Calibrating simulated sensors with gain errors.
    pub calibrate: bool,
    /// Sensors that are emulated serial devices (the first ones).
    pub emulated: usize,
    /// Their speed factor.
    pub emulated_speed: f64,
}

impl Settings {
    fn resolve(a: &SoakArgs) -> Result<Self> {
        let f: SoakFile = match &a.config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                toml::from_str(&text).with_context(|| format!("in {}", p.display()))?
            }
            None => SoakFile::default(),
        };
        let sensors = a.sensors.or(f.sensors).unwrap_or(2);
        if !(1..=32).contains(&sensors) {
            bail!("sensors = {sensors}: give 1 to 32");
        }
        let days = a.days.or(f.days).unwrap_or(1.0);
        if !(days.is_finite() && days > 0.0 && days <= 366.0) {
            bail!("days = {days}: give a number of days > 0 (at most 366)");
        }
        let speed = a.speed.clone().or(f.speed).unwrap_or_else(|| "max".into());
        speed
            .parse::<incline_acquire::Speed>()
            .map_err(|e| anyhow::anyhow!("speed = {speed:?}: {e}"))?;
        let kinds =
            FaultKind::parse_list(a.faults.as_deref().or(f.faults.as_deref()).unwrap_or("all"))?;
        let faults_per_hour = a.faults_per_hour.or(f.faults_per_hour).unwrap_or(1.0);
        if !(faults_per_hour.is_finite() && (0.0..=60.0).contains(&faults_per_hour)) {
            bail!("faults_per_hour = {faults_per_hour}: give 0 to 60");
        }
        let hang_timeout_s = a.hang_timeout_s.or(f.hang_timeout_s).unwrap_or(2.0);
        if !(hang_timeout_s.is_finite() && (1.0..=60.0).contains(&hang_timeout_s)) {
            bail!("hang_timeout_s = {hang_timeout_s}: give 1 to 60");
        }
        let out = a
            .out
            .clone()
            .or(f.out)
            .ok_or_else(|| anyhow::anyhow!("--out: the soak's output folder is required"))?;
        let emulated = a.emulated.or(f.emulated).unwrap_or(0);
        if emulated > sensors {
            bail!("emulated = {emulated}: at most the number of sensors ({sensors})");
        }
        let paced: Option<f64> = speed.parse().ok();
        let emulated_speed = a
            .emulated_speed
            .or(f.emulated_speed)
            .or(paced)
            .unwrap_or(100.0);
        if !(emulated_speed.is_finite() && (0.1..=1000.0).contains(&emulated_speed)) {
            bail!("emulated_speed = {emulated_speed}: give 0.1 to 1000");
        }
        Ok(Self {
            emulated,
            emulated_speed,
            sensors,
            days,
            speed,
            kinds,
            faults_per_hour,
            seed: a.seed.or(f.seed).unwrap_or(1),
            out,
            hang_timeout_s,
            backoff_s: 0.2,
            keep_recordings: a.keep_recordings || f.keep_recordings.unwrap_or(false),
            calibrate: a.calibrate || f.calibrate.unwrap_or(false),
        })
    }

    /// Segment, sensor and `incline simulate` arguments of sensor `i`.
    fn sensor(&self, i: usize) -> (String, String, String) {
        let body = ["trunk", "pelvis", "thigh"][i % 3];
        let seg = format!("{body}{}", i + 1);
        let mut args = format!(
            "--scenario adl --segment {body} --seed {} --duration {}",
            self.seed + i as u64,
            fmt_num((self.days * 86_400.0).round())
        );
        if self.calibrate {
            args.push_str(" --gain 0.02,-0.015,0.01");
        }
        (seg, format!("s{}", i + 1), args)
    }
}

fn fmt_num(v: f64) -> String {
    if v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        format!("{v}")
    }
}

/// One resource reading of one process.
#[derive(Debug, Clone, Serialize)]
pub struct ResourceSample {
    /// Simulated hours.
    pub sim_h: f64,
    /// Process name (`worker/trunk1`, `supervisor`).
    pub process: String,
    /// Role: acquire, worker, publisher, supervisor.
    pub role: String,
    /// Its pid (a restarted process is another incarnation).
    pub pid: u32,
    /// Resident set, MB.
    pub rss_mb: f64,
    /// Anonymous resident memory, MB.
    pub anon_mb: f64,
    /// Open file descriptors.
    pub fds: u64,
    /// Threads.
    pub threads: u64,
}

fn read_resources(pid: u32) -> Option<(f64, f64, u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb = |key: &str| -> f64 {
        status
            .lines()
            .find(|l| l.starts_with(key))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    let fds = persistent_fds(pid)?;
    Some((
        kb("VmRSS:") / 1024.0,
        kb("RssAnon:") / 1024.0,
        fds,
        kb("Threads:") as u64,
    ))
}

/// Open descriptors of `pid` that outlive the operation that opened them.
/// Two kinds exist only for the length of one: a checkpoint's or
/// position's spare file (`*.tmp`, open while it is written, then
/// swapped in) and one epoll instance (a wait for acknowledgements creates its
/// WaitSet and drops it after); sampled hourly, they would show as growth
/// by chance. Neither is counted, except a second or further epoll
/// instance, which would be a leak.
fn persistent_fds(pid: u32) -> Option<u64> {
    let dir = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?;
    let (mut n, mut epoll) = (0u64, 0u64);
    for e in dir.flatten() {
        let target = std::fs::read_link(e.path())
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        if target == "anon_inode:[eventpoll]" {
            epoll += 1;
        } else if !target.ends_with(".tmp") {
            n += 1;
        }
    }
    Some(n + epoll.saturating_sub(1))
}

/// What a process's descriptors point to (sorted), for a report of growth.
fn fd_targets(pid: u32) -> Vec<String> {
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/fd")) else {
        return Vec::new();
    };
    let mut v: Vec<String> = dir
        .flatten()
        .filter_map(|e| std::fs::read_link(e.path()).ok())
        .map(|p| p.display().to_string())
        .collect();
    v.sort();
    v
}

/// Keeps each process's descriptor list at its baseline (that of
/// [`growth`]); when one has more descriptors later, writes both lists to
/// `DIR/fds/<process>-<pid>.txt` (once per process) so the report's fd
/// growth can be traced.
struct FdWatch {
    base_h: f64,
    first_h: BTreeMap<u32, f64>,
    base: BTreeMap<u32, (u64, Vec<String>)>,
    written: std::collections::BTreeSet<u32>,
}

impl FdWatch {
    fn new(base_h: f64) -> Self {
        Self {
            base_h,
            first_h: BTreeMap::new(),
            base: BTreeMap::new(),
            written: Default::default(),
        }
    }

    fn observe(&mut self, out: &Path, process: &str, pid: u32, fds: u64, sim_h: f64) {
        let first = *self.first_h.entry(pid).or_insert(sim_h);
        if sim_h < self.base_h.max(first + 1.0) {
            return;
        }
        let (n0, list0) = self
            .base
            .entry(pid)
            .or_insert_with(|| (fds, fd_targets(pid)));
        if fds <= *n0 || self.written.contains(&pid) {
            return;
        }
        let now = fd_targets(pid);
        let dir = out.join("fds");
        let _ = std::fs::create_dir_all(&dir);
        let text = format!(
            "# {process} pid {pid}: {n0} descriptors at first, {fds} at simulated hour {sim_h}\n# first:\n{}\n# now:\n{}\n",
            list0.join("\n"),
            now.join("\n")
        );
        let name = format!("{}-{pid}.txt", process.replace('/', "_"));
        if std::fs::write(dir.join(name), text).is_ok() {
            tracing::warn!(
                process,
                pid,
                from = *n0,
                to = fds,
                sim_h,
                "a process has more open descriptors than at its start"
            );
        }
        self.written.insert(pid);
    }
}

/// The station's `status.json`, as much as the soak reads.
#[derive(Debug, Clone, Default, Deserialize)]
struct Status {
    #[serde(default)]
    pids: BTreeMap<String, u32>,
    #[serde(default)]
    restarts: BTreeMap<String, u64>,
    #[serde(default)]
    hangs: BTreeMap<String, u64>,
    #[serde(default)]
    processes: BTreeMap<String, ProcStatus>,
}

#[derive(Debug, Clone, Default, Deserialize)]
struct ProcStatus {
    #[serde(default)]
    state: String,
    /// The backoff the supervisor waited before this start, s.
    #[serde(default)]
    backoff_s: Option<f64>,
}

fn read_status(state_dir: &Path) -> Status {
    std::fs::read_to_string(state_dir.join("status.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default()
}

/// A p99 of the end-to-end latency over one simulated hour.
#[derive(Debug, Clone, Serialize)]
pub struct LatencyPoint {
    /// Simulated hours at the end of the interval.
    pub sim_h: f64,
    /// p99, ms (from the histogram's buckets: an upper bound).
    pub p99_ms: f64,
    /// Rows in the interval.
    pub rows: u64,
}

/// Cumulative end-to-end histogram from /metrics: (upper bound s, count).
fn scrape_latency(addr: std::net::SocketAddr) -> Option<Vec<(f64, f64)>> {
    let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    s.write_all(b"GET /metrics HTTP/1.0\r\nHost: soak\r\n\r\n")
        .ok()?;
    let mut body = String::new();
    s.read_to_string(&mut body).ok()?;
    let mut by_le: BTreeMap<u64, (f64, f64)> = BTreeMap::new();
    for line in body.lines() {
        if !line.starts_with("incline_latency_seconds_bucket{")
            || !line.contains("stage=\"end_to_end\"")
        {
            continue;
        }
        let le = line.split("le=\"").nth(1)?.split('"').next()?;
        let le: f64 = if le == "+Inf" {
            f64::INFINITY
        } else {
            le.parse().ok()?
        };
        let v: f64 = line.rsplit(' ').next()?.parse().ok()?;
        let e = by_le.entry(le.to_bits()).or_insert((le, 0.0));
        e.1 += v;
    }
    let mut v: Vec<(f64, f64)> = by_le.into_values().collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    (!v.is_empty()).then_some(v)
}

fn p99_between(prev: &[(f64, f64)], now: &[(f64, f64)]) -> Option<(f64, u64)> {
    if prev.len() != now.len() {
        return None;
    }
    let d: Vec<(f64, f64)> = now
        .iter()
        .zip(prev)
        .map(|(n, p)| (n.0, (n.1 - p.1).max(0.0)))
        .collect();
    let total = d.last()?.1;
    if total <= 0.0 {
        return None;
    }
    let want = 0.99 * total;
    let le = d.iter().find(|(_, c)| *c >= want).map(|x| x.0)?;
    Some((le, total as u64))
}

/// A running station (`incline run`), its stderr in a log file.
struct StationProc {
    child: Child,
}

fn start_station(station_file: &Path, log: &Path) -> Result<StationProc> {
    let exe = std::env::current_exe().context("finding the incline binary")?;
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    let child = Command::new(exe)
        .arg("run")
        .arg(station_file)
        // station.log in the soak's own format.
        .env(
            incline_telemetry::log::FORMAT_ENV,
            incline_telemetry::log::format().name(),
        )
        .stdin(Stdio::null())
        .stdout(log.try_clone().context("log")?)
        .stderr(log)
        .spawn()
        .context("starting incline run")?;
    Ok(StationProc { child })
}

/// Processes whose command line names `needle` (the station file), other
/// than this one.
fn processes_naming(needle: &str) -> Vec<u32> {
    // This process and those that started it (a `timeout`, a shell) name
    // the output folder too.
    let mut mine = vec![std::process::id()];
    let mut p = std::process::id();
    while let Some(parent) = parent_of(p).filter(|&q| q > 1 && !mine.contains(&q)) {
        mine.push(parent);
        p = parent;
    }
    let mut v = Vec::new();
    let Ok(rd) = std::fs::read_dir("/proc") else {
        return v;
    };
    for e in rd.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        if mine.contains(&pid) {
            continue;
        }
        let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
            continue;
        };
        let text = String::from_utf8_lossy(&cmd);
        // A zombie has an empty command line and holds nothing.
        if text.contains(needle) {
            v.push(pid);
        }
    }
    v
}

fn parent_of(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit(')')
        .next()?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

use incline_supervisor::guard::signal;

/// The report (`DIR/soak.json`).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Sensors.
    pub sensors: usize,
    /// Simulated days.
    pub days: f64,
    /// Speed.
    pub speed: String,
    /// Seed.
    pub seed: u64,
    /// Whether the simulated sensors were calibrated online.
    pub calibrate: bool,
    /// Per sensor: segment and the `incline simulate` arguments that
    /// reproduce its input.
    pub inputs: Vec<BTreeMap<String, String>>,
    /// Faults injected, per kind.
    pub faults: BTreeMap<String, u64>,
    /// Kinds asked for but skipped, and why.
    pub faults_skipped: BTreeMap<String, String>,
    /// Every fault: kind, target, simulated time, wall duration, outcome.
    pub fault_log: Vec<faults::FaultRecord>,
    /// Rows the offline filter gives for the inputs.
    pub rows_expected: u64,
    /// Rows recorded (all segments).
    pub rows_recorded: u64,
    /// Expected rows not recorded.
    pub rows_lost: u64,
    /// Of those, rows no gap record accounts for.
    pub rows_lost_unaccounted: u64,
    /// Lost rows by the gap records' cause.
    pub rows_lost_by_cause: BTreeMap<String, u64>,
    /// Lost rows by the fault kind before them.
    pub rows_lost_by_fault: BTreeMap<String, u64>,
    /// Rows recorded twice (or with a time not after the previous row).
    pub duplicates: u64,
    /// Recorded rows that are no row of the offline filter's output.
    pub rows_unexpected: u64,
    /// Torn or partial lines (and bytes of torn zstd tails).
    pub torn_lines: u64,
    /// Rows with a NaN or infinite value.
    pub nan_rows: u64,
    /// Gaps whose first row after is not flagged GAP_BEFORE.
    pub gaps_unflagged: u64,
    /// Rows identical to the offline filter's, byte for byte.
    pub rows_identical: u64,
    /// The recovery window: after a gap, estimates may differ from the
    /// offline filter's until they are within tolerance, for at most this
    /// long (simulated s).
    pub recovery_window_s: f64,
    /// Longest recovery seen, simulated s.
    pub recovery_max_s: f64,
    /// When it began, simulated hours.
    pub recovery_max_at_h: Option<f64>,
    /// Rows outside tolerance outside a recovery window.
    pub rows_diverged: u64,
    /// Rows outside tolerance outside a recovery window of a segment whose
    /// worker lost input samples upstream (a live stream it could not keep
    /// up with): the offline filter saw samples it did not. Not a failure.
    pub rows_differ_after_upstream_loss: u64,
    /// Those rows, in runs (segment, first and last t, worst differences).
    pub divergences: Vec<verify::Divergence>,
    /// Runs of lost rows gap records do not account for (each a failure).
    pub unaccounted_spans: Vec<verify::Unaccounted>,
    /// The emulated serial devices: what each sent, what the station read.
    pub emulated: Vec<emulated::EmulatedReport>,
    /// Worker restarts checked: offset resumed within its sd of one the
    /// recording showed before the crash (the checkpoint's).
    pub offset_resumes_checked: u64,
    /// Worst over them of |offset after - the closest offset recorded in
    /// the `verify::RESUME_LOOKBACK_S` before the gap| / that row's sd.
    pub offset_resume_worst_sd: f64,
    /// How far behind the row before the gap that closest recorded offset
    /// lay, worst case, simulated s: how old the checkpoints resumed were.
    pub offset_resume_behind_s: f64,
    /// RSS growth after the first simulated day (or quarter of the run),
    /// max per role, MB: per process, the median of its last three hourly
    /// readings minus that of its first three after the baseline (a
    /// restarted process: an hour after its start), over the processes
    /// with at least six readings after it (`growth_processes`).
    pub rss_growth_mb: BTreeMap<String, f64>,
    /// The same for anonymous (private) resident memory, MB: what a leak
    /// grows. RSS also counts the pages of the bounded shared-memory pools
    /// as a process first touches them, which it may do for hours after
    /// its start; the run fails on anonymous growth over 5 MB.
    pub anon_growth_mb: BTreeMap<String, f64>,
    /// Processes the growth figures cover, and those too short-lived for
    /// them (replaced within six simulated hours of their baseline).
    pub growth_processes: u64,
    /// See `growth_processes`.
    pub growth_processes_short_lived: u64,
    /// Open-descriptor growth after the same point, max over processes
    /// (without the descriptors open only during one operation: see
    /// `persistent_fds`).
    pub fd_growth: i64,
    /// The same, max per role.
    pub fd_growth_by_role: BTreeMap<String, i64>,
    /// Thread growth after the same point, max over processes.
    pub thread_growth: i64,
    /// RSS growth relative to the baseline, max per role, percent.
    pub rss_growth_percent: BTreeMap<String, f64>,
    /// p99 end-to-end latency, first and last simulated day, ms, and the
    /// drift between them, percent.
    pub p99_first_ms: Option<f64>,
    /// See `p99_first_ms`.
    pub p99_last_ms: Option<f64>,
    /// See `p99_first_ms`.
    pub p99_drift_percent: Option<f64>,
    /// Station files left in /dev/shm and iceoryx2's folders after the stop.
    pub shm_left: Vec<String>,
    /// Station processes left after the stop.
    pub processes_left: u64,
    /// Hangs the station detected (status.json and the supervisor's log).
    pub hangs_detected: u64,
    /// Hangs injected and detected within hang_timeout_s + backoff (+ one
    /// supervision interval and heartbeat).
    pub hangs_in_time: u64,
    /// Longest time from SIGSTOP to the hung process replaced, s.
    pub hang_detect_max_s: Option<f64>,
    /// Process restarts the station made.
    pub restarts: u64,
    /// Simulated hours covered.
    pub sim_hours: f64,
    /// Wall time, s.
    pub wall_s: f64,
    /// Recorded rows per wall second (all segments).
    pub samples_per_s: f64,
    /// Problems that make the run fail.
    pub failures: Vec<String>,
    /// Everything held.
    pub ok: bool,
}

/// Run `incline soak`; the exit code is 0 only when the report is ok.
pub fn run(a: &SoakArgs) -> Result<bool> {
    let s = Settings::resolve(a)?;
    std::fs::create_dir_all(&s.out).with_context(|| format!("creating {}", s.out.display()))?;
    let out = s
        .out
        .canonicalize()
        .with_context(|| format!("resolving {}", s.out.display()))?;
    let state_dir = out.join("state");
    let record_dir = out.join("recordings");
    for d in [&state_dir, &record_dir] {
        if d.exists() {
            bail!(
                "{}: a soak output folder is used once (remove it or give another --out)",
                d.display()
            );
        }
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let t0 = Instant::now();
    let mut skipped = BTreeMap::new();
    // The recording disk: a tmpfs of its own when we may mount one (the
    // disk-full fault fills it for a while).
    let tmpfs = if s.kinds.contains(&FaultKind::DiskFull) && s.keep_recordings {
        skipped.insert(
            FaultKind::DiskFull.name().to_string(),
            "--keep-recordings keeps them on the disk; the disk-full fault needs a tmpfs of its own".into(),
        );
        false
    } else if s.kinds.contains(&FaultKind::DiskFull) {
        match faults::mount_tmpfs(&record_dir) {
            Ok(()) => true,
            Err(why) => {
                tracing::warn!(%why, "the disk-full fault is skipped");
                skipped.insert(FaultKind::DiskFull.name().to_string(), why);
                false
            }
        }
    } else {
        false
    };
    if s.kinds.contains(&FaultKind::Unplug) && s.emulated == 0 {
        skipped.insert(
            FaultKind::Unplug.name().to_string(),
            "no emulated serial devices to unplug (--emulated K)".into(),
        );
    }
    let result = soak(&s, &out, &state_dir, &record_dir, skipped, t0);
    if tmpfs {
        faults::unmount_tmpfs(&record_dir);
    }
    let report = result?;
    let text = serde_json::to_string_pretty(&report).context("encoding the report")?;
    std::fs::write(out.join("soak.json"), format!("{text}\n"))
        .with_context(|| format!("writing {}", out.join("soak.json").display()))?;
    println!("{text}");
    Ok(report.ok)
}

fn free_port() -> Result<std::net::SocketAddr> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    l.local_addr().context("finding a free port")
}

fn soak(
    s: &Settings,
    out: &Path,
    state_dir: &Path,
    record_dir: &Path,
    mut skipped: BTreeMap<String, String>,
    t0: Instant,
) -> Result<Report> {
    let name = format!("soak{}", std::process::id() % 100_000);
    let metrics = free_port()?;
    let mut station = format!(
        "# Written by incline soak.\n[station]\nname = \"{name}\"\nstate_dir = \"{}\"\nrecord_dir = \"{}\"\nmetrics = \"{metrics}\"\n\n[restart]\npolicy = \"always\"\nmax_restarts = 1000\nwindow_s = 60\nbackoff_initial_s = {}\nbackoff_max_s = 2\nhang_timeout_s = {}\n\n[recording]\nrotate = \"hour\"\ncompression = \"zstd\"\n",
        state_dir.display(),
        record_dir.display(),
        s.backoff_s,
        s.hang_timeout_s
    );
    let mut inputs = Vec::new();
    let mut checks = Vec::new();
    let mut devices: Vec<emulated::Emulated> = Vec::new();
    for i in 0..s.sensors {
        let (seg, sensor, args) = s.sensor(i);
        if i < s.emulated {
            let body = ["trunk", "pelvis", "thigh"][i % 3];
            let d = emulated::Emulated::start(
                i,
                &seg,
                &sensor,
                body,
                s.seed + i as u64,
                s.emulated_speed,
                out,
                state_dir,
            )?;
            station.push_str(&d.station_toml());
            inputs.push(BTreeMap::from([
                ("segment".to_string(), seg.clone()),
                ("sensor".to_string(), sensor.clone()),
                ("emulate".to_string(), d.command_line()),
            ]));
            devices.push(d);
            continue;
        }
        station.push_str(&format!(
            "\n[[sensor]]\nname = \"{sensor}\"\nkind = \"simulate\"\nsimulate = \"{args}\"\nspeed = \"{}\"\ncalibrate = {}\n\n[[segment]]\nname = \"{seg}\"\nsensor = \"{sensor}\"\n",
            s.speed, s.calibrate
        ));
        let cfg = crate::simulate::config_from_args(&args)?;
        inputs.push(BTreeMap::from([
            ("segment".to_string(), seg.clone()),
            ("sensor".to_string(), sensor.clone()),
            ("simulate".to_string(), format!("incline simulate {args}")),
        ]));
        checks.push(verify::SegmentCheck::start(
            &seg,
            &cfg,
            record_dir,
            !s.keep_recordings,
            s.calibrate,
        )?);
    }
    let station_file = out.join("station.toml");
    std::fs::write(&station_file, &station)
        .with_context(|| format!("writing {}", station_file.display()))?;
    let log = out.join("station.log");
    // Every station process names a path under the output folder (the
    // station file, its checkpoint, position or recording folder).
    let needle = out.to_string_lossy().to_string();
    let total_h = s.days * 24.0;
    // The soak's clock: the simulated sensors' progress (the emulated
    // stream at their own pace beside them), or the emulated ones' when
    // every sensor is emulated.
    let end_t: f64 = if checks.is_empty() {
        s.days * 86_400.0
    } else {
        checks.iter().map(|c| c.last_t()).fold(0.0, f64::max)
    };
    let mut schedule = faults::schedule(s, &skipped, total_h);
    tracing::info!(
        faults = schedule.len(),
        sensors = s.sensors,
        days = s.days,
        "soak starting"
    );

    let mut proc = start_station(&station_file, &log)?;
    let mut samples: Vec<ResourceSample> = Vec::new();
    let mut fd_watch = FdWatch::new(baseline_h(total_h));
    let mut latency: Vec<LatencyPoint> = Vec::new();
    let mut fault_log: Vec<faults::FaultRecord> = Vec::new();
    let mut last_scrape: Option<Vec<(f64, f64)>> = None;
    let mut next_hour = 1.0f64;
    let mut failures: Vec<String> = Vec::new();
    let mut hang_detect: Vec<f64> = Vec::new();
    let mut hangs_in_time = 0u64;
    let mut extra_restarts = 0u64;
    let mut extra_hangs = 0u64;
    let mut last_progress = (0.0f64, Instant::now());
    let mut fault_done = Instant::now();
    // SIGINT/SIGTERM: stop the station (it runs in a session of its own, so
    // a terminal's ^C does not reach it), then give up without a report.
    incline_ipc::install_termination_handler();
    let mut interrupted = None;
    loop {
        std::thread::sleep(Duration::from_millis(100));
        if incline_ipc::termination_requested() {
            interrupted = Some(next_hour - 1.0);
            break;
        }
        if let Ok(Some(st)) = proc.child.try_wait() {
            failures.push(format!("the station exited by itself ({st})"));
            break;
        }
        for c in checks.iter_mut() {
            c.poll()?;
        }
        let progress = if checks.is_empty() {
            devices
                .iter()
                .map(|d| emulated::progress_t(record_dir, &d.seg))
                .fold(f64::INFINITY, f64::min)
        } else {
            checks
                .iter()
                .map(|c| c.progress_t())
                .fold(f64::INFINITY, f64::min)
        };
        for d in devices.iter_mut() {
            if !d.running() {
                failures.push(format!("the emulator of {} exited by itself", d.sensor));
            }
        }
        if failures.iter().any(|f| f.starts_with("the emulator")) {
            break;
        }
        let sim_h = progress / 3600.0;
        if progress > last_progress.0 {
            last_progress = (progress, Instant::now());
        } else if last_progress.1.elapsed() > Duration::from_secs(120) {
            failures.push(format!(
                "no progress for 120 s at simulated hour {sim_h:.2}: the station is stuck"
            ));
            break;
        }
        while sim_h >= next_hour || (progress >= end_t && next_hour <= total_h + 1.0) {
            let st = read_status(state_dir);
            let mut procs: Vec<(String, u32)> = st.pids.clone().into_iter().collect();
            procs.push(("supervisor".into(), proc.child.id()));
            for (pname, pid) in procs {
                if let Some((rss, anon, fds, threads)) = read_resources(pid) {
                    fd_watch.observe(out, &pname, pid, fds, next_hour);
                    samples.push(ResourceSample {
                        pid,
                        sim_h: next_hour,
                        role: pname.split('/').next().unwrap_or("?").to_string(),
                        process: pname,
                        rss_mb: rss,
                        anon_mb: anon,
                        fds,
                        threads,
                    });
                }
            }
            if let Some(now) = scrape_latency(metrics) {
                if let Some(prev) = &last_scrape {
                    if let Some((le, rows)) = p99_between(prev, &now) {
                        latency.push(LatencyPoint {
                            sim_h: next_hour,
                            p99_ms: le * 1e3,
                            rows,
                        });
                    }
                }
                last_scrape = Some(now);
            }
            next_hour += 1.0;
            if progress >= end_t {
                break;
            }
        }
        // A fault on a station that is whole again and has beaten since
        // (two heartbeat intervals after the last fault's recovery).
        let settled = fault_done.elapsed() >= Duration::from_millis(1100);
        let input_done = progress >= end_t;
        if input_done {
            // Faults fell behind their schedule (at full speed each takes
            // seconds of wall time while the input races on): a kind not
            // injected yet comes now, on the station that has all its input
            // (it must still lose and duplicate nothing); a second fault of
            // a kind already seen is dropped, and so is an unplug (a device
            // that has sent everything cannot show it came back: reported
            // not reached, as before).
            schedule.retain(|f| {
                f.kind != FaultKind::Unplug && !fault_log.iter().any(|r| r.kind == f.kind.name())
            });
        }
        if let Some(f) = schedule.first() {
            if (sim_h >= f.at_h || input_done) && settled {
                let f = schedule.remove(0);
                let before = read_status(state_dir);
                let at_t: BTreeMap<String, f64> = checks
                    .iter()
                    .map(|c| (c.segment().to_string(), c.progress_t()))
                    .chain(
                        devices
                            .iter()
                            .map(|d| (d.seg.clone(), emulated::progress_t(record_dir, &d.seg))),
                    )
                    .collect();
                let rec = faults::inject(
                    &f,
                    s,
                    state_dir,
                    record_dir,
                    &station_file,
                    &log,
                    &mut proc,
                    &mut devices,
                    sim_h,
                    at_t,
                )?;
                if f.kind == FaultKind::KillSupervisor {
                    // The new supervisor's counters start at zero.
                    extra_restarts += before.restarts.values().sum::<u64>();
                    extra_hangs += before.hangs.values().sum::<u64>();
                }
                if let Some(d) = rec.detect_s {
                    hang_detect.push(d);
                    if rec.in_time {
                        hangs_in_time += 1;
                    }
                }
                if let Some(p) = &rec.problem {
                    failures.push(format!(
                        "{} at simulated hour {:.2}: {p}",
                        f.kind.name(),
                        sim_h
                    ));
                }
                fault_log.push(rec);
                fault_done = Instant::now();
            }
        }
        if input_done && schedule.is_empty() {
            break;
        }
    }
    // The emulated devices stop first (unplugged for good), and the station
    // records what it read of them before it stops.
    let mut device_stats = Vec::new();
    for d in devices.iter_mut() {
        match d.stop() {
            Ok(st) => device_stats.push(Some(st)),
            Err(e) => {
                failures.push(format!("emulator of {}: {e:#}", d.sensor));
                device_stats.push(None);
            }
        }
    }
    if !devices.is_empty() {
        let mut last: Vec<f64> = Vec::new();
        let mut still_since = Instant::now();
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(30) {
            let now: Vec<f64> = devices
                .iter()
                .map(|d| emulated::progress_t(record_dir, &d.seg))
                .collect();
            if now != last {
                last = now;
                still_since = Instant::now();
            } else if still_since.elapsed() >= Duration::from_millis(1500) {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    // Stop as systemd does: SIGTERM, then SIGCONT.
    let pid = proc.child.id();
    let final_status = read_status(state_dir);
    signal(pid, rustix::process::Signal::TERM);
    signal(pid, rustix::process::Signal::CONT);
    let stop_t = Instant::now();
    let mut stopped = false;
    while stop_t.elapsed() < Duration::from_secs(30) {
        if let Ok(Some(_)) = proc.child.try_wait() {
            stopped = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    if !stopped {
        failures.push("the station did not stop within 30 s of SIGTERM".into());
        signal(pid, rustix::process::Signal::KILL);
        let _ = proc.child.wait();
    }
    if let Some(h) = interrupted {
        anyhow::bail!(
            "interrupted at about simulated hour {h:.0}: the station is stopped{}; no report (the run is incomplete)",
            if stopped { "" } else { " (killed: it did not stop within 30 s)" }
        );
    }
    let wall_s = t0.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(300));
    let left = processes_naming(&needle);
    let station_ipc =
        incline_ipc::Station::new(&name).context("the station's shared-memory name")?;
    let shm_left: Vec<String> = incline_ipc::station_files(&station_ipc)
        .unwrap_or_default()
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    for pid in &left {
        signal(*pid, rustix::process::Signal::KILL);
    }

    // The emulated segments, against their raw recordings, now whole.
    let mut device_reports = Vec::new();
    for (d, st) in devices.iter().zip(&device_stats) {
        let rate = emulated::rate_hz(d.protocol);
        checks.push(verify::SegmentCheck::start_raw(
            &d.seg,
            &d.raw_path,
            rate,
            record_dir,
        )?);
        let (read, raw_gaps) = match emulated::raw_counts(&d.raw_path) {
            Ok(c) => c,
            Err(e) => {
                failures.push(format!("raw recording of {}: {e:#}", d.sensor));
                (0, 0)
            }
        };
        if let Some(st) = st {
            device_reports.push(emulated::EmulatedReport {
                segment: d.seg.clone(),
                sensor: d.sensor.clone(),
                protocol: d.protocol.to_string(),
                emulate: d.command_line(),
                speed: st.speed,
                wall_s: st.wall_s,
                samples_sent: st.samples_sent,
                samples_read: read,
                samples_not_read: st.samples_sent.saturating_sub(read),
                raw_gaps,
                unplugs: st.unplugs.len() as u64,
                writes_dropped: st.writes_dropped,
            });
        }
    }
    // Verification of what is left (the last hours, the open files).
    let mut totals = verify::Totals::default();
    let mut episodes = Vec::new();
    let mut divergences = Vec::new();
    let mut lost_by_fault: BTreeMap<String, u64> = BTreeMap::new();
    for c in checks.into_iter() {
        let r = c.finish()?;
        // A lost span goes to the last fault injected before its first row
        // (by that segment's recorded time then).
        for (t, rows) in &r.totals.lost_spans {
            let kind = fault_log
                .iter()
                .rev()
                .find(|f| f.at_t.get(&r.seg).is_some_and(|at| *at <= *t + 1e-6))
                .map(|f| f.kind.clone())
                .unwrap_or_else(|| "none".into());
            *lost_by_fault.entry(kind).or_default() += rows;
        }
        totals.add(&r.totals);
        episodes.extend(r.episodes);
        divergences.extend(r.divergences);
    }

    let mut faults_count: BTreeMap<String, u64> = BTreeMap::new();
    for f in &fault_log {
        *faults_count.entry(f.kind.clone()).or_default() += 1;
    }
    for k in &s.kinds {
        if !faults_count.contains_key(k.name()) && !skipped.contains_key(k.name()) {
            skipped.insert(
                k.name().into(),
                "not reached (the run was shorter than its schedule)".into(),
            );
        }
    }
    // Resources: growth after the baseline hour.
    let base_h = baseline_h(total_h);
    let (
        rss_growth,
        rss_growth_pct,
        fd_growth_by_role,
        thread_growth,
        (growth_processes, growth_short),
        anon_growth,
    ) = growth(&samples, base_h);
    let fd_growth = fd_growth_by_role.values().copied().max().unwrap_or(0);
    let day = |from: f64, to: f64| -> Option<f64> {
        let v: Vec<f64> = latency
            .iter()
            .filter(|p| p.sim_h > from && p.sim_h <= to)
            .map(|p| p.p99_ms)
            .collect();
        (!v.is_empty()).then(|| median(v))
    };
    let span = total_h.min(24.0);
    let p99_first = day(0.0, span);
    let p99_last = day(total_h - span, total_h + 1.0);
    let p99_drift = match (p99_first, p99_last) {
        (Some(a), Some(b)) if a > 0.0 => Some((b - a) / a * 100.0),
        _ => None,
    };
    let hangs_detected = extra_hangs + final_status.hangs.values().sum::<u64>();
    let restarts = extra_restarts + final_status.restarts.values().sum::<u64>();
    let recovery_window_s = verify::RECOVERY_WINDOW_S;
    let longest = episodes
        .iter()
        .max_by(|a, b| a.duration_s.total_cmp(&b.duration_s));
    let recovery_max_s = longest.map_or(0.0, |e| e.duration_s);
    let recovery_max_at_h = longest.map(|e| e.start_t / 3600.0);

    let mut check = |cond: bool, what: String| {
        if !cond {
            failures.push(what);
        }
    };
    check(
        totals.lost_unaccounted == 0,
        format!(
            "{} lost rows no gap record accounts for",
            totals.lost_unaccounted
        ),
    );
    check(
        totals.duplicates == 0,
        format!("{} duplicated rows", totals.duplicates),
    );
    check(
        totals.unexpected == 0,
        format!(
            "{} recorded rows that the offline filter does not give",
            totals.unexpected
        ),
    );
    check(
        totals.torn == 0,
        format!("{} torn or partial lines", totals.torn),
    );
    check(totals.nan == 0, format!("{} rows with NaN", totals.nan));
    check(
        totals.gaps_unflagged == 0,
        format!(
            "{} gaps not flagged in the row after them",
            totals.gaps_unflagged
        ),
    );
    check(
        totals.diverged == 0,
        format!(
            "{} rows differ from the offline filter outside a recovery window",
            totals.diverged
        ),
    );
    check(
        totals.offset_resume_worst <= 1.0,
        format!(
            "an offset resumed {:.2} sd away from every offset recorded in the {:.0} s before the restart",
            totals.offset_resume_worst,
            verify::RESUME_LOOKBACK_S
        ),
    );
    check(
        left.is_empty(),
        format!("{} station processes left after the stop", left.len()),
    );
    check(
        shm_left.is_empty(),
        format!("{} station files left in shared memory", shm_left.len()),
    );
    check(
        fd_growth <= 0,
        format!("open descriptors grew by {fd_growth}"),
    );
    for (role, g) in &anon_growth {
        check(
            *g <= 5.0,
            format!("anonymous memory of {role} grew by {g:.1} MB after the baseline"),
        );
    }
    let report = Report {
        sensors: s.sensors,
        days: s.days,
        speed: s.speed.clone(),
        seed: s.seed,
        calibrate: s.calibrate,
        inputs,
        faults: faults_count,
        faults_skipped: skipped,
        fault_log: fault_log.clone(),
        rows_expected: totals.expected,
        rows_recorded: totals.recorded,
        rows_lost: totals.lost,
        rows_lost_unaccounted: totals.lost_unaccounted,
        rows_lost_by_cause: totals.lost_by_cause.clone(),
        rows_lost_by_fault: lost_by_fault,
        duplicates: totals.duplicates,
        rows_unexpected: totals.unexpected,
        torn_lines: totals.torn,
        nan_rows: totals.nan,
        gaps_unflagged: totals.gaps_unflagged,
        rows_identical: totals.identical,
        recovery_window_s,
        recovery_max_s,
        recovery_max_at_h,
        rows_diverged: totals.diverged,
        rows_differ_after_upstream_loss: totals.differ_after_upstream_loss,
        divergences,
        unaccounted_spans: totals.unaccounted.clone(),
        emulated: device_reports,
        offset_resumes_checked: totals.offset_resumes,
        offset_resume_worst_sd: totals.offset_resume_worst,
        offset_resume_behind_s: totals.offset_resume_behind_s,
        rss_growth_mb: rss_growth,
        anon_growth_mb: anon_growth,
        growth_processes,
        growth_processes_short_lived: growth_short,
        fd_growth,
        fd_growth_by_role,
        thread_growth,
        rss_growth_percent: rss_growth_pct,
        p99_first_ms: p99_first,
        p99_last_ms: p99_last,
        p99_drift_percent: p99_drift,
        shm_left,
        processes_left: left.len() as u64,
        hangs_detected,
        hangs_in_time,
        hang_detect_max_s: hang_detect.iter().copied().reduce(f64::max),
        restarts,
        sim_hours: total_h,
        wall_s,
        samples_per_s: totals.recorded as f64 / wall_s.max(1e-9),
        ok: failures.is_empty(),
        failures,
    };
    plot::write_plots(out, &samples, &latency, &fault_log)?;
    write_resources(out, &samples)?;
    Ok(report)
}

/// Every hourly reading, `DIR/resources.csv`, for the growth figures to be
/// checked or recomputed.
fn write_resources(out: &Path, samples: &[ResourceSample]) -> Result<()> {
    let mut t = String::from("sim_h,process,role,pid,rss_mb,anon_mb,fds,threads\n");
    for r in samples {
        t.push_str(&format!(
            "{},{},{},{},{:.3},{:.3},{},{}\n",
            r.sim_h, r.process, r.role, r.pid, r.rss_mb, r.anon_mb, r.fds, r.threads
        ));
    }
    let path = out.join("resources.csv");
    std::fs::write(&path, t).with_context(|| format!("writing {}", path.display()))
}

/// The simulated hour after which resources must not grow: the first day,
/// or a quarter of a run of two days or less.
fn baseline_h(total_h: f64) -> f64 {
    if total_h > 48.0 {
        24.0
    } else {
        (total_h / 4.0).ceil().max(1.0)
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

type Growth = (
    BTreeMap<String, f64>,
    BTreeMap<String, f64>,
    BTreeMap<String, i64>,
    i64,
    (u64, u64),
    BTreeMap<String, f64>,
);

/// Readings of one process a growth is measured over at the least, after
/// its baseline: fewer, and a restarted process is too short-lived to tell
/// growth from its start-up.
const GROWTH_MIN_SAMPLES: usize = 6;

/// Per process incarnation (pid), from the baseline hour on (or, for one
/// started later, an hour after its start: its warm-up is not growth): the
/// median of its last three hourly readings minus the median of its first
/// three. Medians, because a reading can fall on a moment (a peer being
/// replaced, a resumed simulation still skipping to its position at
/// start-up) that says nothing about growth; a leak moves both the last
/// readings and their median. Processes with fewer than
/// [`GROWTH_MIN_SAMPLES`] readings are not measured.
fn growth(samples: &[ResourceSample], base_h: f64) -> Growth {
    let mut by_proc: BTreeMap<(&str, u32), Vec<&ResourceSample>> = BTreeMap::new();
    for r in samples {
        by_proc
            .entry((r.process.as_str(), r.pid))
            .or_default()
            .push(r);
    }
    let med3 = |v: &[&ResourceSample], f: &dyn Fn(&ResourceSample) -> f64| -> f64 {
        let mut x: Vec<f64> = v.iter().map(|r| f(r)).collect();
        x.sort_by(f64::total_cmp);
        x[x.len() / 2]
    };
    let mut rss: BTreeMap<String, f64> = BTreeMap::new();
    let mut anon: BTreeMap<String, f64> = BTreeMap::new();
    let mut pct: BTreeMap<String, f64> = BTreeMap::new();
    let mut fds: BTreeMap<String, i64> = BTreeMap::new();
    let mut threads = 0i64;
    let (mut measured, mut short) = (0u64, 0u64);
    for v in by_proc.values() {
        let Some(first) = v.first() else {
            continue;
        };
        let from = base_h.max(first.sim_h + 1.0);
        let after: Vec<&ResourceSample> = v.iter().copied().filter(|r| r.sim_h >= from).collect();
        if after.len() < GROWTH_MIN_SAMPLES {
            short += 1;
            continue;
        }
        measured += 1;
        let (head, tail) = (&after[..3], &after[after.len() - 3..]);
        let role = after[0].role.clone();
        let base_rss = med3(head, &|r| r.rss_mb);
        let g = med3(tail, &|r| r.rss_mb) - base_rss;
        let e = rss.entry(role.clone()).or_insert(0.0);
        *e = e.max(g);
        let ga = med3(tail, &|r| r.anon_mb) - med3(head, &|r| r.anon_mb);
        let a = anon.entry(role.clone()).or_insert(0.0);
        *a = a.max(ga);
        let p = pct.entry(role.clone()).or_insert(0.0);
        *p = p.max(g / base_rss.max(1e-9) * 100.0);
        let fd = (med3(tail, &|r| r.fds as f64) - med3(head, &|r| r.fds as f64)) as i64;
        let f = fds.entry(role).or_insert(0);
        *f = (*f).max(fd);
        let th = (med3(tail, &|r| r.threads as f64) - med3(head, &|r| r.threads as f64)) as i64;
        threads = threads.max(th);
    }
    (rss, pct, fds, threads, (measured, short), anon)
}
