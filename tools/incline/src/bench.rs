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
    /// The whole multi-process station on N simulated sensors: one JSON
    /// line per stage (`{"stage":"end_to_end","samples":..,"lost":0,
    /// "p50_us":..,"p99_us":..,"p999_us":..,"max_us":..,"cpu_percent":..}`),
    /// one per process with its CPU, and with `--rate max` one line with
    /// `"throughput_samples_per_s"`.
    Pipeline {
        /// Simulated sensors (one segment each).
        #[arg(long, default_value_t = 8)]
        sensors: usize,
        /// Sample rate in Hz, replayed in real time, or `max`: as fast as
        /// the pipeline takes.
        #[arg(long, default_value = "100")]
        rate: String,
        /// Seconds of data per sensor.
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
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
            for (name, data) in [("kalman", &acc), ("kalman-gyro", &gyro)] {
                let mut k = Kalman::new(&p, 100.0)?;
                let (secs, _) = best_of(repeat, || {
                    k.reset();
                    let mut sink = 0.0;
                    for s in data.iter() {
                        sink += std::hint::black_box(k.step(s)).incl_deg;
                    }
                    std::hint::black_box(sink) as usize
                });
                line(name, secs);
            }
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
        BenchWhat::Pipeline {
            sensors,
            rate,
            seconds,
        } => pipeline(sensors, &rate, seconds),
    }
}

/// Per-stage latency histograms of `incline bench pipeline`.
struct PipeStats {
    stages: [hdrhistogram::Histogram<u64>; 3],
    received: Vec<u64>,
    ended: Vec<bool>,
    first_ns: u64,
    last_ns: u64,
}

/// `incline bench pipeline`: the whole multi-process station on simulated
/// sensors; this process subscribes to every estimate stream beside the
/// publisher and measures each stage from the time stamps the samples carry.
pub fn pipeline(sensors: usize, rate: &str, seconds: f64) -> Result<()> {
    use crate::station::{commands, supervisor};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};
    use std::time::Duration;
    if sensors == 0 || sensors > 32 {
        anyhow::bail!("--sensors {sensors}: give 1 to 32");
    }
    let (fs, speed) = if rate == "max" {
        (100.0, "max".to_string())
    } else {
        let r: f64 = rate
            .parse()
            .map_err(|_| anyhow::anyhow!("--rate {rate:?}: give a rate in Hz or max"))?;
        (r, "1".to_string())
    };
    let dir = commands::temp_dir("bench")?;
    let mut files = Vec::new();
    let mut expected = Vec::new();
    for i in 0..sensors {
        let c = incline_sim::SimConfig {
            scenario: incline_sim::Scenario::Adl,
            dur: seconds,
            fs,
            seed: 100 + i as u64,
            ..Default::default()
        };
        let name = format!("s{i}");
        let meta = incline_sim::write_trial(&c, &dir, &name)?;
        expected.push(meta.stats.samples);
        files.push((name.clone(), dir.join(format!("{name}.csv"))));
    }
    let cfg = commands::file_station(
        format!("bench-{}", std::process::id()),
        &files,
        &speed,
        dir.join("state"),
        dir.join("recordings"),
        None,
    )?;
    if rate == "max" {
        let r = pipeline_max(&cfg, &expected);
        let _ = std::fs::remove_dir_all(&dir);
        return r;
    }
    let names: Vec<String> = cfg.segments.iter().map(|g| g.name.clone()).collect();
    let result: Arc<Mutex<Option<PipeStats>>> = Arc::new(Mutex::new(None));
    let all_ended = Arc::new(AtomicBool::new(false));
    let probe = commands::Observer::default();
    let (p1, p2, res, ended1, ended2) = (
        probe.clone(),
        probe,
        result.clone(),
        all_ended.clone(),
        all_ended.clone(),
    );
    let opts = supervisor::RunOptions {
        until_complete: true,
        quiet_children: true,
        on_started: Some(Arc::new(move |station: &incline_ipc::Station| {
            let (res, ended, n) = (res.clone(), ended1.clone(), names.len());
            p1.start(station, "bench/probe", names.clone(), move |subs, stop| {
                let st = probe_streams(subs, stop, n, &ended)?;
                if let Ok(mut g) = res.lock() {
                    *g = Some(st);
                }
                Ok(())
            });
        })),
        before_shutdown: Some(Arc::new(move || {
            // Let the probe see the last estimates before it stops.
            let t = std::time::Instant::now();
            while !ended2.load(Ordering::Acquire) && t.elapsed() < Duration::from_secs(10) {
                std::thread::sleep(Duration::from_millis(10));
            }
            p2.stop();
        })),
        ..Default::default()
    };
    let report = supervisor::run(&cfg, &opts)?;
    let _ = std::fs::remove_dir_all(&dir);
    let stats = result
        .lock()
        .ok()
        .and_then(|mut g| g.take())
        .ok_or_else(|| anyhow::anyhow!("the probe measured nothing"))?;
    let total_cpu: f64 = report.cpu_s.values().sum();
    let cpu_percent = 100.0 * total_cpu / report.wall_s.max(1e-9);
    let received: u64 = stats.received.iter().sum();
    let expected_total: u64 = expected.iter().sum();
    let lost = expected_total.saturating_sub(received);
    for (k, name) in ["device_to_worker", "worker_to_publisher", "end_to_end"]
        .iter()
        .enumerate()
    {
        let h = &stats.stages[k];
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
        println!(
            "{}",
            serde_json::json!({
                "stage": name,
                "sensors": sensors,
                "rate": rate,
                "samples": h.len(),
                "lost": lost,
                "p50_us": us(0.5),
                "p99_us": us(0.99),
                "p999_us": us(0.999),
                "max_us": h.max() as f64 / 1e3,
                "cpu_percent": (cpu_percent * 100.0).round() / 100.0,
            })
        );
    }
    for (p, c) in &report.cpu_s {
        println!(
            "{}",
            serde_json::json!({"process": p, "cpu_s": c, "cpu_percent": (10000.0 * c / report.wall_s.max(1e-9)).round() / 100.0})
        );
    }
    Ok(())
}

