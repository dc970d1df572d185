//! Where and how a segment's recording is kept for weeks: files per period
//! (UTC day, hour, or one file for ever), plain or zstd CSV journals, a
//! cursor that says exactly how far each file is durable, gap records, and
//! retention.
//!
//! Why this shape: a station runs for weeks and is killed at any moment.
//! Every write goes through [`writer`] on a thread of its own (a slow or
//! full disk never stalls the estimate stream or /metrics); before each
//! write it records in the segment's cursor both the state before the write
//! and the state after it (file length, last `seq`, last `t`, rows). A
//! restarted publisher reads the cursor and the file's length and knows,
//! without scanning, whether the last write landed: if it did, it continues
//! after it; if not, it cuts the file back to the state before. So the
//! recording never has a torn row, the publisher knows the `seq` of its
//! last row exactly, and the counters continue where they were.
//!
//! Layout, for segment `trunk` under the record dir `DIR`:
//! - rotation `never`: `DIR/trunk.csv` (or `.csv.zst`), gaps in
//!   `DIR/trunk.gaps.csv` (the interface of `incline replay --out DIR`);
//! - rotation `day`: `DIR/trunk/2026-12-16.csv[.zst]` (UTC date of the
//!   rows' time), gaps in `DIR/trunk/gaps.csv`; `hour`:
//!   `DIR/trunk/2026-12-16T13.csv[.zst]`; a closed period may become
//!   `DIR/trunk/2026-12-16.parquet`;
//! - the cursor: `DIR/.incline/trunk.cursor` (a small JSON document
//!   rewritten in place).

pub mod journal;
pub mod writer;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// How a segment's recording is split into files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Rotation {
    /// One file for ever: `DIR/<segment>.csv`.
    #[default]
    Never,
    /// A file per UTC day: `DIR/<segment>/<YYYY-MM-DD>.csv`.
    Day,
    /// A file per UTC hour: `DIR/<segment>/<YYYY-MM-DD>T<HH>.csv`.
    Hour,
}

impl Rotation {
    /// Length of a period, s (`None`: never rotated).
    pub fn period_s(self) -> Option<i64> {
        match self {
            Rotation::Never => None,
            Rotation::Day => Some(86_400),
            Rotation::Hour => Some(3_600),
        }
    }
}

impl std::str::FromStr for Rotation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "never" => Ok(Rotation::Never),
            "day" => Ok(Rotation::Day),
            "hour" => Ok(Rotation::Hour),
            _ => Err(format!("{s:?}: expected \"day\", \"hour\" or \"never\"")),
        }
    }
}

/// How the journal's rows are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// Plain CSV (`.csv`), the format of `incline estimate`.
    #[default]
    None,
    /// zstd-compressed CSV (`.csv.zst`): one independent frame per write,
    /// so a crash loses at most the rows since the last write.
    Zstd,
}

impl Compression {
    /// The journal files' extension (without the leading dot).
    pub fn extension(self) -> &'static str {
        match self {
            Compression::None => "csv",
            Compression::Zstd => "csv.zst",
        }
    }
}

impl std::str::FromStr for Compression {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" | "csv" => Ok(Compression::None),
            "zstd" => Ok(Compression::Zstd),
            _ => Err(format!("{s:?}: expected \"zstd\" or \"none\"")),
        }
    }
}

/// Which clock places a row in a period (for rotation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PeriodClock {
    /// The host's UTC clock: a stream is anchored to it when its first row
    /// is recorded (`utc = t + base`, base kept in the cursor, so a restart
    /// keeps the same periods). A replay at full speed thus rotates per
    /// recorded day, not per day of replaying.
    #[default]
    Host,
    /// The rows' own time is UTC (seconds since 1970, e.g. a device that
    /// stamps samples with real time).
    Device,
}

impl std::str::FromStr for PeriodClock {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "host" => Ok(PeriodClock::Host),
            "device" => Ok(PeriodClock::Device),
            _ => Err(format!("{s:?}: expected \"host\" or \"device\"")),
        }
    }
}

