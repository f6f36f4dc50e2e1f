//! `manifest.json`: what a campaign folder is the result of, so that shards can be merged and
//! a merge can refuse what does not belong together.
//!
//! Every campaign folder has one, sharded or not (an unsharded run is shard 1/1): the rig's
//! version and commit, the campaign file and base scenario with their SHA-256, the settings
//! the cases ran with, the shard and where its numbers came from, the host, the SHA-256 of the
//! whole campaign's case ids in order (`campaign_cases_sha256`, which pins the campaign's cases
//! and any `--case` selection), and this folder's cases: position in the whole campaign, id,
//! and the case itself. It is written before the first case runs, streamed case by case, so
//! its memory is flat with the case count like the rest of the folder.

use super::{Campaign, Case, Keep, Shard};
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The manifest's file name in a campaign folder.
pub const MANIFEST: &str = "manifest.json";

/// The manifest's format; a merge refuses any other.
pub const FORMAT: u32 = 1;

/// The rig that wrote a folder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RigBuild {
    /// The `ifoc-rig` package version.
    pub version: String,
    /// The git commit it was built from, if it was built in a git checkout.
    pub commit: Option<String>,
}

impl RigBuild {
    /// This rig.
    pub fn this() -> Self {
        RigBuild {
            version: env!("CARGO_PKG_VERSION").to_string(),
            commit: option_env!("IFOC_GIT_COMMIT").map(str::to_string),
        }
    }

    /// `0.1.0 (commit abc…)`.
    pub fn label(&self) -> String {
        match &self.commit {
            Some(c) => format!("{} (commit {c})", self.version),
            None => format!("{} (no commit recorded)", self.version),
        }
    }
}

/// The files a campaign was read from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CampaignSource {
    /// The campaign's name.
    pub name: String,
    /// The campaign file, as given.
    pub file: PathBuf,
    /// SHA-256 of the campaign file.
    pub sha256: String,
    /// The base scenario file.
    pub base: PathBuf,
    /// SHA-256 of the base scenario file.
    pub base_sha256: String,
}

/// How the cases ran: shards merged together must have run alike.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RunSettings {
    /// `sim` (in-process) or `vcan` (the node processes over SocketCAN).
    pub mode: String,
    /// Trace decimation (in-process cases).
    pub decimation: Option<u32>,
    /// Simulated seconds per wall second (cases over the bus).
    pub time_scale: Option<f64>,
    /// Which cases kept their artefacts.
    pub keep: Keep,
}

/// One case of a folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ManifestCase {
    /// Its position in the whole campaign (after any `--case` selection): the merged order.
    pub position: usize,
    /// Its stable id ([`super::shard::case_id`]).
    pub id: String,
    /// The case.
    pub case: Case,
}

/// A line of `rig campaign list --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ListedCase {
    /// Its position in the whole campaign (after any `--case` selection).
    pub position: usize,
    /// Its stable id.
    pub id: String,
    /// The shard it belongs to (1-based), of `shards`.
    pub shard: u32,
    /// The number of shards the list was made for (1 without `--shard`).
    pub shards: u32,
    /// The case.
    pub case: Case,
}

/// A shard folder that went into a merge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct MergedShard {
    /// The folder, as given to `rig campaign merge`.
    pub folder: PathBuf,
    /// The shard.
    pub shard: Shard,
    /// The host it ran on.
    pub host: String,
    /// Its wall time (s).
    pub wall_s: f64,
    /// Its cases that ran.
    pub run: usize,
}

/// `manifest.json`, as read back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// The manifest format (1; a merge refuses any other).
    pub format: u32,
    /// The rig that ran it.
    pub rig: RigBuild,
    /// The campaign file and base scenario.
    pub campaign: CampaignSource,
    /// How the cases ran.
    pub settings: RunSettings,
    /// The parameters the campaign's cases set (the columns of its tables).
    pub parameters: Vec<String>,
    /// Number of cases in the whole campaign (after any `--case` selection).
    pub campaign_cases: usize,
    /// SHA-256 of the whole campaign's case ids, one per line in campaign order.
    pub campaign_cases_sha256: String,
    /// The shard this folder holds (1/1 for a whole campaign, and for a merge).
    pub shard: Shard,
    /// The host it ran on (for a merge: the host that merged).
    pub host: String,
    /// For a merged folder, the shards it was made of, in shard order; empty otherwise.
    #[serde(default)]
    pub merged_from: Vec<MergedShard>,
    /// This folder's cases, in campaign order.
    pub cases: Vec<ManifestCase>,
}

