//! Live devices end to end, over real pseudo-terminals and real shared
//! memory: `incline emulate` plays the device on a pty, `incline run`
//! acquires it through the serial code path (configuration exchange
//! included), filters and records it; the station's recording must equal
//! `incline estimate` run afterwards on the raw recording of the same bytes.
//! Unplugs and line noise are the emulator's. Every wait has a watchdog;
//! no test asserts a run time.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::time::Duration;

mod common;
use common::*;

fn serial_station(dir: &Path, name: &str, port: u16, protocol: &str, extra: &str) -> PathBuf {
    let t = format!(
        "[station]\nname = \"{name}\"\nstate_dir = \"state\"\nmetrics = \"127.0.0.1:{port}\"\n\n\
         [recording]\nrotate = \"never\"\ncompression = \"none\"\n\n\
         [[sensor]]\nname = \"dev\"\nkind = \"serial\"\nport = \"{}\"\nprotocol = \"{protocol}\"\n{extra}\n\n\
         [[segment]]\nname = \"trunk\"\nsensor = \"dev\"\n",
        dir.join("dev").display()
    );
    let p = dir.join("station.toml");
    std::fs::write(&p, t).unwrap();
    p
}

fn recorded_rows(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("state/recordings/trunk.csv"))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

/// `incline estimate` on the station's raw recording, at the station's rate:
/// must give the station's own recording, byte for byte.
fn assert_offline_equals_station(dir: &Path, rate: f64) {
    let raw = dir.join("state/raw/dev.raw");
    let off = dir.join("offline.csv");
    let o = bin()
        .arg("estimate")
        .arg(&raw)
        .arg("-o")
        .arg(&off)
        .args(["--rate", &rate.to_string()])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "estimate on the raw recording: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let live = std::fs::read(dir.join("state/recordings/trunk.csv")).unwrap();
    let offline = std::fs::read(&off).unwrap();
    let n = live.iter().filter(|&&b| b == b'\n').count();
    assert!(n > 50, "only {n} lines recorded");
    assert!(
        live == offline,
        "the station's estimates differ from the offline estimate of the same bytes ({} vs {} bytes)",
        live.len(),
        offline.len()
    );
}

/// Runs the station on the emulated device until 300 rows are recorded,
/// checks the recording against the offline estimate; returns the
/// station's log (every process's lines).
fn run_protocol(protocol: &str, station_extra: &str, emu_extra: &[&str], rate: f64) -> String {
    let d = tmp(&format!("dev-{protocol}"));
    let emu = Emulator::start(protocol, &d.join("dev"), emu_extra);
    let port = free_port();
    let st = serial_station(&d, &unique(protocol), port, protocol, station_extra);
    let log = d.join("station.log");
    let mut run = Running::start_logged(&st, &d.join("state"), Duration::from_secs(120), &log);
    run.wait_for("300 estimates recorded", |_| recorded_rows(&d) >= 300);
    let status = run.stop();
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(status.success(), "incline run: {status}\n{text}");
    drop(emu);
    assert_offline_equals_station(&d, rate);
    let _ = std::fs::remove_dir_all(&d);
    text
}

#[test]
fn xbus_device_over_a_pty_equals_the_offline_estimate() {
    // The station configures the device (GoToConfig, SetOutputConfiguration,
    // ReqDID, GoToMeasurement) and reads MTData2 at 100 Hz; the device's
    // identifier is said once.
    let log = run_protocol("xbus", "", &[], 100.0);
    let id = format!("xsens-{:08X}", incline_devices::xbus::EMULATED_DEVICE_ID);
    let said: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("the device said its identifier"))
        .collect();
    assert_eq!(said.len(), 1, "{log}");
    assert!(said[0].contains(&id), "{}", said[0]);
}

