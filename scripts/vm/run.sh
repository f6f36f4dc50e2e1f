#!/usr/bin/env bash
# Runs a shell command where SocketCAN works, with vcan0 and vcan1 up.
#
#   bash scripts/vm/run.sh [--native-if-possible] [--] CMD...
#
# By default CMD runs inside a small QEMU VM (software emulation, one vCPU)
# booting Debian's kernel, which has the CAN modules, with the host's root file
# system shared read-only over 9p: binaries built on the host run unchanged.
# Inside the guest:
#   - the command runs as root under bash, in the repository root (same path);
#     the words of CMD are joined with spaces into one bash -c script
#   - the repository folder and /tmp (and IFOC_VM_RWDIRS) are the host's own
#     folders, writable: what the guest writes there is seen on the host;
#     /etc /usr /var /home /opt accept writes that vanish with the VM, and
#     the rest (/root, the rest of /work) is read-only
#   - vcan0 and vcan1 exist and are up
#   - stdin is /dev/null; stdout and stderr are the command's own, on the
#     host's stdout and stderr; this script's own messages go to stderr,
#     prefixed "[vm]"
#
# --native-if-possible: when this host itself can create a vcan interface
# (root, vcan module available), run CMD natively instead, after creating
# vcan0/vcan1 (those it created are deleted afterwards). Otherwise it falls
# back to the VM.
#
# Exit status: CMD's own exit status. 124 if IFOC_VM_TIMEOUT expired; 125 if
# the VM failed or CMD's exit status could not be determined (never 0 then);
# 126 if vcan could not be set up.
#
# Environment:
#   IFOC_VM_CACHE    cache folder of setup.sh (default <repo>/.ci-cache/kernel);
#                    run.sh runs setup.sh first, which skips what exists
#   IFOC_VM_TIMEOUT  seconds after which the VM is killed (default: no limit)
#   IFOC_VM_MEMORY   guest memory (default 1G)
#   IFOC_VM_CPUS     guest vCPUs (default 1: under emulation two vCPUs double
#                    the boot time and add milliseconds to cross-vCPU wake-ups)
#   IFOC_VM_KVM      set to 1 to use KVM (on machines where a KVM guest boots)
#   IFOC_VM_RWDIRS   extra host folders (space-separated) to make writable
#   IFOC_VM_PASSENV  names of host variables to pass into the guest, in
#                    addition to PATH and the defaults RUST_BACKTRACE RUST_LOG
#                    RUST_TEST_THREADS RUST_MIN_STACK CI NO_COLOR CARGO_TERM_COLOR
#   IFOC_VM_QUIET    set to 1 to silence the "[vm]" messages (errors still show)
# SC2016: the guest script is written with literal $ on purpose.
# SC2317: the cleanup functions are called from traps.
# shellcheck disable=SC2016,SC2317
set -euo pipefail

readonly EXIT_TIMEOUT=124
readonly EXIT_VM_FAILED=125
readonly EXIT_VCAN_FAILED=126
readonly CAN_IFACES=(vcan0 vcan1)

script_dir="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$script_dir/../.." && pwd)"
cache="${IFOC_VM_CACHE:-$repo/.ci-cache/kernel}"

say() { [[ "${IFOC_VM_QUIET:-0}" == 1 ]] || printf '[vm] %s\n' "$*" >&2; }
err() { printf '[vm] ERROR: %s\n' "$*" >&2; }
now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }

usage() {
    sed -n '2,/^# SC2016/{/^# SC2016/d;s/^# \{0,1\}//;p}' "${BASH_SOURCE[0]}" >&2
    exit 2
}

native=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --native-if-possible) native=1; shift ;;
        -h|--help) usage ;;
        --) shift; break ;;
        *) break ;;
    esac
