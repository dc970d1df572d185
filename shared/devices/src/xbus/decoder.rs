//! The host side of an Xbus link: settings, the configuration exchange and
//! MTData2 to [`DeviceSample`]s ([`super`] has the modes).

use serde::Deserialize;

use super::*;
use crate::stream::{CounterUnwrapper, DeviceSample, LinkState, Protocol, Rejections};

/// Settings of an Xbus link (a `[device.xbus]`-style table).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct XbusSettings {
    /// Configure the device on connect (GoToConfig, SetOutputConfiguration,
    /// ReqDID, GoToMeasurement); `false` takes the stream as it comes.
    pub configure: bool,
    /// Output rate to configure, Hz (MTi devices accept divisors of their
    /// maximum rate, e.g. 400 or 100).
    pub rate_hz: u16,
    /// Precision of the floating outputs to configure.
    pub precision: Precision,
    /// Also configure RateOfTurn (0x8020).
    pub gyro: bool,
    /// Also configure Temperature (0x0810).
    pub temperature: bool,
}

impl Default for XbusSettings {
    fn default() -> Self {
        Self {
            configure: true,
            rate_hz: 100,
            precision: Precision::Float32,
            gyro: true,
            temperature: false,
        }
    }
}

impl XbusSettings {
    /// Passive settings: no configuration exchange.
    pub fn passive() -> Self {
        Self {
            configure: false,
            ..Self::default()
        }
    }

    /// Checks the values; the error names the bad key.
    pub fn validate(&self) -> Result<(), XbusSettingsError> {
        if self.rate_hz == 0 || self.rate_hz > 2000 {
            return Err(XbusSettingsError::RateHz(self.rate_hz));
        }
        Ok(())
    }

    /// The output configuration these settings request.
    pub fn output_configuration(&self) -> Vec<OutputConfigItem> {
        let rate = self.rate_hz.clamp(1, 2000);
        let mut items = vec![
            OutputConfigItem {
                id: DataId(data_type::PACKET_COUNTER),
                rate: RATE_EVERY_MESSAGE,
            },
            OutputConfigItem {
                id: DataId(data_type::SAMPLE_TIME_FINE),
                rate: RATE_EVERY_MESSAGE,
            },
            OutputConfigItem {
                id: DataId::new(data_type::ACCELERATION, self.precision),
                rate,
            },
        ];
        if self.gyro {
            items.push(OutputConfigItem {
                id: DataId::new(data_type::RATE_OF_TURN, self.precision),
                rate,
            });
        }
        if self.temperature {
            items.push(OutputConfigItem {
                id: DataId::new(data_type::TEMPERATURE, self.precision),
                rate,
            });
        }
        items
    }
}

/// Xbus settings that cannot work.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum XbusSettingsError {
    /// `rate_hz` out of range.
    #[error(
        "xbus rate_hz = {0} is outside 1..=2000 (MTi devices support divisors of 400 or 2000 Hz, e.g. 100)"
    )]
    RateHz(u16),
}

/// Resends of an unanswered command before giving up.
const MAX_RESENDS: u32 = 5;
/// Silence, s, after which an unanswered command is resent.
const RESEND_AFTER_S: f64 = 0.5;
/// Bytes received without the expected answer before a resend.
const PATIENCE_BYTES: usize = 16_384;
/// Largest PacketCounter step taken without confirmation by the next
/// message (a bigger one is held until the stream confirms it).
const MAX_PLAUSIBLE_STEP: u32 = 1000;

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    /// Awaiting the acknowledgement `ack` of `command` (sent with `data`).
    Awaiting {
        command: u8,
        ack: u8,
        data: Vec<u8>,
    },
    Streaming,
    Failed(String),
}

/// A device counter unwrapper that stays monotonic across device restarts.
#[derive(Debug, Clone)]
struct SessionCounter {
    bits: u32,
    unwrap: CounterUnwrapper,
    offset: u64,
    origin: Option<u64>,
    last: Option<u64>,
    has_previous: bool,
}

