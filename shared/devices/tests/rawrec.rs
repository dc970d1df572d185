#![allow(clippy::unwrap_used)]
//! Raw recordings: round trip, torn tails at every cut, damaged blocks
//! skipped and counted, sessions appended after a restart, chunking
//! invariance, and no panic on arbitrary bytes.

use incline_devices::rawrec::{
    self, encode_block, encode_session, looks_like_raw_recording, read_all, Block, BlockKind,
    RawReader, RawReport, SessionHeader, HEADER_LEN, MAGIC, MAX_PAYLOAD, TRAILER_LEN,
};
use proptest::prelude::*;

fn header(protocol: &str) -> SessionHeader {
    let mut h = SessionHeader::new(protocol);
    h.sensor = "trunk".into();
    h.source = "/dev/ttyUSB0 115200 baud".into();
    h.settings_toml = "configure = false\nrate_hz = 100\n".into();
    h
}

/// A small session: header, connect, a command, three reads, a note, a
/// disconnect. Returns the bytes and the block boundaries.
fn small_file() -> (Vec<u8>, Vec<usize>) {
    let mut f = Vec::new();
    let mut ends = Vec::new();
    encode_session(&header("xbus"), 1_000, 1_700_000_000_000_000_000, &mut f);
    ends.push(f.len());
    let blocks: [(BlockKind, &[u8]); 7] = [
        (BlockKind::Connected, b""),
        (BlockKind::ToDevice, &[0xFA, 0xFF, 0x30, 0x00, 0xD1]),
        (BlockKind::FromDevice, &[0xFA, 0xFF, 0x31, 0x00, 0xD0]),
        (BlockKind::FromDevice, b"\x89IRB inside a payload"),
        (BlockKind::FromDevice, &[]),
        (BlockKind::Note, "opérateur: ok".as_bytes()),
        (BlockKind::Disconnected, b"unplugged"),
    ];
    for (i, (k, d)) in blocks.iter().enumerate() {
        encode_block(*k, 2_000 + i as u64, -5 + i as i64, d, &mut f);
        ends.push(f.len());
    }
    (f, ends)
}

fn read_chunked(data: &[u8], chunks: &[usize]) -> (Vec<Block>, RawReport) {
    let mut r = RawReader::new();
    let mut out = Vec::new();
    let mut pos = 0;
    let mut i = 0;
    while pos < data.len() {
        let n = chunks
            .get(i % chunks.len().max(1))
            .copied()
            .unwrap_or(1)
            .max(1);
        let end = (pos + n).min(data.len());
        r.push(&data[pos..end]);
        out.extend(r.by_ref());
        pos = end;
        i += 1;
    }
    r.finish();
    out.extend(r.by_ref());
    (out, *r.report())
}

fn all_blocks(data: &[u8]) -> (Vec<Block>, RawReport) {
    let mut r = RawReader::new();
    r.push(data);
    r.finish();
    let b: Vec<Block> = r.by_ref().collect();
    (b, *r.report())
}

#[test]
fn round_trip() {
    let (f, ends) = small_file();
    assert!(f.starts_with(&MAGIC));
    assert!(looks_like_raw_recording(&f));
    let (sessions, rep) = read_all(&f);
    assert_eq!(rep.blocks, 8);
    assert_eq!(
        (
            rep.bad_blocks,
            rep.skipped_bytes,
            rep.torn_tail_bytes,
            rep.bad_headers
        ),
        (0, 0, 0, 0)
    );
    assert_eq!(rep.intact_len, f.len() as u64);
    assert_eq!(sessions.len(), 1);
    let s = &sessions[0];
    assert_eq!(s.header.as_ref(), Some(&header("xbus")));
    assert_eq!(s.host_mono_ns, Some(1_000));
    assert_eq!(s.unix_ns, Some(1_700_000_000_000_000_000));
    assert_eq!(s.blocks.len(), 7);
    assert_eq!(s.blocks[0].kind, BlockKind::Connected);
    assert_eq!(s.blocks[1].data, [0xFA, 0xFF, 0x30, 0x00, 0xD1]);
    assert_eq!(s.blocks[1].kind, BlockKind::ToDevice);
    assert_eq!(s.blocks[3].data, b"\x89IRB inside a payload");
    assert!(s.blocks[4].data.is_empty());
    assert_eq!(s.blocks[5].text(), "opérateur: ok");
    assert_eq!(s.blocks[6].kind, BlockKind::Disconnected);
    assert_eq!(s.blocks[6].host_mono_ns, 2_006);
    assert_eq!(s.blocks[6].unix_ns, 1);
    assert_eq!(
        ends.last().copied(),
        Some(f.len()),
        "block sizes: header {HEADER_LEN} + payload + {TRAILER_LEN}"
    );
    assert_eq!(ends[1] - ends[0], HEADER_LEN + TRAILER_LEN);
    // Byte by byte reads the same.
    let (b1, r1) = read_chunked(&f, &[1]);
    let (b2, r2) = all_blocks(&f);
    assert_eq!(b1, b2);
    assert_eq!(r1, r2);
    assert_eq!(b1.len(), 8);
}

