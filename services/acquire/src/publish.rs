//! Acquisition: a [`Transport`] delivers decoded samples, this module stamps
//! and publishes them as `RawSample`s on `incline/v4/raw/<sensor>`.
//!
//! Why: replay is acquisition with a file transport (DESIGN.md), so the same
//! publishing path serves a recording and (later) a serial or HID device.
//! [`FileTransport`] streams a CSV, `.cwa` or raw recording with
//! `incline_devices::source` and can resume where it stopped.
//!
//! Pacing: [`Speed::Factor`] replays at N x real time by the samples' own
//! times. [`Speed::Max`] goes as fast as the pipeline takes, losslessly:
//! the raw service overwrites the oldest sample when a subscriber's buffer
//! (16384) is full, so acquisition never runs more than [`ACK_WINDOW`]
//! samples ahead of the estimates it sees on the acknowledging segment's
//! estimate stream (`--ack-segment`; every estimate carries its raw `seq`).
//! After the end-of-stream marker it waits for that marker's estimate, so
//! its publisher stays until the worker has everything.
//!
//! Rewind: acquisition keeps its last [`REWIND_DEPTH`] samples. A worker
//! that starts (replaced after a crash or a hang) asks for the samples
//! after its checkpoint (`incline_layout::Resume` on
//! `incline/v4/resume/<segment>`); acquisition sends them again from its
//! ring, so the worker filters exactly what its predecessor would have and
//! no row is lost. A station restarted on its state_dir starts a resumed
//! source at the worker's checkpoint ([`incline_process::checkpoint::resume_cap`]).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use incline_devices::source::{Position, Source};
use incline_filter::Sample;
use incline_ipc::{
    monotonic_ns, termination_requested, EventLoop, Flow, LoopExit, RawPublisher,
    RecordedSubscriber, ResumeSubscriber, Station, StreamEvent,
};
use incline_layout::{raw_flags, RawSample, Resume};

use crate::position::{FileIdentity, PositionKeeper, SourcePosition};
use incline_process::{config_err, convert};

/// At `--speed max`, samples sent per notification.
const BURST: usize = 256;

/// At `--speed max`, raw samples per shared-memory sample.
const BATCH_LEN: usize = incline_layout::services::BATCH_LEN;

/// Most raw samples in flight (published, no estimate seen yet) at
/// [`Speed::Max`]; half the raw subscriber buffer, so none is overwritten.
pub const ACK_WINDOW: u64 = 8192;

/// How long acquisition waits for an acknowledgement before it gives up
/// (the worker is gone); then it exits without waiting further.
pub const ACK_PATIENCE: Duration = Duration::from_secs(30);

/// Samples acquisition keeps to send again to a restarted worker (3.4 MB):
/// 5.5 min at 100 Hz, so a worker's checkpoint (`incline_worker::CHECKPOINT_INTERVAL_S`
/// of data apart) plus the time to replace it fits at up to ~400 Hz, and at
/// full speed more than the ack window plus the stall releases.
pub const REWIND_DEPTH: usize = 1 << 15;

/// How often acquisition looks for resume requests at most.
const REWIND_POLL: Duration = Duration::from_millis(50);

/// The samples kept for restarted workers, and the requests served.
struct Rewinder {
    sub: Option<ResumeSubscriber>,
    ring: VecDeque<RawSample>,
    depth: usize,
    /// Requests older than this process are not for it.
    started_ns: u64,
    /// The last request served (its `request_ns`).
    served: u64,
    last_poll: Instant,
    /// Samples sent again, over the run.
    resent: u64,
}

impl Rewinder {
    fn keep(&mut self, raw: &RawSample) {
        if self.sub.is_none() || self.depth == 0 {
            return;
        }
        if self.ring.len() >= self.depth {
            self.ring.pop_front();
        }
        self.ring.push_back(*raw);
    }

