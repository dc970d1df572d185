//! The serial [`Link`]: a port by path (prefer the stable
//! `/dev/serial/by-id/...` names; a Bluetooth SPP port is `/dev/rfcommN`),
//! opened exclusively in raw mode at the configured baud rate and framing,
//! through `serialport` without libudev.

use std::io::{Read, Write};
use std::path::PathBuf;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use serialport::{DataBits, FlowControl, Parity, SerialPort, StopBits, TTYPort};

use crate::live::{Link, LinkClosed, ReadOutcome};

/// How long one read waits for bytes before it reports [`ReadOutcome::Idle`].
pub const POLL_PERIOD: Duration = Duration::from_millis(50);

/// A serial port's settings (a station file's serial sensor keys).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SerialSettings {
    /// The port, e.g. `/dev/serial/by-id/usb-Xsens_MTi-...-if00`.
    pub port: PathBuf,
    /// Baud rate (Xsens MTi and Shimmer3 default: 115200).
    pub baud: u32,
    /// Data bits: 5, 6, 7 or 8.
    pub data_bits: u8,
    /// Parity: `none`, `odd` or `even`.
    pub parity: String,
    /// Stop bits: 1 or 2.
    pub stop_bits: u8,
    /// Flow control: `none`, `software` or `hardware`.
    pub flow_control: String,
}

impl SerialSettings {
    /// 8N1 without flow control at `baud`.
    pub fn new(port: PathBuf, baud: u32) -> Self {
        Self {
            port,
            baud,
            data_bits: 8,
            parity: "none".into(),
            stop_bits: 1,
            flow_control: "none".into(),
        }
    }

    /// The framing as `serialport` values; an error names the bad setting.
    pub fn framing(&self) -> Result<(DataBits, Parity, StopBits, FlowControl), FramingError> {
        let data_bits = match self.data_bits {
            5 => DataBits::Five,
            6 => DataBits::Six,
            7 => DataBits::Seven,
            8 => DataBits::Eight,
            n => return Err(FramingError::DataBits(n)),
        };
        let parity = match self.parity.to_ascii_lowercase().as_str() {
            "none" => Parity::None,
            "odd" => Parity::Odd,
            "even" => Parity::Even,
            _ => return Err(FramingError::Parity(self.parity.clone())),
        };
        let stop_bits = match self.stop_bits {
            1 => StopBits::One,
            2 => StopBits::Two,
            n => return Err(FramingError::StopBits(n)),
        };
        let flow = match self.flow_control.to_ascii_lowercase().as_str() {
            "none" => FlowControl::None,
            "software" => FlowControl::Software,
            "hardware" => FlowControl::Hardware,
            _ => return Err(FramingError::FlowControl(self.flow_control.clone())),
        };
        if self.baud == 0 {
            return Err(FramingError::Baud);
        }
        Ok((data_bits, parity, stop_bits, flow))
    }
}

/// Serial framing that cannot work: the setting (its key in the station
/// file, [`FramingError::key`]) and what to give instead.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FramingError {
    /// Not 5 to 8 data bits.
    #[error("data_bits = {0}: use 5, 6, 7 or 8")]
    DataBits(u8),
    /// An unknown parity.
    #[error("parity = {0:?}: use \"none\", \"odd\" or \"even\"")]
    Parity(String),
    /// Not 1 or 2 stop bits.
    #[error("stop_bits = {0}: use 1 or 2")]
    StopBits(u8),
    /// An unknown flow control.
    #[error("flow_control = {0:?}: use \"none\", \"software\" or \"hardware\"")]
    FlowControl(String),
    /// A baud rate of 0.
    #[error("baud = 0: give the device's baud rate (e.g. 115200)")]
    Baud,
}

impl FramingError {
    /// The setting's key (`data_bits`, `parity`, `stop_bits`,
    /// `flow_control`, `baud`).
    pub fn key(&self) -> &'static str {
        match self {
            FramingError::DataBits(_) => "data_bits",
            FramingError::Parity(_) => "parity",
            FramingError::StopBits(_) => "stop_bits",
            FramingError::FlowControl(_) => "flow_control",
            FramingError::Baud => "baud",
        }
    }
}

/// A serial port as a [`Link`].
pub struct SerialLink {
    settings: SerialSettings,
    port: Option<TTYPort>,
}

impl SerialLink {
    /// A link to the port of `settings` (not opened yet). Bad framing is a
    /// configuration error.
    pub fn new(settings: SerialSettings) -> anyhow::Result<Self> {
        settings.framing().map_err(|e| {
            incline_process::config_err(anyhow::anyhow!(
                "serial port {}: {e}",
                settings.port.display()
            ))
        })?;
        Ok(Self {
            settings,
            port: None,
        })
    }
}

impl Link for SerialLink {
    fn describe(&self) -> String {
        self.settings.port.display().to_string()
    }

