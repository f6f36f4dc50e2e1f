//! Shards: a campaign split across machines with no coordinator.
//!
//! Every case has a stable id ([`case_id`]): the first 16 hex digits of the SHA-256 of the
//! campaign's name and what defines the case (its name, its overrides, its own faults and
//! expectations), never its position. A case belongs to shard `k` of `n` (0-based here) when
//! the id, read as a number, is `k` modulo `n`: every shard computes its share alone, a case
//! keeps its shard when other cases are added or removed, and two shards never share a case.
//!
//! Which shard a process runs comes from `--shard`: `K/N` (1-based, as cargo-nextest and
//! Playwright count), or the name of the engine that started it, read from that engine's own
//! variables with its own numbering ([`ShardSpec::resolve`]).

use super::Case;
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;

/// Hex digits of a case id.
pub const ID_DIGITS: usize = 16;

/// The stable id of `case` in the campaign named `campaign`: 16 lowercase hex digits.
pub fn case_id(campaign: &str, case: &Case) -> String {
    #[derive(Serialize)]
    struct Defining<'a> {
        campaign: &'a str,
        name: &'a str,
        values: &'a BTreeMap<String, f64>,
        faults: &'a Option<Vec<crate::experiment::scenario::Fault>>,
        expect: &'a Option<Vec<crate::experiment::scenario::Expect>>,
    }
    let text = serde_json::to_string(&Defining {
        campaign,
        name: &case.name,
        values: &case.values,
        faults: &case.faults,
        expect: &case.expect,
    })
    .expect("a case serializes");
    let mut h = Sha256::new();
    h.update(b"ifoc-rig case id v1\n");
    h.update(text.as_bytes());
    let digest = h.finalize();
    digest[..ID_DIGITS / 2]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The 0-based shard of `n` that the case of id `id` belongs to.
pub fn shard_of(id: &str, n: u32) -> u32 {
    let v = u64::from_str_radix(id, 16).expect("a case id is 16 hex digits");
    (v % u64::from(n.max(1))) as u32
}

/// The SHA-256 of some bytes, in lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Which share of a campaign a process runs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct Shard {
    /// 1-based shard number, in `1..=count`.
    pub index: u32,
    /// Number of shards.
    pub count: u32,
    /// Where the numbers came from, as printed (`--shard 2/4`, or the engine's variables and
    /// their numbering).
    pub source: String,
}

impl Shard {
    /// The whole campaign: shard 1 of 1.
    pub fn whole() -> Self {
        Shard {
            index: 1,
            count: 1,
            source: "unsharded".into(),
        }
    }

    /// Whether the case of id `id` is in this shard.
    pub fn holds(&self, id: &str) -> bool {
        shard_of(id, self.count) + 1 == self.index
    }

    /// `K/N`.
    pub fn label(&self) -> String {
        format!("{}/{}", self.index, self.count)
    }
}

/// What `--shard` names: numbers, or an engine whose variables give them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ShardSpec {
    /// `K/N`, K from 1.
    Given {
        /// K.
        index: u32,
        /// N.
        count: u32,
    },
    /// `slurm`: a job array's `SLURM_ARRAY_TASK_ID` from `SLURM_ARRAY_TASK_MIN` in steps of
    /// `SLURM_ARRAY_TASK_STEP` up to `SLURM_ARRAY_TASK_MAX`, `SLURM_ARRAY_TASK_COUNT` tasks.
    Slurm,
    /// `kubernetes/N`: an Indexed Job's `JOB_COMPLETION_INDEX` (0-based); the count given.
    Kubernetes {
        /// The Job's `completions`.
        count: u32,
    },
    /// `gitlab`: a `parallel:` job's `CI_NODE_INDEX` (1-based) of `CI_NODE_TOTAL`.
    Gitlab,
    /// `bazel`: a sharded test's `TEST_SHARD_INDEX` (0-based) of `TEST_TOTAL_SHARDS`.
    Bazel,
}

/// The largest shard count taken.
pub const MAX_SHARDS: u32 = 100_000;

fn count_in_range(what: &str, n: u64) -> Result<u32, String> {
    if n == 0 || n > u64::from(MAX_SHARDS) {
        return Err(format!(
            "{what} is {n}: the shard count must be from 1 to {MAX_SHARDS}"
        ));
    }
    Ok(n as u32)
}

