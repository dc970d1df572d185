//! The calibrated filter's hot path, for instruction counts and bit
//! identity: `cargo run --release -p incline-filter --example calbench --
//! [SAMPLES]` prints, per run (crate lifting without temperature, daily
//! life with gain, offset and temperature errors; plain and calibrated), a
//! digest of every output bit and the samples per second. Under
//! `valgrind --tool=callgrind` the instruction count per sample is
//! repeatable whatever the machine is doing (`incline bench filter` is the
//! timing benchmark). A third argument REPEAT runs each filter that many
//! times over the same samples and prints the best rate (the simulation,
//! which takes longer than the filter, runs once): for comparing two
//! builds on a noisy machine.

use incline_filter::calibration::{CalibratedKalman, CalibrationModel};
use incline_filter::{Estimate, Kalman, Params, Sample};
use std::time::Instant;

fn digest(h: &mut u64, e: &Estimate) {
    let mut mix = |v: u64| {
        *h ^= v;
        *h = h.wrapping_mul(0x100_0000_01b3);
    };
    mix(e.t.to_bits());
    mix(e.incl_deg.to_bits());
    for k in 0..3 {
        mix(e.up[k].to_bits());
        mix(e.offset[k].to_bits());
        mix(e.offset_sd[k].to_bits());
        mix(e.free_acc[k].to_bits());
    }
    mix(u64::from(e.flags));
}

/// This thread's time on a CPU so far, s, from the scheduler's account
/// (`/proc/thread-self/schedstat`; None where there is none). On a shared
/// machine the wall clock counts the time other processes had the core
/// too; this does not (to within the scheduler tick it is updated at).
fn on_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

/// Run `f` `repeat` times (it returns the digest, the same each time) and
/// say how fast: the best run by the wall clock, and all runs together by
/// the time on a CPU.
fn timed(
    repeat: usize,
    n: usize,
    mut f: impl FnMut() -> Result<u64, Box<dyn std::error::Error>>,
) -> Result<(u64, String), Box<dyn std::error::Error>> {
    let mut h = 0;
    let mut best = f64::INFINITY;
    let cpu0 = on_cpu_s();
    for _ in 0..repeat {
        let t = Instant::now();
        h = f()?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    let wall = n as f64 / best / 1e6;
    let rate = match (cpu0, on_cpu_s()) {
        (Some(a), Some(b)) if b > a => {
            let cpu = (n * repeat) as f64 / (b - a) / 1e6;
            format!("{wall:.2} M/s  {cpu:.2} M/s on-CPU")
        }
        _ => format!("{wall:.2} M/s"),
    };
    Ok((h, rate))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: usize = std::env::args()
        .nth(1)
        .map(|v| v.parse())
        .transpose()?
        .unwrap_or(1_000_000);
    // Optionally only one of the four runs (`lifting/kalman`, ...): for
    // counting one run's instructions.
    let only = std::env::args().nth(2);
    let repeat: usize = std::env::args()
        .nth(3)
        .map(|v| v.parse())
        .transpose()?
        .unwrap_or(1)
        .max(1);
    let run = |name: &str, what: &str| {
        only.as_deref()
            .is_none_or(|o| o == format!("{name}/{what}"))
    };
    let crate_cfg = incline_sim::SimConfig {
        dur: n as f64 / 100.0 + 1.0,
        ..Default::default()
    };
    let lifting: Vec<(Sample, Option<f64>)> = incline_sim::Simulation::new(&crate_cfg)?
        .take(n)
        .map(|r| (r.sample, None))
        .collect();
    let adl_cfg = incline_sim::SimConfig::daily_life_with_errors(n as f64 / 100.0 + 1.0);
    let adl: Vec<(Sample, Option<f64>)> = incline_sim::Simulation::new(&adl_cfg)?
        .take(n)
        .map(|r| (r.sample, r.temp_c))
        .collect();
    let p = Params::default();
    let model = CalibrationModel::default();
    for (name, data) in [("lifting", &lifting), ("adl", &adl)] {
        if run(name, "kalman") {
            let (h, rate) = timed(repeat, data.len(), || {
                let mut k = Kalman::new(&p, 100.0)?;
                let mut h = 0xcbf2_9ce4_8422_2325u64;
                for (s, _) in data.iter() {
                    digest(&mut h, &k.step(s));
                }
                Ok(h)
            })?;
            println!("{name:8} kalman            digest {h:016x}  {rate}");
        }
        if run(name, "calibrated") {
            let (h, rate) = timed(repeat, data.len(), || {
                let mut k = CalibratedKalman::new(&p, 100.0, &model)?;
                let mut h = 0xcbf2_9ce4_8422_2325u64;
                for (s, temp) in data.iter() {
                    digest(&mut h, &k.step(s, *temp));
                }
                Ok(h)
            })?;
            println!("{name:8} kalman-calibrated digest {h:016x}  {rate}");
        }
    }
    Ok(())
}
