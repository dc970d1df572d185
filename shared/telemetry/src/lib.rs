//! Station metrics for Prometheus dashboards, and the small synchronous
//! HTTP server that exposes them at `/metrics` (127.0.0.1 unless
//! configured otherwise).
//!
//! Names follow Prometheus conventions: an `incline_` namespace, base units
//! in the name (`_seconds`, `_meters_per_second_squared`), `_total` on
//! counters. Per sensor: samples, gaps, dropped samples. Per segment and
//! stage: latency histograms (device read -> worker, worker -> publisher,
//! end to end). Per segment: inclination, offset estimate and its sd per
//! axis, the offset-health figure (GGIR's calibration error over
//! quasi-static windows, mg) and the quasi-static fraction. Per process:
//! restarts. [`log`] is the `tracing` subscriber of every process.
#![warn(missing_docs)]

pub mod log;

use incline_layout::Estimate;
/// The Prometheus client the metrics are made of (for handles held by other crates).
pub use prometheus;
use prometheus::{
    Encoder, GaugeVec, HistogramOpts, HistogramVec, IntCounterVec, IntGaugeVec, Opts, Registry,
    TextEncoder,
};
use std::net::SocketAddr;
use std::sync::Arc;
use std::thread::JoinHandle;

/// Errors setting up metrics or their endpoint.
#[derive(Debug, thiserror::Error)]
pub enum TelemetryError {
    /// A metric could not be created or registered (a programming error:
    /// duplicate or malformed name).
    #[error("metric set-up: {0}")]
    Metric(#[from] prometheus::Error),
    /// The HTTP endpoint could not bind its address.
    #[error("cannot serve /metrics on {addr}: {why}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// What the OS said.
        why: String,
    },
}

/// Latency histogram buckets, seconds: 5 us to 1 s.
pub const LATENCY_BUCKETS_S: [f64; 14] = [
    5e-6, 1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 5e-2, 0.2, 1.0,
];

/// Every metric of a station.
#[derive(Clone)]
pub struct StationMetrics {
    /// The registry to gather from.
    pub registry: Registry,
    /// Estimates received per sensor.
    pub samples_total: IntCounterVec,
    /// Time gaps per sensor (device counter jumps, reconnects).
    pub gaps_total: IntCounterVec,
    /// Samples lost between acquisition and publisher (sequence jumps).
    pub dropped_total: IntCounterVec,
    /// Latency per segment and stage, seconds.
    pub latency_seconds: HistogramVec,
    /// Inclination per segment, degrees.
    pub inclination_degrees: GaugeVec,
    /// Offset estimate per segment and axis, m/s^2.
    pub offset_mps2: GaugeVec,
    /// Offset standard deviation per segment and axis, m/s^2.
    pub offset_sd_mps2: GaugeVec,
    /// Offset health per segment: mean | |y - b| - g | over quasi-static windows, mg.
    pub offset_health_mg: GaugeVec,
    /// Fraction of windows that were quasi-static, per segment.
    pub quasi_static_fraction: GaugeVec,
    /// Process restarts by the supervisor, per process.
    pub restarts_total: IntCounterVec,
    /// Processes the supervisor killed as hung (no heartbeat for
    /// `hang_timeout_s`), per process.
    pub hangs_total: IntCounterVec,
    /// Last estimate's sequence number per segment (to spot stalls).
    pub last_seq: IntGaugeVec,
    /// The recording: rows and bytes written, rows lost and refused, disk.
    pub recording: RecordingMetrics,
    /// The online calibration of each calibrating segment's sensor.
    pub calibration: CalibrationMetrics,
}

/// The online gain, offset and temperature calibration per segment and
/// physical sensor (`device`): health in GGIR/actipy's terms, the
/// parameters with their sd, and what the data covered. Read from the
/// sensor's calibration file at every scrape; NaN where there is no figure
/// yet (no still window).
#[derive(Clone)]
pub struct CalibrationMetrics {
    /// Calibration error, mg: mean `| |a| - 1 g |` over still windows,
    /// `when` = `before` (raw output) or `after` (calibrated).
    pub error_mg: GaugeVec,
    /// Windows, by `kind`: `closed`, `still` (used by the estimator),
    /// `health` (actipy's still windows), `idle` (an axis sd exactly 0).
    pub windows: GaugeVec,
    /// Each parameter per axis (`offset_mg`, `gain`, `temp_coeff_mg_per_c`,
    /// `gain_temp_per_c`).
    pub parameter: GaugeVec,
    /// Its sd.
    pub parameter_sd: GaugeVec,
    /// 1 when the data excited the parameter (estimated), 0 when it keeps
    /// its prior.
    pub parameter_observed: GaugeVec,
    /// Sphere coverage: smallest (`bound="min"`) and largest still-window
    /// mean per axis, g.
    pub coverage_g: GaugeVec,
    /// 1 when every axis was seen below -0.3 g and above +0.3 g (GGIR's
    /// condition for a calibration it trusts).
    pub sphere_populated: GaugeVec,
    /// Per-window residual sd of the fit, mg.
    pub residual_sd_mg: GaugeVec,
    /// Reference temperature of the temperature terms, degC.
    pub temperature_ref_celsius: GaugeVec,
    /// When the worker last wrote the calibration, Unix seconds.
    pub updated_seconds: GaugeVec,
}

