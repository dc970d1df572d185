//! Developer harness: random search of the defaults on the tuning trials.
//! `cargo run --release -p incline-filter --example search -- METHOD N [trial...]`
//! Env: `PARAMS` (TOML) the start, `SEED` the random stream, `VAL` a
//! space-separated list of further trials scored beside each improvement
//! but never used to choose (a check on over-fitting the searched trials),
//! `FIX` a comma-separated list of knob names to leave alone, `CONSTRAIN`
//! trials (paths) none of whose ratios may grow by more than 1 % over the
//! start, `BROAD` the BROAD folder: the mean tilt RMS of its tuning half
//! (accelerometer only) may not grow over the start. Constraints are checked
//! only on a candidate that improves the score.
#![allow(clippy::unwrap_used)] // a developer harness: a bad file should stop it loudly
use incline_filter::{Method, Params, Sample};
use std::io::BufRead;

fn read(path: &str) -> Vec<Vec<f64>> {
    let f = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    f.lines()
        .skip(1)
        .map(|l| l.unwrap().split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

/// `BASE.csv` (accelerometer only) and `BASE.truth.csv`: the samples, their
/// times and the truth rows.
fn recording(base: &str) -> (Vec<Sample>, Vec<f64>, Vec<Vec<f64>>) {
    let rec = read(&format!("{base}.csv"));
    let truth = read(&format!("{base}.truth.csv"));
    let samples = rec
        .iter()
        .map(|r| Sample {
            t: r[0],
            acc: [r[1], r[2], r[3]],
            gyr: None,
        })
        .collect();
    (samples, rec.iter().map(|r| r[0]).collect(), truth)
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
    let load = |names: &[String]| -> Vec<Trial> {
        names
            .iter()
            .map(|nm| {
                // A name with a '/' is a path (without .csv), e.g. a fresh trial.
                let base = if nm.contains('/') {
                    nm.to_string()
                } else {
                    format!("{dir}/{nm}")
                };
                let (samples, _, truth) = recording(&base);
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
            .collect()
    };
    let trials = load(names);
    let val_names: Vec<String> = std::env::var("VAL")
        .map(|v| v.split_whitespace().map(String::from).collect())
        .unwrap_or_default();
    let val = load(&val_names);
    let score_on = |trials: &[Trial], p: &Params| -> (f64, f64) {
        if trials.is_empty() {
            return (0.0, 0.0);
        }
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
    let score = |p: &Params| score_on(&trials, p);
    let con_names: Vec<String> = std::env::var("CONSTRAIN")
        .map(|v| v.split_whitespace().map(String::from).collect())
        .unwrap_or_default();
    let con = load(&con_names);
    let ratios = |p: &Params| -> Vec<f64> {
        con.iter()
            .map(|t| {
                rms(
                    &incline_filter::estimate(&t.samples, p, method).unwrap(),
                    &t.incl,
                ) / t.base
            })
            .collect()
    };
    // BROAD tuning half, accelerometer only: (samples, truth rows).
    type Broad = (Vec<Sample>, Vec<f64>, Vec<Vec<f64>>);
    let broad: Vec<Broad> = match std::env::var("BROAD") {
        Ok(d) => ["24_", "27_", "31_", "33_", "35_"]
            .iter()
            .map(|pre| {
                let n = std::fs::read_dir(&d)
                    .unwrap()
                    .map(|e| e.unwrap().file_name().into_string().unwrap())
                    .find(|n| {
                        n.starts_with(pre) && n.ends_with(".csv") && !n.ends_with(".truth.csv")
                    })
                    .unwrap();
                recording(&format!("{d}/{}", n.trim_end_matches(".csv")))
            })
            .collect(),
        Err(_) => Vec::new(),
    };
    let broad_mean = |p: &Params| -> f64 {
        let mut sum = 0.0;
        for (samples, t, truth) in &broad {
            let est = incline_filter::estimate(samples, p, method).unwrap();
            let mut j = 0;
            let mut se = 0.0;
            for tr in truth {
                while j + 1 < t.len() && t[j] < tr[0] - 1e-4 {
                    j += 1;
                }
                let u = est[j].up;
                let nn = (tr[1] * tr[1] + tr[2] * tr[2] + tr[3] * tr[3]).sqrt();
                let c = ((u[0] * tr[1] + u[1] * tr[2] + u[2] * tr[3]) / nn).clamp(-1.0, 1.0);
                se += c.acos().to_degrees().powi(2);
            }
            sum += (se / truth.len() as f64).sqrt();
        }
        sum / broad.len().max(1) as f64
    };
    let con0 = ratios(&base_p);
    let broad0 = broad_mean(&base_p);
    if !broad.is_empty() {
        println!("BROAD tune mean {broad0:.3}");
    }
    let allowed = |p: &Params| -> bool {
        ratios(p).iter().zip(&con0).all(|(r, r0)| *r <= 1.01 * r0)
            && (broad.is_empty() || broad_mean(p) <= broad0)
    };
    let mut best = base_p.clone();
    let (m, x) = score(&best);
    let mut best_s = m + 0.5 * x;
    let (vm, vx) = score_on(&val, &best);
    println!("start mean {m:.3} max {x:.3}  val mean {vm:.3} max {vx:.3}");
    let seed: u64 = std::env::var("SEED")
        .map(|s| s.parse().unwrap())
        .unwrap_or(0x9E3779B97F4A7C15);
    let mut rng = incline_sim::rng::Rng::new(seed);
    let mut rnd = || rng.uniform();
    // Log-scaled knobs: (name, accessor). The smoother's runs read its own
    // overrides, so the search perturbs those for it.
    type Knob = (&'static str, fn(&mut Params) -> &mut f64);
    let knobs: Vec<Knob> = if method == Method::Smoother {
        vec![
            ("rate_sd", |p| p.smoother.rate_sd_radps.get_or_insert(1.0)),
            ("rate_tau", |p| p.smoother.rate_tau_s.get_or_insert(0.3)),
            ("freq", |p| p.smoother.freq_hz.get_or_insert(1.0)),
            ("damping", |p| p.smoother.damping.get_or_insert(0.7)),
            ("sd_min", |p| p.smoother.sd_min_mps2.get_or_insert(0.05)),
            ("act_tau", |p| p.smoother.activity_tau_s.get_or_insert(1.0)),
            ("act_gain", |p| p.smoother.activity_gain.get_or_insert(1.0)),
            ("noise", |p| p.smoother.noise_sd_mps2.get_or_insert(0.05)),
            ("norm_gain", |p| p.smoother.norm_gain.get_or_insert(1.0)),
            ("sch_tau", |p| &mut p.smoother.schedule_tau_s),
            ("sch_acc", |p| &mut p.smoother.schedule_acc_gain),
            ("sch_rate", |p| &mut p.smoother.schedule_rate_gain),
            ("sch_floor", |p| &mut p.smoother.schedule_rate_floor_radps),
            ("lev_sd_lo", |p| &mut p.smoother.lever_sd_lo_deg),
            ("lev_sd_hi", |p| &mut p.smoother.lever_sd_hi_deg),
            ("lev_fc_lo", |p| &mut p.smoother.lever_cutoff_lo_hz),
            ("lev_fc_hi", |p| &mut p.smoother.lever_cutoff_hi_hz),
            ("lev_w_lo", |p| &mut p.smoother.lever_weight_lo),
            ("lev_w_hi", |p| &mut p.smoother.lever_weight_hi),
            ("vert_shrink", |p| &mut p.smoother.vertical_shrink),
            ("vert_lo", |p| &mut p.smoother.vertical_band_lo_hz),
            ("vert_hi", |p| &mut p.smoother.vertical_band_hi_hz),
        ]
    } else {
        vec![
            ("rate_sd", |p| &mut p.rate_sd_radps),
            ("rate_tau", |p| &mut p.rate_tau_s),
            ("freq", |p| &mut p.acceleration.freq_hz),
            ("damping", |p| &mut p.acceleration.damping),
            ("sd_min", |p| &mut p.acceleration.sd_min_mps2),
            ("act_tau", |p| &mut p.acceleration.activity_tau_s),
            ("act_gain", |p| &mut p.acceleration.activity_gain),
            ("noise", |p| &mut p.noise_sd_mps2),
            ("norm_gain", |p| &mut p.acceleration.norm_gain),
            ("rate_gain", |p| &mut p.rate_activity_gain),
            ("reject", |p| &mut p.acceleration.reject_sigma),
        ]
    };
    let fixed: Vec<String> = std::env::var("FIX")
        .map(|v| v.split(',').map(|x| x.trim().to_string()).collect())
        .unwrap_or_default();
    let knobs: Vec<Knob> = knobs
        .into_iter()
        .filter(|(nm, _)| !fixed.iter().any(|f| f == nm))
        .collect();
    for it in 0..n {
        let mut p = best.clone();
        let k = ((rnd() * knobs.len() as f64) as usize).min(knobs.len() - 1);
        let f = (2.0f64).powf((rnd() - 0.5) * 2.0);
        let v = (knobs[k].1)(&mut p);
        *v = if *v == 0.0 { 0.5 * f } else { *v * f };
        if p.acceleration.damping > 3.0 {
            p.acceleration.damping = 3.0;
        }
        if p.validate().is_err() {
            continue;
        }
        let (m, x) = score(&p);
        let s = m + 0.5 * x;
        if s < best_s && allowed(&p) {
            best_s = s;
            best = p;
            let mut q = best.clone();
            let vals: Vec<String> = knobs
                .iter()
                .map(|(nm, g)| format!("{nm} {:.4}", *g(&mut q)))
                .collect();
            let (vm, vx) = score_on(&val, &best);
            println!(
                "{it}: mean {m:.3} max {x:.3}  val mean {vm:.3} max {vx:.3}  {}",
                vals.join(" ")
            );
        }
    }
    println!("{}", toml::to_string(&best).unwrap_or_default());
}
