//! `state_dir/devices/<sensor>.json`: which physical device a live
//! sensor's samples come from, and from which `seq` on.
//!
//! Why: a serial port is not a device. An Xsens unit says its DeviceID when
//! asked (the acquisition asks at every connection), and the calibration
//! of gain, offset and temperature drift belongs to that unit
//! (`state_dir/calibration/<device>.json`), not to the port or the
//! station file's sensor name: a unit moved to another port, or another
//! unit plugged into this one, must take its own calibration along. The
//! acquisition learns the identifier before the connection's first sample;
//! the calibrating worker learns of it through this file, which the
//! acquisition writes (whole, [`crate::replace_state_file`]) before it
//! publishes the first sample from the device, and that sample carries
//! `raw_flags::DEVICE_NOTED`. The file keeps the last
//! [`DEVICE_FILE_ENTRIES`] changes, so a worker that restarts and is sent
//! older samples again still finds which device each came from.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Version of the device file format.
pub const DEVICE_FILE_VERSION: u32 = 1;

/// Changes of device a device file keeps (the oldest go first).
pub const DEVICE_FILE_ENTRIES: usize = 32;

/// What a device file holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceFile {
    /// [`DEVICE_FILE_VERSION`].
    pub version: u32,
    /// The sensor (raw stream key) whose port this is.
    pub sensor: String,
    /// The devices seen, oldest first, each from its first sample on.
    pub devices: Vec<DeviceEntry>,
}

/// One device on the port, from its first sample on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceEntry {
    /// `seq` of its first sample on the sensor's raw stream.
    pub from_seq: u64,
    /// The identifier it said (an Xsens DeviceID: `xsens-03701A2B`); `None`:
    /// it said none (a protocol without one, or the device refused), and
    /// the sensor's own name stands for it.
    pub device_id: Option<String>,
    /// The acquisition's connection number it was noted on (1: its first).
    pub connection: u64,
    /// Wall-clock time of the note, Unix seconds.
    pub noted_unix_s: f64,
}

impl DeviceFile {
    /// An empty file of `sensor`.
    pub fn new(sensor: &str) -> Self {
        Self {
            version: DEVICE_FILE_VERSION,
            sensor: sensor.to_string(),
            devices: Vec::new(),
        }
    }

    /// The device the sample `seq` came from: the last entry at or before
    /// it (`None`: the file does not go back that far).
    pub fn at(&self, seq: u64) -> Option<&DeviceEntry> {
        self.devices.iter().rev().find(|d| d.from_seq <= seq)
    }

    /// The device noted last.
    pub fn current(&self) -> Option<&DeviceEntry> {
        self.devices.last()
    }

    /// Notes `entry` as the device from its `from_seq` on. Entries at or
    /// after that `seq` go (the numbering started again: a new state
    /// folder); the oldest go beyond [`DEVICE_FILE_ENTRIES`].
    pub fn note(&mut self, entry: DeviceEntry) {
        self.devices.retain(|d| d.from_seq < entry.from_seq);
        self.devices.push(entry);
        let over = self.devices.len().saturating_sub(DEVICE_FILE_ENTRIES);
        self.devices.drain(..over);
    }
}

/// The device file of `sensor` in the station's state folder.
pub fn path_in(state_dir: &Path, sensor: &str) -> PathBuf {
    state_dir.join("devices").join(format!("{sensor}.json"))
}

/// Writes a device file (whole: a reader sees the old one or this one),
/// its folder made if needed.
pub fn save(path: &Path, f: &DeviceFile) -> anyhow::Result<()> {
    use anyhow::Context;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    crate::checkpoint::save_json(path, f, "the device file")
}

/// Reads a device file; `Ok(None)` when there is none.
pub fn load(path: &Path) -> anyhow::Result<Option<DeviceFile>> {
    crate::checkpoint::load_json(
        path,
        |f: &DeviceFile| f.version,
        DEVICE_FILE_VERSION,
        "device file",
    )
}

/// The calibration file of the device that `device_file` names last (its
/// identifier's file beside `fallback`), else `fallback` (the file of the
/// sensor's configured device): what the publisher reports for a sensor
/// whose device is learnt from the device.
pub fn current_calibration_path(device_file: &Path, fallback: &Path) -> PathBuf {
    let id = load(device_file)
        .ok()
        .flatten()
        .and_then(|f| f.current().and_then(|d| d.device_id.clone()));
    match id {
        Some(id) => {
            crate::checkpoint::calibration_path(fallback.parent().unwrap_or(Path::new("")), &id)
        }
        None => fallback.to_path_buf(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(from_seq: u64, id: Option<&str>) -> DeviceEntry {
        DeviceEntry {
            from_seq,
            device_id: id.map(str::to_string),
            connection: 1,
            noted_unix_s: 0.0,
        }
    }

    #[test]
    fn each_sample_finds_the_device_it_came_from() {
        let mut f = DeviceFile::new("s");
        assert!(f.at(0).is_none() && f.current().is_none());
        f.note(entry(0, Some("xsens-0001")));
        f.note(entry(500, None));
        f.note(entry(900, Some("xsens-0002")));
        assert_eq!(
            f.at(0).and_then(|d| d.device_id.as_deref()),
            Some("xsens-0001")
        );
        assert_eq!(
            f.at(499).and_then(|d| d.device_id.as_deref()),
            Some("xsens-0001")
        );
        assert_eq!(f.at(500).map(|d| d.device_id.is_none()), Some(true));
        assert_eq!(
            f.at(10_000).and_then(|d| d.device_id.as_deref()),
            Some("xsens-0002")
        );
        // The numbering started again: what came after is forgotten.
        f.note(entry(100, Some("xsens-0003")));
        assert_eq!(f.devices.len(), 2);
        assert_eq!(
            f.at(950).and_then(|d| d.device_id.as_deref()),
            Some("xsens-0003")
        );
        // Bounded: the oldest go.
        for i in 0..100u64 {
            f.note(entry(1000 + i, Some("x")));
        }
        assert_eq!(f.devices.len(), DEVICE_FILE_ENTRIES);
        assert!(f.at(1000).is_none());
        assert_eq!(f.at(1099).map(|d| d.from_seq), Some(1099));
    }

    #[test]
    fn the_file_round_trips_and_names_the_calibration_file() {
        let dir = std::env::temp_dir().join(format!("incline-devfile-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = path_in(&dir, "imu");
        let fallback = dir.join("calibration").join("imu.json");
        assert_eq!(load(&path).ok(), Some(None));
        assert_eq!(current_calibration_path(&path, &fallback), fallback);
        let mut f = DeviceFile::new("imu");
        f.note(entry(0, Some("xsens-03701A2B")));
        save(&path, &f).unwrap();
        assert_eq!(load(&path).unwrap(), Some(f.clone()));
        assert_eq!(
            current_calibration_path(&path, &fallback),
            dir.join("calibration").join("xsens-03701A2B.json")
        );
        f.note(entry(10, None));
        save(&path, &f).unwrap();
        assert_eq!(current_calibration_path(&path, &fallback), fallback);
        std::fs::write(&path, b"{not json").unwrap();
        assert!(load(&path).is_err());
        assert_eq!(current_calibration_path(&path, &fallback), fallback);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
