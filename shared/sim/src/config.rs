//! Simulator settings ([`SimConfig`]), their validation and the error type.
//!
//! Field names are those of the reference trials' `meta/*.json`, so a
//! reference meta file deserialises directly into a [`SimConfig`] (its
//! derived statistics are ignored).

use serde::{Deserialize, Serialize};

/// What the subject does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Scenario {
    /// Crate lifting like the paper: pick a crate, turn, place it, one crate
    /// per `pace` seconds, moving a stack back and forth.
    #[default]
    Crate,
    /// Daily life: postures, walking and the transitions between them, for any
    /// duration (night-time sleep on long recordings).
    Adl,
}

/// Where the sensor is worn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Segment {
    /// Upper trunk, on the spine at T4/T5 (about 0.47 m above the hip joints).
    #[default]
    Trunk,
    /// Pelvis, on the sacrum (about 0.1 m from the hip joints).
    Pelvis,
    /// Right thigh, lateral, mid-thigh (about 0.23 m below the hip joint).
    Thigh,
}

impl Segment {
    /// Lower-case name, as in the settings.
    pub fn name(self) -> &'static str {
        match self {
            Segment::Trunk => "trunk",
            Segment::Pelvis => "pelvis",
            Segment::Thigh => "thigh",
        }
    }
}

impl Scenario {
    /// Lower-case name, as in the settings.
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Crate => "crate",
            Scenario::Adl => "adl",
        }
    }
}

/// All settings of one simulated trial.
///
/// Frames: sensor x cranial, y forward, z left. Offsets and noise in m/s^2,
/// angles in degrees, times in s. Vectors (`offset`, `drift`, `gyro_bias`) are
/// written `"x,y,z"` in JSON (an array `[x, y, z]` is accepted too).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimConfig {
    /// `crate` or `adl`.
    pub scenario: Scenario,
    /// `trunk`, `pelvis` or `thigh`.
    pub seg: Segment,
    /// Crate lifting: seconds per crate (a pick and a place), >= 1.
    pub pace: f64,
    /// Duration, s.
    pub dur: f64,
    /// Sample rate, Hz.
    pub fs: f64,
    /// Random seed. The same seed with another `seg` gives the same movement
    /// (same subject, same activities) seen by another sensor.
    pub seed: u64,
    /// Accelerometer white noise, standard deviation per axis, m/s^2.
    pub noise: f64,
    /// Constant offset, m/s^2 (sensor frame).
    #[serde(with = "vec3_str")]
    pub offset: [f64; 3],
    /// Slow drift: the offset approaches `offset + drift` exponentially.
    #[serde(with = "vec3_str")]
    pub drift: [f64; 3],
    /// Time constant of the drift, s.
    pub drift_tau: f64,
    /// Offset random walk, m/s^2 per sqrt(s) per axis (0 = off).
    pub offset_rw: f64,
    /// Sensor-to-segment misalignment: standard deviation of each component of
    /// the random rotation vector, degrees.
    pub misalign: f64,
    /// Accelerometer range: each axis clips at +-sat m/s^2 (0 = no clipping).
    pub sat: f64,
    /// Number of gaps in the recording (samples missing, time jumps).
    pub dropouts: u32,
    /// Shortest gap, s.
    pub dropout_min: f64,
    /// Longest gap, s.
    pub dropout_max: f64,
    /// Also simulate a gyroscope (rate of turn, sensor frame, rad/s).
    pub gyro: bool,
    /// Gyroscope white noise, standard deviation per axis, rad/s.
    pub gyro_noise: f64,
    /// Gyroscope constant bias, rad/s.
    #[serde(with = "vec3_str")]
    pub gyro_bias: [f64; 3],
    /// Decimals of the recorded values (accelerations, rates of turn).
    pub decimals: u32,
    /// Decimals of the true up vector in the truth file.
    pub truth_decimals: u32,
    /// Local gravity, m/s^2.
    pub g0: f64,
    /// Scale of postural sway, breathing and fidgeting during still postures
    /// (1 = natural, 0 = perfectly still: then y = g0 * up + offset exactly).
    pub sway: f64,
    /// Daily life: clock time at t = 0, hours (night 23:00-07:00 is spent
    /// lying, with posture changes; only matters for recordings over ~14 h).
    pub start_hour: f64,
    /// Accelerometer gain error per axis (0.02: the axis reads 2 % too
    /// much): `y = (1 + gain + gain_per_c dT) (a + g0 up) + offset + ...`.
    #[serde(with = "vec3_str", skip_serializing_if = "is_zero3")]
    pub gain: [f64; 3],
    /// Offset temperature drift per axis, m/s^2 per degC of `dT = T - temp_ref`.
    #[serde(with = "vec3_str", skip_serializing_if = "is_zero3")]
    pub offset_per_c: [f64; 3],
    /// Gain temperature drift per axis, per degC.
    #[serde(with = "vec3_str", skip_serializing_if = "is_zero3")]
    pub gain_per_c: [f64; 3],
    /// Simulate and record a temperature (a `temp_c` column): `T(t) =
    /// temp_mean + temp_amp sin(2 pi t / temp_period)`, deterministic.
    #[serde(skip_serializing_if = "is_false")]
    pub temp: bool,
    /// Reference temperature of the gain and offset, degC.
    #[serde(skip_serializing_if = "is_default_temp_ref")]
    pub temp_ref: f64,
    /// Mean temperature, degC.
    #[serde(skip_serializing_if = "is_default_temp_mean")]
    pub temp_mean: f64,
    /// Amplitude of the temperature cycle, degC.
    #[serde(skip_serializing_if = "is_default_temp_amp")]
    pub temp_amp: f64,
    /// Period of the temperature cycle, s.
    #[serde(skip_serializing_if = "is_default_temp_period")]
    pub temp_period: f64,
}

