//! Writers for the reference file formats: recording CSV (`t,ax,ay,az` or
//! `t,ax,ay,az,wx,wy,wz`), truth CSV (`t,upx,upy,upz,bx,by,bz`) and the meta
//! JSON (settings + derived statistics, one-space indent, as in
//! `data/sim/meta`).
//!
//! Number formats: `t` with [`SimConfig::time_decimals`] decimals (2 at
//! 100 Hz); recorded values with `decimals`; the up vector with
//! `truth_decimals`; the offset with [`SimConfig::offset_decimals`].
//! A day of recording is ~8.6 M rows, so numbers are formatted by a small
//! fixed-point formatter ([`push_fixed`]) rather than `format!`.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::config::{SimConfig, SimError};
use crate::sim::{SimMeta, SimRow, Simulation};

/// Powers of ten for the fast fixed-point formatter.
const POW10: [f64; 10] = [1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9];

/// Append `x` with `d` decimals, like `format!("{x:.d$}")` (a negative value
/// keeps its sign even when it rounds to zero, e.g. `-0.000`, as printf
/// does). Fast path: scaled integer rounding (half away from zero);
/// very large values, NaN and more than 9 decimals go through `format!`.
pub fn push_fixed(buf: &mut Vec<u8>, x: f64, d: usize) {
    if d > 9 || !x.is_finite() || x.abs() >= 1e6 {
        let _ = write!(buf, "{x:.d$}");
        return;
    }
    let p = POW10[d];
    let v = (x.abs() * p).round() as u64;
    if x.is_sign_negative() {
        buf.push(b'-');
    }
    let p_int = p as u64;
    let int = v / p_int;
    let frac = v % p_int;
    let mut tmp = [0u8; 20];
    let mut i = tmp.len();
    let mut n = int;
    loop {
        i -= 1;
        tmp[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    buf.extend_from_slice(&tmp[i..]);
    if d > 0 {
        buf.push(b'.');
        let mut f = frac;
        let start = buf.len();
        buf.resize(start + d, b'0');
        for k in (0..d).rev() {
            buf[start + k] = b'0' + (f % 10) as u8;
            f /= 10;
        }
    }
}

/// Writes the recording and truth CSV files row by row.
#[derive(Debug)]
pub struct SimWriter<R: Write, T: Write> {
    rec: R,
    truth: T,
    t_dec: usize,
    dec: usize,
    up_dec: usize,
    off_dec: usize,
    gyro: bool,
    temp: bool,
    buf: Vec<u8>,
}

impl<R: Write, T: Write> SimWriter<R, T> {
    /// Write both headers; `cfg` gives the number formats and whether the
    /// recording has gyroscope columns.
    pub fn new(cfg: &SimConfig, mut rec: R, mut truth: T) -> Result<Self, SimError> {
        let gyro = cfg.gyro;
        if gyro {
            rec.write_all(b"t,ax,ay,az,wx,wy,wz")?;
        } else {
            rec.write_all(b"t,ax,ay,az")?;
        }
        if cfg.temp {
            rec.write_all(b",temp_c")?;
        }
        rec.write_all(b"\n")?;
        truth.write_all(b"t,upx,upy,upz,bx,by,bz\n")?;
        Ok(SimWriter {
            rec,
            truth,
            t_dec: cfg.time_decimals(),
            dec: cfg.decimals as usize,
            up_dec: cfg.truth_decimals as usize,
            off_dec: cfg.offset_decimals(),
            gyro,
            temp: cfg.temp,
            buf: Vec::with_capacity(160),
        })
    }

    /// Write one row to each file.
    pub fn write_row(&mut self, row: &SimRow) -> Result<(), SimError> {
        self.format_recording(row);
        self.rec.write_all(&self.buf)?;

        let s = &row.sample;
        let b = &mut self.buf;
        b.clear();
        push_fixed(b, s.t, self.t_dec);
        for v in row.up {
            b.push(b',');
            push_fixed(b, v, self.up_dec);
        }
        for v in row.offset {
            b.push(b',');
            push_fixed(b, v, self.off_dec);
        }
        b.push(b'\n');
        self.truth.write_all(b)?;
        Ok(())
    }

    /// The recording's line of `row` (with its newline), in the buffer.
    fn format_recording(&mut self, row: &SimRow) -> &[u8] {
        let s = &row.sample;
        let b = &mut self.buf;
        b.clear();
        push_fixed(b, s.t, self.t_dec);
        for v in s.acc {
            b.push(b',');
            push_fixed(b, v, self.dec);
        }
        if self.gyro {
            for v in s.gyr.unwrap_or([0.0; 3]) {
                b.push(b',');
                push_fixed(b, v, self.dec);
            }
        }
        if self.temp {
            b.push(b',');
            push_fixed(b, row.temp_c.unwrap_or(f64::NAN), 3);
        }
        b.push(b'\n');
        &self.buf
    }

    /// Flush and hand back the two writers.
    pub fn finish(mut self) -> Result<(R, T), SimError> {
        self.rec.flush()?;
        self.truth.flush()?;
        Ok((self.rec, self.truth))
    }
}

/// The meta JSON text (one-space indent, no trailing newline, like the
/// reference files).
pub fn meta_json(meta: &SimMeta) -> Result<String, SimError> {
    let mut out = Vec::new();
    let fmt = serde_json::ser::PrettyFormatter::with_indent(b" ");
    let mut ser = serde_json::Serializer::with_formatter(&mut out, fmt);
    serde::Serialize::serialize(meta, &mut ser)?;
    // serde_json writes valid UTF-8.
    Ok(String::from_utf8_lossy(&out).into_owned())
}

/// Write the meta JSON.
pub fn write_meta(meta: &SimMeta, mut w: impl Write) -> Result<(), SimError> {
    w.write_all(meta_json(meta)?.as_bytes())?;
    w.flush()?;
    Ok(())
}

/// The recording `incline simulate` writes (`NAME.csv`, header and rows),
/// as a byte stream generated on demand: a simulated sensor streams it
/// without writing it to disk, and whatever reads it (the CSV reader every
/// recording goes through) sees exactly the file's bytes. Memory stays at
/// one row.
#[derive(Debug)]
pub struct RecordingReader {
    sim: Simulation,
    writer: SimWriter<Vec<u8>, std::io::Sink>,
    /// Bytes of the current line (first the header) not yet read.
    line: Vec<u8>,
    pos: usize,
}

impl RecordingReader {
    /// The recording of `cfg` from its header, its first `skip` rows left
    /// out ([`Simulation::skip_rows`]: a resumed source continues there).
    pub fn new(cfg: &SimConfig, skip: u64) -> Result<Self, SimError> {
        let mut sim = Simulation::new(cfg)?;
        sim.skip_rows(skip);
        let mut writer = SimWriter::new(cfg, Vec::with_capacity(64), std::io::sink())?;
        let line = std::mem::take(&mut writer.rec);
        Ok(Self {
            sim,
            writer,
            line,
            pos: 0,
        })
    }

    /// Leaves out the next `rows` rows (before any row was read: the
    /// header still comes first); how many were skipped.
    pub fn skip_rows(&mut self, rows: u64) -> u64 {
        self.sim.skip_rows(rows)
    }

    /// The simulation behind the stream (settings, statistics so far).
    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }
}

impl std::io::Read for RecordingReader {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        let mut n = 0;
        while n < out.len() {
            if self.pos >= self.line.len() {
                let Some(row) = self.sim.next() else {
                    break;
                };
                self.line.clear();
                self.line
                    .extend_from_slice(self.writer.format_recording(&row));
                self.pos = 0;
            }
            let k = (self.line.len() - self.pos).min(out.len() - n);
            out[n..n + k].copy_from_slice(&self.line[self.pos..self.pos + k]);
            self.pos += k;
            n += k;
        }
        Ok(n)
    }
}

