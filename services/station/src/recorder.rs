//! The publisher's recording: every segment's estimates into
//! `DIR/<segment>.csv`, in the format `incline estimate` writes (the shared
//! `incline_devices::estimate_csv` formatter, after converting each layout
//! `Estimate` back to the filter's exact values), so the two are
//! byte-identical for the same samples.
//!
//! Why it survives crashes: rows are flushed at least every
//! [`FLUSH_INTERVAL`]; a restarted recorder appends to the existing file
//! without a second header, first cutting a torn last line (a file that does
//! not end in `\n`), and skips the one estimate the stream's history hands it
//! again when that row is already the file's last line.
//!
//! Estimates that carry no measurement (`raw_flags::NO_DATA`, e.g. the
//! end-of-stream marker) are not rows. The recorder returns once every
//! segment has seen `raw_flags::END_OF_STREAM`, or on SIGINT/SIGTERM.
//!
//! Metrics (when given a `StationMetrics`): every recorded row is observed
//! (samples, latency per stage, the segment's gauges) under the segment's
//! sensor label; [`SeqTracker`] counts gaps and dropped samples. Latency
//! for the end-of-run report is kept in a bounded HDR histogram per segment
//! (a week-long run must not grow memory).

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use hdrhistogram::Histogram;
use incline_devices::estimate_csv;
use incline_ipc::{monotonic_ns, EstimateSubscriber, EventLoop, Flow, Station, StreamEvent};
use incline_layout::{filter_flags, raw_flags, Estimate};
use incline_telemetry::{SegmentMetrics, StationMetrics};

use crate::convert;

/// Longest time a recorded row waits in memory.
pub const FLUSH_INTERVAL: Duration = Duration::from_secs(1);

/// How often a running recorder rewrites its report
/// ([`RecorderConfig::report`]).
pub const REPORT_INTERVAL: Duration = Duration::from_secs(60);

/// Rows are also written out whenever this many bytes are buffered.
const FLUSH_BYTES: usize = 1 << 16;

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

/// Gaps and dropped samples of one segment's estimate stream, from its
/// sequence numbers and flags.
///
/// Every estimate carries its raw sample's `seq`, which acquisition
/// increments by one per sample. An estimate is a gap when its raw flags
/// carry `raw_flags::GAP_BEFORE` (the device's own counter jumped), when
/// the worker flags it `filter_flags::RESUMED_FROM_CHECKPOINT` (its first
/// estimate after a (re)start from a checkpoint), or when `seq` is not the
/// previous one plus 1. A forward jump by k also means k - 1 samples were
/// lost (e.g. published while the worker was down); a backward jump (a
/// restarted acquisition) is a gap without drops. The first estimate seen
/// has nothing to compare its `seq` with. One estimate counts one gap at
/// most.
#[derive(Debug, Default, Clone)]
pub struct SeqTracker {
    last_seq: Option<u64>,
}

impl SeqTracker {
    /// Looks at the next estimate: (is it a gap, samples dropped before it).
    pub fn next(&mut self, e: &Estimate) -> (bool, u64) {
        let mut gap = e.flags & raw_flags::GAP_BEFORE != 0
            || e.filter_flags & filter_flags::RESUMED_FROM_CHECKPOINT != 0;
        let mut dropped = 0;
        if let Some(last) = self.last_seq {
            let want = last.wrapping_add(1);
            if e.seq != want {
                gap = true;
                if e.seq > want {
                    dropped = e.seq - want;
                }
            }
        }
        self.last_seq = Some(e.seq);
        (gap, dropped)
    }
}

/// One segment's recording file.
#[derive(Debug)]
pub struct SegmentFile {
    path: PathBuf,
    file: File,
    buf: Vec<u8>,
    row: Vec<u8>,
    /// The file's last complete line (with `\n`) when the recorder resumed
    /// an existing file, until the first estimate was seen.
    resume_last_line: Option<Vec<u8>>,
    /// Rows appended by this process.
    pub rows: u64,
    /// Whether the end-of-stream marker arrived.
    pub ended: bool,
    /// worker_send - host_recv per row, ns (for the report).
    pub latency_ns: Histogram<u64>,
}

