"""Fleet allocation against independent references: brute-force grids over the allocations
(N = 2, 3) with V_i from the model's public functions and the modified Riccati iteration of
bounds.loss_aware; synthetic curves (convex and not) against exhaustive enumeration."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.optimize

from csc_analysis.bounds.loss_aware import loss_aware_gain
from csc_analysis.fleet import random_fleet, solve_fleet
from csc_analysis.fleet.allocate import allocate, knapsack
from csc_analysis.fleet.curves import Curves
from csc_analysis.model.links import LN2, service_rate
from csc_analysis.model.queues import arrival_rate_limit, packet_loss


def reference_least_loss(sc, w, variant="exact"):
    """Least loss over the splits of W: dense grid in W_u + bounded Brent (public model API;
    Theorem 1's capacity ``variant``, exact as the fleet's default)."""
    up, dn = sc.uplink.params, sc.downlink.params
    if variant == "exact":   # defined for every W > 0
        lo_u = lo_d = 1e-6 * w
    else:
        lo_u, lo_d = LN2 / up.theta * (1 + 1e-9), LN2 / dn.theta * (1 + 1e-9)
    if w <= lo_u + lo_d:
        return np.inf
    lam = sc.sensing.bits / sc.plant.sample_time_s

    def loss(wu):
        wu = np.atleast_1d(wu)
        wd = w - wu
        mu_u, mu_d = service_rate(wu, up, variant), service_rate(wd, dn, variant)
        ok = (mu_u > 0) & (mu_d > 0)
        lim = arrival_rate_limit(wu, wd, up, dn, sc.network.c_d, variant)
        ok &= lim >= lam
        e = packet_loss(np.where(ok, mu_u, 1.0), np.where(ok, mu_d, 1.0), sc.network.d_max_s)
        return np.where(ok, e, np.inf)

    grid = np.linspace(lo_u, w - lo_d, 4001)
    e = loss(grid)
    i = int(np.argmin(e))
    if not np.isfinite(e[i]):
        return np.inf
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    with np.errstate(invalid="ignore"):  # +inf at infeasible splits: scipy takes inf - inf
        r = scipy.optimize.minimize_scalar(lambda x: float(loss(x)[0]), bounds=(a, b),
                                           method="bounded", options={"xatol": 1e-3})
    return min(float(e[i]), float(r.fun)) if np.isfinite(r.fun) else float(e[i])


def reference_cost(sc, w):
    eps = reference_least_loss(sc, w)
    if not np.isfinite(eps):
        return np.inf
    g = loss_aware_gain(sc.plant.a_tilde, sc.plant.b_tilde, sc.weights.q, sc.weights.r, eps)
    x0 = sc.control.initial_state
    return float(x0 @ g.p @ x0)


def test_two_loops_against_brute_force_grid():
    fleet = random_fleet(2, 5, bandwidth_per_loop_hz=1e6)
    res = solve_fleet(fleet, baselines=False)
    w0 = fleet.total_bandwidth_hz
    scs = [fleet.loop_scenario(i) for i in range(2)]
    # a coarse grid over the whole budget (so a better optimum far from the allocation
    # would be seen) and a fine one around the allocation (the cost is flat: the fine grid
    # resolves the minimum)
    w1 = np.concatenate([w0 * np.linspace(0.02, 0.98, 25), res.w[0] * np.linspace(0.8, 1.2, 41)])
    tot = np.array([reference_cost(scs[0], a) + reference_cost(scs[1], w0 - a) for a in w1])
    brute = float(np.min(tot))
    a = res.allocation
    assert a.lower <= a.upper
    assert a.lower <= brute * (1 + 1e-9)
    assert a.upper <= brute * (1 + 1e-5)       # the allocation is as good as the grid's best
    assert np.isclose(np.sum(res.w), w0, rtol=1e-9)
    # each loop's reported cost is its design's cost: independent Riccati at its loss
    for i, sc in enumerate(scs):
        g = loss_aware_gain(sc.plant.a_tilde, sc.plant.b_tilde, sc.weights.q, sc.weights.r,
                            res.loss[i])
        x0 = sc.control.initial_state
        assert res.cost[i] == pytest.approx(float(x0 @ g.p @ x0), rel=1e-8)
        assert res.loss[i] <= reference_least_loss(sc, res.w[i]) * (1 + 1e-6)


def test_three_loops_against_brute_force_simplex():
    fleet = random_fleet(3, 11, bandwidth_per_loop_hz=1e6)
    res = solve_fleet(fleet, baselines=False)
    w0 = fleet.total_bandwidth_hz
    scs = [fleet.loop_scenario(i) for i in range(3)]
    m = 16
    step = w0 / m
    vals = np.array([[reference_cost(sc, k * step) if k else np.inf for k in range(m + 1)]
                     for sc in scs])
    brute = min(vals[0, i] + vals[1, j] + vals[2, m - i - j]
                for i, j in itertools.product(range(m + 1), repeat=2) if i + j <= m)
    a = res.allocation
    assert np.isfinite(brute)
    assert a.lower <= brute * (1 + 1e-9)
    assert a.upper <= brute * (1 + 1e-9)       # a coarse grid cannot beat the allocation


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bracket_on_random_fleets(seed):
    res = solve_fleet(random_fleet(6, seed), baselines=False)
    a = res.allocation
    assert res.status in ("optimal", "bound")
    assert 0 < a.lower <= a.upper
    assert a.gap == pytest.approx((a.upper - a.lower) / a.upper)
    assert a.gap <= 1e-4     # issue 21: the graded last pass and its tight split brackets
    assert np.sum(res.w) <= res.fleet.total_bandwidth_hz * (1 + 1e-12)
    assert np.all(res.w >= res.w_need * (1 - 1e-12)) and np.all(res.stable)


def _brute_grid(curves: Curves, w0: float):
    best = np.inf
    n, g = curves.w.shape
    for ks in itertools.product(range(g), repeat=n):
        w = curves.w[np.arange(n), ks]
        if w.sum() <= w0:
            best = min(best, float(curves.hi[np.arange(n), ks].sum()))
    return best


def test_nonconvex_curves_knapsack_is_exact_on_the_grid():
    rng = np.random.default_rng(3)
    n, g = 3, 7
    w = np.sort(rng.uniform(1, 10, (n, g)), axis=1)
    # non-increasing but not convex: random drops
    v = 100 - np.cumsum(rng.uniform(0, 10, (n, g)) * (rng.uniform(size=(n, g)) < 0.5), axis=1)
    curves = Curves(w, v, v, w[:, 0], w[:, 0] * 0)
    w0 = float(np.sum(w[:, 3]))
    brute = _brute_grid(curves, w0)
    ks = knapsack(curves, w0, units=20000)
    assert ks is not None
    _, cost, upper, lower = ks
    assert lower <= brute + 1e-9
    # the unit rounding can only cost a little: within one unit's slack of the grid optimum
    assert upper >= brute - 1e-9 and upper == pytest.approx(np.sum(cost))
    assert upper <= _brute_grid(Curves(w + w0 / 20000, v, v, w[:, 0], w[:, 0] * 0), w0) + 1e-9
    out = allocate(curves, w0, convex=np.zeros(n, bool), gap_tol=0.0)
    assert out.lower <= brute + 1e-9 <= out.upper + 2e-9
    assert out.upper <= upper + 1e-9


def test_dual_bound_is_a_lower_bound_on_convex_curves():
    w = np.tile(np.linspace(1.0, 10.0, 40), (4, 1))
    scale = np.array([1.0, 2.0, 0.5, 3.0])[:, None]
    v = scale / w  # convex, decreasing; exact minimum: W_i proportional to sqrt(scale)
    curves = Curves(w, v, v, w[:, 0], w[:, 0] * 0)
    w0 = 16.0
    exact = float(np.sum(np.sqrt(scale)) ** 2 / w0)  # min sum s_i / W_i, sum W_i = W0
    out = allocate(curves, w0)
    assert out.lower <= exact * (1 + 1e-12)
    assert out.upper >= exact * (1 - 1e-12)
    assert out.gap < 0.1


def test_p1_cost_option_brackets_the_de_curves():
    from csc_analysis.model.design import P1Problem
    from csc_analysis.optimize import solve_p1

    fleet = random_fleet(2, 5, bandwidth_per_loop_hz=1e6)
    res = solve_fleet(fleet, cost="p1", baselines=False)
    a = res.allocation
    assert res.cost_kind == "de" and a.lower <= a.upper
    assert np.sum(res.w) <= fleet.total_bandwidth_hz * (1 + 1e-12)
    # each loop's cost is P1's J of a DE design at its total, re-solved independently
    for i in range(2):
        sc = fleet.loop_scenario(i).with_overrides({"network.total_bandwidth_hz": res.w[i]})
        r = solve_p1(P1Problem.from_scenario(sc, variant="exact"), seed=0, settings=sc.de)
        assert r.feasible and res.cost[i] == pytest.approx(r.cost, rel=1e-9)
