//! The offline smoother: the whole recording at hand (a day's `.cwa` file),
//! the natural match for the zero-phase baseline (ALGORITHM.md §8.6).
//!
//! Two-filter smoothing, in six passes of the causal filter, a linear
//! correction before the gravity passes and a final linear stage:
//! 1. forward and 2. backward (time reversed) with offset estimation, with
//!    the causal settings; their window estimates are fused in information
//!    form, the prior counted once, so directions no window revealed keep
//!    the prior's spread; then the vertical-leak stage (accelerometer only, `smoother.vertical_stage`):
//!    the norm of the offset-corrected specific force measures the vertical
//!    acceleration a_v = |y - b| - g0 to first order whatever the tilt, but
//!    the horizontal acceleration is what a smoother mistakes for tilt. When
//!    a segment bends the hip goes down and back together, so the horizontal
//!    part moves with a_v: a_h ~ kappa a_v, kappa per recording, found by
//!    regressing each axis, in the movement band (`vertical_band_*_hz`), on
//!    a_v and on its double integral (the vertical displacement, which
//!    stands in for the tilt that moves with it, so kappa takes only the
//!    part in phase with the acceleration). That part, shrunk
//!    (`vertical_shrink`), weighted by the spread like stage 7 (in full for
//!    a segment that tilts little, like the pelvis, whose error it is; not
//!    for one that bends far, like the trunk, whose acceleration is its own
//!    tangential r*alpha) and taken perpendicular to up, is removed from the
//!    samples the gravity passes (3-7) see; the offset track and the free
//!    acceleration output use the recorded samples. On the crate trials it
//!    took the pelvis from 0.63-0.71 to 0.42-0.66 of the zero-phase low-pass;
//!    the regression is the fragile part (its band matters; shrinkage and
//!    the gate keep a wrong kappa from doing much harm);
//! 3. forward and 4. backward again with the fused offset track held fixed
//!    and the smoother's own settings ([`crate::params::SmootherModel`]:
//!    harder smoothing than real time can afford), fusing at each sample the
//!    forward posterior `[h, h']` with the backward prediction (which has not
//!    seen that sample; its rate reversed) in information form, and
//!    projecting the result back on the sphere |g| = g0: the pilot;
//! 5. forward and 6. backward once more, with the noise scheduled from the
//!    pilot, two-sided: the power of the pilot's rate of up and of its
//!    residual acceleration, smoothed forward and backward, set the rate and
//!    acceleration variance of each sample, so the smoothing strength
//!    follows the motion intensity seen from both sides (both directions
//!    use the same schedule).
//! 7. the lever-arm stage (accelerometer only, `smoother.lever_stage`): the
//!    errors left are dominated by the segment's own tangential
//!    acceleration r*alpha, in phase with the tilt (apparent tilt
//!    (1 + r w^2 / g0) times the true one, r the distance from the pivot),
//!    which no noise model separates from gravity. Its exact inverse is the
//!    zero-phase gain 1 / (1 + (f/fc)^2) with fc = sqrt(g0 / r) / (2 pi): a
//!    first-order low-pass run forward and backward over the
//!    acceleration corrected by the fused offset track. The lever arm is not observable from
//!    the tilt alone, so it is chosen per recording from the spread of the
//!    inclination (sd of the 1 Hz first-order estimate): a segment that
//!    bends far (trunk, sd >= `lever_sd_hi_deg`) sits far from its pivot
//!    (fc `lever_cutoff_hi_hz`, r ~ 0.4 m) and the low-pass carries most of
//!    the blend (model weight `lever_weight_hi`); one that tilts little
//!    (pelvis, sd <= `lever_sd_lo_deg`) is close to the hip (fc
//!    `lever_cutoff_lo_hz`, r ~ 0.17 m) and the model smoother carries it
//!    (`lever_weight_lo`); linear in between. The unit vectors are blended
//!    and renormalised. The offset track is not touched.
//!
//! With a gyroscope the passes run the gyro-aided path and fuse gravity
//! alone (per-axis variance); the lever-arm stage is skipped (the gyro
//! separates rotation from acceleration already). With
//! `smoother.gyro_rts` (strapdown path) passes 3-4 are instead one forward
//! pass smoothed by Rauch-Tung-Striebel in its strapdown frame, where the
//! model is linear: gravity, its drift and the acceleration states
//! together, not the two gravity marginals (`gravity_rts`; memory: the
//! forward state, orientation and one gain matrix per sample). On
//! simulated rates it is the better smoother (crate_trunk_p3.5_gyro 0.316
//! -> 0.260 deg, 0.202 -> 0.063 with `gyro.midpoint_rate`), and on BROAD
//! it lowers the power of the free acceleration (truth-free) but not the
//! tilt error against the optical truth (tuning half 0.495 -> 0.504): its
//! estimate is coherent in the IMU's clock (error ~ 2.4 ms x the rate of
//! up on all five tuning trials), while the two-filter fusion's apparent
//! lag varies (0.8-2.6 ms), and the truth's clock is off by a sub-sample
//! amount; so it is not the default alone. By default
//! (`smoother.gyro_rts_weight` 0.5) both run and their up vectors are
//! averaged and renormalised: their errors are partly independent, and
//! the mean beats either on BROAD's tuning half (0.485 deg against 0.495
//! and 0.504) and on every held-out set (BROAD's other half 0.525 -> 0.498;
//! crate_trunk_p3.5_gyro 0.316 -> 0.271).
//!
//! Memory: one gravity vector, rate and covariance per sample, plus one
//! offset per window; with the RTS pass also its forward state,
//! orientation and one gain matrix (single precision) per sample.

