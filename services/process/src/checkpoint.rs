//! The worker's calibration checkpoint: the filter state (offset estimate,
//! covariance, gravity) as serde_json, written atomically.
//!
//! Why: calibration outlives a process (DESIGN.md). A worker writes the
//! checkpoint every 60 s of data and when it stops, and resumes from it on
//! start. Writing a temporary file beside the target, syncing it and renaming
//! it over the target means a crash leaves either the old or the new
//! checkpoint, never a torn one.
//!
//! A checkpoint is never ahead of the recording ([`Held`]): a worker that
//! saved the state after rows its publisher had not yet written would,
//! resumed after a crash that took the publisher too (a supervisor killed:
//! every child gets SIGTERM at once), ask for the samples after rows that
//! are not recorded, and those rows would be lost. So a checkpoint waits
//! in memory until the publisher's progress (`incline_layout::Recorded`)
//! has reached its last sample, and only then is it written.

use std::collections::VecDeque;
use std::fs;
use std::path::Path;

use anyhow::Context;
use incline_filter::calibration::HealthWindow;
use serde::{Deserialize, Serialize};

/// Version of the checkpoint file format.
pub const CHECKPOINT_VERSION: u32 = 1;

/// What a checkpoint file holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkpoint {
    /// [`CHECKPOINT_VERSION`].
    pub version: u32,
    /// The sensor (raw stream key) whose calibration this is.
    pub sensor: String,
    /// The filter's sample rate, Hz, when the checkpoint was written.
    pub rate_hz: f64,
    /// The filter state (`Kalman::state()`).
    pub state: incline_filter::State,
    /// `seq` of the last raw sample the state includes (a restarted worker
    /// drops a resent sample at or before it); absent in checkpoints of
    /// earlier workers.
    #[serde(default)]
    pub last_seq: Option<u64>,
    /// Device time of that sample, s.
    #[serde(default)]
    pub last_t: Option<f64>,
    /// The online calibration at the same sample (a worker with
    /// `--calibrate`): resumed with the filter state, so a restarted worker
    /// makes the estimates its predecessor would have. Absent in
    /// checkpoints of workers without calibration and of earlier versions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<SensorCalibration>,
}

/// The calibration of one physical sensor, as a worker keeps it: in its
/// checkpoint, and on its own in `state_dir/calibration/<device>.json`
/// (which a new day or another segment resumes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorCalibration {
    /// The physical sensor: its device id or serial where it has one, else
    /// the sensor's name in the station file.
    pub device: String,
    /// The calibrator's state.
    pub state: incline_filter::calibration::CalibrationState,
}

/// Version of the calibration file format.
pub const CALIBRATION_FILE_VERSION: u32 = 1;

/// `state_dir/calibration/<device>.json`: a physical sensor's calibration
/// and its health, written by the worker that filters it (every
/// `incline_worker::CALIBRATION_WRITE_EVERY` while windows close, and when it
/// stops), read by the publisher for `/metrics` and by a worker that starts
/// without a checkpoint of its own for this sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFile {
    /// [`CALIBRATION_FILE_VERSION`].
    pub version: u32,
    /// The physical sensor.
    pub device: String,
    /// The sensor's name in the station file.
    pub sensor: String,
    /// The segment it was on.
    pub segment: String,
    /// Wall-clock time of writing, Unix seconds.
    pub written_unix_s: f64,
    /// Device time of the last sample included, s.
    pub device_time_s: Option<f64>,
    /// The calibration in mg and g, with health (what `incline calibrate`
    /// prints).
    pub summary: incline_filter::calibration::CalibrationSummary,
    /// The calibrator's state (to resume).
    pub state: incline_filter::calibration::CalibrationState,
}

/// The file name of a physical sensor's calibration in `dir` (characters
/// outside `[A-Za-z0-9._-]` become `_`).
pub fn calibration_path(dir: &Path, device: &str) -> std::path::PathBuf {
    let name: String = device
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '_'
            }
        })
        .collect();
    let name = name.trim_start_matches('.');
    dir.join(format!("{}.json", if name.is_empty() { "_" } else { name }))
}

