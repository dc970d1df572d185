//! Xbus (Xsens MTi): the real captures of `../shared/data/xbus` decoded
//! exactly as their golden files say, incremental framing, resync after
//! damage, the configuration exchange with the emulated device, and no panic
//! on arbitrary bytes.

use incline_sim::rng::Rng;
use std::path::PathBuf;

use incline_devices::stream::{DeviceModel, DeviceSample, LinkState, Protocol, Rejections};
use incline_devices::xbus::{
    self, data_type, decode_messages, encode_frame, encode_mtdata2, mid, parse_mtdata2,
    parse_output_configuration, DataId, Mtdata2Item, Mtdata2Value, OutputConfigItem, Precision,
    XbusDecoder, XbusDevice, XbusSettings,
};
use proptest::prelude::*;

fn data_dir() -> Option<PathBuf> {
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

fn read(dir: &std::path::Path, name: &str) -> Vec<u8> {
    std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn read_text(dir: &std::path::Path, name: &str) -> String {
    String::from_utf8(read(dir, name)).expect("utf-8")
}

/// A golden value: a float compared bit for bit after parsing, or text.
#[derive(Debug)]
enum Val {
    F(f64),
    S(String),
}

/// RFC 3339 with nanoseconds, trailing zeros trimmed (Go's RFC3339Nano).
fn rfc3339_nano(t: &xbus::UtcTime) -> String {
    let mut s = format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}",
        t.year, t.month, t.day, t.hour, t.minute, t.second
    );
    if t.ns != 0 {
        let frac = format!("{:09}", t.ns);
        s.push('.');
        s.push_str(frac.trim_end_matches('0'));
    }
    s.push('Z');
    s
}

/// The value lines the golden file prints for `item`: `(label, value)`,
/// with an empty label for scalars.
fn golden_lines(item: &Mtdata2Item) -> Vec<(String, Val)> {
    use Mtdata2Value as V;
    let labelled = |labels: &[&str], v: &[f64]| -> Vec<(String, Val)> {
        labels
            .iter()
            .zip(v)
            .map(|(l, x)| (l.to_string(), Val::F(*x)))
            .collect()
    };
    let s = |x: String| vec![(String::new(), Val::S(x))];
    match &item.value {
        V::Acceleration(v)
        | V::DeltaV(v)
        | V::RateOfTurn(v)
        | V::EulerAngles(v)
        | V::VelocityXyz(v)
        | V::FreeAcceleration(v)
        | V::MagneticField(v) => labelled(&["X", "Y", "Z"], v),
        V::DeltaQ(v) | V::Quaternion(v) => labelled(&["Q0", "Q1", "Q2", "Q3"], v),
        V::LatLon(v) => labelled(&["Lat", "Lon"], v),
        V::AltitudeEllipsoid(v) | V::Temperature(v) => vec![(String::new(), Val::F(*v))],
        V::PacketCounter(c) => s(c.to_string()),
        V::SampleTimeFine(t) => s(t.to_string()),
        V::StatusWord(w) => s(format!("{w:032b}")),
        V::StatusByte(b) => s(format!("{b:08b}")),
        V::UtcTime(t) => s(rfc3339_nano(t)),
        V::GnssPvtData(g) => [
            ("ITOW", g.itow.to_string()),
            ("Year", g.year.to_string()),
            ("Month", g.month.to_string()),
            ("Day", g.day.to_string()),
            ("Hour", g.hour.to_string()),
            ("Min", g.min.to_string()),
            ("Sec", g.sec.to_string()),
            ("Valid", g.valid.to_string()),
            ("TAcc", g.t_acc.to_string()),
            ("Nano", g.nano.to_string()),
            ("FixType", g.fix_type.to_string()),
            ("Flags", g.flags.to_string()),
            ("NumSV", g.num_sv.to_string()),
            ("Reserved1", g.reserved1.to_string()),
            ("Lon", g.lon.to_string()),
            ("Lat", g.lat.to_string()),
            ("Height", g.height.to_string()),
            ("HMSL", g.h_msl.to_string()),
            ("HAcc", g.h_acc.to_string()),
            ("VAcc", g.v_acc.to_string()),
            ("VelN", g.vel_n.to_string()),
            ("VelE", g.vel_e.to_string()),
            ("VelD", g.vel_d.to_string()),
            ("GSpeed", g.g_speed.to_string()),
            ("HeadMot", g.head_mot.to_string()),
            ("SAcc", g.s_acc.to_string()),
            ("HeadAcc", g.head_acc.to_string()),
            ("HeadVeh", g.head_veh.to_string()),
            ("GDOP", g.gdop.to_string()),
            ("PDOP", g.pdop.to_string()),
            ("TDOP", g.tdop.to_string()),
            ("VDOP", g.vdop.to_string()),
            ("HDOP", g.hdop.to_string()),
            ("NDOP", g.ndop.to_string()),
            ("EDOP", g.edop.to_string()),
        ]
        .into_iter()
        .map(|(l, v)| (l.to_string(), Val::S(v)))
        .collect(),
        other => panic!("no golden format for {other:?}"),
    }
}

