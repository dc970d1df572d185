//! [`EventLoop`]: the one way an incline process waits for samples.
//!
//! Why: processes must wake on events and never poll with sleeps. iceoryx2
//! 0.10's `WaitSet` wakes on `Listener`s (a `Subscriber` cannot be
//! attached), reports silent ones through deadlines, and returns on
//! SIGINT/SIGTERM. This loop attaches each [`StreamSubscriber`]'s listener
//! (with a deadline if asked), and on every wake drains that subscriber's
//! events *and* samples (notifications merge), then hands each sample to the
//! callback registered for it. It returns when a callback says
//! [`Flow::Stop`], a [`StopHandle`] is triggered from another thread, or the
//! process receives SIGINT/SIGTERM.
//!
//! Liveness: every wake-up beats ([`crate::heartbeat::beat`]); in a
//! process given a heartbeat file the loop also wakes every
//! [`crate::heartbeat::BEAT_INTERVAL`] when nothing arrives, so an idle
//! process still beats and a stopped or stuck one does not.

use std::io::Write;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{
    ipc, CallbackProgression, FileDescriptor, FileDescriptorBased, SignalHandlingMode,
    SynchronousMultiplexing, WaitSetBuilder,
};
use iceoryx2::waitset::{
    WaitSetAttachmentError, WaitSetAttachmentId, WaitSetCreateError, WaitSetGuard, WaitSetRunError,
    WaitSetRunResult,
};

use crate::stream::{DrainError, Drained, StreamPayload, StreamSubscriber};

/// What a callback wants the loop to do next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep running.
    Continue,
    /// Return from [`EventLoop::run`] with [`LoopExit::Stopped`] (the rest
    /// of the current wake-up's samples are still delivered first).
    Stop,
}

/// A change in the publishers of a watched stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PublisherEvent {
    /// A publisher connected.
    Connected,
    /// A publisher went away cleanly.
    Disconnected,
    /// A publisher's process died (reported once its resources were cleaned
    /// up, e.g. when another process of the station was started or ran
    /// `cleanup_dead_nodes`).
    Died,
}

/// What a watched stream reports to its callback.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StreamEvent<'s, T> {
    /// A received sample (in publishing order per publisher).
    Sample(&'s T),
    /// The stream stayed silent for its whole deadline. Repeats every
    /// deadline while the silence lasts.
    DeadlineMissed,
    /// A publisher connected, left or died.
    Publisher(PublisherEvent),
}

/// Why [`EventLoop::run`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopExit {
    /// A callback returned [`Flow::Stop`].
    Stopped,
    /// [`StopHandle::request_stop`] was called.
    StopRequested,
    /// The process received SIGINT or SIGTERM (iceoryx2's signal handling);
    /// every watched stream was drained once more before returning.
    TerminationRequested,
}

/// Why [`EventLoop::run`] failed.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    /// The WaitSet could not be created (no epoll instance available).
    #[error("creating the WaitSet: {0:?}")]
    Create(WaitSetCreateError),
    /// A listener, deadline, interval or stop signal could not be attached
    /// (WaitSet capacity, attached twice).
    #[error("attaching to the WaitSet: {0:?}")]
    Attach(WaitSetAttachmentError),
    /// Waiting failed (permissions, an internal error).
    #[error("waiting in the WaitSet: {0:?}")]
    Wait(WaitSetRunError),
    /// Draining a stream failed.
    #[error(transparent)]
    Drain(#[from] DrainError),
    /// Nothing to wait for: no stream, interval or stop signal was added.
    #[error("the event loop has nothing to wait for")]
    NothingToWaitFor,
}

struct StopShared {
    requested: AtomicBool,
    writer: UnixStream,
}