fn is_zero3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| *x == 0.0)
}

fn is_false(b: &bool) -> bool {
    !*b
}

const TEMP_REF: f64 = 25.0;
const TEMP_MEAN: f64 = 25.0;
const TEMP_AMP: f64 = 5.0;
const TEMP_PERIOD: f64 = 86_400.0;

fn is_default_temp_ref(v: &f64) -> bool {
    *v == TEMP_REF
}
fn is_default_temp_mean(v: &f64) -> bool {
    *v == TEMP_MEAN
}
fn is_default_temp_amp(v: &f64) -> bool {
    *v == TEMP_AMP
}
fn is_default_temp_period(v: &f64) -> bool {
    *v == TEMP_PERIOD
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            scenario: Scenario::Crate,
            seg: Segment::Trunk,
            pace: 3.5,
            dur: 120.0,
            fs: 100.0,
            seed: 1,
            noise: 0.05,
            offset: [0.0; 3],
            drift: [0.0; 3],
            drift_tau: 2400.0,
            offset_rw: 0.0,
            misalign: 3.0,
            sat: 0.0,
            dropouts: 0,
            dropout_min: 0.05,
            dropout_max: 1.0,
            gyro: false,
            gyro_noise: 0.01,
            gyro_bias: [0.0; 3],
            decimals: 3,
            truth_decimals: 4,
            g0: 9.81,
            sway: 1.0,
            start_hour: 9.0,
            gain: [0.0; 3],
            offset_per_c: [0.0; 3],
            gain_per_c: [0.0; 3],
            temp: false,
            temp_ref: TEMP_REF,
            temp_mean: TEMP_MEAN,
            temp_amp: TEMP_AMP,
            temp_period: TEMP_PERIOD,
        }
    }
}

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A setting is out of range; the message names the field.
    #[error("{field} {reason}")]
    Invalid {
        /// The field name, as in the settings.
        field: &'static str,
        /// What is wrong, e.g. "must be > 0".
        reason: String,
    },
    /// Writing failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// JSON (de)serialisation failed.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}

fn invalid(field: &'static str, reason: impl Into<String>) -> SimError {
    SimError::Invalid {
        field,
        reason: reason.into(),
    }
}

fn finite(field: &'static str, x: f64) -> Result<(), SimError> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(invalid(field, "must be finite"))
    }
}

fn positive(field: &'static str, x: f64) -> Result<(), SimError> {
    finite(field, x)?;
    if x > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, "must be > 0"))
    }
}

