//! A run's output folder: `report.json`, `summary.md`, `trace.csv` and plots. The same layout
//! for every mode, so a campaign can aggregate folders from any of them.

use crate::experiment::RunReport;
use crate::trace::{write_csv, TraceRow};
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The files written for one run.
#[derive(Debug, Clone)]
pub struct RunFiles {
    /// The folder.
    pub dir: PathBuf,
    /// `report.json`.
    pub report: PathBuf,
    /// `summary.md`.
    pub summary: PathBuf,
    /// `trace.csv`.
    pub trace: PathBuf,
    /// `timeseries.svg`.
    pub plot: PathBuf,
}

/// The short Markdown summary of a run.
pub fn summary_markdown(r: &RunReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# {} ({})", r.scenario.name, r.mode);
    let _ = writeln!(s);
    if !r.scenario.description.is_empty() {
        let _ = writeln!(s, "{}", r.scenario.description);
        let _ = writeln!(s);
    }
    let _ = writeln!(
        s,
        "**{}**: {} of {} expectations held.",
        if r.passed { "PASS" } else { "FAIL" },
        r.expectations.iter().filter(|e| e.pass).count(),
        r.expectations.len()
    );
    let _ = writeln!(s);
    if let Some(p) = &r.prediction {
        let _ = writeln!(
            s,
            "Predicted folds at κ = {}: jump up at {:.4} N·m, jump down at {:.4} N·m (quantization shift ≤ {:.1e} N·m).",
            p.kappa, p.load_up_nm, p.load_down_nm, p.quantization_nm
        );
    } else {
        let _ = writeln!(
            s,
            "κ = {} ≤ 3 at t = 0: no fold is predicted.",
            r.scenario.kappa.initial
        );
    }
    let _ = writeln!(s);
    let m = &r.measurements;
    if m.jumps.is_empty() {
        let _ = writeln!(s, "No jump in the trace.");
    } else {
        let _ = writeln!(
            s,
            "| jump | t (s) | T_m (N·m) | dT_m/dt (N·m/s) | iq before → after (A) |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|");
        for j in &m.jumps {
            let _ = writeln!(
                s,
                "| {:?} | {:.3} | {:.4} | {:.4} | {:.3} → {:.3} |",
                j.direction, j.t_jump, j.load_nm, j.load_rate_nm_s, j.iq_before, j.iq_after
            );
        }
        if let Some(h) = m.hysteresis_nm {
            let _ = writeln!(s);
            let _ = writeln!(s, "Measured hysteresis width: {h:.4} N·m.");
        }
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "| expectation | result | measured | predicted | accepted | detail |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    let fmt = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.4}"));
    for e in &r.expectations {
        let _ = writeln!(
            s,
            "| {:?} | {} | {} | {} | {} | {} |",
            e.kind,
            if e.pass { "pass" } else { "**FAIL**" },
            fmt(e.measured),
            fmt(e.predicted),
            e.accepted
                .map_or("–".into(), |a| format!("[{:.4}, {:.4}]", a[0], a[1])),
            e.detail
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "Max speed error after 1 s: {:.4} rad/s; max |iq|: {:.4} A; {} trace rows.",
        m.max_speed_error, m.max_iq, m.rows
    );
    s
}

/// Writes the run folder `dir` (created if missing).
pub fn write_run(dir: &Path, report: &RunReport, rows: &[TraceRow]) -> Result<RunFiles> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let files = RunFiles {
        dir: dir.to_path_buf(),
        report: dir.join("report.json"),
        summary: dir.join("summary.md"),
        trace: dir.join("trace.csv"),
        plot: dir.join("timeseries.svg"),
    };
    // The trace first: it is the raw record and must survive a failure further on.
    let f = std::fs::File::create(&files.trace)
        .with_context(|| format!("cannot write {}", files.trace.display()))?;
    let mut w = BufWriter::new(f);
    write_csv(rows, &mut w)
        .and_then(|_| w.flush())
        .with_context(|| format!("cannot write {}", files.trace.display()))?;
    std::fs::write(&files.report, serde_json::to_string_pretty(report)?)
        .with_context(|| format!("cannot write {}", files.report.display()))?;
    std::fs::write(&files.summary, summary_markdown(report))
        .with_context(|| format!("cannot write {}", files.summary.display()))?;
    // Last: a plot that cannot be drawn loses nothing already written.
    let title = format!(
        "{} ({}): κ = {}",
        report.scenario.name, report.mode, report.scenario.kappa.initial
    );
    crate::plot::run_timeseries(
        &files.plot,
        rows,
        report.prediction.as_ref(),
        &report.measurements.jumps,
        &title,
    )?;
    Ok(files)
}

/// Simulates `s` in-process, evaluates it and writes its run folder; returns the report.
pub fn run_sim(s: &crate::scenario::Scenario, decimation: u32, dir: &Path) -> Result<RunReport> {
    let mut rows =
        Vec::with_capacity((s.duration * s.rates.plant_hz / f64::from(decimation)) as usize + 2);
    let wall = std::time::Instant::now();
    let outcome =
        crate::sim::simulate(s, &crate::sim::SimOptions { decimation }, |r| rows.push(*r));
    let wall_s = wall.elapsed().as_secs_f64();
    let extra = serde_json::json!({
        "sim": outcome,
        "wall_s": wall_s,
        "realtime_factor": outcome.t_end / wall_s,
    });
    let report = crate::experiment::evaluate(s, "sim", &rows, extra);
    write_run(dir, &report, &rows)?;
    Ok(report)
}
