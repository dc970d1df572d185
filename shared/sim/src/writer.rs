//! Writers for the reference file formats: recording CSV (`t,ax,ay,az` or
//! `t,ax,ay,az,wx,wy,wz`), truth CSV (`t,upx,upy,upz,bx,by,bz`) and the meta
//! JSON (settings + derived statistics, one-space indent, as in
//! `data/sim/meta`).
//!
//! Number formats: `t` with [`SimConfig::time_decimals`] decimals (2 at
//! 100 Hz); recorded values with `decimals`; the up vector with
//! `truth_decimals`; the offset with [`SimConfig::offset_decimals`].

use std::fmt::Write as _;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::config::{SimConfig, SimError};
use crate::sim::{SimMeta, SimRow, Simulation};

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
    buf: String,
}

impl<R: Write, T: Write> SimWriter<R, T> {
    /// Write both headers; `cfg` gives the number formats and whether the
    /// recording has gyroscope columns.
    pub fn new(cfg: &SimConfig, mut rec: R, mut truth: T) -> Result<Self, SimError> {
        let gyro = cfg.gyro;
        if gyro {
            rec.write_all(b"t,ax,ay,az,wx,wy,wz\n")?;
        } else {
            rec.write_all(b"t,ax,ay,az\n")?;
        }
        truth.write_all(b"t,upx,upy,upz,bx,by,bz\n")?;
        Ok(SimWriter {
            rec,
            truth,
            t_dec: cfg.time_decimals(),
            dec: cfg.decimals as usize,
            up_dec: cfg.truth_decimals as usize,
            off_dec: cfg.offset_decimals(),
            gyro,
            buf: String::with_capacity(128),
        })
    }

    /// Write one row to each file.
    pub fn write_row(&mut self, row: &SimRow) -> Result<(), SimError> {
        let s = &row.sample;
        let b = &mut self.buf;
        b.clear();
        let (td, d) = (self.t_dec, self.dec);
        // Writing to a String cannot fail.
        let _ = write!(b, "{:.*},{:.*},{:.*},{:.*}", td, s.t, d, s.acc[0], d, s.acc[1], d, s.acc[2]);
        if self.gyro {
            let w = s.gyr.unwrap_or([0.0; 3]);
            let _ = write!(b, ",{:.*},{:.*},{:.*}", d, w[0], d, w[1], d, w[2]);
        }
        b.push('\n');
        self.rec.write_all(b.as_bytes())?;

        b.clear();
        let (u, o) = (self.up_dec, self.off_dec);
        let _ = writeln!(
            b,
            "{:.*},{:.*},{:.*},{:.*},{:.*},{:.*},{:.*}",
            td, s.t, u, row.up[0], u, row.up[1], u, row.up[2], o, row.offset[0], o, row.offset[1], o, row.offset[2]
        );
        self.truth.write_all(b.as_bytes())?;
        Ok(())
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

/// Simulate a whole trial into three writers (recording, truth, meta);
/// returns the meta (settings and derived statistics).
pub fn run(cfg: &SimConfig, rec: impl Write, truth: impl Write, meta: impl Write) -> Result<SimMeta, SimError> {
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
    let truth = BufWriter::with_capacity(1 << 16, File::create(dir.join(format!("{name}.truth.csv")))?);
    let meta = File::create(dir.join("meta").join(format!("{name}.json")))?;
    run(cfg, rec, truth, meta)
}
