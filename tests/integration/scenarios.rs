//! The shipped scenarios pass their expectations in the in-process simulation; wrong
//! expectations fail; runs are deterministic.

use ifoc_rig::experiment::checks::evaluate;
use ifoc_rig::experiment::scenario::Scenario;
use ifoc_rig::experiment::sim::{simulate, SimOptions};
use ifoc_rig::experiment::trace::TraceRow;
use ifoc_tests::{repo_root, rig, temp_dir};

fn load(name: &str) -> Scenario {
    Scenario::from_file(&repo_root().join("scenarios").join(name)).unwrap()
}

fn run(s: &Scenario) -> Vec<TraceRow> {
    let mut rows = Vec::new();
    simulate(s, &SimOptions::default(), |r| rows.push(*r));
    rows
}

#[test]
fn every_shipped_scenario_passes_its_expectations() {
    let dir = repo_root().join("scenarios");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let s = Scenario::from_file(&path).unwrap();
        assert!(
            !s.expect.is_empty(),
            "{} has no expectation",
            path.display()
        );
        let report = evaluate(
            &s,
            ifoc_rig::experiment::checks::RunMode::Sim,
            &run(&s),
            serde_json::Value::Null,
        );
        for e in &report.expectations {
            assert!(e.pass, "{}: {:?} failed: {}", s.name, e.kind, e.detail);
        }
        n += 1;
    }
    assert!(n >= 5, "found {n} scenarios");
}

#[test]
fn fig4_jumps_once_after_the_upper_fold_and_fig3_never() {
    let s = load("fig4_kappa4_ramp.toml");
    let r = evaluate(
        &s,
        ifoc_rig::experiment::checks::RunMode::Sim,
        &run(&s),
        serde_json::Value::Null,
    );
    let fold = r.prediction.unwrap().load_up_nm;
    assert_eq!(r.measurements.jumps.len(), 1);
    let j = r.measurements.jumps[0];
    assert!(
        j.load_nm > fold,
        "the jump comes after the static fold: {} vs {fold}",
        j.load_nm
    );
    assert!(
        j.iq_after > 4.0 * j.iq_before,
        "to a much higher current: {j:?}"
    );
    let s = load("fig3_tuned_ramp.toml");
    let r = evaluate(
        &s,
        ifoc_rig::experiment::checks::RunMode::Sim,
        &run(&s),
        serde_json::Value::Null,
    );
    assert!(r.measurements.jumps.is_empty());
}

#[test]
fn hysteresis_loop_is_wider_than_the_static_band() {
    let s = load("hysteresis_kappa4.toml");
    let r = evaluate(
        &s,
        ifoc_rig::experiment::checks::RunMode::Sim,
        &run(&s),
        serde_json::Value::Null,
    );
    let p = r.prediction.unwrap();
    let w = r.measurements.hysteresis_nm.expect("a loop");
    assert!(
        w > p.load_up_nm - p.load_down_nm,
        "measured {w} vs static {}",
        p.load_up_nm - p.load_down_nm
    );
}

#[test]
fn a_deliberately_wrong_expectation_fails() {
    // The jump is predicted at 2.75 N·m; claim it at 2.0 N·m with a 1 % tolerance.
    let mut s = load("fig4_kappa4_ramp.toml");
    s.expect[0].load = Some(2.0);
    s.expect[0].tolerance = Some(0.01);
    let r = evaluate(
        &s,
        ifoc_rig::experiment::checks::RunMode::Sim,
        &run(&s),
        serde_json::Value::Null,
    );
    assert!(!r.passed);
    assert!(!r.expectations[0].pass);
    // No jump claimed where one happens.
    let mut s = load("fig4_kappa4_ramp.toml");
    s.expect[0].kind = ifoc_rig::experiment::scenario::ExpectKind::NoJump;
    s.expect[0].tolerance = None;
    assert!(
        !evaluate(
            &s,
            ifoc_rig::experiment::checks::RunMode::Sim,
            &run(&s),
            serde_json::Value::Null
        )
        .passed
    );
    // A jump claimed where there is none.
    let mut s = load("kappa2_no_jump.toml");
    s.expect[0].kind = ifoc_rig::experiment::scenario::ExpectKind::JumpUp;
    assert!(
        !evaluate(
            &s,
            ifoc_rig::experiment::checks::RunMode::Sim,
            &run(&s),
            serde_json::Value::Null
        )
        .passed
    );
}

#[test]
fn a_failing_run_exits_1_and_still_writes_its_report() {
    let dir = temp_dir("sim-fail");
    let src = std::fs::read_to_string(repo_root().join("scenarios/fig4_kappa4_ramp.toml")).unwrap();
    let bad = src.replace("kind = \"jump_up\"\ntolerance = 0.05", "kind = \"no_jump\"");
    assert_ne!(bad, src);
    let path = dir.join("bad.toml");
    std::fs::write(&path, bad).unwrap();
    let out = rig(&[
        "sim",
        path.to_str().unwrap(),
        "--out",
        dir.join("run").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run/report.json")).unwrap())
            .unwrap();
    assert_eq!(report["passed"], false);
    assert!(dir.join("run/trace.csv").exists() && dir.join("run/summary.md").exists());
}

#[test]
fn the_same_file_and_seed_give_identical_traces() {
    let s = load("hysteresis_kappa4.toml");
    assert_eq!(run(&s), run(&s));
}

#[test]
fn sweep_extrapolates_the_jump_load_to_the_static_fold() {
    let s = load("fig4_kappa4_ramp.toml");
    let r = ifoc_rig::experiment::sweep::sweep(
        &s,
        &[0.4, 0.2, 0.1, 0.05, 0.025, 0.0125],
        ifoc_rig::experiment::analysis::Direction::Up,
        2,
    );
    let e = r.extrapolation_error.unwrap();
    assert!(e < 0.005, "extrapolation off by {:.3} %: {r:?}", e * 100.0);
    // Delays shrink monotonically with the rate, and the exponent is that of a slow passage.
    let d: Vec<f64> = r.points.iter().map(|p| p.delay_nm.unwrap()).collect();
    assert!(d.windows(2).all(|w| w[1] < w[0] && w[1] > 0.0), "{d:?}");
    let p = r.fit.unwrap().exponent;
    assert!((0.5..1.0).contains(&p), "exponent {p}");
}
