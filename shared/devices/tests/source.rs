//! The streaming reader ([`incline_devices::source::Source`]) against the
//! whole-file decoders: the same samples bit for bit on every recording in
//! `../shared/data`, whatever the chunking; damage counted, not fatal; the
//! user's mistakes (a directory, a `.cwa` that is not one) named.

use std::path::{Path, PathBuf};

use incline_devices::cwa::{self, CwaStream, HEADER_LEN, SECTOR_LEN};
use incline_devices::rawrec::{encode_block, encode_session, BlockKind, SessionHeader};
use incline_devices::source::{Format, Position, RawSource, Source, SourceError};
use incline_devices::Sample;

fn data_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    if !dir.is_dir() {
        println!("skipping: ../shared/data not found");
        return None;
    }
    Some(dir)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("incline-source-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("tmp dir");
    d.join(name)
}

fn bits(s: &Sample) -> Vec<u64> {
    let mut v = vec![s.t.to_bits()];
    v.extend(s.acc.iter().map(|x| x.to_bits()));
    match s.gyr {
        Some(g) => v.extend(g.iter().map(|x| x.to_bits())),
        None => v.push(u64::MAX),
    }
    v
}

fn stream_all(path: &Path) -> (Vec<Sample>, Source) {
    let mut src = Source::open(path).expect("open");
    let mut out = Vec::new();
    while let Some(s) = src.next_sample().expect("read") {
        out.push(s.sample);
    }
    (out, src)
}

/// The whole-file reading of before: CSV decoded in memory, `.cwa` decoded
/// whole with a rate of turn at the gyroscope's range made NaN (as
/// `incline estimate` did).
fn whole(bytes: &[u8]) -> Vec<Sample> {
    if bytes.starts_with(b"MD") {
        let rec = cwa::decode(bytes).expect("cwa");
        let lim = rec
            .info
            .gyro_range_dps
            .map(|r| f64::from(r).to_radians() * 0.995);
        rec.samples
            .into_iter()
            .map(|mut s| {
                if let (Some(l), Some(w)) = (lim, s.gyr) {
                    if w.iter().any(|v| v.abs() >= l) {
                        s.gyr = Some([f64::NAN; 3]);
                    }
                }
                s
            })
            .collect()
    } else {
        incline_devices::csv::decode(bytes).expect("csv").0
    }
}

#[test]
fn streaming_equals_the_whole_file_reader_on_every_shared_recording() {
    let Some(dir) = data_dir() else {
        return;
    };
    let mut files = Vec::new();
    for sub in ["sim", "broad", "cwa"] {
        let Ok(rd) = std::fs::read_dir(dir.join(sub)) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if (name.ends_with(".csv") && !name.ends_with(".truth.csv")) || name.ends_with(".cwa") {
                files.push(p);
            }
        }
    }
    files.sort();
    assert!(files.len() >= 10, "{files:?}");
    for p in &files {
        let bytes = std::fs::read(p).expect("read");
        let old = whole(&bytes);
        let (new, src) = stream_all(p);
        assert_eq!(old.len(), new.len(), "{}", p.display());
        for (i, (a, b)) in old.iter().zip(&new).enumerate() {
            assert_eq!(bits(a), bits(b), "{} sample {i}", p.display());
        }
        println!("{}: {} samples equal", src.summary(), new.len());
    }
}

fn stream_chunked(bytes: &[u8], cuts: &[usize]) -> (Vec<Sample>, cwa::CwaInfo) {
    let mut d = CwaStream::new(bytes).expect("header");
    let body = &bytes[HEADER_LEN..];
    let mut out = Vec::new();
    let mut at = 0;
    for &c in cuts {
        let c = c.min(body.len());
        if c > at {
            d.push(&body[at..c], &mut out);
            at = c;
        }
    }
    d.push(&body[at..], &mut out);
    d.finish(&mut out);
    (out, d.info())
}

fn assert_same(a: &cwa::CwaRecording, b: &(Vec<Sample>, cwa::CwaInfo), what: &str) {
    assert_eq!(a.samples.len(), b.0.len(), "{what}");
    for (i, (x, y)) in a.samples.iter().zip(&b.0).enumerate() {
        assert_eq!(bits(x), bits(y), "{what}: sample {i}");
    }
    assert_eq!(a.info, b.1, "{what}: info");
}

