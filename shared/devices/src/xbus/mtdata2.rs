//! MTData2 items (MID 0x36): data ids, precisions, every value type of the
//! MTi family, and the output configuration ([`super`] has the format).

use serde::Deserialize;

use super::*;
use crate::stream::Rejections;

/// Precision of floating values, the low two bits of a data id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// IEEE 754 single, 4 bytes.
    #[default]
    Float32,
    /// Fixed point 12.20: `i32 / 2^20`, 4 bytes, range [-2048, 2048).
    Fp1220,
    /// Fixed point 16.32: `i48 / 2^32`, 6 bytes (fraction then integer part).
    Fp1632,
    /// IEEE 754 double, 8 bytes.
    Float64,
}

impl Precision {
    /// From the id's low two bits.
    pub fn from_bits(bits: u16) -> Self {
        match bits & 3 {
            0 => Self::Float32,
            1 => Self::Fp1220,
            2 => Self::Fp1632,
            _ => Self::Float64,
        }
    }

    /// The id's low two bits.
    pub fn bits(self) -> u16 {
        match self {
            Self::Float32 => 0,
            Self::Fp1220 => 1,
            Self::Fp1632 => 2,
            Self::Float64 => 3,
        }
    }

    /// Bytes per value.
    pub fn size(self) -> usize {
        match self {
            Self::Float32 | Self::Fp1220 => 4,
            Self::Fp1632 => 6,
            Self::Float64 => 8,
        }
    }

    /// Name as in Xsens documents (`Float32`, `FP1220`, `FP1632`, `Float64`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Float32 => "Float32",
            Self::Fp1220 => "FP1220",
            Self::Fp1632 => "FP1632",
            Self::Float64 => "Float64",
        }
    }

    /// Decodes one value from exactly [`Precision::size`] bytes.
    pub fn read(self, b: &[u8]) -> Option<f64> {
        match self {
            Self::Float32 => Some(f64::from(f32::from_be_bytes(b.try_into().ok()?))),
            Self::Fp1220 => Some(f64::from(i32::from_be_bytes(b.try_into().ok()?)) / 1048576.0),
            Self::Fp1632 => {
                let b: [u8; 6] = b.try_into().ok()?;
                // Fraction b0..b3, integer part b4..b5; sign-extend 48 bits.
                let raw = (u64::from(b[4]) << 40)
                    | (u64::from(b[5]) << 32)
                    | u64::from(u32::from_be_bytes([b[0], b[1], b[2], b[3]]));
                let v = ((raw << 16) as i64) >> 16;
                Some(v as f64 / 4294967296.0)
            }
            Self::Float64 => Some(f64::from_be_bytes(b.try_into().ok()?)),
        }
    }

    /// Encodes one value (fixed point rounded to nearest and saturated).
    pub fn write(self, v: f64, out: &mut Vec<u8>) {
        match self {
            Self::Float32 => out.extend_from_slice(&(v as f32).to_be_bytes()),
            Self::Fp1220 => {
                let i = (v * 1048576.0).round();
                let i = if i.is_nan() { 0 } else { i as i32 };
                out.extend_from_slice(&i.to_be_bytes());
            }
            Self::Fp1632 => {
                let i = (v * 4294967296.0).round();
                let i = if i.is_nan() {
                    0i64
                } else {
                    (i as i64).clamp(-(1i64 << 47), (1i64 << 47) - 1)
                };
                let u = i as u64;
                out.extend_from_slice(&(u as u32).to_be_bytes());
                out.extend_from_slice(&((u >> 32) as u16).to_be_bytes());
            }
            Self::Float64 => out.extend_from_slice(&v.to_be_bytes()),
        }
    }

    /// The step between representable values near `v` (for round-trip
    /// tolerances): half of it is the worst rounding error.
    pub fn resolution(self, v: f64) -> f64 {
        match self {
            Self::Float32 => f64::from(f32::EPSILON) * v.abs().max(f64::from(f32::MIN_POSITIVE)),
            Self::Fp1220 => 1.0 / 1048576.0,
            Self::Fp1632 => 1.0 / 4294967296.0,
            Self::Float64 => f64::EPSILON * v.abs(),
        }
    }
}

