#!/usr/bin/env bash
# Installs what the AUTO-07p witness (auto07p_witness.py) needs, if it is missing: Debian's
# auto-07p package and gfortran, with which AUTO compiles the equations. Idempotent: does
# nothing when both are there. Needs root (or sudo) only when it has to install.
set -euo pipefail
need=()
[ -f /usr/lib/auto-07p/python/auto/__init__.py ] || [ -n "${AUTO_DIR:-}" ] || need+=(auto-07p)
command -v gfortran >/dev/null 2>&1 || need+=(gfortran)
if [ ${#need[@]} -eq 0 ]; then
  echo "AUTO-07p and gfortran present"
  exit 0
fi
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
echo "installing ${need[*]}"
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${need[@]}"
