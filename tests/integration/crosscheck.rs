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
