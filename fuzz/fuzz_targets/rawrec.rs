//! Raw recordings: arbitrary bytes (the first byte picks the chunk size)
//! read as a whole and pushed in chunks give the same blocks and report,
//! every byte is accounted for, and nothing panics. The bytes are also
//! tried as a session header's JSON.
#![no_main]
use incline_devices::rawrec::{
    looks_like_raw_recording, read_all, RawReader, SessionHeader, HEADER_LEN, TRAILER_LEN,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&pick, file)) = data.split_first() else {
        return;
    };
    let (sessions, report) = read_all(file);
    let mut r = RawReader::new();
    let mut blocks = Vec::new();
    for c in file.chunks(usize::from(pick).max(1)) {
        r.push(c);
        blocks.extend(r.by_ref());
    }
    r.finish();
    blocks.extend(r.by_ref());
    assert_eq!(*r.report(), report);
    assert_eq!(r.consumed(), file.len() as u64);
    let in_sessions: usize = sessions
        .iter()
        .map(|s| s.blocks.len() + usize::from(s.host_mono_ns.is_some()))
        .sum();
    assert_eq!(in_sessions, blocks.len());
    assert_eq!(report.blocks, blocks.len() as u64);
    let in_blocks: u64 = blocks
        .iter()
        .map(|b| (HEADER_LEN + b.data.len() + TRAILER_LEN) as u64)
        .sum();
    assert_eq!(
        in_blocks + report.skipped_bytes + report.torn_tail_bytes,
        file.len() as u64
    );
    assert!(report.intact_len <= file.len() as u64);
    let _ = looks_like_raw_recording(file);
    if let Ok(h) = SessionHeader::from_json(file) {
        assert_eq!(SessionHeader::from_json(h.to_json().as_bytes()), Ok(h));
    }
});
