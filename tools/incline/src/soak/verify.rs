//! Every recorded row of one segment against the offline filter run on the
//! same simulated stream, as the hours close.
//!
//! Two threads per segment: one runs the simulation through the offline
//! filter (`incline estimate`'s path) and hands formatted rows over a
//! bounded channel; the other walks the segment's closed hourly journals
//! in order and matches each recorded row with the expected row of the same
//! time. Expected rows skipped are lost rows; each must lie in a gap record
//! (`gaps.csv`), and the row after them must carry GAP_BEFORE. A recorded
//! row with no expected row of its time is unexpected; one whose time is
//! not after the previous row's, a duplicate.
//!
//! After a gap the filter's state is no longer the offline filter's (the
//! worker resumed from a checkpoint, or cold): estimates may differ until
//! they are within tolerance again ([`TOL_INCL_DEG`], [`TOL_OFFSET`]); that
//! recovery may take at most [`RECOVERY_WINDOW_S`].

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result};
use incline_filter::Method;
use incline_sim::SimConfig;
use incline_store::Row;

/// Longest a recovery after a gap may take, simulated s. The inclination
/// settles within seconds of a restart (the filter's gain). The offset
/// takes longer: a replaced worker resumes from a checkpoint up to 60 s of
/// data old, misses the samples of the gap, and its offset estimate then
/// rejoins the offline filter's only at the pace the offset model allows
/// (the offset is meant to change slowly; measured up to about 15 minutes
/// in the first soaks). Thirty minutes holds that with margin; longer
/// means the state was not resumed.
pub const RECOVERY_WINDOW_S: f64 = 1800.0;

/// Inclination tolerance outside a recovery, degrees.
pub const TOL_INCL_DEG: f64 = 0.05;

/// Offset tolerance outside a recovery: half the filter's own sd of the
/// offset, and at least this, m/s^2 (0.5 mg).
pub const TOL_OFFSET: f64 = 0.005;

/// How far back in the recording (device s) a resumed worker's offset is
/// looked for. A worker resumes from its last checkpoint written, not from
/// the last row recorded: checkpoints are made every
/// `CHECKPOINT_INTERVAL_S` of data and written once the recording has
/// them, so the one on disk may be an interval behind the recording, and
/// further by the recording's progress report latency, which at soak speeds
/// (150x, or as fast as the machine goes) is minutes of data per second.
/// Measured at 150x with emulated devices: 224 and 252 s behind the last
/// row recorded. Ten intervals holds that; a cold restart (the configured initial offset)
/// still stands out from the settled offsets of the last ten minutes.
pub const RESUME_LOOKBACK_S: f64 = 10.0 * incline_worker::segment::CHECKPOINT_INTERVAL_S;

/// Rows per batch from the expected-row thread.
const BATCH: usize = 8192;

struct Batch {
    text: Vec<u8>,
    ends: Vec<usize>,
}

/// Counts over one segment (or, added up, all of them).
#[derive(Debug, Clone, Default)]
pub struct Totals {
    pub expected: u64,
    pub recorded: u64,
    pub lost: u64,
    pub lost_unaccounted: u64,
    pub lost_by_cause: std::collections::BTreeMap<String, u64>,
    /// (time of the first lost row, rows) per run of lost rows.
    pub lost_spans: Vec<(f64, u64)>,
    pub duplicates: u64,
    pub unexpected: u64,
    pub torn: u64,
    pub nan: u64,
    pub gaps_unflagged: u64,
    pub identical: u64,
    pub diverged: u64,
    pub offset_resumes: u64,
    pub offset_resume_worst: f64,
    /// How far the recorded state a resumed worker's offset matched lay
    /// behind the row before the gap, worst case, device s.
    pub offset_resume_behind_s: f64,
    /// Runs of lost rows that gap records do not account for in full.
    pub unaccounted: Vec<Unaccounted>,
    /// Rows out of tolerance outside a recovery window after samples were
    /// lost upstream of the worker (a live stream the worker could not
    /// keep up with): the offline filter had samples the station's did
    /// not, so the two need not agree again. Reported, not a failure.
    pub differ_after_upstream_loss: u64,
}

