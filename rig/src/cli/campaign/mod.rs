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
//! `c1` … `c5`, each within its range of [`crate::experiment::domain::TABLE`] (`load_rate` is `ramp_rate`
//! there). Every case keeps the base's expectations; its predictions are recomputed for its
//! own parameters.
//!
//! The case count is known before any case is made: a campaign of more than
//! [`crate::experiment::domain::DEFAULT_MAX_CASES`] cases is refused unless `--max-cases` allows it. Grid
//! values repeated on one axis and two cases of one name are errors at their file:line:column.
//! Each case writes its folder `cases/<folder>` as it finishes: the name where it is a safe
//! folder name of at most 96 characters, otherwise the name made safe, shortened, and followed
//! by `-g` and its index for a grid point or the CRC-32 of the full name for an explicit case,
//! so two names never share a folder (an explicit case's collision is refused).
//! Results stream to disk in campaign order as the cases finish (`results.rs`): nothing per case
//! stays in memory, so a campaign's memory is flat with its case count. A stop request (Ctrl-C,
//! SIGTERM) lets the running cases finish, starts no new one, and `campaign.json`,
//! `summary.md` and `junit.xml` list the cases that did not run.

use crate::experiment::checks::{ExpectOutcome, RunReport};
use crate::experiment::domain;
use crate::experiment::scenario::{Expect, ExpectKind, Fault, Profile, Scenario, ScenarioError};
use crate::experiment::sim::{simulate, SimOptions};
use serde::{Deserialize, Serialize};
use sha2::Digest;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

mod manifest;
mod merge;
mod results;
pub mod shard;
pub use manifest::{
    head as manifest_head, ListedCase, Manifest, ManifestCase, ManifestHead, RunSettings, MANIFEST,
};
pub use merge::merge;
pub use results::{read_results, Folder};
pub use shard::{Shard, ShardSpec};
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
    /// Faults that replace the base's (`[[case.fault]]`).
    #[serde(default)]
    fault: Option<Vec<Fault>>,
    /// Expectations that replace the base's (`[[case.expect]]`).
    #[serde(default)]
    expect: Option<Vec<Expect>>,
    #[serde(flatten)]
    values: BTreeMap<String, f64>,
}

