//! A run's output folder: `report.json`, `summary.md`, `report.html`, `trace.csv` and plots. The same layout
//! for every mode, so a campaign can aggregate folders from any of them.

use crate::experiment::checks::RunReport;
use crate::experiment::trace::{TraceRow, TraceWriter};
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Files a folder may hold for the rig to replace it: what a run or a campaign writes. A folder
/// holding anything else is not the rig's, and is never replaced.
const RIG_FILES: &[&str] = &[
    MARKER,
    "report.json",
    "report.html",
    "summary.md",
    "trace.csv",
    "timeseries.svg",
    "bus.log",
    "telemetry.mcap",
    "iceoryx2-run",
    "campaign.json",
    "junit.xml",
    "cases",
    "results.jsonl",
    "plant.json",
    "controller.json",
    "gateway.json",
    "bus-controller.log",
];

/// The empty file that marks a folder as written by the rig.
pub const MARKER: &str = ".ifoc-rig";

/// A results folder written aside and moved into place whole: until [`Staging::commit`], the
/// files go to a hidden sibling (`.NAME.partial-PID`), so an interruption, a crash or a full
/// disk leaves the previous results untouched and never mixes old and new. `commit` swaps the
/// two atomically (`renameat2(RENAME_EXCHANGE)`) and then removes the old one.
///
/// Dropped without `commit` (an error on the way), the partial folder is removed; a crash of
/// the whole process leaves it behind under its hidden name, for a look at what was recorded.
#[derive(Debug)]
pub struct Staging {
    final_dir: PathBuf,
    dir: PathBuf,
    done: bool,
}

impl Staging {
    /// Starts writing the folder `final_dir` aside. Refuses a `final_dir` that exists and is not
    /// a folder the rig wrote (it would be replaced).
    pub fn new(final_dir: &Path) -> Result<Staging> {
        let name = final_dir
            .file_name()
            .filter(|n| *n != "." && *n != "..")
            .with_context(|| {
                format!(
                    "{}: the output folder needs a name of its own (not `.`, `..` or `/`)",
                    final_dir.display()
                )
            })?
            .to_string_lossy()
            .into_owned();
        check_replaceable(final_dir)?;
        let parent = match final_dir.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
        warn_stale_partials(&parent, &name);
        let dir = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if dir.exists() {
            std::fs::remove_dir_all(&dir)
                .with_context(|| format!("cannot remove {}", dir.display()))?;
        }
        std::fs::create_dir(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        std::fs::write(dir.join(MARKER), b"")
            .with_context(|| format!("cannot write in {}", dir.display()))?;
        Ok(Staging {
            final_dir: final_dir.to_path_buf(),
            dir,
            done: false,
        })
    }

    /// Where the files go until the commit.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Where the folder ends up.
    pub fn final_path(&self) -> &Path {
        &self.final_dir
    }

    /// Moves the folder into place, replacing the previous one at once.
    pub fn commit(mut self) -> Result<PathBuf> {
        sync_dir(&self.dir)?;
        if self.final_dir.exists() {
            check_replaceable(&self.final_dir)?;
            let exchanged = nix::fcntl::renameat2(
                nix::fcntl::AT_FDCWD,
                &self.dir,
                nix::fcntl::AT_FDCWD,
                &self.final_dir,
                nix::fcntl::RenameFlags::RENAME_EXCHANGE,
            );
            let old = match exchanged {
                // `dir` now holds the previous results.
                Ok(()) => self.dir.clone(),
                // A file system without the exchange (9p, some network ones): the previous
                // folder is moved aside first, so for a moment there is none in place, never a
                // mixed one.
                Err(nix::errno::Errno::EINVAL | nix::errno::Errno::ENOSYS) => {
                    let aside = self.dir.with_extension("previous");
                    std::fs::rename(&self.final_dir, &aside).with_context(|| {
                        format!("cannot move {} aside", self.final_dir.display())
                    })?;
                    std::fs::rename(&self.dir, &self.final_dir).with_context(|| {
                        format!(
                            "cannot move {} into place at {} (the previous results are in {})",
                            self.dir.display(),
                            self.final_dir.display(),
                            aside.display()
                        )
                    })?;
                    aside
                }
                Err(e) => {
                    return Err(e).with_context(|| {
                        format!(
                            "cannot move {} into place at {}",
                            self.dir.display(),
                            self.final_dir.display()
                        )
                    })
                }
            };
            std::fs::remove_dir_all(&old)
                .with_context(|| format!("cannot remove the previous results {}", old.display()))?;
        } else {
            std::fs::rename(&self.dir, &self.final_dir).with_context(|| {
                format!(
                    "cannot move {} into place at {}",
                    self.dir.display(),
                    self.final_dir.display()
                )
            })?;
        }
        self.done = true;
        Ok(self.final_dir.clone())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Says which partial folders of `name` in `parent` belong to processes that are gone: what an
/// interrupted or crashed run left (kept for a look at what it recorded; never read as results).
fn warn_stale_partials(parent: &Path, name: &str) {
    let prefix = format!(".{name}.partial-");
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for e in entries.flatten() {
        let file = e.file_name();
        let Some(pid) = file
            .to_str()
            .and_then(|f| f.strip_prefix(&prefix))
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            eprintln!(
                "rig: {} holds the partial results of a run that did not finish (process {pid} is gone); they are not results: look at them or remove the folder",
                parent.join(&file).display()
            );
        }
    }
}

fn sync_dir(dir: &Path) -> Result<()> {
    // Files are flushed by their writers; the folder's entries are made durable here.
    let f = std::fs::File::open(dir).with_context(|| format!("cannot open {}", dir.display()))?;
    f.sync_all()
        .with_context(|| format!("cannot sync {}", dir.display()))
}

/// A folder the rig may replace: missing, empty, or holding only what the rig writes.
fn check_replaceable(dir: &Path) -> Result<()> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => {
            anyhow::bail!("{}: exists and is not a folder", dir.display())
        }
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", dir.display())),
    };
    for e in entries {
        let e = e.with_context(|| format!("cannot read {}", dir.display()))?;
        let name = e.file_name();
        if !RIG_FILES.iter().any(|f| name == *f) {
            anyhow::bail!(
                "{}: exists and holds {:?}, which the rig did not write; refusing to replace it (choose another --out)",
                dir.display(),
                name
            );
        }
    }
    Ok(())
}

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
    if let Some(why) = r.invalid_reason() {
        let _ = writeln!(s, "**The run is not valid**: {why}.");
        let _ = writeln!(s);
    }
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

