//! The recorder's writer on real files: rotation at UTC midnight without a
//! lost or repeated row, a crash in the middle of a zstd frame (the torn
//! frame cut, every earlier row intact, the next run continuing), a full
//! disk (a small tmpfs: rows beyond the hold counted as unwritten, marked
//! as a gap, writing resumed when space returns; a disk full for a moment
//! loses nothing), and retention.
//!
//! The writer runs in-process here (it is a thread of the publisher); the
//! publisher's own crash and restart are tested with real processes in
//! `tools/incline/tests/recording.rs`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use incline_devices::estimate_csv;
use incline_filter::{flags, Estimate};
use incline_publisher::recording::journal::{read_all, read_segment};
use incline_publisher::recording::writer::{self, Row, SegmentShared, SegmentStart, ToWriter};
use incline_publisher::recording::{
    Compression, Cursor, PeriodClock, RecordingOptions, Rotation, SegmentPaths,
};

struct TmpDir(PathBuf);
impl Drop for TmpDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
fn tmp(tag: &str) -> TmpDir {
    let d = std::env::temp_dir().join(format!("incline-rec-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TmpDir(d)
}

/// A small tmpfs at `at` (root only), unmounted on drop.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Option<Self> {
        std::fs::create_dir_all(at).unwrap();
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        ok.then(|| Tmpfs(at.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

fn est(t: f64) -> Estimate {
    Estimate {
        t,
        incl_deg: (t * 0.37).sin() * 40.0,
        up: [0.1, (t * 0.01).cos(), 0.2],
        offset: [0.01, -0.02, 0.03],
        offset_sd: [0.5, 0.4, 0.3],
        free_acc: [t.sin(), 0.0, -0.5],
        flags: 0,
    }
}

fn opts(rotation: Rotation, compression: Compression) -> RecordingOptions {
    RecordingOptions {
        rotation,
        compression,
        zstd_level: 3,
        parquet: false,
        keep_days: None,
        clock: PeriodClock::Device,
    }
}

fn paths(dir: &Path, o: &RecordingOptions) -> SegmentPaths {
    SegmentPaths {
        dir: dir.to_path_buf(),
        segment: "trunk".into(),
        rotation: o.rotation,
        compression: o.compression,
    }
}

/// One writer run: restores the segment, writes `rows` (seq from
/// `first_seq`), stops; returns the shared counters.
fn run_writer(
    dir: &Path,
    o: &RecordingOptions,
    rows: &[Estimate],
    first_seq: u64,
) -> Arc<SegmentShared> {
    let p = paths(dir, o);
    let (cursor, journal, _) = writer::restore(&p, o).expect("restore");
    let shared = Arc::new(SegmentShared::default());
    let start = SegmentStart {
        paths: p,
        segment_id: 0,
        cursor,
        journal,
        shared: shared.clone(),
        metrics: None,
    };
    let (tx, rx) = crossbeam_channel::bounded(64);
    let o2 = o.clone();
    let h = std::thread::spawn(move || writer::run(None, o2, vec![start], rx));
    for (k, chunk) in rows.chunks(100).enumerate() {
        let rows = chunk
            .iter()
            .enumerate()
            .map(|(i, e)| Row {
                seq: first_seq + (k * 100 + i) as u64,
                e: *e,
            })
            .collect();
        tx.send(ToWriter::Rows {
            seg: 0,
            rows,
            gaps: Vec::new(),
        })
        .unwrap();
    }
    drop(tx);
    h.join().unwrap();
    shared
}

fn expected_csv(rows: &[Estimate]) -> Vec<u8> {
    let mut v = format!("{}\n", estimate_csv::HEADER).into_bytes();
    for e in rows {
        estimate_csv::push_row(&mut v, e);
    }
    v
}

// 2026-12-16T23:59:00Z.
const BEFORE_MIDNIGHT: f64 = 1_797_465_540.0;

#[test]
fn a_recording_across_midnight_rotates_without_losing_or_repeating_a_row() {
    let d = tmp("midnight");
    let o = opts(Rotation::Day, Compression::Zstd);
    // Two minutes at 100 Hz around midnight, written in two publisher runs.
    let rows: Vec<Estimate> = (0..12_000)
        .map(|i| est(BEFORE_MIDNIGHT + i as f64 * 0.01))
        .collect();
    run_writer(&d.0, &o, &rows[..7_000], 0);
    run_writer(&d.0, &o, &rows[7_000..], 7_000);
    let p = paths(&d.0, &o);
    let days: Vec<String> = p
        .periods_on_disk()
        .values()
        .flatten()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(days, vec!["2026-12-16.csv.zst", "2026-12-17.csv.zst"]);
    // Each day a file of its own with its own header, the rows split at
    // midnight exactly.
    let day1 =
        String::from_utf8(read_all(&p.folder().join("2026-12-16.csv.zst")).unwrap()).unwrap();
    assert_eq!(day1.lines().count(), 1 + 6_000);
    assert!(day1
        .lines()
        .nth(6_000)
        .unwrap()
        .starts_with("1797465599.990000,"));
    let all = read_segment(&p).unwrap();
    assert_eq!(
        all,
        expected_csv(&rows),
        "days concatenated = one recording"
    );
    // The cursor knows the last row.
    let c = Cursor::load(&p.cursor()).unwrap();
    assert_eq!(c.after.seq, Some(11_999));
    assert_eq!(c.counters.rows, 12_000);
    assert!(!p.gaps().exists(), "no gap");
}

#[test]
fn a_torn_zstd_frame_is_cut_and_every_earlier_row_kept() {
    let d = tmp("torn");
    let o = opts(Rotation::Never, Compression::Zstd);
    let rows: Vec<Estimate> = (0..5_000).map(|i| est(i as f64 * 0.01)).collect();
    run_writer(&d.0, &o, &rows[..3_000], 0);
    let p = paths(&d.0, &o);
    let file = p.journal(None);
    let good = std::fs::read(&file).unwrap();
    // A crash in the middle of the next frame: half a frame at the end,
    // and a cursor that promised the whole frame.
    let frame = zstd::bulk::compress(&expected_csv(&rows[3_000..3_100])[..], 3).unwrap();
    let mut torn = good.clone();
    torn.extend_from_slice(&frame[..frame.len() / 2]);
    std::fs::write(&file, &torn).unwrap();
    assert_eq!(read_all(&file).unwrap(), expected_csv(&rows[..3_000]));
    // Without its cursor too: the recording alone says where it ends.
    std::fs::remove_file(p.cursor()).unwrap();
    run_writer(&d.0, &o, &rows[3_000..], 3_000);
    assert_eq!(read_all(&file).unwrap(), expected_csv(&rows));
}

#[test]
fn a_write_that_did_not_land_is_cut_back_by_the_cursor() {
    let d = tmp("cursor");
    let o = opts(Rotation::Never, Compression::None);
    let rows: Vec<Estimate> = (0..3_000).map(|i| est(i as f64 * 0.01)).collect();
    run_writer(&d.0, &o, &rows[..2_000], 0);
    let p = paths(&d.0, &o);
    let file = p.journal(None);
    let len = std::fs::metadata(&file).unwrap().len();
    // The cursor promised a write of 500 bytes that only half landed.
    let mut c = Cursor::load(&p.cursor()).unwrap();
    c.before = c.after;
    c.after.len = len + 500;
    c.after.seq = Some(2_500);
    std::fs::write(p.cursor(), c.to_bytes()).unwrap();
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(&file)
        .unwrap();
    std::io::Write::write_all(&mut f, b"20.000000,1.5,0.0").unwrap();
    drop(f);
    let (_, _, resume) = writer::restore(&p, &o).unwrap();
    assert_eq!(
        resume.seq,
        Some(1_999),
        "back to the state before the write"
    );
    assert_eq!(std::fs::metadata(&file).unwrap().len(), len);
    run_writer(&d.0, &o, &rows[2_000..], 2_000);
    assert_eq!(std::fs::read(&file).unwrap(), expected_csv(&rows));
}

#[test]
fn retention_keeps_the_last_days() {
    let d = tmp("retention");
    let mut o = opts(Rotation::Day, Compression::Zstd);
    o.keep_days = Some(2);
    // Five days, a row every 10 minutes.
    let rows: Vec<Estimate> = (0..5 * 144)
        .map(|i| est(BEFORE_MIDNIGHT + 60.0 + i as f64 * 600.0))
        .collect();
    run_writer(&d.0, &o, &rows, 0);
    let p = paths(&d.0, &o);
    let left: Vec<String> = p
        .periods_on_disk()
        .values()
        .flatten()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left, vec!["2026-12-20.csv.zst", "2026-12-21.csv.zst"]);
}

/// A full disk: a 1 MiB tmpfs (needs root; skipped otherwise, and said so).
#[test]
fn a_full_disk_counts_rows_marks_the_gap_and_recording_resumes() {
    let d = tmp("full");
    let mnt = d.0.join("mnt");
    let Some(_u) = Tmpfs::mount(&mnt, "1m") else {
        eprintln!("skipping: cannot mount a tmpfs here (needs root)");
        return;
    };
    let o = opts(Rotation::Never, Compression::None);
    let rows: Vec<Estimate> = (0..30_000).map(|i| est(i as f64 * 0.01)).collect();
    // Most of the disk taken by something else.
    let filler = mnt.join("filler");
    std::fs::write(&filler, vec![0u8; 700 << 10]).unwrap();
    let shared = run_writer(&mnt, &o, &rows[..10_000], 0);
    let _ = shared;
    let p = paths(&mnt, &o);
    let c = Cursor::load(&p.cursor()).unwrap();
    let unwritten = c.counters.lost.get("unwritten").copied().unwrap_or(0);
    assert!(unwritten > 0, "the disk should have filled: {c:?}");
    assert_eq!(c.counters.rows + unwritten, 10_000, "{c:?}");
    // Space returns: the rest is recorded and the gap written down.
    std::fs::remove_file(&filler).unwrap();
    run_writer(&mnt, &o, &rows[10_000..12_000], 10_000);
    let c = Cursor::load(&p.cursor()).unwrap();
    let text = String::from_utf8(std::fs::read(p.journal(None)).unwrap()).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], estimate_csv::HEADER);
    assert_eq!(text.matches("t,incl_deg").count(), 1);
    let recorded = lines.len() as u64 - 1;
    assert_eq!(recorded, c.counters.rows);
    assert_eq!(recorded + unwritten, 12_000);
    // Every line whole, time strictly increasing, the row after the gap
    // flagged.
    let mut last = f64::NEG_INFINITY;
    let mut flagged = 0;
    for l in &lines[1..] {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), 17, "torn line {l:?}");
        let t: f64 = f[0].parse().unwrap();
        assert!(t > last);
        last = t;
        if f[16].parse::<u32>().unwrap() & flags::GAP_BEFORE != 0 {
            flagged += 1;
        }
    }
    assert!(flagged >= 1);
    let gaps = std::fs::read_to_string(p.gaps()).unwrap();
    let total: u64 = gaps
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f[3], "unwritten", "{l}");
            f[2].parse::<u64>().unwrap()
        })
        .sum();
    assert_eq!(total, unwritten, "{gaps}");
}

