//! Unit and property tests of the filters on inline synthetic signals (no
//! data files, no other crates): convergence, determinism, offset recovery,
//! gyro bias, checkpoints, and no NaN out for any input.

use crate::identify::{identify_with, Identified};
use crate::{estimate, Estimate, Kalman, Method, Params, Sample, STANDARD_GRAVITY};
use proptest::prelude::*;

const G0: f64 = STANDARD_GRAVITY;

/// The workspace's one generator (incline-sim's, a dev-dependency).
use incline_sim::rng::Rng;

/// Up vector tilted by `th` (rad) from x towards y, and by `ph` towards z.
fn up_of(th: f64, ph: f64) -> [f64; 3] {
    [th.cos() * ph.cos(), th.sin() * ph.cos(), ph.sin()]
}

/// Samples of a sensor whose up vector follows `up(t)`, with offset `b`,
/// white noise `sd` and no free acceleration; rate of turn when `gyro`
/// (from finite differences of up, about the axis up x up').
fn synth(
    n: usize,
    up: impl Fn(f64) -> [f64; 3],
    b: [f64; 3],
    sd: f64,
    seed: u64,
) -> (Vec<Sample>, Vec<[f64; 3]>) {
    let mut r = Rng::new(seed);
    let mut s = Vec::with_capacity(n);
    let mut u = Vec::with_capacity(n);
    for i in 0..n {
        let t = i as f64 * 0.01;
        let v = up(t);
        s.push(Sample {
            t,
            acc: [
                G0 * v[0] + b[0] + sd * r.normal(),
                G0 * v[1] + b[1] + sd * r.normal(),
                G0 * v[2] + b[2] + sd * r.normal(),
            ],
            gyr: None,
        });
        u.push(v);
    }
    (s, u)
}

/// Add the rate of turn of `up(t)` (the smallest rotation, perpendicular to
/// up) plus `bias` to the samples.
fn add_gyro(s: &mut [Sample], up: &[[f64; 3]], bias: [f64; 3]) {
    let n = s.len();
    for i in 0..n {
        let (a, c) = (up[i.saturating_sub(1)], up[(i + 1).min(n - 1)]);
        let span = ((i + 1).min(n - 1) - i.saturating_sub(1)) as f64 * 0.01;
        let d = [
            (c[0] - a[0]) / span,
            (c[1] - a[1]) / span,
            (c[2] - a[2]) / span,
        ];
        // u' = u x w  ->  w = -(u x u') for w perpendicular to u.
        let u = up[i];
        let w = [
            -(u[1] * d[2] - u[2] * d[1]),
            -(u[2] * d[0] - u[0] * d[2]),
            -(u[0] * d[1] - u[1] * d[0]),
        ];
        s[i].gyr = Some([w[0] + bias[0], w[1] + bias[1], w[2] + bias[2]]);
    }
}

/// The largest angle between the estimated and the true up vector from
/// sample `skip` on, degrees.
fn worst_tilt_err(est: &[Estimate], up: &[[f64; 3]], skip: usize) -> f64 {
    est[skip..]
        .iter()
        .zip(&up[skip..])
        .map(|(e, u)| {
            let c = e.up[0] * u[0] + e.up[1] * u[1] + e.up[2] * u[2];
            c.clamp(-1.0, 1.0).acos().to_degrees()
        })
        .fold(0.0, f64::max)
}

fn rms_incl_err(est: &[Estimate], up: &[[f64; 3]], skip: usize) -> f64 {
    let se: f64 = est[skip..]
        .iter()
        .zip(&up[skip..])
        .map(|(e, u)| (e.incl_deg - u[0].clamp(-1.0, 1.0).acos().to_degrees()).powi(2))
        .sum();
    (se / (est.len() - skip) as f64).sqrt()
}

fn all_finite(e: &Estimate) -> bool {
    e.t.is_finite()
        && e.incl_deg.is_finite()
        && e.up.iter().all(|v| v.is_finite())
        && e.offset.iter().all(|v| v.is_finite())
        && e.offset_sd.iter().all(|v| v.is_finite())
        && e.free_acc.iter().all(|v| v.is_finite())
}

#[test]
fn static_tilt_converges_for_every_method() {
    let (s, up) = synth(3000, |_| up_of(0.5, 0.2), [0.0; 3], 0.05, 1);
    for m in Method::ALL {
        let est = estimate(&s, &Params::default(), m).expect("estimate");
        let e = rms_incl_err(&est, &up, 300);
        assert!(e < 0.5, "{}: {e} deg", m.name());
    }
}

#[test]
fn slow_rotation_is_followed() {
    // 0.2 Hz, +-30 deg, no acceleration: the filter must not lag (§8.1).
    let f = |t: f64| {
        up_of(
            0.3 + 0.5 * (2.0 * std::f64::consts::PI * 0.2 * t).sin(),
            0.1,
        )
    };
    let (s, up) = synth(6000, f, [0.0; 3], 0.05, 2);
    let p = Params::default();
    let k = rms_incl_err(&estimate(&s, &p, Method::Kalman).expect("kalman"), &up, 300);
    let sm = rms_incl_err(
        &estimate(&s, &p, Method::Smoother).expect("smoother"),
        &up,
        300,
    );
    assert!(k < 2.0, "kalman {k} deg");
    assert!(sm < 1.5, "smoother {sm} deg");
}

