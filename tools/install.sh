#!/usr/bin/env bash
# Installs everything the project needs on a fresh Debian machine (root or sudo for apt),
# then builds the plant FMUs. Safe to run again: every step is idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(cmake gcc make valgrind can-utils)
missing=()
for p in "${APT_PACKAGES[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  echo "install.sh: apt-get install ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
echo "install.sh: pip install -e .[test,bench]"
$PY -m pip install -q --disable-pip-version-check -e ".[test,bench]"

echo "install.sh: toast fmus build"
toast fmus build