use crate::kalman::{Joint, MS, NS};
use crate::math::{inv3, is_finite3, is_plausible3, m3_rows, mat_vec, M3, V3};
use crate::{flags, Estimate, EstimateError, Kalman, Params, Sample};

/// Sample `i` seen backwards in time: t -> -t, and the rate of turn of
/// the interval the backward step crosses, reversed. A gyro sample holds the
/// rotation of the interval that ends at it (the causal filter turns by
/// `w_i` from sample i-1 to i), so the backward step from i+1 to i turns by
/// `-w_{i+1}`; the last sample keeps its own. (Taking `-w_i` put the
/// backward pass one sample out: 1.4 deg at 400 deg/s on BROAD.)
fn reversed(samples: &[Sample], i: usize, midpoint: bool) -> Sample {
    let s = &samples[i];
    // With the midpoint rule the filter averages this sample's rate with
    // the one before it in reversed time (i + 1): the sample's own rate.
    let w = if midpoint {
        s.gyr
    } else {
        samples.get(i + 1).map_or(s.gyr, |n| n.gyr.or(s.gyr))
    };
    Sample {
        t: -s.t,
        acc: s.acc,
        gyr: s.gyr.and(w).map(|w| [-w[0], -w[1], -w[2]]),
    }
}

/// Whether the gyro path in use turns by the midpoint rule
/// (`gyro.midpoint_rate`, strapdown only).
fn midpoint(p: &Params) -> bool {
    p.gyro.midpoint_rate && p.gyro.method == crate::params::GyroMethod::Strapdown
}

/// The strapdown path's state per axis of its frame.
type AxisStates = [[f64; NS]; 3];

/// Offset estimates at window ends: (sample index, b, P).
type OffsetTrack = Vec<(usize, V3, M3)>;

fn offset_track(k: &mut Kalman, samples: &[Sample], backward: bool) -> OffsetTrack {
    let n = samples.len();
    let mut track = Vec::new();
    let mid = midpoint(k.params());
    for j in 0..n {
        let (i, s) = if backward {
            (n - 1 - j, reversed(samples, n - 1 - j, mid))
        } else {
            (j, samples[j])
        };
        let e = k.step_without_incl(&s);
        if e.flags & flags::OFFSET_UPDATED != 0 {
            track.push((i, k.state().offset.b, m3_rows(&k.state().offset.p)));
        }
    }
    track
}