#[test]
fn same_input_gives_identical_output() {
    let f = |t: f64| up_of(0.4 * (0.7 * t).sin(), 0.2 * (0.3 * t).cos());
    let (mut s, up) = synth(4000, f, [0.1, -0.2, 0.05], 0.2, 3);
    s[100].acc[1] = f64::NAN;
    s[2000].t = s[1999].t; // time not increasing
    for m in Method::ALL {
        let a = estimate(&s, &Params::default(), m).expect("a");
        let b = estimate(&s, &Params::default(), m).expect("b");
        assert_eq!(a, b, "{}", m.name());
    }
    add_gyro(&mut s, &up, [0.01, 0.0, -0.02]);
    for m in [Method::Kalman, Method::Smoother] {
        let a = estimate(&s, &Params::default(), m).expect("a");
        let b = estimate(&s, &Params::default(), m).expect("b");
        assert_eq!(a, b, "{} with gyro", m.name());
    }
}

/// Six postures of 30 s each, changing over 2 s: the offset becomes
/// observable on every axis.
fn postures(t: f64) -> [f64; 3] {
    let poses = [
        up_of(0.0, 0.0),
        up_of(1.4, 0.0),
        up_of(0.2, 1.3),
        up_of(-1.2, 0.3),
        up_of(0.6, -1.0),
        up_of(0.0, 0.0),
    ];
    let k = ((t / 30.0) as usize).min(poses.len() - 1);
    let into = t - 30.0 * k as f64;
    let (a, b) = (poses[k.saturating_sub(1)], poses[k]);
    let w = if k == 0 { 1.0 } else { (into / 2.0).min(1.0) };
    let v = [
        a[0] + w * (b[0] - a[0]),
        a[1] + w * (b[1] - a[1]),
        a[2] + w * (b[2] - a[2]),
    ];
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

#[test]
fn offset_is_recovered_when_several_orientations_are_visited() {
    let b = [0.3, -0.2, 0.4];
    let (s, _) = synth(18_000, postures, b, 0.05, 4);
    for m in [Method::Kalman, Method::Smoother] {
        let est = estimate(&s, &Params::default(), m).expect("estimate");
        let e = est.last().expect("last");
        for k in 0..3 {
            assert!(
                (e.offset[k] - b[k]).abs() < 0.05,
                "{} axis {k}: {:?}",
                m.name(),
                e.offset
            );
        }
        // Honest at all times: |error| <= 3 sd + 0.05.
        for e in &est {
            for k in 0..3 {
                assert!(
                    (e.offset[k] - b[k]).abs() <= 3.0 * e.offset_sd[k] + 0.05,
                    "{} t {} axis {k}: {:?} sd {:?}",
                    m.name(),
                    e.t,
                    e.offset,
                    e.offset_sd
                );
            }
        }
    }
}

#[test]
fn unobservable_offset_keeps_its_prior() {
    // Upright all the time: the horizontal offsets cannot be seen.
    let (s, _) = synth(12_000, |_| up_of(0.05, 0.0), [0.0, 0.3, 0.0], 0.05, 5);
    let est = estimate(&s, &Params::default(), Method::Kalman).expect("estimate");
    let e = est.last().expect("last");
    assert!(
        e.offset_sd[1] > 0.3 && e.offset_sd[2] > 0.3,
        "{:?}",
        e.offset_sd
    );
    assert!(e.offset_sd[0] < 0.1, "{:?}", e.offset_sd);
}

#[test]
fn gyro_bias_is_estimated() {
    let f = |t: f64| {
        up_of(
            0.3 + 0.6 * (2.0 * std::f64::consts::PI * 0.3 * t).sin(),
            0.3 * (0.5 * t).sin(),
        )
    };
    let (mut s, up) = synth(12_000, f, [0.0; 3], 0.05, 6);
    // Horizontal acceleration bursts that the accelerometer alone would
    // take for tilt.
    let mut r = Rng::new(7);
    let mut a = [0.0; 3];
    for x in s.iter_mut() {
        for v in a.iter_mut() {
            *v = 0.95 * *v + 0.1 * r.normal();
        }
        for k in 0..3 {
            x.acc[k] += a[k];
        }
    }
    let bias = [0.02, -0.02, 0.02];
    add_gyro(&mut s, &up, bias);
    for method in [crate::GyroMethod::Strapdown, crate::GyroMethod::Ekf] {
        let mut p = Params::default();
        p.gyro.method = method;
        // No rest in this recording: the strapdown path has the drift alone
        // to find the bias by, and is the weaker one here (its bias comes
        // best from rest, see strapdown_bias_at_rest_then_motion).
        let (bar, bar_across) = match method {
            crate::GyroMethod::Ekf => (1.0, 0.005),
            // (it learns about a third of it in these 2 minutes: 0.020 left)
            crate::GyroMethod::Strapdown => (3.0, 0.023),
        };
        let mut k = Kalman::new(&p, 100.0).expect("kalman");
        let est = k.run(&s);
        let err = rms_incl_err(&est, &up, 1000);
        assert!(err < bar, "kalman with gyro ({method:?}) {err} deg");
        let b = match method {
            crate::GyroMethod::Ekf => k.state().gyro.as_ref().expect("ekf in use").bias,
            crate::GyroMethod::Strapdown => k.gyro_bias().expect("strapdown in use"),
        };
        // The bias across gravity is observable; along gravity it is not.
        let u = up[up.len() - 1];
        let d = [b[0] - bias[0], b[1] - bias[1], b[2] - bias[2]];
        let along = d[0] * u[0] + d[1] * u[1] + d[2] * u[2];
        let across = (d.iter().map(|v| v * v).sum::<f64>() - along * along)
            .max(0.0)
            .sqrt();
        // 0.028 rad/s across gravity without any estimate.
        assert!(
            across < bar_across,
            "{method:?}: bias {b:?}, across {across}"
        );
        let sm = rms_incl_err(
            &estimate(&s, &p, Method::Smoother).expect("smoother"),
            &up,
            1000,
        );
        assert!(sm < bar, "smoother with gyro ({method:?}) {sm} deg");
    }
}

/// A sensor at rest for 20 s, then turning: the bias found at rest (all
/// three axes, also the one along gravity) carries the motion.
#[test]
fn strapdown_bias_at_rest_then_motion() {
    let f = |t: f64| {
        let m = (t - 20.0).max(0.0);
        up_of(0.2 + 0.8 * (0.7 * m).sin(), 0.4 * (0.45 * m).sin())
    };
    let (mut s, up) = synth(8000, f, [0.0; 3], 0.03, 21);
    let bias = [0.015, -0.01, 0.02];
    add_gyro(&mut s, &up, bias);
    // Gyro white noise too.
    let mut r = Rng::new(22);
    for x in s.iter_mut() {
        if let Some(w) = x.gyr.as_mut() {
            for v in w.iter_mut() {
                *v += 0.005 * r.normal();
            }
        }
    }
    let p = Params::default();
    let mut k = Kalman::new(&p, 100.0).expect("kalman");
    k.run(&s[..2000]);
    let b = k.gyro_bias().expect("strapdown in use");
    for i in 0..3 {
        assert!((b[i] - bias[i]).abs() < 0.002, "bias at rest {b:?}");
    }
    let est: Vec<Estimate> = s[2000..].iter().map(|x| k.step(x)).collect();
    let err = rms_incl_err(&est, &up[2000..], 0);
    assert!(err < 0.3, "in motion after rest: {err} deg");
}

/// Taps: 30 m/s^2 spikes of 20 ms every 2 s on a sensor held still at a
/// tilt; the gyro sees nothing. Each tap moves gravity by a bounded step.
#[test]
fn strapdown_rejects_taps() {
    let f = |_: f64| up_of(0.4, -0.3);
    let (mut s, up) = synth(6000, f, [0.0; 3], 0.03, 23);
    add_gyro(&mut s, &up, [0.0; 3]);
    for (i, x) in s.iter_mut().enumerate() {
        if i > 500 && i % 200 < 2 {
            x.acc[1] += 30.0;
            x.acc[2] -= 20.0;
        }
    }
    let p = Params::default();
    let est = Kalman::new(&p, 100.0).expect("kalman").run(&s);
    let worst = worst_tilt_err(&est, &up, 500);
    assert!(worst < 1.0, "worst tilt error with taps {worst} deg");
    // Without the Huber limit the same taps move it further.
    let mut q = p.clone();
    q.gyro.reject_sigma = 1e6;
    let est = Kalman::new(&q, 100.0).expect("kalman").run(&s);
    let worst_raw = worst_tilt_err(&est, &up, 500);
    assert!(
        worst < 0.8 * worst_raw,
        "{worst} vs {worst_raw} without rejection"
    );
}

/// Taps without a gyro: 60 m/s^2 spikes of 20 ms every 2 s on a sensor
/// held still at a tilt. The accelerometer-only update counts an
/// innovation beyond `acceleration.reject_sigma` sd as that size, so a tap
/// moves gravity by a bounded step; with the limit off the same taps throw
/// the estimate several times further.
#[test]
fn accelerometer_only_rejects_taps() {
    let f = |_: f64| up_of(0.4, -0.3);
    let (mut s, up) = synth(6000, f, [0.0; 3], 0.03, 29);
    for (i, x) in s.iter_mut().enumerate() {
        if i > 500 && i % 200 < 2 {
            x.acc[0] -= 40.0;
            x.acc[1] += 45.0;
        }
    }
    let worst = |p: &Params| {
        let est = Kalman::new(p, 100.0).expect("kalman").run(&s);
        assert!(est.iter().all(all_finite));
        worst_tilt_err(&est, &up, 500)
    };
    let p = Params::default();
    assert!(p.acceleration.reject_sigma > 0.0);
    let limited = worst(&p);
    let mut q = p.clone();
    q.acceleration.reject_sigma = 0.0;
    let raw = worst(&q);
    assert!(
        limited < 0.5 * raw,
        "worst tilt error with taps {limited} deg, {raw} deg without the limit"
    );
}

/// The smoother's backward pass turns by the rate of the interval it
/// crosses: a rotation about the sensor's z axis at a varying rate (no
/// acceleration, no noise), each interval's rate stored at its end sample,
/// as the causal filter reads it. Forward and backward then agree, so the
/// smoother is as exact as the filter (with the backward pass one sample
/// out, as it was, the error is several tenths of a degree).
#[test]
fn smoother_backward_rate_is_the_interval_rate() {
    let n = 3000;
    let angle = |t: f64| 0.5 - 1.5 * (1.3 * t).sin();
    let mut s = Vec::with_capacity(n);
    let mut up = Vec::with_capacity(n);
    for i in 0..n {
        let t = i as f64 * 0.01;
        // Up turns by -a about z when the sensor turns by +a.
        let a = angle(t);
        let u = [0.6 * a.cos(), 0.6 * a.sin(), 0.8];
        let w = if i == 0 {
            0.0
        } else {
            -(a - angle(t - 0.01)) / 0.01
        };
        s.push(Sample {
            t,
            acc: [G0 * u[0], G0 * u[1], G0 * u[2]],
            gyr: Some([0.0, 0.0, w]),
        });
        up.push(u);
    }
    let p = Params::default();
    let k = rms_incl_err(&estimate(&s, &p, Method::Kalman).expect("k"), &up, 300);
    let sm = rms_incl_err(&estimate(&s, &p, Method::Smoother).expect("s"), &up, 300);
    assert!(k < 0.05, "kalman {k}");
    assert!(sm < 0.05, "smoother {sm}");
}

/// BROAD (real hand-held motion, optical truth): two trials of the half no
/// parameter was tuned on. Regression bars a little above what the
/// defaults measured (kalman 0.385 / 0.638, smoother 0.320 / 0.403 deg).
#[test]
fn broad_held_out_trials() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/broad");
    if !dir.is_dir() {
        eprintln!("skipped: no BROAD data at {}", dir.display());
        return;
    }
    let read = |p: std::path::PathBuf| -> Vec<Vec<f64>> {
        std::fs::read_to_string(&p)
            .expect("read")
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(|v| v.parse().expect("number")).collect())
            .collect()
    };
    for (name, bar_k, bar_s) in [
        ("25_disturbed_tapping_B", 0.42, 0.36),
        ("32_disturbed_attached_magnet_1cm", 0.70, 0.45),
    ] {
        let rec = read(dir.join(format!("{name}.csv")));
        let truth = read(dir.join(format!("{name}.truth.csv")));
        let samples: Vec<Sample> = rec
            .iter()
            .map(|r| Sample {
                t: r[0],
                acc: [r[1], r[2], r[3]],
                gyr: Some([r[4], r[5], r[6]]),
            })
            .collect();
        for (m, bar) in [(Method::Kalman, bar_k), (Method::Smoother, bar_s)] {
            let est = estimate(&samples, &Params::default(), m).expect("estimate");
            let mut j = 0;
            let mut se = 0.0;
            for tr in &truth {
                while j + 1 < rec.len() && rec[j][0] < tr[0] - 1e-4 {
                    j += 1;
                }
                let u = est[j].up;
                let c = (u[0] * tr[1] + u[1] * tr[2] + u[2] * tr[3]).clamp(-1.0, 1.0);
                se += c.acos().to_degrees().powi(2);
            }
            let rms = (se / truth.len() as f64).sqrt();
            assert!(rms < bar, "{name} {}: {rms:.3} deg (bar {bar})", m.name());
        }
    }
}

