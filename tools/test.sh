#!/usr/bin/env bash
# The project's test command (README "Quick start", second command): everything but the slow tests,
# on one pytest-xdist worker per core (tests/conftest.py: which tests share a worker, and why the
# vcan VM sessions start first). TOAST_TEST_WORKERS=0 runs them in this process, one after another.
set -euo pipefail
cd "$(dirname "$0")/.."
workers=${TOAST_TEST_WORKERS:-auto}
if [ "$workers" = "0" ]; then
  exec python3 -m pytest -m "not slow" --durations=15 "$@"
fi
exec python3 -m pytest -m "not slow" -n "$workers" --dist loadgroup --no-loadscope-reorder --durations=15 "$@"
