//! The publisher's `/metrics` endpoint with the real processes and a real
//! Prometheus tool: `incline acquire` replays a simulated recording at 5x
//! real time into `incline worker`, `incline-publisher --metrics` records
//! it and serves metrics; the test scrapes over HTTP while the pipeline
//! runs, checks the counts, and lints the exposition with `promtool check
//! metrics` (Debian package `prometheus`; skipped when `promtool` is not on
//! PATH).
//!
//! Ordering (why it is robust): the publisher records a second segment,
//! `spare`, that has no worker and so never ends; the publisher therefore
//! stays up after `trunk`'s end of stream instead of exiting with its data.
//! The test scrapes until `incline_samples_total{sensor="s1"}` reaches the
//! recording's sample count (or a deadline), checks that last scrape, then
//! stops the publisher with SIGTERM (exit 0). No timing is asserted.

use std::io::{Read, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use incline_ipc::Station;
use incline_sim::{write_trial, SimConfig};

mod common;
use common::processes::{Children, StationGuard, TempDir, ACQUIRE, TIMEOUT, WORKER};

/// `GET /metrics` (HTTP/1.0); the body, or `None` while nothing listens.
fn scrape(addr: &str) -> Option<String> {
    let mut c = std::net::TcpStream::connect(addr).ok()?;
    c.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    c.write_all(b"GET /metrics HTTP/1.0\r\nHost: incline\r\n\r\n")
        .ok()?;
    let mut resp = String::new();
    c.read_to_string(&mut resp).ok()?;
    let (head, body) = resp.split_once("\r\n\r\n")?;
    assert!(
        head.starts_with("HTTP/1.") && head.contains(" 200 "),
        "{head}"
    );
    Some(body.to_string())
}

/// The value of the sample line `name_and_labels` (exactly as exposed).
fn value(text: &str, name_and_labels: &str) -> Option<f64> {
    text.lines().find_map(|l| {
        let rest = l.strip_prefix(name_and_labels)?;
        rest.strip_prefix(' ')?.trim().parse().ok()
    })
}

/// `promtool check metrics` on `text`: (exit code, stdout + stderr).
fn promtool_check(text: &str) -> (Option<i32>, String) {
    let mut child = Command::new("promtool")
        .args(["check", "metrics"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn promtool");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(text.as_bytes())
        .expect("write to promtool");
    let out = child.wait_with_output().expect("promtool");
    let mut msg = String::from_utf8_lossy(&out.stdout).into_owned();
    msg.push_str(&String::from_utf8_lossy(&out.stderr));
    (out.status.code(), msg)
}

#[test]
fn publisher_serves_metrics_that_promtool_accepts() {
    if Command::new("promtool")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_err()
    {
        println!("skipping: promtool not found");
        return;
    }
    let tmp = TempDir::new("metrics");
    let cfg = SimConfig {
        dur: 5.0,
        ..SimConfig::default()
    };
    write_trial(&cfg, &tmp.0, "trunk").expect("simulate");
    let recording = tmp.0.join("trunk.csv");
    let n = incline_devices::csv::decode(&std::fs::read(&recording).expect("read"))
        .expect("decode")
        .0
        .len();
    let out_dir = tmp.0.join("out");
    let status_file = tmp.0.join("status.json");
    std::fs::write(
        &status_file,
        r#"{"restarts": {"worker/trunk": 2, "acquire/s1": 0}}"#,
    )
    .expect("status file");
    // A free port: bound and released (nothing else on this host races
    // for ephemeral ports in the instant between).
    let addr = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        l.local_addr().expect("addr").to_string()
    };
    let rate = cfg.fs.to_string();

    let station = Station::unique_for_test();
    let guard = StationGuard(station.clone());
    let mut kids = Children(Vec::new());
    let deadline = Instant::now() + TIMEOUT;
    let publisher = kids.spawn_publisher(
        &station,
        "trunk",
        &[
            "--dir",
            out_dir.to_str().expect("utf8"),
            "--segment",
            "trunk",
            "--segment",
            "spare",
            "--sensor-of",
            "trunk=s1",
            "--metrics",
            &addr,
            "--status-file",
            status_file.to_str().expect("utf8"),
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
        ],
    );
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
            "5",
            "--ack-segment",
            "trunk",
        ],
    );

    // Scrape while the pipeline runs, until every sample is counted.
    let samples = "incline_samples_total{sensor=\"s1\"}";
    let mut scrapes = 0;
    let mut partial = 0;
    let text = loop {
        assert!(
            kids.running(publisher),
            "the publisher exited before the data was in"
        );
        if let Some(text) = scrape(&addr) {
            scrapes += 1;
            match value(&text, samples) {
                Some(v) if v as usize >= n => break text,
                Some(_) => partial += 1,
                None => {}
            }
        }
        if Instant::now() >= deadline {
            kids.kill_all();
            panic!("the publisher never counted {n} samples");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    println!("{scrapes} scrapes, {partial} while samples were arriving");

    let (code, lint) = promtool_check(&text);
    assert_eq!(code, Some(0), "promtool check metrics: {lint}\n{text}");
    assert!(
        lint.trim().is_empty(),
        "promtool check metrics: {lint}\n{text}"
    );

    let nf = n as f64;
    assert_eq!(value(&text, samples), Some(nf), "{text}");
    for stage in ["device_to_worker", "worker_to_publisher", "end_to_end"] {
        let count = format!("incline_latency_seconds_count{{segment=\"trunk\",stage=\"{stage}\"}}");
        assert_eq!(value(&text, &count), Some(nf), "{count}\n{text}");
        let inf = format!(
            "incline_latency_seconds_bucket{{segment=\"trunk\",stage=\"{stage}\",le=\"+Inf\"}}"
        );
        assert_eq!(value(&text, &inf), Some(nf), "{inf}\n{text}");
    }
    assert_eq!(
        value(
            &text,
            "incline_process_restarts_total{process=\"worker/trunk\"}"
        ),
        Some(2.0),
        "{text}"
    );
    // A paced replay is lossless and the simulation has no gaps.
    for m in ["incline_gaps_total", "incline_dropped_samples_total"] {
        let v = value(&text, &format!("{m}{{sensor=\"s1\"}}")).unwrap_or(0.0);
        assert_eq!(v, 0.0, "{m}\n{text}");
    }
    // The segment without a worker has no samples, under its own name: its
    // series exist from the start at 0 (so rates and alerts see them).
    assert_eq!(
        value(&text, "incline_samples_total{sensor=\"spare\"}"),
        Some(0.0),
        "{text}"
    );

    // The supervisor's count grows: the next scrape follows it.
    std::fs::write(&status_file, r#"{"restarts": {"worker/trunk": 3}}"#).expect("status file");
    let text = scrape(&addr).expect("scrape");
    assert_eq!(
        value(
            &text,
            "incline_process_restarts_total{process=\"worker/trunk\"}"
        ),
        Some(3.0),
        "{text}"
    );

    let status = kids.wait(acquire, deadline);
    assert!(status.success(), "acquire: {status:?}");
    kids.signal(publisher, libc::SIGTERM);
    let status = kids.wait(publisher, deadline);
    assert!(status.success(), "publisher: {status:?}");
    kids.signal(worker, libc::SIGTERM);
    let status = kids.wait(worker, deadline);
    assert!(status.success(), "worker: {status:?}");

    let rows = std::fs::read_to_string(out_dir.join("trunk.csv"))
        .expect("recording")
        .lines()
        .count();
    assert_eq!(rows, n + 1, "header + one row per sample");
    drop(kids);
    drop(guard);
}
