//! [`RawSample`]: what acquisition publishes for every decoded device sample.
//!
//! Exists so that the decoders' output crosses process boundaries without
//! serialisation: a flat `#[repr(C)]` struct that the acquisition process
//! writes in place into shared memory and the worker reads in place.

use core::mem::{align_of, offset_of, size_of};

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Bits of [`RawSample::flags`] (and, copied, of [`crate::Estimate::flags`]).
///
/// Bits 0..=15 describe the sample; bits 16..=31 are reserved for later
/// versions and are zero in `incline::RawSample/v1`.
pub mod raw_flags {
    /// `gyr_radps` holds a measured rate of turn; without it the field is 0.
    pub const HAS_GYRO: u32 = 1 << 0;
    /// `temperature_c` holds a measured temperature; without it the field is 0.
    pub const HAS_TEMPERATURE: u32 = 1 << 1;
    /// At least one accelerometer axis was at the sensor's range limit.
    pub const SATURATED: u32 = 1 << 2;
    /// At least one sample is missing before this one (the device counter
    /// jumped by more than one sample period).
    pub const GAP_BEFORE: u32 = 1 << 3;
    /// The decoder skipped corrupt bytes (bad checksum, bad frame) before this
    /// sample.
    pub const CORRUPT_SKIPPED_BEFORE: u32 = 1 << 4;
    /// The stream ends after this sample (file replay finished, device closed
    /// cleanly). The sample itself carries no measurement when
    /// [`NO_DATA`] is set as well.
    pub const END_OF_STREAM: u32 = 1 << 5;
    /// The sample carries no measurement (a marker such as end of stream).
    pub const NO_DATA: u32 = 1 << 6;
    /// The device counter wrapped since the previous sample (already unwrapped
    /// into `device_counter`; informational).
    pub const COUNTER_WRAPPED: u32 = 1 << 7;
    /// The sample comes from a replayed recording, not a live device.
    pub const REPLAYED: u32 = 1 << 8;
    /// The sample comes from the simulator.
    pub const SIMULATED: u32 = 1 << 9;
    /// Live acquisition noted, from this sample on, another device on the
    /// sensor's port (the first it saw, or one that said another identifier
    /// after a reconnection): the sensor's device file
    /// (`state_dir/devices/<sensor>.json`, `incline_process::device_file`)
    /// names it from this sample's `seq` on. A calibrating worker reads it
    /// there to choose the device's calibration. Added within `v1` (a
    /// reader that does not know it loses nothing but the notice).
    pub const DEVICE_NOTED: u32 = 1 << 10;
    /// The bits that `incline::RawSample/v1` defined first.
    pub const ALL_V1: u32 = HAS_GYRO
        | HAS_TEMPERATURE
        | SATURATED
        | GAP_BEFORE
        | CORRUPT_SKIPPED_BEFORE
        | END_OF_STREAM
        | NO_DATA
        | COUNTER_WRAPPED
        | REPLAYED
        | SIMULATED;
    /// All bits that `incline::RawSample/v1` defines now.
    pub const ALL: u32 = ALL_V1 | DEVICE_NOTED;
}

/// One accelerometer sample (with optional gyroscope and temperature) as
/// decoded by acquisition, in the sensor frame, SI units.
///
/// Times: `device_*` come from the device's own clock; `*_ns` fields are host
/// `CLOCK_MONOTONIC` nanoseconds, comparable between processes on one host,
/// so each stage's latency is a difference of two fields.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("incline::RawSample/v1")]
#[repr(C)]
pub struct RawSample {
    /// Station-wide sensor number (from the station file), stable across
    /// restarts.
    pub sensor_id: u32,
    /// [`raw_flags`] bits.
    pub flags: u32,
    /// Per-sensor sequence number assigned by acquisition: 0 for the first
    /// sample after the acquisition process started, +1 for every published
    /// sample (a jump means samples were lost between processes).
    pub seq: u64,
    /// The device's sample counter or timestamp ticks, unwrapped across its
    /// wraps (monotonic for one device session).
    pub device_counter: u64,
    /// Device time of the measurement, s (device counter scaled by its tick
    /// period, from the start of the device session).
    pub device_time_s: f64,
    /// Host `CLOCK_MONOTONIC` time when acquisition received the bytes that
    /// completed this sample, ns.
    pub host_recv_ns: u64,
    /// Host `CLOCK_MONOTONIC` time just before acquisition published the
    /// sample, ns.
    pub acq_send_ns: u64,
    /// Accelerometer output (specific force) x, y, z in the sensor frame,
    /// m/s^2. At rest it reads +1 g upwards.
    pub acc_mps2: [f64; 3],
    /// Rate of turn x, y, z in the sensor frame, rad/s; 0 unless
    /// [`raw_flags::HAS_GYRO`].
    pub gyr_radps: [f64; 3],
    /// Sensor temperature, degrees Celsius; 0 unless
    /// [`raw_flags::HAS_TEMPERATURE`].
    pub temperature_c: f64,
}

