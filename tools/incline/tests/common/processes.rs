//! The tests that start the station's processes one by one (acquire,
//! worker, publisher, each as the `incline` binary in its role) rather than
//! through the supervisor: the children with their watchdog, and guards
//! that clean up a station and a temporary folder however a test ends.

use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use incline_ipc::{cleanup_station, Station};

/// A station process: the `incline` binary with the role's (hidden)
/// subcommand, as the supervisor starts it, and the program name its logs
/// carry.
#[derive(Debug, Clone, Copy)]
pub struct Role {
    pub subcommand: &'static str,
    pub name: &'static str,
}

impl Role {
    /// `incline <role>`, arguments still to add.
    pub fn command(self) -> Command {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_incline"));
        cmd.arg(self.subcommand);
        cmd
    }
}

pub const ACQUIRE: Role = Role {
    subcommand: "acquire",
    name: "incline-acquire",
};
pub const WORKER: Role = Role {
    subcommand: "worker",
    name: "incline-worker",
};
pub const PUBLISHER: Role = Role {
    subcommand: "publisher",
    name: "incline-publisher",
};
pub const TIMEOUT: Duration = Duration::from_secs(120);

/// The station's children; every one still running is killed when the test
/// ends (passed, failed or timed out).
pub struct Children(pub Vec<(&'static str, Child)>);

impl Children {
    pub fn spawn(&mut self, station: &Station, role: Role, args: &[&str]) -> usize {
        let mut cmd = role.command();
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::inherit())
            .stderr(Stdio::inherit());
        station.configure_command(&mut cmd);
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {}: {e}", role.name));
        self.0.push((role.name, child));
        self.0.len() - 1
    }

    /// Starts `incline publisher ARGS` and waits until it subscribes to
    /// `segment`'s estimates: they have a history of one only, so the
    /// recorder must subscribe before the worker publishes.
    pub fn spawn_publisher(&mut self, station: &Station, segment: &str, args: &[&str]) -> usize {
        let node = station.create_node("test/publisher-wait").expect("node");
        let i = self.spawn(station, PUBLISHER, args);
        assert!(
            incline_process::wait_for_subscribers::<incline_layout::Estimate>(
                &node, segment, 1, TIMEOUT
            )
            .expect("wait for the recorder"),
            "the recorder never subscribed"
        );
        i
    }

    /// The watchdog: waits for child `i` until `deadline`, then kills every
    /// child and fails.
    pub fn wait(&mut self, i: usize, deadline: Instant) -> ExitStatus {
        loop {
            let (name, child) = &mut self.0[i];
            if let Some(status) = child.try_wait().expect("try_wait") {
                return status;
            }
            if Instant::now() >= deadline {
                let name = *name;
                self.kill_all();
                panic!("watchdog: {name} did not finish within {TIMEOUT:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Whether child `i` is still running.
    pub fn running(&mut self, i: usize) -> bool {
        matches!(self.0[i].1.try_wait(), Ok(None))
    }

    pub fn signal(&self, i: usize, signal: i32) {
        let pid = i32::try_from(self.0[i].1.id()).expect("pid fits i32");
        // SAFETY: kill(2) has no memory-safety preconditions; `pid` is our
        // own child, not yet reaped (we hold its `Child`).
        #[allow(unsafe_code)]
        let rc = unsafe { libc::kill(pid, signal) };
        assert_eq!(rc, 0, "kill({pid}, {signal})");
    }

    pub fn kill_all(&mut self) {
        for (_, c) in &mut self.0 {
            if let Ok(None) = c.try_wait() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.kill_all();
    }
}

/// Removes the station's resources when the test ends, passed or failed.
pub struct StationGuard(pub Station);

impl Drop for StationGuard {
    fn drop(&mut self) {
        if let Err(e) = cleanup_station(&self.0) {
            eprintln!("cleanup of {}: {e}", self.0.prefix());
        }
    }
}

pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let p = std::env::temp_dir().join(format!("incline-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&p).expect("temp dir");
        Self(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