#[test]
fn checkpoint_vectors_are_plain_arrays() {
    // The state's vectors are nalgebra's `Vector3`; in a checkpoint they
    // are the arrays `[x, y, z]` they were when they were `[f64; 3]`, so
    // checkpoints written before still load and new ones read the same.
    let f = |t: f64| up_of(0.5 * (0.9 * t).sin(), 0.2);
    let (mut s, up) = synth(3000, f, [0.2, 0.0, -0.1], 0.1, 8);
    add_gyro(&mut s, &up, [0.01; 3]);
    let is_triple = |v: &serde_json::Value| {
        v.as_array()
            .is_some_and(|a| a.len() == 3 && a.iter().all(|x| x.is_f64()))
    };
    for method in [
        crate::params::GyroMethod::Strapdown,
        crate::params::GyroMethod::Ekf,
    ] {
        let mut p = Params::default();
        p.gyro.method = method;
        let mut k = Kalman::new(&p, 100.0).expect("k");
        k.run(&s[..1234]);
        let v = serde_json::to_value(k.state()).expect("serialize");
        assert!(is_triple(&v["offset"]["b"]), "{}", v["offset"]);
        assert!(is_triple(&v["offset"]["acc"]["u"]), "{}", v["offset"]);
        let path = match method {
            crate::params::GyroMethod::Strapdown => "strapdown",
            _ => "gyro",
        };
        let g = &v[path];
        let fields: &[&str] = match method {
            crate::params::GyroMethod::Strapdown => &["bias", "w_mean", "y_mean"],
            _ => &["h", "bias"],
        };
        for f in fields {
            assert!(is_triple(&g[f]), "{path}.{f}: {}", g[f]);
        }
        // Written by hand in the array form, it reads back.
        let mut w = v.clone();
        w["offset"]["b"] = serde_json::json!([0.25, -0.5, 0.125]);
        let st: crate::State = serde_json::from_value(w).expect("array form reads");
        assert_eq!(<[f64; 3]>::from(st.offset.b), [0.25, -0.5, 0.125]);
    }
}

