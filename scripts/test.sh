#!/usr/bin/env bash
# The rig's whole test suite, as CI runs it: formatting, lints (warnings denied), every unit and
# end-to-end test, the scipy, cantools and headless-Chromium cross-checks, a sharded campaign on
# a one-node Slurm cluster (scripts/slurm/), and the SocketCAN suite on vcan.
#
# The SocketCAN suite runs natively where the kernel can create a vcan interface, otherwise
# inside a small VM booting Debian's kernel (scripts/vm/run.sh). If neither works, this script
# fails: the SocketCAN tests are never skipped.
# Installs what it needs itself (Python venv, VM packages and kernel); safe on a fresh machine.
set -euo pipefail
cd "$(dirname "$0")/.."
repo="$(pwd)"
t0=$SECONDS
step() { printf '\n==> [%4ds] %s\n' "$((SECONDS - t0))" "$*"; }

step "toolchain components"
if ! cargo fmt --version >/dev/null 2>&1 || ! cargo clippy --version >/dev/null 2>&1; then
  rustup component add rustfmt clippy
fi

step "Python environment for the cross-checks (scipy, cantools)"
py="$(bash scripts/pyenv.sh | tail -n 1)"
export IFOC_PYTHON="$py"

step "AUTO-07p for the continuation witness (apt, if missing)"
bash scripts/crosscheck/auto07p_setup.sh

step "xmllint and the JUnit XSDs for the JUnit schema check (apt and PyPI, if missing)"
IFOC_JUNIT_XSD_DIR="$(bash scripts/crosscheck/junit_xsd_setup.sh | tail -n 1)"
export IFOC_JUNIT_XSD_DIR

step "Chromium and chromedriver for the HTML report witness (apt, if missing)"
bash scripts/crosscheck/chromium_setup.sh

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy (warnings denied)"
cargo clippy --workspace --all-targets --all-features --release -- -D warnings

step "cargo doc (broken intra-doc links and warnings denied)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --release

step "cargo test"
cargo test --workspace --release

step "SocketCAN suite: build"
cargo build --release -p ifoc-rig --bins   # rig, plant, controller
vcan_bin="$(cargo test --release -p ifoc-tests --features vcan-tests --test vcan --no-run --message-format=json \
  | "$py" -c 'import json,sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "vcan":
        print(m["executable"])')"
[ -x "$vcan_bin" ] || { echo "error: could not build the SocketCAN test binary" >&2; exit 1; }

step "Slurm: a campaign as an sbatch array of shards and a merge job, equal to the unsharded run"
slurm_t0=$SECONDS
bash scripts/slurm/array_test.sh target/release/rig "$py"
echo "Slurm array test (including the cluster's start and packages if missing): $((SECONDS - slurm_t0)) s"

step "SocketCAN suite: run (natively if the kernel has vcan, else in the VM)"
vm_t0=$SECONDS
# One test at a time: they share vcan0.
bash scripts/vm/run.sh --native-if-possible -- \
  env IFOC_RIG_BIN="$repo/target/release/rig" IFOC_PYTHON="$py" "$vcan_bin" --test-threads=1
echo "SocketCAN suite (including VM boot if any): $((SECONDS - vm_t0)) s"

step "all tests passed in $((SECONDS - t0)) s"
