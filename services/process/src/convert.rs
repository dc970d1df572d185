//! Exact conversions between the layout payloads (`incline_layout`) and the
//! filter's types (`incline_filter`).
//!
//! Why: the station's recording must be byte-identical to `incline estimate`
//! for the same samples, so every value crosses shared memory unchanged (f64
//! copied, never recomputed) and converting back gives the same
//! `incline_filter::Estimate`.
//!
//! The filter's own quality bits (`incline_filter::flags`, the CSV's
//! `flags` column) travel verbatim in `Estimate::kalman_flags`; the worker's
//! view of them (`filter_flags`: initialising, quasi-static, reset, no
//! update) is derived from them here. (`incline::Estimate/v1` carried them
//! in the upper bits of `filter_flags`.)

use incline_filter::flags as kf;
use incline_layout::{filter_flags, raw_flags, Estimate, RawSample};

/// The filter's input for a raw sample: device time, acceleration, and the
/// rate of turn when the sample has one.
pub fn filter_sample(raw: &RawSample) -> incline_filter::Sample {
    incline_filter::Sample {
        t: raw.device_time_s,
        acc: raw.acc_mps2,
        gyr: raw.has(raw_flags::HAS_GYRO).then_some(raw.gyr_radps),
    }
}

/// The raw sample for a decoded sample, without the host times and sequence
/// (acquisition stamps those).
pub fn raw_sample(sensor_id: u32, index: u64, s: &incline_filter::Sample, flags: u32) -> RawSample {
    let mut f = flags;
    if s.gyr.is_some() {
        f |= raw_flags::HAS_GYRO;
    }
    RawSample {
        sensor_id,
        flags: f,
        seq: 0,
        device_counter: index,
        device_time_s: s.t,
        host_recv_ns: 0,
        acq_send_ns: 0,
        acc_mps2: s.acc,
        gyr_radps: s.gyr.unwrap_or([0.0; 3]),
        temperature_c: 0.0,
    }
}

/// The [`filter_flags`] bits derived from the filter's own flags.
pub fn encode_filter_flags(kalman: u32) -> u32 {
    let mut f = 0;
    if kalman & kf::SETTLING != 0 {
        f |= filter_flags::INITIALISING;
    }
    if kalman & kf::QUASI_STATIC != 0 {
        f |= filter_flags::QUASI_STATIC;
    }
    if kalman & kf::GAP_BEFORE != 0 {
        f |= filter_flags::RESET;
    }
    if kalman & kf::NOT_USED != 0 {
        f |= filter_flags::NO_UPDATE;
    }
    f
}

/// Marks `e` as the first estimate after a gap the filter did not see (a
/// cold restart of the worker, [`filter_flags::COLD_RESTART`]): the
/// filter's own gap-before bit (the recording's `flags` column shows
/// `incline_filter::flags::GAP_BEFORE`, 4) and the bits
/// [`filter_flags::RESET`] and [`filter_flags::COLD_RESTART`].
pub fn mark_cold_restart(e: &mut Estimate) {
    e.kalman_flags |= kf::GAP_BEFORE;
    e.filter_flags |= filter_flags::RESET | filter_flags::COLD_RESTART;
}

/// Copies a filter estimate into a layout estimate (the caller fills the
/// times, sequence, segment and counters).
pub fn fill_estimate(out: &mut Estimate, e: &incline_filter::Estimate) {
    out.device_time_s = e.t;
    out.incl_deg = e.incl_deg;
    out.up = e.up;
    out.offset_mps2 = e.offset;
    out.offset_sd_mps2 = e.offset_sd;
    out.free_acc_mps2 = e.free_acc;
    out.filter_flags = encode_filter_flags(e.flags);
    out.kalman_flags = e.flags;
}

/// The filter estimate a layout estimate carries (exactly the values the
/// worker's filter produced).
pub fn filter_estimate(e: &Estimate) -> incline_filter::Estimate {
    incline_filter::Estimate {
        t: e.device_time_s,
        incl_deg: e.incl_deg,
        up: e.up,
        offset: e.offset_mps2,
        offset_sd: e.offset_sd_mps2,
        free_acc: e.free_acc_mps2,
        flags: e.kalman_flags,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimate_round_trips_exactly() {
        let e = incline_filter::Estimate {
            t: 12.34,
            incl_deg: 0.1 + 0.2,
            up: [0.6, -0.8, 1e-17],
            offset: [0.01, f64::NAN, -0.0],
            offset_sd: [1.0, 2.0, 3.0],
            free_acc: [-1.5, 2.5, 3.25],
            flags: kf::SETTLING | kf::OFFSET_UPDATED | kf::GYRO_UNUSED | kf::SATURATED,
        };
        let mut l = Estimate::default();
        fill_estimate(&mut l, &e);
        let back = filter_estimate(&l);
        assert_eq!(back.flags, e.flags);
        assert_eq!(back.t.to_bits(), e.t.to_bits());
        for (a, b) in back
            .up
            .iter()
            .chain(&back.offset)
            .zip(e.up.iter().chain(&e.offset))
        {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        assert!(l.has_filter_flag(filter_flags::INITIALISING | filter_flags::NO_UPDATE));
        let mut a = Vec::new();
        let mut b = Vec::new();
        incline_devices::estimate_csv::push_row(&mut a, &e);
        incline_devices::estimate_csv::push_row(&mut b, &back);
        assert_eq!(a, b);
    }

    #[test]
    fn a_cold_restart_shows_as_gap_before_in_the_recording() {
        let e = incline_filter::Estimate {
            t: 1.0,
            incl_deg: 2.0,
            up: [0.0, 0.0, 1.0],
            offset: [0.0; 3],
            offset_sd: [0.5; 3],
            free_acc: [0.0; 3],
            flags: kf::SETTLING,
        };
        let mut l = Estimate::default();
        fill_estimate(&mut l, &e);
        mark_cold_restart(&mut l);
        let back = filter_estimate(&l);
        assert_eq!(back.flags, kf::SETTLING | kf::GAP_BEFORE);
        assert_eq!(kf::GAP_BEFORE, 4);
        assert!(l.has_filter_flag(filter_flags::COLD_RESTART | filter_flags::RESET));
        let mut row = Vec::new();
        incline_devices::estimate_csv::push_row(&mut row, &back);
        let row = String::from_utf8(row).expect("utf8");
        assert!(row.trim_end().ends_with(",20"), "{row}");
    }

    #[test]
    fn sample_keeps_gyro_only_when_flagged() {
        let s = incline_filter::Sample {
            t: 1.0,
            acc: [1.0, 2.0, 3.0],
            gyr: None,
        };
        let r = raw_sample(3, 7, &s, raw_flags::REPLAYED);
        assert!(!r.has(raw_flags::HAS_GYRO));
        assert_eq!(filter_sample(&r), s);
        let g = incline_filter::Sample {
            gyr: Some([0.1, 0.2, 0.3]),
            ..s
        };
        let r = raw_sample(3, 7, &g, 0);
        assert!(r.has(raw_flags::HAS_GYRO));
        assert_eq!(filter_sample(&r), g);
    }
}
