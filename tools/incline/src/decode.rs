//! `incline decode`: a device byte stream (a capture, or an incline raw
//! recording) to CSV, one row per decoded sample, through the same passive
//! host-side decoder acquisition runs ([`ProtocolSettings::passive`]).
//!
//! Why: a capture of a misbehaving device, or a recorded day, must be
//! inspectable with the very code that read it live, without a station.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use incline_devices::hid_sensor::{ReportDescriptor, ReportKind};
use incline_devices::protocols::{ProtocolKind, ProtocolSettings};
use incline_devices::rawrec::{self, BlockKind, RawReport, Session, SessionHeader};
use incline_devices::shimmer::{ShimmerDecoder, ShimmerSettings};
use incline_devices::stream::{DeviceSample, LinkState, Protocol, Rejections};
use incline_devices::xbus::{XbusDecoder, XbusSettings};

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

/// One decoded sample and where it came from.
struct Row {
    sample: DeviceSample,
    host_unix_ns: Option<i64>,
    session: usize,
    rate_hz: Option<f64>,
}

/// The passive host side, with `finish` where the decoder has one.
enum Decoder {
    Xbus(Box<XbusDecoder>),
    Shimmer(Box<ShimmerDecoder>),
    Other(Box<dyn Protocol>),
}

impl Decoder {
    fn new(settings: &ProtocolSettings, descriptor: Option<&[u8]>) -> anyhow::Result<Self> {
        let d = match settings {
            // The same as `ProtocolSettings::passive`, kept concrete for
            // `finish`.
            ProtocolSettings::Xbus(s) => {
                s.validate().map_err(anyhow::Error::msg)?;
                Decoder::Xbus(Box::new(XbusDecoder::new(XbusSettings {
                    configure: false,
                    ..s.clone()
                })))
            }
            ProtocolSettings::Shimmer(s) => {
                Decoder::Shimmer(Box::new(ShimmerDecoder::new(ShimmerSettings {
                    configure: false,
                    ..s.clone()
                })?))
            }
            other => Decoder::Other(other.passive(descriptor).map_err(|e| {
                if other.kind() == ProtocolKind::HidSensor && descriptor.is_none() {
                    anyhow::anyhow!(
                        "{e}: give --descriptor FILE (e.g. /sys/class/hidraw/hidrawN/device/report_descriptor), \
                         or decode a raw recording whose session header holds it"
                    )
                } else {
                    anyhow::Error::msg(e)
                }
            })?),
        };
        if let LinkState::Failed(m) = d.protocol().state() {
            let advice = d.protocol().advice().unwrap_or_default();
            bail!("{} cannot decode: {m}. {advice}", settings.kind());
        }
        Ok(d)
    }

    fn protocol(&self) -> &dyn Protocol {
        match self {
            Decoder::Xbus(d) => d.as_ref(),
            Decoder::Shimmer(d) => d.as_ref(),
            Decoder::Other(d) => d.as_ref(),
        }
    }

    fn protocol_mut(&mut self) -> &mut dyn Protocol {
        match self {
            Decoder::Xbus(d) => d.as_mut(),
            Decoder::Shimmer(d) => d.as_mut(),
            Decoder::Other(d) => d.as_mut(),
        }
    }

    fn connect(&mut self) {
        let mut sink = Vec::new();
        self.protocol_mut().on_connect(&mut sink);
    }

    fn push(&mut self, bytes: &[u8], out: &mut Vec<DeviceSample>) {
        let mut sink = Vec::new();
        self.protocol_mut().push(bytes, out, &mut sink);
    }

    /// End of a stream: decode what the decoder still holds back.
    fn finish(&mut self, out: &mut Vec<DeviceSample>, ends_with_newline: bool) {
        match self {
            Decoder::Xbus(d) => d.finish(out),
            Decoder::Shimmer(d) => d.finish(out),
            Decoder::Other(d) => {
                // A last text line without its line end.
                if d.name() == ProtocolKind::Line.name() && !ends_with_newline {
                    d.push(b"\n", out, &mut Vec::new());
                }
            }
        }
    }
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

/// Input reports of a HID capture, back to back.
fn split_reports<'a>(
    bytes: &'a [u8],
    descriptor: &[u8],
    report_len: Option<usize>,
) -> anyhow::Result<Vec<&'a [u8]>> {
    if let Some(n) = report_len {
        if n == 0 {
            bail!("--report-len must be at least 1");
        }
        return Ok(bytes.chunks(n).collect());
    }
    let d = ReportDescriptor::parse(descriptor)
        .map_err(|e| anyhow::anyhow!("HID report descriptor: {e}"))?;
    let mut out = Vec::new();
    if !d.uses_report_ids {
        let Some(n) = d.report_len(ReportKind::Input, 0).filter(|n| *n > 0) else {
            bail!("the HID report descriptor declares no input report; give --report-len N");
        };
        return Ok(bytes.chunks(n).collect());
    }
    let mut rest = bytes;
    while let Some(&id) = rest.first() {
        // An ID the descriptor does not declare: one byte, rejected by the
        // decoder, and the next byte is tried as a report start.
        let n = d
            .report_len(ReportKind::Input, id)
            .filter(|n| *n > 0)
            .unwrap_or(1)
            .min(rest.len());
        let (report, tail) = rest.split_at(n);
        out.push(report);
        rest = tail;
    }
    Ok(out)
}

