//! What an operator reads: every process of a replayed station logs its
//! start, the iceoryx2 services it opens and its end counts, each line
//! naming program, pid and process, as JSON lines with `--log-format json`
//! and as human lines without.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use std::collections::BTreeMap;

/// Data rows of the simulated input (30 s at 100 Hz).
fn samples(d: &std::path::Path) -> u64 {
    let text = std::fs::read_to_string(d.join("input/t.csv")).unwrap();
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .count() as u64
}

fn replay(d: &std::path::Path, out: &str, extra: &[&str], env: &[(&str, &str)]) -> String {
    let mut c = bin();
    c.args(extra)
        .arg("replay")
        .arg(d.join("input/t.csv"))
        .args(["--segment", "trunk", "--speed", "max", "--out"])
        .arg(d.join(out))
        .env_remove("RUST_LOG")
        .env_remove("INCLINE_LOG")
        .env_remove("INCLINE_LOG_FORMAT");
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "incline replay: {}\n{err}", o.status);
    err
}

#[test]
fn json_lines_show_each_process_start_services_and_end_counts() {
    let d = tmp("logs-json");
    simulate(&d, incline_sim::Segment::Trunk, "t", 30.0, [0.0; 3]);
    let n = samples(&d);
    let err = replay(
        &d,
        "rec",
        &["--log-format", "json"],
        &[("RUST_LOG", "debug")],
    );
    // Every line of the station's processes is one JSON object (the
    // replay's own closing report is plain text, after "incline: ").
    let mut events: Vec<serde_json::Value> = Vec::new();
    for l in err.lines().filter(|l| !l.trim().is_empty()) {
        match serde_json::from_str::<serde_json::Value>(l) {
            Ok(v) => events.push(v),
            Err(_) => assert!(l.starts_with("incline: "), "not a JSON line: {l:?}"),
        }
    }
    for e in &events {
        for k in [
            "ts", "level", "program", "pid", "target", "message", "fields",
        ] {
            assert!(e.get(k).is_some(), "no {k} in {e}");
        }
        assert!(e["pid"].as_u64().is_some_and(|p| p > 0), "{e}");
    }
    let of = |program: &str, message: &str| -> Vec<&serde_json::Value> {
        events
            .iter()
            .filter(|e| e["program"] == program && e["message"] == message)
            .collect()
    };
    // Each child: its start (with its arguments), its services, the
    // process name the supervisor gave it, one pid throughout.
    let mut pids = BTreeMap::new();
    for (program, process) in [
        ("incline-acquire", "acquire/trunk-file"),
        ("incline-worker", "worker/trunk"),
        ("incline-publisher", "publisher"),
    ] {
        let start = of(program, "starting");
        assert_eq!(start.len(), 1, "{program}: one start\n{err}");
        assert!(
            start[0]["fields"]["args"].as_str().is_some(),
            "{}",
            start[0]
        );
        let p = start[0]["process"].as_str().unwrap_or_default();
        assert!(
            p.split('/').next() == process.split('/').next(),
            "{program}: process {p:?}"
        );
        let pid = start[0]["pid"].as_u64().unwrap();
        assert!(
            events
                .iter()
                .filter(|e| e["program"] == program)
                .all(|e| e["pid"].as_u64() == Some(pid)),
            "{program}: one pid"
        );
        pids.insert(program, pid);
        let services = of(program, "iceoryx2 services opened");
        assert!(!services.is_empty(), "{program}: no service opened\n{err}");
        assert!(services.iter().all(|e| e["fields"]["data"]
            .as_str()
            .is_some_and(|n| n.starts_with("incline/"))));
    }
    assert_eq!(pids.len(), 3);
    // End counts, as numbers.
    let published = of("incline-acquire", "published");
    assert_eq!(published.len(), 1, "{err}");
    assert_eq!(published[0]["fields"]["samples"].as_u64(), Some(n));
    assert_eq!(published[0]["fields"]["end_of_stream"], true);
    let stopped = of("incline-worker", "stopped");
    assert_eq!(stopped.len(), 1, "{err}");
    // Every estimate and the end-of-stream marker.
    assert_eq!(stopped[0]["fields"]["sent"].as_u64(), Some(n + 1));
    let recorded = of("incline-publisher", "recorded");
    assert_eq!(recorded.len(), 1, "{err}");
    assert_eq!(recorded[0]["fields"]["segment"], "trunk");
    assert_eq!(recorded[0]["fields"]["rows"].as_u64(), Some(n));
    assert!(recorded[0]["fields"]["p99_us"].as_f64().is_some());
    // The supervisor's own lines are JSON too.
    assert!(events.iter().any(|e| e["program"] == "incline"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn human_lines_name_program_pid_and_process_and_a_bad_filter_is_said() {
    let d = tmp("logs-human");
    simulate(&d, incline_sim::Segment::Trunk, "t", 30.0, [0.0; 3]);
    let n = samples(&d);
    // The default: INFO of incline's own events, no debug.
    let err = replay(&d, "rec", &[], &[]);
    let line = err
        .lines()
        .find(|l| l.starts_with("incline-publisher[") && l.contains(": INFO recorded"))
        .unwrap_or_else(|| panic!("no publisher summary in\n{err}"));
    assert!(line.contains(" publisher: INFO "), "{line}");
    assert!(line.contains(&format!("rows={n}")), "{line}");
    assert!(
        !err.contains("\x1b["),
        "no colour when stderr is no terminal"
    );
    assert!(!err.contains("DEBUG"), "{err}");
    assert!(!err.contains("iceoryx2 services opened"), "{err}");
    // A filter that does not parse: said, and the default applies.
    let err = replay(&d, "rec2", &[], &[("RUST_LOG", "incline=loud")]);
    assert!(err.contains("RUST_LOG=\"incline=loud\" ignored"), "{err}");
    assert!(err.contains(": INFO recorded"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}
