#![allow(clippy::unwrap_used)]
//! `incline estimate -o` in every format on real .cwa files: the Parquet
//! file (row groups encoded on the encoder thread) holds exactly the CSV's
//! values, the zstd journal exactly its bytes, and `bench estimate` prints
//! its figures.

use incline_store::{JournalRows, ParquetRows};
use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_incline"))
}

fn data() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipping: ../shared/data not found");
        None
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("incline-estfmt-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn estimate(input: &Path, out: &Path) {
    estimate_with(input, out, &[]);
}

fn estimate_with(input: &Path, out: &Path, extra: &[&str]) {
    let o = bin()
        .arg("estimate")
        .arg(input)
        .arg("-o")
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn every_format_holds_the_csv_values() {
    let Some(data) = data() else { return };
    let d = tmp("formats");
    for file in ["ax3_testfile.cwa", "ax6_testfile.cwa"] {
        let input = data.join("cwa").join(file);
        let csv = d.join(format!("{file}.csv"));
        let zst = d.join(format!("{file}.csv.zst"));
        let pq = d.join(format!("{file}.parquet"));
        let fast = d.join(format!("{file}.fast.parquet"));
        for out in [&csv, &zst, &pq] {
            estimate(&input, out);
        }
        estimate_with(&input, &fast, &["--parquet-encoding", "fast"]);
        let want = std::fs::read(&csv).unwrap();
        let body = &want[want.iter().position(|&b| b == b'\n').unwrap() + 1..];
        let mut j = JournalRows::open(&zst).unwrap();
        let mut lines = Vec::new();
        while let Some(l) = j.next_line().unwrap() {
            lines.extend_from_slice(l);
        }
        assert_eq!(lines, body, "{file}: the journal holds the CSV rows");
        let mut rows = ParquetRows::open(&pq).unwrap();
        let mut back = Vec::new();
        while let Some(r) = rows.next_row().unwrap() {
            r.push_csv(&mut back);
        }
        assert_eq!(back, body, "{file}: Parquet back to CSV");
        let mut fast_rows = ParquetRows::open(&fast).unwrap();
        let mut fast_back = Vec::new();
        while let Some(r) = fast_rows.next_row().unwrap() {
            r.push_csv(&mut fast_back);
        }
        assert_eq!(fast_back, body, "{file}: the fast Parquet back to CSV");
        assert_ne!(
            std::fs::read(&fast).unwrap(),
            std::fs::read(&pq).unwrap(),
            "{file}: the fast encoding is another file"
        );
        let mut j = JournalRows::open(&csv).unwrap();
        let mut n = 0;
        while j.next_row().unwrap().is_some() {
            n += 1;
        }
        assert_eq!(n, rows.num_rows(), "{file}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn bench_estimate_prints_a_line_per_format() {
    let Some(data) = data() else { return };
    let d = tmp("bench");
    let o = bin()
        .args([
            "bench",
            "estimate",
            "--format",
            "parquet,csv,csv.zst",
            "--input",
        ])
        .arg(data.join("cwa").join("ax3_testfile.cwa"))
        .arg("--dir")
        .arg(&d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3, "{text}");
    for (l, f) in lines.iter().zip(["parquet", "csv", "csv.zst"]) {
        assert_eq!(l["stage"], "estimate");
        assert_eq!(l["format"], f);
        assert_eq!(l["samples"], 17_400);
        assert!(l["samples_per_s"].as_f64().unwrap() > 0.0);
        assert!(l["bytes"].as_u64().unwrap() > 0);
    }
    assert_eq!(std::fs::read_dir(&d).unwrap().count(), 0, "outputs removed");
    let _ = std::fs::remove_dir_all(&d);
}
