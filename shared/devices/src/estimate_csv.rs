//! The estimate file format: what `incline estimate` writes and the station's
//! publisher records, so both produce the same bytes for the same estimates
//! (one formatter, fixed decimals, no locale).
//!
//! Columns: `t,incl_deg,upx,upy,upz,bx,by,bz,sbx,sby,sbz` (the interface;
//! s, degrees, unit vector, m/s^2, m/s^2), then `pitch_deg,roll_deg`,
//! `fax,fay,faz` (free acceleration, m/s^2) and `flags`.

use incline_filter::Estimate;

/// The header line, without the newline.
pub const HEADER: &str =
    "t,incl_deg,upx,upy,upz,bx,by,bz,sbx,sby,sbz,pitch_deg,roll_deg,fax,fay,faz,flags";

/// Append `v` with `decimals` decimals (round half away from zero), fast
/// for the common range; non-finite values are written as `nan`/`inf`.
/// The common range (|v| 10^d below 2^52) is [`fixed_field`]'s, the one
/// formatter of the rows; the rest is here.
pub fn push_fixed(out: &mut Vec<u8>, v: f64, decimals: u32) {
    let d = decimals.min(9) as usize;
    let mut field = [0u8; FIELD];
    if let Some(len) = fixed_field_of(&mut field, v, d) {
        out.extend_from_slice(&field[..len]);
        return;
    }
    if !v.is_finite() {
        out.extend_from_slice(if v.is_nan() {
            b"nan"
        } else if v > 0.0 {
            b"inf"
        } else {
            b"-inf"
        });
        return;
    }
    // From 2^52 on: rounded by libm, and beyond 9e15 by the formatter.
    const POW: [f64; 10] = [1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9];
    let scaled = (v.abs() * POW[d]).round();
    if scaled >= 9.0e15 {
        out.extend_from_slice(format!("{v:.d$}").as_bytes());
        return;
    }
    let n = scaled as u64;
    if v < 0.0 && n != 0 {
        out.push(b'-');
    }
    // Digits right to left, two at a time, at least d + 1 of them.
    let mut buf = [b'0'; 24];
    let len = write_digits(&mut buf, n).max(d + 1);
    let digits = &buf[buf.len() - len..];
    out.extend_from_slice(&digits[..len - d]);
    if d > 0 {
        out.push(b'.');
        out.extend_from_slice(&digits[len - d..]);
    }
}

const PAIRS: &[u8; 200] = b"0001020304050607080910111213141516171819\
2021222324252627282930313233343536373839\
4041424344454647484950515253545556575859\
6061626364656667686970717273747576777879\
8081828384858687888990919293949596979899";

/// Writes the decimal digits of `n` at the end of `buf` (which is
/// pre-filled with '0'); returns how many.
#[inline]
fn write_digits(buf: &mut [u8; 24], mut n: u64) -> usize {
    let mut i = buf.len();
    while n >= 100 {
        let r = (n % 100) as usize * 2;
        n /= 100;
        i -= 2;
        buf[i] = PAIRS[r];
        buf[i + 1] = PAIRS[r + 1];
    }
    if n >= 10 {
        let r = n as usize * 2;
        i -= 2;
        buf[i] = PAIRS[r];
        buf[i + 1] = PAIRS[r + 1];
    } else {
        i -= 1;
        buf[i] = b'0' + n as u8;
    }
    buf.len() - i
}

/// Append an unsigned integer.
fn push_uint(out: &mut Vec<u8>, n: u64) {
    let mut buf = [b'0'; 24];
    let len = write_digits(&mut buf, n);
    out.extend_from_slice(&buf[buf.len() - len..]);
}

/// Room for one field of [`fixed_field`]: a sign, 16 digits and a point.
const FIELD: usize = 32;

/// Room for one row of [`row_fast`]: 16 fields, a comma each, the flags and
/// the newline.
const ROW: usize = 17 * (FIELD + 1) + 16;

const POW10_U64: [u64; 10] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
    1_000_000_000,
];

