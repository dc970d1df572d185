//! The one replay of a raw recording ([`crate::rawrec`]): the session and
//! connection state machine over its blocks, shared by `incline decode`
//! (device samples, with settings from the command line or the session
//! header) and [`crate::source::RawSource`] (samples on the station's time
//! line, as the station's file transport and `incline estimate` read them).
//!
//! Why one: both must split a recording into the same sessions (a `Session`
//! block, or the blocks before any), open and close the same connections,
//! feed the same bytes in the same order and chunks, flush
//! ([`Protocol::finish`]) at the same places and count the same damage, so
//! a recorded day reads the same through either. What differs is a
//! parameter:
//!
//! - [`DecoderLifetime`]: one decoder per session (`incline decode`: what a
//!   passive decoder learned from the stream carries over a reconnection),
//!   or a fresh one per connection (the station's replay, as live
//!   acquisition builds one per link);
//! - [`ReplayUser`]: how a session's settings are resolved (and whether a
//!   session that has none is skipped or is an error), how its decoder is
//!   built (passive or host side), and what is done with the decoded
//!   samples.
//!
//! Pure: bytes in ([`RawReplay::push`], [`RawReplay::finish`]), calls to
//! the user out; reading the file is the caller's business.

use crate::rawrec::{Block, BlockKind, HeaderError, RawReader, RawReport, SessionHeader};
use crate::stream::{DeviceSample, Protocol, Rejections};

/// How long a decoder lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecoderLifetime {
    /// One decoder per session: built when the session starts, told of
    /// every `Connected` block ([`Protocol::on_connect`]) and flushed
    /// ([`Protocol::finish`]) at every `Disconnected` block, but kept until
    /// the session ends (`incline decode`).
    Session,
    /// A fresh decoder per connection: built at a `Connected` block (or at
    /// the first bytes read when the session marks no connection), flushed
    /// and dropped at the `Disconnected` block and at the end of the
    /// session, as live acquisition runs it (the station's replay).
    Connection,
}

/// A session starting, for [`ReplayUser::start_session`].
#[derive(Debug, Clone, Copy)]
pub struct SessionStart<'a> {
    /// The session's index in the recording (0-based).
    pub index: usize,
    /// Its header; `None` when its `Session` block is unreadable, or for
    /// blocks before any `Session` block.
    pub header: Option<&'a SessionHeader>,
    /// Host wall-clock time of its `Session` block, ns since 1970 (UTC);
    /// `None` for blocks before any `Session` block.
    pub unix_ns: Option<i64>,
}

/// A session ending, for [`ReplayUser::end_session`].
#[derive(Debug, Clone, Copy)]
pub struct SessionEnd<'a, S> {
    /// The session's index.
    pub index: usize,
    /// Why its blocks were skipped, when they were.
    pub skipped: Option<&'a S>,
    /// Blocks skipped (every block of a skipped session but its `Session`
    /// block).
    pub skipped_blocks: usize,
    /// `ToDevice` blocks (bytes the host wrote; a replay needs none of
    /// them: the device's answers are in the bytes read).
    pub to_device_blocks: u64,
}

/// Where decoded samples come from, for [`ReplayUser::samples`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decoded {
    /// The session's index.
    pub session: usize,
    /// Host wall-clock time of the session's last read (its `FromDevice`
    /// block), ns since 1970 (UTC); before the first, its `Session` block's
    /// time (`None` for blocks before any `Session` block).
    pub unix_ns: Option<i64>,
    /// Host monotonic time of the recording's last read, ns (0 before the
    /// first).
    pub host_mono_ns: u64,
    /// The decoder's nominal sample rate, Hz, once known.
    pub rate_hz: Option<f64>,
}

/// What a user of the replay decides: a session's settings, its decoder,
/// and what becomes of the decoded samples. Every call may fail with
/// [`ReplayUser::Error`], which ends the replay.
pub trait ReplayUser {
    /// What a session is decoded with (its resolved settings).
    type Plan;
    /// Why a session is not decoded (its blocks are skipped and counted).
    type Skip;
    /// What ends the replay.
    type Error;

