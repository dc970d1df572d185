//! Estimates for a recording of any length, in memory that does not grow
//! with it: the causal methods (kalman, gyro-aided, lowpass-causal) sample
//! by sample, the offline ones (smoother, zero-phase lowpass) in bounded
//! blocks with overlap.
//!
//! Blocks: the output is cut into blocks of [`Blocks::block`] samples; each
//! is estimated from its samples plus [`Blocks::overlap`] samples on either
//! side (the offline methods look both ways), and only its own estimates
//! are kept. A recording of at most `block + overlap` samples is one run of
//! [`crate::estimate`] over the whole of it: exactly its output. The last
//! block takes the rest (up to `block + overlap` samples), so no block is
//! shorter than the overlap. What a block cannot see: the smoother's
//! per-recording choices (the vertical-leak gain, the lever arm from the
//! inclination's spread, the offset windows of both directions) are made
//! per block, and its offset starts from the prior in each block.

use std::collections::VecDeque;

use crate::butter::Butterworth;
use crate::math::{incl_deg, is_finite3, is_plausible3, V3};
use crate::{flags, Estimate, EstimateError, Kalman, Method, Params, Sample};

/// Block layout of an offline run, in samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Blocks {
    /// Estimates kept per block.
    pub block: usize,
    /// Context on each side of a block.
    pub overlap: usize,
}

impl Blocks {
    /// Blocks of `block_s` seconds with `overlap_s` seconds of context at
    /// `fs` Hz (at least one sample each).
    pub fn from_seconds(block_s: f64, overlap_s: f64, fs: f64) -> Self {
        let n = |s: f64| (s * fs).round().clamp(1.0, 1e15) as usize;
        Self {
            block: n(block_s),
            overlap: n(overlap_s),
        }
    }
}

/// Default block length of an offline run, s (3 h) ...
pub const BLOCK_S: f64 = 3.0 * 3600.0;
/// ... and at most this many samples (the smoother holds about 370 bytes
/// per sample, ~445 with a gyro, where it runs two smoothers: a block of
/// 10^6 with its overlap stays under 512 MB; measured 472 MB with a gyro).
pub const MAX_BLOCK_SAMPLES: usize = 1_000_000;
/// Default context on each side of a block, s (10 min).
pub const OVERLAP_S: f64 = 600.0;

impl Blocks {
    /// The default layout at `fs` Hz: [`BLOCK_S`] (at most
    /// [`MAX_BLOCK_SAMPLES`]) with [`OVERLAP_S`] on each side.
    pub fn default_at(fs: f64) -> Self {
        let mut b = Self::from_seconds(BLOCK_S, OVERLAP_S, fs);
        b.block = b.block.min(MAX_BLOCK_SAMPLES);
        b.overlap = b.overlap.min(b.block);
        b
    }
}

/// Leading samples held at most while lowpass-causal looks for the first
/// usable sample (what it starts from).
const MAX_LEAD: usize = 1 << 20;

/// Runs `method` over the samples `next` hands out (`Ok(None)` at the end),
/// giving every estimate to `emit` in order. Causal methods use constant
/// memory; offline ones hold one block and its overlap. `fs` is the
/// nominal rate (see [`crate::nominal_rate_hz`]).
pub fn run<E: From<EstimateError>>(
    next: &mut dyn FnMut() -> Result<Option<Sample>, E>,
    params: &Params,
    method: Method,
    fs: f64,
    blocks: Blocks,
    emit: &mut dyn FnMut(&Estimate) -> Result<(), E>,
) -> Result<(), E> {
    params.validate().map_err(EstimateError::from)?;
    let mut p = params.clone();
    p.sample_rate_hz = Some(fs);
    match method {
        Method::Kalman => {
            let mut k = Kalman::new(&p, fs).map_err(EstimateError::from)?;
            while let Some(s) = next()? {
                emit(&k.step(&s))?;
            }
            Ok(())
        }
        Method::LowpassCausal => lowpass_causal(next, &p, fs, emit),
        Method::Smoother | Method::Lowpass => blocked(next, &p, method, blocks, emit),
    }
}

