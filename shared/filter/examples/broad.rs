//! Developer harness: tilt RMS error (deg) on the BROAD trials of
//! ../shared/data/broad (hand-held IMU, optical truth).
//! `cargo run --release -p incline-filter --example broad -- [trial-substring...]`
//! Env: `PARAMS` (TOML), `ACC=1` drops the gyro columns (accelerometer
//! only, with the low-pass baselines beside it), `DIR` another directory.
//! The tuning half is TUNE below; the other five are never used to choose
//! a parameter (ALGORITHM: tune on one set, report on another).
#![allow(clippy::unwrap_used)] // a developer harness: a bad file should stop it loudly
use incline_filter::{Method, Params, Sample};
use std::io::BufRead;

/// The BROAD trials parameters may be tuned on.
const TUNE: [&str; 5] = ["24_", "27_", "31_", "33_", "35_"];

fn read(path: &str) -> Vec<Vec<f64>> {
    let f = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    f.lines()
        .skip(1)
        .map(|l| l.unwrap().split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

fn tilt_rms(
    est: &[incline_filter::Estimate],
    rec: &[Vec<f64>],
    truth: &[Vec<f64>],
    dump: Option<&str>,
) -> f64 {
    use std::io::Write;
    let mut out = dump.map(|p| std::io::BufWriter::new(std::fs::File::create(p).unwrap()));
    let mut j = 0;
    let mut se = 0.0;
    for tr in truth {
        while j + 1 < rec.len() && rec[j][0] < tr[0] - 1e-4 {
            j += 1;
        }
        let u = est[j].up;
        let n = (tr[1] * tr[1] + tr[2] * tr[2] + tr[3] * tr[3]).sqrt();
        let c = ((u[0] * tr[1] + u[1] * tr[2] + u[2] * tr[3]) / n).clamp(-1.0, 1.0);
        se += c.acos().to_degrees().powi(2);
        if let Some(o) = out.as_mut() {
            writeln!(
                o,
                "{},{},{},{},{},{},{},{}",
                tr[0],
                c.acos().to_degrees(),
                u[0],
                u[1],
                u[2],
                tr[1] / n,
                tr[2] / n,
                tr[3] / n
            )
            .unwrap();
        }
    }
    (se / truth.len() as f64).sqrt()
}

fn main() {
    let dir_env = std::env::var("DIR").ok();
    let dir = dir_env.as_deref().unwrap_or(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/broad"
    ));
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| {
            let n = e.unwrap().file_name().into_string().unwrap();
            (n.ends_with(".csv") && !n.ends_with(".truth.csv"))
                .then(|| n.trim_end_matches(".csv").to_string())
        })
        .filter(|n| args.is_empty() || args.iter().any(|a| n.contains(a.as_str())))
        .collect();
    names.sort();
    let params: Params = match std::env::var("PARAMS") {
        Ok(t) => toml::from_str(&t).unwrap(),
        Err(_) => Default::default(),
    };
    let acc_only = std::env::var("ACC").is_ok();
    let methods: Vec<Method> = if acc_only {
        vec![
            Method::Kalman,
            Method::LowpassCausal,
            Method::Lowpass,
            Method::Smoother,
        ]
    } else {
        vec![Method::Kalman, Method::Smoother]
    };
    let mut sums = vec![[0.0f64; 2]; methods.len()];
    let mut counts = [0usize; 2];
    let mut all = vec![Vec::new(); methods.len()];
    for n in &names {
        let rec = read(&format!("{dir}/{n}.csv"));
        let truth = read(&format!("{dir}/{n}.truth.csv"));
        let samples: Vec<Sample> = rec
            .iter()
            .map(|r| Sample {
                t: r[0],
                acc: [r[1], r[2], r[3]],
                gyr: (!acc_only && r.len() >= 7).then(|| [r[4], r[5], r[6]]),
            })
            .collect();
        let split = usize::from(!TUNE.iter().any(|p| n.starts_with(p)));
        counts[split] += 1;
        print!("{n:36} {}", if split == 0 { "tune" } else { "test" });
        for (mi, &m) in methods.iter().enumerate() {
            let t0 = std::time::Instant::now();
            let est = incline_filter::estimate(&samples, &params, m).unwrap();
            if std::env::var("TIME").is_ok() {
                let el = t0.elapsed().as_secs_f64();
                print!(" [{:.2} M/s]", samples.len() as f64 / el / 1e6);
            }
            let dump = std::env::var("DUMP")
                .ok()
                .map(|d| format!("{d}/{}_{}.csv", &n[..2], m.name()));
            let r = tilt_rms(&est, &rec, &truth, dump.as_deref());
            if std::env::var("FREEACC").is_ok() {
                // Truth-free: the power of the free acceleration (the
                // accelerometer less the estimated gravity), m^2/s^4.
                let pw = est
                    .iter()
                    .map(|e| e.free_acc.iter().map(|v| v * v).sum::<f64>())
                    .sum::<f64>()
                    / est.len().max(1) as f64;
                print!(" [fa {pw:.4}]");
            }
            sums[mi][split] += r;
            all[mi].push(r);
            print!(" {:>8.3}", r);
            if std::env::var("OFFSET").is_ok() {
                let mid = &est[est.len() / 2];
                let e = &est[est.len() - 1];
                print!(
                    " b_mid [{:+.3} {:+.3} {:+.3}] b_end [{:+.3} {:+.3} {:+.3}] sd [{:.3} {:.3} {:.3}]",
                    mid.offset[0], mid.offset[1], mid.offset[2],
                    e.offset[0], e.offset[1], e.offset[2],
                    e.offset_sd[0], e.offset_sd[1], e.offset_sd[2]
                );
            }
        }
        if std::env::var("BIAS").is_ok() {
            let fs = incline_filter::nominal_rate_hz(&samples).unwrap();
            let mut k = incline_filter::Kalman::new(&params, fs).unwrap();
            let mut at = Vec::new();
            for (i, s) in samples.iter().enumerate() {
                k.step(s);
                if i % (samples.len() / 6) == 0 {
                    if let Some(g) = &k.state().strapdown {
                        at.push(format!(
                            "{:.0}s [{:+.4} {:+.4} {:+.4}]",
                            s.t, g.bias[0], g.bias[1], g.bias[2]
                        ));
                    }
                }
            }
            print!("  bias {}", at.join(" "));
        }
        println!();
    }
    for (mi, m) in methods.iter().enumerate() {
        let mx = all[mi].iter().cloned().fold(0.0, f64::max);
        println!(
            "{:15} mean tune {:.3} test {:.3} all {:.3} max {:.3}",
            m.name(),
            sums[mi][0] / counts[0].max(1) as f64,
            sums[mi][1] / counts[1].max(1) as f64,
            (sums[mi][0] + sums[mi][1]) / (counts[0] + counts[1]).max(1) as f64,
            mx
        );
    }
}