/// A run of lost rows not (fully) accounted for by gap records.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Unaccounted {
    pub segment: String,
    /// Time of the first and the last missing row, simulated s.
    pub first_t: f64,
    pub last_t: f64,
    /// Rows missing in the run, and how many of them gap records cover.
    pub rows: u64,
    pub covered: u64,
    /// The gap records that overlap it: `cause from..to (rows)`.
    pub gaps: Vec<String>,
}

impl Totals {
    pub fn add(&mut self, o: &Totals) {
        self.expected += o.expected;
        self.recorded += o.recorded;
        self.lost += o.lost;
        self.lost_unaccounted += o.lost_unaccounted;
        for (k, v) in &o.lost_by_cause {
            *self.lost_by_cause.entry(k.clone()).or_default() += v;
        }
        self.lost_spans.extend(o.lost_spans.iter().copied());
        self.duplicates += o.duplicates;
        self.unexpected += o.unexpected;
        self.torn += o.torn;
        self.nan += o.nan;
        self.gaps_unflagged += o.gaps_unflagged;
        self.identical += o.identical;
        self.diverged += o.diverged;
        self.offset_resumes += o.offset_resumes;
        self.offset_resume_worst = self.offset_resume_worst.max(o.offset_resume_worst);
        self.offset_resume_behind_s = self.offset_resume_behind_s.max(o.offset_resume_behind_s);
        self.unaccounted.extend(o.unaccounted.iter().cloned());
        self.differ_after_upstream_loss += o.differ_after_upstream_loss;
    }
}

/// A recovery after a gap: when it began and how long it took.
#[derive(Debug, Clone)]
pub struct Episode {
    pub start_t: f64,
    pub duration_s: f64,
}

/// A run of rows that differ from the offline filter outside any
/// recovery window (rows less than a minute apart are one run).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Divergence {
    pub segment: String,
    pub first_t: f64,
    pub last_t: f64,
    pub rows: u64,
    /// Largest inclination difference, degrees.
    pub worst_incl_deg: f64,
    /// Largest offset difference, in the offline filter's sd.
    pub worst_offset_sd: f64,
    /// Seconds from the start of the last recovery (or gap) before it.
    pub since_recovery_s: Option<f64>,
}

/// What a segment's verification found.
pub struct SegmentResult {
    pub seg: String,
    pub totals: Totals,
    pub episodes: Vec<Episode>,
    pub divergences: Vec<Divergence>,
}

/// A segment being verified.
pub struct SegmentCheck {
    seg: String,
    progress: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    last_t: f64,
    handle: JoinHandle<Result<SegmentResult>>,
}

impl SegmentCheck {
    /// Starts the expected rows of `cfg` and the verification of segment
    /// `seg`'s recordings in `record_dir` (closed hours removed once
    /// verified when `remove`).
    pub fn start(
        seg: &str,
        cfg: &SimConfig,
        record_dir: &Path,
        remove: bool,
        calibrate: bool,
    ) -> Result<Self> {
        let fs = incline_acquire::simulated::nominal_rate_hz(cfg)?;
        let n = cfg.nominal_samples();
        let last_t = (n.saturating_sub(1)) as f64 / cfg.fs;
        let (tx, rx) = sync_channel::<Batch>(16);
        let cfg2 = cfg.clone();
        std::thread::Builder::new()
            .name(format!("expect-{seg}"))
            .spawn(move || {
                if let Err(e) = expected_rows(&cfg2, fs, calibrate, tx) {
                    tracing::error!(error = format!("{e:#}"), "the offline filter stopped");
                }
            })
            .context("starting the offline filter")?;
        Self::verify(seg, rx, n, last_t, record_dir, remove)
    }

    /// Starts the verification of segment `seg`, a live device's, against
    /// the offline filter (at `fs` Hz) run on the station's raw recording
    /// of it, `raw`: once the station has stopped (the raw recording is
    /// whole), every sample it holds is expected as a row.
    pub fn start_raw(seg: &str, raw: &Path, fs: f64, record_dir: &Path) -> Result<Self> {
        let (tx, rx) = sync_channel::<Batch>(16);
        let raw = raw.to_path_buf();
        std::thread::Builder::new()
            .name(format!("expect-{seg}"))
            .spawn(move || {
                if let Err(e) = expected_rows_raw(&raw, fs, tx) {
                    tracing::error!(error = format!("{e:#}"), "the offline filter stopped");
                }
            })
            .context("starting the offline filter")?;
        Self::verify(seg, rx, u64::MAX, f64::INFINITY, record_dir, false)
    }

