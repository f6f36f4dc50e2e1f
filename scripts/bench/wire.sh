#!/usr/bin/env bash
# The wire-model benchmark: `rig gateway` with its timing model (`{"faults": [], "bitrate": B}`)
# forwarding vcan0 -> vcan1, each frame's measured delay against the model's prediction, and the
# measured bus load against the model's.
#
#   bash scripts/bench/wire.sh [options]
#
# Options:
#   --bitrate B             the modelled bus, bit/s (default 500000)
#   --time-scale S          simulated seconds per wall second of the gateway's run clock
#                           (default 1 where this host has vcan, 0.1 in the VM, whose wake-ups
#                           take 0.2-0.4 ms wall: at scale 1 they would swamp the 0.23 ms an
#                           8-byte frame takes at 500 kbit/s; IFOC_BENCH_TIME_SCALE overrides)
#   --phases LIST           comma-separated, of isolated, burst, shared (default all three)
#   --frames N              isolated phase: frames (default 1000)
#   --gap-ms MS             isolated phase: cangen's gap, wall ms (default 1 simulated ms, i.e.
#                           1/S wall ms: about four frame times of idle bus between frames)
#   --bursts N              burst phase: bursts (default 10)
#   --burst-frames K        burst phase: frames sent back to back per burst (default 20: more
#                           than the model's sender queue holds, so some are dropped)
#   --shared-frames N       shared phase: frames of each of its two cangen (default 1000)
#   --shared-gap-ms MS      shared phase: each cangen's gap, wall ms (default 0.6 simulated ms:
#                           the two together about 80 % of the bus before cangen's own slack)
#   --gateway-rt-priority P run the gateway with --rt-priority P --lock-memory (default 80;
#                           0: SCHED_OTHER, no locking)
#   --max-error E           largest allowed |p50 error| of a phase, measured against predicted
#                           (default 0.10)
#   --queue-limit N         frames a sender's queue holds waiting in the model, for the offline
#                           prediction (default: NODE_QUEUE read from rig/src/experiment/wire.rs of the
#                           tree the binary was built in, 10 at a6880eb; none there: unbounded,
#                           as before a6880eb; 0: unbounded)
#   --out DIR               output folder (default out/bench-wire)
#
# Phases (each on a fresh gateway, run id 5001, 5002, ...): a recorder
# (scripts/bench/gateway_latency.py record) opens vcan0 and vcan1 with kernel receive stamps and
# sleeps; `rig gateway --setup {"faults": [], "bitrate": B} --time-scale S` starts, its `ready`
# is awaited and the rig's Start for its run id is sent on vcan0 (`rig can send RigControl
# Command=start ... TimeScale=S`); then the phase's traffic on vcan0, all from one sender in the
# gateway's view (its plant side), so the model's arbitration reduces to FIFO order:
#   isolated  cangen -I 555 -L 8 -D i at --gap-ms: an idle bus before every frame, whose delay
#             is then (frame_bits - 3) / B
#   burst     cangen -I 301 -L 8 -D i -c K -g PAUSE: K frames back to back, then a pause of
#             twice the burst's bus time (wall): queueing up to the sender queue's limit, and
#             the frames offered to a full queue dropped
#   shared    two cangen at once, -I 201 -L 8 and -I 202 -L 2 (incrementing payloads), at
#             --shared-gap-ms: mixed lengths, random queueing; canbusload -t -e (can-utils), when
#             present, watches vcan0 and vcan1 at B*S bit/s (its 1 s intervals are wall seconds:
#             B*S bits per wall second is a full bus on the run clock) and vcan1 at B as well
# then a tail long enough for the model to deliver everything, the gateway's stdin closed (its
# JSON summary kept: `wire`, `wire_late_us`), canbusload stopped, the recorder drained.
#
# The analysis (scripts/bench/wire_model.py) counts each frame's bits with the independent
# witness scripts/witness/can_bits.py, re-runs the model offline on the vcan0 stamps (run clock
# = (stamp - Start's stamp) * S) and compares, per frame, the measured delay (vcan1 stamp -
# vcan0 stamp) * S with the predicted one; and the bus load from the recorded frames with the
# gateway's `wire.load` and canbusload's figures.
#
# Where this host can create vcan interfaces (root, vcan module) it runs natively; otherwise in
# the small VM of scripts/vm/ (software emulation, one vCPU). It installs what it needs
# (scripts/vm/setup.sh: can-utils, the VM's kernel). The rig binary is $IFOC_RIG_BIN, default
# target/release/rig of this repository, built first with `cargo build --release -p ifoc-rig
# --bins` (not built when IFOC_RIG_BIN is set).
#
# Writes out/bench-wire/{report.json,summary.md} (raw phases under raw/) and prints the summary.
# Exit status 1 when a phase's |p50 error| (in the shared phase: or one id's) is above
# --max-error, 0 otherwise, 2 on bad input,
# 124-126 as scripts/vm/run.sh.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
here="$repo/scripts/bench"
readonly SRC=vcan0 DST=vcan1
readonly FIRST_RUN_ID=5001

