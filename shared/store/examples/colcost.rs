//! CPU cost and size of each Parquet column chunk under a few encodings,
//! on the first N rows of an estimate CSV: where the Parquet writer's time
//! goes, column by column. One thread; the cost is the thread's own CPU
//! time (`/proc/thread-self/schedstat`), so other load on the machine
//! disturbs it little. Figures, not asserts.
//!
//!     cargo run --release -p incline-store --example colcost -- EST.csv [--rows N]

use incline_store::row::COLUMNS;
use incline_store::Row;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::column::writer::{get_column_writer, ColumnWriter};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::file::writer::{SerializedPageWriter, TrackedWrite};
use std::io::BufRead;
use std::sync::Arc;

const GROUP: usize = 65_536;

/// This thread's CPU time so far, ns.
fn thread_cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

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
    let mut s = String::from("message estimate {\n");
    for c in &COLUMNS[..16] {
        s.push_str(&format!("  required double {c};\n"));
    }
    s.push_str("  required int32 flags (INTEGER(32, false));\n}\n");
    let schema = parquet::schema::types::SchemaDescriptor::new(Arc::new(
        parquet::schema::parser::parse_message_type(&s)?,
    ));
    let zstd1 = Compression::ZSTD(ZstdLevel::try_new(1)?);
    let variants = [
        (
            "plain",
            Encoding::PLAIN,
            false,
            EnabledStatistics::Chunk,
            zstd1,
        ),
        (
            "plain-nostats",
            Encoding::PLAIN,
            false,
            EnabledStatistics::None,
            zstd1,
        ),
        (
            "plain-raw",
            Encoding::PLAIN,
            false,
            EnabledStatistics::Chunk,
            Compression::UNCOMPRESSED,
        ),
        (
            "bss",
            Encoding::BYTE_STREAM_SPLIT,
            false,
            EnabledStatistics::Chunk,
            zstd1,
        ),
        (
            "bss-raw",
            Encoding::BYTE_STREAM_SPLIT,
            false,
            EnabledStatistics::Chunk,
            Compression::UNCOMPRESSED,
        ),
        (
            "dict",
            Encoding::PLAIN,
            true,
            EnabledStatistics::Chunk,
            zstd1,
        ),
        (
            "dict-raw",
            Encoding::PLAIN,
            true,
            EnabledStatistics::Chunk,
            Compression::UNCOMPRESSED,
        ),
    ];
    for (name, enc, dict, stats, codec) in variants {
        let props = Arc::new(
            WriterProperties::builder()
                .set_compression(codec)
                .set_dictionary_enabled(dict)
                .set_statistics_enabled(stats)
                .set_encoding(enc)
                .build(),
        );
        print!("{name:14}");
        for (i, col) in cols.iter().enumerate() {
            let t0 = thread_cpu_ns();
            let mut bytes = 0usize;
            for start in (0..n).step_by(GROUP) {
                let end = (start + GROUP).min(n);
                let mut buf = TrackedWrite::new(Vec::new());
                {
                    let pages = Box::new(SerializedPageWriter::new(&mut buf));
                    let mut w = get_column_writer(schema.column(i), props.clone(), pages);
                    if let ColumnWriter::DoubleColumnWriter(c) = &mut w {
                        c.write_batch(&col[start..end], None, None)?;
                    }
                    w.close()?;
                }
                bytes += buf.bytes_written();
            }
            let ns = (thread_cpu_ns() - t0) as f64 / n as f64;
            print!(" {}:{ns:.0}/{:.2}", COLUMNS[i], bytes as f64 / n as f64);
        }
        println!();
    }
    Ok(())
}
