#!/usr/bin/env bash
# The real-time benchmark: control-loop wake-up jitter beside cyclictest, and the
# command-to-feedback round trip beside a raw-socket echo over the same vcan, measured in
# one environment in one run (`rig bench rt`).
#
#   bash scripts/bench/rt.sh [rig bench rt options...]
#
# Where this host can create vcan interfaces (root, vcan module) it runs natively; otherwise
# inside the small VM of scripts/vm/ (software emulation, one vCPU), where every figure is
# about ten times a real machine's and only the ratios mean something. It installs what it
# needs (scripts/vm/setup.sh: rt-tests for cyclictest, the VM's kernel and packages).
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
args=()
for a in "$@"; do args+=("$(printf '%q' "$a")"); done
bash scripts/vm/run.sh --native-if-possible -- "$rig" bench rt "${args[@]}"
