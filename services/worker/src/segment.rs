//! One segment's worker: raw samples of its sensor in, one estimate per
//! sample out, through the same `incline_filter::Kalman` that `incline
//! estimate` runs offline.
//!
//! Why a process of its own per segment: a filter stuck on bad data or a
//! crash stops one segment, not the station. Calibration (the filter state)
//! is checkpointed every [`CHECKPOINT_INTERVAL_S`] of data, at end of stream
//! and on SIGINT/SIGTERM, and resumed on start.
//!
//! An end-of-stream marker (`raw_flags::END_OF_STREAM | NO_DATA`) is not fed
//! to the filter: the worker publishes an estimate that repeats the last
//! state with `filter_flags::NO_UPDATE` and the marker's flags, so the stream
//! end reaches the publisher, and keeps running until it is stopped.
//!
//! After a restart: from a checkpoint, the first estimate carries
//! `filter_flags::RESUMED_FROM_CHECKPOINT`; without one (killed before its
//! first checkpoint), the first estimate of a stream that had samples
//! before it (`seq` > 0) is marked a cold restart
//! (`filter_flags::COLD_RESTART`, and the filter's gap-before bit, so the
//! recording shows the gap); at the stream's first sample (`seq` 0) it is
//! a fresh start instead (`filter_flags::FRESH_START`). A raw sample sent again (a restarted or
//! resumed acquisition) is dropped and counted ([`is_resend`]); the last
//! processed `seq` is kept in the checkpoint for that.
//!
//! At its start a worker asks its acquisition for the samples after its
//! checkpoint (`incline_layout::Resume`, seq 0 without one): acquisition
//! keeps its last samples and sends them again, so a replaced worker
//! filters exactly what its predecessor would have, and nothing is lost.
//! Until they come (at most [`REWIND_WAIT`]), newer samples are held back,
//! not filtered: filtering one would put a gap before the ones asked for.
//!
//! A checkpoint is written only once the publisher has recorded the rows it
//! covers ([`checkpoint::Held`], the segment's `Recorded` stream): if the
//! publisher dies with the worker (a supervisor killed), the successor
//! resumes no later than the recording ends, and nothing falls between
//! them. Resumed behind the recording, the worker publishes again rows
//! the recording has; the recorder refuses them as duplicates (counted in
//! `incline_rows_refused_total{reason="duplicate"}`).

use std::path::PathBuf;

use incline_process::save_thread::SaveThread;
use std::time::Duration;

use anyhow::Context;
use incline_filter::calibration::{CalibratedKalman, CalibrationModel};
use incline_filter::{Kalman, Params};
use incline_ipc::{
    monotonic_ns, EstimatePublisher, EventLoop, Flow, LoopExit, RawSubscriber, RecordedSubscriber,
    ResumePublisher, Station, StreamEvent,
};
use incline_layout::{filter_flags, raw_flags, resume_flags, Estimate, RawSample, Resume};

use incline_process::checkpoint::{
    self, CalibrationFile, Checkpoint, SensorCalibration, CALIBRATION_FILE_VERSION,
    CHECKPOINT_VERSION,
};
use incline_process::config_err;
use incline_process::convert;
use incline_process::device_file;

/// Estimates sent per notification at most, within a burst.
const NOTIFY_EVERY: usize = 256;

/// Estimates held back at most before they are sent as one batch (the
/// stream's batch length): within one wake-up, estimates go out in batches;
/// at the end of every wake-up whatever is pending goes out, so a paced
/// stream's estimate leaves as soon as its sample is filtered.
const SEND_BATCH: usize = incline_layout::services::BATCH_LEN;

/// Seconds of data (device time) between two checkpoints.
pub const CHECKPOINT_INTERVAL_S: f64 = 60.0;

/// A silent sensor is reported after this long without a sample (and its
/// estimate subscribers connected again every such period of silence).
pub const SILENCE_DEADLINE: Duration = Duration::from_secs(5);

/// A sensor silent for long is reported again after twice the silence of
/// the last report, at most this far apart (an unplugged sensor is said
/// at 5, 10, 20, 40 s ... and then every 10 minutes, not every 5 s).
pub const SILENCE_REPORT_MAX: Duration = Duration::from_secs(600);

/// How often the worker wakes without samples (to notice silence, and the
/// end of a wait for resent samples).
const TICK: Duration = Duration::from_millis(250);

/// How long a starting worker holds newer samples back while it waits for
/// the ones it asked for (an acquisition that cannot send them again, or
/// has none of them, does not answer: then the held samples are filtered,
/// after the gap).
pub const REWIND_WAIT: Duration = Duration::from_secs(1);

/// How long estimates may reach no subscriber while the stream's service
/// lists one before it is said: seen after a worker restart, when the
/// publisher's subscriber had not connected to the new port (iceoryx2
/// 0.10; the recording stopped). The publisher connects a silent segment
/// again every half second; the worker tries too, with every send.
pub const UNCONNECTED_WARN: Duration = Duration::from_secs(2);

/// Connection attempts from a worker whose estimates reach nobody, at most
/// this often (a paced worker sends thousands of times a second).
const RECONNECT_EVERY: Duration = Duration::from_millis(100);

/// How long a stopping worker waits for the publisher to record its last
/// estimates before it writes its last checkpoint (a stop in data-flow
/// order takes milliseconds; a publisher stopping at the same moment never
/// answers, and the newest checkpoint already recorded is kept).
pub const STOP_RECORDED_WAIT: Duration = Duration::from_millis(500);

/// How often a calibrating worker writes its sensor's calibration file
/// (`state_dir/calibration/<device>.json`, read by the publisher for
/// /metrics) while windows close: wall-clock time, so a replay at full
/// speed writes it no more often than a live sensor.
pub const CALIBRATION_WRITE_EVERY: Duration = Duration::from_secs(10);

/// Samples held back at most while waiting (3.4 MB); more, and the wait
/// ends.
const HOLD_MAX: usize = 1 << 15;

/// A starting worker's wait for the samples it asked for.
#[derive(Debug)]
struct RewindGate {
    /// The first seq asked for.
    want: u64,
    since: std::time::Instant,
    /// Newer samples that came first, in order.
    held: Vec<RawSample>,
}

/// What the gate does with a sample.
#[derive(Debug, PartialEq)]
enum GateStep {
    /// Hold it back (still waiting).
    Hold,
    /// The wait is over: filter these (held ones, then the sample), in
    /// order.
    Open(Vec<RawSample>),
}

