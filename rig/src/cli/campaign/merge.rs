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

use super::manifest::{self, ManifestCase, ManifestHead, ManifestWriter, MergedShard};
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

/// What a merge keeps of one case of a shard's manifest: 24 bytes, whatever the case holds.
#[derive(Clone, Copy)]
struct Entry {
    /// Its position in the whole campaign.
    position: usize,
    /// Its id.
    id: u64,
    /// A fingerprint of the whole case as the manifest lists it, to check its result against.
    whole: u64,
}

/// A fingerprint of a case whole (its JSON text hashed): equal cases, equal fingerprints.
fn fingerprint(c: &Case) -> anyhow::Result<u64> {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    serde_json::to_string(c)?.hash(&mut h);
    Ok(h.finish())
}

struct Part {
    dir: PathBuf,
    head: ManifestHead,
    totals: Totals,
    /// The manifest's cases, in its order.
    entries: Vec<Entry>,
}

/// Reads a shard folder's manifest (streamed: a case costs its [`Entry`]) and the totals of its
/// `campaign.json`. What a case alone shows wrong (no valid id, no plain folder name) is
/// refused here; what needs the whole manifest, by [`covers`].
fn read_part(dir: &Path) -> anyhow::Result<Part> {
    let mut entries = Vec::new();
    let (head, _) = manifest::scan(dir, |c| {
        let bad =
            c.id.len() != super::shard::ID_DIGITS || !c.id.bytes().all(|b| b.is_ascii_hexdigit());
        if bad {
            bail!("{}: case {:?} has no valid id", dir.display(), c.case.name);
        }
        let f = &c.case.folder;
        if f.is_empty() || f == "." || f == ".." || f.contains(['/', '\0']) {
            bail!(
                "{}: case {:?} has the folder {f:?}, which is no plain folder name",
                dir.display(),
                c.case.name
            );
        }
        entries.push(Entry {
            position: c.position,
            id: u64::from_str_radix(&c.id, 16)?,
            whole: fingerprint(&c.case)?,
        });
        Ok(())
    })?;
    let p = dir.join("campaign.json");
    let f = std::fs::File::open(&p).with_context(|| {
        format!(
            "{}: no campaign.json: the shard did not finish (its folder is written whole at its end)",
            dir.display()
        )
    })?;
    let totals: Totals = serde_json::from_reader(BufReader::new(f))
        .with_context(|| format!("{}: not a campaign.json", p.display()))?;
    entries.shrink_to_fit();
    Ok(Part {
        dir: dir.to_path_buf(),
        head,
        totals,
        entries,
    })
}

