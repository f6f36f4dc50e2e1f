//! The rig's folds and Hopf points against a second, independent continuation: AUTO-07p
//! (`scripts/crosscheck/auto07p_witness.py`) continues the equilibrium branch of the closed
//! loop (8)–(11), written from the equations as printed in `auto07p_ifoc.f90`, in the load
//! torque from zero torque to `--load-max`, and reports the folds (LP) and Hopf points (HB) it
//! detects. They must be the rig's `rig predict --json` folds and Hopf points, one for one in
//! order along the branch: loads, currents and frequencies to 1e-4 relative, and each Hopf
//! point on the piece of the branch the rig names (from AUTO's own folds).
//!
//! AUTO-07p is installed by `scripts/crosscheck/auto07p_setup.sh` (`scripts/test.sh` runs it);
//! without it the test fails, it is never skipped.

use ifoc_tests::{python, repo_root, rig, temp_dir};
use serde_json::Value;
use std::process::Command;

/// Relative agreement asked of every load, current and frequency.
const REL: f64 = 1e-4;

fn close(a: f64, b: f64, floor: f64) -> bool {
    (a - b).abs() <= REL * b.abs().max(floor)
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

/// Runs the rig and AUTO on one drive and checks that they agree; returns the AUTO Hopf
/// points' branches as the rig names them.
fn agree(name: &str, drive: &[&str], load_max: f64) -> Vec<String> {
    let dir = temp_dir(&format!("auto07p-{name}"));
    let lm = load_max.to_string();
    let mut args = vec!["predict", "--json", "--load-max", lm.as_str()];
    args.extend_from_slice(drive);
    let out = rig(&args);
    assert!(
        out.status.success(),
        "rig {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let predict_json = dir.join("predict.json");
    std::fs::write(&predict_json, &out.stdout).unwrap();
    let auto_json = dir.join("auto.json");
    let w = Command::new(python())
        .arg(repo_root().join("scripts/crosscheck/auto07p_witness.py"))
        .arg(&predict_json)
        .arg("--out")
        .arg(&auto_json)
        .arg("--log")
        .arg(dir.join("auto.log"))
        .output()
        .expect("run the AUTO-07p witness");
    let stderr = String::from_utf8_lossy(&w.stderr);
    assert!(
        w.status.code() != Some(3),
        "AUTO-07p is missing (install it with `bash scripts/crosscheck/auto07p_setup.sh`): {stderr}"
    );
    assert!(w.status.success(), "auto07p_witness.py ({name}): {stderr}");
    println!("{name}: {}", String::from_utf8_lossy(&w.stdout).trim());

    let p: Value = serde_json::from_slice(&out.stdout).unwrap();
    let a: Value = serde_json::from_str(&std::fs::read_to_string(&auto_json).unwrap()).unwrap();
    let scale = num(&p, "torque_scale_nm");
    let floor = 1e-3 * scale;

    // Folds along the branch: the upper fold (end of the lower branch, r1), then the lower one.
    let mut rig_lp: Vec<(f64, f64)> = match &p["folds"] {
        Value::Null => vec![],
        f => vec![
            (num(f, "load_up_nm"), f["r"][0].as_f64().unwrap()),
            (num(f, "load_down_nm"), f["r"][1].as_f64().unwrap()),
        ],
    };
    rig_lp.retain(|&(l, _)| l <= load_max);
    let auto_lp: Vec<(f64, f64)> = a["lp"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| (num(v, "load_nm"), num(v, "r")))
        .collect();
    assert_eq!(
        rig_lp.len(),
        auto_lp.len(),
        "{name}: folds, rig {rig_lp:?} vs AUTO {auto_lp:?}"
    );
    for (r, au) in rig_lp.iter().zip(&auto_lp) {
        assert!(
            close(r.0, au.0, floor) && close(r.1, au.1, 1e-3),
            "{name}: fold rig (T_m, r) = {r:?} vs AUTO {au:?}"
        );
    }

    let mut rig_hb: Vec<&Value> = p["hopf"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|h| num(h, "load_nm") <= load_max)
        .collect();
    rig_hb.sort_by(|x, y| num(x, "r").total_cmp(&num(y, "r")));
    let mut auto_hb: Vec<&Value> = a["hb"].as_array().unwrap().iter().collect();
    auto_hb.sort_by(|x, y| num(x, "r").total_cmp(&num(y, "r")));
    let show = |v: &[&Value]| {
        v.iter()
            .map(|h| format!("(T_m {}, r {}, ω {})", h["load_nm"], h["r"], h["omega"]))
            .collect::<Vec<_>>()
            .join(", ")
    };
    assert_eq!(
        rig_hb.len(),
        auto_hb.len(),
        "{name}: Hopf points, rig [{}] vs AUTO [{}]",
        show(&rig_hb),
        show(&auto_hb)
    );
    let mut branches = Vec::new();
    for (r, au) in rig_hb.iter().zip(&auto_hb) {
        let ok = close(num(r, "load_nm"), num(au, "load_nm"), floor)
            && close(num(r, "r"), num(au, "r"), 1e-3)
            && close(num(r, "omega"), num(au, "omega"), 1e-3);
        assert!(
            ok,
            "{name}: Hopf point rig [{}] vs AUTO [{}]",
            show(&[r]),
            show(&[au])
        );
        // The piece of the branch from AUTO's own folds.
        let ra = num(au, "r");
        let auto_branch = match auto_lp.as_slice() {
            [] => "single",
            [(_, r1), (_, r2)] if ra <= *r1 => {
                assert!(r1 < r2);
                "lower"
            }
            [_, (_, r2)] if ra <= *r2 => "middle",
            [_, _] => "upper",
            other => panic!("{name}: AUTO found {} folds", other.len()),
        };
        assert_eq!(
            r["branch"],
            auto_branch,
            "{name}: branch of [{}]",
            show(&[r])
        );
        branches.push(auto_branch.to_owned());
    }
    branches
}

/// κ = 50 with a weak proportional gain: a complex pair crosses on the middle (saddle)
/// branch between the folds at T_m ≈ 0.3913 N·m, ω ≈ 65.01 rad/s.
#[test]
fn auto07p_agrees_on_a_hopf_point_of_the_middle_branch() {
    let b = agree(
        "kappa50",
        &[
            "--kappa", "50", "--u2-0", "2", "--kp", "0.001", "--ki", "2", "--w-ref", "100",
        ],
        2.0,
    );
    assert_eq!(b, ["middle"]);
}

/// κ = 6 with u2⁰ = 2.5 A, kp = 0.4, ki = 9: a Hopf point on the upper branch just past the
/// lower fold, where stability is regained.
#[test]
fn auto07p_agrees_on_a_hopf_point_next_to_the_lower_fold() {
    let b = agree(
        "kappa6",
        &["--kappa", "6", "--u2-0", "2.5", "--kp", "0.4", "--ki", "9"],
        6.0,
    );
    assert_eq!(b, ["upper"]);
}

/// The paper's Fig. 4 drive (κ = 4, default drive): two folds, no Hopf point; and κ = 2: a
/// single monotonic branch, no fold and no Hopf point.
#[test]
fn auto07p_agrees_on_the_folds_of_kappa_4_and_none_at_kappa_2() {
    assert!(agree("kappa4", &["--kappa", "4"], 6.0).is_empty());
    assert!(agree("kappa2", &["--kappa", "2"], 6.0).is_empty());
}
