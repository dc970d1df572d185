//! The station file (`station.toml`): parsed with unknown keys refused,
//! then validated into resolved types; every error names the key and says
//! why. Relative paths are relative to the station file's folder.

use anyhow::{anyhow, bail, Context, Result};
use incline_publisher::recording::{RecordingOptions, Rotation};
use serde::Deserialize;
use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// `[station]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationSection {
    /// Station name: `[a-z0-9-]`, isolates its shared memory from any other.
    pub name: String,
    /// Folder for checkpoints, status and (by default) recordings.
    pub state_dir: PathBuf,
    /// Folder of the per-segment estimate recordings (default `state_dir/recordings`).
    #[serde(default)]
    pub record_dir: Option<PathBuf>,
    /// Address of /metrics (default 127.0.0.1:9464; "off" to disable).
    #[serde(default)]
    pub metrics: Option<String>,
}

/// `[restart]`: what the supervisor does when a process dies.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartSection {
    /// `never`, `on-failure` (default) or `always`.
    pub policy: String,
    /// Give up on a process after this many restarts within `window_s`.
    pub max_restarts: u32,
    /// Window for `max_restarts`, s.
    pub window_s: f64,
    /// First restart delay, s; doubles with each restart in the window.
    pub backoff_initial_s: f64,
    /// Cap of the restart delay, s.
    pub backoff_max_s: f64,
    /// On stop, how long a process may take after SIGTERM before SIGKILL, s.
    pub stop_timeout_s: f64,
    /// A process without a heartbeat for this long is hung: killed and
    /// restarted, s (0: never).
    pub hang_timeout_s: f64,
    /// Samples each acquisition keeps to send again to a worker that
    /// restarts (it resumes from its checkpoint and asks for the samples
    /// after it); 0: none kept (a restart loses the samples in between).
    pub rewind_samples: u64,
}

/// Most samples `restart.rewind_samples` may keep (104 bytes each: 109 MB).
pub const MAX_REWIND_SAMPLES: u64 = 1 << 20;

impl Default for RestartSection {
    fn default() -> Self {
        Self {
            policy: "on-failure".into(),
            max_restarts: 10,
            window_s: 300.0,
            backoff_initial_s: 0.2,
            backoff_max_s: 10.0,
            stop_timeout_s: 5.0,
            hang_timeout_s: 5.0,
            rewind_samples: incline_acquire::REWIND_DEPTH as u64,
        }
    }
}

impl RestartSection {
    /// Validated, in the supervisor's units; errors name the key.
    pub fn resolve(&self) -> Result<Restart> {
        let r = self;
        let policy = match r.policy.as_str() {
            "never" => Policy::Never,
            "on-failure" => Policy::OnFailure,
            "always" => Policy::Always,
            p => bail!("`restart.policy` = {p:?}: use never, on-failure or always"),
        };
        Ok(Restart {
            policy,
            max_restarts: r.max_restarts,
            window: secs("restart.window_s", r.window_s)?,
            backoff_initial: secs("restart.backoff_initial_s", r.backoff_initial_s)?,
            backoff_max: secs("restart.backoff_max_s", r.backoff_max_s)?,
            stop_timeout: secs("restart.stop_timeout_s", r.stop_timeout_s)?,
            hang_timeout: hang_timeout(r.hang_timeout_s)?,
            rewind_samples: if r.rewind_samples <= MAX_REWIND_SAMPLES {
                r.rewind_samples
            } else {
                bail!(
                "`restart.rewind_samples` = {}: at most {MAX_REWIND_SAMPLES} (each kept sample is 104 bytes of memory per sensor)",
                r.rewind_samples
            )
            },
        })
    }
}

