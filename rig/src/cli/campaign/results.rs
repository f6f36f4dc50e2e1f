//! A campaign's results, streamed to disk in campaign order as the cases finish, so memory
//! stays flat with the case count.
//!
//! Each finished case adds a line to `results.jsonl` (its [`CaseSummary`] as compact JSON), a
//! row to the summary table and its test cases to the JUnit body, the last two in hidden
//! files beside it. At the end, `campaign.json`, `summary.md` and `junit.xml` are each written
//! as a head carrying the totals (known only then) followed by the streamed body, copied from
//! disk, and the hidden files are removed. `report.html` is made the same way: its table's rows
//! (JSON) and the embedded plots of failing cases streamed to hidden files
//! ([`crate::cli::html`]). What stays in memory is the totals and a short
//! digest for the terminal.

use super::{Campaign, CampaignReport, Case, CaseSummary};
use anyhow::Context;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Rows of the table the terminal digest shows whole; beyond it, the failed ones only.
const DIGEST_ROWS: usize = 50;
/// Names of cases not run the digest lists.
const DIGEST_NOT_RUN: usize = 20;

const ROWS: &str = ".summary-rows.md.part";
const JUNIT_BODY: &str = ".junit-cases.xml.part";

/// Where the results go while the campaign runs.
pub(super) struct Sink {
    dir: PathBuf,
    /// Where `dir` ends up (the output folder once committed): the attachments' paths.
    shown: PathBuf,
    /// The campaign's name, with no dot: the package of the JUnit class names.
    package: String,
    /// This machine's name, for the JUnit suites.
    hostname: String,
    jsonl: BufWriter<File>,
    rows: BufWriter<File>,
    junit: BufWriter<File>,
    run: usize,
    passed: usize,
    tests: usize,
    failures: usize,
    /// The digest's rows: every row while at most [`DIGEST_ROWS`] ran, then failed ones only.
    digest_rows: Vec<String>,
    digest_failed: usize,
    /// `report.html`, streamed.
    page: crate::cli::html::CampaignPage,
}

fn create(dir: &Path, name: &str) -> anyhow::Result<BufWriter<File>> {
    let p = dir.join(name);
    File::create(&p)
        .map(BufWriter::new)
        .with_context(|| format!("cannot write {}", p.display()))
}

/// Text for XML: escaped, and characters XML 1.0 cannot carry (control characters other than
/// tab, line feed and carriage return) replaced by U+FFFD.
fn xml(s: &str) -> String {
    let clean: String = s
        .chars()
        .map(|c| {
            if c < ' ' && !matches!(c, '\t' | '\n' | '\r') || matches!(c, '\u{FFFE}' | '\u{FFFF}') {
                '\u{FFFD}'
            } else {
                c
            }
        })
        .collect();
    quick_xml::escape::escape(clean.as_str()).into_owned()
}

fn cell(s: &str) -> String {
    // A table cell: a `|` or a line break in a case name must not break the table.
    s.replace('|', "\\|").replace(['\n', '\r'], " ")
}

/// A name for a JUnit class name: no dots (CI servers split packages and classes at them, so
/// `kappa=4.5` would become a package `kappa=4` and a class `5`) and no spaces.
fn class_part(s: &str) -> String {
    s.chars()
        .map(|c| match c {
            '.' => '_',
            c if c.is_whitespace() => '_',
            c => c,
        })
        .collect()
}

/// A JUnit timestamp: RFC 3339 without its zone (the schema's `xs:dateTime` pattern), UTC.
fn junit_time(rfc3339: &str) -> String {
    rfc3339.trim_end_matches('Z').to_string()
}

