//! A run passes only if it ran: divergence, empty expectation windows and runs that stop early
//! fail; results folders are complete or absent; output into a closed pipe or a full disk never
//! panics; memory does not grow with a run's length.

use ifoc_rig::experiment::analysis::{detect_jumps, JumpConfig, StreamingJumps};
use ifoc_rig::experiment::checks::evaluate;
use ifoc_rig::experiment::scenario::Scenario;
use ifoc_rig::experiment::sim::{simulate, SimOptions};
use ifoc_rig::experiment::trace::TraceRow;
use ifoc_tests::{repo_root, rig, rig_bin, temp_dir};
use ifoc_theory::ClosedLoop;
use std::path::Path;
use std::process::{Command, Stdio};

fn load(name: &str) -> Scenario {
    Scenario::from_file(&repo_root().join("scenarios").join(name)).unwrap()
}

fn rows_of(s: &Scenario) -> Vec<TraceRow> {
    let mut rows = Vec::new();
    simulate(s, &SimOptions::default(), |r| rows.push(*r));
    rows
}

fn report_json(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

/// Every rate at 10 Hz: the discrete loop blows up and the trace turns NaN. The run fails and
/// says when, instead of passing on a maximum that skipped the NaN rows.
#[test]
fn a_diverged_trace_fails_and_names_the_instant() {
    let dir = temp_dir("diverged");
    let f = dir.join("nan10.toml");
    std::fs::write(
        &f,
        "name = \"nan10\"\nduration = 10.0\nkappa = 1\nspeed_ref = 100.0\nload = 0.0\n\
         [safety]\ncommand_timeout = 0.3\nfeedback_timeout = 0.3\n\
         [rates]\nplant_hz = 10.0\ncontrol_hz = 10.0\nfeedback_hz = 10.0\n\
         [[expect]]\nkind = \"speed_error\"\nmax = 5.0\nafter = 2.0\n",
    )
    .unwrap();
    let out = dir.join("run");
    let o = rig(&[
        "sim",
        f.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--decimation",
        "1",
    ]);
    assert_eq!(o.status.code(), Some(1), "{o:?}");
    let r = report_json(&out);
    assert_eq!(r["passed"], false);
    let d = &r["validity"]["diverged"];
    let t = d["t"].as_f64().expect("the instant of divergence");
    assert!(t > 0.0 && t < 10.0, "{d}");
    assert_eq!(d["value"], "NaN");
    // The maximum does not skip the NaN rows.
    assert!(
        r["expectations"][0]["measured"].is_null()
            || r["expectations"][0]["measured"].as_f64().is_none()
    );
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(summary.contains("diverged at t ="), "{summary}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("diverged at t ="));
}

#[test]
fn an_expectation_whose_window_holds_no_sample_fails() {
    let mut s = load("fig3_tuned_ramp.toml");
    let rows = rows_of(&s);
    let mut e = ifoc_rig::experiment::scenario::Expect {
        kind: ifoc_rig::experiment::scenario::ExpectKind::SpeedError,
        tolerance: None,
        load: None,
        max: Some(1e6),
        after: None,
        fault: None,
        node: None,
        class: None,
        within: None,
        within_periods: None,
    };
    for after in [1e9, f64::NAN, s.duration + 1.0] {
        e.after = Some(after);
        s.expect = vec![e.clone()];
        let r = evaluate(
            &s,
            ifoc_rig::experiment::checks::RunMode::Sim,
            &rows,
            serde_json::Value::Null,
        );
        assert!(!r.passed, "after = {after}: {:?}", r.expectations);
        assert!(
            r.expectations[0].detail.contains("nothing was checked"),
            "{}",
            r.expectations[0].detail
        );
    }
    // The same bound over a window that holds samples passes: the check above can pass.
    e.after = Some(1.0);
    s.expect = vec![e];
    assert!(
        evaluate(
            &s,
            ifoc_rig::experiment::checks::RunMode::Sim,
            &rows,
            serde_json::Value::Null
        )
        .passed
    );
}

#[test]
fn a_trace_that_stops_early_is_incomplete_and_exits_4() {
    let s = load("fig3_tuned_ramp.toml");
    let rows = rows_of(&s);
    let full = evaluate(
        &s,
        ifoc_rig::experiment::checks::RunMode::Sim,
        &rows,
        serde_json::Value::Null,
    );
    assert!(full.passed && full.validity.complete);
    assert_eq!(ifoc_rig::experiment::exit::of_report(&full), 0);
    let cut = evaluate(
        &s,
        ifoc_rig::experiment::checks::RunMode::Sim,
        &rows[..rows.len() / 3],
        serde_json::Value::Null,
    );
    assert!(!cut.passed);
    assert!(!cut.validity.complete);
    assert!(
        cut.validity.incomplete[0].contains("before the run's end"),
        "{:?}",
        cut.validity
    );
    assert_eq!(
        ifoc_rig::experiment::exit::of_report(&cut),
        ifoc_rig::experiment::exit::INCOMPLETE
    );
    let none = evaluate(
        &s,
        ifoc_rig::experiment::checks::RunMode::Sim,
        &[],
        serde_json::Value::Null,
    );
    assert!(!none.passed && !none.validity.complete);
    // A NaN anywhere fails a trace that is otherwise complete.
    let mut nan = rows.clone();
    nan[rows.len() / 2].t_e = f64::INFINITY;
    let r = evaluate(
        &s,
        ifoc_rig::experiment::checks::RunMode::Sim,
        &nan,
        serde_json::Value::Null,
    );
    assert!(!r.passed && r.validity.complete);
    assert_eq!(r.validity.diverged.as_ref().unwrap().quantity, "t_e_nm");
    assert_eq!(
        ifoc_rig::experiment::exit::of_report(&r),
        ifoc_rig::experiment::exit::FAILED
    );
}

#[test]
fn a_plant_kill_the_scenario_schedules_ends_the_coverage_it_asks_for() {
    let mut s = load("fig3_tuned_ramp.toml");
    s.faults.push(ifoc_rig::experiment::scenario::Fault::new(
        ifoc_rig::experiment::scenario::FaultKind::KillProcess,
        Some("plant"),
        20.0,
        None,
    ));
    let r = evaluate(
        &s,
        ifoc_rig::experiment::checks::RunMode::Sim,
        &rows_of(&s),
        serde_json::Value::Null,
    );
    assert!(r.validity.complete, "{:?}", r.validity);
    // Without the fault, the same cut trace is incomplete.
    let mut t = s.clone();
    t.faults.clear();
    let rows: Vec<TraceRow> = rows_of(&t).into_iter().filter(|x| x.t <= 20.0).collect();
    assert!(
        !evaluate(
            &t,
            ifoc_rig::experiment::checks::RunMode::Sim,
            &rows,
            serde_json::Value::Null
        )
        .validity
        .complete
    );
}

/// The streaming evaluator (the one every mode uses) finds the jumps the whole-trace detector
/// finds, on a long run where its window slides several times.
#[test]
fn streamed_jumps_equal_whole_trace_jumps_on_a_long_hysteresis_run() {
    let s = load("hysteresis_kappa4.toml");
    let s = ifoc_rig::experiment::sweep::at_rate(&s, 0.02);
    assert!(s.duration > 2.0 * 48.0, "{}", s.duration);
    let rows = rows_of(&s);
    let scale = ClosedLoop {
        motor: s.motor,
        drive: s.drive,
        w_ref: s.speed_ref.initial,
        kappa: s.kappa.initial,
    }
    .torque_scale();
    let whole = detect_jumps(&rows, scale, &JumpConfig::default());
    assert!(whole.len() >= 2, "{whole:?}");
    let mut d = StreamingJumps::with_min_window(scale, JumpConfig::default(), 16);
    for r in &rows {
        d.push(r);
    }
    let streamed = d.finish();
    assert_eq!(streamed, whole);
    let r = evaluate(
        &s,
        ifoc_rig::experiment::checks::RunMode::Sim,
        &rows,
        serde_json::Value::Null,
    );
    assert_eq!(r.measurements.jumps.len(), whole.len());
}

fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

fn partials(parent: &Path) -> Vec<String> {
    std::fs::read_dir(parent)
        .unwrap()
        .filter_map(|e| {
            let n = e.unwrap().file_name().to_string_lossy().into_owned();
            n.contains(".partial-").then_some(n)
        })
        .collect()
}

/// A second run into the same folder that is killed while writing (file size limit: SIGXFSZ),
/// or whose writes fail (the same limit with the signal ignored: EFBIG, as on a full disk),
/// leaves the first run's folder exactly as it was.
#[test]
fn an_interrupted_or_failing_sim_keeps_the_previous_results_whole() {
    let parent = temp_dir("staging");
    let out = parent.join("fig3");
    let scenario = repo_root().join("scenarios/fig3_tuned_ramp.toml");
    let o = rig(&[
        "sim",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{o:?}");
    let before = snapshot(&out);
    assert!(before.iter().any(|(n, _)| n == "trace.csv"));
    let run_limited = |ignore_signal: bool| {
        let script = format!(
            "{} ulimit -f 200; exec \"$0\" sim \"$1\" --out \"$2\" --decimation 1",
            if ignore_signal { "trap '' XFSZ;" } else { "" }
        );
        Command::new("bash")
            .args(["-c", &script])
            .arg(rig_bin())
            .arg(&scenario)
            .arg(&out)
            .output()
            .unwrap()
    };
    // Killed by the signal mid-write.
    let o = run_limited(false);
    assert_ne!(o.status.code(), Some(0), "{o:?}");
    assert_eq!(snapshot(&out), before, "the previous results changed");
    // Writes fail: a clear error, exit 2, and the partial folder is removed.
    let o = run_limited(true);
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("cannot write") && err.contains("trace.csv"),
        "{err}"
    );
    assert_eq!(snapshot(&out), before, "the previous results changed");
    // The killed run's partial folder is still there (hidden); the failed one's is gone.
    assert_eq!(partials(&parent).len(), 1, "{:?}", partials(&parent));
    // A later successful run replaces the folder whole and says what the killed run left.
    let o = rig(&[
        "sim",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--decimation",
        "5",
    ]);
    assert_eq!(o.status.code(), Some(0), "{o:?}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("did not finish"));
    let after = snapshot(&out);
    assert_ne!(after, before);
    assert!(after.iter().any(|(n, _)| n == "report.json"));
}

#[test]
fn a_folder_the_rig_did_not_write_is_never_replaced() {
    let parent = temp_dir("foreign");
    let out = parent.join("mine");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("thesis.tex"), "precious").unwrap();
    let scenario = repo_root().join("scenarios/kappa_step_const_load.toml");
    let o = rig(&[
        "sim",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("refusing to replace"));
    assert_eq!(
        std::fs::read_to_string(out.join("thesis.tex")).unwrap(),
        "precious"
    );
    assert!(partials(&parent).is_empty());
    for bad in [".", "..", "/"] {
        let o = rig(&["sim", scenario.to_str().unwrap(), "--out", bad]);
        assert_eq!(o.status.code(), Some(2), "--out {bad}: {o:?}");
    }
}

#[test]
fn output_into_a_closed_pipe_or_a_full_device_never_panics() {
    // stdout on /dev/full: an error naming standard output, exit 2.
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let o = Command::new(rig_bin())
        .arg("predict")
        .stdout(Stdio::from(full))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("standard output"));
    // A reader that goes away at once: the command ends normally.
    let dir = temp_dir("pipe");
    let scenario = repo_root().join("scenarios/kappa_step_const_load.toml");
    for args in [
        vec!["predict".to_string()],
        vec![
            "sim".into(),
            scenario.to_str().unwrap().into(),
            "--out".into(),
            dir.join("run").to_str().unwrap().into(),
        ],
    ] {
        let mut child = Command::new(rig_bin())
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let o = child.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{args:?}: {o:?}");
        assert!(!String::from_utf8_lossy(&o.stderr).contains("panicked"));
    }
}

/// Peak memory of `rig sim` does not grow with the run's length: ten times the trace rows (half
/// a million, 56 MB held whole) costs well under a tenth of that.
#[test]
fn memory_stays_flat_with_the_run_length() {
    let dir = temp_dir("memory");
    let peak = |duration: f64| {
        let f = dir.join(format!("long{duration}.toml"));
        std::fs::write(
            &f,
            format!(
                "name = \"m\"\nduration = {duration}\nkappa = 1\nspeed_ref = 100.0\nload = 1.0\n\
                 [rates]\nplant_hz = 1000.0\ncontrol_hz = 1000.0\nfeedback_hz = 1000.0\n\
                 [[expect]]\nkind = \"no_jump\"\n"
            ),
        )
        .unwrap();
        let out = dir.join(format!("run{duration}"));
        let o = rig(&[
            "sim",
            f.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--decimation",
            "1",
        ]);
        assert_eq!(o.status.code(), Some(0), "{o:?}");
        let r = report_json(&out);
        assert_eq!(
            r["measurements"]["rows"].as_u64(),
            Some(duration as u64 * 1000 + 1)
        );
        let rss = r["extra"]["peak_rss_bytes"]
            .as_u64()
            .expect("peak RSS in the report");
        let _ = std::fs::remove_dir_all(&out);
        rss
    };
    let short = peak(50.0);
    let long = peak(500.0);
    // Held whole, the 450 000 extra rows would add 50 MB.
    assert!(
        long < short + 12_000_000,
        "peak RSS {short} B for 50 000 rows, {long} B for 500 000"
    );
}

/// A campaign streams its results: its peak memory does not grow with its case count. Held in
/// memory, a case's summary took about 1.6 kB (and the parser's name and folder sets more), so
/// the 9 900 extra cases of the larger campaign would add well over 10 MB.
#[test]
fn campaign_memory_stays_flat_with_the_case_count() {
    let dir = temp_dir("campaign-memory");
    std::fs::write(
        dir.join("tiny.toml"),
        "name = \"tiny\"\nduration = 0.05\nkappa = 1.0\nspeed_ref = 100.0\nload = 0.5\n\
         [rates]\nplant_hz = 2000.0\ncontrol_hz = 1000.0\nfeedback_hz = 1000.0\n\
         [[expect]]\nkind = \"no_jump\"\n",
    )
    .unwrap();
    let peak = |a: usize, b: usize| {
        let axis = |n: usize, from: f64| {
            (0..n)
                .map(|i| format!("{}", from + i as f64 * 1e-3))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let c = dir.join(format!("c{a}x{b}.toml"));
        std::fs::write(
            &c,
            format!(
                "base = \"tiny.toml\"\n[grid]\nkappa = [{}]\nu2_0 = [{}]\n",
                axis(a, 1.0),
                axis(b, 3.0)
            ),
        )
        .unwrap();
        let out = dir.join(format!("out{a}x{b}"));
        let o = rig(&[
            "campaign",
            c.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "1",
            "--quiet",
        ]);
        assert_eq!(o.status.code(), Some(0), "{o:?}");
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("campaign.json")).unwrap())
                .unwrap();
        assert_eq!(v["passed"].as_u64(), Some((a * b) as u64));
        assert_eq!(v["results"].as_array().map(Vec::len), Some(a * b));
        // The terminal digest stays short: head, at most 50 rows and the note.
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(stdout.lines().count() < 70, "{}", stdout.lines().count());
        let rss = v["peak_rss_bytes"]
            .as_u64()
            .expect("peak RSS in campaign.json");
        let _ = std::fs::remove_dir_all(&out);
        rss
    };
    let small = peak(10, 10);
    let large = peak(100, 100);
    assert!(
        large < small + 2_000_000,
        "peak RSS {small} B for 100 cases, {large} B for 10 000"
    );
}