bad() { printf 'wire.sh: %s\n' "$*" >&2; exit 2; }
say() { printf '[wire-bench] %s\n' "$*" >&2; }
is_uint() { [[ "$1" =~ ^[0-9]+$ ]]; }
is_num() { [[ "$1" =~ ^[0-9]+([.][0-9]+)?$ ]]; }
calc() { awk "BEGIN { printf \"%.6g\", $1 }"; }
pick_python() {
    if [[ -x /usr/bin/python3 ]]; then echo /usr/bin/python3; else command -v python3; fi
}

# --- inside the VM (or natively): the phases ------------------------------------------------
# wire.sh --inner RAW RIG BITRATE SCALE PHASES FRAMES GAP BURSTS BURST_FRAMES SHARED_FRAMES
#                 SHARED_GAP RT_PRIORITY
inner() {
    raw="$1" rig="$2" bitrate="$3" scale="$4" phases="$5" frames="$6" gap="$7" bursts="$8"
    burst_frames="$9" shared_frames="${10}" shared_gap="${11}" rt_prio="${12}"
    py="$(pick_python)"
    command -v cangen >/dev/null || { echo "cangen missing (can-utils)" >&2; return 126; }
    mkdir -p "$raw"
    local where=native
    grep -q "QEMU" /proc/cpuinfo 2>/dev/null && where="QEMU VM ($(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) vCPU)"
    local cbl_rate cbl=none
    cbl_rate="$(awk -v b="$bitrate" -v s="$scale" 'BEGIN { printf "%d", b * s + 0.5 }')"
    if command -v canbusload >/dev/null; then
        if ((cbl_rate >= 1 && cbl_rate <= 1000000)); then cbl="$(command -v canbusload)"; else cbl="bitrate×scale $cbl_rate outside canbusload's 1..1000000"; fi
    fi
    cat >"$raw/env.json" <<EOF
{"where": "$where", "kernel": "$(uname -r)",
 "preempt": "$(cat /sys/kernel/debug/sched/preempt 2>/dev/null || echo unknown)",
 "clocksource": "$(cat /sys/devices/system/clocksource/clocksource0/current_clocksource 2>/dev/null)",
 "cmdline": "$(sed 's/"//g' /proc/cmdline)",
 "tstamp_prequeue": "$(cat /proc/sys/net/core/netdev_tstamp_prequeue 2>/dev/null)",
 "rig": "$rig", "bitrate": $bitrate, "time_scale": $scale, "phases": "$phases",
 "gateway_rt_priority": $rt_prio, "canbusload": "$cbl", "canbusload_rate": $cbl_rate}
EOF
    printf '{"faults": [], "bitrate": %s}\n' "$bitrate" >"$raw/setup.json"
    fifos="$(mktemp -d /dev/shm/wirebench.XXXXXX 2>/dev/null || mktemp -d)"
    trap cleanup_inner EXIT
    local n=0 p
    IFS=, read -r -a ps <<<"$phases"
    for p in "${ps[@]}"; do
        n=$((n + 1))
        phase "$raw/$(printf '%02d' "$n")-$p" "$p" "$((FIRST_RUN_ID + n - 1))" || return $?
    done
}

