//! The command lines of the station's processes, as embeddable
//! [`clap::Args`] with one `run_*` per process that returns the exit code.
//!
//! Why here and not in the binaries: the same processes run as
//! `incline-acquire` / `incline-worker` / `incline-publisher` and as hidden
//! subcommands of the main `incline` binary (`incline acquire ...`), so the
//! arguments and their handling live in one place. Each `run_*` prints its
//! error (if any) to stderr and returns [`crate::EXIT_OK`],
//! [`crate::EXIT_CONFIG`] or [`crate::EXIT_RUNTIME`]; the caller exits with
//! it. Argument errors should also exit with [`crate::EXIT_CONFIG`] (see
//! [`parse_or_exit`]), so the supervisor does not restart a process whose
//! command line is wrong.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use crate::acquire::{self, AcquireConfig, FileTransport, Speed};
use crate::recorder::{self, RecorderConfig};
use crate::worker::{self, WorkerConfig};
use anyhow::Context;

use crate::{config_err, exit_code};

/// Why [`to_argv`] cannot write a command line.
#[derive(Debug, thiserror::Error)]
pub enum ArgvError {
    /// The arguments did not serialise (a path that is not UTF-8).
    #[error("arguments: {0}")]
    Serialise(#[from] serde_json::Error),
    /// A field that is no argument of the command (a programming error,
    /// caught by the round-trip tests).
    #[error("field {0:?} is not an argument")]
    NotAnArgument(String),
    /// A value with no command-line text (a nested object).
    #[error("field {0:?}: no command-line form for {1}")]
    Unwritable(String, String),
}

/// The command line that parses back to `args`: the supervisor builds the
/// typed arguments of a station process ([`AcquireArgs`], [`WorkerArgs`],
/// [`PublisherArgs`]) and passes this, so a renamed field or flag is a
/// compile error or a failed round-trip test, not a process that will not
/// start. Names come from clap itself (each field's long flag); values are
/// the fields' serde forms: text and numbers as they are, a pair as
/// `A=B`, a list as the flag repeated, a `bool` flag present when true,
/// `None` absent.
pub fn to_argv<T: clap::Args + serde::Serialize>(
    args: &T,
) -> Result<Vec<std::ffi::OsString>, ArgvError> {
    let cmd = T::augment_args(clap::Command::new("argv"));
    let serde_json::Value::Object(fields) = serde_json::to_value(args)? else {
        return Err(ArgvError::Unwritable(String::new(), "a non-struct".into()));
    };
    let text = |field: &str, v: &serde_json::Value| -> Result<String, ArgvError> {
        match v {
            serde_json::Value::String(s) => Ok(s.clone()),
            serde_json::Value::Number(n) => Ok(n.to_string()),
            serde_json::Value::Bool(b) => Ok(b.to_string()),
            // `SEGMENT=SENSOR` and the like.
            serde_json::Value::Array(parts) => Ok(parts
                .iter()
                .map(|p| match p {
                    serde_json::Value::String(s) => Ok(s.clone()),
                    serde_json::Value::Number(n) => Ok(n.to_string()),
                    other => Err(ArgvError::Unwritable(field.into(), other.to_string())),
                })
                .collect::<Result<Vec<_>, _>>()?
                .join("=")),
            other => Err(ArgvError::Unwritable(field.into(), other.to_string())),
        }
    };
    let mut out = Vec::new();
    for (field, value) in &fields {
        let arg = cmd
            .get_arguments()
            .find(|a| a.get_id().as_str() == field.as_str())
            .ok_or_else(|| ArgvError::NotAnArgument(field.clone()))?;
        let long = format!(
            "--{}",
            arg.get_long()
                .ok_or_else(|| ArgvError::NotAnArgument(field.clone()))?
        );
        // `--flag=value`, one word: a value that starts with `-` (a name,
        // a device id, TOML text) is never taken for a flag.
        match (arg.get_action(), value) {
            (_, serde_json::Value::Null) => {}
            (clap::ArgAction::SetTrue, serde_json::Value::Bool(b)) => {
                if *b {
                    out.push(long.into());
                }
            }
            (clap::ArgAction::Append, serde_json::Value::Array(items)) => {
                for item in items {
                    out.push(format!("{long}={}", text(field, item)?).into());
                }
            }
            (_, v) => out.push(format!("{long}={}", text(field, v)?).into()),
        }
    }
    Ok(out)
}

/// Parses the process's command line as `P`; on an argument error prints it
/// and exits with [`crate::EXIT_CONFIG`] (`--help` / `--version` exit 0).
pub fn parse_or_exit<P: clap::Parser>() -> P {
    match P::try_parse() {
        Ok(p) => p,
        Err(e) => {
            let _ = e.print();
            std::process::exit(if e.use_stderr() {
                crate::EXIT_CONFIG
            } else {
                crate::EXIT_OK
            });
        }
    }
}

/// `incline-acquire`: replay a recording onto a sensor's raw stream.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Serialize)]
pub struct AcquireArgs {
    /// Raw stream key of the sensor (`incline/v2/raw/<SENSOR>`).
    #[arg(long)]
    pub sensor: String,
    /// Station-wide sensor number.
    #[arg(long, default_value_t = 0)]
    pub sensor_id: u32,
    /// Source: a recording (CSV `t,ax,ay,az[,wx,wy,wz]`, Axivity `.cwa` or
    /// an incline raw recording, recognised by content).
    #[arg(long, group = "source", required_unless_present_any = ["serial", "hid", "simulate"])]
    pub file: Option<PathBuf>,
    /// Source: a simulated sensor, the recording `incline simulate` writes
    /// for these settings (JSON, the fields of a simulation's meta file),
    /// generated as it is published.
    #[arg(long, group = "source", value_name = "JSON")]
    pub simulate: Option<String>,
    /// With --file or --simulate: keep the replay's position in this file
    /// (JSON, written at most every second and at the end) and continue
    /// from it when started again (`state_dir/sources/<sensor>.json` under
    /// a station).
    #[arg(long, value_name = "PATH")]
    pub position: Option<PathBuf>,
    /// Source: a serial port (prefer /dev/serial/by-id/... names), decoded
    /// with `--protocol`.
    #[arg(long, group = "source")]
    pub serial: Option<PathBuf>,
    /// Source: a USB-HID sensor, `VID:PID[:SERIAL]` (hex ids), or `fake`
    /// (an emulated accelerometer in this process, for tests and demos).
    #[arg(long, group = "source")]
    pub hid: Option<String>,
    /// Device protocol of a serial or HID source: xbus, shimmer, line,
    /// hid-sensor.
    #[arg(long)]
    pub protocol: Option<incline_devices::protocols::ProtocolKind>,
    /// The protocol's settings as TOML text (the station file's
    /// `[sensor.settings]` table).
    #[arg(long, default_value = "")]
    pub settings: String,
    /// Serial baud rate.
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// Serial data bits.
    #[arg(long, default_value_t = 8)]
    pub data_bits: u8,
    /// Serial parity: none, odd, even.
    #[arg(long, default_value = "none")]
    pub parity: String,
    /// Serial stop bits.
    #[arg(long, default_value_t = 1)]
    pub stop_bits: u8,
    /// Serial flow control: none, software, hardware.
    #[arg(long, default_value = "none")]
    pub flow_control: String,
    /// Record the raw transport bytes of a serial or HID source here
    /// (appended, checksummed blocks; `incline decode` and `--file` replay
    /// them).
    #[arg(long)]
    pub record_raw: Option<PathBuf>,
    /// Keep the time line's state here (a live source): a restarted
    /// acquisition continues the time line after the last sample of the
    /// one before, and says so in its raw recording.
    #[arg(long)]
    pub timeline_state: Option<PathBuf>,
    /// Longest wait between reconnection attempts, s.
    #[arg(long, default_value_t = 1.0)]
    pub reconnect_max_s: f64,
    /// Sample rate of the fake HID device, Hz.
    #[arg(long, default_value_t = 100.0)]
    pub fake_rate: f64,
    /// `max` (as fast as the pipeline takes) or N (N x real time).
    #[arg(long, default_value = "1")]
    pub speed: Speed,
    /// Segment whose estimates acknowledge this sensor's samples (needed for
    /// a lossless `--speed max`).
    #[arg(long)]
    pub ack_segment: Option<String>,
    /// Segment whose restarted worker may ask for samples again (default:
    /// `--ack-segment`): acquisition keeps its last samples for it.
    #[arg(long)]
    pub rewind_segment: Option<String>,
    /// That segment's worker checkpoint: a resumed recording or simulation
    /// starts no later than the first sample after it, so a worker that
    /// resumes from it (a station restarted) misses nothing.
    #[arg(long, value_name = "PATH")]
    pub rewind_checkpoint: Option<PathBuf>,
    /// Samples kept to send again to a restarted worker (0: none).
    #[arg(long, default_value_t = acquire::REWIND_DEPTH)]
    pub rewind_depth: usize,
    /// Wait for this many raw subscribers before publishing.
    #[arg(long, default_value_t = 1)]
    pub wait_subscribers: usize,
}

impl AcquireArgs {
    /// The arguments of sensor `sensor` (number `sensor_id`) with every
    /// other one at its command-line default and no source yet: the
    /// supervisor fills in the rest.
    pub fn new(sensor: &str, sensor_id: u32) -> Self {
        Self {
            sensor: sensor.to_string(),
            sensor_id,
            file: None,
            simulate: None,
            position: None,
            serial: None,
            hid: None,
            protocol: None,
            settings: String::new(),
            baud: 115_200,
            data_bits: 8,
            parity: "none".into(),
            stop_bits: 1,
            flow_control: "none".into(),
            record_raw: None,
            timeline_state: None,
            reconnect_max_s: 1.0,
            fake_rate: 100.0,
            speed: Speed::Factor(1.0),
            ack_segment: None,
            rewind_segment: None,
            rewind_checkpoint: None,
            rewind_depth: acquire::REWIND_DEPTH,
            wait_subscribers: 1,
        }
    }
}

/// `incline-worker`: filter one sensor's raw samples into one segment's
/// estimates.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Serialize)]
pub struct WorkerArgs {
    /// Raw stream key of the sensor (`incline/v2/raw/<SENSOR>`).
    #[arg(long)]
    pub sensor: String,
    /// Estimate stream key of the segment (default: the sensor key).
    #[arg(long)]
    pub segment: Option<String>,
    /// Station-wide segment number.
    #[arg(long)]
    pub segment_id: u32,
    /// Sample rate of the sensor, Hz.
    #[arg(long)]
    pub rate: f64,
    /// Filter parameters (TOML, the keys of `incline estimate --params`).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Calibration checkpoint (JSON; resumed from if present).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// No incline publisher records this segment: write checkpoints when
    /// made (by default each waits until the segment's recording has the
    /// rows it covers, so a crash of both never loses rows between them).
    #[arg(long)]
    pub unrecorded: bool,
    /// Calibrate gain, offset and temperature drift online and feed the
    /// filter calibrated acceleration (as `incline estimate --calibrate`).
    #[arg(long)]
    pub calibrate: bool,
    /// Calibration settings (TOML, the keys of `incline calibrate
    /// --calibration`; with --calibrate).
    #[arg(long, requires = "calibrate")]
    pub calibration: Option<PathBuf>,
    /// The physical sensor whose calibration this is: its device id or
    /// serial (default: the sensor key).
    #[arg(long, requires = "calibrate")]
    pub device: Option<String>,
    /// The sensor's calibration file (JSON: written while calibrating, read
    /// at start when the checkpoint does not carry this device's
    /// calibration).
    #[arg(long, requires = "calibrate")]
    pub calibration_file: Option<PathBuf>,
}

/// `incline-publisher`: record estimate streams to CSV files and, with
/// `--metrics`, serve them to Prometheus.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Serialize)]
pub struct PublisherArgs {
    /// Directory of the recordings.
    #[arg(long)]
    pub dir: PathBuf,
    /// Estimate stream keys to record (repeat for several segments).
    #[arg(long = "segment", required = true)]
    pub segments: Vec<String>,
    /// Serve Prometheus metrics at `http://ADDR/metrics` while recording
    /// (the station passes `127.0.0.1:PORT`; bind elsewhere only on
    /// purpose: the endpoint has no authentication). Port 0 picks a free
    /// port; the bound address is printed to stderr.
    #[arg(long, value_name = "ADDR")]
    pub metrics: Option<SocketAddr>,
    /// The supervisor's status file (JSON `{"restarts": {"<process>":
    /// <count>, ...}, "hangs": {..}}`), read on every scrape into
    /// `incline_process_restarts_total` and `incline_hangs_total`; missing
    /// or unreadable: ignored.
    #[arg(long, value_name = "PATH")]
    pub status_file: Option<PathBuf>,
    /// The sensor label of a segment's metrics, `SEGMENT=SENSOR` (repeat
    /// per segment; default: the segment name).
    #[arg(long = "sensor-of", value_name = "SEGMENT=SENSOR", value_parser = parse_sensor_of)]
    pub sensor_of: Vec<(String, String)>,
    /// A calibrating segment's calibration file, `SEGMENT=PATH` (repeat per
    /// segment), read on every scrape into the `incline_calibration_*`
    /// metrics; missing or unreadable: the figures are NaN.
    #[arg(long = "calibration-of", value_name = "SEGMENT=PATH", value_parser = parse_calibration_of)]
    pub calibration_of: Vec<(String, PathBuf)>,
    /// Write the run's figures here as JSON, every minute and when the
    /// recording ends: rows per segment and the latency per stage over every
    /// row since this process started (`{"segments": {..}, "stages":
    /// {"end_to_end": {"samples", "p50_us", "p99_us", "p999_us", "max_us"},
    /// ..}}`), through a temporary file renamed into place.
    #[arg(long, value_name = "PATH")]
    pub latency_report: Option<PathBuf>,
    /// Split each segment's recording into a file per UTC `day` or `hour`
    /// (`DIR/<segment>/<date>.csv`), or keep one file (`never`:
    /// `DIR/<segment>.csv`).
    #[arg(long, default_value = "never")]
    pub rotate: crate::recording::Rotation,
    /// `zstd` (`.csv.zst`, one independent frame per write) or `none`.
    #[arg(long, default_value = "none")]
    pub compression: crate::recording::Compression,
    /// zstd level (1..=19).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(i32).range(1..=19))]
    pub zstd_level: i32,
    /// Remove rotated periods older than this many days.
    #[arg(long)]
    pub keep_days: Option<u32>,
    /// Convert each closed period to Parquet (`<date>.parquet`); the
    /// journal is removed once the Parquet file is written, synced, read
    /// back and verified.
    #[arg(long)]
    pub parquet: bool,
    /// The clock that places rows in periods: `host` (the stream anchored to
    /// UTC at its first row) or `device` (the rows' time is UTC).
    #[arg(long, default_value = "host")]
    pub period_clock: crate::recording::PeriodClock,
    /// Station-wide number of a segment, `SEGMENT=ID` (repeat per segment;
    /// default: its position).
    #[arg(long = "segment-id", value_name = "SEGMENT=ID", value_parser = parse_segment_id)]
    pub segment_ids: Vec<(String, u32)>,
    /// Exit once every segment's stream has ended (a replay). Without it
    /// the publisher records and serves /metrics until SIGINT/SIGTERM.
    #[arg(long)]
    pub exit_at_end: bool,
}

fn parse_segment_id(s: &str) -> Result<(String, u32), String> {
    match s.split_once('=') {
        Some((seg, id)) if !seg.is_empty() => id
            .parse()
            .map(|id| (seg.to_string(), id))
            .map_err(|_| format!("expected SEGMENT=ID with a number, got {s:?}")),
        _ => Err(format!("expected SEGMENT=ID, got {s:?}")),
    }
}

fn parse_calibration_of(s: &str) -> Result<(String, PathBuf), String> {
    match s.split_once('=') {
        Some((seg, path)) if !seg.is_empty() && !path.is_empty() => {
            Ok((seg.to_string(), PathBuf::from(path)))
        }
        _ => Err(format!("expected SEGMENT=PATH, got {s:?}")),
    }
}

fn parse_sensor_of(s: &str) -> Result<(String, String), String> {
    match s.split_once('=') {
        Some((seg, sensor)) if !seg.is_empty() && !sensor.is_empty() => {
            Ok((seg.to_string(), sensor.to_string()))
        }
        _ => Err(format!("expected SEGMENT=SENSOR, got {s:?}")),
    }
}

/// Environment variable naming the file a station process writes its fatal
/// error to (one line, `{error:#}`) before it exits non-zero: set by the
/// supervisor, which shows the child's own cause instead of a bare exit
/// code.
pub const FATAL_FILE_ENV: &str = "INCLINE_FATAL_FILE";

/// The exit code of a `run_*`, after printing the error and, when the
/// supervisor asked for it ([`FATAL_FILE_ENV`]), writing it to its file.
fn finish(result: anyhow::Result<()>) -> i32 {
    let code = exit_code(&result);
    if let Err(e) = &result {
        if let Some(path) = std::env::var_os(FATAL_FILE_ENV).filter(|p| !p.is_empty()) {
            // Best effort: the error is on stderr already.
            let _ = std::fs::write(&path, format!("{e:#}\n"));
        }
    }
    code
}

/// Runs `incline-acquire`; returns the exit code.
pub fn run_acquire(args: AcquireArgs) -> i32 {
    incline_telemetry::log::init("incline-acquire");
    tracing::debug!(args = ?args, "starting");
    finish(acquire_main(args))
}

/// Runs `incline-worker`; returns the exit code.
pub fn run_worker(args: WorkerArgs) -> i32 {
    incline_telemetry::log::init("incline-worker");
    tracing::debug!(args = ?args, "starting");
    finish(worker_main(args))
}

/// Runs `incline-publisher`; returns the exit code.
pub fn run_publisher(args: PublisherArgs) -> i32 {
    incline_telemetry::log::init("incline-publisher");
    tracing::debug!(args = ?args, "starting");
    finish(publisher_main(args))
}

/// The transport an acquisition's arguments name.
pub fn transport_from_args(args: &AcquireArgs) -> anyhow::Result<Box<dyn acquire::Transport>> {
    use incline_devices::protocols::{ProtocolKind, ProtocolSettings};
    let settings = |kind: ProtocolKind| -> anyhow::Result<(ProtocolSettings, String)> {
        let table = toml::Deserializer::parse(&args.settings)
            .map_err(|e| config_err(anyhow::anyhow!("--settings: {e}")))?;
        let s = ProtocolSettings::deserialize(kind, table)
            .map_err(|e| config_err(anyhow::anyhow!("{kind} settings: {e}")))?;
        Ok((s, args.settings.clone()))
    };
    let live_cfg = |protocol: ProtocolSettings, text: String, source: String| {
        let mut c = crate::live::LiveConfig::new(protocol, source);
        c.settings_text = text;
        c.sensor = args.sensor.clone();
        c.record_raw = args.record_raw.clone();
        c.timeline_state = args.timeline_state.clone();
        c.reconnect_max =
            std::time::Duration::from_secs_f64(args.reconnect_max_s.clamp(0.05, 3600.0));
        c
    };
    let cap = args
        .rewind_checkpoint
        .as_deref()
        .and_then(|p| crate::checkpoint::resume_cap(p, &args.sensor));
    if let Some(file) = &args.file {
        return Ok(match &args.position {
            Some(p) => Box::new(FileTransport::resumable(file, &args.sensor, p, cap)?),
            None => Box::new(FileTransport::open(file)?),
        });
    }
    if let Some(json) = &args.simulate {
        let cfg: incline_sim::SimConfig = serde_json::from_str(json)
            .map_err(|e| config_err(anyhow::anyhow!("--simulate: {e}")))?;
        return Ok(match &args.position {
            Some(p) => Box::new(crate::simulated::SimTransport::resumable(
                &cfg,
                &args.sensor,
                p,
                cap,
            )?),
            None => Box::new(crate::simulated::SimTransport::open(&cfg)?),
        });
    }
    if args.position.is_some() && args.file.is_none() {
        return Err(config_err(anyhow::anyhow!(
            "--position is for a recording (--file) or a simulation (--simulate)"
        )));
    }
    if let Some(port) = &args.serial {
        let kind = args.protocol.ok_or_else(|| {
            config_err(anyhow::anyhow!(
                "--serial needs --protocol (xbus, shimmer or line)"
            ))
        })?;
        if !kind.is_serial() {
            return Err(config_err(anyhow::anyhow!(
                "--protocol {kind} is a HID protocol: use --hid"
            )));
        }
        let (protocol, text) = settings(kind)?;
        let ss = crate::serial::SerialSettings {
            port: port.clone(),
            baud: args.baud,
            data_bits: args.data_bits,
            parity: args.parity.clone(),
            stop_bits: args.stop_bits,
            flow_control: args.flow_control.clone(),
        };
        let link = crate::serial::SerialLink::new(ss)?;
        let source = format!("serial {} at {} baud", port.display(), args.baud);
        return Ok(Box::new(crate::live::LiveTransport::new(
            link,
            live_cfg(protocol, text, source),
        )?));
    }
    if let Some(hid) = &args.hid {
        let kind = args.protocol.unwrap_or(ProtocolKind::HidSensor);
        if kind != ProtocolKind::HidSensor {
            return Err(config_err(anyhow::anyhow!(
                "--hid reads HID Sensor accelerometers: --protocol hid-sensor, not {kind}"
            )));
        }
        let (protocol, text) = settings(kind)?;
        let ProtocolSettings::HidSensor(hs) = &protocol else {
            return Err(config_err(anyhow::anyhow!("hid settings")));
        };
        let (backend, selector): (Box<dyn crate::hid::HidBackend>, crate::hid::HidSelector) =
            if hid == "fake" {
                let rate = args.fake_rate;
                (
                    Box::new(crate::hid::FakeHidBackend::new(rate, fake_motion())),
                    crate::hid::HidSelector {
                        vendor_id: 0,
                        product_id: 0,
                        serial: Some("fake".into()),
                    },
                )
            } else {
                (
                    Box::new(crate::hid::HidApiBackend::new()),
                    hid.parse()
                        .map_err(|e: String| config_err(anyhow::anyhow!("--hid {e}")))?,
                )
            };
        let source = selector.to_string();
        let link = crate::hid::HidLink::new(backend, selector, hs.clone());
        return Ok(Box::new(crate::live::LiveTransport::new(
            link,
            live_cfg(protocol, text, source),
        )?));
    }
    Err(config_err(anyhow::anyhow!(
        "no source: give --file, --simulate, --serial or --hid"
    )))
}

/// The fake HID device's motion: a slow sway of the trunk (about 10 degrees
/// at 0.1 Hz) with a little tremor, at rest offset-free.
fn fake_motion() -> crate::hid::Motion {
    std::sync::Arc::new(|t: f64| {
        let a = 0.17 * (2.0 * std::f64::consts::PI * 0.1 * t).sin();
        let g = 9.81;
        let tremor = 0.05 * (2.0 * std::f64::consts::PI * 7.0 * t).sin();
        [g * a.cos(), g * a.sin() + tremor, 0.0]
    })
}

fn acquire_main(args: AcquireArgs) -> anyhow::Result<()> {
    let station = crate::station_from_env()?;
    let mut transport = transport_from_args(&args)?;
    let cfg = AcquireConfig {
        sensor: args.sensor,
        sensor_id: args.sensor_id,
        speed: args.speed,
        rewind_segment: args.rewind_segment.or_else(|| args.ack_segment.clone()),
        rewind_depth: args.rewind_depth,
        ack_segment: args.ack_segment,
        wait_subscribers: args.wait_subscribers,
    };
    let r = acquire::run(&station, &cfg, transport.as_mut());
    if let Some(summary) = transport.summary() {
        tracing::info!(sensor = %cfg.sensor, "{summary}");
    }
    let r = r?;
    if r.elapsed_s > 0.0 {
        tracing::info!(
            sensor = %cfg.sensor,
            samples = r.samples,
            elapsed_s = r.elapsed_s,
            samples_per_s = (r.samples as f64 / r.elapsed_s).round(),
            end_of_stream = r.ended,
            "published"
        );
    }
    Ok(())
}

fn worker_main(args: WorkerArgs) -> anyhow::Result<()> {
    let station = crate::station_from_env()?;
    let params = worker::load_params(args.params.as_deref())?;
    let segment = args.segment.unwrap_or_else(|| args.sensor.clone());
    let calibration = if args.calibrate {
        Some(worker::CalibrationConfig {
            model: worker::load_calibration_model(args.calibration.as_deref())?,
            device: args.device.unwrap_or_else(|| args.sensor.clone()),
            file: args.calibration_file,
        })
    } else {
        None
    };
    worker::run(
        &station,
        WorkerConfig {
            sensor: args.sensor,
            segment,
            segment_id: args.segment_id,
            rate_hz: args.rate,
            params,
            checkpoint: args.checkpoint,
            recorded: !args.unrecorded,
            calibration,
        },
    )
}

/// What the publisher reads of a calibration file
/// ([`crate::checkpoint::CalibrationFile`]; the state is skipped).
#[derive(Debug, serde::Deserialize)]
struct CalibrationHealth {
    device: String,
    written_unix_s: f64,
    summary: incline_filter::calibration::CalibrationSummary,
}

/// Sets the `incline_calibration_*` metrics from each segment's calibration
/// file (`(segment, path)`): every series is set again at every call, so a
/// sensor that moved leaves no stale series; a segment whose file is
/// missing or unreadable keeps its series with NaN.
pub fn sync_calibration(m: &incline_telemetry::CalibrationMetrics, files: &[(String, PathBuf)]) {
    if files.is_empty() {
        return;
    }
    for g in [
        &m.error_mg,
        &m.windows,
        &m.parameter,
        &m.parameter_sd,
        &m.parameter_observed,
        &m.coverage_g,
        &m.sphere_populated,
        &m.residual_sd_mg,
        &m.temperature_ref_celsius,
        &m.updated_seconds,
    ] {
        g.reset();
    }
    const AXES: [&str; 3] = ["x", "y", "z"];
    for (segment, path) in files {
        let read = std::fs::read(path)
            .map_err(|e| e.to_string())
            .and_then(|b| {
                serde_json::from_slice::<CalibrationHealth>(&b).map_err(|e| e.to_string())
            });
        let h = match read {
            Ok(h) => h,
            Err(e) => {
                tracing::debug!(segment, path = %path.display(), error = %e, "calibration file unreadable");
                let device = "";
                for when in ["before", "after"] {
                    m.error_mg
                        .with_label_values(&[segment, device, when])
                        .set(f64::NAN);
                }
                continue;
            }
        };
        let d = h.device.as_str();
        let s = &h.summary;
        let seg = segment.as_str();
        m.error_mg
            .with_label_values(&[seg, d, "before"])
            .set(s.error_before_mg.unwrap_or(f64::NAN));
        m.error_mg
            .with_label_values(&[seg, d, "after"])
            .set(s.error_after_mg.unwrap_or(f64::NAN));
        for (kind, n) in [
            ("closed", s.windows),
            ("still", s.still_windows),
            ("health", s.health_windows),
            ("idle", s.zero_sd_windows),
        ] {
            m.windows.with_label_values(&[seg, d, kind]).set(n as f64);
        }
        let params = [
            ("offset_mg", s.offset_mg, s.offset_mg_sd, s.observed[0]),
            ("gain", s.gain, s.gain_sd, s.observed[1]),
            (
                "temp_coeff_mg_per_c",
                s.temp_coeff_mg_per_c,
                s.temp_coeff_mg_per_c_sd,
                s.observed[2],
            ),
            (
                "gain_temp_per_c",
                s.gain_temp_per_c,
                s.gain_temp_per_c_sd,
                s.observed[3],
            ),
        ];
        for (name, v, sd, ob) in params {
            for k in 0..3 {
                let l = [seg, d, name, AXES[k]];
                m.parameter.with_label_values(&l).set(v[k]);
                m.parameter_sd.with_label_values(&l).set(sd[k]);
                m.parameter_observed
                    .with_label_values(&l)
                    .set(if ob[k] { 1.0 } else { 0.0 });
            }
        }
        let seen = s.still_windows > 0;
        for (axis, range) in AXES.iter().zip(&s.coverage_g) {
            for (bound, v) in ["min", "max"].iter().zip(range) {
                m.coverage_g
                    .with_label_values(&[seg, d, axis, bound])
                    .set(if seen { *v } else { f64::NAN });
            }
        }
        m.sphere_populated
            .with_label_values(&[seg, d])
            .set(if s.sphere_populated { 1.0 } else { 0.0 });
        m.residual_sd_mg
            .with_label_values(&[seg, d])
            .set(s.residual_sd_mg);
        m.temperature_ref_celsius
            .with_label_values(&[seg, d])
            .set(s.temp_ref_c.unwrap_or(f64::NAN));
        m.updated_seconds
            .with_label_values(&[seg, d])
            .set(h.written_unix_s);
    }
}

/// The supervisor's status file.
#[derive(Debug, Default, serde::Deserialize)]
struct StatusFile {
    #[serde(default)]
    restarts: BTreeMap<String, u64>,
    #[serde(default)]
    hangs: BTreeMap<String, u64>,
}

/// Brings `restarts_total{process}` and `hangs_total{process}` up to the
/// counts in the status file at `path` (counters only go up: a count below
/// the metric is ignored). A missing or corrupt file changes nothing.
pub fn sync_restarts(metrics: &incline_telemetry::StationMetrics, path: &Path) {
    let Ok(text) = std::fs::read_to_string(path) else {
        return;
    };
    let status: StatusFile = match serde_json::from_str(&text) {
        Ok(s) => s,
        Err(e) => {
            tracing::debug!(path = %path.display(), error = %e, "status file unreadable");
            return;
        }
    };
    for (counters, counts) in [
        (&metrics.restarts_total, status.restarts),
        (&metrics.hangs_total, status.hangs),
    ] {
        for (process, count) in counts {
            let c = counters.with_label_values(&[process.as_str()]);
            let have = c.get();
            if count > have {
                c.inc_by(count - have);
            }
        }
    }
}

/// Sets the disk gauges (free and total bytes of the volumes of the
/// recordings and of the state) at scrape time.
pub fn sync_disk(metrics: &incline_telemetry::StationMetrics, record: &Path, state: Option<&Path>) {
    let r = &metrics.recording;
    for (volume, path) in [("record", Some(record)), ("state", state)] {
        if let Some((free, size)) = path.and_then(crate::recording::disk_space) {
            r.disk_free_bytes
                .with_label_values(&[volume])
                .set(free as f64);
            r.disk_size_bytes
                .with_label_values(&[volume])
                .set(size as f64);
        }
    }
}

fn publisher_main(args: PublisherArgs) -> anyhow::Result<()> {
    let station = crate::station_from_env()?;
    let cfg = RecorderConfig {
        dir: args.dir,
        segments: args.segments,
        sensor_of: args.sensor_of.into_iter().collect(),
        report: args.latency_report,
        options: crate::recording::RecordingOptions {
            rotation: args.rotate,
            compression: args.compression,
            zstd_level: args.zstd_level,
            parquet: args.parquet,
            keep_days: args.keep_days,
            clock: args.period_clock,
        },
        segment_ids: args.segment_ids.into_iter().collect(),
        exit_at_end: args.exit_at_end,
    };
    if cfg.options.keep_days.is_some() && cfg.options.rotation == crate::recording::Rotation::Never
    {
        return Err(config_err(anyhow::anyhow!(
            "--keep-days needs --rotate day or hour (a recording that is never rotated has no old periods)"
        )));
    }
    for (seg, _) in &args.calibration_of {
        if !cfg.segments.contains(seg) {
            return Err(config_err(anyhow::anyhow!(
                "--calibration-of names segment {seg:?}, which is not recorded (--segment)"
            )));
        }
    }
    for seg in cfg.sensor_of.keys() {
        if !cfg.segments.contains(seg) {
            return Err(config_err(anyhow::anyhow!(
                "--sensor-of names segment {seg:?}, which is not recorded (--segment)"
            )));
        }
    }
    let metrics = match args.metrics {
        None => None,
        Some(addr) => {
            let m = incline_telemetry::StationMetrics::new()?;
            let served = m.clone();
            let status = args.status_file.clone();
            let record_dir = cfg.dir.clone();
            let state_dir = status
                .as_ref()
                .and_then(|p| p.parent().map(Path::to_path_buf));
            let calibration = args.calibration_of.clone();
            let server = incline_telemetry::serve(addr, move || {
                if let Some(p) = &status {
                    sync_restarts(&served, p);
                }
                sync_calibration(&served.calibration, &calibration);
                sync_disk(&served, &record_dir, state_dir.as_deref());
                served.render()
            })
            // A runtime error: the port may be free again on a restart.
            .context("serving /metrics")?;
            tracing::info!(url = %format!("http://{}/metrics", server.addr), "serving metrics");
            Some((m, server))
        }
    };
    let report = recorder::run(&station, &cfg, metrics.as_ref().map(|(m, _)| m))?;
    // The endpoint lives until the recording is complete.
    drop(metrics);
    for r in &report.segments {
        let h = &r.latency_ns;
        let us = |q: f64| {
            if h.is_empty() {
                0.0
            } else {
                h.value_at_quantile(q) as f64 / 1e3
            }
        };
        // Latency from the host's receipt to the worker's send, us.
        tracing::info!(
            segment = %r.segment,
            rows = r.rows,
            end_of_stream = r.ended,
            p50_us = us(0.5),
            p99_us = us(0.99),
            p99_9_us = us(0.999),
            max_us = if h.is_empty() {
                0.0
            } else {
                h.max() as f64 / 1e3
            },
            "recorded"
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, clap::Parser)]
    struct Cmd<A: clap::Args> {
        #[command(flatten)]
        a: A,
    }

    /// Parses `argv`, writes it back with [`to_argv`], parses that: the
    /// same arguments, every field.
    fn round_trip<A>(argv: &[&str])
    where
        A: clap::Args + clap::FromArgMatches + serde::Serialize + PartialEq + std::fmt::Debug,
    {
        use clap::Parser;
        let first = Cmd::<A>::try_parse_from(std::iter::once("x").chain(argv.iter().copied()))
            .expect("the original parses")
            .a;
        let back = to_argv(&first).expect("written");
        let second = Cmd::<A>::try_parse_from(
            std::iter::once(std::ffi::OsString::from("x")).chain(back.iter().cloned()),
        )
        .unwrap_or_else(|e| panic!("{back:?} does not parse: {e}"))
        .a;
        assert_eq!(first, second, "{back:?}");
    }

    #[test]
    fn every_process_command_line_round_trips_through_to_argv() {
        round_trip::<WorkerArgs>(&[
            "--sensor",
            "s1",
            "--segment",
            "trunk",
            "--segment-id",
            "3",
            "--rate",
            "51.2",
            "--params",
            "/p/params.toml",
            "--checkpoint",
            "/s/cp.json",
            "--unrecorded",
            "--calibrate",
            "--calibration",
            "/c.toml",
            "--device",
            "AX3 #42",
            "--calibration-file",
            "/s/calibration/AX3__42.json",
        ]);
        round_trip::<WorkerArgs>(&["--sensor", "s1", "--segment-id", "0", "--rate", "100"]);
        round_trip::<PublisherArgs>(&[
            "--dir",
            "/r",
            "--segment",
            "trunk",
            "--segment",
            "pelvis",
            "--metrics",
            "127.0.0.1:9464",
            "--status-file",
            "/s/status.json",
            "--sensor-of",
            "trunk=t-dev",
            "--sensor-of",
            "pelvis=p=dev",
            "--calibration-of",
            "trunk=/s/c/x.json",
            "--latency-report",
            "/s/latency.json",
            "--rotate",
            "day",
            "--compression",
            "zstd",
            "--zstd-level",
            "3",
            "--keep-days",
            "30",
            "--parquet",
            "--period-clock",
            "device",
            "--segment-id",
            "trunk=4",
            "--segment-id",
            "pelvis=5",
            "--exit-at-end",
        ]);
        round_trip::<PublisherArgs>(&["--dir", "/r", "--segment", "a"]);
        round_trip::<AcquireArgs>(&[
            "--sensor",
            "s1",
            "--sensor-id",
            "2",
            "--file",
            "/in/a.csv",
            "--speed",
            "max",
            "--ack-segment",
            "trunk",
            "--wait-subscribers",
            "1",
            "--position",
            "/s/sources/s1.json",
            "--rewind-segment",
            "trunk",
            "--rewind-checkpoint",
            "/s/cp.json",
            "--rewind-depth",
            "4096",
        ]);
        round_trip::<AcquireArgs>(&[
            "--sensor",
            "m",
            "--serial",
            "/dev/ttyUSB0",
            "--protocol",
            "hid-sensor",
            "--settings",
            "rate_hz = 100\n",
            "--baud",
            "921600",
            "--data-bits",
            "7",
            "--parity",
            "even",
            "--stop-bits",
            "2",
            "--flow-control",
            "hardware",
            "--record-raw",
            "/s/raw/m.raw",
            "--timeline-state",
            "/s/sources/m.timeline",
            "--reconnect-max-s",
            "2.5",
            "--speed",
            "1.5",
        ]);
        round_trip::<AcquireArgs>(&["--sensor", "h", "--hid", "fake", "--fake-rate", "200"]);
        // Values that start with `-`: never taken for flags.
        round_trip::<WorkerArgs>(&[
            "--sensor=-s",
            "--segment-id",
            "1",
            "--rate",
            "100",
            "--calibrate",
            "--device=-AX3 42",
        ]);
        round_trip::<AcquireArgs>(&[
            "--sensor=-m",
            "--serial",
            "/dev/ttyUSB0",
            "--protocol",
            "line",
            "--settings=-x = 1\n",
        ]);
    }

    #[test]
    fn acquire_args_new_has_the_command_line_defaults() {
        use clap::Parser;
        let parsed = Cmd::<AcquireArgs>::try_parse_from(["x", "--sensor", "s", "--hid", "fake"])
            .expect("parses")
            .a;
        let made = AcquireArgs {
            hid: Some("fake".into()),
            ..AcquireArgs::new("s", 0)
        };
        assert_eq!(made, parsed);
    }

    #[test]
    fn a_field_that_is_no_argument_is_refused() {
        #[derive(serde::Serialize, clap::Args)]
        struct Two {
            #[arg(long)]
            a: u32,
        }
        #[derive(serde::Serialize)]
        struct Other {
            b: u32,
        }
        // A struct whose fields clap does not know: said, not dropped.
        struct Wrong(Other);
        impl serde::Serialize for Wrong {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                self.0.serialize(s)
            }
        }
        impl clap::FromArgMatches for Wrong {
            fn from_arg_matches(_: &clap::ArgMatches) -> Result<Self, clap::Error> {
                Ok(Wrong(Other { b: 0 }))
            }
            fn update_from_arg_matches(&mut self, _: &clap::ArgMatches) -> Result<(), clap::Error> {
                Ok(())
            }
        }
        impl clap::Args for Wrong {
            fn augment_args(c: clap::Command) -> clap::Command {
                Two::augment_args(c)
            }
            fn augment_args_for_update(c: clap::Command) -> clap::Command {
                Two::augment_args(c)
            }
        }
        assert!(to_argv(&Two { a: 1 }).is_ok());
        assert!(matches!(
            to_argv(&Wrong(Other { b: 1 })),
            Err(ArgvError::NotAnArgument(f)) if f == "b"
        ));
    }

