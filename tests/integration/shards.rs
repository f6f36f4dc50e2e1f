//! Campaign shards as separate processes and their merge: the merged folder is the unsharded
//! run's but for times, hosts and paths; a missing, duplicated, foreign or differently split
//! shard is refused before anything is written; each engine's variables pick the shard.

use ifoc_tests::{assert_junit_valid, repo_root, rig, rig_bin, temp_dir};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn campaign(dir: &Path, name: &str, extra: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    let base = repo_root().join("scenarios/fault_base.toml");
    std::fs::write(
        &p,
        format!(
            "name = \"sh\"\nbase = {base:?}\n[grid]\nkappa = [1.0, 2.0, 3.5, 4.0, 4.5]\nu2_0 = [3.5, 4.0]\n\
             [[case]]\nname = \"explicit one\"\nkappa = 2.5\n\
             [[case]]\nname = \"fails\"\nkappa = 4.0\n[[case.expect]]\nkind = \"jump_up\"\n{extra}"
        ),
    )
    .unwrap();
    p
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn ok(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// `campaign.json` without what differs between two runs of the same cases (times, memory).
fn comparable(dir: &Path) -> Value {
    let mut v: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("campaign.json")).unwrap()).unwrap();
    for k in ["wall_s", "cases_per_s", "peak_rss_bytes"] {
        v.as_object_mut().unwrap().remove(k);
    }
    for r in v["results"].as_array_mut().unwrap() {
        for k in ["wall_s", "started"] {
            r.as_object_mut().unwrap().remove(k);
        }
    }
    v
}

/// `junit.xml` without times, hosts and the folder's own path in attachments.
fn comparable_junit(dir: &Path) -> String {
    let text = std::fs::read_to_string(dir.join("junit.xml")).unwrap();
    let mut out = String::new();
    for line in text.lines() {
        let mut l = line.replace(s(dir), "DIR");
        for attr in [" time=\"", " timestamp=\"", " hostname=\""] {
            while let Some(i) = l.find(attr) {
                let j = l[i + attr.len()..].find('"').unwrap() + i + attr.len() + 1;
                l.replace_range(i..j, "");
            }
        }
        out.push_str(&l);
        out.push('\n');
    }
    out
}

fn tree(dir: &Path) -> Vec<String> {
    fn walk(root: &Path, d: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            out.push(p.strip_prefix(root).unwrap().display().to_string());
            if p.is_dir() {
                walk(root, &p, out);
            }
        }
    }
    let mut v = Vec::new();
    walk(dir, dir, &mut v);
    v.sort();
    v
}

