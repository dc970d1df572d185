//! The station commands: `incline run`, `incline replay`, `incline demo`,
//! `incline bench pipeline`.
pub mod commands;
pub mod config;
pub mod guard;
pub mod supervisor;
