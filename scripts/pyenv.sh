#!/usr/bin/env bash
# Creates (once) the Python environment used by the cross-checks: scipy for the independent
# integrator, cantools for the DBC witness, python-can for the CAN logs, mcap and
# mcap-ros2-support for the recordings, junitparser for the JUnit report, jsonschema for the
# JSON Schemas, selenium for the HTML reports in headless Chromium.
# Prints the interpreter's path on its last line.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
venv="${IFOC_VENV:-$repo/.ci-cache/venv}"
want="numpy==2.2.6 scipy==1.15.3 cantools==40.2.3 python-can==4.6.1 mcap==1.6.0 mcap-ros2-support==0.6.0 junitparser==5.0.3 jsonschema==4.26.0 selenium==4.51.0"
stamp="$venv/.requirements"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "creating Python venv in $venv ($want)" >&2
  python3 -m venv "$venv" >&2 || {
    echo "error: python3 -m venv failed; install python3-venv (apt-get install python3-venv)" >&2
    exit 1
  }
  # shellcheck disable=SC2086
  "$venv/bin/pip" install --quiet --disable-pip-version-check $want >&2
  echo "$want" > "$stamp"
fi
echo "$venv/bin/python"
