//! The station under faults, with real processes over real shared memory:
//! `incline run` started as a user would, processes killed with SIGKILL,
//! the supervisor stopped with SIGTERM. Every test has a watchdog; none
//! asserts a maximum run time.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

mod common;
use common::*;

#[test]
fn example_station_file_runs_and_sigterm_leaves_nothing_behind() {
    let d = tmp("example");
    for (seg, s) in [
        ("trunk", incline_sim::Segment::Trunk),
        ("pelvis", incline_sim::Segment::Pelvis),
        ("thigh", incline_sim::Segment::Thigh),
    ] {
        simulate(&d, s, seg, 60.0, [0.0; 3]);
    }
    let port = free_port();
    let name = unique("example");
    let example =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../station.toml"))
            .unwrap();
    let text = example
        .replace("name = \"lab-1\"", &format!("name = \"{name}\""))
        .replace("127.0.0.1:9464", &format!("127.0.0.1:{port}"));
    assert_ne!(text, example);
    std::fs::write(d.join("station.toml"), text).unwrap();
    let mut r = Running::start(
        &d.join("station.toml"),
        &d.join("incline-state"),
        Duration::from_secs(60),
    );
    r.wait_for("all seven processes", |r| {
        r.status()["pids"].as_object().map(|m| m.len()) == Some(7)
    });
    let rec = d.join("incline-state/recordings");
    r.wait_for("rows in every recording", |_| {
        ["trunk", "pelvis", "thigh"]
            .iter()
            .all(|s| daily_rows(&rec, s).len() > 100)
    });
    let m = scrape(port);
    assert!(
        m.contains("incline_samples_total{sensor=\"trunk-ax3\"}"),
        "{m}"
    );
    assert!(
        m.contains("incline_latency_seconds_bucket{segment=\"pelvis\",stage=\"end_to_end\""),
        "{m}"
    );
    // The example calibrates the thigh's device.
    assert!(
        m.contains(
            "incline_calibration_windows{device=\"thigh-unit-1\",kind=\"closed\",segment=\"thigh\"}"
        ),
        "{m}"
    );
    assert!(d
        .join("incline-state/calibration/thigh-unit-1.json")
        .exists());
    let pids: Vec<u32> = r.status()["pids"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap() as u32)
        .collect();
    let status = r.stop();
    assert!(status.success(), "incline run exited {status}");
    for p in pids {
        assert!(!alive(p), "process {p} survived the stop");
    }
    let station = incline_ipc::Station::new(&name).unwrap();
    assert_eq!(
        incline_ipc::station_files(&station).unwrap(),
        Vec::<PathBuf>::new()
    );
    // The publisher's report of its run: every row it recorded, timed.
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(d.join("incline-state/latency.json")).unwrap(),
    )
    .unwrap();
    let mut total = 0;
    for s in ["trunk", "pelvis", "thigh"] {
        let rws = daily_rows(&rec, s);
        assert!(
            rws.windows(2).all(|w| w[1][0] > w[0][0]),
            "{s}: time not increasing"
        );
        assert_eq!(
            report["segments"][s]["rows"].as_u64(),
            Some(rws.len() as u64),
            "{report}"
        );
        total += rws.len() as u64;
    }
    for stage in ["device_to_worker", "worker_to_publisher", "end_to_end"] {
        let st = &report["stages"][stage];
        assert_eq!(st["samples"].as_u64(), Some(total), "{report}");
        let q = |k: &str| st[k].as_f64().unwrap();
        assert!(q("p50_us") > 0.0, "{report}");
        assert!(q("p50_us") <= q("p99_us") && q("p99_us") <= q("p999_us"));
        assert!(q("p999_us") <= q("max_us"), "{report}");
    }
}

