//! The speed of one campaign case, as `rig campaign` runs it: [`run_case`] (the in-process
//! engine streaming its rows through the evaluator; no trace file, no recording), on one thread.
//! Prints one JSON line: the simulated time, the best and median wall time of `N` runs and the
//! simulated seconds per wall second of the best.
//!
//! `cargo run --profile fast --example case_speed -- [SCENARIO] [N]`
//! (`scripts/bench/sim_vs_scipy.sh` runs it under `taskset -c 0`).

use ifoc_rig::cli::campaign::{run_case, Case};
use ifoc_rig::experiment::scenario::Scenario;
use std::hash::{Hash, Hasher};
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let path = args.next().map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/fig4_kappa4_ramp.toml")
    });
    let n: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(5);
    let base = Scenario::from_file(&path)?;
    let case = Case {
        index: 0,
        name: "base".into(),
        folder: "base".into(),
        values: Default::default(),
        faults: None,
        expect: None,
    };
    let mut walls = Vec::with_capacity(n);
    let mut sim_s = 0.0;
    let mut passed = true;
    for _ in 0..n.max(1) {
        let r = run_case(&base, &case, 10);
        walls.push(r.extra["wall_s"].as_f64().unwrap_or(f64::NAN));
        sim_s = r.extra["sim"]["t_end"].as_f64().unwrap_or(f64::NAN);
        passed &= r.passed;
    }
    walls.sort_by(f64::total_cmp);
    // What the case computed, bit for bit, to compare builds: every trace row, and the report
    // without its wall-clock figures.
    let mut rows = std::collections::hash_map::DefaultHasher::new();
    ifoc_rig::experiment::sim::simulate(
        &ifoc_rig::cli::campaign::apply(&base, &case),
        &ifoc_rig::experiment::sim::SimOptions { decimation: 10 },
        |r| r.values().iter().for_each(|v| v.to_bits().hash(&mut rows)),
    );
    let mut report = serde_json::to_value(run_case(&base, &case, 10))?;
    for k in ["wall_s", "realtime_factor", "peak_rss_bytes"] {
        report["extra"].as_object_mut().map(|m| m.remove(k));
    }
    let mut report_hash = std::collections::hash_map::DefaultHasher::new();
    report.to_string().hash(&mut report_hash);
    let best = walls[0];
    println!(
        "{}",
        serde_json::json!({
            "scenario": path.display().to_string(),
            "runs": walls.len(),
            "sim_s": sim_s,
            "best_wall_s": best,
            "median_wall_s": walls[walls.len() / 2],
            "sim_s_per_wall_s": sim_s / best,
            "passed": passed,
            "trace_digest": format!("{:016x}", rows.finish()),
            "report_digest": format!("{:016x}", report_hash.finish()),
        })
    );
    Ok(())
}