    /// A new request, if one came (checked at most every [`REWIND_POLL`]
    /// unless `now`).
    fn request(&mut self, now: bool) -> anyhow::Result<Option<Resume>> {
        let Some(sub) = &self.sub else {
            return Ok(None);
        };
        if !now && self.last_poll.elapsed() < REWIND_POLL {
            return Ok(None);
        }
        self.last_poll = Instant::now();
        let mut newest: Option<Resume> = None;
        sub.drain(|r| {
            if r.request_ns > self.started_ns
                && r.request_ns != self.served
                && newest.is_none_or(|n| r.request_ns > n.request_ns)
            {
                newest = Some(*r);
            }
        })
        .context("reading resume requests")?;
        if let Some(r) = &newest {
            self.served = r.request_ns;
        }
        Ok(newest)
    }

    /// Sends the kept samples from `r.seq` on again (in batches, then one
    /// notification); `next_seq`: the seq the stream is at.
    fn serve(
        &mut self,
        publisher: &RawPublisher,
        sensor: &str,
        r: &Resume,
        next_seq: u64,
    ) -> anyhow::Result<()> {
        let oldest = self.ring.front().map(|s| s.seq);
        let from = self.ring.partition_point(|s| s.seq < r.seq);
        let n = self.ring.len() - from;
        if n == 0 {
            tracing::info!(
                sensor,
                asked_from = r.seq,
                next_seq,
                worker_pid = r.worker_pid,
                "a restarted worker asked for samples: none kept from there"
            );
            return Ok(());
        }
        let mut chunk: Vec<RawSample> = Vec::with_capacity(BATCH_LEN);
        for s in self.ring.range(from..) {
            chunk.push(*s);
            if chunk.len() >= BATCH_LEN {
                let now = monotonic_ns();
                publisher
                    .send_batch(&chunk, |x| x.acq_send_ns = now)
                    .map_err(|e| anyhow::Error::new(e).context("sending raw samples again"))?;
                chunk.clear();
            }
        }
        if !chunk.is_empty() {
            let now = monotonic_ns();
            publisher
                .send_batch(&chunk, |x| x.acq_send_ns = now)
                .map_err(|e| anyhow::Error::new(e).context("sending raw samples again"))?;
        }
        publisher
            .notify_subscribers()
            .map_err(|e| anyhow::Error::new(e).context("notifying raw subscribers"))?;
        self.resent += n as u64;
        let first = self.ring.get(from).map(|s| s.seq);
        if first.is_some_and(|f| f > r.seq) {
            tracing::warn!(sensor, asked_from = r.seq, first_kept = oldest, resent = n, worker_pid = r.worker_pid, "a restarted worker asked for samples older than those kept: sent from the oldest (the rest is a gap)");
        } else {
            tracing::info!(
                sensor,
                from_seq = r.seq,
                resent = n,
                worker_pid = r.worker_pid,
                "sent samples again to a restarted worker"
            );
        }
        Ok(())
    }
}

/// How long acquisition waits for its worker to subscribe at start.
pub const SUBSCRIBER_TIMEOUT: Duration = Duration::from_secs(30);

/// One decoded sample from a transport.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransportSample {
    /// The sample (device time, acceleration, rate of turn).
    pub sample: Sample,
    /// `raw_flags` the transport knows (gap, corrupt bytes skipped, replayed).
    pub flags: u32,
    /// Device counter (for a recording: the sample's index in it).
    pub device_counter: u64,
    /// Temperature, degrees Celsius, when the device reports it.
    pub temperature_c: Option<f64>,
    /// Host `CLOCK_MONOTONIC` ns when the bytes of this sample were read
    /// (0: stamp at publication, as for a recording).
    pub host_recv_ns: u64,
}

/// A source of decoded samples: a recording file, a serial port, a HID
/// device.
pub trait Transport {
    /// What the transport reads from, for messages.
    fn describe(&self) -> String;
    /// The next sample; `Ok(None)` at the end of the stream (or, for a live
    /// device, on SIGINT/SIGTERM). A live transport blocks until a sample
    /// arrives.
    fn next_sample(&mut self) -> anyhow::Result<Option<TransportSample>>;

