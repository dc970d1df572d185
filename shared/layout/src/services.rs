//! The one place that defines every incline iceoryx2 service: its name, its
//! payload type, its buffer sizes, its history and its port limits.
//!
//! Why here and pure: iceoryx2 lets the first process that creates a service
//! fix its limits, and every later opener must ask for no more; processes
//! that disagree fail to connect (`IncompatibleTypes`,
//! `DoesNotSupportRequestedMinBufferSize`, ...). So the numbers live once, as
//! constants, and `incline-ipc` applies them verbatim to every builder.
//!
//! # Naming scheme
//!
//! * Every station has its own iceoryx2 file prefix, [`station_prefix`]
//!   (`inc_<station>_`), which isolates its shared memory and files from
//!   every other station and test on the host. Station names use
//!   `[a-z0-9-]` only, so no station's prefix is a prefix of another's.
//! * Inside a station, service names are
//!   `incline/v<SERVICE_VERSION>/<stream>/<key>` for the data (publish-
//!   subscribe) service and the same name plus `/event` for its event
//!   service: `incline/v4/raw/thigh-left`, `incline/v4/raw/thigh-left/event`,
//!   `incline/v4/estimate/thigh`, `incline/v4/estimate/thigh/event`.
//! * A change of any payload layout changes its `type_name` (`/v2`); a change
//!   of any limit here bumps [`SERVICE_VERSION`], so old and new processes
//!   never open each other's services with mismatched limits.

use core::time::Duration;

use crate::estimate::ESTIMATE_SIZE;
use crate::raw::RAW_SAMPLE_SIZE;
use crate::recorded::RECORDED_SIZE;
use crate::resume::RESUME_SIZE;

/// First path element of every incline service name.
pub const NAMESPACE: &str = "incline";

/// Version of the service definitions (names and limits) in this module.
/// Bump it whenever a limit below changes, or a payload's version (4:
/// `incline::Estimate/v2`).
pub const SERVICE_VERSION: u32 = 4;

/// Suffix of the event service name that belongs to a data service.
pub const EVENT_SUFFIX: &str = "/event";

/// Start of every station's iceoryx2 file prefix.
pub const STATION_PREFIX_HEAD: &str = "inc_";

/// End of every station's iceoryx2 file prefix. Station names cannot contain
/// it, which keeps prefixes of different stations prefix-free.
pub const STATION_PREFIX_TAIL: char = '_';

/// Longest station name, bytes. Keeps every path iceoryx2 builds from the
/// prefix short: Unix socket paths (`<root>/<prefix><u128>.event`) must fit
/// in 107 bytes.
pub const MAX_STATION_NAME_LEN: usize = 32;

/// Longest stream key (sensor or segment name), bytes.
pub const MAX_KEY_LEN: usize = 32;

/// iceoryx2 0.10's limit on service names (`constants::MAX_SERVICE_NAME_LENGTH`).
pub const MAX_SERVICE_NAME_LEN: usize = 255;

/// iceoryx2 0.10's limit on node names (`constants::MAX_NODE_NAME_LENGTH`).
pub const MAX_NODE_NAME_LEN: usize = 128;

/// How long a subscriber's stream may stay silent before its loop reports a
/// missed deadline, unless the caller picks another one (about 100 sample
/// periods at 100 Hz).
pub const DEFAULT_SILENCE_DEADLINE: Duration = Duration::from_secs(1);

/// Event ids sent on every event service.
pub mod event_ids {
    /// New samples were sent on the data service (the publisher notifies
    /// after every `send`; notifications merge, so drain everything).
    pub const SAMPLES: usize = 1;
    /// A publisher (its notifier) connected.
    pub const PUBLISHER_CREATED: usize = 2;
    /// A publisher (its notifier) went away cleanly.
    pub const PUBLISHER_DROPPED: usize = 3;
    /// A publisher's process died and its resources were cleaned up.
    pub const PUBLISHER_DEAD: usize = 4;
    /// Largest event id an event service accepts.
    pub const MAX: usize = 7;
}

/// The kinds of data streams in a station.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    /// Raw samples, one service per sensor, published by acquisition.
    Raw,
    /// Filter estimates, one service per body segment, published by the
    /// segment's worker.
    Estimate,
    /// How far each segment's recording has got, one service per body
    /// segment, published by the publisher; full-speed replays pace on it.
    Recorded,
    /// A restarted worker's request for the raw samples since its
    /// checkpoint, one service per body segment, published by the worker;
    /// the segment's acquisition sends them again.
    Resume,
}