    fn verify(
        seg: &str,
        rx: Receiver<Batch>,
        n: u64,
        last_t: f64,
        record_dir: &Path,
        remove: bool,
    ) -> Result<Self> {
        let progress = Arc::new(AtomicU64::new(0f64.to_bits()));
        let stop = Arc::new(AtomicBool::new(false));
        let mut v = Verifier {
            seg: seg.to_string(),
            n,
            last_t,
            record_dir: record_dir.to_path_buf(),
            remove,
            rx,
            batch: None,
            pos: 0,
            totals: Totals::default(),
            episodes: Vec::new(),
            divergences: Vec::new(),
            last_recovery_t: None,
            last: None,
            recent_offsets: RecentOffsets::default(),
            missing: Vec::new(),
            recovering: None,
            gaps: Vec::new(),
            done_files: Vec::new(),
            input_differs: false,
        };
        let (p, st) = (progress.clone(), stop.clone());
        let handle = std::thread::Builder::new()
            .name(format!("verify-{seg}"))
            .spawn(move || v.run(&p, &st))
            .context("starting the verification")?;
        Ok(Self {
            seg: seg.to_string(),
            progress,
            stop,
            last_t,
            handle,
        })
    }

    /// The segment.
    pub fn segment(&self) -> &str {
        &self.seg
    }

    /// Time of the last sample of the input.
    pub fn last_t(&self) -> f64 {
        self.last_t
    }

    /// Time of the last recorded row (the cursor's).
    pub fn progress_t(&self) -> f64 {
        f64::from_bits(self.progress.load(Ordering::Relaxed))
    }

    /// Nothing to do: the verification thread polls by itself.
    pub fn poll(&mut self) -> Result<()> {
        if self.handle.is_finished() {
            anyhow::bail!("a verification thread ended early");
        }
        Ok(())
    }

    /// After the station stopped: verify what is left, the open file too.
    pub fn finish(self) -> Result<SegmentResult> {
        self.stop.store(true, Ordering::Release);
        self.handle
            .join()
            .map_err(|_| anyhow::anyhow!("a verification thread panicked"))?
    }
}

fn expected_rows(
    cfg: &SimConfig,
    fs: f64,
    calibrate: bool,
    tx: std::sync::mpsc::SyncSender<Batch>,
) -> Result<()> {
    use std::io::BufReader;
    let rec = incline_sim::RecordingReader::new(cfg, 0)?;
    let mut reader = incline_devices::csv::CsvReader::new(BufReader::with_capacity(1 << 16, rec))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut next = || -> Result<Option<incline_filter::Sample>> {
        match reader.next() {
            None => Ok(None),
            Some(Ok(s)) => Ok(Some(s)),
            Some(Err(e)) => Err(anyhow::anyhow!("{e}")),
        }
    };
    filter_to(&mut next, fs, calibrate, tx)
}

/// The offline filter's rows of a live device's raw recording (as `incline
/// estimate FILE.raw` gives them).
fn expected_rows_raw(raw: &Path, fs: f64, tx: std::sync::mpsc::SyncSender<Batch>) -> Result<()> {
    let mut src = incline_devices::source::Source::open(raw)
        .with_context(|| format!("opening {}", raw.display()))?;
    let mut next =
        || -> Result<Option<incline_filter::Sample>> { Ok(src.next_sample()?.map(|m| m.sample)) };
    filter_to(&mut next, fs, false, tx)
}