/// [`push_fixed`]'s bytes for `v` with `D` (at most 9) decimals, written at
/// the start of `dst`: their length; `None` where [`push_fixed`] takes its
/// slower paths (non-finite, or `|v| * 10^D` from 2^52 on). With `D` a
/// constant the divisions are multiplications and the decimal loop is
/// unrolled, and each byte is stored in place: no call per field (the
/// per-field `extend_from_slice` calls were a quarter of the recorder's
/// writer thread).
#[inline(always)]
fn fixed_field<const D: usize>(dst: &mut [u8; FIELD], v: f64) -> Option<usize> {
    const POW: [f64; 10] = [1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9];
    let d = D;
    if !v.is_finite() || d > 9 {
        return None;
    }
    let x = v.abs() * POW[d];
    if x >= 4_503_599_627_370_496.0 {
        return None;
    }
    // Below 2^52 the truncation and the fraction are exact: the same
    // integer as `x.round()` (half away from zero), without its libm call,
    // in signed integers (one instruction on x86-64).
    let t = x as i64;
    let n = (t + i64::from(x - t as f64 >= 0.5)) as u64;
    let mut int = n / POW10_U64[d];
    let mut frac = n % POW10_U64[d];
    let neg = usize::from(v < 0.0 && n != 0);
    let int_len = int.checked_ilog10().map_or(1, |l| l as usize + 1);
    let len = neg + int_len + if d > 0 { d + 1 } else { 0 };
    // Right to left: the decimals, the point, the integer digits, the sign.
    let mut p = len;
    let mut k = d;
    while k >= 2 {
        let r = (frac % 100) as usize * 2;
        frac /= 100;
        p -= 2;
        *dst.get_mut(p)? = PAIRS[r];
        *dst.get_mut(p + 1)? = PAIRS[r + 1];
        k -= 2;
    }
    if k == 1 {
        p -= 1;
        *dst.get_mut(p)? = b'0' + (frac % 10) as u8;
    }
    if d > 0 {
        p -= 1;
        *dst.get_mut(p)? = b'.';
    }
    while int >= 100 {
        let r = (int % 100) as usize * 2;
        int /= 100;
        p -= 2;
        *dst.get_mut(p)? = PAIRS[r];
        *dst.get_mut(p + 1)? = PAIRS[r + 1];
    }
    if int >= 10 {
        let r = int as usize * 2;
        p -= 2;
        *dst.get_mut(p)? = PAIRS[r];
        *dst.get_mut(p + 1)? = PAIRS[r + 1];
    } else {
        p -= 1;
        *dst.get_mut(p)? = b'0' + int as u8;
    }
    if neg == 1 {
        *dst.get_mut(0)? = b'-';
    }
    Some(len)
}

/// [`fixed_field`] with the decimals (at most 9) given at run time.
#[inline]
fn fixed_field_of(dst: &mut [u8; FIELD], v: f64, d: usize) -> Option<usize> {
    match d {
        0 => fixed_field::<0>(dst, v),
        1 => fixed_field::<1>(dst, v),
        2 => fixed_field::<2>(dst, v),
        3 => fixed_field::<3>(dst, v),
        4 => fixed_field::<4>(dst, v),
        5 => fixed_field::<5>(dst, v),
        6 => fixed_field::<6>(dst, v),
        7 => fixed_field::<7>(dst, v),
        8 => fixed_field::<8>(dst, v),
        _ => fixed_field::<9>(dst, v),
    }
}

/// One field of `D` decimals and its comma at `row[*pos..]`.
#[inline(always)]
fn put<const D: usize>(row: &mut [u8; ROW], pos: &mut usize, v: f64) -> Option<()> {
    let dst: &mut [u8; FIELD] = row.get_mut(*pos..*pos + FIELD)?.try_into().ok()?;
    *pos += fixed_field::<D>(dst, v)?;
    *row.get_mut(*pos)? = b',';
    *pos += 1;
    Some(())
}

/// One row into `row` (the bytes [`push_row_fields`] appends): its
/// length; `None` when a value needs [`push_fixed`]'s slower paths.
#[inline]
fn row_fast(row: &mut [u8; ROW], e: &Estimate, pitch: f64, roll: f64) -> Option<usize> {
    let mut pos = 0;
    let p = &mut pos;
    put::<6>(row, p, e.t)?;
    put::<4>(row, p, e.incl_deg)?;
    for v in e.up {
        put::<6>(row, p, v)?;
    }
    for v in e.offset.iter().chain(e.offset_sd.iter()) {
        put::<5>(row, p, *v)?;
    }
    put::<3>(row, p, pitch)?;
    put::<3>(row, p, roll)?;
    for v in e.free_acc {
        put::<4>(row, p, v)?;
    }
    let mut buf = [b'0'; 24];
    let len = write_digits(&mut buf, u64::from(e.flags));
    row.get_mut(pos..pos + len)?
        .copy_from_slice(&buf[buf.len() - len..]);
    pos += len;
    *row.get_mut(pos)? = b'\n';
    Some(pos + 1)
}

