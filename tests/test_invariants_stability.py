"""Certificates of the stability variants against closed-form optima (issue 23, item 1(a)).

One state, one input, horizon 1 (``tests/known_optima.py``, :func:`scalar_stability_optimum`):
the second-moment map of the scalar loop is multiplication by r(K) = eps a~^2 + keep (a~ +
b~K)^2, so the exact condition r(K) <= rho is an interval of K, empty below eps a~^2 (the
analytic floor the package tests, ``bounds.lmi.analytic_rate_lower_bound``) and, within the
gain box [-10, 10], below the box threshold eps a~^2 + keep (|a~| - 10 |b~|)^2. In one state
Theorem 4's bound is r(K) + keep F_e b~^2 K^2 / x^2 >= r(K): ``both`` has P1's optimum and
threshold there (checked, not assumed). Every certificate (``certify_p1``,
``certify_grid``, ``p1_lower_bound``, ``gain_relaxation_bound``) must bracket J*.

Mutations tried (applied by hand, these tests run, reverted; ``benchmarks/README.md``):
``_infeasible_by_floor`` with ``uses_theorem4`` for ``uses_mean_square`` (the mean-square
floor never tested): ``test_mean_square_thresholds`` fails ("not run" expected);
``verify_design`` accepting every candidate of the variants as given: both cases of
``test_certify_brackets_the_closed_form`` fail (upper below J*; "both" an error). The loss
of the Lyapunov check in ``_verified`` set to 0 is not caught: ``evaluate_designs`` has
already checked the exact rate at the loss (the certificate is a second, strict check).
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
    scalar_stability_optimum,
    scenario,
)

from csc_analysis.bounds.gain_branch import gain_relaxation_bound
from csc_analysis.bounds.global_opt import INFEASIBLE, OPTIMAL, certify_p1
from csc_analysis.bounds.grid_certify import certify_grid
from csc_analysis.bounds.loss_reduction import reachable_loss
from csc_analysis.bounds.lower_bound import p1_lower_bound
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.design import P1Problem, evaluate_designs

LOW_LOSS = {**SCALAR, "network.d_max_s": 0.15}  # eps ~ 0.26


@pytest.fixture(scope="module")
def low():
    sc = scenario(LOW_LOSS)
    return sc, least_loss(sc)


@pytest.fixture(scope="module")
def loss(low):
    """The package's least-loss record of the plant: it depends on neither rho nor the
    stability condition, so every certificate below shares it (certify_p1's ``loss``)."""
    return reachable_loss(P1Problem.from_scenario(low[0]))


def _case(sc, ll, stability, rho):
    """(problem, (J* lower end, J* upper end), closed form at the reference loss)."""
    s = sc.with_overrides({"control.rho": float(rho), "control.stability": stability})
    hi = scalar_stability_optimum(s, ll.eps_ref, stability)
    lo = scalar_stability_optimum(s, ll.eps_ref - ll.eps_tol, stability)
    return P1Problem.from_scenario(s), (lo.j_star * (1 - 1e-13), hi.j_star * (1 + 1e-13)), hi


def _rho(name, sc, ll):
    ms = scalar_stability_optimum(sc, ll.eps_ref, "mean_square")
    both = scalar_stability_optimum(sc, ll.eps_ref, "both")
    return {"ms_binds": ("mean_square", 0.8), "ms_inactive": ("mean_square", 0.999),
            "ms_barely": ("mean_square", ms.threshold * (1 + 1e-3)),
            "both_binds": ("both", 0.8),
            "both_barely": ("both", both.threshold * (1 + 1e-3))}[name]


def test_closed_forms_are_the_models_numbers(low):
    """The closed-form optimum, evaluated by the model at the reference split, has its cost
    and meets the exact condition; 1e-6 beyond the interval's binding end it does not; in
    one state ``both`` coincides with P1 (Theorem 4's bound dominates the exact rate)."""
    sc, ll = low
    w_d = sc.network.total_bandwidth_hz - ll.w_u
    for name in ("ms_binds", "ms_inactive", "ms_barely", "both_binds", "both_barely"):
        stability, rho = _rho(name, sc, ll)
        prob, _, opt = _case(sc, ll, stability, rho)
        assert np.isfinite(opt.j_star), name
        k = np.array([opt.gain, opt.interval[1] + 1e-6, opt.interval[0] - 1e-6])
        ev = evaluate_designs(prob, k.reshape(1, 3, 1, 1), np.full((1, 3), ll.w_u),
                              np.full((1, 3), w_d))
        eps = float(ev.packet_loss[0, 0])
        assert eps == pytest.approx(ll.eps_ref, rel=1e-12, abs=1e-15), name
        assert ev.cost[0, 0] == pytest.approx(opt.j_star, rel=1e-12), name
        a, b = prob.a_tilde[0, 0], prob.b_tilde[0, 0]
        assert ev.mean_square_rate[0, 0] == pytest.approx(
            eps * a * a + (1 - eps) * (a + b * opt.gain) ** 2, rel=1e-12), name
        # feasible up to the rounding of an interval end (a root of the condition)
        assert ev.violation[0, 0] <= 1e-12, name
        if opt.binds != "none":  # the interval's end is the condition's boundary
            assert ev.violation[0, 1] > 1e-9, name
        if opt.interval[0] > -prob.gain_bound:
            assert ev.violation[0, 2] > 1e-9, name
        if stability == "both":
            p1 = scalar_optimum(sc.with_overrides({"control.rho": float(rho)}), ll.eps_ref)
            assert opt.j_star == p1.j_star and opt.threshold == pytest.approx(p1.threshold,
                                                                               rel=1e-9)
            assert np.all(ev.rate_bound[0] >= ev.mean_square_rate[0])
    assert {_case(sc, ll, *_rho(n, sc, ll))[2].binds for n in
            ("ms_binds", "ms_inactive", "both_binds")} == {"mean_square", "none", "theorem4"}


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["ms_binds"] if FAST else
                         ["ms_binds", "ms_inactive", "ms_barely", "both_binds", "both_barely"])