/// A wake-up source that stops an [`EventLoop`] from another thread: the
/// loop waits on the read end of a socket pair, [`StopHandle::request_stop`]
/// writes to the other end. One-shot: once requested, every run returns
/// [`LoopExit::StopRequested`] at once.
#[derive(Debug)]
pub struct StopSignal {
    shared: Arc<StopShared>,
    // Declared before `_reader`: dropped first; it does not own the fd.
    fd: FileDescriptor,
    // Owns the socket `fd` refers to.
    _reader: UnixStream,
}

impl core::fmt::Debug for StopShared {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("StopShared")
            .field("requested", &self.requested.load(Ordering::Relaxed))
            .finish_non_exhaustive()
    }
}

/// Triggers a [`StopSignal`]; `Clone + Send + Sync`, for other threads and a
/// watchdog.
#[derive(Debug, Clone)]
pub struct StopHandle {
    shared: Arc<StopShared>,
}

impl StopSignal {
    /// A new, untriggered stop signal.
    pub fn new() -> std::io::Result<Self> {
        let (reader, writer) = UnixStream::pair()?;
        writer.set_nonblocking(true)?;
        reader.set_nonblocking(true)?;
        let fd = FileDescriptor::non_owning_new(reader.as_raw_fd()).ok_or_else(|| {
            std::io::Error::other("socket pair returned an invalid file descriptor")
        })?;
        Ok(Self {
            shared: Arc::new(StopShared {
                requested: AtomicBool::new(false),
                writer,
            }),
            fd,
            _reader: reader,
        })
    }

    /// A handle that triggers this signal.
    pub fn handle(&self) -> StopHandle {
        StopHandle {
            shared: Arc::clone(&self.shared),
        }
    }

    /// True once a stop was requested.
    pub fn is_requested(&self) -> bool {
        self.shared.requested.load(Ordering::Acquire)
    }
}

impl StopHandle {
    /// Makes the loop waiting on the signal return
    /// [`LoopExit::StopRequested`]. Never blocks; idempotent.
    pub fn request_stop(&self) {
        if !self.shared.requested.swap(true, Ordering::AcqRel) {
            // A full socket buffer would already wake the loop; ignore it.
            let _ = (&self.shared.writer).write(&[1]);
        }
    }

    /// True once a stop was requested.
    pub fn is_requested(&self) -> bool {
        self.shared.requested.load(Ordering::Acquire)
    }
}

