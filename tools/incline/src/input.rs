//! Opening recordings: CSV, Axivity `.cwa` or an incline raw recording of a
//! live device, recognised by content (`incline_devices::source`), streamed;
//! what was skipped is reported on stderr.

use anyhow::Result;
use incline_devices::source::Source;
use incline_filter::Sample;
use std::path::Path;

/// Opens a recording for streaming.
pub fn open(path: &Path) -> Result<Source> {
    Ok(Source::open(path)?)
}

/// A whole recording in memory (for the commands that need every sample at
/// once, like `incline identify`) and what the reader had to say about it.
pub struct Recording {
    /// The samples, in file order.
    pub samples: Vec<Sample>,
    /// One-line summary for stderr.
    pub summary: String,
    /// Problems (skipped rows or sectors), one per line, for stderr.
    pub problems: Vec<String>,
}

/// Reads a whole recording into memory.
pub fn load(path: &Path) -> Result<Recording> {
    let mut src = open(path)?;
    let mut samples = Vec::new();
    while let Some(s) = src.next_sample()? {
        samples.push(s.sample);
    }
    Ok(Recording {
        samples,
        summary: src.summary(),
        problems: src.problems(),
    })
}

/// Read a TOML parameter file; unknown keys and bad values name the key
/// (the worker's reader: the station and `incline estimate` read a
/// parameter file the same way).
pub fn load_params(path: Option<&Path>) -> Result<incline_filter::Params> {
    incline_worker::load_params(path)
}