/// Smoothed estimates for a whole recording.
pub fn smooth(
    samples: &[Sample],
    params: &Params,
    fs: f64,
) -> Result<Vec<Estimate>, EstimateError> {
    let n = samples.len();
    let original = samples;
    let sp = params.for_smoother();
    // Passes 1-2: the offset from both directions.
    // (with the causal settings: the smoother's harder smoothing leaves more
    // acceleration in the up estimate's errors, which biases the windows).
    let fwd = offset_track(&mut Kalman::new(params, fs)?, samples, false);
    let bwd = offset_track(&mut Kalman::new(params, fs)?, samples, true);
    let prior_var = params.offset.prior_sd_mps2.powi(2);
    let b0 = V3::from(params.offset.initial_mps2);
    let prior_p = M3::from_diagonal_element(prior_var);
    // Fused offset per sample: forward = last window ending at or before i;
    // backward = last (in reversed time) window ending at or after i.
    let mut fused: Vec<(V3, V3)> = Vec::with_capacity(n);
    {
        let mut fi = 0usize; // next forward window
        let mut bi = bwd.len(); // backward windows are in decreasing index
        let mut cur_f = (b0, prior_p);
        let mut cur_b = (b0, prior_p);
        // bwd[k] has index decreasing with k; the backward estimate valid at i
        // is the entry with the smallest index >= i... i.e. processed last
        // among those >= i.
        let mut cache: Option<(V3, V3)> = None;
        for i in 0..n {
            let mut changed = cache.is_none();
            while fi < fwd.len() && fwd[fi].0 <= i {
                cur_f = (fwd[fi].1, fwd[fi].2);
                fi += 1;
                changed = true;
            }
            // Backward: entries with index >= i; as i grows, entries drop out.
            while bi > 0 && bwd[bi - 1].0 < i {
                bi -= 1;
                changed = true;
            }
            let nb = if bi > 0 { Some(bi - 1) } else { None };
            let new_b = match nb {
                Some(k) => (bwd[k].1, bwd[k].2),
                None => (b0, prior_p),
            };
            if new_b != cur_b {
                cur_b = new_b;
                changed = true;
            }
            if changed {
                cache = Some(fuse(&cur_f, &cur_b, b0, prior_var));
            }
            fused.push(cache.unwrap_or((b0, V3::repeat(prior_var.sqrt()))));
        }
        let _ = &mut bi;
    }
    // The vertical-leak stage (accelerometer only): the gravity passes run
    // on the samples with the part of the acceleration that moves with the
    // vertical acceleration taken out.
    let accel_only = samples.iter().all(|s| s.gyr.is_none());
    let corrected;
    let samples = if sp.smoother.vertical_stage && n > 2 && accel_only {
        corrected = vertical_stage(samples, &sp, fs, &fused);
        &corrected[..]
    } else {
        samples
    };
    // With the strapdown gyro path the gravity passes run the causal
    // settings (the smoother's overrides are for the accelerometer-only
    // model) and are not scheduled: the gyro, not a noise schedule,
    // separates rotation from acceleration, and the two-sided fusion of
    // the two strapdown passes is the smoothing.
    let strapdown = !accel_only
        && params.gyro.enabled
        && params.gyro.method == crate::params::GyroMethod::Strapdown;
    // Passes 3-4: gravity with the fused offset held fixed (the pilot).
    let mut fixed = if strapdown {
        params.clone()
    } else {
        sp.clone()
    };
    fixed.offset.estimate = false;
    let w_rts = params.smoother.gyro_rts_weight;
    let (mut up, fl) = if strapdown && (params.smoother.gyro_rts || w_rts >= 1.0) {
        gravity_rts(samples, &fixed, fs, &fused)?
    } else if strapdown && w_rts > 0.0 {
        // Both smoothers, their up vectors averaged: their errors are
        // partly independent (the fusion's from the backward pass, the
        // RTS pass's from its one model of drift and acceleration).
        let (mut up, fl) = gravity_passes(samples, &fixed, fs, &fused, None)?;
        let (rts, _) = gravity_rts(samples, &fixed, fs, &fused)?;
        for (u, r) in up.iter_mut().zip(&rts) {
            let m = *u * (1.0 - w_rts) + r * w_rts;
            let norm = m.norm();
            if norm > 1e-9 && norm.is_finite() {
                *u = m / norm;
            }
        }
        (up, fl)
    } else {
        gravity_passes(samples, &fixed, fs, &fused, None)?
    };
    // Passes 5-6: again, with the noise scheduled from the pilot, two-sided.
    if sp.smoother.schedule && n > 2 && !strapdown {
        let sched = schedule(samples, &sp, fs, &fused, &up);
        up = gravity_passes(samples, &fixed, fs, &fused, Some(&sched))?.0;
    }
    let g0 = params.gravity_mps2;
    let axis = params.reference_axis.index();
    // Pass 7: the lever-arm stage (accelerometer only).
    if sp.smoother.lever_stage && n > 2 && accel_only {
        lever_stage(samples, &sp, fs, &fused, &mut up);
    }
    // Time: the sample's, or the last finite one before it.
    let mut last_t = original
        .iter()
        .map(|s| s.t)
        .find(|t| t.is_finite())
        .unwrap_or(0.0);
    let fl_t: Vec<f64> = original
        .iter()
        .map(|s| {
            if s.t.is_finite() {
                last_t = s.t;
            }
            last_t
        })
        .collect();
    Ok(original
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let (b, sd) = fused[i];
            let u = up[i];
            let usable = fl[i] & flags::NOT_USED == 0;
            Estimate {
                t: fl_t[i],
                incl_deg: crate::math::incl_deg(&u, axis),
                up: u.into(),
                offset: b.into(),
                offset_sd: sd.into(),
                free_acc: if usable {
                    (V3::from(s.acc) - u * g0 - b).into()
                } else {
                    [0.0; 3]
                },
                flags: fl[i] & !(flags::OFFSET_UPDATED | flags::QUASI_STATIC | flags::SETTLING),
            }
        })
        .collect())
}

/// A sample whose acceleration the filter uses (finite and plausible).
fn usable(s: &Sample) -> bool {
    let a = V3::from(s.acc);
    is_finite3(&a) && is_plausible3(&a)
}

/// Zero-phase first-order low-pass in place: forward then backward, each
/// `y += (1 - a) (x - y)` with `a = exp(-2 pi fc / fs)`, started at the end
/// values; the pair has the real, non-negative gain 1 / (1 + (f/fc)^2).
fn forward_backward_first_order(x: &mut [f64], fc: f64, fs: f64) {
    let a = (-2.0 * std::f64::consts::PI * fc / fs).exp();
    let Some(&first) = x.first() else { return };
    let mut m = first;
    for v in x.iter_mut() {
        m = a * m + (1.0 - a) * *v;
        *v = m;
    }
    let mut m = x[x.len() - 1];
    for v in x.iter_mut().rev() {
        m = a * m + (1.0 - a) * *v;
        *v = m;
    }
}

