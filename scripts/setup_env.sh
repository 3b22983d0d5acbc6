#!/usr/bin/env bash
# Create (or refresh) .venv from environment.txt and install `helpers` editable.
# Idempotent: does nothing when .venv already matches environment.txt + environment-nodeps.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ -x .venv/bin/python ] && cat environment.txt environment-nodeps.txt | cmp -s - .venv/.environment.txt; then
  exit 0
fi
echo "setting up .venv from environment.txt (first run: a few minutes)"
"$PY" -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -r environment.txt
.venv/bin/python -m pip install --quiet --no-deps -e .
# DA3 (depth-anything-3) without its declared dependencies, which would swap CPU torch for CUDA (see the file).
.venv/bin/python -m pip install --quiet --no-deps -r environment-nodeps.txt
# A kernelspec that points at this venv's python, found by papermill and nbval.
.venv/bin/python -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (book)" >/dev/null
cat environment.txt environment-nodeps.txt > .venv/.environment.txt
