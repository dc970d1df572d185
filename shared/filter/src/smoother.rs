//! The offline smoother: the whole recording at hand (a day's `.cwa` file),
//! the natural match for the zero-phase baseline (ALGORITHM.md §8.6).
//!
//! Two-filter smoothing, in four passes of the causal filter:
//! 1. forward and 2. backward (time reversed) with offset estimation; their
//!    window estimates are fused in information form, the prior counted
//!    once, so directions no window revealed keep the prior's spread;
//! 3. forward and 4. backward again with the fused offset track held fixed,
//!    fusing at each sample the forward posterior gravity with the backward
//!    prediction (which has not seen that sample), weighted by their
//!    variances, and projecting the result back on the sphere |g| = g0.
//!
//! Memory: one gravity vector and variance per sample, plus one offset per
//! window.

use crate::math::{inv3, mat_vec, norm, scale, sub, M3, V3};
use crate::{flags, Estimate, EstimateError, Kalman, Params, Sample};

/// A sample seen backwards in time: t -> -t, rate of turn reversed.
fn reversed(s: &Sample) -> Sample {
    Sample {
        t: -s.t,
        acc: s.acc,
        gyr: s.gyr.map(|w| [-w[0], -w[1], -w[2]]),
    }
}

/// Offset estimates at window ends: (sample index, b, P).
type OffsetTrack = Vec<(usize, V3, M3)>;

fn offset_track(k: &mut Kalman, samples: &[Sample], backward: bool) -> OffsetTrack {
    let n = samples.len();
    let mut track = Vec::new();
    for j in 0..n {
        let (i, s) = if backward {
            (n - 1 - j, reversed(&samples[n - 1 - j]))
        } else {
            (j, samples[j])
        };
        let e = k.step(&s);
        if e.flags & flags::OFFSET_UPDATED != 0 {
            track.push((i, k.state().offset.b, k.state().offset.p));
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
    // Passes 1-2: the offset from both directions.
    let fwd = offset_track(&mut Kalman::new(params, fs)?, samples, false);
    let bwd = offset_track(&mut Kalman::new(params, fs)?, samples, true);
    let prior_var = params.offset.prior_sd_mps2.powi(2);
    let b0 = params.offset.initial_mps2;
    let prior_p: M3 = [
        [prior_var, 0.0, 0.0],
        [0.0, prior_var, 0.0],
        [0.0, 0.0, prior_var],
    ];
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
            fused.push(cache.unwrap_or((b0, [prior_var.sqrt(); 3])));
        }
        let _ = &mut bi;
    }
    // Passes 3-4: gravity with the fused offset held fixed.
    let mut fixed = params.clone();
    fixed.offset.estimate = false;
    let mut kf = Kalman::new(&fixed, fs)?;
    let mut fwd_g: Vec<(V3, f64, u32)> = Vec::with_capacity(n);
    for (i, s) in samples.iter().enumerate() {
        kf.set_offset(fused[i].0);
        let e = kf.step(s);
        let (h, v) = kf.gravity_posterior();
        fwd_g.push((h, v, e.flags));
    }
    let mut kb = Kalman::new(&fixed, fs)?;
    let g0 = params.gravity_mps2;
    let axis = params.reference_axis.index();
    let mut out = vec![
        Estimate {
            t: 0.0,
            incl_deg: 0.0,
            up: [0.0; 3],
            offset: [0.0; 3],
            offset_sd: [0.0; 3],
            free_acc: [0.0; 3],
            flags: 0,
        };
        n
    ];
    let mut prev_up = {
        let mut u = [0.0; 3];
        u[axis] = 1.0;
        u
    };
    for j in 0..n {
        let i = n - 1 - j;
        let s = &samples[i];
        kb.set_offset(fused[i].0);
        let eb = kb.step(&reversed(s));
        let (hb, vb) = kb.gravity_prior();
        let (hf, vf, fl) = fwd_g[i];
        let h = match (vf.is_finite(), vb.is_finite()) {
            (true, true) => {
                let w = vb / (vf + vb);
                [
                    w * hf[0] + (1.0 - w) * hb[0],
                    w * hf[1] + (1.0 - w) * hb[1],
                    w * hf[2] + (1.0 - w) * hb[2],
                ]
            }
            (true, false) => hf,
            (false, true) => hb,
            (false, false) => scale(eb.up, g0),
        };
        let nh = norm(h);
        let up = if nh > 1e-6 && nh.is_finite() {
            scale(h, 1.0 / nh)
        } else {
            prev_up
        };
        prev_up = up;
        let (b, sd) = fused[i];
        let usable = fl & flags::NOT_USED == 0;
        out[i] = Estimate {
            t: s.t,
            incl_deg: crate::math::incl_deg(up, axis),
            up,
            offset: b,
            offset_sd: sd,
            free_acc: if usable {
                sub(sub(s.acc, scale(up, g0)), b)
            } else {
                [0.0; 3]
            },
            flags: fl & !(flags::OFFSET_UPDATED | flags::QUASI_STATIC | flags::SETTLING),
        };
    }
    Ok(out)
}

/// Information-form fusion of two estimates that share one prior: the
/// prior is subtracted once. Returns the offset and its sd per axis.
fn fuse(f: &(V3, M3), b: &(V3, M3), b0: V3, prior_var: f64) -> (V3, V3) {
    let (Some(if_), Some(ib)) = (inv3(&f.1), inv3(&b.1)) else {
        return (f.0, [f.1[0][0].sqrt(), f.1[1][1].sqrt(), f.1[2][2].sqrt()]);
    };
    let ip = 1.0 / prior_var;
    let mut is = [[0.0; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            is[r][c] = if_[r][c] + ib[r][c];
        }
        // Subtract the prior once, but never below it (drift widens it).
        is[r][r] -= ip;
    }
    let Some(ps) = inv3(&is) else {
        return (f.0, [f.1[0][0].sqrt(), f.1[1][1].sqrt(), f.1[2][2].sqrt()]);
    };
    let yf = mat_vec(&if_, f.0);
    let yb = mat_vec(&ib, b.0);
    let mut y = [0.0; 3];
    for k in 0..3 {
        y[k] = yf[k] + yb[k] - ip * b0[k];
    }
    let bs = mat_vec(&ps, y);
    let sd = [
        ps[0][0].max(0.0).sqrt(),
        ps[1][1].max(0.0).sqrt(),
        ps[2][2].max(0.0).sqrt(),
    ];
    if bs.iter().chain(sd.iter()).all(|v| v.is_finite()) && (0..3).all(|k| ps[k][k] > 0.0) {
        (bs, sd)
    } else {
        (f.0, [f.1[0][0].sqrt(), f.1[1][1].sqrt(), f.1[2][2].sqrt()])
    }
}
