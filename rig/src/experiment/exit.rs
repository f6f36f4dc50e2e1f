//! The rig's exit codes, in one place: what a CI job or a script can tell apart.
//!
//! | code | meaning |
//! |---|---|
//! | 0 | the run (or every case) passed |
//! | 1 | a check failed: an expectation did not hold, or the trace diverged (NaN or inf) |
//! | 2 | bad input: a flag, a scenario or campaign file, an output folder that cannot be used |
//! | 3 | the environment lacks something the command needs (no SocketCAN, a missing tool) |
//! | 4 | the run did not complete: interrupted, a node died without a fault scheduling it, a trace that stops before the scenario's end |

use crate::experiment::checks::RunReport;
use std::process::ExitCode;

/// Passed.
pub const PASSED: u8 = 0;
/// A check failed.
pub const FAILED: u8 = 1;
/// Bad input.
pub const BAD_INPUT: u8 = 2;
/// The environment lacks something.
pub const ENVIRONMENT: u8 = 3;
/// The run did not complete.
pub const INCOMPLETE: u8 = 4;

/// The exit code of one run's report.
pub fn of_report(r: &RunReport) -> u8 {
    if !r.validity.complete {
        INCOMPLETE
    } else if r.passed {
        PASSED
    } else {
        FAILED
    }
}

/// As an [`ExitCode`].
pub fn code(c: u8) -> ExitCode {
    ExitCode::from(c)
}
