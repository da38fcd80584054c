"""The allocation: minimise sum_i V_i(W_i) subject to sum_i W_i <= W_0, with a certified bracket.

The curves come bracketed on per-loop grids (:class:`~.curves.Curves`: ``lo <= V <= hi`` at
each grid point, V non-increasing in W).

**Lower bound (dual function, valid without convexity).** Between grid points monotonicity
gives ``V(W) >= lo(w_k)`` for ``w_{k-1} < W <= w_k`` (``w_{-1} = 0``), a step function
``l_i <= V_i``. For any price lambda >= 0 (weak duality)

.. math::

    \\min_{\\sum W_i \\le W_0} \\sum_i V_i(W_i) \\;\\ge\\; g(\\lambda) =
    \\sum_i \\min_k \\big[lo_{ik} + \\lambda w_{i,k-1}\\big] - \\lambda W_0 ,

each loop's minimisation independent (its best response). g is concave and piecewise
linear; it is maximised by bisection on lambda on the sign of its supergradient
``sum_i w_{i,k_i-1} - W_0``. The price update is a reduction: each chunk of loops adds up
its loops' terms where its curves live (:mod:`.reduce`), the caller adds the chunks'
partials (exactly, so the result does not depend on the chunking) and subtracts
``lambda W_0``.

**Upper bound (an allocation's cost).** Each loop's best response on the upper curve at
price lambda; the least price at which the responses fit in W_0 and the largest at which
they do not give two allocations; the budget is filled by moving along the segment between
them (identical loops move identically, so they get equal shares). The allocation is then
evaluated afresh (a split and a cost at each W_i) by the caller's ``evaluate``; the grid
allocation itself (costs ``hi``) is the fallback candidate, the cheaper is kept.

**Where convexity fails.** Then the dual bound may stay below the optimum (a duality gap).
:func:`knapsack` solves the discretised problem exactly by dynamic programming (a
multiple-choice knapsack over bandwidth units of ``W_0 / units``): with the upper curve and
bandwidths rounded up it gives a feasible allocation (an upper bound), with the step lower
curve and bandwidths rounded down a relaxation (a lower bound), so the stated gap is the gap
of that pair. Its cost is O(N G units) time and O(N units) memory (``max_cells``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .curves import Curves
from .reduce import (
    ChunkedCurves,
    chunk_dual,
    chunk_duals,
    chunk_responses,
    chunk_segment,
    chunk_slope,
    chunk_use,
    chunk_uses,
    prev_grid,
)


@dataclass(frozen=True, eq=False)
class Allocation:
    """Result of :func:`allocate`. ``w`` (N,) [Hz]; ``cost`` (N,) the upper ends at ``w``;
    ``upper`` = sum(cost), ``lower`` the certified lower bound, ``gap = (upper - lower) /
    upper``; ``dual_price`` [cost/Hz] the maximiser of the (step-function) dual -- poorly
    determined where the dual is flat, and not the marginal cost at the allocation
    (:class:`~.solve.FleetResult` has ``marginal_price`` for that); ``history`` one row per
    price evaluated (:func:`maximise_dual`): (lambda, g(lambda), supergradient [Hz]);
    ``method`` ``dual`` or ``knapsack``."""

    w: np.ndarray
    cost: np.ndarray
    upper: float
    lower: float
    gap: float
    dual_price: float
    history: np.ndarray
    method: str
    extra: dict = field(default_factory=dict)

    @property
    def price(self) -> float:
        """Alias of :attr:`dual_price` (the dual maximiser, not the marginal cost)."""
        return self.dual_price


def _prev(w):
    return prev_grid(w)


def _chunked(curves: Curves | ChunkedCurves) -> ChunkedCurves:
    return curves if isinstance(curves, ChunkedCurves) else ChunkedCurves.local(curves)


def dual_value(curves: Curves | ChunkedCurves, w0: float, lam: float) -> tuple[float, float]:
    """``(g(lambda), supergradient [Hz])``: one price iteration, the reduction over chunks
    of :func:`~.reduce.chunk_dual` (exact partial sums, :mod:`.reduce`)."""
    val, used = _chunked(curves).total(chunk_dual, lam)
    return val - lam * w0, used - w0


def _price_scale(cc: ChunkedCurves) -> float:
    """A typical |dV/dW| [cost/Hz] (median over loops of each loop's median slope): where
    the bracketing of the price starts."""
    s = cc.vector(chunk_slope)
    s = s[np.isfinite(s) & (s > 0)]
    return float(np.median(s)) if s.size else 1.0


def _bracket(excess, start: float):
    """(lo, hi) with excess(lo) > 0 >= excess(hi), by factors of 4 from ``start``."""
    lo, hi = 0.0, start
    if excess(hi) > 0:
        while excess(hi) > 0 and hi < 1e300:
            lo, hi = hi, hi * 4.0
        return lo, hi
    cand = hi / 4.0
    while cand > 1e-300 and excess(cand) <= 0:
        hi, cand = cand, cand / 4.0
    return (cand if cand > 1e-300 else 0.0), hi


#: prices per reduction in the search for the dual's maximiser (one round trip each on Dask;
#: the same in-process, so that the numbers do not depend on where the chunks live)
DUAL_PROBES = 7


def maximise_dual(curves: Curves | ChunkedCurves, w0: float, iters: int = 200,
                  probes: int = DUAL_PROBES):
    """The dual's maximiser by a k-section on the sign of the supergradient (geometric while
    the bracket spans a factor >= 1.01, then arithmetic); returns (best lambda, g, history).

    g is concave in lambda and its supergradient ``used - w0`` falls as lambda grows, so the
    maximiser lies where the supergradient changes sign: each step evaluates ``probes``
    prices inside the bracket in one reduction over the chunks (:func:`~.reduce.chunk_duals`;
    the curves stay where they are) and keeps the sub-interval where the sign changes, a
    factor ``probes + 1`` per round trip (bisection, ``probes=1``: 2). ``history`` has one
    row per price evaluated, in order; every g(lambda) is a valid lower bound and the best
    one is returned."""
    cc = _chunked(curves)
    hist = []
    best = [0.0, -np.inf]

    def excesses(lams) -> list[float]:
        lams = tuple(float(x) for x in lams)
        parts = cc.total(chunk_duals, lams)
        out = []
        for j, lam in enumerate(lams):
            g, s = parts[2 * j] - lam * w0, parts[2 * j + 1] - w0
            hist.append((lam, g, s))
            if g > best[1]:
                best[:] = [lam, g]
            out.append(s)
        return out

    if excesses([0.0])[0] <= 0:
        return 0.0, best[1], np.array(hist)
    lo, hi = _bracket(lambda lam: excesses([lam])[0], _price_scale(cc))
    frac = np.arange(1, probes + 1) / (probes + 1)
    for _ in range(iters):
        if hi - lo <= 1e-13 * hi:
            break
        if lo > 0 and hi / lo < 1.01:
            lams = lo + (hi - lo) * frac
        else:
            base = max(lo, 1e-300)
            lams = base * (hi / base) ** frac
        pos = [s > 0 for s in excesses(lams)]
        j = pos.index(False) if False in pos else probes  # the first probe with s <= 0
        new = (float(lams[j - 1]) if j > 0 else lo, float(lams[j]) if j < probes else hi)
        if new == (lo, hi):
            break
        lo, hi = new
    return best[0], best[1], np.array(hist)


def _k_section(cc: ChunkedCurves, w0: float, lo: float, hi: float, probes: int = 15):
    """Shrink the bracket ``use(lo) > w0 >= use(hi)`` to ``hi - lo <= 1e-14 hi``, with
    ``probes`` prices per reduction (one round trip each, geometric while ``hi/lo >= 1.01``,
    then arithmetic): the new bracket is the first probe that fits and the one before."""
    frac = np.arange(1, probes + 1) / (probes + 1)
    for _ in range(60):
        if hi - lo <= 1e-14 * hi:
            break
        if lo > 0 and hi / lo < 1.01:
            lams = lo + (hi - lo) * frac
        else:
            base = max(lo, 1e-300)
            lams = base * (hi / base) ** frac
        fits = [u <= w0 for u in cc.total(chunk_uses, tuple(float(x) for x in lams))]
        j = fits.index(True) if True in fits else probes
        new = (float(lams[j - 1]) if j > 0 else lo, float(lams[j]) if j < probes else hi)
        if new == (lo, hi):
            break
        lo, hi = new
    return lo, hi


def primal(curves: Curves | ChunkedCurves, w0: float, evaluate: Callable | None = None):
    """The upper-bound allocation of the module docstring: ``(w, cost)``. The price search
    is a reduction (:func:`~.reduce.chunk_use`, then :func:`_k_section` with several prices
    per reduction); only per-loop responses are gathered."""
    cc = _chunked(curves)
    use = lambda lam: cc.total(chunk_use, lam)[0]  # noqa: E731
    if use(0.0) <= w0:
        w_a, c_a = cc.vector(chunk_responses, 0.0)
        lam_a = lam_b = 0.0
    else:
        lo, hi = _bracket(lambda lam: use(lam) - w0, _price_scale(cc))
        lo, hi = _k_section(cc, w0, lo, hi)
        lam_a, lam_b = hi, lo
        w_a, c_a = cc.vector(chunk_responses, lam_a)
    grid = (w_a.copy(), c_a.copy())
    if evaluate is None:
        return grid
    w_b, _ = cc.vector(chunk_responses, lam_b)
    d_a, d_b = float(np.sum(w_a)), float(np.sum(w_b))
    t = 0.0 if d_b <= d_a else min(1.0, (w0 - d_a) / (d_b - d_a))
    w_new = w_a + t * (w_b - w_a)
    w_new = np.minimum(w_new * min(1.0, w0 / max(float(np.sum(w_new)), 1e-300)), w_new)
    _, c_new = evaluate(w_new)
    if np.all(np.isfinite(c_new)) and float(np.sum(c_new)) <= float(np.sum(grid[1])):
        return w_new, c_new
    return grid


def knapsack(curves: Curves, w0: float, units: int = 2000, max_cells: int = 5e7):
    """Exact DP over the discretisation (module docstring): ``(w, cost, upper, lower)``,
    or None when N * units exceeds ``max_cells``."""
    n, g = curves.w.shape
    if n * (units + 1) > max_cells:
        return None
    delta = w0 / units
    up_w = np.ceil(curves.w / delta - 1e-12).astype(np.int64)
    lo_w = np.floor(_prev(curves.w) / delta + 1e-12).astype(np.int64)

    def run(cost, weight, keep_choice):
        f = np.zeros(units + 1)           # f[b]: least cost with at most b units
        choice = np.zeros((n, units + 1), dtype=np.int16) if keep_choice else None
        for i in range(n):
            best = np.full(units + 1, np.inf)
            arg = np.zeros(units + 1, dtype=np.int16)
            for k in range(g):
                c, u = cost[i, k], weight[i, k]
                if not np.isfinite(c) or u > units:
                    continue
                cand = np.full(units + 1, np.inf)
                cand[u:] = f[:units + 1 - u] + c
                better = cand < best
                best = np.where(better, cand, best)
                arg = np.where(better, k, arg)
            f = best
            if keep_choice:
                choice[i] = arg
        return f, choice

    f_up, choice = run(curves.hi, up_w, True)
    f_lo, _ = run(curves.lo, lo_w, False)
    upper, lower = float(f_up[units]), float(f_lo[units])
    if not np.isfinite(upper):
        return None
    w = np.zeros(n)
    cost = np.zeros(n)
    b = units
    for i in range(n - 1, -1, -1):
        k = int(choice[i, b])
        w[i], cost[i] = curves.w[i, k], curves.hi[i, k]
        b -= int(up_w[i, k])
    return w, cost, upper, lower


def allocate(curves: Curves | ChunkedCurves, w0: float, *, evaluate: Callable | None = None,
             gap_tol: float = 1e-3, convex: np.ndarray | None = None,
             knapsack_units: int = 2000, fallback: bool = True) -> Allocation:
    """Dual decomposition with the certified bracket; the knapsack where convexity fails
    (``fallback``: only when some curve is not convex and the gap exceeds ``gap_tol``).

    ``curves`` may be chunks kept on Dask workers (:class:`~.reduce.ChunkedCurves`): the
    price iterations are reductions, the primal steps gather per-loop vectors only; the
    knapsack fallback is the one step that gathers the whole (N, G) curves (it is limited
    to ``N x units <= max_cells`` anyway)."""
    cc = _chunked(curves)
    lam, g, hist = maximise_dual(cc, w0)
    w, cost = primal(cc, w0, evaluate)
    upper = float(np.sum(cost))
    lower = min(g, upper)
    method = "dual"
    # the segment (w_{k-1}, w_k] each loop's dual best response sits on: where the curve
    # should be refined to tighten the lower bound
    extra: dict = {"dual_segment": cc.vector(chunk_segment, lam)}
    gap = (upper - lower) / upper if upper > 0 else 0.0
    nonconvex = convex is not None and not bool(np.all(convex))
    if fallback and gap > gap_tol and nonconvex:
        ks = knapsack(cc.gather(), w0, knapsack_units)
        if ks is None:
            extra["knapsack"] = "skipped: N x units above the memory cap"
        else:
            kw, kc, ku, kl = ks
            extra["knapsack"] = {"upper": ku, "lower": kl, "units": knapsack_units}
            if ku < upper:
                w, cost, upper, method = kw, kc, ku, "knapsack"
            lower = max(lower, min(kl, upper))
            gap = (upper - lower) / upper if upper > 0 else 0.0
    return Allocation(w, cost, upper, lower, gap, lam, hist, method, extra)