fn blocked<E: From<EstimateError>>(
    next: &mut dyn FnMut() -> Result<Option<Sample>, E>,
    p: &Params,
    method: Method,
    b: Blocks,
    emit: &mut dyn FnMut(&Estimate) -> Result<(), E>,
) -> Result<(), E> {
    let block = b.block.max(1);
    let overlap = b.overlap;
    // buf holds input samples from index `start`; the next output index is `s`.
    let mut buf: Vec<Sample> = Vec::new();
    let mut start = 0usize;
    let mut s = 0usize;
    let mut eof = false;
    loop {
        // Fill until the block's right context is there (or the end).
        let want = s + block + overlap;
        while !eof && start + buf.len() < want + 1 {
            match next()? {
                Some(x) => buf.push(x),
                None => eof = true,
            }
        }
        let end_in = start + buf.len();
        if s >= end_in {
            return Ok(());
        }
        // The rest fits one block (with its context): the last run.
        let last = eof && end_in - s <= block + overlap;
        let (out_end, in_end) = if last {
            (end_in, end_in)
        } else {
            (s + block, want.min(end_in))
        };
        let in_start = s.saturating_sub(overlap).max(start);
        let seg = &buf[in_start - start..in_end - start];
        let est = crate::estimate(seg, p, method)?;
        for e in &est[s - in_start..out_end - in_start] {
            emit(e)?;
        }
        drop(est);
        s = out_end;
        if last {
            return Ok(());
        }
        // Keep the next block's left context.
        let keep_from = s.saturating_sub(overlap).max(start);
        buf.drain(..keep_from - start);
        start = keep_from;
    }
}