/// This machine's name.
pub fn hostname() -> String {
    nix::unistd::gethostname()
        .ok()
        .and_then(|h| h.into_string().ok())
        .unwrap_or_else(|| "localhost".into())
}

fn json<T: Serialize + ?Sized>(v: &T) -> anyhow::Result<String> {
    Ok(serde_json::to_string(v)?)
}

/// `dir/manifest.json` being written: the head at once, then the cases one line each as they
/// come, so a manifest of any length costs no memory ([`ManifestWriter::finish`] closes it).
pub struct ManifestWriter {
    w: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
    any: bool,
}

impl ManifestWriter {
    /// Creates `dir/manifest.json` and writes everything but the cases.
    pub fn create(dir: &Path, head: &ManifestHead) -> anyhow::Result<Self> {
        let p = dir.join(MANIFEST);
        let f =
            std::fs::File::create(&p).with_context(|| format!("cannot write {}", p.display()))?;
        let mut w = std::io::BufWriter::new(f);
        (|| -> anyhow::Result<()> {
            writeln!(w, "{{")?;
            writeln!(w, "  \"format\": {FORMAT},")?;
            writeln!(w, "  \"rig\": {},", json(&head.rig)?)?;
            writeln!(w, "  \"campaign\": {},", json(&head.campaign)?)?;
            writeln!(w, "  \"settings\": {},", json(&head.settings)?)?;
            writeln!(w, "  \"parameters\": {},", json(&head.parameters)?)?;
            writeln!(w, "  \"campaign_cases\": {},", head.campaign_cases)?;
            writeln!(
                w,
                "  \"campaign_cases_sha256\": {},",
                json(&head.campaign_cases_sha256)?
            )?;
            writeln!(w, "  \"shard\": {},", json(&head.shard)?)?;
            writeln!(w, "  \"host\": {},", json(&head.host)?)?;
            write!(w, "  \"merged_from\": [")?;
            for (k, m) in head.merged_from.iter().enumerate() {
                write!(w, "{}\n    {}", if k == 0 { "" } else { "," }, json(m)?)?;
            }
            writeln!(
                w,
                "{}],",
                if head.merged_from.is_empty() {
                    ""
                } else {
                    "\n  "
                }
            )?;
            write!(w, "  \"cases\": [")?;
            Ok(())
        })()
        .with_context(|| format!("cannot write {}", p.display()))?;
        Ok(Self {
            w,
            path: p,
            any: false,
        })
    }

    /// The next case, in campaign order.
    pub fn case(&mut self, c: &ManifestCase) -> anyhow::Result<()> {
        let line = json(c)?;
        write!(self.w, "{}\n    {line}", if self.any { "," } else { "" })
            .with_context(|| format!("cannot write {}", self.path.display()))?;
        self.any = true;
        Ok(())
    }

    /// Closes the case list and the file.
    pub fn finish(mut self) -> anyhow::Result<()> {
        writeln!(self.w, "{}]\n}}", if self.any { "\n  " } else { "" })
            .and_then(|()| self.w.flush())
            .with_context(|| format!("cannot write {}", self.path.display()))?;
        Ok(())
    }
}

/// Writes `dir/manifest.json` with `head` and `cases`, streamed one line each.
pub fn write(
    dir: &Path,
    head: &ManifestHead,
    cases: impl Iterator<Item = ManifestCase>,
) -> anyhow::Result<()> {
    let mut w = ManifestWriter::create(dir, head)?;
    for c in cases {
        w.case(&c)?;
    }
    w.finish()
}

