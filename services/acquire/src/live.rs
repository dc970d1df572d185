//! Live devices: a [`Link`] (a serial port, a HID device) carries bytes, a
//! device [`Protocol`] (`incline_devices`) turns them into samples, and
//! [`LiveTransport`] keeps the two going for days: it opens the link,
//! runs the protocol's configuration exchange, reconnects with capped
//! backoff after an unplug or I/O error (the outage is flagged as a gap on
//! the first sample after it), maps the device's clock onto one continuous
//! timeline across device restarts, and, when asked, records every byte it
//! reads and writes in the raw recording format (`incline_devices::rawrec`)
//! so that a recorded day replays through the same decoder.
//!
//! Why the split: reconnecting, timing and recording are the same for every
//! device; what differs is how bytes move (the link) and what they mean (the
//! protocol, pure and tested alone).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use incline_devices::protocols::ProtocolSettings;
use incline_devices::stream::{DeviceSample, LinkState, Protocol, Rejections};
use incline_devices::timeline::{MappedSample, SampleMapper, TimelineState};
use incline_ipc::{monotonic_ns, termination_requested};
use incline_layout::raw_flags;

use crate::rawsink::{BlockKind, RawSink};
use crate::{Transport, TransportSample};
use anyhow::Context;
use incline_process::device_file::DeviceFile;

/// What one read from a link found.
#[derive(Debug)]
pub enum ReadOutcome {
    /// This many bytes (for HID: one whole report) are in the buffer.
    Data(usize),
    /// Nothing arrived within the link's poll period.
    Idle,
    /// The link is gone (unplugged, hung up, I/O error): why.
    Closed(LinkClosed),
}

/// Why a link stopped delivering bytes (the transport disconnects, says
/// why, and reconnects).
#[derive(Debug, thiserror::Error)]
pub enum LinkClosed {
    /// Read before it was opened (or after it was closed).
    #[error("not open")]
    NotOpen,
    /// The other end hung up (a serial read of 0 bytes: end of file).
    #[error("end of file (hung up)")]
    HungUp,
    /// An I/O error of the port.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// An error of the device's library (hidapi).
    #[error("{0}")]
    Device(Box<dyn std::error::Error + Send + Sync>),
}

/// A byte link to a device.
pub trait Link {
    /// What the link is, for messages (port path, HID ids).
    fn describe(&self) -> String;
    /// Opens the link; an error means "not there (yet)" and is retried.
    fn open(&mut self) -> anyhow::Result<()>;
    /// Closes the link (idempotent).
    fn close(&mut self);
    /// Waits up to the link's poll period (tens of ms) for bytes.
    fn read(&mut self, buf: &mut [u8]) -> ReadOutcome;
    /// Writes all of `data` (a link that is not open: `NotConnected`).
    fn write(&mut self, data: &[u8]) -> std::io::Result<()>;
    /// The HID report descriptor of the open device (HID links only).
    fn hid_descriptor(&self) -> Option<Vec<u8>> {
        None
    }
}

/// Reconnection and timing settings of a live source.
#[derive(Debug, Clone)]
pub struct LiveConfig {
    /// The device protocol and its settings.
    pub protocol: ProtocolSettings,
    /// First delay before a reconnection attempt, doubled after every failed
    /// one up to `reconnect_max`.
    pub reconnect_initial: Duration,
    /// Longest delay between reconnection attempts (a replugged device is
    /// found within about this long).
    pub reconnect_max: Duration,
    /// A connected device silent for this long is taken as gone (closed and
    /// reopened).
    pub silence_timeout: Duration,
    /// Record the raw transport bytes here (appended; crash-safe blocks).
    pub record_raw: Option<std::path::PathBuf>,
    /// Where the bytes come from, for the raw recording's session header.
    pub source: String,
    /// The protocol's settings as given (TOML text), for the raw
    /// recording's session header.
    pub settings_text: String,
    /// The sensor's name, for the raw recording's session header.
    pub sensor: String,
    /// Where the time line's state is kept across restarts
    /// ([`TimelineState`]), if anywhere.
    pub timeline_state: Option<std::path::PathBuf>,
    /// Where the devices seen on the port are noted
    /// ([`incline_process::device_file`]), if anywhere.
    pub device_file: Option<std::path::PathBuf>,
}