    #[test]
    fn sensor_of_parses_segment_equals_sensor() {
        assert_eq!(
            parse_sensor_of("trunk=s1"),
            Ok(("trunk".into(), "s1".into()))
        );
        assert!(parse_sensor_of("trunk").is_err());
        assert!(parse_sensor_of("=s1").is_err());
        assert!(parse_sensor_of("trunk=").is_err());
    }

    #[test]
    fn status_file_brings_restart_counters_up() {
        let m = incline_telemetry::StationMetrics::new().expect("metrics");
        let dir = std::env::temp_dir().join(format!("incline-status-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = dir.join("status.json");
        let get = |name: &str| m.restarts_total.with_label_values(&[name]).get();
        sync_restarts(&m, &p); // missing: nothing
        std::fs::write(
            &p,
            r#"{"restarts": {"worker/trunk": 2, "acquire/s1": 0}, "hangs": {"worker/trunk": 1}}"#,
        )
        .expect("w");
        sync_restarts(&m, &p);
        sync_restarts(&m, &p);
        assert_eq!(get("worker/trunk"), 2);
        assert_eq!(m.hangs_total.with_label_values(&["worker/trunk"]).get(), 1);
        assert_eq!(get("acquire/s1"), 0);
        std::fs::write(&p, r#"{"restarts": {"worker/trunk": 5}}"#).expect("w");
        sync_restarts(&m, &p);
        assert_eq!(get("worker/trunk"), 5);
        std::fs::write(&p, b"{\"restarts\": {\"worker/tr").expect("w"); // torn
        sync_restarts(&m, &p);
        assert_eq!(get("worker/trunk"), 5);
        std::fs::write(&p, r#"{"restarts": {"worker/trunk": 1}}"#).expect("w");
        sync_restarts(&m, &p); // counters never go down
        assert_eq!(get("worker/trunk"), 5);
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