/// Size of [`RawSample`] in bytes; part of the `v1` contract.
pub const RAW_SAMPLE_SIZE: usize = 104;

const _: () = assert!(size_of::<RawSample>() == RAW_SAMPLE_SIZE);
const _: () = assert!(align_of::<RawSample>() == 8);
const _: () = assert!(offset_of!(RawSample, flags) == 4);
const _: () = assert!(offset_of!(RawSample, seq) == 8);
const _: () = assert!(offset_of!(RawSample, device_counter) == 16);
const _: () = assert!(offset_of!(RawSample, device_time_s) == 24);
const _: () = assert!(offset_of!(RawSample, host_recv_ns) == 32);
const _: () = assert!(offset_of!(RawSample, acq_send_ns) == 40);
const _: () = assert!(offset_of!(RawSample, acc_mps2) == 48);
const _: () = assert!(offset_of!(RawSample, gyr_radps) == 72);
const _: () = assert!(offset_of!(RawSample, temperature_c) == 96);

impl RawSample {
    /// True when every bit in `mask` is set in [`RawSample::flags`].
    pub const fn has(&self, mask: u32) -> bool {
        self.flags & mask == mask
    }

    /// An end-of-stream marker for `sensor_id` with sequence number `seq`
    /// (flags [`raw_flags::END_OF_STREAM`] | [`raw_flags::NO_DATA`]).
    pub const fn end_of_stream(sensor_id: u32, seq: u64) -> Self {
        Self {
            sensor_id,
            flags: raw_flags::END_OF_STREAM | raw_flags::NO_DATA,
            seq,
            device_counter: 0,
            device_time_s: 0.0,
            host_recv_ns: 0,
            acq_send_ns: 0,
            acc_mps2: [0.0; 3],
            gyr_radps: [0.0; 3],
            temperature_c: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn is_zero_copy_send<T: ZeroCopySend>() {}

    #[test]
    fn raw_sample_is_zero_copy_send_with_versioned_type_name() {
        is_zero_copy_send::<RawSample>();
        // SAFETY: type_name() is unsafe only because implementors must keep
        // names unique per layout; reading it is harmless.
        #[allow(unsafe_code)]
        let name = unsafe { <RawSample as ZeroCopySend>::type_name() };
        assert_eq!(name, "incline::RawSample/v1");
    }

    #[test]
    fn flags_are_distinct_single_bits() {
        let all = [
            raw_flags::HAS_GYRO,
            raw_flags::HAS_TEMPERATURE,
            raw_flags::SATURATED,
            raw_flags::GAP_BEFORE,
            raw_flags::CORRUPT_SKIPPED_BEFORE,
            raw_flags::END_OF_STREAM,
            raw_flags::NO_DATA,
            raw_flags::COUNTER_WRAPPED,
            raw_flags::REPLAYED,
            raw_flags::SIMULATED,
            raw_flags::DEVICE_NOTED,
        ];
        let mut seen = 0u32;
        for f in all {
            assert_eq!(f.count_ones(), 1);
            assert_eq!(seen & f, 0);
            seen |= f;
        }
        assert_eq!(seen, raw_flags::ALL);
        assert_eq!(raw_flags::ALL & 0xFFFF_0000, 0);
        assert_eq!(raw_flags::ALL_V1 & raw_flags::DEVICE_NOTED, 0);
    }

    #[test]
    fn end_of_stream_marker() {
        let m = RawSample::end_of_stream(3, 99);
        assert!(m.has(raw_flags::END_OF_STREAM | raw_flags::NO_DATA));
        assert!(!m.has(raw_flags::HAS_GYRO));
        assert_eq!((m.sensor_id, m.seq), (3, 99));
    }
}
