#!/usr/bin/env bash
# Runs the lint checks and the whole test suite in the project's virtual environment.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/ruff check .
.venv/bin/ruff format --check .
exec .venv/bin/python -m pytest "$@"
