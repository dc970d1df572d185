//! `incline bench`: throughput figures as JSON lines, measured here and now
//! (one core, wall clock, best of several repetitions), never asserted.

use anyhow::{Context, Result};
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
        /// Seconds of the machine-floor run beside it (paced rates only; 0:
        /// none). Default: as long as the station's.
        #[arg(long)]
        floor_seconds: Option<f64>,
    },
    /// This machine's floor for a paced station: the same processes and
    /// wake-ups (a paced source, a relay, one sink per station) with
    /// nothing in them; one JSON line `{"stage":"machine_floor",..}` in
    /// the format of `pipeline`'s stages.
    Floor {
        /// Sources (one relay each).
        #[arg(long, default_value_t = 8)]
        sensors: usize,
        /// Samples per second per source.
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        /// Seconds.
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
    },
    /// `incline estimate` (kalman) of a recording into each format, the
    /// whole path (read, decode, filter, format/encode, write): one JSON
    /// line per format, `{"stage":"estimate","format":..,"samples":N,
    /// "seconds":..,"samples_per_s":X,"cpu_s":..,"bytes":..,"load_1m":..}`
    /// (best of `--repeat` by wall time; `cpu_s` is that run's CPU time of
    /// all threads). The outputs are removed.
    Estimate {
        /// The recording (.cwa, CSV or raw).
        #[arg(long)]
        input: std::path::PathBuf,
        /// Formats, comma separated: parquet, parquet-fast (lightly
        /// compressed: `ParquetEncoding::Fast`), csv, csv.zst.
        #[arg(long, default_value = "parquet,csv")]
        format: String,
        /// Repetitions per format; the best is reported.
        #[arg(long, default_value_t = 1)]
        repeat: usize,
        /// Where the outputs are written (default: the temp directory).
        #[arg(long)]
        dir: Option<std::path::PathBuf>,
    },
    /// (one process of `floor`; started by it)
    #[command(hide = true)]
    FloorNode(crate::floor::NodeArgs),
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

/// Daily life with gain, offset and temperature errors (and its temperature).
fn simulated_adl(n: usize) -> Result<Vec<(Sample, Option<f64>)>> {
    let cfg = incline_sim::SimConfig::daily_life_with_errors(n as f64 / 100.0 + 1.0);
    Ok(incline_sim::Simulation::new(&cfg)?
        .take(n)
        .map(|r| (r.sample, r.temp_c))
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
            // With the online calibration (`estimate --calibrate`): on the
            // same crate lifting, and on daily life with gain, offset and
            // temperature errors (still windows: the refits run), each beside
            // the plain filter on the same samples.
            let adl = simulated_adl(samples)?;
            let model = incline_filter::calibration::CalibrationModel::default();
            let with_temp: Vec<(Sample, Option<f64>)> = acc.iter().map(|s| (*s, None)).collect();
            for (name, data) in [
                ("kalman-calibrated", &with_temp),
                ("kalman-calibrated-adl", &adl),
            ] {
                let (secs, _) = best_of(repeat, || {
                    let Ok(mut k) =
                        incline_filter::calibration::CalibratedKalman::new(&p, 100.0, &model)
                    else {
                        return 0;
                    };
                    let mut sink = 0.0;
                    for (s, t) in data.iter() {
                        sink += std::hint::black_box(k.step(s, *t)).incl_deg;
                    }
                    std::hint::black_box(sink) as usize
                });
                line(name, secs);
            }
            let mut k = Kalman::new(&p, 100.0)?;
            let (secs, _) = best_of(repeat, || {
                k.reset();
                let mut sink = 0.0;
                for (s, _) in adl.iter() {
                    sink += std::hint::black_box(k.step(s)).incl_deg;
                }
                std::hint::black_box(sink) as usize
            });
            line("kalman-adl", secs);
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
            floor_seconds,
        } => pipeline(sensors, &rate, seconds, floor_seconds.unwrap_or(seconds)),
        BenchWhat::Floor {
            sensors,
            rate,
            seconds,
        } => {
            check_sensors(sensors)?;
            let f = crate::floor::measure(sensors, rate, seconds)?;
            println!("{}", f.to_json(sensors, &rate.to_string()));
            Ok(())
        }
        BenchWhat::FloorNode(a) => crate::floor::node(&a),
        BenchWhat::Estimate {
            input,
            format,
            repeat,
            dir,
        } => estimate(&input, &format, repeat, dir),
    }
}

