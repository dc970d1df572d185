//! `incline acquire` (`incline-acquire`): one sensor's acquisition
//! process, its command line ([`AcquireArgs`]) resolved into a transport
//! and an [`AcquireConfig`], then [`crate::run`].

use std::path::PathBuf;

use incline_process::{config_err, station_from_env};

use crate::{AcquireConfig, FileTransport, Speed, Transport};

/// `incline-acquire`: replay a recording onto a sensor's raw stream.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Serialize)]
pub struct AcquireArgs {
    /// Raw stream key of the sensor (`incline/v4/raw/<SENSOR>`).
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
    /// Note here which device the samples come from (a live source;
    /// `incline_process::device_file`): an Xsens unit's DeviceID, from the
    /// first sample of each connection on, so a calibrating worker takes
    /// that unit's calibration.
    #[arg(long)]
    pub device_file: Option<PathBuf>,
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
    #[arg(long, default_value_t = crate::REWIND_DEPTH)]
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
            device_file: None,
            reconnect_max_s: 1.0,
            fake_rate: 100.0,
            speed: Speed::Factor(1.0),
            ack_segment: None,
            rewind_segment: None,
            rewind_checkpoint: None,
            rewind_depth: crate::REWIND_DEPTH,
            wait_subscribers: 1,
        }
    }
}

/// Runs `incline-acquire`; returns the exit code.
pub fn run_acquire(args: AcquireArgs) -> i32 {
    incline_process::run_process("incline-acquire", args, acquire_main)
}

/// The transport an acquisition's arguments name.
pub fn transport_from_args(args: &AcquireArgs) -> anyhow::Result<Box<dyn Transport>> {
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
        c.device_file = args.device_file.clone();
        c.reconnect_max =
            std::time::Duration::from_secs_f64(args.reconnect_max_s.clamp(0.05, 3600.0));
        c
    };
    let cap = args
        .rewind_checkpoint
        .as_deref()
        .and_then(|p| incline_process::checkpoint::resume_cap(p, &args.sensor));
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
    let station = station_from_env()?;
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
    let r = crate::run(&station, &cfg, transport.as_mut());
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

#[cfg(test)]
mod tests {
    use super::*;
    use incline_process::check_round_trip;

    #[test]
    fn the_command_line_round_trips_through_to_argv() {
        assert_eq!(
            check_round_trip::<AcquireArgs>(&[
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
            ]),
            Ok(())
        );
        assert_eq!(
            check_round_trip::<AcquireArgs>(&[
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
                "--device-file",
                "/s/devices/m.json",
                "--reconnect-max-s",
                "2.5",
                "--speed",
                "1.5",
            ]),
            Ok(())
        );
        assert_eq!(
            check_round_trip::<AcquireArgs>(&[
                "--sensor",
                "h",
                "--hid",
                "fake",
                "--fake-rate",
                "200"
            ]),
            Ok(())
        );
        assert_eq!(
            check_round_trip::<AcquireArgs>(&[
                "--sensor=-m",
                "--serial",
                "/dev/ttyUSB0",
                "--protocol",
                "line",
                "--settings=-x = 1\n",
            ]),
            Ok(())
        );
    }

    #[test]
    fn acquire_args_new_has_the_command_line_defaults() {
        use clap::Parser;
        let parsed = Cmd::try_parse_from(["x", "--sensor", "s", "--hid", "fake"])
            .expect("parses")
            .a;
        let made = AcquireArgs {
            hid: Some("fake".into()),
            ..AcquireArgs::new("s", 0)
        };
        assert_eq!(made, parsed);
    }

    #[derive(Debug, clap::Parser)]
    struct Cmd {
        #[command(flatten)]
        a: AcquireArgs,
    }
}
