//! `incline decode`: a device byte stream (a capture, or an incline raw
//! recording) to CSV, one row per decoded sample, through the same passive
//! host-side decoder acquisition runs ([`ProtocolSettings::passive`]).
//!
//! Why: a capture of a misbehaving device, or a recorded day, must be
//! inspectable with the very code that read it live, without a station.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use incline_devices::hid_sensor::{ReportDescriptor, ReportKind};
use incline_devices::protocols::{ProtocolKind, ProtocolSettings};
use incline_devices::rawrec::{self, HeaderError, RawReport};
use incline_devices::replay::{
    Decoded, DecoderLifetime, RawReplay, ReplayUser, SessionEnd, SessionStart,
};
use incline_devices::stream::{DeviceSample, LinkState, Protocol, Rejections};

const AFTER_HELP: &str = "\
FILE is either
  - the raw bytes a device sent (a capture, e.g. `cat /dev/ttyUSB0 > capture.bin`,
    or a logic-analyser/serial-monitor dump): decoded as one stream, pushed in
    chunks of --chunk bytes; or
  - an incline raw recording (recognised by its block magic, whatever its name):
    the bytes read from the device (from_device blocks) are decoded session by
    session, with each session's protocol settings and HID report descriptor
    taken from its header (--settings / --descriptor override them), and the
    host time of each read gives the host_s column. Bytes written to the
    device are ignored; a reconnect restarts the decoder as acquisition does.
    A torn tail (the last block cut off by a crash) and damaged blocks are
    skipped and counted on stderr.

The decoder is the protocol's passive host side: nothing is sent, what arrives
is decoded. xbus takes the device's stored output configuration as it comes;
shimmer learns its layout and calibration from the inquiry and calibration
responses in the stream (a capture that starts mid-stream needs `channels` and
`rate_hz` settings); line needs `columns` etc. when the lines are not
`t,ax,ay,az`; hid-sensor needs the report descriptor.

hid-sensor: decode a raw recording (one input report per block, descriptor in
its header), or raw bytes holding input reports back to back with --descriptor
FILE (binary, as /sys/class/hidraw/hidrawN/device/report_descriptor, or hex
text). Reports are split by the descriptor (report ID -> length) or every N
bytes with --report-len N.

Settings: --settings FILE.toml holds the protocol's settings table (the keys of
the sensor's table in a station file, e.g. `channels = [0, 1, 2]` and
`rate_hz = 51.2` for shimmer, `columns = [\"counter\", \"ax\", \"ay\", \"az\"]` and
`acc_scale = 9.80665` for line); --set KEY=VALUE (repeatable, a TOML value)
overrides single keys. Unknown keys and bad values are errors naming the key.

Output: a header line, then one row per sample in stream order:
  t              s: device time (the device's clock), else host time (host_s),
                 else packet_counter / nominal rate; empty when none is known
  packet_counter the device's own counter (unwrapped; for devices without one,
                 the index of the report or line)
  ax,ay,az       specific force, m/s^2 (empty for a sample without it)
  wx,wy,wz       rate of turn, rad/s (only when some sample has it)
  temp_c         temperature, degrees C (only when some sample has it)
  missing_before samples lost just before this one (from the counter)
  corrupt_before 1 when rejected bytes or frames came just before this sample
  host_s,session raw recordings only: host wall-clock time of the read that
                 completed the sample (s since 1970, UTC), and the session
                 index (0-based; a new session starts at each station start)
Numbers are printed as the shortest text that reads back to the same value, so
decoded values are exact. The file is what `incline estimate` reads (columns by
name).

On stderr: the number of samples, gaps and samples missing, rejected frames by
reason, for raw recordings the block report, and the protocol's advice when the
stream looks wrong.

Exit status 1 (and no output file written) when FILE cannot be read, the
settings are bad, the protocol needs what is missing (hid-sensor without a
descriptor), no sample was decoded, or no decoded sample carries acceleration
(the advice says what to configure, e.g. add Acceleration 0x4020 to an Xsens
output configuration). Samples without acceleration among others are written
with empty ax,ay,az.

Examples:
  incline decode --protocol xbus capture.bin -o samples.csv
  incline decode --protocol shimmer --set 'channels=[0,1,2]' --set rate_hz=51.2 mid-stream.bin -o s.csv
  incline decode --protocol line --set time_scale=0.001 --set acc_scale=9.80665 arduino.txt -o s.csv
  incline decode --protocol hid-sensor recordings/trunk.raw -o trunk.csv
  incline decode --protocol hid-sensor --descriptor report_descriptor --report-len 8 reports.bin -o s.csv";

