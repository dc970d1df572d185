//! The supervisor's policy on processes that misbehave: `incline supervise`
//! runs fixtures (`incline fixture BEHAVIOUR`: real processes that beat
//! through the real heartbeat, then crash, hang, ignore SIGTERM or exit
//! with a configuration error) under a `[restart]` policy, and the tests
//! read what it did from status.json and its report. Every test has a
//! watchdog; none asserts a run time.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::*;

const LIMIT: Duration = Duration::from_secs(60);

/// A spec file for `name` with `restart` (TOML lines) and one fixture per
/// `(process name, role, behaviour args)`.
fn spec(dir: &Path, name: &str, restart: &str, procs: &[(&str, &str, &[&str])]) -> PathBuf {
    let exe = env!("CARGO_BIN_EXE_incline");
    let mut t = format!("name = \"{name}\"\nstate_dir = \"state\"\n\n[restart]\n{restart}\n");
    for (p, role, args) in procs {
        let args: Vec<String> = ["fixture"]
            .iter()
            .chain(args.iter())
            .map(|a| format!("{a:?}"))
            .collect();
        t.push_str(&format!(
            "\n[[process]]\nname = \"{p}\"\nrole = \"{role}\"\nprogram = {exe:?}\nargs = [{}]\n",
            args.join(", ")
        ));
    }
    let path = dir.join("spec.toml");
    std::fs::write(&path, t).unwrap();
    path
}

fn start(spec: &Path) -> Child {
    bin()
        .arg("supervise")
        .arg(spec)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn status(dir: &Path) -> serde_json::Value {
    std::fs::read_to_string(dir.join("state/status.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null)
}

fn wait_until(what: &str, child: &mut Child, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        if t0.elapsed() > LIMIT {
            let _ = child.kill();
            panic!("watchdog: gave up waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The supervisor's exit status, stdout and stderr, behind the watchdog.
fn finish(mut child: Child) -> (Option<i32>, String, String) {
    let t0 = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if t0.elapsed() > LIMIT {
            let _ = child.kill();
            panic!("watchdog: the supervisor did not end");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = child.wait_with_output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn a_crash_loop_is_restarted_with_backoff_and_given_up_after_max_restarts() {
    let d = tmp("sup-crash");
    let s = spec(
        &d,
        &unique("crash"),
        "max_restarts = 3\nbackoff_initial_s = 0.05\nbackoff_max_s = 0.15",
        &[
            ("worker/crash", "worker", &["crash", "--after", "0.2"]),
            ("publisher", "publisher", &["run"]),
        ],
    );
    let mut c = start(&s);
    wait_until("the crash loop to be given up", &mut c, || {
        status(&d)["processes"]["worker/crash"]["state"] == "failed"
    });
    let st = status(&d);
    let w = &st["processes"]["worker/crash"];
    assert_eq!(w["restarts"], 3, "{st}");
    assert_eq!(w["last_error"], "exited with code 3", "{st}");
    // The backoff doubled and was capped: 0.05, 0.1, then 0.15.
    assert_eq!(w["backoff_s"].as_f64(), Some(0.15), "{st}");
    // The healthy process is untouched, and the station runs on.
    assert_eq!(st["processes"]["publisher"]["state"], "running", "{st}");
    assert_eq!(st["processes"]["publisher"]["restarts"], 0, "{st}");
    signal(c.id(), "TERM");
    let (code, out, _) = finish(c);
    // Something was given up on: a runtime failure, said in the report.
    assert_eq!(code, Some(2));
    let report: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(report["failed"], serde_json::json!(["worker/crash"]));
    assert_eq!(report["restarts"]["worker/crash"], 3);
}

#[test]
fn a_hung_process_is_killed_and_restarted() {
    let d = tmp("sup-hang");
    let s = spec(
        &d,
        &unique("hang"),
        "hang_timeout_s = 1.0\nbackoff_initial_s = 0.05",
        &[("worker/hang", "worker", &["hang", "--after", "0.3"])],
    );
    let mut c = start(&s);
    let mut first = None;
    wait_until("a first pid", &mut c, || {
        first = status(&d)["pids"]["worker/hang"].as_u64();
        first.is_some()
    });
    wait_until("two hangs", &mut c, || {
        status(&d)["hangs"]["worker/hang"].as_u64() >= Some(2)
    });
    let first = first.unwrap() as u32;
    // Killed (SIGKILL: it was deaf to everything), not left behind.
    assert!(!alive(first), "the hung process {first} is still there");
    let st = status(&d);
    assert!(st["restarts"]["worker/hang"].as_u64() >= Some(2), "{st}");
    assert!(
        st["processes"]["worker/hang"]["last_error"]
            .as_str()
            .is_some_and(|e| e.contains("no heartbeat")),
        "{st}"
    );
    signal(c.id(), "TERM");
    let (code, out, _) = finish(c);
    assert_eq!(code, Some(0));
    let report: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert!(
        report["hangs"]["worker/hang"].as_u64() >= Some(2),
        "{report}"
    );
}

#[test]
fn a_process_that_ignores_sigterm_is_killed_after_the_stop_timeout() {
    let d = tmp("sup-term");
    let s = spec(
        &d,
        &unique("term"),
        "stop_timeout_s = 1.0",
        &[
            ("acquire/deaf", "acquire", &["ignore-term"]),
            ("publisher", "publisher", &["run"]),
        ],
    );
    let mut c = start(&s);
    let mut pids = (0, 0);
    wait_until("both running", &mut c, || {
        let st = status(&d);
        match (
            st["pids"]["acquire/deaf"].as_u64(),
            st["pids"]["publisher"].as_u64(),
        ) {
            (Some(a), Some(b)) => {
                pids = (a as u32, b as u32);
                true
            }
            _ => false,
        }
    });
    // Running a while: it beats, so it is not taken for hung.
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(status(&d)["processes"]["acquire/deaf"]["restarts"], 0);
    signal(c.id(), "TERM");
    let (code, _, err) = finish(c);
    assert_eq!(code, Some(0), "{err}");
    assert!(
        !alive(pids.0),
        "the process that ignored SIGTERM survived the stop"
    );
    assert!(!alive(pids.1));
    assert!(
        err.contains("SIGKILL") || err.contains("did not stop"),
        "the forced stop is not said: {err}"
    );
}

#[test]
fn a_configuration_error_at_start_stops_everything_with_its_cause() {
    let d = tmp("sup-config");
    let s = spec(
        &d,
        &unique("config"),
        "",
        &[
            ("worker/bad", "worker", &["config-error"]),
            ("publisher", "publisher", &["run"]),
        ],
    );
    let c = start(&s);
    let (code, _, err) = finish(c);
    // Exit 1, the child's own words as the last line, nothing restarted.
    assert_eq!(code, Some(1), "{err}");
    let last = err.lines().rfind(|l| !l.trim().is_empty()).unwrap_or("");
    assert!(
        last.contains("worker/bad") && last.contains("`example.key` = 0"),
        "{last}"
    );
    let st = status(&d);
    assert_eq!(st["processes"]["worker/bad"]["restarts"], 0, "{st}");
    assert!(st["pids"].as_object().is_some_and(|m| m.is_empty()), "{st}");
}

#[test]
fn a_spec_with_two_processes_of_one_name_is_refused() {
    let d = tmp("sup-names");
    let s = spec(
        &d,
        &unique("names"),
        "",
        &[
            ("worker/a", "worker", &["run"]),
            ("worker/a", "worker", &["run"]),
        ],
    );
    let (code, _, err) = finish(start(&s));
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("process[1].name"), "{err}");
}
