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
    /// [`FORMAT`].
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

/// Writes `dir/manifest.json` for campaign `c` (its shard taken), run with `settings`; the
/// cases are streamed, one line each. `merged_from` lists the shards of a merge.
pub fn write(
    dir: &Path,
    head: &ManifestHead,
    cases: impl Iterator<Item = ManifestCase>,
) -> anyhow::Result<()> {
    let p = dir.join(MANIFEST);
    let f = std::fs::File::create(&p).with_context(|| format!("cannot write {}", p.display()))?;
    let mut w = std::io::BufWriter::new(f);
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
    let mut any = false;
    for c in cases {
        write!(w, "{}\n    {}", if any { "," } else { "" }, json(&c)?)?;
        any = true;
    }
    writeln!(w, "{}]\n}}", if any { "\n  " } else { "" })?;
    w.flush()
        .with_context(|| format!("cannot write {}", p.display()))?;
    Ok(())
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

/// Reads `dir/manifest.json`, saying which folder and why when it cannot.
pub fn read(dir: &Path) -> anyhow::Result<Manifest> {
    let p = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&p).with_context(|| {
        format!(
            "{}: no {MANIFEST} (not a folder written by rig campaign, or by a rig older than shards)",
            dir.display()
        )
    })?;
    let m: Manifest = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a campaign manifest", p.display()))?;
    if m.format != FORMAT {
        anyhow::bail!(
            "{}: manifest format {} (this rig reads format {FORMAT})",
            p.display(),
            m.format
        );
    }
    Ok(m)
}