/// The recording's metrics: what was written, what could not be and why,
/// and the disks it lives on.
#[derive(Clone)]
pub struct RecordingMetrics {
    /// Rows written to a segment's recording, over every publisher run.
    pub rows_total: IntCounterVec,
    /// Bytes written to a segment's recording files (compressed size).
    pub bytes_total: IntCounterVec,
    /// Rows missing from a recording, per segment and cause; each is also a
    /// gap record in the segment's `gaps.csv` and a flagged row after it.
    pub rows_lost_total: IntCounterVec,
    /// Estimates not recorded because they were no rows (a repeat of a
    /// recorded row, time not after the last row), per segment and reason.
    pub rows_refused_total: IntCounterVec,
    /// 1 while writing a segment's recording fails (disk full, I/O error).
    pub write_failing: IntGaugeVec,
    /// Free bytes for the station's files per volume (`record`, `state`).
    pub disk_free_bytes: GaugeVec,
    /// Size in bytes of each volume (`record`, `state`).
    pub disk_size_bytes: GaugeVec,
    /// Closed recording periods converted to Parquet, per segment.
    pub parquet_files_total: IntCounterVec,
}

impl StationMetrics {
    /// Create and register every metric.
    pub fn new() -> Result<Self, TelemetryError> {
        let registry = Registry::new();
        let counter =
            |name: &str, help: &str, labels: &[&str]| -> Result<IntCounterVec, TelemetryError> {
                let c = IntCounterVec::new(Opts::new(name, help), labels)?;
                registry.register(Box::new(c.clone()))?;
                Ok(c)
            };
        let gauge = |name: &str, help: &str, labels: &[&str]| -> Result<GaugeVec, TelemetryError> {
            let g = GaugeVec::new(Opts::new(name, help), labels)?;
            registry.register(Box::new(g.clone()))?;
            Ok(g)
        };
        let samples_total = counter(
            "incline_samples_total",
            "Estimates received by the publisher, per sensor.",
            &["sensor"],
        )?;
        let gaps_total = counter(
            "incline_gaps_total",
            "Time gaps seen in a sensor's stream (device counter jumps, reconnects, restarts).",
            &["sensor"],
        )?;
        let dropped_total = counter(
            "incline_dropped_samples_total",
            "Samples lost between acquisition and publisher (sequence number jumps).",
            &["sensor"],
        )?;
        let latency_seconds = HistogramVec::new(
            HistogramOpts::new(
                "incline_latency_seconds",
                "Latency per stage: device_to_worker (host receive to worker), worker_to_publisher, end_to_end (host receive to publisher).",
            )
            .buckets(LATENCY_BUCKETS_S.to_vec()),
            &["segment", "stage"],
        )?;
        registry.register(Box::new(latency_seconds.clone()))?;
        let inclination_degrees = gauge(
            "incline_inclination_degrees",
            "Inclination of the segment: angle between up and its reference axis.",
            &["segment"],
        )?;
        let offset_mps2 = gauge(
            "incline_offset_meters_per_second_squared",
            "Accelerometer offset estimate per axis (autocalibration).",
            &["segment", "axis"],
        )?;
        let offset_sd_mps2 = gauge(
            "incline_offset_sd_meters_per_second_squared",
            "Standard deviation of the offset estimate per axis: large where the data cannot reveal the offset.",
            &["segment", "axis"],
        )?;
        let offset_health_mg = gauge(
            "incline_offset_health_mg",
            "Offset health: | |y - b| - g | over the last quasi-static window, in mg (GGIR's calibration error, live).",
            &["segment"],
        )?;
        let quasi_static_fraction = gauge(
            "incline_quasi_static_ratio",
            "Fraction of offset windows that were quasi-static.",
            &["segment"],
        )?;
        let restarts_total = counter(
            "incline_process_restarts_total",
            "Processes restarted by the supervisor.",
            &["process"],
        )?;
        let hangs_total = counter(
            "incline_hangs_total",
            "Processes the supervisor killed as hung (no heartbeat for hang_timeout_s) and restarted.",
            &["process"],
        )?;
        let last_seq = IntGaugeVec::new(
            Opts::new(
                "incline_last_sequence",
                "Sequence number of the last estimate per segment.",
            ),
            &["segment"],
        )?;
        registry.register(Box::new(last_seq.clone()))?;
        let int_gauge =
            |name: &str, help: &str, labels: &[&str]| -> Result<IntGaugeVec, TelemetryError> {
                let g = IntGaugeVec::new(Opts::new(name, help), labels)?;
                registry.register(Box::new(g.clone()))?;
                Ok(g)
            };
        let recording = RecordingMetrics {
            rows_total: counter(
                "incline_recorded_rows_total",
                "Rows written to the segment's recording (over every publisher run).",
                &["segment"],
            )?,
            bytes_total: counter(
                "incline_recorded_bytes_total",
                "Bytes written to the segment's recording files, as stored (compressed).",
                &["segment"],
            )?,
            rows_lost_total: counter(
                "incline_rows_lost_total",
                "Rows missing from the segment's recording, by cause; each loss is a gap record (gaps.csv) and the row after it is flagged.",
                &["segment", "cause"],
            )?,
            rows_refused_total: counter(
                "incline_rows_refused_total",
                "Estimates that were not recorded as rows: a repeat of a recorded row, or time not after the last row.",
                &["segment", "reason"],
            )?,
            write_failing: int_gauge(
                "incline_recording_write_failing",
                "1 while writing the segment's recording fails (disk full, I/O error).",
                &["segment"],
            )?,
            disk_free_bytes: gauge(
                "incline_disk_free_bytes",
                "Bytes available to the station on the volume of its recordings (record) and of its state (state).",
                &["volume"],
            )?,
            disk_size_bytes: gauge(
                "incline_disk_size_bytes",
                "Size of the volume of the station's recordings (record) and of its state (state).",
                &["volume"],
            )?,
            parquet_files_total: counter(
                "incline_parquet_files_total",
                "Closed recording periods converted to Parquet (verified, journal removed).",
                &["segment"],
            )?,
        };
        // Label arrays written out at every metric: the dashboard test reads
        // them from this source.
        let calibration = CalibrationMetrics {
            error_mg: gauge(
                "incline_calibration_error_mg",
                "Calibration error (GGIR/actipy): mean | |a| - 1 g | over still windows, mg; when=before (raw output) or after (calibrated).",
                &["segment", "device", "when"],
            )?,
            windows: gauge(
                "incline_calibration_windows",
                "Calibration windows (10 s) by kind: closed, still (used by the estimator), health (actipy's still windows), idle (an axis sd exactly 0, not used).",
                &["segment", "device", "kind"],
            )?,
            parameter: gauge(
                "incline_calibration_parameter",
                "Calibration parameter per axis: offset_mg, gain, temp_coeff_mg_per_c (offset drift), gain_temp_per_c (gain drift).",
                &["segment", "device", "parameter", "axis"],
            )?,
            parameter_sd: gauge(
                "incline_calibration_parameter_sd",
                "Standard deviation of the calibration parameter (its prior sd where the data did not excite it).",
                &["segment", "device", "parameter", "axis"],
            )?,
            parameter_observed: gauge(
                "incline_calibration_parameter_observed",
                "1 when the data excited the calibration parameter (estimated), 0 when it keeps its prior.",
                &["segment", "device", "parameter", "axis"],
            )?,
            coverage_g: gauge(
                "incline_calibration_coverage_g",
                "Sphere coverage: smallest (bound=min) and largest (bound=max) still-window mean per axis, g.",
                &["segment", "device", "axis", "bound"],
            )?,
            sphere_populated: gauge(
                "incline_calibration_sphere_populated",
                "1 when every axis was seen below -0.3 g and above +0.3 g at rest (GGIR's condition).",
                &["segment", "device"],
            )?,
            residual_sd_mg: gauge(
                "incline_calibration_residual_sd_mg",
                "Per-window residual sd of the calibration fit, mg.",
                &["segment", "device"],
            )?,
            temperature_ref_celsius: gauge(
                "incline_calibration_temperature_reference_celsius",
                "Reference temperature of the calibration's temperature terms (NaN without temperature).",
                &["segment", "device"],
            )?,
            updated_seconds: gauge(
                "incline_calibration_updated_timestamp_seconds",
                "When the worker last wrote the sensor's calibration, Unix seconds.",
                &["segment", "device"],
            )?,
        };
        Ok(Self {
            registry,
            calibration,
            samples_total,
            gaps_total,
            dropped_total,
            latency_seconds,
            inclination_degrees,
            offset_mps2,
            offset_sd_mps2,
            offset_health_mg,
            quasi_static_fraction,
            restarts_total,
            hangs_total,
            last_seq,
            recording,
        })
    }