/// A trace written row by row to `trace.csv` as a run goes (nothing held in memory). The first
/// write error is kept and returned by [`TraceFile::finish`]; rows after it are not written.
#[derive(Debug)]
pub struct TraceFile {
    path: PathBuf,
    w: TraceWriter<std::fs::File>,
    err: Option<std::io::Error>,
}

impl TraceFile {
    /// Creates `path` and writes the header.
    pub fn create(path: &Path) -> Result<TraceFile> {
        let f = std::fs::File::create(path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let w = TraceWriter::with_capacity(1 << 16, f)
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(TraceFile {
            path: path.to_path_buf(),
            w,
            err: None,
        })
    }

    /// Leaves the cells of the columns in `mask` empty ([`TraceWriter::unmeasured`]).
    pub fn unmeasured(self, mask: u16) -> Self {
        TraceFile {
            w: self.w.unmeasured(mask),
            ..self
        }
    }

    /// Appends a row.
    pub fn push(&mut self, r: &TraceRow) {
        if self.err.is_none() {
            self.err = self.w.push(r).err();
        }
    }

    /// Flushes the file to disk; the first error of the whole trace, if any.
    pub fn finish(mut self) -> Result<()> {
        let r = match self.err.take() {
            Some(e) => Err(e),
            None => self.w.flush().and_then(|_| self.w.get_ref().sync_all()),
        };
        r.with_context(|| format!("cannot write {}", self.path.display()))
    }
}

/// A bounded selection of a trace's rows for its time-series plot, taken as the rows arrive:
/// the time span is cut into [`PlotEnvelope::BUCKETS`] buckets, and each keeps, for every
/// plotted quantity, the row where it is smallest and the row where it is largest (plus the
/// first and last rows of the trace). The plot decimates the same way (the extremes of each
/// run of samples), so the picture is the one the whole trace gives, in memory independent of
/// the run's length.
#[derive(Debug, Clone)]
pub struct PlotEnvelope {
    t0: f64,
    t1: f64,
    buckets: Vec<[Option<(f64, TraceRow)>; 2 * PLOTTED.len()]>,
    first: Option<TraceRow>,
    last: Option<TraceRow>,
}

/// The quantities the time-series plot draws.
const PLOTTED: [fn(&TraceRow) -> f64; 6] = [
    |r| r.w,
    |r| r.w_ref,
    |r| r.u3,
    |r| r.u2,
    |r| r.t_m,
    |r| r.t_e,
];

impl PlotEnvelope {
    /// Buckets over the run.
    pub const BUCKETS: usize = 2000;

    /// For a trace from `t0` to `t1` (s); rows outside go to the first or last bucket.
    pub fn new(t0: f64, t1: f64) -> Self {
        PlotEnvelope {
            t0,
            t1: if t1 > t0 { t1 } else { t0 + 1.0 },
            buckets: vec![[None; 2 * PLOTTED.len()]; Self::BUCKETS],
            first: None,
            last: None,
        }
    }

