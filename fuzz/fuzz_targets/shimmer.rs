//! Shimmer3 LogAndStream: arbitrary device bytes through the configured and
//! the passive decoder (in chunks, with idle timeouts and the end-of-capture
//! flush), and arbitrary host bytes through the emulated device. No input
//! may panic; decoded counters must stay monotonic.
#![no_main]
use incline_devices::shimmer::{decode_capture, ShimmerDecoder, ShimmerDevice, ShimmerSettings};
use incline_devices::stream::{DeviceModel, Protocol};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The first byte picks the chunk size, the rest is the stream.
    let (cut, stream) = match data.split_first() {
        Some((c, rest)) => (usize::from(*c % 64) + 1, rest),
        None => (1, data),
    };
    let passive = ShimmerSettings {
        configure: false,
        channels: Some(vec![0, 1, 2, 3, 10, 11, 12, 4, 5, 6, 0x1B, 0x1D]),
        rate_hz: Some(102.4),
        ..ShimmerSettings::default()
    };
    for settings in [ShimmerSettings::default(), passive.clone()] {
        let Ok(mut host) = ShimmerDecoder::new(settings) else {
            return;
        };
        let (mut out, mut to_device) = (Vec::new(), Vec::new());
        host.on_connect(&mut to_device);
        for (k, chunk) in stream.chunks(cut).enumerate() {
            host.push(chunk, &mut out, &mut to_device);
            if k % 7 == 6 {
                host.on_idle(1.5, &mut to_device);
            }
        }
        host.finish(&mut out);
        let _ = (
            host.state(),
            host.advice(),
            host.rate_hz(),
            host.rejections().total(),
        );
        for w in out.windows(2) {
            assert!(w[1].counter >= w[0].counter);
        }
    }
    let _ = decode_capture(stream, &passive);
    let mut device = ShimmerDevice::default();
    let mut to_host = Vec::new();
    for chunk in stream.chunks(cut) {
        device.on_host_bytes(chunk, &mut to_host);
        if device.is_streaming() {
            device.encode_sample([0.0, 0.0, 9.81], Some([0.1, 0.0, 0.0]), &mut to_host);
        }
    }
});
