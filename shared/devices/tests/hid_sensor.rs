//! HID Sensor Accelerometer 3D: the descriptor parser, the layout found in
//! two different descriptors, device -> decoder round trips, rejections, and
//! no panic on arbitrary descriptors and reports.

use incline_devices::hid_sensor::{
    usage, AccelLayout, HidError, HidSensorDecoder, HidSensorDevice, HidSensorSettings,
    ReportDescriptor, ReportKind, ACCEL_DESCRIPTOR, SENSOR_HUB_DESCRIPTOR,
};
use incline_devices::stream::{DeviceModel, DeviceSample, LinkState, Protocol};
use incline_devices::STANDARD_GRAVITY;
use proptest::prelude::*;

fn push_all(dec: &mut HidSensorDecoder, reports: &[Vec<u8>]) -> Vec<DeviceSample> {
    let mut out = Vec::new();
    let mut to_dev = Vec::new();
    for r in reports {
        dec.push(r, &mut out, &mut to_dev);
    }
    assert!(to_dev.is_empty());
    out
}

#[test]
fn accel_descriptor_layout() {
    let l = AccelLayout::from_descriptor(ACCEL_DESCRIPTOR).expect("layout");
    assert!(l.descriptor.uses_report_ids);
    assert_eq!(l.acc.report_id, 1);
    assert_eq!(l.report_len, 8);
    let offs: Vec<(u32, u32)> = l
        .acc
        .fields
        .iter()
        .map(|f| (f.bit_offset, f.bit_size))
        .collect();
    assert_eq!(offs, vec![(8, 16), (24, 16), (40, 16)]);
    for (f, s) in l.acc.fields.iter().zip(l.acc.scale) {
        assert!(f.is_signed());
        assert_eq!(f.unit_exponent, -2);
        assert!((s - 0.01 * STANDARD_GRAVITY).abs() < 1e-12);
    }
    assert!(l.gyr.is_none());
    let ri = l.report_interval.as_ref().expect("report interval");
    assert_eq!(
        (ri.kind, ri.bit_offset, ri.bit_size),
        (ReportKind::Feature, 0, 32)
    );
    assert!(
        !ri.is_signed(),
        "logical max 0xFFFFFFFF with min 0 is unsigned"
    );
    assert_eq!(ri.logical_max, 0xFFFF_FFFF);
    let ps = l.power_state.as_ref().expect("power state");
    assert_eq!(ps.selector_value(usage::POWER_D0_FULL_POWER), Some(1));
    assert_eq!(l.descriptor.report_len(ReportKind::Feature, 1), Some(8));
}

#[test]
fn sensor_hub_descriptor_layout_differs() {
    let l = AccelLayout::from_descriptor(SENSOR_HUB_DESCRIPTOR).expect("layout");
    assert_eq!(l.acc.report_id, 11);
    assert_eq!(l.report_len, 21);
    // Z, X, Y order after 8 + 4 bits: X is the second 32-bit field.
    let offs: Vec<u32> = l.acc.fields.iter().map(|f| f.bit_offset).collect();
    assert_eq!(offs, vec![44, 76, 12]);
    for s in l.acc.scale {
        assert!((s - 1e-4).abs() < 1e-15);
    }
    let g = l.gyr.as_ref().expect("gyro");
    assert!(l.gyr_in_accel_report());
    assert_eq!(g.fields[0].bit_offset, 112);
    assert!((g.scale[0] - 0.01 * std::f64::consts::PI / 180.0).abs() < 1e-15);
    assert_eq!(l.feature_report_id(), Some(11));
    assert_eq!(l.descriptor.report_len(ReportKind::Feature, 11), Some(5));
}

fn round_trip(descriptor: &[u8], tol_acc: f64, with_gyr: bool) {
    let mut dev = HidSensorDevice::with_descriptor(descriptor.to_vec(), 100.0).expect("device");
    let mut dec = HidSensorDecoder::new(dev.descriptor(), HidSensorSettings::default());
    assert_eq!(dec.state(), LinkState::Streaming);
    assert_eq!(dec.advice(), None);
    let mut reports = Vec::new();
    let mut truth = Vec::new();
    for i in 0..200 {
        let t = i as f64 * 0.01;
        let acc = [3.0 * (t * 2.0).sin(), -1.5 + t, 9.81 * (t * 0.3).cos()];
        let gyr = [0.5 * t.sin(), -0.2, 1.0 - t * 0.3];
        let mut r = Vec::new();
        dev.encode_sample(acc, Some(gyr), &mut r);
        reports.push(r);
        truth.push((acc, gyr));
    }
    let out = push_all(&mut dec, &reports);
    assert_eq!(out.len(), truth.len());
    for (i, (s, (acc, gyr))) in out.iter().zip(&truth).enumerate() {
        assert_eq!(s.counter, i as u64);
        assert_eq!(s.device_time_s, None);
        assert_eq!(s.missing_before, 0);
        let a = s.acc.expect("acc");
        for k in 0..3 {
            assert!(
                (a[k] - acc[k]).abs() <= tol_acc,
                "{i} {k}: {} vs {}",
                a[k],
                acc[k]
            );
        }
        if with_gyr {
            let g = s.gyr.expect("gyr");
            for k in 0..3 {
                assert!((g[k] - gyr[k]).abs() <= 0.5 * 0.01 * std::f64::consts::PI / 180.0 + 1e-12);
            }
        } else {
            assert_eq!(s.gyr, None);
        }
    }
    assert_eq!(dec.rejections().total(), 0);
}

