//! `incline`: inclination and accelerometer offset from body-worn 3-D
//! accelerometers (Luinge & Veltink 2004), offline on files.
//!
//! Exit codes: 0 success, 1 bad input or configuration (offline commands,
//! and a station file that does not validate), 2 a station that failed at
//! run time.

mod bench;
mod calibrate;
mod decode;
mod devices;
mod emulate;
mod estimate;
mod evaluate;
mod floor;
mod input;
mod simulate;
mod soak;
mod station;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "incline",
    version,
    about = "Inclination and accelerometer offset from body-worn accelerometers",
    long_about = "Inclination and accelerometer offset from body-worn 3-D accelerometers, \
with the Kalman filter of Luinge & Veltink (2004), made to work on real movement.\n\n\
Typical use:\n  incline estimate day1.cwa -o day1.csv            real-time filter, offline\n  \
incline estimate day1.cwa -o day1.csv --method smoother   best offline estimate\n  \
incline simulate --scenario crate --segment trunk --out sim/ --name t1\n  \
incline evaluate day1.csv truth.csv --plot report.svg"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Log lines on stderr: `human` (default) or `json` (one object per
    /// line, for journald or Loki); a station's processes all use it. Also
    /// `INCLINE_LOG_FORMAT`; `RUST_LOG` selects the events.
    #[arg(long, global = true, value_name = "human|json")]
    log_format: Option<incline_telemetry::log::LogFormat>,
}