/// Append one estimate as a CSV row, with the newline.
pub fn push_row(out: &mut Vec<u8>, e: &Estimate) {
    let (pitch, roll) = e.pitch_roll_deg();
    let mut row = [0u8; ROW];
    match row_fast(&mut row, e, pitch, roll) {
        Some(n) => out.extend_from_slice(&row[..n]),
        None => push_row_fields(out, e, pitch, roll),
    }
}

/// [`push_row`] field by field with [`push_fixed`] (any value).
fn push_row_fields(out: &mut Vec<u8>, e: &Estimate, pitch: f64, roll: f64) {
    push_fixed(out, e.t, 6);
    out.push(b',');
    push_fixed(out, e.incl_deg, 4);
    for v in e.up {
        out.push(b',');
        push_fixed(out, v, 6);
    }
    for v in e.offset.iter().chain(e.offset_sd.iter()) {
        out.push(b',');
        push_fixed(out, *v, 5);
    }
    out.push(b',');
    push_fixed(out, pitch, 3);
    out.push(b',');
    push_fixed(out, roll, 3);
    for v in e.free_acc {
        out.push(b',');
        push_fixed(out, v, 4);
    }
    out.push(b',');
    push_uint(out, u64::from(e.flags));
    out.push(b'\n');
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(v: f64, d: u32) -> String {
        let mut o = Vec::new();
        push_fixed(&mut o, v, d);
        String::from_utf8(o).unwrap()
    }

    #[test]
    fn fixed_matches_std_formatting() {
        for &v in &[
            0.0,
            1.0,
            -1.0,
            0.5,
            -0.000_04,
            12.345_678_9,
            -98.7654,
            1e9,
            3.0e-7,
            179.99995,
        ] {
            for d in 0..8 {
                let want = format!("{v:.*}", d as usize);
                let want = if want.starts_with("-")
                    && want.trim_start_matches(['-', '0', '.']).is_empty()
                {
                    want[1..].to_string()
                } else {
                    want
                };
                let got = f(v, d);
                // std rounds half to even on the binary value; allow the last digit to differ by one.
                let (a, b): (f64, f64) = (got.parse().unwrap(), want.parse().unwrap());
                assert!(
                    (a - b).abs() <= 1.01 / 10f64.powi(d as i32),
                    "{v} {d}: {got} vs {want}"
                );
            }
        }
        assert_eq!(f(-0.0, 3), "0.000");
        assert_eq!(f(-0.00001, 3), "0.000");
        assert_eq!(f(2.5, 0), "3");
        assert_eq!(f(f64::NAN, 3), "nan");
    }

    /// The rounding without libm's `round` writes the bytes the `round`
    /// version wrote, on random values of every magnitude, exact halves of
    /// the last decimal and the edges of the fast range.
    #[test]
    fn fixed_equals_the_round_version() {
        fn reference(out: &mut Vec<u8>, v: f64, decimals: u32) {
            const POW: [f64; 10] = [1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9];
            let d = decimals.min(9) as usize;
            if !v.is_finite() {
                push_fixed(out, v, decimals);
                return;
            }
            let scaled = (v.abs() * POW[d]).round();
            if scaled >= 9.0e15 {
                out.extend_from_slice(format!("{v:.d$}").as_bytes());
                return;
            }
            let n = scaled as u64;
            if v < 0.0 && n != 0 {
                out.push(b'-');
            }
            let mut buf = [b'0'; 24];
            let len = write_digits(&mut buf, n).max(d + 1);
            let digits = &buf[buf.len() - len..];
            out.extend_from_slice(&digits[..len - d]);
            if d > 0 {
                out.push(b'.');
                out.extend_from_slice(&digits[len - d..]);
            }
        }
        let mut rng = incline_sim::rng::Rng::new(0x9e37_79b9_7f4a_7c15);
        let mut next = move || rng.next_u64();
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            2.5,
            0.499_999_999_999_999_94,
            4.503_599_627_370_495e15,
            4.503_599_627_370_496e15,
            4.503_599_627_370_497e15,
            8.999_999_999_999_999e15,
            9.0e15,
            1e300,
        ];
        for _ in 0..200_000 {
            let r = next();
            let mag = 10f64.powi((r % 40) as i32 - 20);
            let unit = (next() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
            values.push(unit * mag);
            // An exact half of the last decimal of some d.
            let k = (next() % 2_000_000_000) as f64 - 1e9;
            values.push((k + 0.5) / 10f64.powi((r % 7) as i32));
        }
        for v in values {
            for d in 0..10 {
                let (mut a, mut b) = (Vec::new(), Vec::new());
                push_fixed(&mut a, v, d);
                reference(&mut b, v, d);
                assert_eq!(a, b, "{v:e} with {d} decimals");
            }
        }
    }

    /// The in-place field and row writers give [`push_fixed`]'s bytes (or
    /// leave the value to it), on random values of every magnitude, exact
    /// halves of the last decimal, negative zero, the edges of the fast
    /// range and non-finite values; rows of such values equal the rows
    /// written field by field.
    #[test]
    fn in_place_rows_equal_push_fixed() {
        let mut rng = incline_sim::rng::Rng::new(0x2545_f491_4f6c_dd1d);
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            2.5,
            -0.000_04,
            0.000_05,
            -0.000_05,
            179.999_95,
            -179.999_95,
            0.499_999_999_999_999_94,
            4.503_599_627_370_495e15,
            4.503_599_627_370_496e15,
            4.503_599_627_370_497e15,
            4_503_599.627_370_495,
            4_503_599.627_370_497,
            9.0e15,
            1e300,
            -1e300,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            5e-324,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            99_999.999_999_5,
            9.999_999_5,
        ];
        for _ in 0..200_000 {
            let r = rng.next_u64();
            let mag = 10f64.powi((r % 40) as i32 - 20);
            let unit = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
            values.push(unit * mag);
            let k = (rng.next_u64() % 2_000_000_000) as f64 - 1e9;
            values.push((k + 0.5) / 10f64.powi((r % 10) as i32));
            values.push(f64::from_bits(rng.next_u64()));
        }
        const POW: [f64; 10] = [1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9];
        for &v in &values {
            for (d, pow) in POW.iter().enumerate() {
                let mut want = Vec::new();
                push_fixed(&mut want, v, d as u32);
                let mut dst = [0u8; FIELD];
                let got = fixed_field_of(&mut dst, v, d);
                if let Some(n) = got {
                    assert_eq!(&dst[..n], &want[..], "{v:e} with {d} decimals");
                } else {
                    let x = v.abs() * pow;
                    assert!(
                        !v.is_finite() || x >= 4_503_599_627_370_496.0,
                        "{v:e} {d}: left to push_fixed"
                    );
                }
            }
        }
        let mut pick = {
            let mut i = 0usize;
            move || {
                i = (i + 7919) % values.len();
                values[i]
            }
        };
        let (mut fast, mut fields) = (Vec::new(), Vec::new());
        for k in 0..100_000u32 {
            let mut e = Estimate {
                t: pick().abs(),
                incl_deg: pick(),
                up: [pick(), pick(), pick()],
                offset: [pick(), pick(), pick()],
                offset_sd: [pick(), pick(), pick()],
                free_acc: [pick(), pick(), pick()],
                flags: k.wrapping_mul(2_654_435_761),
            };
            if k % 3 == 0 {
                // Values as the filter makes them: all on the fast path.
                e.t = f64::from(k) * 0.01;
                e.incl_deg = e.incl_deg.clamp(-180.0, 180.0);
                e.up = e.up.map(|u| u.clamp(-1.0, 1.0));
            }
            let (pitch, roll) = e.pitch_roll_deg();
            fast.clear();
            fields.clear();
            push_row(&mut fast, &e);
            push_row_fields(&mut fields, &e, pitch, roll);
            assert_eq!(fast, fields, "{e:?}");
        }
        // Appending keeps what is there.
        let e = Estimate {
            t: 1.25,
            incl_deg: -3.5,
            up: [0.0, -0.0, 1.0],
            offset: [0.1; 3],
            offset_sd: [0.01; 3],
            free_acc: [-0.2; 3],
            flags: 0,
        };
        let mut out = b"x".to_vec();
        push_row(&mut out, &e);
        let mut want = b"x".to_vec();
        let (pitch, roll) = e.pitch_roll_deg();
        push_row_fields(&mut want, &e, pitch, roll);
        assert_eq!(out, want);
    }

    #[test]
    fn header_starts_with_the_interface() {
        assert!(HEADER.starts_with("t,incl_deg,upx,upy,upz,bx,by,bz,sbx,sby,sbz"));
    }
}
