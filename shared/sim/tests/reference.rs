//! Comparison with the reference trials in `../shared/data/sim` (their meta
//! files give the settings and the derived statistics).

use std::path::PathBuf;

use incline_sim::{Scenario, Segment, SimConfig, SimMeta, Simulation};

fn meta_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/sim/meta")
}

fn crate_cfg(seg: Segment, pace: f64, seed: u64) -> SimConfig {
    SimConfig {
        scenario: Scenario::Crate,
        seg,
        pace,
        seed,
        decimals: 4,
        truth_decimals: 5,
        ..SimConfig::default()
    }
}

fn stats(cfg: &SimConfig) -> incline_sim::SimStats {
    let mut sim = Simulation::new(cfg).expect("valid");
    for _ in sim.by_ref() {}
    sim.stats()
}

/// rms free acceleration of the reference trials (meta files), m/s^2.
#[test]
fn rms_free_acc_in_the_ballpark_of_the_reference() {
    for (seg, pace, seed, reference) in [
        (Segment::Trunk, 2.0, 103, 3.5065),
        (Segment::Trunk, 5.0, 102, 1.2801),
        (Segment::Pelvis, 3.0, 104, 0.8066),
    ] {
        let s = stats(&crate_cfg(seg, pace, seed));
        let ratio = s.rms_free_acc / reference;
        assert!(
            (1.0 / 1.5..=1.5).contains(&ratio),
            "{seg:?} p{pace}: rms_free_acc {} vs reference {reference}",
            s.rms_free_acc
        );
    }
}

/// Prints a table: our statistics against every reference meta file found.
/// `cargo test -p incline-sim --test reference -- --ignored --nocapture`
#[test]
#[ignore = "report"]
fn compare_with_reference_meta() {
    let Ok(rd) = std::fs::read_dir(meta_dir()) else {
        eprintln!("no reference data at {}", meta_dir().display());
        return;
    };
    let mut files: Vec<_> = rd.filter_map(|e| e.ok()).map(|e| e.path()).collect();
    files.sort();
    println!(
        "{:28} {:>13} {:>13} {:>13} {:>21}",
        "trial", "rms_free_acc", "rms_horiz", "rms_ang_vel", "incl_range_deg"
    );
    let seeds: Vec<u64> = std::env::var("SIM_SEEDS")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or_default();
    for f in files {
        let text = std::fs::read_to_string(&f).expect("read");
        let reference: SimMeta = serde_json::from_str(&text).expect("meta parses as SimMeta");
        let name = f
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("?")
            .to_string();
        let r = &reference.stats;
        let mut runs = vec![reference.config.seed];
        runs.extend(seeds.iter().copied());
        for seed in runs {
            let cfg = SimConfig {
                seed,
                ..reference.config.clone()
            };
            let s = stats(&cfg);
            println!(
                "{:28} {:6.2}/{:<6.2} {:6.2}/{:<6.2} {:6.2}/{:<6.2} {:5.1}-{:5.1}/{:4.1}-{:5.1}",
                format!("{name} s{seed}"),
                s.rms_free_acc,
                r.rms_free_acc,
                s.rms_horiz_acc,
                r.rms_horiz_acc,
                s.rms_ang_vel,
                r.rms_ang_vel,
                s.incl_range_deg[0],
                s.incl_range_deg[1],
                r.incl_range_deg[0],
                r.incl_range_deg[1]
            );
        }
    }
}

/// Writes every reference-like trial (same settings as the reference meta
/// files) to `$SIM_OUT` for inspection.
/// `SIM_OUT=/tmp/simout cargo test -p incline-sim --test reference -- --ignored write_reference_like`
#[test]
#[ignore = "tool"]
fn write_reference_like_trials() {
    let Ok(out) = std::env::var("SIM_OUT") else {
        return;
    };
    let Ok(rd) = std::fs::read_dir(meta_dir()) else {
        return;
    };
    for e in rd.filter_map(|e| e.ok()) {
        let text = std::fs::read_to_string(e.path()).expect("read");
        let reference: SimMeta = serde_json::from_str(&text).expect("meta");
        let name = e
            .path()
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("x")
            .to_string();
        incline_sim::write_trial(&reference.config, std::path::Path::new(&out), &name)
            .expect("write");
    }
}

/// Writes one trial with settings from `$SIM_CFG` (JSON, partial) as
/// `$SIM_OUT/$SIM_NAME.*`.
/// `SIM_CFG='{"scenario":"adl","dur":86400}' SIM_OUT=/tmp/x SIM_NAME=day cargo test -p incline-sim --test reference -- --ignored write_custom`
#[test]
#[ignore = "tool"]
fn write_custom_trial() {
    let (Ok(cfg), Ok(out)) = (std::env::var("SIM_CFG"), std::env::var("SIM_OUT")) else {
        return;
    };
    let name = std::env::var("SIM_NAME").unwrap_or_else(|_| "trial".into());
    let cfg: SimConfig = serde_json::from_str(&cfg).expect("SIM_CFG is a JSON SimConfig");
    let meta = incline_sim::write_trial(&cfg, std::path::Path::new(&out), &name).expect("write");
    println!("{}", serde_json::to_string(&meta.stats).expect("json"));
}