/// Runs the offline filter over `next`'s samples (calibrated, as `incline
/// estimate --calibrate`, with `calibrate`; the simulated sensors carry no
/// temperature) and sends its rows as CSV.
fn filter_to(
    next: &mut dyn FnMut() -> Result<Option<incline_filter::Sample>>,
    fs: f64,
    calibrate: bool,
    tx: std::sync::mpsc::SyncSender<Batch>,
) -> Result<()> {
    let params = incline_filter::Params::default();
    let mut b = Batch {
        text: Vec::with_capacity(BATCH * 130),
        ends: Vec::with_capacity(BATCH),
    };
    let mut emit = |e: &incline_filter::Estimate| -> Result<()> {
        incline_devices::estimate_csv::push_row(&mut b.text, e);
        b.ends.push(b.text.len());
        if b.ends.len() >= BATCH {
            let full = std::mem::replace(
                &mut b,
                Batch {
                    text: Vec::with_capacity(BATCH * 130),
                    ends: Vec::with_capacity(BATCH),
                },
            );
            tx.send(full)
                .map_err(|_| anyhow::anyhow!("verification gone"))?;
        }
        Ok(())
    };
    if calibrate {
        let mut p = params.clone();
        p.sample_rate_hz = Some(fs);
        let mut f = incline_filter::calibration::CalibratedKalman::new(
            &p,
            fs,
            &incline_filter::calibration::CalibrationModel::default(),
        )?;
        while let Some(s) = next()? {
            emit(&f.step(&s, None))?;
        }
    } else {
        incline_filter::stream::run(
            next,
            &params,
            Method::Kalman,
            fs,
            incline_filter::stream::Blocks::default_at(fs),
            &mut emit,
        )?;
    }
    if !b.ends.is_empty() {
        let _ = tx.send(b);
    }
    Ok(())
}

/// A gap record: `rows` missing after the row at `t_from` and before the
/// row at `t_to` (either open).
struct Gap {
    t_from: Option<f64>,
    t_to: Option<f64>,
    rows: u64,
    cause: String,
}

impl Gap {
    fn spans(&self, t: f64) -> bool {
        self.t_from.is_none_or(|a| t > a + 1e-7) && self.t_to.is_none_or(|b| t < b - 1e-7)
    }
}

struct Verifier {
    seg: String,
    /// Samples of the input, and the time of its last.
    n: u64,
    last_t: f64,
    record_dir: PathBuf,
    remove: bool,
    rx: Receiver<Batch>,
    batch: Option<Batch>,
    pos: usize,
    totals: Totals,
    episodes: Vec<Episode>,
    divergences: Vec<Divergence>,
    /// Start of the last recovery.
    last_recovery_t: Option<f64>,
    last: Option<Row>,
    /// The offsets (and their sd) the recording showed over the last
    /// [`RESUME_LOOKBACK_S`], one entry per change: (time, offset, sd).
    recent_offsets: RecentOffsets,
    /// Times of the expected rows skipped since the last recorded row.
    missing: Vec<f64>,
    /// A recovery under way: (its start, the last row out of tolerance).
    recovering: Option<(f64, f64)>,
    gaps: Vec<Gap>,
    done_files: Vec<String>,
    /// Samples were lost upstream of the worker: its input is not the
    /// offline filter's any more.
    input_differs: bool,
}

/// The offsets (and their sd) a segment's recording showed over the last
/// [`RESUME_LOOKBACK_S`], one entry per change.
#[derive(Debug, Default)]
struct RecentOffsets {
    /// (time, offset, sd), oldest first.
    rows: std::collections::VecDeque<(f64, [f64; 3], [f64; 3])>,
}

impl RecentOffsets {
    /// A recorded row's offset: kept if it changed; those older than
    /// [`RESUME_LOOKBACK_S`] before it are forgotten (the newest stays).
    fn push(&mut self, t: f64, off: [f64; 3], sd: [f64; 3]) {
        if self.rows.back().is_none_or(|b| b.1 != off || b.2 != sd) {
            self.rows.push_back((t, off, sd));
        }
        while self.rows.len() > 1
            && self
                .rows
                .front()
                .is_some_and(|f| f.0 < t - RESUME_LOOKBACK_S)
        {
            self.rows.pop_front();
        }
    }