/// One variation of the base scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Case {
    /// Position in the campaign (grid points first, then the explicit cases).
    pub index: usize,
    /// Unique name (`kappa=4,u2_0=3.5` for grid points).
    pub name: String,
    /// Its folder under `cases/`: unique, and a plain file name (see [`folder_name`]).
    pub folder: String,
    /// Overrides, by key.
    pub values: BTreeMap<String, f64>,
    /// Faults replacing the base's, if the case has its own (`[[case.fault]]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub faults: Option<Vec<Fault>>,
    /// Expectations replacing the base's, if the case has its own (`[[case.expect]]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expect: Option<Vec<Expect>>,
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
    /// The cases to run, by index, when only some are (`--case`, `--shard`); all of them
    /// otherwise.
    selection: Option<Vec<usize>>,
    /// With a shard taken: each selected case's position in the campaign as it was before
    /// ([`Campaign::position`]).
    positions: Option<Vec<usize>>,
    /// Number of cases before a shard was taken.
    unsharded_len: usize,
    /// The shard this is (the whole campaign unless [`Campaign::shard`] took one).
    pub shard: Shard,
    /// The campaign file, as given.
    pub source_path: PathBuf,
    /// SHA-256 of the campaign file's text.
    pub source_sha256: String,
    /// SHA-256 of the case ids before a shard was taken ([`Campaign::cases_sha256`]).
    cases_sha256: std::sync::OnceLock<String>,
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
            selection: None,
            positions: None,
            unsharded_len: 0,
            shard: Shard::whole(),
            source_path: path.to_path_buf(),
            source_sha256: shard::sha256_hex(src.as_bytes()),
            cases_sha256: std::sync::OnceLock::new(),
        };
        // Names and folders must be unique; each case must fit the domain's limits between
        // fields (run length, normalised load) once applied to the base. Grid points are
        // distinct by construction (distinct values on every axis, folders of long names made
        // distinct by their index), so only the explicit cases are kept for the check: an
        // explicit one is compared with the grid by reading its name back as a grid point
        // ([`Campaign::grid_index_of`]), and memory stays flat with the grid's size.
        let mut names: HashMap<String, usize> = HashMap::with_capacity(raw.case.len());
        let mut folders: HashMap<String, usize> = HashMap::with_capacity(raw.case.len());
        let grid_span = raw.grid.as_ref().map_or(0..0, |g| g.span());
        for i in 0..grid_len {
            let case = c.grid_case(i);
            check_case(&c.base, &case).map_err(|m| at(grid_span.clone(), format!("grid: {m}")))?;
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
            let mut case = Case {
                index,
                folder: folder_name(&name),
                name,
                values: rc.values.clone(),
                faults: None,
                expect: None,
            };
            // Its own faults and expectations, checked as a scenario's are, on the case's run
            // (a `load_rate` may stretch it), each error located at the case.
            if rc.fault.is_some() || rc.expect.is_some() {
                let run = apply(&c.base, &case);
                let faults: Vec<toml::Spanned<Fault>> = rc
                    .fault
                    .as_deref()
                    .unwrap_or(&run.faults)
                    .iter()
                    .map(|f| toml::Spanned::new(span.clone(), f.clone()))
                    .collect();
                let expects: Vec<toml::Spanned<Expect>> = rc
                    .expect
                    .as_deref()
                    .unwrap_or(&run.expect)
                    .iter()
                    .map(|e| toml::Spanned::new(span.clone(), e.clone()))
                    .collect();
                let loc =
                    |_: std::ops::Range<usize>, m: String| at(span.clone(), format!("case: {m}"));
                let (f, e) = crate::experiment::scenario::check_faults_and_expectations(
                    faults,
                    expects,
                    run.duration,
                    run.bus.bitrate,
                    &loc,
                )?;
                case.faults = Some(f);
                case.expect = Some(e);
            }
            if let Some(&other) = names
                .get(&case.name)
                .or(c.grid_index_of(&case.name).as_ref())
            {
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
            let grid_folder = c
                .grid_index_of(&case.folder)
                .filter(|&i| c.grid_case(i).folder == case.folder);
            if let Some(&other) = folders.get(&case.folder).or(grid_folder.as_ref()) {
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
        c.unsharded_len = c.len();
        Ok(c)
    }

    /// Number of cases.
    pub fn len(&self) -> usize {
        self.selection
            .as_ref()
            .map_or(self.grid_len + self.explicit.len(), Vec::len)
    }

    /// Only the cases named `names`, in the order given (`rig campaign --case`); a name that
    /// is no case of the campaign is an error naming it.
    pub fn select(mut self, names: &[String]) -> Result<Self, String> {
        if self.shard.count > 1 {
            return Err("select the cases before taking a shard".into());
        }
        let mut picked = Vec::with_capacity(names.len());
        for n in names {
            let i = self
                .explicit
                .iter()
                .position(|c| &c.name == n)
                .map(|j| self.grid_len + j)
                .or_else(|| self.grid_index_of(n))
                .ok_or_else(|| format!("campaign {:?} has no case named {n:?}", self.name))?;
            if !picked.contains(&i) {
                picked.push(i);
            }
        }
        self.selection = Some(picked);
        self.unsharded_len = self.len();
        self.cases_sha256 = std::sync::OnceLock::new();
        Ok(self)
    }

    /// The stable id of a case of this campaign ([`shard::case_id`]).
    pub fn id(&self, case: &Case) -> String {
        shard::case_id(&self.name, case)
    }

    /// Only the cases of `shard` (by their ids), in the order they had. Taken once, after
    /// any [`Campaign::select`]; a shard may hold no case.
    pub fn shard(mut self, shard: Shard) -> Self {
        let (mut selection, mut positions) = (Vec::new(), Vec::new());
        let mut all = sha2::Sha256::new();
        for p in 0..self.len() {
            let case = self.case(p);
            let id = self.id(&case);
            all.update(id.as_bytes());
            all.update(b"\n");
            if shard.holds(&id) {
                selection.push(case.index);
                positions.push(p);
            }
        }
        let all: String = all.finalize().iter().map(|b| format!("{b:02x}")).collect();
        self.cases_sha256 = std::sync::OnceLock::from(all);
        if shard.count > 1 {
            self.selection = Some(selection);
            self.positions = Some(positions);
        }
        self.shard = shard;
        self
    }

    /// SHA-256 of the campaign's case ids, one per line in campaign order, before any shard
    /// was taken: two folders with the same value ran shares of the same cases.
    pub fn cases_sha256(&self) -> &str {
        self.cases_sha256.get_or_init(|| {
            let mut all = sha2::Sha256::new();
            for case in self.cases() {
                all.update(self.id(&case).as_bytes());
                all.update(b"\n");
            }
            all.finalize().iter().map(|b| format!("{b:02x}")).collect()
        })
    }

    /// The position of case `i` (`i < len()`) in the campaign before a shard was taken: the
    /// order a merge puts the shards' results back in.
    pub fn position(&self, i: usize) -> usize {
        self.positions.as_ref().map_or(i, |p| p[i])
    }

    /// Number of cases before a shard was taken (after any `--case` selection).
    pub fn unsharded_len(&self) -> usize {
        self.unsharded_len
    }

    /// The parameters its cases set (grid axes and the explicit cases' keys), in [`KEYS`]
    /// order: the columns of its table.
    pub fn parameters(&self) -> Vec<String> {
        KEYS.iter()
            .filter(|k| {
                self.axes.iter().any(|(a, _)| a == *k)
                    || self.explicit.iter().any(|c| c.values.contains_key(**k))
            })
            .map(|k| (*k).to_string())
            .collect()
    }

    /// Whether there is no case (never for a campaign read from a file).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Case `i` (`i < len()`): grid points first, in mixed-radix order of the axes (the first
    /// axis varies fastest), then the explicit cases.
    pub fn case(&self, i: usize) -> Case {
        let i = self.selection.as_ref().map_or(i, |sel| sel[i]);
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
            folder: grid_folder_name(&name, index),
            name,
            values,
            faults: None,
            expect: None,
        }
    }

    /// The grid point named `name`, if there is one: the name read back as `key=value,…` in
    /// the grid's keys, each value found on its axis, and the point's name checked to be it.
    fn grid_index_of(&self, name: &str) -> Option<usize> {
        if self.grid_len == 0 {
            return None;
        }
        let mut given: BTreeMap<&str, f64> = BTreeMap::new();
        for part in name.split(',') {
            let (k, v) = part.split_once('=')?;
            if given.insert(k, v.parse::<f64>().ok()?).is_some() {
                return None;
            }
        }
        if given.len() != self.axes.len() {
            return None;
        }
        let (mut index, mut stride) = (0usize, 1usize);
        for (k, vs) in &self.axes {
            let v = given.get(k.as_str())?;
            let at = vs.iter().position(|x| x.to_bits() == v.to_bits())?;
            index += at * stride;
            stride *= vs.len();
        }
        (self.grid_case(index).name == name).then_some(index)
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
        let cl = ifoc_theory::ClosedLoop {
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

/// The folder of grid point `index` named `name`: `name` itself where [`folder_name`] keeps
/// it, otherwise the name made safe and cut as there, followed by `-g` and the index (not a
/// CRC: two grid points never share a folder, and the `g` keeps it apart from every explicit
/// case's folder, which ends in 8 hex digits when changed and is at most
/// [`MAX_FOLDER_CHARS`] long when not).
fn grid_folder_name(name: &str, index: usize) -> String {
    let f = folder_name(name);
    if f == name {
        return f;
    }
    let cut = f.len() - 9; // "-" and 8 hex digits
    format!("{}-g{index}", &f[..cut])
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
        s = crate::experiment::sweep::at_rate(&s, rate);
    }
    if let Some(f) = &case.faults {
        s.faults = f.clone();
    }
    if let Some(e) = &case.expect {
        s.expect = e.clone();
    }
    s
}

/// One expectation's outcome, as a campaign keeps it.
#[derive(Debug, Clone, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ExpectSummary {
    /// The check.
    pub kind: ExpectKind,
    /// Whether it held.
    pub pass: bool,
    /// What was compared.
    pub detail: String,
    /// The measured value, if any.
    #[serde(default)]
    pub measured: Option<f64>,
    /// The predicted or required value, if any.
    #[serde(default)]
    pub predicted: Option<f64>,
    /// The interval `measured` had to be in, if any.
    #[serde(default)]
    pub accepted: Option<[f64; 2]>,
}

/// One case's outcome, a line of `results.jsonl`: its full report is in its folder.
#[derive(Debug, Clone, Serialize, Deserialize, schemars::JsonSchema)]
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
    /// When it started (RFC 3339, UTC, whole seconds).
    #[serde(default)]
    pub started: Option<String>,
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
                    measured: e.measured,
                    predicted: e.predicted,
                    accepted: e.accepted,
                })
                .collect(),
            wall_s,
            started: None,
        }
    }
}

