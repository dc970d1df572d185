//! `incline estimate` and `incline identify`: a recording in, one estimate
//! per sample out, written with the shared estimate formatter.

use crate::input;
use anyhow::{bail, Context, Result};
use incline_filter::{flags, params::Axis, Method};
use std::io::IsTerminal;
use std::path::Path;

/// Whether and how `incline estimate` calibrates.
pub struct Calibration {
    /// Calibrate (`--calibrate`).
    pub on: bool,
    /// Settings file (`--calibration`).
    pub settings: Option<std::path::PathBuf>,
}

/// Run `incline estimate` with these Parquet encodings (for a `.parquet`
/// output); returns the number of estimates written.
#[allow(clippy::too_many_arguments)]
pub fn run_counted(
    input_path: &Path,
    output: &Path,
    method: Method,
    params: Option<&Path>,
    axis: Option<Axis>,
    saturation: Option<f64>,
    rate: Option<f64>,
    calibration: Calibration,
    parquet_encoding: incline_store::ParquetEncoding,
) -> Result<u64> {
    let mut p = input::load_params(params)?;
    let cal_model = if calibration.on {
        if method != Method::Kalman {
            bail!(
                "--calibrate runs with --method kalman (the real-time filter), not {}",
                method.name()
            );
        }
        Some(crate::calibrate::load_model(
            calibration.settings.as_deref(),
        )?)
    } else {
        None
    };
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
    let mut src = input::open(input_path)?;
    let head_rate = src.nominal_rate_hz()?;
    if src.head_len() == 0 {
        eprintln!("{}", src.summary());
        for pr in src.problems() {
            eprintln!("  {pr}");
        }
        bail!("{}: no samples", input_path.display());
    }
    let fs = match (p.sample_rate_hz, head_rate) {
        (Some(f), _) => f,
        (None, Some(f)) => f,
        // Today's rule: the causal filter falls back on 100 Hz, the
        // offline methods need the rate (one sample: 100 Hz).
        (None, None) if method == Method::Kalman || (src.head_len() < 2 && src.read_all()) => 100.0,
        (None, None) => bail!(
            "{}: cannot find the sample rate: fewer than two samples with increasing, finite time",
            input_path.display()
        ),
    };
    let blocks = incline_filter::stream::Blocks::default_at(fs);
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new_spinner();
        b.set_style(
            indicatif::ProgressStyle::with_template("{msg} {pos} samples ({per_sec})")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        b.set_message(method.name());
        b
    });
    // The format by the output's extension: .csv (the interface, byte for
    // byte what the station records), .csv.zst (zstd frames), .parquet; any
    // other extension is plain CSV, as it always was.
    let format = incline_store::Format::from_path(output).unwrap_or(incline_store::Format::Csv);
    // Parquet row groups are encoded on a thread of their own (the same
    // file, byte for byte).
    let opts = incline_store::SinkOptions {
        parquet_encode_thread: true,
        parquet_encode_workers: ENCODE_WORKERS,
        parquet_encoding,
        row_group_rows: ROW_GROUP_ROWS,
        ..Default::default()
    };
    let mut sink: Box<dyn incline_store::EstimateSink> = match format {
        incline_store::Format::Csv => Box::new(
            incline_store::CsvSink::create(output, opts)
                .with_context(|| format!("creating {}", output.display()))?,
        ),
        _ => incline_store::create_sink(output, opts)
            .with_context(|| format!("creating {}", output.display()))?,
    };
    // The sink (formatting, encoding, writing) runs on a thread of its own,
    // fed batches of estimates through a bounded channel; emptied batches
    // come back for reuse. An empty batch ends the run: the sink finishes.
    // Without it (the run failed) the sink is dropped unfinished, as before.
    let (est_tx, est_rx) = std::sync::mpsc::sync_channel::<Vec<incline_filter::Estimate>>(2);
    let (back_tx, back_rx) = std::sync::mpsc::sync_channel::<Vec<incline_filter::Estimate>>(4);
    let writer = std::thread::Builder::new()
        .name("estimate-sink".into())
        .spawn(
            move || -> Result<Option<incline_store::FinishReport>, incline_store::StoreError> {
                for mut batch in est_rx {
                    if batch.is_empty() {
                        return sink.finish().map(Some);
                    }
                    sink.push_batch(&batch)?;
                    batch.clear();
                    let _ = back_tx.try_send(batch);
                }
                Ok(None)
            },
        )
        .context("starting the writer thread")?;
    let mut batch: Vec<incline_filter::Estimate> = Vec::with_capacity(BATCH);
    let mut counts = [0u64; 4];
    let mut n = 0u64;
    let mut last = None;
    // The file is read and decoded on a second thread, a chunk of samples
    // at a time through a bounded channel (memory stays bounded).
    type Chunk = Vec<(incline_filter::Sample, Option<f64>)>;
    let (tx, rx) = std::sync::mpsc::sync_channel::<Result<Chunk>>(4);
    let reader = std::thread::spawn(move || {
        loop {
            let mut chunk = Vec::with_capacity(CHUNK);
            let failed = src.next_batch(&mut chunk, CHUNK).err();
            let end = chunk.len() < CHUNK;
            if !chunk.is_empty() && tx.send(Ok(chunk)).is_err() {
                break;
            }
            if let Some(e) = failed {
                let _ = tx.send(Err(e.into()));
                break;
            }
            if end {
                break;
            }
        }
        src
    });
    let mut chunk: std::vec::IntoIter<(incline_filter::Sample, Option<f64>)> =
        Vec::new().into_iter();
    let mut next = || -> Result<Option<(incline_filter::Sample, Option<f64>)>> {
        loop {
            if let Some(s) = chunk.next() {
                return Ok(Some(s));
            }
            match rx.recv() {
                Ok(c) => chunk = c?.into_iter(),
                Err(_) => return Ok(None),
            }
        }
    };
    let mut emit = |e: &incline_filter::Estimate| -> Result<()> {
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
        batch.push(*e);
        if batch.len() >= BATCH {
            let next = back_rx
                .try_recv()
                .unwrap_or_else(|_| Vec::with_capacity(BATCH));
            if est_tx.send(std::mem::replace(&mut batch, next)).is_err() {
                bail!("the writer stopped");
            }
        }
        n += 1;
        if n.is_multiple_of(65_536) {
            if let Some(b) = &bar {
                b.set_position(n);
            }
        }
        last = Some(*e);
        Ok(())
    };
    let mut cal_summary = None;
    let ran = match &cal_model {
        None => {
            let mut next_sample = || next().map(|o| o.map(|(s, _)| s));
            incline_filter::stream::run(&mut next_sample, &p, method, fs, blocks, &mut emit)
        }
        Some(m) => (|| -> Result<()> {
            let mut pf = p.clone();
            pf.sample_rate_hz = Some(fs);
            let mut f = incline_filter::calibration::CalibratedKalman::new(&pf, fs, m)?;
            while let Some((s, temp)) = next()? {
                emit(&f.step(&s, temp))?;
            }
            cal_summary = Some(f.cal.summary());
            Ok(())
        })(),
    };
    let ran = ran.and_then(|()| {
        if !batch.is_empty() && est_tx.send(std::mem::take(&mut batch)).is_err() {
            bail!("the writer stopped");
        }
        if est_tx.send(Vec::new()).is_err() {
            bail!("the writer stopped");
        }
        Ok(())
    });
    drop(est_tx);
    // The writer's own error first: it is why the run stopped, if it did.
    let written = writer
        .join()
        .map_err(|_| anyhow::anyhow!("the writer thread panicked"))?
        .with_context(|| format!("writing {}", output.display()))?;
    ran?;
    if written.is_none() {
        bail!(
            "writing {}: the writer stopped before the end",
            output.display()
        );
    }
    let src = reader
        .join()
        .map_err(|_| anyhow::anyhow!("the reader thread panicked"))?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    eprintln!("{}", src.summary());
    for pr in src.problems() {
        eprintln!("  {pr}");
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
    if let Some(s) = cal_summary {
        eprintln!("calibration {}", serde_json::to_string(&s)?);
    }
    Ok(n)
}

/// Samples per chunk from the reader thread.
const CHUNK: usize = 8192;

/// Estimates per batch to the writer thread.
const BATCH: usize = 4096;

/// Threads encoding the column chunks of a Parquet row group. One: on this
/// 2-core machine the four threads (read, filter, rows, encode) already
/// keep both cores busy, and two workers cost more CPU (a thread pair per
/// group, caches shared) and memory (75-80 MB against 57-66 MB peak for
/// the day) than they save; with more cores, more (the same file).
const ENCODE_WORKERS: usize = 1;

/// The Parquet encodings of `incline estimate`.
pub const PARQUET_ENCODING: incline_store::ParquetEncoding =
    incline_store::ParquetEncoding::PerColumn;

/// Rows per Parquet row group here: with the encoder thread up to three
/// groups exist (filling, encoding, one spare), ~9 MB each at this size.
const ROW_GROUP_ROWS: usize = 1 << 16;

/// Run `incline identify`.
pub fn identify(recording: &Path, truth: &Path, output: &Path) -> Result<()> {
    let rec = input::load(recording)?;
    eprintln!("{}", rec.summary);
    for pr in &rec.problems {
        eprintln!("  {pr}");
    }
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