#[test]
fn round_trip_accel_descriptor() {
    round_trip(
        ACCEL_DESCRIPTOR,
        0.5 * 0.01 * STANDARD_GRAVITY + 1e-9,
        false,
    );
}

#[test]
fn round_trip_sensor_hub_descriptor() {
    round_trip(SENSOR_HUB_DESCRIPTOR, 0.5e-4 + 1e-9, true);
}

#[test]
fn encode_clamps_to_field_range() {
    let mut dev = HidSensorDevice::new(100.0);
    let mut r = Vec::new();
    dev.encode_sample([1e6, -1e6, f64::NAN], None, &mut r);
    let mut dec = HidSensorDecoder::new(ACCEL_DESCRIPTOR, HidSensorSettings::default());
    let out = push_all(&mut dec, &[r]);
    let a = out[0].acc.expect("acc");
    assert!((a[0] - 32767.0 * 0.01 * STANDARD_GRAVITY).abs() < 1e-9);
    assert!((a[1] + 32767.0 * 0.01 * STANDARD_GRAVITY).abs() < 1e-9);
    assert_eq!(a[2], 0.0);
}

#[test]
fn wrong_report_id_and_length_are_counted() {
    let mut dev = HidSensorDevice::new(100.0);
    let mut good = Vec::new();
    dev.encode_sample([0.0, 0.0, 9.81], None, &mut good);
    let mut wrong_id = good.clone();
    wrong_id[0] = 2;
    let short = good[..5].to_vec();
    let mut long = good.clone();
    long.push(0);
    let reports = vec![good.clone(), wrong_id, short, vec![], long, good.clone()];
    let mut dec = HidSensorDecoder::new(ACCEL_DESCRIPTOR, HidSensorSettings::default());
    let out = push_all(&mut dec, &reports);
    assert_eq!(out.len(), 2);
    assert_eq!(dec.rejections().get("report_id"), 1);
    assert_eq!(dec.rejections().get("length"), 3);
    assert_eq!(out[0].counter, 0);
    assert_eq!(out[1].counter, 5);
    assert_eq!(out[1].missing_before, 4);
    assert!(out[1].corrupt_before);
}

#[test]
fn descriptor_without_accelerometer_is_a_clear_error() {
    // A mouse: Generic Desktop / Mouse, buttons and X/Y.
    let mouse = [
        0x05, 0x01, 0x09, 0x02, 0xA1, 0x01, 0x09, 0x01, 0xA1, 0x00, 0x05, 0x09, 0x19, 0x01, 0x29,
        0x03, 0x15, 0x00, 0x25, 0x01, 0x95, 0x03, 0x75, 0x01, 0x81, 0x02, 0x95, 0x01, 0x75, 0x05,
        0x81, 0x03, 0x05, 0x01, 0x09, 0x30, 0x09, 0x31, 0x15, 0x81, 0x25, 0x7F, 0x75, 0x08, 0x95,
        0x02, 0x81, 0x06, 0xC0, 0xC0,
    ];
    let d = ReportDescriptor::parse(&mouse).expect("parses");
    assert_eq!(d.fields.len(), 5);
    assert_eq!(d.fields[2].usage, 0x0009_0003, "Usage Min/Max range");
    assert_eq!(d.fields[3].usage, 0x0001_0030);
    assert_eq!(d.fields[3].bit_offset, 8);
    let err = AccelLayout::from_descriptor(&mouse).expect_err("no accel");
    assert!(matches!(err, HidError::NoAccelerometer { .. }));
    let msg = err.to_string();
    assert!(
        msg.contains("Accelerometer 3D") && msg.contains("usage 0x0002"),
        "{msg}"
    );
    let mut dec = HidSensorDecoder::new(&mouse, HidSensorSettings::default());
    assert!(matches!(dec.state(), LinkState::Failed(_)));
    assert!(dec.advice().expect("advice").contains("Accelerometer 3D"));
    let out = push_all(&mut dec, &[vec![1, 2, 3]]);
    assert!(out.is_empty());
    assert_eq!(dec.rejections().get("no_accelerometer"), 1);
}

