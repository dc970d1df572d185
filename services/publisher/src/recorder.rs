//! The publisher's recording: every segment's estimates into its
//! recording (see [`crate::recording`] for the files: one per UTC day or
//! hour or one for ever, plain or zstd CSV, gap records, the cursor), in
//! the format `incline estimate` writes (the shared
//! `incline_devices::estimate_csv` formatter, after converting each layout
//! `Estimate` back to the filter's exact values), so the two are
//! byte-identical for the same samples.
//!
//! Nothing is lost silently. The event loop decides what each estimate is
//! ([`SegmentPosition::admit`]): a new row, the repeat of a recorded row (the
//! estimate stream's history hands a restarted publisher the last 1024
//! sends, which it uses to get back what its dead predecessor had not
//! written), or a row whose time is not after the last one (refused). Rows
//! missing before a row (a `seq` jump) are a gap record with their span and
//! cause, the row after them carries `GAP_BEFORE`, and every count lives in
//! the segment's cursor, so the counters continue after a restart. Rows go
//! to the writer thread ([`crate::recording::writer`]) through a bounded
//! queue; it acknowledges what is written on `incline/v4/recorded/<segment>`,
//! which full-speed replays pace on, so a dead publisher holds them back
//! instead of losing their rows.
//!
//! Estimates that carry no measurement (`raw_flags::NO_DATA`, e.g. the
//! end-of-stream marker) are not rows. With `exit_at_end` the recorder
//! returns once every segment has seen `raw_flags::END_OF_STREAM`;
//! otherwise (a station, whose /metrics must stay up) on SIGINT/SIGTERM.
//!
//! Metrics (when given a `StationMetrics`): every recorded row is observed
//! (samples, latency per stage, the segment's gauges) under the segment's
//! sensor label, plus the recording's own (rows and bytes written, rows
//! lost by cause, refused, write failures). Latency for the end-of-run
//! report is kept in a bounded HDR histogram per segment (a week-long run
//! must not grow memory).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use hdrhistogram::Histogram;
use incline_ipc::{monotonic_ns, EstimateSubscriber, EventLoop, Flow, Station, StreamEvent};
use incline_layout::{filter_flags, raw_flags, Estimate};
use incline_telemetry::{SegmentMetrics, StationMetrics};

use crate::recording::writer::{self, LoopCounters, Row, SegmentShared, ToWriter, WriterMetrics};
use crate::recording::{GapRecord, LossCause, RecordingOptions, SegmentPaths};
use incline_process::convert;

pub use crate::recording::writer::FLUSH_INTERVAL;

/// Least time between two reports of the recorder's queue overflowing
/// (each overflow is counted and marked in the recording whatever is said).
pub const BACKLOG_LOG_EVERY: Duration = Duration::from_secs(60);

/// How often a running recorder rewrites its report
/// ([`RecorderConfig::report`]).
pub const REPORT_INTERVAL: Duration = Duration::from_secs(60);

/// Everything the recorder needs, resolved.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    /// Directory of the recordings (created if missing).
    pub dir: PathBuf,
    /// Estimate stream keys (segments) to record.
    pub segments: Vec<String>,
    /// The sensor label of a segment's metrics; a segment missing here is
    /// labelled with its own name.
    pub sensor_of: BTreeMap<String, String>,
    /// Where the run's figures ([`RecorderReport::to_json`]) are written,
    /// every [`REPORT_INTERVAL`] while recording and once more at the end
    /// (through a temporary file renamed into place).
    pub report: Option<PathBuf>,
    /// How the recordings are kept (rotation, compression, retention).
    pub options: RecordingOptions,
    /// Station-wide segment numbers (for the acknowledgements; default:
    /// the segment's position).
    pub segment_ids: BTreeMap<String, u32>,
    /// Return once every segment's stream has ended (a replay); otherwise
    /// keep recording and serving until SIGINT/SIGTERM.
    pub exit_at_end: bool,
}

impl RecorderConfig {
    /// The sensor label of `segment`'s metrics.
    pub fn sensor(&self, segment: &str) -> String {
        self.sensor_of
            .get(segment)
            .cloned()
            .unwrap_or_else(|| segment.to_string())
    }
}

/// Highest latency the histograms hold, ns (60 s; larger values are
/// clamped to it).
pub const LATENCY_MAX_NS: u64 = 60_000_000_000;

/// An empty latency histogram: 1 ns..[`LATENCY_MAX_NS`], 3 significant
/// digits (about 190 kB, whatever the run's length).
pub fn latency_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, LATENCY_MAX_NS, 3).expect("valid histogram bounds")
}

/// What the event loop does with one estimate of a segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Admission {
    /// A new row; with the rows missing before it, if any, and why.
    Row {
        /// Whether the row follows a gap (flagged in the recording).
        gap: bool,
        /// Rows missing before it and their cause.
        lost: Option<(u64, LossCause)>,
    },
    /// The repeat of a recorded row (e.g. the stream's history handed to a
    /// restarted publisher).
    Duplicate,
    /// A new estimate whose time is not after the last row's: no recording
    /// ever gets a row whose `t` is not after the previous one.
    TimeNotIncreasing,
}

