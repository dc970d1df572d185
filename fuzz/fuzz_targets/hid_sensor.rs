//! HID sensor: the first byte tells how long the descriptor is (0 = use the
//! bundled sensor-hub descriptor, mutated by the following bytes); the rest
//! is split into reports at 0xFF bytes. Nothing may panic, and every report
//! must be accounted for (a sample, a rejection or an ignored report).
#![no_main]
use incline_devices::hid_sensor::{
    AccelLayout, HidSensorDecoder, HidSensorDevice, HidSensorSettings, SENSOR_HUB_DESCRIPTOR,
};
use incline_devices::stream::{DeviceModel, Protocol};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&n, rest)) = data.split_first() else {
        return;
    };
    let n = usize::from(n).min(rest.len());
    let (head, reports) = rest.split_at(n);
    let descriptor = if n == 0 {
        SENSOR_HUB_DESCRIPTOR.to_vec()
    } else {
        head.to_vec()
    };
    let settings = HidSensorSettings {
        report_interval_ms: Some(10),
    };
    let mut dec = HidSensorDecoder::new(&descriptor, settings.clone());
    let mut out = Vec::new();
    let mut to = Vec::new();
    let mut count = 0u64;
    for r in reports.split(|b| *b == 0xFF) {
        dec.push(r, &mut out, &mut to);
        count += 1;
    }
    assert_eq!(
        out.len() as u64 + dec.rejections().total() + dec.ignored_reports(),
        count
    );
    let _ = dec.advice();
    if let Ok(layout) = AccelLayout::from_descriptor(&descriptor) {
        let _ = layout.feature_report(&settings, reports.get(..8));
    }
    if let Ok(mut dev) = HidSensorDevice::with_descriptor(descriptor, 100.0) {
        let mut r = Vec::new();
        dev.encode_sample([1.0, -2.0, 9.8], Some([0.1, 0.2, 0.3]), &mut r);
        dev.on_host_bytes(reports, &mut r);
    }
});
