//! `incline-acquire`: one sensor's acquisition process, here with the file
//! transport (replay of a CSV or `.cwa` recording; see
//! `incline_station::acquire`). Joins the station named by the environment
//! (`INCLINE_STATION_PREFIX`). Exit codes: 0 clean, 1 configuration, 2
//! runtime.

use std::path::PathBuf;

use clap::Parser;
use incline_station::acquire::{self, AcquireConfig, FileTransport, Speed};

/// Replay a recording onto a sensor's raw stream.
#[derive(Debug, Parser)]
#[command(name = "incline-acquire", version)]
struct Args {
    /// Raw stream key of the sensor (`incline/v1/raw/<SENSOR>`).
    #[arg(long)]
    sensor: String,
    /// Station-wide sensor number.
    #[arg(long, default_value_t = 0)]
    sensor_id: u32,
    /// The recording (CSV `t,ax,ay,az[,wx,wy,wz]` or Axivity `.cwa`).
    #[arg(long)]
    file: PathBuf,
    /// `max` (as fast as the pipeline takes) or N (N x real time).
    #[arg(long, default_value = "1")]
    speed: Speed,
    /// Segment whose estimates acknowledge this sensor's samples (needed for
    /// a lossless `--speed max`).
    #[arg(long)]
    ack_segment: Option<String>,
    /// Wait for this many raw subscribers before publishing.
    #[arg(long, default_value_t = 1)]
    wait_subscribers: usize,
}

fn run(args: Args) -> anyhow::Result<()> {
    let station = incline_station::station_from_env()?;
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
    std::process::exit(incline_station::exit_code("incline-acquire", &result));
}
