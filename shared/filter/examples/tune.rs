//! Developer harness: RMS inclination error of each method on ../shared/data/sim.
//! `cargo run --release -p incline-filter --example tune -- [trial-substring...]`
#![allow(clippy::unwrap_used)] // a developer harness: a bad file should stop it loudly
use std::io::BufRead;

fn read(path: &str) -> Vec<Vec<f64>> {
    let f = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    f.lines()
        .skip(1)
        .map(|l| l.unwrap().split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

fn main() {
    let dir_env = std::env::var("DIR").ok();
    let dir = dir_env.as_deref().unwrap_or(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/sim"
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
    let methods = incline_filter::Method::ALL;
    print!("{:28}", "trial");
    for m in methods {
        print!("{:>15}", m.name());
    }
    println!("   end-offset-err(kalman)  sd");
    let params: incline_filter::Params = match std::env::var("PARAMS") {
        Ok(t) => toml::from_str(&t).unwrap(),
        Err(_) => Default::default(),
    };
    // GYRO_BIAS=0.02 (all axes) or GYRO_BIAS=bx,by,bz adds a constant gyro bias, rad/s.
    let gyro_bias: [f64; 3] = match std::env::var("GYRO_BIAS") {
        Ok(v) => {
            let p: Vec<f64> = v.split(',').map(|x| x.trim().parse().unwrap()).collect();
            if p.len() == 3 {
                [p[0], p[1], p[2]]
            } else {
                [p[0]; 3]
            }
        }
        Err(_) => [0.0; 3],
    };
    let mut honesty = Vec::new();
    let mut ratios_k = Vec::new();
    let mut ratios_s = Vec::new();
    for n in &names {
        let rec = read(&format!("{dir}/{n}.csv"));
        let truth = read(&format!("{dir}/{n}.truth.csv"));
        let samples: Vec<incline_filter::Sample> = rec
            .iter()
            .map(|r| incline_filter::Sample {
                t: r[0],
                acc: [r[1], r[2], r[3]],
                gyr: (r.len() >= 7).then(|| {
                    [
                        r[4] + gyro_bias[0],
                        r[5] + gyro_bias[1],
                        r[6] + gyro_bias[2],
                    ]
                }),
            })
            .collect();
        print!("{n:28}");
        if std::env::var("DUMP").map(|d| d == *n).unwrap_or(false) {
            use std::io::Write;
            let ests: Vec<_> = methods
                .iter()
                .map(|&m| incline_filter::estimate(&samples, &params, m).unwrap())
                .collect();
            let mut f = std::fs::File::create("/tmp/dump.csv").unwrap();
            writeln!(f, "t,truth,kalman,smoother,lowpass,lowpass_causal,norm").unwrap();
            for i in 0..samples.len() {
                let a = samples[i].acc;
                writeln!(
                    f,
                    "{},{},{},{},{},{},{}",
                    rec[i][0],
                    truth[i][1].acos().to_degrees(),
                    ests[0][i].incl_deg,
                    ests[1][i].incl_deg,
                    ests[2][i].incl_deg,
                    ests[3][i].incl_deg,
                    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
                )
                .unwrap();
            }
        }
        let mut last = None;
        let mut rms = Vec::new();
        for m in methods {
            let est = incline_filter::estimate(&samples, &params, m).unwrap();
            let mut se = 0.0;
            for (e, tr) in est.iter().zip(&truth) {
                let ti = tr[1].clamp(-1.0, 1.0).acos().to_degrees();
                se += (e.incl_deg - ti).powi(2);
            }
            let r = (se / est.len() as f64).sqrt();
            rms.push(r);
            print!("{:>15.3}", r);
            if m == incline_filter::Method::Kalman {
                last = est.last().copied();
            }
            if matches!(
                m,
                incline_filter::Method::Kalman | incline_filter::Method::Smoother
            ) {
                // Worst |err| / (3 sd + 0.05) over all samples, per axis.
                let mut worst = [0.0f64; 3];
                for (e, tr) in est.iter().zip(&truth) {
                    for k in 0..3 {
                        let r = (e.offset[k] - tr[4 + k]).abs() / (3.0 * e.offset_sd[k] + 0.05);
                        worst[k] = worst[k].max(r);
                    }
                }
                if std::env::var("TRACE").map(|d| d == *n).unwrap_or(false) {
                    for (i, (e, tr)) in est.iter().zip(&truth).enumerate().step_by(400) {
                        println!(
                            "  {} t {:7.1} err [{:+.3} {:+.3} {:+.3}] sd [{:.3} {:.3} {:.3}]",
                            m.name(),
                            i as f64 / 100.0,
                            e.offset[0] - tr[4],
                            e.offset[1] - tr[5],
                            e.offset[2] - tr[6],
                            e.offset_sd[0],
                            e.offset_sd[1],
                            e.offset_sd[2]
                        );
                    }
                }
                let (e, tr) = (est.last().unwrap(), truth.last().unwrap());
                honesty.push(format!(
                    "{n:28} {:9} end err [{:+.3} {:+.3} {:+.3}] sd [{:.3} {:.3} {:.3}] worst |err|/(3sd+.05) [{:.2} {:.2} {:.2}]",
                    m.name(),
                    e.offset[0] - tr[4],
                    e.offset[1] - tr[5],
                    e.offset[2] - tr[6],
                    e.offset_sd[0],
                    e.offset_sd[1],
                    e.offset_sd[2],
                    worst[0],
                    worst[1],
                    worst[2]
                ));
            }
        }
        if n.starts_with("crate") && !n.contains("gyro") {
            ratios_k.push(rms[0] / rms[3]);
            ratios_s.push(rms[1] / rms[2]);
        }
        print!("  k/lc {:.3} s/l {:.3}", rms[0] / rms[3], rms[1] / rms[2]);
        if let Some(e) = last {
            let tr = truth.last().unwrap();
            print!(
                "   [{:+.3} {:+.3} {:+.3}] [{:.3} {:.3} {:.3}]",
                e.offset[0] - tr[4],
                e.offset[1] - tr[5],
                e.offset[2] - tr[6],
                e.offset_sd[0],
                e.offset_sd[1],
                e.offset_sd[2]
            );
        }
        println!();
    }
    if std::env::var("HONESTY").is_ok() {
        for h in &honesty {
            println!("{h}");
        }
    }
    let avg = |v: &Vec<f64>| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let mx = |v: &Vec<f64>| v.iter().cloned().fold(0.0, f64::max);
    println!(
        "crate: kalman/lowpass-causal mean {:.3} max {:.3}; smoother/lowpass mean {:.3} max {:.3}",
        avg(&ratios_k),
        mx(&ratios_k),
        avg(&ratios_s),
        mx(&ratios_s)
    );
}
// DUMP=trial writes t,truth,k,s,lp per sample to /tmp/dump.csv