    /// Takes the next row.
    pub fn push(&mut self, r: &TraceRow) {
        if self.first.is_none() {
            self.first = Some(*r);
        }
        self.last = Some(*r);
        let x = (r.t - self.t0) / (self.t1 - self.t0) * Self::BUCKETS as f64;
        let i = if x.is_finite() {
            (x.max(0.0) as usize).min(Self::BUCKETS - 1)
        } else {
            Self::BUCKETS - 1
        };
        let b = &mut self.buckets[i];
        for (k, f) in PLOTTED.iter().enumerate() {
            let v = f(r);
            if !v.is_finite() {
                continue;
            }
            if b[2 * k].is_none_or(|(m, _)| v < m) {
                b[2 * k] = Some((v, *r));
            }
            if b[2 * k + 1].is_none_or(|(m, _)| v > m) {
                b[2 * k + 1] = Some((v, *r));
            }
        }
    }

    /// The kept rows in time order, each once.
    pub fn rows(&self) -> Vec<TraceRow> {
        let mut out: Vec<TraceRow> = self.first.into_iter().collect();
        for b in &self.buckets {
            let mut rows: Vec<TraceRow> = b.iter().flatten().map(|(_, r)| *r).collect();
            rows.sort_by(|a, b| a.t.total_cmp(&b.t));
            out.extend(rows);
        }
        out.extend(self.last);
        out.sort_by(|a, b| a.t.total_cmp(&b.t));
        out.dedup_by(|a, b| a == b);
        out
    }
}

/// Writes `report.json`, `summary.md`, the time-series plot of `plot_rows` and `report.html`
/// (the page, with the plot inline) into `dir`; the trace is written already. A plot that
/// cannot be drawn is reported and loses nothing else.
pub fn write_report(dir: &Path, report: &RunReport, plot_rows: &[TraceRow]) -> Result<RunFiles> {
    let files = RunFiles {
        dir: dir.to_path_buf(),
        report: dir.join("report.json"),
        summary: dir.join("summary.md"),
        trace: dir.join("trace.csv"),
        plot: dir.join("timeseries.svg"),
    };
    let title = format!(
        "{} ({}): κ = {}",
        report.scenario.name, report.mode, report.scenario.kappa.initial
    );
    let mut summary = summary_markdown(report);
    if let Err(e) = crate::cli::plot::run_timeseries(
        &files.plot,
        plot_rows,
        report.prediction.as_ref(),
        &report.measurements.jumps,
        &title,
    ) {
        eprintln!("rig: no time-series plot: {e}");
        let _ = writeln!(summary, "\nNo time-series plot: {e}.");
    }
    std::fs::write(&files.report, serde_json::to_string_pretty(report)?)
        .with_context(|| format!("cannot write {}", files.report.display()))?;
    std::fs::write(&files.summary, summary)
        .with_context(|| format!("cannot write {}", files.summary.display()))?;
    // Last: the page links to the folder's files that exist.
    crate::cli::html::write_run_page(dir, report)?;
    tracing::info!(
        report = %files.report.display(),
        summary = %files.summary.display(),
        plot = %files.plot.display(),
        passed = report.passed,
        complete = report.validity.complete,
        "run folder written"
    );
    Ok(files)
}

/// Writes the run folder `dir` (created if missing) from a trace held whole.
pub fn write_run(dir: &Path, report: &RunReport, rows: &[TraceRow]) -> Result<RunFiles> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    // The trace first: it is the raw record.
    let names: Vec<&str> = report
        .validity
        .unmeasured
        .iter()
        .map(String::as_str)
        .collect();
    let mut trace = TraceFile::create(&dir.join("trace.csv"))?
        .unmeasured(crate::experiment::trace::column_mask(&names).0);
    for r in rows {
        trace.push(r);
    }
    trace.finish()?;
    write_report(dir, report, rows)
}

/// The process's peak resident memory so far (bytes), if the kernel says.
///
/// Linux's `VmHWM` (`/proc/self/status`): the high-water mark of this program's memory since it
/// started. `getrusage`'s `ru_maxrss`, the fallback elsewhere, keeps across `exec` the peak of
/// the process that forked it: a rig started by a 300 MB test harness or orchestrator would
/// report 300 MB.
pub fn peak_rss_bytes() -> Option<u64> {
    if let Some(kib) = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| vm_hwm_kib(&s))
    {
        return Some(kib * 1024);
    }
    use nix::sys::resource::{getrusage, UsageWho};
    // Linux reports ru_maxrss in KiB.
    getrusage(UsageWho::RUSAGE_SELF)
        .ok()
        .and_then(|u| u64::try_from(u.max_rss()).ok())
        .map(|kib| kib * 1024)
}

