//! Nothing lost silently, with real processes: the publisher SIGKILLed in
//! the middle of a replay, at full speed and paced; and the alert rules'
//! unit tests (`promtool test rules`).
//!
//! At full speed acquisition paces on what the publisher has *recorded*, so
//! a dead publisher holds the replay back and its successor gets the rows
//! it missed from the estimate stream's history: the recording must equal
//! `incline estimate` byte for byte. Paced, a restart may lose rows beyond
//! the history; each must then be in a gap record with its span, and the
//! row after it flagged. No duplicate, time strictly increasing, either way.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

fn offline(input: &Path, out: &Path) -> Vec<u8> {
    let o = bin()
        .arg("estimate")
        .arg(input)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::read(out).unwrap()
}

/// /metrics may be away for a moment while the publisher restarts.
fn page(port: u16) -> String {
    http_get(port, "/metrics").unwrap_or_default()
}

fn recorded(port: u16) -> f64 {
    metric(
        &page(port),
        "incline_recorded_rows_total{segment=\"trunk\"}",
    )
}

fn lost_total(port: u16) -> f64 {
    page(port)
        .lines()
        .filter(|l| l.starts_with("incline_rows_lost_total{") && l.contains("segment=\"trunk\""))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

/// The recording must be `incline estimate`'s byte for byte; otherwise
/// says where it first differs.
fn assert_identical(rec: &[u8], expected: &[u8], what: &str) {
    if rec != expected {
        let a = String::from_utf8_lossy(rec);
        let b = String::from_utf8_lossy(expected);
        let first = a
            .lines()
            .zip(b.lines())
            .position(|(x, y)| x != y)
            .map(|i| (i, a.lines().nth(i), b.lines().nth(i)));
        panic!(
            "after {what} the recording differs: {} vs {} lines, first difference {first:?}",
            a.lines().count(),
            b.lines().count()
        );
    }
}

struct Gap {
    t_from: f64,
    t_to: f64,
    rows: u64,
}

fn gaps(path: &Path) -> Vec<Gap> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t_from,t_to,rows,cause"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Gap {
                t_from: f[0].parse().unwrap_or(f64::NEG_INFINITY),
                t_to: f[1].parse().unwrap(),
                rows: f[2].parse().unwrap(),
            }
        })
        .collect()
}

#[test]
fn publisher_killed_at_full_speed_loses_no_row() {
    let d = tmp("rec-kill-max");
    // Three hours at 100 Hz: long enough to be killed twice mid-replay.
    simulate(
        &d,
        incline_sim::Segment::Trunk,
        "t",
        3.0 * 3600.0,
        [0.1, 0.0, 0.0],
    );
    let input = d.join("input/t.csv");
    let expected = offline(&input, &d.join("offline.csv"));
    let n = expected.iter().filter(|&&b| b == b'\n').count() as f64 - 1.0;
    let port = free_port();
    let st = write_station(&d, &unique("rkmax"), port, &[("trunk", "t")], "max");
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(600));
    let mut killed = 0;
    for at in [0.15, 0.5] {
        r.wait_for("rows recorded", |_| recorded(port) >= at * n);
        if recorded(port) >= n {
            break;
        }
        r.kill_and_await_restart("publisher");
        killed += 1;
    }
    r.wait_for("every row recorded", |_| recorded(port) >= n);
    assert_eq!(lost_total(port), 0.0);
    let status = r.stop();
    assert!(status.success(), "incline run: {status}");
    assert!(
        killed >= 1,
        "the replay ended before the publisher could be killed"
    );
    let rec = std::fs::read(d.join("state/recordings/trunk.csv")).unwrap();
    assert_identical(&rec, &expected, &format!("{killed} publisher kill(s)"));
    assert!(gaps(&d.join("state/recordings/trunk.gaps.csv")).is_empty());
    let _ = std::fs::remove_dir_all(&d);
}

/// A worker SIGKILLed twice at full speed: each successor resumes from
/// its checkpoint and gets the samples after it again from the
/// acquisition, so the recording is still `incline estimate`'s byte for
/// byte, with no gap.
#[test]
fn worker_killed_at_full_speed_loses_no_row() {
    let d = tmp("rec-wkill-max");
    simulate(
        &d,
        incline_sim::Segment::Thigh,
        "t",
        2.0 * 3600.0,
        [0.1, 0.0, -0.1],
    );
    let input = d.join("input/t.csv");
    let expected = offline(&input, &d.join("offline.csv"));
    let n = expected.iter().filter(|&&b| b == b'\n').count() as f64 - 1.0;
    let port = free_port();
    let st = write_station(&d, &unique("wkmax"), port, &[("trunk", "t")], "max");
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(600));
    let mut killed = 0;
    for at in [0.2, 0.6] {
        r.wait_for("rows recorded", |_| recorded(port) >= at * n);
        if recorded(port) >= n {
            break;
        }
        r.kill_and_await_restart("worker/trunk");
        killed += 1;
    }
    r.wait_for("every row recorded", |_| recorded(port) >= n);
    assert_eq!(lost_total(port), 0.0);
    let status = r.stop();
    assert!(status.success(), "incline run: {status}");
    assert!(
        killed >= 1,
        "the replay ended before the worker could be killed"
    );
    let rec = std::fs::read(d.join("state/recordings/trunk.csv")).unwrap();
    assert_identical(&rec, &expected, &format!("{killed} worker kill(s)"));
    assert!(gaps(&d.join("state/recordings/trunk.gaps.csv")).is_empty());
    let _ = std::fs::remove_dir_all(&d);
}

