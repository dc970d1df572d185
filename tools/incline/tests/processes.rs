//! The station end to end with real processes: `incline acquire` replays a
//! simulated 60 s recording at `--speed max` into `incline worker`, whose
//! estimates `incline publisher` records. The recording must be
//! byte-identical to what `incline_filter::Kalman` and the shared estimate
//! formatter produce offline for the same samples (the promise "one filter,
//! two front ends"), and the station must leave no shared memory behind.
//!
//! Runs in its own station (prefix) behind a watchdog: a child that does not
//! finish in time is killed and the test fails. No run time is asserted.

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use incline_devices::estimate_csv;
use incline_filter::{Kalman, Params};
use incline_ipc::{cleanup_station, is_domain_segment, station_files, Station};
use incline_layout::Estimate;
use incline_sim::{write_trial, SimConfig};

mod common;
use common::processes::{
    Children, Role, StationGuard, TempDir, ACQUIRE, PUBLISHER, TIMEOUT, WORKER,
};

/// What `incline estimate` writes for this recording with the default
/// parameters at `rate_hz`.
fn offline_recording(csv: &Path, rate_hz: f64) -> (Vec<u8>, usize) {
    let bytes = std::fs::read(csv).expect("read recording");
    let (samples, _) = incline_devices::csv::decode(&bytes).expect("decode");
    let mut k = Kalman::new(&Params::default(), rate_hz).expect("filter");
    let mut out = Vec::new();
    out.extend_from_slice(estimate_csv::HEADER.as_bytes());
    out.push(b'\n');
    for s in &samples {
        estimate_csv::push_row(&mut out, &k.step(s));
    }
    (out, samples.len())
}

fn assert_no_files(station: &Station) {
    let left = station_files(station).expect("list station files");
    let unexpected: Vec<_> = left.iter().filter(|p| !is_domain_segment(p)).collect();
    assert!(unexpected.is_empty(), "files left behind: {unexpected:#?}");
    let report = cleanup_station(station).expect("cleanup station");
    assert!(report.files_removed.is_empty(), "{report:?}");
    assert!(report.services_removed.is_empty(), "{report:?}");
    let left = station_files(station).expect("list station files");
    assert!(
        left.is_empty(),
        "files left after cleanup_station: {left:#?}"
    );
}

/// Replays a simulated recording of `dur` s at `speed` through the three
/// processes; asserts the recording is byte-identical to the offline filter,
/// the checkpoint was written and no shared memory remains.
fn replay_and_compare(dur: f64, speed: &str) {
    let tmp = TempDir::new("e2e");
    let cfg = SimConfig {
        dur,
        ..SimConfig::default()
    };
    write_trial(&cfg, &tmp.0, "trunk").expect("simulate");
    let recording = tmp.0.join("trunk.csv");
    let (expected, n) = offline_recording(&recording, cfg.fs);
    let out_dir = tmp.0.join("out");
    let checkpoint = tmp.0.join("trunk.checkpoint.json");
    let rate = cfg.fs.to_string();

    let station = Station::unique_for_test();
    let guard = StationGuard(station.clone());
    let mut kids = Children(Vec::new());
    let deadline = Instant::now() + TIMEOUT;
    let finished = {
        let publisher = kids.spawn_publisher(
            &station,
            "trunk",
            &[
                "--dir",
                out_dir.to_str().expect("utf8"),
                "--segment",
                "trunk",
                "--exit-at-end",
            ],
        );
        let worker = kids.spawn(
            &station,
            WORKER,
            &[
                "--sensor",
                "s1",
                "--segment",
                "trunk",
                "--segment-id",
                "1",
                "--rate",
                &rate,
                "--checkpoint",
                checkpoint.to_str().expect("utf8"),
            ],
        );
        let started = Instant::now();
        let acquire = kids.spawn(
            &station,
            ACQUIRE,
            &[
                "--sensor",
                "s1",
                "--sensor-id",
                "1",
                "--file",
                recording.to_str().expect("utf8"),
                "--speed",
                speed,
                "--ack-segment",
                "trunk",
                "--wait-subscribers",
                "1",
            ],
        );
        let status = kids.wait(publisher, deadline);
        let finished = started.elapsed();
        assert!(status.success(), "publisher: {status:?}");
        let status = kids.wait(acquire, deadline);
        assert!(status.success(), "acquire: {status:?}");
        // The worker runs until stopped; SIGTERM checkpoints and exits 0.
        kids.signal(worker, libc::SIGTERM);
        let status = kids.wait(worker, deadline);
        assert!(status.success(), "worker: {status:?}");
        finished
    };
    println!(
        "end to end, speed {speed}: {n} samples ({dur} s at {} Hz) replayed, filtered and \
         recorded in {:.3} s ({:.0} samples/s, incl. process start)",
        cfg.fs,
        finished.as_secs_f64(),
        n as f64 / finished.as_secs_f64()
    );

    let recorded = std::fs::read(out_dir.join("trunk.csv")).expect("recording");
    if recorded != expected {
        let r = String::from_utf8_lossy(&recorded);
        let e = String::from_utf8_lossy(&expected);
        let first = r.lines().zip(e.lines()).position(|(a, b)| a != b).map(|i| {
            format!(
                "line {}: {:?} vs {:?}",
                i + 1,
                r.lines().nth(i),
                e.lines().nth(i)
            )
        });
        panic!(
            "recording differs from the offline filter: {} vs {} lines; first difference {first:?}",
            r.lines().count(),
            e.lines().count()
        );
    }
    let cp = incline_process::checkpoint::load(&checkpoint)
        .expect("checkpoint readable")
        .expect("checkpoint written");
    assert_eq!(cp.sensor, "s1");
    assert_eq!(cp.state.samples, n as u64);

    drop(kids);
    assert_no_files(&station);
    drop(guard);
}