/// Arguments of `incline decode`.
#[derive(Debug, clap::Args)]
#[command(after_long_help = AFTER_HELP)]
pub struct DecodeArgs {
    /// Protocol of the bytes: xbus, shimmer, hid-sensor or line.
    #[arg(long)]
    pub protocol: ProtocolKind,
    /// The captured bytes, or an incline raw recording (see below).
    pub input: PathBuf,
    /// Output CSV (one row per decoded sample).
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// The protocol's settings table, TOML (for a raw recording: instead of
    /// the settings in its session headers).
    #[arg(long, value_name = "FILE.toml")]
    pub settings: Option<PathBuf>,
    /// Sets one settings key (a TOML value; text that is not TOML is taken
    /// as a string), over --settings or the recording's settings. Repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// hid-sensor: the report descriptor, binary or hex text (for a raw
    /// recording: instead of the one in its session headers).
    #[arg(long, value_name = "FILE")]
    pub descriptor: Option<PathBuf>,
    /// hid-sensor, raw bytes: every input report is N bytes (default: the
    /// lengths the descriptor declares, by report ID).
    #[arg(long, value_name = "N")]
    pub report_len: Option<usize>,
    /// Bytes pushed to the decoder at a time for a capture (as a serial
    /// port delivers them; the decoders give the same samples for any
    /// chunking).
    #[arg(long, value_name = "BYTES", default_value_t = 1024)]
    pub chunk: usize,
}

/// The passive host side of `settings` (nothing is sent, what arrives is
/// decoded), refused when it cannot decode at all.
fn passive_decoder(
    settings: &ProtocolSettings,
    descriptor: Option<&[u8]>,
) -> anyhow::Result<Box<dyn Protocol>> {
    let d = settings.passive(descriptor).map_err(|e| {
        if settings.kind() == ProtocolKind::HidSensor && descriptor.is_none() {
            anyhow::anyhow!(
                "{e}: give --descriptor FILE (e.g. /sys/class/hidraw/hidrawN/device/report_descriptor), \
                 or decode a raw recording whose session header holds it"
            )
        } else {
            anyhow::Error::msg(e)
        }
    })?;
    if let LinkState::Failed(m) = d.state() {
        let advice = d.advice().unwrap_or_default();
        bail!("{} cannot decode: {m}. {advice}", settings.kind());
    }
    Ok(d)
}

/// Where settings come from (besides a recording's session header).
struct SettingsSource {
    file: Option<(PathBuf, toml::Table)>,
    overrides: toml::Table,
}

impl SettingsSource {
    fn from_args(args: &DecodeArgs) -> anyhow::Result<Self> {
        let file = match &args.settings {
            None => None,
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading settings {}", p.display()))?;
                let t: toml::Table = text
                    .parse()
                    .with_context(|| format!("settings {}", p.display()))?;
                Some((p.clone(), t))
            }
        };
        let mut overrides = toml::Table::new();
        for kv in &args.set {
            let Some((k, v)) = kv.split_once('=') else {
                bail!("--set {kv:?}: expected KEY=VALUE");
            };
            let (k, v) = (k.trim(), v.trim());
            if k.is_empty() {
                bail!("--set {kv:?}: the key is empty");
            }
            let value = match format!("v = {v}").parse::<toml::Table>() {
                Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(v.to_string())),
                Err(_) => toml::Value::String(v.to_string()),
            };
            overrides.insert(k.to_string(), value);
        }
        Ok(Self { file, overrides })
    }

    /// The settings for `kind`: the file's (or else `recorded`'s, the TOML
    /// text of a session header), then the overrides.
    fn resolve(
        &self,
        kind: ProtocolKind,
        recorded: Option<&str>,
    ) -> anyhow::Result<ProtocolSettings> {
        let (mut table, origin) = match (&self.file, recorded) {
            (Some((p, t)), _) => (t.clone(), format!("settings {}", p.display())),
            (None, Some(text)) if !text.trim().is_empty() => (
                text.parse::<toml::Table>()
                    .context("the settings in the recording's session header")?,
                "the recording's session header settings".to_string(),
            ),
            _ => (toml::Table::new(), format!("{kind} settings")),
        };
        for (k, v) in &self.overrides {
            table.insert(k.clone(), v.clone());
        }
        let origin = if self.overrides.is_empty() {
            origin
        } else {
            format!("{origin} with --set")
        };
        let settings =
            ProtocolSettings::deserialize(kind, toml::Value::Table(table)).map_err(|e| {
                let msg = e.to_string();
                let msg: Vec<&str> = msg
                    .lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty())
                    .collect();
                anyhow::anyhow!("{origin}: {}", msg.join(" "))
            })?;
        settings
            .validate()
            .map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
        Ok(settings)
    }
}

