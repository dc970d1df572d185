//! Behaviour of the simulator: determinism, physics, sensor errors, formats.

use incline_sim::{
    meta_json, run, Posture, Scenario, Segment, SimConfig, SimMeta, SimRow, Simulation,
};
use proptest::prelude::*;

fn rows(cfg: &SimConfig) -> Vec<SimRow> {
    Simulation::new(cfg).expect("valid config").collect()
}

fn bytes(cfg: &SimConfig) -> (Vec<u8>, Vec<u8>, Vec<u8>) {
    let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
    run(cfg, &mut a, &mut b, &mut c).expect("run");
    (a, b, c)
}

fn adl(dur: f64, seed: u64) -> SimConfig {
    SimConfig {
        scenario: Scenario::Adl,
        dur,
        seed,
        ..SimConfig::default()
    }
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Rows inside still bouts (stand, sit, lying), away from their edges.
fn still_rows(cfg: &SimConfig) -> Vec<SimRow> {
    let mut sim = Simulation::new(cfg).expect("valid");
    let all: Vec<SimRow> = sim.by_ref().collect();
    let still: Vec<(f64, f64)> = sim
        .activities()
        .iter()
        .filter(|a| !matches!(a.posture, Posture::Walk | Posture::StandActive))
        .map(|a| (a.start + 2.0, a.start + a.duration - 2.0))
        .collect();
    all.into_iter()
        .filter(|r| still.iter().any(|(a, b)| (*a..*b).contains(&r.sample.t)))
        .collect()
}

#[test]
fn same_config_same_bytes() {
    let full = SimConfig {
        gyro: true,
        gyro_bias: [0.01, -0.02, 0.005],
        dropouts: 4,
        sat: 15.0,
        offset: [0.2, -0.1, 0.3],
        drift: [0.1, 0.0, -0.1],
        drift_tau: 30.0,
        offset_rw: 0.001,
        dur: 60.0,
        pace: 2.0,
        ..SimConfig::default()
    };
    for cfg in [full.clone(), adl(600.0, 9)] {
        let a = bytes(&cfg);
        let b = bytes(&cfg);
        assert_eq!(a, b, "same settings must give the same bytes");
        assert!(!a.0.is_empty() && !a.1.is_empty() && !a.2.is_empty());
    }
    let other = bytes(&SimConfig {
        seed: full.seed + 1,
        ..full.clone()
    });
    assert_ne!(other.0, bytes(&full).0);
}

#[test]
fn truth_up_is_unit_and_everything_finite() {
    for seg in [Segment::Trunk, Segment::Pelvis, Segment::Thigh] {
        for cfg in [
            SimConfig {
                seg,
                dur: 30.0,
                ..SimConfig::default()
            },
            SimConfig {
                seg,
                ..adl(900.0, 4)
            },
        ] {
            for r in rows(&cfg) {
                assert!((norm(r.up) - 1.0).abs() < 1e-12, "|up| at {}", r.sample.t);
                assert!(r.sample.acc.iter().all(|x| x.is_finite()));
                assert!(r.free_acc.iter().all(|x| x.is_finite()));
            }
        }
    }
}

#[test]
fn static_posture_reads_exactly_g0_up() {
    // No sway, no noise, no offset: in still postures y == g0 * up exactly.
    let cfg = SimConfig {
        sway: 0.0,
        noise: 0.0,
        ..adl(1800.0, 21)
    };
    let still = still_rows(&cfg);
    assert!(still.len() > 10_000, "few still samples: {}", still.len());
    for r in &still {
        for i in 0..3 {
            assert_eq!(r.sample.acc[i], cfg.g0 * r.up[i], "t={}", r.sample.t);
            assert_eq!(r.free_acc[i], 0.0);
        }
    }
    // And everywhere: y = free acceleration + g0 * up (no offset, no noise).
    for r in rows(&cfg) {
        for i in 0..3 {
            let y = r.free_acc[i] + cfg.g0 * r.up[i];
            assert!((r.sample.acc[i] - y).abs() < 1e-12);
        }
    }
}

#[test]
fn at_rest_the_norm_is_about_g() {
    let cfg = adl(1800.0, 5);
    let still = still_rows(&cfg);
    assert!(!still.is_empty());
    let mean: f64 = still.iter().map(|r| norm(r.sample.acc)).sum::<f64>() / still.len() as f64;
    assert!((mean - cfg.g0).abs() < 0.02, "mean |y| at rest {mean}");
    for r in &still {
        assert!((norm(r.sample.acc) - cfg.g0).abs() < 0.5);
    }
}

#[test]
fn offset_shows_in_the_mean_at_rest() {
    let offset = [0.3, -0.2, 0.4];
    let cfg = SimConfig {
        offset,
        ..adl(1800.0, 112)
    };
    let still = still_rows(&cfg);
    let n = still.len() as f64;
    for i in 0..3 {
        let m: f64 = still
            .iter()
            .map(|r| r.sample.acc[i] - cfg.g0 * r.up[i])
            .sum::<f64>()
            / n;
        assert!(
            (m - offset[i]).abs() < 0.01,
            "axis {i}: {m} vs {}",
            offset[i]
        );
        assert!(still.iter().all(|r| r.offset == offset));
    }
}

#[test]
fn drift_and_random_walk() {
    let cfg = SimConfig {
        offset: [0.1, 0.0, 0.0],
        drift: [0.5, -0.5, 0.0],
        drift_tau: 10.0,
        dur: 100.0,
        ..SimConfig::default()
    };
    let r = rows(&cfg);
    assert_eq!(r[0].offset, [0.1, 0.0, 0.0]);
    let last = r.last().expect("rows").offset;
    assert!((last[0] - 0.6).abs() < 1e-3 && (last[1] + 0.5).abs() < 1e-3);
    let rw = SimConfig {
        offset_rw: 0.01,
        dur: 400.0,
        ..SimConfig::default()
    };
    let r = rows(&rw);
    // Increments over 1 s have sd offset_rw (per axis).
    let steps: Vec<f64> = r
        .windows(101)
        .step_by(100)
        .map(|w| w[100].offset[0] - w[0].offset[0])
        .collect();
    let sd = (steps.iter().map(|x| x * x).sum::<f64>() / steps.len() as f64).sqrt();
    assert!((sd / 0.01 - 1.0).abs() < 0.25, "rw sd per sqrt(s): {sd}");
}

#[test]
fn dropouts_make_time_gaps_and_truth_stays_aligned() {
    let cfg = SimConfig {
        dropouts: 5,
        dropout_min: 0.5,
        dropout_max: 1.0,
        dur: 120.0,
        ..SimConfig::default()
    };
    let mut sim = Simulation::new(&cfg).expect("valid");
    let r: Vec<SimRow> = sim.by_ref().collect();
    let st = sim.stats();
    assert_eq!(st.samples as usize, r.len());
    assert_eq!(st.samples + st.dropped, 12_000);
    assert!(st.dropped >= 50, "dropped {}", st.dropped);
    let gaps = r
        .windows(2)
        .filter(|w| w[1].sample.t - w[0].sample.t > 0.015)
        .count();
    assert!((1..=5).contains(&gaps), "gaps {gaps}");
    for (g0, g1) in sim.gaps() {
        assert!(r.iter().all(|x| !(*g0..*g1).contains(&x.sample.t)));
    }
    // The two files have the same rows and the same times.
    let (rec, truth, _) = bytes(&cfg);
    let rec = String::from_utf8(rec).expect("utf8");
    let truth = String::from_utf8(truth).expect("utf8");
    assert_eq!(rec.lines().count(), truth.lines().count());
    for (a, b) in rec.lines().zip(truth.lines()).skip(1) {
        assert_eq!(a.split(',').next(), b.split(',').next());
    }
}

#[test]
fn saturation_clips_each_axis() {
    let cfg = SimConfig {
        pace: 2.0,
        sat: 11.0,
        ..SimConfig::default()
    };
    let mut sim = Simulation::new(&cfg).expect("valid");
    let r: Vec<SimRow> = sim.by_ref().collect();
    let clipped = r.iter().filter(|x| x.saturated).count();
    assert!(clipped > 0);
    for x in &r {
        assert!(x.sample.acc.iter().all(|v| v.abs() <= 11.0));
        if x.saturated {
            assert!(x.sample.acc.iter().any(|v| v.abs() == 11.0));
        }
    }
    let f = sim.stats().saturated_fraction;
    assert!((f - clipped as f64 / r.len() as f64).abs() < 1e-12 && f > 0.0);
    // Without clipping, nothing is flagged.
    let free = Simulation::new(&SimConfig { sat: 0.0, ..cfg }).expect("valid");
    assert!(free.into_iter().all(|x| !x.saturated));
}

#[test]
fn gyro_is_the_rate_of_turn_of_the_up_vector() {
    let bias = [0.01, -0.02, 0.03];
    let cfg = SimConfig {
        gyro: true,
        gyro_noise: 0.0,
        gyro_bias: bias,
        dur: 30.0,
        ..SimConfig::default()
    };
    let r = rows(&cfg);
    let dt = 0.01;
    let mut worst: f64 = 0.0;
    for w in r.windows(3) {
        let g = w[1].sample.gyr.expect("gyro");
        for i in 0..3 {
            assert!((g[i] - w[1].ang_vel[i] - bias[i]).abs() < 1e-12);
        }
        // A vector fixed in the world, seen from the sensor: du/dt = u × ω.
        let u = w[1].up;
        let om = w[1].ang_vel;
        let c = [
            u[1] * om[2] - u[2] * om[1],
            u[2] * om[0] - u[0] * om[2],
            u[0] * om[1] - u[1] * om[0],
        ];
        for (i, ci) in c.iter().enumerate() {
            let du = (w[2].up[i] - w[0].up[i]) / (2.0 * dt);
            worst = worst.max((du - ci).abs());
        }
    }
    assert!(worst < 0.05, "du/dt vs u × ω: {worst}");
}

#[test]
fn recording_and_truth_formats() {
    let cfg = SimConfig {
        dur: 2.0,
        ..SimConfig::default()
    };
    let (rec, truth, meta) = bytes(&cfg);
    let rec = String::from_utf8(rec).expect("utf8");
    let truth = String::from_utf8(truth).expect("utf8");
    let mut l = rec.lines();
    assert_eq!(l.next(), Some("t,ax,ay,az"));
    let first: Vec<&str> = l.next().expect("row").split(',').collect();
    assert_eq!(first[0], "0.00");
    assert!(first[1..]
        .iter()
        .all(|v| v.split('.').nth(1).map(str::len) == Some(3)));
    assert_eq!(
        rec.lines().nth(2).and_then(|s| s.split(',').next()),
        Some("0.01")
    );
    assert_eq!(rec.lines().count(), 201);
    assert!(rec.ends_with('\n'));
    let mut l = truth.lines();
    assert_eq!(l.next(), Some("t,upx,upy,upz,bx,by,bz"));
    let row: Vec<&str> = l.next().expect("row").split(',').collect();
    let decimals: Vec<usize> = row
        .iter()
        .map(|v| v.split('.').nth(1).map_or(0, str::len))
        .collect();
    assert_eq!(decimals, [2, 4, 4, 4, 4, 4, 4]);

    // The crate settings of the reference (4 / 5 decimals) and a gyro.
    let cfg = SimConfig {
        dur: 1.0,
        decimals: 4,
        truth_decimals: 5,
        gyro: true,
        ..SimConfig::default()
    };
    let (rec, truth, _) = bytes(&cfg);
    let rec = String::from_utf8(rec).expect("utf8");
    assert!(rec.starts_with("t,ax,ay,az,wx,wy,wz\n"));
    let row: Vec<&str> = rec.lines().nth(1).expect("row").split(',').collect();
    assert_eq!(row.len(), 7);
    assert!(row[1..]
        .iter()
        .all(|v| v.split('.').nth(1).map(str::len) == Some(4)));
    let truth = String::from_utf8(truth).expect("utf8");
    let row: Vec<&str> = truth.lines().nth(1).expect("row").split(',').collect();
    let decimals: Vec<usize> = row
        .iter()
        .map(|v| v.split('.').nth(1).map_or(0, str::len))
        .collect();
    assert_eq!(decimals, [2, 5, 5, 5, 4, 4, 4]);

    // Meta: one-space indent, no trailing newline, keys in the reference order.
    let meta = String::from_utf8(meta).expect("utf8");
    assert!(meta.starts_with("{\n \"scenario\": \"crate\",\n \"seg\": \"trunk\",\n \"pace\": 3.5,"));
    assert!(meta.ends_with('}'));
    let keys = [
        "\"scenario\"",
        "\"seg\"",
        "\"pace\"",
        "\"dur\"",
        "\"fs\"",
        "\"seed\"",
        "\"noise\"",
        "\"offset\"",
        "\"drift\"",
        "\"drift_tau\"",
        "\"offset_rw\"",
        "\"misalign\"",
        "\"sat\"",
        "\"dropouts\"",
        "\"dropout_min\"",
        "\"dropout_max\"",
        "\"gyro\"",
        "\"gyro_noise\"",
        "\"gyro_bias\"",
        "\"decimals\"",
        "\"truth_decimals\"",
        "\"samples\"",
        "\"dropped\"",
        "\"saturated_fraction\"",
        "\"rms_free_acc\"",
        "\"rms_horiz_acc\"",
        "\"rms_ang_vel\"",
        "\"incl_range_deg\"",
        "\"R_mis\"",
    ];
    let pos: Vec<usize> = keys.iter().map(|k| meta.find(k).expect(k)).collect();
    assert!(pos.windows(2).all(|w| w[0] < w[1]), "key order");
    assert!(meta.contains("\"offset\": \"0,0,0\""));
    assert!(!meta.contains("activities"));
    let back: SimMeta = serde_json::from_str(&meta).expect("parse back");
    assert_eq!(back.stats.samples, 200);
}

#[test]
fn adl_meta_lists_the_activities() {
    let cfg = adl(1800.0, 111);
    let mut sim = Simulation::new(&cfg).expect("valid");
    for _ in sim.by_ref() {}
    let meta = sim.meta();
    let acts = meta.activities.clone().expect("activities");
    assert!(acts.len() >= 5);
    assert_eq!(acts[0].start, 0.0);
    assert!(acts
        .windows(2)
        .all(|w| w[1].start >= w[0].start + w[0].duration));
    let last = acts.last().expect("last");
    assert!(last.start + last.duration <= cfg.dur + 1e-9);
    let json = meta_json(&meta).expect("json");
    assert!(json.contains("\"activities\": [\n  [\n   0.0,\n   \"stand\","));
    let back: SimMeta = serde_json::from_str(&json).expect("parse");
    assert_eq!(back.activities.as_deref(), Some(&acts[..]));
}

#[test]
fn reference_meta_settings_parse() {
    // The reference meta format (with its extra keys) reads as a SimMeta.
    let text = r#"{
 "scenario": "adl", "seg": "pelvis", "pace": 3.5, "dur": 1800.0, "fs": 100.0,
 "seed": 112, "noise": 0.05, "offset": "0.3,-0.2,0.4", "drift": "0,0,0",
 "drift_tau": 2400.0, "offset_rw": 0.0, "misalign": 3.0, "sat": 0.0, "dropouts": 0,
 "dropout_min": 0.05, "dropout_max": 1.0, "gyro": false, "gyro_noise": 0.01,
 "gyro_bias": "0,0,0", "decimals": 3, "truth_decimals": 4,
 "out": "public/adl_pelvis_30min", "meta": "public/meta/adl_pelvis_30min.json",
 "samples": 180000, "dropped": 0, "saturated_fraction": 0.0,
 "rms_free_acc": 0.64, "rms_horiz_acc": 0.40, "rms_ang_vel": 0.22,
 "incl_range_deg": [0.1, 92.5], "R_mis": [[1,0,0],[0,1,0],[0,0,1]],
 "activities": [[0.5, "stand", 15.2], [17.3, "walk", 92.3]]
}"#;
    let m: SimMeta = serde_json::from_str(text).expect("parse");
    assert_eq!(m.config.scenario, Scenario::Adl);
    assert_eq!(m.config.seg, Segment::Pelvis);
    assert_eq!(m.config.offset, [0.3, -0.2, 0.4]);
    assert_eq!(m.config.g0, 9.81);
    assert_eq!(m.activities.expect("acts")[1].posture, Posture::Walk);
}

