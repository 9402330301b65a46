#!/usr/bin/env bash
# Sets up the project on a fresh machine: a virtual environment in .venv with the pinned
# dependencies and the three packages installed (editable), so their console scripts are on
# .venv/bin. Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
# This machine's pip configuration warns about absent local mirrors; those lines say nothing.
pip() { .venv/bin/python -m pip --quiet "$@" 2>&1 | { grep -v "^WARNING: Location" || true; }; }
pip install -r requirements.txt
for pkg in inverter_plant hinf_controller scenario_runner; do
  # PEP 660 editable install (the setup.py develop fallback of older pip chokes on the
  # ament-style [develop] script_dir in setup.cfg, which colcon needs).
  pip install --no-deps --no-build-isolation --use-pep517 -e "src/$pkg"
done
# The packages' bytecode, once: an editable install writes none, and where
# PYTHONDONTWRITEBYTECODE is set every process would compile the modules it imports again
# (about 0.1 s of CPU in each node process). Python checks each file against its source.
.venv/bin/python -m compileall -q src >/dev/null
echo "setup: .venv ready ($(.venv/bin/python --version))"
