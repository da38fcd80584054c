"""Every certificate against instances whose optimum J* is known (issue 23, item 1).

The catalogue (``tests/known_optima.py``) knows J* by closed forms (one state, horizon 1) or
by an independent polynomial branch and bound stored in ``tests/data/known_optima.json``
(``benchmarks/reference_optima.py``). The checks are ``lower <= J* <= upper`` for
``certify_p1``, ``p1_lower_bound`` and ``gain_relaxation_bound``, and that a time-limited
bracket is no narrower than what the solver proved (its lower end stays below J*).

Mutation tried (applied by hand, these tests run, reverted; ``benchmarks/README.md``,
"Mutation testing"): ``certify_p1`` reporting SCIP's primal bound as ``lower`` whenever it has
an incumbent. Where SCIP's heuristics find the optimum its incumbent at the lower end of the
least loss is itself ~1e-8 *below* J* (feasibility tolerance), and no bracket test can see the
swap; the loose-gap tests switch the heuristics off, so that the incumbent is the warm start,
and catch it (lower 5e-5 and 4e-4 above J*).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FAST
from known_optima import (
    SCALAR,
    SCALAR_STABLE,
    least_loss,
    scalar_optimum,
    scenario,
    stored,
)

from csc_analysis.bounds import global_opt as go
from csc_analysis.bounds.gain_branch import gain_relaxation_bound
from csc_analysis.bounds.global_opt import OPTIMAL, TIME_LIMIT, certify_p1
from csc_analysis.bounds.loss_reduction import reachable_loss
from csc_analysis.bounds.lower_bound import p1_lower_bound
from csc_analysis.model.design import P1Problem, evaluate_designs

LOW_LOSS = {**SCALAR, "network.d_max_s": 0.15}  # eps ~ 0.26: threshold 0.514, floor 0.288
#: theta_d > theta_u: Theorem 3's downlink branch then depends on C_u (the other branch)
THETA_D = {**SCALAR, "downlink.theta": 0.04}


def _entries() -> dict:
    return stored()["entries"]


def _problem(over):
    sc = scenario(over)
    return P1Problem.from_scenario(sc), sc


@pytest.fixture(scope="module")
def scalar_cases():
    """(name, problem, J* bracket, optimum) for the closed-form instances."""
    out = {}
    cases = [("active_0999", SCALAR, 0.999), ("active_09", SCALAR, 0.9),
             ("inactive", SCALAR_STABLE, 0.999), ("barely_feasible", LOW_LOSS, None),
             ("theta_d_above_theta_u", THETA_D, 0.999)]
    for name, over, rho in cases:
        sc = scenario(over)
        ll = least_loss(sc)
        if rho is None:  # 0.1 % above the least rate any gain reaches: a tiny interval
            rho = scalar_optimum(sc, ll.eps_ref).threshold * (1 + 1e-3)
        sc = sc.with_overrides({"control.rho": rho})
        hi = scalar_optimum(sc, ll.eps_ref)
        lo = scalar_optimum(sc, ll.eps_ref - ll.eps_tol)
        out[name] = (P1Problem.from_scenario(sc), (lo.j_star * (1 - 1e-13),
                                                   hi.j_star * (1 + 1e-13)), hi)
    return out


def test_catalogue_is_consistent_with_the_model(scalar_cases):
    """The closed forms are P1's own numbers: the optimum's gain, evaluated by the model at
    the reference split, has the closed-form cost and meets P1c; the independent least loss
    lies within the package's certified bracket of it."""
    for name, (prob, (j_lo, j_hi), opt) in scalar_cases.items():
        if name in ("active_0999", "theta_d_above_theta_u") or not FAST:  # the links
            loss = reachable_loss(prob)
            assert loss.eps_lower <= opt.eps + 1e-13 <= loss.eps_min + 2e-11, name
            # the cell holding the verified split bounds it from below (strictly: margin)
            assert loss.eps_lower < loss.eps_min, name
        sc_w = float(prob.total_bandwidth_hz[0])
        ll = least_loss(scenario({"barely_feasible": LOW_LOSS,
                                  "theta_d_above_theta_u": THETA_D}.get(name, SCALAR)))
        ev = evaluate_designs(prob, np.array([[[[opt.gain]]]]), np.array([[ll.w_u]]),
                              np.array([[sc_w - ll.w_u]]))
        assert ev.cost[0, 0] == pytest.approx(opt.j_star, rel=1e-12), name
        assert ev.rate_bound[0, 0] <= float(prob.rho[0]) + 1e-12, name
        assert opt.p1c_active == (name != "inactive"), name
        assert j_lo <= j_hi


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["active_0999", "theta_d_above_theta_u"] if FAST else
                         ["active_0999", "active_09", "inactive", "barely_feasible",
                          "theta_d_above_theta_u"])