impl Stream {
    /// All streams.
    pub const ALL: [Stream; 4] = [
        Stream::Raw,
        Stream::Estimate,
        Stream::Recorded,
        Stream::Resume,
    ];

    /// The service definition of this stream.
    pub const fn spec(self) -> &'static ServiceSpec {
        match self {
            Stream::Raw => &RAW,
            Stream::Estimate => &ESTIMATE,
            Stream::Recorded => &RECORDED,
            Stream::Resume => &RESUME,
        }
    }

    /// The stream's path element in service names.
    pub const fn path_element(self) -> &'static str {
        match self {
            Stream::Raw => "raw",
            Stream::Estimate => "estimate",
            Stream::Recorded => "recorded",
            Stream::Resume => "resume",
        }
    }

    /// What the key of this stream names, for messages.
    pub const fn key_kind(self) -> &'static str {
        match self {
            Stream::Raw => "sensor",
            Stream::Estimate | Stream::Recorded | Stream::Resume => "segment",
        }
    }
}

/// Limits of a publish-subscribe (data) service and of its ports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubLimits {
    /// Iceoryx2 samples (batches) each subscriber can queue before the
    /// oldest is overwritten (the service's maximum, and the buffer every
    /// subscriber asks for).
    pub subscriber_max_buffer_size: usize,
    /// Payloads one iceoryx2 sample carries at most: every service carries
    /// slices `[T]`, so a burst crosses a process boundary as batches of up
    /// to this many payloads (one loan, one send, one receive each), while a
    /// paced stream sends each payload alone, at once. Shared memory per
    /// publisher grows with `buffer x max_slice_len`.
    pub max_slice_len: usize,
    /// Samples a publisher keeps and delivers to a subscriber that connects
    /// later.
    pub history_size: usize,
    /// Publishers the service supports at once.
    pub max_publishers: usize,
    /// Subscribers the service supports at once.
    pub max_subscribers: usize,
    /// Nodes (processes, roughly) that may open the service at once.
    pub max_nodes: usize,
    /// Samples a publisher may have loaned (not yet sent) at once.
    pub publisher_max_loaned_samples: usize,
    /// Samples a subscriber may hold (received, not yet dropped) at once.
    pub subscriber_max_borrowed_samples: usize,
    /// When a subscriber's buffer is full, the publisher overwrites its
    /// oldest sample (true) instead of blocking or failing. A stuck worker
    /// must never stall acquisition; the loss shows as a `seq` jump.
    pub enable_safe_overflow: bool,
}

/// Limits of an event service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventLimits {
    /// Notifiers the service supports at once (one per publisher).
    pub max_notifiers: usize,
    /// Listeners the service supports at once (one per subscriber).
    pub max_listeners: usize,
    /// Nodes that may open the service at once.
    pub max_nodes: usize,
    /// Largest event id ([`event_ids::MAX`]).
    pub event_id_max_value: usize,
}

/// Everything that defines one kind of incline service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSpec {
    /// The stream the service carries.
    pub stream: Stream,
    /// The payload's `ZeroCopySend::type_name`.
    pub type_name: &'static str,
    /// The payload's size, bytes.
    pub payload_size: usize,
    /// Limits of the data service.
    pub data: PubSubLimits,
    /// Limits of the event service.
    pub event: EventLimits,
}

/// Raw samples: `incline/v4/raw/<sensor>`, payload slices of
/// [`crate::RawSample`].
///
/// 4096 batches of subscriber buffer: a live device's samples travel one per
/// batch, so that is 41 s at 100 Hz (10 s at 400 Hz) that a worker may stall
/// without losing a sample; a replay at full speed sends full batches
/// (65,536 samples). About 27 MB of shared memory per sensor.
pub const RAW: ServiceSpec = ServiceSpec {
    stream: Stream::Raw,
    type_name: "incline::RawSample/v1",
    payload_size: RAW_SAMPLE_SIZE,
    data: PubSubLimits {
        subscriber_max_buffer_size: 4096,
        max_slice_len: BATCH_LEN,
        // A restarted worker starts fresh (it resumes calibration from its
        // checkpoint), so it gets no replay of old samples.
        history_size: 0,
        // One acquisition plus its restarted successor while the dead one is
        // not yet cleaned up.
        max_publishers: 2,
        // Worker, recorder, live view, one spare (tests, tools).
        max_subscribers: 4,
        max_nodes: 8,
        publisher_max_loaned_samples: 2,
        subscriber_max_borrowed_samples: 4,
        enable_safe_overflow: true,
    },
    event: EventLimits {
        max_notifiers: 4,
        max_listeners: 8,
        max_nodes: 8,
        event_id_max_value: event_ids::MAX,
    },
};

