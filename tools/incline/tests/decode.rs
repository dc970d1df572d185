#![allow(clippy::unwrap_used)]
//! `incline decode` run as a real process: a real Xbus capture, a Shimmer
//! capture made by the emulated device, a line-protocol file, raw
//! recordings of HID reports and of Xbus bytes, a stream without
//! acceleration, a corrupted capture and bad settings.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use incline_devices::hid_sensor::{HidSensorDecoder, HidSensorDevice, SENSOR_HUB_DESCRIPTOR};
use incline_devices::rawrec::{self, BlockKind, SessionHeader};
use incline_devices::shimmer::{
    ShimmerDecoder, ShimmerDevice, ShimmerDeviceConfig, ShimmerSettings,
};
use incline_devices::stream::{DeviceModel, DeviceSample, LinkState, Protocol};
use incline_devices::xbus::{self, data_type, DataId, Mtdata2Item, Mtdata2Value, Precision};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_incline"))
}

fn xbus_dir() -> Option<PathBuf> {
    let p = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/xbus"
    ));
    if p.join("1/output.bin").is_file() {
        Some(p)
    } else {
        eprintln!("skipped: no Xbus captures at {}", p.display());
        None
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("incline-decode-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn decode(protocol: &str, input: &Path, out: &Path, extra: &[&str]) -> Output {
    bin()
        .args(["decode", "--protocol", protocol])
        .arg(input)
        .arg("-o")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn decode_ok(protocol: &str, input: &Path, out: &Path, extra: &[&str]) -> (Csv, String) {
    let o = decode(protocol, input, out, extra);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "decode failed: {stderr}");
    (Csv::read(out), stderr)
}

struct Csv {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Csv {
    fn read(p: &Path) -> Self {
        let text = std::fs::read_to_string(p).unwrap();
        let mut lines = text.lines();
        let header = lines
            .next()
            .unwrap()
            .split(',')
            .map(str::to_string)
            .collect::<Vec<_>>();
        let rows: Vec<Vec<String>> = lines
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect();
        for r in &rows {
            assert_eq!(r.len(), header.len(), "{r:?}");
        }
        Csv { header, rows }
    }

    fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {:?}", self.header))
    }

    fn f(&self, row: usize, name: &str) -> f64 {
        let s = &self.rows[row][self.col(name)];
        s.parse()
            .unwrap_or_else(|_| panic!("row {row} {name}: {s:?}"))
    }

    fn opt(&self, row: usize, name: &str) -> Option<f64> {
        let s = &self.rows[row][self.col(name)];
        (!s.is_empty()).then(|| s.parse().unwrap())
    }

    fn vec3(&self, row: usize, names: [&str; 3]) -> [f64; 3] {
        names.map(|n| self.f(row, n))
    }
}

const ACC: [&str; 3] = ["ax", "ay", "az"];
const GYR: [&str; 3] = ["wx", "wy", "wz"];

/// Rows equal the samples exactly (bit for bit after reading the text back).
fn assert_rows_equal(csv: &Csv, samples: &[DeviceSample]) {
    assert_eq!(csv.rows.len(), samples.len());
    for (i, s) in samples.iter().enumerate() {
        assert_eq!(csv.f(i, "packet_counter") as u64, s.counter, "row {i}");
        assert_eq!(Some(csv.vec3(i, ACC)), s.acc, "row {i}");
        if let Some(g) = s.gyr {
            assert_eq!(csv.vec3(i, GYR), g, "row {i}");
        }
        if let Some(t) = s.device_time_s {
            assert_eq!(csv.f(i, "t"), t, "row {i}");
        }
        assert_eq!(csv.f(i, "missing_before") as u64, s.missing_before);
        assert_eq!(csv.f(i, "corrupt_before") == 1.0, s.corrupt_before);
    }
}

#[test]
fn xbus_capture_matches_the_golden_values() {
    let Some(dir) = xbus_dir() else { return };
    let d = tmp("xbus");
    let input = dir.join("1/output.bin");
    let out = d.join("x.csv");
    let (csv, stderr) = decode_ok("xbus", &input, &out, &[]);
    assert_eq!(
        csv.header,
        [
            "t",
            "packet_counter",
            "ax",
            "ay",
            "az",
            "wx",
            "wy",
            "wz",
            "missing_before",
            "corrupt_before"
        ]
    );
    assert_eq!(csv.rows.len(), 96);
    assert!(stderr.contains("96 samples"), "{stderr}");
    assert!(stderr.contains("rejected: none"), "{stderr}");
    // Spot checks against output.golden (einride xsens-go).
    assert_eq!(csv.f(0, "packet_counter"), 43398.0);
    assert_eq!(csv.f(0, "t"), 5170.3123);
    assert_eq!(
        csv.vec3(0, ACC),
        [
            -0.017374228686094284,
            -7.255744934082031,
            -1.209552526473999
        ]
    );
    assert_eq!(
        csv.vec3(0, GYR),
        [
            -0.002965700812637806,
            0.0022035164292901754,
            0.0017225710907950997
        ]
    );
    assert_eq!(csv.f(1, "packet_counter"), 43399.0);
    assert_eq!(
        csv.vec3(1, ACC),
        [
            0.028309723362326622,
            -9.659712791442871,
            -1.6273512840270996
        ]
    );
    // Every row as the library decodes the capture.
    let (samples, _) = xbus::decode_samples(&std::fs::read(&input).unwrap());
    assert_rows_equal(&csv, &samples);
    // Chunking does not matter.
    let out2 = d.join("x2.csv");
    decode_ok("xbus", &input, &out2, &["--chunk", "7"]);
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&out2).unwrap());
}

