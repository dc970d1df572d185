//! The line protocol: device -> decoder round trips, CRLF, garbage, counter
//! wrap, chunking, corrupted bytes, settings errors, and no panic.

use incline_devices::line::{Column, LineDecoder, LineDevice, LineSettings};
use incline_devices::stream::{DeviceModel, DeviceSample, LinkState, Protocol};
use incline_devices::STANDARD_GRAVITY;
use incline_sim::rng::Rng;
use proptest::prelude::*;

fn full_settings() -> LineSettings {
    LineSettings {
        columns: vec![
            Column::Counter,
            Column::T,
            Column::Ax,
            Column::Ay,
            Column::Az,
            Column::Wx,
            Column::Wy,
            Column::Wz,
            Column::Temp,
        ],
        acc_scale: STANDARD_GRAVITY,
        gyr_scale: std::f64::consts::PI / 180.0,
        time_scale: 0.001,
        counter_bits: 16,
        rate_hz: Some(100.0),
        ..LineSettings::default()
    }
}

fn motion(i: usize) -> ([f64; 3], [f64; 3]) {
    let t = i as f64 * 0.01;
    (
        [
            2.0 * (3.0 * t).sin(),
            -0.3 + 0.1 * t,
            9.81 * (0.2 * t).cos(),
        ],
        [0.3 * t.cos(), -0.1, 0.05 * t],
    )
}

fn device_bytes(settings: &LineSettings, n: usize) -> Vec<u8> {
    let mut dev = LineDevice::new(settings.clone()).expect("device");
    let mut bytes = Vec::new();
    for i in 0..n {
        let (a, w) = motion(i);
        dev.encode_sample(a, Some(w), &mut bytes);
    }
    bytes
}

fn decode_chunks(
    settings: &LineSettings,
    bytes: &[u8],
    chunk: usize,
) -> (Vec<DeviceSample>, LineDecoder) {
    let mut dec = LineDecoder::new(settings.clone()).expect("decoder");
    let mut out = Vec::new();
    let mut to_dev = Vec::new();
    dec.on_connect(&mut to_dev);
    for c in bytes.chunks(chunk.max(1)) {
        dec.push(c, &mut out, &mut to_dev);
    }
    assert!(to_dev.is_empty());
    (out, dec)
}

#[test]
fn round_trip_device_to_decoder() {
    let s = full_settings();
    let bytes = device_bytes(&s, 500);
    let (out, dec) = decode_chunks(&s, &bytes, 4096);
    assert_eq!(dec.state(), LinkState::Streaming);
    assert_eq!(dec.rate_hz(), Some(100.0));
    assert_eq!(out.len(), 500);
    assert_eq!(dec.rejections().total(), 0);
    for (i, smp) in out.iter().enumerate() {
        let (a, w) = motion(i);
        assert_eq!(smp.counter, i as u64);
        assert_eq!(smp.missing_before, 0);
        assert!(!smp.corrupt_before);
        let t = smp.device_time_s.expect("time");
        assert!((t - i as f64 * 0.01).abs() < 1e-9, "{i}: {t}");
        let acc = smp.acc.expect("acc");
        let gyr = smp.gyr.expect("gyr");
        for k in 0..3 {
            assert!((acc[k] - a[k]).abs() < 1e-5);
            assert!((gyr[k] - w[k]).abs() < 1e-7);
        }
        assert_eq!(smp.temperature_c, Some(25.0));
    }
    assert_eq!(dec.advice(), None);
}