    /// A `Session` block that is no readable header: the session it starts
    /// (number `session`) has none. Called before the session before it
    /// ends.
    fn bad_header(&mut self, session: usize, error: &HeaderError) -> Result<(), Self::Error> {
        let _ = (session, error);
        Ok(())
    }

    /// A session starts (the one before has ended): how to decode it, or
    /// why not to.
    #[allow(clippy::type_complexity)]
    fn start_session(
        &mut self,
        start: &SessionStart<'_>,
    ) -> Result<Result<Self::Plan, Self::Skip>, Self::Error>;

    /// A decoder for session `session` (the replay calls
    /// [`Protocol::on_connect`] on it); `None` when it cannot be built (the
    /// user has said why): the session's bytes are then not decoded and no
    /// decoder is tried again in it.
    fn decoder(
        &mut self,
        session: usize,
        plan: &Self::Plan,
    ) -> Result<Option<Box<dyn Protocol>>, Self::Error>;

    /// A connection opened; `reconnection` when one was opened before in
    /// the recording. Called after the previous connection's samples.
    fn connected(&mut self, reconnection: bool) {
        let _ = reconnection;
    }

    /// Samples decoded, in stream order; the user takes them (`samples` is
    /// cleared afterwards).
    fn samples(
        &mut self,
        from: &Decoded,
        samples: &mut Vec<DeviceSample>,
    ) -> Result<(), Self::Error>;

    /// A session ended (after its last samples).
    fn end_session(&mut self, end: &SessionEnd<'_, Self::Skip>) -> Result<(), Self::Error> {
        let _ = end;
        Ok(())
    }
}

/// The session being replayed.
struct Session<P, S> {
    index: usize,
    plan: Result<P, S>,
    decoder: Option<Box<dyn Protocol>>,
    /// No decoder could be built: none is tried again in this session.
    failed: bool,
    /// Host wall-clock time of the last read (or of the `Session` block).
    unix_ns: Option<i64>,
    skipped_blocks: usize,
    to_device_blocks: u64,
}

/// A raw recording replayed block by block: feed it the file's bytes in
/// any chunks ([`RawReplay::push`]), then [`RawReplay::finish`]; the user
/// is called as sessions and connections open and close and samples are
/// decoded. The block reader's decisions depend only on the bytes, so the
/// calls do not depend on the chunking.
pub struct RawReplay<U: ReplayUser> {
    lifetime: DecoderLifetime,
    reader: RawReader,
    session: Option<Session<U::Plan, U::Skip>>,
    sessions: usize,
    connections: usize,
    bad_headers: u64,
    connected_before: bool,
    last_host_mono_ns: u64,
    rejections: Rejections,
    advice: Vec<String>,
    decoded: Vec<DeviceSample>,
    /// Bytes a decoder would send to the device: a replay sends nothing.
    discard: Vec<u8>,
}

impl<U: ReplayUser> std::fmt::Debug for RawReplay<U> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RawReplay")
            .field("lifetime", &self.lifetime)
            .field("sessions", &self.sessions)
            .field("connections", &self.connections)
            .field("rejections", &self.rejections)
            .finish_non_exhaustive()
    }
}

impl<U: ReplayUser> RawReplay<U> {
    /// A replay whose decoders live for `lifetime`.
    pub fn new(lifetime: DecoderLifetime) -> Self {
        Self {
            lifetime,
            reader: RawReader::new(),
            session: None,
            sessions: 0,
            connections: 0,
            bad_headers: 0,
            connected_before: false,
            last_host_mono_ns: 0,
            rejections: Rejections::default(),
            advice: Vec::new(),
            decoded: Vec::new(),
            discard: Vec::new(),
        }
    }

    /// The next bytes of the recording: every block they complete is
    /// replayed.
    pub fn push(&mut self, bytes: &[u8], user: &mut U) -> Result<(), U::Error> {
        self.reader.push(bytes);
        self.drain(user)
    }