/// Estimates: `incline/v4/estimate/<segment>`, payload slices of
/// [`crate::Estimate`]. 2048 batches of buffer (with backpressure, the
/// buffer only sets how far a worker may run ahead of a slow subscriber)
/// and a history of 1024; about 35 MB of shared memory per segment.
pub const ESTIMATE: ServiceSpec = ServiceSpec {
    stream: Stream::Estimate,
    type_name: "incline::Estimate/v2",
    payload_size: ESTIMATE_SIZE,
    data: PubSubLimits {
        // Twice the history: a subscriber that connects gets the history
        // (without a notification) and still has room for as much again,
        // so the worker's next sends never wait on a buffer the subscriber
        // has not been told to drain.
        subscriber_max_buffer_size: 2 * ESTIMATE_HISTORY,
        max_slice_len: BATCH_LEN,
        // A restarted publisher gets back what its dead predecessor may not
        // have recorded: the worker keeps its last 1024 sends (up to 16,384
        // estimates at full speed, where acquisition runs at most
        // `ACK_WINDOW` = 8192 samples ahead of the recording; 10 s of a
        // 100 Hz live stream, which travels one estimate per send). A late
        // dashboard gets the segment's latest state at once.
        history_size: ESTIMATE_HISTORY,
        max_publishers: 2,
        max_subscribers: 4,
        max_nodes: 8,
        publisher_max_loaned_samples: 2,
        subscriber_max_borrowed_samples: 4,
        // Estimates are never dropped between worker and publisher: a
        // subscriber with a full buffer holds the worker back (backpressure),
        // so loss can only happen on the raw stream, where it is counted as
        // a sequence jump. Measured: with overflow on, a publisher descheduled
        // during a fast replay lost 5000 consecutive estimates.
        enable_safe_overflow: false,
    },
    event: EventLimits {
        max_notifiers: 4,
        max_listeners: 8,
        max_nodes: 8,
        event_id_max_value: event_ids::MAX,
    },
};

/// Sends an estimate publisher keeps for a subscriber that connects later
/// ([`ESTIMATE`]'s history).
pub const ESTIMATE_HISTORY: usize = 1024;

/// Recording progress: `incline/v4/recorded/<segment>`, payload
/// [`crate::Recorded`], published by the publisher after every write. Only
/// the newest matters: a small buffer that overflows (an acquisition that
/// stops reading never holds the publisher back) and a history of one, so
/// an acquisition that subscribes late learns where the recording is.
pub const RECORDED: ServiceSpec = ServiceSpec {
    stream: Stream::Recorded,
    type_name: "incline::Recorded/v1",
    payload_size: RECORDED_SIZE,
    data: PubSubLimits {
        subscriber_max_buffer_size: 64,
        max_slice_len: 1,
        history_size: 1,
        max_publishers: 2,
        // Every sensor of the segment (acquisitions pace on it), tools.
        max_subscribers: 8,
        max_nodes: 12,
        publisher_max_loaned_samples: 2,
        subscriber_max_borrowed_samples: 4,
        enable_safe_overflow: true,
    },
    event: EventLimits {
        max_notifiers: 4,
        max_listeners: 12,
        max_nodes: 12,
        event_id_max_value: event_ids::MAX,
    },
};

/// Resume requests: `incline/v4/resume/<segment>`, payload
/// [`crate::Resume`], published once by each worker at its start. A
/// history of one, so an acquisition that subscribes after the request
/// still gets it; a small buffer that overflows (requests are rare and
/// only the newest matters).
pub const RESUME: ServiceSpec = ServiceSpec {
    stream: Stream::Resume,
    type_name: "incline::Resume/v1",
    payload_size: RESUME_SIZE,
    data: PubSubLimits {
        subscriber_max_buffer_size: 8,
        max_slice_len: 1,
        history_size: 1,
        // A worker and its replacement while the dead one is not yet
        // cleaned up.
        max_publishers: 2,
        // The segment's acquisition and its successor, tools.
        max_subscribers: 4,
        max_nodes: 8,
        publisher_max_loaned_samples: 2,
        subscriber_max_borrowed_samples: 4,
        enable_safe_overflow: true,
    },
    event: EventLimits {
        max_notifiers: 4,
        max_listeners: 8,
        max_nodes: 8,
        event_id_max_value: event_ids::MAX,
    },
};