#[test]
fn arduino_example_with_header_and_comments() {
    let s = LineSettings {
        time_scale: 0.001,
        acc_scale: STANDARD_GRAVITY,
        header_lines: 1,
        ..LineSettings::default()
    };
    let text = "millis,x,y,z\n# booting\n\n1234,0.01,-0.02,1.00\n1244, 0.02 ,-0.02,1.00,\n";
    let (out, dec) = decode_chunks(&s, text.as_bytes(), 3);
    assert_eq!(out.len(), 2, "{:?}", dec.rejections());
    assert_eq!(out[0].counter, 0);
    assert_eq!(out[1].counter, 1);
    assert!((out[0].device_time_s.expect("time") - 1.234).abs() < 1e-12);
    let a = out[1].acc.expect("acc");
    assert!((a[0] - 0.02 * STANDARD_GRAVITY).abs() < 1e-12);
    assert!((a[2] - STANDARD_GRAVITY).abs() < 1e-12);
    assert_eq!(out[1].gyr, None);
}

#[test]
fn crlf_decodes_like_lf() {
    let s = full_settings();
    let lf = device_bytes(&s, 100);
    let crlf: Vec<u8> = lf
        .iter()
        .flat_map(|b| {
            if *b == b'\n' {
                vec![b'\r', b'\n']
            } else {
                vec![*b]
            }
        })
        .collect();
    let (a, _) = decode_chunks(&s, &lf, 4096);
    let (b, dec) = decode_chunks(&s, &crlf, 7);
    assert_eq!(a, b);
    assert_eq!(dec.rejections().total(), 0);
}

#[test]
fn chunked_equals_whole() {
    let s = full_settings();
    let bytes = device_bytes(&s, 300);
    let (whole, _) = decode_chunks(&s, &bytes, bytes.len());
    for chunk in [1, 2, 5, 13, 64, 1000] {
        let (c, _) = decode_chunks(&s, &bytes, chunk);
        assert_eq!(c, whole, "chunk {chunk}");
    }
}

#[test]
fn garbage_lines_are_counted_and_skipped() {
    let s = LineSettings {
        columns: vec![Column::Counter, Column::Ax, Column::Ay, Column::Az],
        ..LineSettings::default()
    };
    let mut bytes = Vec::new();
    bytes.extend_from_slice(b"0,1,2,3\n");
    bytes.extend_from_slice(b"hello\n"); // field_count
    bytes.extend_from_slice(b"1,1,x,3\n"); // number
    bytes.extend_from_slice(b"2,1,\xff,3\n"); // not_utf8
    bytes.extend_from_slice(&[b'7'; 600]); // line_too_long ...
    bytes.extend_from_slice(b",1,2,3\n"); // ... resync at the newline
    bytes.extend_from_slice(b"4,1,2,nan\n"); // number
    bytes.extend_from_slice(b"5,1,2,3\n");
    bytes.extend_from_slice(b"6,1,2,3\n");
    let (out, dec) = decode_chunks(&s, &bytes, 17);
    let r = dec.rejections();
    assert_eq!(r.get("field_count"), 1);
    assert_eq!(r.get("number"), 2);
    assert_eq!(r.get("not_utf8"), 1);
    assert_eq!(r.get("line_too_long"), 1);
    assert_eq!(r.total(), 5);
    let counters: Vec<u64> = out.iter().map(|s| s.counter).collect();
    assert_eq!(counters, vec![0, 5, 6]);
    assert_eq!(out[1].missing_before, 4);
    assert!(out[1].corrupt_before);
    assert!(!out[2].corrupt_before);
}

#[test]
fn counter_wraps_and_gaps_are_counted() {
    let s = LineSettings {
        columns: vec![Column::Counter, Column::Ax, Column::Ay, Column::Az],
        counter_bits: 8,
        rate_hz: Some(50.0),
        ..LineSettings::default()
    };
    let mut dev = LineDevice::new(s.clone()).expect("device").with_start(250);
    let mut bytes = Vec::new();
    for i in 0..20 {
        let mut line = Vec::new();
        dev.encode_sample([0.0, 0.0, 9.8], None, &mut line);
        // Lose samples 10..14 without a trace.
        if !(10..15).contains(&i) {
            bytes.extend_from_slice(&line);
        }
    }
    assert!(bytes.starts_with(b"250,"));
    let (out, dec) = decode_chunks(&s, &bytes, 9);
    assert_eq!(dec.rejections().total(), 0);
    let counters: Vec<u64> = out.iter().map(|s| s.counter).collect();
    let expect: Vec<u64> = (250..260).chain(265..270).collect();
    assert_eq!(counters, expect);
    let gap = &out[10];
    assert_eq!(gap.missing_before, 5);
    assert!(!gap.corrupt_before);
    assert_eq!(gap.device_time_s, Some(265.0 / 50.0));
}

