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
        let rws = rows(&rec.join(format!("{s}.csv")));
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
    let cases: [(&str, &str, &str); 7] = [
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
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    let rec = d.join("state/recordings/pelvis.csv");
    // Past the first checkpoints (every 60 s of data).
    r.wait_for("200 s of data", |_| {
        rows(&rec).last().map(|x| x[0] > 200.0).unwrap_or(false)
    });
    let before = rows(&rec);
    let last = before.last().unwrap().clone();
    let pid = r.pid("worker/pelvis").unwrap();
    signal(pid, "KILL");
    r.wait_for("the worker's restart", |r| {
        r.status()["restarts"]["worker/pelvis"].as_u64() == Some(1)
            && r.pid("worker/pelvis").is_some_and(|p| p != pid)
    });
    // Scraped while the stream still runs (the publisher ends with it).
    r.wait_for("300 s of data", |_| {
        rows(&rec).last().map(|x| x[0] > 300.0).unwrap_or(false)
    });
    let m = scrape(port);
    r.wait_for("the end of the recording", |_| {
        rows(&rec).last().map(|x| x[0] > 399.0).unwrap_or(false)
    });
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
    r.wait_for("50 s of data", |_| {
        rows(&rec).last().map(|x| x[0] > 50.0).unwrap_or(false)
    });
    let pid = r.pid("publisher").unwrap();
    signal(pid, "KILL");
    r.wait_for("the publisher's restart", |r| {
        r.status()["restarts"]["publisher"].as_u64() == Some(1)
            && r.pid("publisher").is_some_and(|p| p != pid)
    });
    r.wait_for("the end of the recording", |_| {
        rows(&rec).last().map(|x| x[0] > 199.0).unwrap_or(false)
    });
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