#[test]
fn invalid_settings_are_refused_by_name() {
    let e = Simulation::new(&SimConfig {
        fs: 0.0,
        ..SimConfig::default()
    })
    .expect_err("fs = 0");
    assert_eq!(e.to_string(), "fs must be > 0");
    let e = Simulation::new(&SimConfig {
        sat: -1.0,
        ..SimConfig::default()
    })
    .expect_err("sat < 0");
    assert_eq!(e.to_string(), "sat must be >= 0");
}

#[test]
fn same_seed_other_segment_same_movement() {
    let a = Simulation::new(&SimConfig {
        seg: Segment::Trunk,
        ..adl(3600.0, 77)
    })
    .expect("valid");
    let b = Simulation::new(&SimConfig {
        seg: Segment::Thigh,
        ..adl(3600.0, 77)
    })
    .expect("valid");
    let (mut a, mut b) = (a, b);
    for _ in a.by_ref() {}
    for _ in b.by_ref() {}
    assert_eq!(a.activities(), b.activities());
    assert_ne!(a.r_mis(), b.r_mis());
}

#[test]
fn thigh_is_plausible() {
    // Thigh vertical when standing, about horizontal when sitting.
    let cfg = SimConfig {
        seg: Segment::Thigh,
        sway: 0.0,
        misalign: 0.0,
        ..adl(3600.0, 3)
    };
    let mut sim = Simulation::new(&cfg).expect("valid");
    let r: Vec<SimRow> = sim.by_ref().collect();
    let incl = |row: &SimRow| row.up[0].clamp(-1.0, 1.0).acos().to_degrees();
    let mut seen = (false, false);
    for a in sim.activities() {
        let mid = a.start + 0.5 * a.duration;
        let k = (mid * 100.0) as usize;
        if k >= r.len() {
            continue;
        }
        match a.posture {
            Posture::Stand => {
                assert!(incl(&r[k]) < 15.0, "stand {}", incl(&r[k]));
                seen.0 = true;
            }
            Posture::Sit => {
                assert!((60.0..120.0).contains(&incl(&r[k])), "sit {}", incl(&r[k]));
                seen.1 = true;
            }
            _ => {}
        }
    }
    assert!(seen.0 && seen.1);
}