    /// The end of the recording: a torn tail is counted, the last blocks
    /// are replayed, the last connection and session end (their decoder
    /// flushed).
    pub fn finish(&mut self, user: &mut U) -> Result<(), U::Error> {
        self.reader.finish();
        self.drain(user)?;
        self.end_session(user)
    }

    /// Sessions started (a `Session` block each, plus one for blocks before
    /// any).
    pub fn sessions(&self) -> usize {
        self.sessions
    }

    /// Connections opened (`Connected` blocks of decoded sessions).
    pub fn connections(&self) -> usize {
        self.connections
    }

    /// Frames the decoders rejected, by reason (a decoder's count is added
    /// when it is dropped).
    pub fn rejections(&self) -> &Rejections {
        &self.rejections
    }

    /// The decoders' advice ([`Protocol::advice`] when dropped), each text
    /// once, in order.
    pub fn advice(&self) -> &[String] {
        &self.advice
    }

    /// The block report (damaged blocks, torn tail, bad session headers).
    pub fn report(&self) -> RawReport {
        let mut rep = *self.reader.report();
        rep.bad_headers = self.bad_headers;
        rep
    }

    fn drain(&mut self, user: &mut U) -> Result<(), U::Error> {
        while let Some(b) = self.reader.next_block() {
            self.block(b, user)?;
        }
        Ok(())
    }

    fn block(&mut self, b: Block, user: &mut U) -> Result<(), U::Error> {
        if b.kind == BlockKind::Session {
            let header = match SessionHeader::from_json(&b.data) {
                Ok(h) => Some(h),
                Err(e) => {
                    self.bad_headers += 1;
                    user.bad_header(self.sessions, &e)?;
                    None
                }
            };
            return self.start_session(header.as_ref(), Some(b.unix_ns), user);
        }
        if self.session.is_none() {
            self.start_session(None, None, user)?;
        }
        let Some(s) = self.session.as_mut() else {
            return Ok(());
        };
        if s.plan.is_err() {
            s.skipped_blocks += 1;
            return Ok(());
        }
        match b.kind {
            BlockKind::Connected => {
                self.connections += 1;
                let reconnection = std::mem::replace(&mut self.connected_before, true);
                match self.lifetime {
                    DecoderLifetime::Connection => {
                        self.end_connection(user)?;
                        user.connected(reconnection);
                        self.open_decoder(user)?;
                    }
                    DecoderLifetime::Session => {
                        user.connected(reconnection);
                        if let Some(d) = s.decoder.as_mut() {
                            d.on_connect(&mut self.discard);
                            self.discard.clear();
                        }
                    }
                }
            }
            BlockKind::FromDevice => {
                self.last_host_mono_ns = b.host_mono_ns;
                s.unix_ns = Some(b.unix_ns);
                if s.decoder.is_none() && !s.failed {
                    // A session that marks no connection.
                    self.open_decoder(user)?;
                }
                if let Some(s) = self.session.as_mut() {
                    if let Some(d) = s.decoder.as_mut() {
                        d.push(&b.data, &mut self.decoded, &mut self.discard);
                        self.discard.clear();
                    }
                }
                self.emit(user)?;
            }
            BlockKind::Disconnected => match self.lifetime {
                DecoderLifetime::Connection => self.end_connection(user)?,
                DecoderLifetime::Session => {
                    if let Some(d) = s.decoder.as_mut() {
                        d.finish(&mut self.decoded);
                    }
                    self.emit(user)?;
                }
            },
            BlockKind::ToDevice => s.to_device_blocks += 1,
            BlockKind::Session | BlockKind::Note | BlockKind::Unknown(_) => {}
        }
        Ok(())
    }

    /// Hands the decoded samples to the user, with where they come from.
    fn emit(&mut self, user: &mut U) -> Result<(), U::Error> {
        let rate_hz = self
            .session
            .as_ref()
            .and_then(|s| s.decoder.as_ref())
            .and_then(|d| d.rate_hz());
        self.emit_at(rate_hz, user)
    }

