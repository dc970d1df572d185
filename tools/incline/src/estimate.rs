//! `incline estimate` and `incline identify`: a recording in, one estimate
//! per sample out, written with the shared estimate formatter.

use crate::input;
use anyhow::{bail, Context, Result};
use incline_filter::{flags, params::Axis, Method};
use std::io::{IsTerminal, Write};
use std::path::Path;

/// Run `incline estimate`.
pub fn run(
    input_path: &Path,
    output: &Path,
    method: Method,
    params: Option<&Path>,
    axis: Option<Axis>,
    saturation: Option<f64>,
    rate: Option<f64>,
) -> Result<()> {
    let mut p = input::load_params(params)?;
    if let Some(r) = rate {
        p.sample_rate_hz = Some(r);
    }
    if let Some(a) = axis {
        p.reference_axis = a;
    }
    if let Some(s) = saturation {
        p.saturation_mps2 = Some(s);
    }
    p.validate()?;
    let rec = input::load(input_path)?;
    eprintln!("{}", rec.summary);
    for pr in &rec.problems {
        eprintln!("  {pr}");
    }
    let n = rec.samples.len();
    if n == 0 {
        bail!("{}: no samples", input_path.display());
    }
    let fs = match p.sample_rate_hz {
        Some(f) => f,
        None => incline_filter::nominal_rate_hz(&rec.samples).unwrap_or(100.0),
    };
    let bar = (std::io::stderr().is_terminal() && n > 200_000).then(|| {
        let b = indicatif::ProgressBar::new(n as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} samples ({eta})")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_message(method.name());
        b
    });
    let file =
        std::fs::File::create(output).with_context(|| format!("creating {}", output.display()))?;
    let mut w = std::io::BufWriter::with_capacity(1 << 20, file);
    writeln!(w, "{}", incline_devices::estimate_csv::HEADER)?;
    let mut buf = Vec::with_capacity(1 << 16);
    let mut counts = [0u64; 4];
    let mut tally = |e: &incline_filter::Estimate| {
        if e.flags & flags::NONFINITE != 0 {
            counts[0] += 1;
        }
        if e.flags & flags::SATURATED != 0 {
            counts[1] += 1;
        }
        if e.flags & flags::GAP_BEFORE != 0 {
            counts[2] += 1;
        }
        if e.flags & flags::TIME_NOT_INCREASING != 0 {
            counts[3] += 1;
        }
    };
    let mut last = None;
    if method == Method::Kalman {
        // Stream: the causal filter needs nothing from the future.
        let mut k = incline_filter::Kalman::new(&p, fs)?;
        for (i, s) in rec.samples.iter().enumerate() {
            let e = k.step(s);
            tally(&e);
            incline_devices::estimate_csv::push_row(&mut buf, &e);
            if buf.len() > 60_000 {
                w.write_all(&buf)?;
                buf.clear();
                if let Some(b) = &bar {
                    b.set_position(i as u64);
                }
            }
            last = Some(e);
        }
    } else {
        let est = incline_filter::estimate(&rec.samples, &p, method)?;
        for (i, e) in est.iter().enumerate() {
            tally(e);
            incline_devices::estimate_csv::push_row(&mut buf, e);
            if buf.len() > 60_000 {
                w.write_all(&buf)?;
                buf.clear();
                if let Some(b) = &bar {
                    b.set_position(i as u64);
                }
            }
        }
        last = est.last().copied();
    }
    w.write_all(&buf)?;
    w.flush()
        .with_context(|| format!("writing {}", output.display()))?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    eprintln!(
        "{}: {} estimates ({}), {:.2} Hz; flagged: {} non-finite, {} saturated, {} gaps, {} time not increasing",
        output.display(),
        n,
        method.name(),
        fs,
        counts[0],
        counts[1],
        counts[2],
        counts[3]
    );
    if let Some(e) = last {
        eprintln!(
            "final offset [{:.3}, {:.3}, {:.3}] m/s^2, sd [{:.3}, {:.3}, {:.3}]",
            e.offset[0], e.offset[1], e.offset[2], e.offset_sd[0], e.offset_sd[1], e.offset_sd[2]
        );
    }
    Ok(())
}

/// Run `incline identify`.
pub fn identify(recording: &Path, truth: &Path, output: &Path) -> Result<()> {
    let rec = input::load(recording)?;
    eprintln!("{}", rec.summary);
    let tr = crate::evaluate::read_truth(truth)?;
    if tr.len() != rec.samples.len() {
        bail!(
            "{} has {} rows but {} has {} samples: the reference needs one row per sample",
            truth.display(),
            tr.len(),
            recording.display(),
            rec.samples.len()
        );
    }
    let up: Vec<[f64; 3]> = tr.iter().map(|r| r.up).collect();
    let b: Option<Vec<[f64; 3]>> = tr.iter().map(|r| r.offset).collect();
    let fs = incline_filter::nominal_rate_hz(&rec.samples)?;
    let id = incline_filter::identify::identify(&rec.samples, &up, b.as_deref(), fs)?;
    let mut p = incline_filter::Params::default();
    id.apply(&mut p);
    let text = format!(
        "# Identified by `incline identify` from {} and {}\n# {}\n{}",
        recording.display(),
        truth.display(),
        id.summary(),
        toml::to_string(&p)?
    );
    std::fs::write(output, text).with_context(|| format!("writing {}", output.display()))?;
    eprintln!("{}: {}", output.display(), id.summary());
    Ok(())
}
