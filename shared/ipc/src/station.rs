//! [`Station`]: the iceoryx2 configuration that isolates one station (or one
//! test) from every other on the host, and hands itself to child processes.
//!
//! Why: iceoryx2 0.10 names every resource it creates after
//! `config.global.prefix`: POSIX shared memory `/dev/shm/<prefix>...` and
//! files under `config.global.root_path` (default `/tmp/iceoryx2/`:
//! `services/<prefix><hash>.service`, `nodes/<prefix><id>.node_monitor`,
//! `nodes/<id>/<prefix>*`, `<prefix><id>.event` sockets). Two configs with
//! different prefixes never see each other's nodes or services. So each
//! station gets the prefix `inc_<station>_` and every process of the station
//! must build its nodes from the same [`Station`]: the supervisor passes it on
//! through [`PREFIX_ENV`] (and [`ROOT_ENV`] when the root path is not the
//! default), children read it back with [`Station::from_env`].

use std::ffi::OsStr;
use std::path::{Path as StdPath, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

use iceoryx2::config::Config;
use iceoryx2::node::NodeCreationFailure;
use iceoryx2::prelude::{ipc, FileName, Node, NodeBuilder, NodeName, Path, SemanticString};
use incline_layout::services::{
    station_name_from_prefix, station_prefix, NameError, MAX_NODE_NAME_LEN,
};

/// Environment variable that carries a station's iceoryx2 prefix
/// (`inc_<station>_`) to its child processes.
pub const PREFIX_ENV: &str = "INCLINE_STATION_PREFIX";

/// Environment variable that carries a station's iceoryx2 root path to its
/// child processes, when it is not [`DEFAULT_ROOT_PATH`].
pub const ROOT_ENV: &str = "INCLINE_IOX2_ROOT";

/// iceoryx2 0.10's default root path on Linux (`ICEORYX2_ROOT_PATH`).
pub const DEFAULT_ROOT_PATH: &str = "/tmp/iceoryx2/";

/// Longest Unix socket path Linux accepts (`sun_path` is 108 bytes with the
/// terminating NUL). iceoryx2 puts each listener's socket at
/// `<root><prefix><u128 id>.event`.
const MAX_SOCKET_PATH: usize = 107;
/// Longest listener socket file name after the prefix: a u128 in decimal
/// (39 digits) plus ".event".
const SOCKET_NAME_TAIL: usize = 39 + ".event".len();

/// Why a [`Station`] could not be made.
#[derive(Debug, thiserror::Error)]
pub enum StationError {
    /// The station name or prefix breaks the naming rules of
    /// `incline_layout::services`.
    #[error(transparent)]
    Name(#[from] NameError),
    /// [`PREFIX_ENV`] is not set in this process's environment (the process
    /// was not started by a station supervisor or a test harness).
    #[error("environment variable {PREFIX_ENV} is not set; start this process from a station")]
    EnvMissing,
    /// An environment variable is set but is not valid Unicode.
    #[error("environment variable {var} is not valid Unicode")]
    EnvNotUnicode {
        /// The variable.
        var: &'static str,
    },
    /// The root path is not absolute, not UTF-8, or too long for iceoryx2
    /// (its socket paths must fit in 107 bytes).
    #[error("iceoryx2 root path {path:?} is unusable: {reason}")]
    RootPath {
        /// The path.
        path: PathBuf,
        /// What is wrong with it.
        reason: &'static str,
    },
}

/// Why a node could not be created.
#[derive(Debug, thiserror::Error)]
pub enum NodeCreateError {
    /// The node name is empty, too long (more than 128 bytes) or not a valid
    /// iceoryx2 node name.
    #[error("invalid node name {name:?}")]
    InvalidName {
        /// The name.
        name: String,
    },
    /// iceoryx2 could not create the node (permissions on the root path or
    /// /dev/shm, a corrupted system, no unique id).
    #[error("iceoryx2 could not create node {name:?}: {source:?}")]
    Create {
        /// The node name.
        name: String,
        /// iceoryx2's reason.
        source: NodeCreationFailure,
    },
}

/// The iceoryx2 isolation of one station: its prefix, its root path and the
/// `iceoryx2::config::Config` built from them.
#[derive(Debug, Clone)]
pub struct Station {
    name: String,
    prefix: String,
    root_path: PathBuf,
    config: Config,
}

impl PartialEq for Station {
    fn eq(&self, other: &Self) -> bool {
        self.prefix == other.prefix && self.root_path == other.root_path
    }
}

impl Eq for Station {}

impl Station {
    /// The station named `name` (`[a-z0-9-]`, at most 32 bytes) under the
    /// default root path.
    pub fn new(name: &str) -> Result<Self, StationError> {
        let prefix = station_prefix(name)?;
        Self::build(name.to_owned(), prefix, PathBuf::from(DEFAULT_ROOT_PATH))
    }

    /// The station whose prefix is `prefix` (as made by
    /// `incline_layout::services::station_prefix`), under the default root
    /// path.
    pub fn from_prefix(prefix: &str) -> Result<Self, StationError> {
        let name = station_name_from_prefix(prefix)?.to_owned();
        Self::build(name, prefix.to_owned(), PathBuf::from(DEFAULT_ROOT_PATH))
    }

    /// The station of this process, from [`PREFIX_ENV`] and (optionally)
    /// [`ROOT_ENV`], as set by [`Station::configure_command`].
    pub fn from_env() -> Result<Self, StationError> {
        let prefix = read_env(PREFIX_ENV)?.ok_or(StationError::EnvMissing)?;
        let station = Self::from_prefix(&prefix)?;
        match read_env(ROOT_ENV)? {
            Some(root) => station.with_root_path(root),
            None => Ok(station),
        }
    }

    /// A station with a name no other test or process on this host uses
    /// (process id, a per-process counter and the clock), for tests.
    pub fn unique_for_test() -> Self {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let name = format!("t{}-{n}-{}", std::process::id(), base36(nanos));
        // The name is made of [a-z0-9-] and is at most 1+10+1+10+1+6 bytes.
        Self::new(&name).unwrap_or_else(|e| unreachable!("test station name {name}: {e}"))
    }

    /// The same station under another iceoryx2 root path (absolute; created
    /// on first use). Every process of the station must use the same one.
    pub fn with_root_path(self, root: impl Into<PathBuf>) -> Result<Self, StationError> {
        Self::build(self.name, self.prefix, root.into())
    }

    fn build(name: String, prefix: String, root_path: PathBuf) -> Result<Self, StationError> {
        let bad = |reason| StationError::RootPath {
            path: root_path.clone(),
            reason,
        };
        if !root_path.is_absolute() {
            return Err(bad("not absolute"));
        }
        let mut root = root_path
            .to_str()
            .ok_or_else(|| bad("not UTF-8"))?
            .to_owned();
        if !root.ends_with('/') {
            root.push('/');
        }
        if root.len() + prefix.len() + SOCKET_NAME_TAIL > MAX_SOCKET_PATH {
            return Err(bad("too long for iceoryx2's Unix socket paths"));
        }
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|_| {
            StationError::Name(NameError::NotAStationPrefix {
                prefix: prefix.clone(),
            })
        })?;
        config
            .global
            .set_root_path(&Path::new(root.as_bytes()).map_err(|_| bad("not an iceoryx2 path"))?);
        Ok(Self {
            name,
            prefix,
            root_path: PathBuf::from(root),
            config,
        })
    }

    /// The station's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The station's iceoryx2 prefix, `inc_<name>_`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The station's iceoryx2 root path (ends with `/`).
    pub fn root_path(&self) -> &StdPath {
        &self.root_path
    }

    /// The iceoryx2 configuration every node of the station is built from.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The environment a child process needs to join this station.
    pub fn env_vars(&self) -> Vec<(&'static str, String)> {
        let mut vars = vec![(PREFIX_ENV, self.prefix.clone())];
        if self.root_path != StdPath::new(DEFAULT_ROOT_PATH) {
            vars.push((ROOT_ENV, self.root_path.to_string_lossy().into_owned()));
        }
        vars
    }

    /// Sets the environment of `cmd` so that the child joins this station
    /// (and does not inherit another station's root path).
    pub fn configure_command<'c>(&self, cmd: &'c mut Command) -> &'c mut Command {
        cmd.env_remove(ROOT_ENV);
        for (k, v) in self.env_vars() {
            cmd.env(k, v);
        }
        cmd
    }

    /// Creates a node of this station named `name` (e.g. `acquire/thigh-left`;
    /// at most 128 bytes). Creating a node also removes the resources of the
    /// station's dead nodes (iceoryx2's `cleanup_dead_nodes_on_creation`).
    pub fn create_node(&self, name: &str) -> Result<Node<ipc::Service>, NodeCreateError> {
        let invalid = || NodeCreateError::InvalidName {
            name: name.to_owned(),
        };
        if name.is_empty() || name.len() > MAX_NODE_NAME_LEN {
            return Err(invalid());
        }
        let node_name = NodeName::new(name).map_err(|_| invalid())?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .create::<ipc::Service>()
            .map_err(|source| NodeCreateError::Create {
                name: name.to_owned(),
                source,
            })
    }
}