impl RewindGate {
    /// A sample while waiting: the one asked for (or older: a resend)
    /// first opens the gate; one at or before the oldest held means the
    /// acquisition went back (the held ones will come again: dropped);
    /// anything else is held, until the wait or the room runs out.
    fn step(&mut self, s: &RawSample) -> GateStep {
        let rewound = match self.held.first() {
            None => s.seq <= self.want,
            Some(h) => s.seq <= h.seq,
        };
        if rewound {
            self.held.clear();
            return GateStep::Open(vec![*s]);
        }
        self.held.push(*s);
        if self.held.len() >= HOLD_MAX || self.since.elapsed() >= REWIND_WAIT {
            return GateStep::Open(std::mem::take(&mut self.held));
        }
        GateStep::Hold
    }

    /// Without a sample: the held ones once the wait is over.
    fn expire(&mut self) -> Option<Vec<RawSample>> {
        (self.since.elapsed() >= REWIND_WAIT).then(|| std::mem::take(&mut self.held))
    }
}

/// How far behind the last processed `seq` a raw sample may be and still be
/// taken for a resend (see [`is_resend`]): more than acquisition ever has in
/// flight (`incline_acquire::ACK_WINDOW`) or replays after a restart (a
/// resumable source's position is at most
/// `incline_acquire::position::POSITION_EVERY_SAMPLES` behind what it published).
pub const RESEND_WINDOW: u64 = 1 << 16;

/// Whether raw sample `s` is a resend of what the worker has already
/// filtered (last processed data sample: `last_seq`, device time
/// `last_t`), to be dropped and counted rather than filtered twice.
///
/// The rule: a sample is a resend when its `seq` is not after the last one
/// *and* its time is not after the last one *and* it is at most
/// [`RESEND_WINDOW`] behind. So a restarted or resumed acquisition that
/// sends a few samples again loses nothing and duplicates nothing; a fresh
/// acquisition whose `seq` starts again at 0 on a continuous time line
/// (time after the last) is new data; and a sequence far behind the last
/// one (a fresh replay of a long recording) is a new sequence, never
/// dropped wholesale. Markers without data (end of stream) are never
/// resends: the end of a stream must get through.
pub fn is_resend(s: &RawSample, last_seq: Option<u64>, last_t: Option<f64>) -> bool {
    if s.has(raw_flags::NO_DATA) {
        return false;
    }
    let (Some(seq), Some(t)) = (last_seq, last_t) else {
        return false;
    };
    // A NaN time is not after anything.
    let after = s.device_time_s.partial_cmp(&t) == Some(std::cmp::Ordering::Greater);
    s.seq <= seq && seq - s.seq < RESEND_WINDOW && !after
}

/// Everything a worker needs, resolved.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// Key of the raw stream to filter (`incline/v4/raw/<sensor>`).
    pub sensor: String,
    /// Key of the estimate stream to publish (`incline/v4/estimate/<segment>`).
    pub segment: String,
    /// Station-wide segment number, copied into every estimate.
    pub segment_id: u32,
    /// The filter's sample rate, Hz.
    pub rate_hz: f64,
    /// Filter parameters.
    pub params: Params,
    /// Where the calibration checkpoint lives, if anywhere.
    pub checkpoint: Option<PathBuf>,
    /// Whether an incline publisher records the segment: checkpoints wait
    /// for its progress ([`checkpoint::Held`]). Without one they are
    /// written when made.
    pub recorded: bool,
    /// Online gain, offset and temperature calibration (off: `None`, and
    /// the estimates are the plain filter's).
    pub calibration: Option<CalibrationConfig>,
}

/// A worker's online calibration ([`incline_filter::calibration`]): the
/// filter is fed calibrated acceleration, as `incline estimate
/// --calibrate` does.
#[derive(Debug, Clone)]
pub struct CalibrationConfig {
    /// Its settings.
    pub model: CalibrationModel,
    /// The physical sensor (device id or serial, else the sensor's name):
    /// its calibration follows it from segment to segment and day to day.
    pub device: String,
    /// The sensor's calibration file ([`CalibrationFile`]), if kept.
    pub file: Option<PathBuf>,
    /// The sensor's device file ([`device_file`], written by its live
    /// acquisition): the device it names for a sample is the one
    /// calibrated from that sample on (its identifier's calibration file
    /// beside `file`); `device` and `file` stand for a device that says
    /// no identifier. The worker follows it at each sample flagged
    /// [`raw_flags::DEVICE_NOTED`] and at its first sample.
    pub device_file: Option<PathBuf>,
}

/// The device an identifier names (`None`: the configured one,
/// `fallback`), with its calibration file beside the configured one.
fn device_named(
    fallback: &(String, Option<PathBuf>),
    id: Option<&str>,
) -> (String, Option<PathBuf>) {
    match id {
        Some(id) if id != fallback.0 => (
            id.to_string(),
            fallback.1.as_deref().map(|f| {
                checkpoint::calibration_path(f.parent().unwrap_or(std::path::Path::new("")), id)
            }),
        ),
        _ => fallback.clone(),
    }
}

/// Resumes `c`'s calibration from the sensor's own file (`from_file`:
/// unless a checkpoint already gave it), then its health windows from
/// their log. A damaged file costs the calibration, never the segment.
fn resume_device_calibration(
    c: &mut CalibratedKalman,
    cc: &CalibrationConfig,
    segment: &str,
    from_file: bool,
) {
    if from_file {
        // A new day, or the sensor on another segment: its own calibration.
        match cc.file.as_deref().map(checkpoint::load_calibration) {
            None | Some(Ok(None)) => tracing::info!(
                segment,
                device = %cc.device,
                "calibration starts from its prior"
            ),
            Some(Ok(Some(f))) if f.device == cc.device => {
                c.cal.set_state(f.state);
                tracing::info!(
                    segment,
                    device = %cc.device,
                    from_segment = %f.segment,
                    still_windows = c.cal.state().still_windows,
                    "calibration resumed from the sensor's file"
                );
            }
            Some(Ok(Some(f))) => tracing::warn!(
                segment,
                device = %cc.device,
                of = %f.device,
                "the calibration file is of another device; starting from the prior"
            ),
            Some(Err(e)) => tracing::warn!(
                segment,
                error = format!("{e:#}"),
                "unusable calibration file; starting from the prior"
            ),
        }
    }
    let Some(path) = &cc.file else {
        return;
    };
    // The "after" figure's health windows of the state resumed (its
    // first `health_windows`): the figure continues, not restarts.
    let log = checkpoint::health_log_path(path);
    let upto = c.cal.state().health_windows;
    let mut n = 0u64;
    let read = checkpoint::load_health_log(&log, upto, |w| {
        n += u64::from(c.cal.restore_health_window(&w));
    });
    match read {
        Ok(_) => {
            if n > 0 {
                tracing::info!(segment, device = %cc.device, health_windows = n, "calibration health windows restored");
            }
        }
        Err(e) => tracing::warn!(
            segment,
            error = format!("{e:#}"),
            "unusable health-window log: the calibration error after starts again"
        ),
    }
    c.cal.log_health_windows();
}