#[test]
fn every_kind_code_round_trips() {
    for code in 0..=255u8 {
        let k = BlockKind::from_code(code);
        assert_eq!(k.code(), code);
        let mut f = Vec::new();
        encode_block(k, 7, 8, &[code], &mut f);
        let (b, _) = all_blocks(&f);
        assert_eq!(b[0].kind, k);
    }
    assert_eq!(BlockKind::from_code(200), BlockKind::Unknown(200));
}

#[test]
fn torn_tail_at_every_cut() {
    let (f, ends) = small_file();
    for cut in 0..=f.len() {
        let part = &f[..cut];
        let complete = ends.iter().filter(|&&e| e <= cut).count();
        let last_end = ends
            .iter()
            .copied()
            .filter(|&e| e <= cut)
            .max()
            .unwrap_or(0);
        let (sessions, rep) = read_all(part);
        assert_eq!(rep.blocks as usize, complete, "cut {cut}");
        assert_eq!(rep.bad_blocks, 0, "cut {cut}");
        assert_eq!(rep.skipped_bytes, 0, "cut {cut}");
        assert_eq!(rep.torn_tail_bytes as usize, cut - last_end, "cut {cut}");
        assert_eq!(rep.intact_len as usize, last_end, "cut {cut}");
        let n: usize = sessions
            .iter()
            .map(|s| s.blocks.len() + usize::from(s.host_mono_ns.is_some()))
            .sum();
        assert_eq!(n, complete, "cut {cut}");
        // A reader following the growing file sees the same, and waits
        // (does not count damage) before the end is declared.
        let mut r = RawReader::new();
        r.push(part);
        let before: Vec<Block> = r.by_ref().collect();
        assert_eq!(before.len(), complete, "cut {cut}");
        assert_eq!(r.report().torn_tail_bytes, 0);
        assert_eq!(r.report().bad_blocks, 0);
        assert_eq!(r.buffered(), cut - last_end);
        // ... and when the rest arrives, reads it all.
        r.push(&f[cut..]);
        let after: Vec<Block> = r.by_ref().collect();
        assert_eq!(before.len() + after.len(), ends.len(), "cut {cut}");
        r.finish();
        assert!(r.next_block().is_none());
        assert_eq!(r.report().torn_tail_bytes, 0);
        assert_eq!(r.consumed(), f.len() as u64);
    }
}

#[test]
fn a_damaged_byte_costs_one_block() {
    let (f, ends) = small_file();
    // Damage every byte of the ToDevice block (index 2), one at a time.
    let (start, end) = (ends[1], ends[2]);
    for at in start..end {
        for flip in [0x01u8, 0x80, 0xFF] {
            let mut g = f.clone();
            g[at] ^= flip;
            let (sessions, rep) = read_all(&g);
            assert_eq!(rep.bad_blocks, 1, "byte {at} ^ {flip:#x}");
            assert_eq!(rep.blocks, 7, "byte {at} ^ {flip:#x}");
            assert_eq!(rep.skipped_bytes as usize, end - start);
            assert_eq!(rep.torn_tail_bytes, 0);
            assert_eq!(sessions.len(), 1);
            let kinds: Vec<BlockKind> = sessions[0].blocks.iter().map(|b| b.kind).collect();
            assert_eq!(
                kinds,
                [
                    BlockKind::Connected,
                    BlockKind::FromDevice,
                    BlockKind::FromDevice,
                    BlockKind::FromDevice,
                    BlockKind::Note,
                    BlockKind::Disconnected
                ]
            );
            assert_eq!(read_chunked(&g, &[1]).1, rep, "byte {at}");
            assert_eq!(read_chunked(&g, &[3, 7, 40]).1, rep, "byte {at}");
        }
    }
    // A damaged session block: its blocks form a session without header.
    let mut g = f.clone();
    g[HEADER_LEN + 3] ^= 0x20;
    let (sessions, rep) = read_all(&g);
    assert_eq!(rep.bad_blocks, 1);
    assert_eq!(sessions.len(), 1);
    assert!(sessions[0].header.is_none());
    assert_eq!(sessions[0].blocks.len(), 7);
    // Still recognised as a recording.
    assert!(looks_like_raw_recording(&g));
    let mut g = f.clone();
    g[0] = b'X';
    assert!(looks_like_raw_recording(&g));
}