    /// Record one estimate of `segment` from `sensor`, received by the
    /// publisher at `recv_ns` (host monotonic clock). Looks every label up;
    /// for a stream of estimates, resolve them once with
    /// [`StationMetrics::segment`].
    pub fn observe(&self, sensor: &str, segment: &str, e: &Estimate, recv_ns: u64) {
        self.segment(sensor, segment).observe(e, recv_ns);
    }

    /// The metrics of one segment (fed by `sensor`) with their labels
    /// resolved: observing through it costs atomic updates only, no label
    /// hashing (measured: the 13 label look-ups per estimate were most of
    /// the publisher's time per row at full speed).
    pub fn segment(&self, sensor: &str, segment: &str) -> SegmentMetrics {
        let axes = ["x", "y", "z"];
        let lat = |stage: &str| self.latency_seconds.with_label_values(&[segment, stage]);
        SegmentMetrics {
            samples_total: self.samples_total.with_label_values(&[sensor]),
            gaps_total: self.gaps_total.with_label_values(&[sensor]),
            dropped_total: self.dropped_total.with_label_values(&[sensor]),
            device_to_worker: lat("device_to_worker"),
            end_to_end: lat("end_to_end"),
            worker_to_publisher: lat("worker_to_publisher"),
            inclination_degrees: self.inclination_degrees.with_label_values(&[segment]),
            offset_mps2: axes.map(|a| self.offset_mps2.with_label_values(&[segment, a])),
            offset_sd_mps2: axes.map(|a| self.offset_sd_mps2.with_label_values(&[segment, a])),
            offset_health_mg: self.offset_health_mg.with_label_values(&[segment]),
            quasi_static_fraction: self.quasi_static_fraction.with_label_values(&[segment]),
            last_seq: self.last_seq.with_label_values(&[segment]),
        }
    }

