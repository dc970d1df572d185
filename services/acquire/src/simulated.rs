//! A simulated sensor: the recording `incline simulate` would write for a
//! [`SimConfig`], generated inside the acquisition as it is published
//! (nothing written to disk first) and read through the same CSV reader as
//! a recording file, so its samples are exactly those of the file.
//!
//! Why: a soak test of a simulated week (`incline soak`) needs inputs of
//! any length that can be reproduced outside the station (`incline
//! simulate` with the same settings) and checked against the offline
//! filter, without 1.2 GB of CSV per sensor per day on disk.
//!
//! Resumable like a file source ([`crate::position`]): the position file
//! names the simulation (its settings, as the file identity) and the next
//! sample index; a restart skips that many samples without computing them
//! ([`incline_sim::Simulation::skip_rows`]) and continues the numbering.

use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::time::Instant;

use incline_devices::csv::{CsvReadError, CsvReader};
use incline_layout::raw_flags;
use incline_sim::{RecordingReader, SimConfig};

use crate::position::{FileIdentity, PositionKeeper, SourcePosition};
use crate::{Transport, TransportSample};
use incline_process::config_err;

/// The simulated recording of one sensor.
pub struct SimTransport {
    name: String,
    reader: CsvReader<BufReader<RecordingReader>>,
    /// Samples handed out, with those skipped when resuming.
    index: u64,
    first_seq: u64,
    done: bool,
    resume: Option<PositionKeeper>,
}

impl std::fmt::Debug for SimTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimTransport")
            .field("name", &self.name)
            .field("index", &self.index)
            .finish_non_exhaustive()
    }
}

/// What identifies a simulation in a position file: its settings.
pub fn identity(cfg: &SimConfig) -> anyhow::Result<FileIdentity> {
    let json = serde_json::to_string(cfg).map_err(|e| config_err(anyhow::anyhow!("{e}")))?;
    Ok(FileIdentity {
        path: PathBuf::from(format!(
            "simulate:{}:{}:{}",
            cfg.scenario.name(),
            cfg.seg.name(),
            cfg.seed
        )),
        len: cfg.nominal_samples(),
        mtime_ns: 0,
        head_crc32: format!("{:08x}", incline_devices::rawrec::crc32(json.as_bytes())),
    })
}

/// The sample rate `incline estimate` finds for the recording of `cfg`: the
/// median step of the times at its head, as parsed from the file (the
/// station's filter must use the same rate to give the same estimates).
pub fn nominal_rate_hz(cfg: &SimConfig) -> anyhow::Result<f64> {
    let mut head = Vec::with_capacity(100_001);
    for s in SimTransport::open(cfg)?.reader.by_ref().take(100_001) {
        match s {
            Ok(s) => head.push(s),
            Err(CsvReadError::Io { source, .. }) => {
                return Err(anyhow::Error::new(source).context("generating the simulation"))
            }
        }
    }
    incline_filter::nominal_rate_hz(&head)
        .map_err(|e| config_err(anyhow::anyhow!("the simulated recording: {e}")))
}

impl SimTransport {
    /// The simulation of `cfg` from its first sample.
    pub fn open(cfg: &SimConfig) -> anyhow::Result<Self> {
        Self::at(cfg, 0)
    }

    fn at(cfg: &SimConfig, skip: u64) -> anyhow::Result<Self> {
        cfg.validate()
            .map_err(|e| config_err(anyhow::anyhow!("simulation settings: {e}")))?;
        let mut rec = RecordingReader::new(cfg, 0)
            .map_err(|e| config_err(anyhow::anyhow!("simulation settings: {e}")))?;
        // Skipping a week takes seconds: in steps, beating (skipping is not
        // hanging; the supervisor's liveness check).
        let mut left = skip;
        while left > 0 {
            let step = left.min(1 << 18);
            if rec.skip_rows(step) < step {
                break;
            }
            left -= step;
            incline_ipc::heartbeat::beat();
        }
        let reader = CsvReader::new(BufReader::with_capacity(64 * 1024, rec))
            .map_err(|e| anyhow::anyhow!("the simulated recording's header: {e}"))?;
        Ok(Self {
            name: format!(
                "simulated {} {} (seed {}, {} s at {} Hz)",
                cfg.scenario.name(),
                cfg.seg.name(),
                cfg.seed,
                cfg.dur,
                cfg.fs
            ),
            reader,
            index: skip,
            first_seq: 0,
            done: false,
            resume: None,
        })
    }

    /// The simulation of `cfg`, continued at the position recorded in
    /// `position_file` for `sensor` (none: from the start; at the end:
    /// nothing left; other settings: from the start, with a warning).
    /// `cap`: as for [`crate::FileTransport::resumable`].
    pub fn resumable(
        cfg: &SimConfig,
        sensor: &str,
        position_file: &Path,
        cap: Option<u64>,
    ) -> anyhow::Result<Self> {
        let id = identity(cfg)?;
        let mut pos = SourcePosition::load(position_file)
            .map_err(config_err)?
            .unwrap_or_else(|| SourcePosition::new(sensor));
        let (entry, changed) = pos.plan(id);
        if let Some(why) = changed {
            tracing::warn!(sensor, "{why}");
        }
        let back = pos.files[entry].cap_at(cap);
        if back > 0 {
            tracing::info!(sensor, samples = back, "starting before the recorded position: the worker resumes from an older checkpoint");
        }
        let f = pos.files[entry].clone();
        let skip = if f.complete { 0 } else { f.next_index };
        let started = Instant::now();
        let mut t = Self::at(cfg, skip)?;
        t.first_seq = f.first_seq;
        if f.complete {
            tracing::info!(
                sensor,
                samples = f.next_index,
                "simulation already published to its end (start over with --fresh)"
            );
            t.done = true;
            t.index = f.next_index;
        } else if skip > 0 {
            tracing::info!(
                sensor,
                index = skip,
                seq = f.first_seq + skip,
                skip_s = started.elapsed().as_secs_f64(),
                "resuming the simulation"
            );
        }
        t.resume = Some(PositionKeeper::new(position_file, pos, entry));
        Ok(t)
    }
}

impl Transport for SimTransport {
    fn describe(&self) -> String {
        self.name.clone()
    }

    fn next_sample(&mut self) -> anyhow::Result<Option<TransportSample>> {
        if self.done {
            return Ok(None);
        }
        let s = match self.reader.next() {
            None => {
                self.done = true;
                return Ok(None);
            }
            Some(Ok(s)) => s,
            Some(Err(CsvReadError::Io { source, .. })) => {
                return Err(anyhow::Error::new(source).context("generating the simulation"))
            }
        };
        let counter = self.index;
        self.index += 1;
        Ok(Some(TransportSample {
            sample: s,
            flags: raw_flags::REPLAYED,
            device_counter: counter,
            temperature_c: None,
            host_recv_ns: 0,
        }))
    }

    fn first_seq(&self) -> u64 {
        self.first_seq + self.index
    }

    fn published(&mut self, next_seq: u64, flush: bool, at_end: bool) {
        let Some(r) = &mut self.resume else {
            return;
        };
        let (done, at) = (self.done, self.index);
        r.record(
            next_seq,
            flush,
            |index| at_end && done && index == at,
            |_| None,
        );
    }

    fn summary(&self) -> Option<String> {
        let r = self.reader.report();
        Some(format!(
            "{}: {} samples generated{}",
            self.name,
            self.index,
            if r.rows_skipped > 0 {
                format!(", {} rows skipped", r.rows_skipped)
            } else {
                String::new()
            }
        ))
    }
}