/// The filter a worker runs.
#[derive(Debug)]
enum Filter {
    /// The inclination filter on the sensor's output.
    Plain(Box<Kalman>),
    /// The same filter on calibrated acceleration.
    Calibrated(Box<CalibratedKalman>),
}

impl Filter {
    fn kalman(&self) -> &Kalman {
        match self {
            Filter::Plain(k) => k,
            Filter::Calibrated(c) => &c.kalman,
        }
    }

    fn step(&mut self, s: &RawSample) -> incline_filter::Estimate {
        let fs = convert::filter_sample(s);
        match self {
            Filter::Plain(k) => k.step(&fs),
            Filter::Calibrated(c) => {
                let temp = s.has(raw_flags::HAS_TEMPERATURE).then_some(s.temperature_c);
                c.step(&fs, temp)
            }
        }
    }
}

/// Loads filter parameters from a TOML file (the same keys as `incline
/// estimate --params`), or the defaults; validated.
pub fn load_params(path: Option<&std::path::Path>) -> anyhow::Result<Params> {
    load_toml(path, |p: &Params| p.validate())
}

/// Loads calibration settings from a TOML file (the keys of
/// `incline_filter::calibration::CalibrationModel`), or the defaults;
/// validated, a bad key named.
pub fn load_calibration_model(path: Option<&std::path::Path>) -> anyhow::Result<CalibrationModel> {
    load_toml(path, |m: &CalibrationModel| m.validate())
}

/// A settings file (`None`: the defaults), validated; every failure is a
/// configuration error naming the file and the key.
fn load_toml<T, E>(
    path: Option<&std::path::Path>,
    validate: impl Fn(&T) -> Result<(), E>,
) -> anyhow::Result<T>
where
    T: serde::de::DeserializeOwned + Default,
    E: std::error::Error + Send + Sync + 'static,
{
    let v: T = match path {
        None => T::default(),
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))
                .map_err(config_err)?;
            toml::from_str(&text)
                .with_context(|| format!("in {}", path.display()))
                .map_err(config_err)?
        }
    };
    validate(&v)
        .with_context(|| {
            format!(
                "in {}",
                path.map(|p| p.display().to_string()).unwrap_or_default()
            )
        })
        .map_err(config_err)?;
    Ok(v)
}

struct WorkerState {
    filter: Filter,
    /// When the calibration file was last written, and the windows closed then.
    calibration_written: Option<(std::time::Instant, u64)>,
    /// The configured device and its calibration file, which a device
    /// that says no identifier stands for ([`CalibrationConfig::device_file`]).
    device_fallback: Option<(String, Option<PathBuf>)>,
    /// The device file is to be read at the next sample (the first one).
    device_check_pending: bool,
    /// The filter started again for another device before the next
    /// estimate ([`filter_flags::RESET`] on it).
    device_switched: bool,
    /// A sample was filtered with the calibrated device (since the start
    /// or the last switch).
    device_filtered: bool,
    cfg: WorkerConfig,
    last_seq: Option<u64>,
    /// `seq` and device time of the last data sample filtered (kept in the
    /// checkpoint).
    last_data_seq: Option<u64>,
    last_data_t: Option<f64>,
    /// `seq` of the last end-of-stream marker passed on by this process.
    last_marker_seq: Option<u64>,
    /// Resent raw samples dropped since the start, and in the current run
    /// of them (reported when it ends).
    resent_dropped: u64,
    resent_run: Option<(u64, u64, u64)>,
    gaps: u64,
    resumed_pending: bool,
    /// Started without a checkpoint: the first data estimate is checked for
    /// a cold restart ([`filter_flags::COLD_RESTART`]).
    cold_pending: bool,
    last_checkpoint_t: Option<f64>,
    last: Estimate,
    published: u64,
    /// Estimates sent since the last notification.
    unannounced: usize,
    /// Estimates made but not sent yet (at most [`SEND_BATCH`]).
    pending: Vec<Estimate>,
    /// The receive time of the samples of the batch being made (one
    /// clock read per batch: they are received together), cleared when the
    /// batch is sent and after each wake-up.
    recv_ns: Option<u64>,
    error: Option<anyhow::Error>,
    /// Waiting for the samples asked for at start.
    gate: Option<RewindGate>,
    /// Time without a sample, since the last reconnection nudge.
    silent_for: Duration,
    /// Time without a sample in all, and when it is to be said next.
    silence: Duration,
    silence_report_at: Duration,
    /// Checkpoints waiting for the recording.
    held: checkpoint::Held,
    /// Writes the checkpoints off the event loop (`None`: no checkpoint
    /// file, or no thread: written here).
    checkpoints: Option<SaveThread<Checkpoint>>,
    /// Estimates sent while no subscriber was connected, and since when.
    undelivered: u64,
    undelivered_since: Option<std::time::Instant>,
    /// Since when sends reach no subscriber while one is listed.
    unconnected_since: Option<std::time::Instant>,
    unconnected_warned: bool,
    /// No new connection attempt before this.
    reconnect_at: Option<std::time::Instant>,
    /// A connection attempt is due ([`nudge_connections`]).
    nudge_wanted: bool,
}

impl WorkerState {
    /// One raw sample through the gate (if still waiting), the resend check
    /// and the filter; `Flow::Stop` when publishing failed.
    fn on_sample(&mut self, s: &RawSample, out: &EstimatePublisher) -> Flow {
        self.silent_for = Duration::ZERO;
        if self.silence >= SILENCE_DEADLINE {
            tracing::info!(
                segment = %self.cfg.segment,
                silent_s = self.silence.as_secs_f64(),
                "sensor back"
            );
        }
        self.silence = Duration::ZERO;
        self.silence_report_at = SILENCE_DEADLINE;
        let Some(g) = &mut self.gate else {
            return self.take(s, out);
        };
        match g.step(s) {
            GateStep::Hold => Flow::Continue,
            GateStep::Open(v) => self.open_gate(v, out),
        }
    }

