//! The real AX3 / AX6 test files (GGIRread's, in `../shared/data/cwa`) decode
//! to the right sample counts, scales and times, and damage to them is
//! skipped and counted rather than fatal.

use std::path::PathBuf;

use incline_devices::cwa::{self, SampleFormat, SectorFault, HEADER_LEN, SECTOR_LEN};
use incline_devices::Sample;

/// Samples in `ax3_testfile.cwa`: 145 packed sectors x 120.
const AX3_SAMPLES: usize = 17_400;
/// Samples in `ax6_testfile.cwa`: 283 gyro+accel sectors x 40.
const AX6_SAMPLES: usize = 11_320;

fn data_file(name: &str) -> Option<Vec<u8>> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/cwa");
    if !dir.is_dir() {
        println!("skipping: ../shared/data not found");
        return None;
    }
    Some(std::fs::read(dir.join(name)).expect("test file readable"))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// Checks shared by both files; prints statistics.
fn check_common(name: &str, rec: &cwa::CwaRecording) {
    let s = &rec.samples;
    let mags: Vec<f64> = s.iter().map(|s| norm(s.acc)).collect();
    let med = median(mags.clone());
    let mean = mags.iter().sum::<f64>() / mags.len() as f64;
    let dts: Vec<f64> = s.windows(2).map(|w| w[1].t - w[0].t).collect();
    let (dmin, dmax) = dts
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &d| (a.min(d), b.max(d)));
    println!(
        "{name}: {} samples, |acc| median {med:.3} mean {mean:.3} m/s^2, \
         dt min {dmin:.5} max {dmax:.5} s, rate {:.3} Hz, span {:.3} s\n  info: {:?}",
        s.len(),
        rec.info.measured_rate_hz.unwrap_or(f64::NAN),
        s.last().map_or(0.0, |l| l.t),
        rec.info
    );
    assert!((med - 9.81).abs() < 0.05 * 9.81, "median |acc| {med}");
    assert_eq!(s[0].t, 0.0);
    assert!(
        s.windows(2).all(|w| w[1].t > w[0].t),
        "t strictly increasing"
    );
    assert_eq!(rec.info.time_backsteps, 0);
    let rate = rec.info.measured_rate_hz.expect("rate");
    assert!((rate - 100.0).abs() < 5.0, "rate {rate}");
    assert!(dmin > 0.005 && dmax < 0.02, "dt in [{dmin}, {dmax}]");
    assert_eq!(rec.info.counts.bad(), 0);
    assert_eq!(rec.info.counts.other, 0);
    assert_eq!(rec.info.counts.truncated_bytes, 0);
    assert_eq!(rec.info.discontinuities, 0);
    assert!(rec.info.problems.is_empty());
    assert_eq!(rec.info.samples, s.len());
}

#[test]
fn ax3_decodes() {
    let Some(bytes) = data_file("ax3_testfile.cwa") else {
        return;
    };
    let rec = cwa::decode(&bytes).expect("decodes");
    check_common("ax3", &rec);
    let i = &rec.info;
    assert_eq!(rec.samples.len(), AX3_SAMPLES);
    assert_eq!(i.counts.sectors, 145);
    assert_eq!(i.counts.data_sectors, 145);
    assert_eq!(i.format, Some(SampleFormat::Packed3));
    assert_eq!(i.header.hardware, cwa::Hardware::Ax3);
    assert_eq!(i.header.sample_rate_hz, 100.0);
    assert_eq!(i.header.accel_range_g, 8);
    assert_eq!(i.accel_counts_per_g, Some(256));
    assert_eq!(i.header.gyro_range_dps, None);
    assert!(rec.samples.iter().all(|s| s.gyr.is_none()));
}

#[test]
fn ax6_decodes() {
    let Some(bytes) = data_file("ax6_testfile.cwa") else {
        return;
    };
    let rec = cwa::decode(&bytes).expect("decodes");
    check_common("ax6", &rec);
    let i = &rec.info;
    assert_eq!(rec.samples.len(), AX6_SAMPLES);
    assert_eq!(i.counts.sectors, 283);
    assert_eq!(i.counts.data_sectors, 283);
    assert_eq!(i.format, Some(SampleFormat::Int16GyrAcc));
    assert_eq!(i.header.hardware, cwa::Hardware::Ax6);
    assert_eq!(i.header.accel_range_g, 16);
    assert_eq!(i.accel_counts_per_g, Some(2048));
    assert_eq!(i.header.gyro_range_dps, Some(250));
    assert_eq!(i.gyro_range_dps, Some(250));
    assert!(rec.samples.iter().all(|s| s.gyr.is_some()));
    let gyr: Vec<f64> = rec.samples.iter().filter_map(|s| s.gyr.map(norm)).collect();
    println!(
        "ax6 |gyr| median {:.4} max {:.4} rad/s",
        median(gyr.clone()),
        gyr.iter().copied().fold(0.0, f64::max)
    );
}

#[test]
fn read_matches_decode() {
    let Some(bytes) = data_file("ax6_testfile.cwa") else {
        return;
    };
    let a = cwa::decode(&bytes).expect("decodes");
    let b = cwa::read(&bytes[..]).expect("reads");
    assert_eq!(a, b);
}

