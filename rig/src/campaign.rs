//! Campaigns: a grid or a list of variations of one base scenario, run in parallel, summarised
//! in a table, `campaign.json` and JUnit XML.
//!
//! ```toml
//! name = "kappa_u2_rate"
//! base = "../scenarios/fig4_kappa4_ramp.toml"   # relative to this file
//!
//! [grid]                 # every combination (the Cartesian product)
//! kappa = [3.5, 4.0, 5.0]
//! u2_0 = [3.5, 4.0, 4.5]        # A
//! load_rate = [0.05, 0.1]       # N·m/s: every load ramp of the base runs at this rate
//!
//! [[case]]               # and/or explicit cases
//! name = "tuned"
//! kappa = 1.0
//! ```
//!
//! Keys a grid axis or a case may set: `kappa`, `u2_0`, `kp`, `ki`, `speed_ref`, `load_rate`,
//! `c1` … `c5`, each within its range of [`crate::domain::TABLE`] (`load_rate` is `ramp_rate`
//! there). Every case keeps the base's expectations; its predictions are recomputed for its
//! own parameters.
//!
//! The case count is known before any case is made: a campaign of more than
//! [`crate::domain::DEFAULT_MAX_CASES`] cases is refused unless `--max-cases` allows it. Grid
//! values repeated on one axis and two cases of one name are errors at their file:line:column.
//! Each case writes its folder `cases/<folder>` as it finishes: the name where it is a safe
//! folder name of at most 96 characters, otherwise the name made safe, shortened, and followed
//! by the CRC-32 of the full name, so two names never share a folder (a collision is refused).
//! Only a compact summary per case stays in memory for `campaign.json`, `summary.md` and
//! `junit.xml`, written at the end. A stop request (Ctrl-C, SIGTERM) lets the running cases
//! finish, starts no new one, and the three files list the cases that did not run.

use crate::domain;
use crate::experiment::{ExpectOutcome, RunReport};
use crate::scenario::{ExpectKind, Profile, Scenario, ScenarioError};
use crate::sim::{simulate, SimOptions};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use toml::Spanned;

/// Parameters a case may override, in the order they appear in case names.
pub const KEYS: [&str; 11] = [
    "kappa",
    "u2_0",
    "kp",
    "ki",
    "speed_ref",
    "load_rate",
    "c1",
    "c2",
    "c3",
    "c4",
    "c5",
];

/// Longest case folder name taken as it is (longer names are shortened and hashed).
pub const MAX_FOLDER_CHARS: usize = 96;

/// Grid axes as read: every value with its place in the file.
type RawGrid = BTreeMap<String, Spanned<Vec<Spanned<f64>>>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCampaign {
    name: Option<String>,
    base: Spanned<String>,
    #[serde(default)]
    grid: Option<Spanned<RawGrid>>,
    #[serde(default)]
    case: Vec<Spanned<RawCase>>,
}

#[derive(Deserialize)]
struct RawCase {
    name: Option<String>,
    #[serde(flatten)]
    values: BTreeMap<String, f64>,
}

/// One variation of the base scenario.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Case {
    /// Position in the campaign (grid points first, then the explicit cases).
    pub index: usize,
    /// Unique name (`kappa=4,u2_0=3.5` for grid points).
    pub name: String,
    /// Its folder under `cases/`: unique, and a plain file name (see [`folder_name`]).
    pub folder: String,
    /// Overrides, by key.
    pub values: BTreeMap<String, f64>,
}

/// A validated campaign. Grid points are made on demand ([`Campaign::case`]), so a large grid
/// costs no memory until it runs.
#[derive(Debug, Clone)]
pub struct Campaign {
    /// Its name.
    pub name: String,
    /// The base scenario.
    pub base: Scenario,
    /// Where the base came from.
    pub base_path: PathBuf,
    /// Grid axes, by key, in key order.
    axes: Vec<(String, Vec<f64>)>,
    /// Number of grid points.
    grid_len: usize,
    /// The explicit cases, after the grid.
    explicit: Vec<Case>,
}

fn err(
    path: &Path,
    src: &str,
    span: std::ops::Range<usize>,
    msg: impl Into<String>,
) -> ScenarioError {
    let before = &src[..span.start.min(src.len())];
    ScenarioError {
        file: path.to_path_buf(),
        line: before.matches('\n').count() + 1,
        column: before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1,
        message: msg.into(),
    }
}

