#!/usr/bin/env bash
# The gateway benchmark: forwarding latency from vcan0 to vcan1 of the kernel's CAN gateway
# (`cangw -A -s vcan0 -d vcan1 -e`) beside `rig gateway` (no faults, after its Start, so every
# frame goes through its fault model), measured in one environment in one run.
#
#   bash scripts/bench/gateway.sh [options]
#
# Options:
#   --frames N              frames per phase (default 3000)
#   --gap-ms MS             cangen's gap between frames, ms (default 1)
#   --rounds R              rounds (default 2); each round runs every variant once, in order
#   --variants LIST         what to measure beside cangw (always), comma-separated, of:
#                           other (rig gateway, SCHED_OTHER), fifo (rig gateway with
#                           --rt-priority 80 --lock-memory), echo (`rig bench raw-echo-server`:
#                           a blocking read and one write per frame, answering id 100 with id 101
#                           on vcan0, the userspace floor; a reference, not checked against the
#                           floor); default other,fifo,echo
#   --cangen-rt-priority P  run cangen under `chrt -f P` (default: SCHED_OTHER)
#   --floor F               largest allowed p99 ratio rig/cangw (default 1.5)
#   --out DIR               output folder (default out/bench-gateway)
#
# One phase: a recorder (scripts/bench/gateway_latency.py record) opens vcan0 and vcan1 with
# kernel receive stamps and sleeps; the gateway under test is put in (a cangw rule, or `rig
# gateway` with {"faults": []}, its `ready` awaited and the rig's Start for its run id sent on
# vcan0 with `rig can send`); cangen sends N frames of id 555 with an incrementing payload on
# vcan0; the gateway is taken out (rule deleted; the rig's stdin closed, its JSON summary
# kept); the recorder then drains its queues. Never two gateways at once. The echo phase sends
# id 100 instead and pairs it with the answer 101 on vcan0. The analysis pairs
# each frame's stamps on both interfaces: latency = stamp on vcan1 minus stamp on vcan0
# (both the kernel's, as the frame enters each interface's receive path).
#
# Where this host can create vcan interfaces (root, vcan module) it runs natively; otherwise in
# the small VM of scripts/vm/ (software emulation, one vCPU), where absolute figures are slow
# and only the ratios mean something. It installs what it needs (scripts/vm/setup.sh:
# can-utils, the VM's kernel). The rig binary is $IFOC_RIG_BIN, default
# target/release/rig of this repository, built first with
# `cargo build --release -p ifoc-rig --bins` (not built when IFOC_RIG_BIN is set).
#
# Writes out/bench-gateway/{report.json,summary.md} (raw phases under raw/) and prints the
# summary. Exit status 1 when a rig variant's p99 ratio is above the floor, 0 otherwise, 2 on
# bad input, 124-126 as scripts/vm/run.sh.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
here="$repo/scripts/bench"
readonly FRAME_ID=555
readonly SRC=vcan0 DST=vcan1

bad() { printf 'gateway.sh: %s\n' "$*" >&2; exit 2; }
say() { printf '[gateway-bench] %s\n' "$*" >&2; }
is_uint() { [[ "$1" =~ ^[0-9]+$ ]]; }
is_num() { [[ "$1" =~ ^[0-9]+([.][0-9]+)?$ ]]; }
pick_python() {
    if [[ -x /usr/bin/python3 ]]; then echo /usr/bin/python3; else command -v python3; fi
}

