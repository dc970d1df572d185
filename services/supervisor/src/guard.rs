//! One station per name on a machine, and nothing left of an old one.
//!
//! * [`StationLock`]: two `flock`ed files, one in the state folder
//!   (`state_dir/station.lock`) and one keyed by the station's iceoryx2
//!   prefix and root path (`<root>/incline-locks/lock.<prefix>`), so a second
//!   supervisor with the same state folder *or* the same shared memory is
//!   refused, naming the pid that holds it. The kernel drops a lock when
//!   its holder dies, however it dies; the files stay (removing a lock file
//!   would let two holders lock two different files).
//! * [`die_with_parent`]: each child gets `PR_SET_PDEATHSIG` (SIGTERM: it
//!   stops as on a normal stop, checkpointing and flushing) when its
//!   supervisor dies, SIGKILL included.
//! * [`reap_stale`]: what a killed supervisor left running anyway (a child
//!   that ignored its SIGTERM, or was stopped) is found in the old
//!   status.json and among the station's alive iceoryx2 nodes, checked to
//!   be one of ours (start time, command line, station environment), and
//!   killed.

use anyhow::{anyhow, Context, Result};
pub use rustix::process::Signal;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The two held locks (released when dropped, or when the process dies).
#[derive(Debug)]
pub struct StationLock {
    _files: Vec<File>,
    /// The lock files.
    pub paths: Vec<PathBuf>,
}

/// Where the lock keyed by the shared-memory prefix lives.
pub fn prefix_lock_path(station: &incline_ipc::Station) -> PathBuf {
    // Not named `<prefix>...`: the station's clean-up removes every file of
    // its prefix under the root path.
    station
        .root_path()
        .join("incline-locks")
        .join(format!("lock.{}", station.prefix()))
}

fn lock_one(path: &Path, what: &str) -> Result<File> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .with_context(|| format!("opening the lock {}", path.display()))?;
    match f.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut text = String::new();
            let _ = f.read_to_string(&mut text);
            let holder = text
                .split_whitespace()
                .next()
                .unwrap_or("an unknown process")
                .to_string();
            return Err(incline_process::config_err(anyhow!(
                "{what} is already in use by another station (supervisor pid {holder}; lock {}): \
                 stop it first, or give this station another name and state_dir",
                path.display()
            )));
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(e).with_context(|| format!("locking {}", path.display()));
        }
    }
    // The holder's pid, for the error of the next one.
    f.set_len(0)
        .and_then(|()| f.seek(SeekFrom::Start(0)))
        .and_then(|_| writeln!(f, "{}", std::process::id()))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(f)
}

impl StationLock {
    /// Takes both locks of the station or fails naming the holder (a
    /// configuration error: exit 1).
    pub fn acquire(station: &incline_ipc::Station, state_dir: &Path) -> Result<Self> {
        let a = state_dir.join("station.lock");
        let b = prefix_lock_path(station);
        let fa = lock_one(&a, &format!("state_dir {}", state_dir.display()))?;
        let fb = lock_one(&b, &format!("station name {:?}", station.name()))?;
        Ok(Self {
            _files: vec![fa, fb],
            paths: vec![a, b],
        })
    }
}

/// Makes `cmd`'s child receive SIGTERM when this process dies (however it
/// dies), and exit at once if it already has. Linux sends the signal when
/// the *thread* that forked the child ends: spawn from the thread that runs
/// the supervisor for its whole life (as `supervisor::run` does).
pub fn die_with_parent(cmd: &mut std::process::Command) {
    use std::os::unix::process::CommandExt;
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: the hook runs in the forked child before exec and calls only
    // async-signal-safe functions (prctl, getppid), allocating nothing.
    // PR_SET_PDEATHSIG is reset by nothing we do before exec (no set-uid
    // binary). If the supervisor died between fork and prctl, the signal
    // would never come: getppid then no longer names it, and the child
    // refuses to start.
    #[allow(unsafe_code)]
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(
                libc::PR_SET_PDEATHSIG,
                libc::SIGTERM as libc::c_ulong,
                0,
                0,
                0,
            ) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != parent {
                return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
            }
            Ok(())
        });
    }
}