/// The direction of the first-order zero-phase low-pass of the
/// offset-corrected acceleration at `fc` Hz, per sample (non-finite or
/// implausible samples are held at the last good one).
fn first_order_up(samples: &[Sample], fused: &[(V3, V3)], fc: f64, fs: f64) -> Vec<V3> {
    let n = samples.len();
    let mut ch: [Vec<f64>; 3] = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    let mut last = samples
        .iter()
        .zip(fused)
        .find(|(s, _)| usable(s))
        .map(|(s, f)| V3::from(s.acc) - f.0)
        .unwrap_or(V3::x());
    for (i, s) in samples.iter().enumerate() {
        if usable(s) {
            let a = V3::from(s.acc) - fused[i].0;
            if is_finite3(&a) {
                last = a;
            }
        }
        for k in 0..3 {
            ch[k][i] = last[k];
        }
    }
    for c in ch.iter_mut() {
        forward_backward_first_order(c, fc, fs);
    }
    (0..n)
        .map(|i| V3::new(ch[0][i], ch[1][i], ch[2][i]))
        .collect()
}

/// Spread of the inclination (sd of the 1 Hz first-order zero-phase
/// estimate, deg) mapped to 0 (at and below `lever_sd_lo_deg`) .. 1 (at and
/// above `lever_sd_hi_deg`); `None` when it cannot be found.
fn spread_t(pilot: &[V3], p: &Params) -> Option<f64> {
    let sm = &p.smoother;
    let axis = p.reference_axis.index();
    let incl: Vec<f64> = pilot
        .iter()
        .filter(|u| is_finite3(u) && u.norm() > 1e-6)
        .map(|u| crate::math::incl_deg(&(u * (1.0 / u.norm())), axis))
        .collect();
    if incl.len() < 2 {
        return None;
    }
    let m = incl.iter().sum::<f64>() / incl.len() as f64;
    let sd = (incl.iter().map(|x| (x - m).powi(2)).sum::<f64>() / incl.len() as f64).sqrt();
    sd.is_finite().then(|| {
        ((sd - sm.lever_sd_lo_deg) / (sm.lever_sd_hi_deg - sm.lever_sd_lo_deg)).clamp(0.0, 1.0)
    })
}

/// Zero-phase high-pass: `x` minus its zero-phase (twice first-order) low-pass.
fn high_pass(x: &mut [f64], fc: f64, fs: f64) {
    let mut l = x.to_vec();
    forward_backward_first_order(&mut l, fc, fs);
    forward_backward_first_order(&mut l, fc, fs);
    for (v, l) in x.iter_mut().zip(&l) {
        *v -= l;
    }
}

/// The band of the vertical-leak regression: high-pass at `lo`, low-pass at `hi`.
fn band_pass(x: &mut [f64], lo: f64, hi: f64, fs: f64) {
    high_pass(x, lo, fs);
    forward_backward_first_order(x, hi, fs);
    forward_backward_first_order(x, hi, fs);
}

/// Integral over time with the mean taken out first and the drift high-passed
/// at `lo` after.
fn integrate(x: &[f64], lo: f64, fs: f64) -> Vec<f64> {
    let m = x.iter().sum::<f64>() / x.len().max(1) as f64;
    let mut acc = 0.0;
    let mut out: Vec<f64> = x
        .iter()
        .map(|v| {
            acc += (v - m) / fs;
            acc
        })
        .collect();
    high_pass(&mut out, lo, fs);
    out
}

