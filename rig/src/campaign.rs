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
//! `c1` … `c5`. Every case keeps the base's expectations; its predictions are recomputed for its
//! own parameters.

use crate::experiment::{evaluate, RunReport};
use crate::scenario::{Profile, Scenario, ScenarioError};
use crate::sim::{simulate, SimOptions};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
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

/// Most cases a grid may expand to: at about 100 scenarios per second, an afternoon's work.
/// Beyond it the grid is a mistake, and expanding it would exhaust memory before anything ran.
pub const MAX_GRID_CASES: usize = 100_000;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCampaign {
    name: Option<String>,
    base: Spanned<String>,
    #[serde(default)]
    grid: Option<Spanned<BTreeMap<String, Vec<f64>>>>,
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
    /// Unique name (`kappa=4,u2_0=3.5` for grid points).
    pub name: String,
    /// Overrides, by key.
    pub values: BTreeMap<String, f64>,
}

/// A validated campaign.
#[derive(Debug, Clone)]
pub struct Campaign {
    /// Its name.
    pub name: String,
    /// The base scenario.
    pub base: Scenario,
    /// Where the base came from.
    pub base_path: PathBuf,
    /// Every case, grid points first.
    pub cases: Vec<Case>,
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

fn check_value(key: &str, v: f64) -> Result<(), String> {
    if !KEYS.contains(&key) {
        return Err(format!(
            "unknown parameter `{key}`; expected one of {KEYS:?}"
        ));
    }
    let ok = if key == "speed_ref" {
        v.is_finite()
    } else {
        v.is_finite() && v > 0.0
    };
    if ok {
        Ok(())
    } else {
        Err(format!(
            "{key} = {v} is not allowed (must be finite{})",
            if key == "speed_ref" { "" } else { " and > 0" }
        ))
    }
}

impl Campaign {
    /// Reads a campaign file and its base scenario.
    pub fn from_file(path: &Path) -> Result<Campaign, ScenarioError> {
        let src = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            file: path.to_path_buf(),
            line: 0,
            column: 0,
            message: format!("cannot read: {e}"),
        })?;
        Self::from_str_at(&src, path, |base_path| {
            base_path.exists().then(|| Scenario::from_file(base_path))
        })
    }

    /// Parses and validates campaign text; `path` is used in messages, for the default name and
    /// to resolve the base. `load_base` reads the base scenario at the resolved path, `None` if
    /// it does not exist.
    pub fn from_str_at(
        src: &str,
        path: &Path,
        load_base: impl FnOnce(&Path) -> Option<Result<Scenario, ScenarioError>>,
    ) -> Result<Campaign, ScenarioError> {
        let src = src.to_owned();
        let raw: RawCampaign = toml::from_str(&src)
            .map_err(|e| err(path, &src, e.span().unwrap_or(0..0), e.message().trim()))?;
        let base_path = path
            .parent()
            .unwrap_or(Path::new("."))
            .join(raw.base.get_ref());
        let Some(base) = load_base(&base_path) else {
            return Err(err(
                path,
                &src,
                raw.base.span(),
                format!("base scenario {} does not exist", base_path.display()),
            ));
        };
        let base = base?;
        let mut cases = Vec::new();
        if let Some(grid) = &raw.grid {
            let axes: Vec<(&String, &Vec<f64>)> = grid.get_ref().iter().collect();
            for (k, vs) in &axes {
                if vs.is_empty() {
                    return Err(err(
                        path,
                        &src,
                        grid.span(),
                        format!("grid axis `{k}` is empty"),
                    ));
                }
                for &v in vs.iter() {
                    check_value(k, v)
                        .map_err(|m| err(path, &src, grid.span(), format!("grid: {m}")))?;
                }
            }
            let total = axes
                .iter()
                .try_fold(1usize, |n, (_, v)| n.checked_mul(v.len()))
                .filter(|&n| n <= MAX_GRID_CASES)
                .ok_or_else(|| {
                    let m = format!(
                        "grid: more than {MAX_GRID_CASES} cases (the product of the axes' lengths)"
                    );
                    err(path, &src, grid.span(), m)
                })?;
            for mut i in 0..total {
                let mut values = BTreeMap::new();
                for (k, vs) in &axes {
                    values.insert((*k).clone(), vs[i % vs.len()]);
                    i /= vs.len();
                }
                cases.push(Case {
                    name: case_name(&values),
                    values,
                });
            }
        }
        for c in &raw.case {
            let rc = c.get_ref();
            for (k, &v) in &rc.values {
                check_value(k, v).map_err(|m| err(path, &src, c.span(), format!("case: {m}")))?;
            }
            let name = rc.name.clone().unwrap_or_else(|| case_name(&rc.values));
            if cases.iter().any(|x: &Case| x.name == name) {
                return Err(err(
                    path,
                    &src,
                    c.span(),
                    format!("two cases are named {name:?}"),
                ));
            }
            cases.push(Case {
                name,
                values: rc.values.clone(),
            });
        }
        if cases.is_empty() {
            return Err(err(
                path,
                &src,
                0..0,
                "the campaign has no case: add a [grid] or [[case]]",
            ));
        }
        Ok(Campaign {
            name: raw.name.unwrap_or_else(|| {
                path.file_stem()
                    .map_or("campaign".into(), |s| s.to_string_lossy().into_owned())
            }),
            base,
            base_path,
            cases,
        })
    }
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