#[test]
fn a_corrupted_counter_does_not_cost_the_lines_after_it() {
    let s = LineSettings {
        columns: vec![
            Column::Counter,
            Column::T,
            Column::Ax,
            Column::Ay,
            Column::Az,
        ],
        time_scale: 0.001,
        rate_hz: Some(100.0),
        ..LineSettings::default()
    };
    let text = "100,1000,0,0,1\n101,1010,0,0,1\n\
                902,1020,0,0,1\n103,1030,0,0,1\n104,1040,0,0,1\n\
                105,9050,0,0,1\n106,1060,0,0,1\n\
                107,1030,0,0,1\n108,1080,0,0,1\n";
    let (out, dec) = decode_chunks(&s, text.as_bytes(), 5);
    let counters: Vec<u64> = out.iter().map(|s| s.counter).collect();
    assert_eq!(counters, vec![100, 101, 103, 104, 106, 108]);
    assert_eq!(dec.rejections().get("counter_jump"), 1);
    assert_eq!(dec.rejections().get("time_jump"), 1);
    assert_eq!(dec.rejections().get("time_backwards"), 1);
    assert_eq!(out[2].missing_before, 1);
    assert!(out[2].corrupt_before);
}

#[test]
fn a_device_restart_is_followed_after_one_line() {
    let s = LineSettings {
        columns: vec![Column::Counter, Column::Ax, Column::Ay, Column::Az],
        ..LineSettings::default()
    };
    let text = "5000,0,0,1\n5001,0,0,1\n0,0,0,1\n1,0,0,1\n2,0,0,1\n";
    let (out, dec) = decode_chunks(&s, text.as_bytes(), 64);
    let counters: Vec<u64> = out.iter().map(|s| s.counter).collect();
    assert_eq!(counters, vec![5000, 5001, 5002, 5003, 5004]);
    assert_eq!(dec.rejections().total(), 0);
}

#[test]
fn one_percent_corrupted_bytes_leave_intact_lines_exact() {
    let s = full_settings();
    let n = 3000;
    let clean = device_bytes(&s, n);
    let (expected, _) = decode_chunks(&s, &clean, 4096);
    assert_eq!(expected.len(), n);
    // Line spans: the line, its newline and the newline before it (a
    // line whose leading newline is damaged is merged into the one before).
    let mut spans = Vec::new();
    let mut start: usize = 0;
    for (i, b) in clean.iter().enumerate() {
        if *b == b'\n' {
            spans.push(start.saturating_sub(1)..i + 1);
            start = i + 1;
        }
    }
    let mut rng = Rng::new(0x9E37_79B9_7F4A_7C15);
    let mut bytes = clean.clone();
    let mut corrupted = vec![false; clean.len()];
    for (i, b) in bytes.iter_mut().enumerate() {
        if rng.next_u64() % 100 < 1 {
            let new = (rng.next_u64() & 0xFF) as u8;
            if new != *b {
                *b = new;
                corrupted[i] = true;
            }
        }
    }
    let (out, dec) = decode_chunks(&s, &bytes, 61);
    // Counters strictly increase: no duplicate, no reordering.
    assert!(out.windows(2).all(|w| w[0].counter < w[1].counter));
    let mut intact = 0;
    let mut j = 0;
    for (line, span) in spans.iter().enumerate() {
        if corrupted[span.clone()].iter().any(|c| *c) {
            continue;
        }
        intact += 1;
        while j < out.len() && out[j].counter < line as u64 {
            j += 1;
        }
        let got = out.get(j).expect("intact line decoded");
        let want = &expected[line];
        assert_eq!(got.counter, want.counter, "line {line}");
        assert_eq!(got.acc, want.acc, "line {line}");
        assert_eq!(got.gyr, want.gyr, "line {line}");
        assert_eq!(got.device_time_s, want.device_time_s, "line {line}");
        assert_eq!(got.temperature_c, want.temperature_c, "line {line}");
    }
    let corrupt_lines = spans.len() - intact;
    assert!(intact > n / 4 && corrupt_lines > n / 4, "{intact} intact");
    // Most corrupted lines are rejected; the rest are plausible values
    // (a digit changed into a digit) that no checksum guards.
    let delivered_corrupt = out.len() - intact;
    eprintln!(
        "{intact} intact lines, {corrupt_lines} corrupted: {delivered_corrupt} delivered, rejected {}",
        dec.rejections()
    );
    assert!(
        dec.rejections().total() as usize > 3 * delivered_corrupt,
        "{} rejected, {delivered_corrupt} corrupt delivered: {}",
        dec.rejections().total(),
        dec.rejections()
    );
}

