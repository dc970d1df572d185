//! The USB-HID [`Link`]: a HID Sensor accelerometer chosen by vendor id,
//! product id and (optionally) serial number, read report by report. The
//! device is reached through a [`HidBackend`]: [`HidApiBackend`] (hidapi's
//! pure-Rust Linux backend on /dev/hidraw*, no system libraries) on a
//! station, [`FakeHidBackend`] (an emulated accelerometer in the same
//! process, pluggable and unpluggable) in tests, since there is no USB
//! hardware and no /dev/uhid here.
//!
//! Linux's hid-sensor-hub driver binds such devices for IIO; hidraw nodes
//! stay available beside it, so reading them here needs only read access to
//! /dev/hidraw* (a udev rule granting the station's user, see the README).

use std::time::{Duration, Instant};

use incline_devices::hid_sensor::{AccelLayout, HidSensorDevice, HidSensorSettings};
use incline_devices::stream::DeviceModel;

use crate::live::{Link, LinkClosed, ReadOutcome};

/// Which HID device: vendor and product id, and the serial number when
/// several identical devices are plugged in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HidSelector {
    /// USB vendor id.
    pub vendor_id: u16,
    /// USB product id.
    pub product_id: u16,
    /// Serial number (exact match), if given.
    pub serial: Option<String>,
}

impl std::fmt::Display for HidSelector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "hid {:04x}:{:04x}", self.vendor_id, self.product_id)?;
        if let Some(s) = &self.serial {
            write!(f, " serial {s}")?;
        }
        Ok(())
    }
}

impl std::str::FromStr for HidSelector {
    type Err = String;
    /// `VID:PID[:SERIAL]`, ids in hex (`0483:5740:ABC123`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let mut parts = s.splitn(3, ':');
        let hex = |p: Option<&str>, what: &str| -> Result<u16, String> {
            let p = p.ok_or_else(|| {
                format!("{s:?}: expected VID:PID[:SERIAL] (hex ids), {what} missing")
            })?;
            u16::from_str_radix(p.trim_start_matches("0x"), 16)
                .map_err(|_| format!("{s:?}: {what} {p:?} is not a 16-bit hex number"))
        };
        let vendor_id = hex(parts.next(), "vendor id")?;
        let product_id = hex(parts.next(), "product id")?;
        let serial = parts.next().filter(|p| !p.is_empty()).map(str::to_string);
        Ok(Self {
            vendor_id,
            product_id,
            serial,
        })
    }
}