/// The range of [`domain::TABLE`] a case key is checked against.
fn range_of(key: &str) -> &str {
    match key {
        "load_rate" => "ramp_rate",
        k => k,
    }
}

fn check_value(key: &str, v: f64) -> Result<(), String> {
    if !KEYS.contains(&key) {
        return Err(format!(
            "unknown parameter `{key}`; expected one of {KEYS:?}"
        ));
    }
    domain::range(range_of(key))
        .check(v)
        .map(|_| ())
        .map_err(|m| format!("{key} {m}"))
}

impl Campaign {
    /// Reads a campaign file and its base scenario, refusing more than
    /// [`domain::DEFAULT_MAX_CASES`] cases.
    pub fn from_file(path: &Path) -> Result<Campaign, ScenarioError> {
        Self::from_file_limited(path, domain::DEFAULT_MAX_CASES)
    }

    /// Reads a campaign file and its base scenario, refusing more than `max_cases` cases.
    pub fn from_file_limited(path: &Path, max_cases: u64) -> Result<Campaign, ScenarioError> {
        let src = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            file: path.to_path_buf(),
            line: 0,
            column: 0,
            message: format!("cannot read: {e}"),
        })?;
        Self::from_str_limited(&src, path, max_cases, |base_path| {
            base_path.exists().then(|| Scenario::from_file(base_path))
        })
    }

    /// Parses and validates campaign text, refusing more than [`domain::DEFAULT_MAX_CASES`]
    /// cases; `path` is used in messages, for the default name and to resolve the base.
    /// `load_base` reads the base scenario at the resolved path, `None` if it does not exist.
    pub fn from_str_at(
        src: &str,
        path: &Path,
        load_base: impl FnOnce(&Path) -> Option<Result<Scenario, ScenarioError>>,
    ) -> Result<Campaign, ScenarioError> {
        Self::from_str_limited(src, path, domain::DEFAULT_MAX_CASES, load_base)
    }

    /// [`Campaign::from_str_at`] with a case limit of `max_cases`.
    pub fn from_str_limited(
        src: &str,
        path: &Path,
        max_cases: u64,
        load_base: impl FnOnce(&Path) -> Option<Result<Scenario, ScenarioError>>,
    ) -> Result<Campaign, ScenarioError> {
        let raw: RawCampaign = toml::from_str(src)
            .map_err(|e| err(path, src, e.span().unwrap_or(0..0), e.message().trim()))?;
        let at = |span: std::ops::Range<usize>, m: String| err(path, src, span, m);
        let base_path = path
            .parent()
            .unwrap_or(Path::new("."))
            .join(raw.base.get_ref());
        let Some(base) = load_base(&base_path) else {
            return Err(at(
                raw.base.span(),
                format!("base scenario {} does not exist", base_path.display()),
            ));
        };
        let base = base?;
        let mut axes = Vec::new();
        let mut grid_len: u64 = 0;
        if let Some(grid) = &raw.grid {
            grid_len = 1;
            for (k, vs) in grid.get_ref() {
                if vs.get_ref().is_empty() {
                    return Err(at(vs.span(), format!("grid axis `{k}` is empty")));
                }
                let mut values: Vec<f64> = Vec::with_capacity(vs.get_ref().len());
                for v in vs.get_ref() {
                    let x = *v.get_ref();
                    check_value(k, x).map_err(|m| at(v.span(), format!("grid: {m}")))?;
                    if values.contains(&x) {
                        return Err(at(
                            v.span(),
                            format!(
                                "grid: axis `{k}` lists {x} twice (two cases would be the same)"
                            ),
                        ));
                    }
                    values.push(x);
                }
                grid_len = grid_len.saturating_mul(values.len() as u64);
                axes.push((k.clone(), values));
            }
        }
        let total = grid_len.saturating_add(raw.case.len() as u64);
        if total > max_cases {
            let sizes: Vec<String> = axes
                .iter()
                .map(|(k, v)| format!("{k} {}", v.len()))
                .collect();
            let span = raw.grid.as_ref().map_or(0..0, |g| g.span());
            return Err(at(
                span,
                format!(
                    "the campaign has {} cases (grid {} = {} points, {} explicit), more than the limit of {max_cases}; pass --max-cases to allow more",
                    if total == u64::MAX { "more than 1.8e19".into() } else { total.to_string() },
                    if sizes.is_empty() { "none".into() } else { sizes.join(" × ") },
                    grid_len,
                    raw.case.len()
                ),
            ));
        }
        let grid_len = grid_len as usize;
        let mut c = Campaign {
            name: raw.name.clone().unwrap_or_else(|| {
                path.file_stem()
                    .map_or("campaign".into(), |s| s.to_string_lossy().into_owned())
            }),
            base,
            base_path,
            axes,
            grid_len,
            explicit: Vec::new(),
        };
        // Names and folders must be unique; each case must fit the domain's limits between
        // fields (run length, normalised load) once applied to the base.
        let mut names: HashMap<String, usize> = HashMap::with_capacity(grid_len + raw.case.len());
        let mut folders: HashMap<String, usize> = HashMap::with_capacity(grid_len + raw.case.len());
        let grid_span = raw.grid.as_ref().map_or(0..0, |g| g.span());
        for i in 0..grid_len {
            let case = c.grid_case(i);
            check_case(&c.base, &case).map_err(|m| at(grid_span.clone(), format!("grid: {m}")))?;
            names.insert(case.name, i);
            folders.insert(case.folder, i);
        }
        for (j, rc) in raw.case.iter().enumerate() {
            let span = rc.span();
            let rc = rc.get_ref();
            for (k, &v) in &rc.values {
                check_value(k, v).map_err(|m| at(span.clone(), format!("case: {m}")))?;
            }
            let name = rc.name.clone().unwrap_or_else(|| case_name(&rc.values));
            if name.is_empty() {
                return Err(at(span, "case: `name` is empty".into()));
            }
            if name.chars().any(char::is_control) {
                return Err(at(
                    span,
                    format!("case: name {name:?} holds a control character"),
                ));
            }
            let index = grid_len + j;
            let case = Case {
                index,
                folder: folder_name(&name),
                name,
                values: rc.values.clone(),
            };
            if let Some(&other) = names.get(&case.name) {
                return Err(at(
                    span,
                    format!(
                        "two cases are named {:?} (this one and case {other}{})",
                        case.name,
                        if other < grid_len {
                            ", a grid point"
                        } else {
                            ""
                        }
                    ),
                ));
            }
            if let Some(&other) = folders.get(&case.folder) {
                return Err(at(
                    span,
                    format!(
                        "case {:?} would share the folder cases/{} with case {other}; rename one",
                        case.name, case.folder
                    ),
                ));
            }
            check_case(&c.base, &case).map_err(|m| at(span.clone(), format!("case: {m}")))?;
            names.insert(case.name.clone(), index);
            folders.insert(case.folder.clone(), index);
            c.explicit.push(case);
        }
        if c.is_empty() {
            return Err(at(
                0..0,
                "the campaign has no case: add a [grid] or [[case]]".into(),
            ));
        }
        Ok(c)
    }

    /// Number of cases.
    pub fn len(&self) -> usize {
        self.grid_len + self.explicit.len()
    }

    /// Whether there is no case (never for a campaign read from a file).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Case `i` (`i < len()`): grid points first, in mixed-radix order of the axes (the first
    /// axis varies fastest), then the explicit cases.
    pub fn case(&self, i: usize) -> Case {
        if i < self.grid_len {
            self.grid_case(i)
        } else {
            self.explicit[i - self.grid_len].clone()
        }
    }

    /// Every case, in order, made one at a time.
    pub fn cases(&self) -> impl Iterator<Item = Case> + '_ {
        (0..self.len()).map(|i| self.case(i))
    }

    fn grid_case(&self, index: usize) -> Case {
        let mut values = BTreeMap::new();
        let mut i = index;
        for (k, vs) in &self.axes {
            values.insert(k.clone(), vs[i % vs.len()]);
            i /= vs.len();
        }
        let name = case_name(&values);
        Case {
            index,
            folder: folder_name(&name),
            name,
            values,
        }
    }
}