/// `campaign.json` as written (streamed by `results::Sink::finish`): the totals, the names of
/// the cases not run, then every case's summary. Described here for its JSON Schema.
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
pub struct CampaignFile {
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
    /// The campaign stopped before every case ran.
    pub interrupted: bool,
    /// Why a case could not run, which stopped the campaign there.
    pub aborted: Option<String>,
    /// The cases that did not run, in campaign order.
    pub not_run: Vec<String>,
    /// Wall time of the whole campaign (s); for a merge, its longest shard's.
    pub wall_s: f64,
    /// Cases run per wall second (`run / wall_s`).
    pub cases_per_s: f64,
    /// The process's peak resident memory (bytes), if the kernel says; for a merge, the
    /// largest of its shards' and the merge's own.
    pub peak_rss_bytes: Option<u64>,
    /// Every case that ran, in campaign order (the lines of `results.jsonl`).
    pub results: Vec<CaseSummary>,
}

/// The whole campaign's totals, as `campaign.json` begins with them (its per-case results are
/// on disk: `results.jsonl`, [`read_results`]).
#[derive(Debug, Clone)]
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
    /// The campaign was stopped (Ctrl-C, SIGTERM, or a case that could not run) before every
    /// case ran.
    pub interrupted: bool,
    /// Why a case could not run (the environment lacking the bus, bad input), which stopped
    /// the campaign there: the cases before it are reported, it and those after it are not run.
    pub aborted: Option<String>,
    /// The exit code of that case's error ([`crate::experiment::exit::of_error`]); 0 when none.
    pub aborted_code: u8,
    /// Number of cases that did not run: those from `first_not_run` on, in campaign order.
    pub not_run: usize,
    /// Index of the first case that did not run (`cases` if every case ran).
    pub first_not_run: usize,
    /// Wall time of the whole campaign (s).
    pub wall_s: f64,
    /// Cases run per wall second.
    pub cases_per_s: f64,
    /// What the terminal shows: the head of `summary.md` and at most 50 of its rows (every
    /// row if at most 50 ran, else the failed ones), and at most 20 names not run.
    pub digest: String,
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
    let mut eval = crate::experiment::checks::Evaluator::new(&s);
    let wall = std::time::Instant::now();
    let outcome = simulate(&s, &SimOptions { decimation }, |r| eval.push(r));
    let wall_s = wall.elapsed().as_secs_f64();
    eval.sim_events(&outcome.events);
    let extra = crate::cli::run_folder::SimFigures {
        realtime_factor: outcome.t_end / wall_s,
        sim: outcome,
        wall_s,
        peak_rss_bytes: None,
        run_id: crate::experiment::nodes::resolve(&s).plant.config.run,
        time_base: crate::experiment::trace::TimeBase::SIMULATED,
        recording: None,
    };
    eval.finish(
        crate::experiment::checks::RunMode::Sim,
        serde_json::to_value(extra).expect("the figures serialize"),
    )
}