fn non_negative(field: &'static str, x: f64) -> Result<(), SimError> {
    finite(field, x)?;
    if x >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, "must be >= 0"))
    }
}

impl SimConfig {
    /// `dur` seconds of daily life at 100 Hz with gain, offset and
    /// temperature errors and a 2 h temperature cycle: the calibrated
    /// filter's benchmark case (`incline bench filter`'s
    /// `kalman-calibrated-adl`, the filter's `calbench` example).
    pub fn daily_life_with_errors(dur: f64) -> Self {
        Self {
            scenario: Scenario::Adl,
            dur,
            offset: [0.3, -0.4, 0.2],
            gain: [0.02, -0.015, 0.01],
            offset_per_c: [0.01, -0.005, 0.005],
            temp: true,
            temp_period: 7200.0,
            ..Self::default()
        }
    }

    /// Check every setting; the error names the first offending field.
    pub fn validate(&self) -> Result<(), SimError> {
        positive("fs", self.fs)?;
        if self.fs > 100_000.0 {
            return Err(invalid("fs", "must be <= 100000"));
        }
        positive("dur", self.dur)?;
        if self.dur * self.fs > 1e12 {
            return Err(invalid("dur", "gives more than 1e12 samples"));
        }
        positive("pace", self.pace)?;
        if self.scenario == Scenario::Crate && self.pace < 1.0 {
            return Err(invalid("pace", "must be >= 1 s per crate"));
        }
        non_negative("noise", self.noise)?;
        for (f, v) in [
            ("offset", self.offset),
            ("drift", self.drift),
            ("gyro_bias", self.gyro_bias),
            ("offset_per_c", self.offset_per_c),
            ("gain_per_c", self.gain_per_c),
        ] {
            for x in v {
                finite(f, x)?;
            }
        }
        positive("drift_tau", self.drift_tau)?;
        non_negative("offset_rw", self.offset_rw)?;
        non_negative("misalign", self.misalign)?;
        if self.misalign > 45.0 {
            return Err(invalid("misalign", "must be <= 45 degrees"));
        }
        non_negative("sat", self.sat)?;
        non_negative("dropout_min", self.dropout_min)?;
        non_negative("dropout_max", self.dropout_max)?;
        if self.dropout_max < self.dropout_min {
            return Err(invalid("dropout_max", "must be >= dropout_min"));
        }
        non_negative("gyro_noise", self.gyro_noise)?;
        if self.decimals > 12 {
            return Err(invalid("decimals", "must be <= 12"));
        }
        if self.truth_decimals > 12 {
            return Err(invalid("truth_decimals", "must be <= 12"));
        }
        positive("g0", self.g0)?;
        non_negative("sway", self.sway)?;
        if self.sway > 10.0 {
            return Err(invalid("sway", "must be <= 10"));
        }
        for x in self.gain {
            finite("gain", x)?;
            if x.abs() > 0.5 {
                return Err(invalid("gain", "must be within +-0.5"));
            }
        }
        finite("temp_ref", self.temp_ref)?;
        finite("temp_mean", self.temp_mean)?;
        non_negative("temp_amp", self.temp_amp)?;
        positive("temp_period", self.temp_period)?;
        finite("start_hour", self.start_hour)?;
        if !(0.0..24.0).contains(&self.start_hour) {
            return Err(invalid("start_hour", "must be in [0, 24)"));
        }
        Ok(())
    }

    /// Number of nominal samples, `round(dur * fs)`.
    pub fn nominal_samples(&self) -> u64 {
        (self.dur * self.fs).round().max(0.0) as u64
    }

    /// Decimals of the time column: 2 at 100 Hz; enough to write `1/fs`
    /// exactly when it has at most 6 decimals, else 6.
    pub fn time_decimals(&self) -> usize {
        let dt = 1.0 / self.fs;
        for d in 2..=6 {
            let x = dt * 10f64.powi(d as i32);
            if (x - x.round()).abs() < 1e-6 * x.max(1.0) {
                return d;
            }
        }
        6
    }

    /// Decimals of the offset columns of the truth file: `max(decimals, 4)`.
    pub fn offset_decimals(&self) -> usize {
        (self.decimals as usize).max(4)
    }
}