#[test]
fn garbage_between_blocks_is_one_bad_block() {
    let (f, ends) = small_file();
    let mut g = f[..ends[3]].to_vec();
    g.extend_from_slice(&[0x55; 100]);
    g.extend_from_slice(&MAGIC); // a stray magic in the garbage
    g.extend_from_slice(&[0x00; 50]);
    g.extend_from_slice(&f[ends[3]..]);
    let (_, rep) = read_all(&g);
    assert_eq!(rep.bad_blocks, 1);
    assert_eq!(rep.skipped_bytes, 154);
    assert_eq!(rep.blocks, 8);
    for chunks in [&[1usize][..], &[2], &[5, 1, 33], &[4096]] {
        assert_eq!(read_chunked(&g, chunks).1, rep, "{chunks:?}");
    }
    // Leading garbage (a file appended to something else).
    let mut g = b"leading junk".to_vec();
    g.extend_from_slice(&f);
    let (s, rep) = read_all(&g);
    assert_eq!((rep.bad_blocks, rep.skipped_bytes, rep.blocks), (1, 12, 8));
    assert!(s[0].header.is_some());
}

#[test]
fn two_sessions_and_a_restart_after_a_crash() {
    let (f, ends) = small_file();
    // A clean second session appended.
    let mut g = f.clone();
    let mut h2 = header("xbus");
    h2.source = "/dev/ttyUSB1".into();
    encode_session(&h2, 9_000, 9, &mut g);
    encode_block(BlockKind::FromDevice, 9_001, 10, b"second", &mut g);
    let (sessions, rep) = read_all(&g);
    assert_eq!(sessions.len(), 2);
    assert_eq!(rep.blocks, 10);
    assert_eq!(sessions[0].blocks.len(), 7);
    assert_eq!(sessions[1].header.as_ref().unwrap().source, "/dev/ttyUSB1");
    assert_eq!(sessions[1].blocks.len(), 1);
    assert_eq!(sessions[1].blocks[0].data, b"second");

    // A crash in the middle of a block, then the restarted station appends.
    for cut in ends[2] + 1..ends[3] {
        let mut g = f[..cut].to_vec();
        encode_session(&h2, 9_000, 9, &mut g);
        encode_block(BlockKind::FromDevice, 9_001, 10, b"second", &mut g);
        let (sessions, rep) = read_all(&g);
        assert_eq!(sessions.len(), 2, "cut {cut}");
        assert_eq!(sessions[0].blocks.len(), 2, "cut {cut}");
        assert_eq!(sessions[1].blocks.len(), 1, "cut {cut}");
        assert_eq!(rep.bad_blocks, 0, "cut {cut}");
        assert_eq!(rep.interrupted_blocks, 1, "cut {cut}");
        assert_eq!(rep.skipped_bytes as usize, cut - ends[2], "cut {cut}");
        assert_eq!(rep.torn_tail_bytes, 0);
        assert_eq!(read_chunked(&g, &[1]).1, rep, "cut {cut}");
        assert_eq!(read_chunked(&g, &[13, 2]).1, rep, "cut {cut}");
    }
}

#[test]
fn intact_len_lets_a_writer_truncate_a_torn_tail() {
    let (f, ends) = small_file();
    let torn = &f[..ends[4] + 10];
    let (_, rep) = read_all(torn);
    assert_eq!(rep.intact_len as usize, ends[4]);
    let mut g = torn[..rep.intact_len as usize].to_vec();
    encode_session(&header("xbus"), 1, 2, &mut g);
    let (s, rep) = read_all(&g);
    assert_eq!(s.len(), 2);
    assert_eq!(
        (rep.bad_blocks, rep.interrupted_blocks, rep.torn_tail_bytes),
        (0, 0, 0)
    );
}

#[test]
fn a_bad_session_header_is_counted() {
    let mut f = Vec::new();
    encode_block(BlockKind::Session, 1, 2, b"{not json", &mut f);
    encode_block(BlockKind::FromDevice, 3, 4, b"x", &mut f);
    let (s, rep) = read_all(&f);
    assert_eq!(rep.bad_headers, 1);
    assert_eq!(s.len(), 1);
    assert!(s[0].header.is_none());
    assert_eq!(s[0].host_mono_ns, Some(1));
    assert_eq!(s[0].blocks.len(), 1);
}