    /// [`RawReplay::emit`] for samples of a decoder at `rate_hz`.
    fn emit_at(&mut self, rate_hz: Option<f64>, user: &mut U) -> Result<(), U::Error> {
        let (Some(s), false) = (&self.session, self.decoded.is_empty()) else {
            self.decoded.clear();
            return Ok(());
        };
        let from = Decoded {
            session: s.index,
            unix_ns: s.unix_ns,
            host_mono_ns: self.last_host_mono_ns,
            rate_hz,
        };
        let r = user.samples(&from, &mut self.decoded);
        self.decoded.clear();
        r
    }

    /// Builds the session's decoder (unless one failed before) and opens
    /// its link.
    fn open_decoder(&mut self, user: &mut U) -> Result<(), U::Error> {
        let Some(s) = self.session.as_mut() else {
            return Ok(());
        };
        let Ok(plan) = &s.plan else {
            return Ok(());
        };
        if s.failed {
            return Ok(());
        }
        match user.decoder(s.index, plan)? {
            Some(mut d) => {
                d.on_connect(&mut self.discard);
                self.discard.clear();
                s.decoder = Some(d);
            }
            None => s.failed = true,
        }
        Ok(())
    }

    /// Flushes the decoder, hands out its last samples and drops it.
    fn end_connection(&mut self, user: &mut U) -> Result<(), U::Error> {
        let Some(s) = self.session.as_mut() else {
            return Ok(());
        };
        let Some(mut d) = s.decoder.take() else {
            return Ok(());
        };
        d.finish(&mut self.decoded);
        self.rejections.merge(d.rejections());
        if let Some(a) = d.advice() {
            if !self.advice.contains(&a) {
                self.advice.push(a);
            }
        }
        // The samples carry the rate of the decoder that made them.
        self.emit_at(d.rate_hz(), user)
    }

    fn end_session(&mut self, user: &mut U) -> Result<(), U::Error> {
        self.end_connection(user)?;
        let Some(s) = self.session.take() else {
            return Ok(());
        };
        user.end_session(&SessionEnd {
            index: s.index,
            skipped: s.plan.as_ref().err(),
            skipped_blocks: s.skipped_blocks,
            to_device_blocks: s.to_device_blocks,
        })
    }