#[test]
fn accelerometer_missing_an_axis_names_it() {
    // ACCEL_DESCRIPTOR with the Z usage changed to a modified (max) usage.
    let mut d = ACCEL_DESCRIPTOR.to_vec();
    let pos = d
        .windows(3)
        .position(|w| w == [0x0A, 0x55, 0x04])
        .expect("Z usage");
    d[pos + 2] = 0x24;
    let err = AccelLayout::from_descriptor(&d).expect_err("missing Z");
    let msg = err.to_string();
    assert!(
        msg.contains("Z axis (0x0455)") && !msg.contains("X axis"),
        "{msg}"
    );
}

#[test]
fn parser_errors() {
    assert!(matches!(
        ReportDescriptor::parse(&[0x05]),
        Err(HidError::Truncated { offset: 0, .. })
    ));
    assert!(matches!(
        ReportDescriptor::parse(&[0xB4]),
        Err(HidError::PopWithoutPush { offset: 0 })
    ));
    assert!(matches!(
        ReportDescriptor::parse(&[0xC0]),
        Err(HidError::UnbalancedEndCollection { .. })
    ));
    assert!(matches!(
        ReportDescriptor::parse(&[0xA1, 0x01]),
        Err(HidError::UnclosedCollection { open: 1 })
    ));
    assert!(matches!(
        ReportDescriptor::parse(&[0x85, 0x00]),
        Err(HidError::InvalidReportId { .. })
    ));
    // Long item skipped; Push/Pop restores the report size.
    let d = ReportDescriptor::parse(&[
        0xFE, 0x02, 0x10, 0xAA, 0xBB, // long item
        0x75, 0x08, 0x95, 0x01, 0xA4, 0x75, 0x10, 0xB4, 0x09, 0x01, 0x81, 0x02,
    ])
    .expect("parses");
    assert_eq!(d.fields.len(), 1);
    assert_eq!(d.fields[0].bit_size, 8);
    assert!(!d.uses_report_ids);
    assert_eq!(d.report_len(ReportKind::Input, 0), Some(1));
}

#[test]
fn unit_exponent_codes() {
    for (code, exp) in [(0x00u8, 0i8), (0x07, 7), (0x08, -8), (0x0E, -2), (0x0F, -1)] {
        let d = ReportDescriptor::parse(&[0x55, code, 0x75, 0x08, 0x95, 0x01, 0x81, 0x02])
            .expect("parses");
        assert_eq!(d.fields[0].unit_exponent, exp, "code {code:#x}");
    }
    // A whole signed byte (a common misreading of the spec) is accepted too.
    let d =
        ReportDescriptor::parse(&[0x55, 0xFD, 0x75, 0x08, 0x95, 0x01, 0x81, 0x02]).expect("parses");
    assert_eq!(d.fields[0].unit_exponent, -3);
}

#[test]
fn feature_report_sets_interval_power_and_reporting_state() {
    let l = AccelLayout::from_descriptor(ACCEL_DESCRIPTOR).expect("layout");
    let settings = HidSensorSettings {
        report_interval_ms: Some(20),
    };
    let f = l.feature_report(&settings, None).expect("feature");
    // ID, interval u32 LE, sensor state, power state (D0 = index 1),
    // reporting state (all events = index 1).
    assert_eq!(f, vec![1, 20, 0, 0, 0, 0, 1, 1]);
    // Current values are kept.
    let current = vec![1, 100, 0, 0, 0, 1, 4, 0];
    let f = l
        .feature_report(&HidSensorSettings::default(), Some(&current))
        .expect("feature");
    assert_eq!(f, vec![1, 100, 0, 0, 0, 1, 1, 1]);
    // The fake device follows the interval.
    let mut dev = HidSensorDevice::new(100.0);
    let mut ignored = Vec::new();
    dev.on_host_bytes(
        &l.feature_report(&settings, None).expect("feature"),
        &mut ignored,
    );
    assert!((dev.rate_hz() - 50.0).abs() < 1e-12);
    assert!(ignored.is_empty());
    let dec = HidSensorDecoder::new(ACCEL_DESCRIPTOR, settings);
    assert_eq!(dec.rate_hz(), Some(50.0));
}

