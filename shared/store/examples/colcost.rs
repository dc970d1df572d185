//! CPU cost and size of each Parquet column chunk under a few encodings,
//! on the first N rows of an estimate CSV: where the Parquet writer's time
//! goes, column by column (one thread; figures, not asserts).
//!
//!     cargo run --release -p incline-store --example colcost -- EST.csv [--rows N]

use incline_store::row::COLUMNS;
use incline_store::Row;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::data_type::{DoubleType, Int32Type};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::ColumnPath;
use std::io::BufRead;
use std::sync::Arc;
use std::time::Instant;

const GROUP: usize = 65_536;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let input = args.next().ok_or("EST.csv")?;
    let mut rows = 1_000_000usize;
    while let Some(a) = args.next() {
        if a == "--rows" {
            rows = args.next().ok_or("--rows N")?.parse()?;
        }
    }
    let f = std::io::BufReader::new(std::fs::File::open(&input)?);
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); 16];
    let mut flags: Vec<i32> = Vec::new();
    for line in f.split(b'\n').skip(1).take(rows) {
        let mut l = line?;
        l.push(b'\n');
        let r = Row::parse_csv(&l).ok_or("bad row")?;
        for (c, v) in cols.iter_mut().zip(r.values) {
            c.push(v);
        }
        flags.push(r.flags as i32);
    }
    let n = flags.len();
    let variants: [(&str, Option<Encoding>, bool, EnabledStatistics); 6] = [
        ("plain", Some(Encoding::PLAIN), false, EnabledStatistics::Chunk),
        ("plain-nostats", Some(Encoding::PLAIN), false, EnabledStatistics::None),
        ("bss", Some(Encoding::BYTE_STREAM_SPLIT), false, EnabledStatistics::Chunk),
        ("bss-nostats", Some(Encoding::BYTE_STREAM_SPLIT), false, EnabledStatistics::None),
        ("dict", Some(Encoding::PLAIN), true, EnabledStatistics::Chunk),
        ("dict-nostats", Some(Encoding::PLAIN), true, EnabledStatistics::None),
    ];
    let level: i32 = std::env::var("LEVEL").ok().and_then(|v| v.parse().ok()).unwrap_or(1);
    for (name, enc, dict, stats) in variants {
        let mut b = WriterProperties::builder()
            .set_compression(if level == 0 {
                Compression::UNCOMPRESSED
            } else {
                Compression::ZSTD(ZstdLevel::try_new(level)?)
            })
            .set_dictionary_enabled(dict)
            .set_statistics_enabled(stats);
        if let Some(e) = enc {
            b = b.set_encoding(e);
        }
        b = b
            .set_column_encoding(ColumnPath::from("flags"), Encoding::PLAIN)
            .set_column_dictionary_enabled(ColumnPath::from("flags"), true);
        let props = Arc::new(b.build());
        let mut s = String::from("message estimate {\n");
        for c in &COLUMNS[..16] {
            s.push_str(&format!("  required double {c};\n"));
        }
        s.push_str("  required int32 flags (INTEGER(32, false));\n}\n");
        let schema = Arc::new(parquet::schema::parser::parse_message_type(&s)?);
        let mut w = SerializedFileWriter::new(Vec::<u8>::new(), schema, props)?;
        let mut secs = [0.0f64; 17];
        let mut bytes = [0u64; 17];
        let mut start = 0;
        while start < n {
            let end = (start + GROUP).min(n);
            let mut rg = w.next_row_group()?;
            for (i, col) in cols.iter().enumerate() {
                let t = Instant::now();
                let mut c = rg.next_column()?.ok_or("cols")?;
                c.typed::<DoubleType>().write_batch(&col[start..end], None, None)?;
                c.close()?;
                secs[i] += t.elapsed().as_secs_f64();
            }
            let t = Instant::now();
            let mut c = rg.next_column()?.ok_or("flags")?;
            c.typed::<Int32Type>().write_batch(&flags[start..end], None, None)?;
            c.close()?;
            secs[16] += t.elapsed().as_secs_f64();
            let md = rg.close()?;
            for (i, cm) in md.columns().iter().enumerate() {
                bytes[i] += cm.compressed_size() as u64;
            }
            start = end;
        }
        let total: f64 = secs.iter().sum();
        let tb: u64 = bytes.iter().sum();
        print!("{name:14} total {:6.1} ns/row {:5.2} B/row |", total * 1e9 / n as f64, tb as f64 / n as f64);
        for i in 0..17 {
            print!(" {}:{:.1}ns/{:.2}B", COLUMNS[i], secs[i] * 1e9 / n as f64, bytes[i] as f64 / n as f64);
        }
        println!();
    }
    Ok(())
}