/// One segment's position in its recording, as the event loop sees it:
/// decides what each estimate is ([`Admission`]).
///
/// Every estimate carries its raw sample's `seq`, which acquisition
/// increments by one per sample and continues across its restarts. A row
/// whose `seq` is more than one after the last row's means rows are
/// missing: lost while a dead publisher was away (beyond what the estimate
/// stream's history gave back), lost by a dying worker (its next estimate
/// says it resumed), or lost upstream (a raw stream overflow). A `seq`
/// below the last one with a later time is a stream that started over
/// (counted as a gap, with no count of rows lost).
#[derive(Debug, Default, Clone)]
pub struct SegmentPosition {
    /// `seq` of the last row, when known.
    pub last_seq: Option<u64>,
    /// Time of the last row.
    pub last_t: Option<f64>,
    /// Whether this process has recorded a row yet.
    pub started: bool,
}

impl SegmentPosition {
    /// Decides what `e` is and, for a row, moves the position to it.
    pub fn admit(&mut self, e: &Estimate) -> Admission {
        let t = e.device_time_s;
        let later = self.last_t.is_none_or(|l| t > l);
        if let Some(ls) = self.last_seq {
            if e.seq <= ls && !later {
                return Admission::Duplicate;
            }
        }
        if !later {
            // Accounted as refused, not as lost: the next row follows it.
            if self.last_seq.is_some_and(|ls| e.seq > ls) {
                self.last_seq = Some(e.seq);
            }
            return Admission::TimeNotIncreasing;
        }
        let resumed = e.filter_flags
            & (filter_flags::RESUMED_FROM_CHECKPOINT | filter_flags::COLD_RESTART)
            != 0;
        let mut gap = e.flags & raw_flags::GAP_BEFORE != 0 || resumed;
        let mut lost = None;
        if let Some(ls) = self.last_seq {
            let want = ls.wrapping_add(1);
            if e.seq > want {
                let cause = if resumed {
                    LossCause::WorkerRestart
                } else if !self.started {
                    LossCause::PublisherRestart
                } else {
                    LossCause::Upstream
                };
                lost = Some((e.seq - want, cause));
                gap = true;
            } else if e.seq < want {
                gap = true;
            }
        }
        self.last_seq = Some(e.seq);
        self.last_t = Some(t);
        self.started = true;
        Admission::Row { gap, lost }
    }
}

/// One segment in the event loop.
struct SegmentState {
    name: String,
    position: SegmentPosition,
    shared: Arc<SegmentShared>,
    metrics: Option<SegmentMetrics>,
    lost_metrics: Option<[incline_telemetry::prometheus::IntCounter; 5]>,
    refused_metrics: Option<[incline_telemetry::prometheus::IntCounter; 2]>,
    outbox: Vec<Row>,
    /// Time of the last row (where a gap before the next one starts).
    gap_from: Option<f64>,
    /// Rows the queue had no room for since the last accepted batch.
    backlog: Option<GapRecord>,
    /// When the queue's last overflow was logged, and the overflows since
    /// (a slow disk overflows it again and again: one line a minute).
    backlog_logged: Option<(std::time::Instant, u64)>,
    /// Gaps found (rows lost upstream) that go with the next batch.
    gaps: Vec<GapRecord>,
    /// Time of the last row the writer's queue took (where a gap of rows
    /// it had no room for starts).
    shipped_t: Option<f64>,
    rows: u64,
    ended: bool,
    latency_ns: RunLengthHistogram,
}

/// What a recorder run did for one segment.
#[derive(Debug, Clone)]
pub struct SegmentReport {
    /// The segment (estimate stream key).
    pub segment: String,
    /// Rows this process appended.
    pub rows: u64,
    /// Whether the end-of-stream marker arrived.
    pub ended: bool,
    /// worker_send - host_recv per row, ns.
    pub latency_ns: Histogram<u64>,
}

/// A histogram fed one value at a time, whose equal consecutive values
/// are recorded together (`saturating_record_n`): the same counts as one
/// `saturating_record` each. The rows of a batch carry the same time
/// stamps (acquisition reads the clock once per batch at full speed, the
/// worker and the publisher once per batch too), so most of a full-speed
/// run's values repeat the one before: measured, the recorder spent about
/// a third of its CPU in seven `saturating_record` calls per row.
#[derive(Debug, Clone)]
pub struct RunLengthHistogram {
    histogram: Histogram<u64>,
    /// The value waiting to be recorded and how many times (0: none).
    run: (u64, u64),
}

impl Default for RunLengthHistogram {
    fn default() -> Self {
        Self {
            histogram: latency_histogram(),
            run: (0, 0),
        }
    }
}

impl RunLengthHistogram {
    /// Counts `value` once.
    #[inline]
    pub fn record(&mut self, value: u64) {
        let (v, n) = &mut self.run;
        if *n > 0 && *v == value {
            *n += 1;
            return;
        }
        self.settle();
        self.run = (value, 1);
    }

    /// Records the waiting run into the histogram.
    pub fn settle(&mut self) {
        let (v, n) = self.run;
        if n > 0 {
            self.histogram.saturating_record_n(v, n);
        }
        self.run = (0, 0);
    }

    /// The histogram of every value counted so far.
    pub fn into_histogram(mut self) -> Histogram<u64> {
        self.settle();
        self.histogram
    }
}