    /// The wait is over: filters what it let through.
    fn open_gate(&mut self, v: Vec<RawSample>, out: &EstimatePublisher) -> Flow {
        if let Some(g) = self.gate.take() {
            let first = v.first().map(|s| s.seq);
            let rewound = first.is_some_and(|f| f <= g.want);
            tracing::info!(
                segment = %self.cfg.segment,
                asked_from = g.want,
                first_seq = first,
                held = if rewound { 0 } else { v.len() },
                waited_s = g.since.elapsed().as_secs_f64(),
                "{}",
                if rewound || first.is_none() {
                    "resuming with the samples asked for"
                } else {
                    "the samples asked for did not come: filtering from the first one held"
                }
            );
        }
        for s in &v {
            if self.take(s, out) == Flow::Stop {
                return Flow::Stop;
            }
        }
        Flow::Continue
    }

    /// One raw sample through the resend check and the filter.
    fn take(&mut self, s: &RawSample, out: &EstimatePublisher) -> Flow {
        let recv = *self.recv_ns.get_or_insert_with(monotonic_ns);
        if self.drop_resend(s) {
            return Flow::Continue;
        }
        if (self.device_check_pending || s.has(raw_flags::DEVICE_NOTED))
            && !s.has(raw_flags::NO_DATA)
        {
            self.device_check_pending = false;
            self.follow_device(s.seq);
        }
        let e = self.estimate(s, recv);
        self.pending.push(e);
        if self.pending.len() >= SEND_BATCH && !self.flush(out) {
            return Flow::Stop;
        }
        // Within a long burst too: a subscriber that is woken only by
        // notifications must be able to make room.
        if self.unannounced >= NOTIFY_EVERY && !self.announce(out) {
            return Flow::Stop;
        }
        if self.checkpoint_due(s) {
            self.checkpoint();
            if !s.has(raw_flags::NO_DATA) {
                self.last_checkpoint_t = Some(s.device_time_s);
            }
        }
        Flow::Continue
    }

    /// Makes a checkpoint of the state now: written, or held until the
    /// recording has its rows.
    fn checkpoint(&mut self) {
        if self.cfg.checkpoint.is_none() {
            return;
        }
        let cp = Checkpoint {
            version: CHECKPOINT_VERSION,
            sensor: self.cfg.sensor.clone(),
            rate_hz: self.cfg.rate_hz,
            state: self.filter.kalman().state().clone(),
            last_seq: self.last_data_seq,
            last_t: self.last_data_t,
            calibration: match (&self.filter, &self.cfg.calibration) {
                (Filter::Calibrated(c), Some(cc)) => Some(SensorCalibration {
                    device: cc.device.clone(),
                    state: c.cal.state().clone(),
                }),
                _ => None,
            },
        };
        if !self.cfg.recorded {
            self.write_checkpoint(cp);
        } else if let Some(cp) = self.held.push(cp) {
            self.write_checkpoint(cp);
        }
    }

    /// Writes `cp` on the checkpoint thread ([`SaveThread`]: the event loop
    /// does not wait for the disk), or here when there is none.
    fn write_checkpoint(&mut self, cp: Checkpoint) {
        if self.cfg.checkpoint.is_none() {
            return;
        }
        // The health windows of the checkpoint's state go to their log
        // before it (here, before the checkpoint thread has it): resumed,
        // it restores its first `health_windows` from there. Written, not
        // synced (a crash of the process keeps them; the calibration
        // file's writes sync the log).
        self.log_health(false);
        let Some(path) = &self.cfg.checkpoint else {
            return;
        };
        if let Some(w) = &self.checkpoints {
            w.submit(cp);
            return;
        }
        // A failed checkpoint must not stop the segment's estimates.
        if let Err(e) = checkpoint::save(path, &cp) {
            tracing::warn!(segment = %self.cfg.segment, error = format!("{e:#}"), "checkpoint failed");
        }
    }

    /// Appends the health windows closed since the last call to the
    /// sensor's health-window log (`sync`: and syncs it). Once per
    /// checkpoint or calibration write, not per window: a replay at full
    /// speed closes thousands a second.
    fn log_health(&mut self, sync: bool) {
        let (Filter::Calibrated(c), Some(cc)) = (&mut self.filter, &self.cfg.calibration) else {
            return;
        };
        let Some(path) = &cc.file else {
            return;
        };
        let log = c.cal.take_health_log();
        let path = checkpoint::health_log_path(path);
        if let Err(e) = checkpoint::append_health_log(&path, &log, sync) {
            tracing::warn!(segment = %self.cfg.segment, device = %cc.device, windows = log.len(), error = format!("{e:#}"), "health windows not logged: the calibration error after a restart will leave them out");
        }
    }

    /// Writes the sensor's calibration file when it is due (`force`: now,
    /// when anything changed since the last one).
    fn write_calibration(&mut self, force: bool) {
        let (Filter::Calibrated(c), Some(cc)) = (&self.filter, &self.cfg.calibration) else {
            return;
        };
        // A device learnt from the device is known at the first sample.
        if cc.file.is_none() || self.device_check_pending {
            return;
        }
        let windows = c.cal.state().windows;
        if let Some((at, w)) = self.calibration_written {
            if w == windows || (!force && at.elapsed() < CALIBRATION_WRITE_EVERY) {
                return;
            }
        }
        self.calibration_written = Some((std::time::Instant::now(), windows));
        // The health windows closed since the last write, to their log
        // first, synced: the file's "after" figure covers them.
        self.log_health(true);
        let (Filter::Calibrated(c), Some(cc)) = (&self.filter, &self.cfg.calibration) else {
            return;
        };
        let Some(path) = &cc.file else {
            return;
        };
        let f = CalibrationFile {
            version: CALIBRATION_FILE_VERSION,
            device: cc.device.clone(),
            sensor: self.cfg.sensor.clone(),
            segment: self.cfg.segment.clone(),
            written_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            device_time_s: self.last_data_t,
            summary: c.cal.summary(),
            state: c.cal.state().clone(),
        };
        // A failed write costs /metrics a fresh figure, not the estimates.
        if let Err(e) = checkpoint::save_calibration(path, &f) {
            tracing::warn!(segment = %self.cfg.segment, device = %cc.device, error = format!("{e:#}"), "calibration file not written");
        } else {
            tracing::debug!(
                segment = %self.cfg.segment,
                device = %cc.device,
                still_windows = f.summary.still_windows,
                error_after_mg = f.summary.error_after_mg,
                "calibration written"
            );
        }
    }

