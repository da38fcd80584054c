"""The branched McCormick bound (bounds/gain_branch.py).

References are independent of the relaxation: the scalar plant with N = 1 solved by hand
(test_bounds_global_opt's reference: J quadratic in K, Theorem 4 an interval), brute-force
grids over the gain at the least-loss split, SCIP's verified designs (``certify_p1``: the
cost of a design that passed ``evaluate_designs`` is >= J*) and DE designs. Every bound must
stay below them.
"""

from __future__ import annotations

import numpy as np
import pytest

from csc_analysis.bounds.gain_branch import (
    INFEASIBLE,
    NODE_LIMIT,
    ROOT_ONLY,
    STATUSES,
    TARGET,
    UNKNOWN,
    gain_relaxation_batch,
    gain_relaxation_bound,
    least_loss_bracket,
)
from csc_analysis.bounds.global_model import gain_radius, reduced_data
from csc_analysis.bounds.global_opt import certify_p1
from csc_analysis.bounds.loss_reduction import reachable_loss
from csc_analysis.bounds.lower_bound import p1_lower_bound
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.design import P1Problem, evaluate_designs
from csc_analysis.optimize import solve_p1
from csc_analysis.optimize.p1 import solve_p1_batch
from csc_analysis.scenario import preset
from tests.conftest import FAST
from tests.test_bounds_global_opt import SCALAR, TWO_STATE, _problem, _scalar_reference

# the report's default grid (csc_analysis.report.build.default_grids, full mode)
GRID_RHO = np.round(1.0 - np.logspace(-2, -4, 20), 8)
GRID_D = np.round(np.linspace(0.06, 0.1, 20), 6)
GRID_R = (4, 5, 6, 7, 8)


def _grid_points(n, seed):
    rng = np.random.default_rng(seed)
    return [{"control.rho": float(rng.choice(GRID_RHO[9:])),  # rho >= 0.998: mostly feasible
             "network.d_max_s": float(rng.choice(GRID_D)),
             "sensing.bits": int(rng.choice(GRID_R))} for _ in range(n)]


def test_cheap_bracket_is_below_the_fine_one_and_close():
    for over in ({}, {"network.d_max_s": 0.06, "sensing.bits": 4}):
        prob, _ = _problem(over)
        fine, cheap = reachable_loss(prob), least_loss_bracket(prob)
        assert cheap.eps_lower <= fine.eps_lower <= min(fine.eps_min, cheap.eps_min)
        assert abs(cheap.eps_min - fine.eps_min) < 1e-8  # both verified splits
        assert cheap.eps_min - cheap.eps_lower < 1e-5
        assert cheap.source == "the given split"


@pytest.mark.parametrize("rho", [0.999, 0.9])
def test_scalar_plant_is_exact_and_below_the_hand_solution(rho):
    """N = 1: no product is relaxed (u_0 = K X^_0 exactly), so the bound is V(eps_lower)."""
    prob, _ = _problem({**SCALAR, "control.rho": rho})
    loss = reachable_loss(prob)
    j_lo, _, _ = _scalar_reference(prob, loss.eps_lower)
    j_hi, _, _ = _scalar_reference(prob, loss.eps_min)
    for upper in (None, j_hi):
        res = gain_relaxation_bound(prob, upper=upper, loss=loss)
        assert res.status == (ROOT_ONLY if upper is None else TARGET), res.reason
        assert res.value <= j_lo * (1 + 1e-9)
        assert res.value >= j_lo * (1 - 1e-5)  # exact up to the solver's margins
        assert res.eps == loss.eps_lower


def test_two_state_plant_stays_below_a_brute_force_grid():
    prob, _ = _problem(TWO_STATE)
    loss = reachable_loss(prob)
    g = np.linspace(-prob.gain_bound, prob.gain_bound, 801)
    k1, k2 = np.meshgrid(g, g)
    k = np.stack([k1.ravel(), k2.ravel()], axis=-1).reshape(1, -1, 1, 2)
    p = k.shape[1]
    ev = evaluate_designs(prob, k, np.full((1, p), loss.w_u), np.full((1, p), loss.w_d))
    best = float(ev.cost[0][ev.feasible[0]].min())  # >= J*: a feasible design
    root = gain_relaxation_bound(prob, upper=best, loss=loss, target_gap=1e-6, max_nodes=1)
    deep = gain_relaxation_bound(prob, upper=best, loss=loss, target_gap=1e-6, max_nodes=100)
    assert root.value <= deep.value
    # the reported value is min(U, open boxes): with a loose U the boxes themselves are held
    # against the grid's best design
    loose = gain_relaxation_bound(prob, upper=2.0 * best, loss=loss, target_gap=1e-6,
                                  max_nodes=100)
    assert loose.value < 2.0 * best and loose.value <= best
    assert deep.status in (TARGET, NODE_LIMIT) and 1 < deep.nodes <= 101
    assert root.gap < 1e-2  # the root is already within 1 % of the grid's best design
    assert deep.gap <= root.gap


def test_table2_is_below_the_certified_optimum_and_within_ten_percent():
    prob, sc = _problem()
    de = solve_p1(prob, seed=0, settings=sc.de)
    cert = certify_p1(prob, gap=1e-4, time_limit_s=20, warm_start=de, cross_check=False)
    res = gain_relaxation_bound(prob, upper=de.cost)
    assert res.value <= cert.upper and res.value <= de.cost
    assert res.status == TARGET and res.gap <= 0.1
    convex = p1_lower_bound(prob).value
    assert res.value > convex  # tighter than the free-input relaxation (22.8 % there)
    # pushed further (many boxes, tiny target, a loose cutoff so that the value is the
    # boxes' own and not U) it still stays below the optimum
    deep = gain_relaxation_bound(prob, upper=1.5 * de.cost, target_gap=1e-4, max_nodes=60,
                                 loss=res.loss)
    assert deep.value < 1.5 * de.cost and deep.value <= cert.upper


