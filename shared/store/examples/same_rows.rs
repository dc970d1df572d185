//! Whether two estimate files (`.csv`, `.csv.zst` or `.parquet`, any mix)
//! hold the same rows, value for value (bits; NaN equal to NaN): prints
//! the row count, or the first row that differs and exits 1.
//!
//!     cargo run --release -p incline-store --example same_rows -- A B

use incline_store::{JournalRows, ParquetRows, Row, StoreError};
use std::path::Path;

enum Rows {
    Parquet(ParquetRows),
    Journal(JournalRows),
}

impl Rows {
    fn open(p: &Path) -> Result<Self, StoreError> {
        Ok(if p.extension().is_some_and(|e| e == "parquet") {
            Rows::Parquet(ParquetRows::open(p)?)
        } else {
            Rows::Journal(JournalRows::open(p)?)
        })
    }

    fn next(&mut self) -> Result<Option<Row>, StoreError> {
        match self {
            Rows::Parquet(r) => r.next_row(),
            Rows::Journal(r) => r.next_row(),
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [a, b] = args.as_slice() else {
        return Err("give two files".into());
    };
    let (mut x, mut y) = (Rows::open(Path::new(a))?, Rows::open(Path::new(b))?);
    let mut n = 0u64;
    loop {
        match (x.next()?, y.next()?) {
            (None, None) => break,
            (Some(r), Some(s)) if r.same(&s) => n += 1,
            (r, s) => {
                println!("row {n} differs: {r:?} / {s:?}");
                std::process::exit(1);
            }
        }
    }
    println!("{n} rows, the same values");
    Ok(())
}