/// Everything about how recordings are kept, resolved.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordingOptions {
    /// Split into files per period.
    pub rotation: Rotation,
    /// Plain or zstd CSV.
    pub compression: Compression,
    /// zstd level (1..=19; 1 when unset).
    pub zstd_level: i32,
    /// Convert each closed period to Parquet (the journal is removed only
    /// after the Parquet file is written, synced and read back).
    pub parquet: bool,
    /// Remove periods older than this many days (`None`: keep everything).
    /// Only with rotation.
    pub keep_days: Option<u32>,
    /// The clock of the periods.
    pub clock: PeriodClock,
}

/// A period of a rotated recording: its number since 1970 (days or hours).
pub type PeriodKey = i64;

/// The period a UTC time falls in.
pub fn period_of(utc_s: f64, rotation: Rotation) -> Option<PeriodKey> {
    let p = rotation.period_s()?;
    Some((utc_s / p as f64).floor() as i64)
}

/// Days since 1970-01-01 -> (year, month, day) in the proleptic Gregorian
/// calendar (H. Hinnant's `civil_from_days`).
pub fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

/// The file stem of a period: `YYYY-MM-DD` (day) or `YYYY-MM-DDTHH` (hour).
pub fn period_stem(key: PeriodKey, rotation: Rotation) -> String {
    match rotation {
        Rotation::Never => String::new(),
        Rotation::Day => {
            let (y, m, d) = civil_from_days(key);
            format!("{y:04}-{m:02}-{d:02}")
        }
        Rotation::Hour => {
            let (y, m, d) = civil_from_days(key.div_euclid(24));
            format!("{y:04}-{m:02}-{d:02}T{:02}", key.rem_euclid(24))
        }
    }
}

/// The period a file stem names (the inverse of [`period_stem`]).
pub fn parse_period_stem(stem: &str, rotation: Rotation) -> Option<PeriodKey> {
    let days = |s: &str| -> Option<i64> {
        let b = s.as_bytes();
        if b.len() != 10 || b[4] != b'-' || b[7] != b'-' {
            return None;
        }
        let y: i64 = s[0..4].parse().ok()?;
        let m: i64 = s[5..7].parse().ok()?;
        let d: i64 = s[8..10].parse().ok()?;
        if !(1..=12).contains(&m) || !(1..=31).contains(&d) {
            return None;
        }
        // days_from_civil
        let y = if m <= 2 { y - 1 } else { y };
        let era = y.div_euclid(400);
        let yoe = y.rem_euclid(400);
        let mp = (m + 9) % 12;
        let doy = (153 * mp + 2) / 5 + d - 1;
        let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
        let z = era * 146_097 + doe - 719_468;
        (period_stem(z, Rotation::Day) == s).then_some(z)
    };
    match rotation {
        Rotation::Never => None,
        Rotation::Day => days(stem),
        Rotation::Hour => {
            let (d, h) = stem.split_once('T')?;
            let h: i64 = h.parse().ok().filter(|h| (0..24).contains(h))?;
            (stem.len() == 13).then_some(())?;
            Some(days(d)? * 24 + h)
        }
    }
}

/// The paths of one segment's recording.
#[derive(Debug, Clone)]
pub struct SegmentPaths {
    /// The record dir.
    pub dir: PathBuf,
    /// The segment.
    pub segment: String,
    /// How it rotates.
    pub rotation: Rotation,
    /// Its journal's compression.
    pub compression: Compression,
}

impl SegmentPaths {
    /// The folder of a rotated segment (`DIR/<segment>`), or the record dir.
    pub fn folder(&self) -> PathBuf {
        match self.rotation {
            Rotation::Never => self.dir.clone(),
            _ => self.dir.join(&self.segment),
        }
    }

    /// The journal of a period (`None` for rotation `never`).
    pub fn journal(&self, period: Option<PeriodKey>) -> PathBuf {
        let ext = self.compression.extension();
        match (self.rotation, period) {
            (Rotation::Never, _) | (_, None) => self.dir.join(format!("{}.{ext}", self.segment)),
            (r, Some(k)) => self.folder().join(format!("{}.{ext}", period_stem(k, r))),
        }
    }

