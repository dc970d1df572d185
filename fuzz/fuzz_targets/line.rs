//! Line protocol: the first byte picks one of a few fixed settings and the
//! chunk size; the rest is the stream, pushed in chunks. Nothing may panic,
//! counters strictly increase, and delivered values are finite.
#![no_main]
use incline_devices::line::{Column, LineDecoder, LineSettings};
use incline_devices::stream::Protocol;
use libfuzzer_sys::fuzz_target;

fn settings(pick: u8) -> LineSettings {
    let base = LineSettings::default();
    match pick % 4 {
        0 => base,
        1 => LineSettings {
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
            time_scale: 0.001,
            acc_scale: 9.80665,
            counter_bits: 16,
            rate_hz: Some(100.0),
            max_line_bytes: 64,
            ..base
        },
        2 => LineSettings {
            separator: "whitespace".into(),
            columns: vec![
                Column::Skip,
                Column::Ax,
                Column::Ay,
                Column::Az,
                Column::Counter,
            ],
            counter_bits: 8,
            header_lines: 2,
            comment: "//".into(),
            ..base
        },
        _ => LineSettings {
            separator: ";".into(),
            columns: vec![Column::T, Column::Ax, Column::Ay, Column::Az],
            rate_hz: Some(50.0),
            comment: String::new(),
            max_line_bytes: 16,
            ..base
        },
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, stream)) = data.split_first() else {
        return;
    };
    let Ok(mut dec) = LineDecoder::new(settings(pick)) else {
        return;
    };
    let chunk = usize::from(pick >> 2).max(1);
    let mut out = Vec::new();
    let mut to = Vec::new();
    dec.on_connect(&mut to);
    for c in stream.chunks(chunk) {
        dec.push(c, &mut out, &mut to);
    }
    assert!(to.is_empty());
    assert!(out.windows(2).all(|w| w[0].counter < w[1].counter));
    assert!(out
        .iter()
        .all(|s| s.acc.is_some_and(|a| a.iter().all(|v| v.is_finite()))));
    let _ = dec.advice();
});