/// Writes a calibration file atomically (its folder made if needed).
pub fn save_calibration(path: &Path, f: &CalibrationFile) -> anyhow::Result<()> {
    if let Some(dir) = path.parent() {
        fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    save_json(path, f, "the calibration")
}

/// Reads a calibration file; `Ok(None)` when there is none.
pub fn load_calibration(path: &Path) -> anyhow::Result<Option<CalibrationFile>> {
    load_json(
        path,
        |f: &CalibrationFile| f.version,
        CALIBRATION_FILE_VERSION,
        "calibration file",
    )
}

/// The health-window log beside a sensor's calibration file
/// (`<device>.health`): every health window of the "after" figure, so the
/// figure continues across a worker's restart.
pub fn health_log_path(calibration: &Path) -> std::path::PathBuf {
    calibration.with_extension("health")
}

/// One record of the health-window log: the ordinal (u64), the mean per
/// axis (3 x f32, m/s^2) and the temperature (f32, degC, NaN for none),
/// little-endian.
const HEALTH_RECORD: usize = 24;

/// Appends health windows to the log at `path` (made if missing; `sync`:
/// and syncs it). A crash mid-write leaves at most a torn last record,
/// which [`load_health_log`] drops.
pub fn append_health_log(path: &Path, windows: &[HealthWindow], sync: bool) -> anyhow::Result<()> {
    use std::io::Write;
    if windows.is_empty() {
        if sync {
            // What earlier unsynced appends left in the page cache.
            if let Ok(f) = fs::OpenOptions::new().append(true).open(path) {
                f.sync_data()
                    .with_context(|| format!("syncing {}", path.display()))?;
            }
        }
        return Ok(());
    }
    let mut bytes = Vec::with_capacity(windows.len() * HEALTH_RECORD);
    for w in windows {
        bytes.extend_from_slice(&w.ordinal.to_le_bytes());
        for v in w.mean_mps2 {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&w.temp_c.to_le_bytes());
    }
    let mut f = fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    f.write_all(&bytes)
        .and_then(|()| if sync { f.sync_data() } else { Ok(()) })
        .with_context(|| format!("appending to {}", path.display()))
}

/// Reads the health-window log at `path` up to ordinal `upto` (the
/// calibration state's `health_windows`: the windows after it were logged
/// after the checkpoint resumed from, and will be seen again), handing each
/// to `take` in order, and cuts the file after the last one taken, so that
/// appends continue from there. Streamed: the log grows with the
/// recording (about 200 KB a day), the memory does not. A torn last record
/// and records out of order (a damaged file) end the log. No file: none.
/// Returns how many were read.
pub fn load_health_log(
    path: &Path,
    upto: u64,
    mut take: impl FnMut(HealthWindow),
) -> anyhow::Result<u64> {
    use std::io::Read;
    let file = match fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(e).with_context(|| format!("opening {}", path.display())),
    };
    let len = file
        .metadata()
        .with_context(|| format!("reading {}", path.display()))?
        .len();
    let mut reader = std::io::BufReader::new(file);
    let mut r = [0u8; HEALTH_RECORD];
    let mut n = 0u64;
    let mut last = 0u64;
    loop {
        match reader.read_exact(&mut r) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        }
        let f32_at = |i: usize| f32::from_le_bytes([r[i], r[i + 1], r[i + 2], r[i + 3]]);
        let mut ord = [0u8; 8];
        ord.copy_from_slice(&r[..8]);
        let w = HealthWindow {
            ordinal: u64::from_le_bytes(ord),
            mean_mps2: [f32_at(8), f32_at(12), f32_at(16)],
            temp_c: f32_at(20),
        };
        if w.ordinal > upto || (n > 0 && w.ordinal <= last) {
            break;
        }
        last = w.ordinal;
        n += 1;
        take(w);
    }
    let keep = n * HEALTH_RECORD as u64;
    if keep < len {
        let f = fs::OpenOptions::new()
            .write(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        f.set_len(keep)
            .and_then(|()| f.sync_data())
            .with_context(|| {
                format!("cutting {} after the checkpoint's windows", path.display())
            })?;
    }
    Ok(n)
}

/// Writes `cp` to `path` atomically (the spare file written and synced,
/// then swapped in: [`crate::replace_state_file`]).
pub fn save(path: &Path, cp: &Checkpoint) -> anyhow::Result<()> {
    save_json(path, cp, "the checkpoint")
}

/// Reads the checkpoint at `path`; `Ok(None)` when there is none.
pub fn load(path: &Path) -> anyhow::Result<Option<Checkpoint>> {
    load_json(
        path,
        |cp: &Checkpoint| cp.version,
        CHECKPOINT_VERSION,
        "checkpoint",
    )
}

/// `value` as JSON at `path`, atomically and synced.
pub(crate) fn save_json<T: Serialize>(path: &Path, value: &T, what: &str) -> anyhow::Result<()> {
    let json = serde_json::to_vec(value).with_context(|| format!("serialising {what}"))?;
    crate::replace_state_file(path, &json)
}

