//! The recorder's writer thread: formats, compresses and writes every
//! segment's rows, rotates and retires files, keeps each segment's cursor,
//! and tells acquisition how far the recording has got
//! (`incline/v4/recorded/<segment>`).
//!
//! Why a thread of its own behind a bounded queue: the publisher's event
//! loop must keep draining the estimate streams and answering /metrics
//! whatever the disk does. A full disk makes writes fail fast: the rows are
//! held (up to [`HOLD_ROWS`] per segment) and written again every
//! [`RETRY_INTERVAL`]; they are not acknowledged meanwhile, so a replay at
//! full speed waits and loses nothing. Rows beyond the hold (a live stream
//! on a disk full for minutes) are counted as unwritten, marked as a gap,
//! and writing resumes when space returns. A disk too slow for the stream
//! fills the queue: the event loop then drops rows (counted as
//! `writer_backlog`) instead of waiting.

use std::fs::{File, OpenOptions};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError};
use incline_devices::estimate_csv;
use incline_filter::{flags, Estimate};
use incline_ipc::{RecordedPublisher, Station};
use incline_layout::{recorded_flags, Recorded};

use super::journal::Journal;
use super::{
    Cursor, GapRecord, LossCause, Mark, PeriodClock, RecordingOptions, SegmentPaths, GAPS_HEADER,
};

/// Rows a segment buffers before they are written (about 300 kB of CSV):
/// well below the full-speed acknowledgement window, so a replay never
/// waits for a write that waits for more rows.
pub const FLUSH_ROWS: usize = 2048;

/// Longest time a row waits in memory.
pub const FLUSH_INTERVAL: Duration = Duration::from_secs(1);

/// Rows a segment holds at most while writes fail (about 2.6 MB): more
/// than a full-speed replay has in flight (the acknowledgement window and
/// the stall releases), and 2.7 minutes of a 100 Hz live stream. Older
/// rows beyond it are counted as unwritten (a gap).
pub const HOLD_ROWS: usize = 1 << 14;

/// The CSV buffer of one flush ([`FLUSH_ROWS`] rows of about 180 bytes).
const CSV_CAPACITY: usize = FLUSH_ROWS * 180;

/// While writes fail, how often they are tried again.
pub const RETRY_INTERVAL: Duration = Duration::from_millis(250);

/// One row for the writer: the estimate as the filter made it and its `seq`.
#[derive(Debug, Clone, Copy)]
pub struct Row {
    /// `seq` of the raw sample.
    pub seq: u64,
    /// The estimate (flags already include a gap the event loop found).
    pub e: Estimate,
}

/// What the event loop sends the writer.
#[derive(Debug)]
pub enum ToWriter {
    /// Rows of a segment, in order, with the gaps the event loop found
    /// before and among them (in one message, so a full queue never takes
    /// a gap record without its rows, or the other way round).
    Rows {
        /// Segment index.
        seg: usize,
        /// The rows.
        rows: Vec<Row>,
        /// Gaps before or among the rows.
        gaps: Vec<GapRecord>,
    },
    /// The segment's end-of-stream marker, `seq`, with the gaps not sent
    /// yet (rows lost to a full queue up to the end: open-ended).
    End {
        /// Segment index.
        seg: usize,
        /// The marker's `seq`.
        seq: u64,
        /// Gaps not sent with rows.
        gaps: Vec<GapRecord>,
    },
}

/// Counters the event loop keeps and the writer persists in the cursor.
#[derive(Debug, Default)]
pub struct LoopCounters {
    /// Estimates received.
    pub samples: AtomicU64,
    /// Gaps seen.
    pub gaps: AtomicU64,
    /// Samples lost upstream of the publisher (`seq` jumps).
    pub dropped: AtomicU64,
    /// Rows lost per cause (index: position in [`LossCause::ALL`]).
    pub lost: [AtomicU64; 5],
    /// Estimates refused as repeats of recorded rows.
    pub duplicates: AtomicU64,
    /// Estimates refused because their time was not after the last row's.
    pub time_not_increasing: AtomicU64,
}

impl LoopCounters {
    /// Counters restored from a cursor.
    pub fn from_cursor(c: &Cursor) -> Self {
        let l = Self::default();
        l.samples.store(c.counters.samples, Ordering::Relaxed);
        l.gaps.store(c.counters.gaps, Ordering::Relaxed);
        l.dropped.store(c.counters.dropped, Ordering::Relaxed);
        for (i, cause) in LossCause::ALL.iter().enumerate() {
            if *cause != LossCause::Unwritten {
                let v = c.counters.lost.get(cause.name()).copied().unwrap_or(0);
                l.lost[i].store(v, Ordering::Relaxed);
            }
        }
        let refused = |k: &str| c.counters.refused.get(k).copied().unwrap_or(0);
        l.duplicates.store(refused("duplicate"), Ordering::Relaxed);
        l.time_not_increasing
            .store(refused("time_not_increasing"), Ordering::Relaxed);
        l
    }