fn read_env(var: &'static str) -> Result<Option<String>, StationError> {
    match std::env::var(OsStr::new(var)) {
        Ok(v) if v.is_empty() => Ok(None),
        Ok(v) => Ok(Some(v)),
        Err(std::env::VarError::NotPresent) => Ok(None),
        Err(std::env::VarError::NotUnicode(_)) => Err(StationError::EnvNotUnicode { var }),
    }
}

fn base36(mut v: u32) -> String {
    const DIGITS: &[u8; 36] = b"0123456789abcdefghijklmnopqrstuvwxyz";
    let mut out = Vec::new();
    loop {
        out.push(DIGITS[(v % 36) as usize]);
        v /= 36;
        if v == 0 {
            break;
        }
    }
    out.reverse();
    String::from_utf8_lossy(&out).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_carries_prefix_and_root() {
        let s = Station::new("lab-1").expect("valid");
        assert_eq!(s.prefix(), "inc_lab-1_");
        assert_eq!(s.config().global.prefix.as_str(), "inc_lab-1_");
        assert_eq!(s.root_path(), StdPath::new("/tmp/iceoryx2/"));
        assert_eq!(s.env_vars(), vec![(PREFIX_ENV, "inc_lab-1_".to_owned())]);
        let r = s.with_root_path("/run/incline").expect("valid");
        assert_eq!(r.root_path(), StdPath::new("/run/incline/"));
        assert_eq!(
            r.config().global.root_path().to_string(),
            "/run/incline/".to_owned()
        );
        assert_eq!(r.env_vars().len(), 2);
        assert_eq!(
            Station::from_prefix("inc_lab-1_").expect("valid").name(),
            "lab-1"
        );
    }

    #[test]
    fn bad_roots_and_prefixes_are_refused() {
        let s = Station::new("a").expect("valid");
        assert!(matches!(
            s.clone().with_root_path("relative/dir"),
            Err(StationError::RootPath { .. })
        ));
        assert!(matches!(
            s.with_root_path(format!("/{}", "x".repeat(80))),
            Err(StationError::RootPath { .. })
        ));
        assert!(Station::from_prefix("iox2_").is_err());
        assert!(Station::new("Bad_Name").is_err());
    }

    #[test]
    fn test_stations_are_unique() {
        let a = Station::unique_for_test();
        let b = Station::unique_for_test();
        assert_ne!(a, b);
        assert!(a.prefix().len() <= 4 + 32 + 1);
    }
}