#[derive(Default)]
struct Outcome {
    rows: Vec<Row>,
    rejections: Rejections,
    advice: Vec<String>,
    notes: Vec<String>,
}

impl Outcome {
    fn take(&mut self, session: usize, host: Option<i64>, rate: Option<f64>, s: Vec<DeviceSample>) {
        self.rows.extend(s.into_iter().map(|sample| Row {
            sample,
            host_unix_ns: host,
            session,
            rate_hz: rate,
        }));
    }

    fn end(&mut self, d: &Decoder) {
        self.rejections.merge(d.protocol().rejections());
        if let Some(a) = d.protocol().advice() {
            if !self.advice.contains(&a) {
                self.advice.push(a);
            }
        }
    }
}

fn decode_capture(
    args: &DecodeArgs,
    bytes: &[u8],
    src: &SettingsSource,
) -> anyhow::Result<Outcome> {
    let settings = src.resolve(args.protocol, None)?;
    let descriptor = args
        .descriptor
        .as_deref()
        .map(read_descriptor)
        .transpose()?;
    let mut d = Decoder::new(&settings, descriptor.as_deref())?;
    let mut o = Outcome::default();
    let mut out = Vec::new();
    d.connect();
    if let (ProtocolKind::HidSensor, Some(desc)) = (args.protocol, descriptor.as_deref()) {
        for report in split_reports(bytes, desc, args.report_len)? {
            d.push(report, &mut out);
        }
    } else {
        for c in bytes.chunks(args.chunk.max(1)) {
            d.push(c, &mut out);
        }
    }
    d.finish(&mut out, bytes.last() == Some(&b'\n'));
    let rate = d.protocol().rate_hz();
    o.take(0, None, rate, out);
    o.end(&d);
    Ok(o)
}

fn decode_recording(
    args: &DecodeArgs,
    sessions: &[Session],
    src: &SettingsSource,
) -> anyhow::Result<Outcome> {
    let cli_descriptor = args
        .descriptor
        .as_deref()
        .map(read_descriptor)
        .transpose()?;
    let mut o = Outcome::default();
    for (i, s) in sessions.iter().enumerate() {
        let header: Option<&SessionHeader> = s.header.as_ref();
        if let Some(h) = header {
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
            o.notes.push(format!(
                "session {i} has no readable header: decoded with {}",
                if args.settings.is_some() || !args.set.is_empty() {
                    "the given settings"
                } else {
                    "default settings"
                }
            ));
        }
        let settings = src
            .resolve(args.protocol, header.map(|h| h.settings_toml.as_str()))
            .with_context(|| format!("session {i} of the recording"))?;
        let descriptor = cli_descriptor
            .as_deref()
            .or_else(|| header.and_then(|h| h.hid_descriptor.as_deref()));
        let mut d = Decoder::new(&settings, descriptor)
            .with_context(|| format!("session {i} of the recording"))?;
        d.connect();
        let mut out = Vec::new();
        let mut last_host = s.unix_ns;
        let mut ends_with_newline = true;
        let mut to_device = 0u64;
        for b in &s.blocks {
            match b.kind {
                BlockKind::FromDevice => {
                    d.push(&b.data, &mut out);
                    if let Some(&last) = b.data.last() {
                        ends_with_newline = last == b'\n';
                    }
                    last_host = Some(b.unix_ns);
                    let rate = d.protocol().rate_hz();
                    o.take(i, last_host, rate, std::mem::take(&mut out));
                }
                BlockKind::Connected => d.connect(),
                BlockKind::Disconnected => {
                    d.finish(&mut out, ends_with_newline);
                    ends_with_newline = true;
                    let rate = d.protocol().rate_hz();
                    o.take(i, last_host, rate, std::mem::take(&mut out));
                }
                BlockKind::ToDevice => to_device += 1,
                BlockKind::Session | BlockKind::Note | BlockKind::Unknown(_) => {}
            }
        }
        d.finish(&mut out, ends_with_newline);
        let rate = d.protocol().rate_hz();
        o.take(i, last_host, rate, out);
        o.end(&d);
        if to_device > 0 {
            o.notes.push(format!(
                "session {i}: {to_device} blocks of bytes sent to the device ignored"
            ));
        }
    }
    Ok(o)
}

