//! The command lines of the station's processes: each role's typed
//! arguments (`AcquireArgs` in incline-acquire, `WorkerArgs` in
//! incline-worker, `PublisherArgs` in incline-publisher) are embeddable
//! [`clap::Args`] that also serialise, so the supervisor builds them as
//! structs and passes [`to_argv`] of them: a renamed field or flag is a
//! compile error or a failed round-trip test ([`check_round_trip`]), never a
//! process that will not start.
//!
//! The same processes run as standalone binaries (`incline-acquire`, ...)
//! and as hidden subcommands of the `incline` binary (`incline acquire
//! ...`). Each role's `run` goes through [`run_process`]: the process's log
//! subscriber first, then the role's main, then its exit code
//! ([`crate::EXIT_OK`], [`crate::EXIT_CONFIG`] or [`crate::EXIT_RUNTIME`]),
//! the fatal error also written where the supervisor asked
//! ([`FATAL_FILE_ENV`]). Argument errors exit with [`crate::EXIT_CONFIG`] too
//! ([`parse_or_exit`]), so the supervisor does not restart a process whose
//! command line is wrong.

use crate::exit_code;

/// Why [`to_argv`] cannot write a command line.
#[derive(Debug, thiserror::Error)]
pub enum ArgvError {
    /// The arguments did not serialise (a path that is not UTF-8).
    #[error("arguments: {0}")]
    Serialise(#[from] serde_json::Error),
    /// A field that is no argument of the command (a programming error,
    /// caught by the round-trip tests).
    #[error("field {0:?} is not an argument")]
    NotAnArgument(String),
    /// A value with no command-line text (a nested object).
    #[error("field {0:?}: no command-line form for {1}")]
    Unwritable(String, String),
}

/// The command line that parses back to `args`: the supervisor builds the
/// typed arguments of a station process (`AcquireArgs`, `WorkerArgs`,
/// `PublisherArgs`) and passes this, so a renamed field or flag is a
/// compile error or a failed round-trip test, not a process that will not
/// start. Names come from clap itself (each field's long flag); values are
/// the fields' serde forms: text and numbers as they are, a pair as
/// `A=B`, a list as the flag repeated, a `bool` flag present when true,
/// `None` absent.
pub fn to_argv<T: clap::Args + serde::Serialize>(
    args: &T,
) -> Result<Vec<std::ffi::OsString>, ArgvError> {
    let cmd = T::augment_args(clap::Command::new("argv"));
    let serde_json::Value::Object(fields) = serde_json::to_value(args)? else {
        return Err(ArgvError::Unwritable(String::new(), "a non-struct".into()));
    };
    let text = |field: &str, v: &serde_json::Value| -> Result<String, ArgvError> {
        match v {
            serde_json::Value::String(s) => Ok(s.clone()),
            serde_json::Value::Number(n) => Ok(n.to_string()),
            serde_json::Value::Bool(b) => Ok(b.to_string()),
            // `SEGMENT=SENSOR` and the like.
            serde_json::Value::Array(parts) => Ok(parts
                .iter()
                .map(|p| match p {
                    serde_json::Value::String(s) => Ok(s.clone()),
                    serde_json::Value::Number(n) => Ok(n.to_string()),
                    other => Err(ArgvError::Unwritable(field.into(), other.to_string())),
                })
                .collect::<Result<Vec<_>, _>>()?
                .join("=")),
            other => Err(ArgvError::Unwritable(field.into(), other.to_string())),
        }
    };
    let mut out = Vec::new();
    for (field, value) in &fields {
        let arg = cmd
            .get_arguments()
            .find(|a| a.get_id().as_str() == field.as_str())
            .ok_or_else(|| ArgvError::NotAnArgument(field.clone()))?;
        let long = format!(
            "--{}",
            arg.get_long()
                .ok_or_else(|| ArgvError::NotAnArgument(field.clone()))?
        );
        // `--flag=value`, one word: a value that starts with `-` (a name,
        // a device id, TOML text) is never taken for a flag.
        match (arg.get_action(), value) {
            (_, serde_json::Value::Null) => {}
            (clap::ArgAction::SetTrue, serde_json::Value::Bool(b)) => {
                if *b {
                    out.push(long.into());
                }
            }
            (clap::ArgAction::Append, serde_json::Value::Array(items)) => {
                for item in items {
                    out.push(format!("{long}={}", text(field, item)?).into());
                }
            }
            (_, v) => out.push(format!("{long}={}", text(field, v)?).into()),
        }
    }
    Ok(out)
}

/// Parses the process's command line as `P`; on an argument error prints it
/// and exits with [`crate::EXIT_CONFIG`] (`--help` / `--version` exit 0).
pub fn parse_or_exit<P: clap::Parser>() -> P {
    match P::try_parse() {
        Ok(p) => p,
        Err(e) => {
            let _ = e.print();
            std::process::exit(if e.use_stderr() {
                crate::EXIT_CONFIG
            } else {
                crate::EXIT_OK
            });
        }
    }
}

/// Environment variable naming the file a station process writes its fatal
/// error to (one line, `{error:#}`) before it exits non-zero: set by the
/// supervisor, which shows the child's own cause instead of a bare exit
/// code.
pub const FATAL_FILE_ENV: &str = "INCLINE_FATAL_FILE";

/// The exit code of a `run_*`, after printing the error and, when the
/// supervisor asked for it ([`FATAL_FILE_ENV`]), writing it to its file.
pub fn finish(result: anyhow::Result<()>) -> i32 {
    let code = exit_code(&result);
    if let Err(e) = &result {
        if let Some(path) = std::env::var_os(FATAL_FILE_ENV).filter(|p| !p.is_empty()) {
            // Best effort: the error is on stderr already.
            let _ = std::fs::write(&path, format!("{e:#}\n"));
        }
    }
    code
}

/// Runs one station process: installs its log subscriber (`bin`, the
/// binary's name, tags every event), logs its arguments at debug level,
/// runs `main` and returns the exit code ([`finish`]).
pub fn run_process<A: std::fmt::Debug>(
    bin: &'static str,
    args: A,
    main: impl FnOnce(A) -> anyhow::Result<()>,
) -> i32 {
    incline_telemetry::log::init(bin);
    tracing::debug!(args = ?args, "starting");
    finish(main(args))
}

/// Parses `argv` as `A`, writes it back with [`to_argv`] and parses that:
/// `Err` says how the two differ (or what did not parse). Each role's tests
/// run it over its command lines.
pub fn check_round_trip<A>(argv: &[&str]) -> Result<(), String>
where
    A: clap::Args + clap::FromArgMatches + serde::Serialize + PartialEq + std::fmt::Debug,
{
    let parse = |words: Vec<std::ffi::OsString>| -> Result<A, String> {
        let cmd = A::augment_args(clap::Command::new("x").no_binary_name(true));
        let m = cmd.try_get_matches_from(words).map_err(|e| e.to_string())?;
        A::from_arg_matches(&m).map_err(|e| e.to_string())
    };
    let first = parse(argv.iter().map(Into::into).collect())
        .map_err(|e| format!("{argv:?} does not parse: {e}"))?;
    let back = to_argv(&first).map_err(|e| e.to_string())?;
    let second = parse(back.clone()).map_err(|e| format!("{back:?} does not parse: {e}"))?;
    if first == second {
        Ok(())
    } else {
        Err(format!(
            "{argv:?} came back as {back:?}: {first:?} != {second:?}"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_trip_that_changes_a_value_is_caught() {
        // A field serialised differently from how it parses: the check says so.
        #[derive(Debug, PartialEq, clap::Args)]
        struct Odd {
            #[arg(long)]
            n: u32,
        }
        impl serde::Serialize for Odd {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                use serde::ser::SerializeStruct;
                let mut st = s.serialize_struct("Odd", 1)?;
                st.serialize_field("n", &(self.n + 1))?;
                st.end()
            }
        }
        #[derive(Debug, PartialEq, clap::Args, serde::Serialize)]
        struct Even {
            #[arg(long)]
            n: u32,
            #[arg(long)]
            on: bool,
        }
        assert!(check_round_trip::<Even>(&["--n", "3", "--on"]).is_ok());
        assert!(check_round_trip::<Even>(&["--n", "x"]).is_err());
        assert!(check_round_trip::<Odd>(&["--n", "3"]).is_err());
    }
    #[test]
    fn a_field_that_is_no_argument_is_refused() {
        #[derive(serde::Serialize, clap::Args)]
        struct Two {
            #[arg(long)]
            a: u32,
        }
        #[derive(serde::Serialize)]
        struct Other {
            b: u32,
        }
        // A struct whose fields clap does not know: said, not dropped.
        struct Wrong(Other);
        impl serde::Serialize for Wrong {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                self.0.serialize(s)
            }
        }
        impl clap::FromArgMatches for Wrong {
            fn from_arg_matches(_: &clap::ArgMatches) -> Result<Self, clap::Error> {
                Ok(Wrong(Other { b: 0 }))
            }
            fn update_from_arg_matches(&mut self, _: &clap::ArgMatches) -> Result<(), clap::Error> {
                Ok(())
            }
        }
        impl clap::Args for Wrong {
            fn augment_args(c: clap::Command) -> clap::Command {
                Two::augment_args(c)
            }
            fn augment_args_for_update(c: clap::Command) -> clap::Command {
                Two::augment_args(c)
            }
        }
        assert!(to_argv(&Two { a: 1 }).is_ok());
        assert!(matches!(
            to_argv(&Wrong(Other { b: 1 })),
            Err(ArgvError::NotAnArgument(f)) if f == "b"
        ));
    }
}