/// The limits between fields for one case on the base: the run's plant steps and the
/// normalised load over the load and speed-reference ranges.
fn check_case(base: &Scenario, case: &Case) -> Result<(), String> {
    let s = apply(base, case);
    domain::plant_steps(s.duration, s.rates.plant_hz)
        .map_err(|m| format!("case {:?} runs {} s: {m}", case.name, s.duration))?;
    let (l_lo, l_hi) = s.load.range();
    let (w_lo, w_hi) = s.speed_ref.range();
    for (t_m, w_ref) in [(l_lo, w_lo), (l_lo, w_hi), (l_hi, w_lo), (l_hi, w_hi)] {
        let cl = crate::theory::ClosedLoop {
            motor: s.motor,
            drive: s.drive,
            w_ref,
            kappa: 1.0,
        };
        domain::check_r_star(&cl, t_m).map_err(|m| format!("case {:?}: {m}", case.name))?;
    }
    Ok(())
}

fn case_name(values: &BTreeMap<String, f64>) -> String {
    let mut parts: Vec<String> = Vec::new();
    for k in KEYS {
        if let Some(v) = values.get(k) {
            parts.push(format!("{k}={v}"));
        }
    }
    if parts.is_empty() {
        "base".into()
    } else {
        parts.join(",")
    }
}

