//! The station's systemd unit, deploy/incline-station.service (issue 11):
//! `systemd-analyze verify` accepts it, `systemd-analyze security
//! --offline=yes` rates its exposure at most 2.0 (OK), it names the pieces
//! the station needs (its own user in dialout, UMask=0077, RemoveIPC=no, the
//! device cgroup of the serial and hidraw sensors), and the sysusers.d file
//! makes that user.
//!
//! And the station under the unit's restrictions, as far as a machine
//! without systemd as PID 1 lets a test show (no `systemd-run` here): the
//! restrictions that need no systemd are applied by hand, the others are
//! checked against what the station actually does, traced with strace.
//!
//! * applied: the unit's user stand-in (`nobody`/`nogroup`, supplementary
//!   group dialout), no capabilities, no new privileges (setpriv), umask
//!   0077, and a private iceoryx2 folder in place of PrivateTmp= (a mount
//!   namespace binding a fresh folder owned by that user on /tmp/iceoryx2);
//!   the serial sensor is `incline emulate` on a pty given to root:dialout
//!   0660, as udev gives /dev/ttyUSB* (and the user without dialout cannot
//!   open it); the HID sensor is the fake one; `incline devices` runs the
//!   real serial and hidapi enumeration (through /sys) the same way;
//! * checked on the trace of every station process: each system call is in
//!   the unit's SystemCallFilter= (as `systemd-analyze syscall-filter`
//!   expands it), each socket is of a RestrictAddressFamilies= family, no
//!   mapping is writable and executable (MemoryDenyWriteExecute=), and
//!   every file written, created or removed is in the state folder,
//!   /dev/shm, the iceoryx2 folder or /dev (ProtectSystem=strict with
//!   StateDirectory=, PrivateTmp=); and every file the station left is its
//!   user's, mode 0600 or 0700 (shared memory too, but for iceoryx2's
//!   domain segment, which it makes 0666 on purpose);
//! * not shown: the seccomp filter, device cgroup, read-only mounts and IP
//!   address filter actually enforced by systemd, nor a real hidraw node
//!   opened (no USB and no /dev/uhid here: the HID sensor is in-process)
//!   and so not the udev rule.
//!
//! Each test says why and passes where its tools are missing
//! (systemd-analyze, systemd-sysusers; root, setpriv, unshare, strace).
#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::ffi::OsStr;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::*;

fn deploy(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../deploy")
        .join(file)
}

/// Whether `tool` runs here; if not, says why the test skips.
fn have(tool: &str, arg: &str) -> bool {
    let ok = Command::new(tool)
        .arg(arg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        eprintln!("skipped: `{tool}` is not available here");
    }
    ok
}

/// The `[Service]` settings of the unit, in order (a key may repeat).
fn service_settings() -> Vec<(String, String)> {
    let text = std::fs::read_to_string(deploy("incline-station.service")).unwrap();
    let mut section = String::new();
    let mut out = Vec::new();
    for line in text.lines().map(str::trim) {
        if line.starts_with('#') || line.is_empty() {
            continue;
        }
        if line.starts_with('[') {
            section = line.to_string();
        } else if section == "[Service]" {
            let (k, v) = line.split_once('=').unwrap();
            out.push((k.trim().to_string(), v.trim().to_string()));
        }
    }
    out
}

fn values<'a>(s: &'a [(String, String)], key: &str) -> Vec<&'a str> {
    s.iter()
        .filter(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
        .collect()
}

fn one<'a>(s: &'a [(String, String)], key: &str) -> &'a str {
    let v = values(s, key);
    assert_eq!(v.len(), 1, "{key}= once in the unit: {v:?}");
    v[0]
}

