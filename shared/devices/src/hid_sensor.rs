//! HID Sensor Accelerometer 3D: input reports decoded through the device's
//! own report descriptor.
//!
//! **What.** A USB (or I2C/Bluetooth) HID sensor describes its reports in a
//! *report descriptor*; an accelerometer is a collection with usage page
//! 0x20 (Sensors) and usage 0x73 (Accelerometer 3D) whose Input fields carry
//! usages 0x0453/0x0454/0x0455 (Acceleration X/Y/Z axis). This module parses
//! the descriptor ([`ReportDescriptor::parse`]), finds those fields
//! ([`AccelLayout::from_descriptor`]) and decodes each input report
//! ([`HidSensorDecoder`], a [`Protocol`]). [`HidSensorDevice`] is the fake
//! device (a [`DeviceModel`]) for the in-process HID transport.
//!
//! **Why from the descriptor.** Vendors order, size and scale the fields
//! differently (16-bit in 10^-2 g, 32-bit in 10^-4 m/s^2, a state byte
//! first or not, one report ID per sensor or one for several); the descriptor
//! is the only authority, so no offset is hard-coded here. The two bundled
//! descriptors ([`ACCEL_DESCRIPTOR`], [`SENSOR_HUB_DESCRIPTOR`]) differ in
//! all of these on purpose.
//!
//! **Format**: the descriptor's items, fields and units are
//! [`crate::hid_descriptor`]'s (HID 1.11 section 6.2.2); here, the Sensors
//! page (HID Usage Tables): acceleration with no Unit (the common case) or
//! the deprecated sensor unit code 0x1A is in g (Linux
//! `hid-sensor-attributes` does the same); Unit 0xE011 (SI linear,
//! length^1 time^-2) is m/s^2. Angular velocity with no Unit, 0x15 or
//! 0xF014 is deg/s; 0xF012 is rad/s. Sensor usages carry a modifier in the
//! high nibble of their 16-bit ID (0x1452 = Acceleration + Change
//! Sensitivity Abs): only unmodified data usages are samples. Properties
//! (report interval 0x030E, reporting state 0x0316, power state 0x0319,
//! sensor state 0x0201) live in Feature reports.
//!
//! **Reports, not a stream.** HID delivers whole reports: each
//! [`Protocol::push`] call must be exactly one input report (as read from
//! hidraw or `HidD_GetInputReport`), report ID included when the
//! descriptor uses IDs. A report of the wrong length (other than the
//! descriptor's longest input report, to which Windows pads) or with an
//! unknown report ID is rejected and counted (`"length"`, `"report_id"`).
//! HID sensor reports carry no sample counter: [`DeviceSample::counter`] is
//! the index of the report (rejected ones included, so a rejected report
//! shows as a missing sample) and `device_time_s` is `None`; the transport
//! stamps host time.
//!
//! The parser it uses is bounded (at most [`MAX_FIELDS`] fields,
//! [`MAX_REPORT_BYTES`] per report) and never panics.

use serde::Deserialize;

use crate::stream::{DeviceModel, DeviceSample, LinkState, Protocol, Rejections};
use crate::STANDARD_GRAVITY;

/// The Sensors usage page.
pub const PAGE_SENSOR: u16 = 0x20;

// The descriptor parser, re-exported: `hid_sensor::ReportDescriptor` and
// the rest keep their paths.
pub use crate::hid_descriptor::{
    Collection, Field, HidError, ReportDescriptor, ReportKind, MAX_FIELDS, MAX_REPORT_BYTES,
};

/// Sensor-page usages (page in the high 16 bits) this module uses.
pub mod usage {
    /// Sensor collection (a sensor hub's application collection).
    pub const SENSOR_COLLECTION: u32 = 0x0020_0001;
    /// Motion: Accelerometer 3D.
    pub const ACCELEROMETER_3D: u32 = 0x0020_0073;
    /// Motion: Gyrometer 3D.
    pub const GYROMETER_3D: u32 = 0x0020_0076;
    /// Property/data: Sensor State (named array).
    pub const SENSOR_STATE: u32 = 0x0020_0201;
    /// Data: Sensor Event (named array).
    pub const SENSOR_EVENT: u32 = 0x0020_0202;
    /// Property: Report Interval (ms).
    pub const REPORT_INTERVAL: u32 = 0x0020_030E;
    /// Property: Reporting State (named array).
    pub const REPORTING_STATE: u32 = 0x0020_0316;
    /// Property: Power State (named array).
    pub const POWER_STATE: u32 = 0x0020_0319;
    /// Data: Acceleration (the field whose modifiers make thresholds).
    pub const ACCELERATION: u32 = 0x0020_0452;
    /// Data: Acceleration X axis.
    pub const ACCELERATION_X: u32 = 0x0020_0453;
    /// Data: Acceleration Y axis.
    pub const ACCELERATION_Y: u32 = 0x0020_0454;
    /// Data: Acceleration Z axis.
    pub const ACCELERATION_Z: u32 = 0x0020_0455;
    /// Data: Angular Velocity.
    pub const ANGULAR_VELOCITY: u32 = 0x0020_0456;
    /// Data: Angular Velocity about X.
    pub const ANGULAR_VELOCITY_X: u32 = 0x0020_0457;
    /// Data: Angular Velocity about Y.
    pub const ANGULAR_VELOCITY_Y: u32 = 0x0020_0458;
    /// Data: Angular Velocity about Z.
    pub const ANGULAR_VELOCITY_Z: u32 = 0x0020_0459;
    /// Selector: sensor state Ready.
    pub const SENSOR_STATE_READY: u32 = 0x0020_0801;
    /// Selector: sensor event Data Updated.
    pub const SENSOR_EVENT_DATA_UPDATED: u32 = 0x0020_0813;
    /// Selector: reporting state All Events.
    pub const REPORTING_ALL_EVENTS: u32 = 0x0020_0841;
    /// Selector: power state D0 Full Power.
    pub const POWER_D0_FULL_POWER: u32 = 0x0020_0851;

