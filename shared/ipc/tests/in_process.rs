//! The event loop's wake-up sources and the typed ports within one process
//! (still real iceoryx2 shared memory, each test under its own station).

use std::sync::mpsc;
use std::time::Duration;

use incline_ipc::{
    cleanup_station, is_domain_segment, station_files, CleanupError, EstimatePublisher,
    EstimateSubscriber, EventLoop, Flow, LoopError, LoopExit, PublisherOpenError, RawPublisher,
    RawSubscriber, ServiceOpenError, Station, StopSignal, StreamEvent,
};
use incline_layout::services::NameError;
use incline_layout::{Estimate, RawSample};

const TIMEOUT: Duration = Duration::from_secs(60);

/// Stops `stop` if the test overruns; the test then fails on the exit kind.
fn watchdog(stop: &StopSignal) -> mpsc::Sender<()> {
    let (cancel, wait) = mpsc::channel::<()>();
    let handle = stop.handle();
    std::thread::spawn(move || {
        if let Err(mpsc::RecvTimeoutError::Timeout) = wait.recv_timeout(TIMEOUT) {
            eprintln!("watchdog fired");
            handle.request_stop();
        }
    });
    cancel
}

fn finish(station: &Station) {
    let left = station_files(station).expect("list");
    assert!(
        left.iter().all(|p| is_domain_segment(p)),
        "left behind: {left:#?}"
    );
    cleanup_station(station).expect("cleanup");
    assert!(station_files(station).expect("list").is_empty());
}

#[test]
fn stop_handle_from_another_thread_ends_the_loop() {
    let station = Station::unique_for_test();
    {
        let node = station.create_node("test/stop").expect("node");
        let sub = RawSubscriber::open(&node, "quiet").expect("sub");
        let stop = StopSignal::new().expect("stop");
        let handle = stop.handle();
        let (started_tx, started_rx) = mpsc::channel::<()>();
        let stopper = std::thread::spawn(move || {
            // Stop only once the loop is known to be waiting (it ran its
            // first interval callback).
            let _ = started_rx.recv_timeout(TIMEOUT);
            handle.request_stop();
        });
        let mut lp = EventLoop::new();
        let mut ticks = 0u32;
        lp.stop_on(&stop)
            .watch(&sub, None, |_: &mut u32, _| Flow::Continue)
            .every(Duration::from_millis(5), move |t: &mut u32| {
                *t += 1;
                let _ = started_tx.send(());
                Flow::Continue
            });
        assert_eq!(lp.run(&mut ticks).expect("loop"), LoopExit::StopRequested);
        assert!(ticks >= 1);
        stopper.join().expect("stopper");
        // One-shot: a triggered signal ends the next run at once.
        assert_eq!(lp.run(&mut ticks).expect("loop"), LoopExit::StopRequested);
    }
    finish(&station);
}

#[test]
fn deadline_reports_a_silent_stream_repeatedly() {
    let station = Station::unique_for_test();
    {
        let node = station.create_node("test/deadline").expect("node");
        let sub = RawSubscriber::open(&node, "silent").expect("sub");
        let stop = StopSignal::new().expect("stop");
        let cancel = watchdog(&stop);
        let mut misses = 0u32;
        let mut lp = EventLoop::new();
        lp.stop_on(&stop)
            .watch(&sub, Some(Duration::from_millis(20)), |m: &mut u32, ev| {
                match ev {
                    StreamEvent::DeadlineMissed => *m += 1,
                    other => panic!("unexpected {other:?}"),
                }
                if *m >= 3 {
                    Flow::Stop
                } else {
                    Flow::Continue
                }
            });
        assert_eq!(lp.run(&mut misses).expect("loop"), LoopExit::Stopped);
        assert_eq!(misses, 3);
        drop(cancel);
    }
    finish(&station);
}

