//! Developer harness: random search of the defaults on the tuning trials.
//! `cargo run --release -p incline-filter --example search -- METHOD N [trial...]`
use incline_filter::{Method, Params, Sample};
use std::io::BufRead;

fn read(path: &str) -> Vec<Vec<f64>> {
    let f = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    f.lines()
        .skip(1)
        .map(|l| l.unwrap().split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

struct Trial {
    samples: Vec<Sample>,
    incl: Vec<f64>,
    base: f64,
}

fn rms(est: &[incline_filter::Estimate], incl: &[f64]) -> f64 {
    let se: f64 = est
        .iter()
        .zip(incl)
        .map(|(e, t)| (e.incl_deg - t).powi(2))
        .sum();
    (se / est.len() as f64).sqrt()
}

fn main() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/sim");
    let args: Vec<String> = std::env::args().skip(1).collect();
    let method: Method = args[0].parse().unwrap();
    let n: usize = args[1].parse().unwrap();
    let names = &args[2..];
    let base_m = if method == Method::Smoother {
        Method::Lowpass
    } else {
        Method::LowpassCausal
    };
    let base_p: Params = match std::env::var("PARAMS") {
        Ok(t) => toml::from_str(&t).unwrap(),
        Err(_) => Default::default(),
    };
    let trials: Vec<Trial> = names
        .iter()
        .map(|nm| {
            let rec = read(&format!("{dir}/{nm}.csv"));
            let truth = read(&format!("{dir}/{nm}.truth.csv"));
            let samples: Vec<Sample> = rec
                .iter()
                .map(|r| Sample {
                    t: r[0],
                    acc: [r[1], r[2], r[3]],
                    gyr: None,
                })
                .collect();
            let incl: Vec<f64> = truth
                .iter()
                .map(|t| t[1].clamp(-1.0, 1.0).acos().to_degrees())
                .collect();
            let base = rms(
                &incline_filter::estimate(&samples, &Params::default(), base_m).unwrap(),
                &incl,
            );
            Trial {
                samples,
                incl,
                base,
            }
        })
        .collect();
    let score = |p: &Params| -> (f64, f64) {
        let r: Vec<f64> = trials
            .iter()
            .map(|t| {
                rms(
                    &incline_filter::estimate(&t.samples, p, method).unwrap(),
                    &t.incl,
                ) / t.base
            })
            .collect();
        (
            r.iter().sum::<f64>() / r.len() as f64,
            r.iter().cloned().fold(0.0, f64::max),
        )
    };
    let mut best = base_p.clone();
    let (m, x) = score(&best);
    let mut best_s = m + 0.5 * x;
    println!("start mean {m:.3} max {x:.3}");
    let mut seed: u64 = 0x9E3779B97F4A7C15;
    let mut rnd = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for it in 0..n {
        let mut p = best.clone();
        // Perturb a few log-scaled settings.
        let k = (rnd() * 10.0) as usize;
        let f = (2.0f64).powf((rnd() - 0.5) * 2.0);
        match k {
            0 => p.rate_sd_radps *= f,
            1 => p.rate_tau_s *= f,
            2 => p.acceleration.freq_hz *= f,
            3 => p.acceleration.damping = (p.acceleration.damping * f).min(3.0),
            4 => p.acceleration.sd_min_mps2 *= f,
            5 => p.acceleration.activity_tau_s *= f,
            6 => p.acceleration.activity_gain *= f,
            7 => p.noise_sd_mps2 *= f,
            8 => {
                p.acceleration.norm_gain = if p.acceleration.norm_gain == 0.0 {
                    1.0 * f
                } else {
                    p.acceleration.norm_gain * f
                }
            }
            _ => {
                p.rate_activity_gain = if p.rate_activity_gain == 0.0 {
                    0.5 * f
                } else {
                    p.rate_activity_gain * f
                }
            }
        }
        let (m, x) = score(&p);
        let s = m + 0.5 * x;
        if s < best_s {
            best_s = s;
            best = p;
            println!("{it}: mean {m:.3} max {x:.3}  rate_sd {:.3} tau {:.3} f {:.3} z {:.3} sdmin {:.3} atau {:.3} gain {:.3} noise {:.3} rgain {:.3} ngain {:.3}",
                best.rate_sd_radps, best.rate_tau_s, best.acceleration.freq_hz, best.acceleration.damping,
                best.acceleration.sd_min_mps2, best.acceleration.activity_tau_s, best.acceleration.activity_gain, best.noise_sd_mps2, best.rate_activity_gain, best.acceleration.norm_gain);
        }
    }
}
