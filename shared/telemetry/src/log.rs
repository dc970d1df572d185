//! The `tracing` subscriber of every incline process: one line per event on
//! stderr (the supervisor's terminal, systemd's journal), each naming the
//! program, its pid and, for a station child, the process the supervisor
//! runs it as.
//!
//! - **Human** (the default): `incline-worker[4242] worker/trunk: WARN
//!   message key=value ...`, the level coloured on a terminal.
//! - **JSON** (`INCLINE_LOG_FORMAT=json`, or `incline --log-format json`; the
//!   supervisor passes it to its children): one object per line for
//!   journald or Loki, `{"ts": unix s, "level", "program", "pid", "process",
//!   "target", "message", "fields": {...}}`; numbers stay numbers.
//!
//! Which events: `RUST_LOG` (tracing-subscriber's `EnvFilter` directives,
//! e.g. `debug` or `incline_worker=debug,iceoryx2=warn`); without it,
//! incline's own events from INFO up (`INCLINE_LOG` = `error`, `warn`,
//! `info`, `debug` or `trace` moves that) and other crates' (iceoryx2's)
//! from ERROR up. A `RUST_LOG` or format that does not parse is said in a
//! warning and the default is used.

use std::io::IsTerminal as _;
use std::sync::OnceLock;

use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::layer::SubscriberExt as _;
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::util::SubscriberInitExt as _;
use tracing_subscriber::EnvFilter;

/// Environment variable with `EnvFilter` directives (takes precedence).
pub const FILTER_ENV: &str = "RUST_LOG";
/// Environment variable with the level of incline's own events, when
/// `RUST_LOG` is not set.
pub const LEVEL_ENV: &str = "INCLINE_LOG";
/// Environment variable with the line format: `human` or `json`.
pub const FORMAT_ENV: &str = "INCLINE_LOG_FORMAT";
/// Environment variable the supervisor sets to the name it runs a child as
/// (`worker/trunk`): shown on each of the child's lines.
pub const PROCESS_ENV: &str = "INCLINE_PROCESS";

/// How events are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LogFormat {
    /// One readable line per event.
    #[default]
    Human,
    /// One JSON object per line.
    Json,
}

impl LogFormat {
    /// The name `FromStr` takes (`human`, `json`).
    pub fn name(self) -> &'static str {
        match self {
            LogFormat::Human => "human",
            LogFormat::Json => "json",
        }
    }
}

/// A log format name that is neither `human` nor `json`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown log format {0:?}: expected human or json")]
pub struct UnknownFormat(pub String);

impl std::str::FromStr for LogFormat {
    type Err = UnknownFormat;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "human" | "text" => Ok(LogFormat::Human),
            "json" => Ok(LogFormat::Json),
            other => Err(UnknownFormat(other.to_string())),
        }
    }
}

static FORMAT: OnceLock<LogFormat> = OnceLock::new();

/// The format this process logs in (for children it starts).
pub fn format() -> LogFormat {
    FORMAT.get().copied().unwrap_or_default()
}

/// Installs the subscriber for this process, the format from
/// [`FORMAT_ENV`] (once; later calls, or a subscriber installed by someone
/// else, change nothing).
pub fn init(program: &'static str) {
    init_with(program, None);
}

/// As [`init`], with the format given (a command-line flag) rather than
/// taken from the environment.
pub fn init_with(program: &'static str, format: Option<LogFormat>) {
    let mut problems = Vec::new();
    let format = format.unwrap_or_else(|| match std::env::var(FORMAT_ENV) {
        Ok(v) if !v.trim().is_empty() => v.parse().unwrap_or_else(|e: UnknownFormat| {
            problems.push(format!("{FORMAT_ENV}: {e}; writing human lines"));
            LogFormat::Human
        }),
        _ => LogFormat::Human,
    });
    let filter = match std::env::var(FILTER_ENV) {
        Ok(v) if !v.trim().is_empty() => EnvFilter::try_new(&v).unwrap_or_else(|e| {
            problems.push(format!(
                "{FILTER_ENV}={v:?} ignored ({e}): the default levels apply"
            ));
            default_filter()
        }),
        _ => default_filter(),
    };
    let who = Who {
        program,
        pid: std::process::id(),
        process: std::env::var(PROCESS_ENV).ok().filter(|p| !p.is_empty()),
    };
    let layer = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .event_format(Lines {
            who,
            form: match format {
                LogFormat::Human => Form::Human {
                    colour: std::io::stderr().is_terminal(),
                },
                LogFormat::Json => Form::Json,
            },
        });
    if tracing_subscriber::registry()
        .with(filter)
        .with(layer)
        .try_init()
        .is_ok()
    {
        let _ = FORMAT.set(format);
        for p in problems {
            tracing::warn!("{p}");
        }
    }
}

