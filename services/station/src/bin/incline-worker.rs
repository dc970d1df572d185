//! `incline-worker`: one segment's filter process (see
//! `incline_station::worker`). Joins the station named by the environment
//! (`INCLINE_STATION_PREFIX`). Exit codes: 0 clean, 1 configuration, 2
//! runtime.

use std::path::PathBuf;

use clap::Parser;
use incline_station::worker::{self, WorkerConfig};

/// Filter one sensor's raw samples into one segment's estimates.
#[derive(Debug, Parser)]
#[command(name = "incline-worker", version)]
struct Args {
    /// Raw stream key of the sensor (`incline/v1/raw/<SENSOR>`).
    #[arg(long)]
    sensor: String,
    /// Estimate stream key of the segment (default: the sensor key).
    #[arg(long)]
    segment: Option<String>,
    /// Station-wide segment number.
    #[arg(long)]
    segment_id: u32,
    /// Sample rate of the sensor, Hz.
    #[arg(long)]
    rate: f64,
    /// Filter parameters (TOML, the keys of `incline estimate --params`).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Calibration checkpoint (JSON; resumed from if present).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
}

fn run(args: Args) -> anyhow::Result<()> {
    let station = incline_station::station_from_env()?;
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

fn main() {
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            std::process::exit(if e.use_stderr() {
                incline_station::EXIT_CONFIG
            } else {
                incline_station::EXIT_OK
            });
        }
    };
    let result = run(args);
    std::process::exit(incline_station::exit_code("incline-worker", &result));
}