impl LiveConfig {
    /// Defaults: reconnect after 0.1 s, at most every 1 s; 5 s of silence
    /// ends a connection; no raw recording.
    pub fn new(protocol: ProtocolSettings, source: String) -> Self {
        Self {
            protocol,
            reconnect_initial: Duration::from_millis(100),
            reconnect_max: Duration::from_secs(1),
            silence_timeout: Duration::from_secs(5),
            record_raw: None,
            source,
            settings_text: String::new(),
            sensor: String::new(),
            timeline_state: None,
            device_file: None,
        }
    }
}

/// What a live transport has seen, for reports.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LiveStats {
    /// Successful connections (the first one included).
    pub connects: u64,
    /// Connections lost.
    pub disconnects: u64,
    /// Samples delivered.
    pub samples: u64,
    /// Samples the device counter says are missing (plus outages, counted
    /// once each).
    pub gaps: u64,
    /// Decoded samples without acceleration (not published).
    pub without_acceleration: u64,
    /// Rejected frames of every connection, by reason.
    pub rejections: Rejections,
}

/// A device reached through a [`Link`] and decoded by its protocol, as an
/// acquisition [`Transport`].
pub struct LiveTransport<L: Link> {
    link: L,
    cfg: LiveConfig,
    protocol: Option<Box<dyn Protocol>>,
    connected: bool,
    backoff: Duration,
    next_attempt: Instant,
    open_error_reported: bool,
    last_data: Instant,
    queue: VecDeque<(DeviceSample, u64)>,
    /// Samples already mapped (those flushed at a disconnection).
    ready: VecDeque<TransportSample>,
    /// Host time of the last bytes read (for samples flushed later).
    last_recv_ns: u64,
    /// The decoder was flushed at the end of the stream.
    flushed: bool,
    decoded: Vec<DeviceSample>,
    to_device: Vec<u8>,
    buf: Vec<u8>,
    mapper: SampleMapper,
    stats: LiveStats,
    session_rejections: Rejections,
    sink: Option<RawSink>,
    failed_reported: bool,
    /// The device identifier last said (the protocol's, e.g. an Xsens
    /// DeviceID read during the configuration).
    device_id_said: Option<String>,
    /// The devices noted on the port ([`LiveConfig::device_file`]).
    devices: Option<DeviceFile>,
    /// The connection and identifier the samples were last checked against.
    device_checked: Option<(u64, Option<String>)>,
    last_report: Instant,
    /// The state file ([`LiveState`]), and what was last written to it.
    timeline_file: Option<std::fs::File>,
    timeline_written: Option<LiveState>,
    /// The predecessor's time line, for the first session header.
    continues: Option<TimelineState>,
    /// The seq of this run's first sample: after every sample the runs
    /// before read (so those they read and did not get recorded show as
    /// missing, and are counted).
    first_seq: u64,
}

/// What a live acquisition keeps across its restarts: where its time line
/// stands and the seq after the last sample it read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveState {
    /// The time line after the last sample read.
    pub timeline: TimelineState,
    /// The seq the next sample gets.
    pub next_seq: u64,
}

impl LiveState {
    /// Fixed-length text (the time as its bits: exact).
    pub fn to_line(&self) -> String {
        format!(
            "{:016x} {:020} {:020}\n",
            self.timeline.last_t.to_bits(),
            self.timeline.last_host_ns,
            self.next_seq
        )
    }

    /// Reads [`Self::to_line`]'s text.
    pub fn from_line(text: &str) -> Option<Self> {
        let mut w = text.split_whitespace();
        let t = f64::from_bits(u64::from_str_radix(w.next()?, 16).ok()?);
        let host = w.next()?.parse().ok()?;
        let next_seq = w.next()?.parse().ok()?;
        t.is_finite().then_some(Self {
            timeline: TimelineState {
                last_t: t,
                last_host_ns: host,
            },
            next_seq,
        })
    }
}

