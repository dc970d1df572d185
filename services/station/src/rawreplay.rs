//! Replays a raw recording (`incline_devices::rawrec`, written by a live
//! acquisition) through the same code the live acquisition ran: per
//! connection a fresh host-side protocol built from the session header
//! (protocol, settings, HID descriptor), fed the bytes read from the device
//! in the order and chunks they arrived, its samples mapped by the same
//! [`SampleMapper`] with the recorded host times. So the samples (and hence
//! the estimates) of a replayed day equal those the station produced live.
//!
//! Bytes the host wrote (configuration commands) are in the recording too;
//! replay does not need them: the device's answers are in the bytes read.

use incline_devices::protocols::{ProtocolKind, ProtocolSettings};
use incline_devices::rawrec::{read_all, BlockKind, RawReport, SessionHeader};
use incline_devices::stream::{DeviceSample, Protocol, Rejections};

use crate::acquire::TransportSample;
use crate::live::SampleMapper;

/// What a replayed raw recording gave.
#[derive(Debug, Clone, Default)]
pub struct RawReplay {
    /// The samples, as live acquisition delivered them.
    pub samples: Vec<TransportSample>,
    /// Sessions (acquisition starts) in the file.
    pub sessions: usize,
    /// Connections (link opened) in the file.
    pub connections: usize,
    /// The file's block report (damaged blocks, torn tail).
    pub report: RawReport,
    /// Frames the decoders rejected, by reason.
    pub rejections: Rejections,
    /// Gaps flagged.
    pub gaps: u64,
    /// Problems worth telling (sessions without a usable header), one per
    /// line.
    pub problems: Vec<String>,
    /// The protocol of the last session.
    pub protocol: Option<ProtocolKind>,
}

fn settings_of(h: &SessionHeader) -> Result<ProtocolSettings, String> {
    let kind: ProtocolKind = h.protocol.parse()?;
    let table = toml::Deserializer::parse(&h.settings_toml).map_err(|e| e.to_string())?;
    ProtocolSettings::deserialize(kind, table).map_err(|e| format!("{kind} settings: {e}"))
}

/// Replays the raw recording `bytes`. An error only when the bytes are no
/// raw recording at all; damage inside is skipped and reported.
pub fn replay(bytes: &[u8]) -> anyhow::Result<RawReplay> {
    if !incline_devices::rawrec::looks_like_raw_recording(bytes) {
        anyhow::bail!("not an incline raw recording (no intact block at its start)");
    }
    let (sessions, report) = read_all(bytes);
    let mut out = RawReplay {
        sessions: sessions.len(),
        report,
        ..Default::default()
    };
    let mut mapper = SampleMapper::new();
    let mut decoded: Vec<DeviceSample> = Vec::new();
    let mut discard = Vec::new();
    let mut connected_before = false;
    for (si, session) in sessions.iter().enumerate() {
        let Some(header) = &session.header else {
            out.problems.push(format!(
                "session {si}: no readable header; its {} blocks are skipped",
                session.blocks.len()
            ));
            continue;
        };
        let settings = match settings_of(header) {
            Ok(s) => s,
            Err(e) => {
                out.problems
                    .push(format!("session {si}: {e}; its blocks are skipped"));
                continue;
            }
        };
        out.protocol = Some(settings.kind());
        let mut protocol: Option<Box<dyn Protocol>> = None;
        let new_protocol = |discard: &mut Vec<u8>| -> Result<Box<dyn Protocol>, String> {
            let mut p = settings.host(header.hid_descriptor.as_deref())?;
            p.on_connect(discard);
            discard.clear();
            Ok(p)
        };
        let finish = |p: Option<Box<dyn Protocol>>, out: &mut RawReplay| {
            if let Some(p) = p {
                out.rejections.merge(p.rejections());
            }
        };
        for b in &session.blocks {
            match b.kind {
                BlockKind::Connected => {
                    finish(protocol.take(), &mut out);
                    if connected_before {
                        mapper.connection_lost();
                    }
                    connected_before = true;
                    out.connections += 1;
                    match new_protocol(&mut discard) {
                        Ok(p) => protocol = Some(p),
                        Err(e) => out.problems.push(format!("session {si}: {e}")),
                    }
                }
                BlockKind::FromDevice => {
                    if protocol.is_none() {
                        // A recording that does not mark its connection.
                        match new_protocol(&mut discard) {
                            Ok(p) => protocol = Some(p),
                            Err(e) => {
                                out.problems.push(format!("session {si}: {e}"));
                                break;
                            }
                        }
                    }
                    if let Some(p) = &mut protocol {
                        p.push(&b.data, &mut decoded, &mut discard);
                        discard.clear();
                    }
                    for d in decoded.drain(..) {
                        if let Some(s) = mapper.convert(&d, b.host_mono_ns) {
                            out.samples.push(s);
                        }
                    }
                }
                BlockKind::Disconnected => finish(protocol.take(), &mut out),
                _ => {}
            }
        }
        finish(protocol.take(), &mut out);
    }
    out.gaps = mapper.gaps;
    Ok(out)
}