done
[[ $# -gt 0 ]] || usage
cmd="$*"

# --- native run ---------------------------------------------------------------
host_has_vcan() {
    [[ "$(id -u)" -eq 0 ]] || return 1
    command -v ip >/dev/null || return 1
    modprobe -q vcan 2>/dev/null || true
    ip link add dev vcanprobe type vcan 2>/dev/null || return 1
    ip link delete dev vcanprobe
}

if [[ "$native" -eq 1 ]]; then
    if host_has_vcan; then
        say "this host has vcan: running natively"
        created=()
        cleanup_native() {
            local i
            for i in "${created[@]}"; do ip link delete dev "$i" 2>/dev/null || true; done
        }
        trap cleanup_native EXIT
        for i in "${CAN_IFACES[@]}"; do
            if ! ip link show dev "$i" >/dev/null 2>&1; then
                ip link add dev "$i" type vcan || { err "cannot create $i"; exit "$EXIT_VCAN_FAILED"; }
                created+=("$i")
            fi
            ip link set up dev "$i" || { err "cannot bring $i up"; exit "$EXIT_VCAN_FAILED"; }
        done
        cd "$repo"
        set +e
        bash -c "$cmd"
        rc=$?
        set -e
        say "exit status $rc"
        exit "$rc"
    fi
    say "this host cannot create vcan interfaces: using the VM"
fi

# --- VM run -------------------------------------------------------------------
find_vmlinuz() {
    local img
    for img in "$cache"/linux/boot/vmlinuz-*; do
        [[ -f "$img" && -d "$cache/linux/lib/modules/${img##*/vmlinuz-}" ]] && { printf '%s\n' "$img"; return 0; }
    done
    return 1
}
# setup.sh skips what exists (about 0.1 s) and catches a cache kept from
# another machine that lacks the packages. Its messages go to stderr, so that
# stdout stays CMD's alone.
IFOC_VM_CACHE="$cache" IFOC_VM_SETUP_QUIET=1 bash "$script_dir/setup.sh" >&2 \
    || { err "setup.sh failed"; exit "$EXIT_VM_FAILED"; }
vmlinuz="$(find_vmlinuz)" || { err "no kernel in $cache/linux after setup.sh"; exit "$EXIT_VM_FAILED"; }

guest_path="$PATH"
# vng runs virtme-run by name, so the venv's bin/ must be on PATH.
export PATH="$cache/venv/bin:$PATH"

# Per-run folder under /tmp, which the guest sees at the same path (it is
# shared writable): it carries the guest script in, and the exit status and
# timing markers out.
run_dir="$(mktemp -d /tmp/ifoc-vm.XXXXXX)"
poller_pid=""
cleanup_vm() {
    [[ -z "$poller_pid" ]] || kill "$poller_pid" 2>/dev/null || true
    rm -rf "$run_dir"
}
trap cleanup_vm EXIT

passenv=(RUST_BACKTRACE RUST_LOG RUST_TEST_THREADS RUST_MIN_STACK CI NO_COLOR CARGO_TERM_COLOR)
read -r -a extra_env <<<"${IFOC_VM_PASSENV:-}"
passenv+=("${extra_env[@]}")

{
    printf '#!/bin/bash\n'
    printf '# Generated by scripts/vm/run.sh; runs as the guest command.\n'
    printf 'set -u\n'
    printf 'd=%q\n' "$run_dir"
    printf 'cat /proc/uptime >"$d/uptime"; : >"$d/started"\n'
    # The guest's default PATH lacks the host's extra folders; sbin first for ip/modprobe.
    printf 'export PATH=%q\n' "/usr/local/sbin:/usr/sbin:/sbin:$guest_path"
    for name in "${passenv[@]}"; do
        [[ -n "${!name+set}" ]] && printf 'export %s=%q\n' "$name" "${!name}"
    done
    printf 'if ! modprobe -a can can_raw vcan'
    for i in "${CAN_IFACES[@]}"; do
        printf ' || ! ip link add dev %s type vcan || ! ip link set up dev %s' "$i" "$i"
    done
    printf '; then\n'
    printf '  echo "[vm] ERROR: vcan setup failed in the guest" >&2\n'
    printf '  echo %d >"$d/status.tmp"; mv "$d/status.tmp" "$d/status"; exit %d\n' "$EXIT_VCAN_FAILED" "$EXIT_VCAN_FAILED"
    printf 'fi\n'
    printf 'cd %q || exit %d\n' "$repo" "$EXIT_VM_FAILED"
    printf 'bash -c %q\n' "$cmd"
    printf 'rc=$?\n'
    # Written through a rename so the host never reads a half-written file.
    printf 'echo "$rc" >"$d/status.tmp" && mv "$d/status.tmp" "$d/status"\n'
    printf 'exit "$rc"\n'
} >"$run_dir/guest.sh"

vng_args=(
    --run "$vmlinuz"
    # 9p rather than virtiofs: virtiofs needs virtiofsd on the host.
    --force-9p
    --cpus "${IFOC_VM_CPUS:-1}"
    --memory "${IFOC_VM_MEMORY:-1G}"
    # The guest runs the host's udev; an empty 80-drivers.rules stops it
    # autoloading drivers for every emulated device (15-25 s of boot).
    --rodir "/etc/udev/rules.d=$cache/udev-rules"
    # /tmp before the repository, so a repository under /tmp stays visible.
    --rwdir /tmp
    --rwdir "$repo"
)
# KVM guests hang at boot on the machines this was written for; TCG works.
[[ "${IFOC_VM_KVM:-0}" == 1 ]] || vng_args+=(--disable-kvm)
read -r -a extra_rw <<<"${IFOC_VM_RWDIRS:-}"
for dir in "${extra_rw[@]}"; do vng_args+=(--rwdir "$dir"); done

timeout_cmd=()
if [[ -n "${IFOC_VM_TIMEOUT:-}" && "${IFOC_VM_TIMEOUT}" != 0 ]]; then
    timeout_cmd=(timeout --kill-after=10 "$IFOC_VM_TIMEOUT")
fi

start="$(now)"
say "booting $(basename "$vmlinuz") (boot takes about 15-25 s under emulation)"

# Watches for the guest's "started" marker to report the boot time as soon
# as the command begins.
(
    while [[ ! -e "$run_dir/started" ]]; do sleep 0.1; done
    t="$(now)"
    echo "$t" >"$run_dir/started_host"
    say "guest up after $(secs "$start" "$t") s (kernel uptime $(cut -d' ' -f1 "$run_dir/uptime" 2>/dev/null) s)"
) &
poller_pid=$!

# QEMU reopens its stdout/stderr with O_TRUNC, which clobbers a caller's log
# file it was redirected to: it always writes into pipes, and one cat per
# stream copies on. Both cats are pipeline members, so the shell waits until
# they have copied everything. vng's status goes through a file because it is
# not the last command of either pipeline. stdin is /dev/null: the guest
# command reads no input.
{
    {
        set +e
        "${timeout_cmd[@]}" vng "${vng_args[@]}" -- "bash $run_dir/guest.sh" </dev/null 2>&1 1>&3 3>&-
        echo $? >"$run_dir/vng_rc"
    } | cat >&2
} 3>&1 | cat
end="$(now)"
kill "$poller_pid" 2>/dev/null || true
wait "$poller_pid" 2>/dev/null || true
poller_pid=""
vng_rc="$(cat "$run_dir/vng_rc" 2>/dev/null || echo unknown)"

if [[ -f "$run_dir/started_host" ]]; then
    t_started="$(cat "$run_dir/started_host")"
    timing="boot $(secs "$start" "$t_started") s, command+shutdown $(secs "$t_started" "$end") s, total $(secs "$start" "$end") s"
else
    timing="total $(secs "$start" "$end") s"
fi

if [[ -n "${timeout_cmd[*]}" && ( "$vng_rc" == 124 || "$vng_rc" == 137 ) && ! -f "$run_dir/status" ]]; then
    err "timed out after ${IFOC_VM_TIMEOUT} s ($timing)"
    exit "$EXIT_TIMEOUT"
fi
if [[ ! -f "$run_dir/status" ]]; then
    err "the guest's exit status is unknown (vng exited $vng_rc; $timing)"
    exit "$EXIT_VM_FAILED"
fi
rc="$(cat "$run_dir/status")"
if [[ ! "$rc" =~ ^[0-9]+$ ]]; then
    err "unreadable exit status '$rc' (vng exited $vng_rc; $timing)"
    exit "$EXIT_VM_FAILED"
fi
[[ "$rc" == "$vng_rc" ]] || say "note: vng exited $vng_rc, the command $rc; using the command's"
say "$timing; exit status $rc"
exit "$rc"
