//! The paper's baseline (Sec. III, ALGORITHM.md §6): low-pass each axis
//! (4th-order Butterworth, 4 Hz by default), inclination from the direction
//! of the filtered vector. Zero-phase offline, causal for real time. The
//! offset is not estimated: it stays at its initial value, with the prior
//! standard deviation (what is known about it).

use crate::butter::Butterworth;
use crate::math::{incl_deg, is_finite3, is_plausible3, norm, scale, sub};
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
    let b = params.offset.initial_mps2;
    let mut flag = vec![0u32; samples.len()];
    let mut last = [0.0, 0.0, g0];
    if let Some(s) = samples
        .iter()
        .find(|s| is_finite3(s.acc) && is_plausible3(s.acc))
    {
        last = s.acc;
    }
    let mut ch: [Vec<f64>; 3] = Default::default();
    for (i, s) in samples.iter().enumerate() {
        let mut a = s.acc;
        if !is_finite3(a) || !is_plausible3(a) {
            flag[i] |= flags::NONFINITE;
            a = last;
        } else if let Some(sat) = params.saturation_mps2 {
            if a.iter().any(|v| v.abs() >= sat) {
                flag[i] |= flags::SATURATED;
            }
        }
        last = a;
        let a = sub(a, b);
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
    let mut prev_up = [1.0, 0.0, 0.0];
    let mut last_t = samples
        .iter()
        .map(|s| s.t)
        .find(|t| t.is_finite())
        .unwrap_or(0.0);
    Ok(samples
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let v = [f[0][i], f[1][i], f[2][i]];
            let n = norm(v);
            let up = if n > 1e-9 && n.is_finite() {
                scale(v, 1.0 / n)
            } else {
                prev_up
            };
            prev_up = up;
            // An unusable sample has no free acceleration to report (as in
            // the Kalman filter's output).
            let free_acc = if is_finite3(s.acc) && is_plausible3(s.acc) {
                sub(sub(s.acc, scale(up, g0)), b)
            } else {
                [0.0; 3]
            };
            if s.t.is_finite() {
                last_t = s.t;
            }
            Estimate {
                t: last_t,
                incl_deg: incl_deg(up, axis),
                up,
                offset: b,
                offset_sd: [sd; 3],
                free_acc,
                flags: flag[i],
            }
        })
        .collect())
}