    /// The recorded offset closest to `off`, as (distance on the worst
    /// axis in that row's sd, its time); `None` before any row.
    fn closest(&self, off: [f64; 3]) -> Option<(f64, f64)> {
        self.rows
            .iter()
            .map(|(t, then, sd)| {
                let d = (0..3)
                    .map(|i| (off[i] - then[i]).abs() / sd[i].max(1e-5))
                    .fold(0.0, f64::max);
                (d, *t)
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }
}

fn t_of(line: &[u8]) -> Option<f64> {
    let end = line.iter().position(|&b| b == b',').unwrap_or(line.len());
    incline_store::row::parse_decimal(&line[..end])
}

impl Verifier {
    fn run(&mut self, progress: &AtomicU64, stop: &AtomicBool) -> Result<SegmentResult> {
        loop {
            let finishing = stop.load(Ordering::Acquire);
            let cursor = self.cursor();
            if let Some(c) = &cursor {
                // The last seq recorded (or lost at the very end, on
                // record as a gap) is the end of the input.
                let t = if c.after.seq.is_some_and(|q| q + 1 >= self.n) {
                    Some(self.last_t)
                } else {
                    c.after.t
                };
                if let Some(t) = t {
                    progress.store(t.to_bits(), Ordering::Relaxed);
                }
            }
            let current = cursor.map(|c| c.file).unwrap_or_default();
            for f in self.files()? {
                let rel = format!("{}/{}", self.seg, f);
                if self.done_files.contains(&f) {
                    continue;
                }
                if !finishing && (current.is_empty() || rel.as_str() >= current.as_str()) {
                    break;
                }
                self.check_file(&f)?;
                self.done_files.push(f.clone());
                if self.remove && !finishing {
                    let _ = std::fs::remove_file(self.record_dir.join(&self.seg).join(&f));
                }
            }
            if finishing {
                break;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        // Expected rows never recorded at the end.
        while let Some(line) = self.next_expected() {
            if let Some(t) = t_of(&line) {
                self.missing.push(t);
            }
            self.totals.expected += 1;
        }
        self.close_missing(None);
        self.close_recovery();
        Ok(SegmentResult {
            seg: self.seg.clone(),
            totals: std::mem::take(&mut self.totals),
            episodes: std::mem::take(&mut self.episodes),
            divergences: std::mem::take(&mut self.divergences),
        })
    }

    fn cursor(&self) -> Option<incline_publisher::recording::Cursor> {
        let p = self
            .record_dir
            .join(".incline")
            .join(format!("{}.cursor", self.seg));
        let text = std::fs::read_to_string(p).ok()?;
        serde_json::from_str(text.trim_end()).ok()
    }

    /// The segment's journals, oldest first.
    fn files(&self) -> Result<Vec<String>> {
        let dir = self.record_dir.join(&self.seg);
        let mut v = Vec::new();
        let rd = match std::fs::read_dir(&dir) {
            Ok(rd) => rd,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(v),
            Err(e) => return Err(e).with_context(|| format!("listing {}", dir.display())),
        };
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if name.ends_with(".csv.zst") || (name.ends_with(".csv") && name != "gaps.csv") {
                v.push(name);
            }
        }
        v.sort();
        Ok(v)
    }

    fn load_gaps(&mut self) {
        let p = self.record_dir.join(&self.seg).join("gaps.csv");
        let Ok(text) = std::fs::read_to_string(p) else {
            return;
        };
        self.gaps = text
            .lines()
            .skip(1)
            .filter_map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                let t = |s: &str| -> Option<Option<f64>> {
                    if s.is_empty() {
                        Some(None)
                    } else {
                        s.parse().ok().map(Some)
                    }
                };
                Some(Gap {
                    t_from: t(f.first()?)?,
                    t_to: t(f.get(1)?)?,
                    rows: f.get(2)?.parse().ok()?,
                    cause: f.get(3)?.trim().to_string(),
                })
            })
            .collect();
    }

    fn next_expected(&mut self) -> Option<Vec<u8>> {
        let line = self.peek_expected()?.to_vec();
        self.pos += 1;
        Some(line)
    }

    fn peek_expected(&mut self) -> Option<&[u8]> {
        loop {
            if let Some(b) = &self.batch {
                if self.pos < b.ends.len() {
                    break;
                }
            }
            self.batch = Some(self.rx.recv().ok()?);
            self.pos = 0;
        }
        let b = self.batch.as_ref()?;
        let start = if self.pos == 0 {
            0
        } else {
            b.ends[self.pos - 1]
        };
        Some(&b.text[start..b.ends[self.pos]])
    }

    fn check_file(&mut self, name: &str) -> Result<()> {
        let path = self.record_dir.join(&self.seg).join(name);
        let mut rows = incline_store::JournalRows::open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        loop {
            let line = match rows.next_line() {
                Ok(Some(l)) => l.to_vec(),
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(file = %path.display(), error = %e, "unreadable rest of a journal");
                    self.totals.torn += 1;
                    break;
                }
            };
            self.check_line(&line);
        }
        if rows.torn_bytes() > 0 {
            self.totals.torn += 1;
        }
        Ok(())
    }

