//! The registry of live-device protocols: a protocol's name and settings in,
//! its host-side [`Protocol`] (for acquisition and `incline decode`) or its
//! [`DeviceModel`] (for `incline emulate`) out.
//!
//! Why one place: the station file, the command line and the emulators all
//! name protocols the same way (`xbus`, `shimmer`, `hid-sensor`, `line`) and
//! take the same settings tables, so a new protocol is added here once.

use serde::Deserialize;

use crate::hid_sensor::{HidSensorDecoder, HidSensorDevice, HidSensorSettings};
use crate::line::{LineDecoder, LineDevice, LineSettings};
use crate::shimmer::{ShimmerDecoder, ShimmerDevice, ShimmerDeviceConfig, ShimmerSettings};
use crate::stream::{DeviceModel, Protocol};
use crate::xbus::{XbusDecoder, XbusDevice, XbusSettings};

/// The protocols incline speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProtocolKind {
    /// Xsens MTi, Xbus over serial.
    Xbus,
    /// Shimmer3 LogAndStream over Bluetooth serial.
    Shimmer,
    /// HID Sensor Accelerometer 3D (USB-HID reports).
    HidSensor,
    /// A text line per sample (DIY wearables).
    Line,
}

impl ProtocolKind {
    /// Every protocol.
    pub const ALL: [ProtocolKind; 4] = [
        ProtocolKind::Xbus,
        ProtocolKind::Shimmer,
        ProtocolKind::HidSensor,
        ProtocolKind::Line,
    ];

    /// The protocol's name on the command line and in station files.
    pub const fn name(self) -> &'static str {
        match self {
            ProtocolKind::Xbus => "xbus",
            ProtocolKind::Shimmer => "shimmer",
            ProtocolKind::HidSensor => "hid-sensor",
            ProtocolKind::Line => "line",
        }
    }

    /// Whether the protocol runs over a serial port (all but HID).
    pub const fn is_serial(self) -> bool {
        !matches!(self, ProtocolKind::HidSensor)
    }

    /// The protocol's settings with every default.
    pub fn default_settings(self) -> ProtocolSettings {
        match self {
            ProtocolKind::Xbus => ProtocolSettings::Xbus(XbusSettings::default()),
            ProtocolKind::Shimmer => ProtocolSettings::Shimmer(ShimmerSettings::default()),
            ProtocolKind::HidSensor => ProtocolSettings::HidSensor(HidSensorSettings::default()),
            ProtocolKind::Line => ProtocolSettings::Line(LineSettings::default()),
        }
    }
}

impl std::fmt::Display for ProtocolKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ProtocolKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ProtocolKind::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                format!("unknown protocol {s:?}: one of xbus, shimmer, hid-sensor, line")
            })
    }
}

/// A protocol with its settings.
#[derive(Debug, Clone, PartialEq)]
pub enum ProtocolSettings {
    /// Xbus settings.
    Xbus(XbusSettings),
    /// Shimmer settings.
    Shimmer(ShimmerSettings),
    /// HID sensor settings.
    HidSensor(HidSensorSettings),
    /// Line protocol settings.
    Line(LineSettings),
}

