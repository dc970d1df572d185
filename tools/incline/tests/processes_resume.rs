//! A file acquisition killed with SIGKILL and started again continues where
//! it left off: its seq numbers continue (no restart at 0), what it repeats
//! is only what the recorded position had not yet counted (downstream drops
//! it by seq), nothing is skipped, and a run whose position is at the end
//! publishes nothing but the end-of-stream marker. Real processes, real
//! iceoryx2: the test subscribes to the raw stream itself.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use incline_ipc::{RawSubscriber, Station};
use incline_layout::{raw_flags, RawSample};
use incline_sim::{write_trial, SimConfig};

mod common;
use common::processes::{Children, StationGuard, TempDir, ACQUIRE, TIMEOUT};

/// Reads raw samples until `until` says stop or the deadline passes.
fn collect(
    sub: &RawSubscriber,
    out: &mut Vec<RawSample>,
    deadline: Instant,
    until: impl Fn(&[RawSample]) -> bool,
) {
    while Instant::now() < deadline && !until(out) {
        sub.drain(|r| out.push(*r)).expect("drain");
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn is_end(r: &RawSample) -> bool {
    r.flags & raw_flags::END_OF_STREAM != 0
}

#[test]
fn a_killed_file_acquisition_resumes_without_duplicates_or_loss() {
    let tmp = TempDir::new("resume");
    let cfg = SimConfig {
        dur: 40.0,
        ..SimConfig::default()
    };
    write_trial(&cfg, &tmp.0, "trunk").expect("simulate");
    let recording = tmp.0.join("trunk.csv");
    let bytes = std::fs::read(&recording).expect("read");
    let (samples, _) = incline_devices::csv::decode(&bytes).expect("decode");
    let n = samples.len() as u64;
    let position = tmp.0.join("state/sources/s1.json");

    let station = Station::unique_for_test();
    let _guard = StationGuard(station.clone());
    let node = station.create_node("test/resume").expect("node");
    let sub = RawSubscriber::open(&node, "s1").expect("subscriber");
    let mut kids = Children(Vec::new());
    let deadline = Instant::now() + TIMEOUT;
    let args = [
        "--sensor",
        "s1",
        "--sensor-id",
        "1",
        "--file",
        recording.to_str().expect("utf8"),
        // 40 s at 10x: 4 s, killed part-way.
        "--speed",
        "10",
        "--wait-subscribers",
        "1",
        "--position",
        position.to_str().expect("utf8"),
    ];
    let mut got: Vec<RawSample> = Vec::new();

    // Run 1: killed once it has published 1.5 s of data (and written its
    // position at least once).
    let a = kids.spawn(&station, ACQUIRE, &args);
    collect(&sub, &mut got, deadline, |v| {
        v.len() as u64 >= n / 3 && position.exists()
    });
    kids.signal(a, libc::SIGKILL);
    let _ = kids.wait(a, deadline);
    sub.drain(|r| got.push(*r)).expect("drain");
    let first_run = got.len();
    assert!(
        first_run > 0 && (first_run as u64) < n,
        "{first_run} of {n}"
    );
    let last_seq_1 = got.last().map(|r| r.seq).expect("some");
    let recorded: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&position).expect("position")).expect("json");
    let next_seq = recorded["next_seq"].as_u64().expect("next_seq");
    assert!(
        next_seq <= last_seq_1 + 1,
        "recorded {next_seq} after {last_seq_1}"
    );
    assert!(next_seq > 0);

    // Run 2: continues from the recorded position to the end.
    let a = kids.spawn(&station, ACQUIRE, &args);
    collect(&sub, &mut got, deadline, |v| v.last().is_some_and(is_end));
    let status = kids.wait(a, deadline);
    assert!(status.success(), "{status:?}");
    let second = &got[first_run..];
    let first_seq_2 = second.first().map(|r| r.seq).expect("run 2 published");
    assert_eq!(
        first_seq_2, next_seq,
        "run 2 starts at the recorded position"
    );
    assert!(first_seq_2 > 0, "not from the start");
    let repeated = (last_seq_1 + 1).saturating_sub(first_seq_2);
    println!(
        "killed after {first_run} samples (last seq {last_seq_1}); position said {next_seq}; \
         run 2 repeated {repeated} samples (dropped downstream by seq)"
    );

    // Downstream's rule: keep a sample only if its seq is after the last
    // one kept. Then the stream is the file, every sample once, in order.
    let mut kept: BTreeMap<u64, RawSample> = BTreeMap::new();
    let mut last: Option<u64> = None;
    for r in got.iter().filter(|r| !is_end(r)) {
        if last.is_none_or(|l| r.seq > l) {
            kept.insert(r.seq, *r);
            last = Some(r.seq);
        }
    }
    assert_eq!(kept.len() as u64, n, "every sample once");
    for (i, (seq, r)) in kept.iter().enumerate() {
        assert_eq!(*seq, i as u64);
        assert_eq!(r.device_counter, i as u64, "the file's sample index");
        assert_eq!(
            r.device_time_s.to_bits(),
            samples[i].t.to_bits(),
            "sample {i}"
        );
        assert_eq!(r.acc_mps2, samples[i].acc, "sample {i}");
    }
    let end = got.last().expect("end");
    assert_eq!(end.seq, n);

    // Run 3: the position is at the end: only the end-of-stream marker.
    // An acquisition that publishes only its marker exits at once, and its
    // shared memory with it: the marker may be gone before this subscriber
    // reads it. What must hold is that no sample is published again.
    let before = got.len();
    let a = kids.spawn(&station, ACQUIRE, &args);
    let status = kids.wait(a, deadline);
    assert!(status.success(), "{status:?}");
    collect(
        &sub,
        &mut got,
        Instant::now() + Duration::from_millis(500),
        |v| v.len() > before && v.last().is_some_and(is_end),
    );
    let third = &got[before..];
    assert!(
        third.iter().all(is_end),
        "nothing replayed again: {}",
        third.len()
    );
    assert!(third.len() <= 1 && third.iter().all(|r| r.seq == n));

    // The file rewritten: said and started over, numbered after the stream.
    std::fs::write(&recording, &bytes[..bytes.len() / 2]).expect("rewrite");
    let before = got.len();
    let a = kids.spawn(&station, ACQUIRE, &args);
    collect(&sub, &mut got, deadline, |v| {
        v.len() > before && v.last().is_some_and(is_end)
    });
    let status = kids.wait(a, deadline);
    assert!(status.success(), "{status:?}");
    let fourth = &got[before..];
    assert!(fourth.len() > 1);
    assert_eq!(fourth[0].seq, n, "continues the stream's numbering");
    assert_eq!(fourth[0].device_counter, 0, "from the file's start");
}