    /// A live device sets its own pace: acquisition publishes each sample as
    /// it arrives, whatever `--speed` says.
    fn is_live(&self) -> bool {
        false
    }

    /// What the transport saw (connections, gaps, rejected frames), for the
    /// report at exit; `None` when it has nothing to add.
    fn summary(&self) -> Option<String> {
        None
    }

    /// The seq of the first sample this run publishes: the sample's index
    /// in the sensor's stream (a resumed file source continues its
    /// numbering; everything else starts at 0).
    fn first_seq(&self) -> u64 {
        0
    }

    /// Every sample before seq `next_seq` has been published (`flush`:
    /// record it now, the run stops; `at_end`: the stream ended and all of
    /// it is out). A resumable source records its position here (at most
    /// every second unless flushed).
    fn published(&mut self, next_seq: u64, flush: bool, at_end: bool) {
        let _ = (next_seq, flush, at_end);
    }
}

/// Replays a recording: CSV (`t,ax,ay,az[,wx,wy,wz]`), Axivity `.cwa` or
/// an incline raw recording of a live device (replayed through the same
/// protocol code), recognised by content and streamed
/// ([`incline_devices::source::Source`], the reader `incline estimate`
/// uses): memory does not grow with the file.
///
/// With a position file ([`FileTransport::resumable`]) it continues where a
/// previous run of the same sensor stopped ([`crate::position`]).
#[derive(Debug)]
pub struct FileTransport {
    path: PathBuf,
    source: Source,
    first_seq: u64,
    done: bool,
    resume: Option<PositionKeeper>,
    /// Recent CSV row starts (every [`SNAP_EVERY`] samples), to seek to.
    snaps: VecDeque<Position>,
}

/// Samples between the CSV row starts a position may seek to.
const SNAP_EVERY: u64 = 1024;

/// Samples between two looks at whether a position is due to be recorded.
const POSITION_LOOK_EVERY: u64 = 64;

impl FileTransport {
    /// Opens `path` (a raw recording or `.cwa` by content, otherwise CSV)
    /// from its start. Unreadable files and files that are no recording are
    /// configuration errors.
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let source = Source::open(path).map_err(config_err)?;
        Ok(Self {
            path: path.to_path_buf(),
            source,
            first_seq: 0,
            done: false,
            resume: None,
            snaps: VecDeque::new(),
        })
    }

    /// Opens `path` and continues at the position recorded in
    /// `position_file` for `sensor` (none: from the start; recorded at the
    /// end: nothing left to replay; the file changed: from its start, with
    /// a warning). The position is kept there as samples are published.
    ///
    /// `cap`: the first seq the segment's worker needs after its
    /// checkpoint ([`incline_process::checkpoint::resume_cap`]); the replay starts
    /// no later than that.
    pub fn resumable(
        path: &Path,
        sensor: &str,
        position_file: &Path,
        cap: Option<u64>,
    ) -> anyhow::Result<Self> {
        let mut t = Self::open(path)?;
        let id = FileIdentity::of(path).map_err(config_err)?;
        let mut pos = SourcePosition::load(position_file)
            .map_err(config_err)?
            .unwrap_or_else(|| SourcePosition::new(sensor));
        let (entry, changed) = pos.plan(id);
        if let Some(why) = changed {
            tracing::warn!(sensor, file = %path.display(), "{why}");
        }
        let back = pos.files[entry].cap_at(cap);
        if back > 0 {
            tracing::info!(sensor, samples = back, "starting before the recorded position: the worker resumes from an older checkpoint");
        }
        let f = pos.files[entry].clone();
        t.first_seq = f.first_seq;
        if f.complete {
            tracing::info!(sensor, file = %path.display(), samples = f.next_index, "already replayed to its end (start over with --fresh)");
            t.done = true;
            // Nothing to publish but the end marker, after the last seq.
            t.first_seq = f.first_seq + f.next_index;
            return Ok(t);
        } else if f.next_index > 0 {
            if let Some([index, offset, line]) = f.seek {
                if index <= f.next_index {
                    t.source
                        .skip_to(Position {
                            index,
                            csv_offset: offset,
                            csv_line: line,
                        })
                        .map_err(config_err)?;
                }
            }
            let skipped = t
                .source
                .skip_to(Position {
                    index: f.next_index,
                    ..Position::default()
                })
                .map_err(config_err)?;
            let at = t.source.index();
            tracing::info!(sensor, file = %path.display(), index = at, seq = f.first_seq + at, skipped, "resuming");
        }
        t.resume = Some(PositionKeeper::new(position_file, pos, entry));
        Ok(t)
    }

    /// Samples handed out so far (with those skipped when resuming).
    pub fn index(&self) -> u64 {
        self.source.index()
    }
}

