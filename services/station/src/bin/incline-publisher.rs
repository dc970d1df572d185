//! `incline-publisher`: records every segment's estimates into
//! `DIR/<segment>.csv` (see `incline_station::recorder`); exits 0 once every
//! segment has seen its end of stream. Joins the station named by the
//! environment (`INCLINE_STATION_PREFIX`). Exit codes: 0 clean, 1
//! configuration, 2 runtime.

use std::path::PathBuf;

use clap::Parser;
use incline_station::recorder::{self, RecorderConfig};

/// Record estimate streams to CSV files.
#[derive(Debug, Parser)]
#[command(name = "incline-publisher", version)]
struct Args {
    /// Directory of the recordings.
    #[arg(long)]
    dir: PathBuf,
    /// Estimate stream keys to record (repeat for several segments).
    #[arg(long = "segment", required = true)]
    segments: Vec<String>,
}

fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn run(args: Args) -> anyhow::Result<()> {
    let station = incline_station::station_from_env()?;
    let report = recorder::run(
        &station,
        &RecorderConfig {
            dir: args.dir,
            segments: args.segments,
        },
    )?;
    for (seg, rows, ended, mut lat) in report {
        lat.sort_unstable();
        eprintln!(
            "incline-publisher {seg}: {rows} rows{}; host_recv->worker_send p50={:.1}us p99={:.1}us",
            if ended { ", end of stream" } else { "" },
            percentile(&lat, 0.5) as f64 / 1e3,
            percentile(&lat, 0.99) as f64 / 1e3,
        );
    }
    Ok(())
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
    std::process::exit(incline_station::exit_code("incline-publisher", &result));
}
