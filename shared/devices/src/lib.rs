//! Device decoders: turn the bytes of a recording into
//! [`incline_filter::Sample`]s (time in s, specific force in m/s^2, rate of
//! turn in rad/s), so that the filter never sees a device format.
//!
//! Pure: every decoder takes bytes (`&[u8]`, `impl Read` or `impl BufRead`)
//! and returns samples plus a report of what it skipped. Opening files is
//! [`source`]'s business alone. No decoder panics on any input: damaged input is skipped
//! and counted, and only input that cannot be the format at all is an error.
//!
//! - [`csv`]: text `t,ax,ay,az[,wx,wy,wz]` with a header line.
//! - [`cwa`]: Axivity AX3 / AX6 `.cwa` binary files.
//! - [`source`]: one way to open any recording (CSV, `.cwa`, raw), by
//!   content, streaming.
//!
//! Live devices (byte streams and reports, decoded incrementally through the
//! [`stream::Protocol`] state machine; each also has a [`stream::DeviceModel`]
//! for its emulator):
//! - [`xbus`]: Xsens MTi, Xbus over serial (MTData2).
//! - [`shimmer`]: Shimmer3 LogAndStream over Bluetooth serial.
//! - [`hid_sensor`]: HID Sensor Accelerometer 3D, decoded from its report
//!   descriptor ([`hid_descriptor`]: the general report-descriptor parser).
//! - [`line`](mod@line): a configurable text line protocol for DIY wearables.
//! - [`rawrec`]: the raw recording format (transport bytes with host times,
//!   in checksummed blocks); [`replay`]: the one replay of its sessions and
//!   connections (for `incline decode` and [`source::RawSource`]).
#![warn(missing_docs)]

pub mod csv;
pub mod cwa;
pub mod estimate_csv;
pub mod hid_descriptor;
pub mod hid_sensor;
pub mod line;
pub mod protocols;
pub mod rawrec;
pub mod replay;
pub mod shimmer;
pub mod source;
pub mod stream;
pub mod timeline;
pub mod xbus;

pub use incline_filter::Sample;

/// Standard gravity, m/s^2 (the unit "g" of accelerometer data sheets):
/// the filter's one definition.
pub use incline_filter::STANDARD_GRAVITY;