impl Transport for FileTransport {
    fn describe(&self) -> String {
        self.path.display().to_string()
    }

    fn next_sample(&mut self) -> anyhow::Result<Option<TransportSample>> {
        if self.done {
            return Ok(None);
        }
        if self.source.index().is_multiple_of(SNAP_EVERY) {
            let p = self.source.position();
            if p.csv_offset > 0 {
                if self.snaps.len() >= 8 {
                    self.snaps.pop_front();
                }
                self.snaps.push_back(p);
            }
        }
        let Some(m) = self.source.next_sample()? else {
            self.done = true;
            return Ok(None);
        };
        let mut t = crate::live::transport_sample(m);
        t.flags |= raw_flags::REPLAYED;
        t.host_recv_ns = 0;
        Ok(Some(t))
    }

    fn first_seq(&self) -> u64 {
        self.first_seq + self.source.index()
    }

    fn published(&mut self, next_seq: u64, flush: bool, at_end: bool) {
        let Some(r) = &mut self.resume else {
            return;
        };
        // Whether a position is due takes a clock read: looked at once per
        // [`POSITION_LOOK_EVERY`] samples.
        if !flush && !self.source.index().is_multiple_of(POSITION_LOOK_EVERY) {
            return;
        }
        let (done, at, snaps) = (self.done, self.source.index(), &self.snaps);
        r.record(
            next_seq,
            flush,
            |index| at_end && done && index == at,
            |index| {
                snaps
                    .iter()
                    .rev()
                    .find(|p| p.index <= index)
                    .map(|p| [p.index, p.csv_offset, p.csv_line])
            },
        );
    }

    fn summary(&self) -> Option<String> {
        let mut s = self.source.summary();
        for p in self.source.problems() {
            s.push_str("; ");
            s.push_str(&p);
        }
        Some(s)
    }
}

/// Replay speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    /// As fast as the pipeline takes (lossless with an acknowledging
    /// segment).
    Max,
    /// N x real time by the samples' times (N > 0).
    Factor(f64),
}

/// As its command-line text (`max` or the factor), which [`std::str::FromStr`]
/// reads back.
impl serde::Serialize for Speed {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Speed::Max => s.serialize_str("max"),
            Speed::Factor(f) => s.serialize_str(&f.to_string()),
        }
    }
}

impl std::str::FromStr for Speed {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.eq_ignore_ascii_case("max") {
            return Ok(Speed::Max);
        }
        match s.parse::<f64>() {
            Ok(f) if f.is_finite() && f > 0.0 => Ok(Speed::Factor(f)),
            _ => Err(format!(
                "speed must be `max` or a positive number, not {s:?}"
            )),
        }
    }
}

/// Everything acquisition needs, resolved.
#[derive(Debug, Clone)]
pub struct AcquireConfig {
    /// Raw stream key (`incline/v4/raw/<sensor>`).
    pub sensor: String,
    /// Station-wide sensor number, copied into every sample.
    pub sensor_id: u32,
    /// Replay speed.
    pub speed: Speed,
    /// Segment whose estimates acknowledge this sensor's samples.
    pub ack_segment: Option<String>,
    /// Segment whose restarted worker may ask for samples again.
    pub rewind_segment: Option<String>,
    /// Samples kept for it ([`REWIND_DEPTH`] by default; 0: none).
    pub rewind_depth: usize,
    /// Subscribers (workers, recorders) to wait for before publishing.
    pub wait_subscribers: usize,
}

