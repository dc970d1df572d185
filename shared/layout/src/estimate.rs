//! [`Estimate`]: what a segment's worker publishes for every raw sample it
//! filtered.
//!
//! Exists so that the publisher (metrics, recording, live stream) receives the
//! filter's state in place from shared memory, with the raw sample's time
//! stamps carried along so end-to-end latency is measured, not guessed.

use core::mem::{align_of, offset_of, size_of};

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Bits of [`Estimate::filter_flags`]: the filter's own state.
pub mod filter_flags {
    /// The filter is still initialising (offset and inclination not yet
    /// trustworthy).
    pub const INITIALISING: u32 = 1 << 0;
    /// The current window was classified as quasi-static (only gravity
    /// measured), so the offset was updated from it.
    pub const QUASI_STATIC: u32 = 1 << 1;
    /// The offset estimate has converged (its standard deviation is below the
    /// configured threshold on every axis).
    pub const OFFSET_CONVERGED: u32 = 1 << 2;
    /// The filter was reset before this sample (after a long gap or a
    /// non-finite state, or by a calibrating worker for another unit on
    /// the sensor's port: `raw_flags::DEVICE_NOTED`).
    pub const RESET: u32 = 1 << 3;
    /// The state was resumed from a checkpoint (calibration outlived a
    /// process).
    pub const RESUMED_FROM_CHECKPOINT: u32 = 1 << 4;
    /// A non-finite value in the state was repaired before this sample.
    pub const NON_FINITE_REPAIRED: u32 = 1 << 5;
    /// The input sample carried no measurement (e.g. an end-of-stream
    /// marker); the estimate repeats the previous state.
    pub const NO_UPDATE: u32 = 1 << 6;
    /// The worker started without a checkpoint (cold) and its stream had
    /// samples before this one that it never filtered (`seq` > 0): the
    /// first estimate after a cold restart, after a gap. The worker also
    /// sets [`RESET`] and the filter's own gap-before bit on it (the
    /// recording's `flags` column shows 4).
    pub const COLD_RESTART: u32 = 1 << 7;
    /// The first estimate of a filter that started from nothing at the
    /// stream's beginning (no checkpoint, `seq` 0): a new recording, not a
    /// restart. Its rival bits say otherwise: [`RESUMED_FROM_CHECKPOINT`]
    /// (a restart that kept the state) and [`COLD_RESTART`] (one that lost
    /// it, after samples it never saw). New in `incline::Estimate/v2`.
    pub const FRESH_START: u32 = 1 << 8;
    /// The bits that `incline::Estimate/v1` defined (its upper bits carried
    /// the filter's own flags, now [`super::Estimate::kalman_flags`]).
    pub const ALL_V1: u32 = INITIALISING
        | QUASI_STATIC
        | OFFSET_CONVERGED
        | RESET
        | RESUMED_FROM_CHECKPOINT
        | NON_FINITE_REPAIRED
        | NO_UPDATE
        | COLD_RESTART;
    /// All bits that `incline::Estimate/v2` defines.
    pub const ALL: u32 = ALL_V1 | FRESH_START;
}

/// One output of a segment's filter (ALGORITHM.md), one per raw sample.
///
/// Vectors are in the sensor frame. Times: `*_ns` are host `CLOCK_MONOTONIC`
/// nanoseconds; `host_recv_ns` and `acq_send_ns` are copied from the raw
/// sample, so `worker_send_ns - host_recv_ns` is the latency from device
/// bytes to estimate.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("incline::Estimate/v2")]
#[repr(C)]
pub struct Estimate {
    /// Station-wide body segment number (from the station file).
    pub segment_id: u32,
    /// [`crate::raw_flags`] bits of the raw sample this estimate was computed
    /// from (gaps, saturation, end of stream travel with the estimate).
    pub flags: u32,
    /// [`crate::RawSample::seq`] of the raw sample this estimate was computed
    /// from.
    pub seq: u64,
    /// Device time of that raw sample, s.
    pub device_time_s: f64,
    /// Host receive time of the raw sample (copied), `CLOCK_MONOTONIC` ns.
    pub host_recv_ns: u64,
    /// Time acquisition published the raw sample (copied),
    /// `CLOCK_MONOTONIC` ns.
    pub acq_send_ns: u64,
    /// Time the worker received the raw sample, `CLOCK_MONOTONIC` ns.
    pub worker_recv_ns: u64,
    /// Time just before the worker published this estimate,
    /// `CLOCK_MONOTONIC` ns.
    pub worker_send_ns: u64,
    /// Inclination: angle between the sensor's z axis and the vertical,
    /// degrees.
    pub incl_deg: f64,
    /// Estimated unit "up" vector (opposite to gravity) in the sensor frame,
    /// dimensionless.
    pub up: [f64; 3],
    /// Estimated accelerometer offset (bias) per axis, m/s^2.
    pub offset_mps2: [f64; 3],
    /// Standard deviation of the offset estimate per axis (square root of
    /// the covariance diagonal), m/s^2.
    pub offset_sd_mps2: [f64; 3],
    /// The raw measured acceleration of the input sample, m/s^2.
    pub acc_mps2: [f64; 3],
    /// Free (gravity- and offset-compensated) acceleration, m/s^2.
    pub free_acc_mps2: [f64; 3],
    /// Offset health: mean over quasi-static windows of `| |y - b| - g |`,
    /// milli-g (1 mg = 9.80665e-3 m/s^2). Near 0 when the offset is right.
    pub offset_health_mg: f64,
    /// Fraction of recent windows classified quasi-static, 0..=1.
    pub quasi_static_fraction: f64,
    /// Number of input gaps (raw samples flagged
    /// [`crate::raw_flags::GAP_BEFORE`] or sequence jumps) the worker has
    /// seen since it started.
    pub gaps: u64,
    /// [`filter_flags`] bits: the worker's view of the filter (initialising,
    /// resumed, restarted, ...).
    pub filter_flags: u32,
    /// The filter's own quality bits (`incline_filter::flags`: non-finite,
    /// saturated, gap before, time not increasing, settling, offset
    /// updated, quasi-static, gyro unused), exactly as `incline estimate`
    /// writes them in its `flags` column. In `v1` they travelled in the
    /// upper bits of `filter_flags`, and this field was padding.
    pub kalman_flags: u32,
}