#[test]
fn checkpoint_round_trip_continues_identically() {
    let f = |t: f64| up_of(0.5 * (0.9 * t).sin(), 0.2);
    let (mut s, up) = synth(3000, f, [0.2, 0.0, -0.1], 0.1, 8);
    for gyro in [false, true] {
        if gyro {
            add_gyro(&mut s, &up, [0.01; 3]);
        }
        let p = Params::default();
        let mut a = Kalman::new(&p, 100.0).expect("a");
        a.run(&s[..1234]);
        let json = serde_json::to_string(a.state()).expect("serialize");
        let st: crate::State = serde_json::from_str(&json).expect("deserialize");
        assert_eq!(&st, a.state());
        let mut b = Kalman::new(&p, 100.0).expect("b");
        b.set_state(st);
        assert_eq!(a.run(&s[1234..]), b.run(&s[1234..]), "gyro {gyro}");
    }
}

#[test]
fn calibration_carries_over_and_reset_starts_afresh() {
    let b = [0.3, -0.2, 0.4];
    let (s, _) = synth(18_000, postures, b, 0.05, 9);
    let p = Params::default();
    let mut k = Kalman::new(&p, 100.0).expect("k");
    k.run(&s);
    let cal = k.state().offset.clone();
    let mut next = Kalman::new(&p, 100.0).expect("next");
    next.set_calibration(cal.clone());
    let e = next.step(&s[0]);
    assert_eq!(e.offset, <[f64; 3]>::from(cal.b));
    next.reset();
    assert_eq!(
        <[f64; 3]>::from(next.state().offset.b),
        p.offset.initial_mps2
    );
}

