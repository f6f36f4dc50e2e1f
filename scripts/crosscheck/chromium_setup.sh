#!/usr/bin/env bash
# Installs what the HTML report witness (html_witness.py) needs, if it is missing: Debian's
# chromium and chromium-driver packages, the browser Selenium drives headless. Idempotent: does
# nothing when both are there. Needs root (or sudo) only when it has to install.
set -euo pipefail
need=()
command -v chromium >/dev/null 2>&1 || need+=(chromium)
command -v chromedriver >/dev/null 2>&1 || need+=(chromium-driver)
if [ ${#need[@]} -eq 0 ]; then
  echo "chromium and chromedriver present"
  exit 0
fi
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
echo "installing ${need[*]}"
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${need[@]}"