impl std::str::FromStr for ShardSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let number = |what: &str, t: &str| {
            t.trim().parse::<u64>().map_err(|_| {
                format!("{what} {t:?} is not a whole number (expected K/N, slurm, kubernetes/N, gitlab or bazel)")
            })
        };
        match s.trim() {
            "slurm" => return Ok(ShardSpec::Slurm),
            "gitlab" => return Ok(ShardSpec::Gitlab),
            "bazel" => return Ok(ShardSpec::Bazel),
            _ => {}
        }
        let Some((a, b)) = s.split_once('/') else {
            return Err(format!(
                "{s:?}: expected K/N (1-based, e.g. 2/4), slurm, kubernetes/N, gitlab or bazel"
            ));
        };
        if a.trim() == "kubernetes" || a.trim() == "k8s" {
            let count = count_in_range("N", number("N", b)?)?;
            return Ok(ShardSpec::Kubernetes { count });
        }
        let count = count_in_range("N", number("N", b)?)?;
        let index = number("K", a)?;
        if index == 0 || index > u64::from(count) {
            return Err(format!(
                "shard {index}/{count}: K counts from 1 to N (for a 0-based index i, pass {}/{count})",
                index + 1
            ));
        }
        Ok(ShardSpec::Given {
            index: index as u32,
            count,
        })
    }
}

impl ShardSpec {
    /// The shard, reading the engine's variables through `var` (`std::env::var` in the rig):
    /// each missing, malformed or inconsistent variable is an error naming it.
    pub fn resolve(&self, var: impl Fn(&str) -> Option<String>) -> Result<Shard, String> {
        let get = |name: &str| -> Result<u64, String> {
            let v =
                var(name).ok_or_else(|| format!("--shard {}: {name} is not set", self.engine()))?;
            v.trim().parse::<u64>().map_err(|_| {
                format!(
                    "--shard {}: {name}={v:?} is not a whole number",
                    self.engine()
                )
            })
        };
        let within = |i: u64, n: u32, what: String| -> Result<(), String> {
            if i >= u64::from(n) {
                Err(format!(
                    "--shard {}: {what} gives shard index {i}, not below the count {n}",
                    self.engine()
                ))
            } else {
                Ok(())
            }
        };
        match *self {
            ShardSpec::Given { index, count } => Ok(Shard {
                index,
                count,
                source: format!("--shard {index}/{count}"),
            }),
            ShardSpec::Slurm => {
                let id = get("SLURM_ARRAY_TASK_ID")?;
                let min = get("SLURM_ARRAY_TASK_MIN")?;
                let max = get("SLURM_ARRAY_TASK_MAX")?;
                let n = get("SLURM_ARRAY_TASK_COUNT")?;
                let step = match var("SLURM_ARRAY_TASK_STEP") {
                    None => 1,
                    Some(_) => get("SLURM_ARRAY_TASK_STEP")?.max(1),
                };
                let count = count_in_range("SLURM_ARRAY_TASK_COUNT", n)?;
                if max < min || (max - min) % step != 0 || (max - min) / step + 1 != n {
                    return Err(format!(
                        "--shard slurm: the array {min}-{max}:{step} does not hold {n} evenly spaced tasks (SLURM_ARRAY_TASK_COUNT); give the array as a range, e.g. --array=0-{}",
                        n.saturating_sub(1)
                    ));
                }
                if id < min || id > max || (id - min) % step != 0 {
                    return Err(format!(
                        "--shard slurm: SLURM_ARRAY_TASK_ID={id} is not a task of the array {min}-{max}:{step}"
                    ));
                }
                let i = (id - min) / step;
                within(i, count, format!("SLURM_ARRAY_TASK_ID={id}"))?;
                Ok(Shard {
                    index: i as u32 + 1,
                    count,
                    source: format!(
                        "Slurm: SLURM_ARRAY_TASK_ID={id} of the array {min}-{max}:{step} ({n} tasks, numbered from SLURM_ARRAY_TASK_MIN={min}) is shard {}/{count}",
                        i + 1
                    ),
                })
            }
            ShardSpec::Kubernetes { count } => {
                let i = get("JOB_COMPLETION_INDEX")?;
                within(i, count, format!("JOB_COMPLETION_INDEX={i}"))?;
                Ok(Shard {
                    index: i as u32 + 1,
                    count,
                    source: format!(
                        "Kubernetes: JOB_COMPLETION_INDEX={i} (0-based) of {count} completions is shard {}/{count}",
                        i + 1
                    ),
                })
            }
            ShardSpec::Gitlab => {
                let k = get("CI_NODE_INDEX")?;
                let n = get("CI_NODE_TOTAL")?;
                let count = count_in_range("CI_NODE_TOTAL", n)?;
                if k == 0 {
                    return Err("--shard gitlab: CI_NODE_INDEX=0, but GitLab counts from 1".into());
                }
                within(k - 1, count, format!("CI_NODE_INDEX={k}"))?;
                Ok(Shard {
                    index: k as u32,
                    count,
                    source: format!(
                        "GitLab: CI_NODE_INDEX={k} (1-based) of CI_NODE_TOTAL={n} is shard {k}/{count}"
                    ),
                })
            }
            ShardSpec::Bazel => {
                let i = get("TEST_SHARD_INDEX")?;
                let n = get("TEST_TOTAL_SHARDS")?;
                let count = count_in_range("TEST_TOTAL_SHARDS", n)?;
                within(i, count, format!("TEST_SHARD_INDEX={i}"))?;
                Ok(Shard {
                    index: i as u32 + 1,
                    count,
                    source: format!(
                        "Bazel: TEST_SHARD_INDEX={i} (0-based) of TEST_TOTAL_SHARDS={n} is shard {}/{count}",
                        i + 1
                    ),
                })
            }
        }
    }