fn read_descriptor(path: &Path) -> anyhow::Result<Vec<u8>> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading descriptor {}", path.display()))?;
    if let Some(hex) = std::str::from_utf8(&bytes).ok().and_then(rawrec::from_hex) {
        if !hex.is_empty() {
            return Ok(hex);
        }
    }
    if bytes.is_empty() {
        bail!("descriptor {} is empty", path.display());
    }
    Ok(bytes)
}

/// One decoded sample and where it came from.
struct Row {
    sample: DeviceSample,
    host_unix_ns: Option<i64>,
    session: usize,
    rate_hz: Option<f64>,
}

/// Receives the rows of a pass as they are decoded.
type Sink<'a> = &'a mut dyn FnMut(&Row) -> std::io::Result<()>;

/// What a pass over the input found.
#[derive(Default)]
struct Stats {
    bytes: u64,
    n: u64,
    with_acc: u64,
    with_gyr: u64,
    with_temp: u64,
    gaps: u64,
    missing: u64,
    rejections: Rejections,
    advice: Vec<String>,
    notes: Vec<String>,
    sessions: usize,
    raw: Option<RawReport>,
}

struct Pass<'a> {
    stats: Stats,
    sink: Sink<'a>,
}

impl Pass<'_> {
    fn take(
        &mut self,
        session: usize,
        host: Option<i64>,
        rate_hz: Option<f64>,
        samples: &mut Vec<DeviceSample>,
    ) -> anyhow::Result<()> {
        for sample in samples.drain(..) {
            let st = &mut self.stats;
            st.n += 1;
            st.with_acc += u64::from(sample.acc.is_some());
            st.with_gyr += u64::from(sample.gyr.is_some());
            st.with_temp += u64::from(sample.temperature_c.is_some());
            st.gaps += u64::from(sample.missing_before > 0);
            st.missing += sample.missing_before;
            let row = Row {
                sample,
                host_unix_ns: host,
                session,
                rate_hz,
            };
            (self.sink)(&row).context("writing the output")?;
        }
        Ok(())
    }

    fn end(&mut self, d: &dyn Protocol) {
        self.stats.rejections.merge(d.rejections());
        if let Some(a) = d.advice() {
            if !self.stats.advice.contains(&a) {
                self.stats.advice.push(a);
            }
        }
    }
}

/// Feeds the input file to `f` in reads of at most `chunk` bytes, up to
/// `limit` bytes; returns the bytes read.
fn read_chunks(
    path: &Path,
    chunk: usize,
    limit: Option<u64>,
    mut f: impl FnMut(&[u8]) -> anyhow::Result<()>,
) -> anyhow::Result<u64> {
    let file = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut file: Box<dyn Read> = match limit {
        Some(l) => Box::new(file.take(l)),
        None => Box::new(file),
    };
    let mut buf = vec![0u8; chunk.clamp(1, 1 << 20)];
    let mut total = 0u64;
    loop {
        let n = match file.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        total += n as u64;
        f(buf.get(..n).unwrap_or(&[]))?;
    }
    Ok(total)
}

/// Whether the file is a raw recording (its start is enough to tell).
fn sniff(path: &Path) -> anyhow::Result<bool> {
    let file = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut head = Vec::new();
    file.take((rawrec::SNIFF_LEN + rawrec::HEADER_LEN) as u64)
        .read_to_end(&mut head)
        .with_context(|| format!("reading {}", path.display()))?;
    Ok(rawrec::looks_like_raw_recording(&head))
}

/// Splits a HID capture into input reports (back to back).
struct ReportSplitter {
    fixed: Option<usize>,
    by_id: Option<ReportDescriptor>,
    carry: Vec<u8>,
}