def test_certify_brackets_the_closed_form(low, loss, name):
    sc, ll = low
    stability, rho = _rho(name, sc, ll)
    prob, (j_lo, j_hi), opt = _case(sc, ll, stability, rho)
    # a warm start between K* and the vertex of J: cheaper than J*, and (where the exact
    # rate binds) it meets |a~ + b~K|^2 < rho but not the rate at the loss
    warm = np.array([[0.8 * opt.gain]])
    res = certify_p1(prob, gap=1e-5, time_limit_s=20, cross_check=False, warm_start=warm,
                     loss=loss)
    assert res.status == OPTIMAL and res.verified, res.reason
    assert res.lower <= j_hi and res.upper >= j_lo
    assert res.upper <= j_hi * (1 + 1e-5) and res.lower >= j_lo * (1 - 1e-5)
    assert res.gain[0, 0] == pytest.approx(opt.gain, abs=1e-3 * max(1.0, abs(opt.gain)))
    assert res.stability == stability and res.mean_square_rate < rho


@pytest.mark.timeout(60)
def test_mean_square_thresholds(low, loss):
    """Below eps_lower a~^2 the analytic floor decides (no solver); between it and the box
    threshold only the gain box excludes every gain: SCIP proves it."""
    sc, ll = low
    ms = scalar_stability_optimum(sc, ll.eps_ref, "mean_square")
    below, _, _ = _case(sc, ll, "mean_square", ms.floor * (1 - 1e-6))
    res = certify_p1(below, cross_check=False, loss=loss)
    assert res.status == INFEASIBLE and res.solver_status == "not run", res.reason
    assert res.lower == np.inf and res.gain is None and "mean-square" in res.reason
    eps_lo = res.loss.eps_lower
    a = below.a_tilde[0, 0]
    assert res.checks["mean_square_floor"] == pytest.approx(eps_lo * a * a, rel=1e-12)
    assert eps_lo <= ll.eps_ref
    between, _, _ = _case(sc, ll, "mean_square", ms.threshold * (1 - 1e-4))
    assert ms.floor < float(between.rho[0])
    assert not np.isfinite(scalar_stability_optimum(
        sc.with_overrides({"control.rho": float(between.rho[0])}),
        ll.eps_ref - ll.eps_tol, "mean_square").j_star)
    res = certify_p1(between, gap=1e-4, time_limit_s=20, cross_check=False, loss=loss)
    assert res.status == INFEASIBLE and res.solver_status == "infeasible", res.reason


