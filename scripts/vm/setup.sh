#!/usr/bin/env bash
# Prepares everything scripts/vm/run.sh needs to run commands inside a small
# QEMU VM that has SocketCAN (vcan), for hosts whose kernel has no CAN support.
#
#   bash scripts/vm/setup.sh
#
# Steps (each is skipped when its result already exists, so a second run is fast):
#   1. Debian packages: qemu-system-x86 kmod udev file python3-venv can-utils
#      rt-tests (cyclictest, for scripts/bench/rt.sh),
#      and busybox-static unless a statically linked busybox is already there
#   2. Debian's current kernel package (linux-image-amd64's dependency),
#      downloaded and unpacked into "$CACHE/linux" (not installed on the host)
#   3. A Python venv in "$CACHE/venv" with virtme-ng==1.42 (provides `vng`)
#   4. "$CACHE/udev-rules/80-drivers.rules", an empty file handed to the guest
#
# Environment:
#   IFOC_VM_CACHE        cache folder (default: <repo>/.ci-cache/kernel)
#   IFOC_VM_SETUP_QUIET  set to 1 to print only the steps that did something
#
# Needs root when something has to be installed (apt-get). Exits non-zero
# with a message on any failure.
set -euo pipefail

readonly VIRTME_NG_VERSION="1.42"
readonly DEB_PACKAGES=(qemu-system-x86 kmod udev file python3-venv can-utils rt-tests)

script_dir="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$script_dir/../.." && pwd)"
cache="${IFOC_VM_CACHE:-$repo/.ci-cache/kernel}"

log() { printf '[vm-setup] %s\n' "$*"; }
# A step that found its work already done; silent in quiet mode.
skip() { [[ "${IFOC_VM_SETUP_QUIET:-0}" == 1 ]] || log "$@"; }
die() { printf '[vm-setup] ERROR: %s\n' "$*" >&2; exit 1; }
now() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f s", b - a }'; }

trap 'die "failed at line $LINENO (exit $?): $BASH_COMMAND"' ERR

did_work=0
mkdir -p "$cache" || die "cannot create cache folder $cache"
cache="$(cd "$cache" && pwd)"

# Serialise concurrent runs (two test jobs starting at once) on the same cache.
exec 9>"$cache/.setup.lock"
flock 9 || die "cannot lock $cache/.setup.lock"

total_start="$(now)"
apt_updated=0
apt_update_once() {
    if [[ "$apt_updated" -eq 0 ]]; then
        command -v apt-get >/dev/null || die "apt-get not found: this script supports Debian-based hosts only"
        [[ "$(id -u)" -eq 0 ]] || die "must run as root to install with apt-get"
        did_work=1
        log "apt-get update"
        apt-get update -qq || die "apt-get update failed"
        apt_updated=1
    fi
}

# --- 1. Debian packages -------------------------------------------------------
step_start="$(now)"
missing=()
for pkg in "${DEB_PACKAGES[@]}"; do
    status="$(dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null || true)"
    [[ "$status" == "install ok installed" ]] || missing+=("$pkg")