#[test]
fn a_corrupted_capture_keeps_the_intact_frames() {
    let Some(dir) = xbus_dir() else { return };
    let d = tmp("corrupt");
    let mut bytes = std::fs::read(dir.join("1/output.bin")).unwrap();
    let starts: Vec<usize> = bytes
        .windows(3)
        .enumerate()
        .filter(|(_, w)| *w == [0xFA, 0xFF, 0x36])
        .map(|(i, _)| i)
        .collect();
    assert!(starts.len() >= 96);
    for k in [10, 40, 70] {
        bytes[starts[k] + 12] ^= 0x5A;
    }
    let input = d.join("corrupt.bin");
    std::fs::write(&input, &bytes).unwrap();
    let out = d.join("c.csv");
    let (csv, stderr) = decode_ok("xbus", &input, &out, &[]);
    // Frame 70 is one of the capture's MTData2 messages without
    // Acceleration (PacketCounter 43468): two samples are lost, and the
    // counter shows three messages missing.
    assert_eq!(csv.rows.len(), 94);
    let (samples, rej) = xbus::decode_samples(&bytes);
    assert_eq!(rej.get("checksum"), 3);
    assert_rows_equal(&csv, &samples);
    assert!(stderr.contains("checksum 3"), "{stderr}");
    assert!(stderr.contains("gaps: 3 (3 samples missing)"), "{stderr}");
    let gaps: Vec<usize> = (0..csv.rows.len())
        .filter(|&i| csv.f(i, "missing_before") > 0.0)
        .collect();
    assert_eq!(gaps, [10, 38, 66]);
    assert_eq!(csv.f(10, "corrupt_before"), 1.0);
}

#[test]
fn a_stream_without_acceleration_fails_with_the_advice() {
    let d = tmp("noacc");
    let mut bytes = Vec::new();
    for c in 0..20u16 {
        let mut data = Vec::new();
        xbus::encode_mtdata2(
            &[Mtdata2Item {
                id: DataId(data_type::PACKET_COUNTER),
                value: Mtdata2Value::PacketCounter(c),
            }],
            &mut data,
        );
        xbus::encode_frame(xbus::mid::MTDATA2, &data, &mut bytes);
    }
    let input = d.join("counter-only.bin");
    std::fs::write(&input, &bytes).unwrap();
    let out = d.join("n.csv");
    let o = decode("xbus", &input, &out, &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("none carries Acceleration (0x4020): add Acceleration (0x4020)"),
        "{stderr}"
    );
    assert!(!out.exists(), "no output for a stream without acceleration");
}

