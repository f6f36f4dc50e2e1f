#!/usr/bin/env bash
# Coverage-guided fuzzing of the rig's parsers and decoders: libFuzzer through cargo-fuzz on the
# stable toolchain (no sanitizer; SanitizerCoverage's inline 8-bit counters, PC table and
# compare tracing are stable rustc flags, so coverage guidance is on without nightly).
#
#   bash scripts/bench/fuzz.sh [--runs N] [--max-time S] [--timeout S] [--rss-mb M]
#                              [--max-len B] [target...]
#
# Targets (fuzz/fuzz_targets/, entry functions in fuzz/src/targets.rs): frame, scenario,
# scenario_toml, campaign, candump, asc, blf, trace_csv; all of them by default, one after another.
# Each runs N executions (default 10 000 000, or IFOC_FUZZ_RUNS; --max-time stops it earlier
# after S seconds, and the executions reached are what is printed) on its corpus
# fuzz/corpus/<target>/, which grows while it runs and is then minimized in place with
# libFuzzer's -set_cover_merge=1 (a smallest set of inputs covering the same edges), so the
# committed corpus stays small. A finding is a panic or abort (crash-*), an input slower than S seconds (timeout-*,
# default 2) or one using more than M MB (oom-*, default 2048); libFuzzer stops the target at
# its first finding and writes the input to fuzz/artifacts/<target>/.
#
# Installs what it needs: a C++ compiler (Debian's g++; libfuzzer-sys builds libFuzzer) and
# cargo-fuzz from crates.io into target/fuzz-tools/. Prints one line per target (executions,
# wall time, executions/s, coverage as libFuzzer's `cov` edges and `ft` features, corpus) and
# exits 1 if any target found something, 2 on bad arguments.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$repo"

runs="${IFOC_FUZZ_RUNS:-10000000}"
timeout=2
rss_mb=2048
max_len=4096
max_time=0
all_targets=(frame scenario scenario_toml campaign candump asc blf trace_csv)
targets=()
usage() { sed -n '5,7p' "$0" | sed 's/^# *//' >&2; exit 2; }
while [[ $# -gt 0 ]]; do
    case "$1" in
        --runs) runs="${2:?--runs needs a number}"; shift 2 ;;
        --max-time) max_time="${2:?--max-time needs seconds}"; shift 2 ;;
        --timeout) timeout="${2:?--timeout needs seconds}"; shift 2 ;;
        --rss-mb) rss_mb="${2:?--rss-mb needs megabytes}"; shift 2 ;;
        --max-len) max_len="${2:?--max-len needs bytes}"; shift 2 ;;
        -h|--help) usage ;;
        -*) echo "error: unknown option $1" >&2; usage ;;
        *)
            [[ " ${all_targets[*]} " == *" $1 "* ]] \
                || { echo "error: unknown target $1 (one of: ${all_targets[*]})" >&2; exit 2; }
            targets+=("$1"); shift ;;
    esac
done
[[ "$max_time" =~ ^[0-9]+$ ]] || { echo "error: --max-time takes seconds, got '$max_time'" >&2; exit 2; }
for v in "$runs" "$timeout" "$rss_mb" "$max_len"; do
    [[ "$v" =~ ^[0-9]+$ && "$v" -gt 0 ]] \
        || { echo "error: --runs, --timeout, --rss-mb and --max-len take positive integers, got '$v'" >&2; exit 2; }
done
[[ ${#targets[@]} -gt 0 ]] || targets=("${all_targets[@]}")

# Tools, idempotently.
cargo_fuzz_version=0.13.2
tools="$repo/target/fuzz-tools"
if ! command -v c++ >/dev/null; then
    apt-get update -qq && apt-get install -y -qq g++ >&2
fi
if ! "$tools/bin/cargo-fuzz" --version 2>/dev/null | grep -qx "cargo-fuzz $cargo_fuzz_version"; then
    cargo install --locked --root "$tools" cargo-fuzz --version "$cargo_fuzz_version" >&2
fi
export PATH="$tools/bin:$PATH"

# Release build with debug assertions and overflow checks (cargo-fuzz's default), no sanitizer.
cargo fuzz build --sanitizer none >&2
triple="$(rustc -vV | sed -n 's/^host: //p')"
bin_dir="$repo/fuzz/target/$triple/release"

findings=0
summary=()
for t in "${targets[@]}"; do
    corpus="fuzz/corpus/$t"
    artifacts="fuzz/artifacts/$t"
    log="fuzz/target/fuzz-$t.log"
    mkdir -p "$corpus" "$artifacts"
    echo "==> $t: $runs executions on $corpus ($(ls "$corpus" | wc -l) inputs)" >&2
    start=$(date +%s.%N)
    rc=0
    "$bin_dir/$t" "$corpus" -runs="$runs" -timeout="$timeout" -rss_limit_mb="$rss_mb" \
        -max_len="$max_len" -max_total_time="$max_time" -print_final_stats=1 -artifact_prefix="$artifacts/" \
        >"$log" 2>&1 || rc=$?
    wall=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
    grep -E '^INFO: Loaded|INITED|DONE|ERROR|panicked|Test unit written' "$log" >&2 || true
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n1)
    inited=$(grep -E '#[0-9]+[[:space:]]+INITED' "$log" | tail -n1 | grep -oE 'cov: [0-9]+ ft: [0-9]+' || true)
    last=$(grep -E '#[0-9]+[[:space:]]+(DONE|NEW|REDUCE|pulse|INITED)' "$log" | tail -n1 \
        | grep -oE 'cov: [0-9]+ ft: [0-9]+' || true)
    if [[ $rc -ne 0 ]]; then
        findings=$((findings + 1))
        kind=$(grep -oE 'Test unit written to [^ ]+' "$log" | tail -n1 || true)
        summary+=("$(printf '%-14s FINDING (exit %d) after %s s: %s; log %s' "$t" "$rc" "$wall" "${kind:-see log}" "$log")")
        continue
    fi
    # Minimize in place: a smallest set of inputs covering every edge the corpus covers (edges,
    # not hit counts, so the committed corpus stays a few hundred kilobytes).
    min="fuzz/target/corpus-min-$t"
    rm -rf "$min" && mkdir -p "$min"
    "$bin_dir/$t" -set_cover_merge=1 -use_counters=0 "$min" "$corpus" -timeout="$timeout" -rss_limit_mb="$rss_mb" \
        -max_len="$max_len" >"fuzz/target/merge-$t.log" 2>&1
    rm -rf "$corpus" && mv "$min" "$corpus"
    files=$(ls "$corpus" | wc -l)
    bytes=$(du -sb "$corpus" | cut -f1)
    rate=$(awk -v n="$execs" -v s="$wall" 'BEGIN { printf "%.0f", n / s }')
    summary+=("$(printf '%-14s %10s execs %8.1f s %8s exec/s  start %-20s end %-20s corpus %4d files %7d B  findings 0' \
        "$t" "$execs" "$wall" "$rate" "${inited:-?}" "${last:-?}" "$files" "$bytes")")
done
echo
printf '%s\n' "${summary[@]}"
if [[ $findings -gt 0 ]]; then
    echo "$findings target(s) found something; inputs in fuzz/artifacts/" >&2
    exit 1
fi