impl ReportSplitter {
    fn new(descriptor: &[u8], report_len: Option<usize>) -> anyhow::Result<Self> {
        if let Some(n) = report_len {
            if n == 0 {
                bail!("--report-len must be at least 1");
            }
            return Ok(Self {
                fixed: Some(n),
                by_id: None,
                carry: Vec::new(),
            });
        }
        let d = ReportDescriptor::parse(descriptor)
            .map_err(|e| anyhow::anyhow!("HID report descriptor: {e}"))?;
        if d.uses_report_ids {
            return Ok(Self {
                fixed: None,
                by_id: Some(d),
                carry: Vec::new(),
            });
        }
        let Some(n) = d.report_len(ReportKind::Input, 0).filter(|n| *n > 0) else {
            bail!("the HID report descriptor declares no input report; give --report-len N");
        };
        Ok(Self {
            fixed: Some(n),
            by_id: None,
            carry: Vec::new(),
        })
    }

    /// The length of the report starting with `first`: an ID the
    /// descriptor does not declare is one byte, rejected by the decoder,
    /// and the next byte is tried as a report start.
    fn len_at(&self, first: u8) -> usize {
        match (&self.fixed, &self.by_id) {
            (Some(n), _) => *n,
            (None, Some(d)) => d
                .report_len(ReportKind::Input, first)
                .filter(|n| *n > 0)
                .unwrap_or(1),
            (None, None) => 1,
        }
    }

    fn feed(&mut self, bytes: &[u8], mut f: impl FnMut(&[u8])) {
        self.carry.extend_from_slice(bytes);
        let mut pos = 0;
        while let Some(&first) = self.carry.get(pos) {
            let n = self.len_at(first);
            let Some(report) = self.carry.get(pos..pos + n) else {
                break;
            };
            f(report);
            pos += n;
        }
        self.carry.drain(..pos);
    }

    /// A partial report at the end (the decoder rejects it).
    fn finish(&mut self, mut f: impl FnMut(&[u8])) {
        if !self.carry.is_empty() {
            f(&self.carry);
            self.carry.clear();
        }
    }
}

fn capture_pass(
    args: &DecodeArgs,
    src: &SettingsSource,
    descriptor: Option<&[u8]>,
    limit: Option<u64>,
    pass: &mut Pass<'_>,
) -> anyhow::Result<()> {
    let settings = src.resolve(args.protocol, None)?;
    let mut d = passive_decoder(&settings, descriptor)?;
    let mut splitter = match (args.protocol, descriptor) {
        (ProtocolKind::HidSensor, Some(desc)) => Some(ReportSplitter::new(desc, args.report_len)?),
        _ => None,
    };
    let mut sink = Vec::new();
    d.on_connect(&mut sink);
    let mut out = Vec::new();
    let total = read_chunks(&args.input, args.chunk, limit, |bytes| {
        match splitter.as_mut() {
            Some(sp) => sp.feed(bytes, |r| d.push(r, &mut out, &mut sink)),
            None => d.push(bytes, &mut out, &mut sink),
        }
        sink.clear();
        pass.take(0, None, d.rate_hz(), &mut out)
    })?;
    if let Some(sp) = splitter.as_mut() {
        sp.finish(|r| d.push(r, &mut out, &mut sink));
    }
    // What the decoder holds back (a last text line without its line end).
    d.finish(&mut out);
    pass.take(0, None, d.rate_hz(), &mut out)?;
    pass.end(d.as_ref());
    pass.stats.bytes = total;
    Ok(())
}

/// How `incline decode` replays a raw recording ([`RawReplay`], shared
/// with the station's replay): one passive decoder per session (what it
/// learned from the stream carries over a reconnection), its settings from
/// --settings or the session header with --set over them, the descriptor
/// from --descriptor or the header; a session whose settings are bad is an
/// error, and one without a readable header is decoded with the given (or
/// default) settings and a note.
struct DecodeSessions<'a, 'p> {
    args: &'a DecodeArgs,
    src: &'a SettingsSource,
    cli_descriptor: Option<&'a [u8]>,
    pass: &'a mut Pass<'p>,
}

impl ReplayUser for DecodeSessions<'_, '_> {
    type Plan = (ProtocolSettings, Option<Vec<u8>>);
    type Skip = std::convert::Infallible;
    type Error = anyhow::Error;

    fn bad_header(&mut self, session: usize, error: &HeaderError) -> anyhow::Result<()> {
        self.pass
            .stats
            .notes
            .push(format!("session {session}: {error}"));
        Ok(())
    }

