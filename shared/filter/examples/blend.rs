//! Experiment: blend the smoother with a zero-phase low-pass at `CUT` Hz.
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
fn main() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/sim");
    let cut: f64 = std::env::var("CUT")
        .map(|v| v.parse().unwrap())
        .unwrap_or(1.0);
    let w: f64 = std::env::var("W")
        .map(|v| v.parse().unwrap())
        .unwrap_or(0.5);
    let mut ratios = vec![];
    for n in [
        "crate_pelvis_p3.0",
        "crate_pelvis_p3.5",
        "crate_pelvis_p7.0",
        "crate_trunk_p2.0",
        "crate_trunk_p3.0",
        "crate_trunk_p3.5_gyro",
        "crate_trunk_p3.5_offx",
        "crate_trunk_p5.0",
        "adl_pelvis_30min",
        "adl_trunk_30min",
    ] {
        let rec = read(&format!("{dir}/{n}.csv"));
        let truth = read(&format!("{dir}/{n}.truth.csv"));
        let s: Vec<Sample> = rec
            .iter()
            .map(|r| Sample {
                t: r[0],
                acc: [r[1], r[2], r[3]],
                gyr: None,
            })
            .collect();
        let p = Params::default();
        let sm = incline_filter::estimate(&s, &p, Method::Smoother).unwrap();
        let l4 = incline_filter::estimate(&s, &p, Method::Lowpass).unwrap();
        let p1 = Params {
            lowpass_cutoff_hz: cut,
            ..Params::default()
        };
        let l1 = incline_filter::estimate(&s, &p1, Method::Lowpass).unwrap();
        let (mut e_s, mut e_l, mut e_b, mut e_4) = (0.0, 0.0, 0.0, 0.0);
        for i in 0..s.len() {
            let ti = truth[i][1].clamp(-1.0, 1.0).acos().to_degrees();
            let u: Vec<f64> = (0..3)
                .map(|k| w * sm[i].up[k] + (1.0 - w) * l1[i].up[k])
                .collect();
            let nn = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
            let bi = (u[0] / nn).clamp(-1.0, 1.0).acos().to_degrees();
            e_s += (sm[i].incl_deg - ti).powi(2);
            e_l += (l1[i].incl_deg - ti).powi(2);
            e_4 += (l4[i].incl_deg - ti).powi(2);
            e_b += (bi - ti).powi(2);
        }
        let m = s.len() as f64;
        let (rs, rl, rb, r4) = (
            (e_s / m).sqrt(),
            (e_l / m).sqrt(),
            (e_b / m).sqrt(),
            (e_4 / m).sqrt(),
        );
        println!("{n:24} smoother {rs:.3} lp{cut} {rl:.3} blend {rb:.3} lp4 {r4:.3}  ratio s {:.3} blend {:.3}", rs / r4, rb / r4);
        if n.starts_with("crate") && !n.contains("gyro") {
            ratios.push(rb / r4);
        }
    }
    println!(
        "blend mean {:.3} max {:.3}",
        ratios.iter().sum::<f64>() / ratios.len() as f64,
        ratios.iter().cloned().fold(0.0, f64::max)
    );
}
