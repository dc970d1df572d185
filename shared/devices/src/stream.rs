//! What every live-device protocol shares: the decoded [`DeviceSample`], the
//! [`Rejections`] tally, the [`Protocol`] state machine a transport drives,
//! the [`DeviceModel`] an emulator drives, and [`CounterUnwrapper`].
//!
//! Why one shape: acquisition (serial, HID, raw-recording replay), `incline
//! decode` and the fuzz targets all feed bytes to a `Protocol` and take
//! samples out, so a protocol is written and tested once, purely, and every
//! path that reads a device runs the same code.

use std::collections::BTreeMap;

/// One sample as a device reports it, in SI units in the sensor frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DeviceSample {
    /// The device's own sample counter (or timestamp ticks), unwrapped across
    /// its wraps: monotonic for one device session.
    pub counter: u64,
    /// Device time of the measurement, s, from the device's clock (counter
    /// ticks scaled by the tick period), when the device has a clock.
    pub device_time_s: Option<f64>,
    /// Specific force, m/s^2, when the frame carried acceleration.
    pub acc: Option<[f64; 3]>,
    /// Rate of turn, rad/s, when the frame carried it.
    pub gyr: Option<[f64; 3]>,
    /// Temperature, degrees Celsius, when the frame carried it.
    pub temperature_c: Option<f64>,
    /// Samples missing before this one, judged from the device counter.
    pub missing_before: u64,
    /// The decoder skipped rejected bytes or frames just before this sample.
    pub corrupt_before: bool,
}

/// Rejected frames (or bytes) counted by reason, e.g. `"checksum"`,
/// `"length"`, `"garbage_bytes"`. Reasons are fixed strings so that metrics
/// and stderr reports can name them.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Rejections {
    counts: BTreeMap<&'static str, u64>,
}

impl Rejections {
    /// Counts `n` rejections for `reason`.
    pub fn add(&mut self, reason: &'static str, n: u64) {
        if n > 0 {
            *self.counts.entry(reason).or_insert(0) += n;
        }
    }

    /// Counts one rejection for `reason`.
    pub fn count(&mut self, reason: &'static str) {
        self.add(reason, 1);
    }

    /// The count for `reason` (0 when never seen).
    pub fn get(&self, reason: &str) -> u64 {
        self.counts.get(reason).copied().unwrap_or(0)
    }

    /// Sum over all reasons.
    pub fn total(&self) -> u64 {
        self.counts.values().sum()
    }

    /// `(reason, count)` in reason order.
    pub fn iter(&self) -> impl Iterator<Item = (&'static str, u64)> + '_ {
        self.counts.iter().map(|(k, v)| (*k, *v))
    }

    /// Adds every count of `other`.
    pub fn merge(&mut self, other: &Rejections) {
        for (k, v) in other.iter() {
            self.add(k, v);
        }
    }
}

impl std::fmt::Display for Rejections {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.counts.is_empty() {
            return f.write_str("none");
        }
        let mut first = true;
        for (k, v) in self.iter() {
            if !first {
                f.write_str(", ")?;
            }
            first = false;
            write!(f, "{k} {v}")?;
        }
        Ok(())
    }
}

/// Where a host-side protocol is in its exchange with the device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkState {
    /// Commands are being exchanged (configuration); no samples yet.
    Configuring,
    /// The device streams samples.
    Streaming,
    /// The device refused the configuration or never answered it; the
    /// message says what to check.
    Failed(String),
}

/// The host side of a device protocol: a pure state machine. The transport
/// owns the link (serial port, HID device, file) and calls these methods;
/// bytes to send to the device are appended to `to_device`.
pub trait Protocol: Send {
    /// The protocol's name as used on the command line (`xbus`, `shimmer`,
    /// `hid-sensor`, `line`).
    fn name(&self) -> &'static str;

    /// The link has just opened (or reopened after an unplug): start the
    /// configuration exchange, if the protocol has one. A passive protocol
    /// (a device that streams on its own) writes nothing and is
    /// [`LinkState::Streaming`] at once.
    fn on_connect(&mut self, to_device: &mut Vec<u8>);

    /// Bytes read from the device. Decoded samples are appended to `out`,
    /// replies the exchange needs to `to_device`. Never panics; damaged input
    /// is skipped and counted in [`Protocol::rejections`].
    fn push(&mut self, bytes: &[u8], out: &mut Vec<DeviceSample>, to_device: &mut Vec<u8>);

    /// The input has ended (the link closed, the file ended): decode what
    /// the decoder still holds back (a last complete frame it would confirm
    /// with the byte after it, a text line without its line end). Every path
    /// that reads a device calls it at the end of a connection, so live
    /// acquisition, the replay of its raw recording and `incline decode`
    /// give the same samples.
    fn finish(&mut self, out: &mut Vec<DeviceSample>) {
        let _ = out;
    }

    /// Nothing arrived for `idle_s` seconds: resend a pending command, or
    /// give up into [`LinkState::Failed`].
    fn on_idle(&mut self, idle_s: f64, to_device: &mut Vec<u8>) {
        let _ = (idle_s, to_device);
    }