/// A worker killed before its first checkpoint restarts cold and asks for
/// the stream from its start, which the acquisition still keeps: no gap,
/// the recording is `incline estimate`'s.
#[test]
fn worker_killed_before_its_first_checkpoint_gets_the_stream_again() {
    let d = tmp("rec-wkill-cold");
    simulate(&d, incline_sim::Segment::Pelvis, "p", 120.0, [0.0; 3]);
    let input = d.join("input/p.csv");
    let expected = offline(&input, &d.join("offline.csv"));
    let st = write_station(&d, &unique("wcold"), free_port(), &[("pelvis", "p")], "5");
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    let rec = d.join("state/recordings/pelvis.csv");
    r.wait_rows_past(&rec, 10.0);
    assert!(!d.join("state/checkpoints/pelvis.json").exists());
    r.kill_and_await_restart("worker/pelvis");
    r.wait_rows_past(&rec, 119.98);
    let status = r.stop();
    assert!(status.success());
    let got = std::fs::read(&rec).unwrap();
    assert_identical(&got, &expected, "a cold restart");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn publisher_killed_while_paced_accounts_for_every_row() {
    let d = tmp("rec-kill-paced");
    simulate(&d, incline_sim::Segment::Trunk, "t", 300.0, [0.0; 3]);
    let input = d.join("input/t.csv");
    let expected = String::from_utf8(offline(&input, &d.join("offline.csv"))).unwrap();
    let exp: Vec<&str> = expected.lines().skip(1).collect();
    let n = exp.len() as f64;
    let port = free_port();
    let st = write_station(&d, &unique("rkpaced"), port, &[("trunk", "t")], "50");
    let mut r = Running::start(&st, &d.join("state"), Duration::from_secs(300));
    r.wait_for("a minute of data", |_| recorded(port) >= 6000.0);
    r.kill_and_await_restart("publisher");
    r.wait_for("every row recorded or accounted for", |_| {
        recorded(port) + lost_total(port) >= n
    });
    let counted_lost = lost_total(port);
    let status = r.stop();
    assert!(status.success(), "incline run: {status}");
    let rec = std::fs::read_to_string(d.join("state/recordings/trunk.csv")).unwrap();
    assert_eq!(rec.matches("t,incl_deg").count(), 1, "a second header");
    let got: Vec<&str> = rec.lines().skip(1).collect();
    let gs = gaps(&d.join("state/recordings/trunk.gaps.csv"));
    let in_gaps: u64 = gs.iter().map(|g| g.rows).sum();
    assert_eq!(in_gaps as f64, counted_lost, "gap records vs the metric");
    assert_eq!(
        got.len() as u64 + in_gaps,
        exp.len() as u64,
        "rows unaccounted for"
    );
    // Every recorded row is the offline row of its time (the row after a
    // gap differs only by its GAP_BEFORE flag); every gap spans exactly
    // the offline rows that are missing.
    let t = |l: &str| l.split(',').next().unwrap().parse::<f64>().unwrap();
    let mut j = 0;
    let mut prev = f64::NEG_INFINITY;
    for l in &got {
        let tl = t(l);
        assert!(tl > prev, "time not increasing at {l}");
        prev = tl;
        let mut skipped = 0;
        while t(exp[j]) < tl {
            j += 1;
            skipped += 1;
        }
        assert_eq!(t(exp[j]), tl, "a row the offline filter does not have: {l}");
        if skipped > 0 {
            let g = gs
                .iter()
                .find(|g| (g.t_to - tl).abs() < 1e-6)
                .unwrap_or_else(|| {
                    panic!("{skipped} rows missing before {tl} without a gap record")
                });
            assert_eq!(g.rows, skipped);
            assert!(g.t_from < tl);
        }
        let (a, b) = (
            l.rsplit_once(',').unwrap(),
            exp[j].rsplit_once(',').unwrap(),
        );
        assert_eq!(a.0, b.0, "row differs from the offline filter's");
        let fa: u32 = a.1.parse().unwrap();
        let fb: u32 = b.1.parse().unwrap();
        assert_eq!(fa & !4, fb & !4);
        if skipped > 0 {
            assert_ne!(fa & 4, 0, "the row after a gap is flagged");
        }
        j += 1;
    }
    println!(
        "paced at 50x, publisher killed once: {} rows recorded, {} lost (in {} gap records)",
        got.len(),
        in_gaps,
        gs.len()
    );
}

#[test]
fn alert_rules_pass_their_unit_tests() {
    if Command::new("promtool").arg("--version").output().is_err() {
        eprintln!("skipping: promtool not found (Debian package prometheus; .ci/run installs it)");
        return;
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/tests");
    let o = Command::new("promtool")
        .arg("test")
        .arg("rules")
        .arg("incline-alerts.test.yml")
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "promtool test rules: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}