#[test]
fn long_recordings_sleep_at_night() {
    // Two days at 5 Hz: the nights (23:00-07:00) are spent lying.
    let cfg = SimConfig {
        fs: 5.0,
        start_hour: 9.0,
        ..adl(2.0 * 86_400.0, 8)
    };
    let mut sim = Simulation::new(&cfg).expect("valid");
    let n = sim.by_ref().count();
    assert_eq!(n as u64 + sim.stats().dropped, 864_000);
    let acts = sim.activities();
    let (mut lying, mut total) = (0.0, 0.0);
    for a in &acts {
        let h = (9.0 + a.start / 3600.0) % 24.0;
        if (0.0..6.0).contains(&h) {
            total += a.duration;
            if a.posture.is_lying() {
                lying += a.duration;
            }
        }
    }
    assert!(
        total > 0.0 && lying / total > 0.9,
        "lying share at night {}",
        lying / total
    );
    let walk: f64 = acts
        .iter()
        .filter(|a| a.posture == Posture::Walk)
        .map(|a| a.duration)
        .sum();
    assert!(walk > 1800.0, "walking {walk} s in two days");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]
    #[test]
    fn any_seed_gives_sane_rows(seed in 0u64..1_000_000, pace in 1.0f64..8.0, adl_s in any::<bool>(), seg in 0usize..3) {
        let seg = [Segment::Trunk, Segment::Pelvis, Segment::Thigh][seg];
        let cfg = SimConfig {
            seed,
            pace,
            seg,
            scenario: if adl_s { Scenario::Adl } else { Scenario::Crate },
            dur: 60.0,
            noise: 0.0,
            ..SimConfig::default()
        };
        for r in rows(&cfg) {
            prop_assert!((norm(r.up) - 1.0).abs() < 1e-12);
            prop_assert!(norm(r.free_acc) < 60.0, "free acc {:?} at {}", r.free_acc, r.sample.t);
            prop_assert!(norm(r.ang_vel) < 15.0);
        }
    }
}

