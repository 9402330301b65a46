#!/usr/bin/env bash
# Runs the lint checks and the whole test suite in the project's virtual environment.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# --fast (everyday edits): everything but the tests that start separate processes (ROS node
# processes, a dask cluster); CI runs everything.
if [ "${1:-}" = "--fast" ]; then
  shift
  exec .venv/bin/python -m pytest -m "not processes" "$@"
fi
exec .venv/bin/python -m pytest "$@"
