//! `incline decode`: a device byte stream (or raw recording) to CSV.
//! (being written)

use std::path::PathBuf;

/// Arguments of `incline decode`.
#[derive(Debug, clap::Args)]
pub struct DecodeArgs {
    /// Protocol of the bytes.
    #[arg(long)]
    pub protocol: incline_devices::protocols::ProtocolKind,
    /// The captured bytes, or an incline raw recording.
    pub input: PathBuf,
    /// Output CSV.
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
}

/// Runs `incline decode`.
pub fn run(args: &DecodeArgs) -> anyhow::Result<()> {
    anyhow::bail!("decode {:?}: not written yet", args.input)
}
