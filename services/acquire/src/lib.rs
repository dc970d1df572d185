//! Acquisition, one process per sensor: a [`Transport`] delivers decoded
//! samples and [`run`] stamps and publishes them as `RawSample`s on
//! `incline/v4/raw/<sensor>` (the publishing path, its pacing, the rewind
//! ring for a restarted worker: [`publish`]).
//!
//! The transports, each a room of its own:
//! * [`FileTransport`]: a recording (CSV, `.cwa` or an incline raw
//!   recording, recognised by content and streamed with
//!   `incline_devices::source`), resumable where it stopped ([`position`]);
//! * [`simulated`]: a simulated sensor generated as it is published (the
//!   soak test's inputs; its flags are `incline simulate`'s,
//!   [`simulate_args`]);
//! * [`live`]: a device over a [`live::Link`] (a [`serial`] port, a [`hid`]
//!   device) with its protocol, reconnection and time line, its bytes
//!   kept in a raw recording ([`rawsink`]).
//!
//! [`args`] is the process's command line ([`AcquireArgs`]) and its entry
//! point ([`run_acquire`]).
#![warn(missing_docs)]

pub mod args;
pub mod hid;
pub mod live;
pub mod position;
pub mod publish;
pub mod rawsink;
pub mod serial;
pub mod simulate_args;
pub mod simulated;

pub use args::{run_acquire, transport_from_args, AcquireArgs};
pub use publish::{
    run, AcquireConfig, AcquireReport, FileTransport, Speed, Transport, TransportSample,
    ACK_PATIENCE, ACK_WINDOW, REWIND_DEPTH, STALL_RELEASE, SUBSCRIBER_TIMEOUT,
};
