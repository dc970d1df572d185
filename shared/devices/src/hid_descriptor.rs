//! HID report descriptors, parsed: every Main item's fields with their
//! report kind and ID, bit position, size, sign, logical range, unit and
//! usages, and the collections they sit in. General (any HID device); the
//! sensor-specific reading of them is [`crate::hid_sensor`].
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
//! The parser is bounded (at most [`MAX_FIELDS`] fields, [`MAX_REPORT_BYTES`]
//! per report, 32 nested Push items) and never panics: a descriptor it
//! cannot use is a [`HidError`].

use std::collections::BTreeMap;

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
