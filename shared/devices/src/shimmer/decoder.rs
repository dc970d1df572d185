//! The host side of a Shimmer3 link: the start-up exchange, the clock and
//! data packets to samples.

use super::*;
use crate::stream::{CounterUnwrapper, DeviceSample, LinkState, Protocol, Rejections};

/// Frames a decoder skipped that are not damage.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ShimmerStats {
    /// Data packets decoded into samples.
    pub packets: u64,
    /// Acknowledgements (`FF`) seen.
    pub acks: u64,
    /// LogAndStream in-stream responses (`8A ...`) skipped.
    pub instream_responses: u64,
    /// Times a stalled stream was reconfigured.
    pub restarts: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Step {
    StopAck,
    Inquiry,
    Calibration(InertialSensor),
    StartAck,
}

impl Step {
    pub(super) fn command(self) -> u8 {
        match self {
            Step::StopAck => STOP_STREAMING_COMMAND,
            Step::Inquiry => INQUIRY_COMMAND,
            Step::Calibration(s) => s.get_command(),
            Step::StartAck => START_STREAMING_COMMAND,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub(super) enum Phase {
    /// Configured, `on_connect` not called yet.
    Connecting,
    /// Waiting for the answer to a command.
    Await(Step),
    Streaming,
    Failed(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum TsCheck {
    /// No timestamp taken yet.
    NoRef,
    /// One period after the last one.
    Next,
    /// 2..=[`NEAR_PERIODS`] periods after the last one.
    Near,
    /// More periods after the last one, at most 60 s.
    Far,
    /// At or a few periods before the last one.
    Behind,
    Implausible,
}

/// Timestamp steps of up to this many periods are taken without looking
/// further ahead when in sync, and confirm a packet when resynchronising.
pub(super) const NEAR_PERIODS: u32 = 16;

/// Whether `step` ticks is about a whole number (1..=`max_periods`) of
/// sample periods, within 1/8 period (at least 3 ticks).
pub(super) fn whole_periods(step: u32, divider: u32, max_periods: u32) -> bool {
    if step == 0 || divider == 0 || step > MAX_GAP_TICKS {
        return false;
    }
    let k = (step + divider / 2) / divider;
    let tol = (divider / 8).max(3);
    (1..=max_periods).contains(&k) && step.abs_diff(k * divider) <= tol
}

pub(super) fn ts_step(from: u32, to: u32) -> u32 {
    to.wrapping_sub(from) & TS_MASK
}

/// The device clock: 24-bit timestamps unwrapped into a monotonic counter.
#[derive(Debug, Clone)]
pub(super) struct Clock {
    unwrapper: CounterUnwrapper,
    offset: i128,
    last_raw: Option<u32>,
    last_counter: u64,
    /// The stream restarted (new layout, new start): the next packet must
    /// be confirmed and is taken as a jump, so the counter stays monotonic.
    restarted: bool,
}

impl Clock {
    pub(super) fn new() -> Self {
        Self {
            unwrapper: CounterUnwrapper::new(TIMESTAMP_BITS),
            offset: 0,
            last_raw: None,
            last_counter: 0,
            restarted: false,
        }
    }

    pub(super) fn restart(&mut self) {
        self.restarted = self.last_raw.is_some();
    }

    pub(super) fn check(&self, raw: u32, divider: u32) -> TsCheck {
        let Some(last) = self.last_raw.filter(|_| !self.restarted) else {
            return TsCheck::NoRef;
        };
        let step = ts_step(last, raw);
        if whole_periods(step, divider, 1) {
            TsCheck::Next
        } else if whole_periods(step, divider, NEAR_PERIODS) {
            TsCheck::Near
        } else if whole_periods(step, divider, u32::MAX) {
            TsCheck::Far
        } else if ts_step(raw, last) <= NEAR_PERIODS.saturating_mul(divider) + divider / 2 {
            TsCheck::Behind
        } else {
            TsCheck::Implausible
        }
    }

    /// Takes `raw` (checked `Near`, `Far` or `NoRef`); returns (counter,
    /// missing periods before it).
    pub(super) fn accept(&mut self, raw: u32, divider: u32) -> (u64, u64) {
        if self.restarted {
            return self.jump(raw, divider);
        }
        let had_ref = self.last_raw.is_some();
        let (u, step) = self.unwrapper.push(u64::from(raw));
        let counter = (i128::from(u) + self.offset).clamp(0, i128::from(u64::MAX)) as u64;
        let missing = if had_ref && divider > 0 {
            ((step + u64::from(divider) / 2) / u64::from(divider)).saturating_sub(1)
        } else {
            0
        };
        self.last_raw = Some(raw);
        self.last_counter = counter;
        (counter, missing)
    }

    /// Takes a timestamp that does not follow the last one but that the
    /// next packet confirms (a long gap, a device restart, or a bad earlier
    /// reference): forward steps under half the range are followed as they
    /// are, otherwise the counter goes on one period after the last one.
    pub(super) fn jump(&mut self, raw: u32, divider: u32) -> (u64, u64) {
        // A pause between a stop and a start is not missing samples.
        let restarted = std::mem::replace(&mut self.restarted, false);
        if let Some(last) = self.last_raw {
            let step = ts_step(last, raw);
            if step > 0 && step < (1 << (TIMESTAMP_BITS - 1)) {
                let (counter, missing) = self.accept(raw, divider);
                return (counter, if restarted { 0 } else { missing });
            }
            self.unwrapper = CounterUnwrapper::new(TIMESTAMP_BITS);
            self.offset = i128::from(self.last_counter) + i128::from(divider) - i128::from(raw);
            self.last_raw = None;
        }
        self.accept(raw, divider)
    }
}

pub(super) fn is_frame_start(b: u8) -> bool {
    matches!(
        b,
        DATA_PACKET | ACK_COMMAND_PROCESSED | INSTREAM_CMD_RESPONSE
    )
}

pub(super) fn is_response_code(b: u8) -> bool {
    matches!(
        b,
        INQUIRY_RESPONSE
            | SAMPLING_RATE_RESPONSE
            | CONFIG_SETUP_BYTES_RESPONSE
            | A_ACCEL_CALIBRATION_RESPONSE
            | GYRO_CALIBRATION_RESPONSE
            | MAG_CALIBRATION_RESPONSE
            | WR_ACCEL_CALIBRATION_RESPONSE
            | ALL_CALIBRATION_RESPONSE
            | FW_VERSION_RESPONSE
    )
}

pub(super) enum Parsed {
    Need,
    Done(usize),
    Bad,
}

pub(super) fn u16_le(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes([*b.get(at)?, *b.get(at + 1)?]))
}

pub(super) fn i16_le(b: &[u8], at: usize) -> Option<i16> {
    Some(i16::from_le_bytes([*b.get(at)?, *b.get(at + 1)?]))
}

pub(super) fn i16_be(b: &[u8], at: usize) -> Option<i16> {
    Some(i16::from_be_bytes([*b.get(at)?, *b.get(at + 1)?]))
}

pub(super) fn ts_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes([
        *b.get(at)?,
        *b.get(at + 1)?,
        *b.get(at + 2)?,
        0,
    ]))
}

pub(super) fn read3(
    b: &[u8],
    at: [usize; 3],
    f: fn(&[u8], usize) -> Option<f64>,
) -> Option<[f64; 3]> {
    Some([f(b, at[0])?, f(b, at[1])?, f(b, at[2])?])
}

/// The host side of the Shimmer3 LogAndStream protocol.
#[derive(Debug, Clone)]
pub struct ShimmerDecoder {
    settings: ShimmerSettings,
    phase: Phase,
    buf: Vec<u8>,
    layout: Option<ShimmerLayout>,
    device_cal: [Option<InertialCalibration>; 3],
    active: [Option<(Calibrator, ActiveCalibration)>; 3],
    clock: Clock,
    in_sync: bool,
    prev_ack: bool,
    corrupt_pending: bool,
    rejections: Rejections,
    stats: ShimmerStats,
    attempts: u32,
    idle_mark: f64,
    garbage_since_progress: usize,
    cal_unanswered: [bool; 3],
    bytes_seen: u64,
}

impl ShimmerDecoder {
    /// A decoder with `settings`, checked.
    pub fn new(settings: ShimmerSettings) -> Result<Self, ShimmerSettingsError> {
        let wr = wide_range_code(settings.wide_range_g)
            .ok_or(ShimmerSettingsError::BadWideRange(settings.wide_range_g))?;
        let gy = gyro_code(settings.gyro_dps)
            .ok_or(ShimmerSettingsError::BadGyroRange(settings.gyro_dps))?;
        if !(settings.timeout_s > 0.0 && settings.timeout_s.is_finite()) {
            return Err(ShimmerSettingsError::BadTimeout(settings.timeout_s));
        }
        if let Some(r) = settings.rate_hz {
            if !(r > 0.0 && r <= TICKS_PER_SECOND) {
                return Err(ShimmerSettingsError::BadRate(r));
            }
        }
        let mut layout = None;
        if let Some(ch) = &settings.channels {
            if ch.len() > MAX_CHANNELS {
                return Err(ShimmerSettingsError::TooManyChannels(ch.len()));
            }
            if let Some(&bad) = ch.iter().find(|c| channel_size(**c).is_none()) {
                return Err(ShimmerSettingsError::UnknownChannel(bad));
            }
            let rate = settings
                .rate_hz
                .ok_or(ShimmerSettingsError::ChannelsWithoutRate)?;
            layout = Some(ShimmerLayout::new(
                divider_for(rate),
                [wr << 2, 0, gy, 0],
                ch,
            ));
        }
        let phase = if settings.configure {
            Phase::Connecting
        } else {
            Phase::Streaming
        };
        let mut d = Self {
            settings,
            phase,
            buf: Vec::new(),
            layout: None,
            device_cal: [None; 3],
            active: [None; 3],
            clock: Clock::new(),
            in_sync: true,
            prev_ack: false,
            corrupt_pending: false,
            rejections: Rejections::default(),
            stats: ShimmerStats::default(),
            attempts: 0,
            idle_mark: 0.0,
            garbage_since_progress: 0,
            cal_unanswered: [false; 3],
            bytes_seen: 0,
        };
        d.layout = layout;
        d.recompute_calibration();
        Ok(d)
    }

    /// The packet layout in use, once known.
    pub fn layout(&self) -> Option<&ShimmerLayout> {
        self.layout.as_ref()
    }

    /// The calibration applied to `sensor` (`None` before the layout is
    /// known or when the packet lacks the sensor).
    pub fn calibration(&self, sensor: InertialSensor) -> Option<ActiveCalibration> {
        self.active[sensor.index()].map(|(_, a)| a)
    }

    /// Skipped non-damage frames and decoded packets.
    pub fn stats(&self) -> &ShimmerStats {
        &self.stats
    }

    /// End of input (a capture file): decodes a final complete packet
    /// without waiting for the byte after it, and counts a truncated tail.
    pub fn finish(&mut self, out: &mut Vec<DeviceSample>) {
        let mut sink = Vec::new();
        self.parse(out, &mut sink, true);
    }

    pub(super) fn recompute_calibration(&mut self) {
        let (wr_g, gyro_dps) = match &self.layout {
            Some(l) => (l.wide_range_g(), l.gyro_dps()),
            None => (self.settings.wide_range_g, self.settings.gyro_dps),
        };
        for s in InertialSensor::ALL {
            let i = s.index();
            let present = self.layout.as_ref().is_some_and(|l| l.has(s));
            if !present {
                self.active[i] = None;
                continue;
            }
            let device = self.device_cal[i].and_then(|c| Calibrator::new(c).map(|k| (k, c)));
            self.active[i] = match device {
                Some((k, c)) => Some((
                    k,
                    ActiveCalibration {
                        calibration: c,
                        source: CalibrationSource::Device,
                    },
                )),
                None => {
                    let c = InertialCalibration::nominal(
                        s,
                        self.settings.low_noise_chip,
                        wr_g,
                        gyro_dps,
                    );
                    Calibrator::new(c).map(|k| {
                        (
                            k,
                            ActiveCalibration {
                                calibration: c,
                                source: CalibrationSource::Nominal,
                            },
                        )
                    })
                }
            };
        }
    }

    pub(super) fn needed_calibrations(&self) -> Vec<InertialSensor> {
        InertialSensor::ALL
            .into_iter()
            .filter(|s| self.layout.as_ref().is_some_and(|l| l.has(*s)))
            .collect()
    }

    pub(super) fn enter(&mut self, step: Step, to_device: &mut Vec<u8>) {
        self.phase = Phase::Await(step);
        self.attempts = 1;
        self.garbage_since_progress = 0;
        to_device.push(step.command());
    }

    pub(super) fn after_inquiry_or_cal(
        &mut self,
        done: Option<InertialSensor>,
        to_device: &mut Vec<u8>,
    ) {
        let needed = self.needed_calibrations();
        let next = match done {
            None => needed.first().copied(),
            Some(d) => needed.iter().skip_while(|s| **s != d).nth(1).copied(),
        };
        match next {
            Some(s) => self.enter(Step::Calibration(s), to_device),
            None => self.enter(Step::StartAck, to_device),
        }
    }

    pub(super) fn on_ack(&mut self, to_device: &mut Vec<u8>) {
        match self.phase {
            Phase::Await(Step::StopAck) => {
                self.garbage_since_progress = 0;
                // Whatever was buffered belonged to the stopped stream.
                self.enter(Step::Inquiry, to_device);
            }
            Phase::Await(Step::StartAck) => {
                self.phase = Phase::Streaming;
                self.in_sync = true;
                self.clock.restart();
                self.garbage_since_progress = 0;
            }
            // A passive decoder cannot tell a start from other commands: any
            // acknowledgement may be a restart, whose pause is not a loss.
            _ if !self.settings.configure => self.clock.restart(),
            _ => {}
        }
    }

    pub(super) fn on_layout(&mut self, layout: ShimmerLayout, to_device: &mut Vec<u8>) {
        if self.layout.as_ref() != Some(&layout) {
            self.layout = Some(layout);
            self.clock.restart();
            self.in_sync = true;
        }
        self.recompute_calibration();
        if self.phase == Phase::Await(Step::Inquiry) {
            self.after_inquiry_or_cal(None, to_device);
        }
    }

    pub(super) fn on_calibration(
        &mut self,
        sensor: InertialSensor,
        block: &[u8],
        to_device: &mut Vec<u8>,
    ) {
        let i = sensor.index();
        self.device_cal[i] = InertialCalibration::from_block(block, sensor.sensitivity_scale());
        self.cal_unanswered[i] = false;
        self.recompute_calibration();
        if self.phase == Phase::Await(Step::Calibration(sensor)) {
            self.after_inquiry_or_cal(Some(sensor), to_device);
        }
    }

    pub(super) fn garbage(&mut self, n: usize) {
        self.rejections.add("garbage_bytes", n as u64);
        self.garbage_since_progress = self.garbage_since_progress.saturating_add(n);
        self.corrupt_pending = true;
        if self.layout.is_some() && self.in_sync && self.phase == Phase::Streaming {
            self.in_sync = false;
            self.rejections.count("resync");
        }
    }

    pub(super) fn failed_message(&self, step: Step) -> String {
        let what = match step {
            Step::StopAck => "the stop-streaming command (0x20)",
            Step::Inquiry => "the inquiry (0x01)",
            Step::StartAck => "the start-streaming command (0x07)",
            Step::Calibration(_) => "a calibration request",
        };
        let garbage = if self.rejections.get("garbage_bytes") > 0 {
            format!(
                " ({} bytes arrived that were not Shimmer responses)",
                self.rejections.get("garbage_bytes")
            )
        } else {
            String::new()
        };
        format!(
            "Shimmer3 did not answer {what} after {} attempts{garbage}: check that the unit is on, \
             charged, paired with this host and not connected to another one, that the port is its \
             Bluetooth serial (SPP/rfcomm) port, that the baud rate is the firmware's (115200 by \
             default) and that it runs LogAndStream firmware",
            self.attempts
        )
    }

    pub(super) fn timeout(&mut self, to_device: &mut Vec<u8>) {
        let Phase::Await(step) = self.phase else {
            return;
        };
        self.garbage_since_progress = 0;
        if self.attempts <= self.settings.retries {
            self.attempts += 1;
            to_device.push(step.command());
            return;
        }
        match step {
            Step::Calibration(s) => {
                self.cal_unanswered[s.index()] = true;
                self.after_inquiry_or_cal(Some(s), to_device);
            }
            _ => self.phase = Phase::Failed(self.failed_message(step)),
        }
    }

    pub(super) fn instream_len(rest: &[u8]) -> Parsed {
        let Some(&sub) = rest.get(1) else {
            return Parsed::Need;
        };
        match sub {
            STATUS_RESPONSE => Parsed::Done(3),
            VBATT_RESPONSE => Parsed::Done(5),
            DIR_RESPONSE => match rest.get(2) {
                Some(&n) => Parsed::Done(3 + usize::from(n)),
                None => Parsed::Need,
            },
            _ => Parsed::Bad,
        }
    }

    pub(super) fn response(&mut self, rest: &[u8], to_device: &mut Vec<u8>) -> Parsed {
        let Some(&code) = rest.first() else {
            return Parsed::Need;
        };
        let need = |n: usize| rest.len() < n;
        match code {
            INQUIRY_RESPONSE => {
                if need(9) {
                    return Parsed::Need;
                }
                let n = usize::from(rest.get(7).copied().unwrap_or(0));
                if n > MAX_CHANNELS {
                    return Parsed::Bad;
                }
                let total = 9 + n;
                let (Some(divider), Some(cfg), Some(ids)) =
                    (u16_le(rest, 1), rest.get(3..7), rest.get(9..total))
                else {
                    return Parsed::Need;
                };
                let mut seen = [false; 256];
                for &id in ids {
                    if std::mem::replace(&mut seen[usize::from(id)], true) {
                        return Parsed::Bad;
                    }
                }
                if divider == 0 {
                    return Parsed::Bad;
                }
                let Ok(cfg) = <[u8; 4]>::try_from(cfg) else {
                    return Parsed::Bad;
                };
                self.on_layout(ShimmerLayout::new(divider, cfg, ids), to_device);
                Parsed::Done(total)
            }
            A_ACCEL_CALIBRATION_RESPONSE
            | GYRO_CALIBRATION_RESPONSE
            | WR_ACCEL_CALIBRATION_RESPONSE => {
                let Some(block) = rest.get(1..1 + CALIBRATION_BLOCK_LEN) else {
                    return Parsed::Need;
                };
                let sensor = match code {
                    A_ACCEL_CALIBRATION_RESPONSE => InertialSensor::LowNoiseAccel,
                    GYRO_CALIBRATION_RESPONSE => InertialSensor::Gyro,
                    _ => InertialSensor::WideRangeAccel,
                };
                self.on_calibration(sensor, block, to_device);
                Parsed::Done(1 + CALIBRATION_BLOCK_LEN)
            }
            MAG_CALIBRATION_RESPONSE => {
                if need(1 + CALIBRATION_BLOCK_LEN) {
                    Parsed::Need
                } else {
                    Parsed::Done(1 + CALIBRATION_BLOCK_LEN)
                }
            }
            ALL_CALIBRATION_RESPONSE => {
                let total = 1 + 4 * CALIBRATION_BLOCK_LEN;
                let Some(all) = rest.get(1..total) else {
                    return Parsed::Need;
                };
                // Order: low-noise accel, gyro, mag, wide-range accel.
                let block =
                    |i: usize| all.get(i * CALIBRATION_BLOCK_LEN..(i + 1) * CALIBRATION_BLOCK_LEN);
                for (s, i) in [
                    (InertialSensor::LowNoiseAccel, 0),
                    (InertialSensor::Gyro, 1),
                    (InertialSensor::WideRangeAccel, 3),
                ] {
                    if let Some(b) = block(i) {
                        self.device_cal[s.index()] =
                            InertialCalibration::from_block(b, s.sensitivity_scale());
                    }
                }
                self.recompute_calibration();
                if let Phase::Await(Step::Calibration(_)) = self.phase {
                    self.enter(Step::StartAck, to_device);
                }
                Parsed::Done(total)
            }
            SAMPLING_RATE_RESPONSE => {
                if need(3) {
                    Parsed::Need
                } else {
                    Parsed::Done(3)
                }
            }
            CONFIG_SETUP_BYTES_RESPONSE => {
                if need(5) {
                    Parsed::Need
                } else {
                    Parsed::Done(5)
                }
            }
            FW_VERSION_RESPONSE => {
                if need(7) {
                    Parsed::Need
                } else {
                    Parsed::Done(7)
                }
            }
            _ => Parsed::Bad,
        }
    }

    /// One data packet at the start of `rest` (which starts with `00`):
    /// the bytes consumed, or `None` to wait for more input.
    pub(super) fn data(
        &mut self,
        rest: &[u8],
        at_end: bool,
        out: &mut Vec<DeviceSample>,
    ) -> Option<usize> {
        let layout = self.layout.as_ref()?;
        let len = layout.packet_len;
        let divider = u32::from(layout.divider);
        let Some(pkt) = rest.get(..len) else {
            if at_end {
                self.rejections.add("truncated", rest.len() as u64);
                self.corrupt_pending = true;
                return Some(rest.len());
            }
            return None;
        };
        let adc_ok = layout
            .adc12
            .iter()
            .all(|&at| u16_le(pkt, at).is_some_and(|v| v <= 4095));
        let ts = ts_at(pkt, 1)?;
        let check = self.clock.check(ts, divider);
        let in_sync = self.in_sync;
        // In sync, a packet one period after the last one is taken as soon
        // as it is complete.
        if in_sync && check == TsCheck::Next {
            if adc_ok {
                self.take(pkt, ts, divider, false, out);
            } else {
                self.rejections.count("adc_range");
                self.corrupt_pending = true;
            }
            return Some(len);
        }
        // Otherwise the next bytes decide: the byte after the packet must
        // start a frame, and a following data packet's timestamp must come
        // a few periods after this one ("confirmed"). Waiting for them does
        // not depend on how the input is chunked; at the end of a capture
        // there is nothing to wait for.
        let next = match rest.get(len) {
            Some(b) => Some(*b),
            None if at_end => None,
            None => return None,
        };
        let successor = match next {
            Some(DATA_PACKET) => match ts_at(rest, len + 1) {
                Some(t) => Some(t),
                None if at_end => None,
                None => return None,
            },
            _ => None,
        };
        if !next.is_none_or(is_frame_start) || !adc_ok {
            self.garbage(1);
            return Some(1);
        }
        let confirmed =
            successor.is_some_and(|t2| whole_periods(ts_step(ts, t2), divider, NEAR_PERIODS));
        let unconfirmable = successor.is_none();
        let follows_last = |c: TsCheck| matches!(c, TsCheck::Next | TsCheck::Near);
        let damaged_ts =
            in_sync && successor.is_some_and(|t2| follows_last(self.clock.check(t2, divider)));
        match check {
            TsCheck::NoRef | TsCheck::Next | TsCheck::Near | TsCheck::Far
                if confirmed || (unconfirmable && (in_sync || (at_end && follows_last(check)))) =>
            {
                self.take(pkt, ts, divider, false, out);
                Some(len)
            }
            TsCheck::Implausible if confirmed => {
                self.take(pkt, ts, divider, true, out);
                Some(len)
            }
            // Framing holds (the next packet follows the last good one): this
            // packet's timestamp is damaged.
            TsCheck::Behind | TsCheck::Implausible | TsCheck::Near | TsCheck::Far if damaged_ts => {
                self.rejections.count("timestamp");
                self.corrupt_pending = true;
                Some(len)
            }
            _ => {
                self.garbage(1);
                Some(1)
            }
        }
    }

    pub(super) fn take(
        &mut self,
        pkt: &[u8],
        ts: u32,
        divider: u32,
        jump: bool,
        out: &mut Vec<DeviceSample>,
    ) {
        let (counter, missing) = if jump {
            self.clock.jump(ts, divider)
        } else {
            self.clock.accept(ts, divider)
        };
        let sample = self.sample(pkt, counter, missing);
        self.in_sync = true;
        self.corrupt_pending = false;
        self.garbage_since_progress = 0;
        self.stats.packets += 1;
        out.push(sample);
    }

    pub(super) fn sample(&self, pkt: &[u8], counter: u64, missing: u64) -> DeviceSample {
        let calibrated = |s: InertialSensor| -> Option<[f64; 3]> {
            let at = self.layout.as_ref()?.offsets[s.index()]?;
            let (k, _) = self.active[s.index()]?;
            let raw = match s {
                InertialSensor::LowNoiseAccel => {
                    read3(pkt, at, |b, i| u16_le(b, i).map(f64::from))?
                }
                InertialSensor::WideRangeAccel => {
                    read3(pkt, at, |b, i| i16_le(b, i).map(f64::from))?
                }
                InertialSensor::Gyro => read3(pkt, at, |b, i| i16_be(b, i).map(f64::from))?,
            };
            Some(k.apply(raw))
        };
        let ln = calibrated(InertialSensor::LowNoiseAccel);
        let wr = calibrated(InertialSensor::WideRangeAccel);
        let acc = match self.settings.accel {
            Some(AccelChoice::WideRange) => wr.or(ln),
            _ => ln.or(wr),
        };
        let gyr = calibrated(InertialSensor::Gyro).map(|g| g.map(f64::to_radians));
        DeviceSample {
            counter,
            device_time_s: Some(counter as f64 / TICKS_PER_SECOND),
            acc,
            gyr,
            temperature_c: None,
            missing_before: missing,
            corrupt_before: self.corrupt_pending,
        }
    }

    pub(super) fn next_frame(
        &mut self,
        rest: &[u8],
        at_end: bool,
        out: &mut Vec<DeviceSample>,
        to_device: &mut Vec<u8>,
    ) -> Option<usize> {
        let first = *rest.first()?;
        if first == DATA_PACKET && self.layout.is_some() {
            let n = self.data(rest, at_end, out);
            if n.is_some() {
                self.prev_ack = false;
            }
            return n;
        }
        // While resynchronising on a known layout only a data packet that
        // passes the checks restores sync: FF and 8A are common data bytes.
        let resyncing = self.layout.is_some() && !self.in_sync && self.phase == Phase::Streaming;
        if !resyncing {
            if first == ACK_COMMAND_PROCESSED {
                self.prev_ack = true;
                self.stats.acks += 1;
                self.on_ack(to_device);
                return Some(1);
            }
            if first == INSTREAM_CMD_RESPONSE {
                match Self::instream_len(rest) {
                    Parsed::Need if !at_end => return None,
                    Parsed::Done(n) if n <= rest.len() => {
                        self.prev_ack = false;
                        self.stats.instream_responses += 1;
                        return Some(n);
                    }
                    Parsed::Done(_) if !at_end => return None,
                    _ => {}
                }
            } else if self.prev_ack && is_response_code(first) {
                match self.response(rest, to_device) {
                    Parsed::Need if !at_end => return None,
                    Parsed::Done(n) => {
                        self.prev_ack = false;
                        self.garbage_since_progress = 0;
                        return Some(n);
                    }
                    Parsed::Bad => self.rejections.count("bad_response"),
                    Parsed::Need => {}
                }
            }
        }
        self.prev_ack = false;
        self.garbage(1);
        Some(1)
    }

    pub(super) fn parse(
        &mut self,
        out: &mut Vec<DeviceSample>,
        to_device: &mut Vec<u8>,
        at_end: bool,
    ) {
        let buf = std::mem::take(&mut self.buf);
        let mut pos = 0usize;
        while let Some(rest) = buf.get(pos..) {
            if rest.is_empty() {
                break;
            }
            match self.next_frame(rest, at_end, out, to_device) {
                Some(n) => pos += n.max(1),
                None => break,
            }
        }
        let mut buf = buf;
        buf.drain(..pos.min(buf.len()));
        self.buf = buf;
    }

    pub(super) fn advice_parts(&self) -> Vec<String> {
        let mut parts = Vec::new();
        match &self.layout {
            None => {
                if !self.settings.configure && self.bytes_seen > 0 {
                    parts.push(
                        "no inquiry response (FF 02 ...) in the stream and no `channels` set: capture \
                         from the moment the host connects, or give `channels` and `rate_hz`"
                            .to_string(),
                    );
                }
            }
            Some(l) => {
                let ln = l.has(InertialSensor::LowNoiseAccel);
                let wr = l.has(InertialSensor::WideRangeAccel);
                if !ln && !wr {
                    parts.push(format!(
                        "the Shimmer's inquiry lists no accelerometer (channels {:02x?}): enable the \
                         low-noise accelerometer (sensor bitfield byte 0 bit 0x80, \"Low Noise \
                         Accelerometer\" in Consensys) or the wide-range accelerometer (byte 1 bit \
                         0x10){}",
                        l.channels,
                        if l.has(InertialSensor::Gyro) {
                            ""
                        } else {
                            ", and the gyroscope (byte 0 bit 0x40) for rate of turn"
                        }
                    ));
                } else {
                    match self.settings.accel {
                        Some(AccelChoice::WideRange) if !wr => parts.push(
                            "`accel = \"wide_range\"` but the wide-range accelerometer is not enabled \
                             (sensor bitfield byte 1 bit 0x10): using the low-noise one"
                                .to_string(),
                        ),
                        Some(AccelChoice::LowNoise) if !ln => parts.push(
                            "`accel = \"low_noise\"` but the low-noise accelerometer is not enabled \
                             (sensor bitfield byte 0 bit 0x80): using the wide-range one"
                                .to_string(),
                        ),
                        _ => {}
                    }
                }
                if !l.unknown_channels.is_empty() {
                    parts.push(format!(
                        "channel ids {:02x?} are unknown to this decoder and assumed 2 bytes wide; if \
                         packets are rejected, disable those sensors",
                        l.unknown_channels
                    ));
                }
                let nominal: Vec<String> = InertialSensor::ALL
                    .into_iter()
                    .filter(|s| {
                        self.active[s.index()]
                            .is_some_and(|(_, a)| a.source == CalibrationSource::Nominal)
                    })
                    .map(|s| {
                        if self.cal_unanswered[s.index()] {
                            format!("{} (request unanswered)", s.name())
                        } else {
                            s.name().to_string()
                        }
                    })
                    .collect();
                if !nominal.is_empty()
                    && self.phase == Phase::Streaming
                    && (self.settings.configure || self.stats.packets > 0)
                {
                    parts.push(format!(
                        "no stored calibration for the {}: Shimmer's nominal values are used (a few \
                         percent off); calibrate the unit with Consensys",
                        nominal.join(", ")
                    ));
                }
            }
        }
        let garbage = self.rejections.get("garbage_bytes");
        if garbage > 256 && garbage.saturating_mul(4) > self.bytes_seen {
            parts.push(format!(
                "{garbage} of {} bytes were not Shimmer frames: check the baud rate and that the unit \
                 runs LogAndStream (BtStream's 2-byte timestamps are not supported)",
                self.bytes_seen
            ));
        }
        parts
    }
}

impl Protocol for ShimmerDecoder {
    fn name(&self) -> &'static str {
        "shimmer"
    }

    fn finish(&mut self, out: &mut Vec<DeviceSample>) {
        ShimmerDecoder::finish(self, out);
    }

    fn on_connect(&mut self, to_device: &mut Vec<u8>) {
        self.buf.clear();
        self.clock = Clock::new();
        self.in_sync = true;
        self.prev_ack = false;
        self.idle_mark = 0.0;
        self.corrupt_pending = false;
        if self.settings.configure {
            self.layout = None;
            self.device_cal = [None; 3];
            self.cal_unanswered = [false; 3];
            self.recompute_calibration();
            self.enter(Step::StopAck, to_device);
        } else {
            self.phase = Phase::Streaming;
        }
    }

    fn push(&mut self, bytes: &[u8], out: &mut Vec<DeviceSample>, to_device: &mut Vec<u8>) {
        if bytes.is_empty() {
            return;
        }
        self.idle_mark = 0.0;
        self.bytes_seen = self.bytes_seen.saturating_add(bytes.len() as u64);
        self.buf.extend_from_slice(bytes);
        self.parse(out, to_device, false);
        if matches!(self.phase, Phase::Await(_)) && self.garbage_since_progress > GARBAGE_BUDGET {
            self.timeout(to_device);
        }
    }

    fn on_idle(&mut self, idle_s: f64, to_device: &mut Vec<u8>) {
        if !(idle_s.is_finite() && idle_s >= 0.0) {
            return;
        }
        let elapsed = if idle_s > self.idle_mark {
            idle_s - self.idle_mark
        } else {
            idle_s
        };
        match self.phase {
            Phase::Await(_) if elapsed >= self.settings.timeout_s => {
                self.idle_mark = idle_s;
                self.timeout(to_device);
            }
            Phase::Streaming if self.settings.configure && elapsed >= STALL_S => {
                self.idle_mark = idle_s;
                self.stats.restarts += 1;
                self.buf.clear();
                self.enter(Step::StopAck, to_device);
            }
            _ => {}
        }
    }

    fn state(&self) -> LinkState {
        match &self.phase {
            Phase::Connecting | Phase::Await(_) => LinkState::Configuring,
            Phase::Streaming => LinkState::Streaming,
            Phase::Failed(m) => LinkState::Failed(m.clone()),
        }
    }

    fn rejections(&self) -> &Rejections {
        &self.rejections
    }

    fn rate_hz(&self) -> Option<f64> {
        self.layout.as_ref().map(ShimmerLayout::rate_hz)
    }

    fn advice(&self) -> Option<String> {
        let parts = self.advice_parts();
        if parts.is_empty() {
            None
        } else {
            Some(parts.join("; "))
        }
    }
}

/// What [`decode_capture`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct ShimmerCapture {
    /// Decoded samples in stream order.
    pub samples: Vec<DeviceSample>,
    /// Rejected bytes and packets by reason.
    pub rejections: Rejections,
    /// Skipped non-damage frames.
    pub stats: ShimmerStats,
    /// The layout used (from the capture's inquiry response or the settings).
    pub layout: Option<ShimmerLayout>,
    /// Nominal sample rate, Hz, when the layout is known.
    pub rate_hz: Option<f64>,
    /// What to fix, as [`Protocol::advice`].
    pub advice: Option<String>,
}