    fn start_session(
        &mut self,
        header: Option<&SessionHeader>,
        unix_ns: Option<i64>,
        user: &mut U,
    ) -> Result<(), U::Error> {
        self.end_session(user)?;
        let index = self.sessions;
        self.sessions += 1;
        let plan = user.start_session(&SessionStart {
            index,
            header,
            unix_ns,
        })?;
        self.session = Some(Session {
            index,
            plan,
            decoder: None,
            failed: false,
            unix_ns,
            skipped_blocks: 0,
            to_device_blocks: 0,
        });
        if self.lifetime == DecoderLifetime::Session {
            self.open_decoder(user)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocols::{ProtocolKind, ProtocolSettings};
    use crate::rawrec::{encode_block, encode_session};

    /// Tells every call as a line of text; sessions without a header are
    /// skipped when `skip_headerless`.
    struct Log {
        events: Vec<String>,
        skip_headerless: bool,
    }

    impl ReplayUser for Log {
        type Plan = ProtocolSettings;
        type Skip = &'static str;
        type Error = std::convert::Infallible;

        fn bad_header(&mut self, session: usize, _: &HeaderError) -> Result<(), Self::Error> {
            self.events.push(format!("bad header {session}"));
            Ok(())
        }

        fn start_session(
            &mut self,
            start: &SessionStart<'_>,
        ) -> Result<Result<Self::Plan, Self::Skip>, Self::Error> {
            self.events.push(format!(
                "start {} header {} unix {:?}",
                start.index,
                start.header.is_some(),
                start.unix_ns
            ));
            Ok(match start.header {
                None if self.skip_headerless => Err("no header"),
                None => Ok(ProtocolKind::Line.default_settings()),
                Some(h) => {
                    let kind: ProtocolKind = h.protocol.parse().unwrap_or(ProtocolKind::Line);
                    let table = toml::Deserializer::parse(&h.settings_toml);
                    match table.map(|t| ProtocolSettings::deserialize(kind, t)) {
                        Ok(Ok(s)) => Ok(s),
                        _ => Err("bad settings"),
                    }
                }
            })
        }

        fn decoder(
            &mut self,
            session: usize,
            plan: &Self::Plan,
        ) -> Result<Option<Box<dyn Protocol>>, Self::Error> {
            let d = plan.host(None).ok();
            self.events
                .push(format!("decoder {session} built {}", d.is_some()));
            Ok(d)
        }

        fn connected(&mut self, reconnection: bool) {
            self.events.push(format!("connected again {reconnection}"));
        }

        fn samples(
            &mut self,
            from: &Decoded,
            samples: &mut Vec<DeviceSample>,
        ) -> Result<(), Self::Error> {
            for s in samples.drain(..) {
                self.events.push(format!(
                    "sample s{} #{} t {:?} unix {:?} mono {}",
                    from.session, s.counter, s.device_time_s, from.unix_ns, from.host_mono_ns
                ));
            }
            Ok(())
        }

        fn end_session(&mut self, end: &SessionEnd<'_, Self::Skip>) -> Result<(), Self::Error> {
            self.events.push(format!(
                "end {} skipped {:?} blocks {} to_device {}",
                end.index, end.skipped, end.skipped_blocks, end.to_device_blocks
            ));
            Ok(())
        }
    }

    /// Replays `bytes` pushed `chunk` bytes at a time.
    fn replay(
        bytes: &[u8],
        lifetime: DecoderLifetime,
        skip_headerless: bool,
        chunk: usize,
    ) -> (Vec<String>, RawReplay<Log>) {
        let mut log = Log {
            events: Vec::new(),
            skip_headerless,
        };
        let mut r = RawReplay::new(lifetime);
        for c in bytes.chunks(chunk) {
            let Ok(()) = r.push(c, &mut log);
        }
        let Ok(()) = r.finish(&mut log);
        (log.events, r)
    }

    /// The events that start with one of `prefixes`.
    fn only<'a>(ev: &'a [String], prefixes: &[&str]) -> Vec<&'a str> {
        ev.iter()
            .map(String::as_str)
            .filter(|e| prefixes.iter().any(|p| e.starts_with(p)))
            .collect()
    }

    fn line_session(out: &mut Vec<u8>, at: u64) {
        let h = SessionHeader::new("line");
        encode_session(&h, at, at as i64 + 1_000, out);
    }

    fn block(out: &mut Vec<u8>, kind: BlockKind, at: u64, data: &[u8]) {
        encode_block(kind, at, at as i64 + 1_000, data, out);
    }

    #[test]
    fn sessions_split_the_recording_and_times_come_from_the_reads() {
        let mut f = Vec::new();
        line_session(&mut f, 10);
        block(&mut f, BlockKind::Connected, 11, b"");
        block(&mut f, BlockKind::ToDevice, 12, b"start\n");
        block(&mut f, BlockKind::FromDevice, 20, b"0.1,0,0,9.81\n0.2,0,");
        block(&mut f, BlockKind::FromDevice, 30, b"0,9.81\n");
        line_session(&mut f, 40);
        block(&mut f, BlockKind::FromDevice, 50, b"0.5,0,0,9.81\n");
        for lifetime in [DecoderLifetime::Session, DecoderLifetime::Connection] {
            let (ev, r) = replay(&f, lifetime, false, 1 << 16);
            let decoder0 = match lifetime {
                // Built when the session starts ...
                DecoderLifetime::Session => 1,
                // ... or when its link opens.
                DecoderLifetime::Connection => 2,
            };
            assert_eq!(ev[decoder0], "decoder 0 built true", "{ev:#?}");
            let rest = only(&ev, &["start", "sample", "end"]);
            assert_eq!(
                rest,
                [
                    "start 0 header true unix Some(1010)",
                    "sample s0 #0 t Some(0.1) unix Some(1020) mono 20",
                    "sample s0 #1 t Some(0.2) unix Some(1030) mono 30",
                    "end 0 skipped None blocks 0 to_device 1",
                    "start 1 header true unix Some(1040)",
                    "sample s1 #0 t Some(0.5) unix Some(1050) mono 50",
                    "end 1 skipped None blocks 0 to_device 0",
                ],
                "{lifetime:?}"
            );
            assert_eq!((r.sessions(), r.connections()), (2, 1));
            // Any chunking gives the same calls.
            assert_eq!(replay(&f, lifetime, false, 7).0, ev);
            assert_eq!(replay(&f, lifetime, false, 1).0, ev);
        }
    }