/// Coordinate system of orientation and velocity outputs (id bits 0x000C).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoordinateSystem {
    /// East-North-Up (bits 0x0).
    EastNorthUp,
    /// North-East-Down (bits 0x4).
    NorthEastDown,
    /// North-West-Up (bits 0x8).
    NorthWestUp,
    /// Bits 0xC, undefined.
    Reserved,
}

impl CoordinateSystem {
    /// Name as printed by Xsens tools.
    pub fn name(self) -> &'static str {
        match self {
            Self::EastNorthUp => "EastNorthUp",
            Self::NorthEastDown => "NorthEastDown",
            Self::NorthWestUp => "NorthWestUp",
            Self::Reserved => "Reserved",
        }
    }
}

/// An MTData2 data identifier: type, coordinate system and precision.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct DataId(pub u16);

impl DataId {
    /// `data_type` (see [`data_type`]) with `precision` bits.
    pub fn new(data_type: u16, precision: Precision) -> Self {
        Self((data_type & 0xF8F0) | precision.bits())
    }

    /// The data type (bits 0xF8F0).
    pub fn data_type(self) -> u16 {
        self.0 & 0xF8F0
    }

    /// Precision of floating values (bits 0x0003).
    pub fn precision(self) -> Precision {
        Precision::from_bits(self.0)
    }

    /// Coordinate system (bits 0x000C).
    pub fn coordinate_system(self) -> CoordinateSystem {
        match self.0 & 0x000C {
            0x0 => CoordinateSystem::EastNorthUp,
            0x4 => CoordinateSystem::NorthEastDown,
            0x8 => CoordinateSystem::NorthWestUp,
            _ => CoordinateSystem::Reserved,
        }
    }

    /// The type's name (`Acceleration`, `UTCTime`...), `None` when unknown.
    pub fn type_name(self) -> Option<&'static str> {
        use data_type::*;
        Some(match self.data_type() {
            TEMPERATURE => "Temperature",
            UTC_TIME => "UTCTime",
            PACKET_COUNTER => "PacketCounter",
            SAMPLE_TIME_FINE => "SampleTimeFine",
            SAMPLE_TIME_COARSE => "SampleTimeCoarse",
            QUATERNION => "Quaternion",
            ROTATION_MATRIX => "RotationMatrix",
            EULER_ANGLES => "EulerAngles",
            BARO_PRESSURE => "BaroPressure",
            DELTA_V => "DeltaV",
            ACCELERATION => "Acceleration",
            FREE_ACCELERATION => "FreeAcceleration",
            ACCELERATION_HR => "AccelerationHR",
            ALTITUDE_ELLIPSOID => "AltitudeEllipsoid",
            POSITION_ECEF => "PositionECEF",
            LAT_LON => "LatLon",
            GNSS_PVT_DATA => "GNSSPVTData",
            GNSS_SAT_INFO => "GNSSSatInfo",
            RATE_OF_TURN => "RateOfTurn",
            DELTA_Q => "DeltaQ",
            RATE_OF_TURN_HR => "RateOfTurnHR",
            MAGNETIC_FIELD => "MagneticField",
            VELOCITY_XYZ => "VelocityXYZ",
            STATUS_BYTE => "StatusByte",
            STATUS_WORD => "StatusWord",
            _ => return None,
        })
    }

    /// How many floating values the type carries (`None` for integer and
    /// structured types).
    pub fn float_count(self) -> Option<usize> {
        use data_type::*;
        match self.data_type() {
            TEMPERATURE | ALTITUDE_ELLIPSOID => Some(1),
            LAT_LON => Some(2),
            EULER_ANGLES | DELTA_V | ACCELERATION | FREE_ACCELERATION | ACCELERATION_HR
            | POSITION_ECEF | RATE_OF_TURN | RATE_OF_TURN_HR | MAGNETIC_FIELD | VELOCITY_XYZ => {
                Some(3)
            }
            QUATERNION | DELTA_Q => Some(4),
            ROTATION_MATRIX => Some(9),
            _ => None,
        }
    }

    /// Whether the type has a coordinate system (orientation, velocity).
    pub fn has_coordinate_system(self) -> bool {
        use data_type::*;
        matches!(
            self.data_type(),
            QUATERNION | ROTATION_MATRIX | EULER_ANGLES | VELOCITY_XYZ
        )
    }

    /// Display name as Xsens tools print it: `PacketCounter`,
    /// `Acceleration(Float32)`, `EulerAngles(EastNorthUp,FP1220)`, or
    /// `0xABCD` for an unknown id.
    pub fn name(self) -> String {
        let Some(t) = self.type_name() else {
            return format!("0x{:04X}", self.0);
        };
        if self.float_count().is_none() {
            t.to_string()
        } else if self.has_coordinate_system() {
            format!(
                "{t}({},{})",
                self.coordinate_system().name(),
                self.precision().name()
            )
        } else {
            format!("{t}({})", self.precision().name())
        }
    }
}

