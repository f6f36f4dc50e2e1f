//! The rig's exit codes, in one place: what a CI job or a script can tell apart.
//!
//! | code | meaning |
//! |---|---|
//! | 0 | the run (or every case) passed |
//! | 1 | a check failed: an expectation did not hold, or the trace diverged (NaN or inf) |
//! | 2 | bad input: a flag, a scenario or campaign file, an output folder that cannot be used |
//! | 3 | the environment lacks something the command needs: no SocketCAN, no such interface, the bus in use by another run ([`of_error`]) |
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

/// The exit code of a check that passed or failed (a benchmark's floor, a decoded log's frames,
/// a sweep's extrapolation).
pub fn of_check(passed: bool) -> u8 {
    if passed {
        PASSED
    } else {
        FAILED
    }
}

/// The exit code of a campaign: interrupted before every case ran, or every case passed.
pub fn of_campaign(interrupted: bool, all_passed: bool) -> u8 {
    if interrupted {
        INCOMPLETE
    } else {
        of_check(all_passed)
    }
}

/// The exit code of a command that failed with `e`: what the environment lacks (a kernel
/// without CAN, an interface that does not exist, a bus another run is using) anywhere in its
/// chain of causes, or else bad input.
pub fn of_error(e: &anyhow::Error) -> u8 {
    use crate::experiment::bus::{BusBusy, TransportError};
    let missing = e.chain().any(|c| {
        c.is::<BusBusy>()
            || c.is::<crate::experiment::device::DeviceSilent>()
            || matches!(
                c.downcast_ref::<TransportError>(),
                Some(TransportError::NoCanSupport(_) | TransportError::NoSuchInterface { .. })
            )
    });
    if missing {
        ENVIRONMENT
    } else {
        BAD_INPUT
    }
}

/// As an [`ExitCode`].
pub fn code(c: u8) -> ExitCode {
    ExitCode::from(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::bus::{BusBusy, TransportError};

    #[test]
    fn errors_map_to_the_environment_or_bad_input_through_their_causes() {
        let busy = anyhow::Error::new(BusBusy {
            bus: "vcan0".into(),
            total: 3,
            seen: "PlantStatus 3".into(),
            window_ms: 300,
        });
        assert_eq!(of_error(&busy), ENVIRONMENT);
        let no_iface = anyhow::Error::new(TransportError::NoSuchInterface {
            iface: "can7".into(),
        })
        .context("cannot open the plant's bus");
        assert_eq!(of_error(&no_iface), ENVIRONMENT);
        assert_eq!(
            of_error(&anyhow::anyhow!("scenario.toml:3:1: unknown key")),
            BAD_INPUT
        );
        assert_eq!(of_campaign(true, true), INCOMPLETE);
        assert_eq!(of_campaign(false, true), PASSED);
        assert_eq!(of_campaign(false, false), FAILED);
        assert_eq!((of_check(true), of_check(false)), (PASSED, FAILED));
    }
}