impl SessionCounter {
    fn new(bits: u32) -> Self {
        Self {
            bits,
            unwrap: CounterUnwrapper::new(bits),
            offset: 0,
            origin: Some(0),
            last: None,
            has_previous: false,
        }
    }

    /// `(value, step, repeat)`: step 0 for the first value and for repeats;
    /// `repeat` when the raw value did not move forward.
    fn push(&mut self, raw: u64) -> (u64, u64, bool) {
        let (u, step) = self.unwrap.push(raw);
        let repeat = step == 0 && self.has_previous;
        self.has_previous = true;
        let origin = *self.origin.get_or_insert(u);
        let v = self.offset.saturating_add(u.saturating_sub(origin));
        self.last = Some(v);
        (v, step, repeat)
    }

    /// A new device session: continue after the last value.
    fn restart(&mut self) {
        self.unwrap.reset();
        self.has_previous = false;
        if let Some(last) = self.last {
            self.offset = last.saturating_add(1);
            self.origin = None;
        }
    }

    /// Forget everything (a new link).
    fn clear(&mut self) {
        *self = Self::new(self.bits);
    }
}

/// The host side of Xbus (see the module documentation).
#[derive(Debug, Clone)]
pub struct XbusDecoder {
    settings: XbusSettings,
    framer: FrameDecoder,
    rejections: Rejections,
    phase: Phase,
    resends: u32,
    last_idle_s: f64,
    idle_bucket: u64,
    bytes_since_command: usize,
    ignored_mtdata2: u64,
    counter: SessionCounter,
    time: SessionCounter,
    held: Option<Reading>,
    ref_counter: Option<u16>,
    ref_ticks: Option<u32>,
    last_seq: Option<u64>,
    pending_missing: u64,
    rejections_at_sample: u64,
    mtdata2_seen: u64,
    with_acc: u64,
    with_counter: u64,
    legacy_mtdata: u64,
    last_device_error: Option<u8>,
    rate_hz: Option<f64>,
    last_sample_ticks: Option<u64>,
    /// The device's identifier (DeviceID, the answer to ReqDID during the
    /// configuration), once it answered.
    device_id: Option<String>,
}

impl XbusDecoder {
    /// A decoder with `settings` (rate clamped to 1..=2000 Hz; see
    /// [`XbusSettings::validate`]).
    pub fn new(settings: XbusSettings) -> Self {
        let mut settings = settings;
        settings.rate_hz = settings.rate_hz.clamp(1, 2000);
        let rate_hz = settings.configure.then_some(f64::from(settings.rate_hz));
        Self {
            phase: if settings.configure {
                // Until on_connect sends GoToConfig.
                Phase::Awaiting {
                    command: mid::GO_TO_CONFIG,
                    ack: mid::GO_TO_CONFIG_ACK,
                    data: Vec::new(),
                }
            } else {
                Phase::Streaming
            },
            settings,
            framer: FrameDecoder::new(),
            rejections: Rejections::default(),
            resends: 0,
            last_idle_s: 0.0,
            idle_bucket: 0,
            bytes_since_command: 0,
            ignored_mtdata2: 0,
            counter: SessionCounter::new(16),
            time: SessionCounter::new(32),
            held: None,
            ref_counter: None,
            ref_ticks: None,
            last_seq: None,
            pending_missing: 0,
            rejections_at_sample: 0,
            mtdata2_seen: 0,
            with_acc: 0,
            with_counter: 0,
            legacy_mtdata: 0,
            last_device_error: None,
            rate_hz,
            last_sample_ticks: None,
            device_id: None,
        }
    }

    /// A passive decoder (files, devices configured elsewhere).
    pub fn passive() -> Self {
        Self::new(XbusSettings::passive())
    }

    /// The settings in use.
    pub fn settings(&self) -> &XbusSettings {
        &self.settings
    }

    /// MTData2 messages ignored because they arrived during configuration.
    pub fn ignored_while_configuring(&self) -> u64 {
        self.ignored_mtdata2
    }