/// Simulate a whole trial into three writers (recording, truth, meta);
/// returns the meta (settings and derived statistics).
pub fn run(
    cfg: &SimConfig,
    rec: impl Write,
    truth: impl Write,
    meta: impl Write,
) -> Result<SimMeta, SimError> {
    let mut sim = Simulation::new(cfg)?;
    let mut w = SimWriter::new(cfg, rec, truth)?;
    for row in sim.by_ref() {
        w.write_row(&row)?;
    }
    w.finish()?;
    let m = sim.meta();
    write_meta(&m, meta)?;
    Ok(m)
}

/// Simulate a trial into `dir/NAME.csv`, `dir/NAME.truth.csv` and
/// `dir/meta/NAME.json` (the layout of `data/sim`).
pub fn write_trial(cfg: &SimConfig, dir: &Path, name: &str) -> Result<SimMeta, SimError> {
    cfg.validate()?;
    fs::create_dir_all(dir.join("meta"))?;
    let rec = BufWriter::with_capacity(1 << 16, File::create(dir.join(format!("{name}.csv")))?);
    let truth = BufWriter::with_capacity(
        1 << 16,
        File::create(dir.join(format!("{name}.truth.csv")))?,
    );
    let meta = File::create(dir.join("meta").join(format!("{name}.json")))?;
    run(cfg, rec, truth, meta)
}

