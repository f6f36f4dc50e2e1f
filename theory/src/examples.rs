//! Closed loops the figures, the documentation and the tests share, so that each is written
//! once.

use crate::ClosedLoop;
use ifoc_controller::DriveSettings;
use ifoc_plant::MotorParams;

/// The paper's 1 cv motor under the default drive at `w_ref = 100` rad/s, with estimate error
/// `kappa`.
pub fn paper(kappa: f64) -> ClosedLoop {
    ClosedLoop {
        motor: MotorParams::PAPER_1CV,
        drive: DriveSettings::DEFAULT,
        w_ref: 100.0,
        kappa,
    }
}

/// The drive of the Hopf figure: the paper's motor with a low flux current (u2⁰ = 2.5 A) and a
/// stiff PI (kp = 0.4, ki = 9), whose branch has Hopf points for κ around 6–10 (see the
/// [`crate::hopf`] tests).
pub fn hopf_drive(kappa: f64) -> ClosedLoop {
    ClosedLoop {
        drive: DriveSettings {
            u2_0: 2.5,
            kp: 0.4,
            ki: 9.0,
            iq_limit: None,
        },
        ..paper(kappa)
    }
}
