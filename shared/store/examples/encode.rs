//! Encoder speed of each format alone, one core: estimates already in
//! memory go through a sink into a file under the temp dir; prints one JSON
//! line per format and path (push of estimates, push of CSV rows) and per
//! reader. Figures, not asserts: compare them as ratios within one run.
//!
//!     cargo run --release -p incline-store --example encode -- [EST.csv] [--rows N] [--repeat R]
//!
//! With an estimate CSV (what `incline estimate` writes) its first N rows
//! are used (default 2,000,000); without one, synthetic estimates.
//! `--dir DIR` writes there (e.g. /dev/shm, to leave the disk out);
//! `csv.zst-level3`, `parquet-plain`, `parquet-bss` and `parquet-thread`
//! are the defaults with zstd level 3, all value columns PLAIN, all
//! BYTE_STREAM_SPLIT, and the encoder thread, in the same run; ENCODE_FORMATS=csv,parquet
//! picks some.

use incline_devices::estimate_csv;
use incline_filter::Estimate;
use incline_store::{create_sink, JournalReader, JournalRows, ParquetRows, Row, SinkOptions};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// CPU seconds (user + system) this process has used, from /proc (10 ms
/// ticks): on a shared machine, rows per CPU second is the figure less
/// disturbed by other processes than rows per wall second.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    // Fields after the ")" that closes the command name: utime is the 12th, stime the 13th.
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| {
        f.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (ticks(11) + ticks(12)) / 100.0
}

fn estimate_of(r: &Row) -> Estimate {
    let v = &r.values;
    Estimate {
        t: v[0],
        incl_deg: v[1],
        up: [v[2], v[3], v[4]],
        offset: [v[5], v[6], v[7]],
        offset_sd: [v[8], v[9], v[10]],
        free_acc: [v[13], v[14], v[15]],
        flags: r.flags,
    }
}

