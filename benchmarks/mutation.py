"""Mutation testing of the certificates' invariants with mutmut (issue 23, item 4).

Not part of the test suite (it runs the tests hundreds of times). It copies the package,
its tests and ``pyproject.toml`` into a scratch directory, appends a ``[tool.mutmut]``
section (the seven modules below, the tests that target them, CSC_FAST mode, ``-x``), and
runs ``mutmut run`` on the functions that carry the invariants (:data:`GROUPS`), one group
after the other in the order given, one mutant at a time (``--max-children 1``), with an
optional time budget (a later run on the same ``--work`` continues with the mutants not yet
checked; a fresh ``--work`` is needed to pick up tests added since the copy was made).
mutmut runs, for each mutant, only the selected tests that execute the mutated function.
The scratch copy has no wall-clock limit per test (:data:`NO_WALL_CLOCK_LIMIT`: a loaded
machine would turn pytest-timeout's failures into false kills); mutmut's CPU-time limit
per mutant remains.
Results stay in the scratch directory (``mutmut results --all true`` there, ``mutmut show
<name>`` for a diff); the summary per group is printed and written to ``summary.json``.

Install: ``pip install -e '.[mutation]'`` (mutmut >= 3). Run (hours on a loaded 2-core
machine; each group can be run alone)::

    nice -n 19 python benchmarks/mutation.py                    # every group
    nice -n 19 python benchmarks/mutation.py --work /tmp/m --groups reduce certify_p1 \
        --minutes 80 > /tmp/m.out                               # mutmut's log: /tmp/m/mutmut.log
    python benchmarks/mutation.py --report                      # counts of the last run
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MODULES = ["csc_analysis/bounds/global_opt.py", "csc_analysis/bounds/global_model.py",
           "csc_analysis/bounds/loss_reduction.py", "csc_analysis/bounds/gain_branch.py",
           "csc_analysis/fleet/allocate.py", "csc_analysis/fleet/reduce.py",
           "csc_analysis/fleet/solve.py"]
#: the tests that target the seven modules and finish in about a minute together in fast
#: mode (tests/test_bounds_global_opt.py, 4 min, and tests/test_bounds_gain_branch.py are
#: left out: a surviving mutant runs every selected test that reaches its function, and
#: with them a survivor of certify_p1 costs minutes on a loaded machine)
TESTS = ["tests/test_certificate_threshold.py", "tests/test_known_optima.py",
         "tests/test_fleet_exact.py", "tests/test_fleet_allocate.py",
         "tests/test_fleet_reduce.py",
         # the killers of the earlier runs' survivors (about 9 s together in fast mode)
         "tests/test_invariants_certify.py", "tests/test_invariants_stability.py",
         "tests/test_invariants_gain_branch.py", "tests/test_invariants_fleet.py"]
#: left out of the selection: the Dask solve of test_fleet_reduce.py (13 s of the ~35 s that
#: every surviving mutant of solve_fleet, allocate and reduce runs; its in-process twin and
#: the price iterations on Dask stay in)
DESELECT = ["tests/test_fleet_reduce.py::test_solve_on_dask_gathers_the_curves_only_for_the_result"]
#: the fast tests of test_bounds_gain_branch.py (about 7 s in fast mode; the Table II and
#: grid-point tests, 37 s and 9 s, stay out): without them most mutants of
#: gain_relaxation_bound are reached only by the known-optima tests
TESTS += [f"tests/test_bounds_gain_branch.py::{t}" for t in (
    "test_cheap_bracket_is_below_the_fine_one_and_close",
    "test_scalar_plant_is_exact_and_below_the_hand_solution",
    "test_two_state_plant_stays_below_a_brute_force_grid",
    "test_batch_matches_single_calls_and_de_costs",
    "test_two_input_plant_is_below_the_certified_design",
    "test_infeasible_and_unknown_statuses", "test_an_unsolved_root_gives_no_bound",
    "test_bad_input_names_the_argument")]
#: (group, mutmut name globs): the functions that decide a certificate; small groups first,
#: so that a run stopped early has touched every module
GROUPS = [
    ("rate_floor", ["csc_analysis.bounds.global_model.x_rate_floor__mutmut_*",
                    "csc_analysis.bounds.global_model.x_fe_floor__mutmut_*"]),
    ("serve_set", ["csc_analysis.fleet.solve.x__serve_set__mutmut_*"]),
    ("reduce", ["csc_analysis.fleet.reduce.x_chunk_dual__mutmut_*",
                "csc_analysis.fleet.reduce.x_prev_grid__mutmut_*",
                "csc_analysis.fleet.reduce.x_exact_total__mutmut_*",
                "csc_analysis.fleet.allocate.x_dual_value__mutmut_*"]),
    ("transfer_gain", ["csc_analysis.bounds.loss_reduction.x_transfer_gain__mutmut_*"]),
    ("knapsack", ["csc_analysis.fleet.allocate.x_knapsack__mutmut_*"]),
    ("allocate", ["csc_analysis.fleet.allocate.x_allocate__mutmut_*"]),
    ("cell_bounds", ["csc_analysis.bounds.loss_reduction.x__cell_bounds__mutmut_*"]),
    ("gain_radius", ["csc_analysis.bounds.global_model.x_gain_radius__mutmut_*"]),
    ("certify_p1", ["csc_analysis.bounds.global_opt.x_certify_p1__mutmut_*",
                    "csc_analysis.bounds.global_opt.x__result__mutmut_*"]),
    ("solve_fleet", ["csc_analysis.fleet.solve.x_solve_fleet__mutmut_*"]),
    ("verify", ["csc_analysis.bounds.global_opt.x_verify_design__mutmut_*"]),
    ("gain_branch", ["csc_analysis.bounds.gain_branch.x_gain_relaxation_bound__mutmut_*"]),
]
STATUS = re.compile(r"^\s*(\S+): (.+)$")


def _config() -> str:
    q = lambda xs: "[" + ", ".join(f'"{x}"' for x in xs) + "]"  # noqa: E731
    return ("\n[tool.mutmut]\n"
            'source_paths = ["csc_analysis"]\n'
            f"only_mutate = {q(MODULES)}\n"
            f"pytest_add_cli_args_test_selection = {q(TESTS)}\n"
            'pytest_add_cli_args = ["-x", "-q", "-p", "no:cacheprovider"'
            + "".join(f', "--deselect", "{t}"' for t in DESELECT) + ']\n'
            'also_copy = ["tests", "derivations"]\n')


#: appended to the scratch copy's tests/conftest.py: no wall-clock limit per test there.
#: pytest-timeout's limits (120 s, tighter per test) are wall-clock; a mutant tested at nice
#: 19 beside other work can exceed them with tests that pass, and the timeout's failure
#: counted as a kill (run 3's first attempt: mutants that every test passes "killed" after
#: 150 s). mutmut's own limit, CPU time per mutant (status "timeout"), still stops a mutant
#: that loops.
NO_WALL_CLOCK_LIMIT = """