#[derive(Default, Debug)]
struct GoldenCounts {
    messages: usize,
    items: usize,
    floats: usize,
    other_values: usize,
}

/// Compares every MTData2 message of `N/output.bin` with `N/output.golden`.
fn check_output_golden(dir: &std::path::Path, n: u32) -> GoldenCounts {
    let bin = read(dir, &format!("{n}/output.bin"));
    let golden = read_text(dir, &format!("{n}/output.golden"));
    let (messages, rejections) = decode_messages(&bin);
    assert_eq!(rejections.total(), 0, "capture {n}: {rejections}");
    let blocks: Vec<&str> = golden
        .split("\n\n")
        .filter(|b| !b.trim().is_empty())
        .collect();
    let mtdata2: Vec<_> = messages.iter().filter(|m| m.mid == mid::MTDATA2).collect();
    assert_eq!(mtdata2.len(), blocks.len(), "capture {n}: message count");
    let mut counts = GoldenCounts::default();
    for (k, (m, block)) in mtdata2.iter().zip(&blocks).enumerate() {
        let mut rej = Rejections::default();
        let items = parse_mtdata2(&m.data, &mut rej);
        assert_eq!(rej.total(), 0);
        // Re-encoding gives the very same bytes (all four precisions).
        let mut again = Vec::new();
        encode_mtdata2(&items, &mut again);
        assert_eq!(again, m.data, "capture {n} message {k}: re-encoding");
        let mut lines = block.lines();
        for item in &items {
            let header = lines.next().expect("header line");
            assert_eq!(
                header,
                format!("{}:", item.id.name()),
                "capture {n} message {k}"
            );
            counts.items += 1;
            for (label, val) in golden_lines(item) {
                let line = lines.next().expect("value line");
                let text = line
                    .strip_prefix("  ")
                    .unwrap_or_else(|| panic!("value line {line:?}"));
                let text = if label.is_empty() {
                    text
                } else {
                    text.strip_prefix(&format!("{label}:"))
                        .unwrap_or_else(|| panic!("{line:?} lacks {label}"))
                };
                match val {
                    Val::F(x) => {
                        let g: f64 = text.parse().expect("float");
                        assert_eq!(
                            g.to_bits(),
                            x.to_bits(),
                            "capture {n} message {k} {} {label}: golden {text}, decoded {x:?}",
                            item.id.name()
                        );
                        counts.floats += 1;
                    }
                    Val::S(s) => {
                        assert_eq!(text, s, "capture {n} message {k} {}", item.id.name());
                        counts.other_values += 1;
                    }
                }
            }
        }
        assert_eq!(
            lines.next(),
            None,
            "capture {n} message {k}: golden has more"
        );
        counts.messages += 1;
    }
    counts
}

#[test]
fn captures_reproduce_output_golden_exactly() {
    let Some(dir) = data_dir() else { return };
    for n in 1..=3 {
        let c = check_output_golden(&dir, n);
        eprintln!(
            "capture {n}: {} messages, {} items, {} floats bit-equal, {} other values equal",
            c.messages, c.items, c.floats, c.other_values
        );
        assert_eq!(c.messages, 100);
    }
}

#[test]
fn captures_reproduce_messages_golden() {
    let Some(dir) = data_dir() else { return };
    for n in 1..=3 {
        let bin = read(&dir, &format!("{n}/output.bin"));
        let golden = read_text(&dir, &format!("{n}/messages.golden"));
        let (messages, rejections) = decode_messages(&bin);
        assert_eq!(rejections.total(), 0);
        let lines: Vec<&str> = golden.lines().filter(|l| !l.is_empty()).collect();
        assert_eq!(messages.len(), lines.len(), "capture {n}");
        let mut all = Vec::new();
        for (m, line) in messages.iter().zip(&lines) {
            let mut frame = Vec::new();
            m.encode(&mut frame);
            let hex: String = frame.iter().map(|b| format!("{b:02x}")).collect();
            assert_eq!(hex, *line, "capture {n}");
            // MID and length as the frame header says.
            assert_eq!(frame[2], m.mid);
            assert_eq!(usize::from(frame[3]), m.data.len());
            all.extend_from_slice(&frame);
        }
        assert_eq!(all, bin, "capture {n}: frames cover the whole capture");
    }
}

