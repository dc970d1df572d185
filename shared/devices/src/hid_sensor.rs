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
//! **Format** (HID 1.11 section 6.2.2, HID Usage Tables "Sensors" page):
//! - The descriptor is a list of items. A short item is one prefix byte
//!   `tag(4 bits) | type(2) | size(2)` (size code 3 = 4 data bytes) and up
//!   to 4 little-endian data bytes; a long item is `0xFE, len, tag, data`
//!   (skipped). Types: Main (Input 0x8, Output 0x9, Feature 0xB,
//!   Collection 0xA, End Collection 0xC), Global (Usage Page, Logical
//!   Min/Max, Unit Exponent, Unit, Report Size, Report ID, Report Count,
//!   Push, Pop; kept across Main items), Local (Usage, Usage Min/Max;
//!   cleared after every Main item).
//! - Fields of one report type and report ID are packed LSB first, in
//!   descriptor order. When the descriptor declares any Report ID, every
//!   report starts with its one-byte ID.
//! - A field is signed when its Logical Minimum is negative. Its physical
//!   value is `raw * 10^unit_exponent` in its Unit. The Unit Exponent is a
//!   4-bit two's complement code (0x0..0x7 = 0..7, 0x8..0xF = -8..-1, so
//!   0x0E = -2); a larger value is read as a signed byte, as Linux does.
//! - Acceleration with no Unit (the common case) or the deprecated sensor
//!   unit code 0x1A is in g (Linux `hid-sensor-attributes` does the same);
//!   Unit 0xE011 (SI linear, length^1 time^-2, which the sensor usage
//!   tables call m/s^2) is m/s^2. Angular velocity with no Unit, 0x15 or
//!   0xF014 is deg/s; 0xF012 is rad/s.
//! - Sensor usages carry a modifier in the high nibble of their 16-bit ID
//!   (0x1452 = Acceleration + Change Sensitivity Abs, 0x2452 = + Maximum):
//!   only unmodified data usages are samples. Properties (report interval
//!   0x030E, reporting state 0x0316, power state 0x0319, sensor state
//!   0x0201) live in Feature reports; the named-array ones are a logical
//!   collection of selector usages whose value is `logical_min + index`.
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
//! The parser is bounded (at most [`MAX_FIELDS`] fields, [`MAX_REPORT_BYTES`]
//! per report, 32 nested Push items) and never panics.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::stream::{DeviceModel, DeviceSample, LinkState, Protocol, Rejections};
use crate::STANDARD_GRAVITY;

/// The Sensors usage page.
pub const PAGE_SENSOR: u16 = 0x20;

/// The most fields (after expanding Report Count) a descriptor may declare.
pub const MAX_FIELDS: usize = 2048;

/// The longest report (bytes, without the report ID) a descriptor may declare.
pub const MAX_REPORT_BYTES: usize = 4096;

/// Deepest Push nesting accepted.
const MAX_PUSH_DEPTH: usize = 32;

/// Most collections accepted.
const MAX_COLLECTIONS: usize = 1024;

/// Most usages kept per Main item (Usage Min/Max ranges included).
const MAX_LOCAL_USAGES: usize = 1024;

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

