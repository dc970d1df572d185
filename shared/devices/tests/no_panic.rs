//! Neither reader panics on any bytes: arbitrary input, and arbitrary
//! mutations of a real `.cwa` file (whose damage must stay accounted for).

use std::path::PathBuf;
use std::sync::OnceLock;

use incline_devices::{csv, cwa};
use proptest::prelude::*;

fn ax6() -> Option<&'static [u8]> {
    static BYTES: OnceLock<Option<Vec<u8>>> = OnceLock::new();
    BYTES
        .get_or_init(|| {
            let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../../../shared/data/cwa/ax6_testfile.cwa");
            std::fs::read(p).ok()
        })
        .as_deref()
}

fn ax3() -> Option<&'static [u8]> {
    static BYTES: OnceLock<Option<Vec<u8>>> = OnceLock::new();
    BYTES
        .get_or_init(|| {
            let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../../../shared/data/cwa/ax3_testfile.cwa");
            std::fs::read(p).ok()
        })
        .as_deref()
}

/// Decodes and checks the tallies add up.
fn check_cwa(bytes: &[u8]) {
    if let Ok(rec) = cwa::decode(bytes) {
        let c = rec.info.counts;
        assert_eq!(c.sectors, c.data_sectors + c.bad() + c.other);
        assert_eq!(rec.samples.len(), rec.info.samples);
        assert!(rec.samples.len() <= 120 * c.data_sectors);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn cwa_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
        check_cwa(&bytes);
    }

    #[test]
    fn cwa_arbitrary_sectors_after_a_header(
        body in proptest::collection::vec(any::<u8>(), 0..3000),
        sig in any::<bool>(),
    ) {
        let mut bytes = vec![0u8; cwa::HEADER_LEN];
        bytes[..2].copy_from_slice(b"MD");
        bytes.extend_from_slice(&body);
        if sig {
            // Make the sectors look like data sectors to reach the field checks.
            for s in bytes[cwa::HEADER_LEN..].chunks_mut(cwa::SECTOR_LEN) {
                if s.len() >= 2 {
                    s[..2].copy_from_slice(b"AX");
                }
            }
        }
        check_cwa(&bytes);
    }

    #[test]
    fn cwa_mutated_real_files(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..40),
        cut in any::<prop::sample::Index>(),
        which in any::<bool>(),
        truncate in any::<bool>(),
    ) {
        let Some(orig) = (if which { ax6() } else { ax3() }) else {
            println!("skipping: ../shared/data not found");
            return Ok(());
        };
        let mut bytes = orig.to_vec();
        for (i, v) in &edits {
            let i = i.index(bytes.len());
            bytes[i] = *v;
        }
        if truncate {
            bytes.truncate(cut.index(bytes.len()));
        }
        check_cwa(&bytes);
    }

    /// Mutations that keep the checksum right reach the field checks and
    /// the timing (timestamps, offsets, rates, counts, formats).
    #[test]
    fn cwa_mutated_fields_with_good_checksums(
        edits in proptest::collection::vec((0usize..30, any::<u8>(), any::<prop::sample::Index>()), 1..20),
        which in any::<bool>(),
    ) {
        let Some(orig) = (if which { ax6() } else { ax3() }) else {
            println!("skipping: ../shared/data not found");
            return Ok(());
        };
        let mut bytes = orig.to_vec();
        let sectors = (bytes.len() - cwa::HEADER_LEN) / cwa::SECTOR_LEN;
        for (at, v, k) in &edits {
            let s = cwa::HEADER_LEN + k.index(sectors) * cwa::SECTOR_LEN;
            bytes[s + at] = *v;
            let sum = bytes[s..s + 510]
                .chunks_exact(2)
                .fold(0u16, |a, w| a.wrapping_add(u16::from_le_bytes([w[0], w[1]])));
            bytes[s + 510..s + 512].copy_from_slice(&0u16.wrapping_sub(sum).to_le_bytes());
        }
        check_cwa(&bytes);
    }

    #[test]
    fn csv_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let _ = csv::decode(&bytes);
    }

    #[test]
    fn csv_arbitrary_rows_after_a_header(
        rows in proptest::collection::vec("[0-9a-zA-Z.,+\\- \r\n\t]{0,60}", 0..30),
        gyro in any::<bool>(),
    ) {
        let mut text = String::from(if gyro { "t,ax,ay,az,wx,wy,wz\n" } else { "t,ax,ay,az\n" });
        for r in &rows {
            text.push_str(r);
            text.push('\n');
        }
        let (s, r) = csv::decode(text.as_bytes()).expect("header is fine");
        prop_assert_eq!(s.len() as u64, r.rows_read);
        prop_assert!(s.iter().all(|s| s.gyr.is_some() == gyro));
    }
}