/// UTCTime item (0x1010).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct UtcTime {
    /// Nanoseconds of the second.
    pub ns: u32,
    /// Year.
    pub year: u16,
    /// Month 1..=12.
    pub month: u8,
    /// Day of the month.
    pub day: u8,
    /// Hour 0..=23.
    pub hour: u8,
    /// Minute.
    pub minute: u8,
    /// Second (0..=60).
    pub second: u8,
    /// Validity flags (bit 2: UTC time valid).
    pub flags: u8,
}

/// GNSSPVTData item (0x7010, 94 bytes; fields as the u-blox NAV-PVT).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GnssPvtData {
    /// GPS time of week, ms.
    pub itow: u32,
    /// Year (UTC).
    pub year: u16,
    /// Month (UTC).
    pub month: u8,
    /// Day (UTC).
    pub day: u8,
    /// Hour (UTC).
    pub hour: u8,
    /// Minute (UTC).
    pub min: u8,
    /// Second (UTC).
    pub sec: u8,
    /// Validity flags.
    pub valid: u8,
    /// Time accuracy, ns.
    pub t_acc: u32,
    /// Fraction of the second, ns.
    pub nano: i32,
    /// Fix type (0 none .. 5 time only).
    pub fix_type: u8,
    /// Fix status flags.
    pub flags: u8,
    /// Satellites used.
    pub num_sv: u8,
    /// Reserved.
    pub reserved1: u8,
    /// Longitude, 1e-7 degrees.
    pub lon: i32,
    /// Latitude, 1e-7 degrees.
    pub lat: i32,
    /// Height above the ellipsoid, mm.
    pub height: i32,
    /// Height above mean sea level, mm.
    pub h_msl: i32,
    /// Horizontal accuracy, mm.
    pub h_acc: u32,
    /// Vertical accuracy, mm.
    pub v_acc: u32,
    /// North velocity, mm/s.
    pub vel_n: i32,
    /// East velocity, mm/s.
    pub vel_e: i32,
    /// Down velocity, mm/s.
    pub vel_d: i32,
    /// Ground speed, mm/s.
    pub g_speed: i32,
    /// Heading of motion, 1e-5 degrees.
    pub head_mot: i32,
    /// Speed accuracy, mm/s.
    pub s_acc: u32,
    /// Heading accuracy, 1e-5 degrees.
    pub head_acc: u32,
    /// Heading of the vehicle, 1e-5 degrees.
    pub head_veh: u32,
    /// Geometric DOP, 0.01.
    pub gdop: u16,
    /// Position DOP, 0.01.
    pub pdop: u16,
    /// Time DOP, 0.01.
    pub tdop: u16,
    /// Vertical DOP, 0.01.
    pub vdop: u16,
    /// Horizontal DOP, 0.01.
    pub hdop: u16,
    /// Northing DOP, 0.01.
    pub ndop: u16,
    /// Easting DOP, 0.01.
    pub edop: u16,
}