# -- benchmarks/mutation.py: no wall-clock test limit in the mutation run's scratch copy
_mutation_modifyitems = pytest_collection_modifyitems


def pytest_collection_modifyitems(config, items):  # noqa: F811
    _mutation_modifyitems(config, items)
    for item in items:
        item.add_marker(pytest.mark.timeout(0), append=False)
"""


def prepare(work: Path) -> None:
    """The scratch copy (re-used when it exists: mutmut keeps its results there)."""
    if (work / "pyproject.toml").exists():
        return
    work.mkdir(parents=True, exist_ok=True)
    for d in ("csc_analysis", "tests", "derivations"):
        shutil.copytree(ROOT / d, work / d, ignore=shutil.ignore_patterns("__pycache__"))
    text = (ROOT / "pyproject.toml").read_text()
    (work / "pyproject.toml").write_text(text + _config())
    conftest = work / "tests" / "conftest.py"
    conftest.write_text(conftest.read_text() + NO_WALL_CLOCK_LIMIT)


def results(work: Path) -> dict[str, str]:
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"],
                         cwd=work, capture_output=True, text=True, check=False).stdout
    return {m.group(1): m.group(2).strip() for line in out.splitlines()
            if (m := STATUS.match(line))}


def summary(work: Path) -> dict:
    res = results(work)
    out = {}
    for name, globs in GROUPS:
        pats = [re.compile("^" + re.escape(g).replace(r"\*", ".*") + "$") for g in globs]
        mine = {k: v for k, v in res.items() if any(p.match(k) for p in pats)}
        counts: dict[str, int] = {}
        for v in mine.values():
            counts[v] = counts.get(v, 0) + 1
        out[name] = {"mutants": len(mine), "counts": counts,
                     "survived": sorted(k for k, v in mine.items() if v == "survived")}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default="/tmp/csc_mutation", help="scratch directory")
    ap.add_argument("--groups", nargs="*",
                    help="groups to run, in this order (default: all, in the order of GROUPS)")
    ap.add_argument("--report", action="store_true", help="print the last run's counts")
    ap.add_argument("--max-children", type=int, default=1,
                    help="mutants tested at once (default 1: the machine is shared)")
    ap.add_argument("--minutes", type=float, default=None,
                    help="stop after this many minutes (the results so far are kept, the "
                         "rest stay 'not checked'; a second run continues with them)")
    args = ap.parse_args(argv)
    work = Path(args.work)
    if not args.report:
        prepare(work)
        env = {**os.environ, "CSC_FAST": "1"}
        env.pop("PYTHONPATH", None)  # the mutated copy, not the worktree, must be imported
        known = dict(GROUPS)
        order = args.groups or [name for name, _ in GROUPS]
        bad = [g for g in order if g not in known]
        if bad:
            ap.error(f"unknown groups {bad}; known: {', '.join(known)}")
        t0 = time.time()
        deadline = None if args.minutes is None else t0 + 60 * args.minutes
        log = open(work / "mutmut.log", "ab")  # mutmut's own progress lines
        # one mutmut invocation per group, in the order given (the budget goes to the first
        # groups first), each with the mutants of its group that have no result yet: mutmut
        # re-runs every mutant named on its command line, and loads the coverage ("stats")
        # of the selected tests from the scratch directory after the first run
        for name in order:
            if deadline is not None and deadline <= time.time():
                break
            res = results(work) if (work / "mutants").exists() else {}  # a minute or two
            pats = [re.compile("^" + re.escape(g).replace(r"\*", ".*") + "$")
                    for g in known[name]]
            mine = [k for k in res if any(p.match(k) for p in pats)]
            todo = [k for k in mine if res[k] == "not checked"]
            if mine and not todo:
                print(f"== {name}: every mutant has a result", flush=True)
                continue
            names = todo or known[name]  # before the first run: the globs (mutants made)
            print(f"== {name}: mutmut run on {len(todo) if todo else 'all'} mutants",
                  flush=True)
            proc = subprocess.Popen([sys.executable, "-m", "mutmut", "run",
                                     "--max-children", str(args.max_children), *names],
                                    cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT,
                                    start_new_session=True)  # mutmut and its forks: a group
            try:
                proc.wait(timeout=None if deadline is None else max(deadline - time.time(), 1))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGTERM)  # mutmut keeps every finished result
                proc.wait()
                print(f"   stopped after {args.minutes:g} min", flush=True)
                break
        log.close()
        print(f"   {time.time() - t0:.0f} s", flush=True)
    out = summary(work)
    for name, s in out.items():
        print(f"{name:15s} {s['mutants']:5d} mutants  {s['counts']}")
        for k in s["survived"]:
            print(f"    survived: {k}")
    (work / "summary.json").write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