    #[test]
    fn a_connection_closed_mid_frame_is_flushed_not_joined_to_the_next() {
        let mut f = Vec::new();
        line_session(&mut f, 10);
        block(&mut f, BlockKind::Connected, 11, b"");
        // The link closes in the middle of the second line: it is decoded
        // at the close (the line decoder's `finish`), and the next
        // connection's bytes start a line of their own.
        block(
            &mut f,
            BlockKind::FromDevice,
            20,
            b"0.1,0,0,9.81\n0.2,0,0,9.8",
        );
        block(&mut f, BlockKind::Disconnected, 25, b"unplugged");
        block(&mut f, BlockKind::Connected, 30, b"");
        block(&mut f, BlockKind::FromDevice, 40, b"1\n0.3,0,0,9.81\n0.4,0");
        block(&mut f, BlockKind::Disconnected, 45, b"unplugged");
        for (lifetime, third) in [
            // The session's decoder counts on over the reconnection (the
            // cut "1" was line #2) ...
            (DecoderLifetime::Session, 3),
            // ... a fresh one starts over.
            (DecoderLifetime::Connection, 1),
        ] {
            let (ev, r) = replay(&f, lifetime, false, 1 << 16);
            let third = format!("sample s0 #{third} t Some(0.3) unix Some(1040) mono 40");
            let samples = only(&ev, &["sample", "connected"]);
            assert_eq!(
                samples,
                [
                    "connected again false",
                    "sample s0 #0 t Some(0.1) unix Some(1020) mono 20",
                    "sample s0 #1 t Some(0.2) unix Some(1020) mono 20",
                    "connected again true",
                    &third,
                ],
                "{lifetime:?}"
            );
            // "1" (the rest of the cut line) and "0.4,0" (cut again) are
            // rejected lines, counted once the decoders are dropped.
            assert_eq!(r.rejections().total(), 2, "{lifetime:?}: {ev:#?}");
            let built = only(&ev, &["decoder"]).len();
            assert_eq!(
                built,
                match lifetime {
                    DecoderLifetime::Session => 1,
                    DecoderLifetime::Connection => 2,
                }
            );
        }
    }

