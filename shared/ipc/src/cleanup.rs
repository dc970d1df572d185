//! Removing what crashed processes leave behind, and everything of a station
//! when it shuts down; listing what remains (for tests).
//!
//! Why: a process killed with SIGKILL (or a crashing USB driver taking its
//! acquisition down) cannot remove its shared memory; iceoryx2 leaves it to
//! the survivors. iceoryx2 0.10 does so itself when a node is created or a
//! service opened (`cleanup_dead_nodes_on_creation`, `..._on_open`);
//! [`cleanup_dead_nodes`] does it on demand, and [`cleanup_station`] makes
//! sure a stopped station "leaves no shared memory behind".
//!
//! Where iceoryx2 0.10 keeps a station's resources (prefix `P`, root path
//! `R`, default `/tmp/iceoryx2/`; `<h>` a hash iceoryx2 adds to flat shared
//! memory names, `<id>` a u128 port/node/service id):
//!
//! * `/dev/shm/P<h>_<id>.dynamic` (a service's dynamic config),
//!   `/dev/shm/P<h>_<id>.data` (a publisher's data segment, about 2.5 MB for
//!   a raw stream), `/dev/shm/P<h>_<id>.event_mgmt` (a listener's event
//!   bits), and the publisher-subscriber connection queues;
//! * `R/services/P<hash>.service` (static service configs),
//!   `R/nodes/P<id>.node_monitor{,_context,_owner_lock}` (the lock that
//!   tells an alive node from a dead one),
//!   `R/nodes/<id>/P{node.details,<hash>.service_tag,<id>.port_tag}` (what a
//!   node owns, for cleaning up after it), `R/P<id>.event` (a listener's Unix
//!   datagram socket);
//! * `/dev/shm/P<hash>_node.<iceoryx2 version>.global_mgmt`: the station's
//!   *domain segment* (a node counter for unique ids). iceoryx2 never removes
//!   it by design (it outlives every node); [`cleanup_station`] does, and
//!   [`is_domain_segment`] recognises it.
//!
//! Shared memory and the files under `R` belong together: [`cleanup_station`]
//! removes both or, while a node of the station is alive, neither.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use iceoryx2::node::{NodeCleanupFailure, NodeListFailure, NodeView};
use iceoryx2::prelude::{ipc, CallbackProgression, MessagingPattern, Node, NodeState, Service};
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as StaticPattern;
use iceoryx2::service::{ServiceListError, ServiceRemoveError};

use crate::station::{NodeCreateError, Station};

/// Where POSIX shared memory objects appear on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// What [`cleanup_dead_nodes`] found and did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DeadNodeReport {
    /// Dead nodes whose resources were removed.
    pub removed: usize,
    /// Dead nodes another process was already cleaning up, or whose
    /// resources were already gone.
    pub skipped: usize,
    /// Dead nodes that could not be cleaned (permissions, another iceoryx2
    /// version), with the reason.
    pub failed: Vec<(String, NodeCleanupFailure)>,
    /// Alive nodes of the station: (process id, node name).
    pub alive: Vec<(i32, String)>,
    /// Nodes whose state could not be determined (permissions, damaged
    /// files).
    pub unknown: usize,
}