/// The JSON file at `path` (`None`: there is none), refused unless its
/// version (`version_of`) is `version`.
pub(crate) fn load_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    version_of: impl Fn(&T) -> u32,
    version: u32,
    what: &str,
) -> anyhow::Result<Option<T>> {
    let read = || match fs::read(path) {
        Ok(b) => Ok(Some(b)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let Some(bytes) = read()? else {
        return Ok(None);
    };
    let v: T = match serde_json::from_slice(&bytes) {
        Ok(v) => v,
        // A running writer swaps a new file in and later overwrites the
        // old one in place (`replace_state_file`): a reader that opened
        // the old one just before a swap and read it slowly can see that
        // overwrite. The name always holds a whole file: read it again,
        // once.
        Err(_) => {
            let Some(bytes) = read()? else {
                return Ok(None);
            };
            serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))?
        }
    };
    if version_of(&v) != version {
        anyhow::bail!(
            "{}: {what} version {} (this version reads {version})",
            path.display(),
            version_of(&v)
        );
    }
    Ok(Some(v))
}

/// Checkpoints made but held until the recording has every row they cover.
#[derive(Debug, Default)]
pub struct Held {
    /// Oldest first.
    pending: VecDeque<Checkpoint>,
    /// The newest recorded `seq` reported.
    recorded: Option<u64>,
}

impl Held {
    /// Checkpoints held at most: at one per minute of data, an hour of a
    /// recording that does not acknowledge (no publisher). Beyond that the
    /// newest is written ahead of the recording: a checkpoint further back
    /// than that could not be rewound to anyway (acquisition keeps
    /// `restart.rewind_samples`), and the calibration would grow stale.
    pub const MAX: usize = 64;

    /// Holds `cp`; returns what to write now (`cp` itself when it is
    /// already recorded, or the newest when too many are held).
    pub fn push(&mut self, cp: Checkpoint) -> Option<Checkpoint> {
        let Some(seq) = cp.last_seq else {
            // No sample in it yet: nothing to wait for.
            self.pending.clear();
            return Some(cp);
        };
        if self.recorded.is_some_and(|r| r >= seq) {
            self.pending.clear();
            return Some(cp);
        }
        self.pending.push_back(cp);
        if self.pending.len() > Self::MAX {
            tracing::warn!(
                held = self.pending.len(),
                recorded_seq = self.recorded,
                "the recording has not caught up with the last checkpoints: writing the newest ahead of it"
            );
            return self.pending.drain(..).next_back();
        }
        None
    }

    /// The recording has everything up to `seq`: returns the newest held
    /// checkpoint that covers no more than that (and forgets the older).
    pub fn recorded(&mut self, seq: u64) -> Option<Checkpoint> {
        self.recorded = Some(seq);
        let i = self
            .pending
            .iter()
            .rposition(|c| c.last_seq.is_some_and(|l| l <= seq))?;
        self.pending.drain(..=i).next_back()
    }

    /// The newest recorded `seq` reported.
    pub fn recorded_seq(&self) -> Option<u64> {
        self.recorded
    }

    /// Checkpoints waiting.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// Whether none is waiting.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
}

