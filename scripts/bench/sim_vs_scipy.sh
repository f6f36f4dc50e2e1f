#!/usr/bin/env bash
# Simulation speed of the rig against scipy on the same scenario, in one run:
#   - one campaign case (`ifoc_rig::cli::campaign::run_case`: the in-process engine, plant RK4
#     at 10 kHz, control at 1 kHz, CAN codec and E2E in the loop, rows streamed through the
#     evaluator, nothing written), one core, best of 5 in one process (rig/examples/case_speed.rs):
#     simulated seconds per wall second of the simulation loop alone;
#   - rig sim, the same loop with what `rig sim` writes as it runs (trace.csv, the plot's
#     envelope, telemetry.mcap and bus.log through the recording observer), one core, best of 5:
#     its report's `extra.realtime_factor`;
#   - scripts/crosscheck/ivp.py with LSODA, rtol 1e-8, free steps;
#   - the same with RK45, its step capped at the plant step (1e-4 s);
#   - rig campaign throughput on campaigns/bench_1000.toml (1 000 scenarios, all cores).
# Wall times exclude start-up on both sides; rig sim's includes its streamed file output, the
# campaign case's and scipy's none.
# Usage: scripts/bench/sim_vs_scipy.sh [SCENARIO]
set -euo pipefail
cd "$(dirname "$0")/../.."
scenario="${1:-scenarios/fig4_kappa4_ramp.toml}"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
py="$(bash scripts/pyenv.sh | tail -n 1)"
cargo build --profile fast --quiet --bin rig --example case_speed
rig=target/fast/rig
case=$(taskset -c 0 target/fast/examples/case_speed "$scenario" 5)

best=0
for i in 1 2 3 4 5; do
  taskset -c 0 "$rig" sim "$scenario" --out "$out/rig$i" >/dev/null || true
  f=$("$py" -c "import json,sys; print(json.load(open(sys.argv[1]))['extra']['realtime_factor'])" "$out/rig$i/report.json")
  best=$("$py" -c "import sys; print(max(float(sys.argv[1]), float(sys.argv[2])))" "$best" "$f")
done
sim_s=$("$py" -c "import json,sys; print(json.load(open(sys.argv[1]))['extra']['sim']['t_end'])" "$out/rig1/report.json")

lsoda=$(taskset -c 0 "$py" scripts/crosscheck/ivp.py "$scenario" --out "$out/lsoda.csv" --method LSODA --rtol 1e-8 --atol 1e-10)
rk45=$(taskset -c 0 "$py" scripts/crosscheck/ivp.py "$scenario" --out "$out/rk45.csv" --method RK45 --rtol 1e-8 --atol 1e-10 --max-step 1e-4)

"$rig" campaign campaigns/bench_1000.toml --out "$out/campaign" --quiet >/dev/null || true
cps=$("$py" -c "import json,sys; print(json.load(open(sys.argv[1]))['cases_per_s'])" "$out/campaign/campaign.json")

"$py" - "$best" "$sim_s" "$lsoda" "$rk45" "$cps" "$(nproc)" "$case" <<'PY'
import json, sys
best, sim_s = float(sys.argv[1]), float(sys.argv[2])
lsoda, rk45 = json.loads(sys.argv[3]), json.loads(sys.argv[4])
cps, cores = float(sys.argv[5]), sys.argv[6]
case = json.loads(sys.argv[7])
rows = [
    ("rig campaign case (RK4 10 kHz, control 1 kHz, codec in loop)",
     case["sim_s_per_wall_s"], case["best_wall_s"], "-"),
    ("rig sim (the same, writing trace, MCAP and bus.log)", best, sim_s / best, "-"),
    ("scipy LSODA rtol 1e-8, free steps", sim_s / lsoda["wall_s"], lsoda["wall_s"], lsoda["nfev"]),
    ("scipy RK45 rtol 1e-8, max_step 1e-4 s", sim_s / rk45["wall_s"], rk45["wall_s"], rk45["nfev"]),
]
print(f"scenario: {sim_s:g} s simulated, one core each")
print(f"{'integrator':62} {'sim s / wall s':>15} {'wall s':>10} {'rhs evals':>10}")
for name, rt, wall, nfev in rows:
    print(f"{name:62} {rt:15.1f} {wall:10.4f} {nfev!s:>10}")
lsoda_rt, rk45_rt = rows[2][1], rows[3][1]
print(f"campaign case vs LSODA: {rows[0][1] / lsoda_rt:.1f}x faster; rig sim vs LSODA: "
      f"{best / lsoda_rt:.1f}x; campaign case vs capped RK45: {rows[0][1] / rk45_rt:.0f}x")
print(f"campaign throughput (campaigns/bench_1000.toml, {cores} cores): {cps:.1f} scenarios/s")
PY
