//! `rig predict`: the table, the JSON schema, and errors for bad input.

use ifoc_tests::{rig, temp_dir};
use serde_json::Value;

fn json(args: &[&str]) -> Value {
    let mut all = vec!["predict", "--json"];
    all.extend_from_slice(args);
    let out = rig(&all);
    assert!(
        out.status.success(),
        "rig {all:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("valid JSON")
}

#[test]
fn json_for_kappa_4_has_three_equilibria_and_both_folds() {
    let v = json(&["--kappa", "4", "--load", "2.5"]);
    assert_eq!(v["schema_version"], 2);
    let eq = v["equilibria"].as_array().unwrap();
    assert_eq!(eq.len(), 3);
    let stab: Vec<&str> = eq
        .iter()
        .map(|e| e["stability"].as_str().unwrap())
        .collect();
    assert_eq!(stab, ["stable", "unstable", "stable"]);
    assert_eq!(v["operating_point"], 0);
    // Folds against the closed forms of the library (and the paper's κ = 4 values of f(r1), f(r2)).
    let (down, up) = ifoc_theory::fold_loads(4.0).unwrap();
    let f = &v["folds"];
    assert!((f["r_star_up"].as_f64().unwrap() - up).abs() < 1e-12);
    assert!((f["r_star_down"].as_f64().unwrap() - down).abs() < 1e-12);
    assert!((up - 0.536158).abs() < 1e-6 && (down - 0.466281).abs() < 1e-6);
    let load_up = f["load_up_nm"].as_f64().unwrap();
    // T_m = r* c5 c2 u2⁰² / c1 − (c3/c4) w_ref with the defaults.
    let want = up * 2.86 * 1.56 * 16.0 / 13.67 - 0.59 / 1176.0 * 100.0;
    assert!((load_up - want).abs() < 1e-9, "{load_up} vs {want}");
    // No certificate where three equilibria exist.
    assert!(eq.iter().all(|e| e["certificate"]["holds"] == false));
}

#[test]
fn json_for_tuned_drive_is_certified_with_a_margin_around_one() {
    let v = json(&["--load", "1.0"]);
    assert_eq!(v["equilibria"].as_array().unwrap().len(), 1);
    assert!(v["folds"].is_null());
    assert_eq!(v["equilibria"][0]["certificate"]["holds"], true);
    let lo = v["margin"]["kappa_low"].as_f64().unwrap();
    let hi = v["margin"]["kappa_high"].as_f64().unwrap();
    assert!(lo < 1.0 && hi > 1.0, "{lo} {hi}");
    // Tuned: r equals r* (the paper's remark after (37)).
    let r = v["equilibria"][0]["r"].as_f64().unwrap();
    assert!((r - v["r_star"].as_f64().unwrap()).abs() < 1e-12);
}

#[test]
fn table_names_the_jump_loads() {
    let out = rig(&["predict", "--kappa", "4"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("jump UP"), "{text}");
    assert!(text.contains("2.7497 N·m"), "{text}");
    assert!(text.contains("2.3848 N·m"), "{text}");
}

#[test]
fn hopf_point_is_reported_for_a_slow_speed_loop() {
    let v = json(&["--kappa", "2", "--kp", "0.005", "--ki", "2"]);
    let h = v["hopf"].as_array().unwrap();
    assert_eq!(h.len(), 1, "{h:?}");
    let load = h[0]["load_nm"].as_f64().unwrap();
    assert!(load > 0.0 && load < 10.0);
    // Below the Hopf load the operating point is unstable, above it stable.
    let below = json(&[
        "--kappa",
        "2",
        "--kp",
        "0.005",
        "--ki",
        "2",
        "--load",
        &format!("{}", load - 0.2),
    ]);
    let above = json(&[
        "--kappa",
        "2",
        "--kp",
        "0.005",
        "--ki",
        "2",
        "--load",
        &format!("{}", load + 0.2),
    ]);
    assert_eq!(below["equilibria"][0]["stability"], "unstable");
    assert_eq!(above["equilibria"][0]["stability"], "stable");
}

fn fails_with(args: &[&str], needle: &str) {
    let out = rig(args);
    assert_eq!(
        out.status.code(),
        Some(2),
        "rig {args:?} should fail with exit code 2"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(needle),
        "rig {args:?}: stderr lacks {needle:?}:\n{err}"
    );
}

#[test]
fn bad_flags_are_rejected_naming_the_flag() {
    fails_with(&["predict", "--kappa", "0"], "--kappa");
    fails_with(&["predict", "--kappa=-2"], "must be in [0.01, 100], got -2");
    fails_with(&["predict", "--u2-0", "0"], "--u2-0");
    fails_with(&["predict", "--c3", "-0.5"], "--c3");
    fails_with(&["predict", "--ki", "abc"], "is not a number");
    fails_with(&["predict", "--kappa", "inf"], "--kappa");
}

#[test]
fn bad_scenario_files_are_rejected_with_file_line_and_column() {
    let dir = temp_dir("predict-bad-scenario");
    let good = "duration = 10.0\nkappa = 4.0\nspeed_ref = 100.0\nload = 0.0\n\n[drive]\nu2_0 = 4.0\nkp = 0.1\nki = 2.0\n";
    let path = dir.join("s.toml");
    std::fs::write(&path, good).unwrap();
    let p = path.to_str().unwrap();
    let v = json(&["--scenario", p]);
    assert_eq!(v["system"]["kappa"], 4.0);
    // A flag overrides the file.
    let v = json(&["--scenario", p, "--kappa", "2"]);
    assert_eq!(v["system"]["kappa"], 2.0);

    std::fs::write(&path, good.replace("ki = 2.0", "ki = 2.0\nkd = 0.1")).unwrap();
    fails_with(
        &["predict", "--scenario", p],
        "s.toml:10:1: unknown field `kd`",
    );
    std::fs::write(&path, good.replace("u2_0 = 4.0", "u2_0 = 0")).unwrap();
    fails_with(&["predict", "--scenario", p], "s.toml:7:8:");
    std::fs::write(&path, good.replace("kappa = 4.0", "kappa = -4.0")).unwrap();
    fails_with(
        &["predict", "--scenario", p],
        "s.toml:2:9: kappa: value at t = 0 must be in [0.01, 100]",
    );
    std::fs::write(&path, good.replace("kp = 0.1", "kp = \"fast\"")).unwrap();
    fails_with(&["predict", "--scenario", p], "s.toml:8:6:");
    fails_with(
        &[
            "predict",
            "--scenario",
            dir.join("missing.toml").to_str().unwrap(),
        ],
        "cannot read",
    );
}

#[test]
fn a_generating_load_is_accepted() {
    let v = json(&["--load", "-1.5", "--kappa", "0.8"]);
    let r = v["equilibria"][0]["r"].as_f64().unwrap();
    assert!(r < 0.0, "negative torque, negative current: {r}");
}

#[test]
fn plot_writes_every_figure_as_svg() {
    let dir = temp_dir("plot-cli");
    let out = rig(&[
        "plot",
        "--kappa",
        "4",
        "--out",
        dir.to_str().unwrap(),
        "--grid",
        "24",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "fold_locus.svg",
        "fold_locus_nm.svg",
        "branch_diagram.svg",
        "certified_region.svg",
        "hopf_locus.svg",
    ] {
        let text = std::fs::read_to_string(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(text.contains("<svg"), "{f} is not SVG");
        assert!(text.contains("κ"), "{f} has no κ label");
    }
    let fig2 = std::fs::read_to_string(dir.join("branch_diagram.svg")).unwrap();
    assert!(
        fig2.contains("2.750") && fig2.contains("2.385"),
        "Fig. 2 annotates both folds in N·m"
    );
}

#[test]
fn campaign_cli_writes_junit_and_fails_when_a_case_fails() {
    let dir = temp_dir("campaign-cli");
    let base = ifoc_tests::repo_root().join("scenarios/fig4_kappa4_ramp.toml");
    let c = dir.join("c.toml");
    std::fs::write(&c, format!("name = \"t\"\nbase = {:?}\n\n[[case]]\nname = \"k4\"\nkappa = 4.0\n\n[[case]]\nname = \"k2\"\nkappa = 2.0\n", base.to_str().unwrap())).unwrap();
    let out = rig(&[
        "campaign",
        c.to_str().unwrap(),
        "--out",
        dir.join("out").to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "κ = 2 has no fold to jump at: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    let junit = std::fs::read_to_string(dir.join("out/junit.xml")).unwrap();
    assert!(
        junit.contains("tests=\"4\"") && junit.contains("failures=\"1\""),
        "{junit}"
    );
    // Valid against the JUnit XSDs of Jenkins' xUnit plugin, by xmllint.
    ifoc_tests::assert_junit_valid(&dir.join("out/junit.xml"));
    // junitparser, as CI servers' readers, sees a suite per case with its parameters, start and
    // host, and the failure typed, with the measured and accepted values in its text.
    let w = std::process::Command::new(ifoc_tests::python())
        .arg(ifoc_tests::repo_root().join("scripts/crosscheck/junit_witness.py"))
        .arg(dir.join("out/junit.xml"))
        .output()
        .unwrap();
    assert!(w.status.success(), "{}", String::from_utf8_lossy(&w.stderr));
    let seen: Value = serde_json::from_slice(&w.stdout).unwrap();
    let suites = seen["suites"].as_array().unwrap();
    assert_eq!(suites.len(), 2, "{seen}");
    let k2 = suites.iter().find(|s| s["name"] == "k2").unwrap();
    assert_eq!(k2["properties"]["kappa"], "2", "{k2}");
    assert_eq!(
        (k2["tests"].as_u64(), k2["failures"].as_u64()),
        (Some(2), Some(1)),
        "{k2}"
    );
    assert!(k2["timestamp"].as_str().unwrap().starts_with("20"), "{k2}");
    assert!(!k2["hostname"].as_str().unwrap().is_empty(), "{k2}");
    let failed: Vec<&Value> = k2["cases"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|c| c["results"].as_array().unwrap())
        .collect();
    assert_eq!(failed.len(), 1, "{k2}");
    assert_eq!(failed[0]["kind"], "Failure");
    assert_eq!(failed[0]["type"], "JumpUp", "{k2}");
    assert!(
        failed[0]["text"].as_str().unwrap().contains("accepted:"),
        "{k2}"
    );
    for s in suites {
        for c in s["cases"].as_array().unwrap() {
            let cls = c["classname"].as_str().unwrap();
            assert_eq!(cls, format!("t.{}", s["name"].as_str().unwrap()), "{c}");
            let out = c["system_out"].as_str().unwrap();
            assert!(out.contains("[[ATTACHMENT|"), "{c}");
            // The failing case's kept trace and plot are attached too; the passing one has none.
            for f in ["trace.csv", "timeseries.svg"] {
                assert_eq!(
                    out.contains(&format!("/cases/{}/{f}]]", s["name"].as_str().unwrap())),
                    s["name"] == "k2",
                    "{f}: {c}"
                );
            }
        }
    }
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out/campaign.json")).unwrap())
            .unwrap();
    assert_eq!(summary["cases"], 2);
    assert_eq!(summary["passed"], 1);
    assert!(dir.join("out/cases/k4/report.json").exists());
    // --keep failed (the default): the failing case keeps its trace and plot, to see why; the
    // passing one its report and summary only. --keep all and --keep none as they say.
    let has =
        |root: &str, case: &str, f: &str| dir.join(root).join("cases").join(case).join(f).exists();
    for f in ["trace.csv", "timeseries.svg", "report.json", "summary.md"] {
        assert!(has("out", "k2", f), "k2 keeps {f}");
    }
    assert!(!has("out", "k4", "trace.csv") && !has("out", "k4", "timeseries.svg"));
    for (keep, root) in [("all", "out-all"), ("none", "out-none")] {
        let o = rig(&[
            "campaign",
            c.to_str().unwrap(),
            "--out",
            dir.join(root).to_str().unwrap(),
            "--quiet",
            "--keep",
            keep,
        ]);
        assert_eq!(o.status.code(), Some(1), "{o:?}");
        ifoc_tests::assert_junit_valid(&dir.join(root).join("junit.xml"));
        for case in ["k2", "k4"] {
            assert!(has(root, case, "report.json"));
            assert_eq!(has(root, case, "trace.csv"), keep == "all", "{keep} {case}");
            assert_eq!(
                has(root, case, "timeseries.svg"),
                keep == "all",
                "{keep} {case}"
            );
        }
    }
}

/// `rig can decode --run-id N` checks the frames of run N: the frames of a live run (its report's
/// `extra.run_id`) are `Ok` under its identity and fail under the tools' own (0).
#[test]
fn can_decode_checks_the_frames_of_the_run_it_is_given() {
    use ifoc_protocol::{CurrentCommand, Message, MessageKind};
    let dir = temp_dir("can-decode-run-id");
    let c = ifoc_protocol::bundled_codec();
    let mut sender = c.sender(MessageKind::CurrentCommand).for_run(77);
    let mut log = String::new();
    for i in 0..5u32 {
        let mut f = c
            .encode(&Message::CurrentCommand(CurrentCommand {
                slip: 1.0,
                i_d: 4.0,
                i_q: 0.5,
            }))
            .frame;
        sender.stamp(&mut f).unwrap();
        let hex: String = f.payload().iter().map(|b| format!("{b:02X}")).collect();
        log.push_str(&format!(
            "({}.{:06}) vcan0 {:03X}#{hex}\n",
            1000,
            i * 1000,
            f.id
        ));
    }
    let p = dir.join("run77.log");
    std::fs::write(&p, log).unwrap();
    let ok = rig(&["can", "decode", p.to_str().unwrap(), "--run-id", "77"]);
    assert_eq!(
        ok.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&ok.stdout)
    );
    let other = rig(&["can", "decode", p.to_str().unwrap()]);
    assert_eq!(other.status.code(), Some(1));
    let text = String::from_utf8_lossy(&other.stdout);
    assert!(
        text.contains("WrongRun") || text.contains("WrongCrc"),
        "{text}"
    );
}

/// `rig run` never falls back silently: without SocketCAN on its bus (here an interface that
/// does not exist, or a kernel without CAN) it exits 3, says what to do and writes no folder;
/// with `--allow-sim` it runs in-process and its report says so.
#[test]
fn rig_run_without_socketcan_exits_3_unless_the_in_process_run_is_allowed() {
    let dir = temp_dir("run-no-socketcan");
    let scenario = ifoc_tests::repo_root().join("scenarios/kappa2_no_jump.toml");
    let out = dir.join("run");
    let args = |extra: &[&str]| {
        let mut v = vec![
            "run",
            scenario.to_str().unwrap(),
            "--bus",
            "ifocnone9",
            "--out",
            out.to_str().unwrap(),
        ];
        v.extend_from_slice(extra);
        v.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let a = args(&[]);
    let o = rig(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(
        err.contains("rig run needs SocketCAN on ifocnone9"),
        "{err}"
    );
    assert!(err.contains("--allow-sim"), "{err}");
    assert!(!out.exists(), "no folder without a run");
    let a = args(&["--allow-sim"]);
    let o = rig(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(
        err.contains("--allow-sim: running the scenario in-process"),
        "{err}"
    );
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["mode"], "sim");
}

/// `rig can decode LOG | head -c 64`: the reader goes away, the decoding goes on to its verdict
/// without printing (its frames are unstamped: not ok, exit 1), and nothing panics.
#[test]
fn a_closed_pipe_ends_rig_can_decode_quietly() {
    use std::io::Read;
    let dir = temp_dir("can-decode-pipe");
    let c = ifoc_protocol::bundled_codec();
    let f = c
        .encode(&ifoc_protocol::Message::CurrentCommand(
            ifoc_protocol::CurrentCommand {
                slip: 1.0,
                i_d: 4.0,
                i_q: 0.5,
            },
        ))
        .frame;
    let hex: String = f.payload().iter().map(|b| format!("{b:02X}")).collect();
    let mut log = String::new();
    for i in 0..50_000u32 {
        log.push_str(&format!(
            "({}.{:06}) vcan0 {:03X}#{hex}\n",
            1000 + i / 1000,
            (i % 1000) * 1000,
            f.id
        ));
    }
    let p = dir.join("big.log");
    std::fs::write(&p, log).unwrap();
    let mut child = std::process::Command::new(ifoc_tests::rig_bin())
        .args(["can", "decode", p.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = [0u8; 64];
    let n = child.stdout.as_mut().unwrap().read(&mut first).unwrap();
    assert!(n > 0, "it printed");
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("50000 frames, 50000 not ok"), "{err}");
}

/// Logging: `-v` shows info events on standard error (the run folder written, with its
/// files), the default shows none, `--quiet` nothing at all, and `RUST_LOG` decides when set.
#[test]
fn verbose_quiet_and_rust_log_set_what_rig_logs() {
    let dir = temp_dir("logging");
    let scenario = ifoc_tests::repo_root().join("scenarios/kappa2_no_jump.toml");
    let sim = |flags: &[&str], rust_log: Option<&str>| {
        let out = dir.join(format!("run{}", flags.join("").replace('-', "_")));
        let mut cmd = std::process::Command::new(ifoc_tests::rig_bin());
        cmd.args(flags)
            .args([
                "sim",
                scenario.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .env_remove("RUST_LOG");
        if let Some(v) = rust_log {
            cmd.env("RUST_LOG", v);
        }
        let o = cmd.output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{o:?}");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let verbose = sim(&["-v"], None);
    assert!(
        verbose.contains("INFO") && verbose.contains("run folder written"),
        "{verbose}"
    );
    assert!(verbose.contains("report.json"), "{verbose}");
    let default = sim(&[], None);
    assert!(!default.contains("INFO"), "{default}");
    let quiet = sim(&["--quiet"], None);
    assert!(quiet.is_empty(), "{quiet}");
    let env = sim(&[], Some("ifoc_rig=info"));
    assert!(env.contains("run folder written"), "{env}");
}

/// `--json` prints exactly the file the command wrote, and nothing else on standard output:
/// `rig sim` and `rig run --allow-sim` their report.json, `rig campaign` its campaign.json.
#[test]
fn json_prints_the_report_the_command_wrote() {
    let dir = temp_dir("json-outputs");
    let scenario = ifoc_tests::repo_root().join("scenarios/kappa2_no_jump.toml");
    let sim = dir.join("sim");
    let out = rig(&[
        "sim",
        scenario.to_str().unwrap(),
        "--out",
        sim.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed: Value = serde_json::from_slice(&out.stdout).expect("stdout is JSON");
    let written: Value =
        serde_json::from_str(&std::fs::read_to_string(sim.join("report.json")).unwrap()).unwrap();
    assert_eq!(printed, written);
    assert_eq!(printed["mode"], "sim");
    assert!(String::from_utf8_lossy(&out.stderr).contains("written to"));

    // rig run: on this kernel without CAN, in-process as asked (on one with a bus, over it).
    let run = dir.join("run");
    let out = rig(&[
        "run",
        scenario.to_str().unwrap(),
        "--allow-sim",
        "--out",
        run.to_str().unwrap(),
        "--json",
    ]);
    let printed: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not JSON ({e}): {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    let written: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("report.json")).unwrap()).unwrap();
    assert_eq!(printed, written);

    let c = dir.join("c.toml");
    std::fs::write(
        &c,
        format!(
            "name = \"j\"\nbase = {:?}\n\n[[case]]\nname = \"k2\"\nkappa = 2.0\n",
            scenario.to_str().unwrap()
        ),
    )
    .unwrap();
    let camp = dir.join("camp");
    let out = rig(&[
        "campaign",
        c.to_str().unwrap(),
        "--out",
        camp.to_str().unwrap(),
        "--json",
        "--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed: Value = serde_json::from_slice(&out.stdout).expect("stdout is JSON");
    let written: Value =
        serde_json::from_str(&std::fs::read_to_string(camp.join("campaign.json")).unwrap())
            .unwrap();
    assert_eq!(printed, written);
    assert_eq!(printed["cases"], 1);
}

/// The schema check can fail: what Jenkins' xUnit plugin rejects (`skipped` on `<testsuites>`, a
/// suite without its counts, a time with four decimals) xmllint rejects here too.
#[test]
#[should_panic(expected = "does not validate")]
fn the_junit_schema_check_rejects_what_jenkins_rejects() {
    let dir = temp_dir("junit-invalid");
    let bad = dir.join("bad.xml");
    std::fs::write(
        &bad,
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<testsuites tests=\"1\" skipped=\"0\">\n    <testsuite name=\"s\" tests=\"1\" time=\"0.1234\">\n        <testcase name=\"c\"/>\n    </testsuite>\n</testsuites>\n",
    )
    .unwrap();
    ifoc_tests::assert_junit_valid(&bad);
}