    #[test]
    fn a_session_without_a_header_is_decoded_or_skipped_as_the_user_says() {
        let mut f = Vec::new();
        // Blocks before any Session block: a session without a header,
        // and without a time.
        block(&mut f, BlockKind::FromDevice, 5, b"0.1,0,0,9.81\n");
        line_session(&mut f, 10);
        block(&mut f, BlockKind::FromDevice, 20, b"0.2,0,0,9.81\n");
        // A Session block that is no header: told before the session
        // before it ends.
        block(&mut f, BlockKind::Session, 30, b"{not json");
        block(&mut f, BlockKind::Connected, 31, b"");
        block(&mut f, BlockKind::FromDevice, 40, b"0.3,0,0,9.81\n");
        block(&mut f, BlockKind::Note, 41, b"a note");

        let (ev, r) = replay(&f, DecoderLifetime::Connection, true, 1 << 16);
        assert_eq!(
            ev,
            [
                "start 0 header false unix None",
                "end 0 skipped Some(\"no header\") blocks 1 to_device 0",
                "start 1 header true unix Some(1010)",
                "decoder 1 built true",
                "sample s1 #0 t Some(0.2) unix Some(1020) mono 20",
                "bad header 2",
                "end 1 skipped None blocks 0 to_device 0",
                "start 2 header false unix Some(1030)",
                "end 2 skipped Some(\"no header\") blocks 3 to_device 0",
            ]
        );
        // The skipped session's Connected block is not a connection.
        assert_eq!((r.sessions(), r.connections()), (3, 0));
        assert_eq!(r.report().bad_headers, 1);

        let (ev, _) = replay(&f, DecoderLifetime::Session, false, 1 << 16);
        let samples = only(&ev, &["sample"]);
        assert_eq!(
            samples,
            [
                // Its time is that of its last read.
                "sample s0 #0 t Some(0.1) unix Some(1005) mono 5",
                "sample s1 #0 t Some(0.2) unix Some(1020) mono 20",
                "sample s2 #0 t Some(0.3) unix Some(1040) mono 40",
            ]
        );
    }

    // Regression: a host protocol that cannot be built (hid-sensor without
    // its report descriptor) was tried, and its failure told, twice per
    // connection (at the Connected block and again at the first bytes).
    #[test]
    fn a_decoder_that_cannot_be_built_is_tried_once_per_session() {
        let mut f = Vec::new();
        encode_session(&SessionHeader::new("hid-sensor"), 1, 1, &mut f);
        for k in 0..3 {
            block(&mut f, BlockKind::Connected, 10 * k, b"");
            block(&mut f, BlockKind::FromDevice, 10 * k + 1, &[1, 2, 3]);
            block(&mut f, BlockKind::FromDevice, 10 * k + 2, &[1, 2, 3]);
            block(&mut f, BlockKind::Disconnected, 10 * k + 3, b"");
        }
        for lifetime in [DecoderLifetime::Session, DecoderLifetime::Connection] {
            let (ev, r) = replay(&f, lifetime, false, 1 << 16);
            assert_eq!(
                only(&ev, &["decoder"]),
                ["decoder 0 built false"],
                "{lifetime:?}"
            );
            assert_eq!(r.connections(), 3);
            assert!(!ev.iter().any(|e| e.starts_with("sample")));
        }
    }

    // Regression: `incline decode` flushed a line decoder by pushing a line
    // end whenever the last bytes read did not end in one, even when a
    // reconnection had since emptied the decoder: an empty line was made
    // up, and with `header_lines` it took the place of the device's header
    // line, so the real header was rejected as data. Now every flush is
    // the decoder's own `finish`.
    #[test]
    fn a_flush_after_a_reconnection_makes_up_no_line() {
        let mut f = Vec::new();
        let mut h = SessionHeader::new("line");
        h.settings_toml = "header_lines = 1\n".into();
        encode_session(&h, 1, 1, &mut f);
        block(&mut f, BlockKind::Connected, 2, b"");
        block(
            &mut f,
            BlockKind::FromDevice,
            3,
            b"t,ax,ay,az\n0.1,0,0,9.81\n0.2,0",
        );
        block(&mut f, BlockKind::Connected, 4, b"");
        block(&mut f, BlockKind::Disconnected, 5, b"");
        block(
            &mut f,
            BlockKind::FromDevice,
            6,
            b"t,ax,ay,az\n0.3,0,0,9.81\n",
        );
        let (ev, r) = replay(&f, DecoderLifetime::Session, false, 1 << 16);
        let samples = only(&ev, &["sample"]);
        assert_eq!(
            samples,
            [
                "sample s0 #0 t Some(0.1) unix Some(1003) mono 3",
                "sample s0 #1 t Some(0.3) unix Some(1006) mono 6",
            ]
        );
        assert_eq!(r.rejections().total(), 0, "{}", r.rejections());
    }
}