#[test]
fn captures_reproduce_outputconfig_golden() {
    let Some(dir) = data_dir() else { return };
    for n in 1..=3 {
        let bin = read(&dir, &format!("{n}/outputconfig.bin"));
        let golden = read_text(&dir, &format!("{n}/outputconfig.golden"));
        let items = parse_output_configuration(&bin).expect("multiple of 4");
        let mut expected = String::new();
        for it in &items {
            expected.push_str(&format!("{}:\n", it.id.name()));
            match it.rate_hz() {
                None => expected.push_str("  Max\n"),
                Some(r) => expected.push_str(&format!("  {r} Hz\n")),
            }
        }
        assert_eq!(expected.trim_end(), golden.trim_end(), "capture {n}");
        assert_eq!(items.len(), 13);
        let mut again = Vec::new();
        xbus::encode_output_configuration(&items, &mut again);
        assert_eq!(again, bin);
    }
}

#[test]
fn captures_give_samples_without_gaps() {
    let Some(dir) = data_dir() else { return };
    for n in 1..=3 {
        let bin = read(&dir, &format!("{n}/output.bin"));
        let (samples, rejections) = xbus::decode_samples(&bin);
        assert_eq!(rejections.total(), 0);
        // 4 of the 100 messages are GNSS-only.
        assert_eq!(samples.len(), 96, "capture {n}");
        for w in samples.windows(2) {
            assert!(w[1].counter > w[0].counter);
            assert_eq!(w[1].missing_before, 0);
            let dt = w[1].device_time_s.expect("time") - w[0].device_time_s.expect("time");
            assert!(
                (dt - 0.01).abs() < 1e-9 || (dt - 0.02).abs() < 1e-9,
                "dt {dt}"
            );
        }
        for s in &samples {
            let a = s.acc.expect("acc");
            let g = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
            assert!(g > 7.0 && g < 11.0, "|a| {g}");
            assert!(s.gyr.is_some());
            assert!(!s.corrupt_before);
        }
        let mut dec = XbusDecoder::passive();
        let mut out = Vec::new();
        dec.push(&bin, &mut out, &mut Vec::new());
        assert_eq!(dec.rate_hz(), Some(100.0));
        assert_eq!(dec.advice(), None);
    }
}

fn decode_in_chunks(
    bytes: &[u8],
    sizes: &mut dyn FnMut() -> usize,
) -> (Vec<DeviceSample>, Rejections) {
    let mut dec = XbusDecoder::passive();
    let mut out = Vec::new();
    let mut to_dev = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let n = sizes().clamp(1, bytes.len() - i);
        dec.push(&bytes[i..i + n], &mut out, &mut to_dev);
        i += n;
    }
    dec.finish(&mut out);
    assert!(to_dev.is_empty(), "a passive decoder writes nothing");
    (out, dec.rejections().clone())
}

/// `n` emulated samples; returns the stream and each frame's byte range.
fn emulated_stream(device: &mut XbusDevice, n: usize) -> (Vec<u8>, Vec<std::ops::Range<usize>>) {
    let mut bytes = Vec::new();
    let mut ranges = Vec::new();
    for k in 0..n {
        let t = k as f64 * 0.01;
        let start = bytes.len();
        device.encode_sample(
            [t.sin(), 9.80665 * t.cos(), -0.5 + 0.001 * k as f64],
            Some([0.1 * t.cos(), -0.2, 0.3 * t.sin()]),
            &mut bytes,
        );
        ranges.push(start..bytes.len());
    }
    (bytes, ranges)
}

#[test]
fn chunking_never_changes_the_result() {
    let mut device = XbusDevice::new();
    let (mut bytes, _) = emulated_stream(&mut device, 300);
    // Garbage in front, in the middle (with fake preambles) and at the end.
    let mut garbage = vec![0x00, 0xFA, 0x12, 0xFA, 0xFF, 0x36, 0x05, 1, 2];
    garbage.extend_from_slice(&bytes[..7]);
    bytes.splice(0..0, garbage.iter().copied());
    bytes.splice(2000..2000, [0xFA, 0xFF, 0xFF, 0x07, 0xD0, 0xAA, 0xFA]);
    bytes.extend_from_slice(&[0xFA, 0xFF, 0x36]);
    let whole = decode_in_chunks(&bytes, &mut || usize::MAX);
    let single = decode_in_chunks(&bytes, &mut || 1);
    let mut rng = Rng::new(7);
    let random = decode_in_chunks(&bytes, &mut || 1 + rng.below(97) as usize);
    assert_eq!(whole, single);
    assert_eq!(whole, random);
    assert!(whole.0.len() >= 299, "{} samples", whole.0.len());
    assert!(whole.1.get("garbage_bytes") > 0 && whole.1.get("truncated") > 0);
}

