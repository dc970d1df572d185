//! Developer harness: per-sample up vectors of several methods for analysis.
//! `cargo run --release -p incline-filter --example dump -- TRIAL OUT.csv` (PARAMS applies to `smoother`).
#![allow(clippy::unwrap_used)] // a developer harness: a bad file should stop it loudly
use std::io::{BufRead, Write};

fn read(path: &str) -> Vec<Vec<f64>> {
    let f = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    f.lines()
        .skip(1)
        .map(|l| l.unwrap().split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/sim");
    let base = if args[0].contains('/') {
        args[0].clone()
    } else {
        format!("{dir}/{}", args[0])
    };
    let rec = read(&format!("{base}.csv"));
    let samples: Vec<incline_filter::Sample> = rec
        .iter()
        .map(|r| incline_filter::Sample {
            t: r[0],
            acc: [r[1], r[2], r[3]],
            gyr: None,
        })
        .collect();
    let params: incline_filter::Params = match std::env::var("PARAMS") {
        Ok(t) => toml::from_str(&t).unwrap(),
        Err(_) => Default::default(),
    };
    let s = incline_filter::estimate(&samples, &params, incline_filter::Method::Smoother).unwrap();
    let l = incline_filter::estimate(&samples, &params, incline_filter::Method::Lowpass).unwrap();
    let mut f = std::io::BufWriter::new(std::fs::File::create(&args[1]).unwrap());
    writeln!(f, "sx,sy,sz,lx,ly,lz,bx,by,bz").unwrap();
    for i in 0..samples.len() {
        let (a, b) = (s[i].up, l[i].up);
        let o = s[i].offset;
        writeln!(
            f,
            "{},{},{},{},{},{},{},{},{}",
            a[0], a[1], a[2], b[0], b[1], b[2], o[0], o[1], o[2]
        )
        .unwrap();
    }
}
