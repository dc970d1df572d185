//! The station commands: `incline run`, `incline replay`, `incline demo`,
//! `incline bench pipeline`, `incline supervise` (a list of processes under
//! the station's policy) and its test fixture.
pub mod commands;
pub mod config;
pub mod fixture;
pub mod guard;
pub mod supervisor;