#[test]
fn garbage_before_and_between_frames_is_skipped_and_counted() {
    let mut device = XbusDevice::new();
    let mut bytes = b"hello MTi\r\n".to_vec();
    let mut expected = 0;
    for k in 0..50 {
        device.encode_sample([0.0, 0.0, 9.8], None, &mut bytes);
        expected += 1;
        if k % 7 == 3 {
            bytes.extend_from_slice(&[0xFA, 0x00, 0xFF, 0xFA, 0xFA]);
        }
    }
    let (samples, rej) = xbus::decode_samples(&bytes);
    assert_eq!(samples.len(), expected);
    assert_eq!(rej.get("checksum") + rej.get("length"), 0);
    assert!(rej.get("garbage_bytes") >= 11);
    let marked: Vec<u64> = samples
        .iter()
        .filter(|s| s.corrupt_before)
        .map(|s| s.counter)
        .collect();
    // The first sample follows the text; each garbage burst marks the next.
    assert_eq!(marked, vec![0, 4, 11, 18, 25, 32, 39, 46]);
    assert!(samples.iter().all(|s| s.missing_before == 0));
}

#[test]
fn an_intact_frame_inside_a_damaged_one_is_found() {
    let mut a = Vec::new();
    encode_frame(
        mid::MTDATA2,
        &[
            0x10, 0x20, 2, 0, 78, 0x40, 0x20, 12, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
        ],
        &mut a,
    );
    let mut good = Vec::new();
    let mut dev = XbusDevice::new();
    dev.set_packet_counter(77);
    dev.encode_sample([1.0, 2.0, 3.0], None, &mut good);
    // A header claiming a long body, with the good frame inside it.
    let mut bytes = vec![0xFA, 0xFF, 0x36, 0xF0];
    bytes.extend_from_slice(&good);
    bytes.extend_from_slice(&a);
    let (samples, rej) = xbus::decode_samples(&bytes);
    assert_eq!(
        samples.iter().map(|s| s.counter).collect::<Vec<_>>(),
        vec![77, 78]
    );
    assert_eq!(samples[0].acc, Some([1.0, 2.0, 3.0]));
    assert_eq!(rej.get("truncated"), 1, "{rej}");
    // An extended-length header beyond the maximum is a length rejection.
    let mut bytes = vec![0xFA, 0xFF, 0x36, 0xFF, 0x40, 0x00];
    bytes.extend_from_slice(&good);
    let (samples, rej) = xbus::decode_samples(&bytes);
    assert_eq!(samples.len(), 1);
    assert_eq!(rej.get("length"), 1);
}

#[test]
fn extended_length_frames_round_trip() {
    let data: Vec<u8> = (0..600u32).map(|i| (i * 7) as u8).collect();
    let mut frame = Vec::new();
    encode_frame(0x20, &data, &mut frame);
    assert_eq!(&frame[..6], &[0xFA, 0xFF, 0x20, 0xFF, 0x02, 0x58]);
    let (msgs, rej) = decode_messages(&frame);
    assert_eq!(rej.total(), 0);
    assert_eq!(msgs.len(), 1);
    assert_eq!(msgs[0].data, data);
    assert_eq!(frame.iter().skip(1).fold(0u8, |a, b| a.wrapping_add(*b)), 0);
}

#[test]
fn one_percent_corruption_loses_only_the_corrupted_frames() {
    let mut device = XbusDevice::new();
    device.set_packet_counter(65_000); // wraps during the run
    let n = 20_000;
    let (clean, ranges) = emulated_stream(&mut device, n);
    let (reference, rej) = xbus::decode_samples(&clean);
    assert_eq!(rej.total(), 0);
    assert_eq!(reference.len(), n);
    let mut bytes = clean.clone();
    let mut rng = Rng::new(0x1234_5678_9ABC_DEF1);
    let mut corrupted = vec![false; bytes.len()];
    let hits = bytes.len() / 100;
    for _ in 0..hits {
        let i = rng.below(bytes.len() as u64) as usize;
        bytes[i] ^= 1 + rng.below(255) as u8;
        corrupted[i] = true;
    }
    let damaged: Vec<bool> = ranges
        .iter()
        .map(|r| corrupted[r.clone()].iter().any(|c| *c))
        .collect();
    let n_damaged = damaged.iter().filter(|d| **d).count();
    let mut sizes = Rng::new(99);
    let (samples, rej) = decode_in_chunks(&bytes, &mut || 1 + sizes.below(300) as usize);
    let by_counter: std::collections::HashMap<u64, &DeviceSample> =
        samples.iter().map(|s| (s.counter, s)).collect();
    let mut recovered = 0;
    for (k, r) in reference.iter().enumerate() {
        if damaged[k] {
            continue;
        }
        let s = by_counter
            .get(&r.counter)
            .unwrap_or_else(|| panic!("intact frame {k} (counter {}) lost", r.counter));
        assert_eq!(s.acc, r.acc);
        assert_eq!(s.gyr, r.gyr);
        assert_eq!(s.device_time_s, r.device_time_s);
        // The 8-bit checksum lets about 1 in 256 doubly damaged frames
        // through; the sample after a rejected one is marked.
        if k > 0 && damaged[k - 1] && !by_counter.contains_key(&(r.counter - 1)) {
            assert!(s.corrupt_before, "frame {k} follows a damaged one");
        }
        recovered += 1;
    }
    let first = reference[0].counter;
    let collisions = samples
        .iter()
        .filter(|s| {
            let k = (s.counter - first) as usize;
            k >= n || damaged[k]
        })
        .count();
    assert!(
        collisions <= n_damaged / 100,
        "{collisions} damaged frames accepted"
    );
    let rejected_frames = rej.get("checksum") + rej.get("mtdata2_item");
    eprintln!(
        "{n} frames, {n_damaged} damaged, {recovered} intact all recovered, {} decoded \
         ({collisions} damaged ones passed the checksum); rejections: {rej}",
        samples.len()
    );
    assert_eq!(recovered, n - n_damaged);
    assert!(n_damaged > n / 10);
    // Nearly every damaged frame is rejected (some lose their preamble and
    // count as garbage bytes only).
    assert!(rejected_frames as usize >= n_damaged * 8 / 10, "{rej}");
    // The counter stays monotonic and the gaps are reported.
    for w in samples.windows(2) {
        assert!(w[1].counter > w[0].counter);
        assert_eq!(w[1].missing_before, w[1].counter - w[0].counter - 1);
    }
}