    /// The input has ended (a file): decode what the buffer still hides.
    pub fn finish(&mut self, out: &mut Vec<DeviceSample>) {
        let mut sink = Vec::new();
        while let Some(m) = self.framer.next_frame(&mut self.rejections, true) {
            self.handle(m, out, &mut sink);
        }
        self.framer.reset();
        // A held jump can no longer be confirmed or refuted: keep it.
        if let Some(h) = self.held.take() {
            self.accept(h, out);
        }
    }

    fn send(&mut self, command: u8, ack: u8, data: Vec<u8>, to_device: &mut Vec<u8>) {
        encode_frame(command, &data, to_device);
        self.phase = Phase::Awaiting { command, ack, data };
        self.resends = 0;
        self.bytes_since_command = 0;
    }

    fn go_to_measurement(&mut self, to_device: &mut Vec<u8>) {
        self.send(
            mid::GO_TO_MEASUREMENT,
            mid::GO_TO_MEASUREMENT_ACK,
            Vec::new(),
            to_device,
        );
    }

    fn start_configuration(&mut self, to_device: &mut Vec<u8>) {
        self.send(
            mid::GO_TO_CONFIG,
            mid::GO_TO_CONFIG_ACK,
            Vec::new(),
            to_device,
        );
    }

    /// The pending command got no answer: resend it, or fail.
    fn retry(&mut self, to_device: &mut Vec<u8>) {
        let Phase::Awaiting { command, data, .. } = &self.phase else {
            return;
        };
        if self.resends >= MAX_RESENDS {
            let heard = if self.ignored_mtdata2 > 0 {
                format!(
                    "; the device streams MTData2 ({} messages) but ignores commands: is another program configuring it, or is its receive line unconnected?",
                    self.ignored_mtdata2
                )
            } else if self.rejections.total() > 0 {
                format!(
                    "; bytes arrive but no valid Xbus frame ({}): the baud rate is probably wrong",
                    self.rejections
                )
            } else {
                "; nothing arrived at all".to_string()
            };
            self.phase = Phase::Failed(format!(
                "no answer from the Xsens device to {} (0x{:02X}) after {} tries: check the serial port, the baud rate (MTi default 115200 bit/s) and that the device is powered{}",
                mid_name(*command),
                command,
                self.resends + 1,
                heard
            ));
            return;
        }
        encode_frame(*command, data, to_device);
        self.resends += 1;
        self.bytes_since_command = 0;
    }

    fn handle(&mut self, m: XbusMessage, out: &mut Vec<DeviceSample>, to_device: &mut Vec<u8>) {
        match m.mid {
            mid::MTDATA2 => {
                if self.phase == Phase::Streaming {
                    self.on_mtdata2(&m.data, out);
                } else {
                    self.ignored_mtdata2 += 1;
                }
            }
            mid::MTDATA => self.legacy_mtdata += 1,
            mid::WAKE_UP => {
                // The device has just powered up: a new session (and
                // perhaps another device: it says who it is again).
                self.new_session();
                self.device_id = None;
                if self.settings.configure {
                    encode_frame(mid::WAKE_UP_ACK, &[], to_device);
                    self.start_configuration(to_device);
                }
            }
            mid::ERROR => {
                let code = m.data.first().copied().unwrap_or(0);
                if matches!(
                    &self.phase,
                    Phase::Awaiting {
                        command: mid::REQ_DID,
                        ..
                    }
                ) {
                    // A device that does not say who it is still measures:
                    // on without the identifier.
                    self.last_device_error = Some(code);
                    self.go_to_measurement(to_device);
                    return;
                }
                if let Phase::Awaiting { command, .. } = &self.phase {
                    self.phase = Phase::Failed(format!(
                        "the Xsens device answered {} (0x{:02X}) with error {} ({}){}",
                        mid_name(*command),
                        command,
                        code,
                        error_code_text(code),
                        if *command == mid::SET_OUTPUT_CONFIGURATION {
                            ": check rate_hz, precision and the optional outputs (gyro, temperature) against the device model"
                        } else {
                            ""
                        }
                    ));
                } else {
                    self.rejections.count("error_message");
                    self.last_device_error = Some(code);
                }
            }
            ack => {
                let Phase::Awaiting { ack: expected, .. } = &self.phase else {
                    return;
                };
                if ack != *expected {
                    return;
                }
                match ack {
                    mid::GO_TO_CONFIG_ACK => {
                        let mut data = Vec::new();
                        encode_output_configuration(
                            &self.settings.output_configuration(),
                            &mut data,
                        );
                        self.send(
                            mid::SET_OUTPUT_CONFIGURATION,
                            mid::SET_OUTPUT_CONFIGURATION_ACK,
                            data,
                            to_device,
                        );
                    }
                    mid::SET_OUTPUT_CONFIGURATION_ACK => {
                        // The acknowledgement echoes what the device adopted.
                        if let Some(items) = parse_output_configuration(&m.data) {
                            if let Some(acc) = items
                                .iter()
                                .find(|i| i.id.data_type() == data_type::ACCELERATION)
                                .and_then(OutputConfigItem::rate_hz)
                            {
                                self.rate_hz = Some(f64::from(acc));
                            } else if !items.is_empty() {
                                self.phase = Phase::Failed(
                                    "the Xsens device did not adopt Acceleration (0x4020) in its output configuration: check precision and rate_hz against the device model".to_string(),
                                );
                                return;
                            }
                        }
                        // Who it is, still in configuration mode: the
                        // identifier a calibration is kept under.
                        self.send(mid::REQ_DID, mid::DEVICE_ID, Vec::new(), to_device);
                    }
                    mid::DEVICE_ID => {
                        self.device_id = device_id_text(&m.data);
                        self.go_to_measurement(to_device);
                    }
                    _ => {
                        self.phase = Phase::Streaming;
                        self.new_session();
                    }
                }
            }
        }
    }