/// Everything in a manifest but its cases.
#[derive(Debug, Clone)]
pub struct ManifestHead {
    /// The rig.
    pub rig: RigBuild,
    /// The campaign's files.
    pub campaign: CampaignSource,
    /// How the cases ran.
    pub settings: RunSettings,
    /// The campaign's parameters.
    pub parameters: Vec<String>,
    /// Cases in the whole campaign.
    pub campaign_cases: usize,
    /// SHA-256 of the whole campaign's case ids.
    pub campaign_cases_sha256: String,
    /// The shard.
    pub shard: Shard,
    /// The host.
    pub host: String,
    /// The shards of a merge.
    pub merged_from: Vec<MergedShard>,
}

impl ManifestHead {
    /// The head of campaign `c`'s manifest, as this rig on this host runs it with `settings`.
    pub fn of(c: &Campaign, settings: RunSettings) -> anyhow::Result<Self> {
        let base = std::fs::read(&c.base_path)
            .with_context(|| format!("cannot read {}", c.base_path.display()))?;
        Ok(ManifestHead {
            rig: RigBuild::this(),
            campaign: CampaignSource {
                name: c.name.clone(),
                file: c.source_path.clone(),
                sha256: c.source_sha256.clone(),
                base: c.base_path.clone(),
                base_sha256: super::shard::sha256_hex(&base),
            },
            settings,
            parameters: c.parameters(),
            campaign_cases: c.unsharded_len(),
            campaign_cases_sha256: c.cases_sha256().to_string(),
            shard: c.shard.clone(),
            host: hostname(),
            merged_from: Vec::new(),
        })
    }
}

/// Writes campaign `c`'s manifest into `dir`.
pub fn write_for(dir: &Path, c: &Campaign, settings: RunSettings) -> anyhow::Result<()> {
    let head = ManifestHead::of(c, settings)?;
    write(
        dir,
        &head,
        (0..c.len()).map(|i| {
            let case = c.case(i);
            ManifestCase {
                position: c.position(i),
                id: c.id(&case),
                case,
            }
        }),
    )
}

/// Reads `dir/manifest.json` without holding its cases: the head is returned, each case is
/// handed to `on_case` as it is parsed (in the file's order), and the count of cases comes
/// back with the head. Any layout of the JSON is read (keys in any order, any white space); an
/// unknown key, a missing one or another format is an error that names the file. An error of
/// `on_case` stops the reading and is returned as it is.
pub fn scan(
    dir: &Path,
    mut on_case: impl FnMut(ManifestCase) -> anyhow::Result<()>,
) -> anyhow::Result<(ManifestHead, usize)> {
    let p = dir.join(MANIFEST);
    let f = std::fs::File::open(&p).with_context(|| {
        format!(
            "{}: no {MANIFEST} (not a folder written by rig campaign, or by a rig older than shards)",
            dir.display()
        )
    })?;
    let mut failed: Option<anyhow::Error> = None;
    let mut de = serde_json::Deserializer::from_reader(std::io::BufReader::new(f));
    let parsed = serde::de::DeserializeSeed::deserialize(
        scan::Top {
            on_case: &mut on_case,
            failed: &mut failed,
        },
        &mut de,
    )
    .and_then(|v| de.end().map(|()| v));
    if let Some(e) = failed {
        return Err(e);
    }
    let (format, head, n) =
        parsed.with_context(|| format!("{}: not a campaign manifest", p.display()))?;
    if format != FORMAT {
        anyhow::bail!(
            "{}: manifest format {format} (this rig reads format {FORMAT})",
            p.display()
        );
    }
    Ok((head, n))
}

/// The head of `dir/manifest.json` (its cases parsed and dropped).
pub fn head(dir: &Path) -> anyhow::Result<ManifestHead> {
    scan(dir, |_| Ok(())).map(|(h, _)| h)
}

/// The streaming reader behind [`scan`]: the top-level object's fields as [`Manifest`] has
/// them, `cases` visited element by element.
mod scan {
    use super::{ManifestCase, ManifestHead};
    use serde::de::{self, DeserializeSeed, MapAccess, SeqAccess, Visitor};
    use std::fmt;