#[cfg(test)]
mod tests {
    use super::push_fixed;

    fn f(x: f64, d: usize) -> String {
        let mut b = Vec::new();
        push_fixed(&mut b, x, d);
        String::from_utf8(b).expect("utf8")
    }

    #[test]
    fn recording_reader_is_the_file_and_resumes() {
        use crate::config::{Scenario, Segment, SimConfig};
        use std::io::Read;
        let cfg = SimConfig {
            scenario: Scenario::Adl,
            seg: Segment::Thigh,
            dur: 900.0,
            seed: 11,
            offset_rw: 1e-3,
            ..SimConfig::default()
        };
        let mut file = Vec::new();
        super::run(&cfg, &mut file, std::io::sink(), std::io::sink()).expect("run");
        let mut streamed = Vec::new();
        super::RecordingReader::new(&cfg, 0)
            .expect("reader")
            .read_to_end(&mut streamed)
            .expect("read");
        assert!(file == streamed, "the stream differs from the file");
        let text = String::from_utf8(file).expect("utf8");
        let lines: Vec<&str> = text.lines().collect();
        for skip in [0u64, 1, 4_999, 50_000, 89_999, 90_000] {
            let mut resumed = String::new();
            super::RecordingReader::new(&cfg, skip)
                .expect("reader")
                .read_to_string(&mut resumed)
                .expect("read");
            let mut expect = lines[0].to_string() + "\n";
            for l in &lines[1 + skip as usize..] {
                expect.push_str(l);
                expect.push('\n');
            }
            assert!(resumed == expect, "resumed after {skip} rows differs");
        }
    }

    #[test]
    fn fixed_point_formatting() {
        assert_eq!(f(0.0, 2), "0.00");
        assert_eq!(f(119.99, 2), "119.99");
        assert_eq!(f(9.6293, 4), "9.6293");
        assert_eq!(f(-1.0984, 4), "-1.0984");
        assert_eq!(f(-0.00001, 3), "-0.000");
        assert_eq!(f(0.99999, 4), "1.0000");
        assert_eq!(f(12.5, 0), "13");
        assert_eq!(f(-3.25, 1), "-3.3");
        assert_eq!(f(1e7, 2), "10000000.00");
        assert_eq!(f(1.5, 11), "1.50000000000");
        assert_eq!(f(f64::NAN, 3), "NaN");
    }

    #[test]
    fn agrees_with_format_away_from_ties() {
        let mut x = -50.0;
        while x < 50.0 {
            for d in [2, 3, 4, 5] {
                let a = f(x, d);
                let b = format!("{x:.d$}");
                if a != b {
                    // Only exact-looking ties may differ in the last digit.
                    let scaled = x.abs() * 10f64.powi(d as i32);
                    assert!((scaled.fract() - 0.5).abs() < 1e-6, "{x} {d}: {a} vs {b}");
                }
            }
            x += 0.123_456_7;
        }
    }
}