bg_pids=()
fifos=""
cleanup_inner() {
    local p
    for p in "${bg_pids[@]}"; do kill "$p" 2>/dev/null || true; done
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

# The wall seconds the model needs to carry K frames of at most 135 bits.
bus_wall_s() { calc "$1 * 135 / $bitrate / $scale"; }

phase() {
    local d="$1" name="$2" run_id="$3"
    mkdir -p "$d"
    local t0; t0="$(date +%s.%N)"
    local rec_in="$fifos/rec.in" gw_in="$fifos/gw.in"
    rm -f "$rec_in" "$gw_in"
    mkfifo "$rec_in" "$gw_in"
    "$py" "$here/gateway_latency.py" record --out "$d/frames.txt" "$SRC" "$DST" \
        <"$rec_in" >"$d/recorder.out" 2>"$d/recorder.err" &
    local rec_pid=$!
    bg_pids=("$rec_pid")
    exec 7>"$rec_in"
    wait_ready "$d/recorder.out" "$rec_pid" recorder || return 1
    local rt=()
    ((rt_prio == 0)) || rt=(--rt-priority "$rt_prio" --lock-memory)
    local gw_cmd=("$rig" gateway --plant-side "$SRC" --controller-side "$DST" --setup "$raw/setup.json"
        --run-id "$run_id" --time-scale "$scale" "${rt[@]}")
    # Children get neither fifo's write end (fds 7, 8): a copy held open would keep the EOF
    # that ends the recorder or the gateway from coming.
    "${gw_cmd[@]}" <"$gw_in" >"$d/gateway.json" 2>"$d/gateway.stderr" 7>&- &
    local gw_pid=$!
    bg_pids+=("$gw_pid")
    exec 8>"$gw_in"
    wait_ready "$d/gateway.json" "$gw_pid" "rig gateway" || { cat "$d/gateway.stderr" >&2; return 1; }
    "$rig" can send RigControl Command=start "RunId=$run_id" "TimeScale=$scale" \
        --run-id "$run_id" --bus "$SRC" 7>&- 8>&- || { echo "rig can send failed" >&2; return 1; }
    sleep 0.1
    # The traffic: cangen command lines (run together), the ids, and the tail after them.
    local cmds=() ids tail cbl_pid=""
    case "$name" in
        isolated)
            cmds=("cangen $SRC -g $gap -I 555 -L 8 -D i -n $frames")
            ids=555
            tail="$(calc "0.3 + 2 * $(bus_wall_s 1)")"
            ;;
        burst)
            local pause_ms
            pause_ms="$(calc "2000 * $(bus_wall_s "$burst_frames")")"
            cmds=("cangen $SRC -g $pause_ms -c $burst_frames -I 301 -L 8 -D i -n $((bursts * burst_frames))")
            ids=301
            tail="$(calc "0.3 + 2 * $(bus_wall_s "$burst_frames")")"
            ;;
        shared)
            cmds=("cangen $SRC -g $shared_gap -I 201 -L 8 -D i -n $shared_frames"
                "cangen $SRC -g $shared_gap -I 202 -L 2 -D i -n $shared_frames")
            ids=201,202
            # canbusload prints each full wall second; the tail lets it print the last one.
            tail="$(calc "1.5 + 2 * $(bus_wall_s 50)")"
            if [[ "$cbl" == /* ]]; then
                echo "canbusload -t -e $SRC@$cbl_rate $DST@$cbl_rate $DST@$bitrate" >"$d/canbusload.cmd"
                canbusload -t -e "$SRC@$cbl_rate" "$DST@$cbl_rate" "$DST@$bitrate" \
                    >"$d/canbusload.txt" 2>"$d/canbusload.err" 7>&- 8>&- &
                cbl_pid=$!
                bg_pids+=("$cbl_pid")
                sleep 0.3
            fi
            ;;
        *) echo "unknown phase $name" >&2; return 2 ;;
    esac
    local c pids=() rc=0
    for c in "${cmds[@]}"; do
        # shellcheck disable=SC2086
        $c 7>&- 8>&- &
        pids+=($!)
    done
    for c in "${pids[@]}"; do wait "$c" || rc=$?; done
    ((rc == 0)) || { echo "cangen failed ($rc)" >&2; return 1; }
    sleep "$tail"
    exec 8>&-
    rc=0
    wait "$gw_pid" || rc=$?
    ((rc == 0)) || { echo "rig gateway exited $rc" >&2; cat "$d/gateway.stderr" >&2; return 1; }
    if [[ -n "$cbl_pid" ]]; then
        kill -TERM "$cbl_pid" 2>/dev/null || true
        wait "$cbl_pid" 2>/dev/null || true
    fi
    exec 7>&-
    rc=0
    wait "$rec_pid" || rc=$?
    ((rc == 0)) || { echo "recorder exited $rc" >&2; cat "$d/recorder.err" >&2; return 1; }
    bg_pids=()
    local t1; t1="$(date +%s.%N)"
    local joined; joined="$(printf '%s; ' "${cmds[@]}")"
    "$py" - "$d/phase.json" "$name" "$run_id" "${gw_cmd[*]}" "${joined%; }" "$ids" "$t0" "$t1" \
        "$SRC" "$DST" "$bitrate" "$scale" "$tail" <<'EOF'
import json, sys
p, name, run_id, gw, cg, ids, t0, t1, src, dst, bitrate, scale, tail = sys.argv[1:]
json.dump({"phase": name, "run_id": int(run_id), "gateway": gw, "cangen": cg,
           "ids": ids.split(","), "src": src, "dst": dst, "bitrate": int(bitrate),
           "time_scale": float(scale), "tail_s": float(tail),
           "wall_s": round(float(t1) - float(t0), 2)}, open(p, "w"))
EOF
    printf '[wire-bench] %-9s %s s: %s\n' "$name" \
        "$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }')" \
        "$(grep -v '^#' "$d/frames.txt" | awk '{ n[$1]++ } END { for (i in n) printf "%s %d frames  ", i, n[i] }')" >&2
}

if [[ "${1:-}" == --inner ]]; then
    shift
    [[ $# -eq 12 ]] || bad "--inner takes 12 arguments"
    inner "$@"
    exit $?
fi

# --- on the host ------------------------------------------------------------------------------
bitrate=500000 scale="${IFOC_BENCH_TIME_SCALE:-}" phases=isolated,burst,shared
frames=1000 gap="" bursts=10 burst_frames=20 shared_frames=1000 shared_gap="" rt_prio=80
max_error=0.10 queue_limit="" out="$repo/out/bench-wire"
while [[ $# -gt 0 ]]; do
    case "$1" in
        --bitrate) [[ $# -ge 2 ]] && is_uint "$2" && (( $2 >= 10000 && $2 <= 1000000 )) || bad "--bitrate wants 10000-1000000"; bitrate="$2"; shift 2 ;;
        --time-scale) [[ $# -ge 2 ]] && is_num "$2" && awk -v s="$2" 'BEGIN { exit !(s > 0 && s <= 10) }' || bad "--time-scale wants a number in (0, 10]"; scale="$2"; shift 2 ;;
        --phases)
            [[ $# -ge 2 ]] || bad "--phases wants a list"
            IFS=, read -r -a vs <<<"$2"
            [[ ${#vs[@]} -ge 1 ]] || bad "--phases wants some of isolated, burst, shared"
            for v in "${vs[@]}"; do [[ "$v" == isolated || "$v" == burst || "$v" == shared ]] || bad "unknown phase '$v' (isolated, burst, shared)"; done
            phases="$2"; shift 2 ;;
        --frames) [[ $# -ge 2 ]] && is_uint "$2" && (( $2 >= 50 )) || bad "--frames wants an integer ≥ 50"; frames="$2"; shift 2 ;;
        --gap-ms) [[ $# -ge 2 ]] && is_num "$2" || bad "--gap-ms wants a number"; gap="$2"; shift 2 ;;
        --bursts) [[ $# -ge 2 ]] && is_uint "$2" && (( $2 >= 1 )) || bad "--bursts wants an integer ≥ 1"; bursts="$2"; shift 2 ;;
        --burst-frames) [[ $# -ge 2 ]] && is_uint "$2" && (( $2 >= 2 && $2 <= 200 )) || bad "--burst-frames wants 2-200"; burst_frames="$2"; shift 2 ;;
        --shared-frames) [[ $# -ge 2 ]] && is_uint "$2" && (( $2 >= 50 && $2 <= 65536 )) || bad "--shared-frames wants 50-65536"; shared_frames="$2"; shift 2 ;;
        --shared-gap-ms) [[ $# -ge 2 ]] && is_num "$2" || bad "--shared-gap-ms wants a number"; shared_gap="$2"; shift 2 ;;
        --gateway-rt-priority) [[ $# -ge 2 ]] && is_uint "$2" && (( $2 <= 99 )) || bad "--gateway-rt-priority wants 0-99"; rt_prio="$2"; shift 2 ;;
        --max-error) [[ $# -ge 2 ]] && is_num "$2" || bad "--max-error wants a number"; max_error="$2"; shift 2 ;;
        --queue-limit) [[ $# -ge 2 ]] && is_uint "$2" || bad "--queue-limit wants an integer ≥ 0"; queue_limit="$2"; shift 2 ;;
        --out) [[ $# -ge 2 && -n "$2" ]] || bad "--out wants a folder"; out="$2"; shift 2 ;;
        -h|--help) sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) bad "unknown option '$1' (see --help)" ;;
    esac
done

cd "$repo"
host_has_vcan() {
    [[ "$(id -u)" -eq 0 ]] && command -v ip >/dev/null || return 1
    modprobe -q vcan 2>/dev/null || true
    ip link add dev vcanprobe type vcan 2>/dev/null || return 1
    ip link delete dev vcanprobe
}
if [[ -z "$scale" ]]; then
    if host_has_vcan; then scale=1; else scale=0.1; fi
fi
is_num "$scale" && awk -v s="$scale" 'BEGIN { exit !(s > 0 && s <= 10) }' || bad "time scale '$scale' (IFOC_BENCH_TIME_SCALE) wants a number in (0, 10]"
[[ -n "$gap" ]] || gap="$(calc "1 / $scale")"
[[ -n "$shared_gap" ]] || shared_gap="$(calc "0.6 / $scale")"
bash scripts/vm/setup.sh >&2
command -v cangen >/dev/null || { echo "cangen missing after setup (can-utils)" >&2; exit 1; }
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
mkdir -p "$raw"
case "$out/" in
    "$repo"/*|/tmp/*) ;;
    *) export IFOC_VM_RWDIRS="${IFOC_VM_RWDIRS:-} $out" ;;
esac
# Which source the binary was built from, when it sits in a git work tree's target/.
rig_tree="$(cd "$(dirname "$rig")/../.." && pwd)"
rig_commit="$(git -C "$rig_tree" rev-parse HEAD 2>/dev/null || echo unknown)"
rig_dirty="$(git -C "$rig_tree" status --porcelain -- rig protocol 2>/dev/null | wc -l)"
queue_src=option
if [[ -z "$queue_limit" ]]; then
    if [[ -f "$rig_tree/rig/src/experiment/wire.rs" ]]; then
        queue_limit="$(sed -n 's/^pub const NODE_QUEUE: usize = \([0-9]*\);.*/\1/p' "$rig_tree/rig/src/experiment/wire.rs")"
        queue_src="NODE_QUEUE in $rig_tree/rig/src/experiment/wire.rs"
        [[ -n "$queue_limit" ]] || { queue_limit=0; queue_src="no NODE_QUEUE in $rig_tree/rig/src/experiment/wire.rs"; }
    else
        queue_limit=10 queue_src="default (no rig/src/experiment/wire.rs beside the binary)"
    fi
fi
# The VM's one vCPU is a host thread: a busy host stalls it (tens of ms), so say how busy.
load_before="$(cut -d' ' -f1-3 /proc/loadavg)"
start_s="$(date +%s.%N)"
say "rig $rig (commit ${rig_commit:0:7}); bitrate $bitrate, time scale $scale; phases $phases; model queue limit $queue_limit ($queue_src)"
set +e
bash scripts/vm/run.sh --native-if-possible -- bash "$here/wire.sh" --inner \
    "$(printf '%q' "$raw")" "$(printf '%q' "$rig")" "$bitrate" "$scale" "$phases" "$frames" \
    "$gap" "$bursts" "$burst_frames" "$shared_frames" "$shared_gap" "$rt_prio"
rc=$?
set -e
if [[ $rc -ne 0 ]]; then
    echo "wire.sh: the measurement failed (exit $rc)" >&2
    exit "$rc"
fi
printf '{"rig_tree": "%s", "rig_commit": "%s", "rig_tree_changed_files": %s, "queue_limit_source": "%s", "host_kernel": "%s", "host_cpus": %s, "host_loadavg_before": "%s", "host_loadavg_after": "%s"}\n' \
    "$rig_tree" "$rig_commit" "$rig_dirty" "$queue_src" "$(uname -r)" "$(nproc)" "$load_before" \
    "$(cut -d' ' -f1-3 /proc/loadavg)" >"$raw/host.json"
set +e
"$(pick_python)" "$here/wire_model.py" analyze --raw "$raw" --out "$out" --max-error "$max_error" \
    --queue-limit "$queue_limit"
rc=$?
set -e
say "total $(awk -v a="$start_s" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }') s; report in $out/report.json"
exit "$rc"
