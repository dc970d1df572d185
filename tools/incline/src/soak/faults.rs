//! The soak's faults: what they are, when they come (drawn from the seed
//! over simulated time), how each is injected by PID, and what the station
//! must do about it.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use rustix::process::Signal;
use serde::Serialize;

use super::{read_status, signal, start_station, Settings, StationProc};

/// A kind of fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// SIGKILL of an acquisition.
    KillAcquire,
    /// SIGKILL of a worker.
    KillWorker,
    /// SIGKILL of the publisher.
    KillPublisher,
    /// SIGSTOP of a worker until the station replaces it.
    HangWorker,
    /// SIGSTOP of the publisher until the station replaces it.
    HangPublisher,
    /// The recording disk (a tmpfs) full for a while.
    DiskFull,
    /// SIGKILL of the supervisor, then the station started again on the
    /// same state_dir.
    KillSupervisor,
    /// An emulated serial device unplugged for a second and replugged.
    Unplug,
}

/// Every kind, in report order.
pub const ALL: [FaultKind; 8] = [
    FaultKind::KillAcquire,
    FaultKind::KillWorker,
    FaultKind::KillPublisher,
    FaultKind::HangWorker,
    FaultKind::HangPublisher,
    FaultKind::DiskFull,
    FaultKind::KillSupervisor,
    FaultKind::Unplug,
];

impl FaultKind {
    /// The kind's name (`--faults`).
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::KillAcquire => "kill-acquire",
            FaultKind::KillWorker => "kill-worker",
            FaultKind::KillPublisher => "kill-publisher",
            FaultKind::HangWorker => "hang-worker",
            FaultKind::HangPublisher => "hang-publisher",
            FaultKind::DiskFull => "disk-full",
            FaultKind::KillSupervisor => "kill-supervisor",
            FaultKind::Unplug => "unplug",
        }
    }

    /// `all`, `none` or a comma-separated list of names.
    pub fn parse_list(s: &str) -> Result<Vec<FaultKind>> {
        match s.trim() {
            "all" => return Ok(ALL.to_vec()),
            "none" | "" => return Ok(Vec::new()),
            _ => {}
        }
        let mut v = Vec::new();
        for w in s.split(',').map(str::trim) {
            match ALL.iter().find(|k| k.name() == w) {
                Some(k) if !v.contains(k) => v.push(*k),
                Some(_) => {}
                None => bail!(
                    "faults: {w:?} is no fault kind; use all, none or some of {}",
                    ALL.map(|k| k.name()).join(", ")
                ),
            }
        }
        Ok(v)
    }
}

/// A scheduled fault.
#[derive(Debug, Clone)]
pub struct Planned {
    /// Kind.
    pub kind: FaultKind,
    /// When, simulated hours.
    pub at_h: f64,
    /// Which sensor or segment (index), where the kind has one.
    pub target: usize,
}

/// What happened.
#[derive(Debug, Clone, Serialize)]
pub struct FaultRecord {
    /// Kind.
    pub kind: String,
    /// The process (or `recordings` for the disk).
    pub target: String,
    /// Simulated hours when injected (the slowest segment's).
    pub sim_h: f64,
    /// Each segment's recorded time when injected, s.
    pub at_t: BTreeMap<String, f64>,
    /// From the injection until the station was whole again, wall s.
    pub recovered_s: Option<f64>,
    /// A hang: from SIGSTOP until the process was replaced, wall s.
    pub detect_s: Option<f64>,
    /// A hang: the restart backoff the supervisor applied, s.
    pub backoff_s: Option<f64>,
    /// A hang replaced within hang_timeout_s + that backoff (+ the
    /// supervisor's poll and a heartbeat interval).
    pub in_time: bool,
    /// What went wrong, if anything.
    pub problem: Option<String>,
}