#[test]
fn params_round_trip_through_toml() {
    let p = Params::default();
    let t = toml::to_string(&p).expect("to toml");
    let q: Params = toml::from_str(&t).expect("from toml");
    assert_eq!(p, q);
    assert!(toml::from_str::<Params>("no_such_key = 1").is_err());
    let mut bad = Params::default();
    bad.acceleration.zeros_at_dc = 3;
    assert_eq!(
        bad.validate().expect_err("bad").key,
        "acceleration.zeros_at_dc"
    );
}

/// AR(2) series with known coefficients.
fn ar2_series(n: usize, c: [f64; 2], sd: f64, seed: u64) -> Vec<f64> {
    let mut r = Rng::new(seed);
    let mut x = vec![0.0; n];
    for t in 2..n {
        x[t] = c[0] * x[t - 1] + c[1] * x[t - 2] + sd * r.normal();
    }
    x
}

fn identify_synthetic(c: [f64; 2], zeros: u32) -> Identified {
    let n = 60_000;
    // Per axis an AR(2) driven process s; a = (1 - z^-1)^zeros s.
    let mut acc = [vec![], vec![], vec![]];
    for (k, a) in acc.iter_mut().enumerate() {
        let mut s = ar2_series(n + 2, c, 0.05, 10 + k as u64);
        for _ in 0..zeros {
            s = s.windows(2).map(|w| w[1] - w[0]).collect();
        }
        *a = s[s.len() - n..].to_vec();
    }
    let up = vec![up_of(0.3, 0.1); n];
    let samples: Vec<Sample> = (0..n)
        .map(|i| Sample {
            t: i as f64 * 0.01,
            acc: [
                G0 * up[i][0] + acc[0][i] + 0.1,
                G0 * up[i][1] + acc[1][i],
                G0 * up[i][2] + acc[2][i] - 0.2,
            ],
            gyr: None,
        })
        .collect();
    let mut p = Params::default();
    p.acceleration.zeros_at_dc = zeros;
    identify_with(&samples, &up, None, 100.0, &p).expect("identify")
}

#[test]
fn identify_recovers_known_ar2() {
    for (c, zeros) in [([1.6, -0.7], 0), ([1.8, -0.85], 1), ([1.2, -0.5], 0)] {
        let id = identify_synthetic(c, zeros);
        assert!(
            (id.ar2[0] - c[0]).abs() < 0.02 && (id.ar2[1] - c[1]).abs() < 0.02,
            "{c:?} zeros {zeros}: {:?}",
            id.ar2
        );
        assert!(id.offset_estimated);
        assert!(
            (id.offset_mps2[0] - 0.1).abs() < 0.02 && (id.offset_mps2[2] + 0.2).abs() < 0.02,
            "{:?}",
            id.offset_mps2
        );
        // The AR(2) maps to a model the filter accepts, with its rate.
        let mut p = Params::default();
        id.apply(&mut p);
        p.validate().expect("identified params validate");
        assert_eq!(p.acceleration.ar, Some(id.ar2));
        assert_eq!(p.acceleration.zeros_at_dc, zeros);
        let k = crate::kalman::ar2_coefficients(&p.acceleration, 0.01);
        assert_eq!(k, id.ar2);
        // The equivalent frequency / damping give back the coefficients.
        let mut q = p.acceleration.clone();
        q.ar = None;
        q.freq_hz = id.freq_hz;
        q.damping = id.damping;
        let c2 = crate::kalman::ar2_coefficients(&q, 0.01);
        assert!(
            (c2[0] - id.ar2[0]).abs() < 1e-6 && (c2[1] - id.ar2[1]).abs() < 1e-6,
            "{c2:?} vs {:?}",
            id.ar2
        );
        // Serialisable.
        let t = toml::to_string(&id).expect("toml");
        let back: Identified = toml::from_str(&t).expect("back");
        assert_eq!(back.ar2, id.ar2);
    }
}

#[test]
fn identify_measures_noise_and_rate() {
    let f = |t: f64| up_of(0.5 * (2.0 * std::f64::consts::PI * 0.5 * t).sin(), 0.0);
    let (s, up) = synth(20_000, f, [0.0; 3], 0.05, 11);
    let id = identify_with(
        &s,
        &up,
        Some(&vec![[0.0; 3]; s.len()]),
        100.0,
        &Params::default(),
    )
    .expect("identify");
    assert!(
        (id.noise_sd_mps2 - 0.05).abs() < 0.005,
        "{}",
        id.noise_sd_mps2
    );
    // |u'| rms = 0.5 * 2 pi 0.5 / sqrt 2; per axis / sqrt 3.
    let want = 0.5 * std::f64::consts::PI / 2f64.sqrt() / 3f64.sqrt();
    assert!(
        (id.rate_sd_radps - want).abs() < 0.02 * want,
        "{} vs {want}",
        id.rate_sd_radps
    );
    assert!(!id.offset_estimated);
    assert!(identify_with(&s[..50], &up[..50], None, 100.0, &Params::default()).is_err());
    assert!(identify_with(&s, &up[..10], None, 100.0, &Params::default()).is_err());
}

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -200.0f64..200.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(1e300),
        1 => Just(-1e-300),
    ]
}

