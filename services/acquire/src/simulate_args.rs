//! `incline simulate`'s command line ([`SimulateArgs`]) and the
//! [`SimConfig`] it means: shared by `incline simulate` (which writes the
//! trial's files) and a station's simulated sensor (`simulate = "--scenario
//! adl ..."` in the station file, [`config_from_args`]), so both mean the
//! same by the same flags.

use anyhow::{Context, Result};
use incline_sim::{Scenario, Segment, SimConfig};
use std::path::PathBuf;

fn vec3(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|e| format!("'{p}': {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [x, y, z] => Ok([*x, *y, *z]),
        _ => Err(format!("'{s}': give three numbers, x,y,z")),
    }
}

/// Parses `--scenario`: crate or adl.
pub fn scenario(s: &str) -> Result<Scenario, String> {
    match s {
        "crate" => Ok(Scenario::Crate),
        "adl" => Ok(Scenario::Adl),
        _ => Err(format!("unknown scenario '{s}': use crate or adl")),
    }
}

/// Parses `--segment`: trunk, pelvis or thigh.
pub fn segment(s: &str) -> Result<Segment, String> {
    match s {
        "trunk" => Ok(Segment::Trunk),
        "pelvis" => Ok(Segment::Pelvis),
        "thigh" => Ok(Segment::Thigh),
        _ => Err(format!("unknown segment '{s}': use trunk, pelvis or thigh")),
    }
}

/// Arguments of `incline simulate`. Every setting defaults to the reference
/// trials' values; `--config` starts from a meta JSON (e.g. one of
/// ../shared/data/sim/meta) and the flags given override it.
#[derive(clap::Args)]
pub struct SimulateArgs {
    /// Output folder: writes NAME.csv, NAME.truth.csv and meta/NAME.json.
    #[arg(long, default_value = ".")]
    pub out: PathBuf,
    /// Trial name.
    #[arg(long, default_value = "sim")]
    pub name: String,
    /// Start from the settings in this meta JSON.
    #[arg(long)]
    config: Option<PathBuf>,
    /// crate (crate lifting) or adl (daily life: postures, walking, transitions).
    #[arg(long, value_parser = scenario)]
    scenario: Option<Scenario>,
    /// trunk, pelvis or thigh.
    #[arg(long, value_parser = segment)]
    segment: Option<Segment>,
    /// Crate lifting pace, seconds per crate.
    #[arg(long)]
    pace: Option<f64>,
    /// Duration, s (minutes to days: 86400 is a day).
    #[arg(long)]
    duration: Option<f64>,
    /// Sample rate, Hz.
    #[arg(long)]
    rate: Option<f64>,
    /// Random seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Accelerometer white noise sd, m/s^2.
    #[arg(long)]
    noise: Option<f64>,
    /// Constant offset x,y,z, m/s^2.
    #[arg(long, value_parser = vec3, allow_hyphen_values = true)]
    offset: Option<[f64; 3]>,
    /// Slow offset drift x,y,z, m/s^2 (approached with --drift-tau).
    #[arg(long, value_parser = vec3, allow_hyphen_values = true)]
    drift: Option<[f64; 3]>,
    /// Drift time constant, s.
    #[arg(long)]
    drift_tau: Option<f64>,
    /// Offset random walk, m/s^2 per sqrt(s).
    #[arg(long)]
    offset_rw: Option<f64>,
    /// Sensor misalignment, degrees (sd per rotation component).
    #[arg(long)]
    misalign: Option<f64>,
    /// Saturation range, m/s^2 (0 = none).
    #[arg(long)]
    saturation: Option<f64>,
    /// Number of gaps (missing samples).
    #[arg(long)]
    dropouts: Option<u32>,
    /// Shortest gap, s.
    #[arg(long)]
    dropout_min: Option<f64>,
    /// Longest gap, s.
    #[arg(long)]
    dropout_max: Option<f64>,
    /// Also record a gyroscope.
    #[arg(long)]
    gyro: bool,
    /// Gyroscope noise sd, rad/s.
    #[arg(long)]
    gyro_noise: Option<f64>,
    /// Gyroscope bias x,y,z, rad/s.
    #[arg(long, value_parser = vec3, allow_hyphen_values = true)]
    gyro_bias: Option<[f64; 3]>,
    /// Accelerometer gain error x,y,z (0.02: the axis reads 2 % too much).
    #[arg(long, value_parser = vec3, allow_hyphen_values = true)]
    gain: Option<[f64; 3]>,
    /// Offset temperature drift x,y,z, m/s^2 per degC.
    #[arg(long, value_parser = vec3, allow_hyphen_values = true)]
    offset_per_c: Option<[f64; 3]>,
    /// Gain temperature drift x,y,z, per degC.
    #[arg(long, value_parser = vec3, allow_hyphen_values = true)]
    gain_per_c: Option<[f64; 3]>,
    /// Simulate and record a temperature (column temp_c).
    #[arg(long)]
    temp: bool,
    /// Reference temperature of gain and offset, degC (default 25).
    #[arg(long, allow_hyphen_values = true)]
    temp_ref: Option<f64>,
    /// Mean temperature, degC (default 25).
    #[arg(long, allow_hyphen_values = true)]
    temp_mean: Option<f64>,
    /// Temperature cycle amplitude, degC (default 5).
    #[arg(long)]
    temp_amp: Option<f64>,
    /// Temperature cycle period, s (default 86400).
    #[arg(long)]
    temp_period: Option<f64>,
}