done
# Debian's kernel has 9p as modules, so virtme builds an initramfs around a
# busybox binary it copies in without its shared libraries: it must be static.
has_static_busybox() {
    local name bin
    for name in busybox-static busybox.static busybox; do
        bin="$(command -v "$name" 2>/dev/null)" || continue
        ldd "$bin" >/dev/null 2>&1 || return 0   # ldd fails on static binaries
    done
    return 1
}
has_static_busybox || missing+=(busybox-static)
if [[ ${#missing[@]} -gt 0 ]]; then
    apt_update_once
    log "installing: ${missing[*]}"
    installed_before="$(dpkg-query -W -f='${db:Status-Abbrev} ${Package}\n' | awk '$1 == "ii" { print $2 }' | sort)"
    # --no-install-recommends: qemu's recommends pull in hundreds of MB
    # (firmware, GUI libs) that a headless -nographic VM never uses.
    # Dpkg progress goes to a log file; it is shown only on failure.
    apt_log="$(mktemp)"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" \
        >"$apt_log" 2>&1 || { cat "$apt_log" >&2; die "apt-get install ${missing[*]} failed"; }
    rm -f "$apt_log"
    # A machine image may carry a newer qemu-utils (from backports) that apt
    # removes to install bookworm's qemu-system-x86. Put back the distribution's
    # version of anything removed, without letting that remove anything else.
    installed_after="$(dpkg-query -W -f='${db:Status-Abbrev} ${Package}\n' | awk '$1 == "ii" { print $2 }' | sort)"
    # busybox-static replaces a dynamic busybox on purpose (it provides it).
    mapfile -t removed < <(comm -23 <(printf '%s\n' "$installed_before") <(printf '%s\n' "$installed_after") | grep -vx busybox)
    if [[ ${#removed[@]} -gt 0 && -n "${removed[0]}" ]]; then
        log "apt removed ${removed[*]} to make room; reinstalling the distribution's version"
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends --no-remove "${removed[@]}" \
            >/dev/null 2>&1 || log "WARNING: could not reinstall ${removed[*]}"
    fi
    log "step 1/4 packages: installed ${missing[*]} ($(elapsed "$step_start"))"
else
    skip "step 1/4 packages: already installed ($(elapsed "$step_start"))"
fi

# --- 2. Kernel ----------------------------------------------------------------
# The kernel is unpacked, not installed: installing it would build initramfs
# images and touch the host's /boot for nothing. vng finds the modules by
# walking up from the image path to "$cache/linux/lib/modules/<version>".
step_start="$(now)"
find_vmlinuz() {
    local img ver
    for img in "$cache"/linux/boot/vmlinuz-*; do
        [[ -f "$img" ]] || continue
        ver="${img##*/vmlinuz-}"
        [[ -f "$cache/linux/lib/modules/$ver/kernel/drivers/net/can/vcan.ko" \
            || -f "$cache/linux/lib/modules/$ver/kernel/drivers/net/can/vcan.ko.xz" ]] \
            && { printf '%s\n' "$img"; return 0; }
    done
    return 1
}
if vmlinuz="$(find_vmlinuz)"; then
    skip "step 2/4 kernel: already in $cache/linux ($(cat "$cache/linux/.package" 2>/dev/null || echo "${vmlinuz##*/}")) ($(elapsed "$step_start"))"
else
    apt_update_once
    # linux-image-amd64 is a meta package; its dependency is the versioned
    # package of the current kernel, e.g. linux-image-6.1.0-58-amd64.
    kpkg="$(apt-cache depends linux-image-amd64 2>/dev/null \
        | awk '$1 == "Depends:" && $2 ~ /^linux-image-[0-9]/ { print $2; exit }')"
    [[ -n "$kpkg" ]] || die "cannot find the kernel package that linux-image-amd64 depends on"
    log "downloading $kpkg"
    rm -rf "$cache"/.kernel-tmp.*   # left by an interrupted run (the lock excludes a live one)
    work="$(mktemp -d "$cache/.kernel-tmp.XXXXXX")"
    # -o APT::Sandbox::User=root: apt otherwise downloads as user _apt, which
    # cannot write into a root-owned folder and fails.
    (cd "$work" && apt-get download -qq -o APT::Sandbox::User=root "$kpkg") \
        || die "apt-get download $kpkg failed"
    deb="$(ls "$work"/*.deb)"
    dpkg -x "$deb" "$work/linux" || die "dpkg -x $deb failed"
    printf "%s %s\n" "$(dpkg-deb -f "$deb" Package)" "$(dpkg-deb -f "$deb" Version)" >"$work/linux/.package"
    # Swap in only a complete tree, so an interrupted run never leaves a
    # half-unpacked kernel that a later run would take as done.
    rm -rf "$cache/linux"
    mv "$work/linux" "$cache/linux"
    rm -rf "$work"
    vmlinuz="$(find_vmlinuz)" || die "unpacked $kpkg but found no vmlinuz with vcan.ko in $cache/linux"
    log "step 2/4 kernel: unpacked $kpkg into $cache/linux ($(elapsed "$step_start"))"
fi

# --- 3. virtme-ng venv --------------------------------------------------------
step_start="$(now)"
venv="$cache/venv"
stamp="$venv/.virtme-ng-$VIRTME_NG_VERSION"
if [[ -f "$stamp" && -x "$venv/bin/vng" && -x "$venv/bin/virtme-run" ]]; then
    skip "step 3/4 virtme-ng: $VIRTME_NG_VERSION already in $venv ($(elapsed "$step_start"))"
else
    # Debian's python3 (with python3-venv) is used when present, so the venv
    # does not depend on whichever python3 happens to be first on PATH.
    py=/usr/bin/python3
    [[ -x "$py" ]] || py="$(command -v python3)" || die "python3 not found"
    did_work=1
    rm -rf "$venv"
    "$py" -m venv "$venv" || die "cannot create venv $venv with $py"
    "$venv/bin/pip" install -q --disable-pip-version-check "virtme-ng==$VIRTME_NG_VERSION" \
        || die "pip install virtme-ng==$VIRTME_NG_VERSION failed"
    [[ -x "$venv/bin/vng" && -x "$venv/bin/virtme-run" ]] || die "virtme-ng installed but vng/virtme-run missing in $venv/bin"
    touch "$stamp"
    log "step 3/4 virtme-ng: installed $VIRTME_NG_VERSION into $venv ($(elapsed "$step_start"))"
fi

# --- 4. udev rules override for the guest -------------------------------------
# The guest runs the host's udev (needed for /dev/virtio-ports/virtme.*, which
# carry the command's stdout and exit code). Its 80-drivers.rules autoloads
# drivers for every emulated device and slows boot by 15-25 s; an empty file of
# the same name in /etc/udev/rules.d (handed to the guest only) disables it.
step_start="$(now)"
rules="$cache/udev-rules"
mkdir -p "$rules"
if [[ -f "$rules/80-drivers.rules" && ! -s "$rules/80-drivers.rules" ]]; then
    skip "step 4/4 udev rules: $rules already present ($(elapsed "$step_start"))"
else
    did_work=1
    : >"$rules/80-drivers.rules"
    log "step 4/4 udev rules: created $rules/80-drivers.rules ($(elapsed "$step_start"))"
fi

if [[ "$did_work" -eq 1 ]]; then
    log "ready: kernel $vmlinuz"
    log "total $(elapsed "$total_start")"
else
    skip "ready: kernel $vmlinuz"
    skip "total $(elapsed "$total_start")"
fi