#[derive(Subcommand)]
enum Command {
    /// Estimate inclination and offset for every sample of a recording.
    ///
    /// INPUT is a CSV with header `t,ax,ay,az[,wx,wy,wz]` (s, m/s^2, rad/s),
    /// an Axivity .cwa file (AX3/AX6), or a station's raw recording of a live
    /// device (state_dir/raw/<sensor>.raw, replayed through its decoder). OUT gets one row per input sample:
    /// `t,incl_deg,upx,upy,upz,bx,by,bz,sbx,sby,sbz,pitch_deg,roll_deg,fax,fay,faz,flags`
    /// (up = -g/|g| in the sensor frame; b = offset estimate and sb its
    /// standard deviation, m/s^2; fa = free acceleration; flags: 1 non-finite,
    /// 2 saturated, 4 gap before, 8 time not increasing, 16 settling).
    /// The defaults serve unknown recordings without tuning.
    Estimate {
        /// Recording: CSV or .cwa.
        input: PathBuf,
        /// Output CSV.
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// kalman: real-time (causal) filter. smoother: offline, uses the
        /// whole recording. lowpass: zero-phase 4 Hz Butterworth (the paper's
        /// baseline). lowpass-causal: causal 4 Hz Butterworth.
        #[arg(long, default_value = "kalman")]
        method: incline_filter::Method,
        /// TOML file refining the parameters (see `incline params`).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Reference axis for the inclination (the paper: x, cranial).
        #[arg(long)]
        axis: Option<incline_filter::params::Axis>,
        /// Device range in m/s^2: samples at or beyond it are flagged
        /// saturated and not used (e.g. 78.5 for +-8 g).
        #[arg(long)]
        saturation: Option<f64>,
        /// Sample rate the filter assumes, Hz (default: from the time
        /// stamps; give the station's `rate_hz` to reproduce its estimates
        /// exactly).
        #[arg(long)]
        rate: Option<f64>,
        /// Calibrate gain, offset and temperature drift online and feed the
        /// filter calibrated acceleration (kalman only; off by default, so
        /// the output is what it always was). The calibration's summary
        /// goes to stderr as JSON.
        #[arg(long)]
        calibrate: bool,
        /// Calibration settings, TOML (with --calibrate).
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// With a `.parquet` output: `compact` (the station's encodings,
        /// the smallest file) or `fast` (the noisy columns not compressed:
        /// the same values, about a quarter less CPU, a third larger).
        #[arg(long, default_value = "compact", value_parser = ["compact", "fast"])]
        parquet_encoding: String,
    },
    /// Online gain, offset and temperature calibration of a recording, as
    /// the station computes it: one JSON object with the estimate at the end
    /// of the file (error_before_mg, error_after_mg, still_windows,
    /// offset_mg, gain, temp_coeff_mg_per_c, gain_temp_per_c with their
    /// `_sd`, `observed`, coverage_g per axis), or a table with --table.
    /// Calibration error: the mean of | |a| - 1 g | over still windows (10 s,
    /// sd below 15 mg on every axis, every axis mean below 2 g), in mg.
    Calibrate(calibrate::CalibrateArgs),
    /// Identify the acceleration model and noise levels from a recording with
    /// a reference orientation; writes a parameter file for `--params`.
    Identify {
        /// Recording (CSV or .cwa).
        recording: PathBuf,
        /// Reference: CSV `t,upx,upy,upz[,bx,by,bz]`, one row per sample.
        truth: PathBuf,
        /// Output TOML.
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
    },
    /// Simulate a body-worn accelerometer recording with ground truth.
    Simulate(Box<simulate::SimulateArgs>),
    /// Compare estimates with a reference: JSON on stdout.
    Evaluate {
        /// Estimates (the output of `incline estimate`).
        estimates: PathBuf,
        /// Reference: CSV `t,upx,upy,upz[,bx,by,bz]`.
        truth: PathBuf,
        /// Write an SVG plot: inclination estimate vs truth, offset error with
        /// its 3-sd band.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Reference axis for the inclination.
        #[arg(long, default_value = "x")]
        axis: incline_filter::params::Axis,
        /// Another estimate of the same recording to compare with,
        /// `LABEL=FILE` (repeatable; e.g. `lowpass=lp.csv`, `vqf=vqf.csv`):
        /// its figures go into the JSON (`baselines`), a table after it, and
        /// its tilt error into the plot.
        #[arg(long = "baseline", value_name = "LABEL=FILE")]
        baselines: Vec<evaluate::Baseline>,
        /// Print the comparison table (Markdown, after the JSON line) even
        /// without baselines.
        #[arg(long)]
        table: bool,
    },
    /// Print the default parameters as TOML (every key, documented in the
    /// crate docs), a starting point for `--params`.
    Params,
    /// Run a monitoring station: every process of station.toml (acquisition
    /// per sensor, a filter worker per segment, the publisher with /metrics
    /// and recordings), supervised and restarted per its policy, until
    /// SIGINT/SIGTERM stops it cleanly.
    Run {
        /// The station file (see station.toml in the repository).
        station: std::path::PathBuf,
        /// Start every file source over from its first sample (removes the
        /// recorded positions in state_dir/sources; by default a file
        /// source continues where the station left it).
        #[arg(long)]
        fresh: bool,
    },
    /// Replay recordings through the whole multi-process station, writing
    /// DIR/<segment>.csv (the `incline estimate` format); exits 0 when every
    /// file is consumed and every estimate written.
    Replay {
        /// Recordings (CSV, .cwa or raw recordings, by content), one per segment.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Segment names, one per file, comma-separated.
        #[arg(long, value_delimiter = ',', required = true)]
        segment: Vec<String>,
        /// `max` (as fast as the pipeline takes) or a factor of real time.
        #[arg(long, default_value = "max")]
        speed: String,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Also serve /metrics here (e.g. 127.0.0.1:9464).
        #[arg(long)]
        metrics: Option<std::net::SocketAddr>,
        /// Split each recording per UTC `day` or `hour` of the replayed
        /// time (DIR/<segment>/<date>.csv), or `never` (DIR/<segment>.csv).
        #[arg(long, default_value = "never")]
        rotate: incline_publisher::recording::Rotation,
        /// `zstd` (.csv.zst) or `none` (plain CSV).
        #[arg(long, default_value = "none")]
        compression: incline_publisher::recording::Compression,
        /// Start every file over from its first sample (removes recorded
        /// positions; a replay's state folder is new for every run, so this
        /// matters only where a replay's state is kept).
        #[arg(long)]
        fresh: bool,
        /// Calibrate gain, offset and temperature drift online in every
        /// worker (the recordings then equal `incline estimate --calibrate`).
        #[arg(long)]
        calibrate: bool,
        /// Calibration settings, TOML (with --calibrate).
        #[arg(long, requires = "calibrate")]
        calibration: Option<PathBuf>,
    },
    /// Run the processes a file lists under the station's supervision (its
    /// `[restart]` policy: backoff, restart limits, hang detection through
    /// heartbeats, the stop in data-flow order), until SIGINT/SIGTERM;
    /// prints the report as JSON. `[[process]]`: name, role (publisher,
    /// worker, acquire), program (default: this binary in that role), args,
    /// downstream (indices).
    Supervise {
        /// The list (TOML: `name`, `state_dir`, `[restart]`, `[[process]]`).
        spec: PathBuf,
    },
    /// A process that misbehaves for the supervisor's tests.
    #[command(hide = true)]
    Fixture {
        /// run, crash, hang, ignore-term or config-error.
        behaviour: incline_supervisor::fixture::Behaviour,
        /// Seconds of beating before a crash or a hang.
        #[arg(long, default_value_t = 0.5)]
        after: f64,
    },
    /// The whole station on three simulated wearables (trunk, pelvis,
    /// thigh) in real time: a live table, and /metrics for Prometheus.
    Demo {
        /// Stop after this many seconds (default: when the simulated
        /// recording ends, or Ctrl-C).
        #[arg(long)]
        seconds: Option<f64>,
        /// /metrics address, or `off`.
        #[arg(long, default_value = "127.0.0.1:9464")]
        metrics: String,
        /// Minutes of simulated daily life.
        #[arg(long, default_value_t = 30.0)]
        minutes: f64,
        /// Run the wearables as emulated serial devices on pseudo-terminals
        /// (an Xsens MTi, a Shimmer3 and a line-protocol wearable), read
        /// through the station's serial code path.
        #[arg(long)]
        emulated: bool,
    },
    /// (station process) acquisition of one sensor; started by the supervisor.
    #[command(hide = true)]
    Acquire(incline_acquire::AcquireArgs),
    /// (station process) filter worker of one segment; started by the supervisor.
    #[command(hide = true)]
    Worker(incline_worker::WorkerArgs),
    /// (station process) publisher: recordings and /metrics; started by the supervisor.
    #[command(hide = true)]
    Publisher(incline_publisher::PublisherArgs),
    /// Decode a device's byte stream (a capture, or an incline raw
    /// recording) into one CSV row per sample; rejected frames are skipped
    /// and counted on stderr.
    Decode(decode::DecodeArgs),
    /// Emulate a serial device on a pseudo-terminal: prints the terminal's
    /// path as the first line on stdout, then behaves like the device there
    /// (answers its configuration, streams simulated motion at its rate).
    ///
    /// Example: `incline emulate xbus --pty --scenario crate --link /tmp/mti`
    /// then a station file with `port = "/tmp/mti"`.
    Emulate(emulate::EmulateArgs),
    /// List serial ports (with USB ids where the system knows them) and HID
    /// devices that look like accelerometers.
    Devices,
    /// Soak test: the real station (every process) for simulated days with
    /// faults injected by PID (kills, hangs, a full disk, the supervisor
    /// killed and restarted), every recorded row checked against the
    /// offline filter; DIR/soak.json and plots. Exit 0 only when all held.
    Soak(Box<soak::SoakArgs>),
    /// Benchmarks that print JSON lines.
    Bench {
        #[command(subcommand)]
        what: bench::BenchWhat,
    },
}