/// The settings `a` names (its `--config` file, then its flags), validated.
pub fn config(a: &SimulateArgs) -> Result<SimConfig> {
    let mut c: SimConfig = match &a.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text).with_context(|| format!("in {}", p.display()))?
        }
        None => SimConfig::default(),
    };
    macro_rules! set {
        ($field:ident, $arg:expr) => {
            if let Some(v) = $arg {
                c.$field = v;
            }
        };
    }
    set!(scenario, a.scenario);
    set!(seg, a.segment);
    set!(pace, a.pace);
    set!(dur, a.duration);
    set!(fs, a.rate);
    set!(seed, a.seed);
    set!(noise, a.noise);
    set!(offset, a.offset);
    set!(drift, a.drift);
    set!(drift_tau, a.drift_tau);
    set!(offset_rw, a.offset_rw);
    set!(misalign, a.misalign);
    set!(sat, a.saturation);
    set!(dropouts, a.dropouts);
    set!(dropout_min, a.dropout_min);
    set!(dropout_max, a.dropout_max);
    set!(gyro_noise, a.gyro_noise);
    set!(gyro_bias, a.gyro_bias);
    set!(gain, a.gain);
    set!(offset_per_c, a.offset_per_c);
    set!(gain_per_c, a.gain_per_c);
    set!(temp_ref, a.temp_ref);
    set!(temp_mean, a.temp_mean);
    set!(temp_amp, a.temp_amp);
    set!(temp_period, a.temp_period);
    if a.gyro {
        c.gyro = true;
    }
    if a.temp {
        c.temp = true;
    }
    c.validate()?;
    Ok(c)
}

/// `incline simulate`'s flags as one string (a station file's
/// `simulate = "--scenario adl --segment trunk --seed 3 --duration 86400"`).
#[derive(clap::Parser)]
#[command(name = "simulate", no_binary_name = true)]
struct SimulateLine {
    #[command(flatten)]
    args: SimulateArgs,
}

/// The settings `incline simulate ARGS` would use; `--out` and `--name`
/// are refused (nothing is written).
pub fn config_from_args(line: &str) -> Result<SimConfig> {
    use clap::Parser;
    let words: Vec<&str> = line.split_whitespace().collect();
    if let Some(w) = words
        .iter()
        .find(|w| ["--out", "--name"].contains(&w.split('=').next().unwrap_or(w)))
    {
        anyhow::bail!("{w}: a simulated sensor writes no files");
    }
    let a = SimulateLine::try_parse_from(words).map_err(|e| {
        let text = e.to_string();
        anyhow::anyhow!(
            "{}",
            text.lines()
                .next()
                .unwrap_or("not arguments of incline simulate")
                .trim_start_matches("error: ")
        )
    })?;
    config(&a.args)
}