/// 60 s at `--speed max`: lossless (acknowledgement window), byte-identical.
#[test]
fn replay_at_max_speed_records_exactly_what_the_offline_filter_writes() {
    replay_and_compare(60.0, "max");
}

/// 10 s at 20x real time (paced by the samples' times): the latency figures
/// the publisher prints are those of an unloaded pipeline.
#[test]
fn paced_replay_records_exactly_what_the_offline_filter_writes() {
    replay_and_compare(10.0, "20");
}

/// Configuration problems exit with code 1 (the supervisor does not restart
/// them): no station in the environment, a recording that does not exist,
/// bad arguments.
#[test]
fn configuration_errors_exit_with_code_1() {
    let run = |role: Role, args: &[&str], station: Option<&Station>| {
        let mut cmd = role.command();
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .env_remove(incline_ipc::PREFIX_ENV);
        if let Some(s) = station {
            s.configure_command(&mut cmd);
        }
        cmd.status().expect("run").code()
    };
    let station = Station::unique_for_test();
    let guard = StationGuard(station.clone());
    let worker = ["--sensor", "s1", "--segment-id", "1", "--rate", "100"];
    assert_eq!(run(WORKER, &worker, None), Some(1), "no station");
    assert_eq!(
        run(WORKER, &["--sensor", "s1"], Some(&station)),
        Some(1),
        "bad args"
    );
    let missing = ["--sensor", "s1", "--file", "/nonexistent/incline.csv"];
    assert_eq!(
        run(ACQUIRE, &missing, Some(&station)),
        Some(1),
        "missing file"
    );
    let bad_speed = ["--sensor", "s1", "--file", "x.csv", "--speed", "fast"];
    assert_eq!(
        run(ACQUIRE, &bad_speed, Some(&station)),
        Some(1),
        "bad speed"
    );
    assert_eq!(
        run(PUBLISHER, &["--dir", "/tmp"], Some(&station)),
        Some(1),
        "no segment"
    );
    assert_no_files(&station);
    drop(guard);
}

/// Sample `i` of a 100 Hz synthetic stream (a slow sway about x).
fn sample(i: u64) -> incline_filter::Sample {
    incline_filter::Sample {
        t: i as f64 * 0.01,
        acc: [9.7, 0.3 * (i as f64 * 0.05).sin(), 0.5],
        gyr: None,
    }
}