/// The probe's event loop: latency per stage from the time stamps each
/// estimate carries, until every stream has ended (or it is stopped).
fn probe_streams(
    subs: &[incline_ipc::EstimateSubscriber],
    stop: &incline_ipc::StopSignal,
    n: usize,
    ended: &std::sync::atomic::AtomicBool,
) -> Result<PipeStats> {
    use incline_ipc::{EventLoop, Flow, StreamEvent};
    use incline_layout::raw_flags;
    use std::sync::atomic::Ordering;
    let mk = || hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3);
    let mut st = PipeStats {
        stages: [mk()?, mk()?, mk()?],
        received: vec![0; n],
        ended: vec![false; n],
        first_ns: 0,
        last_ns: 0,
    };
    let mut lp = EventLoop::new();
    lp.stop_on(stop);
    for (i, s) in subs.iter().enumerate() {
        lp.watch(s, None, move |st: &mut PipeStats, ev| {
            if let StreamEvent::Sample(e) = ev {
                let now = incline_ipc::monotonic_ns();
                if e.flags & raw_flags::NO_DATA == 0 {
                    st.received[i] += 1;
                    if st.first_ns == 0 {
                        st.first_ns = now;
                    }
                    st.last_ns = now;
                    let d = |a: u64, b: u64| b.saturating_sub(a).max(1);
                    let _ = st.stages[0].record(d(e.host_recv_ns, e.worker_recv_ns));
                    let _ = st.stages[1].record(d(e.worker_send_ns, now));
                    let _ = st.stages[2].record(d(e.host_recv_ns, now));
                }
                if e.flags & raw_flags::END_OF_STREAM != 0 {
                    st.ended[i] = true;
                    if st.ended.iter().all(|&x| x) {
                        ended.store(true, Ordering::Release);
                    }
                }
            }
            Flow::Continue
        });
    }
    lp.run(&mut st)?;
    Ok(st)
}

/// `--rate max`: no probe (it would take CPU from the station it measures):
/// the time from the start of acquisition until the publisher has written
/// and synced every row of every segment, and the rows counted in the
/// recordings.
fn pipeline_max(cfg: &crate::station::config::StationConfig, expected: &[u64]) -> Result<()> {
    use crate::station::supervisor;
    use std::sync::{Arc, Mutex};
    use std::time::Instant;
    let t0: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
    let t1: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
    let (a, b) = (t0.clone(), t1.clone());
    let opts = supervisor::RunOptions {
        until_complete: true,
        on_started: Some(Arc::new(move |_: &incline_ipc::Station| {
            if let Ok(mut g) = a.lock() {
                *g = Some(Instant::now());
            }
        })),
        before_shutdown: Some(Arc::new(move || {
            if let Ok(mut g) = b.lock() {
                *g = Some(Instant::now());
            }
        })),
        ..Default::default()
    };
    let report = supervisor::run(cfg, &opts)?;
    if !report.completed {
        anyhow::bail!("the station did not complete: failed {:?}", report.failed);
    }
    let (Some(start), Some(end)) = (
        t0.lock().ok().and_then(|g| *g),
        t1.lock().ok().and_then(|g| *g),
    ) else {
        anyhow::bail!("the station did not start");
    };
    let mut rows = 0u64;
    for g in &cfg.segments {
        let p = cfg.record_dir.join(format!("{}.csv", g.name));
        let text = std::fs::read(&p)?;
        rows += text
            .iter()
            .filter(|&&c| c == b'\n')
            .count()
            .saturating_sub(1) as u64;
    }
    let expected_total: u64 = expected.iter().sum();
    let secs = end.duration_since(start).as_secs_f64();
    for (p, c) in &report.cpu_s {
        println!(
            "{}",
            serde_json::json!({"process": p, "cpu_s": c, "cpu_percent": (10000.0 * c / report.wall_s.max(1e-9)).round() / 100.0})
        );
    }
    println!(
        "{}",
        serde_json::json!({
            "throughput_samples_per_s": (rows as f64 / secs.max(1e-9)).round(),
            "samples": rows,
            "lost": expected_total.saturating_sub(rows),
            "sensors": cfg.sensors.len(),
            "seconds": secs,
        })
    );
    Ok(())
}