/// Latency of every recorded row of every segment, per stage, ns: the
/// figures of `incline_latency_seconds` at full resolution (HDR, 3
/// significant digits), for the end-of-run report
/// ([`StageLatency::to_json`], the file `--latency-report` writes).
#[derive(Debug, Clone)]
pub struct StageLatency {
    /// Device read (acquisition's `host_recv_ns`) -> the worker's receive.
    pub device_to_worker: Histogram<u64>,
    /// The worker's send -> the publisher's receive.
    pub worker_to_publisher: Histogram<u64>,
    /// Device read -> the publisher's receive.
    pub end_to_end: Histogram<u64>,
    /// Finer, for diagnosis: device read -> acquisition's send (decoding,
    /// conversion, loaning the shared-memory sample).
    pub in_acquisition: Histogram<u64>,
    /// Acquisition's send -> the worker's receive (the notification and
    /// the worker's wake-up).
    pub acquisition_to_worker: Histogram<u64>,
    /// The worker's receive -> its send (the filter and loaning).
    pub in_worker: Histogram<u64>,
    /// Per stage (in the order of [`StageLatency::NAMES`]), the value
    /// waiting to be recorded and how many times (0: none): the rows of a
    /// batch carry the same time stamps, so equal consecutive values are
    /// recorded together ([`RunLengthHistogram`]); [`StageLatency::settle`]
    /// records them.
    runs: [(u64, u64); 6],
}

impl Default for StageLatency {
    fn default() -> Self {
        Self {
            device_to_worker: latency_histogram(),
            worker_to_publisher: latency_histogram(),
            end_to_end: latency_histogram(),
            in_acquisition: latency_histogram(),
            acquisition_to_worker: latency_histogram(),
            in_worker: latency_histogram(),
            runs: [(0, 0); 6],
        }
    }
}

impl StageLatency {
    /// The stage names, in the order of [`StageLatency::stages`]: the
    /// three of `incline_latency_seconds`, then the finer ones.
    pub const NAMES: [&'static str; 6] = [
        "device_to_worker",
        "worker_to_publisher",
        "end_to_end",
        "in_acquisition",
        "acquisition_to_worker",
        "in_worker",
    ];

    /// The histograms, in the order of [`StageLatency::NAMES`] (what is
    /// recorded up to the last [`StageLatency::settle`]).
    pub fn stages(&self) -> [&Histogram<u64>; 6] {
        [
            &self.device_to_worker,
            &self.worker_to_publisher,
            &self.end_to_end,
            &self.in_acquisition,
            &self.acquisition_to_worker,
            &self.in_worker,
        ]
    }

    /// Records one row received at `recv_ns` (the same differences
    /// `SegmentMetrics::observe` exports). A row without a device read time
    /// (`host_recv_ns == 0`) counts for the worker's stages only.
    pub fn record(&mut self, e: &Estimate, recv_ns: u64) {
        let d = |a: u64, b: u64| b.saturating_sub(a).clamp(1, LATENCY_MAX_NS);
        if e.host_recv_ns > 0 {
            self.count(0, d(e.host_recv_ns, e.worker_recv_ns));
            self.count(2, d(e.host_recv_ns, recv_ns));
            if e.acq_send_ns > 0 {
                self.count(3, d(e.host_recv_ns, e.acq_send_ns));
                self.count(4, d(e.acq_send_ns, e.worker_recv_ns));
            }
        }
        self.count(5, d(e.worker_recv_ns, e.worker_send_ns));
        self.count(1, d(e.worker_send_ns, recv_ns));
    }

    /// Counts `value` once in stage `i` (of [`StageLatency::NAMES`]):
    /// added to the waiting run when it repeats the run's value.
    #[inline]
    fn count(&mut self, i: usize, value: u64) {
        let Some(run) = self.runs.get_mut(i) else {
            return;
        };
        if run.1 > 0 && run.0 == value {
            run.1 += 1;
            return;
        }
        let before = *run;
        *run = (value, 1);
        self.record_run(i, before);
    }

    fn record_run(&mut self, i: usize, (value, n): (u64, u64)) {
        if n == 0 {
            return;
        }
        let h = match i {
            0 => &mut self.device_to_worker,
            1 => &mut self.worker_to_publisher,
            2 => &mut self.end_to_end,
            3 => &mut self.in_acquisition,
            4 => &mut self.acquisition_to_worker,
            _ => &mut self.in_worker,
        };
        h.saturating_record_n(value, n);
    }

    /// Records the waiting runs into the histograms: afterwards they hold
    /// every value counted.
    pub fn settle(&mut self) {
        for i in 0..self.runs.len() {
            let run = std::mem::take(&mut self.runs[i]);
            self.record_run(i, run);
        }
    }

    /// `{"<stage>": {"samples", "p50_us", "p99_us", "p999_us", "max_us"},
    /// ...}`; quantiles of an empty stage are 0.
    pub fn to_json(&self) -> serde_json::Value {
        if self.runs.iter().any(|r| r.1 > 0) {
            let mut settled = self.clone();
            settled.settle();
            return settled.to_json();
        }
        let mut m = serde_json::Map::new();
        for (name, h) in Self::NAMES.iter().zip(self.stages()) {
            let us = |v: u64| if h.is_empty() { 0.0 } else { v as f64 / 1e3 };
            m.insert(
                (*name).to_string(),
                serde_json::json!({
                    "samples": h.len(),
                    "p50_us": us(h.value_at_quantile(0.5)),
                    "p99_us": us(h.value_at_quantile(0.99)),
                    "p999_us": us(h.value_at_quantile(0.999)),
                    "max_us": us(h.max()),
                }),
            );
        }
        serde_json::Value::Object(m)
    }
}

/// What a recorder run did.
#[derive(Debug, Clone)]
pub struct RecorderReport {
    /// Per segment, in the order of the config.
    pub segments: Vec<SegmentReport>,
    /// Latency per stage over every segment's rows.
    pub latency: StageLatency,
}