/// One day of daily life at 100 Hz: generation, then generation + CSV
/// formatting (to a sink). `cargo test -p incline-sim --test sim -- --ignored --nocapture`
#[test]
#[ignore = "timing"]
fn a_day_at_100_hz() {
    let cfg = SimConfig {
        gyro: true,
        ..adl(86_400.0, 1)
    };
    let t = std::time::Instant::now();
    let mut sim = Simulation::new(&cfg).expect("valid");
    let n = sim.by_ref().count();
    let gen = t.elapsed();
    assert_eq!(n, 8_640_000);
    let t = std::time::Instant::now();
    let meta = run(&cfg, std::io::sink(), std::io::sink(), std::io::sink()).expect("run");
    let all = t.elapsed();
    println!(
        "one day, {n} samples: generate {:.2} s, generate + write CSV {:.2} s; {} bouts; rms_free_acc {:.3}",
        gen.as_secs_f64(),
        all.as_secs_f64(),
        meta.activities.map_or(0, |a| a.len()),
        meta.stats.rms_free_acc
    );
}

#[test]
fn gain_and_temperature_errors_follow_their_model_and_default_to_none() {
    let base = SimConfig {
        noise: 0.0,
        sway: 0.0,
        offset: [0.3, -0.2, 0.1],
        ..adl(600.0, 4)
    };
    let cal = SimConfig {
        gain: [0.02, -0.015, 0.01],
        offset_per_c: [0.004, -0.003, 0.002],
        gain_per_c: [1e-4, -2e-4, 5e-5],
        temp: true,
        temp_amp: 8.0,
        temp_period: 300.0,
        ..base.clone()
    };
    let a = rows(&base);
    let b = rows(&cal);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!(x.temp_c.is_none());
        let t = y.temp_c.expect("temperature");
        let want = 25.0 + 8.0 * (2.0 * std::f64::consts::PI * x.sample.t / 300.0).sin();
        assert!((t - want).abs() < 1e-12);
        let dt = t - 25.0;
        for k in 0..3 {
            let f = x.sample.acc[k] - x.offset[k];
            let g = 1.0 + cal.gain[k] + cal.gain_per_c[k] * dt;
            let off = x.offset[k] + cal.offset_per_c[k] * dt;
            assert!((y.offset[k] - off).abs() < 1e-12);
            assert!((y.sample.acc[k] - (g * f + off)).abs() < 1e-9);
        }
    }
    // The new settings do not appear in the meta of a trial without them.
    let (_, _, meta) = bytes(&base);
    let text = String::from_utf8(meta).expect("utf8");
    assert!(!text.contains("gain") && !text.contains("temp"), "{text}");
    let (rec, _, meta) = bytes(&SimConfig { dur: 5.0, ..cal });
    let rec = String::from_utf8(rec).expect("utf8");
    assert!(rec.starts_with("t,ax,ay,az,temp_c\n"));
    let back: SimMeta = serde_json::from_slice(&meta).expect("meta");
    assert_eq!(back.config.gain, [0.02, -0.015, 0.01]);
    assert!(back.config.temp);
}