    /// The usage without its sensor-page modifier (high nibble of the ID).
    pub fn base(usage: u32) -> u32 {
        if usage >> 16 == u32::from(super::PAGE_SENSOR) {
            usage & 0xFFFF_0FFF
        } else {
            usage
        }
    }

    /// The sensor-page modifier (0 = none, 1 = change sensitivity abs,
    /// 2 = max, 3 = min, ...); 0 off the sensor page.
    pub fn modifier(usage: u32) -> u8 {
        if usage >> 16 == u32::from(super::PAGE_SENSOR) {
            ((usage >> 12) & 0xF) as u8
        } else {
            0
        }
    }
}

/// HID Unit item values used by sensors.
pub mod unit {
    /// No unit given (the sensor's default: g for acceleration, deg/s for
    /// angular velocity).
    pub const NONE: u32 = 0;
    /// SI linear, length^1 time^-2: the sensor tables' m/s^2.
    pub const METERS_PER_SEC_SQRD: u32 = 0xE011;
    /// SI rotation, angle^1 time^-1: rad/s.
    pub const RADIANS_PER_SECOND: u32 = 0xF012;
    /// English rotation, angle^1 time^-1: deg/s.
    pub const DEGREES_PER_SECOND: u32 = 0xF014;
    /// Deprecated sensor unit code for g.
    pub const DEPRECATED_G: u32 = 0x1A;
    /// Deprecated sensor unit code for deg/s.
    pub const DEPRECATED_DEGREES_PER_SECOND: u32 = 0x15;
}

/// Three axis fields of one report and their scale to SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisFields {
    /// The X, Y, Z fields.
    pub fields: [Field; 3],
    /// SI units per raw count of each field (m/s^2 or rad/s).
    pub scale: [f64; 3],
    /// Their report ID.
    pub report_id: u8,
}

impl AxisFields {
    /// The three values in SI units from a report's data (after the ID).
    fn read(&self, data: &[u8]) -> Option<[f64; 3]> {
        let mut v = [0.0; 3];
        for ((out, f), s) in v.iter_mut().zip(&self.fields).zip(&self.scale) {
            *out = f.extract(data)? as f64 * s;
        }
        Some(v)
    }

    /// Writes three SI values (rounded, clamped to each field's range).
    fn write(&self, data: &mut [u8], v: [f64; 3]) {
        for ((x, f), s) in v.iter().zip(&self.fields).zip(&self.scale) {
            let (lo, hi) = f.raw_range();
            let raw = (x / s).round();
            let raw = if raw.is_nan() {
                0
            } else {
                (raw.clamp(lo as f64, hi as f64)) as i64
            };
            f.insert(data, raw);
        }
    }
}

/// Where an Accelerometer 3D's samples (and the properties to configure it)
/// are, from its report descriptor.
#[derive(Debug, Clone, PartialEq)]
pub struct AccelLayout {
    /// The parsed descriptor.
    pub descriptor: ReportDescriptor,
    /// Acceleration X/Y/Z (scale to m/s^2).
    pub acc: AxisFields,
    /// Length of the accelerometer's input report, bytes (ID included).
    pub report_len: usize,
    /// Angular velocity X/Y/Z (scale to rad/s) of a Gyrometer 3D in the same
    /// descriptor, when it has one with a supported unit.
    pub gyr: Option<AxisFields>,
    /// Feature field: report interval (ms × 10^exponent).
    pub report_interval: Option<Field>,
    /// Feature field: power state (selector array).
    pub power_state: Option<Field>,
    /// Feature field: reporting state (selector array).
    pub reporting_state: Option<Field>,
    /// Input fields the fake device fills (sensor state, sensor event).
    state_inputs: Vec<(Field, u32)>,
    /// The longest input report (Windows pads every report to it).
    max_input_len: usize,
}

const AXIS_NAMES: [&str; 3] = ["X", "Y", "Z"];

fn accel_unit_scale(unit: u32) -> Option<f64> {
    match unit {
        unit::NONE | unit::DEPRECATED_G => Some(STANDARD_GRAVITY),
        unit::METERS_PER_SEC_SQRD => Some(1.0),
        _ => None,
    }
}

fn gyro_unit_scale(unit: u32) -> Option<f64> {
    match unit {
        unit::NONE | unit::DEPRECATED_DEGREES_PER_SECOND | unit::DEGREES_PER_SECOND => {
            Some(std::f64::consts::PI / 180.0)
        }
        unit::RADIANS_PER_SECOND => Some(1.0),
        _ => None,
    }
}

