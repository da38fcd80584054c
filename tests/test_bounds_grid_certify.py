"""bounds.grid_certify: brackets propagated along rho against direct certificates.

References are independent of the propagation: a certificate at every point
(``certify_grid(propagate=False)``: the solver run at every point, without designs or
bounds from the other points), the model's own
re-evaluation of every design (``evaluate_designs``), DE designs of the same points (each
verified design's cost is >= J*, so >= any valid lower bound, at its own rho and at every
larger one), and Theorem 4's gain-independent floor for the analytic infeasibility.

The line (Table II otherwise): rho = 0.99 (Theorem 4's floor ~0.998 is above it:
infeasible), 0.999, two points within 1e-9 above it (J* equal to ~1e-8: the propagation
must settle at least one without a solver run) and 0.9999 (J* ~1.5 % lower: a lower bound
carried the wrong way along rho would exceed its verified designs; mutation tried:
``j >= i`` -> ``j <= i`` in ``_Line.lower`` fails the validity test).
"""

from __future__ import annotations

import numpy as np
import pytest

from csc_analysis.bounds.global_opt import INFEASIBLE, OPTIMAL
from csc_analysis.bounds.grid_certify import (
    ANALYTIC,
    DIRECT,
    PROPAGATED,
    Design,
    certify_grid,
    rho_lines,
)
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.design import P1Problem, evaluate_designs
from csc_analysis.scenario import table2

RHOS = [0.99, 0.999, 0.9990000005, 0.999000001, 0.9999]
GAP = 1e-3


def _problem(**over):
    base = table2().with_overrides(over)
    scs = [base.with_overrides({"control.rho": r}) for r in RHOS]
    return P1Problem.from_scenarios(scs), base


def _designs(prob, base, generations, seed0):
    from csc_analysis.optimize import solve_p1_batch

    settings = base.with_overrides({"de.max_generations": generations}).de
    de = solve_p1_batch(prob, settings=settings, seeds=list(range(seed0, seed0 + len(RHOS))))
    return [Design(np.asarray(x.gain, float), float(x.w_u), float(x.w_d), "DE")
            if x.feasible else None for x in de]


@pytest.fixture(scope="module")
def runs():
    prob, base = _problem()
    good = _designs(prob, base, 60, 0)
    grid = certify_grid(prob, gap=GAP, time_limit_s=20.0, designs=good)
    # the reference: a certificate at every point (the least loss shared, as it does not
    # depend on rho; certify_batch, which recomputes it per point, is benchmarked instead)
    # at the points the propagation settled without a solver (the others are certified
    # directly by both, the same computation)
    at = [i for i, p in enumerate(grid.points) if p.source == PROPAGATED]
    ref = certify_grid(prob.take(at), gap=GAP, time_limit_s=20.0, propagate=False) \
        if at else None
    direct = {} if ref is None else \
        {i: _Direct(p) for i, p in zip(at, ref.points, strict=True)}
    crippled = certify_grid(prob, gap=GAP, time_limit_s=20.0,
                            designs=_designs(prob, base, 1, 100))
    return prob, good, grid, direct, crippled, ref


class _Direct:
    """A direct certificate's bracket and design, as the test reads it."""

    def __init__(self, p):
        self.status, self.lower, self.upper = p.status, p.lower, p.upper
        self.verified = p.design is not None
        d = p.design
        self.gain, self.w_u, self.w_d = (d.gain, d.w_u, d.w_d) if d else (None,) * 3


def _cost(prob, i, design) -> float:
    """The cost of a design at instance i, +inf where it misses a constraint."""
    ev = evaluate_designs(prob.instance(i), np.asarray(design.gain, float)[None, None],
                          np.array([[design.w_u]]), np.array([[design.w_d]]))
    return float(ev.cost[0, 0]) if bool(ev.feasible[0, 0]) else np.inf


