//! `incline fixture BEHAVIOUR` (hidden): a process that misbehaves the way
//! station processes can, for the supervisor's tests ([`crate::supervisor::run_specs`]):
//! it beats through the real heartbeat (`incline_ipc::heartbeat`) and
//! writes its error where the supervisor reads it, so the policy is tested
//! on what it sees from a real child.

use std::time::{Duration, Instant};

/// What the fixture does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Behaviour {
    /// Beats until SIGTERM, then exits 0.
    Run,
    /// Beats for `--after` seconds, then exits with code 3.
    Crash,
    /// Beats for `--after` seconds, then stops beating (alive, silent, deaf
    /// to SIGTERM): hung.
    Hang,
    /// Beats and ignores SIGTERM; only SIGKILL ends it.
    IgnoreTerm,
    /// Writes a configuration error to its error file and exits 1 before
    /// its first beat.
    ConfigError,
}

/// Runs the fixture; returns its exit code.
pub fn run(behaviour: Behaviour, after_s: f64) -> i32 {
    // SIGTERM sets a flag; who does not look at it ignores it.
    incline_ipc::install_termination_handler();
    let after = Duration::try_from_secs_f64(after_s.max(0.0)).unwrap_or(Duration::ZERO);
    let start = Instant::now();
    tracing::info!(behaviour = ?behaviour, after_s, "fixture started");
    match behaviour {
        Behaviour::ConfigError => {
            if let Some(path) = std::env::var_os(incline_process::FATAL_FILE_ENV) {
                let _ = std::fs::write(path, "fixture: `example.key` = 0: must be > 0");
            }
            tracing::error!("fixture: `example.key` = 0: must be > 0");
            incline_process::EXIT_CONFIG
        }
        Behaviour::Run | Behaviour::IgnoreTerm => loop {
            incline_ipc::heartbeat::beat();
            if behaviour == Behaviour::Run && incline_ipc::termination_requested() {
                tracing::info!("fixture stopped");
                return 0;
            }
            std::thread::sleep(Duration::from_millis(50));
        },
        Behaviour::Crash | Behaviour::Hang => {
            while start.elapsed() < after {
                incline_ipc::heartbeat::beat();
                std::thread::sleep(Duration::from_millis(50));
            }
            if behaviour == Behaviour::Crash {
                tracing::error!("fixture crashing");
                return 3;
            }
            tracing::warn!("fixture hanging");
            loop {
                std::thread::sleep(Duration::from_secs(1));
            }
        }
    }
}