# --- inside the VM (or natively): the phases ------------------------------------------------
# gateway.sh --inner RAW RIG FRAMES GAP ROUNDS VARIANTS CANGEN_PRIO
inner() {
    local raw="$1" rig="$2" frames="$3" gap="$4" rounds="$5" variants="$6" cprio="$7"
    local py; py="$(pick_python)"
    modprobe can-gw 2>/dev/null || true
    command -v cangw >/dev/null || { echo "cangw missing (can-utils)" >&2; return 126; }
    if [[ ! -d /sys/module/can_gw ]]; then
        echo "no kernel CAN gateway: modprobe can-gw failed" >&2; return 126
    fi
    # Another rule from vcan0 would forward too: refuse rather than flush someone's rules.
    if cangw -L 2>/dev/null | grep -q -- "-s $SRC "; then
        echo "a cangw rule from $SRC exists already:" >&2; cangw -L >&2; return 2
    fi
    cangen_cmd() { # ID
        local c=(cangen "$SRC" -g "$gap" -I "$1" -L 8 -D i -n "$frames")
        [[ "$cprio" == none ]] || c=(chrt -f "$cprio" "${c[@]}")
        echo "${c[*]}"
    }
    local order=(cangw)
    local v
    IFS=, read -r -a vs <<<"$variants"
    for v in "${vs[@]}"; do
        case "$v" in echo) order+=(raw-echo) ;; *) order+=("rig-$v") ;; esac
    done
    mkdir -p "$raw"
    local preempt
    preempt="$(cat /sys/kernel/debug/sched/preempt 2>/dev/null || echo unknown)"
    local where=native
    grep -q "QEMU" /proc/cpuinfo 2>/dev/null && where="QEMU VM ($(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) vCPU)"
    local order_s; order_s="$(printf '"%s",' "${order[@]}")"; order_s="[${order_s%,}]"
    cat >"$raw/env.json" <<EOF
{"where": "$where", "kernel": "$(uname -r)", "preempt": "$preempt",
 "clocksource": "$(cat /sys/devices/system/clocksource/clocksource0/current_clocksource 2>/dev/null)",
 "frames": $frames, "gap_ms": $gap, "rounds": $rounds, "cangen": "$(cangen_cmd "$FRAME_ID")",
 "meltdown": "$(cat /sys/devices/system/cpu/vulnerabilities/meltdown 2>/dev/null)",
 "cmdline": "$(sed 's/"//g' /proc/cmdline)",
 "rig": "$rig", "order": $order_s,
 "tstamp_prequeue": "$(cat /proc/sys/net/core/netdev_tstamp_prequeue 2>/dev/null)"}
EOF
    local setup="$raw/setup.json"
    echo '{"faults": []}' >"$setup"
    # Fifos on a local file system (the shared folders are 9p).
    fifos="$(mktemp -d /dev/shm/gwbench.XXXXXX 2>/dev/null || mktemp -d)"
    trap cleanup_inner EXIT
    local n=0 round variant
    for ((round = 1; round <= rounds; round++)); do
        for variant in "${order[@]}"; do
            n=$((n + 1))
            phase "$raw/$(printf '%02d' "$n")-$variant" "$variant" "$round" "$((4000 + n))" || return $?
        done
    done
}

# Background processes of the phase under way, and whether its cangw rule is in.
bg_pids=()
rule_in=0
fifos=""
cleanup_inner() {
    local p
    for p in "${bg_pids[@]}"; do kill "$p" 2>/dev/null || true; done
    [[ "$rule_in" -eq 0 ]] || cangw -D -s "$SRC" -d "$DST" -e 2>/dev/null || true
    [[ -z "$fifos" ]] || rm -rf "$fifos"
}

# Waits until FILE has a line "ready" (at most 20 s); fails when PID died first.
wait_ready() {
    local file="$1" pid="$2" what="$3" i
    for ((i = 0; i < 400; i++)); do
        grep -qx ready "$file" 2>/dev/null && return 0
        kill -0 "$pid" 2>/dev/null || { echo "$what exited before ready" >&2; return 1; }
        sleep 0.05
    done
    echo "$what: no ready after 20 s" >&2
    return 1
}