/// The vertical-leak stage. The norm of the offset-corrected specific force
/// measures the vertical acceleration a_v = |y - b| - g0 (to first order,
/// whatever the tilt). When a segment bends, the hip moves down *and*
/// back together, so the horizontal acceleration that a smoother cannot tell
/// from tilt moves with a_v: a_h ~ kappa a_v, kappa per recording. In the
/// band where the movement lives, each axis is regressed on a_v and on its
/// double integral (the vertical displacement, which stands in for the tilt
/// that moves with it),
/// so kappa is the gain of the part in phase with the acceleration, not with
/// the displacement. That part, shrunk by `vertical_shrink`, weighted by the
/// spread (in full for a segment that tilts little, like the pelvis; not at
/// all for one that bends far, like the trunk, whose acceleration is its own
/// tangential r*alpha, left to the lever-arm stage) and projected
/// perpendicular to up (along up it does not tilt anything), is taken out of
/// every sample. Non-finite or implausible samples are left as they are.
fn vertical_stage(samples: &[Sample], p: &Params, fs: f64, fused: &[(V3, V3)]) -> Vec<Sample> {
    let sm = &p.smoother;
    let g0 = p.gravity_mps2;
    let n = samples.len();
    let pilot = first_order_up(samples, fused, 1.0, fs);
    let Some(t) = spread_t(&pilot, p) else {
        return samples.to_vec();
    };
    let w = sm.vertical_shrink * (1.0 - t);
    if w <= 0.0 {
        return samples.to_vec();
    }
    let ok = usable;
    // Offset-corrected specific force, held at the last good sample.
    let mut last = samples
        .iter()
        .zip(fused)
        .find(|(s, _)| ok(s))
        .map(|(s, f)| V3::from(s.acc) - f.0)
        .unwrap_or(V3::new(g0, 0.0, 0.0));
    let mut ch: [Vec<f64>; 3] = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    let mut av = vec![0.0; n];
    for (i, s) in samples.iter().enumerate() {
        if ok(s) {
            let a = V3::from(s.acc) - fused[i].0;
            if is_finite3(&a) {
                last = a;
            }
        }
        for k in 0..3 {
            ch[k][i] = last[k];
        }
        av[i] = last.norm() - g0;
    }
    // a_v at the baseline's bandwidth (the noise above it is no movement).
    forward_backward_first_order(&mut av, 4.0, fs);
    forward_backward_first_order(&mut av, 4.0, fs);
    let (lo, hi) = (sm.vertical_band_lo_hz, sm.vertical_band_hi_hz);
    let z = integrate(&integrate(&av, lo, fs), lo, fs);
    let mut zb = z;
    band_pass(&mut zb, lo, hi, fs);
    let mut wb = av.clone();
    band_pass(&mut wb, lo, hi, fs);
    let zz: f64 = zb.iter().map(|v| v * v).sum();
    let ww: f64 = wb.iter().map(|v| v * v).sum();
    let zw: f64 = zb.iter().zip(&wb).map(|(a, b)| a * b).sum();
    let det = zz * ww - zw * zw;
    if !(det > 1e-12 * zz * ww && det.is_finite()) {
        return samples.to_vec();
    }
    let mut kappa = V3::zeros();
    for k in 0..3 {
        let y = &mut ch[k];
        band_pass(y, lo, hi, fs);
        let zy: f64 = zb.iter().zip(y.iter()).map(|(a, b)| a * b).sum();
        let wy: f64 = wb.iter().zip(y.iter()).map(|(a, b)| a * b).sum();
        kappa[k] = w * (zz * wy - zw * zy) / det;
    }
    if !is_finite3(&kappa) {
        return samples.to_vec();
    }
    samples
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let u = pilot[i];
            let nu = u.norm();
            if !(ok(s) && nu > 1e-6 && nu.is_finite()) {
                return *s;
            }
            let u = u * (1.0 / nu);
            let c = kappa * av[i];
            let c = c - u * c.dot(&u);
            let acc = V3::from(s.acc) - c;
            Sample {
                acc: if is_finite3(&acc) { acc.into() } else { s.acc },
                ..*s
            }
        })
        .collect()
}

/// The lever-arm stage: the segment's own tangential acceleration r*alpha is
/// in phase with the tilt and makes the apparent tilt (1 + r w^2 / g0) times
/// the true one, for a lever arm r from the pivot; its exact inverse is the
/// zero-phase gain 1 / (1 + (w/w0)^2), w0 = sqrt(g0 / r), i.e. a
/// first-order low-pass run forward and backward at fc = w0 / (2 pi). The
/// lever arm is chosen from the recording's inclination spread (a segment
/// that bends far, like the trunk, sits far from its pivot; a pelvis sensor
/// tilts little and is close to the hip), and so is the weight of the model
/// smoother in the blend of unit vectors.
fn lever_stage(samples: &[Sample], p: &Params, fs: f64, fused: &[(V3, V3)], up: &mut [V3]) {
    let sm = &p.smoother;
    let axis = p.reference_axis.index();
    // The spread, from the 1 Hz first-order zero-phase estimate.
    let pilot = first_order_up(samples, fused, 1.0, fs);
    let incl: Vec<f64> = pilot
        .iter()
        .filter(|u| is_finite3(u) && u.norm() > 1e-6)
        .map(|u| crate::math::incl_deg(&(u * (1.0 / u.norm())), axis))
        .collect();
    if incl.len() < 2 {
        return;
    }
    let m = incl.iter().sum::<f64>() / incl.len() as f64;
    let sd = (incl.iter().map(|x| (x - m).powi(2)).sum::<f64>() / incl.len() as f64).sqrt();
    if !sd.is_finite() {
        return;
    }
    let t = ((sd - sm.lever_sd_lo_deg) / (sm.lever_sd_hi_deg - sm.lever_sd_lo_deg)).clamp(0.0, 1.0);
    let fc = sm.lever_cutoff_lo_hz + t * (sm.lever_cutoff_hi_hz - sm.lever_cutoff_lo_hz);
    let w = sm.lever_weight_lo + t * (sm.lever_weight_hi - sm.lever_weight_lo);
    let lp = first_order_up(samples, fused, fc, fs);
    for (u, l) in up.iter_mut().zip(&lp) {
        let nl = l.norm();
        if !(nl > 1e-6 && nl.is_finite()) {
            continue;
        }
        let b = V3::from_fn(|k, _| w * u[k] + (1.0 - w) * l[k] / nl);
        let nb = b.norm();
        if nb > 1e-6 && nb.is_finite() {
            *u = b * (1.0 / nb);
        }
    }
}