fn manifest(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

#[test]
fn shards_run_as_processes_merge_into_the_unsharded_campaign() {
    let d = temp_dir("shards-merge");
    let c = campaign(&d, "c", "");
    let whole = d.join("whole");
    let out = rig(&["campaign", s(&c), "--out", s(&whole), "--quiet"]);
    // One case fails on purpose: the merge must carry failures too.
    assert_eq!(out.status.code(), Some(1), "{}", ok(&out));

    // Three shards at once, as three processes.
    let shards: Vec<PathBuf> = (1..=3).map(|k| d.join(format!("s{k}"))).collect();
    let children: Vec<_> = shards
        .iter()
        .enumerate()
        .map(|(k, dir)| {
            Command::new(rig_bin())
                .args(["campaign", s(&c), "--threads", "1", "--out", s(dir)])
                .arg("--shard")
                .arg(format!("{}/3", k + 1))
                .output()
                .unwrap()
        })
        .collect();
    let mut total = 0;
    for (k, o) in children.iter().enumerate() {
        let err = ok(o);
        assert!(
            err.contains(&format!("shard {}/3 (--shard {}/3)", k + 1, k + 1)),
            "{err}"
        );
        let m = manifest(&shards[k]);
        assert_eq!(m["shard"]["index"], k + 1);
        assert_eq!(m["shard"]["count"], 3);
        assert_eq!(m["campaign_cases"], 12);
        total += m["cases"].as_array().unwrap().len();
    }
    assert_eq!(total, 12, "every case in exactly one shard");

    let merged = d.join("merged");
    let mut args = vec!["campaign", "merge"];
    // Given in any order.
    args.extend([s(&shards[2]), s(&shards[0]), s(&shards[1])]);
    args.extend(["--out", s(&merged)]);
    let out = rig(&args);
    assert_eq!(out.status.code(), Some(1), "{}", ok(&out));

    assert_eq!(comparable(&merged), comparable(&whole));
    assert_eq!(
        comparable_junit(&merged).replace(s(&merged), "DIR"),
        comparable_junit(&whole)
    );
    let rows = |dir: &Path| {
        std::fs::read_to_string(dir.join("summary.md"))
            .unwrap()
            .lines()
            .filter(|l| l.starts_with("| "))
            .map(str::to_string)
            .collect::<Vec<_>>()
    };
    assert_eq!(rows(&merged), rows(&whole));
    assert_eq!(rows(&merged).len(), 13, "a head and 12 rows");
    assert_eq!(tree(&merged.join("cases")), tree(&whole.join("cases")));
    // The failing case kept its trace and plot in its shard, and so in the merge.
    assert!(merged.join("cases/fails/trace.csv").exists());
    assert_junit_valid(&merged.join("junit.xml"));
    // Attachments name files that exist, under the merged folder.
    let junit = std::fs::read_to_string(merged.join("junit.xml")).unwrap();
    let attached: Vec<&str> = junit
        .split("[[ATTACHMENT|")
        .skip(1)
        .map(|t| &t[..t.find("]]").unwrap()])
        .collect();
    assert!(attached.len() >= 12, "{junit}");
    for a in attached {
        assert!(a.starts_with(s(&merged)), "{a}");
        assert!(Path::new(a).exists(), "{a}");
    }
    let m = manifest(&merged);
    assert_eq!(m["merged_from"].as_array().unwrap().len(), 3);
    assert_eq!(m["cases"].as_array().unwrap().len(), 12);
    assert_eq!(
        m["campaign_cases_sha256"],
        manifest(&whole)["campaign_cases_sha256"]
    );
    // A merged folder is a whole campaign: merging it alone gives it again.
    let again = d.join("again");
    let out = rig(&["campaign", "merge", s(&merged), "--out", s(&again)]);
    assert_eq!(out.status.code(), Some(1), "{}", ok(&out));
    assert_eq!(comparable(&again), comparable(&whole));
}

#[test]
fn a_merge_refuses_shards_that_do_not_make_one_campaign() {
    let d = temp_dir("shards-refuse");
    let c = campaign(&d, "c", "");
    let run = |file: &Path, shard: &str, out: &Path, more: &[&str]| {
        let mut args = vec![
            "campaign",
            s(file),
            "--shard",
            shard,
            "--out",
            s(out),
            "--quiet",
        ];
        args.extend(more);
        let o = rig(&args);
        assert!(matches!(o.status.code(), Some(0 | 1)), "{}", ok(&o));
    };
    let (a, b, b2) = (d.join("a"), d.join("b"), d.join("b2"));
    run(&c, "1/2", &a, &[]);
    run(&c, "2/2", &b, &[]);
    run(&c, "2/2", &b2, &[]);
    let merged = d.join("merged");
    let refused = |dirs: &[&Path], what: &str| {
        let mut args = vec!["campaign", "merge"];
        args.extend(dirs.iter().map(|p| s(p)));
        args.extend(["--out", s(&merged)]);
        let o = rig(&args);
        let err = ok(&o);
        assert_eq!(o.status.code(), Some(2), "{what}: {err}");
        assert!(!merged.exists(), "{what}: nothing is written");
        err
    };
    let e = refused(&[&a], "missing");
    assert!(e.contains("shard 2/2 is missing"), "{e}");
    let e = refused(&[&a, &b, &b2], "duplicated");
    assert!(e.contains("shard 2/2 is given 2 times"), "{e}");

    // The same campaign name and cases, another file: one more explicit case.
    let other = campaign(&d, "other", "[[case]]\nname = \"more\"\nkappa = 3.0\n");
    let f = d.join("foreign");
    run(&other, "2/2", &f, &[]);
    let e = refused(&[&a, &f], "foreign");
    assert!(e.contains("the campaign file (SHA-256)"), "{e}");

    // Another setting.
    let dec = d.join("dec");
    run(&c, "2/2", &dec, &["--decimation", "5"]);
    let e = refused(&[&a, &dec], "settings");
    assert!(e.contains("the settings"), "{e}");

    // Split another way.
    let third = d.join("third");
    run(&c, "2/3", &third, &[]);
    let e = refused(&[&a, &third], "count");
    assert!(e.contains("the shard count"), "{e}");

    // A shard whose manifest was made to claim a case of another shard.
    let moved = d.join("moved");
    run(&c, "2/2", &moved, &[]);
    let mut m = manifest(&moved);
    let case = manifest(&a)["cases"][0].clone();
    m["cases"].as_array_mut().unwrap().push(case);
    std::fs::write(moved.join("manifest.json"), m.to_string()).unwrap();
    let e = refused(&[&a, &moved], "moved");
    assert!(e.contains("is not in shard 2/2"), "{e}");

    // A manifest naming a folder outside the shard.
    let escape = d.join("escape");
    run(&c, "2/2", &escape, &[]);
    let mut m = manifest(&escape);
    m["cases"][0]["case"]["folder"] = Value::from("../../elsewhere");
    std::fs::write(escape.join("manifest.json"), m.to_string()).unwrap();
    let e = refused(&[&a, &escape], "escape");
    assert!(e.contains("no plain folder name"), "{e}");

    // Not a campaign folder at all; an unfinished one.
    let e = refused(&[&a, &d], "not a folder");
    assert!(e.contains("no manifest.json"), "{e}");
    let unfinished = d.join("unfinished");
    run(&c, "2/2", &unfinished, &[]);
    std::fs::remove_file(unfinished.join("campaign.json")).unwrap();
    let e = refused(&[&a, &unfinished], "unfinished");
    assert!(e.contains("did not finish"), "{e}");

    // The output may not be a shard.
    let o = rig(&["campaign", "merge", s(&a), s(&b), "--out", s(&a)]);
    assert_eq!(o.status.code(), Some(2), "{}", ok(&o));
    assert!(ok(&o).contains("is one of the shards"), "{}", ok(&o));
    assert!(a.join("manifest.json").exists());
}

/// `rig campaign list` with each engine's variables: the shard printed, and the engines'
/// numberings agreeing with `K/N`.
#[test]
fn each_engine_s_variables_pick_the_shard_and_lists_cover_the_campaign() {
    let d = temp_dir("shards-engines");
    let c = campaign(&d, "c", "");
    let list = |args: &[&str], env: &[(&str, &str)]| {
        let mut cmd = Command::new(rig_bin());
        cmd.args(["campaign", "list", s(&c), "--json"]).args(args);
        for k in [
            "SLURM_ARRAY_TASK_ID",
            "SLURM_ARRAY_TASK_MIN",
            "SLURM_ARRAY_TASK_MAX",
            "SLURM_ARRAY_TASK_COUNT",
            "SLURM_ARRAY_TASK_STEP",
            "JOB_COMPLETION_INDEX",
            "CI_NODE_INDEX",
            "CI_NODE_TOTAL",
            "TEST_SHARD_INDEX",
            "TEST_TOTAL_SHARDS",
            "TEST_SHARD_STATUS_FILE",
        ] {
            cmd.env_remove(k);
        }
        cmd.envs(env.iter().copied());
        let o = cmd.output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{}", ok(&o));
        String::from_utf8(o.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<Value>(l).unwrap())
            .collect::<Vec<_>>()
    };
    let all = list(&[], &[]);
    assert_eq!(all.len(), 12);
    let ids: Vec<&str> = all.iter().map(|v| v["id"].as_str().unwrap()).collect();
    let mut seen = Vec::new();
    for k in 1..=3u32 {
        let given = list(&["--shard", &format!("{k}/3")], &[]);
        let k0 = (k - 1).to_string();
        let k1 = k.to_string();
        let slurm = list(
            &["--shard", "slurm"],
            &[
                ("SLURM_ARRAY_TASK_ID", &(k + 9).to_string()),
                ("SLURM_ARRAY_TASK_MIN", "10"),
                ("SLURM_ARRAY_TASK_MAX", "12"),
                ("SLURM_ARRAY_TASK_COUNT", "3"),
            ],
        );
        let k8s = list(
            &["--shard", "kubernetes/3"],
            &[("JOB_COMPLETION_INDEX", &k0)],
        );
        let gitlab = list(
            &["--shard", "gitlab"],
            &[("CI_NODE_INDEX", &k1), ("CI_NODE_TOTAL", "3")],
        );
        let status = d.join(format!("bazel-status-{k}"));
        let bazel = list(
            &["--shard", "bazel"],
            &[
                ("TEST_SHARD_INDEX", &k0),
                ("TEST_TOTAL_SHARDS", "3"),
                ("TEST_SHARD_STATUS_FILE", s(&status)),
            ],
        );
        assert!(status.exists(), "Bazel's shard status file is touched");
        for other in [&slurm, &k8s, &gitlab, &bazel] {
            assert_eq!(other, &given, "shard {k}");
        }
        for v in &given {
            assert_eq!(v["shard"], k);
            seen.push(v["id"].as_str().unwrap().to_string());
        }
    }
    seen.sort();
    let mut want: Vec<String> = ids.iter().map(|s| s.to_string()).collect();
    want.sort();
    assert_eq!(seen, want, "the shards' lists cover the campaign once");

    // What is wrong is named.
    let o = Command::new(rig_bin())
        .args(["campaign", "list", s(&c), "--shard", "kubernetes/3"])
        .env_remove("JOB_COMPLETION_INDEX")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        ok(&o).contains("JOB_COMPLETION_INDEX is not set"),
        "{}",
        ok(&o)
    );
    let o = rig(&["campaign", "list", s(&c), "--shard", "0/3"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(ok(&o).contains("K counts from 1"), "{}", ok(&o));
}

/// A case keeps its id and shard when other cases are added to the campaign.
#[test]
fn a_case_keeps_its_shard_when_cases_are_added() {
    let d = temp_dir("shards-stable");
    let small = campaign(&d, "small", "");
    let big = d.join("big.toml");
    let text = std::fs::read_to_string(&small).unwrap().replace(
        "kappa = [1.0, 2.0, 3.5, 4.0, 4.5]",
        "kappa = [0.5, 1.0, 2.0, 3.0, 3.5, 4.0, 4.5, 5.0]",
    ) + "[[case]]\nname = \"added\"\nkappa = 1.5\n";
    std::fs::write(&big, text).unwrap();
    // Every case's (name, id, shard of 5), from the five shards' lists.
    let shards_of = |f: &Path| {
        let mut v = Vec::new();
        for k in 1..=5 {
            let o = rig(&[
                "campaign",
                "list",
                s(f),
                "--shard",
                &format!("{k}/5"),
                "--json",
            ]);
            assert_eq!(o.status.code(), Some(0), "{}", ok(&o));
            for l in String::from_utf8(o.stdout).unwrap().lines() {
                let j: Value = serde_json::from_str(l).unwrap();
                assert_eq!(j["shard"], k);
                v.push((
                    j["case"]["name"].as_str().unwrap().to_string(),
                    j["id"].as_str().unwrap().to_string(),
                    k,
                ));
            }
        }
        v
    };
    let (a, b) = (shards_of(&small), shards_of(&big));
    assert_eq!((a.len(), b.len()), (12, 19));
    for case in &a {
        assert!(
            b.contains(case),
            "{case:?} changed its id or shard when cases were added"
        );
    }
}

/// An interrupted shard: the merge is marked interrupted, its cases not run listed, exit 4.
#[test]
fn an_interrupted_shard_makes_the_merge_interrupted() {
    let d = temp_dir("shards-interrupted");
    let c = d.join("long.toml");
    let base = repo_root().join("scenarios/fault_base.toml");
    let kappas: Vec<String> = (0..40)
        .map(|i| format!("{}", 1.0 + 0.1 * f64::from(i)))
        .collect();
    std::fs::write(
        &c,
        format!(
            "name = \"long\"\nbase = {base:?}\n[grid]\nkappa = [{}]\n",
            kappas.join(", ")
        ),
    )
    .unwrap();
    let (a, b) = (d.join("a"), d.join("b"));
    let o = rig(&[
        "campaign",
        s(&c),
        "--shard",
        "1/2",
        "--out",
        s(&a),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", ok(&o));
    // Shard 2 stopped by SIGINT once it has begun: its manifest is written after its signal
    // handlers are in place and before its first case starts.
    let mut child = Command::new(rig_bin())
        .args([
            "campaign",
            s(&c),
            "--shard",
            "2/2",
            "--threads",
            "1",
            "--quiet",
            "--out",
            s(&b),
        ])
        .spawn()
        .unwrap();
    let t = std::time::Instant::now();
    loop {
        let done = std::fs::read_dir(&d).unwrap().any(|e| {
            let p = e.unwrap().path();
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(".b.partial-")
                && p.join("manifest.json").exists()
        });
        if done {
            break;
        }
        assert!(t.elapsed().as_secs() < 120, "shard 2 never began");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(4));
    let shard2 = comparable(&b);
    let not_run = shard2["not_run"].as_array().unwrap().len();
    assert!(not_run > 0, "{shard2}");

    let merged = d.join("merged");
    let o = rig(&["campaign", "merge", s(&a), s(&b), "--out", s(&merged)]);
    assert_eq!(o.status.code(), Some(4), "{}", ok(&o));
    let m = comparable(&merged);
    assert_eq!(m["interrupted"], true);
    assert_eq!(m["cases"], 40);
    assert_eq!(m["not_run"].as_array().unwrap().len(), not_run);
    assert_eq!(m["run"].as_u64().unwrap() as usize + not_run, 40, "{m}");
    let summary = std::fs::read_to_string(merged.join("summary.md")).unwrap();
    assert!(summary.contains("**INTERRUPTED**"), "{summary}");
}

/// A merge streams the shards' manifests and results: its memory (the merged `campaign.json`'s
/// `peak_rss_bytes`, the largest of the shards' and the merge's own) is flat with the case
/// count. Holding the manifests' cases, as it once did, adds about 1.4 kB a case: 14 MB at 10⁴.
#[test]
fn merge_memory_stays_flat_with_the_case_count() {
    let dir = temp_dir("shards-merge-memory");
    std::fs::write(
        dir.join("tiny.toml"),
        "name = \"tiny\"\nduration = 0.05\nkappa = 1.0\nspeed_ref = 100.0\nload = 0.5\n\
         [rates]\nplant_hz = 2000.0\ncontrol_hz = 1000.0\nfeedback_hz = 1000.0\n\
         [[expect]]\nkind = \"no_jump\"\n",
    )
    .unwrap();
    let peak = |n: usize| {
        let axis = |from: f64| {
            (0..n)
                .map(|i| format!("{}", from + i as f64 * 1e-3))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let c = dir.join(format!("m{n}.toml"));
        std::fs::write(
            &c,
            format!(
                "base = \"tiny.toml\"\n[grid]\nkappa = [{}]\nu2_0 = [{}]\n",
                axis(1.0),
                axis(3.0)
            ),
        )
        .unwrap();
        let shards: Vec<PathBuf> = (1..=2).map(|k| dir.join(format!("m{n}-{k}"))).collect();
        for (k, out) in shards.iter().enumerate() {
            let shard = format!("{}/2", k + 1);
            let o = rig(&["campaign", s(&c), "--shard", &shard, "--threads", "1"]
                .into_iter()
                .chain(["--out", s(out), "--quiet"])
                .collect::<Vec<_>>());
            assert_eq!(o.status.code(), Some(0), "{}", ok(&o));
        }
        let merged = dir.join(format!("m{n}-merged"));
        let o = rig(&[
            "campaign",
            "merge",
            s(&shards[0]),
            s(&shards[1]),
            "--out",
            s(&merged),
            "--quiet",
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", ok(&o));
        let v: Value =
            serde_json::from_str(&std::fs::read_to_string(merged.join("campaign.json")).unwrap())
                .unwrap();
        assert_eq!(v["passed"].as_u64(), Some((n * n) as u64));
        let m = manifest(&merged);
        assert_eq!(m["cases"].as_array().map(Vec::len), Some(n * n));
        let rss = v["peak_rss_bytes"]
            .as_u64()
            .expect("peak RSS in campaign.json");
        for d in shards.iter().chain([&merged]) {
            let _ = std::fs::remove_dir_all(d);
        }
        rss
    };
    let small = peak(10);
    let large = peak(100);
    assert!(
        large < small + 2_000_000,
        "merged peak RSS {small} B for 100 cases, {large} B for 10 000"
    );
    // The figure is the rig's own, not that of the test harness that started it (hundreds of
    // MB with every test running): `ru_maxrss` would carry the parent's across `exec`.
    assert!(large < 64_000_000, "merged peak RSS {large} B");
}
