//! The harness of the tests that run `incline` as a user would: temporary
//! folders, free ports, signals, a supervised `incline run` with a watchdog
//! that kills what it started, /metrics scraping, recordings read back.
#![allow(clippy::unwrap_used, dead_code)]

pub mod processes;

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_incline"))
}

pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("incline-station-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("input")).unwrap();
    d
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

pub fn simulate(dir: &Path, seg: incline_sim::Segment, name: &str, dur: f64, offset: [f64; 3]) {
    let c = incline_sim::SimConfig {
        scenario: incline_sim::Scenario::Adl,
        seg,
        dur,
        seed: 9,
        offset,
        ..Default::default()
    };
    incline_sim::write_trial(&c, &dir.join("input"), name).unwrap();
}

/// Sends the signal named `sig` (`KILL`, `STOP`, `CONT`, `TERM`, `INT`).
pub fn signal(pid: u32, sig: &str) {
    use rustix::process::Signal;
    let sig = match sig {
        "KILL" => Signal::KILL,
        "STOP" => Signal::STOP,
        "CONT" => Signal::CONT,
        "TERM" => Signal::TERM,
        "INT" => Signal::INT,
        other => panic!("no signal {other} in the tests' list"),
    };
    let pid = rustix::process::Pid::from_raw(pid as i32).expect("a pid is not 0");
    let _ = rustix::process::kill_process(pid, sig);
}

pub fn alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
        && !std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map(|s| s.contains(") Z "))
            .unwrap_or(true)
}

/// A running `incline run`, stopped (and its children killed) on drop.
pub struct Running {
    child: Option<Child>,
    state: PathBuf,
    deadline: Instant,
}

impl Running {
    pub fn start(station: &Path, state: &Path, limit: Duration) -> Self {
        Self::start_with(station, state, limit, Stdio::inherit())
    }

    /// As [`Running::start`], the supervisor's stderr (and its children's)
    /// going to `log`.
    pub fn start_logged(station: &Path, state: &Path, limit: Duration, log: &Path) -> Self {
        let f = std::fs::File::create(log).unwrap();
        Self::start_with(station, state, limit, Stdio::from(f))
    }

    fn start_with(station: &Path, state: &Path, limit: Duration, stderr: Stdio) -> Self {
        let child = bin()
            .arg("run")
            .arg(station)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .unwrap();
        Self {
            child: Some(child),
            state: state.to_path_buf(),
            deadline: Instant::now() + limit,
        }
    }

    /// The supervisor's pid.
    pub fn supervisor_pid(&self) -> u32 {
        self.child.as_ref().unwrap().id()
    }

    /// SIGKILL of the supervisor (its children are left to themselves);
    /// the exit status.
    pub fn kill_supervisor(&mut self) -> std::process::ExitStatus {
        let mut c = self.child.take().unwrap();
        signal(c.id(), "KILL");
        c.wait().unwrap()
    }

    /// The pids of every live process in status.json.
    pub fn pids(&self) -> Vec<u32> {
        self.status()["pids"]
            .as_object()
            .map(|m| {
                m.values()
                    .filter_map(|v| v.as_u64())
                    .map(|v| v as u32)
                    .collect()
            })
            .unwrap_or_default()
    }

