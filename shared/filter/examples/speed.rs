//! Throughput of the causal filter: `cargo run --release -p incline-filter --example speed [N]`.
//! Runs the Kalman filter (accelerometer only, and gyro-aided) over N simulated samples
//! (default 10 M) and prints samples per second; then the offline smoother
//! (accelerometer only) over min(N, 2 M) samples.
use incline_filter::{Kalman, Params, Sample};
use std::time::Instant;

fn synth(n: usize, gyro: bool) -> Vec<Sample> {
    let g0 = incline_filter::STANDARD_GRAVITY;
    let mut seed: u64 = 0x2545F4914F6CDD1D;
    let mut rnd = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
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

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(10_000_000);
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