fn main() -> ExitCode {
    // A bad command line is a configuration error (exit 1), as for every
    // station process; --help and --version exit 0.
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    let code = |c: i32| ExitCode::from(c.clamp(0, 255) as u8);
    // The subscriber first, named for the process this command is (the
    // services' own `init` calls then change nothing).
    let program = match &cli.command {
        Command::Acquire(_) => "incline-acquire",
        Command::Worker(_) => "incline-worker",
        Command::Publisher(_) => "incline-publisher",
        Command::Soak(_) => "incline-soak",
        Command::Emulate(_) => "incline-emulate",
        _ => "incline",
    };
    incline_telemetry::log::init_with(program, cli.log_format);
    let station_command = matches!(
        cli.command,
        Command::Run { .. }
            | Command::Replay { .. }
            | Command::Demo { .. }
            | Command::Supervise { .. }
    );
    let result = match cli.command {
        Command::Fixture { behaviour, after } => {
            return code(incline_supervisor::fixture::run(behaviour, after))
        }
        Command::Supervise { spec } => station::commands::supervise(&spec),
        Command::Acquire(a) => return code(incline_acquire::run_acquire(a)),
        Command::Worker(a) => return code(incline_worker::run_worker(a)),
        Command::Publisher(a) => return code(incline_publisher::run_publisher(a)),
        Command::Estimate {
            input,
            output,
            method,
            params,
            axis,
            saturation,
            rate,
            calibrate,
            calibration,
            parquet_encoding,
        } => estimate::run_counted(
            &input,
            &output,
            method,
            params.as_deref(),
            axis,
            saturation,
            rate,
            estimate::Calibration {
                on: calibrate,
                settings: calibration,
            },
            if parquet_encoding == "fast" {
                incline_store::ParquetEncoding::Fast
            } else {
                estimate::PARQUET_ENCODING
            },
        )
        .map(|_| ()),
        Command::Calibrate(args) => calibrate::run(&args),
        Command::Identify {
            recording,
            truth,
            output,
        } => estimate::identify(&recording, &truth, &output),
        Command::Simulate(args) => simulate::run(&args),
        Command::Evaluate {
            estimates,
            truth,
            plot,
            axis,
            baselines,
            table,
        } => evaluate::run(&estimates, &truth, plot.as_deref(), axis, &baselines, table),
        Command::Params => toml::to_string(&incline_filter::Params::default())
            .map(|s| print!("{s}"))
            .map_err(anyhow::Error::from),
        Command::Bench { what } => bench::run(what),
        Command::Soak(args) => {
            return match soak::run(&args) {
                Ok(true) => ExitCode::SUCCESS,
                Ok(false) => {
                    tracing::error!("the soak failed: see failures in soak.json");
                    ExitCode::from(3)
                }
                Err(e) => {
                    tracing::error!(error = format!("{e:#}"), "the soak could not run");
                    ExitCode::from(1)
                }
            };
        }
        Command::Decode(args) => decode::run(&args),
        Command::Emulate(args) => emulate::run(&args),
        Command::Devices => devices::run(),
        Command::Run { station, fresh } => station::commands::run_station(&station, fresh),
        Command::Replay {
            files,
            segment,
            speed,
            out,
            metrics,
            rotate,
            compression,
            fresh,
            calibrate,
            calibration,
        } => station::commands::replay(
            &files,
            &segment,
            &out,
            station::commands::ReplayOptions {
                speed,
                metrics,
                recording: incline_publisher::recording::RecordingOptions {
                    rotation: rotate,
                    compression,
                    zstd_level: 1,
                    ..Default::default()
                },
                fresh,
                calibrate: calibrate.then_some(calibration),
            },
        ),
        Command::Demo {
            seconds,
            metrics,
            minutes,
            emulated,
        } => {
            let m = if metrics == "off" {
                Ok(None)
            } else {
                metrics
                    .parse()
                    .map(Some)
                    .map_err(|e| anyhow::anyhow!("--metrics {metrics:?}: {e}"))
            };
            m.and_then(|m| station::commands::demo(seconds, m, minutes, emulated))
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("incline: {e:#}");
            // The station commands fail at run time (shared memory, a
            // process given up on); the offline ones on their input.
            if station_command && e.downcast_ref::<incline_process::ConfigError>().is_none() {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
