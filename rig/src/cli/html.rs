//! `report.html`: one self-contained page per run folder and per campaign folder.
//!
//! Everything is inline (CSS, JavaScript, the time-series plot as inline SVG): the page makes
//! no request of its own, and works opened from `file://`. It is drawn from the same report
//! types as `report.json` and `summary.md` ([`RunReport`], [`CaseSummary`]): nothing is
//! evaluated again here.
//!
//! Text from users (scenario, campaign and case names, parameter names, descriptions) is
//! escaped for HTML where the page is written by the rig, and reaches the campaign table only as
//! JSON in a `<script type="application/json">` block (every `<`, `>` and `&` written as a
//! `\u` escape, so no `</script>` can end it) which the table's script puts into the page
//! through `textContent`, never as markup.
//!
//! A campaign's page is written like its other files: the rows of its table, one JSON object per
//! case, are streamed to a hidden body file as the cases finish (`CampaignPage`), and the page
//! is its head, that body and its tail at the end. The table renders in pages of
//! [`PAGE_ROWS`] rows, failing cases first, sortable by any column and filtered by text and
//! result. The plots of the first [`EMBEDDED_PLOTS`] failing cases that kept theirs are
//! embedded in the page; those of later ones are linked (`cases/<folder>/timeseries.svg`), so
//! the page stays a few megabytes at most whatever the case count.

use super::campaign::CaseSummary;
use crate::experiment::checks::RunReport;
use anyhow::Context;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Rows of the campaign table shown at once; the others are on the next pages.
pub const PAGE_ROWS: usize = 500;

/// Failing cases whose kept plot is embedded in the campaign page (the first ones, in
/// campaign order); later ones link to theirs. A plot is about 120 kB.
pub const EMBEDDED_PLOTS: usize = 20;

/// Files of a run folder the run page links to, where they exist.
const RUN_ARTEFACTS: [&str; 11] = [
    "report.json",
    "summary.md",
    "trace.csv",
    "timeseries.svg",
    "telemetry.mcap",
    "bus.log",
    "bus-controller.log",
    "bus-device.log",
    "plant.json",
    "controller.json",
    "gateway.json",
];

/// Files of a case folder the campaign table links to, where they exist.
const CASE_ARTEFACTS: [&str; 7] = [
    "report.html",
    "report.json",
    "summary.md",
    "trace.csv",
    "timeseries.svg",
    "telemetry.mcap",
    "bus.log",
];

/// Text escaped for HTML, in element content and in quoted attribute values alike; control
/// characters other than tab, line feed and carriage return (which HTML text may not hold)
/// replaced by U+FFFD.
pub fn esc(s: &str) -> String {
    let clean: String = s
        .chars()
        .map(|c| {
            if c.is_control() && !matches!(c, '\t' | '\n' | '\r') {
                '\u{FFFD}'
            } else {
                c
            }
        })
        .collect();
    quick_xml::escape::escape(clean.as_str()).into_owned()
}

/// JSON for a `<script type="application/json">` block: `<`, `>` and `&` (which JSON has only
/// inside strings) as `\u` escapes, so the text can hold no `</script>` or `<!--`.
pub fn script_json<T: Serialize + ?Sized>(v: &T) -> anyhow::Result<String> {
    let s = serde_json::to_string(v)?;
    Ok(s.replace('<', "\\u003c")
        .replace('>', "\\u003e")
        .replace('&', "\\u0026"))
}

/// An SVG file's text made fit to sit inside an HTML page: from its `<svg` on (no XML
/// declaration). `None` if it is no SVG.
fn inline_svg(text: &str) -> Option<&str> {
    text.find("<svg").map(|i| &text[i..])
}