/// Finds the X/Y/Z Input fields inside collection `c`: the axis usages, or
/// else three unmodified `data_usage` fields in order.
fn find_axes(
    d: &ReportDescriptor,
    c: usize,
    axes: [u32; 3],
    data_usage: u32,
) -> [Option<&Field>; 3] {
    let inside: Vec<&Field> = d
        .fields
        .iter()
        .filter(|f| f.kind == ReportKind::Input && f.is_variable() && d.is_inside(f, c))
        .collect();
    let mut found = [None; 3];
    for (slot, u) in found.iter_mut().zip(axes) {
        *slot = inside.iter().find(|f| f.usage == u).copied();
    }
    if found.iter().all(Option::is_none) {
        let generic: Vec<&Field> = inside
            .iter()
            .filter(|f| f.usage == data_usage)
            .copied()
            .collect();
        if generic.len() >= 3
            && generic
                .iter()
                .take(3)
                .all(|f| f.report_id == generic[0].report_id)
        {
            for (slot, f) in found.iter_mut().zip(generic) {
                *slot = Some(f);
            }
        }
    }
    found
}

fn describe_collections(d: &ReportDescriptor) -> String {
    let list: Vec<String> = d
        .collections
        .iter()
        .filter(|c| c.kind != 2)
        .take(12)
        .map(|c| {
            format!(
                "page 0x{:02X} usage 0x{:04X}",
                c.usage >> 16,
                c.usage & 0xFFFF
            )
        })
        .collect();
    if list.is_empty() {
        "none".to_string()
    } else {
        list.join(", ")
    }
}

impl AccelLayout {
    /// Parses `descriptor` and finds its accelerometer.
    pub fn from_descriptor(descriptor: &[u8]) -> Result<Self, HidError> {
        Self::from_parsed(ReportDescriptor::parse(descriptor)?)
    }

    /// Finds the accelerometer in a parsed descriptor.
    pub fn from_parsed(d: ReportDescriptor) -> Result<Self, HidError> {
        let accel_cols: Vec<usize> = d
            .collections
            .iter()
            .enumerate()
            .filter(|(_, c)| c.usage == usage::ACCELEROMETER_3D && c.kind != 2)
            .map(|(i, _)| i)
            .collect();
        if accel_cols.is_empty() {
            return Err(HidError::NoAccelerometer {
                collections: describe_collections(&d),
            });
        }
        let axes = [
            usage::ACCELERATION_X,
            usage::ACCELERATION_Y,
            usage::ACCELERATION_Z,
        ];
        let mut best: Option<(usize, [Option<&Field>; 3])> = None;
        for &c in &accel_cols {
            let found = find_axes(&d, c, axes, usage::ACCELERATION);
            let n = found.iter().filter(|f| f.is_some()).count();
            let better = best
                .as_ref()
                .is_none_or(|(_, b)| b.iter().filter(|f| f.is_some()).count() < n);
            if better {
                best = Some((c, found));
            }
        }
        let Some((col, found)) = best else {
            return Err(HidError::NoAccelerometer {
                collections: describe_collections(&d),
            });
        };
        let missing: Vec<String> = found
            .iter()
            .zip(axes)
            .zip(AXIS_NAMES)
            .filter(|((f, _), _)| f.is_none())
            .map(|((_, u), n)| format!("acceleration {n} axis (0x{:04X})", u & 0xFFFF))
            .collect();
        let [Some(fx), Some(fy), Some(fz)] = found else {
            return Err(HidError::MissingAxes {
                missing: missing.join(", "),
            });
        };
        let acc_fields = [fx.clone(), fy.clone(), fz.clone()];
        let ids = [fx.report_id, fy.report_id, fz.report_id];
        if ids[1] != ids[0] || ids[2] != ids[0] {
            return Err(HidError::AxesInSeveralReports { ids });
        }
        let mut acc_scale = [0.0; 3];
        for ((f, s), name) in acc_fields.iter().zip(acc_scale.iter_mut()).zip(AXIS_NAMES) {
            if f.bit_size == 0 || f.bit_size > 32 {
                return Err(HidError::UnsupportedField {
                    axis: name,
                    reason: format!("{} bits wide (1..=32 supported)", f.bit_size),
                });
            }
            let u = accel_unit_scale(f.unit).ok_or_else(|| HidError::UnsupportedField {
                axis: name,
                reason: format!(
                    "unit 0x{:X} is neither g (none, 0x1A) nor m/s^2 (0xE011)",
                    f.unit
                ),
            })?;
            *s = u * 10f64.powi(i32::from(f.unit_exponent));
        }
        let report_id = ids[0];
        let report_len = d
            .report_len(ReportKind::Input, report_id)
            .unwrap_or(usize::from(d.uses_report_ids));
        let acc = AxisFields {
            fields: acc_fields,
            scale: acc_scale,
            report_id,
        };

        // Gyrometer 3D, optional.
        let gyr_axes = [
            usage::ANGULAR_VELOCITY_X,
            usage::ANGULAR_VELOCITY_Y,
            usage::ANGULAR_VELOCITY_Z,
        ];
        let mut gyr = None;
        for (c, _) in d
            .collections
            .iter()
            .enumerate()
            .filter(|(_, c)| c.usage == usage::GYROMETER_3D && c.kind != 2)
        {
            if let [Some(x), Some(y), Some(z)] = find_axes(&d, c, gyr_axes, usage::ANGULAR_VELOCITY)
            {
                let fields = [x.clone(), y.clone(), z.clone()];
                if fields
                    .iter()
                    .any(|f| f.report_id != x.report_id || f.bit_size == 0 || f.bit_size > 32)
                {
                    continue;
                }
                let mut scale = [0.0; 3];
                let mut ok = true;
                for (f, s) in fields.iter().zip(scale.iter_mut()) {
                    match gyro_unit_scale(f.unit) {
                        Some(u) => *s = u * 10f64.powi(i32::from(f.unit_exponent)),
                        None => ok = false,
                    }
                }
                if ok {
                    gyr = Some(AxisFields {
                        fields,
                        scale,
                        report_id: x.report_id,
                    });
                    break;
                }
            }
        }

        let feature_in = |pred: &dyn Fn(&Field) -> bool| {
            d.fields
                .iter()
                .find(|f| f.kind == ReportKind::Feature && d.is_inside(f, col) && pred(f))
                .cloned()
        };
        let report_interval = feature_in(&|f| f.is_variable() && f.usage == usage::REPORT_INTERVAL);
        let power_state = feature_in(&|f| !f.is_variable() && d.meaning(f) == usage::POWER_STATE);
        let reporting_state =
            feature_in(&|f| !f.is_variable() && d.meaning(f) == usage::REPORTING_STATE);
        let mut state_inputs = Vec::new();
        for f in d.fields.iter().filter(|f| {
            f.kind == ReportKind::Input
                && f.report_id == report_id
                && !f.is_variable()
                && d.is_inside(f, col)
        }) {
            match d.meaning(f) {
                usage::SENSOR_STATE => state_inputs.push((f.clone(), usage::SENSOR_STATE_READY)),
                usage::SENSOR_EVENT => {
                    state_inputs.push((f.clone(), usage::SENSOR_EVENT_DATA_UPDATED))
                }
                _ => {}
            }
        }
        let max_input_len = d
            .report_ids(ReportKind::Input)
            .filter_map(|id| d.report_len(ReportKind::Input, id))
            .max()
            .unwrap_or(report_len);
        Ok(Self {
            descriptor: d,
            acc,
            report_len,
            gyr,
            report_interval,
            power_state,
            reporting_state,
            state_inputs,
            max_input_len,
        })
    }