impl RecorderReport {
    /// The report as JSON: `{"segments": {"<segment>": {"rows", "ended"}},
    /// "stages": StageLatency::to_json}` (what `--latency-report` writes).
    pub fn to_json(&self) -> serde_json::Value {
        report_json(
            self.segments
                .iter()
                .map(|s| (s.segment.as_str(), s.rows, s.ended)),
            &self.latency,
        )
    }
}

fn report_json<'a>(
    segments: impl Iterator<Item = (&'a str, u64, bool)>,
    latency: &StageLatency,
) -> serde_json::Value {
    let mut segs = serde_json::Map::new();
    for (name, rows, ended) in segments {
        segs.insert(
            name.to_string(),
            serde_json::json!({"rows": rows, "ended": ended}),
        );
    }
    serde_json::json!({
        "segments": segs,
        "stages": latency.to_json(),
    })
}

/// Writes `value` to `path` through a temporary file beside it, so a reader
/// never sees half a report.
pub fn write_report(path: &Path, value: &serde_json::Value) -> anyhow::Result<()> {
    let text = serde_json::to_vec_pretty(value).context("formatting the report")?;
    // Not synced: it is rewritten every minute from the event loop.
    incline_process::replace_file(path, &text, false)
}

impl RecorderState {
    /// Rewrites the report, if one is configured. A report that cannot be
    /// written is a warning (once per run of failures), never a reason to
    /// stop recording.
    fn write_report(&mut self, cfg: &RecorderConfig) {
        let Some(path) = &cfg.report else { return };
        self.latency.settle();
        let v = report_json(
            self.segs.iter().map(|s| (s.name.as_str(), s.rows, s.ended)),
            &self.latency,
        );
        match write_report(path, &v) {
            Ok(()) => self.report_failing = false,
            Err(e) => {
                if !self.report_failing {
                    tracing::warn!(path = %path.display(), error = format!("{e:#}"), "latency report not written");
                }
                self.report_failing = true;
            }
        }
    }
}

/// Rows a segment collects before they are queued for the writer.
const OUTBOX_ROWS: usize = 256;

/// Room in the writer's queue, in batches of at most [`OUTBOX_ROWS`] rows:
/// more than every segment's full-speed acknowledgement window, so a replay
/// never overflows it; about 35 MB at most if a stalled disk fills it.
const QUEUE_BATCHES: usize = 1024;

/// How long a segment's estimates may be silent before its subscriber
/// connects its publishers again (and drains).
const SILENT_RECONNECT: Duration = Duration::from_millis(500);

struct RecorderState {
    segs: Vec<SegmentState>,
    tx: Option<crossbeam_channel::Sender<ToWriter>>,
    latency: StageLatency,
    report_failing: bool,
    exit_at_end: bool,
    /// The receive time of the estimates being drained, and how many more
    /// take it (one clock read per [`RECV_CLOCK_EVERY`] estimates, which
    /// arrive together in the worker's batches; read anew at each wake-up).
    recv_ns: u64,
    recv_left: u32,
}

/// Estimates of one drain that share a receive-time reading (the worker's
/// batch: `incline_layout::services::BATCH_LEN`).
const RECV_CLOCK_EVERY: u32 = incline_layout::services::BATCH_LEN as u32;

impl RecorderState {
    /// Queues `msg` for the writer without waiting; gives it back when
    /// there is no room (or no writer).
    fn send(&mut self, i: usize, msg: ToWriter) -> Result<(), ToWriter> {
        let Some(tx) = &self.tx else { return Err(msg) };
        match tx.try_send(msg) {
            Ok(()) => Ok(()),
            Err(crossbeam_channel::TrySendError::Full(m)) => Err(m),
            Err(crossbeam_channel::TrySendError::Disconnected(m)) => {
                tracing::error!(segment = %self.segs[i].name, "the recorder's writer is gone");
                Err(m)
            }
        }
    }

    /// Queues segment `i`'s collected rows with the gaps before and among
    /// them; with no room, counts the rows lost (`writer_backlog`) and
    /// keeps the gaps, and the gap of the lost rows, for the next batch
    /// that fits (its first row flagged).
    fn ship(&mut self, i: usize) {
        if self.segs[i].outbox.is_empty() {
            return;
        }
        let mut rows = std::mem::take(&mut self.segs[i].outbox);
        self.segs[i].outbox = Vec::with_capacity(OUTBOX_ROWS);
        let s = &mut self.segs[i];
        let mut gaps = std::mem::take(&mut s.gaps);
        let after_backlog = s.backlog.is_some();
        if let Some(mut g) = s.backlog {
            g.t_to = Some(rows[0].e.t);
            gaps.push(g);
        }
        let n = rows.len() as u64;
        let first_t = rows[0].e.t;
        let last_t = rows[rows.len() - 1].e.t;
        if after_backlog {
            // The first row after the rows that found no room is flagged.
            rows[0].e.flags |= incline_filter::flags::GAP_BEFORE;
        }
        s.shared.queued_rows.fetch_add(n, Ordering::Relaxed);
        let msg = ToWriter::Rows { seg: i, rows, gaps };
        match self.send(i, msg) {
            Ok(()) => {
                let s = &mut self.segs[i];
                s.backlog = None;
                s.shipped_t = Some(last_t);
            }
            Err(msg) => {
                let s = &mut self.segs[i];
                s.shared.queued_rows.fetch_sub(n, Ordering::Relaxed);
                if let ToWriter::Rows { mut gaps, .. } = msg {
                    // The backlog's own record is rebuilt, wider.
                    if after_backlog {
                        gaps.pop();
                    }
                    s.gaps = gaps;
                }
                let before = s.shipped_t;
                self.count_backlog(i, n, Some((before, first_t)));
            }
        }
    }