def test_certify_brackets_the_closed_form_optimum(scalar_cases, name):
    prob, (j_lo, j_hi), opt = scalar_cases[name]
    if name == "active_0999":  # in a batch: certify_p1's default instance is the first
        prob = P1Problem.from_scenarios([scenario(SCALAR).with_overrides({"control.rho": r})
                                         for r in (0.999, 0.9)])
    res = certify_p1(prob, gap=1e-5, time_limit_s=20, cross_check=False)
    assert res.status == OPTIMAL, res.reason
    assert res.lower <= j_hi and res.upper >= j_lo
    assert res.upper <= j_hi * (1 + 1e-5) and res.lower >= j_lo * (1 - 1e-5)
    assert res.gain[0, 0] == pytest.approx(opt.gain, abs=1e-3 * max(1.0, abs(opt.gain)))


@pytest.mark.timeout(60)
@pytest.mark.skipif(FAST, reason="fast mode: the stored Table II points cover the bounds")
@pytest.mark.parametrize("name", ["active_0999", "inactive", "barely_feasible"])
def test_convex_and_gain_bounds_stay_below_the_closed_form(scalar_cases, name):
    prob, (_j_lo, j_hi), _ = scalar_cases[name]
    lb = p1_lower_bound(prob)
    assert lb.status == "optimal" and lb.value <= j_hi
    gb = gain_relaxation_bound(prob, upper=j_hi, target_gap=1e-3, max_nodes=64)
    assert gb.value <= j_hi
    root = gain_relaxation_bound(prob)  # no upper bound: the root relaxation alone
    assert root.value <= j_hi


# -------------------------------------------------------------------- stored references


def _ref(name):
    e = _entries()[name]
    return e, P1Problem.from_scenario(scenario(e["overrides"]))


def test_stored_references_are_tight_and_their_designs_feasible():
    """Each stored J* bracket is within 1e-9 (relative) and its design is feasible in the
    package's model at the reference split, with the stored cost."""
    for name, e in _entries().items():
        if e["status"] != "optimal":
            continue
        assert e["lower"] <= e["upper"] and e["rel_gap"] <= 1.01e-9, name
        prob = P1Problem.from_scenario(scenario(e["overrides"]))
        k = np.array(e["gain"]).reshape(1, 1, prob.n_inputs, prob.n_states)
        w0 = float(prob.total_bandwidth_hz[0])
        ev = evaluate_designs(prob, k, np.array([[e["w_u"]]]), np.array([[w0 - e["w_u"]]]))
        assert ev.packet_loss[0, 0] == pytest.approx(e["eps_ref"], abs=1e-15), name
        assert ev.rate_bound[0, 0] <= float(prob.rho[0]) + 1e-12, name
        assert ev.cost[0, 0] == pytest.approx(e["upper"], rel=1e-11), name


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["three_state_h2"] if FAST else
                         ["two_state", "two_state_stable", "three_state_h2", "table2",
                          "table2_rho0995_r4", "table2_rho09999", "table2_r5"])
def test_certify_brackets_the_stored_optimum(name):
    e, prob = _ref(name)
    res = certify_p1(prob, gap=1e-4, time_limit_s=30, cross_check=False)
    assert res.status == OPTIMAL, res.reason
    assert res.lower <= e["upper"] and res.upper >= e["lower"]
    assert res.upper <= e["upper"] * (1 + 1e-4)