    const FIELDS: &[&str] = &[
        "format",
        "rig",
        "campaign",
        "settings",
        "parameters",
        "campaign_cases",
        "campaign_cases_sha256",
        "shard",
        "host",
        "merged_from",
        "cases",
    ];

    pub(super) struct Top<'a, F> {
        pub(super) on_case: &'a mut F,
        pub(super) failed: &'a mut Option<anyhow::Error>,
    }

    impl<'de, F: FnMut(ManifestCase) -> anyhow::Result<()>> DeserializeSeed<'de> for Top<'_, F> {
        type Value = (u32, ManifestHead, usize);
        fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
            d.deserialize_map(self)
        }
    }

    impl<'de, F: FnMut(ManifestCase) -> anyhow::Result<()>> Visitor<'de> for Top<'_, F> {
        type Value = (u32, ManifestHead, usize);

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a campaign manifest object")
        }

        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
            let (mut format, mut rig, mut campaign, mut settings, mut parameters) =
                (None, None, None, None, None);
            let (mut campaign_cases, mut sha, mut shard, mut host, mut merged_from) =
                (None, None, None, None, None);
            let mut cases = None;
            fn once<T, E: de::Error>(
                slot: &mut Option<T>,
                key: &'static str,
                v: T,
            ) -> Result<(), E> {
                if slot.replace(v).is_some() {
                    return Err(E::duplicate_field(key));
                }
                Ok(())
            }
            while let Some(key) = map.next_key::<String>()? {
                match key.as_str() {
                    "format" => once(&mut format, "format", map.next_value()?)?,
                    "rig" => once(&mut rig, "rig", map.next_value()?)?,
                    "campaign" => once(&mut campaign, "campaign", map.next_value()?)?,
                    "settings" => once(&mut settings, "settings", map.next_value()?)?,
                    "parameters" => once(&mut parameters, "parameters", map.next_value()?)?,
                    "campaign_cases" => {
                        once(&mut campaign_cases, "campaign_cases", map.next_value()?)?
                    }
                    "campaign_cases_sha256" => {
                        once(&mut sha, "campaign_cases_sha256", map.next_value()?)?
                    }
                    "shard" => once(&mut shard, "shard", map.next_value()?)?,
                    "host" => once(&mut host, "host", map.next_value()?)?,
                    "merged_from" => once(&mut merged_from, "merged_from", map.next_value()?)?,
                    "cases" => {
                        if cases.is_some() {
                            return Err(de::Error::duplicate_field("cases"));
                        }
                        cases = Some(map.next_value_seed(Cases {
                            on_case: &mut *self.on_case,
                            failed: &mut *self.failed,
                        })?);
                    }
                    other => return Err(de::Error::unknown_field(other, FIELDS)),
                }
            }
            fn need<T, E: de::Error>(v: Option<T>, key: &'static str) -> Result<T, E> {
                v.ok_or_else(|| E::missing_field(key))
            }
            let head = ManifestHead {
                rig: need(rig, "rig")?,
                campaign: need(campaign, "campaign")?,
                settings: need(settings, "settings")?,
                parameters: need(parameters, "parameters")?,
                campaign_cases: need(campaign_cases, "campaign_cases")?,
                campaign_cases_sha256: need(sha, "campaign_cases_sha256")?,
                shard: need(shard, "shard")?,
                host: need(host, "host")?,
                merged_from: merged_from.unwrap_or_default(),
            };
            Ok((need(format, "format")?, head, need(cases, "cases")?))
        }
    }

    struct Cases<'a, F> {
        on_case: &'a mut F,
        failed: &'a mut Option<anyhow::Error>,
    }

    impl<'de, F: FnMut(ManifestCase) -> anyhow::Result<()>> DeserializeSeed<'de> for Cases<'_, F> {
        type Value = usize;
        fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<usize, D::Error> {
            d.deserialize_seq(self)
        }
    }

    impl<'de, F: FnMut(ManifestCase) -> anyhow::Result<()>> Visitor<'de> for Cases<'_, F> {
        type Value = usize;

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a list of cases")
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<usize, A::Error> {
            let mut n = 0;
            while let Some(c) = seq.next_element::<ManifestCase>()? {
                if let Err(e) = (self.on_case)(c) {
                    *self.failed = Some(e);
                    return Err(de::Error::custom("stopped by the reader"));
                }
                n += 1;
            }
            Ok(n)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn head() -> ManifestHead {
        ManifestHead {
            rig: RigBuild::this(),
            campaign: CampaignSource {
                name: "c".into(),
                file: "c.toml".into(),
                sha256: "aa".into(),
                base: "b.toml".into(),
                base_sha256: "bb".into(),
            },
            settings: RunSettings {
                mode: "sim".into(),
                decimation: Some(10),
                time_scale: None,
                keep: Keep::Failed,
            },
            parameters: vec!["kappa".into()],
            campaign_cases: 3,
            campaign_cases_sha256: "cc".into(),
            shard: Shard::whole(),
            host: "h".into(),
            merged_from: Vec::new(),
        }
    }

    fn case(i: usize) -> ManifestCase {
        ManifestCase {
            position: i,
            id: format!("{i:016x}"),
            case: Case {
                index: i,
                name: format!("kappa={i}"),
                folder: format!("kappa={i}"),
                values: [("kappa".to_string(), i as f64)].into(),
                faults: None,
                expect: None,
            },
        }
    }

    fn scanned(dir: &Path) -> anyhow::Result<(ManifestHead, Vec<ManifestCase>)> {
        let mut got = Vec::new();
        let (h, n) = scan(dir, |c| {
            got.push(c);
            Ok(())
        })?;
        assert_eq!(n, got.len());
        Ok((h, got))
    }

    #[test]
    fn a_manifest_is_read_back_case_by_case_in_any_json_layout() {
        let dir = std::env::temp_dir().join(format!("ifoc-manifest-scan-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cases: Vec<ManifestCase> = (0..3).map(case).collect();
        write(&dir, &head(), cases.clone().into_iter()).unwrap();
        let (h, got) = scanned(&dir).unwrap();
        assert_eq!(got, cases);
        assert_eq!(h.campaign, head().campaign);
        assert_eq!(h.shard, Shard::whole());
        // What the writer writes is the schema's type, whole.
        let text = std::fs::read_to_string(dir.join(MANIFEST)).unwrap();
        let m: Manifest = serde_json::from_str(&text).unwrap();
        assert_eq!(m.cases, cases);

        // Keys sorted, on one line (as a JSON tool rewrites it): the same.
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        std::fs::write(dir.join(MANIFEST), v.to_string()).unwrap();
        assert_eq!(scanned(&dir).unwrap().1, cases);

        // An error of the reader's callback comes back as it is, and stops the reading.
        let mut seen = 0;
        let e = scan(&dir, |_| {
            seen += 1;
            anyhow::bail!("the second case is wrong")
        })
        .unwrap_err();
        assert_eq!(e.to_string(), "the second case is wrong");
        assert_eq!(seen, 1);

        // An unknown key, a missing one, another format, trailing text: refused, naming the file.
        let refused = |v: serde_json::Value, what: &str| {
            std::fs::write(dir.join(MANIFEST), v.to_string()).unwrap();
            let e = format!("{:#}", scan(&dir, |_| Ok(())).unwrap_err());
            assert!(e.contains(MANIFEST) && e.contains(what), "{e}");
        };
        let mut extra = v.clone();
        extra["surprise"] = 1.into();
        refused(extra, "unknown field `surprise`");
        let mut missing = v.clone();
        missing.as_object_mut().unwrap().remove("shard");
        refused(missing, "missing field `shard`");
        let mut other = v.clone();
        other["format"] = 2.into();
        refused(other, "manifest format 2");
        std::fs::write(dir.join(MANIFEST), format!("{v} {{}}")).unwrap();
        assert!(scan(&dir, |_| Ok(())).is_err(), "trailing text");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