/// Why a protocol's settings cannot make a decoder or a device.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// Xbus settings that cannot work.
    #[error(transparent)]
    Xbus(#[from] crate::xbus::XbusSettingsError),
    /// Shimmer settings that cannot work.
    #[error(transparent)]
    Shimmer(#[from] crate::shimmer::ShimmerSettingsError),
    /// Line protocol settings that cannot work.
    #[error(transparent)]
    Line(#[from] crate::line::LineSettingsError),
    /// The HID decoder is made from the device's report descriptor, and
    /// there is none.
    #[error("hid-sensor needs the device's report descriptor")]
    NoHidDescriptor,
}

impl ProtocolSettings {
    /// Which protocol.
    pub fn kind(&self) -> ProtocolKind {
        match self {
            ProtocolSettings::Xbus(_) => ProtocolKind::Xbus,
            ProtocolSettings::Shimmer(_) => ProtocolKind::Shimmer,
            ProtocolSettings::HidSensor(_) => ProtocolKind::HidSensor,
            ProtocolSettings::Line(_) => ProtocolKind::Line,
        }
    }

    /// Reads `kind`'s settings from any serde source (a station file's
    /// settings table); unknown keys are refused with their name.
    pub fn deserialize<'de, D: serde::Deserializer<'de>>(
        kind: ProtocolKind,
        d: D,
    ) -> Result<Self, D::Error> {
        Ok(match kind {
            ProtocolKind::Xbus => ProtocolSettings::Xbus(XbusSettings::deserialize(d)?),
            ProtocolKind::Shimmer => ProtocolSettings::Shimmer(ShimmerSettings::deserialize(d)?),
            ProtocolKind::HidSensor => {
                ProtocolSettings::HidSensor(HidSensorSettings::deserialize(d)?)
            }
            ProtocolKind::Line => ProtocolSettings::Line(LineSettings::deserialize(d)?),
        })
    }

    /// Settings that cannot work, said in words naming the key.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        match self {
            ProtocolSettings::Xbus(s) => Ok(s.validate()?),
            ProtocolSettings::Shimmer(s) => Ok(ShimmerDecoder::new(s.clone()).map(|_| ())?),
            ProtocolSettings::HidSensor(_) => Ok(()),
            ProtocolSettings::Line(s) => Ok(s.validate()?),
        }
    }

    /// The host side of the protocol, as acquisition runs it: with the
    /// configuration exchange where the settings ask for it. HID needs the
    /// device's report descriptor.
    pub fn host(&self, hid_descriptor: Option<&[u8]>) -> Result<Box<dyn Protocol>, ProtocolError> {
        Ok(match self {
            ProtocolSettings::Xbus(s) => {
                s.validate()?;
                Box::new(XbusDecoder::new(s.clone()))
            }
            ProtocolSettings::Shimmer(s) => Box::new(ShimmerDecoder::new(s.clone())?),
            ProtocolSettings::HidSensor(s) => {
                let d = hid_descriptor.ok_or(ProtocolError::NoHidDescriptor)?;
                Box::new(HidSensorDecoder::new(d, s.clone()))
            }
            ProtocolSettings::Line(s) => Box::new(LineDecoder::new(s.clone())?),
        })
    }

    /// The host side for a recorded byte stream: nothing is sent, what
    /// arrives is decoded (Xbus passive; Shimmer learns its layout from the
    /// inquiry response in the stream, or from `channels`/`rate_hz`).
    pub fn passive(
        &self,
        hid_descriptor: Option<&[u8]>,
    ) -> Result<Box<dyn Protocol>, ProtocolError> {
        match self {
            ProtocolSettings::Xbus(s) => {
                let mut s = s.clone();
                s.configure = false;
                ProtocolSettings::Xbus(s).host(None)
            }
            ProtocolSettings::Shimmer(s) => {
                let mut s = s.clone();
                s.configure = false;
                ProtocolSettings::Shimmer(s).host(None)
            }
            other => other.host(hid_descriptor),
        }
    }

    /// The device side, for an emulator: a device that speaks the protocol
    /// at `rate_hz` where the protocol lets the device choose (Xbus and
    /// Shimmer devices are configured by the host or keep their own
    /// defaults).
    pub fn device(&self, rate_hz: f64) -> Result<Box<dyn DeviceModel>, ProtocolError> {
        Ok(match self {
            ProtocolSettings::Xbus(_) => Box::new(XbusDevice::new()),
            ProtocolSettings::Shimmer(_) => Box::new(ShimmerDevice::new(ShimmerDeviceConfig {
                rate_hz,
                ..ShimmerDeviceConfig::default()
            })),
            ProtocolSettings::HidSensor(_) => Box::new(HidSensorDevice::new(rate_hz)),
            ProtocolSettings::Line(s) => {
                let mut s = s.clone();
                if s.rate_hz.is_none() {
                    s.rate_hz = Some(rate_hz);
                }
                Box::new(LineDevice::new(s)?)
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for k in ProtocolKind::ALL {
            assert_eq!(k.name().parse::<ProtocolKind>(), Ok(k));
        }
        assert!("usb".parse::<ProtocolKind>().is_err());
    }

    #[test]
    fn every_protocol_builds_host_and_device() {
        for k in ProtocolKind::ALL {
            let s = k.default_settings();
            assert_eq!(s.kind(), k);
            s.validate().unwrap();
            let d = s.device(100.0).unwrap();
            assert!(d.rate_hz() > 0.0);
            let desc = crate::hid_sensor::ACCEL_DESCRIPTOR;
            let h = s.host(Some(desc)).unwrap();
            assert_eq!(h.name(), k.name());
            s.passive(Some(desc)).unwrap();
        }
    }
}
