"""The fleet's certified bracket at the ``solve_fleet`` level against exact optima (issue 23,
item 3).

References (``tests/data/fleet_optima.json``, ``benchmarks/reference_optima.py --fleets``):
each loop's V_i(W) = x0'P*(eps*(W))x0 with the least loss eps* from a grid and Brent's method
on the budget line (public Theorem 1-3 functions) and P* from the modified Riccati iteration
(own code, ``tests/known_optima.py``), no fleet code involved; the fleet optimum by a grid
over the simplex and a local search. Its value is that of a feasible allocation, so it is >=
the optimum, and it undercuts the allocation of ``solve_fleet`` (whose own error is ~1e-6
relative) by far more than its own error (~1e-10): a lower end that is not below it is
false. Each loop's least need is checked against an independent bisection.

Mutation tried: ``solve_fleet`` reporting ``lower = upper`` (gap 0, status optimal) fails
``test_two_loops_bracket_the_exact_optimum`` and the three-loop test.
"""

from __future__ import annotations

import numpy as np
import pytest
from known_optima import enumerate_grid, least_need, stored_fleets

from csc_analysis.fleet import SolveOptions, random_fleet, solve_fleet
from csc_analysis.fleet import solve as fleet_solve
from csc_analysis.fleet.scenario import fleet_from_scenarios
from csc_analysis.scenario import table2

REF_TOL = 1e-9  # the references' own error (relative) is below this
#: the references size each loop with the derived closed form of Theorem 1 (the public model
#: functions' default); the fleet's own default is the exact capacity
DERIVED = SolveOptions(variant="derived")


def _ref(name):
    return stored_fleets()["entries"][name]


@pytest.fixture(scope="module")
def two_loops():
    e = _ref("two_loops")
    n, seed, per = e["random_fleet"]
    f = random_fleet(n, seed, bandwidth_per_loop_hz=per)
    return f, solve_fleet(f, baselines=False, options=DERIVED), e


@pytest.mark.timeout(90)
def test_two_loops_bracket_the_exact_optimum(two_loops):
    f, res, e = two_loops
    a = res.allocation
    j = e["optimum"]
    assert a.lower <= j * (1 + REF_TOL)          # the lower end is below the optimum
    assert a.upper >= j * (1 - REF_TOL)          # the allocation does not beat it
    assert a.upper <= j * (1 + 1e-4)             # and is within the grid's resolution
    assert res.status in ("optimal", "bound")
    assert a.gap == pytest.approx((a.upper - a.lower) / a.upper)
    assert np.sum(res.w) <= f.total_bandwidth_hz * (1 + 1e-12)
    assert np.allclose(res.w, e["allocation"], rtol=1e-2)


@pytest.mark.timeout(60)
def test_least_need_per_loop_against_an_independent_bisection(two_loops):
    _, res, e = two_loops
    need = np.array(e["w_need"])
    # res.w_need is the servable end of a 32-step geometric bisection: at or just above
    assert np.all(res.w_need >= need * (1 - 1e-9))
    assert np.all(res.w_need <= need * (1 + 1e-6))


@pytest.mark.timeout(90)
def test_three_loops_bracket_the_exact_optimum():
    e = _ref("three_loops")
    n, seed, per = e["random_fleet"]
    res = solve_fleet(random_fleet(n, seed, bandwidth_per_loop_hz=per), baselines=False,
                      options=DERIVED)
    a = res.allocation
    j = e["optimum"]
    assert a.lower <= j * (1 + REF_TOL) and a.upper >= j * (1 - REF_TOL)
    assert a.upper <= j * (1 + 1e-4)
    assert np.all(res.w_need >= np.array(e["w_need"]) * (1 - 1e-9))
    assert np.all(res.w_need <= np.array(e["w_need"]) * (1 + 1e-6))


@pytest.mark.timeout(90)
def test_least_need_where_the_critical_loss_binds():
    """A~ with the eigenvalue 1.2: no static gain stabilises the loop above the loss
    1/1.2^2 (Elia's bound, exact for one input), so its need is where the least loss falls
    below that, not where P1b can first be met (52 Hz). The package's need is the servable
    end: where the loss falls to the last loss of its cost table, which stops just below the
    certified lower end of the critical loss (0.6900 here, against the exact 0.6944), so it
    lies above the exact need (2471 Hz) -- by 13 % here, a conservative need, not a false
    one -- and equals the independent need at that table's last loss."""
    e = _ref("unstable_need")
    sc = table2().with_overrides(e["overrides"])
    f = fleet_from_scenarios([sc], e["w0"], names=["unstable"])
    opt = SolveOptions(points=8, refine=(), loss_points=64, variant="derived")
    res = solve_fleet(f, baselines=False, options=opt)
    top = fleet_solve.tables_for(f, opt.loss_points)[0].losses[-1]
    assert top < e["critical_loss"]
    assert res.w_need[0] >= e["w_need"] * (1 - 1e-9)         # never below the exact need
    need_top = least_need(sc, e["w0"], crit=top, iters=40)
    assert res.w_need[0] == pytest.approx(need_top, rel=1e-6)
    assert res.loss[0] < e["critical_loss"] and res.stable[0]