#[test]
fn same_process_publish_and_history() {
    let station = Station::unique_for_test();
    {
        let node = station.create_node("test/history").expect("node");
        let publisher = EstimatePublisher::open(&node, "trunk").expect("pub");
        let first = Estimate {
            segment_id: 2,
            seq: 41,
            incl_deg: 12.5,
            ..Default::default()
        };
        assert_eq!(
            publisher.publish(first).expect("publish"),
            0,
            "nobody listens yet"
        );

        // A late subscriber gets the last estimate (history 1) once the
        // publisher updates its connections.
        let sub = EstimateSubscriber::open(&node, "trunk").expect("sub");
        publisher.update_connections().expect("update");
        let mut got = Vec::new();
        sub.drain(|e| got.push(*e)).expect("drain");
        assert_eq!(got, vec![first]);

        let second = Estimate { seq: 42, ..first };
        assert_eq!(publisher.publish(second).expect("publish"), 1);
        let mut got = Vec::new();
        let d = sub.drain(|e| got.push(e.seq)).expect("drain");
        assert_eq!(got, vec![42]);
        assert_eq!(d.samples, 1);
        assert!(d.sample_notifications >= 1);
    }
    finish(&station);
}

#[test]
fn publisher_and_subscriber_in_one_loop_with_stamping() {
    let station = Station::unique_for_test();
    {
        let node = station.create_node("test/stamp").expect("node");
        let sub = RawSubscriber::open(&node, "s").expect("sub");
        let publisher = RawPublisher::open(&node, "s").expect("pub");
        let stop = StopSignal::new().expect("stop");
        let cancel = watchdog(&stop);
        struct St {
            next: u64,
            got: Vec<u64>,
        }
        let mut st = St {
            next: 0,
            got: Vec::new(),
        };
        let mut lp = EventLoop::new();
        lp.stop_on(&stop)
            .every(Duration::from_millis(1), |st: &mut St| {
                if st.next < 50 {
                    let s = RawSample {
                        seq: st.next,
                        ..Default::default()
                    };
                    publisher
                        .publish_with(s, |s| s.acq_send_ns = incline_ipc::monotonic_ns())
                        .expect("publish");
                    st.next += 1;
                }
                Flow::Continue
            })
            .watch(&sub, None, |st: &mut St, ev| {
                if let StreamEvent::Sample(s) = ev {
                    assert!(s.acq_send_ns > 0);
                    st.got.push(s.seq);
                }
                if st.got.len() == 50 {
                    Flow::Stop
                } else {
                    Flow::Continue
                }
            });
        assert_eq!(lp.run(&mut st).expect("loop"), LoopExit::Stopped);
        assert!(st.got.iter().copied().eq(0..50));
        drop(cancel);
    }
    finish(&station);
}

#[test]
fn cleanup_station_refuses_while_a_node_is_alive() {
    let station = Station::unique_for_test();
    {
        let node = station.create_node("test/alive").expect("node");
        let _sub = RawSubscriber::open(&node, "x").expect("sub");
        match cleanup_station(&station) {
            Err(CleanupError::StationInUse { alive, .. }) => {
                assert_eq!(alive.len(), 1);
                assert_eq!(alive[0].0, std::process::id() as i32);
                assert_eq!(alive[0].1, "test/alive");
            }
            other => panic!("expected StationInUse, got {other:?}"),
        }
        // Nothing was removed under the live node.
        assert!(station_files(&station)
            .expect("list")
            .iter()
            .any(|p| p.starts_with("/dev/shm") && !is_domain_segment(p)));
    }
    finish(&station);
}

#[test]
fn bad_keys_and_empty_loops_are_errors() {
    let station = Station::unique_for_test();
    {
        let node = station.create_node("test/errors").expect("node");
        let err = RawPublisher::open(&node, "a/b").expect_err("bad key");
        assert!(matches!(
            err,
            PublisherOpenError::Service(ServiceOpenError::Key(NameError::InvalidChar {
                ch: '/',
                ..
            }))
        ));
        let mut lp: EventLoop<'_, ()> = EventLoop::new();
        assert!(matches!(lp.run(&mut ()), Err(LoopError::NothingToWaitFor)));
    }
    finish(&station);
}
