//! Logging: `tracing` events on standard error, for a person debugging a run — processes
//! started and stopped, real-time settings granted or refused, safe states, faults, E2E
//! anomalies, files written.
//!
//! `RUST_LOG` decides when it is set (`RUST_LOG=ifoc_rig=debug`); otherwise the command line's
//! level: `warn` by default, `-v` info, `-vv` debug, `-vvv` trace, `--quiet` errors only. The
//! rig passes its level to the processes it starts through their environment, so one `-v`
//! shows the nodes' events too.
//!
//! The real-time loops emit nothing while they run (formatting allocates and writing blocks):
//! a node logs its run's events — safe states, detections — with their times once its loop has
//! ended.

use tracing_subscriber::EnvFilter;

/// The level a command line asks for: `quiet` (errors only) or `verbose` counts of `-v`.
pub fn level(quiet: bool, verbose: u8) -> &'static str {
    match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "warn",
        (false, 1) => "info",
        (false, 2) => "debug",
        _ => "trace",
    }
}

/// Installs the subscriber: `RUST_LOG` when set (an unreadable one is said, and `level` used),
/// else `level`. With no `RUST_LOG`, sets it to `level` for the processes this one starts.
pub fn init(level: &str) {
    let filter = match std::env::var("RUST_LOG") {
        Ok(v) if !v.trim().is_empty() => match EnvFilter::try_new(&v) {
            Ok(f) => f,
            Err(e) => {
                eprintln!("RUST_LOG={v:?} does not read ({e}); logging at {level}");
                EnvFilter::new(level)
            }
        },
        _ => {
            // Before any thread exists: the children inherit it.
            std::env::set_var("RUST_LOG", level);
            EnvFilter::new(level)
        }
    };
    // A second call (a test's) keeps the first subscriber.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}