#[test]
fn another_xbus_unit_on_the_port_gets_its_own_calibration() {
    // A calibrating serial sensor without `device_id`: the unit's DeviceID
    // chooses its calibration file. Unit A streams, is unplugged, unit B
    // comes up on the same port: from B's first sample the worker
    // calibrates B (its own file), and A's file keeps what A learnt.
    let d = tmp("dev-units");
    let link = d.join("dev");
    let emu_a = Emulator::start("xbus", &link, &[]);
    let port = free_port();
    let st = serial_station(&d, &unique("units"), port, "xbus", "calibrate = true");
    let log = d.join("station.log");
    let state = d.join("state");
    let mut run = Running::start_logged(&st, &state, Duration::from_secs(180), &log);
    let a = format!("xsens-{:08X}", incline_devices::xbus::EMULATED_DEVICE_ID);
    let b = "xsens-0B0B0B0B";
    let cal = |id: &str| state.join("calibration").join(format!("{id}.json"));
    run.wait_for("unit A's rows and calibration file", |_| {
        recorded_rows(&d) >= 300 && cal(&a).exists()
    });
    drop(emu_a);
    let before = recorded_rows(&d);
    let _emu_b = Emulator::start("xbus", &link, &["--device-id", "0B0B0B0B"]);
    // /metrics reports the unit on the port now.
    run.wait_for("unit B's rows, calibration file and metrics", |_| {
        recorded_rows(&d) >= before + 300
            && cal(b).exists()
            && scrape(port).contains(&format!("device=\"{b}\""))
    });
    // The worker SIGKILLed after the switch: the one restarted (no
    // checkpoint yet: cold, sent the samples again from A's first) finds
    // each sample's unit in the device file again and ends on B.
    let rows_at_kill = recorded_rows(&d);
    run.kill_and_await_restart("worker/trunk");
    run.wait_for("rows after the worker's restart", |_| {
        recorded_rows(&d) >= rows_at_kill + 200
    });
    let status = run.stop();
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(status.success(), "incline run: {status}\n{text}");
    // The acquisition noted both units, B from a later seq.
    let devices: serde_json::Value =
        serde_json::from_slice(&std::fs::read(state.join("devices/dev.json")).unwrap()).unwrap();
    let noted: Vec<(u64, String)> = devices["devices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["from_seq"].as_u64().unwrap(),
                e["device_id"].as_str().unwrap_or("").to_string(),
            )
        })
        .collect();
    assert_eq!(noted.len(), 2, "{noted:?}\n{text}");
    assert_eq!(noted[0], (0, a.clone()), "{noted:?}");
    assert_eq!(noted[1].1, b, "{noted:?}");
    assert!(noted[1].0 >= 300, "{noted:?}");
    // Each unit's calibration in its own file; none under the sensor's name.
    for id in [a.as_str(), b] {
        let f: serde_json::Value =
            serde_json::from_slice(&std::fs::read(cal(id)).unwrap()).unwrap();
        assert_eq!(f["device"], id, "{}", cal(id).display());
    }
    assert!(
        !cal("dev").exists(),
        "a calibration file under the sensor's name\n{text}"
    );
    // Once per worker life: the first at the unplug, the second when the
    // restarted worker came to B's first sample again.
    let switched: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("another device on the sensor"))
        .collect();
    assert!(!switched.is_empty() && switched.len() <= 2, "{text}");
    assert!(switched.iter().all(|l| l.contains(b)), "{switched:?}");
    eprintln!("device switches logged: {switched:?}");
    // The checkpoint carries B's calibration (a restart resumes B).
    let cp: serde_json::Value =
        serde_json::from_slice(&std::fs::read(state.join("checkpoints/trunk.json")).unwrap())
            .unwrap();
    assert_eq!(cp["calibration"]["device"], b);
    // Restarted with B still on the port: B's calibration goes on.
    let rows = recorded_rows(&d);
    let log2 = d.join("station2.log");
    let mut run = Running::start_logged(&st, &state, Duration::from_secs(180), &log2);
    run.wait_for("rows after the restart", |_| {
        recorded_rows(&d) >= rows + 100
    });
    let status = run.stop();
    let text = std::fs::read_to_string(&log2).unwrap_or_default();
    assert!(status.success(), "incline run again: {status}\n{text}");
    assert!(
        !text.contains("another device on the sensor") && !text.contains("calibrating the device"),
        "{text}"
    );
    let cp: serde_json::Value =
        serde_json::from_slice(&std::fs::read(state.join("checkpoints/trunk.json")).unwrap())
            .unwrap();
    assert_eq!(cp["calibration"]["device"], b);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn shimmer_device_over_a_pty_equals_the_offline_estimate() {
    // Stop, inquiry, calibration read-out, start; 51.2 Hz, calibrated.
    run_protocol("shimmer", "rate_hz = 51.2", &["--rate", "51.2"], 51.2);
}

