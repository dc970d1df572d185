//! The device side: the emulated MTi ([`super`] has what it answers).

use super::*;
use crate::stream::{DeviceModel, Rejections};

/// The device identifier the model reports (an MTi-3-style id).
pub const EMULATED_DEVICE_ID: u32 = 0x0370_1A2B;
/// The product code the model reports.
pub const EMULATED_PRODUCT_CODE: &str = "MTi-3-8A7G6";

/// An emulated MTi (see the module documentation).
#[derive(Debug, Clone)]
pub struct XbusDevice {
    framer: FrameDecoder,
    rejections: Rejections,
    measuring: bool,
    config: Vec<OutputConfigItem>,
    rate_hz: u16,
    packet_counter: u16,
    sample_time_fine: u32,
    stf_origin: u32,
    sample_index: u64,
    temperature_c: f64,
    device_id: u32,
}

impl Default for XbusDevice {
    fn default() -> Self {
        Self::new()
    }
}

impl XbusDevice {
    /// A device just powered up: measuring with PacketCounter,
    /// SampleTimeFine, Acceleration and RateOfTurn (Float32) at 100 Hz.
    pub fn new() -> Self {
        let settings = XbusSettings::default();
        Self::with_output_configuration(settings.output_configuration())
    }

    /// A measuring device with a stored output configuration `config`.
    pub fn with_output_configuration(config: Vec<OutputConfigItem>) -> Self {
        let mut d = Self {
            framer: FrameDecoder::new(),
            rejections: Rejections::default(),
            measuring: true,
            config: Vec::new(),
            rate_hz: 100,
            packet_counter: 0,
            sample_time_fine: 0,
            stf_origin: 0,
            sample_index: 0,
            temperature_c: 25.0,
            device_id: EMULATED_DEVICE_ID,
        };
        d.adopt(config);
        d
    }

    /// The same device but in configuration mode (as after a WakeUpAck).
    pub fn in_config_mode(mut self) -> Self {
        self.measuring = false;
        self
    }

    /// The current output configuration.
    pub fn output_configuration(&self) -> &[OutputConfigItem] {
        &self.config
    }

    /// Sets the next PacketCounter (e.g. near its wrap, for tests).
    pub fn set_packet_counter(&mut self, value: u16) {
        self.packet_counter = value;
    }

    /// Sets the next SampleTimeFine, ticks.
    pub fn set_sample_time_fine(&mut self, ticks: u32) {
        self.sample_time_fine = ticks;
        self.stf_origin = ticks;
        self.sample_index = 0;
    }

    /// Sets the temperature the device reports, degrees Celsius.
    pub fn set_temperature(&mut self, celsius: f64) {
        self.temperature_c = celsius;
    }

    /// Bytes from the host that were not valid frames.
    pub fn rejections(&self) -> &Rejections {
        &self.rejections
    }

    /// Writes the WakeUp message a device sends at power-up.
    pub fn wake_up(&self, to_host: &mut Vec<u8>) {
        encode_frame(mid::WAKE_UP, &[], to_host);
    }

    fn adopt(&mut self, config: Vec<OutputConfigItem>) {
        self.rate_hz = config
            .iter()
            .filter_map(OutputConfigItem::rate_hz)
            .filter(|r| *r > 0)
            .max()
            .unwrap_or(100);
        self.config = config;
        self.stf_origin = self.sample_time_fine;
        self.sample_index = 0;
    }

    fn error(code: u8, to_host: &mut Vec<u8>) {
        encode_frame(mid::ERROR, &[code], to_host);
    }