/// Why a report descriptor (or the accelerometer in it) cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HidError {
    /// An item's data runs past the end of the descriptor.
    #[error("report descriptor truncated: the item at byte {offset} needs {needed} more bytes")]
    Truncated {
        /// Byte offset of the item's prefix.
        offset: usize,
        /// Bytes missing.
        needed: usize,
    },
    /// Pop with nothing pushed.
    #[error("Pop item at byte {offset} without a matching Push")]
    PopWithoutPush {
        /// Byte offset of the item.
        offset: usize,
    },
    /// Too many nested Push items.
    #[error("Push item at byte {offset}: more than {MAX_PUSH_DEPTH} nested Push items")]
    PushTooDeep {
        /// Byte offset of the item.
        offset: usize,
    },
    /// End Collection with no open collection.
    #[error("End Collection at byte {offset} without an open Collection")]
    UnbalancedEndCollection {
        /// Byte offset of the item.
        offset: usize,
    },
    /// Collections left open at the end.
    #[error("{open} Collection(s) not closed at the end of the report descriptor")]
    UnclosedCollection {
        /// How many are open.
        open: usize,
    },
    /// Report ID 0 (reserved) or above 255.
    #[error("Report ID {id} at byte {offset}: report IDs are 1..=255")]
    InvalidReportId {
        /// Byte offset of the item.
        offset: usize,
        /// The value given.
        id: u32,
    },
    /// More than [`MAX_FIELDS`] fields.
    #[error("report descriptor declares more than {MAX_FIELDS} fields")]
    TooManyFields,
    /// More than `MAX_COLLECTIONS` collections.
    #[error("report descriptor declares more than {MAX_COLLECTIONS} collections")]
    TooManyCollections,
    /// A report longer than [`MAX_REPORT_BYTES`].
    #[error("{kind:?} report {id} is longer than {MAX_REPORT_BYTES} bytes")]
    ReportTooLong {
        /// Report type.
        kind: ReportKind,
        /// Report ID (0 when the descriptor has none).
        id: u8,
    },
    /// No Accelerometer 3D collection at all.
    #[error("no Accelerometer 3D collection (usage page 0x20, usage 0x73) in the report descriptor (collections: {collections})")]
    NoAccelerometer {
        /// The collections found, for the message.
        collections: String,
    },
    /// An Accelerometer 3D collection without all three axes as Input fields.
    #[error("the Accelerometer 3D collection has no Input field for {missing}")]
    MissingAxes {
        /// The axes missing, e.g. "acceleration Z axis (0x0455)".
        missing: String,
    },
    /// The axes are spread over several reports.
    #[error("the acceleration axes are in different input reports (report IDs {ids:?}); one report must carry all three")]
    AxesInSeveralReports {
        /// The report IDs of X, Y, Z.
        ids: [u8; 3],
    },
    /// An axis field this decoder cannot read.
    #[error("acceleration {axis} field: {reason}")]
    UnsupportedField {
        /// `"X"`, `"Y"` or `"Z"`.
        axis: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// The three report types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ReportKind {
    /// Device to host data.
    Input,
    /// Host to device data.
    Output,
    /// Configuration, both ways (GET/SET_FEATURE).
    Feature,
}

/// One Collection item.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Collection {
    /// Its usage (page in the high 16 bits), 0 when none was given.
    pub usage: u32,
    /// Collection type: 0 physical, 1 application, 2 logical, ...
    pub kind: u8,
    /// The enclosing collection (index into [`ReportDescriptor::collections`]).
    pub parent: Option<usize>,
}

/// One data field of a report (one element of an Input/Output/Feature item).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// Report type.
    pub kind: ReportKind,
    /// Report ID (0 when the descriptor has none).
    pub report_id: u8,
    /// Bit position from the start of the report data (after the ID byte).
    pub bit_offset: u32,
    /// Width in bits.
    pub bit_size: u32,
    /// Usage of a variable field (page in the high 16 bits); 0 for an array.
    pub usage: u32,
    /// For an array field: the usages its value selects
    /// (`value - logical_min` indexes this list).
    pub selectors: Vec<u32>,
    /// The Main item's data (bit 0 constant, bit 1 variable, bit 2 relative).
    pub flags: u32,
    /// Logical Minimum.
    pub logical_min: i64,
    /// Logical Maximum (read unsigned when the minimum is not negative).
    pub logical_max: i64,
    /// Unit Exponent, decoded (0x0E is -2).
    pub unit_exponent: i8,
    /// Unit item value (0 = none).
    pub unit: u32,
    /// Innermost enclosing collection.
    pub collection: Option<usize>,
}

impl Field {
    /// Whether values are signed (Logical Minimum negative).
    pub fn is_signed(&self) -> bool {
        self.logical_min < 0
    }

    /// Whether this is a variable (not array) field.
    pub fn is_variable(&self) -> bool {
        self.flags & 2 != 0
    }

