//! The `tracing` subscriber of the station's processes: one line per event
//! on stderr, `<program>: <LEVEL> <message> key=value ...`.
//!
//! Why not a crate: the station needs nothing but events with their fields
//! on stderr (the supervisor's journal, systemd's), and `tracing` (already
//! in the tree through iceoryx2) carries the `Subscriber` trait; spans are
//! not used. incline's own events are shown from INFO up (`INCLINE_LOG` =
//! `error`, `warn`, `info`, `debug` or `trace` changes that), other crates'
//! (iceoryx2's) from ERROR up.

use std::fmt::Write as _;
use std::io::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};

use tracing::field::{Field, Visit};
use tracing::span::{Attributes, Id, Record};
use tracing::{Event, Level, Metadata, Subscriber};

/// Environment variable with the level of incline's own events.
pub const LOG_ENV: &str = "INCLINE_LOG";

struct Stderr {
    program: &'static str,
    level: Level,
    next_span: AtomicU64,
}

struct Fields {
    message: String,
    rest: String,
}

impl Visit for Fields {
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.message.push_str(value);
        } else {
            let _ = write!(self.rest, " {}={value:?}", field.name());
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.message, "{value:?}");
        } else {
            let _ = write!(self.rest, " {}={value:?}", field.name());
        }
    }
}

impl Subscriber for Stderr {
    fn enabled(&self, metadata: &Metadata<'_>) -> bool {
        let own = metadata.target().starts_with("incline");
        let level = if own { self.level } else { Level::ERROR };
        *metadata.level() <= level
    }

    fn new_span(&self, _span: &Attributes<'_>) -> Id {
        Id::from_u64(self.next_span.fetch_add(1, Ordering::Relaxed).max(1))
    }

    fn record(&self, _span: &Id, _values: &Record<'_>) {}

    fn record_follows_from(&self, _span: &Id, _follows: &Id) {}

    fn event(&self, event: &Event<'_>) {
        let mut f = Fields {
            message: String::new(),
            rest: String::new(),
        };
        event.record(&mut f);
        let line = format!(
            "{}: {} {}{}\n",
            self.program,
            event.metadata().level(),
            f.message,
            f.rest
        );
        // One write per line: lines of several processes do not interleave.
        let _ = std::io::stderr().lock().write_all(line.as_bytes());
    }

    fn enter(&self, _span: &Id) {}

    fn exit(&self, _span: &Id) {}
}

/// Installs the subscriber for this process (once; later calls, or a
/// subscriber installed by someone else, change nothing).
pub fn init(program: &'static str) {
    let level = match std::env::var(LOG_ENV).as_deref() {
        Ok("error") => Level::ERROR,
        Ok("warn") => Level::WARN,
        Ok("debug") => Level::DEBUG,
        Ok("trace") => Level::TRACE,
        _ => Level::INFO,
    };
    let _ = tracing::subscriber::set_global_default(Stderr {
        program,
        level,
        next_span: AtomicU64::new(1),
    });
}