/// The folder of the case `name` under `cases/`: `name` itself if it is made of
/// `[A-Za-z0-9=.,_-]`, does not start with a dot and has at most [`MAX_FOLDER_CHARS`]
/// characters; otherwise every other character becomes `_`, a leading dot `_`, the result is
/// cut to [`MAX_FOLDER_CHARS`] and `-` and the CRC-32 of `name` (8 hex digits) are appended.
/// So `.`, `..`, `a/b` and very long names all give a plain folder name, and a changed name
/// never equals an unchanged one of the same text.
pub fn folder_name(name: &str) -> String {
    let safe = |c: char| c.is_ascii_alphanumeric() || "=.,_-".contains(c);
    let unchanged = !name.is_empty()
        && !name.starts_with('.')
        && name.chars().all(safe)
        && name.len() <= MAX_FOLDER_CHARS;
    if unchanged {
        return name.to_string();
    }
    let mut s: String = name
        .chars()
        .map(|c| if safe(c) { c } else { '_' })
        .take(MAX_FOLDER_CHARS)
        .collect();
    if s.starts_with('.') {
        s.replace_range(..1, "_");
    }
    format!("{s}-{:08x}", crc32fast::hash(name.as_bytes()))
}

/// The base scenario with a case's overrides applied.
pub fn apply(base: &Scenario, case: &Case) -> Scenario {
    let mut s = base.clone();
    s.name = format!("{}[{}]", base.name, case.name);
    for (k, &v) in &case.values {
        match k.as_str() {
            "kappa" => s.kappa = Profile::constant(v),
            "speed_ref" => s.speed_ref = Profile::constant(v),
            "u2_0" => s.drive.u2_0 = v,
            "kp" => s.drive.kp = v,
            "ki" => s.drive.ki = v,
            "c1" => s.motor.c1 = v,
            "c2" => s.motor.c2 = v,
            "c3" => s.motor.c3 = v,
            "c4" => s.motor.c4 = v,
            "c5" => s.motor.c5 = v,
            _ => {}
        }
    }
    if let Some(&rate) = case.values.get("load_rate") {
        s = crate::sweep::at_rate(&s, rate);
    }
    s
}

/// One expectation's outcome, as a campaign keeps it.
#[derive(Debug, Clone, Serialize)]
pub struct ExpectSummary {
    /// The check.
    pub kind: ExpectKind,
    /// Whether it held.
    pub pass: bool,
    /// What was compared.
    pub detail: String,
}

/// One case's outcome, as a campaign keeps it in memory: its full report is in its folder.
#[derive(Debug, Clone, Serialize)]
pub struct CaseSummary {
    /// The case.
    pub case: Case,
    /// Valid (complete, every trace value finite) and every expectation held.
    pub passed: bool,
    /// Why the run is not valid, if it is not.
    pub invalid: Option<String>,
    /// Predicted upper fold load (N·m), for κ > 3.
    pub load_up_nm: Option<f64>,
    /// Number of jumps found.
    pub jumps: usize,
    /// Load of the first jump (N·m).
    pub first_jump_nm: Option<f64>,
    /// Every expectation.
    pub expectations: Vec<ExpectSummary>,
    /// Wall time of the simulation, evaluation and writing (s).
    pub wall_s: f64,
}

impl CaseSummary {
    /// The summary of a case's report.
    pub fn of(case: Case, r: &RunReport, wall_s: f64) -> Self {
        CaseSummary {
            case,
            passed: r.passed,
            invalid: r.invalid_reason(),
            load_up_nm: r.prediction.map(|p| p.load_up_nm),
            jumps: r.measurements.jumps.len(),
            first_jump_nm: r.measurements.jumps.first().map(|j| j.load_nm),
            expectations: r
                .expectations
                .iter()
                .map(|e: &ExpectOutcome| ExpectSummary {
                    kind: e.kind,
                    pass: e.pass,
                    detail: e.detail.clone(),
                })
                .collect(),
            wall_s,
        }
    }
}

