//! Every JSON document the rig writes against its JSON Schema (`docs/schemas/`, generated from
//! the types by `rig schema`; a unit test keeps the shipped files equal to the generated ones),
//! validated by Python's `jsonschema` (draft 2020-12) on real outputs: an in-process run's
//! report, a campaign's `campaign.json`, `results.jsonl` lines and case reports (a passing and
//! a failing case), a prediction, the node setups, a sweep. And the check can fail: a report
//! with a field of the wrong type is rejected.

use ifoc_tests::{python, repo_root, rig, temp_dir};
use std::path::{Path, PathBuf};
use std::process::Command;

fn schema(name: &str) -> PathBuf {
    repo_root()
        .join("docs/schemas")
        .join(format!("{name}.schema.json"))
}

/// Runs the witness; returns whether every document validated, and what it printed.
fn validate(name: &str, docs: &[&Path], lines: bool) -> (bool, String) {
    let mut c = Command::new(python());
    c.arg(repo_root().join("scripts/crosscheck/schema_witness.py"));
    if lines {
        c.arg("--lines");
    }
    let o = c
        .arg(schema(name))
        .args(docs)
        .output()
        .expect("run the schema witness");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (o.status.success(), text)
}

fn assert_valid(name: &str, docs: &[&Path]) {
    let (ok, text) = validate(name, docs, false);
    assert!(ok, "{name}: {text}");
}

/// Runs `rig args`, which must exit with one of `codes`, and keeps its standard output.
fn stdout_to(dir: &Path, file: &str, args: &[&str], codes: &[i32]) -> PathBuf {
    let o = rig(args);
    assert!(
        o.status.code().is_some_and(|c| codes.contains(&c)) && !o.stdout.is_empty(),
        "rig {args:?}: {:?} {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    let p = dir.join(file);
    std::fs::write(&p, &o.stdout).unwrap();
    p
}

#[test]
fn every_json_the_rig_writes_validates_against_its_schema() {
    let root = repo_root();
    let dir = temp_dir("schemas");
    let base = root.join("scenarios/fault_base.toml");

    // An in-process run's report, with its recording's figures.
    let sim = dir.join("sim");
    let o = rig(&[
        "sim",
        base.to_str().unwrap(),
        "--out",
        sim.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_valid("report", &[&sim.join("report.json")]);

    // A campaign with a passing and a failing case: campaign.json, each results.jsonl line,
    // each case's report (the failing one kept whole, the passing one its report only).
    let fig4 = root.join("scenarios/fig4_kappa4_ramp.toml");
    let c = dir.join("c.toml");
    std::fs::write(
        &c,
        format!(
            "name = \"s\"\nbase = {:?}\n\n[[case]]\nname = \"k4\"\nkappa = 4.0\n\n[[case]]\nname = \"k2\"\nkappa = 2.0\n",
            fig4.to_str().unwrap()
        ),
    )
    .unwrap();
    let camp = dir.join("campaign");
    let o = rig(&[
        "campaign",
        c.to_str().unwrap(),
        "--out",
        camp.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(1), "κ = 2 fails its jump expectation");
    assert_valid("campaign", &[&camp.join("campaign.json")]);
    assert_valid("manifest", &[&camp.join("manifest.json")]);
    let list = stdout_to(
        &dir,
        "list.jsonl",
        &[
            "campaign",
            "list",
            c.to_str().unwrap(),
            "--json",
            "--shard",
            "1/1",
        ],
        &[0],
    );
    let (ok, text) = validate("case-list", &[&list], true);
    assert!(ok, "case-list: {text}");
    assert!(text.contains("\"documents\": 2"), "{text}");
    let (ok, text) = validate("case", &[&camp.join("results.jsonl")], true);
    assert!(ok, "case: {text}");
    assert!(text.contains("\"documents\": 2"), "{text}");
    assert_valid(
        "report",
        &[
            &camp.join("cases/k4/report.json"),
            &camp.join("cases/k2/report.json"),
        ],
    );

    // `rig predict --json`, the node setups of `rig resolve`, `rig sweep --json`.
    let p = stdout_to(
        &dir,
        "predict.json",
        &["predict", "--kappa", "4", "--json"],
        &[0],
    );
    assert_valid("prediction", &[&p]);
    let setups = dir.join("setups");
    let o = rig(&[
        "resolve",
        base.to_str().unwrap(),
        "--out",
        setups.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_valid("plant-setup", &[&setups.join("plant.json")]);
    assert_valid("controller-setup", &[&setups.join("controller.json")]);
    let sweep = stdout_to(
        &dir,
        "sweep.json",
        &[
            "sweep",
            fig4.to_str().unwrap(),
            "--rates",
            "0.2,0.4",
            "--json",
        ],
        // Two rates are too few for the extrapolation to meet its tolerance: exit 1, and the
        // report is written all the same.
        &[0, 1],
    );
    assert_valid("sweep", &[&sweep]);
}

#[test]
fn a_report_that_breaks_its_schema_is_rejected() {
    let dir = temp_dir("schemas-bad");
    let sim = dir.join("sim");
    let base = repo_root().join("scenarios/fault_base.toml");
    let o = rig(&[
        "sim",
        base.to_str().unwrap(),
        "--out",
        sim.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success());
    let mut r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sim.join("report.json")).unwrap()).unwrap();
    for (field, wrong) in [
        ("passed", serde_json::json!("yes")),
        ("validity", serde_json::json!(null)),
    ] {
        let mut bad = r.clone();
        bad[field] = wrong;
        let p = dir.join(format!("bad-{field}.json"));
        std::fs::write(&p, bad.to_string()).unwrap();
        let (ok, text) = validate("report", &[&p], false);
        assert!(!ok, "a report with {field} broken validated: {text}");
    }
    // An unknown mode's figures in `extra` are refused too: it is one of the two modes'.
    r["extra"] = serde_json::json!({ "sim": 1 });
    let p = dir.join("bad-extra.json");
    std::fs::write(&p, r.to_string()).unwrap();
    let (ok, text) = validate("report", &[&p], false);
    assert!(!ok, "{text}");
}