/// Shuttles bytes between host and device until quiet; returns the samples.
fn exchange(
    host: &mut XbusDecoder,
    device: &mut XbusDevice,
    to_device: &mut Vec<u8>,
) -> Vec<DeviceSample> {
    let mut out = Vec::new();
    for _ in 0..20 {
        if to_device.is_empty() {
            break;
        }
        let mut to_host = Vec::new();
        device.on_host_bytes(&std::mem::take(to_device), &mut to_host);
        host.push(&to_host, &mut out, to_device);
    }
    out
}

#[test]
fn configuration_exchange_reaches_streaming_and_round_trips_samples() {
    for precision in [
        Precision::Float32,
        Precision::Fp1220,
        Precision::Fp1632,
        Precision::Float64,
    ] {
        let settings = XbusSettings {
            rate_hz: 200,
            precision,
            temperature: true,
            ..XbusSettings::default()
        };
        let mut host = XbusDecoder::new(settings);
        let mut device = XbusDevice::new();
        // The device streams its old configuration while being configured.
        let mut to_device = Vec::new();
        host.on_connect(&mut to_device);
        assert_eq!(host.state(), LinkState::Configuring);
        let mut early = Vec::new();
        device.encode_sample([9.0, 0.0, 0.0], None, &mut early);
        let mut out = Vec::new();
        host.push(&early, &mut out, &mut to_device);
        assert!(out.is_empty());
        assert_eq!(host.ignored_while_configuring(), 1);
        let samples = exchange(&mut host, &mut device, &mut to_device);
        assert!(samples.is_empty());
        assert_eq!(host.state(), LinkState::Streaming, "{precision:?}");
        assert!(device.is_streaming());
        assert_eq!(device.rate_hz(), 200.0);
        assert_eq!(host.rate_hz(), Some(200.0));
        // It said who it is on the way (ReqDID in configuration mode).
        assert_eq!(
            host.device_id(),
            Some(format!("xsens-{:08X}", xbus::EMULATED_DEVICE_ID).as_str())
        );
        let cfg: Vec<u16> = device
            .output_configuration()
            .iter()
            .map(|c| c.id.0)
            .collect();
        let p = precision.bits();
        assert_eq!(
            cfg,
            vec![0x1020, 0x1060, 0x4020 | p, 0x8020 | p, 0x0810 | p]
        );
        // Samples come back within the precision's resolution.
        let mut bytes = Vec::new();
        let mut sent = Vec::new();
        for k in 0..50 {
            let acc = [0.123456789 * k as f64, -9.80665, 1.0 / 3.0];
            let gyr = [1e-3, -2.5, std::f64::consts::PI];
            device.encode_sample(acc, Some(gyr), &mut bytes);
            sent.push((acc, gyr));
        }
        host.push(&bytes, &mut out, &mut to_device);
        assert!(to_device.is_empty());
        assert_eq!(out.len(), 50);
        for (k, (s, (acc, gyr))) in out.iter().zip(&sent).enumerate() {
            let a = s.acc.expect("acc");
            let g = s.gyr.expect("gyr");
            for (x, y) in a.iter().zip(acc).chain(g.iter().zip(gyr)) {
                let tol = precision.resolution(*y) / 2.0 + f64::EPSILON;
                assert!((x - y).abs() <= tol, "{precision:?}: {x} vs {y}");
            }
            assert_eq!(s.temperature_c, Some(25.0));
            assert_eq!(s.missing_before, 0);
            let t = s.device_time_s.expect("time");
            let t0 = out[0].device_time_s.expect("time");
            assert!((t - t0 - k as f64 / 200.0).abs() < 1e-9);
        }
        assert_eq!(host.rejections().total(), 0);
        assert_eq!(host.advice(), None);
    }
}