/// The whole campaign's outcome: `campaign.json`.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignReport {
    /// Campaign name.
    pub name: String,
    /// Base scenario file.
    pub base: PathBuf,
    /// Number of cases in the campaign.
    pub cases: usize,
    /// Cases that ran to the end.
    pub run: usize,
    /// Cases that are valid and whose expectations all held.
    pub passed: usize,
    /// The campaign was stopped (Ctrl-C, SIGTERM) before every case ran.
    pub interrupted: bool,
    /// Names of the cases that did not run, in campaign order.
    pub not_run: Vec<String>,
    /// Wall time of the whole campaign (s).
    pub wall_s: f64,
    /// Cases run per wall second.
    pub cases_per_s: f64,
    /// Per case that ran, in campaign order.
    pub results: Vec<CaseSummary>,
}

impl CampaignReport {
    /// Every case ran and passed.
    pub fn all_passed(&self) -> bool {
        !self.interrupted && self.passed == self.cases
    }
}

/// Runs one case in-process.
pub fn run_case(base: &Scenario, case: &Case, decimation: u32) -> RunReport {
    let s = apply(base, case);
    // Streamed through the evaluator: a case holds no trace in memory.
    let mut eval = crate::experiment::Evaluator::new(&s);
    let outcome = simulate(&s, &SimOptions { decimation }, |r| eval.push(r));
    eval.finish("sim", serde_json::json!({ "sim": outcome }))
}

/// Writes a case's folder: its `report.json` and `summary.md`.
pub fn write_case(cases_dir: &Path, case: &Case, r: &RunReport) -> anyhow::Result<()> {
    use anyhow::Context;
    let d = cases_dir.join(&case.folder);
    std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
    std::fs::write(d.join("report.json"), serde_json::to_string_pretty(r)?)
        .with_context(|| format!("cannot write {}", d.display()))?;
    std::fs::write(d.join("summary.md"), crate::output::summary_markdown(r))
        .with_context(|| format!("cannot write {}", d.display()))?;
    Ok(())
}

/// Runs the cases on `threads` threads, writing each case's folder under `out/cases` as it
/// finishes and keeping only its [`CaseSummary`]; calls `tick` after each case. Once `stop` is
/// set, no new case starts: the report is marked interrupted and lists the cases not run.
pub fn run(
    c: &Campaign,
    threads: usize,
    decimation: u32,
    out: &Path,
    stop: &AtomicBool,
    tick: impl Fn() + Sync,
) -> anyhow::Result<CampaignReport> {
    let t = std::time::Instant::now();
    let cases_dir = out.join("cases");
    let slots = crate::parallel::map_indexed_until(c.len(), threads, stop, tick, |i| {
        let t = std::time::Instant::now();
        let case = c.case(i);
        let report = run_case(&c.base, &case, decimation);
        write_case(&cases_dir, &case, &report)?;
        Ok::<_, anyhow::Error>(CaseSummary::of(case, &report, t.elapsed().as_secs_f64()))
    });
    let wall_s = t.elapsed().as_secs_f64();
    let mut results = Vec::new();
    let mut not_run = Vec::new();
    for (i, slot) in slots.into_iter().enumerate() {
        match slot {
            Some(r) => results.push(r?),
            None => not_run.push(c.case(i).name),
        }
    }
    Ok(CampaignReport {
        name: c.name.clone(),
        base: c.base_path.clone(),
        cases: c.len(),
        run: results.len(),
        passed: results.iter().filter(|r| r.passed).count(),
        interrupted: !not_run.is_empty(),
        not_run,
        wall_s,
        cases_per_s: results.len() as f64 / wall_s.max(1e-9),
        results,
    })
}

fn junit_time(s: f64) -> std::time::Duration {
    std::time::Duration::try_from_secs_f64(s).unwrap_or_default()
}

/// JUnit XML: one test suite per campaign; per case a `validity` test case (the run covered
/// its duration with finite values) and one per expectation; a case that did not run is one
/// test case in error.
pub fn junit_xml(r: &CampaignReport) -> String {
    junit_report(r).to_string().unwrap_or_default()
}