/// Decodes a captured device-to-host byte stream (for `incline decode
/// --protocol shimmer FILE`).
///
/// The file must hold the bytes the Shimmer sent, from the moment the host
/// connected: then it starts with the acknowledged inquiry response (`FF
/// 02 ...`) and calibration responses (`FF 12 ...`, `FF 15 ...`, `FF 1B
/// ...`) that define the layout and calibration, followed by `FF` (start
/// acknowledged) and data packets. A capture that starts mid-stream needs
/// `channels` and `rate_hz` in `settings` (and then uses the nominal
/// calibration). Host-to-device bytes must not be mixed in. `configure` is
/// ignored (nothing is sent).
pub fn decode_capture(
    bytes: &[u8],
    settings: &ShimmerSettings,
) -> Result<ShimmerCapture, ShimmerSettingsError> {
    let mut s = settings.clone();
    s.configure = false;
    let mut d = ShimmerDecoder::new(s)?;
    let mut samples = Vec::new();
    let mut sink = Vec::new();
    d.on_connect(&mut sink);
    d.push(bytes, &mut samples, &mut sink);
    d.finish(&mut samples);
    Ok(ShimmerCapture {
        samples,
        rejections: d.rejections.clone(),
        stats: d.stats.clone(),
        layout: d.layout.clone(),
        rate_hz: d.rate_hz(),
        advice: d.advice(),
    })
}