#[test]
fn device_answers_inquiries() {
    let mut device = XbusDevice::new().in_config_mode();
    assert!(!device.is_streaming());
    let mut req = Vec::new();
    encode_frame(mid::REQ_DID, &[], &mut req);
    encode_frame(mid::REQ_FW_REV, &[], &mut req);
    encode_frame(mid::SET_OUTPUT_CONFIGURATION, &[], &mut req);
    encode_frame(0x77, &[], &mut req);
    let mut to_host = Vec::new();
    device.on_host_bytes(&req, &mut to_host);
    let (msgs, rej) = decode_messages(&to_host);
    assert_eq!(rej.total(), 0);
    let mids: Vec<u8> = msgs.iter().map(|m| m.mid).collect();
    assert_eq!(
        mids,
        vec![
            mid::DEVICE_ID,
            mid::FIRMWARE_REV,
            mid::SET_OUTPUT_CONFIGURATION_ACK,
            mid::ERROR
        ]
    );
    assert_eq!(msgs[0].data, xbus::EMULATED_DEVICE_ID.to_be_bytes());
    assert_eq!(
        parse_output_configuration(&msgs[2].data).map(|c| c.len()),
        Some(4)
    );
    assert_eq!(msgs[3].data, vec![4]);
    // Nothing is streamed in configuration mode.
    let mut out = Vec::new();
    device.encode_sample([0.0; 3], None, &mut out);
    assert!(out.is_empty());
}

#[test]
fn sixteen_bit_counter_wrap_is_unwrapped() {
    let mut device = XbusDevice::new();
    device.set_packet_counter(65_530);
    device.set_sample_time_fine(u32::MAX - 250);
    let (bytes, _) = emulated_stream(&mut device, 20);
    let (samples, _) = xbus::decode_samples(&bytes);
    let counters: Vec<u64> = samples.iter().map(|s| s.counter).collect();
    assert_eq!(counters, (65_530..65_550).collect::<Vec<u64>>());
    for w in samples.windows(2) {
        let dt = w[1].device_time_s.expect("t") - w[0].device_time_s.expect("t");
        assert!((dt - 0.01).abs() < 1e-9, "SampleTimeFine wrap: dt {dt}");
    }
    // A lost sample across the wrap is reported.
    let mut dev = XbusDevice::new();
    dev.set_packet_counter(65_535);
    let mut bytes = Vec::new();
    dev.encode_sample([0.0; 3], None, &mut bytes);
    dev.encode_sample([0.0; 3], None, &mut Vec::new()); // counter 0 lost
    dev.encode_sample([0.0; 3], None, &mut bytes);
    let (samples, _) = xbus::decode_samples(&bytes);
    assert_eq!(samples[1].counter, 65_537);
    assert_eq!(samples[1].missing_before, 1);
}

#[test]
fn an_error_during_configuration_fails_with_the_code_explained() {
    let mut host = XbusDecoder::new(XbusSettings::default());
    let mut to_device = Vec::new();
    host.on_connect(&mut to_device);
    let mut reply = Vec::new();
    encode_frame(mid::GO_TO_CONFIG_ACK, &[], &mut reply);
    encode_frame(mid::ERROR, &[33], &mut reply);
    let mut out = Vec::new();
    to_device.clear();
    host.push(&reply, &mut out, &mut to_device);
    match host.state() {
        LinkState::Failed(m) => {
            assert!(
                m.contains("SetOutputConfiguration") && m.contains("33"),
                "{m}"
            );
            assert!(m.contains("invalid parameter"), "{m}");
        }
        s => panic!("{s:?}"),
    }
    // The emulator accepts the highest rate the settings allow.
    let mut host = XbusDecoder::new(XbusSettings {
        rate_hz: 2000,
        ..XbusSettings::default()
    });
    let mut device = XbusDevice::new();
    let mut to_device = Vec::new();
    host.on_connect(&mut to_device);
    exchange(&mut host, &mut device, &mut to_device);
    assert_eq!(host.state(), LinkState::Streaming);
}