/// The first raw `seq` a worker resuming from the checkpoint at `path`
/// (of `sensor`) needs: a resumed source starts no later than this. None
/// without a usable checkpoint of that sensor (then the source's own
/// position stands).
pub fn resume_cap(path: &Path, sensor: &str) -> Option<u64> {
    match load(path) {
        Ok(Some(cp)) if cp.sensor == sensor => cp.last_seq.map(|s| s + 1),
        Ok(_) => None,
        Err(e) => {
            tracing::warn!(checkpoint = %path.display(), error = format!("{e:#}"), "checkpoint unreadable: resuming at the source's own position");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use incline_filter::{Kalman, Params, Sample};

    fn cp(seq: Option<u64>) -> Checkpoint {
        Checkpoint {
            version: CHECKPOINT_VERSION,
            sensor: "s1".into(),
            rate_hz: 100.0,
            state: incline_filter::Kalman::new(&incline_filter::Params::default(), 100.0)
                .expect("filter")
                .state()
                .clone(),
            last_seq: seq,
            last_t: seq.map(|s| s as f64 * 0.01),
            calibration: None,
        }
    }

    #[test]
    fn a_checkpoint_is_written_only_once_the_recording_has_its_rows() {
        let mut h = Held::default();
        assert_eq!(h.push(cp(Some(6000))), None, "nothing recorded yet");
        assert_eq!(h.push(cp(Some(12000))), None);
        assert_eq!(h.recorded(5999), None, "one row short of the first");
        let w = h.recorded(6000).expect("the first is recorded");
        assert_eq!(w.last_seq, Some(6000));
        assert_eq!(h.len(), 1);
        // Far past both: the newest, and the older forgotten.
        assert_eq!(h.push(cp(Some(18000))), None);
        let w = h.recorded(20000).expect("recorded");
        assert_eq!(w.last_seq, Some(18000));
        assert!(h.is_empty());
        // Already recorded when made: written at once.
        assert_eq!(
            h.push(cp(Some(19000))).and_then(|c| c.last_seq),
            Some(19000)
        );
        // Without a sample: nothing to wait for.
        assert_eq!(h.push(cp(None)).map(|c| c.last_seq), Some(None));
    }

    #[test]
    fn a_recording_that_never_acknowledges_holds_back_at_most_max_checkpoints() {
        let mut h = Held::default();
        for k in 0..Held::MAX as u64 {
            assert_eq!(h.push(cp(Some(k * 6000 + 1))), None);
        }
        let w = h.push(cp(Some(1_000_000))).expect("written ahead");
        assert_eq!(w.last_seq, Some(1_000_000));
        assert!(h.is_empty());
    }

    #[test]
    fn a_sequence_that_starts_again_does_not_keep_the_old_ones_waiting() {
        // A live acquisition restarted: seq from 0 again. The old
        // sequence's checkpoints go once a new one is recorded.
        let mut h = Held::default();
        assert_eq!(h.push(cp(Some(500_000))), None);
        assert_eq!(h.push(cp(Some(3000))), None);
        assert_eq!(h.recorded(3500).and_then(|c| c.last_seq), Some(3000));
        assert!(h.is_empty());
    }

    #[test]
    fn save_then_load_gives_the_same_state_and_resumes_identically() {
        let dir = std::env::temp_dir().join(format!("incline-cp-{}", std::process::id()));
        fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("s1.json");
        assert_eq!(load(&path).expect("none"), None);

        let p = Params::default();
        let mut k = Kalman::new(&p, 100.0).expect("filter");
        let sample = |i: u32| Sample {
            t: f64::from(i) * 0.01,
            acc: [9.81, 0.1 * (f64::from(i) * 0.1).sin(), 0.2],
            gyr: None,
        };
        for i in 0..500 {
            k.step(&sample(i));
        }
        let cp = Checkpoint {
            version: CHECKPOINT_VERSION,
            sensor: "s1".into(),
            rate_hz: 100.0,
            state: k.state().clone(),
            last_seq: Some(499),
            last_t: Some(4.99),
            calibration: None,
        };
        save(&path, &cp).expect("save");
        // Without calibration the file is what earlier workers wrote (no
        // `calibration` key), and theirs load.
        let text = std::fs::read_to_string(&path).expect("read");
        assert!(!text.contains("calibration"), "{text}");
        // The spare beside it: none after the first write (renamed in).
        assert!(!crate::tmp_path(&path).exists());
        let back = load(&path).expect("load").expect("some");
        assert_eq!(back.sensor, "s1");
        assert_eq!((back.last_seq, back.last_t), (Some(499), Some(4.99)));
        let mut k2 = Kalman::new(&p, 100.0).expect("filter");
        k2.set_state(back.state);
        for i in 500..700 {
            assert_eq!(k.step(&sample(i)), k2.step(&sample(i)));
        }
        fs::remove_dir_all(&dir).expect("clean");
    }

    #[test]
    fn a_checkpoint_without_the_last_seq_still_loads() {
        let dir = std::env::temp_dir().join(format!("incline-cp-old-{}", std::process::id()));
        fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("old.json");
        let k = Kalman::new(&Params::default(), 100.0).expect("filter");
        let mut v = serde_json::json!({
            "version": 1,
            "sensor": "s1",
            "rate_hz": 100.0,
            "state": k.state(),
        });
        fs::write(&path, v.to_string()).expect("write");
        let cp = load(&path).expect("load").expect("some");
        assert_eq!((cp.last_seq, cp.last_t), (None, None));
        v["surprise"] = serde_json::json!(1);
        fs::write(&path, v.to_string()).expect("write");
        assert!(load(&path).is_err(), "unknown keys are still refused");
        fs::remove_dir_all(&dir).expect("clean");
    }

    #[test]
    fn a_damaged_checkpoint_is_an_error_not_a_panic() {
        let dir = std::env::temp_dir().join(format!("incline-cp-bad-{}", std::process::id()));
        fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("bad.json");
        fs::write(&path, b"{\"version\":1,\"sens").expect("write");
        assert!(load(&path).is_err());
        fs::remove_dir_all(&dir).expect("clean");
    }

    #[test]
    fn the_health_log_appends_and_resumes_at_the_checkpoints_windows() {
        let dir = std::env::temp_dir().join(format!("incline-health-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let cal = calibration_path(&dir, "AX3 #7");
        let log = health_log_path(&cal);
        assert_eq!(log, dir.join("AX3__7.health"));
        let load = |upto: u64| {
            let mut v = Vec::new();
            let n = load_health_log(&log, upto, |w| v.push(w)).unwrap();
            assert_eq!(n, v.len() as u64);
            v
        };
        // No file: no windows.
        assert!(load(10).is_empty());
        let w = |i: u64| HealthWindow {
            ordinal: i,
            mean_mps2: [i as f32, -0.5, 9.75],
            temp_c: if i.is_multiple_of(2) { 21.5 } else { f32::NAN },
        };
        append_health_log(&log, &(1..=3).map(w).collect::<Vec<_>>(), true).unwrap();
        append_health_log(&log, &[], true).unwrap();
        append_health_log(&log, &(4..=6).map(w).collect::<Vec<_>>(), false).unwrap();
        let all = load(6);
        assert_eq!(all.len(), 6);
        assert_eq!(all[3].ordinal, 4);
        assert_eq!(all[3].mean_mps2, [4.0, -0.5, 9.75]);
        assert_eq!(all[3].temp_c, 21.5);
        assert!(all[2].temp_c.is_nan());
        // A checkpoint at window 4: 5 and 6 are cut from the file, the
        // resumed worker logs them again after 4.
        assert_eq!(load(4).len(), 4);
        assert_eq!(std::fs::metadata(&log).unwrap().len(), 4 * 24);
        append_health_log(&log, &[w(5)], true).unwrap();
        assert_eq!(load(9).len(), 5);
        // A torn last record (a crash mid-write) is dropped and cut.
        let mut bytes = std::fs::read(&log).unwrap();
        bytes.extend_from_slice(&[1, 2, 3]);
        std::fs::write(&log, &bytes).unwrap();
        assert_eq!(load(9).len(), 5);
        assert_eq!(std::fs::metadata(&log).unwrap().len(), 5 * 24);
        // Out of order (damage): the log ends before it.
        append_health_log(&log, &[w(2)], false).unwrap();
        assert_eq!(load(9).len(), 5);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_checkpoint_carries_the_calibration_and_device_files_round_trip() {
        use incline_filter::calibration::{CalibrationModel, Calibrator};
        let dir = std::env::temp_dir().join(format!("incline-cal-cp-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).expect("dir");
        let mut cal = Calibrator::new(&CalibrationModel::default(), 9.81).expect("calibrator");
        // No still window yet: coverage is NaN, written as null, read back.
        for i in 0..1000 {
            cal.observe(
                i as f64 * 0.01,
                [0.1, 0.2, 9.8 + (i as f64).sin() * 0.5],
                Some(25.0),
            );
        }
        let mut c = cp(Some(999));
        c.calibration = Some(SensorCalibration {
            device: "axivity-1234".into(),
            state: cal.state().clone(),
        });
        let path = dir.join("seg.json");
        save(&path, &c).expect("save");
        let back = load(&path).expect("load").expect("some");
        let sc = back.calibration.expect("calibration");
        assert_eq!(sc.device, "axivity-1234");
        assert_eq!(sc.state.windows, cal.state().windows);
        assert_eq!(sc.state.theta, cal.state().theta);
        assert!(sc.state.coverage_g[0][0].is_nan());

        let f = CalibrationFile {
            version: CALIBRATION_FILE_VERSION,
            device: "AX3 #42/../x".into(),
            sensor: "s1".into(),
            segment: "thigh".into(),
            written_unix_s: 1.0,
            device_time_s: Some(9.99),
            summary: cal.summary(),
            state: cal.state().clone(),
        };
        let p = calibration_path(&dir.join("calibration"), &f.device);
        assert_eq!(
            p.file_name().and_then(|n| n.to_str()),
            Some("AX3__42_.._x.json")
        );
        assert_eq!(p.parent(), Some(dir.join("calibration").as_path()));
        save_calibration(&p, &f).expect("save");
        // (NaN coverage: compared as JSON, NaN != NaN.)
        let back = load_calibration(&p).expect("load").expect("some");
        assert_eq!(
            serde_json::to_string(&back).expect("json"),
            serde_json::to_string(&f).expect("json")
        );
        assert_eq!(
            load_calibration(&dir.join("none.json")).expect("load"),
            None
        );
        fs::write(&p, b"{\"version\": 9}").expect("write");
        assert!(load_calibration(&p).is_err());
        fs::remove_dir_all(&dir).expect("clean");
    }
}
