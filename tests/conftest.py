"""Shared fixtures. Fixture names follow the paper's tables (``table2`` = Table II)."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

from csc_analysis.scenario import table2 as _table2

# Shared machines are noisy: no per-example deadlines; a fixed example budget.
settings.register_profile("ci", deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci")

FAST = os.environ.get("CSC_FAST", "") not in ("", "0")


@pytest.fixture(scope="session")
def table2():
    """The paper's scenario (Table II, ``simulation_parameters``) with MODEL.md defaults."""
    return _table2()


@pytest.fixture(scope="session", autouse=True)
def table2_unchanged():
    """The preset must come out of the whole suite exactly as it went in."""
    before = _table2().to_dict()
    yield
    assert _table2().to_dict() == before


@pytest.fixture(scope="session")
def derivation_rows():
    """Every derivation module's errata rows (``derivations.framework.run_all()``, ~12 s of
    sympy), computed once per session: test_derivations checks them and the report's errata
    section (test_report) is built from the same rows."""
    from derivations.framework import run_all

    return run_all()


def crash_scip(monkeypatch) -> None:
    """Make every SCIP model that bounds.global_opt builds raise in optimize() (a crashing
    solver); the model is otherwise the real one."""
    from csc_analysis.bounds import global_opt as go

    real_build = go.build_model

    class Crashing:  # the SCIP model, except that optimize() raises
        def __init__(self, model):
            self._model = model

        def __getattr__(self, name):
            return getattr(self._model, name)

        def optimize(self):
            raise RuntimeError("solver crashed")

    def crashing(*a, **k):
        sm = real_build(*a, **k)
        sm.model = Crashing(sm.model)
        return sm

    monkeypatch.setattr(go, "build_model", crashing)


# --- CPU time per test (CSC_CPU_LOG=path): the suite's budget is judged by CPU time, which a
# loaded machine does not inflate as it does wall time. Each line: nodeid, CPU [s] of this
# process and of its waited-for children (subprocesses, notebook kernels), wall [s].
_CPU_LOG = os.environ.get("CSC_CPU_LOG", "")


if _CPU_LOG:
    import time as _time

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        t0, w0 = os.times(), _time.perf_counter()
        yield
        t1, w1 = os.times(), _time.perf_counter()
        own = (t1.user - t0.user) + (t1.system - t0.system)
        kids = (t1.children_user - t0.children_user) + (t1.children_system - t0.children_system)
        with open(_CPU_LOG, "a", encoding="utf-8") as fh:
            fh.write(f"{item.nodeid}\t{own:.3f}\t{kids:.3f}\t{w1 - w0:.3f}\n")


# --- Numba's compiled engine, compiled once per machine, not once per worker. On a fresh
# clone (CI) there is no Numba cache: optimize/compiled.py's loop and scorer take ~20 s of
# CPU to compile (fleet/fastcap.py ~1 s), ~0.5 s to load once cached. Unsynchronised, both
# xdist workers compile them at the same time in their first DE test. Here each worker, before
# collecting, takes a lock and compiles or loads them: the first compiles and writes the
# cache while the second waits (the ~20 s it would have spent compiling), then loads it;
# the notebook kernels, subprocesses and Dask workers started later load it too.
def _compile_numba_once() -> None:
    import fcntl
    import hashlib
    import tempfile
    from pathlib import Path

    import numpy as np

    import csc_analysis
    from csc_analysis.fleet import fastcap
    from csc_analysis.model.design import P1Problem
    from csc_analysis.optimize import compiled

    key = f"{Path(csc_analysis.__file__).resolve()}|{os.environ.get('NUMBA_CACHE_DIR', '')}"
    lock = Path(tempfile.gettempdir()) / (
        "csc-numba-" + hashlib.sha1(key.encode()).hexdigest()[:16] + ".lock")
    with open(lock, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            compiled.warm_up(compiled.pack(P1Problem.from_scenarios([_table2()])))
            # both compiled branches of the exact capacity (a + x >= 100; x > 1 below it)
            fastcap.log_attenuation(np.array([200.0, 3.0]), np.array([30.0, 5.0]))
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def pytest_configure(config):
    if os.environ.get("PYTEST_XDIST_WORKER"):
        _compile_numba_once()


# --- pytest-xdist (``-n 2 --dist loadgroup``): each test file runs whole on one worker, so
# its module-scoped fixtures are built once; test_report joins test_derivations' group (the
# session's ``derivation_rows``); the notebooks (no shared fixtures) spread one by one.
_XDIST_GROUPS = {"test_report.py": "derivations", "test_derivations.py": "derivations"}
_XDIST_UNGROUPED = {"test_notebooks.py"}


#: module-scoped fixtures that keep processes running (test_sweep's loopback Dask cluster):
#: the tests that use them run last in their module, so the processes end right after them
_LAST_IN_MODULE = {"loopback_cluster"}


def pytest_collection_modifyitems(config, items):
    first = {}
    for item in items:
        first.setdefault(item.path, len(first))
    items.sort(key=lambda it: (first[it.path],
                               bool(_LAST_IN_MODULE.intersection(getattr(it, "fixturenames", ())))))
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        name = item.path.name
        if name not in _XDIST_UNGROUPED:
            item.add_marker(pytest.mark.xdist_group(_XDIST_GROUPS.get(name, name)))
