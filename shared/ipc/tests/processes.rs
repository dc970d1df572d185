//! Real processes over real shared memory: a child `incline-ipc-probe`
//! publishes, this test process waits in the `EventLoop` and checks what
//! arrives, what a crash leaves behind, and that stations stay apart.
//!
//! Every test uses its own station (prefix), runs behind a watchdog that
//! kills the child and stops the loop on timeout (the test then fails), and
//! ends by checking that no file of its prefix is left in /dev/shm or under
//! the iceoryx2 root path. No test asserts a run time.

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use incline_ipc::{
    cleanup_dead_nodes, cleanup_station, is_domain_segment, monotonic_ns, station_files, EventLoop,
    Flow, LoopExit, PublisherEvent, RawSubscriber, Station, StopHandle, StopSignal, StreamEvent,
};
use incline_layout::{raw_flags, RawSample};

const PROBE: &str = env!("CARGO_BIN_EXE_incline-ipc-probe");
const TIMEOUT: Duration = Duration::from_secs(60);

/// Kills the child (SIGKILL) and stops the loop when the test overruns.
struct Watchdog {
    cancel: Option<mpsc::Sender<()>>,
    fired: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Watchdog {
    fn start(what: &'static str, child_pid: Option<u32>, stop: Option<StopHandle>) -> Self {
        let (cancel, wait) = mpsc::channel::<()>();
        let fired = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&fired);
        let thread = std::thread::spawn(move || {
            if let Err(mpsc::RecvTimeoutError::Timeout) = wait.recv_timeout(TIMEOUT) {
                eprintln!("watchdog: {what} exceeded {TIMEOUT:?}, killing");
                flag.store(true, Ordering::SeqCst);
                if let Some(pid) = child_pid {
                    kill(pid, libc::SIGKILL);
                }
                if let Some(stop) = stop {
                    stop.request_stop();
                }
            }
        });
        Self {
            cancel: Some(cancel),
            fired,
            thread: Some(thread),
        }
    }

    fn finish(mut self) {
        self.shutdown();
        assert!(
            !self.fired.load(Ordering::SeqCst),
            "watchdog fired: the test hung"
        );
    }