    /// Where the exchange is.
    fn state(&self) -> LinkState;

    /// Everything rejected so far, by reason.
    fn rejections(&self) -> &Rejections;

    /// The device's nominal sample rate, Hz, once known.
    fn rate_hz(&self) -> Option<f64> {
        None
    }

    /// The device's own identifier (a serial number, an Xsens DeviceID),
    /// once it said it; `None` for a protocol that has none or before.
    fn device_id(&self) -> Option<&str> {
        None
    }

    /// What is wrong with the stream seen so far and what to configure, for
    /// the user (e.g. "MTData2 messages carry no Acceleration (0x4020):
    /// add it to the device's output configuration"); `None` when fine.
    fn advice(&self) -> Option<String> {
        None
    }
}

/// The device side of a protocol, for emulators: answers the host's
/// commands and encodes samples as the device would send them. Pure; the
/// emulator command owns the pseudo-terminal and the clock.
pub trait DeviceModel: Send {
    /// Bytes the host wrote. Replies (acknowledgements, inquiry responses)
    /// are appended to `to_host`.
    fn on_host_bytes(&mut self, bytes: &[u8], to_host: &mut Vec<u8>);

    /// Whether the device is currently streaming samples (after the host
    /// started it, or always for a passive device).
    fn is_streaming(&self) -> bool;

    /// The sample rate the device streams at, Hz.
    fn rate_hz(&self) -> f64;

    /// Encodes one sample (specific force m/s^2, optional rate of turn
    /// rad/s) as the device would send it, advancing the device's counter.
    fn encode_sample(&mut self, acc: [f64; 3], gyr: Option<[f64; 3]>, to_host: &mut Vec<u8>);

    /// Makes the device report `id` as its identifier, where the protocol
    /// has one (an Xsens DeviceID); false where it has none.
    fn set_device_id(&mut self, id: u32) -> bool {
        let _ = id;
        false
    }
}

/// Unwraps a device counter of `bits` bits (e.g. 16 for an Xbus
/// PacketCounter, 24 for a Shimmer timestamp) into a monotonic `u64`, and
/// tells how many counts were skipped.
#[derive(Debug, Clone)]
pub struct CounterUnwrapper {
    bits: u32,
    last_raw: Option<u64>,
    unwrapped: u64,
    wraps: u64,
}

impl CounterUnwrapper {
    /// A new unwrapper for a `bits`-bit counter (1..=64).
    pub fn new(bits: u32) -> Self {
        Self {
            bits: bits.clamp(1, 64),
            last_raw: None,
            unwrapped: 0,
            wraps: 0,
        }
    }

    fn modulus_mask(&self) -> u64 {
        if self.bits >= 64 {
            u64::MAX
        } else {
            (1u64 << self.bits) - 1
        }
    }

    /// Feeds the next raw counter value; returns `(unwrapped, step)` where
    /// `step` is the forward distance from the previous value (1 for
    /// consecutive samples; 0 for the first value or a repeat). A counter
    /// that goes backwards by less than half its range is taken as a
    /// repeat/reorder and not as a wrap (`step` 0, unwrapped unchanged).
    pub fn push(&mut self, raw: u64) -> (u64, u64) {
        let mask = self.modulus_mask();
        let raw = raw & mask;
        let Some(last) = self.last_raw else {
            self.last_raw = Some(raw);
            self.unwrapped = raw;
            return (raw, 0);
        };
        let step = raw.wrapping_sub(last) & mask;
        let half = if self.bits >= 64 {
            1u64 << 63
        } else {
            1u64 << (self.bits - 1)
        };
        if step >= half {
            // Backwards: a repeat or reordering; keep the position.
            return (self.unwrapped, 0);
        }
        if raw < last {
            self.wraps += 1;
        }
        self.last_raw = Some(raw);
        self.unwrapped = self.unwrapped.saturating_add(step);
        (self.unwrapped, step)
    }

    /// How many times the counter wrapped.
    pub fn wraps(&self) -> u64 {
        self.wraps
    }

    /// Forgets the previous value (a new device session after reconnect).
    pub fn reset(&mut self) {
        self.last_raw = None;
        self.wraps = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unwraps_a_16_bit_counter_across_wraps() {
        let mut u = CounterUnwrapper::new(16);
        assert_eq!(u.push(65534), (65534, 0));
        assert_eq!(u.push(65535), (65535, 1));
        assert_eq!(u.push(0), (65536, 1));
        assert_eq!(u.push(3), (65539, 3));
        assert_eq!(u.wraps(), 1);
        // A small step back is a repeat, not a wrap.
        assert_eq!(u.push(2), (65539, 0));
        assert_eq!(u.push(4), (65540, 1));
    }

    #[test]
    fn rejections_display_by_reason() {
        let mut r = Rejections::default();
        r.count("checksum");
        r.add("garbage_bytes", 12);
        r.add("length", 0);
        assert_eq!(r.total(), 13);
        assert_eq!(r.to_string(), "checksum 1, garbage_bytes 12");
    }
}