#[test]
fn unit_runs_as_its_own_user_with_the_devices_and_paths_the_station_needs() {
    let s = service_settings();
    let user = one(&s, "User");
    assert!(
        user != "root" && user != "0" && !user.is_empty(),
        "User={user}"
    );
    let group = one(&s, "Group");
    assert!(group != "root" && group != "0", "Group={group}");
    assert!(
        one(&s, "SupplementaryGroups")
            .split_whitespace()
            .any(|g| g == "dialout"),
        "the serial ports' group"
    );
    assert_eq!(one(&s, "UMask"), "0077");
    assert_eq!(one(&s, "RemoveIPC"), "no", "the shared memory would go");
    assert_eq!(one(&s, "StateDirectory"), "incline");
    assert_eq!(one(&s, "WorkingDirectory"), "/var/lib/incline");
    assert_eq!(
        one(&s, "ExecStart"),
        "/usr/local/bin/incline run /etc/incline/station.toml"
    );
    assert_eq!(one(&s, "KillSignal"), "SIGTERM");
    assert_eq!(one(&s, "Restart"), "on-failure");
    // Devices: the host's /dev, a closed device cgroup opening the sensors.
    assert_eq!(one(&s, "PrivateDevices"), "no");
    assert_eq!(one(&s, "DevicePolicy"), "closed");
    let allow = values(&s, "DeviceAllow");
    for dev in ["char-hidraw", "char-ttyUSB", "char-ttyACM", "char-rfcomm"] {
        assert!(
            allow.contains(&format!("{dev} rw").as_str()),
            "{dev}: {allow:?}"
        );
    }
    for (k, v) in [
        ("NoNewPrivileges", "yes"),
        ("ProtectSystem", "strict"),
        ("ProtectHome", "yes"),
        ("PrivateTmp", "yes"),
        ("MemoryDenyWriteExecute", "yes"),
        ("CapabilityBoundingSet", ""),
    ] {
        assert_eq!(one(&s, k), v, "{k}=");
    }
    assert_eq!(
        one(&s, "RestrictAddressFamilies"),
        "AF_UNIX AF_INET AF_INET6"
    );
    // The filter allows what a service does and denies no group the
    // station uses (it forks, signals, sets PR_SET_PDEATHSIG, flocks).
    let filters = values(&s, "SystemCallFilter");
    assert_eq!(filters.first(), Some(&"@system-service"), "{filters:?}");
    for f in &filters[1..] {
        let denied = f.strip_prefix('~').unwrap();
        for g in denied.split_whitespace() {
            assert!(
                !["@process", "@signal", "@ipc", "@file-system", "@network-io"].contains(&g),
                "{g} denied"
            );
        }
    }
    // The user comes from sysusers.d, hidraw from the udev rule.
    let sysusers = std::fs::read_to_string(deploy("incline.sysusers.conf")).unwrap();
    assert!(sysusers
        .lines()
        .any(|l| l.starts_with(&format!("u {user} "))));
    assert!(sysusers
        .lines()
        .any(|l| l.trim() == format!("m {user} dialout")));
    let rules = std::fs::read_to_string(deploy("70-incline.rules")).unwrap();
    assert!(
        rules.lines().any(|l| !l.starts_with('#')
            && l.contains("SUBSYSTEM==\"hidraw\"")
            && l.contains(&format!("GROUP=\"{group}\""))
            && l.contains("MODE=\"0660\"")),
        "a hidraw rule for group {group}"
    );
}

#[test]
fn systemd_analyze_verify_accepts_the_unit() {
    if !have("systemd-analyze", "--version") {
        return;
    }
    // verify checks that ExecStart's program exists: the same unit with the
    // built binary in place of /usr/local/bin/incline, nothing else changed.
    let d = tmp("sysd-verify");
    let text = std::fs::read_to_string(deploy("incline-station.service")).unwrap();
    let built = env!("CARGO_BIN_EXE_incline");
    assert_eq!(text.matches("/usr/local/bin/incline ").count(), 1);
    let unit = d.join("incline-station.service");
    std::fs::write(
        &unit,
        text.replace("/usr/local/bin/incline ", &format!("{built} ")),
    )
    .unwrap();
    let o = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&unit)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    eprintln!("systemd-analyze verify: {}; {err}", o.status);
    assert!(o.status.success(), "systemd-analyze verify: {err}");
    assert!(
        !err.contains("incline-station.service"),
        "warnings about the unit: {err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn systemd_analyze_security_rates_the_unit_ok() {
    if !have("systemd-analyze", "--version") {
        return;
    }
    let o = Command::new("systemd-analyze")
        .args(["security", "--offline=yes", "--no-pager"])
        .arg(deploy("incline-station.service"))
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "systemd-analyze security: {}{}",
        out,
        String::from_utf8_lossy(&o.stderr)
    );
    // "→ Overall exposure level for incline-station.service: 1.3 OK 🙂"
    let line = out
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or_else(|| panic!("no exposure level in {out}"));
    let mut words = line.rsplit(": ").next().unwrap().split_whitespace();
    let exposure: f64 = words.next().unwrap().parse().unwrap();
    let verdict = words.next().unwrap();
    eprintln!("systemd-analyze security --offline=yes: {exposure} {verdict}");
    assert!(exposure <= 2.0, "{line}\n{out}");
    assert_eq!(verdict, "OK", "{line}");
}