    /// Starts a new device session: counters continue after their last
    /// values, the plausibility reference is forgotten.
    fn new_session(&mut self) {
        self.counter.restart();
        self.time.restart();
        self.last_sample_ticks = None;
        self.ref_counter = None;
        self.ref_ticks = None;
        self.held = None;
    }

    /// Whether `r` plausibly follows the reference `(counter, ticks)`: the
    /// PacketCounter moves forward by 1..=MAX_PLAUSIBLE_STEP and, for an
    /// inertial message, SampleTimeFine moves forward by at most 2 s per
    /// counter step.
    fn plausible(r: &Reading, ref_counter: Option<u16>, ref_ticks: Option<u32>) -> bool {
        let mut step = 1u32;
        if let (Some(c), Some(c0)) = (r.counter, ref_counter) {
            step = u32::from(c.wrapping_sub(c0));
            if step == 0 || step > MAX_PLAUSIBLE_STEP {
                return false;
            }
        }
        if r.inertial() {
            if let (Some(t), Some(t0)) = (r.ticks, ref_ticks) {
                let dt = t.wrapping_sub(t0);
                if dt >= 1 << 31 || u64::from(dt) > u64::from(step) * 20_000 {
                    return false;
                }
            }
        }
        true
    }

    fn on_mtdata2(&mut self, data: &[u8], out: &mut Vec<DeviceSample>) {
        use Mtdata2Value as V;
        self.mtdata2_seen += 1;
        let items = parse_mtdata2(data, &mut self.rejections);
        let mut r = Reading::default();
        for item in &items {
            match &item.value {
                V::PacketCounter(c) => r.counter = Some(*c),
                V::SampleTimeFine(t) => r.ticks = Some(*t),
                V::Acceleration(a) => r.acc = Some(*a),
                V::RateOfTurn(w) => r.gyr = Some(*w),
                V::Temperature(t) => r.temperature = Some(*t),
                _ => {}
            }
        }
        if r.acc.is_some() {
            self.with_acc += 1;
        }
        if r.counter.is_some() {
            self.with_counter += 1;
        }
        if Self::plausible(&r, self.ref_counter, self.ref_ticks) {
            if self.held.take().is_some() {
                // A lone jump that the stream did not follow: damage that
                // passed the 8-bit checksum.
                self.rejections.count("counter_jump");
            }
            self.accept(r, out);
            return;
        }
        match self.held.take() {
            Some(h) if Self::plausible(&r, h.counter, h.ticks) => {
                // Two messages agree on the jump: it is real.
                let backwards = match (h.counter, self.ref_counter) {
                    (Some(c), Some(c0)) => {
                        let d = c.wrapping_sub(c0);
                        d == 0 || d >= 1 << 15
                    }
                    _ => false,
                } || match (h.ticks, self.ref_ticks) {
                    (Some(t), Some(t0)) => t.wrapping_sub(t0) >= 1 << 31,
                    _ => false,
                };
                if backwards {
                    // The device restarted (or was replaced).
                    self.new_session();
                }
                self.accept(h, out);
                self.accept(r, out);
            }
            Some(_) => {
                self.rejections.count("counter_jump");
                self.held = Some(r);
            }
            None => self.held = Some(r),
        }
    }

