#!/usr/bin/env bash
# Build the documentation (README's docs command): install csc_analysis with its docs extra
# into .venv, execute the notebooks in fast mode and the derivations, build the Sphinx site
# with warnings as errors and every cross-reference checked, and (unless --no-check) open it
# in headless Chromium (docs/test_site.py). Writes docs/_build/html/index.html.
set -euo pipefail
cd "$(dirname "$0")/.."
check=1
if [ "${1:-}" = "--no-check" ]; then check=0; fi
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e '.[docs]'
t0=$(date +%s)
# -W: warnings are errors; --keep-going: report them all first; -n: nitpicky (every
# reference must resolve); -E: read every page again (generated pages are recomputed anyway)
CSC_FAST=1 nice -n 10 .venv/bin/python -m sphinx -b html -W --keep-going -n -E -q \
    docs docs/_build/html
echo "docs: built docs/_build/html/index.html in $(( $(date +%s) - t0 )) s"
if [ "$check" = 1 ]; then
    if ! command -v chromium >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
        apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium
    fi
    .venv/bin/python -m pytest -q -p no:cacheprovider -o addopts="" docs/test_site.py
fi