#[test]
fn sysusers_makes_a_system_user_in_dialout() {
    if !have("systemd-sysusers", "--version") {
        return;
    }
    let d = tmp("sysd-sysusers");
    std::fs::create_dir_all(d.join("etc")).unwrap();
    std::fs::write(d.join("etc/group"), "root:x:0:\ndialout:x:20:\n").unwrap();
    std::fs::write(d.join("etc/passwd"), "root:x:0:0:root:/root:/bin/sh\n").unwrap();
    let o = Command::new("systemd-sysusers")
        .arg(format!("--root={}", d.display()))
        .arg(std::fs::canonicalize(deploy("incline.sysusers.conf")).unwrap())
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "systemd-sysusers: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let passwd = std::fs::read_to_string(d.join("etc/passwd")).unwrap();
    let user: Vec<&str> = passwd
        .lines()
        .find(|l| l.starts_with("incline:"))
        .unwrap_or_else(|| panic!("no incline user: {passwd}"))
        .split(':')
        .collect();
    let uid: u32 = user[2].parse().unwrap();
    assert!(uid > 0 && uid < 1000, "a system uid: {uid}");
    assert_eq!(user[5], "/var/lib/incline");
    assert_eq!(user[6], "/usr/sbin/nologin");
    let group = std::fs::read_to_string(d.join("etc/group")).unwrap();
    assert!(
        group
            .lines()
            .any(|l| l.starts_with(&format!("incline:x:{}:", user[3]))),
        "its own group: {group}"
    );
    assert!(
        group.lines().any(|l| l == "dialout:x:20:incline"),
        "in dialout: {group}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// `getent DB NAME`: the entry's id (third field).
fn id_of(db: &str, name: &str) -> Option<u32> {
    let o = Command::new("getent").args([db, name]).output().ok()?;
    String::from_utf8_lossy(&o.stdout)
        .split(':')
        .nth(2)?
        .trim()
        .parse()
        .ok()
}

/// The station as the unit starts it, as far as it can be done without
/// systemd, under strace; stopped (SIGTERM, then SIGKILL) on drop.
struct Restricted {
    child: Option<Child>,
    state: PathBuf,
    deadline: Instant,
}

impl Restricted {
    fn supervisor(&self) -> Option<u32> {
        std::fs::read_to_string(self.state.join("station.lock"))
            .ok()?
            .trim()
            .parse()
            .ok()
    }

    fn wait_for(&mut self, what: &str, mut cond: impl FnMut() -> bool) {
        while !cond() {
            if let Ok(Some(s)) = self.child.as_mut().unwrap().try_wait() {
                panic!("the restricted station exited ({s}) while waiting for {what}");
            }
            assert!(
                Instant::now() < self.deadline,
                "watchdog: gave up waiting for {what}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn stop(&mut self) -> std::process::ExitStatus {
        signal(self.supervisor().unwrap(), "TERM");
        let mut c = self.child.take().unwrap();
        let t = Instant::now();
        loop {
            if let Some(s) = c.try_wait().unwrap() {
                return s;
            }
            if t.elapsed() > Duration::from_secs(60) {
                let _ = c.kill();
                panic!("watchdog: the restricted station ignored SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Restricted {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            if let Some(p) = self.supervisor() {
                signal(p, "TERM");
                std::thread::sleep(Duration::from_secs(2));
                signal(p, "KILL");
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Every system call group `systemd-analyze syscall-filter` knows, its
/// members (calls and groups) as listed.
fn syscall_groups() -> BTreeMap<String, Vec<String>> {
    let o = Command::new("systemd-analyze")
        .arg("syscall-filter")
        .output()
        .unwrap();
    let mut groups = BTreeMap::new();
    let mut current: Option<String> = None;
    for line in String::from_utf8_lossy(&o.stdout).lines() {
        if line.starts_with('@') {
            current = Some(line.trim().to_string());
            groups.insert(line.trim().to_string(), Vec::new());
        } else if line.trim().is_empty() {
            current = None;
        } else if let Some(g) = &current {
            let item = line.trim();
            if !item.starts_with('#') {
                groups.get_mut(g).unwrap().push(item.to_string());
            }
        }
    }
    groups
}

fn expand(groups: &BTreeMap<String, Vec<String>>, item: &str, out: &mut BTreeSet<String>) {
    if item.starts_with('@') {
        for m in groups
            .get(item)
            .unwrap_or_else(|| panic!("no group {item}"))
        {
            expand(groups, m, out);
        }
    } else {
        out.insert(item.to_string());
    }
}

/// The system calls the unit's SystemCallFilter= lines allow.
fn allowed_syscalls(settings: &[(String, String)]) -> BTreeSet<String> {
    let groups = syscall_groups();
    let mut allowed = BTreeSet::new();
    for f in values(settings, "SystemCallFilter") {
        let mut set = BTreeSet::new();
        for item in f.trim_start_matches('~').split_whitespace() {
            expand(&groups, item, &mut set);
        }
        if f.starts_with('~') {
            allowed.retain(|c| !set.contains(c));
        } else {
            allowed.extend(set);
        }
    }
    allowed
}

/// One line of `strace -f`: (pid, call, the rest of the line, whether it
/// is the end of a call begun on an earlier line).
fn parse_trace_line(line: &str) -> Option<(u32, String, String, bool)> {
    let (pid, rest) = line.split_once(' ')?;
    let pid: u32 = pid.parse().ok()?;
    let rest = rest.trim_start();
    if rest.starts_with("---") || rest.starts_with("+++") {
        return None;
    }
    match rest.strip_prefix("<... ") {
        Some(r) => {
            let (n, a) = r.split_once(" resumed>")?;
            Some((pid, n.to_string(), a.to_string(), true))
        }
        None => {
            let (n, a) = rest.split_once('(')?;
            Some((pid, n.to_string(), a.to_string(), false))
        }
    }
}

/// What the station's processes did, from `strace -f` of everything the
/// test started: the calls of a process from its execve of `incline` on,
/// and of every process and thread descended from one (whatever it runs
/// next: the unit's filter holds for all of them); not those of unshare,
/// sh and setpriv, which did the restricting. A call split over two lines
/// ("<unfinished ...>", "<... resumed>") is one, with all its arguments.
fn station_calls(trace: &str, exe: &str) -> Vec<(u32, String, String)> {
    let mut begun: BTreeMap<u32, String> = BTreeMap::new();
    let mut whole = Vec::new();
    for line in trace.lines() {
        let Some((pid, name, args, resumed)) = parse_trace_line(line) else {
            continue;
        };
        // `???` is strace's name for a call it lost track of (a thread
        // leaving mid-call as its process exits: `<... ??? resumed>`), not
        // a system call (seen once in CI, 2026-12-25).
        if name == "???" {
            continue;
        }
        let args = match resumed {
            true => begun.remove(&pid).unwrap_or_default() + &args,
            false => args,
        };
        match args.strip_suffix("<unfinished ...>") {
            Some(a) => {
                begun.insert(pid, a.to_string());
            }
            None => whole.push((pid, name, args)),
        }
    }
    let mut station: BTreeSet<u32> = BTreeSet::new();
    // Calls of processes not (yet) known: a new thread's first calls can
    // come before its parent's clone returns.
    let mut pending: BTreeMap<u32, Vec<(u32, String, String)>> = BTreeMap::new();
    let mut calls = Vec::new();
    for (pid, name, args) in whole {
        let ret = args.rsplit(" = ").next().unwrap_or("").trim().to_string();
        if name == "execve"
            && !station.contains(&pid)
            && args.starts_with(&format!("\"{exe}\""))
            && ret == "0"
        {
            // What it did before is the restricting chain's.
            pending.remove(&pid);
            station.insert(pid);
        }
        if !station.contains(&pid) {
            pending.entry(pid).or_default().push((pid, name, args));
            continue;
        }
        if matches!(name.as_str(), "clone" | "clone3" | "fork" | "vfork") {
            if let Ok(child) = ret.parse::<u32>() {
                station.insert(child);
                calls.extend(pending.remove(&child).unwrap_or_default());
            }
        }
        calls.push((pid, name, args));
    }
    calls
}

/// The path a file-changing call names, absolute (strace -y shows the
/// folder of a directory fd), if the call writes, creates or removes.
fn written_path(name: &str, args: &str, cwd: &Path) -> Option<PathBuf> {
    let at = matches!(
        name,
        "openat" | "mkdirat" | "unlinkat" | "renameat" | "renameat2" | "linkat" | "symlinkat"
    );
    let writes = match name {
        "open" | "openat" | "openat2" => ["O_WRONLY", "O_RDWR", "O_CREAT", "O_TRUNC"]
            .iter()
            .any(|f| args.contains(f)),
        "mkdir" | "mkdirat" | "unlink" | "unlinkat" | "rmdir" | "rename" | "renameat"
        | "renameat2" | "creat" | "truncate" | "link" | "linkat" | "symlinkat" | "chmod"
        | "fchmodat" => true,
        // A named Unix socket (not an abstract one, "sun_path=@").
        "bind" => args.contains("sun_path=\""),
        _ => false,
    };
    if !writes {
        return None;
    }
    // An opened file: where it really is (`= 21</dev/pts/0>`, through
    // links).
    if name.starts_with("open") {
        let ret = args.rsplit(" = ").next()?;
        if let Some((_, p)) = ret.split_once('<') {
            return Some(PathBuf::from(p.trim_end().trim_end_matches('>')));
        }
    }
    // Otherwise the first quoted string is the path (the second, for symlinkat's
    // target, is ignored: the link is where the first is made).
    let q = args.find('"')?;
    let path = &args[q + 1..q + 1 + args[q + 1..].find('"')?];
    let base = if at && !args.starts_with("AT_FDCWD") {
        // "3</tmp/iceoryx2/nodes>"
        let b = args.find('<')?;
        PathBuf::from(&args[b + 1..b + args[b..].find('>')?])
    } else {
        cwd.to_path_buf()
    };
    Some(base.join(path))
}

/// What the unit does to the station that can be done without systemd, for
/// a test: the user stand-in and its groups, a scratch folder of its own
/// (for /var/lib/incline) and a fresh iceoryx2 folder of its own (for
/// PrivateTmp=), and the unit's settings to check a trace against.
struct Sandbox {
    uid: u32,
    gid: u32,
    dialout: u32,
    settings: Vec<(String, String)>,
    allowed: BTreeSet<String>,
    /// The station's folder, owned by the user.
    dir: PathBuf,
    /// Bound on /tmp/iceoryx2 for the station.
    iox: PathBuf,
}

/// What the station's traced processes did, once checked.
struct Checked {
    processes: usize,
    families: BTreeSet<String>,
    writes: BTreeSet<PathBuf>,
    calls: Vec<(u32, String, String)>,
}

impl Sandbox {
    /// `None` (and why, printed) where the test cannot run: not root, or
    /// setpriv, unshare, strace, systemd-analyze or the users missing.
    fn new(tag: &str) -> Option<Self> {
        let root = Command::new("id")
            .arg("-u")
            .output()
            .is_ok_and(|o| o.stdout.trim_ascii() == b"0");
        if !root {
            eprintln!("skipped: needs root (to become another user and bind a folder)");
            return None;
        }
        for (tool, arg) in [
            ("setpriv", "--version"),
            ("unshare", "--version"),
            ("strace", "-V"),
            ("systemd-analyze", "--version"),
        ] {
            if !have(tool, arg) {
                return None;
            }
        }
        // A container may refuse a mount namespace or ptrace: then there
        // is nothing to show here.
        for (what, probe) in [
            (
                "a mount namespace",
                &["unshare", "--mount", "--propagation", "private", "true"][..],
            ),
            ("strace", &["strace", "-o", "/dev/null", "true"][..]),
        ] {
            let ok = Command::new(probe[0])
                .args(&probe[1..])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success());
            if !ok {
                eprintln!("skipped: {what} is refused here");
                return None;
            }
        }
        let (Some(uid), Some(gid), Some(dialout)) = (
            id_of("passwd", "nobody"),
            id_of("group", "nogroup"),
            id_of("group", "dialout"),
        ) else {
            eprintln!("skipped: no user nobody, group nogroup or group dialout here");
            return None;
        };
        let settings = service_settings();
        let allowed = allowed_syscalls(&settings);
        for call in ["clone3", "kill", "prctl", "flock", "execve", "ioctl"] {
            assert!(allowed.contains(call), "{call} is not allowed");
        }
        for call in [
            "setuid",
            "mount",
            "sched_setscheduler",
            "setrlimit",
            "reboot",
        ] {
            assert!(!allowed.contains(call), "{call} is allowed");
        }
        let dir = tmp(tag);
        std::os::unix::fs::chown(&dir, Some(uid), Some(gid)).unwrap();
        let iox = dir.join("iceoryx2");
        std::fs::create_dir(&iox).unwrap();
        std::os::unix::fs::chown(&iox, Some(uid), Some(gid)).unwrap();
        std::fs::set_permissions(&iox, std::fs::Permissions::from_mode(0o700)).unwrap();
        Some(Self {
            uid,
            gid,
            dialout,
            settings,
            allowed,
            dir,
            iox,
        })
    }

    /// setpriv to the user with `groups` as supplementary groups, no
    /// capabilities, no new privileges; the program follows.
    fn as_user(&self, groups: &[&str]) -> Command {
        let mut c = Command::new("setpriv");
        c.arg(format!("--reuid={}", self.uid))
            .arg(format!("--regid={}", self.gid));
        match groups {
            [] => c.arg("--clear-groups"),
            g => c.arg(format!("--groups={}", g.join(","))),
        };
        c.args([
            "--inh-caps=-all",
            "--bounding-set=-all",
            "--no-new-privs",
            "--",
        ]);
        c
    }

    /// `incline ARGS` as the unit runs it, in the station's folder, traced
    /// into `trace`: a mount namespace with the iceoryx2 folder bound, the
    /// user in dialout, umask 0077.
    fn incline(&self, trace: &Path, args: &[&OsStr]) -> Command {
        let mut cmd = Command::new("strace");
        cmd.args(["-f", "-qq", "-y", "-s", "256", "-o"])
            .arg(trace)
            .args(["unshare", "--mount", "--propagation", "private", "--"])
            .args([
                "sh",
                "-c",
                "iox=$1; shift; mkdir -p /tmp/iceoryx2 && mount --bind \"$iox\" /tmp/iceoryx2 && exec \"$@\"",
                "sh",
            ])
            .arg(&self.iox);
        let inner = self.as_user(&["dialout"]);
        cmd.arg(inner.get_program()).args(inner.get_args());
        cmd.args(["sh", "-c", "umask 0077 && exec \"$@\"", "sh"])
            .arg(env!("CARGO_BIN_EXE_incline"))
            .args(args)
            .current_dir(&self.dir)
            .stdin(Stdio::null());
        cmd
    }

    /// Checks the trace of what the station's processes did against the
    /// unit: each system call in SystemCallFilter=, each socket of a
    /// RestrictAddressFamilies= family, no mapping writable and executable
    /// (MemoryDenyWriteExecute=), every file written, created or removed in
    /// the state folder, /dev/shm, /tmp/iceoryx2 or /dev (ProtectSystem=
    /// strict, StateDirectory=, PrivateTmp=).
    fn check_trace(&self, trace: &Path, state: &Path) -> Checked {
        let text = std::fs::read_to_string(trace).unwrap();
        let calls = station_calls(&text, env!("CARGO_BIN_EXE_incline"));
        let processes = calls.iter().map(|c| c.0).collect::<BTreeSet<u32>>().len();
        let used: BTreeSet<&str> = calls.iter().map(|c| c.1.as_str()).collect();
        let outside: Vec<&&str> = used
            .iter()
            .filter(|c| !self.allowed.contains(**c))
            .collect();
        eprintln!(
            "{processes} station processes and threads, {} calls, {} distinct system calls",
            calls.len(),
            used.len()
        );
        assert!(
            outside.is_empty(),
            "system calls outside SystemCallFilter=: {outside:?}"
        );
        eprintln!("system calls: {used:?}");
        let allowed_families: Vec<&str> = one(&self.settings, "RestrictAddressFamilies")
            .split_whitespace()
            .collect();
        let writable = [
            state,
            Path::new("/dev/shm"),
            Path::new("/tmp/iceoryx2"),
            Path::new("/dev"),
        ];
        let mut families = BTreeSet::new();
        let mut writes = BTreeSet::new();
        let mut maps = 0;
        for (pid, name, args) in &calls {
            if name == "socket" || name == "socketpair" {
                let family = args.split(',').next().unwrap().trim();
                assert!(allowed_families.contains(&family), "{pid} {name}({args}");
                families.insert(family.to_string());
            }
            if matches!(name.as_str(), "mmap" | "mprotect" | "pkey_mprotect") {
                assert!(
                    !(args.contains("PROT_WRITE") && args.contains("PROT_EXEC")),
                    "writable and executable: {pid} {name}({args}"
                );
                maps += 1;
            }
            if let Some(p) = written_path(name, args, &self.dir) {
                // strace shows the bound folder by its real place.
                let p = p
                    .strip_prefix(&self.iox)
                    .map_or(p.clone(), |r| Path::new("/tmp/iceoryx2").join(r));
                assert!(
                    writable.iter().any(|w| p.starts_with(w)),
                    "writes {} outside its paths: {pid} {name}({args}",
                    p.display()
                );
                writes.insert(p);
            }
        }
        eprintln!(
            "socket families {families:?}; {maps} mmap/mprotect; {} paths written",
            writes.len()
        );
        assert!(maps > 0, "no mapping traced");
        Checked {
            processes,
            families,
            writes,
            calls,
        }
    }
}

#[test]
fn station_reads_a_serial_and_a_hid_sensor_under_the_units_restrictions() {
    let Some(sb) = Sandbox::new("sysd-run") else {
        return;
    };
    let d = sb.dir.clone();
    let uid = sb.uid;

    // The serial sensor, its port root:dialout 0660 as udev makes
    // /dev/ttyUSB*.
    let emu = Emulator::start("xbus", &d.join("dev"), &[]);
    let pts = std::fs::read_link(d.join("dev")).unwrap();
    std::os::unix::fs::chown(&pts, Some(0), Some(sb.dialout)).unwrap();
    std::fs::set_permissions(&pts, std::fs::Permissions::from_mode(0o660)).unwrap();
    // Without dialout the user cannot open the port: the group is what
    // grants it.
    let denied = sb
        .as_user(&[])
        .args(["sh", "-c", "exec 3<>\"$0\""])
        .arg(&pts)
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(!denied.success(), "the port opened without dialout");

    let port = free_port();
    let name = unique("sysd");
    let station = d.join("station.toml");
    std::fs::write(
        &station,
        format!(
            "[station]\nname = \"{name}\"\nstate_dir = \"state\"\nmetrics = \"127.0.0.1:{port}\"\n\n\
             [[sensor]]\nname = \"trunk-dev\"\nkind = \"serial\"\nport = \"{}\"\nprotocol = \"xbus\"\n\n\
             [[sensor]]\nname = \"thigh-dev\"\nkind = \"hid\"\nhid = \"fake\"\nrate_hz = 100.0\n\n\
             [[segment]]\nname = \"trunk\"\nsensor = \"trunk-dev\"\n\n\
             [[segment]]\nname = \"thigh\"\nsensor = \"thigh-dev\"\n",
            d.join("dev").display()
        ),
    )
    .unwrap();

    let trace = d.join("trace");
    let mut cmd = sb.incline(&trace, &[OsStr::new("run"), station.as_os_str()]);
    cmd.stdout(Stdio::null());
    let mut run = Restricted {
        child: Some(cmd.spawn().unwrap()),
        state: d.join("state"),
        deadline: Instant::now() + Duration::from_secs(180),
    };
    let rec = d.join("state/recordings");
    run.wait_for("300 estimates of each segment", || {
        daily_rows(&rec, "trunk").len() >= 300 && daily_rows(&rec, "thigh").len() >= 300
    });
    let metrics = scrape(port);
    for sensor in ["trunk-dev", "thigh-dev"] {
        let n = metric(
            &metrics,
            &format!("incline_samples_total{{sensor=\"{sensor}\"}}"),
        );
        eprintln!("{sensor}: {n} samples");
    }

    // While it runs: its shared memory is its user's, and its alone, but
    // for the domain segment (a node counter, no data), which iceoryx2 0.10
    // creates readable and writable by all on purpose
    // (`enable_global_access(true)`, whatever the umask).
    let prefix = incline_layout::services::station_prefix(&name).unwrap();
    let mut shm = 0;
    for e in std::fs::read_dir("/dev/shm").unwrap().map_while(Result::ok) {
        if !e.file_name().to_string_lossy().starts_with(&prefix) {
            continue;
        }
        let m = e.metadata().unwrap();
        let mode = m.mode() & 0o777;
        assert_eq!(m.uid(), uid, "{:?} owned by {}", e.path(), m.uid());
        if incline_ipc::is_domain_segment(&e.path()) {
            eprintln!("{}: mode {mode:o} (iceoryx2's choice)", e.path().display());
        } else {
            assert_eq!(mode & 0o077, 0, "{:?} mode {mode:o}", e.path());
            shm += 1;
        }
    }
    assert!(shm > 3, "only {shm} shared memory files of {prefix}");
    eprintln!("{shm} shared memory files of the station, each mode 600");

    let status = run.stop();
    assert!(status.success(), "the restricted station: {status}");
    drop(emu);

    // Every file it left is its user's alone.
    let mut files = 0;
    let mut stack = vec![d.join("state")];
    while let Some(p) = stack.pop() {
        let m = std::fs::symlink_metadata(&p).unwrap();
        assert_eq!(m.uid(), uid, "{} owned by {}", p.display(), m.uid());
        let mode = m.mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "{} mode {mode:o}", p.display());
        if m.is_dir() {
            stack.extend(std::fs::read_dir(&p).unwrap().map(|e| e.unwrap().path()));
        } else {
            files += 1;
        }
    }
    assert!(files > 3, "only {files} files in the state folder");

    // What it did, against what the unit allows.
    let checked = sb.check_trace(&trace, &d.join("state"));
    assert!(
        checked.processes >= 4,
        "traced only {} station processes and threads",
        checked.processes
    );
    // The checks saw what they check: the metrics listener and the event
    // sockets, the mappings, the recordings, the port and the shared memory.
    let families = &checked.families;
    assert!(families.contains("AF_INET") && families.contains("AF_UNIX"));
    for place in [
        rec.as_path(),
        Path::new("/dev/shm"),
        Path::new("/tmp/iceoryx2"),
        &pts,
    ] {
        assert!(
            checked.writes.iter().any(|w| w.starts_with(place)),
            "no write seen in {}",
            place.display()
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn device_listing_reads_sys_under_the_units_restrictions() {
    // `incline devices` as the unit's user: the real serial and hidapi
    // enumeration (what a station does before it opens a device), here on
    // a machine with no serial adapter and no hidraw node.
    let Some(sb) = Sandbox::new("sysd-devices") else {
        return;
    };
    let trace = sb.dir.join("trace");
    let mut child = sb
        .incline(&trace, &[OsStr::new("devices")])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("watchdog: incline devices did not finish");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let o = child.wait_with_output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(status.success(), "incline devices: {status} {out}");
    assert!(out.contains("Serial ports"), "{out}");
    assert!(
        out.contains("HID devices that may be accelerometers"),
        "hidapi enumerated: {out}"
    );
    let checked = sb.check_trace(&trace, &sb.dir);
    // hidapi's native backend walked /sys (basic-udev), with no netlink
    // socket: the families check above would have refused AF_NETLINK.
    assert!(
        checked
            .calls
            .iter()
            .any(|(_, _, args)| args.contains("/sys/class/hidraw")),
        "hidapi did not look at /sys/class/hidraw"
    );
    eprintln!("incline devices as the unit's user:\n{out}");
    let _ = std::fs::remove_dir_all(&sb.dir);
}