impl<L: Link> LiveTransport<L> {
    /// A transport over `link`; nothing is opened until the first sample is
    /// asked for. The raw recording (if configured) is opened here: a path
    /// that cannot be written is a configuration error.
    pub fn new(link: L, cfg: LiveConfig) -> anyhow::Result<Self> {
        cfg.protocol.validate().map_err(|e| {
            incline_process::config_err(anyhow::anyhow!("{} settings: {e}", cfg.protocol.kind()))
        })?;
        let sink = match &cfg.record_raw {
            Some(p) => Some(RawSink::open(p).map_err(incline_process::config_err)?),
            None => None,
        };
        let mut mapper = SampleMapper::new();
        let (timeline_file, before) = match &cfg.timeline_state {
            Some(p) => open_timeline_state(p)?,
            None => (None, None),
        };
        if let Some(b) = before {
            tracing::info!(sensor = %cfg.sensor, last_t = b.timeline.last_t, next_seq = b.next_seq, "continuing the time line and the numbering of the acquisition before");
            mapper.continue_from(b.timeline);
        }
        let devices = cfg.device_file.as_deref().map(|p| {
            match incline_process::device_file::load(p) {
                Ok(Some(f)) if f.sensor == cfg.sensor => f,
                Ok(Some(f)) => {
                    tracing::warn!(sensor = %cfg.sensor, file = %p.display(), of = %f.sensor, "the device file is of another sensor: started again");
                    DeviceFile::new(&cfg.sensor)
                }
                Ok(None) => DeviceFile::new(&cfg.sensor),
                Err(e) => {
                    tracing::warn!(sensor = %cfg.sensor, error = format!("{e:#}"), "unusable device file: started again");
                    DeviceFile::new(&cfg.sensor)
                }
            }
        });
        let now = Instant::now();
        Ok(Self {
            devices,
            device_checked: None,
            timeline_file,
            timeline_written: before,
            continues: before.map(|b| b.timeline),
            first_seq: before.map_or(0, |b| b.next_seq),
            link,
            backoff: cfg.reconnect_initial,
            cfg,
            protocol: None,
            connected: false,
            next_attempt: now,
            open_error_reported: false,
            last_data: now,
            queue: VecDeque::new(),
            ready: VecDeque::new(),
            last_recv_ns: 0,
            flushed: false,
            decoded: Vec::new(),
            to_device: Vec::new(),
            buf: vec![0u8; 4096],
            mapper,
            stats: LiveStats::default(),
            session_rejections: Rejections::default(),
            sink,
            failed_reported: false,
            device_id_said: None,
            last_report: now,
        })
    }

    /// What the transport has seen so far.
    pub fn stats(&self) -> LiveStats {
        let mut s = self.stats.clone();
        s.samples = self.mapper.samples;
        s.gaps = self.mapper.gaps;
        s.without_acceleration = self.mapper.without_acceleration;
        if let Some(p) = &self.protocol {
            s.rejections.merge(p.rejections());
        }
        s
    }

    /// The link (for tests and reports).
    pub fn link(&self) -> &L {
        &self.link
    }

    fn log(&self, msg: &str) {
        tracing::info!(sensor = %self.cfg.sensor, device = %self.link.describe(), "{msg}");
    }

    fn warn(&self, msg: &str) {
        tracing::warn!(sensor = %self.cfg.sensor, device = %self.link.describe(), "{msg}");
    }

    fn record(&mut self, kind: BlockKind, data: &[u8]) {
        self.record_at(kind, monotonic_ns(), data);
    }

    fn record_at(&mut self, kind: BlockKind, host_ns: u64, data: &[u8]) {
        if let Some(sink) = &mut self.sink {
            if let Err(e) = sink.block(kind, host_ns, data) {
                tracing::error!(
                    sensor = %self.cfg.sensor,
                    device = %self.link.describe(),
                    error = format!("{e:#}"),
                    "raw recording stopped"
                );
                self.sink = None;
            }
        }
    }

    fn send_pending(&mut self) -> bool {
        if self.to_device.is_empty() {
            return true;
        }
        let data = std::mem::take(&mut self.to_device);
        self.record(BlockKind::ToDevice, &data);
        match self.link.write(&data) {
            Ok(()) => true,
            Err(e) => {
                self.disconnect(&format!("write failed: {e}"));
                false
            }
        }
    }