    /// The text exposition (format 0.0.4).
    pub fn render(&self) -> Vec<u8> {
        let mut buf = Vec::new();
        if let Err(e) = TextEncoder::new().encode(&self.registry.gather(), &mut buf) {
            tracing::warn!("encoding metrics: {e}");
        }
        buf
    }
}

/// One segment's metrics with their labels resolved
/// ([`StationMetrics::segment`]).
#[derive(Clone)]
pub struct SegmentMetrics {
    /// `incline_samples_total{sensor}`.
    pub samples_total: prometheus::IntCounter,
    /// `incline_gaps_total{sensor}`.
    pub gaps_total: prometheus::IntCounter,
    /// `incline_dropped_samples_total{sensor}`.
    pub dropped_total: prometheus::IntCounter,
    /// `incline_latency_seconds{segment,stage="device_to_worker"}`.
    pub device_to_worker: prometheus::Histogram,
    /// `incline_latency_seconds{segment,stage="end_to_end"}`.
    pub end_to_end: prometheus::Histogram,
    /// `incline_latency_seconds{segment,stage="worker_to_publisher"}`.
    pub worker_to_publisher: prometheus::Histogram,
    /// `incline_inclination_degrees{segment}`.
    pub inclination_degrees: prometheus::Gauge,
    /// `incline_offset_meters_per_second_squared{segment,axis}`, x y z.
    pub offset_mps2: [prometheus::Gauge; 3],
    /// `incline_offset_sd_meters_per_second_squared{segment,axis}`, x y z.
    pub offset_sd_mps2: [prometheus::Gauge; 3],
    /// `incline_offset_health_mg{segment}`.
    pub offset_health_mg: prometheus::Gauge,
    /// `incline_quasi_static_ratio{segment}`.
    pub quasi_static_fraction: prometheus::Gauge,
    /// `incline_last_sequence{segment}`.
    pub last_seq: prometheus::IntGauge,
}

