#!/usr/bin/env bash
# README command 2: the whole test suite.
#   1. set up .venv from environment.txt (idempotent)
#   2. unit tests (helpers, models against the reference fixtures, notebook pairing)
#   3. every chapter executed by papermill at SCALE="ci" into build/test/
#   4. nbval re-runs each executed notebook and compares the cells marked NBVAL_CHECK_OUTPUT
#   5. the HTML book is built from the executed notebooks and every chapter page is opened in
#      headless Chromium (installed with apt-get when missing and running as root)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export PATH="$PWD/.venv/bin:$PATH"
export PYTHONHASHSEED=0
export MATPLOTLIBRC="$PWD/book/matplotlibrc"  # the book's figure style in every kernel (papermill and nbval)
start=$(date +%s)
python -m pytest -q
python scripts/run_book.py execute --out build/test
python scripts/run_book.py html --src build/test --out build/test/html
if ! python -c "import sys; sys.path.insert(0, 'scripts'); import run_book; sys.exit(run_book.find_chromium() is None)"; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing Debian's chromium for the browser check"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "the browser check needs Chromium: run 'sudo apt-get install chromium' (Debian/Ubuntu) and re-run" >&2
    exit 1
  fi
fi
python scripts/run_book.py browser-check build/test/html --src build/test --screenshot build/test/screenshot.png
python -m pytest -q --nbval-lax --nbval-cell-timeout=600 -p no:cacheprovider build/test/[0-9][0-9]_*.ipynb
echo "test suite finished in $(( $(date +%s) - start )) s"