/// The causal low-pass of [`crate::lowpass::lowpass`], sample by sample:
/// the same estimates, bit for bit.
fn lowpass_causal<E: From<EstimateError>>(
    next: &mut dyn FnMut() -> Result<Option<Sample>, E>,
    params: &Params,
    fs: f64,
    emit: &mut dyn FnMut(&Estimate) -> Result<(), E>,
) -> Result<(), E> {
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
    let axis = params.reference_axis.index();
    let sd = params.offset.prior_sd_mps2;
    let usable = |a: &V3| is_finite3(a) && is_plausible3(a);
    // The whole-recording filter starts from the first usable sample and
    // the first finite time: hold the samples before them.
    let mut lead: VecDeque<Sample> = VecDeque::new();
    let mut first_acc = None;
    let mut first_t = None;
    while first_acc.is_none() || first_t.is_none() {
        let Some(x) = next()? else {
            break;
        };
        if first_acc.is_none() && usable(&V3::from(x.acc)) {
            first_acc = Some(V3::from(x.acc));
        }
        if first_t.is_none() && x.t.is_finite() {
            first_t = Some(x.t);
        }
        lead.push_back(x);
        if lead.len() >= MAX_LEAD {
            break;
        }
    }
    let Some(&x0) = lead.front() else {
        return Ok(());
    };
    let mut last = first_acc.unwrap_or(V3::new(0.0, 0.0, g0));
    let mut last_t = first_t.unwrap_or(0.0);
    let a0 = V3::from(x0.acc);
    let x0 = if usable(&a0) { a0 } else { last } - b;
    let mut run = [bw.runner(x0[0]), bw.runner(x0[1]), bw.runner(x0[2])];
    let mut prev_up = V3::x();
    let mut one = |s: Sample| -> Estimate {
        let mut flag = 0u32;
        let acc = V3::from(s.acc);
        let mut a = acc;
        if !usable(&a) {
            flag |= flags::NONFINITE;
            a = last;
        } else if let Some(sat) = params.saturation_mps2 {
            if a.iter().any(|v| v.abs() >= sat) {
                flag |= flags::SATURATED;
            }
        }
        last = a;
        let a = a - b;
        let v = V3::new(run[0].step(a[0]), run[1].step(a[1]), run[2].step(a[2]));
        let n = v.norm();
        let up = if n > 1e-9 && n.is_finite() {
            v * (1.0 / n)
        } else {
            prev_up
        };
        prev_up = up;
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
            flags: flag,
        }
    };
    for x in lead.drain(..) {
        emit(&one(x))?;
    }
    while let Some(x) = next()? {
        emit(&one(x))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn signal(n: usize, fs: f64) -> Vec<Sample> {
        (0..n)
            .map(|i| {
                let t = i as f64 / fs;
                let a = 0.6 * (0.3 * t).sin() + 0.2 * (2.1 * t).sin();
                let mut s = Sample {
                    t,
                    acc: [
                        9.81 * a.cos() + 0.3 * (7.0 * t).sin(),
                        9.81 * a.sin(),
                        0.4 * (1.3 * t).cos(),
                    ],
                    gyr: None,
                };
                if i % 997 == 5 {
                    s.acc[1] = f64::NAN;
                }
                s
            })
            .collect()
    }

    fn streamed(x: &[Sample], p: &Params, m: Method, fs: f64, b: Blocks) -> Vec<Estimate> {
        let mut it = x.iter().copied();
        let mut out = Vec::new();
        run::<EstimateError>(&mut || Ok(it.next()), p, m, fs, b, &mut |e| {
            out.push(*e);
            Ok(())
        })
        .expect("run");
        out
    }

    #[test]
    fn causal_methods_stream_bit_for_bit() {
        let fs = 100.0;
        let mut x = signal(5000, fs);
        // Leading unusable samples: lowpass-causal starts from the first
        // usable one, as the whole-recording filter does.
        x[0].acc = [f64::NAN; 3];
        x[1].t = f64::NAN;
        let p = Params::default();
        for m in [Method::Kalman, Method::LowpassCausal] {
            let mut whole_p = p.clone();
            whole_p.sample_rate_hz = Some(fs);
            let whole = crate::estimate(&x, &whole_p, m).expect("whole");
            let s = streamed(&x, &p, m, fs, Blocks::from_seconds(10.0, 1.0, fs));
            assert_eq!(whole.len(), s.len());
            for (a, b) in whole.iter().zip(&s) {
                assert_eq!(format!("{a:?}"), format!("{b:?}"), "{m:?}");
            }
        }
    }

    #[test]
    fn offline_methods_in_one_block_equal_the_whole_run() {
        let fs = 100.0;
        let x = signal(3000, fs);
        let p = Params::default();
        for m in [Method::Smoother, Method::Lowpass] {
            let mut whole_p = p.clone();
            whole_p.sample_rate_hz = Some(fs);
            let whole = crate::estimate(&x, &whole_p, m).expect("whole");
            // block + overlap = the recording exactly: one run.
            let s = streamed(
                &x,
                &p,
                m,
                fs,
                Blocks {
                    block: 2000,
                    overlap: 1000,
                },
            );
            assert_eq!(format!("{whole:?}"), format!("{s:?}"), "{m:?}");
        }
    }

    #[test]
    fn blocks_cover_every_sample_once_and_stay_close() {
        let fs = 100.0;
        let x = signal(7000, fs);
        let p = Params::default();
        let mut whole_p = p.clone();
        whole_p.sample_rate_hz = Some(fs);
        let whole = crate::estimate(&x, &whole_p, Method::Lowpass).expect("whole");
        for b in [
            Blocks {
                block: 1000,
                overlap: 500,
            },
            Blocks {
                block: 1234,
                overlap: 700,
            },
            Blocks {
                block: 6999,
                overlap: 500,
            },
        ] {
            let s = streamed(&x, &p, Method::Lowpass, fs, b);
            assert_eq!(s.len(), x.len(), "{b:?}");
            let mut worst = 0.0f64;
            for (a, e) in whole.iter().zip(&s) {
                assert_eq!(a.t, e.t);
                worst = worst.max((a.incl_deg - e.incl_deg).abs());
            }
            // 5 s of context: the zero-phase filter's edge transient has
            // died out (a 4 Hz Butterworth settles in well under 1 s).
            assert!(worst < 1e-6, "{b:?}: {worst}");
        }
    }
}
