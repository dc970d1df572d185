//! `incline-publisher`: records every segment's estimates into
//! `DIR/<segment>.csv` (see `incline_station::recorder`) and, with
//! `--metrics ADDR`, serves the station's Prometheus metrics at
//! `http://ADDR/metrics` (arguments: `incline_station::cli::PublisherArgs`).
//! Exits 0 once every segment has seen its end of stream, or on
//! SIGINT/SIGTERM. Joins the station named by the environment
//! (`INCLINE_STATION_PREFIX`). Exit codes: 0 clean, 1 configuration, 2
//! runtime.

use clap::Parser;
use incline_station::cli::{self, PublisherArgs};

/// Record estimate streams to CSV files and serve their metrics.
#[derive(Debug, Parser)]
#[command(name = "incline-publisher", version)]
struct Cli {
    #[command(flatten)]
    args: PublisherArgs,
}

fn main() {
    let cli: Cli = cli::parse_or_exit();
    std::process::exit(cli::run_publisher(cli.args));
}