    /// Takes the recording's progress: writes the newest checkpoint it
    /// covers.
    fn settle(&mut self, rec: Option<&RecordedSubscriber>) {
        let Some(rec) = rec else {
            return;
        };
        let mut newest = None;
        if let Err(e) = rec.drain(|r| newest = Some(newest.map_or(r.seq, |n: u64| n.max(r.seq)))) {
            tracing::warn!(segment = %self.cfg.segment, error = %e, "reading the recording's progress");
            return;
        }
        let Some(seq) = newest else {
            return;
        };
        if let Some(cp) = self.held.recorded(seq) {
            self.write_checkpoint(cp);
        }
    }

    /// The last checkpoint, when stopping: the state now once the
    /// publisher has recorded it (waiting at most [`STOP_RECORDED_WAIT`]),
    /// else the newest it has recorded.
    fn last_checkpoint(&mut self, rec: Option<&RecordedSubscriber>) {
        self.checkpoint();
        let until = std::time::Instant::now() + STOP_RECORDED_WAIT;
        while !self.held.is_empty() && std::time::Instant::now() < until {
            std::thread::sleep(Duration::from_millis(10));
            self.settle(rec);
        }
        if !self.held.is_empty() {
            tracing::info!(
                segment = %self.cfg.segment,
                last_seq = self.last_data_seq,
                recorded_seq = self.held.recorded_seq(),
                "the recording did not catch up: the checkpoint kept is the newest it covers"
            );
        }
        // On disk before the worker says it stopped.
        if let Some(w) = self.checkpoints.take() {
            w.finish();
        }
    }

    /// Whether to drop `s` as a resend ([`is_resend`]); counts and reports
    /// runs of them.
    fn drop_resend(&mut self, s: &RawSample) -> bool {
        // The end-of-stream marker this worker already passed on, sent
        // again with nothing after it (an acquisition that answered this
        // worker's request for samples after sending them all: it resends
        // the marker too). Passed on twice, it counted a gap and an
        // estimate too many. A marker this process has not passed on (it
        // restarted) always goes through.
        let repeated_marker = s.has(raw_flags::NO_DATA)
            && self.last_marker_seq == Some(s.seq)
            && self.last_seq == Some(s.seq);
        if repeated_marker || is_resend(s, self.last_data_seq, self.last_data_t) {
            self.resent_dropped += 1;
            self.resent_run = Some(match self.resent_run {
                None => (s.seq, s.seq, 1),
                Some((a, b, n)) => (a.min(s.seq), b.max(s.seq), n + 1),
            });
            return true;
        }
        self.end_resend_run();
        if !s.has(raw_flags::NO_DATA) && self.last_data_seq.is_some_and(|l| s.seq <= l) {
            tracing::info!(
                segment = %self.cfg.segment,
                seq = s.seq,
                last_seq = self.last_data_seq,
                t = s.device_time_s,
                last_t = self.last_data_t,
                "raw sequence started again (new data, not a resend)"
            );
        }
        false
    }

    /// Says a run of dropped resends once it ends. At `info`: they are the
    /// protocol working (a source resumed from its last recorded position,
    /// at most `POSITION_EVERY_SAMPLES` back; an acquisition that served
    /// this worker's request after it had already published those samples,
    /// seen at every clean start of a full-speed replay: up to 8,192 per
    /// segment), counted in `resent_dropped`, never a loss.
    fn end_resend_run(&mut self) {
        if let Some((first, last, n)) = self.resent_run.take() {
            tracing::info!(
                segment = %self.cfg.segment,
                dropped = n,
                first_seq = first,
                last_seq = last,
                total = self.resent_dropped,
                "dropped resent raw samples (already filtered)"
            );
        }
    }

    /// Reads the sensor's device file for the device that sample `seq`
    /// came from; another one than the calibrated device is switched to.
    fn follow_device(&mut self, seq: u64) {
        let (Some(cc), Some(fallback)) = (&self.cfg.calibration, &self.device_fallback) else {
            return;
        };
        let Some(path) = &cc.device_file else {
            return;
        };
        let named = match device_file::load(path) {
            Ok(Some(f)) => match f.at(seq) {
                Some(d) => device_named(fallback, d.device_id.as_deref()),
                // Not back that far: the device stays.
                None => return,
            },
            Ok(None) => return,
            Err(e) => {
                tracing::warn!(segment = %self.cfg.segment, seq, error = format!("{e:#}"), "device file unreadable: the calibrated device stays");
                return;
            }
        };
        if named.0 != cc.device {
            self.switch_device(named, seq);
        }
    }

    /// Another device on the sensor from sample `seq` on: the one before
    /// keeps what it learnt (its file written), this one gets its own
    /// calibration, and the filter starts again (its state was the other
    /// device's; the estimate says [`filter_flags::RESET`]).
    fn switch_device(&mut self, (device, file): (String, Option<PathBuf>), seq: u64) {
        // What the one before learnt, if it filtered anything here.
        let filtered = std::mem::take(&mut self.device_filtered);
        if filtered {
            self.write_calibration(true);
        }
        let Some(cc) = &mut self.cfg.calibration else {
            return;
        };
        if !matches!(self.filter, Filter::Calibrated(_)) {
            return;
        }
        let mut p = self.cfg.params.clone();
        p.sample_rate_hz = Some(self.cfg.rate_hz);
        let mut c = match CalibratedKalman::new(&p, self.cfg.rate_hz, &cc.model) {
            Ok(c) => c,
            // Validated at the start: cannot fail here.
            Err(e) => {
                tracing::error!(segment = %self.cfg.segment, error = %e, "filter not made for the new device: the device stays");
                return;
            }
        };
        tracing::info!(
            segment = %self.cfg.segment,
            from = %cc.device,
            to = %device,
            seq,
            "{}",
            if filtered {
                "another device on the sensor: its own calibration, the filter started again"
            } else {
                "calibrating the device its acquisition noted"
            }
        );
        cc.device = device;
        cc.file = file;
        resume_device_calibration(&mut c, cc, &self.cfg.segment, true);
        self.filter = Filter::Calibrated(Box::new(c));
        self.calibration_written = None;
        // A state resumed from the checkpoint is dropped too.
        self.device_switched = filtered || self.resumed_pending;
    }

