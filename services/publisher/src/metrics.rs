//! The publisher's scrape-time metrics: what other processes keep in files
//! (the supervisor's restart and hang counts, each calibrating worker's
//! calibration file) and the disks, read into the station's metrics at
//! every scrape of /metrics.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What the publisher reads of a calibration file
/// (`incline_process::checkpoint::CalibrationFile`; the state is skipped).
#[derive(Debug, serde::Deserialize)]
struct CalibrationHealth {
    device: String,
    written_unix_s: f64,
    summary: incline_filter::calibration::CalibrationSummary,
}

/// Sets the `incline_calibration_*` metrics from each segment's calibration
/// file (`(segment, path)`): every series is set again at every call, so a
/// sensor that moved leaves no stale series; a segment whose file is
/// missing or unreadable keeps its series with NaN.
pub fn sync_calibration(m: &incline_telemetry::CalibrationMetrics, files: &[(String, PathBuf)]) {
    if files.is_empty() {
        return;
    }
    for g in [
        &m.error_mg,
        &m.windows,
        &m.parameter,
        &m.parameter_sd,
        &m.parameter_observed,
        &m.coverage_g,
        &m.sphere_populated,
        &m.residual_sd_mg,
        &m.temperature_ref_celsius,
        &m.updated_seconds,
    ] {
        g.reset();
    }
    const AXES: [&str; 3] = ["x", "y", "z"];
    for (segment, path) in files {
        let read = std::fs::read(path)
            .map_err(|e| e.to_string())
            .and_then(|b| {
                serde_json::from_slice::<CalibrationHealth>(&b).map_err(|e| e.to_string())
            });
        let h = match read {
            Ok(h) => h,
            Err(e) => {
                tracing::debug!(segment, path = %path.display(), error = %e, "calibration file unreadable");
                let device = "";
                for when in ["before", "after"] {
                    m.error_mg
                        .with_label_values(&[segment, device, when])
                        .set(f64::NAN);
                }
                continue;
            }
        };
        let d = h.device.as_str();
        let s = &h.summary;
        let seg = segment.as_str();
        m.error_mg
            .with_label_values(&[seg, d, "before"])
            .set(s.error_before_mg.unwrap_or(f64::NAN));
        m.error_mg
            .with_label_values(&[seg, d, "after"])
            .set(s.error_after_mg.unwrap_or(f64::NAN));
        for (kind, n) in [
            ("closed", s.windows),
            ("still", s.still_windows),
            ("health", s.health_windows),
            ("idle", s.zero_sd_windows),
        ] {
            m.windows.with_label_values(&[seg, d, kind]).set(n as f64);
        }
        let params = [
            ("offset_mg", s.offset_mg, s.offset_mg_sd, s.observed[0]),
            ("gain", s.gain, s.gain_sd, s.observed[1]),
            (
                "temp_coeff_mg_per_c",
                s.temp_coeff_mg_per_c,
                s.temp_coeff_mg_per_c_sd,
                s.observed[2],
            ),
            (
                "gain_temp_per_c",
                s.gain_temp_per_c,
                s.gain_temp_per_c_sd,
                s.observed[3],
            ),
        ];
        for (name, v, sd, ob) in params {
            for k in 0..3 {
                let l = [seg, d, name, AXES[k]];
                m.parameter.with_label_values(&l).set(v[k]);
                m.parameter_sd.with_label_values(&l).set(sd[k]);
                m.parameter_observed
                    .with_label_values(&l)
                    .set(if ob[k] { 1.0 } else { 0.0 });
            }
        }
        let seen = s.still_windows > 0;
        for (axis, range) in AXES.iter().zip(&s.coverage_g) {
            for (bound, v) in ["min", "max"].iter().zip(range) {
                m.coverage_g
                    .with_label_values(&[seg, d, axis, bound])
                    .set(if seen { *v } else { f64::NAN });
            }
        }
        m.sphere_populated
            .with_label_values(&[seg, d])
            .set(if s.sphere_populated { 1.0 } else { 0.0 });
        m.residual_sd_mg
            .with_label_values(&[seg, d])
            .set(s.residual_sd_mg);
        m.temperature_ref_celsius
            .with_label_values(&[seg, d])
            .set(s.temp_ref_c.unwrap_or(f64::NAN));
        m.updated_seconds
            .with_label_values(&[seg, d])
            .set(h.written_unix_s);
    }
}

/// The supervisor's status file.
#[derive(Debug, Default, serde::Deserialize)]
struct StatusFile {
    #[serde(default)]
    restarts: BTreeMap<String, u64>,
    #[serde(default)]
    hangs: BTreeMap<String, u64>,
}

/// Brings `restarts_total{process}` and `hangs_total{process}` up to the
/// counts in the status file at `path` (counters only go up: a count below
/// the metric is ignored). A missing or corrupt file changes nothing.
pub fn sync_restarts(metrics: &incline_telemetry::StationMetrics, path: &Path) {
    let Ok(text) = std::fs::read_to_string(path) else {
        return;
    };
    let status: StatusFile = match serde_json::from_str(&text) {
        Ok(s) => s,
        Err(e) => {
            tracing::debug!(path = %path.display(), error = %e, "status file unreadable");
            return;
        }
    };
    for (counters, counts) in [
        (&metrics.restarts_total, status.restarts),
        (&metrics.hangs_total, status.hangs),
    ] {
        for (process, count) in counts {
            let c = counters.with_label_values(&[process.as_str()]);
            let have = c.get();
            if count > have {
                c.inc_by(count - have);
            }
        }
    }
}

/// Sets the disk gauges (free and total bytes of the volumes of the
/// recordings and of the state) at scrape time.
pub fn sync_disk(metrics: &incline_telemetry::StationMetrics, record: &Path, state: Option<&Path>) {
    let r = &metrics.recording;
    for (volume, path) in [("record", Some(record)), ("state", state)] {
        if let Some((free, size)) = path.and_then(crate::recording::disk_space) {
            r.disk_free_bytes
                .with_label_values(&[volume])
                .set(free as f64);
            r.disk_size_bytes
                .with_label_values(&[volume])
                .set(size as f64);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_file_brings_restart_counters_up() {
        let m = incline_telemetry::StationMetrics::new().expect("metrics");
        let dir = std::env::temp_dir().join(format!("incline-status-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = dir.join("status.json");
        let get = |name: &str| m.restarts_total.with_label_values(&[name]).get();
        sync_restarts(&m, &p); // missing: nothing
        std::fs::write(
            &p,
            r#"{"restarts": {"worker/trunk": 2, "acquire/s1": 0}, "hangs": {"worker/trunk": 1}}"#,
        )
        .expect("w");
        sync_restarts(&m, &p);
        sync_restarts(&m, &p);
        assert_eq!(get("worker/trunk"), 2);
        assert_eq!(m.hangs_total.with_label_values(&["worker/trunk"]).get(), 1);
        assert_eq!(get("acquire/s1"), 0);
        std::fs::write(&p, r#"{"restarts": {"worker/trunk": 5}}"#).expect("w");
        sync_restarts(&m, &p);
        assert_eq!(get("worker/trunk"), 5);
        std::fs::write(&p, b"{\"restarts\": {\"worker/tr").expect("w"); // torn
        sync_restarts(&m, &p);
        assert_eq!(get("worker/trunk"), 5);
        std::fs::write(&p, r#"{"restarts": {"worker/trunk": 1}}"#).expect("w");
        sync_restarts(&m, &p); // counters never go down
        assert_eq!(get("worker/trunk"), 5);
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
