//! The host clock every stage stamps its samples with.
//!
//! Why: latency is measured per stage by subtracting time stamps taken in
//! different processes, so they must all read the same clock:
//! `CLOCK_MONOTONIC` (steady, shared by all processes of the host, not
//! changed by NTP steps). `std::time::Instant` reads it too but does not
//! expose its value.

use iceoryx2_bb_posix::clock::{ClockType, Time};

/// Host `CLOCK_MONOTONIC` now, nanoseconds (the unit of every `*_ns` field
/// in `incline_layout`).
pub fn monotonic_ns() -> u64 {
    // CLOCK_MONOTONIC always exists on Linux; clock_gettime cannot fail for
    // it with a valid buffer.
    let t = Time::now_with_clock(ClockType::Monotonic)
        .unwrap_or_else(|e| panic!("CLOCK_MONOTONIC unavailable: {e:?}"));
    t.seconds() * 1_000_000_000 + u64::from(t.nanoseconds())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(b >= a);
        assert!(a > 0);
    }
}