/// `[[sensor]]`: one device and how to read it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSection {
    /// Sensor name (stream key): `[a-z0-9-]`.
    pub name: String,
    /// Transport: `file` (a CSV, .cwa or raw recording replayed),
    /// `simulate` (a simulated recording, generated as it is published),
    /// `serial` (a serial port: USB-serial, Bluetooth SPP) or `hid` (a
    /// USB-HID sensor).
    pub kind: String,
    /// `file`: the recording.
    #[serde(default)]
    pub path: Option<PathBuf>,
    /// `simulate`: the arguments of `incline simulate` whose recording
    /// the sensor streams (generated as it is published, nothing written),
    /// e.g. `"--scenario adl --segment trunk --seed 3 --duration 86400"`.
    #[serde(default)]
    pub simulate: Option<String>,
    /// `file`/`simulate`: replay speed, `"max"` or a factor of real time (default "1").
    #[serde(default)]
    pub speed: Option<String>,
    /// Sample rate, Hz (default: from the file's time stamps, or the
    /// device protocol's rate).
    #[serde(default)]
    pub rate_hz: Option<f64>,
    /// `serial`/`hid`: the device protocol (`xbus`, `shimmer`, `line`;
    /// `hid-sensor` for `hid`).
    #[serde(default)]
    pub protocol: Option<String>,
    /// `serial`/`hid`: the protocol's settings table.
    #[serde(default)]
    pub settings: Option<toml::Value>,
    /// `serial`: the port (prefer /dev/serial/by-id/... names).
    #[serde(default)]
    pub port: Option<PathBuf>,
    /// `serial`: baud rate (default 115200).
    #[serde(default)]
    pub baud: Option<u32>,
    /// `serial`: data bits (default 8).
    #[serde(default)]
    pub data_bits: Option<u8>,
    /// `serial`: parity, none/odd/even (default none).
    #[serde(default)]
    pub parity: Option<String>,
    /// `serial`: stop bits (default 1).
    #[serde(default)]
    pub stop_bits: Option<u8>,
    /// `serial`: flow control, none/software/hardware (default none).
    #[serde(default)]
    pub flow_control: Option<String>,
    /// `hid`: `VID:PID[:SERIAL]` in hex, or `fake` (an emulated device).
    #[serde(default)]
    pub hid: Option<String>,
    /// `serial`/`hid`: record the raw transport bytes to
    /// `state_dir/raw/<name>.raw` (default true).
    #[serde(default)]
    pub record_raw: Option<bool>,
    /// `serial`/`hid`: longest wait between reconnection attempts, s
    /// (default 1).
    #[serde(default)]
    pub reconnect_max_s: Option<f64>,
    /// Calibrate the sensor's gain, offset and temperature drift online and
    /// feed the filter calibrated acceleration (default false: the plain
    /// filter, as `incline estimate` without `--calibrate`).
    #[serde(default)]
    pub calibrate: Option<bool>,
    /// With `calibrate`: calibration settings (TOML, the keys of `incline
    /// calibrate --calibration`; default: every default).
    #[serde(default)]
    pub calibration: Option<PathBuf>,
    /// The physical sensor's id or serial, which its calibration is kept
    /// under (`state_dir/calibration/<device_id>.json`), so it follows the
    /// sensor to another segment or station file. Default: a `.cwa`
    /// recording's device id (`axivity-<id>`), a HID device chosen by its
    /// serial number (`hid-<vid>-<pid>-<serial>`), what a live device says
    /// it is at each connection (an Xsens DeviceID, `xsens-<id>`), else the
    /// sensor's name.
    /// Two calibrating sensors may not share a file.
    #[serde(default)]
    pub device_id: Option<String>,
}

/// `[[segment]]`: one body segment and the sensor strapped to it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentSection {
    /// Segment name (stream key and recording file name): `[a-z0-9-]`.
    pub name: String,
    /// The sensor's name.
    pub sensor: String,
    /// Filter parameters (TOML, as for `incline estimate --params`).
    #[serde(default)]
    pub params: Option<PathBuf>,
}

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationFile {
    /// `[station]`.
    pub station: StationSection,
    /// `[restart]`.
    #[serde(default)]
    pub restart: RestartSection,
    /// `[[sensor]]`.
    #[serde(default)]
    pub sensor: Vec<SensorSection>,
    /// `[[segment]]`.
    #[serde(default)]
    pub segment: Vec<SegmentSection>,
    /// `[recording]`.
    #[serde(default)]
    pub recording: RecordingSection,
}

/// `[recording]`: how the estimate recordings are kept (defaults that a
/// station running for weeks survives: a zstd file per UTC day).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordingSection {
    /// "day", "hour" or "never".
    pub rotate: String,
    /// "zstd" or "none".
    pub compression: String,
    /// zstd level, 1..=19.
    pub zstd_level: i32,
    /// Remove periods older than this many days (absent: keep everything).
    pub keep_days: Option<u32>,
    /// Convert each closed period to Parquet.
    pub parquet: bool,
    /// "host" or "device".
    pub clock: String,
}

impl Default for RecordingSection {
    fn default() -> Self {
        Self {
            rotate: "day".into(),
            compression: "zstd".into(),
            zstd_level: 1,
            keep_days: None,
            parquet: false,
            clock: "host".into(),
        }
    }
}

impl RecordingSection {
    /// Validated options; errors name the key.
    pub fn resolve(&self) -> Result<RecordingOptions> {
        let rotation = self
            .rotate
            .parse()
            .map_err(|e| anyhow!("`recording.rotate` = {e}"))?;
        let compression = self
            .compression
            .parse()
            .map_err(|e| anyhow!("`recording.compression` = {e}"))?;
        let clock = self
            .clock
            .parse()
            .map_err(|e| anyhow!("`recording.clock` = {e}"))?;
        if !(1..=19).contains(&self.zstd_level) {
            bail!(
                "`recording.zstd_level` = {}: must be 1..=19",
                self.zstd_level
            );
        }
        if self.keep_days == Some(0) {
            bail!("`recording.keep_days` = 0: keep at least one day (or leave it out to keep everything)");
        }
        if self.parquet && rotation == Rotation::Never {
            bail!("`recording.parquet` needs `recording.rotate` = \"day\" or \"hour\" (closed periods are converted)");
        }
        if self.keep_days.is_some() && rotation == Rotation::Never {
            bail!("`recording.keep_days` needs `recording.rotate` = \"day\" or \"hour\"");
        }
        Ok(RecordingOptions {
            rotation,
            compression,
            zstd_level: self.zstd_level,
            parquet: self.parquet,
            keep_days: self.keep_days,
            clock,
        })
    }
}

/// Restart policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Policy {
    /// Never restart.
    Never,
    /// Restart after a non-zero exit or a signal.
    OnFailure,
    /// Restart after any exit.
    Always,
}