/// Payloads per iceoryx2 sample at most on every stream
/// ([`PubSubLimits::max_slice_len`]). Measured on 2 cores: one sample per
/// send cost about 0.6-0.8 us of CPU per hop; 16 per send amortise the
/// loan/send/receive to a few tens of ns per payload.
pub const BATCH_LEN: usize = 16;

/// True when a spec's limits fit together: a buffer at least as large as the
/// history, a notifier per publisher and a listener per subscriber, room
/// for every event id. Checked at compile time for [`RAW`] and [`ESTIMATE`].
pub const fn spec_is_consistent(s: &ServiceSpec) -> bool {
    let d = &s.data;
    let e = &s.event;
    d.subscriber_max_buffer_size >= d.history_size
        && d.subscriber_max_buffer_size >= 1
        && d.max_slice_len >= 1
        && e.max_notifiers >= d.max_publishers
        && e.max_listeners >= d.max_subscribers
        && e.max_nodes >= d.max_nodes
        && d.publisher_max_loaned_samples >= 1
        && d.subscriber_max_borrowed_samples >= 1
        && e.event_id_max_value >= event_ids::PUBLISHER_DEAD
}

const _: () = assert!(spec_is_consistent(&RAW));
const _: () = assert!(spec_is_consistent(&ESTIMATE));
const _: () = assert!(spec_is_consistent(&RECORDED));
const _: () = assert!(spec_is_consistent(&RESUME));
// 40 s of raw samples at 100 Hz, even unbatched.
const _: () = assert!(RAW.data.subscriber_max_buffer_size >= 4000);

/// Why a station name, stream key or prefix was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NameError {
    /// The name is empty.
    Empty {
        /// What was being named ("station", "sensor", "segment").
        what: &'static str,
    },
    /// The name is longer than allowed.
    TooLong {
        /// What was being named.
        what: &'static str,
        /// Its length, bytes.
        len: usize,
        /// The limit, bytes.
        max: usize,
    },
    /// The name contains a character outside its allowed set.
    InvalidChar {
        /// What was being named.
        what: &'static str,
        /// The offending character.
        ch: char,
        /// The allowed set, for the message.
        allowed: &'static str,
    },
    /// The name does not start with a letter or digit.
    BadStart {
        /// What was being named.
        what: &'static str,
    },
    /// The string is not a station prefix (`inc_<station>_`).
    NotAStationPrefix {
        /// The string.
        prefix: String,
    },
}

impl core::fmt::Display for NameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            NameError::Empty { what } => write!(f, "{what} name is empty"),
            NameError::TooLong { what, len, max } => {
                write!(f, "{what} name is {len} bytes long, at most {max} allowed")
            }
            NameError::InvalidChar { what, ch, allowed } => {
                write!(f, "{what} name contains {ch:?}; allowed are {allowed}")
            }
            NameError::BadStart { what } => {
                write!(f, "{what} name must start with a letter or digit")
            }
            NameError::NotAStationPrefix { prefix } => write!(
                f,
                "{prefix:?} is not a station prefix ({STATION_PREFIX_HEAD}<station>{STATION_PREFIX_TAIL})"
            ),
        }
    }
}

impl std::error::Error for NameError {}

const STATION_CHARS: &str = "a-z 0-9 -";
const KEY_CHARS: &str = "A-Z a-z 0-9 - _";

fn check_name(
    what: &'static str,
    name: &str,
    max: usize,
    allowed: &'static str,
    ok: impl Fn(char) -> bool,
) -> Result<(), NameError> {
    let Some(first) = name.chars().next() else {
        return Err(NameError::Empty { what });
    };
    if name.len() > max {
        return Err(NameError::TooLong {
            what,
            len: name.len(),
            max,
        });
    }
    if let Some(ch) = name.chars().find(|&c| !ok(c)) {
        return Err(NameError::InvalidChar { what, ch, allowed });
    }
    if !first.is_ascii_alphanumeric() {
        return Err(NameError::BadStart { what });
    }
    Ok(())
}

