//! `rig campaign merge DIR…`: the folders of a campaign's shards made into the folder the whole
//! campaign would have written.
//!
//! The merge refuses, naming the folders, unless every folder was written by the same rig
//! (version and commit), from the same campaign file and base scenario (SHA-256), with the same
//! settings, and the shards are `1/N … N/N` exactly once each: a shard missing, given twice, from
//! another campaign file or split another way is an error before anything is written. Each
//! shard's cases are checked against its manifest (every case in its shard by its id, results
//! in the order listed), and the union against the whole campaign's case ids
//! (`campaign_cases_sha256`), so the merge covers the campaign exactly once.
//!
//! The results are then streamed, case by case in campaign order, through the same writer a
//! campaign uses ([`super::results`]): `results.jsonl`, `campaign.json`, `summary.md`,
//! `junit.xml` and `report.html` are those of the unsharded run but for times, hosts and paths.
//! Each case's folder is hard-linked (copied across file systems) into the merged `cases/`.
//! A shard that was interrupted or aborted makes the merge interrupted, its cases not run
//! listed as a campaign lists them.

use super::manifest::{self, Manifest, ManifestCase, ManifestHead, MergedShard};
use super::results::{Folder, Sink, Whole};
use super::{CampaignReport, Case, CaseSummary, Shard};
use anyhow::{bail, Context};
use std::collections::BinaryHeap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

/// The head of a shard's `campaign.json` (its results are skipped as they are read).
#[derive(serde::Deserialize)]
struct Totals {
    wall_s: f64,
    #[serde(default)]
    peak_rss_bytes: Option<u64>,
    #[serde(default)]
    aborted: Option<String>,
    run: usize,
}

struct Part {
    dir: PathBuf,
    manifest: Manifest,
    totals: Totals,
}

fn read_part(dir: &Path) -> anyhow::Result<Part> {
    let manifest = manifest::read(dir)?;
    let p = dir.join("campaign.json");
    let f = std::fs::File::open(&p).with_context(|| {
        format!(
            "{}: no campaign.json: the shard did not finish (its folder is written whole at its end)",
            dir.display()
        )
    })?;
    let totals: Totals = serde_json::from_reader(BufReader::new(f))
        .with_context(|| format!("{}: not a campaign.json", p.display()))?;
    Ok(Part {
        dir: dir.to_path_buf(),
        manifest,
        totals,
    })
}

/// What must be equal in every shard of one campaign, with its name in messages.
fn same(parts: &[Part]) -> anyhow::Result<()> {
    let first = &parts[0];
    let a = &first.manifest;
    for p in &parts[1..] {
        let b = &p.manifest;
        let differ = |what: &str, x: String, y: String| -> anyhow::Result<()> {
            if x != y {
                bail!(
                    "{} and {} are not shards of one campaign run: {what} differs ({x} against {y})",
                    first.dir.display(),
                    p.dir.display()
                );
            }
            Ok(())
        };
        differ("the rig", a.rig.label(), b.rig.label())?;
        differ(
            "the campaign file (SHA-256)",
            format!("{} {}", a.campaign.file.display(), a.campaign.sha256),
            format!("{} {}", b.campaign.file.display(), b.campaign.sha256),
        )?;
        differ(
            "the base scenario (SHA-256)",
            format!("{} {}", a.campaign.base.display(), a.campaign.base_sha256),
            format!("{} {}", b.campaign.base.display(), b.campaign.base_sha256),
        )?;
        differ(
            "the campaign's name",
            a.campaign.name.clone(),
            b.campaign.name.clone(),
        )?;
        differ(
            "the settings",
            serde_json::to_string(&a.settings)?,
            serde_json::to_string(&b.settings)?,
        )?;
        differ(
            "the campaign's cases (a --case selection?)",
            format!("{} cases {}", a.campaign_cases, a.campaign_cases_sha256),
            format!("{} cases {}", b.campaign_cases, b.campaign_cases_sha256),
        )?;
        differ(
            "the shard count",
            a.shard.count.to_string(),
            b.shard.count.to_string(),
        )?;
    }
    Ok(())
}

