#!/usr/bin/env bash
# The real-time benchmark: control-loop wake-up jitter beside cyclictest, and the
# command-to-feedback round trip beside a raw-socket echo over the same vcan, measured in
# one environment in one run (`rig bench rt`).
#
#   bash scripts/bench/rt.sh [rig bench rt options...]
#
# Where this host can create vcan interfaces (root, vcan module) it runs natively at time
# scale 1 (1 ms control period); otherwise inside the small VM of scripts/vm/ (software
# emulation, one vCPU) at time scale 0.1 (10 ms), where every figure is about ten times a real
# machine's and only the ratios mean something. IFOC_BENCH_TIME_SCALE overrides the choice.
# It installs what it needs (scripts/vm/setup.sh: rt-tests for cyclictest, the VM's kernel and
# packages).
#
# Writes out/bench-rt/{report.json,summary.md} and prints the summary. Exit status 1 when a
# p99 ratio is above its floor (1.5 by default), 2 on bad input, 124-126 as scripts/vm/run.sh.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$repo"
bash scripts/vm/setup.sh >&2
command -v cyclictest >/dev/null || { echo "cyclictest missing after setup (rt-tests)" >&2; exit 1; }
cargo build --release -p ifoc-rig --bins >&2
rig="$repo/target/release/rig"
host_has_vcan() {
    [[ "$(id -u)" -eq 0 ]] && command -v ip >/dev/null || return 1
    modprobe -q vcan 2>/dev/null || true
    ip link add dev vcanprobe type vcan 2>/dev/null || return 1
    ip link delete dev vcanprobe
}
if [[ -z "${IFOC_BENCH_TIME_SCALE:-}" ]]; then
    if host_has_vcan; then IFOC_BENCH_TIME_SCALE=1; else IFOC_BENCH_TIME_SCALE=0.1; fi
fi
args=(--time-scale "$IFOC_BENCH_TIME_SCALE")
for a in "$@"; do args+=("$(printf '%q' "$a")"); done
bash scripts/vm/run.sh --native-if-possible -- "$rig" bench rt "${args[@]}"