/// Per-sample noise for the final passes: (acceleration variance, rate
/// variance of h'), both per axis, from the pilot's up track, smoothed
/// forward and backward so that both directions see the same schedule.
fn schedule(
    samples: &[Sample],
    p: &Params,
    fs: f64,
    fused: &[(V3, V3)],
    up: &[V3],
) -> Vec<(f64, f64)> {
    let n = samples.len();
    let g0 = p.gravity_mps2;
    let sm = &p.smoother;
    let mut acc = vec![0.0; n];
    let mut rate = vec![0.0; n];
    let mut last_a = 0.0;
    for i in 0..n {
        if usable(&samples[i]) {
            let a = V3::from(samples[i].acc) - fused[i].0 - up[i] * g0;
            last_a = a.dot(&a) / 3.0;
        }
        acc[i] = last_a;
        let (lo, hi) = (i.saturating_sub(1), (i + 1).min(n - 1));
        let d = up[hi] - up[lo];
        let span = (hi - lo).max(1) as f64 / fs;
        rate[i] = g0 * g0 * d.dot(&d) / (span * span) / 3.0;
    }
    let alpha = 1.0 - (-1.0 / (fs * sm.schedule_tau_s)).exp();
    for x in [&mut acc, &mut rate] {
        let mut m = x[0];
        for v in x.iter_mut() {
            m += alpha * (*v - m);
            *v = m;
        }
        let mut m = x[n - 1];
        for v in x.iter_mut().rev() {
            m += alpha * (*v - m);
            *v = m;
        }
    }
    let a = &p.acceleration;
    let (vmin, vmax) = (a.sd_min_mps2.powi(2), a.sd_max_mps2.powi(2));
    let rfloor = (g0 * sm.schedule_rate_floor_radps).powi(2);
    acc.iter()
        .zip(&rate)
        .map(|(&va, &vr)| {
            // A gain of 0 leaves that noise to the causal estimate (0 = none).
            let va = if sm.schedule_acc_gain > 0.0 {
                (sm.schedule_acc_gain * va).clamp(vmin, vmax)
            } else {
                0.0
            };
            let vr = if sm.schedule_rate_gain > 0.0 {
                (sm.schedule_rate_gain * vr).max(rfloor)
            } else {
                0.0
            };
            (
                if va.is_finite() { va } else { vmax },
                if vr.is_finite() { vr } else { rfloor },
            )
        })
        .collect()
}

/// The forward pass and the backward pass over gravity with the offset track
/// held fixed, fused per sample: the forward posterior with the backward
/// prediction (which has not seen that sample), weighted by their variances,
/// projected back on the sphere. Returns the up vector and the forward
/// flags per sample.
fn gravity_passes(
    samples: &[Sample],
    fixed: &Params,
    fs: f64,
    fused: &[(V3, V3)],
    sched: Option<&[(f64, f64)]>,
) -> Result<(Vec<V3>, Vec<u32>), EstimateError> {
    let n = samples.len();
    let mut kf = Kalman::new(fixed, fs)?;
    let joint = fixed.smoother.joint_fusion;
    let mut fwd_g: Vec<(V3, f64)> = Vec::with_capacity(n);
    let mut fwd_j: Vec<Option<Joint>> = Vec::with_capacity(if joint { n } else { 0 });
    let mut fl = Vec::with_capacity(n);
    for (i, s) in samples.iter().enumerate() {
        kf.set_offset_with_sd(fused[i].0, fused[i].1);
        if let Some(sc) = sched {
            kf.set_schedule(sc[i].0, sc[i].1);
        }
        let e = kf.step_without_incl(s);
        let (h, v) = kf.gravity_posterior();
        fwd_g.push((h, v));
        if joint {
            fwd_j.push(kf.joint_posterior());
        }
        fl.push(e.flags);
    }
    let mut kb = Kalman::new(fixed, fs)?;
    kb.record_priors();
    // The backward pass starts with the gyro bias the forward pass ended
    // with (reversed time sees the rate, and so the bias, negated).
    if let Some(b) = kf.gyro_bias() {
        kb.seed_gyro_bias(-b);
    }
    let g0 = fixed.gravity_mps2;
    let axis = fixed.reference_axis.index();
    let mut out = vec![V3::zeros(); n];
    let mut prev_up = {
        let mut u = V3::zeros();
        u[axis] = 1.0;
        u
    };
    let mid = midpoint(fixed);
    for j in 0..n {
        let i = n - 1 - j;
        kb.set_offset_with_sd(fused[i].0, fused[i].1);
        if let Some(sc) = sched {
            // The backward step into sample i predicts across the interval
            // (i, i+1]: use that interval's schedule.
            let k = (i + 1).min(n - 1);
            kb.set_schedule(sc[k].0, sc[k].1);
        }
        let eb = kb.step_without_incl(&reversed(samples, i, mid));
        let (hb, vb) = kb.gravity_prior();
        let (hf, vf) = fwd_g[i];
        let fused_joint = if joint {
            match (fwd_j[i], kb.joint_prior()) {
                (Some(f), Some(b)) => fuse_joint(&f, &b),
                _ => None,
            }
        } else {
            None
        };
        let h = if let Some(h) = fused_joint {
            h
        } else {
            match (vf.is_finite(), vb.is_finite()) {
                (true, true) => {
                    let w = vb / (vf + vb);
                    V3::from_fn(|k, _| w * hf[k] + (1.0 - w) * hb[k])
                }
                (true, false) => hf,
                (false, true) => hb,
                (false, false) => V3::from(eb.up) * g0,
            }
        };
        let nh = h.norm();
        let up = if nh > 1e-6 && nh.is_finite() {
            h * (1.0 / nh)
        } else {
            prev_up
        };
        prev_up = up;
        out[i] = up;
    }
    Ok((out, fl))
}

