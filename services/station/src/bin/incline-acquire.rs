//! `incline-acquire`: one sensor's acquisition process, here with the file
//! transport (replay of a CSV or `.cwa` recording; see
//! `incline_station::acquire`; arguments: `incline_station::cli::AcquireArgs`).
//! Joins the station named by the environment (`INCLINE_STATION_PREFIX`).
//! Exit codes: 0 clean, 1 configuration, 2 runtime.

use clap::Parser;
use incline_station::cli::{self, AcquireArgs};

/// Replay a recording onto a sensor's raw stream.
#[derive(Debug, Parser)]
#[command(name = "incline-acquire", version)]
struct Cli {
    #[command(flatten)]
    args: AcquireArgs,
}

fn main() {
    let cli: Cli = cli::parse_or_exit();
    std::process::exit(cli::run_acquire(cli.args));
}