@pytest.mark.timeout(90)
def test_a_nonconvex_flag_forces_the_knapsack_path(monkeypatch):
    """The knapsack fallback inside ``solve_fleet``: every loop is reported non-convex (no
    loop of the model tried here has a non-convex curve on its grid) and the tolerance is
    0, so the last pass runs the knapsack on the refined curves. Its allocation fits the
    budget, is no better than exhaustive enumeration of the grid and no worse than the
    enumeration with one unit of bandwidth less per loop; the bracket holds the optimum."""
    e = _ref("two_loops")
    n, seed, per = e["random_fleet"]
    f = random_fleet(n, seed, bandwidth_per_loop_hz=per)
    real = fleet_solve.chunk_facts

    def nonconvex(c):
        facts = real(c)
        return (*facts[:3], np.zeros_like(facts[3], dtype=bool), *facts[4:])

    monkeypatch.setattr(fleet_solve, "chunk_facts", nonconvex)
    # the small-fleet graded grid off: the enumeration below is over the curves' points
    opt = SolveOptions(points=12, refine=((8, 1.05),), gap_tol=1e-12, variant="derived",
                       graded_total=None)
    res = solve_fleet(f, baselines=False, options=opt)
    a = res.allocation
    ks = a.extra.get("knapsack")
    assert isinstance(ks, dict) and not res.convex.any()
    w0 = f.total_bandwidth_hz
    assert np.sum(res.w) <= w0 * (1 + 1e-12)
    delta = w0 / ks["units"]
    brute = enumerate_grid(res.curves, w0)
    brute_less = enumerate_grid(res.curves, w0 - n * delta)
    assert brute <= ks["upper"] * (1 + 1e-12) and ks["upper"] <= brute_less * (1 + 1e-12)
    assert ks["lower"] <= e["optimum"] * (1 + REF_TOL)
    assert a.lower <= e["optimum"] * (1 + REF_TOL) <= a.upper * (1 + 2 * REF_TOL)


def test_knapsack_on_a_coarse_grid_against_enumeration():
    """The knapsack's two runs on curves whose grid points are whole units: the allocation
    never exceeds the budget, its cost is the enumerated optimum of the upper curves, the
    lower end is at most the enumerated minimum of the step lower function (V(W) >= lo_k on
    (w_{k-1}, w_k]), an infinite first point is skipped, and one loop may take it all."""
    from csc_analysis.fleet.allocate import knapsack
    from csc_analysis.fleet.curves import Curves

    w = np.tile(np.array([1.0, 2.0, 3.0, 4.0]), (2, 1))
    hi = np.array([[np.inf, 5.0, 4.0, 1.0], [6.0, 5.5, 5.0, 4.9]])
    lo = np.where(np.isfinite(hi), hi, 100.0)  # a finite lower end below an infinite upper
    curves = Curves(w, lo, hi, w[:, 0], 0 * w[:, 0])
    got = knapsack(curves, 4.0, units=4)
    assert got is not None
    alloc, cost, upper, lower = got
    assert np.sum(alloc) <= 4.0 and upper == pytest.approx(np.sum(cost))
    assert upper == enumerate_grid(curves, 4.0) == 10.0      # (3, 1): 4 + 6
    prev = np.concatenate([np.zeros((2, 1)), w[:, :-1]], axis=1)
    step = min(lo[0, i] + lo[1, j] for i in range(4) for j in range(4)
               if prev[0, i] + prev[1, j] <= 4.0)
    assert lower <= step + 1e-12 and step == 6.5
    one = Curves(w[:1], hi[1:] * 0 + [4.0, 3.0, 2.0, 1.0], hi[1:] * 0 + [4.0, 3.0, 2.0, 1.0],
                 w[:1, 0], w[:1, 0] * 0)
    a1, _, u1, _ = knapsack(one, 4.0, units=4)
    assert u1 == 1.0 and a1[0] == 4.0                    # the whole budget to one loop