/// Inverse of the leading `n` x `n` block of `a` (Gauss-Jordan with partial
/// pivoting; the rest zero); `None` when that block is singular.
fn inv_block(a: &MS, n: usize) -> Option<MS> {
    let mut m = *a;
    let mut inv = [[0.0; NS]; NS];
    for (i, row) in inv.iter_mut().enumerate().take(n) {
        row[i] = 1.0;
    }
    for col in 0..n {
        let piv = (col..n).max_by(|&r, &s| m[r][col].abs().total_cmp(&m[s][col].abs()))?;
        let d = m[piv][col];
        if !(d.abs() > 1e-300 && d.is_finite()) {
            return None;
        }
        m.swap(col, piv);
        inv.swap(col, piv);
        let r = 1.0 / d;
        for j in 0..n {
            m[col][j] *= r;
            inv[col][j] *= r;
        }
        for row in 0..n {
            if row != col {
                let k = m[row][col];
                if k != 0.0 {
                    for j in 0..n {
                        m[row][j] -= k * m[col][j];
                        inv[row][j] -= k * inv[col][j];
                    }
                }
            }
        }
    }
    inv.iter().flatten().all(|v| v.is_finite()).then_some(inv)
}

/// The RTS gain of one step, `G = P_{t|t} F^T P_{t+1|t}^-1` (leading `n`
/// states); `None` when the prediction's covariance is singular.
fn rts_gain(p_post: &MS, f: &MS, p_pred: &MS, n: usize) -> Option<MS> {
    let pi = inv_block(p_pred, n)?;
    let mut c = [[0.0; NS]; NS];
    for i in 0..n {
        for j in 0..n {
            c[i][j] = (0..n).map(|k| p_post[i][k] * f[j][k]).sum();
        }
    }
    let mut g = [[0.0; NS]; NS];
    for i in 0..n {
        for j in 0..n {
            g[i][j] = (0..n).map(|k| c[i][k] * pi[k][j]).sum();
        }
    }
    Some(g)
}

/// The strapdown path's gravity smoothed by Rauch-Tung-Striebel over the
/// forward pass: in the strapdown frame of the forward pass the model is
/// linear per axis (gravity, its drift by the bias error, the acceleration
/// process; one shared covariance), so the backward recursion
/// `x_{t|n} = x_{t|t} + G_t (x_{t+1|n} - F x_{t|t})` is the optimal
/// smoother of that model, its gravity and drift states together (the
/// drift the forward pass saw late, as its bias estimate converged, is
/// carried back to the start of the record), where the two-filter fusion
/// combines only the two gravity marginals. The smoothed gravity is turned
/// into the sensor frame with the forward orientation of its sample. A
/// (re)start of the forward path breaks the chain. Returns the up vector
/// and the forward flags per sample.
fn gravity_rts(
    samples: &[Sample],
    fixed: &Params,
    fs: f64,
    fused: &[(V3, V3)],
) -> Result<(Vec<V3>, Vec<u32>), EstimateError> {
    let n = samples.len();
    let mut kf = Kalman::new(fixed, fs)?;
    kf.record_priors();
    let Some((f, ns)) = kf.strapdown_transition() else {
        return gravity_passes(samples, fixed, fs, fused, None);
    };
    // Per sample: the forward posterior (state per axis of I, orientation)
    // and the gain linking it to the next sample.
    let mut post: Vec<Option<(AxisStates, [f64; 4])>> = Vec::with_capacity(n);
    // The gains in single precision: 100 bytes a sample instead of 200 (the
    // corrections they scale are small: on the ten BROAD trials the up
    // vector moved by at most 5.5e-6 deg against double-precision gains).
    let mut gain: Vec<Option<[[f32; NS]; NS]>> = Vec::with_capacity(n);
    let mut out = Vec::with_capacity(n);
    let mut fl = Vec::with_capacity(n);
    let mut prev_p: Option<MS> = None;
    for (i, s) in samples.iter().enumerate() {
        kf.set_offset_with_sd(fused[i].0, fused[i].1);
        let e = kf.step_without_incl(s);
        fl.push(e.flags);
        out.push(V3::from(e.up));
        if i > 0 {
            gain.push(match (&prev_p, kf.strapdown_prior()) {
                (Some(pp), Some((_, pred))) => {
                    rts_gain(pp, &f, pred, ns).map(|g| g.map(|row| row.map(|v| v as f32)))
                }
                _ => None,
            });
        }
        let st = kf.state();
        match st.strapdown.as_ref().filter(|_| st.initialised) {
            Some(g) => {
                post.push(Some((g.x, g.q)));
                prev_p = Some(g.p);
            }
            None => {
                post.push(None);
                prev_p = None;
            }
        }
    }
    let mut next: Option<AxisStates> = None;
    for i in (0..n).rev() {
        let Some((x, q)) = post[i] else {
            next = None;
            continue;
        };
        let mut xs = x;
        if let (Some(xn), Some(Some(g))) = (next, gain.get(i)) {
            for ax in 0..3 {
                let mut d = [0.0; NS];
                for (r, dr) in d.iter_mut().enumerate().take(ns) {
                    let pred: f64 = (0..ns).map(|k| f[r][k] * x[ax][k]).sum();
                    *dr = xn[ax][r] - pred;
                }
                for r in 0..ns {
                    xs[ax][r] += (0..ns).map(|k| f64::from(g[r][k]) * d[k]).sum::<f64>();
                }
            }
        }
        if xs.iter().flatten().all(|v| v.is_finite()) {
            let h = crate::strapdown::to_sensor(q, &V3::new(xs[0][0], xs[1][0], xs[2][0]));
            let nh = h.norm();
            if nh > 1e-6 && nh.is_finite() {
                out[i] = h * (1.0 / nh);
            }
            next = Some(xs);
        } else {
            next = None;
        }
    }
    Ok((out, fl))
}