@pytest.mark.timeout(60)
def test_both_thresholds(low, loss):
    """``both`` below Theorem 4's floor: analytic, no solver; between the floor and the
    threshold (0.288 and 0.514): SCIP proves it."""
    sc, ll = low
    both = scalar_stability_optimum(sc, ll.eps_ref, "both")
    assert both.floor < both.threshold
    below, _, _ = _case(sc, ll, "both", both.floor * (1 - 1e-6))
    res = certify_p1(below, cross_check=False, loss=loss)
    assert res.status == INFEASIBLE and res.solver_status == "not run", res.reason
    between, _, _ = _case(sc, ll, "both", 0.5 * (both.floor + both.threshold))
    res = certify_p1(between, gap=1e-4, time_limit_s=20, cross_check=False, loss=loss)
    assert res.status == INFEASIBLE and res.solver_status == "infeasible", res.reason


@pytest.mark.timeout(60)
@pytest.mark.skipif(FAST, reason="fast mode: test_known_optima's stored points cover the bounds")
def test_lower_bounds_of_the_variants_stay_below_the_closed_form(low):
    """The convex relaxation (P1c dropped for mean_square, kept for both) and the gain
    branch (P1c only; it refuses mean_square) bound J* from below; pushed to a 1e-3 gap
    against J*'s upper end, the gain branch is within it of J* (not vacuous)."""
    sc, ll = low
    for name in ("ms_binds", "both_binds"):
        prob, (_, j_hi), _ = _case(sc, ll, *_rho(name, sc, ll))
        lb = p1_lower_bound(prob)
        assert lb.status == "optimal" and lb.value <= j_hi, name
    prob, (j_lo, j_hi), _ = _case(sc, ll, *_rho("both_binds", sc, ll))
    gb = gain_relaxation_bound(prob, upper=j_hi, target_gap=1e-3, max_nodes=32)
    assert gb.status == "target" and j_lo * (1 - 1e-3) <= gb.value <= j_hi
    ms_prob, _, _ = _case(sc, ll, *_rho("ms_binds", sc, ll))
    with pytest.raises(InvalidArgumentError, match="mean_square"):
        gain_relaxation_bound(ms_prob)


@pytest.mark.timeout(60)
def test_grid_line_of_rho_brackets_every_closed_form(low):
    """One line of rho for mean_square (J* non-increasing in rho is what the grid
    propagates): every point's bracket holds the closed form; below the box threshold the
    point is infeasible."""
    sc, ll = low
    thr = scalar_stability_optimum(sc, ll.eps_ref, "mean_square").threshold
    rhos = [thr * (1 - 1e-3), 0.8] if FAST else [thr * (1 - 1e-3), 0.6, 0.7, 0.8, 0.9,
                                                      0.999]
    cases = [_case(sc, ll, "mean_square", r) for r in rhos]
    grid = certify_grid(P1Problem.from_scenarios(
        [sc.with_overrides({"control.rho": float(r), "control.stability": "mean_square"})
         for r in rhos]), gap=1e-5, time_limit_s=5)
    for (_, (j_lo, j_hi), _), pt, r in zip(cases, grid.points, rhos, strict=True):
        if not np.isfinite(j_hi):
            assert pt.status == INFEASIBLE and pt.lower == np.inf, r
            continue
        assert pt.status == OPTIMAL, (r, pt.status)
        assert pt.lower <= j_hi and pt.upper >= j_lo, r
        assert pt.upper <= j_hi * (1 + 1e-5), r


def test_stable_plant_has_the_same_box_and_analytic_threshold():
    """A stable plant (a~ = 0.95): -a~/b~ = -9.5 lies in the box, so the box threshold is
    the analytic floor eps a~^2 itself, and the vertex of J meets the condition at 0.999."""
    sc = scenario(SCALAR_STABLE)
    ll = least_loss(sc)
    ms = scalar_stability_optimum(sc, ll.eps_ref, "mean_square", 0.999)
    assert ms.threshold == ms.floor == pytest.approx(ll.eps_ref * 0.95**2, rel=1e-14)
    assert ms.binds == "none" and ms.j_star == scalar_optimum(sc, ll.eps_ref, 0.999).j_free