/// Resolved restart settings.
#[derive(Debug, Clone)]
pub struct Restart {
    /// The policy.
    pub policy: Policy,
    /// Restarts allowed per window.
    pub max_restarts: u32,
    /// The window.
    pub window: std::time::Duration,
    /// First delay.
    pub backoff_initial: std::time::Duration,
    /// Delay cap.
    pub backoff_max: std::time::Duration,
    /// SIGTERM to SIGKILL.
    pub stop_timeout: std::time::Duration,
    /// Silence after which a process is hung (`None`: liveness not
    /// watched).
    pub hang_timeout: Option<std::time::Duration>,
    /// Samples each acquisition keeps for a restarted worker.
    pub rewind_samples: u64,
}

/// A resolved sensor.
#[derive(Debug, Clone)]
pub struct Sensor {
    /// Name.
    pub name: String,
    /// Numeric id (its index).
    pub id: u32,
    /// Where its samples come from.
    pub source: SensorSource,
    /// Rate, Hz.
    pub rate_hz: f64,
    /// Online calibration, if on.
    pub calibration: Option<SensorCalibration>,
}

/// A sensor's online calibration.
#[derive(Debug, Clone)]
pub struct SensorCalibration {
    /// Settings file, checked to parse.
    pub settings: Option<PathBuf>,
    /// The physical sensor (`device_id`, a `.cwa` file's device id, or the
    /// sensor's name).
    pub device: String,
    /// A live sensor without `device_id`: the device file its acquisition
    /// writes (`state_dir/devices/<sensor>.json`), whose identifier (an
    /// Xsens DeviceID, said at every connection) chooses the calibration
    /// from each sample on; `device` stands for a device that says none.
    pub device_file: Option<PathBuf>,
}

/// Where a sensor's samples come from.
#[derive(Debug, Clone)]
pub enum SensorSource {
    /// A recording replayed.
    File {
        /// The recording.
        path: PathBuf,
        /// `max` or a factor.
        speed: incline_acquire::Speed,
    },
    /// A simulated recording.
    Simulated {
        /// The settings (what `incline simulate` with the station file's
        /// `simulate` arguments uses).
        config: Box<incline_sim::SimConfig>,
        /// `max` or a factor.
        speed: incline_acquire::Speed,
    },
    /// A live device: the acquisition's arguments that name it and its
    /// protocol (the supervisor adds the rest).
    Live {
        /// Serial port or HID device, protocol and settings, raw recording.
        acquire: Box<incline_acquire::AcquireArgs>,
    },
}

/// A resolved segment.
#[derive(Debug, Clone)]
pub struct Segment {
    /// Name.
    pub name: String,
    /// Numeric id (its index).
    pub id: u32,
    /// Index into the sensors.
    pub sensor: usize,
    /// Parameters file, checked to parse.
    pub params: Option<PathBuf>,
}

/// A resolved station.
#[derive(Debug, Clone)]
pub struct StationConfig {
    /// Name.
    pub name: String,
    /// State folder.
    pub state_dir: PathBuf,
    /// Recording folder.
    pub record_dir: PathBuf,
    /// /metrics address.
    pub metrics: Option<SocketAddr>,
    /// Restart settings.
    pub restart: Restart,
    /// Sensors.
    pub sensors: Vec<Sensor>,
    /// Segments.
    pub segments: Vec<Segment>,
    /// How the recordings are kept.
    pub recording: RecordingOptions,
}

/// Checks that `v`, the value of `key`, is a name the station can use in
/// file and service names: 1-32 characters of a-z, 0-9 and `-`.
pub fn key_name(key: &str, v: &str) -> Result<()> {
    if v.is_empty()
        || v.len() > 32
        || !v
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
    {
        bail!("`{key}` = {v:?}: must be 1-32 characters of a-z, 0-9 and -");
    }
    Ok(())
}

fn secs(key: &str, v: f64) -> Result<std::time::Duration> {
    if !(v.is_finite() && (0.0..1e7).contains(&v)) {
        bail!("`{key}` = {v}: must be a number of seconds >= 0");
    }
    Ok(std::time::Duration::from_secs_f64(v))
}

/// `restart.hang_timeout_s`: 0 turns liveness off; otherwise at least two
/// heartbeat intervals, or a healthy idle process would be taken for hung.
fn hang_timeout(v: f64) -> Result<Option<std::time::Duration>> {
    let d = secs("restart.hang_timeout_s", v)?;
    if d.is_zero() {
        return Ok(None);
    }
    let min = 2 * incline_ipc::heartbeat::BEAT_INTERVAL;
    if d < min {
        bail!(
            "`restart.hang_timeout_s` = {v}: must be 0 (liveness off) or at least {} s (a healthy process beats every {} s)",
            min.as_secs_f64(),
            incline_ipc::heartbeat::BEAT_INTERVAL.as_secs_f64()
        );
    }
    Ok(Some(d))
}

impl StationFile {
    /// Parse a station file's text (errors name the key and line).
    pub fn parse(text: &str) -> Result<Self> {
        toml::from_str(text).map_err(|e| anyhow!("{e}"))
    }