/// Checks a station name: 1..=[`MAX_STATION_NAME_LEN`] bytes of `[a-z0-9-]`,
/// starting with a letter or digit.
pub fn validate_station_name(name: &str) -> Result<(), NameError> {
    check_name("station", name, MAX_STATION_NAME_LEN, STATION_CHARS, |c| {
        c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-'
    })
}

/// Checks a stream key (sensor or segment name): 1..=[`MAX_KEY_LEN`] bytes of
/// `[A-Za-z0-9_-]`, starting with a letter or digit.
pub fn validate_key(stream: Stream, key: &str) -> Result<(), NameError> {
    check_name(stream.key_kind(), key, MAX_KEY_LEN, KEY_CHARS, |c| {
        c.is_ascii_alphanumeric() || c == '-' || c == '_'
    })
}

/// The iceoryx2 file prefix of a station: `inc_<station>_`.
pub fn station_prefix(station: &str) -> Result<String, NameError> {
    validate_station_name(station)?;
    Ok(format!(
        "{STATION_PREFIX_HEAD}{station}{STATION_PREFIX_TAIL}"
    ))
}

/// The station name inside a prefix made by [`station_prefix`].
pub fn station_name_from_prefix(prefix: &str) -> Result<&str, NameError> {
    let not_prefix = || NameError::NotAStationPrefix {
        prefix: prefix.to_owned(),
    };
    let name = prefix
        .strip_prefix(STATION_PREFIX_HEAD)
        .and_then(|rest| rest.strip_suffix(STATION_PREFIX_TAIL))
        .ok_or_else(not_prefix)?;
    validate_station_name(name)?;
    Ok(name)
}

/// The two service names that carry one stream of one sensor or segment.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct ServiceNames {
    /// The publish-subscribe service with the payloads.
    pub data: String,
    /// The event service whose notifications announce new payloads.
    pub event: String,
}

/// The names of the data and event services of `stream` for `key`, e.g.
/// `incline/v4/raw/thigh-left` and `incline/v4/raw/thigh-left/event`.
pub fn service_names(stream: Stream, key: &str) -> Result<ServiceNames, NameError> {
    validate_key(stream, key)?;
    let data = format!(
        "{NAMESPACE}/v{SERVICE_VERSION}/{}/{key}",
        stream.path_element()
    );
    let event = format!("{data}{EVENT_SUFFIX}");
    Ok(ServiceNames { data, event })
}

