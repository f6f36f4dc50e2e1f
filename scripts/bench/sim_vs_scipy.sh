#!/usr/bin/env bash
# Simulation speed of the rig against scipy on the same scenario, in one run:
#   - rig sim (plant RK4 at 10 kHz, control at 1 kHz, CAN codec and E2E in the loop), one core,
#     best of 5: simulated seconds per wall second of the simulation loop;
#   - scripts/crosscheck/ivp.py with LSODA, rtol 1e-8, free steps;
#   - the same with RK45, its step capped at the plant step (1e-4 s);
#   - rig campaign throughput on campaigns/bench_1000.toml (1 000 scenarios, all cores).
# Wall times exclude start-up and file output on both sides (each measures its integration loop).
# Usage: scripts/bench/sim_vs_scipy.sh [SCENARIO]
set -euo pipefail
cd "$(dirname "$0")/../.."
scenario="${1:-scenarios/fig4_kappa4_ramp.toml}"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
py="$(bash scripts/pyenv.sh | tail -n 1)"
cargo build --profile fast --quiet --bin rig
rig=target/fast/rig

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

"$py" - "$best" "$sim_s" "$lsoda" "$rk45" "$cps" "$(nproc)" <<'PY'
import json, sys
best, sim_s = float(sys.argv[1]), float(sys.argv[2])
lsoda, rk45 = json.loads(sys.argv[3]), json.loads(sys.argv[4])
cps, cores = float(sys.argv[5]), sys.argv[6]
rows = [
    ("rig sim (RK4 10 kHz, control 1 kHz, codec in loop)", best, sim_s / best, "-"),
    ("scipy LSODA rtol 1e-8, free steps", sim_s / lsoda["wall_s"], lsoda["wall_s"], lsoda["nfev"]),
    ("scipy RK45 rtol 1e-8, max_step 1e-4 s", sim_s / rk45["wall_s"], rk45["wall_s"], rk45["nfev"]),
]
print(f"scenario: {sim_s:g} s simulated, one core each")
print(f"{'integrator':55} {'sim s / wall s':>15} {'wall s':>10} {'rhs evals':>10}")
for name, rt, wall, nfev in rows:
    print(f"{name:55} {rt:15.1f} {wall:10.4f} {nfev!s:>10}")
print(f"rig vs LSODA: {best / rows[1][1]:.1f}x faster; rig vs capped RK45: {best / rows[2][1]:.0f}x faster")
print(f"campaign throughput (campaigns/bench_1000.toml, {cores} cores): {cps:.1f} scenarios/s")
PY