/// Each shard `1..=N` exactly once.
fn one_of_each(parts: &[Part]) -> anyhow::Result<()> {
    let n = parts[0].manifest.shard.count as usize;
    let mut by_index: Vec<Vec<&Path>> = vec![Vec::new(); n];
    for p in parts {
        let k = p.manifest.shard.index as usize;
        if k == 0 || k > n {
            bail!(
                "{}: shard {} is not one of 1..{n}",
                p.dir.display(),
                p.manifest.shard.label()
            );
        }
        by_index[k - 1].push(&p.dir);
    }
    let twice: Vec<String> = by_index
        .iter()
        .enumerate()
        .filter(|(_, d)| d.len() > 1)
        .map(|(k, d)| {
            format!(
                "shard {}/{n} is given {} times ({})",
                k + 1,
                d.len(),
                d.iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
        .collect();
    if !twice.is_empty() {
        bail!("{}", twice.join("; "));
    }
    let missing: Vec<String> = by_index
        .iter()
        .enumerate()
        .filter(|(_, d)| d.is_empty())
        .map(|(k, _)| format!("{}/{n}", k + 1))
        .collect();
    if !missing.is_empty() {
        let given: Vec<String> = by_index
            .iter()
            .enumerate()
            .filter(|(_, d)| !d.is_empty())
            .map(|(k, d)| format!("{}/{n} ({})", k + 1, d[0].display()))
            .collect();
        bail!(
            "shard{} {} {} missing: the folders given hold {}",
            if missing.len() == 1 { "" } else { "s" },
            missing.join(", "),
            if missing.len() == 1 { "is" } else { "are" },
            given.join(", ")
        );
    }
    Ok(())
}

/// Every case in its shard, each position once, and the union the whole campaign.
fn covers(parts: &[Part]) -> anyhow::Result<()> {
    let m0 = &parts[0].manifest;
    let total = m0.campaign_cases;
    let mut ids: Vec<Option<u64>> = vec![None; total];
    for p in parts {
        let m = &p.manifest;
        for c in &m.cases {
            let bad = c.id.len() != super::shard::ID_DIGITS
                || !c.id.bytes().all(|b| b.is_ascii_hexdigit());
            if bad {
                bail!(
                    "{}: case {:?} has no valid id",
                    p.dir.display(),
                    c.case.name
                );
            }
            if !m.shard.holds(&c.id) {
                bail!(
                    "{}: case {:?} (id {}) is not in shard {}: the folder was split another way",
                    p.dir.display(),
                    c.case.name,
                    c.id,
                    m.shard.label()
                );
            }
            let f = &c.case.folder;
            if f.is_empty() || f == "." || f == ".." || f.contains(['/', '\0']) {
                bail!(
                    "{}: case {:?} has the folder {f:?}, which is no plain folder name",
                    p.dir.display(),
                    c.case.name
                );
            }
            if c.position >= total {
                bail!(
                    "{}: case {:?} is at position {}, beyond the campaign's {total} cases",
                    p.dir.display(),
                    c.case.name,
                    c.position
                );
            }
            let v = u64::from_str_radix(&c.id, 16)?;
            if ids[c.position].replace(v).is_some() {
                bail!(
                    "{}: case {:?} (position {}) is in two shards",
                    p.dir.display(),
                    c.case.name,
                    c.position
                );
            }
        }
    }
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    for (pos, id) in ids.iter().enumerate() {
        let Some(id) = id else {
            bail!("no shard holds the case at position {pos} of the campaign's {total}");
        };
        h.update(format!("{id:016x}\n").as_bytes());
    }
    let got: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
    if got != m0.campaign_cases_sha256 {
        bail!(
            "the shards' cases are not the campaign's: their ids hash to {got}, the campaign's to {}",
            m0.campaign_cases_sha256
        );
    }
    Ok(())
}

/// Raises the soft limit of open files to the hard one if `n` shards' files need it.
fn open_files_for(n: usize) -> anyhow::Result<()> {
    use nix::sys::resource::{getrlimit, setrlimit, Resource};
    let want = n as u64 + 64;
    let (soft, hard) = getrlimit(Resource::RLIMIT_NOFILE)?;
    if want <= soft {
        return Ok(());
    }
    if want > hard {
        bail!(
            "{n} shards need {want} open files at once, beyond this process's limit of {hard} (ulimit -Hn); merge fewer, larger shards"
        );
    }
    setrlimit(Resource::RLIMIT_NOFILE, hard, hard)?;
    Ok(())
}

/// Hard-links (or, across file systems, copies) the folder `from` to `to`, recursively.
fn link_tree(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::create_dir(to).with_context(|| format!("cannot create {}", to.display()))?;
    for e in std::fs::read_dir(from).with_context(|| format!("cannot read {}", from.display()))? {
        let e = e?;
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if e.file_type()?.is_dir() {
            link_tree(&src, &dst)?;
        } else if std::fs::hard_link(&src, &dst).is_err() {
            std::fs::copy(&src, &dst)
                .with_context(|| format!("cannot copy {} to {}", src.display(), dst.display()))?;
        }
    }
    Ok(())
}

/// A shard's results, each paired with its manifest case.
struct Stream<'a> {
    part: &'a Part,
    lines: std::io::Lines<BufReader<std::fs::File>>,
    next: usize,
    path: PathBuf,
}

impl Stream<'_> {
    /// The next result and its position; `None` at the end of the shard's results.
    fn pull(&mut self) -> anyhow::Result<Option<(usize, CaseSummary)>> {
        let Some(line) = self.lines.next() else {
            return Ok(None);
        };
        let line = line.with_context(|| format!("cannot read {}", self.path.display()))?;
        let at = self.next + 1;
        let cr: CaseSummary = serde_json::from_str(&line)
            .with_context(|| format!("{}:{at}: not a case summary", self.path.display()))?;
        let Some(mc) = self.part.manifest.cases.get(self.next) else {
            bail!(
                "{}:{at}: more results than the {} cases its manifest lists",
                self.path.display(),
                self.part.manifest.cases.len()
            );
        };
        if mc.case != cr.case {
            bail!(
                "{}:{at}: case {:?}, but the manifest lists {:?} there",
                self.path.display(),
                cr.case.name,
                mc.case.name
            );
        }
        self.next += 1;
        Ok(Some((mc.position, cr)))
    }
}

/// Merges the shard folders `dirs` into `out` (a staging folder, named `out.shown` in the files).
pub fn merge(dirs: &[PathBuf], out: Folder) -> anyhow::Result<CampaignReport> {
    if dirs.is_empty() {
        bail!("no shard folder given");
    }
    let t = std::time::Instant::now();
    let mut parts = Vec::with_capacity(dirs.len());
    for d in dirs {
        parts.push(read_part(d)?);
    }
    same(&parts)?;
    one_of_each(&parts)?;
    covers(&parts)?;
    // One open results.jsonl per shard at a time: room for them under the open-file limit.
    open_files_for(parts.len())?;
    parts.sort_by_key(|p| p.manifest.shard.index);
    let m0 = parts[0].manifest.clone();

    std::fs::create_dir_all(out.path.join("cases"))
        .with_context(|| format!("cannot create {}", out.path.join("cases").display()))?;
    let mut sink = Sink::create(out, &m0.campaign.name)?;
    let mut streams = Vec::with_capacity(parts.len());
    for p in &parts {
        let path = p.dir.join("results.jsonl");
        let f = std::fs::File::open(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        streams.push(Stream {
            part: p,
            lines: BufReader::new(f).lines(),
            next: 0,
            path,
        });
    }
    // The shards' results in campaign order: a heap of each stream's next result.
    let mut heap = BinaryHeap::new();
    let mut held: Vec<Option<CaseSummary>> = (0..streams.len()).map(|_| None).collect();
    for (k, s) in streams.iter_mut().enumerate() {
        if let Some((pos, cr)) = s.pull()? {
            heap.push(std::cmp::Reverse((pos, k)));
            held[k] = Some(cr);
        }
    }
    while let Some(std::cmp::Reverse((_, k))) = heap.pop() {
        let cr = held[k]
            .take()
            .expect("a result is held for each heap entry");
        let from = streams[k].part.dir.join("cases").join(&cr.case.folder);
        let to = out.path.join("cases").join(&cr.case.folder);
        if to.exists() {
            bail!(
                "two shards' cases share the folder cases/{}",
                cr.case.folder
            );
        }
        if from.is_dir() {
            link_tree(&from, &to)?;
        }
        sink.push(&cr)?;
        if let Some((pos, next)) = streams[k].pull()? {
            heap.push(std::cmp::Reverse((pos, k)));
            held[k] = Some(next);
        }
    }
    // Every shard's results are in; what its manifest lists beyond them did not run.
    let mut not_run: Vec<&ManifestCase> = Vec::new();
    for s in &streams {
        if s.next != s.part.totals.run {
            bail!(
                "{}: results.jsonl holds {} cases, its campaign.json says {} ran",
                s.part.dir.display(),
                s.next,
                s.part.totals.run
            );
        }
        not_run.extend(&s.part.manifest.cases[s.next..]);
    }
    not_run.sort_by_key(|c| c.position);
    let aborted: Vec<String> = parts
        .iter()
        .filter_map(|p| {
            p.totals
                .aborted
                .as_ref()
                .map(|why| format!("shard {}: {why}", p.manifest.shard.label()))
        })
        .collect();
    let aborted = (!aborted.is_empty()).then(|| aborted.join("; "));
    let wall_s = parts.iter().map(|p| p.totals.wall_s).fold(0.0, f64::max);
    let whole = Whole {
        name: &m0.campaign.name,
        base: &m0.campaign.base,
        cases: m0.campaign_cases,
        parameters: m0.parameters.clone(),
        peak_rss_bytes: parts.iter().filter_map(|p| p.totals.peak_rss_bytes).max(),
    };
    let not_run_cases = || -> Box<dyn Iterator<Item = Case> + '_> {
        Box::new(not_run.iter().map(|c| c.case.clone()))
    };

    // The merged folder's manifest: the whole campaign, and the shards it came from.
    let mut all: Vec<&ManifestCase> = parts.iter().flat_map(|p| &p.manifest.cases).collect();
    all.sort_by_key(|c| c.position);
    let head = ManifestHead {
        rig: m0.rig.clone(),
        campaign: m0.campaign.clone(),
        settings: m0.settings.clone(),
        parameters: m0.parameters.clone(),
        campaign_cases: m0.campaign_cases,
        campaign_cases_sha256: m0.campaign_cases_sha256.clone(),
        shard: Shard {
            index: 1,
            count: 1,
            source: format!("merged from {} shards", parts.len()),
        },
        host: manifest::hostname(),
        merged_from: parts
            .iter()
            .map(|p| MergedShard {
                folder: p.dir.clone(),
                shard: p.manifest.shard.clone(),
                host: p.manifest.host.clone(),
                wall_s: p.totals.wall_s,
                run: p.totals.run,
            })
            .collect(),
    };
    manifest::write(out.path, &head, all.into_iter().cloned())?;
    let r = sink.finish_with(&whole, &not_run_cases, wall_s, aborted.as_deref())?;
    tracing::info!(
        shards = parts.len(),
        cases = r.cases,
        run = r.run,
        merge_s = t.elapsed().as_secs_f64(),
        "campaign merged"
    );
    Ok(r)
}
