//! The station commands: `incline run`, `incline replay`, `incline demo`,
//! `incline bench pipeline` and `incline supervise` (a list of processes
//! under the station's policy). The station file, the supervisor and its
//! policy are `incline_supervisor`; these commands parse, call it, print.
pub mod commands;