    fn start_session(
        &mut self,
        start: &SessionStart<'_>,
    ) -> anyhow::Result<Result<Self::Plan, Self::Skip>> {
        let i = start.index;
        let args = self.args;
        if let Some(h) = start.header {
            let recorded: ProtocolKind = h
                .protocol
                .parse()
                .map_err(|e| anyhow::anyhow!("session {i} of the recording: {e}"))?;
            if recorded != args.protocol {
                bail!(
                    "session {i} of the recording was made with protocol {recorded}, not {}: use --protocol {recorded}",
                    args.protocol
                );
            }
        } else {
            self.pass.stats.notes.push(format!(
                "session {i} has no readable header: decoded with {}",
                if args.settings.is_some() || !args.set.is_empty() {
                    "the given settings"
                } else {
                    "default settings"
                }
            ));
        }
        let settings = self
            .src
            .resolve(
                args.protocol,
                start.header.map(|h| h.settings_toml.as_str()),
            )
            .with_context(|| format!("session {i} of the recording"))?;
        let descriptor = self
            .cli_descriptor
            .or_else(|| start.header.and_then(|h| h.hid_descriptor.as_deref()));
        Ok(Ok((settings, descriptor.map(<[u8]>::to_vec))))
    }

    fn decoder(
        &mut self,
        session: usize,
        (settings, descriptor): &Self::Plan,
    ) -> anyhow::Result<Option<Box<dyn Protocol>>> {
        passive_decoder(settings, descriptor.as_deref())
            .with_context(|| format!("session {session} of the recording"))
            .map(Some)
    }

    fn samples(&mut self, from: &Decoded, samples: &mut Vec<DeviceSample>) -> anyhow::Result<()> {
        self.pass
            .take(from.session, from.unix_ns, from.rate_hz, samples)
    }

    fn end_session(&mut self, end: &SessionEnd<'_, Self::Skip>) -> anyhow::Result<()> {
        if end.to_device_blocks > 0 {
            self.pass.stats.notes.push(format!(
                "session {}: {} blocks of bytes sent to the device ignored",
                end.index, end.to_device_blocks
            ));
        }
        Ok(())
    }
}

fn recording_pass(
    args: &DecodeArgs,
    src: &SettingsSource,
    cli_descriptor: Option<&[u8]>,
    limit: Option<u64>,
    pass: &mut Pass<'_>,
) -> anyhow::Result<()> {
    let mut replay = RawReplay::new(DecoderLifetime::Session);
    let mut sessions = DecodeSessions {
        args,
        src,
        cli_descriptor,
        pass: &mut *pass,
    };
    let total = read_chunks(&args.input, 1 << 16, limit, |bytes| {
        replay.push(bytes, &mut sessions)
    })?;
    replay.finish(&mut sessions)?;
    let (rejections, advice) = (replay.rejections().clone(), replay.advice().to_vec());
    let (report, n_sessions) = (replay.report(), replay.sessions());
    let st = &mut pass.stats;
    st.rejections.merge(&rejections);
    for a in advice {
        if !st.advice.contains(&a) {
            st.advice.push(a);
        }
    }
    st.raw = Some(report);
    st.sessions = n_sessions;
    st.bytes = total;
    Ok(())
}

/// One pass over the input, rows to `sink`.
fn decode_pass(
    args: &DecodeArgs,
    src: &SettingsSource,
    recording: bool,
    descriptor: Option<&[u8]>,
    limit: Option<u64>,
    sink: Sink<'_>,
) -> anyhow::Result<Stats> {
    let mut pass = Pass {
        stats: Stats::default(),
        sink,
    };
    if recording {
        recording_pass(args, src, descriptor, limit, &mut pass)?;
    } else {
        capture_pass(args, src, descriptor, limit, &mut pass)?;
    }
    Ok(pass.stats)
}

/// The output file: columns chosen from what the first pass found.
struct CsvOut {
    w: std::io::BufWriter<std::fs::File>,
    gyr: bool,
    temp: bool,
    recording: bool,
}

fn opt(w: &mut impl Write, v: Option<f64>) -> std::io::Result<()> {
    match v {
        Some(x) => write!(w, ",{x}"),
        None => w.write_all(b","),
    }
}

impl CsvOut {
    fn create(path: &Path, gyr: bool, temp: bool, recording: bool) -> anyhow::Result<Self> {
        let f =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut o = Self {
            w: std::io::BufWriter::new(f),
            gyr,
            temp,
            recording,
        };
        o.header()
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(o)
    }

