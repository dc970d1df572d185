//! The supervisor: the station file resolved into the processes of a
//! station, and the policy that keeps them running.
//!
//! * [`config`]: `station.toml` read and checked (every bad key named) into
//!   a [`config::StationConfig`]; each process's typed arguments
//!   (`incline_acquire::AcquireArgs`, `incline_worker::WorkerArgs`,
//!   `incline_publisher::PublisherArgs`) are built from it, never strings.
//! * [`supervisor`]: the station as a list of process specs started in
//!   data-flow order, restarted per policy with backoff, killed when hung
//!   (heartbeats), stopped in order; [`supervisor::run_specs`] takes any
//!   list of specs, so tests give it misbehaving processes ([`fixture`]).
//! * [`guard`]: one station per name and state folder (locks), children
//!   that die with the supervisor, what a killed supervisor left reaped,
//!   signals.
//! * [`state`]: the state folder between runs (`--fresh`, a replay's new
//!   recordings): nothing recorded deleted, only kept aside.
#![warn(missing_docs)]

pub mod config;
pub mod fixture;
pub mod guard;
pub mod state;
pub mod supervisor;