/// Which cases keep their trace, time-series plot and `report.html` (and, over the bus, their telemetry
/// recording and bus logs) beside `report.json` and `summary.md`, which every case keeps.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Keep {
    /// The cases that failed or are not valid: what is needed to see why.
    #[default]
    Failed,
    /// Every case.
    All,
    /// None.
    None,
}

impl Keep {
    /// Whether a case that passed (`passed`) keeps its artefacts.
    pub fn keeps(self, passed: bool) -> bool {
        match self {
            Keep::All => true,
            Keep::Failed => !passed,
            Keep::None => false,
        }
    }
}

/// The files of a bus case's folder that only [`Keep`] keeps.
pub const BULKY_FILES: [&str; 6] = [
    "report.html",
    "trace.csv",
    "timeseries.svg",
    "telemetry.mcap",
    "bus.log",
    "bus-controller.log",
];

/// Writes a case's folder: its `report.json` and `summary.md`.
pub fn write_case(cases_dir: &Path, case: &Case, r: &RunReport) -> anyhow::Result<()> {
    use anyhow::Context;
    let d = cases_dir.join(&case.folder);
    std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
    std::fs::write(d.join("report.json"), serde_json::to_string_pretty(r)?)
        .with_context(|| format!("cannot write {}", d.display()))?;
    std::fs::write(
        d.join("summary.md"),
        crate::cli::run_folder::summary_markdown(r),
    )
    .with_context(|| format!("cannot write {}", d.display()))?;
    Ok(())
}

/// Results that may wait for an earlier, slower case, per thread: bounds memory whatever the
/// case count.
const WAITING_PER_THREAD: usize = 16;

/// Runs the cases on `threads` threads into `out`: `manifest.json` first, then each case's
/// folder under `out/cases` as it finishes, its summary streamed to `out/results.jsonl` in
/// campaign order, and at the end `campaign.json`, `summary.md`, `junit.xml` and `report.html`.
/// Calls `tick` after each case. Once `stop` is set, no new case starts: the report is marked
/// interrupted and lists the cases not run. A case that cannot be written ends the campaign
/// with that error.
pub fn run(
    c: &Campaign,
    threads: usize,
    decimation: u32,
    keep: Keep,
    out: Folder,
    stop: &AtomicBool,
    tick: impl Fn() + Sync,
) -> anyhow::Result<CampaignReport> {
    let cases_dir = out.path.join("cases");
    let settings = RunSettings {
        mode: "sim".into(),
        decimation: Some(decimation),
        time_scale: None,
        keep,
    };
    run_with(c, threads, out, settings, stop, tick, |case| {
        let whole = |case: &Case| {
            crate::cli::run_folder::run_sim(
                &apply(&c.base, case),
                decimation,
                &cases_dir.join(&case.folder),
            )
        };
        if keep == Keep::All {
            return whole(case);
        }
        let report = run_case(&c.base, case, decimation);
        if keep.keeps(report.passed) {
            // The case again, written whole (trace, plot, report, summary): the simulation is
            // deterministic, and the folder's report is the one returned.
            return whole(case);
        }
        write_case(&cases_dir, case, &report)?;
        Ok(report)
    })
}