    /// The Parquet file of a closed period.
    pub fn parquet(&self, period: PeriodKey) -> PathBuf {
        self.folder()
            .join(format!("{}.parquet", period_stem(period, self.rotation)))
    }

    /// The gap records (`t_from,t_to,rows,cause`).
    pub fn gaps(&self) -> PathBuf {
        match self.rotation {
            Rotation::Never => self.dir.join(format!("{}.gaps.csv", self.segment)),
            _ => self.folder().join("gaps.csv"),
        }
    }

    /// The cursor.
    pub fn cursor(&self) -> PathBuf {
        self.dir
            .join(".incline")
            .join(format!("{}.cursor", self.segment))
    }

    /// The periods that have files in the segment's folder (journals of
    /// either compression, Parquet), oldest first, with their paths.
    pub fn periods_on_disk(&self) -> BTreeMap<PeriodKey, Vec<PathBuf>> {
        let mut out: BTreeMap<PeriodKey, Vec<PathBuf>> = BTreeMap::new();
        if self.rotation == Rotation::Never {
            return out;
        }
        let Ok(rd) = std::fs::read_dir(self.folder()) else {
            return out;
        };
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let stem = ["csv.zst", "csv", "parquet"]
                .iter()
                .find_map(|ext| name.strip_suffix(&format!(".{ext}")));
            if let Some(k) = stem.and_then(|s| parse_period_stem(s, self.rotation)) {
                out.entry(k).or_default().push(e.path());
            }
        }
        out
    }
}

/// How far a file is durable: its length and the last row in it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Mark {
    /// File length, bytes.
    pub len: u64,
    /// `seq` of the last row (unknown for a recording made before cursors).
    pub seq: Option<u64>,
    /// Time of the last row, s.
    pub t: Option<f64>,
}

/// Why rows are missing from a recording ([`incline_telemetry`]'s
/// `incline_rows_lost_total{cause}` and the `cause` of a gap record).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum LossCause {
    /// Estimates a restarted publisher could not get back (beyond the
    /// estimate stream's history).
    PublisherRestart,
    /// Samples a worker lost when it died (its first estimate after a
    /// restart carries the flag).
    WorkerRestart,
    /// Samples lost on the way (raw stream overflow, a restarted
    /// acquisition): a `seq` jump with no restart to blame.
    Upstream,
    /// Rows the disk did not take (full, I/O error).
    Unwritten,
    /// Rows dropped because the writer's queue was full (a disk too slow).
    WriterBacklog,
}

impl LossCause {
    /// Every cause.
    pub const ALL: [LossCause; 5] = [
        LossCause::PublisherRestart,
        LossCause::WorkerRestart,
        LossCause::Upstream,
        LossCause::Unwritten,
        LossCause::WriterBacklog,
    ];

    /// Its name in metrics, gap records and the cursor.
    pub fn name(self) -> &'static str {
        match self {
            LossCause::PublisherRestart => "publisher_restart",
            LossCause::WorkerRestart => "worker_restart",
            LossCause::Upstream => "upstream",
            LossCause::Unwritten => "unwritten",
            LossCause::WriterBacklog => "writer_backlog",
        }
    }
}

/// A span of rows missing from a recording: after the row at `t_from` (none:
/// from the start), before the row at `t_to`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapRecord {
    /// Time of the last row before the gap, s.
    pub t_from: Option<f64>,
    /// Time of the first row after it, s (none: not yet known).
    pub t_to: Option<f64>,
    /// Rows missing.
    pub rows: u64,
    /// Why.
    pub cause: LossCause,
}

/// The header of a gap-record file.
pub const GAPS_HEADER: &str = "t_from,t_to,rows,cause";

