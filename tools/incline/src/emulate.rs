//! `incline emulate xbus|shimmer|line --pty`: a device on a pseudo-terminal.
//!
//! Opens a pty pair, prints the terminal's path as the first line on stdout,
//! and behaves like the device there: the protocol's `DeviceModel`
//! (`incline_devices`) answers the host's commands and encodes simulated
//! motion (`incline_sim`) at the device's rate, on the wall clock. Optional
//! line noise (`--corrupt`), scripted unplugs (`--unplug-at`, the pty is
//! closed and a new one opened, like a USB adapter pulled and plugged back),
//! and a stable symlink (`--link`) that follows the current pty the way
//! /dev/serial/by-id follows a device.
//!
//! For soak tests: `--speed F` streams F times faster than the device's
//! rate on the wall clock (the device's own time still advances at its
//! rate: counters and timestamps are those of a real device), `--commands`
//! takes `unplug SECONDS` lines on stdin (an unplug when the caller wants
//! one), and `--stats FILE` writes what was sent, as JSON, at the end.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use incline_devices::protocols::{ProtocolKind, ProtocolSettings};
use incline_devices::stream::DeviceModel;
use serialport::{SerialPort, TTYPort};

/// Arguments of `incline emulate`.
#[derive(Debug, clap::Args)]
pub struct EmulateArgs {
    /// The device to emulate: xbus (Xsens MTi), shimmer (Shimmer3
    /// LogAndStream), line (a DIY wearable printing text lines).
    pub protocol: ProtocolKind,
    /// Serve the device on a new pseudo-terminal (the only medium so far);
    /// its path is the first line on stdout.
    #[arg(long, required = true)]
    pub pty: bool,
    /// Simulated motion: crate lifting or daily life.
    #[arg(long, default_value = "adl", value_parser = crate::simulate::scenario)]
    pub scenario: incline_sim::Scenario,
    /// Where the simulated sensor is worn.
    #[arg(long, default_value = "trunk", value_parser = crate::simulate::segment)]
    pub segment: incline_sim::Segment,
    /// Seed of the simulated movement.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Sample rate, Hz, for devices that choose their own (shimmer, line;
    /// an Xbus device streams at the rate the host configures, 100 Hz
    /// before that).
    #[arg(long)]
    pub rate: Option<f64>,
    /// Stop after this many seconds (default: on SIGINT/SIGTERM).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Keep a symlink here pointing at the current pty (a stable name for
    /// station files, like /dev/serial/by-id).
    #[arg(long)]
    pub link: Option<PathBuf>,
    /// Fraction of the bytes sent that are corrupted (line noise), e.g.
    /// 0.01.
    #[arg(long, default_value_t = 0.0)]
    pub corrupt: f64,
    /// Unplug at these seconds after start (repeatable, or comma-separated):
    /// the pty is closed and, after `--unplug-for`, a new one opened (and
    /// the link re-pointed); the device powers up afresh.
    #[arg(long, value_delimiter = ',')]
    pub unplug_at: Vec<f64>,
    /// Seconds an unplug lasts.
    #[arg(long, default_value_t = 1.0)]
    pub unplug_for: f64,
    /// The protocol's settings (TOML, the table a station file gives the
    /// sensor), e.g. the line protocol's columns and scales.
    #[arg(long)]
    pub settings: Option<PathBuf>,
    /// Constant accelerometer offset of the simulated device, m/s^2,
    /// `x,y,z`.
    #[arg(long, value_delimiter = ',', default_value = "0.3,-0.2,0.25")]
    pub offset: Vec<f64>,
    /// Stream this many times faster than the device's rate (wall clock);
    /// the device's time advances at its rate.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Take commands on stdin, one per line: `unplug SECONDS` (the pty is
    /// closed and, after that long, a new one opened, as `--unplug-at`).
    #[arg(long)]
    pub commands: bool,
    /// The identifier the device reports (an Xsens DeviceID, hex, e.g.
    /// 0B0B0B0B; default the model's own): another unit on the same port.
    #[arg(long, value_parser = parse_hex_u32)]
    pub device_id: Option<u32>,
    /// Write what was sent (samples, unplugs, dropped writes) to this JSON
    /// file at the end.
    #[arg(long)]
    pub stats: Option<PathBuf>,
}

/// What an emulated device sent (`--stats`).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct EmulatorStats {
    /// The protocol.
    pub protocol: String,
    /// Samples encoded and written to the pty while streaming.
    pub samples_sent: u64,
    /// Bytes corrupted on purpose (`--corrupt`).
    pub bytes_corrupted: u64,
    /// Writes dropped because nobody read the pty and its buffer was full.
    pub writes_dropped: u64,
    /// Unplugs: wall s after the start, and samples sent before each.
    pub unplugs: Vec<(f64, u64)>,
    /// `--speed`.
    pub speed: f64,
    /// Wall s streamed.
    pub wall_s: f64,
}