/// What a run published.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AcquireReport {
    /// Samples published (without the end-of-stream marker).
    pub samples: u64,
    /// Whether the end-of-stream marker was published.
    pub ended: bool,
    /// Wall time from the first to the last publication, s.
    pub elapsed_s: f64,
}

struct Acks {
    acked: Option<u64>,
    target: u64,
    sent: u64,
    /// Time since the acknowledgements last advanced.
    silent_for: Duration,
    /// Samples let go without acknowledgement since they last advanced.
    released: u64,
    /// This wait: time without progress, and whether it ended on a stall.
    stalled_for: Duration,
    stalled: bool,
    /// A resume request that ended a wait.
    rewind: Option<Resume>,
}

/// How a wait for acknowledgements ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AckWait {
    /// An estimate with `seq >= target` was seen.
    Acked,
    /// No progress for [`STALL_RELEASE`]: let a few samples go (a worker
    /// that restarted needs samples before it can acknowledge anything).
    Stalled,
    /// No progress for [`ACK_PATIENCE`], or SIGINT/SIGTERM.
    GaveUp,
    /// A restarted worker asked for samples again ([`Acks::rewind`]).
    Rewind,
}

/// At full speed, how long acknowledgements may stand still before
/// acquisition lets `STALL_BURST` samples go. Why: a worker replaced
/// after a crash or a hang resumes from its checkpoint and subscribes
/// anew; it acknowledges nothing until it gets samples, and acquisition
/// sends nothing until it is acknowledged. (The recorder re-acknowledges
/// its last row every second, so a stream of equal acknowledgements is no
/// progress.)
pub const STALL_RELEASE: Duration = Duration::from_millis(1500);

/// Samples let go per stall.
const STALL_BURST: u64 = 1024;

/// At most this many samples go without progress: with [`ACK_WINDOW`]
/// they stay within the raw subscriber buffer (16384), so a worker that is
/// only slow loses nothing.
const STALL_MAX: u64 = 4 * 1024;

/// Waits until an estimate with `seq >= target` was seen (or a restarted
/// worker asks for samples again).
fn wait_for_ack(
    sub: &RecordedSubscriber,
    acks: &mut Acks,
    target: u64,
    rewinder: &mut Rewinder,
) -> anyhow::Result<AckWait> {
    if acks.acked.is_some_and(|a| a >= target) {
        return Ok(AckWait::Acked);
    }
    if let Some(r) = rewinder.request(true)? {
        acks.rewind = Some(r);
        return Ok(AckWait::Rewind);
    }
    acks.target = target;
    let tick = Duration::from_millis(100);
    acks.stalled_for = Duration::ZERO;
    acks.stalled = false;
    let mut request_error = None;
    let mut lp = EventLoop::new();
    lp.watch(sub, Some(tick), |a: &mut Acks, ev| match ev {
        StreamEvent::Sample(e) => {
            // The recording holds everything up to `e.seq`: all of ours up
            // to there (a restart that resumed behind the recording sends
            // what is already recorded; the worker drops it, and the
            // recorder's progress acknowledges it).
            let s = e.seq.min(a.sent);
            if a.acked.is_none_or(|x| s > x) {
                a.acked = Some(s);
                a.silent_for = Duration::ZERO;
                a.released = 0;
            }
            if a.acked.is_some_and(|x| x >= a.target) {
                Flow::Stop
            } else {
                Flow::Continue
            }
        }
        StreamEvent::DeadlineMissed => {
            a.silent_for += tick;
            a.stalled_for += tick;
            match rewinder.request(true) {
                Ok(Some(r)) => {
                    a.rewind = Some(r);
                    return Flow::Stop;
                }
                Ok(None) => {}
                Err(e) => {
                    request_error = Some(e);
                    return Flow::Stop;
                }
            }
            if a.silent_for >= ACK_PATIENCE {
                Flow::Stop
            } else if a.stalled_for >= STALL_RELEASE && a.released < STALL_MAX {
                a.stalled = true;
                Flow::Stop
            } else {
                Flow::Continue
            }
        }
        StreamEvent::Publisher(_) => Flow::Continue,
    });
    let exit = lp.run(acks).context("waiting for acknowledgements")?;
    drop(lp);
    if let Some(e) = request_error {
        return Err(e);
    }
    if exit == LoopExit::Stopped && acks.rewind.is_some() {
        return Ok(AckWait::Rewind);
    }
    if exit == LoopExit::Stopped && acks.acked.is_some_and(|a| a >= target) {
        return Ok(AckWait::Acked);
    }
    if exit == LoopExit::Stopped && acks.stalled {
        acks.released += STALL_BURST;
        return Ok(AckWait::Stalled);
    }
    Ok(AckWait::GaveUp)
}

