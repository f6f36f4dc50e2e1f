//! The simulation engine against an independent integrator: scipy's `solve_ivp` (LSODA,
//! rtol 1e-8) on the continuous closed loop, written separately in `scripts/crosscheck/ivp.py`.
//!
//! Stated tolerances, before the jump: |Δw| ≤ 0.05 rad/s, |Δu3| ≤ 0.01 A (ten codec steps),
//! |Δx2| ≤ 1e-3 Wb. The differences come from the rig's 1 kHz sampled PI and the codec's
//! quantization, which the continuous model does not have. Jump loads agree within 1 %.

use ifoc_rig::experiment::analysis::{detect_jumps, JumpConfig};
use ifoc_rig::experiment::trace::read_csv;
use ifoc_tests::{python, repo_root, rig, temp_dir};
use ifoc_theory::ClosedLoop;
use std::process::Command;

#[test]
fn fig4_matches_scipy_before_the_jump_and_in_the_jump_load() {
    let root = repo_root();
    let scenario = root.join("scenarios/fig4_kappa4_ramp.toml");
    let dir = temp_dir("crosscheck-fig4");
    let out = rig(&[
        "sim",
        scenario.to_str().unwrap(),
        "--out",
        dir.join("rig").to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "rig sim: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ivp_csv = dir.join("ivp.csv");
    let py = Command::new(python())
        .arg(root.join("scripts/crosscheck/ivp.py"))
        .arg(&scenario)
        .arg("--out")
        .arg(&ivp_csv)
        .args(["--method", "LSODA", "--rtol", "1e-8", "--atol", "1e-10"])
        .output()
        .expect("run the scipy cross-check");
    assert!(
        py.status.success(),
        "ivp.py: {}",
        String::from_utf8_lossy(&py.stderr)
    );

    let a = read_csv(&std::fs::read_to_string(dir.join("rig/trace.csv")).unwrap()).unwrap();
    let b = read_csv(&std::fs::read_to_string(&ivp_csv).unwrap()).unwrap();
    assert_eq!(a.len(), b.len());

    let s = ifoc_rig::experiment::scenario::Scenario::from_file(&scenario).unwrap();
    let cl = ClosedLoop {
        motor: s.motor,
        drive: s.drive,
        w_ref: 100.0,
        kappa: 4.0,
    };
    let ja = detect_jumps(&a, cl.torque_scale(), &JumpConfig::default());
    let jb = detect_jumps(&b, cl.torque_scale(), &JumpConfig::default());
    assert_eq!(ja.len(), 1, "rig: {ja:?}");
    assert_eq!(jb.len(), 1, "scipy: {jb:?}");
    let rel = (ja[0].load_nm - jb[0].load_nm).abs() / jb[0].load_nm;
    assert!(
        rel < 0.01,
        "jump loads: rig {} vs scipy {} ({:.3} %)",
        ja[0].load_nm,
        jb[0].load_nm,
        rel * 100.0
    );

    let before = ja[0].t_start.min(jb[0].t_start) - 0.5;
    let (mut dw, mut diq, mut dx2) = (0.0f64, 0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(&b).filter(|(x, _)| x.t < before) {
        assert!((x.t - y.t).abs() < 1e-9);
        dw = dw.max((x.w - y.w).abs());
        diq = diq.max((x.u3 - y.u3).abs());
        dx2 = dx2.max((x.x2 - y.x2).abs());
    }
    assert!(dw <= 0.05, "speed differs by {dw} rad/s before the jump");
    assert!(diq <= 0.01, "q-current differs by {diq} A before the jump");
    assert!(dx2 <= 1e-3, "d-flux differs by {dx2} Wb before the jump");
    println!("before t = {before:.2} s: |Δw| ≤ {dw:.2e} rad/s, |Δiq| ≤ {diq:.2e} A, |Δx2| ≤ {dx2:.2e} Wb; jump loads {:.5} vs {:.5} N·m", ja[0].load_nm, jb[0].load_nm);
}

/// The recorder's MCAP file read by the format's own Python libraries (`mcap`,
/// `mcap-ros2-support`), which know nothing of the rig: every message decodes from its `ros2msg`
/// schema, `seq` has no gap, and the trace the rig wrote from the same samples matches the
/// decoded plant samples exactly.
#[test]
fn the_mcap_recording_decodes_with_the_mcap_libraries_and_matches_the_trace() {
    let root = repo_root();
    let dir = temp_dir("crosscheck-mcap");
    let out = rig(&[
        "bench",
        "telemetry",
        "--seconds",
        "0.5",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "rig bench telemetry: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let py = Command::new(python())
        .arg(root.join("scripts/crosscheck/mcap_witness.py"))
        .arg(&dir)
        .output()
        .expect("run the MCAP witness");
    let stdout = String::from_utf8_lossy(&py.stdout);
    assert!(
        py.status.success(),
        "mcap_witness.py: {stdout}{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let w: serde_json::Value = serde_json::from_str(stdout.trim()).expect("the witness's JSON");
    assert_eq!(w["messages"]["/plant"], report["plant"]["received"], "{w}");
    assert_eq!(
        w["messages"]["/controller"], report["controller"]["received"],
        "{w}"
    );
    assert_eq!(w["messages"]["/plant"], 5000, "{w}");
    let rows = std::fs::read_to_string(dir.join("trace.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert_eq!(w["rows_checked"], rows, "{w}");
    assert!(rows >= 500, "{rows} trace rows");
    assert_eq!(
        w["schemas"]["/plant"],
        serde_json::json!(["ifoc_msgs/msg/PlantSample", "ros2msg", "cdr"])
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `rig sim` writes the recording a bus run writes — `telemetry.mcap` (same schemas and topics,
/// zstd chunks) and a candump `bus.log` — on one clock: the MCAP library and python-can with
/// cantools read them independently (`mcap_witness.py`: publish and log times against the run's
/// time base, the trace against the samples, each feedback frame's stamp against the plant time
/// it carries); `rig can decode` reads the bus log under the run's identity without an E2E
/// complaint; and the same scenario gives the same files, byte for byte.
#[test]
fn a_sim_writes_the_recording_of_a_bus_run_on_one_clock() {
    let root = repo_root();
    let scenario = root.join("scenarios/fault_base.toml");
    let dir = temp_dir("sim-recording");
    for run in ["a", "b"] {
        let out = rig(&[
            "sim",
            scenario.to_str().unwrap(),
            "--out",
            dir.join(run).to_str().unwrap(),
            "--quiet",
        ]);
        assert!(
            out.status.success(),
            "rig sim: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let a = dir.join("a");
    for f in ["telemetry.mcap", "bus.log"] {
        let x = std::fs::read(a.join(f)).unwrap();
        assert!(!x.is_empty(), "{f} is empty");
        assert!(
            x == std::fs::read(dir.join("b").join(f)).unwrap(),
            "{f} differs between runs"
        );
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("report.json")).unwrap()).unwrap();
    let extra = &report["extra"];
    assert_eq!(extra["time_base"]["epoch_unix_ns"], 0, "{extra}");
    assert_eq!(extra["time_base"]["wall_per_sim_s"], 1.0, "{extra}");
    let py = Command::new(python())
        .arg(root.join("scripts/crosscheck/mcap_witness.py"))
        .arg(&a)
        .output()
        .expect("run the MCAP witness");
    let stdout = String::from_utf8_lossy(&py.stdout);
    assert!(
        py.status.success(),
        "mcap_witness.py: {stdout}{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let w: serde_json::Value = serde_json::from_str(stdout.trim()).expect("the witness's JSON");
    // 2 s at 10 kHz and 1 kHz, every step recorded, each counted by the rig and the witness.
    assert_eq!(w["messages"]["/plant"], extra["recording"]["plant"], "{w}");
    assert_eq!(w["messages"]["/plant"], 20_001, "{w}");
    assert_eq!(
        w["messages"]["/controller"], extra["recording"]["controller"],
        "{w}"
    );
    assert_eq!(w["messages"]["/controller"], 2_001, "{w}");
    assert!(
        w["bus_log"]["feedback_checked"].as_u64().unwrap() >= 1_900,
        "{w}"
    );
    let frames = extra["recording"]["frames"].as_u64().unwrap();
    let log = std::fs::read_to_string(a.join("bus.log")).unwrap();
    assert_eq!(log.lines().count() as u64, frames);
    let run_id = extra["run_id"].as_u64().unwrap().to_string();
    let d = rig(&[
        "can",
        "decode",
        a.join("bus.log").to_str().unwrap(),
        "--run-id",
        &run_id,
        "--json",
    ]);
    assert!(
        d.status.success(),
        "rig can decode: {}",
        String::from_utf8_lossy(&d.stderr)
    );
    let decoded: Vec<serde_json::Value> = String::from_utf8_lossy(&d.stdout)
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(decoded.len() as u64, frames);
    for f in &decoded {
        assert_eq!(f["e2e"], "Ok", "{f}");
    }
}