    /// The estimate for one raw sample (without `worker_send_ns`).
    fn estimate(&mut self, s: &RawSample, worker_recv_ns: u64) -> Estimate {
        if s.has(raw_flags::GAP_BEFORE) || self.last_seq.is_some_and(|l| s.seq != l.wrapping_add(1))
        {
            self.gaps += 1;
        }
        self.last_seq = Some(s.seq);
        let mut e = if s.has(raw_flags::NO_DATA) {
            let mut e = self.last;
            e.filter_flags |= filter_flags::NO_UPDATE;
            e
        } else {
            let k = self.filter.step(s);
            let mut e = Estimate::default();
            convert::fill_estimate(&mut e, &k);
            if std::mem::take(&mut self.device_switched) {
                e.filter_flags |= filter_flags::RESET;
            }
            self.device_filtered = true;
            let st = self.filter.kalman().state();
            e.offset_health_mg = st.offset.last_health_mg.unwrap_or(f64::NAN);
            e.quasi_static_fraction = if st.offset.windows == 0 {
                0.0
            } else {
                st.offset.quasi_static_windows as f64 / st.offset.windows as f64
            };
            e.acc_mps2 = s.acc_mps2;
            e
        };
        if self.resumed_pending && !s.has(raw_flags::NO_DATA) {
            // Right after the checkpoint's last sample (the acquisition
            // sent the samples asked for): the state is the one the
            // predecessor had, the estimate the one it would have made.
            // Otherwise samples are missing between them: said here.
            if self
                .last_data_seq
                .is_none_or(|l| s.seq != l.wrapping_add(1))
            {
                e.filter_flags |= filter_flags::RESUMED_FROM_CHECKPOINT;
            }
            self.resumed_pending = false;
        }
        if self.cold_pending && !s.has(raw_flags::NO_DATA) {
            // Samples came before this one that this worker never saw (a
            // worker killed before its first checkpoint, restarted cold):
            // the row after the gap says so.
            if s.seq > 0 {
                convert::mark_cold_restart(&mut e);
                self.gaps += 1;
            } else {
                // The stream's first sample, filtered from nothing: a new
                // recording, not a restart.
                e.filter_flags |= filter_flags::FRESH_START;
            }
            self.cold_pending = false;
        }
        if s.has(raw_flags::NO_DATA) {
            self.last_marker_seq = Some(s.seq);
        } else {
            self.last_data_seq = Some(s.seq);
            self.last_data_t = Some(s.device_time_s);
        }
        e.segment_id = self.cfg.segment_id;
        e.flags = s.flags;
        e.seq = s.seq;
        e.host_recv_ns = s.host_recv_ns;
        e.acq_send_ns = s.acq_send_ns;
        e.worker_recv_ns = worker_recv_ns;
        e.gaps = self.gaps;
        if !s.has(raw_flags::NO_DATA) {
            self.last = e;
        }
        e
    }

    /// Sends the pending estimates as one batch, stamping `worker_send_ns`.
    /// False (with `error` set) when sending failed.
    fn flush(&mut self, out: &EstimatePublisher) -> bool {
        self.recv_ns = None;
        if self.pending.is_empty() {
            return true;
        }
        let now = monotonic_ns();
        match out.send_batch(&self.pending, |e| e.worker_send_ns = now) {
            Err(err) => {
                self.error = Some(anyhow::Error::new(err).context("publishing estimates"));
                return false;
            }
            Ok(0) => {
                // Nobody took them: the publisher is away (restarting: its
                // successor gets the history), or a subscriber is listed
                // and this port did not connect to it. iceoryx2 0.10 tries
                // a connection again only when the list of ports changes,
                // so the worker changes it ([`nudge_connections`]), at most
                // every RECONNECT_EVERY.
                self.undelivered += self.pending.len() as u64;
                let listed = out.listed_subscribers();
                let now_i = std::time::Instant::now();
                let since = *self.undelivered_since.get_or_insert_with(|| {
                    tracing::info!(segment = %self.cfg.segment, listed_subscribers = listed, "estimates sent to no subscriber");
                    now_i
                });
                if listed > 0 {
                    let listed_since = *self.unconnected_since.get_or_insert(now_i);
                    if now_i.duration_since(listed_since) >= UNCONNECTED_WARN
                        && !self.unconnected_warned
                    {
                        self.unconnected_warned = true;
                        tracing::warn!(
                            segment = %self.cfg.segment,
                            listed_subscribers = listed,
                            undelivered = self.undelivered,
                            for_s = now_i.duration_since(since).as_secs_f64(),
                            "estimates reach no subscriber though one is listed: connecting again"
                        );
                    }
                    if self.reconnect_at.is_none_or(|t| now_i >= t) {
                        self.reconnect_at = Some(now_i + RECONNECT_EVERY);
                        self.nudge_wanted = true;
                    }
                } else {
                    self.unconnected_since = None;
                }
            }
            Ok(n) => {
                self.unconnected_since = None;
                self.unconnected_warned = false;
                if let Some(since) = self.undelivered_since.take() {
                    tracing::info!(segment = %self.cfg.segment, subscribers = n, undelivered = self.undelivered, after_s = since.elapsed().as_secs_f64(), "estimates reach a subscriber again");
                }
            }
        }
        self.published += self.pending.len() as u64;
        self.unannounced += self.pending.len();
        self.pending.clear();
        true
    }

    /// Notifies the estimate subscribers of what was sent since the last
    /// notification. False (with `error` set) when notifying failed.
    fn announce(&mut self, out: &EstimatePublisher) -> bool {
        if self.unannounced == 0 {
            return true;
        }
        self.unannounced = 0;
        if let Err(err) = out.notify_subscribers() {
            self.error = Some(anyhow::Error::new(err).context("notifying estimate subscribers"));
            return false;
        }
        true
    }

    fn checkpoint_due(&mut self, s: &RawSample) -> bool {
        if s.has(raw_flags::END_OF_STREAM) {
            return true;
        }
        if s.has(raw_flags::NO_DATA) || !s.device_time_s.is_finite() {
            return false;
        }
        match self.last_checkpoint_t {
            None => {
                self.last_checkpoint_t = Some(s.device_time_s);
                false
            }
            // A new device session (time went back) restarts the interval.
            Some(t0) if s.device_time_s < t0 => {
                self.last_checkpoint_t = Some(s.device_time_s);
                false
            }
            Some(t0) => s.device_time_s - t0 >= CHECKPOINT_INTERVAL_S,
        }
    }
}