/// A device that answers ReqDID with an error still streams, without an
/// identifier; an 8-byte DeviceID reads as 16 hex digits; a reconnection
/// forgets the identifier until the device says it again.
#[test]
fn the_device_identifier_is_asked_for_and_optional() {
    let configured = |reply_to_did: &dyn Fn(&mut Vec<u8>)| {
        let mut host = XbusDecoder::new(XbusSettings::default());
        let mut to_device = Vec::new();
        host.on_connect(&mut to_device);
        let mut reply = Vec::new();
        encode_frame(mid::GO_TO_CONFIG_ACK, &[], &mut reply);
        encode_frame(mid::SET_OUTPUT_CONFIGURATION_ACK, &[], &mut reply);
        let mut out = Vec::new();
        to_device.clear();
        host.push(&reply, &mut out, &mut to_device);
        let mut did = Vec::new();
        encode_frame(mid::REQ_DID, &[], &mut did);
        // The output configuration, then (on its acknowledgement) ReqDID.
        assert!(to_device.ends_with(&did), "{to_device:?}");
        let mut reply = Vec::new();
        reply_to_did(&mut reply);
        encode_frame(mid::GO_TO_MEASUREMENT_ACK, &[], &mut reply);
        to_device.clear();
        host.push(&reply, &mut out, &mut to_device);
        host
    };
    let host = configured(&|r| encode_frame(mid::ERROR, &[4], r));
    assert_eq!(host.state(), LinkState::Streaming);
    assert_eq!(host.device_id(), None);
    let mut host =
        configured(&|r| encode_frame(mid::DEVICE_ID, &0x0123_4567_89AB_CDEFu64.to_be_bytes(), r));
    assert_eq!(host.state(), LinkState::Streaming);
    assert_eq!(host.device_id(), Some("xsens-0123456789ABCDEF"));
    host.on_connect(&mut Vec::new());
    assert_eq!(host.device_id(), None);
    // Passive (a file, a device configured elsewhere): never asked.
    let host = XbusDecoder::passive();
    assert_eq!(host.device_id(), None);
}