/// incline's events from INFO (or [`LEVEL_ENV`]), everything else from ERROR.
fn default_filter() -> EnvFilter {
    let level = match std::env::var(LEVEL_ENV).as_deref() {
        Ok(l @ ("error" | "warn" | "info" | "debug" | "trace")) => l.to_string(),
        _ => "info".to_string(),
    };
    // Targets are module paths: `incline` covers incline_process::worker,
    // incline_ipc::stream, the incline binary.
    EnvFilter::new(format!("error,incline={level}"))
}

/// Who writes the line.
struct Who {
    program: &'static str,
    pid: u32,
    process: Option<String>,
}

/// One line per event, in the process's format.
struct Lines {
    who: Who,
    form: Form,
}

enum Form {
    Human { colour: bool },
    Json,
}

impl<S, N> FormatEvent<S, N> for Lines
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        w: Writer<'_>,
        event: &Event<'_>,
    ) -> std::fmt::Result {
        match self.form {
            Form::Human { colour } => self.human(ctx, w, event, colour),
            Form::Json => self.json(w, event),
        }
    }
}

impl Lines {
    fn human<S, N>(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut w: Writer<'_>,
        event: &Event<'_>,
        colour: bool,
    ) -> std::fmt::Result
    where
        S: Subscriber + for<'a> LookupSpan<'a>,
        N: for<'a> FormatFields<'a> + 'static,
    {
        write!(w, "{}[{}]", self.who.program, self.who.pid)?;
        if let Some(p) = &self.who.process {
            write!(w, " {p}")?;
        }
        let level = *event.metadata().level();
        if colour {
            let code = match level {
                Level::ERROR => "31",
                Level::WARN => "33",
                Level::INFO => "32",
                Level::DEBUG => "34",
                Level::TRACE => "35",
            };
            write!(w, ": \x1b[{code}m{level}\x1b[0m ")?;
        } else {
            write!(w, ": {level} ")?;
        }
        ctx.field_format().format_fields(w.by_ref(), event)?;
        writeln!(w)
    }

    fn json(&self, mut w: Writer<'_>, event: &Event<'_>) -> std::fmt::Result {
        let mut f = JsonFields::default();
        event.record(&mut f);
        let ts = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| (d.as_micros() as f64) / 1e6)
            .unwrap_or(0.0);
        let line = serde_json::json!({
            "ts": ts,
            "level": event.metadata().level().as_str(),
            "program": self.who.program,
            "pid": self.who.pid,
            "process": self.who.process,
            "target": event.metadata().target(),
            "message": f.message.unwrap_or_default(),
            "fields": f.fields,
        });
        let mut s = line.to_string();
        s.push('\n');
        w.write_str(&s)
    }
}

/// An event's fields as JSON values.
#[derive(Default)]
struct JsonFields {
    message: Option<String>,
    fields: serde_json::Map<String, serde_json::Value>,
}

impl JsonFields {
    fn put(&mut self, field: &Field, v: serde_json::Value) {
        if field.name() == "message" {
            self.message = Some(match v {
                serde_json::Value::String(s) => s,
                other => other.to_string(),
            });
        } else {
            self.fields.insert(field.name().to_string(), v);
        }
    }
}

impl Visit for JsonFields {
    fn record_f64(&mut self, field: &Field, value: f64) {
        // NaN and infinities are not JSON numbers: their text.
        let v = serde_json::Number::from_f64(value)
            .map(serde_json::Value::Number)
            .unwrap_or_else(|| serde_json::Value::String(value.to_string()));
        self.put(field, v);
    }

    fn record_i64(&mut self, field: &Field, value: i64) {
        self.put(field, value.into());
    }

    fn record_u64(&mut self, field: &Field, value: u64) {
        self.put(field, value.into());
    }

    fn record_bool(&mut self, field: &Field, value: bool) {
        self.put(field, value.into());
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        self.put(field, value.into());
    }

    fn record_error(&mut self, field: &Field, value: &(dyn std::error::Error + 'static)) {
        self.put(field, value.to_string().into());
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        self.put(field, format!("{value:?}").into());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_parse_by_name_and_refuse_others() {
        assert_eq!("json".parse::<LogFormat>(), Ok(LogFormat::Json));
        assert_eq!(" human ".parse::<LogFormat>(), Ok(LogFormat::Human));
        assert_eq!(
            "yaml".parse::<LogFormat>(),
            Err(UnknownFormat("yaml".into()))
        );
        for f in [LogFormat::Human, LogFormat::Json] {
            assert_eq!(f.name().parse::<LogFormat>(), Ok(f));
        }
    }
}
