//! A physically consistent simulator of a body-worn 3-D accelerometer (and
//! optionally a gyroscope), with ground truth: the true up vector and the
//! true offset of every sample.
//!
//! Signal model (ALGORITHM.md §1), sensor frame (x cranial, y forward, z left):
//! `y = a - g + b + v`; at rest `y = g0 · up` (+1 g upwards).
//!
//! - **Kinematics**: a subject whose heading, pelvis, trunk and thigh angles
//!   and hip position are smooth analytic trajectories (minimum-jerk moves
//!   plus enveloped sinusoids, exact first and second derivatives). The
//!   sensor's acceleration is exact: hip acceleration plus, along the lever
//!   arms (hip → L5 → T4/T5, hip → sacrum, hip → hip joint → mid-thigh), the
//!   tangential `α × r` and centripetal `ω × (ω × r)` terms. The truth up
//!   vector and the specific force agree to rounding; a still posture reads
//!   exactly `g0 · up`.
//! - **Scenarios** ([`Scenario`]): crate lifting like the paper (a stack moved
//!   between two places, one crate per `pace` s, bend depth from the crate's
//!   height) and daily life of any length (postures, walking, transitions,
//!   nights in bed on long recordings; bouts listed in the meta file).
//! - **Sensor errors** ([`sim`]): misalignment `R_mis`, white noise, offset
//!   with exponential drift and random walk, saturation, dropouts (missing
//!   samples, time jumps), gyroscope noise and bias.
//! - **Output** ([`writer`]): the reference CSV and JSON formats of
//!   `data/sim` (recording, truth, meta).
//!
//! Seeded and deterministic: the same [`SimConfig`] gives the same bytes (own
//! xoshiro256** generator, own number formatting; floating-point `sin`,
//! `cos`, `exp`, `ln` come from the platform's maths library). The generator
//! streams ([`Simulation`] is an iterator), so a day or a week at 100 Hz never
//! needs its samples in memory (a day takes seconds).
//!
//! Several sensors on one subject: the movement depends on `seed` only, so
//! the same settings with another `seg` (trunk, pelvis, thigh) give the same
//! activities seen by another sensor (with its own misalignment and noise).
//!
//! ```
//! use incline_sim::{SimConfig, Simulation};
//! let cfg = SimConfig { dur: 2.0, ..SimConfig::default() };
//! let rows: Vec<_> = Simulation::new(&cfg).unwrap().collect();
//! assert_eq!(rows.len(), 200);
//! let r = &rows[0];
//! let (y, up) = (r.sample.acc, r.up);
//! assert!((y[0] - 9.81 * up[0]).abs() < 0.5);
//! ```
#![warn(missing_docs)]

mod body;
pub mod config;
mod math;
mod plan;
pub mod rng;
pub mod sim;
mod track;
pub mod writer;

pub use config::{Scenario, Segment, SimConfig, SimError};
pub use plan::{Activity, Posture};
pub use sim::{SimMeta, SimRow, SimStats, Simulation};
pub use writer::{meta_json, push_fixed, run, write_meta, write_trial, RecordingReader, SimWriter};
