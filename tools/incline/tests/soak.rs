//! `incline soak` end to end: the real station (every process, real shared
//! memory) for twelve simulated hours of two sensors at full speed, every
//! fault kind once, and the soak's own verification of every row; and two
//! simulated hours paced at 150x with three emulated serial devices (Xbus,
//! Shimmer, line protocol on pseudo-terminals, one unplugged), where faults
//! do lose rows and every one must be accounted for.

use std::process::Command;
use std::sync::Mutex;

/// One soak at a time: each loads both cores.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

#[test]
fn short_soak_with_every_fault_kind_loses_nothing_unaccounted() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("incline-soak-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_incline"))
        .args([
            "soak",
            "--sensors",
            "2",
            // Twelve simulated hours: at full speed two take about twenty
            // seconds on a quiet machine, about what the seven faults and
            // their recoveries take: a kind not reached by the end of the
            // input is injected then (the supervisor's kill, at simulated
            // hour 12.0, in the run that showed it).
            "--days",
            "0.5",
            "--faults-per-hour",
            "0",
            "--seed",
            "7",
            // Gain errors and the online calibration: a worker's checkpoint
            // carries the calibration, so every fault must keep the rows
            // those of `incline estimate --calibrate` (the plain filter
            // under faults: the paced soak below and the station tests).
            "--calibrate",
            "--out",
        ])
        .arg(&dir)
        .output()
        .expect("running incline soak");
    let text = std::fs::read_to_string(dir.join("soak.json")).unwrap_or_else(|_| {
        panic!(
            "no soak.json; stderr:\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    let r: serde_json::Value = serde_json::from_str(&text).expect("soak.json parses");
    let log = std::fs::read_to_string(dir.join("station.log")).unwrap_or_default();
    assert!(
        out.status.success() && r["ok"] == true,
        "soak failed: {}\n{text}\nstation log tail:\n{}",
        r["failures"],
        log.lines().rev().take(40).collect::<Vec<_>>().join("\n")
    );
    assert_eq!(r["calibrate"], true);
    let root = rustix_is_root();
    let mut kinds = vec![
        "kill-acquire",
        "kill-worker",
        "kill-publisher",
        "hang-worker",
        "hang-publisher",
        "kill-supervisor",
    ];
    if root {
        kinds.push("disk-full");
    } else {
        eprintln!("not root: the disk-full fault is skipped (no tmpfs of its own)");
        assert!(r["faults_skipped"]["disk-full"].is_string());
    }
    for k in kinds {
        assert!(
            r["faults"][k].as_u64().unwrap_or(0) >= 1,
            "fault {k} not injected: {text}"
        );
    }
    assert_eq!(r["rows_expected"], 2 * 4_320_000);
    assert_eq!(r["rows_lost_unaccounted"], 0);
    assert_eq!(r["duplicates"], 0);
    assert_eq!(r["torn_lines"], 0);
    assert_eq!(r["nan_rows"], 0);
    assert_eq!(r["rows_unexpected"], 0);
    assert_eq!(r["processes_left"], 0);
    assert!(r["shm_left"].as_array().is_some_and(|a| a.is_empty()));
    let recorded = r["rows_recorded"].as_u64().unwrap_or(0);
    let lost = r["rows_lost"].as_u64().unwrap_or(0);
    assert_eq!(recorded + lost, 2 * 4_320_000, "{text}");
    // At full speed nothing is lost to any fault (the replay waits for the
    // recording; restarted workers and publishers get what they missed;
    // checkpoints are never ahead of the recording, so a supervisor killed
    // with its children loses nothing either), and every row is the
    // offline filter's, byte for byte.
    assert_eq!(lost, 0, "{text}");
    assert_eq!(r["rows_identical"].as_u64(), Some(recorded), "{text}");
    assert_eq!(r["hangs_in_time"], 2, "{text}");
    assert!(dir.join("rss.svg").exists() && dir.join("latency.svg").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn paced_soak_with_emulated_devices_accounts_for_every_lost_row() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("incline-soak-paced-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_incline"))
        .args([
            "soak",
            "--sensors",
            "4",
            "--emulated",
            "3",
            // Two simulated hours at 150x: about 50 s.
            "--days",
            "0.0833333333",
            "--speed",
            "150",
            "--faults-per-hour",
            "0",
            "--seed",
            "7",
            "--out",
        ])
        .arg(&dir)
        .output()
        .expect("running incline soak");
    let text = std::fs::read_to_string(dir.join("soak.json")).unwrap_or_else(|_| {
        panic!(
            "no soak.json; stderr:\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    let r: serde_json::Value = serde_json::from_str(&text).expect("soak.json parses");
    let log = std::fs::read_to_string(dir.join("station.log")).unwrap_or_default();
    assert!(
        out.status.success() && r["ok"] == true,
        "soak failed: {}\n{text}\nstation log tail:\n{}",
        r["failures"],
        log.lines().rev().take(40).collect::<Vec<_>>().join("\n")
    );
    for k in [
        "kill-acquire",
        "kill-worker",
        "kill-publisher",
        "hang-worker",
        "hang-publisher",
        "kill-supervisor",
        "unplug",
    ] {
        assert!(
            r["faults"][k].as_u64().unwrap_or(0) >= 1,
            "fault {k} not injected: {text}"
        );
    }
    // Paced, faults lose rows (a live stream is not held back), and every
    // one is accounted for: a gap record covers it, the row after is
    // flagged.
    assert_eq!(r["rows_lost_unaccounted"], 0, "{text}");
    assert_eq!(r["gaps_unflagged"], 0, "{text}");
    assert_eq!(r["duplicates"], 0);
    assert_eq!(r["torn_lines"], 0);
    assert_eq!(r["nan_rows"], 0);
    assert_eq!(r["rows_unexpected"], 0);
    assert_eq!(r["processes_left"], 0);
    assert!(r["shm_left"].as_array().is_some_and(|a| a.is_empty()));
    let expected = r["rows_expected"].as_u64().unwrap_or(0);
    let recorded = r["rows_recorded"].as_u64().unwrap_or(0);
    let lost = r["rows_lost"].as_u64().unwrap_or(0);
    assert_eq!(recorded + lost, expected, "{text}");
    // The three devices streamed, the station read them, and what it read
    // of them is the rows (or their gaps).
    let devices = r["emulated"].as_array().expect("emulated devices");
    let protocols: Vec<&str> = devices
        .iter()
        .filter_map(|d| d["protocol"].as_str())
        .collect();
    assert_eq!(protocols, ["xbus", "shimmer", "line"], "{text}");
    for d in devices {
        assert!(d["samples_read"].as_u64().unwrap_or(0) > 100_000, "{d}");
    }
    let unplugs: u64 = devices.iter().filter_map(|d| d["unplugs"].as_u64()).sum();
    assert!(unplugs >= 1, "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn rustix_is_root() -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .and_then(|l| l.split_whitespace().nth(2).map(|u| u == "0"))
        })
        .unwrap_or(false)
}