impl SegmentMetrics {
    /// Record one estimate received by the publisher at `recv_ns` (host
    /// monotonic clock).
    pub fn observe(&self, e: &Estimate, recv_ns: u64) {
        self.samples_total.inc();
        let s = |a: u64, b: u64| b.saturating_sub(a) as f64 * 1e-9;
        if e.host_recv_ns > 0 {
            self.device_to_worker
                .observe(s(e.host_recv_ns, e.worker_recv_ns));
            self.end_to_end.observe(s(e.host_recv_ns, recv_ns));
        }
        self.worker_to_publisher
            .observe(s(e.worker_send_ns, recv_ns));
        if e.incl_deg.is_finite() {
            self.inclination_degrees.set(e.incl_deg);
        }
        for k in 0..3 {
            self.offset_mps2[k].set(e.offset_mps2[k]);
            self.offset_sd_mps2[k].set(e.offset_sd_mps2[k]);
        }
        if e.offset_health_mg.is_finite() {
            self.offset_health_mg.set(e.offset_health_mg);
        }
        if e.quasi_static_fraction.is_finite() {
            self.quasi_static_fraction.set(e.quasi_static_fraction);
        }
        self.last_seq.set(e.seq.min(i64::MAX as u64) as i64);
    }
}

/// The running `/metrics` endpoint. Dropping it stops the server thread.
pub struct MetricsServer {
    server: Arc<tiny_http::Server>,
    thread: Option<JoinHandle<()>>,
    /// The address actually bound (port 0 picks a free one).
    pub addr: SocketAddr,
}

/// Serve `render()` at `GET /metrics` on `addr`, on a thread of its own.
pub fn serve<F>(addr: SocketAddr, render: F) -> Result<MetricsServer, TelemetryError>
where
    F: Fn() -> Vec<u8> + Send + 'static,
{
    let server = tiny_http::Server::http(addr).map_err(|e| TelemetryError::Bind {
        addr,
        why: e.to_string(),
    })?;
    let bound = server.server_addr().to_ip().unwrap_or(addr);
    let server = Arc::new(server);
    let s = server.clone();
    let thread = std::thread::Builder::new()
        .name("metrics-http".into())
        .spawn(move || {
            for req in s.incoming_requests() {
                let resp = if req.url() == "/metrics" || req.url().starts_with("/metrics?") {
                    let ct = tiny_http::Header::from_bytes(
                        &b"Content-Type"[..],
                        &b"text/plain; version=0.0.4; charset=utf-8"[..],
                    );
                    let mut r = tiny_http::Response::from_data(render());
                    if let Ok(h) = ct {
                        r = r.with_header(h);
                    }
                    r
                } else {
                    tiny_http::Response::from_data(b"incline: see /metrics\n".to_vec())
                        .with_status_code(404)
                };
                if let Err(e) = req.respond(resp) {
                    tracing::debug!("metrics response: {e}");
                }
            }
        })
        .map_err(|e| TelemetryError::Bind {
            addr,
            why: e.to_string(),
        })?;
    Ok(MetricsServer {
        server,
        thread: Some(thread),
        addr: bound,
    })
}

impl Drop for MetricsServer {
    fn drop(&mut self) {
        self.server.unblock();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};

    #[test]
    fn serves_metrics_over_http() {
        let m = StationMetrics::new().unwrap();
        let e = Estimate {
            seq: 7,
            incl_deg: 12.5,
            host_recv_ns: 1_000,
            worker_recv_ns: 21_000,
            worker_send_ns: 22_000,
            offset_health_mg: 3.0,
            ..Default::default()
        };
        m.observe("s1", "trunk", &e, 50_000);
        let mc = m.clone();
        let srv = serve("127.0.0.1:0".parse().unwrap(), move || mc.render()).unwrap();
        let mut c = std::net::TcpStream::connect(srv.addr).unwrap();
        c.write_all(b"GET /metrics HTTP/1.0\r\nHost: x\r\n\r\n")
            .unwrap();
        let mut body = String::new();
        c.read_to_string(&mut body).unwrap();
        assert!(body.contains("200 OK"), "{body}");
        assert!(
            body.contains("incline_inclination_degrees{segment=\"trunk\"} 12.5"),
            "{body}"
        );
        assert!(
            body.contains("incline_samples_total{sensor=\"s1\"} 1"),
            "{body}"
        );
        assert!(body.contains("incline_latency_seconds_bucket{segment=\"trunk\",stage=\"end_to_end\",le=\"0.00005\"} 1"), "{body}");
        drop(srv);
    }
}