    fn try_connect(&mut self) {
        match self.link.open() {
            Ok(()) => {
                let desc = self.link.hid_descriptor();
                let protocol = match self.cfg.protocol.host(desc.as_deref()) {
                    Ok(p) => p,
                    Err(e) => {
                        self.warn(&format!("cannot decode this device: {e}"));
                        self.link.close();
                        self.schedule_retry();
                        return;
                    }
                };
                self.connected = true;
                self.stats.connects += 1;
                self.backoff = self.cfg.reconnect_initial;
                self.open_error_reported = false;
                self.failed_reported = false;
                self.last_data = Instant::now();
                if self.stats.connects > 1 {
                    self.log(&format!("reconnected (connection {})", self.stats.connects));
                } else {
                    self.log("connected");
                }
                // This process's first session says where the time line
                // of the one before stood (a replay continues as it did).
                let continues = self.continues.take();
                if let Some(sink) = &mut self.sink {
                    if let Err(e) = sink.session(
                        self.cfg.protocol.kind().name(),
                        &self.cfg.settings_text,
                        &self.cfg.sensor,
                        &self.cfg.source,
                        desc.as_deref(),
                        continues,
                    ) {
                        self.warn(&format!("raw recording stopped: {e:#}"));
                        self.sink = None;
                    }
                }
                self.record(BlockKind::Connected, &[]);
                let mut p = protocol;
                p.on_connect(&mut self.to_device);
                self.protocol = Some(p);
                self.session_rejections = Rejections::default();
                self.send_pending();
            }
            Err(e) => {
                if !self.open_error_reported {
                    self.warn(&format!(
                        "not available ({e:#}); retrying every ≤ {:?}",
                        self.cfg.reconnect_max
                    ));
                    self.open_error_reported = true;
                }
                self.schedule_retry();
            }
        }
    }

    fn schedule_retry(&mut self) {
        self.next_attempt = Instant::now() + self.backoff;
        self.backoff = (self.backoff * 2).min(self.cfg.reconnect_max);
    }

    fn disconnect(&mut self, why: &str) {
        if !self.connected {
            return;
        }
        self.warn(&format!("connection lost: {why}"));
        self.record(BlockKind::Disconnected, why.as_bytes());
        if let Some(sink) = &mut self.sink {
            let _ = sink.sync();
        }
        self.link.close();
        self.connected = false;
        self.stats.disconnects += 1;
        if let Some(mut p) = self.protocol.take() {
            // What the decoder still holds back (a last complete frame it
            // would confirm with the next byte) is delivered, as a replay of
            // the raw recording does at the `Disconnected` block.
            // Mapped now, before the outage is noted (the next sample is
            // the one after the gap).
            p.finish(&mut self.decoded);
            let flushed: Vec<DeviceSample> = self.decoded.drain(..).collect();
            let recv = self.last_recv_ns;
            while let Some((d, r)) = self.queue.pop_front() {
                if let Some(t) = self.convert(d, r) {
                    self.ready.push_back(t);
                }
            }
            for d in flushed {
                if let Some(t) = self.convert(d, recv) {
                    self.ready.push_back(t);
                }
            }
            self.stats.rejections.merge(p.rejections());
        }
        self.mapper.connection_lost();
        self.backoff = self.cfg.reconnect_initial;
        self.schedule_retry();
    }

    /// Reads once (or waits for a reconnection attempt); decoded samples go
    /// to the queue.
    fn pump(&mut self) {
        if !self.connected {
            let now = Instant::now();
            if now < self.next_attempt {
                std::thread::sleep((self.next_attempt - now).min(Duration::from_millis(50)));
                return;
            }
            self.try_connect();
            return;
        }
        let mut buf = std::mem::take(&mut self.buf);
        let outcome = self.link.read(&mut buf);
        match outcome {
            ReadOutcome::Data(n) => {
                let recv_ns = monotonic_ns();
                self.last_recv_ns = recv_ns;
                let data = buf.get(..n).unwrap_or(&[]);
                self.last_data = Instant::now();
                if let Some(p) = &mut self.protocol {
                    p.push(data, &mut self.decoded, &mut self.to_device);
                }
                // Mapped at once, and the state saved before the bytes are
                // recorded: a successor numbers after every sample read
                // here, so one this run reads and does not get recorded is
                // a counted gap, never a silent one.
                let decoded: Vec<DeviceSample> = self.decoded.drain(..).collect();
                for d in decoded {
                    if let Some(t) = self.convert(d, recv_ns) {
                        self.ready.push_back(t);
                    }
                }
                self.save_timeline();
                self.record_at(BlockKind::FromDevice, recv_ns, data);
                self.buf = buf;
                self.send_pending();
            }
            ReadOutcome::Idle => {
                self.buf = buf;
                let idle = self.last_data.elapsed();
                if let Some(p) = &mut self.protocol {
                    p.on_idle(idle.as_secs_f64(), &mut self.to_device);
                }
                self.send_pending();
                if idle >= self.cfg.silence_timeout {
                    self.disconnect(&format!("silent for {:.1} s", idle.as_secs_f64()));
                }
            }
            ReadOutcome::Closed(why) => {
                self.buf = buf;
                self.disconnect(&why.to_string());
            }
        }
        // Who is on the port: said once per identifier (a reconnection to
        // another device says the new one).
        if let Some(id) = self.protocol.as_ref().and_then(|p| p.device_id()) {
            if self.device_id_said.as_deref() != Some(id) {
                tracing::info!(
                    sensor = %self.cfg.sensor,
                    device = %self.link.describe(),
                    device_id = id,
                    "the device said its identifier"
                );
                self.device_id_said = Some(id.to_string());
            }
        }
        if let Some(p) = &self.protocol {
            if let LinkState::Failed(msg) = p.state() {
                if !self.failed_reported {
                    self.warn(&format!("device not working: {msg}"));
                    self.failed_reported = true;
                }
                self.disconnect("protocol failed");
            }
        }
        self.report_periodically();
    }