/// One case's outcome, as a campaign keeps it.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    /// The case.
    pub case: Case,
    /// Its report.
    pub report: RunReport,
    /// Wall time of the simulation and evaluation (s).
    pub wall_s: f64,
}

/// The whole campaign's outcome: `campaign.json`.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignReport {
    /// Campaign name.
    pub name: String,
    /// Base scenario file.
    pub base: PathBuf,
    /// Number of cases.
    pub cases: usize,
    /// Cases whose expectations all held.
    pub passed: usize,
    /// Wall time of the whole campaign (s).
    pub wall_s: f64,
    /// Cases per wall second.
    pub cases_per_s: f64,
    /// Per case, in campaign order.
    pub results: Vec<CaseResult>,
}

/// Runs one case in-process.
pub fn run_case(base: &Scenario, case: &Case, decimation: u32) -> CaseResult {
    let t = std::time::Instant::now();
    let s = apply(base, case);
    let mut rows =
        Vec::with_capacity((s.duration * s.rates.plant_hz / f64::from(decimation)) as usize + 2);
    let outcome = simulate(&s, &SimOptions { decimation }, |r| rows.push(*r));
    let report = evaluate(&s, "sim", &rows, serde_json::json!({ "sim": outcome }));
    CaseResult {
        case: case.clone(),
        report,
        wall_s: t.elapsed().as_secs_f64(),
    }
}

/// Runs every case on `threads` threads, calling `tick` as each completes.
pub fn run(
    c: &Campaign,
    threads: usize,
    decimation: u32,
    tick: impl Fn() + Sync,
) -> CampaignReport {
    let t = std::time::Instant::now();
    let results = crate::parallel::map_with_progress(
        &c.cases,
        threads,
        |case| run_case(&c.base, case, decimation),
        tick,
    );
    let wall_s = t.elapsed().as_secs_f64();
    CampaignReport {
        name: c.name.clone(),
        base: c.base_path.clone(),
        cases: results.len(),
        passed: results.iter().filter(|r| r.report.passed).count(),
        wall_s,
        cases_per_s: results.len() as f64 / wall_s,
        results,
    }
}

/// JUnit XML: one test suite per campaign, one test case per (case, expectation).
pub fn junit_xml(r: &CampaignReport) -> String {
    use quick_junit::{NonSuccessKind, Report, TestCase, TestCaseStatus, TestSuite};
    let mut suite = TestSuite::new(r.name.clone());
    for cr in &r.results {
        for (i, e) in cr.report.expectations.iter().enumerate() {
            let status = if e.pass {
                TestCaseStatus::success()
            } else {
                let mut s = TestCaseStatus::non_success(NonSuccessKind::Failure);
                s.set_message(e.detail.clone());
                s
            };
            let mut tc = TestCase::new(format!("{}#{i}:{:?}", cr.case.name, e.kind), status);
            tc.set_classname(format!("{}.{}", r.name, cr.case.name));
            tc.set_time(std::time::Duration::from_secs_f64(cr.wall_s));
            tc.set_system_out(e.detail.clone());
            suite.add_test_case(tc);
        }
    }
    let mut report = Report::new(format!("rig campaign {}", r.name));
    report.set_time(std::time::Duration::from_secs_f64(r.wall_s));
    report.add_test_suite(suite);
    report.to_string().unwrap_or_default()
}

