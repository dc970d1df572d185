//! Fixed-layout payloads that incline's processes exchange over iceoryx2 shared
//! memory, and the one definition of every service that carries them.
//!
//! Why a crate of its own: every process (acquisition, worker, publisher,
//! recorder, tests) must agree byte for byte on what a sample is and on each
//! service's limits, because the first process to create a service fixes them
//! and later openers must ask for no more. Keeping both here, pure and without
//! iceoryx2 itself, lets the layouts be checked at compile time and the
//! service definitions be tested without shared memory.
//!
//! * [`RawSample`]: one accelerometer (and gyro) sample from acquisition.
//! * [`Estimate`]: one filter output from a segment's worker.
//! * [`Recorded`]: how far a segment's recording has got (the publisher's
//!   acknowledgement, which full-speed replays pace on).
//! * [`Resume`]: a restarted worker's request for the raw samples since its
//!   checkpoint (acquisition sends them again).
//! * [`services`]: names, payload types, buffer sizes, history and port limits.
#![warn(missing_docs)]

pub mod estimate;
pub mod raw;
pub mod recorded;
pub mod resume;
pub mod services;

pub use estimate::{filter_flags, Estimate};
pub use raw::{raw_flags, RawSample};
pub use recorded::{recorded_flags, Recorded};
pub use resume::{resume_flags, Resume};

/// The marker trait every payload implements so that iceoryx2 accepts it
/// (re-exported from `iceoryx2-bb-elementary-traits`, the crate
/// `iceoryx2::prelude::ZeroCopySend` comes from).
pub use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
