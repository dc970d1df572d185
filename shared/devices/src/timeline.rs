//! One continuous time line for a live device, and the mapping of decoded
//! [`DeviceSample`]s to samples: shared by the live acquisition and the
//! replay of its raw recording ([`crate::source`]), so both give the filter
//! the same samples.

use incline_filter::Sample;

use crate::stream::DeviceSample;

/// A decoded device sample on the station's time line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MappedSample {
    /// Time on the station's time line, acceleration, rate of turn.
    pub sample: Sample,
    /// A gap (missing samples, or a lost connection) precedes this sample.
    pub gap_before: bool,
    /// The decoder skipped rejected bytes just before this sample.
    pub corrupt_before: bool,
    /// The device's counter, unwrapped.
    pub device_counter: u64,
    /// Temperature, degrees Celsius, when the device reports it.
    pub temperature_c: Option<f64>,
    /// Host `CLOCK_MONOTONIC` ns when the bytes were read.
    pub host_ns: u64,
}

/// Where a time line stands: its last sample's station time and the host
/// monotonic time its bytes were read. A restarted acquisition continues
/// from it (kept in a state file, and written into its raw recording's
/// session header so a replay continues the same way).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimelineState {
    /// Station time of the last sample, s.
    pub last_t: f64,
    /// Host `CLOCK_MONOTONIC` ns when its bytes were read.
    pub last_host_ns: u64,
}

/// Maps device time onto one continuous station timeline: the first
/// connection keeps the device's own time; after a reconnection or a device
/// restart (device time going back), the timeline continues from the last
/// sample plus the host time that passed. A device without a clock gets
/// host time since its first sample.
#[derive(Debug, Clone, Default)]
pub struct Timeline {
    offset: f64,
    last_t: Option<f64>,
    last_host_s: Option<f64>,
    /// Re-anchor on host time at the next sample (after a reconnection).
    pub reanchor: bool,
    host_zero_s: Option<f64>,
}

impl Timeline {
    /// The station time of a sample with device time `device_t` read at
    /// host time `host_s`.
    pub fn map(&mut self, device_t: Option<f64>, host_s: f64) -> f64 {
        let host_zero = *self.host_zero_s.get_or_insert(host_s);
        let dev = match device_t {
            Some(t) if t.is_finite() => t,
            _ => host_s - host_zero,
        };
        if let (Some(last), Some(last_host)) = (self.last_t, self.last_host_s) {
            let went_back = dev + self.offset < last - 1e-9;
            if self.reanchor || went_back {
                let elapsed = host_s - last_host;
                self.offset = last + elapsed.max(1e-3) - dev;
            }
        }
        self.reanchor = false;
        let t = dev + self.offset;
        self.last_t = Some(t);
        self.last_host_s = Some(host_s);
        t
    }
}

/// Turns decoded device samples into acquisition samples: the timeline,
/// and the gap flags (from the device counter, and for the first sample
/// after a lost connection). Live acquisition and the replay of its raw
/// recording share it, so both give the filter the same samples.
#[derive(Debug, Clone, Default)]
pub struct SampleMapper {
    timeline: Timeline,
    outage_pending: bool,
    /// Host ns of the last sample mapped.
    last_host_ns: Option<u64>,
    /// Samples delivered.
    pub samples: u64,
    /// Gaps flagged (counter jumps and outages).
    pub gaps: u64,
    /// Decoded samples without acceleration (dropped).
    pub without_acceleration: u64,
}

impl SampleMapper {
    /// A mapper for a new source.
    pub fn new() -> Self {
        Self::default()
    }

    /// Continues a time line another process (an acquisition before a
    /// restart) left at `state`: the next sample is flagged as after a gap
    /// and comes after `state.last_t` by the host time that passed.
    pub fn continue_from(&mut self, state: TimelineState) {
        self.timeline.last_t = Some(state.last_t);
        self.timeline.last_host_s = Some(state.last_host_ns as f64 * 1e-9);
        self.timeline.reanchor = true;
        self.outage_pending = true;
    }

    /// Where the time line stands (after the last sample mapped).
    pub fn state(&self) -> Option<TimelineState> {
        Some(TimelineState {
            last_t: self.timeline.last_t?,
            last_host_ns: self.last_host_ns?,
        })
    }

    /// The connection was lost: the next sample is flagged as after a gap
    /// and the timeline re-anchored on host time.
    pub fn connection_lost(&mut self) {
        self.outage_pending = true;
        self.timeline.reanchor = true;
    }

    /// The acquisition sample for `d`, whose bytes arrived at host time
    /// `host_ns` (monotonic); `None` for a sample without acceleration.
    pub fn convert(&mut self, d: &DeviceSample, host_ns: u64) -> Option<MappedSample> {
        let Some(acc) = d.acc else {
            self.without_acceleration += 1;
            return None;
        };
        let t = self.timeline.map(d.device_time_s, host_ns as f64 * 1e-9);
        self.last_host_ns = Some(host_ns);
        let gap_before = d.missing_before > 0 || self.outage_pending;
        if gap_before {
            self.gaps += 1;
            self.outage_pending = false;
        }
        self.samples += 1;
        Some(MappedSample {
            sample: Sample { t, acc, gyr: d.gyr },
            gap_before,
            corrupt_before: d.corrupt_before,
            device_counter: d.counter,
            temperature_c: d.temperature_c,
            host_ns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timeline_keeps_device_time_then_continues_after_a_restart() {
        let mut tl = Timeline::default();
        assert_eq!(tl.map(Some(10.0), 100.0), 10.0);
        assert_eq!(tl.map(Some(10.01), 100.01), 10.01);
        // The device restarted: its clock is back at 0, 2 s of host time later.
        let t = tl.map(Some(0.0), 102.01);
        assert!((t - 12.01).abs() < 1e-9, "{t}");
        let t2 = tl.map(Some(0.01), 102.02);
        assert!((t2 - 12.02).abs() < 1e-9, "{t2}");
        // A reconnection re-anchors even when the clock kept running.
        tl.reanchor = true;
        let t3 = tl.map(Some(5.0), 103.02);
        assert!((t3 - 13.02).abs() < 1e-9, "{t3}");
        // Without a device clock: host time from the first sample.
        let mut h = Timeline::default();
        assert_eq!(h.map(None, 50.0), 0.0);
        assert!((h.map(None, 50.5) - 0.5).abs() < 1e-12);
    }
}
