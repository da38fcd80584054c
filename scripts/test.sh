#!/usr/bin/env bash
# Install csc_analysis with its test extras into .venv and run the whole test suite
# (derivations, the notebooks' structure, ruff). This is the README's test command. The
# notebooks are executed (fast mode) by the docs step, scripts/docs.sh, which CI runs next;
# `bash scripts/test.sh -m notebooks tests/test_notebooks.py` runs that same executor here.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e '.[test,notebooks]'
# Headless Chromium for tests/test_report.py (the report opened in a real browser).
if ! command -v chromium >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium
fi
.venv/bin/ruff check csc_analysis derivations tests benchmarks
# The package's bytecode, written once: this machine sets PYTHONDONTWRITEBYTECODE=1, so every
# process the tests start (pytest workers, `csc` subprocesses, Dask workers) would otherwise
# compile csc_analysis from source again (~0.4 s each).
.venv/bin/python -m compileall -q -j 2 csc_analysis derivations >/dev/null
# Two pytest-xdist workers (CSC_TEST_WORKERS=0: one process), each test file whole on one worker
# (tests/conftest.py groups them): about half the wall time on 2 cores (benchmarks/README.md).
CSC_FAST=1 .venv/bin/python -m pytest -q -n "${CSC_TEST_WORKERS:-2}" --dist loadgroup \
    -m "not notebooks" "$@"
