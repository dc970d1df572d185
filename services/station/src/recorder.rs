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

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use incline_devices::estimate_csv;
use incline_ipc::{monotonic_ns, EstimateSubscriber, EventLoop, Flow, Station, StreamEvent};
use incline_layout::{raw_flags, Estimate};

use crate::convert;

/// Longest time a recorded row waits in memory.
pub const FLUSH_INTERVAL: Duration = Duration::from_secs(1);

/// Rows are also written out whenever this many bytes are buffered.
const FLUSH_BYTES: usize = 1 << 16;

/// Everything the recorder needs, resolved.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    /// Directory of the recordings (created if missing).
    pub dir: PathBuf,
    /// Estimate stream keys (segments) to record.
    pub segments: Vec<String>,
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
    pub latency_ns: Vec<u64>,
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
            latency_ns: Vec::new(),
        })
    }

    /// Records one estimate (buffered).
    pub fn push(&mut self, e: &Estimate) -> anyhow::Result<()> {
        if e.flags & raw_flags::END_OF_STREAM != 0 {
            self.ended = true;
        }
        if e.flags & raw_flags::NO_DATA != 0 {
            return Ok(());
        }
        self.row.clear();
        estimate_csv::push_row(&mut self.row, &convert::filter_estimate(e));
        if let Some(last) = self.resume_last_line.take() {
            if last == self.row {
                return Ok(());
            }
        }
        self.buf.extend_from_slice(&self.row);
        self.rows += 1;
        self.latency_ns
            .push(e.worker_send_ns.saturating_sub(e.host_recv_ns));
        if self.buf.len() >= FLUSH_BYTES {
            self.flush()?;
        }
        Ok(())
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

struct RecorderState {
    files: Vec<SegmentFile>,
    error: Option<anyhow::Error>,
}

impl RecorderState {
    fn flush_all(&mut self) -> anyhow::Result<()> {
        for f in &mut self.files {
            f.flush()?;
        }
        Ok(())
    }
}

/// What a recorder run did, per segment: (segment, rows, ended, latency
/// samples in ns).
pub type RecorderReport = Vec<(String, u64, bool, Vec<u64>)>;

/// Records until every segment ended or SIGINT/SIGTERM arrives.
pub fn run(station: &Station, cfg: &RecorderConfig) -> anyhow::Result<RecorderReport> {
    incline_ipc::install_termination_handler();
    if cfg.segments.is_empty() {
        return Err(crate::config_err(anyhow::anyhow!("no segment to record")));
    }
    std::fs::create_dir_all(&cfg.dir)
        .with_context(|| format!("creating {}", cfg.dir.display()))
        .map_err(crate::config_err)?;
    let mut st = RecorderState {
        files: Vec::new(),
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
                    if let Err(err) = st.files[i].push(e) {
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
    let elapsed_s = (monotonic_ns().saturating_sub(started)) as f64 * 1e-9;
    tracing::info!(elapsed_s, "recorder finished");
    Ok(cfg
        .segments
        .iter()
        .zip(st.files)
        .map(|(s, f)| (s.clone(), f.rows, f.ended, f.latency_ns))
        .collect())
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
}