impl SegmentFile {
    /// Opens `path` for appending: a new or empty file gets the header; an
    /// existing one loses a torn last line and is continued.
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        let mut existing = Vec::new();
        file.read_to_end(&mut existing)
            .with_context(|| format!("reading {}", path.display()))?;
        let keep = match existing.iter().rposition(|&b| b == b'\n') {
            Some(i) => i + 1,
            None => 0,
        };
        if keep != existing.len() {
            file.set_len(keep as u64)
                .with_context(|| format!("cutting the torn last line of {}", path.display()))?;
        }
        file.seek(SeekFrom::Start(keep as u64))
            .with_context(|| format!("seeking in {}", path.display()))?;
        let mut buf = Vec::with_capacity(FLUSH_BYTES * 2);
        let resume_last_line = if keep == 0 {
            buf.extend_from_slice(estimate_csv::HEADER.as_bytes());
            buf.push(b'\n');
            None
        } else {
            let body = &existing[..keep - 1];
            let start = body.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
            Some(existing[start..keep].to_vec())
        };
        Ok(Self {
            path: path.to_path_buf(),
            file,
            buf,
            row: Vec::with_capacity(256),
            resume_last_line,
            rows: 0,
            ended: false,
            latency_ns: latency_histogram(),
        })
    }

    /// Records one estimate (buffered); returns whether it became a new row
    /// (not a marker without data, not the repeat of the file's last row).
    pub fn push(&mut self, e: &Estimate) -> anyhow::Result<bool> {
        if e.flags & raw_flags::END_OF_STREAM != 0 {
            self.ended = true;
        }
        if e.flags & raw_flags::NO_DATA != 0 {
            return Ok(false);
        }
        if let Some(last) = self.resume_last_line.take() {
            self.row.clear();
            estimate_csv::push_row(&mut self.row, &convert::filter_estimate(e));
            if last == self.row {
                return Ok(false);
            }
            self.buf.extend_from_slice(&self.row);
        } else {
            estimate_csv::push_row(&mut self.buf, &convert::filter_estimate(e));
        }
        self.rows += 1;
        self.latency_ns.saturating_record(
            e.worker_send_ns
                .saturating_sub(e.host_recv_ns)
                .clamp(1, LATENCY_MAX_NS),
        );
        if self.buf.len() >= FLUSH_BYTES {
            self.flush()?;
        }
        Ok(true)
    }

    /// Writes the buffered rows to the file.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        if !self.buf.is_empty() {
            self.file
                .write_all(&self.buf)
                .with_context(|| format!("writing {}", self.path.display()))?;
            self.buf.clear();
        }
        Ok(())
    }
}

/// One segment's sequence tracking and its resolved metrics.
struct SegmentLabels {
    seq: SeqTracker,
    metrics: Option<SegmentMetrics>,
}

struct RecorderState {
    files: Vec<SegmentFile>,
    labels: Vec<SegmentLabels>,
    latency: StageLatency,
    report_failing: bool,
    error: Option<anyhow::Error>,
}

impl RecorderState {
    fn on_estimate(&mut self, i: usize, e: &Estimate) -> anyhow::Result<()> {
        let recv_ns = monotonic_ns();
        let row = self.files[i].push(e)?;
        if row {
            self.latency.record(e, recv_ns);
        }
        let l = &mut self.labels[i];
        if let Some(m) = &l.metrics {
            let (gap, dropped) = l.seq.next(e);
            if gap {
                m.gaps_total.inc();
            }
            if dropped > 0 {
                m.dropped_total.inc_by(dropped);
            }
            if row {
                m.observe(e, recv_ns);
            }
        }
        Ok(())
    }
}

impl RecorderState {
    fn flush_all(&mut self) -> anyhow::Result<()> {
        for f in &mut self.files {
            f.flush()?;
        }
        Ok(())
    }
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

    /// The histograms, in the order of [`StageLatency::NAMES`].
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
            self.device_to_worker
                .saturating_record(d(e.host_recv_ns, e.worker_recv_ns));
            self.end_to_end
                .saturating_record(d(e.host_recv_ns, recv_ns));
            if e.acq_send_ns > 0 {
                self.in_acquisition
                    .saturating_record(d(e.host_recv_ns, e.acq_send_ns));
                self.acquisition_to_worker
                    .saturating_record(d(e.acq_send_ns, e.worker_recv_ns));
            }
        }
        self.in_worker
            .saturating_record(d(e.worker_recv_ns, e.worker_send_ns));
        self.worker_to_publisher
            .saturating_record(d(e.worker_send_ns, recv_ns));
    }

    /// `{"<stage>": {"samples", "p50_us", "p99_us", "p999_us", "max_us"},
    /// ...}`; quantiles of an empty stage are 0.
    pub fn to_json(&self) -> serde_json::Value {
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
    crate::replace_file(path, &text, false)
}