#[test]
fn no_answer_resends_then_fails_with_what_to_check() {
    let mut host = XbusDecoder::new(XbusSettings::default());
    let mut to_device = Vec::new();
    host.on_connect(&mut to_device);
    let mut goto = Vec::new();
    encode_frame(mid::GO_TO_CONFIG, &[], &mut goto);
    assert_eq!(to_device, goto);
    // Silence growing across calls: one resend per 0.5 s.
    let mut sent = 0;
    let mut t = 0.0;
    while host.state() == LinkState::Configuring && t < 10.0 {
        t += 0.1;
        let mut w = Vec::new();
        host.on_idle(t, &mut w);
        if !w.is_empty() {
            assert_eq!(w, goto);
            sent += 1;
        }
    }
    assert_eq!(sent, 5);
    match host.state() {
        LinkState::Failed(m) => assert!(m.contains("baud rate") && m.contains("port"), "{m}"),
        s => panic!("{s:?}"),
    }
    // A silence clock restarted by the transport at each call works too.
    let mut host = XbusDecoder::new(XbusSettings::default());
    host.on_connect(&mut Vec::new());
    for _ in 0..10 {
        host.on_idle(1.0, &mut Vec::new());
    }
    assert!(matches!(host.state(), LinkState::Failed(_)));
    // Garbage at a wrong baud rate: resends by volume, then fails.
    let mut host = XbusDecoder::new(XbusSettings::default());
    host.on_connect(&mut Vec::new());
    let noise: Vec<u8> = (0..200_000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    let mut w = Vec::new();
    host.push(&noise, &mut Vec::new(), &mut w);
    match host.state() {
        LinkState::Failed(m) => assert!(m.contains("baud rate is probably wrong"), "{m}"),
        s => panic!("{s:?}"),
    }
}

#[test]
fn advice_when_no_acceleration_is_configured() {
    let config = vec![
        OutputConfigItem {
            id: DataId(data_type::PACKET_COUNTER),
            rate: 0xFFFF,
        },
        OutputConfigItem {
            id: DataId::new(data_type::RATE_OF_TURN, Precision::Float32),
            rate: 100,
        },
    ];
    let mut device = XbusDevice::with_output_configuration(config);
    let mut bytes = Vec::new();
    for _ in 0..5 {
        device.encode_sample([0.0, 0.0, 9.8], Some([0.0; 3]), &mut bytes);
    }
    let mut dec = XbusDecoder::passive();
    let mut out = Vec::new();
    dec.push(&bytes, &mut out, &mut Vec::new());
    assert_eq!(out.len(), 5);
    assert!(out.iter().all(|s| s.acc.is_none() && s.gyr.is_some()));
    let advice = dec.advice().expect("advice");
    assert!(
        advice.contains("add Acceleration (0x4020) to the output configuration"),
        "{advice}"
    );
}

#[test]
fn settings_deserialize_with_defaults_and_reject_unknown_keys() {
    use serde::de::value::{Error, MapDeserializer};
    use serde::Deserialize;
    let s = XbusSettings::deserialize(MapDeserializer::<_, Error>::new(
        vec![("precision", "fp1632")].into_iter(),
    ))
    .expect("precision only");
    assert_eq!(s.precision, Precision::Fp1632);
    assert!(s.configure && s.gyro && !s.temperature && s.rate_hz == 100);
    let s = XbusSettings::deserialize(MapDeserializer::<_, Error>::new(
        vec![("configure", false), ("temperature", true)].into_iter(),
    ))
    .expect("bools");
    assert!(!s.configure && s.temperature);
    let bad = XbusSettings::deserialize(MapDeserializer::<_, Error>::new(
        vec![("gyroscope", true)].into_iter(),
    ));
    assert!(bad.is_err(), "unknown keys are refused");
    let s = XbusSettings::default();
    assert!(s.configure && s.rate_hz == 100 && s.precision == Precision::Float32);
    assert!(s.validate().is_ok());
    assert!(XbusSettings {
        rate_hz: 0,
        ..s.clone()
    }
    .validate()
    .is_err());
}

#[test]
fn mtdata2_items_of_wrong_size_are_counted() {
    let mut rej = Rejections::default();
    // Acceleration with 8 bytes, then a valid PacketCounter, then a cut item.
    let data = [
        0x40, 0x20, 8, 0, 0, 0, 0, 0, 0, 0, 0, 0x10, 0x20, 2, 0, 5, 0x10, 0x60, 4, 1,
    ];
    let items = parse_mtdata2(&data, &mut rej);
    assert_eq!(items.len(), 1);
    assert_eq!(items[0].value, Mtdata2Value::PacketCounter(5));
    assert_eq!(rej.get("mtdata2_item"), 2);
    // FP16.32: fraction first, then the integer part; negative values.
    let v = Precision::Fp1632
        .read(&[0x80, 0, 0, 0, 0xFF, 0xFE])
        .expect("6 bytes");
    assert_eq!(v, -1.5);
    let mut b = Vec::new();
    Precision::Fp1632.write(-1.5, &mut b);
    assert_eq!(b, vec![0x80, 0, 0, 0, 0xFF, 0xFE]);
    assert_eq!(Precision::Fp1220.read(&[0xFF, 0xF0, 0, 0]), Some(-1.0));
}

fn run_all(data: &[u8], chunk: usize) {
    for settings in [XbusSettings::default(), XbusSettings::passive()] {
        let mut dec = XbusDecoder::new(settings);
        let mut out = Vec::new();
        let mut w = Vec::new();
        dec.on_connect(&mut w);
        for c in data.chunks(chunk.max(1)) {
            dec.push(c, &mut out, &mut w);
            dec.on_idle(0.6, &mut w);
        }
        dec.finish(&mut out);
        let _ = (dec.state(), dec.advice(), dec.rate_hz());
    }
    let mut device = XbusDevice::new();
    let mut w = Vec::new();
    device.on_host_bytes(data, &mut w);
    device.encode_sample([1.0, 2.0, 3.0], Some([0.0; 3]), &mut w);
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(data in proptest::collection::vec(any::<u8>(), 0..2048), chunk in 1usize..64) {
        run_all(&data, chunk);
    }

    #[test]
    fn framed_arbitrary_payloads_never_panic(payloads in proptest::collection::vec((any::<u8>(), proptest::collection::vec(any::<u8>(), 0..300)), 0..8)) {
        let mut bytes = Vec::new();
        for (m, d) in &payloads {
            encode_frame(if m % 3 == 0 { mid::MTDATA2 } else { *m }, d, &mut bytes);
        }
        run_all(&bytes, 7);
        let (msgs, _) = decode_messages(&bytes);
        prop_assert!(msgs.len() <= payloads.len() + 8);
    }
}

#[test]
fn a_lone_counter_jump_is_dropped_but_a_confirmed_one_is_a_restart() {
    let mut dev = XbusDevice::new();
    dev.set_packet_counter(100);
    let mut bytes = Vec::new();
    for _ in 0..3 {
        dev.encode_sample([0.0, 0.0, 9.8], None, &mut bytes);
    }
    // A damaged frame that passed the checksum: a wild counter.
    let mut bogus = XbusDevice::new();
    bogus.set_packet_counter(40_000);
    bogus.encode_sample([1e9, 0.0, 0.0], None, &mut bytes);
    for _ in 0..3 {
        dev.encode_sample([0.0, 0.0, 9.8], None, &mut bytes);
    }
    // The device restarts: counter and time from zero, confirmed by the next.
    let mut restarted = XbusDevice::new();
    for _ in 0..3 {
        restarted.encode_sample([0.0, 0.0, 9.7], None, &mut bytes);
    }
    let (samples, rej) = xbus::decode_samples(&bytes);
    let counters: Vec<u64> = samples.iter().map(|s| s.counter).collect();
    assert_eq!(counters, vec![100, 101, 102, 103, 104, 105, 106, 107, 108]);
    assert_eq!(rej.get("counter_jump"), 1, "{rej}");
    assert!(samples[3].corrupt_before && !samples[6].corrupt_before);
    assert!(samples.iter().all(|s| s.acc.map(|a| a[0]) == Some(0.0)));
    assert!(samples.iter().all(|s| s.missing_before == 0));
    let t: Vec<f64> = samples
        .iter()
        .map(|s| s.device_time_s.expect("t"))
        .collect();
    assert!(t.windows(2).all(|w| w[1] > w[0]), "{t:?}");
}