/// Damage of every kind the decoder knows, at sector granularity.
fn damaged(bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    let sector = |k: usize| HEADER_LEN + k * SECTOR_LEN;
    b[sector(3) + 100] ^= 0x55; // bad checksum
    b[sector(10)..sector(11)].fill(0xff); // erased
    b[sector(20)] = b'Z'; // bad signature
                          // A gap in the sequence: one sector removed.
    b.drain(sector(30)..sector(31));
    b.truncate(b.len() - 200); // torn tail
    b
}

#[test]
fn cwa_stream_is_invariant_to_chunk_boundaries() {
    let Some(dir) = data_dir() else {
        return;
    };
    for name in ["ax3_testfile.cwa", "ax6_testfile.cwa"] {
        let good = std::fs::read(dir.join("cwa").join(name)).expect("read");
        for (what, bytes) in [("intact", good.clone()), ("damaged", damaged(&good))] {
            let whole = cwa::decode(&bytes).expect("decode");
            let body = bytes.len() - HEADER_LEN;
            let mut splits: Vec<Vec<usize>> = vec![
                vec![],
                (1..body).step_by(1).take(2000).collect(),
                (0..body).step_by(511).collect(),
                (0..body).step_by(512).collect(),
                (0..body).step_by(513).collect(),
                (0..body).step_by(65536).collect(),
            ];
            // Pseudo-random split points (a fixed seed: reproducible).
            let mut rng = incline_sim::rng::Rng::new(0x9e37_79b9_7f4a_7c15);
            let mut cuts = Vec::new();
            let mut at = 0usize;
            while at < body {
                at += 1 + rng.below(3000) as usize;
                cuts.push(at);
            }
            splits.push(cuts);
            for cuts in &splits {
                assert_same(
                    &whole,
                    &stream_chunked(&bytes, cuts),
                    &format!("{name} {what} ({} cuts)", cuts.len()),
                );
            }
            if what == "damaged" {
                let c = whole.info.counts;
                assert_eq!(c.bad_checksum, 1, "{name}");
                assert_eq!(c.bad_signature, 1, "{name}");
                assert!(c.other >= 1 && c.truncated_bytes == 312, "{c:?}");
                assert!(whole.info.discontinuities >= 2, "{name}");
                // Through the file reader: counted, not fatal.
                let p = tmp(&format!("damaged-{name}"));
                std::fs::write(&p, &bytes).expect("write");
                let (s, src) = stream_all(&p);
                assert_eq!(s.len(), whole.samples.len());
                assert_eq!(src.skipped(), 2);
                let problems = src.problems().join("\n");
                assert!(problems.contains("BadChecksum"), "{problems}");
                assert!(problems.contains("incomplete final sector"), "{problems}");
            }
        }
    }
}

#[test]
fn corrupt_csv_rows_are_counted_not_fatal_and_seek_equals_reread() {
    let p = tmp("rows.csv");
    let mut text = String::from("t,ax,ay,az\n");
    for i in 0..5000 {
        match i % 701 {
            7 => text.push_str("garbage,,\n"),
            8 => text.push_str("1.0,2.0\n"),
            9 => text.push('\n'),
            _ => text.push_str(&format!("{},{}.5,0.25,9.81\n", i as f64 * 0.01, i % 3)),
        }
    }
    std::fs::write(&p, &text).expect("write");
    let (all, src) = stream_all(&p);
    assert_eq!(src.format(), Format::Csv);
    assert_eq!(src.skipped(), 2 * 8);
    assert_eq!(all.len(), 5000 - 3 * 8);
    assert!(src.problems()[0].contains("line 9"), "{:?}", src.problems());
    // Positions taken along the way: seeking there gives the same rest as
    // reading and discarding up to them.
    let mut a = Source::open(&p).expect("open");
    let mut marks = Vec::new();
    while let Some(s) = a.next_sample().expect("read") {
        let i = a.index();
        if i.is_multiple_of(997) {
            marks.push((a.position(), s.sample));
        }
    }
    assert!(marks.len() >= 4);
    for (pos, _) in &marks {
        assert!(pos.csv_offset > 0);
        let mut b = Source::open(&p).expect("open");
        assert_eq!(b.skip_to(*pos).expect("seek"), pos.index);
        let mut c = Source::open(&p).expect("open");
        let plain = Position {
            index: pos.index,
            ..Position::default()
        };
        assert_eq!(c.skip_to(plain).expect("skip"), pos.index);
        loop {
            let (x, y) = (b.next_sample().expect("b"), c.next_sample().expect("c"));
            assert_eq!(x.map(|m| bits(&m.sample)), y.map(|m| bits(&m.sample)));
            assert_eq!(b.index(), c.index());
            if x.is_none() {
                break;
            }
        }
        assert_eq!(b.index(), all.len() as u64);
    }
}

