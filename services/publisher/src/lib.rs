//! The publisher, one process per station: every segment's estimates into
//! its recording and the station's Prometheus metrics.
//!
//! * [`recorder`]: the event loop over the segments' estimate streams, in
//!   the format `incline estimate` writes (byte-identical for the same
//!   samples); nothing lost without a gap record and a count.
//! * [`recording`]: the recording's files (rotation per UTC day or hour,
//!   zstd frames, Parquet for closed periods, retention), the cursor that
//!   makes restarts exact, and the writer thread behind a bounded queue.
//! * [`metrics`]: what is read into /metrics at every scrape (the
//!   supervisor's restart counts, calibration files, the disks).
//!
//! [`args`] is the process's command line ([`PublisherArgs`]) and its entry
//! point ([`run_publisher`]).
#![warn(missing_docs)]

pub mod args;
pub mod metrics;
pub mod recorder;
pub mod recording;

pub use args::{run_publisher, PublisherArgs};