/// A worker started with an existing checkpoint resumes from it: its first
/// estimate says so, and its estimates equal an offline filter thawed from
/// the same state. On SIGTERM it checkpoints the state it reached.
#[test]
fn worker_resumes_from_its_checkpoint() {
    use incline_ipc::{EstimateSubscriber, RawPublisher, StopSignal};
    use incline_layout::{filter_flags, RawSample};
    use incline_process::checkpoint::{self, Checkpoint, CHECKPOINT_VERSION};

    let p = Params::default();
    let mut offline = Kalman::new(&p, 100.0).expect("filter");
    for i in 0..500 {
        offline.step(&sample(i));
    }
    let tmp = TempDir::new("resume");
    let cp_path = tmp.0.join("s1.json");
    checkpoint::save(
        &cp_path,
        &Checkpoint {
            version: CHECKPOINT_VERSION,
            sensor: "s1".into(),
            rate_hz: 100.0,
            state: offline.state().clone(),
            // As an earlier worker wrote it: no last seq, no calibration.
            last_seq: None,
            last_t: None,
            calibration: None,
        },
    )
    .expect("save");

    let station = Station::unique_for_test();
    let guard = StationGuard(station.clone());
    let mut kids = Children(Vec::new());
    let deadline = Instant::now() + TIMEOUT;
    let stop = StopSignal::new().expect("stop signal");
    {
        let node = station.create_node("test/resume").expect("node");
        let estimates = EstimateSubscriber::open(&node, "seg").expect("subscriber");
        let raw = RawPublisher::open(&node, "s1").expect("publisher");
        let worker = kids.spawn(
            &station,
            WORKER,
            &[
                "--sensor",
                "s1",
                "--segment",
                "seg",
                "--segment-id",
                "7",
                "--rate",
                "100",
                "--checkpoint",
                cp_path.to_str().expect("utf8"),
            ],
        );
        assert!(
            incline_process::wait_for_subscribers::<RawSample>(&node, "s1", 1, TIMEOUT)
                .expect("wait for the worker"),
            "the worker never subscribed"
        );
        for (seq, i) in (500..600).enumerate() {
            let r = incline_process::convert::raw_sample(1, i, &sample(i), 0);
            raw.publish(RawSample {
                seq: seq as u64,
                ..r
            })
            .expect("publish");
        }
        // A restarted acquisition sends its last five again: dropped, not
        // filtered twice.
        for (seq, i) in (500..600).enumerate().skip(95) {
            let r = incline_process::convert::raw_sample(1, i, &sample(i), 0);
            raw.publish(RawSample {
                seq: seq as u64,
                ..r
            })
            .expect("publish again");
        }
        raw.publish(RawSample::end_of_stream(1, 100))
            .expect("publish end");

        let got = estimates_to_the_end(&estimates, &stop);
        assert_eq!(got.len(), 101);
        assert!(got[0].has_filter_flag(filter_flags::RESUMED_FROM_CHECKPOINT));
        assert!(!got[1].has_filter_flag(filter_flags::RESUMED_FROM_CHECKPOINT));
        // Resumed: neither a fresh start nor a cold restart.
        assert!(got.iter().all(|e| e.filter_flags
            & (filter_flags::FRESH_START | filter_flags::COLD_RESTART)
            == 0));
        for (k, e) in got[..100].iter().enumerate() {
            assert_eq!(e.segment_id, 7);
            assert_eq!(e.seq, k as u64);
            let want = offline.step(&sample(500 + k as u64));
            assert_eq!(
                incline_process::convert::filter_estimate(e),
                want,
                "sample {k}"
            );
        }
        assert!(got[100].has_filter_flag(filter_flags::NO_UPDATE));

        // Nothing is recorded yet: the checkpoint of the state reached is
        // held, the one on disk is still the one resumed from.
        std::thread::sleep(Duration::from_millis(300));
        let on_disk = checkpoint::load(&cp_path).expect("load").expect("there");
        assert_eq!(on_disk.last_seq, None, "written before it was recorded");
        // As the publisher would: the recording has everything.
        let progress = incline_ipc::RecordedPublisher::open(&node, "seg").expect("progress");
        progress
            .publish(incline_layout::Recorded {
                segment_id: 7,
                flags: incline_layout::recorded_flags::END_OF_STREAM,
                seq: 100,
                device_time_s: sample(599).t,
                rows_total: 100,
            })
            .expect("publish progress");

        kids.signal(worker, libc::SIGTERM);
        let status = kids.wait(worker, deadline);
        assert!(status.success(), "worker: {status:?}");
    }
    let cp = checkpoint::load(&cp_path).expect("load").expect("written");
    assert_eq!(&cp.state, offline.state());
    assert_eq!(cp.last_seq, Some(99));
    assert_eq!(cp.last_t, Some(sample(599).t));
    drop(kids);
    assert_no_files(&station);
    drop(guard);
}

