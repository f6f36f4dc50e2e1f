//! Traces: one fixed-size row per recorded instant, the same in every mode of the rig, and
//! their CSV form (the `csv` crate; each value in the shortest form that reads back to the same
//! `f64`, non-finite ones as `NaN`, `inf` and `-inf`).

use serde::{Deserialize, Serialize};
use std::io::{self, Write};

/// One recorded instant of a run. SI units. The fields are in the order of the CSV columns
/// ([`CSV_HEADER`]): the CSV is written and read by position.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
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
}

/// The number of columns of a trace.
const COLUMNS: usize = 14;

/// The one clock of a run's files, in every mode. The trace's `t_s`, every telemetry sample's
/// `t` and the MCAP messages' publish time are run time t: simulated seconds from the rig's
/// `Start`. The bus logs' stamps and the MCAP messages' log time are the same instants on the
/// bus's clock, `epoch + t · wall_per_sim_s`: for a run on a bus, the UNIX time (CLOCK_REALTIME,
/// which the kernel stamps received frames with) of the rig's `Start` and the wall seconds per
/// simulated second (1 / `--time-scale`); for an in-process run, simulated time itself (epoch 0,
/// one second per second), so that its files are the same for the same scenario. Foxglove,
/// PlotJuggler and `rig can decode` line the MCAP and the bus log up by these stamps; the report
/// says which base a run used (`extra.time_base`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct TimeBase {
    /// UNIX time of t = 0 (ns); 0 for simulated time.
    pub epoch_unix_ns: u64,
    /// Wall seconds per simulated second.
    pub wall_per_sim_s: f64,
}

impl TimeBase {
    /// The in-process engine's: simulated time as the stamps.
    pub const SIMULATED: TimeBase = TimeBase {
        epoch_unix_ns: 0,
        wall_per_sim_s: 1.0,
    };

    /// The stamp (ns on the bus's clock) of run time `t` (s); negative and non-finite times as
    /// the epoch.
    pub fn stamp_ns(&self, t: f64) -> u64 {
        let d = t * self.wall_per_sim_s * 1e9;
        let d = if d.is_finite() && d > 0.0 {
            d.round() as u64
        } else {
            0
        };
        self.epoch_unix_ns.saturating_add(d)
    }
}

/// The position of the column named `name` (its CSV name) in a row's [`TraceRow::values`].
pub fn column(name: &str) -> Option<usize> {
    CSV_HEADER.split(',').position(|c| c == name)
}

/// The columns named, as a mask over the positions (bit i: column i); the names not columns.
pub fn column_mask<'n>(names: &[&'n str]) -> (u16, Vec<&'n str>) {
    let mut mask = 0u16;
    let mut unknown = Vec::new();
    for n in names {
        match column(n) {
            Some(i) => mask |= 1 << i,
            None => unknown.push(*n),
        }
    }
    (mask, unknown)
}

/// A trace written as CSV row by row: the header when created, then one line per
/// [`TraceWriter::push`], through a buffer of its own (nothing else is held).
#[derive(Debug)]
pub struct TraceWriter<W: Write> {
    csv: csv::Writer<W>,
    /// Columns the run did not measure: their cells are left empty.
    unmeasured: u16,
}

impl<W: Write> TraceWriter<W> {
    /// Writes the header into a buffer of `capacity` bytes in front of `w`.
    pub fn with_capacity(capacity: usize, w: W) -> io::Result<Self> {
        let mut csv = csv::WriterBuilder::new()
            // The header's names are the columns', not the fields'.
            .has_headers(false)
            .buffer_capacity(capacity)
            .from_writer(w);
        csv.write_record(CSV_HEADER.split(',')).map_err(into_io)?;
        Ok(TraceWriter { csv, unmeasured: 0 })
    }

    /// Leaves the cells of the columns in `mask` ([`column_mask`]) empty: quantities the run
    /// did not measure (a real device's rotor fluxes), which a reader takes as missing, never
    /// as a number.
    pub fn unmeasured(mut self, mask: u16) -> Self {
        self.unmeasured = mask;
        self
    }

    /// Writes the header (the default buffer in front of `w`).
    pub fn new(w: W) -> io::Result<Self> {
        Self::with_capacity(8 << 10, w)
    }

    /// Appends a row.
    pub fn push(&mut self, r: &TraceRow) -> io::Result<()> {
        if self.unmeasured == 0 {
            return self.csv.serialize(r).map_err(into_io);
        }
        let mut cells: [String; COLUMNS] = Default::default();
        for (i, v) in r.values().iter().enumerate() {
            if self.unmeasured & (1 << i) == 0 {
                // Debug: the shortest form that reads back to the same f64 (NaN, inf, -inf).
                cells[i] = format!("{v:?}");
            }
        }
        self.csv.write_record(&cells).map_err(into_io)
    }

    /// The writer underneath (what it has been handed so far, short of the buffer).
    pub fn get_ref(&self) -> &W {
        self.csv.get_ref()
    }

    /// Hands the buffer to the writer underneath and flushes it.
    pub fn flush(&mut self) -> io::Result<()> {
        self.csv.flush()
    }