/// Why a HID device could not be listed, opened, read or written. hidapi's
/// own errors are kept as their source.
#[derive(Debug, thiserror::Error)]
pub enum HidLinkError {
    /// hidapi could not start, or not list the devices.
    #[error("hidapi: {0}")]
    Api(#[source] hidapi::HidError),
    /// The device is not there (yet), or cannot be opened (permissions).
    #[error("opening {selector}: {source}")]
    Open {
        /// The device asked for.
        selector: String,
        /// hidapi's reason.
        source: hidapi::HidError,
    },
    /// Its report descriptor could not be read.
    #[error("reading the report descriptor: {0}")]
    Descriptor(#[source] hidapi::HidError),
    /// An input report could not be read (the device went away).
    #[error("reading an input report: {0}")]
    Read(#[source] hidapi::HidError),
    /// A Feature report could not be sent.
    #[error("sending a feature report: {0}")]
    Feature(#[source] hidapi::HidError),
    /// The emulated device is unplugged ([`FakeHidBackend`]).
    #[error("no such device (unplugged)")]
    Unplugged,
    /// The emulated device was unplugged while open.
    #[error("device disconnected")]
    Disconnected,
}

/// An open HID device.
pub trait HidDevice {
    /// The device's report descriptor.
    fn report_descriptor(&self) -> Result<Vec<u8>, HidLinkError>;
    /// Waits up to `timeout` for one input report; `Ok(0)` on timeout.
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, HidLinkError>;
    /// Sends a Feature report (first byte: the report id).
    fn send_feature_report(&mut self, data: &[u8]) -> Result<(), HidLinkError>;
}

/// Where HID devices come from.
pub trait HidBackend {
    /// Opens the device `sel` names; an error means "not there (yet)".
    fn open(&mut self, sel: &HidSelector) -> Result<Box<dyn HidDevice>, HidLinkError>;
}

/// hidapi (Linux native backend): the real devices.
pub struct HidApiBackend {
    api: Option<hidapi::HidApi>,
}

impl HidApiBackend {
    /// The backend; hidapi is initialised at the first open.
    pub fn new() -> Self {
        Self { api: None }
    }
}

impl Default for HidApiBackend {
    fn default() -> Self {
        Self::new()
    }
}

struct HidApiDevice(hidapi::HidDevice);

impl HidDevice for HidApiDevice {
    fn report_descriptor(&self) -> Result<Vec<u8>, HidLinkError> {
        let mut buf = vec![0u8; hidapi::MAX_REPORT_DESCRIPTOR_SIZE];
        let n = self
            .0
            .get_report_descriptor(&mut buf)
            .map_err(HidLinkError::Descriptor)?;
        buf.truncate(n);
        Ok(buf)
    }

    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, HidLinkError> {
        let ms = i32::try_from(timeout.as_millis()).unwrap_or(i32::MAX);
        self.0.read_timeout(buf, ms).map_err(HidLinkError::Read)
    }

    fn send_feature_report(&mut self, data: &[u8]) -> Result<(), HidLinkError> {
        self.0
            .send_feature_report(data)
            .map_err(HidLinkError::Feature)
    }
}

impl HidBackend for HidApiBackend {
    fn open(&mut self, sel: &HidSelector) -> Result<Box<dyn HidDevice>, HidLinkError> {
        let api = match &mut self.api {
            Some(api) => {
                api.refresh_devices().map_err(HidLinkError::Api)?;
                api
            }
            None => self
                .api
                .insert(hidapi::HidApi::new().map_err(HidLinkError::Api)?),
        };
        let dev = match &sel.serial {
            Some(sn) => api.open_serial(sel.vendor_id, sel.product_id, sn),
            None => api.open(sel.vendor_id, sel.product_id),
        }
        .map_err(|source| HidLinkError::Open {
            selector: sel.to_string(),
            source,
        })?;
        Ok(Box::new(HidApiDevice(dev)))
    }
}

/// A HID device as `incline devices` lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HidInfo {
    /// USB vendor id.
    pub vendor_id: u16,
    /// USB product id.
    pub product_id: u16,
    /// Serial number, if the device has one.
    pub serial: Option<String>,
    /// Product string.
    pub product: String,
    /// The hidraw path.
    pub path: String,
    /// HID usage page of its top-level collection.
    pub usage_page: u16,
}

/// HID devices that may be accelerometers (HID Sensor usage page 0x20, or
/// an unknown page: the report descriptor decides), for `incline devices`.
pub fn list_hid_sensors() -> Result<Vec<HidInfo>, HidLinkError> {
    let api = hidapi::HidApi::new().map_err(HidLinkError::Api)?;
    Ok(api
        .device_list()
        .filter(|d| d.usage_page() == 0x20 || d.usage_page() == 0)
        .map(|d| HidInfo {
            vendor_id: d.vendor_id(),
            product_id: d.product_id(),
            serial: d.serial_number().map(str::to_string),
            product: d.product_string().unwrap_or("").to_string(),
            path: d.path().to_string_lossy().into_owned(),
            usage_page: d.usage_page(),
        })
        .collect())
}

/// The motion of an emulated device: acceleration (m/s^2) at device time t.
pub type Motion = std::sync::Arc<dyn Fn(f64) -> [f64; 3] + Send + Sync>;

/// An emulated HID Sensor accelerometer in this process: reports of
/// simulated motion at the device's rate, with a schedule of unplugs.
pub struct FakeHidBackend {
    rate_hz: f64,
    motion: Motion,
    /// `(at_s, for_s)`: unplugged from `at_s` for `for_s` seconds after the
    /// backend was created.
    unplugs: Vec<(f64, f64)>,
    born: Instant,
}

impl FakeHidBackend {
    /// A device at `rate_hz` whose acceleration at device time t is
    /// `motion(t)`.
    pub fn new(rate_hz: f64, motion: Motion) -> Self {
        Self {
            rate_hz,
            motion,
            unplugs: Vec::new(),
            born: Instant::now(),
        }
    }

    /// Unplug the device at `at_s` for `for_s` seconds (from now).
    pub fn with_unplug(mut self, at_s: f64, for_s: f64) -> Self {
        self.unplugs.push((at_s, for_s));
        self
    }

    fn plugged_at(unplugs: &[(f64, f64)], born: Instant, now: Instant) -> bool {
        let t = now.duration_since(born).as_secs_f64();
        !unplugs.iter().any(|&(a, d)| t >= a && t < a + d)
    }
}

struct FakeHidDevice {
    model: HidSensorDevice,
    descriptor: Vec<u8>,
    period: Duration,
    next: Instant,
    n: u64,
    motion: Motion,
    unplugs: Vec<(f64, f64)>,
    born: Instant,
}

impl HidBackend for FakeHidBackend {
    fn open(&mut self, _sel: &HidSelector) -> Result<Box<dyn HidDevice>, HidLinkError> {
        if !Self::plugged_at(&self.unplugs, self.born, Instant::now()) {
            return Err(HidLinkError::Unplugged);
        }
        let model = HidSensorDevice::new(self.rate_hz);
        let descriptor = model.descriptor().to_vec();
        let period = Duration::from_secs_f64(1.0 / self.rate_hz.max(1.0));
        Ok(Box::new(FakeHidDevice {
            model,
            descriptor,
            period,
            next: Instant::now(),
            n: 0,
            motion: self.motion.clone(),
            unplugs: self.unplugs.clone(),
            born: self.born,
        }))
    }
}

impl HidDevice for FakeHidDevice {
    fn report_descriptor(&self) -> Result<Vec<u8>, HidLinkError> {
        Ok(self.descriptor.clone())
    }

    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, HidLinkError> {
        let now = Instant::now();
        if !FakeHidBackend::plugged_at(&self.unplugs, self.born, now) {
            return Err(HidLinkError::Disconnected);
        }
        if self.next > now {
            let wait = self.next - now;
            if wait > timeout {
                std::thread::sleep(timeout);
                return Ok(0);
            }
            std::thread::sleep(wait);
        }
        self.next += self.period;
        let t = self.n as f64 * self.period.as_secs_f64();
        self.n += 1;
        let acc = (self.motion)(t);
        let mut report = Vec::new();
        self.model.encode_sample(acc, None, &mut report);
        let n = report.len().min(buf.len());
        buf[..n].copy_from_slice(&report[..n]);
        Ok(n)
    }

    fn send_feature_report(&mut self, data: &[u8]) -> Result<(), HidLinkError> {
        let mut reply = Vec::new();
        self.model.on_host_bytes(data, &mut reply);
        Ok(())
    }
}

/// The HID [`Link`]: opens the device through its backend, reads its report
/// descriptor, and sets the report interval (and full power) with a Feature
/// report when the descriptor has those fields.
pub struct HidLink {
    backend: Box<dyn HidBackend>,
    selector: HidSelector,
    settings: HidSensorSettings,
    device: Option<Box<dyn HidDevice>>,
    descriptor: Option<Vec<u8>>,
}

impl HidLink {
    /// A link to the device `selector` names, through `backend`.
    pub fn new(
        backend: Box<dyn HidBackend>,
        selector: HidSelector,
        settings: HidSensorSettings,
    ) -> Self {
        Self {
            backend,
            selector,
            settings,
            device: None,
            descriptor: None,
        }
    }
}

impl Link for HidLink {
    fn describe(&self) -> String {
        self.selector.to_string()
    }

    fn open(&mut self) -> anyhow::Result<()> {
        let mut dev = self.backend.open(&self.selector)?;
        let descriptor = dev.report_descriptor()?;
        if let Ok(layout) = AccelLayout::from_descriptor(&descriptor) {
            if let Some(report) = layout.feature_report(&self.settings, None) {
                if let Err(e) = dev.send_feature_report(&report) {
                    tracing::warn!(
                        device = %self.selector,
                        error = %e,
                        "setting the report interval failed: reading at the device's rate"
                    );
                }
            }
        }
        self.descriptor = Some(descriptor);
        self.device = Some(dev);
        Ok(())
    }

    fn close(&mut self) {
        self.device = None;
    }

    fn read(&mut self, buf: &mut [u8]) -> ReadOutcome {
        let Some(dev) = &mut self.device else {
            return ReadOutcome::Closed(LinkClosed::NotOpen);
        };
        match dev.read_timeout(buf, crate::serial::POLL_PERIOD) {
            Ok(0) => ReadOutcome::Idle,
            Ok(n) => ReadOutcome::Data(n),
            Err(e) => ReadOutcome::Closed(LinkClosed::Device(Box::new(e))),
        }
    }

    fn write(&mut self, data: &[u8]) -> std::io::Result<()> {
        // HID sensors take settings as Feature reports (sent on open), not
        // as a byte stream.
        let _ = data;
        Ok(())
    }

    fn hid_descriptor(&self) -> Option<Vec<u8>> {
        self.descriptor.clone()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::live::{LiveConfig, LiveTransport};
    use crate::Transport;
    use incline_devices::protocols::ProtocolSettings;
    use incline_layout::raw_flags;

    #[test]
    fn selector_parses_hex_ids_and_serial() {
        let s: HidSelector = "0483:5740:ABC123".parse().unwrap();
        assert_eq!((s.vendor_id, s.product_id), (0x0483, 0x5740));
        assert_eq!(s.serial.as_deref(), Some("ABC123"));
        let s: HidSelector = "0x1022:0001".parse().unwrap();
        assert_eq!((s.vendor_id, s.product_id, s.serial), (0x1022, 1, None));
        assert!("1022".parse::<HidSelector>().is_err());
        assert!("zz:01".parse::<HidSelector>().is_err());
    }

    #[test]
    fn fake_hid_device_unplugged_and_replugged_is_reconnected_with_a_gap() {
        let motion: Motion = std::sync::Arc::new(|t: f64| [9.81, 0.5 * t.sin(), 0.1]);
        let backend = FakeHidBackend::new(100.0, motion).with_unplug(0.3, 0.3);
        let sel = HidSelector {
            vendor_id: 0,
            product_id: 0,
            serial: None,
        };
        let link = HidLink::new(Box::new(backend), sel, HidSensorSettings::default());
        let mut cfg = LiveConfig::new(
            ProtocolSettings::HidSensor(HidSensorSettings::default()),
            "fake".into(),
        );
        cfg.reconnect_initial = Duration::from_millis(20);
        cfg.reconnect_max = Duration::from_millis(100);
        let mut t = LiveTransport::new(link, cfg).unwrap();
        let start = Instant::now();
        let mut samples = Vec::new();
        while start.elapsed() < Duration::from_millis(1200) {
            samples.push(t.next_sample().unwrap().unwrap());
        }
        let stats = t.stats();
        assert_eq!(stats.connects, 2, "{stats:?}");
        assert_eq!(stats.disconnects, 1, "{stats:?}");
        let gaps: Vec<_> = samples
            .iter()
            .enumerate()
            .filter(|(_, s)| s.flags & raw_flags::GAP_BEFORE != 0)
            .collect();
        assert_eq!(gaps.len(), 1, "one gap flagged");
        let i = gaps[0].0;
        let outage = samples[i].sample.t - samples[i - 1].sample.t;
        assert!(
            outage > 0.25 && outage < 0.6,
            "the outage shows on the timeline: {outage}"
        );
        // Values decoded from the descriptor's fields, within 0.01 g.
        let s = &samples[5];
        assert!((s.sample.acc[0] - 9.81).abs() < 0.1, "{:?}", s.sample.acc);
        // Time never goes back.
        assert!(samples.windows(2).all(|w| w[1].sample.t > w[0].sample.t));
    }
}