/// A worker without a checkpoint marks the first estimate of a stream that
/// starts at `seq` 0 a fresh start (`Estimate/v2`), and carries the filter's
/// own flags in `kalman_flags`; started on a stream that had samples
/// before, it marks a cold restart instead.
#[test]
fn a_fresh_start_and_a_cold_restart_are_told_apart() {
    use incline_ipc::{EstimateSubscriber, RawPublisher, StopSignal};
    use incline_layout::{filter_flags, RawSample};

    for first_seq in [0u64, 40] {
        let station = Station::unique_for_test();
        let guard = StationGuard(station.clone());
        let mut kids = Children(Vec::new());
        let deadline = Instant::now() + TIMEOUT;
        let stop = StopSignal::new().expect("stop signal");
        let got = {
            let node = station.create_node("test/fresh").expect("node");
            let estimates = EstimateSubscriber::open(&node, "seg").expect("subscriber");
            let raw = RawPublisher::open(&node, "s1").expect("publisher");
            let worker = kids.spawn(
                &station,
                WORKER,
                &[
                    "--sensor",
                    "s1",
                    "--segment",
                    "seg",
                    "--segment-id",
                    "3",
                    "--rate",
                    "100",
                    "--unrecorded",
                ],
            );
            assert!(
                incline_process::wait_for_subscribers::<RawSample>(&node, "s1", 1, TIMEOUT)
                    .expect("wait for the worker"),
                "the worker never subscribed"
            );
            for i in first_seq..first_seq + 50 {
                let r = incline_process::convert::raw_sample(1, i, &sample(i), 0);
                raw.publish(RawSample { seq: i, ..r }).expect("publish");
            }
            raw.publish(RawSample::end_of_stream(1, first_seq + 50))
                .expect("publish end");
            let got = estimates_to_the_end(&estimates, &stop);
            kids.signal(worker, libc::SIGTERM);
            let status = kids.wait(worker, deadline);
            assert!(status.success(), "worker: {status:?}");
            got
        };
        assert_eq!(got.len(), 51, "first seq {first_seq}");
        let fresh = |e: &Estimate| e.has_filter_flag(filter_flags::FRESH_START);
        let cold = |e: &Estimate| e.has_filter_flag(filter_flags::COLD_RESTART);
        if first_seq == 0 {
            assert!(fresh(&got[0]) && !cold(&got[0]));
        } else {
            assert!(cold(&got[0]) && !fresh(&got[0]));
            assert_ne!(got[0].kalman_flags & incline_filter::flags::GAP_BEFORE, 0);
        }
        assert!(got[1..].iter().all(|e| !fresh(e) && !cold(e)));
        // The filter's own flags, as offline (settling at the start).
        let mut offline = Kalman::new(&Params::default(), 100.0).expect("filter");
        let first = offline.step(&sample(first_seq));
        assert_eq!(
            got[0].kalman_flags & !incline_filter::flags::GAP_BEFORE,
            first.flags
        );
        assert_ne!(first.flags & incline_filter::flags::SETTLING, 0);
        drop(kids);
        assert_no_files(&station);
        drop(guard);
    }
}

/// Every estimate on `estimates` up to and including the end-of-stream
/// marker's, behind a watchdog ([`TIMEOUT`]: the test fails).
fn estimates_to_the_end(
    estimates: &incline_ipc::EstimateSubscriber,
    stop: &incline_ipc::StopSignal,
) -> Vec<Estimate> {
    use incline_ipc::{EventLoop, Flow, StreamEvent};
    let handle = stop.handle();
    let (cancel, wait) = std::sync::mpsc::channel::<()>();
    let dog = std::thread::spawn(move || {
        if wait.recv_timeout(TIMEOUT).is_err() {
            handle.request_stop();
        }
    });
    let mut got: Vec<Estimate> = Vec::new();
    let mut lp = EventLoop::new();
    lp.stop_on(stop)
        .watch(estimates, None, |got: &mut Vec<Estimate>, ev| {
            if let StreamEvent::Sample(e) = ev {
                got.push(*e);
                if e.flags & incline_layout::raw_flags::END_OF_STREAM != 0 {
                    return Flow::Stop;
                }
            }
            Flow::Continue
        });
    let exit = lp.run(&mut got).expect("loop");
    drop(lp);
    drop(cancel);
    let _ = dog.join();
    assert_eq!(exit, incline_ipc::LoopExit::Stopped, "watchdog fired");
    got
}
