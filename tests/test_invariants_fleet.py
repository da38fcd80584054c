"""Invariants of ``fleet.solve.solve_fleet`` and ``fleet.allocate.allocate`` that the
bracket tests do not see (issue 23, item 4: killers of the mutation run's survivors,
``benchmarks/README.md``): the infeasible fleet's path, where the servable loops share W_0
and the others are named; the feasible path's record (designs, capacity errors, marginal
prices, baselines); the options on every path (p1 cost, executor); the response passes;
the knapsack's record.

References, none from the fleet code: each loop's least need (``tests/data/fleet_optima.json``
``three_loops``: P1b's conditions by root finding, an independent bisection) and the
two-loop optimum (``two_loops``); the optimum of the two servable loops of ``three_loops``
at W_0 = 20 kHz (``tests/data/fleet_infeasible_optima.json``: V_i(W) = x0'P*(eps*(W))x0
with the least loss by grid and Brent on the budget line and P* by the modified Riccati
iteration, a 121-point scan of the first loop's share and bounded Brent; a feasible
allocation's value, so >= the optimum; the package's own default solve is within 1.3e-9
of it); the least loss at a loop's total (:func:`known_optima.least_loss`), the
loss-aware cost at a loss (:func:`known_optima.loss_aware_cost`), V_i itself
(:func:`known_optima.loop_value`, also for secants), the closed form's capacity error and
a split's loss from the public Theorem 1-2 functions, exhaustive enumeration of a grid.

The loops of ``random_fleet(3, 11)`` need 118.8, 5661.0 and 18306.7 Hz: at W_0 = 20 kHz the
largest servable set (by increasing need) is the first two (5779.8 Hz; all three need 24087
Hz), at W_0 = 100 Hz no loop fits.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from known_optima import (
    enumerate_grid,
    least_loss,
    loop_value,
    loss_aware_cost,
    p1b_need,
    stored_fleets,
    stored_infeasible_fleet,
)

from csc_analysis.errors import InvalidArgumentError
from csc_analysis.fleet import SolveOptions, random_fleet, solve_fleet
from csc_analysis.fleet.curves import CAPACITY_WARN
from csc_analysis.fleet.solve import capacity_warnings
from csc_analysis.model.links import effective_capacity, service_rate
from csc_analysis.model.queues import packet_loss

#: a coarse solve (about 0.05 s once the 64-point cost table exists): the bracket is wide
#: (~15 %) but must hold; the references size the loops with the derived closed form
COARSE = SolveOptions(points=8, refine=(), graded=None, loss_points=64, variant="derived")
REF_TOL = 1e-9


def _fleet(w0):
    return dataclasses.replace(random_fleet(3, 11, bandwidth_per_loop_hz=1e6),
                               total_bandwidth_hz=w0)


@pytest.fixture(scope="module")
def need():
    return np.array(stored_fleets()["entries"]["three_loops"]["w_need"])


@pytest.fixture(scope="module")
def partly_served():
    f = _fleet(20000.0)
    t0 = time.perf_counter()
    res = solve_fleet(f, baselines=False, options=COARSE)
    return f, res, time.perf_counter() - t0


def _capacity_error(sc, w_u, w_d):
    """max over the links of |C_derived - C_exact| / C_exact (Theorem 1, public API)."""
    out = 0.0
    for w, link in ((w_u, sc.uplink.params), (w_d, sc.downlink.params)):
        exact = float(effective_capacity(w, link, "exact"))
        out = max(out, abs(float(effective_capacity(w, link, "derived")) - exact) / exact)
    return out


@pytest.mark.timeout(60)
def test_infeasible_fleet_serves_the_loops_that_fit(partly_served, need):
    """Status, the unserved loop, the shortfall and the needs against the independent
    needs; the unserved loop gets nothing (no split, infinite costs, not stable); each
    served loop at least its need, its split summing to its total, its loss the least loss
    at that total, its cost the loss-aware cost at that loss, its capacity error the closed
    form's; the bracket holds the served loops' optimum and its upper end is their costs."""
    f, res, elapsed = partly_served
    w0 = f.total_bandwidth_hz
    assert res.status == "infeasible" and res.unserved == ("loop-2",) and res.fleet is f
    assert np.all(res.w_need >= need * (1 - 1e-9)) and np.all(res.w_need <= need * (1 + 1e-6))
    assert need[:2].sum() <= w0 < need.sum()
    assert res.shortfall_hz == pytest.approx(need.sum() - w0, rel=1e-5)
    assert res.total_cost == np.inf and res.variant == "derived"
    assert 0 < res.seconds <= elapsed and res.cost_kind == res.curves.kind == "certified"
    assert res.curves.w.shape[0] == 3 and np.array_equal(res.curves.w_need, res.w_need)
    assert res.convex.shape == (3,) and res.convex.dtype == bool
    # the unserved loop
    assert res.w[2] == 0.0 and res.cost[2] == res.cost_lower[2] == np.inf
    for arr in (res.w_u, res.w_d, res.loss, res.capacity_error, res.marginal):
        assert np.isnan(arr[2])
    assert res.stable.dtype == bool and list(res.stable) == [True, True, False]
    # the served loops
    assert np.sum(res.w) <= w0 * (1 + 1e-12) and np.all(res.w[:2] >= need[:2])
    assert np.all(res.w_u[:2] > 0)
    assert np.allclose(res.w_u[:2] + res.w_d[:2], res.w[:2], rtol=1e-15, atol=0)
    for i in range(2):
        sc = f.loop_scenario(i)
        ll = least_loss(sc, w0=res.w[i])
        assert ll.eps_ref - ll.eps_tol <= res.loss[i] * (1 + 1e-12)
        assert res.loss[i] <= ll.eps_ref * (1 + 1e-6)
        assert res.cost[i] == pytest.approx(loss_aware_cost(sc, res.loss[i]), rel=1e-8)
        # the certified lower end of V_i(W_i) is below V's lower reference, c(eps* lower)
        assert res.cost[i] * 0.99 <= res.cost_lower[i] <= loss_aware_cost(
            sc, ll.eps_ref - ll.eps_tol) * (1 + 1e-12)
        assert res.capacity_error[i] == pytest.approx(
            _capacity_error(sc, res.w_u[i], res.w_d[i]), rel=1e-6)
    assert np.any(res.capacity_error[:2] > CAPACITY_WARN)
    assert res.warnings == capacity_warnings(f, res.capacity_error, "derived")
    assert len(res.warnings) == 1 and "2 of 3 loops" in res.warnings[0]
    a = res.allocation
    j = stored_infeasible_fleet()["optimum"]
    assert a.lower <= j * (1 + REF_TOL) and a.upper >= j * (1 - REF_TOL)
    assert a.upper == pytest.approx(float(np.sum(res.cost[:2])), rel=1e-12)
    assert a.gap == pytest.approx((a.upper - a.lower) / a.upper, rel=1e-12)


@pytest.mark.timeout(60)
def test_infeasible_fleet_reports_what_the_servable_loops_get(partly_served):
    """The served loops share W_0 by the same method as a fleet of those loops alone: the
    same allocation, bracket, designs and marginal prices (the infeasible fleet's result is
    that solve's, plus the unserved loop)."""
    f, res, _ = partly_served
    t0 = time.perf_counter()
    sub = solve_fleet(f.take([0, 1]), baselines=False, options=COARSE)
    assert sub.status in ("optimal", "bound") and 0 < sub.seconds <= time.perf_counter() - t0
    for name in ("w", "w_u", "loss", "cost", "cost_lower", "capacity_error", "marginal"):
        assert np.array_equal(getattr(res, name)[:2], getattr(sub, name)), name
    assert res.allocation.lower == sub.allocation.lower
    assert res.allocation.upper == sub.allocation.upper
    assert res.marginal_price == sub.marginal_price is not None
    assert res.marginal_price_bracket == sub.marginal_price_bracket is not None
    assert res.executor == sub.executor


@pytest.mark.timeout(60)
def test_a_fleet_where_no_loop_fits(need):
    """W_0 below every loop's need: every loop unserved, no allocation and no price."""
    f = _fleet(100.0)
    res = solve_fleet(f, baselines=False, options=COARSE)
    assert res.status == "infeasible" and res.unserved == f.names
    assert res.shortfall_hz == pytest.approx(need.sum() - 100.0, rel=1e-5)
    assert res.allocation is None and res.marginal_price is None
    assert res.marginal_price_bracket is None and res.warnings == ()
    assert np.all(res.w == 0) and not res.stable.any() and np.all(res.cost == np.inf)
    assert res.stable.dtype == bool and res.fleet is f
    assert np.all(np.isnan(res.loss)) and res.total_cost == np.inf


def test_bad_cost_names_the_argument():
    with pytest.raises(InvalidArgumentError, match=r"^cost must be one of 'loss_aware', 'p1', "
                                                   r"got 'J'$"):
        solve_fleet(_fleet(20000.0), cost="J", options=COARSE)


@pytest.fixture(scope="module")
def default_solve():
    """``two_loops`` solved with the defaults' baselines (the report's call); the DE
    baseline (~20 s) is switched off."""
    from csc_analysis.fleet import baselines

    e = stored_fleets()["entries"]["two_loops"]
    n, seed, per = e["random_fleet"]
    f = random_fleet(n, seed, bandwidth_per_loop_hz=per)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(baselines, "P1_BASELINE_MAX_LOOPS", 0)
        t0 = time.perf_counter()
        res = solve_fleet(f, options=COARSE)
        elapsed = time.perf_counter() - t0
    return f, res, elapsed, e


@pytest.mark.timeout(60)
def test_default_solve_reports_baselines_no_better_than_the_optimum(default_solve):
    """``baselines`` on by default: the equal split costs the sum of each loop's V_i(W_0 /
    2), independently computed, and neither it nor the split in proportion to the needs
    beats the fleet's optimum (``two_loops``, stored); ``saved`` is the baseline's total
    minus the allocation's."""
    f, res, _, e = default_solve
    per = e["random_fleet"][2]
    assert set(res.baselines) == {"equal", "proportional", "p1_equal"}
    assert "skipped" in res.baselines["p1_equal"]
    equal = sum(loop_value(f.loop_scenario(i), per) for i in range(f.n_loops))
    assert res.baselines["equal"]["total_cost"] == pytest.approx(equal, rel=1e-6)
    for k in ("equal", "proportional"):
        b = res.baselines[k]
        assert b["total_cost"] >= e["optimum"] * (1 - REF_TOL) and b["unstable"] == 0
        assert b["saved"] == pytest.approx(b["total_cost"] - res.total_cost, rel=1e-12)


@pytest.mark.timeout(60)
def test_a_feasible_fleet_reports_its_designs_and_prices(default_solve):
    """The feasible path's record: the bracket holds the stored optimum, status, nothing
    unserved, each loop's cost the loss-aware cost at its loss and that loss the least one
    at its total, its capacity error the closed form's, the warning for it, and the
    marginal costs -dV_i/dW_i against secants of the independent V_i (``known_optima.
    loop_value``) over W_i (1 -+ 1e-3): each loop's central one, their median as the
    price, a bracket that holds every loop's true secants; the time no more than the
    call's."""
    from csc_analysis.fleet.curves import PRICE_STEP

    f, res, elapsed, e = default_solve
    a = res.allocation
    assert a.lower <= e["optimum"] * (1 + REF_TOL) and a.upper >= e["optimum"] * (1 - REF_TOL)
    assert a.upper == pytest.approx(float(np.sum(res.cost)), rel=1e-12) == res.total_cost
    assert a.gap == pytest.approx((a.upper - a.lower) / a.upper, rel=1e-12)
    assert res.status == ("optimal" if a.gap <= COARSE.gap_tol else "bound")
    assert a.extra["first_pass_gap"] >= 0 and "dual_segment" not in a.extra
    assert a.extra["response_passes"] == 0  # no refinement pass: no response pass either
    assert np.array_equal(a.cost, res.cost) and a.method == "dual"
    assert a.dual_price > 0 and a.history.shape[1] == 3
    assert res.unserved == () and res.shortfall_hz == 0.0 and res.fleet is f
    assert res.stable.dtype == bool and res.stable.all() and res.executor == "in-process"
    assert 0 < res.seconds <= elapsed and res.variant == "derived"
    assert res.convex.shape == (2,) and res.cost_kind == res.curves.kind == "certified"
    right, left = np.zeros(2), np.zeros(2)
    for i in range(2):
        sc, w = f.loop_scenario(i), res.w[i]
        ll = least_loss(sc, w0=w)
        assert ll.eps_ref - ll.eps_tol <= res.loss[i] * (1 + 1e-12)
        assert res.loss[i] <= ll.eps_ref * (1 + 1e-6)
        assert res.cost[i] == pytest.approx(loss_aware_cost(sc, res.loss[i]), rel=1e-8)
        # the certified lower end of V_i(W_i) is below V's lower reference, c(eps* lower)
        assert res.cost[i] * 0.99 <= res.cost_lower[i] <= loss_aware_cost(
            sc, ll.eps_ref - ll.eps_tol) * (1 + 1e-12)
        assert res.w_u[i] + res.w_d[i] == pytest.approx(w, rel=1e-15)
        assert res.capacity_error[i] == pytest.approx(
            _capacity_error(sc, res.w_u[i], res.w_d[i]), rel=1e-6)
        d = PRICE_STEP * w
        v = loop_value(sc, w)
        right[i] = (v - loop_value(sc, w + d)) / d
        left[i] = (loop_value(sc, w - d) - v) / d
    assert res.warnings == capacity_warnings(f, res.capacity_error, "derived")
    assert (len(res.warnings) == 1) == bool(np.any(res.capacity_error > CAPACITY_WARN))
    # the package's secants use the certified upper ends of V at W (1 -+ 1e-3) (a 64-point
    # loss table here: ~1e-7 above V), so its right secants are below the true ones and its
    # left ones above: the bracket contains the true secants, ~1e-3 wider
    lo, hi = res.marginal_price_bracket
    assert lo <= right.min() * (1 + 1e-9) and hi >= left.max() * (1 - 1e-9)
    assert lo >= right.min() * (1 - 1e-2) and hi <= left.max() * (1 + 1e-2)
    assert np.allclose(res.marginal, 0.5 * (right + left), rtol=1e-3, atol=0)
    assert res.marginal_price == float(np.median(res.marginal))


def test_the_executor_gets_the_callers_workers_and_scheduler(monkeypatch):
    """``workers`` and ``scheduler`` reach the one executor of a solve (recorded by a double
    that then works in-process); the servable loops' solve of an infeasible fleet reuses it
    rather than starting a second one."""
    from csc_analysis.fleet import distributed

    seen = []

    class Recording(distributed.Executor):
        def __init__(self, *, workers=None, scheduler=None, **kw):
            seen.append((workers, scheduler))
            super().__init__(**kw)

    monkeypatch.setattr(distributed, "Executor", Recording)
    res = solve_fleet(_fleet(20000.0), workers=3, options=COARSE, baselines=False)
    assert res.status == "infeasible" and res.allocation is not None
    solve_fleet(_fleet(20000.0).take([0, 1]), scheduler="tcp://127.0.0.1:1", options=COARSE,
                baselines=False)
    assert seen == [(3, None), (None, "tcp://127.0.0.1:1")]


@pytest.mark.timeout(60)
def test_the_p1_cost_keeps_its_options_on_every_path():
    """``cost="p1"`` (DE designs, two grid points per loop to keep it cheap): the curves
    have ``points`` points from the least total that meets P1b under the options' capacity
    variant (the derived closed form here; independent root finding,
    :func:`known_optima.p1b_need`, times the curve's 1 + 1e-6) to W_0, and an infeasible
    fleet's servable loops are solved with the same cost as a fleet of those loops alone."""
    opt = SolveOptions(points=2, variant="derived")
    f = _fleet(20000.0)
    res = solve_fleet(f, cost="p1", options=opt, baselines=False)
    assert res.status == "infeasible" and res.unserved == ("loop-2",)
    assert res.cost_kind == "de" and res.curves.w.shape == (3, 2)
    start = [p1b_need(f.loop_scenario(i)) * (1 + 1e-6) for i in range(3)]
    assert np.allclose(res.curves.w[:, 0], start, rtol=1e-9, atol=0)
    assert np.all(res.curves.w[:, -1] == f.total_bandwidth_hz)
    sub = solve_fleet(f.take([0, 1]), cost="p1", options=opt, baselines=False)
    assert np.array_equal(res.w[:2], sub.w) and np.array_equal(res.cost[:2], sub.cost)
    # no refinement pass on DE curves (the passes evaluate loss-aware costs)
    assert sub.curves.w.shape == (2, 2) and sub.curves.kind == "de"
    # each design's loss is its split's under the derived capacity (Theorems 1-2, public
    # API), its capacity error the closed form's there; no marginal prices
    for i in range(2):
        sc = f.loop_scenario(i)
        mu = [service_rate(w, link.params, "derived") for w, link in
              ((sub.w_u[i], sc.uplink), (sub.w_d[i], sc.downlink))]
        assert sub.loss[i] == pytest.approx(float(packet_loss(*mu, sc.network.d_max_s)),
                                            rel=1e-9)
        assert sub.capacity_error[i] == pytest.approx(
            _capacity_error(sc, sub.w_u[i], sub.w_d[i]), rel=1e-6)
    assert np.all(np.isnan(sub.marginal)) and sub.marginal_price is None
    assert sub.marginal_price_bracket is None


@pytest.mark.timeout(60)
def test_a_loop_out_of_reach_makes_the_shortfall_infinite(partly_served):
    """The third loop with D_c,max = 1 us: even at NEED_CAP W_0 = 2e10 Hz its least loss is
    within 1.3e-10 of 1 (:func:`known_optima.least_loss`), so its need is infinite and so is
    the shortfall; the other two loops get what they get without it."""
    from csc_analysis.fleet.curves import NEED_CAP

    f0, partly, _ = partly_served
    f = dataclasses.replace(f0, d_max_s=np.array([*f0.d_max_s[:2], 1e-6]))
    assert least_loss(f.loop_scenario(2), w0=NEED_CAP * f.total_bandwidth_hz).eps_ref > 1 - 1e-9
    res = solve_fleet(f, options=COARSE, baselines=False)
    assert res.status == "infeasible" and res.unserved == ("loop-2",)
    assert res.w_need[2] == np.inf and res.shortfall_hz == np.inf
    assert np.array_equal(res.w, partly.w) and np.array_equal(res.cost, partly.cost)


def test_the_capacity_warning_names_the_variant_in_use():
    """With the exact capacity (the fleet's default; defined at every bandwidth, so the
    loops need only 53, 260 and 336 Hz) at W_0 = 500 Hz the third loop is left out; the
    warning says the design uses the exact capacity, and the closed form's error at the
    splits is the independent one."""
    f = _fleet(500.0)
    res = solve_fleet(f, options=dataclasses.replace(COARSE, variant="exact"), baselines=False)
    assert res.status == "infeasible" and res.unserved == ("loop-2",)
    err = [_capacity_error(f.loop_scenario(i), res.w_u[i], res.w_d[i]) for i in range(2)]
    assert np.allclose(res.capacity_error[:2], err, rtol=1e-6, atol=0) and max(err) > 1e-3
    assert len(res.warnings) == 1 and "the design uses the exact capacity" in res.warnings[0]
    # the same on the feasible path: the two loops alone fit in 500 Hz
    sub = solve_fleet(f.take([0, 1]), options=dataclasses.replace(COARSE, variant="exact"),
                      baselines=False)
    assert sub.status != "infeasible" and sub.capacity_error.max() > CAPACITY_WARN
    assert len(sub.warnings) == 1 and "the design uses the exact capacity" in sub.warnings[0]


@pytest.mark.timeout(60)
def test_identical_loops_where_every_response_sits_on_its_allocation():
    """Two Table II loops sharing 2 MHz, one uniform refinement pass of 4 points: a response
    pass finds every loop's dual best response on its allocation's segment and stops there.
    Identical loops get equal shares (the allocation moves identical loops identically) and,
    their curves convex, the equal split is optimal: the bracket holds 2 V(1 MHz), V from
    ``known_optima.loop_value``."""
    from csc_analysis.fleet.scenario import fleet_from_scenarios
    from csc_analysis.scenario import table2

    sc = table2()
    f = fleet_from_scenarios([sc, sc], 2e6)
    opt = SolveOptions(points=8, refine=((4, 1.25),), graded=None, loss_points=64,
                       variant="derived")
    res = solve_fleet(f, options=opt, baselines=False)
    a = res.allocation
    assert 1 <= a.extra["response_passes"] <= opt.response_passes and res.convex.all()
    # the record after a response pass: the dual's price and history, the method
    assert a.dual_price > 0 and a.history.shape[1] == 3 and a.method == "dual"
    assert res.w[0] == res.w[1] == pytest.approx(1e6, rel=1e-9)
    j = 2 * loop_value(f.loop_scenario(0), 1e6)
    assert a.lower <= j * (1 + REF_TOL) and a.upper >= j * (1 - REF_TOL)
    assert a.upper == pytest.approx(float(np.sum(res.cost)), rel=1e-12)
    assert res.status == ("optimal" if a.gap <= opt.gap_tol else "bound") == "optimal"


def test_allocate_records_the_knapsack_it_ran():
    """Non-convex synthetic curves (random drops) with costs below 1: the knapsack runs,
    its pair is recorded as the knapsack itself computes it, its allocation is taken
    (cheaper than the dual's), the lower end is at least its relaxation and at most the
    enumerated grid optimum, the gap is the record's rule; above the memory cap it is
    skipped and said so."""
    from csc_analysis.fleet.allocate import allocate, knapsack
    from csc_analysis.fleet.curves import Curves

    rng = np.random.default_rng(21)  # one where the knapsack beats the dual on both ends
    n, g = 3, 7
    w = np.sort(rng.uniform(1, 10, (n, g)), axis=1)
    drops = rng.uniform(0, 10, (n, g)) * (rng.uniform(size=(n, g)) < 0.5)
    v = 1e-3 * (100 - np.cumsum(drops, axis=1))
    curves = Curves(w, v, v, w[:, 0], w[:, 0] * 0)
    w0 = float(np.sum(w[:, 3]))
    brute = enumerate_grid(curves, w0)
    dual = allocate(curves, w0, convex=np.zeros(n, bool), fallback=False)
    out = allocate(curves, w0, convex=np.zeros(n, bool), gap_tol=0.0, knapsack_units=20000)
    _, _, ku, kl = knapsack(curves, w0, units=20000)
    assert out.extra["knapsack"] == {"upper": ku, "lower": kl, "units": 20000}
    assert ku < dual.upper and out.method == "knapsack" and out.upper == ku < 1.0
    assert np.sum(out.w) <= w0 and out.upper == pytest.approx(float(np.sum(out.cost)))
    assert kl > dual.lower and out.lower == kl <= brute + 1e-12
    assert out.gap == pytest.approx((out.upper - out.lower) / out.upper, rel=1e-12)
    skipped = allocate(curves, w0, convex=np.zeros(n, bool), gap_tol=0.0,
                       knapsack_units=20_000_000)
    assert skipped.extra["knapsack"] == "skipped: N x units above the memory cap"
    assert skipped.method == "dual" and skipped.upper == dual.upper


def test_loops_at_their_need_have_no_marginal_price(need):
    """W_0 = the two smaller needs (independent) plus 2e-6 of their sum: each loop sits
    within 0.012 Hz of its need, where V_i has no derivative to equal a price, so no loop
    is strictly inside (need, W_0) and no marginal price is reported."""
    w0 = float(need[:2].sum()) * (1 + 2e-6)
    res = solve_fleet(_fleet(w0).take([0, 1]), options=COARSE, baselines=False)
    assert res.status != "infeasible"
    assert np.all(res.w >= need[:2]) and np.all(res.w <= need[:2] + 2e-6 * need[:2].sum())
    assert res.marginal_price is None and res.marginal_price_bracket is None
    assert np.all(np.isnan(res.marginal))


def test_a_fleet_scaled_below_unit_cost_keeps_its_bracket(default_solve):
    """Every loop's initial state times 1e-4: each V_i scales by 1e-8 (x0' P*(eps) x0), so
    the allocation is the same and both ends and the gap of the bracket scale exactly;
    the costs are then below 1 (the gap's rule has no threshold at 1)."""
    f, res, _, _ = default_solve
    s = 1e-4
    small = solve_fleet(dataclasses.replace(f, initial_state=f.initial_state * s),
                        options=COARSE, baselines=False)
    a, b = res.allocation, small.allocation
    assert b.upper < 1.0 and np.allclose(small.w, res.w, rtol=1e-9, atol=0)
    assert b.upper == pytest.approx(s * s * a.upper, rel=1e-9)
    assert b.lower == pytest.approx(s * s * a.lower, rel=1e-9)
    assert b.gap == pytest.approx(a.gap, rel=1e-6) and small.status == res.status
