//! Xbus: arbitrary bytes, fed in chunks whose sizes come from the data
//! itself, to the host decoder in both modes (configuring and passive) and to
//! the emulated device. Nothing may panic, and the tallies must stay sane.
#![no_main]
use incline_devices::stream::{DeviceModel, LinkState, Protocol};
use incline_devices::xbus::{self, XbusDecoder, XbusDevice, XbusSettings};
use libfuzzer_sys::fuzz_target;

/// Splits `data` into chunks: the first byte seeds the sizes (1..=64).
fn chunks(data: &[u8]) -> Vec<&[u8]> {
    let (seed, mut rest) = match data.split_first() {
        Some((s, r)) => (*s, r),
        None => return Vec::new(),
    };
    let mut out = Vec::new();
    let mut k = u32::from(seed);
    while !rest.is_empty() {
        k = k.wrapping_mul(1_103_515_245).wrapping_add(12_345);
        let n = (((k >> 16) % 64) as usize + 1).min(rest.len());
        let (a, b) = rest.split_at(n);
        out.push(a);
        rest = b;
    }
    out
}

fuzz_target!(|data: &[u8]| {
    let parts = chunks(data);
    for settings in [XbusSettings::default(), XbusSettings::passive()] {
        let mut dec = XbusDecoder::new(settings);
        let mut out = Vec::new();
        let mut to_device = Vec::new();
        dec.on_connect(&mut to_device);
        for (i, p) in parts.iter().enumerate() {
            dec.push(p, &mut out, &mut to_device);
            if i % 5 == 4 {
                dec.on_idle(0.6 * i as f64, &mut to_device);
            }
        }
        dec.finish(&mut out);
        for w in out.windows(2) {
            assert!(w[1].counter > w[0].counter, "counter must increase");
        }
        let _ = (dec.advice(), dec.rate_hz());
        if let LinkState::Failed(m) = dec.state() {
            assert!(!m.is_empty());
        }
    }
    let mut device = XbusDevice::new();
    let mut to_host = Vec::new();
    for p in &parts {
        device.on_host_bytes(p, &mut to_host);
        device.encode_sample([0.0, 0.0, 9.8], Some([0.1, 0.2, 0.3]), &mut to_host);
    }
    // Whatever the device answered is well-formed Xbus.
    let (_, rejections) = xbus::decode_messages(&to_host);
    assert_eq!(rejections.total(), 0);
});
