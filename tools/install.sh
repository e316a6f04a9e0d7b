#!/usr/bin/env bash
# Installs everything the project needs on a fresh Debian machine (root or sudo for apt),
# then builds the plant FMUs. Safe to run again: every step is idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

# apt_install WHY PACKAGE...: installs the packages that are not installed yet (no recommends).
apt_install() {
  local why=$1; shift
  local missing=() p
  for p in "$@"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
  [ ${#missing[@]} -gt 0 ] || return 0
  local SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  echo "install.sh: apt-get install ${missing[*]} ($why)"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
    "${missing[@]}" >/dev/null
}

apt_install "build and memcheck" cmake gcc make libc6-dev valgrind can-utils
# clang with libFuzzer and the sanitizer runtimes: the FMI fuzzers (tools/fuzz_fmus.py,
# tests/test_fmu_fuzz.py; the test skips without clang)
apt_install "FMU fuzzing" clang-14 libclang-rt-14-dev

# --- vcan VM runner (tools/vcan_vm.py): a Debian kernel with vcan.ko booted by virtme-ng under
# qemu, for the CAN-level tests on hosts whose kernel has no SocketCAN. About 400 MB; a developer
# without the need sets TOAST_SKIP_VCAN_VM=1 (the vcan tests then skip, saying why). CI=true
# always installs it: CI runs those tests.
if [ "${TOAST_SKIP_VCAN_VM:-0}" != "1" ] || [ "${CI:-}" = "true" ]; then
  apt_install "vcan VM runner" qemu-system-x86 linux-image-amd64 busybox-static iproute2 can-utils
  ${PYTHON:-python3} -m pip install -q --disable-pip-version-check "virtme-ng>=1.30"
fi
# --- end vcan VM runner

PY=${PYTHON:-python3}
echo "install.sh: pip install -e .[test,bench]"
$PY -m pip install -q --disable-pip-version-check -e ".[test,bench]"

echo "install.sh: toast fmus build"
$PY -m scenarios.cli fmus build
# the default controller is the C one: its library and the shipped models' record files now, so a
# first run imports no torch (toast_controller/export/native_weights.py, the record cache)
echo "install.sh: toast fmus prepare-native"
$PY -m scenarios.cli fmus prepare-native >/dev/null