/// Big-endian reader over an item's value; every read checks bounds.
struct Be<'a> {
    b: &'a [u8],
    i: usize,
}

impl<'a> Be<'a> {
    fn new(b: &'a [u8]) -> Self {
        Self { b, i: 0 }
    }
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let s = self.b.get(self.i..self.i + N)?;
        self.i += N;
        s.try_into().ok()
    }
    fn u8(&mut self) -> Option<u8> {
        Some(self.take::<1>()?[0])
    }
    fn u16(&mut self) -> Option<u16> {
        Some(u16::from_be_bytes(self.take()?))
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_be_bytes(self.take()?))
    }
    fn i32(&mut self) -> Option<i32> {
        Some(i32::from_be_bytes(self.take()?))
    }
    fn done(&self) -> bool {
        self.i == self.b.len()
    }
}

impl GnssPvtData {
    /// Encoded size, bytes.
    pub const SIZE: usize = 94;

    fn read(b: &[u8]) -> Option<Self> {
        let mut r = Be::new(b);
        let g = Self {
            itow: r.u32()?,
            year: r.u16()?,
            month: r.u8()?,
            day: r.u8()?,
            hour: r.u8()?,
            min: r.u8()?,
            sec: r.u8()?,
            valid: r.u8()?,
            t_acc: r.u32()?,
            nano: r.i32()?,
            fix_type: r.u8()?,
            flags: r.u8()?,
            num_sv: r.u8()?,
            reserved1: r.u8()?,
            lon: r.i32()?,
            lat: r.i32()?,
            height: r.i32()?,
            h_msl: r.i32()?,
            h_acc: r.u32()?,
            v_acc: r.u32()?,
            vel_n: r.i32()?,
            vel_e: r.i32()?,
            vel_d: r.i32()?,
            g_speed: r.i32()?,
            head_mot: r.i32()?,
            s_acc: r.u32()?,
            head_acc: r.u32()?,
            head_veh: r.u32()?,
            gdop: r.u16()?,
            pdop: r.u16()?,
            tdop: r.u16()?,
            vdop: r.u16()?,
            hdop: r.u16()?,
            ndop: r.u16()?,
            edop: r.u16()?,
        };
        r.done().then_some(g)
    }

    fn write(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.itow.to_be_bytes());
        out.extend_from_slice(&self.year.to_be_bytes());
        out.extend_from_slice(&[
            self.month, self.day, self.hour, self.min, self.sec, self.valid,
        ]);
        out.extend_from_slice(&self.t_acc.to_be_bytes());
        out.extend_from_slice(&self.nano.to_be_bytes());
        out.extend_from_slice(&[self.fix_type, self.flags, self.num_sv, self.reserved1]);
        for v in [self.lon, self.lat, self.height, self.h_msl] {
            out.extend_from_slice(&v.to_be_bytes());
        }
        out.extend_from_slice(&self.h_acc.to_be_bytes());
        out.extend_from_slice(&self.v_acc.to_be_bytes());
        for v in [
            self.vel_n,
            self.vel_e,
            self.vel_d,
            self.g_speed,
            self.head_mot,
        ] {
            out.extend_from_slice(&v.to_be_bytes());
        }
        for v in [self.s_acc, self.head_acc, self.head_veh] {
            out.extend_from_slice(&v.to_be_bytes());
        }
        for v in [
            self.gdop, self.pdop, self.tdop, self.vdop, self.hdop, self.ndop, self.edop,
        ] {
            out.extend_from_slice(&v.to_be_bytes());
        }
    }
}