impl FileDescriptorBased for StopSignal {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for StopSignal {}

trait Watch<S> {
    /// Drains the stream and calls the callback; `missed` when woken by the
    /// deadline rather than an event; with `beats`, beats every
    /// [`BEAT_EVERY`] samples (a drain that a fast producer keeps fed can
    /// last long).
    fn wake(&mut self, state: &mut S, missed: bool, beats: bool) -> Result<Flow, DrainError>;
}

/// Samples handled between two beats within one drain.
const BEAT_EVERY: u32 = 256;

struct StreamWatch<'a, T: StreamPayload, S, F>
where
    F: FnMut(&mut S, StreamEvent<'_, T>) -> Flow,
{
    subscriber: &'a StreamSubscriber<T>,
    callback: F,
    _state: core::marker::PhantomData<fn(&mut S)>,
}

impl<T: StreamPayload, S, F> Watch<S> for StreamWatch<'_, T, S, F>
where
    F: FnMut(&mut S, StreamEvent<'_, T>) -> Flow,
{
    fn wake(&mut self, state: &mut S, missed: bool, beats: bool) -> Result<Flow, DrainError> {
        let mut flow = Flow::Continue;
        let mut n: u32 = 0;
        let mut merge = |f: Flow| {
            if f == Flow::Stop {
                flow = Flow::Stop;
            }
        };
        if missed {
            // A silent stream may be one whose new publisher this
            // subscriber never connected to (a predecessor killed and not
            // yet cleaned up took its place): connect what the service
            // lists now.
            if let Err(e) = self.subscriber.update_connections() {
                tracing::debug!(error = ?e, "publishers not connected");
            }
            merge((self.callback)(state, StreamEvent::DeadlineMissed));
        }
        let callback = &mut self.callback;
        // Samples are handed over inside drain (no copy out of shared
        // memory); publisher events afterwards, in the order connected,
        // disconnected, died.
        let drained: Drained = self.subscriber.drain(|sample| {
            merge(callback(state, StreamEvent::Sample(sample)));
            n = n.wrapping_add(1);
            if beats && n.is_multiple_of(BEAT_EVERY) {
                crate::heartbeat::beat();
            }
        })?;
        for (n, ev) in [
            (drained.publishers_connected, PublisherEvent::Connected),
            (
                drained.publishers_disconnected,
                PublisherEvent::Disconnected,
            ),
            (drained.publishers_died, PublisherEvent::Died),
        ] {
            for _ in 0..n {
                merge(callback(state, StreamEvent::Publisher(ev)));
            }
        }
        Ok(flow)
    }
}

struct Entry<'a, S> {
    listener: &'a Listener<ipc::Service>,
    deadline: Option<Duration>,
    watch: Box<dyn Watch<S> + 'a>,
}

type TickFn<'a, S> = Box<dyn FnMut(&mut S) -> Flow + 'a>;

/// An event-driven loop over any number of streams, sharing one state `S`
/// between their callbacks.
///
/// ```no_run
/// # use incline_ipc::*;
/// # use incline_layout::RawSample;
/// # use std::time::Duration;
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let station = Station::from_env()?;
/// let node = station.create_node("worker/thigh")?;
/// let raw = RawSubscriber::open(&node, "thigh-left")?;
/// let mut received = 0u64;
/// let mut lp = EventLoop::new();
/// lp.watch(&raw, Some(Duration::from_secs(1)), |n: &mut u64, ev| {
///     match ev {
///         StreamEvent::Sample(_s) => *n += 1,
///         StreamEvent::DeadlineMissed => eprintln!("thigh-left is silent"),
///         StreamEvent::Publisher(p) => eprintln!("publisher {p:?}"),
///     }
///     Flow::Continue
/// });
/// let exit = lp.run(&mut received)?;
/// # Ok(()) }
/// ```
pub struct EventLoop<'a, S> {
    entries: Vec<Entry<'a, S>>,
    ticks: Vec<(Duration, TickFn<'a, S>)>,
    stop: Option<&'a StopSignal>,
    signal_handling: SignalHandlingMode,
    after_wake: Option<TickFn<'a, S>>,
    beats: bool,
}

impl<S> Default for EventLoop<'_, S> {
    fn default() -> Self {
        Self::new()
    }
}

impl<'a, S> EventLoop<'a, S> {
    /// An empty loop that returns on SIGINT/SIGTERM.
    pub fn new() -> Self {
        Self {
            entries: Vec::new(),
            ticks: Vec::new(),
            stop: None,
            signal_handling: SignalHandlingMode::HandleTerminationRequests,
            after_wake: None,
            beats: true,
        }
    }

    /// Calls `callback` after every wake-up has been handled (every stream
    /// drained): where a stage that sent a burst quietly notifies once.
    pub fn after_each_wake(&mut self, callback: impl FnMut(&mut S) -> Flow + 'a) -> &mut Self {
        self.after_wake = Some(Box::new(callback));
        self
    }

    /// Whether SIGINT/SIGTERM end the loop (default: yes). Turn it off in a
    /// process that handles signals itself; then only callbacks and
    /// [`EventLoop::stop_on`] end it.
    pub fn handle_termination_signals(&mut self, on: bool) -> &mut Self {
        self.signal_handling = if on {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        };
        self
    }

    /// Whether this loop gives the process's heartbeat (default: yes). Turn
    /// it off for a helper thread's loop (a converter, an observer): only
    /// the process's main loop may vouch that the process works.
    pub fn gives_heartbeat(&mut self, on: bool) -> &mut Self {
        self.beats = on;
        self
    }