    fn check_line(&mut self, line: &[u8]) {
        let Some(rec) = Row::parse_csv(line) else {
            self.totals.torn += 1;
            return;
        };
        self.totals.recorded += 1;
        if rec.values.iter().any(|v| !v.is_finite()) {
            self.totals.nan += 1;
        }
        let t = rec.values[0];
        if self.last.is_some_and(|l| t <= l.values[0]) {
            self.totals.duplicates += 1;
            return;
        }
        // Find the expected row of this time.
        let expected = loop {
            let Some(e) = self.peek_expected() else {
                break None;
            };
            let Some(te) = t_of(e) else {
                break None;
            };
            if te < t - 1e-7 {
                self.pos += 1;
                self.totals.expected += 1;
                self.missing.push(te);
                continue;
            }
            if te > t + 1e-7 {
                break None;
            }
            let e = e.to_vec();
            self.pos += 1;
            self.totals.expected += 1;
            break Some(e);
        };
        let Some(exp) = expected else {
            self.totals.unexpected += 1;
            return;
        };
        if !self.missing.is_empty() {
            if rec.flags & incline_filter::flags::GAP_BEFORE == 0 {
                self.totals.gaps_unflagged += 1;
            }
            let causes = self.close_missing(Some(t));
            if causes.iter().any(|c| c == "upstream") {
                self.input_differs = true;
            }
            if let (Some(prev), true) = (self.last, causes.iter().any(|c| c == "worker_restart")) {
                // A replaced worker resumes its offset from its checkpoint,
                // a state the recording showed shortly before the crash
                // (at most RESUME_LOOKBACK_S before): within its sd of one
                // of the offsets recorded then. The closest one counts.
                let off = [rec.values[5], rec.values[6], rec.values[7]];
                let (worst, at) = self
                    .recent_offsets
                    .closest(off)
                    .unwrap_or((f64::INFINITY, prev.values[0]));
                self.totals.offset_resumes += 1;
                self.totals.offset_resume_worst = self.totals.offset_resume_worst.max(worst);
                self.totals.offset_resume_behind_s =
                    self.totals.offset_resume_behind_s.max(prev.values[0] - at);
            }
            self.close_recovery();
            self.recovering = Some((t, t));
            self.last_recovery_t = Some(t);
        }
        if exp.as_slice() == line {
            self.totals.identical += 1;
        }
        let expected = Row::parse_csv(&exp);
        // A row the station flagged where the offline filter did not (a
        // gap in the worker's own input, a resumed or cold restart) starts
        // a recovery too, even with no row missing from the recording.
        if let Some(e) = &expected {
            if rec.flags & !e.flags != 0 && self.recovering.is_none() {
                self.recovering = Some((t, t));
                self.last_recovery_t = Some(t);
            }
        }
        let (within, d_incl, d_off_sd) = match expected {
            Some(e) => {
                let d_incl = (e.values[1] - rec.values[1]).abs();
                let mut d_sd = 0.0f64;
                let mut off_ok = true;
                for i in 0..3 {
                    let d = (e.values[5 + i] - rec.values[5 + i]).abs();
                    let tol = (0.5 * e.values[8 + i]).max(TOL_OFFSET);
                    off_ok &= d <= tol;
                    d_sd = d_sd.max(d / e.values[8 + i].max(1e-9));
                }
                (d_incl <= TOL_INCL_DEG && off_ok, d_incl, d_sd)
            }
            None => (false, f64::INFINITY, f64::INFINITY),
        };
        // Out of tolerance is allowed within the window after a gap; the
        // recovery took until its last such row.
        if let Some((start, _)) = self.recovering {
            if t - start > RECOVERY_WINDOW_S {
                self.close_recovery();
            }
        }
        match &mut self.recovering {
            Some((_, last_bad)) if !within => *last_bad = t,
            Some(_) => {}
            None if !within && self.input_differs => self.totals.differ_after_upstream_loss += 1,
            None if !within => self.diverged(t, rec.flags, d_incl, d_off_sd),
            None => {}
        }
        self.recent_offsets.push(
            rec.values[0],
            [rec.values[5], rec.values[6], rec.values[7]],
            [rec.values[8], rec.values[9], rec.values[10]],
        );
        self.last = Some(rec);
    }

    fn close_recovery(&mut self) {
        if let Some((start, last_bad)) = self.recovering.take() {
            self.episodes.push(Episode {
                start_t: start,
                duration_s: last_bad - start,
            });
        }
    }

