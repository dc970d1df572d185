//! `incline soak --emulated K`: sensors that are emulated serial devices
//! (`incline emulate`, an Xbus, a Shimmer3 and a line-protocol wearable in
//! turn) on pseudo-terminals, read live by the station like real ones,
//! streaming `--emulated-speed` times faster than real time, and unplugged
//! and replugged by the fault `unplug`.
//!
//! What they sent is not known in advance (a live device streams what it
//! streams), so their segments are verified against the offline filter run
//! on the station's own raw recording of the device
//! (`state_dir/raw/<sensor>.raw`, every byte read, replayed through the
//! same decoder and time line): every sample the station read must be a
//! row, or its absence on record. What the device sent beyond that (bytes
//! in the pty when it was unplugged, or read by an acquisition killed
//! before it recorded them) is reported per device.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use crate::emulate::EmulatorStats;

/// Protocols in turn: name, rate (Hz), the station's extra sensor keys.
const PROTOCOLS: [(&str, f64, &str); 3] = [
    ("xbus", 100.0, ""),
    ("shimmer", 51.2, "rate_hz = 51.2\n"),
    ("line", 100.0, "rate_hz = 100.0\n"),
];

/// How long an unplug lasts, wall s.
pub const UNPLUG_S: f64 = 1.0;

/// One emulated device.
pub struct Emulated {
    /// Segment and sensor names.
    pub seg: String,
    pub sensor: String,
    /// `xbus`, `shimmer`, `line`.
    pub protocol: &'static str,
    /// The emulator's arguments (to reproduce it).
    pub args: Vec<String>,
    link: PathBuf,
    extra: &'static str,
    stats_path: PathBuf,
    /// The station's raw recording of it.
    pub raw_path: PathBuf,
    child: Option<Child>,
    stdin: Option<ChildStdin>,
}

impl Emulated {
    /// Starts emulated device number `i` (0-based among the emulated) for
    /// segment `seg` of body part `body`.
    #[allow(clippy::too_many_arguments)]
    pub fn start(
        i: usize,
        seg: &str,
        sensor: &str,
        body: &str,
        seed: u64,
        speed: f64,
        out: &Path,
        state_dir: &Path,
    ) -> Result<Self> {
        let (protocol, rate, extra) = PROTOCOLS[i % PROTOCOLS.len()];
        let dir = out.join("emulated");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let link = dir.join(format!("{sensor}-{protocol}"));
        let stats_path = dir.join(format!("{sensor}.json"));
        let log_path = dir.join(format!("{sensor}.log"));
        let args: Vec<String> = [
            protocol.to_string(),
            "--pty".into(),
            "--scenario".into(),
            "adl".into(),
            "--segment".into(),
            body.into(),
            "--seed".into(),
            seed.to_string(),
            "--rate".into(),
            format!("{rate}"),
            "--speed".into(),
            format!("{speed}"),
        ]
        .into();
        let log = std::fs::File::create(&log_path)
            .with_context(|| format!("creating {}", log_path.display()))?;
        let exe = std::env::current_exe().context("locating the incline executable")?;
        let mut child = Command::new(exe)
            .arg("emulate")
            .args(&args)
            .arg("--link")
            .arg(&link)
            .arg("--commands")
            .arg("--stats")
            .arg(&stats_path)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting the {protocol} emulator"))?;
        let stdin = child.stdin.take();
        let Some(stdout) = child.stdout.take() else {
            bail!("the {protocol} emulator has no stdout");
        };
        let mut lines = BufReader::new(stdout);
        let mut first = String::new();
        lines
            .read_line(&mut first)
            .with_context(|| format!("reading the {protocol} emulator's pty"))?;
        if !first.trim_start().starts_with('/') {
            let _ = child.kill();
            let _ = child.wait();
            bail!(
                "the {protocol} emulator did not start (said {first:?}; see {})",
                log_path.display()
            );
        }
        // Its later lines ("replugged <pty>") are read and dropped, so it
        // never blocks on a full pipe.
        std::thread::Builder::new()
            .name(format!("emulator-{sensor}"))
            .spawn(move || {
                let mut l = String::new();
                while lines.read_line(&mut l).is_ok_and(|n| n > 0) {
                    l.clear();
                }
            })
            .context("reading the emulator's output")?;
        Ok(Self {
            seg: seg.to_string(),
            sensor: sensor.to_string(),
            protocol,
            args,
            link,
            extra,
            stats_path,
            raw_path: state_dir.join("raw").join(format!("{sensor}.raw")),
            child: Some(child),
            stdin,
        })
    }