/// CPU seconds (user + system, all threads) of this process so far.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    // utime and stime are the 12th and 13th fields after the command name.
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| {
        f.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (ticks(11) + ticks(12)) / 100.0
}

fn load_1m() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(f64::NAN)
}

/// `incline bench estimate`.
fn estimate(
    input: &std::path::Path,
    formats: &str,
    repeat: usize,
    dir: Option<std::path::PathBuf>,
) -> Result<()> {
    let dir = dir.unwrap_or_else(std::env::temp_dir);
    for f in formats.split(',').map(str::trim).filter(|f| !f.is_empty()) {
        // `parquet-fast`: Parquet with ParquetEncoding::Fast.
        let (ext, encoding) = match f {
            "parquet-fast" => ("parquet", incline_store::ParquetEncoding::Fast),
            _ => (f, crate::estimate::PARQUET_ENCODING),
        };
        let out = dir.join(format!("incline-bench-{}.{ext}", std::process::id()));
        let format = incline_store::Format::from_path(&out)
            .with_context(|| format!("--format {f}: give parquet, parquet-fast, csv or csv.zst"))?;
        let mut best: Option<(f64, f64, u64, u64)> = None;
        for _ in 0..repeat.max(1) {
            let (t, c) = (Instant::now(), cpu_seconds());
            let n = crate::estimate::run_counted(
                input,
                &out,
                Method::Kalman,
                None,
                None,
                None,
                None,
                crate::estimate::Calibration {
                    on: false,
                    settings: None,
                },
                encoding,
            );
            let secs = t.elapsed().as_secs_f64();
            let cpu = cpu_seconds() - c;
            let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
            let _ = std::fs::remove_file(&out);
            let n = n?;
            if best.is_none_or(|b| secs < b.0) {
                best = Some((secs, cpu, n, bytes));
            }
        }
        if let Some((secs, cpu, n, bytes)) = best {
            println!(
                "{}",
                serde_json::json!({
                    "stage": "estimate",
                    "format": format.extension(),
                    "parquet_encoding": format!("{encoding:?}"),
                    "input": input.display().to_string(),
                    "samples": n,
                    "seconds": secs,
                    "samples_per_s": (n as f64 / secs.max(1e-9)).round(),
                    "cpu_s": cpu,
                    "bytes": bytes,
                    "load_1m": load_1m(),
                })
            );
        }
    }
    Ok(())
}

fn check_sensors(sensors: usize) -> Result<()> {
    if sensors == 0 || sensors > 32 {
        anyhow::bail!("--sensors {sensors}: give 1 to 32");
    }
    Ok(())
}

/// Rows in a recording (lines after the header).
fn recorded_rows(path: &std::path::Path) -> Result<u64> {
    let text = std::fs::read(path)?;
    Ok(text
        .iter()
        .filter(|&&c| c == b'\n')
        .count()
        .saturating_sub(1) as u64)
}