    fn report_periodically(&mut self) {
        if self.last_report.elapsed() < Duration::from_secs(60) {
            return;
        }
        self.last_report = Instant::now();
        if let Some(p) = &self.protocol {
            if p.rejections() != &self.session_rejections {
                self.session_rejections = p.rejections().clone();
                self.log(&format!(
                    "rejected frames this connection: {}",
                    p.rejections()
                ));
            }
            if let Some(a) = p.advice() {
                self.log(&a);
            }
        }
        if let Some(sink) = &mut self.sink {
            let _ = sink.sync();
        }
    }

    /// Writes the time line's state when it moved (one small write in
    /// place, no sync: it must survive the process, not a power cut).
    fn save_timeline(&mut self) {
        let Some(f) = &self.timeline_file else {
            return;
        };
        let Some(timeline) = self.mapper.state() else {
            return;
        };
        let st = LiveState {
            timeline,
            next_seq: self.first_seq + self.mapper.samples,
        };
        if self.timeline_written == Some(st) {
            return;
        }
        use std::os::unix::fs::FileExt;
        if let Err(e) = f.write_all_at(st.to_line().as_bytes(), 0) {
            tracing::warn!(sensor = %self.cfg.sensor, error = %e, "time line state not kept");
            self.timeline_file = None;
            return;
        }
        self.timeline_written = Some(st);
    }

    fn convert(&mut self, d: DeviceSample, recv_ns: u64) -> Option<TransportSample> {
        let mut s = self.mapper.convert(&d, recv_ns).map(transport_sample);
        if let Some(t) = &mut s {
            if self.devices.is_some() && self.device_changed() {
                t.flags |= raw_flags::DEVICE_NOTED;
            }
        }
        if s.is_none() && self.mapper.without_acceleration == 1 {
            let advice = self
                .protocol
                .as_ref()
                .and_then(|p| p.advice())
                .unwrap_or_else(|| "configure the device to send acceleration".into());
            self.warn(&format!("a sample without acceleration: {advice}"));
        }
        s
    }
}

impl<L: Link> LiveTransport<L> {
    /// Whether the sample just mapped comes from another device than the
    /// one the device file names last (a new connection's first sample, or
    /// the first after the device said its identifier): if so it is noted,
    /// from this sample's seq on, before the sample is published. Samples
    /// flushed at a disconnection (the protocol gone) are the connection's
    /// own.
    fn device_changed(&mut self) -> bool {
        let Some(p) = &self.protocol else {
            return false;
        };
        let id = p.device_id();
        let connection = self.stats.connects;
        if let Some((c, checked)) = &self.device_checked {
            if *c == connection && checked.as_deref() == id {
                return false;
            }
        }
        let id = id.map(str::to_string);
        self.device_checked = Some((connection, id.clone()));
        let Some(devices) = &mut self.devices else {
            return false;
        };
        let from_seq = (self.first_seq + self.mapper.samples).saturating_sub(1);
        // The same unit as noted last: nothing new, unless that note is
        // ahead of this sample (a predecessor killed between noting and
        // keeping its numbering: this seq comes again).
        if devices
            .current()
            .is_some_and(|d| d.device_id == id && d.from_seq <= from_seq)
        {
            return false;
        }
        devices.note(incline_process::device_file::DeviceEntry {
            from_seq,
            device_id: id.clone(),
            connection,
            noted_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        });
        tracing::info!(
            sensor = %self.cfg.sensor,
            device = %self.link.describe(),
            device_id = id.as_deref().unwrap_or("(none said)"),
            from_seq,
            "device noted for the samples from here on"
        );
        if let Some(path) = &self.cfg.device_file {
            // Unwritten, a calibrating worker keeps the device it had.
            if let Err(e) = incline_process::device_file::save(path, devices) {
                tracing::warn!(sensor = %self.cfg.sensor, error = format!("{e:#}"), "device file not written");
            }
        }
        true
    }
}

