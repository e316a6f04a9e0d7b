#!/usr/bin/env bash
# The project's test command (README "Quick start", second command): everything but the slow tests.
set -euo pipefail
cd "$(dirname "$0")/.."
exec python3 -m pytest -m "not slow" --durations=15 "$@"
