//! One estimate row as numbers: exactly the values a reader gets by parsing
//! the CSV text that `incline_devices::estimate_csv` writes.
//!
//! Why: a Parquet file written directly from estimates and one converted
//! from a CSV journal must be equal, value for value. So the columnar
//! formats never store the filter's raw f64; they store the CSV text's
//! value, `±n / 10^d` with `n` the rounded scaled integer the formatter
//! prints. For `n < 2^53` and `d <= 22` that one IEEE division is the
//! correctly rounded value of the decimal text (both operands are exact),
//! which is what any correct `parse::<f64>()` returns; the rare larger
//! magnitudes go through the same text.

use incline_devices::estimate_csv;
use incline_filter::Estimate;

/// Column names, in CSV order (the last one, `flags`, is an integer).
pub const COLUMNS: [&str; 17] = [
    "t",
    "incl_deg",
    "upx",
    "upy",
    "upz",
    "bx",
    "by",
    "bz",
    "sbx",
    "sby",
    "sbz",
    "pitch_deg",
    "roll_deg",
    "fax",
    "fay",
    "faz",
    "flags",
];

/// Number of f64 columns (all but `flags`).
pub const VALUE_COLUMNS: usize = 16;

/// Decimals of each value column, as `estimate_csv::push_row` writes them.
pub const DECIMALS: [u32; VALUE_COLUMNS] = [6, 4, 6, 6, 6, 5, 5, 5, 5, 5, 5, 3, 3, 4, 4, 4];

const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// One row: the 16 values in [`COLUMNS`] order and the flags.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// `t` .. `faz`, in [`COLUMNS`] order.
    pub values: [f64; VALUE_COLUMNS],
    /// Quality flags.
    pub flags: u32,
}

impl Row {
    /// The row `estimate_csv::push_row` writes for `e`, as the values its
    /// text parses to.
    pub fn from_estimate(e: &Estimate) -> Self {
        let (pitch, roll) = e.pitch_roll_deg();
        let raw = [
            e.t,
            e.incl_deg,
            e.up[0],
            e.up[1],
            e.up[2],
            e.offset[0],
            e.offset[1],
            e.offset[2],
            e.offset_sd[0],
            e.offset_sd[1],
            e.offset_sd[2],
            pitch,
            roll,
            e.free_acc[0],
            e.free_acc[1],
            e.free_acc[2],
        ];
        Self {
            values: fixed_values(&raw),
            flags: e.flags,
        }
    }

    /// Parses one CSV row (without or with its `\n`); `None` if it is not a
    /// row of 17 fields of numbers (the flags an unsigned 32-bit integer).
    pub fn parse_csv(line: &[u8]) -> Option<Self> {
        let line = line.strip_suffix(b"\n").unwrap_or(line);
        let mut values = [0.0; VALUE_COLUMNS];
        let mut fields = line.split(|&b| b == b',');
        for v in values.iter_mut() {
            *v = parse_decimal(fields.next()?)?;
        }
        let flags = parse_u32(fields.next()?)?;
        if fields.next().is_some() {
            return None;
        }
        Some(Self { values, flags })
    }