/// The decoded value of one MTData2 item. Floating values are in the
/// precision of the item's id, converted exactly to `f64`.
#[derive(Debug, Clone, PartialEq)]
pub enum Mtdata2Value {
    /// Temperature, degrees Celsius.
    Temperature(f64),
    /// UTC time.
    UtcTime(UtcTime),
    /// Packet counter (one step per MTData2 message, wraps at 2^16).
    PacketCounter(u16),
    /// Sample time, 10 kHz ticks (wraps at 2^32).
    SampleTimeFine(u32),
    /// Sample time, s.
    SampleTimeCoarse(u32),
    /// Orientation quaternion q0..q3.
    Quaternion([f64; 4]),
    /// Orientation matrix, column-major as sent (a, b, c ... i).
    RotationMatrix([f64; 9]),
    /// Roll, pitch, yaw, degrees.
    EulerAngles([f64; 3]),
    /// Barometric pressure, Pa.
    BaroPressure(u32),
    /// Velocity increment, m/s.
    DeltaV([f64; 3]),
    /// Specific force, m/s^2.
    Acceleration([f64; 3]),
    /// Acceleration without gravity, m/s^2.
    FreeAcceleration([f64; 3]),
    /// High-rate specific force, m/s^2.
    AccelerationHr([f64; 3]),
    /// Altitude above the WGS-84 ellipsoid, m.
    AltitudeEllipsoid(f64),
    /// Position ECEF, m.
    PositionEcef([f64; 3]),
    /// Latitude, longitude, degrees.
    LatLon([f64; 2]),
    /// GNSS position, velocity, time.
    GnssPvtData(GnssPvtData),
    /// Rate of turn, rad/s.
    RateOfTurn([f64; 3]),
    /// Orientation increment quaternion.
    DeltaQ([f64; 4]),
    /// High-rate rate of turn, rad/s.
    RateOfTurnHr([f64; 3]),
    /// Magnetic field, arbitrary units (1.0 at calibration).
    MagneticField([f64; 3]),
    /// Velocity, m/s.
    VelocityXyz([f64; 3]),
    /// Status byte (bits 0-7 of the status word).
    StatusByte(u8),
    /// Status word.
    StatusWord(u32),
    /// A type not decoded here (e.g. GNSSSatInfo), as raw bytes.
    Raw(Vec<u8>),
}

/// One MTData2 item.
#[derive(Debug, Clone, PartialEq)]
pub struct Mtdata2Item {
    /// Its identifier.
    pub id: DataId,
    /// Its value.
    pub value: Mtdata2Value,
}

fn floats<const N: usize>(b: &[u8], p: Precision) -> Option<[f64; N]> {
    if b.len() != N * p.size() {
        return None;
    }
    let mut v = [0.0; N];
    for (slot, chunk) in v.iter_mut().zip(b.chunks_exact(p.size())) {
        *slot = p.read(chunk)?;
    }
    Some(v)
}

impl Mtdata2Item {
    /// Decodes an item from its id and value bytes; `None` when the size
    /// does not fit the type.
    pub fn decode(id: DataId, b: &[u8]) -> Option<Self> {
        use data_type::*;
        use Mtdata2Value as V;
        let p = id.precision();
        let exact = |n: usize| (b.len() == n).then_some(());
        let value = match id.data_type() {
            TEMPERATURE => V::Temperature(floats::<1>(b, p)?[0]),
            ALTITUDE_ELLIPSOID => V::AltitudeEllipsoid(floats::<1>(b, p)?[0]),
            LAT_LON => V::LatLon(floats(b, p)?),
            EULER_ANGLES => V::EulerAngles(floats(b, p)?),
            DELTA_V => V::DeltaV(floats(b, p)?),
            ACCELERATION => V::Acceleration(floats(b, p)?),
            FREE_ACCELERATION => V::FreeAcceleration(floats(b, p)?),
            ACCELERATION_HR => V::AccelerationHr(floats(b, p)?),
            POSITION_ECEF => V::PositionEcef(floats(b, p)?),
            RATE_OF_TURN => V::RateOfTurn(floats(b, p)?),
            RATE_OF_TURN_HR => V::RateOfTurnHr(floats(b, p)?),
            MAGNETIC_FIELD => V::MagneticField(floats(b, p)?),
            VELOCITY_XYZ => V::VelocityXyz(floats(b, p)?),
            QUATERNION => V::Quaternion(floats(b, p)?),
            DELTA_Q => V::DeltaQ(floats(b, p)?),
            ROTATION_MATRIX => V::RotationMatrix(floats(b, p)?),
            PACKET_COUNTER => {
                exact(2)?;
                V::PacketCounter(Be::new(b).u16()?)
            }
            SAMPLE_TIME_FINE => {
                exact(4)?;
                V::SampleTimeFine(Be::new(b).u32()?)
            }
            SAMPLE_TIME_COARSE => {
                exact(4)?;
                V::SampleTimeCoarse(Be::new(b).u32()?)
            }
            BARO_PRESSURE => {
                exact(4)?;
                V::BaroPressure(Be::new(b).u32()?)
            }
            STATUS_BYTE => {
                exact(1)?;
                V::StatusByte(Be::new(b).u8()?)
            }
            STATUS_WORD => {
                exact(4)?;
                V::StatusWord(Be::new(b).u32()?)
            }
            UTC_TIME => {
                exact(12)?;
                let mut r = Be::new(b);
                V::UtcTime(UtcTime {
                    ns: r.u32()?,
                    year: r.u16()?,
                    month: r.u8()?,
                    day: r.u8()?,
                    hour: r.u8()?,
                    minute: r.u8()?,
                    second: r.u8()?,
                    flags: r.u8()?,
                })
            }
            GNSS_PVT_DATA => V::GnssPvtData(GnssPvtData::read(b)?),
            _ => V::Raw(b.to_vec()),
        };
        Some(Self { id, value })
    }