    /// Takes `r` into the sequence and emits its sample if it has one.
    fn accept(&mut self, r: Reading, out: &mut Vec<DeviceSample>) {
        let seq = match r.counter {
            Some(c) => {
                self.ref_counter = Some(c);
                let (v, step, _) = self.counter.push(u64::from(c));
                self.pending_missing += step.saturating_sub(1);
                v
            }
            None => self.last_seq.map_or(0, |l| l.saturating_add(1)),
        };
        if !r.inertial() {
            // GNSS-only or orientation-only message: it used a counter value
            // but carries no inertial sample (and its SampleTimeFine may be
            // arbitrary).
            return;
        }
        if r.ticks.is_some() {
            self.ref_ticks = r.ticks;
        }
        let device_ticks = r.ticks.map(|t| self.time.push(u64::from(t)).0);
        let missing = std::mem::take(&mut self.pending_missing);
        if !self.settings.configure {
            if let (Some(now), Some(prev)) = (device_ticks, self.last_sample_ticks) {
                if missing == 0 && now > prev {
                    self.rate_hz = Some(SAMPLE_TIME_FINE_HZ / (now - prev) as f64);
                }
            }
        }
        self.last_sample_ticks = device_ticks;
        // Monotonic even for a stream that mixes messages with and without
        // PacketCounter.
        let seq = match self.last_seq {
            Some(l) if seq <= l => l.saturating_add(1),
            _ => seq,
        };
        self.last_seq = Some(seq);
        let total = self.rejections.total();
        out.push(DeviceSample {
            counter: seq,
            device_time_s: device_ticks.map(|t| t as f64 / SAMPLE_TIME_FINE_HZ),
            acc: r.acc,
            gyr: r.gyr,
            temperature_c: r.temperature,
            missing_before: missing,
            corrupt_before: total != self.rejections_at_sample,
        });
        self.rejections_at_sample = total;
    }
}

/// What the decoder takes from one MTData2 message.
#[derive(Debug, Clone, Copy, Default)]
struct Reading {
    counter: Option<u16>,
    ticks: Option<u32>,
    acc: Option<[f64; 3]>,
    gyr: Option<[f64; 3]>,
    temperature: Option<f64>,
}

impl Reading {
    fn inertial(&self) -> bool {
        self.acc.is_some() || self.gyr.is_some()
    }
}