/// Reads a protocol's settings table from a TOML file (or the defaults).
pub fn load_settings(kind: ProtocolKind, path: Option<&Path>) -> Result<ProtocolSettings> {
    let Some(path) = path else {
        return Ok(kind.default_settings());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let s = ProtocolSettings::deserialize(kind, toml::Deserializer::parse(&text)?)
        .with_context(|| format!("{kind} settings in {}", path.display()))?;
    s.validate()
        .map_err(|e| anyhow::anyhow!("{kind} settings in {}: {e}", path.display()))?;
    Ok(s)
}

struct Pty {
    master: TTYPort,
    // Held open so that the master never reads EIO while no host is
    // connected; closing both is the unplug.
    _slave: TTYPort,
    path: String,
}

fn open_pty(link: Option<&Path>) -> Result<Pty> {
    let (master, slave) = TTYPort::pair().context("opening a pseudo-terminal")?;
    let path = slave
        .name()
        .ok_or_else(|| anyhow::anyhow!("the pseudo-terminal has no name"))?;
    if let Some(link) = link {
        let tmp = link.with_extension("incline-tmp");
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(&path, &tmp)
            .with_context(|| format!("creating {}", tmp.display()))?;
        std::fs::rename(&tmp, link).with_context(|| format!("creating {}", link.display()))?;
    }
    Ok(Pty {
        master,
        _slave: slave,
        path,
    })
}

fn simulation(args: &EmulateArgs, rate: f64, t0: f64) -> Result<incline_sim::Simulation> {
    let offset = match args.offset.as_slice() {
        [x, y, z] => [*x, *y, *z],
        _ => bail!("--offset takes three numbers x,y,z"),
    };
    let cfg = incline_sim::SimConfig {
        scenario: args.scenario,
        seg: args.segment,
        fs: rate,
        dur: 7.0 * 86400.0,
        seed: args.seed,
        offset,
        gyro: true,
        // Sample values as the device measures them, not rounded text.
        decimals: 9,
        ..Default::default()
    };
    let mut sim = incline_sim::Simulation::new(&cfg)?;
    // Continue the movement where it was (after a rate change).
    let skip = (t0 * rate).round() as usize;
    if skip > 0 {
        sim.nth(skip - 1);
    }
    Ok(sim)
}

/// Runs `incline emulate`.
pub fn run(args: &EmulateArgs) -> Result<()> {
    if !args.protocol.is_serial() {
        bail!(
            "{} devices are USB-HID, not serial: the station tests them with an in-process fake HID device (`incline acquire --hid fake`)",
            args.protocol
        );
    }
    if !(0.0..=1.0).contains(&args.corrupt) {
        bail!("--corrupt {}: a fraction between 0 and 1", args.corrupt);
    }
    if !(args.speed.is_finite() && args.speed > 0.0 && args.speed <= 10_000.0) {
        bail!("--speed {}: a factor > 0 (at most 10000)", args.speed);
    }
    let settings = load_settings(args.protocol, args.settings.as_deref())?;
    let default_rate = match args.protocol {
        ProtocolKind::Shimmer => 51.2,
        _ => 100.0,
    };
    let make_model = || -> Result<Box<dyn DeviceModel>> {
        let mut m = settings
            .device(args.rate.unwrap_or(default_rate))
            .map_err(|e| anyhow::anyhow!(e))?;
        if let Some(id) = args.device_id {
            if !m.set_device_id(id) {
                bail!(
                    "--device-id: a {} device reports no identifier",
                    args.protocol
                );
            }
        }
        Ok(m)
    };
    incline_ipc::install_termination_handler();

    let mut pty = open_pty(args.link.as_deref())?;
    let mut stdout = std::io::stdout();
    writeln!(stdout, "{}", pty.path)?;
    stdout.flush()?;

    let start = Instant::now();
    let mut model: Box<dyn DeviceModel> = make_model()?;
    let mut rate = model.rate_hz();
    let mut sim = simulation(args, rate, 0.0)?;
    let mut sent_t = 0.0f64;
    let mut next_tick = start;
    let mut noise = incline_sim::rng::Rng::stream(args.seed, "emulate/line-noise");
    let mut unplugs: Vec<f64> = args.unplug_at.clone();
    unplugs.sort_by(f64::total_cmp);
    let mut unplugs = unplugs.into_iter().peekable();
    let mut host_in = vec![0u8; 1024];
    let mut to_host = Vec::new();
    let mut sample_bytes = Vec::new();
    let mut stats = (0u64, 0u64, 0u64); // samples, corrupted bytes, dropped writes
    let mut unplugged = Vec::new();
    let commands = args.commands.then(read_commands);

    loop {
        if incline_ipc::termination_requested() {
            break;
        }
        let elapsed = start.elapsed().as_secs_f64();
        if args.seconds.is_some_and(|s| elapsed >= s) {
            break;
        }
        let asked = commands.as_ref().and_then(|rx| rx.try_recv().ok());
        let scripted = unplugs.peek().is_some_and(|&u| elapsed >= u);
        if scripted || asked.is_some() {
            if scripted {
                unplugs.next();
            }
            let for_s = asked.unwrap_or(args.unplug_for).max(0.0);
            drop(pty);
            if let Some(link) = &args.link {
                let _ = std::fs::remove_file(link);
            }
            unplugged.push((elapsed, stats.0));
            tracing::info!(seconds = for_s, samples_sent = stats.0, "unplugged");
            std::thread::sleep(Duration::from_secs_f64(for_s));
            pty = open_pty(args.link.as_deref())?;
            writeln!(stdout, "replugged {}", pty.path)?;
            stdout.flush()?;
            // Power-up afresh: counters and configuration start over.
            model = make_model()?;
            next_tick = Instant::now();
            continue;
        }
        // Host bytes until the next sample is due.
        let now = Instant::now();
        let wait = next_tick.saturating_duration_since(now);
        let _ = pty.master.set_timeout(wait.max(Duration::from_millis(1)));
        match pty.master.read(&mut host_in) {
            Ok(n) if n > 0 => {
                to_host.clear();
                model.on_host_bytes(&host_in[..n], &mut to_host);
                write_out(&mut pty.master, &to_host, 0.0, &mut noise, &mut stats);
                if (model.rate_hz() - rate).abs() > 1e-9 && model.rate_hz() > 0.0 {
                    rate = model.rate_hz();
                    sim = simulation(args, rate, sent_t)?;
                }
            }
            _ => {}
        }
        if Instant::now() < next_tick {
            continue;
        }
        // Every sample due (many per wake-up when streaming fast), in one
        // write.
        let period = Duration::from_secs_f64(1.0 / (rate * args.speed));
        sample_bytes.clear();
        let mut n = 0u64;
        let mut ended = false;
        while Instant::now() >= next_tick && n < MAX_BURST {
            next_tick += period;
            let Some(row) = sim.next() else {
                ended = true;
                break;
            };
            sent_t = row.sample.t;
            if model.is_streaming() {
                model.encode_sample(row.sample.acc, row.sample.gyr, &mut sample_bytes);
                n += 1;
            }
        }
        // A device descheduled for long catches up without a burst of
        // stale samples.
        if Instant::now() > next_tick + Duration::from_millis(200) {
            next_tick = Instant::now();
        }
        if n > 0 {
            write_out(
                &mut pty.master,
                &sample_bytes,
                args.corrupt,
                &mut noise,
                &mut stats,
            );
            stats.0 += n;
        }
        if ended {
            break;
        }
    }
    if let Some(link) = &args.link {
        let _ = std::fs::remove_file(link);
    }
    tracing::info!(
        samples_sent = stats.0,
        bytes_corrupted = stats.1,
        writes_dropped = stats.2,
        "emulated device stopped"
    );
    if let Some(path) = &args.stats {
        let st = EmulatorStats {
            protocol: args.protocol.to_string(),
            samples_sent: stats.0,
            bytes_corrupted: stats.1,
            writes_dropped: stats.2,
            unplugs: unplugged,
            speed: args.speed,
            wall_s: start.elapsed().as_secs_f64(),
        };
        let json = serde_json::to_vec_pretty(&st)?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// Samples written at most per wake-up.
const MAX_BURST: u64 = 512;

/// `unplug SECONDS` lines from stdin, in a thread of their own.
fn read_commands() -> std::sync::mpsc::Receiver<f64> {
    let (tx, rx) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new()
        .name("commands".into())
        .spawn(move || {
            use std::io::BufRead;
            for line in std::io::stdin().lock().lines() {
                let Ok(line) = line else { break };
                let mut w = line.split_whitespace();
                match (w.next(), w.next().map(str::parse::<f64>)) {
                    (Some("unplug"), Some(Ok(s))) if s.is_finite() && s >= 0.0 => {
                        if tx.send(s).is_err() {
                            break;
                        }
                    }
                    (None, _) => {}
                    _ => tracing::warn!(command = %line, "unknown command (try `unplug SECONDS`)"),
                }
            }
        });
    if let Err(e) = spawned {
        tracing::warn!(error = %e, "commands on stdin not read");
    }
    rx
}

fn write_out(
    master: &mut TTYPort,
    data: &[u8],
    corrupt: f64,
    noise: &mut incline_sim::rng::Rng,
    stats: &mut (u64, u64, u64),
) {
    if data.is_empty() {
        return;
    }
    let mut bytes = data.to_vec();
    if corrupt > 0.0 {
        for b in bytes.iter_mut() {
            if noise.chance(corrupt) {
                // Never the same byte: a corruption that changes nothing
                // is not one.
                *b ^= (noise.below(255) + 1) as u8;
                stats.1 += 1;
            }
        }
    }
    let _ = master.set_timeout(Duration::from_millis(20));
    if master.write_all(&bytes).is_err() {
        // Nobody reads the pty and its buffer is full: a real UART drops
        // the bytes too.
        stats.2 += 1;
    }
}

fn parse_hex_u32(s: &str) -> Result<u32, String> {
    let h = s.trim_start_matches("0x").trim_start_matches("0X");
    u32::from_str_radix(h, 16).map_err(|e| format!("{s:?}: 8 hex digits, e.g. 0B0B0B0B ({e})"))
}