    /// Validate and resolve; `base` is the folder relative paths start from.
    pub fn resolve(self, base: &Path) -> Result<StationConfig> {
        let abs = |p: &Path| {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };
        key_name("station.name", &self.station.name)?;
        let state_dir = abs(&self.station.state_dir);
        let record_dir = self
            .station
            .record_dir
            .as_deref()
            .map(abs)
            .unwrap_or_else(|| state_dir.join("recordings"));
        let metrics = match self.station.metrics.as_deref() {
            None => Some(SocketAddr::from(([127, 0, 0, 1], 9464))),
            Some("off") => None,
            Some(a) => Some(a.parse().map_err(|e| {
                anyhow!("`station.metrics` = {a:?}: {e} (give ip:port, e.g. 127.0.0.1:9464, or \"off\")")
            })?),
        };
        let restart = self.restart.resolve()?;
        if self.sensor.is_empty() {
            bail!("`sensor`: the station needs at least one [[sensor]]");
        }
        if self.segment.is_empty() {
            bail!("`segment`: the station needs at least one [[segment]]");
        }
        let mut names = BTreeSet::new();
        let mut calibration_files = std::collections::BTreeMap::new();
        let mut sensors = Vec::new();
        for (i, s) in self.sensor.iter().enumerate() {
            key_name(&format!("sensor[{i}].name"), &s.name)?;
            if !names.insert(s.name.clone()) {
                bail!(
                    "`sensor[{i}].name` = {:?}: a second sensor of that name",
                    s.name
                );
            }
            let (source, rate_hz) = match s.kind.as_str() {
                "file" => resolve_file(i, s, &abs)?,
                "simulate" => resolve_simulated(i, s)?,
                "serial" | "hid" => resolve_live(i, s, &abs, &state_dir)?,
                other => bail!(
                    "`sensor[{i}].kind` = {other:?}: use \"file\" (a recording replayed), \"simulate\", \"serial\" or \"hid\""
                ),
            };
            let calibration = resolve_calibration(i, s, &source, &abs)?;
            if let Some(c) = &calibration {
                // One file per physical sensor: two sensors writing the
                // same one would overwrite each other's calibration.
                let file = incline_process::checkpoint::calibration_path(Path::new(""), &c.device);
                if let Some((j, other)) =
                    calibration_files.insert(file.clone(), (i, c.device.clone()))
                {
                    bail!(
                        "`sensor[{i}]` (device {:?}) and `sensor[{j}]` (device {other:?}) would keep their calibration in the same file, calibration/{}: give them distinct `device_id`s",
                        c.device,
                        file.display()
                    );
                }
            }
            sensors.push(Sensor {
                name: s.name.clone(),
                id: i as u32,
                source,
                rate_hz,
                calibration,
            });
        }
        let mut seg_names = BTreeSet::new();
        let mut used = BTreeSet::new();
        let mut segments = Vec::new();
        for (i, g) in self.segment.iter().enumerate() {
            key_name(&format!("segment[{i}].name"), &g.name)?;
            if !seg_names.insert(g.name.clone()) {
                bail!(
                    "`segment[{i}].name` = {:?}: a second segment of that name",
                    g.name
                );
            }
            let sensor = sensors
                .iter()
                .position(|s| s.name == g.sensor)
                .ok_or_else(|| {
                    anyhow!(
                        "`segment[{i}].sensor` = {:?}: no [[sensor]] of that name",
                        g.sensor
                    )
                })?;
            if !used.insert(sensor) {
                bail!(
                    "`segment[{i}].sensor` = {:?}: already strapped to another segment",
                    g.sensor
                );
            }
            let params = g.params.as_deref().map(abs);
            if let Some(p) = &params {
                incline_worker::load_params(Some(p))
                    .with_context(|| format!("`segment[{i}].params`"))?;
            }
            segments.push(Segment {
                name: g.name.clone(),
                id: i as u32,
                sensor,
                params,
            });
        }
        Ok(StationConfig {
            name: self.station.name,
            state_dir,
            record_dir,
            metrics,
            restart,
            sensors,
            segments,
            recording: self.recording.resolve()?,
        })
    }
}

fn resolve_calibration(
    i: usize,
    s: &SensorSection,
    source: &SensorSource,
    abs: &dyn Fn(&Path) -> PathBuf,
) -> Result<Option<SensorCalibration>> {
    if s.calibrate != Some(true) {
        for (k, present) in [
            ("calibration", s.calibration.is_some()),
            ("device_id", s.device_id.is_some()),
        ] {
            if present {
                bail!("`sensor[{i}].{k}`: only with `calibrate = true`");
            }
        }
        return Ok(None);
    }
    let settings = s.calibration.as_deref().map(abs);
    if let Some(p) = &settings {
        incline_worker::load_calibration_model(Some(p))
            .map_err(|e| anyhow!("`sensor[{i}].calibration`: {e:#}"))?;
    }
    let mut device_file = None;
    let device = match &s.device_id {
        Some(d) => {
            let d = d.trim();
            if d.is_empty() || d.len() > 128 || d.chars().any(char::is_control) {
                bail!(
                    "`sensor[{i}].device_id` = {d:?}: give the device's id or serial (1-128 printable characters)"
                );
            }
            d.to_string()
        }
        None => match source {
            SensorSource::File { path, .. } => {
                incline_devices::source::device_id(path).unwrap_or_else(|| s.name.clone())
            }
            // A HID device chosen by its serial number is that device
            // wherever it is plugged in.
            SensorSource::Live { acquire } => acquire
                .hid
                .as_deref()
                .and_then(|h| h.parse::<incline_acquire::hid::HidSelector>().ok())
                .and_then(|sel| {
                    let serial = sel.serial?;
                    Some(format!(
                        "hid-{:04x}-{:04x}-{serial}",
                        sel.vendor_id, sel.product_id
                    ))
                })
                .unwrap_or_else(|| {
                    // Else what the device says at its connections.
                    device_file.clone_from(&acquire.device_file);
                    s.name.clone()
                }),
            SensorSource::Simulated { .. } => s.name.clone(),
        },
    };
    Ok(Some(SensorCalibration {
        settings,
        device,
        device_file,
    }))
}