#[test]
fn settings_errors_name_the_key() {
    let cases: Vec<(LineSettings, &str, &str)> = vec![
        (
            LineSettings {
                separator: "|".into(),
                ..LineSettings::default()
            },
            "separator",
            "\"|\"",
        ),
        (
            LineSettings {
                columns: vec![Column::T, Column::Ax, Column::Ay],
                ..LineSettings::default()
            },
            "columns",
            "lacks az",
        ),
        (
            LineSettings {
                columns: vec![Column::Ax, Column::Ay, Column::Az, Column::Ax],
                ..LineSettings::default()
            },
            "columns",
            "more than once",
        ),
        (
            LineSettings {
                columns: vec![Column::Ax, Column::Ay, Column::Az, Column::Wx],
                ..LineSettings::default()
            },
            "columns",
            "wx, wy, wz",
        ),
        (
            LineSettings {
                time_scale: 0.0,
                ..LineSettings::default()
            },
            "time_scale",
            "positive",
        ),
        (
            LineSettings {
                acc_scale: f64::NAN,
                ..LineSettings::default()
            },
            "acc_scale",
            "finite",
        ),
        (
            LineSettings {
                counter_bits: 0,
                ..LineSettings::default()
            },
            "counter_bits",
            "2..=64",
        ),
        (
            LineSettings {
                rate_hz: Some(-1.0),
                ..LineSettings::default()
            },
            "rate_hz",
            "Hz",
        ),
        (
            LineSettings {
                max_line_bytes: 1,
                ..LineSettings::default()
            },
            "max_line_bytes",
            "16..=65536",
        ),
    ];
    for (s, key, why) in cases {
        let e = s.validate().expect_err(key);
        assert_eq!(e.key, key);
        let msg = e.to_string();
        assert!(
            msg.contains(&format!("`{key}`")) && msg.contains(why),
            "{msg}"
        );
        assert!(LineDecoder::new(s.clone()).is_err());
        assert!(LineDevice::new(s).is_err());
    }
    assert!(LineSettings::default().validate().is_ok());
    assert!(full_settings().validate().is_ok());
}

#[test]
fn settings_deserialize_with_defaults_and_deny_unknown_keys() {
    use serde::de::value::{Error as DeError, MapDeserializer};
    use serde::Deserialize;
    let s: Result<LineSettings, DeError> = LineSettings::deserialize(MapDeserializer::new(
        vec![("separator", ";"), ("comment", "//")].into_iter(),
    ));
    let s = s.expect("deserializes");
    assert_eq!(s.separator, ";");
    assert_eq!(s.comment, "//");
    assert_eq!(s.columns, LineSettings::default().columns);
    let bad: Result<LineSettings, DeError> =
        LineSettings::deserialize(MapDeserializer::new(vec![("sep", ",")].into_iter()));
    let msg = bad.expect_err("unknown key").to_string();
    assert!(msg.contains("sep") && msg.contains("separator"), "{msg}");
}