fn synthetic(n: usize) -> Vec<Estimate> {
    (0..n)
        .map(|i| {
            let t = i as f64 * 0.01;
            let a = (t * 0.7).sin() * 0.4;
            let up = [a.sin(), (t * 0.3).cos() * 0.1, a.cos()];
            Estimate {
                t,
                incl_deg: a.abs().to_degrees(),
                up,
                offset: [0.01, -0.02, 0.03],
                offset_sd: [0.05, 0.05, 0.4],
                free_acc: [(t * 13.0).sin(), (t * 7.0).cos(), (t * 3.0).sin() * 0.5],
                flags: if i % 1000 == 0 { 64 } else { 0 },
            }
        })
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mut input: Option<PathBuf> = None;
    let mut rows = 2_000_000usize;
    let mut repeat = 3usize;
    let mut base = std::env::temp_dir();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--rows" => rows = args.next().ok_or("--rows N")?.parse()?,
            "--repeat" => repeat = args.next().ok_or("--repeat R")?.parse()?,
            "--dir" => base = PathBuf::from(args.next().ok_or("--dir DIR")?),
            _ => input = Some(PathBuf::from(a)),
        }
    }
    let es: Vec<Estimate> = match &input {
        Some(p) => {
            let mut r = JournalRows::open(p)?;
            let mut v = Vec::with_capacity(rows);
            while v.len() < rows {
                match r.next_row()? {
                    Some(row) => v.push(estimate_of(&row)),
                    None => break,
                }
            }
            v
        }
        None => synthetic(rows),
    };
    let n = es.len();
    // The baseline: formatting the CSV rows alone, into memory.
    let mut csv = Vec::new();
    let mut best = f64::INFINITY;
    let mut best_cpu = f64::INFINITY;
    for _ in 0..repeat {
        csv.clear();
        let t0 = Instant::now();
        let c0 = cpu_seconds();
        for e in &es {
            estimate_csv::push_row(&mut csv, e);
        }
        best = best.min(t0.elapsed().as_secs_f64());
        best_cpu = best_cpu.min(cpu_seconds() - c0);
    }
    println!(
        "{{\"baseline\":\"estimate_csv::push_row into memory\",\"rows_per_s\":{:.0},\"rows_per_cpu_s\":{:.0},\"seconds\":{best:.3}}}",
        n as f64 / best,
        n as f64 / best_cpu
    );
    let only: Vec<String> = std::env::var("ENCODE_FORMATS")
        .map(|s| s.split(',').map(str::to_string).collect())
        .unwrap_or_else(|_| {
            [
                "csv",
                "csv.zst",
                "csv.zst-level3",
                "parquet",
                "parquet-plain",
                "parquet-bss",
                "parquet-thread",
            ]
            .map(String::from)
            .to_vec()
        });
    let dir = base.join(format!("incline-store-encode-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let opts = SinkOptions::default();
    println!(
        "{{\"rows\":{n},\"csv_bytes\":{},\"source\":{:?}}}",
        csv.len(),
        input
            .as_deref()
            .map_or("synthetic".into(), |p| p.display().to_string())
    );
    for label in [
        "csv",
        "csv.zst",
        "csv.zst-level3",
        "parquet",
        "parquet-plain",
        "parquet-bss",
        "parquet-thread",
    ] {
        if !only.iter().any(|o| o == label) {
            continue;
        }
        // The same format with one option changed, in the same run.
        let (ext, opts) = match label.split_once('-') {
            Some((ext, "level3")) => (
                ext,
                SinkOptions {
                    zstd_level: 3,
                    ..opts
                },
            ),
            Some((ext, "bss")) => (
                ext,
                SinkOptions {
                    parquet_encoding: incline_store::ParquetEncoding::ByteStreamSplit,
                    ..opts
                },
            ),
            Some((ext, "plain")) => (
                ext,
                SinkOptions {
                    parquet_encoding: incline_store::ParquetEncoding::Plain,
                    ..opts
                },
            ),
            Some((ext, _)) => (
                ext,
                SinkOptions {
                    parquet_encode_thread: true,
                    ..opts
                },
            ),
            None => (label, opts),
        };
        let path = dir.join(format!("bench.{ext}"));
        for how in ["estimates", "csv_rows"] {
            let mut best = f64::INFINITY;
            let mut best_cpu = f64::INFINITY;
            let mut bytes = 0;
            for _ in 0..repeat {
                let t0 = Instant::now();
                let c0 = cpu_seconds();
                let mut s = create_sink(&path, opts)?;
                if how == "estimates" {
                    for chunk in es.chunks(4096) {
                        s.push_batch(chunk)?;
                    }
                } else {
                    // Whole rows, ~64 KiB at a time, as a publisher would hand them.
                    let mut start = 0;
                    while start < csv.len() {
                        let mut end = (start + 65_536).min(csv.len());
                        while end < csv.len() && csv[end - 1] != b'\n' {
                            end += 1;
                        }
                        s.push_csv_rows(&csv[start..end])?;
                        start = end;
                    }
                }
                let r = s.finish()?;
                best = best.min(t0.elapsed().as_secs_f64());
                best_cpu = best_cpu.min(cpu_seconds() - c0);
                bytes = r.bytes;
            }
            println!(
                "{{\"format\":\"{label}\",\"input\":\"{how}\",\"rows_per_s\":{:.0},\"rows_per_cpu_s\":{:.0},\"seconds\":{best:.3},\"bytes\":{bytes},\"bytes_per_row\":{:.2}}}",
                n as f64 / best,
                n as f64 / best_cpu,
                bytes as f64 / n as f64
            );
        }
        read_back(&path, ext, n, repeat)?;
    }
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}

fn read_back(
    path: &Path,
    ext: &str,
    n: usize,
    repeat: usize,
) -> Result<(), Box<dyn std::error::Error>> {
    let mut best = f64::INFINITY;
    let mut got = 0;
    for _ in 0..repeat {
        let t0 = Instant::now();
        got = 0;
        match ext {
            "parquet" => {
                let mut r = ParquetRows::open(path)?;
                while r.next_row()?.is_some() {
                    got += 1;
                }
            }
            "csv.zst" => {
                let f = std::io::BufReader::new(std::fs::File::open(path)?);
                let mut r = JournalReader::new(f, path)?;
                while let Some(fr) = r.next_frame()? {
                    got += fr.data.iter().filter(|&&b| b == b'\n').count();
                }
                got -= 1;
            }
            _ => {
                let mut r = JournalRows::open(path)?;
                while r.next_line()?.is_some() {
                    got += 1;
                }
            }
        }
        best = best.min(t0.elapsed().as_secs_f64());
    }
    println!(
        "{{\"format\":\"{ext}\",\"read\":\"{}\",\"rows\":{got},\"rows_per_s\":{:.0},\"seconds\":{best:.3}}}",
        match ext {
            "parquet" => "ParquetRows::next_row",
            "csv.zst" => "JournalReader::next_frame",
            _ => "JournalRows::next_line",
        },
        n as f64 / best
    );
    Ok(())
}