impl<L: Link> Transport for LiveTransport<L> {
    fn describe(&self) -> String {
        self.link.describe()
    }

    fn is_live(&self) -> bool {
        true
    }

    fn first_seq(&self) -> u64 {
        self.first_seq
    }

    fn summary(&self) -> Option<String> {
        let s = self.stats();
        Some(format!(
            "{} connections, {} lost, {} samples, {} gaps, {} without acceleration; rejected frames: {}",
            s.connects, s.disconnects, s.samples, s.gaps, s.without_acceleration, s.rejections
        ))
    }

    fn next_sample(&mut self) -> anyhow::Result<Option<TransportSample>> {
        loop {
            // Liveness: every read waits at most its poll period.
            incline_ipc::heartbeat::beat();
            if let Some(t) = self.ready.pop_front() {
                return Ok(Some(t));
            }
            while let Some((d, recv)) = self.queue.pop_front() {
                if let Some(s) = self.convert(d, recv) {
                    return Ok(Some(s));
                }
            }
            if termination_requested() {
                // The end of the stream: what the decoder holds back is
                // delivered first (as at the end of a replayed raw file).
                if let Some(p) = &mut self.protocol {
                    if !self.flushed {
                        self.flushed = true;
                        p.finish(&mut self.decoded);
                        for s in self.decoded.drain(..) {
                            self.queue.push_back((s, self.last_recv_ns));
                        }
                        continue;
                    }
                }
                if let Some(sink) = &mut self.sink {
                    let _ = sink.sync();
                }
                self.save_timeline();
                return Ok(None);
            }
            // Samples mapped on a disconnection or at the end.
            self.save_timeline();
            self.pump();
        }
    }
}

impl<L: Link> Drop for LiveTransport<L> {
    fn drop(&mut self) {
        if let Some(sink) = &mut self.sink {
            let _ = sink.sync();
        }
        self.link.close();
    }
}

/// Opens (creating) the time line state file at `path` and reads the state
/// a predecessor left there. An unreadable state is said and ignored (the
/// time line then starts from the device's time).
fn open_timeline_state(
    path: &std::path::Path,
) -> anyhow::Result<(Option<std::fs::File>, Option<LiveState>)> {
    use std::io::Read;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating {}", dir.display()))
            .map_err(incline_process::config_err)?;
    }
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))
        .map_err(incline_process::config_err)?;
    let mut text = String::new();
    let state = match f.read_to_string(&mut text) {
        Ok(0) => None,
        Ok(_) => {
            let st = LiveState::from_line(&text);
            if st.is_none() {
                tracing::warn!(file = %path.display(), "unreadable time line state: the time line starts from the device's time");
            }
            st
        }
        Err(e) => {
            tracing::warn!(file = %path.display(), error = %e, "time line state not read");
            None
        }
    };
    Ok((Some(f), state))
}

/// The acquisition sample of a mapped device sample.
pub fn transport_sample(m: MappedSample) -> TransportSample {
    let mut flags = 0;
    if m.gap_before {
        flags |= raw_flags::GAP_BEFORE;
    }
    if m.corrupt_before {
        flags |= raw_flags::CORRUPT_SKIPPED_BEFORE;
    }
    TransportSample {
        sample: m.sample,
        flags,
        device_counter: m.device_counter,
        temperature_c: m.temperature_c,
        host_recv_ns: m.host_ns,
    }
}