    fn count_backlog(&mut self, i: usize, n: u64, span: Option<(Option<f64>, f64)>) {
        let s = &mut self.segs[i];
        let k = LoopCounters::index(LossCause::WriterBacklog);
        s.shared.counters.lost[k].fetch_add(n, Ordering::Relaxed);
        if let Some(m) = &s.lost_metrics {
            m[k].inc_by(n);
        }
        let g = s.backlog.get_or_insert(GapRecord {
            t_from: span.and_then(|(b, _)| b),
            t_to: None,
            rows: 0,
            cause: LossCause::WriterBacklog,
        });
        if g.rows == 0 {
            // One line per overflow, at most one a minute per segment.
            match &mut s.backlog_logged {
                Some((at, since)) if at.elapsed() < BACKLOG_LOG_EVERY => *since += 1,
                logged => {
                    let earlier = logged.map_or(0, |(_, since)| since);
                    tracing::error!(
                        segment = %s.name,
                        overflows_since_last_report = earlier,
                        "the recorder's queue is full (disk too slow): rows are dropped, counted and marked as a gap"
                    );
                    *logged = Some((std::time::Instant::now(), 0));
                }
            }
        }
        g.rows += n;
    }

    /// At the stop: what is collected, the gaps and the rows the queue
    /// had no room for (an open gap record) go to the writer, waiting for
    /// room (it drains its queue whatever the disk does).
    fn ship_at_stop(&mut self) {
        let Some(tx) = self.tx.clone() else { return };
        for (i, s) in self.segs.iter_mut().enumerate() {
            let mut rows = std::mem::take(&mut s.outbox);
            let mut gaps = std::mem::take(&mut s.gaps);
            if let Some(mut g) = s.backlog.take() {
                g.t_to = rows.first().map(|r| r.e.t);
                if let Some(r) = rows.first_mut() {
                    r.e.flags |= incline_filter::flags::GAP_BEFORE;
                }
                gaps.push(g);
            }
            if rows.is_empty() && gaps.is_empty() {
                continue;
            }
            s.shared
                .queued_rows
                .fetch_add(rows.len() as u64, Ordering::Relaxed);
            if tx.send(ToWriter::Rows { seg: i, rows, gaps }).is_err() {
                tracing::error!(segment = %s.name, "the recorder's writer is gone");
            }
        }
    }

    fn ship_all(&mut self) {
        for i in 0..self.segs.len() {
            self.ship(i);
        }
    }

    fn on_estimate(&mut self, i: usize, e: &Estimate) {
        if self.recv_left == 0 {
            self.recv_ns = monotonic_ns();
            self.recv_left = RECV_CLOCK_EVERY;
        }
        self.recv_left -= 1;
        let recv_ns = self.recv_ns;
        if e.flags & raw_flags::END_OF_STREAM != 0 {
            self.segs[i].ended = true;
        }
        if e.flags & raw_flags::NO_DATA != 0 {
            if e.flags & raw_flags::END_OF_STREAM != 0 {
                self.ship(i);
                // Rows lost to a full queue up to the end: an open gap.
                let s = &mut self.segs[i];
                let mut gaps = std::mem::take(&mut s.gaps);
                gaps.extend(s.backlog.take());
                // The end waits for room: it is sent once, and the
                // writer drains its queue whatever the disk does.
                if let Some(tx) = &self.tx {
                    if tx
                        .send(ToWriter::End {
                            seg: i,
                            seq: e.seq,
                            gaps,
                        })
                        .is_err()
                    {
                        tracing::error!(segment = %self.segs[i].name, "the recorder's writer is gone");
                    }
                }
            }
            return;
        }
        let s = &mut self.segs[i];
        let verdict = s.position.admit(e);
        let (gap, lost) = match verdict {
            Admission::Duplicate | Admission::TimeNotIncreasing => {
                let (k, a) = if verdict == Admission::Duplicate {
                    (0, &s.shared.counters.duplicates)
                } else {
                    (1, &s.shared.counters.time_not_increasing)
                };
                a.fetch_add(1, Ordering::Relaxed);
                if let Some(m) = &s.refused_metrics {
                    m[k].inc();
                }
                return;
            }
            Admission::Row { gap, lost } => (gap, lost),
        };
        // `incline_samples_total` counts rows: it continues from here.
        s.shared.counters.samples.fetch_add(1, Ordering::Relaxed);
        let mut fe = convert::filter_estimate(e);
        if gap {
            s.shared.counters.gaps.fetch_add(1, Ordering::Relaxed);
            if let Some(m) = &s.metrics {
                m.gaps_total.inc();
            }
        }
        if let Some((n, cause)) = lost {
            fe.flags |= incline_filter::flags::GAP_BEFORE;
            s.shared.counters.dropped.fetch_add(n, Ordering::Relaxed);
            let k = LoopCounters::index(cause);
            s.shared.counters.lost[k].fetch_add(n, Ordering::Relaxed);
            if let Some(m) = &s.metrics {
                m.dropped_total.inc_by(n);
            }
            if let Some(m) = &s.lost_metrics {
                m[k].inc_by(n);
            }
            tracing::warn!(segment = %s.name, rows = n, cause = cause.name(), t = e.device_time_s, "rows missing before this one: marked as a gap");
            let g = GapRecord {
                t_from: s.gap_from,
                t_to: Some(e.device_time_s),
                rows: n,
                cause,
            };
            // With the row after it (the next batch), so the record and
            // the rows go to the writer together or not at all.
            self.ship(i);
            self.segs[i].gaps.push(g);
        }
        let s = &mut self.segs[i];
        s.gap_from = Some(e.device_time_s);
        s.rows += 1;
        s.latency_ns.record(
            e.worker_send_ns
                .saturating_sub(e.host_recv_ns)
                .clamp(1, LATENCY_MAX_NS),
        );
        if let Some(m) = &s.metrics {
            m.observe(e, recv_ns);
        }
        s.outbox.push(Row { seq: e.seq, e: fe });
        self.latency.record(e, recv_ns);
        if self.segs[i].outbox.len() >= OUTBOX_ROWS {
            self.ship(i);
        }
    }
}