    /// Appends the item `[id][len][value]` (floating values in the id's
    /// precision).
    pub fn encode(&self, out: &mut Vec<u8>) {
        use Mtdata2Value as V;
        out.extend_from_slice(&self.id.0.to_be_bytes());
        let len_at = out.len();
        out.push(0);
        let p = self.id.precision();
        let fl = |v: &[f64], out: &mut Vec<u8>| v.iter().for_each(|x| p.write(*x, out));
        match &self.value {
            V::Temperature(v) | V::AltitudeEllipsoid(v) => fl(&[*v], out),
            V::LatLon(v) => fl(v, out),
            V::EulerAngles(v)
            | V::DeltaV(v)
            | V::Acceleration(v)
            | V::FreeAcceleration(v)
            | V::AccelerationHr(v)
            | V::PositionEcef(v)
            | V::RateOfTurn(v)
            | V::RateOfTurnHr(v)
            | V::MagneticField(v)
            | V::VelocityXyz(v) => fl(v, out),
            V::Quaternion(v) | V::DeltaQ(v) => fl(v, out),
            V::RotationMatrix(v) => fl(v, out),
            V::PacketCounter(v) => out.extend_from_slice(&v.to_be_bytes()),
            V::SampleTimeFine(v)
            | V::SampleTimeCoarse(v)
            | V::BaroPressure(v)
            | V::StatusWord(v) => out.extend_from_slice(&v.to_be_bytes()),
            V::StatusByte(v) => out.push(*v),
            V::UtcTime(t) => {
                out.extend_from_slice(&t.ns.to_be_bytes());
                out.extend_from_slice(&t.year.to_be_bytes());
                out.extend_from_slice(&[t.month, t.day, t.hour, t.minute, t.second, t.flags]);
            }
            V::GnssPvtData(g) => g.write(out),
            V::Raw(b) => out.extend_from_slice(b.get(..255).unwrap_or(b)),
        }
        let n = out.len() - len_at - 1;
        if let Some(slot) = out.get_mut(len_at) {
            *slot = n.min(255) as u8;
        }
    }
}