phase() {
    local d="$1" variant="$2" round="$3" run_id="$4"
    mkdir -p "$d"
    local t0; t0="$(date +%s.%N)"
    # The recorder: stdin from a fifo held open by this shell until the phase ends.
    local rec_in="$fifos/rec.in" gw_in="$fifos/gw.in"
    rm -f "$rec_in" "$gw_in"
    mkfifo "$rec_in"
    "$py" "$here/gateway_latency.py" record --out "$d/frames.txt" "$SRC" "$DST" \
        <"$rec_in" >"$d/recorder.out" 2>"$d/recorder.err" &
    local rec_pid=$!
    bg_pids=("$rec_pid")
    exec 7>"$rec_in"
    wait_ready "$d/recorder.out" "$rec_pid" recorder || return 1
    local kind cmd gw_pid="" src_id="$FRAME_ID" dst_id="$FRAME_ID" dst="$DST"
    case "$variant" in
        cangw)
            kind=cangw
            cmd="cangw -A -s $SRC -d $DST -e"
            cangw -A -s "$SRC" -d "$DST" -e || { echo "cangw -A failed" >&2; return 1; }
            rule_in=1
            ;;
        rig-*)
            kind=rig
            local rt=()
            case "$variant" in
                rig-other) ;;
                rig-fifo) rt=(--rt-priority 80 --lock-memory) ;;
                *) echo "unknown variant $variant" >&2; return 2 ;;
            esac
            cmd="$rig gateway --plant-side $SRC --controller-side $DST --setup $raw/setup.json --run-id $run_id --time-scale 1${rt[*]:+ ${rt[*]}}"
            mkfifo "$gw_in"
            "$rig" gateway --plant-side "$SRC" --controller-side "$DST" --setup "$raw/setup.json" \
                --run-id "$run_id" --time-scale 1 "${rt[@]}" \
                <"$gw_in" >"$d/gateway.json" 2>"$d/gateway.stderr" &
            gw_pid=$!
            bg_pids+=("$gw_pid")
            exec 8>"$gw_in"
            wait_ready "$d/gateway.json" "$gw_pid" "rig gateway" || { cat "$d/gateway.stderr" >&2; return 1; }
            # The rig's Start for this run, protected under its run id, on the plant's side.
            "$rig" can send RigControl Command=start "RunId=$run_id" TimeScale=1 \
                --run-id "$run_id" --bus "$SRC" || { echo "rig can send failed" >&2; return 1; }
            sleep 0.1
            ;;
        raw-echo)
            kind=echo src_id=100 dst_id=101 dst="$SRC"
            cmd="$rig bench raw-echo-server --bus $SRC"
            "$rig" bench raw-echo-server --bus "$SRC" </dev/null >"$d/echo.out" 2>"$d/gateway.stderr" &
            gw_pid=$!
            bg_pids+=("$gw_pid")
            # It reports its mlockall (always asked) after opening its socket, just before its
            # loop: frames sent earlier would queue, and overflow the socket while memory locks.
            local i
            for ((i = 0; i < 400; i++)); do
                grep -q '^raw echo server: mlockall' "$d/gateway.stderr" 2>/dev/null && break
                kill -0 "$gw_pid" 2>/dev/null || { echo "raw echo server exited" >&2; cat "$d/gateway.stderr" >&2; return 1; }
                sleep 0.05
            done
            ((i < 400)) || { echo "raw echo server: not ready after 20 s" >&2; return 1; }
            sleep 0.1
            ;;
    esac
    local cg
    read -r -a cg <<<"$(cangen_cmd "$src_id")"
    "${cg[@]}" || { echo "cangen failed" >&2; return 1; }
    sleep 0.3
    local list="" rc=0
    if [[ "$kind" == cangw ]]; then
        list="$(cangw -L 2>&1 | grep -- "-s $SRC" || true)"
        cangw -D -s "$SRC" -d "$DST" -e || { echo "cangw -D failed" >&2; return 1; }
        rule_in=0
    elif [[ "$kind" == echo ]]; then
        kill "$gw_pid" 2>/dev/null || true
        wait "$gw_pid" 2>/dev/null || true
    else
        exec 8>&-
        wait "$gw_pid" || rc=$?
        [[ $rc -eq 0 ]] || { echo "rig gateway exited $rc" >&2; cat "$d/gateway.stderr" >&2; return 1; }
    fi
    exec 7>&-
    rc=0
    wait "$rec_pid" || rc=$?
    [[ $rc -eq 0 ]] || { echo "recorder exited $rc" >&2; cat "$d/recorder.err" >&2; return 1; }
    bg_pids=()
    local t1; t1="$(date +%s.%N)"
    "$py" - "$d/phase.json" "$variant" "$kind" "$round" "$cmd" "$list" "$t0" "$t1" \
        "$SRC" "$dst" "$src_id" "$dst_id" "$(cangen_cmd "$src_id")" <<'EOF'
import json, sys
p, variant, kind, rnd, cmd, lst, t0, t1, src, dst, src_id, dst_id, cg = sys.argv[1:]
json.dump({"variant": variant, "kind": kind, "round": int(rnd), "command": cmd,
           "src": src, "dst": dst, "src_id": src_id, "dst_id": dst_id, "cangen": cg,
           "cangw_list": lst or None, "wall_s": round(float(t1) - float(t0), 2)}, open(p, "w"))