fn check_rate(i: usize, r: Option<f64>) -> Result<Option<f64>> {
    match r {
        Some(r) if r.is_finite() && r > 0.0 => Ok(Some(r)),
        Some(r) => bail!("`sensor[{i}].rate_hz` = {r}: must be > 0"),
        None => Ok(None),
    }
}

/// Keys that belong to one kind only.
fn refuse_keys(i: usize, kind: &str, keys: &[(&str, bool)]) -> Result<()> {
    for (k, present) in keys {
        if *present {
            bail!("`sensor[{i}].{k}`: not a setting of kind = {kind:?}");
        }
    }
    Ok(())
}

/// `sensor[i].speed` of a replayed or simulated sensor (default "1").
fn replay_speed(i: usize, s: &SensorSection) -> Result<incline_acquire::Speed> {
    let speed = s.speed.as_deref().unwrap_or("1");
    let bad =
        || anyhow!("`sensor[{i}].speed` = {speed:?}: use \"max\" or a factor > 0, e.g. \"1\"");
    // Exactly "max" here (the acquisition's own parser takes any case).
    if speed.eq_ignore_ascii_case("max") && speed != "max" {
        return Err(bad());
    }
    speed.parse().map_err(|_: String| bad())
}

fn resolve_simulated(i: usize, s: &SensorSection) -> Result<(SensorSource, f64)> {
    refuse_keys(
        i,
        "simulate",
        &[
            ("path", s.path.is_some()),
            ("protocol", s.protocol.is_some()),
            ("settings", s.settings.is_some()),
            ("port", s.port.is_some()),
            ("baud", s.baud.is_some()),
            ("hid", s.hid.is_some()),
            ("record_raw", s.record_raw.is_some()),
            ("rate_hz", s.rate_hz.is_some()),
        ],
    )?;
    let args = s
        .simulate
        .clone()
        .ok_or_else(|| anyhow!("`sensor[{i}].simulate`: required for kind = \"simulate\" (the arguments of `incline simulate`)"))?;
    let config = incline_acquire::simulate_args::config_from_args(&args)
        .map_err(|e| anyhow!("`sensor[{i}].simulate` = {args:?}: {e:#}"))?;
    let speed = replay_speed(i, s)?;
    // As `incline estimate` finds it in the simulated file's head.
    let rate = incline_acquire::simulated::nominal_rate_hz(&config)
        .map_err(|e| anyhow!("`sensor[{i}].simulate`: {e:#}"))?;
    Ok((
        SensorSource::Simulated {
            config: Box::new(config),
            speed,
        },
        rate,
    ))
}

fn resolve_file(
    i: usize,
    s: &SensorSection,
    abs: &dyn Fn(&Path) -> PathBuf,
) -> Result<(SensorSource, f64)> {
    refuse_keys(
        i,
        "file",
        &[
            ("simulate", s.simulate.is_some()),
            ("protocol", s.protocol.is_some()),
            ("settings", s.settings.is_some()),
            ("port", s.port.is_some()),
            ("baud", s.baud.is_some()),
            ("hid", s.hid.is_some()),
            ("record_raw", s.record_raw.is_some()),
        ],
    )?;
    let path = s
        .path
        .as_deref()
        .map(abs)
        .ok_or_else(|| anyhow!("`sensor[{i}].path`: required for kind = \"file\""))?;
    // Opened (its head read) now: a directory, a missing file or one that
    // is no recording is refused before anything starts, naming the cause.
    let mut source = incline_devices::source::Source::open(&path)
        .map_err(|e| anyhow!("`sensor[{i}].path`: {e:#}"))?;
    let speed = replay_speed(i, s)?;
    let rate_hz = match check_rate(i, s.rate_hz)? {
        Some(r) => r,
        None => {
            // From the head of the file: the supervisor never reads a
            // recording whole.
            rate_of(&mut source, &path)
                .map_err(|e| anyhow!("`sensor[{i}].rate_hz`: not given and {e:#}"))?
        }
    };
    Ok((SensorSource::File { path, speed }, rate_hz))
}