#[test]
fn hid_descriptor_in_the_header() {
    let mut h = header("hid-sensor");
    h.hid_descriptor = Some(incline_devices::hid_sensor::ACCEL_DESCRIPTOR.to_vec());
    let mut f = Vec::new();
    encode_session(&h, 0, 0, &mut f);
    let (s, _) = read_all(&f);
    assert_eq!(s[0].header.as_ref(), Some(&h));
    let json = String::from_utf8(all_blocks(&f).0[0].data.clone()).unwrap();
    assert!(json.starts_with(
        "{\"format\":\"incline-raw-recording\",\"format_version\":1,\"protocol\":\"hid-sensor\""
    ));
    assert!(json.contains("\"hid_descriptor_hex\":\"0520"));
    assert_eq!(rawrec::from_hex("05 20 0a"), Some(vec![5, 0x20, 10]));
    assert_eq!(rawrec::from_hex("5"), None);
}

#[test]
fn long_data_is_split() {
    let data: Vec<u8> = (0..MAX_PAYLOAD * 2 + 5).map(|i| (i % 251) as u8).collect();
    let mut f = Vec::new();
    encode_block(BlockKind::FromDevice, 1, 2, &data, &mut f);
    let (b, rep) = all_blocks(&f);
    assert_eq!(rep.blocks, 3);
    assert_eq!(b.iter().map(|b| b.data.len()).sum::<usize>(), data.len());
    let joined: Vec<u8> = b.into_iter().flat_map(|b| b.data).collect();
    assert_eq!(joined, data);
}

#[test]
fn device_bytes_are_not_a_recording() {
    assert!(!looks_like_raw_recording(b""));
    assert!(!looks_like_raw_recording(&MAGIC));
    assert!(!looks_like_raw_recording(b"t,ax,ay,az\n0,0,0,9.8\n"));
    let mut fake = MAGIC.to_vec();
    fake.extend_from_slice(&[0; 40]);
    assert!(!looks_like_raw_recording(&fake));
    let xbus = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/xbus/1/output.bin"
    ));
    if let Ok(b) = std::fs::read(xbus) {
        assert!(!looks_like_raw_recording(&b));
    }
}

fn arb_file() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec((0u8..8, prop::collection::vec(any::<u8>(), 0..40)), 0..12).prop_map(
        |blocks| {
            let mut f = Vec::new();
            for (i, (k, d)) in blocks.into_iter().enumerate() {
                if k == 0 {
                    encode_session(&header("line"), i as u64, 0, &mut f);
                } else {
                    encode_block(BlockKind::from_code(k), i as u64, -(i as i64), &d, &mut f);
                }
            }
            f
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(
        std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(256),
    ))]

    #[test]
    fn arbitrary_bytes_never_panic(
        data in prop::collection::vec(any::<u8>(), 0..600),
        chunks in prop::collection::vec(1usize..64, 1..5),
    ) {
        let (sessions, rep) = read_all(&data);
        let counted: u64 = sessions.iter().map(|s| s.blocks.len() as u64 + u64::from(s.host_mono_ns.is_some())).sum();
        prop_assert_eq!(counted, rep.blocks);
        let (_, rep2) = read_chunked(&data, &chunks);
        prop_assert_eq!(rep, rep2);
        let _ = looks_like_raw_recording(&data);
    }

    #[test]
    fn damaged_files_read_the_same_in_any_chunks(
        file in arb_file(),
        hits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..4),
        cut in any::<prop::sample::Index>(),
        chunks in prop::collection::vec(1usize..50, 1..5),
    ) {
        let mut g = file.clone();
        for (at, v) in &hits {
            if !g.is_empty() {
                let i = at.index(g.len());
                g[i] = *v;
            }
        }
        if !g.is_empty() {
            g.truncate(cut.index(g.len() + 1));
        }
        let (blocks, rep) = all_blocks(&g);
        let (blocks2, rep2) = read_chunked(&g, &chunks);
        prop_assert_eq!(&blocks, &blocks2);
        prop_assert_eq!(rep, rep2);
        prop_assert!(rep.skipped_bytes + rep.torn_tail_bytes <= g.len() as u64);
        // Every byte is accounted for.
        let in_blocks: u64 = blocks.iter().map(|b| (HEADER_LEN + b.data.len() + TRAILER_LEN) as u64).sum();
        prop_assert_eq!(in_blocks + rep.skipped_bytes + rep.torn_tail_bytes, g.len() as u64);
        if hits.is_empty() {
            prop_assert_eq!(rep.bad_blocks, 0);
        }
    }
}
