"""bounds.global_gurobi: the same reduced model on Gurobi, and the ``both`` cross-check.

References are independent of each solver: the other solver's bracket (two branch and
bounds of different codes must overlap), DE designs re-evaluated by the model (each
verified cost is >= J*, so >= any valid lower bound), and a bracket pair built here that
cannot overlap (``combine`` must call it an error). Skipped only where gurobipy is absent.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from csc_analysis.bounds.global_opt import ERROR, OPTIMAL, certify_p1
from csc_analysis.model.design import P1Problem
from csc_analysis.scenario import table2


@pytest.fixture(scope="module")
def both():
    """Table II with ``solver="both"``: SCIP and Gurobi on the same instance, one run."""
    pytest.importorskip("gurobipy")
    prob = P1Problem.from_scenario(table2())
    return prob, certify_p1(prob, solver="both", gap=1e-3, time_limit_s=20.0,
                            cross_check=False)


@pytest.mark.timeout(60)
def test_gurobi_bracket_is_verified_and_overlaps_scip(both):
    from csc_analysis.model.design import evaluate_designs

    prob, res = both
    g, s = res.checks["gurobi"], res.checks["scip"]
    assert res.status == OPTIMAL and "SCIP" in res.solver and "Gurobi" in res.solver
    assert g["status"] == s["status"] == OPTIMAL and g["gap"] <= 1e-3 >= s["gap"]
    # two codes' branch and bound: each bracket holds J*, so they overlap
    assert g["lower"] <= s["upper"] * (1 + 1e-12) and s["lower"] <= g["upper"] * (1 + 1e-12)
    assert res.lower == max(g["lower"], s["lower"]) and res.upper == min(g["upper"],
                                                                         s["upper"])
    ev = evaluate_designs(prob, res.gain[None, None], np.array([[res.w_u]]),
                          np.array([[res.w_d]]))
    assert bool(ev.feasible[0, 0]) and float(ev.cost[0, 0]) == pytest.approx(res.upper,
                                                                             rel=1e-12)


def test_both_refuses_disjoint_brackets(both):
    from csc_analysis.bounds.global_gurobi import combine

    _, res = both
    # a bracket entirely above the other: one of them is wrong, so no result
    above = replace(res, lower=res.upper * 1.01, upper=res.upper * 1.02, solver="Gurobi x")
    bad = combine(res, above, 1.0)
    assert bad.status == ERROR and "do not overlap" in bad.reason
    ok = combine(res, replace(res, lower=res.lower * 0.99, solver="Gurobi x"), 1.0)
    assert ok.status == OPTIMAL and ok.lower == res.lower


def test_missing_gurobipy_is_status_error(monkeypatch):
    import csc_analysis.bounds.global_gurobi as gg

    def missing():
        raise ImportError("No module named 'gurobipy'")

    monkeypatch.setattr(gg, "gurobi_version", missing)
    prob = P1Problem.from_scenario(table2())
    res = certify_p1(prob, solver="gurobi", gap=1e-3, time_limit_s=1.0)
    assert res.status == ERROR and "gurobipy is not installed" in res.reason
    assert np.isnan(res.lower) or res.lower == -np.inf