/// Records until every segment ended (when `exit_at_end`) or
/// SIGINT/SIGTERM arrives; with `metrics`, observes every estimate into
/// them (served by the caller on a thread of its own while this runs).
pub fn run(
    station: &Station,
    cfg: &RecorderConfig,
    metrics: Option<&StationMetrics>,
) -> anyhow::Result<RecorderReport> {
    incline_ipc::install_termination_handler();
    if cfg.segments.is_empty() {
        return Err(incline_process::config_err(anyhow::anyhow!(
            "no segment to record"
        )));
    }
    std::fs::create_dir_all(&cfg.dir)
        .with_context(|| format!("creating {}", cfg.dir.display()))
        .map_err(incline_process::config_err)?;
    probe_writable(&cfg.dir).map_err(incline_process::config_err)?;
    let opts = &cfg.options;
    let mut starts = Vec::new();
    let mut segs = Vec::new();
    for (i, seg) in cfg.segments.iter().enumerate() {
        incline_layout::services::validate_key(incline_layout::services::Stream::Estimate, seg)
            .map_err(incline_process::config_err)?;
        let paths = SegmentPaths {
            dir: cfg.dir.clone(),
            segment: seg.clone(),
            rotation: opts.rotation,
            compression: opts.compression,
        };
        let (cursor, journal, resume) = writer::restore(&paths, opts)?;
        if resume.t.is_some() {
            tracing::info!(segment = %seg, last_t = resume.t, last_seq = resume.seq, rows = cursor.counters.rows, "continuing the recording");
        }
        let shared = Arc::new(SegmentShared {
            counters: LoopCounters::from_cursor(&cursor),
            ..Default::default()
        });
        let seg_metrics = metrics.map(|m| m.segment(&cfg.sensor(seg), seg));
        // Counters continue where the last publisher left them.
        if let Some(m) = &seg_metrics {
            m.samples_total.inc_by(cursor.counters.samples);
            m.gaps_total.inc_by(cursor.counters.gaps);
            m.dropped_total.inc_by(cursor.counters.dropped);
        }
        let lost_metrics = metrics.map(|m| {
            LossCause::ALL.map(|c| {
                let k = m
                    .recording
                    .rows_lost_total
                    .with_label_values(&[seg.as_str(), c.name()]);
                k.inc_by(cursor.counters.lost.get(c.name()).copied().unwrap_or(0));
                k
            })
        });
        let refused_metrics = metrics.map(|m| {
            ["duplicate", "time_not_increasing"].map(|r| {
                let k = m
                    .recording
                    .rows_refused_total
                    .with_label_values(&[seg.as_str(), r]);
                k.inc_by(cursor.counters.refused.get(r).copied().unwrap_or(0));
                k
            })
        });
        let writer_metrics = metrics.map(|m| {
            let r = &m.recording;
            let w = WriterMetrics {
                rows: r.rows_total.with_label_values(&[seg.as_str()]),
                bytes: r.bytes_total.with_label_values(&[seg.as_str()]),
                unwritten: r
                    .rows_lost_total
                    .with_label_values(&[seg.as_str(), LossCause::Unwritten.name()]),
                failing: r.write_failing.with_label_values(&[seg.as_str()]),
                parquet: r.parquet_files_total.with_label_values(&[seg.as_str()]),
            };
            w.rows.inc_by(cursor.counters.rows);
            w.bytes.inc_by(cursor.counters.bytes);
            w.parquet.inc_by(cursor.counters.parquet_files);
            w
        });
        segs.push(SegmentState {
            name: seg.clone(),
            position: SegmentPosition {
                last_seq: resume.seq,
                last_t: resume.t,
                started: false,
            },
            gap_from: resume.t,
            shared: shared.clone(),
            metrics: seg_metrics,
            lost_metrics,
            refused_metrics,
            outbox: Vec::with_capacity(OUTBOX_ROWS),
            backlog: None,
            backlog_logged: None,
            gaps: Vec::new(),
            shipped_t: resume.t,
            rows: 0,
            ended: false,
            latency_ns: RunLengthHistogram::default(),
        });
        starts.push(writer::SegmentStart {
            paths,
            segment_id: cfg.segment_ids.get(seg).copied().unwrap_or(i as u32),
            cursor,
            journal,
            shared,
            metrics: writer_metrics,
        });
    }
    let (tx, rx) = crossbeam_channel::bounded(QUEUE_BATCHES);
    let writer_station = Some(station.clone());
    let writer_opts = opts.clone();
    let writer = std::thread::Builder::new()
        .name("recorder-writer".into())
        .spawn(move || writer::run(writer_station, writer_opts, starts, rx))
        .context("starting the recorder's writer thread")?;
    let mut st = RecorderState {
        segs,
        tx: Some(tx),
        latency: StageLatency::default(),
        report_failing: false,
        exit_at_end: cfg.exit_at_end,
        recv_ns: 0,
        recv_left: 0,
    };
    let node = station
        .create_node("publisher/recorder")
        .context("creating the recorder's node")?;
    let mut subs = Vec::new();
    for seg in &cfg.segments {
        subs.push(EstimateSubscriber::open(&node, seg).map_err(|e| {
            anyhow::Error::new(e).context(format!("estimate subscriber for {seg:?}"))
        })?);
    }
    let started = monotonic_ns();
    let result = {
        let mut lp = EventLoop::new();
        for (i, sub) in subs.iter().enumerate() {
            // A deadline: a segment that goes silent is drained and its
            // publishers connected again every half second (a worker
            // restarted while its killed predecessor was not yet cleaned
            // up was seen never to reach this subscriber otherwise).
            lp.watch(
                sub,
                Some(SILENT_RECONNECT),
                move |st: &mut RecorderState, ev| {
                    if let StreamEvent::Sample(e) = ev {
                        st.on_estimate(i, e);
                        if st.exit_at_end && st.segs.iter().all(|s| s.ended) {
                            return Flow::Stop;
                        }
                    }
                    Flow::Continue
                },
            );
        }
        lp.after_each_wake(|st: &mut RecorderState| {
            st.recv_left = 0;
            st.ship_all();
            Flow::Continue
        });
        if cfg.report.is_some() {
            lp.every(REPORT_INTERVAL, |st: &mut RecorderState| {
                st.write_report(cfg);
                Flow::Continue
            });
        }
        lp.run(&mut st).context("recorder event loop")
    };
    st.ship_all();
    st.ship_at_stop();
    // Closing the queue lets the writer write what is left and sync.
    st.tx = None;
    if writer.join().is_err() {
        anyhow::bail!("the recorder's writer thread panicked");
    }
    result?;
    st.write_report(cfg);
    st.latency.settle();
    let elapsed_s = (monotonic_ns().saturating_sub(started)) as f64 * 1e-9;
    tracing::info!(elapsed_s, "recorder finished");
    Ok(RecorderReport {
        segments: st
            .segs
            .into_iter()
            .map(|s| SegmentReport {
                segment: s.name,
                rows: s.rows,
                ended: s.ended,
                latency_ns: s.latency_ns.into_histogram(),
            })
            .collect(),
        latency: st.latency,
    })
}