/// Serde for `[f64; 3]` as the string `"x,y,z"` (arrays accepted on input).
pub mod vec3_str {
    use serde::{Deserialize, Deserializer, Serializer};

    /// Format as `"x,y,z"` (shortest round-trip numbers: `0`, `0.3`, `-1`).
    pub fn format(v: &[f64; 3]) -> String {
        format!("{},{},{}", v[0], v[1], v[2])
    }

    /// Parse `"x,y,z"` or a single number `"x"` (all three axes).
    pub fn parse(s: &str) -> Result<[f64; 3], String> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        let num = |p: &str| {
            p.parse::<f64>()
                .map_err(|_| format!("not a number: {p:?} in {s:?}"))
        };
        match parts.len() {
            1 => {
                let x = num(parts[0])?;
                Ok([x, x, x])
            }
            3 => Ok([num(parts[0])?, num(parts[1])?, num(parts[2])?]),
            _ => Err(format!("expected \"x,y,z\", got {s:?}")),
        }
    }

    /// Serialize as a string.
    pub fn serialize<S: Serializer>(v: &[f64; 3], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format(v))
    }

    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Str(String),
        Arr([f64; 3]),
        Num(f64),
    }

    /// Deserialize from `"x,y,z"`, `[x, y, z]` or a number.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
        match Repr::deserialize(d)? {
            Repr::Str(s) => parse(&s).map_err(serde::de::Error::custom),
            Repr::Arr(a) => Ok(a),
            Repr::Num(x) => Ok([x, x, x]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid() {
        SimConfig::default().validate().expect("valid");
    }

    #[test]
    fn errors_name_the_field() {
        let c = SimConfig {
            fs: 0.0,
            ..Default::default()
        };
        assert_eq!(
            c.validate().expect_err("invalid").to_string(),
            "fs must be > 0"
        );
        let c = SimConfig {
            noise: -1.0,
            ..Default::default()
        };
        assert_eq!(
            c.validate().expect_err("invalid").to_string(),
            "noise must be >= 0"
        );
        let c = SimConfig {
            dropout_min: 2.0,
            dropout_max: 1.0,
            ..Default::default()
        };
        assert_eq!(
            c.validate().expect_err("invalid").to_string(),
            "dropout_max must be >= dropout_min"
        );
        let c = SimConfig {
            pace: 0.5,
            ..Default::default()
        };
        assert!(c
            .validate()
            .expect_err("invalid")
            .to_string()
            .starts_with("pace"));
        let c = SimConfig {
            dur: f64::NAN,
            ..Default::default()
        };
        assert_eq!(
            c.validate().expect_err("invalid").to_string(),
            "dur must be finite"
        );
    }

    #[test]
    fn vectors_round_trip_as_strings() {
        let c = SimConfig {
            offset: [0.3, -0.2, 0.4],
            drift: [1.0, 0.0, 0.0],
            ..Default::default()
        };
        let j = serde_json::to_value(&c).expect("json");
        assert_eq!(j["offset"], "0.3,-0.2,0.4");
        assert_eq!(j["drift"], "1,0,0");
        assert_eq!(j["gyro_bias"], "0,0,0");
        let back: SimConfig = serde_json::from_value(j).expect("back");
        assert_eq!(back, c);
        let a: SimConfig =
            serde_json::from_str(r#"{"offset":[1,2,3],"drift":"0.5"}"#).expect("partial");
        assert_eq!(a.offset, [1.0, 2.0, 3.0]);
        assert_eq!(a.drift, [0.5; 3]);
        assert_eq!(a.fs, 100.0);
    }

    #[test]
    fn time_decimals() {
        let mut c = SimConfig::default();
        assert_eq!(c.time_decimals(), 2);
        c.fs = 50.0;
        assert_eq!(c.time_decimals(), 2);
        c.fs = 1000.0;
        assert_eq!(c.time_decimals(), 3);
        c.fs = 128.0;
        assert_eq!(c.time_decimals(), 6);
        c.fs = 12.5;
        assert_eq!(c.time_decimals(), 2);
    }
}
