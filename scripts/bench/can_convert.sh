#!/usr/bin/env bash
# Throughput of `rig can convert` against python-can's converter (`python -m can.logconvert`)
# on one log: makes a candump log of FRAMES frames (default 10^6: standard and extended ids,
# remote, CAN FD, error frames, two interfaces) with scripts/crosscheck/canlog_witness.py,
# converts it to ASC and BLF, then times every pair of formats with both tools, one after the
# other, and prints frames per second for each and the ratio rig / python-can.
#
#   scripts/bench/can_convert.sh [FRAMES]
#
# Needs the release build (cargo build --release) and the venv of scripts/pyenv.sh (or
# IFOC_PYTHON).
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
frames="${1:-1000000}"
rig="${IFOC_RIG_BIN:-$repo/target/release/rig}"
py="${IFOC_PYTHON:-$(bash "$repo/scripts/pyenv.sh" | tail -1)}"
dir="$(mktemp -d)"
trap 'rm -rf "$dir"' EXIT
"$py" "$repo/scripts/crosscheck/canlog_witness.py" gen "$dir/in.log" --frames "$frames" >/dev/null
"$rig" can convert "$dir/in.log" "$dir/in.asc" >/dev/null 2>&1
"$rig" can convert "$dir/in.log" "$dir/in.blf" >/dev/null 2>&1
"$py" -c 'import can; print(f"python-can {can.__version__}")'
echo "frames: $frames; sizes: $(stat -c '%n %s' "$dir"/in.* | sed "s|$dir/||" | tr '\n' ' ')"
secs() { local t0 t1; t0=$(date +%s.%N); "$@" >/dev/null 2>&1; t1=$(date +%s.%N); echo "$t1 - $t0" | bc -l; }
printf '%-16s %14s %14s %8s\n' "from → to" "rig frames/s" "python-can f/s" "ratio"
for pair in log:asc log:blf asc:log asc:blf blf:log blf:asc; do
  from="${pair%%:*}"; to="${pair##*:}"
  r=$(secs "$rig" can convert "$dir/in.$from" "$dir/rig.$to")
  p=$(secs "$py" -m can.logconvert "$dir/in.$from" "$dir/py.$to")
  printf '%-16s %14.0f %14.0f %8.1f\n' "$from → $to" "$(echo "$frames / $r" | bc -l)" \
    "$(echo "$frames / $p" | bc -l)" "$(echo "$p / $r" | bc -l)"
done