/// A record dir the publisher cannot write to is a configuration error,
/// said at once (not after the first row).
fn probe_writable(dir: &Path) -> anyhow::Result<()> {
    let probe = dir.join(format!(".incline-probe-{}", std::process::id()));
    std::fs::write(&probe, b"")
        .with_context(|| format!("record dir {} is not writable", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_length_recording_counts_what_one_record_per_value_counts() {
        // Batches of equal time stamps, runs cut by a change of value, by
        // rows without a device time and by settling in the middle.
        let mut plain: Vec<Histogram<u64>> = (0..6).map(|_| latency_histogram()).collect();
        let mut seg_plain = latency_histogram();
        let mut l = StageLatency::default();
        let mut seg = RunLengthHistogram::default();
        let mut x: u64 = 12345;
        for i in 0..5_000u64 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let batch = i / (1 + (x >> 60));
            let e = Estimate {
                host_recv_ns: if i % 97 == 0 { 0 } else { 1_000 + batch * 7 },
                acq_send_ns: if i % 13 == 0 { 0 } else { 1_500 + batch * 11 },
                worker_recv_ns: 3_000 + batch * 13,
                worker_send_ns: 5_000 + batch * 17 + (x >> 62),
                ..Estimate::default()
            };
            let recv = 9_000 + (batch / 2) * 19;
            l.record(&e, recv);
            let d = |a: u64, b: u64| b.saturating_sub(a).clamp(1, LATENCY_MAX_NS);
            if e.host_recv_ns > 0 {
                plain[0].saturating_record(d(e.host_recv_ns, e.worker_recv_ns));
                plain[2].saturating_record(d(e.host_recv_ns, recv));
                if e.acq_send_ns > 0 {
                    plain[3].saturating_record(d(e.host_recv_ns, e.acq_send_ns));
                    plain[4].saturating_record(d(e.acq_send_ns, e.worker_recv_ns));
                }
            }
            plain[5].saturating_record(d(e.worker_recv_ns, e.worker_send_ns));
            plain[1].saturating_record(d(e.worker_send_ns, recv));
            let v = d(e.host_recv_ns, e.worker_send_ns);
            seg.record(v);
            seg_plain.saturating_record(v);
            if i == 2_500 {
                // A report in the middle (the minutely one).
                let _ = l.to_json();
                l.settle();
                seg.settle();
            }
        }
        let json = l.to_json();
        l.settle();
        assert_eq!(json, l.to_json());
        for (i, h) in l.stages().iter().enumerate() {
            assert_eq!(h.len(), plain[i].len(), "{}", StageLatency::NAMES[i]);
            assert!(**h == plain[i], "{}", StageLatency::NAMES[i]);
        }
        let seg = seg.into_histogram();
        assert_eq!(seg.len(), 5_000);
        assert!(seg == seg_plain);
    }

    #[test]
    fn stage_latency_times_each_stage_and_reports_in_microseconds() {
        let mut l = StageLatency::default();
        let e = Estimate {
            host_recv_ns: 1_000,
            acq_send_ns: 1_500,
            worker_recv_ns: 3_000,
            worker_send_ns: 5_000,
            ..Estimate::default()
        };
        l.record(&e, 9_000);
        // No device read time: only the worker -> publisher stage.
        l.record(
            &Estimate {
                host_recv_ns: 0,
                ..e
            },
            6_000,
        );
        let j = l.to_json();
        assert_eq!(j["device_to_worker"]["samples"], 1);
        assert_eq!(j["end_to_end"]["samples"], 1);
        assert_eq!(j["worker_to_publisher"]["samples"], 2);
        let close = |v: &serde_json::Value, want: f64| {
            let got = v.as_f64().expect("number");
            assert!((got - want).abs() <= want * 1e-3, "{got} vs {want}");
        };
        close(&j["device_to_worker"]["p50_us"], 2.0);
        close(&j["end_to_end"]["max_us"], 8.0);
        close(&j["worker_to_publisher"]["max_us"], 4.0);
        close(&j["worker_to_publisher"]["p50_us"], 1.0);
        close(&j["in_acquisition"]["max_us"], 0.5);
        close(&j["acquisition_to_worker"]["max_us"], 1.5);
        close(&j["in_worker"]["max_us"], 2.0);
        assert_eq!(j["in_worker"]["samples"], 2);
        // An empty stage reports zeros, not a panic.
        let empty = StageLatency::default().to_json();
        assert_eq!(empty["end_to_end"]["samples"], 0);
        assert_eq!(empty["end_to_end"]["p99_us"], 0.0);
    }

    #[test]
    fn report_is_replaced_whole_and_leaves_no_temporary_file() {
        let dir = std::env::temp_dir().join(format!("incline-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("latency.json");
        let mut l = StageLatency::default();
        l.record(
            &Estimate {
                host_recv_ns: 10,
                worker_recv_ns: 20,
                worker_send_ns: 30,
                ..Estimate::default()
            },
            40,
        );
        for rows in [1u64, 2] {
            let v = report_json([("trunk", rows, rows == 2)].into_iter(), &l);
            write_report(&path, &v).expect("write");
            let back: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
            assert_eq!(back["segments"]["trunk"]["rows"], rows);
            assert_eq!(back["stages"]["end_to_end"]["samples"], 1);
        }
        let names: Vec<_> = std::fs::read_dir(&dir)
            .expect("list")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("latency.json")]);
        // Unwritable place: an error, not a panic.
        assert!(write_report(&dir.join("missing/x.json"), &serde_json::json!({})).is_err());
        std::fs::remove_dir_all(&dir).expect("clean");
    }

    #[test]
    fn admission_finds_gaps_losses_and_repeats() {
        let mut p = SegmentPosition::default();
        let e = |seq: u64, t: f64, flags: u32, ff: u32| Estimate {
            seq,
            device_time_s: t,
            flags,
            filter_flags: ff,
            ..Estimate::default()
        };
        let row = |gap, lost| Admission::Row { gap, lost };
        // The first estimate has nothing to compare with.
        assert_eq!(p.admit(&e(5, 0.05, 0, 0)), row(false, None));
        assert_eq!(p.admit(&e(6, 0.06, 0, 0)), row(false, None));
        // A jump of 4: three rows lost upstream.
        assert_eq!(
            p.admit(&e(10, 0.10, 0, 0)),
            row(true, Some((3, LossCause::Upstream)))
        );
        // A device gap: flagged, nothing lost between acquisition and here.
        assert_eq!(
            p.admit(&e(11, 0.2, raw_flags::GAP_BEFORE, 0)),
            row(true, None)
        );
        // A worker that resumed after losing 2 samples.
        let resumed = filter_flags::RESUMED_FROM_CHECKPOINT;
        assert_eq!(
            p.admit(&e(14, 0.23, 0, resumed)),
            row(true, Some((2, LossCause::WorkerRestart)))
        );
        // The history's repeats of recorded rows.
        assert_eq!(p.admit(&e(14, 0.23, 0, 0)), Admission::Duplicate);
        assert_eq!(p.admit(&e(12, 0.21, 0, 0)), Admission::Duplicate);
        // A new sample whose time is not after the last row's.
        assert_eq!(p.admit(&e(15, 0.23, 0, 0)), Admission::TimeNotIncreasing);
        // The refused sample is accounted as refused, not also as lost.
        assert_eq!(p.admit(&e(16, 0.25, 0, 0)), row(false, None));
        // A stream that started over (seq back, time on): a gap, no count.
        assert_eq!(p.admit(&e(0, 0.30, 0, 0)), row(true, None));
        assert_eq!(p.admit(&e(1, 0.31, 0, 0)), row(false, None));
        // A restarted publisher: the first row it records after a jump
        // blames the restart.
        let mut q = SegmentPosition {
            last_seq: Some(100),
            last_t: Some(1.0),
            started: false,
        };
        assert_eq!(q.admit(&e(100, 1.0, 0, 0)), Admission::Duplicate);
        assert_eq!(
            q.admit(&e(105, 1.05, 0, 0)),
            row(true, Some((4, LossCause::PublisherRestart)))
        );
    }
}