const STYLE: &str = r#"
:root { --pass: #1a7f37; --fail: #cf222e; --warn: #9a6700; --line: #d0d7de; }
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; margin: 1.5em auto; max-width: 1200px; padding: 0 1em; color: #1f2328; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; overflow-wrap: anywhere; }
h2 { font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid var(--line); }
.verdict { font-size: 1.25em; padding: 0.6em 0.9em; border-radius: 6px; color: #fff; margin: 0.8em 0; }
.verdict.passed { background: var(--pass); }
.verdict.failed { background: var(--fail); }
.verdict.invalid, .verdict.aborted, .verdict.interrupted { background: var(--warn); }
table { border-collapse: collapse; margin: 0.5em 0; }
th, td { border: 1px solid var(--line); padding: 0.25em 0.55em; text-align: left; vertical-align: top; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f6f8fa; }
#cases th { cursor: pointer; user-select: none; white-space: nowrap; }
#cases th[aria-sort="ascending"]::after { content: " \25B2"; }
#cases th[aria-sort="descending"]::after { content: " \25BC"; }
.r-pass { color: var(--pass); font-weight: 600; }
.r-fail { color: var(--fail); font-weight: 600; }
.r-invalid, .r-not_run { color: var(--warn); font-weight: 600; }
.links a { margin-right: 0.6em; }
.controls { margin: 0.6em 0; display: flex; gap: 0.8em; flex-wrap: wrap; align-items: center; }
.note { color: #59636e; }
.plot svg { max-width: 100%; height: auto; }
details.plot { margin: 0.6em 0; }
code { overflow-wrap: anywhere; }
"#;

fn head(out: &mut String, title: &str) {
    let _ = write!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
        esc(title)
    );
}

fn num(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{v:.4}"))
}

fn links(out: &mut String, dir: &Path, prefix: &str, names: &[&str]) {
    out.push_str("<p class=\"links\">");
    for f in names {
        if dir.join(f).exists() {
            let _ = write!(out, "<a href=\"{}{}\">{}</a>", esc(prefix), esc(f), esc(f));
        }
    }
    out.push_str("</p>\n");
}

/// The page of one run, for its folder `dir` (whose files it links to where they exist):
/// verdict, validity, expectations, the prediction's folds, the jumps, the plot `svg` (the text
/// of `timeseries.svg`) inline.
pub fn run_page(r: &RunReport, svg: Option<&str>, dir: &Path) -> String {
    let mut h = String::with_capacity(16 * 1024 + svg.map_or(0, str::len));
    let title = format!("{} ({})", r.scenario.name, r.mode);
    head(&mut h, &title);
    let _ = writeln!(h, "<h1>{}</h1>", esc(&title));
    if !r.scenario.description.is_empty() {
        let _ = writeln!(h, "<p>{}</p>", esc(&r.scenario.description));
    }
    let failed = r.expectations.iter().filter(|e| !e.pass).count();
    let (class, verdict) = match r.invalid_reason() {
        Some(why) => ("invalid", format!("NOT VALID: {why}")),
        None if r.passed => (
            "passed",
            format!(
                "PASSED: {} of {} expectations held",
                r.expectations.len(),
                r.expectations.len()
            ),
        ),
        None => (
            "failed",
            format!(
                "FAILED: {failed} of {} expectations did not hold",
                r.expectations.len()
            ),
        ),
    };
    let _ = writeln!(
        h,
        "<div id=\"verdict\" class=\"verdict {class}\" data-verdict=\"{class}\">{}</div>",
        esc(&verdict)
    );
    links(&mut h, dir, "", &RUN_ARTEFACTS);

    let v = &r.validity;
    h.push_str("<h2>Validity</h2>\n<table id=\"validity\">\n");
    let _ = writeln!(
        h,
        "<tr><th>duration covered</th><td>{:.3} s of {:.3} s: {}</td></tr>",
        v.covered_s,
        r.scenario.duration,
        if v.complete {
            "complete".to_string()
        } else {
            esc(&format!("incomplete: {}", v.incomplete.join("; ")))
        }
    );
    let _ = writeln!(
        h,
        "<tr><th>finite values</th><td>{}</td></tr>",
        match &v.diverged {
            None => "every value finite".to_string(),
            Some(d) => esc(&format!(
                "diverged at t = {} s: {} = {}",
                d.t, d.quantity, d.value
            )),
        }
    );
    let _ = writeln!(
        h,
        "<tr><th>unmeasured columns</th><td>{}</td></tr>\n</table>",
        if v.unmeasured.is_empty() {
            "none".to_string()
        } else {
            esc(&v.unmeasured.join(", "))
        }
    );

    h.push_str("<h2>Expectations</h2>\n");
    if r.expectations.is_empty() {
        h.push_str("<p>The scenario states no expectation.</p>\n");
    } else {
        h.push_str("<table id=\"expectations\">\n<tr><th>#</th><th>expectation</th><th>result</th><th>measured</th><th>predicted</th><th>accepted</th><th>detail</th></tr>\n");
        for (i, e) in r.expectations.iter().enumerate() {
            let _ = writeln!(
                h,
                "<tr data-pass=\"{}\"><td class=\"num\">{i}</td><td>{:?}</td><td class=\"{}\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td>{}</td></tr>",
                e.pass,
                e.kind,
                if e.pass { "r-pass" } else { "r-fail" },
                if e.pass { "pass" } else { "FAIL" },
                num(e.measured),
                num(e.predicted),
                e.accepted
                    .map_or("–".into(), |[a, b]| format!("[{a:.4}, {b:.4}]")),
                esc(&e.detail)
            );
        }
        h.push_str("</table>\n");
    }

    h.push_str("<h2>Prediction</h2>\n");
    match &r.prediction {
        Some(p) => {
            let _ = writeln!(
                h,
                "<table id=\"folds\">\n<tr><th>κ</th><th>jump up at (N·m)</th><th>jump down at (N·m)</th><th>quantization shift (N·m)</th></tr>\n<tr><td class=\"num\">{}</td><td class=\"num\">{:.4}</td><td class=\"num\">{:.4}</td><td class=\"num\">{:.1e}</td></tr>\n</table>",
                p.kappa, p.load_up_nm, p.load_down_nm, p.quantization_nm
            );
        }
        None => {
            let _ = writeln!(
                h,
                "<p>κ = {} ≤ 3 at t = 0: no fold is predicted.</p>",
                r.scenario.kappa.initial
            );
        }
    }

    let m = &r.measurements;
    h.push_str("<h2>Measurements</h2>\n");
    if m.jumps.is_empty() {
        h.push_str("<p>No jump in the trace.</p>\n");
    } else {
        h.push_str("<table id=\"jumps\">\n<tr><th>jump</th><th>t (s)</th><th>T_m (N·m)</th><th>dT_m/dt (N·m/s)</th><th>iq before → after (A)</th></tr>\n");
        for j in &m.jumps {
            let _ = writeln!(
                h,
                "<tr><td>{:?}</td><td class=\"num\">{:.3}</td><td class=\"num\">{:.4}</td><td class=\"num\">{:.4}</td><td class=\"num\">{:.3} → {:.3}</td></tr>",
                j.direction, j.t_jump, j.load_nm, j.load_rate_nm_s, j.iq_before, j.iq_after
            );
        }
        h.push_str("</table>\n");
        if let Some(w) = m.hysteresis_nm {
            let _ = writeln!(h, "<p>Measured hysteresis width: {w:.4} N·m.</p>");
        }
    }
    let _ = writeln!(
        h,
        "<p>Max speed error after 1 s: {:.4} rad/s; max |iq|: {:.4} A; {} trace rows.</p>",
        m.max_speed_error, m.max_iq, m.rows
    );

    h.push_str("<h2>Time series</h2>\n");
    match svg.and_then(inline_svg) {
        Some(s) => {
            h.push_str("<div class=\"plot\" id=\"plot\">\n");
            h.push_str(s);
            h.push_str("\n</div>\n");
        }
        None => h.push_str("<p>No time-series plot.</p>\n"),
    }
    h.push_str("</body>\n</html>\n");
    h
}

/// Writes `report.html` into the run folder `dir`, with the plot `timeseries.svg` there inline
/// if it exists.
pub fn write_run_page(dir: &Path, r: &RunReport) -> anyhow::Result<PathBuf> {
    let svg = std::fs::read_to_string(dir.join("timeseries.svg")).ok();
    let p = dir.join("report.html");
    std::fs::write(&p, run_page(r, svg.as_deref(), dir))
        .with_context(|| format!("cannot write {}", p.display()))?;
    Ok(p)
}

/// One row of the campaign table, as the page's JSON holds it.
#[derive(Serialize)]
struct Row<'a> {
    /// Index in the campaign.
    i: usize,
    /// Name.
    n: &'a str,
    /// Folder under `cases/`.
    f: &'a str,
    /// `pass`, `fail`, `invalid` or `not_run`.
    s: &'static str,
    /// Parameters by key.
    v: &'a BTreeMap<String, f64>,
    /// Predicted fold up (N·m).
    #[serde(skip_serializing_if = "Option::is_none")]
    up: Option<f64>,
    /// Jumps.
    #[serde(skip_serializing_if = "Option::is_none")]
    j: Option<usize>,
    /// First jump's load (N·m).
    #[serde(skip_serializing_if = "Option::is_none")]
    fj: Option<f64>,
    /// The failed checks, in words.
    #[serde(skip_serializing_if = "String::is_empty")]
    why: String,
    /// Wall time (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    w: Option<f64>,
    /// The case folder's files that exist.
    a: Vec<&'static str>,
    /// The embedded plot's element id, if embedded.
    #[serde(skip_serializing_if = "Option::is_none")]
    p: Option<String>,
}

const CASES_BODY: &str = ".report-cases.json.part";
const PLOTS_BODY: &str = ".report-plots.html.part";

/// A campaign's `report.html` as it is written: the table's rows and the embedded plots
/// streamed to hidden body files as the cases finish, the page put together by
/// [`CampaignPage::finish`].
pub(super) struct CampaignPage {
    dir: PathBuf,
    rows: BufWriter<File>,
    plots: BufWriter<File>,
    written: usize,
    embedded: usize,
    invalid: usize,
}

/// What the head of a campaign page says.
pub(super) struct CampaignTotals<'a> {
    pub name: &'a str,
    pub base: &'a Path,
    pub cases: usize,
    pub run: usize,
    pub passed: usize,
    pub not_run: usize,
    pub aborted: Option<&'a str>,
    pub wall_s: f64,
    pub parameters: Vec<String>,
}

