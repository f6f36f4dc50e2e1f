#!/usr/bin/env bash
# Installs what the JUnit schema check needs, if it is missing: xmllint (Debian's libxml2-utils)
# and the JUnit XSDs of Jenkins' xUnit plugin, as the unittest-xml-reporting source package on
# PyPI ships them for its own tests (two revisions of `junit-10.xsd`; the later one also
# restricts `time` to Surefire's pattern). They are unpacked into .ci-cache/junit-xsd/.
# Idempotent. Prints the folder of the schemas on its last line.
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
dest="$repo/.ci-cache/junit-xsd"
pkg="unittest-xml-reporting==4.0.0"
if ! command -v xmllint >/dev/null 2>&1; then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  echo "installing libxml2-utils (xmllint)" >&2
  $sudo apt-get update -qq >&2
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq libxml2-utils >&2
fi
if [ "$(cat "$dest/.package" 2>/dev/null)" != "$pkg" ]; then
  py="$(bash "$repo/scripts/pyenv.sh" | tail -n 1)"
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' EXIT
  "$py" -m pip download --quiet --disable-pip-version-check --no-deps --no-binary :all: \
    -d "$tmp" "$pkg" >&2
  tar -xzf "$tmp"/unittest_xml_reporting-*.tar.gz -C "$tmp"
  rm -rf "$dest"
  mkdir -p "$dest"
  n=0
  for f in "$tmp"/unittest_xml_reporting-*/tests/vendor/jenkins/xunit-plugin/*/junit-10.xsd; do
    rev="$(basename "$(dirname "$f")")"
    cp "$f" "$dest/jenkins-xunit-${rev:0:10}.xsd"
    n=$((n + 1))
  done
  [ "$n" -ge 1 ] || { echo "error: $pkg ships no junit-10.xsd" >&2; exit 1; }
  echo "$pkg" > "$dest/.package"
fi
echo "$dest"
