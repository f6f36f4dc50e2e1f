//! The input domain, end to end against the real `rig` binary: absurd finite values are refused
//! with the range and unit (exit 2) instead of hanging, printing inf or NaN, or panicking; the
//! documented table equals the code's; campaigns are bounded, keep distinct folders, and an
//! interrupted campaign keeps what finished.

use ifoc_tests::{repo_root, rig, rig_bin, temp_dir};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;

fn text(o: &Output) -> String {
    format!(
        "exit {:?}\nstdout: {}\nstderr: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `rig args` must exit 2 with every piece of `want` in its stderr.
fn refused(args: &[&str], want: &[&str]) {
    let o = rig(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "rig {args:?}: {}", text(&o));
    for w in want {
        assert!(err.contains(w), "rig {args:?}: no {w:?} in {}", text(&o));
    }
}

#[test]
fn absurd_drive_flags_are_refused_with_their_range() {
    let cases: &[(&[&str], &[&str])] = &[
        // Hung in the eigenvalue decomposition.
        (
            &["predict", "--u2-0", "1e305"],
            &["--u2-0", "[0.01, 1000] A", "1e305"],
        ),
        (
            &["predict", "--kp", "1e305"],
            &["--kp", "[1e-5, 100] A s/rad"],
        ),
        (&["plot", "--kp", "1e304"], &["--kp", "[1e-5, 100] A s/rad"]),
        // "1 unit of r* = inf N·m".
        (
            &["predict", "--u2-0", "1e300"],
            &["--u2-0", "[0.01, 1000] A"],
        ),
        // An equilibrium off by 40 orders of magnitude.
        (
            &["predict", "--u2-0", "1e50"],
            &["--u2-0", "[0.01, 1000] A"],
        ),
        // No equilibrium and NaN folds with exit 0.
        (
            &["predict", "--kappa", "1e308"],
            &["--kappa", "[0.01, 100]"],
        ),
        (
            &["predict", "--load", "1e308"],
            &["--load", "[-1e5, 1e5] N·m"],
        ),
        (
            &["predict", "--w-ref", "1e308"],
            &["--w-ref", "[-1e4, 1e4] rad/s"],
        ),
        (&["predict", "--c4", "0"], &["--c4", "[0.1, 1e6] 1/(kg m²)"]),
        (&["plot", "--kappa-max", "1e9"], &["--kappa-max"]),
        // Within each flag's range, but not together: r* = 3e9.
        (
            &["predict", "--u2-0", "0.01", "--load", "1e5"],
            &["r*", "u2_0"],
        ),
        (
            &["predict", "--u2-0", "0.01", "--load-max", "1e5"],
            &["--load-max", "r*"],
        ),
    ];
    for (args, want) in cases {
        refused(args, want);
    }
}

#[test]
fn the_edges_of_the_domain_predict_finite_values() {
    for args in [
        &[
            "--u2-0", "1000", "--kp", "100", "--ki", "1000", "--kappa", "100",
        ][..],
        &[
            "--u2-0", "0.01", "--kp", "1e-5", "--ki", "1e-5", "--kappa", "0.01",
        ],
        &[
            "--c1", "1e4", "--c2", "1e-3", "--c4", "1e6", "--load", "-1e5", "--u2-0", "1000",
        ],
        &["--w-ref", "-1e4", "--kappa", "4", "--load", "1"],
    ] {
        let mut all = vec!["predict", "--json"];
        all.extend_from_slice(args);
        let o = rig(&all);
        assert!(o.status.success(), "{args:?}: {}", text(&o));
        let s = String::from_utf8_lossy(&o.stdout);
        // serde_json writes a non-finite f64 as null: every number must be present.
        let v: Value = serde_json::from_str(&s).unwrap();
        assert!(
            !v["equilibria"].as_array().unwrap().is_empty(),
            "{args:?}: {s}"
        );
        for e in v["equilibria"].as_array().unwrap() {
            for k in ["r", "iq", "slip", "flux"] {
                assert!(e[k].is_f64(), "{args:?}: {k} = {}", e[k]);
            }
            for z in e["eigenvalues"].as_array().unwrap() {
                assert!(z[0].is_f64() && z[1].is_f64(), "{args:?}: {z}");
            }
        }
        assert!(
            v["torque_scale_nm"].is_f64() && v["r_star"].is_f64(),
            "{args:?}: {s}"
        );
    }
}

const TINY: &str = r#"
name = "tiny"
duration = 0.2
kappa = 1.0
speed_ref = 100.0
load = 0.5

[rates]
plant_hz = 2000.0
control_hz = 1000.0
feedback_hz = 1000.0

[[expect]]
kind = "no_jump"
"#;

fn write(dir: &Path, name: &str, body: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, body).unwrap();
    p
}

#[test]
fn absurd_scenario_values_are_refused_at_their_line_and_column() {
    let dir = temp_dir("domain-scenarios");
    let cases: &[(&str, &str, &str)] = &[
        ("kind = \"no_jump\"", "kind = \"no_jump\"\n[drive]\nu2_0 = 4.0\nkp = 1e305\nki = 2.0", ":17:6: kp must be in [1e-5, 100] A s/rad"),
        ("duration = 0.2", "duration = 1e308", ":3:12: duration must be in (0, 1e6] s"),
        ("plant_hz = 2000.0", "plant_hz = 1e308", ":9:12: plant_hz must be in [1, 1e6] Hz"),
        ("control_hz = 1000.0", "control_hz = 1e-300", ":10:14: control_hz must be in [1, 1e6] Hz"),
        ("duration = 0.2", "duration = 1e5", "plant steps; must be in [1, 1e8]"),
        ("load = 0.5", "load = { initial = 0.0, segment = [{ from = 0.0, until = 0.2, kind = \"ramp\", to = 1e308 }] }", ":6:36: load: `to` must be in [-1e5, 1e5] N·m"),
        ("kind = \"no_jump\"", "kind = \"speed_error\"\nmax = 1.0\nafter = 1e9", ":16:9: after must be in [0, 1e6] s"),
        ("kind = \"no_jump\"", "kind = \"speed_error\"\nmax = 1.0\nafter = nan", ":16:9: after must be in [0, 1e6] s, got NaN"),
        ("kind = \"no_jump\"", "kind = \"speed_error\"\nmax = 1.0\nafter = 5.0", ":13:1: after = 5 s is not before the end of the run (0.2 s)"),
        ("kind = \"no_jump\"", "kind = \"no_jump\"\n[[fault]]\nkind = \"delay_frames\"\ntarget = \"command\"\nat = 0.1\nduration = 0.05\ndelay = 1e300", ":20:9: delay must be in (0, 100] s"),
    ];
    for (i, (from, to, want)) in cases.iter().enumerate() {
        let body = TINY.replace(from, to);
        assert_ne!(body, TINY);
        let p = write(&dir, &format!("s{i}.toml"), &body);
        let out = dir.join(format!("out{i}"));
        refused(
            &["sim", p.to_str().unwrap(), "--out", out.to_str().unwrap()],
            &[want],
        );
        assert!(!out.exists(), "nothing is written for bad input");
    }
}

#[test]
fn user_numbers_never_panic_in_conversions() {
    let fig4 = repo_root().join("scenarios/fig4_kappa4_ramp.toml");
    let fig4 = fig4.to_str().unwrap();
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["can", "send", "CurrentCommand", "Id=4", "--period", "1e300"],
            &["--period", "[1e-6, 3600] s"],
        ),
        (
            &["can", "send", "CurrentCommand", "Id=4", "--period=-1"],
            &["--period"],
        ),
        (
            &["can", "listen", "--timeout", "1e300"],
            &["--timeout", "s"],
        ),
        (
            &["run", fig4, "--time-scale", "1e-300"],
            &["--time-scale", "[0.001, 1000]"],
        ),
        (&["bench", "rt", "--time-scale", "1e300"], &["--time-scale"]),
        (
            &["bench", "telemetry", "--seconds", "1e300"],
            &["--seconds"],
        ),
        (
            &["sweep", fig4, "--rates", "1e-300"],
            &["--rates", "[1e-6, 1e5] N·m/s"],
        ),
        // In range, but the stretched run would take 10⁹ plant steps.
        (
            &["sweep", fig4, "--rates", "0.1,1e-5"],
            &["--rates 0.00001", "plant steps"],
        ),
        (&["campaign", "x.toml", "--threads", "0"], &["--threads"]),
    ];
    for (args, want) in cases {
        refused(args, want);
    }
}