fn junit_report(r: &CampaignReport) -> quick_junit::Report {
    use quick_junit::{NonSuccessKind, Report, TestCase, TestCaseStatus, TestSuite};
    let mut suite = TestSuite::new(r.name.clone());
    for cr in &r.results {
        let classname = format!("{}.{}", r.name, cr.case.name);
        let status = match &cr.invalid {
            None => TestCaseStatus::success(),
            Some(why) => {
                let mut s = TestCaseStatus::non_success(NonSuccessKind::Failure);
                s.set_message(format!("the run is not valid: {why}"));
                s
            }
        };
        let mut tc = TestCase::new(format!("{}#validity", cr.case.name), status);
        tc.set_classname(classname.clone());
        tc.set_time(junit_time(cr.wall_s));
        suite.add_test_case(tc);
        for (i, e) in cr.expectations.iter().enumerate() {
            let status = if e.pass {
                TestCaseStatus::success()
            } else {
                let mut s = TestCaseStatus::non_success(NonSuccessKind::Failure);
                s.set_message(e.detail.clone());
                s
            };
            let mut tc = TestCase::new(format!("{}#{i}:{:?}", cr.case.name, e.kind), status);
            tc.set_classname(classname.clone());
            tc.set_time(junit_time(cr.wall_s));
            tc.set_system_out(e.detail.clone());
            suite.add_test_case(tc);
        }
    }
    for name in &r.not_run {
        let mut s = TestCaseStatus::non_success(NonSuccessKind::Error);
        s.set_message("not run: the campaign was interrupted");
        let mut tc = TestCase::new(format!("{name}#not_run"), s);
        tc.set_classname(format!("{}.{name}", r.name));
        suite.add_test_case(tc);
    }
    let mut report = Report::new(format!("rig campaign {}", r.name));
    report.set_time(junit_time(r.wall_s));
    report.add_test_suite(suite);
    report
}

/// The Markdown summary table.
pub fn summary_markdown(r: &CampaignReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "# campaign {}\n", r.name);
    if r.interrupted {
        let _ = writeln!(
            s,
            "**INTERRUPTED**: {} of {} cases ran; the {} not run are listed below.\n",
            r.run,
            r.cases,
            r.not_run.len()
        );
    }
    let _ = writeln!(
        s,
        "{} of {} cases passed; {:.2} s wall, {:.1} cases/s.\n",
        r.passed, r.cases, r.wall_s, r.cases_per_s
    );
    let _ = writeln!(s, "| case | result | predicted fold up (N·m) | jumps | first jump T_m (N·m) | failed expectations |");
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for cr in &r.results {
        let mut failed: Vec<String> = cr
            .expectations
            .iter()
            .filter(|e| !e.pass)
            .map(|e| format!("{:?}", e.kind))
            .collect();
        if cr.invalid.is_some() {
            failed.insert(0, "not valid".into());
        }
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            cr.case.name,
            if cr.passed { "pass" } else { "**FAIL**" },
            cr.load_up_nm.map_or("–".into(), |l| format!("{l:.4}")),
            cr.jumps,
            cr.first_jump_nm.map_or("–".into(), |l| format!("{l:.4}")),
            if failed.is_empty() {
                "–".into()
            } else {
                failed.join(", ")
            }
        );
    }
    if !r.not_run.is_empty() {
        let _ = writeln!(s, "\nNot run:\n");
        for n in &r.not_run {
            let _ = writeln!(s, "- {n}");
        }
    }
    s
}