/// The faults of a run: each kind on at least once (spread over the run in
/// an order drawn from the seed), plus a Poisson stream of `faults_per_hour`
/// of kinds drawn uniformly; sorted by time.
pub fn schedule(s: &Settings, skipped: &BTreeMap<String, String>, total_h: f64) -> Vec<Planned> {
    let kinds: Vec<FaultKind> = s
        .kinds
        .iter()
        .copied()
        .filter(|k| !skipped.contains_key(k.name()))
        .collect();
    if kinds.is_empty() {
        return Vec::new();
    }
    let mut rng = incline_sim::rng::Rng::stream(s.seed, "soak-faults");
    let pick = |rng: &mut incline_sim::rng::Rng, n: usize| -> usize {
        ((rng.uniform() * n as f64) as usize).min(n.saturating_sub(1))
    };
    let mut order = kinds.clone();
    for i in (1..order.len()).rev() {
        let j = pick(&mut rng, i + 1);
        order.swap(i, j);
    }
    // Early enough that every kind comes before the input ends (the
    // station keeps running while a fault is handled).
    let (lo, hi) = (0.05 * total_h, 0.6 * total_h);
    let mut v: Vec<Planned> = order
        .iter()
        .enumerate()
        .map(|(i, &kind)| Planned {
            kind,
            at_h: lo + (hi - lo) * (i as f64 + 0.5) / order.len() as f64,
            target: pick(&mut rng, s.sensors),
        })
        .collect();
    if s.faults_per_hour > 0.0 {
        let mut t = 0.0;
        loop {
            t += -(1.0 - rng.uniform()).ln() / s.faults_per_hour;
            if t >= total_h * 0.97 {
                break;
            }
            let kind = kinds[pick(&mut rng, kinds.len())];
            v.push(Planned {
                kind,
                at_h: t,
                target: pick(&mut rng, s.sensors),
            });
        }
    }
    v.sort_by(|a, b| a.at_h.total_cmp(&b.at_h));
    v
}

/// How long a full disk lasts, wall s.
const DISK_FULL_S: f64 = 3.0;

/// Longest wait for the station to be whole again after a fault.
const RECOVERY_LIMIT: Duration = Duration::from_secs(60);

/// The processes of the station, by name, as `status.json` lists them.
fn names(s: &Settings) -> Vec<String> {
    let mut v = vec!["publisher".to_string()];
    for i in 0..s.sensors {
        let (seg, sensor, _) = s.sensor(i);
        v.push(format!("worker/{seg}"));
        v.push(format!("acquire/{sensor}"));
    }
    v
}