fn sample() -> impl Strategy<Value = (f64, [f64; 3], Option<[f64; 3]>)> {
    (
        prop_oneof![8 => 0.0f64..0.05, 1 => Just(f64::NAN), 1 => Just(-1.0), 1 => Just(5.0)],
        [value(), value(), value()],
        prop::option::of([value(), value(), value()]),
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// No input, finite or not, makes any field of any estimate non-finite.
    #[test]
    fn never_nan(steps in prop::collection::vec(sample(), 1..400), finite_only in any::<bool>()) {
        let mut t = 0.0;
        let samples: Vec<Sample> = steps
            .iter()
            .map(|(dt, a, w)| {
                t += if dt.is_finite() { *dt } else { 0.01 };
                let fix = |v: f64| if finite_only && !v.is_finite() { 9.0 } else { v };
                Sample {
                    t: if finite_only || dt.is_finite() { t } else { f64::NAN },
                    acc: a.map(fix),
                    gyr: w.map(|w| w.map(fix)),
                }
            })
            .collect();
        let p = Params { sample_rate_hz: Some(100.0), ..Params::default() };
        for m in Method::ALL {
            let est = estimate(&samples, &p, m).expect("estimate");
            prop_assert_eq!(est.len(), samples.len());
            for e in &est {
                prop_assert!(all_finite(e), "{}: {:?}", m.name(), e);
            }
        }
    }
}

/// Vigorous movement biases the accelerometer-only offset measurement (the
/// up estimate follows part of the free acceleration, so `mean(u·y)` reads
/// more than g0); `offset.dynamic_sd_per_var_acc_only` weighs such windows
/// down. Postures as above (the offset is observable), no offset, and a
/// free acceleration of about 3 m/s^2 rms at a few Hz: with 1 the offset
/// stays nearer zero than with the gyro's 0.05 (the default), stays honest
/// (with 0.05 it does not: worst |error| / (3 sd + 0.05) 1.29), and the
/// setting does not touch a recording with a gyro.
#[test]
fn vigorous_windows_weigh_less_on_the_accelerometer_only_offset() {
    let (mut s, up) = synth(18_000, postures, [0.0; 3], 0.05, 41);
    // Band-limited free acceleration: white noise through two one-pole
    // low-passes at 3 Hz, per axis.
    let mut r = Rng::new(43);
    let alpha = 1.0 - (-2.0 * std::f64::consts::PI * 3.0 * 0.01f64).exp();
    let (mut l1, mut l2) = ([0.0f64; 3], [0.0f64; 3]);
    for x in s.iter_mut() {
        for k in 0..3 {
            l1[k] += alpha * (12.0 * r.normal() - l1[k]);
            l2[k] += alpha * (l1[k] - l2[k]);
            x.acc[k] += l2[k];
        }
    }
    let end_err = |p: &Params| {
        let est = estimate(&s, p, Method::Kalman).expect("estimate");
        // Worst |error| / (3 sd + 0.05) over samples and axes.
        let worst = est
            .iter()
            .flat_map(|e| (0..3).map(move |k| e.offset[k].abs() / (3.0 * e.offset_sd[k] + 0.05)))
            .fold(0.0, f64::max);
        let b = est.last().expect("last").offset;
        ((b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt(), worst)
    };
    let mut p = Params::default();
    p.offset.dynamic_sd_per_var_acc_only = 1.0;
    let mut old = p.clone();
    old.offset.dynamic_sd_per_var_acc_only = old.offset.dynamic_sd_per_var;
    let ((new_err, new_worst), (old_err, old_worst)) = (end_err(&p), end_err(&old));
    assert!(new_worst <= 1.0, "offset not honest: {new_worst}");
    assert!(
        new_err < 0.5 * old_err,
        "offset error {new_err} m/s^2 with 1, {old_err} with {} \
         (worst |error| / (3 sd + 0.05) {new_worst}, {old_worst})",
        old.offset.dynamic_sd_per_var
    );
    // With a gyro the shared setting applies: outputs bit for bit the same.
    add_gyro(&mut s, &up, [0.0; 3]);
    let a = estimate(&s, &p, Method::Kalman).expect("estimate");
    let b = estimate(&s, &old, Method::Kalman).expect("estimate");
    assert!(a
        .iter()
        .zip(&b)
        .all(|(x, y)| x.up == y.up && x.offset == y.offset && x.offset_sd == y.offset_sd));
}

/// The simulator's trunk lifting a crate every 2 s (seed 4242, no
/// tuning set has it), with a gyro: its rows (truth), the samples, and
/// the samples without the gyro.
fn fast_lifting() -> (Vec<incline_sim::SimRow>, Vec<Sample>, Vec<Sample>) {
    let cfg = incline_sim::SimConfig {
        pace: 2.0,
        seed: 4242,
        gyro: true,
        ..incline_sim::SimConfig::default()
    };
    let rows: Vec<_> = incline_sim::Simulation::new(&cfg)
        .expect("simulation")
        .collect();
    // The simulator's `Sample` is another build of this crate's: by field.
    let with_gyro: Vec<Sample> = rows
        .iter()
        .map(|r| Sample {
            t: r.sample.t,
            acc: r.sample.acc,
            gyr: r.sample.gyr,
        })
        .collect();
    let acc_only = with_gyro
        .iter()
        .map(|s| Sample { gyr: None, ..*s })
        .collect();
    (rows, with_gyro, acc_only)
}

/// Fast crate lifting (the simulator's trunk, 2 s per crate, no offset, a
/// seed no tuning used): the accelerometer-only up estimate follows part
/// of the free acceleration, so each window's `mean(u·y)` reads more than
/// g0 and, uncorrected, the offset along the trunk's axis is learnt ~0.3
/// m/s^2 too large. `offset.rate_bias_s2_acc_only` (default 0.007 s^2)
/// takes `k mean|h'|^2 / g0` off each window: the error is less than half
/// (measured 0.337 -> 0.147 m/s^2 with the centripetal term; 0.382 ->
/// 0.034 without it), the estimate stays honest, and a recording with a
/// gyro is not touched (its up estimate hardly leaks; `offset.rate_bias_s2`
/// is 0).
#[test]
fn the_leak_correction_keeps_the_offset_of_vigorous_lifting_unbiased() {
    let (rows, with_gyro, acc_only) = fast_lifting();
    let run = |s: &[Sample], p: &Params| {
        let est = estimate(s, p, Method::Kalman).expect("estimate");
        let worst = est
            .iter()
            .zip(&rows)
            .flat_map(|(e, r)| {
                (0..3)
                    .map(move |k| (e.offset[k] - r.offset[k]).abs() / (3.0 * e.offset_sd[k] + 0.05))
            })
            .fold(0.0, f64::max);
        (est, worst)
    };
    let p = Params::default();
    let mut off = p.clone();
    off.offset.rate_bias_s2_acc_only = 0.0;
    let ((new, new_worst), (old, old_worst)) = (run(&acc_only, &p), run(&acc_only, &off));
    let (bn, bo) = (
        new.last().expect("last").offset[0],
        old.last().expect("last").offset[0],
    );
    assert!(
        bo > 0.15,
        "uncorrected x offset {bo} m/s^2: the bias this corrects is not there"
    );
    assert!(
        bn.abs() < 0.5 * bo,
        "x offset {bn} m/s^2 corrected, {bo} uncorrected"
    );
    assert!(
        new_worst <= old_worst && new_worst < 1.0,
        "honesty {new_worst} vs {old_worst}"
    );
    // With a gyro the correction is off: bit for bit what it was.
    let (a, b) = (run(&with_gyro, &p).0, run(&with_gyro, &off).0);
    assert!(a
        .iter()
        .zip(&b)
        .all(|(x, y)| x.up == y.up && x.offset == y.offset));
}

/// Fast crate lifting again (trunk, 2 s per crate, seed 4242): the trunk
/// turns about the hips ~0.47 m below the sensor, and its centripetal
/// acceleration makes the accelerometer read less along the trunk than
/// gravity: without the centripetal term the causal estimate is inclined
/// too far on average. `acceleration.centripetal_lever_m` (default 0.5 m,
/// capped at `centripetal_max_mps2`) takes part of that lean out (measured:
/// mean error 7.57 -> 6.06 deg, rms 11.52 -> 10.03), the same worn upside
/// down; with a gyro the term is not used (bit for bit).
#[test]
fn the_centripetal_term_takes_some_lean_out_of_fast_lifting() {
    let (rows, with_gyro, acc_only) = fast_lifting();
    // (mean, rms) of the inclination error, deg.
    let score = |p: &Params| {
        let est = estimate(&acc_only, p, Method::Kalman).expect("estimate");
        let e: Vec<f64> = est
            .iter()
            .zip(&rows)
            .map(|(e, r)| e.incl_deg - r.up[0].clamp(-1.0, 1.0).acos().to_degrees())
            .collect();
        let n = e.len() as f64;
        (
            e.iter().sum::<f64>() / n,
            (e.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
        )
    };
    let p = Params::default();
    let mut off = p.clone();
    off.acceleration.centripetal_lever_m = 0.0;
    let ((mean, rms), (mean0, rms0)) = (score(&p), score(&off));
    assert!(
        mean0 > 2.0,
        "without the term the lean is {mean0} deg: not the case this tests"
    );
    assert!(
        mean.abs() < 0.9 * mean0,
        "mean error {mean} deg with the term, {mean0} without"
    );
    assert!(
        rms < 0.95 * rms0,
        "rms {rms} deg with the term, {rms0} without"
    );
    // Worn upside down (turned half a turn about z: x points to the feet),
    // the joint is the other way along x: the term follows (the mean of up
    // along x says how the sensor is worn) and gains as much.
    let flipped: Vec<Sample> = acc_only
        .iter()
        .map(|s| Sample {
            acc: [-s.acc[0], -s.acc[1], s.acc[2]],
            ..*s
        })
        .collect();
    let rms_of = |p: &Params| {
        let est = estimate(&flipped, p, Method::Kalman).expect("estimate");
        let e2: f64 = est
            .iter()
            .zip(&rows)
            .map(|(e, r)| (e.incl_deg - (-r.up[0]).clamp(-1.0, 1.0).acos().to_degrees()).powi(2))
            .sum();
        (e2 / est.len() as f64).sqrt()
    };
    let (frms, frms0) = (rms_of(&p), rms_of(&off));
    assert!(
        frms < 0.95 * frms0,
        "upside down: rms {frms} deg with the term, {frms0} without"
    );
    let a = estimate(&with_gyro, &p, Method::Kalman).expect("estimate");
    let b = estimate(&with_gyro, &off, Method::Kalman).expect("estimate");
    assert!(a
        .iter()
        .zip(&b)
        .all(|(x, y)| x.up == y.up && x.offset == y.offset));
    // A lever that is not a number is refused by name.
    let mut bad = Params::default();
    bad.acceleration.centripetal_lever_m = f64::NAN;
    let err = bad.validate().expect_err("NaN lever");
    assert_eq!(err.key, "acceleration.centripetal_lever_m");
}

/// A sensor turning about its z axis at a varying rate (the rate sampled
/// at its instants, as the simulator and an ideal gyro give it), with free
/// acceleration across gravity and noise: (samples, true up).
fn instant_rate_case(seed: u64) -> (Vec<Sample>, Vec<[f64; 3]>) {
    let n = 6000;
    let fs = 100.0;
    let angle = |t: f64| 0.5 - 1.5 * (1.3 * t).sin() + 0.4 * (3.1 * t).sin();
    let rate = |t: f64| -(-1.5 * 1.3 * (1.3 * t).cos() + 0.4 * 3.1 * (3.1 * t).cos());
    let mut r = Rng::new(seed);
    let mut s = Vec::with_capacity(n);
    let mut up = Vec::with_capacity(n);
    for i in 0..n {
        let t = i as f64 / fs;
        let a = angle(t);
        let u = [0.6 * a.cos(), 0.6 * a.sin(), 0.8];
        // Free acceleration across gravity (zero mean), 1.5 m/s^2.
        let e = [-(a.sin()), a.cos(), 0.0];
        let fa = 1.5 * (2.0 * std::f64::consts::PI * 0.7 * t).sin();
        let mut acc = [0.0; 3];
        for k in 0..3 {
            acc[k] = G0 * u[k] + fa * e[k] + 0.05 * r.normal();
        }
        s.push(Sample {
            t,
            acc,
            gyr: Some([
                0.002 * r.normal(),
                0.002 * r.normal(),
                rate(t) + 0.002 * r.normal(),
            ]),
        });
        up.push(u);
    }
    (s, up)
}

/// Rates sampled at their instants: the midpoint rule (`gyro.midpoint_rate`)
/// turns the strapdown frame by the interval's mean rate, where the
/// later sample's rate alone runs half a sample ahead; with it the
/// smoother's RTS pass (`smoother.gyro_rts`, gravity, drift and
/// acceleration states smoothed together in the strapdown frame) beats the
/// fusion of the forward and backward gravity.
#[test]
fn midpoint_rate_and_rts_smoother_on_instant_rates() {
    let (s, up) = instant_rate_case(77);
    let skip = 500;
    // `rts`: false the two-filter fusion alone, true the RTS pass alone.
    let run_w = |mid: bool, rts: bool, w: f64, m: Method| {
        let mut p = Params::default();
        p.gyro.midpoint_rate = mid;
        p.smoother.gyro_rts = rts;
        p.smoother.gyro_rts_weight = w;
        let est = estimate(&s, &p, m).expect("estimate");
        assert!(est.iter().all(all_finite));
        rms_incl_err(&est, &up, skip)
    };
    let run = |mid: bool, rts: bool, m: Method| run_w(mid, rts, 0.0, m);
    let k_end = run(false, false, Method::Kalman);
    let k_mid = run(true, false, Method::Kalman);
    let s_end = run(false, false, Method::Smoother);
    let s_mid = run(true, false, Method::Smoother);
    let s_rts = run(true, true, Method::Smoother);
    let s_rts_end = run(false, true, Method::Smoother);
    // The default: both, averaged.
    let s_mean = run_w(true, false, 0.5, Method::Smoother);
    let s_mean_end = run_w(false, false, 0.5, Method::Smoother);
    eprintln!("kalman end {k_end:.4} mid {k_mid:.4}; smoother end {s_end:.4} mid {s_mid:.4} rts+mid {s_rts:.4} rts+end {s_rts_end:.4} mean+mid {s_mean:.4} mean+end {s_mean_end:.4}");
    assert!(
        s_mean < s_mid && s_mean_end < s_end,
        "smoother: the mean of both {s_mean} / {s_mean_end} vs two-filter {s_mid} / {s_end}"
    );
    // Measured: kalman 0.239 -> 0.060, smoother 0.238 -> 0.049 -> 0.018.
    assert!(
        k_mid < 0.5 * k_end,
        "kalman: midpoint {k_mid} vs end {k_end}"
    );
    assert!(
        s_mid < 0.5 * s_end,
        "smoother: midpoint {s_mid} vs end {s_end}"
    );
    assert!(
        s_rts < 0.6 * s_mid,
        "smoother: rts {s_rts} vs two-filter {s_mid}"
    );
}

/// The RTS pass across a gap (the forward path restarts in a new strapdown
/// frame: the chain is cut there), unusable samples and a missing rate:
/// finite everywhere and as good as without them away from the gap.
#[test]
fn rts_smoother_across_a_gap_and_bad_samples() {
    let (mut s, up) = instant_rate_case(78);
    for v in s.iter_mut().skip(3000) {
        v.t += 5.0;
    }
    s[1000].acc = [f64::NAN; 3];
    s[1500].gyr = None;
    s[2000].acc = [1e9; 3];
    // Every acceleration model: 4 states (one zero at DC, the default, or
    // none) and 5 (two zeros).
    for zeros in 0..=2 {
        let mut p = Params::default();
        p.acceleration.zeros_at_dc = zeros;
        p.gyro.midpoint_rate = true;
        p.smoother.gyro_rts = true;
        let est = estimate(&s, &p, Method::Smoother).expect("estimate");
        assert!(est.iter().all(all_finite));
        let before = rms_incl_err(&est[..2900], &up[..2900], 500);
        let after = rms_incl_err(&est[3500..], &up[3500..], 0);
        // As good as the two-filter fusion or better (measured: 1 zero
        // 0.027 / 0.019 vs 0.059 / 0.048 deg, 2 zeros 0.035 / 0.026 vs
        // 0.233 / 0.214; no zero, where the model lets slow acceleration
        // pass for tilt, 0.340 / 0.049 vs 0.340 / 0.074).
        let mut q = p.clone();
        q.smoother.gyro_rts = false;
        q.smoother.gyro_rts_weight = 0.0;
        let e2 = estimate(&s, &q, Method::Smoother).expect("estimate");
        let before2 = rms_incl_err(&e2[..2900], &up[..2900], 500);
        let after2 = rms_incl_err(&e2[3500..], &up[3500..], 0);
        assert!(
            before < 1.02 * before2 && after < 1.02 * after2,
            "rts, {zeros} zeros at DC: {before} before, {after} after the gap \
             (two-filter {before2}, {after2})"
        );
        if zeros > 0 {
            assert!(
                before < 0.05 && after < 0.05,
                "rts, {zeros} zeros at DC: {before} before, {after} after the gap"
            );
        }
    }
}
