//! `incline calibrate`: the online gain, offset and temperature calibration
//! ([`incline_filter::calibration`]) run over a recording as the station runs
//! it, sample by sample; the estimate at the end of the file is printed as
//! one JSON object (or a table with `--table`).

use crate::input;
use anyhow::Result;
use incline_filter::calibration::{CalibrationModel, CalibrationSummary, Calibrator};
use std::path::{Path, PathBuf};

/// Arguments of `incline calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Recording: CSV (`t,ax,ay,az[,wx,wy,wz][,temp_c]`), .cwa or raw recording.
    pub input: PathBuf,
    /// Print a table for people instead of the JSON object.
    #[arg(long)]
    pub table: bool,
    /// TOML file refining the filter parameters (its `gravity_mps2` is the 1 g
    /// of the calibration).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// TOML file with calibration settings (the keys of
    /// `incline_filter::calibration::CalibrationModel`).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Gravity, m/s^2 (instead of the parameters' `gravity_mps2`).
    #[arg(long)]
    pub gravity: Option<f64>,
    /// Ignore the recording's temperature (fit without the temperature terms).
    #[arg(long)]
    pub no_temperature: bool,
}

/// Read a calibration settings file (unknown keys and bad values name the
/// key): the station's worker reads it the same way.
pub fn load_model(path: Option<&Path>) -> Result<CalibrationModel> {
    incline_worker::load_calibration_model(path)
}

/// What `incline calibrate` prints.
#[derive(serde::Serialize)]
struct Report<'a> {
    file: String,
    samples: u64,
    temperature: bool,
    #[serde(flatten)]
    summary: &'a CalibrationSummary,
}

/// Run `incline calibrate`.
pub fn run(a: &CalibrateArgs) -> Result<()> {
    let p = input::load_params(a.params.as_deref())?;
    let model = load_model(a.calibration.as_deref())?;
    let g0 = a.gravity.unwrap_or(p.gravity_mps2);
    let mut cal = Calibrator::new(&model, g0)?;
    let mut src = input::open(&a.input)?;
    let mut n = 0u64;
    let mut with_temp = false;
    while let Some(s) = src.next_sample()? {
        let temp = if a.no_temperature {
            None
        } else {
            s.temperature_c
        };
        with_temp |= temp.is_some();
        cal.observe(s.sample.t, s.sample.acc, temp);
        n += 1;
    }
    tracing::info!("{}", src.summary());
    for pr in src.problems() {
        tracing::warn!("{pr}");
    }
    let summary = cal.summary();
    let report = Report {
        file: a.input.display().to_string(),
        samples: n,
        temperature: with_temp,
        summary: &summary,
    };
    if a.table {
        print!("{}", table(&report));
    } else {
        println!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

fn table(r: &Report) -> String {
    let s = r.summary;
    let mut out = format!(
        "{}: {} samples, {} windows, {} still (estimator), {} still (health), {} idle (sd 0)\n",
        r.file, r.samples, s.windows, s.still_windows, s.health_windows, s.zero_sd_windows
    );
    out += &format!(
        "calibration error: before {} mg, after {} mg (residual sd {:.2} mg per window)\n",
        opt(s.error_before_mg),
        opt(s.error_after_mg),
        s.residual_sd_mg
    );
    out += &format!(
        "temperature: {}\n",
        match (s.temp_ref_c, s.temp_range_c) {
            (Some(t), Some([lo, hi])) =>
                format!("reference {t:.1} C, still windows {lo:.1}..{hi:.1} C"),
            _ => "none".into(),
        }
    );
    out += "axis  offset mg        gain                temp mg/C        gain/C              coverage g\n";
    let mark = |o: bool| if o { ' ' } else { '*' };
    for k in 0..3 {
        out += &format!(
            "{}     {:+7.2} ±{:5.2}{}  {:.5} ±{:.5}{}  {:+6.3} ±{:5.3}{}  {:+.1e} ±{:.1e}{}  {:+.2}..{:+.2}\n",
            ["x", "y", "z"][k],
            s.offset_mg[k],
            s.offset_mg_sd[k],
            mark(s.observed[0][k]),
            s.gain[k],
            s.gain_sd[k],
            mark(s.observed[1][k]),
            s.temp_coeff_mg_per_c[k],
            s.temp_coeff_mg_per_c_sd[k],
            mark(s.observed[2][k]),
            s.gain_temp_per_c[k],
            s.gain_temp_per_c_sd[k],
            mark(s.observed[3][k]),
            s.coverage_g[k][0],
            s.coverage_g[k][1],
        );
    }
    out += &format!(
        "* not excited by the data: the prior, and its sd. Sphere populated (every axis below -0.3 g and above +0.3 g): {}\n",
        if s.sphere_populated { "yes" } else { "no" }
    );
    out
}