fn resolve_live(
    i: usize,
    s: &SensorSection,
    abs: &dyn Fn(&Path) -> PathBuf,
    state_dir: &Path,
) -> Result<(SensorSource, f64)> {
    use incline_devices::protocols::{ProtocolKind, ProtocolSettings};
    refuse_keys(
        i,
        &s.kind,
        &[
            ("path", s.path.is_some()),
            ("speed", s.speed.is_some()),
            ("simulate", s.simulate.is_some()),
        ],
    )?;
    let serial = s.kind == "serial";
    let kind: ProtocolKind = match (&s.protocol, serial) {
        (Some(p), _) => p
            .parse()
            .map_err(|e: String| anyhow!("`sensor[{i}].protocol`: {e}"))?,
        (None, false) => ProtocolKind::HidSensor,
        (None, true) => {
            bail!("`sensor[{i}].protocol`: required for kind = \"serial\" (xbus, shimmer or line)")
        }
    };
    if kind.is_serial() != serial {
        bail!(
            "`sensor[{i}].protocol` = {:?}: {} runs over {}, not kind = {:?}",
            kind.name(),
            kind.name(),
            if kind.is_serial() {
                "a serial port"
            } else {
                "USB-HID"
            },
            s.kind
        );
    }
    let table = s
        .settings
        .clone()
        .unwrap_or_else(|| toml::Value::Table(Default::default()));
    let settings_text = match &table {
        toml::Value::Table(t) => toml::to_string(t)?,
        _ => bail!(
            "`sensor[{i}].settings`: a table of {} settings",
            kind.name()
        ),
    };
    let settings = ProtocolSettings::deserialize(kind, table)
        .map_err(|e| anyhow!("`sensor[{i}].settings`: {e}"))?;
    settings
        .validate()
        .map_err(|e| anyhow!("`sensor[{i}].settings`: {e}"))?;
    let protocol_rate = match &settings {
        ProtocolSettings::Xbus(x) => Some(f64::from(x.rate_hz)),
        ProtocolSettings::Line(l) => l.rate_hz,
        ProtocolSettings::Shimmer(sh) => sh.rate_hz.or(Some(51.2)),
        ProtocolSettings::HidSensor(h) => {
            h.report_interval_ms.map(|ms| 1000.0 / f64::from(ms.max(1)))
        }
    };
    let rate_hz = check_rate(i, s.rate_hz)?.or(protocol_rate).ok_or_else(|| {
        anyhow!(
            "`sensor[{i}].rate_hz`: required (the {} settings give no rate)",
            kind.name()
        )
    })?;
    let mut args = incline_acquire::AcquireArgs::new(&s.name, i as u32);
    if serial {
        refuse_keys(i, "serial", &[("hid", s.hid.is_some())])?;
        let port = s.port.as_deref().map(abs).ok_or_else(|| {
            anyhow!(
                "`sensor[{i}].port`: required for kind = \"serial\" (e.g. /dev/serial/by-id/...)"
            )
        })?;
        let ss = incline_acquire::serial::SerialSettings {
            port: port.clone(),
            baud: s.baud.unwrap_or(115_200),
            data_bits: s.data_bits.unwrap_or(8),
            parity: s.parity.clone().unwrap_or_else(|| "none".into()),
            stop_bits: s.stop_bits.unwrap_or(1),
            flow_control: s.flow_control.clone().unwrap_or_else(|| "none".into()),
        };
        ss.framing()
            .map_err(|e| anyhow!("`sensor[{i}].{}`: {e}", e.key()))?;
        args.serial = Some(port);
        args.baud = ss.baud;
        args.data_bits = ss.data_bits;
        args.parity = ss.parity;
        args.stop_bits = ss.stop_bits;
        args.flow_control = ss.flow_control;
    } else {
        refuse_keys(
            i,
            "hid",
            &[
                ("port", s.port.is_some()),
                ("baud", s.baud.is_some()),
                ("data_bits", s.data_bits.is_some()),
                ("parity", s.parity.is_some()),
                ("stop_bits", s.stop_bits.is_some()),
                ("flow_control", s.flow_control.is_some()),
            ],
        )?;
        let hid = s.hid.clone().ok_or_else(|| {
            anyhow!("`sensor[{i}].hid`: required for kind = \"hid\" (VID:PID[:SERIAL] in hex)")
        })?;
        if hid != "fake" {
            hid.parse::<incline_acquire::hid::HidSelector>()
                .map_err(|e| anyhow!("`sensor[{i}].hid`: {e}"))?;
        }
        args.hid = Some(hid);
        args.fake_rate = rate_hz;
    }
    args.protocol = Some(kind);
    args.settings = settings_text;
    if s.record_raw.unwrap_or(true) {
        args.record_raw = Some(state_dir.join("raw").join(format!("{}.raw", s.name)));
    }
    // Beside the file sources' positions: `incline run --fresh` starts it
    // over with them.
    args.timeline_state = Some(
        state_dir
            .join("sources")
            .join(format!("{}.timeline", s.name)),
    );
    // Which device is on the port (an Xsens unit says its DeviceID).
    args.device_file = Some(incline_process::device_file::path_in(state_dir, &s.name));
    if let Some(r) = s.reconnect_max_s {
        if !(r.is_finite() && r > 0.0) {
            bail!("`sensor[{i}].reconnect_max_s` = {r}: must be > 0");
        }
        args.reconnect_max_s = r;
    }
    Ok((
        SensorSource::Live {
            acquire: Box::new(args),
        },
        rate_hz,
    ))
}

/// Read, parse and resolve a station file.
pub fn load(path: &Path) -> Result<StationConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading {}", path.display()))
        .map_err(incline_process::config_err)?;
    let base = path.parent().unwrap_or(Path::new("."));
    StationFile::parse(&text)
        .and_then(|f| f.resolve(base))
        .with_context(|| format!("in {}", path.display()))
        .map_err(incline_process::config_err)
}