#[test]
fn advice_when_nothing_decodes() {
    let s = LineSettings::default();
    let text = "1;2;3;4\n".repeat(30);
    let (out, dec) = decode_chunks(&s, text.as_bytes(), 100);
    assert!(out.is_empty());
    let advice = dec.advice().expect("advice");
    assert!(
        advice.contains("`columns`") && advice.contains("separator"),
        "{advice}"
    );
    let s = LineSettings {
        separator: ";".into(),
        ..LineSettings::default()
    };
    let (out, dec) = decode_chunks(&s, text.as_bytes(), 100);
    assert_eq!(out.len(), 30);
    assert_eq!(dec.advice(), None);
}

#[test]
fn whitespace_and_tab_separators() {
    for (sep, text) in [
        ("whitespace", "1 \t 2   3\t4\n5 6 7 8\n"),
        (" ", "1  2 3 4\n5 6 7   8\n"),
        ("\t", "1\t2\t3\t4\n5\t 6\t7\t8\n"),
    ] {
        let s = LineSettings {
            separator: sep.into(),
            ..LineSettings::default()
        };
        let (out, dec) = decode_chunks(&s, text.as_bytes(), 3);
        assert_eq!(out.len(), 2, "{sep:?}: {}", dec.rejections());
        assert_eq!(out[1].acc, Some([6.0, 7.0, 8.0]));
        let dev_bytes = device_bytes(&s, 3);
        let (back, _) = decode_chunks(&s, &dev_bytes, 5);
        assert_eq!(back.len(), 3, "{sep:?}");
    }
}

fn arb_settings() -> impl Strategy<Value = LineSettings> {
    (
        0usize..5,
        any::<bool>(),
        any::<bool>(),
        2u32..=64,
        prop::option::of(1.0f64..1000.0),
        0usize..3,
    )
        .prop_map(|(sep, counter, time, bits, rate, header)| {
            let mut columns = Vec::new();
            if counter {
                columns.push(Column::Counter);
            }
            if time {
                columns.push(Column::T);
            }
            columns.extend([Column::Ax, Column::Ay, Column::Az, Column::Skip]);
            LineSettings {
                separator: [",", ";", "\t", " ", "whitespace"][sep].to_string(),
                columns,
                counter_bits: bits,
                rate_hz: rate,
                header_lines: header,
                max_line_bytes: 32,
                ..LineSettings::default()
            }
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_bytes_never_panic(
        s in arb_settings(),
        bytes in proptest::collection::vec(any::<u8>(), 0..2048),
        chunk in 1usize..64,
    ) {
        let (out, dec) = decode_chunks(&s, &bytes, chunk);
        prop_assert!(out.windows(2).all(|w| w[0].counter < w[1].counter));
        let _ = dec.advice();
    }

    #[test]
    fn text_like_bytes_never_panic(
        s in arb_settings(),
        text in "([0-9,;. \t\r\n+e-]|nan|inf){0,400}",
        chunk in 1usize..64,
    ) {
        let (out, _) = decode_chunks(&s, text.as_bytes(), chunk);
        prop_assert!(out.windows(2).all(|w| w[0].counter < w[1].counter));
        prop_assert!(out.iter().all(|s| s.acc.is_some_and(|a| a.iter().all(|v| v.is_finite()))));
    }

    #[test]
    fn device_lines_round_trip(s in arb_settings(), n in 1usize..50) {
        let s = LineSettings { max_line_bytes: 256, ..s };
        let bytes = device_bytes(&s, n);
        let (out, dec) = decode_chunks(&s, &bytes, 11);
        prop_assert_eq!(dec.rejections().total(), 0);
        prop_assert_eq!(out.len(), n);
    }
}