impl std::fmt::Display for Mtdata2Item {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        use Mtdata2Value as V;
        write!(f, "{}:", self.id.name())?;
        let list = |f: &mut std::fmt::Formatter<'_>, v: &[f64]| -> std::fmt::Result {
            for x in v {
                write!(f, " {x}")?;
            }
            Ok(())
        };
        match &self.value {
            V::Temperature(v) | V::AltitudeEllipsoid(v) => write!(f, " {v}"),
            V::LatLon(v) => list(f, v),
            V::EulerAngles(v)
            | V::DeltaV(v)
            | V::Acceleration(v)
            | V::FreeAcceleration(v)
            | V::AccelerationHr(v)
            | V::PositionEcef(v)
            | V::RateOfTurn(v)
            | V::RateOfTurnHr(v)
            | V::MagneticField(v)
            | V::VelocityXyz(v) => list(f, v),
            V::Quaternion(v) | V::DeltaQ(v) => list(f, v),
            V::RotationMatrix(v) => list(f, v),
            V::PacketCounter(v) => write!(f, " {v}"),
            V::SampleTimeFine(v) | V::SampleTimeCoarse(v) | V::BaroPressure(v) => {
                write!(f, " {v}")
            }
            V::StatusByte(v) => write!(f, " {v:08b}"),
            V::StatusWord(v) => write!(f, " {v:032b}"),
            V::UtcTime(t) => write!(
                f,
                " {:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:09}Z",
                t.year, t.month, t.day, t.hour, t.minute, t.second, t.ns
            ),
            V::GnssPvtData(g) => write!(
                f,
                " lat {} lon {} height {} mm fix {} sats {}",
                f64::from(g.lat) * 1e-7,
                f64::from(g.lon) * 1e-7,
                g.height,
                g.fix_type,
                g.num_sv
            ),
            V::Raw(b) => {
                for x in b {
                    write!(f, " {x:02x}")?;
                }
                Ok(())
            }
        }
    }
}

/// Parses an MTData2 body into items. Items whose size does not fit their
/// type, and a body that ends inside an item, are counted as `mtdata2_item`
/// and skipped; the items before them are kept.
pub fn parse_mtdata2(data: &[u8], rejections: &mut Rejections) -> Vec<Mtdata2Item> {
    let mut items = Vec::new();
    let mut i = 0usize;
    while i < data.len() {
        let (Some(&hi), Some(&lo), Some(&n)) = (data.get(i), data.get(i + 1), data.get(i + 2))
        else {
            rejections.count("mtdata2_item");
            break;
        };
        let start = i + 3;
        let end = start + usize::from(n);
        let Some(value) = data.get(start..end) else {
            rejections.count("mtdata2_item");
            break;
        };
        match Mtdata2Item::decode(DataId(u16::from_be_bytes([hi, lo])), value) {
            Some(item) => items.push(item),
            None => rejections.count("mtdata2_item"),
        }
        i = end;
    }
    items
}

/// Appends the MTData2 body of `items`.
pub fn encode_mtdata2(items: &[Mtdata2Item], out: &mut Vec<u8>) {
    for item in items {
        item.encode(out);
    }
}

/// One entry of an output configuration (SetOutputConfiguration data).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputConfigItem {
    /// Which data, in which precision.
    pub id: DataId,
    /// Output rate, Hz; [`RATE_EVERY_MESSAGE`] (0xFFFF, "Max") attaches it
    /// to every message.
    pub rate: u16,
}

impl OutputConfigItem {
    /// The rate in Hz, `None` for "in every message".
    pub fn rate_hz(&self) -> Option<u16> {
        (self.rate != RATE_EVERY_MESSAGE).then_some(self.rate)
    }
}

/// Parses SetOutputConfiguration data (`[id u16][rate u16]`...); `None`
/// when its length is not a multiple of 4.
pub fn parse_output_configuration(data: &[u8]) -> Option<Vec<OutputConfigItem>> {
    let chunks = data.chunks_exact(4);
    if !chunks.remainder().is_empty() {
        return None;
    }
    Some(
        chunks
            .map(|c| OutputConfigItem {
                id: DataId(u16::from_be_bytes([c[0], c[1]])),
                rate: u16::from_be_bytes([c[2], c[3]]),
            })
            .collect(),
    )
}

/// Appends SetOutputConfiguration data for `items`.
pub fn encode_output_configuration(items: &[OutputConfigItem], out: &mut Vec<u8>) {
    for it in items {
        out.extend_from_slice(&it.id.0.to_be_bytes());
        out.extend_from_slice(&it.rate.to_be_bytes());
    }
}