#[test]
fn the_rate_comes_from_the_head_and_the_head_is_handed_out() {
    let p = tmp("rate.csv");
    let mut text = String::from("t,ax,ay,az\n");
    for i in 0..250_000 {
        text.push_str(&format!("{},0,0,9.81\n", i as f64 / 50.0));
    }
    std::fs::write(&p, &text).expect("write");
    let mut src = Source::open(&p).expect("open");
    let r = src.nominal_rate_hz().expect("rate").expect("some");
    assert!((r - 50.0).abs() < 1e-9, "{r}");
    // The head stops at 100,000 positive steps: the rest is still on disk.
    assert_eq!(src.head_len(), 100_001);
    assert!(!src.read_all());
    let mut n = 0u64;
    while let Some(s) = src.next_sample().expect("read") {
        assert_eq!(s.device_counter, n);
        n += 1;
    }
    assert_eq!(n, 250_000);
}

#[test]
fn user_mistakes_are_named() {
    // A directory.
    let d = tmp("a-dir.csv");
    std::fs::create_dir_all(&d).expect("dir");
    let e = Source::open(&d).expect_err("directory");
    assert!(matches!(e, SourceError::Directory(_)));
    assert!(e.to_string().contains("is a directory"), "{e}");
    // Missing.
    let e = Source::open(&tmp("missing.csv")).expect_err("missing");
    assert!(e.to_string().contains("no such file"), "{e}");
    // A 1-byte .cwa is not CSV.
    let p = tmp("one.cwa");
    std::fs::write(&p, b"M").expect("write");
    let e = Source::open(&p).expect_err("1 byte");
    let m = e.to_string();
    assert!(m.contains(".cwa") && !m.contains("CSV"), "{m}");
    // "MD" but shorter than the header.
    std::fs::write(&p, b"MD\x00\x01").expect("write");
    let e = Source::open(&p).expect_err("short");
    assert!(e.to_string().contains("1024"), "{e}");
    // A header and no sample: no NaN rate.
    let Some(dir) = data_dir() else {
        return;
    };
    let ax3 = std::fs::read(dir.join("cwa/ax3_testfile.cwa")).expect("read");
    let p = tmp("header-only.cwa");
    std::fs::write(&p, &ax3[..HEADER_LEN]).expect("write");
    let (s, src) = stream_all(&p);
    assert!(s.is_empty());
    let summary = src.summary();
    assert!(!summary.contains("NaN"), "{summary}");
    assert!(summary.contains("0 samples"), "{summary}");
    // Content decides, not the name: the AX3 file named .csv is a .cwa.
    let p = tmp("really-cwa.csv");
    std::fs::write(&p, &ax3).expect("write");
    let (s, src) = stream_all(&p);
    assert_eq!(src.format(), Format::Cwa);
    assert_eq!(s.len(), 17_400);
}

fn line_recording(last_newline: bool) -> Vec<u8> {
    let mut h = SessionHeader::new("line");
    h.settings_toml = String::new();
    let mut out = Vec::new();
    encode_session(&h, 1, 1, &mut out);
    encode_block(BlockKind::Connected, 2, 2, b"", &mut out);
    let mut text = String::new();
    for i in 0..50 {
        text.push_str(&format!("{},0,0,9.81\n", i as f64 * 0.01));
    }
    text.push_str("0.5,0,0,9.81");
    if last_newline {
        text.push('\n');
    }
    // Chunks as a serial port delivers them.
    for (k, c) in text.as_bytes().chunks(37).enumerate() {
        encode_block(BlockKind::FromDevice, 10 + k as u64 * 1000, 3, c, &mut out);
    }
    out
}