/// The stream and key of an incline data service name; `None` for any other
/// name (an event service, another version, a foreign service).
pub fn parse_data_service_name(name: &str) -> Option<(Stream, &str)> {
    let rest = name.strip_prefix(NAMESPACE)?.strip_prefix('/')?;
    let rest = rest
        .strip_prefix('v')?
        .strip_prefix(SERVICE_VERSION.to_string().as_str())?
        .strip_prefix('/')?;
    Stream::ALL.into_iter().find_map(|stream| {
        let key = rest
            .strip_prefix(stream.path_element())?
            .strip_prefix('/')?;
        validate_key(stream, key).ok()?;
        Some((stream, key))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Estimate, RawSample, ZeroCopySend};

    #[test]
    fn specs_match_the_payload_types() {
        // SAFETY: reading a type name has no preconditions for callers.
        #[allow(unsafe_code)]
        let (raw, est) = unsafe {
            (
                <RawSample as ZeroCopySend>::type_name(),
                <Estimate as ZeroCopySend>::type_name(),
            )
        };
        assert_eq!(RAW.type_name, raw);
        assert_eq!(ESTIMATE.type_name, est);
        assert_eq!(RAW.payload_size, core::mem::size_of::<RawSample>());
        assert_eq!(ESTIMATE.payload_size, core::mem::size_of::<Estimate>());
        assert_eq!(Stream::Raw.spec(), &RAW);
        assert_eq!(Stream::Estimate.spec(), &ESTIMATE);
        // SAFETY: as above.
        #[allow(unsafe_code)]
        let rec = unsafe { <crate::Recorded as ZeroCopySend>::type_name() };
        assert_eq!(RECORDED.type_name, rec);
        assert_eq!(
            RECORDED.payload_size,
            core::mem::size_of::<crate::Recorded>()
        );
        assert_eq!(Stream::Recorded.spec(), &RECORDED);
        // SAFETY: as above.
        #[allow(unsafe_code)]
        let res = unsafe { <crate::Resume as ZeroCopySend>::type_name() };
        assert_eq!(RESUME.type_name, res);
        assert_eq!(RESUME.payload_size, core::mem::size_of::<crate::Resume>());
        assert_eq!(Stream::Resume.spec(), &RESUME);
    }

    #[test]
    fn limits_are_consistent() {
        for stream in Stream::ALL {
            let s = stream.spec();
            assert_eq!(s.stream, stream);
            assert!(spec_is_consistent(s));
            assert!(s.data.subscriber_max_buffer_size >= s.data.history_size.max(1));
            // one notifier per publisher, one listener per subscriber
            assert!(s.event.max_notifiers >= s.data.max_publishers);
            assert!(s.event.max_listeners >= s.data.max_subscribers);
            assert!(s.event.max_nodes >= s.data.max_nodes);
            assert!(s.data.publisher_max_loaned_samples >= 1);
            assert!(s.data.subscriber_max_borrowed_samples >= 1);
            assert!(event_ids::PUBLISHER_DEAD <= s.event.event_id_max_value);
        }
    }

    #[test]
    fn service_names_follow_the_scheme() {
        let n = service_names(Stream::Raw, "thigh-left").expect("valid key");
        assert_eq!(n.data, "incline/v4/raw/thigh-left");
        assert_eq!(n.event, "incline/v4/raw/thigh-left/event");
        let n = service_names(Stream::Estimate, "Trunk_1").expect("valid key");
        assert_eq!(n.data, "incline/v4/estimate/Trunk_1");
        assert_eq!(
            parse_data_service_name(&n.data),
            Some((Stream::Estimate, "Trunk_1"))
        );
        assert_eq!(parse_data_service_name(&n.event), None);
        assert_eq!(parse_data_service_name("incline/v1/raw/a"), None);
        assert_eq!(parse_data_service_name("other/v1/raw/a"), None);
    }

    #[test]
    fn longest_names_fit_iceoryx2_limits() {
        let key = "k".repeat(MAX_KEY_LEN);
        for stream in Stream::ALL {
            let n = service_names(stream, &key).expect("valid key");
            assert!(n.event.len() <= MAX_SERVICE_NAME_LEN);
        }
        let prefix = station_prefix(&"s".repeat(MAX_STATION_NAME_LEN)).expect("valid");
        // <root>/<prefix><u128: 39 digits>.event must fit a Unix socket path
        // (107 bytes) under the default root /tmp/iceoryx2/.
        assert!("/tmp/iceoryx2/".len() + prefix.len() + 39 + ".event".len() <= 107);
    }

    #[test]
    fn bad_keys_are_refused() {
        assert_eq!(
            validate_key(Stream::Raw, ""),
            Err(NameError::Empty { what: "sensor" })
        );
        assert!(matches!(
            validate_key(Stream::Raw, "a/b"),
            Err(NameError::InvalidChar { ch: '/', .. })
        ));
        assert!(matches!(
            validate_key(Stream::Estimate, "-x"),
            Err(NameError::BadStart { what: "segment" })
        ));
        assert!(matches!(
            validate_key(Stream::Raw, &"x".repeat(MAX_KEY_LEN + 1)),
            Err(NameError::TooLong { .. })
        ));
    }

    #[test]
    fn station_prefixes_are_prefix_free() {
        let a = station_prefix("a").expect("valid");
        let ab = station_prefix("a-b").expect("valid");
        assert_eq!(a, "inc_a_");
        assert!(!ab.starts_with(&a));
        assert!(!a.starts_with(&ab));
        assert!(station_prefix("a_b").is_err());
        assert!(station_prefix("A").is_err());
        assert_eq!(station_name_from_prefix(&ab), Ok("a-b"));
        assert!(station_name_from_prefix("iox2_").is_err());
        assert!(station_name_from_prefix("inc_a_b_").is_err());
    }

    #[test]
    fn errors_read_well() {
        let e = validate_key(Stream::Raw, "a b").expect_err("space");
        assert_eq!(
            e.to_string(),
            "sensor name contains ' '; allowed are A-Z a-z 0-9 - _"
        );
    }
}