/// Runs the cases over SocketCAN, one after another, each on fresh node processes (and a
/// gateway where the case has bus faults or a bitrate) on a bus checked idle, each case's folder the full
/// run folder of `rig run`. The results are written as [`run`] writes them.
pub fn run_on_bus(
    c: &Campaign,
    opts: &crate::realtime::supervise::RunOptions,
    keep: Keep,
    out: Folder,
    stop: &AtomicBool,
    tick: impl Fn() + Sync,
) -> anyhow::Result<CampaignReport> {
    let cases_dir = out.path.join("cases");
    std::fs::create_dir_all(&cases_dir)?;
    let settings = RunSettings {
        mode: "vcan".into(),
        decimation: None,
        time_scale: Some(opts.time_scale),
        keep,
    };
    run_with(c, 1, out, settings, stop, tick, |case| {
        let s = apply(&c.base, case);
        let mut o = opts.clone();
        o.out = cases_dir.join(&case.folder);
        let report = crate::cli::run_folder::run_bus(&s, &o)?;
        if !keep.keeps(report.passed) {
            for f in BULKY_FILES {
                let p = o.out.join(f);
                match std::fs::remove_file(&p) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => {
                        return Err(
                            anyhow::Error::new(e).context(format!("cannot remove {}", p.display()))
                        )
                    }
                }
            }
        }
        Ok(report)
    })
}