    /// Flushes and returns the writer underneath.
    pub fn finish(self) -> io::Result<W> {
        self.csv.into_inner().map_err(|e| e.into_error())
    }
}

/// The I/O error inside a CSV error (the only kind writing numbers can meet).
fn into_io(e: csv::Error) -> io::Error {
    match e.into_kind() {
        csv::ErrorKind::Io(e) => e,
        other => io::Error::other(format!("{other:?}")),
    }
}

/// Writes a whole trace as CSV with a header line, and flushes `w`.
pub fn write_csv(rows: &[TraceRow], w: &mut impl Write) -> io::Result<()> {
    let mut t = TraceWriter::new(w)?;
    for r in rows {
        t.push(r)?;
    }
    t.finish()?.flush()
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

/// Reads a trace written by [`write_csv`] (or by any tool writing the same columns). Fields
/// are trimmed; blank lines are skipped.
pub fn read_csv(text: &str) -> Result<Vec<TraceRow>, ReadCsvError> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header_ok = rdr
        .headers()
        .is_ok_and(|h| h.iter().eq(CSV_HEADER.split(',')));
    if !header_ok {
        return Err(ReadCsvError::Header);
    }
    let mut rows = Vec::new();
    let mut record = csv::StringRecord::new();
    loop {
        let more = rdr.read_record(&mut record).map_err(|e| {
            let line = e.position().map_or(0, |p| p.line() as usize);
            match e.into_kind() {
                csv::ErrorKind::Io(e) => ReadCsvError::Io(e),
                kind => ReadCsvError::Row {
                    line,
                    reason: format!("{kind:?}"),
                },
            }
        })?;
        if !more {
            break;
        }
        // A line of blanks: one empty field once trimmed.
        if record.len() == 1 && record[0].is_empty() {
            continue;
        }
        let line = record.position().map_or(0, |p| p.line() as usize);
        let row = |reason: String| ReadCsvError::Row { line, reason };
        // An empty cell is a quantity the run did not measure: missing, read as NaN.
        if record.iter().any(str::is_empty) && record.len() == COLUMNS {
            record = record
                .iter()
                .map(|c| if c.is_empty() { "NaN" } else { c })
                .collect();
        }
        match record.len() {
            COLUMNS => {}
            n if n > COLUMNS => return Err(row(format!("more than {COLUMNS} columns"))),
            n => return Err(row(format!("{n} columns, expected {COLUMNS}"))),
        }
        let r: TraceRow = record.deserialize(None).map_err(|e| {
            let k = match e.kind() {
                csv::ErrorKind::Deserialize { err, .. } => err.field().map(|f| f as usize),
                _ => None,
            };
            match k {
                Some(k) => row(format!(
                    "column {} is not a number: {:?}",
                    k + 1,
                    record.get(k).unwrap_or_default()
                )),
                None => row(e.to_string()),
            }
        })?;
        rows.push(r);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unmeasured_columns_are_empty_cells_that_read_back_as_missing() {
        let (mask, unknown) = column_mask(&["x1_wb", "t_e_nm", "nope"]);
        assert_eq!(unknown, ["nope"]);
        let row = TraceRow {
            t: 0.5,
            x1: 7.0,
            w: 1e-7,
            t_e: 3.0,
            kappa: 4.0,
            ..Default::default()
        };
        let mut w = TraceWriter::new(Vec::new()).unwrap().unmeasured(mask);
        w.push(&row).unwrap();
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let line = text.lines().nth(1).unwrap();
        assert_eq!(line, "0.5,,0.0,1e-7,0.0,0.0,0.0,0.0,0.0,0.0,0.0,,4.0,0.0");
        let back = read_csv(&text).unwrap();
        assert!(back[0].x1.is_nan() && back[0].t_e.is_nan());
        assert_eq!((back[0].t, back[0].w, back[0].kappa), (0.5, 1e-7, 4.0));
    }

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

    #[test]
    fn the_header_and_non_finite_values_read_back() {
        let row = TraceRow {
            t: 0.5,
            w: f64::NAN,
            t_e: f64::INFINITY,
            t_m: f64::NEG_INFINITY,
            kappa: 4.0,
            speed_error: 5e-324,
            integral: 1e300,
            ..TraceRow::default()
        };
        let mut buf = Vec::new();
        write_csv(&[row], &mut buf).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(CSV_HEADER));
        let fields: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!((fields[3], fields[10], fields[11]), ("NaN", "-inf", "inf"));
        let back = read_csv(&text).unwrap();
        assert!(back[0].w.is_nan());
        let (mut a, mut b) = (row, back[0]);
        (a.w, b.w) = (0.0, 0.0);
        assert_eq!(a, b);
    }

    #[test]
    fn blank_lines_and_spaces_are_skipped_and_lines_counted() {
        let line = "1, 2,3,4,5,6,7,8,9,10,11,12,13,14 ";
        let rows = read_csv(&format!("{CSV_HEADER}\n\n{line}\n   \n{line}\n")).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[1].x1, rows[1].r), (2.0, 14.0));
        let e = read_csv(&format!("{CSV_HEADER}\n\n{line}\n{line},15\n")).unwrap_err();
        assert_eq!(e.to_string(), "line 4: more than 14 columns");
    }
}