/// The policy of a station made on the command line (`incline replay`,
/// `incline demo`, `incline bench pipeline`): restarted on failure, at
/// most 5 times a minute, hung after 5 s of silence.
pub fn command_line_restart() -> Restart {
    Restart {
        policy: Policy::OnFailure,
        max_restarts: 5,
        window: Duration::from_secs(60),
        backoff_initial: Duration::from_millis(200),
        backoff_max: Duration::from_secs(5),
        stop_timeout: Duration::from_secs(5),
        hang_timeout: Some(Duration::from_secs(5)),
        rewind_samples: incline_acquire::REWIND_DEPTH as u64,
    }
}

/// A station of recording files, one sensor and one segment per
/// `(segment, file)` (`incline replay`, the demo, the benchmarks): each
/// file's rate from its head, the recordings plain (`record_dir/<segment>.csv`),
/// the [`command_line_restart`] policy.
pub fn file_station(
    name: String,
    files: &[(String, PathBuf)],
    speed: incline_acquire::Speed,
    state_dir: PathBuf,
    record_dir: PathBuf,
    metrics: Option<std::net::SocketAddr>,
) -> Result<StationConfig> {
    let mut sensors = Vec::new();
    let mut segments = Vec::new();
    for (i, (seg, path)) in files.iter().enumerate() {
        // From the head of the file (never reading it all); a file that is
        // no recording is bad input (exit 1).
        let rate_hz = file_rate_hz(path).map_err(incline_process::config_err)?;
        sensors.push(Sensor {
            name: format!("{seg}-src"),
            id: i as u32,
            source: SensorSource::File {
                path: path.clone(),
                speed,
            },
            rate_hz,
            calibration: None,
        });
        segments.push(Segment {
            name: seg.clone(),
            id: i as u32,
            sensor: i,
            params: None,
        });
    }
    Ok(StationConfig {
        name,
        state_dir,
        record_dir,
        metrics,
        restart: command_line_restart(),
        sensors,
        segments,
        // `incline replay --out DIR` writes DIR/<segment>.csv, plain.
        recording: incline_publisher::recording::RecordingOptions::default(),
    })
}

/// The nominal sample rate of a recording from the head of the file
/// (never reading it all).
pub fn file_rate_hz(path: &Path) -> Result<f64> {
    rate_of(&mut incline_devices::source::Source::open(path)?, path)
}