    /// Ends the loop with [`LoopExit::StopRequested`] when `stop` is
    /// triggered.
    pub fn stop_on(&mut self, stop: &'a StopSignal) -> &mut Self {
        self.stop = Some(stop);
        self
    }

    /// Watches `subscriber`: every wake-up drains its events and samples and
    /// calls `callback` per sample; with a `deadline`, also when the stream
    /// stayed silent that long ([`StreamEvent::DeadlineMissed`]).
    pub fn watch<T, F>(
        &mut self,
        subscriber: &'a StreamSubscriber<T>,
        deadline: Option<Duration>,
        callback: F,
    ) -> &mut Self
    where
        T: StreamPayload,
        F: FnMut(&mut S, StreamEvent<'_, T>) -> Flow + 'a,
        S: 'a,
    {
        self.entries.push(Entry {
            listener: subscriber.listener(),
            deadline,
            watch: Box::new(StreamWatch {
                subscriber,
                callback,
                _state: core::marker::PhantomData,
            }),
        });
        self
    }

    /// Calls `callback` every `interval` (a WaitSet interval, not a sleep):
    /// for periodic work such as flushing metrics.
    pub fn every(
        &mut self,
        interval: Duration,
        callback: impl FnMut(&mut S) -> Flow + 'a,
    ) -> &mut Self {
        self.ticks.push((interval, Box::new(callback)));
        self
    }

    /// Runs until a callback returns [`Flow::Stop`], the stop signal fires,
    /// or SIGINT/SIGTERM arrives. Drains every stream once before the first
    /// wait (samples may be queued already, e.g. history).
    pub fn run(&mut self, state: &mut S) -> Result<LoopExit, LoopError> {
        if self.entries.is_empty() && self.ticks.is_empty() && self.stop.is_none() {
            return Err(LoopError::NothingToWaitFor);
        }
        install_termination_handler();
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(self.signal_handling)
            .create::<ipc::Service>()
            .map_err(LoopError::Create)?;

        let mut stream_guards: Vec<WaitSetGuard<'_, 'a, ipc::Service>> = Vec::new();
        for e in &self.entries {
            let guard = match e.deadline {
                Some(d) => waitset.attach_deadline(e.listener, d),
                None => waitset.attach_notification(e.listener),
            }
            .map_err(LoopError::Attach)?;
            stream_guards.push(guard);
        }
        let mut tick_guards = Vec::new();
        for (interval, _) in &self.ticks {
            tick_guards.push(
                waitset
                    .attach_interval(*interval)
                    .map_err(LoopError::Attach)?,
            );
        }
        // With a heartbeat file (a supervised process), the loop wakes at
        // least every BEAT_INTERVAL even when no stream has anything, so a
        // healthy but idle process still beats (a stopped or stuck one
        // does not).
        let beats = self.beats && crate::heartbeat::enabled();
        let _beat_guard = if beats {
            Some(
                waitset
                    .attach_interval(crate::heartbeat::BEAT_INTERVAL)
                    .map_err(LoopError::Attach)?,
            )
        } else {
            None
        };
        let stop_guard = match self.stop {
            Some(stop) => Some(
                waitset
                    .attach_notification(stop)
                    .map_err(LoopError::Attach)?,
            ),
            None => None,
        };

        if beats {
            crate::heartbeat::beat();
        }
        // Catch up on what arrived before the listeners were attached.
        for e in &mut self.entries {
            if e.watch.wake(state, false, beats)? == Flow::Stop {
                return Ok(LoopExit::Stopped);
            }
        }

        if let Some(after) = self.after_wake.as_mut() {
            if after(state) == Flow::Stop {
                return Ok(LoopExit::Stopped);
            }
        }
        let entries = &mut self.entries;
        let ticks = &mut self.ticks;
        let after_wake = &mut self.after_wake;
        let stop = self.stop;
        let handles_signals = self.signal_handling == SignalHandlingMode::HandleTerminationRequests;
        loop {
            if stop.is_some_and(StopSignal::is_requested) {
                return Ok(LoopExit::StopRequested);
            }
            // A request seen (and consumed) elsewhere in this process ends
            // the loop too, after one last drain.
            if handles_signals && termination_requested() {
                return last_drain(entries, after_wake, state);
            }
            let mut exit: Option<LoopExit> = None;
            let mut failure: Option<DrainError> = None;
            let on_wake = |id: WaitSetAttachmentId<ipc::Service>| {
                if let Some(g) = &stop_guard {
                    if id.has_event_from(g) {
                        exit = Some(LoopExit::StopRequested);
                        return CallbackProgression::Stop;
                    }
                }
                for (e, g) in entries.iter_mut().zip(&stream_guards) {
                    let missed = id.has_missed_deadline(g);
                    if missed || id.has_event_from(g) {
                        match e.watch.wake(state, missed, beats) {
                            Ok(Flow::Continue) => {}
                            Ok(Flow::Stop) => {
                                exit = Some(LoopExit::Stopped);
                                return CallbackProgression::Stop;
                            }
                            Err(err) => {
                                failure = Some(err);
                                return CallbackProgression::Stop;
                            }
                        }
                        return CallbackProgression::Continue;
                    }
                }
                for ((_, tick), g) in ticks.iter_mut().zip(&tick_guards) {
                    if id.has_event_from(g) {
                        if tick(state) == Flow::Stop {
                            exit = Some(LoopExit::Stopped);
                            return CallbackProgression::Stop;
                        }
                        return CallbackProgression::Continue;
                    }
                }
                CallbackProgression::Continue
            };
            let result = waitset
                .wait_and_process_once(on_wake)
                .map_err(LoopError::Wait)?;
            if beats {
                crate::heartbeat::beat();
            }
            if let Some(after) = after_wake.as_mut() {
                // Also on the way out: what a stopping callback sent is
                // announced.
                if after(state) == Flow::Stop && exit.is_none() && failure.is_none() {
                    exit = Some(LoopExit::Stopped);
                }
            }
            if let Some(err) = failure {
                return Err(err.into());
            }
            if let Some(exit) = exit {
                return Ok(exit);
            }
            match result {
                WaitSetRunResult::TerminationRequest => {
                    note_termination();
                    // What arrived before SIGINT/SIGTERM is handled, not
                    // dropped: the station stops in data-flow order, so a
                    // stage's last samples are already in its buffer.
                    return last_drain(entries, after_wake, state);
                }
                // EINTR: iceoryx2 checks for SIGINT/SIGTERM at the start of
                // the next wait and then returns TerminationRequest, unless
                // a later signal (SIGCONT) took its slot: our flag has it.
                WaitSetRunResult::Interrupt
                | WaitSetRunResult::AllEventsHandled
                | WaitSetRunResult::StopRequest => {
                    if handles_signals && TERMINATION.load(std::sync::atomic::Ordering::Relaxed) {
                        return last_drain(entries, after_wake, state);
                    }
                }
            }
        }
    }
}

/// Installs the SIGINT/SIGTERM handlers now rather than at the first
/// wait, so a termination request that arrives while a process is still
/// setting up is not fatal but ends its first [`EventLoop::run`] (or shows
/// in [`termination_requested`]). Idempotent.
///
/// iceoryx2 keeps only the *last* signal it caught, in one slot, and its
/// handler also catches SIGCONT. `systemctl stop` (and `timeout`) send
/// SIGTERM and then SIGCONT at once, so the SIGCONT overwrote the SIGTERM
/// before anyone read it and the request was lost: the station sat until
/// it was killed. A handler of ours in front of iceoryx2's records the
/// request in a flag of its own (sticky), then calls iceoryx2's handler.
pub fn install_termination_handler() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // iceoryx2 registers its handlers on first use; this is that use,
        // and nothing can be pending yet.
        let _ = iceoryx2_bb_posix::signal::SignalHandler::termination_requested();
        for (sig, prev) in [(libc::SIGINT, &PREV_SIGINT), (libc::SIGTERM, &PREV_SIGTERM)] {
            chain_termination_handler(sig, prev);
        }
    });
}