EOF
    printf '[gateway-bench] round %s %-10s %s s: %s\n' "$round" "$variant" \
        "$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }')" \
        "$(grep -v '^#' "$d/frames.txt" | awk '{ n[$1]++ } END { for (i in n) printf "%s %d frames  ", i, n[i] }')" >&2
}

if [[ "${1:-}" == --inner ]]; then
    shift
    [[ $# -eq 7 ]] || bad "--inner takes 7 arguments"
    inner "$@"
    exit $?
fi

# --- on the host ------------------------------------------------------------------------------
frames=3000 gap=1 rounds=2 variants=other,fifo,echo cprio=none floor=1.5 out="$repo/out/bench-gateway"
while [[ $# -gt 0 ]]; do
    case "$1" in
        --frames) [[ $# -ge 2 ]] && is_uint "$2" && (( $2 >= 100 )) || bad "--frames wants an integer ≥ 100"; frames="$2"; shift 2 ;;
        --gap-ms) [[ $# -ge 2 ]] && is_uint "$2" && (( $2 >= 1 )) || bad "--gap-ms wants an integer ≥ 1"; gap="$2"; shift 2 ;;
        --rounds) [[ $# -ge 2 ]] && is_uint "$2" && (( $2 >= 1 && $2 <= 20 )) || bad "--rounds wants 1-20"; rounds="$2"; shift 2 ;;
        --variants)
            [[ $# -ge 2 ]] || bad "--variants wants a list"
            IFS=, read -r -a vs <<<"$2"
            [[ ${#vs[@]} -ge 1 ]] || bad "--variants wants some of other, fifo, echo"
            for v in "${vs[@]}"; do [[ "$v" == other || "$v" == fifo || "$v" == echo ]] || bad "unknown variant '$v' (other, fifo, echo)"; done
            variants="$2"; shift 2 ;;
        --cangen-rt-priority) [[ $# -ge 2 ]] && is_uint "$2" && (( $2 >= 1 && $2 <= 99 )) || bad "--cangen-rt-priority wants 1-99"; cprio="$2"; shift 2 ;;
        --floor) [[ $# -ge 2 ]] && is_num "$2" || bad "--floor wants a number"; floor="$2"; shift 2 ;;
        --out) [[ $# -ge 2 && -n "$2" ]] || bad "--out wants a folder"; out="$2"; shift 2 ;;
        -h|--help) sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) bad "unknown option '$1' (see --help)" ;;
    esac
done

cd "$repo"
bash scripts/vm/setup.sh >&2
for t in cangen cangw; do command -v "$t" >/dev/null || { echo "$t missing after setup (can-utils)" >&2; exit 1; }; done
if [[ -n "${IFOC_RIG_BIN:-}" ]]; then
    rig="$IFOC_RIG_BIN"
else
    cargo build --release -p ifoc-rig --bins >&2
    rig="$repo/target/release/rig"
fi
[[ -x "$rig" ]] || bad "no rig binary at $rig (IFOC_RIG_BIN)"
rig="$(cd "$(dirname "$rig")" && pwd)/$(basename "$rig")"

mkdir -p "$out"
out="$(cd "$out" && pwd)"
raw="$out/raw"
rm -rf "$raw"
# The VM sees the repository and /tmp; anything else must be made writable for it.
case "$out/" in
    "$repo"/*|/tmp/*) ;;
    *) export IFOC_VM_RWDIRS="${IFOC_VM_RWDIRS:-} $out" ;;
esac
start_s="$(date +%s.%N)"
say "rig binary $rig; $frames frames per phase, gap $gap ms, $rounds rounds, variants cangw,$variants"
set +e
bash scripts/vm/run.sh --native-if-possible -- bash "$here/gateway.sh" --inner \
    "$(printf '%q' "$raw")" "$(printf '%q' "$rig")" "$frames" "$gap" "$rounds" "$variants" "$cprio"
rc=$?
set -e
if [[ $rc -ne 0 ]]; then
    echo "gateway.sh: the measurement failed (exit $rc)" >&2
    exit "$rc"
fi
set +e
"$(pick_python)" "$here/gateway_latency.py" analyze --raw "$raw" --out "$out" --floor "$floor" --id "$FRAME_ID"
rc=$?
set -e
say "total $(awk -v a="$start_s" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }') s; report in $out/report.json"
exit "$rc"
