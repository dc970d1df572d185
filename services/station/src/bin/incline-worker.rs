//! `incline-worker`: one segment's filter process (see
//! `incline_station::worker`; arguments: `incline_station::cli::WorkerArgs`).
//! Joins the station named by the environment (`INCLINE_STATION_PREFIX`).
//! Exit codes: 0 clean, 1 configuration, 2 runtime.

use clap::Parser;
use incline_station::cli::{self, WorkerArgs};

/// Filter one sensor's raw samples into one segment's estimates.
#[derive(Debug, Parser)]
#[command(name = "incline-worker", version)]
struct Cli {
    #[command(flatten)]
    args: WorkerArgs,
}

fn main() {
    let cli: Cli = cli::parse_or_exit();
    std::process::exit(cli::run_worker(cli.args));
}