    /// Index of `cause` in [`LoopCounters::lost`].
    pub fn index(cause: LossCause) -> usize {
        LossCause::ALL
            .iter()
            .position(|c| *c == cause)
            .unwrap_or_default()
    }
}

/// What the writer shares with the event loop about one segment.
#[derive(Debug, Default)]
pub struct SegmentShared {
    /// Counters of the event loop.
    pub counters: LoopCounters,
    /// Rows queued for the writer and not yet taken.
    pub queued_rows: AtomicU64,
    /// True while writes fail.
    pub failing: AtomicBool,
    /// Closed periods converted to Parquet by this process.
    pub parquet_files: AtomicU64,
}

/// A closed period's journal to convert.
struct Conversion {
    segment: String,
    journal: PathBuf,
    parquet: PathBuf,
    shared: Arc<SegmentShared>,
    metrics: Option<WriterMetrics>,
}

/// Converts closed periods to Parquet on a thread of its own (a day takes
/// seconds; the writer must not wait for it). The journal is removed only
/// after the Parquet file is written, synced, read back and verified.
/// A thread named `name` running `run` on the receiving end of a new
/// unbounded channel: the sending end and the thread.
fn behind_channel<T: Send + 'static>(
    name: &str,
    run: fn(Receiver<T>),
) -> std::io::Result<(crossbeam_channel::Sender<T>, std::thread::JoinHandle<()>)> {
    let (tx, rx) = crossbeam_channel::unbounded();
    let h = std::thread::Builder::new()
        .name(name.into())
        .spawn(move || run(rx))?;
    Ok((tx, h))
}

fn convert_closed(rx: Receiver<Conversion>) {
    for c in rx {
        if c.parquet.exists() {
            tracing::warn!(segment = %c.segment, parquet = %c.parquet.display(), "a Parquet file of this period exists: the journal is kept");
            continue;
        }
        match incline_store::convert_journal_to_parquet(&c.journal, &c.parquet) {
            Ok(r) => match std::fs::remove_file(&c.journal) {
                Ok(()) => {
                    c.shared.parquet_files.fetch_add(1, Ordering::Relaxed);
                    if let Some(m) = &c.metrics {
                        m.parquet.inc();
                    }
                    tracing::info!(segment = %c.segment, parquet = %c.parquet.display(), rows = r.rows, journal_bytes = r.journal_bytes, parquet_bytes = r.parquet_bytes, torn_bytes = r.torn_bytes, "closed period converted to Parquet");
                }
                Err(e) => {
                    tracing::warn!(journal = %c.journal.display(), error = %e, "converted, but the journal could not be removed")
                }
            },
            Err(e) => {
                tracing::error!(segment = %c.segment, journal = %c.journal.display(), error = %e, "Parquet conversion failed: the journal is kept")
            }
        }
    }
}

/// The writer's metrics of one segment.
#[derive(Clone)]
pub struct WriterMetrics {
    /// `incline_recorded_rows_total{segment}`.
    pub rows: incline_telemetry::prometheus::IntCounter,
    /// `incline_recorded_bytes_total{segment}`.
    pub bytes: incline_telemetry::prometheus::IntCounter,
    /// `incline_rows_lost_total{segment,cause="unwritten"}`.
    pub unwritten: incline_telemetry::prometheus::IntCounter,
    /// `incline_recording_write_failing{segment}`.
    pub failing: incline_telemetry::prometheus::IntGauge,
    /// `incline_parquet_files_total{segment}`.
    pub parquet: incline_telemetry::prometheus::IntCounter,
}

/// One segment as the writer starts it (restored by [`restore`]).
pub struct SegmentStart {
    /// Its paths.
    pub paths: SegmentPaths,
    /// Station-wide segment number (for the acknowledgements).
    pub segment_id: u32,
    /// The cursor (restored, or new).
    pub cursor: Cursor,
    /// The journal being continued, if any.
    pub journal: Option<Journal>,
    /// Shared with the event loop.
    pub shared: Arc<SegmentShared>,
    /// Metrics, when served.
    pub metrics: Option<WriterMetrics>,
}

impl std::fmt::Debug for SegmentStart {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SegmentStart")
            .field("paths", &self.paths)
            .field("cursor", &self.cursor)
            .finish_non_exhaustive()
    }
}

/// Where a segment's recording ends, as a restarted publisher finds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resume {
    /// The last recorded row's `seq`, when known.
    pub seq: Option<u64>,
    /// The last recorded row's time.
    pub t: Option<f64>,
}