fn create(p: &Path) -> anyhow::Result<BufWriter<File>> {
    File::create(p)
        .map(BufWriter::new)
        .with_context(|| format!("cannot write {}", p.display()))
}

impl CampaignPage {
    pub(super) fn create(dir: &Path) -> anyhow::Result<Self> {
        Ok(CampaignPage {
            dir: dir.to_path_buf(),
            rows: create(&dir.join(CASES_BODY))?,
            plots: create(&dir.join(PLOTS_BODY))?,
            written: 0,
            embedded: 0,
            invalid: 0,
        })
    }

    fn row(&mut self, row: &Row) -> anyhow::Result<()> {
        if self.written > 0 {
            self.rows.write_all(b",\n")?;
        }
        self.rows.write_all(script_json(row)?.as_bytes())?;
        self.written += 1;
        Ok(())
    }

    /// Adds a finished case, in campaign order; its folder is read for what it kept.
    pub(super) fn push(&mut self, cr: &CaseSummary) -> anyhow::Result<()> {
        let case_dir = self.dir.join("cases").join(&cr.case.folder);
        let a: Vec<&'static str> = CASE_ARTEFACTS
            .into_iter()
            .filter(|f| case_dir.join(f).exists())
            .collect();
        let mut why: Vec<String> = cr
            .expectations
            .iter()
            .filter(|e| !e.pass)
            .map(|e| format!("{:?}", e.kind))
            .collect();
        if let Some(reason) = &cr.invalid {
            why.insert(0, format!("not valid: {reason}"));
            self.invalid += 1;
        }
        let mut p = None;
        if !cr.passed && self.embedded < EMBEDDED_PLOTS {
            if let Some(svg) = std::fs::read_to_string(case_dir.join("timeseries.svg"))
                .ok()
                .as_deref()
                .and_then(inline_svg)
            {
                let id = format!("plot-{}", cr.case.index);
                write!(
                    self.plots,
                    "<details class=\"plot\" id=\"{id}\"><summary>{}</summary>\n{svg}\n</details>\n",
                    esc(&cr.case.name)
                )?;
                self.embedded += 1;
                p = Some(id);
            }
        }
        let row = Row {
            i: cr.case.index,
            n: &cr.case.name,
            f: &cr.case.folder,
            s: if cr.invalid.is_some() {
                "invalid"
            } else if cr.passed {
                "pass"
            } else {
                "fail"
            },
            v: &cr.case.values,
            up: cr.load_up_nm,
            j: Some(cr.jumps),
            fj: cr.first_jump_nm,
            why: why.join(", "),
            w: Some(cr.wall_s),
            a,
            p,
        };
        self.row(&row)
    }