    /// Whether the rate of turn arrives in the accelerometer's own report.
    pub fn gyr_in_accel_report(&self) -> bool {
        self.gyr
            .as_ref()
            .is_some_and(|g| g.report_id == self.acc.report_id)
    }

    /// The report ID of the Feature report holding the accelerometer's
    /// properties (report interval, else power or reporting state).
    pub fn feature_report_id(&self) -> Option<u8> {
        self.report_interval
            .as_ref()
            .or(self.power_state.as_ref())
            .or(self.reporting_state.as_ref())
            .map(|f| f.report_id)
    }

    /// The Feature report to SET so the sensor streams: report interval
    /// from `settings` (when given and the descriptor has the field), power
    /// state D0 Full Power and reporting state All Events (when the
    /// descriptor has them). Other fields keep their values from `current`
    /// (the report as read with GET_FEATURE, ID included) when it has the
    /// right ID and length; otherwise they are zero. `None` when the
    /// descriptor has none of these properties.
    pub fn feature_report(
        &self,
        settings: &HidSensorSettings,
        current: Option<&[u8]>,
    ) -> Option<Vec<u8>> {
        let id = self.feature_report_id()?;
        let len = self.descriptor.report_len(ReportKind::Feature, id)?;
        let ids = usize::from(self.descriptor.uses_report_ids);
        let mut buf = match current {
            Some(c) if c.len() == len && (ids == 0 || c.first() == Some(&id)) => c.to_vec(),
            _ => {
                let mut b = vec![0u8; len];
                if ids == 1 {
                    if let Some(first) = b.first_mut() {
                        *first = id;
                    }
                }
                b
            }
        };
        let data = buf.get_mut(ids..)?;
        if let (Some(ms), Some(f)) = (settings.report_interval_ms, self.report_interval.as_ref()) {
            if f.report_id == id {
                let (lo, hi) = f.raw_range();
                let raw = (f64::from(ms) / 10f64.powi(i32::from(f.unit_exponent))).round();
                f.insert(data, (raw.clamp(lo as f64, hi as f64)) as i64);
            }
        }
        for (field, sel) in [
            (self.power_state.as_ref(), usage::POWER_D0_FULL_POWER),
            (self.reporting_state.as_ref(), usage::REPORTING_ALL_EVENTS),
        ] {
            if let Some(f) = field.filter(|f| f.report_id == id) {
                if let Some(v) = f.selector_value(sel) {
                    f.insert(data, v);
                }
            }
        }
        Some(buf)
    }