    fn diverged(&mut self, t: f64, flags: u32, d_incl: f64, d_off_sd: f64) {
        if self.totals.diverged == 0 {
            tracing::warn!(segment = %self.seg, t, flags, d_incl, d_off_sd, "first row that differs from the offline filter outside a recovery");
        }
        self.totals.diverged += 1;
        match self.divergences.last_mut() {
            Some(d) if t - d.last_t < 60.0 => {
                d.last_t = t;
                d.rows += 1;
                d.worst_incl_deg = d.worst_incl_deg.max(d_incl);
                d.worst_offset_sd = d.worst_offset_sd.max(d_off_sd);
            }
            _ => self.divergences.push(Divergence {
                segment: self.seg.clone(),
                first_t: t,
                last_t: t,
                rows: 1,
                worst_incl_deg: d_incl,
                worst_offset_sd: d_off_sd,
                since_recovery_s: self.last_recovery_t.map(|r| t - r),
            }),
        }
    }

    /// Accounts the run of missing rows that ends before `until` (None: at
    /// the end of the input); the causes of the gap records that cover it.
    fn close_missing(&mut self, until: Option<f64>) -> Vec<String> {
        let mut causes = Vec::new();
        if self.missing.is_empty() {
            return causes;
        }
        let _ = until;
        self.load_gaps();
        let n = self.missing.len() as u64;
        self.totals.lost += n;
        self.totals.lost_spans.push((self.missing[0], n));
        // Each record accounts for at most its own count of the missing
        // rows in its span.
        let mut covered = 0u64;
        let (first, last) = (self.missing[0], self.missing[self.missing.len() - 1]);
        let mut near = Vec::new();
        for g in &self.gaps {
            if g.t_to.is_some_and(|b| b < first) || g.t_from.is_some_and(|a| a > last) {
                continue;
            }
            near.push(format!(
                "{} {}..{} ({} rows)",
                g.cause,
                g.t_from.map_or("start".into(), |t| format!("{t:.2}")),
                g.t_to.map_or("end".into(), |t| format!("{t:.2}")),
                g.rows
            ));
            let inside = self.missing.iter().filter(|&&t| g.spans(t)).count() as u64;
            let c = inside.min(g.rows);
            if c > 0 {
                covered += c;
                *self
                    .totals
                    .lost_by_cause
                    .entry(g.cause.clone())
                    .or_default() += c;
                if !causes.contains(&g.cause) {
                    causes.push(g.cause.clone());
                }
            }
        }
        self.totals.lost_unaccounted += n.saturating_sub(covered);
        if covered < n {
            tracing::warn!(segment = %self.seg, first_t = first, last_t = last, rows = n, covered, gaps = ?near, "lost rows no gap record accounts for");
            self.totals.unaccounted.push(Unaccounted {
                segment: self.seg.clone(),
                first_t: first,
                last_t: last,
                rows: n,
                covered,
                gaps: near,
            });
        }
        self.missing.clear();
        causes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resumed_offset_is_matched_with_the_checkpoints_not_the_last_row() {
        let mut r = RecentOffsets::default();
        assert_eq!(r.closest([0.0; 3]), None);
        let sd = [0.01; 3];
        // The offset drifts 0.01 (one sd) per minute of recording.
        for k in 0..20 {
            let t = 60.0 * k as f64;
            r.push(t, [0.1 + 0.01 * k as f64, 0.0, 0.0], sd);
            // Rows in between with the same offset are not kept twice.
            r.push(t + 30.0, [0.1 + 0.01 * k as f64, 0.0, 0.0], sd);
        }
        // Ten minutes kept: those not older than 1170 - 600 s.
        assert_eq!(r.rows.len(), 10);
        // A worker resumed from the checkpoint two minutes back: found
        // there, exactly, although 2 sd from the last row.
        let (d, t) = r.closest([0.27, 0.0, 0.0]).unwrap();
        assert!(d < 1e-9, "{d}");
        assert_eq!(t, 1020.0);
        // A cold restart (offset 0) is far from all of them.
        let (d, _) = r.closest([0.0, 0.0, 0.0]).unwrap();
        assert!(d > 10.0, "{d}");
        // Older than the lookback: forgotten.
        let (d, _) = r.closest([0.1, 0.0, 0.0]).unwrap();
        assert!((d - 10.0).abs() < 1e-6, "{d}");
    }
}