impl GapRecord {
    /// The record as a CSV line (with `\n`).
    pub fn csv_line(&self) -> String {
        let t = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
        format!(
            "{},{},{},{}\n",
            t(self.t_from),
            t(self.t_to),
            self.rows,
            self.cause.name()
        )
    }
}

/// The counters of a segment's recording that outlive a publisher.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Counters {
    /// Rows written.
    pub rows: u64,
    /// Bytes written (as stored).
    pub bytes: u64,
    /// Gaps seen in the stream (`incline_gaps_total`).
    pub gaps: u64,
    /// Samples lost between acquisition and publisher, from `seq` jumps
    /// (`incline_dropped_samples_total`).
    pub dropped: u64,
    /// Estimates received (`incline_samples_total`).
    pub samples: u64,
    /// Rows lost, per [`LossCause::name`].
    pub lost: BTreeMap<String, u64>,
    /// Estimates refused as rows, per reason (`duplicate`,
    /// `time_not_increasing`).
    pub refused: BTreeMap<String, u64>,
    /// Closed periods converted to Parquet.
    pub parquet_files: u64,
}

/// A segment's cursor: the journal being written, its state before the
/// write in progress and after it, and the counters.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Cursor {
    /// Format version (1).
    pub version: u32,
    /// The journal file being written, relative to the record dir ("" before
    /// the first row).
    pub file: String,
    /// Its period (rotated recordings).
    pub period: Option<PeriodKey>,
    /// The state before the write in progress.
    pub before: Mark,
    /// The state after it (equal to `before` between writes).
    pub after: Mark,
    /// `utc = t + utc_base_s` for the periods ([`PeriodClock::Host`]).
    pub utc_base_s: Option<f64>,
    /// Rows that did not reach the disk and whose gap record is not written
    /// yet (it is, with the next row that is): (time of the last row
    /// before them, rows).
    #[serde(default)]
    pub unwritten: Option<(Option<f64>, u64)>,
    /// Counters.
    pub counters: Counters,
}

/// The cursor's size on disk: rewritten in place, padded with spaces, so
/// each update is one `pwrite` that a killed process cannot tear.
pub const CURSOR_BYTES: usize = 2048;

impl Cursor {
    /// Reads a cursor; `None` when missing or unreadable (a recording made
    /// before cursors, or one whose cursor was damaged: the recording itself
    /// is then the truth).
    pub fn load(path: &Path) -> Option<Cursor> {
        let bytes = std::fs::read(path).ok()?;
        let end = bytes
            .iter()
            .rposition(|&b| b != b' ' && b != b'\n')
            .map_or(0, |i| i + 1);
        let c: Cursor = serde_json::from_slice(&bytes[..end]).ok()?;
        (c.version == 1).then_some(c)
    }

    /// The cursor as its fixed-size bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = serde_json::to_vec(self).unwrap_or_default();
        if v.len() < CURSOR_BYTES {
            v.resize(CURSOR_BYTES - 1, b' ');
            v.push(b'\n');
        }
        v
    }
}

/// Free and total bytes of the volume holding `path` (statvfs).
pub fn disk_space(path: &Path) -> Option<(u64, u64)> {
    let s = rustix::fs::statvfs(path).ok()?;
    let frsize = s.f_frsize.max(1);
    Some((s.f_bavail * frsize, s.f_blocks * frsize))
}