    /// The report interval (ms) a Feature report sets, when it is the
    /// property report and has the field.
    pub fn report_interval_in(&self, feature: &[u8]) -> Option<f64> {
        let f = self.report_interval.as_ref()?;
        let ids = usize::from(self.descriptor.uses_report_ids);
        let len = self
            .descriptor
            .report_len(ReportKind::Feature, f.report_id)?;
        if feature.len() != len || (ids == 1 && feature.first() != Some(&f.report_id)) {
            return None;
        }
        let raw = f.extract(feature.get(ids..)?)?;
        Some(raw as f64 * 10f64.powi(i32::from(f.unit_exponent)))
    }
}

/// Settings of a HID sensor (the `[device]` table of a station file).
#[derive(Debug, Clone, PartialEq, Eq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HidSensorSettings {
    /// Report interval to set, ms (`None`, the default: leave the sensor's).
    pub report_interval_ms: Option<u32>,
}

/// Host side of a HID sensor accelerometer: one [`Protocol::push`] = one
/// input report. Passive: streaming as soon as the descriptor has an
/// accelerometer; the transport sends [`AccelLayout::feature_report`] itself
/// (SET_FEATURE is not a byte stream, so nothing goes to `to_device`).
#[derive(Debug, Clone)]
pub struct HidSensorDecoder {
    layout: Result<AccelLayout, HidError>,
    settings: HidSensorSettings,
    rejections: Rejections,
    next_index: u64,
    rejected_since_sample: u64,
    latest_gyr: Option<[f64; 3]>,
    ignored: u64,
}

impl HidSensorDecoder {
    /// A decoder for the device with this report descriptor. A descriptor
    /// without a usable accelerometer gives a decoder in
    /// [`LinkState::Failed`] whose [`Protocol::advice`] says why.
    pub fn new(descriptor: &[u8], settings: HidSensorSettings) -> Self {
        Self::from_result(AccelLayout::from_descriptor(descriptor), settings)
    }

    /// A decoder for an already found layout.
    pub fn from_layout(layout: AccelLayout, settings: HidSensorSettings) -> Self {
        Self::from_result(Ok(layout), settings)
    }

    fn from_result(layout: Result<AccelLayout, HidError>, settings: HidSensorSettings) -> Self {
        Self {
            layout,
            settings,
            rejections: Rejections::default(),
            next_index: 0,
            rejected_since_sample: 0,
            latest_gyr: None,
            ignored: 0,
        }
    }

    /// The layout, or why there is none.
    pub fn layout(&self) -> Result<&AccelLayout, &HidError> {
        self.layout.as_ref()
    }

    /// Input reports of the descriptor that carry no accelerometer data
    /// (other sensors of a hub), skipped without counting as rejections.
    pub fn ignored_reports(&self) -> u64 {
        self.ignored
    }

    fn reject(&mut self, reason: &'static str) {
        self.rejections.count(reason);
        self.next_index += 1;
        self.rejected_since_sample += 1;
    }
}

enum GyrSource {
    Report(Option<[f64; 3]>),
    Latest,
    None,
}

enum Outcome {
    Sample { acc: [f64; 3], gyr: GyrSource },
    Gyro(Option<[f64; 3]>),
    Ignored,
    Reject(&'static str),
}

/// What one input report is, for `layout`.
fn classify(layout: &AccelLayout, report: &[u8]) -> Outcome {
    let ids = layout.descriptor.uses_report_ids;
    let id = if ids {
        match report.first() {
            Some(id) => *id,
            None => return Outcome::Reject("length"),
        }
    } else {
        0
    };
    let len_ok = |want: usize| report.len() == want || report.len() == layout.max_input_len;
    let data = report.get(usize::from(ids)..).unwrap_or(&[]);
    if id == layout.acc.report_id {
        if !len_ok(layout.report_len) {
            return Outcome::Reject("length");
        }
        let Some(acc) = layout.acc.read(data) else {
            return Outcome::Reject("length");
        };
        let gyr = match layout.gyr.as_ref() {
            Some(g) if g.report_id == id => GyrSource::Report(g.read(data)),
            Some(_) => GyrSource::Latest,
            None => GyrSource::None,
        };
        return Outcome::Sample { acc, gyr };
    }
    let want = layout.descriptor.report_len(ReportKind::Input, id);
    if let Some(g) = layout.gyr.as_ref().filter(|g| g.report_id == id) {
        if !want.is_some_and(len_ok) {
            return Outcome::Reject("length");
        }
        return Outcome::Gyro(g.read(data));
    }
    match want {
        Some(w) if ids && len_ok(w) => Outcome::Ignored,
        Some(_) if ids => Outcome::Reject("length"),
        _ => Outcome::Reject("report_id"),
    }
}

impl Protocol for HidSensorDecoder {
    fn name(&self) -> &'static str {
        "hid-sensor"
    }

    fn on_connect(&mut self, _to_device: &mut Vec<u8>) {
        self.latest_gyr = None;
    }

