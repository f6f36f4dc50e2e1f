#!/usr/bin/env bash
# Campaign shards on one machine, in one run:
#   1. throughput of a 10^4-case campaign of Fig. 4 cases (47 s simulated each): unsharded on
#      all cores, against two shards run at once as two processes of one thread each, and the
#      merge of the two (cases per wall second, each including the writing of its folder);
#   2. peak resident memory (/usr/bin/time, the same figure as campaign.json's peak_rss_bytes) of
#      campaigns of 10^3 and 10^5 cases of a 0.05 s scenario, one thread, unsharded and as shard
#      1/2, and of the merge of the 10^5 campaign's two shards.
# Usage: scripts/bench/shards.sh [CASES]   (CASES for part 1, default 10000)
set -euo pipefail
cd "$(dirname "$0")/../.."
repo="$(pwd)"
cases="${1:-10000}"
cargo build --release --quiet --bin rig
rig="$repo/target/release/rig"
work="$(mktemp -d /tmp/ifoc-shards-bench.XXXXXX)"
trap 'rm -rf "$work"' EXIT
cd "$work"

axis() { # N FROM STEP
  awk -v n="$1" -v a="$2" -v d="$3" 'BEGIN { for (i = 0; i < n; i++) printf "%s%.6g", (i ? ", " : ""), a + i * d }'
}
side="$(awk -v n="$cases" 'BEGIN { s = int(sqrt(n)); while (n % s) s--; print s }')"
other=$((cases / side))
cat > fig4.toml <<EOF
name = "shards_bench"
base = "$repo/scenarios/fig4_kappa4_ramp.toml"
[grid]
kappa = [$(axis "$side" 3.2 0.0005)]
u2_0 = [$(axis "$other" 3.6 0.0005)]
EOF
wall() { # prints the wall seconds of a command
  local t0 t1
  t0=$(date +%s.%N); "$@" > /dev/null 2>&1 || [ $? -eq 1 ]; t1=$(date +%s.%N)
  awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.2f", b - a }'
}
echo "part 1: $cases Fig. 4 cases ($side x $other grid), $(nproc) cores"
w_whole=$(wall "$rig" campaign fig4.toml --out whole --quiet)
t0=$(date +%s.%N)
"$rig" campaign fig4.toml --shard 1/2 --threads 1 --out s1 --quiet > /dev/null 2>&1 & p1=$!
"$rig" campaign fig4.toml --shard 2/2 --threads 1 --out s2 --quiet > /dev/null 2>&1 & p2=$!
wait $p1 || [ $? -eq 1 ]; wait $p2 || [ $? -eq 1 ]
t1=$(date +%s.%N)
w_shards=$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.2f", b - a }')
w_merge=$(wall "$rig" campaign merge s1 s2 --out merged --quiet)
n1=$(python3 -c "import json;print(json.load(open('s1/campaign.json'))['run'])")
n2=$(python3 -c "import json;print(json.load(open('s2/campaign.json'))['run'])")
python3 "$repo/scripts/crosscheck/campaign_equal.py" whole merged
awk -v c="$cases" -v w="$w_whole" -v s="$w_shards" -v m="$w_merge" -v a="$n1" -v b="$n2" 'BEGIN {
  printf "%-44s %10s %12s\n", "", "wall s", "cases/s"
  printf "%-44s %10.2f %12.1f\n", "unsharded, all cores (one process)", w, c / w
  printf "%-44s %10.2f %12.1f\n", "2 shards at once, 1 thread each (" a " + " b ")", s, c / s
  printf "%-44s %10.2f %12.1f\n", "merge of the 2 shards", m, c / m
  printf "%-44s %10.2f %12.1f\n", "2 shards and their merge", s + m, c / (s + m)
  printf "2 shards / unsharded throughput: %.3f; with the merge: %.3f\n", w / s, w / (s + m)
}'
rm -rf whole s1 s2 merged

cat > tiny.toml <<'EOF'
name = "tiny"
duration = 0.05
kappa = 1.0
speed_ref = 100.0
load = 0.5
[rates]
plant_hz = 2000.0
control_hz = 1000.0
feedback_hz = 1000.0
[[expect]]
kind = "no_jump"
EOF
peak() { # prints peak RSS in MB of a command
  /usr/bin/time -f %M -o rss "$@" > /dev/null 2>&1 || [ $? -eq 1 ]
  awk '{ printf "%.1f", $1 / 1024 }' rss
}
echo
echo "part 2: peak resident memory, 0.05 s cases, one thread"
printf "%-10s %12s %14s %16s\n" cases unsharded "shard 1/2" "merge of 2"
for n in 1000 100000; do
  a=$(awk -v n="$n" 'BEGIN { s = int(sqrt(n)); while (n % s) s--; print s }'); b=$((n / a))
  printf 'base = "tiny.toml"\n[grid]\nkappa = [%s]\nu2_0 = [%s]\n' "$(axis "$a" 1.0 0.001)" "$(axis "$b" 3.0 0.001)" > m$n.toml
  u=$(peak "$rig" campaign m$n.toml --threads 1 --out u$n --quiet)
  s1=$(peak "$rig" campaign m$n.toml --threads 1 --shard 1/2 --out a$n --quiet)
  "$rig" campaign m$n.toml --threads 1 --shard 2/2 --out b$n --quiet > /dev/null 2>&1 || true
  m=$(peak "$rig" campaign merge a$n b$n --out g$n --quiet)
  printf "%-10s %9s MB %11s MB %13s MB\n" "$n" "$u" "$s1" "$m"
  rm -rf u$n a$n b$n g$n
done