    pub fn status(&self) -> serde_json::Value {
        std::fs::read_to_string(self.state.join("status.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or(serde_json::Value::Null)
    }

    pub fn pid(&self, process: &str) -> Option<u32> {
        self.status()["pids"][process].as_u64().map(|p| p as u32)
    }

    /// Wait for `cond`, failing the test at the watchdog's deadline.
    pub fn wait_for(&mut self, what: &str, mut cond: impl FnMut(&Self) -> bool) {
        loop {
            if cond(self) {
                return;
            }
            if let Some(c) = self.child.as_mut() {
                if let Ok(Some(s)) = c.try_wait() {
                    panic!("incline run exited ({s}) while waiting for {what}");
                }
            }
            assert!(
                Instant::now() < self.deadline,
                "watchdog: gave up waiting for {what}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGKILLs `process` and waits until the supervisor has started it
    /// again (a new pid, one restart more than before); the killed pid.
    pub fn kill_and_await_restart(&mut self, process: &str) -> u32 {
        let restarts = |r: &Self| r.status()["restarts"][process].as_u64().unwrap_or(0);
        let before = restarts(self);
        let pid = self.pid(process).unwrap();
        signal(pid, "KILL");
        self.wait_for(&format!("the restart of {process}"), |r| {
            restarts(r) > before && r.pid(process).is_some_and(|p| p != pid)
        });
        pid
    }

    /// Waits until the recording `rec` has a row after `t` s. Before a stop that is to
    /// leave the whole recording, wait past the last sample (duration -
    /// 0.02 at 100 Hz): a stop while the last second is still being read
    /// leaves it for the next start (a paced replay at 5x has 0.2 s of wall
    /// time left after `duration - 1`; the cold-restart recording test
    /// once missed its last 28 rows so, 2026-12-25).
    pub fn wait_rows_past(&mut self, rec: &Path, t: f64) {
        self.wait_for(&format!("rows after {t} s"), |_| {
            rows(rec).last().is_some_and(|x| x[0] > t)
        });
    }

    /// SIGTERM and wait: the exit status.
    pub fn stop(&mut self) -> std::process::ExitStatus {
        let mut c = self.child.take().unwrap();
        signal(c.id(), "TERM");
        loop {
            if let Some(s) = c.try_wait().unwrap() {
                return s;
            }
            if Instant::now() > self.deadline + Duration::from_secs(30) {
                let _ = c.kill();
                panic!("watchdog: incline run ignored SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let pids: Vec<u32> = self.status()["pids"]
                .as_object()
                .map(|m| {
                    m.values()
                        .filter_map(|v| v.as_u64())
                        .map(|v| v as u32)
                        .collect()
                })
                .unwrap_or_default();
            signal(c.id(), "TERM");
            std::thread::sleep(Duration::from_secs(2));
            let _ = c.kill();
            let _ = c.wait();
            for p in pids {
                signal(p, "KILL");
            }
        }
    }
}

/// `GET path` on 127.0.0.1:`port`: the body, or `None` while nothing
/// answers.
pub fn http_get(port: u16, path: &str) -> Option<String> {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n").ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    text.split_once("\r\n\r\n").map(|(_, b)| b.to_string())
}

/// The station's /metrics page.
pub fn scrape(port: u16) -> String {
    http_get(port, "/metrics").unwrap_or_else(|| panic!("no /metrics on port {port}"))
}

pub fn metric(text: &str, prefix: &str) -> f64 {
    text.lines()
        .find(|l| l.starts_with(prefix))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0)
}

/// The rows of a station's recording of `segment` under `dir` kept as the
/// station file's default `[recording]` (a zstd file per UTC day).
pub fn daily_rows(dir: &Path, segment: &str) -> Vec<Vec<f64>> {
    let paths = incline_publisher::recording::SegmentPaths {
        dir: dir.to_path_buf(),
        segment: segment.to_string(),
        rotation: incline_publisher::recording::Rotation::Day,
        compression: incline_publisher::recording::Compression::Zstd,
    };
    let text = incline_publisher::recording::journal::read_segment(&paths).unwrap_or_default();
    rows_of(&String::from_utf8_lossy(&text))
}

/// The complete rows of a recording that may still be written: a last
/// line without its newline is a write in progress, not a torn row (the
/// writer appends whole lines; a reader can see part of one append).
pub fn rows(path: &Path) -> Vec<Vec<f64>> {
    let mut text = std::fs::read_to_string(path).unwrap_or_default();
    if !text.ends_with('\n') {
        let keep = text.rfind('\n').map_or(0, |i| i + 1);
        text.truncate(keep);
    }
    rows_of(&text)
}

pub fn rows_of(text: &str) -> Vec<Vec<f64>> {
    let mut lines = text.lines();
    if let Some(h) = lines.next() {
        assert!(
            h.starts_with("t,incl_deg,upx,upy,upz,bx,by,bz,sbx,sby,sbz"),
            "header {h}"
        );
    }
    lines
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
            assert_eq!(f.len(), 17, "torn or malformed line: {l:?}");
            f
        })
        .collect()
}

pub fn write_station(
    dir: &Path,
    name: &str,
    port: u16,
    sensors: &[(&str, &str)],
    speed: &str,
) -> PathBuf {
    let mut t = format!(
        "[station]\nname = \"{name}\"\nstate_dir = \"state\"\nmetrics = \"127.0.0.1:{port}\"\n\n[restart]\npolicy = \"on-failure\"\nbackoff_initial_s = 0.1\n\n[recording]\nrotate = \"never\"\ncompression = \"none\"\n\n"
    );
    for (seg, file) in sensors {
        t.push_str(&format!(
            "[[sensor]]\nname = \"{seg}-dev\"\nkind = \"file\"\npath = \"input/{file}.csv\"\nspeed = \"{speed}\"\n\n[[segment]]\nname = \"{seg}\"\nsensor = \"{seg}-dev\"\n\n"
        ));
    }
    let p = dir.join("station.toml");
    std::fs::write(&p, t).unwrap();
    p
}

/// Sets `restart.rewind_samples` in a station file from [`write_station`]
/// (0: a restarted worker gets no samples again, and its restart is a gap).
#[allow(dead_code)]
pub fn set_rewind_samples(station: &Path, n: u64) {
    let t = std::fs::read_to_string(station).unwrap();
    let t = t.replacen(
        "[restart]\n",
        &format!("[restart]\nrewind_samples = {n}\n"),
        1,
    );
    std::fs::write(station, t).unwrap();
}

pub fn unique(tag: &str) -> String {
    format!("t{}-{tag}", std::process::id())
}

/// An `incline emulate ... --pty` process, killed on drop.
pub struct Emulator {
    child: Child,
    /// Later stdout lines ("replugged /dev/pts/N").
    _lines: std::sync::mpsc::Receiver<String>,
}

impl Emulator {
    pub fn start(protocol: &str, link: &Path, extra: &[&str]) -> Self {
        let mut child = bin()
            .args(["emulate", protocol, "--pty", "--scenario", "adl", "--link"])
            .arg(link)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let out = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        let first = rx.recv_timeout(Duration::from_secs(30)).unwrap();
        assert!(first.starts_with("/dev/pts/"), "first line: {first:?}");
        assert!(link.exists(), "the emulator's link {}", link.display());
        Self { child, _lines: rx }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        signal(self.child.id(), "TERM");
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