@pytest.mark.timeout(120)
def test_propagated_brackets_are_valid_and_agree_with_direct_certificates(runs):
    prob, good, grid, direct, _, ref = runs
    verified = [d for d in good if d is not None]
    verified += [Design(r.gain, r.w_u, r.w_d, "direct") for r in direct.values() if r.verified]
    verified += [p.design for p in grid.points if p.design is not None]
    assert grid.points[0].status == INFEASIBLE and grid.points[0].lower == np.inf
    for i, p in enumerate(grid.points[1:], 1):
        assert p.status == OPTIMAL and p.gap <= GAP
        # never invalid: below every design verified at this point (the DE designs of the
        # line, which are feasible here where their rate bound allows, and the direct
        # certificates' designs)
        costs = [_cost(prob, i, v) for v in verified]
        assert p.lower <= min(costs) * (1 + 1e-12)
        # the upper end is the model's cost of the reported design at this very point
        assert _cost(prob, i, p.design) == pytest.approx(p.upper, rel=1e-12)
        if i in direct:  # never tighter than a direct certificate: the brackets overlap
            d = direct[i]
            assert d.status == OPTIMAL
            assert p.lower <= d.upper * (1 + 1e-12) and d.lower <= p.upper * (1 + 1e-12)
    # analytic infeasibility at rho = 0.99, and the propagation settled a point without a
    # solver run
    assert grid.points[0].source == ANALYTIC
    # the bisection certifies 0.9999 (the top), 0.999 (the lowest open point) and the
    # middle of the two (the upper on a tie); one or both of the points within 1e-9 of
    # 0.999 are settled by the propagation alone
    prop = [i for i, p in enumerate(grid.points) if p.source == PROPAGATED]
    assert prop and set(prop) <= {2, 3} and sorted(direct) == prop
    assert all(grid.points[i].seconds == 0 for i in prop)
    assert grid.direct == len(RHOS) - 1 - len(prop)
    assert all(p.source == DIRECT for p in ref.points)
    assert grid.stats["sources"][DIRECT] == grid.direct


@pytest.mark.timeout(120)
def test_crippled_de_gives_the_same_certified_optimum(runs):
    """DE with one generation: its designs are far worse, yet the certified optimum (the
    verified upper end) agrees with the one found from good designs to within the gap."""
    _, _, grid, _, crippled, _ = runs
    for p, q in zip(grid.points, crippled.points, strict=True):
        assert p.status == q.status
        if p.status != OPTIMAL:
            continue
        assert abs(p.upper - q.upper) <= GAP * max(p.upper, q.upper)
        assert q.lower <= p.upper * (1 + 1e-12) and p.lower <= q.upper * (1 + 1e-12)
    assert crippled.direct >= grid.direct


def test_rho_lines_group_by_everything_but_rho():
    base = table2()
    scs = [base.with_overrides({"control.rho": r, "sensing.bits": b})
           for b in (4, 6) for r in (0.9999, 0.999)]
    scs.append(base.with_overrides({"control.rho": 0.999, "sensing.bits": 4}))  # repeat
    lines = rho_lines(P1Problem.from_scenarios(scs))
    # b = 4: points 1 and 4 share rho = 0.999, so they start separate lines
    assert sorted(tuple(int(i) for i in ln) for ln in lines) == [(1,), (3, 2), (4, 0)]
    for ln in lines:  # sorted by rho within a line
        rho = [scs[i].control.rho for i in ln]
        assert rho == sorted(rho)


def test_bad_arguments_are_one_clear_error():
    prob, _ = _problem()
    with pytest.raises(InvalidArgumentError, match="gap must lie in"):
        certify_grid(prob, gap=0.0)
    with pytest.raises(InvalidArgumentError, match="one entry per instance"):
        certify_grid(prob, designs=[None])
    with pytest.raises(InvalidArgumentError, match="one entry per instance"):
        certify_grid(prob, lower_bounds=[1.0, 2.0])
    with pytest.raises(InvalidArgumentError, match="P1Problem"):
        certify_grid("not a problem")