/// The campaign loop of every mode: `run_case` runs one case and writes its folder.
fn run_with(
    c: &Campaign,
    threads: usize,
    out: Folder,
    settings: RunSettings,
    stop: &AtomicBool,
    tick: impl Fn() + Sync,
    run_case: impl Fn(&Case) -> anyhow::Result<RunReport> + Sync,
) -> anyhow::Result<CampaignReport> {
    let t = std::time::Instant::now();
    let mut sink = results::Sink::create(out, &c.name)?;
    manifest::write_for(out.path, c, settings)?;
    let threads = threads.max(1);
    let (ran, error) = crate::experiment::parallel::for_each_ordered_until(
        c.len(),
        threads,
        WAITING_PER_THREAD * threads,
        stop,
        tick,
        |i| {
            let t = std::time::Instant::now();
            let started = humantime::format_rfc3339_seconds(std::time::SystemTime::now());
            let case = c.case(i);
            let report = run_case(&case)?;
            let mut summary = CaseSummary::of(case, &report, t.elapsed().as_secs_f64());
            summary.started = Some(started.to_string());
            Ok::<_, anyhow::Error>(summary)
        },
        |_, summary| sink.push(&summary?),
    );
    // A case that could not run stops the campaign there; what ran before it is written, with
    // the reason, and the caller exits with the error's code.
    match error {
        Some(e) => {
            // Reported: the cases handed on before the one that failed; that one and every
            // later one (some of which may have run beside it, their results dropped) not run.
            let why = format!("{e:#}");
            let pushed = sink.pushed();
            let mut r = sink.finish(c, pushed, t.elapsed().as_secs_f64(), Some(&why))?;
            r.aborted_code = crate::experiment::exit::of_error(&e);
            Ok(r)
        }
        None => sink.finish(c, ran, t.elapsed().as_secs_f64(), None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A case that cannot run (here the bus another run is using) stops the campaign, and what
    /// ran before it is written all the same, with the reason: campaign.json, summary.md and
    /// junit.xml, the rest listed as not run; the exit code is the error's (3: the
    /// environment).
    #[test]
    fn a_case_that_cannot_run_aborts_the_campaign_and_keeps_what_ran() {
        let p = write_tmp(
            "abort",
            "name = \"ab\"\nbase = \"base.toml\"\n\n[[case]]\nname = \"first\"\nkappa = 4.0\n\n[[case]]\nname = \"second\"\nkappa = 4.0\n\n[[case]]\nname = \"third\"\nkappa = 4.0\n",
        );
        let c = Campaign::from_file(&p).unwrap();
        let out = p.parent().unwrap().join("out");
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).unwrap();
        let stop = AtomicBool::new(false);
        let r = run_with(
            &c,
            1,
            Folder::at(&out),
            RunSettings {
                mode: "sim".into(),
                decimation: Some(10),
                time_scale: None,
                keep: Keep::Failed,
            },
            &stop,
            || {},
            |case| {
                if case.name == "second" {
                    return Err(anyhow::Error::new(crate::experiment::bus::BusBusy {
                        bus: "vcan0".into(),
                        total: 3,
                        seen: "CurrentCommand 3".into(),
                        window_ms: 300,
                    }));
                }
                let s = apply(&c.base, case);
                Ok(crate::experiment::checks::evaluate(
                    &s,
                    crate::experiment::checks::RunMode::Sim,
                    &[],
                    serde_json::Value::Null,
                ))
            },
        )
        .unwrap();
        assert_eq!((r.run, r.not_run, r.interrupted), (1, 2, true));
        assert_eq!(r.aborted_code, crate::experiment::exit::ENVIRONMENT);
        let why = r.aborted.as_deref().unwrap();
        assert!(why.contains("vcan0"), "{why}");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("campaign.json")).unwrap())
                .unwrap();
        assert!(json["aborted"].as_str().unwrap().contains("vcan0"));
        assert_eq!(json["not_run"], serde_json::json!(["second", "third"]));
        let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
        assert!(md.contains("**ABORTED**") && md.contains("second"), "{md}");
        let junit = std::fs::read_to_string(out.join("junit.xml")).unwrap();
        assert!(junit.contains("type=\"aborted\""), "{junit}");
        let html = std::fs::read_to_string(out.join("report.html")).unwrap();
        assert!(
            html.contains(
                "data-verdict=\"aborted\">ABORTED: 1 of 3 cases ran; the 2 others did not: "
            ) && html.contains("vcan0"),
            "{html}"
        );
        assert_eq!(html.matches("\"s\":\"not_run\"").count(), 2, "{html}");
    }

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
        let r = run(
            &c,
            2,
            10,
            Keep::default(),
            Folder::at(&out),
            &AtomicBool::new(false),
            || {},
        )
        .unwrap();
        assert_eq!(
            r.passed, 1,
            "κ = 2 has no fold, so its jump_up expectation fails"
        );
        assert!(!r.interrupted && r.not_run == 0 && r.run == 2 && r.first_not_run == 2);
        assert!(out.join("cases/ok/report.json").exists());
        assert!(out.join("cases/no-fold/summary.md").exists());
        let xml = std::fs::read_to_string(out.join("junit.xml")).unwrap();
        // Per case: its validity and its one expectation.
        assert!(
            xml.contains("tests=\"4\"") && xml.contains("failures=\"1\""),
            "{xml}"
        );
        let back: Vec<CaseSummary> = read_results(&out).unwrap().map(Result::unwrap).collect();
        let names: Vec<&str> = back.iter().map(|r| r.case.name.as_str()).collect();
        assert_eq!(names, ["ok", "no-fold"], "in campaign order");
        assert!(back[0].passed && !back[1].passed);
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("campaign.json")).unwrap())
                .unwrap();
        assert_eq!(v["results"].as_array().unwrap().len(), 2);
        assert_eq!(v["results"][1]["case"]["name"], "no-fold");
        assert_eq!(
            (v["passed"].as_u64(), v["interrupted"].as_bool()),
            (Some(1), Some(false))
        );
        assert_eq!(v["not_run"].as_array().map(Vec::len), Some(0));
        // The bodies written aside are gone.
        let hidden: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|n| n.starts_with('.'))
            .collect();
        assert!(hidden.is_empty(), "{hidden:?}");
        assert!(r.digest.contains("| no-fold | **FAIL** |"), "{}", r.digest);
    }

    #[test]
    fn a_stopped_campaign_lists_what_did_not_run() {
        let p = write_tmp(
            "stop",
            "base = \"base.toml\"\n[grid]\nkappa = [3.5, 4.0, 4.5]\n",
        );
        let c = Campaign::from_file(&p).unwrap();
        let out = p.parent().unwrap().join("out");
        let r = run(
            &c,
            1,
            10,
            Keep::default(),
            Folder::at(&out),
            &AtomicBool::new(true),
            || {},
        )
        .unwrap();
        assert!(r.interrupted && r.run == 0 && r.passed == 0 && !r.all_passed());
        assert_eq!((r.not_run, r.first_not_run), (3, 0));
        let xml = std::fs::read_to_string(out.join("junit.xml")).unwrap();
        assert!(
            xml.contains("errors=\"3\"") && xml.contains("not run"),
            "{xml}"
        );
        let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
        assert!(
            md.contains("INTERRUPTED") && md.contains("- kappa=4.5"),
            "{md}"
        );
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("campaign.json")).unwrap())
                .unwrap();
        assert_eq!(v["not_run"][2], "kappa=4.5");
        assert_eq!(v["results"].as_array().map(Vec::len), Some(0));
        // The page says so, and lists every case as not run, with its parameter.
        let html = std::fs::read_to_string(out.join("report.html")).unwrap();
        assert!(
            html.contains("data-verdict=\"interrupted\">INTERRUPTED: 0 of 3 cases ran"),
            "{html}"
        );
        assert_eq!(html.matches("\"s\":\"not_run\"").count(), 3, "{html}");
        assert!(html.contains("\"v\":{\"kappa\":4.5}"), "{html}");
        assert!(html.contains("\"parameters\":[\"kappa\"]"), "{html}");
    }

    #[test]
    fn an_invalid_case_fails_in_junit_and_odd_names_stay_well_formed() {
        let dir = std::env::temp_dir().join(format!("ifoc-campaign-{}-sink", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let p = write_tmp(
            "sink",
            "base = \"base.toml\"\n[[case]]\nname = \"x\"\nkappa = 4.0\n",
        );
        let mut c = Campaign::from_file(&p).unwrap();
        c.name = "c <&> \"q\" \u{1}".into();
        let case = Case {
            index: 0,
            name: "a|b <x> & \"y\" \u{7}".into(),
            folder: "x".into(),
            values: BTreeMap::new(),
            faults: None,
            expect: None,
        };
        let mut sink = results::Sink::create(Folder::at(&dir), &c.name).unwrap();
        let mut case = case;
        case.values.insert("kappa".into(), 4.5);
        sink.push(&CaseSummary {
            case,
            passed: false,
            invalid: Some("diverged at t = 1 s: w = NaN".into()),
            load_up_nm: None,
            jumps: 0,
            first_jump_nm: None,
            expectations: vec![ExpectSummary {
                kind: ExpectKind::JumpUp,
                pass: false,
                detail: "no jump in [1, 2] s <>&".into(),
                measured: Some(0.75),
                predicted: Some(0.8),
                accepted: Some([0.78, 0.84]),
            }],
            wall_s: f64::NAN,
            started: Some("2026-12-17T10:00:00Z".into()),
        })
        .unwrap();
        let r = sink.finish(&c, 1, 1.0, None).unwrap();
        assert!(!r.all_passed() && r.run == 1 && r.passed == 0);
        let xml = std::fs::read_to_string(dir.join("junit.xml")).unwrap();
        assert!(
            xml.contains("tests=\"2\"")
                && xml.contains("failures=\"2\"")
                && xml.contains("not valid")
                && xml.contains("<testsuite name=\"a|b &lt;x&gt; &amp; &quot;y&quot; \u{FFFD}\"")
                && !xml.contains('\u{7}'),
            "{xml}"
        );
        // The case's parameters, start and host; failures typed, with the measured, predicted
        // and accepted values in their body; the artefacts attached; no dot in a class name
        // but the one between the campaign and the case.
        assert!(
            xml.contains("<property name=\"kappa\" value=\"4.5\"/>"),
            "{xml}"
        );
        assert!(xml.contains("timestamp=\"2026-12-17T10:00:00\""), "{xml}");
        assert!(xml.contains(" hostname=\""), "{xml}");
        assert!(
            xml.contains("<failure type=\"JumpUp\" message=\"no jump in [1, 2] s &lt;&gt;&amp;\">"),
            "{xml}"
        );
        assert!(
            xml.contains("measured: 0.75\npredicted: 0.8\naccepted: [0.78, 0.84]"),
            "{xml}"
        );
        assert!(xml.contains("<failure type=\"invalid\""), "{xml}");
        assert!(xml.contains("[[ATTACHMENT|"), "{xml}");
        assert!(xml.contains("cases/x/report.json]]"), "{xml}");
        for cls in xml.split("classname=\"").skip(1) {
            let cls = &cls[..cls.find('"').unwrap()];
            assert_eq!(cls.matches('.').count(), 1, "{cls}");
        }
        // Well-formed: every element read back by an XML parser.
        let mut reader = quick_xml::Reader::from_str(&xml);
        let mut cases = 0;
        loop {
            match reader.read_event().unwrap() {
                quick_xml::events::Event::Start(e) | quick_xml::events::Event::Empty(e)
                    if e.name().as_ref() == b"testcase" =>
                {
                    cases += 1
                }
                quick_xml::events::Event::Eof => break,
                _ => {}
            }
        }
        assert_eq!(cases, 2);
        let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
        assert!(
            md.contains("| a\\|b <x>"),
            "a | in a name is escaped in the table: {md}"
        );
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("campaign.json")).unwrap())
                .unwrap();
        assert!(v["results"][0]["wall_s"].is_null(), "a NaN is null in JSON");
        // report.html: the names only inside the JSON block, `<` and `>` escaped there; the
        // campaign's name escaped in the head; the case shown as not valid.
        let html = std::fs::read_to_string(dir.join("report.html")).unwrap();
        assert!(!html.contains("<x>") && !html.contains("<&>"), "{html}");
        assert!(
            html.contains("campaign c &lt;&amp;&gt; &quot;q&quot;"),
            "{html}"
        );
        assert!(
            html.contains("\"n\":\"a|b \\u003cx\\u003e \\u0026 \\\"y\\\""),
            "{html}"
        );
        assert!(html.contains("\"s\":\"invalid\""), "{html}");
        assert!(html.contains("<td class=\"num\">1</td><td class=\"num\">1</td><td class=\"num\">0</td><td class=\"num\">1</td><td class=\"num\">1</td><td class=\"num\">0</td>"), "counts: cases, run, passed, failed, not valid, not run: {html}");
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
    fn long_grid_names_get_distinct_folders_and_explicit_cases_are_checked_against_the_grid() {
        // Names that share their first 96 characters: only the index tells the folders apart.
        let speeds = (1..=9)
            .map(|d| format!("100.12345678901{d}"))
            .collect::<Vec<_>>()
            .join(", ");
        let p = write_tmp(
            "long",
            &format!("base = \"base.toml\"\n[grid]\nkappa = [3.1234567890123457]\nu2_0 = [3.1234567890123457]\nkp = [0.09876543210987654]\nki = [1.9876543210987654]\nspeed_ref = [{speeds}]\nc1 = [13.671234567, 13.681234567, 13.691234567]\n"),
        );
        let c = Campaign::from_file(&p).unwrap();
        let folders: std::collections::HashSet<String> = c.cases().map(|c| c.folder).collect();
        assert_eq!(folders.len(), 27, "{folders:?}");
        assert!(
            folders
                .iter()
                .all(|f| f.len() <= MAX_FOLDER_CHARS + 5 && f.contains("-g")),
            "{folders:?}"
        );
        let prefixes: std::collections::HashSet<&str> =
            folders.iter().map(|f| &f[..MAX_FOLDER_CHARS]).collect();
        assert_eq!(
            prefixes.len(),
            1,
            "the test's names share their first 96 characters"
        );
        for i in [0, 13, 26] {
            assert_eq!(c.grid_index_of(&c.case(i).name), Some(i));
        }
        assert_eq!(c.grid_index_of("kappa=3.5,u2_0=3.5"), None);
        // An explicit case named as a grid point (values written otherwise) is refused.
        let p = write_tmp(
            "dup-grid",
            "base = \"base.toml\"\n[grid]\nkappa = [3.5, 4.0]\nu2_0 = [3.0, 4.0]\n[[case]]\nname = \"kappa=4,u2_0=3\"\nkappa = 1.0\n",
        );
        let e = Campaign::from_file(&p).unwrap_err();
        assert!(
            e.message.contains("two cases are named \"kappa=4,u2_0=3\"")
                && e.message.contains("case 1, a grid point"),
            "{e}"
        );
        // The same with a one-axis grid.
        let p = write_tmp(
            "dup-folder",
            "base = \"base.toml\"\n[grid]\nkappa = [3.5, 4.0]\n[[case]]\nname = \"kappa=4\"\nkappa = 1.0\n",
        );
        assert!(Campaign::from_file(&p)
            .unwrap_err()
            .message
            .contains("two cases are named"));
        let p = write_tmp(
            "ok-near",
            "base = \"base.toml\"\n[grid]\nkappa = [3.5, 4.0]\n[[case]]\nname = \"kappa=4.5\"\nkappa = 1.0\n[[case]]\nname = \"kappa=4,x=1\"\nkappa = 1.0\n",
        );
        assert_eq!(Campaign::from_file(&p).unwrap().len(), 4);
    }

    #[test]
    fn a_case_may_bring_its_own_faults_and_expectations_checked_as_a_scenario_s() {
        let p = write_tmp(
            "case-faults",
            "base = \"base.toml\"\n[[case]]\nname = \"drop\"\nkappa = 1.0\n[[case.fault]]\nkind = \"drop_frames\"\ntarget = \"command\"\nat = 1.0\nduration = 0.1\n[[case.expect]]\nkind = \"safe_state\"\nfault = 0\nnode = \"plant\"\nwithin = 0.025\n\n[[case]]\nname = \"plain\"\nkappa = 4.0\n",
        );
        let c = Campaign::from_file(&p).unwrap();
        let drop = apply(&c.base, &c.case(0));
        assert_eq!(drop.faults.len(), 1);
        assert_eq!(drop.expect.len(), 1, "the base's expectations are replaced");
        assert_eq!(drop.expect[0].kind, ExpectKind::SafeState);
        let plain = apply(&c.base, &c.case(1));
        assert_eq!(
            plain.expect, c.base.expect,
            "a case without its own keeps the base's"
        );
        let e = Campaign::from_file(&write_tmp(
            "case-faults-bad",
            "base = \"base.toml\"\n\n[[case]]\nname = \"x\"\n[[case.expect]]\nkind = \"safe_state\"\nfault = 0\nnode = \"plant\"\nwithin = 0.1\n",
        ))
        .unwrap_err();
        assert!(
            e.message
                .contains("case: fault = 0, but the scenario has 0 [[fault]] entries")
                && e.line == 3,
            "{e}"
        );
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