    fn push(&mut self, report: &[u8], out: &mut Vec<DeviceSample>, _to_device: &mut Vec<u8>) {
        let outcome = match self.layout.as_ref() {
            Ok(layout) => classify(layout, report),
            Err(_) => Outcome::Reject("no_accelerometer"),
        };
        match outcome {
            Outcome::Sample { acc, gyr } => {
                let gyr = match gyr {
                    GyrSource::Report(g) => g,
                    GyrSource::Latest => self.latest_gyr.take(),
                    GyrSource::None => None,
                };
                let missing = self.rejected_since_sample;
                out.push(DeviceSample {
                    counter: self.next_index,
                    device_time_s: None,
                    acc: Some(acc),
                    gyr,
                    temperature_c: None,
                    missing_before: missing,
                    corrupt_before: missing > 0,
                });
                self.next_index += 1;
                self.rejected_since_sample = 0;
            }
            Outcome::Gyro(g) => self.latest_gyr = g,
            Outcome::Ignored => self.ignored += 1,
            Outcome::Reject(reason) => self.reject(reason),
        }
    }

    fn state(&self) -> LinkState {
        match &self.layout {
            Ok(_) => LinkState::Streaming,
            Err(e) => LinkState::Failed(e.to_string()),
        }
    }

    fn rejections(&self) -> &Rejections {
        &self.rejections
    }

    fn rate_hz(&self) -> Option<f64> {
        self.settings
            .report_interval_ms
            .filter(|ms| *ms > 0)
            .map(|ms| 1000.0 / f64::from(ms))
    }

    fn advice(&self) -> Option<String> {
        match &self.layout {
            Ok(_) => None,
            Err(e) => Some(format!(
                "{e}: this HID device is not a HID Sensor accelerometer, or its report descriptor was not read whole"
            )),
        }
    }
}

/// A HID sensor accelerometer's report descriptor, modelled on the
/// accelerometers of sensor hubs (e.g. the AMD Sensor Fusion Hub's): one
/// Physical collection Accelerometer 3D, report ID 1; Feature: report
/// interval (32-bit, ms), sensor state, power state, reporting state
/// (selector arrays); Input: sensor state, then X, Y, Z as 16-bit signed in
/// 10^-2 g (unit exponent 0x0E, no Unit). Input report: 8 bytes.
pub const ACCEL_DESCRIPTOR: &[u8] = &[
    0x05, 0x20, // Usage Page (Sensor)
    0x09, 0x73, // Usage (Accelerometer 3D)
    0xA1, 0x00, // Collection (Physical)
    0x85, 0x01, //   Report ID (1)
    // Feature report: properties.
    0x0A, 0x0E, 0x03, //   Usage (Report Interval)
    0x15, 0x00, //   Logical Minimum (0)
    0x27, 0xFF, 0xFF, 0xFF, 0xFF, //   Logical Maximum (0xFFFFFFFF)
    0x75, 0x20, //   Report Size (32)
    0x95, 0x01, //   Report Count (1)
    0x55, 0x00, //   Unit Exponent (0)
    0xB1, 0x02, //   Feature (Data, Var, Abs)
    0x0A, 0x01, 0x02, //   Usage (Sensor State)
    0x15, 0x00, //   Logical Minimum (0)
    0x25, 0x06, //   Logical Maximum (6)
    0x75, 0x08, //   Report Size (8)
    0x95, 0x01, //   Report Count (1)
    0xA1, 0x02, //   Collection (Logical)
    0x0A, 0x00, 0x08, //     Usage (Unknown)
    0x0A, 0x01, 0x08, //     Usage (Ready)
    0x0A, 0x02, 0x08, //     Usage (Not Available)
    0x0A, 0x03, 0x08, //     Usage (No Data)
    0x0A, 0x04, 0x08, //     Usage (Initializing)
    0x0A, 0x05, 0x08, //     Usage (Access Denied)
    0x0A, 0x06, 0x08, //     Usage (Error)
    0xB1, 0x00, //     Feature (Data, Array, Abs)
    0xC0, //   End Collection
    0x0A, 0x19, 0x03, //   Usage (Power State)
    0x15, 0x00, //   Logical Minimum (0)
    0x25, 0x05, //   Logical Maximum (5)
    0xA1, 0x02, //   Collection (Logical)
    0x0A, 0x50, 0x08, //     Usage (Undefined)
    0x0A, 0x51, 0x08, //     Usage (D0 Full Power)
    0x0A, 0x52, 0x08, //     Usage (D1 Low Power)
    0x0A, 0x53, 0x08, //     Usage (D2 Standby with Wake)
    0x0A, 0x54, 0x08, //     Usage (D3 Sleep with Wake)
    0x0A, 0x55, 0x08, //     Usage (D4 Power Off)
    0xB1, 0x00, //     Feature (Data, Array, Abs)
    0xC0, //   End Collection
    0x0A, 0x16, 0x03, //   Usage (Reporting State)
    0xA1, 0x02, //   Collection (Logical)
    0x0A, 0x40, 0x08, //     Usage (No Events)
    0x0A, 0x41, 0x08, //     Usage (All Events)
    0x0A, 0x42, 0x08, //     Usage (Threshold Events)
    0x0A, 0x43, 0x08, //     Usage (No Events Wake)
    0x0A, 0x44, 0x08, //     Usage (All Events Wake)
    0x0A, 0x45, 0x08, //     Usage (Threshold Events Wake)
    0xB1, 0x00, //     Feature (Data, Array, Abs)
    0xC0, //   End Collection
    // Input report: state and data.
    0x0A, 0x01, 0x02, //   Usage (Sensor State)
    0x25, 0x06, //   Logical Maximum (6)
    0xA1, 0x02, //   Collection (Logical)
    0x0A, 0x00, 0x08, //     Usage (Unknown)
    0x0A, 0x01, 0x08, //     Usage (Ready)
    0x0A, 0x02, 0x08, //     Usage (Not Available)
    0x0A, 0x03, 0x08, //     Usage (No Data)
    0x0A, 0x04, 0x08, //     Usage (Initializing)
    0x0A, 0x05, 0x08, //     Usage (Access Denied)
    0x0A, 0x06, 0x08, //     Usage (Error)
    0x81, 0x00, //     Input (Data, Array, Abs)
    0xC0, //   End Collection
    0x0A, 0x53, 0x04, //   Usage (Acceleration X Axis)
    0x16, 0x01, 0x80, //   Logical Minimum (-32767)
    0x26, 0xFF, 0x7F, //   Logical Maximum (32767)
    0x75, 0x10, //   Report Size (16)
    0x95, 0x01, //   Report Count (1)
    0x55, 0x0E, //   Unit Exponent (-2)
    0x81, 0x02, //   Input (Data, Var, Abs)
    0x0A, 0x54, 0x04, //   Usage (Acceleration Y Axis)
    0x81, 0x02, //   Input (Data, Var, Abs)
    0x0A, 0x55, 0x04, //   Usage (Acceleration Z Axis)
    0x81, 0x02, //   Input (Data, Var, Abs)
    0xC0, // End Collection
];

