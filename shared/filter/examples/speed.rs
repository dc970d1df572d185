//! Throughput of the causal filter: `cargo run --release -p incline-filter --example speed [N]`.
//! Runs the Kalman filter (accelerometer only, and gyro-aided) over N simulated samples
//! (default 10 M) and prints samples per second; then the offline smoother
//! (accelerometer only) over min(N, 2 M) samples.
//!
//! `speed FILE.csv [REPEATS]`: the same filter over a recording
//! (`t,ax,ay,az[,wx,wy,wz]`, e.g. a BROAD trial), REPEATS times (default 5),
//! one JSON line per mode with the best samples/s: what
//! `tools/compare/vqf_compare.py` times beside VQF on the same file.
//! `speed FILE.csv REPEATS MODE` runs that one mode only (`kalman-gyro` or
//! `kalman-acc`: for a profiler).
use incline_filter::{Kalman, Params, Sample};
use std::time::Instant;

fn synth(n: usize, gyro: bool) -> Vec<Sample> {
    let g0 = incline_filter::STANDARD_GRAVITY;
    let mut rng = incline_sim::rng::Rng::new(0x2545F4914F6CDD1D);
    let mut rnd = move || rng.uniform() - 0.5;
    (0..n)
        .map(|i| {
            let t = i as f64 * 0.01;
            let th = 0.6 * (0.4 * t).sin();
            let w = 0.6 * 0.4 * (0.4 * t).cos();
            Sample {
                t,
                acc: [
                    g0 * th.cos() + 0.1 * rnd(),
                    g0 * th.sin() + 0.1 * rnd(),
                    0.1 * rnd(),
                ],
                gyr: gyro.then_some([0.0, 0.0, w]),
            }
        })
        .collect()
}

fn read_csv(path: &str) -> Result<Vec<Sample>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let mut out = Vec::new();
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("{path}: {e}"))?;
        if v.len() < 4 {
            return Err(format!("{path}: a row with fewer than 4 columns"));
        }
        out.push(Sample {
            t: v[0],
            acc: [v[1], v[2], v[3]],
            gyr: (v.len() >= 7).then(|| [v[4], v[5], v[6]]),
        });
    }
    Ok(out)
}

fn file_mode(path: &str, repeats: usize, only: Option<&str>) -> Result<(), String> {
    let samples = read_csv(path)?;
    let fs = incline_filter::nominal_rate_hz(&samples).map_err(|e| e.to_string())?;
    let acc_only: Vec<Sample> = samples.iter().map(|s| Sample { gyr: None, ..*s }).collect();
    let modes: Vec<(&str, &[Sample])> = if samples.iter().any(|s| s.gyr.is_some()) {
        vec![("kalman-gyro", &samples), ("kalman-acc", &acc_only)]
    } else {
        vec![("kalman-acc", &acc_only)]
    };
    for (name, data) in modes {
        if only.is_some_and(|m| m != name) {
            continue;
        }
        let mut best = 0.0f64;
        let mut check = 0.0;
        for _ in 0..repeats.max(1) {
            let mut k = Kalman::new(&Params::default(), fs).map_err(|e| e.to_string())?;
            let t0 = Instant::now();
            let mut acc = 0.0;
            for s in data {
                acc += k.step(s).up[2];
            }
            let el = t0.elapsed().as_secs_f64();
            best = best.max(data.len() as f64 / el);
            check = acc;
        }
        println!(
            "{{\"mode\":\"{name}\",\"samples\":{},\"samples_per_s\":{best:.0},\"repeats\":{repeats},\"checksum\":{check:.6}}}",
            data.len()
        );
    }
    Ok(())
}

fn main() {
    let arg = std::env::args().nth(1);
    if let Some(path) = arg.as_deref().filter(|a| a.ends_with(".csv")) {
        let repeats = std::env::args()
            .nth(2)
            .and_then(|a| a.parse().ok())
            .unwrap_or(5);
        let only = std::env::args().nth(3);
        if let Err(e) = file_mode(path, repeats, only.as_deref()) {
            eprintln!("speed: {e}");
            std::process::exit(1);
        }
        return;
    }
    let n: usize = arg.and_then(|a| a.parse().ok()).unwrap_or(10_000_000);
    for gyro in [false, true] {
        let samples = synth(n, gyro);
        let mut k = Kalman::new(&Params::default(), 100.0).expect("params");
        let t0 = Instant::now();
        let mut acc = 0.0;
        for s in &samples {
            acc += k.step(s).incl_deg;
        }
        let el = t0.elapsed().as_secs_f64();
        println!(
            "{}: {n} samples in {el:.3} s: {:.2} M samples/s (checksum {acc:.3})",
            if gyro {
                "gyro-aided"
            } else {
                "accelerometer only"
            },
            n as f64 / el / 1e6
        );
    }
    let m = n.min(2_000_000);
    let samples = synth(m, false);
    let t0 = Instant::now();
    let est = incline_filter::estimate(
        &samples,
        &Params::default(),
        incline_filter::Method::Smoother,
    )
    .expect("smoother");
    let el = t0.elapsed().as_secs_f64();
    let acc: f64 = est.iter().map(|e| e.incl_deg).sum();
    println!(
        "smoother: {m} samples in {el:.3} s: {:.2} M samples/s (checksum {acc:.3})",
        m as f64 / el / 1e6
    );
}
