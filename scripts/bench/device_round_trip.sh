#!/usr/bin/env bash
# The round trip through an external device against the rig's own plant, in one run, at the
# same period: scenarios/fig4_device.toml at --time-scale 0.1 (a command every 20 ms of wall
# time), once with the rig's plant process and once with `--external plant` through
# scripts/crosscheck/device_emulator.py (python-can, cantools, scipy) and a profile at the same
# 20 ms. The figure is each run's `can_round_trip_us` (a current command on the rig's bus to
# the first speed feedback echoing it, on the kernel's receive times) and their ratio.
#
# Needs SocketCAN (vcan0 and vcan1 up); run it where the vcan suite runs:
#   bash scripts/vm/run.sh -- bash scripts/bench/device_round_trip.sh
# with IFOC_RIG_BIN (default target/release/rig) and IFOC_PYTHON (default the venv of
# scripts/pyenv.sh) set on a machine that cannot build there.
set -euo pipefail
cd "$(dirname "$0")/../.."
rig="${IFOC_RIG_BIN:-target/release/rig}"
py="${IFOC_PYTHON:-.ci-cache/venv/bin/python}"
out="$(mktemp -d)"
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$out"' EXIT
scenario=scenarios/fig4_device.toml
sed -e 's/period = 0.001/period = 0.02/' -e 's/timeout = 0.02/timeout = 1.0/' \
  profiles/example_inverter.toml > "$out/inverter_20ms.toml"
cp profiles/example_inverter.dbc "$out/"

"$rig" run "$scenario" --time-scale 0.1 --bus vcan1 --out "$out/own" >/dev/null 2>&1 || true

"$py" scripts/crosscheck/device_emulator.py --bus vcan0 --dbc profiles/example_inverter.dbc \
  --scenario "$scenario" --period 0.02 --time-scale 0.1 --command-timeout 1.0 --duration 300 \
  > "$out/emulator.out" &
until grep -q ready "$out/emulator.out" 2>/dev/null; do sleep 0.2; done
"$rig" run "$scenario" --time-scale 0.1 --bus vcan1 --external plant --device-bus vcan0 \
  --profile "$out/inverter_20ms.toml" --arm --out "$out/device" >/dev/null 2>&1 || true
kill %1 2>/dev/null || true

"$py" - "$out/own/report.json" "$out/device/report.json" <<'PY'
import json, sys
own, dev = (json.load(open(p)) for p in sys.argv[1:3])
def rt(r):
    return r["extra"]["can_round_trip_us"]
a, b = rt(own), rt(dev)
print(f"{'':34} {'own plant':>12} {'device emulator':>16} {'ratio':>7}")
for k in ("count", "p50", "p99", "max"):
    ratio = f"{b[k] / a[k]:.2f}" if k != "count" and a[k] else ""
    print(f"round trip {k:<23} {a[k]:>12.0f} {b[k]:>16.0f} {ratio:>7}")
for name, r in (("own plant", own), ("device emulator", dev)):
    print(f"{name}: passed {r['passed']}, jumps {[round(j['load_nm'], 4) for j in r['measurements']['jumps']]}")
PY