#[test]
fn line_device_over_a_pty_equals_the_offline_estimate() {
    run_protocol(
        "line",
        "rate_hz = 100.0\n[sensor.settings]\ncolumns = [\"t\", \"ax\", \"ay\", \"az\"]\nrate_hz = 100.0",
        &["--rate", "100"],
        100.0,
    );
}

#[test]
fn unplug_and_replug_reconnects_within_two_seconds_and_counts_the_gap() {
    let d = tmp("dev-unplug");
    let _emu = Emulator::start(
        "xbus",
        &d.join("dev"),
        &["--unplug-at", "4", "--unplug-for", "1"],
    );
    let port = free_port();
    let st = serial_station(&d, &unique("unplug"), port, "xbus", "");
    let mut run = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    // Rows from before the unplug and at least 2 s after it.
    run.wait_for("estimates after the replug", |_| recorded_rows(&d) >= 700);
    let gaps = metric(&scrape(port), "incline_gaps_total{sensor=\"dev\"}");
    assert!(gaps >= 1.0, "incline_gaps_total = {gaps}");
    let status = run.stop();
    assert!(status.success(), "incline run: {status}");
    let rows = rows(&d.join("state/recordings/trunk.csv"));
    // The outage: one jump in the (continuous) station time, flagged.
    let (i, dt) = rows
        .windows(2)
        .enumerate()
        .map(|(i, w)| (i + 1, w[1][0] - w[0][0]))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    let flags = rows[i][16] as u32;
    assert!(
        flags & 4 != 0,
        "the first row after the outage is flagged as after a gap ({flags})"
    );
    // 1 s unplugged; the rest is the station noticing and reconnecting.
    assert!(
        dt > 1.0 && dt - 1.0 < 2.0,
        "outage in the recording {dt:.3} s for a 1 s unplug: reconnection took {:.3} s",
        dt - 1.0
    );
    eprintln!(
        "unplug 1 s: outage {dt:.3} s, reconnected {:.3} s after the replug",
        dt - 1.0
    );
    // The same unit again after the replug: noted once, at the start.
    let devices: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("state/devices/dev.json")).unwrap()).unwrap();
    let noted = devices["devices"].as_array().unwrap();
    assert_eq!(noted.len(), 1, "{devices}");
    assert_eq!(noted[0]["from_seq"], 0, "{devices}");
    // Still the same estimates as offline, across the reconnection.
    assert_offline_equals_station(&d, 100.0);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn one_percent_line_noise_is_counted_and_the_rest_decoded() {
    let d = tmp("dev-noise");
    let emu = Emulator::start("xbus", &d.join("dev"), &["--corrupt", "0.01"]);
    let port = free_port();
    let st = serial_station(&d, &unique("noise"), port, "xbus", "");
    let mut run = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    run.wait_for("300 estimates recorded", |_| recorded_rows(&d) >= 300);
    let status = run.stop();
    assert!(status.success(), "incline run: {status}");
    drop(emu);
    // The recorded bytes decoded again: corrupt frames counted by reason.
    let o = bin()
        .args(["decode", "--protocol", "xbus"])
        .arg(d.join("state/raw/dev.raw"))
        .arg("-o")
        .arg(d.join("decoded.csv"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("checksum"),
        "decode reports rejected frames: {err}"
    );
    assert_offline_equals_station(&d, 100.0);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn fake_hid_sensor_through_the_station_equals_the_offline_estimate() {
    let d = tmp("dev-hid");
    let port = free_port();
    let t = format!(
        "[station]\nname = \"{}\"\nstate_dir = \"state\"\nmetrics = \"127.0.0.1:{port}\"\n\n\
         [recording]\nrotate = \"never\"\ncompression = \"none\"\n\n\
         [[sensor]]\nname = \"dev\"\nkind = \"hid\"\nhid = \"fake\"\nrate_hz = 100.0\n\n\
         [[segment]]\nname = \"trunk\"\nsensor = \"dev\"\n",
        unique("hid")
    );
    let st = d.join("station.toml");
    std::fs::write(&st, t).unwrap();
    let mut run = Running::start(&st, &d.join("state"), Duration::from_secs(120));
    run.wait_for("300 estimates recorded", |_| recorded_rows(&d) >= 300);
    let status = run.stop();
    assert!(status.success(), "incline run: {status}");
    assert_offline_equals_station(&d, 100.0);
    let _ = std::fs::remove_dir_all(&d);
}