/// Waits until every process of the station runs with a pid not in
/// `old`; the time it took, or `None` after [`RECOVERY_LIMIT`].
fn wait_whole(s: &Settings, state_dir: &Path, old: &[u32], since: Instant) -> Option<f64> {
    let want = names(s);
    while since.elapsed() < RECOVERY_LIMIT {
        let st = read_status(state_dir);
        let whole = want.iter().all(|n| {
            let done = st.processes.get(n).is_some_and(|p| p.state == "done");
            done || st
                .pids
                .get(n)
                .is_some_and(|p| !old.contains(p) && alive(*p))
        });
        if whole {
            return Some(since.elapsed().as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            // The state follows the command in parentheses.
            s.rsplit(')')
                .next()
                .and_then(|r| r.split_whitespace().next())
                .is_some_and(|st| st != "Z" && st != "X")
        })
        .unwrap_or(false)
}

/// Injects `f` and waits for the station to be whole again.
#[allow(clippy::too_many_arguments)]
pub fn inject(
    f: &Planned,
    s: &Settings,
    state_dir: &Path,
    record_dir: &Path,
    station_file: &Path,
    log: &Path,
    proc: &mut StationProc,
    devices: &mut [super::emulated::Emulated],
    sim_h: f64,
    at_t: BTreeMap<String, f64>,
) -> Result<FaultRecord> {
    let (seg, sensor, _) = s.sensor(f.target);
    let device = (!devices.is_empty()).then(|| f.target % devices.len());
    let target = match f.kind {
        FaultKind::Unplug => match device {
            Some(d) => format!("device/{}", devices[d].sensor),
            None => "device (none emulated)".to_string(),
        },
        FaultKind::KillAcquire => format!("acquire/{sensor}"),
        FaultKind::KillWorker | FaultKind::HangWorker => format!("worker/{seg}"),
        FaultKind::KillPublisher | FaultKind::HangPublisher => "publisher".to_string(),
        FaultKind::DiskFull => "recordings".to_string(),
        FaultKind::KillSupervisor => "supervisor".to_string(),
    };
    let mut rec = FaultRecord {
        kind: f.kind.name().to_string(),
        target: target.clone(),
        sim_h,
        at_t,
        recovered_s: None,
        detect_s: None,
        backoff_s: None,
        in_time: false,
        problem: None,
    };
    let st = read_status(state_dir);
    let t0 = Instant::now();
    tracing::info!(kind = f.kind.name(), target = %target, sim_h, "fault");
    match f.kind {
        FaultKind::KillAcquire | FaultKind::KillWorker | FaultKind::KillPublisher => {
            let Some(&pid) = st.pids.get(&target) else {
                // A source that has published its whole stream is done:
                // nothing to kill, and nothing wrong.
                if st.processes.get(&target).is_some_and(|p| p.state == "done") {
                    rec.target = format!("{target} (done: not injected)");
                } else {
                    rec.problem = Some(format!("{target} was not running"));
                }
                return Ok(rec);
            };
            signal(pid, Signal::KILL);
            rec.recovered_s = wait_whole(s, state_dir, &[pid], t0);
        }
        FaultKind::HangWorker | FaultKind::HangPublisher => {
            let Some(&pid) = st.pids.get(&target) else {
                rec.problem = Some(format!("{target} was not running"));
                return Ok(rec);
            };
            signal(pid, Signal::STOP);
            // Replaced: a new pid in status.json for the name.
            let limit = Duration::from_secs_f64(s.hang_timeout_s + 30.0);
            while t0.elapsed() < limit {
                let now = read_status(state_dir);
                if now.pids.get(&target).is_some_and(|p| *p != pid) {
                    let d = t0.elapsed().as_secs_f64();
                    rec.detect_s = Some(d);
                    // The backoff is the one the supervisor waited (it
                    // doubles for a process restarted often within
                    // `window_s`; status.json says it).
                    let backoff = now
                        .processes
                        .get(&target)
                        .and_then(|p| p.backoff_s)
                        .unwrap_or(s.backoff_s);
                    rec.backoff_s = Some(backoff);
                    // The supervisor polls every 50 ms; a heartbeat may be
                    // up to one interval (0.5 s) old when the stop comes.
                    let bound = s.hang_timeout_s
                        + backoff
                        + incline_ipc::heartbeat::BEAT_INTERVAL.as_secs_f64()
                        + 0.25;
                    rec.in_time = d <= bound;
                    if !rec.in_time {
                        rec.problem =
                            Some(format!("hang replaced after {d:.2} s, beyond {bound:.2} s"));
                    }
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            if rec.detect_s.is_none() {
                rec.problem = Some(format!("hang of {target} not detected within {limit:?}"));
            }
            // If it is still there (not replaced), let it go on.
            if alive(pid) {
                signal(pid, Signal::CONT);
            }
            rec.recovered_s = wait_whole(s, state_dir, &[pid], t0);
        }
        FaultKind::DiskFull => {
            let filler = record_dir.join(".soak-filler");
            match fill(record_dir, &filler) {
                Ok(()) => {
                    std::thread::sleep(Duration::from_secs_f64(DISK_FULL_S));
                }
                Err(e) => rec.problem = Some(format!("could not fill the disk: {e}")),
            }
            let _ = std::fs::remove_file(&filler);
            // Recovered: from the space given back.
            rec.recovered_s = wait_whole(s, state_dir, &[], Instant::now());
        }
        FaultKind::KillSupervisor => {
            let children: Vec<u32> = st.pids.values().copied().collect();
            signal(proc.child.id(), Signal::KILL);
            let _ = proc.child.wait();
            // Children die with their supervisor (parent-death signal).
            let mut gone_after = None;
            while t0.elapsed() < Duration::from_secs(5) {
                if children.iter().all(|&p| !alive(p)) {
                    gone_after = Some(t0.elapsed().as_secs_f64());
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            match gone_after {
                Some(g) if g <= 1.0 => {}
                Some(g) => {
                    rec.problem = Some(format!("children outlived the supervisor by {g:.2} s"))
                }
                None => rec.problem = Some("children outlived the supervisor by 5 s".into()),
            }
            *proc = start_station(station_file, log)?;
            rec.recovered_s = wait_whole(s, state_dir, &children, t0);
        }
        FaultKind::Unplug => {
            let Some(d) = device else {
                rec.problem = Some("no emulated device to unplug".into());
                return Ok(rec);
            };
            let dev = &mut devices[d];
            let seg = dev.seg.clone();
            if let Err(e) = dev.unplug(super::emulated::UNPLUG_S) {
                rec.problem = Some(format!("{e:#}"));
                return Ok(rec);
            }
            // Recovered: the station reads the replugged device and its
            // recording goes on (beyond what it had read before).
            std::thread::sleep(Duration::from_secs_f64(super::emulated::UNPLUG_S));
            let before = super::emulated::progress_t(record_dir, &seg);
            let mut back = None;
            while t0.elapsed() < RECOVERY_LIMIT {
                if super::emulated::progress_t(record_dir, &seg) > before {
                    back = Some(t0.elapsed().as_secs_f64());
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            if back.is_none() {
                rec.problem = Some(format!(
                    "{seg}: no row recorded within {RECOVERY_LIMIT:?} of the replug"
                ));
            }
            rec.recovered_s = back;
        }
    }
    if rec.recovered_s.is_none() && rec.problem.is_none() {
        rec.problem = Some(format!(
            "the station was not whole again within {RECOVERY_LIMIT:?}"
        ));
    }
    Ok(rec)
}

/// Fills the file system of `dir` with `filler` (allocated, not sparse).
fn fill(dir: &Path, filler: &Path) -> std::io::Result<()> {
    let st = rustix::fs::statvfs(dir)?;
    let free = st.f_bavail * st.f_frsize;
    let f = std::fs::File::create(filler)?;
    // What fits; the last pages by small steps.
    let mut len = free;
    while len > 0 {
        match rustix::fs::fallocate(&f, rustix::fs::FallocateFlags::empty(), 0, len) {
            Ok(()) => break,
            Err(_) => len /= 2,
        }
    }
    let mut step = 1 << 20;
    while step >= 4096 {
        let cur = f.metadata()?.len();
        if rustix::fs::fallocate(&f, rustix::fs::FallocateFlags::empty(), cur, step).is_err() {
            step /= 2;
        }
    }
    Ok(())
}

/// Mounts a tmpfs on `dir` (root only): the recording disk the disk-full
/// fault fills.
pub fn mount_tmpfs(dir: &Path) -> Result<(), String> {
    if !rustix::process::geteuid().is_root() {
        return Err("not running as root: no tmpfs of its own for the recordings".into());
    }
    let out = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=1g,mode=0755", "incline-soak"])
        .arg(dir)
        .output()
        .map_err(|e| format!("mount: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "mount -t tmpfs failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    Ok(())
}

/// Unmounts the tmpfs (its content is gone with it).
pub fn unmount_tmpfs(dir: &Path) {
    let _ = Command::new("umount").arg(dir).output();
}
