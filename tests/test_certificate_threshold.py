"""The infeasibility threshold of P1 (issue 23, item 2), on a one-state plant where it is known.

For n = m = N = 1 (``tests/known_optima.py``, :func:`scalar_optimum`) the rate bound of
Theorem 4 is a convex quartic in K, so P1 is feasible exactly when rho is at least its
minimum over the gain box (the *threshold*); the package's gain-independent floor
(``bounds.global_model.rate_floor``, F_e at its least value) lies below it. At D_c,max =
0.15 s the loss is ~0.26, the floor 0.288 and the threshold 0.514: rho just below the floor
is certified infeasible analytically, rho between the two by SCIP itself, rho just above the
threshold is feasible with a known optimum.

Mutation tried: ``rate_floor`` with the loss and its complement swapped (floor 0.815 here)
makes the instance above the threshold "infeasible": caught by three tests below.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FAST
from known_optima import SCALAR, least_loss, scalar_optimum, scenario
from solver_doubles import misreporting_scip

from csc_analysis.bounds.gain_branch import gain_relaxation_bound
from csc_analysis.bounds.global_model import rate_floor, reduced_data
from csc_analysis.bounds.global_opt import ERROR, INFEASIBLE, OPTIMAL, certify_p1
from csc_analysis.model.design import P1Problem

LOW_LOSS = {**SCALAR, "network.d_max_s": 0.15}


@pytest.fixture(scope="module")
def plant():
    sc = scenario(LOW_LOSS)
    ll = least_loss(sc)
    opt = scalar_optimum(sc, ll.eps_ref)
    assert opt.floor < opt.threshold  # the floor is a lower bound of the threshold

    def at(rho):
        s = sc.with_overrides({"control.rho": float(rho)})
        return P1Problem.from_scenario(s), s, ll

    return opt, at


@pytest.mark.parametrize("a", [0.5, -5.0])  # Tr(A~'A~) = 1.1025 and 0.25 (then alpha < E_0)
def test_floor_is_the_closed_form(plant, a):
    _, _, ll = plant[1](0.999)
    sc = scenario({**LOW_LOSS, "plant.a": [[a]]})
    opt = scalar_optimum(sc, ll.eps_ref)
    d = reduced_data(P1Problem.from_scenario(sc), ll.eps_ref)
    assert rate_floor(d) == pytest.approx(opt.floor, rel=1e-12)


@pytest.mark.timeout(30)
def test_just_below_the_floor_is_certified_infeasible_without_the_solver(plant):
    opt, at = plant
    res = certify_p1(at(opt.floor * (1 - 1e-6))[0], cross_check=False)
    assert res.status == INFEASIBLE and res.solver_status == "not run"
    assert res.lower == np.inf and res.gain is None
    # the floor at the least loss's certified lower end: never above the floor at the least
    # loss itself, and within the bracket's effect (the floor moves ~1e-9 per 1e-9 of loss)
    assert opt.floor * (1 - 1e-7) <= res.checks["rate_floor"] <= opt.floor * (1 + 1e-12)
    gb = gain_relaxation_bound(at(opt.floor * (1 - 1e-6))[0])  # the same floor decides it
    assert gb.status == "infeasible" and gb.value == np.inf and "floor" in gb.reason


@pytest.mark.timeout(30)
@pytest.mark.parametrize("where", ["just above the floor"] if FAST else
                         ["just above the floor", "below the threshold"])
def test_between_floor_and_threshold_scip_proves_infeasibility(plant, where):
    opt, at = plant
    rho = {"just above the floor": opt.floor * (1 + 1e-6),
           "below the threshold": opt.threshold * (1 - 1e-4)}[where]
    prob, sc, ll = at(rho)
    assert not np.isfinite(scalar_optimum(sc, ll.eps_ref - ll.eps_tol).j_star)
    res = certify_p1(prob, gap=1e-4, time_limit_s=20, cross_check=False)
    assert res.status == INFEASIBLE and res.solver_status == "infeasible", res.reason
    gb = gain_relaxation_bound(prob)
    assert gb.status == "infeasible" or not np.isfinite(gb.value) or gb.value >= 0


@pytest.mark.timeout(30)
@pytest.mark.skipif(FAST, reason="fast mode: the other threshold tests cover the path")
def test_within_the_solver_tolerance_below_the_threshold_no_design_is_claimed(plant):
    """1e-6 below the threshold SCIP's feasibility tolerance may accept a point; no design
    passes the verification, so no feasible design (and no optimum) is claimed."""
    opt, at = plant
    res = certify_p1(at(opt.threshold * (1 - 1e-6))[0], gap=1e-4, time_limit_s=20,
                     cross_check=False)
    assert res.status in (INFEASIBLE, ERROR) and not res.verified and res.upper == np.inf


@pytest.mark.timeout(30)
def test_just_above_the_threshold_is_feasible_with_the_known_optimum(plant):
    opt, at = plant
    prob, sc, ll = at(opt.threshold * (1 + 1e-6))
    hi = scalar_optimum(sc, ll.eps_ref).j_star * (1 + 1e-13)
    lo = scalar_optimum(sc, ll.eps_ref - ll.eps_tol).j_star * (1 - 1e-13)
    assert np.isfinite(hi)
    res = certify_p1(prob, gap=1e-3, time_limit_s=20, cross_check=False)
    assert res.status == OPTIMAL and res.verified, res.reason
    assert res.lower <= hi and res.upper >= lo and res.upper <= hi * (1 + 1e-3)
    gb = gain_relaxation_bound(prob, upper=res.upper, target_gap=1e-3, max_nodes=32)
    assert gb.status != "infeasible" and gb.value <= hi


def _lying_scip(monkeypatch):
    """Every SCIP model reports "infeasible" without solving (a wrong solver claim)."""
    misreporting_scip(monkeypatch, status="infeasible", solve=False)


@pytest.mark.timeout(30)
def test_a_verified_warm_start_is_never_discarded_on_the_solvers_infeasible(plant,
                                                                          monkeypatch):
    opt, at = plant
    prob, sc, ll = at(opt.threshold * (1 + 1e-3))
    warm = scalar_optimum(sc, ll.eps_ref)
    _lying_scip(monkeypatch)
    res = certify_p1(prob, warm_start=np.array([[warm.gain]]), cross_check=False)
    assert res.status == ERROR and res.verified and res.solver_status == "infeasible"
    assert res.upper == pytest.approx(warm.j_star, rel=1e-9) and res.lower == -np.inf
    assert "not trusted" in res.reason
    bare = certify_p1(prob, cross_check=False)  # nothing refutes the claim: it is reported
    assert bare.status == INFEASIBLE and "solver's claim" in bare.reason


@pytest.mark.timeout(30)
def test_no_feasible_split_is_certified_infeasible_without_the_solver():
    """W_0 below what P1b needs (the least W_u + W_d with C_u >= lambda_u and the downlink
    branch met, tests/known_optima.py: p1b_need): no split exists at all."""
    from known_optima import p1b_need

    sc = scenario(LOW_LOSS)
    need = p1b_need(sc)
    prob = P1Problem.from_scenario(sc.with_overrides({"network.total_bandwidth_hz":
                                                      0.9 * need}))
    res = certify_p1(prob, cross_check=False)
    assert res.status == INFEASIBLE and res.solver_status == "not run"
    assert res.lower == np.inf and res.upper == np.inf and res.gain is None
    assert res.reason.startswith("no feasible bandwidth split")
    assert res.tolerances["gap"] == 1e-4 and res.seconds >= 0
