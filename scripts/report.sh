#!/usr/bin/env bash
# The main job: install csc_analysis into .venv and build the HTML report for the paper's
# scenario (Table II) in ./report (open report/index.html). Extra arguments go to
# `csc report` (e.g. --fast, --workers 1, --set control.rho=0.9995). Rerunning resumes the
# sweeps and the reproduction from their stores in report/.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e .
# On a machine with two or more cores the sweeps run on a local 2-worker Dask cluster
# unless an executor is given (--workers N / --scheduler ADDRESS); `.venv/bin/csc report`
# itself runs them in its own process.
executor=()
case " $* " in
  *" --workers"*|*" --scheduler"*) ;;
  *) if [ "$(.venv/bin/python -c 'import os; print(len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)')" -ge 2 ]; then
       executor=(--workers 2)
     fi ;;
esac
.venv/bin/csc report --out report ${executor[@]+"${executor[@]}"} "$@"
