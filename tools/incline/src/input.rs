//! Loading recordings: CSV, Axivity `.cwa` or an incline raw recording of a
//! live device, chosen by content (the `MD` header, the raw blocks) rather
//! than by name, with what was skipped reported on stderr.

use anyhow::{Context, Result};
use incline_filter::Sample;
use std::path::Path;

/// A loaded recording and what the reader had to say about it.
pub struct Recording {
    /// The samples, in file order.
    pub samples: Vec<Sample>,
    /// One-line summary for stderr.
    pub summary: String,
    /// Problems (skipped rows or sectors), one per line, for stderr.
    pub problems: Vec<String>,
}

/// Read a CSV or `.cwa` file.
pub fn load(path: &Path) -> Result<Recording> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if incline_devices::rawrec::looks_like_raw_recording(&bytes) {
        let r = incline_station::rawreplay::replay(&bytes)
            .with_context(|| format!("replaying {}", path.display()))?;
        let mut problems = r.problems.clone();
        if r.report.bad_blocks > 0 || r.report.torn_tail_bytes > 0 {
            problems.push(format!("blocks: {}", r.report));
        }
        if r.rejections.total() > 0 {
            problems.push(format!("rejected frames: {}", r.rejections));
        }
        let summary = format!(
            "{}: raw recording ({}), {} sessions, {} connections, {} samples, {} gaps",
            path.display(),
            r.protocol.map(|p| p.name()).unwrap_or("?"),
            r.sessions,
            r.connections,
            r.samples.len(),
            r.gaps
        );
        return Ok(Recording {
            samples: r.samples.into_iter().map(|s| s.sample).collect(),
            summary,
            problems,
        });
    }
    let is_cwa = bytes.len() >= 2 && &bytes[..2] == b"MD";
    if is_cwa {
        let rec = incline_devices::cwa::decode(&bytes)
            .with_context(|| format!("decoding {} as .cwa", path.display()))?;
        let i = &rec.info;
        let c = &i.counts;
        let mut problems: Vec<String> = i
            .problems
            .iter()
            .map(|p| format!("sector {}: {:?} (skipped)", p.sector, p.fault))
            .collect();
        if c.bad() > i.problems.len() {
            problems.push(format!("... {} bad sectors in all", c.bad()));
        }
        if c.truncated_bytes > 0 {
            problems.push(format!(
                "incomplete final sector ({} bytes) ignored",
                c.truncated_bytes
            ));
        }
        let summary = format!(
            "{}: .cwa {:?} device {} session {}, {} samples, {} data sectors, {} bad ({} checksum), {} other, rate {:.2} Hz measured, {} discontinuities",
            path.display(),
            i.header.hardware,
            i.header.device_id,
            i.header.session_id,
            i.samples,
            c.data_sectors,
            c.bad(),
            c.bad_checksum,
            c.other,
            i.measured_rate_hz.unwrap_or(f64::NAN),
            i.discontinuities
        );
        let mut samples = rec.samples;
        // A rate of turn at the gyroscope's range is clipped: the filter must
        // not integrate it (it marks the sample GYRO_UNUSED and goes on
        // with the accelerometer).
        if let Some(range) = i.gyro_range_dps {
            let lim = f64::from(range).to_radians() * 0.995;
            let mut clipped = 0usize;
            for s in samples.iter_mut() {
                if let Some(w) = s.gyr {
                    if w.iter().any(|v| v.abs() >= lim) {
                        s.gyr = Some([f64::NAN; 3]);
                        clipped += 1;
                    }
                }
            }
            if clipped > 0 {
                problems.push(format!(
                    "{clipped} samples with the gyroscope at its range (+-{range} deg/s): accelerometer only there"
                ));
            }
        }
        Ok(Recording {
            samples,
            summary,
            problems,
        })
    } else {
        let (samples, rep) = incline_devices::csv::decode(&bytes)
            .with_context(|| format!("reading {} as CSV", path.display()))?;
        let mut problems: Vec<String> = rep
            .first_skipped
            .iter()
            .map(|r| format!("line {}: {:?} (skipped)", r.line, r.fault))
            .collect();
        if rep.rows_skipped as usize > rep.first_skipped.len() {
            problems.push(format!("... {} rows skipped in all", rep.rows_skipped));
        }
        let summary = format!(
            "{}: CSV, {} samples{}, {} rows skipped",
            path.display(),
            rep.rows_read,
            if rep.has_gyro() { " with gyro" } else { "" },
            rep.rows_skipped
        );
        Ok(Recording {
            samples,
            summary,
            problems,
        })
    }
}

/// Read a TOML parameter file; unknown keys and bad values name the key.
pub fn load_params(path: Option<&Path>) -> Result<incline_filter::Params> {
    let p: incline_filter::Params = match path {
        None => Default::default(),
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            toml::from_str(&text).with_context(|| format!("in {}", path.display()))?
        }
    };
    p.validate().with_context(|| {
        format!(
            "in {}",
            path.map(|p| p.display().to_string()).unwrap_or_default()
        )
    })?;
    Ok(p)
}
