//! A physically consistent simulator of a body-worn 3-D accelerometer (and
//! optionally a gyroscope), with ground truth: the true up vector and the
//! true offset for every sample.
//!
//! Signal model (ALGORITHM.md §1), sensor frame (x cranial, y forward, z left):
//! `y = a - g + b + v`; at rest `y = g0 · up`.
//!
//! - **Kinematics** ([`body`]): a subject whose heading, pelvis, trunk and
//!   thigh angles and hip position are smooth analytic trajectories
//!   ([`track`]); the sensor's acceleration is exact (hip acceleration, lever
//!   arms' tangential and centripetal terms), so the truth up vector and the
//!   specific force agree to rounding.
//! - **Scenarios** ([`plan`]): crate lifting like the paper, or daily life of
//!   any length (postures, walking, transitions, nights).
//! - **Sensor errors** ([`sim`]): misalignment, white noise, offset with
//!   drift and random walk, saturation, dropouts, gyroscope noise and bias.
//! - **Output** ([`writer`]): the reference CSV and JSON formats.
//!
//! Seeded and deterministic: the same [`SimConfig`] gives the same bytes.
//! The generator streams ([`Simulation`] is an iterator), so a day or a week
//! at 100 Hz never needs its samples in memory.
//!
//! ```
//! use incline_sim::{SimConfig, Simulation};
//! let cfg = SimConfig { dur: 2.0, ..SimConfig::default() };
//! let rows: Vec<_> = Simulation::new(&cfg).unwrap().collect();
//! assert_eq!(rows.len(), 200);
//! ```
#![warn(missing_docs)]

pub mod body;
pub mod config;
pub mod math;
pub mod plan;
pub mod rng;
pub mod sim;
pub mod track;
pub mod writer;

pub use config::{Scenario, Segment, SimConfig, SimError};
pub use plan::{Activity, Posture};
pub use sim::{SimMeta, SimRow, SimStats, Simulation};
pub use writer::{meta_json, run, write_meta, write_trial, SimWriter};