    /// The raw value in `data` (report bytes after the ID), sign-extended
    /// when signed; `None` when the report is too short or the field is
    /// wider than 32 bits or empty.
    pub fn extract(&self, data: &[u8]) -> Option<i64> {
        if self.bit_size == 0 || self.bit_size > 32 {
            return None;
        }
        let first = (self.bit_offset / 8) as usize;
        let shift = self.bit_offset % 8;
        let nbytes = ((shift + self.bit_size).div_ceil(8)) as usize;
        let bytes = data.get(first..first.checked_add(nbytes)?)?;
        let mut acc: u64 = 0;
        for (i, b) in bytes.iter().enumerate() {
            acc |= u64::from(*b) << (8 * i);
        }
        let mask = (1u64 << self.bit_size) - 1;
        let raw = (acc >> shift) & mask;
        if self.is_signed() {
            let sign = 1u64 << (self.bit_size - 1);
            Some(((raw ^ sign) as i64) - (sign as i64))
        } else {
            Some(raw as i64)
        }
    }

    /// Writes `raw` (truncated to the field's width) into `data`; `false`
    /// when `data` is too short or the field is wider than 32 bits.
    pub fn insert(&self, data: &mut [u8], raw: i64) -> bool {
        if self.bit_size == 0 || self.bit_size > 32 {
            return false;
        }
        let end = u64::from(self.bit_offset) + u64::from(self.bit_size);
        if end.div_ceil(8) > data.len() as u64 {
            return false;
        }
        let v = raw as u64;
        for i in 0..self.bit_size {
            let bit = (self.bit_offset + i) as usize;
            if let Some(byte) = data.get_mut(bit / 8) {
                let m = 1u8 << (bit % 8);
                if (v >> i) & 1 == 1 {
                    *byte |= m;
                } else {
                    *byte &= !m;
                }
            }
        }
        true
    }

    /// The range of raw values the field can hold: its logical range when
    /// that is sane and fits the width, else the width's range.
    pub fn raw_range(&self) -> (i64, i64) {
        let bits = self.bit_size.clamp(1, 32);
        let (lo, hi) = if self.is_signed() {
            (-(1i64 << (bits - 1)), (1i64 << (bits - 1)) - 1)
        } else {
            (0, (1i64 << bits) - 1)
        };
        let (a, b) = (self.logical_min.max(lo), self.logical_max.min(hi));
        if a <= b {
            (a, b)
        } else {
            (lo, hi)
        }
    }

    /// For an array field: the raw value that selects `usage`.
    pub fn selector_value(&self, usage: u32) -> Option<i64> {
        let i = self.selectors.iter().position(|u| *u == usage)?;
        Some(self.logical_min.saturating_add(i as i64))
    }
}

/// A parsed report descriptor: its fields and collections.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportDescriptor {
    /// Every data field (constant padding excluded), in descriptor order.
    pub fields: Vec<Field>,
    /// Every collection, in descriptor order.
    pub collections: Vec<Collection>,
    /// Whether reports start with a report ID byte.
    pub uses_report_ids: bool,
    report_bits: BTreeMap<(ReportKind, u8), u64>,
}

#[derive(Debug, Clone, Default)]
struct Globals {
    usage_page: u16,
    logical_min: i64,
    logical_max_raw: u32,
    logical_max_size: usize,
    unit_exponent: i8,
    unit: u32,
    report_size: u32,
    report_id: u8,
    report_count: u32,
}

