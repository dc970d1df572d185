//! The paper's baseline (Sec. III, ALGORITHM.md §6): low-pass each axis
//! (4th-order Butterworth, 4 Hz by default), inclination from the direction
//! of the filtered vector. Zero-phase offline, causal for real time. The
//! offset is not estimated: it stays at its initial value, with the prior
//! standard deviation (what is known about it).

use crate::butter::Butterworth;
use crate::math::{incl_deg, is_finite3, is_plausible3, V3};
use crate::{flags, Estimate, EstimateError, Params, Sample};

/// Low-pass estimates for a whole recording. Non-finite samples are
/// replaced by the last finite one before filtering, and flagged.
pub fn lowpass(
    samples: &[Sample],
    params: &Params,
    fs: f64,
    zero_phase: bool,
) -> Result<Vec<Estimate>, EstimateError> {
    let bw =
        Butterworth::lowpass(params.lowpass_order, params.lowpass_cutoff_hz, fs).map_err(|e| {
            EstimateError::Params(crate::ParamsError {
                key: "lowpass_cutoff_hz",
                value: params.lowpass_cutoff_hz.to_string(),
                why: if matches!(e, crate::butter::DesignError::BadOrder(_)) {
                    "the order is not supported"
                } else {
                    "must be below half the sample rate"
                },
            })
        })?;
    let g0 = params.gravity_mps2;
    let b = V3::from(params.offset.initial_mps2);
    let usable = |a: &V3| is_finite3(a) && is_plausible3(a);
    let mut flag = vec![0u32; samples.len()];
    let mut last = V3::new(0.0, 0.0, g0);
    if let Some(s) = samples.iter().find(|s| usable(&V3::from(s.acc))) {
        last = V3::from(s.acc);
    }
    let mut ch: [Vec<f64>; 3] = Default::default();
    for (i, s) in samples.iter().enumerate() {
        let mut a = V3::from(s.acc);
        if !usable(&a) {
            flag[i] |= flags::NONFINITE;
            a = last;
        } else if let Some(sat) = params.saturation_mps2 {
            if a.iter().any(|v| v.abs() >= sat) {
                flag[i] |= flags::SATURATED;
            }
        }
        last = a;
        let a = a - b;
        for k in 0..3 {
            ch[k].push(a[k]);
        }
    }
    let pad = (3.0 * fs / params.lowpass_cutoff_hz).ceil() as usize;
    let f: Vec<Vec<f64>> = ch
        .iter()
        .map(|c| {
            if zero_phase {
                bw.filtfilt(c, pad)
            } else {
                bw.filter(c)
            }
        })
        .collect();
    let axis = params.reference_axis.index();
    let sd = params.offset.prior_sd_mps2;
    let mut prev_up = V3::x();
    let mut last_t = samples
        .iter()
        .map(|s| s.t)
        .find(|t| t.is_finite())
        .unwrap_or(0.0);
    Ok(samples
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let v = V3::new(f[0][i], f[1][i], f[2][i]);
            let n = v.norm();
            let up = if n > 1e-9 && n.is_finite() {
                v * (1.0 / n)
            } else {
                prev_up
            };
            prev_up = up;
            // An unusable sample has no free acceleration to report (as in
            // the Kalman filter's output).
            let acc = V3::from(s.acc);
            let free_acc = if usable(&acc) {
                acc - up * g0 - b
            } else {
                V3::zeros()
            };
            if s.t.is_finite() {
                last_t = s.t;
            }
            Estimate {
                t: last_t,
                incl_deg: incl_deg(&up, axis),
                up: up.into(),
                offset: b.into(),
                offset_sd: [sd; 3],
                free_acc: free_acc.into(),
                flags: flag[i],
            }
        })
        .collect())
}