    fn on_message(&mut self, m: &XbusMessage, to_host: &mut Vec<u8>) {
        match m.mid {
            mid::GO_TO_CONFIG => {
                self.measuring = false;
                encode_frame(mid::GO_TO_CONFIG_ACK, &[], to_host);
            }
            mid::GO_TO_MEASUREMENT => {
                self.measuring = true;
                encode_frame(mid::GO_TO_MEASUREMENT_ACK, &[], to_host);
            }
            mid::WAKE_UP_ACK => self.measuring = false,
            mid::RESET => {
                encode_frame(mid::RESET_ACK, &[], to_host);
                // Reboots into measurement mode.
                self.measuring = true;
            }
            mid::REQ_DID => encode_frame(mid::DEVICE_ID, &self.device_id.to_be_bytes(), to_host),
            mid::REQ_PRODUCT_CODE => {
                encode_frame(mid::PRODUCT_CODE, EMULATED_PRODUCT_CODE.as_bytes(), to_host)
            }
            mid::REQ_FW_REV => {
                let mut d = vec![1, 12, 0];
                d.extend_from_slice(&42u32.to_be_bytes());
                d.extend_from_slice(&4711u32.to_be_bytes());
                encode_frame(mid::FIRMWARE_REV, &d, to_host);
            }
            mid::REQ_BAUDRATE if m.data.is_empty() => {
                // 0x02: 115200 bit/s.
                encode_frame(mid::BAUDRATE_ACK, &[0x02], to_host);
            }
            mid::SET_OUTPUT_CONFIGURATION => {
                if m.data.is_empty() {
                    let mut d = Vec::new();
                    encode_output_configuration(&self.config, &mut d);
                    encode_frame(mid::SET_OUTPUT_CONFIGURATION_ACK, &d, to_host);
                    return;
                }
                if self.measuring {
                    return Self::error(4, to_host);
                }
                let Some(items) = parse_output_configuration(&m.data) else {
                    return Self::error(33, to_host);
                };
                let valid = items.iter().all(|i| {
                    i.id.type_name().is_some()
                        && (i.rate == RATE_EVERY_MESSAGE || (1..=2000).contains(&i.rate))
                });
                if !valid || items.len() > 32 {
                    return Self::error(33, to_host);
                }
                let mut d = Vec::new();
                encode_output_configuration(&items, &mut d);
                self.adopt(items);
                encode_frame(mid::SET_OUTPUT_CONFIGURATION_ACK, &d, to_host);
            }
            _ => Self::error(4, to_host),
        }
    }
}

impl DeviceModel for XbusDevice {
    fn on_host_bytes(&mut self, bytes: &[u8], to_host: &mut Vec<u8>) {
        let mut msgs = Vec::new();
        self.framer.push(bytes, &mut self.rejections, &mut msgs);
        for m in &msgs {
            self.on_message(m, to_host);
        }
    }

    fn is_streaming(&self) -> bool {
        self.measuring
    }

    fn rate_hz(&self) -> f64 {
        f64::from(self.rate_hz)
    }

    /// One MTData2 with the configured items (those the model can produce:
    /// PacketCounter, SampleTimeFine, Acceleration, RateOfTurn when `gyr` is
    /// given, Temperature, StatusWord/StatusByte; others are left out), each
    /// at its configured rate. Nothing is written in configuration mode.
    fn encode_sample(&mut self, acc: [f64; 3], gyr: Option<[f64; 3]>, to_host: &mut Vec<u8>) {
        use Mtdata2Value as V;
        if !self.measuring {
            return;
        }
        let n = self.sample_index;
        let base = u64::from(self.rate_hz.max(1));
        let mut items = Vec::with_capacity(self.config.len());
        for c in &self.config {
            // An item at a lower rate appears when its own clock ticks.
            let due = match c.rate_hz() {
                None => true,
                Some(r) if u64::from(r) >= base => true,
                Some(r) => n == 0 || (n * u64::from(r)) / base != ((n - 1) * u64::from(r)) / base,
            };
            if !due {
                continue;
            }
            let value = match c.id.data_type() {
                data_type::PACKET_COUNTER => V::PacketCounter(self.packet_counter),
                data_type::SAMPLE_TIME_FINE => V::SampleTimeFine(self.sample_time_fine),
                data_type::ACCELERATION => V::Acceleration(acc),
                data_type::RATE_OF_TURN => match gyr {
                    Some(w) => V::RateOfTurn(w),
                    None => continue,
                },
                data_type::TEMPERATURE => V::Temperature(self.temperature_c),
                data_type::STATUS_WORD => V::StatusWord(0),
                data_type::STATUS_BYTE => V::StatusByte(0),
                _ => continue,
            };
            items.push(Mtdata2Item { id: c.id, value });
        }
        let mut data = Vec::new();
        encode_mtdata2(&items, &mut data);
        encode_frame(mid::MTDATA2, &data, to_host);
        self.packet_counter = self.packet_counter.wrapping_add(1);
        self.sample_index += 1;
        let ticks = (self.sample_index * 10_000) / base;
        self.sample_time_fine = self.stf_origin.wrapping_add(ticks as u32);
    }

    fn set_device_id(&mut self, id: u32) -> bool {
        self.device_id = id;
        true
    }
}
