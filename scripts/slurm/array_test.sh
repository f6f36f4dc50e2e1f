#!/usr/bin/env bash
# A campaign on a real Slurm: a one-node cluster started here (cluster.sh), the campaign run as
# an `sbatch --array` job, one shard per task (`rig campaign --shard slurm`), and a merge job
# after it (`--dependency=afterok`), waited for with `sbatch --wait`. The merged folder must
# equal the same campaign run unsharded (scripts/crosscheck/campaign_equal.py), every shard must
# have taken its number from Slurm's variables, and the merge must say which shards it holds.
# The daemons are stopped on the way out, whatever happened. Fails (never skips) when Slurm
# cannot run.
#
# Usage: scripts/slurm/array_test.sh RIG [PYTHON]
set -euo pipefail
cd "$(dirname "$0")/../.."
repo="$(pwd)"
rig="$(realpath "${1:?usage: array_test.sh RIG [PYTHON]}")"
py="${2:-python3}"
t0=$SECONDS
work="$(mktemp -d /tmp/ifoc-slurm.XXXXXX)"
cleanup() {
  rc=$?
  bash "$repo/scripts/slurm/cluster.sh" stop "$work/cluster" || true
  [ "$rc" -eq 0 ] && rm -rf "$work" || echo "slurm test: files kept in $work" >&2
  exit "$rc"
}
trap cleanup EXIT
bash scripts/slurm/cluster.sh start "$work/cluster"
export SLURM_CONF="$work/cluster/slurm.conf"

# Fig. 4 at nine (κ, u2⁰) points, one of them without a fold (κ = 2: its jump expectation fails,
# so the merge carries a failure and the failing case's kept files).
campaign="$work/slurm_test.toml"
cat > "$campaign" <<EOF
name = "slurm_test"
base = "$repo/scenarios/fig4_kappa4_ramp.toml"
[grid]
kappa = [2.0, 4.0, 5.0]
u2_0 = [3.5, 4.0, 4.5]
EOF
out="$work/out"
mkdir -p "$out" "$work/logs"

# Each task: its shard, numbered from Slurm's variables. Exit 1 (a case failed) is a result,
# not a failure of the task: the merge reports it.
cat > "$work/shard.sh" <<'EOF'
#!/usr/bin/env bash
set -u
"$RIG" campaign "$CAMPAIGN" --shard slurm --threads 1 --quiet \
  --out "$OUT/shard-$SLURM_ARRAY_TASK_ID"
rc=$?
[ "$rc" -eq 0 ] || [ "$rc" -eq 1 ]
EOF
cat > "$work/merge.sh" <<'EOF'
#!/usr/bin/env bash
set -u
"$RIG" campaign merge "$OUT"/shard-* --out "$OUT/merged" --quiet > "$OUT/../logs/merge.out"
rc=$?
echo "$rc" > "$OUT/../logs/merge.rc"
[ "$rc" -eq 0 ] || [ "$rc" -eq 1 ]
EOF
chmod +x "$work/shard.sh" "$work/merge.sh"

export RIG="$rig" CAMPAIGN="$campaign" OUT="$out"
# A 1-based array of three tasks, two at a time.
jid="$(sbatch --parsable --array=1-3%2 --cpus-per-task=1 --job-name=ifoc-shards \
  --chdir="$work" --output="$work/logs/task-%a.log" "$work/shard.sh")"
echo "slurm test: array job $jid submitted"
merge_jid="$(timeout 900 sbatch --wait --parsable --dependency="afterok:$jid" --kill-on-invalid-dep=yes \
  --job-name=ifoc-merge --chdir="$work" --output="$work/logs/merge.log" "$work/merge.sh")" \
  || { echo "slurm test: the merge job did not succeed" >&2; cat "$work"/logs/*.log >&2 || true; exit 1; }
echo "slurm test: merge job $merge_jid ran after the array"
merge_rc="$(cat "$work/logs/merge.rc")"
[ "$merge_rc" = 1 ] || { echo "slurm test: merge exited $merge_rc, want 1 (one case fails)" >&2; exit 1; }

# Each shard was numbered by Slurm: task 1 of the array 1-3 is shard 1/3, and so on.
for k in 1 2 3; do
  "$py" - "$out/shard-$k/manifest.json" "$k" <<'EOF'
import json, sys
m = json.load(open(sys.argv[1]))
k = int(sys.argv[2])
assert m["shard"]["index"] == k and m["shard"]["count"] == 3, m["shard"]
assert f"SLURM_ARRAY_TASK_ID={k}" in m["shard"]["source"], m["shard"]["source"]
print(f"shard {k}/3: {len(m['cases'])} cases, {m['shard']['source']}")
EOF
done
"$py" - "$out/merged/manifest.json" <<'EOF'
import json, sys
m = json.load(open(sys.argv[1]))
got = [s["shard"]["index"] for s in m["merged_from"]]
assert got == [1, 2, 3], got
assert len(m["cases"]) == 9, len(m["cases"])
EOF

# The same campaign, unsharded, on this machine.
code=0
"$rig" campaign "$campaign" --out "$work/whole" --quiet > /dev/null || code=$?
[ "$code" = 1 ] || { echo "slurm test: the unsharded campaign exited $code, want 1" >&2; exit 1; }
"$py" scripts/crosscheck/campaign_equal.py "$work/whole" "$out/merged"
[ -f "$out/merged/cases/kappa=2,u2_0=4/trace.csv" ] \
  || { echo "slurm test: the failing case's trace is not in the merge" >&2; exit 1; }
echo "slurm test: passed in $((SECONDS - t0)) s (cluster start, array of 3, merge, comparison)"
