//! `incline bench`: throughput figures as JSON lines, measured here and now
//! (one core, wall clock, best of several repetitions), never asserted.

use anyhow::Result;
use clap::Subcommand;
use incline_filter::{Kalman, Method, Params, Sample};
use std::time::Instant;

/// What to measure.
#[derive(Subcommand)]
pub enum BenchWhat {
    /// Time the filter core on one core: one JSON line per method,
    /// `{"method":..,"samples":N,"samples_per_s":X}`.
    Filter {
        /// Samples per run (simulated crate lifting on the trunk, 100 Hz).
        #[arg(long, default_value_t = 2_000_000)]
        samples: usize,
        /// Repetitions; the best is reported.
        #[arg(long, default_value_t = 3)]
        repeat: usize,
    },
}

fn simulated(n: usize, gyro: bool) -> Result<Vec<Sample>> {
    let cfg = incline_sim::SimConfig {
        dur: n as f64 / 100.0 + 1.0,
        gyro,
        ..Default::default()
    };
    Ok(incline_sim::Simulation::new(&cfg)?
        .take(n)
        .map(|r| r.sample)
        .collect())
}

fn best_of<F: FnMut() -> usize>(repeat: usize, mut f: F) -> (f64, usize) {
    let mut best = f64::INFINITY;
    let mut keep = 0;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        keep = f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    (best, keep)
}

/// Run a benchmark.
pub fn run(what: BenchWhat) -> Result<()> {
    match what {
        BenchWhat::Filter { samples, repeat } => {
            let p = Params::default();
            let acc = simulated(samples, false)?;
            let gyro = simulated(samples, true)?;
            let n = acc.len();
            let line = |method: &str, secs: f64| {
                println!(
                    "{}",
                    serde_json::json!({
                        "method": method,
                        "samples": n,
                        "seconds": secs,
                        "samples_per_s": (n as f64 / secs).round(),
                    })
                );
            };
            // The causal filter, one sample at a time as the station runs it.
            let (secs, _) = best_of(repeat, || {
                let mut k = Kalman::new(&p, 100.0).map(Some).unwrap_or(None);
                let mut sink = 0.0;
                if let Some(k) = k.as_mut() {
                    for s in &acc {
                        sink += std::hint::black_box(k.step(s)).incl_deg;
                    }
                }
                std::hint::black_box(sink) as usize
            });
            line("kalman", secs);
            let (secs, _) = best_of(repeat, || {
                let mut k = Kalman::new(&p, 100.0).map(Some).unwrap_or(None);
                let mut sink = 0.0;
                if let Some(k) = k.as_mut() {
                    for s in &gyro {
                        sink += std::hint::black_box(k.step(s)).incl_deg;
                    }
                }
                std::hint::black_box(sink) as usize
            });
            line("kalman-gyro", secs);
            for m in [Method::Smoother, Method::Lowpass, Method::LowpassCausal] {
                let (secs, _) = best_of(repeat, || {
                    incline_filter::estimate(&acc, &p, m)
                        .map(|v| std::hint::black_box(v).len())
                        .unwrap_or(0)
                });
                line(m.name(), secs);
            }
            Ok(())
        }
    }
}
