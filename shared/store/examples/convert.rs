//! Writes one estimate CSV (what `incline estimate` writes) in every format
//! and converts the journals to Parquet, printing sizes and times as JSON
//! lines: the figures of "bytes per segment per day".
//!
//!     cargo run --release -p incline-store --example convert -- EST.csv OUT_DIR
//!
//! OUT_DIR gets `NAME.csv.zst` (the journal, 1 MiB frames, as the station
//! writes it), `NAME.parquet` (converted from the CSV) and
//! `NAME.from-zst.parquet` (converted from the journal); the two Parquet
//! files must be byte-identical, which this checks.

use incline_store::{convert_journal_to_parquet, create_sink, JournalRows, SinkOptions};
use std::path::PathBuf;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (only_append, args) = match args.first().map(String::as_str) {
        Some("--open-append-only") => (true, &args[1..]),
        _ => (false, &args[..]),
    };
    let [input, out] = args else {
        return Err("usage: convert [--open-append-only] EST.csv OUT_DIR".into());
    };
    let input = PathBuf::from(input);
    let out = PathBuf::from(out);
    std::fs::create_dir_all(&out)?;
    let stem = input
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_suffix(".csv"))
        .ok_or("the input must be a .csv")?
        .to_string();
    let csv_bytes = std::fs::metadata(&input)?.len();

    // The journal, as the station writes it: CSV rows in, one frame per MiB.
    let zst = out.join(format!("{stem}.csv.zst"));
    if only_append {
        return open_append(&zst);
    }
    let t0 = Instant::now();
    let mut rows = JournalRows::open(&input)?;
    let mut sink = create_sink(&zst, SinkOptions::default())?;
    let mut batch = Vec::with_capacity(1 << 16);
    let mut n = 0u64;
    while let Some(line) = rows.next_line()? {
        batch.extend_from_slice(line);
        n += 1;
        if batch.len() >= 60_000 {
            sink.push_csv_rows(&batch)?;
            batch.clear();
        }
    }
    sink.push_csv_rows(&batch)?;
    let r = sink.finish()?;
    let zst_s = t0.elapsed().as_secs_f64();
    println!(
        "{{\"file\":{:?},\"format\":\"csv.zst\",\"rows\":{n},\"bytes\":{},\"bytes_per_row\":{:.2},\"ratio_to_csv\":{:.4},\"seconds\":{zst_s:.2}}}",
        zst.display().to_string(),
        r.bytes,
        r.bytes as f64 / n as f64,
        r.bytes as f64 / csv_bytes as f64
    );
    for (src, name) in [
        (&input, format!("{stem}.parquet")),
        (&zst, format!("{stem}.from-zst.parquet")),
    ] {
        let target = out.join(name);
        let t0 = Instant::now();
        let rep = convert_journal_to_parquet(src, &target)?;
        let s = t0.elapsed().as_secs_f64();
        println!(
            "{{\"file\":{:?},\"format\":\"parquet\",\"from\":{:?},\"rows\":{},\"bytes\":{},\"bytes_per_row\":{:.2},\"ratio_to_csv\":{:.4},\"torn_bytes\":{},\"seconds_incl_verify\":{s:.2}}}",
            target.display().to_string(),
            src.display().to_string(),
            rep.rows,
            rep.parquet_bytes,
            rep.parquet_bytes as f64 / rep.rows.max(1) as f64,
            rep.parquet_bytes as f64 / csv_bytes as f64,
            rep.torn_bytes
        );
    }
    open_append(&zst)?;
    let same = same_bytes(
        &out.join(format!("{stem}.parquet")),
        &out.join(format!("{stem}.from-zst.parquet")),
    )?;
    println!("{{\"parquet_from_csv_equals_parquet_from_journal\":{same}}}");
    Ok(())
}

/// Whether two files hold the same bytes (compared 1 MiB at a time).
fn same_bytes(a: &std::path::Path, b: &std::path::Path) -> std::io::Result<bool> {
    use std::io::Read;
    if std::fs::metadata(a)?.len() != std::fs::metadata(b)?.len() {
        return Ok(false);
    }
    let (mut fa, mut fb) = (std::fs::File::open(a)?, std::fs::File::open(b)?);
    let (mut ba, mut bb) = (vec![0u8; 1 << 20], vec![0u8; 1 << 20]);
    loop {
        let n = fa.read(&mut ba)?;
        if n == 0 {
            return Ok(true);
        }
        fb.read_exact(&mut bb[..n])?;
        if ba[..n] != bb[..n] {
            return Ok(false);
        }
    }
}

/// Continuing the day after a restart: how long finding the last frame takes.
fn open_append(zst: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    let t0 = Instant::now();
    let (j, resume) = incline_store::ZstdJournal::open_append(zst, SinkOptions::default())?;
    let s = t0.elapsed().as_secs_f64();
    drop(j);
    println!(
        "{{\"open_append\":{:?},\"seconds\":{s:.4},\"torn_bytes\":{},\"last_line_bytes\":{}}}",
        zst.display().to_string(),
        resume.torn_bytes,
        resume.last_line.map_or(0, |l| l.len())
    );
    Ok(())
}
