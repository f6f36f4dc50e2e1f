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
    /// The row's values in the order of [`CSV_HEADER`].
    pub fn values(&self) -> [f64; 14] {
        [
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
            self.r,
        ]
    }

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

/// Why a trace CSV could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadCsvError {
    /// The file could not be read.
    #[error("cannot read trace: {0}")]
    Io(#[from] io::Error),
    /// The header is not [`CSV_HEADER`].
    #[error("line 1: expected the header `{CSV_HEADER}`")]
    Header,
    /// A line does not hold 14 numbers.
    #[error("line {line}: {reason}")]
    Row {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

/// Reads a trace written by [`write_csv`] (or by any tool writing the same columns).
pub fn read_csv(text: &str) -> Result<Vec<TraceRow>, ReadCsvError> {
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some(CSV_HEADER) {
        return Err(ReadCsvError::Header);
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let mut v = [0.0; 14];
        let mut n = 0;
        for (k, field) in line.split(',').enumerate() {
            if k >= 14 {
                return Err(ReadCsvError::Row {
                    line: i + 2,
                    reason: "more than 14 columns".into(),
                });
            }
            v[k] = field.trim().parse().map_err(|_| ReadCsvError::Row {
                line: i + 2,
                reason: format!("column {} is not a number: {field:?}", k + 1),
            })?;
            n = k + 1;
        }
        if n != 14 {
            return Err(ReadCsvError::Row {
                line: i + 2,
                reason: format!("{n} columns, expected 14"),
            });
        }
        rows.push(TraceRow {
            t: v[0],
            x1: v[1],
            x2: v[2],
            w: v[3],
            w_ref: v[4],
            speed_error: v[5],
            integral: v[6],
            u1: v[7],
            u2: v[8],
            u3: v[9],
            t_m: v[10],
            t_e: v[11],
            kappa: v[12],
            r: v[13],
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_round_trips_exactly() {
        let rows: Vec<TraceRow> = (0..50)
            .map(|i| {
                let x = i as f64 * 0.1234567891;
                TraceRow {
                    t: x,
                    x1: -x,
                    x2: x.sin(),
                    w: 1e3 * x,
                    w_ref: 100.0,
                    speed_error: 1e-9 * x,
                    integral: x.exp(),
                    u1: 3.0,
                    u2: 4.0,
                    u3: x / 7.0,
                    t_m: 2.0,
                    t_e: 2.1,
                    kappa: 4.0,
                    r: x / 28.0,
                }
            })
            .collect();
        let mut buf = Vec::new();
        write_csv(&rows, &mut buf).unwrap();
        let back = read_csv(std::str::from_utf8(&buf).unwrap()).unwrap();
        assert_eq!(back, rows);
    }

    #[test]
    fn bad_lines_are_named() {
        let e = read_csv(&format!("{CSV_HEADER}\n1,2,3\n")).unwrap_err();
        assert!(e.to_string().starts_with("line 2: 3 columns"), "{e}");
        let e = read_csv(&format!("{CSV_HEADER}\n1,2,3,4,5,6,7,8,9,10,11,12,13,x\n")).unwrap_err();
        assert!(e.to_string().contains("column 14"), "{e}");
        assert!(matches!(read_csv("t,x\n"), Err(ReadCsvError::Header)));
    }
}