/// Writes `campaign.json`, `summary.md` and `junit.xml` into `dir` (the case folders are
/// written by [`run`] as the cases finish).
pub fn write(dir: &Path, r: &CampaignReport) -> anyhow::Result<()> {
    use anyhow::Context;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let create = |name: &str| {
        let p = dir.join(name);
        std::fs::File::create(&p)
            .map(std::io::BufWriter::new)
            .with_context(|| format!("cannot write {}", p.display()))
    };
    let mut w = create("campaign.json")?;
    serde_json::to_writer_pretty(&mut w, r)?;
    std::io::Write::flush(&mut w)?;
    std::fs::write(dir.join("summary.md"), summary_markdown(r))?;
    let mut w = create("junit.xml")?;
    junit_report(r)
        .serialize(&mut w)
        .map_err(|e| anyhow::anyhow!("cannot write junit.xml: {e}"))?;
    std::io::Write::flush(&mut w)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_tmp(name: &str, text: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ifoc-campaign-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let base = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios/fig4_kappa4_ramp.toml");
        std::fs::copy(base, d.join("base.toml")).unwrap();
        let p = d.join("c.toml");
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn a_grid_is_the_cartesian_product() {
        let p = write_tmp("grid", "base = \"base.toml\"\n[grid]\nkappa = [3.5, 4.0]\nu2_0 = [3.0, 4.0, 5.0]\n\n[[case]]\nname = \"tuned\"\nkappa = 1.0\n");
        let c = Campaign::from_file(&p).unwrap();
        assert_eq!(c.len(), 7);
        let names: Vec<String> = c.cases().map(|c| c.name).collect();
        assert!(
            names.contains(&"kappa=4,u2_0=5".to_string()) && names.contains(&"tuned".into()),
            "{names:?}"
        );
        let s = apply(&c.base, &c.case(6));
        assert_eq!(s.kappa.initial, 1.0);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_located() {
        let e = Campaign::from_file(&write_tmp(
            "bad1",
            "base = \"base.toml\"\n[grid]\nkapa = [1.0]\n",
        ))
        .unwrap_err();
        assert!(
            e.message.contains("unknown parameter `kapa`") && e.line == 3,
            "{e}"
        );
        let e = Campaign::from_file(&write_tmp(
            "bad2",
            "base = \"base.toml\"\n\n[[case]]\nkappa = -1.0\n",
        ))
        .unwrap_err();
        assert!(
            e.message.contains("kappa must be in [0.01, 100], got -1") && e.line == 3,
            "{e}"
        );
        let e = Campaign::from_file(&write_tmp(
            "bad3",
            "base = \"nope.toml\"\n[grid]\nkappa = [1.0]\n",
        ))
        .unwrap_err();
        assert!(e.message.contains("does not exist") && e.line == 1, "{e}");
        let e = Campaign::from_file(&write_tmp("bad4", "base = \"base.toml\"\nextra = 1\n"))
            .unwrap_err();
        assert!(e.message.contains("extra"), "{e}");
    }

    #[test]
    fn junit_counts_failures() {
        let p = write_tmp("junit", "base = \"base.toml\"\n[[case]]\nname = \"ok\"\nkappa = 4.0\n[[case]]\nname = \"no-fold\"\nkappa = 2.0\n");
        let c = Campaign::from_file(&p).unwrap();
        let out = p.parent().unwrap().join("out");
        let r = run(&c, 2, 10, &out, &AtomicBool::new(false), || {}).unwrap();
        assert_eq!(
            r.passed, 1,
            "κ = 2 has no fold, so its jump_up expectation fails"
        );
        assert!(!r.interrupted && r.not_run.is_empty() && r.run == 2);
        assert!(out.join("cases/ok/report.json").exists());
        assert!(out.join("cases/no-fold/summary.md").exists());
        let xml = junit_xml(&r);
        // Per case: its validity and its one expectation.
        assert!(
            xml.contains("tests=\"4\"") && xml.contains("failures=\"1\""),
            "{xml}"
        );
    }

    #[test]
    fn a_stopped_campaign_lists_what_did_not_run() {
        let p = write_tmp(
            "stop",
            "base = \"base.toml\"\n[grid]\nkappa = [3.5, 4.0, 4.5]\n",
        );
        let c = Campaign::from_file(&p).unwrap();
        let out = p.parent().unwrap().join("out");
        let r = run(&c, 1, 10, &out, &AtomicBool::new(true), || {}).unwrap();
        assert!(r.interrupted && r.run == 0 && r.passed == 0 && !r.all_passed());
        assert_eq!(r.not_run.len(), 3);
        let xml = junit_xml(&r);
        assert!(
            xml.contains("errors=\"3\"") && xml.contains("not run"),
            "{xml}"
        );
        assert!(summary_markdown(&r).contains("INTERRUPTED"));
    }

    #[test]
    fn an_invalid_case_fails_in_junit() {
        let case = Case {
            index: 0,
            name: "x".into(),
            folder: "x".into(),
            values: BTreeMap::new(),
        };
        let r = CampaignReport {
            name: "c".into(),
            base: PathBuf::new(),
            cases: 1,
            run: 1,
            passed: 0,
            interrupted: false,
            not_run: Vec::new(),
            wall_s: 1.0,
            cases_per_s: 1.0,
            results: vec![CaseSummary {
                case,
                passed: false,
                invalid: Some("diverged at t = 1 s: w = NaN".into()),
                load_up_nm: None,
                jumps: 0,
                first_jump_nm: None,
                expectations: Vec::new(),
                wall_s: 0.1,
            }],
        };
        let xml = junit_xml(&r);
        assert!(
            xml.contains("tests=\"1\"")
                && xml.contains("failures=\"1\"")
                && xml.contains("not valid"),
            "{xml}"
        );
        assert!(!r.all_passed());
    }

    #[test]
    fn the_case_count_is_checked_before_the_cases_exist() {
        // 10^12 grid points: refused at once, naming the limit and the axes.
        let axis = (1..=1000)
            .map(|i| format!("{}", 3.0 + f64::from(i) * 1e-3))
            .collect::<Vec<_>>()
            .join(", ");
        let text = format!("base = \"base.toml\"\n[grid]\nkappa = [{axis}]\nu2_0 = [{axis}]\nki = [{axis}]\nkp = [{axis}]\n");
        let p = write_tmp("huge", &text);
        let e = Campaign::from_file(&p).unwrap_err();
        assert!(
            e.message.contains("1000000000000 cases")
                && e.message.contains("--max-cases")
                && e.line == 2,
            "{e}"
        );
        let small = write_tmp(
            "limit",
            "base = \"base.toml\"\n[grid]\nkappa = [3.5, 4.0, 4.5]\n",
        );
        assert!(Campaign::from_file_limited(&small, 2)
            .unwrap_err()
            .message
            .contains("limit of 2"));
        assert_eq!(Campaign::from_file_limited(&small, 3).unwrap().len(), 3);
    }

    #[test]
    fn duplicates_are_refused_where_they_are() {
        let e = Campaign::from_file(&write_tmp(
            "dup1",
            "base = \"base.toml\"\n[grid]\nkappa = [3.5, 4.0, 3.5]\n",
        ))
        .unwrap_err();
        assert!(
            e.message.contains("twice") && e.line == 3 && e.column == 20,
            "{e}"
        );
        let e = Campaign::from_file(&write_tmp(
            "dup2",
            "base = \"base.toml\"\n[grid]\nkappa = [3.5]\n[[case]]\nname = \"kappa=3.5\"\nkappa = 4.0\n",
        ))
        .unwrap_err();
        assert!(
            e.message.contains("two cases are named") && e.line == 4,
            "{e}"
        );
        for name in ["", "bad\nname"] {
            let text = format!("base = \"base.toml\"\n[[case]]\nname = {name:?}\nkappa = 4.0\n");
            assert!(
                Campaign::from_file(&write_tmp("badname", &text)).is_err(),
                "{name:?}"
            );
        }
    }

    #[test]
    fn folder_names_are_plain_and_distinct() {
        let names = [
            "a/b",
            "a_b",
            ".",
            "..",
            "...",
            "_",
            "x".repeat(300).as_str(),
            &"x".repeat(301),
            "kappa=4,u2_0=3.5",
            "ä",
            "a b",
            "-",
            ".hidden",
        ]
        .map(String::from);
        let mut seen = std::collections::HashSet::new();
        for n in &names {
            let f = folder_name(n);
            assert!(
                !f.is_empty() && !f.starts_with('.') && !f.contains('/'),
                "{n:?} → {f:?}"
            );
            assert!(f.len() <= MAX_FOLDER_CHARS + 9, "{n:?} → {f:?}");
            assert!(seen.insert(f.clone()), "{n:?} → {f:?} twice");
        }
        assert_eq!(folder_name("a_b"), "a_b");
        assert_eq!(folder_name("kappa=4,u2_0=3.5"), "kappa=4,u2_0=3.5");
        assert_ne!(folder_name("a/b"), "a_b");
    }

    #[test]
    fn explicit_names_that_clash_as_folders_do_not_share_one() {
        let p = write_tmp(
            "clash",
            "base = \"base.toml\"\n[[case]]\nname = \"a/b\"\nkappa = 4.0\n[[case]]\nname = \"a_b\"\nkappa = 4.5\n[[case]]\nname = \"..\"\nkappa = 5.0\n",
        );
        let c = Campaign::from_file(&p).unwrap();
        let folders: std::collections::HashSet<String> = c.cases().map(|c| c.folder).collect();
        assert_eq!(folders.len(), 3, "{folders:?}");
    }
}