    /// The station file's sensor and segment tables for it.
    pub fn station_toml(&self) -> String {
        format!(
            "\n[[sensor]]\nname = \"{}\"\nkind = \"serial\"\nport = \"{}\"\nprotocol = \"{}\"\nreconnect_max_s = 0.2\n{}\n[[segment]]\nname = \"{}\"\nsensor = \"{}\"\n",
            self.sensor,
            self.link.display(),
            self.protocol,
            self.extra,
            self.seg,
            self.sensor
        )
    }

    /// `incline emulate ...` that streams the same device.
    pub fn command_line(&self) -> String {
        format!("incline emulate {}", self.args.join(" "))
    }

    /// Unplugs it for `seconds` (it is replugged by itself).
    pub fn unplug(&mut self, seconds: f64) -> Result<()> {
        let Some(stdin) = &mut self.stdin else {
            bail!("the emulator of {} is stopped", self.sensor);
        };
        writeln!(stdin, "unplug {seconds}")
            .and_then(|()| stdin.flush())
            .with_context(|| format!("asking the emulator of {} to unplug", self.sensor))
    }

    /// Whether its process still runs.
    pub fn running(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
    }

    /// Stops it (SIGTERM) and reads what it sent.
    pub fn stop(&mut self) -> Result<EmulatorStats> {
        self.stdin = None;
        if let Some(mut c) = self.child.take() {
            super::signal(c.id(), rustix::process::Signal::TERM);
            let t = Instant::now();
            loop {
                match c.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) if t.elapsed() < Duration::from_secs(5) => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    _ => {
                        let _ = c.kill();
                        let _ = c.wait();
                        break;
                    }
                }
            }
        }
        let text = std::fs::read_to_string(&self.stats_path)
            .with_context(|| format!("reading {}", self.stats_path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("parsing {}", self.stats_path.display()))
    }
}

impl Drop for Emulated {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// What one emulated device did, in the report.
#[derive(Debug, Clone, Serialize)]
pub struct EmulatedReport {
    pub segment: String,
    pub sensor: String,
    pub protocol: String,
    /// `incline emulate ...` (add `--pty`'s link and `--seconds`).
    pub emulate: String,
    pub speed: f64,
    pub wall_s: f64,
    /// Samples the device wrote to its pty.
    pub samples_sent: u64,
    /// Samples in the station's raw recording of it.
    pub samples_read: u64,
    /// Sent and never read: in the pty when it was unplugged, or read by
    /// an acquisition killed before it recorded them.
    pub samples_not_read: u64,
    /// Decoder-detected gaps in the raw recording (reconnections, lost
    /// bytes).
    pub raw_gaps: u64,
    pub unplugs: u64,
    pub writes_dropped: u64,
}

/// The rate of a protocol's emulated device, Hz.
pub fn rate_hz(protocol: &str) -> f64 {
    PROTOCOLS
        .iter()
        .find(|p| p.0 == protocol)
        .map_or(100.0, |p| p.1)
}

/// Time of the last row recorded for `seg` (its cursor's), 0 before one.
pub fn progress_t(record_dir: &Path, seg: &str) -> f64 {
    let p = record_dir.join(".incline").join(format!("{seg}.cursor"));
    std::fs::read_to_string(p)
        .ok()
        .and_then(|t| {
            serde_json::from_str::<incline_publisher::recording::Cursor>(t.trim_end()).ok()
        })
        .and_then(|c| c.after.t)
        .unwrap_or(0.0)
}

/// Samples and gaps in a raw recording, through the station's decoder.
pub fn raw_counts(path: &Path) -> Result<(u64, u64)> {
    let mut src = incline_devices::source::Source::open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    let (mut n, mut gaps) = (0u64, 0u64);
    while let Some(m) = src.next_sample()? {
        n += 1;
        if m.gap_before {
            gaps += 1;
        }
    }
    Ok((n, gaps))
}