#[test]
fn bad_station_files_name_the_key() {
    let d = tmp("bad");
    simulate(&d, incline_sim::Segment::Trunk, "a", 5.0, [0.0; 3]);
    let good = "[station]\nname = \"ok\"\nstate_dir = \"s\"\nmetrics = \"off\"\n\n[[sensor]]\nname = \"dev\"\nkind = \"file\"\npath = \"input/a.csv\"\n\n[[segment]]\nname = \"trunk\"\nsensor = \"dev\"\n";
    std::fs::write(d.join("cal.toml"), "window_s = -1\n").unwrap();
    let cases: [(&str, &str, &str); 11] = [
        ("name = \"ok\"", "name = \"Lab 1\"", "station.name"),
        ("kind = \"file\"", "kind = \"usb\"", "sensor[0].kind"),
        ("sensor = \"dev\"", "sensor = \"nope\"", "segment[0].sensor"),
        (
            "path = \"input/a.csv\"",
            "path = \"input/missing.csv\"",
            "sensor[0].path",
        ),
        (
            "metrics = \"off\"",
            "metrics = \"localhost\"",
            "station.metrics",
        ),
        (
            "state_dir = \"s\"",
            "state_dir = \"s\"\ncolour = \"blue\"",
            "colour",
        ),
        (
            "kind = \"file\"",
            "kind = \"file\"\nspeed = \"fast\"",
            "sensor[0].speed",
        ),
        (
            "metrics = \"off\"\n",
            "metrics = \"off\"\n[restart]\nhang_timeout_s = 0.2\n",
            "restart.hang_timeout_s",
        ),
        (
            "kind = \"file\"",
            "kind = \"file\"\ndevice_id = \"AX3-1\"",
            "sensor[0].device_id",
        ),
        (
            "kind = \"file\"",
            "kind = \"file\"\ncalibrate = true\ncalibration = \"cal.toml\"",
            "calibration.window_s",
        ),
        (
            "kind = \"file\"",
            "kind = \"file\"\ncalibrate = true\ndevice_id = \"\"",
            "sensor[0].device_id",
        ),
    ];
    for (from, to, key) in cases {
        let text = good.replace(from, to);
        std::fs::write(d.join("bad.toml"), &text).unwrap();
        let o = bin().arg("run").arg(d.join("bad.toml")).output().unwrap();
        assert_eq!(o.status.code(), Some(1), "{text}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(key), "expected the key {key} in: {err}");
    }
}

/// A worker SIGKILLed mid-replay (paced) is restarted, resumes from its
/// checkpoint and gets the samples after it again from the acquisition:
/// the recording is `incline estimate`'s, byte for byte, no gap.
#[test]
fn killed_worker_is_resumed_with_the_samples_after_its_checkpoint() {
    let d = tmp("worker-rewind");
    simulate(
        &d,
        incline_sim::Segment::Pelvis,
        "p",
        300.0,
        [0.3, -0.2, 0.4],
    );
    let input = d.join("input/p.csv");
    let o = bin()
        .arg("estimate")
        .arg(&input)
        .arg("-o")
        .arg(d.join("offline.csv"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let expected = std::fs::read_to_string(d.join("offline.csv")).unwrap();
    let port = free_port();
    let st = write_station(&d, &unique("wrewind"), port, &[("pelvis", "p")], "20");
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    let rec = d.join("state/recordings/pelvis.csv");
    // Past the first checkpoint (every 60 s of data), well before the next.
    r.wait_rows_past(&rec, 90.0);
    r.kill_and_await_restart("worker/pelvis");
    r.wait_rows_past(&rec, 299.98);
    let m = scrape(port);
    let status = r.stop();
    assert!(status.success());
    assert_same_rows(
        &std::fs::read_to_string(&rec).unwrap(),
        &expected,
        "incline estimate after the worker's restart",
    );
    assert_eq!(
        metric(&m, "incline_gaps_total{sensor=\"pelvis-dev\"}"),
        0.0,
        "{m}"
    );
    assert!(
        !d.join("state/recordings/pelvis.gaps.csv").exists() || {
            let g = std::fs::read_to_string(d.join("state/recordings/pelvis.gaps.csv")).unwrap();
            g.lines().count() <= 1
        }
    );
}

/// Without samples kept for it (`rewind_samples = 0`), a restarted worker
/// resumes its offset from the checkpoint across the gap.
#[test]
fn killed_worker_is_restarted_and_resumes_its_offset() {
    let d = tmp("worker");
    simulate(
        &d,
        incline_sim::Segment::Pelvis,
        "p",
        400.0,
        [0.3, -0.2, 0.4],
    );
    let port = free_port();
    let st = write_station(&d, &unique("worker"), port, &[("pelvis", "p")], "20");
    set_rewind_samples(&st, 0);
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    let rec = d.join("state/recordings/pelvis.csv");
    // Past the first checkpoints (every 60 s of data).
    r.wait_rows_past(&rec, 200.0);
    let before = rows(&rec);
    let last = before.last().unwrap().clone();
    r.kill_and_await_restart("worker/pelvis");
    // Scraped while the stream still runs (the publisher ends with it).
    r.wait_rows_past(&rec, 300.0);
    let m = scrape(port);
    r.wait_rows_past(&rec, 399.98);
    let after = rows(&rec);
    let status = r.stop();
    assert!(status.success());
    let gaps = metric(&m, "incline_gaps_total{sensor=\"pelvis-dev\"}");
    assert!(gaps >= 1.0, "the restart is not counted as a gap:\n{m}");
    assert_eq!(
        metric(
            &m,
            "incline_process_restarts_total{process=\"worker/pelvis\"}"
        ),
        1.0,
        "{m}"
    );
    // The first estimates after the restart carry the checkpoint's
    // calibration, not the prior (sd 0.5, offset 0).
    let first_after = after.iter().find(|x| x[0] > last[0] + 0.5).unwrap();
    // (x, vertical while standing, was learnt before the kill.)
    assert!(
        first_after[8] < 0.1 && last[8] < 0.1,
        "sd reset to the prior: {last:?} -> {first_after:?}"
    );
    for k in 0..3 {
        assert!(first_after[8 + k] <= 0.5, "{first_after:?}");
        assert!(
            (first_after[5 + k] - last[5 + k]).abs() < 0.15,
            "offset jumped: {last:?} -> {first_after:?}"
        );
    }
    assert!(
        after.windows(2).all(|w| w[1][0] > w[0][0]),
        "time not increasing"
    );
}

#[test]
fn killed_publisher_is_restarted_and_the_recording_continues() {
    let d = tmp("publisher");
    simulate(&d, incline_sim::Segment::Trunk, "t", 200.0, [0.0; 3]);
    let port = free_port();
    let st = write_station(&d, &unique("publisher"), port, &[("trunk", "t")], "20");
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    let rec = d.join("state/recordings/trunk.csv");
    r.wait_rows_past(&rec, 50.0);
    r.kill_and_await_restart("publisher");
    r.wait_rows_past(&rec, 199.98);
    let status = r.stop();
    assert!(status.success());
    let text = std::fs::read_to_string(&rec).unwrap();
    assert_eq!(text.matches("t,incl_deg").count(), 1, "a second header");
    assert!(text.ends_with('\n'));
    let all = rows(&rec);
    assert!(
        all.windows(2).all(|w| w[1][0] > w[0][0]),
        "time not increasing"
    );
    assert!(all.len() > 15_000, "{} rows", all.len());
}

#[test]
fn deploy_alert_rules_pass_promtool() {
    if Command::new("promtool").arg("--version").output().is_err() {
        eprintln!("skipping: promtool not found");
        return;
    }
    let deploy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy");
    let o = Command::new("promtool")
        .arg("check")
        .arg("rules")
        .arg(deploy.join("incline-alerts.yml"))
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let o = Command::new("promtool")
        .arg("check")
        .arg("config")
        .arg(deploy.join("prometheus.yml"))
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Sets `[restart] hang_timeout_s` in a station file made by `write_station`.
fn with_hang_timeout(st: &Path, secs: f64) {
    let t = std::fs::read_to_string(st).unwrap();
    let t = t.replace(
        "backoff_initial_s = 0.1\n",
        &format!("backoff_initial_s = 0.1\nhang_timeout_s = {secs}\n"),
    );
    assert!(t.contains("hang_timeout_s"));
    std::fs::write(st, t).unwrap();
}

/// `incline run` to its end: (exit code, stderr), behind a watchdog.
fn run_to_end(st: &Path, limit: Duration) -> (Option<i32>, String) {
    let mut c = bin()
        .arg("run")
        .arg(st)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    loop {
        if let Some(s) = c.try_wait().unwrap() {
            let mut err = String::new();
            use std::io::Read;
            c.stderr.take().unwrap().read_to_string(&mut err).unwrap();
            return (s.code(), err);
        }
        if t0.elapsed() > limit {
            let _ = c.kill();
            panic!("watchdog: incline run did not end within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn last_line(s: &str) -> &str {
    s.lines().rfind(|l| !l.trim().is_empty()).unwrap_or("")
}

#[test]
fn a_second_station_of_the_same_name_or_state_dir_is_refused() {
    let d = tmp("twice");
    simulate(&d, incline_sim::Segment::Trunk, "t", 300.0, [0.0; 3]);
    let name = unique("twice");
    let st = write_station(&d, &name, free_port(), &[("trunk", "t")], "5");
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    r.wait_for("the station's processes", |r| r.pids().len() == 3);
    let first = r.pids();
    let holder = r.supervisor_pid().to_string();
    // Same name, another state folder and port: the shared memory is taken.
    let other = d.join("other");
    std::fs::create_dir_all(other.join("input")).unwrap();
    std::fs::copy(d.join("input/t.csv"), other.join("input/t.csv")).unwrap();
    let st2 = write_station(&other, &name, free_port(), &[("trunk", "t")], "5");
    let (code, err) = run_to_end(&st2, Duration::from_secs(60));
    assert_eq!(code, Some(1), "{err}");
    let last = last_line(&err);
    assert!(
        last.contains("already in use by another station") && last.contains(&holder),
        "{err}"
    );
    assert!(last.contains(&format!("{name:?}")), "{err}");
    // Another name, the same state folder: refused too.
    let t = std::fs::read_to_string(&st).unwrap().replace(
        &format!("name = \"{name}\""),
        &format!("name = \"{name}-b\""),
    );
    let st3 = d.join("same-state.toml");
    std::fs::write(&st3, t).unwrap();
    let (code, err) = run_to_end(&st3, Duration::from_secs(60));
    assert_eq!(code, Some(1), "{err}");
    assert!(
        last_line(&err).contains("state_dir") && last_line(&err).contains(&holder),
        "{err}"
    );
    // The first station did not notice.
    assert_eq!(r.pids(), first);
    assert!(!other.join("state/recordings/trunk.csv").exists());
    let status = r.stop();
    assert!(status.success());
    let rec = rows(&d.join("state/recordings/trunk.csv"));
    assert!(
        rec.windows(2).all(|w| w[1][0] > w[0][0]),
        "time not increasing"
    );
}

#[test]
fn a_killed_supervisor_takes_its_children_and_the_next_one_cleans_up() {
    let d = tmp("orphans");
    simulate(&d, incline_sim::Segment::Trunk, "t", 600.0, [0.0; 3]);
    simulate(&d, incline_sim::Segment::Pelvis, "p", 600.0, [0.0; 3]);
    let name = unique("orphans");
    let st = write_station(
        &d,
        &name,
        free_port(),
        &[("trunk", "t"), ("pelvis", "p")],
        "5",
    );
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    r.wait_for("the station's processes", |r| r.pids().len() == 5);
    let rec = d.join("state/recordings/trunk.csv");
    r.wait_for("rows", |_| rows(&rec).len() > 200);
    let children = r.pids();
    let killed = r.kill_supervisor();
    assert!(!killed.success());
    let t0 = std::time::Instant::now();
    while children.iter().any(|&p| alive(p)) {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "watchdog: children of the killed supervisor still running: {:?}",
            children.iter().filter(|&&p| alive(p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    eprintln!(
        "children gone {:.3} s after the supervisor's SIGKILL",
        t0.elapsed().as_secs_f64()
    );

    // Again, with a worker stopped (SIGSTOP): its parent-death SIGTERM waits
    // until it runs again, so it outlives the supervisor; the next one
    // finds it (recorded in status.json, same start time) and kills it.
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    r.wait_for("the station's processes again", |r| {
        r.pids().len() == 5 && r.pids().iter().all(|p| !children.contains(p))
    });
    let before = rows(&rec).len();
    r.wait_for("rows after the restart", |_| {
        rows(&rec).len() > before + 100
    });
    let stuck = r.pid("worker/trunk").unwrap();
    let children = r.pids();
    signal(stuck, "STOP");
    r.kill_supervisor();
    let t0 = std::time::Instant::now();
    while children.iter().any(|&p| p != stuck && alive(p)) {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "watchdog: children still running"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(alive(stuck), "the stopped worker should still be there");
    let station = incline_ipc::Station::new(&name).unwrap();
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    r.wait_for("a new station", |r| {
        r.pids().len() == 5 && !r.pids().contains(&stuck)
    });
    let t0 = std::time::Instant::now();
    while alive(stuck) {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "watchdog: the stale worker was not stopped"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let before = rows(&rec).len();
    r.wait_for("rows from the new station", |_| {
        rows(&rec).len() > before + 100
    });
    let status = r.stop();
    assert!(status.success(), "{status}");
    assert_eq!(
        incline_ipc::station_files(&station).unwrap(),
        Vec::<PathBuf>::new()
    );
    let all = rows(&rec);
    assert!(
        all.windows(2).all(|w| w[1][0] > w[0][0]),
        "time not increasing"
    );
}

#[test]
fn hung_worker_and_publisher_are_killed_and_restarted() {
    let d = tmp("hang");
    simulate(&d, incline_sim::Segment::Trunk, "t", 1200.0, [0.0; 3]);
    let port = free_port();
    let st = write_station(&d, &unique("hang"), port, &[("trunk", "t")], "5");
    with_hang_timeout(&st, 2.0);
    let log = d.join("run.log");
    let mut r = Running::start_logged(&st, &d.join("state"), Duration::from_secs(180), &log);
    let rec = d.join("state/recordings/trunk.csv");
    r.wait_for("rows", |_| rows(&rec).len() > 100);
    for process in ["worker/trunk", "publisher"] {
        let pid = r.pid(process).unwrap();
        signal(pid, "STOP");
        let t0 = std::time::Instant::now();
        r.wait_for("the hang's restart", |r| {
            r.status()["hangs"][process].as_u64() == Some(1)
                && r.pid(process).is_some_and(|p| p != pid)
        });
        eprintln!(
            "{process}: SIGSTOP to a new process in {:.2} s (hang_timeout_s 2, backoff 0.1)",
            t0.elapsed().as_secs_f64()
        );
        assert!(!alive(pid), "the hung {process} was not killed");
        let before = rows(&rec).len();
        r.wait_for("rows again", |_| rows(&rec).len() > before + 50);
    }
    // Nobody else was taken for hung: the worker waited on the stopped
    // publisher (backpressure) and the acquisition paced itself.
    let s = r.status();
    assert_eq!(s["hangs"]["worker/trunk"].as_u64(), Some(1), "{s}");
    assert_eq!(s["hangs"]["acquire/trunk-dev"].as_u64(), Some(0), "{s}");
    assert_eq!(s["processes"]["publisher"]["state"], "running", "{s}");
    let mut m = String::new();
    r.wait_for("/metrics of the new publisher", |_| {
        m = http_get(port, "/metrics").unwrap_or_default();
        metric(&m, "incline_hangs_total{process=\"publisher\"}") == 1.0
    });
    assert_eq!(
        metric(&m, "incline_hangs_total{process=\"worker/trunk\"}"),
        1.0,
        "{m}"
    );
    let status = r.stop();
    assert!(status.success());
    let text = std::fs::read_to_string(&log).unwrap();
    let why = text
        .lines()
        .find(|l| l.contains("no heartbeat") && l.contains("process=worker/trunk"))
        .unwrap_or_else(|| panic!("no log line for the hung worker:\n{text}"));
    assert!(
        why.contains("role=\"worker\"") && why.contains("silence_s=") && why.contains("pid="),
        "{why}"
    );
    let all = rows(&rec);
    assert!(
        all.windows(2).all(|w| w[1][0] > w[0][0]),
        "time not increasing"
    );
}

#[test]
fn a_worker_killed_before_its_first_checkpoint_flags_the_row_after_the_gap() {
    let d = tmp("cold");
    simulate(&d, incline_sim::Segment::Pelvis, "p", 120.0, [0.0; 3]);
    let st = write_station(&d, &unique("cold"), free_port(), &[("pelvis", "p")], "5");
    // Nothing kept to send again: the restart is a gap.
    set_rewind_samples(&st, 0);
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    let rec = d.join("state/recordings/pelvis.csv");
    r.wait_rows_past(&rec, 10.0);
    // Checkpoints come every 60 s of data: none yet.
    assert!(!d.join("state/checkpoints/pelvis.json").exists());
    r.kill_and_await_restart("worker/pelvis");
    r.wait_rows_past(&rec, 119.0);
    // The acquisition finished: it is listed as done, without a pid.
    r.wait_for("the acquisition's end", |r| {
        r.status()["processes"]["acquire/pelvis-dev"]["state"] == "done"
    });
    let s = r.status();
    assert!(s["pids"].get("acquire/pelvis-dev").is_none(), "{s}");
    assert!(
        s["processes"]["acquire/pelvis-dev"].get("pid").is_none(),
        "{s}"
    );
    let status = r.stop();
    assert!(status.success());
    let all = rows(&rec);
    assert!(
        all.windows(2).all(|w| w[1][0] > w[0][0]),
        "time not increasing"
    );
    let after = all
        .windows(2)
        .position(|w| w[1][0] - w[0][0] > 0.05)
        .map(|i| i + 1)
        .expect("no gap in the recording");
    let flags = all[after][16] as u32;
    assert_eq!(
        flags & 4,
        4,
        "the first row after the gap is not flagged: {:?}",
        all[after]
    );
    // One flagged row for one gap: the filter's own flags elsewhere.
    let flagged = all.iter().filter(|x| (x[16] as u32) & 4 != 0).count();
    assert_eq!(flagged, 1, "rows flagged as after a gap");
}

/// A read-only tmpfs mounted for a test (root only), unmounted on drop.
struct ReadOnlyMount(PathBuf);

impl ReadOnlyMount {
    fn new(at: &Path) -> Option<Self> {
        std::fs::create_dir_all(at).unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "ro,size=64k", "tmpfs"])
            .arg(at)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        ok.then(|| Self(at.to_path_buf()))
    }
}

impl Drop for ReadOnlyMount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_publisher_that_cannot_start_stops_the_station_with_its_cause() {
    let d = tmp("nostart");
    simulate(&d, incline_sim::Segment::Trunk, "t", 30.0, [0.0; 3]);
    // The metrics port is taken.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let name = unique("nostart");
    let st = write_station(&d, &name, port, &[("trunk", "t")], "max");
    let (code, err) = run_to_end(&st, Duration::from_secs(60));
    assert_eq!(code, Some(1), "{err}");
    assert!(
        last_line(&err).contains("Address already in use")
            && last_line(&err).contains("station.metrics"),
        "{err}"
    );
    drop(taken);
    // The publisher itself fails before it listens (its recording is a
    // folder): its own error ends the start at once.
    std::fs::create_dir_all(d.join("state/recordings/trunk.csv")).unwrap();
    let text = std::fs::read_to_string(&st).unwrap().replace(
        &format!("127.0.0.1:{port}"),
        &format!("127.0.0.1:{}", free_port()),
    );
    std::fs::write(&st, &text).unwrap();
    let (code, err) = run_to_end(&st, Duration::from_secs(60));
    assert_eq!(code, Some(2), "{err}");
    let last = last_line(&err);
    assert!(
        last.contains("publisher could not start") && last.contains("trunk.csv"),
        "{err}"
    );
    assert!(!err.contains("did not subscribe"), "{err}");
    // A failed start leaves nothing in shared memory (the supervisor's own
    // node went before the clean-up; it used to leave the station's
    // management file).
    let station = incline_ipc::Station::new(&name).unwrap();
    assert_eq!(
        incline_ipc::station_files(&station).unwrap(),
        Vec::<PathBuf>::new()
    );
    std::fs::remove_dir(d.join("state/recordings/trunk.csv")).unwrap();
    // A read-only record_dir.
    let ro = d.join("ro");
    let Some(_mount) = ReadOnlyMount::new(&ro) else {
        eprintln!("skipping the read-only part: cannot mount a read-only tmpfs here");
        return;
    };
    let text = std::fs::read_to_string(&st)
        .unwrap()
        .replace(
            &format!("127.0.0.1:{port}"),
            &format!("127.0.0.1:{}", free_port()),
        )
        .replace(
            "state_dir = \"state\"",
            "state_dir = \"state\"\nrecord_dir = \"ro\"",
        );
    std::fs::write(&st, text).unwrap();
    let (code, err) = run_to_end(&st, Duration::from_secs(60));
    assert_eq!(code, Some(1), "{err}");
    assert!(
        last_line(&err).contains("Read-only") && last_line(&err).contains("station.record_dir"),
        "{err}"
    );
}

#[test]
fn a_busy_station_at_max_speed_is_not_taken_for_hung() {
    let d = tmp("busy");
    simulate(&d, incline_sim::Segment::Trunk, "t", 1500.0, [0.0; 3]);
    simulate(&d, incline_sim::Segment::Pelvis, "p", 1500.0, [0.0; 3]);
    let st = write_station(
        &d,
        &unique("busy"),
        free_port(),
        &[("trunk", "t"), ("pelvis", "p")],
        "max",
    );
    // The shortest timeout allowed: long drains at full speed must beat.
    with_hang_timeout(&st, 1.0);
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(240));
    for seg in ["trunk", "pelvis"] {
        let rec = d.join(format!("state/recordings/{seg}.csv"));
        r.wait_rows_past(&rec, 1499.0);
    }
    let s = r.status();
    for (p, n) in s["hangs"].as_object().unwrap() {
        assert_eq!(n.as_u64(), Some(0), "{p} taken for hung: {s}");
    }
    let status = r.stop();
    assert!(status.success());
    let _ = std::fs::remove_dir_all(&d);
}

/// A calibrating sensor (`calibrate = true`): the recording is what
/// `incline estimate --calibrate` writes, through a worker SIGKILLed after
/// its calibration has refitted; the sensor's calibration file feeds
/// /metrics, and a segment that later takes the same sensor starts from it.
#[test]
fn a_calibrating_worker_killed_mid_run_records_the_offline_calibrated_estimates() {
    let d = tmp("calibrating");
    let o = bin()
        .args([
            "simulate",
            "--scenario",
            "adl",
            "--segment",
            "thigh",
            "--duration",
            "600",
            "--seed",
            "111",
            "--gain",
            "0.02,-0.015,0.01",
            "--offset",
            "0.4,-0.3,0.2",
            "--offset-per-c",
            "0.01,-0.005,0.008",
            "--temp",
            "--temp-amp",
            "4",
            "--temp-period",
            "600",
            "--name",
            "thigh",
            "--out",
        ])
        .arg(d.join("input"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let input = d.join("input/thigh.csv");
    let o = bin()
        .arg("estimate")
        .arg(&input)
        .arg("-o")
        .arg(d.join("offline.csv"))
        .arg("--calibrate")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let expected = std::fs::read_to_string(d.join("offline.csv")).unwrap();
    let plain = bin()
        .arg("estimate")
        .arg(&input)
        .arg("-o")
        .arg(d.join("plain.csv"))
        .output()
        .unwrap();
    assert!(plain.status.success());
    assert_ne!(
        std::fs::read_to_string(d.join("plain.csv")).unwrap(),
        expected,
        "calibration changes nothing on this recording: the test would prove nothing"
    );

    let port = free_port();
    let st = write_station(&d, &unique("calib"), port, &[("thigh", "thigh")], "20");
    let t = std::fs::read_to_string(&st).unwrap();
    std::fs::write(
        &st,
        t.replacen(
            "[[segment]]",
            "calibrate = true\ndevice_id = \"thigh-unit\"\n\n[[segment]]",
            1,
        ),
    )
    .unwrap();
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(180));
    let rec = d.join("state/recordings/thigh.csv");
    let cal_file = d.join("state/calibration/thigh-unit.json");
    // Past two checkpoints, with still windows in the calibration.
    r.wait_rows_past(&rec, 150.0);
    r.kill_and_await_restart("worker/thigh");
    r.wait_rows_past(&rec, 599.0);
    // The calibration as of the end (written every 10 s while windows close).
    r.wait_for("the calibration file to cover the end", |_| {
        std::fs::read_to_string(&cal_file)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["device_time_s"].as_f64())
            .is_some_and(|t| t > 590.0)
    });
    let m = scrape(port);
    let status = r.stop();
    assert!(status.success());
    assert_same_rows(
        &std::fs::read_to_string(&rec).unwrap(),
        &expected,
        "incline estimate --calibrate after the worker's restart",
    );
    let f: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal_file).unwrap()).unwrap();
    assert_eq!(f["device"], "thigh-unit");
    let still = f["summary"]["still_windows"].as_u64().unwrap();
    assert!(still > 10, "{still} still windows");
    let after = f["summary"]["error_after_mg"].as_f64().unwrap();
    let before = f["summary"]["error_before_mg"].as_f64().unwrap();
    assert!(
        after < before / 3.0,
        "calibration error {before} mg -> {after} mg"
    );
    // The "after" figure covers every health window of the recording,
    // those before the restart too (their log, `thigh-unit.health`): it is
    // the offline calibration's, not one that started again at the restart.
    let o = bin().arg("calibrate").arg(&input).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let offline: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        f["summary"]["health_windows"], offline["health_windows"],
        "{offline}"
    );
    assert_eq!(
        f["summary"]["error_after_mg"], offline["error_after_mg"],
        "the station's calibration error after {after} mg, offline {}",
        offline["error_after_mg"]
    );
    assert!(d.join("state/calibration/thigh-unit.health").exists());
    // The exposition orders labels by name.
    let still_m = metric(
        &m,
        "incline_calibration_windows{device=\"thigh-unit\",kind=\"still\",segment=\"thigh\"}",
    );
    assert!(still_m > 0.0, "{m}");
    let scraped_after = metric(
        &m,
        "incline_calibration_error_mg{device=\"thigh-unit\",segment=\"thigh\",when=\"after\"}",
    );
    assert!(scraped_after < before / 3.0, "{m}");
    // Within 2 sd of the truth (+2 %), whether or not observed yet.
    let p = |name: &str| {
        let l = "{axis=\"x\",device=\"thigh-unit\",parameter=\"gain\",segment=\"thigh\"}";
        metric(&m, &format!("{name}{l}"))
    };
    let (gain_x, sd) = (
        p("incline_calibration_parameter"),
        p("incline_calibration_parameter_sd"),
    );
    assert!(
        (gain_x - 1.02).abs() < 2.0 * sd,
        "gain x {gain_x} sd {sd}: {m}"
    );

    // Another segment and sensor name take the same device (a new day,
    // another placement, `device_id` kept): no checkpoint of its own, so it
    // starts from the device's calibration.
    let t = std::fs::read_to_string(&st).unwrap();
    // Both renamed: the file source of "thigh-dev" is at its end.
    let t = t
        .replace("name = \"thigh\"", "name = \"thigh-2\"")
        .replace("thigh-dev", "thigh-dev2");
    std::fs::write(&st, t).unwrap();
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(180));
    let rec2 = d.join("state/recordings/thigh-2.csv");
    r.wait_for("the second recording's end", |_| {
        rows(&rec2).last().map(|x| x[0] > 599.0).unwrap_or(false)
    });
    r.wait_for("the calibration file of the second run", |_| {
        std::fs::read_to_string(&cal_file)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .is_some_and(|v| {
                v["segment"] == "thigh-2" && v["device_time_s"].as_f64().is_some_and(|t| t > 590.0)
            })
    });
    r.stop();
    let f2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal_file).unwrap()).unwrap();
    let still2 = f2["summary"]["still_windows"].as_u64().unwrap();
    assert!(
        still2 > still + 10,
        "the second segment's calibration did not continue the sensor's: {still} then {still2} still windows"
    );
    // Started from the calibrated state, its first rows are already
    // calibrated: not the offline rows of a cold start.
    let got2 = std::fs::read_to_string(&rec2).unwrap();
    assert_ne!(got2, expected);
}

/// The recording `got` is `expected` byte for byte; else the first line
/// that differs is said.
fn assert_same_rows(got: &str, expected: &str, what: &str) {
    if got != expected {
        let first = got
            .lines()
            .zip(expected.lines())
            .position(|(a, b)| a != b)
            .map(|i| (i, got.lines().nth(i), expected.lines().nth(i)));
        panic!(
            "the recording differs from {what}: {} vs {} lines, first difference {first:?}",
            got.lines().count(),
            expected.lines().count()
        );
    }
}