/// Size of [`Estimate`] in bytes (the same in `v1` and `v2`: `v2` gave the
/// padding a meaning).
pub const ESTIMATE_SIZE: usize = 216;

const _: () = assert!(size_of::<Estimate>() == ESTIMATE_SIZE);
const _: () = assert!(align_of::<Estimate>() == 8);
const _: () = assert!(offset_of!(Estimate, seq) == 8);
const _: () = assert!(offset_of!(Estimate, device_time_s) == 16);
const _: () = assert!(offset_of!(Estimate, host_recv_ns) == 24);
const _: () = assert!(offset_of!(Estimate, acq_send_ns) == 32);
const _: () = assert!(offset_of!(Estimate, worker_recv_ns) == 40);
const _: () = assert!(offset_of!(Estimate, worker_send_ns) == 48);
const _: () = assert!(offset_of!(Estimate, incl_deg) == 56);
const _: () = assert!(offset_of!(Estimate, up) == 64);
const _: () = assert!(offset_of!(Estimate, offset_mps2) == 88);
const _: () = assert!(offset_of!(Estimate, offset_sd_mps2) == 112);
const _: () = assert!(offset_of!(Estimate, acc_mps2) == 136);
const _: () = assert!(offset_of!(Estimate, free_acc_mps2) == 160);
const _: () = assert!(offset_of!(Estimate, offset_health_mg) == 184);
const _: () = assert!(offset_of!(Estimate, quasi_static_fraction) == 192);
const _: () = assert!(offset_of!(Estimate, gaps) == 200);
const _: () = assert!(offset_of!(Estimate, filter_flags) == 208);
const _: () = assert!(offset_of!(Estimate, kalman_flags) == 212);

impl Estimate {
    /// True when every bit in `mask` is set in [`Estimate::filter_flags`].
    pub const fn has_filter_flag(&self, mask: u32) -> bool {
        self.filter_flags & mask == mask
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn is_zero_copy_send<T: ZeroCopySend>() {}

    #[test]
    fn estimate_is_zero_copy_send_with_versioned_type_name() {
        is_zero_copy_send::<Estimate>();
        // SAFETY: reading the type name has no preconditions; the trait
        // method is unsafe only for implementors.
        #[allow(unsafe_code)]
        let name = unsafe { <Estimate as ZeroCopySend>::type_name() };
        assert_eq!(name, "incline::Estimate/v2");
    }

    #[test]
    fn filter_flags_are_distinct_single_bits() {
        let all = [
            filter_flags::INITIALISING,
            filter_flags::QUASI_STATIC,
            filter_flags::OFFSET_CONVERGED,
            filter_flags::RESET,
            filter_flags::RESUMED_FROM_CHECKPOINT,
            filter_flags::NON_FINITE_REPAIRED,
            filter_flags::NO_UPDATE,
            filter_flags::COLD_RESTART,
            filter_flags::FRESH_START,
        ];
        let mut seen = 0u32;
        for f in all {
            assert_eq!(f.count_ones(), 1);
            assert_eq!(seen & f, 0);
            seen |= f;
        }
        assert_eq!(seen, filter_flags::ALL);
        assert_eq!(filter_flags::ALL_V1 & filter_flags::FRESH_START, 0);
    }

    #[test]
    fn default_is_all_zero() {
        let e = Estimate::default();
        assert_eq!(e.kalman_flags, 0);
        assert!(!e.has_filter_flag(filter_flags::INITIALISING));
    }
}
