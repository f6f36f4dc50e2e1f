//! Traces: one fixed-size row per recorded instant, the same in every mode of the rig, and
//! their CSV form.

use serde::Serialize;
use std::io::{self, Write};

/// One recorded instant of a run. SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TraceRow {
    /// Simulated time (s).
    pub t: f64,
    /// q-axis rotor flux x1 (Wb).
    pub x1: f64,
    /// d-axis rotor flux x2 (Wb).
    pub x2: f64,
    /// Rotor speed w (rad/s).
    pub w: f64,
    /// Speed reference w_ref (rad/s).
    pub w_ref: f64,
    /// Speed error w_ref − w as the controller last saw it (rad/s).
    pub speed_error: f64,
    /// PI integral state ∫(w_ref − w) dt (rad).
    pub integral: f64,
    /// Slip frequency applied by the plant (rad/s).
    pub u1: f64,
    /// d-axis current applied by the plant (A).
    pub u2: f64,
    /// q-axis current applied by the plant (A).
    pub u3: f64,
    /// Load torque T_m (N·m).
    pub t_m: f64,
    /// Electrical torque T_e (N·m).
    pub t_e: f64,
    /// Degree of tuning κ the controller runs with.
    pub kappa: f64,
    /// r = u3 / u2⁰ with the drive's flux current (0 when the plant is in its safe state).
    pub r: f64,
}

/// Column names of the CSV, in order.
pub const CSV_HEADER: &str =
    "t_s,x1_wb,x2_wb,w_rad_s,w_ref_rad_s,speed_error_rad_s,integral_rad,u1_rad_s,u2_a,u3_a,t_m_nm,t_e_nm,kappa,r";

impl TraceRow {
    /// Writes the row as one CSV line (shortest round-trip representation of each value).
    pub fn write_csv(&self, w: &mut impl Write) -> io::Result<()> {
        writeln!(
            w,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            self.t,
            self.x1,
            self.x2,
            self.w,
            self.w_ref,
            self.speed_error,
            self.integral,
            self.u1,
            self.u2,
            self.u3,
            self.t_m,
            self.t_e,
            self.kappa,
            self.r
        )
    }
}

/// Writes a whole trace as CSV with a header line.
pub fn write_csv(rows: &[TraceRow], w: &mut impl Write) -> io::Result<()> {
    writeln!(w, "{CSV_HEADER}")?;
    for r in rows {
        r.write_csv(w)?;
    }
    Ok(())
}