/// Start time of process `pid` (clock ticks after boot, field 22 of
/// `/proc/PID/stat`): with the pid, it names one process for good.
pub fn start_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = &stat[stat.rfind(')')? + 2..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| {
            b.split(|&c| c == 0)
                .filter(|a| !a.is_empty())
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect()
        })
        .unwrap_or_default()
}

/// True when `pid` runs a station role (`incline acquire|worker|publisher`
/// or a standalone `incline-acquire|worker|publisher`).
fn is_station_role(pid: u32) -> bool {
    let args = cmdline(pid);
    let base = |s: &str| {
        Path::new(s)
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let roles = ["acquire", "worker", "publisher"];
    match args.as_slice() {
        [exe, role, ..] if base(exe) == "incline" => roles.contains(&role.as_str()),
        [exe, ..] => roles.iter().any(|r| base(exe) == format!("incline-{r}")),
        [] => false,
    }
}

fn has_prefix_env(pid: u32, prefix: &str) -> bool {
    let want = format!("{}={prefix}", incline_ipc::PREFIX_ENV);
    std::fs::read(format!("/proc/{pid}/environ"))
        .map(|b| b.split(|&c| c == 0).any(|v| v == want.as_bytes()))
        .unwrap_or(false)
}

fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| s.rfind(')').and_then(|i| s.get(i + 2..i + 3)) != Some("Z"))
        .unwrap_or(false)
}

/// Sends `sig` to `pid` (`kill(2)` through rustix); whether it was sent (a
/// process already gone is no error to the caller: false).
pub fn signal(pid: u32, sig: Signal) -> bool {
    i32::try_from(pid)
        .ok()
        .and_then(rustix::process::Pid::from_raw)
        .map(|p| rustix::process::kill_process(p, sig).is_ok())
        .unwrap_or(false)
}

/// Kills what an earlier supervisor of this station left running (it must
/// hold the [`StationLock`], so no other supervisor owns these), then removes
/// the station's stale iceoryx2 resources. A process is taken for ours when
/// it is recorded in the old status.json with the same start time and runs
/// a station role, or when it is an alive node of this station that runs a
/// station role with this station's prefix in its environment. Each gets
/// SIGTERM (and SIGCONT, in case it is stopped), then SIGKILL after
/// `grace`. Returns the pids killed.
pub fn reap_stale(station: &incline_ipc::Station, status_path: &Path, grace: Duration) -> Vec<u32> {
    let me = std::process::id();
    let mut ours: Vec<u32> = Vec::new();
    if let Ok(text) = std::fs::read_to_string(status_path) {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) {
            if let Some(pids) = v["pids"].as_object() {
                for (name, pid) in pids {
                    let Some(pid) = pid.as_u64().map(|p| p as u32) else {
                        continue;
                    };
                    let recorded = v["start_ticks"][name.as_str()].as_u64();
                    if pid != me
                        && alive(pid)
                        && recorded.is_some()
                        && start_ticks(pid) == recorded
                        && is_station_role(pid)
                    {
                        ours.push(pid);
                    }
                }
            }
        }
    }
    if let Ok(report) = incline_ipc::cleanup_dead_nodes(station) {
        for (pid, _node) in report.alive {
            let Ok(pid) = u32::try_from(pid) else {
                continue;
            };
            if pid != me
                && !ours.contains(&pid)
                && is_station_role(pid)
                && has_prefix_env(pid, station.prefix())
            {
                ours.push(pid);
            }
        }
    }
    if ours.is_empty() {
        return ours;
    }
    for &pid in &ours {
        tracing::warn!(
            pid,
            cmdline = cmdline(pid).join(" "),
            station = station.name(),
            "a process of an earlier run of this station is still running: stopping it"
        );
        signal(pid, Signal::TERM);
        signal(pid, Signal::CONT);
    }
    let deadline = Instant::now() + grace;
    while ours.iter().any(|&p| alive(p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    for &pid in &ours {
        if alive(pid) {
            tracing::warn!(pid, "ignored SIGTERM: killing it");
            signal(pid, Signal::KILL);
        }
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    while ours.iter().any(|&p| alive(p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    ours
}