/// The case folder's files (what `--keep` kept: report and summary always, a failing case's trace,
/// plot and recording by default), one `[[ATTACHMENT|path]]` line each, as the JUnit attachments
/// plugin of Jenkins and GitLab's JUnit reader take them from a test's `system-out`.
fn attachments(case_dir: &Path, shown: &Path) -> String {
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(case_dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default();
    if files.is_empty() {
        files = ["report.json", "summary.md"]
            .iter()
            .map(|f| case_dir.join(f))
            .collect();
    }
    files.sort();
    files
        .iter()
        .filter_map(|f| f.file_name())
        .map(|f| format!("[[ATTACHMENT|{}]]", shown.join(f).display()))
        .collect::<Vec<_>>()
        .join("\n")
}

fn secs(s: f64) -> String {
    format!("{:.3}", if s.is_finite() && s > 0.0 { s } else { 0.0 })
}

impl Sink {
    /// Results written into `out.path`, named in them as under `out.shown`.
    pub(super) fn create(out: Folder, campaign: &str) -> anyhow::Result<Self> {
        let dir = out.path;
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        Ok(Sink {
            dir: dir.to_path_buf(),
            shown: out.shown.to_path_buf(),
            package: class_part(campaign),
            hostname: super::manifest::hostname(),
            jsonl: create(dir, "results.jsonl")?,
            rows: create(dir, ROWS)?,
            junit: create(dir, JUNIT_BODY)?,
            run: 0,
            passed: 0,
            tests: 0,
            failures: 0,
            digest_rows: Vec::new(),
            digest_failed: 0,
            page: crate::cli::html::CampaignPage::create(dir)?,
        })
    }

    /// Records one finished case, in campaign order.
    pub(super) fn push(&mut self, cr: &CaseSummary) -> anyhow::Result<()> {
        serde_json::to_writer(&mut self.jsonl, cr)?;
        self.jsonl.write_all(b"\n")?;
        self.page.push(cr)?;
        self.run += 1;
        self.passed += usize::from(cr.passed);

        let mut failed: Vec<String> = cr
            .expectations
            .iter()
            .filter(|e| !e.pass)
            .map(|e| format!("{:?}", e.kind))
            .collect();
        if cr.invalid.is_some() {
            failed.insert(0, "not valid".into());
        }
        let row = format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            cell(&cr.case.name),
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
        self.rows.write_all(row.as_bytes())?;
        if self.run <= DIGEST_ROWS {
            self.digest_rows.push(row);
        } else {
            // Past the limit the digest keeps failed rows only: drop the passed ones kept so far.
            if self.run == DIGEST_ROWS + 1 {
                self.digest_rows.retain(|r| !r.contains("| pass |"));
            }
            if !cr.passed {
                if self.digest_rows.len() < DIGEST_ROWS {
                    self.digest_rows.push(row);
                } else {
                    self.digest_failed += 1;
                }
            }
        }

        // One suite per case: its parameters as properties, its start, this host; a test case
        // for its validity (carrying the case's time) and one per expectation.
        let classname = xml(&format!("{}.{}", self.package, class_part(&cr.case.name)));
        let case_dir = self.dir.join("cases").join(&cr.case.folder);
        let attachments = attachments(&case_dir, &self.shown.join("cases").join(&cr.case.folder));
        let failures =
            usize::from(cr.invalid.is_some()) + cr.expectations.iter().filter(|e| !e.pass).count();
        let tests = 1 + cr.expectations.len();
        let mut x = String::new();
        let _ = write!(
            x,
            "    <testsuite name=\"{}\" tests=\"{tests}\" failures=\"{failures}\" errors=\"0\" skipped=\"0\" time=\"{}\"",
            xml(&cr.case.name),
            secs(cr.wall_s)
        );
        if let Some(t) = &cr.started {
            let _ = write!(x, " timestamp=\"{}\"", xml(&junit_time(t)));
        }
        let _ = writeln!(x, " hostname=\"{}\">", xml(&self.hostname));
        x.push_str("        <properties>\n");
        let _ = writeln!(
            x,
            "            <property name=\"folder\" value=\"{}\"/>",
            xml(&cr.case.folder)
        );
        for (k, v) in &cr.case.values {
            let _ = writeln!(
                x,
                "            <property name=\"{}\" value=\"{v}\"/>",
                xml(k)
            );
        }
        if let Some(l) = cr.load_up_nm {
            let _ = writeln!(
                x,
                "            <property name=\"predicted_load_up_nm\" value=\"{l}\"/>"
            );
        }
        x.push_str("        </properties>\n");
        let _ = write!(
            x,
            "        <testcase name=\"validity\" classname=\"{classname}\" time=\"{}\">",
            secs(cr.wall_s)
        );
        self.tests += tests;
        self.failures += failures;
        match &cr.invalid {
            None => {}
            Some(why) => {
                let _ = write!(
                    x,
                    "\n            <failure type=\"invalid\" message=\"{}\">{}</failure>",
                    xml(&format!("the run is not valid: {why}")),
                    xml(why)
                );
            }
        }
        let _ = writeln!(
            x,
            "\n            <system-out>{}</system-out>\n        </testcase>",
            xml(&attachments)
        );
        for (i, e) in cr.expectations.iter().enumerate() {
            let _ = writeln!(
                x,
                "        <testcase name=\"{i}:{:?}\" classname=\"{classname}\" time=\"0\">",
                e.kind
            );
            if !e.pass {
                let num = |v: Option<f64>| v.map_or("none".to_string(), |v| format!("{v}"));
                let body = format!(
                    "{}\nmeasured: {}\npredicted: {}\naccepted: {}",
                    e.detail,
                    num(e.measured),
                    num(e.predicted),
                    e.accepted
                        .map_or("none".to_string(), |[a, b]| format!("[{a}, {b}]"))
                );
                let _ = writeln!(
                    x,
                    "            <failure type=\"{:?}\" message=\"{}\">{}</failure>",
                    e.kind,
                    xml(&e.detail),
                    xml(&body)
                );
            }
            let _ = write!(
                x,
                "            <system-out>{}</system-out>\n        </testcase>\n",
                xml(&format!("{}\n{attachments}", e.detail))
            );
        }
        x.push_str("    </testsuite>\n");
        self.junit.write_all(x.as_bytes())?;
        Ok(())
    }

    /// Cases handed to [`Sink::push`] so far.
    pub(super) fn pushed(&self) -> usize {
        self.run
    }

    /// Writes `campaign.json`, `summary.md`, `junit.xml` and `report.html` for campaign `c` of
    /// which the cases `0..ran` ran (the rest did not), and removes the hidden body files.
    /// `aborted`: why a case could not run (the cases from it on did not), when one could not.
    pub(super) fn finish(
        self,
        c: &Campaign,
        ran: usize,
        wall_s: f64,
        aborted: Option<&str>,
    ) -> anyhow::Result<CampaignReport> {
        let whole = Whole {
            name: &c.name,
            base: &c.base_path,
            cases: c.len(),
            parameters: c.parameters(),
            peak_rss_bytes: crate::cli::run_folder::peak_rss_bytes(),
        };
        debug_assert_eq!(ran, self.run, "the cases that ran are the ones pushed");
        self.finish_with(
            &whole,
            &|| Box::new((ran..c.len()).map(|i| c.case(i))),
            wall_s,
            aborted,
        )
    }

    /// [`Sink::finish`] for any set of results: `whole` says what the campaign is, `not_run`
    /// lists the cases that did not run, in campaign order, each time it is called.
    pub(super) fn finish_with(
        mut self,
        c: &Whole,
        not_run_cases: &NotRun<'_>,
        wall_s: f64,
        aborted: Option<&str>,
    ) -> anyhow::Result<CampaignReport> {
        self.jsonl.flush()?;
        self.rows.flush()?;
        self.junit.flush()?;
        drop((self.jsonl, self.rows, self.junit));
        let dir = &self.dir;
        let not_run = c.cases - self.run;
        let cases_per_s = self.run as f64 / wall_s.max(1e-9);
        let not_run_names = || not_run_cases().map(|case| case.name);

        // campaign.json: the totals, the names not run, then every case's line.
        let mut w = create(dir, "campaign.json")?;
        writeln!(w, "{{")?;
        writeln!(w, "  \"name\": {},", j(c.name))?;
        writeln!(w, "  \"base\": {},", j(c.base))?;
        writeln!(w, "  \"cases\": {},", c.cases)?;
        writeln!(w, "  \"run\": {},", self.run)?;
        writeln!(w, "  \"passed\": {},", self.passed)?;
        writeln!(w, "  \"interrupted\": {},", not_run > 0)?;
        writeln!(w, "  \"aborted\": {},", j(&aborted))?;
        write!(w, "  \"not_run\": [")?;
        for (k, name) in not_run_names().enumerate() {
            write!(w, "{}\n    {}", if k == 0 { "" } else { "," }, j(&name))?;
        }
        writeln!(w, "{}],", if not_run > 0 { "\n  " } else { "" })?;
        writeln!(w, "  \"wall_s\": {},", j(&wall_s))?;
        writeln!(w, "  \"cases_per_s\": {},", j(&cases_per_s))?;
        writeln!(w, "  \"peak_rss_bytes\": {},", j(&c.peak_rss_bytes))?;
        write!(w, "  \"results\": [")?;
        let lines = BufReader::new(File::open(dir.join("results.jsonl"))?);
        let mut any = false;
        for line in lines.lines() {
            write!(w, "{}\n    {}", if any { "," } else { "" }, line?)?;
            any = true;
        }
        writeln!(w, "{}]\n}}", if any { "\n  " } else { "" })?;
        w.flush()?;

        // summary.md: the head, the table's rows, the names not run.
        let mut head = String::new();
        let _ = writeln!(head, "# campaign {}\n", c.name);
        if let Some(why) = aborted {
            let _ = writeln!(
                head,
                "**ABORTED**: {} of {} cases ran; case {} could not: {}; the {not_run} not run are listed below.\n",
                self.run,
                c.cases,
                cell(&not_run_names().next().unwrap_or_default()),
                cell(why)
            );
        } else if not_run > 0 {
            let _ = writeln!(
                head,
                "**INTERRUPTED**: {} of {} cases ran; the {not_run} not run are listed below.\n",
                self.run, c.cases
            );
        }
        let _ = writeln!(
            head,
            "{} of {} cases passed; {wall_s:.2} s wall, {cases_per_s:.1} cases/s.\n",
            self.passed, c.cases
        );
        let _ = writeln!(head, "| case | result | predicted fold up (N·m) | jumps | first jump T_m (N·m) | failed expectations |");
        let _ = writeln!(head, "|---|---|---|---|---|---|");
        let mut w = create(dir, "summary.md")?;
        w.write_all(head.as_bytes())?;
        std::io::copy(&mut File::open(dir.join(ROWS))?, &mut w)?;
        if not_run > 0 {
            writeln!(w, "\nNot run:\n")?;
            for name in not_run_names() {
                writeln!(w, "- {}", cell(&name))?;
            }
        }
        w.flush()?;

        // junit.xml: one suite per case that ran (streamed), and one for the cases not run,
        // each an error.
        let tests = self.tests + not_run;
        let mut w = create(dir, "junit.xml")?;
        writeln!(w, "<?xml version=\"1.0\" encoding=\"UTF-8\"?>")?;
        writeln!(
            w,
            "<testsuites name=\"{}\" tests=\"{tests}\" failures=\"{}\" errors=\"{not_run}\" time=\"{}\">",
            xml(&format!("rig campaign {}", c.name)),
            self.failures,
            secs(wall_s)
        )?;
        std::io::copy(&mut File::open(dir.join(JUNIT_BODY))?, &mut w)?;
        if not_run > 0 {
            writeln!(
                w,
                "    <testsuite name=\"not run\" tests=\"{not_run}\" failures=\"0\" errors=\"{not_run}\" skipped=\"0\" time=\"0\" hostname=\"{}\">",
                xml(&self.hostname)
            )?;
            let (kind, message) = match aborted {
                Some(why) => (
                    "aborted",
                    format!("not run: the campaign was aborted: {why}"),
                ),
                None => (
                    "interrupted",
                    "not run: the campaign was interrupted".to_string(),
                ),
            };
            for name in not_run_names() {
                writeln!(
                    w,
                    "        <testcase name=\"not_run\" classname=\"{}\" time=\"0\">\n            <error type=\"{kind}\" message=\"{}\"/>\n        </testcase>",
                    xml(&format!("{}.{}", self.package, class_part(&name))),
                    xml(&message)
                )?;
            }
            writeln!(w, "    </testsuite>")?;
        }
        writeln!(w, "</testsuites>")?;
        w.flush()?;
        // report.html: the head with the totals, the streamed rows, a row per case not run.
        self.page.finish(
            &crate::cli::html::CampaignTotals {
                name: c.name,
                base: c.base,
                cases: c.cases,
                run: self.run,
                passed: self.passed,
                not_run,
                aborted,
                wall_s,
                parameters: c.parameters.clone(),
            },
            not_run_cases(),
        )?;
        for name in [ROWS, JUNIT_BODY] {
            std::fs::remove_file(dir.join(name))
                .with_context(|| format!("cannot remove {}", dir.join(name).display()))?;
        }

        // The terminal's digest: bounded whatever the case count.
        let mut digest = head;
        for r in &self.digest_rows {
            digest.push_str(r);
        }
        if self.run > DIGEST_ROWS {
            let shown = self.digest_rows.len();
            let _ = writeln!(
                digest,
                "\n({} of {} rows shown: {}; the full table is in summary.md)",
                shown,
                self.run,
                if self.digest_failed > 0 {
                    format!("{} more failed cases not shown", self.digest_failed)
                } else {
                    "every failed case".into()
                }
            );
        }
        if not_run > 0 {
            let _ = writeln!(digest, "\nNot run:\n");
            for name in not_run_names().take(DIGEST_NOT_RUN) {
                let _ = writeln!(digest, "- {}", cell(&name));
            }
            if not_run > DIGEST_NOT_RUN {
                let _ = writeln!(
                    digest,
                    "- … and {} more (all in summary.md)",
                    not_run - DIGEST_NOT_RUN
                );
            }
        }
        Ok(CampaignReport {
            name: c.name.to_string(),
            base: c.base.to_path_buf(),
            cases: c.cases,
            run: self.run,
            passed: self.passed,
            interrupted: not_run > 0,
            aborted: aborted.map(str::to_string),
            aborted_code: 0,
            not_run,
            first_not_run: self.run,
            wall_s,
            cases_per_s,
            digest,
        })
    }
}

/// Where a campaign's results are written, and the path they are named by in its files (the
/// output folder a staging folder becomes).
#[derive(Debug, Clone, Copy)]
pub struct Folder<'a> {
    /// Where the files are written now.
    pub path: &'a Path,
    /// The folder's path once in place: the JUnit attachments name files under it.
    pub shown: &'a Path,
}

