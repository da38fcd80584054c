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
