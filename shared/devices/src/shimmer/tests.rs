//! Tests of the Shimmer3 decoder, calibration and emulated device.

use super::*;
use crate::stream::{DeviceModel, LinkState, Protocol};
use incline_sim::rng::Rng;
use proptest::prelude::*;
use serde::Deserialize;

/// Runs the exchange in memory; returns the device-to-host transcript.
fn connect(host: &mut ShimmerDecoder, dev: &mut ShimmerDevice) -> Vec<u8> {
    let mut to_dev = Vec::new();
    host.on_connect(&mut to_dev);
    let mut transcript = Vec::new();
    let mut out = Vec::new();
    for _ in 0..50 {
        if to_dev.is_empty() {
            break;
        }
        let mut to_host = Vec::new();
        dev.on_host_bytes(&to_dev, &mut to_host);
        to_dev.clear();
        transcript.extend_from_slice(&to_host);
        host.push(&to_host, &mut out, &mut to_dev);
    }
    assert!(out.is_empty(), "no samples before streaming");
    transcript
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

/// Half a count through R⁻¹ K⁻¹, per output axis (plus rounding slack).
fn half_count(host: &ShimmerDecoder, s: InertialSensor) -> [f64; 3] {
    let a = host.calibration(s).expect("calibrated");
    let k = Calibrator::new(a.calibration).expect("invertible");
    let rows = k.m.abs().column_sum();
    [0, 1, 2].map(|i| 0.5 * rows[i] + 1e-9)
}

fn within(a: [f64; 3], b: [f64; 3], tol: [f64; 3]) -> bool {
    (0..3).all(|i| (a[i] - b[i]).abs() <= tol[i])
}

fn streaming_pair(
    config: ShimmerDeviceConfig,
    settings: ShimmerSettings,
) -> (ShimmerDecoder, ShimmerDevice, Vec<u8>) {
    let mut dev = ShimmerDevice::new(config);
    let mut host = ShimmerDecoder::new(settings).expect("settings");
    let transcript = connect(&mut host, &mut dev);
    assert_eq!(host.state(), LinkState::Streaming);
    assert!(dev.is_streaming());
    (host, dev, transcript)
}

#[test]
fn exchange_streams_and_round_trips_the_calibration() {
    let (mut host, mut dev, transcript) =
        streaming_pair(ShimmerDeviceConfig::default(), ShimmerSettings::default());
    // Stop, inquiry, two calibrations (no wide-range accel), start.
    assert_eq!(
        transcript.get(..3),
        Some(&[0xFF, 0xFF, INQUIRY_RESPONSE][..])
    );
    assert_eq!(transcript.last(), Some(&ACK_COMMAND_PROCESSED));
    assert_eq!(host.rate_hz(), Some(51.2));
    assert_eq!(
        host.calibration(InertialSensor::LowNoiseAccel)
            .map(|a| a.source),
        Some(CalibrationSource::Device)
    );
    assert_eq!(
        host.calibration(InertialSensor::Gyro).map(|a| a.source),
        Some(CalibrationSource::Device)
    );
    assert!(host.calibration(InertialSensor::WideRangeAccel).is_none());
    assert_eq!(host.advice(), None);
    let mut bytes = Vec::new();
    let n = 500;
    for i in 0..n {
        let (a, g) = motion(i);
        dev.encode_sample(a, Some(g), &mut bytes);
    }
    let (mut out, mut to_dev) = (Vec::new(), Vec::new());
    host.push(&bytes, &mut out, &mut to_dev);
    assert!(to_dev.is_empty());
    assert_eq!(out.len(), n);
    let ta = half_count(&host, InertialSensor::LowNoiseAccel);
    let tg = half_count(&host, InertialSensor::Gyro).map(f64::to_radians);
    for (i, s) in out.iter().enumerate() {
        let (a, g) = motion(i);
        assert!(
            within(s.acc.expect("acc"), a, ta),
            "{i}: {:?} vs {a:?}",
            s.acc
        );
        assert!(
            within(s.gyr.expect("gyr"), g, tg),
            "{i}: {:?} vs {g:?}",
            s.gyr
        );
        assert_eq!(s.counter, 12_345 + 640 * i as u64);
        assert_eq!(s.missing_before, 0);
        assert!(!s.corrupt_before);
    }
    assert_eq!(host.rejections().total(), 0);
    assert_eq!(host.stats().packets, n as u64);
}

#[test]
fn stop_ack_after_packets_and_stall_restart() {
    let (mut host, mut dev, _) =
        streaming_pair(ShimmerDeviceConfig::default(), ShimmerSettings::default());
    let mut bytes = Vec::new();
    for i in 0..10 {
        dev.encode_sample(motion(i).0, Some(motion(i).1), &mut bytes);
    }
    // LogAndStream appends the stop acknowledgement to the last packet.
    dev.on_host_bytes(&[STOP_STREAMING_COMMAND], &mut bytes);
    assert!(!dev.is_streaming());
    let (mut out, mut to_dev) = (Vec::new(), Vec::new());
    host.push(&bytes, &mut out, &mut to_dev);
    assert_eq!(out.len(), 10);
    assert_eq!(host.rejections().total(), 0);
    // Silence: after 5 s the exchange starts again and streams again.
    host.on_idle(2.0, &mut to_dev);
    assert!(to_dev.is_empty());
    host.on_idle(5.0, &mut to_dev);
    assert_eq!(to_dev, [STOP_STREAMING_COMMAND]);
    assert_eq!(host.state(), LinkState::Configuring);
    for _ in 0..10 {
        let mut to_host = Vec::new();
        dev.on_host_bytes(&to_dev, &mut to_host);
        to_dev.clear();
        host.push(&to_host, &mut out, &mut to_dev);
    }
    assert_eq!(host.state(), LinkState::Streaming);
    assert_eq!(host.stats().restarts, 1);
}

#[test]
fn restart_keeps_the_counter_monotonic() {
    let (mut bytes, mut dev) = messy_transcript();
    // Stop and start again after a pause: no samples missing.
    dev.on_host_bytes(&[STOP_STREAMING_COMMAND], &mut bytes);
    dev.skip_samples(100);
    dev.on_host_bytes(&[START_STREAMING_COMMAND], &mut bytes);
    for i in 0..5 {
        dev.encode_sample(motion(i).0, None, &mut bytes);
    }
    // A unit whose clock is behind (another session) started in the same capture.
    let mut other = ShimmerDevice::new(ShimmerDeviceConfig {
        initial_timestamp: 100,
        ..ShimmerDeviceConfig::default()
    });
    other.on_host_bytes(&[INQUIRY_COMMAND, START_STREAMING_COMMAND], &mut bytes);
    for i in 0..5 {
        other.encode_sample(motion(i).0, None, &mut bytes);
    }
    let cap = decode_capture(&bytes, &ShimmerSettings::default()).expect("capture");
    let s = &cap.samples;
    assert!(s.len() > 400);
    for w in s.windows(2) {
        assert!(w[1].counter > w[0].counter);
    }
    let tail = &s[s.len() - 10..];
    assert!(tail.iter().all(|x| x.missing_before == 0), "{tail:?}");
    assert_eq!(tail[5].counter - tail[4].counter, 640);
}

#[test]
fn wide_range_accel_and_accel_choice() {
    let config = ShimmerDeviceConfig {
        sensors: ShimmerSensors {
            wide_range_accel: true,
            ..ShimmerSensors::default()
        },
        wide_range_g: 4,
        gyro_dps: 2000,
        rate_hz: 102.4,
        ..ShimmerDeviceConfig::default()
    };
    let settings = ShimmerSettings {
        accel: Some(AccelChoice::WideRange),
        ..ShimmerSettings::default()
    };
    let (mut host, mut dev, _) = streaming_pair(config, settings);
    assert_eq!(
        host.layout()
            .map(|l| (l.wide_range_g(), l.gyro_dps(), l.divider)),
        Some((4, 2000, 320))
    );
    assert_eq!(
        host.calibration(InertialSensor::WideRangeAccel)
            .map(|a| a.source),
        Some(CalibrationSource::Device)
    );
    let mut bytes = Vec::new();
    for i in 0..50 {
        let (a, g) = motion(i);
        dev.encode_sample(a, Some(g), &mut bytes);
    }
    let mut out = Vec::new();
    host.push(&bytes, &mut out, &mut Vec::new());
    assert_eq!(out.len(), 50);
    let t = half_count(&host, InertialSensor::WideRangeAccel);
    for (i, s) in out.iter().enumerate() {
        assert!(within(s.acc.expect("acc"), motion(i).0, t));
    }
}

#[test]
fn timestamp_wrap_is_unwrapped_and_time_is_monotonic() {
    let config = ShimmerDeviceConfig {
        initial_timestamp: TS_MASK - 3 * 640 + 7,
        ..ShimmerDeviceConfig::default()
    };
    let (mut host, mut dev, _) = streaming_pair(config, ShimmerSettings::default());
    // 600 s at 51.2 Hz: one more wrap on the way.
    let n = 30_720;
    let mut bytes = Vec::new();
    for _ in 0..n {
        dev.encode_sample([0.0, 0.0, 9.81], None, &mut bytes);
    }
    let mut out = Vec::new();
    for chunk in bytes.chunks(997) {
        host.push(chunk, &mut out, &mut Vec::new());
    }
    assert_eq!(out.len(), n);
    for w in out.windows(2) {
        assert_eq!(w[1].counter - w[0].counter, 640);
        assert!(w[1].device_time_s > w[0].device_time_s);
        assert_eq!(w[1].missing_before, 0);
    }
    let span = out[n - 1].device_time_s.unwrap_or(0.0) - out[0].device_time_s.unwrap_or(0.0);
    assert!((span - (n - 1) as f64 / 51.2).abs() < 1e-9);
    assert!(out[n - 1].counter > u64::from(TS_MASK) * 2);
}

#[test]
fn skipped_samples_are_counted_missing() {
    let (mut host, mut dev, _) =
        streaming_pair(ShimmerDeviceConfig::default(), ShimmerSettings::default());
    let mut bytes = Vec::new();
    for _ in 0..5 {
        dev.encode_sample([0.0, 0.0, 9.81], None, &mut bytes);
    }
    dev.skip_samples(3);
    for _ in 0..5 {
        dev.encode_sample([0.0, 0.0, 9.81], None, &mut bytes);
    }
    let mut out = Vec::new();
    host.push(&bytes, &mut out, &mut Vec::new());
    assert_eq!(out.len(), 10);
    assert_eq!(out[5].missing_before, 3);
    assert_eq!(out[5].counter - out[4].counter, 4 * 640);
    assert_eq!(out.iter().map(|s| s.missing_before).sum::<u64>(), 3);
}

#[test]
fn garbage_between_packets_resyncs() {
    let (mut host, mut dev, _) =
        streaming_pair(ShimmerDeviceConfig::default(), ShimmerSettings::default());
    let garbage: [&[u8]; 4] = [
        &[0x13, 0x00, 0x00, 0x55, 0xAA, 0xFF, 0x8A, 0x71],
        &[0x00],
        &[
            0xFF, 0xFF, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x00,
        ],
        &[0x42; 100],
    ];
    let mut bytes = Vec::new();
    let n = 200;
    for i in 0..n {
        let (a, g) = motion(i);
        dev.encode_sample(a, Some(g), &mut bytes);
        if i % 40 == 20 {
            bytes.extend_from_slice(garbage[(i / 40) % garbage.len()]);
        }
    }
    let mut out = Vec::new();
    host.push(&bytes, &mut out, &mut Vec::new());
    let r = host.rejections();
    assert!(r.get("garbage_bytes") >= 8 + 1 + 13 + 100, "{r}");
    assert_eq!(r.get("resync"), 5, "{r}");
    assert_eq!(out.len(), n, "{r}");
    let ta = half_count(&host, InertialSensor::LowNoiseAccel);
    for (i, s) in out.iter().enumerate() {
        assert!(within(s.acc.expect("acc"), motion(i).0, ta));
        assert_eq!(s.corrupt_before, i % 40 == 21, "{i}");
    }
}

#[test]
fn one_percent_corrupted_bytes() {
    let (mut host, mut dev, _) =
        streaming_pair(ShimmerDeviceConfig::default(), ShimmerSettings::default());
    let n = 20_000;
    let len = host.layout().map(|l| l.packet_len).unwrap_or(0);
    assert_eq!(len, 24);
    let mut bytes = Vec::new();
    for i in 0..n {
        let (a, g) = motion(i);
        dev.encode_sample(a, Some(g), &mut bytes);
    }
    let mut rng = Rng::new(0x9E37_79B9_7F4A_7C15);
    let mut intact = vec![true; n];
    // The first packets stay intact: they anchor the clock.
    for (k, b) in bytes.iter_mut().enumerate().skip(10 * len) {
        if rng.uniform() < 0.01 {
            let old = *b;
            while *b == old {
                *b = (rng.next_u64() >> 56) as u8;
            }
            intact[k / len] = false;
        }
    }
    let mut out = Vec::new();
    for chunk in bytes.chunks(61) {
        host.push(chunk, &mut out, &mut Vec::new());
    }
    let ta = half_count(&host, InertialSensor::LowNoiseAccel);
    let tg = half_count(&host, InertialSensor::Gyro).map(f64::to_radians);
    let (mut right_intact, mut wrong) = (0usize, 0usize);
    for w in out.windows(2) {
        assert!(w[1].counter > w[0].counter);
    }
    for s in &out {
        let d = s.counter.wrapping_sub(12_345);
        let idx = (d / 640) as usize;
        let ok = d % 640 == 0 && idx < n && {
            let (a, g) = motion(idx);
            within(s.acc.unwrap_or([f64::NAN; 3]), a, ta)
                && within(s.gyr.unwrap_or([f64::NAN; 3]), g, tg)
        };
        if ok && intact[idx] {
            right_intact += 1;
        } else if !ok {
            wrong += 1;
        }
    }
    let n_intact = intact.iter().filter(|v| **v).count();
    let frac_intact = right_intact as f64 / n_intact as f64;
    let frac_wrong = wrong as f64 / out.len() as f64;
    eprintln!(
        "1% corruption: {} packets, {} intact, {} decoded; intact decoded {:.3}, wrong among decoded {:.3}; {}",
        n,
        n_intact,
        out.len(),
        frac_intact,
        frac_wrong,
        host.rejections()
    );
    assert!(frac_intact > 0.95, "{frac_intact}");
    assert!(frac_wrong < 0.15, "{frac_wrong}");
    assert!(host.rejections().get("resync") > 0);
}

fn messy_transcript() -> (Vec<u8>, ShimmerDevice) {
    let mut dev = ShimmerDevice::default();
    let mut host = ShimmerDecoder::new(ShimmerSettings::default()).expect("settings");
    let mut bytes = connect(&mut host, &mut dev);
    let mut rng = Rng::new(7);
    for i in 0..400 {
        let (a, g) = motion(i);
        dev.encode_sample(a, Some(g), &mut bytes);
        if i % 97 == 50 {
            bytes.extend([0x8A, STATUS_RESPONSE, 0x12]);
        }
        if i % 61 == 30 {
            for _ in 0..(rng.next_u64() % 30) {
                bytes.push((rng.next_u64() >> 56) as u8);
            }
        }
    }
    (bytes, dev)
}

#[test]
fn chunked_pushes_equal_whole() {
    let (bytes, _) = messy_transcript();
    let run = |chunk: usize| {
        let mut host = ShimmerDecoder::new(ShimmerSettings::default()).expect("settings");
        let (mut out, mut to_dev) = (Vec::new(), Vec::new());
        host.on_connect(&mut to_dev);
        for c in bytes.chunks(chunk) {
            host.push(c, &mut out, &mut to_dev);
        }
        (out, to_dev, host.rejections().clone(), host.stats().clone())
    };
    let whole = run(bytes.len());
    assert!(whole.0.len() > 390, "{}", whole.0.len());
    assert_eq!(whole.3.instream_responses, 4);
    for chunk in [1, 2, 3, 7, 24, 25, 100] {
        assert_eq!(run(chunk), whole, "chunk {chunk}");
    }
}

#[test]
fn capture_decodes_like_the_live_decoder() {
    let (bytes, _) = messy_transcript();
    let mut host = ShimmerDecoder::new(ShimmerSettings::default()).expect("settings");
    let mut live = Vec::new();
    host.on_connect(&mut Vec::new());
    host.push(&bytes, &mut live, &mut Vec::new());
    let cap = decode_capture(&bytes, &ShimmerSettings::default()).expect("capture");
    assert_eq!(cap.samples, live);
    assert_eq!(cap.rate_hz, Some(51.2));
    assert_eq!(cap.layout.as_ref().map(|l| l.channels.len()), Some(10));
    assert_eq!(&cap.rejections, host.rejections());
}

#[test]
fn passive_layout_from_settings_uses_nominal_calibration() {
    let config = ShimmerDeviceConfig {
        sensors: ShimmerSensors {
            low_noise_accel: true,
            wide_range_accel: false,
            gyro: true,
            mag: false,
            battery: false,
        },
        low_noise_calibration: None,
        gyro_calibration: None,
        rate_hz: 204.8,
        ..ShimmerDeviceConfig::default()
    };
    let mut dev = ShimmerDevice::new(config);
    let settings = ShimmerSettings {
        configure: false,
        channels: Some(vec![0, 1, 2, 10, 11, 12]),
        rate_hz: Some(204.8),
        ..ShimmerSettings::default()
    };
    let mut host = ShimmerDecoder::new(settings.clone()).expect("settings");
    let mut to_dev = Vec::new();
    host.on_connect(&mut to_dev);
    assert!(to_dev.is_empty());
    assert_eq!(host.state(), LinkState::Streaming);
    // Mid-stream: starts with the tail of a packet.
    let mut bytes = vec![0x34, 0x12, 0x00, 0x07];
    for i in 0..100 {
        let (a, g) = motion(i);
        dev.encode_sample(a, Some(g), &mut bytes);
    }
    let mut out = Vec::new();
    host.push(&bytes, &mut out, &mut to_dev);
    host.finish(&mut out);
    assert!(to_dev.is_empty());
    assert_eq!(out.len(), 100);
    assert_eq!(
        host.calibration(InertialSensor::Gyro).map(|a| a.source),
        Some(CalibrationSource::Nominal)
    );
    let ta = half_count(&host, InertialSensor::LowNoiseAccel);
    for (i, s) in out.iter().enumerate() {
        assert!(within(s.acc.expect("acc"), motion(i).0, ta));
    }
    assert!(host.advice().is_some_and(|a| a.contains("nominal")));
    let cap = decode_capture(&bytes, &settings).expect("capture");
    assert_eq!(cap.samples, out);
}

#[test]
fn erased_calibration_falls_back_to_nominal() {
    let config = ShimmerDeviceConfig {
        low_noise_calibration: None,
        ..ShimmerDeviceConfig::default()
    };
    let (mut host, mut dev, _) = streaming_pair(config, ShimmerSettings::default());
    let a = host
        .calibration(InertialSensor::LowNoiseAccel)
        .expect("calibration");
    assert_eq!(a.source, CalibrationSource::Nominal);
    assert_eq!(a.calibration.offset, [2253.0; 3]);
    let mut bytes = Vec::new();
    dev.encode_sample([1.0, 2.0, 9.0], None, &mut bytes);
    let mut out = Vec::new();
    host.push(&bytes, &mut out, &mut Vec::new());
    host.finish(&mut out);
    assert!(within(
        out[0].acc.expect("acc"),
        [1.0, 2.0, 9.0],
        half_count(&host, InertialSensor::LowNoiseAccel)
    ));
    assert!(host
        .advice()
        .is_some_and(|m| m.contains("low-noise accelerometer")));
}

#[test]
fn no_accelerometer_gives_advice() {
    let config = ShimmerDeviceConfig {
        sensors: ShimmerSensors {
            low_noise_accel: false,
            wide_range_accel: false,
            gyro: true,
            mag: false,
            battery: true,
        },
        ..ShimmerDeviceConfig::default()
    };
    let (host, _, _) = streaming_pair(config, ShimmerSettings::default());
    let advice = host.advice().expect("advice");
    assert!(advice.contains("no accelerometer"), "{advice}");
    assert!(
        advice.contains("0x80") && advice.contains("0x10"),
        "{advice}"
    );
}

#[test]
fn silent_device_fails_with_what_to_check() {
    let mut host = ShimmerDecoder::new(ShimmerSettings::default()).expect("settings");
    let mut to_dev = Vec::new();
    host.on_connect(&mut to_dev);
    assert_eq!(to_dev, [STOP_STREAMING_COMMAND]);
    for i in 1..=10 {
        host.on_idle(f64::from(i) * 0.5, &mut to_dev);
    }
    assert_eq!(to_dev, [STOP_STREAMING_COMMAND; 4]);
    match host.state() {
        LinkState::Failed(m) => assert!(m.contains("paired") && m.contains("baud"), "{m}"),
        s => panic!("{s:?}"),
    }
}

#[test]
fn lost_command_is_resent() {
    let mut dev = ShimmerDevice::default();
    let mut host = ShimmerDecoder::new(ShimmerSettings::default()).expect("settings");
    let (mut to_dev, mut to_host, mut out) = (Vec::new(), Vec::new(), Vec::new());
    host.on_connect(&mut to_dev);
    dev.on_host_bytes(&to_dev, &mut to_host);
    to_dev.clear();
    host.push(&to_host, &mut out, &mut to_dev);
    assert_eq!(to_dev, [INQUIRY_COMMAND]);
    // The inquiry is lost; after a second of silence it is sent again.
    to_dev.clear();
    host.on_idle(1.0, &mut to_dev);
    assert_eq!(to_dev, [INQUIRY_COMMAND]);
    for _ in 0..10 {
        to_host.clear();
        dev.on_host_bytes(&to_dev, &mut to_host);
        to_dev.clear();
        host.push(&to_host, &mut out, &mut to_dev);
    }
    assert_eq!(host.state(), LinkState::Streaming);
}

#[test]
fn unanswered_calibration_uses_nominal_and_streams() {
    let mut dev = ShimmerDevice::default();
    let mut host = ShimmerDecoder::new(ShimmerSettings {
        retries: 1,
        ..ShimmerSettings::default()
    })
    .expect("settings");
    let (mut to_dev, mut to_host, mut out) = (Vec::new(), Vec::new(), Vec::new());
    host.on_connect(&mut to_dev);
    for _ in 0..20 {
        to_host.clear();
        // This firmware ignores calibration requests.
        let cmds: Vec<u8> = to_dev
            .drain(..)
            .filter(|c| ![0x13, 0x16, 0x1C].contains(c))
            .collect();
        dev.on_host_bytes(&cmds, &mut to_host);
        host.push(&to_host, &mut out, &mut to_dev);
        if to_dev.is_empty() {
            host.on_idle(1.0, &mut to_dev);
        }
    }
    assert_eq!(host.state(), LinkState::Streaming);
    assert_eq!(
        host.calibration(InertialSensor::Gyro).map(|a| a.source),
        Some(CalibrationSource::Nominal)
    );
    assert!(host.advice().is_some_and(|m| m.contains("unanswered")));
}

#[test]
fn all_calibration_response_and_host_commands() {
    let mut dev = ShimmerDevice::default();
    let mut to_host = Vec::new();
    // Set sensors (LN accel + wide-range accel) and 256 Hz, then ask.
    dev.on_host_bytes(&[SET_SENSORS_COMMAND, 0x80, 0x10, 0x00], &mut to_host);
    dev.on_host_bytes(&[SET_SAMPLING_RATE_COMMAND, 128], &mut to_host);
    dev.on_host_bytes(&[0], &mut to_host);
    assert_eq!(to_host, [ACK_COMMAND_PROCESSED; 2]);
    assert_eq!(dev.divider(), 128);
    to_host.clear();
    dev.on_host_bytes(
        &[
            INQUIRY_COMMAND,
            GET_ALL_CALIBRATION_COMMAND,
            START_STREAMING_COMMAND,
        ],
        &mut to_host,
    );
    for i in 0..20 {
        dev.encode_sample(motion(i).0, None, &mut to_host);
    }
    let cap = decode_capture(&to_host, &ShimmerSettings::default()).expect("capture");
    assert_eq!(cap.samples.len(), 20);
    assert_eq!(cap.rate_hz, Some(256.0));
    assert!(cap.samples.iter().all(|s| s.gyr.is_none()));
    assert_eq!(cap.rejections.total(), 0, "{}", cap.rejections);
    assert_eq!(cap.advice, None);
}

#[test]
fn calibration_block_round_trip() {
    let c = ShimmerDeviceConfig::default()
        .gyro_calibration
        .expect("cal");
    let b = c.to_block(100.0);
    let p = InertialCalibration::from_block(&b, 100.0).expect("stored");
    assert_eq!(p.to_block(100.0), b);
    assert!((p.sensitivity[0] - 65.53).abs() < 1e-9);
    assert_eq!(InertialCalibration::from_block(&[0xFF; 21], 100.0), None);
    assert_eq!(InertialCalibration::from_block(&[0x00; 21], 1.0), None);
    assert_eq!(InertialCalibration::from_block(&b[..20], 100.0), None);
}

#[test]
fn settings_are_checked() {
    let bad = |s: ShimmerSettings| ShimmerDecoder::new(s).err();
    let d = ShimmerSettings::default;
    assert_eq!(
        bad(ShimmerSettings {
            channels: Some(vec![0, 1, 2]),
            ..d()
        }),
        Some(ShimmerSettingsError::ChannelsWithoutRate)
    );
    assert!(matches!(
        bad(ShimmerSettings {
            channels: Some(vec![0x50]),
            rate_hz: Some(51.2),
            ..d()
        }),
        Some(ShimmerSettingsError::UnknownChannel(0x50))
    ));
    assert!(matches!(
        bad(ShimmerSettings {
            wide_range_g: 3,
            ..d()
        }),
        Some(ShimmerSettingsError::BadWideRange(3))
    ));
    assert!(matches!(
        bad(ShimmerSettings {
            gyro_dps: 300,
            ..d()
        }),
        Some(ShimmerSettingsError::BadGyroRange(300))
    ));
    assert!(matches!(
        bad(ShimmerSettings {
            rate_hz: Some(0.0),
            ..d()
        }),
        Some(ShimmerSettingsError::BadRate(_))
    ));
    assert!(matches!(
        bad(ShimmerSettings {
            timeout_s: f64::NAN,
            ..d()
        }),
        Some(ShimmerSettingsError::BadTimeout(_))
    ));
}

#[test]
fn settings_deserialize_with_defaults() {
    use serde::de::value::{Error, MapDeserializer};
    use serde::de::IntoDeserializer;
    let map =
        MapDeserializer::<_, Error>::new([("configure", false.into_deserializer())].into_iter());
    let s = ShimmerSettings::deserialize(map).expect("settings");
    assert!(!s.configure);
    assert_eq!(s.retries, 3);
    let map = MapDeserializer::<_, Error>::new([("bogus", true.into_deserializer())].into_iter());
    assert!(ShimmerSettings::deserialize(map).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_bytes_never_panic(
        data in proptest::collection::vec(any::<u8>(), 0..2048),
        cut in 1usize..64,
    ) {
        let passive = ShimmerSettings {
            configure: false,
            channels: Some(vec![0, 1, 2, 3, 10, 11, 12, 0x1B, 0x1D]),
            rate_hz: Some(51.2),
            ..ShimmerSettings::default()
        };
        for settings in [ShimmerSettings::default(), passive] {
            let mut host = ShimmerDecoder::new(settings).expect("settings");
            let (mut out, mut to_dev) = (Vec::new(), Vec::new());
            host.on_connect(&mut to_dev);
            for (k, chunk) in data.chunks(cut).enumerate() {
                host.push(chunk, &mut out, &mut to_dev);
                if k % 5 == 4 {
                    host.on_idle(1.5, &mut to_dev);
                }
            }
            host.finish(&mut out);
            let _ = (host.advice(), host.state(), host.rate_hz());
            for w in out.windows(2) {
                prop_assert!(w[1].counter >= w[0].counter);
            }
        }
        let mut dev = ShimmerDevice::default();
        let mut to_host = Vec::new();
        for chunk in data.chunks(cut) {
            dev.on_host_bytes(chunk, &mut to_host);
        }
        dev.encode_sample([f64::NAN, 1e300, -1e300], Some([f64::INFINITY; 3]), &mut to_host);
    }

    #[test]
    fn device_output_with_inserted_garbage_never_panics(
        garbage in proptest::collection::vec(any::<u8>(), 0..64),
        at in 0usize..4000,
    ) {
        let (mut bytes, _) = messy_transcript();
        // In the data stream: a response not right after its
        // acknowledgement is (rightly) not believed.
        let at = (at + 200).min(bytes.len());
        bytes.splice(at..at, garbage);
        let cap = decode_capture(&bytes, &ShimmerSettings::default()).expect("capture");
        prop_assert!(cap.samples.len() > 300);
    }
}