fn base_dir(name: &str) -> PathBuf {
    let dir = temp_dir(name);
    write(&dir, "tiny.toml", TINY);
    dir
}

#[test]
fn a_huge_grid_is_refused_before_it_is_built() {
    let dir = base_dir("domain-huge");
    let axis = (1..=1000)
        .map(|i| format!("{}", 1.0 + f64::from(i) * 1e-3))
        .collect::<Vec<_>>()
        .join(", ");
    let c = write(
        &dir,
        "c.toml",
        &format!("base = \"tiny.toml\"\n[grid]\nkappa = [{axis}]\nu2_0 = [{axis}]\nki = [{axis}]\nkp = [{axis}]\n"),
    );
    let out = dir.join("out");
    refused(
        &[
            "campaign",
            c.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        &[
            "c.toml:2:1:",
            "1000000000000 cases",
            "limit of 100000",
            "--max-cases",
        ],
    );
    // The limit is a flag.
    let small = write(
        &dir,
        "s.toml",
        "base = \"tiny.toml\"\n[grid]\nkappa = [1.0, 1.1, 1.2]\n",
    );
    refused(
        &[
            "campaign",
            small.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--max-cases",
            "2",
        ],
        &["3 cases", "limit of 2"],
    );
    let o = rig(&[
        "campaign",
        small.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--max-cases",
        "3",
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
}

#[test]
fn campaign_cases_never_share_a_folder() {
    let dir = base_dir("domain-folders");
    let dup = write(
        &dir,
        "dup.toml",
        "base = \"tiny.toml\"\n[grid]\nkappa = [1.0, 1.5, 1.0]\n",
    );
    refused(
        &[
            "campaign",
            dup.to_str().unwrap(),
            "--out",
            dir.join("o1").to_str().unwrap(),
        ],
        &["dup.toml:3:20:", "twice"],
    );
    let named = write(
        &dir,
        "named.toml",
        "base = \"tiny.toml\"\n[[case]]\nname = \"a\"\nkappa = 1.0\n[[case]]\nname = \"a\"\nkappa = 1.5\n",
    );
    refused(
        &[
            "campaign",
            named.to_str().unwrap(),
            "--out",
            dir.join("o2").to_str().unwrap(),
        ],
        &["named.toml:5:1:", "two cases are named \"a\""],
    );
    let long = "x".repeat(400);
    let clash = write(
        &dir,
        "clash.toml",
        &format!("base = \"tiny.toml\"\n[[case]]\nname = \"a/b\"\nkappa = 1.0\n[[case]]\nname = \"a_b\"\nkappa = 1.1\n[[case]]\nname = \".\"\nkappa = 1.2\n[[case]]\nname = \"..\"\nkappa = 1.3\n[[case]]\nname = \"{long}\"\nkappa = 1.4\n[[case]]\nname = \"{long}y\"\nkappa = 1.5\n"),
    );
    let out = dir.join("o3");
    let o = rig(&[
        "campaign",
        clash.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let folders: Vec<String> = std::fs::read_dir(out.join("cases"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(folders.len(), 6, "{folders:?}");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("campaign.json")).unwrap()).unwrap();
    for r in v["results"].as_array().unwrap() {
        let folder = r["case"]["folder"].as_str().unwrap();
        let report: Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("cases").join(folder).join("report.json")).unwrap(),
        )
        .unwrap();
        // Each folder holds its own case's run.
        let name = r["case"]["name"].as_str().unwrap();
        assert_eq!(report["scenario"]["name"], format!("tiny[{name}]"));
    }
    assert!(out.join("cases/a_b/report.json").exists());
    assert!(!out.join("cases/a").exists() && !out.join("b").exists());
}

#[test]
fn an_interrupted_campaign_keeps_its_finished_cases_and_lists_the_rest() {
    let dir = base_dir("domain-interrupt");
    let body = TINY.replace("duration = 0.2", "duration = 1.0");
    write(&dir, "tiny.toml", &body);
    let values = (0..40)
        .map(|i| format!("{}", 1.0 + f64::from(i) * 0.01))
        .collect::<Vec<_>>()
        .join(", ");
    let u2 = (0..50)
        .map(|i| format!("{}", 3.0 + f64::from(i) * 0.05))
        .collect::<Vec<_>>()
        .join(", ");
    // 2 000 cases: far more than can finish between the first one and the signal.
    let c = write(
        &dir,
        "c.toml",
        &format!("base = \"tiny.toml\"\n[grid]\nkappa = [{values}]\nu2_0 = [{u2}]\n"),
    );
    let out = dir.join("out");
    let mut child = std::process::Command::new(rig_bin())
        .args([
            "campaign",
            c.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "1",
            "--quiet",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the first finished case in the folder being written aside.
    let staged = dir
        .join(format!(".out.partial-{}", child.id()))
        .join("cases");
    let t0 = std::time::Instant::now();
    loop {
        let done = std::fs::read_dir(&staged)
            .map(|d| {
                d.filter_map(Result::ok)
                    .any(|e| e.path().join("summary.md").exists())
            })
            .unwrap_or(false);
        if done {
            break;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the campaign ended before a case finished"
        );
        assert!(t0.elapsed().as_secs() < 600, "no case finished");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let kill = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(4), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("interrupted"),
        "{}",
        text(&o)
    );
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("campaign.json")).unwrap()).unwrap();
    assert_eq!(v["interrupted"], true);
    assert_eq!(v["cases"], 2000);
    let ran = v["results"].as_array().unwrap();
    let not_run = v["not_run"].as_array().unwrap();
    assert!(!ran.is_empty() && !not_run.is_empty(), "{v}");
    assert_eq!(ran.len() + not_run.len(), 2000);
    assert_eq!(v["run"], ran.len());
    for r in ran {
        let folder = r["case"]["folder"].as_str().unwrap();
        assert!(
            out.join("cases").join(folder).join("report.json").exists(),
            "{folder}"
        );
    }
    let on_disk = std::fs::read_dir(out.join("cases")).unwrap().count();
    assert_eq!(
        on_disk,
        ran.len(),
        "every finished case, and only those, has its folder"
    );
    let junit = std::fs::read_to_string(out.join("junit.xml")).unwrap();
    ifoc_tests::assert_junit_valid(&out.join("junit.xml"));
    assert!(
        junit.contains(&format!("errors=\"{}\"", not_run.len())),
        "{junit}"
    );
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(summary.contains("INTERRUPTED") && summary.contains(not_run[0].as_str().unwrap()));
    assert!(!dir
        .join(format!(".out.partial-{}", std::process::id()))
        .exists());
}

#[test]
fn the_documented_ranges_are_the_code_table() {
    let path = repo_root().join("docs/input-ranges.md");
    let doc = std::fs::read_to_string(&path).unwrap();
    let begin = "<!-- table: generated from rig/src/experiment/domain.rs -->\n";
    let end = "<!-- end of table -->";
    let start = doc.find(begin).expect("table start marker") + begin.len();
    let stop = doc[start..].find(end).expect("table end marker") + start;
    // IFOC_BLESS=1 rewrites the table from the code (and the test still compares afterwards).
    if std::env::var_os("IFOC_BLESS").is_some() {
        let new = format!(
            "{}{}{}",
            &doc[..start],
            ifoc_rig::experiment::domain::markdown_table(),
            &doc[stop..]
        );
        std::fs::write(&path, new).unwrap();
    }
    let doc = std::fs::read_to_string(&path).unwrap();
    let start = doc.find(begin).expect("table start marker") + begin.len();
    let stop = doc[start..].find(end).expect("table end marker") + start;
    assert_eq!(
        &doc[start..stop],
        ifoc_rig::experiment::domain::markdown_table(),
        "docs/input-ranges.md is out of date: paste ifoc_rig::experiment::domain::markdown_table() between the markers"
    );
}