impl RecorderState {
    /// Rewrites the report, if one is configured. A report that cannot be
    /// written is a warning (once per run of failures), never a reason to
    /// stop recording.
    fn write_report(&mut self, cfg: &RecorderConfig) {
        let Some(path) = &cfg.report else { return };
        let v = report_json(
            cfg.segments
                .iter()
                .zip(&self.files)
                .map(|(s, f)| (s.as_str(), f.rows, f.ended)),
            &self.latency,
        );
        match write_report(path, &v) {
            Ok(()) => self.report_failing = false,
            Err(e) => {
                if !self.report_failing {
                    eprintln!("incline-publisher: report not written: {e:#}");
                }
                self.report_failing = true;
            }
        }
    }
}

/// Records until every segment ended or SIGINT/SIGTERM arrives; with
/// `metrics`, observes every estimate into them (served by the caller on a
/// thread of its own while this runs).
pub fn run(
    station: &Station,
    cfg: &RecorderConfig,
    metrics: Option<&StationMetrics>,
) -> anyhow::Result<RecorderReport> {
    incline_ipc::install_termination_handler();
    if cfg.segments.is_empty() {
        return Err(crate::config_err(anyhow::anyhow!("no segment to record")));
    }
    std::fs::create_dir_all(&cfg.dir)
        .with_context(|| format!("creating {}", cfg.dir.display()))
        .map_err(crate::config_err)?;
    let mut st = RecorderState {
        files: Vec::new(),
        labels: cfg
            .segments
            .iter()
            .map(|seg| SegmentLabels {
                seq: SeqTracker::default(),
                metrics: metrics.map(|m| m.segment(&cfg.sensor(seg), seg)),
            })
            .collect(),
        latency: StageLatency::default(),
        report_failing: false,
        error: None,
    };
    for seg in &cfg.segments {
        incline_layout::services::validate_key(incline_layout::services::Stream::Estimate, seg)
            .map_err(crate::config_err)?;
        st.files
            .push(SegmentFile::open(&cfg.dir.join(format!("{seg}.csv")))?);
    }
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
    {
        let mut lp = EventLoop::new();
        for (i, sub) in subs.iter().enumerate() {
            lp.watch(sub, None, move |st: &mut RecorderState, ev| {
                if let StreamEvent::Sample(e) = ev {
                    if let Err(err) = st.on_estimate(i, e) {
                        st.error = Some(err);
                        return Flow::Stop;
                    }
                    if st.files.iter().all(|f| f.ended) {
                        return Flow::Stop;
                    }
                }
                Flow::Continue
            });
        }
        if cfg.report.is_some() {
            lp.every(REPORT_INTERVAL, |st: &mut RecorderState| {
                st.write_report(cfg);
                Flow::Continue
            });
        }
        lp.every(FLUSH_INTERVAL, |st: &mut RecorderState| {
            match st.flush_all() {
                Ok(()) => Flow::Continue,
                Err(e) => {
                    st.error = Some(e);
                    Flow::Stop
                }
            }
        });
        lp.run(&mut st).context("recorder event loop")?;
    }
    if let Some(e) = st.error.take() {
        let _ = st.flush_all();
        return Err(e);
    }
    st.flush_all()?;
    for f in &st.files {
        f.file
            .sync_all()
            .with_context(|| format!("syncing {}", f.path.display()))?;
    }
    st.write_report(cfg);
    let elapsed_s = (monotonic_ns().saturating_sub(started)) as f64 * 1e-9;
    tracing::info!(elapsed_s, "recorder finished");
    Ok(RecorderReport {
        segments: cfg
            .segments
            .iter()
            .zip(st.files)
            .map(|(s, f)| SegmentReport {
                segment: s.clone(),
                rows: f.rows,
                ended: f.ended,
                latency_ns: f.latency_ns,
            })
            .collect(),
        latency: st.latency,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn est(t: f64, flags: u32) -> Estimate {
        Estimate {
            device_time_s: t,
            up: [1.0, 0.0, 0.0],
            flags,
            ..Estimate::default()
        }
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
    fn restart_appends_without_second_header_and_cuts_a_torn_line() {
        let dir = std::env::temp_dir().join(format!("incline-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("seg.csv");
        let _ = std::fs::remove_file(&path);
        {
            let mut f = SegmentFile::open(&path).expect("open");
            f.push(&est(0.01, 0)).expect("push");
            f.push(&est(0.02, 0)).expect("push");
            f.flush().expect("flush");
        }
        // A crash in the middle of a row.
        let mut bytes = std::fs::read(&path).expect("read");
        let good = bytes.clone();
        bytes.extend_from_slice(b"0.030000,1.2");
        std::fs::write(&path, &bytes).expect("write");
        {
            let mut f = SegmentFile::open(&path).expect("reopen");
            // The history sample repeats the last recorded row: skipped.
            f.push(&est(0.02, 0)).expect("push");
            f.push(&est(0.03, 0)).expect("push");
            f.push(&est(0.0, raw_flags::END_OF_STREAM | raw_flags::NO_DATA))
                .expect("push");
            assert!(f.ended);
            assert_eq!(f.rows, 1);
            f.flush().expect("flush");
        }
        let text = String::from_utf8(std::fs::read(&path).expect("read")).expect("utf8");
        assert!(text.starts_with(&String::from_utf8_lossy(&good).into_owned()));
        assert_eq!(text.matches("t,incl_deg").count(), 1);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4, "{text}");
        assert!(lines[3].starts_with("0.030000,"));
        assert!(text.ends_with('\n'));
        // A file torn inside the header starts over.
        std::fs::write(&path, b"t,incl").expect("write");
        let mut f = SegmentFile::open(&path).expect("open");
        f.flush().expect("flush");
        let text = std::fs::read_to_string(&path).expect("read");
        assert_eq!(text, format!("{}\n", estimate_csv::HEADER));
        std::fs::remove_dir_all(&dir).expect("clean");
    }

    #[test]
    fn latency_histogram_is_bounded_and_keeps_the_report_figures() {
        let dir = std::env::temp_dir().join(format!("incline-rec-h-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let mut f = SegmentFile::open(&dir.join("seg.csv")).expect("open");
        for k in 1..=1000u64 {
            let e = Estimate {
                host_recv_ns: 1_000,
                worker_send_ns: 1_000 + k * 1_000,
                ..est(k as f64 * 0.01, 0)
            };
            assert!(f.push(&e).expect("push"));
        }
        // A latency beyond the bounds is clamped, not an error.
        let e = Estimate {
            worker_send_ns: u64::MAX,
            ..est(10.01, 0)
        };
        f.push(&e).expect("push");
        let h = &f.latency_ns;
        assert_eq!(h.len(), 1001);
        let p50 = h.value_at_quantile(0.5);
        // 3 significant digits: within 0.1% of the 501st value.
        assert!((500_000..=501_600).contains(&p50), "{p50}");
        assert!(h.max() >= LATENCY_MAX_NS - LATENCY_MAX_NS / 1000);
        drop(f);
        std::fs::remove_dir_all(&dir).expect("clean");
    }

    #[test]
    fn seq_jumps_count_gaps_and_dropped_samples() {
        let mut t = SeqTracker::default();
        let e = |seq: u64, flags: u32, ff: u32| Estimate {
            seq,
            flags,
            filter_flags: ff,
            ..Estimate::default()
        };
        // The first estimate has nothing to compare its seq with.
        assert_eq!(t.next(&e(5, 0, 0)), (false, 0));
        assert_eq!(t.next(&e(6, 0, 0)), (false, 0));
        // A jump of 4: three lost, one gap.
        assert_eq!(t.next(&e(10, 0, 0)), (true, 3));
        assert_eq!(t.next(&e(11, raw_flags::GAP_BEFORE, 0)), (true, 0));
        // A worker restarted from its checkpoint after losing 2 samples:
        // one gap, two dropped.
        let resumed = filter_flags::RESUMED_FROM_CHECKPOINT;
        assert_eq!(t.next(&e(14, 0, resumed)), (true, 2));
        assert_eq!(t.next(&e(15, 0, resumed)), (true, 0));
        // Acquisition restarted: seq back to 0, a gap without drops.
        assert_eq!(t.next(&e(0, 0, 0)), (true, 0));
        assert_eq!(t.next(&e(1, 0, 0)), (false, 0));
    }
}