/// Makes every port of the segment's estimate stream connect again:
/// iceoryx2 0.10 establishes a connection when the list of ports changes
/// and does not try a failed one again until it changes once more (a
/// publisher's subscriber that failed to connect to a restarted worker
/// never received from it: the recording stopped). A probe subscriber and
/// a probe publisher, opened and dropped at once, change both lists: this
/// worker's publisher connects the subscribers again at its next send, the
/// publisher's subscriber its publishers at its next receive (it drains a
/// silent segment every half second).
fn nudge_connections(
    node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    segment: &str,
    out: &EstimatePublisher,
) {
    match incline_ipc::EstimateSubscriber::open(node, segment) {
        Ok(probe) => drop(probe),
        Err(e) => tracing::debug!(segment, error = %e, "probe subscriber not opened"),
    }
    match EstimatePublisher::open(node, segment) {
        Ok(probe) => drop(probe),
        // The stream's publishers may all be taken (a dead predecessor
        // not yet cleaned up): the probe subscriber did its part.
        Err(e) => tracing::debug!(segment, error = %e, "probe publisher not opened"),
    }
    if let Err(e) = out.update_connections() {
        tracing::warn!(segment, error = ?e, "estimate subscribers not connected");
    }
}

/// Runs the worker until SIGINT/SIGTERM; checkpoints on the way out.
pub fn run(station: &Station, mut cfg: WorkerConfig) -> anyhow::Result<()> {
    incline_ipc::install_termination_handler();
    let loaded = cfg.checkpoint.as_deref().map(checkpoint::load);
    let device_fallback = cfg
        .calibration
        .as_ref()
        .filter(|c| c.device_file.is_some())
        .map(|c| (c.device.clone(), c.file.clone()));
    if let (Some(cc), Some(fallback)) = (&mut cfg.calibration, &device_fallback) {
        // The device the state resumed is of: the checkpoint's; without
        // one, the device file's for the first sample asked for, else the
        // one it names last, else the configured one. The first sample
        // taken checks again (another device there starts the filter
        // again, as at a switch).
        let cp = match &loaded {
            Some(Ok(Some(cp))) if cp.sensor == cfg.sensor => Some(cp),
            _ => None,
        };
        let want = cp.and_then(|cp| cp.last_seq).map_or(0, |s| s + 1);
        let file = cc
            .device_file
            .as_deref()
            .and_then(|p| device_file::load(p).ok().flatten());
        let named = match (cp.and_then(|cp| cp.calibration.as_ref()), &file) {
            (Some(sc), _) => Some(device_named(fallback, Some(&sc.device))),
            (None, Some(f)) => f
                .at(want)
                .or(f.current())
                .map(|d| device_named(fallback, d.device_id.as_deref())),
            (None, None) => None,
        };
        if let Some((device, file)) = named {
            if device != cc.device {
                tracing::info!(segment = %cfg.segment, device = %device, "the device its acquisition noted");
            }
            cc.device = device;
            cc.file = file;
        }
    }
    let mut filter = match &cfg.calibration {
        None => Filter::Plain(Box::new(
            Kalman::new(&cfg.params, cfg.rate_hz).map_err(config_err)?,
        )),
        Some(c) => {
            let mut p = cfg.params.clone();
            p.sample_rate_hz = Some(cfg.rate_hz);
            Filter::Calibrated(Box::new(
                CalibratedKalman::new(&p, cfg.rate_hz, &c.model).map_err(config_err)?,
            ))
        }
    };
    let mut resumed = false;
    // Whether the calibration came with the checkpoint (else from the
    // sensor's own file, or its prior).
    let mut calibration_resumed = false;
    let mut last = (None, None);
    if let (Some(path), Some(loaded)) = (&cfg.checkpoint, loaded) {
        match loaded {
            Ok(Some(cp)) if cp.sensor == cfg.sensor => {
                match (&mut filter, cp.calibration, &cfg.calibration) {
                    (Filter::Plain(k), _, _) => k.set_state(cp.state),
                    (Filter::Calibrated(c), Some(sc), Some(cc)) if sc.device == cc.device => {
                        c.resume(cp.state, sc.state);
                        calibration_resumed = true;
                    }
                    (Filter::Calibrated(c), sc, _) => {
                        c.kalman.set_state(cp.state);
                        if let Some(sc) = sc {
                            tracing::warn!(
                                segment = %cfg.segment,
                                of = %sc.device,
                                "the checkpoint's calibration is of another device: the sensor's own is used"
                            );
                        }
                    }
                }
                last = (cp.last_seq, cp.last_t.filter(|t| t.is_finite()));
                resumed = true;
            }
            Ok(Some(cp)) => tracing::warn!(
                segment = %cfg.segment,
                checkpoint = %path.display(),
                of = %cp.sensor,
                sensor = %cfg.sensor,
                "the checkpoint is of another sensor; starting cold"
            ),
            Ok(None) => {}
            // A damaged checkpoint costs the calibration, not the segment.
            Err(e) => tracing::warn!(
                segment = %cfg.segment,
                error = format!("{e:#}"),
                "unusable checkpoint; starting cold"
            ),
        }
    }

    if let (Filter::Calibrated(c), Some(cc)) = (&mut filter, &cfg.calibration) {
        resume_device_calibration(c, cc, &cfg.segment, !calibration_resumed);
    }

    let node = station
        .create_node(&format!("worker/{}", cfg.segment))
        .context("creating the worker's node")?;
    // Estimates first, so the raw subscriber (which acquisition waits for)
    // appears only when the worker can publish.
    let out = EstimatePublisher::open(&node, &cfg.segment).map_err(|e| {
        anyhow::Error::new(e).context(format!("estimate publisher for {:?}", cfg.segment))
    })?;
    let raw = RawSubscriber::open(&node, &cfg.sensor).map_err(|e| {
        anyhow::Error::new(e).context(format!("raw subscriber for {:?}", cfg.sensor))
    })?;
    // Ask for the samples after the checkpoint (all of them without one),
    // once subscribed, so the ones sent again reach this worker. The port
    // stays open for the worker's life: an acquisition that subscribes
    // later finds the request in the stream's history.
    let want = last.0.map_or(0, |s: u64| s + 1);
    // The recording's progress, for holding checkpoints.
    let rec = if cfg.recorded && cfg.checkpoint.is_some() {
        Some(RecordedSubscriber::open(&node, &cfg.segment).map_err(|e| {
            anyhow::Error::new(e).context(format!("recording progress for {:?}", cfg.segment))
        })?)
    } else {
        None
    };
    let resume_port = ResumePublisher::open(&node, &cfg.segment).map_err(|e| {
        anyhow::Error::new(e).context(format!("resume publisher for {:?}", cfg.segment))
    })?;
    let request = Resume {
        segment_id: cfg.segment_id,
        flags: if resumed { 0 } else { resume_flags::COLD },
        seq: want,
        request_ns: monotonic_ns(),
        worker_pid: std::process::id(),
        reserved: 0,
    };
    resume_port
        .publish(request)
        .map_err(|e| anyhow::Error::new(e).context("publishing the resume request"))?;
    tracing::info!(segment = %cfg.segment, from_seq = want, resumed, "asked acquisition for the samples after the checkpoint");

    let segment = cfg.segment.clone();
    let checkpoints = cfg.checkpoint.as_ref().and_then(|path| {
        let (path, seg) = (path.clone(), segment.clone());
        SaveThread::start("checkpoint", move |cp: &Checkpoint| {
            // A failed checkpoint must not stop the segment's estimates.
            if let Err(e) = checkpoint::save(&path, cp) {
                tracing::warn!(segment = %seg, error = format!("{e:#}"), "checkpoint failed");
            }
        })
        .map_err(|e| tracing::warn!(segment = %segment, error = %e, "no checkpoint thread: checkpoints are written by the event loop"))
            .ok()
    });
    let mut st = WorkerState {
        filter,
        calibration_written: None,
        device_check_pending: device_fallback.is_some(),
        device_fallback,
        device_switched: false,
        device_filtered: false,
        cfg,
        last_seq: last.0,
        last_data_seq: last.0,
        last_data_t: last.1,
        last_marker_seq: None,
        resent_dropped: 0,
        resent_run: None,
        gaps: 0,
        resumed_pending: resumed,
        cold_pending: !resumed,
        last_checkpoint_t: None,
        last: Estimate::default(),
        published: 0,
        unannounced: 0,
        pending: Vec::with_capacity(SEND_BATCH),
        recv_ns: None,
        error: None,
        gate: Some(RewindGate {
            want,
            since: std::time::Instant::now(),
            held: Vec::new(),
        }),
        silent_for: Duration::ZERO,
        silence: Duration::ZERO,
        silence_report_at: SILENCE_DEADLINE,
        held: checkpoint::Held::default(),
        checkpoints,
        undelivered: 0,
        undelivered_since: None,
        unconnected_since: None,
        unconnected_warned: false,
        reconnect_at: None,
        nudge_wanted: false,
    };
    let exit = {
        let mut lp = EventLoop::new();
        lp.watch(&raw, Some(TICK), |st: &mut WorkerState, ev| {
            match ev {
                StreamEvent::Sample(s) => {
                    if st.on_sample(s, &out) == Flow::Stop {
                        return Flow::Stop;
                    }
                }
                StreamEvent::DeadlineMissed => {
                    st.settle(rec.as_ref());
                    st.write_calibration(false);
                    if let Some(v) = st.gate.as_mut().and_then(|g| g.expire()) {
                        if st.open_gate(v, &out) == Flow::Stop {
                            return Flow::Stop;
                        }
                    }
                    st.silent_for += TICK;
                    st.silence += TICK;
                    if st.silent_for < SILENCE_DEADLINE {
                        return Flow::Continue;
                    }
                    st.silent_for = Duration::ZERO;
                    if st.silence >= st.silence_report_at {
                        tracing::warn!(
                            segment = %segment,
                            silent_s = st.silence.as_secs_f64(),
                            "sensor silent"
                        );
                        st.silence_report_at =
                            (st.silence * 2).min(st.silence + SILENCE_REPORT_MAX);
                    }
                    // A restarted publisher subscribes while the stream may
                    // be quiet (a full-speed replay waits for it): connect
                    // it now, which hands it the history it needs.
                    // The history arrives without a notification: wake
                    // the subscribers to take it.
                    if let Err(e) = out.update_connections() {
                        tracing::warn!(segment = %segment, error = ?e, "estimate subscribers not updated");
                    } else if let Err(e) = out.notify_subscribers() {
                        tracing::warn!(segment = %segment, error = %e, "estimate subscribers not notified");
                    }
                }
                StreamEvent::Publisher(p) => {
                    tracing::info!(segment = %segment, event = ?p, "raw publisher");
                }
            }
            Flow::Continue
        });
        // One notification per drained burst (one per sample when paced).
        lp.after_each_wake(|st: &mut WorkerState| {
            st.settle(rec.as_ref());
            st.write_calibration(false);
            if std::mem::take(&mut st.nudge_wanted) {
                nudge_connections(&node, &st.cfg.segment, &out);
            }
            if st.flush(&out) && st.announce(&out) {
                Flow::Continue
            } else {
                Flow::Stop
            }
        });
        lp.run(&mut st).context("worker event loop")?
    };
    st.end_resend_run();
    // Whatever the last wake-up left pending (a stop in mid-burst).
    if st.error.is_none() && st.flush(&out) {
        st.announce(&out);
    }
    st.write_calibration(true);
    if let Some(e) = st.error.take() {
        st.last_checkpoint(rec.as_ref());
        return Err(e);
    }
    st.last_checkpoint(rec.as_ref());
    tracing::info!(
        segment = %st.cfg.segment,
        // Estimates sent, an end-of-stream marker included.
        sent = st.published,
        gaps = st.gaps,
        resent_dropped = st.resent_dropped,
        undelivered = st.undelivered,
        last_seq = ?st.last_seq,
        exit = ?exit,
        "stopped"
    );
    match exit {
        LoopExit::TerminationRequested | LoopExit::Stopped | LoopExit::StopRequested => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(seq: u64, t: f64) -> RawSample {
        RawSample {
            seq,
            device_time_s: t,
            ..Default::default()
        }
    }

    #[test]
    fn resends_are_dropped_new_sequences_are_not() {
        let (l, t) = (Some(1000), Some(10.0));
        assert!(!is_resend(&raw(1001, 10.01), l, t), "the next sample");
        assert!(is_resend(&raw(1000, 10.0), l, t), "the last one again");
        assert!(is_resend(&raw(990, 9.9), l, t), "a few again");
        // A fresh acquisition on a continuous time line: seq 0, time after.
        assert!(!is_resend(&raw(0, 10.02), l, t));
        // A NaN time is never "after": within the window it is a resend.
        assert!(is_resend(&raw(999, f64::NAN), l, t));
        // Far behind: a new sequence, not a resend.
        let far = Some(RESEND_WINDOW + 5000);
        assert!(!is_resend(&raw(0, 0.0), far, t));
        assert!(is_resend(&raw(5001, 0.0), far, t));
        // Nothing filtered yet; markers always pass.
        assert!(!is_resend(&raw(0, 0.0), None, None));
        let mut end = RawSample::end_of_stream(0, 10);
        end.device_time_s = 0.0;
        assert!(!is_resend(&end, l, t));
    }
}