    fn open(&mut self) -> anyhow::Result<()> {
        let (data_bits, parity, stop_bits, flow) = self.settings.framing()?;
        let path = self.settings.port.to_string_lossy().into_owned();
        let mut port = serialport::new(path, self.settings.baud)
            .data_bits(data_bits)
            .parity(parity)
            .stop_bits(stop_bits)
            .flow_control(flow)
            .timeout(POLL_PERIOD)
            .open_native()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        // Exclusive: a second station (or a terminal program) cannot steal
        // bytes from this one.
        port.set_exclusive(true)
            .map_err(|e| anyhow::anyhow!("exclusive open: {e}"))?;
        // Stale bytes from before this connection would be decoded as if
        // they were new.
        let _ = port.clear(serialport::ClearBuffer::Input);
        self.port = Some(port);
        Ok(())
    }

    fn close(&mut self) {
        self.port = None;
    }

    fn read(&mut self, buf: &mut [u8]) -> ReadOutcome {
        let Some(port) = &mut self.port else {
            return ReadOutcome::Closed(LinkClosed::NotOpen);
        };
        match port.read(buf) {
            Ok(0) => ReadOutcome::Closed(LinkClosed::HungUp),
            Ok(n) => ReadOutcome::Data(n),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => ReadOutcome::Idle,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => ReadOutcome::Idle,
            Err(e) => ReadOutcome::Closed(LinkClosed::Io(e)),
        }
    }

    fn write(&mut self, data: &[u8]) -> std::io::Result<()> {
        let Some(port) = &mut self.port else {
            return Err(std::io::Error::new(
                std::io::ErrorKind::NotConnected,
                "not open",
            ));
        };
        port.write_all(data)
    }
}

/// A serial port the system knows, for `incline devices`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PortInfo {
    /// Device path (`/dev/ttyUSB0`), and its stable `/dev/serial/by-id`
    /// names where udev made them.
    pub path: String,
    /// Stable names pointing at it.
    pub by_id: Vec<String>,
    /// `USB vid:pid serial manufacturer product`, or the port type.
    pub description: String,
}

/// Lists the serial ports (found through /sys, no libudev), with their
/// `/dev/serial/by-id` names.
pub fn list_ports() -> Vec<PortInfo> {
    let by_id = by_id_links();
    let mut out = Vec::new();
    for p in serialport::available_ports().unwrap_or_default() {
        let description = match &p.port_type {
            serialport::SerialPortType::UsbPort(u) => format!(
                "USB {:04x}:{:04x}{}{}{}",
                u.vid,
                u.pid,
                u.serial_number
                    .as_deref()
                    .map(|s| format!(" serial {s}"))
                    .unwrap_or_default(),
                u.manufacturer
                    .as_deref()
                    .map(|s| format!(" {s}"))
                    .unwrap_or_default(),
                u.product
                    .as_deref()
                    .map(|s| format!(" {s}"))
                    .unwrap_or_default(),
            ),
            serialport::SerialPortType::BluetoothPort => "Bluetooth".into(),
            serialport::SerialPortType::PciPort => "PCI".into(),
            serialport::SerialPortType::Unknown => "unknown type".into(),
        };
        let names = by_id
            .iter()
            .filter(|(_, target)| *target == p.port_name)
            .map(|(link, _)| link.clone())
            .collect();
        out.push(PortInfo {
            path: p.port_name,
            by_id: names,
            description,
        });
    }
    out
}

fn by_id_links() -> Vec<(String, String)> {
    let Ok(dir) = std::fs::read_dir("/dev/serial/by-id") else {
        return Vec::new();
    };
    dir.filter_map(|e| e.ok())
        .filter_map(|e| {
            let link = e.path();
            let target = std::fs::canonicalize(&link).ok()?;
            Some((link.display().to_string(), target.display().to_string()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_framing_names_its_key() {
        let good = SerialSettings::new("/dev/ttyUSB0".into(), 115_200);
        assert!(good.framing().is_ok());
        let cases = [
            (
                SerialSettings {
                    data_bits: 9,
                    ..good.clone()
                },
                "data_bits",
            ),
            (
                SerialSettings {
                    parity: "mark".into(),
                    ..good.clone()
                },
                "parity",
            ),
            (
                SerialSettings {
                    stop_bits: 3,
                    ..good.clone()
                },
                "stop_bits",
            ),
            (
                SerialSettings {
                    flow_control: "rts".into(),
                    ..good.clone()
                },
                "flow_control",
            ),
            (
                SerialSettings {
                    baud: 0,
                    ..good.clone()
                },
                "baud",
            ),
        ];
        for (s, key) in cases {
            let e = s.framing().err().map(|e| (e.key(), e.to_string()));
            let (k, text) = e.unwrap_or_default();
            assert_eq!(k, key);
            assert!(text.starts_with(&format!("{key} = ")), "{text}");
        }
    }
}