/// Fuse forward `[h, h']` with the backward prediction (time reversed, so
/// its rate has the other sign), per axis, in information form with the
/// shared 2x2 covariances. `None` when a covariance is not positive.
fn fuse_joint(f: &Joint, b: &Joint) -> Option<V3> {
    let inv2 = |p: [f64; 3]| -> Option<[f64; 3]> {
        let det = p[0] * p[2] - p[1] * p[1];
        (det > 0.0 && det.is_finite()).then(|| [p[2] / det, -p[1] / det, p[0] / det])
    };
    // Backward rate reversed: cov(h, -h') = -cov(h, h').
    let fi = inv2(f.p)?;
    let bi = inv2([b.p[0], -b.p[1], b.p[2]])?;
    let s = [fi[0] + bi[0], fi[1] + bi[1], fi[2] + bi[2]];
    let ps = inv2(s)?;
    let mut h = V3::zeros();
    for k in 0..3 {
        let (xf0, xf1) = (f.h[k], f.hd[k]);
        let (xb0, xb1) = (b.h[k], -b.hd[k]);
        let y0 = fi[0] * xf0 + fi[1] * xf1 + bi[0] * xb0 + bi[1] * xb1;
        let y1 = fi[1] * xf0 + fi[2] * xf1 + bi[1] * xb0 + bi[2] * xb1;
        h[k] = ps[0] * y0 + ps[1] * y1;
    }
    h.iter().all(|v| v.is_finite()).then_some(h)
}

/// Information-form fusion of two estimates that share one prior: the
/// prior is subtracted once. Returns the offset and its sd per axis.
fn fuse(f: &(V3, M3), b: &(V3, M3), b0: V3, prior_var: f64) -> (V3, V3) {
    let forward_only = || (f.0, f.1.diagonal().map(f64::sqrt));
    let (Some(if_), Some(ib)) = (inv3(&f.1), inv3(&b.1)) else {
        return forward_only();
    };
    let ip = 1.0 / prior_var;
    // Subtract the prior once, but never below it (drift widens it).
    let is = if_ + ib - M3::from_diagonal_element(ip);
    let Some(ps) = inv3(&is) else {
        return forward_only();
    };
    let yf = mat_vec(&if_, &f.0);
    let yb = mat_vec(&ib, &b.0);
    let y = V3::from_fn(|k, _| yf[k] + yb[k] - ip * b0[k]);
    let bs = mat_vec(&ps, &y);
    let sd = ps.diagonal().map(|v| v.max(0.0).sqrt());
    if bs.iter().chain(sd.iter()).all(|v| v.is_finite()) && (0..3).all(|k| ps[(k, k)] > 0.0) {
        (bs, sd)
    } else {
        forward_only()
    }
}

#[cfg(test)]
mod lever_tests {
    use super::forward_backward_first_order;

    #[test]
    fn first_order_pair_keeps_dc_and_matches_its_gain() {
        let fs = 100.0;
        let mut c = vec![3.5; 500];
        forward_backward_first_order(&mut c, 0.8, fs);
        assert!(c.iter().all(|v| (v - 3.5).abs() < 1e-12));
        // A sinusoid at fc comes out at half amplitude (gain 1/(1+1)).
        let (fc, n) = (0.8, 20_000);
        let x: Vec<f64> = (0..n)
            .map(|i| (2.0 * std::f64::consts::PI * fc * i as f64 / fs).sin())
            .collect();
        let mut y = x.clone();
        forward_backward_first_order(&mut y, fc, fs);
        let mid = n / 4..3 * n / 4;
        let g =
            mid.clone().map(|i| x[i] * y[i]).sum::<f64>() / mid.map(|i| x[i] * x[i]).sum::<f64>();
        assert!((g - 0.5).abs() < 0.01, "gain {g}");
    }

    #[test]
    fn lever_settings_are_validated() {
        let mut p = crate::Params::default();
        p.smoother.lever_weight_lo = 1.5;
        assert!(p.validate().is_err());
        let mut p = crate::Params::default();
        p.smoother.lever_sd_hi_deg = p.smoother.lever_sd_lo_deg;
        assert!(p.validate().is_err());
        assert!(crate::Params::default().validate().is_ok());
    }
}