    /// Writes `report.html`: the head with the totals, the rows streamed so far and one per
    /// case in `not_run` (that did not run), the embedded plots, the script; removes the body
    /// files.
    pub(super) fn finish(
        mut self,
        t: &CampaignTotals,
        not_run: impl Iterator<Item = super::campaign::Case>,
    ) -> anyhow::Result<()> {
        for case in not_run {
            let row = Row {
                i: case.index,
                n: &case.name,
                f: &case.folder,
                s: "not_run",
                v: &case.values,
                up: None,
                j: None,
                fj: None,
                why: String::new(),
                w: None,
                a: Vec::new(),
                p: None,
            };
            self.row(&row)?;
        }
        self.rows.flush()?;
        self.plots.flush()?;
        drop((self.rows, self.plots));

        let failed = t.run - t.passed;
        let (class, verdict) = if let Some(why) = t.aborted {
            (
                "aborted",
                format!(
                    "ABORTED: {} of {} cases ran; the {} others did not: {why}",
                    t.run, t.cases, t.not_run
                ),
            )
        } else if t.not_run > 0 {
            (
                "interrupted",
                format!(
                    "INTERRUPTED: {} of {} cases ran; the {} others did not",
                    t.run, t.cases, t.not_run
                ),
            )
        } else if failed == 0 {
            ("passed", format!("PASSED: all {} cases passed", t.cases))
        } else {
            (
                "failed",
                format!("FAILED: {failed} of {} cases failed", t.cases),
            )
        };
        let mut h = String::new();
        let title = format!("campaign {}", t.name);
        head(&mut h, &title);
        let _ = writeln!(h, "<h1>{}</h1>", esc(&title));
        let _ = writeln!(
            h,
            "<div id=\"verdict\" class=\"verdict {class}\" data-verdict=\"{class}\">{}</div>",
            esc(&verdict)
        );
        let _ = writeln!(
            h,
            "<table id=\"counts\"><tr><th>cases</th><th>run</th><th>passed</th><th>failed</th><th>of which not valid</th><th>not run</th><th>wall (s)</th></tr>\n<tr><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{failed}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{:.2}</td></tr></table>",
            t.cases, t.run, t.passed, self.invalid, t.not_run, t.wall_s
        );
        let _ = writeln!(
            h,
            "<p>Base scenario <code>{}</code>.</p>",
            esc(&t.base.display().to_string())
        );
        links(
            &mut h,
            &self.dir,
            "",
            &["campaign.json", "results.jsonl", "summary.md", "junit.xml"],
        );
        let _ = writeln!(
            h,
            "<h2>Cases</h2>\n<div class=\"controls\"><label>filter <input id=\"filter\" type=\"search\" placeholder=\"case name contains…\"></label> <label>result <select id=\"result\"><option value=\"all\">all</option><option value=\"failing\">failing (failed, not valid, not run)</option><option value=\"pass\">passed</option></select></label> <span id=\"shown\" class=\"note\"></span> <button id=\"prev\" type=\"button\">previous</button> <button id=\"next\" type=\"button\">next</button></div>\n<noscript><p>The table needs JavaScript; summary.md has it as text.</p></noscript>\n<table id=\"cases\"><thead><tr></tr></thead><tbody></tbody></table>"
        );
        let meta = serde_json::json!({
            "parameters": t.parameters,
            "page_rows": PAGE_ROWS,
        });
        let _ = writeln!(
            h,
            "<script type=\"application/json\" id=\"campaign-meta\">{}</script>",
            script_json(&meta)?
        );
        h.push_str("<script type=\"application/json\" id=\"campaign-cases\">[\n");

        let p = self.dir.join("report.html");
        let mut w = create(&p)?;
        w.write_all(h.as_bytes())?;
        std::io::copy(&mut File::open(self.dir.join(CASES_BODY))?, &mut w)?;
        w.write_all(b"\n]</script>\n")?;
        if self.embedded > 0 {
            writeln!(
                w,
                "<h2>Plots of failing cases</h2>\n<p class=\"note\">The first {} failing cases that kept their plot, embedded; the others link to theirs.</p>",
                EMBEDDED_PLOTS
            )?;
            std::io::copy(&mut File::open(self.dir.join(PLOTS_BODY))?, &mut w)?;
        }
        write!(w, "<script>{SCRIPT}</script>\n</body>\n</html>\n")?;
        w.flush()?;
        drop(w);
        for name in [CASES_BODY, PLOTS_BODY] {
            std::fs::remove_file(self.dir.join(name))
                .with_context(|| format!("cannot remove {}", self.dir.join(name).display()))?;
        }
        Ok(())
    }
}

