#!/usr/bin/env bash
# README command 1: set up the environment, execute every chapter on the embedded default
# (the model organism, SCALE="ci"), build the HTML book and check it in headless Chromium.
# Output: build/book/ (executed notebooks, timings.json, html/index.html, screenshot.png).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export PATH="$PWD/.venv/bin:$PATH"
python scripts/run_book.py execute --out build/book "$@"
python scripts/run_book.py html --src build/book --out build/book/html
if python -c "import sys; sys.path.insert(0, 'scripts'); import run_book; sys.exit(run_book.find_chromium() is None)"; then
  python scripts/run_book.py browser-check build/book/html --src build/book --screenshot build/book/screenshot.png
else
  echo "HTML book built; the browser check was skipped (install Chromium: apt-get install chromium)"
fi
echo "open build/book/html/index.html"