    fn engine(&self) -> String {
        match self {
            ShardSpec::Given { index, count } => format!("{index}/{count}"),
            ShardSpec::Slurm => "slurm".into(),
            ShardSpec::Kubernetes { count } => format!("kubernetes/{count}"),
            ShardSpec::Gitlab => "gitlab".into(),
            ShardSpec::Bazel => "bazel".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            pairs
                .iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn given_shards_count_from_one() {
        assert_eq!(
            "2/4".parse::<ShardSpec>().unwrap(),
            ShardSpec::Given { index: 2, count: 4 }
        );
        let e = "0/4".parse::<ShardSpec>().unwrap_err();
        assert!(e.contains("K counts from 1") && e.contains("1/4"), "{e}");
        assert!("5/4".parse::<ShardSpec>().is_err());
        assert!("1/0".parse::<ShardSpec>().is_err());
        assert!("a/4"
            .parse::<ShardSpec>()
            .unwrap_err()
            .contains("not a whole number"));
        assert!("slurmm"
            .parse::<ShardSpec>()
            .unwrap_err()
            .contains("expected K/N"));
        assert_eq!(
            "kubernetes/8".parse::<ShardSpec>().unwrap(),
            ShardSpec::Kubernetes { count: 8 }
        );
    }

    #[test]
    fn each_engine_s_numbering_is_its_own() {
        // Slurm, numbered as the array was given: --array=1-4 task 1 is the first shard.
        let s = ShardSpec::Slurm
            .resolve(env(&[
                ("SLURM_ARRAY_TASK_ID", "1"),
                ("SLURM_ARRAY_TASK_MIN", "1"),
                ("SLURM_ARRAY_TASK_MAX", "4"),
                ("SLURM_ARRAY_TASK_COUNT", "4"),
            ]))
            .unwrap();
        assert_eq!((s.index, s.count), (1, 4));
        assert!(s.source.contains("SLURM_ARRAY_TASK_ID=1"), "{}", s.source);
        // --array=0-6:2: tasks 0, 2, 4, 6.
        let s = ShardSpec::Slurm
            .resolve(env(&[
                ("SLURM_ARRAY_TASK_ID", "4"),
                ("SLURM_ARRAY_TASK_MIN", "0"),
                ("SLURM_ARRAY_TASK_MAX", "6"),
                ("SLURM_ARRAY_TASK_STEP", "2"),
                ("SLURM_ARRAY_TASK_COUNT", "4"),
            ]))
            .unwrap();
        assert_eq!((s.index, s.count), (3, 4));
        // A list with gaps cannot be numbered densely.
        let e = ShardSpec::Slurm
            .resolve(env(&[
                ("SLURM_ARRAY_TASK_ID", "3"),
                ("SLURM_ARRAY_TASK_MIN", "1"),
                ("SLURM_ARRAY_TASK_MAX", "7"),
                ("SLURM_ARRAY_TASK_COUNT", "3"),
            ]))
            .unwrap_err();
        assert!(e.contains("evenly spaced"), "{e}");
        let e = ShardSpec::Slurm
            .resolve(env(&[("SLURM_ARRAY_TASK_ID", "3")]))
            .unwrap_err();
        assert!(e.contains("SLURM_ARRAY_TASK_MIN is not set"), "{e}");

        let s = ShardSpec::Kubernetes { count: 3 }
            .resolve(env(&[("JOB_COMPLETION_INDEX", "0")]))
            .unwrap();
        assert_eq!((s.index, s.count), (1, 3));
        assert!(ShardSpec::Kubernetes { count: 3 }
            .resolve(env(&[("JOB_COMPLETION_INDEX", "3")]))
            .is_err());

        let s = ShardSpec::Gitlab
            .resolve(env(&[("CI_NODE_INDEX", "3"), ("CI_NODE_TOTAL", "3")]))
            .unwrap();
        assert_eq!((s.index, s.count), (3, 3));
        assert!(ShardSpec::Gitlab
            .resolve(env(&[("CI_NODE_INDEX", "0"), ("CI_NODE_TOTAL", "3")]))
            .unwrap_err()
            .contains("counts from 1"));

        let s = ShardSpec::Bazel
            .resolve(env(&[
                ("TEST_SHARD_INDEX", "0"),
                ("TEST_TOTAL_SHARDS", "2"),
            ]))
            .unwrap();
        assert_eq!((s.index, s.count), (1, 2));
        let e = ShardSpec::Bazel
            .resolve(env(&[
                ("TEST_SHARD_INDEX", "x"),
                ("TEST_TOTAL_SHARDS", "2"),
            ]))
            .unwrap_err();
        assert!(e.contains("TEST_SHARD_INDEX=\"x\""), "{e}");
    }

    fn case(name: &str, kappa: f64) -> Case {
        Case {
            index: 7,
            name: name.into(),
            folder: name.into(),
            values: [("kappa".to_string(), kappa)].into(),
            faults: None,
            expect: None,
        }
    }

    #[test]
    fn ids_depend_on_what_defines_a_case_only() {
        let a = case_id("c", &case("k4", 4.0));
        assert_eq!(a.len(), ID_DIGITS);
        assert!(a
            .chars()
            .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase()));
        // Not its position or folder.
        let mut moved = case("k4", 4.0);
        moved.index = 0;
        moved.folder = "elsewhere".into();
        assert_eq!(case_id("c", &moved), a);
        // Its campaign, name and values.
        assert_ne!(case_id("d", &case("k4", 4.0)), a);
        assert_ne!(case_id("c", &case("k5", 4.0)), a);
        assert_ne!(case_id("c", &case("k4", 4.5)), a);
        // The id of a given case is fixed: a change of its definition would move every case
        // to another shard (campaigns/bench_1000.toml's first case, as `rig campaign list`
        // gives it).
        let first = Case {
            index: 0,
            name: "kappa=3.2,u2_0=3.6".into(),
            folder: "kappa=3.2,u2_0=3.6".into(),
            values: [("kappa".to_string(), 3.2), ("u2_0".to_string(), 3.6)].into(),
            faults: None,
            expect: None,
        };
        assert_eq!(case_id("bench_1000", &first), "6d9bf1762544ace1");
    }

    #[test]
    fn shards_split_the_cases_exactly_once_and_about_evenly() {
        let n = 4;
        let mut counts = [0u32; 4];
        for i in 0..4000 {
            let id = case_id("grid", &case(&format!("kappa={i}"), f64::from(i)));
            let held: Vec<u32> = (1..=n)
                .filter(|&k| {
                    Shard {
                        index: k,
                        count: n,
                        source: String::new(),
                    }
                    .holds(&id)
                })
                .collect();
            assert_eq!(held.len(), 1, "{id}");
            counts[held[0] as usize - 1] += 1;
        }
        for c in counts {
            assert!((900..=1100).contains(&c), "{counts:?}");
        }
    }
}