/// The nominal sample rate of the recording `src` opened at `path`.
fn rate_of(src: &mut incline_devices::source::Source, path: &Path) -> Result<f64> {
    src.nominal_rate_hz()?.with_context(|| {
        format!(
            "{}: cannot find the sample rate: fewer than two samples with increasing, finite time at its start",
            path.display()
        )
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// The live-device examples commented out in the repository's
    /// station.toml, uncommented, with a station around them.
    fn example_live_sensors() -> String {
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../station.toml"))
                .unwrap();
        let start = text.find("# [[sensor]]").unwrap();
        let end = text.find("# One [[segment]]").unwrap();
        text[start..end]
            .lines()
            .map(|l| {
                if l == "#" {
                    ""
                } else {
                    l.strip_prefix("# ").unwrap_or(l)
                }
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn the_documented_live_sensors_resolve() {
        let dir = std::env::temp_dir().join(format!("incline-cfg-{}", std::process::id()));
        let toml = format!(
            "[station]\nname = \"doc\"\nstate_dir = \"{}\"\nmetrics = \"off\"\n\n{}\n\n\
             [[segment]]\nname = \"trunk\"\nsensor = \"trunk-mti\"\n\
             [[segment]]\nname = \"pelvis\"\nsensor = \"pelvis-shimmer\"\n\
             [[segment]]\nname = \"thigh\"\nsensor = \"thigh-diy\"\n\
             [[segment]]\nname = \"wrist\"\nsensor = \"wrist-hid\"\n",
            dir.display(),
            example_live_sensors()
        );
        let cfg = StationFile::parse(&toml)
            .and_then(|f| f.resolve(Path::new("/")))
            .unwrap();
        assert_eq!(cfg.sensors.len(), 4);
        let rates: Vec<f64> = cfg.sensors.iter().map(|s| s.rate_hz).collect();
        assert_eq!(rates, [100.0, 51.2, 100.0, 100.0]);
        let SensorSource::Live { acquire } = &cfg.sensors[0].source else {
            panic!("a serial sensor is live");
        };
        assert!(acquire.serial.is_some(), "{acquire:?}");
        assert_eq!(
            acquire.protocol,
            Some(incline_devices::protocols::ProtocolKind::Xbus)
        );
        assert!(acquire.record_raw.is_some(), "{acquire:?}");
    }

    #[test]
    fn live_sensor_errors_name_the_key() {
        let base = "[station]\nname = \"e\"\nstate_dir = \"/tmp/x\"\nmetrics = \"off\"\n\
                    [[segment]]\nname = \"s\"\nsensor = \"d\"\n[[sensor]]\nname = \"d\"\n";
        let cases = [
            ("kind = \"serial\"\nprotocol = \"xbus\"\n", "sensor[0].port"),
            ("kind = \"serial\"\nport = \"/dev/x\"\n", "sensor[0].protocol"),
            (
                "kind = \"serial\"\nport = \"/dev/x\"\nprotocol = \"hid-sensor\"\n",
                "sensor[0].protocol",
            ),
            (
                "kind = \"serial\"\nport = \"/dev/x\"\nprotocol = \"xbus\"\nparity = \"mark\"\n",
                "sensor[0].parity",
            ),
            (
                "kind = \"serial\"\nport = \"/dev/x\"\nprotocol = \"xbus\"\n[sensor.settings]\nrate = 5\n",
                "sensor[0].settings",
            ),
            (
                "kind = \"serial\"\nport = \"/dev/x\"\nprotocol = \"line\"\n",
                "sensor[0].rate_hz",
            ),
            ("kind = \"hid\"\nhid = \"zz:01\"\nrate_hz = 100.0\n", "sensor[0].hid"),
            ("kind = \"hid\"\nhid = \"fake\"\nbaud = 9600\nrate_hz = 100.0\n", "sensor[0].baud"),
            ("kind = \"usb\"\n", "sensor[0].kind"),
        ];
        for (sensor, key) in cases {
            let err = StationFile::parse(&format!("{base}{sensor}"))
                .and_then(|f| f.resolve(Path::new("/")))
                .err()
                .unwrap_or_else(|| panic!("{sensor:?} should be refused"));
            let msg = format!("{err:#}");
            assert!(msg.contains(key), "{sensor:?}: {msg} (should name {key})");
        }
    }

    #[test]
    fn two_sensors_sharing_a_calibration_file_are_refused() {
        let station = |a: &str, b: &str| {
            format!(
                "[station]\nname = \"e\"\nstate_dir = \"/tmp/x\"\nmetrics = \"off\"\n\
                 [[segment]]\nname = \"s\"\nsensor = \"d\"\n\
                 [[segment]]\nname = \"t\"\nsensor = \"e\"\n\
                 [[sensor]]\nname = \"d\"\nkind = \"hid\"\nhid = \"fake\"\nrate_hz = 100.0\ncalibrate = true\ndevice_id = {a:?}\n\
                 [[sensor]]\nname = \"e\"\nkind = \"hid\"\nhid = \"fake\"\nrate_hz = 100.0\ncalibrate = true\ndevice_id = {b:?}\n"
            )
        };
        let resolve =
            |text: String| StationFile::parse(&text).and_then(|f| f.resolve(Path::new("/")));
        // The same device twice, and two ids that make one file name.
        for (a, b) in [("AX3-1", "AX3-1"), ("AX3 #42", "AX3__42")] {
            let msg = format!(
                "{:#}",
                resolve(station(a, b))
                    .err()
                    .unwrap_or_else(|| panic!("{a} / {b} accepted"))
            );
            assert!(
                msg.contains("sensor[1]") && msg.contains("sensor[0]") && msg.contains("device_id"),
                "{msg}"
            );
        }
        assert!(resolve(station("AX3-1", "AX3-2")).is_ok());
    }

    /// A station file with one segment `s` on one sensor `d`, whose
    /// settings after its name are `sensor`.
    fn one_sensor_station(sensor: &str) -> String {
        format!(
            "[station]\nname = \"e\"\nstate_dir = \"/tmp/x\"\nmetrics = \"off\"\n\
             [[segment]]\nname = \"s\"\nsensor = \"d\"\n\
             [[sensor]]\nname = \"d\"\n{sensor}"
        )
    }

    #[test]
    fn a_hid_sensor_chosen_by_serial_calibrates_as_that_device() {
        let text = |hid: &str| {
            one_sensor_station(&format!(
                "kind = \"hid\"\nhid = {hid:?}\nrate_hz = 100.0\ncalibrate = true\n"
            ))
        };
        let device = |hid: &str| -> String {
            let cfg = StationFile::parse(&text(hid))
                .and_then(|f| f.resolve(Path::new("/")))
                .unwrap_or_else(|e| panic!("{hid}: {e:#}"));
            cfg.sensors[0]
                .calibration
                .as_ref()
                .map(|c| c.device.clone())
                .unwrap_or_default()
        };
        assert_eq!(device("0483:5740:ABC123"), "hid-0483-5740-ABC123");
        // No serial: the sensor's name (another device may take the port).
        assert_eq!(device("0483:5740"), "d");
        assert_eq!(device("fake"), "d");
    }

    #[test]
    fn a_serial_sensor_without_device_id_learns_its_device_from_the_device() {
        let text = |extra: &str| {
            one_sensor_station(&format!(
                "kind = \"serial\"\nport = \"/dev/ttyUSB0\"\nprotocol = \"xbus\"\ncalibrate = true\n{extra}"
            ))
        };
        let resolve = |extra: &str| {
            StationFile::parse(&text(extra))
                .and_then(|f| f.resolve(Path::new("/")))
                .unwrap_or_else(|e| panic!("{extra}: {e:#}"))
        };
        let cfg = resolve("");
        let c = cfg.sensors[0].calibration.as_ref().unwrap();
        assert_eq!(c.device, "d", "the name stands for a device that says none");
        let devices = Path::new("/tmp/x/devices/d.json");
        assert_eq!(c.device_file.as_deref(), Some(devices));
        // The acquisition writes that file.
        let SensorSource::Live { acquire } = &cfg.sensors[0].source else {
            panic!("a live source");
        };
        assert_eq!(acquire.device_file.as_deref(), Some(devices));
        // A configured id is the device, whatever the device says.
        let cfg = resolve("device_id = \"MT-7\"\n");
        let c = cfg.sensors[0].calibration.as_ref().unwrap();
        assert_eq!(
            (c.device.as_str(), c.device_file.as_deref()),
            ("MT-7", None)
        );
    }
}
