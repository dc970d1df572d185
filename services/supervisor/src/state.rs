//! The station's state folder between runs: what `incline run --fresh`
//! and `incline replay` do with what an earlier run left. Nothing recorded
//! is ever deleted: recordings and checkpoints are kept aside
//! (`<name>.before-<unix time>`); only the sources' positions (where each
//! file replay had got to) are removed. Each function returns what it did,
//! for the front end to say.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::config::StationConfig;

/// What [`start_over`] did.
#[derive(Debug, Default)]
pub struct StartedOver {
    /// The folder of source positions removed (there was one).
    pub positions_removed: Option<PathBuf>,
    /// The checkpoints folder, and where it is kept now.
    pub checkpoints_kept: Option<(PathBuf, PathBuf)>,
    /// Each recording file that existed, and where it is kept now.
    pub recordings_kept: Vec<(PathBuf, PathBuf)>,
}

/// Removes the recorded positions of the file sources in `state_dir`
/// (`sources/`), so every file is replayed from its first sample; returns
/// the folder when there was one.
pub fn forget_positions(state_dir: &Path) -> Result<Option<PathBuf>> {
    let dir = state_dir.join("sources");
    match std::fs::remove_dir_all(&dir) {
        Ok(()) => Ok(Some(dir)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("removing {}", dir.display())),
    }
}

/// `incline run --fresh`: every source from its first sample, new
/// checkpoints and new recordings; the earlier run's checkpoints and
/// recordings kept aside.
pub fn start_over(cfg: &StationConfig) -> Result<StartedOver> {
    let mut done = StartedOver {
        positions_removed: forget_positions(&cfg.state_dir)?,
        ..StartedOver::default()
    };
    let checkpoints = cfg.state_dir.join("checkpoints");
    if checkpoints.exists() {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let to = cfg.state_dir.join(format!("checkpoints.before-{stamp}"));
        std::fs::rename(&checkpoints, &to)
            .with_context(|| format!("moving {} aside", checkpoints.display()))?;
        done.checkpoints_kept = Some((checkpoints, to));
    }
    done.recordings_kept = set_recordings_aside(cfg)?;
    Ok(done)
}

/// Moves every segment's existing recording aside; returns each file moved
/// and where it went.
pub fn set_recordings_aside(cfg: &StationConfig) -> Result<Vec<(PathBuf, PathBuf)>> {
    let mut moved = Vec::new();
    for g in &cfg.segments {
        let paths = incline_publisher::recording::SegmentPaths {
            dir: cfg.record_dir.clone(),
            segment: g.name.clone(),
            rotation: cfg.recording.rotation,
            compression: cfg.recording.compression,
        };
        moved.extend(incline_publisher::recording::set_aside(&paths)?);
    }
    Ok(moved)
}