#[test]
fn a_raw_recording_replays_its_last_line_and_streams_like_in_memory() {
    for nl in [true, false] {
        let bytes = line_recording(nl);
        let (mem, r) = RawSource::replay_bytes(&bytes);
        // The last line is delivered with or without its line end (the
        // decoder is flushed at the end, as `incline decode` does).
        assert_eq!(mem.len(), 51, "newline {nl}");
        assert_eq!(r.sessions, 1);
        assert_eq!(r.connections, 1);
        let p = tmp(&format!("line-{nl}.raw"));
        std::fs::write(&p, &bytes).expect("write");
        let (s, src) = stream_all(&p);
        assert_eq!(src.format(), Format::Raw);
        assert_eq!(s.len(), 51);
        for (a, b) in mem.iter().zip(&s) {
            assert_eq!(bits(&a.sample), bits(b));
        }
    }
    // A torn last block: skipped and counted, the rest replayed.
    let mut bytes = line_recording(true);
    let cut = bytes.len() - 5;
    bytes.truncate(cut);
    let (mem, r) = RawSource::replay_bytes(&bytes);
    assert!(r.report().torn_tail_bytes > 0);
    assert!(mem.len() >= 49, "{}", mem.len());
}

// The sector temperature rides with every sample (.cwa) and a CSV's
// optional temp_c column is read (an empty field is none).
#[test]
fn temperature_from_cwa_sectors_and_csv_columns() {
    if let Some(dir) = data_dir() {
        // actipy reads the same files: AX3 18.20-18.65 degC, AX6 18.95-19.55 degC.
        for (name, lo, hi) in [
            ("ax3_testfile.cwa", 18.19, 18.66),
            ("ax6_testfile.cwa", 18.94, 19.56),
        ] {
            let mut src = Source::open(&dir.join("cwa").join(name)).expect("open");
            let mut n = 0;
            while let Some(s) = src.next_sample().expect("read") {
                let t = s.temperature_c.expect("temperature");
                assert!((lo..=hi).contains(&t), "{name}: {t}");
                n += 1;
            }
            assert!(n > 10_000);
        }
    }
    let p = tmp("temp.csv");
    std::fs::write(&p, "t,ax,ay,az,temp_c\n0,0,0,9.8,21.5\n0.01,0,0,9.8,\n").expect("write");
    let mut src = Source::open(&p).expect("open");
    let a = src.next_sample().expect("read").expect("row");
    let b = src.next_sample().expect("read").expect("row");
    assert_eq!(a.temperature_c, Some(21.5));
    assert_eq!(b.temperature_c, None);
    assert_eq!(b.sample.acc, [0.0, 0.0, 9.8]);
}

/// `next_batch` hands out what `next_sample` does, sample for sample and
/// temperature for temperature, whatever the batch size, with or without a
/// head read for the rate first; the summary (counts, clipping) agrees.
#[test]
fn batches_equal_sample_by_sample_reading() {
    let Some(dir) = data_dir() else {
        return;
    };
    let mut files = Vec::new();
    for sub in ["cwa", "sim"] {
        let Ok(rd) = std::fs::read_dir(dir.join(sub)) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if name.ends_with(".cwa") || (name.ends_with(".csv") && !name.ends_with(".truth.csv")) {
                files.push(p);
            }
        }
    }
    files.sort();
    assert!(
        files
            .iter()
            .filter(|p| p.extension().is_some_and(|e| e == "cwa"))
            .count()
            >= 2
    );
    for p in files.iter().take(6) {
        let mut one = Source::open(p).expect("open");
        let mut want = Vec::new();
        while let Some(s) = one.next_sample().expect("read") {
            want.push((bits(&s.sample), s.temperature_c.map(f64::to_bits)));
        }
        for (batch, head) in [
            (1, false),
            (7, true),
            (4096, false),
            (8192, true),
            (1 << 20, false),
        ] {
            let mut src = Source::open(p).expect("open");
            if head {
                src.nominal_rate_hz().expect("rate");
            }
            let mut got = Vec::new();
            let mut buf = Vec::new();
            loop {
                buf.clear();
                let n = src.next_batch(&mut buf, batch).expect("batch");
                assert_eq!(n, buf.len());
                assert!(n <= batch);
                got.extend(buf.iter().map(|(s, t)| (bits(s), t.map(f64::to_bits))));
                if n < batch {
                    break;
                }
            }
            assert_eq!(src.next_batch(&mut buf, batch).expect("end"), 0);
            assert_eq!(got.len(), want.len(), "{} batch {batch}", p.display());
            assert!(got == want, "{} batch {batch}: samples differ", p.display());
            assert_eq!(src.index(), want.len() as u64);
            assert_eq!(src.summary(), one.summary(), "{}", p.display());
        }
    }
}
