//! A long `.cwa` recording made of a short one's data sectors, for
//! measuring `incline estimate` on a day: the sectors are repeated with
//! continuing sequence numbers and timestamps moved on by the tile's span
//! (measured from the first and last sectors' time anchors, the fraction
//! of a second included and `timestampOffset` compensated, so the times
//! join without a discontinuity), checksums recomputed. AX3 packed
//! (`0x30`, 120 samples a sector) at one rate, as the AX3 test file.
//!
//!     cargo run --release -p incline-store --example tile_cwa -- IN.cwa OUT.cwa SECTORS
//!
//! A 100 Hz day: `ax3_testfile.cwa` (145 sectors) tiled to 72,000 sectors
//! (8,640,000 samples, 36,865,024 bytes).

use std::io::Write;

const HEADER: usize = 1024;
const SECTOR: usize = 512;

fn u16_at(s: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([s[i], s[i + 1]])
}

fn u32_at(s: &[u8], i: usize) -> u32 {
    u32::from_le_bytes([s[i], s[i + 1], s[i + 2], s[i + 3]])
}

fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * ((m + 9) % 12) + 2) / 5 + d - 1;
    era * 146_097 + yoe * 365 + yoe / 4 - yoe / 100 + doy - 719_468
}

fn civil_from_days(z: i64) -> (i64, i64, i64) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

fn unpack(v: u32) -> i64 {
    let f = |shift: u32, bits: u32| i64::from((v >> shift) & ((1 << bits) - 1));
    days_from_civil(2000 + f(26, 6), f(22, 4), f(17, 5)) * 86_400
        + f(12, 5) * 3600
        + f(6, 6) * 60
        + f(0, 6)
}

fn pack(t: i64) -> u32 {
    let (y, m, d) = civil_from_days(t.div_euclid(86_400));
    let s = t.rem_euclid(86_400);
    (((y - 2000) as u32) << 26)
        | ((m as u32) << 22)
        | ((d as u32) << 17)
        | (((s / 3600) as u32) << 12)
        | ((((s / 60) % 60) as u32) << 6)
        | ((s % 60) as u32)
}

/// Whole seconds, the 16-bit fraction and the anchor (sample index the
/// time holds at) of a sector.
fn time_of(s: &[u8], rate: i64) -> (i64, i64, i64) {
    let f16 = i64::from(u16_at(s, 4) & 0x7fff) << 1;
    let anchor = i64::from(u16_at(s, 26) as i16) + ((f16 * rate) >> 16);
    (unpack(u32_at(s, 14)), f16, anchor)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [input, output, n] = args.as_slice() else {
        return Err("give IN.cwa OUT.cwa SECTORS".into());
    };
    let n: usize = n.parse()?;
    let bytes = std::fs::read(input)?;
    let (header, body) = bytes.split_at_checked(HEADER).ok_or("no header")?;
    let sectors: Vec<&[u8]> = body.chunks_exact(SECTOR).collect();
    let (first, last) = match (sectors.first(), sectors.last()) {
        (Some(f), Some(l)) if sectors.len() > 1 => (*f, *l),
        _ => return Err("fewer than two sectors".into()),
    };
    let rate = (3200.0 / f64::from(1u32 << (15 - u32::from(first[24] & 0x0f)))) as i64;
    let per = 120.0;
    let (w0, f0, a0) = time_of(first, rate);
    let (w1, f1, a1) = time_of(last, rate);
    let span_t = (w1 - w0) as f64 + (f1 - f0) as f64 / 65536.0;
    let span_i = (sectors.len() - 1) as f64 * per + (a1 - a0) as f64;
    let tile_t = sectors.len() as f64 * per * span_t / span_i;
    let seq0 = u32_at(first, 10);
    let mut out = std::io::BufWriter::new(std::fs::File::create(output)?);
    out.write_all(header)?;
    for k in 0..n {
        let (tile, i) = (k / sectors.len(), k % sectors.len());
        let mut s = sectors[i].to_vec();
        let (w, f16, anchor) = time_of(&s, rate);
        let t = w as f64 + f16 as f64 / 65536.0 + tile as f64 * tile_t;
        let nw = t.floor();
        let nf16 = ((((t - nw) * 65536.0).round() as i64) & !1).min(65534);
        let noff = anchor - ((nf16 * rate) >> 16);
        s[10..14].copy_from_slice(&(seq0.wrapping_add(k as u32)).to_le_bytes());
        s[14..18].copy_from_slice(&pack(nw as i64).to_le_bytes());
        s[4..6].copy_from_slice(&(0x8000u16 | (nf16 >> 1) as u16).to_le_bytes());
        s[26..28].copy_from_slice(&(i16::try_from(noff)?).to_le_bytes());
        s[510..512].copy_from_slice(&[0, 0]);
        let sum = s.chunks_exact(2).fold(0u16, |a, w| {
            a.wrapping_add(u16::from_le_bytes([w[0], w[1]]))
        });
        s[510..512].copy_from_slice(&sum.wrapping_neg().to_le_bytes());
        out.write_all(&s)?;
    }
    out.flush()?;
    println!(
        "{n} sectors, tile of {} sectors spans {tile_t:.6} s",
        sectors.len()
    );
    Ok(())
}