/// What must be equal in every shard of one campaign, with its name in messages.
fn same(parts: &[Part]) -> anyhow::Result<()> {
    let first = &parts[0];
    let a = &first.head;
    for p in &parts[1..] {
        let b = &p.head;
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
    let n = parts[0].head.shard.count as usize;
    let mut by_index: Vec<Vec<&Path>> = vec![Vec::new(); n];
    for p in parts {
        let k = p.head.shard.index as usize;
        if k == 0 || k > n {
            bail!(
                "{}: shard {} is not one of 1..{n}",
                p.dir.display(),
                p.head.shard.label()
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

/// Every case in its shard, each position once, and the union the whole campaign. Returns the
/// whole campaign's ids by position.
fn covers(parts: &[Part]) -> anyhow::Result<Vec<u64>> {
    let m0 = &parts[0].head;
    let total = m0.campaign_cases;
    // u64::MAX: no shard holds the position yet (an id is 16 hex digits of a SHA-256, so it can
    // be that value only if the hash is; then the check below reports it as missing).
    let mut ids: Vec<u64> = vec![u64::MAX; total];
    for p in parts {
        let m = &p.head;
        for e in &p.entries {
            let id = format!("{:016x}", e.id);
            if !m.shard.holds(&id) {
                bail!(
                    "{}: the case at position {} (id {id}) is not in shard {}: the folder was split another way",
                    p.dir.display(),
                    e.position,
                    m.shard.label()
                );
            }
            if e.position >= total {
                bail!(
                    "{}: a case (id {id}) is at position {}, beyond the campaign's {total} cases",
                    p.dir.display(),
                    e.position
                );
            }
            if std::mem::replace(&mut ids[e.position], e.id) != u64::MAX {
                bail!(
                    "{}: the case at position {} (id {id}) is in two shards",
                    p.dir.display(),
                    e.position
                );
            }
        }
    }
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    for (pos, id) in ids.iter().enumerate() {
        if *id == u64::MAX {
            bail!("no shard holds the case at position {pos} of the campaign's {total}");
        }
        h.update(format!("{id:016x}\n").as_bytes());
    }
    let got: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
    if got != m0.campaign_cases_sha256 {
        bail!(
            "the shards' cases are not the campaign's: their ids hash to {got}, the campaign's to {}",
            m0.campaign_cases_sha256
        );
    }
    Ok(ids)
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

/// What a shard gives next, in campaign order.
enum Item {
    /// A case's result.
    Ran(CaseSummary),
    /// Past its results (a shard that was interrupted or aborted), a case that did not run.
    NotRun(Case),
}

/// A shard's results, each checked against its manifest's case, then the cases that did not run.
struct Stream<'a> {
    part: &'a Part,
    lines: std::io::Lines<BufReader<std::fs::File>>,
    /// Results read so far.
    next: usize,
    path: PathBuf,
    /// The manifest's cases beyond the results, read once the results end.
    tail: Option<std::vec::IntoIter<(usize, Case)>>,
}

impl Stream<'_> {
    /// The next item and its position; `None` at the end of the shard.
    fn pull(&mut self) -> anyhow::Result<Option<(usize, Item)>> {
        if let Some(t) = self.tail.as_mut() {
            return Ok(t.next().map(|(pos, c)| (pos, Item::NotRun(c))));
        }
        let Some(line) = self.lines.next() else {
            self.read_tail()?;
            return self.pull();
        };
        let line = line.with_context(|| format!("cannot read {}", self.path.display()))?;
        let at = self.next + 1;
        let cr: CaseSummary = serde_json::from_str(&line)
            .with_context(|| format!("{}:{at}: not a case summary", self.path.display()))?;
        let entries = &self.part.entries;
        let Some(e) = entries.get(self.next) else {
            bail!(
                "{}:{at}: more results than the {} cases its manifest lists",
                self.path.display(),
                entries.len()
            );
        };
        if fingerprint(&cr.case)? != e.whole {
            bail!(
                "{}:{at}: case {:?} is not the case its manifest lists there (position {})",
                self.path.display(),
                cr.case.name,
                e.position
            );
        }
        self.next += 1;
        Ok(Some((e.position, Item::Ran(cr))))
    }

    /// At the end of the results: checks their count against `campaign.json`, and reads the
    /// manifest's cases beyond them (those of a shard that did not finish) again.
    fn read_tail(&mut self) -> anyhow::Result<()> {
        let part = self.part;
        if self.next != part.totals.run {
            bail!(
                "{}: results.jsonl holds {} cases, its campaign.json says {} ran",
                part.dir.display(),
                self.next,
                part.totals.run
            );
        }
        let mut tail = Vec::new();
        if self.next < part.entries.len() {
            let mut i = 0;
            manifest::scan(&part.dir, |c| {
                if i >= self.next {
                    let same = part
                        .entries
                        .get(i)
                        .is_some_and(|e| e.position == c.position);
                    if !same || fingerprint(&c.case)? != part.entries[i].whole {
                        bail!(
                            "{}: its manifest changed during the merge",
                            part.dir.display()
                        );
                    }
                    tail.push((c.position, c.case));
                }
                i += 1;
                Ok(())
            })?;
        }
        self.tail = Some(tail.into_iter());
        Ok(())
    }
}

/// Merges the shard folders `dirs` into `out` (a staging folder, named `out.shown` in the files).
///
/// Its memory grows by 24 bytes of what it keeps of a case and 8 of its id (3.2 MB for 10⁵
/// cases), plus the cases that did not run, if a shard was interrupted.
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
    let ids = covers(&parts)?;
    // One open results.jsonl per shard at a time: room for them under the open-file limit.
    open_files_for(parts.len())?;
    parts.sort_by_key(|p| p.head.shard.index);
    let m0 = parts[0].head.clone();

    std::fs::create_dir_all(out.path.join("cases"))
        .with_context(|| format!("cannot create {}", out.path.join("cases").display()))?;
    // The merged folder's manifest: the whole campaign, and the shards it came from.
    let head = ManifestHead {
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
                shard: p.head.shard.clone(),
                host: p.head.host.clone(),
                wall_s: p.totals.wall_s,
                run: p.totals.run,
            })
            .collect(),
        ..m0.clone()
    };
    let mut listed = ManifestWriter::create(out.path, &head)?;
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
            tail: None,
        });
    }
    // The shards' items in campaign order: a heap of each stream's next one.
    let mut heap = BinaryHeap::new();
    let mut held: Vec<Option<Item>> = (0..streams.len()).map(|_| None).collect();
    for (k, s) in streams.iter_mut().enumerate() {
        if let Some((pos, item)) = s.pull()? {
            heap.push(std::cmp::Reverse((pos, k)));
            held[k] = Some(item);
        }
    }
    let mut not_run: Vec<Case> = Vec::new();
    while let Some(std::cmp::Reverse((pos, k))) = heap.pop() {
        let item = held[k].take().expect("an item is held for each heap entry");
        let case = match item {
            Item::Ran(cr) => {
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
                cr.case
            }
            Item::NotRun(c) => {
                not_run.push(c.clone());
                c
            }
        };
        listed.case(&ManifestCase {
            position: pos,
            id: format!("{:016x}", ids[pos]),
            case,
        })?;
        if let Some((pos, next)) = streams[k].pull()? {
            heap.push(std::cmp::Reverse((pos, k)));
            held[k] = Some(next);
        }
    }
    listed.finish()?;
    let aborted: Vec<String> = parts
        .iter()
        .filter_map(|p| {
            p.totals
                .aborted
                .as_ref()
                .map(|why| format!("shard {}: {why}", p.head.shard.label()))
        })
        .collect();
    let aborted = (!aborted.is_empty()).then(|| aborted.join("; "));
    let wall_s = parts.iter().map(|p| p.totals.wall_s).fold(0.0, f64::max);
    let whole = Whole {
        name: &m0.campaign.name,
        base: &m0.campaign.base,
        cases: m0.campaign_cases,
        parameters: m0.parameters.clone(),
        // The largest of the processes that made the folder: the shards, and this merge so far.
        peak_rss_bytes: parts
            .iter()
            .filter_map(|p| p.totals.peak_rss_bytes)
            .chain(crate::cli::run_folder::peak_rss_bytes())
            .max(),
    };
    let not_run_cases =
        || -> Box<dyn Iterator<Item = Case> + '_> { Box::new(not_run.iter().cloned()) };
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