impl Globals {
    fn logical_max(&self) -> i64 {
        if self.logical_min < 0 {
            sign_extend(self.logical_max_raw, self.logical_max_size)
        } else {
            i64::from(self.logical_max_raw)
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum LocalUsage {
    /// A usage; `None` page means "the Usage Page in effect at the Main item".
    One(Option<u16>, u16),
    Range(Option<u16>, u16, u16),
}

#[derive(Debug, Default)]
struct Locals {
    usages: Vec<LocalUsage>,
    min: Option<(Option<u16>, u16)>,
    max: Option<(Option<u16>, u16)>,
}

impl Locals {
    fn push(&mut self, u: LocalUsage) {
        if self.usages.len() < MAX_LOCAL_USAGES {
            self.usages.push(u);
        }
    }

    fn take_range(&mut self) {
        if let (Some((page, lo)), Some((_, hi))) = (self.min, self.max) {
            self.min = None;
            self.max = None;
            let (lo, hi) = if lo <= hi { (lo, hi) } else { (hi, lo) };
            self.push(LocalUsage::Range(page, lo, hi));
        }
    }

    /// The usages, full 32-bit, ranges expanded (bounded).
    fn resolve(&self, page: u16) -> Vec<u32> {
        let full = |p: Option<u16>, id: u16| (u32::from(p.unwrap_or(page)) << 16) | u32::from(id);
        let mut out = Vec::new();
        for u in &self.usages {
            match *u {
                LocalUsage::One(p, id) => out.push(full(p, id)),
                LocalUsage::Range(p, lo, hi) => {
                    for id in lo..=hi {
                        if out.len() >= MAX_LOCAL_USAGES {
                            break;
                        }
                        out.push(full(p, id));
                    }
                }
            }
            if out.len() >= MAX_LOCAL_USAGES {
                break;
            }
        }
        out
    }
}

fn sign_extend(raw: u32, size: usize) -> i64 {
    match size {
        1 => i64::from(raw as u8 as i8),
        2 => i64::from(raw as u16 as i16),
        4 => i64::from(raw as i32),
        _ => 0,
    }
}

fn unit_exponent_code(raw: u32, size: usize) -> i8 {
    if raw <= 0xF {
        if raw >= 8 {
            raw as i8 - 16
        } else {
            raw as i8
        }
    } else {
        sign_extend(raw, size).clamp(-128, 127) as i8
    }
}

impl ReportDescriptor {
    /// Parses a report descriptor.
    pub fn parse(bytes: &[u8]) -> Result<Self, HidError> {
        let mut g = Globals::default();
        let mut stack: Vec<Globals> = Vec::new();
        let mut locals = Locals::default();
        let mut fields: Vec<Field> = Vec::new();
        let mut collections: Vec<Collection> = Vec::new();
        let mut open: Vec<usize> = Vec::new();
        let mut report_bits: BTreeMap<(ReportKind, u8), u64> = BTreeMap::new();
        let mut uses_report_ids = false;
        let mut pos = 0usize;
        while let Some(&prefix) = bytes.get(pos) {
            let offset = pos;
            if prefix == 0xFE {
                // Long item: 0xFE, bDataSize, bLongItemTag, data.
                let size = bytes
                    .get(pos + 1)
                    .copied()
                    .ok_or(HidError::Truncated { offset, needed: 2 })?
                    as usize;
                let end = pos + 3 + size;
                if end > bytes.len() {
                    return Err(HidError::Truncated {
                        offset,
                        needed: end - bytes.len(),
                    });
                }
                pos = end;
                continue;
            }
            let size = match prefix & 3 {
                3 => 4,
                s => s as usize,
            };
            let kind = (prefix >> 2) & 3;
            let tag = prefix >> 4;
            let data_bytes =
                bytes
                    .get(pos + 1..pos + 1 + size)
                    .ok_or_else(|| HidError::Truncated {
                        offset,
                        needed: (pos + 1 + size).saturating_sub(bytes.len()),
                    })?;
            let mut data: u32 = 0;
            for (i, b) in data_bytes.iter().enumerate() {
                data |= u32::from(*b) << (8 * i);
            }
            pos += 1 + size;
            match kind {
                0 => {
                    // Main item.
                    match tag {
                        0x8 | 0x9 | 0xB => {
                            locals.take_range();
                            let rk = match tag {
                                0x8 => ReportKind::Input,
                                0x9 => ReportKind::Output,
                                _ => ReportKind::Feature,
                            };
                            let key = (rk, g.report_id);
                            let start = report_bits.get(&key).copied().unwrap_or(0);
                            let total = u64::from(g.report_size) * u64::from(g.report_count);
                            let end = start + total;
                            if end > (MAX_REPORT_BYTES as u64) * 8 {
                                return Err(HidError::ReportTooLong {
                                    kind: rk,
                                    id: g.report_id,
                                });
                            }
                            report_bits.insert(key, end);
                            let constant = data & 1 != 0;
                            if !constant && g.report_size > 0 {
                                let usages = locals.resolve(g.usage_page);
                                let variable = data & 2 != 0;
                                for i in 0..g.report_count {
                                    if fields.len() >= MAX_FIELDS {
                                        return Err(HidError::TooManyFields);
                                    }
                                    let (usage, selectors) = if variable {
                                        let u = usages
                                            .get(i as usize)
                                            .or(usages.last())
                                            .copied()
                                            .unwrap_or(0);
                                        (u, Vec::new())
                                    } else {
                                        (0, usages.clone())
                                    };
                                    fields.push(Field {
                                        kind: rk,
                                        report_id: g.report_id,
                                        bit_offset: (start
                                            + u64::from(i) * u64::from(g.report_size))
                                            as u32,
                                        bit_size: g.report_size,
                                        usage,
                                        selectors,
                                        flags: data,
                                        logical_min: g.logical_min,
                                        logical_max: g.logical_max(),
                                        unit_exponent: g.unit_exponent,
                                        unit: g.unit,
                                        collection: open.last().copied(),
                                    });
                                }
                            }
                        }
                        0xA => {
                            locals.take_range();
                            if collections.len() >= MAX_COLLECTIONS {
                                return Err(HidError::TooManyCollections);
                            }
                            let usage = locals.resolve(g.usage_page).first().copied().unwrap_or(0);
                            collections.push(Collection {
                                usage,
                                kind: data as u8,
                                parent: open.last().copied(),
                            });
                            open.push(collections.len() - 1);
                        }
                        0xC if open.pop().is_none() => {
                            return Err(HidError::UnbalancedEndCollection { offset });
                        }
                        _ => {}
                    }
                    locals = Locals::default();
                }
                1 => match tag {
                    0x0 => g.usage_page = data as u16,
                    0x1 => g.logical_min = sign_extend(data, size),
                    0x2 => {
                        g.logical_max_raw = data;
                        g.logical_max_size = size;
                    }
                    0x5 => g.unit_exponent = unit_exponent_code(data, size),
                    0x6 => g.unit = data,
                    0x7 => g.report_size = data,
                    0x8 => {
                        if data == 0 || data > 255 {
                            return Err(HidError::InvalidReportId { offset, id: data });
                        }
                        g.report_id = data as u8;
                        uses_report_ids = true;
                    }
                    0x9 => g.report_count = data,
                    0xA => {
                        if stack.len() >= MAX_PUSH_DEPTH {
                            return Err(HidError::PushTooDeep { offset });
                        }
                        stack.push(g.clone());
                    }
                    0xB => {
                        g = stack.pop().ok_or(HidError::PopWithoutPush { offset })?;
                    }
                    _ => {}
                },
                2 => {
                    let u = if size == 4 {
                        (Some((data >> 16) as u16), data as u16)
                    } else {
                        (None, data as u16)
                    };
                    match tag {
                        0x0 => locals.push(LocalUsage::One(u.0, u.1)),
                        0x1 => {
                            locals.min = Some(u);
                            locals.take_range();
                        }
                        0x2 => {
                            locals.max = Some(u);
                            locals.take_range();
                        }
                        _ => {}
                    }
                }
                _ => {}
            }
        }
        if !open.is_empty() {
            return Err(HidError::UnclosedCollection { open: open.len() });
        }
        Ok(Self {
            fields,
            collections,
            uses_report_ids,
            report_bits,
        })
    }

    /// Length in bytes of a report (report ID byte included when the
    /// descriptor uses IDs); `None` when the descriptor declares no such
    /// report.
    pub fn report_len(&self, kind: ReportKind, id: u8) -> Option<usize> {
        let bits = *self.report_bits.get(&(kind, id))?;
        Some(bits.div_ceil(8) as usize + usize::from(self.uses_report_ids))
    }

    /// The report IDs declared for `kind`.
    pub fn report_ids(&self, kind: ReportKind) -> impl Iterator<Item = u8> + '_ {
        self.report_bits
            .keys()
            .filter(move |(k, _)| *k == kind)
            .map(|(_, id)| *id)
    }

    /// Whether `field` lies (at any depth) inside collection `c`.
    pub fn is_inside(&self, field: &Field, c: usize) -> bool {
        let mut cur = field.collection;
        let mut steps = 0;
        while let Some(i) = cur {
            if i == c {
                return true;
            }
            steps += 1;
            if steps > self.collections.len() {
                return false;
            }
            cur = self.collections.get(i).and_then(|x| x.parent);
        }
        false
    }

    /// What a field means: its usage when variable, else the usage of the
    /// (logical) collection holding its selectors.
    pub fn meaning(&self, field: &Field) -> u32 {
        if field.is_variable() {
            field.usage
        } else {
            field
                .collection
                .and_then(|c| self.collections.get(c))
                .map_or(0, |c| c.usage)
        }
    }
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