#[test]
fn bad_input_and_settings_are_errors_naming_the_problem() {
    let d = tmp("bad");
    let out = d.join("o.csv");
    let o = decode("xbus", &d.join("missing.bin"), &out, &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.bin"));
    let input = d.join("empty.bin");
    std::fs::write(&input, b"").unwrap();
    for (args, needle) in [
        (vec!["--set", "colour=3"], "unknown field `colour`"),
        (vec!["--set", "rate_hz=0"], "rate_hz"),
        (vec!["--settings", "/nonexistent.toml"], "nonexistent.toml"),
    ] {
        let o = decode("xbus", &input, &out, &args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
    let settings = d.join("line.toml");
    std::fs::write(&settings, "columns = [\"t\", \"ax\", \"bogus\"]\n").unwrap();
    let o = decode(
        "line",
        &input,
        &out,
        &["--settings", settings.to_str().unwrap()],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("line.toml") && stderr.contains("bogus"),
        "{stderr}"
    );
    // An empty capture decodes nothing: an error, no file.
    let o = decode("xbus", &input, &out, &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no sample decoded"));
    // hid-sensor raw bytes need a descriptor.
    let o = decode("hid-sensor", &input, &out, &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--descriptor"));
    assert!(!out.exists());
}

#[test]
fn long_help_teaches() {
    let o = bin().args(["decode", "--help"]).output().unwrap();
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for needle in [
        "raw recording",
        "packet_counter",
        "missing_before",
        "--report-len",
        "Examples:",
        "advice",
    ] {
        assert!(help.contains(needle), "{needle}: {help}");
    }
}

fn motion(i: usize) -> ([f64; 3], [f64; 3]) {
    let t = i as f64 * 0.05;
    (
        [
            3.0 * t.sin(),
            -2.0 + 4.0 * (0.7 * t).cos(),
            9.81 * (0.3 * t).cos(),
        ],
        [
            0.5 * (1.3 * t).sin(),
            -0.8 * (0.4 * t).cos(),
            1.2 * (0.9 * t).sin(),
        ],
    )
}

#[test]
fn shimmer_capture_from_the_emulated_device() {
    let d = tmp("shimmer");
    let mut dev = ShimmerDevice::new(ShimmerDeviceConfig::default());
    let mut host = ShimmerDecoder::new(ShimmerSettings::default()).unwrap();
    // The configuration exchange in memory; the capture is what the
    // device sent from the moment the host connected.
    let mut capture = Vec::new();
    let mut live = Vec::new();
    let mut to_dev = Vec::new();
    host.on_connect(&mut to_dev);
    for _ in 0..50 {
        if to_dev.is_empty() {
            break;
        }
        let mut to_host = Vec::new();
        dev.on_host_bytes(&std::mem::take(&mut to_dev), &mut to_host);
        capture.extend_from_slice(&to_host);
        host.push(&to_host, &mut live, &mut to_dev);
    }
    assert_eq!(host.state(), LinkState::Streaming);
    let n = 300;
    for i in 0..n {
        let (a, g) = motion(i);
        let mut b = Vec::new();
        dev.encode_sample(a, Some(g), &mut b);
        capture.extend_from_slice(&b);
        host.push(&b, &mut live, &mut to_dev);
    }
    host.finish(&mut live);
    assert_eq!(live.len(), n);
    let input = d.join("shimmer.bin");
    std::fs::write(&input, &capture).unwrap();
    let out = d.join("s.csv");
    let (csv, stderr) = decode_ok("shimmer", &input, &out, &["--chunk", "100"]);
    assert!(stderr.contains("rejected: none"), "{stderr}");
    // Exactly what the live (configured) decoder delivered...
    assert_rows_equal(&csv, &live);
    // ... and the encoded motion within the resolution of the counts
    // (accel ~0.011 m/s^2, gyro ~0.00027 rad/s per count).
    for i in 0..n {
        let (a, g) = motion(i);
        let (ca, cg) = (csv.vec3(i, ACC), csv.vec3(i, GYR));
        for k in 0..3 {
            assert!((ca[k] - a[k]).abs() < 0.02, "{i}: {ca:?} vs {a:?}");
            assert!((cg[k] - g[k]).abs() < 0.001, "{i}: {cg:?} vs {g:?}");
        }
        assert!((csv.f(i, "t") - (12_345.0 + 640.0 * i as f64) / 32768.0).abs() < 1e-9);
    }
}

#[test]
fn line_protocol_file() {
    let d = tmp("line");
    let settings = d.join("line.toml");
    std::fs::write(
        &settings,
        "columns = [\"counter\", \"t\", \"ax\", \"ay\", \"az\"]\ntime_scale = 0.001\nacc_scale = 9.80665\nheader_lines = 1\n",
    )
    .unwrap();
    let mut text = String::from("n,ms,x,y,z\n");
    let mut expected = Vec::new();
    for i in 0..50u64 {
        if i == 20 {
            text.push_str("20,2000,0.1,oops,1.0\n"); // rejected: not a number
            continue;
        }
        let a = [0.001 * i as f64, -0.25, 1.0 - 0.003 * i as f64];
        text.push_str(&format!("{i},{},{},{},{}\n", i * 100, a[0], a[1], a[2]));
        expected.push((i, i as f64 * 0.1, a.map(|v| v * 9.80665)));
    }
    // The last line without its line end is decoded too.
    text.push_str("50,5000,0,0,1");
    expected.push((50, 5.0, [0.0, 0.0, 9.80665]));
    let input = d.join("arduino.txt");
    std::fs::write(&input, &text).unwrap();
    let out = d.join("l.csv");
    let (csv, stderr) = decode_ok(
        "line",
        &input,
        &out,
        &["--settings", settings.to_str().unwrap()],
    );
    assert!(stderr.contains("number 1"), "{stderr}");
    assert!(stderr.contains("gaps: 1 (1 samples missing)"), "{stderr}");
    assert_eq!(
        csv.header,
        [
            "t",
            "packet_counter",
            "ax",
            "ay",
            "az",
            "missing_before",
            "corrupt_before"
        ]
    );
    assert_eq!(csv.rows.len(), expected.len());
    for (i, (counter, t, a)) in expected.iter().enumerate() {
        assert_eq!(csv.f(i, "packet_counter") as u64, *counter);
        assert!((csv.f(i, "t") - t).abs() < 1e-12, "{i}");
        let ca = csv.vec3(i, ACC);
        for k in 0..3 {
            assert!((ca[k] - a[k]).abs() < 1e-12, "{i}: {ca:?} vs {a:?}");
        }
    }
    assert_eq!(csv.f(20, "missing_before"), 1.0);
    // --set overrides a key of the file: the same lines in g, read as m/s^2.
    let out2 = d.join("l2.csv");
    let (csv2, _) = decode_ok(
        "line",
        &input,
        &out2,
        &[
            "--settings",
            settings.to_str().unwrap(),
            "--set",
            "acc_scale=1",
        ],
    );
    assert_eq!(csv2.f(0, "az"), 1.0);
}

/// HID reports of `dev` for `n` samples, and the reference decoding.
fn hid_reports(
    dev: &mut HidSensorDevice,
    n: usize,
    phase: usize,
) -> (Vec<Vec<u8>>, Vec<DeviceSample>) {
    let mut reports = Vec::new();
    for i in 0..n {
        let (a, g) = motion(i + phase);
        let mut r = Vec::new();
        dev.encode_sample(a, Some(g), &mut r);
        reports.push(r);
    }
    let mut reference = HidSensorDecoder::new(dev.descriptor(), Default::default());
    let mut samples = Vec::new();
    for r in &reports {
        reference.push(r, &mut samples, &mut Vec::new());
    }
    assert_eq!(samples.len(), n);
    (reports, samples)
}

#[test]
fn raw_recording_of_hid_reports() {
    let d = tmp("hid");
    let mut file = Vec::new();
    let t0_unix: i64 = 1_700_000_000_000_000_000;
    let mut all = Vec::new();
    let mut hosts = Vec::new();
    // Two sessions (a station restart), with different devices: each
    // session's descriptor comes from its header.
    let devices = [
        HidSensorDevice::new(100.0),
        HidSensorDevice::with_descriptor(SENSOR_HUB_DESCRIPTOR.to_vec(), 100.0).unwrap(),
    ];
    for (s, mut dev) in devices.into_iter().enumerate() {
        let mut h = SessionHeader::new("hid-sensor");
        h.sensor = "trunk".into();
        h.source = "hidraw /dev/hidraw3".into();
        h.hid_descriptor = Some(dev.descriptor().to_vec());
        let base_mono = 5_000_000_000 * s as u64;
        let base_unix = t0_unix + 3_600_000_000_000 * s as i64;
        rawrec::encode_session(&h, base_mono, base_unix, &mut file);
        rawrec::encode_block(BlockKind::Connected, base_mono, base_unix, b"", &mut file);
        let (reports, samples) = hid_reports(&mut dev, 40, 100 * s);
        for (i, r) in reports.iter().enumerate() {
            let dt = 10_000_000 * (i as u64 + 1);
            rawrec::encode_block(
                BlockKind::FromDevice,
                base_mono + dt,
                base_unix + dt as i64,
                r,
                &mut file,
            );
            hosts.push((base_unix + dt as i64) as f64 * 1e-9);
        }
        all.extend(samples);
        rawrec::encode_block(
            BlockKind::Disconnected,
            base_mono,
            base_unix,
            b"unplugged",
            &mut file,
        );
    }
    // A crash in the middle of a block: a torn tail.
    let mut torn = Vec::new();
    rawrec::encode_block(
        BlockKind::FromDevice,
        1,
        1,
        &[1, 2, 3, 4, 5, 6, 7, 8],
        &mut torn,
    );
    file.extend_from_slice(&torn[..20]);
    let input = d.join("trunk.raw");
    std::fs::write(&input, &file).unwrap();
    let out = d.join("h.csv");
    let (csv, stderr) = decode_ok("hid-sensor", &input, &out, &[]);
    assert!(stderr.contains("2 sessions"), "{stderr}");
    assert!(stderr.contains("torn tail 20 bytes"), "{stderr}");
    assert!(csv
        .header
        .ends_with(&["host_s".to_string(), "session".to_string()]));
    assert_eq!(csv.rows.len(), 80);
    for (i, s) in all.iter().enumerate() {
        assert_eq!(Some(csv.vec3(i, ACC)), s.acc, "row {i}");
        assert_eq!(csv.f(i, "packet_counter") as u64, s.counter, "row {i}");
        assert_eq!(csv.f(i, "host_s"), hosts[i], "row {i}");
        // No device clock: t is the host time.
        assert_eq!(csv.f(i, "t"), hosts[i], "row {i}");
        assert_eq!(csv.f(i, "session") as usize, i / 40);
        let (a, _) = motion(i % 40 + 100 * (i / 40));
        let ca = csv.vec3(i, ACC);
        for k in 0..3 {
            // 16-bit fields in 10^-2 g (0.098 m/s^2) or finer.
            assert!((ca[k] - a[k]).abs() < 0.05, "{i}: {ca:?} vs {a:?}");
        }
    }

    // The same reports as raw bytes, with the descriptor as a hex file.
    let mut dev = HidSensorDevice::new(100.0);
    let (reports, samples) = hid_reports(&mut dev, 40, 0);
    let raw: Vec<u8> = reports.concat();
    let input = d.join("reports.bin");
    std::fs::write(&input, &raw).unwrap();
    let desc = d.join("descriptor.hex");
    let hex: String = dev
        .descriptor()
        .iter()
        .map(|b| format!("{b:02x} "))
        .collect();
    std::fs::write(&desc, hex).unwrap();
    for extra in [
        vec!["--descriptor", desc.to_str().unwrap()],
        vec![
            "--descriptor",
            desc.to_str().unwrap(),
            "--report-len",
            &reports[0].len().to_string(),
        ],
    ] {
        let (csv, _) = decode_ok("hid-sensor", &input, &d.join("r.csv"), &extra);
        assert!(!csv.header.contains(&"host_s".to_string()));
        assert_rows_equal(&csv, &samples);
        // No clock, no host time, no rate: t is empty.
        assert_eq!(csv.opt(0, "t"), None);
    }
}

#[test]
fn raw_recording_of_xbus_reads_as_the_capture() {
    let Some(dir) = xbus_dir() else { return };
    let d = tmp("xbus-raw");
    let bytes = std::fs::read(dir.join("1/output.bin")).unwrap();
    let mut file = Vec::new();
    let mut h = SessionHeader::new("xbus");
    h.settings_toml = "configure = true\nrate_hz = 100\n".into();
    rawrec::encode_session(&h, 0, 0, &mut file);
    rawrec::encode_block(BlockKind::Connected, 0, 0, b"", &mut file);
    rawrec::encode_block(
        BlockKind::ToDevice,
        0,
        0,
        &[0xFA, 0xFF, 0x30, 0x00, 0xD1],
        &mut file,
    );
    // Reads of uneven sizes, 1 ms apart.
    let mut pos = 0;
    let mut k = 0u64;
    while pos < bytes.len() {
        let n = (37 + 91 * k as usize % 300).min(bytes.len() - pos);
        k += 1;
        let t = 1_000_000 * k;
        rawrec::encode_block(
            BlockKind::FromDevice,
            t,
            t as i64,
            &bytes[pos..pos + n],
            &mut file,
        );
        pos += n;
    }
    let input = d.join("x.raw");
    std::fs::write(&input, &file).unwrap();
    let (csv, stderr) = decode_ok("xbus", &input, &d.join("x.csv"), &[]);
    assert!(stderr.contains("1 sessions"), "{stderr}");
    assert!(stderr.contains("ignored"), "{stderr}");
    let (samples, _) = xbus::decode_samples(&bytes);
    assert_rows_equal(&csv, &samples);
    assert!((0..csv.rows.len()).all(|i| csv.f(i, "host_s") > 0.0));
    // The wrong protocol for the recording is an error that says which.
    let o = decode("shimmer", &input, &d.join("y.csv"), &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--protocol xbus"));
}

#[test]
fn precision_round_trips_in_the_text() {
    // The Display of an f64 reads back to the same value: what the decode
    // output relies on (checked on values of each Xbus precision).
    for p in [Precision::Float32, Precision::Fp1220, Precision::Fp1632] {
        let mut b = Vec::new();
        p.write(-7.255744934082031, &mut b);
        let v = p.read(&b).unwrap();
        assert_eq!(format!("{v}").parse::<f64>().unwrap(), v);
    }
}
