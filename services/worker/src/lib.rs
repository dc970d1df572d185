//! The filter worker, one process per segment: its sensor's raw samples in,
//! one estimate per sample out, through the filter `incline estimate` runs
//! offline (`incline_filter::Kalman`, or `CalibratedKalman` with online
//! calibration), checkpointed so a restart continues exactly
//! ([`segment`]: the event loop, resends, the rewind request, checkpoints
//! held until recorded).
//!
//! [`args`] is the process's command line ([`WorkerArgs`]) and its entry
//! point ([`run_worker`]). The checkpoint's file format is in
//! `incline_process::checkpoint`, which acquisition and the publisher read
//! too.
#![warn(missing_docs)]

pub mod args;
pub mod segment;

pub use args::{run_worker, WorkerArgs};
pub use segment::{
    is_resend, load_calibration_model, load_params, run, CalibrationConfig, WorkerConfig,
    CALIBRATION_WRITE_EVERY, CHECKPOINT_INTERVAL_S, RESEND_WINDOW, REWIND_WAIT, SILENCE_DEADLINE,
    SILENCE_REPORT_MAX, STOP_RECORDED_WAIT, UNCONNECTED_WARN,
};