fn opt(w: &mut impl Write, v: Option<f64>) -> std::io::Result<()> {
    match v {
        Some(x) => write!(w, ",{x}"),
        None => w.write_all(b","),
    }
}

fn write_csv(path: &Path, rows: &[Row], recording: bool) -> anyhow::Result<()> {
    let gyr = rows.iter().any(|r| r.sample.gyr.is_some());
    let temp = rows.iter().any(|r| r.sample.temperature_c.is_some());
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    let write = |w: &mut std::io::BufWriter<std::fs::File>| -> std::io::Result<()> {
        w.write_all(b"t,packet_counter,ax,ay,az")?;
        if gyr {
            w.write_all(b",wx,wy,wz")?;
        }
        if temp {
            w.write_all(b",temp_c")?;
        }
        w.write_all(b",missing_before,corrupt_before")?;
        if recording {
            w.write_all(b",host_s,session")?;
        }
        w.write_all(b"\n")?;
        for r in rows {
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
            if gyr {
                for k in 0..3 {
                    opt(w, s.gyr.map(|g| g[k]))?;
                }
            }
            if temp {
                opt(w, s.temperature_c)?;
            }
            write!(w, ",{},{}", s.missing_before, u8::from(s.corrupt_before))?;
            if recording {
                opt(w, host_s)?;
                write!(w, ",{}", r.session)?;
            }
            w.write_all(b"\n")?;
        }
        w.flush()
    };
    write(&mut w).with_context(|| format!("writing {}", path.display()))
}

/// Runs `incline decode`.
pub fn run(args: &DecodeArgs) -> anyhow::Result<()> {
    let bytes =
        std::fs::read(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let src = SettingsSource::from_args(args)?;
    let recording = rawrec::looks_like_raw_recording(&bytes);
    let mut raw_report: Option<(usize, RawReport)> = None;
    let o = if recording {
        let (sessions, report) = rawrec::read_all(&bytes);
        raw_report = Some((sessions.len(), report));
        decode_recording(args, &sessions, &src)?
    } else {
        decode_capture(args, &bytes, &src)?
    };

    let n = o.rows.len();
    let with_acc = o.rows.iter().filter(|r| r.sample.acc.is_some()).count();
    let with_gyr = o.rows.iter().filter(|r| r.sample.gyr.is_some()).count();
    let gaps = o
        .rows
        .iter()
        .filter(|r| r.sample.missing_before > 0)
        .count();
    let missing: u64 = o.rows.iter().map(|r| r.sample.missing_before).sum();
    let what = if recording {
        "raw recording"
    } else {
        "capture"
    };
    eprintln!(
        "{}: {} {what}, {} bytes: {n} samples ({with_acc} with acceleration, {with_gyr} with rate of turn)",
        args.input.display(),
        args.protocol,
        bytes.len()
    );
    eprintln!("  gaps: {gaps} ({missing} samples missing)");
    eprintln!("  rejected: {}", o.rejections);
    if let Some((sessions, r)) = raw_report {
        eprintln!("  recording: {sessions} sessions, {r}");
    }
    for note in &o.notes {
        eprintln!("  note: {note}");
    }
    let fails = n == 0 || with_acc == 0;
    if !fails {
        for a in &o.advice {
            eprintln!("  advice: {a}");
        }
    }
    let advice = if o.advice.is_empty() {
        String::new()
    } else {
        format!(": {}", o.advice.join("; "))
    };
    if n == 0 {
        bail!(
            "no sample decoded from {} as {} (rejected: {}){advice}",
            args.input.display(),
            args.protocol,
            o.rejections
        );
    }
    if with_acc == 0 {
        bail!(
            "{n} samples decoded from {} but none carries acceleration; nothing written{}",
            args.input.display(),
            if advice.is_empty() {
                ": check the device's output configuration".to_string()
            } else {
                advice
            }
        );
    }
    if with_acc < n {
        eprintln!(
            "  note: {} samples carry no acceleration (empty ax,ay,az)",
            n - with_acc
        );
    }
    write_csv(&args.output, &o.rows, recording)?;
    eprintln!("  wrote {} rows to {}", n, args.output.display());
    Ok(())
}