/// A disk full for a moment: the rows are held and written once space
/// returns (tried again on a timer, with no new row to carry the retry),
/// so nothing is unwritten and the file is whole.
#[test]
fn a_disk_full_for_a_moment_loses_no_row() {
    let d = tmp("full-moment");
    let mnt = d.0.join("mnt");
    let Some(_u) = Tmpfs::mount(&mnt, "2m") else {
        eprintln!("skipping: cannot mount a tmpfs here (needs root)");
        return;
    };
    let o = opts(Rotation::Never, Compression::None);
    let rows: Vec<Estimate> = (0..8_000).map(|i| est(i as f64 * 0.01)).collect();
    let p = paths(&mnt, &o);
    let (cursor, journal, _) = writer::restore(&p, &o).expect("restore");
    let shared = Arc::new(SegmentShared::default());
    let start = SegmentStart {
        paths: p.clone(),
        segment_id: 0,
        cursor,
        journal,
        shared: shared.clone(),
        metrics: None,
    };
    let (tx, rx) = crossbeam_channel::bounded(64);
    let o2 = o.clone();
    let h = std::thread::spawn(move || writer::run(None, o2, vec![start], rx));
    let send = |from: usize, to: usize| {
        for k in (from..to).step_by(100) {
            let rows = (k..(k + 100).min(to))
                .map(|i| Row {
                    seq: i as u64,
                    e: rows[i],
                })
                .collect();
            tx.send(ToWriter::Rows {
                seg: 0,
                rows,
                gaps: Vec::new(),
            })
            .unwrap();
        }
    };
    send(0, 2_000);
    // Wait for the first rows on disk, then fill it.
    let t = std::time::Instant::now();
    while Cursor::load(&p.cursor()).map_or(0, |c| c.counters.rows) == 0 {
        assert!(
            t.elapsed() < std::time::Duration::from_secs(10),
            "nothing written"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let filler = mnt.join("filler");
    let mut f = std::fs::File::create(&filler).unwrap();
    let _ = std::io::Write::write_all(&mut f, &vec![0u8; 4 << 20]);
    drop(f);
    send(2_000, 6_000);
    // Held while full: failing, not counted as unwritten.
    let t = std::time::Instant::now();
    while !shared.failing.load(std::sync::atomic::Ordering::Relaxed) {
        assert!(
            t.elapsed() < std::time::Duration::from_secs(10),
            "writes never failed"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(600));
    std::fs::remove_file(&filler).unwrap();
    // No new row: the timer's retry writes what is held.
    let t = std::time::Instant::now();
    while Cursor::load(&p.cursor()).map_or(0, |c| c.counters.rows) < 6_000 {
        assert!(
            t.elapsed() < std::time::Duration::from_secs(10),
            "the held rows were not written once space returned"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    send(6_000, 8_000);
    drop(tx);
    h.join().unwrap();
    let c = Cursor::load(&p.cursor()).unwrap();
    assert_eq!(
        c.counters.lost.get("unwritten").copied().unwrap_or(0),
        0,
        "{c:?}"
    );
    assert_eq!(c.counters.rows, 8_000, "{c:?}");
    assert_eq!(std::fs::read(p.journal(None)).unwrap(), expected_csv(&rows));
    assert!(!p.gaps().exists() || std::fs::read_to_string(p.gaps()).unwrap().lines().count() <= 1);
}

#[test]
fn a_closed_day_becomes_parquet_and_its_journal_goes() {
    let d = tmp("parquet");
    let mut o = opts(Rotation::Day, Compression::Zstd);
    o.parquet = true;
    let rows: Vec<Estimate> = (0..12_000)
        .map(|i| est(BEFORE_MIDNIGHT + i as f64 * 0.01))
        .collect();
    run_writer(&d.0, &o, &rows, 0);
    let p = paths(&d.0, &o);
    let names: Vec<String> = p
        .periods_on_disk()
        .values()
        .flatten()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["2026-12-16.parquet", "2026-12-17.csv.zst"]);
    let mut pq = incline_store::ParquetRows::open(&p.parquet(20_803)).unwrap();
    assert_eq!(pq.num_rows(), 6_000);
    let first = pq.next_row().unwrap().unwrap();
    assert_eq!(first.values[0], BEFORE_MIDNIGHT);
    let c = Cursor::load(&p.cursor()).unwrap();
    assert_eq!(c.counters.parquet_files, 1);
}

/// A segment whose rows stop coming is still flushed (and, with a station,
/// acknowledged) once a second while another segment's rows keep the queue
/// busy without a pause: the periodic work ran only when the queue was
/// idle, so with eight segments at full speed a segment that had nothing
/// new (an acquisition resending what was already recorded) was never
/// re-acknowledged, and the station stalled.
#[test]
fn a_quiet_segment_is_flushed_while_another_keeps_the_queue_busy() {
    let d = tmp("quiet");
    let o = opts(Rotation::Never, Compression::None);
    let start = |name: &str, id: u32| {
        let mut p = paths(&d.0, &o);
        p.segment = name.into();
        let (cursor, journal, _) = writer::restore(&p, &o).expect("restore");
        SegmentStart {
            paths: p,
            segment_id: id,
            cursor,
            journal,
            shared: Arc::new(SegmentShared::default()),
            metrics: None,
        }
    };
    let quiet = start("quiet", 0);
    let busy = start("busy", 1);
    let quiet_paths = quiet.paths.clone();
    let (tx, rx) = crossbeam_channel::bounded(4);
    let o2 = o.clone();
    let h = std::thread::spawn(move || writer::run(None, o2, vec![quiet, busy], rx));
    let few: Vec<Estimate> = (0..10).map(|i| est(i as f64 * 0.01)).collect();
    tx.send(ToWriter::Rows {
        seg: 0,
        rows: few
            .iter()
            .enumerate()
            .map(|(i, e)| Row {
                seq: i as u64,
                e: *e,
            })
            .collect(),
        gaps: Vec::new(),
    })
    .unwrap();
    // The busy segment: batches as fast as the writer takes them, for up
    // to 10 s (the flush interval is 1 s).
    let t0 = std::time::Instant::now();
    let mut seq = 0u64;
    let mut flushed_after = None;
    let mut next_look = t0;
    while t0.elapsed() < std::time::Duration::from_secs(10) {
        let rows = (0..100)
            .map(|_| {
                seq += 1;
                Row {
                    seq,
                    e: est(seq as f64 * 0.01),
                }
            })
            .collect();
        tx.send(ToWriter::Rows {
            seg: 1,
            rows,
            gaps: Vec::new(),
        })
        .unwrap();
        if std::time::Instant::now() >= next_look {
            next_look += std::time::Duration::from_millis(50);
            let on_disk = std::fs::read(quiet_paths.journal(None)).unwrap_or_default();
            if on_disk == expected_csv(&few) {
                flushed_after = Some(t0.elapsed());
                break;
            }
        }
    }
    drop(tx);
    h.join().unwrap();
    let after = flushed_after
        .expect("the quiet segment's rows were not written while the other kept the queue busy");
    assert!(seq > 0);
    eprintln!("quiet segment flushed after {after:?}, {seq} busy rows queued meanwhile");
    assert_eq!(read_segment(&quiet_paths).unwrap(), expected_csv(&few));
}