fn flip_in_sector(bytes: &mut [u8], sector: usize, at: usize) {
    bytes[HEADER_LEN + sector * SECTOR_LEN + at] ^= 0x5a;
}

/// Flipping one byte of one sector loses exactly that sector.
fn check_one_bad_sector(name: &str, total: usize, per_sector: usize) {
    let Some(mut bytes) = data_file(name) else {
        return;
    };
    let good = cwa::decode(&bytes).expect("decodes");
    flip_in_sector(&mut bytes, 10, 200);
    let rec = cwa::decode(&bytes).expect("decodes");
    assert_eq!(rec.info.counts.bad_checksum, 1);
    assert_eq!(rec.info.counts.bad(), 1);
    assert_eq!(rec.samples.len(), total - per_sector);
    assert_eq!(rec.info.problems.len(), 1);
    assert_eq!(rec.info.problems[0].sector, 10);
    assert!(matches!(
        rec.info.problems[0].fault,
        SectorFault::BadChecksum(_)
    ));
    assert_eq!(rec.info.discontinuities, 1);
    // The samples around the hole keep their times; the hole is one sector long.
    let cut = 10 * per_sector;
    assert!(rec.samples.windows(2).all(|w| w[1].t > w[0].t));
    let gap = rec.samples[cut].t - rec.samples[cut - 1].t;
    let expect = (per_sector + 1) as f64 / 100.0;
    assert!(
        (gap - expect).abs() < 0.03,
        "gap {gap} s, expected ~{expect}"
    );
    let same = |a: &Sample, b: &Sample| a.acc == b.acc && a.gyr == b.gyr;
    assert!(same(&rec.samples[0], &good.samples[0]));
    assert!(same(&rec.samples[cut], &good.samples[cut + per_sector]));
}

#[test]
fn ax3_corrupted_sector_is_skipped() {
    check_one_bad_sector("ax3_testfile.cwa", AX3_SAMPLES, 120);
}

#[test]
fn ax6_corrupted_sector_is_skipped() {
    check_one_bad_sector("ax6_testfile.cwa", AX6_SAMPLES, 40);
}

#[test]
fn damaged_fields_signatures_and_tails() {
    let Some(bytes) = data_file("ax3_testfile.cwa") else {
        return;
    };
    // Truncated final sector.
    let cut = &bytes[..bytes.len() - 100];
    let rec = cwa::decode(cut).expect("decodes");
    assert_eq!(rec.info.counts.sectors, 144);
    assert_eq!(rec.info.counts.truncated_bytes, 412);
    assert_eq!(rec.samples.len(), AX3_SAMPLES - 120);
    assert!(matches!(
        rec.info.problems[..],
        [cwa::SectorProblem {
            sector: 144,
            fault: SectorFault::Truncated(412)
        }]
    ));

    // Erased sectors and a header copy at the end are "other".
    let mut more = bytes.clone();
    more.extend_from_slice(&[0xff; SECTOR_LEN]);
    more.extend_from_slice(&[0x00; SECTOR_LEN]);
    more.extend_from_slice(&bytes[..SECTOR_LEN]);
    let rec = cwa::decode(&more).expect("decodes");
    assert_eq!(rec.info.counts.other, 3);
    assert_eq!(rec.info.counts.bad(), 0);
    assert_eq!(rec.samples.len(), AX3_SAMPLES);

    // A broken signature, and an impossible format with a fixed-up checksum.
    let mut bad = bytes.clone();
    flip_in_sector(&mut bad, 3, 1);
    let s = HEADER_LEN + 7 * SECTOR_LEN;
    bad[s + 25] = 0x77;
    let sum = bad[s..s + 510].chunks_exact(2).fold(0u16, |a, w| {
        a.wrapping_add(u16::from_le_bytes([w[0], w[1]]))
    });
    bad[s + 510..s + 512].copy_from_slice(&0u16.wrapping_sub(sum).to_le_bytes());
    let rec = cwa::decode(&bad).expect("decodes");
    assert_eq!(rec.info.counts.bad_signature, 1);
    assert_eq!(rec.info.counts.bad_field, 1);
    assert_eq!(rec.info.counts.data_sectors, 143);
    assert_eq!(rec.samples.len(), AX3_SAMPLES - 240);
    assert_eq!(rec.info.problems[1].fault, SectorFault::UnknownFormat(0x77));
}

#[test]
fn not_cwa_is_an_error() {
    assert_eq!(cwa::decode(&[0u8; 10]), Err(cwa::CwaError::TooShort(10)));
    assert!(matches!(
        cwa::decode(&[b'X'; 2048]),
        Err(cwa::CwaError::NotCwa(_))
    ));
    // A header alone is an empty recording.
    let Some(bytes) = data_file("ax3_testfile.cwa") else {
        return;
    };
    let rec = cwa::decode(&bytes[..HEADER_LEN]).expect("decodes");
    assert!(rec.samples.is_empty());
    assert_eq!(rec.info.start_unix_s, None);
}