/// A second, different descriptor: a sensor hub (Application collection
/// Sensor) with an accelerometer and a gyrometer sharing report ID 11.
/// Input: sensor event (8 bits), 4 bits padding, Z, X, Y (in that order) as
/// 32-bit signed in 10^-4 m/s^2 (Unit 0xE011, exponent 0x0C), 4 bits
/// padding, then angular velocity X/Y/Z as 16-bit signed in 10^-2 deg/s
/// (Unit 0xF014). The axes are not byte-aligned. Feature: reporting state,
/// power state, 16-bit report interval. Input report: 21 bytes.
pub const SENSOR_HUB_DESCRIPTOR: &[u8] = &[
    0x05, 0x20, // Usage Page (Sensor)
    0x09, 0x01, // Usage (Sensor)
    0xA1, 0x01, // Collection (Application)
    0x85, 0x0B, //   Report ID (11)
    0x09, 0x73, //   Usage (Accelerometer 3D)
    0xA1, 0x00, //   Collection (Physical)
    0x0A, 0x16, 0x03, //     Usage (Reporting State)
    0x15, 0x00, //     Logical Minimum (0)
    0x25, 0x05, //     Logical Maximum (5)
    0x75, 0x08, //     Report Size (8)
    0x95, 0x01, //     Report Count (1)
    0xA1, 0x02, //     Collection (Logical)
    0x0A, 0x40, 0x08, //       Usage (No Events)
    0x0A, 0x41, 0x08, //       Usage (All Events)
    0x0A, 0x42, 0x08, //       Usage (Threshold Events)
    0x0A, 0x43, 0x08, //       Usage (No Events Wake)
    0x0A, 0x44, 0x08, //       Usage (All Events Wake)
    0x0A, 0x45, 0x08, //       Usage (Threshold Events Wake)
    0xB1, 0x00, //       Feature (Data, Array, Abs)
    0xC0, //     End Collection
    0x0A, 0x19, 0x03, //     Usage (Power State)
    0xA1, 0x02, //     Collection (Logical)
    0x0A, 0x50, 0x08, //       Usage (Undefined)
    0x0A, 0x51, 0x08, //       Usage (D0 Full Power)
    0x0A, 0x52, 0x08, //       Usage (D1 Low Power)
    0x0A, 0x53, 0x08, //       Usage (D2 Standby with Wake)
    0x0A, 0x54, 0x08, //       Usage (D3 Sleep with Wake)
    0x0A, 0x55, 0x08, //       Usage (D4 Power Off)
    0xB1, 0x00, //       Feature (Data, Array, Abs)
    0xC0, //     End Collection
    0x0A, 0x0E, 0x03, //     Usage (Report Interval)
    0x26, 0xFF, 0xFF, //     Logical Maximum (65535)
    0x75, 0x10, //     Report Size (16)
    0x55, 0x00, //     Unit Exponent (0)
    0xB1, 0x02, //     Feature (Data, Var, Abs)
    0x0A, 0x02, 0x02, //     Usage (Sensor Event)
    0x25, 0x05, //     Logical Maximum (5)
    0x75, 0x08, //     Report Size (8)
    0xA1, 0x02, //     Collection (Logical)
    0x0A, 0x10, 0x08, //       Usage (Unknown)
    0x0A, 0x11, 0x08, //       Usage (State Changed)
    0x0A, 0x12, 0x08, //       Usage (Property Changed)
    0x0A, 0x13, 0x08, //       Usage (Data Updated)
    0x0A, 0x14, 0x08, //       Usage (Poll Response)
    0x0A, 0x15, 0x08, //       Usage (Change Sensitivity)
    0x81, 0x00, //       Input (Data, Array, Abs)
    0xC0, //     End Collection
    0x75, 0x04, //     Report Size (4)
    0x81, 0x03, //     Input (Const, Var, Abs): padding
    0x0A, 0x55, 0x04, //     Usage (Acceleration Z Axis)
    0x0A, 0x53, 0x04, //     Usage (Acceleration X Axis)
    0x0A, 0x54, 0x04, //     Usage (Acceleration Y Axis)
    0x17, 0x01, 0x00, 0x00, 0x80, //     Logical Minimum (-2147483647)
    0x27, 0xFF, 0xFF, 0xFF, 0x7F, //     Logical Maximum (2147483647)
    0x75, 0x20, //     Report Size (32)
    0x95, 0x03, //     Report Count (3)
    0x66, 0x11, 0xE0, //     Unit (m/s^2)
    0x55, 0x0C, //     Unit Exponent (-4)
    0x81, 0x02, //     Input (Data, Var, Abs)
    0x75, 0x04, //     Report Size (4)
    0x95, 0x01, //     Report Count (1)
    0x81, 0x03, //     Input (Const, Var, Abs): padding
    0xC0, //   End Collection
    0x09, 0x76, //   Usage (Gyrometer 3D)
    0xA1, 0x00, //   Collection (Physical)
    0x0A, 0x57, 0x04, //     Usage (Angular Velocity X Axis)
    0x0A, 0x58, 0x04, //     Usage (Angular Velocity Y Axis)
    0x0A, 0x59, 0x04, //     Usage (Angular Velocity Z Axis)
    0x16, 0x01, 0x80, //     Logical Minimum (-32767)
    0x26, 0xFF, 0x7F, //     Logical Maximum (32767)
    0x75, 0x10, //     Report Size (16)
    0x95, 0x03, //     Report Count (3)
    0x66, 0x14, 0xF0, //     Unit (deg/s)
    0x55, 0x0E, //     Unit Exponent (-2)
    0x81, 0x02, //     Input (Data, Var, Abs)
    0xC0, //   End Collection
    0xC0, // End Collection
];