/// The campaign table: rows from the JSON block, failing ones first, sorted by a clicked
/// header (numbers as numbers, missing values last), filtered, in pages. Data reaches the page
/// through `textContent` and attributes only.
const SCRIPT: &str = r##"
"use strict";
(function () {
  const meta = JSON.parse(document.getElementById("campaign-meta").textContent);
  const rows = JSON.parse(document.getElementById("campaign-cases").textContent);
  const RANK = { invalid: 0, fail: 1, not_run: 2, pass: 3 };
  const LABEL = { invalid: "NOT VALID", fail: "FAIL", not_run: "not run", pass: "pass" };
  const fmt = (v, d) => (v === null || v === undefined) ? "–" : (Number.isFinite(v) ? v.toFixed(d) : String(v));
  const cols = [
    { key: "index", label: "#", num: true, get: r => r.i, show: r => String(r.i) },
    { key: "name", label: "case", num: false, get: r => r.n, show: r => r.n },
    { key: "result", label: "result", num: true, get: r => RANK[r.s], show: r => LABEL[r.s] },
  ];
  for (const p of meta.parameters) {
    cols.push({ key: "param:" + p, label: p, num: true, get: r => (p in r.v ? r.v[p] : null), show: r => (p in r.v ? String(r.v[p]) : "–") });
  }
  cols.push(
    { key: "up", label: "predicted fold up (N·m)", num: true, get: r => r.up ?? null, show: r => fmt(r.up, 4) },
    { key: "jumps", label: "jumps", num: true, get: r => r.j ?? null, show: r => (r.j ?? "–").toString() },
    { key: "first", label: "first jump T_m (N·m)", num: true, get: r => r.fj ?? null, show: r => fmt(r.fj, 4) },
    { key: "why", label: "failed", num: false, get: r => r.why || "", show: r => r.why || "–" },
    { key: "wall", label: "wall (s)", num: true, get: r => r.w ?? null, show: r => fmt(r.w, 3) },
    { key: "files", label: "artefacts", num: false, get: r => r.a.length, show: null },
  );
  const table = document.getElementById("cases");
  const headRow = table.tHead.rows[0];
  const body = table.tBodies[0];
  const filter = document.getElementById("filter");
  const result = document.getElementById("result");
  const shown = document.getElementById("shown");
  const prev = document.getElementById("prev");
  const next = document.getElementById("next");
  let sortCol = null, sortDir = 1, page = 0;

  function cmp(col) {
    return (a, b) => {
      const x = col.get(a), y = col.get(b);
      if (x === null && y === null) return a.i - b.i;
      if (x === null) return 1;
      if (y === null) return -1;
      let c;
      if (col.num) c = x - y;
      else c = String(x).localeCompare(String(y));
      return c !== 0 ? sortDir * c : a.i - b.i;
    };
  }
  const defaultOrder = (a, b) => (RANK[a.s] - RANK[b.s]) || (a.i - b.i);

  cols.forEach((col, k) => {
    const th = document.createElement("th");
    th.textContent = col.label;
    th.dataset.key = col.key;
    th.dataset.type = col.num ? "number" : "text";
    th.title = "sort by " + col.label;
    th.addEventListener("click", () => {
      if (sortCol === k) sortDir = -sortDir; else { sortCol = k; sortDir = 1; }
      for (const h of headRow.cells) h.removeAttribute("aria-sort");
      th.setAttribute("aria-sort", sortDir > 0 ? "ascending" : "descending");
      page = 0;
      render();
    });
    headRow.appendChild(th);
  });

  function link(href, text) {
    const a = document.createElement("a");
    a.href = href;
    a.textContent = text;
    return a;
  }

  function cellFor(col, r) {
    const td = document.createElement("td");
    td.dataset.key = col.key;
    if (col.key === "files") {
      td.className = "links";
      const base = "cases/" + encodeURIComponent(r.f) + "/";
      for (const f of r.a) td.appendChild(link(base + f, f));
      if (r.p) {
        const a = link("#" + r.p, "plot ↓");
        a.addEventListener("click", () => { const d = document.getElementById(r.p); if (d) d.open = true; });
        td.appendChild(a);
      }
      return td;
    }
    td.textContent = col.show(r);
    if (col.key === "result") td.className = "r-" + r.s;
    else if (col.num && col.key !== "result") td.className = "num";
    return td;
  }

  function render() {
    const q = filter.value.trim().toLowerCase();
    const which = result.value;
    const list = rows.filter(r =>
      (which === "all" || (which === "pass" ? r.s === "pass" : r.s !== "pass")) &&
      (q === "" || r.n.toLowerCase().includes(q)));
    list.sort(sortCol === null ? defaultOrder : cmp(cols[sortCol]));
    const pages = Math.max(1, Math.ceil(list.length / meta.page_rows));
    page = Math.min(page, pages - 1);
    const from = page * meta.page_rows;
    const part = list.slice(from, from + meta.page_rows);
    const frag = document.createDocumentFragment();
    for (const r of part) {
      const tr = document.createElement("tr");
      tr.dataset.status = r.s;
      tr.dataset.index = String(r.i);
      for (const col of cols) tr.appendChild(cellFor(col, r));
      frag.appendChild(tr);
    }
    body.replaceChildren(frag);
    shown.textContent = list.length === 0
      ? "no case matches (of " + rows.length + ")"
      : "rows " + (from + 1) + "–" + (from + part.length) + " of " + list.length + " matching (of " + rows.length + ")" +
        (pages > 1 ? "; page " + (page + 1) + " of " + pages + ", " + meta.page_rows + " rows a page" : "");
    prev.disabled = page === 0;
    next.disabled = page >= pages - 1;
  }

  filter.addEventListener("input", () => { page = 0; render(); });
  result.addEventListener("change", () => { page = 0; render(); });
  prev.addEventListener("click", () => { page -= 1; render(); });
  next.addEventListener("click", () => { page += 1; render(); });
  render();
})();
"##;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn script_json_cannot_end_its_block() {
        let s = script_json(&serde_json::json!({"n": "</script><script>alert(1)</script> <!-- &"}))
            .unwrap();
        assert!(
            !s.contains('<') && !s.contains('>') && !s.contains('&'),
            "{s}"
        );
        let back: serde_json::Value = serde_json::from_str(&s).unwrap();
        assert_eq!(back["n"], "</script><script>alert(1)</script> <!-- &");
    }

    #[test]
    fn esc_escapes_markup_and_quotes() {
        assert_eq!(
            esc("<a href=\"x\">'&'</a>"),
            "&lt;a href=&quot;x&quot;&gt;&apos;&amp;&apos;&lt;/a&gt;"
        );
    }

    fn report_named(name: &str) -> RunReport {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/fig4_kappa4_ramp.toml");
        let mut s = crate::experiment::scenario::Scenario::from_file(&path).unwrap();
        s.name = name.into();
        s.description = "a <b>bold</b> claim & more".into();
        // No row at all: a run that covered nothing, not valid.
        crate::experiment::checks::evaluate(
            &s,
            crate::experiment::checks::RunMode::Sim,
            &[],
            serde_json::Value::Null,
        )
    }

    #[test]
    fn a_run_page_says_not_valid_first_and_escapes_the_names() {
        let r = report_named("</script><script>alert(1)</script>");
        let dir = std::env::temp_dir().join(format!("ifoc-html-{}-run", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("report.json"), "{}").unwrap();
        let page = run_page(
            &r,
            Some("<?xml version=\"1.0\"?><svg id=\"s\"></svg>"),
            &dir,
        );
        assert!(!page.contains("<script") && !page.contains("<b>"), "{page}");
        assert!(page.contains("&lt;/script&gt;&lt;script&gt;alert(1)&lt;/script&gt;"));
        assert!(page.contains("a &lt;b&gt;bold&lt;/b&gt; claim &amp; more"));
        let verdict = page.find("id=\"verdict\"").unwrap();
        assert!(
            page[verdict..].starts_with(
                "id=\"verdict\" class=\"verdict invalid\" data-verdict=\"invalid\">NOT VALID: "
            ),
            "{page}"
        );
        assert!(
            verdict < page.find("<h2>Validity").unwrap(),
            "the verdict first"
        );
        assert!(page.contains("<div class=\"plot\" id=\"plot\">\n<svg id=\"s\"></svg>"));
        assert!(!page.contains("<?xml"));
        // Links only to the files there.
        assert!(page.contains("<a href=\"report.json\">") && !page.contains("trace.csv\">"));
        let no_plot = run_page(&r, None, &dir);
        assert!(no_plot.contains("No time-series plot."));
    }

    #[test]
    fn an_svg_file_is_inlined_from_its_element() {
        assert_eq!(
            inline_svg("<?xml version=\"1.0\"?>\n<svg a=\"1\"/>"),
            Some("<svg a=\"1\"/>")
        );
        assert_eq!(inline_svg("not a plot"), None);
    }
}