def test_never_above_the_global_optimum_on_grid_points():
    """Random points of the report's grid, both variants: the bound, pushed to a small
    target gap, never exceeds SCIP's verified design cost (>= J*) nor the DE cost."""
    cases = [(o, "derived") for o in _grid_points(3 if FAST else 14, 11)]
    cases += [(o, "printed") for o in _grid_points(1 if FAST else 6, 12)]
    checked = 0
    for over, variant in cases:
        prob, sc = _problem(over, variant)
        try:
            loss = reachable_loss(prob)
        except InvalidArgumentError:  # printed Theorem 2 undefined at this point
            continue
        de = solve_p1(prob, seed=0, settings=sc.de)
        cert = certify_p1(prob, gap=1e-4, time_limit_s=1.0, warm_start=de, cross_check=False)
        upper = min(cert.upper, de.cost if de.feasible else np.inf)
        # a loose cutoff (1.5 x a verified cost): the value is then the boxes' own, not U
        res = gain_relaxation_bound(prob, upper=1.5 * upper if np.isfinite(upper) else None,
                                    loss=loss, target_gap=1e-3, max_nodes=24)
        assert res.status in STATUSES
        if cert.status == "infeasible":
            assert res.status == INFEASIBLE or res.value <= 1.5 * upper
            continue
        assert np.isfinite(res.value), (over, variant, res.reason)
        assert res.value <= cert.upper, (over, variant, res.value, cert.upper)
        if de.feasible:
            assert res.value <= de.cost
        checked += 1
    assert checked >= (2 if FAST else 14)


def test_batch_matches_single_calls_and_de_costs():
    overs = _grid_points(4, 3)
    scs = [preset("table2").with_overrides(o) for o in overs]
    prob = P1Problem.from_scenarios(scs)
    des = solve_p1_batch(prob, seeds=0, settings=scs[0].de)
    costs = np.array([d.cost if d.feasible else np.nan for d in des])
    out = gain_relaxation_batch(prob, 1.5 * costs, max_nodes=8)  # loose: the boxes' own value
    assert len(out) == 4
    for i, res in enumerate(out):
        one = gain_relaxation_bound(prob, instance=i, upper=1.5 * costs[i], max_nodes=8)
        assert res.value == pytest.approx(one.value, rel=1e-9)
        if np.isfinite(costs[i]):
            assert res.value <= costs[i]


def test_two_input_plant_is_below_the_certified_design():
    """m = 2, n = 2 with P not proportional to I: the traces are not linked and the
    McCormick under-estimator of t_1 t_2 is used."""
    over = {"plant.a": [[1.0, 0.5], [0.0, 1.0]], "plant.b": [[1.0, 0.0], [0.0, 1.0]],
            "weights.q": [[1.0, 0.0], [0.0, 1.0]], "weights.r": [[0.1, 0.0], [0.0, 0.1]],
            "weights.p": [[1.0, 0.0], [0.0, 4.0]], "control.horizon": 3,
            "control.initial_state": [-20.0, 5.0], "sensing.box_lower": [-50.0, -50.0],
            "sensing.box_upper": [50.0, 50.0], "control.rho": 0.999}
    prob, _ = _problem(over)
    assert prob.n_inputs == 2
    loss = reachable_loss(prob)
    cert = certify_p1(prob, gap=1e-3, time_limit_s=5, cross_check=False)
    assert np.isfinite(cert.upper)
    res = gain_relaxation_bound(prob, upper=1.5 * cert.upper, loss=loss, target_gap=1e-3,
                                max_nodes=40)  # loose cutoff: the value is the boxes' own
    assert np.isfinite(res.value) and res.value <= cert.upper
    d = reduced_data(prob, loss.eps_lower)
    assert gain_radius(d) > 0


def test_infeasible_and_unknown_statuses():
    prob, _ = _problem({"control.rho": 0.99})  # Theorem 4's floor is above rho
    res = gain_relaxation_bound(prob, upper=1e6)
    assert res.status == INFEASIBLE and res.value == np.inf
    # a cutoff below J*: every box is infeasible or above it; the bound is U (<= J*)
    prob, _ = _problem()
    low = gain_relaxation_bound(prob, upper=1e5)
    assert low.value <= 1e5 and low.status == TARGET


def test_an_unsolved_root_gives_no_bound(monkeypatch):
    from csc_analysis.bounds import gain_relaxation as gr

    monkeypatch.setattr(gr.GainRelaxationProgram, "solve",
                        lambda self, *a, **k: ("unknown", float("nan"), None))
    prob, _ = _problem()
    res = gain_relaxation_bound(prob, upper=2.3e6)
    assert res.status == UNKNOWN and np.isnan(res.value) and res.reason


@pytest.mark.parametrize("kw", [{"target_gap": 0.0}, {"target_gap": 1.0},
                                {"max_nodes": 0}])
def test_bad_input_names_the_argument(kw):
    prob, _ = _problem()
    name = next(iter(kw))
    with pytest.raises(InvalidArgumentError, match=name):
        gain_relaxation_bound(prob, **kw)
    with pytest.raises(InvalidArgumentError, match="upper"):
        gain_relaxation_batch(prob, [1.0, 2.0])