/// `incline bench pipeline`: the whole multi-process station on simulated
/// sensors. Paced, the latencies are the publisher's own (every recorded
/// row, from the time stamps each estimate carries: the figures behind
/// `incline_latency_seconds`, from the report it leaves at exit), and the
/// machine's floor is measured in the same run ([`crate::floor`]) so the
/// station can be read as a ratio to it.
pub fn pipeline(sensors: usize, rate: &str, seconds: f64, floor_seconds: f64) -> Result<()> {
    use crate::station::commands;
    use incline_supervisor::supervisor;
    check_sensors(sensors)?;
    let (fs, speed) = if rate == "max" {
        (100.0, incline_acquire::Speed::Max)
    } else {
        let r: f64 = rate
            .parse()
            .ok()
            .filter(|r: &f64| r.is_finite() && *r > 0.0)
            .ok_or_else(|| anyhow::anyhow!("--rate {rate:?}: give a rate in Hz or max"))?;
        (r, incline_acquire::Speed::Factor(1.0))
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
    let cfg = incline_supervisor::config::file_station(
        format!("bench-{}", std::process::id()),
        &files,
        speed,
        dir.join("state"),
        dir.join("recordings"),
        None,
    )?;
    if rate == "max" {
        let r = pipeline_max(&cfg, &expected);
        let _ = std::fs::remove_dir_all(&dir);
        return r;
    }
    let floor = if floor_seconds > 0.0 {
        Some(crate::floor::measure(sensors, fs, floor_seconds)?)
    } else {
        None
    };
    let opts = supervisor::RunOptions {
        until_complete: true,
        quiet_children: true,
        ..Default::default()
    };
    let result = paced_report(&cfg, &opts);
    let _ = std::fs::remove_dir_all(&dir);
    let (report, stages, received) = result?;
    let total_cpu: f64 = report.cpu_s.values().sum();
    let cpu_percent = 100.0 * total_cpu / report.wall_s.max(1e-9);
    let expected_total: u64 = expected.iter().sum();
    let lost = expected_total.saturating_sub(received);
    let round2 = |x: f64| (x * 100.0).round() / 100.0;
    for name in incline_publisher::recorder::StageLatency::NAMES {
        let st = stages
            .get(name)
            .ok_or_else(|| anyhow::anyhow!("the publisher's report has no stage {name}"))?;
        let g = |k: &str| st.get(k).and_then(|v| v.as_f64()).unwrap_or(0.0);
        let mut line = serde_json::json!({
            "stage": name,
            "sensors": sensors,
            "rate": rate,
            "samples": g("samples") as u64,
            "lost": lost,
            "p50_us": g("p50_us"),
            "p99_us": g("p99_us"),
            "p999_us": g("p999_us"),
            "max_us": g("max_us"),
            "cpu_percent": round2(cpu_percent),
        });
        if let (Some(f), "end_to_end") = (&floor, name) {
            // The station against the machine, from the same run.
            line["floor_p50_us"] = f.p50_us.into();
            line["floor_p99_us"] = f.p99_us.into();
            line["floor_cpu_percent"] = round2(f.cpu_percent).into();
            line["p99_vs_floor"] = round2(g("p99_us") / f.p99_us.max(1e-9)).into();
            line["cpu_vs_floor"] = round2(cpu_percent / f.cpu_percent.max(1e-9)).into();
        }
        println!("{line}");
    }
    if let Some(f) = &floor {
        println!("{}", f.to_json(sensors, rate));
    }
    for (p, c) in &report.cpu_s {
        println!(
            "{}",
            serde_json::json!({"process": p, "cpu_s": c, "cpu_percent": (10000.0 * c / report.wall_s.max(1e-9)).round() / 100.0})
        );
    }
    Ok(())
}

/// Runs a paced station to its end; its report, the publisher's latency
/// per stage (the `stages` of its `--latency-report`) and the rows recorded.
fn paced_report(
    cfg: &incline_supervisor::config::StationConfig,
    opts: &incline_supervisor::supervisor::RunOptions,
) -> Result<(
    incline_supervisor::supervisor::RunReport,
    serde_json::Map<String, serde_json::Value>,
    u64,
)> {
    use incline_supervisor::supervisor;
    let report = supervisor::run(cfg, opts)?;
    if !report.completed {
        anyhow::bail!("the station did not complete: failed {:?}", report.failed);
    }
    let path = supervisor::latency_report_path(cfg);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("reading the publisher's report {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let stages = v
        .get("stages")
        .and_then(|s| s.as_object())
        .cloned()
        .ok_or_else(|| anyhow::anyhow!("{} has no stages", path.display()))?;
    let mut received = 0;
    for g in &cfg.segments {
        received += recorded_rows(&cfg.record_dir.join(format!("{}.csv", g.name)))?;
    }
    Ok((report, stages, received))
}

/// `--rate max`: no probe (it would take CPU from the station it measures):
/// the time from the start of acquisition until the publisher has written
/// and synced every row of every segment, and the rows counted in the
/// recordings.
fn pipeline_max(cfg: &incline_supervisor::config::StationConfig, expected: &[u64]) -> Result<()> {
    use incline_supervisor::supervisor;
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
        rows += recorded_rows(&cfg.record_dir.join(format!("{}.csv", g.name)))?;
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