static PREV_SIGINT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
static PREV_SIGTERM: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Puts [`on_termination_signal`] in front of the handler `sig` has.
#[allow(unsafe_code)]
fn chain_termination_handler(sig: libc::c_int, prev: &std::sync::atomic::AtomicUsize) {
    // SAFETY: sigaction with a zeroed, then filled, sigaction struct is the
    // documented way to read and set a handler; the new handler only does
    // async-signal-safe work (atomic stores, the previous handler, which is
    // iceoryx2's own atomic store). iceoryx2 registers its handlers once,
    // before this, so it does not replace ours afterwards.
    unsafe {
        let mut old: libc::sigaction = std::mem::zeroed();
        if libc::sigaction(sig, std::ptr::null(), &mut old) != 0 {
            return;
        }
        let ours = on_termination_signal as *const () as libc::sighandler_t;
        if old.sa_sigaction == ours || old.sa_flags & libc::SA_SIGINFO != 0 {
            return;
        }
        prev.store(old.sa_sigaction, std::sync::atomic::Ordering::SeqCst);
        let mut new: libc::sigaction = std::mem::zeroed();
        new.sa_sigaction = ours;
        new.sa_flags = old.sa_flags;
        new.sa_mask = old.sa_mask;
        libc::sigaction(sig, &new, std::ptr::null_mut());
    }
}

