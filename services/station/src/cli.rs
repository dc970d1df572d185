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
#[derive(Debug, Clone, clap::Args)]
pub struct AcquireArgs {
    /// Raw stream key of the sensor (`incline/v2/raw/<SENSOR>`).
    #[arg(long)]
    pub sensor: String,
    /// Station-wide sensor number.
    #[arg(long, default_value_t = 0)]
    pub sensor_id: u32,
    /// The recording (CSV `t,ax,ay,az[,wx,wy,wz]` or Axivity `.cwa`).
    #[arg(long)]
    pub file: PathBuf,
    /// `max` (as fast as the pipeline takes) or N (N x real time).
    #[arg(long, default_value = "1")]
    pub speed: Speed,
    /// Segment whose estimates acknowledge this sensor's samples (needed for
    /// a lossless `--speed max`).
    #[arg(long)]
    pub ack_segment: Option<String>,
    /// Wait for this many raw subscribers before publishing.
    #[arg(long, default_value_t = 1)]
    pub wait_subscribers: usize,
}

/// `incline-worker`: filter one sensor's raw samples into one segment's
/// estimates.
#[derive(Debug, Clone, clap::Args)]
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
}

/// `incline-publisher`: record estimate streams to CSV files and, with
/// `--metrics`, serve them to Prometheus.
#[derive(Debug, Clone, clap::Args)]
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
    /// <count>, ...}}`), read on every scrape into
    /// `incline_process_restarts_total`; missing or unreadable: ignored.
    #[arg(long, value_name = "PATH")]
    pub status_file: Option<PathBuf>,
    /// The sensor label of a segment's metrics, `SEGMENT=SENSOR` (repeat
    /// per segment; default: the segment name).
    #[arg(long = "sensor-of", value_name = "SEGMENT=SENSOR", value_parser = parse_sensor_of)]
    pub sensor_of: Vec<(String, String)>,
}

fn parse_sensor_of(s: &str) -> Result<(String, String), String> {
    match s.split_once('=') {
        Some((seg, sensor)) if !seg.is_empty() && !sensor.is_empty() => {
            Ok((seg.to_string(), sensor.to_string()))
        }
        _ => Err(format!("expected SEGMENT=SENSOR, got {s:?}")),
    }
}

/// Runs `incline-acquire`; returns the exit code.
pub fn run_acquire(args: AcquireArgs) -> i32 {
    exit_code("incline-acquire", &acquire_main(args))
}

/// Runs `incline-worker`; returns the exit code.
pub fn run_worker(args: WorkerArgs) -> i32 {
    exit_code("incline-worker", &worker_main(args))
}

/// Runs `incline-publisher`; returns the exit code.
pub fn run_publisher(args: PublisherArgs) -> i32 {
    exit_code("incline-publisher", &publisher_main(args))
}

fn acquire_main(args: AcquireArgs) -> anyhow::Result<()> {
    let station = crate::station_from_env()?;
    let mut transport = FileTransport::open(&args.file)?;
    let cfg = AcquireConfig {
        sensor: args.sensor,
        sensor_id: args.sensor_id,
        speed: args.speed,
        ack_segment: args.ack_segment,
        wait_subscribers: args.wait_subscribers,
    };
    let r = acquire::run(&station, &cfg, &mut transport)?;
    if r.elapsed_s > 0.0 {
        eprintln!(
            "incline-acquire {}: published {} samples in {:.3} s ({:.0} samples/s){}",
            cfg.sensor,
            r.samples,
            r.elapsed_s,
            r.samples as f64 / r.elapsed_s,
            if r.ended { ", end of stream" } else { "" }
        );
    }
    Ok(())
}

fn worker_main(args: WorkerArgs) -> anyhow::Result<()> {
    let station = crate::station_from_env()?;
    let params = worker::load_params(args.params.as_deref())?;
    let segment = args.segment.unwrap_or_else(|| args.sensor.clone());
    worker::run(
        &station,
        WorkerConfig {
            sensor: args.sensor,
            segment,
            segment_id: args.segment_id,
            rate_hz: args.rate,
            params,
            checkpoint: args.checkpoint,
        },
    )
}

/// The supervisor's status file.
#[derive(Debug, Default, serde::Deserialize)]
struct StatusFile {
    #[serde(default)]
    restarts: BTreeMap<String, u64>,
}

/// Brings `restarts_total{process}` up to the counts in the status file at
/// `path` (counters only go up: a count below the metric is ignored).
/// A missing or corrupt file changes nothing.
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
    for (process, count) in status.restarts {
        let c = metrics
            .restarts_total
            .with_label_values(&[process.as_str()]);
        let have = c.get();
        if count > have {
            c.inc_by(count - have);
        }
    }
}

fn publisher_main(args: PublisherArgs) -> anyhow::Result<()> {
    let station = crate::station_from_env()?;
    let cfg = RecorderConfig {
        dir: args.dir,
        segments: args.segments,
        sensor_of: args.sensor_of.into_iter().collect(),
    };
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
            let server = incline_telemetry::serve(addr, move || {
                if let Some(p) = &status {
                    sync_restarts(&served, p);
                }
                served.render()
            })
            // A runtime error: the port may be free again on a restart.
            .context("serving /metrics")?;
            eprintln!(
                "incline-publisher: serving metrics on http://{}/metrics",
                server.addr
            );
            Some((m, server))
        }
    };
    let report = recorder::run(&station, &cfg, metrics.as_ref().map(|(m, _)| m))?;
    // The endpoint lives until the recording is complete.
    drop(metrics);
    for r in report {
        let h = &r.latency_ns;
        let us = |q: f64| {
            if h.is_empty() {
                0.0
            } else {
                h.value_at_quantile(q) as f64 / 1e3
            }
        };
        eprintln!(
            "incline-publisher {}: {} rows{}; host_recv->worker_send p50={:.1}us p99={:.1}us \
             p99.9={:.1}us max={:.1}us",
            r.segment,
            r.rows,
            if r.ended { ", end of stream" } else { "" },
            us(0.5),
            us(0.99),
            us(0.999),
            if h.is_empty() {
                0.0
            } else {
                h.max() as f64 / 1e3
            },
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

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
        std::fs::write(&p, r#"{"restarts": {"worker/trunk": 2, "acquire/s1": 0}}"#).expect("w");
        sync_restarts(&m, &p);
        sync_restarts(&m, &p);
        assert_eq!(get("worker/trunk"), 2);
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
