//! `incline worker` (`incline-worker`): one segment's filter process, its
//! command line ([`WorkerArgs`]) resolved into a [`WorkerConfig`], then
//! [`crate::run`].

use std::path::PathBuf;

use incline_process::station_from_env;

use crate::{CalibrationConfig, WorkerConfig};

/// `incline-worker`: filter one sensor's raw samples into one segment's
/// estimates.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Serialize)]
pub struct WorkerArgs {
    /// Raw stream key of the sensor (`incline/v4/raw/<SENSOR>`).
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
    /// No incline publisher records this segment: write checkpoints when
    /// made (by default each waits until the segment's recording has the
    /// rows it covers, so a crash of both never loses rows between them).
    #[arg(long)]
    pub unrecorded: bool,
    /// Calibrate gain, offset and temperature drift online and feed the
    /// filter calibrated acceleration (as `incline estimate --calibrate`).
    #[arg(long)]
    pub calibrate: bool,
    /// Calibration settings (TOML, the keys of `incline calibrate
    /// --calibration`; with --calibrate).
    #[arg(long, requires = "calibrate")]
    pub calibration: Option<PathBuf>,
    /// The physical sensor whose calibration this is: its device id or
    /// serial (default: the sensor key).
    #[arg(long, requires = "calibrate")]
    pub device: Option<String>,
    /// The sensor's calibration file (JSON: written while calibrating, read
    /// at start when the checkpoint does not carry this device's
    /// calibration).
    #[arg(long, requires = "calibrate")]
    pub calibration_file: Option<PathBuf>,
    /// The sensor's device file (`incline_process::device_file`, written by
    /// its live acquisition): the device it names for each sample is the
    /// one calibrated (its calibration file beside --calibration-file);
    /// --device and --calibration-file stand for a device that says no
    /// identifier.
    #[arg(long, requires = "calibration_file")]
    pub device_file: Option<PathBuf>,
}

/// Runs `incline-worker`; returns the exit code.
pub fn run_worker(args: WorkerArgs) -> i32 {
    incline_process::run_process("incline-worker", args, worker_main)
}

fn worker_main(args: WorkerArgs) -> anyhow::Result<()> {
    let station = station_from_env()?;
    let params = crate::load_params(args.params.as_deref())?;
    let segment = args.segment.unwrap_or_else(|| args.sensor.clone());
    let calibration = if args.calibrate {
        Some(CalibrationConfig {
            model: crate::load_calibration_model(args.calibration.as_deref())?,
            device: args.device.unwrap_or_else(|| args.sensor.clone()),
            file: args.calibration_file,
            device_file: args.device_file,
        })
    } else {
        None
    };
    crate::run(
        &station,
        WorkerConfig {
            sensor: args.sensor,
            segment,
            segment_id: args.segment_id,
            rate_hz: args.rate,
            params,
            checkpoint: args.checkpoint,
            recorded: !args.unrecorded,
            calibration,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use incline_process::check_round_trip;

    #[test]
    fn the_command_line_round_trips_through_to_argv() {
        assert_eq!(
            check_round_trip::<WorkerArgs>(&[
                "--sensor",
                "s1",
                "--segment",
                "trunk",
                "--segment-id",
                "3",
                "--rate",
                "51.2",
                "--params",
                "/p/params.toml",
                "--checkpoint",
                "/s/cp.json",
                "--unrecorded",
                "--calibrate",
                "--calibration",
                "/c.toml",
                "--device",
                "AX3 #42",
                "--calibration-file",
                "/s/calibration/AX3__42.json",
                "--device-file",
                "/s/devices/s1.json",
            ]),
            Ok(())
        );
        assert_eq!(
            check_round_trip::<WorkerArgs>(&[
                "--sensor",
                "s1",
                "--segment-id",
                "0",
                "--rate",
                "100"
            ]),
            Ok(())
        );
        assert_eq!(
            check_round_trip::<WorkerArgs>(&[
                "--sensor=-s",
                "--segment-id",
                "1",
                "--rate",
                "100",
                "--calibrate",
                "--device=-AX3 42",
            ]),
            Ok(())
        );
    }
}