impl Protocol for XbusDecoder {
    fn name(&self) -> &'static str {
        "xbus"
    }

    fn finish(&mut self, out: &mut Vec<DeviceSample>) {
        XbusDecoder::finish(self, out);
    }

    fn on_connect(&mut self, to_device: &mut Vec<u8>) {
        self.framer.reset();
        self.counter.clear();
        self.time.clear();
        self.new_session();
        self.last_seq = None;
        self.pending_missing = 0;
        self.ignored_mtdata2 = 0;
        self.rejections_at_sample = self.rejections.total();
        // Another device may be on the port now: it says who it is again.
        self.device_id = None;
        if self.settings.configure {
            self.start_configuration(to_device);
        } else {
            self.phase = Phase::Streaming;
        }
    }

    fn push(&mut self, bytes: &[u8], out: &mut Vec<DeviceSample>, to_device: &mut Vec<u8>) {
        for chunk in bytes.chunks(FEED_CHUNK) {
            self.framer.feed(chunk);
            while let Some(m) = self.framer.next_frame(&mut self.rejections, false) {
                self.handle(m, out, to_device);
            }
            if matches!(self.phase, Phase::Awaiting { .. }) {
                self.bytes_since_command += chunk.len();
                if self.bytes_since_command > PATIENCE_BYTES {
                    self.retry(to_device);
                }
            }
        }
        self.last_idle_s = 0.0;
        self.idle_bucket = 0;
    }

    /// Each 0.5 s of silence (counted from `idle_s`, which may grow across
    /// calls or restart with each call) resends the pending command; after 5
    /// resends the link is Failed.
    fn on_idle(&mut self, idle_s: f64, to_device: &mut Vec<u8>) {
        if !matches!(self.phase, Phase::Awaiting { .. }) || !idle_s.is_finite() {
            return;
        }
        if idle_s <= self.last_idle_s {
            // The transport restarted its silence clock: a new period.
            self.idle_bucket = 0;
        }
        self.last_idle_s = idle_s;
        let bucket = (idle_s / RESEND_AFTER_S).floor().max(0.0) as u64;
        if bucket > self.idle_bucket {
            self.idle_bucket = bucket;
            self.retry(to_device);
        }
    }

    fn state(&self) -> LinkState {
        match &self.phase {
            Phase::Awaiting { .. } => LinkState::Configuring,
            Phase::Streaming => LinkState::Streaming,
            Phase::Failed(m) => LinkState::Failed(m.clone()),
        }
    }

    fn rejections(&self) -> &Rejections {
        &self.rejections
    }

    /// The identifier it answered ReqDID with (`xsens-` and the
    /// DeviceID's 8 or 16 hex digits, as Xsens prints it).
    fn device_id(&self) -> Option<&str> {
        self.device_id.as_deref()
    }

    fn rate_hz(&self) -> Option<f64> {
        self.rate_hz
    }

    fn advice(&self) -> Option<String> {
        if self.mtdata2_seen > 0 && self.with_acc == 0 {
            return Some(format!(
                "{} MTData2 messages arrived but none carries Acceleration (0x4020): add Acceleration (0x4020) to the output configuration (MT Manager, or let incline configure the device: configure = true)",
                self.mtdata2_seen
            ));
        }
        if self.mtdata2_seen == 0 && self.legacy_mtdata > 0 {
            return Some(
                "the device sends legacy MTData (0x32) messages: switch it to MTData2 output with Acceleration (0x4020), or set configure = true".to_string(),
            );
        }
        if let Some(code) = self.last_device_error {
            return Some(format!(
                "the Xsens device reported error {code} while streaming ({}): lower rate_hz or raise the baud rate if data overflowed",
                error_code_text(code)
            ));
        }
        if self.with_acc > 0 && self.with_counter == 0 {
            return Some(
                "MTData2 messages carry no PacketCounter (0x1020): add it to the output configuration so that lost samples can be counted".to_string(),
            );
        }
        None
    }
}

/// DeviceID's data as text: 4 bytes (MTi 1, 10, 100 and 600 series) or 8
/// (newer), big-endian, in hex; `None` for any other length.
fn device_id_text(data: &[u8]) -> Option<String> {
    match data.len() {
        4 => Some(format!(
            "xsens-{:08X}",
            u32::from_be_bytes(data.try_into().ok()?)
        )),
        8 => Some(format!(
            "xsens-{:016X}",
            u64::from_be_bytes(data.try_into().ok()?)
        )),
        _ => None,
    }
}

/// Every sample in `bytes` (a whole capture), decoded passively (no
/// configuration exchange), with what was rejected.
pub fn decode_samples(bytes: &[u8]) -> (Vec<DeviceSample>, Rejections) {
    let mut dec = XbusDecoder::passive();
    let mut out = Vec::new();
    let mut ignored = Vec::new();
    dec.push(bytes, &mut out, &mut ignored);
    dec.finish(&mut out);
    (out, dec.rejections().clone())
}