impl<'a> Folder<'a> {
    /// A folder written in place.
    pub fn at(path: &'a Path) -> Self {
        Folder { path, shown: path }
    }
}

/// The cases of a campaign that did not run, in campaign order, listed anew at each call.
pub(super) type NotRun<'a> = dyn Fn() -> Box<dyn Iterator<Item = Case> + 'a> + 'a;

/// What a campaign is, for the head of its files.
pub(super) struct Whole<'a> {
    pub name: &'a str,
    pub base: &'a Path,
    /// Number of cases, run or not.
    pub cases: usize,
    pub parameters: Vec<String>,
    pub peak_rss_bytes: Option<u64>,
}

/// JSON text of a value, for the hand-streamed `campaign.json`: strings, paths and finite
/// floats always serialize; anything that cannot (a non-UTF-8 path) is `null`.
fn j<T: serde::Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| "null".into())
}

/// Reads `results.jsonl` back, one case at a time (for tools and tests; nothing in the rig
/// holds the whole list).
pub fn read_results(
    dir: &Path,
) -> anyhow::Result<impl Iterator<Item = anyhow::Result<CaseSummary>>> {
    let p = dir.join("results.jsonl");
    let f = File::open(&p).with_context(|| format!("cannot read {}", p.display()))?;
    Ok(BufReader::new(f).lines().enumerate().map(move |(i, l)| {
        let l = l?;
        serde_json::from_str(&l)
            .with_context(|| format!("{}:{}: not a case summary", p.display(), i + 1))
    }))
}