    fn shutdown(&mut self) {
        drop(self.cancel.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn kill(pid: u32, signal: i32) {
    let pid = i32::try_from(pid).expect("pid fits i32");
    // SAFETY: kill(2) has no memory-safety preconditions; `pid` is our own
    // child, which has not been reaped yet (we hold its `Child`).
    #[allow(unsafe_code)]
    let rc = unsafe { libc::kill(pid, signal) };
    assert_eq!(rc, 0, "kill({pid}, {signal}) failed");
}

/// Removes the station's resources when the test ends, passed or failed.
struct StationGuard(Station);

impl Drop for StationGuard {
    fn drop(&mut self) {
        if let Err(e) = cleanup_station(&self.0) {
            eprintln!("cleanup of {}: {e}", self.0.prefix());
        }
    }
}

/// Starts `incline-ipc-probe` in `station`. Its stdin stays open until the
/// returned `Child` is told to finish (`release`): a `publish` probe keeps
/// its publisher until then, so no sample goes away unreceived.
fn spawn_probe(station: &Station, args: &[&str]) -> (Child, BufReader<ChildStdout>) {
    let mut cmd = Command::new(PROBE);
    cmd.args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    station.configure_command(&mut cmd);
    let mut child = cmd.spawn().expect("spawn incline-ipc-probe");
    let stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
    (child, stdout)
}

/// Closes the probe's stdin (it exits after `publish`) and waits for it.
fn release(child: &mut Child) -> std::process::ExitStatus {
    drop(child.stdin.take());
    child.wait().expect("wait child")
}

fn expect_line(out: &mut BufReader<ChildStdout>, starts: &str) -> String {
    let mut line = String::new();
    out.read_line(&mut line).expect("read child stdout");
    assert!(
        line.starts_with(starts),
        "child said {line:?}, expected {starts:?}"
    );
    line
}

/// After every process of the station has exited: iceoryx2 removed all but
/// the domain segment (kept by design); `cleanup_station` removes that, and
/// then no file of the prefix remains.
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

fn percentile(sorted: &[u64], p: f64) -> u64 {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

#[derive(Default)]
struct Received {
    samples: Vec<RawSample>,
    latency_ns: Vec<u64>,
    end_of_stream: Option<u64>,
    deadline_misses: u64,
    publisher_events: Vec<PublisherEvent>,
}

/// Receives until the end-of-stream marker arrives.
fn receive_until_end(sub: &RawSubscriber, stop: &StopSignal) -> (LoopExit, Received) {
    let mut rx = Received::default();
    let mut lp = EventLoop::new();
    lp.stop_on(stop).watch(
        sub,
        Some(Duration::from_secs(5)),
        |rx: &mut Received, ev| {
            match ev {
                StreamEvent::Sample(s) => {
                    if s.has(raw_flags::END_OF_STREAM) {
                        rx.end_of_stream = Some(s.seq);
                        return Flow::Stop;
                    }
                    rx.latency_ns
                        .push(monotonic_ns().saturating_sub(s.host_recv_ns));
                    rx.samples.push(*s);
                }
                StreamEvent::DeadlineMissed => rx.deadline_misses += 1,
                StreamEvent::Publisher(p) => rx.publisher_events.push(p),
            }
            Flow::Continue
        },
    );
    let exit = lp.run(&mut rx).expect("event loop");
    (exit, rx)
}

fn assert_complete_in_order(rx: &Received, n: u64) {
    assert_eq!(rx.end_of_stream, Some(n), "end-of-stream marker");
    let seqs: Vec<u64> = rx.samples.iter().map(|s| s.seq).collect();
    let lost = n - seqs.len() as u64;
    assert_eq!(lost, 0, "lost {lost} of {n} samples");
    assert!(
        seqs.iter().copied().eq(0..n),
        "samples out of order or duplicated"
    );
    assert!(rx.samples.iter().all(|s| s.acq_send_ns >= s.host_recv_ns));
}

fn report_latency(label: &str, rx: &Received) {
    let mut l = rx.latency_ns.clone();
    l.sort_unstable();
    let us = |ns: u64| ns as f64 / 1000.0;
    let mut stage: Vec<u64> = rx
        .samples
        .iter()
        .map(|s| s.acq_send_ns - s.host_recv_ns)
        .collect();
    stage.sort_unstable();
    println!(
        "{label}: n={} host_recv->received p50={:.1}us p99={:.1}us max={:.1}us \
         (of which host_recv->acq_send p50={:.1}us)",
        l.len(),
        us(percentile(&l, 0.50)),
        us(percentile(&l, 0.99)),
        us(*l.last().expect("samples")),
        us(percentile(&stage, 0.50)),
    );
}

/// A child publishes N samples at a fixed rate with notifications; the
/// parent's WaitSet loop receives all N in order, none lost.
#[test]
fn child_publisher_at_fixed_rate_delivers_every_sample_in_order() {
    const N: u64 = 1000;
    let station = Station::unique_for_test();
    let guard = StationGuard(station.clone());
    let stop = StopSignal::new().expect("stop signal");
    {
        let node = station.create_node("test/parent").expect("node");
        let sub = RawSubscriber::open(&node, "s1").expect("subscriber");
        let (mut child, mut out) = spawn_probe(&station, &["publish", "s1", &N.to_string(), "500"]);
        let dog = Watchdog::start("fixed-rate", Some(child.id()), Some(stop.handle()));
        expect_line(&mut out, "ready");

        let (exit, rx) = receive_until_end(&sub, &stop);
        assert_eq!(exit, LoopExit::Stopped);
        expect_line(&mut out, &format!("sent {N}"));
        assert!(release(&mut child).success());
        dog.finish();

        assert_complete_in_order(&rx, N);
        assert_eq!(rx.deadline_misses, 0);
        report_latency("500 Hz, 1000 samples", &rx);
    }
    assert_no_files(&station);
    drop(guard);
}

/// A burst faster than the parent drains: notifications merge, the
/// subscriber buffer (4096) holds the backlog, nothing is lost.
#[test]
fn burst_is_received_without_loss() {
    const N: u64 = 4000;
    let station = Station::unique_for_test();
    let guard = StationGuard(station.clone());
    let stop = StopSignal::new().expect("stop signal");
    {
        let node = station.create_node("test/parent").expect("node");
        let sub = RawSubscriber::open(&node, "burst").expect("subscriber");
        let (mut child, mut out) =
            spawn_probe(&station, &["publish", "burst", &N.to_string(), "0"]);
        let dog = Watchdog::start("burst", Some(child.id()), Some(stop.handle()));
        expect_line(&mut out, "ready");

        let (exit, rx) = receive_until_end(&sub, &stop);
        assert_eq!(exit, LoopExit::Stopped);
        assert!(release(&mut child).success());
        dog.finish();

        assert_complete_in_order(&rx, N);
        report_latency("burst, 4000 samples", &rx);
    }
    assert_no_files(&station);
    drop(guard);
}

/// `kill -9` of a publisher leaves its resources; cleaning dead nodes
/// removes them, the service can be opened again and a new publisher
/// delivers again; nothing of the station remains afterwards.
#[test]
fn killed_publisher_is_cleaned_up_and_replaced() {
    let station = Station::unique_for_test();
    let guard = StationGuard(station.clone());
    let stop = StopSignal::new().expect("stop signal");
    {
        let node = station.create_node("test/parent").expect("node");
        let sub = RawSubscriber::open(&node, "k1").expect("subscriber");

        let (mut child, mut out) = spawn_probe(&station, &["publish-forever", "k1", "200"]);
        let dog = Watchdog::start("kill -9", Some(child.id()), Some(stop.handle()));
        expect_line(&mut out, "ready");

        // Receive until the stream flows, then kill the publisher.
        let mut got = 0u64;
        let mut lp = EventLoop::new();
        lp.stop_on(&stop)
            .watch(&sub, None, |got: &mut u64, ev| match ev {
                StreamEvent::Sample(_) => {
                    *got += 1;
                    if *got >= 20 {
                        Flow::Stop
                    } else {
                        Flow::Continue
                    }
                }
                _ => Flow::Continue,
            });
        assert_eq!(lp.run(&mut got).expect("loop"), LoopExit::Stopped);
        drop(lp);
        child.kill().expect("SIGKILL");
        assert!(!child.wait().expect("wait").success());

        // The dead node's resources are still there ...
        let before = station_files(&station).expect("files");
        assert!(
            before.iter().any(|p| p.starts_with("/dev/shm")),
            "expected the dead publisher's shared memory: {before:#?}"
        );
        // ... until the dead node is cleaned up.
        let report = cleanup_dead_nodes(&station).expect("cleanup");
        assert_eq!(report.removed, 1, "{report:?}");
        assert!(report.failed.is_empty());
        assert_eq!(
            report.alive.len(),
            1,
            "only the parent is alive: {report:?}"
        );
        assert_eq!(cleanup_dead_nodes(&station).expect("again").removed, 0);

        // The old subscriber hears that its publisher died and drains the rest.
        let drained = sub.drain(|_| {}).expect("drain");
        assert_eq!(drained.publishers_died, 1, "{drained:?}");
        drop(sub);

        // Re-open the service and take a new publisher.
        let sub = RawSubscriber::open(&node, "k1").expect("re-open subscriber");
        let (mut child2, mut out2) = spawn_probe(&station, &["publish", "k1", "100", "1000"]);
        let dog2 = Watchdog::start("replacement", Some(child2.id()), Some(stop.handle()));
        expect_line(&mut out2, "ready");
        let (exit, rx) = receive_until_end(&sub, &stop);
        assert_eq!(exit, LoopExit::Stopped);
        assert!(release(&mut child2).success());
        dog2.finish();
        dog.finish();
        assert_complete_in_order(&rx, 100);
    }
    assert_no_files(&station);
    drop(guard);
}

/// The supervisor's path: a child crashed (SIGKILL) after every other
/// process of the station had gone; `cleanup_station` removes what it left.
/// (Had another node still been alive, its drop would have cleaned the dead
/// node already: iceoryx2's `cleanup_dead_nodes_on_destruction`.)
#[test]
fn cleanup_station_after_a_crash_leaves_nothing() {
    let station = Station::unique_for_test();
    let guard = StationGuard(station.clone());
    let stop = StopSignal::new().expect("stop signal");
    let (mut child, mut out) = spawn_probe(&station, &["publish-forever", "c1", "200"]);
    let dog = Watchdog::start("crash", Some(child.id()), Some(stop.handle()));
    expect_line(&mut out, "ready");
    {
        let node = station.create_node("test/parent").expect("node");
        let sub = RawSubscriber::open(&node, "c1").expect("subscriber");
        let mut got = 0u64;
        let mut lp = EventLoop::new();
        lp.stop_on(&stop).watch(&sub, None, |got: &mut u64, ev| {
            if let StreamEvent::Sample(_) = ev {
                *got += 1;
            }
            if *got >= 5 {
                Flow::Stop
            } else {
                Flow::Continue
            }
        });
        assert_eq!(lp.run(&mut got).expect("loop"), LoopExit::Stopped);
    }
    // Only the child is left in the station; now it crashes.
    child.kill().expect("SIGKILL");
    let _ = child.wait();
    dog.finish();

    let left = station_files(&station).expect("files");
    assert!(
        left.iter()
            .any(|p| p.starts_with("/dev/shm") && !is_domain_segment(p)),
        "the crashed child's shared memory should still be there: {left:#?}"
    );
    let report = cleanup_station(&station).expect("cleanup station");
    assert_eq!(report.dead_nodes_removed, 1, "{report:?}");
    assert!(report.domain_segment_removed);
    assert!(
        report.files_removed.is_empty() && report.services_removed.is_empty(),
        "iceoryx2's dead-node cleanup missed something: {report:?}"
    );
    let left = station_files(&station).expect("files");
    assert!(left.is_empty(), "{left:#?}");
    drop(guard);
}

/// Two stations with the same sensor key do not see each other's services,
/// samples or files.
#[test]
fn two_stations_do_not_see_each_other() {
    const N: u64 = 200;
    let a = Station::unique_for_test();
    let b = Station::unique_for_test();
    assert_ne!(a.prefix(), b.prefix());
    let guard_a = StationGuard(a.clone());
    let guard_b = StationGuard(b.clone());
    let stop = StopSignal::new().expect("stop signal");
    {
        let node_a = a.create_node("test/a").expect("node a");
        let node_b = b.create_node("test/b").expect("node b");
        let sub_a = RawSubscriber::open(&node_a, "same").expect("sub a");
        let sub_b = RawSubscriber::open(&node_b, "same").expect("sub b");

        let (mut child, mut out) = spawn_probe(&a, &["publish", "same", &N.to_string(), "1000"]);
        let dog = Watchdog::start("isolation", Some(child.id()), Some(stop.handle()));
        expect_line(&mut out, "ready");

        struct Both {
            a: Received,
            b_samples: u64,
        }
        let mut both = Both {
            a: Received::default(),
            b_samples: 0,
        };
        let mut lp = EventLoop::new();
        lp.stop_on(&stop)
            .watch(&sub_a, None, |st: &mut Both, ev| {
                if let StreamEvent::Sample(s) = ev {
                    if s.has(raw_flags::END_OF_STREAM) {
                        st.a.end_of_stream = Some(s.seq);
                        return Flow::Stop;
                    }
                    st.a.samples.push(*s);
                }
                Flow::Continue
            })
            .watch(
                &sub_b,
                Some(Duration::from_millis(50)),
                |st: &mut Both, ev| {
                    match ev {
                        StreamEvent::Sample(_) => st.b_samples += 1,
                        StreamEvent::DeadlineMissed => st.a.deadline_misses += 1,
                        StreamEvent::Publisher(_) => st.b_samples += 1_000_000,
                    }
                    Flow::Continue
                },
            );
        assert_eq!(lp.run(&mut both).expect("loop"), LoopExit::Stopped);
        drop(lp);
        assert!(release(&mut child).success());
        dog.finish();

        assert_complete_in_order(&both.a, N);
        assert_eq!(both.b_samples, 0, "station b saw station a's stream");
        assert!(
            both.a.deadline_misses >= 1,
            "silent station b never missed its deadline"
        );

        // Files are per prefix: b's files are not a's.
        let fa = station_files(&a).expect("a files");
        let fb = station_files(&b).expect("b files");
        assert!(!fa.is_empty() && !fb.is_empty());
        assert!(fa.iter().all(|p| !fb.contains(p)));
    }
    assert_no_files(&a);
    assert_no_files(&b);
    drop(guard_a);
    drop(guard_b);
}

/// SIGTERM ends the child's event loop (iceoryx2's termination request): it
/// exits cleanly and removes its own resources.
#[test]
fn sigterm_stops_a_publisher_cleanly() {
    let station = Station::unique_for_test();
    let guard = StationGuard(station.clone());
    let stop = StopSignal::new().expect("stop signal");
    {
        let node = station.create_node("test/parent").expect("node");
        let sub = RawSubscriber::open(&node, "t1").expect("subscriber");
        let (mut child, mut out) = spawn_probe(&station, &["publish-forever", "t1", "200"]);
        let dog = Watchdog::start("sigterm", Some(child.id()), Some(stop.handle()));
        expect_line(&mut out, "ready");

        let mut got = 0u64;
        let mut lp = EventLoop::new();
        lp.stop_on(&stop).watch(&sub, None, |got: &mut u64, ev| {
            if let StreamEvent::Sample(_) = ev {
                *got += 1;
                if *got >= 10 {
                    return Flow::Stop;
                }
            }
            Flow::Continue
        });
        assert_eq!(lp.run(&mut got).expect("loop"), LoopExit::Stopped);
        drop(lp);

        kill(child.id(), libc::SIGTERM);
        expect_line(&mut out, "sent ");
        let status = child.wait().expect("wait");
        assert!(status.success(), "child exit {status:?}");
        dog.finish();

        let report = cleanup_dead_nodes(&station).expect("cleanup");
        assert_eq!(report.removed, 0, "a clean exit leaves no dead node");
        let drained = sub.drain(|_| {}).expect("drain");
        assert_eq!(drained.publishers_died, 0);
    }
    assert_no_files(&station);
    drop(guard);
}