fn rel(dir: &Path, p: &Path) -> String {
    p.strip_prefix(dir)
        .unwrap_or(p)
        .to_string_lossy()
        .into_owned()
}

/// Finds where a segment's recording ends: from its cursor when there is
/// one (cutting a write that did not land), else from the newest journal's
/// last row. Opens that journal for appending.
pub fn restore(
    paths: &SegmentPaths,
    opts: &RecordingOptions,
) -> anyhow::Result<(Cursor, Option<Journal>, Resume)> {
    use anyhow::Context;
    let level = opts.zstd_level;
    if let Some(mut c) = Cursor::load(&paths.cursor()) {
        if !c.file.is_empty() {
            let path = paths.dir.join(&c.file);
            let size = std::fs::metadata(&path).map(|m| m.len()).ok();
            let durable = match size {
                Some(s) if s >= c.after.len => Some(c.after),
                Some(s) if s >= c.before.len => Some(c.before),
                // The file is shorter than the cursor says (lost on a power
                // cut, or edited): trust the file.
                _ => None,
            };
            // The cursor's compression names the file; a changed setting
            // starts a new file (below) but continues this one's counters.
            let same_kind = c
                .file
                .ends_with(&format!(".{}", paths.compression.extension()));
            if same_kind && size.is_some() {
                let (j, last) =
                    Journal::open(&path, paths.compression, level, durable.map(|m| m.len))
                        .with_context(|| format!("continuing {}", path.display()))?;
                let mark = match durable {
                    Some(m) => m,
                    None => Mark {
                        len: j.len(),
                        seq: None,
                        t: last.as_deref().and_then(row_time),
                    },
                };
                c.before = mark;
                c.after = mark;
                let r = Resume {
                    seq: mark.seq,
                    t: mark.t,
                };
                return Ok((c, Some(j), r));
            }
            let r = Resume {
                seq: c.after.seq,
                t: c.after.t,
            };
            c.file.clear();
            c.before = Mark { len: 0, ..c.after };
            c.after = c.before;
            return Ok((c, None, r));
        }
        let r = Resume {
            seq: c.after.seq,
            t: c.after.t,
        };
        return Ok((c, None, r));
    }
    // No cursor: a recording from before cursors, or none.
    let newest = match opts.rotation {
        super::Rotation::Never => {
            let p = paths.journal(None);
            p.exists().then_some((None, p))
        }
        _ => paths
            .periods_on_disk()
            .into_iter()
            .rev()
            .find_map(|(k, files)| {
                let j = paths.journal(Some(k));
                files.contains(&j).then_some((Some(k), j))
            }),
    };
    let mut c = Cursor {
        version: 1,
        ..Cursor::default()
    };
    let Some((period, path)) = newest else {
        return Ok((c, None, Resume { seq: None, t: None }));
    };
    let (j, last) = Journal::open(&path, paths.compression, level, None)
        .with_context(|| format!("continuing {}", path.display()))?;
    let t = last.as_deref().and_then(row_time);
    c.file = rel(&paths.dir, &path);
    c.period = period;
    c.before = Mark {
        len: j.len(),
        seq: None,
        t,
    };
    c.after = c.before;
    Ok((c, Some(j), Resume { seq: None, t }))
}

/// The time of a CSV row (`None` for the header or a malformed line).
pub fn row_time(line: &[u8]) -> Option<f64> {
    let end = line.iter().position(|&b| b == b',')?;
    std::str::from_utf8(&line[..end]).ok()?.parse().ok()
}

struct SegmentWriter {
    paths: SegmentPaths,
    segment_id: u32,
    cursor: Cursor,
    cursor_file: Option<File>,
    journal: Option<Journal>,
    pending: Vec<Row>,
    gaps: Vec<GapRecord>,
    /// Rows that did not reach the disk since the last successful write.
    unwritten: Option<GapRecord>,
    shared: Arc<SegmentShared>,
    metrics: Option<WriterMetrics>,
    publisher: Option<RecordedPublisher>,
    ended: Option<u64>,
    last_error_logged: Option<Instant>,
    csv: Vec<u8>,
    dirty: bool,
    /// The syncer's queue (`None`: fsync on this thread), and whether it
    /// still holds this segment's last sync (then the next waits: a disk
    /// slower than one sync a second does not pile them up).
    syncer: Option<crossbeam_channel::Sender<Syncing>>,
    syncing: Arc<AtomicBool>,
    convert: Option<crossbeam_channel::Sender<Conversion>>,
    /// Parquet files converted by earlier runs.
    base_parquet: u64,
    /// While writes fail: when to try the held rows again.
    retry_at: Option<Instant>,
    /// When rows were last said to be unwritten.
    last_unwritten_logged: Option<Instant>,
}