/// Takes the acknowledgements that have arrived, without waiting: a paced
/// acquisition must keep its estimate subscription drained, or its full
/// buffer would hold the worker back (the estimate stream has backpressure).
fn drain_acks(sub: &RecordedSubscriber, acks: &mut Acks) -> anyhow::Result<()> {
    sub.drain(|e| {
        let s = e.seq.min(acks.sent);
        if acks.acked.is_none_or(|x| s > x) {
            acks.acked = Some(s);
            acks.silent_for = Duration::ZERO;
            acks.released = 0;
        }
    })
    .context("reading acknowledgements")?;
    Ok(())
}

/// Publishes everything `transport` delivers, then the end-of-stream marker.
/// Returns early (without the marker) on SIGINT/SIGTERM.
pub fn run(
    station: &Station,
    cfg: &AcquireConfig,
    transport: &mut dyn Transport,
) -> anyhow::Result<AcquireReport> {
    incline_ipc::install_termination_handler();
    let node = station
        .create_node(&format!("acquire/{}", cfg.sensor))
        .context("creating the acquisition node")?;
    let publisher = RawPublisher::open(&node, &cfg.sensor).map_err(|e| {
        anyhow::Error::new(e).context(format!("raw publisher for {:?}", cfg.sensor))
    })?;
    let open_ack = |seg: &String| {
        RecordedSubscriber::open(&node, seg).map_err(|e| {
            anyhow::Error::new(e).context(format!("acknowledgement subscriber for {seg:?}"))
        })
    };
    // Paced, the acknowledgements matter only at the end (the recording of
    // the end-of-stream marker): subscribing then (the stream's history
    // holds the latest progress) spares the publisher a notification and
    // this process a wake-up per sample. At full speed they pace the replay.
    let ack = match &cfg.ack_segment {
        Some(seg) if cfg.speed == Speed::Max && !transport.is_live() => Some(open_ack(seg)?),
        _ => None,
    };
    if cfg.speed == Speed::Max && ack.is_none() {
        tracing::warn!(
            sensor = %cfg.sensor,
            "--speed max without --ack-segment may overrun the worker"
        );
    }
    let mut report = AcquireReport::default();
    if cfg.wait_subscribers > 0
        && !incline_process::wait_for_subscribers::<RawSample>(
            &node,
            &cfg.sensor,
            cfg.wait_subscribers,
            SUBSCRIBER_TIMEOUT,
        )?
    {
        if termination_requested() {
            return Ok(report);
        }
        if !transport.is_live() {
            anyhow::bail!(
                "no {} subscriber(s) on {:?} after {SUBSCRIBER_TIMEOUT:?}",
                cfg.wait_subscribers,
                cfg.sensor
            );
        }
        // A device is read (and recorded raw) even without its worker.
        tracing::warn!(
            sensor = %cfg.sensor,
            waited_s = SUBSCRIBER_TIMEOUT.as_secs_f64(),
            "no worker subscribed; reading the device anyway"
        );
    }

    let mut acks = Acks {
        acked: None,
        target: 0,
        sent: 0,
        silent_for: Duration::ZERO,
        released: 0,
        stalled_for: Duration::ZERO,
        stalled: false,
        rewind: None,
    };
    let mut rewinder = Rewinder {
        sub: match &cfg.rewind_segment {
            Some(seg) => Some(ResumeSubscriber::open(&node, seg).map_err(|e| {
                anyhow::Error::new(e).context(format!("resume subscriber for {seg:?}"))
            })?),
            None => None,
        },
        ring: VecDeque::with_capacity(if cfg.rewind_segment.is_some() {
            cfg.rewind_depth
        } else {
            0
        }),
        depth: cfg.rewind_depth,
        started_ns: monotonic_ns(),
        served: 0,
        last_poll: Instant::now(),
        resent: 0,
    };
    // Where the samples let go on a stall have brought the window.
    let mut let_go_to: u64 = 0;
    let start = Instant::now();
    let mut t0: Option<f64> = None;
    // seq is the sample's index in the sensor's stream: a resumed source
    // continues its numbering.
    let first_seq = transport.first_seq();
    let mut seq: u64 = first_seq;
    acks.sent = seq;
    let publish = |raw: RawSample| {
        publisher
            .publish_with(raw, |r| r.acq_send_ns = monotonic_ns())
            .map_err(|e| anyhow::Error::new(e).context("publishing a raw sample"))
    };
    // At full speed, samples go out in bursts with one notification each
    // (a notification is a system call); paced, every sample is announced.
    // At full speed they also travel in batches (one shared-memory sample
    // per `BATCH_LEN` raw samples).
    let live = transport.is_live();
    let burst = matches!(cfg.speed, Speed::Max) && !live;
    let mut unannounced = 0usize;
    let mut batch: Vec<RawSample> = Vec::with_capacity(BATCH_LEN);
    let mut batch_read_ns = 0u64;
    let send_batch = |batch: &mut Vec<RawSample>, n: &mut usize| -> anyhow::Result<()> {
        if !batch.is_empty() {
            let now = monotonic_ns();
            publisher
                .send_batch(batch, |r| r.acq_send_ns = now)
                .map_err(|e| anyhow::Error::new(e).context("publishing raw samples"))?;
            *n += batch.len();
            batch.clear();
        }
        Ok(())
    };
    let announce = |batch: &mut Vec<RawSample>, n: &mut usize| -> anyhow::Result<()> {
        send_batch(batch, n)?;
        if *n > 0 {
            *n = 0;
            publisher
                .notify_subscribers()
                .map_err(|e| anyhow::Error::new(e).context("notifying raw subscribers"))?;
        }
        Ok(())
    };
    while let Some(ts) = transport
        .next_sample()
        .with_context(|| format!("reading {}", transport.describe()))?
    {
        // Liveness (cheap; a clock read per 64 samples).
        if seq.is_multiple_of(64) {
            incline_ipc::heartbeat::beat();
        }
        // A restarted worker's request (a clock read per 16 samples, or per
        // sample of a live device).
        if live || seq.is_multiple_of(16) {
            if let Some(r) = rewinder.request(false)? {
                announce(&mut batch, &mut unannounced)?;
                rewinder.serve(&publisher, &cfg.sensor, &r, seq)?;
            }
        }
        // A live transport ends its stream itself on SIGTERM, after the
        // samples it has already read (and recorded raw): those are
        // published too, so the raw recording and the estimates agree.
        // (At full speed a look per 16 samples: the look takes a lock.)
        if !live && (!burst || seq.is_multiple_of(16)) && termination_requested() {
            report.elapsed_s = start.elapsed().as_secs_f64();
            transport.published(seq - batch.len() as u64, true, false);
            return Ok(report);
        }
        let speed = if live { Speed::Factor(1.0) } else { cfg.speed };
        match speed {
            Speed::Factor(_) if live => {}
            Speed::Factor(f) if ts.sample.t.is_finite() => {
                let t0 = *t0.get_or_insert(ts.sample.t);
                let due = Duration::try_from_secs_f64(((ts.sample.t - t0) / f).max(0.0))
                    .unwrap_or(Duration::ZERO);
                let now = start.elapsed();
                if due > now {
                    // In steps, beating: a long pause in a recording is
                    // not a hang.
                    incline_ipc::heartbeat::sleep_beating(due - now);
                }
                if let Some(sub) = &ack {
                    drain_acks(sub, &mut acks)?;
                }
            }
            Speed::Factor(_) => {}
            Speed::Max => {
                if let Some(sub) = &ack {
                    if seq - first_seq >= ACK_WINDOW && seq >= let_go_to {
                        let need = seq - ACK_WINDOW;
                        if acks.acked.is_none_or(|a| a < need) {
                            announce(&mut batch, &mut unannounced)?;
                            match wait_for_ack(sub, &mut acks, seq - ACK_WINDOW / 2, &mut rewinder)?
                            {
                                AckWait::Acked => {}
                                AckWait::Rewind => {
                                    if let Some(r) = acks.rewind.take() {
                                        rewinder.serve(&publisher, &cfg.sensor, &r, seq)?;
                                    }
                                }
                                AckWait::Stalled => {
                                    let_go_to = seq + STALL_BURST;
                                    tracing::debug!(
                                        sensor = %cfg.sensor,
                                        seq,
                                        released = acks.released,
                                        "acknowledgements stalled: letting samples go"
                                    );
                                }
                                AckWait::GaveUp => {
                                    transport.published(seq, true, false);
                                    if termination_requested() {
                                        return Ok(report);
                                    }
                                    anyhow::bail!(
                                        "no estimates from {:?} for {ACK_PATIENCE:?}: is the worker running?",
                                        cfg.ack_segment
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }
        let mut raw = convert::raw_sample(cfg.sensor_id, ts.device_counter, &ts.sample, ts.flags);
        if let Some(temp) = ts.temperature_c.filter(|t| t.is_finite()) {
            raw.temperature_c = temp;
            raw.flags |= raw_flags::HAS_TEMPERATURE;
        }
        raw.seq = seq;
        raw.host_recv_ns = if ts.host_recv_ns > 0 {
            ts.host_recv_ns
        } else if burst {
            // At full speed a batch's samples are read together: one clock
            // read for the batch, taken at its first sample's read.
            if batch.is_empty() {
                batch_read_ns = monotonic_ns();
            }
            batch_read_ns
        } else {
            monotonic_ns()
        };
        rewinder.keep(&raw);
        if burst {
            batch.push(raw);
            if batch.len() >= BATCH_LEN {
                send_batch(&mut batch, &mut unannounced)?;
            }
            if unannounced >= BURST {
                announce(&mut batch, &mut unannounced)?;
            }
        } else {
            publish(raw)?;
        }
        seq += 1;
        acks.sent = seq;
        report.samples += 1;
        transport.published(seq - batch.len() as u64, false, false);
    }
    announce(&mut batch, &mut unannounced)?;
    let mut end = RawSample::end_of_stream(cfg.sensor_id, seq);
    end.host_recv_ns = monotonic_ns();
    rewinder.keep(&end);
    publish(end)?;
    transport.published(seq, true, true);
    acks.sent = seq + 1;
    report.ended = true;
    report.elapsed_s = start.elapsed().as_secs_f64();
    let ack = match (ack, &cfg.ack_segment) {
        (Some(a), _) => Some(a),
        (None, Some(seg)) if !transport.is_live() => Some(open_ack(seg)?),
        (None, _) => None,
    };
    if let Some(sub) = &ack {
        let mut end = wait_for_ack(sub, &mut acks, seq, &mut rewinder)?;
        while matches!(end, AckWait::Stalled | AckWait::Rewind) {
            if let Some(r) = acks.rewind.take() {
                rewinder.serve(&publisher, &cfg.sensor, &r, seq + 1)?;
            }
            end = wait_for_ack(sub, &mut acks, seq, &mut rewinder)?;
        }
        if end != AckWait::Acked && !termination_requested() {
            tracing::warn!(
                sensor = %cfg.sensor,
                waited_s = ACK_PATIENCE.as_secs_f64(),
                "end of stream not acknowledged"
            );
        }
    }
    Ok(report)
}
