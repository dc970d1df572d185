//! `incline publisher` (`incline-publisher`): the station's recorder and
//! /metrics, its command line ([`PublisherArgs`]) resolved into a
//! [`RecorderConfig`], then [`crate::recorder::run`].

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::Context;
use incline_process::{config_err, station_from_env};

use crate::metrics::{sync_calibration, sync_disk, sync_restarts};
use crate::recorder::{self, RecorderConfig};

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
    /// A calibrating segment whose device is learnt from the device,
    /// `SEGMENT=PATH` of its sensor's device file
    /// (`incline_process::device_file`): the calibration reported is that
    /// of the device the file names last (its file beside the
    /// `--calibration-of` one), else the `--calibration-of` file.
    #[arg(long = "device-file-of", value_name = "SEGMENT=PATH", value_parser = parse_calibration_of)]
    pub device_file_of: Vec<(String, PathBuf)>,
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

/// Runs `incline-publisher`; returns the exit code.
pub fn run_publisher(args: PublisherArgs) -> i32 {
    incline_process::run_process("incline-publisher", args, publisher_main)
}

fn publisher_main(args: PublisherArgs) -> anyhow::Result<()> {
    let station = station_from_env()?;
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
    for (seg, _) in &args.device_file_of {
        if !args.calibration_of.iter().any(|(s, _)| s == seg) {
            return Err(config_err(anyhow::anyhow!(
                "--device-file-of names segment {seg:?}, which has no --calibration-of"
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
            let device_files = args.device_file_of.clone();
            let server = incline_telemetry::serve(addr, move || {
                if let Some(p) = &status {
                    sync_restarts(&served, p);
                }
                // A device that says who it is chooses its file.
                let files: Vec<(String, PathBuf)> = calibration
                    .iter()
                    .map(|(seg, path)| {
                        let path = match device_files.iter().find(|(s, _)| s == seg) {
                            Some((_, d)) => {
                                incline_process::device_file::current_calibration_path(d, path)
                            }
                            None => path.clone(),
                        };
                        (seg.clone(), path)
                    })
                    .collect();
                sync_calibration(&served.calibration, &files);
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
    use incline_process::check_round_trip;

    #[test]
    fn the_command_line_round_trips_through_to_argv() {
        assert_eq!(
            check_round_trip::<PublisherArgs>(&[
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
                "--device-file-of",
                "trunk=/s/devices/t-dev.json",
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
            ]),
            Ok(())
        );
        assert_eq!(
            check_round_trip::<PublisherArgs>(&["--dir", "/r", "--segment", "a"]),
            Ok(())
        );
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
}