#[allow(unsafe_code)]
extern "C" fn on_termination_signal(sig: libc::c_int) {
    use std::sync::atomic::Ordering;
    TERMINATION.store(true, Ordering::SeqCst);
    let prev = match sig {
        libc::SIGINT => PREV_SIGINT.load(Ordering::SeqCst),
        _ => PREV_SIGTERM.load(Ordering::SeqCst),
    };
    if prev != libc::SIG_DFL && prev != libc::SIG_IGN && prev != libc::SIG_ERR {
        // SAFETY: `prev` is the handler sigaction reported for this signal
        // (a plain `fn(c_int)`, SA_SIGINFO is excluded above).
        let f: extern "C" fn(libc::c_int) = unsafe { std::mem::transmute(prev) };
        f(sig);
    }
}

/// On SIGINT/SIGTERM: every watched stream drained once more (what arrived
/// before the signal is handled, not dropped), then the after-wake
/// callback (what that sent is announced).
fn last_drain<S>(
    entries: &mut [Entry<'_, S>],
    after_wake: &mut Option<TickFn<'_, S>>,
    state: &mut S,
) -> Result<LoopExit, LoopError> {
    for e in entries.iter_mut() {
        // Stopping: no heartbeat owed.
        if e.watch.wake(state, false, false)? == Flow::Stop {
            break;
        }
    }
    if let Some(after) = after_wake.as_mut() {
        let _ = after(state);
    }
    Ok(LoopExit::TerminationRequested)
}

static TERMINATION: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// True once SIGINT or SIGTERM arrived, and from then on (sticky: iceoryx2's
/// own flag is consumed by whoever reads it first, which once let an
/// acquisition miss its SIGTERM and be killed). For loops that are not an
/// [`EventLoop`], e.g. an acquisition read loop; an `EventLoop` that
/// handles signals sees the same flag.
pub fn termination_requested() -> bool {
    use std::sync::atomic::Ordering;
    install_termination_handler();
    if TERMINATION.load(Ordering::Relaxed) {
        return true;
    }
    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
        TERMINATION.store(true, Ordering::Relaxed);
        return true;
    }
    false
}

fn note_termination() {
    TERMINATION.store(true, std::sync::atomic::Ordering::Relaxed);
}