/// Why the nodes of a station could not be listed or cleaned.
#[derive(Debug, thiserror::Error)]
pub enum CleanupError {
    /// Listing the station's nodes failed (permissions on the root path, an
    /// interrupt).
    #[error("listing the nodes of station {prefix:?}: {source:?}")]
    ListNodes {
        /// The station prefix.
        prefix: String,
        /// iceoryx2's reason.
        source: NodeListFailure,
    },
    /// Listing the station's services failed.
    #[error("listing the services of station {prefix:?}: {source:?}")]
    ListServices {
        /// The station prefix.
        prefix: String,
        /// iceoryx2's reason.
        source: ServiceListError,
    },
    /// Nodes of the station are still alive; nothing but dead nodes was
    /// removed. Stop (and drop the nodes of) every process of the station
    /// first, including the caller's own.
    #[error("station {prefix:?} is still in use by {alive:?} (pid, node)")]
    StationInUse {
        /// The station prefix.
        prefix: String,
        /// The alive nodes: (process id, node name).
        alive: Vec<(i32, String)>,
    },
    /// The helper node for removing left-over services could not be
    /// created.
    #[error(transparent)]
    Node(#[from] NodeCreateError),
    /// A left-over service could not be removed.
    #[error("removing service {name:?}: {source:?}")]
    RemoveService {
        /// The service name.
        name: String,
        /// iceoryx2's reason.
        source: ServiceRemoveError,
    },
    /// Listing or removing left-over files failed.
    #[error("{action} {path:?}: {source}")]
    Io {
        /// What was being done.
        action: &'static str,
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Removes the resources of every dead node of `station` (processes that
/// exited without cleaning up, e.g. after `kill -9`). Safe while the station
/// runs: alive nodes are only counted.
pub fn cleanup_dead_nodes(station: &Station) -> Result<DeadNodeReport, CleanupError> {
    let mut report = DeadNodeReport::default();
    Node::<ipc::Service>::list(station.config(), |state| {
        match state {
            NodeState::Dead(view) => {
                let name = node_label(view.details());
                match view.try_remove_stale_resources() {
                    Ok(()) => {
                        tracing::info!(node = %name, prefix = station.prefix(), "removed dead node");
                        report.removed += 1;
                    }
                    Err(
                        NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode
                        | NodeCleanupFailure::ResourcesAlreadyCleanedUp,
                    ) => report.skipped += 1,
                    Err(e) => {
                        tracing::warn!(node = %name, error = ?e, "cannot remove dead node");
                        report.failed.push((name, e));
                    }
                }
            }
            NodeState::Alive(view) => {
                let (pid, name) = view
                    .details()
                    .as_ref()
                    .map(|d| (d.process_id().value(), d.name().as_str().to_owned()))
                    .unwrap_or((-1, String::from("?")));
                report.alive.push((pid, name));
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.unknown += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|source| CleanupError::ListNodes {
        prefix: station.prefix().to_owned(),
        source,
    })?;
    Ok(report)
}

fn node_label(details: &Option<iceoryx2::node::NodeDetails>) -> String {
    match details {
        Some(d) => format!("{} (pid {})", d.name().as_str(), d.process_id().value()),
        None => String::from("? (no details)"),
    }
}

/// What [`cleanup_station`] removed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StationCleanupReport {
    /// Dead nodes whose resources were removed.
    pub dead_nodes_removed: usize,
    /// Services that were still registered with no node left, and were
    /// removed by force.
    pub services_removed: Vec<String>,
    /// The station's domain segment was removed (it exists once any node of
    /// the station was created; iceoryx2 keeps it by design).
    pub domain_segment_removed: bool,
    /// Other files that iceoryx2 had not removed (shared memory and files
    /// under the root path), deleted last. Empty after a clean shutdown.
    pub files_removed: Vec<PathBuf>,
}

/// File-name suffix of a station's domain segment (`..global_mgmt`), the
/// one file iceoryx2 0.10 keeps after the last node of a prefix is gone.
pub const DOMAIN_SEGMENT_SUFFIX: &str = ".global_mgmt";

/// True for the station's domain segment
/// (`/dev/shm/<prefix><hash>_node.<version>.global_mgmt`), which iceoryx2
/// keeps while the station is not running; false for every other file.
pub fn is_domain_segment(path: &Path) -> bool {
    path.starts_with(SHM_DIR)
        && path
            .file_name()
            .is_some_and(|n| n.to_string_lossy().ends_with(DOMAIN_SEGMENT_SUFFIX))
}

/// Removes every resource of `station`: dead nodes' resources, services
/// left registered, and finally any file of its prefix under /dev/shm and the
/// root path, including the domain segment iceoryx2 keeps by design. For the supervisor after all its children have exited (and it
/// has dropped its own nodes); refuses with [`CleanupError::StationInUse`]
/// while any node of the station is alive.
pub fn cleanup_station(station: &Station) -> Result<StationCleanupReport, CleanupError> {
    let dead = cleanup_dead_nodes(station)?;
    if !dead.alive.is_empty() {
        return Err(CleanupError::StationInUse {
            prefix: station.prefix().to_owned(),
            alive: dead.alive,
        });
    }
    let mut report = StationCleanupReport {
        dead_nodes_removed: dead.removed,
        ..Default::default()
    };

    let mut leftover = Vec::new();
    ipc::Service::list(station.config(), |service| {
        let cfg = &service.static_details;
        let pattern = match cfg.messaging_pattern() {
            StaticPattern::PublishSubscribe(_) => Some(MessagingPattern::PublishSubscribe),
            StaticPattern::Event(_) => Some(MessagingPattern::Event),
            StaticPattern::RequestResponse(_) => Some(MessagingPattern::RequestResponse),
            StaticPattern::Blackboard(_) => Some(MessagingPattern::Blackboard),
            // Patterns added by later iceoryx2 versions are not ours.
            _ => None,
        };
        if let Some(pattern) = pattern {
            leftover.push((*cfg.name(), pattern));
        }
        CallbackProgression::Continue
    })
    .map_err(|source| CleanupError::ListServices {
        prefix: station.prefix().to_owned(),
        source,
    })?;
    if !leftover.is_empty() {
        let node = station.create_node("incline/cleanup")?;
        for (name, pattern) in leftover {
            // SAFETY: iceoryx2 requires that no other process uses the
            // service. Every node of the station is dead (checked above:
            // `alive` was empty) and this process's only node is the helper,
            // which opened no service.
            #[allow(unsafe_code)]
            let removed = unsafe { node.force_remove_service(&name, pattern) };
            match removed {
                Ok(true) => report.services_removed.push(name.as_str().to_owned()),
                Ok(false) => {}
                Err(source) => {
                    return Err(CleanupError::RemoveService {
                        name: name.as_str().to_owned(),
                        source,
                    })
                }
            }
        }
        drop(node);
    }

    // Both or neither: no node is alive, so remove the shared memory and the
    // files under the root path together.
    let files = station_files(station)?;
    let mut parents = BTreeSet::new();
    for path in files {
        std::fs::remove_file(&path).map_err(|source| CleanupError::Io {
            action: "removing",
            path: path.clone(),
            source,
        })?;
        if let Some(parent) = path.parent() {
            parents.insert(parent.to_path_buf());
        }
        if is_domain_segment(&path) {
            report.domain_segment_removed = true;
        } else {
            report.files_removed.push(path);
        }
    }
    // Node directories (`R/nodes/<id>/`) carry no prefix; remove those that
    // held only this station's files.
    let nodes_dir = station.root_path().join("nodes");
    for dir in parents {
        if dir.parent() == Some(nodes_dir.as_path()) {
            let _ = std::fs::remove_dir(&dir);
        }
    }
    if !report.files_removed.is_empty() {
        tracing::warn!(
            prefix = station.prefix(),
            files = report.files_removed.len(),
            "removed files iceoryx2 had left behind"
        );
    }
    Ok(report)
}

/// Every file of `station` that exists now: `/dev/shm/<prefix>*` and files
/// named `<prefix>*` anywhere under the station's root path, sorted. Empty
/// when the station left nothing behind.
pub fn station_files(station: &Station) -> Result<Vec<PathBuf>, CleanupError> {
    let mut found = Vec::new();
    collect(Path::new(SHM_DIR), station.prefix(), false, &mut found)?;
    collect(station.root_path(), station.prefix(), true, &mut found)?;
    found.sort();
    Ok(found)
}

fn collect(
    dir: &Path,
    prefix: &str,
    recurse: bool,
    found: &mut Vec<PathBuf>,
) -> Result<(), CleanupError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(source) => {
            return Err(CleanupError::Io {
                action: "listing",
                path: dir.to_path_buf(),
                source,
            })
        }
    };
    for entry in entries {
        let entry = entry.map_err(|source| CleanupError::Io {
            action: "listing",
            path: dir.to_path_buf(),
            source,
        })?;
        let path = entry.path();
        // Entries vanish while others shut down; skip what is gone.
        let Ok(kind) = entry.file_type() else {
            continue;
        };
        if kind.is_dir() {
            if recurse {
                collect(&path, prefix, true, found)?;
            }
        } else if entry.file_name().to_string_lossy().starts_with(prefix) {
            found.push(path);
        }
    }
    Ok(())
}