/// The fake HID sensor behind the in-process HID transport: holds its
/// report descriptor and encodes one input report per sample. The host's
/// SET_FEATURE reports arrive through [`DeviceModel::on_host_bytes`] (a
/// new report interval changes [`DeviceModel::rate_hz`]).
#[derive(Debug, Clone)]
pub struct HidSensorDevice {
    descriptor: Vec<u8>,
    layout: AccelLayout,
    rate_hz: f64,
    reports: u64,
}

impl HidSensorDevice {
    /// The [`ACCEL_DESCRIPTOR`] device at `rate_hz`.
    pub fn new(rate_hz: f64) -> Self {
        match Self::with_descriptor(ACCEL_DESCRIPTOR.to_vec(), rate_hz) {
            Ok(d) => d,
            // The bundled constant descriptor parses (tested), whatever the input.
            Err(e) => unreachable!("bundled HID descriptor: {e}"),
        }
    }

    /// A device with any descriptor that has an accelerometer.
    pub fn with_descriptor(descriptor: Vec<u8>, rate_hz: f64) -> Result<Self, HidError> {
        let layout = AccelLayout::from_descriptor(&descriptor)?;
        let rate_hz = if rate_hz.is_finite() && rate_hz > 0.0 {
            rate_hz
        } else {
            100.0
        };
        Ok(Self {
            descriptor,
            layout,
            rate_hz,
            reports: 0,
        })
    }

    /// The report descriptor (what the transport returns for
    /// `HIDIOCGRDESC`).
    pub fn descriptor(&self) -> &[u8] {
        &self.descriptor
    }

    /// The device's layout.
    pub fn layout(&self) -> &AccelLayout {
        &self.layout
    }

    /// Input reports encoded so far.
    pub fn reports_sent(&self) -> u64 {
        self.reports
    }
}

impl DeviceModel for HidSensorDevice {
    fn on_host_bytes(&mut self, bytes: &[u8], _to_host: &mut Vec<u8>) {
        if let Some(ms) = self.layout.report_interval_in(bytes) {
            if ms > 0.0 && ms.is_finite() {
                self.rate_hz = 1000.0 / ms;
            }
        }
    }

    fn is_streaming(&self) -> bool {
        true
    }

    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// Appends one input report (ID first when the descriptor uses IDs):
    /// the values rounded to the field resolution and clamped to the field
    /// range. The rate of turn is sent only when the descriptor carries it
    /// in the accelerometer's report.
    fn encode_sample(&mut self, acc: [f64; 3], gyr: Option<[f64; 3]>, to_host: &mut Vec<u8>) {
        let ids = usize::from(self.layout.descriptor.uses_report_ids);
        let mut report = vec![0u8; self.layout.report_len.max(ids)];
        if ids == 1 {
            if let Some(first) = report.first_mut() {
                *first = self.layout.acc.report_id;
            }
        }
        if let Some(data) = report.get_mut(ids..) {
            for (f, sel) in &self.layout.state_inputs {
                if let Some(v) = f.selector_value(*sel) {
                    f.insert(data, v);
                }
            }
            self.layout.acc.write(data, acc);
            if let (Some(g), Some(w)) = (self.layout.gyr.as_ref(), gyr) {
                if g.report_id == self.layout.acc.report_id {
                    g.write(data, w);
                }
            }
        }
        self.reports += 1;
        to_host.extend_from_slice(&report);
    }
}