/// The `VmHWM:` line of a `/proc/<pid>/status` text, in KiB.
fn vm_hwm_kib(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().strip_suffix("kB"))
        .and_then(|v| v.trim().parse().ok())
}

/// What only an in-process run has, beside the checks every run gets: the report's `extra`.
#[derive(Debug, Clone, serde::Serialize, schemars::JsonSchema)]
pub struct SimFigures {
    /// The engine's counts, events and bus figures.
    pub sim: crate::experiment::sim::SimOutcome,
    /// Wall time of the simulation (s).
    pub wall_s: f64,
    /// Simulated seconds per wall second.
    pub realtime_factor: f64,
    /// The process's peak resident memory (bytes), if the kernel says.
    pub peak_rss_bytes: Option<u64>,
    /// The run identity every frame of the run is protected under (for `rig can … --run-id`).
    pub run_id: u32,
    /// The clock of the run's files (simulated time: epoch 0, one second per second).
    pub time_base: crate::experiment::trace::TimeBase,
    /// What `telemetry.mcap` and `bus.log` hold; none when the run wrote no recording (a
    /// campaign case that keeps only its report).
    pub recording: Option<crate::realtime::telemetry::SimRecorded>,
}

/// Simulates `s` in-process, streaming its trace to `trace.csv` and through the evaluator (memory
/// flat with the run's length), and writes its run folder `dir` (aside, then moved into place
/// whole); returns the report.
pub fn run_sim(
    s: &crate::experiment::scenario::Scenario,
    decimation: u32,
    dir: &Path,
) -> Result<RunReport> {
    let staging = Staging::new(dir)?;
    let mut trace = TraceFile::create(&staging.path().join("trace.csv"))?;
    let mut eval = crate::experiment::checks::Evaluator::new(s);
    let mut envelope = PlotEnvelope::new(0.0, s.duration);
    let run_id = crate::experiment::nodes::resolve(s).plant.config.run;
    let mut recording =
        crate::realtime::telemetry::SimRecording::create(staging.path(), &run_id.to_string())?;
    let time_base = recording.time_base();
    let wall = std::time::Instant::now();
    let outcome = crate::experiment::sim::simulate_observed(
        s,
        &crate::experiment::sim::SimOptions { decimation },
        |r| {
            trace.push(r);
            eval.push(r);
            envelope.push(r);
        },
        &mut recording,
    );
    let wall_s = wall.elapsed().as_secs_f64();
    trace.finish()?;
    let recorded = recording.finish()?;
    let realtime_factor = outcome.t_end / wall_s;
    let extra = serde_json::to_value(SimFigures {
        sim: outcome.clone(),
        wall_s,
        realtime_factor,
        peak_rss_bytes: peak_rss_bytes(),
        run_id,
        time_base,
        recording: Some(recorded),
    })?;
    for ev in &outcome.events {
        if ev.what.contains("safe") || ev.what.contains("timeout") || ev.what.contains("babbling") {
            tracing::warn!(t = ev.t, "{}", ev.what);
        } else {
            tracing::info!(t = ev.t, "{}", ev.what);
        }
    }
    eval.sim_events(&outcome.events);
    let report = eval.finish(crate::experiment::checks::RunMode::Sim, extra);
    write_report(staging.path(), &report, &envelope.rows())?;
    staging.commit()?;
    Ok(report)
}

/// Runs `s` on the bus ([`crate::realtime::supervise::run_and_evaluate`]: the node processes,
/// the gateway when the scenario needs one, the recorder) and writes its run folder `dir` the
/// same way: aside, then moved into place whole, an interrupted run's too (marked incomplete),
/// so that a crash of the rig leaves the previous results as they were.
pub fn run_bus(
    s: &crate::experiment::scenario::Scenario,
    opts: &crate::realtime::supervise::RunOptions,
) -> Result<RunReport> {
    let staging = Staging::new(&opts.out)?;
    let (report, rows) = crate::realtime::supervise::run_and_evaluate(s, opts, staging.path())?;
    write_run(staging.path(), &report, &rows)?;
    staging.commit()?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peak_is_read_from_vm_hwm() {
        let status = "Name:\trig\nVmPeak:\t  20000 kB\nVmHWM:\t    9876 kB\nVmRSS:\t 9000 kB\n";
        assert_eq!(vm_hwm_kib(status), Some(9876));
        assert_eq!(vm_hwm_kib("Name:\trig\n"), None);
        // The reading of this process is there (the campaign tests check it is the program's
        // own when a large process starts the rig).
        assert!(peak_rss_bytes().is_some_and(|b| b > 0));
    }
}