    /// Appends this row as CSV text with the newline: the same bytes
    /// `estimate_csv::push_row` wrote for the estimate it came from.
    pub fn push_csv(&self, out: &mut Vec<u8>) {
        for (i, v) in self.values.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            estimate_csv::push_fixed(out, *v, DECIMALS[i]);
        }
        out.push(b',');
        let mut digits = [0u8; 10];
        let mut i = digits.len();
        let mut n = self.flags;
        loop {
            i -= 1;
            digits[i] = b'0' + (n % 10) as u8;
            n /= 10;
            if n == 0 {
                break;
            }
        }
        out.extend_from_slice(&digits[i..]);
        out.push(b'\n');
    }

    /// Whether two rows are the same bit for bit (NaN equal to NaN).
    pub fn same(&self, other: &Row) -> bool {
        self.flags == other.flags
            && self
                .values
                .iter()
                .zip(other.values.iter())
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

/// 10^d of each value column's decimals.
const SCALES: [f64; VALUE_COLUMNS] = {
    let mut s = [0.0; VALUE_COLUMNS];
    let mut i = 0;
    while i < VALUE_COLUMNS {
        s[i] = POW10[DECIMALS[i] as usize];
        i += 1;
    }
    s
};

/// [`fixed_value`] of every value column at once, the same bits: branch
/// free for `|v| * 10^d < 2^52` (every realistic estimate), so the 16
/// roundings and divisions overlap instead of waiting on mispredicted
/// branches (the signs are as good as random); any other value sends the
/// row through [`fixed_value`] one value at a time.
///
/// Below 2^52, `(x + 2^52) - 2^52` is `x` rounded to an integer (exact),
/// one less when that is above `x` gives `floor(x)`, and `x - floor(x)` is
/// exact: the same `n` as [`fixed_value`]'s integer path, then the same
/// division.
#[inline]
pub fn fixed_values(raw: &[f64; VALUE_COLUMNS]) -> [f64; VALUE_COLUMNS] {
    const TWO52: f64 = 4_503_599_627_370_496.0;
    const SIGN: u64 = 1 << 63;
    let mut out = [0.0; VALUE_COLUMNS];
    let mut fast = true;
    for i in 0..VALUE_COLUMNS {
        let v = raw[i];
        let p = SCALES[i];
        let x = v.abs() * p;
        // False for NaN and infinities too.
        fast &= x < TWO52;
        let r = (x + TWO52) - TWO52;
        let t = if r > x { r - 1.0 } else { r };
        let n = if x - t >= 0.5 { t + 1.0 } else { t };
        let y = n / p;
        let sign = v.to_bits() & if n != 0.0 { SIGN } else { 0 };
        out[i] = f64::from_bits(y.to_bits() | sign);
    }
    if !fast {
        for i in 0..VALUE_COLUMNS {
            out[i] = fixed_value(raw[i], DECIMALS[i]);
        }
    }
    out
}

/// The value of `estimate_csv::push_fixed(v, decimals)`'s text, computed
/// without the text (same rounding: half away from zero on `|v| * 10^d`).
///
/// Fast path in signed 64-bit integers (one instruction each way on x86-64,
/// where `u64` conversions are branchy sequences): below 2^53 the truncation
/// and the fraction are exact, and `t + (fraction >= 0.5)` is the
/// half-away-from-zero rounding without libm's `round` call. Non-finite
/// values and scaled values from 9e15 on take the cold path (the same
/// results as before).
#[inline]
pub fn fixed_value(v: f64, decimals: u32) -> f64 {
    let d = decimals.min(9) as usize;
    let x = v.abs() * POW10[d];
    // Also false for NaN and infinities.
    if x < 9.0e15 {
        let t = x as i64;
        let n = t + i64::from(x - t as f64 >= 0.5);
        // n <= 9e15 < 2^53: exact; the limit itself goes the text way.
        if n < 9_000_000_000_000_000 {
            let y = n as f64 / POW10[d];
            // -y for a negative v unless it rounds to 0, without a branch
            // (the sign is as good as random: a branch mispredicts).
            let sign = v.to_bits() & (u64::from(n != 0) << 63);
            return f64::from_bits(y.to_bits() | sign);
        }
    }
    fixed_value_cold(v, d)
}

#[cold]
#[inline(never)]
fn fixed_value_cold(v: f64, d: usize) -> f64 {
    if !v.is_finite() {
        return if v.is_nan() { f64::NAN } else { v };
    }
    let x = v.abs() * POW10[d];
    let t = x as u64;
    let n = if x - t as f64 >= 0.5 {
        t.saturating_add(1)
    } else {
        t
    };
    if n as f64 >= 9.0e15 {
        // push_fixed prints these with std formatting; take that text's value.
        return format!("{v:.d$}").parse().unwrap_or(v);
    }
    let x = n as f64 / POW10[d];
    if v < 0.0 && n != 0 {
        -x
    } else {
        x
    }
}

/// Parses a decimal number the way `str::parse::<f64>` does, fast for
/// the fixed-decimal text of the estimate format.
#[inline]
pub fn parse_decimal(s: &[u8]) -> Option<f64> {
    let (neg, digits) = match s.first() {
        Some(b'-') => (true, &s[1..]),
        _ => (false, s),
    };
    let mut n: u64 = 0;
    let mut count = 0usize;
    let mut frac: Option<usize> = None;
    for (i, &b) in digits.iter().enumerate() {
        match b {
            b'0'..=b'9' => {
                if count >= 15 {
                    return slow_parse(s);
                }
                n = n * 10 + u64::from(b - b'0');
                if n != 0 {
                    count += 1;
                }
            }
            b'.' if frac.is_none() => frac = Some(i),
            _ => return slow_parse(s),
        }
    }
    let d = match frac {
        Some(i) => digits.len() - i - 1,
        None => 0,
    };
    // "", "-", ".", "1." and the like are not numbers of this format.
    if digits.is_empty() || frac.is_some_and(|i| i == 0 || d == 0) || d >= POW10.len() {
        return slow_parse(s);
    }
    // n < 10^15 < 2^53 and 10^d exact: one correctly rounded division.
    let x = n as f64 / POW10[d];
    Some(if neg { -x } else { x })
}

#[cold]
fn slow_parse(s: &[u8]) -> Option<f64> {
    std::str::from_utf8(s).ok()?.parse().ok()
}

fn parse_u32(s: &[u8]) -> Option<u32> {
    if s.is_empty() || s.len() > 10 {
        return None;
    }
    let mut n: u64 = 0;
    for &b in s {
        if !b.is_ascii_digit() {
            return None;
        }
        n = n * 10 + u64::from(b - b'0');
    }
    u32::try_from(n).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn estimate(vals: &[f64; 16], flags: u32) -> Estimate {
        Estimate {
            t: vals[0],
            incl_deg: vals[1],
            up: [vals[2], vals[3], vals[4]],
            offset: [vals[5], vals[6], vals[7]],
            offset_sd: [vals[8], vals[9], vals[10]],
            free_acc: [vals[13], vals[14], vals[15]],
            flags,
        }
    }

    /// The values must be the CSV text parsed by std, bit for bit.
    fn check(e: &Estimate) {
        let mut text = Vec::new();
        estimate_csv::push_row(&mut text, e);
        let direct = Row::from_estimate(e);
        let line = std::str::from_utf8(&text).unwrap().trim_end();
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), 17);
        for i in 0..16 {
            let want: f64 = fields[i].parse().unwrap();
            assert_eq!(
                direct.values[i].to_bits(),
                want.to_bits(),
                "column {} text {} direct {}",
                COLUMNS[i],
                fields[i],
                direct.values[i]
            );
        }
        let parsed = Row::parse_csv(&text).unwrap();
        assert!(parsed.same(&direct), "{line}: {parsed:?} vs {direct:?}");
        // Back to text: exact while the scaled integer is well inside f64's
        // 53 bits (all realistic estimates; push_fixed's own rounding of
        // v * 10^d decides beyond that).
        let small = (0..16).all(|i| parsed.values[i].abs() * 10f64.powi(DECIMALS[i] as i32) < 1e15);
        if small {
            let mut again = Vec::new();
            parsed.push_csv(&mut again);
            assert_eq!(again, text, "CSV -> row -> CSV");
        }
    }

    fn value() -> impl Strategy<Value = f64> {
        prop_oneof![
            -200.0f64..200.0,
            (-2_000_000i64..2_000_000).prop_map(|k| k as f64 / 2e4), // exact halves of the last decimal
            (-2_000_000i64..2_000_000).prop_map(|k| (k as f64 + 0.5) / 1e3),
            -1e12f64..1e12,
            Just(0.0),
            Just(-0.0),
            Just(-0.000_001),
            Just(1.7e10),
            Just(-9.9e15),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4000))]
        #[test]
        fn all_at_once_equals_one_at_a_time(vals in prop::array::uniform16(prop_oneof![
            value(),
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(-f64::INFINITY),
            Just(4.5e15),
            Just(-4.503_599_627_370_496e9),
            Just(4.503_599_627_370_495e9),
        ])) {
            let all = fixed_values(&vals);
            for i in 0..VALUE_COLUMNS {
                let one = fixed_value(vals[i], DECIMALS[i]);
                prop_assert_eq!(all[i].to_bits(), one.to_bits(), "column {} value {}", COLUMNS[i], vals[i]);
            }
        }

        #[test]
        fn values_equal_the_csv_text(vals in prop::array::uniform16(value()), flags in any::<u32>()) {
            let mut vals = vals;
            // up drives pitch/roll; keep a few rows with a realistic unit vector.
            if flags % 3 == 0 {
                let n = (vals[2] * vals[2] + vals[3] * vals[3] + vals[4] * vals[4]).sqrt();
                if n > 0.0 {
                    for v in &mut vals[2..5] {
                        *v /= n;
                    }
                }
            }
            check(&estimate(&vals, flags));
        }
    }

    #[test]
    fn fixed_cases() {
        let mut v = [0.0; 16];
        for x in [
            0.5, -0.5, 2.5e-6, -2.5e-6, 1.0000005, 12.34565, -98.76545, 9.0e9, -9.0e9, 1e15, 3e-7,
        ] {
            v.iter_mut().for_each(|y| *y = x);
            check(&estimate(&v, 255));
        }
        assert_eq!(fixed_value(-0.000_000_1, 6).to_bits(), 0.0f64.to_bits());
        assert!(fixed_value(f64::NAN, 3).is_nan());
    }

    #[test]
    fn rejects_what_is_not_a_row() {
        assert!(Row::parse_csv(estimate_csv::HEADER.as_bytes()).is_none());
        assert!(Row::parse_csv(b"1,2,3").is_none());
        let mut text = Vec::new();
        estimate_csv::push_row(&mut text, &estimate(&[1.0; 16], 4));
        let mut extra = text.clone();
        extra.pop();
        extra.extend_from_slice(b",9\n");
        assert!(Row::parse_csv(&extra).is_none());
        let bad = String::from_utf8(text)
            .unwrap()
            .replace("4\n", "4294967296\n");
        assert!(Row::parse_csv(bad.as_bytes()).is_none());
        assert!(parse_decimal(b"").is_none());
        assert!(parse_decimal(b"-").is_none());
        assert!(parse_decimal(b"1.2.3").is_none());
        assert_eq!(parse_decimal(b"nan").map(f64::is_nan), Some(true));
        assert_eq!(parse_decimal(b"-inf"), Some(f64::NEG_INFINITY));
    }
}