def _no_heuristics(monkeypatch):
    """SCIP without its primal heuristics: its incumbent is then the warm start (or what the
    tree finds), as at the hard points where it stops before finding the optimum."""
    from pyscipopt import SCIP_PARAMSETTING

    real = go.build_model

    def build(*a, **k):
        sm = real(*a, **k)
        sm.model.setHeuristics(SCIP_PARAMSETTING.OFF)
        return sm

    monkeypatch.setattr(go, "build_model", build)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["two_state"] if FAST else ["two_state", "three_state_h2"])
def test_loose_gap_lower_end_is_the_dual_bound_not_the_incumbent(name, monkeypatch):
    """With a loose gap SCIP stops once its incumbent (here a feasible warm start 10 % off
    the optimal gain) is within the gap of its dual bound: ``lower`` must be the dual bound,
    below J*, and the reported gap no narrower than the true distance (upper - J*)/upper."""
    e, prob = _ref(name)
    _no_heuristics(monkeypatch)
    warm = 0.9 * np.array(e["gain"])  # feasible: P1c's set is convex and contains 0.9 K*
    res = certify_p1(prob, gap=0.1, warm_start=warm, time_limit_s=20, cross_check=False)
    assert res.status == OPTIMAL and res.verified, res.reason
    assert res.upper > e["upper"] * (1 + 1e-6)  # the incumbent is not the optimum
    assert res.lower <= e["upper"] and res.upper >= e["lower"]
    assert res.gap >= (res.upper - e["upper"]) / res.upper - 1e-12


@pytest.mark.timeout(60)
def test_time_limited_bracket_contains_the_stored_optimum():
    """A time limit far shorter than the solve: whatever SCIP proved by then, the bracket
    contains J* and its gap is no narrower than the true distance."""
    e, prob = _ref("table2")
    res = certify_p1(prob, warm_start=0.9 * np.array(e["gain"]), time_limit_s=0.05,
                     cross_check=False)
    assert res.status in (TIME_LIMIT, OPTIMAL), res.reason
    assert res.verified and res.lower <= e["upper"] and res.upper >= e["lower"]
    assert res.gap >= (res.upper - e["upper"]) / res.upper - 1e-12


@pytest.mark.timeout(60)
def test_lower_bounds_stay_below_every_stored_optimum():
    for name, e in _entries().items():
        if e["status"] != "optimal" or (FAST and name not in ("table2", "table2_rho0995_r4")):
            continue  # (fast mode: one plant, one compiled relaxation, P1c binding)
        prob = P1Problem.from_scenario(scenario(e["overrides"]))
        lb = p1_lower_bound(prob)
        assert lb.status == "optimal" and lb.value <= e["upper"], name
        # and not vacuous: the free-input relaxation is documented 22.8 % below at Table II
        assert lb.value >= 0.7 * e["lower"], name
        gb = gain_relaxation_bound(prob, upper=e["upper"], target_gap=0.05, max_nodes=16)
        assert gb.value <= e["upper"], name
        # status "target" means (upper - value)/upper <= target_gap, with upper >= J*
        assert gb.status == "target" and gb.value >= 0.95 * e["upper"] * (1 - 1e-12), name


def test_certify_refuses_what_is_not_a_problem():
    from csc_analysis.errors import InvalidArgumentError

    with pytest.raises(InvalidArgumentError, match="problem must be a P1Problem, got str"):
        certify_p1("table2")


def test_transfer_gain_keeps_the_applied_gain():
    """L = (1 - eps) K is what the prediction applies (loss reduction, step 2)."""
    from csc_analysis.bounds.loss_reduction import transfer_gain

    k = transfer_gain([[2.0, -1.0]], 0.5, 0.2)
    assert np.allclose(k * (1 - 0.2), np.array([[2.0, -1.0]]) * (1 - 0.5), rtol=1e-15)