/// Moves a segment's existing recording aside (a fresh start: `incline
/// replay`, `incline run --fresh`): nothing is deleted; each file or folder
/// `<name>` of it becomes `<name>.before-<unix time>`. Returns what moved.
pub fn set_aside(paths: &SegmentPaths) -> anyhow::Result<Vec<(PathBuf, PathBuf)>> {
    use anyhow::Context;
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let mut victims = vec![paths.cursor(), paths.gaps()];
    match paths.rotation {
        Rotation::Never => {
            for c in [Compression::None, Compression::Zstd] {
                victims.push(
                    paths
                        .dir
                        .join(format!("{}.{}", paths.segment, c.extension())),
                );
            }
        }
        _ => victims.push(paths.folder()),
    }
    let mut moved = Vec::new();
    for v in victims {
        if v.exists() {
            let name = v
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let to = v.with_file_name(format!("{name}.before-{stamp}"));
            std::fs::rename(&v, &to).with_context(|| format!("moving {} aside", v.display()))?;
            tracing::info!(from = %v.display(), to = %to.display(), "fresh start: the earlier recording is kept aside");
            moved.push((v, to));
        }
    }
    Ok(moved)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periods_are_utc_days_and_hours() {
        // 2026-12-16T23:59:59Z and one second later.
        let t = 1_797_465_599.0;
        let d = period_of(t, Rotation::Day).expect("day");
        assert_eq!(period_stem(d, Rotation::Day), "2026-12-16");
        let d2 = period_of(t + 1.0, Rotation::Day).expect("day");
        assert_eq!(period_stem(d2, Rotation::Day), "2026-12-17");
        let h = period_of(t, Rotation::Hour).expect("hour");
        assert_eq!(period_stem(h, Rotation::Hour), "2026-12-16T23");
        assert_eq!(period_of(t, Rotation::Never), None);
        for k in [-1000i64, 0, 1, 20_000, 20_803, 59, 60, 365 * 400] {
            let s = period_stem(k, Rotation::Day);
            assert_eq!(parse_period_stem(&s, Rotation::Day), Some(k), "{s}");
            let s = period_stem(k * 24 + 7, Rotation::Hour);
            assert_eq!(
                parse_period_stem(&s, Rotation::Hour),
                Some(k * 24 + 7),
                "{s}"
            );
        }
        assert_eq!(period_stem(0, Rotation::Day), "1970-01-01");
        assert_eq!(parse_period_stem("2026-02-30", Rotation::Day), None);
        assert_eq!(parse_period_stem("gaps", Rotation::Day), None);
        assert_eq!(parse_period_stem("2026-12-16T24", Rotation::Hour), None);
    }

    #[test]
    fn cursor_round_trips_at_a_fixed_size() {
        let mut c = Cursor {
            version: 1,
            file: "trunk/2026-12-16.csv.zst".into(),
            period: Some(20_803),
            before: Mark {
                len: 10,
                seq: Some(4),
                t: Some(0.05),
            },
            after: Mark {
                len: 100,
                seq: Some(9),
                t: Some(0.1),
            },
            utc_base_s: Some(1.7e9),
            unwritten: Some((Some(0.04), 7)),
            counters: Counters::default(),
        };
        c.counters.lost.insert("unwritten".into(), 3);
        let b = c.to_bytes();
        assert_eq!(b.len(), CURSOR_BYTES);
        let dir = std::env::temp_dir().join(format!("incline-cursor-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = dir.join("c");
        std::fs::write(&p, &b).expect("write");
        assert_eq!(Cursor::load(&p), Some(c));
        std::fs::write(&p, b"{\"version\":1,").expect("write");
        assert_eq!(Cursor::load(&p), None);
        std::fs::remove_dir_all(&dir).expect("clean");
    }

    #[test]
    fn segment_paths_follow_the_layout() {
        let p = SegmentPaths {
            dir: "/r".into(),
            segment: "trunk".into(),
            rotation: Rotation::Day,
            compression: Compression::Zstd,
        };
        assert_eq!(
            p.journal(Some(0)),
            PathBuf::from("/r/trunk/1970-01-01.csv.zst")
        );
        assert_eq!(p.parquet(0), PathBuf::from("/r/trunk/1970-01-01.parquet"));
        assert_eq!(p.gaps(), PathBuf::from("/r/trunk/gaps.csv"));
        assert_eq!(p.cursor(), PathBuf::from("/r/.incline/trunk.cursor"));
        let n = SegmentPaths {
            rotation: Rotation::Never,
            compression: Compression::None,
            ..p
        };
        assert_eq!(n.journal(None), PathBuf::from("/r/trunk.csv"));
        assert_eq!(n.gaps(), PathBuf::from("/r/trunk.gaps.csv"));
    }
}