#[test]
fn settings_deny_unknown_keys() {
    use serde::de::value::{Error as DeError, MapDeserializer};
    use serde::Deserialize;
    let empty: Result<HidSensorSettings, DeError> =
        HidSensorSettings::deserialize(MapDeserializer::new(Vec::<(&str, u32)>::new().into_iter()));
    assert_eq!(empty.expect("defaults"), HidSensorSettings::default());
    let bad: Result<HidSensorSettings, DeError> =
        HidSensorSettings::deserialize(MapDeserializer::new(vec![("interval", 10u32)].into_iter()));
    let msg = bad.expect_err("unknown key").to_string();
    assert!(
        msg.contains("interval") && msg.contains("report_interval_ms"),
        "{msg}"
    );
}

#[test]
fn separate_gyro_report_is_attached_to_the_next_sample() {
    // Two sensors with their own report IDs: accel (1) then gyro (2).
    let mut d = vec![0x05, 0x20, 0x09, 0x01, 0xA1, 0x01];
    d.extend_from_slice(&[
        0x85, 0x01, 0x09, 0x73, 0xA1, 0x00, 0x0A, 0x53, 0x04, 0x0A, 0x54, 0x04, 0x0A, 0x55, 0x04,
        0x16, 0x01, 0x80, 0x26, 0xFF, 0x7F, 0x75, 0x10, 0x95, 0x03, 0x55, 0x0E, 0x81, 0x02, 0xC0,
    ]);
    d.extend_from_slice(&[
        0x85, 0x02, 0x09, 0x76, 0xA1, 0x00, 0x0A, 0x57, 0x04, 0x0A, 0x58, 0x04, 0x0A, 0x59, 0x04,
        0x81, 0x02, 0xC0,
    ]);
    d.push(0xC0);
    let l = AccelLayout::from_descriptor(&d).expect("layout");
    assert!(l.gyr.is_some() && !l.gyr_in_accel_report());
    let mut dec = HidSensorDecoder::new(&d, HidSensorSettings::default());
    let gyro = vec![2, 100, 0, 0, 0, 0, 0];
    let accel = vec![1, 0, 0, 0, 0, 100, 0];
    let out = push_all(&mut dec, &[gyro, accel.clone(), accel]);
    assert_eq!(out.len(), 2);
    let g = out[0].gyr.expect("gyr");
    assert!((g[0] - 1.0f64.to_radians()).abs() < 1e-12);
    assert_eq!(out[1].gyr, None, "a gyro reading is used once");
    assert_eq!(out[1].counter, 1);
    assert_eq!(dec.rejections().total(), 0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_descriptors_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        if let Ok(d) = ReportDescriptor::parse(&bytes) {
            for f in &d.fields {
                let _ = f.extract(&[0xFF; 64]);
            }
        }
        let mut dec = HidSensorDecoder::new(&bytes, HidSensorSettings::default());
        let mut out = Vec::new();
        let mut to = Vec::new();
        dec.push(&bytes, &mut out, &mut to);
        let _ = dec.advice();
    }

    #[test]
    fn mutated_descriptors_never_panic(
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
        reports in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..40), 0..16),
    ) {
        let mut d = SENSOR_HUB_DESCRIPTOR.to_vec();
        for (i, b) in edits {
            let n = d.len();
            d[i % n] = b;
        }
        let mut dec = HidSensorDecoder::new(&d, HidSensorSettings { report_interval_ms: Some(10) });
        let mut out = Vec::new();
        let mut to = Vec::new();
        for r in &reports {
            dec.push(r, &mut out, &mut to);
        }
        if let Ok(l) = dec.layout() {
            let _ = l.feature_report(&HidSensorSettings { report_interval_ms: Some(5) }, reports.first().map(|r| r.as_slice()));
        }
        if let Ok(mut dev) = HidSensorDevice::with_descriptor(d.clone(), 100.0) {
            let mut r = Vec::new();
            dev.encode_sample([1.0, 2.0, 3.0], Some([0.1, 0.2, 0.3]), &mut r);
            for rep in &reports {
                dev.on_host_bytes(rep, &mut r);
            }
        }
    }

    #[test]
    fn arbitrary_reports_never_panic_and_are_accounted(
        reports in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..32), 0..64)
    ) {
        let mut dec = HidSensorDecoder::new(ACCEL_DESCRIPTOR, HidSensorSettings::default());
        let mut out = Vec::new();
        let mut to = Vec::new();
        for r in &reports {
            dec.push(r, &mut out, &mut to);
        }
        prop_assert_eq!(out.len() as u64 + dec.rejections().total() + dec.ignored_reports(), reports.len() as u64);
    }
}