    fn header(&mut self) -> std::io::Result<()> {
        let w = &mut self.w;
        w.write_all(b"t,packet_counter,ax,ay,az")?;
        if self.gyr {
            w.write_all(b",wx,wy,wz")?;
        }
        if self.temp {
            w.write_all(b",temp_c")?;
        }
        w.write_all(b",missing_before,corrupt_before")?;
        if self.recording {
            w.write_all(b",host_s,session")?;
        }
        w.write_all(b"\n")
    }

    fn row(&mut self, r: &Row) -> std::io::Result<()> {
        let w = &mut self.w;
        let s = &r.sample;
        let host_s = r.host_unix_ns.map(|ns| ns as f64 * 1e-9);
        let t = s
            .device_time_s
            .or(host_s)
            .or_else(|| r.rate_hz.filter(|h| *h > 0.0).map(|h| s.counter as f64 / h));
        if let Some(t) = t {
            write!(w, "{t}")?;
        }
        write!(w, ",{}", s.counter)?;
        for k in 0..3 {
            opt(w, s.acc.map(|a| a[k]))?;
        }
        if self.gyr {
            for k in 0..3 {
                opt(w, s.gyr.map(|g| g[k]))?;
            }
        }
        if self.temp {
            opt(w, s.temperature_c)?;
        }
        write!(w, ",{},{}", s.missing_before, u8::from(s.corrupt_before))?;
        if self.recording {
            opt(w, host_s)?;
            write!(w, ",{}", r.session)?;
        }
        w.write_all(b"\n")
    }
}

/// Runs `incline decode`: a first pass counts and checks (nothing is
/// written when it fails), a second writes the rows (so that a recorded
/// day is never held in memory).
pub fn run(args: &DecodeArgs) -> anyhow::Result<()> {
    let src = SettingsSource::from_args(args)?;
    let recording = sniff(&args.input)?;
    let descriptor = args
        .descriptor
        .as_deref()
        .map(read_descriptor)
        .transpose()?;
    let mut count_only = |_: &Row| Ok(());
    let st = decode_pass(
        args,
        &src,
        recording,
        descriptor.as_deref(),
        None,
        &mut count_only,
    )?;

    let what = if recording {
        "raw recording"
    } else {
        "capture"
    };
    eprintln!(
        "{}: {} {what}, {} bytes: {} samples ({} with acceleration, {} with rate of turn)",
        args.input.display(),
        args.protocol,
        st.bytes,
        st.n,
        st.with_acc,
        st.with_gyr
    );
    eprintln!("  gaps: {} ({} samples missing)", st.gaps, st.missing);
    eprintln!("  rejected: {}", st.rejections);
    if let Some(r) = &st.raw {
        eprintln!("  recording: {} sessions, {r}", st.sessions);
    }
    for note in &st.notes {
        eprintln!("  note: {note}");
    }
    let advice = if st.advice.is_empty() {
        String::new()
    } else {
        format!(": {}", st.advice.join("; "))
    };
    if st.n == 0 {
        bail!(
            "no sample decoded from {} as {} (rejected: {}){advice}",
            args.input.display(),
            args.protocol,
            st.rejections
        );
    }
    if st.with_acc == 0 {
        bail!(
            "{} samples decoded from {} but none carries acceleration; nothing written{}",
            st.n,
            args.input.display(),
            if advice.is_empty() {
                ": check the device's output configuration".to_string()
            } else {
                advice
            }
        );
    }
    for a in &st.advice {
        eprintln!("  advice: {a}");
    }
    if st.with_acc < st.n {
        eprintln!(
            "  note: {} samples carry no acceleration (empty ax,ay,az)",
            st.n - st.with_acc
        );
    }

    let mut out = CsvOut::create(&args.output, st.with_gyr > 0, st.with_temp > 0, recording)?;
    let mut write_row = |r: &Row| out.row(r);
    // The same bytes again (a recording may be growing meanwhile).
    let second = decode_pass(
        args,
        &src,
        recording,
        descriptor.as_deref(),
        Some(st.bytes),
        &mut write_row,
    )
    .with_context(|| format!("writing {}", args.output.display()))?;
    out.w
        .flush()
        .with_context(|| format!("writing {}", args.output.display()))?;
    if second.n != st.n {
        bail!(
            "{} changed while being decoded ({} then {} samples); {} is incomplete",
            args.input.display(),
            st.n,
            second.n,
            args.output.display()
        );
    }
    eprintln!("  wrote {} rows to {}", st.n, args.output.display());
    Ok(())
}