/// Runs the writer until the queue is closed; then writes what is left and
/// syncs every file.
pub fn run(
    station: Option<Station>,
    opts: RecordingOptions,
    segments: Vec<SegmentStart>,
    rx: Receiver<ToWriter>,
) {
    let node = station.as_ref().and_then(|s| match s.create_node("publisher/writer") {
        Ok(n) => Some(n),
        Err(e) => {
            tracing::error!(error = %e, "recorder writer: no node; acquisition cannot pace on the recording");
            None
        }
    });
    let (convert_tx, converter) = if opts.parquet {
        match behind_channel("recorder-parquet", convert_closed) {
            Ok((tx, h)) => (Some(tx), Some(h)),
            Err(e) => {
                tracing::error!(error = %e, "no Parquet converter thread: closed periods stay journals");
                (None, None)
            }
        }
    } else {
        (None, None)
    };
    let (sync_tx, syncer) = match behind_channel("recorder-sync", sync_files) {
        Ok((tx, h)) => (Some(tx), Some(h)),
        Err(e) => {
            tracing::warn!(error = %e, "no sync thread: the recordings are synced on the writer thread");
            (None, None)
        }
    };
    let mut segs: Vec<SegmentWriter> = segments
        .into_iter()
        .map(|s| {
            let publisher = node.as_ref().and_then(|n| {
                match RecordedPublisher::open(n, &s.paths.segment) {
                    Ok(p) => Some(p),
                    Err(e) => {
                        tracing::error!(segment = %s.paths.segment, error = %e, "recorded publisher");
                        None
                    }
                }
            });
            let cursor_path = s.paths.cursor();
            let cursor_file = open_cursor(&cursor_path);
            let base_parquet = s.cursor.counters.parquet_files;
            let unwritten = s.cursor.unwritten.map(|(t_from, rows)| GapRecord {
                t_from,
                t_to: None,
                rows,
                cause: LossCause::Unwritten,
            });
            SegmentWriter {
                paths: s.paths,
                segment_id: s.segment_id,
                unwritten,
                cursor: s.cursor,
                cursor_file,
                journal: s.journal,
                pending: Vec::with_capacity(2 * FLUSH_ROWS),
                gaps: Vec::new(),
                shared: s.shared,
                metrics: s.metrics,
                publisher,
                ended: None,
                last_error_logged: None,
                csv: Vec::with_capacity(CSV_CAPACITY),
                dirty: false,
                syncer: sync_tx.clone(),
                syncing: Arc::new(AtomicBool::new(false)),
                convert: convert_tx.clone(),
                base_parquet,
                retry_at: None,
                last_unwritten_logged: None,
            }
        })
        .collect();
    drop(convert_tx);
    drop(sync_tx);
    for s in &mut segs {
        s.write_cursor();
        s.acknowledge();
        // Closed periods a crash left as journals.
        s.convert_closed_periods();
    }
    let mut next_flush = Instant::now() + FLUSH_INTERVAL;
    loop {
        // Held rows are tried again sooner than the flush interval.
        let retry = segs.iter().filter_map(|s| s.retry_at).min();
        let wake = retry.map_or(next_flush, |r| r.min(next_flush));
        let wait = wake.saturating_duration_since(Instant::now());
        match rx.recv_timeout(wait) {
            Ok(ToWriter::Rows { seg, rows, gaps }) => {
                if let Some(s) = segs.get_mut(seg) {
                    s.gaps.extend(gaps);
                    s.shared
                        .queued_rows
                        .fetch_sub(rows.len() as u64, Ordering::Relaxed);
                    s.pending.extend(rows);
                    if s.pending.len() >= FLUSH_ROWS {
                        s.flush(&opts);
                    }
                }
            }
            Ok(ToWriter::End { seg, seq, gaps }) => {
                if let Some(s) = segs.get_mut(seg) {
                    s.gaps.extend(gaps);
                    s.flush(&opts);
                    s.ended = Some(seq);
                    s.settle_unwritten();
                    s.acknowledge();
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        // The timers are checked after every message, not only when the
        // queue is idle: with other segments' rows arriving without a pause
        // (eight at full speed), a segment without new rows was never
        // re-acknowledged, its partial batch never flushed, its held rows
        // never retried. An acquisition that resent rows already recorded
        // then waited for progress that never came, gave up after 30 s,
        // and its successor did the same (the stuck week soak).
        let now = Instant::now();
        if now < next_flush {
            for s in &mut segs {
                if s.retry_at.is_some_and(|t| now >= t) {
                    s.flush(&opts);
                    s.settle_unwritten();
                    s.acknowledge();
                }
            }
        } else {
            for s in &mut segs {
                s.flush(&opts);
                s.sync_soon();
                s.settle_unwritten();
                // Gap records a full disk refused, again.
                s.write_gaps();
                // Once a second even when nothing was written: an
                // acquisition that subscribed since (a paced replay
                // does at its end) gets the progress with this send,
                // history is only handed over when the publisher sends.
                s.acknowledge();
            }
            next_flush = Instant::now() + FLUSH_INTERVAL;
        }
    }
    for s in &mut segs {
        s.retry_at = None;
        s.flush(&opts);
        // Gap records of rows lost before the stop (no row after them).
        s.write_gaps();
        // Still failing at the stop: what is held is unwritten, on record
        // (in the cursor, for the next run's first row, or at the end of
        // the stream as an open gap record).
        if !s.pending.is_empty() {
            let rows = std::mem::take(&mut s.pending);
            s.count_unwritten(&rows);
            s.settle_unwritten();
        }
        s.sync();
        s.write_cursor();
    }
    for s in &mut segs {
        s.convert = None;
        s.syncer = None;
    }
    if let Some(h) = syncer {
        // The periodic syncs still queued end before the writer does (the
        // files are synced above in any case).
        let _ = h.join();
    }
    if let Some(h) = converter {
        // Conversions in progress finish: their count goes in the cursor.
        let _ = h.join();
        for s in &mut segs {
            s.write_cursor();
        }
    }
}

/// A journal for the syncer: its path (for the log), a handle on it, and
/// the flag cleared once it is synced.
struct Syncing {
    path: PathBuf,
    file: File,
    done: Arc<AtomicBool>,
}

/// The syncer thread: fsyncs the journals it is handed until the writer
/// drops its queue.
fn sync_files(rx: Receiver<Syncing>) {
    for job in rx {
        if let Err(e) = job.file.sync_all() {
            tracing::warn!(path = %job.path.display(), error = %e, "fsync failed");
        }
        job.done.store(false, Ordering::Release);
    }
}

fn open_cursor(path: &Path) -> Option<File> {
    if let Some(parent) = path.parent() {
        let _ = std::fs::create_dir_all(parent);
    }
    match OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
    {
        Ok(f) => Some(f),
        Err(e) => {
            tracing::warn!(path = %path.display(), error = %e, "cursor cannot be written: a restart will scan the recording instead");
            None
        }
    }
}

fn realtime_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

impl SegmentWriter {
    fn write_cursor(&mut self) {
        let c = &mut self.cursor;
        c.version = 1;
        c.unwritten = self.unwritten.map(|g| (g.t_from, g.rows));
        let l = &self.shared.counters;
        let ld = |a: &AtomicU64| a.load(Ordering::Relaxed);
        c.counters.samples = ld(&l.samples);
        c.counters.gaps = ld(&l.gaps);
        c.counters.dropped = ld(&l.dropped);
        c.counters.parquet_files = self.base_parquet + ld(&self.shared.parquet_files);
        for (i, cause) in LossCause::ALL.iter().enumerate() {
            if *cause != LossCause::Unwritten {
                let v = ld(&l.lost[i]);
                if v > 0 {
                    c.counters.lost.insert(cause.name().into(), v);
                }
            }
        }
        for (k, a) in [
            ("duplicate", &l.duplicates),
            ("time_not_increasing", &l.time_not_increasing),
        ] {
            let v = ld(a);
            if v > 0 {
                c.counters.refused.insert(k.into(), v);
            }
        }
        if let Some(f) = &self.cursor_file {
            let bytes = c.to_bytes();
            if let Err(e) = f.write_all_at(&bytes, 0) {
                tracing::warn!(segment = %self.paths.segment, error = %e, "cursor not updated");
            }
        }
    }

    /// Queues every period before the open one that is still a journal.
    fn convert_closed_periods(&mut self) {
        let Some(tx) = &self.convert else { return };
        let open = self.cursor.period;
        for (k, files) in self.paths.periods_on_disk() {
            if open.is_none_or(|o| k >= o) {
                continue;
            }
            let j = self.paths.journal(Some(k));
            if files.contains(&j) {
                let _ = tx.send(Conversion {
                    segment: self.paths.segment.clone(),
                    journal: j,
                    parquet: self.paths.parquet(k),
                    shared: self.shared.clone(),
                    metrics: self.metrics.clone(),
                });
            }
        }
    }

    /// At the end of the stream, rows that did not reach the disk wait for
    /// no next row to carry their gap record: it is written now (open
    /// ended, `t_to` empty), so the loss is on record.
    fn settle_unwritten(&mut self) {
        if self.ended.is_some() && self.pending.is_empty() {
            if let Some(g) = self.unwritten.take() {
                tracing::warn!(segment = %self.paths.segment, rows = g.rows, "rows not written before the end of the stream: gap recorded");
                self.gaps.push(g);
                self.write_gaps();
                self.write_cursor();
            }
        }
    }

    fn acknowledge(&self) {
        let Some(p) = &self.publisher else { return };
        let mut flags = 0;
        let seq = match self.ended {
            Some(s) if self.pending.is_empty() => {
                flags |= recorded_flags::END_OF_STREAM;
                s
            }
            // While writes fail, only what is written (or counted as
            // unwritten) is acknowledged: a replay at full speed waits for
            // the held rows, which are tried again on a timer
            // ([`RETRY_INTERVAL`]), not only when a new row comes.
            _ => self.cursor.after.seq.unwrap_or(0),
        };
        if self.shared.failing.load(Ordering::Relaxed) {
            flags |= recorded_flags::WRITE_FAILING;
        }
        let r = Recorded {
            segment_id: self.segment_id,
            flags,
            seq,
            device_time_s: self.cursor.after.t.unwrap_or(f64::NAN),
            rows_total: self.cursor.counters.rows,
        };
        if let Err(e) = p.publish(r) {
            tracing::debug!(segment = %self.paths.segment, error = %e, "acknowledgement not sent");
        }
    }

    /// The periodic fsync, on the syncer's thread: the writer goes on
    /// formatting and writing (and acknowledging) meanwhile. Measured: the
    /// eight segments' syncs in a row held the writer 7 ms each (60 ms of
    /// every second at full speed), and acquisition, paced on the
    /// acknowledgements, waited with it. The stop and a rotation still sync
    /// on this thread ([`SegmentWriter::sync`]).
    fn sync_soon(&mut self) {
        if !self.dirty {
            return;
        }
        let (Some(tx), Some(j)) = (&self.syncer, &self.journal) else {
            return self.sync();
        };
        if self.syncing.load(Ordering::Acquire) {
            // The last one is still on its way: this one next second.
            return;
        }
        let file = match j.sync_handle() {
            Ok(f) => f,
            Err(e) => {
                tracing::debug!(path = %j.path().display(), error = %e, "no second handle: synced here");
                return self.sync();
            }
        };
        let job = Syncing {
            path: j.path().to_path_buf(),
            file,
            done: self.syncing.clone(),
        };
        self.syncing.store(true, Ordering::Release);
        if tx.send(job).is_err() {
            self.syncing.store(false, Ordering::Release);
            return self.sync();
        }
        self.dirty = false;
    }

    fn sync(&mut self) {
        if self.dirty {
            if let Some(j) = &self.journal {
                if let Err(e) = j.sync() {
                    tracing::warn!(path = %j.path().display(), error = %e, "fsync failed");
                }
            }
            self.dirty = false;
        }
    }

    /// The period of a row, anchoring the stream to the host clock at its
    /// first row.
    fn period(&mut self, opts: &RecordingOptions, t: f64) -> Option<i64> {
        opts.rotation.period_s()?;
        let base = match opts.clock {
            PeriodClock::Device => 0.0,
            PeriodClock::Host => *self.cursor.utc_base_s.get_or_insert(realtime_s() - t),
        };
        super::period_of(t + base, opts.rotation)
    }

    fn flush(&mut self, opts: &RecordingOptions) {
        if self.pending.is_empty() {
            return;
        }
        // Failing: the held rows wait for their retry rather than being
        // encoded again with every new row; beyond the hold the oldest are
        // unwritten at once (a full hold tried with every new batch made
        // the writer too slow for a paced stream: its queue overflowed).
        if self.retry_at.is_some_and(|t| Instant::now() < t) {
            if self.pending.len() > HOLD_ROWS {
                let spill: Vec<Row> = self
                    .pending
                    .drain(..self.pending.len() - HOLD_ROWS)
                    .collect();
                self.count_unwritten(&spill);
            }
            return;
        }
        let mut rows = std::mem::take(&mut self.pending);
        let mut start = 0;
        let mut failed = None;
        while start < rows.len() {
            let p = self.period(opts, rows[start].e.t);
            let mut end = start + 1;
            while end < rows.len() && self.period(opts, rows[end].e.t) == p {
                end += 1;
            }
            if let Err(e) = self.write_run(opts, p, &rows[start..end]) {
                failed = Some(e);
                break;
            }
            start = end;
        }
        match failed {
            None => {
                self.retry_at = None;
                rows.clear();
                self.pending = rows;
                self.shrink_buffers();
            }
            Some(e) => {
                // Everything from the failed run on is held, in order;
                // beyond the hold, the oldest are unwritten.
                rows.drain(..start);
                if rows.len() > HOLD_ROWS {
                    let spill: Vec<Row> = rows.drain(..rows.len() - HOLD_ROWS).collect();
                    self.count_unwritten(&spill);
                }
                self.write_failed(&e, rows.len());
                self.pending = rows;
                self.retry_at = Some(Instant::now() + RETRY_INTERVAL);
            }
        }
        self.acknowledge();
    }

    /// After a hold was written at once (up to [`HOLD_ROWS`] rows after a
    /// full disk), the row and CSV buffers go back to their usual size: a
    /// station running for weeks must not keep a full disk's worth of
    /// memory per segment (measured: +13-15 MB of anonymous memory in the
    /// publisher after each full disk of the week soak, kept for good).
    /// Freed blocks this large go back to the system only when they were
    /// mapped on their own: the supervisor fixes glibc's mmap threshold for
    /// its children (`GLIBC_TUNABLES`, tools/incline/src/station/supervisor.rs).
    fn shrink_buffers(&mut self) {
        if self.csv.capacity() > 2 * CSV_CAPACITY {
            self.csv = Vec::with_capacity(CSV_CAPACITY);
        }
        if self.pending.capacity() > 4 * FLUSH_ROWS {
            self.pending = Vec::with_capacity(2 * FLUSH_ROWS);
        }
    }

    /// Rows that will not be written: counted, and the gap before the next
    /// written row recorded.
    fn count_unwritten(&mut self, rows: &[Row]) {
        let Some(last) = rows.last() else { return };
        let n = rows.len() as u64;
        self.cursor.after = Mark {
            seq: Some(last.seq),
            t: self.cursor.after.t,
            ..self.cursor.after
        };
        self.cursor.before = self.cursor.after;
        *self
            .cursor
            .counters
            .lost
            .entry(LossCause::Unwritten.name().into())
            .or_default() += n;
        let g = self.unwritten.get_or_insert(GapRecord {
            t_from: self.cursor.after.t,
            t_to: None,
            rows: 0,
            cause: LossCause::Unwritten,
        });
        g.rows += n;
        let total = g.rows;
        if let Some(m) = &self.metrics {
            m.unwritten.inc_by(n);
        }
        // Once, then every minute: a long full disk spills with every batch.
        let due = self
            .last_unwritten_logged
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(60));
        if due {
            tracing::error!(segment = %self.paths.segment, rows = n, unwritten_so_far = total, "recording: rows not written (counted, marked as a gap; writing resumes when the disk takes them)");
            self.last_unwritten_logged = Some(Instant::now());
        }
        self.write_cursor();
    }

    /// A write failed: the rows are held; said once, then every minute.
    fn write_failed(&mut self, e: &std::io::Error, held: usize) {
        if let Some(m) = &self.metrics {
            m.failing.set(1);
        }
        let first = !self.shared.failing.swap(true, Ordering::Relaxed);
        let due = self
            .last_error_logged
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(60));
        if first || due {
            tracing::error!(segment = %self.paths.segment, held, hold_max = HOLD_ROWS, error = %e, "recording: write failed; rows held and tried again (beyond the hold they are counted as unwritten and marked as a gap)");
            self.last_error_logged = Some(Instant::now());
        }
    }

    /// Opens the journal of period `p` if it is not the open one (closing
    /// and retiring the old one).
    fn switch_to(&mut self, opts: &RecordingOptions, p: Option<i64>) -> std::io::Result<()> {
        if self.journal.is_some() && self.cursor.period == p {
            return Ok(());
        }
        if let Some(old) = self.journal.take() {
            if let Err(e) = old.sync() {
                tracing::warn!(path = %old.path().display(), error = %e, "fsync failed");
            }
            tracing::info!(segment = %self.paths.segment, closed = %old.path().display(), "recording rotated");
            if let (Some(tx), Some(k)) = (&self.convert, self.cursor.period) {
                let _ = tx.send(Conversion {
                    segment: self.paths.segment.clone(),
                    journal: old.path().to_path_buf(),
                    parquet: self.paths.parquet(k),
                    shared: self.shared.clone(),
                    metrics: self.metrics.clone(),
                });
            }
        }
        let path = self.paths.journal(p);
        let (j, _) = Journal::open(&path, self.paths.compression, opts.zstd_level, None)?;
        self.cursor.file = rel(&self.paths.dir, &path);
        self.cursor.period = p;
        let m = Mark {
            len: j.len(),
            ..self.cursor.after
        };
        self.cursor.before = m;
        self.cursor.after = m;
        self.journal = Some(j);
        if let (Some(keep), Some(now)) = (opts.keep_days, p) {
            self.retire(opts, now, keep);
        }
        Ok(())
    }

    /// Keeps the last `keep_days` days (the current one included) and
    /// removes the periods before them.
    fn retire(&self, opts: &RecordingOptions, now: i64, keep_days: u32) {
        let per_day = match opts.rotation {
            super::Rotation::Hour => 24,
            _ => 1,
        };
        let day_start = now.div_euclid(per_day) * per_day;
        let oldest = day_start - (i64::from(keep_days.max(1)) - 1) * per_day;
        for (k, files) in self.paths.periods_on_disk() {
            if k >= oldest {
                break;
            }
            for f in files {
                match std::fs::remove_file(&f) {
                    Ok(()) => {
                        tracing::info!(segment = %self.paths.segment, removed = %f.display(), keep_days, "retention")
                    }
                    Err(e) => {
                        tracing::warn!(path = %f.display(), error = %e, "retention: not removed")
                    }
                }
            }
        }
    }

    /// Writes one run of rows of period `p`; on failure nothing of it is
    /// in the file and the cursor is as before.
    fn write_run(
        &mut self,
        opts: &RecordingOptions,
        p: Option<i64>,
        rows: &[Row],
    ) -> std::io::Result<()> {
        let n = rows.len() as u64;
        let Some(first) = rows.first() else {
            return Ok(());
        };
        let first_t = first.e.t;
        // The marks as they are once the run's file is open: what a failed
        // append goes back to.
        let mut marks = None;
        // The CSV buffer is lent out for the run, so a plain journal writes
        // it as it is (no copy of every flush).
        let mut csv = std::mem::take(&mut self.csv);
        let result = self.append_run(opts, p, rows, &mut csv, &mut marks);
        self.csv = csv;
        match result {
            Ok(bytes) => {
                self.dirty = true;
                self.cursor.counters.rows += n;
                self.cursor.counters.bytes += bytes;
                if let Some(m) = &self.metrics {
                    m.rows.inc_by(n);
                    m.bytes.inc_by(bytes);
                    m.failing.set(0);
                }
                if self.shared.failing.swap(false, Ordering::Relaxed) {
                    tracing::info!(segment = %self.paths.segment, "recording resumed");
                }
                if let Some(mut g) = self.unwritten.take() {
                    g.t_to = Some(first_t);
                    self.gaps.push(g);
                }
                self.write_gaps();
                self.write_cursor();
                Ok(())
            }
            Err(e) => {
                // Nothing of this run is in the file (the journal cuts a
                // partial append back): the cursor goes back to before it.
                if let Some((before, after)) = marks {
                    self.cursor.before = before;
                    self.cursor.after = after;
                    self.write_cursor();
                }
                Err(e)
            }
        }
    }

    /// Formats `rows` into `csv` and appends them to the journal of
    /// period `p` (the cursor moved first; its marks before that in
    /// `marks`): the bytes written.
    fn append_run(
        &mut self,
        opts: &RecordingOptions,
        p: Option<i64>,
        rows: &[Row],
        csv: &mut Vec<u8>,
        marks: &mut Option<(Mark, Mark)>,
    ) -> std::io::Result<u64> {
        let Some(last) = rows.last() else {
            return Ok(0);
        };
        self.switch_to(opts, p)?;
        let Some(j) = &self.journal else {
            return Err(std::io::Error::other("no journal"));
        };
        csv.clear();
        if j.is_empty() {
            csv.extend_from_slice(estimate_csv::HEADER.as_bytes());
            csv.push(b'\n');
        }
        for (i, r) in rows.iter().enumerate() {
            if i == 0 && self.unwritten.is_some() {
                let mut e = r.e;
                e.flags |= flags::GAP_BEFORE;
                estimate_csv::push_row(csv, &e);
            } else {
                estimate_csv::push_row(csv, &r.e);
            }
        }
        let encoded = j.encode(csv)?;
        *marks = Some((self.cursor.before, self.cursor.after));
        self.cursor.before = self.cursor.after;
        self.cursor.after = Mark {
            len: self.cursor.before.len + encoded.len() as u64,
            seq: Some(last.seq),
            t: Some(last.e.t),
        };
        self.write_cursor();
        let Some(j) = &mut self.journal else {
            return Err(std::io::Error::other("no journal"));
        };
        j.append(&encoded)
    }

    fn write_gaps(&mut self) {
        if self.gaps.is_empty() {
            return;
        }
        let path = self.paths.gaps();
        let mut text = String::new();
        let new = std::fs::metadata(&path)
            .map(|m| m.len() == 0)
            .unwrap_or(true);
        if new {
            text.push_str(GAPS_HEADER);
            text.push('\n');
        }
        for g in &self.gaps {
            text.push_str(&g.csv_line());
        }
        match append_all(&path, text.as_bytes()) {
            Ok(()) => self.gaps.clear(),
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "gap records kept for the next write")
            }
        }
    }
}

fn append_all(path: &PathBuf, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    let mut f = OpenOptions::new().create(true).append(true).open(path)?;
    let len = f.metadata()?.len();
    if let Err(e) = f.write_all(bytes) {
        let _ = f.set_len(len);
        return Err(e);
    }
    Ok(())
}