/// The Markdown summary table.
pub fn summary_markdown(r: &CampaignReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "# campaign {}\n", r.name);
    let _ = writeln!(
        s,
        "{} of {} cases passed; {:.2} s wall, {:.1} cases/s.\n",
        r.passed, r.cases, r.wall_s, r.cases_per_s
    );
    let _ = writeln!(s, "| case | result | predicted fold up (N·m) | jumps | first jump T_m (N·m) | failed expectations |");
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for cr in &r.results {
        let rep = &cr.report;
        let failed: Vec<String> = rep
            .expectations
            .iter()
            .filter(|e| !e.pass)
            .map(|e| format!("{:?}", e.kind))
            .collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            cr.case.name,
            if rep.passed { "pass" } else { "**FAIL**" },
            rep.prediction
                .map_or("–".into(), |p| format!("{:.4}", p.load_up_nm)),
            rep.measurements.jumps.len(),
            rep.measurements
                .jumps
                .first()
                .map_or("–".into(), |j| format!("{:.4}", j.load_nm)),
            if failed.is_empty() {
                "–".into()
            } else {
                failed.join(", ")
            }
        );
    }
    s
}

/// Writes `campaign.json`, `summary.md`, `junit.xml` and one folder per case (its `report.json`
/// and `summary.md`) into `dir`.
pub fn write(dir: &Path, r: &CampaignReport) -> anyhow::Result<()> {
    use anyhow::Context;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for cr in &r.results {
        let d = dir.join("cases").join(sanitize(&cr.case.name));
        std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
        std::fs::write(
            d.join("report.json"),
            serde_json::to_string_pretty(&cr.report)?,
        )?;
        std::fs::write(
            d.join("summary.md"),
            crate::output::summary_markdown(&cr.report),
        )?;
    }
    std::fs::write(dir.join("campaign.json"), serde_json::to_string_pretty(r)?)?;
    std::fs::write(dir.join("summary.md"), summary_markdown(r))?;
    std::fs::write(dir.join("junit.xml"), junit_xml(r))?;
    Ok(())
}

fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "=.,_-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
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
        assert_eq!(c.cases.len(), 7);
        let names: Vec<&str> = c.cases.iter().map(|c| c.name.as_str()).collect();
        assert!(
            names.contains(&"kappa=4,u2_0=5") && names.contains(&"tuned"),
            "{names:?}"
        );
        let s = apply(&c.base, &c.cases[6]);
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
            e.message.contains("unknown parameter `kapa`") && e.line == 2,
            "{e}"
        );
        let e = Campaign::from_file(&write_tmp(
            "bad2",
            "base = \"base.toml\"\n\n[[case]]\nkappa = -1.0\n",
        ))
        .unwrap_err();
        assert!(
            e.message.contains("must be finite and > 0") && e.line == 3,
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
    fn a_grid_too_large_to_expand_is_refused() {
        // Seven axes of ten values were expanded to 10⁷ cases before any check: a timeout of the
        // fuzz target `campaign` (scripts/bench/fuzz.sh). Eleven axes of a hundred overflow.
        let axis = "[1, 2, 3, 4, 5, 6, 7, 8, 9, 10]";
        let grid: String = ["kappa", "u2_0", "kp", "ki", "c1", "c2", "c3"]
            .iter()
            .map(|k| format!("{k} = {axis}\n"))
            .collect();
        let p = write_tmp("huge", &format!("base = \"base.toml\"\n[grid]\n{grid}"));
        let e = Campaign::from_file(&p).unwrap_err();
        assert!(
            e.message.contains("more than 100000 cases") && e.line == 2,
            "{e}"
        );
        let axis: Vec<u32> = (1..=100).collect();
        let grid: String = KEYS.iter().map(|k| format!("{k} = {axis:?}\n")).collect();
        let e = Campaign::from_file(&write_tmp(
            "overflow",
            &format!("base = \"base.toml\"\n[grid]\n{grid}"),
        ))
        .unwrap_err();
        assert!(e.message.contains("more than 100000 cases"), "{e}");
    }

    #[test]
    fn junit_counts_failures() {
        let p = write_tmp("junit", "base = \"base.toml\"\n[[case]]\nname = \"ok\"\nkappa = 4.0\n[[case]]\nname = \"no-fold\"\nkappa = 2.0\n");
        let c = Campaign::from_file(&p).unwrap();
        let r = run(&c, 2, 10, || {});
        assert_eq!(
            r.passed, 1,
            "κ = 2 has no fold, so its jump_up expectation fails"
        );
        let xml = junit_xml(&r);
        assert!(
            xml.contains("tests=\"2\"") && xml.contains("failures=\"1\""),
            "{xml}"
        );
    }
}
